//! The version lifecycle over real HTTP, on SQLite and on PostgreSQL (issue 14's "Done
//! when"): two whole windows pass every gate (the change gate included); a third whose ss1
//! samples are missing over u ∈ [100°, 250°] on every orbit is rejected by the coverage gate
//! and the previous version keeps serving; activate and retire
//! change what serves; `as_of` before a job gives the older version's answer exactly; pinned
//! answers are byte-identical across a restart; every move is in the action log.

use std::sync::OnceLock;

use reqwest::StatusCode;
use serde_json::{Value, json};

use crate::common::{
    ADMIN_TOKEN, Backend, Database, TestApp, get_json, ingest_span, post_json, recalibrate,
    unique_name,
};
use alfe::config::Config;
use alfe::domain::simulator::{SimulatedSpan, Simulator, SimulatorConfig};
use alfe::domain::{Instant, Sensor};
use alfe::report::config_for;

/// Each window is half a day (about eight orbits).
const WINDOW_S: f64 = 12.0 * 3600.0;

/// ss1 is blind over this arc of u on every orbit of the third window.
const BLIND_U_DEG: std::ops::RangeInclusive<f64> = 100.0..=250.0;

struct Fixture {
    simulator: Simulator,
    span: SimulatedSpan,
    /// A time in the third window where every sensor reports (u ≈ 30°).
    probe_t: Instant,
}

fn start() -> Instant {
    SimulatorConfig::default().reference_epoch
}

fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let simulator = Simulator::new(SimulatorConfig::default()).unwrap();
        let mut span = simulator.run(start(), 3.0 * WINDOW_S);
        let third = start().plus_seconds(2.0 * WINDOW_S);
        let blind: std::collections::HashSet<i64> = span
            .truth
            .iter()
            .filter(|e| e.t >= third && BLIND_U_DEG.contains(&e.arg_lat_deg))
            .map(|e| e.t.tai_nanos())
            .collect();
        span.star_samples
            .retain(|s| !(s.sensor == Sensor::Ss1 && blind.contains(&s.t.tai_nanos())));
        let probe_t = span
            .truth
            .iter()
            .find(|e| {
                e.t >= third.plus_seconds(3600.0)
                    && (25.0..35.0).contains(&e.arg_lat_deg)
                    && !e.in_gap
                    && e.valid.ss1
                    && e.valid.ss2
                    && e.valid.ss3
            })
            .expect("a probe epoch")
            .t;
        Fixture {
            simulator,
            span,
            probe_t,
        }
    })
}

/// An operator's own admin token, configured by its SHA-256 only (`[[auth.tokens]]`).
const OPERATOR_TOKEN: &str = "ops-alice-6f1d";

fn config() -> Config {
    let mut config = config_for(&fixture().simulator);
    config.auth.tokens.push(alfe::config::NamedToken {
        name: "ops-alice".into(),
        scope: alfe::config::Scope::Admin,
        sha256: alfe::http::auth::token_sha256(OPERATOR_TOKEN),
    });
    config
}

/// The body of a compensation, as bytes: pinned answers are compared byte for byte.
async fn compensate(app: &TestApp, selection: Value) -> (StatusCode, String) {
    let mut body = json!({"pair": "ss12", "t": fixture().probe_t.to_string()});
    if let (Some(body), Some(selection)) = (body.as_object_mut(), selection.as_object()) {
        body.extend(selection.clone());
    }
    let response = app
        .client
        .post(app.url("/v1/attitude/compensate"))
        .json(&body)
        .send()
        .await
        .unwrap();
    (response.status(), response.text().await.unwrap())
}

async fn serving_model(app: &TestApp, selection: Value) -> String {
    let (status, text) = compensate(app, selection).await;
    assert_eq!(status, StatusCode::OK, "{text}");
    let answer: Value = serde_json::from_str(&text).unwrap();
    answer["model_version"].as_str().unwrap().to_owned()
}

async fn admin(app: &TestApp, path: &str, reason: &str) -> (StatusCode, Value) {
    post_json(app, path, &json!({"reason": reason}), Some(ADMIN_TOKEN)).await
}

/// The ss12 model of a finished job, and its listing in `/v1/models`.
async fn ss12_model_of(app: &TestApp, job: &Value) -> (String, Value) {
    let (status, models) = get_json(app, "/v1/models?pair=ss12", None).await;
    assert_eq!(status, StatusCode::OK);
    let ids: Vec<&str> = job["model_versions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    let model = models
        .as_array()
        .unwrap()
        .iter()
        .find(|m| ids.contains(&m["id"].as_str().unwrap()))
        .unwrap_or_else(|| panic!("job {job} has no ss12 model in {models}"))
        .clone();
    (model["id"].as_str().unwrap().to_owned(), model)
}

fn check<'a>(model: &'a Value, name: &str) -> &'a Value {
    model["checks"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == name)
        .unwrap_or_else(|| panic!("no {name} check in {model}"))
}

async fn lifecycle(backend: Backend) {
    let database = Database::fresh(backend).await;
    let mut app = TestApp::spawn(config(), &database).await;
    let f = fixture();
    ingest_span(&app, &f.span, "lifecycle").await;
    let window = |k: f64| {
        let start = start().plus_seconds(k * WINDOW_S);
        (start, start.plus_seconds(WINDOW_S - 1e-9))
    };

    // The first two windows are whole: every gate passes and their versions serve. The
    // second is checked against the first, so a normal change passes the change gate.
    let (a, b) = window(0.0);
    recalibrate(&app, a, b).await;
    let (a, b) = window(1.0);
    let job = recalibrate(&app, a, b).await;
    let (first, listed) = ss12_model_of(&app, &job).await;
    println!("{backend:?}: second window's checks {}", listed["checks"]);
    assert_eq!(listed["status"], "active", "{listed}");
    for name in [
        "coverage",
        "residual ss12",
        "residual ss13",
        "change ss12",
        "change ss13",
    ] {
        assert_eq!(check(&listed, name)["passed"], true, "{listed}");
    }
    // The job is `succeeded` once stored; the catalog swaps its snapshot just after (the
    // worker's notice, or the next refresh), so wait for it before taking the answer.
    for _ in 0..50 {
        if serving_model(&app, json!({})).await == first {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    }
    let (status, before) = compensate(&app, json!({})).await;
    assert_eq!(status, StatusCode::OK, "{before}");
    assert_eq!(serving_model(&app, json!({})).await, first);
    let before_third_job = alfe::storage::now();

    // The third window lacks ss1 over 150° of u: rejected, with the coverage reason, and
    // the second window's version still serves, with the same answer.
    let (a, b) = window(2.0);
    let job = recalibrate(&app, a, b).await;
    assert_eq!(job["status"], "succeeded", "{job}");
    let (rejected, listed) = ss12_model_of(&app, &job).await;
    assert_eq!(listed["status"], "rejected", "{listed}");
    let coverage = check(&listed, "coverage");
    println!("{backend:?}: third window's checks {}", listed["checks"]);
    assert_eq!(coverage["passed"], false, "{coverage}");
    let gap = coverage["value"].as_f64().unwrap();
    assert!((150.0..155.0).contains(&gap), "widest gap {gap}°");
    assert!(
        coverage["reason"]
            .as_str()
            .unwrap()
            .contains("over the limit"),
        "{coverage}"
    );
    let (status, detail) = get_json(&app, &format!("/v1/models/{rejected}"), None).await;
    assert_eq!(
        (status, &detail["status"]),
        (StatusCode::OK, &json!("rejected"))
    );
    assert_eq!(
        compensate(&app, json!({})).await,
        (StatusCode::OK, before.clone())
    );

    // An operator overrides the gate: the rejected version serves (its epoch is nearer).
    let (status, moved) = post_json(
        &app,
        &format!("/v1/admin/models/{rejected}/activate"),
        &json!({"reason": "checked by hand"}),
        Some(OPERATOR_TOKEN),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{moved}");
    assert_eq!(moved["changes"][0]["from"], "rejected", "{moved}");
    assert_eq!(serving_model(&app, json!({})).await, rejected);
    let (status, again) = admin(
        &app,
        &format!("/v1/admin/models/{rejected}/activate"),
        "twice",
    )
    .await;
    assert_eq!(status, StatusCode::CONFLICT, "{again}");
    assert_eq!(again["error"]["code"], "invalid_transition");

    // `as_of` before the third job: exactly the answer it gave then.
    let as_of = json!({"as_of": before_third_job.to_string()});
    assert_eq!(
        compensate(&app, as_of.clone()).await,
        (StatusCode::OK, before.clone())
    );

    // Retired, it no longer serves; pinned, it still does.
    let (status, moved) = admin(
        &app,
        &format!("/v1/admin/models/{rejected}/retire"),
        "superseded",
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{moved}");
    assert_eq!(
        compensate(&app, json!({})).await,
        (StatusCode::OK, before.clone())
    );
    let pinned = json!({"model_version": rejected});
    assert_eq!(serving_model(&app, pinned.clone()).await, rejected);
    let (status, pinned_answer) = compensate(&app, pinned.clone()).await;
    assert_eq!(status, StatusCode::OK);

    // A pinned version that does not exist is a 404 naming it.
    let (status, text) = compensate(&app, json!({"model_version": "987654321"})).await;
    assert_eq!(status, StatusCode::NOT_FOUND, "{text}");
    assert!(text.contains("987654321"), "{text}");
    let (status, text) = compensate(
        &app,
        json!({"model_version": first, "as_of": before_third_job.to_string()}),
    )
    .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{text}");

    // The action log has every move, with its route and reason.
    let (status, events) = get_json(&app, "/v1/admin/version-events", Some(ADMIN_TOKEN)).await;
    assert_eq!(status, StatusCode::OK);
    let of_rejected: Vec<(&str, &str, &str)> = events
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["kind"] == "model" && e["version"] == rejected.as_str())
        .map(|e| {
            (
                e["to"].as_str().unwrap(),
                e["route"].as_str().unwrap(),
                e["reason"].as_str().unwrap(),
            )
        })
        .collect();
    assert_eq!(of_rejected.len(), 3, "{events}");
    assert_eq!(of_rejected[0].0, "retired");
    // A move names the token that made it (the admin token's name, an operator's named
    // token's), never the token.
    assert_eq!(
        of_rejected[0].1,
        format!("POST /v1/admin/models/{rejected}/retire by admin")
    );
    assert_eq!(of_rejected[0].2, "superseded");
    assert_eq!(
        of_rejected[1],
        (
            "active",
            format!("POST /v1/admin/models/{rejected}/activate by ops-alice").as_str(),
            "checked by hand"
        )
    );
    assert!(of_rejected[2].1.starts_with("job "), "{events}");
    assert!(of_rejected[2].2.contains("failed"), "{events}");

    // A restart serves the same bytes, pinned, as of, and by default.
    app.stop().await;
    app = TestApp::spawn(config(), &database).await;
    let same = |answer: String| (StatusCode::OK, answer);
    assert_eq!(
        compensate(&app, pinned.clone()).await,
        same(pinned_answer.clone())
    );
    assert_eq!(compensate(&app, as_of.clone()).await, same(before.clone()));
    assert_eq!(compensate(&app, json!({})).await, same(before.clone()));

    // `alfe backup` while the service runs; the copy, served, answers the same bytes.
    let backup = alfe_backup(&database.url(), backend);
    if let Some(copy) = backup {
        let restored = TestApp::spawn(config(), &copy).await;
        assert_eq!(
            compensate(&restored, pinned.clone()).await,
            same(pinned_answer)
        );
        assert_eq!(compensate(&restored, as_of).await, same(before.clone()));
        restored.stop().await;

        // Retention of one day on the copy drops its (2022) telemetry at start and keeps
        // every version.
        let mut keep_a_day = config();
        keep_a_day.storage.retain_days = Some(1);
        let trimmed = TestApp::spawn(keep_a_day, &copy).await;
        let window_end = start().plus_seconds(3.0 * WINDOW_S);
        let mut left = usize::MAX;
        for _ in 0..100 {
            left = trimmed
                .state
                .store()
                .coverage(start(), window_end)
                .await
                .unwrap()
                .len();
            if left == 0 {
                break;
            }
            tokio::time::sleep(std::time::Duration::from_millis(100)).await;
        }
        assert_eq!(left, 0, "coverage rows left after retention");
        let (status, models) = get_json(&trimmed, "/v1/models", None).await;
        assert_eq!(status, StatusCode::OK);
        assert_eq!(models.as_array().unwrap().len(), 6, "{models}");
        let (status, text) = compensate(&trimmed, json!({})).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{text}");
        trimmed.stop().await;
        copy.drop_it().await;
    }
    app.stop().await;
    database.drop_it().await;
}

/// `alfe backup` of `url`: on SQLite the copy, as a database to serve; on PostgreSQL the
/// command refuses and names `pg_dump`.
fn alfe_backup(url: &str, backend: Backend) -> Option<Database> {
    let out = std::env::temp_dir().join(format!("{}.db", unique_name("alfe_backup")));
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_alfe"))
        .args(["backup", "--out"])
        .arg(&out)
        .env("ALFE_DATABASE_URL", url)
        .output()
        .expect("running alfe backup");
    let stderr = String::from_utf8_lossy(&run.stderr);
    match backend {
        Backend::Sqlite => {
            assert!(run.status.success(), "alfe backup failed: {stderr}");
            Some(Database::Sqlite(out))
        }
        Backend::Postgres => {
            assert!(!run.status.success());
            assert!(stderr.contains("pg_dump -Fc"), "{stderr}");
            assert!(!out.exists());
            None
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_window_with_a_blind_arc_is_rejected_and_operators_decide_on_sqlite() {
    lifecycle(Backend::Sqlite).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_window_with_a_blind_arc_is_rejected_and_operators_decide_on_postgres() {
    lifecycle(Backend::Postgres).await;
}
