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
//! What the pages show is read and computed in [`data`], which knows nothing of HTML;
//! [`layout`] is the shared frame, [`error`] the error pages, [`svg`] the charts.
//! The routes are GET only and behind the read token when one is configured.

pub mod accuracy;
pub mod data;
pub mod error;
pub mod evolution;
pub mod layout;
pub mod model;
pub mod overview;
pub mod svg;

use std::collections::VecDeque;
use std::sync::Mutex;

use axum::Router;
use axum::middleware;
use axum::routing::get;

use crate::domain::{Instant, Pair};
use crate::http::geolocation::{AccuracyResponseDto, AccuracyStatsDto};
use crate::http::{AppState, auth};
use data::lock;

/// Accuracy results kept in memory for `/accuracy`.
pub const ACCURACY_KEPT: usize = 50;

/// What the dashboard keeps in memory (part of [`AppState`]).
#[derive(Debug, Default)]
pub struct DashboardState {
    accuracy: Mutex<VecDeque<AccuracyRecord>>,
    caches: data::Caches,
}

/// One `/v1/accuracy` answer as the dashboard remembers it.
#[derive(Debug, Clone)]
pub struct AccuracyRecord {
    pub at: Instant,
    pub pair: Pair,
    pub gsd_m: f64,
    pub initial: AccuracyStatsDto,
    pub compensated: AccuracyStatsDto,
}

impl AppState {
    /// Remember an accuracy result for the dashboard (the newest [`ACCURACY_KEPT`]).
    pub fn record_accuracy(&self, pair: Pair, gsd_m: f64, result: &AccuracyResponseDto) {
        let mut kept = lock(&self.dashboard.accuracy);
        kept.push_front(AccuracyRecord {
            at: crate::storage::now(),
            pair,
            gsd_m,
            initial: result.initial,
            compensated: result.compensated,
        });
        kept.truncate(ACCURACY_KEPT);
    }

    /// The remembered accuracy results, newest first.
    pub fn accuracy_records(&self) -> Vec<AccuracyRecord> {
        lock(&self.dashboard.accuracy).iter().cloned().collect()
    }
}

/// The dashboard's routes, behind the read token.
pub fn router(state: &AppState) -> Router<AppState> {
    Router::new()
        .route("/", get(overview::overview))
        .route("/models/{id}", get(model::model_page))
        .route("/evolution", get(evolution::evolution))
        .route("/accuracy", get(accuracy::accuracy))
        .route_layer(middleware::from_fn_with_state(
            state.clone(),
            auth::require_read,
        ))
}
