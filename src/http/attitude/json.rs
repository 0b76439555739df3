//! A batch result's JSON, written directly: the bytes `serde_json` writes for
//! [`CompensationResultDto`], without its generic machinery.
//!
//! A 100 000-item answer is 53 MB, and writing it was the largest part of the server's
//! CPU time: serde escapes every field name of every result (twenty a result), and the
//! time goes through a `String`. Here the names are constants, numbers are formatted by
//! the same `zmij` serde_json uses (non-finite as `null`, as serde_json does), and the
//! few strings are ids (decimal digits), pair names and RFC 3339 times, none of which
//! needs escaping. The tests hold the output to serde_json's, byte for byte.

use std::io::Write as _;

use super::{BlendPart, CompensationResultDto};
use crate::domain::rotation::YawRollPitch;
use crate::wire::QuaternionDto;

/// Append `result` as serde_json would serialise it.
pub(super) fn write_result(json: &mut Vec<u8>, result: &CompensationResultDto) {
    let CompensationResultDto {
        t,
        pair,
        q_j2000_from_body,
        q_j2000_from_body_initial,
        lfe_arcsec,
        arg_lat_deg,
        model_version,
        installation_version,
        blend,
        q_j2000_from_body_absolute,
        absolute_arcsec,
        absolute_sigma_arcsec,
        absolute_version,
    } = result;
    write!(json, "{{\"t\":\"{t}\",\"pair\":\"{}\"", pair.as_str()).expect("a Vec takes writes");
    json.extend_from_slice(b",\"q_j2000_from_body\":");
    quaternion(json, q_j2000_from_body);
    json.extend_from_slice(b",\"q_j2000_from_body_initial\":");
    quaternion(json, q_j2000_from_body_initial);
    json.extend_from_slice(b",\"lfe_arcsec\":");
    angles(json, lfe_arcsec);
    json.extend_from_slice(b",\"arg_lat_deg\":");
    number(json, *arg_lat_deg);
    json.extend_from_slice(b",\"model_version\":");
    optional_id(json, model_version.map(|id| id.get()));
    json.extend_from_slice(b",\"installation_version\":");
    id(json, installation_version.get());
    if let Some(parts) = blend {
        json.extend_from_slice(b",\"blend\":[");
        for (
            k,
            BlendPart {
                model_version,
                weight,
            },
        ) in parts.iter().enumerate()
        {
            if k > 0 {
                json.push(b',');
            }
            json.extend_from_slice(b"{\"model_version\":");
            id(json, model_version.get());
            json.extend_from_slice(b",\"weight\":");
            number(json, *weight);
            json.push(b'}');
        }
        json.push(b']');
    }
    if let Some(q) = q_j2000_from_body_absolute {
        json.extend_from_slice(b",\"q_j2000_from_body_absolute\":");
        quaternion(json, q);
    }
    if let Some(a) = absolute_arcsec {
        json.extend_from_slice(b",\"absolute_arcsec\":");
        angles(json, a);
    }
    if let Some(a) = absolute_sigma_arcsec {
        json.extend_from_slice(b",\"absolute_sigma_arcsec\":");
        angles(json, a);
    }
    json.extend_from_slice(b",\"absolute_version\":");
    optional_id(json, absolute_version.map(|id| id.get()));
    json.push(b'}');
}

fn quaternion(json: &mut Vec<u8>, q: &QuaternionDto) {
    json.extend_from_slice(b"{\"w\":");
    number(json, q.w);
    json.extend_from_slice(b",\"x\":");
    number(json, q.x);
    json.extend_from_slice(b",\"y\":");
    number(json, q.y);
    json.extend_from_slice(b",\"z\":");
    number(json, q.z);
    json.push(b'}');
}

fn angles(json: &mut Vec<u8>, a: &YawRollPitch) {
    json.extend_from_slice(b"{\"yaw\":");
    number(json, a.yaw);
    json.extend_from_slice(b",\"roll\":");
    number(json, a.roll);
    json.extend_from_slice(b",\"pitch\":");
    number(json, a.pitch);
    json.push(b'}');
}

/// serde_json's `serialize_f64`: `null` unless finite.
fn number(json: &mut Vec<u8>, value: f64) {
    if value.is_finite() {
        json.extend_from_slice(zmij::Buffer::new().format_finite(value).as_bytes());
    } else {
        json.extend_from_slice(b"null");
    }
}

/// An id as its decimal string (the ids' `Serialize`).
fn id(json: &mut Vec<u8>, key: i64) {
    json.push(b'"');
    json.extend_from_slice(itoa::Buffer::new().format(key).as_bytes());
    json.push(b'"');
}

fn optional_id(json: &mut Vec<u8>, key: Option<i64>) {
    match key {
        Some(key) => id(json, key),
        None => json.extend_from_slice(b"null"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::{Instant, Pair};
    use crate::storage::{AbsoluteId, InstallationId, ModelId};

    fn quaternion(seed: f64) -> QuaternionDto {
        QuaternionDto {
            w: 0.5 + seed,
            x: -1.0 / 3.0 * seed,
            y: 1e-17 * seed,
            z: -0.0,
        }
    }

    fn results() -> Vec<CompensationResultDto> {
        let ids = |k: &str| -> (ModelId, InstallationId, AbsoluteId) {
            (k.parse().unwrap(), k.parse().unwrap(), k.parse().unwrap())
        };
        let (model, installation, absolute) = ids("9223372036854775807");
        let (other_model, small_installation, _) = ids("1");
        let base = CompensationResultDto {
            t: "2022-01-02T03:46:10.25Z".parse::<Instant>().unwrap(),
            pair: Pair::Ss12,
            q_j2000_from_body: quaternion(0.123_456_789_012_345_67),
            q_j2000_from_body_initial: quaternion(-0.25),
            lfe_arcsec: YawRollPitch {
                yaw: 12.5,
                roll: -3.0e-5,
                pitch: 1e300,
            },
            arg_lat_deg: 359.999_999_999_999_9,
            model_version: Some(model),
            installation_version: installation,
            blend: None,
            q_j2000_from_body_absolute: None,
            absolute_arcsec: None,
            absolute_sigma_arcsec: None,
            absolute_version: None,
        };
        vec![
            base,
            CompensationResultDto {
                t: "2016-12-31T23:59:60.5Z".parse::<Instant>().unwrap(),
                pair: Pair::Ss23,
                model_version: None,
                installation_version: small_installation,
                arg_lat_deg: 0.0,
                ..base
            },
            CompensationResultDto {
                pair: Pair::Ss13,
                blend: Some([
                    BlendPart {
                        model_version: model,
                        weight: 0.7,
                    },
                    BlendPart {
                        model_version: other_model,
                        weight: 0.30000000000000004,
                    },
                ]),
                q_j2000_from_body_absolute: Some(quaternion(1.0)),
                absolute_arcsec: Some(YawRollPitch {
                    yaw: f64::NAN,
                    roll: f64::INFINITY,
                    pitch: -2.5e-310,
                }),
                absolute_sigma_arcsec: Some(YawRollPitch {
                    yaw: 3.25,
                    roll: 0.125,
                    pitch: 1e-17,
                }),
                absolute_version: Some(absolute),
                ..base
            },
        ]
    }

    #[test]
    fn writes_the_bytes_serde_json_writes() {
        for result in results() {
            let mut written = Vec::new();
            write_result(&mut written, &result);
            let serde = serde_json::to_vec(&result).unwrap();
            assert_eq!(
                String::from_utf8(written).unwrap(),
                String::from_utf8(serde).unwrap()
            );
        }
    }

    #[test]
    fn appends_to_what_is_written() {
        let results = results();
        let mut written = b"[".to_vec();
        write_result(&mut written, &results[0]);
        written.push(b',');
        write_result(&mut written, &results[2]);
        written.push(b']');
        let parsed: serde_json::Value = serde_json::from_slice(&written).unwrap();
        assert_eq!(parsed.as_array().unwrap().len(), 2);
        assert_eq!(parsed[1]["blend"][1]["weight"], 0.30000000000000004);
        assert_eq!(parsed[1]["absolute_arcsec"]["yaw"], serde_json::Value::Null);
    }
}
