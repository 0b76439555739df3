use super::test_support::{
    largest, noisy_samples, orbit_track, rms_against, smooth_truth, thermal_truth,
};
use super::*;

#[test]
fn residual_stats_of_a_hand_computed_example() {
    let stats = ResidualStats::from_residuals(&[-2.0, -1.0, 0.0, 3.0]).unwrap();
    assert_eq!(stats.mean, 0.0);
    assert!((stats.rms - (14.0f64 / 4.0).sqrt()).abs() < 1e-15);
    assert_eq!((stats.max, stats.min), (3.0, -2.0));
    assert_eq!(ResidualStats::from_residuals(&[]), None);

    // The same through a model: one segment, a constant, fitted to 1, 2, 3, 6 → 3.
    let u = [10.0, 100.0, 200.0, 300.0];
    let values: Vec<YawRollPitch> = [1.0, 2.0, 3.0, 6.0]
        .iter()
        .map(|&v| YawRollPitch {
            yaw: v,
            roll: 2.0 * v,
            pitch: -v,
        })
        .collect();
    let config = FourierConfig {
        segments: 1,
        harmonics: 0,
        basis: FourierBasis::HalfRange,
    };
    let model = PiecewiseFourier::fit(&u, &values, &config).unwrap();
    assert!((model.eval(0.0).yaw - 3.0).abs() < 1e-12);
    let stats = model.fit_residuals();
    assert!(stats.yaw.mean.abs() < 1e-12);
    assert!((stats.yaw.rms - 3.5f64.sqrt()).abs() < 1e-12);
    assert!((stats.yaw.max - 3.0).abs() < 1e-12 && (stats.yaw.min + 2.0).abs() < 1e-12);
    assert!((stats.roll.rms - 2.0 * 3.5f64.sqrt()).abs() < 1e-12);
    assert!((stats.pitch.max - 2.0).abs() < 1e-12 && (stats.pitch.min + 3.0).abs() < 1e-12);
    // On other data: residuals of 0, 1 → mean 0.5, rms √0.5.
    let other = model
        .residuals(
            &[5.0, 365.0],
            &[
                YawRollPitch {
                    yaw: 3.0,
                    roll: 6.0,
                    pitch: -3.0,
                },
                YawRollPitch {
                    yaw: 4.0,
                    roll: 6.0,
                    pitch: -3.0,
                },
            ],
        )
        .unwrap();
    assert!((other.yaw.mean - 0.5).abs() < 1e-12 && (other.yaw.rms - 0.5f64.sqrt()).abs() < 1e-12);
    assert!(matches!(
        model.residuals(&[], &[]),
        Err(Error::InsufficientData(_))
    ));
    assert!(matches!(
        model.residuals(&[f64::NAN], &values[..1]),
        Err(Error::NonFinite(_))
    ));
}

#[test]
fn spatial_models_round_trip_through_tagged_json() {
    let (u, orbit) = orbit_track(20_000, 3.0);
    let values = noisy_samples(&u, smooth_truth, 0.3, 3);
    let fourier = PiecewiseFourier::fit(&u, &values, &FourierConfig::default()).unwrap();
    let (spline, _) =
        PeriodicSpline::fit_cv(&u, &values, &orbit, &SplineConfig::default()).unwrap();
    for model in [SpatialModel::from(fourier), SpatialModel::from(spline)] {
        let json = serde_json::to_string(&model).unwrap();
        let value: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(value["kind"], model.kind());
        let back: SpatialModel = serde_json::from_str(&json).unwrap();
        assert_eq!(back.kind(), model.kind());
        // serde_json parses floats to within an ulp unless its `float_roundtrip`
        // feature is on, so compare values, not bits.
        for i in 0..3600 {
            let u = f64::from(i) * 0.1;
            let (a, b) = (back.eval(u).to_array(), model.eval(u).to_array());
            assert!(
                (0..3).all(|k| (a[k] - b[k]).abs() < 1e-9),
                "{a:?} vs {b:?} at {u}"
            );
        }
        assert!((back.fit_residuals().pitch.rms - model.fit_residuals().pitch.rms).abs() < 1e-12);
    }
}

#[test]
fn stored_models_are_validated_on_load() {
    let (u, _) = orbit_track(20_000, 1.0);
    let values: Vec<_> = u.iter().map(|&u| smooth_truth(u)).collect();
    let model =
        SpatialModel::from(PiecewiseFourier::fit(&u, &values, &FourierConfig::default()).unwrap());
    let mut value = serde_json::to_value(&model).unwrap();
    assert_eq!(value["segments"][0]["shape"]["shape"], "fourier");
    assert_eq!(
        value["segments"][0]["shape"]["coefficients"]
            .as_array()
            .unwrap()
            .len(),
        17
    );
    value["segments"][0]["shape"]["coefficients"]
        .as_array_mut()
        .unwrap()
        .pop();
    assert!(serde_json::from_value::<SpatialModel>(value).is_err());

    let spline = PeriodicSpline::fit(&u, &values, 16, 1e-6).unwrap();
    let mut value = serde_json::to_value(SpatialModel::from(spline)).unwrap();
    assert_eq!(value["kind"], "periodic_spline");
    value["coefficients"].as_array_mut().unwrap().truncate(3);
    assert!(serde_json::from_value::<SpatialModel>(value).is_err());
}

/// The comparison the module exists for: on a non-Fourier truth (harmonics plus a
/// thermal lag's response to the eclipse square wave) with white noise of 1″ on
/// 100 000 samples over 15 orbits, how close does each model get to the truth?
#[test]
fn comparison_on_a_thermal_truth() {
    let (u, orbit) = orbit_track(100_000, 15.0);
    let values = noisy_samples(&u, thermal_truth, 1.0, 2024);
    let fit_fourier = |basis| {
        let config = FourierConfig {
            basis,
            ..FourierConfig::default()
        };
        PiecewiseFourier::fit(&u, &values, &config).unwrap()
    };
    let half_range = fit_fourier(FourierBasis::HalfRange);
    let full_period = fit_fourier(FourierBasis::FullPeriod);
    let (spline, report) =
        PeriodicSpline::fit_cv(&u, &values, &orbit, &SplineConfig::default()).unwrap();

    let grid = 36_000;
    let rms_half = rms_against(|u| half_range.eval(u), thermal_truth, grid);
    let rms_full = rms_against(|u| full_period.eval(u), thermal_truth, grid);
    let rms_spline = rms_against(|u| spline.eval(u), thermal_truth, grid);
    let jump = |model: &PiecewiseFourier| largest(model.max_edge_jump().to_array());
    // The spline's largest step between adjacent fine-grid points vs the truth's own.
    let max_step = |f: &dyn Fn(f64) -> YawRollPitch| {
        (0..grid)
            .map(|i| {
                let (a, b) = (i as f64 * 0.01, (i + 1) as f64 * 0.01);
                let (fa, fb) = (f(a).to_array(), f(b).to_array());
                (0..3).map(|k| (fa[k] - fb[k]).abs()).fold(0.0, f64::max)
            })
            .fold(0.0, f64::max)
    };
    let spline_step = max_step(&|u| spline.eval(u));
    let truth_step = max_step(&thermal_truth);
    eprintln!("== comparison: thermal truth, σ = 1″, 100 000 samples, 15 orbits ==");
    eprintln!("RMS vs noise-free truth [yaw, roll, pitch] (″), max edge jump (″):");
    eprintln!(
        "  Fourier 20×8 half-range : {rms_half:.4?}  jump {:.4}",
        jump(&half_range)
    );
    eprintln!(
        "  Fourier 20×8 full-period: {rms_full:.4?}  jump {:.4}",
        jump(&full_period)
    );
    eprintln!(
        "  spline CV ({} knots)     : {rms_spline:.4?}  jump 0 (C²); max 0.01° step {spline_step:.4} (truth {truth_step:.4})",
        report.chosen_knots
    );
    eprintln!(
        "  fit residual RMS: half-range {:.4?}, full-period {:.4?}, spline {:.4?}",
        half_range.fit_residuals().map(|s| s.rms).to_array(),
        full_period.fit_residuals().map(|s| s.rms).to_array(),
        spline.fit_residuals().map(|s| s.rms).to_array()
    );
    eprintln!(
        "  CV: {:?}",
        report
            .candidates
            .iter()
            .map(|c| (c.knots, (c.combined_rms * 1e4).round() / 1e4))
            .collect::<Vec<_>>()
    );
    // The spline is not worse than the paper's model (half-range) by more than 10 %
    // (on this truth it is better).
    assert!(
        largest(rms_spline) <= 1.10 * largest(rms_half),
        "{rms_spline:?} vs {rms_half:?}"
    );
    // Full period pays for its edge flaw.
    assert!(largest(rms_full) > largest(rms_half));
    assert!(jump(&full_period) > jump(&half_range));
    // No edge jumps: the spline never steps more than the truth does between grid points.
    assert!(spline_step <= 1.5 * truth_step);
}
