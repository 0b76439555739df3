//! On-orbit installation calibration (METHOD step 2, eq 2–6).
//!
//! Launch shifts the ground-measured installations by hundreds of arcsec. The
//! reference triad built from ss2/ss3 (ground values `f`, measurements `F`) fixes
//! the body frame at every epoch; each axis of every sensor is then the mean of
//! its measured J2000 direction seen in that frame, orthonormalised by SVD.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion};

use super::attitude::{PairGeometry, PairSolver};
use super::rotation::{ARCSEC, angle_between, nearest_rotation, rotation_angle_arcsec};
use super::telemetry::AlignedTelemetry;
use super::{Error, PerSensor, Sensor, lanes};

/// The installation of each sensor, `R_body_from_sensor`.
pub type Installations = PerSensor<Rotation3<f64>>;

/// Result of one on-orbit installation calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct InstallationCalibration {
    /// On-orbit `R_body_from_sensor` for each sensor.
    pub installations: Installations,
    /// Rotation from the ground value to the on-orbit one, arcsec.
    pub correction_arcsec: PerSensor<f64>,
    /// Angle between the averaged (pre-SVD) axes and the orthonormalised ones,
    /// `[x, y, z]` in arcsec: how far from orthogonal the raw estimates were.
    pub orthonormalisation_arcsec: PerSensor<[f64; 3]>,
    /// Epochs that went into the averages.
    pub epochs_used: usize,
}

/// Convert config quaternions to rotations.
pub fn installations_from_quaternions(q: &PerSensor<UnitQuaternion<f64>>) -> Installations {
    q.map(|_, q| q.to_rotation_matrix())
}

/// `R_body_from_j2000(t)·R_j2000_from_sensor(t)` of each sensor at telemetry row `row`, the body
/// frame from the reference triad; `None` if its boresights are parallel.
fn products_one(
    reference: &PairGeometry,
    telemetry: &AlignedTelemetry,
    row: usize,
) -> Option<PerSensor<Matrix3<f64>>> {
    let r = PerSensor::from_fn(|sensor| {
        telemetry
            .q_j2000_from_sensor(sensor, row)
            .to_rotation_matrix()
    });
    let r_j2000_from_body = reference
        .r_j2000_from_body(
            &r.ss2.matrix().column(2).into(),
            &r.ss3.matrix().column(2).into(),
        )
        .ok()?;
    let r_body_from_j2000 = r_j2000_from_body.inverse();
    Some(r.map(|_, r| *(r_body_from_j2000 * r).matrix()))
}

/// [`products_one`] of rows `row..row + 4` by [`lanes`], the same formulas; `None` if the
/// boresights of any of them are parallel.
fn products_x4(
    reference: &PairGeometry,
    telemetry: &AlignedTelemetry,
    row: usize,
) -> Option<[PerSensor<Matrix3<f64>>; lanes::LANES]> {
    let r = telemetry
        .quaternions::<{ lanes::LANES }>(row)
        .map(|_, q| lanes::rotation_matrix_of(q));
    let boresight = |m: &lanes::Matrix3x4| [m[0][2], m[1][2], m[2][2]];
    let r_j2000_from_body =
        reference.r_j2000_from_body_x4(&boresight(&r.ss2), &boresight(&r.ss3))?;
    let products = r.map(|_, r| lanes::transpose_mul(&r_j2000_from_body, r));
    Some(std::array::from_fn(|l| {
        products.map(|_, p| lanes::matrix_lane(p, l))
    }))
}

/// Calibrate every sensor's installation from the rows where all three are valid.
///
/// Eq (4–6): for sensor i and axis k, `N = mean_t [A_k·F1, A_k·F2, A_k·F3]ᵀ` and the
/// axis in the body frame is `Mᵀ N` with `M = [f1 f2 f3]ᵀ`. Summed over the axes this is
/// `[f1 f2 f3] · mean_t([F1 F2 F3]ᵀ · R_j2000_from_sensor_i(t))`, computed here in one
/// matrix product per epoch. The reference triad is the paper's TRIAD anchored on
/// ss2, so ss2's boresight keeps its ground value and ss2/ss3 define the body frame.
pub fn calibrate_installations(
    telemetry: &AlignedTelemetry,
    ground: &Installations,
    min_epochs: usize,
) -> Result<InstallationCalibration, Error> {
    let reference = PairGeometry::from_installations(PairSolver::Triad, &ground.ss2, &ground.ss3)?;
    let mut sums = PerSensor::<Matrix3<f64>>::default();
    let mut used = 0usize;
    let mut add = |products: PerSensor<Matrix3<f64>>| {
        for s in Sensor::ALL {
            *sums.get_mut(s) += products.get(s);
        }
        used += 1;
    };
    // Four rows at a time where all four are valid and not degenerate (the same products,
    // added in row order), else one by one.
    let mut row = 0;
    while row < telemetry.len() {
        let four = (row + lanes::LANES <= telemetry.len()
            && (row..row + lanes::LANES).all(|i| telemetry.all_valid(i)))
        .then(|| products_x4(&reference, telemetry, row))
        .flatten();
        if let Some(four) = four {
            four.into_iter().for_each(&mut add);
            row += lanes::LANES;
        } else {
            // A degenerate epoch (parallel boresights) carries no information.
            if telemetry.all_valid(row)
                && let Some(products) = products_one(&reference, telemetry, row)
            {
                add(products);
            }
            row += 1;
        }
    }
    if used < min_epochs.max(1) {
        return Err(Error::InsufficientData(format!(
            "installation calibration needs at least {} epochs with all three sensors valid, found {used}",
            min_epochs.max(1)
        )));
    }
    let mut orthonormalisation_arcsec = PerSensor::<[f64; 3]>::default();
    let mut installations = *ground;
    for s in Sensor::ALL {
        let mean = sums.get(s) / used as f64;
        let r = nearest_rotation(&mean)?;
        *orthonormalisation_arcsec.get_mut(s) = [0, 1, 2].map(|k| {
            angle_between(
                &mean.column(k).normalize(),
                &r.matrix().column(k).into_owned(),
            ) / ARCSEC
        });
        *installations.get_mut(s) = r;
    }
    Ok(InstallationCalibration {
        correction_arcsec: installations
            .map(|s, r| rotation_angle_arcsec(&(ground.get(s).inverse() * r))),
        installations,
        orthonormalisation_arcsec,
        epochs_used: used,
    })
}
