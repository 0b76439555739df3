//! One calibration, end to end: installation (eq 2–6), LFE extraction (eq 7) and the
//! spatial models (eq 8–13) of both non-reference pairs, from one window of telemetry.

use super::installation::{InstallationCalibration, Installations, calibrate_installations};
use super::lfe::{LfeConfig, LfeSeries, PairGeometries, extract_lfe};
use super::model::spline::assign_folds;
use super::model::{
    CvReport, FourierConfig, PerAngle, PeriodicSpline, PiecewiseFourier, ResidualStats,
    SpatialModel, SplineConfig,
};
use super::orbit::OrbitTrack;
use super::rotation::YawRollPitch;
use super::telemetry::{AlignedTelemetry, OrbitSample, StarSample};
use super::{Error, Instant, Pair, PerModelPair};

/// Which spatial model a calibration hands to compensation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelFamily {
    /// The paper's K × J piecewise Fourier series (eq 8–13).
    PiecewiseFourier,
    /// A periodic cubic B-spline over u, knots chosen by cross-validation.
    #[default]
    PeriodicSpline,
}

impl ModelFamily {
    /// The serde name: `"piecewise_fourier"` or `"periodic_spline"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::PiecewiseFourier => "piecewise_fourier",
            Self::PeriodicSpline => "periodic_spline",
        }
    }
}

/// Everything a calibration can be tuned by.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationParams {
    pub lfe: LfeConfig,
    pub fourier: FourierConfig,
    pub spline: SplineConfig,
    pub family: ModelFamily,
    /// Epochs with all sensors valid that the installation calibration needs.
    pub min_installation_epochs: usize,
    /// Longest orbit-ephemeris gap interpolated across, seconds.
    pub orbit_max_gap_s: f64,
    /// Fit on every n-th row of the smoothed LFE. After a ±30 s mean the 4 Hz series
    /// is oversampled a hundredfold; fitting every 8th row (2 s) loses nothing and
    /// makes the fits, cross-validation included, eight times cheaper.
    pub fit_stride: usize,
}

impl Default for CalibrationParams {
    fn default() -> Self {
        Self {
            lfe: LfeConfig::default(),
            fourier: FourierConfig::default(),
            spline: SplineConfig::default(),
            family: ModelFamily::default(),
            min_installation_epochs: 4 * 3600,
            orbit_max_gap_s: 60.0,
            fit_stride: 8,
        }
    }
}

/// Both models of one non-reference pair, with their statistics.
#[derive(Debug, Clone, PartialEq)]
pub struct PairModels {
    pub fourier: PiecewiseFourier,
    pub spline: PeriodicSpline,
    pub spline_cv: CvReport,
    /// Residuals (smoothed LFE − model) over every smoothed row, arcsec (Table 3).
    pub fourier_residuals: PerAngle<ResidualStats>,
    pub spline_residuals: PerAngle<ResidualStats>,
}

impl PairModels {
    /// The model compensation uses under `family`.
    pub fn chosen(&self, family: ModelFamily) -> SpatialModel {
        match family {
            ModelFamily::PiecewiseFourier => SpatialModel::PiecewiseFourier(self.fourier.clone()),
            ModelFamily::PeriodicSpline => SpatialModel::PeriodicSpline(self.spline.clone()),
        }
    }

    /// The residuals of the model [`Self::chosen`] returns.
    pub fn chosen_residuals(&self, family: ModelFamily) -> PerAngle<ResidualStats> {
        match family {
            ModelFamily::PiecewiseFourier => self.fourier_residuals,
            ModelFamily::PeriodicSpline => self.spline_residuals,
        }
    }
}

/// The outcome of one calibration window.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    pub window_start: Instant,
    pub window_end: Instant,
    /// The version's epoch: the middle of the telemetry actually used.
    pub epoch: Instant,
    pub installation: InstallationCalibration,
    pub models: PerModelPair<PairModels>,
    pub lfe: LfeSeries,
}

/// What a window's own LFE says of its new model against another (the active one): both
/// scored on the rows the fit used, the new one held out. The new model's residuals are
/// orbit-blocked cross-validation's (each fold predicted by the fit to the other orbits, the
/// folds of [`super::model::spline`]), so a model that only memorised the window scores no
/// better than it predicts; the other model was fitted on other data and is scored as it is.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HeldOutScore {
    /// `√(mean over rows and angles of r²)` of the new model's held-out residuals, arcsec.
    pub new_rms_arcsec: f64,
    /// The same of the other model on the same rows, arcsec.
    pub other_rms_arcsec: f64,
    /// Rows scored (every `fit_stride`-th smoothed LFE epoch).
    pub epochs: usize,
}

impl HeldOutScore {
    /// Whether the window's data predicts better with the new model than with the other.
    pub fn favours_new(&self) -> bool {
        self.new_rms_arcsec < self.other_rms_arcsec
    }
}

impl Calibration {
    /// The rows the models were fitted on: `(u, value of pair)` of every `fit_stride`-th
    /// smoothed LFE epoch, with their orbit numbers.
    fn fit_rows(&self, pair: Pair, fit_stride: usize) -> (Vec<f64>, Vec<YawRollPitch>, Vec<u32>) {
        let smoothed = self.lfe.smoothed.get(pair).expect("non-reference pair");
        let rows = (0..self.lfe.len()).step_by(fit_stride.max(1));
        let mut u = Vec::new();
        let mut values = Vec::new();
        let mut orbit = Vec::new();
        for i in rows {
            u.push(self.lfe.arg_lat_deg[i]);
            values.push(smoothed[i]);
            orbit.push(self.lfe.orbit[i]);
        }
        (u, values, orbit)
    }

    /// [`HeldOutScore`] of `pair`'s model under `params.family` against `other`. The spline's
    /// held-out residuals are its knot choice's own cross-validation; the Fourier family is
    /// refitted once per fold (the same folds).
    pub fn held_out_score(
        &self,
        pair: Pair,
        params: &CalibrationParams,
        other: &SpatialModel,
    ) -> Result<HeldOutScore, Error> {
        let models = self.models.get(pair).ok_or(Error::InvalidParameter(
            "the reference pair has no model".into(),
        ))?;
        let (u, values, orbit) = self.fit_rows(pair, params.fit_stride);
        let combined = |sum_of_squares: f64| (sum_of_squares / (3 * u.len()).max(1) as f64).sqrt();
        let squared = |a: YawRollPitch, b: YawRollPitch| {
            let (a, b) = (a.to_array(), b.to_array());
            (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>()
        };
        let other_rms_arcsec = combined(
            u.iter()
                .zip(&values)
                .map(|(&u, &v)| squared(v, other.eval(u)))
                .sum(),
        );
        let new_rms_arcsec = match params.family {
            ModelFamily::PeriodicSpline => {
                let report = &models.spline_cv;
                report
                    .candidates
                    .iter()
                    .find(|c| c.knots == report.chosen_knots)
                    .map(|c| c.combined_rms)
                    .ok_or(Error::Degenerate("the chosen knot count has no CV score"))?
            }
            ModelFamily::PiecewiseFourier => {
                let (fold, _, folds) = assign_folds(&u, &orbit, params.spline.folds);
                let mut sum = 0.0;
                for held_out in 0..folds {
                    let (train_u, train_values): (Vec<f64>, Vec<YawRollPitch>) = u
                        .iter()
                        .zip(&values)
                        .zip(&fold)
                        .filter(|(_, f)| **f != held_out)
                        .map(|((&u, &v), _)| (u, v))
                        .unzip();
                    let [model] = PiecewiseFourier::fit_jointly(
                        &train_u,
                        [&train_values[..]],
                        &params.fourier,
                    )?;
                    sum += u
                        .iter()
                        .zip(&values)
                        .zip(&fold)
                        .filter(|(_, f)| **f == held_out)
                        .map(|((&u, &v), _)| squared(v, model.eval(u)))
                        .sum::<f64>();
                }
                combined(sum)
            }
        };
        Ok(HeldOutScore {
            new_rms_arcsec,
            other_rms_arcsec,
            epochs: u.len(),
        })
    }
}

/// Calibrate from raw samples over one window.
pub fn calibrate(
    star_samples: &[StarSample],
    orbit_samples: &[OrbitSample],
    ground: &Installations,
    params: &CalibrationParams,
) -> Result<Calibration, Error> {
    if params.fit_stride == 0 {
        return Err(Error::InvalidParameter(
            "fit_stride must be at least 1".into(),
        ));
    }
    let telemetry = AlignedTelemetry::from_samples(star_samples);
    if telemetry.is_empty() {
        return Err(Error::InsufficientData("no star-sensor samples".into()));
    }
    let orbit = OrbitTrack::new(orbit_samples, params.orbit_max_gap_s)?;
    let installation = calibrate_installations(&telemetry, ground, params.min_installation_epochs)?;
    let lfe = extract_lfe(&telemetry, &installation.installations, &orbit, &params.lfe)?;

    let rows: Vec<usize> = (0..lfe.len()).step_by(params.fit_stride).collect();
    let u: Vec<f64> = rows.iter().map(|&i| lfe.arg_lat_deg[i]).collect();
    let orbit_index: Vec<u32> = rows.iter().map(|&i| lfe.orbit[i]).collect();
    let smoothed = [&lfe.smoothed.ss12[..], &lfe.smoothed.ss13[..]];
    let values = smoothed.map(|smoothed| rows.iter().map(|&i| smoothed[i]).collect::<Vec<_>>());
    let values = [&values[0][..], &values[1][..]];
    // Both pairs are sampled at the same u, so each family fits them together (one basis,
    // the pairs as right-hand sides); the two families share nothing and run side by side
    // when two cores are allowed.
    let (fourier, spline) = super::parallel::join(
        || -> Result<_, Error> {
            let models = PiecewiseFourier::fit_jointly(&u, values, &params.fourier)?;
            let residuals = PiecewiseFourier::residuals_jointly(
                &models.each_ref(),
                &lfe.arg_lat_deg,
                smoothed,
            )?;
            Ok((models, residuals))
        },
        || -> Result<_, Error> {
            let fitted = PeriodicSpline::fit_cv_jointly(&u, values, &orbit_index, &params.spline)?;
            let mut residuals = Vec::with_capacity(fitted.len());
            for ((spline, _), smoothed) in fitted.iter().zip(smoothed) {
                residuals.push(spline.residuals(&lfe.arg_lat_deg, smoothed)?);
            }
            Ok((fitted, residuals))
        },
    );
    let ([fourier12, fourier13], [fourier_residuals12, fourier_residuals13]) = fourier?;
    let ([(spline12, cv12), (spline13, cv13)], spline_residuals) = spline?;
    let models = PerModelPair {
        ss12: PairModels {
            fourier: fourier12,
            spline: spline12,
            spline_cv: cv12,
            fourier_residuals: fourier_residuals12,
            spline_residuals: spline_residuals[0],
        },
        ss13: PairModels {
            fourier: fourier13,
            spline: spline13,
            spline_cv: cv13,
            fourier_residuals: fourier_residuals13,
            spline_residuals: spline_residuals[1],
        },
    };
    let (first, last) = (lfe.t[0], lfe.t[lfe.len() - 1]);
    Ok(Calibration {
        window_start: telemetry.t(0),
        window_end: telemetry.t(telemetry.len() - 1),
        epoch: first.plus_seconds(0.5 * last.seconds_since(first)),
        installation,
        models,
        lfe,
    })
}

/// RMS of each angle of the raw mode differences `D_p` (eq 7, unsmoothed) over the
/// epochs where all sensors are valid: the paper's Table 5 rows. With `models`, each
/// `D_p` is first compensated by its pair's model at the epoch's u (eq 14), so what
/// remains is what compensation leaves.
pub fn mode_difference_rms(
    telemetry: &AlignedTelemetry,
    orbit: &OrbitTrack,
    installations: &Installations,
    lfe: &LfeConfig,
    models: Option<&PerModelPair<SpatialModel>>,
) -> Result<PerModelPair<YawRollPitch>, Error> {
    let geometries = PairGeometries::new(installations, lfe.solver)?;
    let mut sums = PerModelPair::<[f64; 3]>::default();
    let mut n = 0usize;
    for i in (0..telemetry.len()).filter(|&i| telemetry.all_valid(i)) {
        let Ok(u) = orbit.arg_lat_deg_at(telemetry.t(i)) else {
            continue;
        };
        let Ok(solved) = geometries.solve(&PairGeometries::boresights(telemetry, i)) else {
            continue;
        };
        let r23 = solved.ss23;
        for pair in Pair::NON_REFERENCE {
            let mut r_p = *solved.get(pair);
            if let Some(model) = models.and_then(|m| m.get(pair)) {
                r_p = super::compensation::compensate(&r_p, model.eval(u));
            }
            let d = YawRollPitch::from_rotation(&(r_p.inverse() * r23)).to_array();
            let sum = sums.get_mut(pair).expect("non-reference pair");
            for (s, v) in sum.iter_mut().zip(d) {
                *s += v * v;
            }
        }
        n += 1;
    }
    if n == 0 {
        return Err(Error::InsufficientData(
            "no epoch with all three sensors valid inside the orbit ephemeris".into(),
        ));
    }
    let rms = |s: [f64; 3]| YawRollPitch::from_array(s.map(|v| (v / n as f64).sqrt()));
    Ok(PerModelPair {
        ss12: rms(sums.ss12),
        ss13: rms(sums.ss13),
    })
}
