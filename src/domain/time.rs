//! Time: RFC 3339 UTC strings at the boundary, a uniform TAI count inside.
//!
//! [`Instant`] counts TAI nanoseconds since hifitime's reference epoch
//! (1900-01-01T00:00:00 TAI), so differences are true elapsed SI seconds even
//! across leap seconds; the UTC calendar (and its leap-second table) is applied
//! only when parsing and formatting, through `hifitime`.
//!
//! This is the crate's one calendar: [`CalendarDate`] (Gregorian dates, day of year, MJD)
//! and the UTC-day methods of [`Instant`] ([`Instant::utc_day_start`],
//! [`Instant::tai_minus_utc_s`], [`Instant::from_utc_mjd`]...). hifitime supplies the
//! leap-second table and the date check; the day count is one small function here (see
//! [`CalendarDate::days_since_1900`] for why).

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

    /// Elapsed SI seconds from `earlier` to `self`. In 128 bits when 64 overflow: two
    /// representable instants can be further apart than 64 bits of nanoseconds hold (a
    /// request may name both ends of the span). The common case stays in 64 bits, whose
    /// conversion to `f64` is one instruction (the 128-bit one is a library call, and this
    /// runs a few million times a calibration); both round to the nearest `f64`.
    pub fn seconds_since(self, earlier: Instant) -> f64 {
        let nanos = match self.0.checked_sub(earlier.0) {
            Some(nanos) => nanos as f64,
            None => (i128::from(self.0) - i128::from(earlier.0)) as f64,
        };
        nanos * 1e-9
    }

    /// `self` shifted by `seconds` (rounded to the nanosecond), saturating at the ends of
    /// the representable span rather than wrapping.
    pub fn plus_seconds(self, seconds: f64) -> Self {
        Self(self.0.saturating_add((seconds * 1e9).round() as i64))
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
        let date = CalendarDate::new(year, month, day)?;
        if hour > 23 || minute > 59 || second > 60 || nanos >= 1_000_000_000 {
            return None;
        }
        let naive_day_start = date.days_since_1900() * 86_400;
        let naive = naive_day_start + i64::from(hour) * 3_600 + i64::from(minute) * 60;
        if second == 60 {
            // 23:59:60 exists only where the next midnight starts a one-second leap.
            let midnight = naive_day_start + 86_400;
            let before = tai_minus_utc_at_naive(midnight - 1);
            if hour != 23 || minute != 59 || tai_minus_utc_at_naive(midnight) != before + 1 {
                return None;
            }
            (midnight + before)
                .checked_mul(1_000_000_000)?
                .checked_add(i64::from(nanos))
                .map(Self)
        } else {
            Self::from_naive_utc(naive + i64::from(second), nanos)
        }
    }

    /// From a Unix time (UTC seconds since 1970 without leap seconds) and nanoseconds.
    pub fn from_unix(seconds: i64, nanos: u32) -> Option<Self> {
        // 1900-01-01 → 1970-01-01 is 25 567 days.
        Self::from_naive_utc(seconds.checked_add(25_567 * 86_400)?, nanos)
    }

    /// The instant of a UTC Modified Julian Date (fractional days allowed), if representable.
    /// The fraction counts 86 400 s of the day, as IERS tables do: a leap second at the end
    /// of the day is not part of it.
    ///
    /// ```
    /// use alfe::domain::time::Instant;
    /// let t = Instant::from_utc_mjd(59_580.5).unwrap();
    /// assert_eq!(t.to_string(), "2022-01-01T12:00:00Z");
    /// ```
    pub fn from_utc_mjd(mjd: f64) -> Option<Self> {
        if !mjd.is_finite() {
            return None;
        }
        let whole = mjd.floor();
        let frac_ns = ((mjd - whole) * NANOS_PER_DAY as f64).round() as i64;
        let naive = (whole as i64)
            .checked_sub(MJD_OF_1900_01_01)?
            .checked_mul(86_400)?
            .checked_add(frac_ns / 1_000_000_000)?;
        Self::from_naive_utc(naive, (frac_ns % 1_000_000_000) as u32)
    }

    /// From a naive UTC second count since 1900 (a day is always 86 400 of them) and
    /// nanoseconds; `None` outside the representable span.
    fn from_naive_utc(naive: i64, nanos: u32) -> Option<Self> {
        naive
            .checked_add(tai_minus_utc_at_naive(naive))?
            .checked_mul(1_000_000_000)?
            .checked_add(i64::from(nanos))
            .map(Self)
    }

    /// The start (00:00:00 UTC) of the UTC day holding `self`; `None` only on the first day of
    /// the representable span (1607), whose midnight lies before it.
    ///
    /// ```
    /// use alfe::domain::time::Instant;
    /// let t: Instant = "2016-12-31T23:59:60.5Z".parse().unwrap(); // inside the leap second
    /// let day = t.utc_day_start().unwrap();
    /// assert_eq!(day.to_string(), "2016-12-31T00:00:00Z");
    /// assert_eq!(day.next_utc_day_start().unwrap().seconds_since(day), 86_401.0);
    /// ```
    pub fn utc_day_start(self) -> Option<Self> {
        let naive = self.naive_utc_seconds();
        Self::from_naive_utc(naive - naive.rem_euclid(86_400), 0)
    }

    /// The start of the UTC day after the one holding `self` (86 400 s after the day's start,
    /// 86 401 s across a leap second: the leap-second table decides); `None` past the
    /// representable span (2192).
    pub fn next_utc_day_start(self) -> Option<Self> {
        let naive = self.naive_utc_seconds();
        Self::from_naive_utc(naive - naive.rem_euclid(86_400) + 86_400, 0)
    }

    /// TAI − UTC in whole seconds at `self`. Inside a leap second (23:59:60) this is still the
    /// old value: UTC is taken to run on to 24:00:00 and step back by one second there.
    ///
    /// ```
    /// use alfe::domain::time::Instant;
    /// let t = |s: &str| s.parse::<Instant>().unwrap();
    /// assert_eq!(t("2016-12-31T23:59:60.5Z").tai_minus_utc_s(), 36);
    /// assert_eq!(t("2017-01-01T00:00:00Z").tai_minus_utc_s(), 37);
    /// ```
    pub fn tai_minus_utc_s(self) -> i64 {
        let tai_s = self.0.div_euclid(1_000_000_000);
        let (naive, in_leap) = naive_utc_from_tai(tai_s);
        // In the leap second the naive count is that of 23:59:59, one second short of 23:59:60.
        tai_s - naive - i64::from(in_leap)
    }

    /// The naive UTC second count of `self` (that of 23:59:59 inside a leap second).
    fn naive_utc_seconds(self) -> i64 {
        naive_utc_from_tai(self.0.div_euclid(1_000_000_000)).0
    }

    /// Calendar UTC fields `(year, month, day, hour, minute, second, nanos)`; `second` is 60
    /// inside a leap second.
    pub fn to_utc(self) -> (i32, u8, u8, u8, u8, u8, u32) {
        let tai_s = self.0.div_euclid(1_000_000_000);
        let nanos = self.0.rem_euclid(1_000_000_000) as u32;
        let (naive, in_leap) = naive_utc_from_tai(tai_s);
        let day = naive.div_euclid(86_400);
        let secs = naive.rem_euclid(86_400);
        let date = CalendarDate::from_days_since_1900(day);
        let second = (secs % 60) as u8 + u8::from(in_leap);
        (
            date.year,
            date.month,
            date.day,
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
        (i128::from(self.0) - i128::from(J2000_TAI_NANOS)) as f64 / 86_400e9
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

/// MJD of 1900-01-01, the day [`Instant`]'s count starts on (MJD 0 is 1858-11-17).
const MJD_OF_1900_01_01: i64 = 15_020;
const NANOS_PER_DAY: i64 = 86_400_000_000_000;

/// A date of the proleptic Gregorian calendar (as UTC and TAI both name their days); it
/// always exists.
///
/// ```
/// use alfe::domain::time::CalendarDate;
/// assert_eq!(CalendarDate::new(1858, 11, 17).unwrap().mjd(), 0);
/// assert_eq!(CalendarDate::new(2000, 1, 1).unwrap().mjd(), 51_544);
/// assert!(CalendarDate::new(2023, 2, 29).is_none());
/// let leap_day = CalendarDate::from_day_of_year(2024, 60).unwrap();
/// assert_eq!((leap_day.month(), leap_day.day()), (2, 29));
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct CalendarDate {
    year: i32,
    month: u8,
    day: u8,
}

impl CalendarDate {
    /// The date, if it exists (month 1–12, day within the month, 29 February in leap years).
    pub fn new(year: i32, month: u8, day: u8) -> Option<Self> {
        // hifitime's check is right (Gregorian leap years) and a few comparisons; at 00:00:00
        // it never reaches its leap-second clause.
        hifitime::is_gregorian_valid(year, month, day, 0, 0, 0, 0).then_some(Self {
            year,
            month,
            day,
        })
    }

    /// The `day_of_year`-th day of `year` (1 is 1 January), if the year has that many.
    pub fn from_day_of_year(year: i32, day_of_year: u16) -> Option<Self> {
        let january_1 = Self {
            year,
            month: 1,
            day: 1,
        };
        let date =
            Self::from_days_since_1900(january_1.days_since_1900() + i64::from(day_of_year) - 1);
        (day_of_year >= 1 && date.year == year).then_some(date)
    }

    pub fn year(self) -> i32 {
        self.year
    }

    /// 1 (January) to 12.
    pub fn month(self) -> u8 {
        self.month
    }

    /// 1 to 31.
    pub fn day(self) -> u8 {
        self.day
    }

    /// The Modified Julian Date of the day (MJD 0 is 1858-11-17).
    pub fn mjd(self) -> i64 {
        self.days_since_1900() + MJD_OF_1900_01_01
    }

    /// Days since 1900-01-01 (H. Hinnant's `days_from_civil`,
    /// <https://howardhinnant.github.io/date_algorithms.html>).
    ///
    /// Not hifitime's: its Gregorian constructor adds the leap days one year at a time in
    /// `Duration` arithmetic, and its day-to-date inverse is private and steps through
    /// `i128`; parse and Display run these for every timestamp of a batch answer. The unit
    /// tests check both directions against hifitime.
    fn days_since_1900(self) -> i64 {
        let y = i64::from(self.year) - i64::from(self.month <= 2);
        let era = y.div_euclid(400);
        let yoe = y - era * 400;
        let m = i64::from(self.month);
        let doy = (153 * (if m > 2 { m - 3 } else { m + 9 }) + 2) / 5 + i64::from(self.day) - 1;
        let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
        // Hinnant counts from 0000-03-01; 1900-01-01 is day 693 901 of that count.
        era * 146_097 + doe - 693_901
    }

    /// The inverse of [`Self::days_since_1900`] (Hinnant's `civil_from_days`), for day counts
    /// whose year fits an `i32` (all of [`Instant`]'s span and far beyond).
    fn from_days_since_1900(days: i64) -> Self {
        let z = days + 693_901;
        let era = z.div_euclid(146_097);
        let doe = z - era * 146_097;
        let yoe = (doe - doe / 1_460 + doe / 36_524 - doe / 146_096) / 365;
        let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
        let mp = (5 * doy + 2) / 153;
        let day = (doy - (153 * mp + 2) / 5 + 1) as u8;
        let month = if mp < 10 { mp + 3 } else { mp - 9 } as u8;
        let year = (yoe + era * 400 + i64::from(month <= 2)) as i32;
        Self { year, month, day }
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
    fn instants_centuries_apart_neither_overflow_nor_wrap() {
        // Found by schemathesis: a recalibration from 1610 to 2022 panicked in debug builds.
        let early: Instant = "1610-01-01T00:00:00Z".parse().unwrap();
        let late: Instant = "2191-01-01T00:00:00Z".parse().unwrap();
        // 212 206 calendar days (Python's datetime), plus at most TAI − UTC's 37 s.
        let beyond_days = late.seconds_since(early) - 212_206.0 * 86_400.0;
        assert!((0.0..=37.0).contains(&beyond_days), "{beyond_days}");
        assert!(early.seconds_since(late) < 0.0);
        assert_eq!(late.plus_seconds(1e12), Instant::from_tai_nanos(i64::MAX));
        assert_eq!(early.plus_seconds(-1e12), Instant::from_tai_nanos(i64::MIN));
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

    #[test]
    fn mjd_of_known_dates() {
        let mjd = |y, m, d| CalendarDate::new(y, m, d).unwrap().mjd();
        assert_eq!(mjd(1858, 11, 17), 0);
        assert_eq!(mjd(1900, 1, 1), 15_020);
        assert_eq!(mjd(2000, 1, 1), 51_544);
        assert_eq!(mjd(2017, 1, 1), 57_754);
        // JD − 2 400 000.5 of dates in Meeus, "Astronomical Algorithms", ch. 7, and the
        // Unix epoch: before 1970, before 1900 and after 2100.
        assert_eq!(mjd(1600, 1, 1), -94_553); // JD 2 305 447.5
        assert_eq!(mjd(1957, 10, 4), 36_115); // JD 2 436 115.5 (Sputnik 1)
        assert_eq!(mjd(1970, 1, 1), 40_587);
        assert_eq!(mjd(2100, 1, 1), 88_069); // JD 2 488 069.5
        assert_eq!(mjd(2100, 3, 1), 88_128); // 2100 is not a leap year
    }

    #[test]
    fn only_existing_dates_are_dates() {
        assert!(CalendarDate::new(2000, 2, 29).is_some());
        assert!(CalendarDate::new(2024, 2, 29).is_some());
        for (y, m, d) in [
            (1900, 2, 29),
            (2100, 2, 29),
            (2023, 2, 29),
            (2024, 4, 31),
            (2024, 13, 1),
            (2024, 0, 1),
            (2024, 1, 0),
            (2024, 1, 32),
        ] {
            assert!(CalendarDate::new(y, m, d).is_none(), "{y}-{m}-{d}");
        }
    }

    #[test]
    fn days_of_the_year() {
        let md = |y, doy| CalendarDate::from_day_of_year(y, doy).map(|d| (d.month(), d.day()));
        assert_eq!(md(2022, 1), Some((1, 1)));
        assert_eq!(md(2024, 60), Some((2, 29)));
        assert_eq!(md(2023, 60), Some((3, 1)));
        assert_eq!(md(2100, 60), Some((3, 1)));
        assert_eq!(md(2000, 60), Some((2, 29)));
        assert_eq!(md(2016, 366), Some((12, 31)));
        assert_eq!(md(2022, 365), Some((12, 31)));
        assert_eq!(md(2022, 366), None);
        assert_eq!(md(2022, 0), None);
    }

    #[test]
    fn tai_minus_utc_steps_at_the_2016_leap_second() {
        let t = |s: &str| s.parse::<Instant>().unwrap();
        assert_eq!(t("2016-12-31T23:59:59.9Z").tai_minus_utc_s(), 36);
        assert_eq!(t("2016-12-31T23:59:60.5Z").tai_minus_utc_s(), 36);
        assert_eq!(t("2017-01-01T00:00:00Z").tai_minus_utc_s(), 37);
        assert_eq!(t("2022-06-01T12:00:00Z").tai_minus_utc_s(), 37);
        assert_eq!(t("1972-01-01T00:00:00Z").tai_minus_utc_s(), 10);
        assert_eq!(
            Instant::from_utc_mjd(57_754.0),
            Some(t("2017-01-01T00:00:00Z"))
        );
        assert_eq!(
            Instant::from_utc_mjd(59_580.5),
            Some(t("2022-01-01T12:00:00Z"))
        );
        assert_eq!(Instant::from_utc_mjd(f64::NAN), None);
        assert_eq!(Instant::from_utc_mjd(-1e300), None);
    }

    #[test]
    fn utc_days_are_86_400_s_or_86_401_s_on_leap_second_days() {
        let day_length = |date: &str| {
            let start: Instant = format!("{date}T00:00:00Z").parse().unwrap();
            assert_eq!(start.utc_day_start(), Some(start));
            let noon = start.plus_seconds(43_200.0);
            assert_eq!(noon.utc_day_start(), Some(start));
            let next = noon.next_utc_day_start().unwrap();
            assert_eq!(next.plus_seconds(-1e-9).utc_day_start(), Some(start));
            next.seconds_since(start)
        };
        // Leap seconds from IERS Bulletin C.
        for leap_day in ["1972-06-30", "1998-12-31", "2015-06-30", "2016-12-31"] {
            assert_eq!(day_length(leap_day), 86_401.0, "{leap_day}");
        }
        for day in [
            "1957-10-04",
            "1969-07-20",
            "2000-02-29",
            "2017-01-01",
            "2150-12-31",
        ] {
            assert_eq!(day_length(day), 86_400.0, "{day}");
        }
    }

    #[test]
    fn utc_days_at_the_ends_of_the_span() {
        let first = Instant::from_tai_nanos(i64::MIN);
        assert_eq!(first.utc_day_start(), None);
        assert!(first.next_utc_day_start().is_some());
        let last = Instant::from_tai_nanos(i64::MAX);
        assert!(last.utc_day_start().is_some());
        assert_eq!(last.next_utc_day_start(), None);
    }

    proptest! {
        /// Both directions of the day count against hifitime's own calendar (its Gregorian
        /// constructor counts leap days year by year, independently of Hinnant's algorithm).
        #[test]
        fn calendar_agrees_with_hifitime(days in -106_000i64..106_000) {
            let date = CalendarDate::from_days_since_1900(days);
            prop_assert_eq!(date.days_since_1900(), days);
            prop_assert_eq!(CalendarDate::new(date.year, date.month, date.day), Some(date));
            let midnight = Epoch::from_gregorian_tai_at_midnight(date.year, date.month, date.day);
            prop_assert_eq!(
                Instant::from_epoch(midnight).map(Instant::tai_nanos),
                Some(days * NANOS_PER_DAY)
            );
            let (y, m, d, ..) = midnight.to_gregorian_tai();
            prop_assert_eq!((y, m, d), (date.year, date.month, date.day));
        }

        /// The UTC-day methods agree with the calendar fields of `to_utc`/`from_utc`.
        #[test]
        fn utc_days_agree_with_the_utc_fields(nanos in -9_000_000_000_000_000_000i64..9_000_000_000_000_000_000i64) {
            let t = Instant::from_tai_nanos(nanos);
            let (y, mo, d, h, mi, s, ns) = t.to_utc();
            let start = Instant::from_utc(y, mo, d, 0, 0, 0, 0).unwrap();
            prop_assert_eq!(t.utc_day_start(), Some(start));
            let naive_since_1900 = CalendarDate::new(y, mo, d).unwrap().days_since_1900() * 86_400
                + i64::from(h) * 3_600
                + i64::from(mi) * 60
                + i64::from(s);
            let tai_s = (nanos - i64::from(ns)).div_euclid(1_000_000_000);
            prop_assert_eq!(t.tai_minus_utc_s(), tai_s - naive_since_1900);
        }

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
