//! `alfe export`: compensated attitude from a running service (`GET /v1/attitude`) to a
//! file, as a CCSDS AEM, CSV or JSON.

use std::path::Path;

use anyhow::Context;
use reqwest::Method;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use super::client::Client;
use crate::ccsds::{AEM_MEDIA_TYPE, Aem};
use crate::domain::{Instant, Pair};

/// The representations of `GET /v1/attitude`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ExportFormat {
    /// CCSDS Attitude Ephemeris Message (KVN), quaternions in EME2000.
    Aem,
    /// One row per epoch: compensated and initial quaternion, LFE, model version.
    Csv,
    /// `{"results": [..]}` in the shape of `POST /v1/attitude/compensate`.
    Json,
}

impl ExportFormat {
    pub fn media_type(self) -> &'static str {
        match self {
            Self::Aem => AEM_MEDIA_TYPE,
            Self::Csv => "text/csv",
            Self::Json => "application/json",
        }
    }
}

/// What to export.
#[derive(Debug, Clone, Copy)]
pub struct ExportRequest {
    pub pair: Pair,
    pub start: Instant,
    pub end: Instant,
    pub step_s: f64,
    pub format: ExportFormat,
    /// Most epochs per request: longer grids are fetched in pieces and joined (the service
    /// refuses more than its `max_compensation_items` in one).
    pub chunk: usize,
}

/// The grid `start, start + step, …, ≤ end` as request pieces `(first, last)` of at most
/// `chunk` epochs each, on the same nanosecond grid the service computes.
fn pieces(request: &ExportRequest) -> anyhow::Result<Vec<(Instant, Instant)>> {
    anyhow::ensure!(
        request.step_s.is_finite() && request.step_s >= 1e-9,
        "--step must be a positive number of seconds"
    );
    anyhow::ensure!(request.end >= request.start, "--end is before --start");
    let step_ns = (request.step_s * 1e9).round() as i128;
    let span = i128::from(request.end.tai_nanos()) - i128::from(request.start.tai_nanos());
    let count = span / step_ns + 1;
    let chunk = request.chunk.max(1) as i128;
    let at = |k: i128| {
        Instant::from_tai_nanos(
            request.start.tai_nanos() + i64::try_from(k * step_ns).unwrap_or(i64::MAX),
        )
    };
    Ok((0..(count + chunk - 1) / chunk)
        .map(|i| (at(i * chunk), at(((i + 1) * chunk).min(count) - 1)))
        .collect())
}

async fn fetch(
    client: &Client,
    request: &ExportRequest,
    (start, end): (Instant, Instant),
) -> anyhow::Result<bytes::Bytes> {
    let query = [
        ("pair", request.pair.as_str().to_owned()),
        ("start", start.to_string()),
        ("end", end.to_string()),
        ("step_s", request.step_s.to_string()),
    ];
    let answer = client
        .send(
            Method::GET,
            "/v1/attitude",
            &query,
            None,
            Some(request.format.media_type()),
            None,
        )
        .await
        .with_context(|| {
            format!(
                "GET {}/v1/attitude for {} from {start} to {end} every {} s",
                client.base(),
                request.pair,
                request.step_s
            )
        })?;
    Ok(answer.body)
}

/// `{"results": [..]}`, the envelope of `CompensationBatchDto`. Its items are passed
/// through, never read, so they stay the JSON the service wrote rather than being parsed
/// into `CompensationResultDto`s and written again.
#[derive(serde::Serialize, serde::Deserialize)]
struct JsonExport {
    results: Vec<serde_json::Value>,
}

/// Join the pieces of one export into one document of the format.
fn join(format: ExportFormat, parts: Vec<bytes::Bytes>) -> anyhow::Result<Vec<u8>> {
    match format {
        ExportFormat::Csv => {
            let mut out = Vec::new();
            for (i, part) in parts.iter().enumerate() {
                let body = if i == 0 {
                    &part[..]
                } else {
                    // Every piece repeats the header line.
                    let newline = part
                        .iter()
                        .position(|&b| b == b'\n')
                        .map_or(part.len(), |p| p + 1);
                    &part[newline..]
                };
                out.extend_from_slice(body);
            }
            Ok(out)
        }
        ExportFormat::Json => {
            let mut results = Vec::new();
            for part in &parts {
                let page: JsonExport =
                    serde_json::from_slice(part).context("the service's JSON export")?;
                results.extend(page.results);
            }
            Ok(serde_json::to_vec(&JsonExport { results })?)
        }
        ExportFormat::Aem => {
            let mut joined: Option<Aem> = None;
            let mut versions: Vec<String> = Vec::new();
            for part in &parts {
                let text = std::str::from_utf8(part).context("the service's AEM")?;
                let aem = Aem::parse(text).context("parsing the service's AEM")?;
                for segment in &aem.segments {
                    for c in &segment.comments {
                        if let Some(v) = c.strip_prefix(MODEL_VERSIONS) {
                            versions.extend(v.split(", ").map(str::to_owned));
                        }
                    }
                }
                match &mut joined {
                    None => joined = Some(aem),
                    Some(j) => {
                        for segment in aem.segments {
                            j.segments[0].attitudes.extend(segment.attitudes);
                        }
                    }
                }
            }
            let mut aem = joined.context("nothing exported")?;
            versions.sort_unstable();
            versions.dedup();
            if versions.len() > 1 {
                versions.retain(|v| !v.starts_with("none"));
            }
            for c in &mut aem.segments[0].comments {
                if c.starts_with(MODEL_VERSIONS) {
                    *c = format!("{MODEL_VERSIONS}{}", versions.join(", "));
                }
            }
            Ok(aem.to_kvn().into_bytes())
        }
    }
}

/// The AEM comment naming the model versions used (see `http::export`).
const MODEL_VERSIONS: &str = "Model versions: ";

/// The exported document's bytes (one request, or several joined).
pub async fn export(
    client: &Client,
    request: &ExportRequest,
    progress: bool,
) -> anyhow::Result<Vec<u8>> {
    let pieces = pieces(request)?;
    if let [piece] = pieces[..] {
        return Ok(fetch(client, request, piece).await?.to_vec());
    }
    let bar = if progress {
        let bar =
            ProgressBar::with_draw_target(Some(pieces.len() as u64), ProgressDrawTarget::stderr());
        bar.set_style(
            ProgressStyle::with_template(
                "{spinner} export [{bar:30}] {pos}/{len} requests (eta {eta})",
            )
            .expect("a valid template")
            .progress_chars("=> "),
        );
        bar
    } else {
        ProgressBar::hidden()
    };
    let mut parts = Vec::with_capacity(pieces.len());
    for piece in pieces {
        parts.push(fetch(client, request, piece).await?);
        bar.inc(1);
    }
    bar.finish_and_clear();
    join(request.format, parts)
}

/// Export into `out` (`-` for standard output); the bytes written.
pub async fn export_to(
    client: &Client,
    request: &ExportRequest,
    out: &Path,
    progress: bool,
) -> anyhow::Result<usize> {
    let body = export(client, request, progress).await?;
    if out == Path::new("-") {
        use std::io::Write as _;
        std::io::stdout()
            .write_all(&body)
            .context("writing to standard output")?;
    } else {
        std::fs::write(out, &body).with_context(|| format!("writing {}", out.display()))?;
    }
    Ok(body.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(start: &str, end: &str, step_s: f64, chunk: usize) -> ExportRequest {
        ExportRequest {
            pair: Pair::Ss12,
            start: start.parse().unwrap(),
            end: end.parse().unwrap(),
            step_s,
            format: ExportFormat::Csv,
            chunk,
        }
    }

    #[test]
    fn long_grids_are_cut_into_pieces_on_the_same_grid() {
        let r = request("2022-01-01T00:00:00Z", "2022-01-01T00:00:10Z", 1.0, 4);
        let p = pieces(&r).unwrap();
        let text: Vec<(String, String)> = p
            .iter()
            .map(|(a, b)| (a.to_string(), b.to_string()))
            .collect();
        assert_eq!(
            text,
            [
                ("2022-01-01T00:00:00Z".into(), "2022-01-01T00:00:03Z".into()),
                ("2022-01-01T00:00:04Z".into(), "2022-01-01T00:00:07Z".into()),
                ("2022-01-01T00:00:08Z".into(), "2022-01-01T00:00:10Z".into()),
            ]
        );
        let r = request("2022-01-01T00:00:00Z", "2022-01-01T00:00:00.9Z", 0.25, 100);
        assert_eq!(pieces(&r).unwrap().len(), 1);
        assert!(
            pieces(&request(
                "2022-01-01T00:00:01Z",
                "2022-01-01T00:00:00Z",
                1.0,
                4
            ))
            .is_err()
        );
        assert!(
            pieces(&request(
                "2022-01-01T00:00:00Z",
                "2022-01-01T00:00:01Z",
                0.0,
                4
            ))
            .is_err()
        );
    }

    #[test]
    fn csv_and_json_pieces_join_into_one_document() {
        let csv = join(
            ExportFormat::Csv,
            vec!["t,pair\na,ss12\n".into(), "t,pair\nb,ss12\n".into()],
        )
        .unwrap();
        assert_eq!(String::from_utf8(csv).unwrap(), "t,pair\na,ss12\nb,ss12\n");
        let json = join(
            ExportFormat::Json,
            vec![r#"{"results":[1]}"#.into(), r#"{"results":[2,3]}"#.into()],
        )
        .unwrap();
        assert_eq!(String::from_utf8(json).unwrap(), r#"{"results":[1,2,3]}"#);
    }
}
