//! Validated telemetry samples, as the core receives them.

use nalgebra::{UnitQuaternion, Vector3};

use super::{Instant, PerSensor, Sensor};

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

/// Star-sensor telemetry joined on time: one row per epoch, one column per sensor.
///
/// A sensor absent at an epoch is stored as invalid, so every row answers
/// "which sensors can be used here" without searching.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AlignedTelemetry {
    pub t: Vec<Instant>,
    pub q_j2000_from_sensor: PerSensor<Vec<UnitQuaternion<f64>>>,
    pub valid: PerSensor<Vec<bool>>,
}

impl AlignedTelemetry {
    /// Join samples on exact timestamps (the sensors of one satellite share its clock).
    /// Samples may come in any order; of a repeated `(sensor, t)` the first valid one is kept.
    pub fn from_samples(samples: &[StarSample]) -> Self {
        let key = |s: &StarSample| (s.t, s.sensor);
        // Stores and the simulator deliver samples already in this order.
        if samples.is_sorted_by_key(key) {
            return Self::from_ordered(samples.iter());
        }
        let mut ordered: Vec<&StarSample> = samples.iter().collect();
        ordered.sort_by_key(|s| key(s));
        Self::from_ordered(ordered.into_iter())
    }

    fn from_ordered<'s>(samples: impl ExactSizeIterator<Item = &'s StarSample>) -> Self {
        // Three sensors a row, as a day at 4 Hz comes: reserved once, not grown by doubling.
        let rows = samples.len().div_ceil(Sensor::ALL.len());
        let mut out = Self {
            t: Vec::with_capacity(rows),
            q_j2000_from_sensor: PerSensor::from_fn(|_| Vec::with_capacity(rows)),
            valid: PerSensor::from_fn(|_| Vec::with_capacity(rows)),
        };
        for s in samples {
            if out.t.last() != Some(&s.t) {
                out.t.push(s.t);
                for sensor in Sensor::ALL {
                    out.q_j2000_from_sensor
                        .get_mut(sensor)
                        .push(UnitQuaternion::identity());
                    out.valid.get_mut(sensor).push(false);
                }
            }
            let row = out.t.len() - 1;
            let seen = &mut out.valid.get_mut(s.sensor)[row];
            if !*seen && s.valid {
                *seen = true;
                out.q_j2000_from_sensor.get_mut(s.sensor)[row] = s.q_j2000_from_sensor;
            }
        }
        out
    }

    pub fn len(&self) -> usize {
        self.t.len()
    }

    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// Whether all three sensors are valid at row `i`.
    pub fn all_valid(&self, i: usize) -> bool {
        self.valid.ss1[i] && self.valid.ss2[i] && self.valid.ss3[i]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(sensor: Sensor, secs: i64, valid: bool) -> StarSample {
        StarSample {
            sensor,
            t: Instant::from_tai_nanos(secs * 1_000_000_000),
            q_j2000_from_sensor: UnitQuaternion::from_euler_angles(secs as f64, 0.0, 0.0),
            valid,
        }
    }

    #[test]
    fn joins_out_of_order_samples_on_time() {
        let samples = [
            sample(Sensor::Ss3, 2, true),
            sample(Sensor::Ss1, 1, true),
            sample(Sensor::Ss2, 1, false),
            sample(Sensor::Ss3, 1, true),
            sample(Sensor::Ss1, 2, true),
            sample(Sensor::Ss2, 2, true),
        ];
        let a = AlignedTelemetry::from_samples(&samples);
        assert_eq!(a.len(), 2);
        assert!(!a.all_valid(0) && a.all_valid(1));
        assert!(!a.valid.ss2[0]);
        assert_eq!(a.q_j2000_from_sensor.ss3[1], samples[0].q_j2000_from_sensor);
    }
}
