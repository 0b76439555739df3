//! `POST /v1/geolocate` and `POST /v1/accuracy` (METHOD steps 7–8, eq 15–17): the points
//! are checked here and geolocated by `service::geolocation`. The answer's `"eop"` is
//! `"finals2000A"` when the stored EOP cover the request's times, else `"none"`.

use axum::Json;
use axum::extract::State;
use serde::{Deserialize, Serialize};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::error::ErrorBody;
use super::extract::ApiJson;
use super::pin::Pin;
use super::{ApiError, ApiResult};
use crate::app::App;
use crate::catalog::Selection;
use crate::domain::geolocation::{AccuracyStats, Camera, Geodetic};
use crate::domain::{Instant, Pair};
use crate::service::geolocation::{self, AttitudeChoice, GeolocationError, PointFailure, Target};
use crate::wire::SampleError;

pub fn router() -> OpenApiRouter<App> {
    OpenApiRouter::new()
        .routes(routes!(geolocate_points))
        .routes(routes!(accuracy))
}

/// The terrain heights `intersect_ellipsoid` accepts, checked at the boundary so a bad
/// height is reported against its field.
const HEIGHT_RANGE_M: std::ops::Range<f64> = -11_000.0..100_000.0;

/// One pixel to geolocate.
#[derive(Debug, Clone, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct GeolocatePointDto {
    /// The line time.
    #[schema(
        example = "2022-01-02T03:46:10.25Z",
        pattern = "^[0-9]{4}-(0[1-9]|1[0-2])-(0[1-9]|[12][0-9]|3[01])T([01][0-9]|2[0-3]):[0-5][0-9]:([0-5][0-9]|60)(\\.[0-9]{1,9})?Z$"
    )]
    pub t: String,
    /// Detector sample, 0 to `samples − 1` (fractions allowed).
    #[schema(example = 1499.5)]
    pub sample: f64,
    /// Geodetic height of the terrain, m (default 0).
    pub height_m: Option<f64>,
}

#[derive(Debug, Clone, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct GeolocateRequestDto {
    #[schema(example = "ss12")]
    pub pair: String,
    pub points: Vec<GeolocatePointDto>,
    /// Use the compensated attitude (default) or the initial one.
    pub compensated: Option<bool>,
    /// Geolocate with the absolute correction on top of the compensation (default false);
    /// 409 `not_covered` naming the points no absolute version covers.
    pub absolute: Option<bool>,
    /// Serve with exactly this LFE version (and the rest of its calibration), whatever its
    /// status (CONTRACT "Reproducible answers").
    pub model_version: Option<String>,
    /// Serve with exactly this absolute version.
    pub absolute_version: Option<String>,
    /// Serve with the versions that were active at this time (RFC 3339).
    pub as_of: Option<String>,
}

#[derive(Debug, Clone, Copy, Serialize, utoipa::ToSchema)]
pub struct GeodeticDto {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub height_m: f64,
}

impl From<Geodetic> for GeodeticDto {
    fn from(g: Geodetic) -> Self {
        Self {
            lat_deg: g.lat_deg,
            lon_deg: g.lon_deg,
            height_m: g.height_m,
        }
    }
}

#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct GeolocateResponseDto {
    /// One ground point per requested point, in request order.
    pub points: Vec<GeodeticDto>,
    /// Which Earth orientation parameters were applied: `none` (UT1 = UTC, no polar motion).
    #[schema(example = "none")]
    pub eop: &'static str,
}

/// A check point: a pixel and its surveyed ground position.
#[derive(Debug, Clone, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CheckPointDto {
    #[schema(
        example = "2022-01-02T03:46:10.25Z",
        pattern = "^[0-9]{4}-(0[1-9]|1[0-2])-(0[1-9]|[12][0-9]|3[01])T([01][0-9]|2[0-3]):[0-5][0-9]:([0-5][0-9]|60)(\\.[0-9]{1,9})?Z$"
    )]
    pub t: String,
    pub sample: f64,
    pub ref_lat_deg: f64,
    pub ref_lon_deg: f64,
    pub ref_height_m: f64,
}

#[derive(Debug, Clone, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct AccuracyRequestDto {
    #[schema(example = "ss12")]
    pub pair: String,
    /// Ground sample distance, m: errors are reported in pixels of it.
    #[schema(example = 20.0)]
    pub gsd_m: f64,
    pub check_points: Vec<CheckPointDto>,
    /// Serve with exactly this LFE version (and the rest of its calibration), whatever its
    /// status (CONTRACT "Reproducible answers").
    pub model_version: Option<String>,
    /// Serve with exactly this absolute version.
    pub absolute_version: Option<String>,
    /// Serve with the versions that were active at this time (RFC 3339).
    pub as_of: Option<String>,
}

/// Eq (16–17) in pixels: means `d_*` and RMS `m_*`, x across track (positive to the right
/// of the ground track), y along track (positive in the direction of flight).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, utoipa::ToSchema)]
pub struct AccuracyStatsDto {
    pub d_x: f64,
    pub d_y: f64,
    pub d_xy: f64,
    pub m_x: f64,
    pub m_y: f64,
    pub m_xy: f64,
    pub n: usize,
}

impl From<AccuracyStats> for AccuracyStatsDto {
    fn from(s: AccuracyStats) -> Self {
        Self {
            d_x: s.d_x,
            d_y: s.d_y,
            d_xy: s.d_xy,
            m_x: s.m_x,
            m_y: s.m_y,
            m_xy: s.m_xy,
            n: s.n,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct AccuracyResponseDto {
    /// With the attitude the pair's sensors give before compensation.
    pub initial: AccuracyStatsDto,
    /// With the compensated attitude.
    pub compensated: AccuracyStatsDto,
    /// With the absolute correction on top, when an absolute version covers every check point.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub absolute: Option<AccuracyStatsDto>,
}

fn pin(
    model_version: &Option<String>,
    absolute_version: &Option<String>,
    as_of: &Option<String>,
) -> ApiResult<Selection> {
    Pin {
        model_version: model_version.as_deref(),
        absolute_version: absolute_version.as_deref(),
        as_of: as_of.as_deref(),
    }
    .selection()
}

fn parse_pair(pair: &str) -> ApiResult<Pair> {
    pair.parse::<Pair>()
        .map_err(|e| ApiError::unprocessable("invalid_pair", format!("pair: {e}")))
}

fn check_count(app: &App, n: usize) -> ApiResult<()> {
    let max = app.config().server.max_compensation_items;
    if n > max {
        return Err(ApiError::too_large(format!(
            "at most {max} points per request, got {n}"
        )));
    }
    Ok(())
}

/// Checks what can be checked without storage: the time's format, the sample against the
/// detector, the height against the terrain range.
fn parse_target(
    index: usize,
    t: &str,
    sample: f64,
    height_m: f64,
    height_field: &str,
    camera: &Camera,
    errors: &mut Vec<SampleError>,
) -> Option<Target> {
    let mut fail = |field: &str, reason: String| {
        errors.push(SampleError {
            index,
            field: field.to_owned(),
            reason,
        })
    };
    let t = t
        .parse::<Instant>()
        .map_err(|e| fail("t", e.to_string()))
        .ok();
    let sample_ok = camera
        .look_camera(sample)
        .map_err(|e| fail("sample", e.to_string()))
        .is_ok();
    let height_ok = height_m.is_finite() && HEIGHT_RANGE_M.contains(&height_m);
    if !height_ok {
        fail(
            height_field,
            format!(
                "must be a terrain height in [{}, {}) m, got {height_m}",
                HEIGHT_RANGE_M.start, HEIGHT_RANGE_M.end
            ),
        );
    }
    (sample_ok && height_ok).then_some(Target {
        t: t?,
        sample,
        height_m,
    })
}

fn invalid(errors: Vec<SampleError>, what: &str) -> ApiError {
    ApiError::unprocessable(
        "invalid_points",
        format!("{} {what} cannot be geolocated", errors.len()),
    )
    .with_details(errors)
}

/// 409 without a model; else a 422 naming each point and the field the client can change.
fn refused(e: GeolocationError, what: &str) -> ApiError {
    match e {
        GeolocationError::Store(e) => e.into(),
        GeolocationError::Selection(e) => e.into(),
        GeolocationError::NoModel(message) => ApiError::no_model(message),
        GeolocationError::Task(message) => ApiError::internal(message),
        GeolocationError::NotCovered(indices) => ApiError::not_covered(indices, what),
        GeolocationError::Points(points) => invalid(
            points
                .into_iter()
                .map(|(index, failure)| {
                    let field = match failure {
                        PointFailure::Time(_) => "t",
                        PointFailure::Sample(_) => "sample",
                        PointFailure::Version(_) => "pair",
                    };
                    SampleError {
                        index,
                        field: field.to_owned(),
                        reason: failure.to_string(),
                    }
                })
                .collect(),
            what,
        ),
    }
}

/// Ground points of detector pixels (eq 15).
#[utoipa::path(
    post,
    path = "/v1/geolocate",
    tag = "geolocation",
    request_body = GeolocateRequestDto,
    responses(
        (status = 200, description = "One ground point per requested point, in request order", body = GeolocateResponseDto),
        (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody),
        (status = 404, description = "A pinned version that does not exist", body = ErrorBody),
        (status = 409, description = "No model version yet, or (`absolute`) no absolute version covers the points in `details`", body = ErrorBody),
        (status = 413, body = ErrorBody),
        (status = 415, description = "Body not sent as application/json", body = ErrorBody),
        (status = 422, description = "Points that cannot be geolocated, with index, field and reason", body = ErrorBody),
        (status = 503, body = ErrorBody),
    ),
    security((), ("bearer" = []))
)]
async fn geolocate_points(
    State(app): State<App>,
    ApiJson(request): ApiJson<GeolocateRequestDto>,
) -> ApiResult<Json<GeolocateResponseDto>> {
    check_count(&app, request.points.len())?;
    let pair = parse_pair(&request.pair)?;
    let selection = pin(
        &request.model_version,
        &request.absolute_version,
        &request.as_of,
    )?;
    let camera = app.settings().camera;
    let mut errors = Vec::new();
    let targets: Vec<Target> = request
        .points
        .iter()
        .enumerate()
        .filter_map(|(i, p)| {
            parse_target(
                i,
                &p.t,
                p.sample,
                p.height_m.unwrap_or(0.0),
                "height_m",
                &camera,
                &mut errors,
            )
        })
        .collect();
    if !errors.is_empty() {
        return Err(invalid(errors, "points"));
    }
    let attitude = match (request.compensated, request.absolute) {
        (Some(false), Some(true)) => {
            return Err(ApiError::unprocessable(
                "invalid_attitude",
                "the absolute correction sits on the compensated attitude: \
                 absolute: true needs compensated: true",
            ));
        }
        (_, Some(true)) => AttitudeChoice::Absolute,
        (Some(false), _) => AttitudeChoice::Initial,
        _ => AttitudeChoice::Compensated,
    };
    let geolocated = geolocation::geolocate_points(&app, pair, targets, attitude, selection)
        .await
        .map_err(|e| refused(e, "points"))?;
    Ok(Json(GeolocateResponseDto {
        points: geolocated
            .points
            .into_iter()
            .map(GeodeticDto::from)
            .collect(),
        eop: if geolocated.eop_applied {
            "finals2000A"
        } else {
            "none"
        },
    }))
}

/// Geolocation accuracy against check points (eq 16–17), before and after compensation.
#[utoipa::path(
    post,
    path = "/v1/accuracy",
    tag = "geolocation",
    request_body = AccuracyRequestDto,
    responses(
        (status = 200, description = "Statistics in pixels of gsd_m; errors are geolocated minus reference", body = AccuracyResponseDto),
        (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody),
        (status = 404, description = "A pinned version that does not exist", body = ErrorBody),
        (status = 409, description = "No model version yet", body = ErrorBody),
        (status = 413, body = ErrorBody),
        (status = 415, description = "Body not sent as application/json", body = ErrorBody),
        (status = 422, description = "Check points that cannot be geolocated, with index, field and reason", body = ErrorBody),
        (status = 503, body = ErrorBody),
    ),
    security((), ("bearer" = []))
)]
async fn accuracy(
    State(app): State<App>,
    ApiJson(request): ApiJson<AccuracyRequestDto>,
) -> ApiResult<Json<AccuracyResponseDto>> {
    check_count(&app, request.check_points.len())?;
    let pair = parse_pair(&request.pair)?;
    let selection = pin(
        &request.model_version,
        &request.absolute_version,
        &request.as_of,
    )?;
    let gsd_m = request.gsd_m;
    if !(gsd_m.is_finite() && gsd_m > 0.0) {
        return Err(ApiError::unprocessable(
            "invalid_gsd",
            format!("gsd_m must be a positive number of metres, got {gsd_m}"),
        ));
    }
    let camera = app.settings().camera;
    let mut errors = Vec::new();
    let mut references = Vec::with_capacity(request.check_points.len());
    let mut targets = Vec::with_capacity(request.check_points.len());
    for (i, p) in request.check_points.iter().enumerate() {
        let target = parse_target(
            i,
            &p.t,
            p.sample,
            p.ref_height_m,
            "ref_height_m",
            &camera,
            &mut errors,
        );
        let lat_ok = p.ref_lat_deg.is_finite() && (-90.0..=90.0).contains(&p.ref_lat_deg);
        if !lat_ok {
            errors.push(SampleError {
                index: i,
                field: "ref_lat_deg".into(),
                reason: format!("must be a number in [-90, 90], got {}", p.ref_lat_deg),
            });
        }
        if !p.ref_lon_deg.is_finite() {
            errors.push(SampleError {
                index: i,
                field: "ref_lon_deg".into(),
                reason: "must be a finite number".into(),
            });
        }
        if let Some(target) = target {
            targets.push(target);
            references.push(Geodetic {
                lat_deg: p.ref_lat_deg,
                lon_deg: p.ref_lon_deg,
                height_m: p.ref_height_m,
            });
        }
    }
    if !errors.is_empty() {
        return Err(invalid(errors, "check points"));
    }
    let accuracy = geolocation::accuracy(&app, pair, targets, references, gsd_m, selection)
        .await
        .map_err(|e| refused(e, "check points"))?;
    Ok(Json(AccuracyResponseDto {
        initial: accuracy.initial.into(),
        compensated: accuracy.compensated.into(),
        absolute: accuracy.absolute.map(Into::into),
    }))
}
