//! Pages that could not be rendered, answered as HTML error pages. A client error quotes
//! what was wrong with the request; a server error says only what the operator can do,
//! its detail goes to the log.

use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use maud::{Markup, html};

use super::layout::page;
use crate::storage::StoreError;

/// What a page handler answers.
pub type PageResult = Result<Markup, PageError>;

#[derive(Debug)]
pub enum PageError {
    /// A query parameter the page cannot read (the message quotes it).
    BadRequest(String),
    NotFound(String),
    /// The database did not answer.
    Unavailable,
    /// Anything else; logged where it happened.
    Internal,
}

impl From<StoreError> for PageError {
    fn from(e: StoreError) -> Self {
        tracing::error!(error = %e, "a dashboard page failed");
        match e {
            StoreError::Unavailable(_) => PageError::Unavailable,
            _ => PageError::Internal,
        }
    }
}

impl IntoResponse for PageError {
    fn into_response(self) -> Response {
        let (status, message) = match &self {
            PageError::BadRequest(message) => (StatusCode::BAD_REQUEST, message.as_str()),
            PageError::NotFound(message) => (StatusCode::NOT_FOUND, message.as_str()),
            PageError::Unavailable => (
                StatusCode::SERVICE_UNAVAILABLE,
                "the database is unavailable, retry",
            ),
            PageError::Internal => (StatusCode::INTERNAL_SERVER_ERROR, "internal error"),
        };
        let title = status.canonical_reason().unwrap_or("Error");
        let body = html! {
            h1 { (status.as_u16()) " " (title) }
            p.error { (message) }
            p { a href="/" { "Back to the overview" } }
        };
        (status, page(title, None, body)).into_response()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    async fn body_of(response: Response) -> (StatusCode, String) {
        let status = response.status();
        let bytes = axum::body::to_bytes(response.into_body(), usize::MAX)
            .await
            .unwrap();
        (status, String::from_utf8(bytes.to_vec()).unwrap())
    }

    #[tokio::test]
    async fn server_errors_show_no_internals() {
        let secret = "connection to /var/lib/alfe/alfe.db refused";
        for (error, status, shown) in [
            (
                StoreError::Unavailable(secret.into()),
                StatusCode::SERVICE_UNAVAILABLE,
                "the database is unavailable, retry",
            ),
            (
                StoreError::Other(secret.into()),
                StatusCode::INTERNAL_SERVER_ERROR,
                "internal error",
            ),
        ] {
            let (got, body) = body_of(PageError::from(error).into_response()).await;
            assert_eq!(got, status);
            assert!(body.contains(shown), "{body}");
            assert!(!body.contains("alfe.db"), "{body}");
        }
    }

    #[tokio::test]
    async fn client_errors_quote_the_request_escaped() {
        let (status, body) =
            body_of(PageError::NotFound("no model version \"<script>\"".into()).into_response())
                .await;
        assert_eq!(status, StatusCode::NOT_FOUND);
        assert!(body.contains("<h1>404 Not Found</h1>"));
        assert!(body.contains("&lt;script&gt;") && !body.contains("<script>\""));
    }
}
