//! `/`: the latest model and installation versions, recent jobs, telemetry coverage per
//! day and sensor, and the attitude-mode timeline of one day (`?day=YYYY-MM-DD`).

use axum::extract::{Query, State};
use maud::{Markup, html};
use serde::Deserialize;

use super::Pages;
use super::error::{PageError, PageResult};
use super::layout::{
    Column, Nav, cell, date, model_link, num, page, rms_cell, short_time, status_cell, table,
    version_status_cell, window_cell,
};
use super::svg::{self, BandChart, BandRow, LineChart, PALETTE, Series, SeriesStyle};
use crate::domain::{Instant, Sensor};
use crate::service::dashboard::{self as data, Coverage, Mode, Overview, TIMELINE_BIN_S, Timeline};

#[derive(Debug, Deserialize)]
pub struct DayQuery {
    day: Option<String>,
}

impl DayQuery {
    /// The requested UTC day, if any (an empty value asks for the default).
    fn day(&self) -> Result<Option<Instant>, PageError> {
        let Some(day) = self.day.as_deref().filter(|d| !d.is_empty()) else {
            return Ok(None);
        };
        format!("{day}T00:00:00Z")
            .parse::<Instant>()
            .map(Some)
            .map_err(|_| {
                PageError::BadRequest(format!(
                    "day must be a UTC date such as 2022-01-01, got {day:?}"
                ))
            })
    }
}

pub async fn overview(State(pages): State<Pages>, Query(query): Query<DayQuery>) -> PageResult {
    let requested_day = query.day()?;
    let overview = data::overview(&pages.app).await?;
    let timeline = match requested_day.or(overview.coverage.latest_day()) {
        None => None,
        Some(day) => {
            let day = day.utc_day_start().expect("a calendar day");
            Some((day, data::timeline(&pages.app, &pages.caches, day).await?))
        }
    };
    let body = html! {
        h1 { "Overview" }
        (latest_models(&overview))
        (latest_installation(&overview))
        (recent_jobs(&overview))
        h2 { "Telemetry coverage" }
        @if overview.coverage.is_empty() {
            p.note #no-telemetry { "No star-sensor telemetry stored yet." }
        } @else {
            (coverage_chart(&overview.coverage))
            (coverage_table(&overview.coverage))
        }
        h2 { "Attitude mode" }
        @match &timeline {
            None => p.note { "No telemetry to draw an attitude-mode timeline from." },
            Some((day, timeline)) => {
                (day_picker(*day, &overview.coverage))
                (timeline_section(*day, timeline))
            }
        }
    };
    Ok(page("Overview", Some(Nav::Overview), body))
}

fn latest_models(overview: &Overview) -> Markup {
    let latest = overview.latest_models();
    html! {
        h2 { "Latest model versions" }
        @if latest.is_empty() {
            p.note #no-models {
                "No model versions yet: ingest telemetry and run a recalibration \
                 (POST /v1/admin/recalibrations)."
            }
        } @else {
            (table(
                [
                    Column::text("pair"),
                    Column::text("model"),
                    Column::text("epoch (UTC)"),
                    Column::text("window"),
                    Column::text("family"),
                    Column::number("residual RMS yaw / roll / pitch (″)"),
                    Column::text("installation"),
                    Column::text("status"),
                ],
                latest.iter().map(|m| {
                    [
                        cell(m.pair.as_str()),
                        model_link(m.id),
                        cell(short_time(m.epoch)),
                        window_cell(m.window_start, m.window_end),
                        cell(m.model.kind()),
                        rms_cell(&m.residual_arcsec),
                        cell(m.installation_id.to_string()),
                        version_status_cell(m.status),
                    ]
                }),
            ))
            p {
                (overview.models.len()) " model versions stored · "
                a href="/evolution?pair=ss12" { "evolution of ss12" } " · "
                a href="/evolution?pair=ss13" { "ss13" }
            }
        }
    }
}

fn latest_installation(overview: &Overview) -> Markup {
    html! {
        h2 { "Latest installation version" }
        @match overview.installations.first() {
            None => p.note #no-installations { "No installation version yet." },
            Some(i) => {
                @let c = &i.correction_arcsec;
                (table(
                    [
                        Column::text("installation"),
                        Column::text("epoch (UTC)"),
                        Column::text("window"),
                        Column::number("correction from ground ss1 / ss2 / ss3 (″)"),
                    ],
                    [[
                        cell(i.id.to_string()),
                        cell(short_time(i.epoch)),
                        window_cell(i.window_start, i.window_end),
                        cell(format!("{} / {} / {}", num(c.ss1, 2), num(c.ss2, 2), num(c.ss3, 2))),
                    ]],
                ))
            }
        }
    }
}

fn recent_jobs(overview: &Overview) -> Markup {
    html! {
        h2 { "Recent recalibration jobs" }
        @if overview.jobs.is_empty() {
            p.note #no-jobs { "No recalibration jobs yet." }
        } @else {
            (table(
                [
                    Column::text("job"),
                    Column::text("status"),
                    Column::text("window"),
                    Column::number("attempts"),
                    Column::text("models"),
                    Column::text("error"),
                    Column::text("updated (UTC)"),
                ],
                overview.jobs.iter().map(|j| {
                    [
                        cell(j.id.to_string()),
                        status_cell(j.status),
                        window_cell(j.request.start, j.request.end),
                        cell(j.attempts),
                        html! {
                            @for (k, id) in j.model_ids.iter().enumerate() {
                                @if k > 0 { ", " }
                                (model_link(*id))
                            }
                        },
                        cell(j.error.as_deref().unwrap_or("")),
                        cell(short_time(j.updated_at)),
                    ]
                }),
            ))
        }
    }
}

fn coverage_chart(coverage: &Coverage) -> Markup {
    let first = coverage.days[0];
    let x_of = |day: Instant| (day.seconds_since(first) / 86_400.0).round();
    let mut chart = LineChart::new(
        "Star-sensor samples per UTC day",
        "UTC day",
        "samples per day",
    );
    let every = coverage.days.len().div_ceil(10).max(1);
    chart.x_ticks = Some(
        coverage
            .days
            .iter()
            .step_by(every)
            .map(|&d| (x_of(d), date(d)))
            .collect(),
    );
    for (k, sensor) in Sensor::ALL.into_iter().enumerate() {
        let rows = coverage.of_sensor(sensor);
        let color = PALETTE[k];
        chart.series.push(
            Series::new(
                format!("{sensor} samples"),
                rows.iter()
                    .map(|c| (x_of(c.day), c.samples as f64))
                    .collect(),
                SeriesStyle::LineMarkers,
            )
            .color(color),
        );
        chart.series.push(
            Series::new(
                format!("{sensor} valid"),
                rows.iter().map(|c| (x_of(c.day), c.valid as f64)).collect(),
                SeriesStyle::Dashed,
            )
            .color(color),
        );
    }
    if coverage.days.len() == 1 {
        chart.x_range = Some((-1.0, 1.0));
    }
    svg::line_chart(&chart)
}

/// The last 31 days, newest first: samples / valid (share valid) per sensor.
fn coverage_table(coverage: &Coverage) -> Markup {
    let sensor_cell = |day: Instant, sensor: Sensor| match coverage.get(day, sensor) {
        None => cell("0"),
        Some(c) => {
            let pct = if c.samples > 0 {
                100.0 * c.valid as f64 / c.samples as f64
            } else {
                0.0
            };
            // A no-break space keeps the number and its % together.
            cell(format!(
                "{} / {} ({}\u{a0}%)",
                c.samples,
                c.valid,
                num(pct, 1)
            ))
        }
    };
    table(
        [
            Column::text("UTC day"),
            Column::number("ss1 samples / valid"),
            Column::number("ss2 samples / valid"),
            Column::number("ss3 samples / valid"),
        ],
        coverage.days.iter().rev().take(31).map(|&day| {
            [
                html! { a href={ "/?day=" (date(day)) } { (date(day)) } },
                sensor_cell(day, Sensor::Ss1),
                sensor_cell(day, Sensor::Ss2),
                sensor_cell(day, Sensor::Ss3),
            ]
        }),
    )
}

fn day_picker(day: Instant, coverage: &Coverage) -> Markup {
    let mut days = coverage.days.clone();
    if !days.contains(&day) {
        days.push(day);
        days.sort();
    }
    html! {
        form.inline method="get" action="/" {
            label {
                "Day "
                select name="day" {
                    @for d in days.iter().rev() {
                        option value=(date(*d)) selected[*d == day] { (date(*d)) }
                    }
                }
            }
            " "
            button type="submit" { "Show" }
        }
    }
}

/// Band colours of the modes, in [`Mode::ALL`] order.
const MODE_COLORS: [&str; 4] = ["#009e73", "#e69f00", "#cc79a7", "#000000"];
/// Band categories after the modes': a sensor's state.
const CATEGORY_VALID: usize = 4;
const CATEGORY_INVALID: usize = 5;

fn timeline_section(day: Instant, timeline: &Timeline) -> Markup {
    let total = timeline.total_epochs();
    if total == 0 {
        return html! {
            p.note #no-timeline { "No star-sensor telemetry on " (date(day)) "." }
        };
    }
    let bin_h = TIMELINE_BIN_S / 3600.0;
    let hours = timeline.bin_count() as f64 * bin_h;
    let modes: Vec<Option<usize>> = timeline
        .mode_bins()
        .into_iter()
        .map(|m| m.map(|m| m as usize))
        .collect();
    let mut rows = vec![BandRow {
        label: "attitude mode".into(),
        segments: svg::runs(&modes, 0.0, bin_h),
    }];
    for sensor in Sensor::ALL {
        let states: Vec<Option<usize>> = timeline
            .sensor_bins(sensor)
            .into_iter()
            .map(|valid| valid.map(|v| if v { CATEGORY_VALID } else { CATEGORY_INVALID }))
            .collect();
        rows.push(BandRow {
            label: format!("{sensor} valid"),
            segments: svg::runs(&states, 0.0, bin_h),
        });
    }
    let chart = BandChart {
        title: format!(
            "Attitude mode on {} (per minute, majority of epochs)",
            date(day)
        ),
        x_label: "UTC hour".into(),
        x_range: (0.0, hours),
        x_ticks: (0..=24)
            .step_by(2)
            .map(|h| (f64::from(h), h.to_string()))
            .collect(),
        rows,
        categories: Mode::ALL
            .into_iter()
            .map(|mode| (mode.name().to_owned(), MODE_COLORS[mode as usize]))
            .chain([
                ("sensor valid".to_owned(), "#56b4e9"),
                ("sensor invalid".to_owned(), "#d55e00"),
            ])
            .collect(),
        width: 1100.0,
    };
    html! {
        (svg::band_chart(&chart))
        (table(
            [
                Column::text("mode"),
                Column::number("epochs"),
                Column::number("share (%)"),
            ],
            Mode::ALL.into_iter().zip(timeline.mode_totals()).map(|(mode, n)| {
                [
                    cell(mode.name()),
                    cell(n),
                    cell(num(100.0 * n as f64 / total as f64, 2)),
                ]
            }),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::StarSample;
    use data::mode_of;
    use nalgebra::UnitQuaternion;

    #[test]
    fn the_mode_is_ss23_when_ss2_and_ss3_are_valid() {
        assert_eq!(mode_of([true, true, true]), Mode::Ss23);
        assert_eq!(mode_of([false, true, true]), Mode::Ss23);
        assert_eq!(mode_of([true, true, false]), Mode::Ss12);
        assert_eq!(mode_of([true, false, true]), Mode::Ss13);
        assert_eq!(mode_of([true, false, false]), Mode::None);
        assert_eq!(mode_of([false, false, false]), Mode::None);
    }

    #[test]
    fn a_timeline_bins_epochs_per_minute() {
        let day: Instant = "2022-01-01T00:00:00Z".parse().unwrap();
        let sample = |s: f64, sensor: Sensor, valid: bool| StarSample {
            sensor,
            t: day.plus_seconds(s),
            q_j2000_from_sensor: UnitQuaternion::identity(),
            valid,
        };
        let mut samples = Vec::new();
        for k in 0..240 {
            let s = f64::from(k) * 0.25; // minute 0: all valid
            samples.extend(Sensor::ALL.map(|x| sample(s, x, true)));
        }
        for k in 0..240 {
            let s = 120.0 + f64::from(k) * 0.25; // minute 2: ss3 blinded, ss3 missing
            samples.push(sample(s, Sensor::Ss1, true));
            samples.push(sample(s, Sensor::Ss2, true));
        }
        let mut timeline = Timeline::new(86_400.0);
        timeline.add(day, &samples);
        assert_eq!(timeline.bin_count(), 1440);
        assert_eq!(timeline.total_epochs(), 480);
        let modes = timeline.mode_bins();
        assert_eq!(modes[0], Some(Mode::Ss23));
        assert_eq!(modes[1], None);
        assert_eq!(modes[2], Some(Mode::Ss12));
        let ss3 = timeline.sensor_bins(Sensor::Ss3);
        assert_eq!((ss3[0], ss3[2]), (Some(true), Some(false)));
        let html = timeline_section(day, &timeline).into_string();
        assert!(html.contains("data-chart=\"band\""));
        assert!(html.contains("<title>ss12</title></rect>"));
        assert!(
            timeline_section(day, &Timeline::new(86_400.0))
                .into_string()
                .contains("No star-sensor telemetry")
        );
    }
}
