//! Ingest of star-sensor and orbit batches, and of Earth orientation parameters.

use crate::app::App;
use crate::domain::Instant;
use crate::domain::eop::EopTable;
use crate::domain::frames;
use crate::domain::{OrbitSample, StarSample};
use crate::storage::{Batch, BatchDigest, IngestOutcome, Retention, StoreError, now};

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

/// The first UTC day `[storage] retain_days` keeps, counted back from today's UTC midnight.
pub fn retention_cutoff(today: Instant, retain_days: u32) -> Instant {
    const DAY_NS: i64 = 86_400 * 1_000_000_000;
    let today = today.utc_day_start().expect("a calendar day");
    // Whole UTC days: a leap second inside the span moves the cutoff by a second, which
    // still falls on the same day's first second after `utc_day_start`.
    Instant::from_tai_nanos(today.tai_nanos() - i64::from(retain_days) * DAY_NS)
        .utc_day_start()
        .expect("a calendar day")
}

/// Drop the telemetry `[storage] retain_days` no longer keeps; `None` when it keeps
/// everything.
pub async fn apply_retention(app: &App) -> Result<Option<Retention>, StoreError> {
    let Some(retain_days) = app.config().storage.retain_days else {
        return Ok(None);
    };
    let cutoff = retention_cutoff(now(), retain_days);
    app.store().drop_telemetry_before(cutoff).await.map(Some)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cutoff_is_a_utc_midnight_whole_days_back() {
        let t = |s: &str| s.parse::<Instant>().unwrap();
        assert_eq!(
            retention_cutoff(t("2022-03-10T17:45:00Z"), 30).to_string(),
            "2022-02-08T00:00:00Z"
        );
        // Across the leap second of 2016-12-31.
        assert_eq!(
            retention_cutoff(t("2017-01-01T00:30:00Z"), 1).to_string(),
            "2016-12-31T00:00:00Z"
        );
    }
}
