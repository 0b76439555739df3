//! Time: RFC 3339 UTC strings at the boundary, a uniform TAI count inside.
//!
//! [`Instant`] counts TAI nanoseconds since hifitime's reference epoch
//! (1900-01-01T00:00:00 TAI), so differences are true elapsed SI seconds even
//! across leap seconds; the UTC calendar (and its leap-second table) is applied
//! only when parsing and formatting, through `hifitime`.

use std::fmt;
use std::str::FromStr;

use hifitime::{Duration, Epoch};

/// A point in time on the TAI scale, with nanosecond resolution.
///
/// ```
/// use alfe::domain::time::Instant;
/// let t: Instant = "2016-12-31T23:59:60.5Z".parse().unwrap(); // inside a leap second
/// let next: Instant = "2017-01-01T00:00:00Z".parse().unwrap();
/// assert_eq!(next.seconds_since(t), 0.5);
/// assert_eq!(t.to_string(), "2016-12-31T23:59:60.5Z");
/// ```
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize,
)]
#[serde(try_from = "String", into = "String")]
pub struct Instant(i64);

/// Why a time string was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "invalid time {input:?}: {reason} (expected RFC 3339 UTC such as 2022-01-02T03:46:10.234Z)"
)]
pub struct TimeParseError {
    input: String,
    reason: &'static str,
}

impl Instant {
    /// From TAI nanoseconds since 1900-01-01T00:00:00 TAI.
    pub const fn from_tai_nanos(nanos: i64) -> Self {
        Self(nanos)
    }

    /// TAI nanoseconds since 1900-01-01T00:00:00 TAI.
    pub const fn tai_nanos(self) -> i64 {
        self.0
    }

    /// TAI seconds since 1900-01-01T00:00:00 TAI, for arithmetic.
    pub fn tai_seconds(self) -> f64 {
        self.0 as f64 * 1e-9
    }

    /// Elapsed SI seconds from `earlier` to `self`.
    pub fn seconds_since(self, earlier: Instant) -> f64 {
        (self.0 - earlier.0) as f64 * 1e-9
    }

    /// `self` shifted by `seconds` (rounded to the nanosecond).
    pub fn plus_seconds(self, seconds: f64) -> Self {
        Self(self.0 + (seconds * 1e9).round() as i64)
    }

    /// From calendar UTC fields; `second` may be 60 on a leap-second day.
    pub fn from_utc(
        year: i32,
        month: u8,
        day: u8,
        hour: u8,
        minute: u8,
        second: u8,
        nanos: u32,
    ) -> Option<Self> {
        if !(1..=12).contains(&month)
            || day < 1
            || day > days_in_month(year, month)
            || hour > 23
            || minute > 59
            || second > 60
            || nanos >= 1_000_000_000
        {
            return None;
        }
        let naive_day_start = days_from_civil(year, month, day) * 86_400;
        let naive = naive_day_start + i64::from(hour) * 3_600 + i64::from(minute) * 60;
        let tai_s = if second == 60 {
            // 23:59:60 exists only where the next midnight starts a one-second leap.
            let midnight = naive_day_start + 86_400;
            let before = tai_minus_utc_at_naive(midnight - 1);
            if hour != 23 || minute != 59 || tai_minus_utc_at_naive(midnight) != before + 1 {
                return None;
            }
            midnight - 1 + before + 1
        } else {
            let naive = naive + i64::from(second);
            naive + tai_minus_utc_at_naive(naive)
        };
        tai_s
            .checked_mul(1_000_000_000)?
            .checked_add(i64::from(nanos))
            .map(Self)
    }

    /// From a Unix time (UTC seconds since 1970 without leap seconds) and nanoseconds.
    pub fn from_unix(seconds: i64, nanos: u32) -> Option<Self> {
        // 1900-01-01 → 1970-01-01 is 25 567 days.
        let naive = seconds.checked_add(25_567 * 86_400)?;
        (naive + tai_minus_utc_at_naive(naive))
            .checked_mul(1_000_000_000)?
            .checked_add(i64::from(nanos))
            .map(Self)
    }

    /// Calendar UTC fields `(year, month, day, hour, minute, second, nanos)`; `second` is 60
    /// inside a leap second.
    pub fn to_utc(self) -> (i32, u8, u8, u8, u8, u8, u32) {
        let tai_s = self.0.div_euclid(1_000_000_000);
        let nanos = self.0.rem_euclid(1_000_000_000) as u32;
        let (naive, in_leap) = naive_utc_from_tai(tai_s);
        let day = naive.div_euclid(86_400);
        let secs = naive.rem_euclid(86_400);
        let (y, mo, d) = civil_from_days(day);
        let second = (secs % 60) as u8 + u8::from(in_leap);
        (
            y,
            mo,
            d,
            (secs / 3_600) as u8,
            (secs / 60 % 60) as u8,
            second,
            nanos,
        )
    }

    /// The hifitime epoch of this instant.
    pub fn to_epoch(self) -> Epoch {
        Epoch::from_tai_duration(Duration::from_total_nanoseconds(i128::from(self.0)))
    }

    /// From a hifitime epoch, if it lies within ±292 years of 1900.
    pub fn from_epoch(epoch: Epoch) -> Option<Self> {
        i64::try_from(epoch.to_tai_duration().total_nanoseconds())
            .ok()
            .map(Self)
    }

    /// Days (86 400 SI seconds) since J2000.0 (2000-01-01T12:00:00 TT), for slow ephemerides.
    pub fn days_since_j2000_tt(self) -> f64 {
        // J2000.0 TT = 2000-01-01T11:59:27.816 TAI; 1900-01-01 → 2000-01-01 is 36 524 days.
        const J2000_TAI_NANOS: i64 = (36_524 * 86_400 + 43_167) * 1_000_000_000 + 816_000_000;
        (self.0 - J2000_TAI_NANOS) as f64 / 86_400e9
    }
}

/// IERS leap seconds as `(naive UTC seconds since 1900 when the offset starts, TAI − UTC)`,
/// from hifitime's table. Before 1972 UTC was rubber seconds; 10 s is used there.
fn leap_table() -> &'static [(i64, i64)] {
    static TABLE: std::sync::LazyLock<Vec<(i64, i64)>> = std::sync::LazyLock::new(|| {
        hifitime::leap_seconds::LatestLeapSeconds::default()
            .filter(|leap| leap.announced_by_iers)
            .map(|leap| (leap.timestamp_tai_s as i64, leap.delta_at as i64))
            .collect()
    });
    &TABLE
}

/// TAI − UTC in whole seconds at a naive UTC second count.
fn tai_minus_utc_at_naive(naive: i64) -> i64 {
    let table = leap_table();
    match table.partition_point(|&(start, _)| start <= naive) {
        0 => table[0].1,
        i => table[i - 1].1,
    }
}

/// The naive UTC second count for a TAI second, and whether it lies inside a leap second
/// (then the count is that of 23:59:59 and the displayed second is 60).
fn naive_utc_from_tai(tai_s: i64) -> (i64, bool) {
    let table = leap_table();
    let i = table.partition_point(|&(start, delta)| start + delta <= tai_s);
    let delta = if i == 0 { table[0].1 } else { table[i - 1].1 };
    if let Some(&(next_start, next_delta)) = table.get(i)
        && next_delta == delta + 1
        && tai_s >= next_start + next_delta - 1
    {
        return (next_start - 1, true);
    }
    (tai_s - delta, false)
}

/// Days since 1900-01-01 of a proleptic Gregorian date (H. Hinnant's algorithm).
fn days_from_civil(year: i32, month: u8, day: u8) -> i64 {
    let y = i64::from(year) - i64::from(month <= 2);
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let m = i64::from(month);
    let doy = (153 * (if m > 2 { m - 3 } else { m + 9 }) + 2) / 5 + i64::from(day) - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    // Hinnant counts from 0000-03-01; 1900-01-01 is day 693 901 of that count.
    era * 146_097 + doe - 693_901
}

/// The inverse of [`days_from_civil`].
fn civil_from_days(days: i64) -> (i32, u8, u8) {
    let z = days + 693_901;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1_460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = (doy - (153 * mp + 2) / 5 + 1) as u8;
    let month = if mp < 10 { mp + 3 } else { mp - 9 } as u8;
    let year = (yoe + era * 400 + i64::from(month <= 2)) as i32;
    (year, month, day)
}

fn days_in_month(year: i32, month: u8) -> u8 {
    match month {
        2 if (year % 4 == 0 && year % 100 != 0) || year % 400 == 0 => 29,
        2 => 28,
        4 | 6 | 9 | 11 => 30,
        _ => 31,
    }
}

impl FromStr for Instant {
    type Err = TimeParseError;

    fn from_str(input: &str) -> Result<Self, Self::Err> {
        let fail = |reason| TimeParseError {
            input: input.to_owned(),
            reason,
        };
        let b = input.as_bytes();
        if b.len() < 20 || !b.is_ascii() {
            return Err(fail("too short"));
        }
        let Some(body) = input.strip_suffix('Z').or_else(|| input.strip_suffix('z')) else {
            return Err(fail("must end in Z (UTC)"));
        };
        let digits = |range: std::ops::Range<usize>| -> Result<u32, TimeParseError> {
            let s = &body[range];
            if s.bytes().all(|c| c.is_ascii_digit()) {
                Ok(s.parse().expect("ascii digits"))
            } else {
                Err(fail("non-digit in a date or time field"))
            }
        };
        let bb = body.as_bytes();
        if bb[4] != b'-'
            || bb[7] != b'-'
            || !matches!(bb[10], b'T' | b't')
            || bb[13] != b':'
            || bb[16] != b':'
        {
            return Err(fail("malformed separators"));
        }
        let (year, month, day) = (digits(0..4)?, digits(5..7)?, digits(8..10)?);
        let (hour, minute, second) = (digits(11..13)?, digits(14..16)?, digits(17..19)?);
        let nanos = match &body[19..] {
            "" => 0,
            frac => {
                let f = frac
                    .strip_prefix('.')
                    .ok_or_else(|| fail("unexpected text after seconds"))?;
                if f.is_empty() || f.len() > 9 || !f.bytes().all(|c| c.is_ascii_digit()) {
                    return Err(fail("fraction must have 1 to 9 digits"));
                }
                f.parse::<u32>().expect("ascii digits") * 10u32.pow(9 - f.len() as u32)
            }
        };
        if hour > 23 || minute > 59 || second > 60 {
            return Err(fail("time of day out of range"));
        }
        let narrow = |v: u32| u8::try_from(v).map_err(|_| fail("field out of range"));
        Self::from_utc(
            year as i32,
            narrow(month)?,
            narrow(day)?,
            narrow(hour)?,
            narrow(minute)?,
            narrow(second)?,
            nanos,
        )
        .ok_or_else(|| fail("no such UTC date and time"))
    }
}

impl fmt::Display for Instant {
    /// RFC 3339 UTC with `Z`, with the shortest fraction that is exact.
    /// Written digit by digit into a stack buffer: batch answers print 100 000 of these.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (y, mo, d, h, mi, s, ns) = self.to_utc();
        if !(0..=9999).contains(&y) {
            // Outside RFC 3339's four-digit years: still readable, never silently wrong.
            return write!(f, "{y:04}-{mo:02}-{d:02}T{h:02}:{mi:02}:{s:02}.{ns:09}Z");
        }
        let mut buf = *b"0000-00-00T00:00:00.000000000Z";
        let mut put = |at: usize, width: usize, mut v: u32| {
            for i in (at..at + width).rev() {
                buf[i] = b'0' + (v % 10) as u8;
                v /= 10;
            }
        };
        put(0, 4, y as u32);
        put(5, 2, u32::from(mo));
        put(8, 2, u32::from(d));
        put(11, 2, u32::from(h));
        put(14, 2, u32::from(mi));
        put(17, 2, u32::from(s));
        let end = if ns == 0 {
            19
        } else {
            put(20, 9, ns);
            let digits = 9 - decimal_trailing_zeros(ns);
            20 + digits as usize
        };
        buf[end] = b'Z';
        f.write_str(std::str::from_utf8(&buf[..=end]).expect("ASCII digits"))
    }
}

/// Decimal trailing zeros of a non-zero nanosecond count (at most 8).
fn decimal_trailing_zeros(mut v: u32) -> u32 {
    let mut zeros = 0;
    while v != 0 && v.is_multiple_of(10) {
        v /= 10;
        zeros += 1;
    }
    zeros
}

impl TryFrom<String> for Instant {
    type Error = TimeParseError;
    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

impl From<Instant> for String {
    fn from(t: Instant) -> Self {
        t.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn parses_contract_example() {
        let t: Instant = "2022-01-02T03:46:10.234Z".parse().unwrap();
        assert_eq!(t.to_string(), "2022-01-02T03:46:10.234Z");
    }

    #[test]
    fn counts_the_leap_second_at_end_of_2016() {
        let before: Instant = "2016-12-31T23:59:59Z".parse().unwrap();
        let after: Instant = "2017-01-01T00:00:00Z".parse().unwrap();
        assert_eq!(after.seconds_since(before), 2.0);
    }

    #[test]
    fn leap_second_is_displayed_as_second_60() {
        let t = Instant::from_utc(2016, 12, 31, 23, 59, 59, 500_000_000).unwrap();
        assert_eq!(t.to_string(), "2016-12-31T23:59:59.5Z");
        assert_eq!(t.plus_seconds(1.0).to_string(), "2016-12-31T23:59:60.5Z");
        assert_eq!(t.plus_seconds(2.0).to_string(), "2017-01-01T00:00:00.5Z");
        assert!(Instant::from_utc(2017, 12, 31, 23, 59, 60, 0).is_none());
    }

    #[test]
    fn unix_time_maps_to_utc() {
        let t = Instant::from_unix(1_640_995_200, 500_000_000).unwrap();
        assert_eq!(t.to_string(), "2022-01-01T00:00:00.5Z");
    }

    #[test]
    fn calendar_agrees_with_hifitime_away_from_leap_seconds() {
        for (y, mo, d) in [
            (1972, 1, 1),
            (2000, 2, 29),
            (2022, 1, 1),
            (2024, 12, 31),
            (2100, 3, 1),
        ] {
            let ours = Instant::from_utc(y, mo, d, 12, 34, 56, 789).unwrap();
            let theirs = Epoch::from_gregorian_utc(y, mo, d, 12, 34, 56, 789);
            assert_eq!(ours.to_epoch(), theirs, "{y}-{mo}-{d}");
        }
    }

    #[test]
    fn tai_minus_utc_is_37_s_in_2022() {
        let t: Instant = "2022-01-01T00:00:00Z".parse().unwrap();
        let tai = Instant::from_epoch(Epoch::from_gregorian_tai(2022, 1, 1, 0, 0, 0, 0)).unwrap();
        assert_eq!(tai.seconds_since(t), -37.0);
    }

    #[test]
    fn j2000_day_count() {
        let t: Instant = "2000-01-01T11:58:55.816Z".parse().unwrap(); // = J2000.0 TT
        assert!(t.days_since_j2000_tt().abs() < 1e-12);
    }

    #[test]
    fn refuses_bad_strings() {
        for bad in [
            "2022-01-02 03:46:10Z",
            "2022-01-02T03:46:10",
            "2022-01-02T03:46:10+08:00",
            "2022-02-30T00:00:00Z",
            "2022-01-02T24:00:00Z",
            "2022-01-02T03:46:10.Z",
            "2022-01-02T03:46:10.1234567890Z",
            "2022-01-01T23:59:60Z",
            "２０２２-01-02T03:46:10Z",
        ] {
            assert!(bad.parse::<Instant>().is_err(), "{bad} accepted");
        }
    }

    proptest! {
        #[test]
        fn display_parse_round_trip(nanos in 2_900_000_000_000_000_000i64..4_000_000_000_000_000_000i64) {
            let t = Instant::from_tai_nanos(nanos);
            let back: Instant = t.to_string().parse().unwrap();
            prop_assert_eq!(back, t);
        }

        #[test]
        fn never_panics_on_text(s in "\\PC{0,40}") {
            let _ = s.parse::<Instant>();
        }
    }
}
