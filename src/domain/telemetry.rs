//! Validated telemetry samples, as the core receives them.

use nalgebra::{UnitQuaternion, Vector3};

use super::{Instant, Sensor};

/// One star-sensor measurement: the sensor's attitude in J2000 at `t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StarSample {
    pub sensor: Sensor,
    pub t: Instant,
    pub q_j2000_from_sensor: UnitQuaternion<f64>,
    /// The sensor's own validity flag (false when blinded or tracking too few stars).
    pub valid: bool,
}

/// One orbit state vector in J2000 (GCRS axes), metres and metres per second.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrbitSample {
    pub t: Instant,
    pub position_m: Vector3<f64>,
    pub velocity_mps: Vector3<f64>,
}
