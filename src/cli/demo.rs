//! `alfe demo`: the whole chain on simulated data, in one process, through the real
//! service over loopback HTTP.
//!
//! simulate → batch files → `alfe ingest`'s client → recalibration job on the first day →
//! compensation of the hold-out → geolocation of simulated check points, and the paper's
//! Tables 5–7 before and after.
//!
//! The service is the real one (`App`, the router, the job worker, SQLite in the data
//! directory) started on `127.0.0.1:0`, and every step goes through its HTTP API with the
//! same client operators use, so the demo is also a smoke test of a deployment. Only the
//! mode-difference table is computed here, with the installation and model versions the
//! service calibrated (`GET /v1/installations`, `/v1/models/{id}`), because the service
//! has no route that re-solves the ground-installation ("raw") attitudes.

use std::fmt::{self, Write as _};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant as Clock};

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use nalgebra::{Quaternion, Rotation3, UnitQuaternion};
use serde_json::json;

use super::client::Client;
use super::ingest::{IngestOptions, IngestSummary, discover, ingest};
use crate::checkpoints::{check_points, usable_epochs};
use crate::config::Config;
use crate::domain::calibration::mode_difference_rms;
use crate::domain::geolocation::AccuracyStats;
use crate::domain::orbit::OrbitTrack;
use crate::domain::rotation::YawRollPitch;
use crate::domain::simulator::{Simulator, SimulatorConfig};
use crate::domain::telemetry::AlignedTelemetry;
use crate::domain::{Pair, PerModelPair, StarSample};
use crate::http::admin::JobDto;
use crate::http::attitude::CompensationBatchDto;
use crate::http::geolocation::{AccuracyResponseDto, AccuracyStatsDto};
use crate::http::models::{InstallationSummary, ModelDetail, ModelSummary};
use crate::report::{SimulationManifest, config_for};
use crate::serve::Background;
use crate::storage::JobStatus;
use crate::storage::ModelId;
use crate::wire::QuaternionDto;

/// Ground sample distance of the check-point errors, m (705 km · 2e-5 / 0.7).
pub const GSD_M: f64 = 20.0;

#[derive(Debug, Clone)]
pub struct DemoOptions {
    pub hours: f64,
    /// Hours from the start the service calibrates on; the rest is the hold-out.
    pub calibration_hours: f64,
    pub seed: u64,
    /// Check points per pair.
    pub check_points: usize,
    /// Kept after the run when given; a fresh temporary directory (removed) otherwise.
    pub data_dir: Option<PathBuf>,
    pub concurrency: usize,
    pub progress: bool,
}

impl DemoOptions {
    /// The calibration span when none is given: the first day when there are at least two
    /// hours after it, else three quarters of the run.
    pub fn default_calibration_hours(hours: f64) -> f64 {
        if hours >= 26.0 { 24.0 } else { 0.75 * hours }
    }
}

/// Mode difference RMS of one non-reference pair against ss23, arcsec (Table 5).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModeDifferenceRow {
    pub raw: YawRollPitch,
    pub installed: YawRollPitch,
    pub compensated: YawRollPitch,
}

/// Geolocation accuracy of one pair's simulated images, pixels (Tables 6–7).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AccuracyRow {
    pub pair: Pair,
    pub initial: AccuracyStats,
    pub compensated: AccuracyStats,
}

/// What the demo measured.
#[derive(Debug, Clone)]
pub struct DemoReport {
    pub hours: f64,
    pub calibration_hours: f64,
    pub seed: u64,
    pub data_dir: PathBuf,
    pub ingest: IngestSummary,
    pub installation_version: String,
    pub model_versions: PerModelPair<String>,
    pub model_family: String,
    pub holdout_epochs: usize,
    pub table5: PerModelPair<ModeDifferenceRow>,
    /// Hold-out epochs compensated through `POST /v1/attitude/compensate`, and the RMS of
    /// the LFE the service applied, per non-reference pair.
    pub compensated: PerModelPair<(usize, YawRollPitch)>,
    pub accuracy: Vec<AccuracyRow>,
    pub steps: Vec<(String, Duration)>,
}

/// Removes a temporary data directory when dropped.
struct TempDir(Option<PathBuf>);

impl Drop for TempDir {
    fn drop(&mut self) {
        if let Some(dir) = self.0.take() {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}

fn spinner(enabled: bool, message: String) -> ProgressBar {
    if !enabled {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::with_draw_target(None, ProgressDrawTarget::stderr());
    bar.set_style(
        ProgressStyle::with_template("{spinner} {msg} ({elapsed})").expect("a valid template"),
    );
    bar.set_message(message);
    bar.enable_steady_tick(Duration::from_millis(120));
    bar
}

/// Step bookkeeping: a line on stderr per finished step.
struct Steps {
    done: Vec<(String, Duration)>,
    total: usize,
    progress: bool,
}

impl Steps {
    fn begin(&self, what: &str) -> (ProgressBar, Clock) {
        let n = self.done.len() + 1;
        (
            spinner(self.progress, format!("[{n}/{}] {what}", self.total)),
            Clock::now(),
        )
    }

    fn end(&mut self, bar: ProgressBar, started: Clock, what: String) {
        bar.finish_and_clear();
        let elapsed = started.elapsed();
        eprintln!(
            "[{}/{}] {what} ({:.1} s)",
            self.done.len() + 1,
            self.total,
            elapsed.as_secs_f64()
        );
        self.done.push((what, elapsed));
    }
}

fn stats(dto: AccuracyStatsDto) -> AccuracyStats {
    AccuracyStats {
        d_x: dto.d_x,
        d_y: dto.d_y,
        d_xy: dto.d_xy,
        m_x: dto.m_x,
        m_y: dto.m_y,
        m_xy: dto.m_xy,
        n: dto.n,
    }
}

fn rotation(q: QuaternionDto) -> Rotation3<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(q.w, q.x, q.y, q.z)).to_rotation_matrix()
}

/// Queue a recalibration and follow it to the end; the finished job.
async fn recalibrate(
    client: &Client,
    start: crate::domain::Instant,
    end: crate::domain::Instant,
) -> anyhow::Result<JobDto> {
    let job: JobDto = client
        .post_json(
            "/v1/admin/recalibrations",
            &json!({"start": start.to_string(), "end": end.to_string()}),
        )
        .await
        .context("queueing the recalibration")?;
    let id = job.job_id;
    let deadline = Clock::now() + Duration::from_secs(1800);
    loop {
        let job: JobDto = client
            .get_json(&format!("/v1/admin/recalibrations/{id}"), &[])
            .await
            .with_context(|| format!("following recalibration job {id}"))?;
        match job.status {
            JobStatus::Succeeded => return Ok(job),
            JobStatus::Failed => bail!(
                "recalibration job {id} failed: {}",
                job.error.as_deref().unwrap_or("(no reason given)")
            ),
            status if Clock::now() > deadline => {
                bail!("recalibration job {id} is still {}", status.as_str())
            }
            _ => tokio::time::sleep(Duration::from_millis(200)).await,
        }
    }
}

/// Run the demo.
pub async fn run(options: &DemoOptions) -> anyhow::Result<DemoReport> {
    let hours = options.hours;
    let calibration_hours = options.calibration_hours;
    anyhow::ensure!(
        hours.is_finite() && hours > 0.0,
        "--hours must be a positive number"
    );
    anyhow::ensure!(
        calibration_hours >= 3.0 && calibration_hours + 0.5 <= hours,
        "--calibration-hours must be at least 3 h (two orbits and more) and leave at least \
         half an hour of hold-out in --hours; got {calibration_hours} of {hours}"
    );
    let (data_dir, _cleanup) = match &options.data_dir {
        Some(dir) => (dir.clone(), TempDir(None)),
        None => {
            let nanos = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap_or_default()
                .as_nanos();
            let dir = std::env::temp_dir().join(format!(
                "alfe-demo-{}-{}",
                std::process::id(),
                nanos % 1_000_000_000
            ));
            (dir.clone(), TempDir(Some(dir)))
        }
    };
    let batches = data_dir.join("batches");
    std::fs::create_dir_all(&batches).with_context(|| format!("creating {}", batches.display()))?;
    let mut steps = Steps {
        done: Vec::new(),
        total: 6,
        progress: options.progress,
    };

    // 1. Simulate, and write the batch files `alfe simulate` would.
    let what = format!(
        "simulating {hours} h of GF-5B-like telemetry (seed {})",
        options.seed
    );
    let (bar, started) = steps.begin(&what);
    let simulator_config = SimulatorConfig {
        seed: options.seed,
        ..SimulatorConfig::default()
    };
    let start = simulator_config.reference_epoch;
    let manifest = SimulationManifest {
        simulator: simulator_config,
        start,
        hours,
    };
    let dir = batches.clone();
    let (simulator, span, files) = tokio::task::spawn_blocking(move || {
        let simulator = manifest.simulator()?;
        let span = simulator.run(start, hours * 3600.0);
        let tag = format!(
            "demo{}-{}",
            manifest.simulator.seed,
            start.tai_nanos() / 1_000_000_000
        );
        let files =
            crate::files::write_batches(&dir, &tag, &span.star_samples, &span.orbit_samples)?;
        crate::files::write_json(&dir.join("simulation.json"), &manifest)?;
        anyhow::Ok((simulator, span, files))
    })
    .await
    .context("the simulation task")??;
    steps.end(
        bar,
        started,
        format!(
            "simulated {hours} h: {} star-sensor and {} orbit samples in {files} batch files under {}",
            span.star_samples.len(),
            span.orbit_samples.len(),
            batches.display()
        ),
    );

    // 2. The service, on SQLite in the data directory.
    let (bar, started) = steps.begin("starting the service");
    let mut config = config_for(&simulator);
    let db = data_dir.join("alfe.db");
    config.database.url = format!("sqlite://{}?mode=rwc", db.display());
    config.server.listen = "127.0.0.1:0".into();
    config.auth.admin_token = format!("demo-{}", std::process::id());
    config.jobs.poll_interval_s = 0.2;
    config.compensation.catalog_refresh_s = 0.5;
    std::fs::write(data_dir.join("alfe.toml"), config.to_toml()).context("writing alfe.toml")?;
    let service = Background::start(config.clone()).await?;
    let client = Client::new(&service.base, Some(config.auth.admin_token.clone()))?;
    steps.end(
        bar,
        started,
        format!("service on {} with {}", service.base, config.database.url),
    );

    let result = chain(
        options, &mut steps, &client, &service, &simulator, &span, &config, &batches,
    )
    .await;
    service.stop().await?;
    let (ingest, versions, table5, compensated, accuracy, holdout_epochs) = result?;
    Ok(DemoReport {
        hours,
        calibration_hours,
        seed: options.seed,
        data_dir: if options.data_dir.is_some() {
            data_dir
        } else {
            PathBuf::from("(temporary, removed)")
        },
        ingest,
        installation_version: versions.0,
        model_versions: versions.1,
        model_family: versions.2,
        holdout_epochs,
        table5,
        compensated,
        accuracy,
        steps: steps.done,
    })
}

type ChainResult = (
    IngestSummary,
    (String, PerModelPair<String>, String),
    PerModelPair<ModeDifferenceRow>,
    PerModelPair<(usize, YawRollPitch)>,
    Vec<AccuracyRow>,
    usize,
);

#[expect(clippy::too_many_arguments, reason = "the demo's state, passed once")]
async fn chain(
    options: &DemoOptions,
    steps: &mut Steps,
    client: &Client,
    service: &Background,
    simulator: &Simulator,
    span: &crate::domain::simulator::SimulatedSpan,
    config: &Config,
    batches: &Path,
) -> anyhow::Result<ChainResult> {
    let start = span
        .star_samples
        .iter()
        .map(|s| s.t)
        .min()
        .context("no samples")?;
    let split = start.plus_seconds(options.calibration_hours * 3600.0);

    // 3. Ingest over HTTP, as `alfe ingest DIR` does.
    let started = Clock::now();
    let files = discover(&[batches.to_path_buf()])?;
    let summary = ingest(
        client,
        &files,
        IngestOptions {
            concurrency: options.concurrency,
            progress: options.progress,
        },
    )
    .await?;
    steps.end(ProgressBar::hidden(), started, summary.to_string());

    // 4. Recalibrate the first day.
    let what = format!(
        "recalibrating on the first {} h ({start} → {split})",
        options.calibration_hours
    );
    let (bar, started) = steps.begin(&what);
    let job = recalibrate(client, start, split.plus_seconds(-0.25)).await?;
    // The compensation catalog picks new versions up on its refresh.
    for _ in 0..100 {
        if service.app.catalog().snapshot().model_count >= 2 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let installations: Vec<InstallationSummary> = client.get_json("/v1/installations", &[]).await?;
    let installation = installations.first().context("no installation version")?;
    let installed = installation
        .sensors
        .map(|_, s| rotation(s.q_body_from_sensor));
    let mut models = Vec::new();
    for pair in Pair::NON_REFERENCE {
        let list: Vec<ModelSummary> = client
            .get_json("/v1/models", &[("pair", pair.as_str().to_owned())])
            .await?;
        let id = list.first().with_context(|| format!("no {pair} model"))?.id;
        let detail: ModelDetail = client.get_json(&format!("/v1/models/{id}"), &[]).await?;
        models.push((id, detail));
    }
    let [(id12, m12), (id13, m13)]: [(ModelId, ModelDetail); 2] = models
        .try_into()
        .map_err(|_| anyhow::anyhow!("two model pairs"))?;
    let family = m12.summary.family.as_str().to_owned();
    let spatial = PerModelPair {
        ss12: m12.model,
        ss13: m13.model,
    };
    steps.end(
        bar,
        started,
        format!(
            "recalibration job {} succeeded: installation version {}, models {id12} (ss12) and {id13} (ss13), {family}",
            job.job_id,
            installation.id
        ),
    );

    // 5. Compensate the hold-out: Table 5 with the service's versions, and the service's
    //    own compensation of hold-out epochs.
    let (bar, started) = steps.begin("compensating the hold-out");
    let holdout: Vec<StarSample> = span
        .star_samples
        .iter()
        .filter(|s| s.t >= split)
        .cloned()
        .collect();
    let params = config.calibration_params();
    let ground = config.ground_installations()?;
    let orbit_samples = span.orbit_samples.clone();
    let lfe = params.lfe;
    let max_gap = params.orbit_max_gap_s;
    let (table5, holdout_epochs) = tokio::task::spawn_blocking(move || {
        let telemetry = AlignedTelemetry::from_samples(&holdout);
        let track = OrbitTrack::new(&orbit_samples, max_gap)?;
        let rms = |inst, models| mode_difference_rms(&telemetry, &track, inst, &lfe, models);
        let raw = rms(&ground, None)?;
        let inst = rms(&installed, None)?;
        let comp = rms(&installed, Some(&spatial))?;
        let rows = PerModelPair::from_fn(|p| ModeDifferenceRow {
            raw: *raw.get(p).expect("non-reference"),
            installed: *inst.get(p).expect("non-reference"),
            compensated: *comp.get(p).expect("non-reference"),
        });
        anyhow::Ok((rows, telemetry.len()))
    })
    .await
    .context("the mode-difference task")??;

    let usable = usable_epochs(&span.truth, split);
    let mut compensated = PerModelPair::<(usize, YawRollPitch)>::default();
    for pair in Pair::NON_REFERENCE {
        let (a, b) = pair.sensors();
        let epochs: Vec<_> = usable
            .iter()
            .filter(|e| *e.valid.get(a) && *e.valid.get(b))
            .step_by(40)
            .take(5000)
            .map(|e| json!({"pair": pair.as_str(), "t": e.t.to_string()}))
            .collect();
        let answer = client
            .post("/v1/attitude/compensate", &json!({"items": epochs}))
            .await
            .with_context(|| format!("compensating {pair} hold-out epochs"))?;
        let CompensationBatchDto { results } = answer.json()?;
        let mut sums = [0.0f64; 3];
        for r in &results {
            for (s, v) in sums.iter_mut().zip(r.lfe_arcsec.to_array()) {
                *s += v * v;
            }
        }
        let n = results.len().max(1) as f64;
        *compensated.get_mut(pair).expect("non-reference") = (
            results.len(),
            YawRollPitch::from_array(sums.map(|s| (s / n).sqrt())),
        );
    }
    steps.end(
        bar,
        started,
        format!(
            "compensated the hold-out: mode differences over {holdout_epochs} epochs, {} + {} epochs through POST /v1/attitude/compensate",
            compensated.ss12.0, compensated.ss13.0
        ),
    );

    // 6. Geolocate simulated check points.
    let what = format!("geolocating {} check points per pair", options.check_points);
    let (bar, started) = steps.begin(&what);
    let mut accuracy = Vec::new();
    for pair in Pair::ALL {
        bar.set_message(format!(
            "[{}/{}] {what}: {pair}",
            steps.done.len() + 1,
            steps.total
        ));
        let points = check_points(simulator, &usable, pair, options.check_points)?;
        let answer: AccuracyResponseDto = client
            .post_json(
                "/v1/accuracy",
                &json!({"pair": pair.as_str(), "gsd_m": GSD_M, "check_points": points}),
            )
            .await
            .with_context(|| format!("POST /v1/accuracy for {pair}"))?;
        accuracy.push(AccuracyRow {
            pair,
            initial: stats(answer.initial),
            compensated: stats(answer.compensated),
        });
    }
    steps.end(bar, started, format!("{what} through POST /v1/accuracy"));
    Ok((
        summary,
        (
            installation.id.to_string(),
            PerModelPair {
                ss12: id12.to_string(),
                ss13: id13.to_string(),
            },
            family,
        ),
        table5,
        compensated,
        accuracy,
        holdout_epochs,
    ))
}

fn angles(v: YawRollPitch) -> String {
    format!("{:.3} | {:.3} | {:.3}", v.yaw, v.roll, v.pitch)
}

impl fmt::Display for DemoReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut out = String::new();
        let _ = writeln!(
            out,
            "# alfe demo\n\n{} h simulated (seed {}), calibrated on the first {} h, hold-out {} h; \
             installation version {}, model versions {} (ss12) and {} (ss13), {}; data in {}\n",
            self.hours,
            self.seed,
            self.calibration_hours,
            self.hours - self.calibration_hours,
            self.installation_version,
            self.model_versions.ss12,
            self.model_versions.ss13,
            self.model_family,
            self.data_dir.display()
        );
        let _ = writeln!(
            out,
            "## Table 5 — mode difference RMS on the hold-out ({} epochs, scored where all three sensors are valid), arcsec\n\n\
             | pair | stage | yaw | roll | pitch |\n|---|---|---|---|---|",
            self.holdout_epochs
        );
        for pair in Pair::NON_REFERENCE {
            let row = self.table5.get(pair).expect("non-reference");
            for (stage, v) in [
                ("raw", row.raw),
                ("installation-calibrated", row.installed),
                ("compensated", row.compensated),
            ] {
                let _ = writeln!(out, "| ss23–{pair} | {stage} | {} |", angles(v));
            }
        }
        let _ = writeln!(
            out,
            "\nLFE the service applied to hold-out epochs (RMS, arcsec):\n\n\
             | pair | epochs | yaw | roll | pitch |\n|---|---|---|---|---|"
        );
        for pair in Pair::NON_REFERENCE {
            let (n, v) = self.compensated.get(pair).expect("non-reference");
            let _ = writeln!(out, "| {pair} | {n} | {} |", angles(*v));
        }
        let _ = writeln!(
            out,
            "\n## Tables 6–7 — geolocation accuracy of simulated check points on the hold-out, pixels of {GSD_M} m\n\n\
             | pair | mode | n | initial m_x | initial m_y | initial m_xy | compensated m_x | compensated m_y | compensated m_xy |\n\
             |---|---|---|---|---|---|---|---|---|"
        );
        for row in &self.accuracy {
            let mode = if row.pair == Pair::Ss23 {
                "reference"
            } else {
                "non-reference"
            };
            let (i, c) = (row.initial, row.compensated);
            let _ = writeln!(
                out,
                "| {} | {mode} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
                row.pair, i.n, i.m_x, i.m_y, i.m_xy, c.m_x, c.m_y, c.m_xy
            );
        }
        let total: f64 = self.steps.iter().map(|(_, d)| d.as_secs_f64()).sum();
        let _ = writeln!(
            out,
            "\nPaper (GF-5B, Tables 5–7): ss23–ss12 RMS 241/432/688″ raw → 10.5/6.1/19.5″ installation-calibrated → \
             6.8/3.5/9.9″ compensated; non-reference images 4.274 px → 1.867 px.\n\nDone in {total:.1} s."
        );
        f.write_str(&out)
    }
}
