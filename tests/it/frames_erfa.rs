//! `R_wgs84_from_j2000` against ERFA's `c2t06a` (pyerfa), with and without EOP.
//!
//! The fixture is written by `scripts/gen_frame_fixtures.py` from pyerfa and the committed
//! EOP extract `tests/fixtures/finals2000A_2021_2023.txt`; regenerate it with that script.

use nalgebra::{Matrix3, Rotation3};
use serde::Deserialize;

use alfe::domain::Instant;
use alfe::domain::eop::{EopTable, EopValues, parse_finals2000a};
use alfe::domain::frames::{
    EarthRotation, jd_tt, jd_ut1, r_wgs84_from_j2000, rotation_angle_between,
};

/// IERS 2010 / ERFA agreement required by the geolocation issue.
const TOLERANCE_RAD: f64 = 1e-9;

#[derive(Debug, Deserialize)]
struct Fixture {
    cases: Vec<Case>,
}

#[derive(Debug, Deserialize)]
struct Case {
    t: Instant,
    tt_jd: [f64; 2],
    utc_jd: [f64; 2],
    eop: FixtureEop,
    ut1_jd_eop: [f64; 2],
    c2t_no_eop: [[f64; 3]; 3],
    c2t_eop: [[f64; 3]; 3],
}

#[derive(Debug, Deserialize)]
struct FixtureEop {
    x_arcsec: f64,
    y_arcsec: f64,
    ut1_minus_utc_s: f64,
}

fn fixture() -> Fixture {
    serde_json::from_str(include_str!("../fixtures/c2t06a.json")).expect("fixture parses")
}

fn table() -> EopTable {
    parse_finals2000a(include_str!("../fixtures/finals2000A_2021_2023.txt")).expect("EOP parses")
}

fn rotation(m: &[[f64; 3]; 3]) -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::from_fn(|i, j| m[i][j]))
}

fn jd_diff_days(a: (f64, f64), b: [f64; 2]) -> f64 {
    (a.0 - b[0]) + (a.1 - b[1])
}

#[test]
fn fixture_covers_2021_to_2023() {
    let f = fixture();
    assert!(f.cases.len() >= 30);
    let first: Instant = "2021-01-01T00:00:00Z".parse().unwrap();
    let last: Instant = "2024-01-01T00:00:00Z".parse().unwrap();
    assert!(f.cases.iter().all(|c| first <= c.t && c.t < last));
    assert!(
        f.cases
            .iter()
            .filter(|c| c.t.tai_nanos() % 1_000_000_000 != 0)
            .count()
            >= 25
    );
}

#[test]
fn time_scales_agree_with_erfa() {
    let table = table();
    for c in fixture().cases {
        // Two-part JDs carry ~1e-16 of a day (~10 ps); allow a microsecond-scale slack.
        assert!(
            jd_diff_days(jd_tt(c.t), c.tt_jd).abs() < 1e-11,
            "TT at {}",
            c.t
        );
        assert!(
            jd_diff_days(jd_ut1(c.t, None), c.utc_jd).abs() < 1e-11,
            "UTC at {}",
            c.t
        );
        let eop = table
            .interpolate(c.t)
            .expect("fixture inside the EOP table");
        assert!(
            jd_diff_days(jd_ut1(c.t, Some(&eop)), c.ut1_jd_eop).abs() < 1e-11,
            "UT1 at {}",
            c.t
        );
    }
}

#[test]
fn eop_interpolation_agrees_with_the_generator() {
    let table = table();
    for c in fixture().cases {
        let e = table.interpolate(c.t).expect("covered");
        assert!(
            (e.ut1_minus_utc_s - c.eop.ut1_minus_utc_s).abs() < 1e-9,
            "{}",
            c.t
        );
        assert!((e.x_arcsec - c.eop.x_arcsec).abs() < 1e-9, "{}", c.t);
        assert!((e.y_arcsec - c.eop.y_arcsec).abs() < 1e-9, "{}", c.t);
    }
}

#[test]
fn c2t06a_matches_erfa_with_and_without_eop() {
    let table = table();
    let (mut worst_none, mut worst_eop, mut worst_same_inputs) = (0.0f64, 0.0f64, 0.0f64);
    for c in fixture().cases {
        let none = rotation_angle_between(&r_wgs84_from_j2000(c.t, None), &rotation(&c.c2t_no_eop));
        // The whole chain: our parser, our interpolation, our time scales, sofars.
        let ours = table.interpolate(c.t).expect("covered");
        let eop =
            rotation_angle_between(&r_wgs84_from_j2000(c.t, Some(&ours)), &rotation(&c.c2t_eop));
        // The generator's own EOP numbers fed in: the frame math alone.
        let theirs = EopValues {
            x_arcsec: c.eop.x_arcsec,
            y_arcsec: c.eop.y_arcsec,
            ut1_minus_utc_s: c.eop.ut1_minus_utc_s,
            lod_ms: None,
        };
        let same = rotation_angle_between(
            &r_wgs84_from_j2000(c.t, Some(&theirs)),
            &rotation(&c.c2t_eop),
        );
        assert!(none <= TOLERANCE_RAD, "{} without EOP: {none:e} rad", c.t);
        assert!(eop <= TOLERANCE_RAD, "{} with EOP: {eop:e} rad", c.t);
        assert!(
            same <= TOLERANCE_RAD,
            "{} with ERFA's EOP: {same:e} rad",
            c.t
        );
        worst_none = worst_none.max(none);
        worst_eop = worst_eop.max(eop);
        worst_same_inputs = worst_same_inputs.max(same);
    }
    eprintln!(
        "max angle to ERFA c2t06a: {worst_none:.3e} rad without EOP, {worst_eop:.3e} rad with \
         EOP ({worst_same_inputs:.3e} rad with the generator's EOP values)"
    );
}

#[test]
fn fast_path_matches_erfa_over_three_years() {
    let table = table();
    let (first, last) = table.range();
    for eop in [None, Some(&table)] {
        let fast = EarthRotation::new(first, last, 3_600.0, eop).expect("table");
        let mut worst = 0.0f64;
        for c in fixture().cases {
            let erfa = rotation(if eop.is_some() {
                &c.c2t_eop
            } else {
                &c.c2t_no_eop
            });
            let angle = rotation_angle_between(&fast.r_wgs84_from_j2000(c.t).unwrap(), &erfa);
            assert!(angle <= TOLERANCE_RAD, "{}: {angle:e} rad", c.t);
            worst = worst.max(angle);
        }
        eprintln!(
            "fast path (3600 s grid) vs ERFA, EOP {}: max {worst:.3e} rad",
            eop.is_some()
        );
    }
}
