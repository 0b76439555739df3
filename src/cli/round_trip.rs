//! Every answer type the CLI reads, written by the service and read back as the CLI reads
//! it (`Answer::json`): written again, it must come out byte for byte, so nothing the
//! service says is lost or changed on the way.

use reqwest::StatusCode;
use reqwest::header::HeaderMap;
use serde::Serialize;
use serde::de::DeserializeOwned;

use super::client::Answer;
use crate::domain::calibration::ModelFamily;
use crate::domain::lifecycle::{Check, VersionStatus};
use crate::domain::model::{
    FourierConfig, PerAngle, PiecewiseFourier, ResidualStats, SpatialModel,
};
use crate::domain::rotation::YawRollPitch;
use crate::domain::{Instant, Pair, PerSensor};
use crate::http::admin::JobDto;
use crate::http::attitude::{BlendPart, CompensationBatchDto, CompensationResultDto};
use crate::http::geolocation::{AccuracyResponseDto, AccuracyStatsDto};
use crate::http::models::{InstallationSummary, ModelDetail, ModelSummary, SensorInstallation};
use crate::http::ops::Health;
use crate::http::telemetry::IngestResponse;
use crate::storage::JobStatus;
use crate::wire::QuaternionDto;

/// An answer whose body is the service's JSON for `value`.
fn answer_of(value: &impl Serialize) -> Answer {
    Answer {
        status: StatusCode::OK,
        headers: HeaderMap::new(),
        body: serde_json::to_vec(value).unwrap().into(),
    }
}

/// Serialise `value` as the service does, read it as the CLI does, and compare.
fn assert_round_trips<T: Serialize + DeserializeOwned>(value: &T) {
    let answer = answer_of(value);
    let read: T = answer.json().unwrap();
    assert_eq!(
        String::from_utf8(serde_json::to_vec(&read).unwrap()).unwrap(),
        String::from_utf8(answer.body.to_vec()).unwrap()
    );
}

fn t(text: &str) -> Instant {
    text.parse().unwrap()
}

fn residuals() -> PerAngle<ResidualStats> {
    let stats = |k: f64| ResidualStats {
        mean: 0.1 * k,
        rms: 1.0 / 3.0 + k,
        max: 2.5e-7 * k,
        min: -0.3 - k,
    };
    PerAngle {
        yaw: stats(1.0),
        roll: stats(2.0),
        pitch: stats(3.0),
    }
}

fn model_summary() -> ModelSummary {
    ModelSummary {
        id: "17".parse().unwrap(),
        pair: Pair::Ss13,
        epoch: t("2022-01-01T12:00:00Z"),
        window_start: t("2022-01-01T00:00:00Z"),
        window_end: t("2022-01-02T03:46:10.25Z"),
        segments: 20,
        harmonics: 8,
        residual_arcsec: residuals(),
        family: ModelFamily::PiecewiseFourier,
        installation_version: "4".parse().unwrap(),
        created_at: t("2022-01-03T00:00:00.000000001Z"),
        status: VersionStatus::Rejected,
        checks: vec![Check {
            name: "coverage".into(),
            value: 151.0,
            limit: 30.0,
            unit: "deg".into(),
            passed: false,
            reason: "widest arc of u without LFE data: 151.000 deg, over the limit of 30 deg"
                .into(),
        }],
    }
}

/// A small piecewise Fourier model of a smooth LFE.
fn spatial_model() -> SpatialModel {
    let u: Vec<f64> = (0..720).map(|i| f64::from(i) * 0.5).collect();
    let values: Vec<YawRollPitch> = u
        .iter()
        .map(|&u| {
            let r = u.to_radians();
            YawRollPitch {
                yaw: r.sin(),
                roll: 0.5 * (2.0 * r).cos() + 0.1,
                pitch: -0.25 * (3.0 * r).sin(),
            }
        })
        .collect();
    let config = FourierConfig {
        segments: 4,
        harmonics: 2,
        ..FourierConfig::default()
    };
    PiecewiseFourier::fit(&u, &values, &config).unwrap().into()
}

fn quaternion(k: f64) -> QuaternionDto {
    QuaternionDto {
        w: 0.5 + k,
        x: -0.5,
        y: 0.1 + 0.2,
        z: 1e-300,
    }
}

#[test]
fn health() {
    assert_round_trips(&Health {
        status: "ready".into(),
    });
}

#[test]
fn ingest_response() {
    for eop in [None, Some("finals2000A".into())] {
        assert_round_trips(&IngestResponse {
            batch_id: "demo42-orbit-00001".into(),
            accepted: 3600,
            duplicates: 2,
            replayed: false,
            eop,
        });
    }
}

#[test]
fn job() {
    assert_round_trips(&JobDto {
        job_id: "9".parse().unwrap(),
        status: JobStatus::Failed,
        installation_version: Some("4".parse().unwrap()),
        model_versions: vec!["17".parse().unwrap(), "18".parse().unwrap()],
        absolute_version: Some("3".parse().unwrap()),
        absolute_skipped: Some("120 control points, at least 200 needed".into()),
        error: Some("too few valid epochs".into()),
        start: t("2022-01-01T00:00:00Z"),
        end: t("2022-01-01T23:59:59.75Z"),
        segments: 20,
        harmonics: 8,
        attempts: 1,
        created_at: t("2016-12-31T23:59:60.5Z"),
        updated_at: t("2022-01-02T00:00:00Z"),
    });
}

#[test]
fn models() {
    assert_round_trips(&vec![model_summary()]);
    let model = spatial_model();
    assert_round_trips(&ModelDetail {
        summary: model_summary(),
        fourier: model.clone(),
        model,
        fourier_residual_arcsec: residuals(),
    });
}

#[test]
fn installations() {
    let sensor = |k| SensorInstallation {
        q_body_from_sensor: quaternion(k),
        correction_arcsec: 12.25 * k,
    };
    assert_round_trips(&vec![InstallationSummary {
        id: "4".parse().unwrap(),
        epoch: t("2022-01-01T12:00:00Z"),
        window_start: t("2022-01-01T00:00:00Z"),
        window_end: t("2022-01-02T00:00:00Z"),
        sensors: PerSensor {
            ss1: sensor(1.0),
            ss2: sensor(2.0),
            ss3: sensor(3.0),
        },
        created_at: t("2022-01-03T00:00:00Z"),
        status: VersionStatus::Retired,
        checks: Vec::new(),
    }]);
}

#[test]
fn accuracy() {
    let stats = |k: f64| AccuracyStatsDto {
        d_x: -0.1 * k,
        d_y: 0.2 * k,
        d_xy: 0.3 * k,
        m_x: 4.274 * k,
        m_y: 1.867 * k,
        m_xy: 1.0 / 7.0,
        n: 200,
    };
    assert_round_trips(&AccuracyResponseDto {
        initial: stats(1.0),
        compensated: stats(0.5),
        absolute: Some(stats(0.25)),
    });
}

/// The batch answer's ids borrow from the body, as they borrow from the catalog on the
/// service side: it is read in place, not through `assert_round_trips`.
#[test]
fn compensation_batch() {
    let result = |pair, model_version, blend| CompensationResultDto {
        t: t("2022-01-02T03:46:10.25Z"),
        pair,
        q_j2000_from_body: quaternion(0.0),
        q_j2000_from_body_initial: quaternion(0.25),
        lfe_arcsec: YawRollPitch {
            yaw: 6.8,
            roll: -3.5,
            pitch: 1.0 / 3.0,
        },
        arg_lat_deg: 359.999_999_9,
        model_version,
        installation_version: "4".parse().unwrap(),
        blend,
        q_j2000_from_body_absolute: Some(quaternion(0.5)),
        absolute_arcsec: Some(YawRollPitch {
            yaw: 0.5,
            roll: -1.25,
            pitch: 2.0,
        }),
        absolute_sigma_arcsec: Some(YawRollPitch {
            yaw: 4.0,
            roll: 0.25,
            pitch: 0.125,
        }),
        absolute_version: Some("2".parse().unwrap()),
    };
    let batch = CompensationBatchDto {
        results: vec![
            result(Pair::Ss23, None, None),
            result(Pair::Ss12, Some("17".parse().unwrap()), None),
            result(
                Pair::Ss13,
                Some("18".parse().unwrap()),
                Some([
                    BlendPart {
                        model_version: "18".parse().unwrap(),
                        weight: 0.75,
                    },
                    BlendPart {
                        model_version: "16".parse().unwrap(),
                        weight: 0.25,
                    },
                ]),
            ),
        ],
    };
    let answer = answer_of(&batch);
    let read: CompensationBatchDto = answer.json().unwrap();
    assert_eq!(
        String::from_utf8(serde_json::to_vec(&read).unwrap()).unwrap(),
        String::from_utf8(answer.body.to_vec()).unwrap()
    );
}
