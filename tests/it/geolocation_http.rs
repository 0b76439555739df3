//! `/v1/geolocate` and `/v1/accuracy` over real HTTP on SQLite: simulate → ingest →
//! recalibrate the first day → geolocate hold-out check points whose ground truth comes
//! from the simulator's true attitude and orbit, traced by the simulator's own ray tracer
//! (`Simulator::true_ground_point`), never by the `domain::geolocation` under test.

use std::time::Duration;

use reqwest::StatusCode;
use serde_json::json;

use crate::common::{Backend, Database, TestApp, ingest_span, post_json, recalibrate};
use alfe::checkpoints::{camera_of, optics_of, true_attitude, true_line, usable_epochs};
use alfe::domain::geolocation::{Geodetic, LightModel, project};
use alfe::domain::simulator::{EpochTruth, Simulator, SimulatorConfig};
use alfe::domain::{Instant, Pair};
use alfe::report::config_for;

/// A day to calibrate on and a few hours of hold-out.
const HOURS: f64 = 27.0;
const CALIBRATION_HOURS: f64 = 24.0;
const GSD_M: f64 = 20.0;
/// Check points per pair, spread over the hold-out.
const CHECK_POINTS: usize = 300;

// Thresholds, each within about 2× of the value measured (printed beside it when run;
// the measured worst case is in each comment).
/// The inverse geolocation (`project`) of a traced true point finds its line time, s
/// (measured 9.5e-11 s; its Newton stops on a 1e-9 s step)…
const PROJECT_LINE_TIME_S: f64 = 2e-10;
/// …and its detector sample, px (measured 2.3e-8 px).
const PROJECT_SAMPLE_PX: f64 = 5e-8;
/// Uncompensated non-reference m_xy over the reference mode's (lower bound; measured
/// ≥ 4.66×).
const INITIAL_OVER_REFERENCE: f64 = 2.5;
/// The criterion: compensated within 10 % of the reference mode (measured ≤ 1.060×
/// on the 300 points, ≤ 0.997× on the scenes).
const COMPENSATED_OVER_REFERENCE: f64 = 1.10;
/// The reference mode's own m_xy against the traced truth, px: an absolute bound that a
/// geolocation error shared by every mode (which the ratios above cancel) cannot pass
/// (measured 0.167 px on the 300 points, 0.87 px RMS over the thermally tripled scenes).
const REFERENCE_M_XY_PX: f64 = 0.35;
const SCENE_REFERENCE_PX: f64 = 1.75;
/// A served ss23 point against the traced truth, m (measured 5.48 m).
const SERVED_VS_TRUTH_M: f64 = 11.0;
/// Table 2-like scenes: uncompensated RMS, px, and over the reference (lower bounds;
/// measured ≥ 3.33 px and ≥ 3.83×).
const SCENE_INITIAL_PX: f64 = 2.0;
const SCENE_INITIAL_OVER_REFERENCE: f64 = 3.0;

/// `m_xy` (initial, compensated) in pixels per pair.
type Rms = std::collections::HashMap<Pair, (f64, f64)>;

/// A served calibration: simulated telemetry ingested over HTTP, the first day calibrated.
struct Served {
    simulator: Simulator,
    span: alfe::domain::simulator::SimulatedSpan,
    app: TestApp,
    database: Database,
    start: Instant,
    split: Instant,
}

async fn serve(config: SimulatorConfig) -> Served {
    let start = config.reference_epoch;
    let simulator = Simulator::new(config).unwrap();
    let span = simulator.run(start, HOURS * 3600.0);
    let database = Database::fresh(Backend::Sqlite).await;
    let app = TestApp::spawn(config_for(&simulator), &database).await;

    ingest_span(&app, &span, "geo").await;
    let split = start.plus_seconds(CALIBRATION_HOURS * 3600.0);
    recalibrate(&app, start, split.plus_seconds(-0.25)).await;
    for _ in 0..50 {
        if app.state.catalog().snapshot().model_count == 2 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    Served {
        simulator,
        span,
        app,
        database,
        start,
        split,
    }
}

impl Served {
    /// Hold-out epochs away from telemetry gaps (near one, the orbit cannot be interpolated).
    fn holdout(&self) -> Vec<&EpochTruth> {
        usable_epochs(&self.span.truth, self.split)
    }

    /// A check point: the true ground position of `sample` at `t` (height `height_m`).
    fn check_point(&self, e: &EpochTruth, sample: f64, height_m: f64) -> serde_json::Value {
        let ground = self
            .simulator
            .true_ground_point(e.t, sample, height_m, &optics_of(&self.simulator))
            .unwrap();
        json!({
            "t": e.t.to_string(),
            "sample": sample,
            "ref_lat_deg": ground.lat_deg,
            "ref_lon_deg": ground.lon_deg,
            "ref_height_m": ground.height_m,
        })
    }

    /// `/v1/accuracy` of `check_points` in `pair`'s mode: `(initial, compensated)` m_xy, px.
    async fn accuracy(&self, pair: Pair, check_points: &[serde_json::Value]) -> (f64, f64) {
        let (status, body) = post_json(
            &self.app,
            "/v1/accuracy",
            &json!({"pair": pair.as_str(), "gsd_m": GSD_M, "check_points": check_points}),
            None,
        )
        .await;
        assert_eq!(status, StatusCode::OK, "{body}");
        assert_eq!(body["initial"]["n"], check_points.len());
        let m_xy = |which: &str| body[which]["m_xy"].as_f64().unwrap();
        (m_xy("initial"), m_xy("compensated"))
    }

    async fn stop(self) {
        self.app.stop().await;
        self.database.drop_it().await;
    }
}

/// The whole chain, asserting everything but the 10 % criterion; the `m_xy` per pair.
async fn chain() -> Rms {
    let chain = serve(SimulatorConfig::default()).await;
    let Served {
        simulator,
        app,
        start,
        ..
    } = &chain;
    let (simulator, app, start) = (simulator, app, *start);
    let holdout = chain.holdout();
    let camera = camera_of(simulator);
    let optics = optics_of(simulator);
    let light = LightModel::default();

    let mut stats = Rms::new();
    let (mut worst_dt, mut worst_sample) = (0.0f64, 0.0f64);
    for pair in Pair::ALL {
        let (a, b) = pair.sensors();
        let epochs: Vec<&EpochTruth> = holdout
            .iter()
            .copied()
            .filter(|e| *e.valid.get(a) && *e.valid.get(b))
            .collect();
        assert!(
            epochs.len() >= CHECK_POINTS,
            "{pair}: {} epochs",
            epochs.len()
        );
        let step = epochs.len() / CHECK_POINTS;
        let mut check_points = Vec::new();
        for (k, e) in epochs.iter().step_by(step).take(CHECK_POINTS).enumerate() {
            let sample = ((k * 397) % camera.samples as usize) as f64 + 0.25;
            let height_m = ((k * 131) % 2000) as f64;
            assert!(
                true_attitude(simulator, e.t).angle_to(&e.q_j2000_from_body) < 1e-9,
                "the realised-frame truth"
            );
            let ground = simulator
                .true_ground_point(e.t, sample, height_m, &optics)
                .unwrap();
            // (a) The inverse direction finds the same pixel as the independent trace
            // (a line lasts GSD / ground speed ≈ 3 ms).
            let (dt, s) = project(&ground, &camera, light, |dt| {
                let t = e.t.plus_seconds(dt);
                Ok(true_line(simulator, t, true_attitude(simulator, t)))
            })
            .unwrap();
            worst_dt = worst_dt.max(dt.abs());
            worst_sample = worst_sample.max((s - sample).abs());
            assert!(dt.abs() < PROJECT_LINE_TIME_S, "{pair} {}: dt {dt} s", e.t);
            assert!(
                (s - sample).abs() < PROJECT_SAMPLE_PX,
                "{pair} {}: sample {s} vs {sample}",
                e.t
            );
            check_points.push(json!({
                "t": e.t.to_string(),
                "sample": sample,
                "ref_lat_deg": ground.lat_deg,
                "ref_lon_deg": ground.lon_deg,
                "ref_height_m": ground.height_m,
            }));
        }
        let (status, body) = post_json(
            app,
            "/v1/accuracy",
            &json!({"pair": pair.as_str(), "gsd_m": GSD_M, "check_points": check_points}),
            None,
        )
        .await;
        assert_eq!(status, StatusCode::OK, "{body}");
        eprintln!(
            "{pair}: initial {} → compensated {}",
            body["initial"], body["compensated"]
        );
        assert_eq!(body["initial"]["n"], CHECK_POINTS);
        let m_xy = |which: &str| body[which]["m_xy"].as_f64().unwrap();
        stats.insert(pair, (m_xy("initial"), m_xy("compensated")));
    }
    eprintln!(
        "project vs traced truth: worst line time {worst_dt:.3e} s (threshold {PROJECT_LINE_TIME_S:.1e} s), \
         worst sample {worst_sample:.3e} px (threshold {PROJECT_SAMPLE_PX:.1e} px)"
    );
    let (reference_initial, reference) = stats[&Pair::Ss23];
    eprintln!("ss23: m_xy {reference:.3} px (threshold {REFERENCE_M_XY_PX} px)");
    assert!(
        reference <= REFERENCE_M_XY_PX,
        "ss23 vs the traced truth: {reference:.3} px"
    );
    assert!(
        (reference_initial - reference).abs() < 1e-9,
        "ss23 is not compensated: {reference_initial} vs {reference}"
    );
    for pair in Pair::NON_REFERENCE {
        let (initial, compensated) = stats[&pair];
        eprintln!(
            "{pair}: m_xy {initial:.3} px → {compensated:.3} px (ss23 {reference:.3} px): \
             initial {:.2}× (threshold ≥ {INITIAL_OVER_REFERENCE}×), compensated {:.3}× the reference",
            initial / reference,
            compensated / reference
        );
        assert!(
            initial >= INITIAL_OVER_REFERENCE * reference,
            "{pair}: initial {initial:.3} px vs reference {reference:.3} px"
        );
        assert!(
            compensated < initial,
            "{pair}: compensation made it worse: {initial:.3} px → {compensated:.3} px"
        );
    }

    // (c) /v1/geolocate: finite points, and 422s that name the field.
    let e = holdout[holdout.len() / 2];
    let (status, body) = post_json(
        app,
        "/v1/geolocate",
        &json!({"pair": "ss23", "points": [
            {"t": e.t.to_string(), "sample": 0.0},
            {"t": e.t.to_string(), "sample": 2999.0, "height_m": 1500.0},
        ]}),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{body}");
    assert_eq!(body["eop"], "none");
    let points = body["points"].as_array().unwrap();
    assert_eq!(points.len(), 2);
    for p in points {
        for k in ["lat_deg", "lon_deg", "height_m"] {
            assert!(p[k].as_f64().is_some_and(f64::is_finite), "{p}");
        }
    }
    assert!((points[1]["height_m"].as_f64().unwrap() - 1500.0).abs() < 1e-3);
    // The service's ss23 point is within a few pixels of the true one.
    let truth_point = simulator.true_ground_point(e.t, 0.0, 0.0, &optics).unwrap();
    let served = Geodetic {
        lat_deg: points[0]["lat_deg"].as_f64().unwrap(),
        lon_deg: points[0]["lon_deg"].as_f64().unwrap(),
        height_m: 0.0,
    };
    let miss_m = (alfe::domain::geolocation::ecef_from_geodetic(&served)
        - alfe::domain::geolocation::ecef_from_geodetic(&truth_point))
    .norm();
    eprintln!("ss23 /v1/geolocate vs truth: {miss_m:.2} m (threshold {SERVED_VS_TRUTH_M} m)");
    assert!(miss_m < SERVED_VS_TRUTH_M, "{miss_m} m");

    for (point, field) in [
        (json!({"t": e.t.to_string(), "sample": 99999.0}), "sample"),
        (
            json!({"t": start.plus_seconds(-86_400.0).to_string(), "sample": 10.0}),
            "t",
        ),
        (
            json!({"t": start.plus_seconds((HOURS + 2.0) * 3600.0).to_string(), "sample": 10.0}),
            "t",
        ),
    ] {
        let (status, body) = post_json(
            app,
            "/v1/geolocate",
            &json!({"pair": "ss12", "points": [{"t": e.t.to_string(), "sample": 5.0}, point]}),
            None,
        )
        .await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
        let details = body["error"]["details"].as_array().unwrap();
        assert_eq!(details.len(), 1, "{body}");
        assert_eq!(details[0]["index"], 1, "{body}");
        assert_eq!(details[0]["field"], field, "{body}");
    }
    let (status, body) = post_json(
        app,
        "/v1/geolocate",
        &json!({"pair": "ss99", "points": [{"t": e.t.to_string(), "sample": 5.0}]}),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");

    drop(holdout);
    chain.stop().await;
    stats
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn accuracy_shows_the_papers_pattern_on_sqlite() {
    chain().await;
}

/// The "within 10 % of the reference after compensation", over 300 check points
/// spread across the hold-out. Geolocation uses the smoothed star-sensor attitude
/// (`geolocation.attitude_smoothing_s`, standing in for gyro fusion); with raw per-sample
/// quaternions the non-reference pairs' larger noise floor alone made them 1.19×.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn compensated_accuracy_is_within_ten_percent_of_the_reference() {
    let stats = chain().await;
    let reference = stats[&Pair::Ss23].1;
    for pair in Pair::NON_REFERENCE {
        let compensated = stats[&pair].1;
        eprintln!(
            "{pair}: compensated {:.4}× the reference (threshold {COMPENSATED_OVER_REFERENCE}×)",
            compensated / reference
        );
        assert!(
            compensated <= COMPENSATED_OVER_REFERENCE * reference,
            "{pair}: compensated {compensated:.3} px vs reference {reference:.3} px"
        );
    }
}

/// Scenes like the paper's Table 2: 10 s images on the descending (daylight) passes of the
/// hold-out at 20–51°N, 25 check points each, every scene scored in all three attitude
/// modes. The simulator's thermo-elastic error is tripled so that the modes differ by the
/// paper's amounts (Table 5, installation-calibrated ss23–ss12: 10.5/6.1/19.5″; the default
/// profile gives 5.4/2.4/4.6″). The paper's pattern (Tables 6–7): non-reference images
/// several pixels off, within 10 % of the reference mode after compensation.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn table_2_like_images_show_the_papers_pattern() {
    let served = serve(SimulatorConfig {
        thermal_scale: 3.0,
        ..SimulatorConfig::default()
    })
    .await;
    let holdout = served.holdout();
    let inclination = SimulatorConfig::default().inclination_deg.to_radians();
    let latitude = |e: &EpochTruth| {
        (inclination.sin() * e.arg_lat_deg.to_radians().sin())
            .asin()
            .to_degrees()
    };
    let descending = |e: &EpochTruth| e.arg_lat_deg.to_radians().cos() < 0.0;
    let all_valid = |e: &EpochTruth| {
        Pair::ALL.iter().all(|p| {
            let (a, b) = p.sensors();
            *e.valid.get(a) && *e.valid.get(b)
        })
    };
    // Image centres: the first hold-out epoch past each target latitude on each pass.
    let mut centres: Vec<usize> = Vec::new();
    for target in [20.0, 24.0, 28.0, 32.0, 36.0, 40.0, 44.0, 48.0, 51.0] {
        for k in 1..holdout.len() {
            let (prev, e) = (holdout[k - 1], holdout[k]);
            let crosses = descending(e) && latitude(prev) >= target && latitude(e) < target;
            let apart = centres
                .iter()
                .all(|&c| holdout[c].t.seconds_since(e.t).abs() > 30.0);
            if crosses && apart && all_valid(e) {
                centres.push(k);
            }
        }
    }
    centres.sort();
    assert!(centres.len() >= 10, "{} scenes", centres.len());
    let camera = camera_of(&served.simulator);
    let mut per_pair: std::collections::HashMap<Pair, Vec<(f64, f64)>> = Default::default();
    eprintln!("scene | time | lat | ss12 initial → compensated | ss13 … | ss23 (px)");
    for (n, &c) in centres.iter().enumerate() {
        // 10 s of lines around the centre (every 4th epoch: 1 s apart), across the swath.
        let points: Vec<serde_json::Value> = (0..25)
            .filter_map(|k| holdout.get((c + 4 * k).checked_sub(48)?))
            .filter(|e| all_valid(e))
            .enumerate()
            .map(|(k, e)| {
                let sample = ((k * 613) % camera.samples as usize) as f64 + 0.5;
                served.check_point(e, sample, ((k * 97) % 1500) as f64)
            })
            .collect();
        assert!(points.len() >= 20, "scene {n}: {} points", points.len());
        let mut line = format!(
            "{:>2} | {} | {:5.1}°N",
            n + 1,
            holdout[c].t,
            latitude(holdout[c])
        );
        for pair in Pair::ALL {
            let (initial, compensated) = served.accuracy(pair, &points).await;
            line += &format!(" | {initial:.2} → {compensated:.2}");
            per_pair
                .entry(pair)
                .or_default()
                .push((initial, compensated));
        }
        eprintln!("{line}");
    }
    let rms = |v: &[(f64, f64)], pick: fn(&(f64, f64)) -> f64| {
        (v.iter().map(|x| pick(x).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
    };
    let reference = rms(&per_pair[&Pair::Ss23], |x| x.1);
    eprintln!("ss23: RMS over the scenes {reference:.2} px (threshold {SCENE_REFERENCE_PX} px)");
    assert!(
        reference <= SCENE_REFERENCE_PX,
        "ss23 scenes vs the traced truth: {reference:.2} px"
    );
    for pair in Pair::NON_REFERENCE {
        let (initial, compensated) = (
            rms(&per_pair[&pair], |x| x.0),
            rms(&per_pair[&pair], |x| x.1),
        );
        eprintln!(
            "{pair}: RMS over {} scenes {initial:.2} px → {compensated:.2} px; \
             reference mode {reference:.2} px ({:.3}×, threshold {COMPENSATED_OVER_REFERENCE}×); \
             initial {:.2}× the reference (threshold ≥ {SCENE_INITIAL_OVER_REFERENCE}×, \
             and ≥ {SCENE_INITIAL_PX} px)",
            centres.len(),
            compensated / reference,
            initial / reference
        );
        assert!(
            initial >= SCENE_INITIAL_PX,
            "{pair}: only {initial:.2} px off before compensation"
        );
        assert!(
            initial >= SCENE_INITIAL_OVER_REFERENCE * reference,
            "{pair}: {initial:.2} vs {reference:.2} px"
        );
        assert!(
            compensated <= COMPENSATED_OVER_REFERENCE * reference,
            "{pair}: compensated {compensated:.2} px vs reference {reference:.2} px"
        );
    }
    drop(holdout);
    served.stop().await;
}
