//! Window reads from PostgreSQL as binary `COPY … TO STDOUT`.
//!
//! A day of star samples is ~10⁶ rows; through the extended protocol every row is a
//! `DataRow` that sqlx decodes column by column into an owned row before our tuple is built.
//! Binary COPY sends the same values as one stream of length-prefixed fields, which is parsed
//! here straight into samples (the format: PostgreSQL's `COPY` documentation, "Binary
//! Format").

use futures_util::TryStreamExt;
use sqlx::PgPool;

use super::StoreError;
use super::shared::{control_point, orbit_sample, sort_control_points, star_sample};
use crate::domain::control_points::ControlPoint;
use crate::domain::{Instant, OrbitSample, StarSample};

/// `PGCOPY\n\377\r\n\0`, then a 32-bit flags field and a 32-bit header-extension length.
const SIGNATURE: &[u8; 11] = b"PGCOPY\n\xff\r\n\0";

/// Star samples with `start <= t <= end`, by `(t, sensor)`, in one snapshot (one statement).
///
/// Sorted here, not by the server: with the default `work_mem`, `ORDER BY t, sensor` spills a
/// day's rows to a disk sort (a psql `\copy` of a synthetic day took 1.33 s with it and 0.76 s
/// without, by hand on the 2-core machine). The rows come in whatever order the plan reads
/// them; the stable sort takes runs already in order as they are.
pub(super) async fn star_samples(
    pool: &PgPool,
    start: Instant,
    end: Instant,
) -> Result<Vec<StarSample>, StoreError> {
    // COPY takes no parameters; the bounds are integers formatted by us.
    let statement = format!(
        "COPY (SELECT sensor, t, qw, qx, qy, qz, valid FROM star_samples \
         WHERE t >= {} AND t <= {}) TO STDOUT (FORMAT binary)",
        start.tai_nanos(),
        end.tai_nanos()
    );
    let mut samples = copy_rows(pool, statement, 7, |row| {
        let (sensor, t) = (row.i16()?, row.i64()?);
        let quaternion = (row.f64()?, row.f64()?, row.f64()?, row.f64()?);
        star_sample(sensor.into(), t, quaternion, row.bool()?)
    })
    .await?;
    // Off the async workers: a day is 10⁶ samples.
    tokio::task::spawn_blocking(move || {
        samples.sort_by_key(|s| (s.t, s.sensor));
        samples
    })
    .await
    .map_err(|e| StoreError::Other(format!("sorting a window read failed: {e}")))
}

/// Orbit samples with `start <= t <= end`, by `t`.
pub(super) async fn orbit_samples(
    pool: &PgPool,
    start: Instant,
    end: Instant,
) -> Result<Vec<OrbitSample>, StoreError> {
    let statement = format!(
        "COPY (SELECT t, x, y, z, vx, vy, vz FROM orbit_samples \
         WHERE t >= {} AND t <= {} ORDER BY t) TO STDOUT (FORMAT binary)",
        start.tai_nanos(),
        end.tai_nanos()
    );
    copy_rows(pool, statement, 7, |row| {
        Ok(orbit_sample((
            row.i64()?,
            row.f64()?,
            row.f64()?,
            row.f64()?,
            row.f64()?,
            row.f64()?,
            row.f64()?,
        )))
    })
    .await
}

/// Control points with `start <= t < end`, by `(t, image_id, sample)`: an absolute fit's days
/// of points (105 600 in the HTTP benchmark's recalibration), two strings a row.
pub(super) async fn control_points(
    pool: &PgPool,
    start: Instant,
    end: Instant,
) -> Result<Vec<ControlPoint>, StoreError> {
    let statement = format!(
        "COPY (SELECT image_id, pair, t, sample, lat_deg, lon_deg, height_m, sigma_m \
         FROM control_points WHERE t >= {} AND t < {}) TO STDOUT (FORMAT binary)",
        start.tai_nanos(),
        end.tai_nanos()
    );
    let mut points = copy_rows(pool, statement, 8, |row| {
        let (image_id, pair) = (row.text()?.to_owned(), row.text()?.to_owned());
        control_point((
            image_id,
            pair,
            row.i64()?,
            row.f64()?,
            row.f64()?,
            row.f64()?,
            row.f64()?,
            row.f64()?,
        ))
    })
    .await?;
    // `image_id` is `COLLATE "C"`: ordered here as the server would, byte by byte.
    sort_control_points(&mut points);
    Ok(points)
}

/// Runs `statement` and decodes each row of `fields` non-null fields with `decode`, in order.
///
/// The read runs on a task of its own and is never dropped half-way: in sqlx 0.9 a `COPY … TO
/// STDOUT` stream dropped before its end leaves its pooled connection out of step with the
/// server, and the connection's next statement fails ("expected CopyOutResponse, got
/// ReadyForQuery"; reproduced by hand, and seen under load as 500s once wrk hung up on requests
/// in flight). So a caller that goes away (a client that hangs up, the request time limit) lets
/// the read finish, and a read that fails part-way closes its connection instead of returning it.
async fn copy_rows<T: Send + 'static>(
    pool: &PgPool,
    statement: String,
    fields: i16,
    decode: fn(&mut Fields<'_>) -> Result<T, StoreError>,
) -> Result<Vec<T>, StoreError> {
    let pool = pool.clone();
    tokio::spawn(async move {
        let mut db = pool.acquire().await.map_err(super::postgres::map_err)?;
        let mut rows = Vec::new();
        let read = async {
            let mut stream = db
                .copy_out_raw(&statement)
                .await
                .map_err(super::postgres::map_err)?;
            let mut decoder = Decoder::new(fields);
            while let Some(chunk) = stream.try_next().await.map_err(super::postgres::map_err)? {
                decoder.feed(&chunk, &mut |row: &mut Fields<'_>| {
                    rows.push(decode(row)?);
                    Ok(())
                })?;
            }
            decoder.finish()
        }
        .await;
        if read.is_err() {
            db.close_on_drop();
        }
        read.map(|()| rows)
    })
    .await
    .map_err(|e| StoreError::Other(format!("a COPY read failed: {e}")))?
}

/// The binary COPY stream, fed in the chunks it arrives in (a row may span two).
#[derive(Debug)]
struct Decoder {
    fields: i16,
    /// Bytes of an incomplete header or row carried to the next chunk.
    pending: Vec<u8>,
    header_read: bool,
    ended: bool,
}

impl Decoder {
    fn new(fields: i16) -> Self {
        Self {
            fields,
            pending: Vec::new(),
            header_read: false,
            ended: false,
        }
    }

    fn feed(
        &mut self,
        chunk: &[u8],
        on_row: &mut impl FnMut(&mut Fields<'_>) -> Result<(), StoreError>,
    ) -> Result<(), StoreError> {
        let joined;
        let mut input: &[u8] = if self.pending.is_empty() {
            chunk
        } else {
            self.pending.extend_from_slice(chunk);
            joined = std::mem::take(&mut self.pending);
            &joined
        };
        if !self.header_read {
            let Some(length) = header_length(input)? else {
                self.pending = input.to_vec();
                return Ok(());
            };
            input = &input[length..];
            self.header_read = true;
        }
        while !input.is_empty() {
            if self.ended {
                return Err(corrupt("data after the end of the COPY stream"));
            }
            let Some(count) = input.get(..2).map(|b| i16::from_be_bytes([b[0], b[1]])) else {
                break;
            };
            if count == -1 {
                self.ended = true;
                input = &input[2..];
                continue;
            }
            if count != self.fields {
                return Err(corrupt(&format!(
                    "a row of {count} fields, not {}",
                    self.fields
                )));
            }
            let Some(length) = row_length(&input[2..], count)? else {
                break;
            };
            let mut row = Fields(&input[2..2 + length]);
            on_row(&mut row)?;
            input = &input[2 + length..];
        }
        self.pending = input.to_vec();
        Ok(())
    }

    fn finish(self) -> Result<(), StoreError> {
        if self.ended && self.pending.is_empty() {
            Ok(())
        } else {
            Err(corrupt("the COPY stream ended inside a row"))
        }
    }
}

/// The header's length once all of it is in `input`.
fn header_length(input: &[u8]) -> Result<Option<usize>, StoreError> {
    if input.len() < 19 {
        return Ok(None);
    }
    if &input[..11] != SIGNATURE {
        return Err(corrupt("not a binary COPY stream"));
    }
    let extension = u32::from_be_bytes(input[15..19].try_into().expect("4 bytes")) as usize;
    Ok((input.len() >= 19 + extension).then_some(19 + extension))
}

/// The length of a row's `count` fields once all of them are in `input`.
fn row_length(input: &[u8], count: i16) -> Result<Option<usize>, StoreError> {
    let mut at = 0;
    for _ in 0..count {
        let Some(prefix) = input.get(at..at + 4) else {
            return Ok(None);
        };
        let length = i32::from_be_bytes(prefix.try_into().expect("4 bytes"));
        let length = usize::try_from(length).map_err(|_| corrupt("a NULL in a NOT NULL column"))?;
        at += 4 + length;
    }
    Ok((input.len() >= at).then_some(at))
}

/// One row's fields, read in order.
#[derive(Debug)]
struct Fields<'a>(&'a [u8]);

impl Fields<'_> {
    fn next<const N: usize>(&mut self) -> Result<[u8; N], StoreError> {
        let (prefix, rest) = self.0.split_at(4);
        let length = i32::from_be_bytes(prefix.try_into().expect("4 bytes"));
        if usize::try_from(length) != Ok(N) {
            return Err(corrupt(&format!(
                "a field of {length} bytes where {N} were expected"
            )));
        }
        let (value, rest) = rest.split_at(N);
        self.0 = rest;
        Ok(value.try_into().expect("N bytes"))
    }

    fn i16(&mut self) -> Result<i16, StoreError> {
        self.next().map(i16::from_be_bytes)
    }

    fn i64(&mut self) -> Result<i64, StoreError> {
        self.next().map(i64::from_be_bytes)
    }

    fn f64(&mut self) -> Result<f64, StoreError> {
        self.next().map(f64::from_be_bytes)
    }

    fn bool(&mut self) -> Result<bool, StoreError> {
        self.next::<1>().map(|[b]| b != 0)
    }

    /// A `text` field: its UTF-8 bytes, as long as its length prefix says.
    fn text(&mut self) -> Result<&str, StoreError> {
        let (prefix, rest) = self.0.split_at(4);
        let length = i32::from_be_bytes(prefix.try_into().expect("4 bytes"));
        let length = usize::try_from(length).map_err(|_| corrupt("a NULL text field"))?;
        let (value, rest) = rest.split_at(length);
        self.0 = rest;
        std::str::from_utf8(value).map_err(|_| corrupt("a text field that is not UTF-8"))
    }
}

fn corrupt(what: &str) -> StoreError {
    StoreError::Corrupt(format!("reading a window by COPY: {what}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A stream as PostgreSQL writes it: header, rows of (int8, float8), trailer.
    fn stream(rows: &[(i64, f64)]) -> Vec<u8> {
        let mut out = SIGNATURE.to_vec();
        out.extend(0u32.to_be_bytes());
        out.extend(4u32.to_be_bytes());
        out.extend([9, 9, 9, 9]);
        for &(t, x) in rows {
            out.extend(2i16.to_be_bytes());
            out.extend(8i32.to_be_bytes());
            out.extend(t.to_be_bytes());
            out.extend(8i32.to_be_bytes());
            out.extend(x.to_be_bytes());
        }
        out.extend((-1i16).to_be_bytes());
        out
    }

    fn decode(chunks: &[&[u8]]) -> Result<Vec<(i64, f64)>, StoreError> {
        let mut decoder = Decoder::new(2);
        let mut rows = Vec::new();
        for chunk in chunks {
            decoder.feed(chunk, &mut |row| {
                rows.push((row.i64()?, row.f64()?));
                Ok(())
            })?;
        }
        decoder.finish().map(|()| rows)
    }

    #[test]
    fn rows_split_anywhere_between_chunks_decode_the_same() {
        let rows = [(1, 0.5), (-7, -1.25e-300), (i64::MAX, f64::MAX)];
        let bytes = stream(&rows);
        assert_eq!(decode(&[&bytes]).unwrap(), rows);
        for cut in 0..bytes.len() {
            let (a, b) = bytes.split_at(cut);
            assert_eq!(decode(&[a, b]).unwrap(), rows, "cut at {cut}");
        }
    }

    #[test]
    fn text_fields_are_read_by_their_length() {
        let mut bytes = SIGNATURE.to_vec();
        bytes.extend(0u32.to_be_bytes());
        bytes.extend(0u32.to_be_bytes());
        for text in ["img-é", ""] {
            bytes.extend(2i16.to_be_bytes());
            bytes.extend((text.len() as i32).to_be_bytes());
            bytes.extend(text.as_bytes());
            bytes.extend(8i32.to_be_bytes());
            bytes.extend(7i64.to_be_bytes());
        }
        bytes.extend((-1i16).to_be_bytes());
        let mut decoder = Decoder::new(2);
        let mut rows = Vec::new();
        decoder
            .feed(&bytes, &mut |row| {
                rows.push((row.text()?.to_owned(), row.i64()?));
                Ok(())
            })
            .unwrap();
        decoder.finish().unwrap();
        assert_eq!(rows, [("img-é".to_owned(), 7), (String::new(), 7)]);
    }

    #[test]
    fn a_truncated_stream_or_a_wrong_row_is_refused() {
        let bytes = stream(&[(1, 0.5)]);
        assert!(decode(&[&bytes[..bytes.len() - 1]]).is_err());
        assert!(decode(&[&bytes[1..]]).is_err());
        let mut three_fields = bytes.clone();
        three_fields[24] = 3;
        assert!(decode(&[&three_fields]).is_err());
    }
}
