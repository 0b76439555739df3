//! CCSDS Navigation Data Messages in KVN (`KEYWORD = value` text): the files ground
//! segments exchange.
//!
//! - **AEM**, the Attitude Ephemeris Message of CCSDS 504.0-B-2 (ADM version 2): written
//!   from compensated attitudes, and parsed (ours, and ADM version 1 files as well).
//! - **OEM**, the Orbit Ephemeris Message of CCSDS 502.0-B-3: parsed into orbit samples for
//!   ingest, and written so round trips can be tested.
//!
//! Pure: text in, values out, no IO. Epochs are written in UTC without a zone suffix (the
//! `TIME_SYSTEM` line names the scale); files in UTC or TAI are read.
//!
//! # Attitude direction
//!
//! ADM 504.0-B-2 annex F2 defines the quaternion "from frame A to frame B" as the rotation
//! that carries the basis vectors of A onto those of B, with `X_B = M_BA · X_A` and `M_BA`
//! the transpose of the Hamilton matrix of CONTRACT.md. So `M(q) = M_BA^T = R_A_from_B`: the
//! AEM quaternion from `REF_FRAME_A = EME2000` to `REF_FRAME_B = SC_BODY_1` has the same four
//! numbers as our `q_j2000_from_body`. Version 2 dropped `ATTITUDE_DIR` and
//! `QUATERNION_TYPE` (the transformation is always A → B and data lines are always
//! `EPOCH Q1 Q2 Q3 QC`, scalar last), so we write `x y z w`. Version 1 files that say
//! `ATTITUDE_DIR = B2A`, or name the body as frame A, are read as the inverse rotation, and
//! `QUATERNION_TYPE = FIRST` as scalar-first lines.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::iter::Peekable;

use nalgebra::{UnitQuaternion, Vector3};

use crate::domain::rotation::checked_unit_quaternion;
use crate::domain::time::CalendarDate;
use crate::domain::{Instant, OrbitSample};

/// The media type of an AEM in KVN.
pub const AEM_MEDIA_TYPE: &str = "application/ccsds-aem";
/// The media type of an OEM in KVN.
pub const OEM_MEDIA_TYPE: &str = "application/ccsds-oem";

/// Why a message was refused, with the 1-based line it was found on.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CcsdsError {
    /// Not the structure the standard prescribes (a misplaced or unknown block, a bad line).
    #[error("line {line}: {reason}")]
    Syntax { line: usize, reason: String },
    /// A mandatory keyword is absent from the block that ends at `line`.
    #[error("line {line}: {keyword} is missing")]
    Missing { line: usize, keyword: &'static str },
    /// A value that is well formed but not one this service can use.
    #[error("line {line}: {keyword} = {value} is not supported: {reason}")]
    Unsupported {
        line: usize,
        keyword: &'static str,
        value: String,
        reason: &'static str,
    },
    /// A number, time or quaternion that cannot be what it claims to be.
    #[error("line {line}: {reason}")]
    Invalid { line: usize, reason: String },
}

impl CcsdsError {
    pub fn line(&self) -> usize {
        match self {
            Self::Syntax { line, .. }
            | Self::Missing { line, .. }
            | Self::Unsupported { line, .. }
            | Self::Invalid { line, .. } => *line,
        }
    }
}

fn syntax(line: usize, reason: impl Into<String>) -> CcsdsError {
    CcsdsError::Syntax {
        line,
        reason: reason.into(),
    }
}

fn invalid(line: usize, reason: impl Into<String>) -> CcsdsError {
    CcsdsError::Invalid {
        line,
        reason: reason.into(),
    }
}

/// The header every NDM starts with.
#[derive(Debug, Clone, PartialEq)]
pub struct Header {
    pub creation_date: Instant,
    pub originator: String,
    pub message_id: Option<String>,
    pub comments: Vec<String>,
}

// ---------------------------------------------------------------------------------------------
// Time

/// The time scales a message may be written in that this service reads exactly.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeSystem {
    Utc,
    Tai,
}

impl TimeSystem {
    fn parse(line: usize, value: &str) -> Result<Self, CcsdsError> {
        match value {
            "UTC" => Ok(Self::Utc),
            "TAI" => Ok(Self::Tai),
            _ => Err(CcsdsError::Unsupported {
                line,
                keyword: "TIME_SYSTEM",
                value: value.to_owned(),
                reason: "only UTC and TAI are read; convert the epochs to one of them",
            }),
        }
    }
}

/// A CCSDS ASCII time (`YYYY-MM-DDThh:mm:ss[.d…][Z]` or `YYYY-DDDThh:mm:ss[.d…][Z]`) in
/// `system`. Digits past the nanosecond are dropped (truncated, so a time never moves into
/// the next second).
pub fn parse_epoch(text: &str, system: TimeSystem) -> Result<Instant, String> {
    let fail = |why: &str| format!("invalid time {text:?}: {why}");
    let body = text.strip_suffix('Z').unwrap_or(text);
    let (date, time) = body
        .split_once('T')
        .ok_or_else(|| fail("expected YYYY-MM-DDThh:mm:ss"))?;
    let num = |s: &str, width: usize| -> Result<u32, String> {
        if s.len() == width && s.bytes().all(|b| b.is_ascii_digit()) {
            Ok(s.parse().expect("ascii digits"))
        } else {
            Err(fail("a date or time field has the wrong digits"))
        }
    };
    let (year, month, day) = match date.split('-').collect::<Vec<_>>()[..] {
        [y, m, d] => (num(y, 4)?, num(m, 2)?, num(d, 2)?),
        [y, doy] => {
            let year = num(y, 4)?;
            let date = u16::try_from(num(doy, 3)?)
                .ok()
                .and_then(|doy| CalendarDate::from_day_of_year(year as i32, doy))
                .ok_or_else(|| fail("day of year out of range"))?;
            (year, u32::from(date.month()), u32::from(date.day()))
        }
        _ => return Err(fail("expected YYYY-MM-DD or YYYY-DDD before T")),
    };
    let (hms, fraction) = match time.split_once('.') {
        Some((hms, f)) if !f.is_empty() && f.bytes().all(|b| b.is_ascii_digit()) => (hms, f),
        Some(_) => return Err(fail("the fraction of a second needs digits")),
        None => (time, ""),
    };
    let (hour, minute, second) = match hms.split(':').collect::<Vec<_>>()[..] {
        [h, m, s] => (num(h, 2)?, num(m, 2)?, num(s, 2)?),
        _ => return Err(fail("expected hh:mm:ss after T")),
    };
    let digits = &fraction[..fraction.len().min(9)];
    let nanos = if digits.is_empty() {
        0
    } else {
        digits.parse::<u32>().expect("ascii digits") * 10u32.pow(9 - digits.len() as u32)
    };
    let narrow = |v: u32| u8::try_from(v).map_err(|_| fail("field out of range"));
    let (month, day, hour, minute, second) = (
        narrow(month)?,
        narrow(day)?,
        narrow(hour)?,
        narrow(minute)?,
        narrow(second)?,
    );
    match system {
        TimeSystem::Utc => Instant::from_utc(year as i32, month, day, hour, minute, second, nanos)
            .ok_or_else(|| fail("no such UTC date and time")),
        TimeSystem::Tai => {
            // TAI has no leap seconds: second 60 never exists; the calendar check is hifitime's.
            if second > 59 {
                return Err(fail("TAI has no second 60"));
            }
            hifitime::Epoch::maybe_from_gregorian_tai(
                year as i32,
                month,
                day,
                hour,
                minute,
                second,
                nanos,
            )
            .ok()
            .and_then(Instant::from_epoch)
            .ok_or_else(|| fail("no such TAI date and time"))
        }
    }
}

/// An epoch as written in our messages: UTC, no zone suffix (`TIME_SYSTEM = UTC` says it).
pub fn format_epoch(t: Instant) -> String {
    let mut s = t.to_string();
    s.pop(); // the 'Z'
    s
}

// ---------------------------------------------------------------------------------------------
// KVN lines

/// One meaningful line of a KVN message.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Entry<'a> {
    Comment(&'a str),
    /// `KEYWORD = value`, with any trailing `[unit]` removed from the value.
    Pair(&'a str, &'a str),
    /// A line without `=`: a block marker such as `META_START`, or a data line.
    Words(&'a str),
}

/// The non-blank lines of `text` as `(line number, entry)`.
fn entries(text: &str) -> impl Iterator<Item = (usize, Entry<'_>)> {
    text.lines().enumerate().filter_map(|(i, raw)| {
        let line = raw.trim();
        let entry = if line.is_empty() {
            return None;
        } else if line == "COMMENT" {
            Entry::Comment("")
        } else if let Some(rest) = line.strip_prefix("COMMENT ") {
            Entry::Comment(rest.trim())
        } else if let Some((key, value)) = line.split_once('=') {
            let value = value.trim();
            let value = match value.rfind('[') {
                Some(at) if value.ends_with(']') => value[..at].trim_end(),
                _ => value,
            };
            Entry::Pair(key.trim(), value)
        } else {
            Entry::Words(line)
        };
        Some((i + 1, entry))
    })
}

/// Header keywords up to (not including) `META_START`.
fn parse_header<'a>(
    lines: &mut Peekable<impl Iterator<Item = (usize, Entry<'a>)>>,
    version_keyword: &'static str,
) -> Result<Header, CcsdsError> {
    match lines.next() {
        Some((line, Entry::Pair(key, value))) if key == version_keyword => {
            if !value.starts_with("1.") && !value.starts_with("2.") && !value.starts_with("3.") {
                return Err(CcsdsError::Unsupported {
                    line,
                    keyword: version_keyword,
                    value: value.to_owned(),
                    reason: "versions 1.x to 3.x are read",
                });
            }
        }
        Some((line, _)) => {
            return Err(syntax(
                line,
                format!("the first line must be {version_keyword} = x.y"),
            ));
        }
        None => return Err(syntax(1, "the message is empty")),
    }
    let (mut creation_date, mut originator, mut message_id) = (None, None, None);
    let mut comments = Vec::new();
    let mut last_line = 1;
    while let Some(&(line, entry)) = lines.peek() {
        match entry {
            Entry::Words("META_START") => break,
            Entry::Comment(c) => comments.push(c.to_owned()),
            Entry::Pair("CREATION_DATE", v) => {
                creation_date = Some(parse_epoch(v, TimeSystem::Utc).map_err(|e| invalid(line, e))?)
            }
            Entry::Pair("ORIGINATOR", v) => originator = Some(v.to_owned()),
            Entry::Pair("MESSAGE_ID", v) => message_id = Some(v.to_owned()),
            Entry::Pair("CLASSIFICATION", _) => {}
            Entry::Pair(key, _) => {
                return Err(syntax(line, format!("{key} is not a header keyword")));
            }
            Entry::Words(w) => return Err(syntax(line, format!("expected META_START, got {w:?}"))),
        }
        last_line = line;
        lines.next();
    }
    Ok(Header {
        creation_date: creation_date.ok_or(CcsdsError::Missing {
            line: last_line,
            keyword: "CREATION_DATE",
        })?,
        originator: originator.ok_or(CcsdsError::Missing {
            line: last_line,
            keyword: "ORIGINATOR",
        })?,
        message_id,
        comments,
    })
}

/// A metadata block between `META_START` and `META_STOP`.
#[derive(Debug)]
struct Metadata {
    /// Keyword → (value, line).
    values: HashMap<String, (String, usize)>,
    comments: Vec<String>,
    /// The line of `META_STOP`, where a missing keyword is reported.
    stop_line: usize,
}

impl Metadata {
    fn read<'a>(
        lines: &mut Peekable<impl Iterator<Item = (usize, Entry<'a>)>>,
    ) -> Result<Self, CcsdsError> {
        let start = match lines.next() {
            Some((line, Entry::Words("META_START"))) => line,
            Some((line, _)) => return Err(syntax(line, "expected META_START")),
            None => return Err(syntax(0, "expected META_START")),
        };
        let mut values = HashMap::new();
        let mut comments = Vec::new();
        for (line, entry) in lines.by_ref() {
            match entry {
                Entry::Words("META_STOP") => {
                    return Ok(Self {
                        values,
                        comments,
                        stop_line: line,
                    });
                }
                Entry::Comment(c) => comments.push(c.to_owned()),
                Entry::Pair(key, value) => {
                    if values
                        .insert(key.to_owned(), (value.to_owned(), line))
                        .is_some()
                    {
                        return Err(syntax(line, format!("{key} appears twice")));
                    }
                }
                Entry::Words(w) => {
                    return Err(syntax(line, format!("expected KEYWORD = value, got {w:?}")));
                }
            }
        }
        Err(syntax(start, "META_START without META_STOP"))
    }

    fn get(&self, key: &str) -> Option<(&str, usize)> {
        self.values.get(key).map(|(v, l)| (v.as_str(), *l))
    }

    fn required(&self, key: &'static str) -> Result<(&str, usize), CcsdsError> {
        self.get(key).ok_or(CcsdsError::Missing {
            line: self.stop_line,
            keyword: key,
        })
    }

    fn time_system(&self) -> Result<TimeSystem, CcsdsError> {
        let (value, line) = self.required("TIME_SYSTEM")?;
        TimeSystem::parse(line, value)
    }

    fn epoch(&self, key: &'static str, system: TimeSystem) -> Result<Instant, CcsdsError> {
        let (value, line) = self.required(key)?;
        parse_epoch(value, system).map_err(|e| invalid(line, e))
    }
}

fn number(line: usize, token: &str) -> Result<f64, CcsdsError> {
    match token.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(invalid(line, format!("{token:?} is not a finite number"))),
    }
}

/// `KEYWORD = value` padded so the values line up, as the standard's examples are.
fn kv(out: &mut String, key: &str, value: impl std::fmt::Display) {
    writeln!(out, "{key:<20} = {value}").expect("writing to a String");
}

fn write_header(out: &mut String, version_keyword: &str, version: &str, header: &Header) {
    kv(out, version_keyword, version);
    for c in &header.comments {
        writeln!(out, "COMMENT {c}").expect("writing to a String");
    }
    kv(out, "CREATION_DATE", format_epoch(header.creation_date));
    kv(out, "ORIGINATOR", &header.originator);
    if let Some(id) = &header.message_id {
        kv(out, "MESSAGE_ID", id);
    }
    out.push('\n');
}

// ---------------------------------------------------------------------------------------------
// AEM

/// An Attitude Ephemeris Message of quaternions.
#[derive(Debug, Clone, PartialEq)]
pub struct Aem {
    pub header: Header,
    pub segments: Vec<AemSegment>,
}

/// One metadata block and its attitudes.
#[derive(Debug, Clone, PartialEq)]
pub struct AemSegment {
    pub object_name: String,
    pub object_id: String,
    pub center_name: Option<String>,
    pub comments: Vec<String>,
    /// `INTERPOLATION_METHOD` and `INTERPOLATION_DEGREE`.
    pub interpolation: Option<(String, u32)>,
    /// `(t, q_j2000_from_body)` in time order.
    pub attitudes: Vec<(Instant, UnitQuaternion<f64>)>,
}

/// Frames that are our J2000 (GCRS axes) as far as a file can say; EME2000 differs from
/// GCRS by the ~23 mas frame bias, which the files this service exchanges do not resolve.
fn is_inertial(frame: &str) -> bool {
    matches!(frame, "EME2000" | "J2000" | "ICRF" | "GCRF")
}

fn is_body(frame: &str) -> bool {
    frame.starts_with("SC_BODY")
}

impl Aem {
    /// The message as KVN. A segment without attitudes spans no time (its START_TIME and
    /// STOP_TIME would be undefined) and is left out.
    pub fn to_kvn(&self) -> String {
        let mut out = String::with_capacity(
            1024 + self
                .segments
                .iter()
                .map(|s| 100 * s.attitudes.len())
                .sum::<usize>(),
        );
        write_header(&mut out, "CCSDS_AEM_VERS", "2.0", &self.header);
        for segment in self.segments.iter().filter(|s| !s.attitudes.is_empty()) {
            out.push_str("META_START\n");
            for c in &segment.comments {
                writeln!(out, "COMMENT {c}").expect("writing to a String");
            }
            kv(&mut out, "OBJECT_NAME", &segment.object_name);
            kv(&mut out, "OBJECT_ID", &segment.object_id);
            if let Some(center) = &segment.center_name {
                kv(&mut out, "CENTER_NAME", center);
            }
            kv(&mut out, "REF_FRAME_A", "EME2000");
            kv(&mut out, "REF_FRAME_B", "SC_BODY_1");
            kv(&mut out, "TIME_SYSTEM", "UTC");
            let first = segment.attitudes[0].0;
            let last = segment.attitudes[segment.attitudes.len() - 1].0;
            kv(&mut out, "START_TIME", format_epoch(first));
            kv(&mut out, "STOP_TIME", format_epoch(last));
            kv(&mut out, "ATTITUDE_TYPE", "QUATERNION");
            if let Some((method, degree)) = &segment.interpolation {
                kv(&mut out, "INTERPOLATION_METHOD", method);
                kv(&mut out, "INTERPOLATION_DEGREE", degree);
            }
            out.push_str("META_STOP\n\nDATA_START\n");
            for (t, q) in &segment.attitudes {
                // The standard recommends QC ≥ 0; q and −q are the same rotation.
                let q = q.quaternion();
                let s = if q.w < 0.0 { -1.0 } else { 1.0 };
                writeln!(
                    out,
                    "{} {:.15} {:.15} {:.15} {:.15}",
                    format_epoch(*t),
                    s * q.i,
                    s * q.j,
                    s * q.k,
                    s * q.w
                )
                .expect("writing to a String");
            }
            out.push_str("DATA_STOP\n\n");
        }
        out
    }

    /// Parse an AEM of quaternions (ADM version 1 or 2) into `q_j2000_from_body` per epoch.
    pub fn parse(text: &str) -> Result<Self, CcsdsError> {
        let mut lines = entries(text).peekable();
        let header = parse_header(&mut lines, "CCSDS_AEM_VERS")?;
        let mut segments = Vec::new();
        while lines.peek().is_some() {
            segments.push(parse_aem_segment(&mut lines)?);
        }
        if segments.is_empty() {
            return Err(syntax(
                text.lines().count(),
                "an AEM needs at least one segment",
            ));
        }
        Ok(Self { header, segments })
    }
}

fn parse_aem_segment<'a>(
    lines: &mut Peekable<impl Iterator<Item = (usize, Entry<'a>)>>,
) -> Result<AemSegment, CcsdsError> {
    let meta = Metadata::read(lines)?;
    let system = meta.time_system()?;
    let (attitude_type, line) = meta.required("ATTITUDE_TYPE")?;
    if attitude_type != "QUATERNION" {
        return Err(CcsdsError::Unsupported {
            line,
            keyword: "ATTITUDE_TYPE",
            value: attitude_type.to_owned(),
            reason: "only QUATERNION attitudes are read",
        });
    }
    let (frame_a, line_a) = meta.required("REF_FRAME_A")?;
    let (frame_b, line_b) = meta.required("REF_FRAME_B")?;
    let body_is_a = match (is_inertial(frame_a), is_body(frame_b)) {
        (true, true) => false,
        _ if is_body(frame_a) && is_inertial(frame_b) => true,
        _ => {
            return Err(CcsdsError::Unsupported {
                line: line_a.max(line_b),
                keyword: "REF_FRAME_A",
                value: format!("{frame_a} (REF_FRAME_B = {frame_b})"),
                reason: "one frame must be EME2000, ICRF or GCRF and the other SC_BODY_n",
            });
        }
    };
    // ADM version 1 only: which way the rotation goes and where the scalar is.
    let b2a = match meta.get("ATTITUDE_DIR") {
        None | Some(("A2B", _)) => false,
        Some(("B2A", _)) => true,
        Some((other, line)) => return Err(invalid(line, format!("ATTITUDE_DIR {other:?}"))),
    };
    let scalar_first = match meta.get("QUATERNION_TYPE") {
        None | Some(("LAST", _)) => false,
        Some(("FIRST", _)) => true,
        Some((other, line)) => return Err(invalid(line, format!("QUATERNION_TYPE {other:?}"))),
    };
    let start = meta.epoch("START_TIME", system)?;
    let stop = meta.epoch("STOP_TIME", system)?;
    let interpolation = match meta.get("INTERPOLATION_METHOD") {
        None => None,
        Some((method, _)) => {
            let degree = match meta.get("INTERPOLATION_DEGREE") {
                Some((d, line)) => d
                    .parse::<u32>()
                    .map_err(|_| invalid(line, format!("INTERPOLATION_DEGREE {d:?}")))?,
                None => 1,
            };
            Some((method.to_owned(), degree))
        }
    };
    let mut comments = meta.comments.clone();
    loop {
        match lines.next() {
            Some((_, Entry::Words("DATA_START"))) => break,
            Some((_, Entry::Comment(c))) => comments.push(c.to_owned()),
            Some((line, _)) => return Err(syntax(line, "expected DATA_START after META_STOP")),
            None => {
                return Err(syntax(
                    meta.stop_line,
                    "expected DATA_START after META_STOP",
                ));
            }
        }
    }
    let mut attitudes = Vec::new();
    for (line, entry) in lines.by_ref() {
        let words = match entry {
            Entry::Words("DATA_STOP") => {
                return Ok(AemSegment {
                    object_name: meta.required("OBJECT_NAME")?.0.to_owned(),
                    object_id: meta.required("OBJECT_ID")?.0.to_owned(),
                    center_name: meta.get("CENTER_NAME").map(|(v, _)| v.to_owned()),
                    comments,
                    interpolation,
                    attitudes,
                });
            }
            Entry::Comment(c) => {
                comments.push(c.to_owned());
                continue;
            }
            Entry::Words(words) => words,
            Entry::Pair(key, _) => return Err(syntax(line, format!("{key} inside DATA"))),
        };
        let tokens: Vec<&str> = words.split_whitespace().collect();
        let [epoch, a, b, c, d] = tokens[..] else {
            return Err(syntax(
                line,
                format!(
                    "expected an epoch and 4 quaternion components, got {} fields",
                    tokens.len()
                ),
            ));
        };
        let t = parse_epoch(epoch, system).map_err(|e| invalid(line, e))?;
        if t < start || t > stop {
            return Err(invalid(
                line,
                format!("{epoch} lies outside START_TIME..STOP_TIME"),
            ));
        }
        let [a, b, c, d] = [
            number(line, a)?,
            number(line, b)?,
            number(line, c)?,
            number(line, d)?,
        ];
        let (w, x, y, z) = if scalar_first {
            (a, b, c, d)
        } else {
            (d, a, b, c)
        };
        let q = checked_unit_quaternion(w, x, y, z).map_err(|e| invalid(line, e.to_string()))?;
        attitudes.push((t, if body_is_a != b2a { q.inverse() } else { q }));
    }
    Err(syntax(meta.stop_line, "DATA_START without DATA_STOP"))
}

// ---------------------------------------------------------------------------------------------
// OEM

/// The frame of an OEM segment, in the service's terms (CONTRACT: `J2000` | `WGS84`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OrbitFrame {
    /// `EME2000`, `ICRF` or `GCRF`.
    J2000,
    /// `ITRF*` (any realisation): the Earth-fixed frame the contract calls WGS84.
    Wgs84,
}

impl OrbitFrame {
    /// The `frame` value of `POST /v1/telemetry/orbit`.
    pub fn as_wire(self) -> &'static str {
        match self {
            Self::J2000 => "J2000",
            Self::Wgs84 => "WGS84",
        }
    }

    fn ccsds_name(self) -> &'static str {
        match self {
            Self::J2000 => "EME2000",
            Self::Wgs84 => "ITRF2000",
        }
    }
}

/// An Orbit Ephemeris Message's state vectors (covariances are read past, not kept).
#[derive(Debug, Clone, PartialEq)]
pub struct Oem {
    pub header: Header,
    pub segments: Vec<OemSegment>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct OemSegment {
    pub object_name: String,
    pub object_id: String,
    pub frame: OrbitFrame,
    pub comments: Vec<String>,
    /// States in metres and m/s, in `frame`.
    pub states: Vec<OrbitSample>,
}

impl Oem {
    /// The message as KVN, in km and km/s. Empty segments are left out, as in [`Aem::to_kvn`].
    pub fn to_kvn(&self) -> String {
        let mut out = String::new();
        write_header(&mut out, "CCSDS_OEM_VERS", "3.0", &self.header);
        for segment in self.segments.iter().filter(|s| !s.states.is_empty()) {
            out.push_str("META_START\n");
            for c in &segment.comments {
                writeln!(out, "COMMENT {c}").expect("writing to a String");
            }
            kv(&mut out, "OBJECT_NAME", &segment.object_name);
            kv(&mut out, "OBJECT_ID", &segment.object_id);
            kv(&mut out, "CENTER_NAME", "EARTH");
            kv(&mut out, "REF_FRAME", segment.frame.ccsds_name());
            kv(&mut out, "TIME_SYSTEM", "UTC");
            let first = segment.states[0].t;
            let last = segment.states[segment.states.len() - 1].t;
            kv(&mut out, "START_TIME", format_epoch(first));
            kv(&mut out, "STOP_TIME", format_epoch(last));
            out.push_str("META_STOP\n\n");
            for s in &segment.states {
                let (p, v) = (s.position_m / 1e3, s.velocity_mps / 1e3);
                writeln!(
                    out,
                    "{} {:.9} {:.9} {:.9} {:.12} {:.12} {:.12}",
                    format_epoch(s.t),
                    p.x,
                    p.y,
                    p.z,
                    v.x,
                    v.y,
                    v.z
                )
                .expect("writing to a String");
            }
            out.push('\n');
        }
        out
    }

    /// Parse an OEM (502.0-B-2 or -3) of an Earth orbiter in UTC or TAI.
    pub fn parse(text: &str) -> Result<Self, CcsdsError> {
        let mut lines = entries(text).peekable();
        let header = parse_header(&mut lines, "CCSDS_OEM_VERS")?;
        let mut segments = Vec::new();
        while lines.peek().is_some() {
            segments.push(parse_oem_segment(&mut lines)?);
        }
        if segments.is_empty() {
            return Err(syntax(
                text.lines().count(),
                "an OEM needs at least one segment",
            ));
        }
        Ok(Self { header, segments })
    }

    /// Every state of every segment, in file order.
    pub fn states(&self) -> impl Iterator<Item = &OrbitSample> {
        self.segments.iter().flat_map(|s| &s.states)
    }
}

fn parse_oem_segment<'a>(
    lines: &mut Peekable<impl Iterator<Item = (usize, Entry<'a>)>>,
) -> Result<OemSegment, CcsdsError> {
    let meta = Metadata::read(lines)?;
    let system = meta.time_system()?;
    let (center, line) = meta.required("CENTER_NAME")?;
    if center != "EARTH" {
        return Err(CcsdsError::Unsupported {
            line,
            keyword: "CENTER_NAME",
            value: center.to_owned(),
            reason: "the service handles Earth orbiters only",
        });
    }
    let (frame_name, line) = meta.required("REF_FRAME")?;
    let frame = if is_inertial(frame_name) {
        OrbitFrame::J2000
    } else if frame_name.starts_with("ITRF") {
        OrbitFrame::Wgs84
    } else {
        return Err(CcsdsError::Unsupported {
            line,
            keyword: "REF_FRAME",
            value: frame_name.to_owned(),
            reason: "send EME2000, ICRF, GCRF or an ITRF realisation",
        });
    };
    if let Some((epoch, line)) = meta.get("REF_FRAME_EPOCH") {
        return Err(CcsdsError::Unsupported {
            line,
            keyword: "REF_FRAME_EPOCH",
            value: epoch.to_owned(),
            reason: "frames of date are not read",
        });
    }
    meta.epoch("START_TIME", system)?;
    meta.epoch("STOP_TIME", system)?;
    let mut comments = meta.comments.clone();
    let mut states = Vec::new();
    while let Some(&(line, entry)) = lines.peek() {
        match entry {
            Entry::Words("META_START") => break,
            Entry::Words("COVARIANCE_START") => {
                lines.next();
                // Rows of numbers and their EPOCH/COV_REF_FRAME keywords, not kept.
                if !lines.any(|(_, e)| e == Entry::Words("COVARIANCE_STOP")) {
                    return Err(syntax(line, "COVARIANCE_START without COVARIANCE_STOP"));
                }
                continue;
            }
            Entry::Comment(c) => comments.push(c.to_owned()),
            Entry::Words(words) => {
                let tokens: Vec<&str> = words.split_whitespace().collect();
                // Accelerations (three more columns) are optional and not used.
                if tokens.len() != 7 && tokens.len() != 10 {
                    return Err(syntax(
                        line,
                        format!(
                            "expected an epoch, a position (km) and a velocity (km/s), got {} fields",
                            tokens.len()
                        ),
                    ));
                }
                let t = parse_epoch(tokens[0], system).map_err(|e| invalid(line, e))?;
                let mut v = [0.0; 6];
                for (slot, token) in v.iter_mut().zip(&tokens[1..7]) {
                    *slot = number(line, token)? * 1e3;
                }
                states.push(OrbitSample {
                    t,
                    position_m: Vector3::new(v[0], v[1], v[2]),
                    velocity_mps: Vector3::new(v[3], v[4], v[5]),
                });
            }
            Entry::Pair(key, _) => return Err(syntax(line, format!("{key} inside the data"))),
        }
        lines.next();
    }
    Ok(OemSegment {
        object_name: meta.required("OBJECT_NAME")?.0.to_owned(),
        object_id: meta.required("OBJECT_ID")?.0.to_owned(),
        frame,
        comments,
        states,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Quaternion;

    fn quaternion(w: f64, x: f64, y: f64, z: f64) -> UnitQuaternion<f64> {
        UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z))
    }

    fn t(s: &str) -> Instant {
        s.parse().unwrap()
    }

    fn header() -> Header {
        Header {
            creation_date: t("2026-12-14T01:00:00Z"),
            originator: "ALFE".into(),
            message_id: None,
            comments: vec!["made by a test".into()],
        }
    }

    fn aem() -> Aem {
        let attitudes = (0..5)
            .map(|k| {
                let q =
                    UnitQuaternion::from_euler_angles(0.1 * k as f64, -0.7, 2.9 + 0.05 * k as f64);
                (
                    t("2022-01-02T03:46:10.25Z").plus_seconds(0.25 * k as f64),
                    q,
                )
            })
            .collect();
        Aem {
            header: header(),
            segments: vec![AemSegment {
                object_name: "GF-5B".into(),
                object_id: "UNKNOWN".into(),
                center_name: Some("EARTH".into()),
                comments: vec!["pair ss12".into()],
                interpolation: Some(("LINEAR".into(), 1)),
                attitudes,
            }],
        }
    }

    #[test]
    fn aem_round_trips_and_has_the_version_2_header() {
        let original = aem();
        let text = original.to_kvn();
        for line in [
            "CCSDS_AEM_VERS       = 2.0",
            "CREATION_DATE        = 2026-12-14T01:00:00",
            "ORIGINATOR           = ALFE",
            "REF_FRAME_A          = EME2000",
            "REF_FRAME_B          = SC_BODY_1",
            "TIME_SYSTEM          = UTC",
            "START_TIME           = 2022-01-02T03:46:10.25",
            "STOP_TIME            = 2022-01-02T03:46:11.25",
            "ATTITUDE_TYPE        = QUATERNION",
            "DATA_START",
            "DATA_STOP",
        ] {
            assert!(
                text.lines().any(|l| l == line),
                "{line:?} missing in\n{text}"
            );
        }
        // Version 2 has neither keyword; writing them makes strict readers refuse the file.
        assert!(!text.contains("ATTITUDE_DIR") && !text.contains("QUATERNION_TYPE"));
        let back = Aem::parse(&text).unwrap();
        assert_eq!(back.header, original.header);
        let (a, b) = (&back.segments[0], &original.segments[0]);
        assert_eq!(
            (&a.object_name, &a.comments, &a.interpolation),
            (&b.object_name, &b.comments, &b.interpolation)
        );
        assert_eq!(a.attitudes.len(), b.attitudes.len());
        for ((ta, qa), (tb, qb)) in a.attitudes.iter().zip(&b.attitudes) {
            assert_eq!(ta, tb);
            assert!(qa.angle_to(qb) < 1e-14, "{qa} vs {qb}");
        }
    }

    #[test]
    fn data_lines_are_scalar_last_with_a_non_negative_scalar() {
        let q = quaternion(-0.5, 0.5, -0.5, 0.5); // the same rotation as (0.5, −0.5, 0.5, −0.5)
        let mut message = aem();
        message.segments[0].attitudes = vec![(t("2022-01-01T00:00:00Z"), q)];
        let text = message.to_kvn();
        let line = text
            .lines()
            .find(|l| l.starts_with("2022-01-01T00:00:00 "))
            .unwrap();
        let numbers: Vec<f64> = line
            .split_whitespace()
            .skip(1)
            .map(|v| v.parse().unwrap())
            .collect();
        assert_eq!(numbers, [-0.5, 0.5, -0.5, 0.5]);
    }

    /// Annex F2.2 of 504.0-B-2: frame B is frame A turned +90° about Z, so B's X axis is
    /// A's Y axis, and the quaternion from A to B is Q3 = QC = 0.7071.
    #[test]
    fn the_quaternion_from_a_to_b_is_our_q_a_from_b() {
        let text = "CCSDS_AEM_VERS = 2.0\nCREATION_DATE = 2002-11-04T17:22:31\nORIGINATOR = NASA/JPL\n\
            META_START\nOBJECT_NAME = X\nOBJECT_ID = 1996-062A\nREF_FRAME_A = EME2000\nREF_FRAME_B = SC_BODY_1\n\
            TIME_SYSTEM = UTC\nSTART_TIME = 1996-11-28T21:29:07.2555\nSTOP_TIME = 1996-11-28T21:29:07.2555\n\
            ATTITUDE_TYPE = QUATERNION\nMETA_STOP\nDATA_START\n\
            1996-11-28T21:29:07.2555 0 0 0.7071067811865476 0.7071067811865476\nDATA_STOP\n";
        let aem = Aem::parse(text).unwrap();
        let (_, q_j2000_from_body) = aem.segments[0].attitudes[0];
        let body_x_in_j2000 = q_j2000_from_body * Vector3::x();
        assert!(
            (body_x_in_j2000 - Vector3::y()).norm() < 1e-12,
            "{body_x_in_j2000}"
        );
        // X_B = M_BA · X_A: A's X axis has coordinates (0, −1, 0) in B.
        let a_x_in_body = q_j2000_from_body.inverse() * Vector3::x();
        assert!((a_x_in_body + Vector3::y()).norm() < 1e-12);
    }

    #[test]
    fn version_1_direction_and_scalar_position_are_honoured() {
        let v1 = |dir: &str, kind: &str, line: &str| {
            format!(
                "CCSDS_AEM_VERS = 1.0\nCOMMENT old file\nCREATION_DATE = 2008-071T17:09:49\nORIGINATOR = GSFC\n\n\
                 META_START\nOBJECT_NAME = X\nOBJECT_ID = X\nREF_FRAME_A = EME2000\nREF_FRAME_B = SC_BODY_1\n\
                 ATTITUDE_DIR = {dir}\nTIME_SYSTEM = TAI\nSTART_TIME = 2022-001T00:00:00\n\
                 STOP_TIME = 2022-001T00:00:01\nATTITUDE_TYPE = QUATERNION\nQUATERNION_TYPE = {kind}\nMETA_STOP\n\
                 COMMENT before data\nDATA_START\nCOMMENT inside data\n{line}\nDATA_STOP\n"
            )
        };
        let r = quaternion(0.8, 0.2, -0.4, 0.4).into_inner().normalize();
        let expected = UnitQuaternion::from_quaternion(r);
        let last = format!("2022-001T00:00:00.5 {} {} {} {}", r.i, r.j, r.k, r.w);
        let first = format!("2022-001T00:00:00.5 {} {} {} {}", r.w, r.i, r.j, r.k);
        let parsed = |text: String| Aem::parse(&text).unwrap().segments[0].attitudes[0];
        let (epoch, q) = parsed(v1("A2B", "LAST", &last));
        // TAI 00:00:00.5 on 2022-01-01 is 37 s ahead of UTC.
        assert_eq!(epoch, t("2021-12-31T23:59:23.5Z"));
        assert!(q.angle_to(&expected) < 1e-12);
        assert!(parsed(v1("A2B", "FIRST", &first)).1.angle_to(&expected) < 1e-12);
        assert!(
            parsed(v1("B2A", "FIRST", &first))
                .1
                .angle_to(&expected.inverse())
                < 1e-12
        );
    }

    #[test]
    fn aem_errors_name_their_line() {
        let good = aem().to_kvn();
        let line_of = |needle: &str| good.lines().position(|l| l.starts_with(needle)).unwrap() + 1;
        let cases = [
            (
                good.replace("ATTITUDE_TYPE        = QUATERNION", "ATTITUDE_TYPE = SPIN"),
                line_of("ATTITUDE_TYPE"),
            ),
            (
                good.replace("TIME_SYSTEM          = UTC", "TIME_SYSTEM = TDB"),
                line_of("TIME_SYSTEM"),
            ),
            (
                good.replace("REF_FRAME_B          = SC_BODY_1\n", ""),
                line_of("META_STOP") - 1,
            ),
            (
                good.replacen("2022-01-02T03:46:10.5 ", "2022-01-02T03:46:10.5 x", 1),
                line_of("2022-01-02T03:46:10.5 "),
            ),
            (
                good.replacen("2022-01-02T03:46:10.5 ", "2022-01-02T03:46:99.5 ", 1),
                line_of("2022-01-02T03:46:10.5 "),
            ),
            (good.replace("DATA_STOP", ""), line_of("META_STOP")),
        ];
        for (text, line) in cases {
            let e = Aem::parse(&text).unwrap_err();
            assert_eq!(e.line(), line, "{e}");
        }
        assert!(matches!(
            Aem::parse("CCSDS_OEM_VERS = 2.0\n"),
            Err(CcsdsError::Syntax { line: 1, .. })
        ));
        let bad_norm = good.replacen(" 0.", " 9.", 1);
        assert!(
            Aem::parse(&bad_norm)
                .unwrap_err()
                .to_string()
                .contains("norm")
        );
    }

    fn oem() -> Oem {
        let states = (0..4)
            .map(|k| OrbitSample {
                t: t("2022-01-02T00:00:00Z").plus_seconds(10.0 * k as f64),
                position_m: Vector3::new(7_078_137.123456, -1234.5 * k as f64, 250.0),
                velocity_mps: Vector3::new(-0.5, 7_504.25 + k as f64, 1.0e-3),
            })
            .collect();
        Oem {
            header: header(),
            segments: vec![OemSegment {
                object_name: "GF-5B".into(),
                object_id: "UNKNOWN".into(),
                frame: OrbitFrame::J2000,
                comments: vec![],
                states,
            }],
        }
    }

    #[test]
    fn oem_round_trips_in_km() {
        let original = oem();
        let text = original.to_kvn();
        assert!(text.contains("REF_FRAME            = EME2000"));
        assert!(text.contains("2022-01-02T00:00:10 7078.137123456 -1.234500000 0.250000000 -0.000500000000 7.505250000000 0.000001000000"), "{text}");
        let back = Oem::parse(&text).unwrap();
        assert_eq!(back.segments[0].frame, OrbitFrame::J2000);
        for (a, b) in back.states().zip(original.states()) {
            assert_eq!(a.t, b.t);
            assert!((a.position_m - b.position_m).norm() < 1e-6);
            assert!((a.velocity_mps - b.velocity_mps).norm() < 1e-9);
        }
    }

    #[test]
    fn oem_reads_segments_covariances_accelerations_and_earth_fixed_frames() {
        let text = "CCSDS_OEM_VERS = 2.0\nCREATION_DATE = 1996-11-04T17:22:31\nORIGINATOR = NASA/JPL\n\n\
            META_START\nOBJECT_NAME = A\nOBJECT_ID = 1996-062A\nCENTER_NAME = EARTH\nREF_FRAME = ITRF-97\n\
            TIME_SYSTEM = UTC\nSTART_TIME = 2022-01-01T00:00:00\nSTOP_TIME = 2022-01-01T00:01:00\nMETA_STOP\n\
            2022-01-01T00:00:00 7000 0 0 0 7.5 0 0.001 0 0\n\n\
            COVARIANCE_START\nEPOCH = 2022-01-01T00:00:00\nCOV_REF_FRAME = RTN\n3.3e-04\n4.6e-04 6.7e-04\nCOVARIANCE_STOP\n\
            META_START\nCOMMENT second\nOBJECT_NAME = A\nOBJECT_ID = 1996-062A\nCENTER_NAME = EARTH\n\
            REF_FRAME = GCRF\nTIME_SYSTEM = TAI\nSTART_TIME = 2022-01-01T00:00:37\nSTOP_TIME = 2022-01-01T00:00:37\n\
            META_STOP\n2022-01-01T00:00:37.000 7000.5 0 0 0 7.5 0\n";
        let oem = Oem::parse(text).unwrap();
        assert_eq!(oem.segments.len(), 2);
        assert_eq!(oem.segments[0].frame, OrbitFrame::Wgs84);
        assert_eq!(oem.segments[1].frame, OrbitFrame::J2000);
        assert_eq!(oem.segments[1].comments, ["second"]);
        let s = &oem.segments[0].states[0];
        assert_eq!(s.position_m, Vector3::new(7.0e6, 0.0, 0.0));
        assert_eq!(s.velocity_mps, Vector3::new(0.0, 7.5e3, 0.0));
        // TAI 00:00:37 is UTC midnight in 2022.
        assert_eq!(oem.segments[1].states[0].t, t("2022-01-01T00:00:00Z"));
    }

    #[test]
    fn oem_errors_name_their_line() {
        let good = oem().to_kvn();
        let line_of = |needle: &str| good.lines().position(|l| l.starts_with(needle)).unwrap() + 1;
        let cases = [
            (
                good.replace("REF_FRAME            = EME2000", "REF_FRAME = TEME"),
                line_of("REF_FRAME"),
            ),
            (
                good.replace("CENTER_NAME          = EARTH", "CENTER_NAME = MARS"),
                line_of("CENTER_NAME"),
            ),
            (
                good.replace("TIME_SYSTEM          = UTC", "TIME_SYSTEM = GPS"),
                line_of("TIME_SYSTEM"),
            ),
            (
                good.replace("OBJECT_ID            = UNKNOWN\n", ""),
                line_of("META_STOP") - 1,
            ),
            (
                good.replacen(" 7078.137123456 ", " nan ", 1),
                line_of("2022-01-02T00:00:00 "),
            ),
            (
                good.replacen(" 7078.137123456 ", " ", 1),
                line_of("2022-01-02T00:00:00 "),
            ),
        ];
        for (text, line) in cases {
            let e = Oem::parse(&text).unwrap_err();
            assert_eq!(e.line(), line, "{e}");
        }
        let e = Oem::parse(&good.replace("TIME_SYSTEM          = UTC", "TIME_SYSTEM = GPS"))
            .unwrap_err();
        assert!(
            matches!(
                e,
                CcsdsError::Unsupported {
                    keyword: "TIME_SYSTEM",
                    ..
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn epochs_in_both_calendar_forms_and_leap_seconds() {
        let utc = TimeSystem::Utc;
        assert_eq!(
            parse_epoch("2016-366T23:59:60.5", utc).unwrap(),
            t("2016-12-31T23:59:60.5Z")
        );
        assert_eq!(
            parse_epoch("2022-01-02T03:46:10.2340000001Z", utc).unwrap(),
            t("2022-01-02T03:46:10.234Z")
        );
        assert_eq!(
            format_epoch(t("2022-01-02T03:46:10.234Z")),
            "2022-01-02T03:46:10.234"
        );
        for bad in [
            "2022-02-30T00:00:00",
            "2022-366T00:00:00",
            "2022-01-01 00:00:00",
            "2022-01-01T00:00:00.",
            "2022-01-01T23:59:60",
        ] {
            assert!(parse_epoch(bad, utc).is_err(), "{bad}");
        }
        assert!(parse_epoch("2016-12-31T23:59:60", TimeSystem::Tai).is_err());
    }
}
