//! One error type for every route, answering CONTRACT's shape
//! `{"error": {"code", "message", "details"}}`.

use axum::Json;
use axum::extract::rejection::JsonRejection;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde_json::Value;

use crate::domain;
use crate::storage::{SampleConflict, StoreError};
use crate::wire::SampleError;

/// The JSON body of every error response.
#[derive(Debug, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct ErrorBody {
    pub error: ErrorDetail,
}

#[derive(Debug, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct ErrorDetail {
    /// A stable machine-readable code, e.g. `invalid_samples`, `unauthorized`.
    pub code: String,
    pub message: String,
    /// For a refused batch: `[{"index", "field", "reason"}]`; otherwise null, an array of
    /// names (e.g. missing query parameters) or an object.
    #[serde(default)]
    pub details: Value,
}

/// Seconds a client should wait before retrying a 503.
pub const RETRY_AFTER_S: u32 = 5;

#[derive(Debug)]
pub struct ApiError {
    pub status: StatusCode,
    pub code: &'static str,
    pub message: String,
    pub details: Option<Value>,
}

impl ApiError {
    pub fn new(status: StatusCode, code: &'static str, message: impl Into<String>) -> Self {
        Self {
            status,
            code,
            message: message.into(),
            details: None,
        }
    }

    pub fn with_details(mut self, details: impl serde::Serialize) -> Self {
        self.details = serde_json::to_value(details).ok();
        self
    }

    pub fn bad_request(message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, "bad_request", message)
    }

    pub fn unprocessable(code: &'static str, message: impl Into<String>) -> Self {
        Self::new(StatusCode::UNPROCESSABLE_ENTITY, code, message)
    }

    /// 409: no model or installation version yet (a recalibration is needed first).
    pub fn no_model(message: impl Into<String>) -> Self {
        Self::new(StatusCode::CONFLICT, "no_model", message)
    }

    /// 409 `not_covered`: the absolute attitude was asked for, but no absolute version
    /// covers the orbit position of the items at `indices` (of `what`, e.g. "points").
    pub fn not_covered(indices: Vec<usize>, what: &str) -> Self {
        Self::new(
            StatusCode::CONFLICT,
            "not_covered",
            format!(
                "no absolute version covers {} of the {what}: their orbit position lies outside \
                 every version's arg_lat_coverage_deg (GET /v1/absolute-versions)",
                indices.len()
            ),
        )
        .with_details(
            indices
                .into_iter()
                .map(|index| crate::wire::SampleError {
                    index,
                    field: "t".to_owned(),
                    reason: "no absolute version covers this orbit position".to_owned(),
                })
                .collect::<Vec<_>>(),
        )
    }

    pub fn not_found(message: impl Into<String>) -> Self {
        Self::new(StatusCode::NOT_FOUND, "not_found", message)
    }

    pub fn unauthorized() -> Self {
        Self::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "missing or wrong bearer token",
        )
    }

    pub fn too_large(message: impl Into<String>) -> Self {
        Self::new(StatusCode::PAYLOAD_TOO_LARGE, "payload_too_large", message)
    }

    pub fn unavailable(message: impl Into<String>) -> Self {
        Self::new(StatusCode::SERVICE_UNAVAILABLE, "unavailable", message)
    }

    pub fn internal(message: impl Into<String>) -> Self {
        Self::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", message)
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        // A 500 is the service's fault: its detail (a database message, a task's panic) is
        // for the log, never for the client.
        let (message, details) = if self.status == StatusCode::INTERNAL_SERVER_ERROR {
            tracing::error!(code = self.code, message = %self.message, "request failed");
            (INTERNAL_MESSAGE.to_owned(), Value::Null)
        } else {
            (self.message, self.details.unwrap_or(Value::Null))
        };
        let body = ErrorBody {
            error: ErrorDetail {
                code: self.code.to_owned(),
                message,
                details,
            },
        };
        let mut response = (self.status, Json(body)).into_response();
        if self.status == StatusCode::SERVICE_UNAVAILABLE {
            response
                .headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from(RETRY_AFTER_S));
        }
        response
    }
}

/// What a 500 says: the detail is in the service's log.
const INTERNAL_MESSAGE: &str = "internal error; the service log has the details";

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        match e {
            StoreError::Unavailable(m) => {
                // Which connection failed and how is for the operator, not the client.
                tracing::warn!(error = %m, "database unavailable");
                Self::unavailable("database unavailable; retry later")
            }
            StoreError::Conflict(m) => {
                tracing::warn!(error = %m, "conflicting write");
                Self::new(
                    StatusCode::CONFLICT,
                    "conflict",
                    "a concurrent write conflicted with this one; retry",
                )
            }
            StoreError::BatchConflict(batch_id) => Self::new(
                StatusCode::CONFLICT,
                "batch_conflict",
                format!(
                    "batch_id {batch_id:?} is already stored with other content; \
                     nothing was stored: send new samples under a new batch_id"
                ),
            )
            .with_details([serde_json::json!({
                "field": "batch_id",
                "reason": "already stored with other content",
                "batch_id": batch_id,
            })]),
            StoreError::SampleConflict(conflicts) => Self::new(
                StatusCode::CONFLICT,
                "sample_conflict",
                format!(
                    "{} samples have the key of a stored sample (or of an earlier one in this \
                     batch) with other values; nothing of this batch was stored",
                    conflicts.len()
                ),
            )
            .with_details(conflicts.iter().map(conflict_detail).collect::<Vec<_>>()),
            StoreError::Corrupt(m) => Self::internal(format!("stored data is corrupt: {m}")),
            StoreError::Other(m) => Self::internal(format!("database error: {m}")),
        }
    }
}

/// CONTRACT's `details` item of a 409 `sample_conflict`.
fn conflict_detail(conflict: &SampleConflict) -> SampleError {
    SampleError {
        index: conflict.index,
        field: conflict.field.to_owned(),
        reason: match conflict.earlier {
            None => "its key is stored with another value".to_owned(),
            Some(first) => format!("sample {first} of this batch has its key with another value"),
        },
    }
}

impl From<crate::service::compensation::LoadError> for ApiError {
    fn from(e: crate::service::compensation::LoadError) -> Self {
        use crate::service::compensation::LoadError;
        match e {
            LoadError::Store(e) => e.into(),
            LoadError::Selection(e) => e.into(),
        }
    }
}

impl From<JsonRejection> for ApiError {
    fn from(rejection: JsonRejection) -> Self {
        match rejection {
            JsonRejection::JsonSyntaxError(e) => Self::new(
                StatusCode::BAD_REQUEST,
                "malformed_json",
                format!("request body is not valid JSON: {}", e.body_text()),
            ),
            JsonRejection::JsonDataError(e) => Self::unprocessable(
                "invalid_body",
                format!("request body does not match the schema: {}", e.body_text()),
            ),
            JsonRejection::MissingJsonContentType(_) => Self::new(
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                "unsupported_media_type",
                "send the body as Content-Type: application/json",
            ),
            JsonRejection::BytesRejection(e) if e.status() == StatusCode::PAYLOAD_TOO_LARGE => {
                Self::too_large(format!("request body is too large: {}", e.body_text()))
            }
            other => Self::bad_request(other.body_text()),
        }
    }
}

impl From<domain::Error> for ApiError {
    fn from(e: domain::Error) -> Self {
        let code = match &e {
            domain::Error::InsufficientData(_) => "insufficient_data",
            domain::Error::OutOfRange(_) => "out_of_range",
            domain::Error::UnknownName { .. } => "unknown_name",
            _ => "invalid_input",
        };
        Self::unprocessable(code, e.to_string())
    }
}

pub type ApiResult<T> = Result<T, ApiError>;
