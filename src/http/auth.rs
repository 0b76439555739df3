//! Bearer tokens and their scopes (CONTRACT `[auth]`): read ⊂ ingest ⊂ admin. Which scope a
//! route needs is one function of its method and path ([`required_scope`]), so a new route
//! cannot forget its scope. A missing or unknown token is 401; a known one whose scope is too
//! small is 403 `forbidden`. Tokens are compared in constant time and never logged: the
//! request's span and an operator's logged moves carry the token's *name*.

use axum::extract::{Request, State};
use axum::http::header::AUTHORIZATION;
use axum::http::{Method, StatusCode};
use axum::middleware::Next;
use axum::response::Response;
use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

use super::ApiError;
use crate::app::App;
use crate::config::{AuthConfig, Scope};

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

/// The lowercase hex SHA-256 of a token, as `[[auth.tokens]]` holds it.
///
/// ```
/// assert_eq!(
///     alfe::http::auth::token_sha256("abc"),
///     "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
/// );
/// ```
pub fn token_sha256(token: &str) -> String {
    Sha256::digest(token.as_bytes())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Who made a request: the token's name (`admin`, `ingest` and `read` for the plain tokens)
/// and its scope. Handlers find it in the request's extensions.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Caller {
    pub name: String,
    pub scope: Scope,
}

/// The configured token `token` is, if any. Every candidate is compared, so the time does
/// not tell which one matched.
pub fn identify(auth: &AuthConfig, token: &str) -> Option<Caller> {
    let plain = [
        (&auth.admin_token, Scope::Admin, "admin"),
        (&auth.ingest_token, Scope::Ingest, "ingest"),
        (&auth.read_token, Scope::Read, "read"),
    ];
    let mut found = None;
    for (expected, scope, name) in plain {
        if token_matches(token, expected) && found.is_none() {
            found = Some(Caller {
                name: name.to_owned(),
                scope,
            });
        }
    }
    let hashed = token_sha256(token);
    for named in &auth.tokens {
        if token_matches(&hashed, &named.sha256) && found.is_none() {
            found = Some(Caller {
                name: named.name.clone(),
                scope: named.scope,
            });
        }
    }
    found
}

/// The scope a request needs: `/v1/admin/*` admin; `POST` of star samples, orbit samples
/// and control points ingest; every other `/v1` route and the dashboard read.
pub fn required_scope(method: &Method, path: &str) -> Scope {
    const INGEST: [&str; 3] = [
        "/v1/telemetry/star-sensors",
        "/v1/telemetry/orbit",
        "/v1/control-points",
    ];
    if path == "/v1/admin" || path.starts_with("/v1/admin/") {
        Scope::Admin
    } else if method == Method::POST && INGEST.contains(&path.trim_end_matches('/')) {
        Scope::Ingest
    } else {
        Scope::Read
    }
}

/// The middleware in front of every `/v1` route and the dashboard.
pub async fn authorize(
    State(app): State<App>,
    mut request: Request,
    next: Next,
) -> Result<Response, ApiError> {
    let auth = &app.config().auth;
    let needed = required_scope(request.method(), request.uri().path());
    let caller = bearer(&request).and_then(|token| identify(auth, token));
    match caller {
        Some(caller) if caller.scope >= needed => {
            tracing::Span::current().record("caller", caller.name.as_str());
            request.extensions_mut().insert(caller);
            Ok(next.run(request).await)
        }
        Some(caller) => Err(ApiError::new(
            StatusCode::FORBIDDEN,
            "forbidden",
            format!(
                "the token {:?} has scope {}; this route needs {}",
                caller.name,
                caller.scope.as_str(),
                needed.as_str()
            ),
        )),
        None if needed < Scope::Admin && auth.reads_open() => Ok(next.run(request).await),
        None if needed == Scope::Admin
            && auth.admin_token.is_empty()
            && !auth.tokens.iter().any(|t| t.scope == Scope::Admin) =>
        {
            Err(ApiError::new(
                StatusCode::UNAUTHORIZED,
                "unauthorized",
                "admin routes are disabled: no admin token is configured (set ALFE_ADMIN_TOKEN)",
            ))
        }
        None => Err(ApiError::unauthorized()),
    }
}

/// Adds to every operation of `openapi` that needs more than read scope its 403 answer, from
/// [`required_scope`] itself, so the description cannot drift from what the middleware does.
pub fn document_scopes(openapi: &mut utoipa::openapi::OpenApi) {
    use utoipa::openapi::{Content, Ref, ResponseBuilder};
    for (path, item) in &mut openapi.paths.paths {
        let operations = [
            (Method::GET, &mut item.get),
            (Method::PUT, &mut item.put),
            (Method::POST, &mut item.post),
            (Method::DELETE, &mut item.delete),
            (Method::PATCH, &mut item.patch),
        ];
        for (method, operation) in operations {
            let Some(operation) = operation else {
                continue;
            };
            let scope = required_scope(&method, path);
            if scope == Scope::Read {
                continue;
            }
            let forbidden = ResponseBuilder::new()
                .description(format!(
                    "forbidden: the token's scope is smaller than `{}`",
                    scope.as_str()
                ))
                .content(
                    "application/json",
                    Content::new(Some(Ref::from_schema_name("ErrorBody"))),
                )
                .build();
            operation
                .responses
                .responses
                .entry("403".to_owned())
                .or_insert_with(|| forbidden.into());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn auth() -> AuthConfig {
        AuthConfig {
            admin_token: "adm".into(),
            ingest_token: "ing".into(),
            read_token: String::new(),
            tokens: vec![crate::config::NamedToken {
                name: "line-a".into(),
                scope: Scope::Read,
                sha256: token_sha256("line-a-secret"),
            }],
        }
    }

    #[test]
    fn tokens_are_identified_by_value_or_hash_with_their_scope() {
        let auth = auth();
        let scope = |token: &str| identify(&auth, token).map(|c| (c.name, c.scope));
        assert_eq!(scope("adm"), Some(("admin".into(), Scope::Admin)));
        assert_eq!(scope("ing"), Some(("ingest".into(), Scope::Ingest)));
        assert_eq!(scope("line-a-secret"), Some(("line-a".into(), Scope::Read)));
        // The hash itself is not a token, and an empty read token matches nothing.
        assert_eq!(scope(&token_sha256("line-a-secret")), None);
        assert_eq!(scope(""), None);
        assert!(!auth.reads_open());
        assert!(AuthConfig::default().reads_open());
    }

    #[test]
    fn scopes_follow_method_and_path() {
        use Scope::*;
        for (method, path, scope) in [
            (Method::POST, "/v1/telemetry/star-sensors", Ingest),
            (Method::POST, "/v1/telemetry/orbit", Ingest),
            (Method::POST, "/v1/control-points", Ingest),
            (Method::GET, "/v1/control-points/summary", Read),
            (Method::POST, "/v1/attitude/compensate", Read),
            (Method::GET, "/v1/models", Read),
            (Method::POST, "/v1/admin/recalibrations", Admin),
            (Method::GET, "/v1/admin/version-events", Admin),
            (Method::GET, "/", Read),
        ] {
            assert_eq!(required_scope(&method, path), scope, "{method} {path}");
        }
        assert!(Read < Ingest && Ingest < Admin);
    }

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
