//! Four epochs at once: the vector arithmetic of the installation calibration and the LFE
//! extraction with every number a [`F64x4`] of four consecutive rows, so that a day's 345 600
//! epochs run two to a vector instruction. Same formulas and the same order of operations as the scalar functions
//! they mirror ([`crate::domain::rotation`], [`crate::domain::attitude`]); what the fast
//! formulas do not cover in some lane (parallel boresights, gimbal lock, an angle beyond the
//! small-angle series) gives `None`, and the caller takes those rows one at a time.

use nalgebra::UnitQuaternion;

use super::rotation::ARCSEC;

pub use wide::f64x4 as F64x4;

/// Epochs per vector.
pub const LANES: usize = 4;

/// Four vectors, component by component.
pub type Vector3x4 = [F64x4; 3];

/// Four 3×3 matrices, `m[row][column]`.
pub type Matrix3x4 = [[F64x4; 3]; 3];

pub fn add(a: &Vector3x4, b: &Vector3x4) -> Vector3x4 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

pub fn sub(a: &Vector3x4, b: &Vector3x4) -> Vector3x4 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// `a × b`, as nalgebra computes it.
pub fn cross(a: &Vector3x4, b: &Vector3x4) -> Vector3x4 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

pub fn dot(a: &Vector3x4, b: &Vector3x4) -> F64x4 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub fn norm(a: &Vector3x4) -> F64x4 {
    dot(a, a).sqrt()
}

pub fn div(a: &Vector3x4, d: F64x4) -> Vector3x4 {
    [a[0] / d, a[1] / d, a[2] / d]
}

/// Lane `l` of four vectors set to `v`.
pub fn set_lane(a: &mut Vector3x4, l: usize, v: &nalgebra::Vector3<f64>) {
    for (component, &value) in a.iter_mut().zip(v.iter()) {
        let mut lanes = component.to_array();
        lanes[l] = value;
        *component = F64x4::new(lanes);
    }
}

/// [`crate::domain::rotation::boresight_of`] of four quaternions.
pub fn boresight_of(q_outer_from_sensor: &[UnitQuaternion<f64>; LANES]) -> Vector3x4 {
    let component = |k: usize| F64x4::new(q_outer_from_sensor.map(|q| q.coords[k]));
    let (x, y, z, w) = (component(0), component(1), component(2), component(3));
    let two = F64x4::splat(2.0);
    [
        two * (x * z + w * y),
        two * (y * z - w * x),
        F64x4::ONE - two * (x * x + y * y),
    ]
}

/// `UnitQuaternion::to_rotation_matrix` of four quaternions, nalgebra's formula term by term.
pub fn rotation_matrix_of(q: &[UnitQuaternion<f64>; LANES]) -> Matrix3x4 {
    let component = |k: usize| F64x4::new(q.map(|q| q.coords[k]));
    let (i, j, k, w) = (component(0), component(1), component(2), component(3));
    let two = F64x4::splat(2.0);
    let (ww, ii, jj, kk) = (w * w, i * i, j * j, k * k);
    let (ij, wk, wj, ik) = (i * j * two, w * k * two, w * j * two, i * k * two);
    let (jk, wi) = (j * k * two, w * i * two);
    [
        [ww + ii - jj - kk, ij - wk, wj + ik],
        [wk + ij, ww - ii + jj - kk, jk - wi],
        [ik - wj, wi + jk, ww - ii - jj + kk],
    ]
}

/// `(aᵀ·b)[i][j]`: column i of `a` dotted with column j of `b`, in nalgebra's order.
fn column_dot(a: &Matrix3x4, i: usize, b: &Matrix3x4, j: usize) -> F64x4 {
    a[0][i] * b[0][j] + a[1][i] * b[1][j] + a[2][i] * b[2][j]
}

/// `aᵀ·b` of four pairs of matrices, as nalgebra's `a.transpose() * b`.
pub fn transpose_mul(a: &Matrix3x4, b: &Matrix3x4) -> Matrix3x4 {
    std::array::from_fn(|i| std::array::from_fn(|j| column_dot(a, i, b, j)))
}

/// Lane `l` of four matrices.
pub fn matrix_lane(m: &Matrix3x4, l: usize) -> nalgebra::Matrix3<f64> {
    nalgebra::Matrix3::from_fn(|i, j| m[i][j].to_array()[l])
}

/// Whether `check` holds in every lane of `a` and `b`.
fn all_lanes(a: F64x4, b: F64x4, check: impl Fn(f64, f64) -> bool) -> bool {
    let (a, b) = (a.to_array(), b.to_array());
    (0..LANES).all(|l| check(a[l], b[l]))
}

/// [`crate::domain::rotation::atan2_fast_near_zero`]'s series in every lane, or `None` when
/// some lane is outside its reach (`x > 0`, `|y| ≤ 10⁻³·x`).
pub fn atan2_near_zero(y: F64x4, x: F64x4) -> Option<F64x4> {
    if !all_lanes(y, x, |y, x| x > 0.0 && y.abs() <= 1e-3 * x) {
        return None;
    }
    let r = y / x;
    let r2 = r * r;
    let [third, fifth, seventh] = [3.0, 5.0, 7.0].map(|k| F64x4::splat(1.0 / k));
    Some(r * (F64x4::ONE - r2 * (third - r2 * (fifth - r2 * seventh))))
}

/// `(yaw, roll, pitch)` in arcsec of `D = aᵀ·b` for rotations `a`, `b` (eq 7's mode
/// difference `R_pᵀ·R_23`), by [`crate::domain::rotation::decompose_pitch_roll_yaw`]'s
/// formulas from the five entries of `D` they read; `None` near gimbal lock or beyond the
/// small-angle series.
pub fn yaw_roll_pitch_arcsec_of_relative(a: &Matrix3x4, b: &Matrix3x4) -> Option<[F64x4; 3]> {
    let d = |i: usize, j: usize| column_dot(a, i, b, j);
    let (d10, d11) = (d(1, 0), d(1, 1));
    let cos_roll = (d10 * d10 + d11 * d11).sqrt();
    if !all_lanes(cos_roll, cos_roll, |c, _| c > 1e-12) {
        return None;
    }
    let roll = atan2_near_zero(F64x4::ZERO - d(1, 2), cos_roll)?;
    let yaw = atan2_near_zero(d10, d11)?;
    let pitch = atan2_near_zero(d(0, 2), d(2, 2))?;
    let per_arcsec = F64x4::splat(ARCSEC);
    Some([yaw / per_arcsec, roll / per_arcsec, pitch / per_arcsec])
}

#[cfg(test)]
mod tests {
    use nalgebra::{Rotation3, Vector3};

    use super::*;
    use crate::domain::YawRollPitch;
    use crate::domain::rotation::atan2_fast_near_zero;

    fn lanes_of(v: [Vector3<f64>; LANES]) -> Vector3x4 {
        std::array::from_fn(|k| F64x4::new(std::array::from_fn(|l| v[l][k])))
    }

    fn matrices_of(r: [Rotation3<f64>; LANES]) -> Matrix3x4 {
        std::array::from_fn(|i| {
            std::array::from_fn(|j| F64x4::new(std::array::from_fn(|l| r[l].matrix()[(i, j)])))
        })
    }

    #[test]
    fn vector_arithmetic_is_nalgebras_lane_by_lane() {
        let a = [0.3, -1.2, 2.0, 0.01].map(|s| Vector3::new(s, 1.0 - s, 0.5 * s + 0.2));
        let b = [1.0, 0.2, -0.7, 3.0].map(|s| Vector3::new(-s, 0.3, s * s));
        let (la, lb) = (lanes_of(a), lanes_of(b));
        for l in 0..LANES {
            let lane = |v: &Vector3x4| {
                Vector3::new(v[0].to_array()[l], v[1].to_array()[l], v[2].to_array()[l])
            };
            assert_eq!(lane(&cross(&la, &lb)), a[l].cross(&b[l]));
            assert_eq!(lane(&add(&la, &lb)), a[l] + b[l]);
            assert_eq!(lane(&sub(&la, &lb)), a[l] - b[l]);
            assert_eq!(norm(&la).to_array()[l], a[l].norm());
        }
    }

    /// Four attitudes, the identity among them.
    fn four_quaternions() -> [UnitQuaternion<f64>; LANES] {
        [
            (0.3, -1.2, 2.5),
            (0.0, 0.0, 0.0),
            (-2.9, 0.4, 1.0),
            (1.5, 1.5, -0.1),
        ]
        .map(|(r, p, y)| UnitQuaternion::from_euler_angles(r, p, y))
    }

    #[test]
    fn boresights_are_the_scalar_boresights() {
        let q = four_quaternions();
        let z = boresight_of(&q);
        for (l, q) in q.iter().enumerate() {
            let scalar = crate::domain::rotation::boresight_of(q);
            assert_eq!(z.map(|v| v.to_array()[l]), [scalar.x, scalar.y, scalar.z]);
        }
    }

    #[test]
    fn rotation_matrices_and_products_are_nalgebras_to_the_bit() {
        let q = four_quaternions();
        let other = q.map(|q| q * UnitQuaternion::from_euler_angles(0.2, 0.1, -0.7));
        let (m, n) = (rotation_matrix_of(&q), rotation_matrix_of(&other));
        let product = transpose_mul(&m, &n);
        for l in 0..LANES {
            let (r, s) = (q[l].to_rotation_matrix(), other[l].to_rotation_matrix());
            assert_eq!(matrix_lane(&m, l), *r.matrix());
            assert_eq!(matrix_lane(&product, l), *(r.inverse() * s).matrix());
        }
    }

    #[test]
    fn the_series_is_the_scalar_series_and_refuses_what_it_does_not_cover() {
        let (y, x) = ([4.8e-4, -3e-7, 0.0, 1e-9], [0.9999, 1.0, 0.5, 1.0]);
        let fast = atan2_near_zero(F64x4::new(y), F64x4::new(x)).unwrap();
        for l in 0..LANES {
            assert_eq!(fast.to_array()[l], atan2_fast_near_zero(y[l], x[l]));
        }
        let too_big = F64x4::new([1e-4, 1e-4, 2e-3, 1e-4]);
        assert!(atan2_near_zero(too_big, F64x4::ONE).is_none());
        assert!(atan2_near_zero(F64x4::ZERO, F64x4::new([1.0, 1.0, -1.0, 1.0])).is_none());
    }

    #[test]
    fn mode_differences_match_the_scalar_decomposition() {
        let base = [
            (0.1, -0.4, 2.0),
            (1.0, 0.2, -0.3),
            (-2.0, 0.7, 0.9),
            (0.0, 0.0, 0.0),
        ]
        .map(|(r, p, y)| Rotation3::from_euler_angles(r, p, y));
        let small = [
            (3e-5, -1e-5, 2e-5),
            (-4e-4, 1e-4, 0.0),
            (1e-6, 2e-6, -3e-6),
            (0.0, 0.0, 0.0),
        ]
        .map(|(r, p, y)| Rotation3::from_euler_angles(r, p, y));
        let other: [Rotation3<f64>; LANES] = std::array::from_fn(|l| base[l] * small[l]);
        let [yaw, roll, pitch] =
            yaw_roll_pitch_arcsec_of_relative(&matrices_of(base), &matrices_of(other)).unwrap();
        for l in 0..LANES {
            let scalar = YawRollPitch::from_rotation(&(base[l].inverse() * other[l]));
            let lanes = [yaw, roll, pitch].map(|v| v.to_array()[l]);
            for (fast, exact) in lanes.into_iter().zip(scalar.to_array()) {
                // The five entries are the column dot products in nalgebra's order: the same bits.
                assert_eq!(fast, exact, "lane {l}");
            }
        }
        let large = matrices_of([Rotation3::from_euler_angles(0.0, 0.0, 0.5); LANES]);
        let identity = matrices_of([Rotation3::identity(); LANES]);
        assert!(yaw_roll_pitch_arcsec_of_relative(&identity, &large).is_none());
    }
}
