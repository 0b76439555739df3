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

use crate::domain::control_points::{ControlPoint, DEFAULT_SIGMA_M, ImageId};
use crate::domain::geolocation::Geodetic;
use crate::domain::rotation::checked_unit_quaternion;
use crate::domain::{Error, Instant, OrbitSample, Pair, Sensor, StarSample};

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

/// A field of a batch item read as any JSON value, so that a missing, `null` or mistyped
/// value (a string where a number belongs) is that item's indexed 422 rather than the
/// whole document's. Declare the field `#[serde(default)]` so that absence is `Missing`.
#[derive(Debug, Clone, PartialEq, Default)]
pub enum Loose<T> {
    #[default]
    Missing,
    Null,
    Given(T),
    /// Why the value given is not a `T`.
    Wrong(String),
}

impl<'de, T: serde::de::DeserializeOwned> Deserialize<'de> for Loose<T> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let value = serde_json::Value::deserialize(deserializer)?;
        if value.is_null() {
            return Ok(Loose::Null);
        }
        Ok(match T::deserialize(value) {
            Ok(v) => Loose::Given(v),
            Err(e) => Loose::Wrong(e.to_string()),
        })
    }
}

impl<T: Serialize> Serialize for Loose<T> {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        match self {
            Loose::Given(v) => v.serialize(serializer),
            _ => serializer.serialize_none(),
        }
    }
}

impl<T> Loose<T> {
    /// The value, or why there is none.
    pub fn required(self) -> Result<T, String> {
        match self {
            Loose::Given(v) => Ok(v),
            Loose::Missing => Err("missing".into()),
            Loose::Null => Err("must not be null".into()),
            Loose::Wrong(reason) => Err(reason),
        }
    }

    /// The value, `default` when absent or `null`, or why the value given is wrong.
    pub fn or(self, default: T) -> Result<T, String> {
        match self {
            Loose::Missing | Loose::Null => Ok(default),
            other => other.required(),
        }
    }

    pub fn is_missing(&self) -> bool {
        matches!(self, Loose::Missing)
    }
}

impl<T> From<T> for Loose<T> {
    fn from(value: T) -> Self {
        Loose::Given(value)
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

/// One ground control point (CONTRACT "Ground control points"). Every field is read
/// loosely: a bad one is named with the point's index in the 422.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ControlPointDto {
    /// The image the point was measured in (1 to 200 bytes, no control characters).
    #[serde(default, skip_serializing_if = "Loose::is_missing")]
    #[schema(value_type = String, required = true, min_length = 1, max_length = 200, example = "GF5B_AHSI_20220103_0412")]
    pub image_id: Loose<String>,
    /// The attitude mode the image was taken in: `ss12`, `ss13` or `ss23`.
    #[serde(default, skip_serializing_if = "Loose::is_missing")]
    #[schema(value_type = String, required = true, example = "ss23")]
    pub pair: Loose<String>,
    /// Line time of the pixel, RFC 3339 UTC with `Z`.
    #[serde(default, skip_serializing_if = "Loose::is_missing")]
    #[schema(
        value_type = String,
        required = true,
        example = "2022-01-03T04:12:30.5Z",
        pattern = "^[0-9]{4}-(0[1-9]|1[0-2])-(0[1-9]|[12][0-9]|3[01])T([01][0-9]|2[0-3]):[0-5][0-9]:([0-5][0-9]|60)(\\.[0-9]{1,9})?Z$"
    )]
    pub t: Loose<String>,
    /// Detector sample (fractional).
    #[serde(default, skip_serializing_if = "Loose::is_missing")]
    #[schema(value_type = f64, required = true, example = 1499.5)]
    pub sample: Loose<f64>,
    /// Geodetic latitude the pixel should have, degrees in [-90, 90].
    #[serde(default, skip_serializing_if = "Loose::is_missing")]
    #[schema(value_type = f64, required = true, minimum = -90, maximum = 90, example = 39.9)]
    pub lat_deg: Loose<f64>,
    /// Longitude, degrees in [-180, 360].
    #[serde(default, skip_serializing_if = "Loose::is_missing")]
    #[schema(value_type = f64, required = true, minimum = -180, maximum = 360, example = 116.4)]
    pub lon_deg: Loose<f64>,
    /// Height above the WGS84 ellipsoid, metres in [-1000, 9000].
    #[serde(default, skip_serializing_if = "Loose::is_missing")]
    #[schema(value_type = f64, required = true, minimum = -1000, maximum = 9000, example = 50.0)]
    pub height_m: Loose<f64>,
    /// Ground accuracy of the match, metres (> 0; 10 when absent or null).
    #[serde(default, skip_serializing_if = "Loose::is_missing")]
    #[schema(value_type = Option<f64>, exclusive_minimum = 0, example = 10.0)]
    pub sigma_m: Loose<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ControlPointBatchDto {
    /// Names the batch for idempotent replays (1 to 200 characters).
    #[schema(min_length = 1, max_length = 200, example = "gcp-2022-01-03-a")]
    pub batch_id: String,
    /// At least one point (an empty batch is refused, 422 `empty_batch`).
    #[schema(min_items = 1)]
    pub points: Vec<ControlPointDto>,
}

impl From<&ControlPoint> for ControlPointDto {
    fn from(p: &ControlPoint) -> Self {
        Self {
            image_id: p.image_id.as_str().to_owned().into(),
            pair: p.pair.as_str().to_owned().into(),
            t: p.t.to_string().into(),
            sample: p.sample.into(),
            lat_deg: p.ground.lat_deg.into(),
            lon_deg: p.ground.lon_deg.into(),
            height_m: p.ground.height_m.into(),
            sigma_m: p.sigma_m.into(),
        }
    }
}

/// Every point of a control-point batch, or every reason to refuse one (each bad field of
/// each bad point).
pub fn parse_control_points(
    points: &[ControlPointDto],
) -> Result<Vec<ControlPoint>, Vec<SampleError>> {
    let mut errors = Vec::new();
    let mut out = Vec::with_capacity(points.len());
    for (index, dto) in points.iter().enumerate() {
        let before = errors.len();
        let image_id = dto
            .image_id
            .clone()
            .required()
            .and_then(|id| ImageId::try_from(id).map_err(|e| e.to_string()))
            .map_err(|e| errors.push(refuse(index, "image_id", e)));
        let pair = dto
            .pair
            .clone()
            .required()
            .and_then(|p| p.parse::<Pair>().map_err(|e| e.to_string()))
            .map_err(|e| errors.push(refuse(index, "pair", e)));
        let t = dto
            .t
            .clone()
            .required()
            .and_then(|t| t.parse::<Instant>().map_err(|e| e.to_string()))
            .map_err(|e| errors.push(refuse(index, "t", e)));
        let mut take = |field: &str, value: Result<f64, String>| {
            value.map_err(|e| errors.push(refuse(index, field, e))).ok()
        };
        let sample = take("sample", dto.sample.clone().required());
        let lat_deg = take("lat_deg", dto.lat_deg.clone().required());
        let lon_deg = take("lon_deg", dto.lon_deg.clone().required());
        let height_m = take("height_m", dto.height_m.clone().required());
        let sigma_m = take("sigma_m", dto.sigma_m.clone().or(DEFAULT_SIGMA_M));
        // The numbers given are checked even when others are missing (a valid stand-in
        // takes a missing one's place), so that every bad field is named at once.
        let sample = sample.unwrap_or(0.0);
        let ground = Geodetic {
            lat_deg: lat_deg.unwrap_or(0.0),
            lon_deg: lon_deg.unwrap_or(0.0),
            height_m: height_m.unwrap_or(0.0),
        };
        let sigma_m = sigma_m.unwrap_or(DEFAULT_SIGMA_M);
        for (field, e) in ControlPoint::invalid_numbers(sample, &ground, sigma_m) {
            errors.push(refuse(index, field, e));
        }
        if errors.len() > before {
            continue;
        }
        if let (Ok(image_id), Ok(pair), Ok(t)) = (image_id, pair, t) {
            match ControlPoint::new(image_id, pair, t, sample, ground, sigma_m) {
                Ok(point) => out.push(point),
                Err(e) => errors.push(refuse(index, "point", e)),
            }
        }
    }
    if errors.is_empty() {
        Ok(out)
    } else {
        Err(errors)
    }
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
    fn control_points_name_every_bad_field_and_default_sigma() {
        let point = |extra: &str| {
            format!(
                r#"{{"image_id": "img", "pair": "ss12", "t": "2022-01-03T00:00:00Z",
                    "sample": 1.5, "lat_deg": 10, "lon_deg": 20, "height_m": 30{extra}}}"#
            )
        };
        let parse = |json: String| serde_json::from_str::<ControlPointDto>(&json).unwrap();
        let ok = parse(point(""));
        let points =
            parse_control_points(&[ok.clone(), parse(point(r#", "sigma_m": null"#))]).unwrap();
        assert_eq!(points[0].sigma_m, DEFAULT_SIGMA_M);
        assert_eq!(points[1].sigma_m, DEFAULT_SIGMA_M);
        assert_eq!((points[0].sample, points[0].ground.lon_deg), (1.5, 20.0));
        let mut bad = parse(point(r#", "sigma_m": "small""#));
        bad.pair = Loose::Given("ss4".into());
        bad.lat_deg = Loose::Given(-91.0);
        bad.height_m = Loose::Missing;
        let errors = parse_control_points(&[ok, bad]).unwrap_err();
        let fields: Vec<(usize, &str)> =
            errors.iter().map(|e| (e.index, e.field.as_str())).collect();
        assert_eq!(
            fields,
            [(1, "pair"), (1, "height_m"), (1, "sigma_m"), (1, "lat_deg")]
        );
        assert_eq!(errors[1].reason, "missing");
        // A DTO written from a point parses back to it.
        let p = &points[0];
        let again = parse_control_points(&[ControlPointDto::from(p)]).unwrap();
        assert_eq!(&again[0], p);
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
