//! Boresight-only dual-sensor attitude (METHOD step 1, eq 2–3).
//!
//! A star sensor's boresight is about ten times better than its roll about it,
//! so a pair's body attitude is solved from the two boresights alone.

use nalgebra::{Matrix3, Rotation3, Vector3};

use super::Error;
use super::lanes::{self, F64x4, Matrix3x4, Vector3x4};

/// How two boresights are turned into an attitude.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PairSolver {
    /// The paper's TRIAD (eq 2–3): the first sensor's boresight is trusted exactly and
    /// the second only fixes the rotation about it.
    Triad,
    /// Equal-weight optimal two-vector solution: TRIAD on the bisector `a + b` and the
    /// normal `a × b`. This is the Wahba-optimal attitude for two equally weighted
    /// vectors, so each boresight's noise is shared instead of one taking it all.
    #[default]
    Symmetric,
}

/// Three orthonormal vectors, as the columns of a matrix.
fn triad(first: &Vector3<f64>, second: &Vector3<f64>) -> Result<Matrix3<f64>, Error> {
    let f1 = first.normalize();
    let normal = first.cross(second);
    let n = normal.norm();
    if n.is_nan() || n <= 1e-9 {
        return Err(Error::Degenerate("the two boresights are parallel"));
    }
    let f2 = normal / n;
    Ok(Matrix3::from_columns(&[f1, f2, f1.cross(&f2)]))
}

impl PairSolver {
    /// The (unnormalised) pair of vectors this solver runs TRIAD on.
    fn anchor_vectors(self, a: &Vector3<f64>, b: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
        match self {
            PairSolver::Triad => (*a, *b),
            PairSolver::Symmetric => (a + b, *b - a),
        }
    }
}

/// A pair's installed boresights in the body frame, with their triad precomputed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairGeometry {
    solver: PairSolver,
    body_triad_transposed: Matrix3<f64>,
}

impl PairGeometry {
    /// From the body-frame boresights `zb_a`, `zb_b` of the pair's two sensors.
    pub fn new(
        solver: PairSolver,
        zb_a: &Vector3<f64>,
        zb_b: &Vector3<f64>,
    ) -> Result<Self, Error> {
        let (first, second) = solver.anchor_vectors(zb_a, zb_b);
        Ok(Self {
            solver,
            body_triad_transposed: triad(&first, &second)?.transpose(),
        })
    }

    /// From the pair's installations `R_body_from_sensor`.
    pub fn from_installations(
        solver: PairSolver,
        r_body_from_a: &Rotation3<f64>,
        r_body_from_b: &Rotation3<f64>,
    ) -> Result<Self, Error> {
        let col = |r: &Rotation3<f64>| r.matrix().column(2).into_owned();
        Self::new(solver, &col(r_body_from_a), &col(r_body_from_b))
    }

    /// `R_j2000_from_body = [F1 F2 F3]·[f1 f2 f3]ᵀ` from the measured J2000 boresights.
    ///
    /// ```
    /// use alfe::domain::attitude::{PairGeometry, PairSolver};
    /// use nalgebra::{Rotation3, Vector3};
    /// let (za, zb) = (Vector3::new(0.6, 0.0, -0.8), Vector3::new(-0.3, 0.5, -0.8).normalize());
    /// let truth = Rotation3::from_euler_angles(0.1, -0.4, 2.0);
    /// let g = PairGeometry::new(PairSolver::Symmetric, &za, &zb).unwrap();
    /// let r = g.r_j2000_from_body(&(truth * za), &(truth * zb)).unwrap();
    /// assert!(r.angle_to(&truth) < 1e-12);
    /// ```
    pub fn r_j2000_from_body(
        &self,
        z_a_j2000: &Vector3<f64>,
        z_b_j2000: &Vector3<f64>,
    ) -> Result<Rotation3<f64>, Error> {
        let (first, second) = self.solver.anchor_vectors(z_a_j2000, z_b_j2000);
        let measured = triad(&first, &second)?;
        Ok(Rotation3::from_matrix_unchecked(
            measured * self.body_triad_transposed,
        ))
    }

    /// [`Self::r_j2000_from_body`] of four epochs at once, or `None` when the boresights of
    /// any of them are parallel.
    pub fn r_j2000_from_body_x4(
        &self,
        z_a_j2000: &Vector3x4,
        z_b_j2000: &Vector3x4,
    ) -> Option<Matrix3x4> {
        let (first, second) = match self.solver {
            PairSolver::Triad => (*z_a_j2000, *z_b_j2000),
            PairSolver::Symmetric => (
                lanes::add(z_a_j2000, z_b_j2000),
                lanes::sub(z_b_j2000, z_a_j2000),
            ),
        };
        // `triad`, lane by lane.
        let normal = lanes::cross(&first, &second);
        let n = lanes::norm(&normal);
        if n.to_array().iter().any(|&n| n.is_nan() || n <= 1e-9) {
            return None;
        }
        let f1 = lanes::div(&first, lanes::norm(&first));
        let f2 = lanes::div(&normal, n);
        let f3 = lanes::cross(&f1, &f2);
        let body = &self.body_triad_transposed;
        Some(std::array::from_fn(|i| {
            std::array::from_fn(|j| {
                let b = |k: usize| F64x4::splat(body[(k, j)]);
                f1[i] * b(0) + f2[i] * b(1) + f3[i] * b(2)
            })
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::rotation::ARCSEC;

    fn geometry() -> (Vector3<f64>, Vector3<f64>) {
        (
            Vector3::new(0.64, 0.0, -0.77).normalize(),
            Vector3::new(-0.32, 0.55, -0.77).normalize(),
        )
    }

    #[test]
    fn both_solvers_are_exact_without_noise() {
        let (za, zb) = geometry();
        let truth = Rotation3::from_euler_angles(1.0, -0.3, 0.7);
        for solver in [PairSolver::Triad, PairSolver::Symmetric] {
            let g = PairGeometry::new(solver, &za, &zb).unwrap();
            let r = g.r_j2000_from_body(&(truth * za), &(truth * zb)).unwrap();
            assert!(r.angle_to(&truth) < 1e-12, "{solver:?}");
        }
    }

    #[test]
    fn triad_keeps_first_boresight_and_symmetric_splits_the_error() {
        let (za, zb) = geometry();
        // Tilt the measured first boresight by 10″ within the plane of the two.
        let axis = nalgebra::Unit::new_normalize(za.cross(&zb));
        let za_bad = Rotation3::from_axis_angle(&axis, 10.0 * ARCSEC) * za;
        let triad = PairGeometry::new(PairSolver::Triad, &za, &zb).unwrap();
        let sym = PairGeometry::new(PairSolver::Symmetric, &za, &zb).unwrap();
        let e_triad = triad.r_j2000_from_body(&za_bad, &zb).unwrap().angle() / ARCSEC;
        let e_sym = sym.r_j2000_from_body(&za_bad, &zb).unwrap().angle() / ARCSEC;
        assert!((e_triad - 10.0).abs() < 1e-6, "{e_triad}");
        assert!((e_sym - 5.0).abs() < 1e-3, "{e_sym}");
    }

    #[test]
    fn four_epochs_at_once_match_one_at_a_time() {
        let (za, zb) = geometry();
        let truths = [
            (1.0, -0.3, 0.7),
            (0.0, 0.0, 0.0),
            (-2.5, 1.2, 3.0),
            (0.4, 0.4, -0.4),
        ]
        .map(|(r, p, y)| Rotation3::from_euler_angles(r, p, y));
        let lanes_of = |v: [Vector3<f64>; 4]| -> Vector3x4 {
            std::array::from_fn(|k| F64x4::new(std::array::from_fn(|l| v[l][k])))
        };
        let (a, b) = (truths.map(|r| r * za), truths.map(|r| r * zb));
        for solver in [PairSolver::Triad, PairSolver::Symmetric] {
            let g = PairGeometry::new(solver, &za, &zb).unwrap();
            let four = g.r_j2000_from_body_x4(&lanes_of(a), &lanes_of(b)).unwrap();
            for l in 0..4 {
                let one = g.r_j2000_from_body(&a[l], &b[l]).unwrap();
                for (i, j) in (0..3).flat_map(|i| (0..3).map(move |j| (i, j))) {
                    // The same operations in the same order: the same bits.
                    let (fast, exact) = (four[i][j].to_array()[l], one.matrix()[(i, j)]);
                    assert_eq!(fast, exact, "{solver:?} lane {l} ({i}, {j})");
                }
            }
            let mut parallel = a;
            parallel[2] = b[2];
            assert!(
                g.r_j2000_from_body_x4(&lanes_of(parallel), &lanes_of(b))
                    .is_none()
            );
        }
    }

    #[test]
    fn parallel_boresights_are_refused() {
        let z = Vector3::z();
        assert!(PairGeometry::new(PairSolver::Triad, &z, &z).is_err());
        let g = PairGeometry::new(PairSolver::Symmetric, &z, &Vector3::x()).unwrap();
        assert!(g.r_j2000_from_body(&z, &z).is_err());
        assert!(g.r_j2000_from_body(&Vector3::repeat(f64::NAN), &z).is_err());
    }
}
