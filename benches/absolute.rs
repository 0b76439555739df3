//! The absolute fit (`domain::absolute::fit`) on 7 days of simulated control points, beside
//! a baseline measured in the same run: one dense least-squares solve (nalgebra's SVD) of
//! a design as large as one reweighting pass of the fit (2 rows per point, 3 × 24 spline
//! columns), without the image effects or the reweighting.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{DMatrix, DVector, Rotation3};

use alfe::domain::absolute::{AbsoluteConfig, Observation, default_max_sigma_arcsec, fit};
use alfe::domain::frames::r_wgs84_from_j2000;
use alfe::domain::geolocation::{Camera, LightModel, LineGeometry};
use alfe::domain::simulator::{ImagingPlan, PushBroomOptics, Simulator, SimulatorConfig};

const DAYS: f64 = 7.0;

fn observations() -> (Vec<Observation>, usize, Camera) {
    let sim = Simulator::new(SimulatorConfig::default()).expect("simulator");
    let optics = PushBroomOptics {
        focal_length_m: 0.7,
        pixel_pitch_m: 2.0e-5,
        center_sample: 1499.5,
    };
    // 7 images a pass: about 3 600 points a day, the size.
    let plan = ImagingPlan {
        images_per_pass: 7,
        ..ImagingPlan::default()
    };
    let start = sim.config().reference_epoch;
    let images = sim.images(start, start.plus_seconds(DAYS * 86_400.0), &plan);
    let mut observations = Vec::new();
    for (g, image) in images.iter().enumerate() {
        for p in sim.control_points(image, &plan, &optics).expect("points") {
            let t = p.point.t;
            let (position, velocity) = sim.orbit_state(t);
            let truth = sim.q_j2000_from_true_body(t) * sim.q_realised_from_true().inverse();
            observations.push(Observation {
                image: g,
                arg_lat_deg: sim.arg_lat_deg(t),
                line: LineGeometry {
                    r_wgs84_from_j2000: r_wgs84_from_j2000(t, None),
                    r_j2000_from_body: Rotation3::from(truth),
                    position_j2000_m: position,
                    velocity_j2000_mps: velocity,
                },
                sample: p.point.sample,
                ground: p.point.ground,
                sigma_m: p.point.sigma_m,
            });
        }
    }
    let camera = Camera {
        r_body_from_camera: sim.q_body_from_camera().to_rotation_matrix(),
        focal_length_m: optics.focal_length_m,
        pixel_pitch_m: optics.pixel_pitch_m,
        samples: 3000,
        center_sample: optics.center_sample,
    };
    (observations, images.len(), camera)
}

fn absolute(c: &mut Criterion) {
    let (observations, images, camera) = observations();
    let config = AbsoluteConfig::default();
    println!(
        "{} control points of {images} images over {DAYS} days",
        observations.len()
    );
    let mut group = c.benchmark_group("absolute");
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(8));
    group.bench_function("fit, 7 days of control points", |b| {
        b.iter(|| {
            fit(
                black_box(&observations),
                images,
                &camera,
                LightModel::default(),
                &config,
                default_max_sigma_arcsec(&camera),
            )
            .expect("fit")
        })
    });
    let rows = 2 * observations.len();
    let columns = 3 * config.knots;
    let design = DMatrix::<f64>::from_fn(rows, columns, |i, j| {
        ((i * 31 + j * 17) % 97) as f64 / 97.0 + if i % columns == j { 1.0 } else { 0.0 }
    });
    let target = DVector::<f64>::from_fn(rows, |i, _| (i % 13) as f64);
    group.bench_function(
        "baseline: one dense least-squares solve of that size (SVD)",
        |b| {
            b.iter(|| {
                black_box(&design)
                    .clone()
                    .svd(true, true)
                    .solve(black_box(&target), 1e-12)
                    .expect("solve")
            })
        },
    );
    group.finish();
}

criterion_group!(benches, absolute);
criterion_main!(benches);
