//! Operators' moves of a version's status (`POST /v1/admin/…/{id}/activate | retire`), each
//! written to the action log with its route and reason; the catalog is refreshed before the
//! answer, so what the answer says is what serves.

use crate::app::App;
use crate::domain::lifecycle::{StatusEvent, VersionKind, VersionStatus};
use crate::storage::{AbsoluteId, ModelId, StatusChange, StatusTransition, StoreError};

/// The version an operator names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    Model(ModelId),
    Absolute(AbsoluteId),
}

impl Target {
    fn kind_and_id(self) -> (VersionKind, i64) {
        match self {
            Target::Model(id) => (VersionKind::Model, id.get()),
            Target::Absolute(id) => (VersionKind::Absolute, id.get()),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum LifecycleError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("{kind} version {id} does not exist")]
    NotFound { kind: VersionKind, id: i64 },
    #[error("{kind} version {id} is {current}: it cannot become {to}")]
    Refused {
        kind: VersionKind,
        id: i64,
        current: VersionStatus,
        to: VersionStatus,
    },
}

/// What an operator's move did.
#[derive(Debug, Clone, PartialEq)]
pub struct Moved {
    /// The version's own change first, then any it carried along.
    pub events: Vec<StatusEvent>,
}

/// Move `target` to `to`. Activating a model also activates its installation when that is
/// not active (the reference pair passes through the active installations, and a model
/// serves with its own).
pub async fn change_status(
    app: &App,
    target: Target,
    to: VersionStatus,
    route: &str,
    reason: Option<&str>,
) -> Result<Moved, LifecycleError> {
    let (kind, id) = target.kind_and_id();
    let reason = reason
        .filter(|r| !r.trim().is_empty())
        .unwrap_or("no reason given")
        .to_owned();
    let mut changes = vec![StatusChange {
        kind,
        version: id,
        to,
        route: route.to_owned(),
        reason: reason.clone(),
    }];
    if let (Target::Model(model), VersionStatus::Active) = (target, to) {
        let model = app
            .store()
            .model(model)
            .await?
            .ok_or(LifecycleError::NotFound { kind, id })?;
        let installation = app.store().installation(model.installation_id).await?;
        if installation.is_some_and(|i| i.status != VersionStatus::Active) {
            changes.push(StatusChange {
                kind: VersionKind::Installation,
                version: model.installation_id.get(),
                to,
                route: route.to_owned(),
                reason: format!("model {} activated: {reason}", model.id),
            });
        }
    }
    let outcomes = app.store().change_statuses(&changes).await?;
    for (change, outcome) in changes.iter().zip(&outcomes) {
        match *outcome {
            StatusTransition::Changed { .. } => {}
            StatusTransition::NotFound => {
                return Err(LifecycleError::NotFound {
                    kind: change.kind,
                    id: change.version,
                });
            }
            StatusTransition::Refused { current } => {
                return Err(LifecycleError::Refused {
                    kind: change.kind,
                    id: change.version,
                    current,
                    to: change.to,
                });
            }
        }
    }
    app.catalog().refresh(app.store()).await?;
    app.notify_versions_changed();
    let events = app.store().version_events().await?;
    let moved = changes
        .iter()
        .filter_map(|change| {
            events
                .iter()
                .rev()
                .find(|e| e.kind == change.kind && e.version == change.version)
                .cloned()
        })
        .collect();
    tracing::info!(%kind, id, %to, route, %reason, "version status changed");
    Ok(Moved { events: moved })
}

/// The action log, newest first, at most `limit` entries.
pub async fn events(app: &App, limit: usize) -> Result<Vec<StatusEvent>, StoreError> {
    let mut events = app.store().version_events().await?;
    events.reverse();
    events.truncate(limit);
    Ok(events)
}
