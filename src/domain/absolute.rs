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
//! Σ_i w_i·(x_i² + y_i²)/σ_i²  +  Σ_g (α_g² + β_g²)/τ²  +  λ·(W/N)·Σ_axes Σ_j (c_{j−1} − 2c_j + c_{j+1})²
//! ```
//!
//! (σ_i the point's `sigma_m` as an angle at its range, W the sum of the data weights): the
//! penalty, as in the LFE spline, only keeps the knots no point reaches well-posed. The
//! image effects are eliminated per image (a Schur complement: each image's 2×2 block is
//! diagonal), so a solve costs O(points + images·N²) plus one (3N)² Cholesky. τ is
//! estimated from the data by EM (`τ² = mean over images of α̂² + var α̂`), so the weight
//! an image's mean carries follows how much the reference imagery really scatters.
//!
//! # Robustness
//!
//! Iteratively reweighted: with `q_i` the point's residual (inside its image, i.e. with
//! the image's offset removed) over its σ, and ŝ the robust scale (the median of q over
//! `√(2 ln 2)`, the median of a 2-D Gaussian's radius; never below 0.1), Huber weights `min(1, k·ŝ/q)`
//! (k = 2), and from the third pass on, points with `q > 4·ŝ` are left out (weight 0) and
//! flagged as outliers. A 2-D Gaussian radius passes 4σ with probability e⁻⁸ ≈ 3·10⁻⁴.
//!
//! # Coverage
//!
//! The correction exists only on the arcs of u the inlier points cover: points are sorted
//! by u and an arc ends where two neighbours are more than `coverage_gap_deg` apart; arcs
//! with fewer than `min_arc_points` points are dropped. Outside them nothing is applied.

use nalgebra::{DMatrix, DVector, Rotation3, Vector3};

use super::geolocation::{self, Camera, Geodetic, LightModel, LineGeometry, ecef_from_geodetic};
use super::model::spline::{acting_indices, basis_weights, eval_coefficients, locate};
use super::model::wrap_deg;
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
    /// λ, the dimensionless curvature penalty (> 0).
    pub penalty: f64,
    /// Huber's k, in robust sigmas.
    pub huber_k: f64,
    /// Points whose residual passes this many robust sigmas are outliers (> huber_k).
    pub outlier_sigmas: f64,
    /// Reweighting passes at most.
    pub iterations: usize,
    /// The reference imagery's per-image offset σ (m) the EM estimate starts from.
    pub image_offset_sigma_m: f64,
    /// A gap in u wider than this between neighbouring points ends a covered arc, degrees.
    pub coverage_gap_deg: f64,
    /// Arcs with fewer inlier points are not covered.
    pub min_arc_points: usize,
}

impl Default for AbsoluteConfig {
    fn default() -> Self {
        Self {
            knots: 24,
            penalty: 1e-3,
            huber_k: 2.0,
            outlier_sigmas: 4.0,
            iterations: 12,
            image_offset_sigma_m: 5.0,
            coverage_gap_deg: 3.0,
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
        if !(self.coverage_gap_deg.is_finite() && self.coverage_gap_deg > 0.0) {
            return fail("coverage_gap_deg must be > 0");
        }
        Ok(())
    }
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

    /// The correction's angles at u, when an arc covers it.
    pub fn at(&self, u_deg: f64) -> Option<YawRollPitch> {
        self.covers(u_deg)
            .then(|| eval_coefficients(&self.coefficients, u_deg))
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
/// distinct images the observations index.
pub fn fit(
    observations: &[Observation],
    images: usize,
    camera: &Camera,
    light: LightModel,
    config: &AbsoluteConfig,
) -> Result<AbsoluteFit, Error> {
    config.validate()?;
    if observations.len() < config.min_arc_points.max(10) {
        return Err(Error::InsufficientData(format!(
            "{} control points, at least {} needed",
            observations.len(),
            config.min_arc_points.max(10)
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

    let mut robust = vec![1.0; rows.len()];
    let mut tau = config.image_offset_sigma_m / mean_range_m / ARCSEC;
    let mut solution = Solution {
        x: DVector::zeros(3 * config.knots),
        ..Solution::default()
    };
    let mut scale = 1.0;
    let mut passes = 0;
    for pass in 0..config.iterations {
        passes = pass + 1;
        let next = solve(&rows, &robust, images, tau, config)?;
        let change = (&next.x - &solution.x).amax();
        solution = next;
        let q: Vec<f64> = rows
            .iter()
            .map(|r| within_image(r, &solution).hypot_over_sigma())
            .collect();
        scale = robust_scale(&q);
        let reject = pass >= PASSES_BEFORE_REJECTION;
        for (w, &q) in robust.iter_mut().zip(&q) {
            *w = if reject && q > config.outlier_sigmas * scale {
                0.0
            } else if q > config.huber_k * scale {
                config.huber_k * scale / q
            } else {
                1.0
            };
        }
        tau = solution.tau_estimate(tau);
        if pass > PASSES_BEFORE_REJECTION && change < 1e-4 {
            break;
        }
    }
    let q: Vec<f64> = rows
        .iter()
        .map(|r| within_image(r, &solution).hypot_over_sigma())
        .collect();
    let outlier: Vec<bool> = q
        .iter()
        .map(|&q| q > config.outlier_sigmas * scale)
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
    let correction = AbsoluteCorrection {
        coefficients,
        coverage: coverage_arcs(inlier_u, config.coverage_gap_deg, config.min_arc_points),
    };
    if correction.coverage.is_empty() {
        return Err(Error::InsufficientData(format!(
            "no arc of u holds {} inlier control points",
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
        image_offset_sigma_m: tau * ARCSEC * mean_range_m,
        robust_scale: scale,
        passes,
    })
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
}

impl Solution {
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

/// One weighted solve with the image effects eliminated (see the module docs).
fn solve(
    rows: &[Row],
    robust: &[f64],
    images: usize,
    tau: f64,
    config: &AbsoluteConfig,
) -> Result<Solution, Error> {
    let unknowns = 3 * config.knots;
    let mut h = DMatrix::<f64>::zeros(unknowns, unknowns);
    let mut b = DVector::<f64>::zeros(unknowns);
    // Per image: the diagonal of its 2×2 block, its coupling to θ and its right-hand side.
    let prior = 1.0 / (tau * tau);
    let mut d = vec![[prior, prior]; images];
    // An image spans a few knot intervals: its coupling is stored dense (2 per column), but
    // only the columns it touched enter the Schur complement.
    let mut coupling = vec![[0.0; 2]; images * unknowns];
    let mut touched: Vec<Vec<usize>> = vec![Vec::new(); images];
    let mut is_touched = vec![false; images * unknowns];
    let mut rhs = vec![[0.0, 0.0]; images];
    let mut seen = vec![false; images];
    let mut total_weight = 0.0;
    // Rows come by time, so long runs of them share a knot interval and with it the 12
    // columns they touch: their part of H is summed in a small block of its own and added
    // to H when the interval changes, instead of 144 scattered updates a row.
    let mut block = IntervalBlock::default();
    for (row, &robust) in rows.iter().zip(robust) {
        let w = robust / (row.sigma * row.sigma);
        if w == 0.0 {
            continue;
        }
        total_weight += w;
        let g = row.image;
        seen[g] = true;
        if block.indices != Some(row.indices) {
            block.add_to(&mut h);
            block = IntervalBlock::new(row.indices);
        }
        block.add_row(row, w);
        let image_coupling = &mut coupling[g * unknowns..(g + 1) * unknowns];
        for (m, bw) in row.weights.into_iter().enumerate() {
            for k in 0..3 {
                let (cp, xp, yp) = (block.columns[3 * m + k], bw * row.jx[k], bw * row.jy[k]);
                b[cp] += w * (xp * row.zx + yp * row.zy);
                if !is_touched[g * unknowns + cp] {
                    is_touched[g * unknowns + cp] = true;
                    touched[g].push(cp);
                }
                image_coupling[cp][0] += w * xp;
                image_coupling[cp][1] += w * yp;
            }
        }
        d[g][0] += w;
        d[g][1] += w;
        rhs[g][0] += w * row.zx;
        rhs[g][1] += w * row.zy;
    }
    block.add_to(&mut h);
    if total_weight == 0.0 {
        return Err(Error::InsufficientData(
            "every control point was left out".into(),
        ));
    }
    // The curvature penalty, per axis, weighted as λ knot intervals' worth of data.
    let lambda = config.penalty * total_weight / config.knots as f64;
    let n = config.knots;
    for j in 0..n {
        let idx = [(j + n - 1) % n, j, (j + 1) % n];
        let coef = [1.0, -2.0, 1.0];
        for k in 0..3 {
            for (p, cp) in idx.iter().zip(coef) {
                for (q, cq) in idx.iter().zip(coef) {
                    h[(3 * p + k, 3 * q + k)] += lambda * cp * cq;
                }
            }
        }
    }
    // Schur complement: x-rows see α with coefficient 1, y-rows β.
    for g in (0..images).filter(|&g| seen[g]) {
        let c = &coupling[g * unknowns..(g + 1) * unknowns];
        let [d0, d1] = d[g];
        for &p in &touched[g] {
            b[p] -= c[p][0] * rhs[g][0] / d0 + c[p][1] * rhs[g][1] / d1;
            for &q in &touched[g] {
                h[(p, q)] -= c[p][0] * c[q][0] / d0 + c[p][1] * c[q][1] / d1;
            }
        }
    }
    let x = h
        .cholesky()
        .ok_or(Error::Degenerate(
            "the absolute fit's normal matrix is not positive definite",
        ))?
        .solve(&b);
    let mut solution = Solution {
        alpha: vec![0.0; images],
        beta: vec![0.0; images],
        alpha_var: vec![tau * tau; images],
        beta_var: vec![tau * tau; images],
        seen,
        x,
    };
    for g in (0..images).filter(|&g| solution.seen[g]) {
        // α = (Σ w·z − C·θ)/d, the sign of x = J·θ + α − z.
        let c = &coupling[g * unknowns..(g + 1) * unknowns];
        let c_theta =
            |axis: usize| -> f64 { touched[g].iter().map(|&p| c[p][axis] * solution.x[p]).sum() };
        solution.alpha[g] = (rhs[g][0] - c_theta(0)) / d[g][0];
        solution.beta[g] = (rhs[g][1] - c_theta(1)) / d[g][1];
        solution.alpha_var[g] = 1.0 / d[g][0];
        solution.beta_var[g] = 1.0 / d[g][1];
    }
    Ok(solution)
}

/// The arcs the sorted `u` values cover (see the module docs).
fn coverage_arcs(mut u: Vec<f64>, gap_deg: f64, min_points: usize) -> Vec<Arc> {
    if u.is_empty() {
        return Vec::new();
    }
    u.sort_unstable_by(f64::total_cmp);
    // Runs of neighbours closer than the gap: (first index, last index).
    let mut runs: Vec<(usize, usize)> = Vec::new();
    let mut first = 0;
    for i in 1..u.len() {
        if u[i] - u[i - 1] > gap_deg {
            runs.push((first, i - 1));
            first = i;
        }
    }
    runs.push((first, u.len() - 1));
    let count = |(a, b): (usize, usize)| b - a + 1;
    let mut arcs: Vec<(f64, f64, usize)> = runs
        .iter()
        .map(|&(a, b)| (u[a], u[b], count((a, b))))
        .collect();
    // The last run continues into the first through 360° → 0°.
    if arcs.len() > 1 {
        let (last, first) = (arcs[arcs.len() - 1], arcs[0]);
        if first.0 + 360.0 - last.1 <= gap_deg {
            arcs[0] = (last.0, first.1, last.2 + first.2);
            arcs.pop();
        }
    } else if u[0] + 360.0 - u[u.len() - 1] <= gap_deg {
        return vec![Arc {
            from_deg: 0.0,
            to_deg: 360.0,
        }];
    }
    arcs.into_iter()
        .filter(|&(_, _, n)| n >= min_points)
        .map(|(from_deg, to_deg, _)| Arc { from_deg, to_deg })
        .collect()
}

#[cfg(test)]
mod tests;
