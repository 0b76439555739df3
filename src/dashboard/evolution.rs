//! `/evolution?pair=ss12`: every stored version of a pair evaluated over u, as one heat
//! map per angle (the paper's Fig. 3).

use axum::extract::{Query, State};
use maud::{Markup, html};
use serde::Deserialize;

use super::Pages;
use super::error::{PageError, PageResult};
use super::layout::{
    Column, Nav, cell, model_link, page, rms_cell, short_time, table, window_cell,
};
use super::model::ANGLES;
use super::svg::{self, HeatMap};
use crate::domain::Pair;
use crate::service::dashboard::{self as data, Evolution};

#[derive(Debug, Deserialize)]
pub struct PairQuery {
    pair: Option<String>,
}

impl PairQuery {
    /// The non-reference pair asked for, ss12 by default.
    fn pair(&self) -> Result<Pair, PageError> {
        let name = self.pair.as_deref().unwrap_or("ss12");
        name.parse::<Pair>()
            .ok()
            .filter(|p| !p.is_reference())
            .ok_or_else(|| {
                PageError::BadRequest(format!("pair must be ss12 or ss13, got {name:?}"))
            })
    }
}

pub async fn evolution(State(pages): State<Pages>, Query(query): Query<PairQuery>) -> PageResult {
    let pair = query.pair()?;
    let evolution = data::evolution(&pages.app, pair).await?;
    let body = html! {
        h1 { "Evolution of the " (pair.as_str()) " LFE (Fig. 3)" }
        p {
            @for p in Pair::NON_REFERENCE {
                @if p == pair {
                    strong { (p) }
                } @else {
                    a href={ "/evolution?pair=" (p) } { (p) }
                }
                " "
            }
        }
        @if evolution.models.is_empty() {
            p.note #no-models { "No model versions of " (pair.as_str()) " yet." }
        } @else {
            (versions(pair, &evolution))
        }
    };
    Ok(page("Evolution", Some(Nav::Evolution), body))
}

fn versions(pair: Pair, evolution: &Evolution) -> Markup {
    let models = &evolution.models;
    let labels: Vec<String> = models
        .iter()
        .map(|m| format!("{} #{}", short_time(m.epoch), m.id))
        .collect();
    html! {
        p {
            (models.len()) " versions, oldest at the top; each evaluated every "
            (evolution.step_deg) "° of u."
        }
        @for (a, angle) in ANGLES.iter().enumerate() {
            (svg::heat_map(&HeatMap {
                title: format!("{pair} {angle} LFE over u and version epoch"),
                x_label: "argument of latitude u (deg)".into(),
                x_range: (0.0, 360.0),
                row_labels: labels.clone(),
                values: evolution
                    .values
                    .iter()
                    .map(|row| row.iter().map(|v| v.to_array()[a]).collect())
                    .collect(),
                unit: "arcsec".into(),
                width: 1100.0,
            }))
        }
        h2 { "Versions" }
        (table(
            [
                Column::text("model"),
                Column::text("epoch (UTC)"),
                Column::text("window"),
                Column::number("residual RMS yaw / roll / pitch (″)"),
            ],
            models.iter().rev().map(|m| {
                [
                    model_link(m.id),
                    cell(short_time(m.epoch)),
                    window_cell(m.window_start, m.window_end),
                    rms_cell(&m.residual_arcsec),
                ]
            }),
        ))
    }
}
