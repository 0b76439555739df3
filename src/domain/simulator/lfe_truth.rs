//! The true LFE of the simulated satellite, from its own thermo-elastic model.
//!
//! # What the LFE is, in the simulator's terms
//! Sensor i truly points `R_j2000_from_truebody(t)·R_truebody_from_sensor_i·Exp(θ_i(t))`,
//! with θ_i the thermal rotation vector of `thermal.rs`. A pair (a, b) turns the two
//! boresights of those pointings into a body attitude `R_p(t)` using the installations
//! the service believes (`installations`: ground or calibrated). The LFE of pair p is the
//! mode difference `D_p = R_pᵀ·R_23` (eq 1, 7), decomposed as
//! `R_Y(pitch)·R_X(roll)·R_Z(yaw)` (CONTRACT). With θ = 0 and exact installations every
//! pair gives the true attitude and D_p = I; the thermal angles are what bends it.
//!
//! There is no closed form: `R_p` from two boresights is a least-squares construction whose
//! answer depends on the solver (TRIAD trusts its first vector, the equal-weight solution
//! shares the error), so the truth is computed here, per epoch, from the exact sensor
//! pointings.
//!
//! # Why it is independent of the code it grades
//! Nothing from `domain::lfe`, `domain::attitude` or `domain::rotation` is called:
//! - the equal-weight attitude is the SVD solution of Wahba's problem (Markley 1988):
//!   `B = Σ Z_i·b_iᵀ = U·S·Vᵀ`, `R = U·diag(1, 1, det U·det V)·Vᵀ`. The service instead
//!   runs TRIAD on the bisector and the difference of the two boresights; the two agree only
//!   if that construction really is Wahba-optimal, which is what the acceptance then tests;
//! - TRIAD (eq 2–3) is written again here from the paper's definition;
//! - the Euler decomposition is written here and tested against rotations composed with
//!   nalgebra's own axis–angle quaternions, not `domain::rotation`'s matrices.
//!
//! The pair solver is chosen by [`PairSolver`] only as a label (which definition of a
//! pair's attitude to grade against); its methods are not used.

use nalgebra::{Matrix3, Rotation3, Vector3};

use super::Simulator;
use crate::domain::attitude::PairSolver;
use crate::domain::rotation::YawRollPitch;
use crate::domain::{Pair, PerModelPair, PerSensor, Sensor};

use super::EpochTruth;

/// Arcseconds per radian.
const ARCSEC_PER_RAD: f64 = 180.0 * 3600.0 / std::f64::consts::PI;

/// Eq (2): the triad `[f1, f2, f3]` (columns) of the first and second vectors.
fn triad_columns(first: &Vector3<f64>, second: &Vector3<f64>) -> Matrix3<f64> {
    let f1 = first.normalize();
    let f2 = first.cross(second).normalize();
    Matrix3::from_columns(&[f1, f2, f1.cross(&f2)])
}

/// Wahba's problem for two equally weighted vector pairs `(b_i → Z_i)`, by SVD.
///
/// B has rank 2 (two vectors); the third singular vectors are still fixed by orthogonality
/// and the sign correction `det U·det V` on the smallest singular value makes R proper.
fn wahba_equal_weights(body: [&Vector3<f64>; 2], j2000: [&Vector3<f64>; 2]) -> Matrix3<f64> {
    let b: Matrix3<f64> = j2000[0].normalize() * body[0].normalize().transpose()
        + j2000[1].normalize() * body[1].normalize().transpose();
    let svd = b.svd(true, true);
    let (u, v_t) = (
        svd.u.expect("SVD with U requested"),
        svd.v_t.expect("SVD with Vᵀ requested"),
    );
    let smallest = (0..3)
        .min_by(|&i, &j| svd.singular_values[i].total_cmp(&svd.singular_values[j]))
        .expect("three singular values");
    let mut sign = Matrix3::identity();
    sign[(smallest, smallest)] = (u.determinant() * v_t.determinant()).signum();
    u * sign * v_t
}

/// `R_j2000_from_body` of a pair with body boresights `body` and J2000 boresights `j2000`.
fn pair_attitude(
    solver: PairSolver,
    body: [&Vector3<f64>; 2],
    j2000: [&Vector3<f64>; 2],
) -> Matrix3<f64> {
    match solver {
        PairSolver::Triad => {
            triad_columns(j2000[0], j2000[1]) * triad_columns(body[0], body[1]).transpose()
        }
        PairSolver::Symmetric => wahba_equal_weights(body, j2000),
    }
}

/// `(yaw, roll, pitch)` in radians of `m = R_Y(pitch)·R_X(roll)·R_Z(yaw)`.
///
/// Expanding the product: row 1 is `[cos r·sin y, cos r·cos y, −sin r]` and column 2 is
/// `[sin p·cos r, −sin r, cos p·cos r]`, so yaw and pitch are the angles of those pairs
/// and roll is the angle whose sine is `−m₁₂` (well away from gimbal lock for an LFE).
pub(super) fn yaw_roll_pitch_rad(m: &Matrix3<f64>) -> (f64, f64, f64) {
    let yaw = m[(1, 0)].atan2(m[(1, 1)]);
    let pitch = m[(0, 2)].atan2(m[(2, 2)]);
    let roll = (-m[(1, 2)]).atan2(m[(0, 2)].hypot(m[(2, 2)]));
    (yaw, roll, pitch)
}

/// `Log(m)`, the rotation vector of a rotation matrix, with `atan2` so that it stays exact
/// (and finite) at and near the identity, where nalgebra's arccos forms lose it.
fn rotation_vector(m: &Matrix3<f64>) -> Vector3<f64> {
    let q = nalgebra::UnitQuaternion::from_matrix(m);
    // q and −q are the same rotation: the one with w ≥ 0 gives the angle in [0, π].
    let sign = if q.scalar() < 0.0 { -1.0 } else { 1.0 };
    let (v, w) = (q.imag() * sign, q.scalar() * sign);
    let sine = v.norm();
    if sine == 0.0 {
        return Vector3::zeros();
    }
    v * (2.0 * sine.atan2(w) / sine)
}

impl Simulator {
    /// The true LFE `D_p = R_pᵀ·R_23` of ss12 and ss13 at `truth` (arcsec, CONTRACT's Euler
    /// order), each pair's attitude solved by `solver` from the noise-free thermally bent
    /// boresights under `installations` (`R_body_from_sensor`). See the module docs.
    pub fn true_lfe(
        &self,
        truth: &EpochTruth,
        installations: &PerSensor<Rotation3<f64>>,
        solver: PairSolver,
    ) -> PerModelPair<YawRollPitch> {
        let z_j2000 =
            PerSensor::from_fn(|s| self.noise_free_q_j2000_from_sensor(truth, s) * Vector3::z());
        let z_body = PerSensor::from_fn(|s| installations.get(s).matrix().column(2).into_owned());
        let attitude = |a: Sensor, b: Sensor| {
            pair_attitude(
                solver,
                [z_body.get(a), z_body.get(b)],
                [z_j2000.get(a), z_j2000.get(b)],
            )
        };
        let reference = attitude(Sensor::Ss2, Sensor::Ss3);
        let lfe = |pair: Pair| {
            let (a, b) = pair.sensors();
            let (yaw, roll, pitch) = yaw_roll_pitch_rad(&(attitude(a, b).transpose() * reference));
            YawRollPitch {
                yaw: yaw * ARCSEC_PER_RAD,
                roll: roll * ARCSEC_PER_RAD,
                pitch: pitch * ARCSEC_PER_RAD,
            }
        };
        PerModelPair {
            ss12: lfe(Pair::Ss12),
            ss13: lfe(Pair::Ss13),
        }
    }

    /// The camera mounting `q_body_from_camera` that a geometric calibration of the camera
    /// on reference-mode images at `truth`'s epochs gives (the operator's day-1 calibration).
    ///
    /// The reference mode's attitude `R_23`, solved by `solver` from the noise-free thermally
    /// bent ss2/ss3 boresights under `installations` (what the service has calibrated),
    /// differs from the truth by `E = R_truthᵀ·R_23`. A camera calibrated against the ground
    /// absorbs the mean of E over its images: with `Ē = Exp(mean Log E)` (small angles) the
    /// mounting is `Ēᵀ·C_true`, so that `R_23·Ēᵀ·C_true ≈ R_truth·C_true` on those epochs.
    /// Later, as the season moves E (and recalibrations re-anchor the body frame), the
    /// reference mode drifts away from this camera: the drift control points correct.
    pub fn reference_mode_camera(
        &self,
        truth: &[EpochTruth],
        installations: &PerSensor<Rotation3<f64>>,
        solver: PairSolver,
    ) -> nalgebra::UnitQuaternion<f64> {
        let z_body = |s: Sensor| installations.get(s).matrix().column(2).into_owned();
        let mut sum = Vector3::zeros();
        for epoch in truth {
            let z_j2000 = |s: Sensor| self.noise_free_q_j2000_from_sensor(epoch, s) * Vector3::z();
            let r_23 = pair_attitude(
                solver,
                [&z_body(Sensor::Ss2), &z_body(Sensor::Ss3)],
                [&z_j2000(Sensor::Ss2), &z_j2000(Sensor::Ss3)],
            );
            let error = epoch
                .q_j2000_from_body
                .to_rotation_matrix()
                .matrix()
                .transpose()
                * r_23;
            sum += rotation_vector(&error);
        }
        let mean = nalgebra::UnitQuaternion::from_scaled_axis(sum / truth.len().max(1) as f64);
        mean.inverse() * self.q_body_from_camera()
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Unit, UnitQuaternion};

    use super::*;

    fn about(axis: Unit<Vector3<f64>>, angle: f64) -> Matrix3<f64> {
        UnitQuaternion::from_axis_angle(&axis, angle)
            .to_rotation_matrix()
            .into_inner()
    }

    #[test]
    fn euler_decomposition_inverts_the_contract_order() {
        for (yaw, roll, pitch) in [
            (0.3, -0.2, 1.1),
            (-2.5, 0.7, -0.4),
            (1e-5, -3e-5, 2e-5),
            (3.0, 1.2, -3.0),
        ] {
            let m = about(Vector3::y_axis(), pitch)
                * about(Vector3::x_axis(), roll)
                * about(Vector3::z_axis(), yaw);
            let (y, r, p) = yaw_roll_pitch_rad(&m);
            assert!(
                (y - yaw).abs() < 1e-12 && (r - roll).abs() < 1e-12 && (p - pitch).abs() < 1e-12,
                "({yaw}, {roll}, {pitch}) → ({y}, {r}, {p})"
            );
        }
    }

    fn boresights() -> (Vector3<f64>, Vector3<f64>) {
        (
            Vector3::new(-0.64, 0.02, -0.77).normalize(),
            Vector3::new(0.32, 0.55, -0.77).normalize(),
        )
    }

    #[test]
    fn both_definitions_are_exact_for_a_rigid_rotation() {
        let (a, b) = boresights();
        let truth = about(Unit::new_normalize(Vector3::new(0.3, -0.5, 0.8)), 2.1);
        let (za, zb) = (truth * a, truth * b);
        for solver in [PairSolver::Triad, PairSolver::Symmetric] {
            let r = pair_attitude(solver, [&a, &b], [&za, &zb]);
            assert!(
                (r - truth).norm() < 1e-12,
                "{solver:?}: {}",
                (r - truth).norm()
            );
        }
    }

    /// Equal weights share an in-plane error: tilting one measured vector by 10″ in the
    /// plane of the two turns the Wahba solution by 5″; TRIAD on it as first vector, 10″.
    #[test]
    fn wahba_splits_an_in_plane_error_and_triad_does_not() {
        let (a, b) = boresights();
        let normal = Unit::new_normalize(a.cross(&b));
        let tilt = 10.0 / ARCSEC_PER_RAD;
        let a_bent = about(normal, tilt) * a;
        // The quaternion's angle, not the matrix trace's arccos (1e-7″ noise at 10″).
        let angle =
            |m: Matrix3<f64>| nalgebra::UnitQuaternion::from_matrix(&m).angle() * ARCSEC_PER_RAD;
        let wahba = angle(pair_attitude(
            PairSolver::Symmetric,
            [&a, &b],
            [&a_bent, &b],
        ));
        let triad = angle(pair_attitude(PairSolver::Triad, [&a, &b], [&a_bent, &b]));
        assert!((wahba - 5.0).abs() < 1e-6, "{wahba}″");
        assert!((triad - 10.0).abs() < 1e-6, "{triad}″");
    }

    #[test]
    fn no_thermal_error_and_exact_installations_give_no_lfe() {
        let simulator = Simulator::new(super::super::SimulatorConfig {
            thermal_scale: 0.0,
            noise: false,
            ..Default::default()
        })
        .unwrap();
        let span = simulator.run(simulator.config().reference_epoch, 60.0);
        let installations = simulator
            .true_installations()
            .map(|_, q| q.to_rotation_matrix());
        for e in &span.truth {
            for solver in [PairSolver::Triad, PairSolver::Symmetric] {
                let lfe = simulator.true_lfe(e, &installations, solver);
                for d in [lfe.ss12, lfe.ss13] {
                    let worst = d.yaw.abs().max(d.roll.abs()).max(d.pitch.abs());
                    assert!(worst < 1e-6, "{solver:?}: {d:?}");
                }
            }
        }
    }

    /// The angle between two rotations from the vector part (`angle_to`'s arccos is NaN at 0).
    fn apart_arcsec(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
        2.0 * (a.inverse() * b).imag().norm().asin() * ARCSEC_PER_RAD
    }

    /// Without thermal error and with the flown installations, the reference mode is the
    /// truth and the calibrated camera is the true mounting; a constant turn of every
    /// sensor's installation comes back in the camera as that turn.
    #[test]
    fn the_reference_mode_camera_absorbs_what_the_reference_mode_gets_wrong() {
        let simulator = Simulator::new(super::super::SimulatorConfig {
            thermal_scale: 0.0,
            noise: false,
            ..Default::default()
        })
        .unwrap();
        let span = simulator.run(simulator.config().reference_epoch, 60.0);
        let exact = simulator
            .true_installations()
            .map(|_, q| q.to_rotation_matrix());
        for solver in [PairSolver::Triad, PairSolver::Symmetric] {
            let camera = simulator.reference_mode_camera(&span.truth, &exact, solver);
            let off = apart_arcsec(&camera, &simulator.q_body_from_camera());
            assert!(off < 1e-6, "{solver:?}: {off}″");
        }
        // Installations turned by `turn` in the body frame: the solved attitude is
        // `R_truth·turnᵀ`, so E = turnᵀ and the camera becomes `turn·C`.
        let turn = UnitQuaternion::from_scaled_axis(Vector3::new(3.0, -2.0, 5.0) / ARCSEC_PER_RAD);
        let turned = exact.map(|_, r| turn.to_rotation_matrix() * r);
        let camera = simulator.reference_mode_camera(&span.truth, &turned, PairSolver::Symmetric);
        let off = apart_arcsec(&camera, &(turn * simulator.q_body_from_camera()));
        assert!(off < 1e-6, "{off}″");
    }
}
