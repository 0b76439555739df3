//! Directories of CONTRACT-shaped JSON batches, as `alfe simulate` writes them and
//! `alfe calibrate` / `alfe ingest` read them.
//!
//! Layout: `star-sensors-NNNNN.json` and `orbit-NNNNN.json` (bodies of
//! `POST /v1/telemetry/star-sensors` and `/v1/telemetry/orbit`), `alfe.toml` (the
//! service configuration for this satellite) and, from the simulator, `simulation.json`.

use std::fs::{self, File};
use std::io::{BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::domain::control_points::ControlPoint;
use crate::domain::{OrbitSample, StarSample};
use crate::wire::{
    ControlPointBatchDto, ControlPointDto, OrbitBatchDto, OrbitSampleDto, StarBatchDto,
    StarSampleDto, parse_orbit_samples, parse_star_samples,
};

/// Samples per batch file: the size the service ingests best.
pub const BATCH_SIZE: usize = 10_000;

pub const STAR_PREFIX: &str = "star-sensors-";
pub const ORBIT_PREFIX: &str = "orbit-";
/// `control-points-NNNNN.json`: bodies of `POST /v1/control-points`.
pub const CONTROL_POINTS_PREFIX: &str = "control-points-";

pub fn write_json(path: &Path, value: &impl Serialize) -> anyhow::Result<()> {
    let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut out = BufWriter::new(file);
    serde_json::to_writer(&mut out, value)
        .with_context(|| format!("writing {}", path.display()))?;
    out.flush()
        .with_context(|| format!("writing {}", path.display()))
}

pub fn read_json<T: DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    let file = File::open(path).with_context(|| format!("opening {}", path.display()))?;
    serde_json::from_reader(BufReader::new(file))
        .with_context(|| format!("parsing {}", path.display()))
}

/// Write samples as numbered batch files; batch ids are `<tag>-<prefix>NNNNN`.
pub fn write_batches(
    dir: &Path,
    tag: &str,
    star_samples: &[StarSample],
    orbit_samples: &[OrbitSample],
) -> anyhow::Result<usize> {
    fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut files = 0;
    for (k, chunk) in star_samples.chunks(BATCH_SIZE).enumerate() {
        let name = format!("{STAR_PREFIX}{:05}", k + 1);
        let batch = StarBatchDto {
            batch_id: format!("{tag}-{name}"),
            samples: chunk.iter().map(StarSampleDto::from).collect(),
        };
        write_json(&dir.join(format!("{name}.json")), &batch)?;
        files += 1;
    }
    for (k, chunk) in orbit_samples.chunks(BATCH_SIZE).enumerate() {
        let name = format!("{ORBIT_PREFIX}{:05}", k + 1);
        let batch = OrbitBatchDto {
            batch_id: format!("{tag}-{name}"),
            frame: "J2000".into(),
            samples: chunk.iter().map(OrbitSampleDto::from).collect(),
        };
        write_json(&dir.join(format!("{name}.json")), &batch)?;
        files += 1;
    }
    Ok(files)
}

/// Write control points as numbered batch files (`control-points-NNNNN.json`, one per
/// day's worth at most [`BATCH_SIZE`] points); batch ids are `<tag>-control-points-NNNNN`.
pub fn write_control_point_batches(
    dir: &Path,
    tag: &str,
    points: &[ControlPoint],
) -> anyhow::Result<usize> {
    fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut files = 0;
    for (k, chunk) in points.chunks(BATCH_SIZE).enumerate() {
        let name = format!("{CONTROL_POINTS_PREFIX}{:05}", k + 1);
        let batch = ControlPointBatchDto {
            batch_id: format!("{tag}-{name}"),
            points: chunk.iter().map(ControlPointDto::from).collect(),
        };
        write_json(&dir.join(format!("{name}.json")), &batch)?;
        files += 1;
    }
    Ok(files)
}

/// Batch files with a prefix, in name order.
pub fn batch_files(dir: &Path, prefix: &str) -> anyhow::Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension().is_some_and(|e| e == "json")
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with(prefix))
        })
        .collect();
    files.sort();
    Ok(files)
}

/// Every sample of a directory's batches, validated as the service would.
pub fn read_batches(dir: &Path) -> anyhow::Result<(Vec<StarSample>, Vec<OrbitSample>)> {
    let mut star = Vec::new();
    for path in batch_files(dir, STAR_PREFIX)? {
        let batch: StarBatchDto = read_json(&path)?;
        match parse_star_samples(&batch.samples) {
            Ok(samples) => star.extend(samples),
            Err(errors) => bail!(
                "{}: {} bad samples, first: {:?}",
                path.display(),
                errors.len(),
                errors[0]
            ),
        }
    }
    let mut orbit = Vec::new();
    for path in batch_files(dir, ORBIT_PREFIX)? {
        let batch: OrbitBatchDto = read_json(&path)?;
        if batch.frame != "J2000" {
            bail!(
                "{}: only J2000 orbit files can be read offline, got {}",
                path.display(),
                batch.frame
            );
        }
        match parse_orbit_samples(&batch.samples) {
            Ok(samples) => orbit.extend(samples),
            Err(errors) => bail!(
                "{}: {} bad samples, first: {:?}",
                path.display(),
                errors.len(),
                errors[0]
            ),
        }
    }
    if star.is_empty() || orbit.is_empty() {
        bail!("{} holds no star-sensor or no orbit batches", dir.display());
    }
    Ok((star, orbit))
}
