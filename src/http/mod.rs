//! The HTTP shell of CONTRACT.md: one `router()` per resource, assembled by [`app`].
//! Handlers parse, call `crate::service`, and render; [`ApiError`] is the one error answer.

use std::sync::Arc;
use std::time::{Duration, Instant as WallInstant};

use axum::Router;
use axum::extract::{DefaultBodyLimit, MatchedPath, Request, State};
use axum::middleware::{self, Next};
use axum::response::Response;
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::trace::TraceLayer;
use utoipa::OpenApi as _;
use utoipa_axum::router::OpenApiRouter;

use crate::app::App;

pub mod absolute;
pub mod admin;
pub mod attitude;
pub mod auth;
pub mod body;
pub mod control_points;
pub mod error;
pub mod export;
pub mod extract;
pub mod geolocation;
pub mod lifecycle;
pub mod models;
pub mod ops;
pub mod pin;
pub mod telemetry;

pub use error::{ApiError, ApiResult};

#[derive(utoipa::OpenApi)]
#[openapi(
    info(
        title = "alfe",
        description = "Attitude low-frequency error removal for multi-star-sensor satellites (CONTRACT.md)."
    ),
    components(schemas(error::ErrorBody)),
    modifiers(&BearerScheme)
)]
struct ApiDoc;

/// Declares the `bearer` security scheme the routes refer to.
struct BearerScheme;

impl utoipa::Modify for BearerScheme {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
        if let Some(components) = openapi.components.as_mut() {
            components.add_security_scheme(
                "bearer",
                SecurityScheme::Http(HttpBuilder::new().scheme(HttpAuthScheme::Bearer).build()),
            );
        }
    }
}

/// The routes with their OpenAPI description, before state and layers.
pub fn routes(app: &App) -> (Router<App>, utoipa::openapi::OpenApi) {
    let v1_read = OpenApiRouter::new()
        .merge(absolute::router())
        .merge(attitude::router())
        .merge(control_points::router())
        .merge(export::router())
        .merge(geolocation::router())
        .merge(models::router())
        .route_layer(middleware::from_fn_with_state(app.clone(), auth::authorize));
    let v1_ingest = telemetry::router()
        .route_layer(middleware::from_fn_with_state(
            app.clone(),
            export::oem_ingest,
        ))
        .route_layer(middleware::from_fn_with_state(app.clone(), auth::authorize));
    let v1_admin = admin::router()
        .merge(lifecycle::router())
        .route_layer(middleware::from_fn_with_state(app.clone(), auth::authorize));
    let (router, mut openapi) = OpenApiRouter::with_openapi(ApiDoc::openapi())
        .merge(ops::router())
        .merge(v1_read)
        .merge(v1_ingest)
        .merge(v1_admin)
        .split_for_parts();
    auth::document_scopes(&mut openapi);
    (router, openapi)
}

/// The whole application: the API's routes, `/openapi.json`, and `pages` (the dashboard's,
/// behind the read token), with limits, request ids, tracing and metrics around them all.
pub fn app(app: App, pages: Router) -> Router {
    let (router, openapi) = routes(&app);
    let openapi = Arc::new(openapi);
    let pages = pages.route_layer(middleware::from_fn_with_state(app.clone(), auth::authorize));
    router
        .with_state(app.clone())
        .merge(pages)
        .route(
            "/openapi.json",
            axum::routing::get(move || {
                let openapi = Arc::clone(&openapi);
                async move { axum::Json(openapi.as_ref().clone()) }
            }),
        )
        .fallback(|| async { ApiError::not_found("no such route") })
        .layer(middleware::from_fn_with_state(app.clone(), observe))
        .layer(DefaultBodyLimit::max(app.config().server.max_body_bytes))
        .layer(PropagateRequestIdLayer::x_request_id())
        .layer(
            TraceLayer::new_for_http().make_span_with(|request: &Request| {
                let request_id = request
                    .headers()
                    .get("x-request-id")
                    .and_then(|v| v.to_str().ok())
                    .unwrap_or("-");
                // `caller`: the token's name, once `auth::authorize` knows it (never the token).
                tracing::info_span!("request", method = %request.method(), uri = %request.uri().path(), request_id, caller = tracing::field::Empty)
            }),
        )
        .layer(SetRequestIdLayer::x_request_id(MakeRequestUuid))
}

/// Request metrics and the request timeout, in one pass.
async fn observe(State(app): State<App>, request: Request, next: Next) -> Response {
    use axum::response::IntoResponse;
    let route = request
        .extensions()
        .get::<MatchedPath>()
        .map(|p| p.as_str().to_owned())
        .unwrap_or_else(|| "unmatched".to_owned());
    let method = request.method().as_str().to_owned();
    let started = WallInstant::now();
    let timeout_s = app.config().server.request_timeout_s;
    let timeout = Duration::from_secs_f64(timeout_s);
    let response = match tokio::time::timeout(timeout, next.run(request)).await {
        Ok(response) => response,
        Err(_) => {
            ApiError::unavailable(format!("request took longer than {timeout_s} s")).into_response()
        }
    };
    let status = response.status().as_u16().to_string();
    metrics::counter!("alfe_http_requests_total", "route" => route.clone(), "method" => method, "status" => status)
        .increment(1);
    metrics::histogram!("alfe_http_request_duration_seconds", "route" => route)
        .record(started.elapsed().as_secs_f64());
    response
}
