//! Recalibration: queueing a window, loading its telemetry, running the core
//! (`domain::calibration::calibrate`, METHOD steps 1–5) and turning the result into the
//! versions to store. The job worker (`crate::jobs`) and the dashboard both come here.

use std::sync::Arc;
use std::time::Instant as WallInstant;

use crate::app::App;
use crate::catalog::VersionView;
use crate::domain::calibration::{Calibration, CalibrationParams, calibrate};
use crate::domain::lifecycle::{
    ChangeEvidence, Check, GateLimits, Validation, VersionStatus, change_check, coverage_check,
    max_change_arcsec, residual_check, status_after_gates, validation_check, verdict,
};
use crate::domain::model::SpatialModel;
use crate::domain::{Instant, Pair};
use crate::service::absolute::{self, AbsoluteOutcome};
use crate::service::compensation::Window;
use crate::storage::{
    Job, JobRequest, JobStatus, NewCalibration, NewInstallation, NewModel, StoreError, now,
};

/// Orbit loaded beyond a calibration window, so u is defined at its edges.
pub const ORBIT_MARGIN_S: f64 = 120.0;

/// The longest window one recalibration may cover, days.
pub const MAX_WINDOW_DAYS: f64 = 7.0;

/// Load the telemetry of `[start, end]`, with the orbit [`ORBIT_MARGIN_S`] around it: star
/// and orbit samples read side by side.
pub async fn load_window(app: &App, start: Instant, end: Instant) -> Result<Window, StoreError> {
    let store = app.store();
    let orbit_span = start.plus_seconds(-ORBIT_MARGIN_S)..=end.plus_seconds(ORBIT_MARGIN_S);
    let (star, orbit) = tokio::try_join!(
        store.star_samples(start, end),
        store.orbit_samples(*orbit_span.start(), *orbit_span.end()),
    )?;
    Ok(Window {
        star_span: start..=end,
        star,
        orbit_span,
        orbit,
    })
}

/// Where a job's time went: `alfe_job_phase_seconds{phase}` (load, fit, absolute; the job
/// worker adds store), which the HTTP benchmark reads beside the job's wall time.
pub fn record_phase(phase: &'static str, started: WallInstant) -> f64 {
    let seconds = started.elapsed().as_secs_f64();
    metrics::histogram!("alfe_job_phase_seconds", "phase" => phase).record(seconds);
    seconds
}

/// Why a recalibration request cannot be queued.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RequestError {
    #[error("end must be after start and at most {MAX_WINDOW_DAYS} days later")]
    Window,
    #[error("segments must be 1 to 360 and harmonics 0 to 64")]
    Model,
}

/// A recalibration of `[start, end]`, with K and J defaulting to the configured ones.
pub fn job_request(
    app: &App,
    start: Instant,
    end: Instant,
    segments: Option<u32>,
    harmonics: Option<u32>,
    absolute: Option<bool>,
) -> Result<JobRequest, RequestError> {
    let span_days = end.seconds_since(start) / 86_400.0;
    if !(span_days > 0.0 && span_days <= MAX_WINDOW_DAYS) {
        return Err(RequestError::Window);
    }
    let configured = &app.config().calibration;
    let segments = segments.unwrap_or(configured.segments as u32);
    let harmonics = harmonics.unwrap_or(configured.harmonics as u32);
    if !(1..=360).contains(&segments) || harmonics > 64 {
        return Err(RequestError::Model);
    }
    Ok(JobRequest {
        start,
        end,
        segments,
        harmonics,
        absolute: absolute.unwrap_or(true),
    })
}

/// Queue a recalibration and wake a worker. An identical request still pending returns
/// its job and `false`.
pub async fn enqueue(app: &App, request: &JobRequest) -> Result<(Job, bool), StoreError> {
    let (job, created) = app.store().enqueue_job(request).await?;
    if created {
        app.notify_job_queued();
    }
    Ok((job, created))
}

/// The calibration parameters for a job: the service's, with the request's K and J.
pub fn job_params(app: &App, request: &JobRequest) -> CalibrationParams {
    let mut params = app.settings().calibration.clone();
    params.fourier.segments = request.segments as usize;
    params.fourier.harmonics = request.harmonics as usize;
    params
}

/// Why a job's calibration failed.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    #[error("loading the window's telemetry: {0}")]
    Store(#[from] StoreError),
    #[error("calibrating {start} to {end}: {source}")]
    Core {
        start: Instant,
        end: Instant,
        source: crate::domain::Error,
    },
    #[error("the calibration task failed: {0}")]
    Task(String),
    #[error(transparent)]
    Absolute(#[from] absolute::AbsoluteError),
}

/// Load a job's window and calibrate it on a blocking thread.
pub async fn calibrate_job(app: &App, job: &Job) -> Result<NewCalibration, CalibrationError> {
    let request = job.request;
    let loading = WallInstant::now();
    let window = Arc::new(load_window(app, request.start, request.end).await?);
    let load_s = record_phase("load", loading);
    let ground = app.settings().ground_installations;
    let params = job_params(app, &request);
    let limits = app.config().gates.limits();
    let job_id = job.id;
    let held = Arc::clone(&window);
    // The versions the new ones would replace, as they were when the job started.
    let active = app.catalog().snapshot().active();
    let (calibration, evidence) = tokio::task::spawn_blocking(move || {
        let fitting = WallInstant::now();
        let (star, orbit) = (&held.star, &held.orbit);
        let calibration =
            calibrate(star, orbit, &ground, &params).map_err(|source| CalibrationError::Core {
                start: request.start,
                end: request.end,
                source,
            })?;
        // Recorded before the log line: a disabled event does not evaluate its fields.
        let fit_s = record_phase("fit", fitting);
        // Operators (and scripts/scale_run.py) read where a job's time goes from this line.
        tracing::info!(
            job = %job_id,
            star_samples = star.len(),
            orbit_samples = orbit.len(),
            load_s,
            fit_s,
            "calibration computed"
        );
        let mut stored = new_calibration(&calibration, &params);
        stored.checks = fit_checks(&calibration, &stored, &limits);
        let evidence =
            change_evidence(&calibration, &stored, &params, &active).map_err(|source| {
                CalibrationError::Core {
                    start: request.start,
                    end: request.end,
                    source,
                }
            })?;
        Ok::<_, CalibrationError>((stored, evidence))
    })
    .await
    .map_err(|e| CalibrationError::Task(e.to_string()))??;
    // The control points inside the window take their telemetry from the loaded window.
    let (mut calibration, validation) = with_absolute(app, &request, calibration, &window).await?;
    drop(window);
    calibration
        .checks
        .extend(evidence.iter().map(|(pair, evidence)| {
            change_check(pair.as_str(), evidence, validation.as_ref(), &limits)
        }));
    calibration.status = status_after_gates(&calibration.checks, app.config().gates.auto_activate);
    tracing::info!(
        job = %job_id,
        status = %calibration.status,
        verdict = %verdict(&calibration.checks),
        "quality gates"
    );
    Ok(calibration)
}

/// The gates on the fit itself: coverage of u and each pair's residual RMS.
fn fit_checks(
    calibration: &Calibration,
    stored: &NewCalibration,
    limits: &GateLimits,
) -> Vec<Check> {
    let mut checks = vec![coverage_check(&calibration.lfe.arg_lat_deg, limits)];
    for model in &stored.models {
        let r = &model.residual_arcsec;
        checks.push(residual_check(
            model.pair.as_str(),
            [r.yaw.rms, r.roll.rms, r.pitch.rms],
            limits,
        ));
    }
    checks
}

/// What the window's data says of each pair's new model against the active model nearest
/// the new epoch (none when nothing is active yet): the change and both models' held-out
/// LFE residuals.
fn change_evidence(
    calibration: &Calibration,
    stored: &NewCalibration,
    params: &CalibrationParams,
    active: &VersionView,
) -> Result<Vec<(Pair, ChangeEvidence)>, crate::domain::Error> {
    let mut evidence = Vec::new();
    for new in &stored.models {
        let Some(current) = active.nearest_model(new.pair, new.epoch) else {
            continue;
        };
        let held_out = calibration.held_out_score(new.pair, params, &current.model)?;
        evidence.push((
            new.pair,
            ChangeEvidence {
                active: current.id.get(),
                max_change_arcsec: max_change_arcsec(&new.model, &current.model),
                held_out,
            },
        ));
    }
    Ok(evidence)
}

/// The job's absolute correction added to its calibration (or why there is none), with the
/// validation of its relative versions on the window's control points when there are any.
async fn with_absolute(
    app: &App,
    request: &JobRequest,
    mut calibration: NewCalibration,
    held: &Window,
) -> Result<(NewCalibration, Option<Validation>), CalibrationError> {
    if !request.absolute {
        calibration.absolute_skipped = Some("not asked for (\"absolute\": false)".into());
        return Ok((calibration, None));
    }
    let fitting = WallInstant::now();
    let outcome = absolute::fit_for_job(app, request.end, &calibration, Some(held)).await?;
    let phase_s = record_phase("absolute", fitting);
    let seconds = outcome.seconds;
    match outcome.absolute {
        AbsoluteOutcome::Fitted(fitted) => {
            tracing::info!(
                points = fitted.summary.points,
                outliers = fitted.summary.outliers,
                unusable = fitted.summary.unusable,
                m_xy_px = fitted.summary.residual_px.m_xy,
                phase_s,
                points_read_s = seconds.points,
                lines_s = seconds.lines,
                validation_s = seconds.validation,
                fit_s = seconds.fit,
                "absolute correction computed"
            );
            calibration.absolute = Some(*fitted);
        }
        AbsoluteOutcome::Skipped(reason) => {
            tracing::info!(%reason, "no absolute correction");
            calibration.absolute_skipped = Some(reason);
        }
    }
    if let Some(validation) = &outcome.validation {
        let limits = app.config().gates.limits();
        calibration
            .checks
            .push(validation_check(validation, &limits));
    }
    Ok((calibration, outcome.validation))
}

/// What to store for a calibration.
pub fn new_calibration(calibration: &Calibration, params: &CalibrationParams) -> NewCalibration {
    let installation = NewInstallation {
        epoch: calibration.epoch,
        window_start: calibration.window_start,
        window_end: calibration.window_end,
        q_body_from_sensor: calibration
            .installation
            .installations
            .map(|_, r| nalgebra::UnitQuaternion::from_rotation_matrix(r)),
        correction_arcsec: calibration.installation.correction_arcsec,
    };
    let models = Pair::NON_REFERENCE
        .into_iter()
        .map(|pair| {
            let m = calibration.models.get(pair).expect("non-reference pair");
            NewModel {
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
            }
        })
        .collect();
    NewCalibration {
        installation,
        models,
        absolute: None,
        absolute_skipped: None,
        // The job's gates decide (`calibrate_job`); a calibration stored otherwise serves.
        status: VersionStatus::Active,
        checks: Vec::new(),
    }
}

/// Queue a recalibration for every complete UTC day of telemetry that has no model
/// version yet (and no failed job), looking back `lookback_days`.
pub async fn schedule_daily(app: &App, lookback_days: i64) -> Result<Vec<Job>, StoreError> {
    const DAY_NS: i64 = 86_400 * 1_000_000_000;
    let store = app.store();
    let today = now().utc_day_start().expect("a calendar day");
    let start = Instant::from_tai_nanos(today.tai_nanos() - lookback_days * DAY_NS);
    let coverage = store.coverage(start, today).await?;
    let models = store.models(None).await?;
    let jobs = store.jobs(1000).await?;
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
            segments: app.config().calibration.segments as u32,
            harmonics: app.config().calibration.harmonics as u32,
            absolute: true,
        };
        let (job, created) = enqueue(app, &request).await?;
        if created {
            queued.push(job);
        }
    }
    Ok(queued)
}
