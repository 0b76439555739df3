//! Bearer tokens: the admin token on `/v1/admin/*`, the optional read token elsewhere
//! under `/v1`. Tokens are compared in constant time and never logged.

use axum::extract::{Request, State};
use axum::http::header::AUTHORIZATION;
use axum::middleware::Next;
use axum::response::Response;
use subtle::ConstantTimeEq;

use super::ApiError;
use crate::app::App;

/// The token of an `Authorization: Bearer TOKEN` header; the scheme is case-insensitive
/// (RFC 9110 §11.1).
fn bearer(request: &Request) -> Option<&str> {
    let value = request.headers().get(AUTHORIZATION)?.to_str().ok()?;
    let (scheme, token) = value.split_once(' ')?;
    scheme.eq_ignore_ascii_case("bearer").then(|| token.trim())
}

/// Whether `given` is `expected`, in time independent of where they differ.
/// An empty `expected` matches nothing.
pub fn token_matches(given: &str, expected: &str) -> bool {
    !expected.is_empty() && bool::from(given.as_bytes().ct_eq(expected.as_bytes()))
}

pub async fn require_admin(
    State(app): State<App>,
    request: Request,
    next: Next,
) -> Result<Response, ApiError> {
    let expected = &app.config().auth.admin_token;
    if expected.is_empty() {
        return Err(ApiError::new(
            axum::http::StatusCode::UNAUTHORIZED,
            "unauthorized",
            "admin routes are disabled: no admin token is configured (set ALFE_ADMIN_TOKEN)",
        ));
    }
    match bearer(&request) {
        Some(token) if token_matches(token, expected) => Ok(next.run(request).await),
        _ => Err(ApiError::unauthorized()),
    }
}

pub async fn require_read(
    State(app): State<App>,
    request: Request,
    next: Next,
) -> Result<Response, ApiError> {
    let expected = &app.config().auth.read_token;
    if expected.is_empty() {
        return Ok(next.run(request).await);
    }
    // The admin token opens the read routes too.
    match bearer(&request) {
        Some(token)
            if token_matches(token, expected)
                || token_matches(token, &app.config().auth.admin_token) =>
        {
            Ok(next.run(request).await)
        }
        _ => Err(ApiError::unauthorized()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_match_exactly_and_empty_matches_nothing() {
        assert!(token_matches("s3cret", "s3cret"));
        assert!(!token_matches("s3cre", "s3cret"));
        assert!(!token_matches("s3creT", "s3cret"));
        assert!(!token_matches("", ""));
    }

    #[test]
    fn the_scheme_is_case_insensitive() {
        let with = |value: &str| {
            let request = Request::builder()
                .header(AUTHORIZATION, value)
                .body(axum::body::Body::empty())
                .unwrap();
            bearer(&request).map(str::to_owned)
        };
        for value in ["Bearer s3cret", "bearer s3cret", "BEARER  s3cret "] {
            assert_eq!(with(value).as_deref(), Some("s3cret"), "{value:?}");
        }
        assert_eq!(with("Basic s3cret"), None);
        assert_eq!(with("Bearers3cret"), None);
    }
}
