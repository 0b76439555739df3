//! Storage: one [`Store`] contract, two backends.
//!
//! [`SqliteStore`] (an embedded file, the zero-setup default) and [`PgStore`]
//! (production) behave identically; `tests/it/storage_contract.rs` runs one suite
//! against both. Times are stored as TAI nanoseconds (`Instant::tai_nanos`), so
//! ordering and arithmetic are uniform across leap seconds.

use std::sync::Arc;

use async_trait::async_trait;
use serde::{Deserialize, Serialize};

use crate::domain::calibration::ModelFamily;
use crate::domain::eop::EopSample;
use crate::domain::installation::Installations;
use crate::domain::model::{PerAngle, ResidualStats, SpatialModel};
use crate::domain::{Instant, OrbitSample, Pair, PerSensor, Sensor, StarSample};

mod cached;
mod postgres;
mod shared;
mod sqlite;

pub use cached::CachedStore;
pub use postgres::PgStore;
pub use sqlite::SqliteStore;

/// What a store can fail with. `Unavailable` is the database being unreachable or
/// overloaded (HTTP 503, retry later); everything else is a bug or bad data.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("database unavailable: {0}")]
    Unavailable(String),
    #[error("conflict: {0}")]
    Conflict(String),
    #[error("stored data is corrupt: {0}")]
    Corrupt(String),
    #[error("database error: {0}")]
    Other(String),
}

/// The answer to an ingest (CONTRACT: `accepted`, `duplicates`, `replayed`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct IngestOutcome {
    /// Samples newly stored.
    pub accepted: u64,
    /// Samples whose key (`(sensor, t)` or `t`) was already stored, or repeated in the batch.
    pub duplicates: u64,
    /// The batch id was already stored: nothing was written.
    pub replayed: bool,
}

/// One on-orbit installation version.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InstallationVersion {
    pub id: String,
    pub epoch: Instant,
    pub window_start: Instant,
    pub window_end: Instant,
    /// `R_body_from_sensor` per sensor, as unit quaternions.
    pub q_body_from_sensor: PerSensor<nalgebra::UnitQuaternion<f64>>,
    /// Correction from the ground value per sensor, arcsec.
    pub correction_arcsec: PerSensor<f64>,
    pub created_at: Instant,
}

impl InstallationVersion {
    pub fn installations(&self) -> Installations {
        self.q_body_from_sensor.map(|_, q| q.to_rotation_matrix())
    }
}

/// One model version of one non-reference pair.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelVersion {
    pub id: String,
    pub pair: Pair,
    pub epoch: Instant,
    pub window_start: Instant,
    pub window_end: Instant,
    /// K and J of the paper's model fitted alongside (always fitted and reported).
    pub segments: u32,
    pub harmonics: u32,
    /// The model compensation uses.
    pub family: ModelFamily,
    pub model: SpatialModel,
    /// Residuals of `model` over the calibration data, arcsec (Table 3).
    pub residual_arcsec: PerAngle<ResidualStats>,
    /// The paper's K × J model of the same data, for comparison.
    pub fourier: SpatialModel,
    pub fourier_residual_arcsec: PerAngle<ResidualStats>,
    /// The installation version the model was extracted with.
    pub installation_id: String,
    pub created_at: Instant,
}

/// A calibration to store: one installation version and both pairs' models.
/// `id`, `installation_id` and `created_at` of the parts are assigned by the store.
#[derive(Debug, Clone, PartialEq)]
pub struct NewCalibration {
    pub installation: InstallationVersion,
    pub models: Vec<ModelVersion>,
}

/// Ids the store assigned to a saved calibration.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SavedCalibration {
    pub installation_id: String,
    pub model_ids: Vec<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum JobStatus {
    Queued,
    Running,
    Succeeded,
    Failed,
}

impl JobStatus {
    pub fn as_str(self) -> &'static str {
        match self {
            JobStatus::Queued => "queued",
            JobStatus::Running => "running",
            JobStatus::Succeeded => "succeeded",
            JobStatus::Failed => "failed",
        }
    }
}

/// What a recalibration job is asked to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct JobRequest {
    pub start: Instant,
    pub end: Instant,
    pub segments: u32,
    pub harmonics: u32,
}

/// A recalibration job as stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Job {
    pub id: String,
    pub request: JobRequest,
    pub status: JobStatus,
    /// Claims so far (a crashed worker's job is claimed again after its lease).
    pub attempts: u32,
    pub worker: Option<String>,
    pub lease_until: Option<Instant>,
    pub installation_id: Option<String>,
    pub model_ids: Vec<String>,
    pub error: Option<String>,
    pub created_at: Instant,
    pub updated_at: Instant,
}

/// Samples stored per sensor and day, for coverage views.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DailyCoverage {
    /// Start of the UTC day.
    pub day: Instant,
    pub sensor: Sensor,
    pub samples: u64,
    pub valid: u64,
}

/// The storage contract. Every method is atomic: a failure leaves nothing half-written.
#[async_trait]
pub trait Store: Send + Sync + std::fmt::Debug + 'static {
    /// Whether the database answers (for `/readyz`).
    async fn ping(&self) -> Result<(), StoreError>;

    /// Store a star-sensor batch all-or-nothing. A `batch_id` already stored writes
    /// nothing and answers `replayed: true, accepted: 0`; a sample whose
    /// `(sensor, t)` is stored (or repeated in the batch) counts as a duplicate.
    async fn ingest_star_batch(
        &self,
        batch_id: &str,
        samples: &[StarSample],
    ) -> Result<IngestOutcome, StoreError>;

    /// The same for J2000 orbit samples, keyed by `t`.
    async fn ingest_orbit_batch(
        &self,
        batch_id: &str,
        samples: &[OrbitSample],
    ) -> Result<IngestOutcome, StoreError>;

    /// Star samples with `start <= t <= end`, ordered by `(t, sensor)`.
    async fn star_samples(
        &self,
        start: Instant,
        end: Instant,
    ) -> Result<Vec<StarSample>, StoreError>;

    /// Orbit samples with `start <= t <= end`, ordered by `t`.
    async fn orbit_samples(
        &self,
        start: Instant,
        end: Instant,
    ) -> Result<Vec<OrbitSample>, StoreError>;

    /// The last *valid* sample of `sensor` at or before `t` and the first valid one
    /// at or after it, each only if within `max_gap_s` of `t`.
    async fn star_samples_around(
        &self,
        sensor: Sensor,
        t: Instant,
        max_gap_s: f64,
    ) -> Result<(Option<StarSample>, Option<StarSample>), StoreError>;

    /// Up to `n` orbit samples at or before `t` and up to `n` after it, ordered by `t`,
    /// each within `max_gap_s` of `t`.
    async fn orbit_samples_around(
        &self,
        t: Instant,
        n: u32,
        max_gap_s: f64,
    ) -> Result<Vec<OrbitSample>, StoreError>;

    /// Samples per sensor and UTC day with `start <= t < end`.
    async fn coverage(
        &self,
        start: Instant,
        end: Instant,
    ) -> Result<Vec<DailyCoverage>, StoreError>;

    /// A value that changes whenever a telemetry batch is stored: cheap enough to poll,
    /// so a replica's telemetry cache notices another's batches.
    async fn telemetry_stamp(&self) -> Result<String, StoreError>;

    /// A value that changes whenever a model or installation version is stored:
    /// cheap enough to poll, so replicas notice each other's calibrations.
    async fn versions_stamp(&self) -> Result<String, StoreError>;

    /// Model versions, newest epoch first (ties: newest created first), optionally of one pair.
    async fn models(&self, pair: Option<Pair>) -> Result<Vec<ModelVersion>, StoreError>;
    async fn model(&self, id: &str) -> Result<Option<ModelVersion>, StoreError>;
    /// Installation versions, newest epoch first.
    async fn installations(&self) -> Result<Vec<InstallationVersion>, StoreError>;
    async fn installation(&self, id: &str) -> Result<Option<InstallationVersion>, StoreError>;

    /// Queue a recalibration. An identical request that is still queued or running
    /// returns that job and `false`; otherwise a new job and `true`.
    async fn enqueue_job(&self, request: &JobRequest) -> Result<(Job, bool), StoreError>;

    /// Claim the oldest queued job, or a running one whose lease has expired, for
    /// `worker` until now + `lease_s`. Jobs claimed `max_attempts` times already are
    /// marked failed instead. On PostgreSQL this is `FOR UPDATE SKIP LOCKED`, so
    /// replicas sharing a database never claim the same job.
    async fn claim_job(
        &self,
        worker: &str,
        lease_s: f64,
        max_attempts: u32,
    ) -> Result<Option<Job>, StoreError>;

    /// Extend a lease; `false` if the job is no longer this worker's.
    async fn renew_lease(
        &self,
        job_id: &str,
        worker: &str,
        lease_s: f64,
    ) -> Result<bool, StoreError>;

    /// In one transaction: store the calibration and mark the job succeeded, only if
    /// `worker` still holds it (else `Ok(None)` and nothing is written).
    async fn complete_job(
        &self,
        job_id: &str,
        worker: &str,
        calibration: &NewCalibration,
    ) -> Result<Option<SavedCalibration>, StoreError>;

    /// Mark a job failed with a reason, if `worker` still holds it.
    async fn fail_job(&self, job_id: &str, worker: &str, error: &str) -> Result<bool, StoreError>;

    async fn job(&self, id: &str) -> Result<Option<Job>, StoreError>;
    /// Most recent jobs first.
    async fn jobs(&self, limit: u32) -> Result<Vec<Job>, StoreError>;

    /// Store Earth orientation rows, replacing any stored row of the same MJD (a newer
    /// bulletin revises older predictions). Returns the rows written.
    async fn store_eop(&self, samples: &[EopSample]) -> Result<u64, StoreError>;

    /// Every stored Earth orientation row, by MJD.
    async fn eop(&self) -> Result<Vec<EopSample>, StoreError>;

    /// Store a calibration outside any job (offline tools, tests).
    async fn save_calibration(
        &self,
        calibration: &NewCalibration,
    ) -> Result<SavedCalibration, StoreError>;
}

/// The wall clock as an [`Instant`].
pub fn now() -> Instant {
    let since_unix = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    Instant::from_unix(since_unix.as_secs() as i64, since_unix.subsec_nanos())
        .expect("the clock reads a date within ±292 years of 1900")
}

/// Open the store a database URL names (`sqlite:` or `postgres:`), applying migrations.
pub async fn connect(url: &str) -> Result<Arc<dyn Store>, StoreError> {
    if url.starts_with("sqlite:") {
        Ok(Arc::new(SqliteStore::connect(url).await?))
    } else if url.starts_with("postgres:") || url.starts_with("postgresql:") {
        Ok(Arc::new(PgStore::connect(url).await?))
    } else {
        Err(StoreError::Other(format!(
            "unsupported database URL {url:?}: use sqlite://FILE or postgres://…"
        )))
    }
}
