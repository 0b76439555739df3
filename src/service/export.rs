//! The compensated attitude of one pair on a regular grid of epochs, from stored telemetry
//! (`GET /v1/attitude`, rendered as JSON, CSV or a CCSDS AEM by `http`).

use crate::app::App;
use crate::catalog::Selection;
use crate::domain::{Instant, Pair};
use crate::service::compensation::{Item, LoadError, Prepared};

/// A grid with more epochs than a request may hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("{count} epochs from {start} to {end} every {} s; at most {max} per request: \
         use a larger step_s or a shorter span", *.step_ns as f64 * 1e-9)]
pub struct GridTooLarge {
    pub count: i128,
    pub start: Instant,
    pub end: Instant,
    pub step_ns: i64,
    pub max: usize,
}

/// The epochs `start, start + step, …` up to `end` (`end` included when a whole number of
/// steps away), at most `max` of them. `step_ns` ≥ 1 and `end` ≥ `start`.
pub fn grid(
    start: Instant,
    end: Instant,
    step_ns: i64,
    max: usize,
) -> Result<Vec<Instant>, GridTooLarge> {
    let span = i128::from(end.tai_nanos()) - i128::from(start.tai_nanos());
    let count = span / i128::from(step_ns) + 1;
    if count > max as i128 {
        return Err(GridTooLarge {
            count,
            start,
            end,
            step_ns,
            max,
        });
    }
    Ok((0..count as i64)
        .map(|k| Instant::from_tai_nanos(start.tai_nanos() + k * step_ns))
        .collect())
}

/// Every epoch of `pair` ready to resolve ([`Prepared::resolve_all`]) from stored telemetry.
pub async fn attitude_series(
    app: &App,
    pair: Pair,
    epochs: &[Instant],
    selection: Selection,
) -> Result<Prepared, LoadError> {
    let items = epochs
        .iter()
        .map(|&t| Item::from_storage(pair, t))
        .collect();
    Prepared::load(app, items, selection).await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_grid_includes_start_and_an_end_on_a_step() {
        let t = |s: &str| s.parse::<Instant>().unwrap();
        let epochs = grid(
            t("2022-01-01T00:00:00Z"),
            t("2022-01-01T00:00:01Z"),
            250_000_000,
            10,
        )
        .unwrap();
        assert_eq!(epochs.len(), 5);
        assert_eq!(epochs[4].to_string(), "2022-01-01T00:00:01Z");
        let epochs = grid(
            t("2022-01-01T00:00:00Z"),
            t("2022-01-01T00:00:00.9Z"),
            250_000_000,
            10,
        )
        .unwrap();
        assert_eq!(epochs.len(), 4);
        let too_many = grid(
            t("2022-01-01T00:00:00Z"),
            t("2022-01-02T00:00:00Z"),
            1_000_000_000,
            10,
        );
        assert_eq!(too_many.unwrap_err().count, 86_401);
    }
}
