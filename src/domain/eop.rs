//! Earth orientation parameters (EOP): the IERS `finals2000A` format and its interpolation.
//!
//! The terrestrial-to-celestial transformation of IERS Conventions 2010, chapter 5 (eq. 5.1)
//! needs two observed quantities that no model predicts to the accuracy wanted here: UT1 − UTC,
//! which sets the Earth rotation angle (§5.4.4), and the polar motion `x_p`, `y_p` (§5.4.1).
//! The IERS publishes both daily (at 0h UTC) in the fixed-width `finals2000A` files
//! (`finals2000A.all`, `.data`, `.daily`, one format).
//!
//! # Columns used
//! Bulletin B values (columns 135–165, the IERS's final combined series) are taken where the row
//! has them, else the Bulletin A values (rapid service / predictions, columns 19–68). LOD exists
//! only in Bulletin A (columns 80–86) and is optional. The celestial pole offsets dX, dY are not
//! read: the IAU 2006/2000A matrix of [`super::frames`] (like SOFA's `c2t06a`) omits them, which
//! leaves the CIP off by their size (≲ 0.3 mas ≈ 1.5e-9 rad). Rows without UT1 − UTC (the blank
//! tail of the prediction span) are skipped.
//!
//! # Interpolation
//! Four-point Lagrange (cubic) interpolation, as IERS Conventions 2010 §5.5.1 and the IERS's own
//! `INTERP.F` recommend for daily EOP, over the bracketing interval and its two neighbours (the
//! window is shifted inward at the ends of the table). UT1 − UTC jumps by one second across a
//! leap second, so the interpolated quantity is UT1 − TAI, which is smooth, on a TAI time axis;
//! UT1 − UTC is reconstructed with TAI − UTC at the query instant. The sub-daily tidal and
//! libration terms (§5.5.1–5.5.3, up to ~0.1 ms in UT1 and ~0.5 mas in polar motion) are not
//! added: they are below this project's needs (0.1 ms of UT1 moves the ground by ≤ 5 cm).

use super::time::CalendarDate;
use super::{Error, Instant};

/// Interpolation refuses to bridge a hole in the table wider than this (days).
pub const MAX_GAP_DAYS: f64 = 4.0;
const NANOS_PER_DAY: i64 = 86_400_000_000_000;

/// One daily row of EOP, as tabulated (at 0h UTC of `mjd`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EopSample {
    /// Modified Julian Date (UTC) of the row, usually a whole day.
    pub mjd: f64,
    /// Pole coordinate x_p in arcsec.
    pub x_arcsec: f64,
    /// Pole coordinate y_p in arcsec.
    pub y_arcsec: f64,
    /// UT1 − UTC in seconds.
    pub ut1_minus_utc_s: f64,
    /// Excess length of day in milliseconds, where tabulated.
    pub lod_ms: Option<f64>,
}

/// EOP at one instant, interpolated from an [`EopTable`] (or supplied by a caller).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EopValues {
    pub x_arcsec: f64,
    pub y_arcsec: f64,
    pub ut1_minus_utc_s: f64,
    pub lod_ms: Option<f64>,
}

impl EopValues {
    /// x_p in radians.
    pub fn xp_rad(&self) -> f64 {
        self.x_arcsec * ARCSEC_RAD
    }

    /// y_p in radians.
    pub fn yp_rad(&self) -> f64 {
        self.y_arcsec * ARCSEC_RAD
    }
}

const ARCSEC_RAD: f64 = std::f64::consts::PI / 648_000.0;

/// A validated EOP series: at least two rows, strictly increasing in MJD.
#[derive(Debug, Clone, PartialEq)]
pub struct EopTable {
    samples: Vec<EopSample>,
    /// TAI nanoseconds (as [`Instant`]) of each row's epoch.
    node_tai: Vec<i64>,
    /// UT1 − TAI of each row, seconds: continuous across leap seconds.
    ut1_minus_tai: Vec<f64>,
}

impl EopTable {
    /// Build from rows already parsed or loaded from storage.
    ///
    /// Refuses fewer than two rows, non-finite or implausible values (|UT1 − UTC| ≥ 1 s,
    /// |x_p|, |y_p| ≥ 2″) and MJDs that do not strictly increase.
    pub fn from_samples(samples: Vec<EopSample>) -> Result<Self, Error> {
        if samples.len() < 2 {
            return Err(Error::InsufficientData(format!(
                "an EOP table needs at least 2 daily rows, got {}",
                samples.len()
            )));
        }
        let mut node_tai = Vec::with_capacity(samples.len());
        let mut ut1_minus_tai = Vec::with_capacity(samples.len());
        for (i, s) in samples.iter().enumerate() {
            check_sample(s)
                .map_err(|reason| Error::InvalidParameter(format!("row {i}: {reason}")))?;
            if i > 0 && s.mjd <= samples[i - 1].mjd {
                return Err(Error::InvalidParameter(format!(
                    "row {i}: MJD {} does not follow {}",
                    s.mjd,
                    samples[i - 1].mjd
                )));
            }
            let t = Instant::from_utc_mjd(s.mjd).ok_or_else(|| {
                Error::OutOfRange(format!("row {i}: MJD {} is outside the time range", s.mjd))
            })?;
            node_tai.push(t.tai_nanos());
            ut1_minus_tai.push(s.ut1_minus_utc_s - t.tai_minus_utc_s() as f64);
        }
        Ok(Self {
            samples,
            node_tai,
            ut1_minus_tai,
        })
    }

    /// The rows, in increasing MJD.
    pub fn samples(&self) -> &[EopSample] {
        &self.samples
    }

    /// First and last tabulated instants (0h UTC of the first and last rows).
    pub fn range(&self) -> (Instant, Instant) {
        (
            Instant::from_tai_nanos(self.node_tai[0]),
            Instant::from_tai_nanos(*self.node_tai.last().expect("at least two rows")),
        )
    }

    /// Whether `[t0, t1]` lies within the table's range.
    pub fn covers(&self, t0: Instant, t1: Instant) -> bool {
        let (first, last) = self.range();
        first <= t0 && t1 <= last && t0 <= t1
    }

    /// EOP at `t` by four-point Lagrange interpolation (see the module notes), or `None`
    /// outside the table's range or across a hole wider than [`MAX_GAP_DAYS`].
    pub fn interpolate(&self, t: Instant) -> Option<EopValues> {
        let tq = t.tai_nanos();
        let n = self.node_tai.len();
        if tq < self.node_tai[0] || tq > self.node_tai[n - 1] {
            return None;
        }
        // Bracket: node_tai[i] ≤ tq ≤ node_tai[i + 1].
        let i = (self.node_tai.partition_point(|&x| x <= tq) - 1).min(n - 2);
        let gap_days = (self.node_tai[i + 1] - self.node_tai[i]) as f64 / NANOS_PER_DAY as f64;
        if gap_days > MAX_GAP_DAYS {
            return None;
        }
        let window = if n >= 4 {
            let lo = i.saturating_sub(1).min(n - 4);
            lo..lo + 4
        } else {
            i..i + 2
        };
        // Abscissae in days relative to the left bracket node: small, exact-enough numbers.
        let origin = self.node_tai[i];
        let days = |k: usize| (self.node_tai[k] - origin) as f64 / NANOS_PER_DAY as f64;
        let xq = (tq - origin) as f64 / NANOS_PER_DAY as f64;
        let mut xs = [0.0; 4];
        for (x, k) in xs.iter_mut().zip(window.clone()) {
            *x = days(k);
        }
        let weights = lagrange_weights(&xs[..window.len()], xq);
        let mix = |f: &dyn Fn(usize) -> f64| -> f64 {
            window
                .clone()
                .zip(&weights)
                .map(|(k, w)| w * f(k))
                .sum::<f64>()
        };
        let x_arcsec = mix(&|k| self.samples[k].x_arcsec);
        let y_arcsec = mix(&|k| self.samples[k].y_arcsec);
        let ut1_minus_tai = mix(&|k| self.ut1_minus_tai[k]);
        let lod_ms = if window.clone().all(|k| self.samples[k].lod_ms.is_some()) {
            Some(mix(&|k| self.samples[k].lod_ms.unwrap_or(0.0)))
        } else {
            match (self.samples[i].lod_ms, self.samples[i + 1].lod_ms) {
                (Some(a), Some(b)) => Some(a + (b - a) * xq / gap_days),
                _ => None,
            }
        };
        Some(EopValues {
            x_arcsec,
            y_arcsec,
            ut1_minus_utc_s: ut1_minus_tai + t.tai_minus_utc_s() as f64,
            lod_ms,
        })
    }
}

/// Weights of the Lagrange polynomial through abscissae `xs` (at most 4) evaluated at `x`;
/// unused trailing weights are zero.
fn lagrange_weights(xs: &[f64], x: f64) -> [f64; 4] {
    let mut w = [0.0; 4];
    for (j, wj) in w.iter_mut().enumerate().take(xs.len()) {
        *wj = (0..xs.len())
            .filter(|&k| k != j)
            .map(|k| (x - xs[k]) / (xs[j] - xs[k]))
            .product();
    }
    w
}

fn check_sample(s: &EopSample) -> Result<(), String> {
    let finite = [s.mjd, s.x_arcsec, s.y_arcsec, s.ut1_minus_utc_s]
        .iter()
        .chain(s.lod_ms.as_ref())
        .all(|v| v.is_finite());
    if !finite {
        return Err("non-finite value".into());
    }
    if s.ut1_minus_utc_s.abs() >= 1.0 {
        return Err(format!(
            "UT1-UTC {} s is not within ±1 s",
            s.ut1_minus_utc_s
        ));
    }
    if s.x_arcsec.abs() >= 2.0 || s.y_arcsec.abs() >= 2.0 {
        return Err(format!(
            "polar motion ({}, {}) arcsec is not within ±2 arcsec",
            s.x_arcsec, s.y_arcsec
        ));
    }
    if !(0.0..=200_000.0).contains(&s.mjd) {
        return Err(format!("MJD {} out of range", s.mjd));
    }
    Ok(())
}

/// Parse the IERS `finals2000A` fixed-width format (`finals2000A.all`, `.data`, `.daily`).
///
/// Columns (1-based, inclusive, per the IERS `readme.finals2000A`): year 1–2, month 3–4,
/// day 5–6, MJD 8–15, Bulletin A x_p 19–27, y_p 38–46 (arcsec), UT1 − UTC 59–68 (s), LOD 80–86
/// (ms); Bulletin B x_p 135–144, y_p 145–154, UT1 − UTC 155–165. Bulletin B is used where all
/// three B values are present, else Bulletin A. Blank lines and rows without UT1 − UTC are
/// skipped; a row with UT1 − UTC but no polar motion, a malformed number, a date that disagrees
/// with its MJD or an MJD that does not increase is refused with its 1-based line number.
pub fn parse_finals2000a(text: &str) -> Result<EopTable, Error> {
    let mut samples = Vec::new();
    for (index, raw) in text.lines().enumerate() {
        let line = index + 1;
        let fail = |reason: String| Error::Parse { line, reason };
        let row = raw.trim_end_matches(['\r', '\n']);
        if row.trim().is_empty() {
            continue;
        }
        if !row.is_ascii() {
            return Err(fail("non-ASCII text".into()));
        }
        let field = |a: usize, b: usize| -> &str {
            // 1-based inclusive columns; a line cut short has blank trailing fields.
            let end = b.min(row.len());
            if a > end { "" } else { row[a - 1..end].trim() }
        };
        let number = |a: usize, b: usize, what: &str| -> Result<Option<f64>, Error> {
            let s = field(a, b);
            if s.is_empty() {
                return Ok(None);
            }
            s.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .map(Some)
                .ok_or_else(|| fail(format!("{what} {s:?} (columns {a}-{b}) is not a number")))
        };
        let mjd = number(8, 15, "MJD")?.ok_or_else(|| fail("no MJD in columns 8-15".into()))?;
        check_date(field(1, 2), field(3, 4), field(5, 6), mjd).map_err(fail)?;
        let ut1_a = number(59, 68, "UT1-UTC (Bulletin A)")?;
        let ut1_b = number(155, 165, "UT1-UTC (Bulletin B)")?;
        let x_b = number(135, 144, "PM-x (Bulletin B)")?;
        let y_b = number(145, 154, "PM-y (Bulletin B)")?;
        let lod_ms = number(80, 86, "LOD")?;
        let (x, y, ut1) = match (x_b, y_b, ut1_b) {
            (Some(x), Some(y), Some(u)) => (Some(x), Some(y), Some(u)),
            _ => (
                number(19, 27, "PM-x (Bulletin A)")?,
                number(38, 46, "PM-y (Bulletin A)")?,
                ut1_a,
            ),
        };
        let Some(ut1_minus_utc_s) = ut1 else {
            continue; // the blank tail of the predictions
        };
        let (Some(x_arcsec), Some(y_arcsec)) = (x, y) else {
            return Err(fail("UT1-UTC without polar motion".into()));
        };
        let sample = EopSample {
            mjd,
            x_arcsec,
            y_arcsec,
            ut1_minus_utc_s,
            lod_ms,
        };
        check_sample(&sample).map_err(fail)?;
        if let Some(prev) = samples.last().map(|s: &EopSample| s.mjd)
            && mjd <= prev
        {
            return Err(fail(format!("MJD {mjd} does not follow {prev}")));
        }
        samples.push(sample);
    }
    EopTable::from_samples(samples)
}

/// The date columns must name the day of the MJD (years 00–99 map to 1900+ for
/// MJD ≤ 51543 and 2000+ after, per the format's readme).
fn check_date(yy: &str, mm: &str, dd: &str, mjd: f64) -> Result<(), String> {
    let parse = |s: &str| s.parse::<u8>().ok();
    let (Some(yy), Some(mm), Some(dd)) = (parse(yy), parse(mm), parse(dd)) else {
        return Err("malformed date in columns 1-6".into());
    };
    let century = if mjd <= 51_543.0 { 1900 } else { 2000 };
    let year = century + i32::from(yy);
    match CalendarDate::new(year, mm, dd) {
        Some(date) if date.mjd() == mjd.floor() as i64 => Ok(()),
        _ => Err(format!(
            "date {year:04}-{mm:02}-{dd:02} does not match MJD {mjd}"
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Real rows of `finals2000A.all` (astropy-iers-data) around the leap second of 2016-12-31,
    /// 2016-12-25 to 2017-01-07.
    const LEAP_ROWS: &str = include_str!("../../tests/fixtures/finals2000A_2016_leap.txt");

    /// Bulletin A prediction rows (no B columns), then the blank tail.
    const PREDICTION_ROWS: &str = "\
271124 61733.00 P  0.134813 0.017521  0.282066 0.027924  P-0.2723466 0.0249424                                                                                                             
271125 61734.00 P  0.133032 0.017548  0.282415 0.027979  P-0.2730380 0.0249945                                                                                                             
2712 1 61740.00 P  0.122455 0.017712  0.285081 0.028310  P-0.2737915 0.0253060                                                                                                             
2712 4 61743.00                                                                                                                                                                            
2712 5 61744.00
";

    fn t(s: &str) -> Instant {
        s.parse().unwrap()
    }

    #[test]
    fn parses_bulletin_b_where_present() {
        let table = parse_finals2000a(LEAP_ROWS).unwrap();
        let s = table.samples()[6];
        assert_eq!(s.mjd, 57_753.0);
        assert_eq!(s.x_arcsec, 0.081318);
        assert_eq!(s.y_arcsec, 0.262990);
        assert_eq!(s.ut1_minus_utc_s, -0.4077600);
        assert_eq!(s.lod_ms, Some(0.8842));
    }

    #[test]
    fn parses_bulletin_a_and_skips_the_blank_tail() {
        let table = parse_finals2000a(PREDICTION_ROWS).unwrap();
        assert_eq!(table.samples().len(), 3);
        let s = table.samples()[0];
        assert_eq!((s.x_arcsec, s.y_arcsec), (0.134813, 0.282066));
        assert_eq!(s.ut1_minus_utc_s, -0.2723466);
        assert_eq!(s.lod_ms, None);
        // A 6-day hole is not bridged; the rows either side of a day are.
        assert!(table.interpolate(t("2027-11-28T00:00:00Z")).is_none());
        assert!(table.interpolate(t("2027-11-24T12:00:00Z")).is_some());
    }

    #[test]
    fn the_leap_second_is_not_smeared() {
        let table = parse_finals2000a(LEAP_ROWS).unwrap();
        // Tabulated values are reproduced at the nodes.
        let at = table.interpolate(t("2017-01-01T00:00:00Z")).unwrap();
        assert!((at.ut1_minus_utc_s - 0.5912975).abs() < 1e-12);
        let at = table.interpolate(t("2016-12-31T00:00:00Z")).unwrap();
        assert!((at.ut1_minus_utc_s + 0.4077600).abs() < 1e-12);
        // Just before and after the leap: UT1 − UTC differs by ~1 s, UT1 itself runs on.
        let before = t("2016-12-31T23:59:59.5Z");
        let after = t("2017-01-01T00:00:00.5Z");
        let eb = table.interpolate(before).unwrap();
        let ea = table.interpolate(after).unwrap();
        assert!((eb.ut1_minus_utc_s + 0.40870).abs() < 1e-5, "{eb:?}");
        assert!((ea.ut1_minus_utc_s - 0.59130).abs() < 1e-5, "{ea:?}");
        let ut1_before = eb.ut1_minus_utc_s - before.tai_minus_utc_s() as f64;
        let ut1_after = ea.ut1_minus_utc_s - after.tai_minus_utc_s() as f64;
        // UT1 − TAI changes by ~LOD × 2 s / 1 day over those 2 SI seconds.
        assert!((ut1_after - ut1_before).abs() < 1e-7);
        // Mid-day of the leap day lies between the tabulated values, not half a second off.
        let mid = table.interpolate(t("2016-12-31T12:00:00Z")).unwrap();
        assert!(mid.ut1_minus_utc_s < -0.4077600 && mid.ut1_minus_utc_s > -0.409);
    }

    #[test]
    fn refuses_outside_the_table() {
        let table = parse_finals2000a(LEAP_ROWS).unwrap();
        assert!(table.interpolate(t("2016-12-24T23:59:59Z")).is_none());
        assert!(
            table
                .interpolate(t("2017-01-07T00:00:00.000000001Z"))
                .is_none()
        );
        assert!(table.interpolate(t("2017-01-07T00:00:00Z")).is_some());
        assert!(table.interpolate(t("2016-12-25T00:00:00Z")).is_some());
        assert!(table.covers(t("2016-12-25T00:00:00Z"), t("2017-01-07T00:00:00Z")));
        assert!(!table.covers(t("2016-12-25T00:00:00Z"), t("2017-01-07T00:00:01Z")));
    }

    #[test]
    fn cubic_interpolation_is_exact_for_cubics() {
        let samples: Vec<EopSample> = (0..8)
            .map(|k| {
                let d = f64::from(k);
                EopSample {
                    mjd: 59_580.0 + d,
                    x_arcsec: 0.1 + 0.01 * d - 0.002 * d * d + 0.0001 * d * d * d,
                    y_arcsec: 0.3,
                    ut1_minus_utc_s: -0.1 + 0.001 * d,
                    lod_ms: Some(1.0),
                }
            })
            .collect();
        let table = EopTable::from_samples(samples).unwrap();
        for (s, d) in [
            ("2022-01-03T06:00:00Z", 2.25),
            ("2022-01-01T03:00:00Z", 0.125),
        ] {
            let v = table.interpolate(t(s)).unwrap();
            let x = 0.1 + 0.01 * d - 0.002 * d * d + 0.0001 * d * d * d;
            assert!((v.x_arcsec - x).abs() < 1e-14, "{s}");
            assert!((v.ut1_minus_utc_s - (-0.1 + 0.001 * d)).abs() < 1e-14);
            assert_eq!(v.lod_ms.map(|l| (l - 1.0).abs() < 1e-14), Some(true));
        }
    }

    #[test]
    fn typed_errors_name_the_line() {
        let mut bad = LEAP_ROWS.lines().collect::<Vec<_>>();
        let broken = bad[5].replacen("-0.4069180", "-0.40x9180", 1);
        bad[5] = &broken;
        match parse_finals2000a(&bad.join("\n")) {
            Err(Error::Parse { line: 6, .. }) => {}
            other => panic!("{other:?}"),
        }
        // Date and MJD disagree.
        let shifted = LEAP_ROWS.replacen("161230 57752.00", "161230 57762.00", 1);
        assert!(matches!(
            parse_finals2000a(&shifted),
            Err(Error::Parse { line: 6, .. })
        ));
        // Out of order.
        let rows: Vec<&str> = LEAP_ROWS.lines().collect();
        let swapped = [rows[1], rows[0]].join("\n");
        assert!(matches!(
            parse_finals2000a(&swapped),
            Err(Error::Parse { line: 2, .. })
        ));
        // Polar motion missing with UT1 present.
        let row = format!("{}{}", &rows[0][..18], " ".repeat(rows[0].len() - 18));
        let row = format!("{}{}", &row[..58], &rows[0][58..134]);
        assert!(matches!(
            parse_finals2000a(&row),
            Err(Error::Parse { line: 1, .. })
        ));
        assert!(matches!(
            parse_finals2000a(""),
            Err(Error::InsufficientData(_))
        ));
        assert!(matches!(
            parse_finals2000a("ünïcode"),
            Err(Error::Parse { line: 1, .. })
        ));
    }

    #[test]
    fn never_panics_on_garbage() {
        use proptest::prelude::*;
        proptest!(|(s in "[ 0-9.\\-PI\n]{0,400}")| {
            let _ = parse_finals2000a(&s);
        });
    }
}
