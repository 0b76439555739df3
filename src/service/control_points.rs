//! Ground control points (CONTRACT "Ground control points and the absolute correction"):
//! ingest, and the reads the summary and the absolute-correction fit use.

use crate::app::App;
use crate::domain::Instant;
use crate::domain::control_points::ControlPoint;
use crate::storage::{Batch, DailyControlPoints, IngestOutcome, StoreError};

/// Store a batch of control points, all or nothing (idempotent by `batch_id`).
pub async fn ingest(
    app: &App,
    batch_id: &str,
    points: &[ControlPoint],
) -> Result<IngestOutcome, StoreError> {
    let outcome = app
        .store()
        .ingest_control_point_batch(Batch::new(batch_id, points))
        .await?;
    metrics::counter!("alfe_samples_ingested_total", "kind" => "control_point")
        .increment(outcome.accepted);
    metrics::counter!("alfe_samples_duplicate_total", "kind" => "control_point")
        .increment(outcome.duplicates);
    Ok(outcome)
}

/// The stored points with `start <= t < end`, by `(t, image_id, sample)`.
pub async fn points(
    app: &App,
    start: Instant,
    end: Instant,
) -> Result<Vec<ControlPoint>, StoreError> {
    app.store().control_points(start, end).await
}

/// Points and images per UTC day and pair with `start <= t < end`; an absent bound leaves
/// that side open.
pub async fn summary(
    app: &App,
    start: Option<Instant>,
    end: Option<Instant>,
) -> Result<Vec<DailyControlPoints>, StoreError> {
    let start = start.unwrap_or(Instant::from_tai_nanos(i64::MIN));
    let end = end.unwrap_or(Instant::from_tai_nanos(i64::MAX));
    app.store().control_point_summary(start, end).await
}
