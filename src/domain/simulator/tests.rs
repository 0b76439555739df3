use std::sync::LazyLock;

use super::*;
use crate::domain::installation::{calibrate_installations, installations_from_quaternions};
use crate::domain::rotation::angle_between;
use crate::domain::telemetry::AlignedTelemetry;

const DAY_S: f64 = 86_400.0;

fn epoch() -> Instant {
    SimulatorConfig::default().reference_epoch
}

fn noise_free_config() -> SimulatorConfig {
    SimulatorConfig {
        noise: false,
        ..SimulatorConfig::default()
    }
}

/// One noise-free day of the default satellite, shared by the tests that need a day.
static DAY: LazyLock<(Simulator, SimulatedSpan)> = LazyLock::new(|| {
    let sim = Simulator::new(noise_free_config()).unwrap();
    let started = std::time::Instant::now();
    let span = sim.run(epoch(), DAY_S);
    eprintln!("one-day run: {:.3} s", started.elapsed().as_secs_f64());
    (sim, span)
});

/// `q_a⁻¹·q_b` as a rotation vector in arcsec (in q_a's own frame).
fn residual_arcsec(q_a: &UnitQuaternion<f64>, q_b: &UnitQuaternion<f64>) -> Vector3<f64> {
    (q_a.inverse() * q_b).scaled_axis() / ARCSEC
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Robust σ (1.4826 × median absolute deviation), blind to the rare outliers.
fn robust_sigma(v: &[f64]) -> f64 {
    let m = median(v.to_vec());
    1.4826 * median(v.iter().map(|x| (x - m).abs()).collect())
}

/// Per-axis RMS about the mean and peak |θ|, arcsec, of one sensor's thermal error.
fn thermal_stats(truth: &[EpochTruth], s: Sensor) -> ([f64; 3], [f64; 3]) {
    let n = truth.len() as f64;
    let mean: Vector3<f64> = truth
        .iter()
        .map(|e| e.thermal_rad.get(s))
        .sum::<Vector3<f64>>()
        / n;
    let mut rms = [0.0; 3];
    let mut peak = [0.0f64; 3];
    for e in truth {
        let v = e.thermal_rad.get(s);
        for k in 0..3 {
            rms[k] += (v[k] - mean[k]).powi(2);
            peak[k] = peak[k].max(v[k].abs() / ARCSEC);
        }
    }
    (rms.map(|r| (r / n).sqrt() / ARCSEC), peak)
}

#[test]
fn default_config_is_valid_and_nonsense_is_refused() {
    assert!(Simulator::new(SimulatorConfig::default()).is_ok());
    let base = SimulatorConfig::default;
    let bad = [
        SimulatorConfig {
            altitude_m: -1.0,
            ..base()
        },
        SimulatorConfig {
            inclination_deg: 0.0,
            ..base()
        },
        SimulatorConfig {
            inclination_deg: f64::NAN,
            ..base()
        },
        SimulatorConfig {
            ltdn_hours: 24.0,
            ..base()
        },
        SimulatorConfig {
            sample_rate_hz: 0.0,
            ..base()
        },
        SimulatorConfig {
            orbit_step_s: f64::INFINITY,
            ..base()
        },
        SimulatorConfig {
            outlier_probability: 1.5,
            ..base()
        },
        SimulatorConfig {
            boresight_sigma_arcsec: PerSensor {
                ss1: -1.0,
                ss2: 1.0,
                ss3: 1.0,
            },
            ..base()
        },
        SimulatorConfig {
            thermal_scale: -0.5,
            ..base()
        },
    ];
    for config in bad {
        assert!(
            matches!(
                Simulator::new(config.clone()),
                Err(Error::InvalidParameter(_))
            ),
            "{config:?}"
        );
    }
}

#[test]
fn config_round_trips_through_serde() {
    let config = SimulatorConfig {
        seed: 11,
        gaps: false,
        ..SimulatorConfig::default()
    };
    let json = serde_json::to_string(&config).unwrap();
    let back: SimulatorConfig = serde_json::from_str(&json).unwrap();
    assert_eq!(back, config);
    let partial: SimulatorConfig = serde_json::from_str(r#"{"seed": 3}"#).unwrap();
    assert_eq!(partial.seed, 3);
    assert_eq!(partial.altitude_m, 705_000.0);
}

#[test]
fn run_output_sizes_and_sampling_grid() {
    let sim = Simulator::new(SimulatorConfig {
        gaps: false,
        ..SimulatorConfig::default()
    })
    .unwrap();
    let start = epoch().plus_seconds(1234.0);
    let span = sim.run(start, 600.0);
    assert_eq!(span.truth.len(), 2400);
    assert_eq!(span.star_samples.len(), 3 * 2400);
    assert_eq!(span.orbit_samples.len(), 600);
    for (k, e) in span.truth.iter().enumerate() {
        assert_eq!(e.t.tai_nanos() - start.tai_nanos(), k as i64 * 250_000_000);
    }
    for (k, s) in span.star_samples.iter().enumerate() {
        assert_eq!(s.t, span.truth[k / 3].t);
        assert_eq!(s.sensor, Sensor::ALL[k % 3]);
    }
    for (k, o) in span.orbit_samples.iter().enumerate() {
        assert_eq!(o.t, start.plus_seconds(k as f64));
        assert_eq!((o.position_m, o.velocity_mps), sim.orbit_state(o.t));
    }
    assert!(sim.run(start, 0.0).truth.is_empty());
    assert!(sim.run(start, f64::NAN).star_samples.is_empty());
    assert_eq!(sim.run(start, 0.3).truth.len(), 2);
}

#[test]
fn orbit_basics_through_the_simulator() {
    let sim = Simulator::new(SimulatorConfig::default()).unwrap();
    assert!(sim.arg_lat_deg(epoch()).abs() < 1e-9);
    assert_eq!(sim.inclination_deg(), 98.203);
    let quarter = epoch().plus_seconds(0.25 * sim.orbit().nodal_period_s());
    assert!((sim.arg_lat_deg(quarter) - 90.0).abs() < 1e-6);
    // Over the northern apex at u = 90°.
    let (r, _) = sim.orbit_state(quarter);
    assert!((r.z / r.norm()).asin().to_degrees() > 81.7);
    let (r, v) = sim.orbit_state(epoch());
    assert!(r.z.abs() < 1e-6 && v.z > 0.0, "u = 0 is the ascending node");
}

#[test]
fn body_z_points_to_nadir_within_the_wander_and_x_follows_the_ground() {
    let sim = Simulator::new(SimulatorConfig::default()).unwrap();
    let wander_bound = 2f64.sqrt() * WANDER_ARCSEC.1;
    let mut worst_nadir = 0.0f64;
    for k in 0..500 {
        let t = epoch().plus_seconds(k as f64 * 47.3);
        let q = sim.q_j2000_from_true_body(t);
        let (r, v) = sim.orbit_state(t);
        let nadir = angle_between(&(q * Vector3::z()), &(-r)) / ARCSEC;
        worst_nadir = worst_nadir.max(nadir);
        assert!(nadir <= wander_bound, "{nadir}″");
        let v_rel = v - Vector3::z().cross(&r) * EARTH_ROTATION_RAD_S;
        let x = q * Vector3::x();
        assert!(angle_between(&x, &v_rel) / ARCSEC <= wander_bound);
    }
    assert!(worst_nadir > 5.0, "the wander is there: {worst_nadir}″");
}

#[test]
fn launch_shift_is_100_to_700_arcsec() {
    for seed in [1, 7, 42, 1000] {
        let sim = Simulator::new(SimulatorConfig {
            seed,
            ..SimulatorConfig::default()
        })
        .unwrap();
        let ground = sim.ground_installations();
        let flown = sim.true_body_installations();
        for s in Sensor::ALL {
            let shift = ground.get(s).angle_to(flown.get(s)) / ARCSEC;
            assert!((100.0..=700.0).contains(&shift), "{s} {shift}″");
            let bore = boresight_of(flown.get(s));
            let off_zenith = angle_between(&bore, &-Vector3::z()).to_degrees();
            assert!((off_zenith - 40.0).abs() < 0.2, "{off_zenith}");
        }
    }
}

#[test]
fn realised_frame_is_the_one_ground_ss2_ss3_define() {
    let sim = Simulator::new(SimulatorConfig::default()).unwrap();
    let ground = sim.ground_installations();
    let flown = sim.true_installations();
    // ss2's boresight keeps its ground value; ss3's stays in the ground ss2–ss3 plane.
    let (g2, g3) = (boresight_of(&ground.ss2), boresight_of(&ground.ss3));
    assert!(angle_between(&boresight_of(&flown.ss2), &g2) < 1e-12);
    assert!(
        boresight_of(&flown.ss3)
            .dot(&g2.cross(&g3).normalize())
            .abs()
            < 1e-12
    );
    // The realised frame is off the true one by the launch shift (hundreds of arcsec).
    let offset = sim.q_realised_from_true().angle() / ARCSEC;
    assert!((10.0..1500.0).contains(&offset), "{offset}");
    // Truth in the realised frame composes to the same sensor attitude as the true frame.
    let span = sim.run(epoch(), 5.0);
    let e = &span.truth[3];
    let q_true = sim.q_j2000_from_true_body(e.t);
    for s in Sensor::ALL {
        let a = e.q_j2000_from_body * flown.get(s);
        let b = q_true * sim.true_body_installations().get(s);
        assert!(a.angle_to(&b) < 1e-12);
    }
}

#[test]
fn camera_samples_increase_to_the_right_of_the_track() {
    let sim = Simulator::new(SimulatorConfig::default()).unwrap();
    let t = epoch().plus_seconds(2000.0);
    let span = sim.run(t, 1.0);
    let q = span.truth[0].q_j2000_from_body * sim.q_body_from_camera();
    let (r, v) = sim.orbit_state(t);
    let right = v.cross(&r).normalize();
    assert!((q * Vector3::x()).dot(&right) > 0.999);
    assert!((q * Vector3::z()).dot(&-r.normalize()) > 0.999);
}

fn total(rms: &[f64; 3]) -> f64 {
    rms.iter().map(|r| r * r).sum::<f64>().sqrt()
}

#[test]
fn thermal_amplitudes_are_in_range() {
    let (_, span) = &*DAY;
    let stats = Sensor::ALL.map(|s| thermal_stats(&span.truth, s));
    for (s, (rms, peak)) in Sensor::ALL.iter().zip(&stats) {
        eprintln!(
            "{s}: rms {rms:.2?}″ (total {:.2}″) peak {peak:.2?}″",
            total(rms)
        );
    }
    let check = |stats: &[([f64; 3], [f64; 3]); 3], what: &str| {
        for (i, (rms, peak)) in stats.iter().enumerate() {
            let (lo, hi) = THERMAL_PEAK_ARCSEC[i];
            for p in peak {
                // The first orbit's peak is the target; a day adds lag and season changes.
                assert!(
                    (lo - 1e-6..=1.1 * hi).contains(p),
                    "{what} ss{} peak {p}",
                    i + 1
                );
            }
            if i > 0 {
                let ratio = total(&stats[0].0) / total(rms);
                assert!(ratio >= 3.0, "{what} ss1/ss{} RMS ratio {ratio}", i + 1);
            }
        }
    };
    check(&stats, "seed 7, one day");
    // Other seeds stay in the same ranges (two orbits each).
    for seed in [1, 2, 3] {
        let sim = Simulator::new(SimulatorConfig {
            seed,
            noise: false,
            ..SimulatorConfig::default()
        })
        .unwrap();
        let span = sim.run(epoch(), 12_000.0);
        check(
            &Sensor::ALL.map(|s| thermal_stats(&span.truth, s)),
            &format!("seed {seed}"),
        );
    }
}

#[test]
fn thermal_error_follows_orbit_and_season() {
    let sim = Simulator::new(noise_free_config()).unwrap();
    let period = sim.orbit().nodal_period_s();
    // Same u one orbit apart: close but not identical (lag, season); half an orbit: different.
    let a = sim.run(epoch().plus_seconds(20_000.0), 1.0).truth[0];
    let b = sim.run(epoch().plus_seconds(20_000.0 + period), 1.0).truth[0];
    let c = sim
        .run(epoch().plus_seconds(20_000.0 + 0.5 * period), 1.0)
        .truth[0];
    let d =
        |x: &EpochTruth, y: &EpochTruth| (x.thermal_rad.ss1 - y.thermal_rad.ss1).norm() / ARCSEC;
    assert!(d(&a, &b) < 1.0 && d(&a, &b) > 1e-4, "{}", d(&a, &b));
    assert!(d(&a, &c) > 2.0, "{}", d(&a, &c));
    // 181 days later, at the same u, the error has drifted by a few arcsec.
    let orbits = (181.0 * DAY_S / period).round();
    let e = sim
        .run(epoch().plus_seconds(20_000.0 + orbits * period), 1.0)
        .truth[0];
    assert!((1.0..30.0).contains(&d(&a, &e)), "{}", d(&a, &e));
}

#[test]
fn eclipse_covers_about_a_third_of_the_orbit() {
    let (_, span) = &*DAY;
    let lit = span.truth.iter().filter(|e| e.sunlit).count() as f64 / span.truth.len() as f64;
    assert!((0.55..0.75).contains(&lit), "{lit}");
}

#[test]
fn noise_statistics_match_the_configuration() {
    let config = SimulatorConfig {
        gaps: false,
        outages: false,
        ..SimulatorConfig::default()
    };
    let sim = Simulator::new(config.clone()).unwrap();
    let span = sim.run(epoch().plus_seconds(5_000.0), 1_200.0);
    for s in Sensor::ALL {
        let residuals: Vec<Vector3<f64>> = span
            .star_samples
            .iter()
            .zip(span.truth.iter().flat_map(|e| [e, e, e]))
            .filter(|(x, _)| x.sensor == s)
            .map(|(x, e)| {
                residual_arcsec(
                    &sim.noise_free_q_j2000_from_sensor(e, s),
                    &x.q_j2000_from_sensor,
                )
            })
            .collect();
        assert_eq!(residuals.len(), 4800);
        let sigma = |k: usize| robust_sigma(&residuals.iter().map(|r| r[k]).collect::<Vec<_>>());
        let (bx, by, z) = (sigma(0), sigma(1), sigma(2));
        let want_b = *config.boresight_sigma_arcsec.get(s);
        let want_z = *config.roll_sigma_arcsec.get(s);
        for got in [bx, by] {
            assert!(
                (got / want_b - 1.0).abs() < 0.1,
                "{s} boresight {got} vs {want_b}"
            );
        }
        assert!((z / want_z - 1.0).abs() < 0.1, "{s} roll {z} vs {want_z}");
    }
}

#[test]
fn outliers_are_rare_and_30_to_100_arcsec() {
    let sim = Simulator::new(SimulatorConfig {
        gaps: false,
        outages: false,
        outlier_probability: 0.05,
        boresight_sigma_arcsec: PerSensor::from_fn(|_| 0.01),
        roll_sigma_arcsec: PerSensor::from_fn(|_| 0.01),
        ..SimulatorConfig::default()
    })
    .unwrap();
    let span = sim.run(epoch(), 500.0);
    let mut outliers = 0;
    for (x, e) in span
        .star_samples
        .iter()
        .zip(span.truth.iter().flat_map(|e| [e, e, e]))
    {
        let size = residual_arcsec(
            &sim.noise_free_q_j2000_from_sensor(e, x.sensor),
            &x.q_j2000_from_sensor,
        )
        .norm();
        if size > 1.0 {
            outliers += 1;
            assert!((29.9..100.1).contains(&size), "{size}");
        }
    }
    let share = outliers as f64 / span.star_samples.len() as f64;
    assert!((0.04..0.06).contains(&share), "{share}");
}

#[test]
fn outages_are_tied_to_orbit_position_and_carry_wrong_quaternions() {
    let (sim, span) = &*DAY;
    let mut blinded_orbits = PerSensor::<std::collections::BTreeSet<i64>>::default();
    let period = sim.orbit().nodal_period_s();
    for e in &span.truth {
        assert!(e.valid.ss1);
        let orbit = (e.t.seconds_since(epoch()) / period).floor() as i64;
        for (s, lo, hi) in [(Sensor::Ss2, 25.0, 55.0), (Sensor::Ss3, 205.0, 235.0)] {
            if !e.valid.get(s) {
                assert!(
                    (lo..=hi).contains(&e.arg_lat_deg),
                    "{s} at u {}",
                    e.arg_lat_deg
                );
                blinded_orbits.get_mut(s).insert(orbit);
            }
        }
    }
    let orbits = DAY_S / period;
    for s in [Sensor::Ss2, Sensor::Ss3] {
        let share = blinded_orbits.get(s).len() as f64 / orbits;
        assert!(
            (0.15..0.85).contains(&share),
            "{s} blinded on {share} of orbits"
        );
    }
    // Invalid samples are garbage: degrees off the truth.
    let mut checked = 0;
    for (x, e) in span.star_samples.iter().zip(
        span.truth
            .iter()
            .filter(|e| !e.in_gap)
            .flat_map(|e| [e, e, e]),
    ) {
        assert_eq!(x.t, e.t);
        assert_eq!(x.valid, *e.valid.get(x.sensor));
        let off = sim
            .noise_free_q_j2000_from_sensor(e, x.sensor)
            .angle_to(&x.q_j2000_from_sensor)
            .to_degrees();
        if x.valid {
            assert!(off < 1e-9, "noise-free valid sample off by {off}°");
        } else {
            assert!(off > 1.9, "{off}°");
            checked += 1;
        }
    }
    assert!(checked > 1000);
    // Without outages everything is valid.
    let quiet = Simulator::new(SimulatorConfig {
        outages: false,
        ..noise_free_config()
    })
    .unwrap();
    let start = epoch().plus_seconds(30.0 / 360.0 * period);
    assert!(
        quiet
            .run(start, 600.0)
            .truth
            .iter()
            .all(|e| e.valid.ss2 && e.valid.ss3)
    );
}

#[test]
fn a_day_has_telemetry_gaps_of_90_to_180_s() {
    let (_, span) = &*DAY;
    let mut gaps = Vec::new();
    let mut current: Option<(Instant, Instant)> = None;
    for e in &span.truth {
        match (e.in_gap, current) {
            (true, None) => current = Some((e.t, e.t)),
            (true, Some((s, _))) => current = Some((s, e.t)),
            (false, Some(g)) => {
                gaps.push(g);
                current = None;
            }
            (false, None) => {}
        }
    }
    gaps.extend(current);
    assert!(!gaps.is_empty());
    assert!(gaps.len() <= 3, "{}", gaps.len());
    for &(first, last) in &gaps {
        let len = last.seconds_since(first) + 0.25;
        assert!((89.0..=181.0).contains(&len), "{len}");
        assert!(
            !span
                .star_samples
                .iter()
                .any(|s| s.t >= first && s.t <= last)
        );
        assert!(
            !span
                .orbit_samples
                .iter()
                .any(|o| o.t >= first && o.t <= last)
        );
    }
    let in_gap = span.truth.iter().filter(|e| e.in_gap).count();
    assert_eq!(span.star_samples.len(), 3 * (span.truth.len() - in_gap));
    assert!(span.orbit_samples.len() < 86_400 && span.orbit_samples.len() > 86_000);
}

#[test]
fn same_seed_same_output_and_different_seed_different_output() {
    let run = |seed| {
        Simulator::new(SimulatorConfig {
            seed,
            ..SimulatorConfig::default()
        })
        .unwrap()
        .run(epoch().plus_seconds(100.0), 300.0)
    };
    let a = run(7);
    assert_eq!(a, run(7));
    let b = run(8);
    assert_ne!(a.star_samples, b.star_samples);
    let first = |span: &SimulatedSpan| span.star_samples[0].q_j2000_from_sensor;
    assert!(first(&a).angle_to(&first(&b)) > 10.0 * ARCSEC);
}

#[test]
fn overlapping_runs_agree() {
    let sim = Simulator::new(SimulatorConfig::default()).unwrap();
    let a = sim.run(epoch().plus_seconds(1_000.0), 600.0);
    let b = sim.run(epoch().plus_seconds(1_300.0), 600.0);
    let offset = 1200; // 300 s at 4 Hz
    let mut compared = 0;
    for (ta, tb) in a.truth[offset..].iter().zip(&b.truth) {
        assert_eq!(ta.t, tb.t);
        assert_eq!(ta.valid, tb.valid);
        assert_eq!(ta.q_j2000_from_body, tb.q_j2000_from_body);
        for s in Sensor::ALL {
            // Only the lag's warm-up memory (e⁻⁸ of a swing) may differ.
            let d = (ta.thermal_rad.get(s) - tb.thermal_rad.get(s)).norm() / ARCSEC;
            assert!(d < 5e-3, "{d}");
        }
        compared += 1;
    }
    assert_eq!(compared, 1200);
    for (sa, sb) in a.star_samples[3 * offset..].iter().zip(&b.star_samples) {
        assert_eq!((sa.t, sa.sensor, sa.valid), (sb.t, sb.sensor, sb.valid));
        assert!(sa.q_j2000_from_sensor.angle_to(&sb.q_j2000_from_sensor) < 5e-3 * ARCSEC);
    }
}

/// The definition of `expected_installations` is what eq (4–6) recover on perfect data.
#[test]
fn calibration_on_noise_free_day_recovers_expected_installations() {
    let (sim, span) = &*DAY;
    let aligned = AlignedTelemetry::from_samples(&span.star_samples);
    let ground = installations_from_quaternions(&sim.ground_installations());
    let calibration = calibrate_installations(&aligned, &ground, 1000).unwrap();
    let expected = sim.expected_installations(&span.truth);
    assert_eq!(
        calibration.epochs_used,
        span.truth.iter().filter(|e| e.all_valid()).count()
    );
    for s in Sensor::ALL {
        let got = UnitQuaternion::from_rotation_matrix(calibration.installations.get(s));
        let diff = residual_arcsec(expected.get(s), &got);
        eprintln!("{s}: calibrated − expected {diff:.4?}″");
        assert!(diff.amax() < 0.1, "{s}: {diff:?}″");
        // ...while the thermal-free truth is off by the mean thermal offset.
        let vs_truth = residual_arcsec(sim.true_installations().get(s), &got);
        eprintln!("{s}: calibrated − true {vs_truth:.3?}″");
    }
}
