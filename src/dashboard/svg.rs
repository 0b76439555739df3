//! Server-side SVG charts: line/scatter charts, band timelines, heat maps and grouped bar
//! charts. Every function is pure (data in, markup out) and returns our own markup as
//! [`Markup`]. The geometry is numbers and constants written here; every caller string
//! (titles, labels, series names) enters only through [`text`], [`title`] or [`Escaped`],
//! which escape it with `maud`.
//!
//! Each chart is one `<svg class="chart" data-chart="KIND">` with a `<title>`, and each data
//! series one element carrying `data-series="NAME"`, so tests (and a browser's DOM) can find
//! them.

use std::fmt::{self, Write as _};

use maud::{Markup, PreEscaped, Render};

/// Categorical colours (Okabe–Ito, readable by colour-blind users).
pub const PALETTE: [&str; 8] = [
    "#0072b2", "#e69f00", "#009e73", "#cc79a7", "#d55e00", "#56b4e9", "#f0e442", "#000000",
];

const FONT: &str = "font-family=\"system-ui, sans-serif\" font-size=\"12\"";

/// Caller text in an attribute value (always double-quoted here), escaped.
struct Escaped<'a>(&'a str);

impl fmt::Display for Escaped<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0.render().into_string())
    }
}

/// A `<text>` element: our `attributes` (numbers and constants), then `content` escaped.
fn text(out: &mut String, attributes: fmt::Arguments<'_>, content: &str) {
    let _ = write!(out, "<text {attributes}>");
    content.render_to(out);
    out.push_str("</text>");
}

/// A `<title>` element (a tooltip, or the chart's accessible name), `content` escaped.
fn title(out: &mut String, content: &str) {
    out.push_str("<title>");
    content.render_to(out);
    out.push_str("</title>");
}

/// Margins of the plotting area inside a chart, pixels.
const LEFT: f64 = 64.0;
const RIGHT: f64 = 16.0;
const TOP: f64 = 32.0;
const BOTTOM: f64 = 44.0;

/// About `n` round tick values covering `[lo, hi]` (steps of 1, 2 or 5 × 10ᵏ).
pub fn nice_ticks(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite()) || n == 0 {
        return Vec::new();
    }
    let (lo, hi) = if lo <= hi { (lo, hi) } else { (hi, lo) };
    if hi - lo < f64::EPSILON * lo.abs().max(1.0) {
        return vec![lo];
    }
    let raw = (hi - lo) / n as f64;
    let magnitude = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * magnitude)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * magnitude);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last)
        .map(|k| {
            let v = k as f64 * step;
            if v.abs() < step * 1e-9 { 0.0 } else { v }
        })
        .collect()
}

/// A tick label: as few decimals as the tick spacing needs.
pub fn tick_label(value: f64, step: f64) -> String {
    let decimals = if step >= 1.0 || step <= 0.0 || !step.is_finite() {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    format!("{value:.decimals$}")
}

/// A value range padded by 5 % (or ±1 when degenerate); `None` without finite values.
fn padded_range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo > hi {
        return None;
    }
    if hi - lo < 1e-12 {
        return Some((lo - 1.0, hi + 1.0));
    }
    let pad = 0.05 * (hi - lo);
    Some((lo - pad, hi + pad))
}

/// A linear map from data to pixels.
#[derive(Debug, Clone, Copy)]
struct Scale {
    d0: f64,
    d1: f64,
    p0: f64,
    p1: f64,
}

impl Scale {
    fn at(&self, v: f64) -> f64 {
        self.p0 + (v - self.d0) / (self.d1 - self.d0) * (self.p1 - self.p0)
    }
}

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeriesStyle {
    /// A polyline, broken at non-finite values.
    Line,
    /// A dashed polyline.
    Dashed,
    /// Unconnected dots (a scatter), drawn as one path of zero-length round-capped strokes.
    Points,
    /// A polyline with a dot at each point (few points, e.g. one per day).
    LineMarkers,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub style: SeriesStyle,
    /// A colour; the palette's next one when `None`.
    pub color: Option<&'static str>,
}

impl Series {
    pub fn new(name: impl Into<String>, points: Vec<(f64, f64)>, style: SeriesStyle) -> Self {
        Self {
            name: name.into(),
            points,
            style,
            color: None,
        }
    }

    pub fn color(mut self, color: &'static str) -> Self {
        self.color = Some(color);
        self
    }
}

/// An x-y chart of one or more series, with axes, ticks, grid and a legend.
#[derive(Debug, Clone, PartialEq)]
pub struct LineChart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// Fixed x range (e.g. `(0, 360)` for u); from the data when `None`.
    pub x_range: Option<(f64, f64)>,
    /// Fixed x ticks with labels (e.g. dates); nice numbers when `None`.
    pub x_ticks: Option<Vec<(f64, String)>>,
    pub width: f64,
    pub height: f64,
}

impl LineChart {
    pub fn new(
        title: impl Into<String>,
        x_label: impl Into<String>,
        y_label: impl Into<String>,
    ) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            series: Vec::new(),
            x_range: None,
            x_ticks: None,
            width: 1100.0,
            height: 320.0,
        }
    }
}

fn open_svg(out: &mut String, kind: &'static str, width: f64, height: f64, chart_title: &str) {
    let _ = write!(
        out,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" class=\"chart\" data-chart=\"{kind}\" \
         viewBox=\"0 0 {width:.0} {height:.0}\" width=\"{width:.0}\" height=\"{height:.0}\" \
         role=\"img\" {FONT}>"
    );
    title(out, chart_title);
    text(
        out,
        format_args!("x=\"{LEFT:.0}\" y=\"18\" font-weight=\"bold\" font-size=\"14\""),
        chart_title,
    );
}

fn empty_note(out: &mut String, width: f64, height: f64, note: &str) {
    text(
        out,
        format_args!(
            "x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\" fill=\"#666\"",
            width / 2.0,
            height / 2.0
        ),
        note,
    );
}

/// Horizontal legend entries `(name, colour)` from x = `LEFT`, at `y`.
fn legend(out: &mut String, y: f64, entries: &[(String, &str)]) {
    let mut x = LEFT;
    for (name, color) in entries {
        let _ = write!(
            out,
            "<g class=\"legend\"><rect x=\"{x:.1}\" y=\"{:.1}\" width=\"12\" height=\"12\" fill=\"{color}\"/>",
            y - 10.0
        );
        text(
            out,
            format_args!("x=\"{:.1}\" y=\"{y:.1}\"", x + 16.0),
            name,
        );
        out.push_str("</g>");
        x += 28.0 + 7.0 * name.chars().count() as f64;
    }
}

/// A line (or scatter) chart as an SVG element.
pub fn line_chart(chart: &LineChart) -> Markup {
    let (w, h) = (chart.width, chart.height);
    let mut out = String::new();
    open_svg(&mut out, "line", w, h, &chart.title);
    let all = || chart.series.iter().flat_map(|s| s.points.iter());
    let x_range = chart.x_range.or_else(|| padded_range(all().map(|p| p.0)));
    let y_range = padded_range(all().map(|p| p.1));
    let (Some((x0, x1)), Some((y0, y1))) = (x_range, y_range) else {
        empty_note(&mut out, w, h, "no data");
        out.push_str("</svg>");
        return PreEscaped(out);
    };
    let xs = Scale {
        d0: x0,
        d1: x1,
        p0: LEFT,
        p1: w - RIGHT,
    };
    let ys = Scale {
        d0: y0,
        d1: y1,
        p0: h - BOTTOM,
        p1: TOP,
    };
    // Grid, ticks and labels.
    out.push_str("<g class=\"axes\" stroke=\"#ddd\">");
    let y_ticks = nice_ticks(y0, y1, 6);
    let y_step = if y_ticks.len() > 1 {
        y_ticks[1] - y_ticks[0]
    } else {
        1.0
    };
    for &v in &y_ticks {
        let y = ys.at(v);
        let _ = write!(
            out,
            "<line x1=\"{LEFT:.1}\" x2=\"{:.1}\" y1=\"{y:.1}\" y2=\"{y:.1}\"/>",
            w - RIGHT
        );
    }
    let x_ticks: Vec<(f64, String)> = chart.x_ticks.clone().unwrap_or_else(|| {
        let ticks = nice_ticks(x0, x1, 8);
        let step = if ticks.len() > 1 {
            ticks[1] - ticks[0]
        } else {
            1.0
        };
        ticks
            .into_iter()
            .map(|v| (v, tick_label(v, step)))
            .collect()
    });
    for (v, _) in &x_ticks {
        let x = xs.at(*v);
        let _ = write!(
            out,
            "<line x1=\"{x:.1}\" x2=\"{x:.1}\" y1=\"{TOP:.1}\" y2=\"{:.1}\"/>",
            h - BOTTOM
        );
    }
    let _ = write!(
        out,
        "<rect x=\"{LEFT:.1}\" y=\"{TOP:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"none\" stroke=\"#888\"/></g>",
        w - RIGHT - LEFT,
        h - BOTTOM - TOP
    );
    out.push_str("<g class=\"ticks\" fill=\"#333\">");
    for &v in &y_ticks {
        text(
            &mut out,
            format_args!(
                "x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\"",
                LEFT - 6.0,
                ys.at(v) + 4.0
            ),
            &tick_label(v, y_step),
        );
    }
    for (v, label) in &x_ticks {
        text(
            &mut out,
            format_args!(
                "x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\"",
                xs.at(*v),
                h - BOTTOM + 16.0
            ),
            label,
        );
    }
    text(
        &mut out,
        format_args!(
            "x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\"",
            (LEFT + w - RIGHT) / 2.0,
            h - 8.0
        ),
        &chart.x_label,
    );
    text(
        &mut out,
        format_args!(
            "transform=\"translate(14 {:.1}) rotate(-90)\" text-anchor=\"middle\"",
            (TOP + h - BOTTOM) / 2.0
        ),
        &chart.y_label,
    );
    out.push_str("</g>");
    // Series, clipped to the plotting area.
    let clip = format!("clip{:x}", fingerprint(&chart.title));
    let _ = write!(
        out,
        "<clipPath id=\"{clip}\"><rect x=\"{LEFT:.1}\" y=\"{TOP:.1}\" width=\"{:.1}\" height=\"{:.1}\"/></clipPath>\
         <g clip-path=\"url(#{clip})\">",
        w - RIGHT - LEFT,
        h - BOTTOM - TOP
    );
    let mut entries = Vec::new();
    for (i, series) in chart.series.iter().enumerate() {
        let color = series.color.unwrap_or(PALETTE[i % PALETTE.len()]);
        entries.push((series.name.clone(), color, Some(series.style)));
        let mut d = String::new();
        let mut pen_down = false;
        for &(x, y) in &series.points {
            if !(x.is_finite() && y.is_finite()) {
                pen_down = false;
                continue;
            }
            let (px, py) = (xs.at(x), ys.at(y));
            match series.style {
                SeriesStyle::Points => {
                    let _ = write!(d, "M{px:.1} {py:.1}h0");
                }
                _ => {
                    let _ = write!(d, "{}{px:.1} {py:.1}", if pen_down { 'L' } else { 'M' });
                    pen_down = true;
                }
            }
        }
        let name = Escaped(&series.name);
        let attributes = match series.style {
            SeriesStyle::Line => "stroke-width=\"1.6\" fill=\"none\"",
            SeriesStyle::Dashed => "stroke-width=\"1.6\" fill=\"none\" stroke-dasharray=\"6 4\"",
            SeriesStyle::Points => {
                "stroke-width=\"2.4\" stroke-linecap=\"round\" fill=\"none\" opacity=\"0.55\""
            }
            SeriesStyle::LineMarkers => "stroke-width=\"1.6\" fill=\"none\"",
        };
        let _ = write!(
            out,
            "<path class=\"series\" data-series=\"{name}\" stroke=\"{color}\" {attributes} d=\"{d}\"/>"
        );
        if series.style == SeriesStyle::LineMarkers {
            let _ = write!(out, "<g class=\"markers\" fill=\"{color}\">");
            for &(x, y) in series
                .points
                .iter()
                .filter(|p| p.0.is_finite() && p.1.is_finite())
            {
                let _ = write!(
                    out,
                    "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"3\"/>",
                    xs.at(x),
                    ys.at(y)
                );
            }
            out.push_str("</g>");
        }
    }
    out.push_str("</g>");
    legend_top(&mut out, w, &entries);
    out.push_str("</svg>");
    PreEscaped(out)
}

/// The legend in the title row, right-aligned: a colour swatch per entry, or for a line
/// chart's series a sample of its line (dashed, dotted or solid).
fn legend_top(out: &mut String, width: f64, entries: &[(String, &str, Option<SeriesStyle>)]) {
    let total: f64 = entries
        .iter()
        .map(|(n, ..)| 34.0 + 7.0 * n.chars().count() as f64)
        .sum();
    let mut x = (width - RIGHT - total).max(LEFT + 260.0);
    for (name, color, style) in entries {
        let mark = match style {
            None => {
                format!("<rect x=\"{x:.1}\" y=\"8\" width=\"12\" height=\"12\" fill=\"{color}\"/>")
            }
            Some(SeriesStyle::Points) => format!(
                "<path d=\"M{:.1} 14h0M{:.1} 14h0M{:.1} 14h0\" stroke=\"{color}\" \
                 stroke-width=\"3\" stroke-linecap=\"round\"/>",
                x + 2.0,
                x + 9.0,
                x + 16.0
            ),
            Some(SeriesStyle::Dashed) => format!(
                "<path d=\"M{x:.1} 14h18\" stroke=\"{color}\" stroke-width=\"2\" stroke-dasharray=\"5 3\"/>"
            ),
            Some(_) => {
                format!("<path d=\"M{x:.1} 14h18\" stroke=\"{color}\" stroke-width=\"2\"/>")
            }
        };
        let _ = write!(out, "<g class=\"legend\">{mark}");
        text(out, format_args!("x=\"{:.1}\" y=\"18\"", x + 22.0), name);
        out.push_str("</g>");
        x += 34.0 + 7.0 * name.chars().count() as f64;
    }
}

/// A short stable hash, for ids unique per chart on a page.
fn fingerprint(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// One row of a band chart: labelled segments `(x_start, x_end, category)`.
#[derive(Debug, Clone, PartialEq)]
pub struct BandRow {
    pub label: String,
    pub segments: Vec<(f64, f64, usize)>,
}

/// A timeline: rows of coloured bands over a shared x axis.
#[derive(Debug, Clone, PartialEq)]
pub struct BandChart {
    pub title: String,
    pub x_label: String,
    pub x_range: (f64, f64),
    pub x_ticks: Vec<(f64, String)>,
    pub rows: Vec<BandRow>,
    /// Category names and colours, indexed by the segments' category.
    pub categories: Vec<(String, &'static str)>,
    pub width: f64,
}

/// Merge consecutive equal categories of evenly spaced bins into segments.
pub fn runs(bins: &[Option<usize>], x0: f64, bin_width: f64) -> Vec<(f64, f64, usize)> {
    let mut segments: Vec<(f64, f64, usize)> = Vec::new();
    for (i, bin) in bins.iter().enumerate() {
        let Some(category) = *bin else { continue };
        let (start, end) = (x0 + i as f64 * bin_width, x0 + (i + 1) as f64 * bin_width);
        match segments.last_mut() {
            Some(last) if last.2 == category && (last.1 - start).abs() < 1e-9 => last.1 = end,
            _ => segments.push((start, end, category)),
        }
    }
    segments
}

/// A band (timeline) chart as an SVG element.
pub fn band_chart(chart: &BandChart) -> Markup {
    const ROW: f64 = 26.0;
    const LABEL: f64 = 110.0;
    let w = chart.width;
    let h = TOP + ROW * chart.rows.len() as f64 + 64.0;
    let mut out = String::new();
    open_svg(&mut out, "band", w, h, &chart.title);
    let (x0, x1) = chart.x_range;
    if chart.rows.is_empty() || x1.partial_cmp(&x0) != Some(std::cmp::Ordering::Greater) {
        empty_note(&mut out, w, h, "no data");
        out.push_str("</svg>");
        return PreEscaped(out);
    }
    let xs = Scale {
        d0: x0,
        d1: x1,
        p0: LABEL,
        p1: w - RIGHT,
    };
    for (r, row) in chart.rows.iter().enumerate() {
        let y = TOP + r as f64 * ROW;
        text(
            &mut out,
            format_args!(
                "x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\"",
                LABEL - 8.0,
                y + ROW / 2.0 + 4.0
            ),
            &row.label,
        );
        let _ = write!(
            out,
            "<rect x=\"{LABEL:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"#f4f4f4\"/>\
             <g class=\"band\" data-series=\"{}\">",
            y + 2.0,
            w - RIGHT - LABEL,
            ROW - 4.0,
            Escaped(&row.label)
        );
        for &(s, e, category) in &row.segments {
            let (px0, px1) = (xs.at(s.max(x0)), xs.at(e.min(x1)));
            if px1 <= px0 {
                continue;
            }
            let (name, color) = chart
                .categories
                .get(category)
                .map(|(n, c)| (n.as_str(), *c))
                .unwrap_or(("?", "#999"));
            let _ = write!(
                out,
                "<rect x=\"{px0:.2}\" y=\"{:.1}\" width=\"{:.2}\" height=\"{:.1}\" fill=\"{color}\">",
                y + 2.0,
                px1 - px0,
                ROW - 4.0
            );
            title(&mut out, name);
            out.push_str("</rect>");
        }
        out.push_str("</g>");
    }
    let axis_y = TOP + ROW * chart.rows.len() as f64;
    let _ = write!(
        out,
        "<line x1=\"{LABEL:.1}\" x2=\"{:.1}\" y1=\"{axis_y:.1}\" y2=\"{axis_y:.1}\" stroke=\"#888\"/>",
        w - RIGHT
    );
    for (v, label) in &chart.x_ticks {
        let x = xs.at(*v);
        let _ = write!(
            out,
            "<line x1=\"{x:.1}\" x2=\"{x:.1}\" y1=\"{axis_y:.1}\" y2=\"{:.1}\" stroke=\"#888\"/>",
            axis_y + 5.0
        );
        text(
            &mut out,
            format_args!(
                "x=\"{x:.1}\" y=\"{:.1}\" text-anchor=\"middle\"",
                axis_y + 18.0
            ),
            label,
        );
    }
    text(
        &mut out,
        format_args!(
            "x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\"",
            (LABEL + w - RIGHT) / 2.0,
            axis_y + 34.0
        ),
        &chart.x_label,
    );
    let entries: Vec<(String, &str)> = chart
        .categories
        .iter()
        .map(|(n, c)| (n.clone(), *c))
        .collect();
    legend(&mut out, h - 6.0, &entries);
    out.push_str("</svg>");
    PreEscaped(out)
}

/// A heat map: rows × columns of values over evenly spaced x.
#[derive(Debug, Clone, PartialEq)]
pub struct HeatMap {
    pub title: String,
    pub x_label: String,
    /// `(first column's left edge, last column's right edge)`.
    pub x_range: (f64, f64),
    pub row_labels: Vec<String>,
    /// `values[row][column]`, all rows the same length.
    pub values: Vec<Vec<f64>>,
    pub unit: String,
    pub width: f64,
}

/// A diverging blue–white–red colour for `v` in `[-limit, limit]`.
pub fn diverging_color(v: f64, limit: f64) -> String {
    if !v.is_finite() || !limit.is_finite() || limit <= 0.0 {
        return "#cccccc".to_owned();
    }
    let t = (v / limit).clamp(-1.0, 1.0);
    // White at 0, #2166ac at −1, #b2182b at +1.
    let (r, g, b) = if t < 0.0 {
        (0x21, 0x66, 0xac)
    } else {
        (0xb2, 0x18, 0x2b)
    };
    let a = t.abs();
    let mix = |c: u8| (255.0 + (f64::from(c) - 255.0) * a).round() as u8;
    format!("#{:02x}{:02x}{:02x}", mix(r), mix(g), mix(b))
}

/// A heat map with a colour bar, symmetric about zero.
pub fn heat_map(map: &HeatMap) -> Markup {
    const LABEL: f64 = 170.0;
    const BAR: f64 = 80.0;
    let rows = map.values.len();
    let row_h = if rows > 40 { 8.0 } else { 20.0 };
    let w = map.width;
    let h = TOP + row_h * rows.max(1) as f64 + 56.0;
    let mut out = String::new();
    open_svg(&mut out, "heatmap", w, h, &map.title);
    let columns = map.values.first().map_or(0, Vec::len);
    let limit = map
        .values
        .iter()
        .flatten()
        .filter(|v| v.is_finite())
        .fold(0.0f64, |m, v| m.max(v.abs()));
    if rows == 0 || columns == 0 {
        empty_note(&mut out, w, h, "no data");
        out.push_str("</svg>");
        return PreEscaped(out);
    }
    let (x0, x1) = map.x_range;
    let xs = Scale {
        d0: x0,
        d1: x1,
        p0: LABEL,
        p1: w - RIGHT - BAR,
    };
    let cell_w = (xs.p1 - xs.p0) / columns as f64;
    out.push_str("<g class=\"cells\" data-series=\"cells\" shape-rendering=\"crispEdges\">");
    for (r, row) in map.values.iter().enumerate() {
        let y = TOP + r as f64 * row_h;
        for (c, &v) in row.iter().enumerate() {
            let _ = write!(
                out,
                "<rect x=\"{:.2}\" y=\"{y:.1}\" width=\"{:.2}\" height=\"{row_h:.1}\" fill=\"{}\"/>",
                xs.p0 + c as f64 * cell_w,
                cell_w + 0.05,
                diverging_color(v, limit)
            );
        }
    }
    out.push_str("</g>");
    let label_every = (rows / 30).max(1);
    for (r, label) in map.row_labels.iter().enumerate().step_by(label_every) {
        text(
            &mut out,
            format_args!(
                "x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\" font-size=\"11\"",
                LABEL - 6.0,
                TOP + (r as f64 + 0.5) * row_h + 4.0
            ),
            label,
        );
    }
    let axis_y = TOP + rows as f64 * row_h;
    let ticks = nice_ticks(x0, x1, 8);
    let step = if ticks.len() > 1 {
        ticks[1] - ticks[0]
    } else {
        1.0
    };
    for v in ticks {
        let x = xs.at(v);
        let _ = write!(
            out,
            "<line x1=\"{x:.1}\" x2=\"{x:.1}\" y1=\"{axis_y:.1}\" y2=\"{:.1}\" stroke=\"#888\"/>",
            axis_y + 5.0
        );
        text(
            &mut out,
            format_args!(
                "x=\"{x:.1}\" y=\"{:.1}\" text-anchor=\"middle\"",
                axis_y + 18.0
            ),
            &tick_label(v, step),
        );
    }
    text(
        &mut out,
        format_args!(
            "x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\"",
            (xs.p0 + xs.p1) / 2.0,
            axis_y + 36.0
        ),
        &map.x_label,
    );
    // Colour bar: top +limit, bottom −limit.
    let (bar_x, bar_top, bar_h) = (w - RIGHT - BAR + 16.0, TOP, (axis_y - TOP).max(60.0));
    let steps = 32;
    out.push_str("<g class=\"colour-scale\">");
    for k in 0..steps {
        let v = limit * (1.0 - 2.0 * (k as f64 + 0.5) / steps as f64);
        let _ = write!(
            out,
            "<rect x=\"{bar_x:.1}\" y=\"{:.2}\" width=\"14\" height=\"{:.2}\" fill=\"{}\"/>",
            bar_top + k as f64 * bar_h / steps as f64,
            bar_h / steps as f64 + 0.05,
            diverging_color(v, limit)
        );
    }
    let bar_scale = Scale {
        d0: -limit.max(1e-12),
        d1: limit.max(1e-12),
        p0: bar_top + bar_h,
        p1: bar_top,
    };
    let ticks = nice_ticks(-limit, limit, 4);
    let step = if ticks.len() > 1 {
        ticks[1] - ticks[0]
    } else {
        1.0
    };
    for v in ticks {
        text(
            &mut out,
            format_args!(
                "x=\"{:.1}\" y=\"{:.1}\" font-size=\"11\"",
                bar_x + 18.0,
                bar_scale.at(v) + 4.0
            ),
            &tick_label(v, step),
        );
    }
    text(
        &mut out,
        format_args!(
            "x=\"{bar_x:.1}\" y=\"{:.1}\" font-size=\"11\"",
            bar_top + bar_h + 16.0
        ),
        &map.unit,
    );
    out.push_str("</g></svg>");
    PreEscaped(out)
}

/// Grouped bars: one group per label, one bar per series in each.
#[derive(Debug, Clone, PartialEq)]
pub struct BarChart {
    pub title: String,
    pub y_label: String,
    pub groups: Vec<String>,
    /// `(name, one value per group)`.
    pub series: Vec<(String, Vec<f64>)>,
    pub width: f64,
    pub height: f64,
}

/// A grouped bar chart from zero upwards (negative values are drawn below zero).
pub fn bar_chart(chart: &BarChart) -> Markup {
    let (w, h) = (chart.width, chart.height);
    let mut out = String::new();
    open_svg(&mut out, "bar", w, h, &chart.title);
    let values = chart.series.iter().flat_map(|(_, v)| v.iter().copied());
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((0.0f64, 0.0f64), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if chart.groups.is_empty() || chart.series.is_empty() {
        empty_note(&mut out, w, h, "no data");
        out.push_str("</svg>");
        return PreEscaped(out);
    }
    let hi = if hi - lo < 1e-12 {
        lo + 1.0
    } else {
        hi + 0.08 * (hi - lo)
    };
    let ys = Scale {
        d0: lo,
        d1: hi,
        p0: h - BOTTOM,
        p1: TOP,
    };
    let ticks = nice_ticks(lo, hi, 6);
    let step = if ticks.len() > 1 {
        ticks[1] - ticks[0]
    } else {
        1.0
    };
    for v in &ticks {
        let y = ys.at(*v);
        let _ = write!(
            out,
            "<line x1=\"{LEFT:.1}\" x2=\"{:.1}\" y1=\"{y:.1}\" y2=\"{y:.1}\" stroke=\"#ddd\"/>",
            w - RIGHT
        );
        text(
            &mut out,
            format_args!(
                "x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\"",
                LEFT - 6.0,
                y + 4.0
            ),
            &tick_label(*v, step),
        );
    }
    text(
        &mut out,
        format_args!(
            "transform=\"translate(14 {:.1}) rotate(-90)\" text-anchor=\"middle\"",
            (TOP + h - BOTTOM) / 2.0
        ),
        &chart.y_label,
    );
    let group_w = (w - RIGHT - LEFT) / chart.groups.len() as f64;
    let bar_w = 0.8 * group_w / chart.series.len() as f64;
    let mut entries = Vec::new();
    for (s, (name, values)) in chart.series.iter().enumerate() {
        let color = PALETTE[s % PALETTE.len()];
        entries.push((name.clone(), color, None));
        let _ = write!(
            out,
            "<g class=\"series\" data-series=\"{}\" fill=\"{color}\">",
            Escaped(name)
        );
        for (g, &v) in values.iter().enumerate().take(chart.groups.len()) {
            if !v.is_finite() {
                continue;
            }
            let x = LEFT + g as f64 * group_w + 0.1 * group_w + s as f64 * bar_w;
            let (y_a, y_b) = (ys.at(v), ys.at(0.0));
            let _ = write!(
                out,
                "<rect x=\"{x:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{:.1}\">",
                y_a.min(y_b),
                bar_w - 1.0,
                (y_a - y_b).abs()
            );
            title(&mut out, &format!("{name}: {v:.3}"));
            out.push_str("</rect>");
        }
        out.push_str("</g>");
    }
    for (g, label) in chart.groups.iter().enumerate() {
        text(
            &mut out,
            format_args!(
                "x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\"",
                LEFT + (g as f64 + 0.5) * group_w,
                h - BOTTOM + 16.0
            ),
            label,
        );
    }
    let _ = write!(
        out,
        "<line x1=\"{LEFT:.1}\" x2=\"{:.1}\" y1=\"{:.1}\" y2=\"{:.1}\" stroke=\"#888\"/>",
        w - RIGHT,
        ys.at(0.0),
        ys.at(0.0)
    );
    legend_top(&mut out, w, &entries);
    out.push_str("</svg>");
    PreEscaped(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_ticks_are_round_and_cover_the_range() {
        assert_eq!(
            nice_ticks(0.0, 360.0, 8),
            vec![0.0, 50.0, 100.0, 150.0, 200.0, 250.0, 300.0, 350.0]
        );
        assert_eq!(nice_ticks(-1.0, 1.0, 4), vec![-1.0, -0.5, 0.0, 0.5, 1.0]);
        let t = nice_ticks(0.013, 0.087, 5);
        assert!(
            t.len() >= 3 && t.iter().all(|v| (0.013..=0.087).contains(v)),
            "{t:?}"
        );
        assert_eq!(nice_ticks(2.0, 2.0, 5), vec![2.0]);
        assert!(nice_ticks(f64::NAN, 1.0, 5).is_empty());
        assert_eq!(nice_ticks(10.0, 0.0, 2), vec![0.0, 5.0, 10.0]);
    }

    #[test]
    fn tick_labels_use_the_decimals_the_step_needs() {
        assert_eq!(tick_label(50.0, 50.0), "50");
        assert_eq!(tick_label(0.5, 0.5), "0.5");
        assert_eq!(tick_label(0.02, 0.01), "0.02");
    }

    #[test]
    fn a_line_chart_has_axes_legend_and_one_path_per_series() {
        let mut chart = LineChart::new("LFE <yaw>", "u (deg)", "arcsec");
        chart.x_range = Some((0.0, 360.0));
        chart.series.push(Series::new(
            "data & more",
            vec![(0.0, 1.0), (90.0, -1.0), (f64::NAN, 0.0), (180.0, 2.0)],
            SeriesStyle::Line,
        ));
        chart
            .series
            .push(Series::new("dots", vec![(10.0, 0.5)], SeriesStyle::Points));
        let svg = line_chart(&chart).into_string();
        assert!(svg.starts_with("<svg xmlns=\"http://www.w3.org/2000/svg\""));
        assert!(svg.ends_with("</svg>"));
        assert!(svg.contains("<title>LFE &lt;yaw&gt;</title>"));
        assert!(svg.contains("data-series=\"data &amp; more\""));
        // The NaN breaks the line: two sub-paths.
        let d = svg.split("data-series=\"data &amp; more\"").nth(1).unwrap();
        let d = &d[d.find(" d=\"").unwrap() + 4..];
        let d = &d[..d.find('"').unwrap()];
        assert_eq!(d.matches('M').count(), 2, "{d}");
        assert_eq!(d.matches('L').count(), 1, "{d}");
        assert!(svg.contains("h0"), "points are zero-length strokes");
        assert!(svg.contains(">350<"), "x ticks");
        assert_eq!(svg.matches("<svg").count(), 1);
    }

    #[test]
    fn an_empty_chart_says_so() {
        let svg = line_chart(&LineChart::new("t", "x", "y")).into_string();
        assert!(svg.contains("no data") && svg.ends_with("</svg>"));
        let svg = heat_map(&HeatMap {
            title: "h".into(),
            x_label: "u".into(),
            x_range: (0.0, 360.0),
            row_labels: vec![],
            values: vec![],
            unit: "arcsec".into(),
            width: 800.0,
        })
        .into_string();
        assert!(svg.contains("no data"));
        let svg = bar_chart(&BarChart {
            title: "b".into(),
            y_label: "px".into(),
            groups: vec![],
            series: vec![],
            width: 600.0,
            height: 300.0,
        })
        .into_string();
        assert!(svg.contains("no data"));
    }

    #[test]
    fn runs_merge_equal_neighbours_and_skip_gaps() {
        let bins = [Some(0), Some(0), Some(1), None, Some(1), Some(1)];
        assert_eq!(
            runs(&bins, 0.0, 60.0),
            vec![(0.0, 120.0, 0), (120.0, 180.0, 1), (240.0, 360.0, 1)]
        );
        assert!(runs(&[], 0.0, 1.0).is_empty());
    }

    #[test]
    fn band_chart_draws_one_rect_per_segment() {
        let chart = BandChart {
            title: "mode".into(),
            x_label: "UTC hour".into(),
            x_range: (0.0, 24.0),
            x_ticks: vec![(0.0, "0".into()), (12.0, "12".into())],
            rows: vec![BandRow {
                label: "mode".into(),
                segments: vec![(0.0, 6.0, 0), (6.0, 8.0, 1), (8.0, 24.0, 0)],
            }],
            categories: vec![("ss23".into(), "#009e73"), ("ss12".into(), "#e69f00")],
            width: 1000.0,
        };
        let svg = band_chart(&chart).into_string();
        assert_eq!(svg.matches("<title>ss23</title></rect>").count(), 2);
        assert_eq!(svg.matches("<title>ss12</title></rect>").count(), 1);
        assert!(svg.contains("data-chart=\"band\""));
    }

    #[test]
    fn caller_text_is_escaped_in_every_chart() {
        let hostile = "<b>&\"";
        let escaped = "&lt;b&gt;&amp;&quot;";
        let mut line = LineChart::new(hostile, hostile, hostile);
        line.x_ticks = Some(vec![(0.0, hostile.into())]);
        line.series
            .push(Series::new(hostile, vec![(0.0, 1.0)], SeriesStyle::Line));
        let band = BandChart {
            title: hostile.into(),
            x_label: hostile.into(),
            x_range: (0.0, 24.0),
            x_ticks: vec![(0.0, hostile.into())],
            rows: vec![BandRow {
                label: hostile.into(),
                segments: vec![(0.0, 6.0, 0)],
            }],
            categories: vec![(hostile.into(), "#009e73")],
            width: 1000.0,
        };
        let heat = HeatMap {
            title: hostile.into(),
            x_label: hostile.into(),
            x_range: (0.0, 360.0),
            row_labels: vec![hostile.into()],
            values: vec![vec![1.0]],
            unit: hostile.into(),
            width: 900.0,
        };
        let bar = BarChart {
            title: hostile.into(),
            y_label: hostile.into(),
            groups: vec![hostile.into()],
            series: vec![(hostile.into(), vec![1.0])],
            width: 600.0,
            height: 300.0,
        };
        for svg in [
            line_chart(&line),
            band_chart(&band),
            heat_map(&heat),
            bar_chart(&bar),
        ] {
            let svg = svg.into_string();
            assert!(!svg.contains("<b>") && !svg.contains("&\""), "{svg}");
            assert!(svg.contains(escaped), "{svg}");
        }
    }

    #[test]
    fn diverging_colours_are_white_at_zero_and_saturate() {
        assert_eq!(diverging_color(0.0, 1.0), "#ffffff");
        assert_eq!(diverging_color(-1.0, 1.0), "#2166ac");
        assert_eq!(diverging_color(5.0, 1.0), "#b2182b");
        assert_eq!(diverging_color(f64::NAN, 1.0), "#cccccc");
    }

    #[test]
    fn heat_map_has_a_cell_per_value_and_a_colour_scale() {
        let map = HeatMap {
            title: "yaw".into(),
            x_label: "u".into(),
            x_range: (0.0, 360.0),
            row_labels: vec!["v1".into(), "v2".into()],
            values: vec![vec![0.0, 1.0, -1.0], vec![0.5, 0.2, f64::NAN]],
            unit: "arcsec".into(),
            width: 900.0,
        };
        let svg = heat_map(&map).into_string();
        let cells = svg.split("class=\"cells\"").nth(1).unwrap();
        let cells = &cells[..cells.find("</g>").unwrap()];
        assert_eq!(cells.matches("<rect").count(), 6);
        assert!(svg.contains("class=\"colour-scale\""));
        assert!(svg.contains(">v2<"));
    }

    #[test]
    fn bar_chart_has_a_bar_per_value() {
        let svg = bar_chart(&BarChart {
            title: "accuracy".into(),
            y_label: "px".into(),
            groups: vec!["m_x".into(), "m_y".into()],
            series: vec![
                ("initial".into(), vec![2.0, 3.0]),
                ("compensated".into(), vec![0.5, f64::NAN]),
            ],
            width: 600.0,
            height: 300.0,
        })
        .into_string();
        assert_eq!(svg.matches("</title></rect>").count(), 3);
        assert!(svg.contains("data-series=\"compensated\""));
    }
}
