//! Operations: `/healthz`, `/readyz`, `/metrics`.

use std::borrow::Cow;

use axum::extract::State;
use axum::http::header::CONTENT_TYPE;
use axum::response::IntoResponse;
use serde::{Deserialize, Serialize};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::error::ErrorBody;
use super::extract::ApiJson;
use super::{ApiError, ApiResult};
use crate::app::App;

pub fn router() -> OpenApiRouter<App> {
    OpenApiRouter::new()
        .routes(routes!(healthz))
        .routes(routes!(readyz))
        .routes(routes!(metrics_text))
}

/// `Cow` rather than `&'static str` so that a client can read it back.
#[derive(Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Health {
    pub status: Cow<'static, str>,
}

/// The process is up.
#[utoipa::path(get, path = "/healthz", tag = "operations", responses((status = 200, body = Health)))]
async fn healthz() -> ApiJson<Health> {
    ApiJson(Health {
        status: "ok".into(),
    })
}

/// Ready: the database answers.
#[utoipa::path(
    get,
    path = "/readyz",
    tag = "operations",
    responses((status = 200, body = Health), (status = 503, body = ErrorBody))
)]
async fn readyz(State(app): State<App>) -> ApiResult<ApiJson<Health>> {
    // A pool waits up to its acquire timeout for a connection that keeps being refused;
    // a readiness probe needs its 503 sooner than that.
    tokio::time::timeout(READY_TIMEOUT, app.store().ping())
        .await
        .map_err(|_| {
            ApiError::unavailable(format!(
                "the database did not answer within {} s",
                READY_TIMEOUT.as_secs()
            ))
        })??;
    Ok(ApiJson(Health {
        status: "ready".into(),
    }))
}

const READY_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(2);

/// Prometheus text format: requests and latencies per route, samples ingested, jobs.
#[utoipa::path(
    get,
    path = "/metrics",
    tag = "operations",
    responses((status = 200, content_type = "text/plain", body = String))
)]
async fn metrics_text(State(app): State<App>) -> impl IntoResponse {
    (
        [(CONTENT_TYPE, "text/plain; version=0.0.4")],
        app.metrics().render(),
    )
}
