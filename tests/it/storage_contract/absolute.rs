//! The absolute-version part of the storage contract: stored with its job's calibration in
//! one transaction, listed newest first, read back exactly with its detail.

use alfe::domain::absolute::{AbsoluteCorrection, Arc, PenaltyScore};
use alfe::domain::geolocation::AccuracyStats;
use alfe::domain::model::PerAngle;
use alfe::domain::{Pair, YawRollPitch};
use alfe::storage::prelude::*;
use alfe::storage::{
    AbsoluteDetail, AbsoluteId, AbsoluteSummary, ImageSummary, JobStatus, NewAbsolute,
    PointResidual,
};

use super::{calibration, request, utc};

fn absolute(epoch: &str, scale: f64) -> NewAbsolute {
    let epoch = utc(epoch);
    NewAbsolute {
        epoch,
        window_start: epoch.plus_seconds(-86_400.0),
        window_end: epoch.plus_seconds(86_400.0),
        summary: AbsoluteSummary {
            points: 7_200,
            outliers: 210,
            unusable: 3,
            images: 180,
            residual_px: AccuracyStats {
                d_x: 0.01,
                d_y: -0.02,
                d_xy: 0.0224,
                m_x: 0.3,
                m_y: 0.4,
                m_xy: 0.5,
                n: 6_990,
            },
            image_offset_sigma_m: 5.1,
            penalty: Some(PerAngle {
                yaw: 1e4,
                roll: 10.0,
                pitch: 1.0,
            }),
            sigma_penalty: Some(PerAngle {
                yaw: 0.01,
                roll: 1.0,
                pitch: 0.1,
            }),
            cv: vec![
                PenaltyScore {
                    penalty: PerAngle::from_array([1.0; 3]),
                    held_out_px: 0.4375,
                },
                PenaltyScore {
                    penalty: PerAngle::from_array([10.0; 3]),
                    held_out_px: 0.4125,
                },
            ],
        },
        correction: AbsoluteCorrection {
            coefficients: (0..24)
                .map(|j| YawRollPitch {
                    yaw: scale * j as f64,
                    roll: -0.1 * scale,
                    pitch: 1.0 / 3.0,
                })
                .collect(),
            coverage: vec![
                Arc {
                    from_deg: 110.25,
                    to_deg: 250.5,
                },
                Arc {
                    from_deg: 355.0,
                    to_deg: 5.0,
                },
            ],
            // Read back to the bit: σ(u) comes from it.
            covariance_band: (0..24)
                .map(|j| PerAngle {
                    yaw: [2.0 + j as f64, 0.5, -0.25, 1e-9],
                    roll: [0.1 * scale, 0.01, 0.0, -0.001],
                    pitch: [1.0 / 3.0, 0.2, 0.1, 0.05],
                })
                .collect(),
        },
        detail: AbsoluteDetail {
            points: vec![PointResidual {
                t: epoch,
                sample: 1499.25,
                arg_lat_deg: 181.5,
                image: 0,
                x_px: 0.125,
                y_px: -2.5,
                outlier: true,
            }],
            images: vec![ImageSummary {
                image_id: "SIM-00001-0".into(),
                pair: Pair::Ss12,
                points: 40,
                outliers: 1,
                offset_m: (4.5, -1.25),
                m_xy_px: 0.3,
            }],
        },
    }
}

pub async fn check_absolute_versions_are_stored_with_their_job(store: &dyn Store) {
    assert!(store.absolute_versions().await.unwrap().is_empty());
    let mut ids = Vec::new();
    for (day, scale, fitted) in [
        ("2022-08-02T00:00:00Z", 2.0, true),
        ("2022-08-01T00:00:00Z", 1.0, true),
        ("2022-08-03T00:00:00Z", 3.0, false),
    ] {
        let r = request(day);
        let (job, _) = store.enqueue_job(&r).await.unwrap();
        store
            .claim_job("w", 60.0, 3)
            .await
            .unwrap()
            .expect("claimed");
        let mut result = calibration(r.start, scale);
        if fitted {
            result.absolute = Some(absolute(day, scale));
        } else {
            result.absolute_skipped = Some("12 control points, at least 200 needed".into());
        }
        let saved = store
            .complete_job(job.id, "w", &result)
            .await
            .unwrap()
            .expect("completed");
        let done = store.job(job.id).await.unwrap().expect("job");
        assert_eq!(done.status, JobStatus::Succeeded);
        assert_eq!(done.absolute_version, saved.absolute_id);
        assert_eq!(done.absolute_skipped, result.absolute_skipped);
        assert_eq!(saved.absolute_id.is_some(), fitted);
        if let Some(id) = saved.absolute_id {
            ids.push((id, result.absolute.unwrap(), saved.installation_id));
        }
    }

    // Newest epoch first, each read back exactly, the detail only with one version.
    let listed = store.absolute_versions().await.unwrap();
    assert_eq!(listed.len(), 2);
    assert_eq!(listed[0].id, ids[0].0);
    assert!(listed[0].epoch > listed[1].epoch);
    for (id, new, installation) in &ids {
        let (version, detail) = store.absolute_version(*id).await.unwrap().expect("stored");
        assert_eq!(version.summary, new.summary);
        assert_eq!(version.correction, new.correction);
        assert_eq!(detail, new.detail);
        assert_eq!(version.installation_id, *installation);
        assert_eq!(
            (version.epoch, version.window_start, version.window_end),
            (new.epoch, new.window_start, new.window_end)
        );
        assert_eq!(version.correction.at(180.0), new.correction.at(180.0));
        assert_eq!(version.correction.at(300.0), None);
        assert!(version.correction.at(359.0).is_some());
    }
    let unknown: AbsoluteId = "999999".parse().unwrap();
    assert!(store.absolute_version(unknown).await.unwrap().is_none());
}

pub async fn check_absolute_flag_tells_jobs_apart(store: &dyn Store) {
    let with = request("2022-08-10T00:00:00Z");
    let without = alfe::storage::JobRequest {
        absolute: false,
        ..with
    };
    let (a, created_a) = store.enqueue_job(&with).await.unwrap();
    let (b, created_b) = store.enqueue_job(&without).await.unwrap();
    let (again, created_again) = store.enqueue_job(&without).await.unwrap();
    assert!(created_a && created_b && !created_again);
    assert_ne!(a.id, b.id);
    assert_eq!(again.id, b.id);
    assert!(a.request.absolute && !b.request.absolute);
}
