//! `alfe simulate` and `alfe calibrate`: the offline chain on batch files, and the
//! report with the analogues of the paper's Tables 3, 4 and 5 and errors against truth.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Context;
use nalgebra::Rotation3;
use serde::{Deserialize, Serialize};

use crate::config::Config;
use crate::domain::calibration::{Calibration, CalibrationParams, calibrate, mode_difference_rms};
use crate::domain::compensation::{PairAttitude, compensate};
use crate::domain::evaluation::{
    AttitudeErrorStats, attitude_errors, installation_axis_errors_arcsec, rms_per_angle,
};
use crate::domain::installation::Installations;
use crate::domain::model::{
    FourierConfig, PerAngle, PiecewiseFourier, ResidualStats, SpatialModel,
};
use crate::domain::orbit::OrbitTrack;
use crate::domain::rotation::YawRollPitch;
use crate::domain::simulator::{
    EpochTruth, ImagingPlan, SimulatedControlPoint, SimulatedSpan, Simulator, SimulatorConfig,
};
use crate::domain::telemetry::AlignedTelemetry;
use crate::domain::{Instant, OrbitSample, Pair, PerModelPair, Sensor, StarSample};
use crate::files;
use crate::wire::QuaternionDto;

/// `simulation.json`: enough to regenerate the truth of a simulated directory.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SimulationManifest {
    pub simulator: SimulatorConfig,
    pub start: Instant,
    pub hours: f64,
}

impl SimulationManifest {
    pub fn simulator(&self) -> anyhow::Result<Simulator> {
        Simulator::new(self.simulator.clone()).context("rebuilding the simulator")
    }

    pub fn run(&self) -> anyhow::Result<SimulatedSpan> {
        Ok(self.simulator()?.run(self.start, self.hours * 3600.0))
    }
}

/// The service configuration matching a simulated satellite.
pub fn config_for(simulator: &Simulator) -> Config {
    let mut config = Config::default();
    let ground = simulator.ground_installations();
    for s in Sensor::ALL {
        config.satellite.sensors.get_mut(s).q_body_from_sensor =
            QuaternionDto::from(*ground.get(s));
    }
    config.satellite.camera.q_body_from_camera = simulator.q_body_from_camera().into();
    config.satellite.inclination_deg = simulator.inclination_deg();
    config
}

/// Simulate `hours` from `start` into `out`: batch files, `alfe.toml`, `simulation.json`.
pub fn simulate_to_dir(
    out: &Path,
    start: Instant,
    hours: f64,
    simulator_config: SimulatorConfig,
) -> anyhow::Result<String> {
    let manifest = SimulationManifest {
        simulator: simulator_config,
        start,
        hours,
    };
    let simulator = manifest.simulator()?;
    let span = simulator.run(start, hours * 3600.0);
    let tag = format!(
        "sim{}-{}",
        manifest.simulator.seed,
        start.tai_nanos() / 1_000_000_000
    );
    let files = files::write_batches(out, &tag, &span.star_samples, &span.orbit_samples)?;
    let points = simulated_control_points(
        &simulator,
        start,
        start.plus_seconds(hours * 3600.0),
        &ImagingPlan::default(),
    )?;
    let point_files = files::write_control_point_batches(
        out,
        &tag,
        &points.iter().map(|p| p.point.clone()).collect::<Vec<_>>(),
    )?;
    std::fs::write(out.join("alfe.toml"), config_for(&simulator).to_toml())
        .context("writing alfe.toml")?;
    files::write_json(&out.join("simulation.json"), &manifest)?;
    Ok(format!(
        "wrote {files} batch files ({} star-sensor samples, {} orbit samples), {point_files} \
         control-point files ({} points of {} images), alfe.toml and simulation.json to {}",
        span.star_samples.len(),
        span.orbit_samples.len(),
        points.len(),
        points
            .iter()
            .map(|p| p.point.image_id.as_str())
            .collect::<std::collections::HashSet<_>>()
            .len(),
        out.display()
    ))
}

/// The control points of the simulator's images starting in `[start, end)` under `plan`
/// (`ImagingPlan::default()`: 6 images a descending pass, 40 points each).
pub fn simulated_control_points(
    simulator: &Simulator,
    start: Instant,
    end: Instant,
    plan: &ImagingPlan,
) -> anyhow::Result<Vec<SimulatedControlPoint>> {
    let optics = crate::checkpoints::optics_of(simulator);
    let mut points = Vec::new();
    for image in simulator.images(start, end, plan) {
        points.extend(
            simulator
                .control_points(&image, plan, &optics)
                .with_context(|| format!("tracing the control points of {}", image.id.as_str()))?,
        );
    }
    Ok(points)
}

/// Samples with `start <= t < end`.
fn window<T: Clone>(
    samples: &[T],
    time: impl Fn(&T) -> Instant,
    start: Instant,
    end: Instant,
) -> Vec<T> {
    samples
        .iter()
        .filter(|s| (start..end).contains(&time(s)))
        .cloned()
        .collect()
}

/// Everything the offline report measured, for tests and for printing.
#[derive(Debug, Clone)]
pub struct OfflineReport {
    pub calibration: Calibration,
    pub table4: PerModelPair<Vec<(usize, PerAngle<ResidualStats>)>>,
    pub table5_calibration: ModeDifferenceTable,
    pub table5_holdout: Option<ModeDifferenceTable>,
    pub truth: Option<TruthScores>,
}

/// Mode differences RMS: raw (ground installations) → installation-calibrated → compensated.
#[derive(Debug, Clone, Copy)]
pub struct ModeDifferenceTable {
    pub raw: PerModelPair<YawRollPitch>,
    pub installed: PerModelPair<YawRollPitch>,
    pub compensated_fourier: PerModelPair<YawRollPitch>,
    pub compensated_spline: PerModelPair<YawRollPitch>,
}

/// Errors against the simulator's truth.
#[derive(Debug, Clone)]
pub struct TruthScores {
    /// Per sensor, X/Y/Z axis error of the on-orbit installation, arcsec.
    pub installation_axis_error_arcsec: crate::domain::PerSensor<[f64; 3]>,
    /// RMS per angle of (model − true LFE), arcsec.
    pub fourier_vs_true_lfe: PerModelPair<YawRollPitch>,
    pub spline_vs_true_lfe: PerModelPair<YawRollPitch>,
    /// Attitude errors on the evaluation span (the hold-out when there is one).
    pub attitude: Vec<(String, AttitudeErrorStats)>,
    pub evaluated_on_holdout: bool,
}

/// Calibrate a directory's first `calibration_hours` and score the rest (or the same
/// span when nothing is left) against truth when `simulation.json` is present.
pub fn offline_report(dir: &Path, calibration_hours: f64) -> anyhow::Result<OfflineReport> {
    let config_text = std::fs::read_to_string(dir.join("alfe.toml"))
        .with_context(|| format!("reading {}/alfe.toml", dir.display()))?;
    let config = Config::from_toml(&config_text)?;
    let (star, orbit) = files::read_batches(dir)?;
    let manifest_path = dir.join("simulation.json");
    if manifest_path.exists() {
        let manifest: SimulationManifest = files::read_json(&manifest_path)?;
        let (simulator, span) = (manifest.simulator()?, manifest.run()?);
        report_from_samples(
            &config,
            &star,
            &orbit,
            Some((&simulator, &span)),
            calibration_hours,
        )
    } else {
        report_from_samples(&config, &star, &orbit, None, calibration_hours)
    }
}

/// The report from samples in memory; `truth` is the simulator and its run over the
/// same span, when known.
pub fn report_from_samples(
    config: &Config,
    star: &[StarSample],
    orbit: &[OrbitSample],
    truth: Option<(&Simulator, &SimulatedSpan)>,
    calibration_hours: f64,
) -> anyhow::Result<OfflineReport> {
    let ground = config.ground_installations()?;
    let start = star.iter().map(|s| s.t).min().context("no samples")?;
    let end = star
        .iter()
        .map(|s| s.t)
        .max()
        .context("no samples")?
        .plus_seconds(1e-9);
    let split = start.plus_seconds(calibration_hours * 3600.0).min(end);
    let params = config.calibration_params();

    let cal_star = window(star, |s: &StarSample| s.t, start, split);
    let cal_orbit = window(
        orbit,
        |s: &OrbitSample| s.t,
        start.plus_seconds(-120.0),
        split.plus_seconds(120.0),
    );
    let calibration = calibrate(&cal_star, &cal_orbit, &ground, &params)?;

    let table4 = PerModelPair::from_fn(|pair| {
        let smoothed = calibration
            .lfe
            .smoothed
            .get(pair)
            .expect("non-reference pair");
        [1usize, 3, 5, 10, 20]
            .into_iter()
            .filter_map(|segments| {
                let fourier = FourierConfig {
                    segments,
                    ..params.fourier
                };
                PiecewiseFourier::fit(&calibration.lfe.arg_lat_deg, smoothed, &fourier)
                    .and_then(|m| m.residuals(&calibration.lfe.arg_lat_deg, smoothed))
                    .ok()
                    .map(|stats| (segments, stats))
            })
            .collect()
    });

    let orbit_track = OrbitTrack::new(orbit, params.orbit_max_gap_s)?;
    let table5 = |samples: &[StarSample]| -> anyhow::Result<ModeDifferenceTable> {
        let telemetry = AlignedTelemetry::from_samples(samples);
        let installed = &calibration.installation.installations;
        let fourier = models_of(&calibration, |m| {
            SpatialModel::PiecewiseFourier(m.fourier.clone())
        });
        let spline = models_of(&calibration, |m| {
            SpatialModel::PeriodicSpline(m.spline.clone())
        });
        let rms = |inst: &Installations, models| {
            mode_difference_rms(&telemetry, &orbit_track, inst, &params.lfe, models)
        };
        Ok(ModeDifferenceTable {
            raw: rms(&ground, None)?,
            installed: rms(installed, None)?,
            compensated_fourier: rms(installed, Some(&fourier))?,
            compensated_spline: rms(installed, Some(&spline))?,
        })
    };
    let table5_calibration = table5(&cal_star)?;
    let holdout_star = window(star, |s: &StarSample| s.t, split, end);
    let table5_holdout = if holdout_star.is_empty() {
        None
    } else {
        Some(table5(&holdout_star)?)
    };

    let truth = match truth {
        Some((simulator, span)) => Some(score_against_truth(
            simulator,
            span,
            &calibration,
            &orbit_track,
            &params,
            split,
        )?),
        None => None,
    };
    Ok(OfflineReport {
        calibration,
        table4,
        table5_calibration,
        table5_holdout,
        truth,
    })
}

fn models_of(
    calibration: &Calibration,
    pick: impl Fn(&crate::domain::calibration::PairModels) -> SpatialModel,
) -> PerModelPair<SpatialModel> {
    PerModelPair {
        ss12: pick(&calibration.models.ss12),
        ss13: pick(&calibration.models.ss13),
    }
}

fn score_against_truth(
    simulator: &Simulator,
    span: &SimulatedSpan,
    calibration: &Calibration,
    orbit: &OrbitTrack,
    params: &CalibrationParams,
    split: Instant,
) -> anyhow::Result<TruthScores> {
    let (cal_truth, holdout_truth): (Vec<&EpochTruth>, Vec<&EpochTruth>) = span
        .truth
        .iter()
        .filter(|e| !e.in_gap)
        .partition(|e| e.t < split);
    let cal_truth_owned: Vec<EpochTruth> = cal_truth.iter().map(|e| **e).collect();
    let expected = simulator
        .expected_installations(&cal_truth_owned)
        .map(|_, q| q.to_rotation_matrix());
    let installed = &calibration.installation.installations;

    // The true LFE from the simulator's own thermal model and pair geometry
    // (`Simulator::true_lfe`, independent of `domain::lfe`), with the calibrated
    // installations, so that what is scored is the model alone (the installations are
    // scored against the simulator's expectation above).
    let mut true_lfe = PerModelPair::<Vec<(f64, YawRollPitch)>>::default();
    for e in cal_truth.iter().filter(|e| e.all_valid()) {
        let lfe = simulator.true_lfe(e, installed, params.lfe.solver);
        for pair in Pair::NON_REFERENCE {
            true_lfe
                .get_mut(pair)
                .expect("non-reference pair")
                .push((e.arg_lat_deg, *lfe.get(pair).expect("non-reference pair")));
        }
    }
    let model_error = |pair: Pair, model: &dyn Fn(f64) -> YawRollPitch| {
        let list = true_lfe.get(pair).expect("non-reference pair");
        rms_per_angle(list.iter().map(|(u, d)| {
            let m = model(*u);
            YawRollPitch::from_array([m.yaw - d.yaw, m.roll - d.roll, m.pitch - d.pitch])
        }))
    };
    let fourier_vs_true_lfe = PerModelPair::from_fn(|pair| {
        let m = &calibration
            .models
            .get(pair)
            .expect("non-reference pair")
            .fourier;
        model_error(pair, &|u| m.eval(u))
    });
    let spline_vs_true_lfe = PerModelPair::from_fn(|pair| {
        let m = &calibration
            .models
            .get(pair)
            .expect("non-reference pair")
            .spline;
        model_error(pair, &|u| m.eval(u))
    });

    let evaluated_on_holdout = !holdout_truth.is_empty();
    let eval_truth = if evaluated_on_holdout {
        holdout_truth
    } else {
        cal_truth
    };
    let attitude = attitude_scores(span, &eval_truth, calibration, orbit, params)?;
    Ok(TruthScores {
        installation_axis_error_arcsec: installation_axis_errors_arcsec(installed, &expected),
        fourier_vs_true_lfe,
        spline_vs_true_lfe,
        attitude,
        evaluated_on_holdout,
    })
}

/// Per pair: the initial and compensated attitude against truth, where the pair's
/// two sensors are valid.
fn attitude_scores(
    span: &SimulatedSpan,
    truth: &[&EpochTruth],
    calibration: &Calibration,
    orbit: &OrbitTrack,
    params: &CalibrationParams,
) -> anyhow::Result<Vec<(String, AttitudeErrorStats)>> {
    let (first, last) = (truth[0].t, truth[truth.len() - 1].t);
    let samples = window(
        &span.star_samples,
        |s: &StarSample| s.t,
        first,
        last.plus_seconds(1e-9),
    );
    let telemetry = AlignedTelemetry::from_samples(&samples);
    let attitude = PairAttitude::new(&calibration.installation.installations, params.lfe.solver)?;
    let mut rows = Vec::new();
    for pair in Pair::ALL {
        let (a, b) = pair.sensors();
        let models: Vec<(&str, Option<SpatialModel>)> = match calibration.models.get(pair) {
            None => vec![("", None)],
            Some(m) => vec![
                (" initial", None),
                (
                    " compensated (Fourier)",
                    Some(SpatialModel::PiecewiseFourier(m.fourier.clone())),
                ),
                (
                    " compensated (spline)",
                    Some(SpatialModel::PeriodicSpline(m.spline.clone())),
                ),
            ],
        };
        for (label, model) in models {
            let (mut t, mut est, mut tru) = (Vec::new(), Vec::new(), Vec::new());
            let mut row = 0usize;
            for e in truth {
                while row < telemetry.len() && telemetry.t(row) < e.t {
                    row += 1;
                }
                if row == telemetry.len() || telemetry.t(row) != e.t {
                    continue;
                }
                if !(telemetry.valid(a, row) && telemetry.valid(b, row)) {
                    continue;
                }
                let q = |sensor| telemetry.q_j2000_from_sensor(sensor, row);
                let Ok(initial) = attitude.initial(pair, q(a), q(b)) else {
                    continue;
                };
                let estimate = match &model {
                    None => initial,
                    Some(m) => {
                        let Ok(u) = orbit.arg_lat_deg_at(e.t) else {
                            continue;
                        };
                        compensate(&initial, m.eval(u))
                    }
                };
                t.push(e.t);
                est.push(estimate);
                tru.push(Rotation3::from(e.q_j2000_from_body));
            }
            let stats = attitude_errors(
                &t,
                &est,
                &tru,
                params.lfe.max_step_s,
                params.lfe.mean_half_window_s,
            );
            rows.push((format!("{pair}{label}"), stats));
        }
    }
    Ok(rows)
}

fn angles_row(out: &mut String, label: &str, v: YawRollPitch) {
    let _ = writeln!(
        out,
        "| {label} | {:.3} | {:.3} | {:.3} |",
        v.yaw, v.roll, v.pitch
    );
}

impl std::fmt::Display for OfflineReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut out = String::new();
        let c = &self.calibration;
        let _ = writeln!(
            out,
            "# alfe calibration report\n\nwindow {} → {}, epoch {}; {} epochs with all sensors valid used for installation, {} LFE rows\n",
            c.window_start,
            c.window_end,
            c.epoch,
            c.installation.epochs_used,
            c.lfe.len()
        );
        let _ = writeln!(
            out,
            "## On-orbit installation (eq 2–6)\n\n| sensor | correction from ground (″) | orthonormalisation X/Y/Z (″) |\n|---|---|---|"
        );
        for s in Sensor::ALL {
            let o = c.installation.orthonormalisation_arcsec.get(s);
            let _ = writeln!(
                out,
                "| {s} | {:.2} | {:.3} / {:.3} / {:.3} |",
                c.installation.correction_arcsec.get(s),
                o[0],
                o[1],
                o[2]
            );
        }
        let _ = writeln!(
            out,
            "\n## Table 3 — model residuals (smoothed LFE − model), arcsec\n\n| pair | model | angle | mean | RMS | max | min |\n|---|---|---|---|---|---|---|"
        );
        for pair in Pair::NON_REFERENCE {
            let m = c.models.get(pair).expect("non-reference pair");
            for (name, stats) in [
                (
                    format!(
                        "Fourier {}×{}",
                        m.fourier.config().segments,
                        m.fourier.config().harmonics
                    ),
                    &m.fourier_residuals,
                ),
                (
                    format!("spline {} knots", m.spline.knots()),
                    &m.spline_residuals,
                ),
            ] {
                for (angle, s) in [
                    ("yaw", &stats.yaw),
                    ("roll", &stats.roll),
                    ("pitch", &stats.pitch),
                ] {
                    let _ = writeln!(
                        out,
                        "| ss23–{pair} | {name} | {angle} | {:.3} | {:.3} | {:.3} | {:.3} |",
                        s.mean, s.rms, s.max, s.min
                    );
                }
            }
        }
        let _ = writeln!(
            out,
            "\n## Table 4 — residuals vs segments K (J = {}), arcsec\n\n| pair | K | RMS yaw/roll/pitch | max abs yaw/roll/pitch |\n|---|---|---|---|",
            c.models.ss12.fourier.config().harmonics
        );
        for pair in Pair::NON_REFERENCE {
            for (k, stats) in self.table4.get(pair).expect("non-reference pair") {
                let max_abs = |s: &ResidualStats| s.max.abs().max(s.min.abs());
                let _ = writeln!(
                    out,
                    "| ss23–{pair} | {k} | {:.3} / {:.3} / {:.3} | {:.3} / {:.3} / {:.3} |",
                    stats.yaw.rms,
                    stats.roll.rms,
                    stats.pitch.rms,
                    max_abs(&stats.yaw),
                    max_abs(&stats.roll),
                    max_abs(&stats.pitch)
                );
            }
        }
        for (title, table) in [
            ("calibration span", Some(&self.table5_calibration)),
            ("hold-out span", self.table5_holdout.as_ref()),
        ] {
            let Some(t) = table else { continue };
            let _ = writeln!(
                out,
                "\n## Table 5 — mode difference RMS, {title}, arcsec\n\n| pair / stage | yaw | roll | pitch |\n|---|---|---|---|"
            );
            for pair in Pair::NON_REFERENCE {
                let g = |p: &PerModelPair<YawRollPitch>| *p.get(pair).expect("non-reference pair");
                angles_row(&mut out, &format!("ss23–{pair} raw"), g(&t.raw));
                angles_row(
                    &mut out,
                    &format!("ss23–{pair} installation-calibrated"),
                    g(&t.installed),
                );
                angles_row(
                    &mut out,
                    &format!("ss23–{pair} compensated (Fourier)"),
                    g(&t.compensated_fourier),
                );
                angles_row(
                    &mut out,
                    &format!("ss23–{pair} compensated (spline)"),
                    g(&t.compensated_spline),
                );
            }
        }
        if let Some(truth) = &self.truth {
            let _ = writeln!(
                out,
                "\n## Against the simulator's truth\n\nInstallation axis errors vs truth + mean thermal offset (″):\n\n| sensor | X | Y | Z |\n|---|---|---|---|"
            );
            for s in Sensor::ALL {
                let e = truth.installation_axis_error_arcsec.get(s);
                let _ = writeln!(out, "| {s} | {:.3} | {:.3} | {:.3} |", e[0], e[1], e[2]);
            }
            let _ = writeln!(
                out,
                "\nModel − true LFE, RMS (″):\n\n| pair / model | yaw | roll | pitch |\n|---|---|---|---|"
            );
            for pair in Pair::NON_REFERENCE {
                angles_row(
                    &mut out,
                    &format!("ss23–{pair} Fourier"),
                    *truth.fourier_vs_true_lfe.get(pair).expect("pair"),
                );
                angles_row(
                    &mut out,
                    &format!("ss23–{pair} spline"),
                    *truth.spline_vs_true_lfe.get(pair).expect("pair"),
                );
            }
            let span = if truth.evaluated_on_holdout {
                "hold-out span"
            } else {
                "calibration span (no hold-out)"
            };
            let _ = writeln!(
                out,
                "\nAttitude error vs truth, {span} (″):\n\n| attitude | RMS per sample | low-frequency RMS (±T_LFE) | low-frequency max | epochs |\n|---|---|---|---|---|"
            );
            for (label, s) in &truth.attitude {
                let _ = writeln!(
                    out,
                    "| {label} | {:.3} | {:.3} | {:.3} | {} |",
                    s.rms_arcsec, s.low_frequency_rms_arcsec, s.low_frequency_max_arcsec, s.epochs
                );
            }
        }
        f.write_str(&out)
    }
}
