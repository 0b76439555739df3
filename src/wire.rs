//! The JSON shapes of CONTRACT.md and their parsing into validated domain values.
//!
//! Fields that can be wrong per sample (names, times, quaternions) arrive as loose
//! types so one bad sample yields an indexed reason instead of failing the whole
//! document; `TryFrom` turns each into a domain value at this boundary.

use std::fmt;
use std::marker::PhantomData;
use std::str::FromStr;

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Deserializer, Serialize};

use crate::domain::rotation::checked_unit_quaternion;
use crate::domain::{Error, Instant, OrbitSample, Sensor, StarSample};

/// A JSON string parsed into `T` as it is read, its error kept for the item's indexed 422
/// rather than failing the whole document. A valid value allocates nothing, which matters
/// at 100 000 items a request.
#[derive(Debug, Clone, PartialEq)]
pub struct Parsed<T>(pub Result<T, String>);

impl<'de, T> Deserialize<'de> for Parsed<T>
where
    T: FromStr,
    T::Err: fmt::Display,
{
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct StrVisitor<T>(PhantomData<T>);
        impl<T> serde::de::Visitor<'_> for StrVisitor<T>
        where
            T: FromStr,
            T::Err: fmt::Display,
        {
            type Value = Parsed<T>;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a string")
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Parsed<T>, E> {
                Ok(Parsed(v.parse().map_err(|e: T::Err| e.to_string())))
            }
        }
        deserializer.deserialize_str(StrVisitor(PhantomData))
    }
}

/// `{"w", "x", "y", "z"}`, Hamilton, scalar first.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct QuaternionDto {
    pub w: f64,
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl TryFrom<QuaternionDto> for UnitQuaternion<f64> {
    type Error = Error;
    fn try_from(q: QuaternionDto) -> Result<Self, Error> {
        checked_unit_quaternion(q.w, q.x, q.y, q.z)
    }
}

impl From<UnitQuaternion<f64>> for QuaternionDto {
    fn from(q: UnitQuaternion<f64>) -> Self {
        let q = q.quaternion();
        Self {
            w: q.w,
            x: q.i,
            y: q.j,
            z: q.k,
        }
    }
}

/// Why one sample of a batch was refused (CONTRACT's 422 `details`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct SampleError {
    pub index: usize,
    pub field: String,
    pub reason: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct StarSampleDto {
    /// `ss1`, `ss2` or `ss3`.
    #[schema(example = "ss1")]
    pub sensor: String,
    /// RFC 3339 UTC with `Z`.
    #[schema(
        example = "2022-01-02T03:46:10.25Z",
        pattern = "^[0-9]{4}-(0[1-9]|1[0-2])-(0[1-9]|[12][0-9]|3[01])T([01][0-9]|2[0-3]):[0-5][0-9]:([0-5][0-9]|60)(\\.[0-9]{1,9})?Z$"
    )]
    pub t: String,
    pub q_j2000_from_sensor: QuaternionDto,
    pub valid: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct StarBatchDto {
    /// Names the batch for idempotent replays (1 to 200 characters).
    #[schema(min_length = 1, max_length = 200, example = "ss-2022-01-02T03")]
    pub batch_id: String,
    /// At least one sample (an empty batch is refused, 422 `empty_batch`).
    #[schema(min_items = 1)]
    pub samples: Vec<StarSampleDto>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct OrbitSampleDto {
    /// RFC 3339 UTC with `Z`.
    #[schema(
        pattern = "^[0-9]{4}-(0[1-9]|1[0-2])-(0[1-9]|[12][0-9]|3[01])T([01][0-9]|2[0-3]):[0-5][0-9]:([0-5][0-9]|60)(\\.[0-9]{1,9})?Z$"
    )]
    pub t: String,
    #[serde(deserialize_with = "three_numbers")]
    #[schema(min_items = 3, max_items = 3)]
    pub position_m: [f64; 3],
    #[serde(deserialize_with = "three_numbers")]
    #[schema(min_items = 3, max_items = 3)]
    pub velocity_mps: [f64; 3],
}

/// Exactly three numbers. serde's own `[f64; 3]` reports a fourth element as trailing
/// characters, a syntax error (400); a wrong length is a schema error (422) like any other.
fn three_numbers<'de, D: Deserializer<'de>>(deserializer: D) -> Result<[f64; 3], D::Error> {
    struct Three;
    impl<'de> serde::de::Visitor<'de> for Three {
        type Value = [f64; 3];
        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            f.write_str("an array of 3 numbers")
        }
        fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<[f64; 3], A::Error> {
            let mut out = [0.0; 3];
            for (k, slot) in out.iter_mut().enumerate() {
                *slot = seq
                    .next_element()?
                    .ok_or_else(|| serde::de::Error::invalid_length(k, &self))?;
            }
            let mut len = 3;
            while seq.next_element::<serde::de::IgnoredAny>()?.is_some() {
                len += 1;
            }
            if len > 3 {
                return Err(serde::de::Error::invalid_length(len, &self));
            }
            Ok(out)
        }
    }
    deserializer.deserialize_seq(Three)
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct OrbitBatchDto {
    /// Names the batch for idempotent replays (1 to 200 characters).
    #[schema(min_length = 1, max_length = 200, example = "orbit-2022-01-02")]
    pub batch_id: String,
    /// `J2000` (or `WGS84`).
    #[schema(example = "J2000")]
    pub frame: String,
    /// At least one sample (an empty batch is refused, 422 `empty_batch`).
    #[schema(min_items = 1)]
    pub samples: Vec<OrbitSampleDto>,
}

fn refuse(index: usize, field: &str, reason: impl ToString) -> SampleError {
    SampleError {
        index,
        field: field.to_owned(),
        reason: reason.to_string(),
    }
}

impl From<&StarSample> for StarSampleDto {
    fn from(s: &StarSample) -> Self {
        Self {
            sensor: s.sensor.to_string(),
            t: s.t.to_string(),
            q_j2000_from_sensor: s.q_j2000_from_sensor.into(),
            valid: s.valid,
        }
    }
}

impl From<&OrbitSample> for OrbitSampleDto {
    fn from(s: &OrbitSample) -> Self {
        Self {
            t: s.t.to_string(),
            position_m: s.position_m.into(),
            velocity_mps: s.velocity_mps.into(),
        }
    }
}

/// Every sample of a star-sensor batch, or every reason to refuse one.
pub fn parse_star_samples(samples: &[StarSampleDto]) -> Result<Vec<StarSample>, Vec<SampleError>> {
    let mut errors = Vec::new();
    let mut out = Vec::with_capacity(samples.len());
    for (index, dto) in samples.iter().enumerate() {
        let sensor = dto
            .sensor
            .parse::<Sensor>()
            .map_err(|e| errors.push(refuse(index, "sensor", e)));
        let t = dto
            .t
            .parse::<Instant>()
            .map_err(|e| errors.push(refuse(index, "t", e)));
        let q = UnitQuaternion::try_from(dto.q_j2000_from_sensor)
            .map_err(|e| errors.push(refuse(index, "q_j2000_from_sensor", e)));
        if let (Ok(sensor), Ok(t), Ok(q_j2000_from_sensor)) = (sensor, t, q) {
            out.push(StarSample {
                sensor,
                t,
                q_j2000_from_sensor,
                valid: dto.valid,
            });
        }
    }
    if errors.is_empty() {
        Ok(out)
    } else {
        Err(errors)
    }
}

/// Every sample of an orbit batch (as given, in its frame), or every reason to refuse one.
pub fn parse_orbit_samples(
    samples: &[OrbitSampleDto],
) -> Result<Vec<OrbitSample>, Vec<SampleError>> {
    let mut errors = Vec::new();
    let mut out = Vec::with_capacity(samples.len());
    for (index, dto) in samples.iter().enumerate() {
        let t = dto
            .t
            .parse::<Instant>()
            .map_err(|e| errors.push(refuse(index, "t", e)));
        let finite = |field: &str, v: [f64; 3], errors: &mut Vec<SampleError>| {
            if v.iter().all(|c| c.is_finite()) {
                Some(Vector3::from(v))
            } else {
                errors.push(refuse(index, field, "components must be finite numbers"));
                None
            }
        };
        let position_m = finite("position_m", dto.position_m, &mut errors);
        let velocity_mps = finite("velocity_mps", dto.velocity_mps, &mut errors);
        if let (Ok(t), Some(position_m), Some(velocity_mps)) = (t, position_m, velocity_mps) {
            if position_m.norm() < 6.0e6 {
                errors.push(refuse(index, "position_m", "position is inside the Earth"));
            } else {
                out.push(OrbitSample {
                    t,
                    position_m,
                    velocity_mps,
                });
            }
        }
    }
    if errors.is_empty() {
        Ok(out)
    } else {
        Err(errors)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_bad_sample_is_reported_with_its_index_and_field() {
        let good = StarSampleDto {
            sensor: "ss1".into(),
            t: "2022-01-01T00:00:00Z".into(),
            q_j2000_from_sensor: QuaternionDto {
                w: 1.0,
                x: 0.0,
                y: 0.0,
                z: 0.0,
            },
            valid: true,
        };
        let mut bad_name = good.clone();
        bad_name.sensor = "ss4".into();
        let mut bad_both = good.clone();
        bad_both.t = "yesterday".into();
        bad_both.q_j2000_from_sensor.w = 2.0;
        let errors = parse_star_samples(&[good.clone(), bad_name, bad_both]).unwrap_err();
        let summary: Vec<(usize, &str)> =
            errors.iter().map(|e| (e.index, e.field.as_str())).collect();
        assert_eq!(
            summary,
            [(1, "sensor"), (2, "t"), (2, "q_j2000_from_sensor")]
        );
        assert_eq!(parse_star_samples(&[good]).unwrap().len(), 1);
    }

    #[test]
    fn a_vector_of_the_wrong_length_is_a_data_error_not_a_syntax_error() {
        let sample = |position: &str| {
            format!(
                r#"{{"t": "2022-01-01T00:00:00Z", "position_m": {position}, "velocity_mps": [0, 7500, 0]}}"#
            )
        };
        for position in ["[7e6, 0, 0, 1]", "[7e6, 0]", "[]", "\"far\""] {
            let e = serde_json::from_str::<OrbitSampleDto>(&sample(position)).unwrap_err();
            assert_eq!(
                e.classify(),
                serde_json::error::Category::Data,
                "{position}: {e}"
            );
        }
        let dto: OrbitSampleDto = serde_json::from_str(&sample("[7e6, 1, 2]")).unwrap();
        assert_eq!(dto.position_m, [7e6, 1.0, 2.0]);
    }

    #[test]
    fn orbit_samples_must_be_finite_and_outside_the_earth() {
        let dto = |x: f64| OrbitSampleDto {
            t: "2022-01-01T00:00:00Z".into(),
            position_m: [x, 0.0, 0.0],
            velocity_mps: [0.0, 7.5e3, 0.0],
        };
        assert!(parse_orbit_samples(&[dto(7.0e6)]).is_ok());
        let errors = parse_orbit_samples(&[dto(f64::NAN), dto(1.0)]).unwrap_err();
        assert_eq!(errors.len(), 2);
        assert_eq!(
            (errors[1].index, errors[1].field.as_str()),
            (1, "position_m")
        );
    }

    mod properties {
        use super::super::*;
        use proptest::prelude::*;

        fn component() -> impl Strategy<Value = f64> {
            prop_oneof![
                4 => -1.0..1.0f64,
                1 => Just(f64::NAN),
                1 => Just(f64::INFINITY),
                1 => any::<f64>(),
            ]
        }

        fn star_dto() -> impl Strategy<Value = StarSampleDto> {
            let sensor = prop_oneof![
                Just("ss1".to_owned()),
                Just("ss2".to_owned()),
                Just("ss3".to_owned()),
                "[a-z0-9]{0,4}",
            ];
            let t = prop_oneof![
                (0u32..86_400, 0u32..4).prop_map(|(s, q)| format!(
                    "2022-01-01T{:02}:{:02}:{:02}.{:02}Z",
                    s / 3600,
                    s / 60 % 60,
                    s % 60,
                    q * 25
                )),
                "[0-9TZ:.-]{0,24}",
            ];
            // Mostly unit quaternions, sometimes anything.
            let unit = (-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64)
                .prop_filter("not zero", |(w, x, y, z)| {
                    w * w + x * x + y * y + z * z > 1e-6
                })
                .prop_map(|(w, x, y, z)| {
                    let n = (w * w + x * x + y * y + z * z).sqrt();
                    QuaternionDto {
                        w: w / n,
                        x: x / n,
                        y: y / n,
                        z: z / n,
                    }
                });
            let raw = (component(), component(), component(), component())
                .prop_map(|(w, x, y, z)| QuaternionDto { w, x, y, z });
            let q = prop_oneof![3 => unit, 1 => raw];
            (sensor, t, q, any::<bool>()).prop_map(|(sensor, t, q_j2000_from_sensor, valid)| {
                StarSampleDto {
                    sensor,
                    t,
                    q_j2000_from_sensor,
                    valid,
                }
            })
        }

        proptest! {
            /// A batch is the conjunction of its samples: it parses exactly when each sample
            /// does alone, and otherwise names exactly the samples that fail, by index.
            #[test]
            fn a_batch_fails_exactly_at_its_bad_samples(batch in proptest::collection::vec(star_dto(), 0..40)) {
                let alone: Vec<bool> = batch
                    .iter()
                    .map(|dto| parse_star_samples(std::slice::from_ref(dto)).is_ok())
                    .collect();
                match parse_star_samples(&batch) {
                    Ok(samples) => {
                        prop_assert!(alone.iter().all(|ok| *ok));
                        prop_assert_eq!(samples.len(), batch.len());
                    }
                    Err(errors) => {
                        let mut bad: Vec<usize> = errors.iter().map(|e| e.index).collect();
                        bad.dedup();
                        let expected: Vec<usize> =
                            (0..batch.len()).filter(|&i| !alone[i]).collect();
                        prop_assert_eq!(bad, expected);
                        prop_assert!(errors.iter().all(|e| !e.reason.is_empty()));
                    }
                }
            }

            #[test]
            fn orbit_batches_never_panic_and_keep_their_order(
                samples in proptest::collection::vec(
                    (0u32..86_400, [component(), component(), component()], [component(), component(), component()]),
                    0..30,
                )
            ) {
                let dtos: Vec<OrbitSampleDto> = samples
                    .iter()
                    .map(|(s, p, v)| OrbitSampleDto {
                        t: format!("2022-01-01T{:02}:{:02}:{:02}Z", s / 3600, s / 60 % 60, s % 60),
                        position_m: p.map(|c| c * 7.0e6),
                        velocity_mps: *v,
                    })
                    .collect();
                if let Err(errors) = parse_orbit_samples(&dtos) {
                    prop_assert!(errors.windows(2).all(|w| w[0].index <= w[1].index));
                    prop_assert!(errors.iter().all(|e| e.index < dtos.len()));
                }
            }
        }
    }
}
