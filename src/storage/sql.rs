//! The statements both backends run alike, written once and generic over the sqlx driver.
//!
//! sqlx's `$N` placeholders work on SQLite as on PostgreSQL, so one statement text serves
//! both; a [`Dialect`] supplies the few fragments that differ (JSON casts, row locks) and
//! how a driver's errors map to [`StoreError`]. What really differs (PostgreSQL's partitions
//! and `COPY`, SQLite's single writer and multi-row inserts) stays in the backend.
//!
//! Functions that run one statement take any executor (a pool, or a transaction's
//! connection); those that run several take the connection of the caller's transaction,
//! which the caller commits.

use sqlx::{Database, Decode, Encode, Executor, FromRow, IntoArguments, Type};

use super::absolute::{pack_points, unpack_points};
use super::shared::{
    self, AbsoluteRow, ControlPointColumns, EventRow, InstallationRow, JobRow, ModelJson, ModelRow,
    exhausted_message, from_json, installation_numbers, nanos_after, to_json,
};
use super::{
    AbsoluteDetail, AbsoluteId, AbsoluteVersion, DailyControlPoints, InstallationId,
    InstallationVersion, Job, JobId, JobRequest, ModelId, ModelVersion, NewCalibration,
    SavedCalibration, StatusChange, StatusTransition, StoreError, now,
};
use crate::domain::control_points::ControlPoint;
use crate::domain::eop::EopSample;
use crate::domain::lifecycle::{StatusEvent, VersionKind, VersionStatus, verdict};
use crate::domain::{Instant, OrbitSample};

/// What sets one SQL dialect apart for the shared statements.
pub(super) trait Dialect: Database<Arguments: IntoArguments<Self>> {
    /// The model-version columns as [`ModelRow`] reads them (JSON columns as text).
    const MODEL_COLUMNS: &'static str;
    /// The job columns as [`JobRow`] reads them (`model_ids` as text).
    const JOB_COLUMNS: &'static str;
    /// The absolute-version columns as [`AbsoluteRow`] reads them (JSON as text).
    const ABSOLUTE_COLUMNS: &'static str;
    /// The `detail` column as text.
    const ABSOLUTE_DETAIL: &'static str;
    /// The lifecycle columns every version table ends with (`checks` as text).
    const REVIEW_COLUMNS: &'static str;
    /// Appended to a text parameter stored in a JSON column.
    const AS_JSON: &'static str;
    /// Appended to the read of the job row a completion is about to update.
    const LOCK_ROW: &'static str;
    /// Appended to the read of the job a claim picks: another worker's pick is passed over.
    const LOCK_UNLOCKED_ROW: &'static str;

    fn map_err(error: sqlx::Error) -> StoreError;

    fn rows_affected(result: &Self::QueryResult) -> u64;
}

// The bounds below say what each statement binds and reads; every driver meets them.

pub(super) async fn ping<'c, D: Dialect>(
    db: impl Executor<'c, Database = D>,
) -> Result<(), StoreError> {
    sqlx::query("SELECT 1")
        .execute(db)
        .await
        .map_err(D::map_err)?;
    Ok(())
}

/// The digest kept for a stored batch id (`None` inside when it was stored before digests
/// were kept).
pub(super) async fn stored_digest<'c, D: Dialect>(
    db: impl Executor<'c, Database = D>,
    kind: &str,
    batch_id: &str,
) -> Result<Option<Vec<u8>>, StoreError>
where
    for<'q> &'q str: Encode<'q, D> + Type<D>,
    for<'r> Option<Vec<u8>>: Decode<'r, D> + Type<D>,
    for<'r> (Option<Vec<u8>>,): FromRow<'r, D::Row>,
{
    let (digest,): (Option<Vec<u8>>,) =
        sqlx::query_as("SELECT digest FROM batches WHERE kind = $1 AND batch_id = $2")
            .bind(kind)
            .bind(batch_id)
            .fetch_one(db)
            .await
            .map_err(D::map_err)?;
    Ok(digest)
}

pub(super) async fn orbit_samples<'c, D: Dialect>(
    db: impl Executor<'c, Database = D>,
    start: Instant,
    end: Instant,
) -> Result<Vec<OrbitSample>, StoreError>
where
    for<'q> i64: Encode<'q, D> + Type<D>,
    for<'r> (i64, f64, f64, f64, f64, f64, f64): FromRow<'r, D::Row>,
{
    let rows: Vec<(i64, f64, f64, f64, f64, f64, f64)> = sqlx::query_as(
        "SELECT t, x, y, z, vx, vy, vz FROM orbit_samples WHERE t >= $1 AND t <= $2 ORDER BY t",
    )
    .bind(start.tai_nanos())
    .bind(end.tai_nanos())
    .fetch_all(db)
    .await
    .map_err(D::map_err)?;
    Ok(rows.into_iter().map(super::shared::orbit_sample).collect())
}

/// Control points with `start <= t < end`, by `(t, image_id, sample)`.
pub(super) async fn control_points<'c, D: Dialect>(
    db: impl Executor<'c, Database = D>,
    start: Instant,
    end: Instant,
) -> Result<Vec<ControlPoint>, StoreError>
where
    for<'q> i64: Encode<'q, D> + Type<D>,
    for<'r> ControlPointColumns: FromRow<'r, D::Row>,
{
    let rows: Vec<ControlPointColumns> = sqlx::query_as(
        "SELECT image_id, pair, t, sample, lat_deg, lon_deg, height_m, sigma_m \
         FROM control_points WHERE t >= $1 AND t < $2 ORDER BY t, image_id, sample",
    )
    .bind(start.tai_nanos())
    .bind(end.tai_nanos())
    .fetch_all(db)
    .await
    .map_err(D::map_err)?;
    rows.into_iter().map(shared::control_point).collect()
}

/// Control points and distinct images per UTC day and pair with `start <= t < end`.
pub(super) async fn control_point_summary<'c, D: Dialect>(
    db: impl Executor<'c, Database = D>,
    start: Instant,
    end: Instant,
) -> Result<Vec<DailyControlPoints>, StoreError>
where
    for<'q> i64: Encode<'q, D> + Type<D>,
    for<'r> (i64, String, i64, i64): FromRow<'r, D::Row>,
{
    let rows: Vec<(i64, String, i64, i64)> = sqlx::query_as(
        "SELECT day, pair, count(*), count(DISTINCT image_id) FROM control_points \
         WHERE t >= $1 AND t < $2 GROUP BY day, pair ORDER BY day, pair",
    )
    .bind(start.tai_nanos())
    .bind(end.tai_nanos())
    .fetch_all(db)
    .await
    .map_err(D::map_err)?;
    shared::control_point_summary_rows(rows)
}

/// The digest kept for a stored control-point batch id.
pub(super) async fn stored_control_point_digest<'c, D: Dialect>(
    db: impl Executor<'c, Database = D>,
    batch_id: &str,
) -> Result<Option<Vec<u8>>, StoreError>
where
    for<'q> &'q str: Encode<'q, D> + Type<D>,
    for<'r> (Option<Vec<u8>>,): FromRow<'r, D::Row>,
{
    let (digest,): (Option<Vec<u8>>,) =
        sqlx::query_as("SELECT digest FROM control_point_batches WHERE batch_id = $1")
            .bind(batch_id)
            .fetch_one(db)
            .await
            .map_err(D::map_err)?;
    Ok(digest)
}

pub(super) async fn model<'c, D: Dialect>(
    db: impl Executor<'c, Database = D>,
    id: ModelId,
) -> Result<Option<ModelVersion>, StoreError>
where
    for<'q> ModelId: Encode<'q, D> + Type<D>,
    for<'r> ModelRow: FromRow<'r, D::Row>,
{
    let row: Option<ModelRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {} FROM model_versions WHERE id = $1",
        D::MODEL_COLUMNS
    )))
    .bind(id)
    .fetch_optional(db)
    .await
    .map_err(D::map_err)?;
    row.map(ModelRow::into_version).transpose()
}

pub(super) async fn installations<'c, D: Dialect>(
    db: impl Executor<'c, Database = D>,
) -> Result<Vec<InstallationVersion>, StoreError>
where
    for<'r> InstallationRow: FromRow<'r, D::Row>,
{
    let rows: Vec<InstallationRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {INSTALLATION_COLUMNS}, {} FROM installation_versions \
         ORDER BY epoch DESC, created_at DESC, id DESC",
        D::REVIEW_COLUMNS
    )))
    .fetch_all(db)
    .await
    .map_err(D::map_err)?;
    rows.into_iter()
        .map(InstallationRow::into_version)
        .collect()
}

pub(super) async fn installation<'c, D: Dialect>(
    db: impl Executor<'c, Database = D>,
    id: InstallationId,
) -> Result<Option<InstallationVersion>, StoreError>
where
    for<'q> InstallationId: Encode<'q, D> + Type<D>,
    for<'r> InstallationRow: FromRow<'r, D::Row>,
{
    let row: Option<InstallationRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {INSTALLATION_COLUMNS}, {} FROM installation_versions WHERE id = $1",
        D::REVIEW_COLUMNS
    )))
    .bind(id)
    .fetch_optional(db)
    .await
    .map_err(D::map_err)?;
    row.map(InstallationRow::into_version).transpose()
}

/// The stored columns of an installation version, in [`InstallationRow`] order.
const INSTALLATION_COLUMNS: &str = "id, epoch, window_start, window_end, \
    ss1_qw, ss1_qx, ss1_qy, ss1_qz, ss2_qw, ss2_qx, ss2_qy, ss2_qz, \
    ss3_qw, ss3_qx, ss3_qy, ss3_qz, \
    ss1_correction_arcsec, ss2_correction_arcsec, ss3_correction_arcsec, created_at";

/// Store a calibration's installation version, models and absolute version in the caller's
/// transaction, with the calibration's status and checks, and log each version's status as
/// set by `route`.
pub(super) async fn insert_calibration<D: Dialect>(
    tx: &mut D::Connection,
    calibration: &NewCalibration,
    route: &str,
) -> Result<SavedCalibration, StoreError>
where
    for<'c> &'c mut D::Connection: Executor<'c, Database = D>,
    for<'q> i64: Encode<'q, D> + Type<D>,
    for<'q> f64: Encode<'q, D> + Type<D>,
    for<'q> &'q str: Encode<'q, D> + Type<D>,
    for<'q> String: Encode<'q, D> + Type<D>,
    for<'q> Vec<u8>: Encode<'q, D> + Type<D>,
    for<'q> InstallationId: Encode<'q, D> + Type<D>,
    for<'r> InstallationId: Decode<'r, D> + Type<D>,
    for<'q> Option<AbsoluteId>: Encode<'q, D> + Type<D>,
    for<'q> Option<&'q str>: Encode<'q, D> + Type<D>,
    for<'r> AbsoluteId: Decode<'r, D> + Type<D>,
    for<'r> ModelId: Decode<'r, D> + Type<D>,
    usize: sqlx::ColumnIndex<D::Row>,
{
    let created_at = now().tai_nanos();
    let installation = &calibration.installation;
    let status = calibration.status.as_str();
    let checks = to_json(&calibration.checks, "checks")?;
    let mut query = sqlx::query_scalar(sqlx::AssertSqlSafe(format!(
        "INSERT INTO installation_versions (epoch, window_start, window_end, \
         ss1_qw, ss1_qx, ss1_qy, ss1_qz, ss2_qw, ss2_qx, ss2_qy, ss2_qz, \
         ss3_qw, ss3_qx, ss3_qy, ss3_qz, \
         ss1_correction_arcsec, ss2_correction_arcsec, ss3_correction_arcsec, created_at, \
         status, checks) \
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15, $16, $17, \
         $18, $19, $20, $21{}) RETURNING id",
        D::AS_JSON
    )))
    .bind(installation.epoch.tai_nanos())
    .bind(installation.window_start.tai_nanos())
    .bind(installation.window_end.tai_nanos());
    for number in installation_numbers(installation) {
        query = query.bind(number);
    }
    let installation_id: InstallationId = query
        .bind(created_at)
        .bind(status)
        .bind(checks.as_str())
        .fetch_one(&mut *tx)
        .await
        .map_err(D::map_err)?;
    let json = D::AS_JSON;
    let insert_model = format!(
        "INSERT INTO model_versions (pair, epoch, window_start, window_end, segments, \
         harmonics, family, model, residual_arcsec, fourier, fourier_residual_arcsec, \
         installation_id, created_at, status, checks) \
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8{json}, $9{json}, $10{json}, $11{json}, \
         $12, $13, $14, $15{json}) RETURNING id"
    );
    let mut model_ids = Vec::with_capacity(calibration.models.len());
    for model in &calibration.models {
        let json = ModelJson::of(model)?;
        let id: ModelId = sqlx::query_scalar(sqlx::AssertSqlSafe(insert_model.as_str()))
            .bind(model.pair.as_str())
            .bind(model.epoch.tai_nanos())
            .bind(model.window_start.tai_nanos())
            .bind(model.window_end.tai_nanos())
            .bind(i64::from(model.segments))
            .bind(i64::from(model.harmonics))
            .bind(json.family)
            .bind(json.model)
            .bind(json.residual_arcsec)
            .bind(json.fourier)
            .bind(json.fourier_residual_arcsec)
            .bind(installation_id)
            .bind(created_at)
            .bind(status)
            .bind(checks.as_str())
            .fetch_one(&mut *tx)
            .await
            .map_err(D::map_err)?;
        model_ids.push(id);
    }
    let absolute_id = match &calibration.absolute {
        None => None,
        Some(absolute) => Some(
            sqlx::query_scalar(sqlx::AssertSqlSafe(format!(
                "INSERT INTO absolute_versions (epoch, window_start, window_end, summary, \
                 correction, detail, detail_points, installation_id, created_at, status, \
                 checks) \
                 VALUES ($1, $2, $3, $4{json}, $5{json}, $6{json}, $7, $8, $9, $10, $11{json}) \
                 RETURNING id"
            )))
            .bind(absolute.epoch.tai_nanos())
            .bind(absolute.window_start.tai_nanos())
            .bind(absolute.window_end.tai_nanos())
            .bind(to_json(&absolute.summary, "absolute summary")?)
            .bind(to_json(&absolute.correction, "absolute correction")?)
            // The images as JSON, the points packed beside them.
            .bind(to_json(
                &AbsoluteDetail {
                    points: Vec::new(),
                    images: absolute.detail.images.clone(),
                },
                "absolute detail",
            )?)
            .bind(pack_points(&absolute.detail.points))
            .bind(installation_id)
            .bind(created_at)
            .bind(status)
            .bind(checks.as_str())
            .fetch_one(&mut *tx)
            .await
            .map_err(D::map_err)?,
        ),
    };
    let reason = verdict(&calibration.checks);
    let stored = std::iter::once((VersionKind::Installation, installation_id.get()))
        .chain(model_ids.iter().map(|id| (VersionKind::Model, id.get())))
        .chain(
            absolute_id
                .iter()
                .map(|id: &AbsoluteId| (VersionKind::Absolute, id.get())),
        );
    for (kind, version) in stored {
        insert_event::<D>(
            &mut *tx,
            &StatusEvent {
                at: Instant::from_tai_nanos(created_at),
                kind,
                version,
                from: None,
                to: calibration.status,
                route: route.to_owned(),
                reason: reason.clone(),
            },
        )
        .await?;
    }
    Ok(SavedCalibration {
        installation_id,
        model_ids,
        absolute_id,
    })
}

/// The UTC days before `cutoff` that hold star samples, with their sample counts (from
/// `star_coverage`, which every ingest keeps), ascending.
pub(super) async fn star_days_before<'c, D: Dialect>(
    db: impl Executor<'c, Database = D>,
    cutoff: Instant,
) -> Result<Vec<(i64, i64)>, StoreError>
where
    for<'q> i64: Encode<'q, D> + Type<D>,
    for<'r> (i64, i64): FromRow<'r, D::Row>,
{
    sqlx::query_as(
        "SELECT day, CAST(SUM(samples) AS BIGINT) FROM star_coverage WHERE day < $1 \
         GROUP BY day ORDER BY day",
    )
    .bind(cutoff.tai_nanos())
    .fetch_all(db)
    .await
    .map_err(D::map_err)
}

/// Delete the orbit samples before `cutoff`; how many.
pub(super) async fn delete_orbit_before<'c, D: Dialect>(
    db: impl Executor<'c, Database = D>,
    cutoff: Instant,
) -> Result<u64, StoreError>
where
    for<'q> i64: Encode<'q, D> + Type<D>,
{
    let deleted = sqlx::query("DELETE FROM orbit_samples WHERE t < $1")
        .bind(cutoff.tai_nanos())
        .execute(db)
        .await
        .map_err(D::map_err)?;
    Ok(D::rows_affected(&deleted))
}

/// Append one status change to the action log.
async fn insert_event<D: Dialect>(
    tx: &mut D::Connection,
    event: &StatusEvent,
) -> Result<(), StoreError>
where
    for<'c> &'c mut D::Connection: Executor<'c, Database = D>,
    for<'q> i64: Encode<'q, D> + Type<D>,
    for<'q> &'q str: Encode<'q, D> + Type<D>,
    for<'q> Option<&'q str>: Encode<'q, D> + Type<D>,
{
    sqlx::query(
        "INSERT INTO version_events (at, kind, version, from_status, to_status, route, reason) \
         VALUES ($1, $2, $3, $4, $5, $6, $7)",
    )
    .bind(event.at.tai_nanos())
    .bind(event.kind.as_str())
    .bind(event.version)
    .bind(event.from.map(VersionStatus::as_str))
    .bind(event.to.as_str())
    .bind(event.route.as_str())
    .bind(event.reason.as_str())
    .execute(&mut *tx)
    .await
    .map_err(D::map_err)?;
    Ok(())
}

/// The table a kind of version lives in.
fn version_table(kind: VersionKind) -> &'static str {
    match kind {
        VersionKind::Installation => "installation_versions",
        VersionKind::Model => "model_versions",
        VersionKind::Absolute => "absolute_versions",
    }
}

/// Apply `changes` in the caller's transaction, each only if its version exists and may
/// move to its status; the outcome of each, in order. The caller commits only when all of
/// them changed.
pub(super) async fn change_statuses<D: Dialect>(
    tx: &mut D::Connection,
    changes: &[StatusChange],
) -> Result<Vec<StatusTransition>, StoreError>
where
    for<'c> &'c mut D::Connection: Executor<'c, Database = D>,
    for<'q> i64: Encode<'q, D> + Type<D>,
    for<'q> &'q str: Encode<'q, D> + Type<D>,
    for<'q> Option<&'q str>: Encode<'q, D> + Type<D>,
    for<'r> String: Decode<'r, D> + Type<D>,
    usize: sqlx::ColumnIndex<D::Row>,
{
    let at = now();
    let mut outcomes = Vec::with_capacity(changes.len());
    for change in changes {
        let table = version_table(change.kind);
        let current: Option<String> = sqlx::query_scalar(sqlx::AssertSqlSafe(format!(
            "SELECT status FROM {table} WHERE id = $1{}",
            D::LOCK_ROW
        )))
        .bind(change.version)
        .fetch_optional(&mut *tx)
        .await
        .map_err(D::map_err)?;
        let Some(current) = current else {
            outcomes.push(StatusTransition::NotFound);
            continue;
        };
        let from = shared::status_from_name(&current)?;
        if !from.may_become(change.to) {
            outcomes.push(StatusTransition::Refused { current: from });
            continue;
        }
        sqlx::query(sqlx::AssertSqlSafe(format!(
            "UPDATE {table} SET status = $1 WHERE id = $2"
        )))
        .bind(change.to.as_str())
        .bind(change.version)
        .execute(&mut *tx)
        .await
        .map_err(D::map_err)?;
        insert_event::<D>(
            &mut *tx,
            &StatusEvent {
                at,
                kind: change.kind,
                version: change.version,
                from: Some(from),
                to: change.to,
                route: change.route.clone(),
                reason: change.reason.clone(),
            },
        )
        .await?;
        outcomes.push(StatusTransition::Changed { from });
    }
    Ok(outcomes)
}

/// Every status change, oldest first.
pub(super) async fn version_events<'c, D: Dialect>(
    db: impl Executor<'c, Database = D>,
) -> Result<Vec<StatusEvent>, StoreError>
where
    for<'r> EventRow: FromRow<'r, D::Row>,
{
    let rows: Vec<EventRow> = sqlx::query_as(
        "SELECT at, kind, version, from_status, to_status, route, reason \
         FROM version_events ORDER BY id",
    )
    .fetch_all(db)
    .await
    .map_err(D::map_err)?;
    rows.into_iter().map(EventRow::into_event).collect()
}

pub(super) async fn absolute_versions<'c, D: Dialect>(
    db: impl Executor<'c, Database = D>,
) -> Result<Vec<AbsoluteVersion>, StoreError>
where
    for<'r> AbsoluteRow: FromRow<'r, D::Row>,
{
    let rows: Vec<AbsoluteRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {} FROM absolute_versions ORDER BY epoch DESC, created_at DESC, id DESC",
        D::ABSOLUTE_COLUMNS
    )))
    .fetch_all(db)
    .await
    .map_err(D::map_err)?;
    rows.into_iter().map(AbsoluteRow::into_version).collect()
}

pub(super) async fn absolute_version<D: Dialect>(
    conn: &mut D::Connection,
    id: AbsoluteId,
) -> Result<Option<(AbsoluteVersion, AbsoluteDetail)>, StoreError>
where
    for<'c> &'c mut D::Connection: Executor<'c, Database = D>,
    for<'q> AbsoluteId: Encode<'q, D> + Type<D>,
    for<'r> AbsoluteRow: FromRow<'r, D::Row>,
    for<'r> String: Decode<'r, D> + Type<D>,
    for<'r> Option<Vec<u8>>: Decode<'r, D> + Type<D>,
    usize: sqlx::ColumnIndex<D::Row>,
{
    let row: Option<AbsoluteRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {} FROM absolute_versions WHERE id = $1",
        D::ABSOLUTE_COLUMNS
    )))
    .bind(id)
    .fetch_optional(&mut *conn)
    .await
    .map_err(D::map_err)?;
    let Some(row) = row else {
        return Ok(None);
    };
    let (detail, packed): (String, Option<Vec<u8>>) = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {}, detail_points FROM absolute_versions WHERE id = $1",
        D::ABSOLUTE_DETAIL
    )))
    .bind(id)
    .fetch_one(&mut *conn)
    .await
    .map_err(D::map_err)?;
    let mut detail: AbsoluteDetail = from_json(&detail, "absolute detail")?;
    // Versions stored before migration 0008 hold their points in the JSON.
    if let Some(packed) = packed {
        detail.points = unpack_points(&packed).ok_or_else(|| {
            StoreError::Corrupt(format!("absolute version {id}: its packed points"))
        })?;
    }
    Ok(Some((row.into_version()?, detail)))
}

/// Insert a job for `request` unless an identical one is pending, whose row is then read.
/// `None` when neither happened: the pending job finished in between (the caller retries).
/// Each statement reads a fresh snapshot (PostgreSQL's READ COMMITTED): a concurrent
/// identical insert makes ours wait on the partial unique index and do nothing, and the
/// read that follows sees the winner.
pub(super) async fn enqueue_job<D: Dialect>(
    conn: &mut D::Connection,
    request: &JobRequest,
) -> Result<Option<(Job, bool)>, StoreError>
where
    for<'c> &'c mut D::Connection: Executor<'c, Database = D>,
    for<'q> i64: Encode<'q, D> + Type<D>,
    for<'q> bool: Encode<'q, D> + Type<D>,
    for<'r> JobRow: FromRow<'r, D::Row>,
{
    let at = now().tai_nanos();
    let inserted: Option<JobRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "INSERT INTO recalibration_jobs (window_start, window_end, segments, harmonics, \
         absolute, status, created_at, updated_at) \
         VALUES ($1, $2, $3, $4, $5, 'queued', $6, $6) \
         ON CONFLICT (window_start, window_end, segments, harmonics, absolute) \
         WHERE status IN ('queued', 'running') DO NOTHING RETURNING {}",
        D::JOB_COLUMNS
    )))
    .bind(request.start.tai_nanos())
    .bind(request.end.tai_nanos())
    .bind(i64::from(request.segments))
    .bind(i64::from(request.harmonics))
    .bind(request.absolute)
    .bind(at)
    .fetch_optional(&mut *conn)
    .await
    .map_err(D::map_err)?;
    if let Some(row) = inserted {
        return Ok(Some((row.into_job()?, true)));
    }
    let pending: Option<JobRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {} FROM recalibration_jobs WHERE window_start = $1 \
         AND window_end = $2 AND segments = $3 AND harmonics = $4 AND absolute = $5 \
         AND status IN ('queued', 'running')",
        D::JOB_COLUMNS
    )))
    .bind(request.start.tai_nanos())
    .bind(request.end.tai_nanos())
    .bind(i64::from(request.segments))
    .bind(i64::from(request.harmonics))
    .bind(request.absolute)
    .fetch_optional(&mut *conn)
    .await
    .map_err(D::map_err)?;
    pending
        .map(|row| row.into_job().map(|job| (job, false)))
        .transpose()
}

/// Claim a job in the caller's transaction (see [`super::JobStore::claim_job`]).
pub(super) async fn claim_job<D: Dialect>(
    tx: &mut D::Connection,
    worker: &str,
    lease_s: f64,
    max_attempts: u32,
) -> Result<Option<Job>, StoreError>
where
    for<'c> &'c mut D::Connection: Executor<'c, Database = D>,
    for<'q> i64: Encode<'q, D> + Type<D>,
    for<'q> &'q str: Encode<'q, D> + Type<D>,
    for<'q> String: Encode<'q, D> + Type<D>,
    for<'q> JobId: Encode<'q, D> + Type<D>,
    for<'r> (JobId, i64): FromRow<'r, D::Row>,
    for<'r> JobRow: FromRow<'r, D::Row>,
{
    let at = now();
    loop {
        let candidate: Option<(JobId, i64)> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
            "SELECT id, attempts FROM recalibration_jobs \
             WHERE status = 'queued' OR (status = 'running' AND lease_until < $1) \
             ORDER BY id LIMIT 1{}",
            D::LOCK_UNLOCKED_ROW
        )))
        .bind(at.tai_nanos())
        .fetch_optional(&mut *tx)
        .await
        .map_err(D::map_err)?;
        let Some((id, attempts)) = candidate else {
            return Ok(None);
        };
        if attempts >= i64::from(max_attempts) {
            sqlx::query(
                "UPDATE recalibration_jobs SET status = 'failed', error = $1, \
                 lease_until = NULL, updated_at = $2 WHERE id = $3",
            )
            .bind(exhausted_message(attempts))
            .bind(at.tai_nanos())
            .bind(id)
            .execute(&mut *tx)
            .await
            .map_err(D::map_err)?;
            continue;
        }
        let row: JobRow = sqlx::query_as(sqlx::AssertSqlSafe(format!(
            "UPDATE recalibration_jobs SET status = 'running', attempts = attempts + 1, \
             worker = $1, lease_until = $2, updated_at = $3 WHERE id = $4 \
             RETURNING {}",
            D::JOB_COLUMNS
        )))
        .bind(worker)
        .bind(nanos_after(at, lease_s))
        .bind(at.tai_nanos())
        .bind(id)
        .fetch_one(&mut *tx)
        .await
        .map_err(D::map_err)?;
        return row.into_job().map(Some);
    }
}

pub(super) async fn renew_lease<'c, D: Dialect>(
    db: impl Executor<'c, Database = D>,
    job: JobId,
    worker: &str,
    lease_s: f64,
) -> Result<bool, StoreError>
where
    for<'q> i64: Encode<'q, D> + Type<D>,
    for<'q> &'q str: Encode<'q, D> + Type<D>,
    for<'q> JobId: Encode<'q, D> + Type<D>,
{
    let at = now();
    let renewed = sqlx::query(
        "UPDATE recalibration_jobs SET lease_until = $1, updated_at = $2 \
         WHERE id = $3 AND worker = $4 AND status = 'running'",
    )
    .bind(nanos_after(at, lease_s))
    .bind(at.tai_nanos())
    .bind(job)
    .bind(worker)
    .execute(db)
    .await
    .map_err(D::map_err)?;
    Ok(D::rows_affected(&renewed) == 1)
}

/// Store the calibration and mark the job succeeded in the caller's transaction, if
/// `worker` holds the job; `None` (and nothing written: the caller rolls back) otherwise.
pub(super) async fn complete_job<D: Dialect>(
    tx: &mut D::Connection,
    job: JobId,
    worker: &str,
    calibration: &NewCalibration,
) -> Result<Option<SavedCalibration>, StoreError>
where
    for<'c> &'c mut D::Connection: Executor<'c, Database = D>,
    for<'q> i64: Encode<'q, D> + Type<D>,
    for<'q> f64: Encode<'q, D> + Type<D>,
    for<'q> &'q str: Encode<'q, D> + Type<D>,
    for<'q> String: Encode<'q, D> + Type<D>,
    for<'q> Vec<u8>: Encode<'q, D> + Type<D>,
    for<'q> JobId: Encode<'q, D> + Type<D>,
    for<'q> InstallationId: Encode<'q, D> + Type<D>,
    for<'r> InstallationId: Decode<'r, D> + Type<D>,
    for<'q> Option<AbsoluteId>: Encode<'q, D> + Type<D>,
    for<'q> Option<&'q str>: Encode<'q, D> + Type<D>,
    for<'r> AbsoluteId: Decode<'r, D> + Type<D>,
    for<'r> ModelId: Decode<'r, D> + Type<D>,
    for<'r> JobId: Decode<'r, D> + Type<D>,
    usize: sqlx::ColumnIndex<D::Row>,
{
    // On PostgreSQL the row lock orders this against a concurrent reclaim: whichever comes
    // second sees the other's outcome (job taken by another worker, or already succeeded).
    let held: Option<JobId> = sqlx::query_scalar(sqlx::AssertSqlSafe(format!(
        "SELECT id FROM recalibration_jobs \
         WHERE id = $1 AND worker = $2 AND status = 'running'{}",
        D::LOCK_ROW
    )))
    .bind(job)
    .bind(worker)
    .fetch_optional(&mut *tx)
    .await
    .map_err(D::map_err)?;
    if held.is_none() {
        return Ok(None);
    }
    let saved = insert_calibration::<D>(&mut *tx, calibration, &format!("job {job}")).await?;
    sqlx::query(sqlx::AssertSqlSafe(format!(
        "UPDATE recalibration_jobs SET status = 'succeeded', installation_id = $1, \
         model_ids = $2{}, absolute_version = $3, absolute_skipped = $4, lease_until = NULL, \
         error = NULL, updated_at = $5 WHERE id = $6",
        D::AS_JSON
    )))
    .bind(saved.installation_id)
    .bind(to_json(&saved.model_ids, "model ids")?)
    .bind(saved.absolute_id)
    .bind(calibration.absolute_skipped.as_deref())
    .bind(now().tai_nanos())
    .bind(job)
    .execute(&mut *tx)
    .await
    .map_err(D::map_err)?;
    Ok(Some(saved))
}

pub(super) async fn fail_job<'c, D: Dialect>(
    db: impl Executor<'c, Database = D>,
    job: JobId,
    worker: &str,
    error: &str,
) -> Result<bool, StoreError>
where
    for<'q> i64: Encode<'q, D> + Type<D>,
    for<'q> &'q str: Encode<'q, D> + Type<D>,
    for<'q> JobId: Encode<'q, D> + Type<D>,
{
    let failed = sqlx::query(
        "UPDATE recalibration_jobs SET status = 'failed', error = $1, lease_until = NULL, \
         updated_at = $2 WHERE id = $3 AND worker = $4 AND status = 'running'",
    )
    .bind(error)
    .bind(now().tai_nanos())
    .bind(job)
    .bind(worker)
    .execute(db)
    .await
    .map_err(D::map_err)?;
    Ok(D::rows_affected(&failed) == 1)
}

pub(super) async fn job<'c, D: Dialect>(
    db: impl Executor<'c, Database = D>,
    id: JobId,
) -> Result<Option<Job>, StoreError>
where
    for<'q> JobId: Encode<'q, D> + Type<D>,
    for<'r> JobRow: FromRow<'r, D::Row>,
{
    let row: Option<JobRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {} FROM recalibration_jobs WHERE id = $1",
        D::JOB_COLUMNS
    )))
    .bind(id)
    .fetch_optional(db)
    .await
    .map_err(D::map_err)?;
    row.map(JobRow::into_job).transpose()
}

pub(super) async fn jobs<'c, D: Dialect>(
    db: impl Executor<'c, Database = D>,
    limit: u32,
) -> Result<Vec<Job>, StoreError>
where
    for<'q> i64: Encode<'q, D> + Type<D>,
    for<'r> JobRow: FromRow<'r, D::Row>,
{
    let rows: Vec<JobRow> = sqlx::query_as(sqlx::AssertSqlSafe(format!(
        "SELECT {} FROM recalibration_jobs ORDER BY id DESC LIMIT $1",
        D::JOB_COLUMNS
    )))
    .bind(i64::from(limit))
    .fetch_all(db)
    .await
    .map_err(D::map_err)?;
    rows.into_iter().map(JobRow::into_job).collect()
}

/// Upsert Earth orientation rows by MJD in the caller's transaction.
pub(super) async fn store_eop<D: Dialect>(
    tx: &mut D::Connection,
    samples: &[EopSample],
) -> Result<u64, StoreError>
where
    for<'c> &'c mut D::Connection: Executor<'c, Database = D>,
    for<'q> i64: Encode<'q, D> + Type<D>,
    for<'q> f64: Encode<'q, D> + Type<D>,
    for<'q> Option<f64>: Encode<'q, D> + Type<D>,
{
    let loaded_at = now().tai_nanos();
    for s in samples {
        sqlx::query(
            "INSERT INTO eop (mjd, x_arcsec, y_arcsec, ut1_minus_utc_s, lod_ms, loaded_at) \
             VALUES ($1, $2, $3, $4, $5, $6) ON CONFLICT (mjd) DO UPDATE SET \
             x_arcsec = EXCLUDED.x_arcsec, y_arcsec = EXCLUDED.y_arcsec, \
             ut1_minus_utc_s = EXCLUDED.ut1_minus_utc_s, lod_ms = EXCLUDED.lod_ms, \
             loaded_at = EXCLUDED.loaded_at",
        )
        .bind(s.mjd)
        .bind(s.x_arcsec)
        .bind(s.y_arcsec)
        .bind(s.ut1_minus_utc_s)
        .bind(s.lod_ms)
        .bind(loaded_at)
        .execute(&mut *tx)
        .await
        .map_err(D::map_err)?;
    }
    Ok(samples.len() as u64)
}

pub(super) async fn eop<'c, D: Dialect>(
    db: impl Executor<'c, Database = D>,
) -> Result<Vec<EopSample>, StoreError>
where
    for<'r> (f64, f64, f64, f64, Option<f64>): FromRow<'r, D::Row>,
{
    let rows: Vec<(f64, f64, f64, f64, Option<f64>)> = sqlx::query_as(
        "SELECT mjd, x_arcsec, y_arcsec, ut1_minus_utc_s, lod_ms FROM eop ORDER BY mjd",
    )
    .fetch_all(db)
    .await
    .map_err(D::map_err)?;
    Ok(rows
        .into_iter()
        .map(
            |(mjd, x_arcsec, y_arcsec, ut1_minus_utc_s, lod_ms)| EopSample {
                mjd,
                x_arcsec,
                y_arcsec,
                ut1_minus_utc_s,
                lod_ms,
            },
        )
        .collect())
}
