//! `/v1/admin/models/{id}/activate | retire`, the same for `/v1/admin/absolute-versions/{id}`,
//! and the action log `/v1/admin/version-events` (CONTRACT "Reproducible answers").

use super::auth::Caller;
use axum::Extension;
use axum::Json;
use axum::body::Bytes;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use serde::{Deserialize, Serialize};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::error::ErrorBody;
use super::extract::ApiJson;
use super::{ApiError, ApiResult};
use crate::app::App;
use crate::domain::Instant;
use crate::domain::lifecycle::{StatusEvent, VersionKind, VersionStatus};
use crate::service::lifecycle::{self, LifecycleError, Target};
use crate::storage::{AbsoluteId, ModelId};

pub fn router() -> OpenApiRouter<App> {
    OpenApiRouter::new()
        .routes(routes!(activate_model))
        .routes(routes!(retire_model))
        .routes(routes!(activate_absolute))
        .routes(routes!(retire_absolute))
        .routes(routes!(list_events))
}

/// Why the operator moves the version; kept in the action log.
#[derive(Debug, Clone, Default, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct StatusChangeDto {
    pub reason: Option<String>,
}

/// One entry of the action log.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct StatusEventDto {
    #[schema(value_type = String)]
    pub at: Instant,
    /// `installation`, `model` or `absolute`.
    #[schema(value_type = String, example = "model")]
    pub kind: VersionKind,
    /// The version's id.
    pub version: String,
    /// Null when the version was stored by this change.
    #[schema(value_type = Option<String>, example = "candidate")]
    pub from: Option<VersionStatus>,
    #[schema(value_type = String, example = "active")]
    pub to: VersionStatus,
    /// What made the change: `job 17`, `POST /v1/admin/models/3/activate`, …
    pub route: String,
    pub reason: String,
}

impl From<StatusEvent> for StatusEventDto {
    fn from(e: StatusEvent) -> Self {
        Self {
            at: e.at,
            kind: e.kind,
            version: e.version.to_string(),
            from: e.from,
            to: e.to,
            route: e.route,
            reason: e.reason,
        }
    }
}

/// The changes a move made: the version's own first, then any it carried along (a
/// model's installation).
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct StatusChangedDto {
    pub changes: Vec<StatusEventDto>,
}

impl From<LifecycleError> for ApiError {
    fn from(e: LifecycleError) -> Self {
        match e {
            LifecycleError::Store(e) => e.into(),
            LifecycleError::NotFound { .. } => ApiError::not_found(e.to_string()),
            LifecycleError::Refused { current, .. } => {
                ApiError::new(StatusCode::CONFLICT, "invalid_transition", e.to_string())
                    .with_details([serde_json::json!({"field": "status", "current": current})])
            }
        }
    }
}

/// The body is optional: empty, `null`, or `{"reason": "…"}`.
fn reason(body: &Bytes) -> ApiResult<Option<String>> {
    if body.iter().all(u8::is_ascii_whitespace) {
        return Ok(None);
    }
    let ApiJson(dto) = ApiJson::<Option<StatusChangeDto>>::from_bytes(body)?;
    Ok(dto.and_then(|dto| dto.reason))
}

/// ` by NAME`: the token that made an operator's move, by its name (never the token), for the
/// action log.
fn by(caller: Option<Extension<Caller>>) -> String {
    caller.map_or_else(String::new, |Extension(c)| format!(" by {}", c.name))
}

async fn change(
    app: &App,
    target: Target,
    to: VersionStatus,
    route: String,
    body: &Bytes,
) -> ApiResult<Json<StatusChangedDto>> {
    let reason = reason(body)?;
    let moved = lifecycle::change_status(app, target, to, &route, reason.as_deref()).await?;
    Ok(Json(StatusChangedDto {
        changes: moved.events.into_iter().map(Into::into).collect(),
    }))
}

fn model_target(id: &str) -> ApiResult<Target> {
    id.parse::<ModelId>()
        .map(Target::Model)
        .map_err(|_| ApiError::not_found(format!("model version {id:?} does not exist")))
}

fn absolute_target(id: &str) -> ApiResult<Target> {
    id.parse::<AbsoluteId>()
        .map(Target::Absolute)
        .map_err(|_| ApiError::not_found(format!("absolute version {id:?} does not exist")))
}

/// Put a model version into service (a candidate, a rejected one against its gates, or a
/// retired one back); its installation too when that is not active.
#[utoipa::path(
    post,
    path = "/v1/admin/models/{id}/activate",
    tag = "admin",
    params(("id" = String, Path, description = "Model version id")),
    request_body(content = Option<StatusChangeDto>, description = "Optional: why"),
    responses(
        (status = 200, body = StatusChangedDto),
        (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody),
        (status = 404, body = ErrorBody),
        (status = 409, description = "Already active", body = ErrorBody),
        (status = 422, description = "A body that is not `{\"reason\": string}`", body = ErrorBody),
        (status = 503, body = ErrorBody),
    ),
    security(("bearer" = []))
)]
async fn activate_model(
    State(app): State<App>,
    Path(id): Path<String>,
    caller: Option<Extension<Caller>>,
    body: Bytes,
) -> ApiResult<Json<StatusChangedDto>> {
    let route = format!("POST /v1/admin/models/{id}/activate{}", by(caller));
    change(
        &app,
        model_target(&id)?,
        VersionStatus::Active,
        route,
        &body,
    )
    .await
}

/// Take a model version out of service; it is served only when pinned.
#[utoipa::path(
    post,
    path = "/v1/admin/models/{id}/retire",
    tag = "admin",
    params(("id" = String, Path, description = "Model version id")),
    request_body(content = Option<StatusChangeDto>, description = "Optional: why"),
    responses(
        (status = 200, body = StatusChangedDto),
        (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody),
        (status = 404, body = ErrorBody),
        (status = 409, description = "Rejected or already retired", body = ErrorBody),
        (status = 422, description = "A body that is not `{\"reason\": string}`", body = ErrorBody),
        (status = 503, body = ErrorBody),
    ),
    security(("bearer" = []))
)]
async fn retire_model(
    State(app): State<App>,
    Path(id): Path<String>,
    caller: Option<Extension<Caller>>,
    body: Bytes,
) -> ApiResult<Json<StatusChangedDto>> {
    let route = format!("POST /v1/admin/models/{id}/retire{}", by(caller));
    change(
        &app,
        model_target(&id)?,
        VersionStatus::Retired,
        route,
        &body,
    )
    .await
}

/// Put an absolute version into service.
#[utoipa::path(
    post,
    path = "/v1/admin/absolute-versions/{id}/activate",
    tag = "admin",
    params(("id" = String, Path, description = "Absolute version id")),
    request_body(content = Option<StatusChangeDto>, description = "Optional: why"),
    responses(
        (status = 200, body = StatusChangedDto),
        (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody),
        (status = 404, body = ErrorBody),
        (status = 409, description = "Already active", body = ErrorBody),
        (status = 422, description = "A body that is not `{\"reason\": string}`", body = ErrorBody),
        (status = 503, body = ErrorBody),
    ),
    security(("bearer" = []))
)]
async fn activate_absolute(
    State(app): State<App>,
    Path(id): Path<String>,
    caller: Option<Extension<Caller>>,
    body: Bytes,
) -> ApiResult<Json<StatusChangedDto>> {
    let route = format!(
        "POST /v1/admin/absolute-versions/{id}/activate{}",
        by(caller)
    );
    change(
        &app,
        absolute_target(&id)?,
        VersionStatus::Active,
        route,
        &body,
    )
    .await
}

/// Take an absolute version out of service.
#[utoipa::path(
    post,
    path = "/v1/admin/absolute-versions/{id}/retire",
    tag = "admin",
    params(("id" = String, Path, description = "Absolute version id")),
    request_body(content = Option<StatusChangeDto>, description = "Optional: why"),
    responses(
        (status = 200, body = StatusChangedDto),
        (status = 400, body = ErrorBody),
        (status = 401, body = ErrorBody),
        (status = 404, body = ErrorBody),
        (status = 409, description = "Rejected or already retired", body = ErrorBody),
        (status = 422, description = "A body that is not `{\"reason\": string}`", body = ErrorBody),
        (status = 503, body = ErrorBody),
    ),
    security(("bearer" = []))
)]
async fn retire_absolute(
    State(app): State<App>,
    Path(id): Path<String>,
    caller: Option<Extension<Caller>>,
    body: Bytes,
) -> ApiResult<Json<StatusChangedDto>> {
    let route = format!("POST /v1/admin/absolute-versions/{id}/retire{}", by(caller));
    change(
        &app,
        absolute_target(&id)?,
        VersionStatus::Retired,
        route,
        &body,
    )
    .await
}

/// Entries of the action log the route lists.
const EVENTS_LISTED: usize = 1000;

/// The action log: every status change (by a job or an operator), newest first.
#[utoipa::path(
    get,
    path = "/v1/admin/version-events",
    tag = "admin",
    responses(
        (status = 200, body = [StatusEventDto]),
        (status = 401, body = ErrorBody),
        (status = 503, body = ErrorBody),
    ),
    security(("bearer" = []))
)]
async fn list_events(State(app): State<App>) -> ApiResult<Json<Vec<StatusEventDto>>> {
    let events = lifecycle::events(&app, EVENTS_LISTED).await?;
    Ok(Json(events.into_iter().map(Into::into).collect()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(body: &str) -> Result<Option<String>, (StatusCode, &'static str)> {
        reason(&Bytes::copy_from_slice(body.as_bytes())).map_err(|e| (e.status, e.code))
    }

    #[test]
    fn every_body_the_schema_admits_is_read_and_others_are_refused_with_a_4xx() {
        for (body, expected) in [
            ("", None),
            (" \n", None),
            ("null", None),
            ("{}", None),
            (r#"{"reason": null}"#, None),
            (r#"{"reason": "checked by hand"}"#, Some("checked by hand")),
        ] {
            assert_eq!(read(body), Ok(expected.map(String::from)), "{body:?}");
        }
        assert_eq!(
            read("\u{fffd}F\u{fffd}E"),
            Err((StatusCode::BAD_REQUEST, "malformed_json"))
        );
        let (status, _) = read(r#"{"why": "no"}"#).unwrap_err();
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
        let (status, _) = read(r#"{"reason": 3}"#).unwrap_err();
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    }
}
