//! Beyond the paper: a periodic cubic B-spline LFE model with its knot count
//! chosen by orbit-blocked cross-validation.
//!
//! The piecewise Fourier model of eq 8–13 is fitted segment by segment, so it is
//! discontinuous at the segment edges. This family is continuous with its first
//! and second derivatives everywhere, including across u = 360° → 0°, which is what
//! a thermo-elastic deformation driven by a periodic orbit looks like.
//!
//! # The model
//!
//! N uniform knots `u_i = i·h`, `h = 360°/N` (`N ≥ 4`). Each angle is
//! `s(u) = Σ_i c_i·B((u − u_i)/h)` with B the centred cubic B-spline (support
//! `[−2, 2]`) and indices taken mod N. In knot interval m (`u ∈ [u_m, u_{m+1})`,
//! `t = (u − u_m)/h`) only four coefficients act:
//!
//! ```text
//! s(u) = c_{m−1}·(1−t)³/6 + c_m·(3t³ − 6t² + 4)/6 + c_{m+1}·(−3t³ + 3t² + 3t + 1)/6 + c_{m+2}·t³/6
//! ```
//!
//! so evaluation is O(1). Stored layout (JSON): `"coefficients"` is the list of the
//! N control values `c_i` as `{"yaw", "roll", "pitch"}` objects (arcsec), `c_i`
//! belonging to knot `u_i = i·360°/N`; `s(u_i) = (c_{i−1} + 4c_i + c_{i+1})/6`.
//!
//! # The fit
//!
//! Exact least squares, solved by QR (never normal equations), minimising
//!
//! ```text
//! Σ_samples (z − s(u))²  +  λ·(n/N)·Σ_i (c_{i−1} − 2c_i + c_{i+1})²
//! ```
//!
//! The second term is a curvature penalty. `n/N` is the mean number of samples per
//! knot interval, so λ is dimensionless: the penalty weighs as much as λ knot
//! intervals' worth of data. Its role is only to keep the problem well-posed when
//! some knot intervals hold no data (their coefficients would be undetermined);
//! there the penalty bridges the gap with the smoothest (discrete cubic) curve.
//! The default λ = 10⁻⁶ is small enough to leave a well-sampled fit unbiased
//! (its effect is ~λ relative) while keeping R's diagonal far above rounding.
//!
//! The system is banded (each sample touches 4 consecutive coefficients) with a
//! cyclic wrap. Samples are sorted by u; each knot interval's samples are reduced
//! by a small Householder QR to a 4 × (4 + 3) triangular block, in one linear pass.
//! The interval blocks and the penalty rows are then reduced in interval order into
//! the N × N factor, where fill stays in the band and the three wrap-around columns,
//! so this step costs O(N²), independent of the number of samples.
//!
//! # Choosing N by cross-validation
//!
//! Consecutive samples (4 Hz, smoothed over tens of seconds) are strongly
//! correlated, so leaving out random samples would reward overfitting: the left-out
//! sample's neighbours carry the same noise. Folds are therefore groups of whole
//! orbits: orbit ids are ranked, and the orbit of rank r goes to fold `r mod F`
//! (default F = 5; at most one fold per distinct orbit). With fewer than two
//! distinct orbits the folds are blocks of u instead (8·F blocks of `360°/(8F)`,
//! block b in fold `b mod F`), reported as [`FoldScheme::ArgumentOfLatitudeBlocks`];
//! that asks the spline to bridge small gaps and so leans to fewer knots.
//!
//! For each candidate N (default 8, 12, 16, 24, 32, 48, 64, 96, 128), each fold is
//! predicted by the fit to the other folds; the CV RMS per angle is over all
//! held-out samples, and the score is the RMS over the three angles together
//! (`√((mse_yaw + mse_roll + mse_pitch)/3)`), one N for all three angles. The rule
//! picks the **smallest N whose score is within 0.1 % of the best score**
//! ([`SplineConfig::tolerance`]) — simpler models are preferred when the data cannot
//! tell them apart. Why not 1 %: the score is `√(σ² + e²)` with σ the irreducible
//! (noise and orbit-to-orbit) scatter and e the model error, so a tolerance τ accepts
//! model errors up to `σ·√(2τ)`: 14 % of σ at 1 %, which on 1″ noise gives up
//! 0.14″ — more than the paper's whole residual budget — while 0.1 % accepts 4.5 %
//! of σ. On the thermal test truth (σ = 1″) 1 % chose 24–32 knots with an RMS error
//! of 0.10–0.20″ against the truth, 0.1 % chooses 64 (≈ 0.05″). The final model is
//! refitted with that N on all the data (the per-interval blocks are reused).

use serde::{Deserialize, Serialize};

use super::lsq::StreamingQr;
use super::{PerAngle, ResidualStats, YawRollPitch, check_fit_input, residual_stats, wrap_deg};
use crate::domain::Error;

/// Fewest knots a spline may have (four distinct coefficients act in an interval).
pub const MIN_KNOTS: usize = 4;
/// Most knots a spline may have (≈ 0.09° spacing).
pub const MAX_KNOTS: usize = 4096;
/// Default curvature penalty λ (see the module docs).
pub const DEFAULT_PENALTY: f64 = 1e-6;
/// Default tolerance of the CV rule: the smallest N whose score is within this
/// fraction of the best score (see the module docs for why 0.1 % and not 1 %).
pub const DEFAULT_CV_TOLERANCE: f64 = 1e-3;
/// u-blocks per fold in the fallback fold scheme.
const U_BLOCKS_PER_FOLD: usize = 8;
/// Stored rows per local block (the rows that involve the coefficients); a block is
/// 4 coefficients wide plus 3 angles per series.
const LOCAL_ROWS: usize = 4;

/// How to fit a [`PeriodicSpline`] by cross-validation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SplineConfig {
    /// Knot counts to try (each in `MIN_KNOTS..=MAX_KNOTS`; order and repeats do not matter).
    pub candidates: Vec<usize>,
    /// F, the number of cross-validation folds (≥ 2).
    pub folds: usize,
    /// λ, the dimensionless curvature penalty (> 0).
    pub penalty: f64,
    /// The rule's tolerance on the CV score, as a fraction (`0 ≤ tolerance ≤ 0.5`;
    /// 0 picks the best score).
    pub tolerance: f64,
}

impl Default for SplineConfig {
    fn default() -> Self {
        Self {
            candidates: vec![8, 12, 16, 24, 32, 48, 64, 96, 128],
            folds: 5,
            penalty: DEFAULT_PENALTY,
            tolerance: DEFAULT_CV_TOLERANCE,
        }
    }
}

impl SplineConfig {
    pub fn validate(&self) -> Result<(), Error> {
        if self.candidates.is_empty() {
            return Err(Error::InvalidParameter(
                "no knot-count candidates to cross-validate".into(),
            ));
        }
        for &knots in &self.candidates {
            check_knots(knots)?;
        }
        if self.folds < 2 || self.folds > 100 {
            return Err(Error::InvalidParameter(format!(
                "cross-validation folds must be in 2..=100, got {}",
                self.folds
            )));
        }
        if !(0.0..=0.5).contains(&self.tolerance) {
            return Err(Error::InvalidParameter(format!(
                "cross-validation tolerance must be in [0, 0.5], got {}",
                self.tolerance
            )));
        }
        check_penalty(self.penalty)
    }
}

fn check_knots(knots: usize) -> Result<(), Error> {
    if !(MIN_KNOTS..=MAX_KNOTS).contains(&knots) {
        return Err(Error::InvalidParameter(format!(
            "knot count must be in {MIN_KNOTS}..={MAX_KNOTS}, got {knots}"
        )));
    }
    Ok(())
}

fn check_penalty(penalty: f64) -> Result<(), Error> {
    if !(penalty.is_finite() && penalty > 0.0) {
        return Err(Error::InvalidParameter(format!(
            "curvature penalty must be finite and > 0, got {penalty}"
        )));
    }
    Ok(())
}

/// How the cross-validation folds were formed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "scheme", rename_all = "snake_case")]
pub enum FoldScheme {
    /// Whole orbits: the orbit of rank r is in fold `r mod folds`.
    Orbits { distinct_orbits: usize },
    /// Fallback for fewer than two distinct orbits: `blocks` equal blocks of u,
    /// block b in fold `b mod folds`.
    ArgumentOfLatitudeBlocks { blocks: usize },
}

/// The cross-validation result of one knot count.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CvCandidate {
    pub knots: usize,
    /// CV RMS of the held-out residuals per angle, arcsec.
    pub rms: PerAngle<f64>,
    /// `√((yaw² + roll² + pitch²)/3)` of [`Self::rms`]: the score the rule uses.
    pub combined_rms: f64,
}

/// What [`PeriodicSpline::fit_cv`] tried and chose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CvReport {
    pub scheme: FoldScheme,
    /// Folds actually used (at most one per distinct orbit).
    pub folds: usize,
    /// In increasing order of knots.
    pub candidates: Vec<CvCandidate>,
    /// The smallest knot count whose score is within `tolerance` of the best.
    pub chosen_knots: usize,
    pub tolerance: f64,
}

/// A periodic uniform cubic B-spline LFE model; see the module docs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "StoredPeriodicSpline")]
pub struct PeriodicSpline {
    coefficients: Vec<YawRollPitch>,
    penalty: f64,
    /// Knot intervals that held no fitting sample (bridged by the penalty).
    empty_intervals: usize,
    fit_residuals: PerAngle<ResidualStats>,
}

/// The serialised fields, validated into a [`PeriodicSpline`] on load.
#[derive(Deserialize)]
struct StoredPeriodicSpline {
    coefficients: Vec<YawRollPitch>,
    penalty: f64,
    empty_intervals: usize,
    fit_residuals: PerAngle<ResidualStats>,
}

impl TryFrom<StoredPeriodicSpline> for PeriodicSpline {
    type Error = Error;

    fn try_from(stored: StoredPeriodicSpline) -> Result<Self, Error> {
        let model = PeriodicSpline {
            coefficients: stored.coefficients,
            penalty: stored.penalty,
            empty_intervals: stored.empty_intervals,
            fit_residuals: stored.fit_residuals,
        };
        model.validate()?;
        Ok(model)
    }
}

/// The four cubic B-spline weights acting at fraction `t ∈ [0, 1]` of an interval.
#[inline]
pub(crate) fn basis_weights(t: f64) -> [f64; 4] {
    let s = 1.0 - t;
    let t2 = t * t;
    let t3 = t2 * t;
    [
        s * s * s / 6.0,
        (3.0 * t3 - 6.0 * t2 + 4.0) / 6.0,
        (-3.0 * t3 + 3.0 * t2 + 3.0 * t + 1.0) / 6.0,
        t3 / 6.0,
    ]
}

/// [`basis_weights`] at four fractions, lane by lane the same operations.
#[inline]
fn basis_weights_x4(t: crate::domain::lanes::F64x4) -> [crate::domain::lanes::F64x4; 4] {
    use crate::domain::lanes::F64x4;
    let (one, three, six) = (F64x4::ONE, F64x4::splat(3.0), F64x4::splat(6.0));
    let s = one - t;
    let t2 = t * t;
    let t3 = t2 * t;
    [
        s * s * s / six,
        (three * t3 - six * t2 + F64x4::splat(4.0)) / six,
        (F64x4::splat(-3.0) * t3 + three * t2 + three * t + one) / six,
        t3 / six,
    ]
}

/// d/dt of [`basis_weights`].
fn basis_weight_slopes(t: f64) -> [f64; 4] {
    let s = 1.0 - t;
    [
        -s * s / 2.0,
        (3.0 * t * t - 4.0 * t) / 2.0,
        (-3.0 * t * t + 2.0 * t + 1.0) / 2.0,
        t * t / 2.0,
    ]
}

/// Knot interval m and fraction t of a wrapped `u ∈ [0, 360)`, for N knots.
#[inline]
pub(crate) fn locate(u: f64, knots: usize) -> (usize, f64) {
    let scaled = u * (knots as f64 / 360.0);
    let interval = (scaled as usize).min(knots - 1);
    (interval, (scaled - interval as f64).clamp(0.0, 1.0))
}

/// The coefficient indices `m−1, m, m+1, m+2` (mod N) acting in interval m.
#[inline]
pub(crate) fn acting_indices(interval: usize, knots: usize) -> [usize; 4] {
    let before = if interval == 0 {
        knots - 1
    } else {
        interval - 1
    };
    let after = if interval + 1 >= knots {
        interval + 1 - knots
    } else {
        interval + 1
    };
    let after_next = if interval + 2 >= knots {
        interval + 2 - knots
    } else {
        interval + 2
    };
    [before, interval, after, after_next]
}

/// Samples sorted by u, with their fold; `S` series of values at each u.
struct SortedSamples<const S: usize> {
    u: Vec<f64>,
    values: Vec<[[f64; 3]; S]>,
    fold: Vec<usize>,
}

impl<const S: usize> SortedSamples<S> {
    fn new(u_deg: &[f64], values: [&[YawRollPitch]; S], fold: &[usize]) -> Self {
        let mut order: Vec<usize> = (0..u_deg.len()).collect();
        order.sort_unstable_by(|&a, &b| u_deg[a].total_cmp(&u_deg[b]));
        Self {
            u: order.iter().map(|&i| u_deg[i]).collect(),
            values: order
                .iter()
                .map(|&i| values.map(|values| values[i].to_array()))
                .collect(),
            fold: order.iter().map(|&i| fold[i]).collect(),
        }
    }
}

/// Each (fold, knot interval)'s samples reduced to a 4 × (4 + 3·S) triangular block.
struct IntervalBlocks<const S: usize> {
    knots: usize,
    folds: usize,
    /// `Self::BLOCK_LEN` values per block, block `(fold · knots + interval)`, row-major.
    rows: Vec<f64>,
    samples_per_fold: Vec<usize>,
    empty_intervals: usize,
}

impl<const S: usize> IntervalBlocks<S> {
    /// A block's width: 4 coefficients, then 3 angles per series.
    const COLUMNS: usize = 4 + 3 * S;
    const BLOCK_LEN: usize = LOCAL_ROWS * Self::COLUMNS;

    fn reduce(samples: &SortedSamples<S>, folds: usize, knots: usize) -> Self {
        let mut rows = vec![0.0; folds * knots * Self::BLOCK_LEN];
        let mut samples_per_fold = vec![0; folds];
        let mut accumulators: Vec<StreamingQr> = (0..folds)
            .map(|_| StreamingQr::new(LOCAL_ROWS, 3 * S, 32))
            .collect();
        let mut empty_intervals = 0;
        let mut next = 0;
        let mut row = vec![0.0; Self::COLUMNS];
        for interval in 0..knots {
            accumulators.iter_mut().for_each(StreamingQr::clear);
            let first = next;
            while let Some(&u) = samples.u.get(next) {
                let (sample_interval, t) = locate(u, knots);
                if sample_interval != interval {
                    break;
                }
                row[..4].copy_from_slice(&basis_weights(t));
                for (columns, values) in row[4..].chunks_exact_mut(3).zip(&samples.values[next]) {
                    columns.copy_from_slice(values);
                }
                accumulators[samples.fold[next]].push_row(&row);
                next += 1;
            }
            if next == first {
                empty_intervals += 1;
                continue;
            }
            for (fold, accumulator) in accumulators.iter_mut().enumerate() {
                if accumulator.rows_seen() == 0 {
                    continue;
                }
                samples_per_fold[fold] += accumulator.rows_seen();
                accumulator.flush();
                let block = (fold * knots + interval) * Self::BLOCK_LEN;
                for r in 0..LOCAL_ROWS {
                    rows[block + r * Self::COLUMNS..block + (r + 1) * Self::COLUMNS]
                        .copy_from_slice(accumulator.factor_row(r));
                }
            }
        }
        Self {
            knots,
            folds,
            rows,
            samples_per_fold,
            empty_intervals,
        }
    }

    /// Solve the penalised least squares of every series with the blocks of the folds
    /// `use_fold` accepts; `None` for a series whose result is not finite (for all of them
    /// when the system is rank-deficient).
    fn solve(
        &self,
        penalty: f64,
        use_fold: impl Fn(usize) -> bool,
    ) -> [Option<Vec<YawRollPitch>>; S] {
        let knots = self.knots;
        let columns = Self::COLUMNS;
        let training_folds: Vec<usize> = (0..self.folds).filter(|&f| use_fold(f)).collect();
        let training_samples: usize = training_folds
            .iter()
            .map(|&f| self.samples_per_fold[f])
            .sum();
        let penalty_row_scale = (penalty * training_samples as f64 / knots as f64).sqrt();
        let mut global = StreamingQr::new(knots, 3 * S, LOCAL_ROWS * training_folds.len() + 1);
        let mut entries = vec![(0usize, 0.0f64); columns];
        for interval in 0..knots {
            let acting = acting_indices(interval, knots);
            for &fold in &training_folds {
                let block = (fold * knots + interval) * Self::BLOCK_LEN;
                for r in 0..LOCAL_ROWS {
                    let local = &self.rows[block + r * columns..block + (r + 1) * columns];
                    if local.iter().all(|&v| v == 0.0) {
                        continue;
                    }
                    for c in 0..4 {
                        entries[c] = (acting[c], local[c]);
                    }
                    for a in 0..3 * S {
                        entries[4 + a] = (knots + a, local[4 + a]);
                    }
                    global.push_sparse_row(&entries);
                }
            }
            // Curvature row for coefficient `interval`: c_{i−1} − 2c_i + c_{i+1}.
            global.push_sparse_row(&[
                (acting[0], penalty_row_scale),
                (acting[1], -2.0 * penalty_row_scale),
                (acting[2], penalty_row_scale),
            ]);
            global.flush();
        }
        if global.leading_rank(1e-15) < knots {
            return std::array::from_fn(|_| None);
        }
        let solution = global.solve_leading(knots);
        std::array::from_fn(|series| {
            let coefficients: Vec<YawRollPitch> = solution
                .chunks_exact(3 * S)
                .map(|c| YawRollPitch::from_array([0, 1, 2].map(|a| c[3 * series + a])))
                .collect();
            coefficients
                .iter()
                .all(|c| c.yaw.is_finite() && c.roll.is_finite() && c.pitch.is_finite())
                .then_some(coefficients)
        })
    }
}

/// `Σ w_k·c_{idx_k}` per angle.
#[inline]
fn combine(coefficients: &[YawRollPitch], indices: [usize; 4], weights: [f64; 4]) -> YawRollPitch {
    let mut sum = [0.0; 3];
    for (&index, weight) in indices.iter().zip(weights) {
        let c = &coefficients[index];
        sum[0] += weight * c.yaw;
        sum[1] += weight * c.roll;
        sum[2] += weight * c.pitch;
    }
    YawRollPitch::from_array(sum)
}

pub(crate) fn eval_coefficients(coefficients: &[YawRollPitch], u_deg: f64) -> YawRollPitch {
    let knots = coefficients.len();
    if knots == 0 {
        return YawRollPitch::default();
    }
    let (interval, t) = locate(wrap_deg(u_deg), knots);
    combine(
        coefficients,
        acting_indices(interval, knots),
        basis_weights(t),
    )
}

/// Fold of every sample, the scheme and the number of folds used.
pub(crate) fn assign_folds(
    u_deg: &[f64],
    orbit: &[u32],
    folds: usize,
) -> (Vec<usize>, FoldScheme, usize) {
    let mut distinct = orbit.to_vec();
    distinct.sort_unstable();
    distinct.dedup();
    if distinct.len() >= 2 {
        let used = folds.min(distinct.len());
        let fold = orbit
            .iter()
            .map(|o| distinct.binary_search(o).unwrap_or(0) % used)
            .collect();
        let scheme = FoldScheme::Orbits {
            distinct_orbits: distinct.len(),
        };
        return (fold, scheme, used);
    }
    let blocks = U_BLOCKS_PER_FOLD * folds;
    let fold = u_deg
        .iter()
        .map(|&u| (((u / 360.0 * blocks as f64) as usize).min(blocks - 1)) % folds)
        .collect();
    (fold, FoldScheme::ArgumentOfLatitudeBlocks { blocks }, folds)
}

/// One candidate N of [`PeriodicSpline::fit_cv_jointly`]: each fold predicted by the fit
/// to the others, scored per series, with the blocks the final fit reuses.
fn cross_validate<const S: usize>(
    samples: &SortedSamples<S>,
    folds: usize,
    knots: usize,
    penalty: f64,
) -> Result<([CvCandidate; S], IntervalBlocks<S>), Error> {
    let blocks = IntervalBlocks::reduce(samples, folds, knots);
    let non_empty_folds = blocks.samples_per_fold.iter().filter(|&&n| n > 0).count();
    if non_empty_folds < 2 {
        return Err(Error::InsufficientData(
            "cross-validation needs samples in at least two folds".into(),
        ));
    }
    let models: Vec<[Option<Vec<YawRollPitch>>; S]> = (0..folds)
        .map(|held_out| {
            if blocks.samples_per_fold[held_out] == 0 {
                std::array::from_fn(|_| None)
            } else {
                blocks.solve(penalty, |f| f != held_out)
            }
        })
        .collect();
    let mut squared = [[0.0; 3]; S];
    let mut count = 0usize;
    for ((&u, values), &f) in samples.u.iter().zip(&samples.values).zip(&samples.fold) {
        // `eval_coefficients` of each series' held-out model, the basis found once.
        let (interval, t) = locate(wrap_deg(u), knots);
        let (indices, weights) = (acting_indices(interval, knots), basis_weights(t));
        for ((squared, value), model) in squared.iter_mut().zip(values).zip(&models[f]) {
            let Some(model) = model else {
                return Err(Error::NonFinite("cross-validation spline fit"));
            };
            let predicted = combine(model, indices, weights).to_array();
            for a in 0..3 {
                let r = value[a] - predicted[a];
                squared[a] += r * r;
            }
        }
        count += 1;
    }
    let mut scores = Vec::with_capacity(S);
    for squared in squared {
        let rms = squared.map(|s| (s / count as f64).sqrt());
        let combined_rms = ((squared.iter().sum::<f64>()) / (3.0 * count as f64)).sqrt();
        if !combined_rms.is_finite() {
            return Err(Error::NonFinite("cross-validation residuals"));
        }
        scores.push(CvCandidate {
            knots,
            rms: PerAngle::from_array(rms),
            combined_rms,
        });
    }
    Ok((scores.try_into().expect("one score per series"), blocks))
}

impl PeriodicSpline {
    /// Fit with a given knot count N and penalty λ on all samples (`u ∈ [0, 360)`).
    ///
    /// Errors: [`Error::InvalidParameter`] (N outside `MIN_KNOTS..=MAX_KNOTS`,
    /// λ ≤ 0, lengths, u range), [`Error::NonFinite`], [`Error::InsufficientData`]
    /// (no samples).
    pub fn fit(
        u_deg: &[f64],
        values: &[YawRollPitch],
        knots: usize,
        penalty: f64,
    ) -> Result<Self, Error> {
        check_knots(knots)?;
        check_penalty(penalty)?;
        check_fit_input(u_deg, values)?;
        if u_deg.is_empty() {
            return Err(Error::InsufficientData(
                "no samples to fit a spline to".into(),
            ));
        }
        let samples = SortedSamples::new(u_deg, [values], &vec![0; u_deg.len()]);
        let blocks = IntervalBlocks::reduce(&samples, 1, knots);
        Self::from_blocks(&blocks, 0, penalty, u_deg, values)
    }

    /// Choose N among `config.candidates` by cross-validation blocked by orbit
    /// (`orbit[i]` is the orbit number of sample i), then fit on all samples.
    pub fn fit_cv(
        u_deg: &[f64],
        values: &[YawRollPitch],
        orbit: &[u32],
        config: &SplineConfig,
    ) -> Result<(Self, CvReport), Error> {
        let [fitted] = Self::fit_cv_jointly(u_deg, [values], orbit, config)?;
        Ok(fitted)
    }

    /// [`Self::fit_cv`] of `S` series sampled at the same u (the two non-reference pairs'
    /// LFE): the sort, the folds, each candidate's basis weights and reflections are shared
    /// (the series ride along as right-hand sides, which a reflection never mixes), each
    /// series chooses its own N, and each result is, to the bit, what [`Self::fit_cv`]
    /// gives that series. The candidates are independent and run on the allowed cores.
    pub fn fit_cv_jointly<const S: usize>(
        u_deg: &[f64],
        values: [&[YawRollPitch]; S],
        orbit: &[u32],
        config: &SplineConfig,
    ) -> Result<[(Self, CvReport); S], Error> {
        config.validate()?;
        for values in values {
            check_fit_input(u_deg, values)?;
        }
        if orbit.len() != u_deg.len() {
            return Err(Error::InvalidParameter(format!(
                "{} orbit numbers for {} samples",
                orbit.len(),
                u_deg.len()
            )));
        }
        if u_deg.is_empty() {
            return Err(Error::InsufficientData(
                "no samples to fit a spline to".into(),
            ));
        }
        let (fold, scheme, folds) = assign_folds(u_deg, orbit, config.folds);
        let samples = SortedSamples::new(u_deg, values, &fold);
        let mut candidates_knots = config.candidates.clone();
        candidates_knots.sort_unstable();
        candidates_knots.dedup();

        let cross_validated = crate::domain::parallel::map(candidates_knots, |knots| {
            cross_validate(&samples, folds, knots, config.penalty)
        });
        let mut candidates: [Vec<CvCandidate>; S] = std::array::from_fn(|_| Vec::new());
        let mut all_blocks = Vec::with_capacity(cross_validated.len());
        for result in cross_validated {
            let (scores, blocks) = result?;
            for (candidates, score) in candidates.iter_mut().zip(scores) {
                candidates.push(score);
            }
            all_blocks.push(blocks);
        }
        let mut fitted = Vec::with_capacity(S);
        for (series, candidates) in candidates.into_iter().enumerate() {
            let best = candidates
                .iter()
                .map(|c| c.combined_rms)
                .fold(f64::INFINITY, f64::min);
            let chosen = candidates
                .iter()
                .position(|c| c.combined_rms <= best * (1.0 + config.tolerance))
                .unwrap_or(0);
            let model = Self::from_blocks(
                &all_blocks[chosen],
                series,
                config.penalty,
                u_deg,
                values[series],
            )?;
            let report = CvReport {
                scheme,
                folds,
                chosen_knots: candidates[chosen].knots,
                candidates,
                tolerance: config.tolerance,
            };
            fitted.push((model, report));
        }
        Ok(fitted.try_into().expect("one model per series"))
    }

    /// Series `series`'s model from all of `blocks`, with its residuals over the samples.
    fn from_blocks<const S: usize>(
        blocks: &IntervalBlocks<S>,
        series: usize,
        penalty: f64,
        u_deg: &[f64],
        values: &[YawRollPitch],
    ) -> Result<Self, Error> {
        let coefficients = blocks
            .solve(penalty, |_| true)
            .into_iter()
            .nth(series)
            .flatten()
            .ok_or(Error::NonFinite(
                "spline coefficients (input magnitude too large)",
            ))?;
        let mut model = PeriodicSpline {
            coefficients,
            penalty,
            empty_intervals: blocks.empty_intervals,
            fit_residuals: PerAngle::default(),
        };
        model.fit_residuals = model.residuals(u_deg, values)?;
        Ok(model)
    }

    /// The LFE at argument of latitude `u_deg` (wrapped into `[0, 360)`), arcsec.
    /// O(1) and allocation-free; a non-finite `u_deg` gives a non-finite result.
    #[inline]
    pub fn eval(&self, u_deg: f64) -> YawRollPitch {
        eval_coefficients(&self.coefficients, u_deg)
    }

    /// [`Self::eval`] of every `u_deg` into `out`, the same values: four consecutive u in
    /// one knot interval (rows of a time series nearly always are) side by side, the
    /// weights and sums one vector per basis function and angle.
    fn eval_into(&self, u_deg: &[f64], out: &mut [YawRollPitch]) {
        use crate::domain::lanes::{F64x4, LANES};
        let knots = self.coefficients.len();
        let mut u_chunks = u_deg.chunks_exact(LANES);
        let mut out_chunks = out.chunks_exact_mut(LANES);
        for (u, out) in (&mut u_chunks).zip(&mut out_chunks) {
            let located: [(usize, f64); LANES] =
                std::array::from_fn(|l| locate(wrap_deg(u[l]), knots.max(1)));
            let interval = located[0].0;
            if knots == 0 || located.iter().any(|&(m, _)| m != interval) {
                for (out, &u) in out.iter_mut().zip(u) {
                    *out = self.eval(u);
                }
                continue;
            }
            let weights = basis_weights_x4(F64x4::new(located.map(|(_, t)| t)));
            let mut sums = [F64x4::ZERO; 3];
            for (&index, weight) in acting_indices(interval, knots).iter().zip(weights) {
                let c = self.coefficients[index].to_array();
                for (sum, c) in sums.iter_mut().zip(c) {
                    *sum += weight * F64x4::splat(c);
                }
            }
            let sums = sums.map(F64x4::to_array);
            for (l, out) in out.iter_mut().enumerate() {
                *out = YawRollPitch::from_array(sums.map(|sum| sum[l]));
            }
        }
        let rest = out_chunks.into_remainder();
        for (out, &u) in rest.iter_mut().zip(u_chunks.remainder()) {
            *out = self.eval(u);
        }
    }

    /// ds/du at `u_deg`, arcsec per degree of u (continuous: the spline is C²).
    pub fn slope(&self, u_deg: f64) -> YawRollPitch {
        let knots = self.coefficients.len();
        if knots == 0 {
            return YawRollPitch::default();
        }
        let (interval, t) = locate(wrap_deg(u_deg), knots);
        let per_t = combine(
            &self.coefficients,
            acting_indices(interval, knots),
            basis_weight_slopes(t),
        );
        let per_deg = knots as f64 / 360.0;
        YawRollPitch::from_array(per_t.to_array().map(|v| v * per_deg))
    }

    /// Residual statistics (`data − model`) per angle over the given samples.
    pub fn residuals(
        &self,
        u_deg: &[f64],
        values: &[YawRollPitch],
    ) -> Result<PerAngle<ResidualStats>, Error> {
        residual_stats(u_deg, values, |u, out| self.eval_into(u, out))
    }

    /// Residual statistics over the data the model was fitted to.
    pub fn fit_residuals(&self) -> &PerAngle<ResidualStats> {
        &self.fit_residuals
    }

    /// N, the number of knots (and of coefficients).
    pub fn knots(&self) -> usize {
        self.coefficients.len()
    }

    /// The control values `c_i`, `c_i` belonging to knot `u_i = i·360°/N`.
    pub fn coefficients(&self) -> &[YawRollPitch] {
        &self.coefficients
    }

    pub fn penalty(&self) -> f64 {
        self.penalty
    }

    /// Knot intervals that held no fitting sample.
    pub fn empty_intervals(&self) -> usize {
        self.empty_intervals
    }

    /// Check the invariants a fitted model has (used when loading a stored one).
    pub fn validate(&self) -> Result<(), Error> {
        check_knots(self.coefficients.len())?;
        check_penalty(self.penalty)?;
        if !self
            .coefficients
            .iter()
            .all(|c| c.yaw.is_finite() && c.roll.is_finite() && c.pitch.is_finite())
        {
            return Err(Error::NonFinite("spline coefficients"));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
