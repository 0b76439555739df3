//! The operator dashboard over real HTTP on SQLite, then in a real headless browser.
//!
//! An empty service (with a read token) renders every page's empty state; a service fed
//! 26 h of simulated telemetry, recalibrated on the first 24 h and asked for accuracy,
//! renders the overview, model, evolution and accuracy pages with their SVG charts.
//! Each of those pages is then loaded in headless Chromium: a screenshot is saved under
//! `target/dashboard-screenshots/`, and `--dump-dom` shows (through attributes the pages'
//! inline script sets after parsing) that the charts are in the DOM and no script or
//! resource error happened. Without Chromium the browser part is skipped loudly, or fails
//! when `ALFE_REQUIRE_BROWSER=1`.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use reqwest::StatusCode;
use serde_json::json;

use crate::common::{Backend, Database, TestApp, ingest_span, post_json, recalibrate};
use alfe::checkpoints::{camera_of, optics_of};
use alfe::domain::lifecycle::VersionStatus;
use alfe::domain::simulator::{EpochTruth, Simulator, SimulatorConfig};
use alfe::domain::{Instant, Pair};
use alfe::report::config_for;
use alfe::storage::NewCalibration;

const HOURS: f64 = 26.0;
const CALIBRATION_HOURS: f64 = 24.0;
const CHECK_POINTS: usize = 40;
const READ_TOKEN: &str = "reader-secret";

/// GET `path`: status, content type and body.
async fn get_page(app: &TestApp, path: &str, token: Option<&str>) -> (StatusCode, String, String) {
    let mut request = app.client.get(app.url(path));
    if let Some(token) = token {
        request = request.bearer_auth(token);
    }
    let response = request.send().await.unwrap();
    let status = response.status();
    let content_type = response
        .headers()
        .get("content-type")
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_owned();
    (status, content_type, response.text().await.unwrap())
}

/// A 200 HTML5 page.
pub(crate) async fn html_ok(app: &TestApp, path: &str, token: Option<&str>) -> String {
    let (status, content_type, body) = get_page(app, path, token).await;
    assert_eq!(status, StatusCode::OK, "{path}: {body}");
    assert!(
        content_type.starts_with("text/html"),
        "{path}: {content_type}"
    );
    assert_well_formed(path, &body);
    body
}

/// The checks every page passes: HTML5 shell, balanced SVG, no raw NaN in the drawing.
pub(crate) fn assert_well_formed(path: &str, body: &str) {
    assert!(body.starts_with("<!DOCTYPE html>"), "{path}");
    assert!(body.trim_end().ends_with("</html>"), "{path}");
    assert!(body.contains("<nav") || body.contains("<header>"), "{path}");
    assert_eq!(
        body.matches("<svg").count(),
        body.matches("</svg>").count(),
        "{path}: unbalanced svg"
    );
    assert!(!body.contains("NaN"), "{path}: NaN in the markup");
    assert!(!body.contains("inf\""), "{path}: infinite coordinate");
}

/// The `d` attributes of the paths of series `name`.
fn series_paths<'a>(body: &'a str, name: &str) -> Vec<&'a str> {
    let marker = format!("data-series=\"{name}\"");
    body.match_indices(&marker)
        .filter_map(|(i, _)| {
            let rest = &body[i..];
            let end = rest.find("/>")?;
            let element = &rest[..end];
            let d = element.find(" d=\"")? + 4;
            Some(&element[d..d + element[d..].find('"')?])
        })
        .collect()
}

/// Ask `/v1/accuracy` for each pair with check points whose ground truth is the
/// simulator's true line of sight.
async fn request_accuracy(
    app: &TestApp,
    simulator: &Simulator,
    truth: &[EpochTruth],
    split: Instant,
) {
    let camera = camera_of(simulator);
    let near_gap = |i: usize| {
        i + 9 > truth.len() || truth[i.saturating_sub(8)..i + 9].iter().any(|e| e.in_gap)
    };
    for pair in Pair::ALL {
        let (a, b) = pair.sensors();
        let epochs: Vec<&EpochTruth> = (0..truth.len())
            .filter(|&i| truth[i].t >= split && !near_gap(i))
            .map(|i| &truth[i])
            .filter(|e| *e.valid.get(a) && *e.valid.get(b))
            .collect();
        assert!(
            epochs.len() >= CHECK_POINTS,
            "{pair}: {} epochs",
            epochs.len()
        );
        let check_points: Vec<_> = epochs
            .iter()
            .step_by(epochs.len() / CHECK_POINTS)
            .take(CHECK_POINTS)
            .enumerate()
            .map(|(k, e)| {
                let sample = ((k * 397) % camera.samples as usize) as f64 + 0.25;
                let ground = simulator
                    .true_ground_point(e.t, sample, 0.0, &optics_of(simulator))
                    .unwrap();
                json!({"t": e.t.to_string(), "sample": sample, "ref_lat_deg": ground.lat_deg,
                       "ref_lon_deg": ground.lon_deg, "ref_height_m": ground.height_m})
            })
            .collect();
        let (status, body) = post_json(
            app,
            "/v1/accuracy",
            &json!({"pair": pair.as_str(), "gsd_m": 20.0, "check_points": check_points}),
            None,
        )
        .await;
        assert_eq!(status, StatusCode::OK, "{body}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dashboard_pages_render_over_http_and_in_a_browser() {
    // ---- Empty states, behind a read token.
    let simulator = Simulator::new(SimulatorConfig::default()).unwrap();
    let mut config = config_for(&simulator);
    config.auth.read_token = READ_TOKEN.into();
    let empty_db = Database::fresh(Backend::Sqlite).await;
    let empty = TestApp::spawn(config, &empty_db).await;
    for path in ["/", "/evolution", "/accuracy", "/models/1"] {
        let (status, _, _) = get_page(&empty, path, None).await;
        assert_eq!(
            status,
            StatusCode::UNAUTHORIZED,
            "{path} without the read token"
        );
    }
    let token = Some(READ_TOKEN);
    let overview = html_ok(&empty, "/", token).await;
    for note in [
        "id=\"no-models\"",
        "id=\"no-installations\"",
        "id=\"no-jobs\"",
        "id=\"no-telemetry\"",
    ] {
        assert!(overview.contains(note), "empty overview lacks {note}");
    }
    assert!(
        html_ok(&empty, "/evolution", token)
            .await
            .contains("id=\"no-models\"")
    );
    assert!(
        html_ok(&empty, "/evolution?pair=ss13", token)
            .await
            .contains("id=\"no-models\"")
    );
    assert!(
        html_ok(&empty, "/accuracy", token)
            .await
            .contains("id=\"no-accuracy\"")
    );
    assert!(
        html_ok(&empty, "/absolute", token)
            .await
            .contains("id=\"absolute-none\"")
    );
    let day = html_ok(&empty, "/?day=2022-01-01", token).await;
    assert!(
        day.contains("id=\"no-timeline\""),
        "a day without telemetry says so"
    );
    for (path, status) in [
        ("/models/1", StatusCode::NOT_FOUND),
        ("/models/%3Cscript%3E", StatusCode::NOT_FOUND),
        ("/evolution?pair=ss23", StatusCode::BAD_REQUEST),
        ("/evolution?pair=<b>", StatusCode::BAD_REQUEST),
        ("/?day=yesterday", StatusCode::BAD_REQUEST),
    ] {
        let (got, content_type, body) = get_page(&empty, path, token).await;
        assert_eq!(got, status, "{path}: {body}");
        assert!(
            content_type.starts_with("text/html"),
            "{path}: {content_type}"
        );
        assert_well_formed(path, &body);
        assert!(
            !body.contains("<script>alert") && !body.contains("<b>\""),
            "{path}: unescaped input"
        );
    }
    let (_, _, body) = get_page(&empty, "/models/%3Cscript%3E", token).await;
    assert!(
        body.contains("&lt;script&gt;") && !body.contains("\"<script>\""),
        "{body}"
    );
    empty.stop().await;
    empty_db.drop_it().await;

    // ---- A calibrated service.
    let start = SimulatorConfig::default().reference_epoch;
    let span = simulator.run(start, HOURS * 3600.0);
    let database = Database::fresh(Backend::Sqlite).await;
    let app = TestApp::spawn(config_for(&simulator), &database).await;
    ingest_span(&app, &span, "dash").await;
    let split = start.plus_seconds(CALIBRATION_HOURS * 3600.0);
    let job = recalibrate(&app, start, split.plus_seconds(-0.25)).await;
    let model_ids: Vec<String> = job["model_versions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap().to_owned())
        .collect();
    assert_eq!(model_ids.len(), 2, "{job}");
    for _ in 0..50 {
        if app.state.catalog().snapshot().model_count == 2 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    request_accuracy(&app, &simulator, &span.truth, split).await;

    let overview = html_ok(&app, "/", None).await;
    for id in &model_ids {
        assert!(
            overview.contains(&format!("href=\"/models/{id}\"")),
            "overview links model {id}"
        );
    }
    assert!(overview.contains("status-succeeded"), "the job's state");
    assert!(overview.contains(job["installation_version"].as_str().unwrap()));
    assert!(overview.contains("data-chart=\"line\""), "coverage chart");
    for sensor in ["ss1", "ss2", "ss3"] {
        let paths = series_paths(&overview, &format!("{sensor} samples"));
        assert!(
            paths.iter().any(|d| d.starts_with('M')),
            "{sensor} coverage series: {paths:?}"
        );
    }
    assert!(
        overview.contains("data-chart=\"band\""),
        "attitude-mode timeline"
    );
    assert!(overview.contains("<title>ss23 (reference)</title></rect>"));
    assert!(overview.contains("data-series=\"attitude mode\""));
    // The last stored day is drawn by default (the hold-out's 2 h); the first on request.
    let first_day = alfe::dashboard::layout::date(start);
    let day_page = html_ok(&app, &format!("/?day={first_day}"), None).await;
    assert!(day_page.contains(&format!("Attitude mode on {first_day}")));
    for mode in ["ss12", "ss13"] {
        assert!(
            day_page.contains(&format!("<title>{mode}</title></rect>")),
            "a simulated day has {mode} periods"
        );
    }

    for id in &model_ids {
        let page = html_ok(&app, &format!("/models/{id}"), None).await;
        assert!(page.contains(&format!("Model version {id}")));
        assert!(
            page.contains("id=\"lfe-recomputed\""),
            "telemetry is stored: {id}"
        );
        assert_eq!(
            page.matches("data-chart=\"line\"").count(),
            3,
            "yaw, roll, pitch"
        );
        // Scatters are one `M x y h0` per point, curves one `L` per grid step.
        for (series, command) in [
            ("denoised LFE", 'M'),
            ("residual", 'M'),
            ("model (periodic_spline)", 'L'),
            ("K × J Fourier", 'L'),
        ] {
            let paths = series_paths(&page, series);
            assert_eq!(paths.len(), 3, "{series}: one per angle");
            for d in paths {
                assert!(
                    d.matches(command).count() > 500,
                    "{series}: {} points",
                    d.matches(command).count()
                );
            }
        }
        // Cached: the second load answers at once with the same page.
        let again = html_ok(&app, &format!("/models/{id}"), None).await;
        assert_eq!(again, page);
    }

    // A version whose window's telemetry is gone draws only the model.
    let stored = app
        .state
        .store()
        .model(model_ids[0].parse().unwrap())
        .await
        .unwrap()
        .unwrap();
    let installation = app
        .state
        .store()
        .installation(stored.installation_id)
        .await
        .unwrap()
        .unwrap();
    let shift = |t: Instant| t.plus_seconds(-400.0 * 86_400.0);
    let mut old_installation = installation.clone();
    old_installation.epoch = shift(installation.epoch);
    old_installation.window_start = shift(installation.window_start);
    old_installation.window_end = shift(installation.window_end);
    let mut old_model = stored.clone();
    old_model.epoch = shift(stored.epoch);
    old_model.window_start = shift(stored.window_start);
    old_model.window_end = shift(stored.window_end);
    let saved = common::save_calibration(
        &database,
        &NewCalibration {
            installation: old_installation.into(),
            models: vec![old_model.into()],
            absolute: None,
            absolute_skipped: None,
            status: VersionStatus::Active,
            checks: Vec::new(),
        },
    )
    .await;
    let old_id = &saved.model_ids[0];
    let page = html_ok(&app, &format!("/models/{old_id}"), None).await;
    assert!(page.contains("id=\"lfe-missing\""), "{page}");
    assert!(series_paths(&page, "denoised LFE").is_empty());
    assert_eq!(series_paths(&page, "model (periodic_spline)").len(), 3);

    let evolution = html_ok(&app, &format!("/evolution?pair={}", stored.pair), None).await;
    assert_eq!(evolution.matches("data-chart=\"heatmap\"").count(), 3);
    assert!(
        evolution.contains(&format!("#{}", stored.id)) && evolution.contains(&format!("#{old_id}"))
    );
    assert!(evolution.contains("class=\"colour-scale\""));
    let cells = evolution.matches("<rect").count();
    assert!(
        cells >= 3 * 2 * 120,
        "two versions × 120 u columns × 3 angles: {cells}"
    );

    let accuracy = html_ok(&app, "/accuracy", None).await;
    assert!(accuracy.contains("data-chart=\"bar\""));
    for label in ["ss12 m_xy", "ss13 m_x", "ss23 m_y"] {
        assert!(accuracy.contains(label), "{label}");
    }
    assert!(
        accuracy.contains("data-series=\"initial\"")
            && accuracy.contains("data-series=\"compensated\"")
    );
    assert_eq!(app.state.accuracy_records().len(), 3);

    let (status, content_type, body) = get_page(&app, "/models/999999", None).await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    assert!(content_type.starts_with("text/html") && body.contains("404"));

    // ---- A real browser.
    let pages = [
        ("overview", "/".to_owned(), 2),
        ("model", format!("/models/{}", model_ids[0]), 3),
        ("model-no-telemetry", format!("/models/{old_id}"), 3),
        ("evolution", format!("/evolution?pair={}", stored.pair), 3),
        ("accuracy", "/accuracy".to_owned(), 1),
        ("not-found", "/models/999999".to_owned(), 0),
    ];
    match chromium() {
        None => {
            let message = "chromium not found (install Debian's `chromium` package, or set \
                           ALFE_CHROMIUM): the browser checks of the dashboard did not run";
            if std::env::var("ALFE_REQUIRE_BROWSER").is_ok_and(|v| v == "1") {
                panic!("{message}, and ALFE_REQUIRE_BROWSER=1");
            }
            eprintln!("SKIPPED: {message}");
        }
        Some(browser) => {
            let dir = screenshot_dir();
            std::fs::create_dir_all(&dir).unwrap();
            for (name, path, charts) in pages {
                let url = app.url(&path);
                let browser = browser.clone();
                let file = dir.join(format!("{name}.png"));
                tokio::task::spawn_blocking(move || {
                    check_in_browser(&browser, &url, &file, charts)
                })
                .await
                .unwrap();
            }
            eprintln!("screenshots in {}", dir.display());
        }
    }

    app.stop().await;
    database.drop_it().await;
}

/// The Chromium binary: `ALFE_CHROMIUM`, else the first of the usual names on `PATH`.
pub(crate) fn chromium() -> Option<PathBuf> {
    if let Some(path) = std::env::var_os("ALFE_CHROMIUM") {
        return Some(PathBuf::from(path));
    }
    let path = std::env::var_os("PATH")?;
    [
        "chromium",
        "chromium-browser",
        "google-chrome",
        "google-chrome-stable",
    ]
    .iter()
    .flat_map(|name| std::env::split_paths(&path).map(move |dir| dir.join(name)))
    .find(|candidate| candidate.is_file())
}

pub(crate) fn screenshot_dir() -> PathBuf {
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("target"));
    target.join("dashboard-screenshots")
}

/// Run Chromium headless with `args` then `url`; (stdout, stderr). Killed after 90 s.
fn run_browser(browser: &Path, args: &[String], url: &str) -> (String, String) {
    let profile = std::env::temp_dir().join(common::unique_name("alfe_chromium"));
    let mut child = Command::new(browser)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-dev-shm-usage",
            "--no-first-run",
            "--no-default-browser-check",
            "--disable-extensions",
            "--hide-scrollbars",
            "--enable-logging=stderr",
            "--v=0",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .args(args)
        .arg(url)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("starting {}: {e}", browser.display()));
    // Drain the pipes on threads so a chatty browser never blocks on a full pipe.
    let mut stdout = child.stdout.take().unwrap();
    let mut stderr = child.stderr.take().unwrap();
    let out = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = std::io::Read::read_to_string(&mut stdout, &mut s);
        s
    });
    let err = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = std::io::Read::read_to_string(&mut stderr, &mut s);
        s
    });
    let deadline = std::time::Instant::now() + Duration::from_secs(90);
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{} did not finish loading {url} in 90 s", browser.display());
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let (stdout, stderr) = (out.join().unwrap(), err.join().unwrap());
    let _ = std::fs::remove_dir_all(&profile);
    assert!(
        status.success(),
        "{} {args:?} {url}: {status}\n{stderr}",
        browser.display()
    );
    (stdout, stderr)
}

/// Console messages and uncaught errors the browser logged. With `--enable-logging=stderr`
/// Chromium writes every console message as `…:CONSOLE:…] "message", source: …` (at INFO
/// level whatever the message's level); the pages log nothing, so any such line is a
/// problem.
fn console_problems(stderr: &str) -> Vec<&str> {
    stderr
        .lines()
        .filter(|l| l.contains(":CONSOLE") || l.contains("Uncaught"))
        .collect()
}

/// Screenshot `url` into `file` and check the page's DOM after load.
pub(crate) fn check_in_browser(browser: &Path, url: &str, file: &Path, charts: usize) {
    let _ = std::fs::remove_file(file);
    let (_, stderr) = run_browser(
        browser,
        &[
            format!("--screenshot={}", file.display()),
            "--window-size=1280,2000".into(),
        ],
        url,
    );
    let png = std::fs::read(file).unwrap_or_else(|e| {
        panic!(
            "no screenshot of {url} at {}: {e}\n{stderr}",
            file.display()
        )
    });
    assert!(
        png.starts_with(b"\x89PNG\r\n\x1a\n"),
        "{}: not a PNG",
        file.display()
    );
    assert!(
        png.len() > 20_000,
        "{}: only {} bytes, a blank page?",
        file.display(),
        png.len()
    );
    let problems = console_problems(&stderr);
    assert!(problems.is_empty(), "{url}: console problems {problems:#?}");

    // The DOM after load: the inline script at the end of <body> ran (data-ready), counted
    // the SVG charts the parser built (data-charts), and the capture-phase error listener
    // in <head> recorded no script or resource error (data-errors absent).
    let (dom, stderr) = run_browser(browser, &["--dump-dom".into()], url);
    let root = &dom[dom
        .find("<html")
        .unwrap_or_else(|| panic!("{url}: no DOM dumped\n{stderr}"))..];
    let root = &root[..root.find('>').unwrap()];
    assert!(
        root.contains("data-ready=\"1\""),
        "{url}: the page's script did not run: {root}"
    );
    assert!(
        root.contains(&format!("data-charts=\"{charts}\"")),
        "{url}: expected {charts} charts: {root}"
    );
    assert!(
        !root.contains("data-errors"),
        "{url}: errors in the page: {root}"
    );
    assert_eq!(
        dom.matches("<svg").count(),
        charts,
        "{url}: svg elements in the DOM"
    );
    let problems = console_problems(&stderr);
    assert!(problems.is_empty(), "{url}: console problems {problems:#?}");
}
