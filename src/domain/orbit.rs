//! Orbit position: the argument of latitude u the LFE models are indexed by.
//!
//! The paper models over latitude, which confuses ascending and descending passes
//! (their thermal states differ); alfe models over u (METHOD step 4) and maps a
//! client's geodetic latitude + pass to u here.

use nalgebra::Vector3;

use super::lanes::{self, F64x4, Vector3x4};
use super::telemetry::OrbitSample;
use super::{Error, Instant};

/// WGS84 semi-major axis, m.
pub const WGS84_A_M: f64 = 6_378_137.0;
/// WGS84 first eccentricity squared.
pub const WGS84_E2: f64 = 6.694_379_990_141_316e-3;

/// Direction of flight over the latitude band.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Pass {
    Ascending,
    Descending,
}

impl std::str::FromStr for Pass {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self, Error> {
        match s {
            "ascending" => Ok(Pass::Ascending),
            "descending" => Ok(Pass::Descending),
            _ => Err(Error::UnknownName {
                what: "pass",
                name: s.to_owned(),
            }),
        }
    }
}

/// Wrap an angle in degrees into [0, 360) (a non-finite angle stays non-finite).
///
/// Angles already in range, or one turn below it (an `atan2` in degrees), skip
/// `rem_euclid`'s `fmod`, with the result it would give.
///
/// ```
/// use alfe::domain::orbit::wrap_deg;
/// for a in [0.0f64, 359.9, -0.25, -1e-20, -360.0, 360.0, 725.5, -1000.0] {
///     let slow = a.rem_euclid(360.0);
///     assert_eq!(wrap_deg(a), if slow >= 360.0 { 0.0 } else { slow }, "{a}");
/// }
/// assert!(wrap_deg(f64::NAN).is_nan());
/// ```
#[inline]
pub fn wrap_deg(a: f64) -> f64 {
    let w = if (0.0..360.0).contains(&a) {
        return a;
    } else if (-360.0..0.0).contains(&a) {
        a + 360.0
    } else {
        a.rem_euclid(360.0)
    };
    // A tiny negative angle rounds to 360 itself.
    if w >= 360.0 { 0.0 } else { w }
}

/// Argument of latitude of an inertial state: the angle in the orbit plane from the
/// ascending node `n = ẑ × h` to the position, in [0, 360).
///
/// ```
/// use alfe::domain::orbit::arg_lat_deg_from_state;
/// use nalgebra::Vector3;
/// // Over the equator heading north-east: the ascending node.
/// let u = arg_lat_deg_from_state(&Vector3::new(7.0e6, 0.0, 0.0), &Vector3::new(0.0, 1.0e3, 7.4e3)).unwrap();
/// assert!(u.abs() < 1e-12);
/// ```
pub fn arg_lat_deg_from_state(
    position_m: &Vector3<f64>,
    velocity_mps: &Vector3<f64>,
) -> Result<f64, Error> {
    let h = position_m.cross(velocity_mps);
    let node = Vector3::z().cross(&h);
    let (h_norm, node_norm) = (h.norm(), node.norm());
    if !(h_norm.is_finite() && node_norm.is_finite()) {
        return Err(Error::NonFinite("orbit state"));
    }
    if node_norm <= 1e-12 * h_norm.max(f64::MIN_POSITIVE) || h_norm == 0.0 {
        return Err(Error::Degenerate(
            "equatorial or radial orbit: no ascending node",
        ));
    }
    let (h_hat, n_hat) = (h / h_norm, node / node_norm);
    let u = h_hat
        .dot(&n_hat.cross(position_m))
        .atan2(n_hat.dot(position_m));
    Ok(wrap_deg(u.to_degrees()))
}

/// [`arg_lat_deg_from_state`] of four states and the rate of u, deg/s (`|r × v| / |r|²`),
/// lane by lane the same operations; `None` where the scalar function errs in any lane.
pub fn arg_lat_deg_and_rate_x4(
    position_m: &Vector3x4,
    velocity_mps: &Vector3x4,
) -> Option<([f64; lanes::LANES], [f64; lanes::LANES])> {
    let h = lanes::cross(position_m, velocity_mps);
    let z = [F64x4::ZERO, F64x4::ZERO, F64x4::ONE];
    let node = lanes::cross(&z, &h);
    let (h_norm, node_norm) = (lanes::norm(&h), lanes::norm(&node));
    let (h_lanes, node_lanes) = (h_norm.to_array(), node_norm.to_array());
    for (&h_norm, &node_norm) in h_lanes.iter().zip(&node_lanes) {
        if !(h_norm.is_finite() && node_norm.is_finite())
            || node_norm <= 1e-12 * h_norm.max(f64::MIN_POSITIVE)
            || h_norm == 0.0
        {
            return None;
        }
    }
    let (h_hat, n_hat) = (lanes::div(&h, h_norm), lanes::div(&node, node_norm));
    let y = lanes::dot(&h_hat, &lanes::cross(&n_hat, position_m)).to_array();
    let x = lanes::dot(&n_hat, position_m).to_array();
    let rate = (h_norm / lanes::dot(position_m, position_m)).to_array();
    Some((
        std::array::from_fn(|l| wrap_deg(y[l].atan2(x[l]).to_degrees())),
        rate.map(f64::to_degrees),
    ))
}

/// Geocentric latitude, degrees, of a point at geodetic latitude `lat_deg` and
/// height `height_m` above the WGS84 ellipsoid (exact, along the ellipsoid normal).
pub fn geocentric_lat_deg(lat_deg: f64, height_m: f64) -> f64 {
    let phi = lat_deg.to_radians();
    let (s, c) = phi.sin_cos();
    let n = WGS84_A_M / (1.0 - WGS84_E2 * s * s).sqrt();
    ((n * (1.0 - WGS84_E2) + height_m) * s)
        .atan2((n + height_m) * c)
        .to_degrees()
}

/// u from the geodetic latitude of the sub-satellite point, the pass and the orbit's
/// inclination, with the satellite `height_m` above that point: `sin φc = sin i · sin u`
/// for the satellite's geocentric latitude φc.
///
/// Latitudes a little beyond the inclination's reach (J2 and precession move the
/// apex by hundredths of a degree) map to the apex; farther ones are refused.
pub fn arg_lat_deg_from_latitude(
    lat_deg: f64,
    pass: Pass,
    inclination_deg: f64,
    height_m: f64,
) -> Result<f64, Error> {
    if !(lat_deg.is_finite() && inclination_deg.is_finite() && height_m.is_finite()) {
        return Err(Error::NonFinite("latitude, inclination or height"));
    }
    if !(-90.0..=90.0).contains(&lat_deg) {
        return Err(Error::OutOfRange(format!(
            "lat_deg {lat_deg} is outside [-90, 90]"
        )));
    }
    let sin_i = inclination_deg.to_radians().sin();
    let max_lat_deg = sin_i.asin().to_degrees();
    let phi_c = geocentric_lat_deg(lat_deg, height_m);
    const APEX_TOLERANCE_DEG: f64 = 0.2;
    if phi_c.abs() > max_lat_deg + APEX_TOLERANCE_DEG {
        return Err(Error::OutOfRange(format!(
            "lat_deg {lat_deg} is beyond the orbit's reach (|lat| ≤ {max_lat_deg:.3}° geocentric)"
        )));
    }
    let u_north = (phi_c.to_radians().sin() / sin_i)
        .clamp(-1.0, 1.0)
        .asin()
        .to_degrees();
    Ok(wrap_deg(match pass {
        Pass::Ascending => u_north,
        Pass::Descending => 180.0 - u_north,
    }))
}

/// The pass a given u lies on: ascending in (270°, 90°), descending in [90°, 270°].
pub fn pass_of_arg_lat(arg_lat_deg: f64) -> Pass {
    let u = wrap_deg(arg_lat_deg);
    if (90.0..=270.0).contains(&u) {
        Pass::Descending
    } else {
        Pass::Ascending
    }
}

/// Orbit ephemeris, interpolated by cubic Hermite polynomials on positions and velocities.
///
/// With 1 s samples of a 705 km orbit the interpolation error is below a millimetre;
/// across a gap longer than `max_gap_s` interpolation is refused.
#[derive(Debug, Clone, PartialEq)]
pub struct OrbitTrack {
    t: Vec<Instant>,
    position_m: Vec<Vector3<f64>>,
    velocity_mps: Vec<Vector3<f64>>,
    max_gap_s: f64,
}

impl OrbitTrack {
    /// From samples in any order; exact duplicate times keep the first sample.
    pub fn new(samples: &[OrbitSample], max_gap_s: f64) -> Result<Self, Error> {
        if samples.is_empty() {
            return Err(Error::InsufficientData("no orbit samples".into()));
        }
        if !(max_gap_s.is_finite() && max_gap_s > 0.0) {
            return Err(Error::InvalidParameter(format!(
                "max_gap_s must be positive, got {max_gap_s}"
            )));
        }
        let mut sorted: Vec<&OrbitSample> = samples.iter().collect();
        if !samples.is_sorted_by_key(|s| s.t) {
            sorted.sort_by_key(|s| s.t);
        }
        sorted.dedup_by_key(|s| s.t);
        if sorted.iter().any(|s| {
            !(s.position_m.iter().all(|v| v.is_finite())
                && s.velocity_mps.iter().all(|v| v.is_finite()))
        }) {
            return Err(Error::NonFinite("orbit sample"));
        }
        Ok(Self {
            t: sorted.iter().map(|s| s.t).collect(),
            position_m: sorted.iter().map(|s| s.position_m).collect(),
            velocity_mps: sorted.iter().map(|s| s.velocity_mps).collect(),
            max_gap_s,
        })
    }

    /// First and last sample times.
    pub fn span(&self) -> (Instant, Instant) {
        (self.t[0], self.t[self.t.len() - 1])
    }

    /// Position and velocity at `t`, by Hermite interpolation of the bracketing samples.
    pub fn state_at(&self, t: Instant) -> Result<(Vector3<f64>, Vector3<f64>), Error> {
        self.state_after(t, self.t.partition_point(|&ti| ti <= t))
    }

    /// [`Self::state_at`] for times visited in ascending order. `cursor` keeps the index
    /// of the first sample after the last time asked for, so a sweep over a day of
    /// telemetry steps forward instead of searching the ephemeris at every epoch.
    pub fn state_at_sweeping(
        &self,
        t: Instant,
        cursor: &mut usize,
    ) -> Result<(Vector3<f64>, Vector3<f64>), Error> {
        if *cursor > self.t.len() || (*cursor > 0 && self.t[*cursor - 1] > t) {
            *cursor = self.t.partition_point(|&ti| ti <= t);
        }
        while *cursor < self.t.len() && self.t[*cursor] <= t {
            *cursor += 1;
        }
        self.state_after(t, *cursor)
    }

    /// [`Self::state_at_sweeping`] at four times in increasing order, lane by lane the
    /// same operations (so the same bits); `None` if any of them is outside the ephemeris
    /// or in a gap (the caller asks for those one at a time, for the error).
    pub fn states_at_sweeping_x4(
        &self,
        t: [Instant; lanes::LANES],
        cursor: &mut usize,
    ) -> Option<(Vector3x4, Vector3x4)> {
        let mut after = [0; lanes::LANES];
        for (after, &t) in after.iter_mut().zip(&t) {
            if *cursor > self.t.len() || (*cursor > 0 && self.t[*cursor - 1] > t) {
                *cursor = self.t.partition_point(|&ti| ti <= t);
            }
            while *cursor < self.t.len() && self.t[*cursor] <= t {
                *cursor += 1;
            }
            let i = *cursor;
            if i == 0 || i == self.t.len() && self.t[i - 1] != t {
                return None;
            }
            *after = i;
        }
        // As `state_after`: a time on a sample takes it as it is; between two, Hermite.
        let on_sample = std::array::from_fn::<_, { lanes::LANES }, _>(|l| {
            (self.t[after[l] - 1] == t[l]).then_some(after[l] - 1)
        });
        let mut dt = [1.0; lanes::LANES];
        let mut s = [0.0; lanes::LANES];
        let mut bracket = [[0; 2]; lanes::LANES];
        for l in 0..lanes::LANES {
            let i = after[l];
            // On a sample, lane l computes from that sample alone and is overwritten below.
            bracket[l] = if on_sample[l].is_some() {
                [i - 1, i - 1]
            } else {
                [i - 1, i]
            };
            if on_sample[l].is_none() {
                dt[l] = self.t[i].seconds_since(self.t[i - 1]);
                if dt[l] > self.max_gap_s {
                    return None;
                }
                s[l] = t[l].seconds_since(self.t[i - 1]) / dt[l];
            }
        }
        let gather = |column: &[Vector3<f64>], end: usize| -> Vector3x4 {
            std::array::from_fn(|k| F64x4::new(bracket.map(|b| column[b[end]][k])))
        };
        let dt = F64x4::new(dt);
        let scaled = |v: Vector3x4| v.map(|c| c * dt);
        let (p0, p1) = (gather(&self.position_m, 0), gather(&self.position_m, 1));
        let (v0, v1) = (
            scaled(gather(&self.velocity_mps, 0)),
            scaled(gather(&self.velocity_mps, 1)),
        );
        let s = F64x4::new(s);
        let (s2, s3) = (s * s, s * s * s);
        let splat = F64x4::splat;
        let combine = |w: [F64x4; 4]| -> Vector3x4 {
            std::array::from_fn(|k| p0[k] * w[0] + v0[k] * w[1] + p1[k] * w[2] + v1[k] * w[3])
        };
        let mut position = combine([
            splat(2.0) * s3 - splat(3.0) * s2 + F64x4::ONE,
            s3 - splat(2.0) * s2 + s,
            splat(-2.0) * s3 + splat(3.0) * s2,
            s3 - s2,
        ]);
        let mut velocity = lanes::div(
            &combine([
                splat(6.0) * s2 - splat(6.0) * s,
                splat(3.0) * s2 - splat(4.0) * s + F64x4::ONE,
                splat(-6.0) * s2 + splat(6.0) * s,
                splat(3.0) * s2 - splat(2.0) * s,
            ]),
            dt,
        );
        for (l, sample) in on_sample.iter().enumerate() {
            if let &Some(i) = sample {
                lanes::set_lane(&mut position, l, &self.position_m[i]);
                lanes::set_lane(&mut velocity, l, &self.velocity_mps[i]);
            }
        }
        Some((position, velocity))
    }

    /// The state at `t`, with `i` the index of the first sample later than `t`.
    fn state_after(&self, t: Instant, i: usize) -> Result<(Vector3<f64>, Vector3<f64>), Error> {
        if i > 0 && self.t[i - 1] == t {
            return Ok((self.position_m[i - 1], self.velocity_mps[i - 1]));
        }
        if i == 0 || i == self.t.len() {
            let (first, last) = self.span();
            return Err(Error::OutOfRange(format!(
                "{t} is outside the orbit ephemeris ({first} to {last})"
            )));
        }
        let (t0, t1) = (self.t[i - 1], self.t[i]);
        let dt = t1.seconds_since(t0);
        if dt > self.max_gap_s {
            return Err(Error::OutOfRange(format!(
                "{t} falls in a {dt:.1} s gap of the orbit ephemeris (longer than {} s)",
                self.max_gap_s
            )));
        }
        let s = t.seconds_since(t0) / dt;
        let (p0, p1) = (self.position_m[i - 1], self.position_m[i]);
        let (v0, v1) = (self.velocity_mps[i - 1] * dt, self.velocity_mps[i] * dt);
        let (s2, s3) = (s * s, s * s * s);
        let position = p0 * (2.0 * s3 - 3.0 * s2 + 1.0)
            + v0 * (s3 - 2.0 * s2 + s)
            + p1 * (-2.0 * s3 + 3.0 * s2)
            + v1 * (s3 - s2);
        let velocity = (p0 * (6.0 * s2 - 6.0 * s)
            + v0 * (3.0 * s2 - 4.0 * s + 1.0)
            + p1 * (-6.0 * s2 + 6.0 * s)
            + v1 * (3.0 * s2 - 2.0 * s))
            / dt;
        Ok((position, velocity))
    }

    /// u at `t` from the interpolated state.
    pub fn arg_lat_deg_at(&self, t: Instant) -> Result<f64, Error> {
        let (r, v) = self.state_at(t)?;
        arg_lat_deg_from_state(&r, &v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A circular orbit of inclination `inc_deg` and node `raan_deg`, at u.
    fn circular_state(inc_deg: f64, raan_deg: f64, u_deg: f64) -> (Vector3<f64>, Vector3<f64>) {
        let (r, speed) = (7.083e6, 7.5e3);
        let (i, o, u) = (
            inc_deg.to_radians(),
            raan_deg.to_radians(),
            u_deg.to_radians(),
        );
        let node = Vector3::new(o.cos(), o.sin(), 0.0);
        let normal = Vector3::new(o.sin() * i.sin(), -o.cos() * i.sin(), i.cos());
        let in_plane = normal.cross(&node);
        let position = (node * u.cos() + in_plane * u.sin()) * r;
        let velocity = (-node * u.sin() + in_plane * u.cos()) * speed;
        (position, velocity)
    }

    #[test]
    fn arg_lat_from_state_recovers_u_for_a_retrograde_orbit() {
        for u in [0.0, 37.5, 90.0, 179.0, 181.0, 270.0, 359.5] {
            let (r, v) = circular_state(98.203, 123.0, u);
            let got = arg_lat_deg_from_state(&r, &v).unwrap();
            assert!((got - u).abs() < 1e-9, "u {u} got {got}");
        }
    }

    #[test]
    fn four_lanes_of_states_and_u_are_the_scalar_ones_to_the_bit() {
        // 1 s ephemeris with a 90 s gap after 20 s; four-lane sweeps at 0.25 s steps land
        // between samples, on samples, at the ends and in the gap.
        let t0 = Instant::from_tai_nanos(1_000_000_000_000_000_000);
        let samples: Vec<OrbitSample> = (0..60)
            .map(|k| {
                let at_s = if k <= 20 { k as f64 } else { k as f64 + 90.0 };
                let (position_m, velocity_mps) = circular_state(98.203, 40.0, 0.06 * at_s + 300.0);
                OrbitSample {
                    t: t0.plus_seconds(at_s),
                    position_m,
                    velocity_mps,
                }
            })
            .collect();
        let track = OrbitTrack::new(&samples, 60.0).unwrap();
        let (mut vector_cursor, mut scalar_cursor) = (0, 0);
        let (mut covered, mut refused) = (0, 0);
        for start in 0..600 {
            let t = std::array::from_fn(|l| t0.plus_seconds(-0.5 + 0.25 * (start + l) as f64));
            let scalar: Vec<_> = t
                .iter()
                .map(|&t| track.state_at_sweeping(t, &mut scalar_cursor).ok())
                .collect();
            let Some((position, velocity)) = track.states_at_sweeping_x4(t, &mut vector_cursor)
            else {
                assert!(scalar.iter().any(Option::is_none), "refused at {start}");
                refused += 1;
                continue;
            };
            covered += 1;
            let (u, rate) = arg_lat_deg_and_rate_x4(&position, &velocity).unwrap();
            for (l, state) in scalar.iter().enumerate() {
                let (r, v) = state.expect("the lanes cover only what the scalar covers");
                let lane = |x: &Vector3x4| Vector3::from_fn(|k, _| x[k].to_array()[l]);
                assert_eq!((lane(&position), lane(&velocity)), (r, v), "{start} {l}");
                assert_eq!(u[l], arg_lat_deg_from_state(&r, &v).unwrap());
                let scalar_rate = (r.cross(&v).norm() / r.norm_squared()).to_degrees();
                assert_eq!(rate[l], scalar_rate);
            }
        }
        // Between samples, on them (every fourth time), before the start and in the gap: the
        // sweeps wholly inside the two covered spans (0–20 s and 111–149 s) are covered.
        assert_eq!((covered, refused), (228, 372));
    }

    #[test]
    fn latitude_and_pass_round_trip_through_geocentric_latitude() {
        let inc = 98.203;
        for u in [
            0.0, 20.0, 60.0, 89.0, 91.0, 150.0, 200.0, 260.0, 300.0, 350.0,
        ] {
            let (r, _) = circular_state(inc, 10.0, u);
            let phi_c = (r.z / r.norm()).asin().to_degrees();
            // Invert geocentric → geodetic at the satellite's height by bisection.
            let height = r.norm() - WGS84_A_M;
            let (mut lo, mut hi) = (-90.0, 90.0);
            for _ in 0..100 {
                let mid: f64 = 0.5 * (lo + hi);
                if geocentric_lat_deg(mid, height) < phi_c {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            let got = arg_lat_deg_from_latitude(lo, pass_of_arg_lat(u), inc, height).unwrap();
            assert!((got - u).abs() < 1e-6, "u {u} got {got}");
        }
    }

    #[test]
    fn latitude_beyond_the_orbit_is_refused_and_bad_numbers_are_typed() {
        assert!(matches!(
            arg_lat_deg_from_latitude(85.0, Pass::Ascending, 98.203, 705e3),
            Err(Error::OutOfRange(_))
        ));
        assert!(matches!(
            arg_lat_deg_from_latitude(f64::NAN, Pass::Ascending, 98.203, 705e3),
            Err(Error::NonFinite(_))
        ));
        assert_eq!(
            arg_lat_deg_from_latitude(0.0, Pass::Descending, 98.203, 705e3).unwrap(),
            180.0
        );
    }

    #[test]
    fn hermite_interpolation_of_a_circular_orbit_is_submillimetre() {
        let t0: Instant = "2022-01-01T00:00:00Z".parse().unwrap();
        let omega = 360.0 / 5928.0; // deg/s, ~98.8 min period
        let samples: Vec<OrbitSample> = (0..120)
            .map(|k| {
                let (position_m, velocity_mps) = circular_state(98.2, 40.0, k as f64 * omega);
                OrbitSample {
                    t: t0.plus_seconds(k as f64),
                    position_m,
                    velocity_mps: velocity_mps * (7.083e6 * omega.to_radians() / 7.5e3),
                }
            })
            .collect();
        let track = OrbitTrack::new(&samples, 10.0).unwrap();
        let t = t0.plus_seconds(50.37);
        let (r, _) = track.state_at(t).unwrap();
        let (truth, _) = circular_state(98.2, 40.0, 50.37 * omega);
        assert!((r - truth).norm() < 1e-3, "{}", (r - truth).norm());
        let u = track.arg_lat_deg_at(t).unwrap();
        assert!((u - 50.37 * omega).abs() < 1e-7);
        assert!(matches!(
            track.state_at(t0.plus_seconds(-1.0)),
            Err(Error::OutOfRange(_))
        ));
    }

    #[test]
    fn a_sweep_finds_the_states_a_search_finds() {
        let t0: Instant = "2022-01-01T00:00:00Z".parse().unwrap();
        let samples: Vec<OrbitSample> = [0.0, 1.0, 2.0, 3.0, 50.0, 51.0, 52.0]
            .iter()
            .map(|&s: &f64| OrbitSample {
                t: t0.plus_seconds(s),
                position_m: Vector3::new(7e6 + s, s * s, 1.0),
                velocity_mps: Vector3::new(1.0, 2.0 * s, 0.0),
            })
            .collect();
        let track = OrbitTrack::new(&samples, 10.0).unwrap();
        let mut cursor = 0;
        // Forward, through a sample time, a gap, the end, and back again.
        for s in [
            -1.0, 0.0, 0.25, 1.0, 2.5, 20.0, 50.5, 52.0, 53.0, 0.75, 51.5,
        ] {
            let t = t0.plus_seconds(s);
            let (searched, swept) = (track.state_at(t), track.state_at_sweeping(t, &mut cursor));
            assert_eq!(searched.is_ok(), swept.is_ok(), "{s}");
            if let (Ok(a), Ok(b)) = (searched, swept) {
                assert_eq!(a, b, "{s}");
            }
        }
    }

    #[test]
    fn interpolation_refuses_to_cross_a_gap() {
        let t0: Instant = "2022-01-01T00:00:00Z".parse().unwrap();
        let sample = |s: f64| OrbitSample {
            t: t0.plus_seconds(s),
            position_m: Vector3::new(7e6, 0.0, 0.0),
            velocity_mps: Vector3::new(0.0, 0.0, 7.5e3),
        };
        let track = OrbitTrack::new(&[sample(0.0), sample(1.0), sample(100.0)], 10.0).unwrap();
        assert!(track.state_at(t0.plus_seconds(0.5)).is_ok());
        assert!(matches!(
            track.state_at(t0.plus_seconds(50.0)),
            Err(Error::OutOfRange(_))
        ));
    }
}
