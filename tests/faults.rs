//! Reliability under faults, against the real `alfe` binary run as a child process and
//! driven over real HTTP:
//!
//! 1. `kill -9` of the service during concurrent ingest (SQLite and PostgreSQL): every
//!    acknowledged batch is there in full after a restart, and no batch is there in part.
//! 2. PostgreSQL stopped under a running service (a private cluster, so the shared server
//!    is untouched): `/readyz` and ingest answer 503 with `Retry-After`, the process stays
//!    up, and it recovers by itself when the database is back. `/readyz` answers its 503
//!    within 2.5 s, and no 503 names the database's internals. And PostgreSQL stopped
//!    (`-m immediate`, then `-m fast`) while the service is inside a 100 000-sample ingest
//!    transaction: no 200, nothing of the batch stored, and the batch stored whole when sent
//!    again.
//! 3. `kill -9` of the service while its worker runs a recalibration: after a restart the
//!    job is reclaimed once its lease expires and succeeds exactly once.
//! 4. Two service instances on one PostgreSQL database: every job runs exactly once, and
//!    both instances' workers claim jobs.
//! 5. Secrets in logs: at `RUST_LOG=trace`, with tokens right, wrong and misplaced, the
//!    service's log holds no token and no database password.
//!
//! RELIABILITY.md records what these tests observed. A test whose tools are missing (the
//! PostgreSQL server binaries for a private cluster) prints `SKIPPED …`, and fails instead
//! under `ALFE_REQUIRE_FAULT_TOOLS=1`, which `scripts/test.sh` sets.

mod common;

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant as WallClock};

use reqwest::StatusCode;
use serde_json::{Value, json};
use sqlx::Connection;

use alfe::config::Config;
use alfe::domain::simulator::{SimulatedSpan, Simulator, SimulatorConfig};
use alfe::domain::{Instant, Pair};
use alfe::report::config_for;
use alfe::storage::Batch;
use alfe::wire::{StarBatchDto, StarSampleDto};
use common::{ADMIN_TOKEN, Backend, Database, unique_name};

// ---------------------------------------------------------------------------------------
// Shared fixtures

/// Hours of simulated telemetry every test draws on (simulated once per test binary).
const CALIBRATION_HOURS: f64 = 12.0;

fn simulator() -> &'static Simulator {
    static SIMULATOR: OnceLock<Simulator> = OnceLock::new();
    SIMULATOR.get_or_init(|| Simulator::new(SimulatorConfig::default()).unwrap())
}

fn start() -> Instant {
    SimulatorConfig::default().reference_epoch
}

/// `CALIBRATION_HOURS` of telemetry from `start()`, simulated once per test binary.
fn span() -> &'static SimulatedSpan {
    static SPAN: OnceLock<SimulatedSpan> = OnceLock::new();
    SPAN.get_or_init(|| simulator().run(start(), CALIBRATION_HOURS * 3600.0))
}

/// The tests of this file run one at a time: they time recoveries and leases, and each
/// drives whole service processes on two cores.
async fn serial() -> tokio::sync::MutexGuard<'static, ()> {
    static SERIAL: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());
    SERIAL.lock().await
}

fn client() -> reqwest::Client {
    reqwest::Client::builder()
        .connect_timeout(Duration::from_secs(2))
        .timeout(Duration::from_secs(60))
        .build()
        .unwrap()
}

/// A port nothing listens on right now (bound, then released).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A scratch directory for config files and logs, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(prefix: &str) -> Self {
        let path = std::env::temp_dir().join(unique_name(prefix));
        std::fs::create_dir_all(&path).unwrap();
        Self(path)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The service configuration the tests run: the simulator's satellite, `url`, a fast
/// worker poll and the given job lease.
fn service_config(url: &str, lease_s: f64) -> Config {
    let mut config = config_for(simulator());
    config.database.url = url.to_owned();
    config.auth.admin_token = ADMIN_TOKEN.into();
    config.jobs.lease_s = lease_s;
    config.jobs.poll_interval_s = 0.2;
    config.compensation.catalog_refresh_s = 0.5;
    config
}

// ---------------------------------------------------------------------------------------
// The service as a child process

/// One `alfe serve` process. Dropping it kills it.
struct Service {
    name: String,
    child: Child,
    base: String,
    log: PathBuf,
}

impl Service {
    /// Start `alfe serve --config FILE` on a free port and wait until `/healthz` answers.
    async fn start(config: &Config, dir: &Path, name: &str) -> Self {
        Self::start_logging(config, dir, name, "info").await
    }

    /// [`Service::start`] with the log filter `rust_log` (`RUST_LOG`).
    async fn start_logging(config: &Config, dir: &Path, name: &str, rust_log: &str) -> Self {
        let mut config = config.clone();
        let port = free_port();
        config.server.listen = format!("127.0.0.1:{port}");
        let config_path = dir.join(format!("{name}.toml"));
        std::fs::write(&config_path, config.to_toml()).unwrap();
        let log = dir.join(format!("{name}.log"));
        // A concurrent `cargo build` may be replacing the binary right now (ETXTBSY,
        // ENOENT): try again for a few seconds.
        let mut attempt = 0;
        let child = loop {
            let spawned = Command::new(env!("CARGO_BIN_EXE_alfe"))
                .arg("serve")
                .arg("--config")
                .arg(&config_path)
                .env_remove("ALFE_DATABASE_URL")
                .env_remove("ALFE_LISTEN")
                .env_remove("ALFE_ADMIN_TOKEN")
                .env_remove("ALFE_READ_TOKEN")
                .env("RUST_LOG", rust_log)
                .env("NO_COLOR", "1")
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(std::fs::File::create(&log).unwrap())
                .spawn();
            match spawned {
                Ok(child) => break child,
                Err(e) if attempt < 50 => {
                    attempt += 1;
                    eprintln!("starting alfe: {e}; retrying");
                    tokio::time::sleep(Duration::from_millis(200)).await;
                }
                Err(e) => panic!("starting {}: {e}", env!("CARGO_BIN_EXE_alfe")),
            }
        };
        let mut service = Self {
            name: name.to_owned(),
            child,
            base: format!("http://127.0.0.1:{port}"),
            log,
        };
        service.wait_healthy(Duration::from_secs(60)).await;
        service
    }

    async fn wait_healthy(&mut self, timeout: Duration) {
        let client = client();
        let deadline = WallClock::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                panic!(
                    "{} exited ({status}) before serving:\n{}",
                    self.name,
                    self.log_text()
                );
            }
            if let Ok(response) = client.get(self.url("/healthz")).send().await
                && response.status() == StatusCode::OK
            {
                return;
            }
            assert!(
                WallClock::now() < deadline,
                "{} did not serve within {timeout:?}:\n{}",
                self.name,
                self.log_text()
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    fn pid(&self) -> u32 {
        self.child.id()
    }

    fn alive(&mut self) -> bool {
        self.child.try_wait().unwrap().is_none()
    }

    /// SIGKILL (`Child::kill` on Unix), then reap.
    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    fn log_text(&self) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let tail: Vec<&str> = text.lines().rev().take(40).collect();
        tail.into_iter().rev().collect::<Vec<_>>().join("\n")
    }
}

impl Drop for Service {
    fn drop(&mut self) {
        self.kill();
    }
}

async fn get(client: &reqwest::Client, url: &str) -> (StatusCode, Value) {
    let response = client
        .get(url)
        .bearer_auth(ADMIN_TOKEN)
        .send()
        .await
        .unwrap();
    let status = response.status();
    (status, response.json().await.unwrap_or(Value::Null))
}

async fn post(client: &reqwest::Client, url: &str, body: &Value) -> (StatusCode, Value) {
    let response = client
        .post(url)
        .bearer_auth(ADMIN_TOKEN)
        .json(body)
        .send()
        .await
        .unwrap();
    let status = response.status();
    (status, response.json().await.unwrap_or(Value::Null))
}

fn star_body(batch_id: &str, samples: &[alfe::domain::StarSample]) -> Vec<u8> {
    serde_json::to_vec(&StarBatchDto {
        batch_id: batch_id.to_owned(),
        samples: samples.iter().map(StarSampleDto::from).collect(),
    })
    .unwrap()
}

/// An error and its causes, `: `-separated.
fn error_chain(error: &dyn std::error::Error) -> String {
    let mut text = error.to_string();
    let mut source = error.source();
    while let Some(cause) = source {
        text.push_str(": ");
        text.push_str(&cause.to_string());
        source = cause.source();
    }
    text
}

/// A CONTRACT error body: `{"error": {"code": str, "message": str, "details": ..}}`.
fn assert_error_shape(body: &Value) {
    let error = &body["error"];
    assert!(
        error["code"].is_string() && error["message"].is_string(),
        "not a CONTRACT error body: {body}"
    );
    assert!(
        error.as_object().unwrap().contains_key("details"),
        "no details: {body}"
    );
}

// ---------------------------------------------------------------------------------------
// 1. SIGKILL during concurrent ingest

const INGEST_BATCH: usize = 2_000;
/// Batches posted in each round; a round ends with the kill.
const INGEST_BATCHES: usize = 60;
const INGEST_TASKS: usize = 4;
/// Each round kills the service once this many of its batches have been acknowledged.
const KILL_AFTER_ACKS: [usize; 3] = [10, 20, 35];

/// What one POST of a batch came to.
#[derive(Debug, Clone)]
enum Sent {
    Acked { accepted: u64, replayed: bool },
    Refused(StatusCode, String),
    Lost(String),
}

/// `(batch seq, batch_id)` of every stored star batch, and stored star samples per batch seq.
async fn stored_batches(database: &Database) -> (HashMap<i64, String>, HashMap<i64, i64>) {
    let url = database.url();
    match database {
        Database::Sqlite(_) => {
            let mut db = sqlx::SqliteConnection::connect(&url).await.unwrap();
            let batches: Vec<(i64, String)> =
                sqlx::query_as("SELECT seq, batch_id FROM batches WHERE kind = 'star'")
                    .fetch_all(&mut db)
                    .await
                    .unwrap();
            let counts: Vec<(i64, i64)> =
                sqlx::query_as("SELECT batch, count(*) FROM star_samples GROUP BY batch")
                    .fetch_all(&mut db)
                    .await
                    .unwrap();
            let _ = db.close().await;
            (batches.into_iter().collect(), counts.into_iter().collect())
        }
        Database::Postgres { .. } => {
            let mut db = sqlx::PgConnection::connect(&url).await.unwrap();
            let batches: Vec<(i32, String)> =
                sqlx::query_as("SELECT seq, batch_id FROM batches WHERE kind = 'star'")
                    .fetch_all(&mut db)
                    .await
                    .unwrap();
            let counts: Vec<(i32, i64)> =
                sqlx::query_as("SELECT batch, count(*) FROM star_samples GROUP BY batch")
                    .fetch_all(&mut db)
                    .await
                    .unwrap();
            let _ = db.close().await;
            (
                batches
                    .into_iter()
                    .map(|(s, id)| (i64::from(s), id))
                    .collect(),
                counts.into_iter().map(|(s, n)| (i64::from(s), n)).collect(),
            )
        }
    }
}

/// One round: post `bodies` from `INGEST_TASKS` concurrent tasks, SIGKILL the service once
/// `kill_after` are acknowledged; what each POST came to, and how many were in flight.
async fn ingest_until_killed(
    service: &mut Service,
    bodies: Arc<Vec<(String, Vec<u8>)>>,
    kill_after: usize,
) -> (BTreeMap<usize, Sent>, usize, f64) {
    let next = Arc::new(AtomicUsize::new(0));
    let acked = Arc::new(AtomicUsize::new(0));
    let in_flight = Arc::new(AtomicUsize::new(0));
    let outcomes: Arc<Mutex<BTreeMap<usize, Sent>>> = Arc::default();
    let mut tasks = tokio::task::JoinSet::new();
    for _ in 0..INGEST_TASKS {
        let (bodies, next, acked, in_flight, outcomes) = (
            bodies.clone(),
            next.clone(),
            acked.clone(),
            in_flight.clone(),
            outcomes.clone(),
        );
        let url = service.url("/v1/telemetry/star-sensors");
        tasks.spawn(async move {
            let client = client();
            loop {
                let k = next.fetch_add(1, Ordering::SeqCst);
                if k >= bodies.len() {
                    return;
                }
                in_flight.fetch_add(1, Ordering::SeqCst);
                let sent = match client
                    .post(&url)
                    .header("content-type", "application/json")
                    .body(bodies[k].1.clone())
                    .send()
                    .await
                {
                    Ok(response) => {
                        let status = response.status();
                        match response.json::<Value>().await {
                            Ok(body) if status == StatusCode::OK => Sent::Acked {
                                accepted: body["accepted"].as_u64().unwrap(),
                                replayed: body["replayed"].as_bool().unwrap(),
                            },
                            Ok(body) => Sent::Refused(status, body.to_string()),
                            Err(e) => Sent::Lost(format!("reading the answer: {e}")),
                        }
                    }
                    Err(e) => Sent::Lost(error_chain(&e)),
                };
                in_flight.fetch_sub(1, Ordering::SeqCst);
                let stop = !matches!(sent, Sent::Acked { .. });
                if !stop {
                    acked.fetch_add(1, Ordering::SeqCst);
                }
                outcomes.lock().unwrap().insert(k, sent);
                if stop {
                    return;
                }
            }
        });
    }
    let started = WallClock::now();
    while acked.load(Ordering::SeqCst) < kill_after {
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "ingest too slow:\n{}",
            service.log_text()
        );
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    let in_flight_at_kill = in_flight.load(Ordering::SeqCst);
    service.kill();
    let killed_after_s = started.elapsed().as_secs_f64();
    while let Some(result) = tasks.join_next().await {
        result.unwrap();
    }
    let outcomes = outcomes.lock().unwrap().clone();
    (outcomes, in_flight_at_kill, killed_after_s)
}

async fn kill_during_ingest(backend: Backend) {
    let _serial = serial().await;
    let clock = WallClock::now();
    let database = Database::fresh(backend).await;
    let dir = TempDir::new("alfe_faults_ingest");
    let samples = &span().star_samples;
    let rounds = KILL_AFTER_ACKS.len();
    assert!(samples.len() >= INGEST_BATCH * INGEST_BATCHES * rounds);
    let tag = unique_name("kill");
    // Every batch of every round: distinct ids and distinct samples.
    let all: Vec<(String, Vec<u8>)> = samples
        .chunks(INGEST_BATCH)
        .take(INGEST_BATCHES * rounds)
        .enumerate()
        .map(|(k, chunk)| {
            let id = format!("{tag}-{k:03}");
            let body = star_body(&id, chunk);
            (id, body)
        })
        .collect();
    let config = service_config(&database.url(), 600.0);

    let mut acknowledged = BTreeSet::new();
    let mut report = Vec::new();
    for (round, &kill_after) in KILL_AFTER_ACKS.iter().enumerate() {
        let first = round * INGEST_BATCHES;
        let bodies = Arc::new(all[first..first + INGEST_BATCHES].to_vec());
        let mut service = Service::start(&config, &dir.0, &format!("ingest-{round}")).await;
        let (outcomes, in_flight_at_kill, killed_after_s) =
            ingest_until_killed(&mut service, bodies, kill_after).await;
        let mut lost = Vec::new();
        for (k, sent) in &outcomes {
            match sent {
                Sent::Acked { accepted, replayed } => {
                    assert_eq!(
                        (*accepted, *replayed),
                        (INGEST_BATCH as u64, false),
                        "batch {}",
                        first + k
                    );
                    acknowledged.insert(first + k);
                }
                Sent::Refused(status, body) => {
                    panic!(
                        "batch {} refused with {status} before the kill: {body}",
                        first + k
                    )
                }
                Sent::Lost(why) => lost.push(why.clone()),
            }
        }
        assert!(
            in_flight_at_kill >= 1,
            "round {round}: nothing was in flight when the service was killed"
        );
        eprintln!("round {round}: in-flight requests at the kill failed with {lost:?}");
        report.push(format!(
            "round {round}: killed after {killed_after_s:.2} s with {in_flight_at_kill} in flight, \
             {} acknowledged, {} lost",
            outcomes.len() - lost.len(),
            lost.len()
        ));
    }

    // Restart on the same database.
    let restart = WallClock::now();
    let service = Service::start(&config, &dir.0, "ingest-after").await;
    let client = client();
    let (status, _) = get(&client, &service.url("/readyz")).await;
    assert_eq!(status, StatusCode::OK);
    let restart_s = restart.elapsed().as_secs_f64();

    // Straight from the database: each stored batch has all its samples, and no sample
    // belongs to a batch that is not stored.
    let (batches, counts) = stored_batches(&database).await;
    let stored_ids: BTreeMap<&str, i64> = batches
        .iter()
        .map(|(&seq, id)| (id.as_str(), seq))
        .collect();
    for (seq, n) in &counts {
        assert!(
            batches.contains_key(seq),
            "{n} samples of batch seq {seq}, which is not stored"
        );
    }
    for (id, seq) in &stored_ids {
        assert_eq!(
            counts.get(seq).copied().unwrap_or(0),
            INGEST_BATCH as i64,
            "batch {id} is stored in part"
        );
    }
    let mut present = BTreeSet::new();
    for (k, (id, _)) in all.iter().enumerate() {
        if stored_ids.contains_key(id.as_str()) {
            present.insert(k);
        } else {
            assert!(
                !acknowledged.contains(&k),
                "batch {id} was acknowledged but is not stored"
            );
        }
    }
    assert_eq!(
        present.len(),
        stored_ids.len(),
        "stored batches of no round"
    );
    let committed_unacked = present.difference(&acknowledged).count();

    // Through the API: re-sending every batch replays the stored ones and stores the rest in
    // full, with no duplicates (none of their samples had been stored).
    for (k, (id, body)) in all.iter().enumerate() {
        let response = client
            .post(service.url("/v1/telemetry/star-sensors"))
            .header("content-type", "application/json")
            .body(body.clone())
            .send()
            .await
            .unwrap();
        assert_eq!(response.status(), StatusCode::OK, "batch {id}");
        let answer: Value = response.json().await.unwrap();
        if present.contains(&k) {
            assert_eq!(
                (answer["replayed"].as_bool(), answer["accepted"].as_u64()),
                (Some(true), Some(0)),
                "{id}: {answer}"
            );
        } else {
            assert_eq!(
                (
                    answer["replayed"].as_bool(),
                    answer["accepted"].as_u64(),
                    answer["duplicates"].as_u64()
                ),
                (Some(false), Some(INGEST_BATCH as u64), Some(0)),
                "{id}: {answer}"
            );
        }
    }
    let (batches, counts) = stored_batches(&database).await;
    assert_eq!(batches.len(), all.len());
    assert_eq!(
        counts.values().sum::<i64>(),
        (INGEST_BATCH * all.len()) as i64
    );
    drop(service);
    eprintln!(
        "FAULT kill_during_ingest {backend:?}: {INGEST_TASKS} tasks × {INGEST_BATCH}-sample batches, \
         {rounds} kill rounds of {INGEST_BATCHES} batches; {}; after restart {} batches stored = \
         {} acknowledged + {committed_unacked} committed but unacknowledged, none partial; \
         restart to ready {restart_s:.2} s; test {:.1} s",
        report.join("; "),
        present.len(),
        acknowledged.len(),
        clock.elapsed().as_secs_f64()
    );
    database.drop_it().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_during_concurrent_ingest_on_sqlite() {
    kill_during_ingest(Backend::Sqlite).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_during_concurrent_ingest_on_postgres() {
    kill_during_ingest(Backend::Postgres).await;
}

// ---------------------------------------------------------------------------------------
// 2. PostgreSQL stopped under a running service

/// The directory of `initdb` and `pg_ctl`: `ALFE_TEST_PG_BIN`, else the newest
/// `/usr/lib/postgresql/*/bin` holding them.
fn pg_bin_dir() -> Option<PathBuf> {
    if let Ok(dir) = std::env::var("ALFE_TEST_PG_BIN") {
        let dir = PathBuf::from(dir);
        assert!(
            dir.join("initdb").exists() && dir.join("pg_ctl").exists(),
            "ALFE_TEST_PG_BIN={} holds no initdb and pg_ctl",
            dir.display()
        );
        return Some(dir);
    }
    let mut dirs: Vec<(u32, PathBuf)> = std::fs::read_dir("/usr/lib/postgresql")
        .ok()?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let version = e.file_name().to_str()?.parse::<u32>().ok()?;
            let bin = e.path().join("bin");
            (bin.join("initdb").exists() && bin.join("pg_ctl").exists()).then_some((version, bin))
        })
        .collect();
    dirs.sort();
    dirs.pop().map(|(_, bin)| bin)
}

/// `ALFE_REQUIRE_FAULT_TOOLS=1` (set by `scripts/test.sh`): a fault test whose tools are
/// missing fails instead of skipping.
fn fault_tools_required() -> bool {
    std::env::var("ALFE_REQUIRE_FAULT_TOOLS").is_ok_and(|v| v == "1")
}

/// What a private PostgreSQL cluster needs: the server binaries and, when the tests run as
/// root (PostgreSQL refuses to run as root), `runuser` and a `postgres` OS user to run them
/// as. `None` means skip, after a `SKIPPED test: why` line; a failure instead under
/// `ALFE_REQUIRE_FAULT_TOOLS=1`.
fn private_cluster_tools(test: &str) -> Option<PathBuf> {
    let missing = match pg_bin_dir() {
        None => "no PostgreSQL binaries (initdb, pg_ctl) under /usr/lib/postgresql/*/bin; set \
                 ALFE_TEST_PG_BIN to their directory"
            .to_owned(),
        Some(bin) if !running_as_root() => return Some(bin),
        Some(bin) => {
            let runs_as_postgres = Command::new("runuser")
                .args(["-u", "postgres", "--", "true"])
                .stdin(Stdio::null())
                .output()
                .map(|o| o.status.success());
            match runs_as_postgres {
                Ok(true) => return Some(bin),
                Ok(false) => "running as root, and `runuser -u postgres -- true` fails (no \
                              `postgres` OS user to run the cluster as)"
                    .to_owned(),
                Err(e) => format!("running as root, and `runuser` cannot run: {e}"),
            }
        }
    };
    assert!(
        !fault_tools_required(),
        "{test}: {missing}, and ALFE_REQUIRE_FAULT_TOOLS=1"
    );
    eprintln!("SKIPPED {test}: {missing}");
    None
}

fn running_as_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
        .unwrap_or(false)
}

/// A throwaway PostgreSQL cluster in a temporary directory, on its own port, trust auth.
/// Dropping it stops it (immediate mode) and removes the directory.
struct PrivateCluster {
    bin: PathBuf,
    root: PathBuf,
    port: u16,
    as_root: bool,
}

impl PrivateCluster {
    fn data(&self) -> PathBuf {
        self.root.join("data")
    }

    /// Run a PostgreSQL tool: as the `postgres` OS user when the tests run as root
    /// (PostgreSQL refuses to run as root).
    fn tool(&self, name: &str, args: &[&str]) -> std::process::Output {
        let program = self.bin.join(name);
        let mut command = if self.as_root {
            let mut c = Command::new("runuser");
            c.args(["-u", "postgres", "--"]).arg(&program);
            c
        } else {
            Command::new(&program)
        };
        command
            .args(args)
            .stdin(Stdio::null())
            .output()
            .unwrap_or_else(|e| panic!("running {}: {e}", program.display()))
    }

    fn tool_ok(&self, name: &str, args: &[&str]) {
        let out = self.tool(name, args);
        assert!(
            out.status.success(),
            "{name} {args:?} failed: {}{}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr),
            std::fs::read_to_string(self.root.join("postgres.log")).unwrap_or_default()
        );
    }

    fn init(bin: PathBuf) -> Self {
        let root = PathBuf::from("/tmp").join(unique_name("alfe_pg"));
        std::fs::create_dir_all(&root).unwrap();
        // The server runs as `postgres`; it writes its data, socket and log under here.
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o777)).unwrap();
        let cluster = Self {
            bin,
            port: free_port(),
            root,
            as_root: running_as_root(),
        };
        let data = cluster.data();
        cluster.tool_ok(
            "initdb",
            &[
                "-D",
                data.to_str().unwrap(),
                "-U",
                "postgres",
                "-A",
                "trust",
                "-E",
                "UTF8",
                "--no-sync",
            ],
        );
        cluster
    }

    fn start(&self) {
        let options = format!(
            "-p {} -k {} -c listen_addresses=127.0.0.1 -c fsync=off",
            self.port,
            self.root.display()
        );
        let log = self.root.join("postgres.log");
        self.tool_ok(
            "pg_ctl",
            &[
                "-D",
                self.data().to_str().unwrap(),
                "-l",
                log.to_str().unwrap(),
                "-o",
                &options,
                "-w",
                "-t",
                "60",
                "start",
            ],
        );
    }

    fn stop(&self, mode: &str) {
        self.tool_ok(
            "pg_ctl",
            &[
                "-D",
                self.data().to_str().unwrap(),
                "-m",
                mode,
                "-w",
                "-t",
                "60",
                "stop",
            ],
        );
    }

    fn url(&self) -> String {
        format!("postgres://postgres@127.0.0.1:{}/postgres", self.port)
    }
}

impl Drop for PrivateCluster {
    fn drop(&mut self) {
        let data = self.data();
        let _ = self.tool(
            "pg_ctl",
            &[
                "-D",
                data.to_str().unwrap(),
                "-m",
                "immediate",
                "-w",
                "stop",
            ],
        );
        let _ = std::fs::remove_dir_all(&self.root);
    }
}

/// `/readyz` with the database down answers within this: it gives the database 2 s
/// (`READY_TIMEOUT` in `src/http/ops.rs`), and a readiness probe needs its 503 promptly.
const READYZ_DOWN_BOUND_S: f64 = 2.5;
/// Ingest with the database down waits for the pool's 10 s `acquire_timeout`
/// (`PgStore::connect`) before its 503; this bound leaves it 25 % on a loaded machine.
const INGEST_DOWN_BOUND_S: f64 = 12.5;
/// `/readyz` answers 200 again within this of `pg_ctl start` returning: 7–40 ms measured
/// (RELIABILITY.md §2), polling every 5 ms.
const READYZ_RECOVERY_BOUND_S: f64 = 0.1;

/// Pieces of text that would show a 503's client the database behind it: the driver, the
/// server, the pool, the socket or the server's shutdown message. That detail is for the
/// service log.
const DATABASE_INTERNALS: [&str; 17] = [
    "sqlx",
    "postgres",
    "pg_",
    "connection",
    "pool",
    "refused",
    "socket",
    "tcp",
    "os error",
    "io error",
    "sqlstate",
    "127.0.0.1",
    "timed out",
    "terminating",
    "administrator",
    "shutdown",
    "error returned from database",
];

/// An HTTP answer, read whole: status, `Retry-After` and body.
#[derive(Debug)]
struct Answer {
    status: StatusCode,
    retry_after: Option<String>,
    text: String,
}

impl Answer {
    async fn read(response: reqwest::Response) -> Result<Self, reqwest::Error> {
        let status = response.status();
        let retry_after = response
            .headers()
            .get("retry-after")
            .map(|v| v.to_str().unwrap_or("(not text)").to_owned());
        let text = response.text().await?;
        Ok(Self {
            status,
            retry_after,
            text,
        })
    }
}

/// `response` is a 503 as the service promises it: a positive integer `Retry-After`, the
/// CONTRACT error body with code `unavailable`, and none of [`DATABASE_INTERNALS`] (nor the
/// cluster's `port`) anywhere in the body. Its message.
async fn assert_503(what: &str, response: reqwest::Response, port: u16) -> String {
    assert_503_answer(what, &Answer::read(response).await.unwrap(), port)
}

/// [`assert_503`] of an answer already read.
fn assert_503_answer(what: &str, answer: &Answer, port: u16) -> String {
    let Answer {
        status,
        retry_after,
        text,
    } = answer;
    assert_eq!(*status, StatusCode::SERVICE_UNAVAILABLE, "{what}: {text}");
    let retry_after = retry_after
        .as_deref()
        .unwrap_or_else(|| panic!("{what}: no Retry-After"));
    assert!(
        retry_after.parse::<u32>().is_ok_and(|s| s > 0),
        "{what}: Retry-After {retry_after:?}"
    );
    let answer: Value =
        serde_json::from_str(text).unwrap_or_else(|e| panic!("{what}: {e}: {text}"));
    assert_error_shape(&answer);
    assert_eq!(answer["error"]["code"], "unavailable", "{what}: {answer}");
    let lower = text.to_ascii_lowercase();
    for internal in DATABASE_INTERNALS {
        assert!(
            !lower.contains(internal),
            "{what}: the 503 body shows {internal:?}: {text}"
        );
    }
    assert!(
        !lower.contains(&port.to_string()),
        "{what}: the 503 body shows the database port {port}: {text}"
    );
    answer["error"]["message"].as_str().unwrap().to_owned()
}

/// `GET /readyz` `calls` times with the database down: each a 503 as [`assert_503`] checks,
/// within [`READYZ_DOWN_BOUND_S`]. The seconds each took, and the message.
async fn readyz_while_down(
    client: &reqwest::Client,
    service: &Service,
    port: u16,
    calls: usize,
) -> (Vec<f64>, String) {
    let mut took = Vec::new();
    let mut message = String::new();
    for k in 0..calls {
        let asked = WallClock::now();
        let response = client.get(service.url("/readyz")).send().await.unwrap();
        let seconds = asked.elapsed().as_secs_f64();
        message = assert_503(&format!("/readyz call {k}"), response, port).await;
        assert!(
            seconds <= READYZ_DOWN_BOUND_S,
            "/readyz call {k} took {seconds:.2} s with the database down (bound \
             {READYZ_DOWN_BOUND_S} s)"
        );
        took.push(seconds);
    }
    (took, message)
}

/// After `pg_ctl start`: poll `/readyz` every 5 ms until 200, within
/// [`READYZ_RECOVERY_BOUND_S`]; the seconds it took.
async fn readyz_recovers(client: &reqwest::Client, service: &Service) -> f64 {
    let back = WallClock::now();
    loop {
        let (status, _) = get(client, &service.url("/readyz")).await;
        let seconds = back.elapsed().as_secs_f64();
        if status == StatusCode::OK {
            assert!(
                seconds <= READYZ_RECOVERY_BOUND_S,
                "/readyz took {seconds:.2} s to answer 200 after PostgreSQL restarted (bound \
                 {READYZ_RECOVERY_BOUND_S} s)"
            );
            return seconds;
        }
        assert!(
            seconds < 30.0,
            "/readyz still {status} 30 s after PostgreSQL restarted:\n{}",
            service.log_text()
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

fn seconds_list(took: &[f64]) -> String {
    took.iter()
        .map(|s| format!("{s:.2}"))
        .collect::<Vec<_>>()
        .join(" / ")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_stopped_mid_run() {
    let _serial = serial().await;
    let clock = WallClock::now();
    let Some(bin) = private_cluster_tools("postgres_stopped_mid_run") else {
        return;
    };
    let cluster = PrivateCluster::init(bin);
    cluster.start();
    let dir = TempDir::new("alfe_faults_pgstop");
    let config = service_config(&cluster.url(), 600.0);
    let mut service = Service::start(&config, &dir.0, "pgstop").await;
    let client = client();
    let samples = &span().star_samples;
    let batch = |k: usize| {
        star_body(
            &format!("pgstop-{k}"),
            &samples[k * INGEST_BATCH..(k + 1) * INGEST_BATCH],
        )
    };

    let (status, body) = get(&client, &service.url("/readyz")).await;
    assert_eq!(status, StatusCode::OK, "{body}");
    let ingest_url = service.url("/v1/telemetry/star-sensors");
    let ingest = |body: Vec<u8>| {
        client
            .post(&ingest_url)
            .header("content-type", "application/json")
            .body(body)
            .send()
    };
    let response = ingest(batch(0)).await.unwrap();
    assert_eq!(response.status(), StatusCode::OK);

    // The database goes away.
    cluster.stop("fast");
    let (readyz_s, readyz_message) =
        readyz_while_down(&client, &service, cluster.port, READYZ_CALLS).await;
    let asked = WallClock::now();
    let response = ingest(batch(1)).await.unwrap();
    let ingest_s = asked.elapsed().as_secs_f64();
    let ingest_message = assert_503("ingest", response, cluster.port).await;
    assert!(
        ingest_s <= INGEST_DOWN_BOUND_S,
        "ingest took {ingest_s:.2} s to answer 503 (bound {INGEST_DOWN_BOUND_S} s)"
    );
    assert!(
        service.alive(),
        "the service exited:\n{}",
        service.log_text()
    );
    let (status, _) = get(&client, &service.url("/healthz")).await;
    assert_eq!(status, StatusCode::OK, "healthz while the database is down");

    // The database comes back on the same port; the service recovers without a restart.
    cluster.start();
    let recovered_s = readyz_recovers(&client, &service).await;
    let response = ingest(batch(1)).await.unwrap();
    assert_eq!(response.status(), StatusCode::OK);
    let answer: Value = response.json().await.unwrap();
    assert_eq!(
        (answer["replayed"].as_bool(), answer["accepted"].as_u64()),
        (Some(false), Some(INGEST_BATCH as u64)),
        "{answer}"
    );
    assert!(service.alive());
    eprintln!(
        "FAULT postgres_stopped_mid_run: with PostgreSQL down {READYZ_CALLS} /readyz calls \
         answered 503 in {} s (bound {READYZ_DOWN_BOUND_S} s; {readyz_message:?}), ingest 503 \
         in {ingest_s:.2} s ({ingest_message:?}), both with Retry-After; /readyz 200 again \
         {recovered_s:.3} s after PostgreSQL restarted (bound {READYZ_RECOVERY_BOUND_S} s), \
         ingest then stored {INGEST_BATCH}; test {:.1} s",
        seconds_list(&readyz_s),
        clock.elapsed().as_secs_f64()
    );
    drop(service);
    drop(cluster);
}

/// `/readyz` calls timed during each outage.
const READYZ_CALLS: usize = 5;

/// The batch stopped mid-transaction: the route's largest (`max_batch_samples`), so that its
/// transaction lasts long enough to be caught.
const BIG_BATCH: usize = 100_000;

/// What the stopped batch's POST came to.
#[derive(Debug)]
enum BigAnswer {
    Answered(Answer),
    Lost(String),
}

/// The batch's transaction as `pg_stat_activity` showed it: backend pid, state, the
/// statement's start, the transaction's age (s) and whether it has written (an xid).
type Activity = (i32, String, String, f64, bool);

/// Watch `pg_stat_activity` of `cluster` until a client backend is running the star
/// `COPY`, then stop the cluster with `pg_ctl stop -m mode` right away. What was seen, how
/// many polls it took, and the seconds from seeing it to `pg_ctl` returning.
async fn stop_during_copy(
    cluster: &PrivateCluster,
    mode: &str,
    post: &tokio::task::JoinHandle<(BigAnswer, f64)>,
) -> (Activity, usize, f64) {
    let mut monitor = sqlx::PgConnection::connect(&cluster.url()).await.unwrap();
    let started = WallClock::now();
    let mut polls = 0;
    let seen = loop {
        polls += 1;
        let rows: Vec<Activity> = sqlx::query_as(
            "SELECT pid, state, left(query, 40), \
               extract(epoch FROM clock_timestamp() - xact_start)::float8, \
               backend_xid IS NOT NULL \
             FROM pg_stat_activity \
             WHERE backend_type = 'client backend' AND pid <> pg_backend_pid() \
               AND state = 'active' AND query LIKE 'COPY star_samples%'",
        )
        .fetch_all(&mut monitor)
        .await
        .unwrap();
        if let Some(row) = rows.into_iter().next() {
            break row;
        }
        assert!(
            !post.is_finished(),
            "the batch was answered before its COPY was seen ({polls} polls)"
        );
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "no COPY of the batch within 60 s"
        );
    };
    let seen_at = WallClock::now();
    cluster.stop(mode);
    let stop_s = seen_at.elapsed().as_secs_f64();
    drop(monitor);
    (seen, polls, stop_s)
}

/// How many of `samples` are stored (by their key, `(sensor, t)`; the sensor code as the
/// schema stores it, 1 to 3), and how many batch rows are named `batch_id`.
async fn stored_of(url: &str, samples: &[alfe::domain::StarSample], batch_id: &str) -> (i64, i64) {
    let sensors: Vec<i16> = samples
        .iter()
        .map(|s| s.sensor.index() as i16 + 1)
        .collect();
    let times: Vec<i64> = samples.iter().map(|s| s.t.tai_nanos()).collect();
    let mut db = sqlx::PgConnection::connect(url).await.unwrap();
    let (stored,): (i64,) = sqlx::query_as(
        "SELECT count(*) FROM UNNEST($1::smallint[], $2::bigint[]) AS k(sensor, t) \
         JOIN star_samples s ON s.sensor = k.sensor AND s.t = k.t",
    )
    .bind(&sensors)
    .bind(&times)
    .fetch_one(&mut db)
    .await
    .unwrap();
    let (batches,): (i64,) = sqlx::query_as("SELECT count(*) FROM batches WHERE batch_id = $1")
        .bind(batch_id)
        .fetch_one(&mut db)
        .await
        .unwrap();
    let _ = db.close().await;
    (stored, batches)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_stopped_inside_an_ingest_transaction() {
    let _serial = serial().await;
    let clock = WallClock::now();
    let Some(bin) = private_cluster_tools("postgres_stopped_inside_an_ingest_transaction") else {
        return;
    };
    let cluster = PrivateCluster::init(bin);
    cluster.start();
    let dir = TempDir::new("alfe_faults_pgtx");
    let config = service_config(&cluster.url(), 600.0);
    assert!(config.server.max_batch_samples >= BIG_BATCH);
    let mut service = Service::start(&config, &dir.0, "pgtx").await;
    let client = client();
    let samples = &span().star_samples;
    let ingest_url = service.url("/v1/telemetry/star-sensors");
    // A small batch first: the pool is connected and the day's partition exists.
    let response = client
        .post(&ingest_url)
        .header("content-type", "application/json")
        .body(star_body("pgtx-warm", &samples[..INGEST_BATCH]))
        .send()
        .await
        .unwrap();
    assert_eq!(response.status(), StatusCode::OK);

    let mut report = Vec::new();
    for (round, mode) in ["immediate", "fast"].into_iter().enumerate() {
        let chunk =
            &samples[INGEST_BATCH + round * BIG_BATCH..INGEST_BATCH + (round + 1) * BIG_BATCH];
        let batch_id = format!("pgtx-{mode}");
        let body = star_body(&batch_id, chunk);
        assert_eq!(stored_of(&cluster.url(), chunk, &batch_id).await, (0, 0));

        let post = {
            let (client, url, body) = (client.clone(), ingest_url.clone(), body.clone());
            tokio::spawn(async move {
                let sent = WallClock::now();
                let answer = match client
                    .post(&url)
                    .header("content-type", "application/json")
                    .body(body)
                    .send()
                    .await
                {
                    Ok(response) => match Answer::read(response).await {
                        Ok(answer) => BigAnswer::Answered(answer),
                        Err(e) => BigAnswer::Lost(format!("reading the answer: {e}")),
                    },
                    Err(e) => BigAnswer::Lost(error_chain(&e)),
                };
                (answer, sent.elapsed().as_secs_f64())
            })
        };
        let (seen, polls, stop_s) = stop_during_copy(&cluster, mode, &post).await;
        let (answer, answered_s) = post.await.unwrap();
        let outcome = match &answer {
            BigAnswer::Answered(answer) => {
                assert_ne!(
                    answer.status,
                    StatusCode::OK,
                    "{mode}: the batch was acknowledged though PostgreSQL stopped inside its \
                     transaction: {}",
                    answer.text
                );
                let message =
                    assert_503_answer(&format!("{mode}: the stopped batch"), answer, cluster.port);
                format!("{} {message:?}", answer.status)
            }
            BigAnswer::Lost(why) => format!("connection lost ({why})"),
        };
        assert!(
            service.alive(),
            "{mode}: the service exited:\n{}",
            service.log_text()
        );
        let (readyz_s, _) = readyz_while_down(&client, &service, cluster.port, 1).await;

        cluster.start();
        let recovered_s = readyz_recovers(&client, &service).await;
        // All or nothing: no sample of the batch, and no batch row, survived the stop.
        let (stored, rows) = stored_of(&cluster.url(), chunk, &batch_id).await;
        assert_eq!(
            (stored, rows),
            (0, 0),
            "{mode}: after the stop, {stored} of the batch's samples and {rows} batch rows are stored"
        );
        // Sent again, the batch is stored in full.
        let resent = WallClock::now();
        let response = client
            .post(&ingest_url)
            .header("content-type", "application/json")
            .body(body)
            .send()
            .await
            .unwrap();
        assert_eq!(
            response.status(),
            StatusCode::OK,
            "{mode}: the re-sent batch"
        );
        let answer: Value = response.json().await.unwrap();
        let resent_s = resent.elapsed().as_secs_f64();
        assert_eq!(
            (
                answer["replayed"].as_bool(),
                answer["accepted"].as_u64(),
                answer["duplicates"].as_u64()
            ),
            (Some(false), Some(BIG_BATCH as u64), Some(0)),
            "{mode}: {answer}"
        );
        assert_eq!(
            stored_of(&cluster.url(), chunk, &batch_id).await,
            (BIG_BATCH as i64, 1)
        );
        let (pid, state, statement, xact_age_s, wrote) = seen;
        report.push(format!(
            "-m {mode}: after {polls} polls saw backend {pid} {state} {statement:?} in a \
             transaction {xact_age_s:.3} s old (xid assigned: {wrote}); pg_ctl stop returned \
             {stop_s:.3} s later; the POST ended {answered_s:.2} s after it was sent: \
             {outcome}; /readyz 503 in {} s; /readyz 200 {recovered_s:.3} s after restart; 0 of \
             the batch stored, re-sent: accepted {BIG_BATCH} in {resent_s:.2} s",
            seconds_list(&readyz_s)
        ));
    }
    eprintln!(
        "FAULT postgres_stopped_inside_an_ingest_transaction: {BIG_BATCH}-sample batches; {}; \
         test {:.1} s",
        report.join("; "),
        clock.elapsed().as_secs_f64()
    );
    drop(service);
    drop(cluster);
}

// ---------------------------------------------------------------------------------------
// 3 and 4. Recalibration jobs

/// Ingest `CALIBRATION_HOURS` of telemetry through the storage layer (setup, not the
/// fault under test).
async fn ingest_span(url: &str) {
    let store = alfe::storage::connect(url).await.unwrap();
    let tag = unique_name("cal");
    let s = span();
    for (k, chunk) in s.orbit_samples.chunks(10_000).enumerate() {
        store
            .ingest_orbit_batch(Batch::new(&format!("{tag}-orbit-{k}"), chunk))
            .await
            .unwrap();
    }
    for (k, chunk) in s.star_samples.chunks(10_000).enumerate() {
        store
            .ingest_star_batch(Batch::new(&format!("{tag}-star-{k}"), chunk))
            .await
            .unwrap();
    }
}

async fn job(client: &reqwest::Client, service: &Service, id: &str) -> Value {
    let (status, job) = get(
        client,
        &service.url(&format!("/v1/admin/recalibrations/{id}")),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{job}");
    job
}

async fn wait_job(
    client: &reqwest::Client,
    service: &Service,
    id: &str,
    until: &[&str],
    timeout: Duration,
    poll: Duration,
) -> Value {
    let deadline = WallClock::now() + timeout;
    loop {
        let job = job(client, service, id).await;
        let status = job["status"].as_str().unwrap();
        if until.contains(&status) {
            return job;
        }
        assert_ne!(status, "failed", "{job}");
        assert!(
            WallClock::now() < deadline,
            "job {id} still {status} after {timeout:?}: {job}\n{}",
            service.log_text()
        );
        tokio::time::sleep(poll).await;
    }
}

/// Every model version of `pair`, as `GET /v1/models` lists them.
async fn models(client: &reqwest::Client, service: &Service, pair: Pair) -> Vec<Value> {
    let (status, models) = get(client, &service.url(&format!("/v1/models?pair={pair}"))).await;
    assert_eq!(status, StatusCode::OK, "{models}");
    models.as_array().unwrap().clone()
}

/// The job's worker as stored (the API does not expose it).
async fn job_workers(url: &str) -> BTreeMap<i64, (String, i64, Option<String>)> {
    let mut db = sqlx::PgConnection::connect(url).await.unwrap();
    let rows: Vec<(i64, String, i64, Option<String>)> =
        sqlx::query_as("SELECT id, status, attempts, worker FROM recalibration_jobs")
            .fetch_all(&mut db)
            .await
            .unwrap();
    let _ = db.close().await;
    rows.into_iter()
        .map(|(id, status, attempts, worker)| (id, (status, attempts, worker)))
        .collect()
}

/// A worker id names its process: `{host}-{pid}-{start}`.
fn worker_pid(worker: &str) -> Option<u32> {
    worker.rsplit('-').nth(1)?.parse().ok()
}

/// Until `service`'s /metrics records one job's load phase (polled every 5 ms).
async fn wait_loaded(client: &reqwest::Client, service: &Service, timeout: Duration) {
    let deadline = WallClock::now() + timeout;
    loop {
        let metrics = client
            .get(service.url("/metrics"))
            .bearer_auth(ADMIN_TOKEN)
            .send()
            .await
            .unwrap()
            .text()
            .await
            .unwrap();
        if metrics
            .lines()
            .any(|line| line == r#"alfe_job_phase_seconds_count{phase="load"} 1"#)
        {
            return;
        }
        assert!(
            WallClock::now() < deadline,
            "no load phase recorded: {metrics}"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// The job lease for the crash test: short, so the restarted worker reclaims soon.
const SHORT_LEASE_S: f64 = 3.0;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn worker_killed_mid_recalibration() {
    let _serial = serial().await;
    let clock = WallClock::now();
    let database = Database::fresh(Backend::Postgres).await;
    let url = database.url();
    ingest_span(&url).await;
    let setup_s = clock.elapsed().as_secs_f64();
    let dir = TempDir::new("alfe_faults_job");
    let config = service_config(&url, SHORT_LEASE_S);
    let mut first = Service::start(&config, &dir.0, "job-a").await;
    let client = client();
    let window_end = start().plus_seconds(CALIBRATION_HOURS * 3600.0);
    let (status, queued) = post(
        &client,
        &first.url("/v1/admin/recalibrations"),
        &json!({"start": start().to_string(), "end": window_end.to_string()}),
    )
    .await;
    assert_eq!(status, StatusCode::ACCEPTED, "{queued}");
    let id = queued["job_id"].as_str().unwrap().to_owned();
    let running = wait_job(
        &client,
        &first,
        &id,
        &["running", "succeeded"],
        Duration::from_secs(30),
        Duration::from_millis(20),
    )
    .await;
    assert_eq!(running["status"], "running", "{running}");
    // Kill the worker inside the calibration itself: once its load phase is on record in
    // /metrics, it is fitting. A fixed sleep would miss the job on a fast enough machine.
    wait_loaded(&client, &first, Duration::from_secs(30)).await;
    let first_pid = first.pid();
    first.kill();
    let killed = WallClock::now();

    let jobs = job_workers(&url).await;
    let (status, attempts, worker) = jobs[&id.parse::<i64>().unwrap()].clone();
    assert_eq!(
        (status.as_str(), attempts),
        ("running", 1),
        "the job had finished before the kill"
    );
    assert_eq!(worker.as_deref().and_then(worker_pid), Some(first_pid));

    let second = Service::start(&config, &dir.0, "job-b").await;
    let restarted_s = killed.elapsed().as_secs_f64();
    let done = wait_job(
        &client,
        &second,
        &id,
        &["succeeded"],
        Duration::from_secs(90),
        Duration::from_millis(100),
    )
    .await;
    let recovered_s = killed.elapsed().as_secs_f64();
    assert_eq!(done["attempts"], 2, "{done}");
    let jobs = job_workers(&url).await;
    let (_, _, worker) = &jobs[&id.parse::<i64>().unwrap()];
    assert_eq!(worker.as_deref().and_then(worker_pid), Some(second.pid()));

    // Exactly one installation version and one model version per pair for the window.
    let (status, installations) = get(&client, &second.url("/v1/installations")).await;
    assert_eq!(status, StatusCode::OK);
    let installations = installations.as_array().unwrap();
    assert_eq!(installations.len(), 1, "{installations:?}");
    assert_eq!(done["installation_version"], installations[0]["id"]);
    let mut model_ids = BTreeSet::new();
    for pair in Pair::NON_REFERENCE {
        let models = models(&client, &second, pair).await;
        assert_eq!(models.len(), 1, "{pair}: {models:?}");
        model_ids.insert(models[0]["id"].as_str().unwrap().to_owned());
    }
    let job_models: BTreeSet<String> = done["model_versions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap().to_owned())
        .collect();
    assert_eq!(job_models, model_ids);
    // The recovered service compensates with the new versions.
    let epoch = span()
        .truth
        .iter()
        .skip(span().truth.len() / 2)
        .find(|e| e.all_valid() && !e.in_gap)
        .unwrap();
    let probe = json!({"pair": "ss12", "t": epoch.t.to_string(), "arg_lat_deg": epoch.arg_lat_deg});
    let deadline = WallClock::now() + Duration::from_secs(15);
    let compensated = loop {
        let (status, body) = post(&client, &second.url("/v1/attitude/compensate"), &probe).await;
        if status == StatusCode::OK {
            break body;
        }
        assert!(WallClock::now() < deadline, "compensation: {status} {body}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert_eq!(
        compensated["installation_version"],
        done["installation_version"]
    );
    assert!(
        model_ids.contains(compensated["model_version"].as_str().unwrap()),
        "{compensated}"
    );
    for line in std::fs::read_to_string(&second.log)
        .unwrap_or_default()
        .lines()
    {
        if line.contains("recalibration") {
            eprintln!("job-b: {line}");
        }
    }
    // No second job appeared for the window.
    let (_, jobs) = get(&client, &second.url("/v1/admin/recalibrations")).await;
    assert_eq!(jobs.as_array().unwrap().len(), 1, "{jobs}");
    drop(second);
    eprintln!(
        "FAULT worker_killed_mid_recalibration: {CALIBRATION_HOURS} h window, lease \
         {SHORT_LEASE_S} s; killed while running (attempt 1); restarted service serving after \
         {restarted_s:.2} s; job succeeded on attempt 2, {recovered_s:.1} s after the kill; \
         1 installation + 1 model per pair; setup {setup_s:.1} s, test {:.1} s",
        clock.elapsed().as_secs_f64()
    );
    database.drop_it().await;
}

/// Windows of the two-instance test: distinct, each a few orbits long.
const TWO_INSTANCE_JOBS: usize = 6;
const TWO_INSTANCE_WINDOW_H: f64 = 6.0;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_instances_run_each_job_once() {
    let _serial = serial().await;
    let clock = WallClock::now();
    let database = Database::fresh(Backend::Postgres).await;
    let url = database.url();
    ingest_span(&url).await;
    let setup_s = clock.elapsed().as_secs_f64();
    let dir = TempDir::new("alfe_faults_two");
    let config = service_config(&url, 60.0);
    let a = Service::start(&config, &dir.0, "two-a").await;
    let b = Service::start(&config, &dir.0, "two-b").await;
    let client = client();
    let step_h = (CALIBRATION_HOURS - TWO_INSTANCE_WINDOW_H) / (TWO_INSTANCE_JOBS - 1) as f64;
    let mut ids = Vec::new();
    let queued_at = WallClock::now();
    for k in 0..TWO_INSTANCE_JOBS {
        let window_start = start().plus_seconds(k as f64 * step_h * 3600.0);
        let window_end = window_start.plus_seconds(TWO_INSTANCE_WINDOW_H * 3600.0);
        let via = if k % 2 == 0 { &a } else { &b };
        let (status, queued) = post(
            &client,
            &via.url("/v1/admin/recalibrations"),
            &json!({"start": window_start.to_string(), "end": window_end.to_string()}),
        )
        .await;
        assert_eq!(status, StatusCode::ACCEPTED, "{queued}");
        ids.push(queued["job_id"].as_str().unwrap().to_owned());
    }
    let mut done = Vec::new();
    for id in &ids {
        done.push(
            wait_job(
                &client,
                &a,
                id,
                &["succeeded"],
                Duration::from_secs(100),
                Duration::from_millis(100),
            )
            .await,
        );
    }
    let all_done_s = queued_at.elapsed().as_secs_f64();

    // Each job ran once: one claim, its own installation and one model per pair.
    for job in &done {
        assert_eq!(job["attempts"], 1, "{job}");
        assert_eq!(job["model_versions"].as_array().unwrap().len(), 2, "{job}");
    }
    let (_, installations) = get(&client, &b.url("/v1/installations")).await;
    let installations = installations.as_array().unwrap();
    assert_eq!(installations.len(), TWO_INSTANCE_JOBS, "{installations:?}");
    let job_installations: BTreeSet<&str> = done
        .iter()
        .map(|j| j["installation_version"].as_str().unwrap())
        .collect();
    assert_eq!(job_installations.len(), TWO_INSTANCE_JOBS);
    for pair in Pair::NON_REFERENCE {
        let models = models(&client, &b, pair).await;
        assert_eq!(models.len(), TWO_INSTANCE_JOBS, "{pair}: {models:?}");
        let windows: BTreeSet<(&str, &str)> = models
            .iter()
            .map(|m| {
                (
                    m["window_start"].as_str().unwrap(),
                    m["window_end"].as_str().unwrap(),
                )
            })
            .collect();
        assert_eq!(
            windows.len(),
            TWO_INSTANCE_JOBS,
            "{pair}: one model per window"
        );
    }

    // Both instances' workers claimed.
    let workers = job_workers(&url).await;
    let mut per_instance: BTreeMap<u32, usize> = BTreeMap::new();
    for (status, _, worker) in workers.values() {
        assert_eq!(status, "succeeded");
        let pid = worker.as_deref().and_then(worker_pid).unwrap();
        *per_instance.entry(pid).or_default() += 1;
    }
    assert_eq!(
        per_instance.keys().copied().collect::<BTreeSet<_>>(),
        BTreeSet::from([a.pid(), b.pid()]),
        "jobs per instance pid: {per_instance:?}"
    );
    let claims = |s: &Service| {
        std::fs::read_to_string(&s.log)
            .unwrap_or_default()
            .matches("claimed recalibration")
            .count()
    };
    let (claims_a, claims_b) = (claims(&a), claims(&b));
    assert_eq!(claims_a + claims_b, TWO_INSTANCE_JOBS, "claims logged");
    drop((a, b));
    eprintln!(
        "FAULT two_instances_run_each_job_once: {TWO_INSTANCE_JOBS} jobs of {TWO_INSTANCE_WINDOW_H} h \
         windows; instance A claimed {claims_a}, B {claims_b}; all succeeded once (attempts 1) \
         {all_done_s:.1} s after queueing; {TWO_INSTANCE_JOBS} installations, {TWO_INSTANCE_JOBS} \
         models per pair; setup {setup_s:.1} s, test {:.1} s",
        clock.elapsed().as_secs_f64()
    );
    database.drop_it().await;
}

// ---------------------------------------------------------------------------------------
// 5. No secrets in the logs

/// `url` with `password` added to its user, when it names a user and no password yet.
fn with_password(url: &str, password: &str) -> Option<String> {
    let (scheme, rest) = url.split_once("://")?;
    let (user, host) = rest.split_once('@')?;
    (!user.contains(':')).then(|| format!("{scheme}://{user}:{password}@{host}"))
}

/// The password of `url`'s user, if it has one.
fn password_of(url: &str) -> Option<String> {
    let (_, rest) = url.split_once("://")?;
    let (user, _) = rest.split_once('@')?;
    let (_, password) = user.split_once(':')?;
    Some(password.to_owned())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_token_or_password_reaches_the_logs() {
    let _serial = serial().await;
    let database = Database::fresh(Backend::Postgres).await;
    // The URL's own password is the secret to look for; without one (trust authentication,
    // which ignores a password) the service runs with a made-up one in its URL.
    let (url, db_password) = match password_of(&database.url()) {
        Some(password) => (database.url(), password),
        None => {
            let password = unique_name("dbpass");
            let url = with_password(&database.url(), &password)
                .expect("ALFE_TEST_POSTGRES_URL names a user");
            (url, password)
        }
    };
    let admin_token = unique_name("admintok");
    let ingest_token = unique_name("ingesttok");
    let read_token = unique_name("readtok");
    let wrong_token = unique_name("wrongtok");
    let query_secret = unique_name("querytok");
    let mut config = service_config(&url, 60.0);
    config.auth.admin_token = admin_token.clone();
    config.auth.ingest_token = ingest_token.clone();
    config.auth.read_token = read_token.clone();
    let dir = TempDir::new("alfe_faults_logs");
    let service = Service::start_logging(&config, &dir.0, "logs", "trace").await;
    let client = client();
    let send = async |method: reqwest::Method, path: &str, token: &str, body: Option<Vec<u8>>| {
        let mut request = client
            .request(method, service.url(path))
            .bearer_auth(token)
            .header("content-type", "application/json");
        if let Some(body) = body {
            request = request.body(body);
        }
        request.send().await.unwrap().status()
    };

    let batch = star_body("logs-batch", &span().star_samples[..300]);
    let recalibration = serde_json::to_vec(&json!({
        "start": start().to_string(),
        "end": start().plus_seconds(3600.0).to_string(),
    }))
    .unwrap();
    use reqwest::Method;
    let answers = [
        send(Method::GET, "/v1/models", &read_token, None).await,
        send(Method::GET, "/v1/models", &wrong_token, None).await,
        send(
            Method::GET,
            &format!("/v1/models?access_token={query_secret}"),
            &admin_token,
            None,
        )
        .await,
        send(
            Method::POST,
            "/v1/telemetry/star-sensors",
            &read_token,
            Some(batch.clone()),
        )
        .await,
        send(
            Method::POST,
            "/v1/telemetry/star-sensors",
            &ingest_token,
            Some(batch),
        )
        .await,
        send(
            Method::POST,
            "/v1/admin/recalibrations",
            &read_token,
            Some(recalibration.clone()),
        )
        .await,
        send(
            Method::POST,
            "/v1/admin/recalibrations",
            &admin_token,
            Some(recalibration),
        )
        .await,
        send(Method::GET, "/v1/installations", &wrong_token, None).await,
    ];
    use StatusCode as S;
    assert_eq!(
        answers,
        [
            S::OK,
            S::UNAUTHORIZED,
            S::OK,
            S::FORBIDDEN,
            S::OK,
            S::FORBIDDEN,
            S::ACCEPTED,
            S::UNAUTHORIZED
        ]
    );
    drop(service);

    let log = std::fs::read_to_string(dir.0.join("logs.log")).unwrap();
    // The log is the verbose one: requests, the database driver and the job are in it.
    for expected in [
        "alfe serving",
        "/v1/models",
        "/v1/admin/recalibrations",
        "request",
        "sqlx",
        // The token's name, never the token, in the request's span.
        "caller=",
    ] {
        assert!(log.contains(expected), "the trace log lacks {expected:?}");
    }
    for secret in [
        &db_password,
        &admin_token,
        &ingest_token,
        &read_token,
        &wrong_token,
        &query_secret,
    ] {
        if let Some(line) = log.lines().find(|l| l.contains(secret.as_str())) {
            panic!("a secret is in the log: {line}");
        }
    }
    assert!(
        !log.to_ascii_lowercase().contains("bearer "),
        "an Authorization header is in the log"
    );
    eprintln!(
        "FAULT no_token_or_password_reaches_the_logs: {} lines, {} bytes of trace log; none of 5 \
         secrets in it",
        log.lines().count(),
        log.len()
    );
    database.drop_it().await;
}
