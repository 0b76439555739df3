//! `POST /v1/geolocate` and `POST /v1/accuracy` (METHOD steps 7–8, eq 15–17).
//!
//! A point's line geometry is found the way compensation finds an item's attitude: the
//! stored star samples are SLERP-interpolated at `t` and compensated through the catalog
//! ([`attitude::resolve`]), and the satellite's J2000 state comes from the stored orbit
//! (Hermite). The Earth's orientation is `frames::r_wgs84_from_j2000` with the stored EOP
//! (`POST /v1/admin/eop`, `alfe eop load`) when they cover the request's times, answering
//! `"eop": "finals2000A"`; otherwise UT1 = UTC, no polar motion, and `"eop": "none"`.
//! The camera is the configured one (in the realised body frame), light as a physical signal
//! ([`LightModel::default`]).

use std::sync::Arc;

use axum::Json;
use axum::extract::State;
use serde::{Deserialize, Serialize};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::attitude::{self, Context, Failures, Item, Position, Settings, Unresolved};
use super::error::ErrorBody;
use super::extract::ApiJson;
use super::{ApiError, ApiResult, AppState};
use crate::catalog::CatalogSnapshot;
use crate::domain::eop::EopTable;
use crate::domain::frames::{self, EarthOrientation};
use crate::domain::geolocation::{
    AccuracyStats, Camera, Geodetic, LightModel, LineGeometry, accuracy_stats, geolocate,
    point_error_px,
};
use crate::domain::orbit::OrbitTrack;
use crate::domain::smoothing::smoothed_at;
use crate::domain::{Instant, Pair, Sensor};
use crate::wire::SampleError;

pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(geolocate_points))
        .routes(routes!(accuracy))
}

/// The terrain heights `intersect_ellipsoid` accepts, checked at the boundary so a bad
/// height is reported against its field.
const HEIGHT_RANGE_M: std::ops::Range<f64> = -11_000.0..100_000.0;

/// Requests at least this large are computed on a blocking thread: each point costs a
/// frame rotation and an ellipsoid intersection, which would stall the async workers.
const BLOCKING_THRESHOLD: usize = 256;

/// One pixel to geolocate.
#[derive(Debug, Clone, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct GeolocatePointDto {
    /// The line time.
    #[schema(example = "2022-01-02T03:46:10.25Z")]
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
    #[schema(example = "2022-01-02T03:46:10.25Z")]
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
}

/// A point parsed at the boundary.
#[derive(Debug, Clone, Copy)]
struct Target {
    t: Instant,
    sample: f64,
    height_m: f64,
}

fn parse_pair(pair: &str) -> ApiResult<Pair> {
    pair.parse::<Pair>()
        .map_err(|e| ApiError::unprocessable("invalid_pair", format!("pair: {e}")))
}

fn check_count(state: &AppState, n: usize) -> ApiResult<()> {
    let max = state.config.server.max_compensation_items;
    if n > max {
        return Err(ApiError::too_large(format!(
            "at most {max} points per request, got {n}"
        )));
    }
    Ok(())
}

/// The configured camera. The configuration was validated at start-up, so a failure here
/// is the service's fault, not the client's.
fn camera(state: &AppState) -> ApiResult<Camera> {
    let c = &state.config.satellite.camera;
    let q = state
        .config
        .camera_rotation()
        .map_err(|e| ApiError::internal(e.to_string()))?;
    Ok(Camera {
        r_body_from_camera: q.to_rotation_matrix(),
        focal_length_m: c.focal_length_m,
        pixel_pitch_m: c.pixel_pitch_m,
        samples: c.samples,
        center_sample: c.center_sample,
    })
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

/// A line's geometry with the initial and the compensated attitude.
#[derive(Debug, Clone, Copy)]
struct Line {
    initial: LineGeometry,
    compensated: LineGeometry,
}

/// Finds the line geometry of a pair at any stored time, remembering the last one: the
/// pixels of one image line share their time, and the frame rotation dominates the cost.
struct Lines<'a> {
    pair: Pair,
    eop: Option<&'a EopTable>,
    context: &'a Context,
    track: Option<OrbitTrack>,
    snapshot: &'a CatalogSnapshot,
    settings: Settings,
    /// Half-width of the star-sensor smoothing window, seconds.
    smoothing_s: f64,
    last: Option<(Instant, Line)>,
}

impl<'a> Lines<'a> {
    fn new(
        pair: Pair,
        context: &'a Context,
        snapshot: &'a CatalogSnapshot,
        settings: Settings,
        smoothing_s: f64,
        eop: Option<&'a EopTable>,
    ) -> Self {
        Self {
            pair,
            eop,
            context,
            track: attitude::orbit_track(context, settings),
            snapshot,
            settings,
            smoothing_s,
            last: None,
        }
    }

    fn at(&mut self, t: Instant) -> Result<Line, Unresolved> {
        if let Some((last_t, line)) = self.last
            && last_t == t
        {
            return Ok(line);
        }
        let track = self
            .track
            .as_ref()
            .ok_or_else(|| Unresolved::Field("t", format!("no stored orbit around {t}")))?;
        let (position, velocity) = track
            .state_at(t)
            .map_err(|e| Unresolved::Field("t", format!("outside the ingested orbit: {e}")))?;
        let (a, b) = self.pair.sensors();
        let smoothed = |s: Sensor| {
            smoothed_at(
                self.context.star.get(s),
                t,
                self.smoothing_s,
                self.settings.max_telemetry_gap_s,
            )
            .map_err(|e| {
                Unresolved::Field("t", format!("outside the ingested telemetry: {s}: {e}"))
            })
        };
        let item = Item {
            pair: self.pair,
            t,
            position: Position::FromOrbit,
            quaternions: Some((smoothed(a)?, smoothed(b)?)),
        };
        let (compensated, _) = attitude::resolve(
            &item,
            self.context,
            Some(track),
            self.snapshot,
            self.settings,
        )
        .map_err(|e| match e {
            // Both the orbit and the star telemetry are looked up by the point's
            // time: that is the field the client can change.
            Unresolved::Field("arg_lat_deg" | "q_j2000_from_sensor", reason) => {
                Unresolved::Field("t", format!("outside the ingested telemetry: {reason}"))
            }
            other => other,
        })?;
        let base = LineGeometry {
            r_wgs84_from_j2000: frames::r_wgs84_from_j2000(
                t,
                self.eop.and_then(|table| table.interpolate(t)).as_ref(),
            ),
            r_j2000_from_body: compensated.r_j2000_from_body_initial,
            position_j2000_m: position,
            velocity_j2000_mps: velocity,
        };
        let line = Line {
            initial: base,
            compensated: LineGeometry {
                r_j2000_from_body: compensated.r_j2000_from_body,
                ..base
            },
        };
        self.last = Some((t, line));
        Ok(line)
    }
}

/// A geolocation failure after the boundary checks: the ray missed the Earth.
fn missed(e: crate::domain::Error) -> Unresolved {
    Unresolved::Field("sample", e.to_string())
}

/// The shared inputs of a request's computation, owned so it can move to a blocking thread.
struct Job {
    pair: Pair,
    eop: Option<Arc<EopTable>>,
    targets: Vec<Target>,
    context: Context,
    smoothing_s: f64,
    snapshot: Arc<CatalogSnapshot>,
    settings: Settings,
    camera: Camera,
}

impl Job {
    async fn load(state: &AppState, pair: Pair, targets: Vec<Target>) -> ApiResult<Self> {
        let smoothing_s = state.config.geolocation.attitude_smoothing_s;
        let items: Vec<Item> = targets
            .iter()
            .map(|target| Item {
                pair,
                t: target.t,
                position: Position::FromOrbit,
                quaternions: None,
            })
            .collect();
        Ok(Self {
            pair,
            eop: state.eop_table(),
            context: attitude::load_context_around(
                state,
                &items,
                smoothing_s + state.config.compensation.max_telemetry_gap_s,
            )
            .await?,
            smoothing_s,
            targets,
            snapshot: state.catalog.snapshot(),
            settings: Settings::of(state),
            camera: camera(state)?,
        })
    }

    /// Runs `f` here for small jobs, on a blocking thread for large ones.
    async fn run<T: Send + 'static>(
        self,
        f: impl FnOnce(&Self) -> ApiResult<T> + Send + 'static,
    ) -> ApiResult<T> {
        if self.targets.len() >= BLOCKING_THRESHOLD {
            tokio::task::spawn_blocking(move || f(&self))
                .await
                .map_err(|e| ApiError::internal(format!("geolocation task failed: {e}")))?
        } else {
            f(&self)
        }
    }

    fn lines(&self) -> Lines<'_> {
        Lines::new(
            self.pair,
            &self.context,
            &self.snapshot,
            self.settings,
            self.smoothing_s,
            self.eop.as_deref(),
        )
    }

    /// `"finals2000A"` when the stored EOP cover every point's time, else `"none"`
    /// (UT1 = UTC, no polar motion), as CONTRACT asks.
    fn eop_label(&self) -> &'static str {
        match &self.eop {
            Some(table)
                if self
                    .targets
                    .iter()
                    .all(|t| table.interpolate(t.t).is_some()) =>
            {
                "finals2000A"
            }
            _ => "none",
        }
    }

    fn geolocate(&self, compensated: bool) -> ApiResult<Vec<GeodeticDto>> {
        let mut lines = self.lines();
        let mut failures = Failures::default();
        let mut points = Vec::with_capacity(self.targets.len());
        for (index, target) in self.targets.iter().enumerate() {
            let point = lines.at(target.t).and_then(|line| {
                let geometry = if compensated {
                    line.compensated
                } else {
                    line.initial
                };
                geolocate(
                    &geometry,
                    &self.camera,
                    target.sample,
                    target.height_m,
                    LightModel::default(),
                )
                .map_err(missed)
            });
            match point {
                Ok(p) => points.push(p.into()),
                Err(e) => failures.record(index, e),
            }
        }
        if let Some(error) = failures.into_error_with(|errors| invalid(errors, "points")) {
            return Err(error);
        }
        Ok(points)
    }

    /// Eq (16–17) over `references` (one per target), for both attitudes.
    fn accuracy(&self, references: &[Geodetic], gsd_m: f64) -> ApiResult<AccuracyResponseDto> {
        let mut lines = self.lines();
        let mut failures = Failures::default();
        let (mut initial, mut compensated) = (Vec::new(), Vec::new());
        for (index, (target, reference)) in self.targets.iter().zip(references).enumerate() {
            let errors = lines.at(target.t).and_then(|line| {
                // The ground-track direction: the satellite's Earth-fixed velocity.
                let eop = self
                    .eop
                    .as_deref()
                    .and_then(|table| table.interpolate(target.t));
                let (_, track) = EarthOrientation::exact(target.t, eop.as_ref())
                    .state_wgs84_from_j2000(
                        &line.initial.position_j2000_m,
                        &line.initial.velocity_j2000_mps,
                    );
                let error = |geometry: &LineGeometry| {
                    geolocate(
                        geometry,
                        &self.camera,
                        target.sample,
                        target.height_m,
                        LightModel::default(),
                    )
                    .map(|g| point_error_px(&g, reference, &track, gsd_m))
                    .map_err(missed)
                };
                Ok((error(&line.initial)?, error(&line.compensated)?))
            });
            match errors {
                Ok((i, c)) => {
                    initial.push(i);
                    compensated.push(c);
                }
                Err(e) => failures.record(index, e),
            }
        }
        if let Some(error) = failures.into_error_with(|errors| invalid(errors, "check points")) {
            return Err(error);
        }
        Ok(AccuracyResponseDto {
            initial: accuracy_stats(&initial).into(),
            compensated: accuracy_stats(&compensated).into(),
        })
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
        (status = 409, description = "No model version yet", body = ErrorBody),
        (status = 413, body = ErrorBody),
        (status = 415, description = "Body not sent as application/json", body = ErrorBody),
        (status = 422, description = "Points that cannot be geolocated, with index, field and reason", body = ErrorBody),
        (status = 503, body = ErrorBody),
    ),
    security((), ("bearer" = []))
)]
async fn geolocate_points(
    State(state): State<AppState>,
    ApiJson(request): ApiJson<GeolocateRequestDto>,
) -> ApiResult<Json<GeolocateResponseDto>> {
    check_count(&state, request.points.len())?;
    let pair = parse_pair(&request.pair)?;
    let camera = camera(&state)?;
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
    let compensated = request.compensated.unwrap_or(true);
    let count = targets.len() as u64;
    let job = Job::load(&state, pair, targets).await?;
    let eop = job.eop_label();
    let points = job.run(move |job| job.geolocate(compensated)).await?;
    metrics::counter!("alfe_geolocations_total").increment(count);
    Ok(Json(GeolocateResponseDto { points, eop }))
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
        (status = 409, description = "No model version yet", body = ErrorBody),
        (status = 413, body = ErrorBody),
        (status = 415, description = "Body not sent as application/json", body = ErrorBody),
        (status = 422, description = "Check points that cannot be geolocated, with index, field and reason", body = ErrorBody),
        (status = 503, body = ErrorBody),
    ),
    security((), ("bearer" = []))
)]
async fn accuracy(
    State(state): State<AppState>,
    ApiJson(request): ApiJson<AccuracyRequestDto>,
) -> ApiResult<Json<AccuracyResponseDto>> {
    check_count(&state, request.check_points.len())?;
    let pair = parse_pair(&request.pair)?;
    let gsd_m = request.gsd_m;
    if !(gsd_m.is_finite() && gsd_m > 0.0) {
        return Err(ApiError::unprocessable(
            "invalid_gsd",
            format!("gsd_m must be a positive number of metres, got {gsd_m}"),
        ));
    }
    let camera = camera(&state)?;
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
    Job::load(&state, pair, targets)
        .await?
        .run(move |job| job.accuracy(&references, gsd_m))
        .await
        .inspect(|result| state.record_accuracy(pair, gsd_m, result))
        .map(Json)
}
