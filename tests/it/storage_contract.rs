//! The storage contract (`alfe::storage::Store`), written once and run against both backends.
//!
//! Each `check_*` function takes a `&dyn Store` (and, for what only tests call, the backend's
//! [`Direct`] methods) and states one part of the contract; the
//! `contract!` macro instantiates every check for SQLite (a fresh temporary file), for
//! PostgreSQL (a fresh schema in the database `ALFE_TEST_POSTGRES_URL` names, default
//! `postgres://postgres@127.0.0.1:5432/test`), for PostgreSQL reading every window from its
//! packed star-sample blocks, and for SQLite behind the telemetry cache. The PostgreSQL suites
//! never skip: an unreachable server fails every test with a message saying so.
//!
//! `cargo test --test storage_contract -- --ignored --nocapture` also runs a rough ingest
//! throughput measurement per backend.

use std::sync::Arc;
use std::time::Duration;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use sqlx::Connection;

use alfe::domain::calibration::ModelFamily;
use alfe::domain::lifecycle::VersionStatus;
use alfe::domain::{Instant, OrbitSample, Pair, PerSensor, Sensor, StarSample};
use alfe::storage::prelude::*;
use alfe::storage::{
    Batch, CachedStore, IngestOutcome, InstallationId, JobId, JobRequest, JobStatus, ModelId,
    ModelVersion, NewCalibration, NewInstallation, NewModel, PgStore, SavedCalibration,
    SqliteStore, StoreError,
};

mod absolute;
mod control_points;
use absolute::*;
use control_points::*;

// ---------------------------------------------------------------------------------------------
// Backends

use crate::common;

use crate::common::{Database, fourier_model, unique_name};

/// A store under test, and the fresh database it lives in.
enum Backend {
    Sqlite(Arc<SqliteStore>, Database),
    Postgres(Arc<PgStore>, Database),
    /// SQLite behind the telemetry cache, checking the telemetry stamp on every read: it
    /// must answer exactly as the store it wraps.
    CachedSqlite(Arc<SqliteStore>, Arc<CachedStore>, Database),
}

impl Backend {
    async fn sqlite() -> Self {
        let database = Database::fresh(common::Backend::Sqlite).await;
        let url = database.url();
        let store = SqliteStore::connect(&url)
            .await
            .unwrap_or_else(|e| panic!("opening {url}: {e}"));
        Backend::Sqlite(Arc::new(store), database)
    }

    async fn postgres() -> Self {
        Self::postgres_with(|store| store).await
    }

    /// PostgreSQL reading every window, however short, from its packed blocks.
    async fn postgres_blocks() -> Self {
        Self::postgres_with(|store| store.reading_blocks_from(0.0)).await
    }

    async fn postgres_with(configure: impl FnOnce(PgStore) -> PgStore) -> Self {
        let database = Database::fresh(common::Backend::Postgres).await;
        let url = database.url();
        let store = PgStore::connect(&url)
            .await
            .unwrap_or_else(|e| panic!("connecting to {url}: {e}"));
        Backend::Postgres(Arc::new(configure(store)), database)
    }

    async fn cached_sqlite() -> Self {
        let Backend::Sqlite(inner, database) = Self::sqlite().await else {
            unreachable!()
        };
        let cached = CachedStore::new(inner.clone(), 4.0, Duration::ZERO);
        Backend::CachedSqlite(inner, Arc::new(cached), database)
    }

    fn store(&self) -> Arc<dyn Store> {
        match self {
            Backend::Sqlite(store, _) => store.clone(),
            Backend::Postgres(store, _) => store.clone(),
            Backend::CachedSqlite(_, cached, _) => cached.clone(),
        }
    }

    async fn cleanup(self) {
        match self {
            Backend::Sqlite(store, database) => {
                store.close().await;
                database.drop_it().await;
            }
            Backend::Postgres(store, database) => {
                store.close().await;
                database.drop_it().await;
            }
            Backend::CachedSqlite(store, _, database) => {
                store.close().await;
                database.drop_it().await;
            }
        }
    }
}

/// What only tests call: inherent methods of the backends, outside the `Store` traits. The
/// cache reaches them on the SQLite store it wraps (it always passed them through).
#[async_trait::async_trait]
trait Direct: Send + Sync {
    async fn save_calibration(&self, calibration: &NewCalibration) -> SavedCalibration;
    async fn star_samples_around(
        &self,
        sensor: Sensor,
        t: Instant,
        max_gap_s: f64,
    ) -> (Option<StarSample>, Option<StarSample>);
    async fn orbit_samples_around(&self, t: Instant, n: u32, max_gap_s: f64) -> Vec<OrbitSample>;
}

macro_rules! direct {
    ($store:ty) => {
        #[async_trait::async_trait]
        impl Direct for $store {
            async fn save_calibration(&self, calibration: &NewCalibration) -> SavedCalibration {
                <$store>::save_calibration(self, calibration).await.unwrap()
            }
            async fn star_samples_around(
                &self,
                sensor: Sensor,
                t: Instant,
                max_gap_s: f64,
            ) -> (Option<StarSample>, Option<StarSample>) {
                <$store>::star_samples_around(self, sensor, t, max_gap_s)
                    .await
                    .unwrap()
            }
            async fn orbit_samples_around(
                &self,
                t: Instant,
                n: u32,
                max_gap_s: f64,
            ) -> Vec<OrbitSample> {
                <$store>::orbit_samples_around(self, t, n, max_gap_s)
                    .await
                    .unwrap()
            }
        }
    };
}

direct!(SqliteStore);
direct!(PgStore);

impl Backend {
    fn direct(&self) -> Arc<dyn Direct> {
        match self {
            Backend::Sqlite(store, _) | Backend::CachedSqlite(store, _, _) => store.clone(),
            Backend::Postgres(store, _) => store.clone(),
        }
    }
}

/// Run one check on a fresh store, clean up even when it panics, then report the panic.
async fn run<F, Fut>(backend: Backend, check: F)
where
    F: FnOnce(Arc<dyn Store>, Arc<dyn Direct>) -> Fut,
    Fut: std::future::Future<Output = ()> + Send + 'static,
{
    let outcome = tokio::spawn(check(backend.store(), backend.direct())).await;
    backend.cleanup().await;
    if let Err(error) = outcome {
        std::panic::resume_unwind(error.into_panic());
    }
}

macro_rules! suite {
    ($backend:ident: $($check:ident),*; direct: $($direct_check:ident),*) => {
        mod $backend {
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn $check() {
                    let backend = super::Backend::$backend().await;
                    super::run(backend, |store, _| async move { super::$check(&*store).await })
                        .await;
                }
            )*
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn $direct_check() {
                    let backend = super::Backend::$backend().await;
                    super::run(backend, |store, direct| async move {
                        super::$direct_check(&*store, &*direct).await
                    })
                    .await;
                }
            )*
        }
    };
}

macro_rules! contract {
    ($($check:ident),* $(,)?; direct: $($direct_check:ident),* $(,)?) => {
        suite!(sqlite: $($check),*; direct: $($direct_check),*);
        suite!(postgres: $($check),*; direct: $($direct_check),*);
        suite!(postgres_blocks: $($check),*; direct: $($direct_check),*);
        suite!(cached_sqlite: $($check),*; direct: $($direct_check),*);
    };
}

contract!(
    check_ping,
    check_ingest_round_trip,
    check_duplicates_counted,
    check_conflicting_samples_refused,
    check_replay_writes_nothing,
    check_empty_batch,
    check_batch_is_all_or_nothing,
    check_concurrent_same_batch_id,
    check_concurrent_overlapping_batches,
    check_sparse_batch_over_stored_range,
    check_coverage_per_day,
    check_telemetry_stamp_changes_with_each_batch,
    check_reads_see_every_committed_batch,
    check_eop_rows_are_replaced_by_mjd,
    check_unknown_ids,
    check_enqueue_idempotent_while_pending,
    check_claim_exclusive,
    check_lease_expiry_reclaims,
    check_max_attempts_fails_job,
    check_lost_lease_completes_nothing,
    check_fail_job,
    check_jobs_listing,
    check_control_points_round_trip,
    check_absolute_versions_are_stored_with_their_job,
    check_absolute_flag_tells_jobs_apart,
    check_control_point_replay_and_conflict,
    check_control_point_duplicates,
    check_control_point_conflicts;
    direct:
    check_star_samples_around,
    check_orbit_samples_around,
    check_models_and_installations,
    check_versions_stamp_changes_with_each_calibration,
    check_status_changes_are_all_or_nothing_and_logged,
    check_retention_drops_whole_days_and_nothing_else,
);

// ---------------------------------------------------------------------------------------------
// Data

fn utc(text: &str) -> Instant {
    text.parse()
        .unwrap_or_else(|e| panic!("test time {text}: {e}"))
}

/// A deterministic unit quaternion for index `k` (normalised, as the service stores them).
fn quaternion(k: usize) -> UnitQuaternion<f64> {
    let k = k as f64;
    UnitQuaternion::from_quaternion(Quaternion::new(
        0.9 + 0.01 * (k * 0.37).sin(),
        0.1 * (k * 0.11).cos(),
        -0.2 + 0.003 * k.sqrt(),
        0.3 * (k * 0.05).sin(),
    ))
}

/// `count` samples of each sensor every `step_s` from `start`; every 7th sample is invalid.
fn star_samples(start: Instant, count: usize, step_s: f64) -> Vec<StarSample> {
    let mut samples = Vec::with_capacity(3 * count);
    for i in 0..count {
        for sensor in Sensor::ALL {
            let k = 3 * i + sensor.index();
            samples.push(StarSample {
                sensor,
                t: start.plus_seconds(i as f64 * step_s),
                q_j2000_from_sensor: quaternion(k),
                valid: k % 7 != 3,
            });
        }
    }
    samples
}

fn star(sensor: Sensor, t: Instant, valid: bool, k: usize) -> StarSample {
    StarSample {
        sensor,
        t,
        q_j2000_from_sensor: quaternion(k),
        valid,
    }
}

fn orbit_samples(start: Instant, count: usize, step_s: f64) -> Vec<OrbitSample> {
    (0..count)
        .map(|i| {
            let phase = i as f64 * 1.1e-3;
            OrbitSample {
                t: start.plus_seconds(i as f64 * step_s),
                position_m: Vector3::new(
                    7.078e6 * phase.cos(),
                    7.078e6 * phase.sin(),
                    1.0e3 * phase,
                ),
                velocity_mps: Vector3::new(-7.5e3 * phase.sin(), 7.5e3 * phase.cos(), 0.5),
            }
        })
        .collect()
}

fn sorted_star(mut samples: Vec<StarSample>) -> Vec<StarSample> {
    samples.sort_by_key(|s| (s.t, s.sensor));
    samples
}

fn calibration(epoch: Instant, scale: f64) -> NewCalibration {
    let window_start = epoch.plus_seconds(-43_200.0);
    let window_end = epoch.plus_seconds(43_200.0);
    let installation = NewInstallation {
        epoch,
        window_start,
        window_end,
        q_body_from_sensor: PerSensor {
            ss1: quaternion(1),
            ss2: quaternion(2),
            ss3: quaternion(3),
        },
        correction_arcsec: PerSensor {
            ss1: 12.5 * scale,
            ss2: 3.25,
            ss3: 0.125,
        },
    };
    let models = Pair::NON_REFERENCE
        .into_iter()
        .enumerate()
        .map(|(i, pair)| {
            let model = fourier_model(scale * (1.0 + i as f64));
            let fourier = fourier_model(scale * (1.0 + i as f64) + 0.5);
            NewModel {
                pair,
                epoch,
                window_start,
                window_end,
                segments: 4,
                harmonics: 2,
                family: ModelFamily::PiecewiseFourier,
                residual_arcsec: *model.fit_residuals(),
                fourier_residual_arcsec: *fourier.fit_residuals(),
                model,
                fourier,
            }
        })
        .collect();
    NewCalibration {
        installation,
        models,
        absolute: None,
        absolute_skipped: None,
        status: VersionStatus::Active,
        checks: Vec::new(),
    }
}

fn request(day: &str) -> JobRequest {
    let start = utc(day);
    JobRequest {
        start,
        end: start.plus_seconds(86_400.0),
        segments: 20,
        harmonics: 8,
        absolute: true,
    }
}

// ---------------------------------------------------------------------------------------------
// Ingest and reads

async fn check_ping(store: &dyn Store) {
    store.ping().await.expect("ping");
}

async fn check_ingest_round_trip(store: &dyn Store) {
    let start = utc("2022-01-02T03:46:10.234Z");
    let stars = star_samples(start, 240, 0.25);
    let outcome = store
        .ingest_star_batch(Batch::new("s-1", &stars))
        .await
        .unwrap();
    assert_eq!(
        (outcome.accepted, outcome.duplicates, outcome.replayed),
        (720, 0, false)
    );
    let end = start.plus_seconds(239.0 * 0.25);
    let back = store.star_samples(start, end).await.unwrap();
    assert_eq!(
        back,
        sorted_star(stars.clone()),
        "exact values, ordered by (t, sensor)"
    );

    // Both ends are inclusive.
    let one = start.plus_seconds(10.0);
    let at_one = store.star_samples(one, one).await.unwrap();
    assert_eq!(at_one.len(), 3);
    assert!(at_one.iter().all(|s| s.t == one));
    assert!(
        store
            .star_samples(end.plus_seconds(1e-9), end.plus_seconds(60.0))
            .await
            .unwrap()
            .is_empty()
    );

    let orbit = orbit_samples(start, 120, 1.0);
    let outcome = store
        .ingest_orbit_batch(Batch::new("o-1", &orbit))
        .await
        .unwrap();
    assert_eq!((outcome.accepted, outcome.duplicates), (120, 0));
    let back = store
        .orbit_samples(start, start.plus_seconds(119.0))
        .await
        .unwrap();
    assert_eq!(back, orbit);
    let middle = store
        .orbit_samples(start.plus_seconds(10.0), start.plus_seconds(12.0))
        .await
        .unwrap();
    assert_eq!(middle, orbit[10..=12].to_vec());
}

async fn check_duplicates_counted(store: &dyn Store) {
    let start = utc("2022-03-01T00:00:00Z");
    let first: Vec<StarSample> = (0..10)
        .map(|i| star(Sensor::Ss1, start.plus_seconds(i as f64), true, i))
        .collect();
    assert_eq!(
        store
            .ingest_star_batch(Batch::new("d-1", &first))
            .await
            .unwrap()
            .accepted,
        10
    );

    // 5 already stored, 5 new, one new key sent twice, one stored key repeated, each with
    // the same values: 5 new, 7 duplicates.
    let mut second: Vec<StarSample> = first[5..].to_vec();
    let fresh: Vec<StarSample> = (10..15)
        .map(|i| star(Sensor::Ss1, start.plus_seconds(i as f64), true, i))
        .collect();
    second.extend(&fresh);
    second.push(fresh[0]);
    second.push(first[0]);
    let outcome = store
        .ingest_star_batch(Batch::new("d-2", &second))
        .await
        .unwrap();
    assert_eq!(
        (outcome.accepted, outcome.duplicates, outcome.replayed),
        (5, 7, false)
    );
    let stored = store
        .star_samples(start, start.plus_seconds(100.0))
        .await
        .unwrap();
    assert_eq!(stored.len(), 15);
    assert_eq!(stored[10], fresh[0]);

    // The same time on another sensor is a different key.
    let other = [star(Sensor::Ss2, start, true, 1)];
    assert_eq!(
        store
            .ingest_star_batch(Batch::new("d-3", &other))
            .await
            .unwrap()
            .accepted,
        1
    );

    let orbit = orbit_samples(start, 10, 1.0);
    store
        .ingest_orbit_batch(Batch::new("od-1", &orbit[..6]))
        .await
        .unwrap();
    let mut again = orbit[4..].to_vec();
    again.push(orbit[9]);
    let outcome = store
        .ingest_orbit_batch(Batch::new("od-2", &again))
        .await
        .unwrap();
    assert_eq!((outcome.accepted, outcome.duplicates), (4, 3));
    assert_eq!(
        store
            .orbit_samples(start, start.plus_seconds(100.0))
            .await
            .unwrap(),
        orbit
    );
}

/// The indices and fields of a [`StoreError::SampleConflict`], or a panic.
fn conflicts(
    error: Result<IngestOutcome, StoreError>,
) -> Vec<(usize, &'static str, Option<usize>)> {
    match error {
        Err(StoreError::SampleConflict(found)) => found
            .into_iter()
            .map(|c| (c.index, c.field, c.earlier))
            .collect(),
        other => panic!("expected a sample conflict, got {other:?}"),
    }
}

async fn check_conflicting_samples_refused(store: &dyn Store) {
    let start = utc("2022-03-05T00:00:00Z");
    let first = star_samples(start, 10, 1.0);
    store
        .ingest_star_batch(Batch::new("c-1", &first))
        .await
        .unwrap();
    let window = (start, start.plus_seconds(100.0));
    let coverage = store.coverage(window.0, window.1).await.unwrap();

    // New samples, a stored one turned by 180° (-q: the same rotation, another quaternion),
    // a stored one with its validity flipped, a stored one re-sent as it is, and a new key
    // sent twice with other values: three conflicts, nothing stored.
    let fresh = star_samples(start.plus_seconds(50.0), 4, 1.0);
    let mut turned = first[4];
    turned.q_j2000_from_sensor =
        UnitQuaternion::new_unchecked(-*turned.q_j2000_from_sensor.quaternion());
    let mut flipped = first[8];
    flipped.valid = !flipped.valid;
    let mut repeat = fresh[2];
    repeat.q_j2000_from_sensor = quaternion(999);
    let mut second = fresh.clone();
    second.extend([turned, first[9], flipped, repeat]);
    let error = store.ingest_star_batch(Batch::new("c-2", &second)).await;
    assert_eq!(
        conflicts(error),
        [
            (12, "q_j2000_from_sensor", None),
            (14, "valid", None),
            (15, "q_j2000_from_sensor", Some(2)),
        ]
    );
    assert_eq!(
        store.star_samples(window.0, window.1).await.unwrap(),
        sorted_star(first.clone())
    );
    assert_eq!(store.coverage(window.0, window.1).await.unwrap(), coverage);
    // The refused batch left no id behind: its corrected version is stored, not replayed.
    second.truncate(fresh.len());
    second.push(first[9]);
    let outcome = store
        .ingest_star_batch(Batch::new("c-2", &second))
        .await
        .unwrap();
    assert_eq!(
        (outcome.accepted, outcome.duplicates, outcome.replayed),
        (12, 1, false)
    );
    // A signed zero is the same number: a duplicate, as it is the same digest.
    let zero = start.plus_seconds(90.0);
    let axis =
        |x: f64| UnitQuaternion::new_unchecked(Quaternion::new(0.0, x, 0.0, 1.0).normalize());
    let mut signed = star(Sensor::Ss3, zero, true, 0);
    signed.q_j2000_from_sensor = axis(0.0);
    store
        .ingest_star_batch(Batch::new("c-3", &[signed]))
        .await
        .unwrap();
    signed.q_j2000_from_sensor = axis(-0.0);
    let outcome = store
        .ingest_star_batch(Batch::new("c-4", &[signed]))
        .await
        .unwrap();
    assert_eq!((outcome.accepted, outcome.duplicates), (0, 1));

    let orbit = orbit_samples(start, 10, 1.0);
    store
        .ingest_orbit_batch(Batch::new("oc-1", &orbit[..6]))
        .await
        .unwrap();
    let mut moved = orbit[3];
    moved.position_m.z += 1e-9;
    let mut faster = orbit[5];
    faster.velocity_mps.x = -faster.velocity_mps.x;
    let error = store
        .ingest_orbit_batch(Batch::new("oc-2", &[orbit[6], moved, orbit[4], faster]))
        .await;
    assert_eq!(
        conflicts(error),
        [(1, "position_m", None), (3, "velocity_mps", None)]
    );
    assert_eq!(
        store.orbit_samples(window.0, window.1).await.unwrap(),
        orbit[..6]
    );
}

async fn check_replay_writes_nothing(store: &dyn Store) {
    let start = utc("2022-03-02T00:00:00Z");
    let batch = star_samples(start, 20, 1.0);
    let first = store
        .ingest_star_batch(Batch::new("r-1", &batch))
        .await
        .unwrap();
    assert_eq!((first.accepted, first.replayed), (60, false));

    // The same id with the same samples: a replay, nothing new stored.
    let replay = store
        .ingest_star_batch(Batch::new("r-1", &batch))
        .await
        .unwrap();
    assert_eq!(
        (replay.accepted, replay.duplicates, replay.replayed),
        (0, 0, true)
    );
    // The same id with other samples (or the same ones reordered, or one changed):
    // refused, and none of them stored.
    let other = star_samples(start.plus_seconds(1_000.0), 20, 1.0);
    let mut reordered = batch.clone();
    reordered.swap(0, 1);
    let mut changed = batch.clone();
    changed[7].valid = !changed[7].valid;
    for refused in [&other, &reordered, &changed] {
        let error = store.ingest_star_batch(Batch::new("r-1", refused)).await;
        assert!(
            matches!(&error, Err(StoreError::BatchConflict(id)) if id == "r-1"),
            "{error:?}"
        );
    }
    let stored = store
        .star_samples(start, start.plus_seconds(5_000.0))
        .await
        .unwrap();
    assert_eq!(stored, sorted_star(batch.clone()));
    // The refusals left the batch as it was: its re-send is still a replay.
    assert!(
        store
            .ingest_star_batch(Batch::new("r-1", &batch))
            .await
            .unwrap()
            .replayed
    );

    let orbit = orbit_samples(start, 5, 1.0);
    assert!(
        !store
            .ingest_orbit_batch(Batch::new("or-1", &orbit))
            .await
            .unwrap()
            .replayed
    );
    let replay = store
        .ingest_orbit_batch(Batch::new("or-1", &orbit))
        .await
        .unwrap();
    assert_eq!((replay.accepted, replay.replayed), (0, true));
    let moved = orbit_samples(start.plus_seconds(100.0), 5, 1.0);
    let error = store.ingest_orbit_batch(Batch::new("or-1", &moved)).await;
    assert!(
        matches!(&error, Err(StoreError::BatchConflict(id)) if id == "or-1"),
        "{error:?}"
    );
    // A converted batch is known by the digest of what was received.
    let received = alfe::storage::BatchDigest::tagged(b"as received", &moved);
    let error = store
        .ingest_orbit_batch(Batch::converted("or-1", received, &orbit))
        .await;
    assert!(
        matches!(error, Err(StoreError::BatchConflict(_))),
        "{error:?}"
    );
    assert_eq!(
        store
            .orbit_samples(start, start.plus_seconds(1_000.0))
            .await
            .unwrap(),
        orbit
    );

    // Batch ids are per kind: an orbit upload may reuse the id of its star upload.
    let shared_id = store
        .ingest_orbit_batch(Batch::new(
            "r-1",
            &orbit_samples(start.plus_seconds(500.0), 5, 1.0),
        ))
        .await
        .unwrap();
    assert_eq!((shared_id.accepted, shared_id.replayed), (5, false));
}

async fn check_empty_batch(store: &dyn Store) {
    let outcome = store
        .ingest_star_batch(Batch::new("e-1", &[]))
        .await
        .unwrap();
    assert_eq!(
        (outcome.accepted, outcome.duplicates, outcome.replayed),
        (0, 0, false)
    );
    assert!(
        store
            .ingest_star_batch(Batch::new("e-1", &[]))
            .await
            .unwrap()
            .replayed
    );
}

async fn check_batch_is_all_or_nothing(store: &dyn Store) {
    let start = utc("2022-03-03T00:00:00Z");
    let good = star_samples(start, 1_000, 0.25);
    let whole = (start, start.plus_seconds(1_000.0));

    // A sample the database refuses (a quaternion far from unit) in the middle of the batch.
    let mut bad = good.clone();
    bad[1_500].q_j2000_from_sensor =
        UnitQuaternion::new_unchecked(Quaternion::new(2.0, 0.0, 0.0, 0.0));
    let error = store.ingest_star_batch(Batch::new("a-1", &bad)).await;
    assert!(
        matches!(error, Err(StoreError::Other(_))),
        "a refused sample fails the batch: {error:?}"
    );
    assert!(
        store
            .star_samples(whole.0, whole.1)
            .await
            .unwrap()
            .is_empty()
    );
    assert!(
        store.coverage(whole.0, whole.1).await.unwrap().is_empty(),
        "no coverage counted for a failed batch"
    );

    // A non-finite component fails the same way.
    let mut nan = good.clone();
    nan[2_999].q_j2000_from_sensor =
        UnitQuaternion::new_unchecked(Quaternion::new(f64::NAN, 0.0, 0.0, 0.0));
    assert!(
        store
            .ingest_star_batch(Batch::new("a-1", &nan))
            .await
            .is_err()
    );
    assert!(
        store
            .star_samples(whole.0, whole.1)
            .await
            .unwrap()
            .is_empty()
    );

    // The batch id was not recorded: the corrected batch is stored in full.
    let outcome = store
        .ingest_star_batch(Batch::new("a-1", &good))
        .await
        .unwrap();
    assert_eq!((outcome.accepted, outcome.replayed), (3_000, false));

    let mut orbit = orbit_samples(start, 50, 1.0);
    orbit[25].position_m.y = f64::INFINITY;
    assert!(
        store
            .ingest_orbit_batch(Batch::new("ao-1", &orbit))
            .await
            .is_err()
    );
    assert!(
        store
            .orbit_samples(whole.0, whole.1)
            .await
            .unwrap()
            .is_empty()
    );
    orbit[25].position_m.y = 1.0;
    let outcome = store
        .ingest_orbit_batch(Batch::new("ao-1", &orbit))
        .await
        .unwrap();
    assert_eq!((outcome.accepted, outcome.replayed), (50, false));
}

async fn check_concurrent_same_batch_id(store: &dyn Store) {
    let start = utc("2022-03-04T00:00:00Z");
    for round in 0..5 {
        let id = format!("race-{round}");
        let batch = star_samples(start.plus_seconds(round as f64 * 10_000.0), 2_000, 0.25);
        let (a, b) = tokio::join!(
            store.ingest_star_batch(Batch::new(&id, &batch)),
            store.ingest_star_batch(Batch::new(&id, &batch))
        );
        let (a, b) = (a.unwrap(), b.unwrap());
        assert!(
            a.replayed != b.replayed,
            "exactly one of two concurrent sends stores (round {round}): {a:?} {b:?}"
        );
        let stored = if a.replayed { b } else { a };
        assert_eq!((stored.accepted, stored.duplicates), (6_000, 0));
    }
    // Two concurrent sends of one id with different content: one stores, the other is
    // refused whichever commits first, and only the winner's samples are there.
    let first = star_samples(start.plus_seconds(60_000.0), 2_000, 0.25);
    let second = star_samples(start.plus_seconds(70_000.0), 2_000, 0.25);
    let (a, b) = tokio::join!(
        store.ingest_star_batch(Batch::new("race-conflict", &first)),
        store.ingest_star_batch(Batch::new("race-conflict", &second))
    );
    let (winner, loser) = match (&a, &b) {
        (Ok(_), Err(StoreError::BatchConflict(_))) => (&first, &second),
        (Err(StoreError::BatchConflict(_)), Ok(_)) => (&second, &first),
        other => panic!("one store and one conflict, got {other:?}"),
    };
    let span_of = |samples: &[StarSample]| (samples[0].t, samples[samples.len() - 1].t);
    let (from, to) = span_of(winner);
    let stored = store.star_samples(from, to).await.unwrap();
    assert_eq!(stored, sorted_star(winner.clone()));
    let (from, to) = span_of(loser);
    assert!(store.star_samples(from, to).await.unwrap().is_empty());
}

async fn check_concurrent_overlapping_batches(store: &dyn Store) {
    // Two different batches with the same samples at once: no deadlock, each sample once.
    let start = utc("2022-03-05T00:00:00Z");
    let batch = star_samples(start, 3_000, 0.25);
    let mut reversed = batch.clone();
    reversed.reverse();
    let (a, b) = tokio::join!(
        store.ingest_star_batch(Batch::new("ov-1", &batch)),
        store.ingest_star_batch(Batch::new("ov-2", &reversed))
    );
    let (a, b) = (a.unwrap(), b.unwrap());
    assert_eq!(a.accepted + b.accepted, 9_000);
    assert_eq!(a.duplicates + b.duplicates, 9_000);
    let coverage = store
        .coverage(start, start.plus_seconds(86_400.0))
        .await
        .unwrap();
    assert_eq!(coverage.iter().map(|c| c.samples).sum::<u64>(), 9_000);

    let orbit = orbit_samples(start, 2_000, 1.0);
    let (a, b) = tokio::join!(
        store.ingest_orbit_batch(Batch::new("ovo-1", &orbit)),
        store.ingest_orbit_batch(Batch::new("ovo-2", &orbit[1_000..]))
    );
    let (a, b) = (a.unwrap(), b.unwrap());
    assert_eq!(a.accepted + b.accepted, 2_000);
    assert_eq!(a.duplicates + b.duplicates, 1_000);
    assert_eq!(
        store
            .orbit_samples(start, start.plus_seconds(86_400.0))
            .await
            .unwrap(),
        orbit
    );
}

async fn check_sparse_batch_over_stored_range(store: &dyn Store) {
    // A few new samples spread over a range dense with stored ones (PostgreSQL takes its
    // ON CONFLICT path for these), mixed with stored keys.
    let start = utc("2022-03-06T00:00:00Z");
    let dense: Vec<StarSample> = (0..500)
        .map(|i| star(Sensor::Ss1, start.plus_seconds(i as f64), true, i))
        .collect();
    store
        .ingest_star_batch(Batch::new("dense", &dense))
        .await
        .unwrap();
    let sparse = vec![
        star(Sensor::Ss1, start.plus_seconds(0.5), true, 1),
        dense[250],
        star(Sensor::Ss1, start.plus_seconds(499.5), false, 2),
    ];
    let outcome = store
        .ingest_star_batch(Batch::new("sparse", &sparse))
        .await
        .unwrap();
    assert_eq!((outcome.accepted, outcome.duplicates), (2, 1));
    let stored = store
        .star_samples(start, start.plus_seconds(1_000.0))
        .await
        .unwrap();
    assert_eq!(stored.len(), 502);
    assert_eq!(stored[1], sparse[0]);
    assert_eq!(stored[501], sparse[2]);
    let coverage = store
        .coverage(start, start.plus_seconds(86_400.0))
        .await
        .unwrap();
    assert_eq!(coverage.len(), 1);
    assert_eq!((coverage[0].samples, coverage[0].valid), (502, 501));
}

async fn check_star_samples_around(store: &dyn Store, direct: &dyn Direct) {
    let t0 = utc("2022-04-01T12:00:00Z");
    let at = |s: f64| t0.plus_seconds(s);
    let mut samples: Vec<StarSample> = (0..=10)
        .map(|k| star(Sensor::Ss1, at(k as f64), k != 5, k))
        .collect();
    // Other sensors close by must not be picked up for ss1.
    samples.push(star(Sensor::Ss2, at(5.2), true, 100));
    samples.push(star(Sensor::Ss3, at(4.8), true, 101));
    store
        .ingest_star_batch(Batch::new("around", &samples))
        .await
        .unwrap();

    // The sample at 5 s is invalid: the neighbours are 4 s and 6 s.
    let (before, after) = direct.star_samples_around(Sensor::Ss1, at(5.0), 2.0).await;
    assert_eq!(before, Some(samples[4]));
    assert_eq!(after, Some(samples[6]));

    // Beyond the maximum gap there is nothing.
    let (before, after) = direct.star_samples_around(Sensor::Ss1, at(5.0), 0.5).await;
    assert_eq!((before, after), (None, None));
    let (before, after) = direct.star_samples_around(Sensor::Ss1, at(5.0), 1.0).await;
    assert_eq!((before, after), (Some(samples[4]), Some(samples[6])));

    // A sample exactly at t is both "at or before" and "at or after".
    let (before, after) = direct.star_samples_around(Sensor::Ss1, at(3.0), 0.1).await;
    assert_eq!((before, after), (Some(samples[3]), Some(samples[3])));

    // Past the end only the side with data answers.
    let (before, after) = direct.star_samples_around(Sensor::Ss1, at(10.5), 5.0).await;
    assert_eq!((before, after), (Some(samples[10]), None));
    let (before, after) = direct.star_samples_around(Sensor::Ss2, at(5.0), 1.0).await;
    assert_eq!((before, after), (None, Some(samples[11])));
}

async fn check_orbit_samples_around(store: &dyn Store, direct: &dyn Direct) {
    let t0 = utc("2022-04-02T00:00:00Z");
    let orbit = orbit_samples(t0, 10, 10.0); // 0, 10, … 90 s
    store
        .ingest_orbit_batch(Batch::new("oa", &orbit))
        .await
        .unwrap();

    let got = direct
        .orbit_samples_around(t0.plus_seconds(45.0), 2, 100.0)
        .await;
    assert_eq!(
        got,
        orbit[3..7].to_vec(),
        "two before, two after, ordered by t"
    );

    // At a sample: it counts as "at or before".
    let got = direct
        .orbit_samples_around(t0.plus_seconds(40.0), 2, 100.0)
        .await;
    assert_eq!(got, orbit[3..7].to_vec());

    // The gap limits each side.
    let got = direct
        .orbit_samples_around(t0.plus_seconds(45.0), 4, 12.0)
        .await;
    assert_eq!(got, orbit[4..6].to_vec());

    // At the edge, fewer than n.
    let got = direct
        .orbit_samples_around(t0.plus_seconds(5.0), 3, 1_000.0)
        .await;
    assert_eq!(got, orbit[0..4].to_vec());
    assert!(
        direct
            .orbit_samples_around(t0.plus_seconds(500.0), 3, 10.0)
            .await
            .is_empty()
    );
}

async fn check_coverage_per_day(store: &dyn Store) {
    let day1 = utc("2022-05-01T00:00:00Z");
    let day2 = utc("2022-05-02T00:00:00Z");
    // 60 s before midnight on ss1 (1 Hz), 30 s after it on ss1 and ss2.
    let mut samples: Vec<StarSample> = (0..60)
        .map(|i| {
            star(
                Sensor::Ss1,
                utc("2022-05-01T23:59:00Z").plus_seconds(i as f64),
                i % 6 != 0,
                i,
            )
        })
        .collect();
    for i in 0..30 {
        samples.push(star(Sensor::Ss1, day2.plus_seconds(i as f64), true, i));
        samples.push(star(
            Sensor::Ss2,
            day2.plus_seconds(i as f64),
            i % 2 == 0,
            i,
        ));
    }
    store
        .ingest_star_batch(Batch::new("c-1", &samples))
        .await
        .unwrap();
    // Duplicates must not inflate the counts.
    store
        .ingest_star_batch(Batch::new("c-2", &samples[50..70]))
        .await
        .unwrap();

    let whole = store
        .coverage(day1, day2.plus_seconds(86_400.0))
        .await
        .unwrap();
    let rows: Vec<(Instant, Sensor, u64, u64)> = whole
        .iter()
        .map(|c| (c.day, c.sensor, c.samples, c.valid))
        .collect();
    assert_eq!(
        rows,
        vec![
            (day1, Sensor::Ss1, 60, 50),
            (day2, Sensor::Ss1, 30, 30),
            (day2, Sensor::Ss2, 30, 15),
        ]
    );

    // Partial days at both edges count only the samples inside [start, end).
    let partial = store
        .coverage(utc("2022-05-01T23:59:30Z"), utc("2022-05-02T00:00:10Z"))
        .await
        .unwrap();
    let rows: Vec<(Instant, Sensor, u64, u64)> = partial
        .iter()
        .map(|c| (c.day, c.sensor, c.samples, c.valid))
        .collect();
    assert_eq!(
        rows,
        vec![
            (day1, Sensor::Ss1, 30, 25),
            (day2, Sensor::Ss1, 10, 10),
            (day2, Sensor::Ss2, 10, 5),
        ]
    );
    // A whole day alone, and an empty range.
    let one = store
        .coverage(day2, day2.plus_seconds(86_400.0))
        .await
        .unwrap();
    assert_eq!(one.len(), 2);
    assert!(store.coverage(day2, day2).await.unwrap().is_empty());

    // A leap-second day is 86 401 s long and its 23:59:60 belongs to it.
    let leap_day = utc("2016-12-31T00:00:00Z");
    let leap = [
        star(Sensor::Ss3, utc("2016-12-31T23:59:60.5Z"), true, 1),
        star(Sensor::Ss3, utc("2017-01-01T00:00:00Z"), true, 2),
    ];
    store
        .ingest_star_batch(Batch::new("c-leap", &leap))
        .await
        .unwrap();
    let rows = store
        .coverage(leap_day, utc("2017-01-02T00:00:00Z"))
        .await
        .unwrap();
    assert_eq!(rows.len(), 2);
    assert_eq!((rows[0].day, rows[0].samples), (leap_day, 1));
    assert_eq!(
        (rows[1].day, rows[1].samples),
        (utc("2017-01-01T00:00:00Z"), 1)
    );
}

// ---------------------------------------------------------------------------------------------
// Versions

/// What the store returns for a saved part: the input with the assigned fields filled in.
fn expected_model(input: &NewModel, stored: &ModelVersion) -> ModelVersion {
    let input = input.clone();
    ModelVersion {
        id: stored.id,
        installation_id: stored.installation_id,
        created_at: stored.created_at,
        pair: input.pair,
        epoch: input.epoch,
        window_start: input.window_start,
        window_end: input.window_end,
        segments: input.segments,
        harmonics: input.harmonics,
        family: input.family,
        model: input.model,
        residual_arcsec: input.residual_arcsec,
        fourier: input.fourier,
        fourier_residual_arcsec: input.fourier_residual_arcsec,
        status: VersionStatus::Active,
        checks: Vec::new(),
    }
}

async fn check_eop_rows_are_replaced_by_mjd(store: &dyn Store) {
    use alfe::domain::eop::EopSample;
    assert!(store.eop().await.unwrap().is_empty());
    let row = |mjd: f64, ut1: f64, lod_ms: Option<f64>| EopSample {
        mjd,
        x_arcsec: 0.1,
        y_arcsec: 0.3,
        ut1_minus_utc_s: ut1,
        lod_ms,
    };
    let first = [row(59_581.0, -0.11, Some(0.5)), row(59_580.0, -0.1, None)];
    assert_eq!(store.store_eop(&first).await.unwrap(), 2);
    // A newer bulletin revises a day and adds one.
    let revised = [row(59_581.0, -0.12, None), row(59_582.0, -0.13, Some(0.2))];
    store.store_eop(&revised).await.unwrap();
    assert_eq!(
        store.eop().await.unwrap(),
        vec![
            row(59_580.0, -0.1, None),
            row(59_581.0, -0.12, None),
            row(59_582.0, -0.13, Some(0.2))
        ]
    );
}

async fn check_versions_stamp_changes_with_each_calibration(
    store: &dyn Store,
    direct: &dyn Direct,
) {
    let empty = store.versions_stamp().await.unwrap();
    assert_eq!(
        store.versions_stamp().await.unwrap(),
        empty,
        "stable while nothing changes"
    );
    direct
        .save_calibration(&calibration(utc("2022-06-01T12:00:00Z"), 1.0))
        .await;
    let one = store.versions_stamp().await.unwrap();
    assert_ne!(one, empty);
    direct
        .save_calibration(&calibration(utc("2022-05-01T12:00:00Z"), 1.0))
        .await;
    assert_ne!(store.versions_stamp().await.unwrap(), one);
}

async fn check_telemetry_stamp_changes_with_each_batch(store: &dyn Store) {
    let empty = store.telemetry_stamp().await.unwrap();
    let start = utc("2022-03-01T00:00:00Z");
    store
        .ingest_star_batch(Batch::new("s-1", &star_samples(start, 8, 0.25)))
        .await
        .unwrap();
    let one = store.telemetry_stamp().await.unwrap();
    assert_ne!(one, empty);
    store
        .ingest_orbit_batch(Batch::new("o-1", &orbit_samples(start, 8, 1.0)))
        .await
        .unwrap();
    let two = store.telemetry_stamp().await.unwrap();
    assert_ne!(two, one);
    // A replay stores nothing, so the stamp stays.
    store
        .ingest_star_batch(Batch::new("s-1", &star_samples(start, 8, 0.25)))
        .await
        .unwrap();
    assert_eq!(store.telemetry_stamp().await.unwrap(), two);
}

/// Reads interleaved with writes over the same minutes (what the telemetry cache must not
/// get wrong): each read sees exactly what is committed, across block boundaries too.
async fn check_reads_see_every_committed_batch(store: &dyn Store) {
    // Straddles a 600 s boundary of TAI time.
    let start = utc("2022-03-01T00:09:00Z");
    let end = start.plus_seconds(120.0);
    assert!(store.star_samples(start, end).await.unwrap().is_empty());
    assert!(store.orbit_samples(start, end).await.unwrap().is_empty());
    let first = star_samples(start, 240, 0.25);
    store
        .ingest_star_batch(Batch::new("a", &first))
        .await
        .unwrap();
    assert_eq!(
        store.star_samples(start, end).await.unwrap(),
        sorted_star(first.clone())
    );
    let later = star_samples(start.plus_seconds(60.0), 240, 0.25);
    store
        .ingest_star_batch(Batch::new("b", &later))
        .await
        .unwrap();
    let both = sorted_star(first.into_iter().chain(later).collect());
    assert_eq!(store.star_samples(start, end).await.unwrap(), both);
    let inner = start.plus_seconds(30.0);
    assert_eq!(
        store
            .star_samples(inner, inner.plus_seconds(10.0))
            .await
            .unwrap(),
        both.iter()
            .filter(|s| s.t >= inner && s.t <= inner.plus_seconds(10.0))
            .cloned()
            .collect::<Vec<_>>()
    );
    let orbit = orbit_samples(start, 120, 1.0);
    store
        .ingest_orbit_batch(Batch::new("o", &orbit))
        .await
        .unwrap();
    assert_eq!(store.orbit_samples(start, end).await.unwrap(), orbit);
}

async fn check_models_and_installations(store: &dyn Store, direct: &dyn Direct) {
    assert!(store.models(None).await.unwrap().is_empty());
    assert!(store.installations().await.unwrap().is_empty());

    let old = calibration(utc("2022-06-01T12:00:00Z"), 1.0);
    let new = calibration(utc("2022-06-02T12:00:00Z"), 2.0);
    let saved_new = direct.save_calibration(&new).await;
    let saved_old = direct.save_calibration(&old).await;
    assert_eq!(saved_new.model_ids.len(), 2);
    assert_ne!(saved_new.installation_id, saved_old.installation_id);

    // Newest epoch first, whatever the order of saving.
    let all = store.models(None).await.unwrap();
    let ids: Vec<ModelId> = all.iter().map(|m| m.id).collect();
    assert_eq!(all.len(), 4);
    assert!(all[..2].iter().all(|m| m.epoch == new.installation.epoch));
    assert!(all[2..].iter().all(|m| m.epoch == old.installation.epoch));
    for id in saved_new.model_ids.iter().chain(&saved_old.model_ids) {
        assert!(ids.contains(id));
    }

    // The pair filter, and an exact JSON round trip of the models.
    let ss13 = store.models(Some(Pair::Ss13)).await.unwrap();
    assert_eq!(ss13.len(), 2);
    assert!(ss13.iter().all(|m| m.pair == Pair::Ss13));
    assert_eq!(ss13[0].epoch, new.installation.epoch);
    assert_eq!(ss13[0], expected_model(&new.models[1], &ss13[0]));
    assert_eq!(ss13[0].installation_id, saved_new.installation_id);
    assert!(store.models(Some(Pair::Ss23)).await.unwrap().is_empty());

    let one = store
        .model(saved_old.model_ids[0])
        .await
        .unwrap()
        .expect("saved model");
    assert_eq!(one, expected_model(&old.models[0], &one));
    assert_eq!(one.installation_id, saved_old.installation_id);
    assert_eq!(one.model.eval(123.4), old.models[0].model.eval(123.4));

    let installations = store.installations().await.unwrap();
    assert_eq!(installations.len(), 2);
    assert_eq!(installations[0].id, saved_new.installation_id);
    assert_eq!(installations[1].id, saved_old.installation_id);
    let got = store
        .installation(saved_old.installation_id)
        .await
        .unwrap()
        .expect("saved installation");
    assert_eq!(
        (got.id, NewInstallation::from(got.clone())),
        (saved_old.installation_id, old.installation.clone())
    );

    // Ties on epoch: the newest created first.
    let again = direct.save_calibration(&old).await;
    let ss12 = store.models(Some(Pair::Ss12)).await.unwrap();
    assert_eq!(ss12[1].id, again.model_ids[0]);
    assert_eq!(ss12[2].id, saved_old.model_ids[0]);
}

async fn check_status_changes_are_all_or_nothing_and_logged(
    store: &dyn Store,
    direct: &dyn Direct,
) {
    use alfe::domain::lifecycle::{Check, VersionKind};
    use alfe::storage::{StatusChange, StatusTransition};
    let mut rejected = calibration(utc("2022-06-01T12:00:00Z"), 1.0);
    rejected.status = VersionStatus::Rejected;
    rejected.checks = vec![Check {
        name: "coverage".into(),
        value: 151.0,
        limit: 30.0,
        unit: "deg".into(),
        passed: false,
        reason: "widest arc of u without LFE data: 151.000 deg, over the limit of 30 deg".into(),
    }];
    let saved = direct.save_calibration(&rejected).await;
    let model = saved.model_ids[0];
    let stored = store.model(model).await.unwrap().unwrap();
    assert_eq!(
        (stored.status, &stored.checks),
        (VersionStatus::Rejected, &rejected.checks)
    );
    let installation = store
        .installation(saved.installation_id)
        .await
        .unwrap()
        .unwrap();
    assert_eq!(installation.status, VersionStatus::Rejected);
    // Stored: one event per version, from nothing, with the verdict.
    let events = store.version_events().await.unwrap();
    assert_eq!(events.len(), 3, "{events:?}");
    assert!(
        events
            .iter()
            .all(|e| e.from.is_none() && e.to == VersionStatus::Rejected)
    );
    assert!(
        events[0].reason.starts_with("failed: widest arc"),
        "{events:?}"
    );

    let change = |kind, version: i64, to| StatusChange {
        kind,
        version,
        to,
        route: "test".into(),
        reason: "because".into(),
    };
    let stamp = store.versions_stamp().await.unwrap();
    // One refused move leaves the others unwritten.
    let outcomes = store
        .change_statuses(&[
            change(VersionKind::Model, model.get(), VersionStatus::Active),
            change(
                VersionKind::Model,
                saved.model_ids[1].get(),
                VersionStatus::Retired,
            ),
        ])
        .await
        .unwrap();
    assert_eq!(
        outcomes,
        [
            StatusTransition::Changed {
                from: VersionStatus::Rejected
            },
            StatusTransition::Refused {
                current: VersionStatus::Rejected
            }
        ]
    );
    assert_eq!(
        store.model(model).await.unwrap().unwrap().status,
        VersionStatus::Rejected
    );
    assert_eq!(store.version_events().await.unwrap().len(), 3);
    assert_eq!(store.versions_stamp().await.unwrap(), stamp);
    let outcomes = store
        .change_statuses(&[change(
            VersionKind::Absolute,
            987_654,
            VersionStatus::Active,
        )])
        .await
        .unwrap();
    assert_eq!(outcomes, [StatusTransition::NotFound]);

    // Moves that may happen do, each logged, and the stamp says so.
    let outcomes = store
        .change_statuses(&[
            change(VersionKind::Model, model.get(), VersionStatus::Active),
            change(
                VersionKind::Installation,
                saved.installation_id.get(),
                VersionStatus::Active,
            ),
        ])
        .await
        .unwrap();
    assert!(
        outcomes
            .iter()
            .all(|o| matches!(o, StatusTransition::Changed { .. }))
    );
    assert_eq!(
        store.model(model).await.unwrap().unwrap().status,
        VersionStatus::Active
    );
    assert_ne!(store.versions_stamp().await.unwrap(), stamp);
    let events = store.version_events().await.unwrap();
    assert_eq!(events.len(), 5);
    let last = &events[3];
    assert_eq!(
        (
            last.kind,
            last.version,
            last.from,
            last.to,
            last.route.as_str(),
            last.reason.as_str()
        ),
        (
            VersionKind::Model,
            model.get(),
            Some(VersionStatus::Rejected),
            VersionStatus::Active,
            "test",
            "because"
        )
    );
    assert!(events[3].at >= events[0].at);
}

async fn check_retention_drops_whole_days_and_nothing_else(store: &dyn Store, direct: &dyn Direct) {
    let day = |d: u32| utc(&format!("2022-07-{d:02}T00:00:00Z"));
    // Three days of samples every 10 min, each day its own batch; orbit every 10 min too.
    let per_day = 144;
    for d in 1..=3 {
        let stars = star_samples(day(d), per_day, 600.0);
        store
            .ingest_star_batch(Batch::new(&format!("r-star-{d}"), &stars))
            .await
            .unwrap();
        let orbit = orbit_samples(day(d), per_day, 600.0);
        store
            .ingest_orbit_batch(Batch::new(&format!("r-orbit-{d}"), &orbit))
            .await
            .unwrap();
    }
    let saved = direct
        .save_calibration(&calibration(utc("2022-07-01T12:00:00Z"), 1.0))
        .await;

    let dropped = store.drop_telemetry_before(day(3)).await.unwrap();
    assert_eq!(dropped.days, [day(1), day(2)]);
    assert_eq!(
        (dropped.star_samples, dropped.orbit_samples),
        (2 * 3 * per_day as u64, 2 * per_day as u64)
    );
    let end = day(4);
    assert!(
        store
            .star_samples(day(1), day(3).plus_seconds(-1e-9))
            .await
            .unwrap()
            .is_empty()
    );
    assert!(
        store
            .orbit_samples(day(1), day(3).plus_seconds(-1e-9))
            .await
            .unwrap()
            .is_empty()
    );
    assert_eq!(
        store.star_samples(day(3), end).await.unwrap().len(),
        3 * per_day
    );
    assert_eq!(
        store.orbit_samples(day(3), end).await.unwrap().len(),
        per_day
    );
    let coverage = store.coverage(day(1), end).await.unwrap();
    assert!(coverage.iter().all(|c| c.day == day(3)), "{coverage:?}");
    // A replay of a dropped batch is a replay: it does not bring the samples back.
    let replay = store
        .ingest_star_batch(Batch::new(
            "r-star-1",
            &star_samples(day(1), per_day, 600.0),
        ))
        .await
        .unwrap();
    assert!(replay.replayed && replay.accepted == 0, "{replay:?}");
    assert!(store.star_samples(day(1), day(2)).await.unwrap().is_empty());
    // Versions are never touched; a second pass has nothing to drop.
    assert!(store.model(saved.model_ids[0]).await.unwrap().is_some());
    assert_eq!(store.models(None).await.unwrap().len(), 2);
    assert_eq!(
        store.drop_telemetry_before(day(3)).await.unwrap(),
        alfe::storage::Retention::default()
    );
    // New samples of a dropped day are stored again (its partition is recreated).
    let late = store
        .ingest_star_batch(Batch::new("r-late", &star_samples(day(2), 2, 600.0)))
        .await
        .unwrap();
    assert_eq!(late.accepted, 6);
}

async fn check_unknown_ids(store: &dyn Store) {
    for id in [
        "",
        "nope",
        "-1",
        "999999",
        "1 OR 1=1",
        "99999999999999999999999",
    ] {
        // A string that is no id is turned away where it is parsed, naming nothing.
        if let Ok(id) = id.parse::<ModelId>() {
            assert!(store.model(id).await.unwrap().is_none(), "model {id:?}");
        }
        if let Ok(id) = id.parse::<InstallationId>() {
            assert!(store.installation(id).await.unwrap().is_none());
        }
        if let Ok(id) = id.parse::<JobId>() {
            assert!(store.job(id).await.unwrap().is_none());
            assert!(!store.renew_lease(id, "w", 10.0).await.unwrap());
            assert!(!store.fail_job(id, "w", "x").await.unwrap());
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Jobs

async fn check_enqueue_idempotent_while_pending(store: &dyn Store) {
    let r = request("2022-07-01T00:00:00Z");
    let (job, created) = store.enqueue_job(&r).await.unwrap();
    assert!(created);
    assert_eq!(
        (job.status, job.attempts, job.request),
        (JobStatus::Queued, 0, r)
    );
    assert!(job.worker.is_none() && job.lease_until.is_none());

    let (same, created) = store.enqueue_job(&r).await.unwrap();
    assert!(!created);
    assert_eq!(same.id, job.id);

    // Concurrent identical requests: one job.
    let (a, b) = tokio::join!(store.enqueue_job(&r), store.enqueue_job(&r));
    assert_eq!(a.unwrap().0.id, job.id);
    assert_eq!(b.unwrap().0.id, job.id);

    // Any other parameter is another request.
    let other = JobRequest { harmonics: 6, ..r };
    let (different, created) = store.enqueue_job(&other).await.unwrap();
    assert!(created);
    assert_ne!(different.id, job.id);

    // Still the same job while running; a new one once it finished.
    let claimed = store
        .claim_job("w1", 60.0, 3)
        .await
        .unwrap()
        .expect("a job");
    assert_eq!(claimed.id, job.id, "the oldest job first");
    let (running, created) = store.enqueue_job(&r).await.unwrap();
    assert!(!created);
    assert_eq!((running.id, running.status), (job.id, JobStatus::Running));
    let saved = store
        .complete_job(job.id, "w1", &calibration(r.start, 1.0))
        .await
        .unwrap();
    assert!(saved.is_some());
    let (fresh, created) = store.enqueue_job(&r).await.unwrap();
    assert!(created);
    assert_ne!(fresh.id, job.id);
    assert_eq!(fresh.status, JobStatus::Queued);
}

async fn check_claim_exclusive(store: &dyn Store) {
    let (job, _) = store
        .enqueue_job(&request("2022-07-02T00:00:00Z"))
        .await
        .unwrap();
    let (a, b) = tokio::join!(store.claim_job("a", 60.0, 3), store.claim_job("b", 60.0, 3));
    let (a, b) = (a.unwrap(), b.unwrap());
    assert!(
        a.is_some() != b.is_some(),
        "one claimer gets the job: {a:?} {b:?}"
    );
    let claimed = a.or(b).expect("claimed");
    assert_eq!(
        (claimed.id, claimed.status, claimed.attempts),
        (job.id, JobStatus::Running, 1)
    );
    assert!(claimed.lease_until.is_some());

    let (x, _) = store
        .enqueue_job(&request("2022-07-03T00:00:00Z"))
        .await
        .unwrap();
    let (y, _) = store
        .enqueue_job(&request("2022-07-04T00:00:00Z"))
        .await
        .unwrap();
    let (c, d) = tokio::join!(store.claim_job("c", 60.0, 3), store.claim_job("d", 60.0, 3));
    let (c, d) = (c.unwrap().expect("c"), d.unwrap().expect("d"));
    assert_ne!(c.id, d.id);
    let mut ids = [c.id.to_string(), d.id.to_string()];
    ids.sort();
    let mut expected = [x.id.to_string(), y.id.to_string()];
    expected.sort();
    assert_eq!(ids, expected);
    assert!(
        store.claim_job("e", 60.0, 3).await.unwrap().is_none(),
        "every lease is live"
    );
}

async fn check_lease_expiry_reclaims(store: &dyn Store) {
    let (job, _) = store
        .enqueue_job(&request("2022-07-05T00:00:00Z"))
        .await
        .unwrap();
    let first = store.claim_job("a", 0.2, 3).await.unwrap().expect("claim");
    assert_eq!((first.worker.as_deref(), first.attempts), (Some("a"), 1));
    assert!(store.claim_job("b", 0.2, 3).await.unwrap().is_none());

    tokio::time::sleep(Duration::from_millis(300)).await;
    let second = store
        .claim_job("b", 60.0, 3)
        .await
        .unwrap()
        .expect("reclaim");
    assert_eq!(second.id, job.id);
    assert_eq!((second.worker.as_deref(), second.attempts), (Some("b"), 2));
    assert!(second.lease_until > first.lease_until);

    assert!(
        !store.renew_lease(job.id, "a", 60.0).await.unwrap(),
        "a lost the job"
    );
    assert!(store.renew_lease(job.id, "b", 120.0).await.unwrap());
    let renewed = store.job(job.id).await.unwrap().expect("job");
    assert!(renewed.lease_until > second.lease_until);
}

async fn check_max_attempts_fails_job(store: &dyn Store) {
    let (job, _) = store
        .enqueue_job(&request("2022-07-06T00:00:00Z"))
        .await
        .unwrap();
    assert_eq!(
        store
            .claim_job("a", 0.05, 2)
            .await
            .unwrap()
            .expect("1st")
            .attempts,
        1
    );
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert_eq!(
        store
            .claim_job("b", 0.05, 2)
            .await
            .unwrap()
            .expect("2nd")
            .attempts,
        2
    );
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert!(
        store.claim_job("c", 0.05, 2).await.unwrap().is_none(),
        "given up"
    );
    let failed = store.job(job.id).await.unwrap().expect("job");
    assert_eq!((failed.status, failed.attempts), (JobStatus::Failed, 2));
    assert!(
        failed
            .error
            .as_deref()
            .is_some_and(|e| e.contains("2 attempts")),
        "{failed:?}"
    );
    assert!(failed.lease_until.is_none());
    assert!(store.claim_job("c", 60.0, 2).await.unwrap().is_none());

    // The next queued job is still claimed by the same call that gives up on another.
    let (stale, _) = store
        .enqueue_job(&request("2022-07-07T00:00:00Z"))
        .await
        .unwrap();
    let (next, _) = store
        .enqueue_job(&request("2022-07-08T00:00:00Z"))
        .await
        .unwrap();
    store
        .claim_job("a", 0.05, 1)
        .await
        .unwrap()
        .expect("stale claimed");
    tokio::time::sleep(Duration::from_millis(100)).await;
    let got = store.claim_job("b", 60.0, 1).await.unwrap().expect("next");
    assert_eq!(got.id, next.id);
    assert_eq!(
        store.job(stale.id).await.unwrap().expect("stale").status,
        JobStatus::Failed
    );
}

async fn check_lost_lease_completes_nothing(store: &dyn Store) {
    let r = request("2022-07-09T00:00:00Z");
    let (job, _) = store.enqueue_job(&r).await.unwrap();
    store
        .claim_job("a", 0.05, 3)
        .await
        .unwrap()
        .expect("a claims");
    tokio::time::sleep(Duration::from_millis(100)).await;
    store
        .claim_job("b", 60.0, 3)
        .await
        .unwrap()
        .expect("b reclaims");

    let result = calibration(r.start, 1.0);
    assert!(
        store
            .complete_job(job.id, "a", &result)
            .await
            .unwrap()
            .is_none()
    );
    assert!(
        store.installations().await.unwrap().is_empty(),
        "nothing written"
    );
    assert!(store.models(None).await.unwrap().is_empty());
    let still = store.job(job.id).await.unwrap().expect("job");
    assert_eq!(
        (still.status, still.worker.as_deref()),
        (JobStatus::Running, Some("b"))
    );

    let saved = store
        .complete_job(job.id, "b", &result)
        .await
        .unwrap()
        .expect("b completes");
    let done = store.job(job.id).await.unwrap().expect("job");
    assert_eq!(done.status, JobStatus::Succeeded);
    assert_eq!(done.installation_id, Some(saved.installation_id));
    assert_eq!(done.model_ids, saved.model_ids);
    assert!(done.lease_until.is_none() && done.error.is_none());
    let models = store.models(None).await.unwrap();
    assert_eq!(models.len(), 2);
    assert!(
        models
            .iter()
            .all(|m| m.installation_id == saved.installation_id)
    );
    assert_eq!(store.installations().await.unwrap().len(), 1);

    // Completing twice writes nothing more.
    assert!(
        store
            .complete_job(job.id, "b", &result)
            .await
            .unwrap()
            .is_none()
    );
    assert_eq!(store.installations().await.unwrap().len(), 1);
}

async fn check_fail_job(store: &dyn Store) {
    let r = request("2022-07-10T00:00:00Z");
    let (job, _) = store.enqueue_job(&r).await.unwrap();
    assert!(
        !store
            .fail_job(job.id, "a", "not claimed yet")
            .await
            .unwrap()
    );
    store.claim_job("a", 60.0, 3).await.unwrap().expect("claim");
    assert!(!store.fail_job(job.id, "intruder", "no").await.unwrap());
    assert!(
        store
            .fail_job(job.id, "a", "not enough data: 3 epochs")
            .await
            .unwrap()
    );
    let failed = store.job(job.id).await.unwrap().expect("job");
    assert_eq!(failed.status, JobStatus::Failed);
    assert_eq!(failed.error.as_deref(), Some("not enough data: 3 epochs"));
    assert!(!store.fail_job(job.id, "a", "again").await.unwrap());
    assert!(
        store
            .complete_job(job.id, "a", &calibration(r.start, 1.0))
            .await
            .unwrap()
            .is_none()
    );
    assert!(
        store.claim_job("b", 60.0, 3).await.unwrap().is_none(),
        "failed is final"
    );
    let (retry, created) = store.enqueue_job(&r).await.unwrap();
    assert!(created, "a failed job does not block a new request");
    assert_ne!(retry.id, job.id);
}

async fn check_jobs_listing(store: &dyn Store) {
    let mut ids = Vec::new();
    for day in 11..15 {
        let (job, _) = store
            .enqueue_job(&request(&format!("2022-07-{day}T00:00:00Z")))
            .await
            .unwrap();
        ids.push(job.id);
    }
    let listed: Vec<JobId> = store
        .jobs(3)
        .await
        .unwrap()
        .into_iter()
        .map(|j| j.id)
        .collect();
    assert_eq!(listed, vec![ids[3], ids[2], ids[1]]);
    assert_eq!(store.jobs(100).await.unwrap().len(), 4);
}

// ---------------------------------------------------------------------------------------------
// Backend-specific behaviour

#[tokio::test]
async fn unreachable_postgres_is_unavailable() {
    let error = PgStore::connect("postgres://postgres@127.0.0.1:1/none")
        .await
        .expect_err("nothing listens on port 1");
    assert!(matches!(error, StoreError::Unavailable(_)), "{error:?}");
}

/// Migration 0007 packs the rows stored before it into blocks, which read back as the rows.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_rows_stored_before_blocks_existed_are_packed_by_the_migration() {
    let database = Database::fresh(common::Backend::Postgres).await;
    let url = database.url();
    // The schema as the previous release left it: migrations up to 0006.
    let earlier = std::env::temp_dir().join(unique_name("alfe_migrations"));
    std::fs::create_dir(&earlier).unwrap();
    for entry in std::fs::read_dir("migrations/postgres").unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_str().unwrap().to_owned();
        if name.as_str() < "0007" {
            std::fs::copy(&path, earlier.join(name)).unwrap();
        }
    }
    let mut db = sqlx::PgConnection::connect(&url).await.unwrap();
    let migrated = sqlx::migrate::Migrator::new(earlier.as_path())
        .await
        .unwrap()
        .run(&mut db)
        .await;
    std::fs::remove_dir_all(&earlier).unwrap();
    migrated.unwrap();

    // Batch 1: 40 minutes at 4 Hz across a midnight (4 800 samples a sensor each side, so two
    // blocks a day and sensor); batch 2: ss1 between batch 1's epochs on the second day.
    let midnight = utc("2022-10-02T00:00:00Z");
    let mut rows: Vec<(i32, StarSample)> =
        star_samples(midnight.plus_seconds(-1_200.0), 9_600, 0.25)
            .into_iter()
            .map(|s| (1, s))
            .collect();
    rows.extend((0..500).map(|k| {
        (
            2,
            star(
                Sensor::Ss1,
                midnight.plus_seconds(0.125 + 0.25 * k as f64),
                k % 3 == 0,
                k,
            ),
        )
    }));
    for (day, name) in [
        (midnight.plus_seconds(-86_400.0), "p20221001"),
        (midnight, "p20221002"),
    ] {
        let ddl = format!(
            "CREATE TABLE star_samples_{name} PARTITION OF star_samples FOR VALUES FROM ({}) TO ({})",
            day.tai_nanos(),
            day.plus_seconds(86_400.0).tai_nanos()
        );
        sqlx::raw_sql(sqlx::AssertSqlSafe(ddl))
            .execute(&mut db)
            .await
            .unwrap();
    }
    let column = |part: usize| -> Vec<f64> {
        rows.iter()
            .map(|(_, s)| {
                let q = s.q_j2000_from_sensor.quaternion();
                [q.w, q.i, q.j, q.k][part]
            })
            .collect()
    };
    sqlx::query(
        "INSERT INTO star_samples (t, qw, qx, qy, qz, batch, sensor, valid) \
         SELECT * FROM UNNEST($1::bigint[], $2::float8[], $3::float8[], $4::float8[], \
                              $5::float8[], $6::int[], $7::smallint[], $8::bool[])",
    )
    .bind(
        rows.iter()
            .map(|(_, s)| s.t.tai_nanos())
            .collect::<Vec<_>>(),
    )
    .bind(column(0))
    .bind(column(1))
    .bind(column(2))
    .bind(column(3))
    .bind(rows.iter().map(|(batch, _)| *batch).collect::<Vec<_>>())
    .bind(
        rows.iter()
            .map(|(_, s)| s.sensor.index() as i16 + 1)
            .collect::<Vec<_>>(),
    )
    .bind(rows.iter().map(|(_, s)| s.valid).collect::<Vec<_>>())
    .execute(&mut db)
    .await
    .unwrap();
    let _ = db.close().await;

    let store = PgStore::connect(&url)
        .await
        .unwrap()
        .reading_blocks_from(0.0);
    let mut expected: Vec<StarSample> = rows.iter().map(|(_, s)| *s).collect();
    expected.sort_by_key(|s| (s.t, s.sensor));
    let (first, last) = (expected[0].t, expected[expected.len() - 1].t);
    assert_eq!(store.star_samples(first, last).await.unwrap(), expected);
    // A window inside one block, and one that cuts blocks at both ends.
    for (from, to) in [(10.0, 20.0), (-700.0, 700.0)] {
        let (from, to) = (midnight.plus_seconds(from), midnight.plus_seconds(to));
        let inside: Vec<StarSample> = expected
            .iter()
            .filter(|s| s.t >= from && s.t <= to)
            .copied()
            .collect();
        assert_eq!(store.star_samples(from, to).await.unwrap(), inside);
    }
    let mut admin = sqlx::PgConnection::connect(&url).await.unwrap();
    let (blocks,): (i64,) = sqlx::query_as("SELECT count(*) FROM star_sample_blocks")
        .fetch_one(&mut admin)
        .await
        .unwrap();
    // Two days × three sensors × two blocks of batch 1, and one of batch 2.
    assert_eq!(blocks, 13);
    let _ = admin.close().await;
    // The key migration 0009 rebuilt as (t, sensor) still decides for the old rows: re-sent,
    // they are duplicates; one with another quaternion is a conflict.
    let again = store
        .ingest_star_batch(Batch::new("after-0009", &expected[..10]))
        .await
        .unwrap();
    assert_eq!((again.accepted, again.duplicates), (0, 10));
    let mut turned = expected[5];
    turned.q_j2000_from_sensor = quaternion(12_345);
    let error = store
        .ingest_star_batch(Batch::new("after-0009-b", &[turned]))
        .await;
    assert!(
        matches!(error, Err(StoreError::SampleConflict(_))),
        "{error:?}"
    );
    store.close().await;
    database.drop_it().await;
}

/// A read whose caller goes away half-way (a client hanging up, the request time limit) must
/// leave every pooled connection usable: in sqlx 0.9 a `COPY … TO STDOUT` dropped before its
/// end put its connection out of step, and under load that became 500s.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_reads_abandoned_half_way_leave_the_pool_usable() {
    let backend = Backend::postgres().await;
    let store = backend.store();
    let start = utc("2022-10-05T00:00:00Z");
    let orbit = orbit_samples(start, 40_000, 1.0);
    for (k, chunk) in orbit.chunks(10_000).enumerate() {
        store
            .ingest_orbit_batch(Batch::new(&format!("abandon-{k}"), chunk))
            .await
            .unwrap();
    }
    let end = start.plus_seconds(40_000.0);
    let mut abandoned = 0;
    for wait_us in (0..30).map(|k| 50 + 40 * k) {
        let read = store.orbit_samples(start, end);
        if tokio::time::timeout(Duration::from_micros(wait_us), read)
            .await
            .is_err()
        {
            abandoned += 1;
        }
    }
    assert!(abandoned > 10, "only {abandoned} reads were abandoned");
    // More reads than the pool has connections, so every connection serves one.
    for _ in 0..30 {
        assert_eq!(store.orbit_samples(start, end).await.unwrap().len(), 40_000);
        assert_eq!(store.star_samples(start, end).await.unwrap(), []);
    }
    backend.cleanup().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_days_are_dropped_for_retention() {
    let backend = Backend::postgres().await;
    let Backend::Postgres(store, Database::Postgres { base, schema }) = &backend else {
        unreachable!("a PostgreSQL backend");
    };
    let day = utc("2022-10-01T00:00:00Z");
    let next = utc("2022-10-02T00:00:00Z");
    let batch = [
        star(Sensor::Ss1, day.plus_seconds(10.0), true, 1),
        star(Sensor::Ss1, next.plus_seconds(10.0), true, 2),
    ];
    store
        .ingest_star_batch(Batch::new("ret-1", &batch))
        .await
        .unwrap();
    assert!(
        store
            .drop_star_day(day.plus_seconds(3_600.0))
            .await
            .unwrap()
    );
    assert!(!store.drop_star_day(day).await.unwrap(), "already gone");
    let left = store
        .star_samples(day, next.plus_seconds(86_400.0))
        .await
        .unwrap();
    assert_eq!(left, vec![batch[1]]);
    let coverage = store
        .coverage(day, next.plus_seconds(86_400.0))
        .await
        .unwrap();
    assert_eq!(coverage.len(), 1);
    assert_eq!(coverage[0].day, next);

    // A late batch for the dropped day recreates its partition.
    let late = store
        .ingest_star_batch(Batch::new("ret-2", &batch))
        .await
        .unwrap();
    assert_eq!((late.accepted, late.duplicates), (1, 1));

    // Dropped behind this process's back (another replica, an operator): still recreated.
    let mut admin = sqlx::PgConnection::connect(base).await.unwrap();
    let drop = format!("DROP TABLE {schema}.star_samples_p20221002");
    sqlx::raw_sql(sqlx::AssertSqlSafe(drop))
        .execute(&mut admin)
        .await
        .unwrap();
    let _ = admin.close().await;
    let again = store
        .ingest_star_batch(Batch::new("ret-3", &batch))
        .await
        .unwrap();
    assert_eq!((again.accepted, again.duplicates), (1, 1));
    assert_eq!(
        store
            .star_samples(day, next.plus_seconds(86_400.0))
            .await
            .unwrap(),
        batch.to_vec()
    );
    backend.cleanup().await;
}

#[tokio::test]
async fn sqlite_in_memory_serves_reads_and_writes() {
    let store = SqliteStore::connect("sqlite::memory:").await.unwrap();
    let start = utc("2022-08-02T00:00:00Z");
    let batch = star_samples(start, 10, 1.0);
    assert_eq!(
        store
            .ingest_star_batch(Batch::new("m-1", &batch))
            .await
            .unwrap()
            .accepted,
        30
    );
    assert_eq!(
        store
            .star_samples(start, start.plus_seconds(100.0))
            .await
            .unwrap(),
        sorted_star(batch)
    );
    store.close().await;
}

#[tokio::test]
async fn sqlite_file_persists_across_connections() {
    let path = std::env::temp_dir().join(format!("{}.db", unique_name("alfe_persist")));
    let url = format!("sqlite://{}", path.display());
    let start = utc("2022-08-01T00:00:00Z");
    let batch = star_samples(start, 10, 1.0);
    {
        let store = SqliteStore::connect(&url).await.unwrap();
        store
            .ingest_star_batch(Batch::new("p-1", &batch))
            .await
            .unwrap();
        store.close().await;
    }
    let store = SqliteStore::connect(&url).await.unwrap();
    assert!(
        store
            .ingest_star_batch(Batch::new("p-1", &batch))
            .await
            .unwrap()
            .replayed
    );
    assert_eq!(
        store
            .star_samples(start, start.plus_seconds(100.0))
            .await
            .unwrap(),
        sorted_star(batch)
    );
    store.close().await;
    Database::Sqlite(path).drop_it().await;
}

// ---------------------------------------------------------------------------------------------
// Throughput (for information; run with --ignored --nocapture)

async fn measure_ingest(name: &str, store: &dyn Store) {
    const BATCH: usize = 10_000;
    const BATCHES: usize = 20;
    let start = utc("2022-09-01T00:00:00Z");
    // 4 Hz per sensor: 10 000 samples are 833 s of telemetry.
    let batches: Vec<Vec<StarSample>> = (0..BATCHES)
        .map(|b| {
            star_samples(start.plus_seconds(b as f64 * 1_000.0), BATCH / 3 + 1, 0.25)[..BATCH]
                .to_vec()
        })
        .collect();
    let clock = std::time::Instant::now();
    for (b, batch) in batches.iter().enumerate() {
        let outcome = store
            .ingest_star_batch(Batch::new(&format!("tp-{b}"), batch))
            .await
            .unwrap();
        assert_eq!(outcome.accepted, BATCH as u64);
    }
    let elapsed = clock.elapsed().as_secs_f64();
    println!(
        "{name}: star ingest {:.0} samples/s ({BATCHES} batches of {BATCH} in {elapsed:.2} s)",
        (BATCH * BATCHES) as f64 / elapsed
    );
    let orbit: Vec<Vec<OrbitSample>> = (0..BATCHES)
        .map(|b| orbit_samples(start.plus_seconds(b as f64 * 100_000.0), BATCH, 1.0))
        .collect();
    let clock = std::time::Instant::now();
    for (b, batch) in orbit.iter().enumerate() {
        store
            .ingest_orbit_batch(Batch::new(&format!("tpo-{b}"), batch))
            .await
            .unwrap();
    }
    let elapsed = clock.elapsed().as_secs_f64();
    println!(
        "{name}: orbit ingest {:.0} samples/s",
        (BATCH * BATCHES) as f64 / elapsed
    );
    let clock = std::time::Instant::now();
    let read = store
        .star_samples(start, start.plus_seconds(86_400.0))
        .await
        .unwrap();
    println!(
        "{name}: read back {} star samples in {:.2} s",
        read.len(),
        clock.elapsed().as_secs_f64()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "a measurement, not a test"]
async fn throughput_sqlite() {
    let backend = Backend::sqlite().await;
    run(backend, |store, _| async move {
        measure_ingest("sqlite", &*store).await
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "a measurement, not a test"]
async fn throughput_postgres() {
    let backend = Backend::postgres().await;
    run(backend, |store, _| async move {
        measure_ingest("postgres", &*store).await
    })
    .await;
}

// ---------------------------------------------------------------------------------------------
// The telemetry cache across replicas

/// Two processes on one database: `replica` reads through its cache, `other` writes. The
/// other's batches are seen once the stamp period has passed, and at once with a period of 0;
/// the replica's own batches are seen at once.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cached_store_sees_another_replicas_batches_within_the_stamp_period() {
    let database = Database::fresh(common::Backend::Sqlite).await;
    let url = database.url();
    let inner = Arc::new(SqliteStore::connect(&url).await.unwrap());
    let other = SqliteStore::connect(&url).await.unwrap();
    let start = utc("2022-03-01T00:00:00Z");
    let end = start.plus_seconds(60.0);
    let period = Duration::from_millis(300);
    let replica = CachedStore::new(inner.clone(), 1.0, period);
    let eager = CachedStore::new(inner.clone(), 1.0, Duration::ZERO);
    // A narrow read's first miss on a block reads only its rows, the second also starts
    // reading the block in the background; from then on the block is served from memory.
    assert!(replica.star_samples(start, end).await.unwrap().is_empty());
    assert!(eager.star_samples(start, end).await.unwrap().is_empty());
    assert_eq!((replica.cached_blocks(), eager.cached_blocks()), (0, 0));
    assert!(replica.star_samples(start, end).await.unwrap().is_empty());
    assert!(eager.star_samples(start, end).await.unwrap().is_empty());
    for _ in 0..500 {
        if replica.cached_blocks() == 1 && eager.cached_blocks() == 1 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert_eq!((replica.cached_blocks(), eager.cached_blocks()), (1, 1));

    let theirs = star_samples(start, 40, 0.25);
    other
        .ingest_star_batch(Batch::new("theirs", &theirs))
        .await
        .unwrap();
    assert_eq!(eager.star_samples(start, end).await.unwrap().len(), 120);
    assert!(
        replica.star_samples(start, end).await.unwrap().is_empty(),
        "served from memory within the period"
    );
    tokio::time::sleep(period).await;
    assert_eq!(replica.star_samples(start, end).await.unwrap().len(), 120);

    let ours = star_samples(start.plus_seconds(10.0), 40, 0.25);
    replica
        .ingest_star_batch(Batch::new("ours", &ours))
        .await
        .unwrap();
    assert_eq!(replica.star_samples(start, end).await.unwrap().len(), 240);

    other.close().await;
    inner.close().await;
    database.drop_it().await;
}
