use proptest::prelude::*;

use super::*;
use crate::domain::model::test_support::{TestRng, orbit_track, smooth_truth};

fn uniform_grid(samples: usize) -> Vec<f64> {
    (0..samples)
        .map(|i| (i as f64 + 0.5) * 360.0 / samples as f64)
        .collect()
}

/// Random coefficients of a K×J model, scaled like an LFE (tens of arcsec).
fn random_segments(config: &FourierConfig, seed: u64) -> Vec<Vec<YawRollPitch>> {
    let mut rng = TestRng::new(seed);
    (0..config.segments)
        .map(|_| {
            (0..2 * config.harmonics + 1)
                .map(|i| {
                    let scale = 10.0 / (1.0 + (i as f64 / 2.0).floor());
                    YawRollPitch {
                        yaw: scale * (rng.uniform() - 0.5),
                        roll: scale * (rng.uniform() - 0.5),
                        pitch: scale * (rng.uniform() - 0.5),
                    }
                })
                .collect()
        })
        .collect()
}

fn evaluate_truth(segments: &[Vec<YawRollPitch>], config: &FourierConfig, u: f64) -> YawRollPitch {
    let width = config.segment_width_deg();
    let k = ((u / width) as usize).min(config.segments - 1);
    let x = u - k as f64 * width;
    fourier_sum(&segments[k], config.basis.omega_rad_per_deg(width) * x)
}

fn max_abs_difference(a: YawRollPitch, b: YawRollPitch) -> f64 {
    (a.yaw - b.yaw)
        .abs()
        .max((a.roll - b.roll).abs())
        .max((a.pitch - b.pitch).abs())
}

#[test]
fn recovers_data_generated_by_the_model_itself() {
    for basis in [FourierBasis::HalfRange, FourierBasis::FullPeriod] {
        let config = FourierConfig {
            basis,
            ..FourierConfig::default()
        };
        let truth = random_segments(&config, 11);
        let u = uniform_grid(20_000);
        let values: Vec<_> = u
            .iter()
            .map(|&u| evaluate_truth(&truth, &config, u))
            .collect();
        let model = PiecewiseFourier::fit(&u, &values, &config).unwrap();
        assert!(
            model
                .segments()
                .iter()
                .all(|s| s.status == SegmentStatus::Fitted)
        );
        let worst = u
            .iter()
            .zip(&values)
            .map(|(&u, &v)| max_abs_difference(model.eval(u), v))
            .fold(0.0, f64::max);
        assert!(worst <= 1e-9, "{basis:?}: worst misfit {worst:e}");
        for (segment, expected) in model.segments().iter().zip(&truth) {
            let SegmentShape::Fourier { coefficients } = &segment.shape else {
                panic!("fitted segment is not a Fourier series");
            };
            for (c, e) in coefficients.iter().zip(expected) {
                assert!(
                    max_abs_difference(*c, *e) < 1e-8,
                    "{basis:?}: {c:?} vs {e:?}"
                );
            }
        }
        assert!(model.fit_residuals().pitch.rms < 1e-10);
    }
}

#[test]
fn half_range_fits_a_trend_that_the_full_period_basis_cannot() {
    // A ramp of 0.5″/deg over the orbit: every segment sees a linear trend of 9″.
    let u = uniform_grid(40_000);
    let ramp = |u: f64| YawRollPitch {
        yaw: 0.5 * u,
        roll: -0.2 * u + 3.0,
        pitch: 0.5 * u,
    };
    let values: Vec<_> = u.iter().map(|&u| ramp(u)).collect();
    let fit = |basis| {
        let config = FourierConfig {
            basis,
            ..FourierConfig::default()
        };
        PiecewiseFourier::fit(&u, &values, &config).unwrap()
    };
    let half_range = fit(FourierBasis::HalfRange);
    let full_period = fit(FourierBasis::FullPeriod);
    let (half_rms, full_rms) = (
        half_range.fit_residuals().pitch.rms,
        full_period.fit_residuals().pitch.rms,
    );
    eprintln!("ramp 0.5″/deg: RMS half-range {half_rms:.3e}″, full-period {full_rms:.3e}″");
    assert!(
        full_rms > 0.1,
        "full period should leave a sawtooth residual"
    );
    assert!(full_rms / half_rms > 1e4, "ratio {}", full_rms / half_rms);
    // Interior boundaries only (the ramp itself jumps 180″ at 360° → 0°).
    let interior_jump = |model: &PiecewiseFourier| {
        let width = model.segment_width_deg();
        (1..20)
            .map(|k| {
                let edge = k as f64 * width;
                (model.eval(edge - 1e-9).pitch - model.eval(edge).pitch).abs()
            })
            .fold(0.0, f64::max)
    };
    let (half_jump, full_jump) = (interior_jump(&half_range), interior_jump(&full_period));
    eprintln!("interior edge jump: half-range {half_jump:.3e}″, full-period {full_jump:.3}″");
    // The full-period model repeats its value at both ends: it jumps by about the
    // 9″ rise over a segment.
    assert!(full_jump > 5.0, "full-period edge jump {full_jump}");
    assert!(half_jump < 0.05, "half-range edge jump {half_jump}");
    assert!(full_period.max_edge_jump().pitch >= full_jump - 1e-6);
}

/// The default model fitted to a smooth truth with no samples in segments 5, 19 and 0
/// (19 → 0 bridges across 360°), and the segment width.
fn fit_with_empty_segments() -> (PiecewiseFourier, f64) {
    let config = FourierConfig::default();
    let width = config.segment_width_deg();
    let u: Vec<f64> = uniform_grid(36_000)
        .into_iter()
        .filter(|&u| !(5.0 * width..6.0 * width).contains(&u) && (width..19.0 * width).contains(&u))
        .collect();
    let values: Vec<_> = u.iter().map(|&u| smooth_truth(u)).collect();
    (PiecewiseFourier::fit(&u, &values, &config).unwrap(), width)
}

#[test]
fn an_empty_segment_is_bridged_between_its_neighbours() {
    let (model, width) = fit_with_empty_segments();
    let statuses: Vec<_> = model.segments().iter().map(|s| s.status).collect();
    for k in [0, 5, 19] {
        assert_eq!(statuses[k], SegmentStatus::Interpolated, "segment {k}");
    }
    assert_eq!(
        statuses
            .iter()
            .filter(|&&s| s == SegmentStatus::Fitted)
            .count(),
        17
    );
    // Segment 5: between the end of 4 and the start of 6, and exactly those at its edges.
    let left = model.eval(5.0 * width - 1e-9);
    let right = model.eval(6.0 * width);
    for i in 0..=100 {
        let x = 5.0 * width + width * f64::from(i) / 100.0 * 0.999_999;
        let value = model.eval(x);
        for (v, (l, r)) in value
            .to_array()
            .into_iter()
            .zip(left.to_array().into_iter().zip(right.to_array()))
        {
            assert!(v.is_finite());
            assert!(
                v >= l.min(r) - 1e-9 && v <= l.max(r) + 1e-9,
                "{v} not in [{l}, {r}]"
            );
        }
    }
    assert!(max_abs_difference(model.eval(5.0 * width), left) < 1e-6);
    // Across the wrap: segments 19 and 0 form one line from the end of 18 to the start of 1.
    let start = model.eval(19.0 * width - 1e-9);
    let end = model.eval(width);
    let middle = model.eval(0.0);
    for a in 0..3 {
        let expected = 0.5 * (start.to_array()[a] + end.to_array()[a]);
        assert!((middle.to_array()[a] - expected).abs() < 1e-6);
    }
    // The bridge follows the truth roughly (it is smooth here): within 1″.
    assert!(max_abs_difference(model.eval(99.0), smooth_truth(99.0)) < 1.0);
}

#[test]
fn batch_evaluation_gives_the_bits_of_eval() {
    // Segments 5, 19 and 0 bridged, so batches meet linear segments and segment edges.
    let (model, _) = fit_with_empty_segments();
    // Nearly three orbits from below 0° in uneven steps, a length no multiple of 4.
    let mut rng = TestRng::new(5);
    let mut u = vec![-3.0];
    while u.len() < 4_003 {
        let last = u[u.len() - 1];
        u.push(last + 0.5 * rng.uniform());
    }
    // With a model of other segments beside it (all fitted, other harmonics), jointly.
    let config = FourierConfig::default();
    let grid = uniform_grid(36_000);
    let wavy: Vec<_> = grid
        .iter()
        .map(|&u| YawRollPitch::from_array(smooth_truth(u).to_array().map(|v| v * (u * 0.1).cos())))
        .collect();
    let other = PiecewiseFourier::fit(&grid, &wavy, &config).unwrap();
    let mut alone = vec![YawRollPitch::default(); u.len()];
    let mut beside = [alone.clone(), alone.clone()];
    PiecewiseFourier::eval_into_jointly(&[&model], &u, [&mut alone]);
    let [first, second] = &mut beside;
    PiecewiseFourier::eval_into_jointly(&[&model, &other], &u, [first, second]);
    for (l, &u) in u.iter().enumerate() {
        assert_eq!(alone[l].to_array(), model.eval(u).to_array(), "u = {u}");
        assert_eq!(beside[0][l].to_array(), model.eval(u).to_array(), "u = {u}");
        assert_eq!(beside[1][l].to_array(), other.eval(u).to_array(), "u = {u}");
    }
}

#[test]
fn a_joint_fit_gives_each_series_the_bits_of_its_own_fit() {
    // A smooth truth, and a noisy one whose sparse segment keeps fewer harmonics.
    let config = FourierConfig::default();
    let u = uniform_grid(20_000);
    let mut rng = TestRng::new(11);
    let smooth: Vec<_> = u.iter().map(|&u| smooth_truth(u)).collect();
    let noisy: Vec<_> = smooth
        .iter()
        .map(|v| YawRollPitch::from_array(v.to_array().map(|v| v + rng.normal())))
        .collect();
    let [a, b] = PiecewiseFourier::fit_jointly(&u, [&smooth, &noisy], &config).unwrap();
    assert_eq!(a, PiecewiseFourier::fit(&u, &smooth, &config).unwrap());
    assert_eq!(b, PiecewiseFourier::fit(&u, &noisy, &config).unwrap());
    assert_ne!(a, b);
    let [ra, rb] = PiecewiseFourier::residuals_jointly(&[&a, &b], &u, [&noisy, &smooth]).unwrap();
    assert_eq!(ra, a.residuals(&u, &noisy).unwrap());
    assert_eq!(rb, b.residuals(&u, &smooth).unwrap());
}

#[test]
fn a_sparse_segment_uses_fewer_harmonics() {
    let config = FourierConfig::default();
    let width = config.segment_width_deg();
    let sub_bins = config.coverage_sub_bins();
    let sub_bin_of = |u: f64| ((u - 3.0 * width) / width * sub_bins as f64) as usize;
    // Segment 3 keeps every third of its 36 sub-bins: m = 12 → (12 − 2)/4 = 2 harmonics.
    let u: Vec<f64> = uniform_grid(72_000)
        .into_iter()
        .filter(|&u| !(3.0 * width..4.0 * width).contains(&u) || sub_bin_of(u) % 3 == 0)
        .collect();
    let values: Vec<_> = u.iter().map(|&u| smooth_truth(u)).collect();
    let model = PiecewiseFourier::fit(&u, &values, &config).unwrap();
    let segment = &model.segments()[3];
    assert_eq!(segment.occupied_sub_bins, 12);
    assert_eq!(segment.status, SegmentStatus::ReducedHarmonics(2));
    assert_eq!(segment.harmonics(), 2);
    assert_eq!(model.segments()[2].status, SegmentStatus::Fitted);
    // Two harmonics still follow the smooth truth over the segment.
    let worst = (0..100)
        .map(|i| {
            let u = 3.0 * width + width * f64::from(i) / 100.0;
            max_abs_difference(model.eval(u), smooth_truth(u))
        })
        .fold(0.0, f64::max);
    // (2 harmonics approximate the ~2″ trend across the segment to a few per cent.)
    assert!(worst < 0.1, "{worst}");

    // Only the first 10 sub-bins: coverage allows 2 harmonics, but extrapolating
    // them over the empty 13° swings beyond the envelope, so one more goes.
    let u: Vec<f64> = uniform_grid(72_000)
        .into_iter()
        .filter(|&u| !(3.0 * width..4.0 * width).contains(&u) || sub_bin_of(u) < 10)
        .collect();
    let values: Vec<_> = u.iter().map(|&u| smooth_truth(u)).collect();
    let model = PiecewiseFourier::fit(&u, &values, &config).unwrap();
    let segment = &model.segments()[3];
    assert_eq!(segment.occupied_sub_bins, 10);
    assert_eq!(segment.status, SegmentStatus::ReducedHarmonics(1));
    for i in 0..100 {
        let u = 3.0 * width + width * f64::from(i) / 100.0;
        assert!(max_abs_difference(model.eval(u), smooth_truth(u)) < 2.0);
    }

    // Three points in a segment: one occupied sub-bin → a constant.
    let mut few_u: Vec<f64> = uniform_grid(36_000)
        .into_iter()
        .filter(|&u| !(7.0 * width..8.0 * width).contains(&u))
        .collect();
    few_u.extend([7.0 * width + 0.1, 7.0 * width + 0.11, 7.0 * width + 0.12]);
    let few_values: Vec<_> = few_u.iter().map(|&u| smooth_truth(u)).collect();
    let model = PiecewiseFourier::fit(&few_u, &few_values, &config).unwrap();
    assert_eq!(
        model.segments()[7].status,
        SegmentStatus::ReducedHarmonics(0)
    );
    assert_eq!(model.segments()[7].samples, 3);
    let mean_of_three = (few_values[few_values.len() - 3..]
        .iter()
        .map(|v| v.pitch)
        .sum::<f64>())
        / 3.0;
    assert!((model.eval(7.0 * width + 9.0).pitch - mean_of_three).abs() < 1e-9);
}

#[test]
fn bad_input_gives_typed_errors() {
    let config = FourierConfig::default();
    let ok = YawRollPitch::default();
    let fit = |u: &[f64], v: &[YawRollPitch], c: &FourierConfig| PiecewiseFourier::fit(u, v, c);
    assert!(matches!(
        fit(&[], &[], &config),
        Err(Error::InsufficientData(_))
    ));
    // One sample: no segment has two.
    assert!(matches!(
        fit(&[10.0], &[ok], &config),
        Err(Error::InsufficientData(_))
    ));
    let nan = YawRollPitch {
        roll: f64::NAN,
        ..ok
    };
    assert!(matches!(
        fit(&[1.0, 2.0], &[ok, nan], &config),
        Err(Error::NonFinite(_))
    ));
    assert!(matches!(
        fit(&[f64::INFINITY, 2.0], &[ok, ok], &config),
        Err(Error::NonFinite(_))
    ));
    assert!(matches!(
        fit(&[360.0, 2.0], &[ok, ok], &config),
        Err(Error::InvalidParameter(_))
    ));
    assert!(matches!(
        fit(&[-0.5, 2.0], &[ok, ok], &config),
        Err(Error::InvalidParameter(_))
    ));
    assert!(matches!(
        fit(&[1.0], &[ok, ok], &config),
        Err(Error::InvalidParameter(_))
    ));
    let zero_segments = FourierConfig {
        segments: 0,
        ..config
    };
    assert!(matches!(
        fit(&[1.0, 2.0], &[ok, ok], &zero_segments),
        Err(Error::InvalidParameter(_))
    ));
    let too_many_harmonics = FourierConfig {
        harmonics: 65,
        ..config
    };
    assert!(matches!(
        fit(&[1.0, 2.0], &[ok, ok], &too_many_harmonics),
        Err(Error::InvalidParameter(_))
    ));
    let huge = YawRollPitch { yaw: 1e300, ..ok };
    assert!(matches!(
        fit(&[1.0, 2.0], &[huge, huge], &config),
        Err(Error::NonFinite(_))
    ));
}

#[test]
fn eval_wraps_u_into_one_orbit() {
    let (u, _) = orbit_track(20_000, 1.0);
    let values: Vec<_> = u.iter().map(|&u| smooth_truth(u)).collect();
    let model = PiecewiseFourier::fit(&u, &values, &FourierConfig::default()).unwrap();
    for u in [0.0, 17.3, 200.0, 359.9] {
        assert!(max_abs_difference(model.eval(u + 360.0), model.eval(u)) < 1e-9);
        assert!(max_abs_difference(model.eval(u - 720.0), model.eval(u)) < 1e-9);
    }
    assert_eq!(model.eval(-1e-18), model.eval(0.0));
}

#[test]
fn a_smooth_truth_is_fitted_closely_with_small_edge_jumps() {
    let u = uniform_grid(72_000);
    let values: Vec<_> = u.iter().map(|&u| smooth_truth(u)).collect();
    let model = PiecewiseFourier::fit(&u, &values, &FourierConfig::default()).unwrap();
    // An orbital sinusoid is not exactly a half-range series over 18°, but close.
    let stats = model.fit_residuals();
    assert!(
        stats
            .to_array()
            .iter()
            .all(|s| s.rms < 2e-7 && s.max < 2e-6),
        "{stats:?}"
    );
    let jump = model.max_edge_jump();
    assert!(jump.yaw.max(jump.roll).max(jump.pitch) < 1e-5, "{jump:?}");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]
    #[test]
    fn random_finite_input_never_panics_nor_gives_nan(
        samples in prop::collection::vec((0.0f64..360.0, -1e4f64..1e4, -1e4f64..1e4, -1e4f64..1e4), 0..300),
        segments in 1usize..30,
        harmonics in 0usize..12,
        full_period in any::<bool>(),
    ) {
        let config = FourierConfig {
            segments,
            harmonics,
            basis: if full_period { FourierBasis::FullPeriod } else { FourierBasis::HalfRange },
        };
        let u: Vec<f64> = samples.iter().map(|s| s.0).collect();
        let values: Vec<YawRollPitch> = samples
            .iter()
            .map(|s| YawRollPitch { yaw: s.1, roll: s.2, pitch: s.3 })
            .collect();
        match PiecewiseFourier::fit(&u, &values, &config) {
            Ok(model) => {
                for i in 0..720 {
                    let v = model.eval(f64::from(i) * 0.5);
                    prop_assert!(v.yaw.is_finite() && v.roll.is_finite() && v.pitch.is_finite());
                    // The envelope guard keeps the model near the data's range.
                    prop_assert!(v.yaw.abs() < 1e6 && v.roll.abs() < 1e6 && v.pitch.abs() < 1e6);
                }
                let stats = model.fit_residuals();
                prop_assert!(stats.to_array().iter().all(|s| s.rms.is_finite()));
                prop_assert!(model.max_edge_jump().pitch.is_finite());
            }
            Err(error) => prop_assert!(matches!(error, Error::InsufficientData(_)), "{error:?}"),
        }
    }
}

#[test]
fn design_condition_numbers_are_as_documented() {
    use nalgebra::DMatrix;
    let condition = |basis: FourierBasis, harmonics: usize| {
        let rows = 2000;
        let mut design = DMatrix::zeros(rows, 2 * harmonics + 1);
        let mut row = vec![0.0; 2 * harmonics + 1];
        for i in 0..rows {
            let x = (i as f64 + 0.5) / rows as f64 * 18.0;
            fill_design_row(&mut row, basis.omega_rad_per_deg(18.0) * x, harmonics);
            design.row_mut(i).copy_from_slice(&row);
        }
        let singular = design.singular_values();
        singular.max() / singular.min()
    };
    let half_range_8 = condition(FourierBasis::HalfRange, 8);
    assert!((1e5..1e6).contains(&half_range_8), "{half_range_8:e}");
    assert!((1e8..1e9).contains(&condition(FourierBasis::HalfRange, 12)));
    assert!((condition(FourierBasis::FullPeriod, 8) - 2f64.sqrt()).abs() < 0.01);
}

/// Eq 8's basis `[1, cos θ, sin θ, cos 2θ, sin 2θ, cos 3θ, sin 3θ]` at u = 100° with
/// K = 20 (W = 18°): u lies in segment 5 (start 90°), x = 10°. Half range, ω = π/W:
/// θ = 10·180/18 = 100°; full period, ω = 2π/W: θ = 200°. The values are written out
/// from trigonometric identities, not computed by the implementation.
const U_DEG: f64 = 100.0;
const HAND_BASIS: [(FourierBasis, [f64; 7]); 2] = [
    (
        FourierBasis::HalfRange,
        [
            1.0,
            -0.173_648_177_666_930_3, // cos 100° = −sin 10°
            0.984_807_753_012_208,    // sin 100° = cos 10°
            -0.939_692_620_785_908_4, // cos 200° = −cos 20°
            -0.342_020_143_325_668_7, // sin 200° = −sin 20°
            0.5,                      // cos 300° = cos 60°
            -0.866_025_403_784_438_6, // sin 300° = −√3/2
        ],
    ),
    (
        FourierBasis::FullPeriod,
        [
            1.0,
            -0.939_692_620_785_908_4, // cos 200° = −cos 20°
            -0.342_020_143_325_668_7, // sin 200° = −sin 20°
            0.766_044_443_118_978,    // cos 400° = cos 40°
            0.642_787_609_686_539_3,  // sin 400° = sin 40°
            -0.5,                     // cos 600° = cos 240°
            -0.866_025_403_784_438_6, // sin 600° = −√3/2
        ],
    ),
];

#[test]
fn design_row_matches_hand_computed_basis() {
    let config = FourierConfig {
        segments: 20,
        harmonics: 3,
        ..FourierConfig::default()
    };
    for (basis, expected) in HAND_BASIS {
        let width = config.segment_width_deg();
        let mut row = [0.0; 7];
        fill_design_row(&mut row, basis.omega_rad_per_deg(width) * (U_DEG - 90.0), 3);
        let worst = row
            .iter()
            .zip(expected)
            .map(|(got, want)| (got - want).abs())
            .fold(0.0, f64::max);
        // Rounding of the recurrence: measured ≤ 2.2e-16 (one ulp of 1), bound about 2×.
        eprintln!("{basis:?}: worst |design row − hand value| {worst:.1e} (bound 5e-16)");
        assert!(worst < 5e-16, "{basis:?}: {row:?} vs {expected:?}");
    }
}

/// `eval` picks segment 5 and its offset x = 10°: with one basis function switched on at
/// a time (yaw 1, roll 2, pitch −3 times it) the model returns the hand value. Every
/// other segment is a constant 1000″, so a wrong segment cannot pass unnoticed.
#[test]
fn eval_matches_hand_computed_basis_per_angle() {
    // Measured ≤ 6.7e-16 (u = 100° + 360°·k is wrapped first, exactly); bound about 2×.
    const EVAL_BOUND: f64 = 1.5e-15;
    for (basis, expected) in HAND_BASIS {
        let mut worst = 0.0f64;
        let config = FourierConfig {
            segments: 20,
            harmonics: 3,
            basis,
        };
        for (i, want) in expected.iter().enumerate() {
            let segments = (0..20)
                .map(|k| {
                    let mut coefficients = vec![YawRollPitch::default(); 7];
                    if k == 5 {
                        coefficients[i] = YawRollPitch {
                            yaw: 1.0,
                            roll: 2.0,
                            pitch: -3.0,
                        };
                    } else {
                        coefficients[0] = YawRollPitch::from_array([1000.0; 3]);
                    }
                    FourierSegment {
                        start_deg: k as f64 * 18.0,
                        samples: 100,
                        occupied_sub_bins: 16,
                        status: SegmentStatus::Fitted,
                        shape: SegmentShape::Fourier { coefficients },
                    }
                })
                .collect();
            let model = PiecewiseFourier {
                config,
                segments,
                fit_residuals: PerAngle::default(),
            };
            model.validate().unwrap();
            for u in [U_DEG, U_DEG + 360.0, U_DEG - 720.0] {
                let v = model.eval(u);
                let error = (v.yaw - want)
                    .abs()
                    .max((v.roll - 2.0 * want).abs())
                    .max((v.pitch + 3.0 * want).abs());
                worst = worst.max(error);
                assert!(
                    error < EVAL_BOUND,
                    "{basis:?} basis {i} at u = {u}: {v:?}, want {want}"
                );
            }
        }
        eprintln!("{basis:?}: worst |eval − hand value| {worst:.1e} (bound {EVAL_BOUND:.1e})");
    }
}

/// Data from the definition itself, `c₀ + a₁·cos(ω(u − start)) + b₂·sin(2ω(u − start))`
/// with ω written out (π/18 or π/9 per degree) and `f64::cos`/`sin`, not the
/// implementation's basis: the fit recovers the literal coefficients.
#[test]
fn fit_recovers_coefficients_of_the_written_out_series() {
    // Measured ≤ 1.6e-14″ (QR of a 360-row segment); bound about 2×.
    const FIT_BOUND: f64 = 4e-14;
    for (basis, omega) in [
        (FourierBasis::HalfRange, PI / 18.0),
        (FourierBasis::FullPeriod, PI / 9.0),
    ] {
        let config = FourierConfig {
            segments: 20,
            harmonics: 3,
            basis,
        };
        let u = uniform_grid(7_200);
        let values: Vec<YawRollPitch> = u
            .iter()
            .map(|&u| {
                let x = u - (u / 18.0).floor() * 18.0;
                YawRollPitch {
                    yaw: 2.5 + 4.0 * (omega * x).cos(),
                    roll: -1.0 + 3.0 * (2.0 * omega * x).sin(),
                    pitch: 0.75 * (3.0 * omega * x).cos(),
                }
            })
            .collect();
        let model = PiecewiseFourier::fit(&u, &values, &config).unwrap();
        let mut worst = 0.0f64;
        let expected = |c: usize| -> [f64; 3] {
            match c {
                0 => [2.5, -1.0, 0.0],
                1 => [4.0, 0.0, 0.0],
                4 => [0.0, 3.0, 0.0],
                5 => [0.0, 0.0, 0.75],
                _ => [0.0; 3],
            }
        };
        for segment in model.segments() {
            let SegmentShape::Fourier { coefficients } = &segment.shape else {
                panic!("{basis:?}: segment not fitted");
            };
            for (c, got) in coefficients.iter().enumerate() {
                for (angle, (got, want)) in got.to_array().into_iter().zip(expected(c)).enumerate()
                {
                    worst = worst.max((got - want).abs());
                    assert!(
                        (got - want).abs() < FIT_BOUND,
                        "{basis:?} segment {} coefficient {c} angle {angle}: {got}",
                        segment.start_deg
                    );
                }
            }
        }
        eprintln!("{basis:?}: worst coefficient error {worst:.1e}″ (bound {FIT_BOUND:.1e}″)");
    }
}

#[test]
fn the_vector_sin_cos_agrees_with_libm_to_an_ulp_of_one() {
    // The basis angles are ω·x with x inside a segment (up to a half turn, half-range
    // basis); a wider span and awkward points (multiples of π/2 and their neighbours) too.
    let mut angles: Vec<f64> = (0..200_001)
        .map(|i| -10.0 + 20.0 * i as f64 / 200_000.0)
        .collect();
    for k in -8..=8 {
        let x = f64::from(k) * std::f64::consts::FRAC_PI_2;
        angles.extend([x, x.next_up(), x.next_down()]);
    }
    let mut worst = 0.0f64;
    for chunk in angles.chunks(lanes::LANES) {
        let mut theta = [0.0; lanes::LANES];
        theta[..chunk.len()].copy_from_slice(chunk);
        let (sin, cos) = sin_cos_lanes(theta);
        for (l, &x) in chunk.iter().enumerate() {
            let (s, c) = x.sin_cos();
            worst = worst
                .max((sin.to_array()[l] - s).abs())
                .max((cos.to_array()[l] - c).abs());
        }
    }
    // Values are at most 1 in size, so an absolute bound in units of f64::EPSILON is an
    // ulp of 1; measured: 1.1e-16, half of one.
    eprintln!("worst |vector − libm| {worst:e}");
    assert!(worst <= f64::EPSILON, "worst |vector − libm| {worst:e}");
}
