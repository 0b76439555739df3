//! Storage: one [`Store`] contract in focused parts, two backends.
//!
//! [`SqliteStore`] (an embedded file, the zero-setup default) and [`PgStore`]
//! (production) behave identically; `tests/it/storage_contract.rs` runs one suite
//! against both. Times are stored as TAI nanoseconds (`Instant::tai_nanos`), so
//! ordering and arithmetic are uniform across leap seconds.

use std::sync::Arc;

use async_trait::async_trait;
use serde::{Deserialize, Serialize};

use crate::domain::calibration::ModelFamily;
use crate::domain::control_points::ControlPoint;
use crate::domain::eop::EopSample;
use crate::domain::installation::Installations;
use crate::domain::lifecycle::{Check, StatusEvent, VersionKind, VersionStatus};
use crate::domain::model::{PerAngle, ResidualStats, SpatialModel};
use crate::domain::{Instant, OrbitSample, Pair, PerSensor, Sensor, StarSample};

mod absolute;
mod batch;
mod cached;
mod ids;
mod pg_blocks;
mod pg_copy;
mod postgres;
mod shared;
mod sql;
mod sqlite;
mod sqlite_bulk;

pub use absolute::{
    AbsoluteDetail, AbsoluteSummary, AbsoluteVersion, ImageSummary, NewAbsolute, PointResidual,
};
pub use batch::{Batch, BatchContent, BatchDigest, Keyed, SampleConflict};
pub use cached::CachedStore;
pub use ids::{AbsoluteId, InstallationId, InvalidId, JobId, ModelId};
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
    /// A batch id already stored with other content (CONTRACT: a replay is the same
    /// batch re-sent; a reused id is refused and nothing is stored).
    #[error("batch {0:?} is already stored with other content")]
    BatchConflict(String),
    /// Samples whose key is stored (or earlier in the batch) with other values (CONTRACT:
    /// the batch stores nothing).
    #[error("{} samples conflict with the values held under their keys", .0.len())]
    SampleConflict(Vec<SampleConflict>),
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
    /// Samples whose key (`(sensor, t)` or `t`) was already stored, or repeated in the
    /// batch, with the same values.
    pub duplicates: u64,
    /// The batch id was already stored: nothing was written.
    pub replayed: bool,
}

/// One on-orbit installation version, as stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InstallationVersion {
    pub id: InstallationId,
    pub epoch: Instant,
    pub window_start: Instant,
    pub window_end: Instant,
    /// `R_body_from_sensor` per sensor, as unit quaternions.
    pub q_body_from_sensor: PerSensor<nalgebra::UnitQuaternion<f64>>,
    /// Correction from the ground value per sensor, arcsec.
    pub correction_arcsec: PerSensor<f64>,
    pub created_at: Instant,
    pub status: VersionStatus,
    /// The quality gates of the job that stored it.
    pub checks: Vec<Check>,
}

impl InstallationVersion {
    pub fn installations(&self) -> Installations {
        self.q_body_from_sensor.map(|_, q| q.to_rotation_matrix())
    }
}

/// An installation version to store: what the store assigns (id, creation time) is absent.
#[derive(Debug, Clone, PartialEq)]
pub struct NewInstallation {
    pub epoch: Instant,
    pub window_start: Instant,
    pub window_end: Instant,
    pub q_body_from_sensor: PerSensor<nalgebra::UnitQuaternion<f64>>,
    pub correction_arcsec: PerSensor<f64>,
}

/// A stored version's content, to store again as a new version.
impl From<InstallationVersion> for NewInstallation {
    fn from(stored: InstallationVersion) -> Self {
        Self {
            epoch: stored.epoch,
            window_start: stored.window_start,
            window_end: stored.window_end,
            q_body_from_sensor: stored.q_body_from_sensor,
            correction_arcsec: stored.correction_arcsec,
        }
    }
}

/// One model version of one non-reference pair, as stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelVersion {
    pub id: ModelId,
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
    pub installation_id: InstallationId,
    pub created_at: Instant,
    pub status: VersionStatus,
    /// The quality gates of the job that stored it.
    pub checks: Vec<Check>,
}

/// A model version to store; its id, installation and creation time are assigned by the
/// store (the installation is the one stored with it in the same [`NewCalibration`]).
#[derive(Debug, Clone, PartialEq)]
pub struct NewModel {
    pub pair: Pair,
    pub epoch: Instant,
    pub window_start: Instant,
    pub window_end: Instant,
    pub segments: u32,
    pub harmonics: u32,
    pub family: ModelFamily,
    pub model: SpatialModel,
    pub residual_arcsec: PerAngle<ResidualStats>,
    pub fourier: SpatialModel,
    pub fourier_residual_arcsec: PerAngle<ResidualStats>,
}

/// A stored version's content, to store again as a new version.
impl From<ModelVersion> for NewModel {
    fn from(stored: ModelVersion) -> Self {
        Self {
            pair: stored.pair,
            epoch: stored.epoch,
            window_start: stored.window_start,
            window_end: stored.window_end,
            segments: stored.segments,
            harmonics: stored.harmonics,
            family: stored.family,
            model: stored.model,
            residual_arcsec: stored.residual_arcsec,
            fourier: stored.fourier,
            fourier_residual_arcsec: stored.fourier_residual_arcsec,
        }
    }
}

/// A calibration to store: one installation version, both pairs' models and, when the
/// job fitted one, an absolute correction (else why not). Its versions share one status
/// and one list of checks: a job's absolute version describes what is left after its own
/// models, so they serve together or not at all.
#[derive(Debug, Clone, PartialEq)]
pub struct NewCalibration {
    pub installation: NewInstallation,
    pub models: Vec<NewModel>,
    pub absolute: Option<NewAbsolute>,
    pub absolute_skipped: Option<String>,
    pub status: VersionStatus,
    pub checks: Vec<Check>,
}

/// An operator's (or a cascade's) move of one version to a new status.
#[derive(Debug, Clone, PartialEq)]
pub struct StatusChange {
    pub kind: VersionKind,
    pub version: i64,
    pub to: VersionStatus,
    /// The request that asked for it, e.g. `POST /v1/admin/models/3/activate`.
    pub route: String,
    pub reason: String,
}

/// What became of one [`StatusChange`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StatusTransition {
    Changed {
        from: VersionStatus,
    },
    /// The version's status may not move there ([`VersionStatus::may_become`]).
    Refused {
        current: VersionStatus,
    },
    NotFound,
}

/// Ids the store assigned to a saved calibration (`model_ids` in the order of `models`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SavedCalibration {
    pub installation_id: InstallationId,
    pub model_ids: Vec<ModelId>,
    pub absolute_id: Option<AbsoluteId>,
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
    /// Also fit an absolute correction from the control points (CONTRACT, default true).
    pub absolute: bool,
}

/// A recalibration job as stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Job {
    pub id: JobId,
    pub request: JobRequest,
    pub status: JobStatus,
    /// Claims so far (a crashed worker's job is claimed again after its lease).
    pub attempts: u32,
    pub worker: Option<String>,
    pub lease_until: Option<Instant>,
    pub installation_id: Option<InstallationId>,
    pub model_ids: Vec<ModelId>,
    pub absolute_version: Option<AbsoluteId>,
    /// Why a succeeded job fitted no absolute correction.
    pub absolute_skipped: Option<String>,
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

/// Control points stored per UTC day and pair (`GET /v1/control-points/summary`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DailyControlPoints {
    /// Start of the UTC day.
    pub day: Instant,
    /// The attitude mode the images were taken in.
    pub pair: Pair,
    pub points: u64,
    /// Distinct images among those points.
    pub images: u64,
}

// The storage contract, in focused parts. Every method is atomic: a failure leaves nothing
// half-written. `tests/storage_contract.rs` states it once for every backend.

/// Whether the database answers (for `/readyz`).
#[async_trait]
pub trait Ping: Send + Sync + std::fmt::Debug + 'static {
    async fn ping(&self) -> Result<(), StoreError>;
}

/// Star-sensor and orbit telemetry: ingest and reads.
#[async_trait]
pub trait TelemetryStore: Send + Sync + std::fmt::Debug + 'static {
    /// Store a star-sensor batch all-or-nothing. A batch id already stored with the same
    /// digest writes nothing and answers `replayed: true, accepted: 0`; with another
    /// digest it writes nothing and fails with [`StoreError::BatchConflict`]. A sample
    /// whose `(sensor, t)` is stored (or repeated in the batch) with the same values counts
    /// as a duplicate; with other values the batch writes nothing and fails with
    /// [`StoreError::SampleConflict`], listing every such sample.
    async fn ingest_star_batch(
        &self,
        batch: Batch<'_, StarSample>,
    ) -> Result<IngestOutcome, StoreError>;

    /// The same for J2000 orbit samples, keyed by `t`.
    async fn ingest_orbit_batch(
        &self,
        batch: Batch<'_, OrbitSample>,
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

    /// Samples per sensor and UTC day with `start <= t < end`.
    async fn coverage(
        &self,
        start: Instant,
        end: Instant,
    ) -> Result<Vec<DailyCoverage>, StoreError>;

    /// A value that changes whenever a telemetry batch is stored: cheap enough to poll,
    /// so a replica's telemetry cache notices another's batches.
    async fn telemetry_stamp(&self) -> Result<String, StoreError>;

    /// Retention (`[storage] retain_days`): remove the star-sensor and orbit telemetry of
    /// every UTC day before `cutoff` (a UTC midnight), a day per transaction. Batch ids stay
    /// stored, so a replay of a dropped batch is answered `replayed` and does not bring its
    /// samples back. Versions, jobs and control points are never touched.
    async fn drop_telemetry_before(&self, cutoff: Instant) -> Result<Retention, StoreError>;
}

/// What a retention pass removed.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Retention {
    /// The UTC days whose star samples were dropped, ascending.
    pub days: Vec<Instant>,
    pub star_samples: u64,
    pub orbit_samples: u64,
}

/// Ground control points: ingest and reads (CONTRACT "Ground control points").
#[async_trait]
pub trait ControlPointStore: Send + Sync + std::fmt::Debug + 'static {
    /// Store a batch of control points all-or-nothing, with the batch-id rules of
    /// [`TelemetryStore::ingest_star_batch`] (replay, [`StoreError::BatchConflict`]); batch
    /// ids are their own namespace. A point whose `(image_id, t, sample)` is stored (or
    /// repeated in the batch: the first one is kept) counts as a duplicate, or as a
    /// [`StoreError::SampleConflict`] when its pair, position or σ differ.
    async fn ingest_control_point_batch(
        &self,
        batch: Batch<'_, ControlPoint>,
    ) -> Result<IngestOutcome, StoreError>;

    /// Points with `start <= t < end`, ordered by `(t, image_id, sample)` (image ids by
    /// their bytes).
    async fn control_points(
        &self,
        start: Instant,
        end: Instant,
    ) -> Result<Vec<ControlPoint>, StoreError>;

    /// Points and distinct images per UTC day and pair with `start <= t < end`, by day then
    /// pair; days without points left out.
    async fn control_point_summary(
        &self,
        start: Instant,
        end: Instant,
    ) -> Result<Vec<DailyControlPoints>, StoreError>;
}

/// Model and installation versions. They are written only with a job
/// ([`JobStore::complete_job`]); afterwards only their status changes.
#[async_trait]
pub trait VersionStore: Send + Sync + std::fmt::Debug + 'static {
    /// A value that changes whenever a model or installation version is stored:
    /// cheap enough to poll, so replicas notice each other's calibrations.
    async fn versions_stamp(&self) -> Result<String, StoreError>;

    /// Model versions, newest epoch first (ties: newest created first), optionally of one pair.
    async fn models(&self, pair: Option<Pair>) -> Result<Vec<ModelVersion>, StoreError>;
    async fn model(&self, id: ModelId) -> Result<Option<ModelVersion>, StoreError>;
    /// Installation versions, newest epoch first.
    async fn installations(&self) -> Result<Vec<InstallationVersion>, StoreError>;
    async fn installation(
        &self,
        id: InstallationId,
    ) -> Result<Option<InstallationVersion>, StoreError>;
    /// Absolute-correction versions, newest epoch first.
    async fn absolute_versions(&self) -> Result<Vec<AbsoluteVersion>, StoreError>;
    /// One absolute version with its per-point and per-image residuals.
    async fn absolute_version(
        &self,
        id: AbsoluteId,
    ) -> Result<Option<(AbsoluteVersion, AbsoluteDetail)>, StoreError>;

    /// Apply status changes all-or-nothing, each logged in `version_events`: the outcome of
    /// each, in order; nothing is written unless every one is `Changed`.
    async fn change_statuses(
        &self,
        changes: &[StatusChange],
    ) -> Result<Vec<StatusTransition>, StoreError>;

    /// The action log: every status change of every version, oldest first.
    async fn version_events(&self) -> Result<Vec<StatusEvent>, StoreError>;
}

/// The recalibration queue.
#[async_trait]
pub trait JobStore: Send + Sync + std::fmt::Debug + 'static {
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
    async fn renew_lease(&self, job: JobId, worker: &str, lease_s: f64)
    -> Result<bool, StoreError>;

    /// In one transaction: store the calibration and mark the job succeeded, only if
    /// `worker` still holds it (else `Ok(None)` and nothing is written).
    async fn complete_job(
        &self,
        job: JobId,
        worker: &str,
        calibration: &NewCalibration,
    ) -> Result<Option<SavedCalibration>, StoreError>;

    /// Mark a job failed with a reason, if `worker` still holds it.
    async fn fail_job(&self, job: JobId, worker: &str, error: &str) -> Result<bool, StoreError>;

    async fn job(&self, id: JobId) -> Result<Option<Job>, StoreError>;
    /// Most recent jobs first.
    async fn jobs(&self, limit: u32) -> Result<Vec<Job>, StoreError>;

    /// Call `on_job` whenever any process sharing the database queues a job, until the
    /// connection fails (an error: the caller listens again). `on_job` is also called on
    /// connecting, for jobs queued while nobody listened. A backend with one process per
    /// database (SQLite) has nobody else to hear: it never returns.
    async fn listen_for_jobs(&self, on_job: &(dyn Fn() + Send + Sync)) -> Result<(), StoreError> {
        let _ = on_job;
        std::future::pending().await
    }
}

/// Earth orientation parameters.
#[async_trait]
pub trait EopStore: Send + Sync + std::fmt::Debug + 'static {
    /// Store Earth orientation rows, replacing any stored row of the same MJD (a newer
    /// bulletin revises older predictions). Returns the rows written.
    async fn store_eop(&self, samples: &[EopSample]) -> Result<u64, StoreError>;

    /// Every stored Earth orientation row, by MJD.
    async fn eop(&self) -> Result<Vec<EopSample>, StoreError>;
}

/// The whole storage contract: what the service holds as `Arc<dyn Store>`.
pub trait Store:
    Ping + TelemetryStore + ControlPointStore + VersionStore + JobStore + EopStore
{
}

impl<T: Ping + TelemetryStore + ControlPointStore + VersionStore + JobStore + EopStore + ?Sized>
    Store for T
{
}

/// One `use crate::storage::prelude::*;` brings every storage trait's methods into scope.
pub mod prelude {
    pub use super::{
        ControlPointStore, EopStore, JobStore, Ping, Store, TelemetryStore, VersionStore,
    };
}

/// The wall clock as an [`Instant`].
pub fn now() -> Instant {
    let since_unix = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    Instant::from_unix(since_unix.as_secs() as i64, since_unix.subsec_nanos())
        .expect("the clock reads a date within ±292 years of 1900")
}

/// Copy the database `url` names to `out` (`alfe backup`): SQLite's `VACUUM INTO`, a
/// consistent snapshot while the service keeps writing. PostgreSQL is backed up with its own
/// tools; this says which and does nothing.
pub async fn backup(url: &str, out: &std::path::Path) -> Result<(), StoreError> {
    if url.starts_with("sqlite:") {
        if out.exists() {
            return Err(StoreError::Other(format!(
                "{} exists: a backup never overwrites a file",
                out.display()
            )));
        }
        SqliteStore::backup(url, out).await
    } else {
        Err(StoreError::Other(
            "a PostgreSQL database is backed up with its own tools: \
             pg_dump -Fc -f alfe.dump DATABASE_URL, and restored with pg_restore -d DATABASE_URL alfe.dump"
                .into(),
        ))
    }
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
