//! `/v1/admin/recalibrations`: queue a recalibration (202 + job id) and follow it.

use axum::Json;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use serde::{Deserialize, Serialize};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::error::ErrorBody;
use super::extract::ApiJson;
use super::{ApiError, ApiResult};
use crate::app::App;
use crate::domain::Instant;
use crate::service::{calibration, telemetry, versions};
use crate::storage::{AbsoluteId, InstallationId, Job, JobId, JobRequest, JobStatus, ModelId};

pub fn router() -> OpenApiRouter<App> {
    OpenApiRouter::new()
        .routes(routes!(request_recalibration, list_recalibrations))
        .routes(routes!(get_recalibration))
        .routes(routes!(load_eop))
}

#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct EopLoaded {
    /// Rows stored (a row of an MJD already stored replaces it).
    pub rows: u64,
    pub first_mjd: f64,
    pub last_mjd: f64,
}

/// Load Earth orientation parameters from an IERS `finals2000A` file (text body).
#[utoipa::path(
    post,
    path = "/v1/admin/eop",
    tag = "admin",
    request_body(content = String, content_type = "text/plain", description = "finals2000A.all or finals2000A.data"),
    responses(
        (status = 200, body = EopLoaded),
        (status = 401, body = ErrorBody),
        (status = 413, body = ErrorBody),
        (status = 422, description = "Not a finals2000A file; the line and reason", body = ErrorBody),
        (status = 503, body = ErrorBody),
    ),
    security(("bearer" = []))
)]
async fn load_eop(State(app): State<App>, body: String) -> ApiResult<Json<EopLoaded>> {
    let table = crate::domain::eop::parse_finals2000a(&body)?;
    let rows = telemetry::load_eop(&app, &table).await?;
    let samples = table.samples();
    Ok(Json(EopLoaded {
        rows,
        first_mjd: samples[0].mjd,
        last_mjd: samples[samples.len() - 1].mjd,
    }))
}

#[derive(Debug, Clone, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RecalibrationRequestDto {
    #[schema(
        example = "2022-01-01T00:00:00Z",
        pattern = "^[0-9]{4}-(0[1-9]|1[0-2])-(0[1-9]|[12][0-9]|3[01])T([01][0-9]|2[0-3]):[0-5][0-9]:([0-5][0-9]|60)(\\.[0-9]{1,9})?Z$"
    )]
    pub start: String,
    #[schema(
        example = "2022-01-02T00:00:00Z",
        pattern = "^[0-9]{4}-(0[1-9]|1[0-2])-(0[1-9]|[12][0-9]|3[01])T([01][0-9]|2[0-3]):[0-5][0-9]:([0-5][0-9]|60)(\\.[0-9]{1,9})?Z$"
    )]
    pub end: String,
    /// K; the configured value when absent.
    #[schema(minimum = 1, maximum = 360)]
    pub segments: Option<u32>,
    /// J; the configured value when absent.
    #[schema(maximum = 64)]
    pub harmonics: Option<u32>,
    /// Also fit an absolute correction from the window's control points (default true).
    pub absolute: Option<bool>,
}

#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct JobDto {
    #[schema(value_type = String)]
    pub job_id: JobId,
    #[schema(value_type = String, example = "queued")]
    pub status: JobStatus,
    #[schema(value_type = Option<String>)]
    pub installation_version: Option<InstallationId>,
    #[schema(value_type = Vec<String>)]
    pub model_versions: Vec<ModelId>,
    /// The absolute version a succeeded job fitted; null when none was (see
    /// `absolute_skipped`) or the job has not succeeded.
    #[schema(value_type = Option<String>)]
    pub absolute_version: Option<AbsoluteId>,
    /// Why a succeeded job fitted no absolute version.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub absolute_skipped: Option<String>,
    pub error: Option<String>,
    #[schema(value_type = String)]
    pub start: Instant,
    #[schema(value_type = String)]
    pub end: Instant,
    pub segments: u32,
    pub harmonics: u32,
    pub attempts: u32,
    #[schema(value_type = String)]
    pub created_at: Instant,
    #[schema(value_type = String)]
    pub updated_at: Instant,
}

impl From<Job> for JobDto {
    fn from(job: Job) -> Self {
        Self {
            job_id: job.id,
            status: job.status,
            installation_version: job.installation_id,
            model_versions: job.model_ids,
            absolute_version: job.absolute_version,
            absolute_skipped: job.absolute_skipped,
            error: job.error,
            start: job.request.start,
            end: job.request.end,
            segments: job.request.segments,
            harmonics: job.request.harmonics,
            attempts: job.attempts,
            created_at: job.created_at,
            updated_at: job.updated_at,
        }
    }
}

fn parse_request(app: &App, dto: &RecalibrationRequestDto) -> ApiResult<JobRequest> {
    let time = |field: &str, s: &str| {
        s.parse::<Instant>()
            .map_err(|e| ApiError::unprocessable("invalid_time", format!("{field}: {e}")))
    };
    let (start, end) = (time("start", &dto.start)?, time("end", &dto.end)?);
    calibration::job_request(app, start, end, dto.segments, dto.harmonics, dto.absolute).map_err(
        |e| {
            let code = match e {
                calibration::RequestError::Window => "invalid_window",
                calibration::RequestError::Model => "invalid_model",
            };
            ApiError::unprocessable(code, e.to_string())
        },
    )
}

/// Queue a recalibration of a window; an identical pending request returns its job.
#[utoipa::path(
    post,
    path = "/v1/admin/recalibrations",
    tag = "admin",
    request_body = RecalibrationRequestDto,
    responses(
        (status = 202, description = "Queued (or the identical pending job)", body = JobDto),
        (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody),
        (status = 415, description = "Body not sent as application/json", body = ErrorBody),
        (status = 422, body = ErrorBody),
        (status = 503, body = ErrorBody),
    ),
    security(("bearer" = []))
)]
async fn request_recalibration(
    State(app): State<App>,
    ApiJson(dto): ApiJson<RecalibrationRequestDto>,
) -> ApiResult<(StatusCode, Json<JobDto>)> {
    let request = parse_request(&app, &dto)?;
    let (job, _) = calibration::enqueue(&app, &request).await?;
    Ok((StatusCode::ACCEPTED, Json(job.into())))
}

/// Recent recalibration jobs, newest first.
#[utoipa::path(
    get,
    path = "/v1/admin/recalibrations",
    tag = "admin",
    responses(
        (status = 200, body = [JobDto]),
        (status = 401, body = ErrorBody),
        (status = 503, body = ErrorBody),
    ),
    security(("bearer" = []))
)]
async fn list_recalibrations(State(app): State<App>) -> ApiResult<Json<Vec<JobDto>>> {
    let jobs = versions::recent_jobs(&app).await?;
    Ok(Json(jobs.into_iter().map(JobDto::from).collect()))
}

/// One recalibration job.
#[utoipa::path(
    get,
    path = "/v1/admin/recalibrations/{job_id}",
    tag = "admin",
    params(("job_id" = String, Path, description = "Job id")),
    responses(
        (status = 200, body = JobDto),
        (status = 401, body = ErrorBody),
        (status = 404, body = ErrorBody),
        (status = 503, body = ErrorBody),
    ),
    security(("bearer" = []))
)]
async fn get_recalibration(
    State(app): State<App>,
    Path(job_id): Path<String>,
) -> ApiResult<Json<JobDto>> {
    let job = match job_id.parse::<JobId>() {
        Ok(id) => versions::job(&app, id).await?,
        // Not an id: it names no job.
        Err(_) => None,
    }
    .ok_or_else(|| ApiError::not_found(format!("no recalibration job {job_id:?}")))?;
    Ok(Json(job.into()))
}
