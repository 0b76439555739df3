//! `/absolute` and `/absolute/{id}`: the absolute corrections fitted from ground control
//! points, per version: `R_ABS(u)` over its covered arcs, every point's residual against u
//! (outliers apart) and each image's estimated offset.

use axum::extract::{Path, State};
use maud::{Markup, html};

use super::Pages;
use super::error::{PageError, PageResult};
use super::layout::{
    Column, Nav, cell, checks_table, num, page, short_time, table, version_status_cell, window_cell,
};
use super::model::u_ticks;
use super::svg::{self, LineChart, PALETTE, Series, SeriesStyle};
use crate::domain::absolute::Arc;
use crate::service::versions;
use crate::storage::{AbsoluteDetail, AbsoluteVersion};

/// Points of the correction curve per degree of u.
const CURVE_STEPS_PER_DEG: f64 = 2.0;

pub async fn absolute_index(State(pages): State<Pages>) -> PageResult {
    let listed = versions::absolute_versions(&pages.app).await?;
    let newest = match listed.first() {
        Some(v) => versions::absolute_version(&pages.app, v.id).await?,
        None => None,
    };
    Ok(page(
        "Absolute correction",
        Some(Nav::Absolute),
        body(&listed, newest.as_ref()),
    ))
}

pub async fn absolute_page(State(pages): State<Pages>, Path(id): Path<String>) -> PageResult {
    let found = match id.parse() {
        Ok(id) => versions::absolute_version(&pages.app, id).await?,
        Err(_) => None,
    };
    let Some(version) = found else {
        return Err(PageError::NotFound(format!("no absolute version {id:?}")));
    };
    let listed = versions::absolute_versions(&pages.app).await?;
    Ok(page(
        &format!("Absolute version {}", version.0.id),
        Some(Nav::Absolute),
        body(&listed, Some(&version)),
    ))
}

fn coverage_text(arcs: &[Arc]) -> String {
    if arcs.is_empty() {
        return "—".into();
    }
    arcs.iter()
        .map(|a| format!("{:.1}°–{:.1}°", a.from_deg, a.to_deg))
        .collect::<Vec<_>>()
        .join(", ")
}

fn body(listed: &[AbsoluteVersion], shown: Option<&(AbsoluteVersion, AbsoluteDetail)>) -> Markup {
    html! {
        h1 { "Absolute correction from ground control points" }
        @if listed.is_empty() {
            p.note #absolute-none {
                "No absolute version yet: ingest control points (POST /v1/control-points) and \
                 run a recalibration whose window they fall in."
            }
        } @else {
            (table(
                [
                    Column::text("id"),
                    Column::text("epoch (UTC)"),
                    Column::text("window"),
                    Column::number("points"),
                    Column::number("outliers"),
                    Column::number("images"),
                    Column::text("u covered"),
                    Column::number("residual m_xy (px)"),
                    Column::number("image offset σ (m)"),
                    Column::text("status"),
                ],
                listed.iter().map(|v| {
                    [
                        html! { a href={ "/absolute/" (v.id) } { (v.id) } },
                        cell(short_time(v.epoch)),
                        window_cell(v.window_start, v.window_end),
                        cell(v.summary.points),
                        cell(v.summary.outliers),
                        cell(v.summary.images),
                        cell(coverage_text(v.coverage())),
                        cell(num(v.summary.residual_px.m_xy, 3)),
                        cell(num(v.summary.image_offset_sigma_m, 2)),
                        version_status_cell(v.status),
                    ]
                }),
            ))
        }
        @if let Some((version, detail)) = shown {
            h2 #absolute-shown { "Version " (version.id) ": R_ABS(u) and the control points" }
            h2 { "Quality gates" }
            (checks_table(&version.checks))
            (svg::line_chart(&correction_chart(version)))
            (svg::line_chart(&residual_chart(detail, 0)))
            (svg::line_chart(&residual_chart(detail, 1)))
            h2 { "Images (worst first)" }
            (images_table(detail))
        }
    }
}

/// Roll, pitch and yaw of the correction over its covered arcs (broken outside them), each
/// with its ±1σ band from the fit's covariance. Outside the coverage σ grows to many times the
/// correction, so the band is drawn where the correction is: what a compensation serves there.
fn correction_chart(version: &AbsoluteVersion) -> LineChart {
    let mut chart = LineChart::new(
        format!("absolute version {}: R_ABS(u) with ±1σ", version.id),
        "argument of latitude u (deg)",
        "angle (arcsec)",
    );
    chart.x_range = Some((0.0, 360.0));
    chart.x_ticks = Some(u_ticks());
    let steps = (360.0 * CURVE_STEPS_PER_DEG) as usize;
    let grid = || (0..=steps).map(|i| i as f64 / CURVE_STEPS_PER_DEG);
    let correction = &version.correction;
    let curve = |angle: usize| -> Vec<(f64, f64)> {
        grid()
            .map(|u| {
                let value = correction.at(u).map_or(f64::NAN, |a| a.to_array()[angle]);
                (u, value)
            })
            .collect()
    };
    // The upper edge, a break, then the lower edge: one dashed series a band.
    let band = |angle: usize| -> Vec<(f64, f64)> {
        let edge = |sign: f64| {
            grid().map(move |u| {
                let edge = correction
                    .at(u)
                    .zip(correction.sigma_at(u))
                    .map_or(f64::NAN, |(a, s)| {
                        a.to_array()[angle] + sign * s.to_array()[angle]
                    });
                (u, edge)
            })
        };
        edge(1.0)
            .chain(std::iter::once((f64::NAN, f64::NAN)))
            .chain(edge(-1.0))
            .collect()
    };
    for (angle, (name, color)) in [
        ("yaw", PALETTE[0]),
        ("roll", PALETTE[1]),
        ("pitch", PALETTE[2]),
    ]
    .into_iter()
    .enumerate()
    {
        chart
            .series
            .push(Series::new(name, curve(angle), SeriesStyle::Line).color(color));
        if correction.covariance_band.is_empty() {
            continue;
        }
        chart.series.push(
            Series::new(format!("{name} ±1σ"), band(angle), SeriesStyle::Dashed).color(color),
        );
    }
    chart
}

/// Every point's residual across (`axis` 0) or along track (1), pixels, against u.
fn residual_chart(detail: &AbsoluteDetail, axis: usize) -> LineChart {
    let name = ["across track (x)", "along track (y)"][axis];
    let mut chart = LineChart::new(
        format!("control-point residuals {name}, with the correction"),
        "argument of latitude u (deg)",
        "residual (px)",
    );
    chart.x_range = Some((0.0, 360.0));
    chart.x_ticks = Some(u_ticks());
    let pick = |outlier: bool| -> Vec<(f64, f64)> {
        detail
            .points
            .iter()
            .filter(|p| p.outlier == outlier)
            .map(|p| (p.arg_lat_deg, if axis == 0 { p.x_px } else { p.y_px }))
            .collect()
    };
    chart
        .series
        .push(Series::new("inliers", pick(false), SeriesStyle::Points).color(PALETTE[4]));
    chart
        .series
        .push(Series::new("outliers", pick(true), SeriesStyle::Points).color(PALETTE[3]));
    chart
}

/// The 20 images whose inliers fit worst.
fn images_table(detail: &AbsoluteDetail) -> Markup {
    let mut images: Vec<_> = detail.images.iter().collect();
    images.sort_by(|a, b| b.m_xy_px.total_cmp(&a.m_xy_px));
    table(
        [
            Column::text("image"),
            Column::text("mode"),
            Column::number("points"),
            Column::number("outliers"),
            Column::number("offset across (m)"),
            Column::number("offset along (m)"),
            Column::number("m_xy (px)"),
        ],
        images.into_iter().take(20).map(|i| {
            [
                cell(i.image_id.as_str()),
                cell(i.pair.as_str()),
                cell(i.points),
                cell(i.outliers),
                cell(num(i.offset_m.0, 2)),
                cell(num(i.offset_m.1, 2)),
                cell(num(i.m_xy_px, 3)),
            ]
        }),
    )
}
