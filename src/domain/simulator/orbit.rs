//! Orbit, Sun and nominal (yaw-steered, nadir-pointing) attitude of the simulated satellite.
//!
//! The orbit is circular with J2 secular rates only: that is all the method needs (the LFE
//! is a function of the argument of latitude u and the season), and it keeps every state a
//! closed-form function of time, so any epoch can be evaluated on its own.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::domain::Instant;

/// Earth's gravitational parameter, m³/s² (EGM96 / WGS84).
pub const MU_EARTH_M3_S2: f64 = 3.986004418e14;
/// Earth's second zonal harmonic (EGM96).
pub const J2: f64 = 1.08262668e-3;
/// Earth's equatorial radius, m (WGS84).
pub const EARTH_RADIUS_M: f64 = 6_378_137.0;
/// Earth's rotation rate, rad/s.
pub const EARTH_ROTATION_RAD_S: f64 = 7.2921159e-5;

/// `R_orbit-base_from_lvlh`: the LVLH axes expressed in the rotating perifocal frame
/// whose +X is r̂, +Y the direction of motion t̂ and +Z the orbit normal ĥ.
///
/// LVLH is +X = t̂ (along track), +Y = −ĥ, +Z = −r̂ (nadir), so its columns are
/// `[e2, −e3, −e1]`: the matrix `[[0,0,−1],[1,0,0],[0,−1,0]]`, a rotation of 120° about
/// `(−1,−1,1)/√3`, whose quaternion is `(½, −½, −½, ½)`.
fn q_perifocal_from_lvlh() -> UnitQuaternion<f64> {
    UnitQuaternion::new_unchecked(Quaternion::new(0.5, -0.5, -0.5, 0.5))
}

/// Quaternion of an active rotation by `angle` about +Z.
fn q_z(angle: f64) -> UnitQuaternion<f64> {
    let (s, c) = (0.5 * angle).sin_cos();
    UnitQuaternion::new_unchecked(Quaternion::new(c, 0.0, 0.0, s))
}

/// Quaternion of an active rotation by `angle` about +X.
fn q_x(angle: f64) -> UnitQuaternion<f64> {
    let (s, c) = (0.5 * angle).sin_cos();
    UnitQuaternion::new_unchecked(Quaternion::new(c, s, 0.0, 0.0))
}

/// A circular orbit with J2 secular drift of the node and of the argument of latitude.
#[derive(Debug, Clone, PartialEq)]
pub struct CircularOrbit {
    reference_epoch: Instant,
    semi_major_axis_m: f64,
    inclination_rad: f64,
    sin_i: f64,
    cos_i: f64,
    raan_at_epoch_rad: f64,
    raan_rate_rad_s: f64,
    arg_lat_rate_rad_s: f64,
    q_inclination: UnitQuaternion<f64>,
}

/// Where the satellite is at one instant, with the angles the attitude is built from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrbitPoint {
    /// Argument of latitude since the reference epoch, not wrapped (radians).
    pub arg_lat_unwrapped_rad: f64,
    /// Argument of latitude in [0, 2π).
    pub arg_lat_rad: f64,
    /// Right ascension of the ascending node (radians, not wrapped).
    pub raan_rad: f64,
    /// J2000 position, m.
    pub position_m: Vector3<f64>,
}

impl OrbitPoint {
    /// Whole orbits since the reference epoch (counted at the ascending node, u = 0).
    pub fn orbit_number(&self) -> i64 {
        (self.arg_lat_unwrapped_rad / std::f64::consts::TAU).floor() as i64
    }
}

impl CircularOrbit {
    /// A circular orbit with `u = 0` at `reference_epoch` and its descending node at local
    /// mean solar time `ltdn_hours` then.
    ///
    /// Local mean solar time at a point is `12 h + (α_point − α_mean_sun)/15°`; at the
    /// descending node `α = Ω + 180°`, so `Ω = α_mean_sun + 15°·ltdn` (157.5° for 10:30).
    pub fn new(
        reference_epoch: Instant,
        semi_major_axis_m: f64,
        inclination_rad: f64,
        ltdn_hours: f64,
    ) -> Self {
        let n = (MU_EARTH_M3_S2 / semi_major_axis_m.powi(3)).sqrt();
        let (sin_i, cos_i) = inclination_rad.sin_cos();
        // Secular J2 rates for e = 0 (Vallado §9.6): node, perigee and mean anomaly.
        let j2_factor = 1.5 * J2 * (EARTH_RADIUS_M / semi_major_axis_m).powi(2) * n;
        let raan_rate = -j2_factor * cos_i;
        let perigee_rate = 0.5 * j2_factor * (5.0 * cos_i * cos_i - 1.0);
        let mean_anomaly_rate = n + 0.5 * j2_factor * (3.0 * cos_i * cos_i - 1.0);
        Self {
            reference_epoch,
            semi_major_axis_m,
            inclination_rad,
            sin_i,
            cos_i,
            raan_at_epoch_rad: mean_sun_right_ascension_rad(reference_epoch)
                + (15.0 * ltdn_hours).to_radians(),
            raan_rate_rad_s: raan_rate,
            arg_lat_rate_rad_s: perigee_rate + mean_anomaly_rate,
            q_inclination: q_x(inclination_rad),
        }
    }

    /// The epoch of u = 0.
    pub fn reference_epoch(&self) -> Instant {
        self.reference_epoch
    }

    pub fn semi_major_axis_m(&self) -> f64 {
        self.semi_major_axis_m
    }

    pub fn inclination_rad(&self) -> f64 {
        self.inclination_rad
    }

    /// dΩ/dt, rad/s (≈ +0.9856°/day when sun-synchronous).
    pub fn raan_rate_rad_s(&self) -> f64 {
        self.raan_rate_rad_s
    }

    /// du/dt, rad/s.
    pub fn arg_lat_rate_rad_s(&self) -> f64 {
        self.arg_lat_rate_rad_s
    }

    /// Nodal period (ascending node to ascending node), s.
    pub fn nodal_period_s(&self) -> f64 {
        std::f64::consts::TAU / self.arg_lat_rate_rad_s
    }

    /// Position and orbit angles at `t`.
    pub fn point(&self, t: Instant) -> OrbitPoint {
        let dt = t.seconds_since(self.reference_epoch);
        let u_unwrapped = self.arg_lat_rate_rad_s * dt;
        let raan = self.raan_at_epoch_rad + self.raan_rate_rad_s * dt;
        let (su, cu) = u_unwrapped.sin_cos();
        let (so, co) = raan.sin_cos();
        let a = self.semi_major_axis_m;
        // r = a·(cos u·P + sin u·Q), P = (cos Ω, sin Ω, 0), Q = (−cos i sin Ω, cos i cos Ω, sin i).
        let position_m = Vector3::new(
            a * (cu * co - su * self.cos_i * so),
            a * (cu * so + su * self.cos_i * co),
            a * su * self.sin_i,
        );
        OrbitPoint {
            arg_lat_unwrapped_rad: u_unwrapped,
            arg_lat_rad: u_unwrapped.rem_euclid(std::f64::consts::TAU),
            raan_rad: raan,
            position_m,
        }
    }

    /// J2000 position (m) and velocity (m/s) at `t`.
    ///
    /// The velocity is the exact time derivative of the position model,
    /// `a·u̇·t̂ + Ω̇·ẑ × r`, so interpolating the samples is self-consistent.
    pub fn state(&self, t: Instant) -> (Vector3<f64>, Vector3<f64>) {
        let p = self.point(t);
        let velocity = self.along_track(&p) * (self.semi_major_axis_m * self.arg_lat_rate_rad_s)
            + Vector3::z().cross(&p.position_m) * self.raan_rate_rad_s;
        (p.position_m, velocity)
    }

    /// The in-plane unit direction of motion t̂ = −sin u·P + cos u·Q.
    fn along_track(&self, p: &OrbitPoint) -> Vector3<f64> {
        let (su, cu) = p.arg_lat_unwrapped_rad.sin_cos();
        let (so, co) = p.raan_rad.sin_cos();
        Vector3::new(
            -su * co - cu * self.cos_i * so,
            -su * so + cu * self.cos_i * co,
            cu * self.sin_i,
        )
    }

    /// `q_j2000_from_lvlh`: +X along track, +Y = −orbit normal, +Z nadir.
    ///
    /// `R_z(Ω)·R_x(i)·R_z(u)` takes the perifocal axes (r̂, t̂, ĥ) to J2000.
    pub fn q_j2000_from_lvlh(&self, p: &OrbitPoint) -> UnitQuaternion<f64> {
        q_z(p.raan_rad)
            * self.q_inclination
            * q_z(p.arg_lat_unwrapped_rad)
            * q_perifocal_from_lvlh()
    }

    /// Yaw-steering angle (active rotation about body +Z = nadir, radians) that aligns
    /// body +X with the velocity relative to the rotating Earth.
    ///
    /// Relative to the rotating Earth the satellite moves with `a·u̇·t̂ − (ω_E − Ω̇)·ẑ × r`,
    /// whose components along (+X, +Y) of LVLH are `(1 − k·cos i, −k·sin i·cos u)` times
    /// `a·u̇` with `k = (ω_E − Ω̇)/u̇`. The magnitude is the textbook
    /// `atan2(k·sin i·cos u, 1 − k·cos i)`; the sign is negative in this convention
    /// (at the ascending node of a retrograde orbit the ground drifts to the left, −Y).
    /// Using `ω_E − Ω̇` instead of `ω_E` makes it exact for a spherical Earth (a 0.3 %
    /// difference in k, ~40″ at the nodes).
    pub fn yaw_steering_rad(&self, arg_lat_rad: f64) -> f64 {
        let k = (EARTH_ROTATION_RAD_S - self.raan_rate_rad_s) / self.arg_lat_rate_rad_s;
        -(k * self.sin_i * arg_lat_rad.cos()).atan2(1.0 - k * self.cos_i)
    }

    /// The nominal attitude `q_j2000_from_steered`: nadir pointing, yaw steered.
    pub fn q_j2000_from_steered(&self, p: &OrbitPoint) -> UnitQuaternion<f64> {
        self.q_j2000_from_lvlh(p) * q_z(self.yaw_steering_rad(p.arg_lat_rad))
    }
}

/// Right ascension of the fictitious mean sun (its mean longitude, Astronomical Almanac
/// low-precision formula), radians: the clock of local mean solar time.
pub fn mean_sun_right_ascension_rad(t: Instant) -> f64 {
    let d = t.days_since_j2000_tt();
    (280.460 + 0.985_647_4 * d).to_radians()
}

/// Unit vector to the Sun in J2000 (Astronomical Almanac low-precision formula, ~0.01°).
///
/// Mean longitude L, mean anomaly g, ecliptic longitude λ = L + 1.915° sin g + 0.020° sin 2g,
/// obliquity ε = 23.439° − 4e-7°·d, then `(cos λ, cos ε sin λ, sin ε sin λ)`.
pub fn sun_direction_j2000(t: Instant) -> Vector3<f64> {
    let d = t.days_since_j2000_tt();
    let l = 280.460 + 0.985_647_4 * d;
    let g = (357.528 + 0.985_600_3 * d).to_radians();
    let lambda = (l + 1.915 * g.sin() + 0.020 * (2.0 * g).sin()).to_radians();
    let eps = (23.439 - 4.0e-7 * d).to_radians();
    let (sl, cl) = lambda.sin_cos();
    let (se, ce) = eps.sin_cos();
    Vector3::new(cl, ce * sl, se * sl)
}

/// Whether `position_m` is lit, with a cylindrical Earth shadow of equatorial radius.
pub fn is_sunlit(position_m: &Vector3<f64>, sun_unit: &Vector3<f64>) -> bool {
    let along = position_m.dot(sun_unit);
    along >= 0.0 || (position_m - sun_unit * along).norm_squared() >= EARTH_RADIUS_M.powi(2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::rotation::angle_between;

    fn gf5b() -> CircularOrbit {
        CircularOrbit::new(
            "2022-01-01T00:00:00Z".parse().unwrap(),
            EARTH_RADIUS_M + 705_000.0,
            98.203f64.to_radians(),
            10.5,
        )
    }

    #[test]
    fn lvlh_base_quaternion_is_the_stated_matrix() {
        let m = q_perifocal_from_lvlh().to_rotation_matrix();
        let expected = nalgebra::Matrix3::new(0.0, 0.0, -1.0, 1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
        assert!((m.matrix() - expected).abs().max() < 1e-15);
    }

    #[test]
    fn radius_inclination_and_period() {
        let orbit = gf5b();
        let t0: Instant = "2022-03-05T10:00:00Z".parse().unwrap();
        for k in 0..50 {
            let (r, v) = orbit.state(t0.plus_seconds(k as f64 * 137.0));
            assert!((r.norm() - 7_083_137.0).abs() < 1e-6);
            let h = r.cross(&v).normalize();
            // The node drift tilts h by Ω̇/u̇ ≈ 2e-4 rad at most; inclination to < 0.02°.
            let incl = h.z.acos().to_degrees();
            assert!((incl - 98.203).abs() < 0.02, "{incl}");
            assert!((v.norm() - 7_500.0).abs() < 30.0, "{}", v.norm());
        }
        let period_min = orbit.nodal_period_s() / 60.0;
        assert!((98.5..99.3).contains(&period_min), "{period_min}");
    }

    #[test]
    fn velocity_is_the_derivative_of_position() {
        let orbit = gf5b();
        let t: Instant = "2022-07-01T03:00:00Z".parse().unwrap();
        let (_, v) = orbit.state(t);
        let (r1, _) = orbit.state(t.plus_seconds(-0.01));
        let (r2, _) = orbit.state(t.plus_seconds(0.01));
        assert!(((r2 - r1) / 0.02 - v).norm() < 1e-3);
    }

    #[test]
    fn node_rate_is_sun_synchronous() {
        let rate_deg_day = gf5b().raan_rate_rad_s().to_degrees() * 86_400.0;
        assert!((rate_deg_day - 0.9856).abs() < 0.01, "{rate_deg_day}");
    }

    /// Local solar time at each descending node, with the mean sun and the almanac sun.
    #[test]
    fn descending_node_at_half_past_ten() {
        let orbit = gf5b();
        let epoch: Instant = "2022-01-01T00:00:00Z".parse().unwrap();
        let period = orbit.nodal_period_s();
        for orbit_index in [0.0, 1.0, 100.0, 1000.0, 3000.0, 5000.0] {
            // u = 180° half a nodal period after each ascending node.
            let t = epoch.plus_seconds((orbit_index + 0.5) * period);
            let p = orbit.point(t);
            assert!((p.arg_lat_rad.to_degrees() - 180.0).abs() < 1e-6);
            let ra = p.position_m.y.atan2(p.position_m.x);
            let lst = |sun_ra: f64| (12.0 + (ra - sun_ra).to_degrees() / 15.0).rem_euclid(24.0);
            let mean = lst(mean_sun_right_ascension_rad(t));
            assert!((mean - 10.5).abs() < 0.02, "mean solar {mean}");
            let s = sun_direction_j2000(t);
            let apparent = lst(s.y.atan2(s.x));
            // The equation of time is at most ~16.5 min.
            assert!((apparent - 10.5).abs() < 0.3, "apparent solar {apparent}");
        }
    }

    #[test]
    fn sun_at_equinox_and_solstice() {
        let equinox: Instant = "2022-03-20T15:33:00Z".parse().unwrap();
        assert!(angle_between(&sun_direction_j2000(equinox), &Vector3::x()).to_degrees() < 0.05);
        let solstice: Instant = "2022-06-21T09:14:00Z".parse().unwrap();
        let dec = sun_direction_j2000(solstice).z.asin().to_degrees();
        assert!((dec - 23.44).abs() < 0.02, "{dec}");
    }

    #[test]
    fn shadow_is_behind_the_earth() {
        let sun = Vector3::x();
        assert!(is_sunlit(&Vector3::new(7e6, 0.0, 0.0), &sun));
        assert!(!is_sunlit(&Vector3::new(-7e6, 0.0, 0.0), &sun));
        assert!(is_sunlit(&Vector3::new(-7e6, 6.4e6, 0.0), &sun));
        assert!(!is_sunlit(&Vector3::new(-7e6, 6.3e6, 0.0), &sun));
    }

    #[test]
    fn lvlh_axes() {
        let orbit = gf5b();
        let t: Instant = "2022-02-10T01:02:03Z".parse().unwrap();
        let p = orbit.point(t);
        let (r, v) = orbit.state(t);
        let q = orbit.q_j2000_from_lvlh(&p);
        assert!(angle_between(&(q * Vector3::z()), &(-r)) < 1e-12);
        // +X is the in-plane direction of motion; v differs from it by the node drift only.
        assert!(angle_between(&(q * Vector3::x()), &v) < 3e-4);
        assert!(angle_between(&(q * -Vector3::y()), &r.cross(&v)) < 3e-4);
    }

    /// Body +X follows the ground-relative velocity; without steering it would be ~3.9° off.
    #[test]
    fn yaw_steering_follows_ground_relative_velocity() {
        let orbit = gf5b();
        let epoch: Instant = "2022-01-01T00:00:00Z".parse().unwrap();
        let mut worst_unsteered = 0.0f64;
        for k in 0..200 {
            let t = epoch.plus_seconds(k as f64 * 31.7);
            let p = orbit.point(t);
            let (r, v) = orbit.state(t);
            let v_rel = v - Vector3::z().cross(&r) * EARTH_ROTATION_RAD_S;
            let steered = orbit.q_j2000_from_steered(&p) * Vector3::x();
            assert!(angle_between(&steered, &v_rel).to_degrees() < 1e-6);
            let unsteered = orbit.q_j2000_from_lvlh(&p) * Vector3::x();
            worst_unsteered = worst_unsteered.max(angle_between(&unsteered, &v_rel).to_degrees());
            // Sign: near the ascending node the ground drifts towards LVLH −Y.
            if p.arg_lat_rad.cos() > 0.5 {
                assert!(orbit.yaw_steering_rad(p.arg_lat_rad) < 0.0);
            }
        }
        assert!((3.5..4.2).contains(&worst_unsteered), "{worst_unsteered}");
    }
}
