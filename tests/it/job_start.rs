//! How soon a queued job starts, over real HTTP (issue 14: p99 ≤ 100 ms), with the job
//! poll at 10 s so that only a wake-up can meet the target: in one process on SQLite (the
//! in-process wake), and on PostgreSQL with the job queued on one replica (no worker) and
//! run by another (`LISTEN`/`NOTIFY`).
//!
//! A job's start is when its status first leaves `queued`, seen by polling it every 2 ms
//! from just before its POST. The jobs cover windows without telemetry, so each fails at
//! once; the next is queued only once the worker is idle again (waiting on its poll), so
//! that a worker finishing one job cannot pick up the next without being woken.

use std::time::{Duration, Instant as WallInstant};

use reqwest::StatusCode;
use serde_json::json;

use crate::common::{ADMIN_TOKEN, Backend, Database, TestApp, get_json, post_json};
use alfe::config::Config;
use alfe::domain::Instant;

const JOBS: usize = 60;
const POLL_S: f64 = 10.0;

fn config(worker: bool) -> Config {
    let mut config = Config::default();
    config.jobs.poll_interval_s = POLL_S;
    config.jobs.worker = worker;
    config
}

/// Queue `JOBS` jobs on `queue`, one at a time, and time each until `queue` reports it
/// started; the start latencies, sorted.
async fn start_latencies(queue: &TestApp) -> Vec<Duration> {
    let first_day: Instant = "2030-01-01T00:00:00Z".parse().unwrap();
    let mut latencies = Vec::with_capacity(JOBS);
    for k in 0..JOBS {
        let start = first_day.plus_seconds(k as f64 * 86_400.0);
        let body =
            json!({"start": start.to_string(), "end": start.plus_seconds(3600.0).to_string()});
        let posted = WallInstant::now();
        let (status, job) =
            post_json(queue, "/v1/admin/recalibrations", &body, Some(ADMIN_TOKEN)).await;
        assert_eq!(status, StatusCode::ACCEPTED, "{job}");
        let path = format!(
            "/v1/admin/recalibrations/{}",
            job["job_id"].as_str().unwrap()
        );
        let mut started = None;
        loop {
            let (status, job) = get_json(queue, &path, Some(ADMIN_TOKEN)).await;
            assert_eq!(status, StatusCode::OK);
            if job["status"] != "queued" {
                started.get_or_insert(posted.elapsed());
            }
            if job["status"] == "failed" || job["status"] == "succeeded" {
                break;
            }
            assert!(
                posted.elapsed() < Duration::from_secs_f64(2.0 * POLL_S),
                "job {k} not done after {:?}",
                posted.elapsed()
            );
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
        latencies.push(started.expect("the job started"));
        // The worker looks for another job once it has stored this one's outcome; by now
        // it has found none and waits.
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    latencies.sort();
    latencies
}

fn report(what: &str, latencies: &[Duration]) -> Duration {
    let at = |q: f64| latencies[((latencies.len() - 1) as f64 * q).round() as usize];
    let (p50, p99) = (at(0.5), at(0.99));
    println!(
        "job start, {what}: {} jobs, p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms (poll {POLL_S} s)",
        latencies.len(),
        p50.as_secs_f64() * 1e3,
        p99.as_secs_f64() * 1e3,
        latencies[latencies.len() - 1].as_secs_f64() * 1e3,
    );
    p99
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_queued_job_starts_within_100_ms_on_sqlite() {
    let database = Database::fresh(Backend::Sqlite).await;
    let app = TestApp::spawn_as_configured(config(true), &database).await;
    let p99 = report("SQLite, one process", &start_latencies(&app).await);
    app.stop().await;
    database.drop_it().await;
    assert!(p99 <= Duration::from_millis(100), "p99 {p99:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_queued_on_one_replica_starts_on_another_within_100_ms_on_postgres() {
    let database = Database::fresh(Backend::Postgres).await;
    let runner = TestApp::spawn_as_configured(config(true), &database).await;
    let queue = TestApp::spawn_as_configured(config(false), &database).await;
    let p99 = report(
        "PostgreSQL, queued on replica A and run by replica B",
        &start_latencies(&queue).await,
    );
    queue.stop().await;
    runner.stop().await;
    database.drop_it().await;
    assert!(p99 <= Duration::from_millis(100), "p99 {p99:?}");
}
