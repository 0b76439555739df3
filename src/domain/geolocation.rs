//! Geolocation of push-broom pixels (METHOD step 7, eq 15) and accuracy statistics
//! (step 8, eq 16–17).
//!
//! Eq (15): `P = P_sat + λ·R_wgs84_from_j2000·R_j2000_from_body·R_body_from_camera·[x, 0, f]ᵀ`,
//! with the look vector `[(s − c)·pitch, 0, f]` of CONTRACT's camera and λ from the
//! intersection with the WGS84 ellipsoid raised by the terrain height.
//!
//! Light is modelled as a physical signal, the choice Rugged makes, and the work is done
//! in the inertial frame where light travels straight:
//! - aberration: the camera, moving at its inertial velocity V (≈7.5 km/s), sees light
//!   arriving along `n + V/c`; the true path is `n_apparent − V/c` (first order, about
//!   5″ or 17 m on the ground at 705 km);
//! - light-time: the light left the ground Δt = range/c (≈2.4 ms) before `t`, when the
//!   Earth had rotated by ω·Δt less (about 1 m at the equator).
//!
//! Both can be switched off.

use nalgebra::{Rotation3, Vector3};

use super::Error;
use super::orbit::{WGS84_A_M, WGS84_E2};

/// Speed of light, m/s.
pub const SPEED_OF_LIGHT_MPS: f64 = 299_792_458.0;

/// The push-broom camera of CONTRACT.md: samples along camera +X, boresight +Z.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub r_body_from_camera: Rotation3<f64>,
    pub focal_length_m: f64,
    pub pixel_pitch_m: f64,
    pub samples: u32,
    pub center_sample: f64,
}

impl Camera {
    /// The unit look direction of detector sample `s` in the camera frame.
    pub fn look_camera(&self, sample: f64) -> Result<Vector3<f64>, Error> {
        if !sample.is_finite() || sample < -0.5 || sample > f64::from(self.samples) - 0.5 {
            return Err(Error::OutOfRange(format!(
                "sample {sample} is outside the detector (0 to {})",
                self.samples - 1
            )));
        }
        let x = (sample - self.center_sample) * self.pixel_pitch_m;
        Ok(Vector3::new(x, 0.0, self.focal_length_m).normalize())
    }

    /// The sine of the angle between the boresight and the detector's outermost sample: the
    /// share of a yaw that moves that pixel's line of sight.
    ///
    /// ```
    /// # use alfe::domain::geolocation::Camera;
    /// # use nalgebra::Rotation3;
    /// let camera = Camera { r_body_from_camera: Rotation3::identity(), focal_length_m: 0.7,
    ///     pixel_pitch_m: 2e-5, samples: 3000, center_sample: 1499.5 };
    /// assert!((camera.half_field_sine() - 0.042804).abs() < 1e-6);
    /// ```
    pub fn half_field_sine(&self) -> f64 {
        let edge = self
            .center_sample
            .abs()
            .max((f64::from(self.samples) - 1.0 - self.center_sample).abs());
        let x = edge * self.pixel_pitch_m;
        x / x.hypot(self.focal_length_m)
    }

    /// The detector sample whose look direction, in the camera frame, is nearest `d`
    /// (its projection on the focal plane), for inverse geolocation.
    pub fn sample_of(&self, look_camera: &Vector3<f64>) -> f64 {
        self.center_sample
            + look_camera.x / look_camera.z * self.focal_length_m / self.pixel_pitch_m
    }
}

/// Which light-propagation effects are modelled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LightModel {
    pub light_time: bool,
    pub aberration: bool,
}

impl Default for LightModel {
    fn default() -> Self {
        Self {
            light_time: true,
            aberration: true,
        }
    }
}

/// A geodetic position on WGS84.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geodetic {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub height_m: f64,
}

/// WGS84 Earth-fixed coordinates of a geodetic position.
pub fn ecef_from_geodetic(g: &Geodetic) -> Vector3<f64> {
    let (sin_lat, cos_lat) = g.lat_deg.to_radians().sin_cos();
    let (sin_lon, cos_lon) = g.lon_deg.to_radians().sin_cos();
    let n = WGS84_A_M / (1.0 - WGS84_E2 * sin_lat * sin_lat).sqrt();
    Vector3::new(
        (n + g.height_m) * cos_lat * cos_lon,
        (n + g.height_m) * cos_lat * sin_lon,
        (n * (1.0 - WGS84_E2) + g.height_m) * sin_lat,
    )
}

/// Geodetic position of WGS84 Earth-fixed coordinates, exact to well under a
/// millimetre for any point above the Earth's centre region (Bowring's start, then
/// Newton on the latitude).
pub fn geodetic_from_ecef(p: &Vector3<f64>) -> Geodetic {
    let b = WGS84_A_M * (1.0 - WGS84_E2).sqrt();
    let ep2 = WGS84_E2 / (1.0 - WGS84_E2);
    let rho = p.x.hypot(p.y);
    let lon = p.y.atan2(p.x);
    // Bowring (1976) is accurate to ~1e-10 rad at terrestrial heights; refine once.
    let theta = (p.z * WGS84_A_M).atan2(rho * b);
    let (st, ct) = theta.sin_cos();
    let mut lat = (p.z + ep2 * b * st.powi(3)).atan2(rho - WGS84_E2 * WGS84_A_M * ct.powi(3));
    {
        let s = lat.sin();
        let n = WGS84_A_M / (1.0 - WGS84_E2 * s * s).sqrt();
        lat = (p.z + WGS84_E2 * n * s).atan2(rho);
    }
    let (s, c) = lat.sin_cos();
    let n = WGS84_A_M / (1.0 - WGS84_E2 * s * s).sqrt();
    let height = if c.abs() > 1e-9 {
        rho / c - n
    } else {
        p.z.abs() - n * (1.0 - WGS84_E2)
    };
    Geodetic {
        lat_deg: lat.to_degrees(),
        lon_deg: lon.to_degrees(),
        height_m: height,
    }
}

/// Where a ray `origin + λ·direction` (λ > 0, Earth-fixed) meets the surface at geodetic
/// height `height_m`. The ellipsoid raised by h is not a constant-height surface, so the
/// raise is corrected until the geodetic height of the hit is h (two or three passes).
pub fn intersect_ellipsoid(
    origin: &Vector3<f64>,
    direction: &Vector3<f64>,
    height_m: f64,
) -> Result<Vector3<f64>, Error> {
    intersect_at_height(origin, direction, height_m).map(|(hit, _)| hit)
}

/// [`intersect_ellipsoid`], also answering the raise of the ellipsoid's axes that puts the
/// hit at geodetic height `height_m`: a ray moved by metres needs no new correction.
fn intersect_at_height(
    origin: &Vector3<f64>,
    direction: &Vector3<f64>,
    height_m: f64,
) -> Result<(Vector3<f64>, f64), Error> {
    if !(height_m.is_finite() && height_m > -11_000.0 && height_m < 100_000.0) {
        return Err(Error::OutOfRange(format!(
            "height {height_m} m is not a terrain height"
        )));
    }
    let d = direction.normalize();
    let mut raise = height_m;
    let mut hit = Vector3::zeros();
    for _ in 0..4 {
        hit = intersect_raised(origin, &d, raise)?;
        let error = height_m - geodetic_from_ecef(&hit).height_m;
        if error.abs() < 1e-4 {
            break;
        }
        raise += error;
    }
    Ok((hit, raise))
}

/// The nearer hit of the ray `origin + λ·d` (unit `d`, λ > 0) on the ellipsoid whose
/// axes are raised by `raise`.
fn intersect_raised(
    origin: &Vector3<f64>,
    d: &Vector3<f64>,
    raise: f64,
) -> Result<Vector3<f64>, Error> {
    let b0 = WGS84_A_M * (1.0 - WGS84_E2).sqrt();
    let (a, b) = (WGS84_A_M + raise, b0 + raise);
    let (ia2, ib2) = (1.0 / (a * a), 1.0 / (b * b));
    let qa = (d.x * d.x + d.y * d.y) * ia2 + d.z * d.z * ib2;
    let qb = 2.0 * ((origin.x * d.x + origin.y * d.y) * ia2 + origin.z * d.z * ib2);
    let qc = (origin.x * origin.x + origin.y * origin.y) * ia2 + origin.z * origin.z * ib2 - 1.0;
    let disc = qb * qb - 4.0 * qa * qc;
    if disc < 0.0 {
        return Err(Error::OutOfRange(
            "the line of sight misses the Earth".into(),
        ));
    }
    // The nearer root, computed without cancellation.
    let q = -0.5 * (qb + qb.signum() * disc.sqrt());
    let (r1, r2) = (q / qa, qc / q);
    let lambda = match (r1 > 0.0, r2 > 0.0) {
        (true, true) => r1.min(r2),
        (true, false) => r1,
        (false, true) => r2,
        (false, false) => {
            return Err(Error::OutOfRange(
                "the line of sight points away from the Earth".into(),
            ));
        }
    };
    Ok(origin + d * lambda)
}

/// Earth rotation rate, rad/s (IERS Conventions 2010, nominal).
pub const EARTH_ROTATION_RAD_S: f64 = 7.292_115_146_706_979e-5;

/// Everything a pixel's geolocation needs at its line time `t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LineGeometry {
    /// `R_wgs84_from_j2000(t)`.
    pub r_wgs84_from_j2000: Rotation3<f64>,
    /// The attitude (initial or compensated) at `t`.
    pub r_j2000_from_body: Rotation3<f64>,
    /// Satellite position and velocity in J2000 at `t`.
    pub position_j2000_m: Vector3<f64>,
    pub velocity_j2000_mps: Vector3<f64>,
}

/// Eq (15) for one detector sample: the ground point at geodetic `height_m`.
pub fn geolocate(
    line: &LineGeometry,
    camera: &Camera,
    sample: f64,
    height_m: f64,
    light: LightModel,
) -> Result<Geodetic, Error> {
    let look_body = camera.r_body_from_camera * camera.look_camera(sample)?;
    let mut look_j2000 = line.r_j2000_from_body * look_body;
    if light.aberration {
        look_j2000 = (look_j2000 - line.velocity_j2000_mps / SPEED_OF_LIGHT_MPS).normalize();
    }
    let origin = line.r_wgs84_from_j2000 * line.position_j2000_m;
    let direction = line.r_wgs84_from_j2000 * look_j2000;
    let (mut hit, raise) = intersect_at_height(&origin, &direction, height_m)?;
    if light.light_time {
        // In the Earth-fixed frame of the emission time t − Δt the ray is rotated by
        // +ω·Δt about the pole (~1 m on the ground). One pass suffices: the hit moves by
        // ~1 m, which changes Δt by 3 ns and the ground point by micrometres, and the
        // height correction `raise` of the geometric hit still holds a metre away.
        let dt = (hit - origin).norm() / SPEED_OF_LIGHT_MPS;
        let (sin, cos) = (EARTH_ROTATION_RAD_S * dt).sin_cos();
        let spin =
            |v: &Vector3<f64>| Vector3::new(cos * v.x - sin * v.y, sin * v.x + cos * v.y, v.z);
        hit = intersect_raised(&spin(&origin), &spin(&direction).normalize(), raise)?;
    }
    Ok(geodetic_from_ecef(&hit))
}

/// The unit direction, in J2000, in which the camera of `line` sees the Earth-fixed point
/// `g_itrs`: the light path from the ground at emission time (light time) to the camera,
/// turned by the camera's motion (first-order aberration, `n + V/c`) — the reverse of
/// [`geolocate`]'s ray.
pub fn apparent_direction_j2000(
    g_itrs: &Vector3<f64>,
    line: &LineGeometry,
    light: LightModel,
) -> Vector3<f64> {
    let r_j2000_from_wgs84 = line.r_wgs84_from_j2000.inverse();
    let mut g = r_j2000_from_wgs84 * g_itrs;
    if light.light_time {
        for _ in 0..2 {
            let dt = (g - line.position_j2000_m).norm() / SPEED_OF_LIGHT_MPS;
            let spin = Rotation3::from_axis_angle(&Vector3::z_axis(), -EARTH_ROTATION_RAD_S * dt);
            // The ground point at emission, t − Δt, in the inertial frame.
            g = r_j2000_from_wgs84 * (spin * g_itrs);
        }
    }
    let n = (g - line.position_j2000_m).normalize();
    if light.aberration {
        (n + line.velocity_j2000_mps / SPEED_OF_LIGHT_MPS).normalize()
    } else {
        n
    }
}

/// Where a ground point is imaged: the line time and detector sample at which the
/// camera sees `ground` (the inverse of [`geolocate`], solved independently: the
/// forward light path from the ground to the camera, then Newton on the line time until
/// the point lies in the camera's scan plane). `line_at` gives the geometry at any time
/// near `t_guess`; `Instant` arithmetic is the caller's, so times are seconds from it.
pub fn project(
    ground: &Geodetic,
    camera: &Camera,
    light: LightModel,
    line_at: impl Fn(f64) -> Result<LineGeometry, Error>,
) -> Result<(f64, f64), Error> {
    let g_itrs = ecef_from_geodetic(ground);
    let look_camera_at = |t: f64| -> Result<Vector3<f64>, Error> {
        let line = line_at(t)?;
        let n = apparent_direction_j2000(&g_itrs, &line, light);
        Ok((line.r_j2000_from_body * camera.r_body_from_camera).inverse() * n)
    };
    let mut t = 0.0;
    for _ in 0..20 {
        let look = look_camera_at(t)?;
        let h = 1e-3;
        let slope = (look_camera_at(t + h)?.y - look_camera_at(t - h)?.y) / (2.0 * h);
        if slope.abs() < 1e-12 {
            return Err(Error::Degenerate(
                "the scan plane does not sweep over the point",
            ));
        }
        let step = look.y / slope;
        t -= step;
        if step.abs() < 1e-9 {
            let look = look_camera_at(t)?;
            if look.z <= 0.0 {
                return Err(Error::OutOfRange("the point is behind the camera".into()));
            }
            return Ok((t, camera.sample_of(&look)));
        }
    }
    Err(Error::Degenerate("line time did not converge"))
}

/// Per-image accuracy in pixels (eq 16–17): means and RMS of the errors across track
/// (x) and along track (y).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct AccuracyStats {
    pub d_x: f64,
    pub d_y: f64,
    pub d_xy: f64,
    pub m_x: f64,
    pub m_y: f64,
    pub m_xy: f64,
    pub n: usize,
}

/// Eq (16–17) from per-point errors `(x, y)` in pixels.
pub fn accuracy_stats(errors_px: &[(f64, f64)]) -> AccuracyStats {
    let n = errors_px.len();
    if n == 0 {
        return AccuracyStats::default();
    }
    let nf = n as f64;
    let d_x = errors_px.iter().map(|e| e.0).sum::<f64>() / nf;
    let d_y = errors_px.iter().map(|e| e.1).sum::<f64>() / nf;
    let m_x = (errors_px.iter().map(|e| e.0 * e.0).sum::<f64>() / nf).sqrt();
    let m_y = (errors_px.iter().map(|e| e.1 * e.1).sum::<f64>() / nf).sqrt();
    AccuracyStats {
        d_x,
        d_y,
        d_xy: d_x.hypot(d_y),
        m_x,
        m_y,
        m_xy: m_x.hypot(m_y),
        n,
    }
}

/// The error of a geolocated point against its reference, in pixels of `gsd_m`: x
/// positive to the right of the ground track, y positive in the direction of flight;
/// geolocated minus reference. `track_wgs84` is the ground-track direction at the point
/// (the satellite's Earth-fixed velocity will do: only its horizontal part is used).
pub fn point_error_px(
    geolocated: &Geodetic,
    reference: &Geodetic,
    track_wgs84: &Vector3<f64>,
    gsd_m: f64,
) -> (f64, f64) {
    let p_ref = ecef_from_geodetic(reference);
    let delta = ecef_from_geodetic(geolocated) - p_ref;
    let (sin_lat, cos_lat) = reference.lat_deg.to_radians().sin_cos();
    let (sin_lon, cos_lon) = reference.lon_deg.to_radians().sin_cos();
    let up = Vector3::new(cos_lat * cos_lon, cos_lat * sin_lon, sin_lat);
    let along = (track_wgs84 - up * up.dot(track_wgs84)).normalize();
    // Right of the track, looking along it with up overhead.
    let right = along.cross(&up);
    (delta.dot(&right) / gsd_m, delta.dot(&along) / gsd_m)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn geodetic_round_trip_is_micrometric_on_the_ground() {
        for (lat, lon, h, tolerance_m) in [
            (0.0, 0.0, 0.0, 1e-6),
            (50.5, 109.6, 1200.0, 1e-6),
            (-33.9, -70.6, -50.0, 1e-6),
            (45.0, -120.0, 8_800.0, 1e-6),
            (20.0, 180.0, 0.0, 1e-6),
            (89.9, 10.0, 705e3, 1e-3),
        ] {
            let g = Geodetic {
                lat_deg: lat,
                lon_deg: lon,
                height_m: h,
            };
            let back = geodetic_from_ecef(&ecef_from_geodetic(&g));
            let p = ecef_from_geodetic(&back);
            assert!(
                (p - ecef_from_geodetic(&g)).norm() < tolerance_m,
                "{g:?} → {back:?}"
            );
            assert!((back.height_m - h).abs() < tolerance_m);
        }
    }

    #[test]
    fn a_nadir_ray_hits_the_point_below_at_the_requested_height() {
        let below = Geodetic {
            lat_deg: 40.0,
            lon_deg: 116.0,
            height_m: 0.0,
        };
        let sat = ecef_from_geodetic(&Geodetic {
            height_m: 705e3,
            ..below
        });
        let ground = ecef_from_geodetic(&below);
        for h in [0.0, 1500.0, 4000.0] {
            let hit = intersect_ellipsoid(&sat, &(ground - sat), h).unwrap();
            let g = geodetic_from_ecef(&hit);
            assert!((g.height_m - h).abs() < 1e-3, "{h}: {g:?}");
            assert!((g.lat_deg - 40.0).abs() < 1e-9 && (g.lon_deg - 116.0).abs() < 1e-9);
        }
        assert!(intersect_ellipsoid(&sat, &(sat - ground), 0.0).is_err());
        assert!(intersect_ellipsoid(&sat, &Vector3::new(0.0, 0.0, 1.0).cross(&sat), 0.0).is_err());
    }

    #[test]
    fn errors_split_across_and_along_track_with_signs() {
        let reference = Geodetic {
            lat_deg: 0.0,
            lon_deg: 0.0,
            height_m: 0.0,
        };
        let north = Vector3::new(0.0, 0.0, 1.0); // flying north over (0, 0)
        // 20 m east of the reference is to the right of a northbound track.
        let east = Geodetic {
            lon_deg: (20.0 / WGS84_A_M).to_degrees(),
            ..reference
        };
        let (x, y) = point_error_px(&east, &reference, &north, 20.0);
        assert!((x - 1.0).abs() < 1e-6 && y.abs() < 1e-6, "{x} {y}");
        let ahead = Geodetic {
            lat_deg: (40.0 / 6_335_439.0_f64).to_degrees(),
            ..reference
        };
        let (x, y) = point_error_px(&ahead, &reference, &north, 20.0);
        assert!(x.abs() < 1e-6 && (y - 2.0).abs() < 1e-3, "{x} {y}");
    }

    #[test]
    fn accuracy_statistics_follow_eq_16_and_17() {
        let s = accuracy_stats(&[(3.0, 0.0), (-1.0, 4.0)]);
        assert_eq!((s.d_x, s.d_y), (1.0, 2.0));
        assert!((s.d_xy - 5f64.sqrt()).abs() < 1e-12);
        assert!((s.m_x - 5f64.sqrt()).abs() < 1e-12 && (s.m_y - 8f64.sqrt()).abs() < 1e-12);
        assert!((s.m_xy - 13f64.sqrt()).abs() < 1e-12);
        assert_eq!(s.n, 2);
    }

    /// A polar circular orbit over a uniformly rotating Earth, body nadir-pointing
    /// (+Z down, +X along the velocity), camera = body rotated 90° about Z.
    fn synthetic_line(t: f64) -> Result<LineGeometry, Error> {
        let (r, w) = (7_083_137.0, 1.0385e-3);
        let (s, c) = (w * t + 0.7).sin_cos();
        let position = Vector3::new(r * c, 0.0, r * s);
        let velocity = Vector3::new(-r * w * s, 0.0, r * w * c);
        let z = -position.normalize();
        let x = velocity.normalize();
        let body =
            Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, z.cross(&x), z]));
        Ok(LineGeometry {
            r_wgs84_from_j2000: Rotation3::from_axis_angle(
                &Vector3::z_axis(),
                -EARTH_ROTATION_RAD_S * t - 1.2,
            ),
            r_j2000_from_body: body * Rotation3::from_euler_angles(1e-4, -2e-4, 3e-4),
            position_j2000_m: position,
            velocity_j2000_mps: velocity,
        })
    }

    fn test_camera() -> Camera {
        Camera {
            r_body_from_camera: Rotation3::from_axis_angle(
                &Vector3::z_axis(),
                std::f64::consts::FRAC_PI_2,
            ),
            focal_length_m: 0.7,
            pixel_pitch_m: 2e-5,
            samples: 3000,
            center_sample: 1499.5,
        }
    }

    #[test]
    fn projection_and_geolocation_invert_each_other() {
        let camera = test_camera();
        for light in [
            LightModel::default(),
            LightModel {
                light_time: false,
                aberration: false,
            },
        ] {
            for (t0, sample, h) in [
                (0.0, 1499.5, 0.0),
                (3.0, 10.0, 800.0),
                (-5.0, 2990.0, 2500.0),
            ] {
                let line = synthetic_line(t0).unwrap();
                let ground = geolocate(&line, &camera, sample, h, light).unwrap();
                let (t, s) =
                    project(&ground, &camera, light, |dt| synthetic_line(t0 + dt)).unwrap();
                assert!(t.abs() < 1e-6, "line time {t}");
                assert!((s - sample).abs() < 1e-4, "sample {s} vs {sample}");
            }
        }
    }

    #[test]
    fn aberration_moves_the_ground_point_by_about_seventeen_metres() {
        let (camera, line) = (test_camera(), synthetic_line(0.0).unwrap());
        let with = ecef_from_geodetic(
            &geolocate(
                &line,
                &camera,
                1499.5,
                0.0,
                LightModel {
                    light_time: false,
                    aberration: true,
                },
            )
            .unwrap(),
        );
        let without = ecef_from_geodetic(
            &geolocate(
                &line,
                &camera,
                1499.5,
                0.0,
                LightModel {
                    light_time: false,
                    aberration: false,
                },
            )
            .unwrap(),
        );
        let shift = (with - without).norm();
        assert!((15.0..20.0).contains(&shift), "{shift} m");
    }

    #[test]
    fn samples_outside_the_detector_are_refused() {
        let camera = Camera {
            r_body_from_camera: Rotation3::identity(),
            focal_length_m: 0.7,
            pixel_pitch_m: 2e-5,
            samples: 3000,
            center_sample: 1499.5,
        };
        assert!(camera.look_camera(-1.0).is_err());
        assert!(camera.look_camera(3000.0).is_err());
        assert!(camera.look_camera(f64::NAN).is_err());
        let d = camera.look_camera(2000.0).unwrap();
        assert!((camera.sample_of(&d) - 2000.0).abs() < 1e-9);
    }
}
