//! Frame benchmarks: the exact IAU 2006/2000A celestial-to-terrestrial matrix (`c2t06a`)
//! against the tabulated fast path of `EarthRotation`, plus EOP interpolation.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};

use alfe::domain::Instant;
use alfe::domain::eop::parse_finals2000a;
use alfe::domain::frames::{EarthOrientation, EarthRotation, r_wgs84_from_j2000};

fn frames(c: &mut Criterion) {
    let table = parse_finals2000a(include_str!("../tests/fixtures/finals2000A_2021_2023.txt"))
        .expect("fixture parses");
    let t0: Instant = "2022-05-17T00:00:00Z".parse().expect("time");
    let t1 = t0.plus_seconds(86_400.0);
    let t = t0.plus_seconds(43_210.123_456);
    let eop = table.interpolate(t).expect("covered");
    let fast = EarthRotation::new(t0, t1, 3_600.0, Some(&table)).expect("fast path");

    let mut group = c.benchmark_group("frames");
    group.measurement_time(Duration::from_secs(3));
    group.bench_function("exact c2t06a with EOP", |b| {
        b.iter(|| r_wgs84_from_j2000(black_box(t), Some(black_box(&eop))))
    });
    group.bench_function("exact EarthOrientation (rotation + omega)", |b| {
        b.iter(|| EarthOrientation::exact(black_box(t), Some(black_box(&eop))))
    });
    group.bench_function("fast EarthRotation::at (3600 s grid)", |b| {
        let mut k = 0u32;
        b.iter(|| {
            // Walk the day so the bracket search is not always the same node.
            k = (k + 7_919) % 86_400;
            fast.at(black_box(t0.plus_seconds(f64::from(k) + 0.25)))
        })
    });
    group.bench_function("EOP interpolate", |b| {
        b.iter(|| table.interpolate(black_box(t)))
    });
    group.sample_size(10);
    group.bench_function("EarthRotation::new one day, 3600 s", |b| {
        b.iter(|| EarthRotation::new(black_box(t0), t1, 3_600.0, Some(&table)))
    });
    group.finish();
}

criterion_group!(benches, frames);
criterion_main!(benches);
