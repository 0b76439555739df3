//! Window reads from the SQLite file through rusqlite, on a blocking thread.
//!
//! sqlx's SQLite driver runs each connection on a worker thread and hands every row to the
//! async side as owned values through a channel; for the ~10⁶ rows of a calibration day that
//! hand-off was the read's cost (3.9 s of a 4.7 s job). Stepping the same statement in
//! place and building the samples as the rows go by reads the day in about a quarter of
//! that (the job's load phase in BENCHMARKS.md). Both drivers link the same SQLite, and under WAL a read-only connection of its
//! own never waits for the writer; one statement still reads one snapshot.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use rusqlite::{Connection, OpenFlags};

use super::StoreError;
use super::shared::{control_point, orbit_sample, sort_control_points, star_sample};
use crate::domain::control_points::ControlPoint;
use crate::domain::{Instant, OrbitSample, StarSample};

/// Idle connections kept for the next read: a window read at a time is the common case.
const IDLE: usize = 2;

/// Opens read-only connections to one database file and keeps a few idle ones.
#[derive(Debug, Clone)]
pub(super) struct BulkReader {
    path: PathBuf,
    idle: Arc<Mutex<Vec<Connection>>>,
}

impl BulkReader {
    pub(super) fn new(path: PathBuf) -> Self {
        Self {
            path,
            idle: Arc::default(),
        }
    }

    /// Close the idle connections, so that the pools' last connection is the database's last
    /// and checkpoints the WAL as it closes.
    pub(super) fn close(&self) {
        self.idle.lock().expect("no panic holds the lock").clear();
    }

    /// Star samples with `start <= t <= end`, by `(t, sensor)`.
    pub(super) async fn star_samples(
        &self,
        start: Instant,
        end: Instant,
    ) -> Result<Vec<StarSample>, StoreError> {
        self.read(move |db| {
            // `sensor IN (1, 2, 3)`: one key range per sensor (see the sqlx path).
            let mut samples = rows_of(
                db,
                "SELECT sensor, t, qw, qx, qy, qz, valid FROM star_samples \
                 WHERE sensor IN (1, 2, 3) AND t >= ?1 AND t <= ?2",
                (start, end),
                |row| {
                    let quaternion = (row.get(2)?, row.get(3)?, row.get(4)?, row.get(5)?);
                    star_sample(row.get(0)?, row.get(1)?, quaternion, row.get(6)?)
                },
            )?;
            // Three sorted runs: the stable sort merges them in linear time.
            samples.sort_by_key(|s| (s.t, s.sensor));
            Ok(samples)
        })
        .await
    }

    /// Orbit samples with `start <= t <= end`, by `t`.
    pub(super) async fn orbit_samples(
        &self,
        start: Instant,
        end: Instant,
    ) -> Result<Vec<OrbitSample>, StoreError> {
        self.read(move |db| {
            rows_of(
                db,
                "SELECT t, x, y, z, vx, vy, vz FROM orbit_samples \
                 WHERE t >= ?1 AND t <= ?2 ORDER BY t",
                (start, end),
                |row| Ok(orbit_sample(row.try_into()?)),
            )
        })
        .await
    }

    /// Control points with `start <= t < end`, by `(t, image_id, sample)`: an absolute fit's
    /// days of points (105 600 in the HTTP benchmark's recalibration).
    pub(super) async fn control_points(
        &self,
        start: Instant,
        end: Instant,
    ) -> Result<Vec<ControlPoint>, StoreError> {
        self.read(move |db| {
            let mut points = rows_of(
                db,
                "SELECT image_id, pair, t, sample, lat_deg, lon_deg, height_m, sigma_m \
                 FROM control_points WHERE t >= ?1 AND t < ?2 ORDER BY t",
                (start, end),
                |row| control_point(row.try_into()?),
            )?;
            // By t from the index; the few points of one time put in the trait's order.
            sort_control_points(&mut points);
            Ok(points)
        })
        .await
    }

    async fn read<T: Send + 'static>(
        &self,
        query: impl FnOnce(&Connection) -> Result<T, StoreError> + Send + 'static,
    ) -> Result<T, StoreError> {
        let reader = self.clone();
        tokio::task::spawn_blocking(move || {
            let idle = reader.idle.lock().expect("no panic holds the lock").pop();
            let db = match idle {
                Some(db) => db,
                None => reader.open()?,
            };
            let out = query(&db)?;
            let mut idle = reader.idle.lock().expect("no panic holds the lock");
            if idle.len() < IDLE {
                idle.push(db);
            }
            Ok(out)
        })
        .await
        .map_err(|e| StoreError::Other(format!("SQLite read task failed: {e}")))?
    }

    fn open(&self) -> rusqlite::Result<Connection> {
        let db = Connection::open_with_flags(
            &self.path,
            OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )?;
        db.busy_timeout(Duration::from_secs(10))?;
        // The sqlx readers' page cache: a day's pages are read once per window anyway.
        db.pragma_update(None, "cache_size", -65536)?;
        Ok(db)
    }
}

/// Each row of `sql`, whose `?1` and `?2` are the TAI nanoseconds of `start` and `end`, built
/// into a value as the statement steps.
fn rows_of<T>(
    db: &Connection,
    sql: &str,
    (start, end): (Instant, Instant),
    mut build: impl FnMut(&rusqlite::Row<'_>) -> Result<T, StoreError>,
) -> Result<Vec<T>, StoreError> {
    let mut statement = db.prepare(sql)?;
    let mut rows = statement.query((start.tai_nanos(), end.tai_nanos()))?;
    let mut out = Vec::new();
    while let Some(row) = rows.next()? {
        out.push(build(row)?);
    }
    Ok(out)
}

/// As the sqlx path maps its errors: BUSY, LOCKED, I/O, FULL and CANTOPEN are "unavailable".
impl From<rusqlite::Error> for StoreError {
    fn from(error: rusqlite::Error) -> Self {
        match &error {
            rusqlite::Error::SqliteFailure(e, _)
                if super::sqlite::is_unavailable_code(e.extended_code.into()) =>
            {
                StoreError::Unavailable(error.to_string())
            }
            _ => StoreError::Other(error.to_string()),
        }
    }
}
