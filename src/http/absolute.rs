//! `/v1/absolute-versions` and `/v1/absolute-versions/{id}`: the absolute corrections
//! recalibration jobs fitted from ground control points (CONTRACT).

use axum::Json;
use axum::extract::{Path, State};
use serde::{Deserialize, Serialize};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::error::ErrorBody;
use super::{ApiError, ApiResult};
use crate::app::App;
use crate::domain::Instant;
use crate::domain::absolute::{AbsoluteCorrection, PenaltyScore};
use crate::domain::lifecycle::{Check, VersionStatus};
use crate::domain::model::PerAngle;
use crate::service::versions;
use crate::storage::{AbsoluteDetail, AbsoluteId, AbsoluteVersion, InstallationId};

pub fn router() -> OpenApiRouter<App> {
    OpenApiRouter::new()
        .routes(routes!(list_absolute_versions))
        .routes(routes!(get_absolute_version))
}

/// The residual statistics of a version's inliers, detector pixels.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ResidualPx {
    pub m_x: f64,
    pub m_y: f64,
    pub m_xy: f64,
}

/// An absolute version as listed (CONTRACT).
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct AbsoluteVersionSummary {
    #[schema(value_type = String)]
    pub id: AbsoluteId,
    #[schema(value_type = String)]
    pub epoch: Instant,
    #[schema(value_type = String)]
    pub window_start: Instant,
    #[schema(value_type = String)]
    pub window_end: Instant,
    /// Control points in the fit (outliers included).
    pub points: u64,
    /// Points left out as gross mismatches.
    pub outliers: u64,
    /// Points of the window without telemetry or orbit at their time (not in the fit).
    pub unusable: u64,
    pub images: u64,
    /// The arcs of u where the correction applies, `[from, to]` in degrees (`from > to`:
    /// the arc through 0°); nothing is applied elsewhere.
    pub arg_lat_coverage_deg: Vec<[f64; 2]>,
    pub residual_px: ResidualPx,
    /// The reference imagery's per-image offset σ the fit estimated, m.
    pub image_offset_sigma_m: f64,
    /// The curvature penalty λ per axis chosen by leave-images-out cross-validation
    /// (absent for versions fitted before alfe chose it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Object>)]
    pub penalty: Option<PerAngle<f64>>,
    /// The λ per axis whose posterior σ the correction carries: the smallest the held-out
    /// points cannot tell from `penalty` (within one standard error).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Object>)]
    pub sigma_penalty: Option<PerAngle<f64>>,
    /// The cross-validation's scores: each λ tried with the held-out points' RMS residual
    /// radius, pixels.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    #[schema(value_type = Vec<Object>)]
    pub cv: Vec<PenaltyScore>,
    /// The installation version whose relative compensation the correction sits on.
    #[schema(value_type = String)]
    pub installation_version: InstallationId,
    #[schema(value_type = String)]
    pub created_at: Instant,
    /// `candidate`, `active`, `rejected` (failed a gate; served only when pinned) or
    /// `retired` (CONTRACT "Reproducible answers").
    #[schema(value_type = String, example = "active")]
    pub status: VersionStatus,
    /// The quality gates of the job that stored it.
    #[schema(value_type = Vec<Object>)]
    pub checks: Vec<Check>,
}

/// One absolute version with its correction and every point's and image's residual.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct AbsoluteVersionDetail {
    #[serde(flatten)]
    pub summary: AbsoluteVersionSummary,
    /// `R_ABS(u)`: periodic cubic-spline control values (arcsec) and the covered arcs.
    #[schema(value_type = Object)]
    pub correction: AbsoluteCorrection,
    /// Per point `{arg_lat_deg, image, x_px, y_px, outlier}`, per image its offset and RMS.
    #[schema(value_type = Object)]
    pub detail: AbsoluteDetail,
}

impl From<&AbsoluteVersion> for AbsoluteVersionSummary {
    fn from(v: &AbsoluteVersion) -> Self {
        let s = &v.summary;
        Self {
            id: v.id,
            epoch: v.epoch,
            window_start: v.window_start,
            window_end: v.window_end,
            points: s.points,
            outliers: s.outliers,
            unusable: s.unusable,
            images: s.images,
            arg_lat_coverage_deg: v
                .coverage()
                .iter()
                .map(|arc| [arc.from_deg, arc.to_deg])
                .collect(),
            residual_px: ResidualPx {
                m_x: s.residual_px.m_x,
                m_y: s.residual_px.m_y,
                m_xy: s.residual_px.m_xy,
            },
            image_offset_sigma_m: s.image_offset_sigma_m,
            penalty: s.penalty,
            sigma_penalty: s.sigma_penalty,
            cv: s.cv.clone(),
            installation_version: v.installation_id,
            created_at: v.created_at,
            status: v.status,
            checks: v.checks.clone(),
        }
    }
}

/// Absolute-correction versions, newest first.
#[utoipa::path(
    get,
    path = "/v1/absolute-versions",
    tag = "models",
    responses(
        (status = 200, body = [AbsoluteVersionSummary]),
        (status = 401, body = ErrorBody),
        (status = 503, body = ErrorBody),
    ),
    security((), ("bearer" = []))
)]
async fn list_absolute_versions(
    State(app): State<App>,
) -> ApiResult<Json<Vec<AbsoluteVersionSummary>>> {
    let listed = versions::absolute_versions(&app).await?;
    Ok(Json(
        listed.iter().map(AbsoluteVersionSummary::from).collect(),
    ))
}

/// One absolute version with its correction and residuals.
#[utoipa::path(
    get,
    path = "/v1/absolute-versions/{id}",
    tag = "models",
    params(("id" = String, Path, description = "Absolute version id")),
    responses(
        (status = 200, body = AbsoluteVersionDetail),
        (status = 401, body = ErrorBody),
        (status = 404, body = ErrorBody),
        (status = 503, body = ErrorBody),
    ),
    security((), ("bearer" = []))
)]
async fn get_absolute_version(
    State(app): State<App>,
    Path(id): Path<String>,
) -> ApiResult<Json<AbsoluteVersionDetail>> {
    let (version, detail) = match id.parse::<AbsoluteId>() {
        Ok(absolute) => versions::absolute_version(&app, absolute).await?,
        Err(_) => None,
    }
    .ok_or_else(|| ApiError::not_found(format!("no absolute version {id:?}")))?;
    Ok(Json(AbsoluteVersionDetail {
        summary: AbsoluteVersionSummary::from(&version),
        correction: version.correction,
        detail,
    }))
}
