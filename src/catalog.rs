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
use crate::domain::rotation::YawRollPitch;
use crate::domain::versions::{VersionChoice, VersionPolicy, choose_version};
use crate::domain::{Error, Instant, Pair, PerModelPair};
use crate::storage::{InstallationVersion, ModelVersion, Store, StoreError};

/// An installation version with its pair geometries precomputed.
#[derive(Debug)]
pub struct InstallationEntry {
    pub version: InstallationVersion,
    pub attitude: PairAttitude,
}

/// One immutable view of every stored version.
#[derive(Debug, Default)]
pub struct CatalogSnapshot {
    /// Per non-reference pair, ascending by epoch.
    models: PerModelPair<Vec<Arc<ModelVersion>>>,
    model_epochs: PerModelPair<Vec<Instant>>,
    /// Ascending by epoch.
    installations: Vec<Arc<InstallationEntry>>,
    installation_epochs: Vec<Instant>,
    installations_by_id: HashMap<String, Arc<InstallationEntry>>,
    pub model_count: usize,
}

/// What compensation produced for one item.
#[derive(Debug, Clone, PartialEq)]
pub struct Compensated {
    pub r_j2000_from_body: Rotation3<f64>,
    pub r_j2000_from_body_initial: Rotation3<f64>,
    pub lfe_arcsec: YawRollPitch,
    /// The model version used (the nearer one when two are blended); `None` for ss23.
    pub model_version: Option<String>,
    pub installation_version: String,
    /// When two versions were blended: each one's id and weight.
    pub blend: Option<[(String, f64); 2]>,
}

/// Why an item could not be compensated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CompensationError {
    #[error("no model version for pair {0} yet: run a recalibration")]
    NoModel(Pair),
    #[error("no installation version yet: run a recalibration")]
    NoInstallation,
    #[error("model version {model} names installation {installation}, which is not stored")]
    MissingInstallation { model: String, installation: String },
    #[error(transparent)]
    Domain(#[from] Error),
}

impl CatalogSnapshot {
    pub fn build(
        models: Vec<ModelVersion>,
        installations: Vec<InstallationVersion>,
        solver: PairSolver,
    ) -> Result<Self, Error> {
        let mut snapshot = Self {
            model_count: models.len(),
            ..Self::default()
        };
        let mut entries = Vec::with_capacity(installations.len());
        for version in installations {
            let attitude = PairAttitude::new(&version.installations(), solver)?;
            entries.push(Arc::new(InstallationEntry { version, attitude }));
        }
        entries.sort_by_key(|e| e.version.epoch);
        snapshot.installation_epochs = entries.iter().map(|e| e.version.epoch).collect();
        snapshot.installations_by_id = entries
            .iter()
            .map(|e| (e.version.id.clone(), Arc::clone(e)))
            .collect();
        snapshot.installations = entries;
        let mut models = models;
        models.sort_by_key(|m| m.epoch);
        for model in models {
            let list = match model.pair {
                Pair::Ss12 => &mut snapshot.models.ss12,
                Pair::Ss13 => &mut snapshot.models.ss13,
                Pair::Ss23 => continue,
            };
            list.push(Arc::new(model));
        }
        snapshot.model_epochs = PerModelPair {
            ss12: snapshot.models.ss12.iter().map(|m| m.epoch).collect(),
            ss13: snapshot.models.ss13.iter().map(|m| m.epoch).collect(),
        };
        Ok(snapshot)
    }

    fn installation_of(
        &self,
        model: &ModelVersion,
    ) -> Result<&InstallationEntry, CompensationError> {
        self.installations_by_id
            .get(&model.installation_id)
            .map(Arc::as_ref)
            .ok_or_else(|| CompensationError::MissingInstallation {
                model: model.id.clone(),
                installation: model.installation_id.clone(),
            })
    }

    /// Eq (14) for one item: the pair's initial attitude from its two sensors'
    /// quaternions with the chosen version's installation, corrected by the chosen
    /// model at `arg_lat_deg`. ss23 passes through (nearest installation version).
    pub fn compensate(
        &self,
        pair: Pair,
        t: Instant,
        q_first: &UnitQuaternion<f64>,
        q_second: &UnitQuaternion<f64>,
        arg_lat_deg: f64,
        policy: VersionPolicy,
    ) -> Result<Compensated, CompensationError> {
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
                installation_version: entry.version.id.clone(),
                blend: None,
            });
        };
        let single = |model: &ModelVersion| -> Result<Compensated, CompensationError> {
            let entry = self.installation_of(model)?;
            let initial = entry.attitude.initial(pair, q_first, q_second)?;
            let lfe = model.model.eval(arg_lat_deg);
            Ok(Compensated {
                r_j2000_from_body: compensate(&initial, lfe),
                r_j2000_from_body_initial: initial,
                lfe_arcsec: lfe,
                model_version: Some(model.id.clone()),
                installation_version: entry.version.id.clone(),
                blend: None,
            })
        };
        match choose_version(epochs, t, policy).ok_or(CompensationError::NoModel(pair))? {
            VersionChoice::One(i) => single(&models[i]),
            VersionChoice::Blend {
                earlier,
                later,
                weight_later: w,
            } => {
                let (a, b) = (single(&models[earlier])?, single(&models[later])?);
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
                    model_version: nearer.model_version.clone(),
                    installation_version: nearer.installation_version.clone(),
                    blend: Some([
                        (models[earlier].id.clone(), 1.0 - w),
                        (models[later].id.clone(), w),
                    ]),
                })
            }
        }
    }
}

/// The shared, refreshable catalog.
#[derive(Debug)]
pub struct Catalog {
    snapshot: RwLock<Arc<CatalogSnapshot>>,
    solver: PairSolver,
}

impl Catalog {
    pub fn new(solver: PairSolver) -> Self {
        Self {
            snapshot: RwLock::new(Arc::new(CatalogSnapshot::default())),
            solver,
        }
    }

    pub fn snapshot(&self) -> Arc<CatalogSnapshot> {
        Arc::clone(&self.snapshot.read().unwrap_or_else(|e| e.into_inner()))
    }

    /// Reload every version from the store and swap the snapshot in.
    pub async fn refresh(&self, store: &dyn Store) -> Result<(), StoreError> {
        let (models, installations) = (store.models(None).await?, store.installations().await?);
        let snapshot = CatalogSnapshot::build(models, installations, self.solver)
            .map_err(|e| StoreError::Corrupt(format!("stored installation: {e}")))?;
        *self.snapshot.write().unwrap_or_else(|e| e.into_inner()) = Arc::new(snapshot);
        Ok(())
    }
}
