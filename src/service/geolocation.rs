//! Geolocation of detector pixels (eq 15) and its accuracy against check points
//! (eq 16–17), on the compensated attitude (METHOD steps 7–8).
//!
//! A point's line geometry is found the way compensation finds an item's attitude: the
//! stored star samples around `t`, smoothed over `attitude_smoothing_s`, compensated
//! through the catalog ([`Prepared::resolve`]); the satellite's J2000 state comes from the
//! stored orbit (Hermite). The Earth's orientation is `frames::r_wgs84_from_j2000` with the
//! stored EOP when they cover the request's times; otherwise UT1 = UTC, no polar motion.
//! Many points spread over a few hours or days share one hourly table of it
//! ([`EarthRotation`], within 4e-13 rad of `c2t06a`): the full IAU 2006/2000A series at every
//! point was most of a recalibration job's time.
//! Light is a physical signal ([`LightModel::default`]).

use std::ops::Range;
use std::sync::Arc;

use nalgebra::{Rotation3, Vector3};

use crate::app::{AccuracyRecord, App};
use crate::catalog::{Selection, SelectionError, VersionView};
use crate::domain::eop::EopTable;
use crate::domain::frames::{EarthOrientation, EarthRotation};
use crate::domain::geolocation::{
    AccuracyStats, Camera, Geodetic, LightModel, LineGeometry, accuracy_stats, geolocate,
    point_error_px,
};
use crate::domain::parallel;
use crate::domain::smoothing::smoothed_at;
use crate::domain::{Instant, Pair, Sensor};
use crate::service::compensation::{
    Failures, Item, ItemFailure, LoadError, Position, Prepared, Refusal, Window,
};
use crate::storage::StoreError;

/// Requests at least this large are computed on a blocking thread: each point costs a
/// frame rotation and an ellipsoid intersection, which would stall the async workers.
const BLOCKING_THRESHOLD: usize = 256;

/// One pixel of an image line, checked against the camera and the terrain range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    pub t: Instant,
    pub sample: f64,
    pub height_m: f64,
}

/// Why one point could not be geolocated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PointFailure {
    /// Its time is outside the ingested orbit or star-sensor telemetry.
    #[error("{0}")]
    Time(String),
    /// Its pixel's ray misses the Earth.
    #[error("{0}")]
    Sample(String),
    /// The version chosen for it cannot serve it.
    #[error("{0}")]
    Version(String),
}

#[derive(Debug, thiserror::Error)]
pub enum GeolocationError {
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A pinned version that is not stored.
    #[error(transparent)]
    Selection(#[from] SelectionError),
    /// No model or installation version yet.
    #[error("{0}")]
    NoModel(String),
    /// Each failing point by its index in the request, in order.
    #[error("{} points cannot be geolocated", .0.len())]
    Points(Vec<(usize, PointFailure)>),
    /// The absolute attitude was asked for, and no absolute version covers these points.
    #[error("no absolute version covers {} of the points", .0.len())]
    NotCovered(Vec<usize>),
    /// The computation's thread failed.
    #[error("geolocation task failed: {0}")]
    Task(String),
}

impl From<LoadError> for GeolocationError {
    fn from(e: LoadError) -> Self {
        match e {
            LoadError::Store(e) => Self::Store(e),
            LoadError::Selection(e) => Self::Selection(e),
        }
    }
}

impl From<Refusal<PointFailure>> for GeolocationError {
    fn from(refusal: Refusal<PointFailure>) -> Self {
        match refusal {
            Refusal::NoModel(message) => Self::NoModel(message),
            Refusal::Items(points) => Self::Points(points),
        }
    }
}

/// The ground points of `targets`, one per target, and whether the stored EOP covered them.
#[derive(Debug, Clone, PartialEq)]
pub struct Geolocated {
    pub points: Vec<Geodetic>,
    pub eop_applied: bool,
}

/// A line's compensated geometry and u at a time, or why there is none.
pub type LineAt = Result<(LineGeometry, f64), String>;

/// The compensated line geometry of `pair` and u at each of `times`, with each of
/// `versions` instead of the catalog's (a recalibration job's own, before they are stored,
/// and the active ones to compare): one list per view, and for a time without telemetry or
/// orbit, why. The telemetry is loaded once for all views, from `held` where it spans it.
pub async fn compensated_lines(
    app: &App,
    pair: Pair,
    times: Vec<Instant>,
    versions: Vec<Arc<VersionView>>,
    held: Option<&Window>,
) -> Result<Vec<Vec<LineAt>>, GeolocationError> {
    let targets = times
        .into_iter()
        .map(|t| Target {
            t,
            sample: 0.0,
            height_m: 0.0,
        })
        .collect();
    let job = Job::load(app, pair, targets, Selection::Active, held).await?;
    job.run(move |job| {
        // A large job (on a blocking thread) takes one share of the points per core, cut
        // where the time changes so that the points of one line stay in one share.
        let threads = if job.targets.len() >= BLOCKING_THRESHOLD {
            parallel::cores()
        } else {
            1
        };
        let shares = time_shares(&job.targets, threads);
        let mut per_view: Vec<Vec<LineAt>> = versions
            .iter()
            .map(|_| Vec::with_capacity(job.targets.len()))
            .collect();
        for share in parallel::map(shares, |range| {
            job.lines_with(&job.targets[range], &versions)
        }) {
            for (all, lines) in per_view.iter_mut().zip(share) {
                all.extend(lines);
            }
        }
        Ok(per_view)
    })
    .await
}

/// Up to `count` contiguous ranges covering `targets`, each ending where the time changes.
fn time_shares(targets: &[Target], count: usize) -> Vec<Range<usize>> {
    let share = targets.len().div_ceil(count.max(1)).max(1);
    let mut shares = Vec::with_capacity(count);
    let mut start = 0;
    while start < targets.len() {
        let mut end = (start + share).min(targets.len());
        while end < targets.len() && targets[end].t == targets[end - 1].t {
            end += 1;
        }
        shares.push(start..end);
        start = end;
    }
    shares
}

/// Eq (16–17) over the check points, before and after compensation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Accuracy {
    pub initial: AccuracyStats,
    pub compensated: AccuracyStats,
    /// With the absolute correction, when a version covers every check point.
    pub absolute: Option<AccuracyStats>,
}

/// Ground points of `targets` of `pair`, with the compensated attitude or the initial one.
pub async fn geolocate_points(
    app: &App,
    pair: Pair,
    targets: Vec<Target>,
    attitude: AttitudeChoice,
    selection: Selection,
) -> Result<Geolocated, GeolocationError> {
    let job = Job::load(app, pair, targets, selection, None).await?;
    let eop_applied = job.eop_covers_targets();
    let points = job.run(move |job| job.geolocate(attitude)).await?;
    metrics::counter!("alfe_geolocations_total").increment(points.len() as u64);
    Ok(Geolocated {
        points,
        eop_applied,
    })
}

/// The accuracy of `pair` at `targets` against their surveyed `references` (one each), in
/// pixels of `gsd_m`; remembered for the dashboard.
pub async fn accuracy(
    app: &App,
    pair: Pair,
    targets: Vec<Target>,
    references: Vec<Geodetic>,
    gsd_m: f64,
    selection: Selection,
) -> Result<Accuracy, GeolocationError> {
    let job = Job::load(app, pair, targets, selection, None).await?;
    let result = job.run(move |job| job.accuracy(&references, gsd_m)).await?;
    app.record_accuracy(AccuracyRecord {
        at: crate::storage::now(),
        pair,
        gsd_m,
        initial: result.initial,
        compensated: result.compensated,
    });
    Ok(result)
}

/// A line's geometry with the initial and the compensated attitude.
#[derive(Debug, Clone, Copy)]
struct Line {
    initial: LineGeometry,
    compensated: LineGeometry,
    /// With the absolute correction on top, when a version covers the line.
    absolute: Option<LineGeometry>,
    arg_lat_deg: f64,
}

/// Which attitude a geolocation uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AttitudeChoice {
    /// The pair's attitude as its sensors give it.
    Initial,
    /// With the LFE compensation (eq 14).
    Compensated,
    /// Compensated, then the absolute correction from control points.
    Absolute,
}

/// Finds the line geometry of a pair at any stored time, remembering the last one: the
/// pixels of one image line share their time, and the frame rotation dominates the cost.
struct Lines<'a> {
    job: &'a Job,
    versions: &'a VersionView,
    last: Option<(Instant, Line)>,
}

impl Lines<'_> {
    fn at(&mut self, t: Instant) -> Result<Line, Refused> {
        if let Some((last_t, line)) = self.last
            && last_t == t
        {
            return Ok(line);
        }
        let line = self.job.line(&self.job.observe(t)?, self.versions)?;
        self.last = Some((t, line));
        Ok(line)
    }
}

/// What a line's geometry needs that no version changes: the orbit state, the smoothed
/// sensor attitudes and the Earth's orientation at the line's time.
struct Observed {
    item: Item,
    position_j2000_m: Vector3<f64>,
    velocity_j2000_mps: Vector3<f64>,
    r_wgs84_from_j2000: Rotation3<f64>,
}

/// A point's failure, or the request's when no model serves it.
enum Refused {
    NoModel(String),
    Point(PointFailure),
}

impl From<PointFailure> for Refused {
    fn from(failure: PointFailure) -> Self {
        Self::Point(failure)
    }
}

fn record(failures: &mut Failures<PointFailure>, index: usize, refused: Refused) {
    match refused {
        Refused::NoModel(message) => failures.record_no_model(message),
        Refused::Point(failure) => failures.record(index, failure),
    }
}

/// A geolocation failure after the boundary checks: the ray missed the Earth.
fn missed(e: crate::domain::Error) -> Refused {
    PointFailure::Sample(e.to_string()).into()
}

/// Spacing of the Earth-rotation table: its cubic stays within 1e-14 rad of the series.
const EARTH_ROTATION_STEP_S: f64 = 3_600.0;

/// An hourly table of the Earth's orientation over the targets' times, when it costs fewer
/// series evaluations (one per node) than the targets, and the stored EOP cover all of them
/// or none (a table applies EOP everywhere or nowhere; with partial cover each point takes
/// them where they reach).
fn earth_rotation_over(targets: &[Target], eop: Option<&EopTable>) -> Option<EarthRotation> {
    let first = targets.iter().map(|target| target.t).min()?;
    let last = targets.iter().map(|target| target.t).max()?;
    let (t0, t1) = (first.plus_seconds(-1.0), last.plus_seconds(1.0));
    let nodes = t1.seconds_since(t0) / EARTH_ROTATION_STEP_S + 4.0;
    if nodes >= targets.len() as f64 || eop.is_some_and(|table| !table.covers(t0, t1)) {
        return None;
    }
    // A hole in the EOP table refuses the table; each point then takes the series.
    EarthRotation::new(t0, t1, EARTH_ROTATION_STEP_S, eop).ok()
}

/// The shared inputs of a request's computation, owned so it can move to a blocking thread.
struct Job {
    pair: Pair,
    eop: Option<Arc<EopTable>>,
    /// The Earth's orientation over the targets' times, when a table is cheaper than the
    /// series at each target.
    earth_rotation: Option<EarthRotation>,
    targets: Vec<Target>,
    prepared: Prepared,
    smoothing_s: f64,
    camera: Camera,
}

impl Job {
    async fn load(
        app: &App,
        pair: Pair,
        targets: Vec<Target>,
        selection: Selection,
        held: Option<&Window>,
    ) -> Result<Self, LoadError> {
        let settings = app.settings();
        let smoothing_s = settings.attitude_smoothing_s;
        let items = targets
            .iter()
            .map(|target| Item::from_storage(pair, target.t))
            .collect();
        let margin = smoothing_s + settings.compensation.max_telemetry_gap_s;
        Ok(Self {
            pair,
            eop: app.eop_table(),
            earth_rotation: None,
            prepared: Prepared::load_around(app, items, margin, selection, held).await?,
            smoothing_s,
            targets,
            camera: settings.camera,
        })
    }

    /// Runs `f` here for small jobs, on a blocking thread for large ones, with the Earth's
    /// orientation tabulated first where that pays.
    async fn run<T: Send + 'static>(
        mut self,
        f: impl FnOnce(&Self) -> Result<T, GeolocationError> + Send + 'static,
    ) -> Result<T, GeolocationError> {
        let large = self.targets.len() >= BLOCKING_THRESHOLD;
        let compute = move || {
            self.earth_rotation = earth_rotation_over(&self.targets, self.eop.as_deref());
            f(&self)
        };
        if large {
            tokio::task::spawn_blocking(compute)
                .await
                .map_err(|e| GeolocationError::Task(e.to_string()))?
        } else {
            compute()
        }
    }

    /// The version-independent part of the line at `t` (the smoothing dominates its cost,
    /// so a caller comparing views computes it once).
    fn observe(&self, t: Instant) -> Result<Observed, Refused> {
        let prepared = &self.prepared;
        let track = prepared
            .track()
            .ok_or_else(|| PointFailure::Time(format!("no stored orbit around {t}")))?;
        let (position, velocity) = track
            .state_at(t)
            .map_err(|e| PointFailure::Time(format!("outside the ingested orbit: {e}")))?;
        let (a, b) = self.pair.sensors();
        let max_gap_s = prepared.settings().max_telemetry_gap_s;
        let smoothed = |s: Sensor| {
            smoothed_at(
                prepared.context().star.get(s),
                t,
                self.smoothing_s,
                max_gap_s,
            )
            .map_err(|e| PointFailure::Time(format!("outside the ingested telemetry: {s}: {e}")))
        };
        Ok(Observed {
            item: Item {
                pair: self.pair,
                t,
                position: Position::FromOrbit,
                quaternions: Some((smoothed(a)?, smoothed(b)?)),
            },
            position_j2000_m: position,
            velocity_j2000_mps: velocity,
            r_wgs84_from_j2000: self.orientation(t).r_wgs84_from_j2000,
        })
    }

    /// The line of each target compensated with each of `versions` (one list per view).
    fn lines_with(&self, targets: &[Target], versions: &[Arc<VersionView>]) -> Vec<Vec<LineAt>> {
        let mut per_view: Vec<Vec<LineAt>> = versions
            .iter()
            .map(|_| Vec::with_capacity(targets.len()))
            .collect();
        let refused = |refused: Refused| match refused {
            Refused::NoModel(reason) => reason,
            Refused::Point(failure) => failure.to_string(),
        };
        // Points of one image line share its time (control points come by time): their
        // smoothed attitude and orbit state are found once.
        let mut last: Option<(Instant, Result<Observed, Refused>)> = None;
        for target in targets {
            if last.as_ref().is_none_or(|(t, _)| *t != target.t) {
                last = Some((target.t, self.observe(target.t)));
            }
            let (_, observed) = last.as_ref().expect("set for this time");
            for (view, lines) in versions.iter().zip(&mut per_view) {
                lines.push(match observed {
                    Ok(observed) => self
                        .line(observed, view)
                        .map(|line| (line.compensated, line.arg_lat_deg))
                        .map_err(refused),
                    Err(Refused::NoModel(reason)) => Err(reason.clone()),
                    Err(Refused::Point(failure)) => Err(failure.to_string()),
                });
            }
        }
        per_view
    }

    /// The Earth's orientation at `t`: from the table when it spans `t`, else exact with the
    /// stored EOP where they reach.
    fn orientation(&self, t: Instant) -> EarthOrientation {
        if let Some(orientation) = self.earth_rotation.as_ref().and_then(|e| e.at(t).ok()) {
            return orientation;
        }
        let eop = self.eop.as_deref().and_then(|table| table.interpolate(t));
        EarthOrientation::exact(t, eop.as_ref())
    }

    /// The line of `observed` compensated with `versions`.
    fn line(&self, observed: &Observed, versions: &VersionView) -> Result<Line, Refused> {
        let resolved = self
            .prepared
            .resolve_with(&observed.item, versions)
            .map_err(|failure| match failure {
                ItemFailure::NoModel(message) => Refused::NoModel(message),
                // Both the orbit and the star telemetry are looked up by the point's time:
                // that is what the client can change.
                ItemFailure::Position(reason) | ItemFailure::Telemetry(reason) => {
                    PointFailure::Time(format!("outside the ingested telemetry: {reason}")).into()
                }
                ItemFailure::Version(reason) => PointFailure::Version(reason).into(),
            })?;
        let (compensated, arg_lat_deg) = (resolved.compensated, resolved.arg_lat_deg);
        let base = LineGeometry {
            r_wgs84_from_j2000: observed.r_wgs84_from_j2000,
            r_j2000_from_body: compensated.r_j2000_from_body_initial,
            position_j2000_m: observed.position_j2000_m,
            velocity_j2000_mps: observed.velocity_j2000_mps,
        };
        Ok(Line {
            initial: base,
            compensated: LineGeometry {
                r_j2000_from_body: compensated.r_j2000_from_body,
                ..base
            },
            absolute: compensated.absolute.as_ref().map(|a| LineGeometry {
                r_j2000_from_body: a.r_j2000_from_body,
                ..base
            }),
            arg_lat_deg,
        })
    }

    fn lines(&self) -> Lines<'_> {
        Lines {
            job: self,
            versions: self.prepared.versions(),
            last: None,
        }
    }

    /// Whether the stored EOP cover every point's time.
    fn eop_covers_targets(&self) -> bool {
        self.eop.as_ref().is_some_and(|table| {
            self.targets
                .iter()
                .all(|t| table.interpolate(t.t).is_some())
        })
    }

    fn geolocate(&self, attitude: AttitudeChoice) -> Result<Vec<Geodetic>, GeolocationError> {
        let mut lines = self.lines();
        let mut failures = Failures::default();
        let mut uncovered = Vec::new();
        let mut points = Vec::with_capacity(self.targets.len());
        for (index, target) in self.targets.iter().enumerate() {
            let point = lines.at(target.t).and_then(|line| {
                let geometry = match attitude {
                    AttitudeChoice::Initial => line.initial,
                    AttitudeChoice::Compensated => line.compensated,
                    AttitudeChoice::Absolute => line.absolute.unwrap_or_else(|| {
                        uncovered.push(index);
                        line.compensated
                    }),
                };
                geolocate(
                    &geometry,
                    &self.camera,
                    target.sample,
                    target.height_m,
                    LightModel::default(),
                )
                .map_err(missed)
            });
            match point {
                Ok(p) => points.push(p),
                Err(e) => record(&mut failures, index, e),
            }
        }
        failures.into_result()?;
        if !uncovered.is_empty() {
            return Err(GeolocationError::NotCovered(uncovered));
        }
        Ok(points)
    }

    /// Eq (16–17) over `references` (one per target), for both attitudes.
    fn accuracy(&self, references: &[Geodetic], gsd_m: f64) -> Result<Accuracy, GeolocationError> {
        let mut lines = self.lines();
        let mut failures = Failures::default();
        let (mut initial, mut compensated) = (Vec::new(), Vec::new());
        // `None` once a check point has no absolute version.
        let mut absolute = Some(Vec::new());
        for (index, (target, reference)) in self.targets.iter().zip(references).enumerate() {
            let errors = lines.at(target.t).and_then(|line| {
                // The ground-track direction: the satellite's Earth-fixed velocity.
                let (_, track) = self.orientation(target.t).state_wgs84_from_j2000(
                    &line.initial.position_j2000_m,
                    &line.initial.velocity_j2000_mps,
                );
                let error = |geometry: &LineGeometry| {
                    geolocate(
                        geometry,
                        &self.camera,
                        target.sample,
                        target.height_m,
                        LightModel::default(),
                    )
                    .map(|g| point_error_px(&g, reference, &track, gsd_m))
                    .map_err(missed)
                };
                let with_absolute = line.absolute.as_ref().map(error).transpose()?;
                Ok((
                    error(&line.initial)?,
                    error(&line.compensated)?,
                    with_absolute,
                ))
            });
            match errors {
                Ok((i, c, a)) => {
                    initial.push(i);
                    compensated.push(c);
                    match (a, absolute.as_mut()) {
                        (Some(a), Some(list)) => list.push(a),
                        _ => absolute = None,
                    }
                }
                Err(e) => record(&mut failures, index, e),
            }
        }
        failures.into_result()?;
        Ok(Accuracy {
            initial: accuracy_stats(&initial),
            compensated: accuracy_stats(&compensated),
            absolute: absolute.map(|list| accuracy_stats(&list)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::eop::parse_finals2000a;
    use crate::domain::frames::rotation_angle_between;

    #[test]
    fn time_shares_cover_every_target_once_and_keep_a_line_together() {
        let start: Instant = "2022-01-01T00:00:00Z".parse().expect("a valid time");
        // Seven lines of three points each: 21 targets, seven times.
        let targets: Vec<Target> = (0..21)
            .map(|k| Target {
                t: start.plus_seconds(f64::from(k / 3)),
                sample: f64::from(k % 3),
                height_m: 0.0,
            })
            .collect();
        for count in [1, 2, 3, 5, 40] {
            let shares = time_shares(&targets, count);
            assert!(shares.len() <= count, "{count}: {shares:?}");
            assert_eq!(shares.first().map(|r| r.start), Some(0));
            assert_eq!(shares.last().map(|r| r.end), Some(targets.len()));
            for pair in shares.windows(2) {
                assert_eq!(pair[0].end, pair[1].start, "{count}: {shares:?}");
                assert_ne!(targets[pair[0].end - 1].t, targets[pair[1].start].t);
            }
        }
        assert_eq!(time_shares(&targets, 2), [0..12, 12..21]);
        assert!(time_shares(&[], 2).is_empty());
    }

    fn every_minute_for_a_day(start: &str) -> Vec<Target> {
        let start: Instant = start.parse().expect("a valid time");
        (0..1440)
            .map(|k| Target {
                t: start.plus_seconds(60.0 * f64::from(k)),
                sample: 0.0,
                height_m: 0.0,
            })
            .collect()
    }

    #[test]
    fn the_earth_rotation_table_is_used_where_it_pays_and_the_eop_cover_every_point() {
        let eop = parse_finals2000a(include_str!(
            "../../tests/fixtures/finals2000A_2021_2023.txt"
        ))
        .expect("the fixture parses");
        let day = every_minute_for_a_day("2022-03-04T00:00:00Z");
        let table = earth_rotation_over(&day, Some(&eop)).expect("a day of points pays");
        for target in day.iter().step_by(97) {
            let exact = EarthOrientation::exact(target.t, eop.interpolate(target.t).as_ref());
            let tabulated = table.at(target.t).expect("inside the table");
            let angle =
                rotation_angle_between(&exact.r_wgs84_from_j2000, &tabulated.r_wgs84_from_j2000);
            assert!(angle < 1e-12, "{}: {angle:e} rad", target.t);
        }
        // Two points a year apart: 8 760 nodes would cost more than the series at each.
        let year_apart = [
            day[0],
            Target {
                t: day[0].t.plus_seconds(365.0 * 86_400.0),
                ..day[0]
            },
        ];
        assert!(earth_rotation_over(&year_apart, Some(&eop)).is_none());
        // The fixture ends 2024-01-02: with EOP for only part of the points, none is tabulated.
        let past_the_table = every_minute_for_a_day("2024-01-01T12:00:00Z");
        assert!(earth_rotation_over(&past_the_table, Some(&eop)).is_none());
        assert!(earth_rotation_over(&past_the_table, None).is_some());
        assert!(earth_rotation_over(&[], None).is_none());
    }
}
