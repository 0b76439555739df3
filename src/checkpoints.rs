//! Simulated ground check points: where a pixel of the simulated camera truly lands,
//! from the simulator's true attitude and orbit. `alfe demo` and the geolocation tests
//! send them to `POST /v1/accuracy` to score the service's geolocation (METHOD step 8).
//!
//! The ground truth is the simulator's own ray trace ([`Simulator::true_ground_point`]),
//! not `domain::geolocation`: the code being scored must not make its own answer key.

use anyhow::Context;
use nalgebra::{Rotation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

use crate::domain::frames;
use crate::domain::geolocation::{Camera, LineGeometry};
use crate::domain::simulator::{EpochTruth, PushBroomOptics, Simulator};
use crate::domain::{Instant, Pair};
use crate::report::config_for;

/// One check point of `POST /v1/accuracy` (CONTRACT).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CheckPoint {
    pub t: Instant,
    pub sample: f64,
    pub ref_lat_deg: f64,
    pub ref_lon_deg: f64,
    pub ref_height_m: f64,
}

/// The camera the service is configured with for this simulator (the realised body frame).
pub fn camera_of(simulator: &Simulator) -> Camera {
    let c = config_for(simulator).satellite.camera;
    Camera {
        r_body_from_camera: simulator.q_body_from_camera().to_rotation_matrix(),
        focal_length_m: c.focal_length_m,
        pixel_pitch_m: c.pixel_pitch_m,
        samples: c.samples,
        center_sample: c.center_sample,
    }
}

/// The camera optics of the service's configuration for this simulator, for the
/// simulator's ray tracer (which uses its own true mounting).
pub fn optics_of(simulator: &Simulator) -> PushBroomOptics {
    let c = config_for(simulator).satellite.camera;
    PushBroomOptics {
        focal_length_m: c.focal_length_m,
        pixel_pitch_m: c.pixel_pitch_m,
        center_sample: c.center_sample,
    }
}

/// The true attitude in the realised body frame at any time (the epochs' truth only
/// exists at the star-sensor rate; inverse geolocation needs it in between).
pub fn true_attitude(simulator: &Simulator, t: Instant) -> UnitQuaternion<f64> {
    simulator.q_j2000_from_true_body(t) * simulator.q_realised_from_true().inverse()
}

/// The true geometry of the image line at `t` with attitude `q_j2000_from_body`.
pub fn true_line(simulator: &Simulator, t: Instant, q: UnitQuaternion<f64>) -> LineGeometry {
    let (position, velocity) = simulator.orbit_state(t);
    LineGeometry {
        r_wgs84_from_j2000: frames::r_wgs84_from_j2000(t, None),
        r_j2000_from_body: Rotation3::from(q),
        position_j2000_m: position,
        velocity_j2000_mps: velocity,
    }
}

/// The epochs at or after `from` that are not near a telemetry gap (the service has no
/// orbit within its interpolation limit there).
pub fn usable_epochs(truth: &[EpochTruth], from: Instant) -> Vec<&EpochTruth> {
    let near_gap = |i: usize| {
        i + 9 > truth.len() || truth[i.saturating_sub(8)..i + 9].iter().any(|e| e.in_gap)
    };
    (0..truth.len())
        .filter(|&i| truth[i].t >= from && !near_gap(i))
        .map(|i| &truth[i])
        .collect()
}

/// `count` check points for images taken in `pair`'s mode: spread evenly over the epochs
/// where both of its sensors are valid, at varied samples and terrain heights, each the
/// true ground point of that pixel.
pub fn check_points(
    simulator: &Simulator,
    epochs: &[&EpochTruth],
    pair: Pair,
    count: usize,
) -> anyhow::Result<Vec<CheckPoint>> {
    let samples = config_for(simulator).satellite.camera.samples as usize;
    let optics = optics_of(simulator);
    let (a, b) = pair.sensors();
    let valid: Vec<&EpochTruth> = epochs
        .iter()
        .copied()
        .filter(|e| *e.valid.get(a) && *e.valid.get(b))
        .collect();
    anyhow::ensure!(
        count > 0 && valid.len() >= count,
        "{pair}: {} usable epochs for {count} check points",
        valid.len()
    );
    let step = valid.len() / count;
    valid
        .iter()
        .step_by(step)
        .take(count)
        .enumerate()
        .map(|(k, e)| {
            let sample = ((k * 397) % samples) as f64 + 0.25;
            let height_m = ((k * 131) % 2000) as f64;
            let ground = simulator
                .true_ground_point(e.t, sample, height_m, &optics)
                .with_context(|| format!("{pair}: tracing the true ground point at {}", e.t))?;
            Ok(CheckPoint {
                t: e.t,
                sample,
                ref_lat_deg: ground.lat_deg,
                ref_lon_deg: ground.lon_deg,
                ref_height_m: ground.height_m,
            })
        })
        .collect()
}
