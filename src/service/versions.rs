//! The stored model, installation and job versions, as the API lists them.

use crate::app::App;
use crate::domain::Pair;
use crate::storage::{
    AbsoluteDetail, AbsoluteId, AbsoluteVersion, InstallationVersion, Job, JobId, ModelId,
    ModelVersion, StoreError,
};

/// Jobs the API lists.
pub const JOBS_LISTED: u32 = 100;

/// Model versions, newest epoch first, optionally of one pair.
pub async fn models(app: &App, pair: Option<Pair>) -> Result<Vec<ModelVersion>, StoreError> {
    app.store().models(pair).await
}

pub async fn model(app: &App, id: ModelId) -> Result<Option<ModelVersion>, StoreError> {
    app.store().model(id).await
}

/// Installation versions, newest epoch first.
pub async fn installations(app: &App) -> Result<Vec<InstallationVersion>, StoreError> {
    app.store().installations().await
}

/// Absolute-correction versions, newest epoch first.
pub async fn absolute_versions(app: &App) -> Result<Vec<AbsoluteVersion>, StoreError> {
    app.store().absolute_versions().await
}

pub async fn absolute_version(
    app: &App,
    id: AbsoluteId,
) -> Result<Option<(AbsoluteVersion, AbsoluteDetail)>, StoreError> {
    app.store().absolute_version(id).await
}

pub async fn job(app: &App, id: JobId) -> Result<Option<Job>, StoreError> {
    app.store().job(id).await
}

/// The most recent recalibration jobs, newest first.
pub async fn recent_jobs(app: &App) -> Result<Vec<Job>, StoreError> {
    app.store().jobs(JOBS_LISTED).await
}
