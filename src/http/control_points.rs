//! Ground control points: `POST /v1/control-points` and `GET /v1/control-points/summary`
//! (CONTRACT "Ground control points and the absolute correction").
//!
//! Ingest follows telemetry's rules exactly: every point is validated first and any bad one
//! refuses the whole batch (422 with each bad point's index, field and reason); a re-sent
//! `batch_id` is a replay, or a 409 when its content differs.

use axum::Json;
use axum::extract::rejection::QueryRejection;
use axum::extract::{Query, State};
use serde::{Deserialize, Serialize};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::error::ErrorBody;
use super::extract::ApiJson;
use super::telemetry::{IngestResponse, answer, check_batch, refused_items};
use super::{ApiError, ApiResult};
use crate::app::App;
use crate::domain::Instant;
use crate::service::control_points;
use crate::storage::DailyControlPoints;
use crate::wire::{ControlPointBatchDto, parse_control_points};

pub fn router() -> OpenApiRouter<App> {
    OpenApiRouter::new()
        .routes(routes!(ingest_control_points))
        .routes(routes!(control_point_summary))
}

/// Store a batch of ground control points (all or nothing; idempotent by `batch_id`).
#[utoipa::path(
    post,
    path = "/v1/control-points",
    tag = "control-points",
    request_body = ControlPointBatchDto,
    responses(
        (status = 200, description = "Stored, or replayed", body = IngestResponse),
        (status = 409, description = "batch_conflict: the batch_id is stored with other content; sample_conflict: samples whose key is stored (or earlier in the batch) with other values, each index in details; nothing stored", body = ErrorBody),
        (status = 400, description = "Malformed JSON", body = ErrorBody),
        (status = 401, description = "Missing or wrong token", body = ErrorBody),
        (status = 413, description = "Too many points or too large a body", body = ErrorBody),
        (status = 415, description = "Body not sent as application/json", body = ErrorBody),
        (status = 422, description = "Invalid points (invalid_samples, with index, field and reason), batch id or empty batch", body = ErrorBody),
        (status = 503, description = "Database unavailable", body = ErrorBody),
    ),
    security((), ("bearer" = []))
)]
async fn ingest_control_points(
    State(app): State<App>,
    ApiJson(batch): ApiJson<ControlPointBatchDto>,
) -> ApiResult<Json<IngestResponse>> {
    check_batch(&app, &batch.batch_id, batch.points.len(), "point")?;
    let points =
        parse_control_points(&batch.points).map_err(|errors| refused_items(errors, "points"))?;
    let outcome = control_points::ingest(&app, &batch.batch_id, &points).await?;
    Ok(answer(batch.batch_id, outcome))
}

/// The window of `GET /v1/control-points/summary`; both bounds optional.
#[derive(Debug, Clone, Default, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub struct SummaryQuery {
    /// Points with `t >= start` (RFC 3339 UTC); unbounded when absent.
    #[param(
        example = "2022-01-03T00:00:00Z",
        pattern = "^[0-9]{4}-(0[1-9]|1[0-2])-(0[1-9]|[12][0-9]|3[01])T([01][0-9]|2[0-3]):[0-5][0-9]:([0-5][0-9]|60)(\\.[0-9]{1,9})?Z$"
    )]
    pub start: Option<String>,
    /// Points with `t < end` (RFC 3339 UTC); unbounded when absent.
    #[param(
        example = "2022-01-06T00:00:00Z",
        pattern = "^[0-9]{4}-(0[1-9]|1[0-2])-(0[1-9]|[12][0-9]|3[01])T([01][0-9]|2[0-3]):[0-5][0-9]:([0-5][0-9]|60)(\\.[0-9]{1,9})?Z$"
    )]
    pub end: Option<String>,
}

/// Control points stored in one UTC day for one pair.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct DailyControlPointsDto {
    /// The UTC day, `YYYY-MM-DD`.
    #[schema(example = "2022-01-03")]
    pub day: String,
    /// The attitude mode the images were taken in.
    #[schema(example = "ss23")]
    pub pair: String,
    pub points: u64,
    /// Distinct images among the points.
    pub images: u64,
}

impl From<&DailyControlPoints> for DailyControlPointsDto {
    fn from(d: &DailyControlPoints) -> Self {
        let (year, month, day, ..) = d.day.to_utc();
        Self {
            day: format!("{year:04}-{month:02}-{day:02}"),
            pair: d.pair.as_str().to_owned(),
            points: d.points,
            images: d.images,
        }
    }
}

/// A query parameter that cannot be used, for the 422 `details`.
#[derive(Debug, Clone, Serialize)]
struct ParamError {
    field: &'static str,
    reason: String,
}

fn parse_window(query: &SummaryQuery) -> ApiResult<(Option<Instant>, Option<Instant>)> {
    let mut errors = Vec::new();
    let mut parse = |field: &'static str, text: &Option<String>| {
        text.as_deref()
            .map(str::parse::<Instant>)
            .transpose()
            .unwrap_or_else(|e| {
                errors.push(ParamError {
                    field,
                    reason: e.to_string(),
                });
                None
            })
    };
    let start = parse("start", &query.start);
    let end = parse("end", &query.end);
    if let (Some(start), Some(end)) = (start, end)
        && end < start
    {
        errors.push(ParamError {
            field: "end",
            reason: format!("end {end} is before start {start}"),
        });
    }
    if errors.is_empty() {
        Ok((start, end))
    } else {
        Err(
            ApiError::unprocessable("invalid_parameters", "invalid start or end")
                .with_details(errors),
        )
    }
}

/// Control points stored per UTC day and pair, with `start <= t < end`; by day, then pair.
#[utoipa::path(
    get,
    path = "/v1/control-points/summary",
    tag = "control-points",
    params(SummaryQuery),
    responses(
        (status = 200, description = "Per UTC day and pair, days without points left out", body = [DailyControlPointsDto]),
        (status = 400, description = "Malformed query", body = ErrorBody),
        (status = 401, description = "Missing or wrong token", body = ErrorBody),
        (status = 422, description = "invalid_parameters: a bad time, or end before start", body = ErrorBody),
        (status = 503, description = "Database unavailable", body = ErrorBody),
    ),
    security((), ("bearer" = []))
)]
async fn control_point_summary(
    State(app): State<App>,
    query: Result<Query<SummaryQuery>, QueryRejection>,
) -> ApiResult<Json<Vec<DailyControlPointsDto>>> {
    let Query(query) = query.map_err(|e| ApiError::bad_request(e.body_text()))?;
    let (start, end) = parse_window(&query)?;
    let days = control_points::summary(&app, start, end).await?;
    Ok(Json(days.iter().map(DailyControlPointsDto::from).collect()))
}
