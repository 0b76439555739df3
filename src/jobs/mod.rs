//! Background work of the service: the recalibration worker, the catalog refresher
//! and the optional daily scheduler. Each is a loop over the [`Store`]; the math
//! runs on a blocking thread.

use std::time::{Duration, Instant as WallInstant};

use anyhow::Context as _;
use tokio::sync::watch;

use crate::domain::calibration::{Calibration, CalibrationParams, calibrate};
use crate::domain::model::SpatialModel;
use crate::domain::{Instant, Pair};
use crate::http::AppState;
use crate::report::params_from;
use crate::storage::{
    InstallationVersion, Job, JobRequest, JobStatus, ModelVersion, NewCalibration, now,
};

/// Samples of orbit loaded beyond a job's window, so u is defined at its edges.
const ORBIT_MARGIN_S: f64 = 120.0;

/// The calibration parameters for a job: the service's, with the request's K and J.
pub fn job_params(state: &AppState, request: &JobRequest) -> CalibrationParams {
    let mut params = params_from(&state.config);
    params.fourier.segments = request.segments as usize;
    params.fourier.harmonics = request.harmonics as usize;
    params
}

/// What to store for a calibration.
pub fn new_calibration(calibration: &Calibration, params: &CalibrationParams) -> NewCalibration {
    let created_at = now();
    let installation = InstallationVersion {
        id: String::new(),
        epoch: calibration.epoch,
        window_start: calibration.window_start,
        window_end: calibration.window_end,
        q_body_from_sensor: calibration
            .installation
            .installations
            .map(|_, r| nalgebra::UnitQuaternion::from_rotation_matrix(r)),
        correction_arcsec: calibration.installation.correction_arcsec,
        created_at,
    };
    let models = Pair::NON_REFERENCE
        .into_iter()
        .map(|pair| {
            let m = calibration.models.get(pair).expect("non-reference pair");
            ModelVersion {
                id: String::new(),
                pair,
                epoch: calibration.epoch,
                window_start: calibration.window_start,
                window_end: calibration.window_end,
                segments: params.fourier.segments as u32,
                harmonics: params.fourier.harmonics as u32,
                family: params.family,
                model: m.chosen(params.family),
                residual_arcsec: m.chosen_residuals(params.family),
                fourier: SpatialModel::PiecewiseFourier(m.fourier.clone()),
                fourier_residual_arcsec: m.fourier_residuals,
                installation_id: String::new(),
                created_at,
            }
        })
        .collect();
    NewCalibration {
        installation,
        models,
    }
}

/// Run one claimed job to its end: success stored with the job in one transaction,
/// or failure recorded. A lost lease means another worker owns the job now.
pub async fn run_job(state: &AppState, worker: &str, job: Job) {
    let started = WallInstant::now();
    let lease_s = state.config.jobs.lease_s;
    let renew = {
        let (state, worker, id) = (state.clone(), worker.to_owned(), job.id.clone());
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_secs_f64(lease_s / 3.0));
            tick.tick().await;
            loop {
                tick.tick().await;
                if !matches!(
                    state.store.renew_lease(&id, &worker, lease_s).await,
                    Ok(true)
                ) {
                    tracing::warn!(job = %id, "lost the lease");
                    break;
                }
            }
        })
    };
    let outcome = calibrate_job(state, &job).await;
    renew.abort();
    let label = match outcome {
        Ok(calibration) => match state
            .store
            .complete_job(&job.id, worker, &calibration)
            .await
        {
            Ok(Some(saved)) => {
                tracing::info!(job = %job.id, installation = %saved.installation_id, models = ?saved.model_ids, "recalibration stored");
                state.versions_changed.notify_waiters();
                "succeeded"
            }
            Ok(None) => {
                tracing::warn!(job = %job.id, "finished after losing the lease; another worker owns it");
                "lease_lost"
            }
            Err(e) => {
                tracing::error!(job = %job.id, error = %e, "storing the calibration failed; the job will be retried");
                "store_error"
            }
        },
        Err(e) => {
            let message = format!("{e:#}");
            tracing::warn!(job = %job.id, error = %message, "recalibration failed");
            let _ = state.store.fail_job(&job.id, worker, &message).await;
            "failed"
        }
    };
    metrics::counter!("alfe_jobs_total", "outcome" => label).increment(1);
    metrics::histogram!("alfe_job_duration_seconds", "outcome" => label)
        .record(started.elapsed().as_secs_f64());
}

async fn calibrate_job(state: &AppState, job: &Job) -> anyhow::Result<NewCalibration> {
    let request = job.request;
    let loading = WallInstant::now();
    let star = state
        .store
        .star_samples(request.start, request.end)
        .await
        .context("loading star-sensor samples")?;
    let orbit = state
        .store
        .orbit_samples(
            request.start.plus_seconds(-ORBIT_MARGIN_S),
            request.end.plus_seconds(ORBIT_MARGIN_S),
        )
        .await
        .context("loading orbit samples")?;
    let load_s = loading.elapsed().as_secs_f64();
    let ground = state.config.ground_installations()?;
    let params = job_params(state, &request);
    let job_id = job.id.clone();
    tokio::task::spawn_blocking(move || {
        let fitting = WallInstant::now();
        let calibration = calibrate(&star, &orbit, &ground, &params)
            .with_context(|| format!("calibrating {} to {}", request.start, request.end))?;
        // Operators (and scripts/scale_run.py) read where a job's time goes from this line.
        tracing::info!(
            job = %job_id,
            star_samples = star.len(),
            orbit_samples = orbit.len(),
            load_s,
            fit_s = fitting.elapsed().as_secs_f64(),
            "calibration computed"
        );
        Ok(new_calibration(&calibration, &params))
    })
    .await
    .context("the calibration task panicked")?
}

/// Claim and run jobs until `shutdown` turns true.
pub async fn worker(state: AppState, worker_id: String, mut shutdown: watch::Receiver<bool>) {
    let poll = Duration::from_secs_f64(state.config.jobs.poll_interval_s);
    let jobs = &state.config.jobs;
    while !*shutdown.borrow() {
        match state
            .store
            .claim_job(&worker_id, jobs.lease_s, jobs.max_attempts)
            .await
        {
            Ok(Some(job)) => {
                tracing::info!(job = %job.id, attempt = job.attempts, "claimed recalibration");
                run_job(&state, &worker_id, job).await;
                continue;
            }
            Ok(None) => {}
            Err(e) => tracing::warn!(error = %e, "cannot claim jobs"),
        }
        tokio::select! {
            _ = state.jobs_queued.notified() => {}
            _ = tokio::time::sleep(poll) => {}
            _ = shutdown.changed() => {}
        }
    }
}

/// Keep the catalog in step with the database: at once when this process stores a
/// calibration, and every `catalog_refresh_s` for versions other replicas stored.
pub async fn catalog_refresher(state: AppState, mut shutdown: watch::Receiver<bool>) {
    let period = Duration::from_secs_f64(state.config.compensation.catalog_refresh_s);
    while !*shutdown.borrow() {
        if let Err(e) = state.catalog.refresh(state.store.as_ref()).await {
            tracing::warn!(error = %e, "cannot refresh the model catalog");
        }
        tokio::select! {
            _ = state.versions_changed.notified() => {}
            _ = tokio::time::sleep(period) => {}
            _ = shutdown.changed() => {}
        }
    }
}

/// Queue a recalibration for every complete UTC day of telemetry that has no model
/// version yet (and no failed job), looking back `lookback_days`.
pub async fn schedule_daily(state: &AppState, lookback_days: i64) -> anyhow::Result<Vec<Job>> {
    const DAY_NS: i64 = 86_400 * 1_000_000_000;
    let today = now().utc_day_start().expect("a calendar day");
    let start = Instant::from_tai_nanos(today.tai_nanos() - lookback_days * DAY_NS);
    let coverage = state.store.coverage(start, today).await?;
    let models = state.store.models(None).await?;
    let jobs = state.store.jobs(1000).await?;
    let mut days: Vec<Instant> = coverage
        .iter()
        .filter(|c| c.valid > 0)
        .map(|c| c.day)
        .collect();
    days.sort();
    days.dedup();
    let mut queued = Vec::new();
    for day in days {
        let next = day.next_utc_day_start().expect("a calendar day");
        let end = next.plus_seconds(-1e-9);
        let calibrated = models
            .iter()
            .any(|m| m.window_start >= day && m.window_start < next);
        let given_up = jobs
            .iter()
            .any(|j| j.request.start == day && j.status == JobStatus::Failed);
        if calibrated || given_up {
            continue;
        }
        let request = JobRequest {
            start: day,
            end,
            segments: state.config.calibration.segments as u32,
            harmonics: state.config.calibration.harmonics as u32,
        };
        let (job, created) = state.store.enqueue_job(&request).await?;
        if created {
            state.jobs_queued.notify_one();
            queued.push(job);
        }
    }
    Ok(queued)
}

/// Run [`schedule_daily`] every `period` until shutdown.
pub async fn scheduler(state: AppState, period: Duration, mut shutdown: watch::Receiver<bool>) {
    while !*shutdown.borrow() {
        match schedule_daily(&state, 30).await {
            Ok(jobs) if !jobs.is_empty() => {
                tracing::info!(queued = jobs.len(), "scheduled daily recalibrations")
            }
            Ok(_) => {}
            Err(e) => tracing::warn!(error = %e, "daily scheduling failed"),
        }
        tokio::select! {
            _ = tokio::time::sleep(period) => {}
            _ = shutdown.changed() => {}
        }
    }
}

/// Start the background loops a service process runs.
pub fn spawn_all(
    state: &AppState,
    shutdown: &watch::Receiver<bool>,
) -> Vec<tokio::task::JoinHandle<()>> {
    let mut tasks = vec![tokio::spawn(catalog_refresher(
        state.clone(),
        shutdown.clone(),
    ))];
    if state.config.jobs.worker {
        // Unique per process start, so a restarted process never mistakes a job its
        // predecessor held for its own.
        let started_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default()
            .as_nanos();
        let worker_id = format!("{}-{}-{started_ns:x}", hostname(), std::process::id());
        tasks.push(tokio::spawn(worker(
            state.clone(),
            worker_id,
            shutdown.clone(),
        )));
    }
    if state.config.jobs.schedule_daily {
        tasks.push(tokio::spawn(scheduler(
            state.clone(),
            Duration::from_secs(300),
            shutdown.clone(),
        )));
    }
    tasks
}

fn hostname() -> String {
    std::fs::read_to_string("/etc/hostname")
        .map(|h| h.trim().to_owned())
        .ok()
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "alfe".to_owned())
}
