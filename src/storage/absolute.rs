//! Absolute-correction versions as stored (CONTRACT `GET /v1/absolute-versions`).

use serde::{Deserialize, Serialize};

use super::{AbsoluteId, InstallationId};
use crate::domain::absolute::{AbsoluteCorrection, Arc, PenaltyScore};
use crate::domain::geolocation::AccuracyStats;
use crate::domain::lifecycle::{Check, VersionStatus};
use crate::domain::model::PerAngle;
use crate::domain::{Instant, Pair};

/// One fitted absolute correction, as stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AbsoluteVersion {
    pub id: AbsoluteId,
    pub epoch: Instant,
    /// The control points' window, `[end − window_days, end)`.
    pub window_start: Instant,
    pub window_end: Instant,
    pub summary: AbsoluteSummary,
    pub correction: AbsoluteCorrection,
    /// The installation version of the job that fitted it (its relative compensation).
    pub installation_id: InstallationId,
    pub created_at: Instant,
    pub status: VersionStatus,
    /// The quality gates of the job that stored it.
    pub checks: Vec<Check>,
}

/// The counts and scores of a fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AbsoluteSummary {
    /// Control points used in the fit (inliers and outliers).
    pub points: u64,
    pub outliers: u64,
    /// Points in the window that could not be used (no telemetry or orbit at their time).
    pub unusable: u64,
    pub images: u64,
    /// Eq 16–17 of the inliers' residuals, detector pixels.
    pub residual_px: AccuracyStats,
    /// The reference imagery's per-image offset σ the fit estimated, m.
    pub image_offset_sigma_m: f64,
    /// The curvature penalty λ leave-images-out cross-validation chose, and its curve
    /// (absent in versions fitted before alfe chose it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub penalty: Option<PerAngle<f64>>,
    /// The λ whose posterior σ the correction carries (see `domain::absolute`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_penalty: Option<PerAngle<f64>>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub cv: Vec<PenaltyScore>,
}

/// What the dashboard draws of a version: each point's residual and each image's.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct AbsoluteDetail {
    pub points: Vec<PointResidual>,
    pub images: Vec<ImageSummary>,
}

/// One control point after the fit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PointResidual {
    pub t: Instant,
    pub sample: f64,
    pub arg_lat_deg: f64,
    /// Its index in [`AbsoluteDetail::images`].
    pub image: u32,
    pub x_px: f64,
    pub y_px: f64,
    pub outlier: bool,
}

/// One image after the fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImageSummary {
    pub image_id: String,
    pub pair: Pair,
    pub points: u32,
    pub outliers: u32,
    /// Its reference imagery's offset as estimated, m (across, along track).
    pub offset_m: (f64, f64),
    /// RMS of its inliers' residuals, pixels.
    pub m_xy_px: f64,
}

/// An absolute version to store with its job's calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct NewAbsolute {
    pub epoch: Instant,
    pub window_start: Instant,
    pub window_end: Instant,
    pub summary: AbsoluteSummary,
    pub correction: AbsoluteCorrection,
    pub detail: AbsoluteDetail,
}

impl AbsoluteVersion {
    pub fn coverage(&self) -> &[Arc] {
        &self.correction.coverage
    }
}

/// Bytes of one point in the `detail_points` column: t (i64, TAI ns), sample and
/// `arg_lat_deg` (f64), image (u32), `x_px` and `y_px` (f64), outlier (one byte), little-endian.
const POINT_BYTES: usize = 45;

/// `points` as the `detail_points` column holds them (migration 0008): a tenth of their JSON's
/// cost to write and to read, which for three days of control points is most of storing a job.
pub(super) fn pack_points(points: &[PointResidual]) -> Vec<u8> {
    let mut packed = Vec::with_capacity(points.len() * POINT_BYTES);
    for p in points {
        packed.extend_from_slice(&p.t.tai_nanos().to_le_bytes());
        for value in [p.sample, p.arg_lat_deg] {
            packed.extend_from_slice(&value.to_le_bytes());
        }
        packed.extend_from_slice(&p.image.to_le_bytes());
        for value in [p.x_px, p.y_px] {
            packed.extend_from_slice(&value.to_le_bytes());
        }
        packed.push(u8::from(p.outlier));
    }
    packed
}

/// The points [`pack_points`] packed; `None` for bytes it cannot have written.
pub(super) fn unpack_points(packed: &[u8]) -> Option<Vec<PointResidual>> {
    if !packed.len().is_multiple_of(POINT_BYTES) {
        return None;
    }
    let f64_at =
        |p: &[u8], at: usize| f64::from_le_bytes(p[at..at + 8].try_into().expect("8 bytes"));
    packed
        .chunks_exact(POINT_BYTES)
        .map(|p| {
            Some(PointResidual {
                t: Instant::from_tai_nanos(i64::from_le_bytes(p[..8].try_into().ok()?)),
                sample: f64_at(p, 8),
                arg_lat_deg: f64_at(p, 16),
                image: u32::from_le_bytes(p[24..28].try_into().ok()?),
                x_px: f64_at(p, 28),
                y_px: f64_at(p, 36),
                outlier: match p[44] {
                    0 => false,
                    1 => true,
                    _ => return None,
                },
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packed_points_unpack_to_the_same_points() {
        let points: Vec<PointResidual> = (0..5)
            .map(|k| PointResidual {
                t: Instant::from_tai_nanos(3_849_984_037_000_000_000 + k * 123_456_789),
                sample: 986.25 + k as f64,
                arg_lat_deg: -129.633_805_481_231_58 / (k + 1) as f64,
                image: k as u32 * 7,
                x_px: f64::MIN_POSITIVE * k as f64,
                y_px: -0.129_159_819_127_493_52,
                outlier: k % 2 == 1,
            })
            .collect();
        let packed = pack_points(&points);
        assert_eq!(packed.len(), 5 * POINT_BYTES);
        assert_eq!(unpack_points(&packed), Some(points));
        assert_eq!(unpack_points(&packed[1..]), None);
        let mut bad_flag = packed;
        bad_flag[POINT_BYTES - 1] = 2;
        assert_eq!(unpack_points(&bad_flag), None);
    }
}
