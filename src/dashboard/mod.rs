//! The operator dashboard: server-rendered HTML pages with SVG charts drawn in Rust.
//!
//! * `/` — latest model and installation versions, recent jobs, telemetry coverage per
//!   day and sensor, and the attitude-mode timeline of one day (`?day=YYYY-MM-DD`).
//! * `/models/{id}` — one model version: the denoised LFE against u (recomputed from the
//!   stored telemetry of its window, cached per id), the fitted model and the residuals
//!   (the paper's Fig. 5).
//! * `/evolution?pair=ss12` — every stored version of a pair evaluated over u, as one heat
//!   map per angle (the paper's Fig. 3).
//! * `/accuracy` — the most recent `/v1/accuracy` results, initial vs compensated (the
//!   paper's Tables 6–7 and Fig. 7).
//!
//! The routes are GET only and behind the read token when one is configured.

pub mod html;
pub mod svg;

use std::collections::{HashMap, VecDeque};
use std::fmt::Write as _;
use std::sync::{Arc, Mutex, MutexGuard};

use axum::Router;
use axum::extract::{Path, Query, State};
use axum::http::StatusCode;
use axum::middleware;
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use serde::Deserialize;

use crate::domain::lfe::extract_lfe;
use crate::domain::model::{PerAngle, ResidualStats};
use crate::domain::orbit::OrbitTrack;
use crate::domain::telemetry::AlignedTelemetry;
use crate::domain::{Instant, Pair, Sensor, YawRollPitch};
use crate::http::geolocation::{AccuracyResponseDto, AccuracyStatsDto};
use crate::http::{AppState, auth};
use crate::storage::{DailyCoverage, JobStatus, ModelVersion, StoreError};
use html::{date, escape, num, page, short_time, table, url_encode};
use svg::{BandChart, BandRow, BarChart, HeatMap, LineChart, PALETTE, Series, SeriesStyle};

/// Accuracy results kept in memory for `/accuracy`.
pub const ACCURACY_KEPT: usize = 50;
/// Model versions whose recomputed LFE is kept in memory.
const LFE_CACHE_ENTRIES: usize = 16;
/// Points of the denoised LFE drawn per angle.
const LFE_PLOT_POINTS: usize = 2000;
/// Orbit loaded beyond a model's window, as the recalibration job does.
const ORBIT_MARGIN_S: f64 = 120.0;
/// Jobs listed on the overview.
const JOBS_LISTED: u32 = 20;
/// Columns of the evolution heat maps (u step 360 / N degrees).
const EVOLUTION_COLUMNS: usize = 120;

/// What the dashboard keeps in memory (part of [`AppState`]).
#[derive(Debug, Default)]
pub struct DashboardState {
    accuracy: Mutex<VecDeque<AccuracyRecord>>,
    lfe: Mutex<HashMap<String, Arc<LfePlot>>>,
    /// The last timeline computed: its day, the telemetry stamp it saw, the result.
    timeline: Mutex<Option<(Instant, String, Arc<Timeline>)>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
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
        .route("/", get(overview))
        .route("/models/{id}", get(model_page))
        .route("/evolution", get(evolution))
        .route("/accuracy", get(accuracy))
        .route_layer(middleware::from_fn_with_state(
            state.clone(),
            auth::require_read,
        ))
}

/// A page that could not be rendered, as an HTML error page.
#[derive(Debug)]
struct PageError(StatusCode, String);

impl IntoResponse for PageError {
    fn into_response(self) -> Response {
        let title = self.0.canonical_reason().unwrap_or("Error");
        let body = format!(
            "<h1>{} {}</h1><p class=\"error\">{}</p><p><a href=\"/\">Back to the overview</a></p>",
            self.0.as_u16(),
            escape(title),
            escape(&self.1)
        );
        (self.0, Html(page(title, "", &body))).into_response()
    }
}

impl From<StoreError> for PageError {
    fn from(e: StoreError) -> Self {
        let status = match e {
            StoreError::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
            _ => StatusCode::INTERNAL_SERVER_ERROR,
        };
        PageError(status, e.to_string())
    }
}

type PageResult = Result<Html<String>, PageError>;

fn status_cell(status: JobStatus) -> String {
    format!(
        "<span class=\"status-{0}\">{0}</span>",
        escape(status.as_str())
    )
}

fn model_link(id: &str) -> String {
    format!("<a href=\"/models/{}\">{}</a>", url_encode(id), escape(id))
}

fn rms_cell(stats: &PerAngle<ResidualStats>) -> String {
    format!(
        "{} / {} / {}",
        num(stats.yaw.rms, 3),
        num(stats.roll.rms, 3),
        num(stats.pitch.rms, 3)
    )
}

fn window_cell(start: Instant, end: Instant) -> String {
    escape(&format!("{} – {}", short_time(start), short_time(end)))
}

// ---------------------------------------------------------------- overview

#[derive(Debug, Deserialize)]
struct DayQuery {
    day: Option<String>,
}

async fn overview(State(state): State<AppState>, Query(query): Query<DayQuery>) -> PageResult {
    let requested_day = match query.day.as_deref().filter(|d| !d.is_empty()) {
        None => None,
        Some(d) => Some(format!("{d}T00:00:00Z").parse::<Instant>().map_err(|_| {
            PageError(
                StatusCode::BAD_REQUEST,
                format!("day must be a UTC date such as 2022-01-01, got {d:?}"),
            )
        })?),
    };
    let models = state.store.models(None).await?;
    let installations = state.store.installations().await?;
    let jobs = state.store.jobs(JOBS_LISTED).await?;
    // Every day from 2000 to a year ahead (coverage answers from its per-day table).
    let far_past = Instant::from_utc(2000, 1, 1, 0, 0, 0, 0).expect("a valid date");
    let ahead = crate::storage::now()
        .plus_seconds(366.0 * 86_400.0)
        .utc_day_start()
        .expect("a calendar day");
    let coverage = state.store.coverage(far_past, ahead).await?;

    let mut body = String::from("<h1>Overview</h1>");
    body.push_str("<h2>Latest model versions</h2>");
    let latest: Vec<&ModelVersion> = Pair::NON_REFERENCE
        .iter()
        .filter_map(|&pair| models.iter().find(|m| m.pair == pair))
        .collect();
    if latest.is_empty() {
        body.push_str(
            "<p class=\"note\" id=\"no-models\">No model versions yet: ingest telemetry and \
             run a recalibration (POST /v1/admin/recalibrations).</p>",
        );
    } else {
        let rows: Vec<Vec<String>> = latest
            .iter()
            .map(|m| {
                vec![
                    escape(m.pair.as_str()),
                    model_link(&m.id),
                    escape(&short_time(m.epoch)),
                    window_cell(m.window_start, m.window_end),
                    escape(m.model.kind()),
                    rms_cell(&m.residual_arcsec),
                    escape(&m.installation_id),
                ]
            })
            .collect();
        body.push_str(&table(
            &[
                "pair",
                "model",
                "epoch (UTC)",
                "window",
                "family",
                "residual RMS yaw / roll / pitch (″)",
                "installation",
            ],
            &[false, false, false, false, false, true, false],
            &rows,
        ));
        let _ = write!(
            body,
            "<p>{} model versions stored · <a href=\"/evolution?pair=ss12\">evolution of ss12</a> · \
             <a href=\"/evolution?pair=ss13\">ss13</a></p>",
            models.len()
        );
    }

    body.push_str("<h2>Latest installation version</h2>");
    match installations.first() {
        None => body
            .push_str("<p class=\"note\" id=\"no-installations\">No installation version yet.</p>"),
        Some(i) => {
            let c = &i.correction_arcsec;
            body.push_str(&table(
                &[
                    "installation",
                    "epoch (UTC)",
                    "window",
                    "correction from ground ss1 / ss2 / ss3 (″)",
                ],
                &[false, false, false, true],
                &[vec![
                    escape(&i.id),
                    escape(&short_time(i.epoch)),
                    window_cell(i.window_start, i.window_end),
                    format!("{} / {} / {}", num(c.ss1, 2), num(c.ss2, 2), num(c.ss3, 2)),
                ]],
            ));
        }
    }

    body.push_str("<h2>Recent recalibration jobs</h2>");
    if jobs.is_empty() {
        body.push_str("<p class=\"note\" id=\"no-jobs\">No recalibration jobs yet.</p>");
    } else {
        let rows: Vec<Vec<String>> = jobs
            .iter()
            .map(|j| {
                vec![
                    escape(&j.id),
                    status_cell(j.status),
                    window_cell(j.request.start, j.request.end),
                    j.attempts.to_string(),
                    j.model_ids
                        .iter()
                        .map(|id| model_link(id))
                        .collect::<Vec<_>>()
                        .join(", "),
                    escape(j.error.as_deref().unwrap_or("")),
                    escape(&short_time(j.updated_at)),
                ]
            })
            .collect();
        body.push_str(&table(
            &[
                "job",
                "status",
                "window",
                "attempts",
                "models",
                "error",
                "updated (UTC)",
            ],
            &[false, false, false, true, false, false, false],
            &rows,
        ));
    }

    body.push_str("<h2>Telemetry coverage</h2>");
    if coverage.is_empty() {
        body.push_str(
            "<p class=\"note\" id=\"no-telemetry\">No star-sensor telemetry stored yet.</p>",
        );
    } else {
        body.push_str(&coverage_chart(&coverage));
        body.push_str(&coverage_table(&coverage));
    }

    body.push_str("<h2>Attitude mode</h2>");
    let latest_day = coverage
        .iter()
        .filter(|c| c.samples > 0)
        .map(|c| c.day)
        .max();
    match requested_day.or(latest_day) {
        None => body
            .push_str("<p class=\"note\">No telemetry to draw an attitude-mode timeline from.</p>"),
        Some(day) => {
            let day = day.utc_day_start().expect("a calendar day");
            let timeline = timeline_of(&state, day).await?;
            body.push_str(&day_picker(day, &coverage));
            body.push_str(&timeline_section(day, &timeline));
        }
    }
    Ok(Html(page("Overview", "overview", &body)))
}

fn coverage_chart(coverage: &[DailyCoverage]) -> String {
    let first = coverage.iter().map(|c| c.day).min().expect("non-empty");
    let x_of = |day: Instant| (day.seconds_since(first) / 86_400.0).round();
    let mut chart = LineChart::new(
        "Star-sensor samples per UTC day",
        "UTC day",
        "samples per day",
    );
    let mut days: Vec<Instant> = coverage.iter().map(|c| c.day).collect();
    days.sort();
    days.dedup();
    let every = days.len().div_ceil(10).max(1);
    chart.x_ticks = Some(
        days.iter()
            .step_by(every)
            .map(|&d| (x_of(d), date(d)))
            .collect(),
    );
    for (k, sensor) in Sensor::ALL.into_iter().enumerate() {
        let mut rows: Vec<&DailyCoverage> =
            coverage.iter().filter(|c| c.sensor == sensor).collect();
        rows.sort_by_key(|c| c.day);
        let color = PALETTE[k];
        chart.series.push(
            Series::new(
                format!("{sensor} samples"),
                rows.iter()
                    .map(|c| (x_of(c.day), c.samples as f64))
                    .collect(),
                SeriesStyle::LineMarkers,
            )
            .color(color),
        );
        chart.series.push(
            Series::new(
                format!("{sensor} valid"),
                rows.iter().map(|c| (x_of(c.day), c.valid as f64)).collect(),
                SeriesStyle::Dashed,
            )
            .color(color),
        );
    }
    if days.len() == 1 {
        chart.x_range = Some((-1.0, 1.0));
    }
    svg::line_chart(&chart)
}

fn coverage_table(coverage: &[DailyCoverage]) -> String {
    let mut days: Vec<Instant> = coverage.iter().map(|c| c.day).collect();
    days.sort();
    days.dedup();
    let rows: Vec<Vec<String>> = days
        .iter()
        .rev()
        .take(31)
        .map(|&day| {
            let mut row = vec![format!("<a href=\"/?day={0}\">{0}</a>", escape(&date(day)))];
            for sensor in Sensor::ALL {
                let c = coverage.iter().find(|c| c.day == day && c.sensor == sensor);
                row.push(c.map_or_else(
                    || "0".to_owned(),
                    |c| {
                        let pct = if c.samples > 0 {
                            100.0 * c.valid as f64 / c.samples as f64
                        } else {
                            0.0
                        };
                        format!("{} / {} ({}&nbsp;%)", c.samples, c.valid, num(pct, 1))
                    },
                ));
            }
            row
        })
        .collect();
    table(
        &[
            "UTC day",
            "ss1 samples / valid",
            "ss2 samples / valid",
            "ss3 samples / valid",
        ],
        &[false, true, true, true],
        &rows,
    )
}

fn day_picker(day: Instant, coverage: &[DailyCoverage]) -> String {
    let mut days: Vec<Instant> = coverage.iter().map(|c| c.day).collect();
    days.sort();
    days.dedup();
    let mut out = String::from(
        "<form class=\"inline\" method=\"get\" action=\"/\"><label>Day <select name=\"day\">",
    );
    if !days.contains(&day) {
        days.push(day);
        days.sort();
    }
    for d in days.iter().rev() {
        let selected = if *d == day { " selected" } else { "" };
        let _ = write!(
            out,
            "<option value=\"{0}\"{selected}>{0}</option>",
            escape(&date(*d))
        );
    }
    out.push_str("</select></label> <button type=\"submit\">Show</button></form>");
    out
}

/// Attitude mode per epoch: the pair the satellite's attitude comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    Ss23 = 0,
    Ss12 = 1,
    Ss13 = 2,
    None = 3,
}

fn mode_of(valid: [bool; 3]) -> Mode {
    match valid {
        [_, true, true] => Mode::Ss23,
        [true, true, false] => Mode::Ss12,
        [true, false, true] => Mode::Ss13,
        _ => Mode::None,
    }
}

const CATEGORY_VALID: usize = 4;
const CATEGORY_INVALID: usize = 5;

fn timeline_categories() -> Vec<(String, &'static str)> {
    vec![
        ("ss23 (reference)".into(), "#009e73"),
        ("ss12".into(), "#e69f00"),
        ("ss13".into(), "#cc79a7"),
        ("no valid pair".into(), "#000000"),
        ("sensor valid".into(), "#56b4e9"),
        ("sensor invalid".into(), "#d55e00"),
    ]
}

/// One day of telemetry binned per minute.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Timeline {
    /// Per bin: epochs in each [`Mode`].
    modes: Vec<[u32; 4]>,
    /// Per bin: epochs each sensor was valid in, and epochs.
    valid: Vec<[u32; 3]>,
    epochs: Vec<u32>,
}

const BIN_S: f64 = 60.0;

impl Timeline {
    fn new(day_seconds: f64) -> Self {
        let bins = (day_seconds / BIN_S).ceil() as usize;
        Self {
            modes: vec![[0; 4]; bins],
            valid: vec![[0; 3]; bins],
            epochs: vec![0; bins],
        }
    }

    /// Add samples ordered by `(t, sensor)`; an epoch's missing sensor counts as invalid.
    fn add(&mut self, day: Instant, samples: &[crate::domain::StarSample]) {
        let mut i = 0;
        while i < samples.len() {
            let t = samples[i].t;
            let mut valid = [false; 3];
            while i < samples.len() && samples[i].t == t {
                valid[samples[i].sensor.index()] |= samples[i].valid;
                i += 1;
            }
            let s = t.seconds_since(day);
            if s < 0.0 {
                continue;
            }
            let bin = (s / BIN_S) as usize;
            if bin >= self.epochs.len() {
                continue;
            }
            self.epochs[bin] += 1;
            self.modes[bin][mode_of(valid) as usize] += 1;
            for (count, v) in self.valid[bin].iter_mut().zip(valid) {
                *count += u32::from(v);
            }
        }
    }

    fn total_epochs(&self) -> u64 {
        self.epochs.iter().map(|&n| u64::from(n)).sum()
    }

    /// Per bin, the mode most epochs were in (`None` without epochs).
    fn mode_bins(&self) -> Vec<Option<usize>> {
        self.modes
            .iter()
            .zip(&self.epochs)
            .map(|(counts, &n)| {
                (n > 0).then(|| {
                    (0..4)
                        .max_by_key(|&k| (counts[k], std::cmp::Reverse(k)))
                        .expect("four modes")
                })
            })
            .collect()
    }

    /// Per bin, whether `sensor` was valid in at least half of the epochs.
    fn sensor_bins(&self, sensor: Sensor) -> Vec<Option<usize>> {
        self.valid
            .iter()
            .zip(&self.epochs)
            .map(|(counts, &n)| {
                (n > 0).then(|| {
                    if 2 * counts[sensor.index()] >= n {
                        CATEGORY_VALID
                    } else {
                        CATEGORY_INVALID
                    }
                })
            })
            .collect()
    }
}

/// The day's timeline, cached until the telemetry changes.
async fn timeline_of(state: &AppState, day: Instant) -> Result<Arc<Timeline>, StoreError> {
    let stamp = state.store.telemetry_stamp().await?;
    if let Some((d, s, t)) = lock(&state.dashboard.timeline).as_ref()
        && *d == day
        && *s == stamp
    {
        return Ok(Arc::clone(t));
    }
    let day_end = day.next_utc_day_start().expect("a calendar day");
    let mut timeline = Timeline::new(day_end.seconds_since(day));
    // An hour at a time, so a day of 4 Hz telemetry is never all in memory at once.
    let mut from = day;
    while from < day_end {
        let to = from.plus_seconds(3600.0).min(day_end);
        let samples = state
            .store
            .star_samples(from, Instant::from_tai_nanos(to.tai_nanos() - 1))
            .await?;
        if !samples.is_empty() {
            timeline = tokio::task::spawn_blocking(move || {
                timeline.add(day, &samples);
                timeline
            })
            .await
            .map_err(|e| StoreError::Other(format!("timeline task: {e}")))?;
        }
        from = to;
    }
    let timeline = Arc::new(timeline);
    *lock(&state.dashboard.timeline) = Some((day, stamp, Arc::clone(&timeline)));
    Ok(timeline)
}

fn timeline_section(day: Instant, timeline: &Timeline) -> String {
    let total = timeline.total_epochs();
    if total == 0 {
        return format!(
            "<p class=\"note\" id=\"no-timeline\">No star-sensor telemetry on {}.</p>",
            escape(&date(day))
        );
    }
    let bin_h = BIN_S / 3600.0;
    let hours = timeline.epochs.len() as f64 * bin_h;
    let mut rows = vec![BandRow {
        label: "attitude mode".into(),
        segments: svg::runs(&timeline.mode_bins(), 0.0, bin_h),
    }];
    for sensor in Sensor::ALL {
        rows.push(BandRow {
            label: format!("{sensor} valid"),
            segments: svg::runs(&timeline.sensor_bins(sensor), 0.0, bin_h),
        });
    }
    let chart = BandChart {
        title: format!(
            "Attitude mode on {} (per minute, majority of epochs)",
            date(day)
        ),
        x_label: "UTC hour".into(),
        x_range: (0.0, hours),
        x_ticks: (0..=24)
            .step_by(2)
            .map(|h| (f64::from(h), h.to_string()))
            .collect(),
        rows,
        categories: timeline_categories(),
        width: 1100.0,
    };
    let mut out = svg::band_chart(&chart);
    let mut counts = [0u64; 4];
    for bin in &timeline.modes {
        for (c, n) in counts.iter_mut().zip(bin) {
            *c += u64::from(*n);
        }
    }
    let names = ["ss23 (reference)", "ss12", "ss13", "no valid pair"];
    let rows: Vec<Vec<String>> = names
        .iter()
        .zip(counts)
        .map(|(name, n)| {
            vec![
                escape(name),
                n.to_string(),
                num(100.0 * n as f64 / total as f64, 2),
            ]
        })
        .collect();
    out.push_str(&table(
        &["mode", "epochs", "share (%)"],
        &[false, true, true],
        &rows,
    ));
    out
}

// ---------------------------------------------------------------- model page

/// The denoised LFE of a model's window, thinned for drawing.
#[derive(Debug, Clone, PartialEq)]
pub struct LfePlot {
    pub u_deg: Vec<f64>,
    pub values: Vec<YawRollPitch>,
    /// Rows of the full series.
    pub rows: usize,
    /// The model's residuals over the full recomputed series.
    pub residuals: PerAngle<ResidualStats>,
}

/// Recompute (or recall) the LFE over `model`'s window; `Err` says why there is none.
async fn lfe_of(
    state: &AppState,
    model: &ModelVersion,
) -> Result<Result<Arc<LfePlot>, String>, StoreError> {
    if let Some(hit) = lock(&state.dashboard.lfe).get(&model.id) {
        return Ok(Ok(Arc::clone(hit)));
    }
    let Some(installation) = state.store.installation(&model.installation_id).await? else {
        return Ok(Err(format!(
            "installation version {} is not stored",
            model.installation_id
        )));
    };
    let star = state
        .store
        .star_samples(model.window_start, model.window_end)
        .await?;
    if star.is_empty() {
        return Ok(Err(
            "the star-sensor telemetry of this window is no longer stored".into(),
        ));
    }
    let orbit = state
        .store
        .orbit_samples(
            model.window_start.plus_seconds(-ORBIT_MARGIN_S),
            model.window_end.plus_seconds(ORBIT_MARGIN_S),
        )
        .await?;
    let params = crate::report::params_from(&state.config);
    let installations = installation.installations();
    let (pair, spatial) = (model.pair, model.model.clone());
    let computed = tokio::task::spawn_blocking(move || -> Result<LfePlot, String> {
        let telemetry = AlignedTelemetry::from_samples(&star);
        drop(star);
        let track = OrbitTrack::new(&orbit, params.orbit_max_gap_s).map_err(|e| e.to_string())?;
        let series = extract_lfe(&telemetry, &installations, &track, &params.lfe)
            .map_err(|e| e.to_string())?;
        let smoothed = series
            .smoothed
            .get(pair)
            .ok_or_else(|| format!("{pair} has no model"))?;
        if smoothed.is_empty() {
            return Err("no epoch of the window has all three sensors valid".into());
        }
        let residuals = spatial
            .residuals(&series.arg_lat_deg, smoothed)
            .map_err(|e| e.to_string())?;
        let stride = smoothed.len().div_ceil(LFE_PLOT_POINTS).max(1);
        Ok(LfePlot {
            u_deg: series.arg_lat_deg.iter().step_by(stride).copied().collect(),
            values: smoothed.iter().step_by(stride).copied().collect(),
            rows: smoothed.len(),
            residuals,
        })
    })
    .await
    .map_err(|e| StoreError::Other(format!("LFE task: {e}")))?;
    Ok(match computed {
        Ok(plot) => {
            let plot = Arc::new(plot);
            let mut cache = lock(&state.dashboard.lfe);
            if cache.len() >= LFE_CACHE_ENTRIES
                && let Some(evict) = cache.keys().next().cloned()
            {
                cache.remove(&evict);
            }
            cache.insert(model.id.clone(), Arc::clone(&plot));
            Ok(plot)
        }
        Err(reason) => Err(format!("the LFE could not be recomputed: {reason}")),
    })
}

fn angle_of(v: &YawRollPitch, angle: usize) -> f64 {
    v.to_array()[angle]
}

const ANGLES: [&str; 3] = ["yaw", "roll", "pitch"];

fn u_ticks() -> Vec<(f64, String)> {
    (0..=360)
        .step_by(30)
        .map(|u| (f64::from(u), u.to_string()))
        .collect()
}

async fn model_page(State(state): State<AppState>, Path(id): Path<String>) -> PageResult {
    let Some(model) = state.store.model(&id).await? else {
        return Err(PageError(
            StatusCode::NOT_FOUND,
            format!("no model version {id:?}"),
        ));
    };
    let lfe = lfe_of(&state, &model).await?;
    let title = format!("Model version {} ({})", model.id, model.pair);
    let mut body = format!("<h1>{}</h1>", escape(&title));
    body.push_str(&table(
        &[
            "id",
            "pair",
            "epoch (UTC)",
            "window",
            "family",
            "K × J",
            "installation",
            "created (UTC)",
        ],
        &[false; 8],
        &[vec![
            escape(&model.id),
            escape(model.pair.as_str()),
            escape(&short_time(model.epoch)),
            window_cell(model.window_start, model.window_end),
            escape(model.model.kind()),
            format!("{} × {}", model.segments, model.harmonics),
            escape(&model.installation_id),
            escape(&short_time(model.created_at)),
        ]],
    ));
    body.push_str("<h2>Residuals over the calibration data (″)</h2>");
    let mut rows = Vec::new();
    for (label, stats) in [
        (model.model.kind(), &model.residual_arcsec),
        ("piecewise_fourier (K × J)", &model.fourier_residual_arcsec),
    ] {
        for (angle, s) in ANGLES.iter().zip(stats.to_array()) {
            rows.push(vec![
                escape(label),
                escape(angle),
                num(s.mean, 4),
                num(s.rms, 4),
                num(s.max, 4),
                num(s.min, 4),
            ]);
        }
    }
    body.push_str(&table(
        &["model", "angle", "mean", "RMS", "max", "min"],
        &[false, false, true, true, true, true],
        &rows,
    ));
    match &lfe {
        Ok(plot) => {
            let _ = write!(
                body,
                "<p id=\"lfe-recomputed\">Denoised LFE recomputed from the stored telemetry: {} epochs \
                 (every {}th drawn); model residual RMS over them yaw / roll / pitch {} ″.</p>",
                plot.rows,
                plot.rows.div_ceil(plot.u_deg.len().max(1)),
                rms_cell(&plot.residuals)
            );
        }
        Err(reason) => {
            let _ = write!(
                body,
                "<p class=\"note\" id=\"lfe-missing\">{}; only the model is drawn.</p>",
                escape(reason)
            );
        }
    }
    body.push_str("<h2>LFE against the argument of latitude (Fig. 5)</h2>");
    let grid: Vec<f64> = (0..=720).map(|k| f64::from(k) * 0.5).collect();
    for (a, angle) in ANGLES.iter().enumerate() {
        let mut chart = LineChart::new(
            format!("{} {angle}: LFE, model and residual", model.pair),
            "argument of latitude u (deg)",
            format!("{angle} (arcsec)"),
        );
        chart.x_range = Some((0.0, 360.0));
        chart.x_ticks = Some(u_ticks());
        if let Ok(plot) = &lfe {
            chart.series.push(
                Series::new(
                    "denoised LFE",
                    plot.u_deg
                        .iter()
                        .zip(&plot.values)
                        .map(|(&u, v)| (u, angle_of(v, a)))
                        .collect(),
                    SeriesStyle::Points,
                )
                .color(PALETTE[5]),
            );
        }
        chart.series.push(
            Series::new(
                "K × J Fourier",
                grid.iter()
                    .map(|&u| (u, angle_of(&model.fourier.eval(u), a)))
                    .collect(),
                SeriesStyle::Dashed,
            )
            .color(PALETTE[7]),
        );
        chart.series.push(
            Series::new(
                format!("model ({})", model.model.kind()),
                grid.iter()
                    .map(|&u| (u, angle_of(&model.model.eval(u), a)))
                    .collect(),
                SeriesStyle::Line,
            )
            .color(PALETTE[4]),
        );
        if let Ok(plot) = &lfe {
            chart.series.push(
                Series::new(
                    "residual",
                    plot.u_deg
                        .iter()
                        .zip(&plot.values)
                        .map(|(&u, v)| (u, angle_of(v, a) - angle_of(&model.model.eval(u), a)))
                        .collect(),
                    SeriesStyle::Points,
                )
                .color(PALETTE[2]),
            );
        }
        body.push_str(&svg::line_chart(&chart));
    }
    Ok(Html(page(&title, "", &body)))
}

// ---------------------------------------------------------------- evolution

#[derive(Debug, Deserialize)]
struct PairQuery {
    pair: Option<String>,
}

async fn evolution(State(state): State<AppState>, Query(query): Query<PairQuery>) -> PageResult {
    let name = query.pair.as_deref().unwrap_or("ss12");
    let pair = name
        .parse::<Pair>()
        .ok()
        .filter(|p| !p.is_reference())
        .ok_or_else(|| {
            PageError(
                StatusCode::BAD_REQUEST,
                format!("pair must be ss12 or ss13, got {name:?}"),
            )
        })?;
    let mut models = state.store.models(Some(pair)).await?;
    models.sort_by_key(|m| (m.epoch, m.created_at));
    let mut body = format!(
        "<h1>Evolution of the {} LFE (Fig. 3)</h1><p>",
        escape(pair.as_str())
    );
    for p in Pair::NON_REFERENCE {
        if p == pair {
            let _ = write!(body, "<strong>{p}</strong> ");
        } else {
            let _ = write!(body, "<a href=\"/evolution?pair={p}\">{p}</a> ");
        }
    }
    body.push_str("</p>");
    if models.is_empty() {
        let _ = write!(
            body,
            "<p class=\"note\" id=\"no-models\">No model versions of {} yet.</p>",
            escape(pair.as_str())
        );
        return Ok(Html(page("Evolution", "evolution", &body)));
    }
    let step = 360.0 / EVOLUTION_COLUMNS as f64;
    let evaluated: Vec<Vec<YawRollPitch>> = models
        .iter()
        .map(|m| {
            (0..EVOLUTION_COLUMNS)
                .map(|c| m.model.eval((c as f64 + 0.5) * step))
                .collect()
        })
        .collect();
    let labels: Vec<String> = models
        .iter()
        .map(|m| format!("{} #{}", short_time(m.epoch), m.id))
        .collect();
    let _ = write!(
        body,
        "<p>{} versions, oldest at the top; each evaluated every {step}° of u.</p>",
        models.len()
    );
    for (a, angle) in ANGLES.iter().enumerate() {
        body.push_str(&svg::heat_map(&HeatMap {
            title: format!("{pair} {angle} LFE over u and version epoch"),
            x_label: "argument of latitude u (deg)".into(),
            x_range: (0.0, 360.0),
            row_labels: labels.clone(),
            values: evaluated
                .iter()
                .map(|row| row.iter().map(|v| angle_of(v, a)).collect())
                .collect(),
            unit: "arcsec".into(),
            width: 1100.0,
        }));
    }
    let rows: Vec<Vec<String>> = models
        .iter()
        .rev()
        .map(|m| {
            vec![
                model_link(&m.id),
                escape(&short_time(m.epoch)),
                window_cell(m.window_start, m.window_end),
                rms_cell(&m.residual_arcsec),
            ]
        })
        .collect();
    body.push_str("<h2>Versions</h2>");
    body.push_str(&table(
        &[
            "model",
            "epoch (UTC)",
            "window",
            "residual RMS yaw / roll / pitch (″)",
        ],
        &[false, false, false, true],
        &rows,
    ));
    Ok(Html(page("Evolution", "evolution", &body)))
}

// ---------------------------------------------------------------- accuracy

async fn accuracy(State(state): State<AppState>) -> PageResult {
    let records = state.accuracy_records();
    let mut body = String::from("<h1>Geolocation accuracy (Tables 6–7, Fig. 7)</h1>");
    if records.is_empty() {
        body.push_str(
            "<p class=\"note\" id=\"no-accuracy\">No accuracy results yet: POST check points to \
             /v1/accuracy and they appear here (the most recent 50 are kept in memory).</p>",
        );
        return Ok(Html(page("Accuracy", "accuracy", &body)));
    }
    body.push_str("<h2>Latest result per pair (pixels)</h2>");
    let latest: Vec<&AccuracyRecord> = Pair::ALL
        .iter()
        .filter_map(|&p| records.iter().find(|r| r.pair == p))
        .collect();
    let mut groups = Vec::new();
    let (mut initial, mut compensated) = (Vec::new(), Vec::new());
    for r in &latest {
        for (metric, i, c) in [
            ("m_x", r.initial.m_x, r.compensated.m_x),
            ("m_y", r.initial.m_y, r.compensated.m_y),
            ("m_xy", r.initial.m_xy, r.compensated.m_xy),
        ] {
            groups.push(format!("{} {metric}", r.pair));
            initial.push(i);
            compensated.push(c);
        }
    }
    body.push_str(&svg::bar_chart(&BarChart {
        title: "RMS error of check points, initial vs compensated".into(),
        y_label: "pixels".into(),
        groups,
        series: vec![
            ("initial".into(), initial),
            ("compensated".into(), compensated),
        ],
        width: 1100.0,
        height: 340.0,
    }));
    let stats_cells = |s: &AccuracyStatsDto| vec![num(s.m_x, 3), num(s.m_y, 3), num(s.m_xy, 3)];
    let rows: Vec<Vec<String>> = latest
        .iter()
        .map(|r| {
            let mut row = vec![escape(r.pair.as_str()), r.initial.n.to_string()];
            row.extend(stats_cells(&r.initial));
            row.extend(stats_cells(&r.compensated));
            let gain = if r.initial.m_xy > 0.0 {
                100.0 * (1.0 - r.compensated.m_xy / r.initial.m_xy)
            } else {
                f64::NAN
            };
            row.push(num(gain, 1));
            row
        })
        .collect();
    body.push_str(&table(
        &[
            "pair",
            "points",
            "initial m_x",
            "initial m_y",
            "initial m_xy",
            "compensated m_x",
            "compensated m_y",
            "compensated m_xy",
            "m_xy reduction (%)",
        ],
        &[false, true, true, true, true, true, true, true, true],
        &rows,
    ));
    body.push_str("<h2>Recent results</h2>");
    let rows: Vec<Vec<String>> = records
        .iter()
        .map(|r| {
            let mut row = vec![
                escape(&short_time(r.at)),
                escape(r.pair.as_str()),
                num(r.gsd_m, 2),
                r.initial.n.to_string(),
                format!("{} / {}", num(r.initial.d_x, 3), num(r.initial.d_y, 3)),
            ];
            row.extend(stats_cells(&r.initial));
            row.push(format!(
                "{} / {}",
                num(r.compensated.d_x, 3),
                num(r.compensated.d_y, 3)
            ));
            row.extend(stats_cells(&r.compensated));
            row
        })
        .collect();
    body.push_str(&table(
        &[
            "computed (UTC)",
            "pair",
            "GSD (m)",
            "points",
            "initial d_x / d_y",
            "m_x",
            "m_y",
            "m_xy",
            "compensated d_x / d_y",
            "m_x",
            "m_y",
            "m_xy",
        ],
        &[
            false, false, true, true, true, true, true, true, true, true, true, true,
        ],
        &rows,
    ));
    Ok(Html(page("Accuracy", "accuracy", &body)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::StarSample;
    use nalgebra::UnitQuaternion;

    #[test]
    fn the_mode_is_ss23_when_ss2_and_ss3_are_valid() {
        assert_eq!(mode_of([true, true, true]), Mode::Ss23);
        assert_eq!(mode_of([false, true, true]), Mode::Ss23);
        assert_eq!(mode_of([true, true, false]), Mode::Ss12);
        assert_eq!(mode_of([true, false, true]), Mode::Ss13);
        assert_eq!(mode_of([true, false, false]), Mode::None);
        assert_eq!(mode_of([false, false, false]), Mode::None);
    }

    #[test]
    fn a_timeline_bins_epochs_per_minute() {
        let day: Instant = "2022-01-01T00:00:00Z".parse().unwrap();
        let sample = |s: f64, sensor: Sensor, valid: bool| StarSample {
            sensor,
            t: day.plus_seconds(s),
            q_j2000_from_sensor: UnitQuaternion::identity(),
            valid,
        };
        let mut samples = Vec::new();
        for k in 0..240 {
            let s = f64::from(k) * 0.25; // minute 0: all valid
            samples.extend(Sensor::ALL.map(|x| sample(s, x, true)));
        }
        for k in 0..240 {
            let s = 120.0 + f64::from(k) * 0.25; // minute 2: ss3 blinded, ss3 missing
            samples.push(sample(s, Sensor::Ss1, true));
            samples.push(sample(s, Sensor::Ss2, true));
        }
        let mut timeline = Timeline::new(86_400.0);
        timeline.add(day, &samples);
        assert_eq!(timeline.epochs.len(), 1440);
        assert_eq!(timeline.total_epochs(), 480);
        let modes = timeline.mode_bins();
        assert_eq!(modes[0], Some(Mode::Ss23 as usize));
        assert_eq!(modes[1], None);
        assert_eq!(modes[2], Some(Mode::Ss12 as usize));
        let ss3 = timeline.sensor_bins(Sensor::Ss3);
        assert_eq!(
            (ss3[0], ss3[2]),
            (Some(CATEGORY_VALID), Some(CATEGORY_INVALID))
        );
        let html = timeline_section(day, &timeline);
        assert!(html.contains("data-chart=\"band\""));
        assert!(html.contains("<title>ss12</title></rect>"));
        assert!(
            timeline_section(day, &Timeline::new(86_400.0)).contains("No star-sensor telemetry")
        );
    }
}
