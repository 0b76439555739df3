//! `POST /v1/attitude/compensate`: one item, or `{"items": [..]}` up to the configured limit.
//!
//! What an item leaves out is found in storage: quaternions are SLERP-interpolated
//! between the stored valid samples that bracket `t` (within `max_telemetry_gap_s`),
//! u comes from the stored orbit (Hermite), and a missing `pass` is the orbit's.
//! A batch loads the telemetry it needs once per cluster of nearby times.

use axum::Json;
use axum::extract::rejection::JsonRejection;
use axum::extract::{FromRequest, Request, State};
use axum::response::{IntoResponse, Response};
use bytes::Bytes;
use nalgebra::{Rotation3, UnitQuaternion};
use serde::{Deserialize, Serialize};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::body::ChunkedBody;
use super::error::ErrorBody;
use super::extract::{self, ApiJson};
use super::{ApiError, ApiResult, AppState};
use crate::catalog::{CatalogSnapshot, Compensated, CompensationError};
use crate::domain::orbit::{
    OrbitTrack, Pass, arg_lat_deg_from_latitude, pass_of_arg_lat, wrap_deg,
};
use crate::domain::rotation::YawRollPitch;
use crate::domain::smoothing::interpolated_at;
use crate::domain::versions::VersionPolicy;
use crate::domain::{Instant, OrbitSample, Pair, PerSensor, Sensor, StarSample};
use crate::storage::{InstallationId, ModelId};
use crate::wire::{Parsed, QuaternionDto, SampleError};

pub fn router() -> OpenApiRouter<AppState> {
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
    #[schema(value_type = Option<String>, example = "2022-01-02T03:46:10.25Z")]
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
    #[schema(value_type = Option<String>, example = "2022-01-02T03:46:10.25Z")]
    pub t: Option<Parsed<Instant>>,
    pub arg_lat_deg: Option<f64>,
    pub lat_deg: Option<f64>,
    #[schema(value_type = Option<String>)]
    pub pass: Option<Parsed<Pass>>,
    pub q_j2000_from_sensor: Option<SensorQuaternionsDto>,
}

impl CompensationRequestDto {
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

#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct BlendPart<'a> {
    #[schema(value_type = String)]
    pub model_version: &'a ModelId,
    pub weight: f64,
}

/// One compensated attitude (CONTRACT); the version ids borrow from the catalog snapshot.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct CompensationResultDto<'a> {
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
    pub model_version: Option<&'a ModelId>,
    /// The installation version that produced that model (or, for ss23, the nearest one).
    #[schema(value_type = String)]
    pub installation_version: &'a InstallationId,
    /// With `version_policy = "interpolate"`: the two versions blended and their weights.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub blend: Option<[BlendPart<'a>; 2]>,
}

impl<'a> CompensationResultDto<'a> {
    pub(super) fn new(item: &Item, compensated: Compensated<'a>, arg_lat_deg: f64) -> Self {
        Self {
            t: item.t,
            pair: item.pair,
            q_j2000_from_body: to_dto(&compensated.r_j2000_from_body),
            q_j2000_from_body_initial: to_dto(&compensated.r_j2000_from_body_initial),
            lfe_arcsec: compensated.lfe_arcsec,
            arg_lat_deg,
            model_version: compensated.model_version,
            installation_version: compensated.installation_version,
            blend: compensated.blend.map(|parts| {
                parts.map(|(model_version, weight)| BlendPart {
                    model_version,
                    weight,
                })
            }),
        }
    }
}

/// `{"results": [..]}`, for the schema: the handler writes it in chunks.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct CompensationBatchDto<'a> {
    pub results: Vec<CompensationResultDto<'a>>,
}

/// The 200 body, for the schema: one result for one item, `{"results": [..]}` for a batch.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
#[serde(untagged)]
pub enum CompensationResponseDto<'a> {
    One(CompensationResultDto<'a>),
    Batch(CompensationBatchDto<'a>),
}

/// Where an item's orbit position comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Position {
    ArgLat(f64),
    Latitude { lat_deg: f64, pass: Option<Pass> },
    FromOrbit,
}

/// An item parsed at the boundary.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Item {
    pub(super) pair: Pair,
    pub(super) t: Instant,
    pub(super) position: Position,
    pub(super) quaternions: Option<(UnitQuaternion<f64>, UnitQuaternion<f64>)>,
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

/// The stored telemetry and orbit around a batch's times.
#[derive(Debug, Default)]
pub(super) struct Context {
    /// Valid samples per sensor, sorted by time.
    pub(super) star: PerSensor<Vec<(Instant, UnitQuaternion<f64>)>>,
    pub(super) orbit: Vec<OrbitSample>,
}

/// Gap between item times that starts a new storage query.
const CLUSTER_GAP_S: f64 = 600.0;

pub(super) async fn load_context(state: &AppState, items: &[Item]) -> ApiResult<Context> {
    load_context_around(state, items, state.config.compensation.max_telemetry_gap_s).await
}

/// [`load_context`] with the star samples within `star_margin_s` of each item's time.
pub(super) async fn load_context_around(
    state: &AppState,
    items: &[Item],
    star_margin_s: f64,
) -> ApiResult<Context> {
    let mut context = Context::default();
    let orbit_margin = state.config.compensation.max_orbit_gap_s;
    for (need_star, margin) in [(true, star_margin_s), (false, orbit_margin)] {
        let mut times: Vec<Instant> = items
            .iter()
            .filter(|i| {
                if need_star {
                    i.quaternions.is_none()
                } else {
                    matches!(
                        i.position,
                        Position::FromOrbit | Position::Latitude { pass: None, .. }
                    )
                }
            })
            .map(|i| i.t)
            .collect();
        times.sort();
        let mut start = 0;
        while start < times.len() {
            let mut end = start;
            while end + 1 < times.len() && times[end + 1].seconds_since(times[end]) <= CLUSTER_GAP_S
            {
                end += 1;
            }
            let (from, to) = (
                times[start].plus_seconds(-margin),
                times[end].plus_seconds(margin),
            );
            if need_star {
                let samples: Vec<StarSample> = state.store.star_samples(from, to).await?;
                for s in samples.into_iter().filter(|s| s.valid) {
                    context
                        .star
                        .get_mut(s.sensor)
                        .push((s.t, s.q_j2000_from_sensor));
                }
            } else {
                context
                    .orbit
                    .extend(state.store.orbit_samples(from, to).await?);
            }
            start = end + 1;
        }
    }
    Ok(context)
}

fn to_dto(r: &Rotation3<f64>) -> QuaternionDto {
    UnitQuaternion::from_rotation_matrix(r).into()
}

/// The configuration compensation reads.
#[derive(Debug, Clone, Copy)]
pub(super) struct Settings {
    policy: VersionPolicy,
    inclination_deg: f64,
    altitude_m: f64,
    pub(super) max_telemetry_gap_s: f64,
    max_orbit_gap_s: f64,
}

impl Settings {
    pub(super) fn of(state: &AppState) -> Self {
        let c = &state.config;
        Self {
            policy: c.calibration.version_policy,
            inclination_deg: c.satellite.inclination_deg,
            altitude_m: c.satellite.altitude_m,
            max_telemetry_gap_s: c.compensation.max_telemetry_gap_s,
            max_orbit_gap_s: c.compensation.max_orbit_gap_s,
        }
    }
}

/// Why one item could not be resolved.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Unresolved {
    /// No model or installation version yet: the whole request is a 409.
    NoModel(String),
    /// The item's own problem: its field and the reason, for the 422 `details`.
    Field(&'static str, String),
}

/// The stored orbit of `context` as a track, if there is any usable one.
pub(super) fn orbit_track(context: &Context, settings: Settings) -> Option<OrbitTrack> {
    if context.orbit.is_empty() {
        None
    } else {
        OrbitTrack::new(&context.orbit, settings.max_orbit_gap_s).ok()
    }
}

/// One item's compensation and argument of latitude u: u from the item or the stored
/// orbit, quaternions from the item or the stored telemetry, then the catalog. Shared by
/// compensation and geolocation so both see the same attitude for the same `(pair, t)`.
pub(super) fn resolve<'s>(
    item: &Item,
    context: &Context,
    track: Option<&OrbitTrack>,
    snapshot: &'s CatalogSnapshot,
    settings: Settings,
) -> Result<(Compensated<'s>, f64), Unresolved> {
    let Settings {
        policy,
        inclination_deg,
        altitude_m,
        max_telemetry_gap_s,
        max_orbit_gap_s: _,
    } = settings;
    let orbit_u = || -> Result<f64, String> {
        let track = track.ok_or_else(|| format!("no stored orbit around {}", item.t))?;
        track.arg_lat_deg_at(item.t).map_err(|e| e.to_string())
    };
    let u = match item.position {
        Position::ArgLat(u) => Ok(u),
        Position::Latitude {
            lat_deg,
            pass: Some(pass),
        } => arg_lat_deg_from_latitude(lat_deg, pass, inclination_deg, altitude_m)
            .map_err(|e| e.to_string()),
        Position::Latitude {
            lat_deg,
            pass: None,
        } => orbit_u()
            .map_err(|e| {
                format!("pass is missing and cannot be taken from the orbit ({e}): send pass")
            })
            .and_then(|u| {
                arg_lat_deg_from_latitude(lat_deg, pass_of_arg_lat(u), inclination_deg, altitude_m)
                    .map_err(|e| e.to_string())
            }),
        Position::FromOrbit => orbit_u()
            .map_err(|e| format!("{e}: send arg_lat_deg or lat_deg + pass, or ingest the orbit")),
    };
    let u = match u {
        Ok(u) => wrap_deg(u),
        Err(reason) => return Err(Unresolved::Field("arg_lat_deg", reason)),
    };
    let (a, b) = item.pair.sensors();
    let quaternions = match item.quaternions {
        Some(q) => Ok(q),
        None => interpolated_at(context.star.get(a), item.t, max_telemetry_gap_s)
            .map_err(|e| format!("{a}: {e}"))
            .and_then(|qa| {
                interpolated_at(context.star.get(b), item.t, max_telemetry_gap_s)
                    .map(|qb| (qa, qb))
                    .map_err(|e| format!("{b}: {e}"))
            }),
    };
    let (qa, qb) = match quaternions {
        Ok(q) => q,
        Err(reason) => return Err(Unresolved::Field("q_j2000_from_sensor", reason)),
    };
    match snapshot.compensate(item.pair, item.t, &qa, &qb, u, policy) {
        Ok(c) => Ok((c, u)),
        Err(e @ (CompensationError::NoModel(_) | CompensationError::NoInstallation)) => {
            Err(Unresolved::NoModel(e.to_string()))
        }
        Err(e) => Err(Unresolved::Field("pair", e.to_string())),
    }
}

/// What a run of items could not do, by item index; shared with geolocation, whose points
/// fail the same two ways.
#[derive(Debug, Default)]
pub(super) struct Failures {
    no_model: Option<String>,
    fields: Vec<SampleError>,
}

impl Failures {
    pub(super) fn record(&mut self, index: usize, why: Unresolved) {
        match why {
            Unresolved::NoModel(message) => {
                self.no_model.get_or_insert(message);
            }
            Unresolved::Field(field, reason) => self.fields.push(SampleError {
                index,
                field: field.to_owned(),
                reason,
            }),
        }
    }

    fn merge(&mut self, other: Failures) {
        if self.no_model.is_none() {
            self.no_model = other.no_model;
        }
        self.fields.extend(other.fields);
    }

    fn is_empty(&self) -> bool {
        self.no_model.is_none() && self.fields.is_empty()
    }

    /// 409 when a model is missing (nothing the items could fix), else the 422 `invalid`
    /// makes of every item's reason; `None` when nothing failed.
    pub(super) fn into_error_with(
        self,
        invalid: impl FnOnce(Vec<SampleError>) -> ApiError,
    ) -> Option<ApiError> {
        if let Some(message) = self.no_model {
            return Some(ApiError::new(
                axum::http::StatusCode::CONFLICT,
                "no_model",
                message,
            ));
        }
        (!self.fields.is_empty()).then(|| invalid(self.fields))
    }

    fn into_error(self) -> Option<ApiError> {
        self.into_error_with(|fields| {
            ApiError::unprocessable(
                "invalid_items",
                format!("{} items cannot be compensated", fields.len()),
            )
            .with_details(fields)
        })
    }
}

/// Everything one compensation needs besides its items; shared by the threads of a batch.
struct Batch<'a> {
    context: &'a Context,
    track: Option<&'a OrbitTrack>,
    snapshot: &'a CatalogSnapshot,
    settings: Settings,
}

impl Batch<'_> {
    /// The items starting at `first_index`, as the comma-separated JSON of their results.
    /// After the first failure nothing more is written, but every failure is still recorded.
    fn write_results(&self, first_index: usize, items: &[Item]) -> Result<Vec<u8>, Failures> {
        let mut json = Vec::with_capacity(items.len() * RESULT_JSON_BYTES);
        let mut failures = Failures::default();
        for (k, item) in items.iter().enumerate() {
            match resolve(item, self.context, self.track, self.snapshot, self.settings) {
                Ok((c, u)) if failures.is_empty() => {
                    if k > 0 {
                        json.push(b',');
                    }
                    serde_json::to_writer(&mut json, &CompensationResultDto::new(item, c, u))
                        .expect("a result serialises to a Vec");
                }
                Ok(_) => {}
                Err(why) => failures.record(first_index + k, why),
            }
        }
        if failures.is_empty() {
            Ok(json)
        } else {
            Err(failures)
        }
    }
}

/// A result's JSON is about 455 bytes; buffers are sized for all of a chunk's results at
/// once, so a 45 MB answer is not grown by doubling (each growth copies what was written).
const RESULT_JSON_BYTES: usize = 512;

/// Below this many items a batch is answered on the request's own task.
const BLOCKING_THRESHOLD: usize = 256;

/// Items per thread below which splitting a batch costs more than it saves.
const MIN_ITEMS_PER_THREAD: usize = 4096;

/// `{"results": [..]}` for a batch: the items are cut into one contiguous chunk per core,
/// each compensated and serialised on its own thread, and the chunks sent in request order
/// as they are. Serialising is most of a large batch's time.
fn batch_body(
    items: &[Item],
    context: &Context,
    snapshot: &CatalogSnapshot,
    settings: Settings,
) -> Result<ChunkedBody, ApiError> {
    let track = orbit_track(context, settings);
    let batch = Batch {
        context,
        track: track.as_ref(),
        snapshot,
        settings,
    };
    let threads = std::thread::available_parallelism()
        .map_or(1, std::num::NonZero::get)
        .min(items.len() / MIN_ITEMS_PER_THREAD)
        .max(1);
    let chunk_len = items.len().div_ceil(threads).max(1);
    let chunks: Vec<Result<Vec<u8>, Failures>> = if threads == 1 {
        vec![batch.write_results(0, items)]
    } else {
        std::thread::scope(|scope| {
            let batch = &batch;
            let handles: Vec<_> = items
                .chunks(chunk_len)
                .enumerate()
                .map(|(k, chunk)| scope.spawn(move || batch.write_results(k * chunk_len, chunk)))
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("a compensation thread panicked"))
                .collect()
        })
    };
    let mut failures = Failures::default();
    let mut parts = Vec::with_capacity(chunks.len());
    for chunk in chunks {
        match chunk {
            Ok(json) => parts.push(json),
            Err(f) => failures.merge(f),
        }
    }
    if let Some(error) = failures.into_error() {
        return Err(error);
    }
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
        if !extract::is_json(req.headers()) {
            let ApiJson(request) = ApiJson::from_request(req, state).await?;
            return Ok(Self(request));
        }
        let bytes = Bytes::from_request(req, state)
            .await
            .map_err(JsonRejection::from)?;
        let large = bytes.len() >= extract::PARALLEL_PARSE_BYTES;
        let parse = move || {
            if let Some(items) = extract::parallel_array_items(&bytes, "items") {
                return Ok(Self(CompensationRequestDto {
                    items: Some(items),
                    ..CompensationRequestDto::default()
                }));
            }
            ApiJson::from_bytes(&bytes).map(|ApiJson(request)| Self(request))
        };
        if !large {
            return parse();
        }
        tokio::task::spawn_blocking(parse)
            .await
            .map_err(|e| ApiError::internal(format!("parsing task failed: {e}")))?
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
        (status = 409, description = "No model version yet", body = ErrorBody),
        (status = 413, body = ErrorBody),
        (status = 415, description = "Body not sent as application/json", body = ErrorBody),
        (status = 422, description = "Items that cannot be compensated, with index and reason", body = ErrorBody),
        (status = 503, body = ErrorBody),
    ),
    security((), ("bearer" = []))
)]
async fn compensate(
    State(state): State<AppState>,
    CompensationBody(request): CompensationBody,
) -> ApiResult<Response> {
    let (dtos, single) = request.into_items();
    let max = state.config.server.max_compensation_items;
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
    let context = load_context(&state, &items).await?;
    let snapshot = state.catalog.snapshot();
    let settings = Settings::of(&state);
    let count = items.len() as u64;
    if single {
        let item = &items[0];
        let track = orbit_track(&context, settings);
        let result = resolve(item, &context, track.as_ref(), &snapshot, settings)
            .map(|(c, u)| CompensationResultDto::new(item, c, u))
            .map_err(|why| {
                let mut failures = Failures::default();
                failures.record(0, why);
                failures
                    .into_error()
                    .expect("a recorded failure is an error")
            })?;
        metrics::counter!("alfe_compensations_total").increment(count);
        return Ok(Json(result).into_response());
    }
    let body = if items.len() >= BLOCKING_THRESHOLD {
        tokio::task::spawn_blocking(move || batch_body(&items, &context, &snapshot, settings))
            .await
            .map_err(|e| ApiError::internal(format!("compensation task failed: {e}")))??
    } else {
        batch_body(&items, &context, &snapshot, settings)?
    };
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
