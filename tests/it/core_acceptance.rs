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
fn installation_is_within_half_an_arcsec_per_axis_of_truth_plus_mean_thermal_offset() {
    let truth = two_days().truth.as_ref().unwrap();
    for s in alfe::domain::Sensor::ALL {
        for (axis, error) in ["X", "Y", "Z"]
            .iter()
            .zip(truth.installation_axis_error_arcsec.get(s))
        {
            assert!(*error <= 0.5, "{s} {axis}: {error:.3}″");
        }
    }
}

#[test]
fn the_chosen_model_reproduces_the_true_lfe_within_0_3_arcsec_per_angle() {
    let report = two_days();
    let truth = report.truth.as_ref().unwrap();
    let family = CalibrationParams::default().family;
    let errors = match family {
        alfe::domain::calibration::ModelFamily::PiecewiseFourier => &truth.fourier_vs_true_lfe,
        alfe::domain::calibration::ModelFamily::PeriodicSpline => &truth.spline_vs_true_lfe,
    };
    for pair in Pair::NON_REFERENCE {
        let e = errors.get(pair).unwrap();
        for (angle, v) in [("yaw", e.yaw), ("roll", e.roll), ("pitch", e.pitch)] {
            assert!(v <= 0.3, "{pair} {angle}: model − true LFE RMS {v:.3}″");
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
        // Per sample too (noise included): ss1 is the noisier sensor, yet within 1.15×.
        assert!(
            compensated_stats.rms_arcsec <= 1.15 * stats("ss23").rms_arcsec,
            "{pair}: per-sample {:.3}″ vs reference {:.3}″",
            compensated_stats.rms_arcsec,
            stats("ss23").rms_arcsec
        );
        assert!(
            compensated <= 1.15 * reference,
            "{pair}: compensated {compensated:.3}″ vs reference {reference:.3}″"
        );
        assert!(
            initial >= 3.0 * reference,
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
        assert!(
            raw.yaw.max(raw.roll).max(raw.pitch) > 50.0,
            "{pair} raw {raw:?}"
        );
        for (a, b) in installed.to_array().iter().zip(compensated.to_array()) {
            assert!(
                b < *a,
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
            assert_eq!(telemetry.t[row], e.t);
            if !(e.valid.get(a) & e.valid.get(b)) {
                continue;
            }
            let q = &telemetry.q_j2000_from_sensor;
            t.push(e.t);
            est.push(
                attitude
                    .initial(pair, &q.get(a)[row], &q.get(b)[row])
                    .unwrap(),
            );
            tru.push(Rotation3::from(e.q_j2000_from_body));
        }
        attitude_errors(&t, &est, &tru, 1.0, 30.0).rms_arcsec
    };
    for pair in Pair::ALL {
        let (triad, symmetric) = (
            rms(PairSolver::Triad, pair),
            rms(PairSolver::Symmetric, pair),
        );
        eprintln!("{pair}: TRIAD {triad:.3}″, symmetric {symmetric:.3}″ per-sample RMS");
        if pair == Pair::Ss23 {
            assert!(symmetric <= triad * 1.02, "{pair}: {symmetric} vs {triad}");
        } else {
            assert!(symmetric < 0.9 * triad, "{pair}: {symmetric} vs {triad}");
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
