//! `alfe ingest`: batch files into a running service.
//!
//! JSON batch files (the bodies of `POST /v1/telemetry/star-sensors`,
//! `/v1/telemetry/orbit` and `/v1/control-points`, as `alfe simulate` writes them) and
//! CCSDS OEM files (`.oem`, sent as `application/ccsds-oem`). Each batch is stored all or nothing under its
//! `batch_id` (an OEM's is the hash of its bytes), so re-running an interrupted ingest is
//! harmless: batches already stored answer `"replayed": true` and are counted as replays.

use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant as Clock};

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use reqwest::Method;
use serde::Deserialize;
use serde::de::IgnoredAny;

use super::client::Client;
use crate::ccsds::{OEM_MEDIA_TYPE, Oem};
use crate::files::{CONTROL_POINTS_PREFIX, ORBIT_PREFIX, STAR_PREFIX};
use crate::http::telemetry::IngestResponse;

/// What a file holds, hence where it goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BatchKind {
    Star,
    Orbit,
    Oem,
    ControlPoints,
}

impl BatchKind {
    fn route(self) -> &'static str {
        match self {
            Self::Star => "/v1/telemetry/star-sensors",
            Self::Orbit | Self::Oem => "/v1/telemetry/orbit",
            Self::ControlPoints => "/v1/control-points",
        }
    }

    fn content_type(self) -> &'static str {
        match self {
            Self::Star | Self::Orbit | Self::ControlPoints => "application/json",
            Self::Oem => OEM_MEDIA_TYPE,
        }
    }
}

/// A file to send. The kind of a `.json` file is known once it is read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BatchFile {
    pub path: PathBuf,
    pub oem: bool,
    pub bytes: u64,
}

fn is_oem(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("oem"))
}

fn is_batch_name(path: &Path) -> bool {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
    is_oem(path)
        || (name.ends_with(".json")
            && (name.starts_with(STAR_PREFIX)
                || name.starts_with(ORBIT_PREFIX)
                || name.starts_with(CONTROL_POINTS_PREFIX)))
}

/// The files to send: each path as given, and each directory's batch files
/// (`star-sensors-*.json`, `orbit-*.json`, `*.oem`, `control-points-*.json`; other files
/// such as `alfe.toml` are left alone). Orbit files come first, then star-sensor files,
/// then control-point files, each in name order.
pub fn discover(paths: &[PathBuf]) -> anyhow::Result<Vec<BatchFile>> {
    let mut found = Vec::new();
    for path in paths {
        let meta = std::fs::metadata(path).with_context(|| format!("{}", path.display()))?;
        if meta.is_dir() {
            let mut entries: Vec<PathBuf> = std::fs::read_dir(path)
                .with_context(|| format!("reading {}", path.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.is_file() && is_batch_name(p))
                .collect();
            if entries.is_empty() {
                bail!(
                    "{} holds no batch files (star-sensors-*.json, orbit-*.json, *.oem or \
                     control-points-*.json)",
                    path.display()
                );
            }
            entries.sort();
            found.extend(entries);
        } else {
            found.push(path.clone());
        }
    }
    let rank = |p: &PathBuf| {
        let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if name.starts_with(CONTROL_POINTS_PREFIX) {
            2
        } else {
            u8::from(name.starts_with(STAR_PREFIX))
        }
    };
    found.sort_by_key(rank);
    found.dedup();
    found
        .into_iter()
        .map(|path| {
            let bytes = std::fs::metadata(&path)
                .with_context(|| format!("{}", path.display()))?
                .len();
            Ok(BatchFile {
                oem: is_oem(&path),
                path,
                bytes,
            })
        })
        .collect()
}

/// How to ingest.
#[derive(Debug, Clone, Copy)]
pub struct IngestOptions {
    /// Batches in flight at once.
    pub concurrency: usize,
    /// Draw a progress bar on stderr (only when it is a terminal).
    pub progress: bool,
}

/// What an ingest did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct IngestSummary {
    pub files: usize,
    /// Batches newly stored.
    pub stored: usize,
    /// Batches the service already had (`"replayed": true`): nothing was written.
    pub replays: usize,
    /// Samples in the files sent.
    pub samples: u64,
    /// Samples newly stored.
    pub accepted: u64,
    /// Samples already stored under another batch id.
    pub duplicates: u64,
    pub elapsed: Duration,
}

impl fmt::Display for IngestSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let rate = self.samples as f64 / self.elapsed.as_secs_f64().max(1e-9);
        write!(
            f,
            "ingested {} files ({} samples) in {:.1} s, {rate:.0} samples/s: {} batches stored \
             ({} new samples, {} duplicates), {} replays (already stored, nothing written)",
            self.files,
            self.samples,
            self.elapsed.as_secs_f64(),
            self.stored,
            self.accepted,
            self.duplicates,
            self.replays
        )
    }
}

/// Enough of a JSON batch to route it and count its samples: telemetry batches hold
/// `samples`, control-point batches `points`.
#[derive(Debug, Deserialize)]
struct Probe {
    #[expect(dead_code, reason = "required: a file without it is not a batch")]
    batch_id: String,
    frame: Option<IgnoredAny>,
    samples: Option<Vec<IgnoredAny>>,
    points: Option<Vec<IgnoredAny>>,
}

/// Read a file and find its kind and sample count.
fn load(file: &BatchFile) -> anyhow::Result<(BatchKind, u64, bytes::Bytes)> {
    let body = std::fs::read(&file.path).context("reading")?;
    if file.oem {
        let text = std::str::from_utf8(&body).context("an OEM is ASCII text")?;
        let oem = Oem::parse(text).context("parsing the OEM")?;
        return Ok((BatchKind::Oem, oem.states().count() as u64, body.into()));
    }
    const NOT_A_BATCH: &str = "not a telemetry batch (CONTRACT: {\"batch_id\", \"samples\": \
         [..]}, with \"frame\" for orbit) nor a control-point batch ({\"batch_id\", \
         \"points\": [..]})";
    let probe: Probe = serde_json::from_slice(&body).context(NOT_A_BATCH)?;
    let (kind, count) = match (probe.samples, probe.points) {
        (Some(samples), None) if probe.frame.is_some() => (BatchKind::Orbit, samples.len()),
        (Some(samples), None) => (BatchKind::Star, samples.len()),
        (None, Some(points)) if probe.frame.is_none() => (BatchKind::ControlPoints, points.len()),
        _ => bail!(NOT_A_BATCH),
    };
    Ok((kind, count as u64, body.into()))
}

/// The outcome of one file.
struct Sent {
    samples: u64,
    answer: IngestResponse,
}

async fn send_one(
    client: &Client,
    (kind, samples, body): (BatchKind, u64, bytes::Bytes),
) -> anyhow::Result<Sent> {
    let answer = client
        .send(
            Method::POST,
            kind.route(),
            &[],
            Some(kind.content_type()),
            None,
            Some(body),
        )
        .await?
        .json::<IngestResponse>()?;
    Ok(Sent { samples, answer })
}

fn progress_bar(total_bytes: u64, enabled: bool) -> ProgressBar {
    if !enabled {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::with_draw_target(Some(total_bytes), ProgressDrawTarget::stderr());
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} ingest [{bar:30}] {percent:>3}% {msg} (elapsed {elapsed}, eta {eta})",
        )
        .expect("a valid template")
        .progress_chars("=> "),
    );
    bar.enable_steady_tick(Duration::from_millis(200));
    bar
}

/// Send every file, `options.concurrency` at a time. The first refusal stops the ingest
/// (batches in flight finish) and is returned naming its file; what was stored stays, and
/// a re-run replays it harmlessly. Files are read (and probed) ahead, up to
/// `options.concurrency` of them, on a thread of their own: even one batch at a time, the
/// next one is ready when the answer comes.
pub async fn ingest(
    client: &Client,
    files: &[BatchFile],
    options: IngestOptions,
) -> anyhow::Result<IngestSummary> {
    let started = Clock::now();
    let total_bytes = files.iter().map(|f| f.bytes).sum();
    let bar = progress_bar(total_bytes, options.progress);
    let client = Arc::new(client.clone());
    let mut summary = IngestSummary {
        files: files.len(),
        ..IngestSummary::default()
    };
    let (ready, mut loaded) = tokio::sync::mpsc::channel(options.concurrency.max(1));
    let to_read = files.to_vec();
    let reader = tokio::task::spawn_blocking(move || {
        for file in to_read {
            let batch = load(&file);
            if ready.blocking_send((file, batch)).is_err() {
                break;
            }
        }
    });
    let mut running = tokio::task::JoinSet::new();
    let mut failure: Option<anyhow::Error> = None;
    loop {
        while failure.is_none() && running.len() < options.concurrency.max(1) {
            let Some((file, batch)) = loaded.recv().await else {
                break;
            };
            let client = Arc::clone(&client);
            running.spawn(async move {
                let result = match batch {
                    Ok(batch) => send_one(&client, batch).await,
                    Err(e) => Err(e),
                };
                (file, result)
            });
        }
        let Some(joined) = running.join_next().await else {
            break;
        };
        let (file, result) = joined.context("an ingest task failed")?;
        match result {
            Ok(sent) => {
                summary.samples += sent.samples;
                summary.accepted += sent.answer.accepted;
                summary.duplicates += sent.answer.duplicates;
                if sent.answer.replayed {
                    summary.replays += 1;
                } else {
                    summary.stored += 1;
                }
                bar.inc(file.bytes);
                let rate = summary.samples as f64 / started.elapsed().as_secs_f64().max(1e-9);
                bar.set_message(format!(
                    "{} samples, {rate:.0} samples/s, {} replays",
                    summary.samples, summary.replays
                ));
            }
            Err(e) if failure.is_none() => {
                failure = Some(e.context(format!("ingesting {}", file.path.display())));
            }
            Err(e) => tracing::warn!(file = %file.path.display(), "also failed: {e:#}"),
        }
    }
    // Stops the reader, if a failure left files unread.
    drop(loaded);
    reader.await.context("the file reader failed")?;
    bar.finish_and_clear();
    summary.elapsed = started.elapsed();
    match failure {
        Some(e) => Err(e.context(format!(
            "stopped after {} of {} files ({} stored, {} replays); re-run to resume",
            summary.stored + summary.replays,
            summary.files,
            summary.stored,
            summary.replays
        ))),
        None => Ok(summary),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn directories_yield_their_batch_files_orbit_first() {
        let dir = std::env::temp_dir().join(format!("alfe-discover-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for name in [
            "star-sensors-00002.json",
            "star-sensors-00001.json",
            "orbit-00001.json",
            "control-points-00002.json",
            "control-points-00001.json",
            "alfe.toml",
            "simulation.json",
            "pass.oem",
        ] {
            std::fs::write(dir.join(name), "x").unwrap();
        }
        let files = discover(std::slice::from_ref(&dir)).unwrap();
        let names: Vec<String> = files
            .iter()
            .map(|f| f.path.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            names,
            [
                "orbit-00001.json",
                "pass.oem",
                "star-sensors-00001.json",
                "star-sensors-00002.json",
                "control-points-00001.json",
                "control-points-00002.json"
            ]
        );
        assert!(files[1].oem && !files[0].oem);
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(discover(&[dir]).is_err());
    }
}
