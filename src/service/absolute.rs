//! The absolute correction inside a recalibration job (CONTRACT "Ground control points and
//! the absolute correction"): the control points of `[end − window_days, end)`, each
//! geolocated with the relative compensation of the job's own new versions in its own
//! mode, fitted by `domain::absolute` on a blocking thread.
//!
//! Why the job's own versions: the absolute version is stored with them in one
//! transaction and describes what is left *after* them; a point's older version would
//! differ by the LFE's seasonal drift of a day or two, which is what the new versions
//! have just measured.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Instant as WallInstant;

use crate::app::App;
use crate::catalog::VersionView;
use crate::domain::absolute::{self, AbsoluteFit, Observation};
use crate::domain::control_points::ControlPoint;
use crate::domain::geolocation::{Camera, LightModel, LineGeometry, ecef_from_geodetic, geolocate};
use crate::domain::lifecycle::{Validation, VersionStatus, compare_errors};
use crate::domain::{Instant, Pair, parallel};
use crate::service::compensation::Window;
use crate::service::geolocation::{GeolocationError, LineAt, compensated_lines};
use crate::storage::{
    AbsoluteDetail, AbsoluteSummary, ImageSummary, InstallationId, InstallationVersion, ModelId,
    ModelVersion, NewAbsolute, NewCalibration, PointResidual, StoreError, now,
};

/// What a job did about the absolute correction.
#[derive(Debug, Clone, PartialEq)]
pub enum AbsoluteOutcome {
    Fitted(Box<NewAbsolute>),
    /// Why none was fitted (too few points, not asked for, no arc covered).
    Skipped(String),
}

#[derive(Debug, thiserror::Error)]
pub enum AbsoluteError {
    #[error("loading the control points: {0}")]
    Store(#[from] StoreError),
    #[error("the absolute fit failed: {0}")]
    Task(String),
}

/// The job's calibration as a catalog of its own, under provisional ids.
fn provisional_snapshot(
    calibration: &NewCalibration,
    app: &App,
) -> Result<VersionView, crate::domain::Error> {
    let created_at = now();
    let installation = &calibration.installation;
    let installation = InstallationVersion {
        id: InstallationId::PROVISIONAL,
        epoch: installation.epoch,
        window_start: installation.window_start,
        window_end: installation.window_end,
        q_body_from_sensor: installation.q_body_from_sensor,
        correction_arcsec: installation.correction_arcsec,
        created_at,
        status: VersionStatus::Candidate,
        checks: Vec::new(),
    };
    let models = calibration
        .models
        .iter()
        .map(|m| ModelVersion {
            id: ModelId::PROVISIONAL,
            pair: m.pair,
            epoch: m.epoch,
            window_start: m.window_start,
            window_end: m.window_end,
            segments: m.segments,
            harmonics: m.harmonics,
            family: m.family,
            model: m.model.clone(),
            residual_arcsec: m.residual_arcsec,
            fourier: m.fourier.clone(),
            fourier_residual_arcsec: m.fourier_residual_arcsec,
            installation_id: InstallationId::PROVISIONAL,
            created_at,
            status: VersionStatus::Candidate,
            checks: Vec::new(),
        })
        .collect();
    VersionView::build(
        models,
        vec![installation],
        app.settings().calibration.lfe.solver,
    )
}

/// What a job's control points gave: the absolute correction (or why none), and the
/// validation of the job's relative versions against the active ones on the same points.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlPointOutcome {
    pub absolute: AbsoluteOutcome,
    /// `None` when there were too few points, or no active version to compare with.
    pub validation: Option<Validation>,
    pub seconds: AbsoluteSeconds,
}

/// Where the absolute phase's time went, seconds (for the job's log line).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AbsoluteSeconds {
    /// Reading the control points.
    pub points: f64,
    /// Their lines: telemetry around them, smoothed and compensated, with each view.
    pub lines: f64,
    /// The validation against the active versions.
    pub validation: f64,
    /// The `R_ABS` fit itself.
    pub fit: f64,
}

/// Fit the absolute correction for a job that has computed `calibration` for a window
/// ending at `end`, and validate its versions on the window's control points. Telemetry
/// the job has read (`held`) is not read again.
pub async fn fit_for_job(
    app: &App,
    end: Instant,
    calibration: &NewCalibration,
    held: Option<&Window>,
) -> Result<ControlPointOutcome, AbsoluteError> {
    let section = app.config().absolute.clone();
    let start = end.plus_seconds(-section.window_days * 86_400.0);
    let mut seconds = AbsoluteSeconds::default();
    let mut clock = WallInstant::now();
    let mut lap = || {
        let elapsed = clock.elapsed().as_secs_f64();
        clock = WallInstant::now();
        elapsed
    };
    let points = app.store().control_points(start, end).await?;
    seconds.points = lap();
    let skipped = |reason: String, validation, seconds| ControlPointOutcome {
        absolute: AbsoluteOutcome::Skipped(reason),
        validation,
        seconds,
    };
    if points.len() < section.min_points {
        return Ok(skipped(
            format!(
                "{} control points in [{start}, {end}), at least {} needed",
                points.len(),
                section.min_points
            ),
            None,
            seconds,
        ));
    }
    let snapshot = match provisional_snapshot(calibration, app) {
        Ok(snapshot) => Arc::new(snapshot),
        Err(e) => return Ok(skipped(format!("the job's versions: {e}"), None, seconds)),
    };
    let active = app.catalog().snapshot().active();

    // Each mode's points geolocated with the job's versions, in that mode, and with the
    // active ones.
    let mut lines = Vec::with_capacity(points.len());
    let mut active_lines = Vec::with_capacity(points.len());
    for pair in Pair::ALL {
        let indices: Vec<usize> = (0..points.len())
            .filter(|&i| points[i].pair == pair)
            .collect();
        if indices.is_empty() {
            continue;
        }
        let times = indices.iter().map(|&i| points[i].t).collect();
        // With nothing active for this mode there is nothing to validate against, and the
        // second geolocation of every point would be wasted.
        let compare = active.serves(pair);
        let mut views = vec![Arc::clone(&snapshot)];
        if compare {
            views.push(Arc::clone(&active));
        }
        let mut found = compensated_lines(app, pair, times, views, held)
            .await
            .map_err(|e| match e {
                GeolocationError::Store(e) => AbsoluteError::Store(e),
                other => AbsoluteError::Task(other.to_string()),
            })?;
        if compare {
            let with_active = found.pop().expect("one list per view");
            active_lines.extend(indices.iter().copied().zip(with_active));
        }
        let with_new = found.pop().expect("one list per view");
        lines.extend(indices.into_iter().zip(with_new));
    }
    lines.sort_by_key(|(i, _)| *i);
    active_lines.sort_by_key(|(i, _)| *i);
    seconds.lines = lap();
    let camera = app.settings().camera;
    let (points, lines) = (Arc::new(points), Arc::new(lines));
    let validation = {
        let (points, lines) = (Arc::clone(&points), Arc::clone(&lines));
        tokio::task::spawn_blocking(move || validate(&points, &lines, &active_lines, &camera))
            .await
            .map_err(|e| AbsoluteError::Task(e.to_string()))?
    };
    seconds.validation = lap();

    let mut image_index: BTreeMap<&str, usize> = BTreeMap::new();
    // Each image's first point, in the order the fit numbers them (it counts their points).
    let mut images: Vec<&ControlPoint> = Vec::new();
    let mut observations = Vec::with_capacity(points.len());
    let mut used = Vec::with_capacity(points.len());
    let mut unusable = 0u64;
    for &(i, ref line) in lines.iter() {
        let point = &points[i];
        let &Ok((line, arg_lat_deg)) = line else {
            unusable += 1;
            continue;
        };
        let image = *image_index
            .entry(point.image_id.as_str())
            .or_insert_with(|| {
                images.push(point);
                images.len() - 1
            });
        observations.push(Observation {
            image,
            arg_lat_deg,
            line,
            sample: point.sample,
            ground: point.ground,
            sigma_m: point.sigma_m,
        });
        used.push(i);
    }
    if observations.len() < section.min_points {
        return Ok(skipped(
            format!(
                "{} usable control points in [{start}, {end}) ({unusable} without telemetry or orbit at their time), at least {} needed",
                observations.len(),
                section.min_points
            ),
            validation,
            seconds,
        ));
    }

    let config = section.fit;
    let max_sigma_arcsec = section
        .max_sigma_arcsec
        .unwrap_or_else(|| absolute::default_max_sigma_arcsec(&camera));
    let image_count = images.len();
    let fitted = tokio::task::spawn_blocking(move || {
        absolute::fit(
            &observations,
            image_count,
            &camera,
            LightModel::default(),
            &config,
            max_sigma_arcsec,
        )
        .map(|fit| (fit, observations))
    })
    .await
    .map_err(|e| AbsoluteError::Task(e.to_string()))?;
    seconds.fit = lap();
    let (fit, observations) = match fitted {
        Ok(done) => done,
        Err(e) => return Ok(skipped(e.to_string(), validation, seconds)),
    };
    let summary_images: Vec<ImageSummary> = images
        .iter()
        .zip(&fit.images)
        .map(|(point, residual)| ImageSummary {
            image_id: point.image_id.as_str().to_owned(),
            pair: point.pair,
            points: residual.points as u32,
            outliers: residual.outliers as u32,
            offset_m: residual.offset_m,
            m_xy_px: residual.m_xy_px,
        })
        .collect();
    let times: Vec<Instant> = used.iter().map(|&i| points[i].t).collect();
    Ok(ControlPointOutcome {
        absolute: AbsoluteOutcome::Fitted(Box::new(new_absolute(
            (start, end),
            &fit,
            &observations,
            &times,
            summary_images,
            unusable,
        ))),
        validation,
        seconds,
    })
}

/// Each point's ground error with the job's lines and with the active ones, compared
/// over the points both can geolocate.
fn validate(
    points: &[ControlPoint],
    new: &[(usize, LineAt)],
    active: &[(usize, LineAt)],
    camera: &Camera,
) -> Option<Validation> {
    let error_m = |point: &ControlPoint, line: &LineGeometry| {
        geolocate(
            line,
            camera,
            point.sample,
            point.ground.height_m,
            LightModel::default(),
        )
        .ok()
        .map(|g| (ecef_from_geodetic(&g) - ecef_from_geodetic(&point.ground)).norm())
    };
    // Both lists are sorted by point index; `active` lacks the modes nothing active serves.
    let active: BTreeMap<usize, &LineAt> = active.iter().map(|(i, line)| (*i, line)).collect();
    let both: Vec<(&ControlPoint, &LineGeometry, &LineGeometry)> = new
        .iter()
        .filter_map(|(i, new)| match (new, active.get(i)) {
            (Ok((new, _)), Some(Ok((active, _)))) => Some((&points[*i], new, active)),
            _ => None,
        })
        .collect();
    // Two geolocations a point, a day of points: on the allowed cores.
    let errors: Vec<(f64, f64)> = parallel::map(both, |(point, new, active)| {
        Some((error_m(point, new)?, error_m(point, active)?))
    })
    .into_iter()
    .flatten()
    .collect();
    compare_errors(&errors)
}

fn new_absolute(
    (start, end): (Instant, Instant),
    fit: &AbsoluteFit,
    observations: &[Observation],
    times: &[Instant],
    images: Vec<ImageSummary>,
    unusable: u64,
) -> NewAbsolute {
    let points = observations
        .iter()
        .zip(times)
        .zip(&fit.residual_px)
        .zip(&fit.outlier)
        .map(|(((o, &t), &(x_px, y_px)), &outlier)| PointResidual {
            t,
            sample: o.sample,
            arg_lat_deg: o.arg_lat_deg,
            image: o.image as u32,
            x_px,
            y_px,
            outlier,
        })
        .collect();
    NewAbsolute {
        epoch: Instant::from_tai_nanos(
            start.tai_nanos() + (end.tai_nanos() - start.tai_nanos()) / 2,
        ),
        window_start: start,
        window_end: end,
        summary: AbsoluteSummary {
            points: observations.len() as u64,
            outliers: fit.outlier.iter().filter(|o| **o).count() as u64,
            unusable,
            images: images.len() as u64,
            residual_px: fit.residual,
            image_offset_sigma_m: fit.image_offset_sigma_m,
            penalty: Some(fit.penalty),
            sigma_penalty: Some(fit.sigma_penalty),
            cv: fit.cv.clone(),
        },
        correction: fit.correction.clone(),
        detail: AbsoluteDetail { points, images },
    }
}
