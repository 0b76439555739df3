//! Ingest of star-sensor and orbit batches, and of Earth orientation parameters.

use crate::app::App;
use crate::domain::eop::EopTable;
use crate::domain::frames;
use crate::domain::{OrbitSample, StarSample};
use crate::storage::{Batch, BatchDigest, IngestOutcome, StoreError};

/// The frame an orbit batch arrives in; every orbit is stored in J2000.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OrbitFrame {
    J2000,
    Wgs84,
}

/// What an orbit ingest did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OrbitIngest {
    pub outcome: IngestOutcome,
    /// For a WGS84 batch: whether the stored EOP were applied in the conversion to J2000.
    pub eop_applied: Option<bool>,
}

#[derive(Debug, thiserror::Error)]
pub enum IngestError {
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The samples cannot be converted to J2000.
    #[error("{0}")]
    Frame(crate::domain::Error),
    #[error("frame conversion task failed: {0}")]
    Task(String),
}

/// Store a star-sensor batch, all or nothing.
pub async fn ingest_star(
    app: &App,
    batch_id: &str,
    samples: &[StarSample],
) -> Result<IngestOutcome, StoreError> {
    let outcome = app
        .store()
        .ingest_star_batch(Batch::new(batch_id, samples))
        .await?;
    count("star", outcome);
    Ok(outcome)
}

/// Store an orbit batch, all or nothing, converted to J2000 with the Earth orientation
/// known now when it arrives in WGS84.
pub async fn ingest_orbit(
    app: &App,
    batch_id: &str,
    mut samples: Vec<OrbitSample>,
    frame: OrbitFrame,
) -> Result<OrbitIngest, IngestError> {
    // The digest of what arrived: a re-sent WGS84 batch is the same batch even when the
    // Earth orientation it would be converted with has changed since.
    let digest = match frame {
        OrbitFrame::J2000 => BatchDigest::of(&samples),
        OrbitFrame::Wgs84 => BatchDigest::tagged(b"alfe orbit WGS84 v1", &samples),
    };
    let mut eop_applied = None;
    if frame == OrbitFrame::Wgs84 {
        let table = app.eop_table();
        let (converted, applied) = tokio::task::spawn_blocking(move || {
            frames::orbit_j2000_from_wgs84(&mut samples, table.as_deref()).map(|a| (samples, a))
        })
        .await
        .map_err(|e| IngestError::Task(e.to_string()))?
        .map_err(IngestError::Frame)?;
        samples = converted;
        eop_applied = Some(applied);
    }
    let outcome = app
        .store()
        .ingest_orbit_batch(Batch::converted(batch_id, digest, &samples))
        .await?;
    count("orbit", outcome);
    Ok(OrbitIngest {
        outcome,
        eop_applied,
    })
}

fn count(kind: &'static str, outcome: IngestOutcome) {
    metrics::counter!("alfe_samples_ingested_total", "kind" => kind).increment(outcome.accepted);
    metrics::counter!("alfe_samples_duplicate_total", "kind" => kind).increment(outcome.duplicates);
}

/// Store Earth orientation rows (replacing stored rows of the same MJD) and use them from
/// now on. Returns the rows written.
pub async fn load_eop(app: &App, table: &EopTable) -> Result<u64, StoreError> {
    let rows = app.store().store_eop(table.samples()).await?;
    app.reload_eop().await?;
    Ok(rows)
}
