//! The `alfe` binary as operators run it: `--help` everywhere, `alfe demo`, and
//! `alfe ingest` / `alfe export` against a real service started here.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant as Clock};

use crate::common::{Backend, Database, TestApp, recalibrate, unique_name};
use alfe::ccsds::{Aem, Header, Oem, OemSegment, OrbitFrame};
use alfe::config::Config;
use alfe::domain::simulator::{Simulator, SimulatorConfig};
use alfe::domain::{Instant, Sensor};
use alfe::wire::OrbitBatchDto;

fn alfe(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_alfe"))
        .args(args)
        .env("NO_COLOR", "1")
        .env_remove("RUST_LOG")
        .env_remove("ALFE_URL")
        .env_remove("ALFE_TOKEN")
        .output()
        .expect("running alfe")
}

/// Run alfe off the async runtime (the service under test lives on it).
async fn alfe_async(args: Vec<String>) -> Output {
    tokio::task::spawn_blocking(move || {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        alfe(&args)
    })
    .await
    .unwrap()
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn temp_dir(prefix: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(unique_name(prefix));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn help_describes_every_command_and_its_key_flags() {
    let out = alfe(&["--help"]);
    assert!(out.status.success());
    let top = text(&out.stdout);
    for word in [
        "serve",
        "ingest",
        "export",
        "demo",
        "simulate",
        "calibrate",
        "migrate",
        "healthcheck",
        "Examples:",
        "ALFE_DATABASE_URL",
    ] {
        assert!(top.contains(word), "alfe --help lacks {word}:\n{top}");
    }
    for (command, flags) in [
        (&["serve"][..], &["--config"][..]),
        (&["migrate"], &["--config"]),
        (&["eop", "load"], &["--config", "FILE"]),
        (&["simulate"], &["--hours", "--out", "--seed", "--start"]),
        (&["calibrate"], &["--calibration-hours", "DIR"]),
        (
            &["ingest"],
            &[
                "--url",
                "--token",
                "--concurrency",
                "--retries",
                "replay",
                "OEM",
            ],
        ),
        (
            &["export"],
            &[
                "--pair", "--start", "--end", "--step", "--format", "--out", "aem", "csv", "json",
            ],
        ),
        (
            &["demo"],
            &["--hours", "--calibration-hours", "--data-dir", "--seed"],
        ),
        (&["healthcheck"], &["--url", "/healthz"]),
    ] {
        let mut args = command.to_vec();
        args.push("--help");
        let out = alfe(&args);
        assert!(out.status.success(), "alfe {args:?}");
        let help = text(&out.stdout);
        for flag in flags.iter().chain(&["Example"]) {
            assert!(
                help.contains(flag),
                "alfe {} --help lacks {flag}:\n{help}",
                command.join(" ")
            );
        }
    }
}

/// The numbers of a Markdown table row that starts with `prefix`.
fn row(report: &str, prefix: &str) -> Vec<f64> {
    let line = report
        .lines()
        .find(|l| l.starts_with(prefix))
        .unwrap_or_else(|| panic!("no row {prefix:?} in\n{report}"));
    line.trim_start_matches(prefix)
        .split('|')
        .filter_map(|c| c.trim().parse::<f64>().ok())
        .collect()
}

#[test]
fn demo_prints_tables_5_to_7_and_compensation_helps() {
    let started = Clock::now();
    let out = alfe(&["demo", "--hours", "27", "--check-points", "200"]);
    let elapsed = started.elapsed();
    let (stdout, stderr) = (text(&out.stdout), text(&out.stderr));
    assert!(out.status.success(), "{stdout}\n{stderr}");
    eprintln!("{stderr}{stdout}alfe demo --hours 27: {elapsed:.1?}");
    assert!(stdout.contains("## Table 5"), "{stdout}");
    assert!(stdout.contains("## Tables 6–7"), "{stdout}");
    for pair in ["ss12", "ss13"] {
        let raw = row(&stdout, &format!("| ss23–{pair} | raw |"));
        let installed = row(
            &stdout,
            &format!("| ss23–{pair} | installation-calibrated |"),
        );
        let compensated = row(&stdout, &format!("| ss23–{pair} | compensated |"));
        assert_eq!(raw.len(), 3);
        for k in 0..3 {
            assert!(
                compensated[k] < installed[k] && installed[k] < raw[k],
                "{pair} angle {k}: {raw:?} → {installed:?} → {compensated:?}"
            );
        }
        // n, initial m_x m_y m_xy, compensated m_x m_y m_xy
        let accuracy = row(&stdout, &format!("| {pair} | non-reference |"));
        assert_eq!(accuracy.len(), 7, "{accuracy:?}");
        assert_eq!(accuracy[0], 200.0);
        assert!(
            accuracy[6] < accuracy[3],
            "{pair}: m_xy {} → {}",
            accuracy[3],
            accuracy[6]
        );
    }
    let reference = row(&stdout, "| ss23 | reference |");
    assert_eq!(reference[1..4], reference[4..7], "ss23 is not compensated");
}

/// The count just before `word` in an ingest summary ("… 3 replays …").
fn count_before(summary: &str, word: &str) -> u64 {
    let words: Vec<&str> = summary.split_whitespace().collect();
    let at = words
        .iter()
        .position(|w| w.trim_matches(|c: char| !c.is_alphanumeric()) == word)
        .unwrap_or_else(|| panic!("no {word:?} in {summary:?}"));
    words[at - 1]
        .trim_matches(|c: char| !c.is_ascii_digit())
        .parse()
        .unwrap_or_else(|_| panic!("no count before {word:?} in {summary:?}"))
}

/// A 5-minute window of the hold-out where ss1 and ss2 are valid throughout.
fn export_window(simulator: &Simulator, start: Instant, hours: f64, from: Instant) -> Instant {
    let span = simulator.run(start, hours * 3600.0);
    let usable = alfe::checkpoints::usable_epochs(&span.truth, from);
    let good = |e: &&&alfe::domain::simulator::EpochTruth| {
        *e.valid.get(Sensor::Ss1) && *e.valid.get(Sensor::Ss2)
    };
    let mut run_start = None;
    let mut previous: Option<Instant> = None;
    for e in usable.iter().filter(|e| good(e)) {
        let contiguous = previous.is_some_and(|p| e.t.seconds_since(p) < 0.3);
        if !contiguous {
            run_start = Some(e.t);
        }
        previous = Some(e.t);
        if let Some(s) = run_start
            && e.t.seconds_since(s) >= 310.0
        {
            return s.plus_seconds(2.0);
        }
    }
    panic!("no 5-minute window with ss1 and ss2 valid");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ingest_resumes_with_replays_and_export_writes_a_parseable_aem() {
    const HOURS: f64 = 4.0;
    let dir = temp_dir("alfe_cli_ingest");
    let start = SimulatorConfig::default().reference_epoch;
    let out = alfe_async(vec![
        "simulate".into(),
        "--hours".into(),
        HOURS.to_string(),
        "--start".into(),
        start.to_string(),
        "--out".into(),
        dir.display().to_string(),
    ])
    .await;
    assert!(out.status.success(), "{}", text(&out.stderr));
    // An OEM of the first orbit states, taken out of the JSON batch: in the OEM's kilometres
    // they differ from the JSON's metres in the last bits, which would be a 409
    // `sample_conflict` for states sent both ways.
    let mut orbit: OrbitBatchDto = alfe::files::read_json(&dir.join("orbit-00001.json")).unwrap();
    let states = alfe::wire::parse_orbit_samples(&orbit.samples[..20]).unwrap();
    orbit.samples.drain(..20);
    alfe::files::write_json(&dir.join("orbit-00001.json"), &orbit).unwrap();
    let oem = Oem {
        header: Header {
            creation_date: start,
            originator: "ALFE-TEST".into(),
            message_id: None,
            comments: vec![],
        },
        segments: vec![OemSegment {
            object_name: "GF-5B".into(),
            object_id: "UNKNOWN".into(),
            frame: OrbitFrame::J2000,
            comments: vec![],
            states,
        }],
    };
    std::fs::write(dir.join("first-states.oem"), oem.to_kvn()).unwrap();
    // A control-point batch (the body of POST /v1/control-points), under a name of its own.
    std::fs::write(
        dir.join("control-points-99999.json"),
        r#"{"batch_id": "cli-gcp-1", "points": [
            {"image_id": "cli-test-image", "pair": "ss23", "t": "2022-01-03T04:00:00Z",
             "sample": 10.5, "lat_deg": 40.0, "lon_deg": 116.0, "height_m": 50.0},
            {"image_id": "cli-test-image", "pair": "ss23", "t": "2022-01-03T04:00:00Z",
             "sample": 2900.25, "lat_deg": 40.1, "lon_deg": 116.3, "height_m": 60.0,
             "sigma_m": 4.0}]}"#,
    )
    .unwrap();
    let files = alfe::cli::ingest::discover(std::slice::from_ref(&dir))
        .unwrap()
        .len() as u64;

    let config =
        Config::from_toml(&std::fs::read_to_string(dir.join("alfe.toml")).unwrap()).unwrap();
    let database = Database::fresh(Backend::Sqlite).await;
    let app = TestApp::spawn(config, &database).await;
    let ingest = |extra: &[&str], path: &Path| {
        let mut args: Vec<String> = ["ingest", "--url", &app.base, "--no-progress"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        args.extend(extra.iter().map(|s| s.to_string()));
        args.push(path.display().to_string());
        alfe_async(args)
    };

    let started = Clock::now();
    let first = ingest(&["--concurrency", "3"], &dir).await;
    let summary = text(&first.stdout);
    assert!(first.status.success(), "{summary}{}", text(&first.stderr));
    eprintln!("first ingest ({:.1?}): {summary}", started.elapsed());
    assert_eq!(count_before(&summary, "files"), files, "{summary}");
    assert_eq!(count_before(&summary, "batches"), files, "{summary}");
    assert_eq!(count_before(&summary, "replays"), 0, "{summary}");
    assert_eq!(count_before(&summary, "duplicates"), 0, "{summary}");
    let points: Vec<(f64, f64)> = app
        .state
        .store()
        .control_points(
            "2022-01-03T04:00:00Z".parse().unwrap(),
            "2022-01-03T04:00:01Z".parse().unwrap(),
        )
        .await
        .unwrap()
        .iter()
        .filter(|p| p.image_id.as_str() == "cli-test-image")
        .map(|p| (p.sample, p.sigma_m))
        .collect();
    assert_eq!(points, [(10.5, 10.0), (2900.25, 4.0)], "{summary}");

    let second = ingest(&[], &dir).await;
    let summary = text(&second.stdout);
    assert!(second.status.success(), "{summary}{}", text(&second.stderr));
    eprintln!("second ingest: {summary}");
    assert_eq!(count_before(&summary, "batches"), 0, "{summary}");
    assert_eq!(count_before(&summary, "replays"), files, "{summary}");

    // A refused batch names its file and the service's reason.
    let bad_dir = temp_dir("alfe_cli_bad");
    let bad = bad_dir.join("star-sensors-00001.json");
    std::fs::write(
        &bad,
        r#"{"batch_id": "bad-1", "samples": [{"sensor": "ss1", "t": "2022-01-01T00:00:00Z",
            "q_j2000_from_sensor": {"w": 2.0, "x": 0.0, "y": 0.0, "z": 0.0}, "valid": true}]}"#,
    )
    .unwrap();
    let refused = ingest(&[], &bad_dir).await;
    let stderr = text(&refused.stderr);
    assert!(!refused.status.success());
    assert!(stderr.contains(&bad.display().to_string()), "{stderr}");
    assert!(
        stderr.contains("422") && stderr.contains("invalid_samples"),
        "{stderr}"
    );
    // Not a batch at all: named before anything is sent.
    let not_batch = ingest(&[], &dir.join("simulation.json")).await;
    let stderr = text(&not_batch.stderr);
    assert!(!not_batch.status.success());
    assert!(
        stderr.contains("simulation.json") && stderr.contains("not a telemetry batch"),
        "{stderr}"
    );

    // Export: recalibrate on the first 3 h, then 5 minutes of the hold-out as an AEM.
    let split = start.plus_seconds(3.0 * 3600.0);
    recalibrate(&app, start, split.plus_seconds(-0.25)).await;
    for _ in 0..50 {
        if app.state.catalog().snapshot().model_count == 2 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let simulator = Simulator::new(SimulatorConfig::default()).unwrap();
    let from = export_window(&simulator, start, HOURS, split);
    let to = from.plus_seconds(300.0);
    let aem_path = dir.join("ss12.aem");
    let export = |format: &str, out: &Path, extra: &[&str]| {
        let mut args: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
        args.extend(
            [
                "export",
                "--url",
                &app.base,
                "--pair",
                "ss12",
                "--start",
                &from.to_string(),
                "--end",
                &to.to_string(),
                "--step",
                "1",
                "--format",
                format,
                "--out",
                &out.display().to_string(),
            ]
            .iter()
            .map(|s| s.to_string()),
        );
        // Subcommand first, then its extra flags.
        args.rotate_left(extra.len());
        alfe_async(args)
    };
    let out = export("aem", &aem_path, &[]).await;
    assert!(out.status.success(), "{}", text(&out.stderr));
    let aem = Aem::parse(&std::fs::read_to_string(&aem_path).unwrap()).unwrap();
    assert_eq!(aem.segments.len(), 1);
    let attitudes = &aem.segments[0].attitudes;
    assert_eq!(attitudes.len(), 301);
    assert_eq!(attitudes[0].0, from);
    assert_eq!(attitudes[300].0, to);
    // In pieces of 100 epochs, joined: the same file content.
    let chunked_path = dir.join("ss12-chunked.aem");
    let out = export("aem", &chunked_path, &["--chunk", "100"]).await;
    assert!(out.status.success(), "{}", text(&out.stderr));
    let chunked = Aem::parse(&std::fs::read_to_string(&chunked_path).unwrap()).unwrap();
    assert_eq!(chunked.segments.len(), 1);
    let joined = &chunked.segments[0].attitudes;
    assert_eq!(joined.len(), attitudes.len());
    for ((t, q), (t1, q1)) in joined.iter().zip(attitudes) {
        assert_eq!(t, t1);
        assert!(q.angle_to(q1) < 1e-12, "{t}");
    }
    let json_path = dir.join("ss12.json");
    let out = export("json", &json_path, &["--chunk", "120"]).await;
    assert!(out.status.success(), "{}", text(&out.stderr));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json_path).unwrap()).unwrap();
    assert_eq!(json["results"].as_array().unwrap().len(), 301);
    let csv_path = dir.join("ss12.csv");
    let out = export("csv", &csv_path, &[]).await;
    assert!(out.status.success(), "{}", text(&out.stderr));
    let csv = std::fs::read_to_string(&csv_path).unwrap();
    assert!(csv.starts_with("t,pair,"), "{csv}");
    assert_eq!(csv.lines().count(), 302);
    // Out of the stored span: the service's 422 reaches the operator.
    let out = alfe_async(
        [
            "export",
            "--url",
            &app.base,
            "--pair",
            "ss12",
            "--start",
            &start.plus_seconds(-86_400.0).to_string(),
            "--end",
            &start.plus_seconds(-86_300.0).to_string(),
            "--out",
            &dir.join("none.aem").display().to_string(),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect(),
    )
    .await;
    assert!(!out.status.success());
    assert!(text(&out.stderr).contains("422"), "{}", text(&out.stderr));

    app.stop().await;
    database.drop_it().await;
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&bad_dir);
}

/// A stand-in service that answers 503 twice, then accepts.
async fn flaky_service(calls: Arc<AtomicUsize>) -> String {
    use axum::http::{HeaderValue, StatusCode, header};
    use axum::response::IntoResponse;
    let router = axum::Router::new().route(
        "/v1/telemetry/star-sensors",
        axum::routing::post(move || {
            let calls = Arc::clone(&calls);
            async move {
                if calls.fetch_add(1, Ordering::SeqCst) < 2 {
                    (
                        StatusCode::SERVICE_UNAVAILABLE,
                        [(header::RETRY_AFTER, HeaderValue::from_static("0"))],
                        r#"{"error":{"code":"unavailable","message":"database unavailable","details":null}}"#,
                    )
                        .into_response()
                } else {
                    (
                        StatusCode::OK,
                        r#"{"batch_id":"b","accepted":1,"duplicates":0,"replayed":false}"#,
                    )
                        .into_response()
                }
            }
        }),
    );
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(async move { axum::serve(listener, router).await.unwrap() });
    format!("http://{addr}")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ingest_retries_503_and_gives_up_on_a_dead_service() {
    let dir = temp_dir("alfe_cli_retry");
    let file = dir.join("star-sensors-00001.json");
    std::fs::write(
        &file,
        r#"{"batch_id": "b", "samples": [{"sensor": "ss1", "t": "2022-01-01T00:00:00Z",
            "q_j2000_from_sensor": {"w": 1.0, "x": 0.0, "y": 0.0, "z": 0.0}, "valid": true}]}"#,
    )
    .unwrap();
    let calls = Arc::new(AtomicUsize::new(0));
    let base = flaky_service(Arc::clone(&calls)).await;
    let out = alfe_async(vec![
        "ingest".into(),
        "--url".into(),
        base,
        file.display().to_string(),
    ])
    .await;
    let summary = text(&out.stdout);
    assert!(out.status.success(), "{summary}{}", text(&out.stderr));
    assert_eq!(calls.load(Ordering::SeqCst), 3, "two 503s, then stored");
    assert_eq!(count_before(&summary, "batches"), 1, "{summary}");

    // Nothing listens on port 9 (discard) of loopback: connection refused, retried, given up.
    let out = alfe_async(vec![
        "ingest".into(),
        "--url".into(),
        "http://127.0.0.1:9".into(),
        "--retries".into(),
        "2".into(),
        file.display().to_string(),
    ])
    .await;
    let stderr = text(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("gave up after 2 tries") && stderr.contains("star-sensors-00001.json"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
