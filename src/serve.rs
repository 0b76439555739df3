//! `alfe serve`: open the store, start the background loops, serve HTTP until a
//! signal, then finish in-flight requests before exiting.

use anyhow::Context;
use tokio::sync::watch;

use crate::app::App;
use crate::config::Config;
use crate::storage;
use crate::{dashboard, http, jobs};

/// The HTTP application: the API and the dashboard's pages.
fn router(app: &App) -> axum::Router {
    http::app(app.clone(), dashboard::router(app.clone()))
}

pub async fn serve(config: Config) -> anyhow::Result<()> {
    for warning in config.warnings() {
        tracing::warn!("{warning}");
    }
    let store = storage::connect(&config.database.url)
        .await
        .with_context(|| format!("opening the database {}", config.database.redacted_url()))?;
    let listener = tokio::net::TcpListener::bind(&config.server.listen)
        .await
        .with_context(|| format!("listening on {}", config.server.listen))?;
    tracing::info!(listen = %config.server.listen, database = %config.database.redacted_url(), "alfe serving");
    let app = App::start(store, config).await?;
    let (stop, stopped) = watch::channel(false);
    let tasks = jobs::spawn_all(&app, &stopped);
    axum::serve(listener, router(&app))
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

/// The service running in the background of this process: `alfe demo`'s, and the tests'.
/// It binds `config.server.listen` (`127.0.0.1:0` picks a free port) and runs until
/// [`Background::stop`].
#[derive(Debug)]
pub struct Background {
    /// `http://` and the bound address.
    pub base: String,
    pub app: App,
    stop: watch::Sender<bool>,
    server: tokio::task::JoinHandle<std::io::Result<()>>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

impl Background {
    pub async fn start(config: Config) -> anyhow::Result<Self> {
        let store = storage::connect(&config.database.url)
            .await
            .with_context(|| format!("opening {}", config.database.redacted_url()))?;
        let listener = tokio::net::TcpListener::bind(&config.server.listen)
            .await
            .with_context(|| format!("listening on {}", config.server.listen))?;
        let addr = listener.local_addr().context("the bound address")?;
        let app = App::start(store, config).await?;
        let (stop, stopped) = watch::channel(false);
        let tasks = jobs::spawn_all(&app, &stopped);
        let router = router(&app);
        let mut shutdown = stopped.clone();
        let server = tokio::spawn(async move {
            axum::serve(listener, router)
                .with_graceful_shutdown(async move {
                    let _ = shutdown.wait_for(|stop| *stop).await;
                })
                .await
        });
        Ok(Self {
            base: format!("http://{addr}"),
            app,
            stop,
            server,
            tasks,
        })
    }

    /// Finish in-flight requests and the background loops.
    pub async fn stop(self) -> anyhow::Result<()> {
        let _ = self.stop.send(true);
        self.server
            .await
            .context("the server task")?
            .context("serving HTTP")?;
        for task in self.tasks {
            let _ = task.await;
        }
        Ok(())
    }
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
