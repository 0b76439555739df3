//! The embedded backend: one SQLite file, zero setup (the default).
//!
//! * **Durability.** The file runs in WAL mode with `synchronous=FULL`: the WAL is synced at
//!   every commit, so an acknowledged batch survives a process kill *and* a power loss.
//!   `NORMAL` would survive only the former; the sync costs one fsync per transaction, which a
//!   10 000-sample batch amortises to nothing.
//! * **One writer.** SQLite admits one writer at a time. Rather than let several connections
//!   race for the lock and sleep in the busy handler, every write goes through a pool of
//!   exactly one connection, whose queue serialises writers fairly without polling; each write
//!   transaction is `BEGIN IMMEDIATE`, so it holds the write lock from its first statement
//!   (another process sharing the file waits in the busy timeout instead of failing half-way).
//!   Reads use a separate pool and, under WAL, never block or wait for the writer.
//! * **Bulk ingest.** A batch is one transaction of multi-row `INSERT … ON CONFLICT DO
//!   NOTHING` statements of at most 256 rows, in a few fixed shapes that stay prepared in the
//!   connection's statement cache.

use std::str::FromStr;
use std::sync::LazyLock;
use std::time::Duration;

use async_trait::async_trait;

use crate::domain::eop::EopSample;
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteQueryResult,
    SqliteSynchronous,
};
use sqlx::{Sqlite, SqlitePool, Transaction};

use super::Retention;
use super::batch::{REPLAYED, check_replay, refuse_conflicts};
use super::shared::{
    self, CoverageDelta, ModelRow, chunk_sizes, gap_nanos, plan_control_point_batch, plan_coverage,
    plan_orbit_batch, plan_star_batch, sensor_code, star_sample,
};
use super::sql::{self, Dialect};
use super::sqlite_bulk::BulkReader;
use super::{
    AbsoluteDetail, AbsoluteId, AbsoluteVersion, Batch, ControlPointStore, DailyControlPoints,
    DailyCoverage, EopStore, IngestOutcome, InstallationId, InstallationVersion, Job, JobId,
    JobRequest, JobStore, ModelId, ModelVersion, NewCalibration, Ping, SavedCalibration,
    StatusChange, StatusTransition, StoreError, TelemetryStore, VersionStore, now,
};
use crate::domain::control_points::ControlPoint;
use crate::domain::lifecycle::StatusEvent;
use crate::domain::{Instant, OrbitSample, Pair, Sensor, StarSample};

static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("./migrations/sqlite");

/// Rows per multi-row INSERT at most (8 × 256 parameters, far below SQLite's 32 766).
const MAX_ROWS: usize = 256;

/// `INSERT` statements for 1, 2, 4 … 256 star rows, eight parameters a row.
///
/// Parameters are anonymous (`?`) on purpose: sqlx looks up the name of every parameter it
/// binds, and SQLite finds a *named* parameter by a linear scan, which made binding a
/// 256-row statement quadratic.
static STAR_INSERTS: LazyLock<Vec<String>> = LazyLock::new(|| {
    power_of_two_shapes(
        "INSERT INTO star_samples (sensor, valid, batch, t, qw, qx, qy, qz) VALUES ",
        "(?, ?, ?, ?, ?, ?, ?, ?)",
    )
});

/// `INSERT` statements for 1, 2, 4 … 256 orbit rows, eight parameters a row.
static ORBIT_INSERTS: LazyLock<Vec<String>> = LazyLock::new(|| {
    power_of_two_shapes(
        "INSERT INTO orbit_samples (batch, t, x, y, z, vx, vy, vz) VALUES ",
        "(?, ?, ?, ?, ?, ?, ?, ?)",
    )
});

/// `INSERT` statements for 1, 2, 4 … 256 control points, ten parameters a row.
static CONTROL_POINT_INSERTS: LazyLock<Vec<String>> = LazyLock::new(|| {
    power_of_two_shapes(
        "INSERT INTO control_points \
         (image_id, t, sample, pair, day, lat_deg, lon_deg, height_m, sigma_m, batch) VALUES ",
        "(?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
    )
});

fn power_of_two_shapes(head: &str, row: &str) -> Vec<String> {
    (0..=MAX_ROWS.trailing_zeros())
        .map(|k| {
            let rows = vec![row; 1 << k].join(", ");
            format!("{head}{rows} ON CONFLICT DO NOTHING")
        })
        .collect()
}

/// The statement for a chunk of `rows` (a power of two ≤ [`MAX_ROWS`]).
fn shape(shapes: &'static [String], rows: usize) -> &'static str {
    shapes[rows.trailing_zeros() as usize].as_str()
}

/// The SQLite backend. See the module documentation for its concurrency and durability.
#[derive(Debug, Clone)]
pub struct SqliteStore {
    /// Exactly one connection: the write queue.
    writer: SqlitePool,
    /// Read-only connections (the same pool as `writer` for an in-memory database).
    reader: SqlitePool,
    /// Window reads of a database file, outside sqlx (none for an in-memory database).
    windows: Option<BulkReader>,
}

impl SqliteStore {
    /// Open (creating it if missing) the database a `sqlite:` URL names, and migrate it.
    ///
    /// `sqlite://alfe.db`, `sqlite:alfe.db?mode=rwc` and `sqlite::memory:` are accepted.
    pub async fn connect(url: &str) -> Result<Self, StoreError> {
        let in_memory = url.contains(":memory:") || url.contains("mode=memory");
        let options = SqliteConnectOptions::from_str(url)
            .map_err(|e| StoreError::Other(format!("bad SQLite URL {url:?}: {e}")))?
            .create_if_missing(true)
            .foreign_keys(true)
            .busy_timeout(Duration::from_secs(10))
            .synchronous(SqliteSynchronous::Full)
            // 64 MiB of page cache: the hot ends of the sample B-trees stay in memory.
            .pragma("cache_size", "-65536")
            .pragma("temp_store", "memory");
        let options = if in_memory {
            options
        } else {
            options.journal_mode(SqliteJournalMode::Wal)
        };
        let writer = SqlitePoolOptions::new()
            .max_connections(1)
            .min_connections(1)
            .acquire_timeout(Duration::from_secs(30))
            .connect_with(options.clone())
            .await
            .map_err(map_err)?;
        MIGRATOR.run(&writer).await.map_err(map_migrate_err)?;
        let windows = (!in_memory).then(|| BulkReader::new(options.get_filename().to_owned()));
        let reader = if in_memory {
            writer.clone()
        } else {
            SqlitePoolOptions::new()
                .max_connections(4)
                .acquire_timeout(Duration::from_secs(30))
                // Window reads stream ~10⁶ rows from the connection's worker thread: a deep
                // row buffer lets it run ahead instead of waking the reader every 50 rows.
                .connect_with(options.pragma("query_only", "ON").row_buffer_size(4096))
                .await
                .map_err(map_err)?
        };
        Ok(Self {
            writer,
            reader,
            windows,
        })
    }

    /// Close both pools, waiting for connections to be returned (the last one checkpoints the
    /// WAL into the database file).
    pub async fn close(&self) {
        if let Some(windows) = &self.windows {
            windows.close();
        }
        self.reader.close().await;
        self.writer.close().await;
    }

    async fn begin_write(&self) -> Result<Transaction<'static, Sqlite>, StoreError> {
        self.writer
            .begin_with("BEGIN IMMEDIATE")
            .await
            .map_err(map_err)
    }

    /// Record a new batch and return its provenance number; `None` when its id is stored
    /// with the same content (a replay), [`StoreError::BatchConflict`] with other content.
    async fn open_batch<S>(
        tx: &mut Transaction<'static, Sqlite>,
        kind: &str,
        batch: &Batch<'_, S>,
    ) -> Result<Option<i64>, StoreError> {
        let seq: Option<i64> = sqlx::query_scalar(
            "INSERT INTO batches (kind, batch_id, samples, received_at, digest) \
             VALUES ($1, $2, $3, $4, $5) ON CONFLICT (kind, batch_id) DO NOTHING RETURNING seq",
        )
        .bind(kind)
        .bind(batch.id)
        .bind(batch.samples.len() as i64)
        .bind(now().tai_nanos())
        .bind(&batch.digest.as_bytes()[..])
        .fetch_optional(&mut **tx)
        .await
        .map_err(map_err)?;
        if seq.is_none() {
            let stored = sql::stored_digest::<Sqlite>(&mut **tx, kind, batch.id).await?;
            check_replay(batch, stored.as_deref())?;
        }
        Ok(seq)
    }

    async fn close_batch(
        tx: &mut Transaction<'static, Sqlite>,
        seq: i64,
        outcome: &IngestOutcome,
    ) -> Result<(), StoreError> {
        sqlx::query("UPDATE batches SET accepted = $1, duplicates = $2 WHERE seq = $3")
            .bind(outcome.accepted as i64)
            .bind(outcome.duplicates as i64)
            .bind(seq)
            .execute(&mut **tx)
            .await
            .map_err(map_err)?;
        Ok(())
    }

    /// The rows other batches stored under the keys of `plan`, which [`refuse_conflicts`]
    /// compares with the batch. Only run when the ingest found duplicates: per sensor, one
    /// key lookup per sample (`CROSS JOIN` keeps `json_each`, whose integers SQLite reads
    /// exactly, the outer loop), bounded by the batch however dense the stored range.
    async fn stored_star_rows(
        tx: &mut Transaction<'static, Sqlite>,
        batch: i64,
        plan: &shared::StarPlan<'_>,
    ) -> Result<Vec<StarSample>, StoreError> {
        let mut held = Vec::new();
        for sensor in Sensor::ALL {
            let times: Vec<i64> = plan
                .runs
                .iter()
                .filter(|run| run.sensor == sensor)
                .flat_map(|run| run.samples.iter().map(|s| s.t.tai_nanos()))
                .collect();
            if times.is_empty() {
                continue;
            }
            let rows: Vec<StarColumns> = sqlx::query_as(
                "SELECT s.sensor, s.t, s.qw, s.qx, s.qy, s.qz, s.valid \
                 FROM json_each($1) AS k \
                 CROSS JOIN star_samples s ON s.sensor = $2 AND s.t = k.value \
                 WHERE s.batch <> $3",
            )
            .bind(shared::to_json(&times, "star times")?)
            .bind(sensor_code(sensor))
            .bind(batch)
            .fetch_all(&mut **tx)
            .await
            .map_err(map_err)?;
            for row in rows {
                held.push(star_from_columns(row)?);
            }
        }
        Ok(held)
    }

    /// Insert star rows of one sensor and validity; how many were new.
    async fn insert_star_rows(
        tx: &mut Transaction<'static, Sqlite>,
        sensor: Sensor,
        valid: bool,
        batch: i64,
        rows: &[&StarSample],
    ) -> Result<u64, StoreError> {
        let mut inserted = 0;
        let mut rest = rows;
        for size in chunk_sizes(rows.len(), MAX_ROWS) {
            let (chunk, tail) = rest.split_at(size);
            rest = tail;
            let mut query = sqlx::query(shape(&STAR_INSERTS, size));
            for sample in chunk {
                let [w, x, y, z] = shared::quaternion_parts(&sample.q_j2000_from_sensor);
                query = query
                    .bind(sensor_code(sensor))
                    .bind(valid)
                    .bind(batch)
                    .bind(sample.t.tai_nanos())
                    .bind(w)
                    .bind(x)
                    .bind(y)
                    .bind(z);
            }
            inserted += query
                .execute(&mut **tx)
                .await
                .map_err(map_err)?
                .rows_affected();
        }
        Ok(inserted)
    }
}

/// Queries no part of the service runs (the storage contract suite does): kept out of the
/// [`Store`](super::Store) traits so that no other store has to provide them.
impl SqliteStore {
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
            "SELECT * FROM (SELECT 0, sensor, t, qw, qx, qy, qz, valid FROM star_samples \
               WHERE sensor = $1 AND t <= $2 AND t >= $3 AND valid ORDER BY t DESC LIMIT 1) \
             UNION ALL \
             SELECT * FROM (SELECT 1, sensor, t, qw, qx, qy, qz, valid FROM star_samples \
               WHERE sensor = $1 AND t >= $2 AND t <= $4 AND valid ORDER BY t LIMIT 1)",
        )
        .bind(sensor_code(sensor))
        .bind(t)
        .bind(t.saturating_sub(gap))
        .bind(t.saturating_add(gap))
        .fetch_all(&self.reader)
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
            "SELECT * FROM (SELECT t, x, y, z, vx, vy, vz FROM orbit_samples \
               WHERE t <= $1 AND t >= $2 ORDER BY t DESC LIMIT $4) \
             UNION ALL \
             SELECT * FROM (SELECT t, x, y, z, vx, vy, vz FROM orbit_samples \
               WHERE t > $1 AND t <= $3 ORDER BY t LIMIT $4)",
        )
        .bind(t)
        .bind(t.saturating_sub(gap))
        .bind(t.saturating_add(gap))
        .bind(i64::from(n))
        .fetch_all(&self.reader)
        .await
        .map_err(map_err)?;
        let mut samples: Vec<OrbitSample> = rows.into_iter().map(shared::orbit_sample).collect();
        samples.sort_by_key(|s| s.t);
        Ok(samples)
    }

    /// Store a calibration outside any job.
    /// Write a consistent copy of the database at `url` to `out` (`VACUUM INTO`) through a
    /// connection of its own: the service's writer and readers go on meanwhile (the readers'
    /// connections are read-only, and `VACUUM INTO` opens its output as its connection was).
    pub async fn backup(url: &str, out: &std::path::Path) -> Result<(), StoreError> {
        use sqlx::Connection as _;
        let out = out
            .to_str()
            .ok_or_else(|| StoreError::Other(format!("{} is not a UTF-8 path", out.display())))?;
        let options = SqliteConnectOptions::from_str(url)
            .map_err(|e| StoreError::Other(format!("database URL: {e}")))?
            .create_if_missing(false)
            .busy_timeout(std::time::Duration::from_secs(30));
        let mut conn = sqlx::SqliteConnection::connect_with(&options)
            .await
            .map_err(map_err)?;
        let copied = sqlx::query("VACUUM INTO $1")
            .bind(out)
            .execute(&mut conn)
            .await
            .map_err(map_err);
        let _ = conn.close().await;
        copied.map(|_| ())
    }

    pub async fn save_calibration(
        &self,
        calibration: &NewCalibration,
    ) -> Result<SavedCalibration, StoreError> {
        let mut tx = self.begin_write().await?;
        let saved =
            sql::insert_calibration::<Sqlite>(&mut tx, calibration, "stored outside a job").await?;
        tx.commit().await.map_err(map_err)?;
        Ok(saved)
    }
}

/// SQLite result codes that mean "the database cannot serve now" rather than a bad request:
/// BUSY, LOCKED, IOERR, FULL, CANTOPEN (primary codes; extended codes add high bits).
pub(super) fn is_unavailable_code(code: i64) -> bool {
    matches!(code & 0xff, 5 | 6 | 10 | 13 | 14)
}

fn map_err(error: sqlx::Error) -> StoreError {
    if let sqlx::Error::Database(db) = &error {
        let code: i64 = db.code().and_then(|c| c.parse().ok()).unwrap_or(0);
        if is_unavailable_code(code) {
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
        other => StoreError::Other(format!("migrating the SQLite database: {other}")),
    }
}

type StarColumns = (i64, i64, f64, f64, f64, f64, bool);
/// The side of `t` (0 before, 1 after), then the star columns.
type AroundColumns = (i64, i64, i64, f64, f64, f64, f64, bool);
type OrbitColumns = (i64, f64, f64, f64, f64, f64, f64);

fn star_from_columns(
    (sensor, t, w, x, y, z, valid): StarColumns,
) -> Result<StarSample, StoreError> {
    star_sample(sensor, t, (w, x, y, z), valid)
}

impl Dialect for Sqlite {
    const MODEL_COLUMNS: &'static str = "id, pair, epoch, window_start, window_end, segments, \
        harmonics, family, model, residual_arcsec, fourier, fourier_residual_arcsec, \
        installation_id, created_at, status, checks";
    const JOB_COLUMNS: &'static str = "id, window_start, window_end, segments, harmonics, \
        status, attempts, worker, lease_until, installation_id, model_ids, absolute, \
        absolute_version, absolute_skipped, error, created_at, updated_at";
    const ABSOLUTE_COLUMNS: &'static str = "id, epoch, window_start, window_end, summary, \
        correction, installation_id, created_at, status, checks";
    const REVIEW_COLUMNS: &'static str = "status, checks";
    const ABSOLUTE_DETAIL: &'static str = "detail";
    // JSON is stored as text, and every write holds the one write lock from `BEGIN IMMEDIATE`.
    const AS_JSON: &'static str = "";
    const LOCK_ROW: &'static str = "";
    const LOCK_UNLOCKED_ROW: &'static str = "";

    fn map_err(error: sqlx::Error) -> StoreError {
        map_err(error)
    }

    fn rows_affected(result: &SqliteQueryResult) -> u64 {
        result.rows_affected()
    }
}

#[async_trait]
impl Ping for SqliteStore {
    async fn ping(&self) -> Result<(), StoreError> {
        sql::ping(&self.reader).await
    }
}

#[async_trait]
impl TelemetryStore for SqliteStore {
    async fn ingest_star_batch(
        &self,
        batch: Batch<'_, StarSample>,
    ) -> Result<IngestOutcome, StoreError> {
        let samples = batch.samples;
        let plan = plan_star_batch(samples)?;
        let mut tx = self.begin_write().await?;
        let Some(seq) = Self::open_batch(&mut tx, "star", &batch).await? else {
            tx.rollback().await.map_err(map_err)?;
            return Ok(REPLAYED);
        };
        let mut accepted = 0;
        let mut coverage = CoverageDelta::default();
        let mut part: Vec<&StarSample> = Vec::new();
        for run in &plan.runs {
            // Valid and invalid samples go in separate statements, so the rows each one
            // inserts say exactly how many of either were new (for the coverage counts).
            for valid in [true, false] {
                part.clear();
                part.extend(run.samples.iter().copied().filter(|s| s.valid == valid));
                let new = Self::insert_star_rows(&mut tx, run.sensor, valid, seq, &part).await?;
                accepted += new;
                coverage.add(run.day.0, run.sensor, new, if valid { new } else { 0 });
            }
        }
        if accepted < samples.len() as u64 {
            let held = Self::stored_star_rows(&mut tx, seq, &plan).await?;
            refuse_conflicts(samples, &held)?;
        }
        for (day, sensor, new, valid) in coverage.rows() {
            sqlx::query(
                "INSERT INTO star_coverage (day, sensor, samples, valid) VALUES ($1, $2, $3, $4) \
                 ON CONFLICT (day, sensor) DO UPDATE \
                 SET samples = samples + excluded.samples, valid = valid + excluded.valid",
            )
            .bind(day)
            .bind(sensor)
            .bind(new)
            .bind(valid)
            .execute(&mut *tx)
            .await
            .map_err(map_err)?;
        }
        let outcome = IngestOutcome {
            accepted,
            duplicates: samples.len() as u64 - accepted,
            replayed: false,
        };
        Self::close_batch(&mut tx, seq, &outcome).await?;
        tx.commit().await.map_err(map_err)?;
        Ok(outcome)
    }

    async fn ingest_orbit_batch(
        &self,
        batch: Batch<'_, OrbitSample>,
    ) -> Result<IngestOutcome, StoreError> {
        let samples = batch.samples;
        let rows = plan_orbit_batch(samples);
        let mut tx = self.begin_write().await?;
        let Some(seq) = Self::open_batch(&mut tx, "orbit", &batch).await? else {
            tx.rollback().await.map_err(map_err)?;
            return Ok(REPLAYED);
        };
        let mut accepted = 0;
        let mut rest = &rows[..];
        for size in chunk_sizes(rows.len(), MAX_ROWS) {
            let (chunk, tail) = rest.split_at(size);
            rest = tail;
            let mut query = sqlx::query(shape(&ORBIT_INSERTS, size));
            for s in chunk {
                query = query
                    .bind(seq)
                    .bind(s.t.tai_nanos())
                    .bind(s.position_m.x)
                    .bind(s.position_m.y)
                    .bind(s.position_m.z)
                    .bind(s.velocity_mps.x)
                    .bind(s.velocity_mps.y)
                    .bind(s.velocity_mps.z);
            }
            accepted += query
                .execute(&mut *tx)
                .await
                .map_err(map_err)?
                .rows_affected();
        }
        if accepted < samples.len() as u64 {
            let times: Vec<i64> = rows.iter().map(|s| s.t.tai_nanos()).collect();
            let held: Vec<OrbitColumns> = sqlx::query_as(
                "SELECT o.t, o.x, o.y, o.z, o.vx, o.vy, o.vz \
                 FROM json_each($1) AS k CROSS JOIN orbit_samples o ON o.t = k.value \
                 WHERE o.batch <> $2",
            )
            .bind(shared::to_json(&times, "orbit times")?)
            .bind(seq)
            .fetch_all(&mut *tx)
            .await
            .map_err(map_err)?;
            let held: Vec<OrbitSample> = held.into_iter().map(shared::orbit_sample).collect();
            refuse_conflicts(samples, &held)?;
        }
        let outcome = IngestOutcome {
            accepted,
            duplicates: samples.len() as u64 - accepted,
            replayed: false,
        };
        Self::close_batch(&mut tx, seq, &outcome).await?;
        tx.commit().await.map_err(map_err)?;
        Ok(outcome)
    }

    async fn star_samples(
        &self,
        start: Instant,
        end: Instant,
    ) -> Result<Vec<StarSample>, StoreError> {
        if let Some(windows) = &self.windows {
            return windows.star_samples(start, end).await;
        }
        // One index range per sensor (the key is (sensor, t)): `sensor IN (1, 2, 3)` makes
        // SQLite search the key once per sensor and return the rows by (sensor, t), merged
        // here, which is cheaper than letting SQLite sort a day of rows in a temporary B-tree.
        // One statement reads one snapshot even while batches are being committed, and costs
        // one round trip to the connection's worker thread instead of five (BEGIN, three
        // ranges, COMMIT): for the few rows a single compensation needs, those hand-offs
        // between threads were most of its time.
        let rows: Vec<StarColumns> = sqlx::query_as(
            "SELECT sensor, t, qw, qx, qy, qz, valid FROM star_samples \
             WHERE sensor IN (1, 2, 3) AND t >= $1 AND t <= $2",
        )
        .bind(start.tai_nanos())
        .bind(end.tai_nanos())
        .fetch_all(&self.reader)
        .await
        .map_err(map_err)?;
        let mut samples = rows
            .into_iter()
            .map(star_from_columns)
            .collect::<Result<Vec<_>, _>>()?;
        // Three sorted runs: the stable sort merges them in linear time.
        samples.sort_by_key(|s| (s.t, s.sensor));
        Ok(samples)
    }

    async fn orbit_samples(
        &self,
        start: Instant,
        end: Instant,
    ) -> Result<Vec<OrbitSample>, StoreError> {
        match &self.windows {
            Some(windows) => windows.orbit_samples(start, end).await,
            None => sql::orbit_samples(&self.reader, start, end).await,
        }
    }

    async fn coverage(
        &self,
        start: Instant,
        end: Instant,
    ) -> Result<Vec<DailyCoverage>, StoreError> {
        let plan = plan_coverage(start, end)?;
        // One snapshot for the counted table and the counted edges.
        let mut tx = self.reader.begin().await.map_err(map_err)?;
        let mut rows: Vec<(i64, i64, i64, i64)> = Vec::new();
        if let Some((from, to)) = plan.whole_days {
            rows = sqlx::query_as(
                "SELECT day, sensor, samples, valid FROM star_coverage \
                 WHERE day >= $1 AND day < $2",
            )
            .bind(from)
            .bind(to)
            .fetch_all(&mut *tx)
            .await
            .map_err(map_err)?;
        }
        for &(day, from, to) in &plan.partial {
            for sensor in Sensor::ALL {
                let (samples, valid): (i64, i64) = sqlx::query_as(
                    "SELECT count(*), coalesce(sum(valid), 0) FROM star_samples \
                     WHERE sensor = $1 AND t >= $2 AND t < $3",
                )
                .bind(sensor_code(sensor))
                .bind(from)
                .bind(to)
                .fetch_one(&mut *tx)
                .await
                .map_err(map_err)?;
                rows.push((day, i64::from(sensor_code(sensor)), samples, valid));
            }
        }
        tx.commit().await.map_err(map_err)?;
        shared::coverage_rows(rows)
    }

    async fn telemetry_stamp(&self) -> Result<String, StoreError> {
        // The count moves with every committed batch, even one whose `seq` is below the
        // maximum (sequences are handed out before commit, in any order).
        let (stamp,): (String,) =
            sqlx::query_as("SELECT COUNT(*) || ':' || COALESCE(MAX(seq), 0) FROM batches")
                .fetch_one(&self.reader)
                .await
                .map_err(map_err)?;
        Ok(stamp)
    }

    async fn drop_telemetry_before(&self, cutoff: Instant) -> Result<Retention, StoreError> {
        let mut retention = Retention::default();
        // A day per write transaction, so ingest waits on the single writer for one day's
        // delete at most.
        for (day, samples) in sql::star_days_before(&self.reader, cutoff).await? {
            let next = shared::next_utc_day(day)?;
            let mut tx = self.begin_write().await?;
            sqlx::query("DELETE FROM star_samples WHERE t >= $1 AND t < $2")
                .bind(day)
                .bind(next)
                .execute(&mut *tx)
                .await
                .map_err(map_err)?;
            sqlx::query("DELETE FROM star_coverage WHERE day = $1")
                .bind(day)
                .execute(&mut *tx)
                .await
                .map_err(map_err)?;
            tx.commit().await.map_err(map_err)?;
            retention.days.push(Instant::from_tai_nanos(day));
            retention.star_samples += samples.max(0) as u64;
        }
        let mut tx = self.begin_write().await?;
        retention.orbit_samples = sql::delete_orbit_before(&mut *tx, cutoff).await?;
        tx.commit().await.map_err(map_err)?;
        Ok(retention)
    }
}

#[async_trait]
impl ControlPointStore for SqliteStore {
    async fn ingest_control_point_batch(
        &self,
        batch: Batch<'_, ControlPoint>,
    ) -> Result<IngestOutcome, StoreError> {
        let rows = plan_control_point_batch(batch.samples)?;
        let mut tx = self.begin_write().await?;
        let seq: Option<i64> = sqlx::query_scalar(
            "INSERT INTO control_point_batches (batch_id, points, received_at, digest) \
             VALUES ($1, $2, $3, $4) ON CONFLICT (batch_id) DO NOTHING RETURNING seq",
        )
        .bind(batch.id)
        .bind(batch.samples.len() as i64)
        .bind(now().tai_nanos())
        .bind(&batch.digest.as_bytes()[..])
        .fetch_optional(&mut *tx)
        .await
        .map_err(map_err)?;
        let Some(seq) = seq else {
            let stored = sql::stored_control_point_digest::<Sqlite>(&mut *tx, batch.id).await?;
            tx.rollback().await.map_err(map_err)?;
            check_replay(&batch, stored.as_deref())?;
            return Ok(REPLAYED);
        };
        let mut accepted = 0;
        let mut rest = &rows[..];
        for size in chunk_sizes(rows.len(), MAX_ROWS) {
            let (chunk, tail) = rest.split_at(size);
            rest = tail;
            let mut query = sqlx::query(shape(&CONTROL_POINT_INSERTS, size));
            for row in chunk {
                let p = row.point;
                query = query
                    .bind(p.image_id.as_str())
                    .bind(p.t.tai_nanos())
                    .bind(row.sample)
                    .bind(p.pair.as_str())
                    .bind(row.day)
                    .bind(p.ground.lat_deg)
                    .bind(p.ground.lon_deg)
                    .bind(p.ground.height_m)
                    .bind(p.sigma_m)
                    .bind(seq);
            }
            accepted += query
                .execute(&mut *tx)
                .await
                .map_err(map_err)?
                .rows_affected();
        }
        if accepted < batch.samples.len() as u64 {
            let mut images: Vec<&str> = rows.iter().map(|r| r.point.image_id.as_str()).collect();
            images.dedup();
            let held: Vec<shared::ControlPointColumns> = sqlx::query_as(
                "SELECT c.image_id, c.pair, c.t, c.sample, c.lat_deg, c.lon_deg, c.height_m, \
                        c.sigma_m \
                 FROM json_each($1) AS k CROSS JOIN control_points c ON c.image_id = k.value \
                 WHERE c.batch <> $2",
            )
            .bind(shared::to_json(&images, "image ids")?)
            .bind(seq)
            .fetch_all(&mut *tx)
            .await
            .map_err(map_err)?;
            let held = held
                .into_iter()
                .map(shared::control_point)
                .collect::<Result<Vec<_>, _>>()?;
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
        .bind(outcome.accepted as i64)
        .bind(outcome.duplicates as i64)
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
        match &self.windows {
            Some(windows) => windows.control_points(start, end).await,
            None => sql::control_points(&self.reader, start, end).await,
        }
    }

    async fn control_point_summary(
        &self,
        start: Instant,
        end: Instant,
    ) -> Result<Vec<DailyControlPoints>, StoreError> {
        sql::control_point_summary(&self.reader, start, end).await
    }
}

#[async_trait]
impl VersionStore for SqliteStore {
    async fn versions_stamp(&self) -> Result<String, StoreError> {
        let (stamp,): (String,) = sqlx::query_as(
            "SELECT (SELECT COUNT(*) FROM model_versions) || ':' || \
             COALESCE((SELECT MAX(id) FROM model_versions), 0) || ':' || \
             (SELECT COUNT(*) FROM installation_versions) || ':' || \
             (SELECT COUNT(*) FROM version_events)",
        )
        .fetch_one(&self.reader)
        .await
        .map_err(map_err)?;
        Ok(stamp)
    }

    async fn models(&self, pair: Option<Pair>) -> Result<Vec<ModelVersion>, StoreError> {
        let rows: Vec<ModelRow> = match pair {
            Some(pair) => sqlx::query_as(sqlx::AssertSqlSafe(format!(
                "SELECT {} FROM model_versions WHERE pair = $1 \
                 ORDER BY epoch DESC, created_at DESC, id DESC",
                Sqlite::MODEL_COLUMNS
            )))
            .bind(pair.as_str())
            .fetch_all(&self.reader)
            .await
            .map_err(map_err)?,
            None => sqlx::query_as(sqlx::AssertSqlSafe(format!(
                "SELECT {} FROM model_versions \
                 ORDER BY epoch DESC, created_at DESC, id DESC",
                Sqlite::MODEL_COLUMNS
            )))
            .fetch_all(&self.reader)
            .await
            .map_err(map_err)?,
        };
        rows.into_iter().map(ModelRow::into_version).collect()
    }

    async fn model(&self, id: ModelId) -> Result<Option<ModelVersion>, StoreError> {
        sql::model(&self.reader, id).await
    }

    async fn installations(&self) -> Result<Vec<InstallationVersion>, StoreError> {
        sql::installations(&self.reader).await
    }

    async fn installation(
        &self,
        id: InstallationId,
    ) -> Result<Option<InstallationVersion>, StoreError> {
        sql::installation(&self.reader, id).await
    }

    async fn absolute_versions(&self) -> Result<Vec<AbsoluteVersion>, StoreError> {
        sql::absolute_versions(&self.reader).await
    }

    async fn absolute_version(
        &self,
        id: AbsoluteId,
    ) -> Result<Option<(AbsoluteVersion, AbsoluteDetail)>, StoreError> {
        let mut conn = self.reader.acquire().await.map_err(map_err)?;
        sql::absolute_version::<Sqlite>(&mut conn, id).await
    }

    async fn change_statuses(
        &self,
        changes: &[StatusChange],
    ) -> Result<Vec<StatusTransition>, StoreError> {
        let mut tx = self.begin_write().await?;
        let outcomes = sql::change_statuses::<Sqlite>(&mut tx, changes).await?;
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
        sql::version_events(&self.reader).await
    }
}

#[async_trait]
impl JobStore for SqliteStore {
    async fn enqueue_job(&self, request: &JobRequest) -> Result<(Job, bool), StoreError> {
        // The write lock is held from BEGIN IMMEDIATE, so "insert unless pending, else read
        // the pending one" cannot interleave with another enqueue or a job finishing.
        let mut tx = self.begin_write().await?;
        let enqueued = sql::enqueue_job::<Sqlite>(&mut tx, request)
            .await?
            .ok_or_else(|| StoreError::Other("the pending job vanished while enqueuing".into()))?;
        tx.commit().await.map_err(map_err)?;
        Ok(enqueued)
    }

    async fn claim_job(
        &self,
        worker: &str,
        lease_s: f64,
        max_attempts: u32,
    ) -> Result<Option<Job>, StoreError> {
        let mut tx = self.begin_write().await?;
        let job = sql::claim_job::<Sqlite>(&mut tx, worker, lease_s, max_attempts).await?;
        tx.commit().await.map_err(map_err)?;
        Ok(job)
    }

    async fn renew_lease(
        &self,
        job: JobId,
        worker: &str,
        lease_s: f64,
    ) -> Result<bool, StoreError> {
        let mut tx = self.begin_write().await?;
        let renewed = sql::renew_lease(&mut *tx, job, worker, lease_s).await?;
        tx.commit().await.map_err(map_err)?;
        Ok(renewed)
    }

    async fn complete_job(
        &self,
        job: JobId,
        worker: &str,
        calibration: &NewCalibration,
    ) -> Result<Option<SavedCalibration>, StoreError> {
        let mut tx = self.begin_write().await?;
        let saved = sql::complete_job::<Sqlite>(&mut tx, job, worker, calibration).await?;
        if saved.is_some() {
            tx.commit().await.map_err(map_err)?;
        } else {
            tx.rollback().await.map_err(map_err)?;
        }
        Ok(saved)
    }

    async fn fail_job(&self, job: JobId, worker: &str, error: &str) -> Result<bool, StoreError> {
        let mut tx = self.begin_write().await?;
        let failed = sql::fail_job(&mut *tx, job, worker, error).await?;
        tx.commit().await.map_err(map_err)?;
        Ok(failed)
    }

    async fn job(&self, id: JobId) -> Result<Option<Job>, StoreError> {
        sql::job(&self.reader, id).await
    }

    async fn jobs(&self, limit: u32) -> Result<Vec<Job>, StoreError> {
        sql::jobs(&self.reader, limit).await
    }
}

#[async_trait]
impl EopStore for SqliteStore {
    async fn store_eop(&self, samples: &[EopSample]) -> Result<u64, StoreError> {
        let mut tx = self.begin_write().await?;
        let stored = sql::store_eop::<Sqlite>(&mut tx, samples).await?;
        tx.commit().await.map_err(map_err)?;
        Ok(stored)
    }

    async fn eop(&self) -> Result<Vec<EopSample>, StoreError> {
        sql::eop(&self.reader).await
    }
}
