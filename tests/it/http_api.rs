//! The HTTP contract's edges over real HTTP: error shapes, all-or-nothing batches,
//! replays, limits, auth, operations routes and the OpenAPI description.

use reqwest::StatusCode;
use serde_json::{Value, json};

use crate::common::{ADMIN_TOKEN, Backend, Database, TestApp};
use alfe::config::Config;

fn sample(sensor: &str, k: usize) -> Value {
    json!({
        "sensor": sensor,
        "t": format!("2022-01-01T00:00:{:02}.{:02}Z", k / 4, (k % 4) * 25),
        "q_j2000_from_sensor": {"w": 1.0, "x": 0.0, "y": 0.0, "z": 0.0},
        "valid": true
    })
}

async fn send(
    app: &TestApp,
    method: reqwest::Method,
    path: &str,
    body: Option<&Value>,
    token: Option<&str>,
) -> (StatusCode, Value) {
    let mut request = app.client.request(method, app.url(path));
    if let Some(body) = body {
        request = request.json(body);
    }
    if let Some(token) = token {
        request = request.bearer_auth(token);
    }
    let response = request.send().await.unwrap();
    let status = response.status();
    (status, response.json().await.unwrap_or(Value::Null))
}

fn assert_error_shape(body: &Value, code: &str) {
    assert_eq!(body["error"]["code"], code, "{body}");
    assert!(
        body["error"]["message"]
            .as_str()
            .is_some_and(|m| !m.is_empty()),
        "{body}"
    );
    assert!(body["error"].get("details").is_some(), "{body}");
}

async fn with_app(backend: Backend, config: Config, check: impl AsyncFnOnce(&TestApp)) {
    let database = Database::fresh(backend).await;
    let app = TestApp::spawn(config, &database).await;
    check(&app).await;
    app.stop().await;
    database.drop_it().await;
}

async fn invalid_batch_stores_nothing_and_replay_is_idempotent(backend: Backend) {
    with_app(backend, Config::shipped(), async |app| {
        let mut samples: Vec<Value> = (0..40).map(|k| sample("ss1", k)).collect();
        samples[7]["q_j2000_from_sensor"]["w"] = json!(2.0);
        samples[9]["sensor"] = json!("ss9");
        samples[11]["t"] = json!("2022-13-01T00:00:00Z");
        let bad = json!({"batch_id": "b-1", "samples": samples});
        let (status, body) = send(app, reqwest::Method::POST, "/v1/telemetry/star-sensors", Some(&bad), None).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
        assert_error_shape(&body, "invalid_samples");
        let details: Vec<(u64, String)> = body["error"]["details"]
            .as_array()
            .unwrap()
            .iter()
            .map(|d| (d["index"].as_u64().unwrap(), d["field"].as_str().unwrap().to_owned()))
            .collect();
        assert_eq!(
            details,
            [(7, "q_j2000_from_sensor".into()), (9, "sensor".into()), (11, "t".into())]
        );
        // Text a backend cannot store (PostgreSQL text holds no U+0000) is refused on both.
        let nul = json!({"batch_id": "b-\u{0}1", "samples": (0..40).map(|k| sample("ss1", k)).collect::<Vec<_>>()});
        let (status, body) = send(app, reqwest::Method::POST, "/v1/telemetry/star-sensors", Some(&nul), None).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
        assert_error_shape(&body, "invalid_batch_id");

        // Nothing was stored: the same id with good samples is new, every sample accepted.
        let good = json!({"batch_id": "b-1", "samples": (0..40).map(|k| sample("ss1", k)).collect::<Vec<_>>()});
        let (status, body) = send(app, reqwest::Method::POST, "/v1/telemetry/star-sensors", Some(&good), None).await;
        assert_eq!(status, StatusCode::OK, "{body}");
        assert_eq!(body, json!({"batch_id": "b-1", "accepted": 40, "duplicates": 0, "replayed": false}));
        let stored = app
            .state
            .store()
            .star_samples("2022-01-01T00:00:00Z".parse().unwrap(), "2022-01-01T00:01:00Z".parse().unwrap())
            .await
            .unwrap();
        assert_eq!(stored.len(), 40);

        // A replay stores nothing; overlapping samples in a new batch are duplicates.
        let (_, body) = send(app, reqwest::Method::POST, "/v1/telemetry/star-sensors", Some(&good), None).await;
        assert_eq!(body, json!({"batch_id": "b-1", "accepted": 0, "duplicates": 0, "replayed": true}));
        // The same id with other samples is refused, naming the id, and stores nothing.
        let reused = json!({"batch_id": "b-1", "samples": (100..140).map(|k| sample("ss1", k)).collect::<Vec<_>>()});
        let (status, body) = send(app, reqwest::Method::POST, "/v1/telemetry/star-sensors", Some(&reused), None).await;
        assert_eq!(status, StatusCode::CONFLICT, "{body}");
        assert_error_shape(&body, "batch_conflict");
        assert_eq!(body["error"]["details"][0]["batch_id"], "b-1", "{body}");
        assert!(body["error"]["message"].as_str().unwrap().contains("\"b-1\""), "{body}");
        let stored = app
            .state
            .store()
            .star_samples("2022-01-01T00:00:00Z".parse().unwrap(), "2022-01-01T01:00:00Z".parse().unwrap())
            .await
            .unwrap();
        assert_eq!(stored.len(), 40, "nothing of the refused batch is stored");
        // The same samples written differently (other number and time spellings) replay.
        let respelled: Vec<Value> = (0..40)
            .map(|k| {
                let mut s = sample("ss1", k);
                s["q_j2000_from_sensor"] = json!({"z": 0, "y": 0.0, "x": -0.0, "w": 1});
                s
            })
            .collect();
        let respelled = serde_json::to_string_pretty(&json!({"samples": respelled, "batch_id": "b-1"})).unwrap();
        let response = app
            .client
            .post(app.url("/v1/telemetry/star-sensors"))
            .header("content-type", "application/json")
            .body(respelled)
            .send()
            .await
            .unwrap();
        assert_eq!(response.status(), StatusCode::OK);
        let body: Value = response.json().await.unwrap();
        assert_eq!(body["replayed"], true, "{body}");
        let overlap = json!({"batch_id": "b-2", "samples": (30..50).map(|k| sample("ss1", k)).collect::<Vec<_>>()});
        let (_, body) = send(app, reqwest::Method::POST, "/v1/telemetry/star-sensors", Some(&overlap), None).await;
        assert_eq!(body, json!({"batch_id": "b-2", "accepted": 10, "duplicates": 10, "replayed": false}));
    })
    .await;
}

#[tokio::test]
async fn invalid_batch_stores_nothing_and_replay_is_idempotent_on_sqlite() {
    invalid_batch_stores_nothing_and_replay_is_idempotent(Backend::Sqlite).await;
}

#[tokio::test]
async fn invalid_batch_stores_nothing_and_replay_is_idempotent_on_postgres() {
    invalid_batch_stores_nothing_and_replay_is_idempotent(Backend::Postgres).await;
}

fn orbit(k: usize) -> Value {
    let phase = k as f64 * 1.1e-3;
    json!({
        "t": format!("2022-01-01T00:{:02}:{:02}Z", k / 60, k % 60),
        "position_m": [7.078e6 * phase.cos(), 7.078e6 * phase.sin(), 1.0e3 * phase],
        "velocity_mps": [-7.5e3 * phase.sin(), 7.5e3 * phase.cos(), 0.5]
    })
}

fn control_point(k: usize) -> Value {
    json!({
        "image_id": format!("img-{}", k / 4), "pair": "ss12",
        "t": format!("2022-01-01T00:00:{:02}.5Z", k), "sample": 10.0 * k as f64,
        "lat_deg": 39.9, "lon_deg": 116.4, "height_m": 45.0
    })
}

/// `(index, field)` of every detail of a 409 `sample_conflict`.
fn conflicts(body: &Value) -> Vec<(u64, String)> {
    assert_error_shape(body, "sample_conflict");
    body["error"]["details"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| {
            assert!(d["reason"].as_str().is_some_and(|r| !r.is_empty()), "{d}");
            (
                d["index"].as_u64().unwrap(),
                d["field"].as_str().unwrap().to_owned(),
            )
        })
        .collect()
}

/// A stored key sent again with other values (a quaternion turned by 180°, another state, a
/// moved point) or twice in one batch with other values is refused whole, with every index;
/// the same values stay duplicates, and the refused batch's id stays free.
async fn conflicting_samples_are_refused_whole(backend: Backend) {
    with_app(backend, Config::shipped(), async |app| {
        let hour = ("2022-01-01T00:00:00Z".parse().unwrap(), "2022-01-01T01:00:00Z".parse().unwrap());
        let store = app.state.store();
        let post = async |route: &str, body: &Value| {
            send(app, reqwest::Method::POST, route, Some(body), None).await
        };

        let star_route = "/v1/telemetry/star-sensors";
        let first = json!({"batch_id": "s-1", "samples": (0..20).map(|k| sample("ss2", k)).collect::<Vec<_>>()});
        assert_eq!(post(star_route, &first).await.0, StatusCode::OK);
        let mut samples: Vec<Value> = (15..25).map(|k| sample("ss2", k)).collect();
        samples[1]["q_j2000_from_sensor"] = json!({"w": -1.0, "x": 0.0, "y": 0.0, "z": 0.0});
        samples[3]["valid"] = json!(false);
        let mut again = sample("ss2", 22);
        again["q_j2000_from_sensor"] = json!({"w": 0.0, "x": 1.0, "y": 0.0, "z": 0.0});
        samples.push(again);
        let (status, body) = post(star_route, &json!({"batch_id": "s-2", "samples": samples})).await;
        assert_eq!(status, StatusCode::CONFLICT, "{body}");
        assert_eq!(
            conflicts(&body),
            [(1, "q_j2000_from_sensor".into()), (3, "valid".into()), (10, "q_j2000_from_sensor".into())]
        );
        assert_eq!(store.star_samples(hour.0, hour.1).await.unwrap().len(), 20);
        let fixed = json!({"batch_id": "s-2", "samples": (15..25).map(|k| sample("ss2", k)).collect::<Vec<_>>()});
        let (status, body) = post(star_route, &fixed).await;
        assert_eq!((status, &body), (StatusCode::OK, &json!({"batch_id": "s-2", "accepted": 5, "duplicates": 5, "replayed": false})));

        let orbit_route = "/v1/telemetry/orbit";
        let first = json!({"batch_id": "o-1", "frame": "J2000", "samples": (0..10).map(orbit).collect::<Vec<_>>()});
        assert_eq!(post(orbit_route, &first).await.0, StatusCode::OK);
        let mut samples: Vec<Value> = (8..12).map(orbit).collect();
        samples[0]["position_m"][2] = json!(0.125);
        let (status, body) = post(orbit_route, &json!({"batch_id": "o-2", "frame": "J2000", "samples": samples})).await;
        assert_eq!(status, StatusCode::CONFLICT, "{body}");
        assert_eq!(conflicts(&body), [(0, "position_m".into())]);
        assert_eq!(store.orbit_samples(hour.0, hour.1).await.unwrap().len(), 10);

        let point_route = "/v1/control-points";
        let first = json!({"batch_id": "p-1", "points": (0..8).map(control_point).collect::<Vec<_>>()});
        assert_eq!(post(point_route, &first).await.0, StatusCode::OK);
        let mut points: Vec<Value> = (6..10).map(control_point).collect();
        points[1]["lat_deg"] = json!(39.900001);
        points[2]["pair"] = json!("ss13");
        let (status, body) = post(point_route, &json!({"batch_id": "p-2", "points": points})).await;
        assert_eq!(status, StatusCode::CONFLICT, "{body}");
        assert_eq!(conflicts(&body), [(1, "lat_deg".into())]);
        assert_eq!(store.control_points(hour.0, hour.1).await.unwrap().len(), 8);
    })
    .await;
}

#[tokio::test]
async fn conflicting_samples_are_refused_whole_on_sqlite() {
    conflicting_samples_are_refused_whole(Backend::Sqlite).await;
}

#[tokio::test]
async fn conflicting_samples_are_refused_whole_on_postgres() {
    conflicting_samples_are_refused_whole(Backend::Postgres).await;
}

#[tokio::test]
async fn malformed_and_oversized_requests_get_contract_errors() {
    let mut config = Config::shipped();
    config.server.max_batch_samples = 10;
    config.server.max_body_bytes = 64 * 1024;
    with_app(Backend::Sqlite, config, async |app| {
        let response = app
            .client
            .post(app.url("/v1/telemetry/star-sensors"))
            .header("content-type", "application/json")
            .body("{\"batch_id\": \"x\", \"samples\": [")
            .send()
            .await
            .unwrap();
        assert_eq!(response.status(), StatusCode::BAD_REQUEST);
        assert_error_shape(&response.json().await.unwrap(), "malformed_json");

        let missing_field = json!({"samples": []});
        let (status, body) = send(app, reqwest::Method::POST, "/v1/telemetry/star-sensors", Some(&missing_field), None).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
        assert_error_shape(&body, "invalid_body");

        let too_many = json!({"batch_id": "big", "samples": (0..11).map(|k| sample("ss2", k)).collect::<Vec<_>>()});
        let (status, body) = send(app, reqwest::Method::POST, "/v1/telemetry/star-sensors", Some(&too_many), None).await;
        assert_eq!(status, StatusCode::PAYLOAD_TOO_LARGE);
        assert_error_shape(&body, "payload_too_large");

        let huge = "x".repeat(100 * 1024);
        let too_big = json!({"batch_id": huge, "samples": []});
        let (status, body) = send(app, reqwest::Method::POST, "/v1/telemetry/star-sensors", Some(&too_big), None).await;
        assert_eq!(status, StatusCode::PAYLOAD_TOO_LARGE, "{body}");
        assert_error_shape(&body, "payload_too_large");

        let (status, body) = send(app, reqwest::Method::GET, "/v1/nothing-here", None, None).await;
        assert_eq!(status, StatusCode::NOT_FOUND);
        assert_error_shape(&body, "not_found");

        let wgs84 = json!({"batch_id": "o", "frame": "ITRF93", "samples": [{"t": "2022-01-01T00:00:00Z", "position_m": [7e6, 0, 0], "velocity_mps": [0, 7.5e3, 0]}]});
        let (status, body) = send(app, reqwest::Method::POST, "/v1/telemetry/orbit", Some(&wgs84), None).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
        assert_error_shape(&body, "unknown_frame");

        // Valid JSON of the wrong shape is a 422, whatever the length of a 3-vector.
        for velocity in [json!([0, 7.5e3, 0, 1]), json!([0, 7.5e3]), json!("fast")] {
            let orbit = json!({"batch_id": "o", "frame": "J2000", "samples": [{"t": "2022-01-01T00:00:00Z", "position_m": [7e6, 0, 0], "velocity_mps": velocity}]});
            let (status, body) = send(app, reqwest::Method::POST, "/v1/telemetry/orbit", Some(&orbit), None).await;
            assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{velocity}: {body}");
            assert_error_shape(&body, "invalid_body");
        }

        let bad_items = json!({"items": [{"pair": "ss99", "t": "2022-01-01T00:00:00Z"}, {"pair": "ss12", "t": "now", "arg_lat_deg": 400.0}]});
        let (status, body) = send(app, reqwest::Method::POST, "/v1/attitude/compensate", Some(&bad_items), None).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
        assert_error_shape(&body, "invalid_items");
        let fields: Vec<(u64, &str)> = body["error"]["details"]
            .as_array()
            .unwrap()
            .iter()
            .map(|d| (d["index"].as_u64().unwrap(), d["field"].as_str().unwrap()))
            .collect();
        assert_eq!(fields, [(0, "pair"), (1, "t"), (1, "arg_lat_deg")]);

        let (status, body) = send(app, reqwest::Method::GET, "/v1/models?pair=ss4", None, None).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
        assert_error_shape(&body, "unknown_name");
    })
    .await;
}

/// Request time limits from 1 ms (the answer is always a 503) up to past a batch's ingest
/// time, so some requests are cut off inside the store's transaction.
const TIGHT_LIMITS_S: [f64; 7] = [0.001, 0.005, 0.01, 0.02, 0.04, 0.08, 0.16];

/// A request over `request_timeout_s` is answered 503 and leaves its batch whole or absent:
/// each batch sent again to a service without the tight limit is either a replay of all of it
/// or stored in full, never topped up.
async fn request_time_limit_answers_503_and_leaves_no_half_batch(backend: Backend) {
    let first: alfe::domain::Instant = "2022-01-01T00:00:00Z".parse().unwrap();
    let batch = |k: usize| {
        let samples: Vec<Value> = (0..10_000)
            .map(|n| {
                let mut s = sample(["ss1", "ss2", "ss3"][n % 3], 0);
                let t = first.plus_seconds(k as f64 * 3600.0 + (n / 3) as f64 * 0.25);
                s["t"] = json!(t.to_string());
                s
            })
            .collect();
        json!({"batch_id": format!("slow-{k}"), "samples": samples})
    };
    let database = Database::fresh(backend).await;
    let mut answered = Vec::new();
    for (k, limit_s) in TIGHT_LIMITS_S.into_iter().enumerate() {
        let mut tight = Config::shipped();
        tight.server.request_timeout_s = limit_s;
        let app = TestApp::spawn(tight, &database).await;
        let response = app
            .client
            .post(app.url("/v1/telemetry/star-sensors"))
            .json(&batch(k))
            .send()
            .await
            .unwrap();
        let status = response.status();
        let has_retry_after = response.headers().contains_key("retry-after");
        let body: Value = response.json().await.unwrap();
        if status == StatusCode::SERVICE_UNAVAILABLE {
            assert!(has_retry_after);
            assert_error_shape(&body, "unavailable");
            let message = body["error"]["message"].as_str().unwrap();
            assert!(
                message.contains(&format!("longer than {limit_s} s")),
                "{body}"
            );
        } else {
            assert_eq!(status, StatusCode::OK, "{limit_s} s: {body}");
        }
        answered.push(status);
        app.stop().await;
    }
    assert_eq!(
        answered[0],
        StatusCode::SERVICE_UNAVAILABLE,
        "1 ms is always too short"
    );

    let app = TestApp::spawn(Config::shipped(), &database).await;
    let mut outcomes = Vec::new();
    for (k, status) in answered.iter().enumerate() {
        let (resent, answer) = send(
            &app,
            reqwest::Method::POST,
            "/v1/telemetry/star-sensors",
            Some(&batch(k)),
            None,
        )
        .await;
        assert_eq!(resent, StatusCode::OK, "{answer}");
        let replayed = answer["replayed"].as_bool().unwrap();
        let expected = if replayed {
            json!({"batch_id": format!("slow-{k}"), "accepted": 0, "duplicates": 0, "replayed": true})
        } else {
            json!({"batch_id": format!("slow-{k}"), "accepted": 10_000, "duplicates": 0, "replayed": false})
        };
        assert_eq!(
            answer, expected,
            "after {status} within {} s",
            TIGHT_LIMITS_S[k]
        );
        if *status == StatusCode::OK {
            assert!(replayed, "a batch acknowledged with 200 is stored");
        }
        let state = if replayed { "stored whole" } else { "absent" };
        outcomes.push(format!(
            "{} s: {} then {state}",
            TIGHT_LIMITS_S[k],
            status.as_u16()
        ));
    }
    eprintln!("{backend:?}: {}", outcomes.join("; "));
    app.stop().await;
    database.drop_it().await;
}

#[tokio::test]
async fn request_time_limit_answers_503_and_leaves_no_half_batch_on_sqlite() {
    request_time_limit_answers_503_and_leaves_no_half_batch(Backend::Sqlite).await;
}

#[tokio::test]
async fn request_time_limit_answers_503_and_leaves_no_half_batch_on_postgres() {
    request_time_limit_answers_503_and_leaves_no_half_batch(Backend::Postgres).await;
}

#[tokio::test]
async fn tokens_guard_admin_and_optionally_read_routes() {
    let mut config = Config::shipped();
    config.auth.admin_token = ADMIN_TOKEN.into();
    config.auth.read_token = "reader".into();
    config.jobs.worker = false; // jobs stay queued, so idempotency is observable
    with_app(Backend::Sqlite, config, async |app| {
        let request = json!({"start": "2022-01-01T00:00:00Z", "end": "2022-01-02T00:00:00Z"});
        for token in [None, Some("wrong")] {
            let (status, body) = send(
                app,
                reqwest::Method::POST,
                "/v1/admin/recalibrations",
                Some(&request),
                token,
            )
            .await;
            assert_eq!(status, StatusCode::UNAUTHORIZED, "{token:?}");
            assert_error_shape(&body, "unauthorized");
        }
        // A known token whose scope is too small is 403, not 401.
        let (status, body) = send(
            app,
            reqwest::Method::POST,
            "/v1/admin/recalibrations",
            Some(&request),
            Some("reader"),
        )
        .await;
        assert_eq!(status, StatusCode::FORBIDDEN, "{body}");
        assert_error_shape(&body, "forbidden");
        let (status, job) = send(
            app,
            reqwest::Method::POST,
            "/v1/admin/recalibrations",
            Some(&request),
            Some(ADMIN_TOKEN),
        )
        .await;
        assert_eq!(status, StatusCode::ACCEPTED, "{job}");
        assert_eq!(job["status"], "queued", "{job}");
        // The identical pending request is the same job; a different one is new.
        let admin = Some(ADMIN_TOKEN);
        let path = "/v1/admin/recalibrations";
        let (_, again) = send(app, reqwest::Method::POST, path, Some(&request), admin).await;
        assert_eq!(again["job_id"], job["job_id"]);
        let other =
            json!({"start": "2022-01-01T00:00:00Z", "end": "2022-01-02T00:00:00Z", "segments": 10});
        let (_, different) = send(app, reqwest::Method::POST, path, Some(&other), admin).await;
        assert_ne!(different["job_id"], job["job_id"]);

        for token in [None, Some("wrong")] {
            let (status, _) = send(app, reqwest::Method::GET, "/v1/models", None, token).await;
            assert_eq!(status, StatusCode::UNAUTHORIZED);
        }
        for token in ["reader", ADMIN_TOKEN] {
            let (status, body) =
                send(app, reqwest::Method::GET, "/v1/models", None, Some(token)).await;
            assert_eq!(status, StatusCode::OK);
            assert_eq!(body, json!([]));
        }
        // The scheme is case-insensitive (RFC 9110 §11.1).
        let lowercase = app
            .client
            .get(app.url("/v1/models"))
            .header("authorization", "bearer reader")
            .send()
            .await
            .unwrap();
        assert_eq!(lowercase.status(), StatusCode::OK);
        // Operations routes stay open.
        let (status, _) = send(app, reqwest::Method::GET, "/healthz", None, None).await;
        assert_eq!(status, StatusCode::OK);
    })
    .await;
}

#[tokio::test]
async fn a_recalibration_without_data_fails_with_a_reason() {
    with_app(Backend::Sqlite, Config::shipped(), async |app| {
        let request = json!({"start": "2022-03-01T00:00:00Z", "end": "2022-03-02T00:00:00Z"});
        let (_, job) = send(
            app,
            reqwest::Method::POST,
            "/v1/admin/recalibrations",
            Some(&request),
            Some(ADMIN_TOKEN),
        )
        .await;
        let id = job["job_id"].as_str().unwrap().to_owned();
        for _ in 0..100 {
            let (_, job) = send(
                app,
                reqwest::Method::GET,
                &format!("/v1/admin/recalibrations/{id}"),
                None,
                Some(ADMIN_TOKEN),
            )
            .await;
            if job["status"] == "failed" {
                assert!(
                    job["error"]
                        .as_str()
                        .unwrap()
                        .contains("star-sensor samples"),
                    "{job}"
                );
                return;
            }
            tokio::time::sleep(std::time::Duration::from_millis(100)).await;
        }
        panic!("the job did not fail");
    })
    .await;
}

#[tokio::test]
async fn operations_routes_and_openapi_cover_every_route() {
    with_app(Backend::Sqlite, Config::shipped(), async |app| {
        let (status, body) = send(app, reqwest::Method::GET, "/readyz", None, None).await;
        assert_eq!(
            (status, body["status"].as_str()),
            (StatusCode::OK, Some("ready"))
        );
        let response = app.client.get(app.url("/healthz")).send().await.unwrap();
        assert!(response.headers().contains_key("x-request-id"));

        let metrics = app
            .client
            .get(app.url("/metrics"))
            .send()
            .await
            .unwrap()
            .text()
            .await
            .unwrap();
        assert!(metrics.contains("alfe_http_requests_total"), "{metrics}");
        assert!(
            metrics.contains("alfe_http_request_duration_seconds"),
            "{metrics}"
        );

        let (status, openapi) = send(app, reqwest::Method::GET, "/openapi.json", None, None).await;
        assert_eq!(status, StatusCode::OK);
        assert!(openapi["openapi"].as_str().unwrap().starts_with("3."));
        assert_eq!(
            openapi["components"]["securitySchemes"]["bearer"]["scheme"],
            "bearer"
        );
        let paths = openapi["paths"].as_object().unwrap();
        for (path, method) in [
            ("/healthz", "get"),
            ("/readyz", "get"),
            ("/metrics", "get"),
            ("/v1/telemetry/star-sensors", "post"),
            ("/v1/telemetry/orbit", "post"),
            ("/v1/admin/recalibrations", "post"),
            ("/v1/admin/recalibrations", "get"),
            ("/v1/admin/recalibrations/{job_id}", "get"),
            ("/v1/models", "get"),
            ("/v1/models/{id}", "get"),
            ("/v1/installations", "get"),
            ("/v1/attitude/compensate", "post"),
            ("/v1/geolocate", "post"),
            ("/v1/accuracy", "post"),
            ("/v1/admin/eop", "post"),
            ("/v1/control-points", "post"),
            ("/v1/control-points/summary", "get"),
        ] {
            assert!(
                paths.get(path).and_then(|p| p.get(method)).is_some(),
                "{method} {path} missing from /openapi.json"
            );
        }
    })
    .await;
}

#[tokio::test]
async fn eop_files_load_through_the_admin_route() {
    with_app(Backend::Sqlite, Config::shipped(), async |app| {
        let finals = include_str!("../fixtures/finals2000A_2021_2023.txt");
        let post = |body: &'static str, token: Option<&'static str>| {
            let mut request = app
                .client
                .post(app.url("/v1/admin/eop"))
                .header("content-type", "text/plain")
                .body(body);
            if let Some(token) = token {
                request = request.bearer_auth(token);
            }
            request.send()
        };
        assert_eq!(
            post(finals, None).await.unwrap().status(),
            StatusCode::UNAUTHORIZED
        );
        let response = post(finals, Some(ADMIN_TOKEN)).await.unwrap();
        assert_eq!(response.status(), StatusCode::OK);
        let body: Value = response.json().await.unwrap();
        assert_eq!(
            (body["first_mjd"].as_f64(), body["last_mjd"].as_f64()),
            (Some(59_213.0), Some(60_311.0)),
            "{body}"
        );
        assert!(body["rows"].as_u64().unwrap() > 1000, "{body}");
        let table = app.state.eop_table().expect("the table is in memory");
        assert!(
            table
                .interpolate("2022-06-01T12:00:00Z".parse().unwrap())
                .is_some()
        );

        let response = post("this is not a finals2000A file\n", Some(ADMIN_TOKEN))
            .await
            .unwrap();
        assert_eq!(response.status(), StatusCode::UNPROCESSABLE_ENTITY);
        assert_error_shape(&response.json().await.unwrap(), "invalid_input");
    })
    .await;
}

/// The scope CONTRACT gives a route: `/v1/admin/*` admin, `POST` of star samples, orbit
/// samples and control points ingest, every other `/v1` route read.
fn contract_scope(method: &str, path: &str) -> usize {
    let ingest = [
        "/v1/telemetry/star-sensors",
        "/v1/telemetry/orbit",
        "/v1/control-points",
    ];
    if path.starts_with("/v1/admin/") {
        2
    } else if method == "post" && ingest.contains(&path) {
        1
    } else {
        0
    }
}

/// Every route of `/openapi.json` under `/v1`, with every kind of caller: a route added
/// without its scope fails here. Allowed means anything but 401 and 403 (an empty body may
/// well be a 4xx of its own).
async fn every_route_has_its_scope(backend: Backend) {
    const HASHED: &str = "line-a-secret";
    let mut config = Config::shipped();
    config.auth.admin_token = ADMIN_TOKEN.into();
    config.auth.ingest_token = "ingester".into();
    config.auth.read_token = "reader".into();
    config.auth.tokens = vec![alfe::config::NamedToken {
        name: "line-a".into(),
        scope: alfe::config::Scope::Read,
        sha256: alfe::http::auth::token_sha256(HASHED),
    }];
    config.jobs.worker = false;
    with_app(backend, config, async |app| {
        let (status, spec) = send(app, reqwest::Method::GET, "/openapi.json", None, None).await;
        assert_eq!(status, StatusCode::OK);
        let callers = [
            (Some("reader"), 0),
            (Some(HASHED), 0),
            (Some("ingester"), 1),
            (Some(ADMIN_TOKEN), 2),
        ];
        let mut checked = 0;
        for (path, operations) in spec["paths"].as_object().unwrap() {
            if !path.starts_with("/v1/") {
                continue;
            }
            let concrete = path
                .split('/')
                .map(|part| if part.starts_with('{') { "1" } else { part })
                .collect::<Vec<_>>()
                .join("/");
            for (method, operation) in operations.as_object().unwrap() {
                let needed = contract_scope(method, path);
                assert_eq!(
                    operation["responses"].get("403").is_some(),
                    needed > 0,
                    "{method} {path}: 403 documented where a scope above read is needed"
                );
                let verb: reqwest::Method = method.to_uppercase().parse().unwrap();
                let body = (verb == reqwest::Method::POST).then(|| json!({}));
                let (status, answer) =
                    send(app, verb.clone(), &concrete, body.as_ref(), None).await;
                assert_eq!(
                    status,
                    StatusCode::UNAUTHORIZED,
                    "{method} {path}: {answer}"
                );
                for (token, scope) in callers {
                    let (status, answer) =
                        send(app, verb.clone(), &concrete, body.as_ref(), token).await;
                    if scope >= needed {
                        assert!(
                            status != StatusCode::UNAUTHORIZED && status != StatusCode::FORBIDDEN,
                            "{method} {path} with scope {scope}: {status} {answer}"
                        );
                    } else {
                        assert_eq!(
                            status,
                            StatusCode::FORBIDDEN,
                            "{method} {path} with scope {scope}: {answer}"
                        );
                        assert_error_shape(&answer, "forbidden");
                    }
                }
                checked += 1;
            }
        }
        println!("{backend:?}: {checked} operations checked against 5 callers");
        // 22 `/v1` operations when this was written: the walk saw the real spec.
        assert!(checked >= 20, "{checked} operations");
    })
    .await;
}

#[tokio::test]
async fn every_route_has_its_scope_on_sqlite() {
    every_route_has_its_scope(Backend::Sqlite).await;
}

#[tokio::test]
async fn every_route_has_its_scope_on_postgres() {
    every_route_has_its_scope(Backend::Postgres).await;
}
