//! The life of a version (CONTRACT "Reproducible answers"): its status, the quality gates a
//! recalibration runs before its versions may serve, and which versions were active when.
//!
//! A job stores its versions as [`VersionStatus::Candidate`] with the gates' [`Check`]s, then
//! moves them to `rejected` when a check failed, or to `active`. Operators activate and retire
//! versions by hand. Every move is a [`StatusEvent`]; the events alone say what served at any
//! past time, which is how `as_of` answers are reproduced.

use serde::{Deserialize, Serialize};

use super::Instant;
use super::calibration::HeldOutScore;
use super::model::SpatialModel;

/// Where a version stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VersionStatus {
    /// Stored, gates passed, waiting for an operator (`[gates] auto_activate = false`).
    Candidate,
    /// Serves requests that do not pin a version.
    Active,
    /// Failed a quality gate: served only when pinned.
    Rejected,
    /// Taken out of service by an operator: served only when pinned.
    Retired,
}

impl VersionStatus {
    pub const ALL: [VersionStatus; 4] = [
        VersionStatus::Candidate,
        VersionStatus::Active,
        VersionStatus::Rejected,
        VersionStatus::Retired,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            VersionStatus::Candidate => "candidate",
            VersionStatus::Active => "active",
            VersionStatus::Rejected => "rejected",
            VersionStatus::Retired => "retired",
        }
    }

    /// Whether an operator may move a version from `self` to `to`: any version not active
    /// may be activated (a rejected one too: the operator overrides the gate, with a reason
    /// in the log), and a serving or waiting one may be retired.
    pub fn may_become(self, to: VersionStatus) -> bool {
        use VersionStatus::{Active, Candidate, Rejected, Retired};
        match to {
            Active => self != Active,
            Retired => matches!(self, Active | Candidate),
            Candidate | Rejected => false,
        }
    }
}

impl std::fmt::Display for VersionStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for VersionStatus {
    type Err = super::Error;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|status| status.as_str() == s)
            .ok_or_else(|| super::Error::UnknownName {
                what: "version status",
                name: s.to_owned(),
            })
    }
}

/// The three kinds of version a calibration stores.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VersionKind {
    Installation,
    Model,
    Absolute,
}

impl VersionKind {
    pub const ALL: [VersionKind; 3] = [
        VersionKind::Installation,
        VersionKind::Model,
        VersionKind::Absolute,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            VersionKind::Installation => "installation",
            VersionKind::Model => "model",
            VersionKind::Absolute => "absolute",
        }
    }
}

impl std::fmt::Display for VersionKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for VersionKind {
    type Err = super::Error;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|kind| kind.as_str() == s)
            .ok_or_else(|| super::Error::UnknownName {
                what: "version kind",
                name: s.to_owned(),
            })
    }
}

/// One status change of one version, as the action log keeps it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatusEvent {
    pub at: Instant,
    pub kind: VersionKind,
    /// The version's id as stored (each kind numbers its own).
    pub version: i64,
    /// `None` when the version was stored by this event.
    pub from: Option<VersionStatus>,
    pub to: VersionStatus,
    /// What made the change: `job 17`, `POST /v1/admin/models/3/activate`, `migration 0006`.
    pub route: String,
    pub reason: String,
}

/// Whether, by `events` (any order, any versions), version `version` of `kind` was active at
/// `at`: its last change at or before `at` made it active.
pub fn was_active_at(events: &[StatusEvent], kind: VersionKind, version: i64, at: Instant) -> bool {
    events
        .iter()
        .filter(|e| e.kind == kind && e.version == version && e.at <= at)
        .max_by_key(|e| e.at)
        .is_some_and(|e| e.to == VersionStatus::Active)
}

/// The result of one quality gate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Check {
    /// `coverage`, `residual`, `change` or `validation`, with the pair where there is one.
    pub name: String,
    /// What was measured, in `unit`.
    pub value: f64,
    pub limit: f64,
    pub unit: String,
    pub passed: bool,
    /// One sentence a reader of `/v1/models` understands without the code.
    pub reason: String,
}

impl Check {
    /// A check that passes when `value <= limit`.
    fn at_most(name: String, value: f64, limit: f64, unit: &str, what: &str) -> Self {
        let passed = value <= limit;
        let verdict = if passed { "within" } else { "over" };
        Self {
            reason: format!("{what}: {value:.3} {unit}, {verdict} the limit of {limit} {unit}"),
            name,
            value,
            limit,
            unit: unit.to_owned(),
            passed,
        }
    }
}

/// The gates' limits (`[gates]` in the config).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GateLimits {
    /// The widest arc of u with no LFE row, degrees.
    pub max_u_gap_deg: f64,
    /// The fit's residual RMS on any axis, arcsec.
    pub max_residual_rms_arcsec: f64,
    /// A change from the active version at the same u above this (any axis, arcsec) must be
    /// backed by the window's data ([`change_check`]); below it, it is only reported.
    pub max_change_arcsec: f64,
    /// RMS ground error of the window's control points with the new versions over that with
    /// the active ones (1.05: not worse by more than 5 %, which the fit's own noise can be).
    pub max_validation_ratio: f64,
}

impl Default for GateLimits {
    fn default() -> Self {
        Self {
            max_u_gap_deg: 30.0,
            max_residual_rms_arcsec: 2.0,
            max_change_arcsec: 5.0,
            max_validation_ratio: 1.05,
        }
    }
}

/// The widest arc of the circle of u (degrees, any range) that holds none of `arg_lat_deg`,
/// wrap-around included; 360 when there are none.
///
/// ```
/// use alfe::domain::lifecycle::widest_u_gap_deg;
/// assert_eq!(widest_u_gap_deg(&[10.0, 20.0, 350.0]), 330.0);
/// assert_eq!(widest_u_gap_deg(&[0.0, 90.0, 180.0, 270.0]), 90.0);
/// assert_eq!(widest_u_gap_deg(&[]), 360.0);
/// ```
pub fn widest_u_gap_deg(arg_lat_deg: &[f64]) -> f64 {
    let mut u: Vec<f64> = arg_lat_deg
        .iter()
        .filter(|u| u.is_finite())
        .map(|u| u.rem_euclid(360.0))
        .collect();
    if u.is_empty() {
        return 360.0;
    }
    u.sort_by(f64::total_cmp);
    let wrap = u[0] + 360.0 - u[u.len() - 1];
    u.windows(2).map(|w| w[1] - w[0]).fold(wrap, f64::max)
}

/// The coverage gate: the widest arc of u the fit had no LFE row in. Both non-reference
/// pairs are fitted to the same rows (a row needs all three sensors), so one check
/// covers both.
pub fn coverage_check(arg_lat_deg: &[f64], limits: &GateLimits) -> Check {
    Check::at_most(
        "coverage".into(),
        widest_u_gap_deg(arg_lat_deg),
        limits.max_u_gap_deg,
        "deg",
        "widest arc of u without LFE data",
    )
}

/// The residual gate of one pair's fit: its worst axis RMS.
pub fn residual_check(pair: &str, rms_arcsec: [f64; 3], limits: &GateLimits) -> Check {
    Check::at_most(
        format!("residual {pair}"),
        rms_arcsec.into_iter().fold(0.0, f64::max),
        limits.max_residual_rms_arcsec,
        "arcsec",
        "largest residual RMS of the fit",
    )
}

/// What a window's data says of a pair's new version against the active one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChangeEvidence {
    /// The active model's id.
    pub active: i64,
    /// The largest |new − active| over any axis at the same u, arcsec ([`max_change_arcsec`]).
    pub max_change_arcsec: f64,
    /// Both models on the window's held-out LFE epochs.
    pub held_out: HeldOutScore,
}

/// The change gate of one pair. The change is always reported; it rejects only when it is
/// over `max_change_arcsec` *and* the window's own data does not support the new version
/// better than the active one: its held-out LFE epochs predicted no better by the new model,
/// or (where the window has control points) its points geolocated worse with the new
/// versions. The LFE moves with the season, so after a gap of weeks a large change that the
/// data backs is the calibration working, not a fault (CONTRACT, the gates paragraph).
pub fn change_check(
    pair: &str,
    evidence: &ChangeEvidence,
    points: Option<&Validation>,
    limits: &GateLimits,
) -> Check {
    let held_out = &evidence.held_out;
    let points_agree = points.is_none_or(|v| v.new_rms_m <= v.active_rms_m);
    let supported = held_out.favours_new() && points_agree;
    let mut check = Check::at_most(
        format!("change {pair}"),
        evidence.max_change_arcsec,
        limits.max_change_arcsec,
        "arcsec",
        &format!(
            "largest change from active model {} at the same u",
            evidence.active
        ),
    );
    let mut data = format!(
        "held-out LFE RMS {:.3} arcsec with the new version against {:.3} with the active one \
         ({} epochs)",
        held_out.new_rms_arcsec, held_out.other_rms_arcsec, held_out.epochs
    );
    if let Some(v) = points {
        data.push_str(&format!(
            ", control points {:.2} m against {:.2} m ({} points)",
            v.new_rms_m, v.active_rms_m, v.points
        ));
    }
    if !check.passed {
        check.passed = supported;
        let verdict = if supported {
            "the window's data supports it"
        } else {
            "the window's data does not support it"
        };
        check.reason = format!("{}; {verdict}: {data}", check.reason);
    } else {
        check.reason = format!("{}; {data}", check.reason);
    }
    check
}

/// The largest |a − b| of two models over a 1° grid of u, on any axis, arcsec.
pub fn max_change_arcsec(a: &SpatialModel, b: &SpatialModel) -> f64 {
    (0..360)
        .map(|k| {
            let (x, y) = (a.eval(f64::from(k)), b.eval(f64::from(k)));
            (x.yaw - y.yaw)
                .abs()
                .max((x.roll - y.roll).abs())
                .max((x.pitch - y.pitch).abs())
        })
        .fold(0.0, f64::max)
}

/// The window's control points geolocated with the new and with the active relative
/// compensation, as ground errors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Validation {
    /// RMS ground error with the new versions, m.
    pub new_rms_m: f64,
    /// RMS ground error with the active versions, m.
    pub active_rms_m: f64,
    /// Points compared.
    pub points: usize,
    /// Points left out as gross mismatches (see [`compare_errors`]).
    pub left_out: usize,
}

/// Points whose error exceeds this many times the median error are gross mismatches of
/// the reference imagery, not attitude: they are left out of both RMS values.
pub const GROSS_ERROR_FACTOR: f64 = 5.0;

/// Compare each point's ground error (m) with the new versions and with the active ones,
/// `(new, active)`; `None` when no point can be compared. A gross mismatch would add the
/// same large error to both sides and pull the ratio to 1, so points whose larger error
/// exceeds [`GROSS_ERROR_FACTOR`] × the median of the larger errors are left out.
///
/// ```
/// use alfe::domain::lifecycle::compare_errors;
/// let errors = [(3.0, 4.0), (3.0, 4.0), (3.0, 4.0), (900.0, 900.0)];
/// let v = compare_errors(&errors).unwrap();
/// assert_eq!((v.new_rms_m, v.active_rms_m, v.points, v.left_out), (3.0, 4.0, 3, 1));
/// ```
pub fn compare_errors(errors_m: &[(f64, f64)]) -> Option<Validation> {
    let finite: Vec<(f64, f64)> = errors_m
        .iter()
        .copied()
        .filter(|(a, b)| a.is_finite() && b.is_finite())
        .collect();
    let mut larger: Vec<f64> = finite.iter().map(|(a, b)| a.max(*b)).collect();
    if larger.is_empty() {
        return None;
    }
    larger.sort_by(f64::total_cmp);
    let cutoff = GROSS_ERROR_FACTOR * larger[larger.len() / 2];
    let kept: Vec<&(f64, f64)> = finite.iter().filter(|(a, b)| a.max(*b) <= cutoff).collect();
    let rms = |pick: fn(&(f64, f64)) -> f64| {
        (kept.iter().map(|e| pick(e).powi(2)).sum::<f64>() / kept.len() as f64).sqrt()
    };
    Some(Validation {
        new_rms_m: rms(|e| e.0),
        active_rms_m: rms(|e| e.1),
        points: kept.len(),
        left_out: finite.len() - kept.len(),
    })
}

/// The validation gate: the new versions must not geolocate the window's control points
/// worse than the active ones (relative compensation on both sides: the job's absolute
/// correction is fitted to these very points, so it cannot be judged on them).
pub fn validation_check(validation: &Validation, limits: &GateLimits) -> Check {
    let ratio = validation.new_rms_m / validation.active_rms_m;
    let mut check = Check::at_most(
        "validation".into(),
        ratio,
        limits.max_validation_ratio,
        "×",
        "RMS ground error on the window's control points, new over active",
    );
    check.reason = format!(
        "{} (new {:.2} m, active {:.2} m, {} points, {} gross mismatches left out)",
        check.reason,
        validation.new_rms_m,
        validation.active_rms_m,
        validation.points,
        validation.left_out
    );
    check
}

/// The status a job gives its versions after the gates.
pub fn status_after_gates(checks: &[Check], auto_activate: bool) -> VersionStatus {
    if checks.iter().any(|c| !c.passed) {
        VersionStatus::Rejected
    } else if auto_activate {
        VersionStatus::Active
    } else {
        VersionStatus::Candidate
    }
}

/// What the action log says about a job's verdict.
pub fn verdict(checks: &[Check]) -> String {
    let failed: Vec<&str> = checks
        .iter()
        .filter(|c| !c.passed)
        .map(|c| c.reason.as_str())
        .collect();
    if failed.is_empty() {
        format!("passed {} quality checks", checks.len())
    } else {
        format!("failed: {}", failed.join("; "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(hour: u8) -> Instant {
        Instant::from_utc(2022, 1, 1, hour, 0, 0, 0).unwrap()
    }

    fn event(hour: u8, version: i64, to: VersionStatus) -> StatusEvent {
        StatusEvent {
            at: at(hour),
            kind: VersionKind::Model,
            version,
            from: None,
            to,
            route: "test".into(),
            reason: String::new(),
        }
    }

    #[test]
    fn activity_at_a_time_follows_the_last_change_before_it() {
        let events = [
            event(1, 7, VersionStatus::Candidate),
            event(3, 7, VersionStatus::Active),
            event(5, 7, VersionStatus::Retired),
            event(2, 8, VersionStatus::Active),
        ];
        let active = |hour, version| was_active_at(&events, VersionKind::Model, version, at(hour));
        assert!(!active(0, 7), "before it was stored");
        assert!(!active(2, 7), "a candidate");
        assert!(active(3, 7) && active(4, 7), "from its activation");
        assert!(!active(6, 7), "after its retirement");
        assert!(active(6, 8));
        assert!(!was_active_at(&events, VersionKind::Absolute, 8, at(6)));
    }

    #[test]
    fn operators_activate_anything_inactive_and_retire_what_serves_or_waits() {
        use VersionStatus::*;
        let allowed: Vec<(VersionStatus, VersionStatus)> = VersionStatus::ALL
            .into_iter()
            .flat_map(|from| VersionStatus::ALL.map(|to| (from, to)))
            .filter(|(from, to)| from.may_become(*to))
            .collect();
        assert_eq!(
            allowed,
            [
                (Candidate, Active),
                (Candidate, Retired),
                (Active, Retired),
                (Rejected, Active),
                (Retired, Active),
            ]
        );
    }

    #[test]
    fn a_gap_in_u_of_150_degrees_fails_the_coverage_gate() {
        // Rows every 0.5° except over [100°, 250°].
        let u: Vec<f64> = (0..720)
            .map(|k| k as f64 * 0.5)
            .filter(|u| !(100.0..=250.0).contains(u))
            .collect();
        let check = coverage_check(&u, &GateLimits::default());
        assert!((check.value - 151.0).abs() < 1e-9, "{check:?}");
        assert!(!check.passed);
        assert!(check.reason.contains("over the limit"), "{}", check.reason);
        let full: Vec<f64> = (0..720).map(|k| k as f64 * 0.5).collect();
        assert!(coverage_check(&full, &GateLimits::default()).passed);
    }

    #[test]
    fn any_failed_check_rejects_and_passing_ones_activate_when_configured() {
        let limits = GateLimits::default();
        let good = residual_check("ss12", [0.1, 0.2, 0.3], &limits);
        let bad = residual_check("ss13", [0.1, 9.0, 0.3], &limits);
        assert!(good.passed && !bad.passed);
        assert_eq!(bad.value, 9.0);
        assert_eq!(
            status_after_gates(&[good.clone(), bad.clone()], true),
            VersionStatus::Rejected
        );
        assert_eq!(
            status_after_gates(std::slice::from_ref(&good), true),
            VersionStatus::Active
        );
        assert_eq!(
            status_after_gates(std::slice::from_ref(&good), false),
            VersionStatus::Candidate
        );
        assert_eq!(
            verdict(std::slice::from_ref(&good)),
            "passed 1 quality checks"
        );
        assert_eq!(
            verdict(&[good, bad]),
            "failed: largest residual RMS of the fit: 9.000 arcsec, over the limit of 2 arcsec"
        );
    }

    #[test]
    fn validation_compares_new_against_active() {
        let limits = GateLimits::default();
        let validation = |new: f64, active: f64| {
            compare_errors(&[(new, active), (new, active)]).expect("two points")
        };
        assert!(validation_check(&validation(9.0, 10.0), &limits).passed);
        let worse = validation_check(&validation(12.0, 10.0), &limits);
        assert!(!worse.passed && (worse.value - 1.2).abs() < 1e-12);
        assert!(
            worse
                .reason
                .contains("new 12.00 m, active 10.00 m, 2 points"),
            "{}",
            worse.reason
        );
        assert_eq!(compare_errors(&[(f64::NAN, 1.0)]), None);
    }

    fn evidence(change: f64, new: f64, active: f64) -> ChangeEvidence {
        ChangeEvidence {
            active: 3,
            max_change_arcsec: change,
            held_out: HeldOutScore {
                new_rms_arcsec: new,
                other_rms_arcsec: active,
                epochs: 5000,
            },
        }
    }

    #[test]
    fn a_large_change_passes_when_the_held_out_data_backs_it() {
        let limits = GateLimits::default();
        // After a gap of weeks: 9.8″ of change, and the window predicts far better with it.
        let backed = change_check("ss12", &evidence(9.8, 0.2, 7.5), None, &limits);
        assert!(backed.passed, "{backed:?}");
        assert_eq!(backed.value, 9.8);
        assert!(
            backed.reason.contains("the window's data supports it")
                && backed
                    .reason
                    .contains("0.200 arcsec with the new version against 7.500"),
            "{}",
            backed.reason
        );
        // The same change that its own window predicts worse with is rejected, naming the data.
        let unbacked = change_check("ss12", &evidence(9.8, 7.6, 7.5), None, &limits);
        assert!(!unbacked.passed);
        assert!(
            unbacked.reason.contains("does not support it"),
            "{}",
            unbacked.reason
        );
        // Control points that geolocate worse with the new versions withhold the support.
        let points = compare_errors(&[(12.0, 10.0), (12.0, 10.0)]).unwrap();
        let contradicted = change_check("ss13", &evidence(9.8, 0.2, 7.5), Some(&points), &limits);
        assert!(!contradicted.passed);
        assert!(
            contradicted
                .reason
                .contains("control points 12.00 m against 10.00 m (2 points)"),
            "{}",
            contradicted.reason
        );
        // A small change is only reported, whatever the scores.
        let small = change_check("ss13", &evidence(0.4, 0.3, 0.2), Some(&points), &limits);
        assert!(
            small.passed && small.reason.contains("within the limit"),
            "{small:?}"
        );
    }
}
