//! Time-sequential model versions (METHOD step 5).
//!
//! Every calibration is a version with an epoch. The paper compensates at t with the
//! version whose epoch is nearest t; alfe also offers a linear blend of the two
//! versions that bracket t, which removes the step at the midpoint between epochs
//! when the LFE drifts with season.

use super::Instant;

/// How a version is chosen for a time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VersionPolicy {
    /// The version whose epoch is nearest t (the paper).
    #[default]
    Nearest,
    /// Linear in time between the bracketing versions; the nearest one outside them.
    Interpolate,
}

/// Which versions (by index into the caller's list) serve a time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VersionChoice {
    One(usize),
    /// `(1 − weight_later)·earlier + weight_later·later`.
    Blend {
        earlier: usize,
        later: usize,
        weight_later: f64,
    },
}

/// Choose among versions whose epochs are sorted ascending; `None` when there are none.
/// A tie between two nearest epochs goes to the earlier one.
///
/// ```
/// use alfe::domain::versions::{choose_version, VersionChoice, VersionPolicy};
/// use alfe::domain::Instant;
/// let day = |d: u8| Instant::from_utc(2022, 1, d, 12, 0, 0, 0).unwrap();
/// let epochs = [day(1), day(2), day(3)];
/// let t = Instant::from_utc(2022, 1, 2, 18, 0, 0, 0).unwrap();
/// assert_eq!(choose_version(&epochs, t, VersionPolicy::Nearest), Some(VersionChoice::One(1)));
/// assert_eq!(
///     choose_version(&epochs, t, VersionPolicy::Interpolate),
///     Some(VersionChoice::Blend { earlier: 1, later: 2, weight_later: 0.25 })
/// );
/// ```
pub fn choose_version(
    epochs: &[Instant],
    t: Instant,
    policy: VersionPolicy,
) -> Option<VersionChoice> {
    let later = epochs.partition_point(|&e| e <= t);
    match (later.checked_sub(1), epochs.get(later)) {
        (None, None) => None,
        (None, Some(_)) => Some(VersionChoice::One(0)),
        (Some(earlier), None) => Some(VersionChoice::One(earlier)),
        (Some(earlier), Some(&next)) => {
            // Integer nanoseconds keep the weight exact for round times.
            let before = (t.tai_nanos() - epochs[earlier].tai_nanos()) as f64;
            let after = (next.tai_nanos() - t.tai_nanos()) as f64;
            Some(match policy {
                VersionPolicy::Nearest if after < before => VersionChoice::One(later),
                VersionPolicy::Nearest => VersionChoice::One(earlier),
                VersionPolicy::Interpolate if before == 0.0 => VersionChoice::One(earlier),
                VersionPolicy::Interpolate => VersionChoice::Blend {
                    earlier,
                    later,
                    weight_later: before / (before + after),
                },
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn day(d: u8, h: u8) -> Instant {
        Instant::from_utc(2022, 1, d, h, 0, 0, 0).unwrap()
    }

    #[test]
    fn nearest_epoch_with_ties_to_the_earlier() {
        let epochs = [day(1, 12), day(2, 12)];
        let pick = |t| choose_version(&epochs, t, VersionPolicy::Nearest);
        assert_eq!(pick(day(1, 0)), Some(VersionChoice::One(0)));
        assert_eq!(pick(day(2, 0)), Some(VersionChoice::One(0)));
        assert_eq!(pick(day(2, 1)), Some(VersionChoice::One(1)));
        assert_eq!(pick(day(9, 0)), Some(VersionChoice::One(1)));
        assert_eq!(choose_version(&[], day(1, 0), VersionPolicy::Nearest), None);
    }

    #[test]
    fn interpolation_blends_inside_and_holds_outside() {
        let epochs = [day(1, 12), day(2, 12)];
        let pick = |t| choose_version(&epochs, t, VersionPolicy::Interpolate);
        assert_eq!(pick(day(1, 0)), Some(VersionChoice::One(0)));
        assert_eq!(pick(day(1, 12)), Some(VersionChoice::One(0)));
        assert_eq!(
            pick(day(2, 6)),
            Some(VersionChoice::Blend {
                earlier: 0,
                later: 1,
                weight_later: 0.75
            })
        );
        assert_eq!(pick(day(3, 0)), Some(VersionChoice::One(1)));
    }
}
