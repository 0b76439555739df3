//! Compensation (METHOD step 6, eq 14).
//!
//! `R_LFE = R_Y(θ(u))·R_X(φ(u))·R_Z(ψ(u))` and the compensated attitude is
//! `R_j2000_from_body = R_p,initial · R_LFE`; the reference pair passes through.

use nalgebra::{Rotation3, UnitQuaternion};

use super::attitude::PairSolver;
use super::installation::Installations;
use super::lfe::PairGeometries;
use super::rotation::{YawRollPitch, boresight_of};
use super::{Error, Pair};

/// Eq (14): the initial attitude of a pair corrected by its LFE at this orbit position.
pub fn compensate(r_j2000_from_body_initial: &Rotation3<f64>, lfe: YawRollPitch) -> Rotation3<f64> {
    r_j2000_from_body_initial * lfe.to_rotation()
}

/// Solves a pair's initial attitude from its two sensors' quaternions, with the
/// on-orbit installations of one calibration.
#[derive(Debug, Clone, Copy)]
pub struct PairAttitude {
    geometries: PairGeometries,
}

impl PairAttitude {
    pub fn new(installations: &Installations, solver: PairSolver) -> Result<Self, Error> {
        Ok(Self {
            geometries: PairGeometries::new(installations, solver)?,
        })
    }

    /// `R_j2000_from_body` of `pair` from `q_j2000_from_sensor` of its first and second sensor.
    pub fn initial(
        &self,
        pair: Pair,
        q_j2000_from_first: &UnitQuaternion<f64>,
        q_j2000_from_second: &UnitQuaternion<f64>,
    ) -> Result<Rotation3<f64>, Error> {
        self.geometries.get(pair).r_j2000_from_body(
            &boresight_of(q_j2000_from_first),
            &boresight_of(q_j2000_from_second),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::rotation::ARCSEC;

    #[test]
    fn compensation_undoes_a_known_mode_difference() {
        let reference = Rotation3::from_euler_angles(0.3, -1.1, 2.4);
        let lfe = YawRollPitch {
            yaw: 12.0,
            roll: -7.5,
            pitch: 30.0,
        };
        // A non-reference pair that is off by D = R_LFE: R_p = R_23·R_LFEᵀ.
        let initial = reference * lfe.to_rotation().inverse();
        let fixed = compensate(&initial, lfe);
        assert!((fixed.matrix() - reference.matrix()).norm() < 1e-6 * ARCSEC);
    }
}
