//! Compensation (eq 14) of items that may leave out their quaternions or orbit position:
//! what an item leaves out is found in storage. Quaternions are SLERP-interpolated between
//! the stored valid samples that bracket `t` (within `max_telemetry_gap_s`), u comes from
//! the stored orbit (Hermite), and a missing `pass` is the orbit's. A batch loads the
//! telemetry it needs once per cluster of nearby times.

use std::ops::RangeInclusive;
use std::sync::Arc;

use nalgebra::UnitQuaternion;

use crate::app::{App, CompensationSettings};
use crate::catalog::{Compensated, CompensationError, Selection, SelectionError, VersionView};
use crate::domain::orbit::{
    OrbitTrack, Pass, arg_lat_deg_from_latitude, pass_of_arg_lat, wrap_deg,
};
use crate::domain::smoothing::interpolated_at;
use crate::domain::{Instant, OrbitSample, Pair, PerSensor, StarSample};
use crate::storage::StoreError;

/// Where an item's orbit position comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Position {
    ArgLat(f64),
    Latitude { lat_deg: f64, pass: Option<Pass> },
    FromOrbit,
}

/// One item to compensate, validated at the boundary.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Item {
    pub pair: Pair,
    pub t: Instant,
    pub position: Position,
    /// `q_j2000_from_sensor` of the pair's two sensors, in `pair.sensors()` order; from
    /// the stored telemetry when absent.
    pub quaternions: Option<(UnitQuaternion<f64>, UnitQuaternion<f64>)>,
}

impl Item {
    /// An item whose quaternions and position all come from storage.
    pub fn from_storage(pair: Pair, t: Instant) -> Self {
        Self {
            pair,
            t,
            position: Position::FromOrbit,
            quaternions: None,
        }
    }
}

/// Why one item could not be compensated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ItemFailure {
    /// No model or installation version yet: nothing the item could change.
    #[error("{0}")]
    NoModel(String),
    /// Its argument of latitude: from its latitude, or from the stored orbit around `t`.
    #[error("{0}")]
    Position(String),
    /// Its sensors' quaternions: not in the stored telemetry around `t`.
    #[error("{0}")]
    Telemetry(String),
    /// The version chosen for it cannot serve it.
    #[error("{0}")]
    Version(String),
}

/// Why a request's items could not be compensated.
#[derive(Debug, thiserror::Error)]
pub enum BatchError {
    #[error(transparent)]
    Store(#[from] StoreError),
    /// No model or installation version yet, whatever the items.
    #[error("{0}")]
    NoModel(String),
    /// Each failing item by its index in the request, in order.
    #[error("{} items cannot be compensated", .0.len())]
    Items(Vec<(usize, ItemFailure)>),
}

impl BatchError {
    /// The error of a request of one item that failed.
    pub fn of_one(failure: ItemFailure) -> Self {
        match failure {
            ItemFailure::NoModel(message) => Self::NoModel(message),
            other => Self::Items(vec![(0, other)]),
        }
    }
}

/// What a run of items could not do, by item index.
#[derive(Debug)]
pub struct Failures<F> {
    no_model: Option<String>,
    items: Vec<(usize, F)>,
}

impl<F> Default for Failures<F> {
    fn default() -> Self {
        Self {
            no_model: None,
            items: Vec::new(),
        }
    }
}

impl<F> Failures<F> {
    /// A missing model is one failure of the whole request, kept apart from the items'.
    pub fn record_no_model(&mut self, message: String) {
        self.no_model.get_or_insert(message);
    }

    pub fn record(&mut self, index: usize, failure: F) {
        self.items.push((index, failure));
    }

    pub fn merge(&mut self, other: Self) {
        if self.no_model.is_none() {
            self.no_model = other.no_model;
        }
        self.items.extend(other.items);
    }

    pub fn is_empty(&self) -> bool {
        self.no_model.is_none() && self.items.is_empty()
    }

    /// `Err` with the missing model, else with the items' failures; `Ok` when none failed.
    pub fn into_result(self) -> Result<(), Refusal<F>> {
        match self.no_model {
            Some(message) => Err(Refusal::NoModel(message)),
            None if self.items.is_empty() => Ok(()),
            None => Err(Refusal::Items(self.items)),
        }
    }
}

impl Failures<ItemFailure> {
    pub fn record_item(&mut self, index: usize, failure: ItemFailure) {
        match failure {
            ItemFailure::NoModel(message) => self.record_no_model(message),
            other => self.record(index, other),
        }
    }
}

/// A request refused as a whole: no model yet, or these items.
#[derive(Debug)]
pub enum Refusal<F> {
    NoModel(String),
    Items(Vec<(usize, F)>),
}

impl From<Refusal<ItemFailure>> for BatchError {
    fn from(refusal: Refusal<ItemFailure>) -> Self {
        match refusal {
            Refusal::NoModel(message) => Self::NoModel(message),
            Refusal::Items(items) => Self::Items(items),
        }
    }
}

/// The stored telemetry and orbit around a batch's times.
#[derive(Debug, Default)]
pub struct Context {
    /// Valid samples per sensor, sorted by time.
    pub star: PerSensor<Vec<(Instant, UnitQuaternion<f64>)>>,
    pub orbit: Vec<OrbitSample>,
}

/// Stored telemetry already read for a span (a recalibration's window): a read overlapping
/// the span takes the rows inside it from here instead of the store, the same rows the store
/// would give.
#[derive(Debug, Clone)]
pub struct Window {
    /// What the star samples were read for, both ends included.
    pub star_span: RangeInclusive<Instant>,
    /// Star samples with `t` in `star_span`, ordered by `(t, sensor)`.
    pub star: Vec<StarSample>,
    pub orbit_span: RangeInclusive<Instant>,
    /// Orbit samples with `t` in `orbit_span`, ordered by `t`.
    pub orbit: Vec<OrbitSample>,
}

/// Hand `sink` the rows of `[from, to]` in time order, as `read` (a store's inclusive read)
/// would give them: the part `held` spans from memory, only what lies outside from `read`.
async fn for_rows_between<T, Read>(
    held: Option<(&RangeInclusive<Instant>, &[T])>,
    t_of: impl Fn(&T) -> Instant,
    (from, to): (Instant, Instant),
    read: impl Fn(Instant, Instant) -> Read,
    mut sink: impl FnMut(&T),
) -> Result<(), StoreError>
where
    Read: Future<Output = Result<Vec<T>, StoreError>>,
{
    let Some((span, rows)) = held.filter(|(span, _)| from <= *span.end() && to >= *span.start())
    else {
        read(from, to).await?.iter().for_each(sink);
        return Ok(());
    };
    let (first, last) = (*span.start(), *span.end());
    if from < first {
        let before = read(from, first).await?;
        before
            .iter()
            .filter(|r| t_of(r) < first)
            .for_each(&mut sink);
    }
    let lo = rows.partition_point(|r| t_of(r) < from.max(first));
    let hi = rows.partition_point(|r| t_of(r) <= to.min(last));
    rows[lo..hi.max(lo)].iter().for_each(&mut sink);
    if to > last {
        let after = read(last, to).await?;
        after.iter().filter(|r| t_of(r) > last).for_each(&mut sink);
    }
    Ok(())
}

/// Gap between item times that starts a new storage query.
const CLUSTER_GAP_S: f64 = 600.0;

/// The stored star samples within `star_margin_s` of each item that needs them, and the
/// orbit around each item that needs it; from `held` where it spans a read.
pub async fn load_context(
    app: &App,
    items: &[Item],
    star_margin_s: f64,
    held: Option<&Window>,
) -> Result<Context, StoreError> {
    let mut context = Context::default();
    let orbit_margin = app.settings().compensation.max_orbit_gap_s;
    for (need_star, margin) in [(true, star_margin_s), (false, orbit_margin)] {
        let mut times: Vec<Instant> = items
            .iter()
            .filter(|i| {
                if need_star {
                    i.quaternions.is_none()
                } else {
                    matches!(
                        i.position,
                        Position::FromOrbit | Position::Latitude { pass: None, .. }
                    )
                }
            })
            .map(|i| i.t)
            .collect();
        times.sort();
        let mut start = 0;
        while start < times.len() {
            let mut end = start;
            while end + 1 < times.len() && times[end + 1].seconds_since(times[end]) <= CLUSTER_GAP_S
            {
                end += 1;
            }
            let (from, to) = (
                times[start].plus_seconds(-margin),
                times[end].plus_seconds(margin),
            );
            if need_star {
                let star = &mut context.star;
                for_rows_between(
                    held.map(|w| (&w.star_span, &w.star[..])),
                    |s| s.t,
                    (from, to),
                    |a, b| app.store().star_samples(a, b),
                    |s| {
                        if s.valid {
                            star.get_mut(s.sensor).push((s.t, s.q_j2000_from_sensor));
                        }
                    },
                )
                .await?;
            } else {
                let orbit = &mut context.orbit;
                for_rows_between(
                    held.map(|w| (&w.orbit_span, &w.orbit[..])),
                    |s| s.t,
                    (from, to),
                    |a, b| app.store().orbit_samples(a, b),
                    |s| orbit.push(*s),
                )
                .await?;
            }
            start = end + 1;
        }
    }
    Ok(context)
}

/// One item's compensation and its argument of latitude.
#[derive(Debug, Clone)]
pub struct Resolved<'s> {
    pub compensated: Compensated<'s>,
    pub arg_lat_deg: f64,
}

/// Items with everything their compensation needs: the stored telemetry around them, the
/// catalog as it was when they were loaded, and the settings. Owned, so it can move to a
/// blocking thread.
#[derive(Debug)]
pub struct Prepared {
    items: Vec<Item>,
    context: Context,
    track: Option<OrbitTrack>,
    versions: Arc<VersionView>,
    settings: CompensationSettings,
}

/// Why a request's items could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(transparent)]
    Selection(#[from] SelectionError),
}

/// Below this many items a batch is answered on the request's own task.
pub const BLOCKING_THRESHOLD: usize = 256;

/// Items per thread below which splitting a batch costs more than it saves.
const MIN_ITEMS_PER_THREAD: usize = 4096;

impl Prepared {
    /// Load what `items` leave out, with star samples within `max_telemetry_gap_s`, and
    /// the versions `selection` chooses.
    pub async fn load(
        app: &App,
        items: Vec<Item>,
        selection: Selection,
    ) -> Result<Self, LoadError> {
        let margin = app.settings().compensation.max_telemetry_gap_s;
        Self::load_around(app, items, margin, selection, None).await
    }

    /// [`Prepared::load`] with the star samples within `star_margin_s` of each item, taken
    /// from `held` where it spans them.
    pub async fn load_around(
        app: &App,
        items: Vec<Item>,
        star_margin_s: f64,
        selection: Selection,
        held: Option<&Window>,
    ) -> Result<Self, LoadError> {
        // An unknown pinned version is refused before any telemetry is read.
        let versions = app.catalog().snapshot().view(selection)?;
        let context = load_context(app, &items, star_margin_s, held).await?;
        let settings = app.settings().compensation;
        let track = if context.orbit.is_empty() {
            None
        } else {
            OrbitTrack::new(&context.orbit, settings.max_orbit_gap_s).ok()
        };
        Ok(Self {
            items,
            context,
            track,
            versions,
            settings,
        })
    }

    pub fn items(&self) -> &[Item] {
        &self.items
    }

    /// The same items and telemetry, resolved with `versions` instead of the catalog's
    /// (a recalibration job's own, before they are stored).
    pub fn with_versions(self, versions: Arc<VersionView>) -> Self {
        Self { versions, ..self }
    }

    /// The versions the items are resolved with.
    pub fn versions(&self) -> &VersionView {
        &self.versions
    }

    pub fn context(&self) -> &Context {
        &self.context
    }

    /// The stored orbit around the items, when there is a usable one.
    pub fn track(&self) -> Option<&OrbitTrack> {
        self.track.as_ref()
    }

    pub fn settings(&self) -> CompensationSettings {
        self.settings
    }

    /// One item's compensation: u from the item or the stored orbit, quaternions from the
    /// item or the stored telemetry, then the catalog. Compensation and geolocation both
    /// go through here, so both see the same attitude for the same `(pair, t)`.
    pub fn resolve(&self, item: &Item) -> Result<Resolved<'_>, ItemFailure> {
        self.resolve_with(item, &self.versions)
    }

    /// [`Prepared::resolve`] with other versions than the request's.
    pub fn resolve_with<'v>(
        &self,
        item: &Item,
        versions: &'v VersionView,
    ) -> Result<Resolved<'v>, ItemFailure> {
        let CompensationSettings {
            policy,
            inclination_deg,
            altitude_m,
            max_telemetry_gap_s,
            max_orbit_gap_s: _,
        } = self.settings;
        let orbit_u = || -> Result<f64, String> {
            let track = self
                .track
                .as_ref()
                .ok_or_else(|| format!("no stored orbit around {}", item.t))?;
            track.arg_lat_deg_at(item.t).map_err(|e| e.to_string())
        };
        let u = match item.position {
            Position::ArgLat(u) => Ok(u),
            Position::Latitude {
                lat_deg,
                pass: Some(pass),
            } => arg_lat_deg_from_latitude(lat_deg, pass, inclination_deg, altitude_m)
                .map_err(|e| e.to_string()),
            Position::Latitude {
                lat_deg,
                pass: None,
            } => orbit_u()
                .map_err(|e| {
                    format!("pass is missing and cannot be taken from the orbit ({e}): send pass")
                })
                .and_then(|u| {
                    arg_lat_deg_from_latitude(
                        lat_deg,
                        pass_of_arg_lat(u),
                        inclination_deg,
                        altitude_m,
                    )
                    .map_err(|e| e.to_string())
                }),
            Position::FromOrbit => orbit_u().map_err(|e| {
                format!("{e}: send arg_lat_deg or lat_deg + pass, or ingest the orbit")
            }),
        };
        let u = wrap_deg(u.map_err(ItemFailure::Position)?);
        let (a, b) = item.pair.sensors();
        let (qa, qb) = match item.quaternions {
            Some(q) => q,
            None => {
                let at = |s| {
                    interpolated_at(self.context.star.get(s), item.t, max_telemetry_gap_s)
                        .map_err(|e| ItemFailure::Telemetry(format!("{s}: {e}")))
                };
                (at(a)?, at(b)?)
            }
        };
        match versions.compensate(item.pair, item.t, &qa, &qb, u, policy) {
            Ok(compensated) => Ok(Resolved {
                compensated,
                arg_lat_deg: u,
            }),
            Err(e @ (CompensationError::NoModel(_) | CompensationError::NoInstallation)) => {
                Err(ItemFailure::NoModel(e.to_string()))
            }
            Err(e) => Err(ItemFailure::Version(e.to_string())),
        }
    }

    /// Every item resolved, in order.
    pub fn resolve_all(&self) -> Result<Vec<Resolved<'_>>, BatchError> {
        let mut failures = Failures::default();
        let mut resolved = Vec::with_capacity(self.items.len());
        for (index, item) in self.items.iter().enumerate() {
            match self.resolve(item) {
                Ok(r) => resolved.push(r),
                Err(failure) => failures.record_item(index, failure),
            }
        }
        failures.into_result()?;
        Ok(resolved)
    }

    /// The items cut into one contiguous chunk per core, each resolved on its own thread
    /// and written by `write` into that chunk's output (`new_output` sized for the chunk's
    /// item count); the outputs in item order. After a failure nothing more is written,
    /// but every failure is still recorded.
    pub fn write_chunks<W: Send>(
        &self,
        new_output: impl Fn(usize) -> W + Sync,
        write: impl Fn(&mut W, &Item, Resolved<'_>) + Sync,
    ) -> Result<Vec<W>, BatchError> {
        let chunk = |first_index: usize, items: &[Item]| -> Result<W, Failures<ItemFailure>> {
            let mut output = new_output(items.len());
            let mut failures = Failures::default();
            for (k, item) in items.iter().enumerate() {
                match self.resolve(item) {
                    Ok(resolved) if failures.is_empty() => write(&mut output, item, resolved),
                    Ok(_) => {}
                    Err(failure) => failures.record_item(first_index + k, failure),
                }
            }
            if failures.is_empty() {
                Ok(output)
            } else {
                Err(failures)
            }
        };
        let items = &self.items;
        let threads = std::thread::available_parallelism()
            .map_or(1, std::num::NonZero::get)
            .min(items.len() / MIN_ITEMS_PER_THREAD)
            .max(1);
        let chunk_len = items.len().div_ceil(threads).max(1);
        let chunks: Vec<Result<W, Failures<ItemFailure>>> = if threads == 1 {
            vec![chunk(0, items)]
        } else {
            std::thread::scope(|scope| {
                let chunk = &chunk;
                let handles: Vec<_> = items
                    .chunks(chunk_len)
                    .enumerate()
                    .map(|(k, part)| scope.spawn(move || chunk(k * chunk_len, part)))
                    .collect();
                handles
                    .into_iter()
                    .map(|h| h.join().expect("a compensation thread panicked"))
                    .collect()
            })
        };
        let mut failures = Failures::default();
        let mut outputs = Vec::with_capacity(chunks.len());
        for chunk in chunks {
            match chunk {
                Ok(output) => outputs.push(output),
                Err(f) => failures.merge(f),
            }
        }
        failures.into_result()?;
        Ok(outputs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(s: i64) -> Instant {
        Instant::from_tai_nanos(s * 1_000_000_000)
    }

    /// A read split against a held span gives the store's rows of the whole range, in order,
    /// and asks the store only for what lies outside the span.
    #[tokio::test]
    async fn held_rows_and_store_reads_together_are_the_stores_rows() {
        // Two rows a second (two sensors), 0..=20 s; the window holds 5..=12 s.
        let stored: Vec<(Instant, u8)> = (0..=20).flat_map(|s| [(at(s), 1), (at(s), 2)]).collect();
        let span = at(5)..=at(12);
        let held: Vec<(Instant, u8)> = stored
            .iter()
            .copied()
            .filter(|(t, _)| span.contains(t))
            .collect();
        let store_read = |from: Instant, to: Instant| {
            stored
                .iter()
                .copied()
                .filter(|(t, _)| (from..=to).contains(t))
                .collect::<Vec<_>>()
        };
        for (from, to) in [
            (0, 20),
            (0, 5),
            (3, 8),
            (5, 12),
            (6, 9),
            (12, 15),
            (13, 20),
            (0, 4),
        ] {
            let (from, to) = (at(from), at(to));
            let asked = std::cell::RefCell::new(Vec::new());
            let mut got = Vec::new();
            for_rows_between(
                Some((&span, &held[..])),
                |r| r.0,
                (from, to),
                |a, b| {
                    asked.borrow_mut().push((a, b));
                    std::future::ready(Ok(store_read(a, b)))
                },
                |r| got.push(*r),
            )
            .await
            .unwrap();
            assert_eq!(got, store_read(from, to), "{from} to {to}");
            for (a, b) in asked.into_inner() {
                let inside = span.contains(&a) && span.contains(&b) && a != b;
                assert!(
                    !inside,
                    "{from} to {to}: read {a} to {b} inside the held span"
                );
            }
        }
    }
}
