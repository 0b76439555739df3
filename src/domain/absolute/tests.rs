//! The absolute fit against the simulator's truth: a known error put on the served
//! attitude, control points whose ground positions come from the simulator's own ray
//! tracer (not `domain::geolocation`), noise, per-image offsets and gross mismatches as
//! `ImagingPlan` has them.

use nalgebra::{DMatrix, DVector, Rotation3};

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

/// What a fit got right against the planted error, on a 0.5° grid.
struct Recovery {
    /// RMS per angle of (fitted − planted) over the covered grid points, arcsec.
    error: YawRollPitch,
    /// RMS per angle of (fitted − planted)/σ there: 1 when the fit's σ is honest.
    z: YawRollPitch,
    /// The same RMS error over the grid points within `data`, the arc of u the points span.
    error_on_data: YawRollPitch,
    covered: usize,
}

fn recovery(correction: &AbsoluteCorrection, data: (f64, f64)) -> Recovery {
    let (mut sums, mut z, mut on_data) = ([0.0; 3], [0.0; 3], [0.0; 3]);
    let (mut n, mut m) = (0, 0);
    for i in 0..720 {
        let u = i as f64 * 0.5;
        if let Some(fitted) = correction.at(u) {
            let (f, p) = (fitted.to_array(), planted(u).to_array());
            let sigma = correction.sigma_at(u).expect("a σ").to_array();
            let inside = (data.0..=data.1).contains(&u);
            for k in 0..3 {
                sums[k] += (f[k] - p[k]).powi(2);
                z[k] += ((f[k] - p[k]) / sigma[k]).powi(2);
                if inside {
                    on_data[k] += (f[k] - p[k]).powi(2);
                }
            }
            n += 1;
            m += usize::from(inside);
        }
    }
    let rms =
        |s: [f64; 3], n: usize| YawRollPitch::from_array(s.map(|s| (s / n.max(1) as f64).sqrt()));
    Recovery {
        error: rms(sums, n),
        z: rms(z, n),
        error_on_data: rms(on_data, m),
        covered: n,
    }
}

/// The arc of u the scenario's points span (they all lie on the descending pass).
fn data_span(s: &Scenario) -> (f64, f64) {
    s.points.iter().fold((360.0, 0.0), |(lo, hi), (_, p)| {
        let u = s.sim.arg_lat_deg(p.point.t);
        (f64::min(lo, u), f64::max(hi, u))
    })
}

/// A hold-out day scored: mean over images of m_xy, px.
struct Holdout {
    images: usize,
    before: f64,
    after: f64,
    /// Points where `correction` gave nothing (not scored).
    uncovered: usize,
}

/// The day after the scenario's, its images of `plan` (their true pixels) geolocated with
/// the served attitude and with `correction` on top, against the ray tracer's truth.
fn holdout(
    s: &Scenario,
    plan: &ImagingPlan,
    correction: impl Fn(f64) -> Option<YawRollPitch>,
) -> Holdout {
    let sim_camera = camera(&s.sim);
    let last = s.points.last().expect("points").1.point.t;
    let start = s.sim.config().reference_epoch.plus_seconds(
        (last.seconds_since(s.sim.config().reference_epoch) / 86_400.0).ceil() * 86_400.0,
    );
    let images = s.sim.images(start, start.plus_seconds(86_400.0), plan);
    let (mut before, mut after) = (Vec::new(), Vec::new());
    let mut uncovered = 0;
    for image in &images {
        let (mut b, mut a) = (Vec::new(), Vec::new());
        for p in s.sim.control_points(image, plan, &OPTICS).unwrap() {
            let line = served_line(&s.sim, p.point.t);
            let u = s.sim.arg_lat_deg(p.point.t);
            let Some(angles) = correction(u) else {
                uncovered += 1;
                continue;
            };
            let corrected = line.r_j2000_from_body * angles.to_rotation();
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
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    Holdout {
        images: images.len(),
        before: mean(&before),
        after: mean(&after),
        uncovered,
    }
}

/// The plain fit the issue compared with: per axis a Legendre polynomial of `degree` in u
/// over the points' arc, no image effects, Huber-reweighted (k = 2 robust sigmas) ten times.
fn plain_polynomial(rows: &[Row], degree: usize) -> impl Fn(f64) -> Option<YawRollPitch> {
    let (lo, hi) = rows.iter().fold((360.0, 0.0), |(lo, hi), r| {
        (f64::min(lo, r.u_deg), f64::max(hi, r.u_deg))
    });
    let terms = degree + 1;
    let legendre = move |u: f64| -> Vec<f64> {
        let x = 2.0 * (u - lo) / (hi - lo) - 1.0;
        let mut p = vec![1.0, x];
        for n in 1..degree {
            let n = n as f64;
            let next = ((2.0 * n + 1.0) * x * p[p.len() - 1] - n * p[p.len() - 2]) / (n + 1.0);
            p.push(next);
        }
        p.truncate(terms);
        p
    };
    let unknowns = 3 * terms;
    let design = |row: &Row| {
        let p = legendre(row.u_deg);
        let mut ax = vec![0.0; unknowns];
        let mut ay = vec![0.0; unknowns];
        for k in 0..3 {
            for d in 0..terms {
                ax[k * terms + d] = row.jx[k] * p[d];
                ay[k * terms + d] = row.jy[k] * p[d];
            }
        }
        (ax, ay)
    };
    let mut robust = vec![1.0; rows.len()];
    let mut a = DVector::<f64>::zeros(unknowns);
    for _ in 0..10 {
        let mut h = DMatrix::<f64>::zeros(unknowns, unknowns);
        let mut b = DVector::<f64>::zeros(unknowns);
        for (row, r) in rows.iter().zip(&robust) {
            let w = r / (row.sigma * row.sigma);
            let (ax, ay) = design(row);
            for p in 0..unknowns {
                b[p] += w * (ax[p] * row.zx + ay[p] * row.zy);
                for q in 0..unknowns {
                    h[(p, q)] += w * (ax[p] * ax[q] + ay[p] * ay[q]);
                }
            }
        }
        a = h.cholesky().expect("positive definite").solve(&b);
        let q: Vec<f64> = rows
            .iter()
            .map(|row| {
                let (ax, ay) = design(row);
                let x: f64 = ax.iter().zip(a.iter()).map(|(c, v)| c * v).sum::<f64>() - row.zx;
                let y: f64 = ay.iter().zip(a.iter()).map(|(c, v)| c * v).sum::<f64>() - row.zy;
                x.hypot(y) / row.sigma
            })
            .collect();
        let scale = robust_scale(&q);
        for (w, q) in robust.iter_mut().zip(q) {
            *w = if q > 2.0 * scale {
                2.0 * scale / q
            } else {
                1.0
            };
        }
    }
    move |u: f64| {
        (lo..=hi).contains(&u).then(|| {
            let p = legendre(u);
            let theta = |k: usize| (0..terms).map(|d| a[k * terms + d] * p[d]).sum::<f64>();
            YawRollPitch {
                roll: theta(0),
                pitch: theta(1),
                yaw: theta(2),
            }
        })
    }
}

/// Issue 29's table of levers: what each part of the fit does against the planted error on
/// a hold-out day, beside the plain polynomial, for three imaging plans. A measurement, not
/// a check: `cargo test --lib levers -- --ignored --nocapture`.
#[test]
#[ignore = "prints a table for docs/absolute.md"]
fn levers_against_a_plain_polynomial() {
    let plans = [
        ("jittered, 6 a pass", ImagingPlan::default()),
        ("chip library", ImagingPlan::chip_library()),
        (
            "jittered, 1 a pass",
            ImagingPlan {
                images_per_pass: 1,
                ..ImagingPlan::default()
            },
        ),
    ];
    println!(
        "| plan | fit | λ (yaw, roll, pitch) | hold-out m_xy after/before | points not covered |"
    );
    println!("|---|---|---|---|---|");
    for (name, plan) in &plans {
        let s = scenario(2.0, plan);
        let sim_camera = camera(&s.sim);
        let observations = observations(&s);
        let rows: Vec<Row> = observations
            .iter()
            .map(|o| Row::new(o, &sim_camera, LightModel::default(), 24).unwrap())
            .collect();
        let poly = plain_polynomial(&rows, 3);
        let h = holdout(&s, plan, &poly);
        println!(
            "| {name} | plain cubic Legendre, no image effects | — | {:.3} ({:.3} → {:.3} px) | {} |",
            h.after / h.before,
            h.before,
            h.after,
            h.uncovered
        );
        let variants: Vec<(String, AbsoluteConfig)> = vec![
            (
                "λ = 10⁻³ fixed (the former default)".into(),
                AbsoluteConfig {
                    penalty_candidates: Vec::new(),
                    ..AbsoluteConfig::default()
                },
            ),
            (
                "λ = 1 fixed".into(),
                AbsoluteConfig {
                    penalty: 1.0,
                    penalty_candidates: Vec::new(),
                    ..AbsoluteConfig::default()
                },
            ),
            ("λ by CV (default)".into(), AbsoluteConfig::default()),
            (
                "λ by CV, 12 knots".into(),
                AbsoluteConfig {
                    knots: 12,
                    ..AbsoluteConfig::default()
                },
            ),
            (
                "λ by CV, 48 knots".into(),
                AbsoluteConfig {
                    knots: 48,
                    ..AbsoluteConfig::default()
                },
            ),
        ];
        for (label, config) in variants {
            let fit = fit(
                &observations,
                s.images.len(),
                &sim_camera,
                LightModel::default(),
                &config,
                default_max_sigma_arcsec(&sim_camera),
            )
            .unwrap();
            let h = holdout(&s, plan, |u| fit.correction.at(u));
            let everywhere = holdout(&s, plan, |u| Some(fit.correction.fitted_at(u)));
            println!(
                "| {name} | {label} | {:.3}, {:.3}, {:.3} | {:.3} ({:.3} → {:.3} px); {:.3} served everywhere | {} |",
                fit.penalty.yaw,
                fit.penalty.roll,
                fit.penalty.pitch,
                h.after / h.before,
                h.before,
                h.after,
                everywhere.after / everywhere.before,
                h.uncovered
            );
        }
    }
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
        default_max_sigma_arcsec(&sim_camera),
    )
    .unwrap();
    let r = recovery(&fit.correction, data_span(&s));
    println!(
        "exact points: {} points over u {:?}, λ = {:?}, coverage {:?}; error vs planted \
         yaw/roll/pitch {:.4}/{:.4}/{:.4}″ on the points' arc, {:.4}/{:.4}/{:.4}″ over all \
         {} covered grid points; outliers {}",
        s.points.len(),
        data_span(&s),
        fit.penalty,
        fit.correction.coverage,
        r.error_on_data.yaw,
        r.error_on_data.roll,
        r.error_on_data.pitch,
        r.error.yaw,
        r.error.roll,
        r.error.pitch,
        r.covered,
        fit.outlier.iter().filter(|o| **o).count()
    );
    // One day's images span the descending band's ~150° of u, and the σ of exact points
    // stays small a little beyond: everything they span is served.
    assert!(r.covered as f64 >= 2.0 * (data_span(&s).1 - data_span(&s).0));
    // What is left on the points' arc is the spline's approximation of the planted
    // sinusoids and the first-order model (measured 0.0001/0.0005″ roll/pitch; yaw, seen
    // only through the swath's ±2.4°, 0.028″).
    let e = r.error_on_data;
    assert!(e.roll < 0.001 && e.pitch < 0.001, "{e:?}");
    assert!(e.yaw < 0.06, "{e:?}");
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
        default_max_sigma_arcsec(&sim_camera),
    )
    .unwrap();
    let r = recovery(&fit.correction, data_span(&s));
    let error = r.error;
    println!(
        "λ = {:?}, CV {:?}, coverage {:?}; σ-scaled error (z) yaw/roll/pitch {:.2}/{:.2}/{:.2}",
        fit.penalty, fit.cv, fit.correction.coverage, r.z.yaw, r.z.roll, r.z.pitch
    );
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
         error vs planted yaw/roll/pitch {:.3}/{:.3}/{:.3}″ over {} grid points; \
         τ = {:.2} m, ŝ = {:.3}, passes {}; residual m_xy {:.3} px",
        s.images.len(),
        s.points.len(),
        error.yaw,
        error.roll,
        error.pitch,
        r.covered,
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
    // The floor is the reference imagery's 5 m offsets (1.5″) averaged over the images a
    // knot's arc holds; over the whole covered arc, edges included (measured 0.245/0.223″
    // roll/pitch, yaw 0.70″: 0.03 px at the swath's edge).
    assert!(error.roll < 0.5 && error.pitch < 0.5, "{error:?}");
    assert!(error.yaw < 1.5, "{error:?}");
    // The fit's σ is honest: the error in units of σ has an RMS near 1 (measured 0.32,
    // 0.92, 0.73 yaw/roll/pitch; yaw's σ is the cautious one), so the coverage it draws
    // means what it says.
    for z in r.z.to_array() {
        assert!((0.3..2.0).contains(&z), "{:?}", r.z);
    }
    // The EM estimate of the 5 m offsets (measured 4.93 m).
    assert!(
        (4.0..6.0).contains(&fit.image_offset_sigma_m),
        "{}",
        fit.image_offset_sigma_m
    );

    // Hold-out: day-3 images, their true pixels geolocated with the served attitude and
    // with the correction on top, against the ray tracer's truth.
    let h = holdout(&s, &plan, |u| fit.correction.at(u));
    println!(
        "hold-out day: {} images, mean m_xy {:.3} → {:.3} px ({:.3}×), {} points outside the coverage",
        h.images,
        h.before,
        h.after,
        h.after / h.before,
        h.uncovered
    );
    let (before, after) = (h.before, h.after);
    assert!(after < 0.2 * before, "{before} → {after}");
}

/// A correction whose σ is 0.1″ on every axis except over `from..to` of u, where it is
/// `inside` (roll and pitch) and 10× that in yaw.
fn with_sigma(knots: usize, from: f64, to: f64, inside: f64) -> AbsoluteCorrection {
    let covariance_band = (0..knots)
        .map(|j| {
            let u = j as f64 * 360.0 / knots as f64;
            let sigma = if (from..=to).contains(&u) {
                inside
            } else {
                0.1
            };
            // Independent knots: σ(u)² = Σ b²·σ², a little below σ² between knots.
            PerAngle {
                roll: [sigma * sigma, 0.0, 0.0, 0.0],
                pitch: [sigma * sigma, 0.0, 0.0, 0.0],
                yaw: [100.0 * sigma * sigma, 0.0, 0.0, 0.0],
            }
        })
        .collect();
    AbsoluteCorrection {
        coefficients: vec![YawRollPitch::default(); knots],
        coverage: Vec::new(),
        covariance_band,
    }
}

#[test]
fn coverage_is_where_the_fits_own_sigma_is_within_the_limit() {
    let rule = CoverageRule {
        max_sigma_arcsec: 0.5,
        yaw_lever: 0.043,
        min_points: 20,
        reach_deg: 15.0,
    };
    let everywhere: Vec<f64> = (0..3600).map(|i| i as f64 * 0.1).collect();
    // σ of 2″ over knots 120°–180°: the arc between is not covered, the rest is, through 0°.
    let correction = with_sigma(36, 120.0, 180.0, 2.0);
    // At a knot the weights are 1/6, 4/6, 1/6: σ² = (1 + 16 + 1)/36 · 2².
    let sigma = correction.sigma_at(150.0).unwrap();
    assert!(
        (sigma.roll - 2.0 * 0.5f64.sqrt()).abs() < 1e-12,
        "{sigma:?}"
    );
    assert!(
        (sigma.yaw - 20.0 * 0.5f64.sqrt()).abs() < 1e-12,
        "{sigma:?}"
    );
    let arcs = rule.arcs(&correction, everywhere.clone());
    assert_eq!(arcs.len(), 1, "{arcs:?}");
    let arc = arcs[0];
    assert!(
        arc.contains(0.0) && arc.contains(100.0) && arc.contains(250.0),
        "{arc:?}"
    );
    assert!(!arc.contains(150.0), "{arc:?}");
    // Yaw counts by its lever: 10 × 0.1″ of yaw is 0.043″ at the swath's edge, within.
    assert!(rule.within(correction.sigma_at(300.0).unwrap()));
    // Everywhere within: the whole circle.
    let all = rule.arcs(&with_sigma(36, 0.0, 0.0, 0.1), everywhere);
    assert_eq!(
        all,
        vec![Arc {
            from_deg: 0.0,
            to_deg: 360.0
        }]
    );
    // Farther than one knot interval from every point nothing is served, whatever σ says.
    let band: Vec<f64> = (0..1000).map(|i| 100.0 + i as f64 * 0.1).collect();
    let reached = rule.arcs(&with_sigma(36, 0.0, 0.0, 0.1), band);
    assert_eq!(reached.len(), 1, "{reached:?}");
    assert!(
        reached[0].contains(85.0) && reached[0].contains(214.9),
        "{reached:?}"
    );
    assert!(
        !reached[0].contains(84.8) && !reached[0].contains(215.1),
        "{reached:?}"
    );
    // An arc holding fewer inlier points than min_points is dropped.
    let few: Vec<f64> = (0..10).map(|i| 200.0 + i as f64).collect();
    assert!(rule.arcs(&correction, few).is_empty());
    // A version fitted before the covariance was kept has no σ.
    let old = AbsoluteCorrection {
        covariance_band: Vec::new(),
        ..correction
    };
    assert_eq!(old.sigma_at(10.0), None);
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
        covariance_band: Vec::new(),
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
        0.5,
    );
    assert!(matches!(refused, Err(Error::InsufficientData(_))));
}
