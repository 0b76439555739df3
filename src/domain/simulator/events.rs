//! Sensor blinding windows and telemetry gaps.
//!
//! Both are drawn from counter-based random streams keyed by *what* they belong to (the
//! orbit number, the 12 h block since the reference epoch), never by the order a run
//! visits them, so any two runs agree wherever they overlap.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Length of a gap-schedule block: one telemetry gap per block.
pub const GAP_BLOCK_S: f64 = 43_200.0;
/// Shortest and longest telemetry gap, s.
pub const GAP_DURATION_S: (f64, f64) = (90.0, 180.0);

/// Centre of ss2's blinding window in u, degrees (ss3's is [`SS3_BLIND_CENTER_DEG`]).
pub const SS2_BLIND_CENTER_DEG: f64 = 40.0;
pub const SS3_BLIND_CENTER_DEG: f64 = 220.0;
/// How far a window's centre may move from its nominal place, degrees.
pub const BLIND_CENTER_JITTER_DEG: f64 = 5.0;
/// Narrowest and widest window, degrees of u.
pub const BLIND_WIDTH_DEG: (f64, f64) = (10.0, 20.0);
/// Share of orbits on which a sensor is blinded.
pub const BLIND_PROBABILITY: f64 = 0.5;

/// A stream of the keyed generator: the same `(key, stream)` always gives the same draws.
pub fn keyed_rng(key: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(key);
    rng.set_stream(stream);
    rng.set_word_pos(0);
    rng
}

/// A window of u in which a sensor reports invalid data, radians.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlindWindow {
    pub center_rad: f64,
    pub half_width_rad: f64,
}

impl BlindWindow {
    pub fn contains(&self, arg_lat_rad: f64) -> bool {
        let offset = (arg_lat_rad - self.center_rad + std::f64::consts::PI)
            .rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        offset.abs() < self.half_width_rad
    }
}

/// The blinding windows of ss2 and ss3 on one orbit (`None`: not blinded there).
pub fn blind_windows(key: u64, orbit_number: i64) -> [Option<BlindWindow>; 2] {
    let mut rng = keyed_rng(key, orbit_number as u64);
    [SS2_BLIND_CENTER_DEG, SS3_BLIND_CENTER_DEG].map(|nominal| {
        // Always draw all three numbers so one sensor's choice never shifts the other's.
        let blinded = rng.random_bool(BLIND_PROBABILITY);
        let center = nominal + rng.random_range(-BLIND_CENTER_JITTER_DEG..BLIND_CENTER_JITTER_DEG);
        let width = rng.random_range(BLIND_WIDTH_DEG.0..BLIND_WIDTH_DEG.1);
        blinded.then(|| BlindWindow {
            center_rad: center.to_radians(),
            half_width_rad: (0.5 * width).to_radians(),
        })
    })
}

/// One telemetry gap, `[start, end)` in TAI nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Gap {
    pub start_ns: i64,
    pub end_ns: i64,
}

/// The gap schedule: one gap of 90–180 s somewhere in every 12 h block since the
/// reference epoch, looked up with a one-block cache.
#[derive(Debug, Clone)]
pub struct GapSchedule {
    key: u64,
    reference_ns: i64,
    cached: Option<(i64, Gap)>,
}

impl GapSchedule {
    pub fn new(key: u64, reference_ns: i64) -> Self {
        Self {
            key,
            reference_ns,
            cached: None,
        }
    }

    /// The gap of block `block` (block 0 starts at the reference epoch).
    pub fn gap_of_block(&self, block: i64) -> Gap {
        let mut rng = keyed_rng(self.key, block as u64);
        let duration = rng.random_range(GAP_DURATION_S.0..GAP_DURATION_S.1);
        let offset = rng.random_range(0.0..GAP_BLOCK_S - GAP_DURATION_S.1);
        let start_ns = self.reference_ns + block * block_ns() + (offset * 1e9).round() as i64;
        Gap {
            start_ns,
            end_ns: start_ns + (duration * 1e9).round() as i64,
        }
    }

    /// Whether `t_ns` (TAI nanoseconds) falls inside a gap.
    pub fn contains(&mut self, t_ns: i64) -> bool {
        let block = (t_ns - self.reference_ns).div_euclid(block_ns());
        let gap = match self.cached {
            Some((b, gap)) if b == block => gap,
            _ => {
                let gap = self.gap_of_block(block);
                self.cached = Some((block, gap));
                gap
            }
        };
        (gap.start_ns..gap.end_ns).contains(&t_ns)
    }
}

fn block_ns() -> i64 {
    (GAP_BLOCK_S * 1e9) as i64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_wrap_and_stay_in_range() {
        let w = BlindWindow {
            center_rad: 0.05,
            half_width_rad: 0.1,
        };
        assert!(w.contains(std::f64::consts::TAU - 0.02));
        assert!(!w.contains(0.2));
        let mut blinded = 0;
        for orbit in -50..50 {
            for (i, w) in blind_windows(3, orbit).into_iter().enumerate() {
                let Some(w) = w else { continue };
                blinded += 1;
                let nominal = [SS2_BLIND_CENTER_DEG, SS3_BLIND_CENTER_DEG][i];
                assert!((w.center_rad.to_degrees() - nominal).abs() <= BLIND_CENTER_JITTER_DEG);
                let width = 2.0 * w.half_width_rad.to_degrees();
                assert!((BLIND_WIDTH_DEG.0..=BLIND_WIDTH_DEG.1).contains(&width));
            }
        }
        assert!((60..140).contains(&blinded), "{blinded}");
    }

    #[test]
    fn one_gap_per_block_of_the_right_length() {
        let mut schedule = GapSchedule::new(9, 1_000);
        for block in -3..10 {
            let gap = schedule.gap_of_block(block);
            let len = (gap.end_ns - gap.start_ns) as f64 * 1e-9;
            assert!((GAP_DURATION_S.0..=GAP_DURATION_S.1).contains(&len));
            let block_start = 1_000 + block * block_ns();
            assert!(gap.start_ns >= block_start && gap.end_ns <= block_start + block_ns());
            assert!(schedule.contains(gap.start_ns) && !schedule.contains(gap.end_ns));
        }
    }
}
