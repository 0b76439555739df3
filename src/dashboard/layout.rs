//! What every dashboard page shares: the page frame and navigation, tables, the cells
//! several pages show, and small formatters. Markup is built with `maud`, which escapes
//! every interpolated value; only our own constants (style sheet, scripts) and our own
//! SVG are inserted raw, as `PreEscaped`.

use std::fmt::Write as _;

use maud::{DOCTYPE, Markup, PreEscaped, Render, html};

use crate::domain::Instant;
use crate::domain::lifecycle::{Check, VersionStatus};
use crate::domain::model::{PerAngle, ResidualStats};
use crate::storage::{JobStatus, ModelId};

/// The pages in the navigation bar.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Nav {
    Overview,
    Evolution,
    Accuracy,
    Absolute,
}

impl Nav {
    const ALL: [Nav; 4] = [Nav::Overview, Nav::Evolution, Nav::Accuracy, Nav::Absolute];

    fn href(self) -> &'static str {
        match self {
            Nav::Overview => "/",
            Nav::Evolution => "/evolution",
            Nav::Accuracy => "/accuracy",
            Nav::Absolute => "/absolute",
        }
    }

    fn label(self) -> &'static str {
        match self {
            Nav::Overview => "Overview",
            Nav::Evolution => "Evolution",
            Nav::Accuracy => "Accuracy",
            Nav::Absolute => "Absolute",
        }
    }
}

const CSS: &str = "\
*{box-sizing:border-box}\
body{margin:0;font:14px/1.45 system-ui,sans-serif;color:#222;background:#fafafa}\
header{background:#1d3557;color:#fff;padding:10px 24px;display:flex;gap:24px;align-items:center}\
header nav{display:flex;gap:20px}header a{color:#dfe7f2;text-decoration:none}header a.active,header a:hover{color:#fff;text-decoration:underline}\
header .brand{font-weight:bold;font-size:16px;color:#fff}\
main{padding:16px 24px;max-width:1240px}\
h1{font-size:20px;margin:8px 0 12px}h2{font-size:16px;margin:20px 0 8px}\
table{border-collapse:collapse;background:#fff;margin:4px 0 12px}\
th,td{border:1px solid #ddd;padding:4px 8px;text-align:left;vertical-align:top}\
th{background:#eef1f5}td.num{text-align:right;font-variant-numeric:tabular-nums}\
.note{color:#555;background:#fff8e1;border:1px solid #f0dca0;padding:8px 12px;display:inline-block}\
.error{color:#8a1c1c;background:#fdecec;border:1px solid #f0b4b4;padding:8px 12px}\
.status-succeeded{color:#17692f}.status-failed{color:#a11}.status-running{color:#a36b00}.status-queued{color:#555}\
.version-active{color:#17692f}.version-rejected,.check-failed{color:#a11;font-weight:600}.version-retired{color:#777}.version-candidate{color:#a36b00}\
svg.chart{display:block;background:#fff;border:1px solid #e2e2e2;margin:8px 0;max-width:100%;height:auto}\
form.inline{display:inline}\
footer{color:#777;padding:16px 24px;font-size:12px}";

/// Records any script or resource error in the DOM (`data-errors`), for a headless
/// browser's `--dump-dom`.
const ERROR_LISTENER: &str = "window.addEventListener('error',function(e){var d=document.documentElement;\
d.setAttribute('data-errors',(d.getAttribute('data-errors')||'')+'['+(e.message||(e.target&&(e.target.src||e.target.href))||'error')+']');},true);";

/// Records, once the page is parsed, how many SVG charts it holds (`data-charts`).
const CHARTS_COUNTER: &str = "document.documentElement.setAttribute('data-charts',String(document.querySelectorAll('svg.chart').length));\
document.documentElement.setAttribute('data-ready','1');";

/// A whole HTML5 page: head, navigation (with `active` highlighted), `body`, and the tiny
/// scripts that let a headless browser's `--dump-dom` be checked.
pub fn page(title: &str, active: Option<Nav>, body: Markup) -> Markup {
    html! {
        (DOCTYPE) "\n"
        html lang="en" {
            head {
                meta charset="utf-8";
                meta name="viewport" content="width=device-width, initial-scale=1";
                title { (title) " · alfe" }
                link rel="icon" href="data:,";
                style { (PreEscaped(CSS)) }
                script { (PreEscaped(ERROR_LISTENER)) }
            }
            body {
                header {
                    span.brand { "alfe" }
                    nav {
                        @for nav in Nav::ALL {
                            a href=(nav.href()) class=[(active == Some(nav)).then_some("active")] {
                                (nav.label())
                            }
                        }
                    }
                }
                main { (body) }
                footer { "alfe " (env!("CARGO_PKG_VERSION")) " · attitude low-frequency error removal" }
                script { (PreEscaped(CHARTS_COUNTER)) }
            }
        }
        "\n"
    }
}

/// A table column: its header and whether its cells are numbers (right-aligned).
#[derive(Debug, Clone, Copy)]
pub struct Column {
    title: &'static str,
    numeric: bool,
}

impl Column {
    pub const fn text(title: &'static str) -> Self {
        Self {
            title,
            numeric: false,
        }
    }

    pub const fn number(title: &'static str) -> Self {
        Self {
            title,
            numeric: true,
        }
    }
}

/// A table of `N` columns; every row has exactly `N` cells.
pub fn table<const N: usize>(
    columns: [Column; N],
    rows: impl IntoIterator<Item = [Markup; N]>,
) -> Markup {
    html! {
        table {
            thead { tr { @for column in &columns { th { (column.title) } } } }
            tbody {
                @for row in rows {
                    tr {
                        @for (column, cell) in columns.iter().zip(row) {
                            td class=[column.numeric.then_some("num")] { (cell) }
                        }
                    }
                }
            }
        }
    }
}

/// Text (or a number) as a table cell, escaped.
pub fn cell(value: impl Render) -> Markup {
    value.render()
}

/// A job's status, coloured by its class.
pub fn status_cell(status: JobStatus) -> Markup {
    html! { span class={ "status-" (status.as_str()) } { (status.as_str()) } }
}

/// A version's status, coloured by its class (`rejected` and `retired` stand out).
pub fn version_status_cell(status: VersionStatus) -> Markup {
    html! { span class={ "version-" (status.as_str()) } { (status.as_str()) } }
}

/// A version's quality gates, one row each.
pub fn checks_table(checks: &[Check]) -> Markup {
    html! {
        @if checks.is_empty() {
            p.note { "No quality gates ran for this version (stored before they existed, or outside a job)." }
        } @else {
            (table(
                [
                    Column::text("gate"),
                    Column::number("value"),
                    Column::number("limit"),
                    Column::text("unit"),
                    Column::text("passed"),
                    Column::text("reason"),
                ],
                checks.iter().map(|c| {
                    [
                        cell(c.name.as_str()),
                        cell(num(c.value, 3)),
                        cell(num(c.limit, 3)),
                        cell(c.unit.as_str()),
                        html! { span class={ "check-" (if c.passed { "passed" } else { "failed" }) } { (if c.passed { "yes" } else { "no" }) } },
                        cell(c.reason.as_str()),
                    ]
                }),
            ))
        }
    }
}

/// A link to a model version's page.
pub fn model_link(id: ModelId) -> Markup {
    // A model id is decimal digits: nothing to encode.
    let id = id.to_string();
    html! { a href={ "/models/" (id) } { (id) } }
}

/// Residual RMS yaw / roll / pitch.
pub fn rms_cell(stats: &PerAngle<ResidualStats>) -> Markup {
    cell(format!(
        "{} / {} / {}",
        num(stats.yaw.rms, 3),
        num(stats.roll.rms, 3),
        num(stats.pitch.rms, 3)
    ))
}

/// A time window, start – end.
pub fn window_cell(start: Instant, end: Instant) -> Markup {
    cell(format!("{} – {}", short_time(start), short_time(end)))
}

/// `s` percent-encoded for a URL path segment or query value.
pub fn url_encode(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for b in s.bytes() {
        if b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.' | b'~') {
            out.push(char::from(b));
        } else {
            let _ = write!(out, "%{b:02X}");
        }
    }
    out
}

/// `t` as `YYYY-MM-DD hh:mm:ss` UTC.
pub fn short_time(t: Instant) -> String {
    let (y, mo, d, h, mi, s, _) = t.to_utc();
    format!("{y:04}-{mo:02}-{d:02} {h:02}:{mi:02}:{s:02}")
}

/// `t` as `YYYY-MM-DD` UTC.
pub fn date(t: Instant) -> String {
    let (y, mo, d, ..) = t.to_utc();
    format!("{y:04}-{mo:02}-{d:02}")
}

/// A number with `decimals` decimals, or an en dash for a non-finite value.
pub fn num(v: f64, decimals: usize) -> String {
    if v.is_finite() {
        format!("{v:.decimals$}")
    } else {
        "–".to_owned()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolated_text_and_attributes_are_escaped() {
        let text = "<a href=\"x\">Tom & Jerry's</a>";
        let markup = html! { p title=(text) { (text) } }.into_string();
        let escaped = "&lt;a href=&quot;x&quot;&gt;Tom &amp; Jerry's&lt;/a&gt;";
        assert_eq!(markup, format!("<p title=\"{escaped}\">{escaped}</p>"));
        assert_eq!(cell("ss12 – ü").into_string(), "ss12 – ü");
    }

    #[test]
    fn url_encode_keeps_unreserved_only() {
        assert_eq!(url_encode("a b/c?d=1&é"), "a%20b%2Fc%3Fd%3D1%26%C3%A9");
        assert_eq!(url_encode("42"), "42");
    }

    #[test]
    fn a_page_is_html5_with_navigation_and_escaped_title() {
        let html = page("<model>", Some(Nav::Evolution), html! { p { "hi" } }).into_string();
        assert!(html.starts_with("<!DOCTYPE html>\n<html lang=\"en\">"));
        assert!(html.contains("<title>&lt;model&gt; · alfe</title>"));
        assert!(html.contains("<a href=\"/evolution\" class=\"active\">Evolution</a>"));
        assert!(html.contains("<main><p>hi</p></main>"));
        assert!(html.trim_end().ends_with("</html>"));
    }

    #[test]
    fn tables_and_numbers() {
        let t = table(
            [Column::text("a"), Column::number("b<")],
            [[cell("x"), cell("1.0")]],
        )
        .into_string();
        assert!(t.contains("<th>b&lt;</th>") && t.contains("<td class=\"num\">1.0</td>"));
        assert_eq!(num(f64::NAN, 2), "–");
        assert_eq!(num(1.23456, 2), "1.23");
        let t: Instant = "2022-01-01T12:34:56.75Z".parse().unwrap();
        assert_eq!(short_time(t), "2022-01-01 12:34:56");
        assert_eq!(date(t), "2022-01-01");
    }
}
