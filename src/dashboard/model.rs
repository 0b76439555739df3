//! `/models/{id}`: one model version, its residuals, and the denoised LFE against u
//! (recomputed from the stored telemetry of its window) with the fitted model and the
//! residuals (the paper's Fig. 5).

use axum::extract::{Path, State};
use maud::{Markup, html};

use super::Pages;
use super::error::{PageError, PageResult};
use super::layout::{
    Column, cell, checks_table, num, page, rms_cell, short_time, table, version_status_cell,
    window_cell,
};
use super::svg::{self, LineChart, PALETTE, Series, SeriesStyle};
use crate::domain::YawRollPitch;
use crate::service::dashboard::{self as data, LfePlot, ModelCurves};
use crate::storage::ModelVersion;

pub const ANGLES: [&str; 3] = ["yaw", "roll", "pitch"];

/// Angle `angle` (an index into [`ANGLES`]) of each value, paired with its u.
fn points(u_deg: &[f64], values: &[YawRollPitch], angle: usize) -> Vec<(f64, f64)> {
    u_deg
        .iter()
        .zip(values)
        .map(|(&u, v)| (u, v.to_array()[angle]))
        .collect()
}

pub async fn model_page(State(pages): State<Pages>, Path(id): Path<String>) -> PageResult {
    let found = match id.parse() {
        Ok(model) => crate::service::versions::model(&pages.app, model).await?,
        // Not an id: it names no version.
        Err(_) => None,
    };
    let Some(model) = found else {
        return Err(PageError::NotFound(format!("no model version {id:?}")));
    };
    let lfe = data::recomputed_lfe(&pages.app, &pages.caches, &model).await?;
    let title = format!("Model version {} ({})", model.id, model.pair);
    let body = html! {
        h1 { (title) }
        (table(
            [
                Column::text("id"),
                Column::text("pair"),
                Column::text("epoch (UTC)"),
                Column::text("window"),
                Column::text("family"),
                Column::text("K × J"),
                Column::text("installation"),
                Column::text("created (UTC)"),
                Column::text("status"),
            ],
            [[
                cell(model.id.to_string()),
                cell(model.pair.as_str()),
                cell(short_time(model.epoch)),
                window_cell(model.window_start, model.window_end),
                cell(model.model.kind()),
                cell(format!("{} × {}", model.segments, model.harmonics)),
                cell(model.installation_id.to_string()),
                cell(short_time(model.created_at)),
                version_status_cell(model.status),
            ]],
        ))
        h2 #quality-gates { "Quality gates" }
        (checks_table(&model.checks))
        h2 { "Residuals over the calibration data (″)" }
        (residuals_table(&model))
        @match &lfe {
            Ok(plot) => p #lfe-recomputed {
                "Denoised LFE recomputed from the stored telemetry: " (plot.rows)
                " epochs (every " (plot.stride()) "th drawn); model residual RMS over them \
                 yaw / roll / pitch " (rms_cell(&plot.residuals)) " ″."
            },
            Err(reason) => p.note #lfe-missing { (reason) "; only the model is drawn." },
        }
        h2 { "LFE against the argument of latitude (Fig. 5)" }
        (lfe_charts(&model, lfe.as_deref().ok()))
    };
    Ok(page(&title, None, body))
}

fn residuals_table(model: &ModelVersion) -> Markup {
    let fits = [
        (model.model.kind(), &model.residual_arcsec),
        ("piecewise_fourier (K × J)", &model.fourier_residual_arcsec),
    ];
    table(
        [
            Column::text("model"),
            Column::text("angle"),
            Column::number("mean"),
            Column::number("RMS"),
            Column::number("max"),
            Column::number("min"),
        ],
        fits.into_iter().flat_map(|(label, stats)| {
            ANGLES.iter().zip(stats.to_array()).map(move |(angle, s)| {
                [
                    cell(label),
                    cell(*angle),
                    cell(num(s.mean, 4)),
                    cell(num(s.rms, 4)),
                    cell(num(s.max, 4)),
                    cell(num(s.min, 4)),
                ]
            })
        }),
    )
}

/// One chart per angle: the denoised LFE and the model's residual (when recomputed),
/// the K × J Fourier fit and the model.
fn lfe_charts(model: &ModelVersion, lfe: Option<&LfePlot>) -> Markup {
    let curves = data::model_curves(model);
    let recomputed = lfe.map(|plot| (plot, data::plot_residuals(model, plot)));
    html! {
        @for angle in 0..ANGLES.len() {
            (svg::line_chart(&lfe_chart(model, &curves, recomputed.as_ref(), angle)))
        }
    }
}

fn lfe_chart(
    model: &ModelVersion,
    curves: &ModelCurves,
    recomputed: Option<&(&LfePlot, Vec<YawRollPitch>)>,
    angle: usize,
) -> LineChart {
    let name = ANGLES[angle];
    let mut chart = LineChart::new(
        format!("{} {name}: LFE, model and residual", model.pair),
        "argument of latitude u (deg)",
        format!("{name} (arcsec)"),
    );
    chart.x_range = Some((0.0, 360.0));
    chart.x_ticks = Some(u_ticks());
    if let Some((plot, _)) = recomputed {
        chart.series.push(
            Series::new(
                "denoised LFE",
                points(&plot.u_deg, &plot.values, angle),
                SeriesStyle::Points,
            )
            .color(PALETTE[5]),
        );
    }
    chart.series.push(
        Series::new(
            "K × J Fourier",
            points(&curves.u_deg, &curves.fourier, angle),
            SeriesStyle::Dashed,
        )
        .color(PALETTE[7]),
    );
    chart.series.push(
        Series::new(
            format!("model ({})", model.model.kind()),
            points(&curves.u_deg, &curves.model, angle),
            SeriesStyle::Line,
        )
        .color(PALETTE[4]),
    );
    if let Some((plot, residuals)) = recomputed {
        chart.series.push(
            Series::new(
                "residual",
                points(&plot.u_deg, residuals, angle),
                SeriesStyle::Points,
            )
            .color(PALETTE[2]),
        );
    }
    chart
}

/// u ticks every 30°.
pub fn u_ticks() -> Vec<(f64, String)> {
    (0..=360)
        .step_by(30)
        .map(|u| (f64::from(u), u.to_string()))
        .collect()
}
