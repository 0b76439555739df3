//! Low-frequency error extraction (METHOD step 3, eq 1 and 7).
//!
//! Over the epochs where all three sensors are valid, each pair's attitude is solved
//! with the on-orbit installations; the mode difference `D_p = R_pᵀ·R_23` of each
//! non-reference pair is decomposed into yaw, roll, pitch, and the sensor noise is
//! removed by a median filter (outliers) followed by a sliding mean over ±T_LFE (eq 7).
//!
//! Windows never cross a telemetry gap or an outage: the series is cut into runs of
//! contiguous epochs, and near a run's edge each window shrinks *symmetrically*, so a
//! trend in the LFE is not biased by a one-sided mean there.

use std::ops::Range;

use nalgebra::{Rotation3, Vector3};

use super::attitude::{PairGeometry, PairSolver};
use super::installation::Installations;
use super::orbit::OrbitTrack;
use super::rotation::{
    ARCSEC, YawRollPitch, angle_between, atan2_fast_near_zero, boresight, boresight_of,
};
use super::telemetry::AlignedTelemetry;
use super::{Error, Instant, Pair, PerModelPair, PerPair, PerSensor, lanes};

mod median17;

/// Parameters of the extraction.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LfeConfig {
    /// Half-width T_LFE of the sliding mean, seconds (eq 7).
    pub mean_half_window_s: f64,
    /// Half-width of the median filter run before the mean, seconds.
    pub median_half_window_s: f64,
    /// Largest spacing of consecutive epochs inside one run, seconds; a larger step
    /// is a gap that no window spans.
    pub max_step_s: f64,
    /// How each pair's attitude is solved from its two boresights.
    pub solver: PairSolver,
}

impl Default for LfeConfig {
    fn default() -> Self {
        Self {
            mean_half_window_s: 30.0,
            median_half_window_s: 2.0,
            max_step_s: 1.0,
            solver: PairSolver::default(),
        }
    }
}

impl LfeConfig {
    pub fn validate(&self) -> Result<(), Error> {
        let ok = |v: f64| v.is_finite() && v >= 0.0;
        if !(ok(self.mean_half_window_s)
            && ok(self.median_half_window_s)
            && self.max_step_s.is_finite()
            && self.max_step_s > 0.0)
        {
            return Err(Error::InvalidParameter(format!(
                "LFE windows must be finite and non-negative and max_step_s positive: {self:?}"
            )));
        }
        Ok(())
    }
}

/// The extracted LFE: one row per epoch where all sensors were valid and u is known.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LfeSeries {
    pub t: Vec<Instant>,
    pub arg_lat_deg: Vec<f64>,
    /// Ascending-node crossings since the first row: groups rows by orbit for
    /// cross-validation.
    pub orbit: Vec<u32>,
    /// Contiguous runs of rows (no gap or outage inside).
    pub runs: Vec<Range<usize>>,
    /// After the median filter and the sliding mean: the LFE the models are fitted to.
    pub smoothed: PerModelPair<Vec<YawRollPitch>>,
    /// Eq (1): smoothed angle between the pair's measured boresights minus its
    /// installed value, arcsec — the monitoring signal of the paper's Fig. 2–4.
    pub boresight_angle_arcsec: PerPair<Vec<f64>>,
}

impl LfeSeries {
    pub fn len(&self) -> usize {
        self.t.len()
    }

    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
}

/// The three pairs' geometries under one set of installations.
#[derive(Debug, Clone, Copy)]
pub struct PairGeometries(PerPair<PairGeometry>);

impl PairGeometries {
    pub fn new(installations: &Installations, solver: PairSolver) -> Result<Self, Error> {
        let geometry = |pair: Pair| {
            let (a, b) = pair.sensors();
            PairGeometry::from_installations(solver, installations.get(a), installations.get(b))
        };
        Ok(Self(PerPair {
            ss12: geometry(Pair::Ss12)?,
            ss13: geometry(Pair::Ss13)?,
            ss23: geometry(Pair::Ss23)?,
        }))
    }

    pub fn get(&self, pair: Pair) -> &PairGeometry {
        self.0.get(pair)
    }

    /// The three measured J2000 boresights at `telemetry` row `row`.
    pub fn boresights(telemetry: &AlignedTelemetry, row: usize) -> PerSensor<Vector3<f64>> {
        PerSensor::from_fn(|sensor| boresight_of(telemetry.q_j2000_from_sensor(sensor, row)))
    }

    /// `R_j2000_from_body` of every pair from the three measured J2000 boresights.
    pub fn solve(&self, z: &PerSensor<Vector3<f64>>) -> Result<PerPair<Rotation3<f64>>, Error> {
        let solve = |pair: Pair| {
            let (a, b) = pair.sensors();
            self.get(pair).r_j2000_from_body(z.get(a), z.get(b))
        };
        Ok(PerPair {
            ss12: solve(Pair::Ss12)?,
            ss13: solve(Pair::Ss13)?,
            ss23: solve(Pair::Ss23)?,
        })
    }
}

/// Extract the LFE of ss12 and ss13 relative to ss23 (eq 7), and the eq (1) signal.
pub fn extract_lfe(
    telemetry: &AlignedTelemetry,
    installations: &Installations,
    orbit: &OrbitTrack,
    config: &LfeConfig,
) -> Result<LfeSeries, Error> {
    config.validate()?;
    let geometries = PairGeometries::new(installations, config.solver)?;
    // (sin, cos) of each pair's installed boresight angle: eq (1) is the small difference
    // to it, found by rotating the measured angle back by the nominal one.
    let nominal_angle = PerPair::from_fn(|pair| {
        let (a, b) = pair.sensors();
        angle_between(
            &boresight(installations.get(a)),
            &boresight(installations.get(b)),
        )
        .sin_cos()
    });

    // The epochs are independent (each row's values depend on that row alone, whichever
    // of `EpochSolver::one` and `four` solves it): one contiguous share per allowed core.
    let share = telemetry.len().div_ceil(super::parallel::cores()).max(1);
    let shares: Vec<Range<usize>> = (0..telemetry.len())
        .step_by(share)
        .map(|from| from..(from + share).min(telemetry.len()))
        .collect();
    let solver = EpochSolver {
        telemetry,
        geometries: &geometries,
        orbit,
        nominal_angle: &nominal_angle,
    };
    let shares = super::parallel::map(shares, |rows| solver.epochs(rows));
    let columns = EpochColumns::concatenate(shares);
    if columns.t.is_empty() {
        return Err(Error::InsufficientData(
            "no epoch with all three sensors valid inside the orbit ephemeris".into(),
        ));
    }
    let EpochColumns {
        t,
        arg_lat_deg,
        orbit,
        mode_difference,
        angle_arcsec,
        ..
    } = columns;
    let mut series = LfeSeries {
        t,
        arg_lat_deg,
        orbit,
        ..LfeSeries::default()
    };

    series.runs = runs_of(&series.t, config.max_step_s);
    let t_s: Vec<f64> = series
        .t
        .iter()
        .map(|t| t.seconds_since(series.t[0]))
        .collect();
    let smoother = Smoother::new(
        &t_s,
        &series.runs,
        config.median_half_window_s,
        config.mean_half_window_s,
    );
    // Eq (7)'s nine channels (three angles of each non-reference pair, three boresight
    // angles) are independent: filtered in place side by side on the allowed cores, in an
    // order whose shares are even on two (five channels and four).
    let [mut d12, mut d13] = mode_difference;
    let [mut angle12, mut angle13, mut angle23] = angle_arcsec;
    let inputs = vec![
        Filtered::Angles(&mut d12),
        Filtered::Channel(&mut angle12),
        Filtered::Channel(&mut angle13),
        Filtered::Angles(&mut d13),
        Filtered::Channel(&mut angle23),
    ];
    super::parallel::map_with(
        inputs,
        SmoothScratch::default,
        |scratch, input| match input {
            Filtered::Angles(rows) => smoother.smooth_angles_in_place(rows, scratch),
            Filtered::Channel(x) => smoother.smooth_in_place(x, scratch),
        },
    );
    series.smoothed = PerModelPair {
        ss12: d12,
        ss13: d13,
    };
    series.boresight_angle_arcsec = PerPair {
        ss12: angle12,
        ss13: angle13,
        ss23: angle23,
    };
    Ok(series)
}

/// What one epoch with all sensors valid and u known contributes to the series.
struct Epoch {
    t: Instant,
    arg_lat_deg: f64,
    /// The rate of u, deg/s, for unwrapping the next epoch's u.
    rate_deg_s: f64,
    /// `D_12` and `D_13` as yaw, roll, pitch, arcsec.
    mode_difference: [[f64; 3]; 2],
    /// Eq (1) before smoothing, arcsec.
    angle_arcsec: [f64; 3],
}

/// Four consecutive epochs, each field one lane per epoch.
struct FourEpochs {
    t: [Instant; lanes::LANES],
    arg_lat_deg: [f64; lanes::LANES],
    rate_deg_s: [f64; lanes::LANES],
    /// `D_12` and `D_13`: yaw, roll, pitch, each one lane per epoch.
    mode_difference: [[[f64; lanes::LANES]; 3]; 2],
    angle_arcsec: [[f64; lanes::LANES]; 3],
}

/// Epochs as the series keeps them: each pair's mode differences one list of angles and
/// each boresight angle one column, filtered in place, so nothing is copied between
/// solving and smoothing.
#[derive(Default)]
struct EpochColumns {
    t: Vec<Instant>,
    arg_lat_deg: Vec<f64>,
    /// Orbit counts, by `counter` as the epochs come; without one (a share that does not
    /// start the series, whose first epoch's count waits on the share before), the rates
    /// of u are kept in `rate_deg_s` for [`Self::concatenate`] to count with.
    orbit: Vec<u32>,
    counter: Option<OrbitCounter>,
    rate_deg_s: Vec<f64>,
    /// `D_12` and `D_13` as yaw, roll, pitch, arcsec.
    mode_difference: [Vec<YawRollPitch>; 2],
    /// Eq (1) of ss12, ss13, ss23 before smoothing, arcsec.
    angle_arcsec: [Vec<f64>; 3],
}

impl EpochColumns {
    /// Room for `rows` epochs; `counting` if these are the series' first, which then count
    /// their orbits as they come.
    fn with_capacity(rows: usize, counting: bool) -> Self {
        let mut columns = Self {
            counter: counting.then(OrbitCounter::default),
            ..Self::default()
        };
        columns.reserve_exact(rows);
        columns
    }

    fn count_orbit(&mut self, t: Instant, arg_lat_deg: f64, rate_deg_s: f64) {
        match &mut self.counter {
            Some(counter) => self.orbit.push(counter.count(t, arg_lat_deg, rate_deg_s)),
            None => self.rate_deg_s.push(rate_deg_s),
        }
    }

    fn push(&mut self, epoch: &Epoch) {
        self.t.push(epoch.t);
        self.arg_lat_deg.push(epoch.arg_lat_deg);
        self.count_orbit(epoch.t, epoch.arg_lat_deg, epoch.rate_deg_s);
        for (list, d) in self.mode_difference.iter_mut().zip(epoch.mode_difference) {
            list.push(YawRollPitch::from_array(d));
        }
        for (column, &value) in self.angle_arcsec.iter_mut().zip(&epoch.angle_arcsec) {
            column.push(value);
        }
    }

    fn reserve_exact(&mut self, rows: usize) {
        self.t.reserve_exact(rows);
        self.arg_lat_deg.reserve_exact(rows);
        if self.counter.is_some() {
            self.orbit.reserve_exact(rows);
        } else {
            self.rate_deg_s.reserve_exact(rows);
        }
        self.mode_difference
            .iter_mut()
            .for_each(|list| list.reserve_exact(rows));
        self.angle_arcsec
            .iter_mut()
            .for_each(|column| column.reserve_exact(rows));
    }

    fn extend_four(&mut self, four: &FourEpochs) {
        self.t.extend_from_slice(&four.t);
        self.arg_lat_deg.extend_from_slice(&four.arg_lat_deg);
        for l in 0..lanes::LANES {
            self.count_orbit(four.t[l], four.arg_lat_deg[l], four.rate_deg_s[l]);
        }
        for (list, [yaw, roll, pitch]) in self.mode_difference.iter_mut().zip(&four.mode_difference)
        {
            list.extend(
                (0..lanes::LANES).map(|l| YawRollPitch::from_array([yaw[l], roll[l], pitch[l]])),
            );
        }
        for (column, lanes) in self.angle_arcsec.iter_mut().zip(&four.angle_arcsec) {
            column.extend_from_slice(lanes);
        }
    }

    /// The shares' columns one after the other, in the first share's allocations, the later
    /// shares' orbits counted on from where the share before left the count.
    fn concatenate(shares: Vec<Self>) -> Self {
        let rows: usize = shares.iter().map(|share| share.t.len()).sum();
        let mut shares = shares.into_iter();
        let mut all = shares
            .next()
            .unwrap_or_else(|| Self::with_capacity(0, true));
        all.reserve_exact(rows - all.t.len());
        for share in shares {
            for ((&t, &u), &rate) in share
                .t
                .iter()
                .zip(&share.arg_lat_deg)
                .zip(&share.rate_deg_s)
            {
                all.count_orbit(t, u, rate);
            }
            all.t.extend_from_slice(&share.t);
            all.arg_lat_deg.extend_from_slice(&share.arg_lat_deg);
            for (list, values) in all.mode_difference.iter_mut().zip(&share.mode_difference) {
                list.extend_from_slice(values);
            }
            for (column, values) in all.angle_arcsec.iter_mut().zip(&share.angle_arcsec) {
                column.extend_from_slice(values);
            }
        }
        all
    }
}

/// Orbit counts, epoch by epoch: u unwrapped against the motion predicted from the epoch
/// before, in whole turns since the first.
#[derive(Debug, Clone, Copy, Default)]
struct OrbitCounter {
    /// The last epoch's time, unwrapped u and rate of u.
    last: Option<(Instant, f64, f64)>,
}

impl OrbitCounter {
    /// The orbit count of the next epoch.
    fn count(&mut self, t: Instant, arg_lat_deg: f64, rate_deg_s: f64) -> u32 {
        let unwrapped_u_deg = match self.last {
            None => arg_lat_deg,
            Some((last_t, last_unwrapped_u_deg, last_rate_deg_s)) => {
                let predicted = last_unwrapped_u_deg + last_rate_deg_s * t.seconds_since(last_t);
                predicted + rem_euclid_360(arg_lat_deg - predicted + 180.0) - 180.0
            }
        };
        self.last = Some((t, unwrapped_u_deg, rate_deg_s));
        // `as` saturates and sends NaN to 0: `floor().max(0.0) as u32` without the call.
        (unwrapped_u_deg / 360.0).max(0.0) as u32
    }
}

/// `x.rem_euclid(360.0)`, bit for bit, without `fmod`'s long division (the unwrapping
/// below asks for it at every row, where `x` is many turns away from `[0, 360)`).
///
/// Below 2⁵⁰, `x − 360·n` is exact for any whole `n` within a turn of the true quotient
/// (`x` is a multiple of its ulp ≤ 1/4, `360·n` is a whole number, and the difference is
/// no larger than `x` or a turn), so the truncated quotient, corrected by one turn where
/// it rounded across a whole number, gives `fmod`'s exact remainder. The quotient is a
/// product with `1/360` (within two ulps of `x/360`, so at most one turn off, which the
/// correction takes back): the unwrapping waits on this chain at every row, and a
/// division is three times a product's latency.
fn rem_euclid_360(x: f64) -> f64 {
    if (0.0..360.0).contains(&x) {
        return x;
    }
    // Huge, infinite or NaN: `fmod` itself.
    if x.abs() >= (1u64 << 50) as f64 || x.is_nan() {
        return x.rem_euclid(360.0);
    }
    let turns = (x * (1.0 / 360.0)) as i64 as f64;
    let mut remainder = x - 360.0 * turns;
    // `fmod`: the sign of `x`, magnitude below a turn.
    if x > 0.0 {
        if remainder < 0.0 {
            remainder += 360.0;
        } else if remainder >= 360.0 {
            remainder -= 360.0;
        }
    } else if remainder > 0.0 {
        remainder -= 360.0;
    } else if remainder <= -360.0 {
        remainder += 360.0;
    }
    let remainder = if remainder == 0.0 {
        0.0f64.copysign(x)
    } else {
        remainder
    };
    // `rem_euclid`'s own last step.
    if remainder < 0.0 {
        remainder + 360.0
    } else {
        remainder
    }
}

/// What every epoch is solved with.
struct EpochSolver<'a> {
    telemetry: &'a AlignedTelemetry<'a>,
    geometries: &'a PairGeometries,
    orbit: &'a OrbitTrack,
    /// `(sin, cos)` of each pair's installed boresight angle.
    nominal_angle: &'a PerPair<(f64, f64)>,
}

impl EpochSolver<'_> {
    /// The [`Epoch`]s of telemetry rows `rows`, in order; rows without all sensors valid,
    /// outside the ephemeris or with parallel boresights give none. Four rows at a time where
    /// [`lanes`] covers them (nearly everywhere), else one by one.
    fn epochs(&self, rows: Range<usize>) -> EpochColumns {
        let mut epochs = EpochColumns::with_capacity(rows.len(), rows.start == 0);
        let mut orbit_cursor = 0;
        let mut row = rows.start;
        while row < rows.end {
            let four = (row + lanes::LANES <= rows.end)
                .then(|| self.four(row, &mut orbit_cursor))
                .flatten();
            if let Some(four) = four {
                epochs.extend_four(&four);
                row += lanes::LANES;
            } else {
                if let Some(epoch) = self.one(row, &mut orbit_cursor) {
                    epochs.push(&epoch);
                }
                row += 1;
            }
        }
        epochs
    }

    /// The orbit part of an epoch: u and its rate at telemetry row `row`, if all sensors are
    /// valid there and the ephemeris covers it.
    fn orbit_at(&self, row: usize, orbit_cursor: &mut usize) -> Option<(f64, f64)> {
        if !self.telemetry.all_valid(row) {
            return None;
        }
        let (position_m, velocity_mps) = self
            .orbit
            .state_at_sweeping(self.telemetry.t(row), orbit_cursor)
            .ok()?;
        let u = super::orbit::arg_lat_deg_from_state(&position_m, &velocity_mps).ok()?;
        let rate_deg_s =
            (position_m.cross(&velocity_mps).norm() / position_m.norm_squared()).to_degrees();
        Some((u, rate_deg_s))
    }

    /// The epoch of telemetry row `row`, one row at a time.
    fn one(&self, row: usize, orbit_cursor: &mut usize) -> Option<Epoch> {
        let (u, rate_deg_s) = self.orbit_at(row, orbit_cursor)?;
        let z = PairGeometries::boresights(self.telemetry, row);
        // Parallel boresights: this epoch carries no attitude.
        let PerPair {
            ss12: r12,
            ss13: r13,
            ss23: r23,
        } = self.geometries.solve(&z).ok()?;
        let mode_difference =
            |r_p: Rotation3<f64>| YawRollPitch::from_rotation(&(r_p.inverse() * r23)).to_array();
        let angle_arcsec = Pair::ALL.map(|pair| {
            let (a, b) = pair.sensors();
            let (za, zb) = (z.get(a), z.get(b));
            let (sin_measured, cos_measured) = (za.cross(zb).norm(), za.dot(zb));
            let (sin_nominal, cos_nominal) = *self.nominal_angle.get(pair);
            atan2_fast_near_zero(
                sin_measured * cos_nominal - cos_measured * sin_nominal,
                cos_measured * cos_nominal + sin_measured * sin_nominal,
            ) / ARCSEC
        });
        Some(Epoch {
            t: self.telemetry.t(row),
            arg_lat_deg: u,
            rate_deg_s,
            mode_difference: [r12, r13].map(mode_difference),
            angle_arcsec,
        })
    }

    /// The epochs of telemetry rows `row..row + 4` by [`lanes`], the same formulas as
    /// [`Self::one`]; `None` unless all four rows give an epoch that the lanes cover.
    fn four(&self, row: usize, orbit_cursor: &mut usize) -> Option<FourEpochs> {
        use lanes::F64x4;
        if !(row..row + lanes::LANES).all(|row| self.telemetry.all_valid(row)) {
            return None;
        }
        let t = std::array::from_fn(|l| self.telemetry.t(row + l));
        let (position_m, velocity_mps) = self.orbit.states_at_sweeping_x4(t, orbit_cursor)?;
        let (arg_lat_deg, rate_deg_s) =
            super::orbit::arg_lat_deg_and_rate_x4(&position_m, &velocity_mps)?;
        let z = self
            .telemetry
            .quaternions::<{ lanes::LANES }>(row)
            .map(|_, q| lanes::boresight_of(q));
        let solve = |pair: Pair| {
            let (a, b) = pair.sensors();
            self.geometries
                .get(pair)
                .r_j2000_from_body_x4(z.get(a), z.get(b))
        };
        let (r12, r13, r23) = (solve(Pair::Ss12)?, solve(Pair::Ss13)?, solve(Pair::Ss23)?);
        let d12 = lanes::yaw_roll_pitch_arcsec_of_relative(&r12, &r23)?;
        let d13 = lanes::yaw_roll_pitch_arcsec_of_relative(&r13, &r23)?;
        let mut angles = [F64x4::ZERO; 3];
        for (angle, pair) in angles.iter_mut().zip(Pair::ALL) {
            let (a, b) = pair.sensors();
            let (za, zb) = (z.get(a), z.get(b));
            let (sin_measured, cos_measured) =
                (lanes::norm(&lanes::cross(za, zb)), lanes::dot(za, zb));
            let (sin_nominal, cos_nominal) = *self.nominal_angle.get(pair);
            let (sin_nominal, cos_nominal) = (F64x4::splat(sin_nominal), F64x4::splat(cos_nominal));
            *angle = lanes::atan2_near_zero(
                sin_measured * cos_nominal - cos_measured * sin_nominal,
                cos_measured * cos_nominal + sin_measured * sin_nominal,
            )? / F64x4::splat(ARCSEC);
        }
        let [d12, d13] = [d12, d13].map(|d| d.map(F64x4::to_array));
        Some(FourEpochs {
            t,
            arg_lat_deg,
            rate_deg_s,
            mode_difference: [d12, d13],
            angle_arcsec: angles.map(F64x4::to_array),
        })
    }
}

/// Contiguous runs of a sorted time series: a step longer than `max_step_s` starts a new run.
pub fn runs_of(t: &[Instant], max_step_s: f64) -> Vec<Range<usize>> {
    let mut runs: Vec<Range<usize>> = Vec::new();
    for i in 0..t.len() {
        match runs.last_mut() {
            Some(run) if t[i].seconds_since(t[i - 1]) <= max_step_s => run.end = i + 1,
            _ => runs.push(i..i + 1),
        }
    }
    runs
}

/// Eq (7)'s filter on one channel: a median over ±`median_half_window_s`, then a mean
/// over ±`mean_half_window_s`, never across a run boundary. `t_s` is in seconds.
pub fn smooth_channel(
    t_s: &[f64],
    runs: &[Range<usize>],
    x: &[f64],
    median_half_window_s: f64,
    mean_half_window_s: f64,
) -> Vec<f64> {
    let mut out = x.to_vec();
    Smoother::new(t_s, runs, median_half_window_s, mean_half_window_s)
        .smooth_in_place(&mut out, &mut SmoothScratch::default());
    out
}

/// Median filter then sliding mean, each over a window that is symmetric about the
/// row and truncated symmetrically at run edges. The windows depend on the times
/// only, so they are found once and shared by every channel.
struct Smoother {
    /// How each row's median is found, in row order.
    median_plan: Vec<MedianStep>,
    /// Per row, the rows of its mean window (absolute indices; a day at 4 Hz is far below
    /// `u32::MAX` rows, and half the size of `usize` is half the fresh memory).
    mean_windows: Vec<[u32; 2]>,
    runs: Vec<Range<usize>>,
}

/// One step of the running medians.
#[derive(Debug, Clone, PartialEq)]
enum MedianStep {
    /// The next [`median17::GROUP`] rows, whose windows are the 17 rows from `start` on,
    /// sliding by one: by the network.
    Network { start: usize },
    /// The next row, whose window is not one of a network group's: by [`SortedSlide`].
    Row(Range<usize>),
}

/// The buffers one channel's smoothing writes and the next channel's reuses.
#[derive(Default)]
struct SmoothScratch {
    /// One angle of a list of angles, gathered.
    channel: Vec<f64>,
    medians: Vec<f64>,
    prefix: Vec<f64>,
}

impl Smoother {
    fn new(
        t_s: &[f64],
        runs: &[Range<usize>],
        median_half_window_s: f64,
        mean_half_window_s: f64,
    ) -> Self {
        let windows = |half_window_s: f64| {
            runs.iter().flat_map(move |run| {
                symmetric_windows(&t_s[run.clone()], half_window_s)
                    .map(|w| run.start + w.start..run.start + w.end)
            })
        };
        let mut median_plan = Vec::with_capacity(t_s.len() / median17::GROUP + 64);
        // Rows whose windows slide by one row and hold 17, not yet a whole group.
        let mut chain: Vec<Range<usize>> = Vec::with_capacity(median17::GROUP);
        for w in windows(median_half_window_s) {
            let full = w.len() == median17::WINDOW;
            let continues = chain.last().is_none_or(|last| w.start == last.start + 1);
            if !(full && continues) {
                median_plan.extend(chain.drain(..).map(MedianStep::Row));
            }
            if full {
                chain.push(w);
                if chain.len() == median17::GROUP {
                    median_plan.push(MedianStep::Network {
                        start: chain[0].start,
                    });
                    chain.clear();
                }
            } else {
                median_plan.push(MedianStep::Row(w));
            }
        }
        median_plan.extend(chain.drain(..).map(MedianStep::Row));
        let as_u32 = |i: usize| u32::try_from(i).expect("fewer than 2³² rows");
        Self {
            median_plan,
            mean_windows: {
                // Run by run into one list: the flattened iterator this replaced showed as
                // 1.8 % of a one-core calibration's profile.
                let mut mean_windows = Vec::with_capacity(t_s.len());
                for run in runs {
                    let offset = |i: usize| as_u32(run.start + i);
                    mean_windows.extend(
                        symmetric_windows(&t_s[run.clone()], mean_half_window_s)
                            .map(|w| [offset(w.start), offset(w.end)]),
                    );
                }
                mean_windows
            },
            runs: runs.to_vec(),
        }
    }

    /// The median of every row's window into `medians` (cleared first).
    fn running_medians(&self, x: &[f64], medians: &mut Vec<f64>) {
        medians.clear();
        medians.reserve(x.len());
        let mut slide = SortedSlide::default();
        for step in &self.median_plan {
            match step {
                MedianStep::Network { start } => {
                    let values = &x[*start..*start + median17::INPUT];
                    medians.extend(median17::medians(
                        values.try_into().expect("the group's rows"),
                    ));
                }
                MedianStep::Row(window) => medians.push(slide.median(x, window.clone())),
            }
        }
    }

    /// Eq (7) of channel `x`, written over it.
    fn smooth_in_place(&self, x: &mut [f64], scratch: &mut SmoothScratch) {
        self.running_medians(x, &mut scratch.medians);
        self.means(&scratch.medians, &mut scratch.prefix, |i, mean| x[i] = mean);
    }

    /// Eq (7) of each angle of `rows`, written over it.
    fn smooth_angles_in_place(&self, rows: &mut [YawRollPitch], scratch: &mut SmoothScratch) {
        let SmoothScratch {
            channel,
            medians,
            prefix,
        } = scratch;
        for angle in Angle::ALL {
            channel.clear();
            channel.extend(rows.iter().map(|r| angle.of(r)));
            self.running_medians(channel, medians);
            self.means(medians, prefix, |i, mean| {
                *angle.of_mut(&mut rows[i]) = mean
            });
        }
    }

    /// The sliding mean of each row's mean window over `medians`, handed to `write`.
    fn means(&self, medians: &[f64], prefix: &mut Vec<f64>, mut write: impl FnMut(usize, f64)) {
        for run in &self.runs {
            // Prefix sums about the run's first value keep the sums small.
            let origin = medians[run.start];
            prefix.clear();
            prefix.push(0.0);
            let mut acc = 0.0;
            for m in &medians[run.clone()] {
                acc += m - origin;
                prefix.push(acc);
            }
            for (i, &[lo, hi]) in run.clone().zip(&self.mean_windows[run.clone()]) {
                let (lo, hi) = (lo as usize - run.start, hi as usize - run.start);
                write(i, origin + (prefix[hi] - prefix[lo]) / (hi - lo) as f64);
            }
        }
    }
}

/// One input of eq (7)'s filter, filtered in place.
enum Filtered<'a> {
    /// A pair's mode differences: three channels.
    Angles(&'a mut [YawRollPitch]),
    /// One boresight angle.
    Channel(&'a mut [f64]),
}

/// Yaw, roll or pitch of a [`YawRollPitch`].
#[derive(Clone, Copy)]
enum Angle {
    Yaw,
    Roll,
    Pitch,
}

impl Angle {
    const ALL: [Self; 3] = [Self::Yaw, Self::Roll, Self::Pitch];

    fn of(self, angles: &YawRollPitch) -> f64 {
        match self {
            Self::Yaw => angles.yaw,
            Self::Roll => angles.roll,
            Self::Pitch => angles.pitch,
        }
    }

    fn of_mut(self, angles: &mut YawRollPitch) -> &mut f64 {
        match self {
            Self::Yaw => &mut angles.yaw,
            Self::Roll => &mut angles.roll,
            Self::Pitch => &mut angles.pitch,
        }
    }
}

/// One sorted buffer sliding along the series, for the windows the network does not take
/// (run edges, uneven steps, other window lengths). Both ends of the windows only move
/// forward (the symmetric truncation grows or shrinks them by two rows a step), so the
/// buffer follows them; a window sliding by one row costs one [`replace_sorted`].
#[derive(Default)]
struct SortedSlide {
    sorted: Vec<f64>,
    held: Range<usize>,
}

impl SortedSlide {
    /// The median of `x[w]`; `w` starts and ends no earlier than the last window asked for.
    fn median(&mut self, x: &[f64], w: Range<usize>) -> f64 {
        let sorted = &mut self.sorted;
        if w.start >= self.held.end {
            sorted.clear();
            self.held = w.start..w.start;
        }
        let (entering, leaving) = (&x[self.held.end..w.end], &x[self.held.start..w.start]);
        if let ([v], [old]) = (entering, leaving) {
            replace_sorted(sorted, *old, *v);
        } else {
            for &v in entering {
                sorted.insert(rank_below(sorted, v), v);
            }
            for &v in leaving {
                sorted.remove(rank_below(sorted, v));
            }
        }
        self.held = w;
        sorted[sorted.len() / 2]
    }
}

/// How many of `sorted`'s values are below `v`: its rank, found by counting, which over a
/// window of a few dozen values is a handful of vector compares and no branch (a binary
/// search's turns are a coin toss on noise, and each wrong guess costs more than the count).
/// The LFE's raw angles are finite, so `<` orders them as `f64::total_cmp` does.
fn rank_below(sorted: &[f64], v: f64) -> usize {
    sorted.iter().map(|&s| usize::from(s < v)).sum()
}

/// Replace one occurrence of `old` in the sorted `sorted` by `new`, keeping it sorted; the
/// values between the two ranks move over by one.
fn replace_sorted(sorted: &mut [f64], old: f64, new: f64) {
    let (mut from, mut below_new) = (0, 0);
    for &s in sorted.iter() {
        from += usize::from(s < old);
        below_new += usize::from(s < new);
    }
    // The rank `new` takes once `old` has left.
    let to = below_new - usize::from(old < new);
    // Element by element: the moves are a few values long, shorter than a `memmove` call.
    if to >= from {
        for k in from..to {
            sorted[k] = sorted[k + 1];
        }
    } else {
        for k in (to..from).rev() {
            sorted[k + 1] = sorted[k];
        }
    }
    sorted[to] = new;
}

/// [`symmetric_window`] of every row of a run, in one forward sweep: both of a window's
/// bounds, `t[i] − h` and `t[i] + h`, never decrease with i (h grows with the distance
/// from the run's start, is constant inside, and shrinks as the end nears).
fn symmetric_windows(t: &[f64], half_window_s: f64) -> impl Iterator<Item = Range<usize>> + '_ {
    let (first, last) = (t[0], t[t.len() - 1]);
    let slack = 1e-9;
    let (mut lo, mut hi) = (0, 0);
    t.iter().map(move |&ti| {
        let h = half_window_s.min(ti - first).min(last - ti);
        while t[lo] < ti - h - slack {
            lo += 1;
        }
        while hi < t.len() && t[hi] <= ti + h + slack {
            hi += 1;
        }
        lo..hi
    })
}

/// Indices of the rows within ±h of row i, with h shrunk so the window stays
/// inside the run on both sides.
#[cfg(test)]
fn symmetric_window(t: &[f64], i: usize, half_window_s: f64) -> Range<usize> {
    let h = half_window_s.min(t[i] - t[0]).min(t[t.len() - 1] - t[i]);
    // A tiny slack admits rows exactly at ±h despite rounding.
    let slack = 1e-9;
    let lo = t[..i].partition_point(|&s| s < t[i] - h - slack);
    let hi = i + 1 + t[i + 1..].partition_point(|&s| s <= t[i] + h + slack);
    lo..hi
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rem_euclid_360_is_rem_euclid_bit_for_bit() {
        let same = |x: f64| {
            let (fast, slow) = (rem_euclid_360(x), x.rem_euclid(360.0));
            assert_eq!(
                fast.to_bits(),
                slow.to_bits(),
                "{x:e}: {fast:e} vs {slow:e}"
            );
        };
        // Whole turns and their neighbours, where the quotient's rounding matters.
        for turns in [
            -1e12f64, -2e5, -1440.0, -3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 7.0, 1e6, 3e12,
        ] {
            let whole = 360.0 * turns;
            let mut below = whole;
            let mut above = whole;
            for _ in 0..4 {
                (below, above) = (below.next_down(), above.next_up());
                for x in [below, whole, above] {
                    same(x);
                }
            }
            for x in [whole - 180.0, whole + 180.0, whole + 1e-20, whole - 1e-20] {
                same(x);
            }
        }
        let mut seed = 11u64;
        for _ in 0..200_000 {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let unit = (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
            let scale = 10f64.powi((seed % 17) as i32 - 2);
            same(unit * scale);
        }
        for x in [
            f64::NAN,
            f64::INFINITY,
            -0.0,
            1e300,
            -1e300,
            f64::MIN_POSITIVE,
        ] {
            let (fast, slow) = (rem_euclid_360(x), x.rem_euclid(360.0));
            assert!(fast.to_bits() == slow.to_bits() || (fast.is_nan() && slow.is_nan()));
        }
    }

    #[test]
    fn symmetric_window_shrinks_at_run_edges() {
        let t: Vec<f64> = (0..100).map(|k| k as f64 * 0.25).collect();
        assert_eq!(symmetric_window(&t, 0, 2.0), 0..1);
        assert_eq!(symmetric_window(&t, 2, 2.0), 0..5);
        assert_eq!(symmetric_window(&t, 50, 2.0), 42..59);
        assert_eq!(symmetric_window(&t, 99, 2.0), 99..100);
    }

    #[test]
    fn the_sweep_finds_every_window_the_search_finds() {
        // Uneven steps, as a run with jitter and dropped samples has them.
        let mut t = vec![0.0];
        for k in 1..500u64 {
            t.push(t[t.len() - 1] + 0.25 * (1 + (k * 7919) % 3) as f64);
        }
        for half_window_s in [0.0, 2.0, 30.0, 1e6] {
            let swept: Vec<_> = symmetric_windows(&t, half_window_s).collect();
            for (i, w) in swept.iter().enumerate() {
                assert_eq!(
                    *w,
                    symmetric_window(&t, i, half_window_s),
                    "{half_window_s} {i}"
                );
            }
        }
    }

    fn runs_of_one(n: usize) -> Vec<Range<usize>> {
        std::iter::once(0..n).collect()
    }

    fn smoothed_over(t: &[f64], runs: &[Range<usize>], x: &[f64]) -> Vec<f64> {
        smooth_channel(t, runs, x, 2.0, 30.0)
    }

    #[test]
    fn a_linear_trend_passes_unbiased_and_an_outlier_is_removed() {
        let t: Vec<f64> = (0..2000).map(|k| k as f64 * 0.25).collect();
        let mut x: Vec<f64> = t.iter().map(|&s| 0.01 * s - 3.0).collect();
        x[700] += 100.0;
        let runs = runs_of_one(2000);
        let y = smoothed_over(&t, &runs, &x);
        for (i, (&yi, &ti)) in y.iter().zip(&t).enumerate() {
            let truth = 0.01 * ti - 3.0;
            // Near the outlier the median shifts by one rank (one step of the trend,
            // 0.0025); a plain mean would carry 100/241 ≈ 0.4 of it.
            let tolerance = if i.abs_diff(700) <= 130 { 1e-3 } else { 1e-9 };
            assert!((yi - truth).abs() < tolerance, "row {i}: {yi} vs {truth}");
        }
    }

    #[test]
    fn running_medians_equal_medians_by_sorting() {
        let even: Vec<f64> = (0..300).map(|k| k as f64 * 0.25).collect();
        // Dropped rows here and there: windows of 15–16 rows between stretches of 17, so
        // the network and the sorted slide take turns.
        let uneven: Vec<f64> = (0..320)
            .filter(|k| k % 59 != 0 && k % 83 != 5)
            .map(|k| k as f64 * 0.25)
            .take(300)
            .collect();
        let x: Vec<f64> = (0..300u64)
            .map(|k| ((k * 7919) % 101) as f64 - 50.0)
            .collect();
        let runs = vec![0..120, 120..121, 121..300];
        for t in [even, uneven] {
            let smoother = Smoother::new(&t, &runs, 2.0, 30.0);
            let networks = smoother
                .median_plan
                .iter()
                .filter(|step| matches!(step, MedianStep::Network { .. }))
                .count();
            let by_network = networks * median17::GROUP;
            assert!(
                (median17::GROUP..t.len()).contains(&by_network),
                "{by_network}"
            );
            let mut fast = Vec::new();
            smoother.running_medians(&x, &mut fast);
            assert_eq!(fast.len(), t.len());
            for run in &runs {
                for i in run.clone() {
                    let w = symmetric_window(&t[run.clone()], i - run.start, 2.0);
                    let mut window = x[run.start + w.start..run.start + w.end].to_vec();
                    window.sort_by(f64::total_cmp);
                    assert_eq!(fast[i], window[window.len() / 2], "row {i}");
                }
            }
        }
    }

    #[test]
    fn replace_sorted_equals_replacing_then_sorting() {
        let base = [-3.0, 0.0, 2.0, 2.0, 3.0, 5.0];
        for old in base {
            for new in [-4.0, -3.0, -1.5, 0.0, 1.0, 2.0, 2.5, 3.0, 5.0, 6.0] {
                let mut fast = base.to_vec();
                replace_sorted(&mut fast, old, new);
                let mut slow = base.to_vec();
                let at = slow.iter().position(|&v| v == old).expect("old is held");
                slow[at] = new;
                slow.sort_by(f64::total_cmp);
                assert_eq!(fast, slow, "{old} -> {new}");
            }
        }
    }

    #[test]
    fn windows_do_not_cross_runs() {
        let t: Vec<f64> = (0..400).map(|k| k as f64 * 0.25).collect();
        let x: Vec<f64> = (0..400).map(|k| if k < 200 { 0.0 } else { 10.0 }).collect();
        let runs = [0..200, 200..400];
        let y = smoothed_over(&t, &runs, &x);
        assert!(y[..200].iter().all(|&v| v == 0.0));
        assert!(y[200..].iter().all(|&v| v == 10.0));
    }
}
