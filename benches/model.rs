//! Spatial LFE models over one day of 4 Hz samples (345 600 points, ≈ 14.6 orbits).
//!
//! `cargo bench --bench model -- --warm-up-time 1 --measurement-time 3`

use std::hint::black_box;

use alfe::domain::YawRollPitch;
use alfe::domain::model::{FourierConfig, PeriodicSpline, PiecewiseFourier, SplineConfig};
use criterion::{Criterion, criterion_group, criterion_main};

const SAMPLES_PER_DAY: usize = 4 * 86_400;
const ORBIT_PERIOD_S: f64 = 98.8 * 60.0;

/// One day of argument of latitude, orbit numbers and noisy LFE angles (arcsec).
fn one_day() -> (Vec<f64>, Vec<u32>, Vec<YawRollPitch>) {
    let mut state = 0x2545_F491_4F6C_DD1Du64;
    let mut noise = move || {
        // xorshift64*, mapped to a roughly unit-variance sum of uniforms.
        let mut sum = 0.0;
        for _ in 0..4 {
            state ^= state >> 12;
            state ^= state << 25;
            state ^= state >> 27;
            let bits = state.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11;
            sum += bits as f64 / (1u64 << 53) as f64 - 0.5;
        }
        sum * 3f64.sqrt()
    };
    let mut u = Vec::with_capacity(SAMPLES_PER_DAY);
    let mut orbit = Vec::with_capacity(SAMPLES_PER_DAY);
    let mut values = Vec::with_capacity(SAMPLES_PER_DAY);
    for i in 0..SAMPLES_PER_DAY {
        let phase = i as f64 * 0.25 / ORBIT_PERIOD_S;
        let revolution = phase.floor();
        let u_deg = ((phase - revolution) * 360.0).min(359.999_999);
        let r = u_deg.to_radians();
        let eclipse = (8.0 * (r - 4.0).sin()).tanh();
        u.push(u_deg);
        orbit.push(revolution as u32);
        values.push(YawRollPitch {
            yaw: 6.0 * (r + 0.3).cos() + 2.5 * (2.0 * r).sin() + 3.0 * eclipse + 0.3 * noise(),
            roll: -4.0 * r.sin() + 1.5 * (2.0 * r + 0.5).cos() - 2.0 * eclipse + 0.3 * noise(),
            pitch: 10.0 * (r - 0.7).cos() + 1.2 * (5.0 * r).cos() + 5.0 * eclipse + 0.3 * noise(),
        });
    }
    (u, orbit, values)
}

fn models(c: &mut Criterion) {
    let (u, orbit, values) = one_day();
    let fourier_config = FourierConfig::default();
    let spline_config = SplineConfig::default();

    c.bench_function("fourier_fit_20x8_345600", |b| {
        b.iter(|| {
            PiecewiseFourier::fit(black_box(&u), black_box(&values), &fourier_config).unwrap()
        })
    });
    let mut group = c.benchmark_group("spline");
    group.sample_size(10);
    group.bench_function("spline_fit_cv_345600", |b| {
        b.iter(|| {
            PeriodicSpline::fit_cv(black_box(&u), black_box(&values), &orbit, &spline_config)
                .unwrap()
        })
    });
    group.finish();

    let fourier = PiecewiseFourier::fit(&u, &values, &fourier_config).unwrap();
    let (spline, report) = PeriodicSpline::fit_cv(&u, &values, &orbit, &spline_config).unwrap();
    eprintln!("spline CV chose {} knots", report.chosen_knots);
    let mut position = 0.0f64;
    c.bench_function("fourier_eval", |b| {
        b.iter(|| {
            position = (position + 7.123_456) % 360.0;
            fourier.eval(black_box(position))
        })
    });
    c.bench_function("spline_eval", |b| {
        b.iter(|| {
            position = (position + 7.123_456) % 360.0;
            spline.eval(black_box(position))
        })
    });
}

criterion_group!(benches, models);
criterion_main!(benches);
