//! `alfe serve`: open the store, start the background loops, serve HTTP until a
//! signal, then finish in-flight requests before exiting.

use anyhow::Context;
use tokio::sync::watch;

use crate::config::Config;
use crate::http::{AppState, app};
use crate::jobs;
use crate::storage;

pub async fn serve(config: Config) -> anyhow::Result<()> {
    let store = storage::connect(&config.database.url)
        .await
        .with_context(|| format!("opening the database {}", config.database.redacted_url()))?;
    let listener = tokio::net::TcpListener::bind(&config.server.listen)
        .await
        .with_context(|| format!("listening on {}", config.server.listen))?;
    tracing::info!(listen = %config.server.listen, database = %config.database.redacted_url(), "alfe serving");
    let state = AppState::new(store, config);
    state.reload_eop().await.context("loading the stored EOP")?;
    let (stop, stopped) = watch::channel(false);
    let tasks = jobs::spawn_all(&state, &stopped);
    axum::serve(listener, app(state))
        .with_graceful_shutdown(shutdown_signal())
        .await
        .context("serving HTTP")?;
    let _ = stop.send(true);
    for task in tasks {
        let _ = task.await;
    }
    tracing::info!("alfe stopped");
    Ok(())
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let terminate = async {
        if let Ok(mut signal) =
            tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        {
            signal.recv().await;
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {}
        _ = terminate => {}
    }
    tracing::info!("shutting down: finishing in-flight requests");
}
