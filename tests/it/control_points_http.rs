//! `POST /v1/control-points` and `GET /v1/control-points/summary` over real HTTP, on both
//! backends: all-or-nothing batches with every bad point named, replays, conflicts,
//! duplicates and the per-day summary.

use reqwest::StatusCode;
use serde_json::{Value, json};

use crate::common::{Backend, Database, TestApp, get_json, post_json};
use alfe::config::Config;

fn point(image: &str, k: usize, pair: &str) -> Value {
    json!({
        "image_id": image,
        "pair": pair,
        "t": format!("2022-01-03T10:00:{:02}.5Z", k),
        "sample": 100.0 + k as f64,
        "lat_deg": 39.9,
        "lon_deg": 116.4,
        "height_m": 45.0,
        "sigma_m": 5.0
    })
}

async fn with_app(backend: Backend, check: impl AsyncFnOnce(&TestApp)) {
    let database = Database::fresh(backend).await;
    let app = TestApp::spawn(Config::shipped(), &database).await;
    check(&app).await;
    app.stop().await;
    database.drop_it().await;
}

async fn ingest_summary_replay_and_conflict(backend: Backend) {
    with_app(backend, async |app| {
        // A batch with several bad points: each bad field named, nothing stored.
        let mut points: Vec<Value> = (0..10).map(|k| point("img-1", k, "ss23")).collect();
        points[1]["lat_deg"] = json!(91.0);
        points[2]["sigma_m"] = json!(0.0);
        points[3]["pair"] = json!("ss99");
        points[4]["height_m"] = json!("high");
        points[5]["sample"] = Value::Null;
        points[6]["t"] = json!("2022-01-03T25:00:00Z");
        points[7].as_object_mut().unwrap().remove("lon_deg");
        points[8]["image_id"] = json!("");
        points[9]["lat_deg"] = json!(-90.5);
        points[9]["pair"] = json!(12);
        let bad = json!({"batch_id": "gcp-1", "points": points});
        let (status, body) = post_json(app, "/v1/control-points", &bad, None).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
        assert_eq!(body["error"]["code"], "invalid_samples", "{body}");
        let details: Vec<(u64, &str)> = body["error"]["details"]
            .as_array()
            .unwrap()
            .iter()
            .map(|d| {
                assert!(d["reason"].as_str().is_some_and(|r| !r.is_empty()), "{d}");
                (d["index"].as_u64().unwrap(), d["field"].as_str().unwrap())
            })
            .collect();
        assert_eq!(
            details,
            [
                (1, "lat_deg"),
                (2, "sigma_m"),
                (3, "pair"),
                (4, "height_m"),
                (5, "sample"),
                (6, "t"),
                (7, "lon_deg"),
                (8, "image_id"),
                (9, "pair"),
                (9, "lat_deg"),
            ]
        );
        let reason = |i: usize| {
            body["error"]["details"][i]["reason"]
                .as_str()
                .unwrap()
                .to_owned()
        };
        assert!(reason(0).contains("91"), "{}", reason(0));
        assert!(reason(2).contains("ss99"), "{}", reason(2));
        assert_eq!(reason(6), "missing");
        let (status, summary) = get_json(app, "/v1/control-points/summary", None).await;
        assert_eq!(status, StatusCode::OK);
        assert_eq!(summary, json!([]), "a refused batch stores nothing");

        // The good batch under the same id is new: every point stored; sigma_m defaults.
        let mut points: Vec<Value> = (0..6).map(|k| point("img-1", k, "ss23")).collect();
        points.push(point("img-2", 0, "ss12"));
        points[0].as_object_mut().unwrap().remove("sigma_m");
        points[1]["sigma_m"] = Value::Null;
        points.push(point("img-2", 40, "ss12"));
        points[7]["t"] = json!("2022-01-04T00:00:00Z");
        let good = json!({"batch_id": "gcp-1", "points": points});
        let (status, body) = post_json(app, "/v1/control-points", &good, None).await;
        assert_eq!(status, StatusCode::OK, "{body}");
        assert_eq!(
            body,
            json!({"batch_id": "gcp-1", "accepted": 8, "duplicates": 0, "replayed": false})
        );
        let stored = app
            .state
            .store()
            .control_points(
                "2022-01-03T00:00:00Z".parse().unwrap(),
                "2022-01-05T00:00:00Z".parse().unwrap(),
            )
            .await
            .unwrap();
        assert_eq!(stored.len(), 8);
        let sigmas: Vec<f64> = stored.iter().map(|p| p.sigma_m).collect();
        assert_eq!(sigmas, [10.0, 5.0, 10.0, 5.0, 5.0, 5.0, 5.0, 5.0]);

        let (status, summary) = get_json(app, "/v1/control-points/summary", None).await;
        assert_eq!(status, StatusCode::OK);
        assert_eq!(
            summary,
            json!([
                {"day": "2022-01-03", "pair": "ss12", "points": 1, "images": 1},
                {"day": "2022-01-03", "pair": "ss23", "points": 6, "images": 1},
                {"day": "2022-01-04", "pair": "ss12", "points": 1, "images": 1},
            ])
        );
        let (status, summary) = get_json(
            app,
            "/v1/control-points/summary?start=2022-01-03T10:00:02.5Z&end=2022-01-04T00:00:00Z",
            None,
        )
        .await;
        assert_eq!(status, StatusCode::OK);
        assert_eq!(
            summary,
            json!([{"day": "2022-01-03", "pair": "ss23", "points": 4, "images": 1}])
        );
        let (status, body) =
            get_json(app, "/v1/control-points/summary?start=yesterday", None).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
        assert_eq!(body["error"]["details"][0]["field"], "start", "{body}");

        // A replay stores nothing; the same id with other content is a 409 naming it.
        let (status, body) = post_json(app, "/v1/control-points", &good, None).await;
        assert_eq!(status, StatusCode::OK);
        assert_eq!(
            body,
            json!({"batch_id": "gcp-1", "accepted": 0, "duplicates": 0, "replayed": true})
        );
        let mut other = good.clone();
        other["points"][3]["lat_deg"] = json!(40.0);
        let (status, body) = post_json(app, "/v1/control-points", &other, None).await;
        assert_eq!(status, StatusCode::CONFLICT, "{body}");
        assert_eq!(body["error"]["code"], "batch_conflict", "{body}");
        assert_eq!(body["error"]["details"][0]["batch_id"], "gcp-1", "{body}");

        // Points already stored under another id, or repeated in the batch, are duplicates.
        let overlap = json!({"batch_id": "gcp-2", "points": [
            point("img-1", 5, "ss23"),
            point("img-1", 6, "ss23"),
            point("img-1", 6, "ss23"),
            point("img-3", 5, "ss23"),
        ]});
        let (status, body) = post_json(app, "/v1/control-points", &overlap, None).await;
        assert_eq!(status, StatusCode::OK, "{body}");
        assert_eq!(
            body,
            json!({"batch_id": "gcp-2", "accepted": 2, "duplicates": 2, "replayed": false})
        );
        let (_, summary) = get_json(
            app,
            "/v1/control-points/summary?end=2022-01-04T00:00:00Z",
            None,
        )
        .await;
        assert_eq!(
            summary,
            json!([
                {"day": "2022-01-03", "pair": "ss12", "points": 1, "images": 1},
                {"day": "2022-01-03", "pair": "ss23", "points": 8, "images": 2},
            ])
        );
    })
    .await;
}

#[tokio::test]
async fn control_points_ingest_and_summary_on_sqlite() {
    ingest_summary_replay_and_conflict(Backend::Sqlite).await;
}

#[tokio::test]
async fn control_points_ingest_and_summary_on_postgres() {
    ingest_summary_replay_and_conflict(Backend::Postgres).await;
}

#[tokio::test]
async fn control_point_batches_are_bounded_like_telemetry() {
    let database = Database::fresh(Backend::Sqlite).await;
    let mut config = Config::shipped();
    config.server.max_batch_samples = 3;
    let app = TestApp::spawn(config, &database).await;
    let big = json!({"batch_id": "big", "points": (0..4).map(|k| point("i", k, "ss13")).collect::<Vec<_>>()});
    let (status, body) = post_json(&app, "/v1/control-points", &big, None).await;
    assert_eq!(status, StatusCode::PAYLOAD_TOO_LARGE, "{body}");
    assert_eq!(body["error"]["code"], "payload_too_large", "{body}");
    let empty = json!({"batch_id": "e", "points": []});
    let (status, body) = post_json(&app, "/v1/control-points", &empty, None).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
    assert_eq!(body["error"]["code"], "empty_batch", "{body}");
    let no_id = json!({"batch_id": "", "points": [point("i", 0, "ss13")]});
    let (status, body) = post_json(&app, "/v1/control-points", &no_id, None).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
    assert_eq!(body["error"]["code"], "invalid_batch_id", "{body}");
    let (_, summary) = get_json(&app, "/v1/control-points/summary", None).await;
    assert_eq!(summary, json!([]));

    // The OpenAPI description states what a point needs and what sigma_m defaults to.
    let (status, openapi) = get_json(&app, "/openapi.json", None).await;
    assert_eq!(status, StatusCode::OK);
    let schema = &openapi["components"]["schemas"]["ControlPointDto"];
    let mut required: Vec<&str> = schema["required"]
        .as_array()
        .unwrap_or_else(|| panic!("{schema}"))
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    required.sort_unstable();
    assert_eq!(
        required,
        [
            "height_m", "image_id", "lat_deg", "lon_deg", "pair", "sample", "t"
        ]
    );
    assert_eq!(schema["properties"]["lat_deg"]["maximum"], 90, "{schema}");
    let post = &openapi["paths"]["/v1/control-points"]["post"]["responses"];
    for status in ["200", "409", "413", "422"] {
        assert!(post.get(status).is_some(), "{status} missing: {post}");
    }
    let summary = &openapi["paths"]["/v1/control-points/summary"]["get"];
    assert_eq!(summary["parameters"][0]["name"], "start", "{summary}");
    app.stop().await;
    database.drop_it().await;
}
