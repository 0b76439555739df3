//! Beyond the paper: the absolute correction `R_ABS(u)` of every mode from ground control
//! points (METHOD "Beyond the paper", CONTRACT "Ground control points and the absolute
//! correction").
//!
//! # Observation
//!
//! A control point is a pixel (line time t, sample s) of an image taken in some mode and
//! the ground position P it should have. Its line geometry carries the *relatively
//! compensated* attitude of its own mode (eq 14), so every mode is already in the
//! reference mode's frame and one correction serves them all. In the body frame the
//! camera's predicted line of sight is `l = R_body_from_camera·[(s − c)·pitch, 0, f]`
//! (unit); the direction in which the camera would see P is `n` (light time and
//! aberration as [`geolocation::apparent_direction_j2000`] has them), so after the
//! correction `R_j2000_from_body · R_ABS(u)` the pixel's error is `R_ABS·l − n`. With
//! `R_ABS ≈ I + [θ]×` (θ = (roll, pitch, yaw), arcsec-sized, so the second-order error is
//! 10⁻¹⁰ rad) and the unit vectors `a` (the sample axis, to the right of the track, made
//! perpendicular to l) and `c = a × l` (forward), the error is, to first order,
//!
//! ```text
//! x = a·(R_ABS·l − n) = −c·θ − a·n        (across track, positive to the right)
//! y = c·(R_ABS·l − n) =  a·θ − c·n        (along track, positive forward)
//! ```
//!
//! linear in θ: roll moves a point across track, pitch along track, yaw along track in
//! proportion to the point's distance from the image centre (`a` tilts with the sample).
//!
//! # Model
//!
//! Each of θ's axes is a periodic cubic B-spline in u with N uniform knots (the basis of
//! [`crate::domain::model::spline`]). Points of one image share the reference imagery's
//! own offset, so each image g has a random effect (α_g across, β_g along, `~ N(0, τ²)`):
//! `x_i = −c·θ(u_i) + α_g − a·n`, likewise y. The fit minimises
//!
//! ```text
//! Σ_i w_i·(x_i² + y_i²)/σ_i²  +  Σ_g (α_g² + β_g²)/τ²  +  (W/N)·Σ_axes λ_axis·Σ_j (c_{j−1} − 2c_j + c_{j+1})²
//! ```
//!
//! (σ_i the point's `sigma_m` as an angle at its range, W the sum of the data weights): the
//! penalty makes the correction as smooth as the data supports (cross-validated, below)
//! and bridges the knots no point reaches. The
//! image effects are eliminated per image (a Schur complement: each image's 2×2 block is
//! diagonal), so a solve costs O(points + images·N²) plus one (3N)² Cholesky. τ is
//! estimated from the data by EM (`τ² = mean over images of α̂² + var α̂`), so the weight
//! an image's mean carries follows how much the reference imagery really scatters.
//!
//! # Robustness
//!
//! Iteratively reweighted: with `q_i` the point's residual (inside its image, i.e. with
//! the image's offset removed) over its σ, and ŝ the robust scale (the median of q over
//! `√(2 ln 2)`, the median of a 2-D Gaussian's radius; never below 0.1), Huber weights
//! `min(1, k·ŝ/q)` (k = 2), and from the third pass on, points with `q > 4·ŝ` are left out (weight 0) and
//! flagged as outliers. A 2-D Gaussian radius passes 4σ with probability e⁻⁸ ≈ 3·10⁻⁴.
//!
//! The weights are `w_i = r_i/(ŝ·σ_i)²` with `r_i` the robust weight: the points' noise is
//! what their residuals show, not only what they claim, so that its balance against τ (and
//! the covariance below) is the data's own.
//!
//! # Smoothness by cross-validation
//!
//! λ is not a constant of one simulator: how smooth `R_ABS` may be assumed depends on how
//! the points fall (a chip library samples the same few arcs of u every day; a jittered
//! plan spreads images over the band) and on how much the reference imagery scatters.
//! After the reweighting has settled, each candidate λ ([`AbsoluteConfig::penalty_candidates`])
//! is scored by leave-images-out cross-validation: the images go to F folds (image g to
//! fold g mod F), each fold is predicted by the fit to the others, and a held-out point's
//! residual keeps its image's offset (unknown to a fit that never saw the image), so the
//! score is what a new image would see. The score is the robust-weighted RMS radius of
//! the held-out residuals in pixels, and the rule takes the best ([`CV_TOLERANCE`] says why
//! not a tolerance). The axes are seen differently (roll across track, pitch along it, yaw
//! only through the swath's edges) and vary differently over the orbit, so one λ for all
//! axes is chosen first, then each axis' own λ with the others held, twice over. The
//! folds' normal equations are summed once, so each candidate costs F small solves.
//!
//! # Coverage from the fit's own uncertainty
//!
//! The covariance of the control values is `H⁻¹`, H the penalised normal matrix with the
//! image effects eliminated (so their uncertainty is in it); read as a Bayesian posterior
//! with the penalty as a smoothness prior (Wahba 1983), `σ_k(u)² = bᵀ·C_k·b` over the four
//! acting knots' block of axis k. Far from points that σ grows; between points on both
//! sides it stays small as long as the smoothness the data chose can bridge the gap. The
//! λ the cross-validation chose is the best guess of the smoothness, not a certainty: where
//! its score is flat (one image a pass) it may pick a strong prior that would make σ small
//! far from any point. So σ is taken under the weakest smoothness the held-out data cannot
//! tell from the chosen one: per axis the smallest λ of the grid whose score differs from
//! the chosen one's by less than one standard error (from the scatter of the per-image
//! differences, the one-standard-error rule turned towards caution). The correction is
//! served where every axis' σ, as a line-of-sight angle, is within the service's limit:
//! roll and pitch as they are, yaw times the sine of the camera's half field of view (yaw
//! turns a pixel at the swath's edge by that share of itself; at the centre, not at all). A covered u must also lie within one knot interval of an
//! inlier point: farther, every control value acting there rests on the smoothness prior
//! alone, at distances the cross-validation (whose held-out images sit among the others)
//! never tested, so σ would be a statement about the prior, not the data; the ascending
//! pass is never served from descending-pass points, however smooth their fit. Arcs must
//! also hold `min_arc_points` inlier points.

use nalgebra::{DMatrix, DVector, Rotation3, Vector3};

use super::geolocation::{self, Camera, Geodetic, LightModel, LineGeometry, ecef_from_geodetic};
use super::model::spline::{acting_indices, basis_weights, eval_coefficients, locate};
use super::model::{PerAngle, wrap_deg};
use super::rotation::ARCSEC;
use super::{Error, YawRollPitch};

/// The median of the radius of a 2-D standard Gaussian, `√(2 ln 2)`.
const RAYLEIGH_MEDIAN: f64 = 1.177_410_022_515_474_7;
/// The robust scale never drops below this share of the points' own σ: points far better
/// than they claim (exact simulated ones) must not turn each other into outliers.
const MIN_ROBUST_SCALE: f64 = 0.1;
/// Passes of reweighting before outliers are left out.
const PASSES_BEFORE_REJECTION: usize = 2;

/// How to fit an absolute correction.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AbsoluteConfig {
    /// N, uniform knots of each axis' periodic spline over u (4..=360).
    pub knots: usize,
    /// λ, the dimensionless curvature penalty (> 0) the reweighting starts from, and the
    /// one used when `penalty_candidates` is empty.
    pub penalty: f64,
    /// λ values leave-images-out cross-validation chooses from (each > 0).
    pub penalty_candidates: Vec<f64>,
    /// F, the cross-validation's folds of images (≥ 2).
    pub cv_folds: usize,
    /// Huber's k, in robust sigmas.
    pub huber_k: f64,
    /// Points whose residual passes this many robust sigmas are outliers (> huber_k).
    pub outlier_sigmas: f64,
    /// Reweighting passes at most.
    pub iterations: usize,
    /// The reference imagery's per-image offset σ (m) the EM estimate starts from.
    pub image_offset_sigma_m: f64,
    /// No longer used: coverage comes from the fit's own σ (`[absolute] max_sigma_arcsec`).
    /// Accepted so that an older configuration still loads; the service warns.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub coverage_gap_deg: Option<f64>,
    /// A covered arc holds at least this many inlier points; a fit needs at least this
    /// many points (and 10).
    pub min_arc_points: usize,
}

impl Default for AbsoluteConfig {
    fn default() -> Self {
        Self {
            knots: 24,
            penalty: 1e-3,
            penalty_candidates: vec![1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0, 1e3, 1e4],
            cv_folds: 5,
            huber_k: 2.0,
            outlier_sigmas: 4.0,
            iterations: 12,
            image_offset_sigma_m: 5.0,
            coverage_gap_deg: None,
            min_arc_points: 20,
        }
    }
}

impl AbsoluteConfig {
    pub fn validate(&self) -> Result<(), Error> {
        let fail = |what: &str| Err(Error::InvalidParameter(format!("absolute: {what}")));
        if !(4..=360).contains(&self.knots) {
            return fail("knots must lie in 4..=360");
        }
        if !(self.penalty.is_finite() && self.penalty > 0.0) {
            return fail("penalty must be > 0");
        }
        if !self
            .penalty_candidates
            .iter()
            .all(|l| l.is_finite() && *l > 0.0)
        {
            return fail("penalty_candidates must all be > 0");
        }
        if !(2..=100).contains(&self.cv_folds) {
            return fail("cv_folds must lie in 2..=100");
        }
        if !(self.huber_k.is_finite() && self.huber_k > 0.0) {
            return fail("huber_k must be > 0");
        }
        if !(self.outlier_sigmas.is_finite() && self.outlier_sigmas > self.huber_k) {
            return fail("outlier_sigmas must be finite and > huber_k");
        }
        if self.iterations == 0 {
            return fail("iterations must be ≥ 1");
        }
        if !(self.image_offset_sigma_m.is_finite() && self.image_offset_sigma_m > 0.0) {
            return fail("image_offset_sigma_m must be > 0");
        }
        Ok(())
    }
}

/// The CV rule's tolerance: the largest λ whose score is within this fraction of the best.
/// Zero: the best score. Unlike a knot count, a larger λ is not only simpler but also more
/// confident (a stronger prior, a smaller σ), so where the data can hardly tell candidates
/// apart (yaw, seen only through the swath's edges) a tolerance picks the strongest prior
/// and an over-confident σ: with 0.1 % the planted test chose yaw λ = 10⁴ and its error
/// was 2.5 σ; with the best score, 0.43 σ.
pub const CV_TOLERANCE: f64 = 0.0;

/// The default `[absolute] max_sigma_arcsec`: a tenth of the camera's detector pixel as
/// an angle (0.59″ for GF-5B's 5.9″). A correction is worth serving where it is known an
/// order of magnitude better than the pixel it places, and better than the ~0.2 px error
/// of the reference mode it removes; coarser than that it would add as much as it takes.
pub fn default_max_sigma_arcsec(camera: &Camera) -> f64 {
    0.1 * camera.pixel_pitch_m / camera.focal_length_m / ARCSEC
}

/// One control point, ready for the fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// The point's image, as an index into the caller's list of images.
    pub image: usize,
    /// u at the point's line time, degrees.
    pub arg_lat_deg: f64,
    /// The line's geometry with the relatively compensated attitude of the point's mode.
    pub line: LineGeometry,
    pub sample: f64,
    /// Where the pixel should be.
    pub ground: Geodetic,
    /// The point's ground accuracy, m.
    pub sigma_m: f64,
}

/// An arc of u, degrees: `from ≤ u ≤ to`, or, when `from > to`, the arc through 0°.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Arc {
    pub from_deg: f64,
    pub to_deg: f64,
}

impl Arc {
    pub fn contains(&self, u_deg: f64) -> bool {
        let u = wrap_deg(u_deg);
        if self.from_deg <= self.to_deg {
            (self.from_deg..=self.to_deg).contains(&u)
        } else {
            u >= self.from_deg || u <= self.to_deg
        }
    }
}

/// `R_ABS(u)`: three periodic splines (arcsec) and the arcs where they hold.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AbsoluteCorrection {
    /// Control values `c_j` of knot `u_j = j·360°/N`, as in the LFE spline's layout.
    pub coefficients: Vec<YawRollPitch>,
    pub coverage: Vec<Arc>,
    /// Per knot j and axis: the covariance of `c_j` with `c_{j+d}` (d = 0..4, indices mod
    /// N), arcsec²: all of the covariance that σ(u) needs, where four consecutive knots act.
    /// Empty in versions fitted before it was kept; they serve no σ.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub covariance_band: Vec<PerAngle<[f64; 4]>>,
}

impl AbsoluteCorrection {
    pub fn validate(&self) -> Result<(), Error> {
        if !(4..=360).contains(&self.coefficients.len()) {
            return Err(Error::InvalidParameter(
                "an absolute correction has 4 to 360 knots".into(),
            ));
        }
        let finite = self
            .coefficients
            .iter()
            .all(|c| c.to_array().iter().all(|v| v.is_finite()));
        let arcs_ok = self
            .coverage
            .iter()
            .all(|a| (0.0..=360.0).contains(&a.from_deg) && (0.0..=360.0).contains(&a.to_deg));
        if !(finite && arcs_ok) {
            return Err(Error::InvalidParameter(
                "an absolute correction needs finite values and arcs within [0, 360]".into(),
            ));
        }
        Ok(())
    }

    pub fn covers(&self, u_deg: f64) -> bool {
        self.coverage.iter().any(|arc| arc.contains(u_deg))
    }

    /// The correction's 1-σ at u per axis (arcsec), from the fit's covariance, covered or
    /// not; `None` for a version fitted before the covariance was kept.
    pub fn sigma_at(&self, u_deg: f64) -> Option<YawRollPitch> {
        let n = self.coefficients.len();
        if self.covariance_band.len() != n {
            return None;
        }
        let (interval, t) = locate(wrap_deg(u_deg), n);
        let (indices, weights) = (acting_indices(interval, n), basis_weights(t));
        let variance = |axis: fn(&PerAngle<[f64; 4]>) -> &[f64; 4]| {
            let mut sum = 0.0;
            for p in 0..4 {
                let row = axis(&self.covariance_band[indices[p]]);
                sum += weights[p] * weights[p] * row[0];
                for q in p + 1..4 {
                    sum += 2.0 * weights[p] * weights[q] * row[q - p];
                }
            }
            sum.max(0.0).sqrt()
        };
        Some(YawRollPitch {
            yaw: variance(|c| &c.yaw),
            roll: variance(|c| &c.roll),
            pitch: variance(|c| &c.pitch),
        })
    }

    /// The correction's angles at u, when an arc covers it.
    pub fn at(&self, u_deg: f64) -> Option<YawRollPitch> {
        self.covers(u_deg).then(|| self.fitted_at(u_deg))
    }

    /// The fitted curve at u, covered or not; never served (a study of the fit scores it).
    pub fn fitted_at(&self, u_deg: f64) -> YawRollPitch {
        eval_coefficients(&self.coefficients, u_deg)
    }

    /// `R_j2000_from_body_absolute = R_j2000_from_body_compensated · R_ABS(u)`, when covered.
    pub fn apply(&self, r_j2000_from_body: &Rotation3<f64>, u_deg: f64) -> Option<Rotation3<f64>> {
        self.at(u_deg)
            .map(|angles| r_j2000_from_body * angles.to_rotation())
    }
}

/// One image's share of the fit.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct ImageResidual {
    pub points: usize,
    pub outliers: usize,
    /// The image's estimated offset (its reference imagery's, shrunk by the random effect),
    /// metres across and along track.
    pub offset_m: (f64, f64),
    /// RMS of its inliers' residuals with the correction applied, offset included, pixels.
    pub m_xy_px: f64,
}

/// What [`fit`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct AbsoluteFit {
    pub correction: AbsoluteCorrection,
    /// Per observation: left out as an outlier.
    pub outlier: Vec<bool>,
    /// Per observation: residual with the correction applied (offsets included), pixels
    /// `(x across, y along)`.
    pub residual_px: Vec<(f64, f64)>,
    /// Over the inliers: eq 16–17 of the residuals above.
    pub residual: geolocation::AccuracyStats,
    /// Per image, in the caller's order (images without points have `points == 0`).
    pub images: Vec<ImageResidual>,
    /// τ as estimated, metres.
    pub image_offset_sigma_m: f64,
    /// ŝ, the robust scale of the residuals in units of the points' σ.
    pub robust_scale: f64,
    pub passes: usize,
    /// λ per axis as chosen (or as configured, with no candidates).
    pub penalty: PerAngle<f64>,
    /// λ per axis whose posterior σ the correction carries: the smallest the held-out data
    /// cannot tell from [`Self::penalty`] (within one standard error).
    pub sigma_penalty: PerAngle<f64>,
    /// Every λ the cross-validation scored, in the order it did (empty when nothing was
    /// chosen): first one λ for all axes, then each axis in turn.
    pub cv: Vec<PenaltyScore>,
}

/// One candidate of the leave-images-out cross-validation.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PenaltyScore {
    pub penalty: PerAngle<f64>,
    /// Robust-weighted RMS radius of the held-out points' residuals, image offsets
    /// included, pixels.
    pub held_out_px: f64,
}

/// A point's fixed geometry: the design rows and targets in arcsec.
#[derive(Debug, Clone, Copy)]
struct Row {
    image: usize,
    indices: [usize; 4],
    weights: [f64; 4],
    /// The θ coefficients of x and y (θ = roll, pitch, yaw).
    jx: [f64; 3],
    jy: [f64; 3],
    /// `a·n` and `c·n`, arcsec (x = jx·θ + α − zx).
    zx: f64,
    zy: f64,
    /// σ as an angle, arcsec.
    sigma: f64,
    /// Detector pixel as an angle, arcsec.
    ifov: f64,
    range_m: f64,
    u_deg: f64,
}

impl Row {
    fn new(
        o: &Observation,
        camera: &Camera,
        light: LightModel,
        knots: usize,
    ) -> Result<Self, Error> {
        let finite = [o.arg_lat_deg, o.sample, o.sigma_m]
            .iter()
            .all(|v| v.is_finite());
        if !finite || o.sigma_m <= 0.0 {
            return Err(Error::InvalidParameter(
                "an observation needs finite values and sigma_m > 0".into(),
            ));
        }
        let l = (camera.r_body_from_camera * camera.look_camera(o.sample)?).normalize();
        let g_itrs = ecef_from_geodetic(&o.ground);
        let n_j2000 = geolocation::apparent_direction_j2000(&g_itrs, &o.line, light);
        let n = o.line.r_j2000_from_body.inverse() * n_j2000;
        let sample_axis = camera.r_body_from_camera * Vector3::x();
        let a = (sample_axis - l * l.dot(&sample_axis)).normalize();
        let c = a.cross(&l);
        let range_m =
            (o.line.r_wgs84_from_j2000.inverse() * g_itrs - o.line.position_j2000_m).norm();
        let (interval, t) = locate(wrap_deg(o.arg_lat_deg), knots);
        Ok(Self {
            image: o.image,
            indices: acting_indices(interval, knots),
            weights: basis_weights(t),
            jx: (-c).into(),
            jy: a.into(),
            zx: a.dot(&n) / ARCSEC,
            zy: c.dot(&n) / ARCSEC,
            sigma: o.sigma_m / range_m / ARCSEC,
            ifov: camera.pixel_pitch_m / camera.focal_length_m / ARCSEC,
            range_m,
            u_deg: wrap_deg(o.arg_lat_deg),
        })
    }

    /// θ(u) at this row, (roll, pitch, yaw) arcsec, from the stacked unknowns.
    fn theta(&self, x: &DVector<f64>) -> [f64; 3] {
        let mut theta = [0.0; 3];
        for (&j, w) in self.indices.iter().zip(self.weights) {
            for (k, v) in theta.iter_mut().enumerate() {
                *v += w * x[3 * j + k];
            }
        }
        theta
    }

    /// Residual (x, y) in arcsec before the image's offset.
    fn residual(&self, theta: &[f64; 3]) -> (f64, f64) {
        let dot = |j: &[f64; 3]| j[0] * theta[0] + j[1] * theta[1] + j[2] * theta[2];
        (dot(&self.jx) - self.zx, dot(&self.jy) - self.zy)
    }
}

/// Fit `R_ABS(u)` to control points (see the module docs). `images` is the number of
/// distinct images the observations index; the correction is served where its σ as a
/// line-of-sight angle is within `max_sigma_arcsec`.
pub fn fit(
    observations: &[Observation],
    images: usize,
    camera: &Camera,
    light: LightModel,
    config: &AbsoluteConfig,
    max_sigma_arcsec: f64,
) -> Result<AbsoluteFit, Error> {
    config.validate()?;
    if !(max_sigma_arcsec.is_finite() && max_sigma_arcsec > 0.0) {
        return Err(Error::InvalidParameter(
            "absolute: max_sigma_arcsec must be > 0".into(),
        ));
    }
    let fewest = config.min_arc_points.max(10);
    if observations.len() < fewest {
        return Err(Error::InsufficientData(format!(
            "{} control points, at least {fewest} needed",
            observations.len()
        )));
    }
    if let Some(o) = observations.iter().find(|o| o.image >= images) {
        return Err(Error::InvalidParameter(format!(
            "observation of image {} but only {images} images",
            o.image
        )));
    }
    let rows: Vec<Row> = observations
        .iter()
        .map(|o| Row::new(o, camera, light, config.knots))
        .collect::<Result<_, _>>()?;
    let mean_range_m = rows.iter().map(|r| r.range_m).sum::<f64>() / rows.len() as f64;

    let mut state = Reweighting {
        robust: vec![1.0; rows.len()],
        tau: config.image_offset_sigma_m / mean_range_m / ARCSEC,
        scale: 1.0,
        solution: Solution {
            x: DVector::zeros(3 * config.knots),
            ..Solution::default()
        },
        passes: 0,
    };
    let initial = PerAngle::from_array([config.penalty; 3]);
    state.run(&rows, images, config, initial, 0)?;
    let (penalty, uncertainty_penalty, cv) =
        match CrossValidation::new(&rows, images, &state, config) {
            Some(mut cv) => {
                let chosen = cv.choose(config)?;
                let weakest = cv.weakest_supported(chosen, config)?;
                (chosen, weakest, cv.scores)
            }
            None => (initial, initial, Vec::new()),
        };
    if penalty != initial {
        // The weights have settled: a few passes with the chosen λ finish the fit.
        state.run(&rows, images, config, penalty, PASSES_BEFORE_REJECTION + 1)?;
    }
    if uncertainty_penalty != penalty {
        // The correction is the chosen fit's; its σ is that of the weakest smoothness the
        // held-out data does not rule out, so a prior the data cannot confirm does not
        // shrink σ where no point is.
        let weights = state.weights(&rows);
        let (normal, _) = accumulate(&rows, &weights, images, state.tau, config.knots);
        state.solution.factor = Some(normal.factor(uncertainty_penalty, config.knots)?);
    }
    let solution = &state.solution;
    let q: Vec<f64> = rows
        .iter()
        .map(|r| within_image(r, solution).hypot_over_sigma())
        .collect();
    let outlier: Vec<bool> = q
        .iter()
        .map(|&q| q > config.outlier_sigmas * state.scale)
        .collect();
    let coefficients = (0..config.knots)
        .map(|j| YawRollPitch {
            roll: solution.x[3 * j],
            pitch: solution.x[3 * j + 1],
            yaw: solution.x[3 * j + 2],
        })
        .collect();
    let inlier_u: Vec<f64> = rows
        .iter()
        .zip(&outlier)
        .filter(|(_, out)| !**out)
        .map(|(r, _)| r.u_deg)
        .collect();
    let mut correction = AbsoluteCorrection {
        coefficients,
        coverage: Vec::new(),
        covariance_band: solution.covariance_band(config.knots),
    };
    let rule = CoverageRule {
        max_sigma_arcsec,
        yaw_lever: camera.half_field_sine(),
        min_points: config.min_arc_points,
        reach_deg: 360.0 / config.knots as f64,
    };
    correction.coverage = rule.arcs(&correction, inlier_u);
    if correction.coverage.is_empty() {
        return Err(Error::InsufficientData(format!(
            "no arc of u where the correction is known within {max_sigma_arcsec:.3} arcsec \
             and {} inlier control points fall",
            config.min_arc_points
        )));
    }

    let residual_px: Vec<(f64, f64)> = rows
        .iter()
        .map(|r| {
            let (x, y) = r.residual(&r.theta(&solution.x));
            (x / r.ifov, y / r.ifov)
        })
        .collect();
    let mut per_image = vec![ImageResidual::default(); images];
    let mut sums = vec![0.0; images];
    for ((r, out), e) in rows.iter().zip(&outlier).zip(&residual_px) {
        let image = &mut per_image[r.image];
        image.points += 1;
        if *out {
            image.outliers += 1;
        } else {
            sums[r.image] += e.0 * e.0 + e.1 * e.1;
        }
    }
    for (g, image) in per_image.iter_mut().enumerate() {
        let inliers = image.points - image.outliers;
        if inliers > 0 {
            image.m_xy_px = (sums[g] / inliers as f64).sqrt();
        }
        let to_m = ARCSEC * mean_range_m;
        image.offset_m = (solution.alpha[g] * to_m, solution.beta[g] * to_m);
    }
    let inlier_residuals: Vec<(f64, f64)> = residual_px
        .iter()
        .zip(&outlier)
        .filter(|(_, out)| !**out)
        .map(|(e, _)| *e)
        .collect();
    Ok(AbsoluteFit {
        correction,
        residual: geolocation::accuracy_stats(&inlier_residuals),
        outlier,
        residual_px,
        images: per_image,
        image_offset_sigma_m: state.tau * ARCSEC * mean_range_m,
        robust_scale: state.scale,
        passes: state.passes,
        penalty,
        sigma_penalty: uncertainty_penalty,
        cv,
    })
}

/// The iteratively reweighted fit's state between passes.
struct Reweighting {
    robust: Vec<f64>,
    /// τ, arcsec.
    tau: f64,
    /// ŝ, in units of the points' σ.
    scale: f64,
    solution: Solution,
    passes: usize,
}

impl Reweighting {
    /// `w_i = r_i/(ŝ·σ_i)²`.
    fn weights(&self, rows: &[Row]) -> Vec<f64> {
        rows.iter()
            .zip(&self.robust)
            .map(|(row, r)| r / (self.scale * row.sigma).powi(2))
            .collect()
    }

    /// Reweighting passes with penalty `lambda` until the control values settle or
    /// `config.iterations` are done; `already` passes of an earlier run count, so outliers
    /// stay left out and the settling test applies at once.
    fn run(
        &mut self,
        rows: &[Row],
        images: usize,
        config: &AbsoluteConfig,
        lambda: PerAngle<f64>,
        already: usize,
    ) -> Result<(), Error> {
        for pass in already..config.iterations.max(already + 1) {
            self.passes += 1;
            let next = solve(
                rows,
                &self.weights(rows),
                images,
                self.tau,
                config.knots,
                lambda,
            )?;
            let change = (&next.x - &self.solution.x).amax();
            self.solution = next;
            let q: Vec<f64> = rows
                .iter()
                .map(|r| within_image(r, &self.solution).hypot_over_sigma())
                .collect();
            self.scale = robust_scale(&q);
            let reject = pass >= PASSES_BEFORE_REJECTION;
            for (w, &q) in self.robust.iter_mut().zip(&q) {
                *w = if reject && q > config.outlier_sigmas * self.scale {
                    0.0
                } else if q > config.huber_k * self.scale {
                    config.huber_k * self.scale / q
                } else {
                    1.0
                };
            }
            self.tau = self.solution.tau_estimate(self.tau);
            if pass > PASSES_BEFORE_REJECTION && change < 1e-4 {
                break;
            }
        }
        Ok(())
    }
}

/// Leave-images-out cross-validation of λ with the settled weights (module docs): the
/// folds' normal equations, summed once, and every score computed so far.
struct CrossValidation<'a> {
    rows: &'a [Row],
    robust: &'a [f64],
    images: usize,
    normals: Vec<Normal>,
    knots: usize,
    scores: Vec<PenaltyScore>,
    /// Per score: each image's robust-weighted sum of squared held-out radii, px².
    per_image: Vec<Vec<f64>>,
}

impl<'a> CrossValidation<'a> {
    /// `None` when there are no candidates, or too few images for the folds.
    fn new(
        rows: &'a [Row],
        images: usize,
        state: &'a Reweighting,
        config: &AbsoluteConfig,
    ) -> Option<Self> {
        let folds = config.cv_folds;
        if config.penalty_candidates.is_empty() || images < 2 * folds {
            return None;
        }
        let weights = state.weights(rows);
        let normals = (0..folds)
            .map(|f| {
                let kept: Vec<f64> = rows
                    .iter()
                    .zip(&weights)
                    .map(|(row, &w)| if row.image % folds == f { w } else { 0.0 })
                    .collect();
                accumulate(rows, &kept, images, state.tau, config.knots).0
            })
            .collect();
        Some(Self {
            rows,
            robust: &state.robust,
            images,
            normals,
            knots: config.knots,
            scores: Vec::new(),
            per_image: Vec::new(),
        })
    }

    /// The held-out score of `lambda`: the robust-weighted RMS radius of every point's
    /// residual predicted by the fit to the other folds, its image's offset kept, pixels.
    fn score(&mut self, lambda: PerAngle<f64>) -> Result<f64, Error> {
        if let Some(known) = self.scores.iter().find(|s| s.penalty == lambda) {
            return Ok(known.held_out_px);
        }
        let folds = self.normals.len();
        let (mut sum, mut weight) = (0.0, 0.0);
        let mut per_image = vec![0.0; self.images];
        for held_out in 0..folds {
            let mut training = Normal::zeros(3 * self.knots);
            for (f, normal) in self.normals.iter().enumerate() {
                if f != held_out {
                    training.add(normal);
                }
            }
            if training.total_weight == 0.0 {
                continue;
            }
            let x = training.factor(lambda, self.knots)?.solve(&training.b);
            for (row, &r) in self.rows.iter().zip(self.robust) {
                if row.image % folds != held_out || r == 0.0 {
                    continue;
                }
                let (ex, ey) = row.residual(&row.theta(&x));
                let squared = r * (ex * ex + ey * ey) / (row.ifov * row.ifov);
                sum += squared;
                per_image[row.image] += squared;
                weight += r;
            }
        }
        let held_out_px = if weight > 0.0 {
            (sum / weight).sqrt()
        } else {
            f64::INFINITY
        };
        self.scores.push(PenaltyScore {
            penalty: lambda,
            held_out_px,
        });
        self.per_image.push(per_image);
        Ok(held_out_px)
    }

    /// Whether the held-out data cannot tell `lambda` from `best` apart: their scores'
    /// difference (summed over images) is within one standard error of that sum, from the
    /// scatter of the per-image differences (both must have been scored).
    fn indistinguishable(&self, lambda: PerAngle<f64>, best: PerAngle<f64>) -> bool {
        let index = |l: PerAngle<f64>| self.scores.iter().position(|s| s.penalty == l);
        let (Some(a), Some(b)) = (index(lambda), index(best)) else {
            return false;
        };
        let d: Vec<f64> = self.per_image[a]
            .iter()
            .zip(&self.per_image[b])
            .map(|(x, y)| x - y)
            .collect();
        let n = d.len() as f64;
        let mean = d.iter().sum::<f64>() / n;
        let variance = d.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
        d.iter().sum::<f64>() <= (n * variance).sqrt()
    }

    /// Per axis, the smallest λ of the grid (the others held at `chosen`) that the held-out
    /// data cannot tell from `chosen`: the weakest smoothness it does not rule out, whose
    /// posterior σ the coverage uses (module docs).
    fn weakest_supported(
        &mut self,
        chosen: PerAngle<f64>,
        config: &AbsoluteConfig,
    ) -> Result<PerAngle<f64>, Error> {
        let grid = penalty_grid(config);
        let mut weakest = chosen.to_array();
        for axis in 0..3 {
            for &l in grid.iter().filter(|&&l| l < chosen.to_array()[axis]) {
                let mut lambda = chosen.to_array();
                lambda[axis] = l;
                let lambda = PerAngle::from_array(lambda);
                self.score(lambda)?;
                if self.indistinguishable(lambda, chosen) {
                    weakest[axis] = l;
                    break;
                }
            }
        }
        Ok(PerAngle::from_array(weakest))
    }

    /// Of `candidates`, the largest λ whose score is within [`CV_TOLERANCE`] of their best.
    fn best_of(
        &mut self,
        candidates: Vec<PerAngle<f64>>,
        pick: fn(&PerAngle<f64>) -> f64,
    ) -> Result<PerAngle<f64>, Error> {
        let mut scored = Vec::with_capacity(candidates.len());
        for lambda in candidates {
            scored.push((lambda, self.score(lambda)?));
        }
        let best = scored.iter().map(|s| s.1).fold(f64::INFINITY, f64::min);
        Ok(scored
            .into_iter()
            .filter(|s| s.1 <= best * (1.0 + CV_TOLERANCE))
            .max_by(|a, b| pick(&a.0).total_cmp(&pick(&b.0)))
            .expect("at least one candidate")
            .0)
    }

    /// One λ for all axes first; then, twice over, each axis' own λ with the others held.
    /// The axes are seen differently (roll across track, pitch along it, yaw only through
    /// the swath's edges) and vary differently over the orbit, so each gets the smoothness
    /// its own data supports, and with it an honest σ.
    fn choose(&mut self, config: &AbsoluteConfig) -> Result<PerAngle<f64>, Error> {
        let grid = penalty_grid(config);
        let joint: Vec<PerAngle<f64>> =
            grid.iter().map(|&l| PerAngle::from_array([l; 3])).collect();
        let mut chosen = self.best_of(joint, |l| l.roll)?;
        for _ in 0..2 {
            for axis in 0..3 {
                let candidates = grid
                    .iter()
                    .map(|&l| {
                        let mut lambda = chosen.to_array();
                        lambda[axis] = l;
                        PerAngle::from_array(lambda)
                    })
                    .collect();
                let pick: fn(&PerAngle<f64>) -> f64 = match axis {
                    0 => |l| l.yaw,
                    1 => |l| l.roll,
                    _ => |l| l.pitch,
                };
                chosen = self.best_of(candidates, pick)?;
            }
        }
        Ok(chosen)
    }
}

/// The candidate λ values, increasing, each once.
fn penalty_grid(config: &AbsoluteConfig) -> Vec<f64> {
    let mut grid = config.penalty_candidates.clone();
    grid.sort_by(f64::total_cmp);
    grid.dedup();
    grid
}

/// Where a correction is served: its σ within the limit, as a line-of-sight angle.
struct CoverageRule {
    max_sigma_arcsec: f64,
    /// A yaw of 1″ turns the line of sight at the swath's edge by this much.
    yaw_lever: f64,
    min_points: usize,
    /// Farthest from an inlier point a covered u may be, degrees: one knot interval.
    reach_deg: f64,
}

/// The grid σ(u) is checked on, degrees.
const COVERAGE_STEP_DEG: f64 = 0.1;

impl CoverageRule {
    fn within(&self, sigma: YawRollPitch) -> bool {
        sigma.roll.max(sigma.pitch).max(sigma.yaw * self.yaw_lever) <= self.max_sigma_arcsec
    }

    /// The arcs of a `COVERAGE_STEP_DEG` grid where σ is within the limit and an inlier
    /// point is within reach, holding at least `min_points` of `inlier_u`.
    fn arcs(&self, correction: &AbsoluteCorrection, mut inlier_u: Vec<f64>) -> Vec<Arc> {
        inlier_u.sort_unstable_by(f64::total_cmp);
        let steps = (360.0 / COVERAGE_STEP_DEG).round() as usize;
        let at = |i: usize| i as f64 * COVERAGE_STEP_DEG;
        let near = |u: f64| {
            let Some(&last) = inlier_u.last() else {
                return false;
            };
            let next = inlier_u.partition_point(|&v| v < u);
            // The neighbours on either side, around the circle.
            let above = inlier_u.get(next).map_or(inlier_u[0] + 360.0, |&v| v);
            let below = if next == 0 {
                last - 360.0
            } else {
                inlier_u[next - 1]
            };
            (above - u).min(u - below) <= self.reach_deg
        };
        let ok: Vec<bool> = (0..steps)
            .map(|i| near(at(i)) && correction.sigma_at(at(i)).is_some_and(|s| self.within(s)))
            .collect();
        if ok.iter().all(|&b| b) {
            return vec![Arc {
                from_deg: 0.0,
                to_deg: 360.0,
            }];
        }
        // Start the scan at a grid point outside every arc, so no arc is cut at 0°.
        let first_out = ok.iter().position(|&b| !b).expect("some point outside");
        let mut arcs = Vec::new();
        let mut open: Option<usize> = None;
        for k in 1..=steps {
            let i = (first_out + k) % steps;
            match (ok[i], open) {
                (true, None) => open = Some(i),
                (false, Some(from)) => {
                    let last = (i + steps - 1) % steps;
                    arcs.push(Arc {
                        from_deg: at(from),
                        to_deg: at(last),
                    });
                    open = None;
                }
                _ => {}
            }
        }
        arcs.retain(|arc| {
            let held = inlier_u.iter().filter(|&&u| arc.contains(u)).count();
            held >= self.min_points
        });
        arcs
    }
}

/// The stacked unknowns and the image effects of one solve.
#[derive(Debug, Clone, Default)]
struct Solution {
    /// θ's control values, `x[3j + k]`, k = roll, pitch, yaw; arcsec.
    x: DVector<f64>,
    /// Per image: α, β and their posterior variances (arcsec, arcsec²).
    alpha: Vec<f64>,
    beta: Vec<f64>,
    alpha_var: Vec<f64>,
    beta_var: Vec<f64>,
    /// Whether the image held any weighted point.
    seen: Vec<bool>,
    /// The Cholesky factor of H: its inverse is the control values' covariance (arcsec²),
    /// image effects marginalised, taken once, for the final solve only.
    factor: Option<nalgebra::Cholesky<f64, nalgebra::Dyn>>,
}

impl Solution {
    /// Per knot and axis, the covariance with the next three knots (see
    /// [`AbsoluteCorrection::covariance_band`]).
    fn covariance_band(&self, knots: usize) -> Vec<PerAngle<[f64; 4]>> {
        let Some(factor) = &self.factor else {
            return Vec::new();
        };
        let c = factor.inverse();
        // x[3j + k]: k = roll, pitch, yaw.
        let band = |j: usize, k: usize| -> [f64; 4] {
            std::array::from_fn(|d| c[(3 * j + k, 3 * ((j + d) % knots) + k)])
        };
        (0..knots)
            .map(|j| PerAngle {
                roll: band(j, 0),
                pitch: band(j, 1),
                yaw: band(j, 2),
            })
            .collect()
    }

    /// EM's update of τ: the mean over images of `E[α²] = α̂² + var α̂` (both axes).
    fn tau_estimate(&self, previous: f64) -> f64 {
        let mut sum = 0.0;
        let mut count = 0usize;
        for g in (0..self.alpha.len()).filter(|&g| self.seen[g]) {
            sum += self.alpha[g].powi(2) + self.alpha_var[g];
            sum += self.beta[g].powi(2) + self.beta_var[g];
            count += 2;
        }
        if count == 0 {
            previous
        } else {
            (sum / count as f64).sqrt().max(1e-6)
        }
    }
}

/// A row's residual with its image's offset removed, in units of its σ.
struct WithinImage {
    x: f64,
    y: f64,
    sigma: f64,
}

impl WithinImage {
    fn hypot_over_sigma(&self) -> f64 {
        // Residuals are arcsec: the plain root neither overflows nor underflows, and costs
        // a fraction of `hypot`'s careful one.
        (self.x * self.x + self.y * self.y).sqrt() / self.sigma
    }
}

fn within_image(row: &Row, solution: &Solution) -> WithinImage {
    let (x, y) = row.residual(&row.theta(&solution.x));
    WithinImage {
        x: x + solution.alpha[row.image],
        y: y + solution.beta[row.image],
        sigma: row.sigma,
    }
}

/// ŝ: the median radius over the 2-D Gaussian's, floored at [`MIN_ROBUST_SCALE`].
fn robust_scale(q: &[f64]) -> f64 {
    let mut values = q.to_vec();
    let middle = values.len() / 2;
    let (_, &mut median, _) = values.select_nth_unstable_by(middle, f64::total_cmp);
    (median / RAYLEIGH_MEDIAN).max(MIN_ROBUST_SCALE)
}

/// The part of the normal matrix H from rows of one knot interval: the 12 columns
/// `3·j + k` of its four acting knots j and the three axes k.
#[derive(Default)]
struct IntervalBlock {
    indices: Option<[usize; 4]>,
    columns: [usize; 12],
    /// `Σ w·(jx jxᵀ + jy jyᵀ)` over the columns, upper triangle (`p ≤ q`) filled.
    sums: [[f64; 12]; 12],
}

impl IntervalBlock {
    fn new(indices: [usize; 4]) -> Self {
        let mut columns = [0; 12];
        for (m, &j) in indices.iter().enumerate() {
            for k in 0..3 {
                columns[3 * m + k] = 3 * j + k;
            }
        }
        Self {
            indices: Some(indices),
            columns,
            sums: [[0.0; 12]; 12],
        }
    }

    /// A row's design is `bw_m · j_k` in column `3m + k`, so its outer product is the
    /// Kronecker product of `bw bwᵀ` (4 × 4) and `w·(jx jxᵀ + jy jyᵀ)` (3 × 3).
    fn add_row(&mut self, row: &Row, w: f64) {
        let mut axes = [[0.0; 3]; 3];
        for (k, line) in axes.iter_mut().enumerate() {
            for (l, v) in line.iter_mut().enumerate() {
                *v = w * (row.jx[k] * row.jx[l] + row.jy[k] * row.jy[l]);
            }
        }
        for (m, &bm) in row.weights.iter().enumerate() {
            for (n, &bn) in row.weights.iter().enumerate().skip(m) {
                let knot_weight = bm * bn;
                for (k, line) in axes.iter().enumerate() {
                    let sums = &mut self.sums[3 * m + k];
                    for (l, &a) in line.iter().enumerate() {
                        sums[3 * n + l] += knot_weight * a;
                    }
                }
            }
        }
    }

    /// Add the block into H (both triangles; two knots of one interval may coincide when
    /// there are only four, so entries are added, never assigned).
    fn add_to(&self, h: &mut DMatrix<f64>) {
        if self.indices.is_none() {
            return;
        }
        for m in 0..4 {
            for n in m..4 {
                for k in 0..3 {
                    for l in 0..3 {
                        let (p, q) = (3 * m + k, 3 * n + l);
                        let v = self.sums[p][q];
                        let (cp, cq) = (self.columns[p], self.columns[q]);
                        h[(cp, cq)] += v;
                        if m != n {
                            h[(cq, cp)] += v;
                        }
                    }
                }
            }
        }
    }
}

/// The data's normal equations with the image effects eliminated, before the penalty.
#[derive(Debug, Clone)]
struct Normal {
    h: DMatrix<f64>,
    b: DVector<f64>,
    total_weight: f64,
}

impl Normal {
    fn zeros(unknowns: usize) -> Self {
        Self {
            h: DMatrix::zeros(unknowns, unknowns),
            b: DVector::zeros(unknowns),
            total_weight: 0.0,
        }
    }

    /// The normal equations of a set of images joined with another's (images never share
    /// rows, so their eliminated parts add).
    fn add(&mut self, other: &Normal) {
        self.h += &other.h;
        self.b += &other.b;
        self.total_weight += other.total_weight;
    }

    /// The Cholesky factor of H with the curvature penalty, per axis weighted as λ knot
    /// intervals' worth of data: `solve(b)` gives the control values, `inverse()` their
    /// covariance.
    fn factor(
        &self,
        lambda: PerAngle<f64>,
        knots: usize,
    ) -> Result<nalgebra::Cholesky<f64, nalgebra::Dyn>, Error> {
        let mut h = self.h.clone();
        // Column k of a knot is roll, pitch, yaw.
        let scale = self.total_weight / knots as f64;
        let per_column = [lambda.roll, lambda.pitch, lambda.yaw].map(|l| l * scale);
        for j in 0..knots {
            let idx = [(j + knots - 1) % knots, j, (j + 1) % knots];
            let coef = [1.0, -2.0, 1.0];
            for (k, lambda) in per_column.into_iter().enumerate() {
                for (p, cp) in idx.iter().zip(coef) {
                    for (q, cq) in idx.iter().zip(coef) {
                        h[(3 * p + k, 3 * q + k)] += lambda * cp * cq;
                    }
                }
            }
        }
        h.cholesky().ok_or(Error::Degenerate(
            "the absolute fit's normal matrix is not positive definite",
        ))
    }
}

/// What recovers each image's effects once θ is known: the diagonal of its 2×2 block, its
/// coupling to θ (stored dense, 2 per column, with the columns it touched) and its
/// right-hand side.
struct ImageParts {
    d: Vec<[f64; 2]>,
    coupling: Vec<[f64; 2]>,
    touched: Vec<Vec<usize>>,
    rhs: Vec<[f64; 2]>,
    seen: Vec<bool>,
    unknowns: usize,
}

/// The normal equations of the rows with weights `weights` (0 leaves a row out), each
/// image's effects eliminated by a Schur complement (see the module docs).
fn accumulate(
    rows: &[Row],
    weights: &[f64],
    images: usize,
    tau: f64,
    knots: usize,
) -> (Normal, ImageParts) {
    let unknowns = 3 * knots;
    let mut normal = Normal::zeros(unknowns);
    let prior = 1.0 / (tau * tau);
    let mut parts = ImageParts {
        d: vec![[prior, prior]; images],
        coupling: vec![[0.0; 2]; images * unknowns],
        touched: vec![Vec::new(); images],
        rhs: vec![[0.0, 0.0]; images],
        seen: vec![false; images],
        unknowns,
    };
    let mut is_touched = vec![false; images * unknowns];
    // Rows come by time, so long runs of them share a knot interval and with it the 12
    // columns they touch: their part of H is summed in a small block of its own and added
    // to H when the interval changes, instead of 144 scattered updates a row.
    let mut block = IntervalBlock::default();
    for (row, &w) in rows.iter().zip(weights) {
        if w == 0.0 {
            continue;
        }
        normal.total_weight += w;
        let g = row.image;
        parts.seen[g] = true;
        if block.indices != Some(row.indices) {
            block.add_to(&mut normal.h);
            block = IntervalBlock::new(row.indices);
        }
        block.add_row(row, w);
        let image_coupling = &mut parts.coupling[g * unknowns..(g + 1) * unknowns];
        for (m, bw) in row.weights.into_iter().enumerate() {
            for k in 0..3 {
                let (cp, xp, yp) = (block.columns[3 * m + k], bw * row.jx[k], bw * row.jy[k]);
                normal.b[cp] += w * (xp * row.zx + yp * row.zy);
                if !is_touched[g * unknowns + cp] {
                    is_touched[g * unknowns + cp] = true;
                    parts.touched[g].push(cp);
                }
                image_coupling[cp][0] += w * xp;
                image_coupling[cp][1] += w * yp;
            }
        }
        parts.d[g][0] += w;
        parts.d[g][1] += w;
        parts.rhs[g][0] += w * row.zx;
        parts.rhs[g][1] += w * row.zy;
    }
    block.add_to(&mut normal.h);
    // Schur complement: x-rows see α with coefficient 1, y-rows β.
    for g in (0..images).filter(|&g| parts.seen[g]) {
        let c = &parts.coupling[g * unknowns..(g + 1) * unknowns];
        let [d0, d1] = parts.d[g];
        for &p in &parts.touched[g] {
            normal.b[p] -= c[p][0] * parts.rhs[g][0] / d0 + c[p][1] * parts.rhs[g][1] / d1;
            for &q in &parts.touched[g] {
                normal.h[(p, q)] -= c[p][0] * c[q][0] / d0 + c[p][1] * c[q][1] / d1;
            }
        }
    }
    (normal, parts)
}

/// One weighted solve with the image effects eliminated (see the module docs).
fn solve(
    rows: &[Row],
    weights: &[f64],
    images: usize,
    tau: f64,
    knots: usize,
    lambda: PerAngle<f64>,
) -> Result<Solution, Error> {
    let (normal, parts) = accumulate(rows, weights, images, tau, knots);
    if normal.total_weight == 0.0 {
        return Err(Error::InsufficientData(
            "every control point was left out".into(),
        ));
    }
    let factor = normal.factor(lambda, knots)?;
    let x = factor.solve(&normal.b);
    let mut solution = Solution {
        alpha: vec![0.0; images],
        beta: vec![0.0; images],
        alpha_var: vec![tau * tau; images],
        beta_var: vec![tau * tau; images],
        seen: parts.seen.clone(),
        factor: Some(factor),
        x,
    };
    let unknowns = parts.unknowns;
    for g in (0..images).filter(|&g| parts.seen[g]) {
        // α = (Σ w·z − C·θ)/d, the sign of x = J·θ + α − z.
        let c = &parts.coupling[g * unknowns..(g + 1) * unknowns];
        let c_theta = |axis: usize| -> f64 {
            parts.touched[g]
                .iter()
                .map(|&p| c[p][axis] * solution.x[p])
                .sum()
        };
        solution.alpha[g] = (parts.rhs[g][0] - c_theta(0)) / parts.d[g][0];
        solution.beta[g] = (parts.rhs[g][1] - c_theta(1)) / parts.d[g][1];
        solution.alpha_var[g] = 1.0 / parts.d[g][0];
        solution.beta_var[g] = 1.0 / parts.d[g][1];
    }
    Ok(solution)
}

#[cfg(test)]
mod tests;
