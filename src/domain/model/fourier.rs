//! The paper's piecewise Fourier model of the LFE (eq 8–13).
//!
//! The orbit `u ∈ [0°, 360°)` is split into K equal segments of width `W = 360°/K`
//! (paper: K = 20). In segment k, with `x = u − k·W` and `θ = ω·x`, each angle is
//!
//! ```text
//! f(u) = c₀ + Σ_{j=1..J} [a_j·cos(jθ) + b_j·sin(jθ)]        (eq 8, plus c₀)
//! ```
//!
//! (paper: J = 8). The coefficients solve `Z = Φ·X + V` (eq 9) in the least-squares
//! sense, with `Φ` the design of eq 10 (one row per sample, plus a column of ones),
//! `X` the coefficients (eq 11) and `Z` the samples (eq 12). The paper writes the
//! solution as `X = (ΦᵀΦ)⁻¹ΦᵀZ` (eq 13); we compute the same minimiser with a
//! Householder QR of `[Φ | Z]`, one factorisation per segment with the three
//! angles as three right-hand sides (see `lsq.rs`), never forming `ΦᵀΦ`.
//!
//! # Decisions the paper leaves open
//!
//! * **A constant term `c₀` is included.** Eq 8 has none. Without it a segment's
//!   mean offset could only be approximated by the harmonics: in the half-range
//!   basis they have non-zero means, so the fit would trade shape for offset; in
//!   the full-period basis every harmonic has zero mean over the segment, so a
//!   segment's mean LFE — typically the largest part of it — could not be
//!   represented at all.
//! * **The basis variable is `x = u − segment start`**, so each segment's basis is
//!   the same functions and the coefficients mean the same thing in every segment.
//! * **ω = π/W by default ([`FourierBasis::HalfRange`]).** With the paper-literal
//!   reading ω = 2π/W ([`FourierBasis::FullPeriod`], kept for comparison) every
//!   basis function takes the same value at both ends of its segment, so the model
//!   does too: a trend across a segment cannot be fitted (the fit becomes a
//!   sawtooth) and the model jumps at every segment edge by about the trend's rise
//!   over the segment. On the half period `θ ∈ [0, π)` the cosines alone are a
//!   complete basis and can follow a trend, and adjoining segments meet to within
//!   the fit error. The price is that `{1, cos jθ, sin jθ}` is far from orthogonal
//!   on a half period (each of the two families alone is complete there, so the
//!   sines are nearly spanned by the cosines): the design's condition number is
//!   6·10⁵ for J = 8 and 7·10⁸ for J = 12 (√2 for the full-period basis, at any J).
//!   QR loses only ~log₁₀(cond) digits and still fits to ~10⁻¹⁰ at J = 8; the normal
//!   equations would square it (4·10¹¹). The fitted *values* are well determined,
//!   but individual coefficients are large and cancel (hundreds to thousands of
//!   arcsec for a 10″ LFE), so they are not physically interpretable one by one.
//! * **Sparse segments are flagged and handled, never NaN.** Coverage of a segment
//!   is measured by splitting it into `4J + 4` equal sub-bins and counting the
//!   occupied ones, m. The `2j + 1` coefficients of j harmonics are supported when
//!   at least two occupied sub-bins back each of them, `m ≥ 4j + 2`, so the
//!   segment uses `j = min(J, ⌊(m − 2)/4⌋)` harmonics (a fully covered segment,
//!   `m = 4J + 4`, keeps all J). Two guards can lower j further: numerical rank
//!   (a leading diagonal of R below 10⁻⁹ of the largest), and an envelope check — on
//!   every sub-bin centre and both segment ends the model must stay within the
//!   segment's data range widened by that range on each side; a fit that swings
//!   further is extrapolating wildly into a gap and loses a harmonic. Both ways the
//!   status is [`SegmentStatus::ReducedHarmonics`], down to a constant. Because the
//!   basis is ordered `1, cos θ, sin θ, cos 2θ, …`, the reduced fit is the leading
//!   block of the same QR factor: no second pass over the data.
//! * **A segment with fewer than 2 samples is bridged** ([`SegmentStatus::Interpolated`]):
//!   it becomes a straight line per angle. A run of such segments is interpolated
//!   linearly between the value of the fitted segment before it at its end and the
//!   value of the fitted segment after it at its start, wrapping around 360°. A fit
//!   with no usable segment at all is [`Error::InsufficientData`].
//!
//! # Stored layout (JSON)
//!
//! `{"config": {"segments", "harmonics", "basis"}, "segments": [..], "fit_residuals"}`;
//! segment k covers `[k·W, (k+1)·W)` and holds its `shape`, either
//! `{"shape": "fourier", "coefficients": [c₀, a₁, b₁, a₂, b₂, …]}` with each
//! coefficient a `{"yaw", "roll", "pitch"}` object in arcsec (`2j + 1` entries for the
//! j harmonics it uses), or `{"shape": "linear", "at_start", "at_end"}`.
//!
//! # Evaluation
//!
//! [`PiecewiseFourier::eval`] is allocation-free: one `sin_cos`, then the higher
//! harmonics by the angle-addition recurrence
//! `cos((j+1)θ) = cos jθ·cos θ − sin jθ·sin θ`, `sin((j+1)θ) = sin jθ·cos θ + cos jθ·sin θ`
//! (rounding grows about linearly with j, ~10⁻¹⁵·j relative; J ≤ 64).

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

use super::lsq::StreamingQr;
use super::{
    PerAngle, ResidualStats, YawRollPitch, check_fit_input, residual_stats_jointly, wrap_deg,
};
use crate::domain::{Error, lanes};

/// Largest number of harmonics per segment a fit accepts.
pub const MAX_HARMONICS: usize = 64;
/// Largest number of segments a fit accepts (0.1° segments).
pub const MAX_SEGMENTS: usize = 3600;
/// A segment with fewer samples than this is interpolated, not fitted.
pub const MIN_SEGMENT_SAMPLES: usize = 2;
/// Relative size of a diagonal of R below which a column counts as dependent.
const RANK_TOLERANCE: f64 = 1e-9;
/// Rows reduced per Householder sweep.
const QR_BLOCK_ROWS: usize = 64;

/// The fundamental angular frequency of the per-segment Fourier series.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FourierBasis {
    /// ω = π/W: the fundamental spans half a period over the segment, so the series
    /// can follow a trend across it (the default; see the module docs).
    #[default]
    HalfRange,
    /// ω = 2π/W, the paper-literal reading: every basis function is periodic over
    /// the segment, so the model repeats its value at both ends and jumps at edges.
    FullPeriod,
}

impl FourierBasis {
    /// ω in radians per degree of u, for segments `width_deg` wide.
    pub fn omega_rad_per_deg(self, width_deg: f64) -> f64 {
        match self {
            FourierBasis::HalfRange => PI / width_deg,
            FourierBasis::FullPeriod => 2.0 * PI / width_deg,
        }
    }
}

/// How to fit a [`PiecewiseFourier`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct FourierConfig {
    /// K, the number of equal segments of `[0°, 360°)` (paper: 20).
    pub segments: usize,
    /// J, the harmonics per segment (paper: 8); a segment uses `2J + 1` coefficients.
    pub harmonics: usize,
    pub basis: FourierBasis,
}

impl Default for FourierConfig {
    fn default() -> Self {
        Self {
            segments: 20,
            harmonics: 8,
            basis: FourierBasis::HalfRange,
        }
    }
}

impl FourierConfig {
    /// `1 ≤ segments ≤` [`MAX_SEGMENTS`] and `harmonics ≤` [`MAX_HARMONICS`].
    pub fn validate(&self) -> Result<(), Error> {
        if self.segments == 0 || self.segments > MAX_SEGMENTS {
            return Err(Error::InvalidParameter(format!(
                "segments must be in 1..={MAX_SEGMENTS}, got {}",
                self.segments
            )));
        }
        if self.harmonics > MAX_HARMONICS {
            return Err(Error::InvalidParameter(format!(
                "harmonics must be at most {MAX_HARMONICS}, got {}",
                self.harmonics
            )));
        }
        Ok(())
    }

    /// W = 360°/K.
    pub fn segment_width_deg(&self) -> f64 {
        360.0 / self.segments as f64
    }

    /// Sub-bins per segment used to measure coverage: `4J + 4`.
    pub fn coverage_sub_bins(&self) -> usize {
        4 * self.harmonics + 4
    }
}

/// How a segment's function was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SegmentStatus {
    /// Fitted with the configured J harmonics.
    Fitted,
    /// Fitted with fewer harmonics (the number given) because coverage, rank or
    /// the extrapolation guard could not support J.
    ReducedHarmonics(usize),
    /// Too few samples: bridged linearly between the neighbouring segments.
    Interpolated,
}

/// The function of one segment, over `x = u − start ∈ [0, W)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "shape", rename_all = "snake_case")]
pub enum SegmentShape {
    /// `coefficients = [c₀, a₁, b₁, …, a_j, b_j]` (arcsec) of eq 8 plus a constant:
    /// `f(x) = c₀ + Σ a_j·cos(jωx) + b_j·sin(jωx)`.
    Fourier { coefficients: Vec<YawRollPitch> },
    /// `f(x) = at_start + (at_end − at_start)·x/W`.
    Linear {
        at_start: YawRollPitch,
        at_end: YawRollPitch,
    },
}

/// One segment `[start_deg, start_deg + W)` of a [`PiecewiseFourier`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FourierSegment {
    pub start_deg: f64,
    /// Fitting samples that fell in the segment.
    pub samples: usize,
    /// Occupied coverage sub-bins, out of [`FourierConfig::coverage_sub_bins`].
    pub occupied_sub_bins: usize,
    pub status: SegmentStatus,
    pub shape: SegmentShape,
}

impl FourierSegment {
    /// Harmonics the segment uses (0 for a constant or a bridged segment).
    pub fn harmonics(&self) -> usize {
        match &self.shape {
            SegmentShape::Fourier { coefficients } => coefficients.len().saturating_sub(1) / 2,
            SegmentShape::Linear { .. } => 0,
        }
    }

    /// The segment's function at offset `x_deg` from its start.
    fn eval_at_offset(&self, x_deg: f64, width_deg: f64, omega_rad_per_deg: f64) -> YawRollPitch {
        match &self.shape {
            SegmentShape::Fourier { coefficients } => {
                fourier_sum(coefficients, omega_rad_per_deg * x_deg)
            }
            SegmentShape::Linear { at_start, at_end } => {
                let fraction = x_deg / width_deg;
                YawRollPitch {
                    yaw: at_start.yaw + (at_end.yaw - at_start.yaw) * fraction,
                    roll: at_start.roll + (at_end.roll - at_start.roll) * fraction,
                    pitch: at_start.pitch + (at_end.pitch - at_start.pitch) * fraction,
                }
            }
        }
    }
}

/// `c₀ + Σ a_j·cos(jθ) + b_j·sin(jθ)` with one `sin_cos` and the angle-addition
/// recurrence.
#[inline]
fn fourier_sum(coefficients: &[YawRollPitch], theta: f64) -> YawRollPitch {
    let [sum] = fourier_sums(coefficients, [theta]);
    sum
}

/// [`fourier_sum`] at up to four angles side by side: lane by lane the same operations,
/// so the same bits, with the harmonics' recurrence and sums one vector per angle.
#[inline]
fn fourier_sums<const N: usize>(
    coefficients: &[YawRollPitch],
    theta: [f64; N],
) -> [YawRollPitch; N] {
    let [sums] = fourier_sums_jointly([coefficients], theta);
    sums
}

/// [`fourier_sums`] of `S` series of coefficients at the same angles: the sine, cosine
/// and recurrence once for all, each series' sums as [`fourier_sums`] forms them.
#[inline]
fn fourier_sums_jointly<const N: usize, const S: usize>(
    coefficients: [&[YawRollPitch]; S],
    theta: [f64; N],
) -> [[YawRollPitch; N]; S] {
    use lanes::F64x4;
    let mut sums = coefficients.map(|c| {
        c.first()
            .map(|constant| constant.to_array().map(F64x4::splat))
    });
    let harmonics = coefficients
        .iter()
        .map(|c| c.len().saturating_sub(1) / 2)
        .max()
        .unwrap_or(0);
    let (sin_1, cos_1) = sin_cos_lanes(theta);
    let (mut sin_j, mut cos_j) = (sin_1, cos_1);
    for j in 0..harmonics {
        for (sums, coefficients) in sums.iter_mut().zip(coefficients) {
            let (Some(sums), Some([a, b])) = (sums, coefficients.get(1 + 2 * j..3 + 2 * j)) else {
                continue;
            };
            let (a, b) = (a.to_array(), b.to_array());
            for (angle, sum) in sums.iter_mut().enumerate() {
                *sum += F64x4::splat(a[angle]) * cos_j + F64x4::splat(b[angle]) * sin_j;
            }
        }
        (cos_j, sin_j) = (cos_j * cos_1 - sin_j * sin_1, sin_j * cos_1 + cos_j * sin_1);
    }
    sums.map(|sums| {
        let Some(sums) = sums else {
            return [YawRollPitch::default(); N];
        };
        let sums = sums.map(F64x4::to_array);
        std::array::from_fn(|l| YawRollPitch::from_array(sums.map(|sum| sum[l])))
    })
}

/// `(sin θ, cos θ)` of up to four angles (the unused lanes 0) by one vector polynomial
/// (`wide`'s, after Agner Fog's vector class library; within half an ulp of 1 of libm's, see
/// the tests): the fit and the model use this one function, so what is fitted is what is
/// evaluated.
#[inline]
fn sin_cos_lanes<const N: usize>(theta: [f64; N]) -> (lanes::F64x4, lanes::F64x4) {
    const { assert!(N <= lanes::LANES, "at most one vector of angles") };
    let mut lanes = [0.0; lanes::LANES];
    lanes[..N].copy_from_slice(&theta);
    lanes::F64x4::new(lanes).sin_cos()
}

/// Fill `row[..2J+1]` with the design row of eq 10 (plus the constant):
/// `[1, cos θ, sin θ, cos 2θ, sin 2θ, …]`, by the same recurrence as [`fourier_sum`].
fn fill_design_row(row: &mut [f64], theta: f64, harmonics: usize) {
    row[0] = 1.0;
    let (sin_1, cos_1) = sin_cos_lanes([theta]);
    let (sin_1, cos_1) = (sin_1.to_array()[0], cos_1.to_array()[0]);
    let (mut sin_j, mut cos_j) = (sin_1, cos_1);
    for j in 1..=harmonics {
        row[2 * j - 1] = cos_j;
        row[2 * j] = sin_j;
        (cos_j, sin_j) = (cos_j * cos_1 - sin_j * sin_1, sin_j * cos_1 + cos_j * sin_1);
    }
}

/// The paper's piecewise Fourier LFE model (eq 8–13); see the module docs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "StoredPiecewiseFourier")]
pub struct PiecewiseFourier {
    config: FourierConfig,
    segments: Vec<FourierSegment>,
    fit_residuals: PerAngle<ResidualStats>,
}

/// The serialised fields, validated into a [`PiecewiseFourier`] on load.
#[derive(Deserialize)]
struct StoredPiecewiseFourier {
    config: FourierConfig,
    segments: Vec<FourierSegment>,
    fit_residuals: PerAngle<ResidualStats>,
}

impl TryFrom<StoredPiecewiseFourier> for PiecewiseFourier {
    type Error = Error;

    fn try_from(stored: StoredPiecewiseFourier) -> Result<Self, Error> {
        let model = PiecewiseFourier {
            config: stored.config,
            segments: stored.segments,
            fit_residuals: stored.fit_residuals,
        };
        model.validate()?;
        Ok(model)
    }
}

/// Per-segment data summary gathered in the fitting pass.
struct SegmentData {
    samples: usize,
    occupied_sub_bins: usize,
    lowest: [f64; 3],
    highest: [f64; 3],
}

impl PiecewiseFourier {
    /// Fit the model to samples `(u_deg[i], values[i])`, `u ∈ [0, 360)`, arcsec.
    ///
    /// Errors: [`Error::InvalidParameter`] for a bad config, mismatched lengths or
    /// u outside `[0, 360)`; [`Error::NonFinite`] for a non-finite input (or inputs
    /// so large the fit overflows); [`Error::InsufficientData`] when no segment has
    /// [`MIN_SEGMENT_SAMPLES`] samples.
    pub fn fit(
        u_deg: &[f64],
        values: &[YawRollPitch],
        config: &FourierConfig,
    ) -> Result<Self, Error> {
        let [model] = Self::fit_jointly(u_deg, [values], config)?;
        Ok(model)
    }

    /// [`Self::fit`] of `S` series sampled at the same u (the two non-reference pairs' LFE)
    /// in one pass: the design rows and their reflections are shared, the series ride along
    /// as right-hand sides, and each model is, to the bit, the one [`Self::fit`] gives it
    /// (a reflection never mixes right-hand sides).
    pub fn fit_jointly<const S: usize>(
        u_deg: &[f64],
        values: [&[YawRollPitch]; S],
        config: &FourierConfig,
    ) -> Result<[Self; S], Error> {
        config.validate()?;
        for values in values {
            check_fit_input(u_deg, values)?;
        }
        let segment_count = config.segments;
        let width = config.segment_width_deg();
        let omega = config.basis.omega_rad_per_deg(width);
        let harmonics = config.harmonics;
        let unknowns = 2 * harmonics + 1;
        let sub_bins = config.coverage_sub_bins();
        let segment_of = |u: f64| ((u / width) as usize).min(segment_count - 1);

        // Counting sort of the sample indices by segment: one segment at a time
        // then needs a single QR accumulator and touches its samples contiguously.
        let mut segment_starts = vec![0usize; segment_count + 1];
        for &u in u_deg {
            segment_starts[segment_of(u) + 1] += 1;
        }
        for k in 0..segment_count {
            segment_starts[k + 1] += segment_starts[k];
        }
        let mut next_slot = segment_starts.clone();
        let mut order = vec![0usize; u_deg.len()];
        for (i, &u) in u_deg.iter().enumerate() {
            let k = segment_of(u);
            order[next_slot[k]] = i;
            next_slot[k] += 1;
        }

        let mut qr = StreamingQr::new(unknowns, 3 * S, QR_BLOCK_ROWS);
        let mut row = vec![0.0; unknowns + 3 * S];
        let mut occupied = vec![false; sub_bins];
        let mut fitted: [Vec<Option<FourierSegment>>; S] =
            std::array::from_fn(|_| Vec::with_capacity(segment_count));
        let mut summaries: [Vec<SegmentData>; S] =
            std::array::from_fn(|_| Vec::with_capacity(segment_count));
        for k in 0..segment_count {
            let start = k as f64 * width;
            let members = &order[segment_starts[k]..segment_starts[k + 1]];
            qr.clear();
            occupied.fill(false);
            let mut lowest = [[f64::INFINITY; 3]; S];
            let mut highest = [[f64::NEG_INFINITY; 3]; S];
            for &i in members {
                let x = u_deg[i] - start;
                let sub_bin = ((x / width * sub_bins as f64).max(0.0) as usize).min(sub_bins - 1);
                occupied[sub_bin] = true;
                fill_design_row(&mut row, omega * x, harmonics);
                for (series, values) in values.iter().enumerate() {
                    let value = values[i].to_array();
                    row[unknowns + 3 * series..unknowns + 3 * series + 3].copy_from_slice(&value);
                    for angle in 0..3 {
                        lowest[series][angle] = lowest[series][angle].min(value[angle]);
                        highest[series][angle] = highest[series][angle].max(value[angle]);
                    }
                }
                qr.push_row(&row);
            }
            qr.flush();
            for series in 0..S {
                let data = SegmentData {
                    samples: members.len(),
                    occupied_sub_bins: occupied.iter().filter(|&&o| o).count(),
                    lowest: lowest[series],
                    highest: highest[series],
                };
                fitted[series].push(if data.samples >= MIN_SEGMENT_SAMPLES {
                    Some(fit_segment(&qr, series, &data, start, width, omega, config))
                } else {
                    None
                });
                summaries[series].push(data);
            }
        }

        let mut models = Vec::with_capacity(S);
        for (fitted, summaries) in fitted.into_iter().zip(&summaries) {
            let model = PiecewiseFourier {
                config: *config,
                segments: bridge_empty_segments(fitted, summaries, width, omega)?,
                fit_residuals: PerAngle::default(),
            };
            if !model.coefficients_are_finite() {
                return Err(Error::NonFinite(
                    "Fourier coefficients (input magnitude too large)",
                ));
            }
            models.push(model);
        }
        let mut models: [Self; S] = models.try_into().expect("one model per series");
        let residuals = Self::residuals_jointly(&models.each_ref(), u_deg, values)?;
        for (model, residuals) in models.iter_mut().zip(residuals) {
            model.fit_residuals = residuals;
        }
        Ok(models)
    }

    /// The LFE at argument of latitude `u_deg` (wrapped into `[0, 360)`), arcsec.
    /// Allocation-free; a non-finite `u_deg` gives a non-finite result.
    #[inline]
    pub fn eval(&self, u_deg: f64) -> YawRollPitch {
        let u = wrap_deg(u_deg);
        let count = self.segments.len();
        if count == 0 {
            return YawRollPitch::default();
        }
        let width = 360.0 / count as f64;
        let index = ((u / width) as usize).min(count - 1);
        let x = u - index as f64 * width;
        self.segments[index].eval_at_offset(x, width, self.config.basis.omega_rad_per_deg(width))
    }

    /// [`Self::eval`] of every `u_deg` into each model's `out`, the same values: four
    /// consecutive u in one Fourier segment (rows of a time series nearly always are) are
    /// summed side by side by [`fourier_sums_jointly`], for all models at once when they
    /// share their segments and basis.
    fn eval_into_jointly<const S: usize>(
        models: &[&Self; S],
        u_deg: &[f64],
        mut out: [&mut [YawRollPitch]; S],
    ) {
        const LANES: usize = 4;
        let Some(first) = models.first() else {
            return;
        };
        let count = first.segments.len();
        if models
            .iter()
            .any(|m| m.segments.len() != count || m.config.basis != first.config.basis)
        {
            for (model, out) in models.iter().zip(out) {
                Self::eval_into_jointly(&[*model], u_deg, [out]);
            }
            return;
        }
        let width = 360.0 / count as f64;
        let omega = first.config.basis.omega_rad_per_deg(width);
        for (chunk, u) in u_deg.chunks(LANES).enumerate() {
            let rows = chunk * LANES..chunk * LANES + u.len();
            let scalar = |out: &mut [&mut [YawRollPitch]; S], series: usize| {
                for (row, &u) in rows.clone().zip(u) {
                    out[series][row] = models[series].eval(u);
                }
            };
            let Ok(u) = <[f64; LANES]>::try_from(u) else {
                (0..S).for_each(|series| scalar(&mut out, series));
                continue;
            };
            let u = u.map(wrap_deg);
            let index = u.map(|u| ((u / width) as usize).min(count.saturating_sub(1)));
            let coefficients = models.map(|model| match model.segments.get(index[0]) {
                Some(FourierSegment {
                    shape: SegmentShape::Fourier { coefficients },
                    ..
                }) if index.iter().all(|&k| k == index[0]) => Some(coefficients.as_slice()),
                _ => None,
            });
            let theta = u.map(|u| omega * (u - index[0] as f64 * width));
            if let Some(coefficients) = coefficients.iter().copied().collect::<Option<Vec<_>>>() {
                let coefficients: [&[YawRollPitch]; S] =
                    coefficients.try_into().expect("one list per series");
                for (out, sums) in out
                    .iter_mut()
                    .zip(fourier_sums_jointly(coefficients, theta))
                {
                    out[rows.clone()].copy_from_slice(&sums);
                }
                continue;
            }
            for (series, coefficients) in coefficients.iter().enumerate() {
                match coefficients {
                    Some(coefficients) => out[series][rows.clone()]
                        .copy_from_slice(&fourier_sums(coefficients, theta)),
                    None => scalar(&mut out, series),
                }
            }
        }
    }

    /// Residual statistics (`data − model`) per angle over the given samples (the
    /// paper's Table 3 quantities). u is wrapped; inputs must be finite and non-empty.
    pub fn residuals(
        &self,
        u_deg: &[f64],
        values: &[YawRollPitch],
    ) -> Result<PerAngle<ResidualStats>, Error> {
        let [stats] = Self::residuals_jointly(&[self], u_deg, [values])?;
        Ok(stats)
    }

    /// [`Self::residuals`] of `S` models over the same u, each against its own values, in
    /// one pass (the basis once for all; each model's statistics to the bit its own pass's).
    pub fn residuals_jointly<const S: usize>(
        models: &[&Self; S],
        u_deg: &[f64],
        values: [&[YawRollPitch]; S],
    ) -> Result<[PerAngle<ResidualStats>; S], Error> {
        residual_stats_jointly(u_deg, values, |u, out| {
            Self::eval_into_jointly(models, u, out)
        })
    }

    /// Residual statistics over the data the model was fitted to.
    pub fn fit_residuals(&self) -> &PerAngle<ResidualStats> {
        &self.fit_residuals
    }

    pub fn config(&self) -> &FourierConfig {
        &self.config
    }

    /// The K segments in order of u, with their status.
    pub fn segments(&self) -> &[FourierSegment] {
        &self.segments
    }

    pub fn segment_width_deg(&self) -> f64 {
        360.0 / self.segments.len() as f64
    }

    /// The largest discontinuity at any segment boundary (including 360°→0°), per
    /// angle, arcsec: `|f_{k−1}(end) − f_k(start)|`.
    pub fn max_edge_jump(&self) -> YawRollPitch {
        let count = self.segments.len();
        let width = self.segment_width_deg();
        let omega = self.config.basis.omega_rad_per_deg(width);
        let mut jump = [0.0f64; 3];
        for k in 0..count {
            let before = self.segments[(k + count - 1) % count]
                .eval_at_offset(width, width, omega)
                .to_array();
            let after = self.segments[k]
                .eval_at_offset(0.0, width, omega)
                .to_array();
            for angle in 0..3 {
                jump[angle] = jump[angle].max((before[angle] - after[angle]).abs());
            }
        }
        YawRollPitch::from_array(jump)
    }

    /// Check the invariants a fitted model has (used when loading a stored one).
    pub fn validate(&self) -> Result<(), Error> {
        self.config.validate()?;
        if self.segments.len() != self.config.segments {
            return Err(Error::InvalidParameter(format!(
                "model has {} segments but its config says {}",
                self.segments.len(),
                self.config.segments
            )));
        }
        for (k, segment) in self.segments.iter().enumerate() {
            let consistent = match (&segment.status, &segment.shape) {
                (SegmentStatus::Interpolated, SegmentShape::Linear { .. }) => true,
                (SegmentStatus::Fitted, SegmentShape::Fourier { coefficients }) => {
                    coefficients.len() == 2 * self.config.harmonics + 1
                }
                (SegmentStatus::ReducedHarmonics(j), SegmentShape::Fourier { coefficients }) => {
                    *j < self.config.harmonics && coefficients.len() == 2 * j + 1
                }
                _ => false,
            };
            if !consistent {
                return Err(Error::InvalidParameter(format!(
                    "segment {k}: status {:?} does not match its coefficients",
                    segment.status
                )));
            }
        }
        if !self.coefficients_are_finite() {
            return Err(Error::NonFinite("Fourier model coefficients"));
        }
        Ok(())
    }

    fn coefficients_are_finite(&self) -> bool {
        let finite =
            |v: &YawRollPitch| v.yaw.is_finite() && v.roll.is_finite() && v.pitch.is_finite();
        self.segments.iter().all(|segment| match &segment.shape {
            SegmentShape::Fourier { coefficients } => coefficients.iter().all(finite),
            SegmentShape::Linear { at_start, at_end } => finite(at_start) && finite(at_end),
        })
    }
}

/// Choose the harmonics a segment supports and solve for them (module docs:
/// coverage rule, rank guard, extrapolation guard).
fn fit_segment(
    qr: &StreamingQr,
    series: usize,
    data: &SegmentData,
    start: f64,
    width: f64,
    omega: f64,
    config: &FourierConfig,
) -> FourierSegment {
    let by_coverage = (data.occupied_sub_bins.saturating_sub(2) / 4).min(config.harmonics);
    let by_rank = qr.leading_rank(RANK_TOLERANCE).saturating_sub(1) / 2;
    let mut harmonics = by_coverage.min(by_rank);
    let sub_bins = config.coverage_sub_bins();
    loop {
        let solution = qr.solve_leading(2 * harmonics + 1);
        let right_hand_sides = solution.len() / (2 * harmonics + 1);
        let coefficients: Vec<YawRollPitch> = solution
            .chunks_exact(right_hand_sides)
            .map(|c| {
                YawRollPitch::from_array([c[3 * series], c[3 * series + 1], c[3 * series + 2]])
            })
            .collect();
        let within_envelope = || {
            let probes = (0..sub_bins)
                .map(|b| (b as f64 + 0.5) * width / sub_bins as f64)
                .chain([0.0, width]);
            probes.into_iter().all(|x| {
                let value = fourier_sum(&coefficients, omega * x).to_array();
                (0..3).all(|angle| {
                    let (low, high) = (data.lowest[angle], data.highest[angle]);
                    let margin = (high - low) + 1e-6 + 1e-9 * low.abs().max(high.abs());
                    value[angle] >= low - margin && value[angle] <= high + margin
                })
            })
        };
        if harmonics == 0 || within_envelope() {
            let status = if harmonics == config.harmonics {
                SegmentStatus::Fitted
            } else {
                SegmentStatus::ReducedHarmonics(harmonics)
            };
            return FourierSegment {
                start_deg: start,
                samples: data.samples,
                occupied_sub_bins: data.occupied_sub_bins,
                status,
                shape: SegmentShape::Fourier { coefficients },
            };
        }
        harmonics -= 1;
    }
}

/// Replace every unfitted segment by a line between its fitted neighbours' edge
/// values (wrapping around 360°).
fn bridge_empty_segments(
    fitted: Vec<Option<FourierSegment>>,
    summaries: &[SegmentData],
    width: f64,
    omega: f64,
) -> Result<Vec<FourierSegment>, Error> {
    let count = fitted.len();
    let fitted_indices: Vec<usize> = (0..count).filter(|&k| fitted[k].is_some()).collect();
    if fitted_indices.is_empty() {
        return Err(Error::InsufficientData(format!(
            "no orbit segment has at least {MIN_SEGMENT_SAMPLES} samples"
        )));
    }
    let value_at = |k: usize, x: f64| {
        fitted[k]
            .as_ref()
            .map(|segment| segment.eval_at_offset(x, width, omega).to_array())
            .unwrap_or_default()
    };
    let mut bridges = Vec::new();
    for (position, &before) in fitted_indices.iter().enumerate() {
        let after = fitted_indices[(position + 1) % fitted_indices.len()];
        // Segments strictly between `before` and `after`, cyclically.
        let steps = (after + count - before - 1) % count + 1;
        let gap = steps - 1;
        if gap == 0 {
            continue;
        }
        let left = value_at(before, width);
        let right = value_at(after, 0.0);
        let at = |fraction: f64| {
            YawRollPitch::from_array(std::array::from_fn(|a| {
                left[a] + (right[a] - left[a]) * fraction
            }))
        };
        for offset in 1..=gap {
            let k = (before + offset) % count;
            bridges.push((
                k,
                SegmentShape::Linear {
                    at_start: at((offset - 1) as f64 / gap as f64),
                    at_end: at(offset as f64 / gap as f64),
                },
            ));
        }
    }
    let mut segments: Vec<Option<FourierSegment>> = fitted;
    for (k, shape) in bridges {
        segments[k] = Some(FourierSegment {
            start_deg: k as f64 * width,
            samples: summaries[k].samples,
            occupied_sub_bins: summaries[k].occupied_sub_bins,
            status: SegmentStatus::Interpolated,
            shape,
        });
    }
    Ok(segments.into_iter().flatten().collect())
}

#[cfg(test)]
mod tests;
