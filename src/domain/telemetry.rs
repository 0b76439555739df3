//! Validated telemetry samples, as the core receives them.

use std::borrow::Cow;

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

/// Star-sensor telemetry joined on time: one row per epoch, one sample per sensor.
///
/// A row is three consecutive samples, ss1, ss2, ss3, of one `t`. Input that already
/// comes so (stores and the simulator deliver a window this way) is used as it is, not
/// copied: a day at 4 Hz is 37 MB that would be written, page by page, for nothing. Any
/// other input is joined into an owned copy of that layout, a sensor absent at an epoch
/// standing as an invalid sample, so every row answers "which sensors can be used here"
/// without searching.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AlignedTelemetry<'a> {
    rows: Cow<'a, [StarSample]>,
}

const SENSORS: usize = Sensor::ALL.len();

impl<'a> AlignedTelemetry<'a> {
    /// Join samples on exact timestamps (the sensors of one satellite share its clock).
    /// Samples may come in any order; of a repeated `(sensor, t)` the first valid one is kept.
    pub fn from_samples(samples: &'a [StarSample]) -> Self {
        if is_aligned(samples) {
            return Self {
                rows: Cow::Borrowed(samples),
            };
        }
        let key = |s: &StarSample| (s.t, s.sensor);
        let mut ordered: Vec<&StarSample> = samples.iter().collect();
        ordered.sort_by_key(|s| key(s));
        Self {
            rows: Cow::Owned(joined(ordered.into_iter())),
        }
    }
}

/// Whether `samples` are rows already: ss1, ss2, ss3 of one `t`, the rows' `t` increasing.
fn is_aligned(samples: &[StarSample]) -> bool {
    let (rows, rest) = samples.as_chunks::<SENSORS>();
    // One pass: a day is 50 MB, read from memory once here rather than twice.
    let mut previous_t = None;
    rest.is_empty()
        && rows.iter().all(|[s1, s2, s3]| {
            let in_order = previous_t.is_none_or(|previous| previous < s1.t);
            previous_t = Some(s1.t);
            in_order
                && s1.sensor == Sensor::Ss1
                && s2.sensor == Sensor::Ss2
                && s3.sensor == Sensor::Ss3
                && s1.t == s2.t
                && s2.t == s3.t
        })
}

/// Samples in `(t, sensor)` order joined into rows; an absent sensor is an invalid sample.
fn joined<'s>(samples: impl ExactSizeIterator<Item = &'s StarSample>) -> Vec<StarSample> {
    let mut rows: Vec<StarSample> = Vec::with_capacity(samples.len());
    let mut row_start = 0;
    for s in samples {
        if rows.last().map(|last| last.t) != Some(s.t) {
            row_start = rows.len();
            rows.extend(Sensor::ALL.map(|sensor| StarSample {
                sensor,
                t: s.t,
                q_j2000_from_sensor: UnitQuaternion::identity(),
                valid: false,
            }));
        }
        let slot = &mut rows[row_start + s.sensor.index()];
        if !slot.valid && s.valid {
            *slot = *s;
        }
    }
    rows
}

impl AlignedTelemetry<'_> {
    pub fn len(&self) -> usize {
        self.rows.len() / SENSORS
    }

    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// The epoch of row `row`.
    pub fn t(&self, row: usize) -> Instant {
        self.rows[SENSORS * row].t
    }

    /// The sample of `sensor` at row `row` (an invalid one when the sensor was absent).
    pub fn sample(&self, sensor: Sensor, row: usize) -> &StarSample {
        &self.rows[SENSORS * row + sensor.index()]
    }

    /// `q_j2000_from_sensor` of `sensor` at row `row`; meaningful where it is valid.
    pub fn q_j2000_from_sensor(&self, sensor: Sensor, row: usize) -> &UnitQuaternion<f64> {
        &self.sample(sensor, row).q_j2000_from_sensor
    }

    /// Whether `sensor` is valid at row `row`.
    pub fn valid(&self, sensor: Sensor, row: usize) -> bool {
        self.sample(sensor, row).valid
    }

    /// Whether all three sensors are valid at row `row`.
    pub fn all_valid(&self, row: usize) -> bool {
        let [s1, s2, s3] = self.row(row);
        s1.valid && s2.valid && s3.valid
    }

    /// The three samples of row `row`, in sensor order.
    pub fn row(&self, row: usize) -> &[StarSample; SENSORS] {
        self.rows[SENSORS * row..]
            .first_chunk()
            .expect("a whole row")
    }

    /// `q_j2000_from_sensor` of each sensor at rows `row..row + N`.
    pub fn quaternions<const N: usize>(&self, row: usize) -> PerSensor<[UnitQuaternion<f64>; N]> {
        PerSensor::from_fn(|sensor| {
            std::array::from_fn(|k| *self.q_j2000_from_sensor(sensor, row + k))
        })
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
        assert!(!a.valid(Sensor::Ss2, 0));
        assert_eq!(
            *a.q_j2000_from_sensor(Sensor::Ss3, 1),
            samples[0].q_j2000_from_sensor
        );
    }

    #[test]
    fn aligned_input_is_borrowed_and_reads_as_the_joined_copy() {
        let aligned: Vec<StarSample> = (1..=3)
            .flat_map(|secs| Sensor::ALL.map(|sensor| sample(sensor, secs, secs != 2)))
            .collect();
        let borrowed = AlignedTelemetry::from_samples(&aligned);
        assert!(matches!(borrowed.rows, Cow::Borrowed(_)));
        let mut shuffled = aligned.clone();
        shuffled.reverse();
        let joined = AlignedTelemetry::from_samples(&shuffled);
        assert!(matches!(joined.rows, Cow::Owned(_)));
        assert_eq!(borrowed.len(), joined.len());
        for row in 0..borrowed.len() {
            assert_eq!(borrowed.t(row), joined.t(row));
            for sensor in Sensor::ALL {
                let valid = borrowed.valid(sensor, row);
                assert_eq!(valid, joined.valid(sensor, row));
                if valid {
                    assert_eq!(
                        borrowed.q_j2000_from_sensor(sensor, row),
                        joined.q_j2000_from_sensor(sensor, row)
                    );
                }
            }
        }
        assert_eq!(borrowed.len(), 3);
        assert!(borrowed.all_valid(0) && !borrowed.all_valid(1));
    }

    #[test]
    fn absent_sensors_and_repeats_join_as_before() {
        let samples = [
            sample(Sensor::Ss1, 1, false),
            sample(Sensor::Ss1, 1, true),
            sample(Sensor::Ss2, 1, true),
            // ss3 absent at t = 1; a repeated valid ss1 at t = 2 keeps the first.
            sample(Sensor::Ss1, 2, true),
            StarSample {
                q_j2000_from_sensor: UnitQuaternion::identity(),
                ..sample(Sensor::Ss1, 2, true)
            },
        ];
        let a = AlignedTelemetry::from_samples(&samples);
        assert_eq!(a.len(), 2);
        assert!(a.valid(Sensor::Ss1, 0) && a.valid(Sensor::Ss2, 0) && !a.valid(Sensor::Ss3, 0));
        assert_eq!(*a.sample(Sensor::Ss1, 1), samples[3]);
        assert_eq!(a.t(1), samples[3].t);
    }
}
