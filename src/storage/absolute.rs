//! Absolute-correction versions as stored (CONTRACT `GET /v1/absolute-versions`).

use serde::{Deserialize, Serialize};

use super::{AbsoluteId, InstallationId};
use crate::domain::absolute::{AbsoluteCorrection, Arc};
use crate::domain::geolocation::AccuracyStats;
use crate::domain::lifecycle::{Check, VersionStatus};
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
