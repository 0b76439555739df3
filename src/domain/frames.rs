//! Earth frames: `J2000` (taken as GCRS) ↔ `WGS84` (taken as ITRS), per IERS Conventions 2010.
//!
//! IERS Conventions 2010, chapter 5, eq. (5.1) writes the transformation as
//! `[GCRS] = Q(t) · R(t) · W(t) · [ITRS]` with `Q` the celestial motion of the CIP
//! (precession-nutation, IAU 2006/2000A, §5.6 and §5.7, in the CIO-based form of §5.4.4), `R`
//! the Earth rotation angle about the CIP (§5.4.2, eq. 5.15) and `W` the polar motion (§5.4.1,
//! with the TIO locator s′ of eq. 5.13). Our `R_wgs84_from_j2000` is the inverse,
//! `Wᵀ · Rᵀ · Qᵀ`, which is SOFA's celestial-to-terrestrial matrix `rc2t = rpom · R₃(ERA) · rc2i`
//! as `c2t06a` returns it ([`sofars`], a pure-Rust SOFA): `v_itrs = rc2t · v_gcrs`.
//!
//! Time scales: TT = TAI + 32.184 s (precession-nutation and s′ are functions of TT); UT1 =
//! UTC + (UT1 − UTC) from the EOP, or UT1 = UTC and zero polar motion without EOP (CONTRACT.md:
//! responses then say `"eop": "none"`). Leap seconds come from [`Instant`]'s table; two-part
//! Julian dates are formed from the integer nanosecond count so no precision is lost. The
//! celestial pole offsets dX, dY are not applied (as in `c2t06a`; ≲ 0.3 mas).
//!
//! Velocities (IERS Conventions 2010 §5.4.4 and the usual kinematics): with
//! `R(t) = rpom · R₃(ERA) · rc2i` and `ω = θ̇ · rpom · ẑ` (the CIP axis in ITRS times the
//! rotation rate), `Ṙ = −[ω]× R` when the slow changes of `rc2i` and `rpom` are neglected, so
//! `v_itrs = R · v_gcrs − ω × r_itrs` and `v_gcrs = Rᵀ · (v_itrs + ω × r_itrs)`. The rate is
//! θ̇ = 7.292115146706979e-5 rad/s × (1 − LOD/86 400 s) (eq. 5.15 differentiated; LOD from the
//! EOP where present, else 0). Neglecting d(rc2i)/dt — precession and nutation, ~1e-11 rad/s —
//! leaves a velocity error of that times |r|: 3.6e-5 m/s at 7 078 km, measured in the tests
//! against a central difference of the exact matrix (polar-motion rates add ~1e-7 m/s).
//!
//! For many evaluations, [`EarthRotation`] precomputes `rc2i`, `rpom` and UT1 − TAI on a grid
//! and interpolates them, computing only the Earth rotation angle exactly per call.

use nalgebra::{Matrix3, Rotation3, Vector3};
use sofars::erst::era00;
use sofars::pnp::{c2i06a, c2t06a, pom00, sp00};

use super::eop::{EopTable, EopValues};
use super::{Error, Instant, OrbitSample};

/// The nominal rate of the Earth rotation angle, rad per SI second of UT1:
/// 2π × 1.00273781191135448 / 86 400 (IERS Conventions 2010, eq. 5.15).
pub const EARTH_ROTATION_RATE_RAD_S: f64 = 7.292_115_146_706_979e-5;

const DJ00: f64 = 2_451_545.0;
const NANOS_PER_DAY: i64 = 86_400_000_000_000;
/// TT − TAI, exactly 32.184 s.
const TT_MINUS_TAI_NS: i64 = 32_184_000_000;
/// The reading 2000-01-01T12:00:00 of a scale that ticks with TAI, as nanoseconds of
/// [`Instant`] (1900-01-01T00:00:00 TAI is 0; 36 524 days to 2000-01-01).
const J2000_READING_NS: i64 = (36_524 * 86_400 + 43_200) * 1_000_000_000;

/// A two-part Julian date `(2451545 + whole days, fraction)` for a scale that reads
/// `reading_ns` (nanoseconds of the [`Instant`] count) plus `extra_s` seconds.
fn two_part_jd(reading_ns: i64, extra_s: f64) -> (f64, f64) {
    let d = reading_ns - J2000_READING_NS;
    let whole = d.div_euclid(NANOS_PER_DAY);
    let rem = d.rem_euclid(NANOS_PER_DAY);
    (
        DJ00 + whole as f64,
        rem as f64 / NANOS_PER_DAY as f64 + extra_s / 86_400.0,
    )
}

/// TT of `t` as a two-part Julian date (TT = TAI + 32.184 s).
pub fn jd_tt(t: Instant) -> (f64, f64) {
    two_part_jd(t.tai_nanos() + TT_MINUS_TAI_NS, 0.0)
}

/// UT1 − TAI at `t`, seconds: (UT1 − UTC from `eop`, or 0) − (TAI − UTC).
pub fn ut1_minus_tai_s(t: Instant, eop: Option<&EopValues>) -> f64 {
    eop.map_or(0.0, |e| e.ut1_minus_utc_s) - t.tai_minus_utc_s() as f64
}

/// UT1 of `t` as a two-part Julian date.
pub fn jd_ut1(t: Instant, eop: Option<&EopValues>) -> (f64, f64) {
    two_part_jd(t.tai_nanos(), ut1_minus_tai_s(t, eop))
}

/// Rate of the Earth rotation angle in rad per SI second, given the excess length of day.
pub fn earth_rotation_rate(lod_ms: Option<f64>) -> f64 {
    EARTH_ROTATION_RATE_RAD_S * (1.0 - lod_ms.unwrap_or(0.0) * 1e-3 / 86_400.0)
}

fn matrix(r: &[[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::new(
        r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
    )
}

/// `R_wgs84_from_j2000` at `t`: SOFA's `c2t06a` (IAU 2006/2000A, CIO based; IERS Conventions
/// 2010 eq. 5.1 inverted), so `v_wgs84 = R · v_j2000`. Without `eop`, UT1 = UTC and the
/// polar motion is zero.
pub fn r_wgs84_from_j2000(t: Instant, eop: Option<&EopValues>) -> Rotation3<f64> {
    let (tt1, tt2) = jd_tt(t);
    let (ut1, ut2) = jd_ut1(t, eop);
    let (xp, yp) = eop.map_or((0.0, 0.0), |e| (e.xp_rad(), e.yp_rad()));
    Rotation3::from_matrix_unchecked(matrix(&c2t06a(tt1, tt2, ut1, ut2, xp, yp)))
}

/// A J2000 state from a WGS84 one: `r_j = Rᵀ r_w`, `v_j = Rᵀ (v_w + ω × r_w)`
/// (see the module notes for ω and its error).
pub fn state_j2000_from_wgs84(
    t: Instant,
    r_wgs84_m: &Vector3<f64>,
    v_wgs84_mps: &Vector3<f64>,
    eop: Option<&EopValues>,
) -> (Vector3<f64>, Vector3<f64>) {
    EarthOrientation::exact(t, eop).state_j2000_from_wgs84(r_wgs84_m, v_wgs84_mps)
}

/// A WGS84 state from a J2000 one: `r_w = R r_j`, `v_w = R v_j − ω × r_w`.
pub fn state_wgs84_from_j2000(
    t: Instant,
    r_j2000_m: &Vector3<f64>,
    v_j2000_mps: &Vector3<f64>,
    eop: Option<&EopValues>,
) -> (Vector3<f64>, Vector3<f64>) {
    EarthOrientation::exact(t, eop).state_wgs84_from_j2000(r_j2000_m, v_j2000_mps)
}

/// The Earth's orientation at one instant: the rotation and the angular velocity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EarthOrientation {
    /// `R_wgs84_from_j2000`.
    pub r_wgs84_from_j2000: Rotation3<f64>,
    /// The Earth's angular velocity with respect to GCRS, in WGS84 (ITRS) axes, rad/s.
    pub omega_wgs84_rad_s: Vector3<f64>,
}

impl EarthOrientation {
    /// Exact at `t`: the same steps as SOFA's `c2t06a` (`c2i06a`, `era00`, `sp00`, `pom00`,
    /// composed as `rpom · R₃(ERA) · rc2i`), keeping `rpom` for the rotation axis.
    pub fn exact(t: Instant, eop: Option<&EopValues>) -> Self {
        let (tt1, tt2) = jd_tt(t);
        let (ut1, ut2) = jd_ut1(t, eop);
        let (xp, yp) = eop.map_or((0.0, 0.0), |e| (e.xp_rad(), e.yp_rad()));
        let rc2i = matrix(&c2i06a(tt1, tt2));
        let rpom = matrix(&pom00(xp, yp, sp00(tt1, tt2)));
        let rate = earth_rotation_rate(eop.and_then(|e| e.lod_ms));
        Self::compose(&rc2i, era00(ut1, ut2), &rpom, rate)
    }

    fn compose(rc2i: &Matrix3<f64>, era: f64, rpom: &Matrix3<f64>, rate: f64) -> Self {
        let (s, c) = era.sin_cos();
        let r3 = Matrix3::new(c, s, 0.0, -s, c, 0.0, 0.0, 0.0, 1.0);
        Self {
            r_wgs84_from_j2000: Rotation3::from_matrix_unchecked(rpom * (r3 * rc2i)),
            omega_wgs84_rad_s: rpom.column(2) * rate,
        }
    }

    /// `(r_j2000, v_j2000)` from `(r_wgs84, v_wgs84)`.
    pub fn state_j2000_from_wgs84(
        &self,
        r_wgs84_m: &Vector3<f64>,
        v_wgs84_mps: &Vector3<f64>,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let rt = self.r_wgs84_from_j2000.inverse();
        (
            rt * r_wgs84_m,
            rt * (v_wgs84_mps + self.omega_wgs84_rad_s.cross(r_wgs84_m)),
        )
    }

    /// `(r_wgs84, v_wgs84)` from `(r_j2000, v_j2000)`.
    pub fn state_wgs84_from_j2000(
        &self,
        r_j2000_m: &Vector3<f64>,
        v_j2000_mps: &Vector3<f64>,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let r = self.r_wgs84_from_j2000 * r_j2000_m;
        let v = self.r_wgs84_from_j2000 * v_j2000_mps - self.omega_wgs84_rad_s.cross(&r);
        (r, v)
    }
}

/// The angle in radians of the rotation `aᵀ · b`, accurate for tiny angles.
pub fn rotation_angle_between(a: &Rotation3<f64>, b: &Rotation3<f64>) -> f64 {
    let m = a.matrix().transpose() * b.matrix();
    let v = Vector3::new(
        m[(2, 1)] - m[(1, 2)],
        m[(0, 2)] - m[(2, 0)],
        m[(1, 0)] - m[(0, 1)],
    );
    (0.5 * v.norm()).atan2(0.5 * (m.trace() - 1.0))
}

/// Most grid nodes an [`EarthRotation`] accepts.
pub const MAX_NODES: usize = 1_000_000;

/// A fast Earth orientation over an interval `[t0, t1]`, for geolocating many pixels.
///
/// On a uniform grid of at most `step_s` it tabulates the celestial-to-intermediate matrix
/// `rc2i` (`c2i06a`: IAU 2006/2000A precession-nutation and the CIO locator s, which change
/// by ~1e-11 rad/s), the polar motion matrix `rpom` (`pom00` of the interpolated x_p, y_p and
/// s′), the smooth part of UT1 − TAI and the rotation rate; per call it interpolates those with
/// four-point Lagrange (cubic) weights and computes the Earth rotation angle exactly
/// (`era00`). Without EOP, UT1 − TAI = −(TAI − UTC) steps at leap seconds, which are kept as
/// exact steps rather than interpolated.
///
/// With `step_s` = 3 600 s it stays within 1e-14 rad of [`EarthOrientation::exact`] over a day
/// and within 4e-13 rad of ERFA's `c2t06a` over 2021–2023 with EOP (the daily EOP cubics have
/// kinks at their nodes that the hourly cubic smooths); the interpolated matrices are
/// orthogonal to the same order. Per call it costs one `sin_cos`, `era00` and two 3×3
/// products instead of the full IAU 2006/2000A series.
#[derive(Debug, Clone)]
pub struct EarthRotation {
    t0: i64,
    t1: i64,
    /// Grid spacing in nanoseconds (uniform, not necessarily whole).
    step_ns: f64,
    nodes: Vec<Node>,
    has_eop: bool,
    /// `(first TAI nanosecond, TAI − UTC)` of each leap-second span touching `[t0, t1]`.
    leaps: Vec<(i64, i64)>,
}

#[derive(Debug, Clone, Copy)]
struct Node {
    rc2i: Matrix3<f64>,
    rpom: Matrix3<f64>,
    /// UT1 − TAI where EOP is given (smooth across leap seconds), else 0.
    ut1_minus_tai_smooth: f64,
    rate: f64,
}

impl EarthRotation {
    /// Tabulate `[t0, t1]` every `step_s` seconds or less (at least 4 nodes).
    ///
    /// Refuses an empty or reversed interval, a non-positive or non-finite step, more than
    /// [`MAX_NODES`] nodes, and an EOP table that does not cover the interval.
    pub fn new(
        t0: Instant,
        t1: Instant,
        step_s: f64,
        eop: Option<&EopTable>,
    ) -> Result<Self, Error> {
        if t1 <= t0 {
            return Err(Error::InvalidParameter(format!(
                "Earth rotation interval {t0} .. {t1} is empty"
            )));
        }
        if !step_s.is_finite() || step_s <= 0.0 {
            return Err(Error::InvalidParameter(format!(
                "Earth rotation step {step_s} s must be positive"
            )));
        }
        if let Some(table) = eop
            && !table.covers(t0, t1)
        {
            let (first, last) = table.range();
            return Err(Error::OutOfRange(format!(
                "EOP table covers {first} .. {last}, not {t0} .. {t1}"
            )));
        }
        let span_ns = (t1.tai_nanos() - t0.tai_nanos()) as f64;
        let intervals = (span_ns / (step_s * 1e9)).ceil().max(3.0);
        if intervals >= MAX_NODES as f64 {
            return Err(Error::InvalidParameter(format!(
                "{intervals} Earth rotation steps exceed the limit of {MAX_NODES}"
            )));
        }
        let intervals = intervals as usize;
        let step_ns = span_ns / intervals as f64;
        let nodes = (0..=intervals)
            .map(|k| {
                let t = if k == intervals {
                    t1
                } else {
                    Instant::from_tai_nanos(t0.tai_nanos() + (k as f64 * step_ns).round() as i64)
                };
                let values = match eop {
                    Some(table) => Some(table.interpolate(t).ok_or_else(|| {
                        Error::InsufficientData(format!("no EOP at {t} (a hole in the table)"))
                    })?),
                    None => None,
                };
                let (tt1, tt2) = jd_tt(t);
                let (xp, yp) = values.map_or((0.0, 0.0), |e| (e.xp_rad(), e.yp_rad()));
                Ok(Node {
                    rc2i: matrix(&c2i06a(tt1, tt2)),
                    rpom: matrix(&pom00(xp, yp, sp00(tt1, tt2))),
                    ut1_minus_tai_smooth: values.map_or(0.0, |e| ut1_minus_tai_s(t, Some(&e))),
                    rate: earth_rotation_rate(values.and_then(|e| e.lod_ms)),
                })
            })
            .collect::<Result<Vec<_>, Error>>()?;
        let mut leaps = vec![(t0.tai_nanos(), t0.tai_minus_utc_s())];
        find_leaps(t0.tai_nanos(), t1.tai_nanos(), &mut leaps);
        Ok(Self {
            t0: t0.tai_nanos(),
            t1: t1.tai_nanos(),
            step_ns,
            nodes,
            has_eop: eop.is_some(),
            leaps,
        })
    }

    /// The tabulated interval.
    pub fn range(&self) -> (Instant, Instant) {
        (
            Instant::from_tai_nanos(self.t0),
            Instant::from_tai_nanos(self.t1),
        )
    }

    /// Whether EOP were applied.
    pub fn has_eop(&self) -> bool {
        self.has_eop
    }

    /// The Earth's orientation at `t`, or `OutOfRange` outside the tabulated interval.
    pub fn at(&self, t: Instant) -> Result<EarthOrientation, Error> {
        let tq = t.tai_nanos();
        if tq < self.t0 || tq > self.t1 {
            let (a, b) = self.range();
            return Err(Error::OutOfRange(format!(
                "{t} is outside the Earth rotation table {a} .. {b}"
            )));
        }
        let n = self.nodes.len() - 1; // intervals, ≥ 3
        let x = (tq - self.t0) as f64 / self.step_ns;
        let i = (x.floor() as usize).min(n - 1);
        let lo = i.saturating_sub(1).min(n - 3);
        let s = x - lo as f64;
        // Cubic Lagrange weights for nodes at 0, 1, 2, 3.
        let w = [
            -(s - 1.0) * (s - 2.0) * (s - 3.0) / 6.0,
            s * (s - 2.0) * (s - 3.0) / 2.0,
            -s * (s - 1.0) * (s - 3.0) / 2.0,
            s * (s - 1.0) * (s - 2.0) / 6.0,
        ];
        let win = &self.nodes[lo..lo + 4];
        let mut rc2i = Matrix3::zeros();
        let mut rpom = Matrix3::zeros();
        let mut u = 0.0;
        let mut rate = 0.0;
        for (node, wk) in win.iter().zip(w) {
            rc2i += node.rc2i * wk;
            rpom += node.rpom * wk;
            u += node.ut1_minus_tai_smooth * wk;
            rate += node.rate * wk;
        }
        if !self.has_eop {
            u -= self.tai_minus_utc_s(tq) as f64;
        }
        let (ut1, ut2) = two_part_jd(tq, u);
        Ok(EarthOrientation::compose(
            &rc2i,
            era00(ut1, ut2),
            &rpom,
            rate,
        ))
    }

    /// `R_wgs84_from_j2000` at `t` by the fast path.
    pub fn r_wgs84_from_j2000(&self, t: Instant) -> Result<Rotation3<f64>, Error> {
        self.at(t).map(|o| o.r_wgs84_from_j2000)
    }

    fn tai_minus_utc_s(&self, tq: i64) -> i64 {
        let k = self.leaps.partition_point(|&(start, _)| start <= tq);
        self.leaps[k.max(1) - 1].1
    }
}

/// Append the instants in `(a, b]` where TAI − UTC changes, found by bisection.
fn find_leaps(a: i64, b: i64, out: &mut Vec<(i64, i64)>) {
    let at = |ns| Instant::from_tai_nanos(ns).tai_minus_utc_s();
    let (la, lb) = (at(a), at(b));
    if la == lb {
        // Leap seconds are months apart; an interval shorter than 28 days holds at most one,
        // and a longer one is split so that none hides between equal ends.
        if b - a <= 28 * NANOS_PER_DAY {
            return;
        }
    } else if b - a == 1 {
        out.push((b, lb));
        return;
    }
    let mid = a + (b - a) / 2;
    find_leaps(a, mid, out);
    find_leaps(mid, b, out);
}

/// Orbit samples given in WGS84 (ITRS) turned into J2000 ones in place (position and
/// velocity, [`EarthOrientation::state_j2000_from_wgs84`]), through the fast
/// [`EarthRotation`] over their span (hourly nodes: within 1e-12 rad of the exact
/// rotation, i.e. micrometres at orbit radius). The EOP are applied when `eop` covers the
/// whole span; answers whether they were.
pub fn orbit_j2000_from_wgs84(
    samples: &mut [OrbitSample],
    eop: Option<&EopTable>,
) -> Result<bool, Error> {
    let (Some(t0), Some(t1)) = (
        samples.iter().map(|s| s.t).min(),
        samples.iter().map(|s| s.t).max(),
    ) else {
        return Ok(false);
    };
    // A zero-length span still needs an interval to tabulate.
    let t1 = t1.max(Instant::from_tai_nanos(t0.tai_nanos() + 1_000_000_000));
    let eop = eop.filter(|table| table.covers(t0, t1));
    let earth = EarthRotation::new(t0, t1, 3600.0, eop)?;
    for sample in samples.iter_mut() {
        let (r, v) = earth
            .at(sample.t)?
            .state_j2000_from_wgs84(&sample.position_m, &sample.velocity_mps);
        sample.position_m = r;
        sample.velocity_mps = v;
    }
    Ok(earth.has_eop())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::eop::parse_finals2000a;

    fn t(s: &str) -> Instant {
        s.parse().unwrap()
    }

    fn fixture_table() -> EopTable {
        parse_finals2000a(include_str!(
            "../../tests/fixtures/finals2000A_2021_2023.txt"
        ))
        .unwrap()
    }

    #[test]
    fn exact_orientation_is_c2t06a() {
        let table = fixture_table();
        for s in ["2022-03-04T05:06:07.891Z", "2023-07-01T00:00:00Z"] {
            let e = table.interpolate(t(s)).unwrap();
            for eop in [None, Some(&e)] {
                let a = r_wgs84_from_j2000(t(s), eop);
                let b = EarthOrientation::exact(t(s), eop).r_wgs84_from_j2000;
                assert!((a.matrix() - b.matrix()).amax() < 1e-15);
            }
        }
    }

    #[test]
    fn j2000_dates() {
        let j2000_tt = t("2000-01-01T11:58:55.816Z");
        assert_eq!(jd_tt(j2000_tt), (DJ00, 0.0));
        // 2022-01-01T00:00:00 UTC = JD 2459580.5 UTC; UT1 = UTC without EOP.
        let (a, b) = jd_ut1(t("2022-01-01T00:00:00Z"), None);
        assert!((a + b - 2_459_580.5).abs() < 1e-9);
        let (a, b) = jd_tt(t("2022-01-01T00:00:00Z"));
        assert!(((a - 2_459_580.5) + b - 69.184 / 86_400.0).abs() < 1e-12);
    }

    #[test]
    fn finds_the_leap_second() {
        let mut leaps = Vec::new();
        let a = t("2016-06-01T00:00:00Z").tai_nanos();
        let b = t("2017-03-01T00:00:00Z").tai_nanos();
        find_leaps(a, b, &mut leaps);
        assert_eq!(leaps, vec![(t("2017-01-01T00:00:00Z").tai_nanos(), 37)]);
    }

    fn orbit_state() -> (Vector3<f64>, Vector3<f64>) {
        // 705 km circular, inclined 98.2°, in J2000.
        let r: f64 = 6_378_137.0 + 705_000.0;
        let v = (3.986_004_418e14 / r).sqrt();
        let inc = 98.203_f64.to_radians();
        let u = 0.7_f64;
        let node = 1.1_f64;
        let p = Vector3::new(u.cos(), u.sin() * inc.cos(), u.sin() * inc.sin());
        let q = Vector3::new(-u.sin(), u.cos() * inc.cos(), u.cos() * inc.sin());
        let rot = Rotation3::from_axis_angle(&Vector3::z_axis(), node);
        (rot * p * r, rot * q * v)
    }

    #[test]
    fn state_round_trip() {
        let table = fixture_table();
        let time = t("2022-08-09T10:11:12.345678Z");
        let e = table.interpolate(time).unwrap();
        let (r, v) = orbit_state();
        for eop in [None, Some(&e)] {
            let (rw, vw) = state_wgs84_from_j2000(time, &r, &v, eop);
            let (rj, vj) = state_j2000_from_wgs84(time, &rw, &vw, eop);
            assert!((rj - r).norm() < 1e-6, "{}", (rj - r).norm());
            assert!((vj - v).norm() < 1e-6, "{}", (vj - v).norm());
            // The Earth-fixed velocity differs from the rotated inertial one by ω × r_w.
            let rot = r_wgs84_from_j2000(time, eop);
            let dv = (rot * v - vw).norm();
            assert!(
                (dv - EARTH_ROTATION_RATE_RAD_S * rw.xy().norm()).abs() < 1e-2,
                "{dv}"
            );
        }
    }

    #[test]
    fn earth_fixed_point_at_rest_moves_at_omega_r() {
        let time = t("2021-05-06T07:08:09.5Z");
        let e = fixture_table().interpolate(time).unwrap();
        let r = Vector3::new(42_164_000.0, 0.0, 0.0);
        for eop in [None, Some(&e)] {
            let (rj, vj) = state_j2000_from_wgs84(time, &r, &Vector3::zeros(), eop);
            let expect = earth_rotation_rate(eop.and_then(|e| e.lod_ms)) * r.norm();
            assert!((vj.norm() - expect).abs() < 1e-6 * expect, "{}", vj.norm());
            assert!(vj.dot(&rj).abs() < 1e-6 * vj.norm() * rj.norm());
            // Prograde: angular momentum along +Z of J2000, to the precession of the pole.
            assert!(rj.cross(&vj).normalize().z > 0.9999);
        }
    }

    #[test]
    fn velocity_matches_numerical_derivative_of_the_exact_rotation() {
        let table = fixture_table();
        let time = t("2023-02-03T04:05:06.789Z");
        let e = table.interpolate(time).unwrap();
        let (rj, vj) = orbit_state();
        let (rw, vw) = state_wgs84_from_j2000(time, &rj, &vj, Some(&e));
        // d/dt (Rᵀ r_w) = Ṙᵀ r_w + Rᵀ v_w, with Ṙ by a central difference over ±1 s, using
        // EOP interpolated at each side.
        let h = 1.0;
        let rot = |dt: f64| {
            let ti = time.plus_seconds(dt);
            r_wgs84_from_j2000(ti, table.interpolate(ti).as_ref())
        };
        let r_dot = (rot(h).matrix() - rot(-h).matrix()) / (2.0 * h);
        let rt = rot(0.0).matrix().transpose();
        let v_numeric = r_dot.transpose() * rw + rt * vw;
        let err = (v_numeric - vj).norm();
        // The analytic ω neglects precession-nutation and polar-motion rates (~1e-11 rad/s).
        eprintln!("analytic ω velocity vs numerical derivative: {err:.3e} m/s");
        assert!(err < 2e-4, "velocity error {err} m/s");
    }

    #[test]
    fn fast_path_matches_exact_over_a_day() {
        let table = fixture_table();
        let t0 = t("2022-05-17T00:00:00Z");
        let t1 = t0.plus_seconds(86_400.0);
        for eop in [None, Some(&table)] {
            let fast = EarthRotation::new(t0, t1, 3_600.0, eop).unwrap();
            let mut worst: f64 = 0.0;
            let mut worst_omega: f64 = 0.0;
            for k in 0..=2_000 {
                let ti = t0.plus_seconds(86_400.0 * f64::from(k) / 2_000.0 + 0.123_456_789);
                let ti = ti.min(t1);
                let values = eop.and_then(|tb| tb.interpolate(ti));
                let exact = EarthOrientation::exact(ti, values.as_ref());
                let got = fast.at(ti).unwrap();
                worst = worst.max(rotation_angle_between(
                    &exact.r_wgs84_from_j2000,
                    &got.r_wgs84_from_j2000,
                ));
                worst_omega =
                    worst_omega.max((exact.omega_wgs84_rad_s - got.omega_wgs84_rad_s).norm());
            }
            eprintln!(
                "fast path vs exact over a day (EOP: {}): {worst:.3e} rad, ω {worst_omega:.3e}",
                eop.is_some()
            );
            assert!(worst < 1e-10, "fast path off by {worst} rad");
            assert!(worst_omega < 1e-18, "ω off by {worst_omega}");
        }
    }

    #[test]
    fn fast_path_keeps_the_leap_second_step_without_eop() {
        let eop = parse_finals2000a(include_str!(
            "../../tests/fixtures/finals2000A_2016_leap.txt"
        ))
        .unwrap();
        let t0 = t("2016-12-31T12:00:00Z");
        let t1 = t("2017-01-01T12:00:00Z");
        for table in [None, Some(&eop)] {
            let fast = EarthRotation::new(t0, t1, 3_600.0, table).unwrap();
            for s in [
                "2016-12-31T23:59:59.5Z",
                "2016-12-31T23:59:60.25Z",
                "2017-01-01T00:00:00Z",
                "2017-01-01T00:00:00.5Z",
            ] {
                let values = table.and_then(|tb| tb.interpolate(t(s)));
                let exact = r_wgs84_from_j2000(t(s), values.as_ref());
                let got = fast.r_wgs84_from_j2000(t(s)).unwrap();
                let angle = rotation_angle_between(&exact, &got);
                assert!(angle < 1e-10, "{s}: {angle}");
            }
        }
    }

    #[test]
    fn wgs84_orbit_samples_become_the_exact_j2000_states() {
        let table = fixture_table();
        let (r, v) = orbit_state();
        let start = t("2022-03-04T05:06:07.891Z");
        let truth: Vec<OrbitSample> = (0..200)
            .map(|k| OrbitSample {
                t: start.plus_seconds(30.0 * k as f64),
                position_m: r,
                velocity_mps: v,
            })
            .collect();
        for eop in [None, Some(&table)] {
            let mut samples: Vec<OrbitSample> = truth
                .iter()
                .map(|s| {
                    let values = eop.and_then(|e| e.interpolate(s.t));
                    let (rw, vw) = state_wgs84_from_j2000(
                        s.t,
                        &s.position_m,
                        &s.velocity_mps,
                        values.as_ref(),
                    );
                    OrbitSample {
                        t: s.t,
                        position_m: rw,
                        velocity_mps: vw,
                    }
                })
                .collect();
            assert_eq!(
                orbit_j2000_from_wgs84(&mut samples, eop).unwrap(),
                eop.is_some()
            );
            for (got, want) in samples.iter().zip(&truth) {
                assert!((got.position_m - want.position_m).norm() < 1e-5, "{eop:?}");
                assert!((got.velocity_mps - want.velocity_mps).norm() < 1e-8);
            }
        }
        // EOP that do not cover the span are not applied.
        let mut late = vec![OrbitSample {
            t: t("2030-01-01T00:00:00Z"),
            position_m: r,
            velocity_mps: v,
        }];
        assert!(!orbit_j2000_from_wgs84(&mut late, Some(&table)).unwrap());
    }

    #[test]
    fn fast_path_refusals() {
        let table = fixture_table();
        let t0 = t("2022-01-01T00:00:00Z");
        let t1 = t("2022-01-02T00:00:00Z");
        assert!(EarthRotation::new(t1, t0, 60.0, None).is_err());
        assert!(EarthRotation::new(t0, t1, 0.0, None).is_err());
        assert!(EarthRotation::new(t0, t1, f64::NAN, None).is_err());
        assert!(EarthRotation::new(t0, t1, 1e-6, None).is_err());
        let late = t("2030-01-01T00:00:00Z");
        assert!(matches!(
            EarthRotation::new(t0, late, 3_600.0, Some(&table)),
            Err(Error::OutOfRange(_))
        ));
        let fast = EarthRotation::new(t0, t1, 3_600.0, None).unwrap();
        assert!(fast.at(t0).is_ok() && fast.at(t1).is_ok());
        assert!(matches!(
            fast.at(t1.plus_seconds(1e-9)),
            Err(Error::OutOfRange(_))
        ));
        // A short interval still gets four nodes.
        let short = EarthRotation::new(t0, t0.plus_seconds(1.0), 3_600.0, None).unwrap();
        let exact = r_wgs84_from_j2000(t0.plus_seconds(0.3), None);
        let got = short.r_wgs84_from_j2000(t0.plus_seconds(0.3)).unwrap();
        assert!(rotation_angle_between(&exact, &got) < 1e-12);
    }
}
