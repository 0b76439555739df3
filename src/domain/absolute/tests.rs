//! The absolute fit against the simulator's truth: a known error put on the served
//! attitude, control points whose ground positions come from the simulator's own ray
//! tracer (not `domain::geolocation`), noise, per-image offsets and gross mismatches as
//! `ImagingPlan` has them.

use nalgebra::Rotation3;

use super::*;
use crate::domain::Instant;
use crate::domain::frames;
use crate::domain::geolocation::{accuracy_stats, geolocate, point_error_px};
use crate::domain::simulator::{
    ImagingPlan, PushBroomOptics, SimulatedControlPoint, SimulatedImage, Simulator, SimulatorConfig,
};

const OPTICS: PushBroomOptics = PushBroomOptics {
    focal_length_m: 0.7,
    pixel_pitch_m: 2.0e-5,
    center_sample: 1499.5,
};
const GSD_M: f64 = 20.0;

fn camera(sim: &Simulator) -> Camera {
    Camera {
        r_body_from_camera: sim.q_body_from_camera().to_rotation_matrix(),
        focal_length_m: OPTICS.focal_length_m,
        pixel_pitch_m: OPTICS.pixel_pitch_m,
        samples: 3000,
        center_sample: OPTICS.center_sample,
    }
}

/// The error the served attitude carries (what the reference mode's thermal error looks
/// like in size: an arcsec or two, varying over the orbit), arcsec.
fn planted(u_deg: f64) -> YawRollPitch {
    let u = u_deg.to_radians();
    YawRollPitch {
        yaw: 4.0 + 3.0 * u.sin(),
        roll: 1.5 + 0.8 * u.sin() - 0.4 * (2.0 * u).cos(),
        pitch: -1.0 + 0.6 * (2.0 * u).cos() + 0.3 * (3.0 * u).sin(),
    }
}

/// The served attitude at t: the truth (realised frame) turned by the planted error's
/// inverse, so that the correction to find is exactly `planted(u)`.
fn served_line(sim: &Simulator, t: Instant) -> LineGeometry {
    let truth = sim.q_j2000_from_true_body(t) * sim.q_realised_from_true().inverse();
    let (position, velocity) = sim.orbit_state(t);
    LineGeometry {
        r_wgs84_from_j2000: frames::r_wgs84_from_j2000(t, None),
        r_j2000_from_body: Rotation3::from(truth)
            * planted(sim.arg_lat_deg(t)).to_rotation().inverse(),
        position_j2000_m: position,
        velocity_j2000_mps: velocity,
    }
}

struct Scenario {
    sim: Simulator,
    images: Vec<SimulatedImage>,
    points: Vec<(usize, SimulatedControlPoint)>,
}

fn scenario(days: f64, plan: &ImagingPlan) -> Scenario {
    let sim = Simulator::new(SimulatorConfig::default()).unwrap();
    let start = sim.config().reference_epoch;
    let images = sim.images(start, start.plus_seconds(days * 86_400.0), plan);
    let points = images
        .iter()
        .enumerate()
        .flat_map(|(g, image)| {
            sim.control_points(image, plan, &OPTICS)
                .unwrap()
                .into_iter()
                .map(move |p| (g, p))
        })
        .collect();
    Scenario {
        sim,
        images,
        points,
    }
}

fn observations(s: &Scenario) -> Vec<Observation> {
    s.points
        .iter()
        .map(|(g, p)| Observation {
            image: *g,
            arg_lat_deg: s.sim.arg_lat_deg(p.point.t),
            line: served_line(&s.sim, p.point.t),
            sample: p.point.sample,
            ground: p.point.ground,
            sigma_m: p.point.sigma_m,
        })
        .collect()
}

/// RMS per angle of (fitted − planted) over the covered part of a 0.5° grid.
fn error_vs_planted(correction: &AbsoluteCorrection) -> (YawRollPitch, usize) {
    let mut sums = [0.0; 3];
    let mut n = 0;
    for i in 0..720 {
        let u = i as f64 * 0.5;
        if let Some(fitted) = correction.at(u) {
            let (f, p) = (fitted.to_array(), planted(u).to_array());
            for k in 0..3 {
                sums[k] += (f[k] - p[k]).powi(2);
            }
            n += 1;
        }
    }
    (
        YawRollPitch::from_array(sums.map(|s| (s / n.max(1) as f64).sqrt())),
        n,
    )
}

#[test]
fn exact_points_recover_the_planted_error() {
    let plan = ImagingPlan {
        point_noise_m: 0.0,
        image_offset_m: 0.0,
        gross_fraction: 0.0,
        ..ImagingPlan::default()
    };
    let s = scenario(1.0, &plan);
    let sim_camera = camera(&s.sim);
    let fit = fit(
        &observations(&s),
        s.images.len(),
        &sim_camera,
        LightModel::default(),
        &AbsoluteConfig::default(),
    )
    .unwrap();
    let (error, grid) = error_vs_planted(&fit.correction);
    println!(
        "exact points: {} points, coverage {:?}, error vs planted yaw/roll/pitch {:.4}/{:.4}/{:.4}″ over {grid} grid points, outliers {}",
        s.points.len(),
        fit.correction.coverage,
        error.yaw,
        error.roll,
        error.pitch,
        fit.outlier.iter().filter(|o| **o).count()
    );
    // One day's images leave a few gaps wider than 3° (measured: 91° of u in 4 arcs).
    assert!(
        grid > 150,
        "the descending band's arcs cover > 75° of u: {grid}"
    );
    // What is left is the spline's approximation of the planted sinusoids and the
    // first-order model (measured 0.0001/0.0005″ roll/pitch; yaw, seen only through the
    // swath's ±2.4°, 0.028″).
    assert!(error.roll < 0.001 && error.pitch < 0.001, "{error:?}");
    assert!(error.yaw < 0.06, "{error:?}");
}

#[test]
fn noisy_points_with_offsets_and_mismatches_recover_the_error_and_flag_the_mismatches() {
    let plan = ImagingPlan::default();
    let s = scenario(2.0, &plan);
    let sim_camera = camera(&s.sim);
    let fit = fit(
        &observations(&s),
        s.images.len(),
        &sim_camera,
        LightModel::default(),
        &AbsoluteConfig::default(),
    )
    .unwrap();
    let (error, grid) = error_vs_planted(&fit.correction);
    let gross = s.points.iter().filter(|(_, p)| p.gross).count();
    let flagged_gross = s
        .points
        .iter()
        .zip(&fit.outlier)
        .filter(|((_, p), out)| p.gross && **out)
        .count();
    let flagged_good = s
        .points
        .iter()
        .zip(&fit.outlier)
        .filter(|((_, p), out)| !p.gross && **out)
        .count();
    let good = s.points.len() - gross;
    println!(
        "{} images, {} points ({gross} gross): flagged {flagged_gross} gross, {flagged_good} good; \
         error vs planted yaw/roll/pitch {:.3}/{:.3}/{:.3}″ over {grid} grid points; \
         τ = {:.2} m, ŝ = {:.3}, passes {}; residual m_xy {:.3} px",
        s.images.len(),
        s.points.len(),
        error.yaw,
        error.roll,
        error.pitch,
        fit.image_offset_sigma_m,
        fit.robust_scale,
        fit.passes,
        fit.residual.m_xy
    );
    assert!(
        flagged_gross as f64 >= 0.95 * gross as f64,
        "{flagged_gross}/{gross}"
    );
    assert!(
        (flagged_good as f64) < 0.01 * good as f64,
        "{flagged_good}/{good}"
    );
    // The floor is the reference imagery's 5 m offsets (1.5″) averaged over the ~25 images
    // a knot's arc holds (measured 0.138/0.171″ roll/pitch, yaw 0.72″: 0.03 px).
    assert!(error.roll < 0.3 && error.pitch < 0.3, "{error:?}");
    assert!(error.yaw < 1.5, "{error:?}");
    // The EM estimate of the 5 m offsets (measured 4.93 m).
    assert!(
        (4.0..6.0).contains(&fit.image_offset_sigma_m),
        "{}",
        fit.image_offset_sigma_m
    );

    // Hold-out: day-3 images, their true pixels geolocated with the served attitude and
    // with the correction on top, against the ray tracer's truth.
    let start = s.sim.config().reference_epoch.plus_seconds(2.0 * 86_400.0);
    let holdout = s.sim.images(start, start.plus_seconds(86_400.0), &plan);
    let (mut before, mut after) = (Vec::new(), Vec::new());
    let mut uncovered = 0;
    for image in &holdout {
        let (mut b, mut a) = (Vec::new(), Vec::new());
        for p in s.sim.control_points(image, &plan, &OPTICS).unwrap() {
            let line = served_line(&s.sim, p.point.t);
            let u = s.sim.arg_lat_deg(p.point.t);
            let Some(corrected) = fit.correction.apply(&line.r_j2000_from_body, u) else {
                uncovered += 1;
                continue;
            };
            let track = line.r_wgs84_from_j2000 * line.velocity_j2000_mps;
            let score = |line: &LineGeometry| {
                let g = geolocate(
                    line,
                    &sim_camera,
                    p.point.sample,
                    p.truth.height_m,
                    LightModel::default(),
                )
                .unwrap();
                point_error_px(&g, &p.truth, &track, GSD_M)
            };
            b.push(score(&line));
            a.push(score(&LineGeometry {
                r_j2000_from_body: corrected,
                ..line
            }));
        }
        if !a.is_empty() {
            before.push(accuracy_stats(&b).m_xy);
            after.push(accuracy_stats(&a).m_xy);
        }
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (before, after) = (mean(&before), mean(&after));
    println!(
        "hold-out day: {} images, mean m_xy {before:.3} → {after:.3} px ({:.3}×), {uncovered} points outside the coverage",
        holdout.len(),
        after / before
    );
    assert!(after < 0.2 * before, "{before} → {after}");
}

#[test]
fn coverage_splits_at_gaps_wraps_through_zero_and_drops_thin_arcs() {
    let run = |from: f64, to: f64, n: usize| -> Vec<f64> {
        (0..n)
            .map(|i| from + (to - from) * i as f64 / (n - 1) as f64)
            .collect()
    };
    let mut u = run(100.0, 140.0, 50);
    u.extend(run(150.0, 160.0, 30));
    u.extend(run(200.0, 201.0, 5)); // too thin
    let arcs = coverage_arcs(u, 3.0, 20);
    assert_eq!(
        arcs,
        vec![
            Arc {
                from_deg: 100.0,
                to_deg: 140.0
            },
            Arc {
                from_deg: 150.0,
                to_deg: 160.0
            }
        ]
    );
    let mut u = run(350.0, 359.5, 30);
    u.extend(run(0.5, 10.0, 30));
    let arcs = coverage_arcs(u, 3.0, 20);
    assert_eq!(
        arcs,
        vec![Arc {
            from_deg: 350.0,
            to_deg: 10.0
        }]
    );
    assert!(arcs[0].contains(355.0) && arcs[0].contains(5.0) && arcs[0].contains(-2.0));
    assert!(!arcs[0].contains(180.0) && !arcs[0].contains(11.0));
}

#[test]
fn nothing_is_applied_outside_the_coverage() {
    let correction = AbsoluteCorrection {
        coefficients: vec![
            YawRollPitch {
                yaw: 1.0,
                roll: 2.0,
                pitch: 3.0
            };
            24
        ],
        coverage: vec![Arc {
            from_deg: 120.0,
            to_deg: 240.0,
        }],
    };
    correction.validate().unwrap();
    // Equal control values give that constant: (c + 4c + c)/6.
    let inside = correction.at(180.0).unwrap();
    assert!((inside.roll - 2.0).abs() < 1e-12 && (inside.pitch - 3.0).abs() < 1e-12);
    assert_eq!(correction.at(60.0), None);
    assert_eq!(correction.apply(&Rotation3::identity(), 300.0), None);
}

#[test]
fn bad_settings_and_too_few_points_are_refused() {
    for config in [
        AbsoluteConfig {
            knots: 3,
            ..AbsoluteConfig::default()
        },
        AbsoluteConfig {
            penalty: 0.0,
            ..AbsoluteConfig::default()
        },
        AbsoluteConfig {
            outlier_sigmas: 1.0,
            ..AbsoluteConfig::default()
        },
        AbsoluteConfig {
            image_offset_sigma_m: f64::NAN,
            ..AbsoluteConfig::default()
        },
    ] {
        assert!(
            matches!(config.validate(), Err(Error::InvalidParameter(_))),
            "{config:?}"
        );
    }
    let sim = Simulator::new(SimulatorConfig::default()).unwrap();
    let refused = fit(
        &[],
        0,
        &camera(&sim),
        LightModel::default(),
        &AbsoluteConfig::default(),
    );
    assert!(matches!(refused, Err(Error::InsufficientData(_))));
}
