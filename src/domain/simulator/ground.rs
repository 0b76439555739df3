//! Where a pixel of the simulated camera truly lands: the simulator's own ray tracer.
//!
//! Check points grade the service's geolocation (eq 15 with aberration and light time,
//! `domain::geolocation`), so their ground truth must not come from that code: a wrong
//! sign or a missing term would cancel. This traces the same physics independently, and
//! on purpose by different routes:
//! - the line of sight `[(s − c)·pitch, 0, f]` (CONTRACT's camera) is turned by the *true*
//!   body attitude and the *true* camera mounting, not the realised frame the service uses;
//! - aberration by the exact special-relativistic transformation of the photon direction
//!   (the service uses its first order, `n − V/c`);
//! - light time: the ground point is sought in the Earth-fixed frame of the *emission* time
//!   `t − Δt`, evaluating the full Earth rotation there and iterating Δt to convergence
//!   (the service turns the ray about the pole by ω·Δt, once);
//! - the surface at geodetic height h is found by root finding on the geodetic height along
//!   the ray (Illinois regula falsi), the height from the Heiskanen–Moritz iteration (the
//!   service intersects an ellipsoid raised by h and corrects the raise; Bowring + Newton).
//!
//! `frames::r_wgs84_from_j2000` is shared with the service. That is acceptable because it
//! is checked on its own against ERFA's `c2t06a` (tests/it/frames_erfa.rs), so a frame bug
//! cannot hide behind this truth.

use nalgebra::Vector3;

use super::Simulator;
use crate::domain::frames;
use crate::domain::geolocation::Geodetic;
use crate::domain::{Error, Instant};

/// Speed of light, m/s (SI definition).
const LIGHT_MPS: f64 = 299_792_458.0;
/// WGS84 semi-major axis, m, and flattening (NIMA TR8350.2).
const WGS84_SEMI_MAJOR_M: f64 = 6_378_137.0;
const WGS84_FLATTENING: f64 = 1.0 / 298.257_223_563;
/// Convergence of the surface search, m of geodetic height.
const HEIGHT_TOLERANCE_M: f64 = 1e-7;
/// Convergence of the light time, s (1 ps: micrometres of Earth rotation).
const LIGHT_TIME_TOLERANCE_S: f64 = 1e-12;

/// The optics of CONTRACT's push-broom camera, as the service's configuration carries
/// them; the mounting is the simulator's own.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PushBroomOptics {
    pub focal_length_m: f64,
    pub pixel_pitch_m: f64,
    pub center_sample: f64,
}

/// Which light effects the trace includes (both in the truth; off only to compare parts).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LightEffects {
    pub aberration: bool,
    pub light_time: bool,
}

impl LightEffects {
    pub const ALL: Self = Self {
        aberration: true,
        light_time: true,
    };
}

fn first_eccentricity_squared() -> f64 {
    WGS84_FLATTENING * (2.0 - WGS84_FLATTENING)
}

/// Geodetic latitude (rad), longitude (rad) and height (m) of an Earth-fixed point, by
/// the Heiskanen–Moritz fixed-point iteration `φ = atan(z / (p·(1 − e²·N/(N + h))))`,
/// which contracts by about e² per pass; the height `p·cos φ + z·sin φ − a²/N` is exact
/// for the latitude reached.
fn geodetic_of(point: &Vector3<f64>) -> (f64, f64, f64) {
    let e2 = first_eccentricity_squared();
    let a = WGS84_SEMI_MAJOR_M;
    let p = point.x.hypot(point.y);
    let lon = point.y.atan2(point.x);
    let mut lat = point.z.atan2(p * (1.0 - e2));
    let mut height = 0.0;
    for _ in 0..30 {
        let (s, c) = lat.sin_cos();
        let n = a / (1.0 - e2 * s * s).sqrt();
        height = p * c + point.z * s - a * a / n;
        let next = point.z.atan2(p * (1.0 - e2 * n / (n + height)));
        let done = (next - lat).abs() < 1e-15;
        lat = next;
        if done {
            break;
        }
    }
    let (s, c) = lat.sin_cos();
    let n = a / (1.0 - e2 * s * s).sqrt();
    height = if c.abs() > 1e-3 {
        p * c + point.z * s - a * a / n
    } else {
        height
    };
    (lat, lon, height)
}

/// The first point of `origin + λ·direction` (Earth-fixed, λ ≥ 0) at geodetic height
/// `height_m`, and its λ: bracket between the origin and the ray's point nearest the
/// Earth's centre, then Illinois regula falsi on the height.
fn surface_hit(
    origin: &Vector3<f64>,
    direction: &Vector3<f64>,
    height_m: f64,
) -> Result<(Vector3<f64>, f64), Error> {
    let d = direction.normalize();
    let excess = |lambda: f64| geodetic_of(&(origin + d * lambda)).2 - height_m;
    let (mut lo, mut hi) = (0.0, -origin.dot(&d));
    let (mut f_lo, mut f_hi) = (excess(lo), excess(hi.max(0.0)));
    if !(f_lo > 0.0 && hi > 0.0 && f_hi < 0.0) {
        return Err(Error::OutOfRange(
            "the simulated line of sight does not reach that height".into(),
        ));
    }
    let mut side = 0i8;
    for _ in 0..200 {
        let lambda = (lo * f_hi - hi * f_lo) / (f_hi - f_lo);
        let f = excess(lambda);
        if f.abs() < HEIGHT_TOLERANCE_M {
            return Ok((origin + d * lambda, lambda));
        }
        if f > 0.0 {
            (lo, f_lo) = (lambda, f);
            if side == 1 {
                f_hi *= 0.5;
            }
            side = 1;
        } else {
            (hi, f_hi) = (lambda, f);
            if side == -1 {
                f_lo *= 0.5;
            }
            side = -1;
        }
    }
    Err(Error::Degenerate("surface search did not converge"))
}

/// The inertial direction a photon came from, given the direction `apparent` it is seen
/// from by an observer moving at `velocity_mps`: the Lorentz transformation of a photon's
/// direction with β → −β, `n = (n′ − γβ + γ²/(1+γ)·(n′·β)·β) / (γ·(1 − n′·β))`.
fn unaberrated(apparent: &Vector3<f64>, velocity_mps: &Vector3<f64>) -> Vector3<f64> {
    let n = apparent.normalize();
    let beta = velocity_mps / LIGHT_MPS;
    let gamma = 1.0 / (1.0 - beta.norm_squared()).sqrt();
    let nb = n.dot(&beta);
    let source =
        (n - beta * gamma + beta * (gamma * gamma / (1.0 + gamma) * nb)) / (gamma * (1.0 - nb));
    source.normalize()
}

impl Simulator {
    /// The true ground point (WGS84 geodetic, at geodetic height `height_m`) seen by
    /// detector `sample` at line time `t`. See the module docs.
    pub fn true_ground_point(
        &self,
        t: Instant,
        sample: f64,
        height_m: f64,
        optics: &PushBroomOptics,
    ) -> Result<Geodetic, Error> {
        self.trace_ground_point(t, sample, height_m, optics, LightEffects::ALL)
    }

    /// [`Self::true_ground_point`] with a choice of light effects.
    pub fn trace_ground_point(
        &self,
        t: Instant,
        sample: f64,
        height_m: f64,
        optics: &PushBroomOptics,
        light: LightEffects,
    ) -> Result<Geodetic, Error> {
        let look_camera = Vector3::new(
            (sample - optics.center_sample) * optics.pixel_pitch_m,
            0.0,
            optics.focal_length_m,
        );
        let look_apparent =
            self.q_j2000_from_true_body(t) * (self.q_true_from_camera * look_camera);
        let (position, velocity) = self.orbit_state(t);
        let look = if light.aberration {
            unaberrated(&look_apparent, &velocity)
        } else {
            look_apparent.normalize()
        };
        // The photon left the ground at t − Δt; the ground point is fixed in the
        // Earth-fixed frame of that instant, and the path is straight in J2000.
        let mut delay_s = 0.0;
        let mut hit = Vector3::zeros();
        for _ in 0..10 {
            let r = frames::r_wgs84_from_j2000(t.plus_seconds(-delay_s), None);
            let (point, range_m) = surface_hit(&(r * position), &(r * look), height_m)?;
            hit = point;
            if !light.light_time {
                break;
            }
            let next = range_m / LIGHT_MPS;
            let converged = (next - delay_s).abs() < LIGHT_TIME_TOLERANCE_S;
            delay_s = next;
            if converged {
                break;
            }
        }
        let (lat, lon, height) = geodetic_of(&hit);
        Ok(Geodetic {
            lat_deg: lat.to_degrees(),
            lon_deg: lon.to_degrees(),
            height_m: height,
        })
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Rotation3;

    use super::*;
    use crate::domain::geolocation::{
        Camera, LightModel, LineGeometry, ecef_from_geodetic, geolocate,
    };
    use crate::domain::simulator::SimulatorConfig;

    const OPTICS: PushBroomOptics = PushBroomOptics {
        focal_length_m: 0.7,
        pixel_pitch_m: 2.0e-5,
        center_sample: 1499.5,
    };

    #[test]
    fn geodetic_iteration_recovers_known_points() {
        let e2 = first_eccentricity_squared();
        for (lat_deg, lon_deg, h) in [
            (0.0, 0.0, 0.0),
            (50.5, 109.6, 1200.0),
            (-33.9, -70.6, -50.0),
            (81.0, 170.0, 4000.0),
        ] {
            let (lat, lon): (f64, f64) = (f64::to_radians(lat_deg), f64::to_radians(lon_deg));
            let n = WGS84_SEMI_MAJOR_M / (1.0 - e2 * lat.sin().powi(2)).sqrt();
            let p = Vector3::new(
                (n + h) * lat.cos() * lon.cos(),
                (n + h) * lat.cos() * lon.sin(),
                (n * (1.0 - e2) + h) * lat.sin(),
            );
            let (la, lo, hh) = geodetic_of(&p);
            assert!(
                (la - lat).abs() < 1e-13 && (lo - lon).abs() < 1e-13,
                "{lat_deg}"
            );
            assert!((hh - h).abs() < 1e-7, "{h} vs {hh}");
        }
    }

    /// The exact formula reduces to the first-order `n − V/c` to within β²; and it turns
    /// a ray by about |V|/c = 5″ when V is across it.
    #[test]
    fn exact_aberration_agrees_with_its_first_order() {
        let v = Vector3::new(7_500.0, 0.0, 0.0);
        let n = Vector3::new(0.1, 0.2, -1.0).normalize();
        let exact = unaberrated(&n, &v);
        let first_order = (n - v / LIGHT_MPS).normalize();
        let beta: f64 = 7_500.0 / LIGHT_MPS;
        assert!((exact - first_order).norm() < 2.0 * beta * beta);
        let across = unaberrated(&Vector3::z(), &v);
        let turned_arcsec = across.angle(&Vector3::z()).to_degrees() * 3600.0;
        assert!((turned_arcsec - beta.to_degrees() * 3600.0).abs() < 1e-6);
    }

    /// The independent trace and the service's `geolocate` agree to a fraction of a
    /// millimetre across the swath, with and without the light effects (aberration moves
    /// the point by ~17 m and light time by ~1 m, so both are checked). Measured worst
    /// difference 0.055 mm either way (the service's 0.1 mm height convergence); the
    /// bound is about twice that.
    #[test]
    fn agrees_with_the_services_geolocation() {
        let simulator = Simulator::new(SimulatorConfig::default()).unwrap();
        let camera = Camera {
            r_body_from_camera: simulator.q_body_from_camera().to_rotation_matrix(),
            focal_length_m: OPTICS.focal_length_m,
            pixel_pitch_m: OPTICS.pixel_pitch_m,
            samples: 3000,
            center_sample: OPTICS.center_sample,
        };
        let start = simulator.config().reference_epoch;
        for (light, model, bound_m) in [
            (LightEffects::ALL, LightModel::default(), 0.12e-3),
            (
                LightEffects {
                    aberration: false,
                    light_time: false,
                },
                LightModel {
                    aberration: false,
                    light_time: false,
                },
                0.12e-3,
            ),
        ] {
            let mut worst_m = 0.0f64;
            for k in 0..40 {
                // Over an orbit, across the swath, at several terrain heights.
                let t = start.plus_seconds(150.0 * k as f64 + 0.125);
                let sample = ((k * 397) % 3000) as f64;
                let height_m = ((k * 131) % 2000) as f64;
                let (position, velocity) = simulator.orbit_state(t);
                let line = LineGeometry {
                    r_wgs84_from_j2000: frames::r_wgs84_from_j2000(t, None),
                    r_j2000_from_body: Rotation3::from(
                        simulator.q_j2000_from_true_body(t)
                            * simulator.q_realised_from_true().inverse(),
                    ),
                    position_j2000_m: position,
                    velocity_j2000_mps: velocity,
                };
                let service = geolocate(&line, &camera, sample, height_m, model).unwrap();
                let traced = simulator
                    .trace_ground_point(t, sample, height_m, &OPTICS, light)
                    .unwrap();
                assert!((traced.height_m - height_m).abs() < 1e-6);
                worst_m = worst_m
                    .max((ecef_from_geodetic(&service) - ecef_from_geodetic(&traced)).norm());
            }
            eprintln!(
                "{light:?}: worst |traced − geolocate| {:.4} mm (bound {:.2} mm)",
                worst_m * 1e3,
                bound_m * 1e3
            );
            assert!(worst_m < bound_m, "{light:?}: {worst_m} m");
        }
    }
}
