//! `POST /v1/attitude/compensate`: one item, or `{"items": [..]}` up to the configured limit.
//!
//! What an item leaves out is found in storage: quaternions are SLERP-interpolated
//! between the stored valid samples that bracket `t` (within `max_telemetry_gap_s`),
//! u comes from the stored orbit (Hermite), and a missing `pass` is the orbit's.
//! A batch loads the telemetry it needs once per cluster of nearby times.

use axum::Json;
use axum::extract::{FromRequest, Request, State};
use axum::response::{IntoResponse, Response};
use bytes::Bytes;
use nalgebra::{Rotation3, UnitQuaternion};
use serde::{Deserialize, Serialize};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::body::ChunkedBody;
use super::error::ErrorBody;
use super::extract;
use super::pin::Pin;
use super::{ApiError, ApiResult};
use crate::app::App;
use crate::domain::orbit::Pass;
use crate::domain::rotation::YawRollPitch;
use crate::domain::{Instant, Pair, PerSensor, Sensor};
use crate::service::compensation::{
    BLOCKING_THRESHOLD, BatchError, Item, ItemFailure, Position, Prepared, Resolved,
};
use crate::storage::{AbsoluteId, InstallationId, ModelId};
use crate::wire::{Parsed, QuaternionDto, SampleError};

mod json;

pub fn router() -> OpenApiRouter<App> {
    OpenApiRouter::new().routes(routes!(compensate))
}

/// Quaternions `q_j2000_from_sensor` of the pair's two sensors.
#[derive(Debug, Clone, Copy, Default, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SensorQuaternionsDto {
    pub ss1: Option<QuaternionDto>,
    pub ss2: Option<QuaternionDto>,
    pub ss3: Option<QuaternionDto>,
}

/// One compensation item (CONTRACT).
#[derive(Debug, Clone, Default, Deserialize, utoipa::ToSchema)]
pub struct CompensationItemDto {
    #[schema(value_type = Option<String>, example = "ss12")]
    pub pair: Option<Parsed<Pair>>,
    #[schema(value_type = Option<String>, example = "2022-01-02T03:46:10.25Z", pattern = "^[0-9]{4}-(0[1-9]|1[0-2])-(0[1-9]|[12][0-9]|3[01])T([01][0-9]|2[0-3]):[0-5][0-9]:([0-5][0-9]|60)(\\.[0-9]{1,9})?Z$")]
    pub t: Option<Parsed<Instant>>,
    /// Argument of latitude, degrees in [0, 360).
    pub arg_lat_deg: Option<f64>,
    /// Geodetic latitude of the sub-satellite point, with `pass`.
    pub lat_deg: Option<f64>,
    /// `ascending` or `descending`.
    #[schema(value_type = Option<String>)]
    pub pass: Option<Parsed<Pass>>,
    pub q_j2000_from_sensor: Option<SensorQuaternionsDto>,
}

/// A single item, or `{"items": [...]}`.
///
/// The single item's fields are spelled out rather than `#[serde(flatten)]`ed: flatten
/// buffers every field through an intermediate value, which costs a single request a
/// good share of its time.
#[derive(Debug, Clone, Default, Deserialize, utoipa::ToSchema)]
pub struct CompensationRequestDto {
    pub items: Option<Vec<CompensationItemDto>>,
    #[schema(value_type = Option<String>, example = "ss12")]
    pub pair: Option<Parsed<Pair>>,
    #[schema(value_type = Option<String>, example = "2022-01-02T03:46:10.25Z", pattern = "^[0-9]{4}-(0[1-9]|1[0-2])-(0[1-9]|[12][0-9]|3[01])T([01][0-9]|2[0-3]):[0-5][0-9]:([0-5][0-9]|60)(\\.[0-9]{1,9})?Z$")]
    pub t: Option<Parsed<Instant>>,
    pub arg_lat_deg: Option<f64>,
    pub lat_deg: Option<f64>,
    #[schema(value_type = Option<String>)]
    pub pass: Option<Parsed<Pass>>,
    pub q_j2000_from_sensor: Option<SensorQuaternionsDto>,
    /// Serve with exactly this LFE version (and the rest of its calibration), whatever its
    /// status (CONTRACT "Reproducible answers").
    pub model_version: Option<String>,
    /// Serve with exactly this absolute version.
    pub absolute_version: Option<String>,
    /// Serve with the versions that were active at this time (RFC 3339).
    pub as_of: Option<String>,
}

impl CompensationRequestDto {
    fn pin(&self) -> Pin<'_> {
        Pin {
            model_version: self.model_version.as_deref(),
            absolute_version: self.absolute_version.as_deref(),
            as_of: self.as_of.as_deref(),
        }
    }

    /// The items of a batch, or the request itself as one item.
    fn into_items(self) -> (Vec<CompensationItemDto>, bool) {
        match self.items {
            Some(items) => (items, false),
            None => (
                vec![CompensationItemDto {
                    pair: self.pair,
                    t: self.t,
                    arg_lat_deg: self.arg_lat_deg,
                    lat_deg: self.lat_deg,
                    pass: self.pass,
                    q_j2000_from_sensor: self.q_j2000_from_sensor,
                }],
                true,
            ),
        }
    }
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize, utoipa::ToSchema)]
pub struct BlendPart {
    #[schema(value_type = String)]
    pub model_version: ModelId,
    pub weight: f64,
}

/// One compensated attitude (CONTRACT).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, utoipa::ToSchema)]
pub struct CompensationResultDto {
    #[schema(value_type = String)]
    pub t: Instant,
    #[schema(value_type = String)]
    pub pair: Pair,
    pub q_j2000_from_body: QuaternionDto,
    pub q_j2000_from_body_initial: QuaternionDto,
    #[schema(value_type = Object)]
    pub lfe_arcsec: YawRollPitch,
    pub arg_lat_deg: f64,
    /// The model version used; null for the reference pair ss23.
    #[schema(value_type = Option<String>)]
    pub model_version: Option<ModelId>,
    /// The installation version that produced that model (or, for ss23, the nearest one).
    #[schema(value_type = String)]
    pub installation_version: InstallationId,
    /// With `version_policy = "interpolate"`: the two versions blended and their weights.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub blend: Option<[BlendPart; 2]>,
    /// `q_j2000_from_body · R_ABS(u)`, when an absolute version covers `t` and u.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q_j2000_from_body_absolute: Option<QuaternionDto>,
    /// `R_ABS(u)`'s yaw/roll/pitch, arcsec, when one applies.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Object>)]
    pub absolute_arcsec: Option<YawRollPitch>,
    /// `R_ABS(u)`'s 1-σ per axis, arcsec, from the fit's covariance (image offsets included),
    /// when one applies (absent for versions fitted before alfe kept it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Object>)]
    pub absolute_sigma_arcsec: Option<YawRollPitch>,
    /// The absolute version applied; null when none covers `t` and u.
    #[schema(value_type = Option<String>)]
    pub absolute_version: Option<AbsoluteId>,
}

impl CompensationResultDto {
    pub(super) fn new(item: &Item, resolved: Resolved<'_>) -> Self {
        let Resolved {
            compensated,
            arg_lat_deg,
        } = resolved;
        Self {
            t: item.t,
            pair: item.pair,
            q_j2000_from_body: to_dto(&compensated.r_j2000_from_body),
            q_j2000_from_body_initial: to_dto(&compensated.r_j2000_from_body_initial),
            lfe_arcsec: compensated.lfe_arcsec,
            arg_lat_deg,
            model_version: compensated.model_version.copied(),
            installation_version: *compensated.installation_version,
            blend: compensated.blend.map(|parts| {
                parts.map(|(&model_version, weight)| BlendPart {
                    model_version,
                    weight,
                })
            }),
            q_j2000_from_body_absolute: compensated
                .absolute
                .as_ref()
                .map(|a| to_dto(&a.r_j2000_from_body)),
            absolute_arcsec: compensated.absolute.as_ref().map(|a| a.angles_arcsec),
            absolute_sigma_arcsec: compensated.absolute.as_ref().and_then(|a| a.sigma_arcsec),
            absolute_version: compensated.absolute.as_ref().map(|a| *a.version),
        }
    }
}

/// `{"results": [..]}`, for the schema: the handler writes it in chunks.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct CompensationBatchDto {
    pub results: Vec<CompensationResultDto>,
}

/// The 200 body, for the schema: one result for one item, `{"results": [..]}` for a batch.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
#[serde(untagged)]
pub enum CompensationResponseDto {
    One(Box<CompensationResultDto>),
    Batch(CompensationBatchDto),
}

fn to_dto(r: &Rotation3<f64>) -> QuaternionDto {
    UnitQuaternion::from_rotation_matrix(r).into()
}

fn parse_item(
    index: usize,
    dto: &CompensationItemDto,
    errors: &mut Vec<SampleError>,
) -> Option<Item> {
    let mut fail = |field: &str, reason: String| {
        errors.push(SampleError {
            index,
            field: field.to_owned(),
            reason,
        })
    };
    let pair = match &dto.pair {
        Some(Parsed(Ok(p))) => Some(*p),
        Some(Parsed(Err(e))) => {
            fail("pair", e.clone());
            None
        }
        None => {
            fail("pair", "required: ss12, ss13 or ss23".into());
            None
        }
    };
    let t = match &dto.t {
        Some(Parsed(Ok(t))) => Some(*t),
        Some(Parsed(Err(e))) => {
            fail("t", e.clone());
            None
        }
        None => {
            fail("t", "required: an RFC 3339 UTC time".into());
            None
        }
    };
    let position = match (
        dto.arg_lat_deg,
        dto.lat_deg,
        dto.pass.as_ref().map(|p| &p.0),
    ) {
        (Some(u), None, None) if u.is_finite() && (0.0..360.0).contains(&u) => {
            Some(Position::ArgLat(u))
        }
        (Some(u), None, None) => {
            fail(
                "arg_lat_deg",
                format!("must be a number in [0, 360), got {u}"),
            );
            None
        }
        (Some(_), _, _) => {
            fail(
                "arg_lat_deg",
                "give arg_lat_deg or lat_deg + pass, not both".into(),
            );
            None
        }
        (None, Some(lat), pass) if lat.is_finite() && (-90.0..=90.0).contains(&lat) => {
            match pass.cloned().transpose() {
                Ok(pass) => Some(Position::Latitude { lat_deg: lat, pass }),
                Err(e) => {
                    fail("pass", e);
                    None
                }
            }
        }
        (None, Some(lat), _) => {
            fail(
                "lat_deg",
                format!("must be a number in [-90, 90], got {lat}"),
            );
            None
        }
        (None, None, Some(_)) => {
            fail("pass", "pass needs lat_deg".into());
            None
        }
        (None, None, None) => Some(Position::FromOrbit),
    };
    let quaternions = match (&dto.q_j2000_from_sensor, pair) {
        (None, _) => Some(None),
        (Some(_), None) => None,
        (Some(q), Some(pair)) => {
            let given = PerSensor {
                ss1: q.ss1,
                ss2: q.ss2,
                ss3: q.ss3,
            };
            let (a, b) = pair.sensors();
            let mut parse = |s: Sensor| match given.get(s) {
                None => {
                    fail(
                        "q_j2000_from_sensor",
                        format!("{pair} needs {a} and {b}; {s} is missing"),
                    );
                    None
                }
                Some(q) => UnitQuaternion::try_from(*q)
                    .map_err(|e| fail("q_j2000_from_sensor", format!("{s}: {e}")))
                    .ok(),
            };
            match (parse(a), parse(b)) {
                (Some(qa), Some(qb)) => Some(Some((qa, qb))),
                _ => None,
            }
        }
    };
    Some(Item {
        pair: pair?,
        t: t?,
        position: position?,
        quaternions: quaternions?,
    })
}

/// Each item's failure as the 422 `details` name it: the field the client can change.
pub(super) fn item_error(index: usize, failure: ItemFailure) -> SampleError {
    let field = match failure {
        ItemFailure::Position(_) => "arg_lat_deg",
        ItemFailure::Telemetry(_) => "q_j2000_from_sensor",
        ItemFailure::Version(_) | ItemFailure::NoModel(_) => "pair",
    };
    SampleError {
        index,
        field: field.to_owned(),
        reason: failure.to_string(),
    }
}

/// 409 when a model is missing (nothing the items could fix), else the 422 `invalid` makes
/// of the failing items; a store failure as the store's.
pub(super) fn refused_with(
    e: BatchError,
    invalid: impl FnOnce(Vec<(usize, ItemFailure)>) -> ApiError,
) -> ApiError {
    match e {
        BatchError::Store(e) => e.into(),
        BatchError::NoModel(message) => ApiError::no_model(message),
        BatchError::Items(items) => invalid(items),
    }
}

fn refused(e: BatchError) -> ApiError {
    refused_with(e, |items| {
        ApiError::unprocessable(
            "invalid_items",
            format!("{} items cannot be compensated", items.len()),
        )
        .with_details(
            items
                .into_iter()
                .map(|(index, failure)| item_error(index, failure))
                .collect::<Vec<_>>(),
        )
    })
}

/// A result's JSON is 528–533 bytes with an absolute version (the HTTP benchmark's 100 000
/// items answer in 52.9–53.3 MB); buffers are sized for all of a chunk's results at once, so
/// the answer is not grown by doubling (each growth copies all that was written, and at 512
/// bytes a result the last growth copied a whole chunk). Pages never written are never
/// touched, so the slack costs nothing.
const RESULT_JSON_BYTES: usize = 640;

/// `{"results": [..]}` for a batch: each chunk of items is compensated and serialised on
/// its own thread, and the chunks sent in request order as they are. Serialising is most
/// of a large batch's time.
fn batch_body(prepared: &Prepared) -> Result<ChunkedBody, BatchError> {
    let parts = prepared.write_chunks(
        |items| Vec::with_capacity(items * RESULT_JSON_BYTES),
        |json: &mut Vec<u8>, item, resolved| {
            if !json.is_empty() {
                json.push(b',');
            }
            json::write_result(json, &CompensationResultDto::new(item, resolved));
        },
    )?;
    let mut body = ChunkedBody::default();
    body.push(Bytes::from_static(b"{\"results\":["));
    for (k, part) in parts.into_iter().filter(|p| !p.is_empty()).enumerate() {
        if k > 0 {
            body.push(Bytes::from_static(b","));
        }
        body.push(part);
    }
    body.push(Bytes::from_static(b"]}"));
    Ok(body)
}

/// The compensation request, read as [`ApiJson`] reads it, except that a large body is
/// parsed off the async workers, its items on two threads ([`extract::parallel_array_items`]).
struct CompensationBody(CompensationRequestDto);

impl<S: Send + Sync> FromRequest<S> for CompensationBody {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        extract::large_json(req, state, |body| {
            extract::parallel_array_items(body, "items").map(|items| CompensationRequestDto {
                items: Some(items),
                ..CompensationRequestDto::default()
            })
        })
        .await
        .map(Self)
    }
}

/// Compensated attitude for one item or a batch.
#[utoipa::path(
    post,
    path = "/v1/attitude/compensate",
    tag = "attitude",
    request_body = CompensationRequestDto,
    responses(
        (status = 200, description = "One result for one item; `{\"results\": [..]}` in request order for a batch",
            body = CompensationResponseDto),
        (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody),
        (status = 404, description = "A pinned version that does not exist", body = ErrorBody),
        (status = 409, description = "No model version yet", body = ErrorBody),
        (status = 413, body = ErrorBody),
        (status = 415, description = "Body not sent as application/json", body = ErrorBody),
        (status = 422, description = "Items that cannot be compensated, with index and reason", body = ErrorBody),
        (status = 503, body = ErrorBody),
    ),
    security((), ("bearer" = []))
)]
async fn compensate(
    State(app): State<App>,
    CompensationBody(request): CompensationBody,
) -> ApiResult<Response> {
    let selection = request.pin().selection()?;
    let (dtos, single) = request.into_items();
    let max = app.config().server.max_compensation_items;
    if dtos.len() > max {
        return Err(ApiError::too_large(format!(
            "at most {max} items per request, got {}",
            dtos.len()
        )));
    }
    let mut errors = Vec::new();
    let items: Vec<Item> = dtos
        .iter()
        .enumerate()
        .filter_map(|(i, dto)| parse_item(i, dto, &mut errors))
        .collect();
    if !errors.is_empty() {
        return Err(ApiError::unprocessable(
            "invalid_items",
            format!("{} invalid fields in the request", errors.len()),
        )
        .with_details(errors));
    }
    let count = items.len() as u64;
    let prepared = Prepared::load(&app, items, selection).await?;
    if single {
        let item = &prepared.items()[0];
        let result = prepared
            .resolve(item)
            .map(|resolved| CompensationResultDto::new(item, resolved))
            .map_err(|failure| refused(BatchError::of_one(failure)))?;
        metrics::counter!("alfe_compensations_total").increment(count);
        return Ok(Json(result).into_response());
    }
    let body = if prepared.items().len() >= BLOCKING_THRESHOLD {
        tokio::task::spawn_blocking(move || batch_body(&prepared))
            .await
            .map_err(|e| ApiError::internal(format!("compensation task failed: {e}")))?
    } else {
        batch_body(&prepared)
    }
    .map_err(refused)?;
    metrics::counter!("alfe_compensations_total").increment(count);
    Ok((
        [(
            axum::http::header::CONTENT_TYPE,
            axum::http::HeaderValue::from_static("application/json"),
        )],
        axum::body::Body::new(body),
    )
        .into_response())
}
