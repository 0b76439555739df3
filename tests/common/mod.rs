//! Shared by the integration tests: fresh databases on both backends and a real
//! service on a loopback port.

#![allow(dead_code, reason = "each test binary uses a different part")]

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use sqlx::Connection;

use alfe::app::App;
use alfe::config::Config;
use alfe::domain::Instant;
use alfe::serve::Background;
use reqwest::StatusCode;
use serde_json::{Value, json};

pub const DEFAULT_POSTGRES_URL: &str = "postgres://postgres@127.0.0.1:5432/test";

static UNIQUE: AtomicU64 = AtomicU64::new(0);

/// A name no other test, run or concurrent process uses.
pub fn unique_name(prefix: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default()
        .as_nanos();
    format!(
        "{prefix}_{}_{}_{}",
        std::process::id(),
        UNIQUE.fetch_add(1, Ordering::Relaxed),
        nanos % 1_000_000_000
    )
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    Sqlite,
    Postgres,
}

/// A fresh, empty database and how to remove it.
#[derive(Debug)]
pub enum Database {
    Sqlite(PathBuf),
    Postgres { base: String, schema: String },
}

impl Database {
    pub async fn fresh(backend: Backend) -> Self {
        match backend {
            Backend::Sqlite => Database::Sqlite(
                std::env::temp_dir().join(format!("{}.db", unique_name("alfe_test"))),
            ),
            Backend::Postgres => {
                let base = std::env::var("ALFE_TEST_POSTGRES_URL")
                    .unwrap_or_else(|_| DEFAULT_POSTGRES_URL.to_owned());
                let schema = unique_name("alfe_test");
                let mut admin = sqlx::PgConnection::connect(&base)
                    .await
                    .unwrap_or_else(|e| {
                        panic!(
                            "these tests run against a real PostgreSQL, but {base} is unreachable \
                         ({e}); start it (scripts/test.sh does) or set ALFE_TEST_POSTGRES_URL"
                        )
                    });
                sqlx::raw_sql(sqlx::AssertSqlSafe(format!("CREATE SCHEMA {schema}")))
                    .execute(&mut admin)
                    .await
                    .unwrap_or_else(|e| panic!("creating schema {schema}: {e}"));
                let _ = admin.close().await;
                Database::Postgres { base, schema }
            }
        }
    }

    pub fn url(&self) -> String {
        match self {
            Database::Sqlite(path) => format!("sqlite://{}?mode=rwc", path.display()),
            Database::Postgres { base, schema } => {
                let separator = if base.contains('?') { '&' } else { '?' };
                format!("{base}{separator}options=-c%20search_path%3D{schema}")
            }
        }
    }

    pub async fn drop_it(self) {
        match self {
            Database::Sqlite(path) => {
                for suffix in ["", "-wal", "-shm"] {
                    let mut file = path.clone().into_os_string();
                    file.push(suffix);
                    let _ = std::fs::remove_file(file);
                }
            }
            Database::Postgres { base, schema } => {
                if let Ok(mut admin) = sqlx::PgConnection::connect(&base).await {
                    let drop = format!("DROP SCHEMA IF EXISTS {schema} CASCADE");
                    let _ = sqlx::raw_sql(sqlx::AssertSqlSafe(drop))
                        .execute(&mut admin)
                        .await;
                    let _ = admin.close().await;
                }
            }
        }
    }
}

/// Store a calibration outside any job, as the offline tools of a test do: through a store
/// of its own on `database`, which the service under test notices as another replica's.
pub async fn save_calibration(
    database: &Database,
    calibration: &alfe::storage::NewCalibration,
) -> alfe::storage::SavedCalibration {
    let url = database.url();
    match database {
        Database::Sqlite(_) => {
            let store = alfe::storage::SqliteStore::connect(&url).await.unwrap();
            let saved = store.save_calibration(calibration).await.unwrap();
            store.close().await;
            saved
        }
        Database::Postgres { .. } => {
            let store = alfe::storage::PgStore::connect(&url).await.unwrap();
            let saved = store.save_calibration(calibration).await.unwrap();
            store.close().await;
            saved
        }
    }
}

pub const ADMIN_TOKEN: &str = "admin-secret";

/// A running service on a loopback port, with its background loops.
pub struct TestApp {
    pub base: String,
    pub client: reqwest::Client,
    pub state: App,
    service: Background,
}

impl TestApp {
    /// Serve `config` (its database URL replaced by `database`'s), polling for jobs and
    /// versions faster than the defaults.
    pub async fn spawn(mut config: Config, database: &Database) -> Self {
        config.jobs.poll_interval_s = 0.2;
        config.compensation.catalog_refresh_s = 0.5;
        Self::spawn_as_configured(config, database).await
    }

    /// Serve `config` with its own poll intervals.
    pub async fn spawn_as_configured(mut config: Config, database: &Database) -> Self {
        config.database.url = database.url();
        config.server.listen = "127.0.0.1:0".into();
        if config.auth.admin_token.is_empty() {
            config.auth.admin_token = ADMIN_TOKEN.into();
        }
        let service = Background::start(config)
            .await
            .unwrap_or_else(|e| panic!("starting the service on {}: {e:#}", database.url()));
        Self {
            base: service.base.clone(),
            client: reqwest::Client::new(),
            state: service.app.clone(),
            service,
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    pub async fn stop(self) {
        self.service.stop().await.expect("stopping the service");
    }
}

pub async fn post_body(app: &TestApp, path: &str, body: Vec<u8>) -> (StatusCode, Value) {
    let response = app
        .client
        .post(app.url(path))
        .header("content-type", "application/json")
        .body(body)
        .send()
        .await
        .unwrap();
    let status = response.status();
    (status, response.json().await.unwrap_or(Value::Null))
}

pub async fn post_json(
    app: &TestApp,
    path: &str,
    body: &Value,
    token: Option<&str>,
) -> (StatusCode, Value) {
    let mut request = app.client.post(app.url(path)).json(body);
    if let Some(token) = token {
        request = request.bearer_auth(token);
    }
    let response = request.send().await.unwrap();
    let status = response.status();
    (status, response.json().await.unwrap_or(Value::Null))
}

pub async fn get_json(app: &TestApp, path: &str, token: Option<&str>) -> (StatusCode, Value) {
    let mut request = app.client.get(app.url(path));
    if let Some(token) = token {
        request = request.bearer_auth(token);
    }
    let response = request.send().await.unwrap();
    let status = response.status();
    (status, response.json().await.unwrap_or(Value::Null))
}

/// Queue a recalibration and wait until it succeeds; the finished job.
pub async fn recalibrate(app: &TestApp, start: Instant, end: Instant) -> Value {
    recalibrate_within(app, start, end, 120).await
}

/// [`recalibrate`], waiting up to `timeout_s`.
pub async fn recalibrate_within(
    app: &TestApp,
    start: Instant,
    end: Instant,
    timeout_s: u64,
) -> Value {
    let (status, job) = post_json(
        app,
        "/v1/admin/recalibrations",
        &json!({"start": start.to_string(), "end": end.to_string()}),
        Some(ADMIN_TOKEN),
    )
    .await;
    assert_eq!(status, StatusCode::ACCEPTED, "{job}");
    let id = job["job_id"].as_str().unwrap().to_owned();
    for _ in 0..timeout_s * 5 {
        let (status, job) = get_json(
            app,
            &format!("/v1/admin/recalibrations/{id}"),
            Some(ADMIN_TOKEN),
        )
        .await;
        assert_eq!(status, StatusCode::OK);
        match job["status"].as_str().unwrap() {
            "succeeded" => return job,
            "failed" => panic!("recalibration failed: {job}"),
            _ => tokio::time::sleep(Duration::from_millis(200)).await,
        }
    }
    panic!("recalibration did not finish in {timeout_s} s");
}

/// POST a simulated span's orbit, then its star samples, in the batches `alfe simulate`
/// writes, asserting each is stored; batch ids start with `prefix`.
pub async fn ingest_span(
    app: &TestApp,
    span: &alfe::domain::simulator::SimulatedSpan,
    prefix: &str,
) {
    use alfe::files::BATCH_SIZE;
    use alfe::wire::{OrbitBatchDto, OrbitSampleDto, StarBatchDto, StarSampleDto};
    for (k, chunk) in span.orbit_samples.chunks(BATCH_SIZE).enumerate() {
        let body = serde_json::to_vec(&OrbitBatchDto {
            batch_id: format!("{prefix}-orbit-{k}"),
            frame: "J2000".into(),
            samples: chunk.iter().map(OrbitSampleDto::from).collect(),
        })
        .unwrap();
        let (status, answer) = post_body(app, "/v1/telemetry/orbit", body).await;
        assert_eq!(status, StatusCode::OK, "{answer}");
    }
    for (k, chunk) in span.star_samples.chunks(BATCH_SIZE).enumerate() {
        let body = serde_json::to_vec(&StarBatchDto {
            batch_id: format!("{prefix}-star-{k}"),
            samples: chunk.iter().map(StarSampleDto::from).collect(),
        })
        .unwrap();
        let (status, answer) = post_body(app, "/v1/telemetry/star-sensors", body).await;
        assert_eq!(status, StatusCode::OK, "{answer}");
    }
}

/// A piecewise Fourier model fitted to a smooth synthetic LFE of amplitude `scale` (arcsec).
pub fn fourier_model(scale: f64) -> alfe::domain::model::SpatialModel {
    use alfe::domain::model::{FourierConfig, PiecewiseFourier, SpatialModel};
    use alfe::domain::rotation::YawRollPitch;
    let u: Vec<f64> = (0..2_000).map(|i| i as f64 * 0.18).collect();
    let values: Vec<YawRollPitch> = u
        .iter()
        .map(|&u| {
            let r = u.to_radians();
            YawRollPitch {
                yaw: scale * r.sin(),
                roll: scale * 0.5 * (2.0 * r).cos() + 0.1,
                pitch: -scale * 0.25 * (3.0 * r).sin(),
            }
        })
        .collect();
    let config = FourierConfig {
        segments: 4,
        harmonics: 2,
        ..FourierConfig::default()
    };
    SpatialModel::from(
        PiecewiseFourier::fit(&u, &values, &config).unwrap_or_else(|e| panic!("fit: {e}")),
    )
}
