//! The operator dashboard: server-rendered HTML pages (`maud`, escaped by type) with SVG
//! charts drawn in Rust, one module per page.
//!
//! * `/` — [`overview`]: latest model and installation versions, recent jobs, telemetry
//!   coverage per day and sensor, and the attitude-mode timeline of one day
//!   (`?day=YYYY-MM-DD`).
//! * `/models/{id}` — [`model`]: one model version: the denoised LFE against u
//!   (recomputed from the stored telemetry of its window, cached per id), the fitted
//!   model and the residuals (the paper's Fig. 5).
//! * `/evolution?pair=ss12` — [`evolution`]: every stored version of a pair evaluated
//!   over u, as one heat map per angle (the paper's Fig. 3).
//! * `/accuracy` — [`accuracy`]: the most recent `/v1/accuracy` results, initial vs
//!   compensated (the paper's Tables 6–7 and Fig. 7).
//!
//! What the pages show is read and computed by the service layer
//! (`crate::service::dashboard`), which knows nothing of HTML; [`layout`] is the shared
//! frame, [`error`] the error pages, [`svg`] the charts. The routes are GET only;
//! `http::app` puts them behind the read token when one is configured.

pub mod absolute;
pub mod accuracy;
pub mod error;
pub mod evolution;
pub mod layout;
pub mod model;
pub mod overview;
pub mod svg;

use std::sync::Arc;

use axum::Router;
use axum::routing::get;

use crate::app::App;
use crate::service::dashboard::Caches;

/// The pages' state: the application, and what the pages keep in memory.
#[derive(Debug, Clone)]
pub struct Pages {
    app: App,
    caches: Arc<Caches>,
}

/// The dashboard's routes.
pub fn router(app: App) -> Router {
    Router::new()
        .route("/", get(overview::overview))
        .route("/models/{id}", get(model::model_page))
        .route("/evolution", get(evolution::evolution))
        .route("/accuracy", get(accuracy::accuracy))
        .route("/absolute", get(absolute::absolute_index))
        .route("/absolute/{id}", get(absolute::absolute_page))
        .with_state(Pages {
            app,
            caches: Arc::default(),
        })
}
