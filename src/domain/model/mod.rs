//! Spatial models of the attitude low-frequency error (LFE) over the argument of
//! latitude u (METHOD.md step 4, the paper's eq 8–13).
//!
//! A model maps an orbit position `u ∈ [0°, 360°)` to the three LFE angles
//! ([`YawRollPitch`], arcsec) of one non-reference attitude mode. Two families:
//!
//! * [`PiecewiseFourier`] (`fourier.rs`): the paper's model. The orbit is cut into K
//!   equal segments and each angle is a Fourier series of J harmonics in each
//!   (eq 8), fitted by linear least squares (eq 9–13) solved with a QR
//!   factorisation instead of the normal equations. The module documents the
//!   decisions the paper leaves open (constant term, ω, sparse segments).
//! * [`PeriodicSpline`] (`spline.rs`): beyond the paper, a periodic cubic B-spline
//!   continuous to the second derivative around the whole orbit, with its knot
//!   count chosen by cross-validation blocked by orbit. It has no segment edges and
//!   so no edge jumps.
//!
//! [`SpatialModel`] wraps either so a model version can be stored as tagged JSON.
//!
//! How they compare (test `comparison_on_a_thermal_truth`: orbital harmonics plus
//! a thermal lag's response to a 120° eclipse, white noise σ = 1″, 100 000 samples
//! over 15 orbits; RMS against the noise-free truth, worst angle): Fourier 20×8
//! half-range 0.061″ with edge jumps up to 0.88″ (segment ends are the least
//! constrained part of each fit); Fourier 20×8 full-period 0.36″ with jumps up to
//! 9.7″; the CV spline (64 knots) 0.055″ with no jumps.
//! Everything here is pure: no IO, no threads; errors are the core's typed
//! [`Error`].
//!
//! Input conventions shared by both fits: `u_deg[i]` and `values[i]` describe one
//! sample, `u_deg ∈ [0, 360)` (anything else is [`Error::InvalidParameter`]), every
//! number finite (else [`Error::NonFinite`]). Evaluation wraps u into `[0, 360)`.

pub mod fourier;
mod lsq;
pub mod spline;

use serde::{Deserialize, Serialize};

use super::Error;
use super::rotation::YawRollPitch;

pub use fourier::{
    FourierBasis, FourierConfig, FourierSegment, PiecewiseFourier, SegmentShape, SegmentStatus,
};
pub use spline::{CvCandidate, CvReport, FoldScheme, PeriodicSpline, SplineConfig};

/// One value for each of the three LFE angles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct PerAngle<T> {
    pub yaw: T,
    pub roll: T,
    pub pitch: T,
}

impl<T> PerAngle<T> {
    /// From values in the order yaw, roll, pitch (that of [`YawRollPitch::to_array`]).
    pub fn from_array([yaw, roll, pitch]: [T; 3]) -> Self {
        Self { yaw, roll, pitch }
    }

    /// The values in the order yaw, roll, pitch.
    pub fn to_array(self) -> [T; 3] {
        [self.yaw, self.roll, self.pitch]
    }

    pub fn map<U>(self, mut f: impl FnMut(T) -> U) -> PerAngle<U> {
        PerAngle {
            yaw: f(self.yaw),
            roll: f(self.roll),
            pitch: f(self.pitch),
        }
    }
}

/// Statistics of the residuals `data − model` of one angle, arcsec (the paper's
/// Table 3 reports mean and RMS; Table 4 max and min).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ResidualStats {
    pub mean: f64,
    /// `√(Σ r² / n)`, about zero (not the standard deviation about the mean).
    pub rms: f64,
    pub max: f64,
    pub min: f64,
}

impl ResidualStats {
    /// Statistics of a non-empty list of residuals; `None` when it is empty.
    pub fn from_residuals(residuals: &[f64]) -> Option<Self> {
        let mut accumulator = ResidualAccumulator::default();
        residuals.iter().for_each(|&r| accumulator.add(r));
        accumulator.finish()
    }
}

/// Running sums for [`ResidualStats`].
#[derive(Debug, Clone, Copy)]
struct ResidualAccumulator {
    count: usize,
    sum: f64,
    sum_of_squares: f64,
    max: f64,
    min: f64,
}

impl Default for ResidualAccumulator {
    fn default() -> Self {
        Self {
            count: 0,
            sum: 0.0,
            sum_of_squares: 0.0,
            max: f64::NEG_INFINITY,
            min: f64::INFINITY,
        }
    }
}

impl ResidualAccumulator {
    fn add(&mut self, residual: f64) {
        self.count += 1;
        self.sum += residual;
        self.sum_of_squares += residual * residual;
        self.max = self.max.max(residual);
        self.min = self.min.min(residual);
    }

    fn finish(&self) -> Option<ResidualStats> {
        if self.count == 0 {
            return None;
        }
        let n = self.count as f64;
        Some(ResidualStats {
            mean: self.sum / n,
            rms: (self.sum_of_squares / n).sqrt(),
            max: self.max,
            min: self.min,
        })
    }
}

/// Residual statistics of a model over samples (`data − model`), per angle; `model_into`
/// writes the model at each of a batch of u into its second argument.
///
/// u is wrapped into `[0, 360)`; lengths must match, inputs be finite and non-empty.
fn residual_stats(
    u_deg: &[f64],
    values: &[YawRollPitch],
    model_into: impl Fn(&[f64], &mut [YawRollPitch]),
) -> Result<PerAngle<ResidualStats>, Error> {
    let [stats] = residual_stats_jointly(u_deg, [values], |u, [out]| model_into(u, out))?;
    Ok(stats)
}

/// [`residual_stats`] of `S` models over the same u, each against its own values:
/// `model_into` writes every model at a batch of u, and each model's statistics are
/// accumulated as [`residual_stats`] accumulates them.
fn residual_stats_jointly<const S: usize>(
    u_deg: &[f64],
    values: [&[YawRollPitch]; S],
    model_into: impl Fn(&[f64], [&mut [YawRollPitch]; S]),
) -> Result<[PerAngle<ResidualStats>; S], Error> {
    // Rows evaluated per batch: the models' values stay in a buffer on the stack.
    const BATCH: usize = 64;
    for values in values {
        check_lengths(u_deg, values)?;
    }
    if u_deg.is_empty() {
        return Err(Error::InsufficientData(
            "no samples to compute residuals over".into(),
        ));
    }
    for values in values {
        check_finite(u_deg, values)?;
    }
    let mut accumulators = [[ResidualAccumulator::default(); 3]; S];
    let mut modelled = [[YawRollPitch::default(); BATCH]; S];
    for (batch, u) in u_deg.chunks(BATCH).enumerate() {
        let rows = batch * BATCH..batch * BATCH + u.len();
        model_into(u, modelled.each_mut().map(|m| &mut m[..u.len()]));
        for ((accumulators, values), modelled) in accumulators.iter_mut().zip(values).zip(&modelled)
        {
            for (value, fitted) in values[rows.clone()].iter().zip(modelled) {
                for ((accumulator, data), fitted) in accumulators
                    .iter_mut()
                    .zip(value.to_array())
                    .zip(fitted.to_array())
                {
                    accumulator.add(data - fitted);
                }
            }
        }
    }
    let mut all = Vec::with_capacity(S);
    for accumulators in accumulators {
        let [yaw, roll, pitch] = accumulators.map(|a| a.finish().unwrap_or_default());
        let stats = PerAngle { yaw, roll, pitch };
        if stats
            .to_array()
            .iter()
            .any(|s| !(s.rms.is_finite() && s.mean.is_finite()))
        {
            return Err(Error::NonFinite(
                "model residuals (input magnitude too large)",
            ));
        }
        all.push(stats);
    }
    Ok(all.try_into().expect("one set of statistics per series"))
}

fn check_lengths(u_deg: &[f64], values: &[YawRollPitch]) -> Result<(), Error> {
    if u_deg.len() != values.len() {
        return Err(Error::InvalidParameter(format!(
            "{} orbit positions but {} LFE samples",
            u_deg.len(),
            values.len()
        )));
    }
    Ok(())
}

fn check_finite(u_deg: &[f64], values: &[YawRollPitch]) -> Result<(), Error> {
    if !u_deg.iter().all(|u| u.is_finite()) {
        return Err(Error::NonFinite("argument of latitude"));
    }
    if !values
        .iter()
        .all(|v| v.yaw.is_finite() && v.roll.is_finite() && v.pitch.is_finite())
    {
        return Err(Error::NonFinite("LFE sample"));
    }
    Ok(())
}

/// The checks every fit starts with: equal lengths, finite values, `u ∈ [0, 360)`.
fn check_fit_input(u_deg: &[f64], values: &[YawRollPitch]) -> Result<(), Error> {
    check_lengths(u_deg, values)?;
    check_finite(u_deg, values)?;
    if let Some(bad) = u_deg.iter().find(|u| !(0.0..360.0).contains(*u)) {
        return Err(Error::InvalidParameter(format!(
            "argument of latitude {bad}° is outside [0, 360)"
        )));
    }
    Ok(())
}

pub(crate) use super::orbit::wrap_deg;

/// A stored spatial model of either family, serialised with a `"kind"` tag
/// (`"piecewise_fourier"` or `"periodic_spline"`) beside the model's own fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SpatialModel {
    PiecewiseFourier(PiecewiseFourier),
    PeriodicSpline(PeriodicSpline),
}

impl SpatialModel {
    /// The LFE at argument of latitude `u_deg` (wrapped into `[0, 360)`).
    pub fn eval(&self, u_deg: f64) -> YawRollPitch {
        match self {
            SpatialModel::PiecewiseFourier(model) => model.eval(u_deg),
            SpatialModel::PeriodicSpline(model) => model.eval(u_deg),
        }
    }

    /// Residual statistics (`data − model`) over the given samples.
    pub fn residuals(
        &self,
        u_deg: &[f64],
        values: &[YawRollPitch],
    ) -> Result<PerAngle<ResidualStats>, Error> {
        match self {
            SpatialModel::PiecewiseFourier(model) => model.residuals(u_deg, values),
            SpatialModel::PeriodicSpline(model) => model.residuals(u_deg, values),
        }
    }

    /// Residual statistics over the data the model was fitted to.
    pub fn fit_residuals(&self) -> &PerAngle<ResidualStats> {
        match self {
            SpatialModel::PiecewiseFourier(model) => model.fit_residuals(),
            SpatialModel::PeriodicSpline(model) => model.fit_residuals(),
        }
    }

    /// The serde tag: `"piecewise_fourier"` or `"periodic_spline"`.
    pub fn kind(&self) -> &'static str {
        match self {
            SpatialModel::PiecewiseFourier(_) => "piecewise_fourier",
            SpatialModel::PeriodicSpline(_) => "periodic_spline",
        }
    }
}

impl From<PiecewiseFourier> for SpatialModel {
    fn from(model: PiecewiseFourier) -> Self {
        SpatialModel::PiecewiseFourier(model)
    }
}

impl From<PeriodicSpline> for SpatialModel {
    fn from(model: PeriodicSpline) -> Self {
        SpatialModel::PeriodicSpline(model)
    }
}

#[cfg(test)]
pub(crate) mod test_support;

#[cfg(test)]
mod tests;
