//! Ingest: `POST /v1/telemetry/star-sensors` and `POST /v1/telemetry/orbit`.
//!
//! Every sample is validated first; any bad one refuses the whole batch (422 with
//! each bad sample's index and reason), so a batch is stored entirely or not at all.

use std::borrow::Cow;

use axum::Json;
use axum::extract::{FromRequest, Request, State};
use serde::{Deserialize, Serialize};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::error::ErrorBody;
use super::extract::{self, ApiJson};
use super::{ApiError, ApiResult};
use crate::app::App;
use crate::service::telemetry::{self, IngestError, OrbitFrame};
use crate::storage::IngestOutcome;
use crate::wire::{
    OrbitBatchDto, SampleError, StarBatchDto, parse_orbit_samples, parse_star_samples,
};

/// CONTRACT's answer to an ingest.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct IngestResponse {
    pub batch_id: String,
    /// Samples newly stored (0 on a replay).
    pub accepted: u64,
    /// Samples already stored (or repeated in the batch) with the same values.
    pub duplicates: u64,
    /// The batch id had been stored before: nothing new was written.
    pub replayed: bool,
    /// For a WGS84 orbit batch, the Earth orientation its J2000 conversion used:
    /// `finals2000A` (stored EOP covering the batch) or `none` (UT1 = UTC, no polar motion).
    /// `Cow` rather than `&'static str` so that a client can read it back.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eop: Option<Cow<'static, str>>,
}

const MAX_BATCH_ID_LEN: usize = 200;

pub fn router() -> OpenApiRouter<App> {
    OpenApiRouter::new()
        .routes(routes!(ingest_star_sensors))
        .routes(routes!(ingest_orbit))
}

/// The checks of a batch before its items: its id, and its size against
/// `max_batch_samples` (`item` names what it holds, singular).
pub(super) fn check_batch(app: &App, batch_id: &str, samples: usize, item: &str) -> ApiResult<()> {
    if batch_id.is_empty() || batch_id.len() > MAX_BATCH_ID_LEN {
        return Err(ApiError::unprocessable(
            "invalid_batch_id",
            format!("batch_id must be 1 to {MAX_BATCH_ID_LEN} characters"),
        ));
    }
    // PostgreSQL text cannot hold U+0000; refuse every control character on both backends.
    if let Some(c) = batch_id.chars().find(|c| c.is_control()) {
        return Err(ApiError::unprocessable(
            "invalid_batch_id",
            format!("batch_id must not contain control characters, found {c:?}"),
        ));
    }
    let max = app.config().server.max_batch_samples;
    if samples > max {
        return Err(ApiError::too_large(format!(
            "a batch holds at most {max} {item}s, this one has {samples}; split it"
        )));
    }
    if samples == 0 {
        return Err(ApiError::unprocessable(
            "empty_batch",
            format!("a batch needs at least one {item}"),
        ));
    }
    Ok(())
}

fn refused(errors: Vec<SampleError>) -> ApiError {
    refused_items(errors, "samples")
}

/// 422 `invalid_samples`: every bad item's index, field and reason.
pub(super) fn refused_items(errors: Vec<SampleError>, items: &str) -> ApiError {
    ApiError::unprocessable(
        "invalid_samples",
        format!(
            "{} invalid {items}: nothing of this batch was stored",
            errors.len()
        ),
    )
    .with_details(errors)
}

pub(super) fn answer(batch_id: String, outcome: IngestOutcome) -> Json<IngestResponse> {
    Json(IngestResponse {
        batch_id,
        accepted: outcome.accepted,
        duplicates: outcome.duplicates,
        replayed: outcome.replayed,
        eop: None,
    })
}

/// A star batch, read as [`ApiJson`] reads it, except that a large body is parsed off the
/// async workers, its samples on two threads ([`extract::parallel_batch`]): one sequential
/// client's 10 000-sample batches spend a fifth of their time in the parse.
struct StarBatchBody(StarBatchDto);

impl<S: Send + Sync> FromRequest<S> for StarBatchBody {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        extract::large_json(req, state, |body| {
            extract::parallel_batch(body, "samples")
                .map(|(batch_id, samples)| StarBatchDto { batch_id, samples })
        })
        .await
        .map(Self)
    }
}

/// Store a batch of star-sensor quaternions (all or nothing; idempotent by `batch_id`).
#[utoipa::path(
    post,
    path = "/v1/telemetry/star-sensors",
    tag = "telemetry",
    request_body = StarBatchDto,
    responses(
        (status = 200, description = "Stored, or replayed", body = IngestResponse),
        (status = 409, description = "batch_conflict: the batch_id is stored with other content; sample_conflict: samples whose key is stored (or earlier in the batch) with other values, each index in details; nothing stored", body = ErrorBody),
        (status = 400, description = "Malformed JSON", body = ErrorBody),
        (status = 401, description = "Missing or wrong token", body = ErrorBody),
        (status = 413, description = "Too many samples or too large a body", body = ErrorBody),
        (status = 415, description = "Body not sent as application/json", body = ErrorBody),
        (status = 422, description = "Invalid samples, with index and reason", body = ErrorBody),
        (status = 503, description = "Database unavailable", body = ErrorBody),
    ),
    security((), ("bearer" = []))
)]
async fn ingest_star_sensors(
    State(app): State<App>,
    StarBatchBody(batch): StarBatchBody,
) -> ApiResult<Json<IngestResponse>> {
    check_batch(&app, &batch.batch_id, batch.samples.len(), "sample")?;
    let samples = parse_star_samples(&batch.samples).map_err(refused)?;
    let outcome = telemetry::ingest_star(&app, &batch.batch_id, &samples).await?;
    Ok(answer(batch.batch_id, outcome))
}

/// Store a batch of orbit ephemeris samples (all or nothing; idempotent by `batch_id`).
#[utoipa::path(
    post,
    path = "/v1/telemetry/orbit",
    tag = "telemetry",
    request_body(
        description = "A JSON batch, or a CCSDS OEM 2.0 file (KVN) whose segments are all \
            EME2000 or all ITRF",
        content((OrbitBatchDto = "application/json"), (String = "application/ccsds-oem"))
    ),
    params((
        "batch_id" = Option<String>,
        Query,
        description = "An OEM's batch id; `oem-` and the 128-bit FNV-1a hash of its bytes when \
            absent (JSON batches carry theirs in the body)"
    )),
    responses(
        (status = 200, description = "Stored, or replayed", body = IngestResponse),
        (status = 409, description = "batch_conflict: the batch_id is stored with other content; sample_conflict: samples whose key is stored (or earlier in the batch) with other values, each index in details; nothing stored", body = ErrorBody),
        (status = 400, description = "Malformed JSON", body = ErrorBody),
        (status = 401, description = "Missing or wrong token", body = ErrorBody),
        (status = 413, description = "Too many samples or too large a body", body = ErrorBody),
        (status = 415, description = "Body neither application/json nor application/ccsds-oem", body = ErrorBody),
        (status = 422, description = "Invalid samples or frame", body = ErrorBody),
        (status = 503, description = "Database unavailable", body = ErrorBody),
    ),
    security((), ("bearer" = []))
)]
async fn ingest_orbit(
    State(app): State<App>,
    ApiJson(batch): ApiJson<OrbitBatchDto>,
) -> ApiResult<Json<IngestResponse>> {
    check_batch(&app, &batch.batch_id, batch.samples.len(), "sample")?;
    let frame = match batch.frame.as_str() {
        "J2000" => OrbitFrame::J2000,
        "WGS84" => OrbitFrame::Wgs84,
        other => {
            return Err(ApiError::unprocessable(
                "unknown_frame",
                format!("frame must be J2000 or WGS84, got {other:?}"),
            ));
        }
    };
    let samples = parse_orbit_samples(&batch.samples).map_err(refused)?;
    let ingested = telemetry::ingest_orbit(&app, &batch.batch_id, samples, frame)
        .await
        .map_err(|e| match e {
            IngestError::Store(e) => e.into(),
            IngestError::Frame(e) => ApiError::unprocessable("invalid_samples", e.to_string()),
            IngestError::Task(message) => ApiError::internal(message),
        })?;
    let mut response = answer(batch.batch_id, ingested.outcome);
    response.0.eop = ingested
        .eop_applied
        .map(|applied| Cow::Borrowed(if applied { "finals2000A" } else { "none" }));
    Ok(response)
}
