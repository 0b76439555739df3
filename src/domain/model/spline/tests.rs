use super::*;
use crate::domain::model::test_support::{
    TestRng, largest, noisy_samples, orbit_track, rms_against, smooth_truth, thermal_truth,
    wiggly_truth,
};

fn max_abs_difference(a: YawRollPitch, b: YawRollPitch) -> f64 {
    (a.yaw - b.yaw)
        .abs()
        .max((a.roll - b.roll).abs())
        .max((a.pitch - b.pitch).abs())
}

fn random_spline(knots: usize, seed: u64) -> Vec<YawRollPitch> {
    let mut rng = TestRng::new(seed);
    (0..knots)
        .map(|_| YawRollPitch {
            yaw: 20.0 * (rng.uniform() - 0.5),
            roll: 20.0 * (rng.uniform() - 0.5),
            pitch: 20.0 * (rng.uniform() - 0.5),
        })
        .collect()
}

#[test]
fn recovers_a_spline_from_its_own_samples() {
    let truth = random_spline(24, 3);
    let (u, _) = orbit_track(30_000, 2.0);
    let values: Vec<_> = u.iter().map(|&u| eval_coefficients(&truth, u)).collect();
    let model = PeriodicSpline::fit(&u, &values, 24, 1e-12).unwrap();
    let worst = model
        .coefficients()
        .iter()
        .zip(&truth)
        .map(|(a, b)| max_abs_difference(*a, *b))
        .fold(0.0, f64::max);
    assert!(worst < 1e-6, "coefficient error {worst:e}");
    assert!(model.fit_residuals().roll.rms < 1e-7);
    assert_eq!(model.knots(), 24);
    assert_eq!(model.empty_intervals(), 0);
}

#[test]
fn recovers_a_smooth_periodic_truth_with_a_thermal_kink_from_noisy_samples() {
    let (u, orbit) = orbit_track(100_000, 15.0);
    let values = noisy_samples(&u, thermal_truth, 1.0, 42);
    let (model, report) =
        PeriodicSpline::fit_cv(&u, &values, &orbit, &SplineConfig::default()).unwrap();
    let rms = rms_against(|u| model.eval(u), thermal_truth, 36_000);
    eprintln!(
        "spline CV on thermal truth: {} knots, RMS vs truth {rms:.4?}; CV {:?}",
        report.chosen_knots,
        report
            .candidates
            .iter()
            .map(|c| (c.knots, (c.combined_rms * 1e4).round() / 1e4))
            .collect::<Vec<_>>()
    );
    assert!(largest(rms) < 0.07, "RMS against truth {rms:?}");
    assert_eq!(
        report.scheme,
        FoldScheme::Orbits {
            distinct_orbits: 15
        }
    );
    assert_eq!(report.folds, 5);
    // Residual RMS ≈ the noise, mean ≈ 0.
    let stats = model.fit_residuals();
    for s in stats.to_array() {
        assert!((s.rms - 1.0).abs() < 0.02, "{s:?}");
        assert!(s.mean.abs() < 0.01, "{s:?}");
    }
}

#[test]
fn is_continuous_with_its_slope_everywhere_including_the_wrap() {
    let (u, _) = orbit_track(50_000, 3.0);
    let values = noisy_samples(&u, thermal_truth, 1.0, 7);
    let model = PeriodicSpline::fit(&u, &values, 48, DEFAULT_PENALTY).unwrap();
    let knots = model.knots();
    let spacing = 360.0 / knots as f64;
    let coefficients = model.coefficients();
    for interval in 0..knots {
        let next = (interval + 1) % knots;
        // The left limit at knot `next` (t = 1 in `interval`) equals its value (t = 0 in `next`).
        let left = combine(
            coefficients,
            acting_indices(interval, knots),
            basis_weights(1.0),
        );
        let right = combine(
            coefficients,
            acting_indices(next, knots),
            basis_weights(0.0),
        );
        assert!(
            max_abs_difference(left, right) < 1e-12,
            "value jump at knot {next}"
        );
        let left_slope = combine(
            coefficients,
            acting_indices(interval, knots),
            basis_weight_slopes(1.0),
        );
        let right_slope = combine(
            coefficients,
            acting_indices(next, knots),
            basis_weight_slopes(0.0),
        );
        assert!(
            max_abs_difference(left_slope, right_slope) < 1e-12,
            "slope jump at knot {next}"
        );
        // And evaluating just either side of the knot agrees (eval path).
        let knot_u = next as f64 * spacing;
        assert!(max_abs_difference(model.eval(knot_u - 1e-9), model.eval(knot_u)) < 1e-7);
    }
    assert!(max_abs_difference(model.eval(360.0 - 1e-10), model.eval(0.0)) < 1e-8);
    assert!(max_abs_difference(model.slope(360.0 - 1e-10), model.slope(0.0)) < 1e-7);
    // The slope is the derivative of the value.
    for u in [0.3, 91.0, 200.0, 359.0] {
        let h = 1e-5;
        let numeric = (model.eval(u + h).pitch - model.eval(u - h).pitch) / (2.0 * h);
        assert!((numeric - model.slope(u).pitch).abs() < 1e-5);
    }
}

#[test]
fn cross_validation_picks_more_knots_for_a_wigglier_truth() {
    let (u, orbit) = orbit_track(60_000, 10.0);
    let config = SplineConfig::default();
    let smooth = noisy_samples(&u, smooth_truth, 1.0, 1);
    let wiggly = noisy_samples(&u, wiggly_truth, 1.0, 2);
    let (_, smooth_report) = PeriodicSpline::fit_cv(&u, &smooth, &orbit, &config).unwrap();
    let (wiggly_model, wiggly_report) =
        PeriodicSpline::fit_cv(&u, &wiggly, &orbit, &config).unwrap();
    eprintln!(
        "CV knots: smooth {}, wiggly {}",
        smooth_report.chosen_knots, wiggly_report.chosen_knots
    );
    assert!(smooth_report.chosen_knots <= 16, "{smooth_report:?}");
    assert!(wiggly_report.chosen_knots >= 48, "{wiggly_report:?}");
    assert!(largest(rms_against(|u| wiggly_model.eval(u), wiggly_truth, 3600)) < 0.1);
    // The rule: the smallest N within the tolerance (0.1 %) of the best score.
    let best = wiggly_report
        .candidates
        .iter()
        .map(|c| c.combined_rms)
        .fold(f64::INFINITY, f64::min);
    for candidate in &wiggly_report.candidates {
        if candidate.knots < wiggly_report.chosen_knots {
            assert!(candidate.combined_rms > (1.0 + wiggly_report.tolerance) * best);
        }
    }
}

#[test]
fn a_joint_cross_validation_gives_each_series_the_bits_of_its_own() {
    // Two truths that choose different knot counts, fitted together and alone.
    let (u, orbit) = orbit_track(30_000, 6.0);
    let config = SplineConfig::default();
    let smooth = noisy_samples(&u, smooth_truth, 1.0, 3);
    let wiggly = noisy_samples(&u, wiggly_truth, 1.0, 4);
    let [a, b] = PeriodicSpline::fit_cv_jointly(&u, [&smooth, &wiggly], &orbit, &config).unwrap();
    assert_ne!(a.1.chosen_knots, b.1.chosen_knots);
    assert_eq!(
        a,
        PeriodicSpline::fit_cv(&u, &smooth, &orbit, &config).unwrap()
    );
    assert_eq!(
        b,
        PeriodicSpline::fit_cv(&u, &wiggly, &orbit, &config).unwrap()
    );
}

#[test]
fn half_an_orbit_without_data_stays_finite_and_tame() {
    let (u_all, orbit_all) = orbit_track(40_000, 4.0);
    let (u, orbit): (Vec<f64>, Vec<u32>) = u_all
        .iter()
        .zip(&orbit_all)
        .filter(|(u, _)| **u < 180.0)
        .map(|(&u, &o)| (u, o))
        .unzip();
    let values = noisy_samples(&u, smooth_truth, 0.5, 9);
    let model = PeriodicSpline::fit(&u, &values, 64, DEFAULT_PENALTY).unwrap();
    assert_eq!(model.empty_intervals(), 32);
    for i in 0..3600 {
        let value = model.eval(f64::from(i) * 0.1);
        for v in value.to_array() {
            assert!(v.is_finite());
            // The data span about ±10″; the curvature-minimising bridge stays within a few times that.
            assert!(v.abs() < 100.0, "{v} at {}", f64::from(i) * 0.1);
        }
    }
    // Where data exist the fit is still good.
    assert!(max_abs_difference(model.eval(90.0), smooth_truth(90.0)) < 0.1);
    let (_, report) =
        PeriodicSpline::fit_cv(&u, &values, &orbit, &SplineConfig::default()).unwrap();
    assert!(report.candidates.iter().all(|c| c.combined_rms.is_finite()));
}

#[test]
fn a_single_orbit_falls_back_to_u_blocks() {
    let (u, _) = orbit_track(20_000, 1.0);
    let orbit = vec![7; u.len()];
    let values = noisy_samples(&u, smooth_truth, 0.5, 5);
    let (model, report) =
        PeriodicSpline::fit_cv(&u, &values, &orbit, &SplineConfig::default()).unwrap();
    assert_eq!(
        report.scheme,
        FoldScheme::ArgumentOfLatitudeBlocks { blocks: 40 }
    );
    assert!(largest(rms_against(|u| model.eval(u), smooth_truth, 3600)) < 0.1);
}

#[test]
fn bad_input_gives_typed_errors() {
    let ok = YawRollPitch::default();
    let u = [1.0, 2.0];
    let v = [ok, ok];
    assert!(matches!(
        PeriodicSpline::fit(&[], &[], 16, 1e-6),
        Err(Error::InsufficientData(_))
    ));
    assert!(matches!(
        PeriodicSpline::fit(&u, &v, 3, 1e-6),
        Err(Error::InvalidParameter(_))
    ));
    assert!(matches!(
        PeriodicSpline::fit(&u, &v, 16, 0.0),
        Err(Error::InvalidParameter(_))
    ));
    assert!(matches!(
        PeriodicSpline::fit(&u, &v, 16, f64::NAN),
        Err(Error::InvalidParameter(_))
    ));
    assert!(matches!(
        PeriodicSpline::fit(&[1.0, 400.0], &v, 16, 1e-6),
        Err(Error::InvalidParameter(_))
    ));
    let nan = YawRollPitch {
        pitch: f64::NAN,
        ..ok
    };
    assert!(matches!(
        PeriodicSpline::fit(&u, &[ok, nan], 16, 1e-6),
        Err(Error::NonFinite(_))
    ));
    let config = SplineConfig::default();
    assert!(matches!(
        PeriodicSpline::fit_cv(&u, &v, &[1], &config),
        Err(Error::InvalidParameter(_))
    ));
    let one_fold = SplineConfig {
        folds: 1,
        ..config.clone()
    };
    assert!(matches!(
        PeriodicSpline::fit_cv(&u, &v, &[1, 2], &one_fold),
        Err(Error::InvalidParameter(_))
    ));
    let no_candidates = SplineConfig {
        candidates: vec![],
        ..config.clone()
    };
    assert!(matches!(
        PeriodicSpline::fit_cv(&u, &v, &[1, 2], &no_candidates),
        Err(Error::InvalidParameter(_))
    ));
    // Two samples of one orbit in one u-block: only one fold has data.
    assert!(matches!(
        PeriodicSpline::fit_cv(&u, &v, &[1, 1], &config),
        Err(Error::InsufficientData(_))
    ));
    // A few samples on two orbits still fit (the penalty bridges the rest).
    let (model, _) = PeriodicSpline::fit_cv(&u, &v, &[1, 2], &config).unwrap();
    assert!(model.eval(100.0).yaw.is_finite());
}
