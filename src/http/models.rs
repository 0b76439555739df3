//! Read endpoints: `/v1/models`, `/v1/models/{id}`, `/v1/installations`.

use axum::Json;
use axum::extract::{Path, Query, State};
use serde::{Deserialize, Serialize};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::error::ErrorBody;
use super::{ApiError, ApiResult};
use crate::app::App;
use crate::domain::calibration::ModelFamily;
use crate::domain::lifecycle::{Check, VersionStatus};
use crate::domain::model::{PerAngle, ResidualStats, SpatialModel};
use crate::domain::{Instant, Pair, PerSensor};
use crate::service::versions;
use crate::storage::{InstallationId, InstallationVersion, ModelId, ModelVersion};
use crate::wire::QuaternionDto;

pub fn router() -> OpenApiRouter<App> {
    OpenApiRouter::new()
        .routes(routes!(list_models))
        .routes(routes!(get_model))
        .routes(routes!(list_installations))
}

/// A model version as listed (CONTRACT), without coefficients.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ModelSummary {
    #[schema(value_type = String)]
    pub id: ModelId,
    #[schema(value_type = String, example = "ss12")]
    pub pair: Pair,
    #[schema(value_type = String)]
    pub epoch: Instant,
    #[schema(value_type = String)]
    pub window_start: Instant,
    #[schema(value_type = String)]
    pub window_end: Instant,
    /// K and J of the paper's piecewise Fourier model fitted with this version.
    pub segments: u32,
    pub harmonics: u32,
    /// Residual statistics of the model compensation uses, arcsec (Table 3).
    #[schema(value_type = Object)]
    pub residual_arcsec: PerAngle<ResidualStats>,
    /// `periodic_spline` or `piecewise_fourier`: the model compensation uses.
    #[schema(value_type = String)]
    pub family: ModelFamily,
    /// The installation version the LFE was extracted with.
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

/// One model version with its coefficients.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ModelDetail {
    #[serde(flatten)]
    pub summary: ModelSummary,
    /// The model compensation uses, with its coefficients.
    #[schema(value_type = Object)]
    pub model: SpatialModel,
    /// The paper's K × J model of the same data, for comparison.
    #[schema(value_type = Object)]
    pub fourier: SpatialModel,
    #[schema(value_type = Object)]
    pub fourier_residual_arcsec: PerAngle<ResidualStats>,
}

impl From<&ModelVersion> for ModelSummary {
    fn from(m: &ModelVersion) -> Self {
        Self {
            id: m.id,
            pair: m.pair,
            epoch: m.epoch,
            window_start: m.window_start,
            window_end: m.window_end,
            segments: m.segments,
            harmonics: m.harmonics,
            residual_arcsec: m.residual_arcsec,
            family: m.family,
            installation_version: m.installation_id,
            created_at: m.created_at,
            status: m.status,
            checks: m.checks.clone(),
        }
    }
}

#[derive(Debug, Deserialize, utoipa::IntoParams)]
pub struct ModelQuery {
    /// `ss12` or `ss13`; all pairs when absent.
    pub pair: Option<String>,
}

/// Model versions, newest first.
#[utoipa::path(
    get,
    path = "/v1/models",
    tag = "models",
    params(ModelQuery),
    responses(
        (status = 200, body = [ModelSummary]),
        (status = 401, body = ErrorBody),
        (status = 422, description = "Unknown pair", body = ErrorBody),
        (status = 503, body = ErrorBody),
    ),
    security((), ("bearer" = []))
)]
async fn list_models(
    State(app): State<App>,
    Query(query): Query<ModelQuery>,
) -> ApiResult<Json<Vec<ModelSummary>>> {
    let pair = query.pair.as_deref().map(str::parse::<Pair>).transpose()?;
    let models = versions::models(&app, pair).await?;
    Ok(Json(models.iter().map(ModelSummary::from).collect()))
}

/// One model version with its coefficients.
#[utoipa::path(
    get,
    path = "/v1/models/{id}",
    tag = "models",
    params(("id" = String, Path, description = "Model version id")),
    responses(
        (status = 200, body = ModelDetail),
        (status = 401, body = ErrorBody),
        (status = 404, body = ErrorBody),
        (status = 503, body = ErrorBody),
    ),
    security((), ("bearer" = []))
)]
async fn get_model(State(app): State<App>, Path(id): Path<String>) -> ApiResult<Json<ModelDetail>> {
    let m = match id.parse::<ModelId>() {
        Ok(model) => versions::model(&app, model).await?,
        // Not an id: it names no version.
        Err(_) => None,
    }
    .ok_or_else(|| ApiError::not_found(format!("no model version {id:?}")))?;
    Ok(Json(ModelDetail {
        summary: ModelSummary::from(&m),
        model: m.model,
        fourier: m.fourier,
        fourier_residual_arcsec: m.fourier_residual_arcsec,
    }))
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize, utoipa::ToSchema)]
pub struct SensorInstallation {
    pub q_body_from_sensor: QuaternionDto,
    /// Rotation from the ground-calibrated installation, arcsec.
    pub correction_arcsec: f64,
}

/// An on-orbit installation version (CONTRACT).
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct InstallationSummary {
    #[schema(value_type = String)]
    pub id: InstallationId,
    #[schema(value_type = String)]
    pub epoch: Instant,
    #[schema(value_type = String)]
    pub window_start: Instant,
    #[schema(value_type = String)]
    pub window_end: Instant,
    #[schema(value_type = Object)]
    pub sensors: PerSensor<SensorInstallation>,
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

impl From<&InstallationVersion> for InstallationSummary {
    fn from(v: &InstallationVersion) -> Self {
        Self {
            id: v.id,
            epoch: v.epoch,
            window_start: v.window_start,
            window_end: v.window_end,
            sensors: PerSensor::from_fn(|s| SensorInstallation {
                q_body_from_sensor: (*v.q_body_from_sensor.get(s)).into(),
                correction_arcsec: *v.correction_arcsec.get(s),
            }),
            created_at: v.created_at,
            status: v.status,
            checks: v.checks.clone(),
        }
    }
}

/// On-orbit installation versions, newest first.
#[utoipa::path(
    get,
    path = "/v1/installations",
    tag = "models",
    responses(
        (status = 200, body = [InstallationSummary]),
        (status = 401, body = ErrorBody),
        (status = 503, body = ErrorBody),
    ),
    security((), ("bearer" = []))
)]
async fn list_installations(State(app): State<App>) -> ApiResult<Json<Vec<InstallationSummary>>> {
    let installations = versions::installations(&app).await?;
    Ok(Json(
        installations
            .iter()
            .map(InstallationSummary::from)
            .collect(),
    ))
}
