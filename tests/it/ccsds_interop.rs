//! Our AEM and OEM files, read back by parsers that share no code with alfe
//! (`scripts/check_ccsds.py`: PyPI `ccsds-ndm-py` for the AEM and OEM, `oem` for the OEM).
//!
//! Skipped, with a note, when python3 or those packages are missing; set
//! `ALFE_REQUIRE_CCSDS_CHECK=1` to make that a failure. `ALFE_PYTHON` picks the interpreter.

use std::path::Path;
use std::process::Command;

use nalgebra::{UnitQuaternion, Vector3};
use serde_json::{Value, json};

use alfe::ccsds::{Aem, AemSegment, Header, Oem, OemSegment, OrbitFrame};
use alfe::domain::{Instant, OrbitSample};

fn t(s: &str) -> Instant {
    s.parse().unwrap()
}

fn header() -> Header {
    Header {
        creation_date: t("2026-12-14T01:00:00Z"),
        originator: "ALFE".into(),
        message_id: Some("interop-1".into()),
        comments: vec!["interoperability check".into()],
    }
}

/// Attitudes that turn through every quadrant, so some have a negative scalar part, at
/// epochs with fractions down to the nanosecond.
fn attitudes() -> Vec<(Instant, UnitQuaternion<f64>)> {
    (0..40)
        .map(|k| {
            let a = k as f64 * 0.37;
            let q = UnitQuaternion::from_euler_angles(a, -0.5 * a, 3.0 - a);
            let epoch =
                t("2022-01-02T03:46:10.25Z").plus_seconds(k as f64 * 0.125 + 1e-9 * k as f64);
            (epoch, q)
        })
        .collect()
}

fn orbit() -> Vec<OrbitSample> {
    (0..30)
        .map(|k| {
            let u = k as f64 * 0.0105;
            OrbitSample {
                t: t("2022-01-02T03:00:00.5Z").plus_seconds(10.0 * k as f64),
                position_m: Vector3::new(
                    7.078e6 * u.cos(),
                    7.078e6 * u.sin() * 0.14,
                    7.078e6 * u.sin() * 0.99,
                ),
                velocity_mps: Vector3::new(
                    -7.5e3 * u.sin(),
                    7.5e3 * u.cos() * 0.14,
                    7.5e3 * u.cos() * 0.99,
                ),
            }
        })
        .collect()
}

fn expected(attitudes: &[(Instant, UnitQuaternion<f64>)], orbit: &[OrbitSample]) -> Value {
    json!({
        "attitudes": attitudes.iter().map(|(t, q)| {
            let z = q * Vector3::z();
            let c = q.quaternion();
            json!({"t": t.to_string(), "q": {"w": c.w, "x": c.i, "y": c.j, "z": c.k}, "body_z_in_j2000": [z.x, z.y, z.z]})
        }).collect::<Vec<_>>(),
        "orbit": orbit.iter().map(|s| json!({
            "t": s.t.to_string(),
            "position_m": [s.position_m.x, s.position_m.y, s.position_m.z],
            "velocity_mps": [s.velocity_mps.x, s.velocity_mps.y, s.velocity_mps.z],
        })).collect::<Vec<_>>(),
    })
}

#[test]
fn independent_parsers_read_our_aem_and_oem() {
    let required = std::env::var("ALFE_REQUIRE_CCSDS_CHECK").is_ok_and(|v| v == "1");
    let dir = std::env::temp_dir().join(format!("alfe_ccsds_interop_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let attitudes = attitudes();
    let orbit = orbit();
    let aem = Aem {
        header: header(),
        segments: vec![AemSegment {
            object_name: "GF-5B".into(),
            object_id: "UNKNOWN".into(),
            center_name: Some("EARTH".into()),
            comments: vec!["compensated attitude of pair ss12".into()],
            interpolation: Some(("LINEAR".into(), 1)),
            attitudes: attitudes.clone(),
        }],
    };
    let oem = Oem {
        // The `oem` package (0.4.5) refuses ODM 3's MESSAGE_ID in an OEM header.
        header: Header {
            message_id: None,
            ..header()
        },
        segments: vec![OemSegment {
            object_name: "GF-5B".into(),
            object_id: "UNKNOWN".into(),
            frame: OrbitFrame::J2000,
            comments: vec![],
            states: orbit.clone(),
        }],
    };
    let (aem_path, oem_path, expected_path) = (
        dir.join("attitude.aem"),
        dir.join("orbit.oem"),
        dir.join("expected.json"),
    );
    std::fs::write(&aem_path, aem.to_kvn()).unwrap();
    std::fs::write(&oem_path, oem.to_kvn()).unwrap();
    std::fs::write(&expected_path, expected(&attitudes, &orbit).to_string()).unwrap();

    let python = std::env::var("ALFE_PYTHON").unwrap_or_else(|_| "python3".into());
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/check_ccsds.py");
    let output = Command::new(&python)
        .arg(&script)
        .arg("--aem")
        .arg(&aem_path)
        .arg("--oem")
        .arg(&oem_path)
        .arg("--expected")
        .arg(&expected_path)
        .output();
    let skip = |why: String| {
        assert!(!required, "ALFE_REQUIRE_CCSDS_CHECK=1 but {why}");
        eprintln!("skipping the independent CCSDS check: {why}");
    };
    match output {
        Err(e) => skip(format!("{python} cannot run: {e}")),
        Ok(out) if out.status.code() == Some(2) => {
            skip(String::from_utf8_lossy(&out.stderr).trim().to_owned())
        }
        Ok(out) => assert!(
            out.status.success(),
            "check_ccsds.py failed ({}):\n{}\n{}",
            out.status,
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ),
    }
    // Our own reader agrees too, on the same bytes.
    let back = Aem::parse(&std::fs::read_to_string(&aem_path).unwrap()).unwrap();
    assert_eq!(back.segments[0].attitudes.len(), attitudes.len());
    let _ = std::fs::remove_dir_all(&dir);
}
