//! Star samples packed in blocks (migration 0007): the layout long window reads come from.
//!
//! Read as rows, a day's 10⁶ samples cost the server a tuple deform and seven formatted fields
//! each, which bounded a calibration's load at about a million samples a second. The ingest
//! transaction therefore also writes every accepted sample into a block: up to
//! [`BLOCK_SAMPLES`] of one sensor, one UTC day and one batch, in t order, as one `bytea` of
//! 41-byte records. A day is then ~250 values the server copies out as they lie.
//! `star_samples` stays the table of record (its `(t, sensor)` key decides duplicates), so a
//! block holds exactly the samples its batch stored, and blocks never share a key.

use sqlx::{PgPool, Postgres, Transaction};

use super::StoreError;
use super::shared::{StarRun, quaternion_parts, sensor_code, star_sample};
use crate::domain::{Instant, Sensor, StarSample};

/// The most samples one block holds: ~17 minutes of one sensor at 4 Hz, 168 KiB.
pub(super) const BLOCK_SAMPLES: usize = 4096;

/// t (int8), qw, qx, qy, qz (float8), valid (one byte), big-endian as `int8send` and
/// `float8send` write them (the migration's backfill builds blocks in SQL).
const RECORD_BYTES: usize = 41;

/// Windows at least this long are read from blocks; shorter ones (a compensation's few
/// seconds) by the key index, since a block brings up to [`BLOCK_SAMPLES`] samples along.
pub(super) const BLOCK_READ_MIN_NANOS: i64 = 10 * 60 * 1_000_000_000;

/// A UTC day is at most 86 401 s long, and a block lies inside one: a block reaching `start`
/// begins no earlier than this before it.
const LONGEST_BLOCK_NANOS: i64 = 86_401 * 1_000_000_000;

/// The blocks of one batch, as the column arrays `UNNEST` takes.
#[derive(Debug, Default)]
pub(super) struct NewBlocks {
    t_first: Vec<i64>,
    t_last: Vec<i64>,
    samples: Vec<i32>,
    sensor: Vec<i16>,
    payload: Vec<Vec<u8>>,
}

impl NewBlocks {
    /// The samples of `run` a batch stored (those whose keys were new), in t order.
    pub fn push_run(&mut self, run: &StarRun<'_>, stored: &[&StarSample]) {
        for block in stored.chunks(BLOCK_SAMPLES) {
            self.push(run.sensor, block);
        }
    }

    fn push(&mut self, sensor: Sensor, block: &[&StarSample]) {
        let (Some(first), Some(last)) = (block.first(), block.last()) else {
            return;
        };
        let mut payload = Vec::with_capacity(block.len() * RECORD_BYTES);
        for sample in block {
            payload.extend_from_slice(&sample.t.tai_nanos().to_be_bytes());
            for part in quaternion_parts(&sample.q_j2000_from_sensor) {
                payload.extend_from_slice(&part.to_be_bytes());
            }
            payload.push(u8::from(sample.valid));
        }
        self.t_first.push(first.t.tai_nanos());
        self.t_last.push(last.t.tai_nanos());
        self.samples
            .push(i32::try_from(block.len()).expect("a block holds at most BLOCK_SAMPLES"));
        self.sensor.push(sensor_code(sensor));
        self.payload.push(payload);
    }

    /// Write the blocks in the batch's transaction, `batch` being its provenance number.
    pub async fn insert(
        self,
        tx: &mut Transaction<'static, Postgres>,
        batch: i32,
    ) -> Result<(), sqlx::Error> {
        if self.payload.is_empty() {
            return Ok(());
        }
        sqlx::query(
            "INSERT INTO star_sample_blocks (t_first, t_last, batch, samples, sensor, payload) \
             SELECT t_first, t_last, $6, samples, sensor, payload \
             FROM UNNEST($1::bigint[], $2::bigint[], $3::int[], $4::smallint[], $5::bytea[]) \
               AS u(t_first, t_last, samples, sensor, payload)",
        )
        .bind(&self.t_first)
        .bind(&self.t_last)
        .bind(&self.samples)
        .bind(&self.sensor)
        .bind(&self.payload)
        .bind(batch)
        .execute(&mut **tx)
        .await?;
        Ok(())
    }
}

/// Star samples with `start <= t <= end`, by `(t, sensor)`, from the blocks reaching into the
/// window, checked against a count of the window's rows in `star_samples` taken in the same
/// snapshot; `None` when the two disagree (a day dropped or edited by hand, bypassing the
/// ingest and retention that keep them equal), for the caller to read the rows instead.
///
/// The count (the key index, ~0.3 s for a freshly written day) runs on a second connection
/// that imports the first one's snapshot, beside the fetch and decoding of the blocks.
pub(super) async fn star_samples(
    pool: &PgPool,
    start: Instant,
    end: Instant,
) -> Result<Option<Vec<StarSample>>, StoreError> {
    let (start, end) = (start.tai_nanos(), end.tai_nanos());
    let map_err = super::postgres::map_err;
    let snapshot_tx = "BEGIN ISOLATION LEVEL REPEATABLE READ READ ONLY";
    let mut blocks_tx = pool.begin_with(snapshot_tx).await.map_err(map_err)?;
    let snapshot: String = sqlx::query_scalar("SELECT pg_export_snapshot()")
        .fetch_one(&mut *blocks_tx)
        .await
        .map_err(map_err)?;
    if !snapshot.bytes().all(|b| b.is_ascii_hexdigit() || b == b'-') {
        return Err(corrupt(&format!("an exported snapshot named {snapshot:?}")));
    }
    let mut count_tx = pool.begin_with(snapshot_tx).await.map_err(map_err)?;
    // Checked above: hex digits and dashes only.
    sqlx::query(sqlx::AssertSqlSafe(format!(
        "SET TRANSACTION SNAPSHOT '{snapshot}'"
    )))
    .execute(&mut *count_tx)
    .await
    .map_err(map_err)?;
    let blocks = async {
        let blocks: Vec<(i16, Vec<u8>)> = sqlx::query_as(
            "SELECT sensor, payload FROM star_sample_blocks \
             WHERE t_first >= $1 AND t_first <= $2 AND t_last >= $3 ORDER BY sensor, t_first",
        )
        .bind(start.saturating_sub(LONGEST_BLOCK_NANOS))
        .bind(end)
        .bind(start)
        .fetch_all(&mut *blocks_tx)
        .await
        .map_err(map_err)?;
        // Off the async workers: a day is 10⁶ samples.
        tokio::task::spawn_blocking(move || decode_window(&blocks, start, end))
            .await
            .map_err(|e| StoreError::Other(format!("decoding a window read failed: {e}")))?
    };
    // A range of the key's leading column, t (migration 0009).
    let rows = async {
        sqlx::query_scalar::<_, i64>("SELECT count(*) FROM star_samples WHERE t >= $1 AND t <= $2")
            .bind(start)
            .bind(end)
            .fetch_one(&mut *count_tx)
            .await
            .map_err(map_err)
    };
    let (samples, rows) = tokio::try_join!(blocks, rows)?;
    blocks_tx.commit().await.map_err(map_err)?;
    count_tx.commit().await.map_err(map_err)?;
    Ok((i64::try_from(samples.len()) == Ok(rows)).then_some(samples))
}

/// The samples of `blocks` (by sensor, then `t_first`) inside `[start, end]`, by `(t, sensor)`.
fn decode_window(
    blocks: &[(i16, Vec<u8>)],
    start: i64,
    end: i64,
) -> Result<Vec<StarSample>, StoreError> {
    let mut by_sensor: [Vec<StarSample>; 3] = Default::default();
    for (sensor, payload) in blocks {
        let column = usize::try_from(*sensor - 1)
            .ok()
            .and_then(|i| by_sensor.get_mut(i))
            .ok_or_else(|| corrupt(&format!("a block of sensor {sensor}")))?;
        decode_block(*sensor, payload, start, end, column)?;
    }
    for column in &mut by_sensor {
        // Blocks of one sensor from different batches may interleave in time (a back-fill
        // of a gap); keys never repeat, so the order by t alone is total.
        if !column.is_sorted_by_key(|s| s.t) {
            column.sort_unstable_by_key(|s| s.t);
        }
    }
    Ok(merge_by_time(by_sensor))
}

fn decode_block(
    sensor: i16,
    payload: &[u8],
    start: i64,
    end: i64,
    out: &mut Vec<StarSample>,
) -> Result<(), StoreError> {
    if !payload.len().is_multiple_of(RECORD_BYTES) {
        return Err(corrupt(&format!("a block of {} bytes", payload.len())));
    }
    let be8 = |bytes: &[u8]| -> [u8; 8] { bytes.try_into().expect("8 bytes") };
    for record in payload.chunks_exact(RECORD_BYTES) {
        let t = i64::from_be_bytes(be8(&record[..8]));
        if t < start || t > end {
            continue;
        }
        let part = |k: usize| f64::from_be_bytes(be8(&record[8 + 8 * k..16 + 8 * k]));
        let quaternion = (part(0), part(1), part(2), part(3));
        out.push(star_sample(sensor.into(), t, quaternion, record[40] != 0)?);
    }
    Ok(())
}

/// The three sensors' samples (each sorted by t) as one series by `(t, sensor)`.
fn merge_by_time(by_sensor: [Vec<StarSample>; 3]) -> Vec<StarSample> {
    let mut merged = Vec::with_capacity(by_sensor.iter().map(Vec::len).sum());
    let mut heads = by_sensor.map(|column| column.into_iter().peekable());
    loop {
        // Sensors in code order, so a tie in t takes the lower sensor first.
        let next = heads
            .iter_mut()
            .filter_map(|head| head.peek().map(|s| s.t).map(|t| (t, head)))
            .min_by_key(|(t, _)| *t);
        let Some((_, head)) = next else {
            return merged;
        };
        merged.extend(head.next());
    }
}

fn corrupt(what: &str) -> StoreError {
    StoreError::Corrupt(format!("reading star sample blocks: {what}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::Sensor;
    use nalgebra::UnitQuaternion;

    fn sample(sensor: Sensor, seconds: i64, valid: bool) -> StarSample {
        StarSample {
            sensor,
            t: Instant::from_tai_nanos(seconds * 250_000_000),
            q_j2000_from_sensor: UnitQuaternion::from_euler_angles(0.1 * seconds as f64, -0.3, 2.0),
            valid,
        }
    }

    fn blocks_of(samples: &[StarSample]) -> Vec<(i16, Vec<u8>)> {
        let mut blocks = NewBlocks::default();
        for sensor in Sensor::ALL {
            let run = StarRun {
                sensor,
                day: Default::default(),
                samples: samples.iter().filter(|s| s.sensor == sensor).collect(),
            };
            blocks.push_run(&run, &run.samples);
        }
        blocks.sensor.into_iter().zip(blocks.payload).collect()
    }

    #[test]
    fn blocks_decode_to_the_samples_in_the_window_by_time_then_sensor() {
        let mut samples = Vec::new();
        for k in 0..(2 * BLOCK_SAMPLES as i64 + 7) {
            for sensor in Sensor::ALL {
                // Sensor 2 every other epoch, so the merge meets unequal columns.
                if sensor != Sensor::Ss2 || k % 2 == 0 {
                    samples.push(sample(sensor, k, k % 5 != 0));
                }
            }
        }
        let blocks = blocks_of(&samples);
        // ss1 and ss3: 8 199 samples, three blocks; ss2: 4 100, two.
        assert_eq!(blocks.len(), 8);
        let (start, end) = (
            samples[30].t.tai_nanos(),
            samples[samples.len() - 40].t.tai_nanos(),
        );
        let expected: Vec<StarSample> = samples
            .iter()
            .filter(|s| (start..=end).contains(&s.t.tai_nanos()))
            .copied()
            .collect();
        assert_eq!(decode_window(&blocks, start, end).unwrap(), expected);
    }

    #[test]
    fn interleaved_blocks_of_one_sensor_come_out_in_time() {
        let early: Vec<StarSample> = (0..10).map(|k| sample(Sensor::Ss1, 2 * k, true)).collect();
        let late: Vec<StarSample> = (0..10)
            .map(|k| sample(Sensor::Ss1, 2 * k + 1, true))
            .collect();
        let mut blocks = blocks_of(&early);
        blocks.extend(blocks_of(&late));
        let decoded = decode_window(&blocks, i64::MIN, i64::MAX).unwrap();
        let t: Vec<i64> = decoded
            .iter()
            .map(|s| s.t.tai_nanos() / 250_000_000)
            .collect();
        assert_eq!(t, (0..20).collect::<Vec<_>>());
    }

    #[test]
    fn a_block_of_the_wrong_length_or_sensor_is_corrupt() {
        let mut blocks = blocks_of(&[sample(Sensor::Ss3, 1, true)]);
        assert!(decode_window(&blocks, i64::MIN, i64::MAX).is_ok());
        blocks[0].1.pop();
        assert!(decode_window(&blocks, i64::MIN, i64::MAX).is_err());
        let wrong_sensor = vec![(4, vec![0; RECORD_BYTES])];
        assert!(decode_window(&wrong_sensor, i64::MIN, i64::MAX).is_err());
    }
}
