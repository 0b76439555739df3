//! The production backend: PostgreSQL, shared by any number of service replicas.
//!
//! * **Sizing.** `star_samples` is range-partitioned by UTC day on `t`; the reasons and the
//!   numbers are at the top of `migrations/postgres/0001_init.sql` and in `docs/storage.md`.
//!   A day's partition is created on demand before the first batch that reaches it, in its
//!   own short transaction under an advisory lock: `CREATE TABLE … PARTITION OF` locks the
//!   parent exclusively, and doing it apart keeps that lock to milliseconds instead of the
//!   whole ingest transaction (an empty partition left by a failed batch holds no data).
//! * **Bulk ingest.** A batch is one transaction: the batch row (its primary key makes a replay,
//!   even a concurrent one, write nothing), then the samples: a binary `COPY` of the keys not
//!   stored yet, falling back to `INSERT … SELECT FROM UNNEST(arrays) ON CONFLICT DO NOTHING`
//!   when a concurrent batch raced it (see [`insert_new_star_rows`]), the per-day
//!   coverage counts, and the stored samples again as packed blocks, which long window
//!   reads come from (`pg_blocks`).
//! * **Jobs.** Claimed with `FOR UPDATE SKIP LOCKED` under a lease; times are the service's
//!   clock in TAI nanoseconds, so replicas need synchronised clocks (NTP), as any lease does.

use std::collections::HashSet;
use std::str::FromStr;
use std::sync::Mutex;
use std::time::Duration;

use async_trait::async_trait;

use crate::domain::eop::EopSample;
use sqlx::postgres::{PgConnectOptions, PgPoolOptions, PgQueryResult};
use sqlx::{Connection, PgConnection, PgPool, Postgres, Transaction};

use super::Retention;
use super::batch::{REPLAYED, check_replay, refuse_conflicts};
use super::pg_blocks::{self, NewBlocks};
use super::pg_copy;
use super::shared::{
    self, CoverageDelta, ModelRow, StarPlan, gap_nanos, plan_control_point_batch, plan_coverage,
    plan_orbit_batch, plan_star_batch, sensor_code, star_sample,
};
use super::sql::{self, Dialect};
use super::{
    AbsoluteDetail, AbsoluteId, AbsoluteVersion, Batch, ControlPointStore, DailyControlPoints,
    DailyCoverage, EopStore, IngestOutcome, InstallationId, InstallationVersion, Job, JobId,
    JobRequest, JobStore, ModelId, ModelVersion, NewCalibration, Ping, SavedCalibration,
    StatusChange, StatusTransition, StoreError, TelemetryStore, VersionStore, now,
};
use crate::domain::control_points::ControlPoint;
use crate::domain::lifecycle::StatusEvent;
use crate::domain::{Instant, OrbitSample, Pair, Sensor, StarSample};

static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("./migrations/postgres");

/// Serialises partition creation across replicas (`pg_advisory_xact_lock`).
const PARTITION_LOCK: i64 = 0x616c_6665_7061_7274; // "alfepart"

/// The channel `enqueue_job` notifies and `listen_for_jobs` listens on.
const JOBS_CHANNEL: &str = "alfe_jobs";

/// The PostgreSQL backend.
#[derive(Debug)]
pub struct PgStore {
    pool: PgPool,
    /// Day partitions known to exist (by the TAI instant of their UTC midnight), so the
    /// steady state asks the catalogue nothing.
    partitions: Mutex<HashSet<i64>>,
    /// Windows at least this long (TAI ns) are read from the packed blocks.
    block_read_min_nanos: i64,
}

impl PgStore {
    /// Connect a pool to a `postgres://` URL and migrate the database.
    pub async fn connect(url: &str) -> Result<Self, StoreError> {
        let options = PgConnectOptions::from_str(url)
            .map_err(|e| StoreError::Other(format!("bad PostgreSQL URL: {e}")))?
            .application_name("alfe");
        // One direct connection first: an unreachable server fails at once (the pool would
        // retry until its acquire timeout), and the migrations run on it.
        let mut first = PgConnection::connect_with(&options)
            .await
            .map_err(map_err)?;
        MIGRATOR.run(&mut first).await.map_err(map_migrate_err)?;
        first.close().await.map_err(map_err)?;
        let pool = PgPoolOptions::new()
            .max_connections(10)
            .acquire_timeout(Duration::from_secs(10))
            .connect_lazy_with(options);
        Ok(Self {
            pool,
            partitions: Mutex::new(HashSet::new()),
            block_read_min_nanos: pg_blocks::BLOCK_READ_MIN_NANOS,
        })
    }

    /// Read windows of at least `min_window_s` from the packed blocks (default: ten minutes;
    /// shorter windows go by the key index). The storage contract runs a second PostgreSQL
    /// suite with zero, so that every one of its reads takes the blocks.
    pub fn reading_blocks_from(mut self, min_window_s: f64) -> Self {
        self.block_read_min_nanos = (min_window_s * 1e9) as i64;
        self
    }

    /// Close the pool, waiting for connections in use to be returned.
    pub async fn close(&self) {
        self.pool.close().await;
    }

    /// Retention: drop the UTC day holding `day` (its partition, blocks and coverage rows) in one
    /// transaction; `false` when no partition held that day. Instant and bloat-free, unlike a
    /// `DELETE` of a million rows. Other replicas that cached the partition recreate it if a
    /// late batch for that day arrives.
    pub async fn drop_star_day(&self, day: Instant) -> Result<bool, StoreError> {
        let (start, end) = shared::utc_day(day.tai_nanos())?;
        let name = partition_name(start);
        let mut tx = self.pool.begin().await.map_err(map_err)?;
        sqlx::query("SELECT pg_advisory_xact_lock($1)")
            .bind(PARTITION_LOCK)
            .execute(&mut *tx)
            .await
            .map_err(map_err)?;
        let exists: Option<String> = sqlx::query_scalar("SELECT to_regclass($1)::text")
            .bind(&name)
            .fetch_one(&mut *tx)
            .await
            .map_err(map_err)?;
        if exists.is_some() {
            // The name is built from a date: only digits and a fixed prefix.
            sqlx::query(sqlx::AssertSqlSafe(format!("DROP TABLE {name}")))
                .execute(&mut *tx)
                .await
                .map_err(map_err)?;
            sqlx::query("DELETE FROM star_coverage WHERE day = $1")
                .bind(start)
                .execute(&mut *tx)
                .await
                .map_err(map_err)?;
            // A block lies inside one day (the ingest cuts runs by day).
            sqlx::query("DELETE FROM star_sample_blocks WHERE t_first >= $1 AND t_first < $2")
                .bind(start)
                .bind(end)
                .execute(&mut *tx)
                .await
                .map_err(map_err)?;
        }
        tx.commit().await.map_err(map_err)?;
        self.known_partitions().remove(&start);
        Ok(exists.is_some())
    }

    fn known_partitions(&self) -> std::sync::MutexGuard<'_, HashSet<i64>> {
        // The set is only a cache: a panic elsewhere cannot leave it wrong, only incomplete.
        self.partitions
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Make sure the day partitions for `days` exist.
    async fn ensure_partitions(&self, days: &[(i64, i64)]) -> Result<(), StoreError> {
        let missing: Vec<(i64, i64)> = {
            let known = self.known_partitions();
            days.iter()
                .copied()
                .filter(|d| !known.contains(&d.0))
                .collect()
        };
        if missing.is_empty() {
            return Ok(());
        }
        let names = missing
            .iter()
            .map(|&(start, _)| partition_name(start))
            .collect::<Vec<_>>();
        // Existing partitions (after a restart, or created by another replica) need no DDL.
        let absent: Vec<String> = sqlx::query_scalar(
            "SELECT name FROM UNNEST($1::text[]) AS name WHERE to_regclass(name) IS NULL",
        )
        .bind(&names)
        .fetch_all(&self.pool)
        .await
        .map_err(map_err)?;
        if !absent.is_empty() {
            let mut tx = self.pool.begin().await.map_err(map_err)?;
            sqlx::query("SELECT pg_advisory_xact_lock($1)")
                .bind(PARTITION_LOCK)
                .execute(&mut *tx)
                .await
                .map_err(map_err)?;
            for (name, &(start, end)) in names.iter().zip(&missing) {
                if absent.contains(name) {
                    // Only integers and a name built from a date go into this statement.
                    let ddl = format!(
                        "CREATE TABLE IF NOT EXISTS {name} PARTITION OF star_samples \
                         FOR VALUES FROM ({start}) TO ({end})"
                    );
                    sqlx::query(sqlx::AssertSqlSafe(ddl))
                        .execute(&mut *tx)
                        .await
                        .map_err(map_err)?;
                }
            }
            tx.commit().await.map_err(map_err)?;
        }
        self.known_partitions()
            .extend(missing.iter().map(|&(start, _)| start));
        Ok(())
    }

    /// One attempt at a star batch.
    async fn ingest_star_once(
        &self,
        batch: &Batch<'_, StarSample>,
        plan: &StarPlan<'_>,
    ) -> Result<IngestOutcome, AttemptError> {
        let count = batch.samples.len();
        let mut tx = self.pool.begin().await?;
        let Some(seq) = open_batch(&mut tx, "star", batch).await? else {
            tx.rollback().await?;
            return Ok(REPLAYED);
        };
        let (coverage, blocks) = match insert_new_star_rows(&mut tx, seq, plan).await? {
            Some(stored) => stored,
            None => insert_star_rows_on_conflict(&mut tx, seq, plan).await?,
        };
        let accepted = coverage.total_samples();
        if accepted < count as u64 {
            let held = stored_star_rows(&mut tx, seq, plan).await?;
            refuse_conflicts(batch.samples, &held)?;
        }
        blocks.insert(&mut tx, seq).await?;
        if !coverage.is_empty() {
            let (mut days, mut sensors, mut counts, mut valid) =
                (Vec::new(), Vec::new(), Vec::new(), Vec::new());
            for (day, sensor, n, v) in coverage.rows() {
                days.push(day);
                sensors.push(sensor);
                counts.push(n);
                valid.push(v);
            }
            sqlx::query(
                "INSERT INTO star_coverage AS c (day, sensor, samples, valid) \
                 SELECT * FROM UNNEST($1::bigint[], $2::smallint[], $3::bigint[], $4::bigint[]) \
                 ON CONFLICT (day, sensor) DO UPDATE \
                 SET samples = c.samples + EXCLUDED.samples, valid = c.valid + EXCLUDED.valid",
            )
            .bind(&days)
            .bind(&sensors)
            .bind(&counts)
            .bind(&valid)
            .execute(&mut *tx)
            .await?;
        }
        let outcome = IngestOutcome {
            accepted,
            duplicates: count as u64 - accepted,
            replayed: false,
        };
        close_batch(&mut tx, seq, &outcome).await?;
        tx.commit().await?;
        Ok(outcome)
    }
}

/// Queries no part of the service runs (the storage contract suite does): kept out of the
/// [`Store`](super::Store) traits so that no other store has to provide them.
impl PgStore {
    /// The last *valid* sample of `sensor` at or before `t` and the first valid one at or
    /// after it, each only if within `max_gap_s` of `t`.
    pub async fn star_samples_around(
        &self,
        sensor: Sensor,
        t: Instant,
        max_gap_s: f64,
    ) -> Result<(Option<StarSample>, Option<StarSample>), StoreError> {
        let gap = gap_nanos(max_gap_s);
        let t = t.tai_nanos();
        let rows: Vec<AroundColumns> = sqlx::query_as(
            "(SELECT 0, sensor, t, qw, qx, qy, qz, valid FROM star_samples \
               WHERE sensor = $1 AND t <= $2 AND t >= $3 AND valid ORDER BY t DESC LIMIT 1) \
             UNION ALL \
             (SELECT 1, sensor, t, qw, qx, qy, qz, valid FROM star_samples \
               WHERE sensor = $1 AND t >= $2 AND t <= $4 AND valid ORDER BY t LIMIT 1)",
        )
        .bind(sensor_code(sensor))
        .bind(t)
        .bind(t.saturating_sub(gap))
        .bind(t.saturating_add(gap))
        .fetch_all(&self.pool)
        .await
        .map_err(map_err)?;
        let (mut before, mut after) = (None, None);
        for (side, sensor, t, w, x, y, z, valid) in rows {
            let sample = Some(star_from_columns((sensor, t, w, x, y, z, valid))?);
            if side == 0 {
                before = sample;
            } else {
                after = sample;
            }
        }
        Ok((before, after))
    }

    /// Up to `n` orbit samples at or before `t` and up to `n` after it, ordered by `t`,
    /// each within `max_gap_s` of `t`.
    pub async fn orbit_samples_around(
        &self,
        t: Instant,
        n: u32,
        max_gap_s: f64,
    ) -> Result<Vec<OrbitSample>, StoreError> {
        let gap = gap_nanos(max_gap_s);
        let t = t.tai_nanos();
        let rows: Vec<OrbitColumns> = sqlx::query_as(
            "(SELECT t, x, y, z, vx, vy, vz FROM orbit_samples \
               WHERE t <= $1 AND t >= $2 ORDER BY t DESC LIMIT $4) \
             UNION ALL \
             (SELECT t, x, y, z, vx, vy, vz FROM orbit_samples \
               WHERE t > $1 AND t <= $3 ORDER BY t LIMIT $4) \
             ORDER BY t",
        )
        .bind(t)
        .bind(t.saturating_sub(gap))
        .bind(t.saturating_add(gap))
        .bind(i64::from(n))
        .fetch_all(&self.pool)
        .await
        .map_err(map_err)?;
        Ok(rows.into_iter().map(shared::orbit_sample).collect())
    }

    /// Store a calibration outside any job.
    pub async fn save_calibration(
        &self,
        calibration: &NewCalibration,
    ) -> Result<SavedCalibration, StoreError> {
        let mut tx = self.pool.begin().await.map_err(map_err)?;
        let saved =
            sql::insert_calibration::<Postgres>(&mut tx, calibration, "stored outside a job")
                .await?;
        tx.commit().await.map_err(map_err)?;
        Ok(saved)
    }
}

/// Star rows as the column arrays `UNNEST` takes.
#[derive(Debug, Default)]
struct StarArrays {
    t: Vec<i64>,
    q: [Vec<f64>; 4],
    sensor: Vec<i16>,
    valid: Vec<bool>,
}

impl StarArrays {
    fn push(&mut self, sample: &StarSample) {
        self.t.push(sample.t.tai_nanos());
        for (column, value) in self
            .q
            .iter_mut()
            .zip(shared::quaternion_parts(&sample.q_j2000_from_sensor))
        {
            column.push(value);
        }
        self.sensor.push(sensor_code(sample.sensor));
        self.valid.push(sample.valid);
    }
}

/// The fast path: learn which keys are stored already, then `COPY` only the new rows.
/// `ON CONFLICT DO NOTHING` makes every row a speculative insertion, which on this machine
/// doubles the server's cost (35 ms instead of 18 ms for 10 000 rows, and COPY less still).
///
/// Each run's stored keys are read with one index range scan (capped: a run whose range is
/// dense with other stored samples is left to the slow path). The copy runs under a
/// savepoint: if a concurrent batch committed one of the same keys in the meantime, it fails
/// with a unique violation, is rolled back to the savepoint, and `None` sends the caller to
/// the slow path; the same for a range too dense to read. `Some` is the coverage and the
/// blocks of what was inserted.
async fn insert_new_star_rows(
    tx: &mut Transaction<'static, Postgres>,
    batch: i32,
    plan: &StarPlan<'_>,
) -> Result<Option<(CoverageDelta, NewBlocks)>, sqlx::Error> {
    if plan.runs.is_empty() {
        return Ok(Some(Default::default()));
    }
    let (mut sensors, mut lows, mut highs, mut caps) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for run in &plan.runs {
        sensors.push(sensor_code(run.sensor));
        // Runs are sorted by t and never empty.
        lows.push(run.samples.first().map_or(0, |s| s.t.tai_nanos()));
        highs.push(run.samples.last().map_or(0, |s| s.t.tai_nanos()));
        caps.push(2 * run.samples.len() as i64 + 1);
    }
    let stored: Vec<(i64, i64)> = sqlx::query_as(
        "SELECT r.run, s.t FROM UNNEST($1::smallint[], $2::bigint[], $3::bigint[], $4::bigint[]) \
           WITH ORDINALITY AS r(sensor, lo, hi, cap, run) \
         CROSS JOIN LATERAL (SELECT t FROM star_samples \
           WHERE sensor = r.sensor AND t >= r.lo AND t <= r.hi ORDER BY t LIMIT r.cap) AS s",
    )
    .bind(&sensors)
    .bind(&lows)
    .bind(&highs)
    .bind(&caps)
    .fetch_all(&mut **tx)
    .await?;
    let mut stored_by_run: Vec<HashSet<i64>> = vec![HashSet::new(); plan.runs.len()];
    for (run, t) in stored {
        if let Some(set) = usize::try_from(run - 1)
            .ok()
            .and_then(|i| stored_by_run.get_mut(i))
        {
            set.insert(t);
        }
    }
    let mut coverage = CoverageDelta::default();
    let mut blocks = NewBlocks::default();
    let mut all_new: Vec<&StarSample> =
        Vec::with_capacity(plan.runs.iter().map(|r| r.samples.len()).sum());
    for ((run, stored), cap) in plan.runs.iter().zip(&stored_by_run).zip(&caps) {
        if stored.len() as i64 >= *cap {
            return Ok(None);
        }
        let new: Vec<&StarSample> = run
            .samples
            .iter()
            .copied()
            .filter(|s| !stored.contains(&s.t.tai_nanos()))
            .collect();
        coverage.add_samples(run, &new);
        blocks.push_run(run, &new);
        all_new.extend(new);
    }
    if all_new.is_empty() {
        return Ok(Some((coverage, blocks)));
    }
    // In the key's order, (t, sensor): new keys are appended to the index's rightmost leaf
    // (migration 0009).
    all_new.sort_unstable_by_key(|s| (s.t, s.sensor));
    let mut rows = CopyBuffer::new(all_new.len(), 93);
    for sample in all_new {
        rows.star_row(sample, batch);
    }
    let copied = copy_new_rows(
        tx,
        "COPY star_samples (t, qw, qx, qy, qz, batch, sensor, valid) FROM STDIN (FORMAT binary)",
        rows,
    )
    .await?;
    Ok(copied.then_some((coverage, blocks)))
}

/// `COPY … FROM STDIN (FORMAT binary)` of `rows` under a savepoint. COPY batches heap inserts
/// (several rows per WAL record) and skips SQL parsing of values: cheaper still than a plain
/// `INSERT … SELECT FROM UNNEST`. `false` (rolled back to the savepoint) when a key is already
/// stored: a concurrent batch committed it after the caller looked.
async fn copy_new_rows(
    tx: &mut Transaction<'static, Postgres>,
    statement: &str,
    rows: CopyBuffer,
) -> Result<bool, sqlx::Error> {
    sqlx::query("SAVEPOINT alfe_new_rows")
        .execute(&mut **tx)
        .await?;
    let copied = async {
        let mut copy = tx.copy_in_raw(statement).await?;
        copy.send(rows.finish()).await?;
        copy.finish().await
    }
    .await;
    match copied {
        Ok(_) => {
            sqlx::query("RELEASE SAVEPOINT alfe_new_rows")
                .execute(&mut **tx)
                .await?;
            Ok(true)
        }
        Err(sqlx::Error::Database(db)) if db.kind() == sqlx::error::ErrorKind::UniqueViolation => {
            sqlx::query("ROLLBACK TO SAVEPOINT alfe_new_rows")
                .execute(&mut **tx)
                .await?;
            Ok(false)
        }
        Err(other) => Err(other),
    }
}

/// Rows in PostgreSQL's binary COPY format: a header, per row a field count and each field as
/// a length and its big-endian bytes, and a trailer.
#[derive(Debug)]
struct CopyBuffer {
    data: Vec<u8>,
    rows: usize,
}

impl CopyBuffer {
    fn new(rows: usize, bytes_per_row: usize) -> Self {
        let mut data = Vec::with_capacity(21 + rows * bytes_per_row);
        data.extend_from_slice(b"PGCOPY\n\xff\r\n\0");
        data.extend_from_slice(&0i32.to_be_bytes()); // flags: no OIDs
        data.extend_from_slice(&0i32.to_be_bytes()); // no header extension
        Self { data, rows: 0 }
    }

    fn is_empty(&self) -> bool {
        self.rows == 0
    }

    fn begin_row(&mut self, fields: i16) {
        self.rows += 1;
        self.data.extend_from_slice(&fields.to_be_bytes());
    }

    fn field(&mut self, bytes: &[u8]) {
        // Fields here are 1 to 8 bytes long.
        self.data
            .extend_from_slice(&(bytes.len() as i32).to_be_bytes());
        self.data.extend_from_slice(bytes);
    }

    /// `(t, qw, qx, qy, qz, batch, sensor, valid)`.
    fn star_row(&mut self, sample: &StarSample, batch: i32) {
        self.begin_row(8);
        self.field(&sample.t.tai_nanos().to_be_bytes());
        for value in shared::quaternion_parts(&sample.q_j2000_from_sensor) {
            self.field(&value.to_be_bytes());
        }
        self.field(&batch.to_be_bytes());
        self.field(&sensor_code(sample.sensor).to_be_bytes());
        self.field(&[u8::from(sample.valid)]);
    }

    /// `(t, x, y, z, vx, vy, vz, batch)`.
    fn orbit_row(&mut self, sample: &OrbitSample, batch: i32) {
        self.begin_row(8);
        self.field(&sample.t.tai_nanos().to_be_bytes());
        for value in sample.position_m.iter().chain(sample.velocity_mps.iter()) {
            self.field(&value.to_be_bytes());
        }
        self.field(&batch.to_be_bytes());
    }

    fn finish(mut self) -> Vec<u8> {
        self.data.extend_from_slice(&(-1i16).to_be_bytes());
        self.data
    }
}

/// The slow path, correct under any concurrency: one `INSERT … ON CONFLICT DO NOTHING` of the
/// whole batch, whose `RETURNING` keys are the samples stored. Rows go in the key's order,
/// `(t, sensor)`, so two overlapping batches wait on each other's keys in the same order and
/// cannot deadlock (the fast path's `COPY` writes in that order too).
async fn insert_star_rows_on_conflict(
    tx: &mut Transaction<'static, Postgres>,
    batch: i32,
    plan: &StarPlan<'_>,
) -> Result<(CoverageDelta, NewBlocks), sqlx::Error> {
    let mut rows = StarArrays::default();
    for sample in plan.runs.iter().flat_map(|run| run.samples.iter()) {
        rows.push(sample);
    }
    let [qw, qx, qy, qz] = &rows.q;
    let inserted: Vec<(i16, i64)> = sqlx::query_as(
        "INSERT INTO star_samples (t, qw, qx, qy, qz, batch, sensor, valid) \
         SELECT t, qw, qx, qy, qz, $8, sensor, valid \
         FROM UNNEST($1::bigint[], $2::float8[], $3::float8[], $4::float8[], \
                     $5::float8[], $6::smallint[], $7::bool[]) \
           AS u(t, qw, qx, qy, qz, sensor, valid) \
         ORDER BY t, sensor \
         ON CONFLICT DO NOTHING \
         RETURNING sensor, t",
    )
    .bind(&rows.t)
    .bind(qw)
    .bind(qx)
    .bind(qy)
    .bind(qz)
    .bind(&rows.sensor)
    .bind(&rows.valid)
    .bind(batch)
    .fetch_all(&mut **tx)
    .await?;
    let inserted: HashSet<(i16, i64)> = inserted.into_iter().collect();
    let mut coverage = CoverageDelta::default();
    let mut blocks = NewBlocks::default();
    for run in &plan.runs {
        let stored: Vec<&StarSample> = run
            .samples
            .iter()
            .copied()
            .filter(|s| inserted.contains(&(sensor_code(run.sensor), s.t.tai_nanos())))
            .collect();
        coverage.add_samples(run, &stored);
        blocks.push_run(run, &stored);
    }
    Ok((coverage, blocks))
}

/// The orbit slow path: one `INSERT … SELECT FROM UNNEST … ON CONFLICT DO NOTHING` of the
/// rows (sorted by t); how many were inserted.
async fn insert_orbit_rows_on_conflict(
    tx: &mut Transaction<'static, Postgres>,
    batch: i32,
    rows: &[&OrbitSample],
) -> Result<u64, sqlx::Error> {
    let t: Vec<i64> = rows.iter().map(|s| s.t.tai_nanos()).collect();
    let column = |f: fn(&OrbitSample) -> f64| rows.iter().map(|s| f(s)).collect::<Vec<f64>>();
    Ok(sqlx::query(
        "INSERT INTO orbit_samples (t, x, y, z, vx, vy, vz, batch) \
         SELECT t, x, y, z, vx, vy, vz, $8 \
         FROM UNNEST($1::bigint[], $2::float8[], $3::float8[], $4::float8[], $5::float8[], \
                     $6::float8[], $7::float8[]) AS u(t, x, y, z, vx, vy, vz) \
         ON CONFLICT DO NOTHING",
    )
    .bind(&t)
    .bind(column(|s| s.position_m.x))
    .bind(column(|s| s.position_m.y))
    .bind(column(|s| s.position_m.z))
    .bind(column(|s| s.velocity_mps.x))
    .bind(column(|s| s.velocity_mps.y))
    .bind(column(|s| s.velocity_mps.z))
    .bind(batch)
    .execute(&mut **tx)
    .await?
    .rows_affected())
}

/// The orbit twin of [`insert_new_star_rows`]: read the stored times in the batch's range
/// (capped), `COPY` the rest under a savepoint; `None` sends the caller to the
/// `ON CONFLICT` path (range too dense, or a concurrent batch won a key).
async fn insert_new_orbit_rows(
    tx: &mut Transaction<'static, Postgres>,
    batch: i32,
    rows: &[&OrbitSample],
) -> Result<Option<u64>, sqlx::Error> {
    let (Some(first), Some(last)) = (rows.first(), rows.last()) else {
        return Ok(Some(0));
    };
    let cap = 2 * rows.len() as i64 + 1;
    let stored: Vec<i64> = sqlx::query_scalar(
        "SELECT t FROM orbit_samples WHERE t >= $1 AND t <= $2 ORDER BY t LIMIT $3",
    )
    .bind(first.t.tai_nanos())
    .bind(last.t.tai_nanos())
    .bind(cap)
    .fetch_all(&mut **tx)
    .await?;
    if stored.len() as i64 >= cap {
        return Ok(None);
    }
    let stored: HashSet<i64> = stored.into_iter().collect();
    let mut new = CopyBuffer::new(rows.len(), 102);
    for sample in rows.iter().filter(|s| !stored.contains(&s.t.tai_nanos())) {
        new.orbit_row(sample, batch);
    }
    if new.is_empty() {
        return Ok(Some(0));
    }
    let count = new.rows as u64;
    let copied = copy_new_rows(
        tx,
        "COPY orbit_samples (t, x, y, z, vx, vy, vz, batch) FROM STDIN (FORMAT binary)",
        new,
    )
    .await?;
    Ok(copied.then_some(count))
}

/// The rows other batches stored under the keys of `plan`, which [`refuse_conflicts`]
/// compares with the batch. Only run when the ingest found duplicates: one index probe per
/// key, bounded by the batch, however dense the stored range.
async fn stored_star_rows(
    tx: &mut Transaction<'static, Postgres>,
    batch: i32,
    plan: &StarPlan<'_>,
) -> Result<Vec<StarSample>, StoreError> {
    let (mut sensors, mut times) = (Vec::new(), Vec::new());
    for run in &plan.runs {
        for sample in &run.samples {
            sensors.push(sensor_code(run.sensor));
            times.push(sample.t.tai_nanos());
        }
    }
    let rows: Vec<StarColumns> = sqlx::query_as(
        "SELECT s.sensor, s.t, s.qw, s.qx, s.qy, s.qz, s.valid \
         FROM UNNEST($1::smallint[], $2::bigint[]) AS k(sensor, t) \
         JOIN star_samples s ON s.sensor = k.sensor AND s.t = k.t \
         WHERE s.batch <> $3",
    )
    .bind(&sensors)
    .bind(&times)
    .bind(batch)
    .fetch_all(&mut **tx)
    .await
    .map_err(map_err)?;
    rows.into_iter().map(star_from_columns).collect()
}

/// The orbit twin of [`stored_star_rows`].
async fn stored_orbit_rows(
    tx: &mut Transaction<'static, Postgres>,
    batch: i32,
    rows: &[&OrbitSample],
) -> Result<Vec<OrbitSample>, StoreError> {
    let times: Vec<i64> = rows.iter().map(|s| s.t.tai_nanos()).collect();
    let stored: Vec<OrbitColumns> = sqlx::query_as(
        "SELECT o.t, o.x, o.y, o.z, o.vx, o.vy, o.vz \
         FROM UNNEST($1::bigint[]) AS k(t) JOIN orbit_samples o ON o.t = k.t \
         WHERE o.batch <> $2",
    )
    .bind(&times)
    .bind(batch)
    .fetch_all(&mut **tx)
    .await
    .map_err(map_err)?;
    Ok(stored.into_iter().map(shared::orbit_sample).collect())
}

/// The points other batches stored for the images of a batch (an image's few hundred points,
/// by the key's leading column), for [`refuse_conflicts`].
async fn stored_control_points(
    tx: &mut Transaction<'static, Postgres>,
    batch: i32,
    image_ids: &[&str],
) -> Result<Vec<ControlPoint>, StoreError> {
    let mut images = image_ids.to_vec();
    images.dedup();
    let rows: Vec<shared::ControlPointColumns> = sqlx::query_as(
        "SELECT image_id, pair, t, sample, lat_deg, lon_deg, height_m, sigma_m \
         FROM control_points WHERE image_id = ANY($1) AND batch <> $2",
    )
    .bind(&images)
    .bind(batch)
    .fetch_all(&mut **tx)
    .await
    .map_err(map_err)?;
    rows.into_iter().map(shared::control_point).collect()
}

/// `star_samples_pYYYYMMDD`, the partition of the UTC day starting at `day_start`.
fn partition_name(day_start: i64) -> String {
    let (year, month, day, ..) = Instant::from_tai_nanos(day_start).to_utc();
    format!("star_samples_p{year:04}{month:02}{day:02}")
}

/// Why one attempt at a star batch failed: a row routed to a day whose partition was
/// dropped (retention) after this process cached it is worth one retry.
enum AttemptError {
    MissingPartition(sqlx::Error),
    Store(StoreError),
}

impl From<sqlx::Error> for AttemptError {
    fn from(error: sqlx::Error) -> Self {
        if is_missing_partition(&error) {
            Self::MissingPartition(error)
        } else {
            Self::Store(map_err(error))
        }
    }
}

impl From<StoreError> for AttemptError {
    fn from(error: StoreError) -> Self {
        Self::Store(error)
    }
}

impl From<AttemptError> for StoreError {
    fn from(error: AttemptError) -> Self {
        match error {
            AttemptError::MissingPartition(error) => map_err(error),
            AttemptError::Store(error) => error,
        }
    }
}

/// Record a new batch and return its provenance number; `None` when its id is stored with
/// the same content (a replay), [`StoreError::BatchConflict`] with other content. A
/// concurrent transaction inserting the same id makes this wait for it: if it commits, the
/// digest it stored decides (each statement reads the latest committed rows).
async fn open_batch<S>(
    tx: &mut Transaction<'static, Postgres>,
    kind: &str,
    batch: &Batch<'_, S>,
) -> Result<Option<i32>, StoreError> {
    let seq: Option<i32> = sqlx::query_scalar(
        "INSERT INTO batches (kind, batch_id, samples, received_at, digest) \
         VALUES ($1, $2, $3, $4, $5) ON CONFLICT (kind, batch_id) DO NOTHING RETURNING seq",
    )
    .bind(kind)
    .bind(batch.id)
    .bind(i32::try_from(batch.samples.len()).unwrap_or(i32::MAX))
    .bind(now().tai_nanos())
    .bind(&batch.digest.as_bytes()[..])
    .fetch_optional(&mut **tx)
    .await
    .map_err(map_err)?;
    if seq.is_none() {
        let stored = sql::stored_digest::<Postgres>(&mut **tx, kind, batch.id).await?;
        check_replay(batch, stored.as_deref())?;
    }
    Ok(seq)
}

async fn close_batch(
    tx: &mut Transaction<'static, Postgres>,
    seq: i32,
    outcome: &IngestOutcome,
) -> Result<(), sqlx::Error> {
    sqlx::query("UPDATE batches SET accepted = $1, duplicates = $2 WHERE seq = $3")
        .bind(i32::try_from(outcome.accepted).unwrap_or(i32::MAX))
        .bind(i32::try_from(outcome.duplicates).unwrap_or(i32::MAX))
        .bind(seq)
        .execute(&mut **tx)
        .await?;
    Ok(())
}

/// A row routed to a day with no partition: the partition was dropped (retention) after this
/// process cached it.
fn is_missing_partition(error: &sqlx::Error) -> bool {
    matches!(error, sqlx::Error::Database(db)
        if db.code().as_deref() == Some("23514") && db.message().contains("no partition"))
}

/// SQLSTATEs that mean "cannot serve now, retry": connection exceptions (08), insufficient
/// resources (53), operator intervention (57: shutdown, cancel), serialization failure and
/// deadlock (40001, 40P01), lock not available (55P03).
fn is_unavailable_state(code: &str) -> bool {
    code.starts_with("08")
        || code.starts_with("53")
        || code.starts_with("57")
        || matches!(code, "40001" | "40P01" | "55P03")
}

pub(super) fn map_err(error: sqlx::Error) -> StoreError {
    if let sqlx::Error::Database(db) = &error {
        let code = db.code().unwrap_or_default();
        if is_unavailable_state(&code) {
            return StoreError::Unavailable(db.to_string());
        }
        if db.kind() == sqlx::error::ErrorKind::UniqueViolation {
            return StoreError::Conflict(db.to_string());
        }
        return StoreError::Other(db.to_string());
    }
    shared::map_generic(error)
}

fn map_migrate_err(error: sqlx::migrate::MigrateError) -> StoreError {
    match error {
        sqlx::migrate::MigrateError::Execute(e) => map_err(e),
        other => StoreError::Other(format!("migrating the PostgreSQL database: {other}")),
    }
}

type StarColumns = (i16, i64, f64, f64, f64, f64, bool);
/// The side of `t` (0 before, 1 after), then the star columns.
type AroundColumns = (i32, i16, i64, f64, f64, f64, f64, bool);
type OrbitColumns = (i64, f64, f64, f64, f64, f64, f64);

fn star_from_columns(
    (sensor, t, w, x, y, z, valid): StarColumns,
) -> Result<StarSample, StoreError> {
    star_sample(i64::from(sensor), t, (w, x, y, z), valid)
}

impl Dialect for Postgres {
    const MODEL_COLUMNS: &'static str = "id, pair, epoch, window_start, window_end, segments, \
        harmonics, family, model::text AS model, residual_arcsec::text AS residual_arcsec, \
        fourier::text AS fourier, fourier_residual_arcsec::text AS fourier_residual_arcsec, \
        installation_id, created_at, status, checks::text AS checks";
    const JOB_COLUMNS: &'static str = "id, window_start, window_end, segments, harmonics, \
        status, attempts, worker, lease_until, installation_id, model_ids::text AS model_ids, \
        absolute, absolute_version, absolute_skipped, error, created_at, updated_at";
    const ABSOLUTE_COLUMNS: &'static str = "id, epoch, window_start, window_end, \
        summary::text AS summary, correction::text AS correction, installation_id, created_at, status, checks::text AS checks";
    const REVIEW_COLUMNS: &'static str = "status, checks::text AS checks";
    const ABSOLUTE_DETAIL: &'static str = "detail::text";
    const AS_JSON: &'static str = "::json";
    const LOCK_ROW: &'static str = " FOR UPDATE";
    // A job another replica is claiming right now is passed over, not waited for; the row is
    // re-checked against the WHERE clause once locked.
    const LOCK_UNLOCKED_ROW: &'static str = " FOR UPDATE SKIP LOCKED";

    fn map_err(error: sqlx::Error) -> StoreError {
        map_err(error)
    }

    fn rows_affected(result: &PgQueryResult) -> u64 {
        result.rows_affected()
    }
}

#[async_trait]
impl Ping for PgStore {
    async fn ping(&self) -> Result<(), StoreError> {
        sql::ping(&self.pool).await
    }
}

#[async_trait]
impl TelemetryStore for PgStore {
    async fn ingest_star_batch(
        &self,
        batch: Batch<'_, StarSample>,
    ) -> Result<IngestOutcome, StoreError> {
        let plan = plan_star_batch(batch.samples)?;
        self.ensure_partitions(&plan.days).await?;
        match self.ingest_star_once(&batch, &plan).await {
            Err(AttemptError::MissingPartition(_)) => {
                {
                    let mut known = self.known_partitions();
                    for (start, _) in &plan.days {
                        known.remove(start);
                    }
                }
                self.ensure_partitions(&plan.days).await?;
                self.ingest_star_once(&batch, &plan)
                    .await
                    .map_err(StoreError::from)
            }
            other => other.map_err(StoreError::from),
        }
    }

    async fn ingest_orbit_batch(
        &self,
        batch: Batch<'_, OrbitSample>,
    ) -> Result<IngestOutcome, StoreError> {
        let samples = batch.samples;
        let rows = plan_orbit_batch(samples);
        let mut tx = self.pool.begin().await.map_err(map_err)?;
        let Some(seq) = open_batch(&mut tx, "orbit", &batch).await? else {
            tx.rollback().await.map_err(map_err)?;
            return Ok(REPLAYED);
        };
        let accepted = match insert_new_orbit_rows(&mut tx, seq, &rows)
            .await
            .map_err(map_err)?
        {
            Some(accepted) => accepted,
            None => insert_orbit_rows_on_conflict(&mut tx, seq, &rows)
                .await
                .map_err(map_err)?,
        };
        if accepted < samples.len() as u64 {
            let held = stored_orbit_rows(&mut tx, seq, &rows).await?;
            refuse_conflicts(samples, &held)?;
        }
        let outcome = IngestOutcome {
            accepted,
            duplicates: samples.len() as u64 - accepted,
            replayed: false,
        };
        close_batch(&mut tx, seq, &outcome).await.map_err(map_err)?;
        tx.commit().await.map_err(map_err)?;
        Ok(outcome)
    }

    async fn star_samples(
        &self,
        start: Instant,
        end: Instant,
    ) -> Result<Vec<StarSample>, StoreError> {
        // Short windows go by the key, (t, sensor) since migration 0009 (before it, (sensor, t)
        // needed an always-true `sensor = ANY(..)` to be used for a range of t: without it a
        // single compensation's 4 s read was a scan of the whole day partition, 55 ms against
        // 0.15 ms), long ones by the packed blocks.
        if end.tai_nanos().saturating_sub(start.tai_nanos()) < self.block_read_min_nanos {
            return pg_copy::star_samples(&self.pool, start, end).await;
        }
        match pg_blocks::star_samples(&self.pool, start, end).await? {
            Some(samples) => Ok(samples),
            None => {
                tracing::warn!(
                    %start, %end,
                    "star sample blocks disagree with star_samples (a day changed outside \
                     alfe?): reading the rows"
                );
                pg_copy::star_samples(&self.pool, start, end).await
            }
        }
    }

    async fn orbit_samples(
        &self,
        start: Instant,
        end: Instant,
    ) -> Result<Vec<OrbitSample>, StoreError> {
        pg_copy::orbit_samples(&self.pool, start, end).await
    }

    async fn coverage(
        &self,
        start: Instant,
        end: Instant,
    ) -> Result<Vec<DailyCoverage>, StoreError> {
        let plan = plan_coverage(start, end)?;
        // One snapshot for the counted table and the counted edges.
        let mut tx = self
            .pool
            .begin_with("BEGIN ISOLATION LEVEL REPEATABLE READ READ ONLY")
            .await
            .map_err(map_err)?;
        let mut rows: Vec<(i64, i64, i64, i64)> = Vec::new();
        if let Some((from, to)) = plan.whole_days {
            let whole: Vec<(i64, i16, i64, i64)> = sqlx::query_as(
                "SELECT day, sensor, samples, valid FROM star_coverage \
                 WHERE day >= $1 AND day < $2",
            )
            .bind(from)
            .bind(to)
            .fetch_all(&mut *tx)
            .await
            .map_err(map_err)?;
            rows.extend(
                whole
                    .into_iter()
                    .map(|(day, sensor, n, valid)| (day, i64::from(sensor), n, valid)),
            );
        }
        for &(day, from, to) in &plan.partial {
            let counted: Vec<(i16, i64, i64)> = sqlx::query_as(
                "SELECT sensor, count(*), count(*) FILTER (WHERE valid) FROM star_samples \
                 WHERE t >= $1 AND t < $2 GROUP BY sensor",
            )
            .bind(from)
            .bind(to)
            .fetch_all(&mut *tx)
            .await
            .map_err(map_err)?;
            rows.extend(
                counted
                    .into_iter()
                    .map(|(sensor, n, valid)| (day, i64::from(sensor), n, valid)),
            );
        }
        tx.commit().await.map_err(map_err)?;
        shared::coverage_rows(rows)
    }

    async fn telemetry_stamp(&self) -> Result<String, StoreError> {
        // The count moves with every committed batch, even one whose `seq` is below the
        // maximum (sequences are handed out before commit, in any order).
        let (stamp,): (String,) = sqlx::query_as(
            "SELECT COUNT(*)::text || ':' || COALESCE(MAX(seq), 0)::text FROM batches",
        )
        .fetch_one(&self.pool)
        .await
        .map_err(map_err)?;
        Ok(stamp)
    }

    async fn drop_telemetry_before(&self, cutoff: Instant) -> Result<Retention, StoreError> {
        let mut retention = Retention::default();
        for (day, samples) in sql::star_days_before(&self.pool, cutoff).await? {
            let day = Instant::from_tai_nanos(day);
            self.drop_star_day(day).await?;
            retention.days.push(day);
            retention.star_samples += samples.max(0) as u64;
        }
        retention.orbit_samples = sql::delete_orbit_before(&self.pool, cutoff).await?;
        Ok(retention)
    }
}

#[async_trait]
impl ControlPointStore for PgStore {
    async fn ingest_control_point_batch(
        &self,
        batch: Batch<'_, ControlPoint>,
    ) -> Result<IngestOutcome, StoreError> {
        let rows = plan_control_point_batch(batch.samples)?;
        let mut tx = self.pool.begin().await.map_err(map_err)?;
        // The primary key makes a replay, even a concurrent one, write nothing.
        let seq: Option<i32> = sqlx::query_scalar(
            "INSERT INTO control_point_batches (batch_id, points, received_at, digest) \
             VALUES ($1, $2, $3, $4) ON CONFLICT (batch_id) DO NOTHING RETURNING seq",
        )
        .bind(batch.id)
        .bind(i32::try_from(batch.samples.len()).unwrap_or(i32::MAX))
        .bind(now().tai_nanos())
        .bind(&batch.digest.as_bytes()[..])
        .fetch_optional(&mut *tx)
        .await
        .map_err(map_err)?;
        let Some(seq) = seq else {
            let stored = sql::stored_control_point_digest::<Postgres>(&mut *tx, batch.id).await?;
            tx.rollback().await.map_err(map_err)?;
            check_replay(&batch, stored.as_deref())?;
            return Ok(REPLAYED);
        };
        let mut columns = ControlPointArrays::default();
        for row in &rows {
            columns.push(row);
        }
        // Rows go in key order, so overlapping batches wait on each other's keys in one
        // order and cannot deadlock.
        let accepted = sqlx::query(
            "INSERT INTO control_points \
               (image_id, t, sample, pair, day, lat_deg, lon_deg, height_m, sigma_m, batch) \
             SELECT image_id, t, sample, pair, day, lat_deg, lon_deg, height_m, sigma_m, $10 \
             FROM UNNEST($1::text[], $2::bigint[], $3::float8[], $4::text[], $5::bigint[], \
                         $6::float8[], $7::float8[], $8::float8[], $9::float8[]) \
               AS u(image_id, t, sample, pair, day, lat_deg, lon_deg, height_m, sigma_m) \
             ORDER BY image_id COLLATE \"C\", t, sample \
             ON CONFLICT DO NOTHING",
        )
        .bind(&columns.image_id)
        .bind(&columns.t)
        .bind(&columns.sample)
        .bind(&columns.pair)
        .bind(&columns.day)
        .bind(&columns.lat_deg)
        .bind(&columns.lon_deg)
        .bind(&columns.height_m)
        .bind(&columns.sigma_m)
        .bind(seq)
        .execute(&mut *tx)
        .await
        .map_err(map_err)?
        .rows_affected();
        if accepted < batch.samples.len() as u64 {
            let held = stored_control_points(&mut tx, seq, &columns.image_id).await?;
            refuse_conflicts(batch.samples, &held)?;
        }
        let outcome = IngestOutcome {
            accepted,
            duplicates: batch.samples.len() as u64 - accepted,
            replayed: false,
        };
        sqlx::query(
            "UPDATE control_point_batches SET accepted = $1, duplicates = $2 WHERE seq = $3",
        )
        .bind(i32::try_from(outcome.accepted).unwrap_or(i32::MAX))
        .bind(i32::try_from(outcome.duplicates).unwrap_or(i32::MAX))
        .bind(seq)
        .execute(&mut *tx)
        .await
        .map_err(map_err)?;
        tx.commit().await.map_err(map_err)?;
        Ok(outcome)
    }

    async fn control_points(
        &self,
        start: Instant,
        end: Instant,
    ) -> Result<Vec<ControlPoint>, StoreError> {
        pg_copy::control_points(&self.pool, start, end).await
    }

    async fn control_point_summary(
        &self,
        start: Instant,
        end: Instant,
    ) -> Result<Vec<DailyControlPoints>, StoreError> {
        sql::control_point_summary(&self.pool, start, end).await
    }
}

/// Control-point rows as the column arrays `UNNEST` takes.
#[derive(Debug, Default)]
struct ControlPointArrays<'a> {
    image_id: Vec<&'a str>,
    t: Vec<i64>,
    sample: Vec<f64>,
    pair: Vec<&'static str>,
    day: Vec<i64>,
    lat_deg: Vec<f64>,
    lon_deg: Vec<f64>,
    height_m: Vec<f64>,
    sigma_m: Vec<f64>,
}

impl<'a> ControlPointArrays<'a> {
    fn push(&mut self, row: &shared::ControlPointRow<'a>) {
        let p = row.point;
        self.image_id.push(p.image_id.as_str());
        self.t.push(p.t.tai_nanos());
        self.sample.push(row.sample);
        self.pair.push(p.pair.as_str());
        self.day.push(row.day);
        self.lat_deg.push(p.ground.lat_deg);
        self.lon_deg.push(p.ground.lon_deg);
        self.height_m.push(p.ground.height_m);
        self.sigma_m.push(p.sigma_m);
    }
}

#[async_trait]
impl VersionStore for PgStore {
    async fn versions_stamp(&self) -> Result<String, StoreError> {
        let (stamp,): (String,) = sqlx::query_as(
            "SELECT (SELECT COUNT(*) FROM model_versions)::text || ':' || \
             COALESCE((SELECT MAX(id) FROM model_versions), 0)::text || ':' || \
             (SELECT COUNT(*) FROM installation_versions)::text || ':' || \
             (SELECT COUNT(*) FROM version_events)::text",
        )
        .fetch_one(&self.pool)
        .await
        .map_err(map_err)?;
        Ok(stamp)
    }

    async fn models(&self, pair: Option<Pair>) -> Result<Vec<ModelVersion>, StoreError> {
        let rows: Vec<ModelRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
            "SELECT {} FROM model_versions WHERE $1::text IS NULL OR pair = $1 \
             ORDER BY epoch DESC, created_at DESC, id DESC",
            Postgres::MODEL_COLUMNS
        )))
        .bind(pair.map(Pair::as_str))
        .fetch_all(&self.pool)
        .await
        .map_err(map_err)?;
        rows.into_iter().map(ModelRow::into_version).collect()
    }

    async fn model(&self, id: ModelId) -> Result<Option<ModelVersion>, StoreError> {
        sql::model(&self.pool, id).await
    }

    async fn installations(&self) -> Result<Vec<InstallationVersion>, StoreError> {
        sql::installations(&self.pool).await
    }

    async fn installation(
        &self,
        id: InstallationId,
    ) -> Result<Option<InstallationVersion>, StoreError> {
        sql::installation(&self.pool, id).await
    }

    async fn absolute_versions(&self) -> Result<Vec<AbsoluteVersion>, StoreError> {
        sql::absolute_versions(&self.pool).await
    }

    async fn absolute_version(
        &self,
        id: AbsoluteId,
    ) -> Result<Option<(AbsoluteVersion, AbsoluteDetail)>, StoreError> {
        let mut conn = self.pool.acquire().await.map_err(map_err)?;
        sql::absolute_version::<Postgres>(&mut conn, id).await
    }

    async fn change_statuses(
        &self,
        changes: &[StatusChange],
    ) -> Result<Vec<StatusTransition>, StoreError> {
        let mut tx = self.pool.begin().await.map_err(map_err)?;
        let outcomes = sql::change_statuses::<Postgres>(&mut tx, changes).await?;
        if outcomes
            .iter()
            .all(|o| matches!(o, StatusTransition::Changed { .. }))
        {
            tx.commit().await.map_err(map_err)?;
        } else {
            tx.rollback().await.map_err(map_err)?;
        }
        Ok(outcomes)
    }

    async fn version_events(&self) -> Result<Vec<StatusEvent>, StoreError> {
        sql::version_events(&self.pool).await
    }
}

#[async_trait]
impl JobStore for PgStore {
    async fn enqueue_job(&self, request: &JobRequest) -> Result<(Job, bool), StoreError> {
        // Race-safe without a transaction (see `sql::enqueue_job`). Only if the pending job
        // finished between the two statements is there nothing to read: insert again.
        let mut conn = self.pool.acquire().await.map_err(map_err)?;
        for _ in 0..8 {
            if let Some(enqueued) = sql::enqueue_job::<Postgres>(&mut conn, request).await? {
                if enqueued.1 {
                    // The row is committed: every replica's listener may claim it now.
                    sqlx::query("SELECT pg_notify($1, $2)")
                        .bind(JOBS_CHANNEL)
                        .bind(enqueued.0.id.to_string())
                        .execute(&mut *conn)
                        .await
                        .map_err(map_err)?;
                }
                return Ok(enqueued);
            }
        }
        Err(StoreError::Unavailable(
            "identical jobs kept finishing while enqueuing; retry".into(),
        ))
    }

    async fn listen_for_jobs(&self, on_job: &(dyn Fn() + Send + Sync)) -> Result<(), StoreError> {
        let mut listener = sqlx::postgres::PgListener::connect_with(&self.pool)
            .await
            .map_err(map_err)?;
        listener.listen(JOBS_CHANNEL).await.map_err(map_err)?;
        on_job();
        loop {
            // `None`: the connection dropped and notifications may have been lost; the next
            // call reconnects, so wake the worker to look for itself.
            listener.try_recv().await.map_err(map_err)?;
            on_job();
        }
    }

    async fn claim_job(
        &self,
        worker: &str,
        lease_s: f64,
        max_attempts: u32,
    ) -> Result<Option<Job>, StoreError> {
        let mut tx = self.pool.begin().await.map_err(map_err)?;
        let job = sql::claim_job::<Postgres>(&mut tx, worker, lease_s, max_attempts).await?;
        tx.commit().await.map_err(map_err)?;
        Ok(job)
    }

    async fn renew_lease(
        &self,
        job: JobId,
        worker: &str,
        lease_s: f64,
    ) -> Result<bool, StoreError> {
        sql::renew_lease(&self.pool, job, worker, lease_s).await
    }

    async fn complete_job(
        &self,
        job: JobId,
        worker: &str,
        calibration: &NewCalibration,
    ) -> Result<Option<SavedCalibration>, StoreError> {
        let mut tx = self.pool.begin().await.map_err(map_err)?;
        let saved = sql::complete_job::<Postgres>(&mut tx, job, worker, calibration).await?;
        if saved.is_some() {
            tx.commit().await.map_err(map_err)?;
        } else {
            tx.rollback().await.map_err(map_err)?;
        }
        Ok(saved)
    }

    async fn fail_job(&self, job: JobId, worker: &str, error: &str) -> Result<bool, StoreError> {
        sql::fail_job(&self.pool, job, worker, error).await
    }

    async fn job(&self, id: JobId) -> Result<Option<Job>, StoreError> {
        sql::job(&self.pool, id).await
    }

    async fn jobs(&self, limit: u32) -> Result<Vec<Job>, StoreError> {
        sql::jobs(&self.pool, limit).await
    }
}

#[async_trait]
impl EopStore for PgStore {
    async fn store_eop(&self, samples: &[EopSample]) -> Result<u64, StoreError> {
        let mut tx = self.pool.begin().await.map_err(map_err)?;
        let stored = sql::store_eop::<Postgres>(&mut tx, samples).await?;
        tx.commit().await.map_err(map_err)?;
        Ok(stored)
    }

    async fn eop(&self) -> Result<Vec<EopSample>, StoreError> {
        sql::eop(&self.pool).await
    }
}
