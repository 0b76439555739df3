//! A small client of a running alfe service, for `alfe ingest`, `export` and `demo`.
//!
//! Transient failures (connection refused or reset, timeouts, 502/503/504, 429) are
//! retried with exponential backoff, honouring `Retry-After`; any other 4xx/5xx is an
//! error carrying CONTRACT's `{"error": {"code", "message", "details"}}`.
//!
//! Answers are read into the types the service writes them from (`crate::http::*`), so
//! the two cannot drift apart unnoticed.

use std::time::Duration;

use reqwest::header::{ACCEPT, CONTENT_TYPE, HeaderMap, RETRY_AFTER};
use reqwest::{Method, StatusCode};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::http::error::{ErrorBody, ErrorDetail};

/// How often and how patiently transient failures are retried.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RetryPolicy {
    /// Tries in all, the first included.
    pub attempts: u32,
    pub initial_backoff: Duration,
    pub max_backoff: Duration,
}

impl Default for RetryPolicy {
    fn default() -> Self {
        Self {
            attempts: 8,
            initial_backoff: Duration::from_millis(250),
            max_backoff: Duration::from_secs(10),
        }
    }
}

impl RetryPolicy {
    /// The wait before try `attempt + 1` (0-based `attempt` just failed).
    pub fn backoff(&self, attempt: u32, retry_after: Option<Duration>) -> Duration {
        let exponential = self
            .initial_backoff
            .saturating_mul(1u32 << attempt.min(16))
            .min(self.max_backoff);
        retry_after.map_or(exponential, |r| r.min(self.max_backoff).max(exponential))
    }
}

/// Why a request failed for good.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The service answered an error (CONTRACT's shape when it could be read).
    #[error("{status} {}: {}{}", .error.code, .error.message, details_suffix(&.error.details))]
    Refused {
        status: StatusCode,
        error: ErrorDetail,
    },
    /// Still failing after every retry (connection errors, 503s, …).
    #[error("gave up after {attempts} tries: {last}")]
    Exhausted { attempts: u32, last: String },
    #[error("{0}")]
    Other(String),
}

/// An error and its causes, `a: b: c` (reqwest's own message leaves out why).
fn causes(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(cause) = source {
        let more = cause.to_string();
        if !text.contains(&more) {
            text.push_str(": ");
            text.push_str(&more);
        }
        source = cause.source();
    }
    text
}

/// The details are only printed, so they stay the JSON the service sent.
fn details_suffix(details: &Value) -> String {
    match details {
        Value::Null => String::new(),
        Value::Array(items) if items.len() > 5 => {
            let first: Vec<String> = items.iter().take(5).map(Value::to_string).collect();
            format!(
                " (details: {} … and {} more)",
                first.join(", "),
                items.len() - 5
            )
        }
        other => format!(" (details: {other})"),
    }
}

impl ClientError {
    pub fn status(&self) -> Option<StatusCode> {
        match self {
            Self::Refused { status, .. } => Some(*status),
            _ => None,
        }
    }
}

/// A successful answer: its status, headers and body bytes.
#[derive(Debug, Clone)]
pub struct Answer {
    pub status: StatusCode,
    pub headers: HeaderMap,
    pub body: bytes::Bytes,
}

impl Answer {
    /// The body as `T`, which may borrow from it (e.g. `CompensationBatchDto`'s ids).
    pub fn json<'a, T: Deserialize<'a>>(&'a self) -> Result<T, ClientError> {
        serde_json::from_slice(&self.body).map_err(|e| {
            ClientError::Other(format!(
                "the service's answer is not the expected JSON: {e}"
            ))
        })
    }
}

/// A service at `base` (e.g. `http://127.0.0.1:8080`), with an optional bearer token.
#[derive(Debug, Clone)]
pub struct Client {
    base: String,
    token: Option<String>,
    retry: RetryPolicy,
    http: reqwest::Client,
}

fn transient(status: StatusCode) -> bool {
    matches!(
        status,
        StatusCode::SERVICE_UNAVAILABLE
            | StatusCode::BAD_GATEWAY
            | StatusCode::GATEWAY_TIMEOUT
            | StatusCode::TOO_MANY_REQUESTS
    )
}

fn retry_after(headers: &HeaderMap) -> Option<Duration> {
    headers
        .get(RETRY_AFTER)?
        .to_str()
        .ok()?
        .trim()
        .parse::<u64>()
        .ok()
        .map(Duration::from_secs)
}

/// CONTRACT's error body, or the raw text when it is something else.
fn refused(status: StatusCode, body: &[u8]) -> ClientError {
    let error = match serde_json::from_slice::<ErrorBody>(body) {
        Ok(body) => body.error,
        Err(_) => ErrorDetail {
            code: "http_error".into(),
            message: String::from_utf8_lossy(&body[..body.len().min(500)]).into_owned(),
            details: Value::Null,
        },
    };
    ClientError::Refused { status, error }
}

impl Client {
    pub fn new(base: &str, token: Option<String>) -> Result<Self, ClientError> {
        let http = reqwest::Client::builder()
            .connect_timeout(Duration::from_secs(10))
            .timeout(Duration::from_secs(300))
            .build()
            .map_err(|e| ClientError::Other(format!("building the HTTP client: {e}")))?;
        Ok(Self {
            base: base.trim_end_matches('/').to_owned(),
            token: token.filter(|t| !t.is_empty()),
            retry: RetryPolicy::default(),
            http,
        })
    }

    pub fn with_retry(mut self, retry: RetryPolicy) -> Self {
        self.retry = retry;
        self
    }

    pub fn base(&self) -> &str {
        &self.base
    }

    /// Send a request, retrying transient failures; `Ok` only for a 2xx.
    pub async fn send(
        &self,
        method: Method,
        path: &str,
        query: &[(&str, String)],
        content_type: Option<&str>,
        accept: Option<&str>,
        body: Option<bytes::Bytes>,
    ) -> Result<Answer, ClientError> {
        let url = format!("{}{path}", self.base);
        let mut last = String::new();
        for attempt in 0..self.retry.attempts {
            let mut request = self.http.request(method.clone(), &url);
            if !query.is_empty() {
                request = request.query(query);
            }
            if let Some(token) = &self.token {
                request = request.bearer_auth(token);
            }
            if let Some(content_type) = content_type {
                request = request.header(CONTENT_TYPE, content_type);
            }
            if let Some(accept) = accept {
                request = request.header(ACCEPT, accept);
            }
            if let Some(body) = &body {
                request = request.body(body.clone());
            }
            let wait = match request.send().await {
                Ok(response) => {
                    let status = response.status();
                    let headers = response.headers().clone();
                    match response.bytes().await {
                        Ok(body) if status.is_success() => {
                            return Ok(Answer {
                                status,
                                headers,
                                body,
                            });
                        }
                        Ok(body) if transient(status) => {
                            last = refused(status, &body).to_string();
                            self.retry.backoff(attempt, retry_after(&headers))
                        }
                        Ok(body) => return Err(refused(status, &body)),
                        Err(e) => {
                            last = format!("reading the answer from {url}: {}", causes(&e));
                            self.retry.backoff(attempt, None)
                        }
                    }
                }
                Err(e) if e.is_builder() => {
                    return Err(ClientError::Other(format!("bad request to {url}: {e}")));
                }
                Err(e) => {
                    last = format!("{url}: {}", causes(&e));
                    self.retry.backoff(attempt, None)
                }
            };
            if attempt + 1 < self.retry.attempts {
                tracing::debug!(%url, attempt, ?wait, %last, "retrying");
                tokio::time::sleep(wait).await;
            }
        }
        Err(ClientError::Exhausted {
            attempts: self.retry.attempts,
            last,
        })
    }

    pub async fn get_json<T: DeserializeOwned>(
        &self,
        path: &str,
        query: &[(&str, String)],
    ) -> Result<T, ClientError> {
        self.send(Method::GET, path, query, None, None, None)
            .await?
            .json()
    }

    pub async fn post_json<T: DeserializeOwned>(
        &self,
        path: &str,
        body: &impl Serialize,
    ) -> Result<T, ClientError> {
        self.post(path, body).await?.json()
    }

    /// POST `body` as JSON; the answer, for a body read as a borrowing type.
    pub async fn post(&self, path: &str, body: &impl Serialize) -> Result<Answer, ClientError> {
        let body = serde_json::to_vec(body)
            .map_err(|e| ClientError::Other(format!("encoding the request: {e}")))?;
        self.send(
            Method::POST,
            path,
            &[],
            Some("application/json"),
            None,
            Some(body.into()),
        )
        .await
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_doubles_up_to_the_cap_and_honours_retry_after() {
        let p = RetryPolicy {
            attempts: 5,
            initial_backoff: Duration::from_millis(100),
            max_backoff: Duration::from_secs(2),
        };
        assert_eq!(p.backoff(0, None), Duration::from_millis(100));
        assert_eq!(p.backoff(3, None), Duration::from_millis(800));
        assert_eq!(p.backoff(10, None), Duration::from_secs(2));
        assert_eq!(
            p.backoff(0, Some(Duration::from_secs(1))),
            Duration::from_secs(1)
        );
        assert_eq!(
            p.backoff(0, Some(Duration::from_secs(60))),
            Duration::from_secs(2)
        );
    }

    #[test]
    fn refusals_carry_the_contract_error() {
        let e = refused(
            StatusCode::UNPROCESSABLE_ENTITY,
            br#"{"error":{"code":"invalid_samples","message":"2 invalid samples","details":[{"index":3}]}}"#,
        );
        let text = e.to_string();
        assert!(
            text.contains("422") && text.contains("invalid_samples"),
            "{text}"
        );
        assert!(text.contains("\"index\":3"), "{text}");
        let e = refused(StatusCode::NOT_FOUND, b"plain");
        assert!(e.to_string().contains("plain"));
    }

    /// The service's error body, read back as `refused` reads it, writes out the same.
    #[test]
    fn error_bodies_round_trip() {
        for details in [Value::Null, serde_json::json!([{"index": 3, "field": "t"}])] {
            let sent = ErrorBody {
                error: ErrorDetail {
                    code: "invalid_samples".into(),
                    message: "1 invalid sample".into(),
                    details,
                },
            };
            let body = serde_json::to_vec(&sent).unwrap();
            let ClientError::Refused { error, .. } =
                refused(StatusCode::UNPROCESSABLE_ENTITY, &body)
            else {
                panic!("not a refusal");
            };
            let read = serde_json::to_vec(&ErrorBody { error }).unwrap();
            assert_eq!(String::from_utf8(read), String::from_utf8(body));
        }
    }
}
