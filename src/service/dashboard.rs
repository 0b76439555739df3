//! What the dashboard pages show, read and computed apart from any HTML: store reads,
//! the day's attitude-mode timeline, the recomputed LFE of a model version and the
//! evolution grid, as plain structs. The two costly computations are cached in
//! [`Caches`], which the dashboard keeps beside its [`App`].

use std::collections::HashMap;
use std::sync::{Arc, Mutex, MutexGuard};

use crate::app::App;
use crate::domain::lfe::extract_lfe;
use crate::domain::model::{PerAngle, ResidualStats};
use crate::domain::orbit::OrbitTrack;
use crate::domain::telemetry::AlignedTelemetry;
use crate::domain::{Instant, Pair, Sensor, StarSample, YawRollPitch};
use crate::service::calibration::load_window;
use crate::service::compensation::Window;
use crate::storage::{
    DailyCoverage, InstallationId, InstallationVersion, Job, ModelId, ModelVersion, StoreError,
};

/// Model versions whose recomputed LFE is kept in memory.
const LFE_CACHE_ENTRIES: usize = 16;
/// Points of the denoised LFE kept per angle for drawing.
const LFE_PLOT_POINTS: usize = 2000;
/// Jobs listed on the overview.
const JOBS_LISTED: u32 = 20;
/// Columns of the evolution grid (u step 360 / N degrees).
pub const EVOLUTION_COLUMNS: usize = 120;
/// Width of a timeline bin.
pub const TIMELINE_BIN_S: f64 = 60.0;

/// A mutex's guard, even if a panicking holder poisoned it (the data stays usable).
pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// The recomputed LFE plots per model id and the last timeline computed.
#[derive(Debug, Default)]
pub struct Caches {
    lfe: Mutex<HashMap<ModelId, Arc<LfePlot>>>,
    timeline: Mutex<Option<CachedTimeline>>,
}

/// A timeline, its day, and the telemetry stamp it was computed at.
#[derive(Debug)]
struct CachedTimeline {
    day: Instant,
    telemetry_stamp: String,
    timeline: Arc<Timeline>,
}

// ---------------------------------------------------------------- overview

/// What the overview lists: every model and installation version (newest first), the
/// recent jobs and the telemetry coverage per day and sensor.
#[derive(Debug, Clone)]
pub struct Overview {
    pub models: Vec<ModelVersion>,
    pub installations: Vec<InstallationVersion>,
    pub jobs: Vec<Job>,
    pub coverage: Coverage,
}

pub async fn overview(app: &App) -> Result<Overview, StoreError> {
    Ok(Overview {
        models: app.store().models(None).await?,
        installations: app.store().installations().await?,
        jobs: app.store().jobs(JOBS_LISTED).await?,
        coverage: coverage(app).await?,
    })
}

impl Overview {
    /// The newest version of each non-reference pair that has one.
    pub fn latest_models(&self) -> Vec<&ModelVersion> {
        Pair::NON_REFERENCE
            .iter()
            .filter_map(|&pair| self.models.iter().find(|m| m.pair == pair))
            .collect()
    }
}

/// Stored star-sensor samples per UTC day and sensor.
#[derive(Debug, Clone, Default)]
pub struct Coverage {
    pub rows: Vec<DailyCoverage>,
    /// The days of `rows`, ascending, each once.
    pub days: Vec<Instant>,
}

/// Every day's coverage from 2000 to a year ahead (the store answers from its per-day
/// table).
pub async fn coverage(app: &App) -> Result<Coverage, StoreError> {
    let far_past = Instant::from_utc(2000, 1, 1, 0, 0, 0, 0).expect("a valid date");
    let ahead = crate::storage::now()
        .plus_seconds(366.0 * 86_400.0)
        .utc_day_start()
        .expect("a calendar day");
    let rows = app.store().coverage(far_past, ahead).await?;
    let mut days: Vec<Instant> = rows.iter().map(|c| c.day).collect();
    days.sort();
    days.dedup();
    Ok(Coverage { rows, days })
}

impl Coverage {
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// The last day with samples, the timeline's default.
    pub fn latest_day(&self) -> Option<Instant> {
        self.rows
            .iter()
            .filter(|c| c.samples > 0)
            .map(|c| c.day)
            .max()
    }

    /// `sensor`'s rows, by day.
    pub fn of_sensor(&self, sensor: Sensor) -> Vec<&DailyCoverage> {
        let mut rows: Vec<&DailyCoverage> =
            self.rows.iter().filter(|c| c.sensor == sensor).collect();
        rows.sort_by_key(|c| c.day);
        rows
    }

    pub fn get(&self, day: Instant, sensor: Sensor) -> Option<&DailyCoverage> {
        self.rows
            .iter()
            .find(|c| c.day == day && c.sensor == sensor)
    }
}

// ---------------------------------------------------------------- timeline

/// Attitude mode per epoch: the pair the satellite's attitude comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Ss23 = 0,
    Ss12 = 1,
    Ss13 = 2,
    None = 3,
}

impl Mode {
    pub const ALL: [Mode; 4] = [Mode::Ss23, Mode::Ss12, Mode::Ss13, Mode::None];

    pub fn name(self) -> &'static str {
        match self {
            Mode::Ss23 => "ss23 (reference)",
            Mode::Ss12 => "ss12",
            Mode::Ss13 => "ss13",
            Mode::None => "no valid pair",
        }
    }
}

/// The mode of an epoch whose sensors ss1, ss2, ss3 are `valid`.
pub fn mode_of(valid: [bool; 3]) -> Mode {
    match valid {
        [_, true, true] => Mode::Ss23,
        [true, true, false] => Mode::Ss12,
        [true, false, true] => Mode::Ss13,
        _ => Mode::None,
    }
}

/// One day of telemetry binned per [`TIMELINE_BIN_S`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Timeline {
    /// Per bin: epochs in each [`Mode`].
    modes: Vec<[u32; 4]>,
    /// Per bin: epochs each sensor was valid in, and epochs.
    valid: Vec<[u32; 3]>,
    epochs: Vec<u32>,
}

impl Timeline {
    pub fn new(day_seconds: f64) -> Self {
        let bins = (day_seconds / TIMELINE_BIN_S).ceil() as usize;
        Self {
            modes: vec![[0; 4]; bins],
            valid: vec![[0; 3]; bins],
            epochs: vec![0; bins],
        }
    }

    /// Add samples ordered by `(t, sensor)`; an epoch's missing sensor counts as invalid.
    pub fn add(&mut self, day: Instant, samples: &[StarSample]) {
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
            let bin = (s / TIMELINE_BIN_S) as usize;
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

    pub fn bin_count(&self) -> usize {
        self.epochs.len()
    }

    pub fn total_epochs(&self) -> u64 {
        self.epochs.iter().map(|&n| u64::from(n)).sum()
    }

    /// Epochs in each mode over the day, in [`Mode::ALL`] order.
    pub fn mode_totals(&self) -> [u64; 4] {
        let mut totals = [0u64; 4];
        for bin in &self.modes {
            for (total, n) in totals.iter_mut().zip(bin) {
                *total += u64::from(*n);
            }
        }
        totals
    }

    /// Per bin, the mode most epochs were in (`None` without epochs).
    pub fn mode_bins(&self) -> Vec<Option<Mode>> {
        self.modes
            .iter()
            .zip(&self.epochs)
            .map(|(counts, &n)| {
                (n > 0).then(|| {
                    Mode::ALL
                        .into_iter()
                        .max_by_key(|&m| (counts[m as usize], std::cmp::Reverse(m as usize)))
                        .expect("four modes")
                })
            })
            .collect()
    }

    /// Per bin, whether `sensor` was valid in at least half of the epochs (`None` without
    /// epochs).
    pub fn sensor_bins(&self, sensor: Sensor) -> Vec<Option<bool>> {
        self.valid
            .iter()
            .zip(&self.epochs)
            .map(|(counts, &n)| (n > 0).then(|| 2 * counts[sensor.index()] >= n))
            .collect()
    }
}

/// The timeline of the UTC day starting at `day`, cached until the telemetry changes.
pub async fn timeline(
    app: &App,
    caches: &Caches,
    day: Instant,
) -> Result<Arc<Timeline>, StoreError> {
    let stamp = app.store().telemetry_stamp().await?;
    if let Some(cached) = lock(&caches.timeline).as_ref()
        && cached.day == day
        && cached.telemetry_stamp == stamp
    {
        return Ok(Arc::clone(&cached.timeline));
    }
    let day_end = day.next_utc_day_start().expect("a calendar day");
    let mut timeline = Timeline::new(day_end.seconds_since(day));
    // An hour at a time, so a day of 4 Hz telemetry is never all in memory at once.
    let mut from = day;
    while from < day_end {
        let to = from.plus_seconds(3600.0).min(day_end);
        let samples = app
            .store()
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
    *lock(&caches.timeline) = Some(CachedTimeline {
        day,
        telemetry_stamp: stamp,
        timeline: Arc::clone(&timeline),
    });
    Ok(timeline)
}

// ---------------------------------------------------------------- model versions

pub async fn model_versions(app: &App, pair: Pair) -> Result<Vec<ModelVersion>, StoreError> {
    let mut models = app.store().models(Some(pair)).await?;
    models.sort_by_key(|m| (m.epoch, m.created_at));
    Ok(models)
}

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

impl LfePlot {
    /// Every how many epochs one is drawn.
    pub fn stride(&self) -> usize {
        self.rows.div_ceil(self.u_deg.len().max(1))
    }
}

/// Why a model version's LFE cannot be recomputed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LfeUnavailable {
    #[error("installation version {0} is not stored")]
    InstallationGone(InstallationId),
    #[error("the star-sensor telemetry of this window is no longer stored")]
    TelemetryGone,
    #[error("the LFE could not be recomputed: {0}")]
    NotRecomputable(String),
}

/// Recompute (or recall) the denoised LFE over `model`'s window, as the recalibration
/// job extracted it.
pub async fn recomputed_lfe(
    app: &App,
    caches: &Caches,
    model: &ModelVersion,
) -> Result<Result<Arc<LfePlot>, LfeUnavailable>, StoreError> {
    if let Some(hit) = lock(&caches.lfe).get(&model.id) {
        return Ok(Ok(Arc::clone(hit)));
    }
    let Some(installation) = app.store().installation(model.installation_id).await? else {
        return Ok(Err(LfeUnavailable::InstallationGone(model.installation_id)));
    };
    let Window { star, orbit, .. } = load_window(app, model.window_start, model.window_end).await?;
    if star.is_empty() {
        return Ok(Err(LfeUnavailable::TelemetryGone));
    }
    let params = app.settings().calibration.clone();
    let installations = installation.installations();
    let (pair, spatial) = (model.pair, model.model.clone());
    let computed = tokio::task::spawn_blocking(move || -> Result<LfePlot, String> {
        let telemetry = AlignedTelemetry::from_samples(&star);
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
    let plot = match computed {
        Ok(plot) => Arc::new(plot),
        Err(reason) => return Ok(Err(LfeUnavailable::NotRecomputable(reason))),
    };
    let mut cache = lock(&caches.lfe);
    if cache.len() >= LFE_CACHE_ENTRIES
        && let Some(&evict) = cache.keys().next()
    {
        cache.remove(&evict);
    }
    cache.insert(model.id, Arc::clone(&plot));
    Ok(Ok(plot))
}

/// A model version's curves over u ∈ [0, 360] in steps of 0.5°.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelCurves {
    pub u_deg: Vec<f64>,
    /// The K × J piecewise Fourier fit.
    pub fourier: Vec<YawRollPitch>,
    /// The stored model (its family's fit).
    pub model: Vec<YawRollPitch>,
}

pub fn model_curves(model: &ModelVersion) -> ModelCurves {
    let u_deg: Vec<f64> = (0..=720).map(|k| f64::from(k) * 0.5).collect();
    ModelCurves {
        fourier: u_deg.iter().map(|&u| model.fourier.eval(u)).collect(),
        model: u_deg.iter().map(|&u| model.model.eval(u)).collect(),
        u_deg,
    }
}

/// The model's residual at each drawn point of `plot`: LFE − model, per angle.
pub fn plot_residuals(model: &ModelVersion, plot: &LfePlot) -> Vec<YawRollPitch> {
    plot.u_deg
        .iter()
        .zip(&plot.values)
        .map(|(&u, v)| {
            let m = model.model.eval(u).to_array();
            let v = v.to_array();
            YawRollPitch::from_array([v[0] - m[0], v[1] - m[1], v[2] - m[2]])
        })
        .collect()
}

// ---------------------------------------------------------------- evolution

/// Every stored version of a pair evaluated over u (the paper's Fig. 3).
#[derive(Debug, Clone)]
pub struct Evolution {
    /// Oldest first.
    pub models: Vec<ModelVersion>,
    /// `values[version][column]`: the model at the centre of each u column.
    pub values: Vec<Vec<YawRollPitch>>,
    /// Width of a column, degrees of u.
    pub step_deg: f64,
}

pub async fn evolution(app: &App, pair: Pair) -> Result<Evolution, StoreError> {
    let models = model_versions(app, pair).await?;
    let step_deg = 360.0 / EVOLUTION_COLUMNS as f64;
    let values = models
        .iter()
        .map(|m| {
            (0..EVOLUTION_COLUMNS)
                .map(|c| m.model.eval((c as f64 + 0.5) * step_deg))
                .collect()
        })
        .collect();
    Ok(Evolution {
        models,
        values,
        step_deg,
    })
}
