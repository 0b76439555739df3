//! The service end to end over real HTTP on loopback, on SQLite and on PostgreSQL:
//! simulate → ingest → recalibrate → compensate, scored against the simulator's truth.

use std::sync::OnceLock;
use std::time::Duration;

use nalgebra::{Rotation3, UnitQuaternion};
use reqwest::StatusCode;
use serde_json::{Value, json};

use crate::common::{
    ADMIN_TOKEN, Backend, Database, TestApp, get_json, post_body, post_json, recalibrate,
};
use alfe::config::Config;
use alfe::domain::evaluation::attitude_errors;
use alfe::domain::simulator::{SimulatedSpan, Simulator, SimulatorConfig};
use alfe::domain::{Instant, Pair};
use alfe::files::BATCH_SIZE;
use alfe::report::config_for;
use alfe::wire::{OrbitBatchDto, OrbitSampleDto, StarBatchDto, StarSampleDto};

const HOURS: f64 = 30.0;
const CALIBRATION_HOURS: f64 = 24.0;

struct Fixture {
    simulator: Simulator,
    span: SimulatedSpan,
    star_bodies: Vec<Vec<u8>>,
    orbit_bodies: Vec<Vec<u8>>,
}

fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let simulator = Simulator::new(SimulatorConfig::default()).unwrap();
        let span = simulator.run(start(), HOURS * 3600.0);
        let star_bodies = span
            .star_samples
            .chunks(BATCH_SIZE)
            .enumerate()
            .map(|(k, chunk)| {
                serde_json::to_vec(&StarBatchDto {
                    batch_id: format!("e2e-star-{k}"),
                    samples: chunk.iter().map(StarSampleDto::from).collect(),
                })
                .unwrap()
            })
            .collect();
        let orbit_bodies = span
            .orbit_samples
            .chunks(BATCH_SIZE)
            .enumerate()
            .map(|(k, chunk)| {
                serde_json::to_vec(&OrbitBatchDto {
                    batch_id: format!("e2e-orbit-{k}"),
                    frame: "J2000".into(),
                    samples: chunk.iter().map(OrbitSampleDto::from).collect(),
                })
                .unwrap()
            })
            .collect();
        Fixture {
            simulator,
            span,
            star_bodies,
            orbit_bodies,
        }
    })
}

fn start() -> Instant {
    SimulatorConfig::default().reference_epoch
}

fn config() -> Config {
    config_for(&fixture().simulator)
}

/// Ingest everything, four batches in flight at a time.
async fn ingest_all(app: &TestApp) {
    let f = fixture();
    let bodies: Vec<(&str, &Vec<u8>)> = f
        .orbit_bodies
        .iter()
        .map(|b| ("/v1/telemetry/orbit", b))
        .chain(
            f.star_bodies
                .iter()
                .map(|b| ("/v1/telemetry/star-sensors", b)),
        )
        .collect();
    for group in bodies.chunks(4) {
        let mut set = tokio::task::JoinSet::new();
        for (path, body) in group {
            let request = app
                .client
                .post(app.url(path))
                .header("content-type", "application/json")
                .body((*body).clone());
            set.spawn(async move {
                let response = request.send().await.unwrap();
                (
                    response.status(),
                    response.json::<Value>().await.unwrap_or(Value::Null),
                )
            });
        }
        while let Some(result) = set.join_next().await {
            let (status, body) = result.unwrap();
            assert_eq!(status, StatusCode::OK, "{body}");
            assert_eq!(body["replayed"], false, "{body}");
        }
    }
}

fn quaternion(v: &Value) -> UnitQuaternion<f64> {
    let c = |k: &str| v[k].as_f64().unwrap();
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(c("w"), c("x"), c("y"), c("z")))
}

async fn full_chain(backend: Backend) {
    let database = Database::fresh(backend).await;
    let app = TestApp::spawn(config(), &database).await;
    let f = fixture();

    ingest_all(&app).await;
    // A replay stores nothing and says so.
    let (status, body) =
        post_body(&app, "/v1/telemetry/star-sensors", f.star_bodies[0].clone()).await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(
        (body["replayed"].as_bool(), body["accepted"].as_u64()),
        (Some(true), Some(0))
    );

    // No model yet: compensation says so.
    let probe =
        json!({"pair": "ss12", "t": start().plus_seconds(100.0).to_string(), "arg_lat_deg": 10.0});
    let (status, body) = post_json(&app, "/v1/attitude/compensate", &probe, None).await;
    assert_eq!(status, StatusCode::CONFLICT, "{body}");

    let split = start().plus_seconds(CALIBRATION_HOURS * 3600.0);
    let job = recalibrate(&app, start(), split.plus_seconds(-0.25)).await;
    assert_eq!(job["model_versions"].as_array().unwrap().len(), 2, "{job}");
    let installation_id = job["installation_version"].as_str().unwrap().to_owned();

    let (status, models) = get_json(&app, "/v1/models?pair=ss12", None).await;
    assert_eq!(status, StatusCode::OK);
    let models = models.as_array().unwrap();
    assert_eq!(models.len(), 1);
    assert_eq!(models[0]["pair"], "ss12");
    assert_eq!(
        (
            models[0]["segments"].as_u64(),
            models[0]["harmonics"].as_u64()
        ),
        (Some(20), Some(8))
    );
    let model_id = models[0]["id"].as_str().unwrap();
    for angle in ["yaw", "roll", "pitch"] {
        let rms = models[0]["residual_arcsec"][angle]["rms"].as_f64().unwrap();
        assert!(rms > 0.0 && rms < 0.5, "{angle} residual RMS {rms}");
    }
    let (status, detail) = get_json(&app, &format!("/v1/models/{model_id}"), None).await;
    assert_eq!(status, StatusCode::OK);
    assert!(
        detail["model"].is_object() && detail["fourier"].is_object(),
        "{detail}"
    );
    let (status, installations) = get_json(&app, "/v1/installations", None).await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(installations[0]["id"], installation_id.as_str());
    assert!(installations[0]["sensors"]["ss1"]["q_body_from_sensor"]["w"].is_number());

    // Wait until the catalog has the new versions.
    for _ in 0..50 {
        if app.state.catalog().snapshot().model_count == 2 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }

    // Hold-out: every epoch of the last six hours, with nothing but pair and time —
    // quaternions and u come from what was ingested.
    // Epochs next to a telemetry gap (or the data's end) have star samples but no orbit within the
    // interpolation limit; the service refuses those (tested below), so skip them here.
    let truth = &f.span.truth;
    let near_gap = |i: usize| {
        i + 9 > truth.len() || truth[i.saturating_sub(8)..i + 9].iter().any(|e| e.in_gap)
    };
    let holdout: Vec<_> = (0..truth.len())
        .filter(|&i| truth[i].t >= split && !near_gap(i))
        .map(|i| &truth[i])
        .collect();
    let mut lf_rms = std::collections::HashMap::new();
    for pair in Pair::ALL {
        let (a, b) = pair.sensors();
        let epochs: Vec<_> = holdout
            .iter()
            .filter(|e| *e.valid.get(a) && *e.valid.get(b))
            .collect();
        let (mut t, mut estimated, mut initial, mut true_attitude) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for chunk in epochs.chunks(50_000) {
            let items: Vec<Value> = chunk
                .iter()
                .map(|e| json!({"pair": pair.as_str(), "t": e.t.to_string()}))
                .collect();
            let (status, body) = post_json(
                &app,
                "/v1/attitude/compensate",
                &json!({"items": items}),
                None,
            )
            .await;
            assert_eq!(
                status,
                StatusCode::OK,
                "{}",
                &body.to_string()[..body.to_string().len().min(2000)]
            );
            let results = body["results"].as_array().unwrap();
            assert_eq!(results.len(), chunk.len());
            for (e, r) in chunk.iter().zip(results) {
                assert_eq!(r["t"].as_str().unwrap(), e.t.to_string());
                assert_eq!(r["installation_version"], installation_id.as_str());
                if pair == Pair::Ss23 {
                    assert!(r["model_version"].is_null());
                } else {
                    assert!(r["model_version"].is_string());
                }
                let u = r["arg_lat_deg"].as_f64().unwrap();
                let du = (u - e.arg_lat_deg + 540.0).rem_euclid(360.0) - 180.0;
                assert!(du.abs() < 1e-3, "u {u} vs truth {}", e.arg_lat_deg);
                t.push(e.t);
                estimated.push(quaternion(&r["q_j2000_from_body"]).to_rotation_matrix());
                initial.push(quaternion(&r["q_j2000_from_body_initial"]).to_rotation_matrix());
                true_attitude.push(Rotation3::from(e.q_j2000_from_body));
            }
        }
        let compensated = attitude_errors(&t, &estimated, &true_attitude, 1.0, 30.0);
        let uncompensated = attitude_errors(&t, &initial, &true_attitude, 1.0, 30.0);
        eprintln!(
            "{backend:?} {pair}: low-frequency RMS vs truth initial {:.3}″ → compensated {:.3}″ ({} epochs)",
            uncompensated.low_frequency_rms_arcsec,
            compensated.low_frequency_rms_arcsec,
            compensated.epochs
        );
        lf_rms.insert(
            pair,
            (
                uncompensated.low_frequency_rms_arcsec,
                compensated.low_frequency_rms_arcsec,
            ),
        );
    }
    let reference = lf_rms[&Pair::Ss23].1;
    for pair in Pair::NON_REFERENCE {
        let (initial, compensated) = lf_rms[&pair];
        assert!(
            compensated <= 1.15 * reference,
            "{pair}: {compensated:.3}″ vs reference {reference:.3}″"
        );
        assert!(
            initial >= 3.0 * reference,
            "{pair}: uncompensated {initial:.3}″ vs {reference:.3}″"
        );
    }

    // One item with its own quaternions and latitude + pass; it names its versions.
    let e = holdout[1000];
    let q = |s: alfe::domain::Sensor| {
        let q = f.simulator.noise_free_q_j2000_from_sensor(e, s);
        json!({"w": q.w, "x": q.i, "y": q.j, "z": q.k})
    };
    let single = json!({
        "pair": "ss13",
        "t": e.t.to_string(),
        "arg_lat_deg": e.arg_lat_deg,
        "q_j2000_from_sensor": {"ss1": q(alfe::domain::Sensor::Ss1), "ss3": q(alfe::domain::Sensor::Ss3)},
    });
    let (status, result) = post_json(&app, "/v1/attitude/compensate", &single, None).await;
    assert_eq!(status, StatusCode::OK, "{result}");
    assert!(result["model_version"].is_string() && result["results"].is_null());
    let error = quaternion(&result["q_j2000_from_body"])
        .angle_to(&e.q_j2000_from_body)
        .to_degrees()
        * 3600.0;
    assert!(
        error < 3.0,
        "noise-free quaternions compensate to {error:.3}″ from truth"
    );

    // Latitude + pass (or latitude alone, the pass then taken from the stored orbit) maps
    // to u. The satellite's geodetic latitude is found from its J2000 position, which
    // ignores precession since J2000 (≈0.1°), so agreement is checked to 0.3°.
    let (position, _) = f.simulator.orbit_state(e.t);
    let geocentric = (position.z / position.norm()).asin().to_degrees();
    let height = position.norm() - alfe::domain::orbit::WGS84_A_M;
    let (mut lo, mut hi) = (-90.0_f64, 90.0_f64);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if alfe::domain::orbit::geocentric_lat_deg(mid, height) < geocentric {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let pass = if (90.0..270.0).contains(&e.arg_lat_deg) {
        "descending"
    } else {
        "ascending"
    };
    for item in [
        json!({"pair": "ss12", "t": e.t.to_string(), "lat_deg": lo, "pass": pass}),
        json!({"pair": "ss12", "t": e.t.to_string(), "lat_deg": lo}),
    ] {
        let (status, result) = post_json(&app, "/v1/attitude/compensate", &item, None).await;
        assert_eq!(status, StatusCode::OK, "{result}");
        let u = result["arg_lat_deg"].as_f64().unwrap();
        let du = (u - e.arg_lat_deg + 540.0).rem_euclid(360.0) - 180.0;
        assert!(du.abs() < 0.3, "{item}: u {u} vs truth {}", e.arg_lat_deg);
    }

    // At the edge of a telemetry gap the orbit cannot be interpolated: a 422 that says why.
    let edge = (1..truth.len())
        .find(|&i| truth[i].t >= split && truth[i - 1].in_gap && !truth[i].in_gap)
        .map(|i| &truth[i])
        .expect("the hold-out has a gap");
    let (status, body) = post_json(
        &app,
        "/v1/attitude/compensate",
        &json!({"items": [{"pair": "ss12", "t": edge.t.to_string()}]}),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
    assert_eq!(body["error"]["details"][0]["index"], 0);
    assert!(
        body["error"]["details"][0]["reason"]
            .as_str()
            .unwrap()
            .contains("orbit ephemeris"),
        "{body}"
    );

    // A large batch is compensated in one chunk per core: items that fail in different
    // chunks are all reported, in request order, and nothing else is answered.
    let good = single.clone();
    let bad = json!({"pair": "ss12", "t": edge.t.to_string()});
    let failing = [7, 12_000, 19_999];
    let items: Vec<Value> = (0..20_000)
        .map(|k| {
            if failing.contains(&k) {
                bad.clone()
            } else {
                good.clone()
            }
        })
        .collect();
    let (status, body) = post_json(
        &app,
        "/v1/attitude/compensate",
        &json!({"items": items}),
        None,
    )
    .await;
    assert_eq!(
        status,
        StatusCode::UNPROCESSABLE_ENTITY,
        "{}",
        &body.to_string()[..500]
    );
    let indices: Vec<u64> = body["error"]["details"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["index"].as_u64().unwrap())
        .collect();
    assert_eq!(indices, [7, 12_000, 19_999]);

    // The daily scheduler queues the one day not calibrated yet (day 2), once.
    let queued = alfe::service::calibration::schedule_daily(&app.state, 100_000)
        .await
        .unwrap();
    assert_eq!(queued.len(), 1, "{queued:?}");
    assert_eq!(queued[0].request.start, split);
    let again = alfe::service::calibration::schedule_daily(&app.state, 100_000)
        .await
        .unwrap();
    assert!(again.is_empty(), "{again:?}");
    let id = queued[0].id;
    for _ in 0..600 {
        let (_, job) = get_json(
            &app,
            &format!("/v1/admin/recalibrations/{id}"),
            Some(ADMIN_TOKEN),
        )
        .await;
        if job["status"] == "succeeded" {
            break;
        }
        assert_ne!(job["status"], "failed", "{job}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let (_, models) = get_json(&app, "/v1/models?pair=ss13", None).await;
    let epochs: Vec<&str> = models
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["epoch"].as_str().unwrap())
        .collect();
    assert_eq!(epochs.len(), 2);
    assert!(epochs[0] > epochs[1], "newest first: {epochs:?}");
    assert!(
        alfe::service::calibration::schedule_daily(&app.state, 100_000)
            .await
            .unwrap()
            .is_empty()
    );

    app.stop().await;
    database.drop_it().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn full_chain_on_sqlite() {
    full_chain(Backend::Sqlite).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn full_chain_on_postgres() {
    full_chain(Backend::Postgres).await;
}
