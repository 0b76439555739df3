//! Scoring against a known truth: how far estimated installations, models and
//! compensated attitudes are from what the simulator knows.
//!
//! An attitude error is the rotation `E = R_truthᵀ·R_est` (body frame) as a rotation
//! vector in arcsec. Its *low-frequency* part — the same ±T_LFE smoothing eq (7) uses —
//! is what the ALFE is about: onboard, gyro fusion filters the star sensors' white
//! noise, while the low-frequency error passes through to the images.

use std::ops::Range;

use nalgebra::{Rotation3, Vector3};

use super::installation::Installations;
use super::lfe::{runs_of, smooth_channel};
use super::rotation::{ARCSEC, YawRollPitch, angle_between};
use super::{Instant, PerSensor};

/// Angle, arcsec, between each axis (X, Y, Z) of the estimated and expected installation.
pub fn installation_axis_errors_arcsec(
    estimated: &Installations,
    expected: &Installations,
) -> PerSensor<[f64; 3]> {
    PerSensor::from_fn(|s| {
        let (a, b) = (estimated.get(s).matrix(), expected.get(s).matrix());
        [0, 1, 2]
            .map(|k| angle_between(&a.column(k).into_owned(), &b.column(k).into_owned()) / ARCSEC)
    })
}

/// Root mean square of each angle of a series of differences.
pub fn rms_per_angle(differences: impl IntoIterator<Item = YawRollPitch>) -> YawRollPitch {
    let mut sum = [0.0; 3];
    let mut n = 0usize;
    for d in differences {
        for (s, v) in sum.iter_mut().zip(d.to_array()) {
            *s += v * v;
        }
        n += 1;
    }
    YawRollPitch::from_array(sum.map(|s| (s / n.max(1) as f64).sqrt()))
}

/// RMS attitude errors of one estimate against truth, arcsec.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct AttitudeErrorStats {
    /// Per-sample RMS of the error angle: noise included.
    pub rms_arcsec: f64,
    /// RMS of the error angle after the ±T_LFE low-pass of eq (7).
    pub low_frequency_rms_arcsec: f64,
    /// Largest low-frequency error angle.
    pub low_frequency_max_arcsec: f64,
    pub epochs: usize,
}

/// Compare estimated attitudes with true ones at the same (sorted) epochs.
pub fn attitude_errors(
    t: &[Instant],
    estimated: &[Rotation3<f64>],
    truth: &[Rotation3<f64>],
    max_step_s: f64,
    mean_half_window_s: f64,
) -> AttitudeErrorStats {
    let errors: Vec<Vector3<f64>> = estimated
        .iter()
        .zip(truth)
        .map(|(est, tru)| (tru.inverse() * est).scaled_axis() / ARCSEC)
        .collect();
    let n = errors.len();
    if n == 0 {
        return AttitudeErrorStats {
            rms_arcsec: 0.0,
            low_frequency_rms_arcsec: 0.0,
            low_frequency_max_arcsec: 0.0,
            epochs: 0,
        };
    }
    let runs: Vec<Range<usize>> = runs_of(t, max_step_s);
    let t_s: Vec<f64> = t.iter().map(|ti| ti.seconds_since(t[0])).collect();
    let low: [Vec<f64>; 3] = [0, 1, 2].map(|k| {
        let channel: Vec<f64> = errors.iter().map(|e| e[k]).collect();
        smooth_channel(&t_s, &runs, &channel, 0.0, mean_half_window_s)
    });
    let low_norm = |i: usize| (low[0][i].powi(2) + low[1][i].powi(2) + low[2][i].powi(2)).sqrt();
    AttitudeErrorStats {
        rms_arcsec: (errors.iter().map(|e| e.norm_squared()).sum::<f64>() / n as f64).sqrt(),
        low_frequency_rms_arcsec: ((0..n).map(|i| low_norm(i).powi(2)).sum::<f64>() / n as f64)
            .sqrt(),
        low_frequency_max_arcsec: (0..n).map(low_norm).fold(0.0, f64::max),
        epochs: n,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_constant_bias_is_all_low_frequency() {
        let t0: Instant = "2022-01-01T00:00:00Z".parse().unwrap();
        let t: Vec<Instant> = (0..400).map(|k| t0.plus_seconds(k as f64 * 0.25)).collect();
        let truth: Vec<Rotation3<f64>> = (0..400)
            .map(|k| Rotation3::from_euler_angles(0.001 * k as f64, 0.2, -0.4))
            .collect();
        let bias = Rotation3::from_scaled_axis(Vector3::new(3.0, 0.0, 4.0) * ARCSEC);
        let estimated: Vec<Rotation3<f64>> = truth.iter().map(|r| r * bias).collect();
        let stats = attitude_errors(&t, &estimated, &truth, 1.0, 30.0);
        assert!((stats.rms_arcsec - 5.0).abs() < 1e-6);
        assert!((stats.low_frequency_rms_arcsec - 5.0).abs() < 1e-6);
        assert_eq!(stats.epochs, 400);
    }

    #[test]
    fn rms_of_known_values() {
        let d = [
            YawRollPitch::from_array([3.0, 0.0, 1.0]),
            YawRollPitch::from_array([-3.0, 0.0, -1.0]),
        ];
        assert_eq!(rms_per_angle(d), YawRollPitch::from_array([3.0, 0.0, 1.0]));
    }
}
