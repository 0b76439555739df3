//! CCSDS and tabular exchange over HTTP.
//!
//! - `GET /v1/attitude?pair&start&end&step_s`: the compensated attitude at every step from
//!   stored telemetry and orbit, as JSON (the compensate result shape), CSV or a CCSDS AEM,
//!   chosen by `Accept`.
//! - [`oem_ingest`]: lets `POST /v1/telemetry/orbit` take a CCSDS OEM
//!   (`Content-Type: application/ccsds-oem`). The OEM is turned into the JSON batch that
//!   route already takes and handed on, so validation, all-or-nothing storage and
//!   idempotency are exactly the JSON path's.

use std::fmt::Write as _;

use axum::body::Body;
use axum::extract::rejection::QueryRejection;
use axum::extract::{Query, Request, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use nalgebra::{Quaternion, UnitQuaternion};
use serde::{Deserialize, Serialize};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::attitude::{CompensationBatchDto, CompensationResultDto, item_error, refused_with};
use super::error::ErrorBody;
use super::pin::Pin;
use super::{ApiError, ApiResult};
use crate::app::App;
use crate::ccsds::{AEM_MEDIA_TYPE, Aem, AemSegment, CcsdsError, Header, OEM_MEDIA_TYPE, Oem};
use crate::domain::{Instant, Pair};
use crate::service::compensation::{BatchError, Item};
use crate::service::export::{attitude_series, grid};
use crate::wire::{OrbitBatchDto, OrbitSampleDto, QuaternionDto};

pub fn router() -> OpenApiRouter<App> {
    OpenApiRouter::new().routes(routes!(export_attitude))
}

/// The query of `GET /v1/attitude`. All are required; they arrive as text so that each
/// bad one is named in the answer.
#[derive(Debug, Clone, Default, Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ExportQuery {
    /// `ss12`, `ss13` or `ss23`.
    #[param(required = true, example = "ss12")]
    pub pair: Option<String>,
    /// First epoch, RFC 3339 UTC; always included.
    #[param(
        required = true,
        example = "2022-01-02T03:00:00Z",
        pattern = "^[0-9]{4}-(0[1-9]|1[0-2])-(0[1-9]|[12][0-9]|3[01])T([01][0-9]|2[0-3]):[0-5][0-9]:([0-5][0-9]|60)(\\.[0-9]{1,9})?Z$"
    )]
    pub start: Option<String>,
    /// Last epoch, RFC 3339 UTC; included when a whole number of steps from `start`.
    #[param(
        required = true,
        example = "2022-01-02T03:10:00Z",
        pattern = "^[0-9]{4}-(0[1-9]|1[0-2])-(0[1-9]|[12][0-9]|3[01])T([01][0-9]|2[0-3]):[0-5][0-9]:([0-5][0-9]|60)(\\.[0-9]{1,9})?Z$"
    )]
    pub end: Option<String>,
    /// Seconds between epochs, > 0 (rounded to the nanosecond).
    // Kept as text, so a bad value gets this route's own 422 rather than the extractor's 400.
    #[param(required = true, value_type = f64, example = 0.25)]
    pub step_s: Option<String>,
    /// Ask for the absolute attitude (default false): every epoch must then lie where an
    /// absolute version applies (else 409 `not_covered`), and an AEM carries
    /// `q_j2000_from_body_absolute` instead of the relatively compensated attitude.
    pub absolute: Option<bool>,
    /// Serve with exactly this LFE version (and the rest of its calibration), whatever its
    /// status (CONTRACT "Reproducible answers").
    pub model_version: Option<String>,
    /// Serve with exactly this absolute version.
    pub absolute_version: Option<String>,
    /// Serve with the versions that were active at this time (RFC 3339).
    pub as_of: Option<String>,
}

/// A parameter that cannot be used, for the 422 `details`.
#[derive(Debug, Clone, Serialize)]
struct ParamError {
    field: &'static str,
    reason: String,
}

/// An epoch that cannot be compensated, for the 422 `details`: compensate's
/// `{index, field, reason}` plus the epoch itself.
#[derive(Debug, Clone, Serialize)]
struct EpochError {
    index: usize,
    t: Instant,
    field: String,
    reason: String,
}

/// 409 without a model; else a 422 naming each epoch that cannot be compensated.
fn refused(e: BatchError, items: &[Item]) -> ApiError {
    refused_with(e, |failures| {
        ApiError::unprocessable(
            "invalid_items",
            format!(
                "{} of {} epochs cannot be compensated",
                failures.len(),
                items.len()
            ),
        )
        .with_details(
            failures
                .into_iter()
                .map(|(index, failure)| {
                    let error = item_error(index, failure);
                    EpochError {
                        index,
                        t: items[index].t,
                        field: error.field,
                        reason: error.reason,
                    }
                })
                .collect::<Vec<_>>(),
        )
    })
}

/// The representations `GET /v1/attitude` answers in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Format {
    Json,
    Csv,
    Aem,
}

impl Format {
    fn content_type(self) -> &'static str {
        match self {
            Self::Json => "application/json",
            Self::Csv => "text/csv; charset=utf-8",
            Self::Aem => AEM_MEDIA_TYPE,
        }
    }
}

/// The best format `Accept` allows: the highest q, an exact type before a wildcard, then
/// the first listed. No header (or an empty one) means JSON; `None` means none is acceptable.
fn negotiate(accept: Option<&str>) -> Option<Format> {
    let Some(accept) = accept.filter(|a| !a.trim().is_empty()) else {
        return Some(Format::Json);
    };
    let mut best: Option<(f32, bool, Format)> = None;
    for range in accept.split(',') {
        let mut parts = range.split(';');
        let media = parts.next().unwrap_or("").trim().to_ascii_lowercase();
        let q = parts
            .filter_map(|p| p.trim().strip_prefix("q="))
            .next()
            .map_or(Some(1.0), |q| q.trim().parse::<f32>().ok());
        let Some(q) = q.filter(|q| *q > 0.0) else {
            continue;
        };
        let (format, exact) = match media.as_str() {
            "application/json" => (Format::Json, true),
            "text/csv" => (Format::Csv, true),
            m if m == AEM_MEDIA_TYPE => (Format::Aem, true),
            "*/*" | "application/*" => (Format::Json, false),
            "text/*" => (Format::Csv, false),
            _ => continue,
        };
        if best.is_none_or(|(bq, bexact, _)| q > bq || (q == bq && exact && !bexact)) {
            best = Some((q, exact, format));
        }
    }
    best.map(|(_, _, format)| format)
}

/// The epochs `start, start + step, …` up to `end`, all checked against the item limit.
fn parse_query(query: ExportQuery, max_items: usize) -> ApiResult<(Pair, Vec<Instant>)> {
    let missing: Vec<&str> = [
        ("pair", query.pair.is_none()),
        ("start", query.start.is_none()),
        ("end", query.end.is_none()),
        ("step_s", query.step_s.is_none()),
    ]
    .into_iter()
    .filter_map(|(name, absent)| absent.then_some(name))
    .collect();
    if !missing.is_empty() {
        return Err(ApiError::bad_request(format!(
            "missing query parameters: {} (GET /v1/attitude?pair=ss12&start=..&end=..&step_s=..)",
            missing.join(", ")
        ))
        .with_details(missing));
    }
    let mut errors = Vec::new();
    let mut fail = |field, reason: String| errors.push(ParamError { field, reason });
    let pair = query
        .pair
        .unwrap_or_default()
        .parse::<Pair>()
        .map_err(|e| fail("pair", e.to_string()))
        .ok();
    let mut time = |field, text: Option<String>| {
        text.unwrap_or_default()
            .parse::<Instant>()
            .map_err(|e| fail(field, e.to_string()))
            .ok()
    };
    let (start, end) = (time("start", query.start), time("end", query.end));
    let step_ns = match query.step_s.unwrap_or_default().trim().parse::<f64>() {
        // `as` saturates, so an absurd step is one that spans everything.
        Ok(s) if s.is_finite() && (s * 1e9).round() >= 1.0 => Some((s * 1e9).round() as i64),
        Ok(s) => {
            fail("step_s", format!("must be at least 1e-9 s, got {s}"));
            None
        }
        Err(_) => {
            fail("step_s", "must be a number of seconds".into());
            None
        }
    };
    if let (Some(start), Some(end)) = (start, end)
        && end < start
    {
        fail("end", format!("{end} is before start {start}"));
    }
    let (Some(pair), Some(start), Some(end), Some(step_ns), true) =
        (pair, start, end, step_ns, errors.is_empty())
    else {
        return Err(ApiError::unprocessable(
            "invalid_parameters",
            format!("{} invalid query parameters", errors.len()),
        )
        .with_details(errors));
    };
    let epochs =
        grid(start, end, step_ns, max_items).map_err(|e| ApiError::too_large(e.to_string()))?;
    Ok((pair, epochs))
}

/// [`CompensationBatchDto`] over borrowed results.
#[derive(Serialize)]
struct Results<'a> {
    results: &'a [CompensationResultDto],
}

/// The compensated results in one of the formats.
fn render(
    format: Format,
    satellite: &str,
    results: &[CompensationResultDto],
    absolute: bool,
) -> Result<Vec<u8>, ApiError> {
    match format {
        Format::Json => serde_json::to_vec(&Results { results })
            .map_err(|e| ApiError::internal(format!("serialising the results: {e}"))),
        Format::Csv => Ok(csv(results).into_bytes()),
        Format::Aem => Ok(aem(satellite, results, absolute).to_kvn().into_bytes()),
    }
}

fn csv(results: &[CompensationResultDto]) -> String {
    let mut out = String::with_capacity(64 + 300 * results.len());
    out.push_str(
        "t,pair,w,x,y,z,w0,x0,y0,z0,yaw_arcsec,roll_arcsec,pitch_arcsec,arg_lat_deg,model_version,\
         wa,xa,ya,za,absolute_version\n",
    );
    for r in results {
        let (q, q0, lfe) = (
            r.q_j2000_from_body,
            r.q_j2000_from_body_initial,
            r.lfe_arcsec,
        );
        let model_version: &dyn std::fmt::Display = match &r.model_version {
            Some(id) => id,
            None => &"",
        };
        // `{}` of an f64 is its shortest exact decimal: the CSV reads back bit for bit.
        write!(
            out,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.t,
            r.pair,
            q.w,
            q.x,
            q.y,
            q.z,
            q0.w,
            q0.x,
            q0.y,
            q0.z,
            lfe.yaw,
            lfe.roll,
            lfe.pitch,
            r.arg_lat_deg,
            model_version
        )
        .expect("writing to a String");
        // The absolute attitude's columns stay empty where no absolute version applies.
        match (r.q_j2000_from_body_absolute, r.absolute_version) {
            (Some(qa), Some(id)) => writeln!(out, ",{},{},{},{},{id}", qa.w, qa.x, qa.y, qa.z),
            _ => writeln!(out, ",,,,,"),
        }
        .expect("writing to a String");
    }
    out
}

fn unit(q: QuaternionDto) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(q.w, q.x, q.y, q.z))
}

/// The AEM of `results`: their compensated attitude, or with `absolute` (every result then
/// carries one) their absolute attitude.
fn aem(satellite: &str, results: &[CompensationResultDto], absolute: bool) -> Aem {
    // Version ids listed in the order of their text, as they always were.
    let listed = |ids: std::collections::HashSet<String>, none: &str| {
        let mut ids: Vec<String> = ids.into_iter().collect();
        ids.sort_unstable();
        if ids.is_empty() {
            none.to_owned()
        } else {
            ids.join(", ")
        }
    };
    let models = listed(
        results
            .iter()
            .filter_map(|r| r.model_version.map(|id| id.to_string()))
            .collect(),
        "none (reference pair)",
    );
    let pair = results.first().map_or("", |r| r.pair.as_str());
    let mut comments = vec![
        if absolute {
            format!("Absolute attitude q_j2000_from_body_absolute of star-sensor pair {pair}")
        } else {
            format!("Compensated attitude q_j2000_from_body of star-sensor pair {pair}")
        },
        format!("Model versions: {models}"),
    ];
    if absolute {
        let versions = listed(
            results
                .iter()
                .filter_map(|r| r.absolute_version.as_ref().map(|id| id.to_string()))
                .collect(),
            "none",
        );
        comments.push(format!("Absolute versions: {versions}"));
    }
    Aem {
        header: Header {
            creation_date: crate::storage::now(),
            originator: "ALFE".into(),
            message_id: None,
            comments: vec![],
        },
        segments: vec![AemSegment {
            object_name: satellite.to_owned(),
            // The service does not know the international designator; the standard says UNKNOWN.
            object_id: "UNKNOWN".into(),
            center_name: Some("EARTH".into()),
            comments,
            // Epochs are evenly spaced samples of a smooth attitude: SLERP between them.
            interpolation: Some(("LINEAR".into(), 1)),
            attitudes: results
                .iter()
                .map(|r| {
                    let q = match (absolute, r.q_j2000_from_body_absolute) {
                        (true, Some(qa)) => qa,
                        _ => r.q_j2000_from_body,
                    };
                    (r.t, unit(q))
                })
                .collect(),
        }],
    }
}

/// Compensated attitude of one pair on a regular grid of epochs, from stored telemetry.
#[utoipa::path(
    get,
    path = "/v1/attitude",
    tag = "attitude",
    params(ExportQuery),
    responses(
        (status = 200, description = "The compensation of every epoch, in the format `Accept` asks for (JSON by default)", content(
            (CompensationBatchDto = "application/json"),
            (String = "text/csv", example = "t,pair,w,x,y,z,w0,x0,y0,z0,yaw_arcsec,roll_arcsec,pitch_arcsec,arg_lat_deg,model_version,wa,xa,ya,za,absolute_version"),
            (String = "application/ccsds-aem"),
        )),
        (status = 400, description = "Missing or malformed query parameters", body = ErrorBody),
        (status = 401, body = ErrorBody),
        (status = 404, description = "A pinned version that does not exist", body = ErrorBody),
        (status = 406, description = "Accept names no format this route has", body = ErrorBody),
        (status = 409, description = "No model version yet (no_model), or `absolute=true` with epochs no absolute version covers (not_covered, their indices in details)", body = ErrorBody),
        (status = 413, description = "More epochs than `max_compensation_items`", body = ErrorBody),
        (status = 422, description = "Invalid parameters, or epochs without telemetry or orbit (index, t and reason)", body = ErrorBody),
        (status = 503, body = ErrorBody),
    ),
    security((), ("bearer" = []))
)]
async fn export_attitude(
    State(app): State<App>,
    headers: HeaderMap,
    query: Result<Query<ExportQuery>, QueryRejection>,
) -> ApiResult<Response> {
    let Query(query) = query.map_err(|e| ApiError::bad_request(e.body_text()))?;
    let accept = headers.get(header::ACCEPT).and_then(|v| v.to_str().ok());
    let format = negotiate(accept).ok_or_else(|| {
        ApiError::new(
            StatusCode::NOT_ACCEPTABLE,
            "not_acceptable",
            format!(
                "Accept {:?} names no format of this route: application/json, text/csv or {AEM_MEDIA_TYPE}",
                accept.unwrap_or("")
            ),
        )
    })?;
    let absolute = query.absolute.unwrap_or(false);
    let selection = Pin {
        model_version: query.model_version.as_deref(),
        absolute_version: query.absolute_version.as_deref(),
        as_of: query.as_of.as_deref(),
    }
    .selection()?;
    let (pair, epochs) = parse_query(query, app.config().server.max_compensation_items)?;
    let prepared = attitude_series(&app, pair, &epochs, selection).await?;
    let satellite = app.config().satellite.name.clone();
    let count = epochs.len() as u64;
    let body = tokio::task::spawn_blocking(move || {
        let results: Vec<CompensationResultDto> = prepared
            .resolve_all()
            .map_err(|e| refused(e, prepared.items()))?
            .into_iter()
            .zip(prepared.items())
            .map(|(resolved, item)| CompensationResultDto::new(item, resolved))
            .collect();
        if absolute {
            let uncovered: Vec<usize> = (results.iter().enumerate())
                .filter(|(_, r)| r.q_j2000_from_body_absolute.is_none())
                .map(|(index, _)| index)
                .collect();
            if !uncovered.is_empty() {
                return Err(ApiError::not_covered(uncovered, "epochs"));
            }
        }
        render(format, &satellite, &results, absolute)
    })
    .await
    .map_err(|e| ApiError::internal(format!("export task failed: {e}")))??;
    metrics::counter!("alfe_compensations_total").increment(count);
    Ok((
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static(format.content_type()),
        )],
        body,
    )
        .into_response())
}

// ---------------------------------------------------------------------------------------------
// OEM ingest

/// The query an OEM ingest may carry.
#[derive(Debug, Clone, Default, Deserialize)]
struct OemQuery {
    batch_id: Option<String>,
}

fn is_media_type(headers: &HeaderMap, media_type: &str) -> bool {
    headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .is_some_and(|v| v.trim().eq_ignore_ascii_case(media_type))
}

/// FNV-1a, 128 bits: a batch id that is the same for the same bytes on every build and
/// release (std's hasher promises neither), with collisions out of reach for ingest volumes.
fn content_hash(bytes: &[u8]) -> u128 {
    const OFFSET: u128 = 0x6c62_272e_07bb_0142_62b8_2175_6295_c58d;
    const PRIME: u128 = 0x0000_0000_0100_0000_0000_0000_0000_013b;
    bytes
        .iter()
        .fold(OFFSET, |h, &b| (h ^ u128::from(b)).wrapping_mul(PRIME))
}

fn oem_error(e: CcsdsError) -> ApiError {
    let details = serde_json::json!({"line": e.line()});
    match e {
        CcsdsError::Syntax { .. } | CcsdsError::Missing { .. } => {
            ApiError::new(StatusCode::BAD_REQUEST, "malformed_oem", e.to_string())
        }
        CcsdsError::Unsupported { .. } | CcsdsError::Invalid { .. } => {
            ApiError::unprocessable("invalid_oem", e.to_string())
        }
    }
    .with_details(details)
}

/// Middleware on the ingest routes: a `POST /v1/telemetry/orbit` whose body is a CCSDS OEM
/// becomes the equivalent JSON batch; every other request passes untouched.
///
/// The batch id is the `batch_id` query parameter, else `oem-` and the 128-bit FNV-1a hash
/// of the body, so re-sending the same file is a replay. The samples keep file order across
/// segments, so a 422's `index` counts data lines from the top of the file.
pub async fn oem_ingest(State(app): State<App>, request: Request, next: Next) -> Response {
    if request.method() != Method::POST
        || request.uri().path() != "/v1/telemetry/orbit"
        || !is_media_type(request.headers(), OEM_MEDIA_TYPE)
    {
        return next.run(request).await;
    }
    match oem_as_json(&app, request).await {
        Ok(request) => next.run(request).await,
        Err(e) => e.into_response(),
    }
}

async fn oem_as_json(app: &App, request: Request) -> ApiResult<Request> {
    let (mut parts, body) = request.into_parts();
    let Query(query) = Query::<OemQuery>::try_from_uri(&parts.uri)
        .map_err(|e| ApiError::bad_request(e.body_text()))?;
    let limit = app.config().server.max_body_bytes;
    let bytes = axum::body::to_bytes(body, limit)
        .await
        .map_err(|e| ApiError::too_large(format!("request body is too large: {e}")))?;
    let text = std::str::from_utf8(&bytes)
        .map_err(|e| ApiError::bad_request(format!("an OEM is ASCII text: {e}")))?;
    let oem = Oem::parse(text).map_err(oem_error)?;
    let mut frames: Vec<_> = oem.segments.iter().map(|s| s.frame).collect();
    frames.dedup();
    let frame = match frames[..] {
        [frame] => frame,
        _ => {
            return Err(ApiError::unprocessable(
                "mixed_frames",
                "the segments of this OEM are in different frames; send one file per frame",
            ));
        }
    };
    let batch = OrbitBatchDto {
        batch_id: query
            .batch_id
            .unwrap_or_else(|| format!("oem-{:032x}", content_hash(&bytes))),
        frame: frame.as_wire().to_owned(),
        samples: oem.states().map(OrbitSampleDto::from).collect(),
    };
    let json = serde_json::to_vec(&batch)
        .map_err(|e| ApiError::internal(format!("re-encoding the OEM: {e}")))?;
    // The JSON route's body limit applies again to this re-encoding, which is longer than
    // the KVN: say so rather than let it answer a puzzling "body too large".
    if json.len() > limit {
        return Err(ApiError::too_large(format!(
            "the OEM's {} states make a batch larger than the {limit}-byte body limit; split the file",
            batch.samples.len()
        )));
    }
    parts.headers.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/json"),
    );
    parts
        .headers
        .insert(header::CONTENT_LENGTH, json.len().into());
    Ok(Request::from_parts(parts, Body::from(json)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accept_picks_the_preferred_format() {
        for (accept, want) in [
            (None, Some(Format::Json)),
            (Some(""), Some(Format::Json)),
            (Some("*/*"), Some(Format::Json)),
            (Some("text/csv"), Some(Format::Csv)),
            (Some("application/ccsds-aem"), Some(Format::Aem)),
            (
                Some("text/csv;q=0.5, application/ccsds-aem"),
                Some(Format::Aem),
            ),
            (Some("*/*;q=0.9, text/csv;q=0.9"), Some(Format::Csv)),
            (Some("application/json, text/csv"), Some(Format::Json)),
            (Some("TEXT/CSV; charset=utf-8"), Some(Format::Csv)),
            (Some("image/png"), None),
            (Some("text/csv;q=0"), None),
        ] {
            assert_eq!(negotiate(accept), want, "{accept:?}");
        }
    }

    #[test]
    fn the_grid_includes_start_and_an_end_on_a_step() {
        let query = |start: &str, end: &str, step: &str| ExportQuery {
            pair: Some("ss12".into()),
            start: Some(start.into()),
            end: Some(end.into()),
            step_s: Some(step.into()),
            ..ExportQuery::default()
        };
        let (_, epochs) = parse_query(
            query("2022-01-01T00:00:00Z", "2022-01-01T00:00:01Z", "0.25"),
            10,
        )
        .unwrap();
        assert_eq!(epochs.len(), 5);
        assert_eq!(epochs[4].to_string(), "2022-01-01T00:00:01Z");
        let (_, epochs) = parse_query(
            query("2022-01-01T00:00:00Z", "2022-01-01T00:00:00.9Z", "0.25"),
            10,
        )
        .unwrap();
        assert_eq!(epochs.len(), 4);
        let too_many = parse_query(
            query("2022-01-01T00:00:00Z", "2022-01-02T00:00:00Z", "1"),
            10,
        );
        assert_eq!(too_many.unwrap_err().status, StatusCode::PAYLOAD_TOO_LARGE);
        let bad = parse_query(
            query("2022-01-01T00:00:01Z", "2022-01-01T00:00:00Z", "0"),
            10,
        );
        let bad = bad.unwrap_err();
        assert_eq!(bad.status, StatusCode::UNPROCESSABLE_ENTITY);
        assert_eq!(bad.details.unwrap().as_array().unwrap().len(), 2);
    }

    #[test]
    fn the_content_hash_is_fnv1a_128() {
        // The published FNV-1a 128-bit value of the empty string is its offset basis.
        assert_eq!(content_hash(b""), 0x6c62_272e_07bb_0142_62b8_2175_6295_c58d);
        assert_ne!(content_hash(b"a"), content_hash(b"b"));
    }
}
