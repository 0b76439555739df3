//! The in-memory catalog of model and installation versions that compensation
//! reads on every request.
//!
//! A snapshot is immutable and shared by `Arc`; a refresh builds a new one and
//! swaps it in, so readers never wait on the database or on each other.

use std::collections::HashMap;
use std::sync::{Arc, RwLock};

use nalgebra::{Rotation3, UnitQuaternion};

use crate::domain::attitude::PairSolver;
use crate::domain::compensation::{PairAttitude, compensate};
use crate::domain::lifecycle::{StatusEvent, VersionKind, VersionStatus, was_active_at};
use crate::domain::rotation::YawRollPitch;
use crate::domain::versions::{VersionChoice, VersionPolicy, choose_version};
use crate::domain::{Error, Instant, Pair, PerModelPair};
use crate::storage::{
    AbsoluteId, AbsoluteVersion, InstallationId, InstallationVersion, ModelId, ModelVersion, Store,
    StoreError,
};

/// An installation version with its pair geometries precomputed.
#[derive(Debug)]
pub struct InstallationEntry {
    pub version: InstallationVersion,
    pub attitude: PairAttitude,
}

/// The versions one request may be served from: every list ascending by epoch.
///
/// The catalog's active view holds the active versions; a pinned or `as_of` request gets
/// a view of its own ([`CatalogSnapshot::view`]).
#[derive(Debug, Default)]
pub struct VersionView {
    /// Per non-reference pair.
    models: PerModelPair<Vec<Arc<ModelVersion>>>,
    model_epochs: PerModelPair<Vec<Instant>>,
    /// The installations the reference pair passes through with.
    installations: Vec<Arc<InstallationEntry>>,
    installation_epochs: Vec<Instant>,
    /// Every installation a model may name, whatever its status.
    installations_by_id: Arc<HashMap<InstallationId, Arc<InstallationEntry>>>,
    absolute: Vec<Arc<AbsoluteVersion>>,
    absolute_epochs: Vec<Instant>,
}

/// How a request chooses its versions (CONTRACT "Reproducible answers").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Selection {
    /// The versions active now.
    #[default]
    Active,
    /// The versions that were active at that time, by the action log.
    AsOf(Instant),
    /// Exactly these versions. The one not named comes from the same calibration as the
    /// one named (a job's models, installation and absolute version belong together).
    Pinned {
        model: Option<ModelId>,
        absolute: Option<AbsoluteId>,
    },
}

/// A pinned version that is not stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SelectionError {
    #[error("model version {0} does not exist")]
    UnknownModel(ModelId),
    #[error("absolute version {0} does not exist")]
    UnknownAbsolute(AbsoluteId),
}

/// Every stored version, whatever its status, with the action log and the active view.
#[derive(Debug, Default)]
pub struct CatalogSnapshot {
    models: Vec<Arc<ModelVersion>>,
    installations: Vec<Arc<InstallationEntry>>,
    installations_by_id: Arc<HashMap<InstallationId, Arc<InstallationEntry>>>,
    absolute: Vec<Arc<AbsoluteVersion>>,
    /// The action log, per version.
    history: HashMap<(VersionKind, i64), Vec<StatusEvent>>,
    active: Arc<VersionView>,
    /// Active model versions.
    pub model_count: usize,
}

impl CatalogSnapshot {
    pub fn build(
        models: Vec<ModelVersion>,
        installations: Vec<InstallationVersion>,
        absolute: Vec<AbsoluteVersion>,
        events: Vec<StatusEvent>,
        solver: PairSolver,
    ) -> Result<Self, Error> {
        let (entries, installations_by_id) = installation_entries(installations, solver)?;
        let mut history: HashMap<(VersionKind, i64), Vec<StatusEvent>> = HashMap::new();
        for event in events {
            history
                .entry((event.kind, event.version))
                .or_default()
                .push(event);
        }
        let mut snapshot = Self {
            models: models.into_iter().map(Arc::new).collect(),
            installations: entries,
            installations_by_id,
            absolute: absolute.into_iter().map(Arc::new).collect(),
            history,
            ..Self::default()
        };
        let active = snapshot.view_where(
            |m| m.status == VersionStatus::Active,
            |i| i.status == VersionStatus::Active,
            |a| a.status == VersionStatus::Active,
        );
        snapshot.model_count = active.models.ss12.len() + active.models.ss13.len();
        snapshot.active = Arc::new(active);
        Ok(snapshot)
    }

    /// The versions active now.
    pub fn active(&self) -> Arc<VersionView> {
        Arc::clone(&self.active)
    }

    /// The versions a request with `selection` is served from.
    pub fn view(&self, selection: Selection) -> Result<Arc<VersionView>, SelectionError> {
        match selection {
            Selection::Active => Ok(self.active()),
            Selection::AsOf(at) => {
                let active = |kind, id: i64| {
                    self.history
                        .get(&(kind, id))
                        .is_some_and(|events| was_active_at(events, kind, id, at))
                };
                Ok(Arc::new(self.view_where(
                    |m| active(VersionKind::Model, m.id.get()),
                    |i| active(VersionKind::Installation, i.id.get()),
                    |a| active(VersionKind::Absolute, a.id.get()),
                )))
            }
            Selection::Pinned { model, absolute } => {
                let model = model
                    .map(|id| {
                        self.models
                            .iter()
                            .find(|m| m.id == id)
                            .ok_or(SelectionError::UnknownModel(id))
                    })
                    .transpose()?;
                let absolute = absolute
                    .map(|id| {
                        self.absolute
                            .iter()
                            .find(|a| a.id == id)
                            .ok_or(SelectionError::UnknownAbsolute(id))
                    })
                    .transpose()?;
                let calibration = model
                    .map(|m| m.installation_id)
                    .or(absolute.map(|a| a.installation_id));
                let same_calibration = |id: InstallationId| Some(id) == calibration;
                Ok(Arc::new(self.view_where(
                    |m| match model {
                        Some(pinned) if pinned.pair == m.pair => pinned.id == m.id,
                        _ => same_calibration(m.installation_id),
                    },
                    |i| same_calibration(i.id),
                    |a| match absolute {
                        Some(pinned) => pinned.id == a.id,
                        None => same_calibration(a.installation_id),
                    },
                )))
            }
        }
    }

    /// The versions that pass the filters, as a view.
    fn view_where(
        &self,
        model: impl Fn(&ModelVersion) -> bool,
        installation: impl Fn(&InstallationVersion) -> bool,
        absolute: impl Fn(&AbsoluteVersion) -> bool,
    ) -> VersionView {
        VersionView::from_parts(
            self.models.iter().filter(|m| model(m)).cloned().collect(),
            self.installations
                .iter()
                .filter(|e| installation(&e.version))
                .cloned()
                .collect(),
            Arc::clone(&self.installations_by_id),
            self.absolute
                .iter()
                .filter(|a| absolute(a))
                .cloned()
                .collect(),
        )
    }
}

/// Installation versions with their pair geometries, and the same by id.
type InstallationEntries = (
    Vec<Arc<InstallationEntry>>,
    Arc<HashMap<InstallationId, Arc<InstallationEntry>>>,
);

fn installation_entries(
    installations: Vec<InstallationVersion>,
    solver: PairSolver,
) -> Result<InstallationEntries, Error> {
    let mut entries = Vec::with_capacity(installations.len());
    for version in installations {
        let attitude = PairAttitude::new(&version.installations(), solver)?;
        entries.push(Arc::new(InstallationEntry { version, attitude }));
    }
    let by_id = entries
        .iter()
        .map(|e| (e.version.id, Arc::clone(e)))
        .collect();
    Ok((entries, Arc::new(by_id)))
}

/// What compensation produced for one item.
///
/// The version ids borrow from the snapshot, as the answers that serialise them do.
#[derive(Debug, Clone, PartialEq)]
pub struct Compensated<'s> {
    pub r_j2000_from_body: Rotation3<f64>,
    pub r_j2000_from_body_initial: Rotation3<f64>,
    pub lfe_arcsec: YawRollPitch,
    /// The model version used (the nearer one when two are blended); `None` for ss23.
    pub model_version: Option<&'s ModelId>,
    pub installation_version: &'s InstallationId,
    /// When two versions were blended: each one's id and weight.
    pub blend: Option<[(&'s ModelId, f64); 2]>,
    /// The absolute correction on top, when a version covers `t`'s orbit position.
    pub absolute: Option<AbsoluteApplied<'s>>,
}

/// `R_j2000_from_body_absolute = R_j2000_from_body · R_ABS(u)` and what it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct AbsoluteApplied<'s> {
    pub r_j2000_from_body: Rotation3<f64>,
    pub angles_arcsec: YawRollPitch,
    /// Its 1-σ at u from the fit's covariance; `None` for versions fitted before it was kept.
    pub sigma_arcsec: Option<YawRollPitch>,
    pub version: &'s AbsoluteId,
}

/// Why an item could not be compensated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CompensationError {
    #[error("no model version for pair {0} yet: run a recalibration")]
    NoModel(Pair),
    #[error("no installation version yet: run a recalibration")]
    NoInstallation,
    #[error("model version {model} names installation {installation}, which is not stored")]
    MissingInstallation {
        model: ModelId,
        installation: InstallationId,
    },
    #[error(transparent)]
    Domain(#[from] Error),
}

impl VersionView {
    /// A view of these versions alone, all of them served (a job's own, before they are
    /// stored).
    pub fn build(
        models: Vec<ModelVersion>,
        installations: Vec<InstallationVersion>,
        solver: PairSolver,
    ) -> Result<Self, Error> {
        let (entries, by_id) = installation_entries(installations, solver)?;
        Ok(Self::from_parts(
            models.into_iter().map(Arc::new).collect(),
            entries,
            by_id,
            Vec::new(),
        ))
    }

    fn from_parts(
        mut models: Vec<Arc<ModelVersion>>,
        mut installations: Vec<Arc<InstallationEntry>>,
        installations_by_id: Arc<HashMap<InstallationId, Arc<InstallationEntry>>>,
        mut absolute: Vec<Arc<AbsoluteVersion>>,
    ) -> Self {
        models.sort_by_key(|m| m.epoch);
        installations.sort_by_key(|e| e.version.epoch);
        absolute.sort_by_key(|a| a.epoch);
        let mut per_pair = PerModelPair::<Vec<Arc<ModelVersion>>>::default();
        for model in models {
            if let Some(list) = per_pair.get_mut(model.pair) {
                list.push(model);
            }
        }
        Self {
            model_epochs: PerModelPair {
                ss12: per_pair.ss12.iter().map(|m| m.epoch).collect(),
                ss13: per_pair.ss13.iter().map(|m| m.epoch).collect(),
            },
            models: per_pair,
            installation_epochs: installations.iter().map(|e| e.version.epoch).collect(),
            installations,
            installations_by_id,
            absolute_epochs: absolute.iter().map(|a| a.epoch).collect(),
            absolute,
        }
    }

    fn installation_of(
        &self,
        model: &ModelVersion,
    ) -> Result<&InstallationEntry, CompensationError> {
        self.installations_by_id
            .get(&model.installation_id)
            .map(Arc::as_ref)
            .ok_or(CompensationError::MissingInstallation {
                model: model.id,
                installation: model.installation_id,
            })
    }

    /// Whether this view can compensate `pair` at all: a model of it (or, for the
    /// reference pair, an installation) is in the view.
    pub fn serves(&self, pair: Pair) -> bool {
        match self.models.get(pair) {
            Some(models) => !models.is_empty(),
            None => !self.installations.is_empty(),
        }
    }

    /// The model of `pair` whose epoch is nearest `t`, if any.
    pub fn nearest_model(&self, pair: Pair, t: Instant) -> Option<&ModelVersion> {
        let (models, epochs) = (self.models.get(pair)?, self.model_epochs.get(pair)?);
        match choose_version(epochs, t, VersionPolicy::Nearest)? {
            VersionChoice::One(i) => Some(&models[i]),
            VersionChoice::Blend { .. } => None,
        }
    }

    /// The absolute versions (CONTRACT "Ground control points") this view serves too.
    pub fn with_absolute(mut self, mut versions: Vec<AbsoluteVersion>) -> Self {
        versions.sort_by_key(|v| v.epoch);
        self.absolute_epochs = versions.iter().map(|v| v.epoch).collect();
        self.absolute = versions.into_iter().map(Arc::new).collect();
        self
    }

    /// The absolute correction of `r_j2000_from_body` at `t` and u: the version whose epoch
    /// is nearest `t`, when its coverage holds u (none applies elsewhere, by design).
    fn absolute_at(
        &self,
        t: Instant,
        arg_lat_deg: f64,
        r_j2000_from_body: &Rotation3<f64>,
    ) -> Option<AbsoluteApplied<'_>> {
        let Some(VersionChoice::One(i)) =
            choose_version(&self.absolute_epochs, t, VersionPolicy::Nearest)
        else {
            return None;
        };
        let version = &self.absolute[i];
        let angles_arcsec = version.correction.at(arg_lat_deg)?;
        Some(AbsoluteApplied {
            r_j2000_from_body: r_j2000_from_body * angles_arcsec.to_rotation(),
            angles_arcsec,
            sigma_arcsec: version.correction.sigma_at(arg_lat_deg),
            version: &version.id,
        })
    }

    /// Eq (14) for one item, then the absolute correction when one covers it.
    pub fn compensate(
        &self,
        pair: Pair,
        t: Instant,
        q_first: &UnitQuaternion<f64>,
        q_second: &UnitQuaternion<f64>,
        arg_lat_deg: f64,
        policy: VersionPolicy,
    ) -> Result<Compensated<'_>, CompensationError> {
        let mut compensated =
            self.compensate_relative(pair, t, q_first, q_second, arg_lat_deg, policy)?;
        compensated.absolute = self.absolute_at(t, arg_lat_deg, &compensated.r_j2000_from_body);
        Ok(compensated)
    }

    /// Eq (14) for one item: the pair's initial attitude from its two sensors'
    /// quaternions with the chosen version's installation, corrected by the chosen
    /// model at `arg_lat_deg`. ss23 passes through (nearest installation version).
    fn compensate_relative(
        &self,
        pair: Pair,
        t: Instant,
        q_first: &UnitQuaternion<f64>,
        q_second: &UnitQuaternion<f64>,
        arg_lat_deg: f64,
        policy: VersionPolicy,
    ) -> Result<Compensated<'_>, CompensationError> {
        let (Some(models), Some(epochs)) = (self.models.get(pair), self.model_epochs.get(pair))
        else {
            let i = match choose_version(&self.installation_epochs, t, VersionPolicy::Nearest) {
                Some(VersionChoice::One(i)) => i,
                _ => return Err(CompensationError::NoInstallation),
            };
            let entry = &self.installations[i];
            let initial = entry.attitude.initial(pair, q_first, q_second)?;
            return Ok(Compensated {
                r_j2000_from_body: initial,
                r_j2000_from_body_initial: initial,
                lfe_arcsec: YawRollPitch::default(),
                model_version: None,
                installation_version: &entry.version.id,
                blend: None,
                absolute: None,
            });
        };
        let single = |i: usize| -> Result<Compensated<'_>, CompensationError> {
            let model: &ModelVersion = &models[i];
            let entry = self.installation_of(model)?;
            let initial = entry.attitude.initial(pair, q_first, q_second)?;
            let lfe = model.model.eval(arg_lat_deg);
            Ok(Compensated {
                r_j2000_from_body: compensate(&initial, lfe),
                r_j2000_from_body_initial: initial,
                lfe_arcsec: lfe,
                model_version: Some(&model.id),
                installation_version: &entry.version.id,
                blend: None,
                absolute: None,
            })
        };
        match choose_version(epochs, t, policy).ok_or(CompensationError::NoModel(pair))? {
            VersionChoice::One(i) => single(i),
            VersionChoice::Blend {
                earlier,
                later,
                weight_later: w,
            } => {
                let (a, b) = (single(earlier)?, single(later)?);
                let slerp = |x: &Rotation3<f64>, y: &Rotation3<f64>| {
                    UnitQuaternion::from_rotation_matrix(x)
                        .slerp(&UnitQuaternion::from_rotation_matrix(y), w)
                        .to_rotation_matrix()
                };
                let mix = |x: f64, y: f64| (1.0 - w) * x + w * y;
                let nearer = if w > 0.5 { &b } else { &a };
                Ok(Compensated {
                    r_j2000_from_body: slerp(&a.r_j2000_from_body, &b.r_j2000_from_body),
                    r_j2000_from_body_initial: slerp(
                        &a.r_j2000_from_body_initial,
                        &b.r_j2000_from_body_initial,
                    ),
                    lfe_arcsec: YawRollPitch {
                        yaw: mix(a.lfe_arcsec.yaw, b.lfe_arcsec.yaw),
                        roll: mix(a.lfe_arcsec.roll, b.lfe_arcsec.roll),
                        pitch: mix(a.lfe_arcsec.pitch, b.lfe_arcsec.pitch),
                    },
                    model_version: nearer.model_version,
                    installation_version: nearer.installation_version,
                    blend: Some([(&models[earlier].id, 1.0 - w), (&models[later].id, w)]),
                    absolute: None,
                })
            }
        }
    }
}

/// The shared, refreshable catalog.
#[derive(Debug)]
pub struct Catalog {
    snapshot: RwLock<Arc<CatalogSnapshot>>,
    /// The store's versions stamp the snapshot was built at.
    stamp: RwLock<Option<String>>,
    /// One refresh at a time: an older reload finishing after a newer one would otherwise
    /// swap the older versions back in until the next refresh.
    refreshing: tokio::sync::Mutex<()>,
    solver: PairSolver,
}

impl Catalog {
    pub fn new(solver: PairSolver) -> Self {
        Self {
            snapshot: RwLock::new(Arc::new(CatalogSnapshot::default())),
            stamp: RwLock::new(None),
            refreshing: tokio::sync::Mutex::new(()),
            solver,
        }
    }

    pub fn snapshot(&self) -> Arc<CatalogSnapshot> {
        Arc::clone(&self.snapshot.read().unwrap_or_else(|e| e.into_inner()))
    }

    /// Reload every version from the store and swap the snapshot in, unless the
    /// store's versions stamp shows nothing changed. Returns whether it reloaded.
    pub async fn refresh(&self, store: &dyn Store) -> Result<bool, StoreError> {
        let _one_at_a_time = self.refreshing.lock().await;
        let stamp = store.versions_stamp().await?;
        if self
            .stamp
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .as_ref()
            == Some(&stamp)
        {
            return Ok(false);
        }
        let (models, installations) = (store.models(None).await?, store.installations().await?);
        let (absolute, events) = (
            store.absolute_versions().await?,
            store.version_events().await?,
        );
        let snapshot = CatalogSnapshot::build(models, installations, absolute, events, self.solver)
            .map_err(|e| StoreError::Corrupt(format!("stored installation: {e}")))?;
        *self.snapshot.write().unwrap_or_else(|e| e.into_inner()) = Arc::new(snapshot);
        *self.stamp.write().unwrap_or_else(|e| e.into_inner()) = Some(stamp);
        Ok(true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::calibration::ModelFamily;
    use crate::domain::model::{FourierConfig, PiecewiseFourier, SpatialModel};
    use crate::domain::simulator::{Simulator, SimulatorConfig};

    fn day(d: u8) -> Instant {
        Instant::from_utc(2022, 1, d, 12, 0, 0, 0).unwrap()
    }

    /// A model that is `yaw_arcsec` everywhere.
    fn constant_model(yaw_arcsec: f64) -> SpatialModel {
        let u: Vec<f64> = (0..3600).map(|k| k as f64 * 0.1).collect();
        let values = vec![
            YawRollPitch {
                yaw: yaw_arcsec,
                roll: 0.0,
                pitch: 0.0
            };
            u.len()
        ];
        let config = FourierConfig {
            segments: 4,
            harmonics: 1,
            ..FourierConfig::default()
        };
        SpatialModel::PiecewiseFourier(PiecewiseFourier::fit(&u, &values, &config).unwrap())
    }

    // Model versions m1, m2 and installation versions i1, i2 (ids of different kinds).
    const M1: &str = "11";
    const M2: &str = "12";
    const I1: &str = "21";
    const I2: &str = "22";

    /// A version id as a client reads it.
    fn text(id: Option<&impl std::fmt::Display>) -> Option<String> {
        id.map(ToString::to_string)
    }

    type Fixture = (
        Vec<ModelVersion>,
        Vec<InstallationVersion>,
        UnitQuaternion<f64>,
        UnitQuaternion<f64>,
    );

    fn snapshot() -> (VersionView, UnitQuaternion<f64>, UnitQuaternion<f64>) {
        let (models, installations, q1, q2) = versions();
        let view = VersionView::build(models, installations, PairSolver::Symmetric).unwrap();
        (view, q1, q2)
    }

    /// Models m1 (day 1, 10″) and m2 (day 2, 20″) of ss12 with installations i1 and i2, all
    /// active, and the quaternions of ss1 and ss2 on day 1.
    fn versions() -> Fixture {
        let simulator = Simulator::new(SimulatorConfig::default()).unwrap();
        let installation = |id: &str, epoch| InstallationVersion {
            id: id.parse().unwrap(),
            epoch,
            window_start: epoch,
            window_end: epoch,
            q_body_from_sensor: simulator.true_installations(),
            correction_arcsec: Default::default(),
            created_at: epoch,
            status: VersionStatus::Active,
            checks: Vec::new(),
        };
        let model = |id: &str, pair, epoch, yaw, installation_id: &str| {
            let m = constant_model(yaw);
            ModelVersion {
                id: id.parse().unwrap(),
                pair,
                epoch,
                window_start: epoch,
                window_end: epoch,
                segments: 4,
                harmonics: 1,
                family: ModelFamily::PiecewiseFourier,
                residual_arcsec: *m.fit_residuals(),
                fourier_residual_arcsec: *m.fit_residuals(),
                fourier: m.clone(),
                model: m,
                installation_id: installation_id.parse().unwrap(),
                created_at: epoch,
                status: VersionStatus::Active,
                checks: Vec::new(),
            }
        };
        let models = vec![
            model(M2, Pair::Ss12, day(2), 20.0, I2),
            model(M1, Pair::Ss12, day(1), 10.0, I1),
        ];
        let installations = vec![installation(I1, day(1)), installation(I2, day(2))];
        let e = &simulator.run(day(1), 1.0).truth[0];
        let q1 = simulator.noise_free_q_j2000_from_sensor(e, crate::domain::Sensor::Ss1);
        let q2 = simulator.noise_free_q_j2000_from_sensor(e, crate::domain::Sensor::Ss2);
        (models, installations, q1, q2)
    }

    #[test]
    fn the_active_view_skips_rejected_versions_pins_serve_them_and_as_of_replays_the_log() {
        let (mut models, installations, q1, q2) = versions();
        models[0].status = VersionStatus::Rejected; // m2
        let event = |hour: u8, id: &str, to| StatusEvent {
            at: Instant::from_utc(2022, 1, 3, hour, 0, 0, 0).unwrap(),
            kind: VersionKind::Model,
            version: id.parse().unwrap(),
            from: None,
            to,
            route: "test".into(),
            reason: String::new(),
        };
        // m1 active from 01:00 on day 3, m2 rejected at 02:00 and activated by hand at 04:00.
        let events = vec![
            event(1, M1, VersionStatus::Active),
            event(2, M2, VersionStatus::Rejected),
            event(4, M2, VersionStatus::Active),
        ];
        let catalog = CatalogSnapshot::build(
            models,
            installations,
            Vec::new(),
            events,
            PairSolver::Symmetric,
        )
        .unwrap();
        assert_eq!(catalog.model_count, 1);
        let serving = |selection| {
            let view = catalog.view(selection).unwrap();
            let c = view
                .compensate(Pair::Ss12, day(2), &q1, &q2, 45.0, VersionPolicy::Nearest)
                .unwrap();
            (text(c.model_version), c.installation_version.to_string())
        };
        let m1 = (Some(M1.to_owned()), I1.to_owned());
        let m2 = (Some(M2.to_owned()), I2.to_owned());
        assert_eq!(serving(Selection::Active), m1);
        let pinned = Selection::Pinned {
            model: Some(M2.parse().unwrap()),
            absolute: None,
        };
        assert_eq!(serving(pinned), m2);
        let as_of = |hour| Selection::AsOf(Instant::from_utc(2022, 1, 3, hour, 0, 0, 0).unwrap());
        assert_eq!(serving(as_of(3)), m1);
        assert_eq!(serving(as_of(5)), m2);
        assert!(
            catalog
                .view(as_of(0))
                .unwrap()
                .nearest_model(Pair::Ss12, day(2))
                .is_none()
        );
        let unknown: ModelId = "999".parse().unwrap();
        assert_eq!(
            catalog
                .view(Selection::Pinned {
                    model: Some(unknown),
                    absolute: None
                })
                .err(),
            Some(SelectionError::UnknownModel(unknown))
        );
    }

    #[test]
    fn nearest_version_names_its_model_and_installation() {
        let (s, q1, q2) = snapshot();
        let t = Instant::from_utc(2022, 1, 1, 18, 0, 0, 0).unwrap();
        let c = s
            .compensate(Pair::Ss12, t, &q1, &q2, 45.0, VersionPolicy::Nearest)
            .unwrap();
        assert_eq!(text(c.model_version).as_deref(), Some(M1));
        assert_eq!(c.installation_version.to_string(), I1);
        assert!((c.lfe_arcsec.yaw - 10.0).abs() < 1e-6);
        // Eq (14): compensated = initial · R_LFE.
        let expected = c.r_j2000_from_body_initial * c.lfe_arcsec.to_rotation();
        assert!((c.r_j2000_from_body.matrix() - expected.matrix()).norm() < 1e-12);
    }

    #[test]
    fn interpolation_blends_the_bracketing_versions() {
        let (s, q1, q2) = snapshot();
        let t = Instant::from_utc(2022, 1, 1, 18, 0, 0, 0).unwrap(); // a quarter of the way
        let c = s
            .compensate(Pair::Ss12, t, &q1, &q2, 45.0, VersionPolicy::Interpolate)
            .unwrap();
        assert!((c.lfe_arcsec.yaw - 12.5).abs() < 1e-6, "{:?}", c.lfe_arcsec);
        let blend = c.blend.unwrap();
        assert_eq!(
            (blend[0].0.to_string(), blend[1].0.to_string()),
            (M1.to_owned(), M2.to_owned())
        );
        assert!((blend[1].1 - 0.25).abs() < 1e-12);
        assert_eq!(text(c.model_version).as_deref(), Some(M1));
    }

    #[test]
    fn the_reference_pair_passes_through_and_missing_models_are_named() {
        let (s, q1, q2) = snapshot();
        let c = s
            .compensate(Pair::Ss23, day(2), &q1, &q2, 10.0, VersionPolicy::Nearest)
            .unwrap();
        assert_eq!(c.r_j2000_from_body, c.r_j2000_from_body_initial);
        assert_eq!(
            (text(c.model_version), c.installation_version.to_string()),
            (None, I2.to_owned())
        );
        assert_eq!(
            s.compensate(Pair::Ss13, day(2), &q1, &q2, 10.0, VersionPolicy::Nearest),
            Err(CompensationError::NoModel(Pair::Ss13))
        );
        assert_eq!(
            VersionView::default().compensate(
                Pair::Ss23,
                day(1),
                &q1,
                &q2,
                0.0,
                VersionPolicy::Nearest
            ),
            Err(CompensationError::NoInstallation)
        );
    }
}
