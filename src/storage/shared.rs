//! What both backends share: key encodings, UTC-day arithmetic, the preparation of an ingest
//! batch, and the conversion of stored rows back into domain values.
//!
//! Keeping these in one place is what makes the two backends agree: the same batch is
//! deduplicated, ordered and counted the same way, and a row decodes to the same value,
//! whichever database holds it.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::Serialize;
use serde::de::DeserializeOwned;

use super::{
    AbsoluteId, AbsoluteVersion, DailyControlPoints, DailyCoverage, InstallationId,
    InstallationVersion, Job, JobId, JobRequest, JobStatus, ModelId, ModelVersion, NewInstallation,
    NewModel, StoreError,
};
use crate::domain::absolute::AbsoluteCorrection;
use crate::domain::calibration::ModelFamily;
use crate::domain::control_points::{ControlPoint, ImageId};
use crate::domain::geolocation::Geodetic;
use crate::domain::lifecycle::{StatusEvent, VersionStatus};
use crate::domain::{Instant, OrbitSample, Pair, PerSensor, Sensor, StarSample};

/// The stored code of a sensor: 1, 2, 3 for ss1, ss2, ss3 (the `sensor` column).
pub(super) fn sensor_code(sensor: Sensor) -> i16 {
    sensor.index() as i16 + 1
}

pub(super) fn sensor_from_code(code: i64) -> Result<Sensor, StoreError> {
    match code {
        1 => Ok(Sensor::Ss1),
        2 => Ok(Sensor::Ss2),
        3 => Ok(Sensor::Ss3),
        other => Err(StoreError::Corrupt(format!("unknown sensor code {other}"))),
    }
}

/// A maximum gap in seconds as nanoseconds; negative or NaN allows no gap at all.
pub(super) fn gap_nanos(max_gap_s: f64) -> i64 {
    if max_gap_s.is_nan() || max_gap_s <= 0.0 {
        0
    } else {
        // `as` saturates at i64::MAX for huge gaps, which is what "no limit" means.
        (max_gap_s * 1e9) as i64
    }
}

/// A duration in seconds from `now` as an instant in nanoseconds, saturating.
pub(super) fn nanos_after(now: Instant, seconds: f64) -> i64 {
    now.tai_nanos().saturating_add(gap_nanos(seconds))
}

fn out_of_range(t: i64) -> StoreError {
    StoreError::Other(format!(
        "time {t} ns TAI lies outside the calendar the store can partition by day"
    ))
}

/// The UTC midnight (as TAI nanoseconds) that starts the day holding `t`.
pub(super) fn utc_day_start(t: i64) -> Result<i64, StoreError> {
    let start = Instant::from_tai_nanos(t).utc_day_start();
    start.map(Instant::tai_nanos).ok_or_else(|| out_of_range(t))
}

/// The UTC midnight after the one at `day_start` (86 400 s later, 86 401 s across a leap
/// second: the leap-second table decides, through [`Instant`]).
pub(super) fn next_utc_day(day_start: i64) -> Result<i64, StoreError> {
    let next = Instant::from_tai_nanos(day_start).next_utc_day_start();
    next.map(Instant::tai_nanos)
        .ok_or_else(|| out_of_range(day_start))
}

/// The UTC day holding `t` as `[start, end)` in TAI nanoseconds.
pub(super) fn utc_day(t: i64) -> Result<(i64, i64), StoreError> {
    let start = utc_day_start(t)?;
    Ok((start, next_utc_day(start)?))
}

/// Remembers the last day looked up: samples arrive sorted in t, so almost every lookup hits.
#[derive(Debug, Default)]
struct DayCache(Option<(i64, i64)>);

impl DayCache {
    fn day_of(&mut self, t: i64) -> Result<(i64, i64), StoreError> {
        match self.0 {
            Some((start, end)) if (start..end).contains(&t) => Ok((start, end)),
            _ => {
                let day = utc_day(t)?;
                self.0 = Some(day);
                Ok(day)
            }
        }
    }
}

/// The samples of one sensor within one UTC day, sorted by t, without repeated keys.
#[derive(Debug)]
pub(super) struct StarRun<'a> {
    pub sensor: Sensor,
    /// `[start, end)` of the UTC day, TAI nanoseconds.
    pub day: (i64, i64),
    pub samples: Vec<&'a StarSample>,
}

/// A star batch made ready to insert.
#[derive(Debug)]
pub(super) struct StarPlan<'a> {
    /// In `(sensor, t)` order: SQLite's key order, in which its concurrent batches lock keys
    /// in one global order (PostgreSQL writes in its own key's order, `(t, sensor)`).
    pub runs: Vec<StarRun<'a>>,
    /// The distinct UTC days the batch touches, ascending.
    pub days: Vec<(i64, i64)>,
}

/// Deduplicate a star batch (first occurrence wins), sort it by `(sensor, t)` and cut it into
/// runs of one sensor and one UTC day: per run the backends learn how many samples were new,
/// which keeps the per-day coverage counts exact.
pub(super) fn plan_star_batch(samples: &[StarSample]) -> Result<StarPlan<'_>, StoreError> {
    let mut order: Vec<&StarSample> = samples.iter().collect();
    // Stable: among repeats of a key the earliest in the batch stays first.
    order.sort_by_key(|s| (s.sensor, s.t));
    let mut runs: Vec<StarRun<'_>> = Vec::new();
    let mut days: Vec<(i64, i64)> = Vec::new();
    let mut cache = DayCache::default();
    let mut last: Option<(Sensor, Instant)> = None;
    for sample in order {
        let key = (sample.sensor, sample.t);
        if last == Some(key) {
            // A repeat within the batch: the first occurrence is the one stored.
            continue;
        }
        last = Some(key);
        let day = cache.day_of(sample.t.tai_nanos())?;
        match runs.last_mut() {
            Some(run) if run.sensor == sample.sensor && run.day == day => run.samples.push(sample),
            _ => runs.push(StarRun {
                sensor: sample.sensor,
                day,
                samples: vec![sample],
            }),
        }
        if !days.contains(&day) {
            days.push(day);
        }
    }
    days.sort_unstable();
    Ok(StarPlan { runs, days })
}

/// An orbit batch sorted by t without repeated times (the first occurrence wins). Repeats
/// count as duplicates because the ingest reports `samples − inserted` as duplicates.
pub(super) fn plan_orbit_batch(samples: &[OrbitSample]) -> Vec<&OrbitSample> {
    let mut order: Vec<&OrbitSample> = samples.iter().collect();
    order.sort_by_key(|s| s.t);
    order.dedup_by_key(|s| s.t);
    order
}

/// New samples per (UTC day, sensor), accumulated over an ingest transaction.
#[derive(Debug, Default)]
pub(super) struct CoverageDelta(std::collections::BTreeMap<(i64, i16), (i64, i64)>);

impl CoverageDelta {
    pub fn add(&mut self, day_start: i64, sensor: Sensor, samples: u64, valid: u64) {
        if samples == 0 {
            return;
        }
        let entry = self.0.entry((day_start, sensor_code(sensor))).or_default();
        entry.0 += samples as i64;
        entry.1 += valid as i64;
    }

    /// The samples of `run` a batch stored.
    pub fn add_samples(&mut self, run: &StarRun<'_>, stored: &[&StarSample]) {
        let valid = stored.iter().filter(|s| s.valid).count();
        self.add(run.day.0, run.sensor, stored.len() as u64, valid as u64);
    }

    /// `(day, sensor, samples, valid)` in key order, so concurrent upserts lock rows in the
    /// same order and cannot deadlock.
    pub fn rows(&self) -> impl Iterator<Item = (i64, i16, i64, i64)> + '_ {
        self.0
            .iter()
            .map(|(&(day, sensor), &(samples, valid))| (day, sensor, samples, valid))
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// New samples over every day and sensor.
    pub fn total_samples(&self) -> u64 {
        self.0.values().map(|&(samples, _)| samples as u64).sum()
    }
}

/// How a coverage query splits `[start, end)`: whole UTC days answered from the coverage
/// table, and at most two partial days at the edges counted from the samples themselves.
#[derive(Debug, PartialEq, Eq)]
pub(super) struct CoveragePlan {
    /// Days whose start lies in `[from, to)` are whole within the query.
    pub whole_days: Option<(i64, i64)>,
    /// `(day_start, range_start, range_end)` of each partial day.
    pub partial: Vec<(i64, i64, i64)>,
}

pub(super) fn plan_coverage(start: Instant, end: Instant) -> Result<CoveragePlan, StoreError> {
    let (start, end) = (start.tai_nanos(), end.tai_nanos());
    let mut plan = CoveragePlan {
        whole_days: None,
        partial: Vec::new(),
    };
    if start >= end {
        return Ok(plan);
    }
    let first = utc_day_start(start)?;
    let last = utc_day_start(end)?;
    if first == last {
        plan.partial.push((first, start, end));
        return Ok(plan);
    }
    let whole_from = if start > first {
        let next = next_utc_day(first)?;
        plan.partial.push((first, start, next));
        next
    } else {
        first
    };
    if whole_from < last {
        plan.whole_days = Some((whole_from, last));
    }
    if end > last {
        plan.partial.push((last, last, end));
    }
    Ok(plan)
}

/// Chunk sizes for multi-row statements: full chunks of `max`, then the remainder as powers of
/// two, so a handful of statement shapes (all cached, prepared once) serve any batch size.
pub(super) fn chunk_sizes(mut n: usize, max: usize) -> impl Iterator<Item = usize> {
    debug_assert!(max.is_power_of_two());
    std::iter::from_fn(move || {
        if n == 0 {
            return None;
        }
        let size = if n >= max {
            max
        } else {
            1 << (usize::BITS - 1 - n.leading_zeros())
        };
        n -= size;
        Some(size)
    })
}

pub(super) fn quaternion_parts(q: &UnitQuaternion<f64>) -> [f64; 4] {
    let q = q.quaternion();
    [q.w, q.i, q.j, q.k]
}

/// A stored quaternion exactly as written (it was unit when stored; renormalising would change
/// the last bits of what the client sent).
pub(super) fn quaternion_from_parts(w: f64, x: f64, y: f64, z: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::new_unchecked(Quaternion::new(w, x, y, z))
}

/// A star sample from its stored columns.
pub(super) fn star_sample(
    sensor: i64,
    t: i64,
    (qw, qx, qy, qz): (f64, f64, f64, f64),
    valid: bool,
) -> Result<StarSample, StoreError> {
    Ok(StarSample {
        sensor: sensor_from_code(sensor)?,
        t: Instant::from_tai_nanos(t),
        q_j2000_from_sensor: quaternion_from_parts(qw, qx, qy, qz),
        valid,
    })
}

/// An orbit sample from its stored columns `(t, x, y, z, vx, vy, vz)`.
pub(super) fn orbit_sample(
    (t, x, y, z, vx, vy, vz): (i64, f64, f64, f64, f64, f64, f64),
) -> OrbitSample {
    OrbitSample {
        t: Instant::from_tai_nanos(t),
        position_m: Vector3::new(x, y, z),
        velocity_mps: Vector3::new(vx, vy, vz),
    }
}

pub(super) fn to_json<T: Serialize>(value: &T, what: &str) -> Result<String, StoreError> {
    serde_json::to_string(value)
        .map_err(|e| StoreError::Other(format!("cannot serialise {what}: {e}")))
}

pub(super) fn from_json<T: DeserializeOwned>(text: &str, what: &str) -> Result<T, StoreError> {
    serde_json::from_str(text).map_err(|e| StoreError::Corrupt(format!("stored {what}: {e}")))
}

pub(super) fn family_name(family: ModelFamily) -> Result<String, StoreError> {
    match serde_json::to_value(family) {
        Ok(serde_json::Value::String(name)) => Ok(name),
        _ => Err(StoreError::Other(format!(
            "model family {family:?} has no name"
        ))),
    }
}

fn family_from_name(name: &str) -> Result<ModelFamily, StoreError> {
    serde_json::from_value(serde_json::Value::String(name.to_owned()))
        .map_err(|_| StoreError::Corrupt(format!("unknown model family {name:?}")))
}

fn unsigned(value: i64, what: &str) -> Result<u32, StoreError> {
    u32::try_from(value).map_err(|_| StoreError::Corrupt(format!("{what} {value} out of range")))
}

/// The stored row of an installation version (same columns in both backends).
#[derive(Debug, sqlx::FromRow)]
pub(super) struct InstallationRow {
    id: InstallationId,
    epoch: i64,
    window_start: i64,
    window_end: i64,
    ss1_qw: f64,
    ss1_qx: f64,
    ss1_qy: f64,
    ss1_qz: f64,
    ss2_qw: f64,
    ss2_qx: f64,
    ss2_qy: f64,
    ss2_qz: f64,
    ss3_qw: f64,
    ss3_qx: f64,
    ss3_qy: f64,
    ss3_qz: f64,
    ss1_correction_arcsec: f64,
    ss2_correction_arcsec: f64,
    ss3_correction_arcsec: f64,
    created_at: i64,
    status: String,
    checks: String,
}

impl InstallationRow {
    pub fn into_version(self) -> Result<InstallationVersion, StoreError> {
        Ok(InstallationVersion {
            id: self.id,
            epoch: Instant::from_tai_nanos(self.epoch),
            window_start: Instant::from_tai_nanos(self.window_start),
            window_end: Instant::from_tai_nanos(self.window_end),
            q_body_from_sensor: PerSensor {
                ss1: quaternion_from_parts(self.ss1_qw, self.ss1_qx, self.ss1_qy, self.ss1_qz),
                ss2: quaternion_from_parts(self.ss2_qw, self.ss2_qx, self.ss2_qy, self.ss2_qz),
                ss3: quaternion_from_parts(self.ss3_qw, self.ss3_qx, self.ss3_qy, self.ss3_qz),
            },
            correction_arcsec: PerSensor {
                ss1: self.ss1_correction_arcsec,
                ss2: self.ss2_correction_arcsec,
                ss3: self.ss3_correction_arcsec,
            },
            created_at: Instant::from_tai_nanos(self.created_at),
            status: status_from_name(&self.status)?,
            checks: from_json(&self.checks, "installation checks")?,
        })
    }
}

/// The 15 numbers of an installation version in column order (`ss1_qw` … `ss3_correction`).
pub(super) fn installation_numbers(installation: &NewInstallation) -> [f64; 15] {
    let q = &installation.q_body_from_sensor;
    let c = &installation.correction_arcsec;
    let [a, b, d] = [
        quaternion_parts(&q.ss1),
        quaternion_parts(&q.ss2),
        quaternion_parts(&q.ss3),
    ];
    [
        a[0], a[1], a[2], a[3], b[0], b[1], b[2], b[3], d[0], d[1], d[2], d[3], c.ss1, c.ss2, c.ss3,
    ]
}

/// The stored row of a model version. The JSON columns are read as text (PostgreSQL selects
/// them with `::text`).
#[derive(Debug, sqlx::FromRow)]
pub(super) struct ModelRow {
    id: ModelId,
    pair: String,
    epoch: i64,
    window_start: i64,
    window_end: i64,
    segments: i64,
    harmonics: i64,
    family: String,
    model: String,
    residual_arcsec: String,
    fourier: String,
    fourier_residual_arcsec: String,
    installation_id: InstallationId,
    created_at: i64,
    status: String,
    checks: String,
}

impl ModelRow {
    pub fn into_version(self) -> Result<ModelVersion, StoreError> {
        Ok(ModelVersion {
            id: self.id,
            pair: self
                .pair
                .parse::<Pair>()
                .map_err(|e| StoreError::Corrupt(format!("model {}: {e}", self.id)))?,
            epoch: Instant::from_tai_nanos(self.epoch),
            window_start: Instant::from_tai_nanos(self.window_start),
            window_end: Instant::from_tai_nanos(self.window_end),
            segments: unsigned(self.segments, "segments")?,
            harmonics: unsigned(self.harmonics, "harmonics")?,
            family: family_from_name(&self.family)?,
            model: from_json(&self.model, "model")?,
            residual_arcsec: from_json(&self.residual_arcsec, "model residuals")?,
            fourier: from_json(&self.fourier, "Fourier model")?,
            fourier_residual_arcsec: from_json(
                &self.fourier_residual_arcsec,
                "Fourier model residuals",
            )?,
            installation_id: self.installation_id,
            created_at: Instant::from_tai_nanos(self.created_at),
            status: status_from_name(&self.status)?,
            checks: from_json(&self.checks, "model checks")?,
        })
    }
}

/// A model version's JSON columns, serialised once for either backend.
#[derive(Debug)]
pub(super) struct ModelJson {
    pub family: String,
    pub model: String,
    pub residual_arcsec: String,
    pub fourier: String,
    pub fourier_residual_arcsec: String,
}

impl ModelJson {
    pub fn of(model: &NewModel) -> Result<Self, StoreError> {
        Ok(Self {
            family: family_name(model.family)?,
            model: to_json(&model.model, "model")?,
            residual_arcsec: to_json(&model.residual_arcsec, "model residuals")?,
            fourier: to_json(&model.fourier, "Fourier model")?,
            fourier_residual_arcsec: to_json(
                &model.fourier_residual_arcsec,
                "Fourier model residuals",
            )?,
        })
    }
}

/// The stored row of a recalibration job (`model_ids` as JSON text).
#[derive(Debug, sqlx::FromRow)]
pub(super) struct JobRow {
    id: JobId,
    window_start: i64,
    window_end: i64,
    segments: i64,
    harmonics: i64,
    status: String,
    attempts: i64,
    worker: Option<String>,
    lease_until: Option<i64>,
    installation_id: Option<InstallationId>,
    model_ids: String,
    absolute: bool,
    absolute_version: Option<AbsoluteId>,
    absolute_skipped: Option<String>,
    error: Option<String>,
    created_at: i64,
    updated_at: i64,
}

impl JobRow {
    pub fn into_job(self) -> Result<Job, StoreError> {
        let status = match self.status.as_str() {
            "queued" => JobStatus::Queued,
            "running" => JobStatus::Running,
            "succeeded" => JobStatus::Succeeded,
            "failed" => JobStatus::Failed,
            other => {
                return Err(StoreError::Corrupt(format!(
                    "job {} has unknown status {other:?}",
                    self.id
                )));
            }
        };
        Ok(Job {
            id: self.id,
            request: JobRequest {
                start: Instant::from_tai_nanos(self.window_start),
                end: Instant::from_tai_nanos(self.window_end),
                segments: unsigned(self.segments, "segments")?,
                harmonics: unsigned(self.harmonics, "harmonics")?,
                absolute: self.absolute,
            },
            status,
            attempts: unsigned(self.attempts, "attempts")?,
            worker: self.worker,
            lease_until: self.lease_until.map(Instant::from_tai_nanos),
            installation_id: self.installation_id,
            model_ids: from_json(&self.model_ids, "job model ids")?,
            absolute_version: self.absolute_version,
            absolute_skipped: self.absolute_skipped,
            error: self.error,
            created_at: Instant::from_tai_nanos(self.created_at),
            updated_at: Instant::from_tai_nanos(self.updated_at),
        })
    }
}

/// The stored row of an absolute version (JSON columns as text).
#[derive(Debug, sqlx::FromRow)]
pub(super) struct AbsoluteRow {
    id: AbsoluteId,
    epoch: i64,
    window_start: i64,
    window_end: i64,
    summary: String,
    correction: String,
    installation_id: InstallationId,
    created_at: i64,
    status: String,
    checks: String,
}

impl AbsoluteRow {
    pub fn into_version(self) -> Result<AbsoluteVersion, StoreError> {
        let correction: AbsoluteCorrection = from_json(&self.correction, "absolute correction")?;
        correction
            .validate()
            .map_err(|e| StoreError::Corrupt(format!("absolute version {}: {e}", self.id)))?;
        Ok(AbsoluteVersion {
            id: self.id,
            epoch: Instant::from_tai_nanos(self.epoch),
            window_start: Instant::from_tai_nanos(self.window_start),
            window_end: Instant::from_tai_nanos(self.window_end),
            summary: from_json(&self.summary, "absolute summary")?,
            correction,
            installation_id: self.installation_id,
            created_at: Instant::from_tai_nanos(self.created_at),
            status: status_from_name(&self.status)?,
            checks: from_json(&self.checks, "absolute checks")?,
        })
    }
}

/// A stored version status.
pub(super) fn status_from_name(name: &str) -> Result<VersionStatus, StoreError> {
    name.parse()
        .map_err(|e| StoreError::Corrupt(format!("version status: {e}")))
}

/// The stored row of a status change.
#[derive(Debug, sqlx::FromRow)]
pub(super) struct EventRow {
    at: i64,
    kind: String,
    version: i64,
    from_status: Option<String>,
    to_status: String,
    route: String,
    reason: String,
}

impl EventRow {
    pub fn into_event(self) -> Result<StatusEvent, StoreError> {
        Ok(StatusEvent {
            at: Instant::from_tai_nanos(self.at),
            kind: self
                .kind
                .parse()
                .map_err(|e| StoreError::Corrupt(format!("version event: {e}")))?,
            version: self.version,
            from: self
                .from_status
                .as_deref()
                .map(status_from_name)
                .transpose()?,
            to: status_from_name(&self.to_status)?,
            route: self.route,
            reason: self.reason,
        })
    }
}

/// Why a job claimed too often is given up.
pub(super) fn exhausted_message(attempts: i64) -> String {
    format!(
        "gave up after {attempts} attempts: the worker holding the job stopped renewing its lease"
    )
}

/// Errors every sqlx driver reports alike; database-specific codes are mapped by the backend.
pub(super) fn map_generic(error: sqlx::Error) -> StoreError {
    use sqlx::Error as E;
    match error {
        E::Io(_) | E::Tls(_) | E::PoolTimedOut | E::PoolClosed | E::WorkerCrashed => {
            StoreError::Unavailable(error.to_string())
        }
        E::ColumnDecode { .. } | E::Decode(_) | E::ColumnNotFound(_) | E::RowNotFound => {
            StoreError::Corrupt(error.to_string())
        }
        other => StoreError::Other(other.to_string()),
    }
}

/// A control point as stored, with the UTC day of its `t`.
#[derive(Debug)]
pub(super) struct ControlPointRow<'a> {
    pub point: &'a ControlPoint,
    /// The TAI instant of the UTC midnight starting the day of `t`.
    pub day: i64,
    /// `sample` with `-0.0` as `0.0`, so that the key compares as the digest does.
    pub sample: f64,
}

/// Deduplicate a control-point batch by `(image_id, t, sample)` (the first occurrence wins)
/// and sort it by that key, so that concurrent batches lock keys in one order (PostgreSQL
/// keeps image ids in byte order, as `ImageId`'s `Ord` compares them).
pub(super) fn plan_control_point_batch(
    points: &[ControlPoint],
) -> Result<Vec<ControlPointRow<'_>>, StoreError> {
    let mut cache = DayCache::default();
    let mut rows = points
        .iter()
        .map(|point| {
            Ok(ControlPointRow {
                point,
                day: cache.day_of(point.t.tai_nanos())?.0,
                sample: point.sample + 0.0,
            })
        })
        .collect::<Result<Vec<_>, StoreError>>()?;
    // Stable: among repeats of a key the earliest in the batch stays first.
    rows.sort_by(|a, b| {
        (&a.point.image_id, a.point.t)
            .cmp(&(&b.point.image_id, b.point.t))
            .then(a.sample.total_cmp(&b.sample))
    });
    rows.dedup_by(|later, first| {
        later.point.image_id == first.point.image_id
            && later.point.t == first.point.t
            && later.sample == first.sample
    });
    Ok(rows)
}

/// The columns a control point is read back from:
/// `(image_id, pair, t, sample, lat_deg, lon_deg, height_m, sigma_m)`.
pub(super) type ControlPointColumns = (String, String, i64, f64, f64, f64, f64, f64);

/// A control point from its stored columns, checked again as on ingest.
pub(super) fn control_point(
    (image_id, pair, t, sample, lat_deg, lon_deg, height_m, sigma_m): ControlPointColumns,
) -> Result<ControlPoint, StoreError> {
    let corrupt = |e: crate::domain::Error| StoreError::Corrupt(format!("control point: {e}"));
    ControlPoint::new(
        ImageId::try_from(image_id).map_err(corrupt)?,
        pair.parse::<Pair>().map_err(corrupt)?,
        Instant::from_tai_nanos(t),
        sample,
        Geodetic {
            lat_deg,
            lon_deg,
            height_m,
        },
        sigma_m,
    )
    .map_err(corrupt)
}

/// Control points in the order the trait answers them, `(t, image_id, sample)`, with image
/// ids compared byte by byte (SQLite's BINARY collation, PostgreSQL's `COLLATE "C"`).
pub(super) fn sort_control_points(points: &mut [ControlPoint]) {
    points.sort_by(|a, b| {
        (a.t, &a.image_id)
            .cmp(&(b.t, &b.image_id))
            .then(a.sample.total_cmp(&b.sample))
    });
}

/// Summary rows `(day, pair, points, images)` as the trait answers them.
pub(super) fn control_point_summary_rows(
    rows: Vec<(i64, String, i64, i64)>,
) -> Result<Vec<DailyControlPoints>, StoreError> {
    let count = |n: i64| {
        u64::try_from(n).map_err(|_| StoreError::Corrupt(format!("control point count {n}")))
    };
    let mut out = rows
        .into_iter()
        .map(|(day, pair, points, images)| {
            Ok(DailyControlPoints {
                day: Instant::from_tai_nanos(day),
                pair: pair
                    .parse::<Pair>()
                    .map_err(|e| StoreError::Corrupt(format!("control point: {e}")))?,
                points: count(points)?,
                images: count(images)?,
            })
        })
        .collect::<Result<Vec<_>, StoreError>>()?;
    out.sort_by_key(|d| (d.day, d.pair));
    Ok(out)
}

/// Coverage rows `(day, sensor, samples, valid)` as the trait answers them: by day and sensor,
/// days without samples left out.
pub(super) fn coverage_rows(
    mut rows: Vec<(i64, i64, i64, i64)>,
) -> Result<Vec<DailyCoverage>, StoreError> {
    rows.retain(|&(_, _, samples, _)| samples > 0);
    rows.sort_unstable();
    rows.into_iter()
        .map(|(day, sensor, samples, valid)| {
            Ok(DailyCoverage {
                day: Instant::from_tai_nanos(day),
                sensor: sensor_from_code(sensor)?,
                samples: u64::try_from(samples)
                    .map_err(|_| StoreError::Corrupt(format!("coverage count {samples}")))?,
                valid: u64::try_from(valid)
                    .map_err(|_| StoreError::Corrupt(format!("coverage count {valid}")))?,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(text: &str) -> i64 {
        text.parse::<Instant>().unwrap().tai_nanos()
    }

    #[test]
    fn utc_days_follow_the_leap_second_table() {
        let (start, end) = utc_day(at("2016-12-31T12:00:00Z")).unwrap();
        assert_eq!(start, at("2016-12-31T00:00:00Z"));
        assert_eq!(end, at("2017-01-01T00:00:00Z"));
        assert_eq!(end - start, 86_401_000_000_000);
        let (start, end) = utc_day(at("2016-12-31T23:59:60.5Z")).unwrap();
        assert_eq!(
            (start, end - start),
            (at("2016-12-31T00:00:00Z"), 86_401e9 as i64)
        );
        let (start, end) = utc_day(at("2022-01-02T00:00:00Z")).unwrap();
        assert_eq!(
            (start, end - start),
            (at("2022-01-02T00:00:00Z"), 86_400e9 as i64)
        );
    }

    #[test]
    fn coverage_plans_split_partial_edge_days() {
        let t = |s: &str| s.parse::<Instant>().unwrap();
        let plan = plan_coverage(t("2022-01-01T06:00:00Z"), t("2022-01-04T12:00:00Z")).unwrap();
        assert_eq!(
            plan.whole_days,
            Some((at("2022-01-02T00:00:00Z"), at("2022-01-04T00:00:00Z")))
        );
        assert_eq!(plan.partial.len(), 2);
        let plan = plan_coverage(t("2022-01-01T00:00:00Z"), t("2022-01-03T00:00:00Z")).unwrap();
        assert!(plan.partial.is_empty());
        let plan = plan_coverage(t("2022-01-01T01:00:00Z"), t("2022-01-01T02:00:00Z")).unwrap();
        assert_eq!(plan.whole_days, None);
        assert_eq!(plan.partial.len(), 1);
    }

    #[test]
    fn chunk_sizes_cover_exactly() {
        for n in [0, 1, 2, 3, 255, 256, 257, 1000, 10_000] {
            let sizes: Vec<_> = chunk_sizes(n, 256).collect();
            assert_eq!(sizes.iter().sum::<usize>(), n);
            assert!(sizes.iter().all(|s| s.is_power_of_two() && *s <= 256));
        }
    }
}
