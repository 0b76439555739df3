//! `/accuracy`: the most recent `/v1/accuracy` results, initial vs compensated (the
//! paper's Tables 6–7 and Fig. 7).

use axum::extract::State;
use maud::{Markup, html};

use super::Pages;
use super::error::PageResult;
use super::layout::{Column, Nav, cell, num, page, short_time, table};
use super::svg::{self, BarChart};
use crate::app::AccuracyRecord;
use crate::domain::Pair;
use crate::domain::geolocation::AccuracyStats;

pub async fn accuracy(State(pages): State<Pages>) -> PageResult {
    let records = pages.app.accuracy_records();
    let body = html! {
        h1 { "Geolocation accuracy (Tables 6–7, Fig. 7)" }
        @if records.is_empty() {
            p.note #no-accuracy {
                "No accuracy results yet: POST check points to /v1/accuracy and they appear \
                 here (the most recent 50 are kept in memory)."
            }
        } @else {
            (results(&records))
        }
    };
    Ok(page("Accuracy", Some(Nav::Accuracy), body))
}

fn results(records: &[AccuracyRecord]) -> Markup {
    let latest: Vec<&AccuracyRecord> = Pair::ALL
        .iter()
        .filter_map(|&p| records.iter().find(|r| r.pair == p))
        .collect();
    let mut groups = Vec::new();
    let (mut initial, mut compensated) = (Vec::new(), Vec::new());
    for r in &latest {
        for (metric, i, c) in [
            ("m_x", r.initial.m_x, r.compensated.m_x),
            ("m_y", r.initial.m_y, r.compensated.m_y),
            ("m_xy", r.initial.m_xy, r.compensated.m_xy),
        ] {
            groups.push(format!("{} {metric}", r.pair));
            initial.push(i);
            compensated.push(c);
        }
    }
    let chart = BarChart {
        title: "RMS error of check points, initial vs compensated".into(),
        y_label: "pixels".into(),
        groups,
        series: vec![
            ("initial".into(), initial),
            ("compensated".into(), compensated),
        ],
        width: 1100.0,
        height: 340.0,
    };
    let rms = |s: &AccuracyStats| [s.m_x, s.m_y, s.m_xy].map(|v| cell(num(v, 3)));
    let offset = |s: &AccuracyStats| cell(format!("{} / {}", num(s.d_x, 3), num(s.d_y, 3)));
    html! {
        h2 { "Latest result per pair (pixels)" }
        (svg::bar_chart(&chart))
        (table(
            [
                Column::text("pair"),
                Column::number("points"),
                Column::number("initial m_x"),
                Column::number("initial m_y"),
                Column::number("initial m_xy"),
                Column::number("compensated m_x"),
                Column::number("compensated m_y"),
                Column::number("compensated m_xy"),
                Column::number("m_xy reduction (%)"),
            ],
            latest.iter().map(|r| {
                let reduction = if r.initial.m_xy > 0.0 {
                    100.0 * (1.0 - r.compensated.m_xy / r.initial.m_xy)
                } else {
                    f64::NAN
                };
                let [initial_x, initial_y, initial_xy] = rms(&r.initial);
                let [compensated_x, compensated_y, compensated_xy] = rms(&r.compensated);
                [
                    cell(r.pair.as_str()),
                    cell(r.initial.n),
                    initial_x,
                    initial_y,
                    initial_xy,
                    compensated_x,
                    compensated_y,
                    compensated_xy,
                    cell(num(reduction, 1)),
                ]
            }),
        ))
        h2 { "Recent results" }
        (table(
            [
                Column::text("computed (UTC)"),
                Column::text("pair"),
                Column::number("GSD (m)"),
                Column::number("points"),
                Column::number("initial d_x / d_y"),
                Column::number("m_x"),
                Column::number("m_y"),
                Column::number("m_xy"),
                Column::number("compensated d_x / d_y"),
                Column::number("m_x"),
                Column::number("m_y"),
                Column::number("m_xy"),
            ],
            records.iter().map(|r| {
                let [initial_x, initial_y, initial_xy] = rms(&r.initial);
                let [compensated_x, compensated_y, compensated_xy] = rms(&r.compensated);
                [
                    cell(short_time(r.at)),
                    cell(r.pair.as_str()),
                    cell(num(r.gsd_m, 2)),
                    cell(r.initial.n),
                    offset(&r.initial),
                    initial_x,
                    initial_y,
                    initial_xy,
                    offset(&r.compensated),
                    compensated_x,
                    compensated_y,
                    compensated_xy,
                ]
            }),
        ))
    }
}
