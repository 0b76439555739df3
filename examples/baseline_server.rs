//! The baseline of `scripts/bench_http.sh`: a trivial axum server on the same tokio runtime as
//! `alfe serve` (`Runtime::new()`, multi-thread, one worker per core) whose one route,
//! `POST /v1/attitude/compensate`, parses the request body as JSON into a `serde_json::Value`
//! and answers a small JSON object (bodies up to 64 MiB, as alfe). alfe's compensation
//! throughput and latency are compared with it in the same run.
//!
//! `cargo run --release --example baseline_server -- 127.0.0.1:18081`

use anyhow::Context;
use axum::Json;
use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::routing::post;
use serde_json::{Value, json};

/// Parse the body, answer a small object that depends on it (so the parse cannot be skipped).
async fn echo(Json(body): Json<Value>) -> Json<Value> {
    let fields = body.as_object().map_or(0, serde_json::Map::len);
    Json(json!({"ok": true, "fields": fields}))
}

fn main() -> anyhow::Result<()> {
    let listen = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "127.0.0.1:18081".to_owned());
    tokio::runtime::Runtime::new()
        .context("starting the async runtime")?
        .block_on(async move {
            let listener = tokio::net::TcpListener::bind(&listen)
                .await
                .with_context(|| format!("listening on {listen}"))?;
            eprintln!("baseline_server listening on {listen}");
            // The same body limit as alfe's shipped `max_body_bytes` (axum's default is 2 MB).
            let app = Router::new()
                .route("/v1/attitude/compensate", post(echo))
                .layer(DefaultBodyLimit::max(64 << 20));
            axum::serve(listener, app).await.context("serving HTTP")
        })
}
