//! Core benchmarks: a full day's calibration and one compensation, each beside a
//! baseline measured in the same run (see BENCHMARKS.md for how the ratios read).

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Rotation3, UnitQuaternion};

use alfe::domain::calibration::{CalibrationParams, calibrate};
use alfe::domain::compensation::{PairAttitude, compensate};
use alfe::domain::simulator::{Simulator, SimulatorConfig};
use alfe::domain::{Pair, Sensor};

fn full_day_calibration(c: &mut Criterion) {
    let simulator = Simulator::new(SimulatorConfig::default()).expect("default simulator");
    let start = SimulatorConfig::default().reference_epoch;
    let span = simulator.run(start, 86_400.0);
    let ground = simulator
        .ground_installations()
        .map(|_, q| q.to_rotation_matrix());
    let params = CalibrationParams::default();
    let mut group = c.benchmark_group("calibration");
    group.sample_size(10);
    group.bench_function("baseline: one pass, quaternion to matrix per sample", |b| {
        b.iter(|| {
            let mut acc = Rotation3::identity();
            for s in &span.star_samples {
                acc = Rotation3::from_matrix_unchecked(
                    acc.matrix() + s.q_j2000_from_sensor.to_rotation_matrix().matrix(),
                );
            }
            black_box(acc)
        })
    });
    group.bench_function(
        "full day at 4 Hz (installation, extraction, both fits)",
        |b| {
            b.iter(|| {
                calibrate(
                    black_box(&span.star_samples),
                    &span.orbit_samples,
                    &ground,
                    &params,
                )
            })
        },
    );
    group.finish();

    let calibration = calibrate(&span.star_samples, &span.orbit_samples, &ground, &params)
        .expect("calibration of the simulated day");
    let attitude =
        PairAttitude::new(&calibration.installation.installations, params.lfe.solver).unwrap();
    let model = calibration.models.ss12.chosen(params.family);
    let fourier = calibration
        .models
        .ss12
        .chosen(alfe::domain::calibration::ModelFamily::PiecewiseFourier);
    let sample = |sensor: Sensor| {
        span.star_samples
            .iter()
            .find(|s| s.sensor == sensor && s.valid)
            .map(|s| s.q_j2000_from_sensor)
            .unwrap()
    };
    let (q1, q2) = (sample(Sensor::Ss1), sample(Sensor::Ss2));
    let mut group = c.benchmark_group("compensation");
    group.bench_function("baseline: quaternion product", |b| {
        b.iter(|| black_box(black_box(q1) * black_box(q2)))
    });
    for (name, model) in [("chosen model", &model), ("piecewise Fourier", &fourier)] {
        group.bench_function(format!("one ss12 compensation ({name})"), |b| {
            b.iter(|| {
                let initial = attitude
                    .initial(Pair::Ss12, black_box(&q1), black_box(&q2))
                    .unwrap();
                let r = compensate(&initial, model.eval(black_box(123.4)));
                black_box(UnitQuaternion::from_rotation_matrix(&r))
            })
        });
    }
    group.finish();
}

criterion_group!(benches, full_day_calibration);
criterion_main!(benches);
