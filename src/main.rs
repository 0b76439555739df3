//! The `alfe` command line: a thin shell over the library.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand};

use alfe::domain::Instant;
use alfe::domain::simulator::SimulatorConfig;
use alfe::report;

#[derive(Debug, Parser)]
#[command(
    version,
    about = "Attitude low-frequency error removal for multi-star-sensor satellites"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the HTTP service (embedded SQLite and the shipped GF-5B profile by default).
    Serve {
        /// Configuration file (TOML, CONTRACT.md); the shipped profile when absent.
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Earth orientation parameters.
    Eop {
        #[command(subcommand)]
        command: EopCommand,
    },
    /// Apply the database migrations and exit.
    Migrate {
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Simulate GF-5B-like telemetry into CONTRACT-shaped JSON batches and a matching config.
    Simulate {
        /// First epoch (RFC 3339, UTC, `Z`).
        #[arg(long, default_value = "2022-01-01T00:00:00Z")]
        start: Instant,
        /// Hours of telemetry.
        #[arg(long, default_value_t = 24.0)]
        hours: f64,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// Random seed (the same seed gives the same files).
        #[arg(long, default_value_t = SimulatorConfig::default().seed)]
        seed: u64,
    },
    /// Calibrate offline from a directory of batches and print the report (Tables 3–5).
    Calibrate {
        /// Directory written by `alfe simulate` (or holding the same files).
        dir: PathBuf,
        /// Hours from the start used for calibration; the rest is the hold-out.
        #[arg(long, default_value_t = 24.0)]
        calibration_hours: f64,
    },
}

/// The configuration from a file or the shipped profile, with environment overrides.
fn load_config(path: Option<&std::path::Path>) -> anyhow::Result<alfe::config::Config> {
    let config = match path {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            alfe::config::Config::from_toml(&text)
                .with_context(|| format!("in {}", path.display()))?
        }
        None => alfe::config::Config::shipped(),
    };
    Ok(config.with_overrides(|key| std::env::var(key).ok())?)
}

#[derive(Debug, Subcommand)]
enum EopCommand {
    /// Store an IERS finals2000A file in the configured database.
    Load {
        file: PathBuf,
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match Cli::parse().command {
        Command::Serve { config } => {
            let config = load_config(config.as_deref())?;
            tokio::runtime::Runtime::new()
                .context("starting the async runtime")?
                .block_on(alfe::serve::serve(config))?;
        }
        Command::Eop {
            command: EopCommand::Load { file, config },
        } => {
            let config = load_config(config.as_deref())?;
            let text = std::fs::read_to_string(&file)
                .with_context(|| format!("reading {}", file.display()))?;
            let table = alfe::domain::eop::parse_finals2000a(&text)
                .with_context(|| format!("parsing {}", file.display()))?;
            let rows = tokio::runtime::Runtime::new()
                .context("starting the async runtime")?
                .block_on(async {
                    let store = alfe::storage::connect(&config.database.url).await?;
                    store.store_eop(table.samples()).await
                })
                .with_context(|| {
                    format!(
                        "storing EOP in {}",
                        alfe::serve::redact(&config.database.url)
                    )
                })?;
            let (first, last) = table.range();
            println!("stored {rows} EOP rows, {first} to {last}");
        }
        Command::Migrate { config } => {
            let config = load_config(config.as_deref())?;
            tokio::runtime::Runtime::new()
                .context("starting the async runtime")?
                .block_on(async {
                    alfe::storage::connect(&config.database.url)
                        .await
                        .with_context(|| format!("migrating {}", config.database.url))
                })?;
            println!("migrations applied to {}", config.database.url);
        }
        Command::Simulate {
            start,
            hours,
            out,
            seed,
        } => {
            anyhow::ensure!(hours > 0.0 && hours.is_finite(), "--hours must be positive");
            let config = SimulatorConfig {
                seed,
                ..SimulatorConfig::default()
            };
            let summary = report::simulate_to_dir(&out, start, hours, config)
                .with_context(|| format!("simulating into {}", out.display()))?;
            println!("{summary}");
        }
        Command::Calibrate {
            dir,
            calibration_hours,
        } => {
            let report = report::offline_report(&dir, calibration_hours)
                .with_context(|| format!("calibrating {}", dir.display()))?;
            print!("{report}");
        }
    }
    Ok(())
}
