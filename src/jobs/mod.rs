//! Background work of the service: the recalibration worker, the catalog refresher
//! and the optional daily scheduler. Each is a loop around the service layer
//! (`service::calibration`), whose math runs on a blocking thread.

use std::time::{Duration, Instant as WallInstant};

use tokio::sync::watch;

use crate::app::App;
use crate::service::calibration::{calibrate_job, record_phase, schedule_daily};
use crate::service::telemetry::apply_retention;
use crate::storage::{Job, NewCalibration, SavedCalibration, StoreError};

/// Run one claimed job to its end: success stored with the job in one transaction,
/// or failure recorded. A lost lease means another worker owns the job now.
pub async fn run_job(app: &App, worker: &str, job: Job) {
    let started = WallInstant::now();
    let lease_s = app.config().jobs.lease_s;
    let renew = {
        let (app, worker, id) = (app.clone(), worker.to_owned(), job.id);
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_secs_f64(lease_s / 3.0));
            tick.tick().await;
            loop {
                tick.tick().await;
                if !matches!(
                    app.store().renew_lease(id, &worker, lease_s).await,
                    Ok(true)
                ) {
                    tracing::warn!(job = %id, "lost the lease");
                    break;
                }
            }
        })
    };
    let outcome = calibrate_job(app, &job).await;
    renew.abort();
    let label = match outcome {
        Ok(calibration) => match store_calibration(app, worker, &job, &calibration).await {
            Ok(Some(saved)) => {
                tracing::info!(job = %job.id, installation = %saved.installation_id, models = ?saved.model_ids, "recalibration stored");
                app.notify_versions_changed();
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
            let message = e.to_string();
            tracing::warn!(job = %job.id, error = %message, "recalibration failed");
            let _ = app.store().fail_job(job.id, worker, &message).await;
            "failed"
        }
    };
    metrics::counter!("alfe_jobs_total", "outcome" => label).increment(1);
    metrics::histogram!("alfe_job_duration_seconds", "outcome" => label)
        .record(started.elapsed().as_secs_f64());
}

async fn store_calibration(
    app: &App,
    worker: &str,
    job: &Job,
    calibration: &NewCalibration,
) -> Result<Option<SavedCalibration>, StoreError> {
    let storing = WallInstant::now();
    let saved = app.store().complete_job(job.id, worker, calibration).await;
    record_phase("store", storing);
    saved
}

/// Claim and run jobs until `shutdown` turns true.
pub async fn worker(app: App, worker_id: String, mut shutdown: watch::Receiver<bool>) {
    let jobs = &app.config().jobs;
    let poll = Duration::from_secs_f64(jobs.poll_interval_s);
    while !*shutdown.borrow() {
        match app
            .store()
            .claim_job(&worker_id, jobs.lease_s, jobs.max_attempts)
            .await
        {
            Ok(Some(job)) => {
                tracing::info!(job = %job.id, attempt = job.attempts, "claimed recalibration");
                run_job(&app, &worker_id, job).await;
                continue;
            }
            Ok(None) => {}
            Err(e) => tracing::warn!(error = %e, "cannot claim jobs"),
        }
        tokio::select! {
            _ = app.job_queued() => {}
            _ = tokio::time::sleep(poll) => {}
            _ = shutdown.changed() => {}
        }
    }
}

/// Wake this process's worker when another replica queues a job (PostgreSQL `LISTEN`), so
/// a job starts within milliseconds rather than at the next poll; listen again after a
/// lost connection. The poll stays as the fallback.
pub async fn job_listener(app: App, mut shutdown: watch::Receiver<bool>) {
    let wake = {
        let app = app.clone();
        move || app.notify_job_queued()
    };
    while !*shutdown.borrow() {
        tokio::select! {
            outcome = app.store().listen_for_jobs(&wake) => {
                if let Err(e) = outcome {
                    tracing::warn!(error = %e, "job notifications lost; listening again");
                }
            }
            _ = shutdown.changed() => break,
        }
        tokio::select! {
            _ = tokio::time::sleep(Duration::from_secs(1)) => {}
            _ = shutdown.changed() => {}
        }
    }
}

/// Keep the catalog in step with the database: at once when this process stores a
/// calibration, and every `catalog_refresh_s` for versions other replicas stored.
pub async fn catalog_refresher(app: App, mut shutdown: watch::Receiver<bool>) {
    let period = Duration::from_secs_f64(app.config().compensation.catalog_refresh_s);
    while !*shutdown.borrow() {
        if let Err(e) = app.catalog().refresh(app.store()).await {
            tracing::warn!(error = %e, "cannot refresh the model catalog");
        }
        tokio::select! {
            _ = app.versions_changed() => {}
            _ = tokio::time::sleep(period) => {}
            _ = shutdown.changed() => {}
        }
    }
}

/// Run [`schedule_daily`] every `period` until shutdown.
pub async fn scheduler(app: App, period: Duration, mut shutdown: watch::Receiver<bool>) {
    while !*shutdown.borrow() {
        match schedule_daily(&app, 30).await {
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

/// Apply `[storage] retain_days` at start and every hour until shutdown.
pub async fn retention(app: App, mut shutdown: watch::Receiver<bool>) {
    while !*shutdown.borrow() {
        match apply_retention(&app).await {
            Ok(Some(dropped)) if !dropped.days.is_empty() || dropped.orbit_samples > 0 => {
                tracing::info!(
                    days = dropped.days.len(),
                    star_samples = dropped.star_samples,
                    orbit_samples = dropped.orbit_samples,
                    "retention dropped old telemetry"
                );
            }
            Ok(_) => {}
            Err(e) => tracing::warn!(error = %e, "retention failed; trying again later"),
        }
        tokio::select! {
            _ = tokio::time::sleep(Duration::from_secs(3600)) => {}
            _ = shutdown.changed() => {}
        }
    }
}

/// Start the background loops a service process runs.
pub fn spawn_all(app: &App, shutdown: &watch::Receiver<bool>) -> Vec<tokio::task::JoinHandle<()>> {
    let mut tasks = vec![tokio::spawn(catalog_refresher(
        app.clone(),
        shutdown.clone(),
    ))];
    if app.config().jobs.worker {
        // Unique per process start, so a restarted process never mistakes a job its
        // predecessor held for its own.
        let started_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default()
            .as_nanos();
        let worker_id = format!("{}-{}-{started_ns:x}", hostname(), std::process::id());
        tasks.push(tokio::spawn(worker(
            app.clone(),
            worker_id,
            shutdown.clone(),
        )));
        tasks.push(tokio::spawn(job_listener(app.clone(), shutdown.clone())));
        if app.config().storage.retain_days.is_some() {
            tasks.push(tokio::spawn(retention(app.clone(), shutdown.clone())));
        }
    }
    if app.config().jobs.schedule_daily {
        tasks.push(tokio::spawn(scheduler(
            app.clone(),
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
