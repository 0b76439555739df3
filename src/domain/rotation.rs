//! Rotation conventions of CONTRACT.md.
//!
//! A rotation named `r_a_from_b` maps coordinates in frame B to frame A
//! (`v_a = r_a_from_b * v_b`). Quaternions are Hamilton, scalar first, and
//! their matrix is nalgebra's `UnitQuaternion::to_rotation_matrix`. The LFE's
//! Euler angles follow the paper's eq (14): `R = R_Y(pitch)·R_X(roll)·R_Z(yaw)`
//! with active elementary rotations.

use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};

use super::Error;

/// Radians per arcsecond.
pub const ARCSEC: f64 = std::f64::consts::PI / (180.0 * 3600.0);

/// Largest departure from unit norm an input quaternion may have (CONTRACT.md).
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-3;

/// Yaw, roll and pitch of a small rotation, in arcseconds.
///
/// ```
/// use alfe::domain::rotation::YawRollPitch;
/// let e = YawRollPitch { yaw: 12.0, roll: -3.5, pitch: 40.0 };
/// let back = YawRollPitch::from_rotation(&e.to_rotation());
/// assert!((back.pitch - 40.0).abs() < 1e-9);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct YawRollPitch {
    pub yaw: f64,
    pub roll: f64,
    pub pitch: f64,
}

impl YawRollPitch {
    /// The angles in the order yaw, roll, pitch.
    pub fn to_array(self) -> [f64; 3] {
        [self.yaw, self.roll, self.pitch]
    }

    pub fn from_array([yaw, roll, pitch]: [f64; 3]) -> Self {
        Self { yaw, roll, pitch }
    }

    /// `R_Y(pitch)·R_X(roll)·R_Z(yaw)` (eq 14).
    pub fn to_rotation(self) -> Rotation3<f64> {
        compose_pitch_roll_yaw(self.pitch * ARCSEC, self.roll * ARCSEC, self.yaw * ARCSEC)
    }

    /// Inverse of [`Self::to_rotation`] for |roll| < 90°.
    pub fn from_rotation(r: &Rotation3<f64>) -> Self {
        let (pitch, roll, yaw) = decompose_pitch_roll_yaw(r);
        Self {
            yaw: yaw / ARCSEC,
            roll: roll / ARCSEC,
            pitch: pitch / ARCSEC,
        }
    }
}

/// Active rotation about X: `[[1,0,0],[0,c,−s],[0,s,c]]`.
pub fn r_x(a: f64) -> Rotation3<f64> {
    let (s, c) = a.sin_cos();
    Rotation3::from_matrix_unchecked(Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c))
}

/// Active rotation about Y: `[[c,0,s],[0,1,0],[−s,0,c]]`.
pub fn r_y(a: f64) -> Rotation3<f64> {
    let (s, c) = a.sin_cos();
    Rotation3::from_matrix_unchecked(Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c))
}

/// Active rotation about Z: `[[c,−s,0],[s,c,0],[0,0,1]]`.
pub fn r_z(a: f64) -> Rotation3<f64> {
    let (s, c) = a.sin_cos();
    Rotation3::from_matrix_unchecked(Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0))
}

/// `R_Y(pitch)·R_X(roll)·R_Z(yaw)`, angles in radians.
pub fn compose_pitch_roll_yaw(pitch: f64, roll: f64, yaw: f64) -> Rotation3<f64> {
    r_y(pitch) * r_x(roll) * r_z(yaw)
}

/// `(pitch, roll, yaw)` in radians with `R = R_Y(pitch)·R_X(roll)·R_Z(yaw)`.
///
/// With `R_X·R_Z` expanded, row 1 of R is `[cos φ sin ψ, cos φ cos ψ, −sin φ]`
/// and column 2 is `[sin θ cos φ, −sin φ, cos θ cos φ]`. At |roll| = 90° (gimbal
/// lock) only pitch + yaw is defined; yaw is then reported as 0.
pub fn decompose_pitch_roll_yaw(r: &Rotation3<f64>) -> (f64, f64, f64) {
    let m = r.matrix();
    // Entries of a rotation are at most 1: the plain root neither overflows nor underflows.
    let cos_roll = (m[(1, 0)] * m[(1, 0)] + m[(1, 1)] * m[(1, 1)]).sqrt();
    let roll = atan2_fast_near_zero(-m[(1, 2)], cos_roll);
    if cos_roll > 1e-12 {
        let yaw = atan2_fast_near_zero(m[(1, 0)], m[(1, 1)]);
        let pitch = atan2_fast_near_zero(m[(0, 2)], m[(2, 2)]);
        (pitch, roll, yaw)
    } else {
        // R = R_Y(θ)·R_X(±90°)·R_Z(ψ): only θ ± ψ is observable; take ψ = 0.
        let pitch = (-m[(2, 0)]).atan2(m[(0, 0)]);
        (pitch, roll, 0.0)
    }
}

/// `y.atan2(x)`, by its Taylor series when the angle is below 10⁻³ rad (the mode
/// differences and the LFE are arcsec): the first omitted term, r⁹/9 ≤ 1.2·10⁻²⁸, is far
/// below the rounding of the result, and the series costs a fifth of `atan2`.
///
/// ```
/// use alfe::domain::rotation::atan2_fast_near_zero;
/// for (y, x) in [(4.8e-4, 0.9999), (-3e-7, 1.0), (0.5, 0.8), (1.0, -1.0), (0.0, 0.0)] {
///     let (fast, exact) = (atan2_fast_near_zero(y, x), f64::atan2(y, x));
///     assert!((fast - exact).abs() <= 2.0 * f64::EPSILON * exact.abs(), "{y} {x}");
/// }
/// ```
#[inline]
pub fn atan2_fast_near_zero(y: f64, x: f64) -> f64 {
    if x > 0.0 && y.abs() <= 1e-3 * x {
        let r = y / x;
        let r2 = r * r;
        r * (1.0 - r2 * (1.0 / 3.0 - r2 * (1.0 / 5.0 - r2 * (1.0 / 7.0))))
    } else {
        y.atan2(x)
    }
}

/// The third column of a sensor's rotation: its boresight (+Z) in the outer frame.
pub fn boresight(r_outer_from_sensor: &Rotation3<f64>) -> Vector3<f64> {
    r_outer_from_sensor.matrix().column(2).into_owned()
}

/// The boresight (+Z) of a sensor whose attitude is `q_outer_from_sensor`: the third
/// column of its matrix, computed without forming the other two.
pub fn boresight_of(q_outer_from_sensor: &UnitQuaternion<f64>) -> Vector3<f64> {
    let q = q_outer_from_sensor.quaternion();
    let (w, x, y, z) = (q.w, q.i, q.j, q.k);
    Vector3::new(
        2.0 * (x * z + w * y),
        2.0 * (y * z - w * x),
        1.0 - 2.0 * (x * x + y * y),
    )
}

/// Parse a quaternion given as `w, x, y, z`: finite and within
/// [`QUATERNION_NORM_TOLERANCE`] of unit norm, then normalised.
///
/// ```
/// use alfe::domain::rotation::checked_unit_quaternion;
/// assert!(checked_unit_quaternion(1.0005, 0.0, 0.0, 0.0).is_ok());
/// assert!(checked_unit_quaternion(0.9, 0.0, 0.0, 0.0).is_err());
/// assert!(checked_unit_quaternion(f64::NAN, 0.0, 0.0, 1.0).is_err());
/// ```
pub fn checked_unit_quaternion(
    w: f64,
    x: f64,
    y: f64,
    z: f64,
) -> Result<UnitQuaternion<f64>, Error> {
    let q = Quaternion::new(w, x, y, z);
    if ![w, x, y, z].iter().all(|c| c.is_finite()) {
        return Err(Error::NonFiniteQuaternion);
    }
    let norm = q.norm();
    if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
        return Err(Error::NonUnitQuaternion { norm });
    }
    Ok(UnitQuaternion::from_quaternion(q))
}

/// The rotation nearest to `m` in the Frobenius sense (SVD: `U·Vᵀ`, det fixed to +1).
///
/// Used to orthonormalise the three separately estimated axes of eq (4–6).
pub fn nearest_rotation(m: &Matrix3<f64>) -> Result<Rotation3<f64>, Error> {
    if !m.iter().all(|v| v.is_finite()) {
        return Err(Error::Degenerate("matrix to orthonormalise is not finite"));
    }
    let svd = m.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(Error::Degenerate("SVD did not converge"));
    };
    if svd.singular_values.min() < 1e-6 * svd.singular_values.max().max(f64::MIN_POSITIVE) {
        return Err(Error::Degenerate(
            "axes to orthonormalise are (nearly) coplanar",
        ));
    }
    let mut fix = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        fix[(2, 2)] = -1.0;
    }
    Ok(Rotation3::from_matrix_unchecked(u * fix * v_t))
}

/// Angle between two unit vectors, robust for tiny angles (via atan2 of cross and dot).
pub fn angle_between(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.cross(b).norm().atan2(a.dot(b))
}

/// Rotation angle of `r` in arcsec.
pub fn rotation_angle_arcsec(r: &Rotation3<f64>) -> f64 {
    UnitQuaternion::from_rotation_matrix(r).angle() / ARCSEC
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    #[test]
    fn elementary_rotations_match_contract_matrices() {
        let a = 0.3f64;
        let (s, c) = a.sin_cos();
        assert_relative_eq!(r_x(a).matrix()[(1, 2)], -s);
        assert_relative_eq!(r_y(a).matrix()[(0, 2)], s);
        assert_relative_eq!(r_z(a).matrix()[(1, 0)], s);
        assert_relative_eq!(r_z(a).matrix()[(0, 0)], c);
        // Active rotation about Z takes +X towards +Y.
        assert_relative_eq!(
            r_z(std::f64::consts::FRAC_PI_2) * Vector3::x(),
            Vector3::y(),
            epsilon = 1e-15
        );
    }

    #[test]
    fn quaternion_matrix_is_the_contract_formula() {
        let q = checked_unit_quaternion(0.5, 0.1, -0.7, 0.3).unwrap_err();
        assert!(matches!(q, Error::NonUnitQuaternion { .. }));
        let q = UnitQuaternion::from_quaternion(Quaternion::new(0.5, 0.1, -0.7, 0.3));
        let (w, x, y, z) = (q.w, q.i, q.j, q.k);
        let expected = Matrix3::new(
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        );
        assert_relative_eq!(*q.to_rotation_matrix().matrix(), expected, epsilon = 1e-15);
    }

    #[test]
    fn decomposes_at_gimbal_lock() {
        let r = compose_pitch_roll_yaw(0.4, std::f64::consts::FRAC_PI_2, 0.0);
        let (p, roll, y) = decompose_pitch_roll_yaw(&r);
        assert_relative_eq!(roll, std::f64::consts::FRAC_PI_2, epsilon = 1e-7);
        assert_relative_eq!(compose_pitch_roll_yaw(p, roll, y), r, epsilon = 1e-7);
    }

    #[test]
    fn boresight_of_quaternion_is_the_third_matrix_column() {
        let q = UnitQuaternion::from_euler_angles(0.3, -1.2, 2.5);
        let third = boresight(&q.to_rotation_matrix());
        assert!((boresight_of(&q) - third).norm() < 1e-15);
    }

    #[test]
    fn nearest_rotation_fixes_small_skew() {
        let r = compose_pitch_roll_yaw(0.1, -0.2, 0.3);
        let mut m = *r.matrix();
        m[(0, 1)] += 1e-6;
        let fixed = nearest_rotation(&m).unwrap();
        assert_relative_eq!(fixed.matrix().determinant(), 1.0, epsilon = 1e-12);
        assert!(rotation_angle_arcsec(&(fixed * r.inverse())) < 1.0);
        assert!(nearest_rotation(&Matrix3::zeros()).is_err());
        assert!(nearest_rotation(&Matrix3::from_element(f64::NAN)).is_err());
    }

    proptest! {
        #[test]
        fn the_small_angle_series_is_atan2(r in -1.2e-3f64..1.2e-3, x in 1e-3f64..2.0) {
            let y = r * x;
            let (fast, exact) = (atan2_fast_near_zero(y, x), y.atan2(x));
            prop_assert!((fast - exact).abs() <= 2.0 * f64::EPSILON * exact.abs(), "{fast} {exact}");
        }

        #[test]
        fn euler_round_trip(p in -3.1f64..3.1, roll in -1.5f64..1.5, y in -3.1f64..3.1) {
            let r = compose_pitch_roll_yaw(p, roll, y);
            let (p2, r2, y2) = decompose_pitch_roll_yaw(&r);
            prop_assert!((p - p2).abs() < 1e-9 && (roll - r2).abs() < 1e-9 && (y - y2).abs() < 1e-9);
        }

        #[test]
        fn euler_near_gimbal_lock_recomposes(p in -3.1f64..3.1, eps in -1e-6f64..1e-6, y in -3.1f64..3.1) {
            let r = compose_pitch_roll_yaw(p, std::f64::consts::FRAC_PI_2 - eps.abs(), y);
            let (p2, r2, y2) = decompose_pitch_roll_yaw(&r);
            let back = compose_pitch_roll_yaw(p2, r2, y2);
            prop_assert!(rotation_angle_arcsec(&(back * r.inverse())) < 1e-2);
        }

        #[test]
        fn q_and_minus_q_are_one_rotation(w in -1f64..1., x in -1f64..1., y in -1f64..1., z in -1f64..1.) {
            let q = Quaternion::new(w, x, y, z);
            prop_assume!(q.norm() > 0.1);
            let a = UnitQuaternion::from_quaternion(q);
            let b = UnitQuaternion::from_quaternion(-q);
            prop_assert!((a.to_rotation_matrix().matrix() - b.to_rotation_matrix().matrix()).abs().max() < 1e-14);
            prop_assert!(a.angle_to(&b) < 1e-7);
        }

        #[test]
        fn quaternion_matrix_round_trip(w in -1f64..1., x in -1f64..1., y in -1f64..1., z in -1f64..1.) {
            let q = Quaternion::new(w, x, y, z);
            prop_assume!(q.norm() > 0.1);
            let a = UnitQuaternion::from_quaternion(q);
            let back = UnitQuaternion::from_rotation_matrix(&a.to_rotation_matrix());
            prop_assert!(a.angle_to(&back) < 1e-7);
        }
    }
}
