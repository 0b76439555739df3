//! `GET /v1/attitude` (JSON, CSV, CCSDS AEM) and OEM ingest on `POST /v1/telemetry/orbit`,
//! over real HTTP on SQLite, against a stored calibration and telemetry made up here.

use nalgebra::{UnitQuaternion, Vector3};
use reqwest::StatusCode;
use serde_json::{Value, json};

use crate::common::{Backend, Database, TestApp, fourier_model, post_json};
use alfe::ccsds::{Aem, Header, OEM_MEDIA_TYPE, Oem, OemSegment, OrbitFrame};
use alfe::config::Config;
use alfe::domain::calibration::ModelFamily;
use alfe::domain::lifecycle::VersionStatus;
use alfe::domain::{Instant, OrbitSample, Pair, PerSensor, Sensor};
use alfe::storage::{NewCalibration, NewInstallation, NewModel};
use alfe::wire::{StarBatchDto, StarSampleDto};

/// The first telemetry epoch; star samples run for [`STAR_S`] seconds at 1 Hz.
fn t0() -> Instant {
    "2022-01-02T03:00:00Z".parse().unwrap()
}
const STAR_S: usize = 120;

fn q_body_from_sensor(sensor: Sensor) -> UnitQuaternion<f64> {
    // Boresights 30° apart, so every pair has a well-conditioned geometry.
    match sensor {
        Sensor::Ss1 => UnitQuaternion::from_euler_angles(0.5, 0.0, 0.0),
        Sensor::Ss2 => UnitQuaternion::from_euler_angles(-0.5, 0.0, 0.0),
        Sensor::Ss3 => UnitQuaternion::from_euler_angles(0.0, 0.5, 0.0),
    }
}

/// A slowly turning body attitude.
fn q_j2000_from_body(t: Instant) -> UnitQuaternion<f64> {
    let s = t.seconds_since(t0());
    UnitQuaternion::from_euler_angles(0.3 + 1e-3 * s, -1.1, 2.4 - 5e-4 * s)
}

/// A circular orbit at 98.2° inclination, every 10 s from `t0 − 300 s` for `count` samples.
fn orbit(count: usize, offset_s: f64) -> Vec<OrbitSample> {
    let (r, mu, i) = (7.078e6_f64, 3.986_004_418e14_f64, 98.2_f64.to_radians());
    let n = (mu / r.powi(3)).sqrt();
    (0..count)
        .map(|k| {
            let t = t0().plus_seconds(offset_s - 300.0 + 10.0 * k as f64);
            let u = n * t.seconds_since(t0()) + 0.4;
            let (x, y) = (Vector3::x(), Vector3::new(0.0, i.cos(), i.sin()));
            OrbitSample {
                t,
                position_m: r * (u.cos() * x + u.sin() * y),
                velocity_mps: r * n * (-u.sin() * x + u.cos() * y),
            }
        })
        .collect()
}

fn oem_of(states: Vec<OrbitSample>, frame: OrbitFrame) -> String {
    Oem {
        header: Header {
            creation_date: t0(),
            originator: "TEST".into(),
            message_id: None,
            comments: vec![],
        },
        segments: vec![OemSegment {
            object_name: "GF-5B".into(),
            object_id: "UNKNOWN".into(),
            frame,
            comments: vec!["a test orbit".into()],
            states,
        }],
    }
    .to_kvn()
}

async fn post_oem(app: &TestApp, query: &str, body: String) -> (StatusCode, Value) {
    let response = app
        .client
        .post(app.url(&format!("/v1/telemetry/orbit{query}")))
        .header("content-type", OEM_MEDIA_TYPE)
        .body(body)
        .send()
        .await
        .unwrap();
    let status = response.status();
    (status, response.json().await.unwrap_or(Value::Null))
}

/// A calibration of a day before the telemetry, with models of a few arcsec.
fn calibration() -> NewCalibration {
    let epoch = t0().plus_seconds(-86_400.0);
    let (window_start, window_end) = (epoch.plus_seconds(-43_200.0), epoch.plus_seconds(43_200.0));
    NewCalibration {
        installation: NewInstallation {
            epoch,
            window_start,
            window_end,
            q_body_from_sensor: PerSensor {
                ss1: q_body_from_sensor(Sensor::Ss1),
                ss2: q_body_from_sensor(Sensor::Ss2),
                ss3: q_body_from_sensor(Sensor::Ss3),
            },
            correction_arcsec: PerSensor {
                ss1: 0.0,
                ss2: 0.0,
                ss3: 0.0,
            },
        },
        models: Pair::NON_REFERENCE
            .into_iter()
            .enumerate()
            .map(|(i, pair)| {
                let model = fourier_model(3.0 + i as f64);
                NewModel {
                    pair,
                    epoch,
                    window_start,
                    window_end,
                    segments: 4,
                    harmonics: 2,
                    family: ModelFamily::PiecewiseFourier,
                    residual_arcsec: *model.fit_residuals(),
                    fourier_residual_arcsec: *model.fit_residuals(),
                    fourier: model.clone(),
                    model,
                }
            })
            .collect(),
        absolute: None,
        absolute_skipped: None,
        status: VersionStatus::Active,
        checks: Vec::new(),
    }
}

/// A service with the calibration, 120 s of star telemetry and the orbit (ingested as an OEM).
async fn with_data(check: impl AsyncFnOnce(&TestApp)) {
    let database = Database::fresh(Backend::Sqlite).await;
    let app = TestApp::spawn(Config::shipped(), &database).await;
    crate::common::save_calibration(&database, &calibration()).await;
    // The catalog's own refresh loop may be mid-way through a load begun before the save
    // and overwrite a fresher snapshot with it (until its next tick): let it settle.
    tokio::time::sleep(std::time::Duration::from_millis(700)).await;
    for _ in 0..50 {
        app.state
            .catalog()
            .refresh(app.state.store())
            .await
            .unwrap();
        if app.state.catalog().snapshot().model_count == 2 {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    }
    let samples: Vec<StarSampleDto> = (0..=STAR_S)
        .flat_map(|k| {
            let t = t0().plus_seconds(k as f64);
            Sensor::ALL.map(move |sensor| {
                StarSampleDto::from(&alfe::domain::StarSample {
                    sensor,
                    t,
                    q_j2000_from_sensor: q_j2000_from_body(t) * q_body_from_sensor(sensor),
                    valid: true,
                })
            })
        })
        .collect();
    let batch = serde_json::to_value(StarBatchDto {
        batch_id: "export-star".into(),
        samples,
    })
    .unwrap();
    let (status, body) = post_json(&app, "/v1/telemetry/star-sensors", &batch, None).await;
    assert_eq!(status, StatusCode::OK, "{body}");
    let (status, body) = post_oem(
        &app,
        "?batch_id=export-orbit",
        oem_of(orbit(80, 0.0), OrbitFrame::J2000),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{body}");
    assert_eq!(body["accepted"], 80, "{body}");
    check(&app).await;
    app.stop().await;
    database.drop_it().await;
}

async fn get(app: &TestApp, path: &str, accept: Option<&str>) -> (StatusCode, String, String) {
    let mut request = app.client.get(app.url(path));
    if let Some(accept) = accept {
        request = request.header("accept", accept);
    }
    let response = request.send().await.unwrap();
    let status = response.status();
    let content_type = response
        .headers()
        .get("content-type")
        .map(|v| v.to_str().unwrap().to_owned())
        .unwrap_or_default();
    (status, content_type, response.text().await.unwrap())
}

fn assert_error(body: &str, code: &str) -> Value {
    let body: Value = serde_json::from_str(body).unwrap_or_else(|e| panic!("{e}: {body}"));
    assert_eq!(body["error"]["code"], code, "{body}");
    assert!(
        body["error"]["message"]
            .as_str()
            .is_some_and(|m| !m.is_empty()),
        "{body}"
    );
    body["error"]["details"].clone()
}

const WINDOW: &str = "pair=ss12&start=2022-01-02T03:00:10Z&end=2022-01-02T03:01:10Z&step_s=0.5";

/// The compensate answer for the same epochs as [`WINDOW`].
async fn compensated(app: &TestApp, pair: &str) -> Vec<Value> {
    let items: Vec<Value> = (0..121)
        .map(|k| json!({"pair": pair, "t": t0().plus_seconds(10.0 + 0.5 * k as f64).to_string()}))
        .collect();
    let (status, body) = post_json(
        app,
        "/v1/attitude/compensate",
        &json!({"items": items}),
        None,
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{body}");
    body["results"].as_array().unwrap().clone()
}

fn quaternion(v: &Value) -> UnitQuaternion<f64> {
    let c = |k: &str| v[k].as_f64().unwrap();
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(c("w"), c("x"), c("y"), c("z")))
}

#[tokio::test]
async fn json_export_equals_compensate_at_the_same_epochs() {
    with_data(async |app| {
        let expected = compensated(app, "ss12").await;
        for accept in [None, Some("application/json"), Some("*/*")] {
            let (status, content_type, body) =
                get(app, &format!("/v1/attitude?{WINDOW}"), accept).await;
            assert_eq!(status, StatusCode::OK, "{body}");
            assert_eq!(content_type, "application/json");
            let body: Value = serde_json::from_str(&body).unwrap();
            assert_eq!(body["results"].as_array().unwrap(), &expected);
        }
        // The model is really applied, and the reference pair passes through.
        assert!(expected[0]["lfe_arcsec"]["yaw"].as_f64().unwrap().abs() > 0.01);
        assert!(expected[0]["model_version"].is_string());
        let (status, _, body) = get(
            app,
            &format!("/v1/attitude?{}", WINDOW.replace("ss12", "ss23")),
            None,
        )
        .await;
        assert_eq!(status, StatusCode::OK, "{body}");
        let body: Value = serde_json::from_str(&body).unwrap();
        assert_eq!(
            body["results"].as_array().unwrap(),
            &compensated(app, "ss23").await
        );
    })
    .await;
}

#[tokio::test]
async fn csv_export_has_the_documented_columns_and_exact_values() {
    with_data(async |app| {
        let expected = compensated(app, "ss12").await;
        let (status, content_type, body) = get(app, &format!("/v1/attitude?{WINDOW}"), Some("text/csv")).await;
        assert_eq!(status, StatusCode::OK, "{body}");
        assert!(content_type.starts_with("text/csv"), "{content_type}");
        let mut lines = body.lines();
        assert_eq!(
            lines.next().unwrap(),
            "t,pair,w,x,y,z,w0,x0,y0,z0,yaw_arcsec,roll_arcsec,pitch_arcsec,arg_lat_deg,model_version,\
             wa,xa,ya,za,absolute_version"
        );
        let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
        assert_eq!(rows.len(), expected.len());
        for (row, e) in rows.iter().zip(&expected) {
            assert_eq!(row.len(), 20);
            // No absolute version here: its columns are empty.
            assert!(row[15..].iter().all(|v| v.is_empty()), "{row:?}");
            assert_eq!((row[0], row[1], row[14]), (e["t"].as_str().unwrap(), "ss12", e["model_version"].as_str().unwrap()));
            let numbers: Vec<f64> = row[2..14].iter().map(|v| v.parse().unwrap()).collect();
            let want: Vec<f64> = [
                &e["q_j2000_from_body"]["w"],
                &e["q_j2000_from_body"]["x"],
                &e["q_j2000_from_body"]["y"],
                &e["q_j2000_from_body"]["z"],
                &e["q_j2000_from_body_initial"]["w"],
                &e["q_j2000_from_body_initial"]["x"],
                &e["q_j2000_from_body_initial"]["y"],
                &e["q_j2000_from_body_initial"]["z"],
                &e["lfe_arcsec"]["yaw"],
                &e["lfe_arcsec"]["roll"],
                &e["lfe_arcsec"]["pitch"],
                &e["arg_lat_deg"],
            ]
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
            assert_eq!(numbers, want, "{row:?}");
        }
    })
    .await;
}

#[tokio::test]
async fn aem_export_parses_back_to_the_compensated_attitudes() {
    with_data(async |app| {
        let expected = compensated(app, "ss12").await;
        let (status, content_type, body) = get(
            app,
            &format!("/v1/attitude?{WINDOW}"),
            Some("application/ccsds-aem"),
        )
        .await;
        assert_eq!(status, StatusCode::OK, "{body}");
        assert_eq!(content_type, "application/ccsds-aem");
        assert!(body.starts_with("CCSDS_AEM_VERS       = 2.0\n"), "{body}");
        let aem = Aem::parse(&body).unwrap();
        assert_eq!(aem.segments.len(), 1);
        let segment = &aem.segments[0];
        assert_eq!(segment.object_name, app.state.config().satellite.name);
        assert_eq!(segment.attitudes.len(), expected.len());
        for ((t, q), e) in segment.attitudes.iter().zip(&expected) {
            assert_eq!(t.to_string(), e["t"].as_str().unwrap());
            let want = quaternion(&e["q_j2000_from_body"]);
            assert!(q.angle_to(&want) < 1e-13, "{t}: {q} vs {want}");
        }
        // The body attitude the telemetry was made from, up to the few-arcsec model correction.
        let (t, q) = segment.attitudes[0];
        assert!(q.angle_to(&q_j2000_from_body(t)).to_degrees() * 3600.0 < 30.0);
    })
    .await;
}

#[tokio::test]
async fn bad_requests_get_contract_errors() {
    with_data(async |app| {
        let (status, _, body) = get(
            app,
            "/v1/attitude?pair=ss12&start=2022-01-02T03:00:10Z",
            None,
        )
        .await;
        assert_eq!(status, StatusCode::BAD_REQUEST);
        assert_eq!(assert_error(&body, "bad_request"), json!(["end", "step_s"]));

        let path =
            "/v1/attitude?pair=ss99&start=2022-01-02T03:00:10Z&end=2022-01-02T03:00:00Z&step_s=0";
        let (status, _, body) = get(app, path, None).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
        let details = assert_error(&body, "invalid_parameters");
        let fields: Vec<&str> = details
            .as_array()
            .unwrap()
            .iter()
            .map(|d| d["field"].as_str().unwrap())
            .collect();
        assert_eq!(fields, ["pair", "step_s", "end"]);

        let path =
            "/v1/attitude?pair=ss12&start=2022-01-02T03:00:00Z&end=2022-01-03T03:00:00Z&step_s=0.5";
        let (status, _, body) = get(app, path, None).await;
        assert_eq!(status, StatusCode::PAYLOAD_TOO_LARGE);
        assert_error(&body, "payload_too_large");

        let (status, _, body) =
            get(app, &format!("/v1/attitude?{WINDOW}"), Some("image/png")).await;
        assert_eq!(status, StatusCode::NOT_ACCEPTABLE);
        assert_error(&body, "not_acceptable");

        // Telemetry ends at t0 + 120 s (and may not be bridged for more than 2 s).
        let path =
            "/v1/attitude?pair=ss12&start=2022-01-02T03:01:40Z&end=2022-01-02T03:02:20Z&step_s=5";
        let (status, _, body) = get(app, path, Some("text/csv")).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
        let details = assert_error(&body, "invalid_items");
        let missing: Vec<(u64, &str)> = details
            .as_array()
            .unwrap()
            .iter()
            .map(|d| (d["index"].as_u64().unwrap(), d["t"].as_str().unwrap()))
            .collect();
        assert_eq!(
            missing,
            [
                (5, "2022-01-02T03:02:05Z"),
                (6, "2022-01-02T03:02:10Z"),
                (7, "2022-01-02T03:02:15Z"),
                (8, "2022-01-02T03:02:20Z")
            ]
        );
        assert_eq!(details[0]["field"], "q_j2000_from_sensor");
    })
    .await;
}

#[tokio::test]
async fn oem_ingest_is_all_or_nothing_and_idempotent() {
    let database = Database::fresh(Backend::Sqlite).await;
    let app = TestApp::spawn(Config::shipped(), &database).await;
    let states = orbit(30, 0.0);
    let text = oem_of(states.clone(), OrbitFrame::J2000);

    // With a batch id: stored, then a replay.
    let (status, body) = post_oem(&app, "?batch_id=oem-1", text.clone()).await;
    assert_eq!(status, StatusCode::OK, "{body}");
    assert_eq!(
        body,
        json!({"batch_id": "oem-1", "accepted": 30, "duplicates": 0, "replayed": false})
    );
    let (status, body) = post_oem(&app, "?batch_id=oem-1", text.clone()).await;
    assert_eq!(
        (status, &body["replayed"], &body["accepted"]),
        (StatusCode::OK, &json!(true), &json!(0))
    );
    let stored = app
        .state
        .store()
        .orbit_samples(states[0].t, states[29].t)
        .await
        .unwrap();
    assert_eq!(stored.len(), 30);
    for (a, b) in stored.iter().zip(&states) {
        assert_eq!(a.t, b.t);
        assert!(
            (a.position_m - b.position_m).norm() < 1e-5,
            "{} vs {}",
            a.position_m,
            b.position_m
        );
        assert!((a.velocity_mps - b.velocity_mps).norm() < 1e-8);
    }

    // Without one: the content hash names the batch, so the same bytes replay.
    let later = oem_of(orbit(10, 1_000.0), OrbitFrame::J2000);
    let (status, first) = post_oem(&app, "", later.clone()).await;
    assert_eq!(
        (status, &first["accepted"]),
        (StatusCode::OK, &json!(10)),
        "{first}"
    );
    let id = first["batch_id"].as_str().unwrap();
    assert!(id.starts_with("oem-") && id.len() == 36, "{id}");
    let (_, again) = post_oem(&app, "", later).await;
    assert_eq!(
        (&again["batch_id"], &again["replayed"]),
        (&first["batch_id"], &json!(true))
    );

    // One state inside the Earth refuses the whole file, by index.
    let mut bad = orbit(5, 2_000.0);
    bad[3].position_m = Vector3::new(1_000.0, 0.0, 0.0);
    let (status, body) = post_oem(
        &app,
        "?batch_id=oem-bad",
        oem_of(bad.clone(), OrbitFrame::J2000),
    )
    .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
    assert_eq!(body["error"]["details"][0]["index"], 3, "{body}");
    let stored = app
        .state
        .store()
        .orbit_samples(bad[0].t, bad[4].t)
        .await
        .unwrap();
    assert!(stored.is_empty(), "{stored:?}");

    // Files this service cannot read say where and why.
    let (status, body) = post_oem(&app, "", text.replace("EME2000", "TEME")).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
    assert_eq!(body["error"]["code"], "invalid_oem");
    let line = text
        .lines()
        .position(|l| l.starts_with("REF_FRAME"))
        .unwrap()
        + 1;
    assert_eq!(body["error"]["details"]["line"], line);
    let (status, body) = post_oem(&app, "", text.replace("META_STOP", "")).await;
    assert_eq!(status, StatusCode::BAD_REQUEST, "{body}");
    assert_eq!(body["error"]["code"], "malformed_oem");

    // An Earth-fixed OEM is stored as the J2000 states of its WGS84 ones, converted with
    // the Earth orientation known then (no EOP loaded here: UT1 = UTC, no polar motion).
    let earth_fixed = orbit(5, 3_000.0);
    let (status, body) = post_oem(
        &app,
        "?batch_id=oem-itrf",
        oem_of(earth_fixed.clone(), OrbitFrame::Wgs84),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{body}");
    assert_eq!(
        (body["accepted"].as_u64(), body["eop"].as_str()),
        (Some(5), Some("none"))
    );
    let stored = app
        .state
        .store()
        .orbit_samples(earth_fixed[0].t, earth_fixed[4].t)
        .await
        .unwrap();
    assert_eq!(stored.len(), 5);
    for (s, w) in stored.iter().zip(&earth_fixed) {
        let (r, v) =
            alfe::domain::frames::state_j2000_from_wgs84(w.t, &w.position_m, &w.velocity_mps, None);
        assert!((s.position_m - r).norm() < 1e-3, "{s:?} vs {r}");
        assert!((s.velocity_mps - v).norm() < 1e-6);
        assert!(
            (s.position_m - w.position_m).norm() > 1e5,
            "converted, not copied"
        );
    }

    app.stop().await;
    database.drop_it().await;
}
