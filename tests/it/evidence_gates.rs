//! Issue 29's gates over real HTTP, with the shipped gate limits: versions judged by the
//! evidence of their own window.
//!
//! Days 1 and 2 calibrate and serve. Day 3 carries a mid-day 30″ turn of ss1 (a glitch no
//! model of u explains): it is rejected, the failing check naming the residual of its own
//! window, and day 2 keeps serving. After a 56-day gap days 58 and 59 calibrate: the LFE has
//! moved with the season by more than `max_change_arcsec`, the window's held-out epochs back
//! the new versions, and they activate. Day 60 is then scored as a production line sees it:
//! the simulator's noise-free sensor quaternions compensated by the service, each mode
//! against the service's own reference mode at the same epoch (`D_p = R_pᵀ·R_23` after
//! compensation), RMS per axis over the day; beside it the same with day 59's versions
//! pinned (what no gate at all would serve) and with day 2's (what the old change gate left
//! serving).

use reqwest::StatusCode;
use serde_json::{Value, json};

use crate::common::{Backend, Database, TestApp, get_json, ingest_span, post_json, recalibrate};
use alfe::domain::rotation::YawRollPitch;
use alfe::domain::simulator::{Simulator, SimulatorConfig};
use alfe::domain::{Instant, Pair, Sensor};
use alfe::report::config_for;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

const DAY_S: f64 = 86_400.0;
/// Day 60 is scored every this many seconds.
const SCORE_STEP_S: f64 = 60.0;

fn day_start(day: u32) -> Instant {
    SimulatorConfig::default()
        .reference_epoch
        .plus_seconds(f64::from(day - 1) * DAY_S)
}

/// Simulate, ingest and recalibrate day `day` (1-based), ss1 turned by 30″ about its X axis
/// from noon when `glitch`; the finished job.
async fn calibrate_day(app: &TestApp, simulator: &Simulator, day: u32, glitch: bool) -> Value {
    let start = day_start(day);
    let mut span = simulator.run(start, DAY_S);
    if glitch {
        span.turn_sensor_from(
            Sensor::Ss1,
            start.plus_seconds(0.5 * DAY_S),
            Vector3::new(30.0, 0.0, 0.0),
        );
    }
    ingest_span(app, &span, &format!("day{day}")).await;
    drop(span);
    recalibrate(app, start, start.plus_seconds(DAY_S - 0.25)).await
}

/// The job's model versions, each with its pair.
async fn models_of(app: &TestApp, job: &Value) -> Vec<Value> {
    let mut models = Vec::new();
    for id in job["model_versions"].as_array().unwrap() {
        let (status, model) =
            get_json(app, &format!("/v1/models/{}", id.as_str().unwrap()), None).await;
        assert_eq!(status, StatusCode::OK, "{model}");
        models.push(model);
    }
    models
}

fn check<'a>(model: &'a Value, name: &str) -> Option<&'a Value> {
    model["checks"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == name)
}

fn quaternion(value: &Value) -> UnitQuaternion<f64> {
    let q = |k: &str| value[k].as_f64().unwrap();
    UnitQuaternion::from_quaternion(Quaternion::new(q("w"), q("x"), q("y"), q("z")))
}

fn quaternion_json(q: &UnitQuaternion<f64>) -> Value {
    json!({"w": q.w, "x": q.i, "y": q.j, "z": q.k})
}

/// What a day's compensation leaves of the LFE, RMS per axis (yaw, roll, pitch) of ss12 and
/// ss13, with the versions `pin` selects (the active ones when `None`); and the ss12 model
/// version that served.
async fn lfe_left(
    app: &TestApp,
    simulator: &Simulator,
    day: u32,
    pin: Option<&str>,
) -> ([[f64; 3]; 2], String) {
    let span = simulator.run(day_start(day), DAY_S);
    let stride = (SCORE_STEP_S * simulator.config().sample_rate_hz) as usize;
    let mut items = Vec::new();
    for truth in span.truth.iter().step_by(stride) {
        let q = |s: Sensor| quaternion_json(&simulator.noise_free_q_j2000_from_sensor(truth, s));
        for pair in [Pair::Ss12, Pair::Ss13, Pair::Ss23] {
            let (a, b) = pair.sensors();
            items.push(json!({
                "pair": pair.as_str(),
                "t": truth.t.to_string(),
                "arg_lat_deg": truth.arg_lat_deg,
                "q_j2000_from_sensor": {a.as_str(): q(a), b.as_str(): q(b)},
            }));
        }
    }
    drop(span);
    let mut body = json!({"items": items});
    if let Some(id) = pin {
        body["model_version"] = json!(id);
    }
    let (status, answer) = post_json(app, "/v1/attitude/compensate", &body, None).await;
    assert_eq!(status, StatusCode::OK, "{answer}");
    let results = answer["results"].as_array().unwrap();
    let mut sums = [[0.0; 3]; 2];
    for epoch in results.chunks(3) {
        let reference = quaternion(&epoch[2]["q_j2000_from_body"]);
        for (p, result) in epoch[..2].iter().enumerate() {
            let compensated = quaternion(&result["q_j2000_from_body"]);
            let left = YawRollPitch::from_rotation(
                &(compensated.inverse() * reference).to_rotation_matrix(),
            )
            .to_array();
            for (sum, v) in sums[p].iter_mut().zip(left) {
                *sum += v * v;
            }
        }
    }
    let n = (results.len() / 3) as f64;
    let served = results[0]["model_version"].as_str().unwrap().to_owned();
    (sums.map(|s| s.map(|v| (v / n).sqrt())), served)
}

fn worst(rms: &[f64; 3]) -> f64 {
    rms.iter().copied().fold(0.0, f64::max)
}

async fn gates_judge_by_evidence(backend: Backend) {
    // The thermal error at the paper's sizes (×3, as the Table 2 scenes have it): over the
    // 56 days the season then moves the LFE past the 5″ limit, as it did on the issue's
    // other satellite (9.8″); the default profile moves it 2.6″, which no gate questions.
    let simulator = Simulator::new(SimulatorConfig {
        thermal_scale: 3.0,
        ..SimulatorConfig::default()
    })
    .unwrap();
    let database = Database::fresh(backend).await;
    let config = config_for(&simulator);
    // The gates as shipped (config_for takes them from the shipped profile); no control
    // points here, so the held-out LFE epochs are the evidence.
    assert_eq!(config.gates, alfe::config::Config::shipped().gates);
    let app = TestApp::spawn(config, &database).await;

    let mut jobs = Vec::new();
    for day in [1, 2] {
        let job = calibrate_day(&app, &simulator, day, false).await;
        for model in models_of(&app, &job).await {
            assert_eq!(model["status"], "active", "day {day}: {model}");
        }
        jobs.push(job);
    }
    let day2 = jobs[1]["model_versions"][0].as_str().unwrap().to_owned();

    // Day 3: the glitch is rejected by its own window's residual, and day 2 keeps serving.
    let glitch = calibrate_day(&app, &simulator, 3, true).await;
    for model in models_of(&app, &glitch).await {
        let pair = model["pair"].as_str().unwrap();
        assert_eq!(model["status"], "rejected", "{model}");
        let residual = check(&model, &format!("residual {pair}")).unwrap();
        println!("glitch day, {pair}: {}", residual["reason"]);
        assert_eq!(residual["passed"], false, "{residual}");
        assert!(
            residual["reason"]
                .as_str()
                .unwrap()
                .contains("residual RMS of the fit"),
            "{residual}"
        );
    }
    tokio::time::sleep(std::time::Duration::from_millis(1200)).await;
    let (_, serving) = lfe_left(&app, &simulator, 3, None).await;
    assert_eq!(serving, day2, "day 3 is served by day 2's version");

    // Days 58 and 59, after 56 days without a calibration.
    let mut late = Vec::new();
    for day in [58, 59] {
        let job = calibrate_day(&app, &simulator, day, false).await;
        for model in models_of(&app, &job).await {
            let pair = model["pair"].as_str().unwrap();
            let change = check(&model, &format!("change {pair}"))
                .unwrap_or_else(|| panic!("no change check: {model}"));
            println!("day {day}, {pair}: {}", change["reason"]);
            assert_eq!(model["status"], "active", "day {day}: {model}");
            if day == 58 {
                // The season moved the LFE by more than the limit; the data backed it.
                assert!(
                    change["value"].as_f64().unwrap() > change["limit"].as_f64().unwrap(),
                    "{change}"
                );
                assert!(
                    change["reason"]
                        .as_str()
                        .unwrap()
                        .contains("the window's data supports it"),
                    "{change}"
                );
            }
        }
        late.push(job);
    }
    let day59 = late[1]["model_versions"][0].as_str().unwrap().to_owned();
    tokio::time::sleep(std::time::Duration::from_millis(1200)).await;

    let (served, serving) = lfe_left(&app, &simulator, 60, None).await;
    let (no_gates, _) = lfe_left(&app, &simulator, 60, Some(&day59)).await;
    let (stale, _) = lfe_left(&app, &simulator, 60, Some(&day2)).await;
    println!(
        "day 60 LFE left, RMS yaw/roll/pitch ss12 | ss13, {backend:?}: served {served:.3?}, \
         day 59 pinned (no gates) {no_gates:.3?}, day 2 pinned (the old gate) {stale:.3?}"
    );
    assert_eq!(serving, day59, "day 60 is served by day 59's version");
    for p in 0..2 {
        assert!(
            worst(&served[p]) <= 1.1 * worst(&no_gates[p]),
            "{served:?} against {no_gates:?}"
        );
        // What day 2's version would leave is many times more (measured: see the note).
        assert!(
            worst(&served[p]) < 0.5 * worst(&stale[p]),
            "{served:?} against {stale:?}"
        );
    }
    app.stop().await;
    database.drop_it().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_glitch_is_rejected_and_a_recalibration_after_weeks_serves_on_sqlite() {
    gates_judge_by_evidence(Backend::Sqlite).await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_glitch_is_rejected_and_a_recalibration_after_weeks_serves_on_postgres() {
    gates_judge_by_evidence(Backend::Postgres).await;
}
