//! The running application: the store, the version catalog, the Earth orientation table,
//! the in-process signals and the configuration turned into domain values once, at start.
//!
//! [`App`] is what the service layer (`crate::service`) works with. `http`, `dashboard`
//! and `jobs` each hold one and call the service; none of them knows the others, and
//! `serve` wires them together.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, OnceLock, RwLock};
use std::time::Duration;

use metrics_exporter_prometheus::{PrometheusBuilder, PrometheusHandle};
use tokio::sync::Notify;

use crate::catalog::Catalog;
use crate::config::{Config, ConfigError};
use crate::domain::calibration::CalibrationParams;
use crate::domain::eop::EopTable;
use crate::domain::geolocation::{AccuracyStats, Camera};
use crate::domain::installation::Installations;
use crate::domain::versions::VersionPolicy;
use crate::domain::{Instant, Pair};
use crate::storage::{CachedStore, Store, StoreError};

/// Accuracy results kept in memory for the dashboard.
pub const ACCURACY_KEPT: usize = 50;

/// The application, cheap to clone (one `Arc`).
#[derive(Debug, Clone)]
pub struct App(Arc<Inner>);

#[derive(Debug)]
struct Inner {
    store: Arc<dyn Store>,
    config: Config,
    settings: Settings,
    catalog: Catalog,
    /// Woken when a job is queued, so an idle worker starts at once.
    jobs_queued: Notify,
    /// Woken when a calibration is stored, so the catalog refreshes at once.
    versions_changed: Notify,
    metrics: PrometheusHandle,
    /// The stored Earth orientation parameters, if any were loaded.
    eop: RwLock<Option<Arc<EopTable>>>,
    /// The newest `/v1/accuracy` results, newest first.
    recent_accuracy: Mutex<VecDeque<AccuracyRecord>>,
}

/// The configuration as the service uses it: validated and converted once.
#[derive(Debug, Clone)]
pub struct Settings {
    pub compensation: CompensationSettings,
    /// The configured camera, in the realised body frame.
    pub camera: Camera,
    /// The ground-calibrated `R_body_from_sensor` of each sensor.
    pub ground_installations: Installations,
    /// The core's parameters with the configured K and J.
    pub calibration: CalibrationParams,
    /// Half-width of the star-sensor smoothing window geolocation uses, seconds.
    pub attitude_smoothing_s: f64,
}

/// What compensation reads of the configuration.
#[derive(Debug, Clone, Copy)]
pub struct CompensationSettings {
    pub policy: VersionPolicy,
    pub inclination_deg: f64,
    pub altitude_m: f64,
    pub max_telemetry_gap_s: f64,
    pub max_orbit_gap_s: f64,
}

impl Settings {
    pub fn from_config(config: &Config) -> Result<Self, ConfigError> {
        let camera = &config.satellite.camera;
        Ok(Self {
            compensation: CompensationSettings {
                policy: config.calibration.version_policy,
                inclination_deg: config.satellite.inclination_deg,
                altitude_m: config.satellite.altitude_m,
                max_telemetry_gap_s: config.compensation.max_telemetry_gap_s,
                max_orbit_gap_s: config.compensation.max_orbit_gap_s,
            },
            camera: Camera {
                r_body_from_camera: config.camera_rotation()?.to_rotation_matrix(),
                focal_length_m: camera.focal_length_m,
                pixel_pitch_m: camera.pixel_pitch_m,
                samples: camera.samples,
                center_sample: camera.center_sample,
            },
            ground_installations: config.ground_installations()?,
            calibration: config.calibration_params(),
            attitude_smoothing_s: config.geolocation.attitude_smoothing_s,
        })
    }
}

/// One `/v1/accuracy` answer as the dashboard shows it.
#[derive(Debug, Clone, Copy)]
pub struct AccuracyRecord {
    pub at: Instant,
    pub pair: Pair,
    pub gsd_m: f64,
    pub initial: AccuracyStats,
    pub compensated: AccuracyStats,
}

impl App {
    /// The application over `store`, which gets the telemetry cache the config asks for.
    /// The stored EOP are not read yet: [`App::start`] does both.
    pub fn new(store: Arc<dyn Store>, config: Config) -> Result<Self, ConfigError> {
        let settings = Settings::from_config(&config)?;
        let hours = config.compensation.telemetry_cache_hours;
        let store: Arc<dyn Store> = if hours > 0.0 {
            Arc::new(CachedStore::new(
                store,
                hours,
                Duration::from_secs_f64(config.compensation.catalog_refresh_s),
            ))
        } else {
            store
        };
        Ok(Self(Arc::new(Inner {
            store,
            catalog: Catalog::new(config.calibration.solver),
            config,
            settings,
            jobs_queued: Notify::new(),
            versions_changed: Notify::new(),
            metrics: metrics_handle(),
            eop: RwLock::new(None),
            recent_accuracy: Mutex::new(VecDeque::new()),
        })))
    }

    /// [`App::new`], then the stored EOP and versions loaded into memory.
    pub async fn start(store: Arc<dyn Store>, config: Config) -> anyhow::Result<Self> {
        use anyhow::Context as _;
        let app = Self::new(store, config).context("the configuration")?;
        app.reload_eop().await.context("loading the stored EOP")?;
        // Before the first request: a restarted replica answers as it did before it stopped,
        // pinned versions included.
        app.catalog()
            .refresh(app.store())
            .await
            .context("loading the stored versions")?;
        Ok(app)
    }

    pub fn store(&self) -> &dyn Store {
        self.0.store.as_ref()
    }

    pub fn config(&self) -> &Config {
        &self.0.config
    }

    pub fn settings(&self) -> &Settings {
        &self.0.settings
    }

    pub fn catalog(&self) -> &Catalog {
        &self.0.catalog
    }

    pub fn metrics(&self) -> &PrometheusHandle {
        &self.0.metrics
    }

    /// Wake one idle worker: a job was queued.
    pub fn notify_job_queued(&self) {
        self.0.jobs_queued.notify_one();
    }

    /// Resolves when a job is queued in this process.
    pub async fn job_queued(&self) {
        self.0.jobs_queued.notified().await;
    }

    /// Wake the catalog refresher: a calibration was stored.
    pub fn notify_versions_changed(&self) {
        self.0.versions_changed.notify_waiters();
    }

    /// Resolves when this process stores a calibration.
    pub async fn versions_changed(&self) {
        self.0.versions_changed.notified().await;
    }

    /// The Earth orientation table in use, if any.
    pub fn eop_table(&self) -> Option<Arc<EopTable>> {
        self.0.eop.read().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// Load the stored EOP rows into memory (at start, and after an upload).
    pub async fn reload_eop(&self) -> Result<(), StoreError> {
        let rows = self.store().eop().await?;
        let table = if rows.len() >= 2 {
            EopTable::from_samples(rows)
                .map(Arc::new)
                .map_err(|e| StoreError::Corrupt(format!("stored EOP: {e}")))?
                .into()
        } else {
            None
        };
        *self.0.eop.write().unwrap_or_else(|e| e.into_inner()) = table;
        Ok(())
    }

    /// Remember an accuracy result (the newest [`ACCURACY_KEPT`]).
    pub fn record_accuracy(&self, record: AccuracyRecord) {
        let mut kept = self
            .0
            .recent_accuracy
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        kept.push_front(record);
        kept.truncate(ACCURACY_KEPT);
    }

    /// The remembered accuracy results, newest first.
    pub fn accuracy_records(&self) -> Vec<AccuracyRecord> {
        let kept = self
            .0
            .recent_accuracy
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        kept.iter().copied().collect()
    }
}

/// The process-wide Prometheus recorder (one per process, shared by every app in it).
fn metrics_handle() -> PrometheusHandle {
    static HANDLE: OnceLock<PrometheusHandle> = OnceLock::new();
    HANDLE
        .get_or_init(|| {
            let latency_buckets = [
                0.000_1, 0.000_25, 0.000_5, 0.001, 0.002_5, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25,
                0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 300.0,
            ];
            let recorder = PrometheusBuilder::new()
                .set_buckets(&latency_buckets)
                .expect("non-empty buckets")
                .build_recorder();
            let handle = recorder.handle();
            // Another recorder may already be installed (tests build many apps); the
            // handle then renders this one, which stays empty, rather than failing.
            let _ = metrics::set_global_recorder(recorder);
            handle
        })
        .clone()
}
