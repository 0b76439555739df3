//! Issue 2's acceptance: the core against the simulator's truth.
//!
//! One 48 h simulation: the first day calibrates, the second is the hold-out.

use std::sync::OnceLock;

use nalgebra::{Rotation3, UnitQuaternion, Vector3};
use proptest::prelude::*;

use alfe::domain::attitude::PairSolver;
use alfe::domain::calibration::{CalibrationParams, calibrate};
use alfe::domain::compensation::PairAttitude;
use alfe::domain::evaluation::attitude_errors;
use alfe::domain::installation::Installations;
use alfe::domain::simulator::{Simulator, SimulatorConfig};
use alfe::domain::telemetry::AlignedTelemetry;
use alfe::domain::{Error, Instant, OrbitSample, Pair, StarSample};
use alfe::report::{OfflineReport, config_for, report_from_samples};

// Acceptance thresholds, each set within about 2× of the value measured on the default
// simulation (the measured values are printed beside them when the tests run; the
// measured worst case is in each comment).
/// Installation axis error vs truth + mean thermal offset, arcsec (measured ≤ 0.014″).
const INSTALLATION_AXIS_ARCSEC: f64 = 0.03;
/// RMS of (model − true LFE) per angle, arcsec: spline (measured ≤ 0.033″) and piecewise
/// Fourier (measured ≤ 0.047″).
const SPLINE_VS_TRUE_LFE_ARCSEC: f64 = 0.07;
const FOURIER_VS_TRUE_LFE_ARCSEC: f64 = 0.1;
/// Compensated non-reference attitude error over the reference mode's: per sample and
/// low-frequency (upper bounds; measured ≤ 1.111× and ≤ 1.015×), and the uncompensated
/// one (lower bound; measured ≥ 3.48×).
const PER_SAMPLE_RATIO: f64 = 1.15;
const LOW_FREQUENCY_RATIO: f64 = 1.15;
const INITIAL_RATIO: f64 = 3.0;
/// The launch shift must show in the raw mode difference (lower bound, measured ≥ 196.6″).
const RAW_MODE_DIFFERENCE_ARCSEC: f64 = 100.0;
/// Compensated over installation-calibrated mode difference, per angle (upper bound,
/// measured ≤ 0.607).
const COMPENSATED_OVER_INSTALLED: f64 = 1.0;
/// Symmetric-solver over TRIAD per-sample error: ss23 (no worse; measured 0.922) and
/// ss12/ss13 (better; measured ≤ 0.886).
const SYMMETRIC_OVER_TRIAD_REFERENCE: f64 = 1.02;
const SYMMETRIC_OVER_TRIAD_NON_REFERENCE: f64 = 0.9;

fn two_days() -> &'static OfflineReport {
    static REPORT: OnceLock<OfflineReport> = OnceLock::new();
    REPORT.get_or_init(|| {
        let simulator = Simulator::new(SimulatorConfig::default()).unwrap();
        let start = SimulatorConfig::default().reference_epoch;
        let span = simulator.run(start, 48.0 * 3600.0);
        let config = config_for(&simulator);
        let report = report_from_samples(
            &config,
            &span.star_samples,
            &span.orbit_samples,
            Some((&simulator, &span)),
            24.0,
        )
        .unwrap();
        eprintln!("{report}");
        report
    })
}

#[test]
fn installation_is_within_a_few_hundredths_of_an_arcsec_per_axis_of_truth_plus_mean_thermal_offset()
{
    let truth = two_days().truth.as_ref().unwrap();
    for s in alfe::domain::Sensor::ALL {
        for (axis, error) in ["X", "Y", "Z"]
            .iter()
            .zip(truth.installation_axis_error_arcsec.get(s))
        {
            eprintln!(
                "installation {s} {axis}: {error:.3}″ (threshold {INSTALLATION_AXIS_ARCSEC}″)"
            );
            assert!(
                *error <= INSTALLATION_AXIS_ARCSEC,
                "{s} {axis}: {error:.3}″"
            );
        }
    }
}

/// Both model families (the spline compensation uses by default, and the paper's
/// piecewise Fourier) against the simulator's own true LFE (`Simulator::true_lfe`).
#[test]
fn both_models_reproduce_the_simulators_true_lfe_per_angle() {
    let truth = two_days().truth.as_ref().unwrap();
    for (family, errors, threshold) in [
        (
            "spline",
            &truth.spline_vs_true_lfe,
            SPLINE_VS_TRUE_LFE_ARCSEC,
        ),
        (
            "Fourier",
            &truth.fourier_vs_true_lfe,
            FOURIER_VS_TRUE_LFE_ARCSEC,
        ),
    ] {
        for pair in Pair::NON_REFERENCE {
            let e = errors.get(pair).unwrap();
            for (angle, v) in [("yaw", e.yaw), ("roll", e.roll), ("pitch", e.pitch)] {
                eprintln!(
                    "{pair} {angle}: {family} − true LFE RMS {v:.3}″ (threshold {threshold}″)"
                );
                assert!(
                    v <= threshold,
                    "{pair} {angle}: {family} − true LFE RMS {v:.3}″"
                );
            }
        }
    }
}

#[test]
fn compensated_non_reference_modes_match_the_reference_mode_on_the_hold_out_day() {
    let truth = two_days().truth.as_ref().unwrap();
    assert!(truth.evaluated_on_holdout);
    let family = match CalibrationParams::default().family {
        alfe::domain::calibration::ModelFamily::PiecewiseFourier => "Fourier",
        alfe::domain::calibration::ModelFamily::PeriodicSpline => "spline",
    };
    let stats = |label: &str| {
        truth
            .attitude
            .iter()
            .find(|(l, _)| l == label)
            .map(|(_, s)| *s)
            .unwrap_or_else(|| panic!("no row {label}"))
    };
    let reference = stats("ss23").low_frequency_rms_arcsec;
    for pair in ["ss12", "ss13"] {
        let initial = stats(&format!("{pair} initial")).low_frequency_rms_arcsec;
        let compensated_stats = stats(&format!("{pair} compensated ({family})"));
        let compensated = compensated_stats.low_frequency_rms_arcsec;
        // Per sample too (noise included): ss1 is the noisier sensor, yet close.
        eprintln!(
            "{pair}: per-sample {:.3}″ = {:.3}× the reference (threshold {PER_SAMPLE_RATIO}×); \
             low-frequency compensated {:.3}× (threshold {LOW_FREQUENCY_RATIO}×), \
             initial {:.2}× (threshold ≥ {INITIAL_RATIO}×)",
            compensated_stats.rms_arcsec,
            compensated_stats.rms_arcsec / stats("ss23").rms_arcsec,
            compensated / reference,
            initial / reference
        );
        assert!(
            compensated_stats.rms_arcsec <= PER_SAMPLE_RATIO * stats("ss23").rms_arcsec,
            "{pair}: per-sample {:.3}″ vs reference {:.3}″",
            compensated_stats.rms_arcsec,
            stats("ss23").rms_arcsec
        );
        assert!(
            compensated <= LOW_FREQUENCY_RATIO * reference,
            "{pair}: compensated {compensated:.3}″ vs reference {reference:.3}″"
        );
        assert!(
            initial >= INITIAL_RATIO * reference,
            "{pair}: uncompensated {initial:.3}″ is not several times the reference {reference:.3}″"
        );
    }
}

#[test]
fn compensation_removes_most_of_the_mode_difference_on_the_hold_out_day() {
    let report = two_days();
    let t = report.table5_holdout.as_ref().unwrap();
    for pair in Pair::NON_REFERENCE {
        let raw = t.raw.get(pair).unwrap();
        let installed = t.installed.get(pair).unwrap();
        let compensated = t.compensated_spline.get(pair).unwrap();
        let largest_raw = raw.yaw.max(raw.roll).max(raw.pitch);
        eprintln!(
            "{pair}: largest raw mode difference {largest_raw:.1}″ (threshold > {RAW_MODE_DIFFERENCE_ARCSEC}″); \
             compensated/installed per angle {:.3?} (threshold < {COMPENSATED_OVER_INSTALLED})",
            std::array::from_fn::<f64, 3, _>(
                |a| compensated.to_array()[a] / installed.to_array()[a]
            )
        );
        assert!(
            largest_raw > RAW_MODE_DIFFERENCE_ARCSEC,
            "{pair} raw {raw:?}"
        );
        for (a, b) in installed.to_array().iter().zip(compensated.to_array()) {
            assert!(
                b < COMPENSATED_OVER_INSTALLED * *a,
                "{pair}: compensated {compensated:?} vs installed {installed:?}"
            );
        }
    }
}

/// TRIAD trusts its first vector; in ss12/ss13 that is the noisier ss1. Measured on
/// noise-only data (no thermal error), against the known true installations.
#[test]
fn the_symmetric_solver_beats_triad_on_non_reference_pairs() {
    let config = SimulatorConfig {
        thermal_scale: 0.0,
        outlier_probability: 0.0,
        ..SimulatorConfig::default()
    };
    let simulator = Simulator::new(config).unwrap();
    let span = simulator.run(SimulatorConfig::default().reference_epoch, 2.0 * 3600.0);
    let installations: Installations = simulator
        .true_installations()
        .map(|_, q| q.to_rotation_matrix());
    let telemetry = AlignedTelemetry::from_samples(&span.star_samples);
    let rms = |solver: PairSolver, pair: Pair| {
        let attitude = PairAttitude::new(&installations, solver).unwrap();
        let (a, b) = pair.sensors();
        let (mut t, mut est, mut tru) = (Vec::new(), Vec::new(), Vec::new());
        for (row, e) in span.truth.iter().filter(|e| !e.in_gap).enumerate() {
            assert_eq!(telemetry.t(row), e.t);
            if !(e.valid.get(a) & e.valid.get(b)) {
                continue;
            }
            let q = |sensor| telemetry.q_j2000_from_sensor(sensor, row);
            t.push(e.t);
            est.push(attitude.initial(pair, q(a), q(b)).unwrap());
            tru.push(Rotation3::from(e.q_j2000_from_body));
        }
        attitude_errors(&t, &est, &tru, 1.0, 30.0).rms_arcsec
    };
    for pair in Pair::ALL {
        let (triad, symmetric) = (
            rms(PairSolver::Triad, pair),
            rms(PairSolver::Symmetric, pair),
        );
        eprintln!(
            "{pair}: TRIAD {triad:.3}″, symmetric {symmetric:.3}″ per-sample RMS, ratio {:.4} \
             (threshold {})",
            symmetric / triad,
            if pair == Pair::Ss23 {
                format!("≤ {SYMMETRIC_OVER_TRIAD_REFERENCE}")
            } else {
                format!("< {SYMMETRIC_OVER_TRIAD_NON_REFERENCE}")
            }
        );
        if pair == Pair::Ss23 {
            assert!(
                symmetric <= triad * SYMMETRIC_OVER_TRIAD_REFERENCE,
                "{pair}: {symmetric} vs {triad}"
            );
        } else {
            assert!(
                symmetric < SYMMETRIC_OVER_TRIAD_NON_REFERENCE * triad,
                "{pair}: {symmetric} vs {triad}"
            );
        }
    }
}

fn ground() -> Installations {
    Simulator::new(SimulatorConfig::default())
        .unwrap()
        .ground_installations()
        .map(|_, q| q.to_rotation_matrix())
}

#[test]
fn empty_and_all_invalid_spans_are_typed_errors() {
    let params = CalibrationParams::default();
    let orbit = [OrbitSample {
        t: SimulatorConfig::default().reference_epoch,
        position_m: Vector3::new(7.0e6, 0.0, 0.0),
        velocity_mps: Vector3::new(0.0, 1.0e3, 7.4e3),
    }];
    assert!(matches!(
        calibrate(&[], &orbit, &ground(), &params),
        Err(Error::InsufficientData(_))
    ));
    let simulator = Simulator::new(SimulatorConfig::default()).unwrap();
    let mut span = simulator.run(SimulatorConfig::default().reference_epoch, 600.0);
    span.star_samples.iter_mut().for_each(|s| s.valid = false);
    assert!(matches!(
        calibrate(&span.star_samples, &span.orbit_samples, &ground(), &params),
        Err(Error::InsufficientData(_))
    ));
    assert!(matches!(
        calibrate(&span.star_samples, &[], &ground(), &params),
        Err(Error::InsufficientData(_))
    ));
}

fn arbitrary_sample() -> impl Strategy<Value = StarSample> {
    (0usize..3, 0i64..4000, any::<[f64; 4]>(), any::<bool>()).prop_map(|(s, k, q, valid)| {
        let raw = nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]);
        StarSample {
            sensor: alfe::domain::Sensor::ALL[s],
            t: SimulatorConfig::default()
                .reference_epoch
                .plus_seconds(k as f64 * 0.25),
            // Whatever the numbers, the boundary only lets unit quaternions in; model that.
            q_j2000_from_sensor: UnitQuaternion::try_new(raw, 1e-12)
                .unwrap_or_else(UnitQuaternion::identity),
            valid,
        }
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn calibration_never_panics_on_arbitrary_telemetry(
        samples in prop::collection::vec(arbitrary_sample(), 0..300),
        min_epochs in 1usize..50,
    ) {
        let simulator = Simulator::new(SimulatorConfig::default()).unwrap();
        let t0: Instant = SimulatorConfig::default().reference_epoch;
        let orbit: Vec<OrbitSample> = (0..1000)
            .map(|k| {
                let t = t0.plus_seconds(k as f64);
                let (position_m, velocity_mps) = simulator.orbit_state(t);
                OrbitSample { t, position_m, velocity_mps }
            })
            .collect();
        let params = CalibrationParams { min_installation_epochs: min_epochs, ..CalibrationParams::default() };
        let _ = calibrate(&samples, &orbit, &ground(), &params);
    }
}

/// RMS over rows and angles of `estimate[labels[a]] − truth[a]`, arcsec.
fn labelled_rms(estimate: &[[f64; 3]], truth: &[[f64; 3]], labels: [usize; 3]) -> f64 {
    let sum: f64 = estimate
        .iter()
        .zip(truth)
        .map(|(e, t)| (0..3).map(|a| (e[labels[a]] - t[a]).powi(2)).sum::<f64>())
        .sum();
    (sum / (3 * truth.len()) as f64).sqrt()
}

fn rms_of(v: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x * x, n + 1));
    (sum / n as f64).sqrt()
}

/// Issue 12: the yaw/roll/pitch labels of the extracted LFE (`LfeSeries::smoothed`, what
/// `lfe_arcsec` reports) and of the fitted models are the simulator's.
///
/// The thermal error is put on one sensor-frame axis of one sensor at a time, noise off.
/// A bent bracket cannot move the LFE about one body axis only: every non-reference pair
/// shares a sensor with the reference pair and solves its attitude from two boresights,
/// so one boresight's tilt spreads over the three angles in a fixed ratio. The
/// simulator's independent truth (`Simulator::true_lfe`) gives that split, and:
/// - the extraction and the model put the same amount on the same label, and every other
///   assignment of the three labels misses by far more;
/// - the three tilts are chosen so that ss13's LFE lands mostly on yaw, roll and pitch in
///   turn: the extraction's largest angle is the truth's, the other two are small;
/// - a turn about the boresight (sensor Z) is invisible to boresight-only pairs: no LFE.
#[test]
fn lfe_labels_match_the_simulators_per_axis_truth() {
    use alfe::domain::{PerSensor, Sensor};
    const LABELS: [&str; 3] = ["yaw", "roll", "pitch"];
    const PERMUTATIONS: [[usize; 3]; 6] = [
        [0, 1, 2],
        [0, 2, 1],
        [1, 0, 2],
        [1, 2, 0],
        [2, 0, 1],
        [2, 1, 0],
    ];
    // Measured (noise-free, 12 h): extraction − truth ≤ 0.0021″, model − truth ≤ 0.0052″;
    // the best wrong labelling is ≥ 68× worse; on ss13 the two lesser angles are ≤ 0.22 of
    // the largest; a boresight turn leaves ≤ 1.7e-7″ (rounding). Bounds about 2× those.
    const EXTRACTED_VS_TRUTH_ARCSEC: f64 = 0.0045;
    const MODEL_VS_TRUTH_ARCSEC: f64 = 0.011;
    const WRONG_LABELS_AT_LEAST: f64 = 34.0;
    const LESSER_ANGLES_AT_MOST: f64 = 0.44;
    const BORESIGHT_TURN_ARCSEC: f64 = 4e-7;
    let params = CalibrationParams::default();
    let start = SimulatorConfig::default().reference_epoch;
    let mut ss13_dominant = Vec::new();
    for (sensor, axis) in [
        (Sensor::Ss3, 0),
        (Sensor::Ss2, 1),
        (Sensor::Ss1, 1),
        (Sensor::Ss1, 2),
    ] {
        let mut thermal_axis_scale = PerSensor::from_fn(|_| [0.0; 3]);
        thermal_axis_scale.get_mut(sensor)[axis] = 1.0;
        let simulator = Simulator::new(SimulatorConfig {
            noise: false,
            gaps: false,
            thermal_axis_scale,
            ..SimulatorConfig::default()
        })
        .unwrap();
        let span = simulator.run(start, 12.0 * 3600.0);
        let ground = simulator
            .ground_installations()
            .map(|_, q| q.to_rotation_matrix());
        let calibration =
            calibrate(&span.star_samples, &span.orbit_samples, &ground, &params).unwrap();
        let installed = &calibration.installation.installations;
        let lfe = &calibration.lfe;
        let truth_at: std::collections::HashMap<Instant, &alfe::domain::simulator::EpochTruth> =
            span.truth.iter().map(|e| (e.t, e)).collect();
        let truths: Vec<_> = lfe
            .t
            .iter()
            .map(|t| simulator.true_lfe(truth_at[t], installed, params.lfe.solver))
            .collect();
        let about_boresight = axis == 2;
        for pair in Pair::NON_REFERENCE {
            let truth: Vec<[f64; 3]> = truths
                .iter()
                .map(|d| d.get(pair).unwrap().to_array())
                .collect();
            let extracted: Vec<[f64; 3]> = lfe
                .smoothed
                .get(pair)
                .unwrap()
                .iter()
                .map(|d| d.to_array())
                .collect();
            let model = calibration.models.get(pair).unwrap().chosen(params.family);
            let modelled: Vec<[f64; 3]> = lfe
                .arg_lat_deg
                .iter()
                .map(|&u| model.eval(u).to_array())
                .collect();
            let per_axis = |v: &[[f64; 3]]| -> [f64; 3] {
                std::array::from_fn(|a| rms_of(v.iter().map(|r| r[a])))
            };
            let (true_rms, extracted_rms) = (per_axis(&truth), per_axis(&extracted));
            eprintln!(
                "{sensor} axis {axis}, {pair}: RMS yaw/roll/pitch true {:.4}/{:.4}/{:.4}″, \
                 extracted {:.4}/{:.4}/{:.4}″",
                true_rms[0],
                true_rms[1],
                true_rms[2],
                extracted_rms[0],
                extracted_rms[1],
                extracted_rms[2]
            );
            if about_boresight {
                let largest = extracted_rms.into_iter().fold(0.0, f64::max);
                eprintln!(
                    "  boresight turn: largest extracted {largest:.1e}″ (bound {BORESIGHT_TURN_ARCSEC:.0e}″)"
                );
                assert!(
                    largest <= BORESIGHT_TURN_ARCSEC,
                    "{sensor} {pair}: {extracted_rms:?}"
                );
                continue;
            }
            for (what, estimate, bound) in [
                ("extracted", &extracted, EXTRACTED_VS_TRUTH_ARCSEC),
                ("model", &modelled, MODEL_VS_TRUTH_ARCSEC),
            ] {
                let errors = PERMUTATIONS.map(|labels| labelled_rms(estimate, &truth, labels));
                let best_wrong = errors[1..].iter().copied().fold(f64::INFINITY, f64::min);
                eprintln!(
                    "  {what}: RMS vs truth {:.4}″ (bound {bound}″) with the labels as they are; \
                     best other labelling {best_wrong:.4}″ = {:.0}× (bound ≥ {WRONG_LABELS_AT_LEAST}×)",
                    errors[0],
                    best_wrong / errors[0]
                );
                assert!(
                    errors[0] <= bound,
                    "{sensor} axis {axis}, {pair} {what}: {:.4}″ from the truth",
                    errors[0]
                );
                for (labels, e) in PERMUTATIONS.iter().zip(errors).skip(1) {
                    assert!(
                        e >= WRONG_LABELS_AT_LEAST * errors[0],
                        "{sensor} axis {axis}, {pair} {what}: labels {labels:?} fit as well ({e:.4}″)"
                    );
                }
            }
            if pair == Pair::Ss13 {
                let dominant =
                    |rms: &[f64; 3]| (0..3).max_by(|&a, &b| rms[a].total_cmp(&rms[b])).unwrap();
                let (truth_axis, extracted_axis) = (dominant(&true_rms), dominant(&extracted_rms));
                let lesser = (0..3)
                    .filter(|&a| a != extracted_axis)
                    .map(|a| extracted_rms[a] / extracted_rms[extracted_axis])
                    .fold(0.0, f64::max);
                eprintln!(
                    "  lands on {} (truth: {}); lesser angles ≤ {lesser:.2} of it (bound {LESSER_ANGLES_AT_MOST})",
                    LABELS[extracted_axis], LABELS[truth_axis]
                );
                assert_eq!(
                    extracted_axis, truth_axis,
                    "{sensor} axis {axis}: {extracted_rms:?} vs {true_rms:?}"
                );
                assert!(
                    lesser <= LESSER_ANGLES_AT_MOST,
                    "{sensor} axis {axis}: {extracted_rms:?}"
                );
                ss13_dominant.push(truth_axis);
            }
        }
    }
    ss13_dominant.sort();
    assert_eq!(
        ss13_dominant,
        [0, 1, 2],
        "each angle should be the dominant one once"
    );
}
