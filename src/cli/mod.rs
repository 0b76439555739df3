//! The `alfe` command line: its arguments (clap) and what each command does. `main.rs`
//! only parses and calls [`run`].

pub mod client;
pub mod demo;
pub mod export;
pub mod ingest;
#[cfg(test)]
mod round_trip;

use std::io::IsTerminal as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::{Parser, Subcommand};

use crate::config::Config;
use crate::domain::simulator::SimulatorConfig;
use crate::domain::{Instant, Pair};
use crate::report;

const ABOUT: &str = "Attitude low-frequency error removal for multi-star-sensor satellites";

const LONG_ABOUT: &str = "\
alfe removes the attitude low-frequency error (ALFE) of a three-star-sensor Earth-observation
satellite (GF-5B-like): it calibrates the sensors' on-orbit installation, models the error
between each non-reference pair (ss12, ss13) and the reference pair (ss23) over the argument
of latitude, and serves compensated attitude to image production lines.

`alfe serve` runs the HTTP service; `ingest` and `export` are its clients; `demo` runs the
whole chain on simulated data in one process.";

const AFTER_HELP: &str = "\
Examples:
  alfe demo                                   # the whole chain on simulated data, ~2 min
  ALFE_ADMIN_TOKEN=change-me alfe serve       # SQLite in ./alfe.db, GF-5B profile
  alfe serve --config config/postgres.example.toml
  alfe simulate --hours 30 --out /tmp/gf5b
  alfe ingest --url http://127.0.0.1:8080 /tmp/gf5b
  alfe export --pair ss12 --start 2022-01-02T00:00:00Z --end 2022-01-02T01:00:00Z \\
      --step 1 --format aem --out ss12.aem

Environment: ALFE_DATABASE_URL, ALFE_LISTEN, ALFE_ADMIN_TOKEN, ALFE_INGEST_TOKEN, ALFE_READ_TOKEN override the
configuration file; ALFE_URL and ALFE_TOKEN are the defaults of the clients' --url/--token;
RUST_LOG sets the log level (logs go to stderr).";

#[derive(Debug, Parser)]
#[command(
    name = "alfe",
    version,
    about = ABOUT,
    long_about = LONG_ABOUT,
    after_help = AFTER_HELP
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

/// Where a running service is, for the client commands.
#[derive(Debug, Clone, clap::Args)]
pub struct ServiceArgs {
    /// Base URL of the service.
    #[arg(long, env = "ALFE_URL", default_value = "http://127.0.0.1:8080")]
    pub url: String,
    /// Bearer token, of the scope the command needs: read to read, ingest to send telemetry,
    /// admin for `/v1/admin`; none when empty.
    #[arg(long, env = "ALFE_TOKEN", hide_env_values = true, default_value = "")]
    pub token: String,
}

impl ServiceArgs {
    fn client(&self) -> anyhow::Result<client::Client> {
        Ok(client::Client::new(&self.url, Some(self.token.clone()))?)
    }
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the HTTP service (embedded SQLite and the shipped GF-5B profile by default).
    #[command(
        long_about = "Run the HTTP service until SIGINT/SIGTERM, then finish in-flight requests.\n\n\
            Without --config: an embedded SQLite file alfe.db in the working directory and the \
            shipped GF-5B-like profile (config/gf5b.toml). Migrations are applied at start.",
        after_help = "Examples:\n  ALFE_ADMIN_TOKEN=change-me alfe serve\n  \
            alfe serve --config config/docker.toml\n  \
            ALFE_DATABASE_URL=postgres://alfe@db/alfe ALFE_LISTEN=0.0.0.0:8080 alfe serve"
    )]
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
    #[command(after_help = "Example:\n  ALFE_DATABASE_URL=postgres://alfe@db/alfe alfe migrate")]
    Migrate {
        /// Configuration file; the shipped profile (and ALFE_DATABASE_URL) when absent.
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Copy the database to a file while the service runs (SQLite); PostgreSQL: pg_dump.
    #[command(
        long_about = "Copy an SQLite database to FILE with VACUUM INTO: a consistent snapshot, \
            taken while the service keeps serving and ingesting. Restore by serving the copy \
            (database.url = \"sqlite://FILE\"). For PostgreSQL use its own tools, which this \
            command names and does not run: pg_dump -Fc to back up, pg_restore to restore.",
        after_help = "Example:\n  alfe backup --out /backups/alfe-2022-06-01.db"
    )]
    Backup {
        /// Configuration file; the shipped profile (and ALFE_DATABASE_URL) when absent.
        #[arg(long)]
        config: Option<PathBuf>,
        /// The copy to write; it must not exist yet.
        #[arg(long)]
        out: PathBuf,
    },
    /// Simulate GF-5B-like telemetry into CONTRACT-shaped JSON batches and a matching config.
    #[command(
        long_about = "Simulate GF-5B-like telemetry: star-sensors-NNNNN.json and orbit-NNNNN.json \
            (bodies of POST /v1/telemetry/*, 10 000 samples each), alfe.toml (the matching service \
            configuration) and simulation.json (seed and span, from which the truth is regenerated).",
        after_help = "Example:\n  alfe simulate --hours 30 --out /tmp/gf5b && alfe calibrate /tmp/gf5b"
    )]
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
    #[command(after_help = "Example:\n  alfe calibrate /tmp/gf5b --calibration-hours 24")]
    Calibrate {
        /// Directory written by `alfe simulate` (or holding the same files).
        dir: PathBuf,
        /// Hours from the start used for calibration; the rest is the hold-out.
        #[arg(long, default_value_t = 24.0)]
        calibration_hours: f64,
    },
    /// Send batch files (JSON batches, CCSDS OEM) to a running service.
    #[command(
        long_about = "Send telemetry files to a running service: JSON batches (the bodies of \
            POST /v1/telemetry/star-sensors and /v1/telemetry/orbit, as `alfe simulate` writes \
            them) and CCSDS OEM files (*.oem, sent as application/ccsds-oem). A directory \
            stands for its star-sensors-*.json, orbit-*.json and *.oem files.\n\n\
            Resumable: every batch is stored all or nothing under its batch_id (an OEM's is the \
            hash of its bytes), so after an interruption run the same command again: batches \
            already stored are answered as replays, write nothing, and are counted. Connection \
            errors and 503s are retried with exponential backoff; a refusal (4xx) stops the \
            ingest and names the file.",
        after_help = "Examples:\n  alfe ingest /tmp/gf5b\n  \
            alfe ingest --url http://alfe:8080 --token \"$INGEST_TOKEN\" --concurrency 8 /data/day-*/\n  \
            alfe ingest pass-0412.oem"
    )]
    Ingest {
        #[command(flatten)]
        service: ServiceArgs,
        /// Batches in flight at once.
        #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u16).range(1..=64))]
        concurrency: u16,
        /// Tries per batch on connection errors and 502/503/504/429 (exponential backoff
        /// from 0.25 s to 10 s, or the service's Retry-After).
        #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u32).range(1..=100))]
        retries: u32,
        /// No progress bar (it is only drawn on a terminal anyway).
        #[arg(long)]
        no_progress: bool,
        /// Files or directories.
        #[arg(required = true, value_name = "PATH")]
        paths: Vec<PathBuf>,
    },
    /// Export compensated attitude from a running service (GET /v1/attitude).
    #[command(
        long_about = "Export the compensated attitude q_j2000_from_body of one pair on a regular \
            grid of epochs (start, start + step, … up to end) from a running service's stored \
            telemetry and orbit, as a CCSDS AEM, CSV or JSON. The service refuses more than its \
            max_compensation_items epochs per request, so longer grids are fetched --chunk epochs at \
            a time and joined into one file.",
        after_help = "Examples:\n  alfe export --pair ss12 --start 2022-01-02T00:00:00Z \
            --end 2022-01-02T01:00:00Z --step 1 --format aem --out ss12.aem\n  \
            alfe export --pair ss13 --start 2022-01-02T00:00:00Z --end 2022-01-02T00:10:00Z \
            --step 0.25 --format csv --out -"
    )]
    Export {
        #[command(flatten)]
        service: ServiceArgs,
        /// Star-sensor pair: ss12, ss13 (compensated) or ss23 (reference, unchanged).
        #[arg(long)]
        pair: Pair,
        /// First epoch (RFC 3339, UTC, `Z`).
        #[arg(long)]
        start: Instant,
        /// Last epoch, included when a whole number of steps from --start.
        #[arg(long)]
        end: Instant,
        /// Seconds between epochs.
        #[arg(long, default_value_t = 1.0)]
        step: f64,
        #[arg(long, value_enum, default_value_t = export::ExportFormat::Aem)]
        format: export::ExportFormat,
        /// Output file, `-` for standard output.
        #[arg(long)]
        out: PathBuf,
        /// Most epochs per request; longer grids are fetched in pieces and joined into one
        /// file (keep it at or below the service's max_compensation_items).
        #[arg(long, default_value_t = 20_000, value_parser = clap::value_parser!(u32).range(1..))]
        chunk: u32,
        /// No progress bar (it is only drawn on a terminal anyway).
        #[arg(long)]
        no_progress: bool,
    },
    /// Run the whole chain on simulated data in one process and print Tables 5–7.
    #[command(
        long_about = "Simulate --hours of telemetry, start the real service in this process on a \
            loopback port with an embedded SQLite database in a temporary directory (or \
            --data-dir), ingest the batches over HTTP, recalibrate on the first \
            --calibration-hours, compensate the hold-out and geolocate simulated check points \
            through POST /v1/accuracy. Prints the analogues of the paper's Table 5 (mode \
            differences raw / installation-calibrated / compensated) and Tables 6–7 \
            (geolocation accuracy m_x, m_y, m_xy in pixels, initial vs compensated).",
        after_help = "Examples:\n  alfe demo\n  alfe demo --hours 8           # quicker\n  \
            alfe demo --data-dir /tmp/alfe-demo --seed 11"
    )]
    Demo {
        /// Hours to simulate.
        #[arg(long, default_value_t = 27.0)]
        hours: f64,
        /// Hours calibrated on [default: 24 when --hours ≥ 26, else 3/4 of --hours].
        #[arg(long)]
        calibration_hours: Option<f64>,
        /// Simulator seed.
        #[arg(long, default_value_t = SimulatorConfig::default().seed)]
        seed: u64,
        /// Check points per pair.
        #[arg(long, default_value_t = 300)]
        check_points: usize,
        /// Keep the database and batch files here (a temporary directory, removed, otherwise).
        #[arg(long)]
        data_dir: Option<PathBuf>,
        /// Batches in flight while ingesting.
        #[arg(long, default_value_t = 4)]
        concurrency: usize,
        /// No progress bars.
        #[arg(long)]
        no_progress: bool,
    },
    /// Exit 0 when a service answers GET /healthz (the container's HEALTHCHECK).
    #[command(
        long_about = "Exit 0 when a service answers GET /healthz, 1 otherwise: the container's \
            HEALTHCHECK, so the image needs no curl. Without --url (or ALFE_URL) it asks \
            127.0.0.1 on the port of ALFE_LISTEN (8080 when unset).",
        after_help = "Examples:\n  alfe healthcheck\n  alfe healthcheck --url http://alfe:8080 --timeout 1"
    )]
    Healthcheck {
        /// Base URL of the service [default: http://127.0.0.1:<port of ALFE_LISTEN>].
        #[arg(long, env = "ALFE_URL")]
        url: Option<String>,
        /// Give up after this many seconds.
        #[arg(long, default_value_t = 3.0)]
        timeout: f64,
    },
    /// Tokens for `[[auth.tokens]]`.
    #[command(subcommand)]
    Token(TokenCommand),
}

#[derive(Debug, Subcommand)]
pub enum TokenCommand {
    /// Print the SHA-256 (hex) of a token read from standard input, for `sha256 = ".."` in
    /// `[[auth.tokens]]`: the configuration then holds no secret.
    #[command(
        after_help = "Example:\n  printf %s \"$NEW_TOKEN\" | alfe token hash\n  \
        then in alfe.toml:\n  [[auth.tokens]]\n  name = \"line-a\"\n  scope = \"read\"\n  sha256 = \"<what it printed>\""
    )]
    Hash,
}

#[derive(Debug, Subcommand)]
pub enum EopCommand {
    /// Store an IERS finals2000A file in the configured database.
    #[command(after_help = "Example:\n  alfe eop load finals2000A.all --config alfe.toml")]
    Load {
        /// An IERS finals2000A file (e.g. finals2000A.all).
        file: PathBuf,
        /// Configuration file; the shipped profile (and ALFE_DATABASE_URL) when absent.
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

/// The configuration from a file or the shipped profile, with the environment overrides
/// of CONTRACT (`ALFE_DATABASE_URL`, …) read through `env`: what `serve`, `migrate` and
/// `eop load` run with.
pub fn load_config(
    path: Option<&Path>,
    env: impl Fn(&str) -> Option<String>,
) -> anyhow::Result<Config> {
    let config = match path {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            Config::from_toml(&text).with_context(|| format!("in {}", path.display()))?
        }
        None => Config::shipped(),
    };
    config
        .with_overrides(env)
        .context("applying the ALFE_* environment overrides")
}

fn config_from_env(path: Option<&Path>) -> anyhow::Result<Config> {
    load_config(path, |key| std::env::var(key).ok())
}

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Runtime::new().context("starting the async runtime")
}

/// The loopback URL of a service listening on `listen` (`host:port`; 8080 when absent).
pub fn local_url(listen: Option<&str>) -> String {
    let port = listen
        .and_then(|l| l.rsplit(':').next())
        .and_then(|p| p.parse::<u16>().ok())
        .unwrap_or(8080);
    format!("http://127.0.0.1:{port}")
}

/// `alfe healthcheck`: a GET of `/healthz` without retries.
pub async fn healthcheck(url: &str, timeout_s: f64) -> anyhow::Result<()> {
    let timeout = std::time::Duration::from_secs_f64(timeout_s.clamp(0.1, 300.0));
    let client = client::Client::new(url, None)?.with_retry(client::RetryPolicy {
        attempts: 1,
        ..client::RetryPolicy::default()
    });
    tokio::time::timeout(
        timeout,
        client.get_json::<crate::http::ops::Health>("/healthz", &[]),
    )
    .await
    .with_context(|| format!("{url}/healthz did not answer in {timeout_s} s"))?
    .with_context(|| format!("GET {url}/healthz"))?;
    Ok(())
}

/// The log filter when `RUST_LOG` is not set: `info`, but only warnings and errors for
/// the commands whose output is a report (their progress goes to stderr too).
pub fn default_log_filter(cli: &Cli) -> &'static str {
    match cli.command {
        Command::Demo { .. } | Command::Ingest { .. } | Command::Export { .. } => "warn,sqlx=error",
        Command::Healthcheck { .. } => "error",
        _ => "info",
    }
}

/// Run a parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Serve { config } => {
            let config = config_from_env(config.as_deref())?;
            runtime()?.block_on(crate::serve::serve(config))?;
        }
        Command::Eop {
            command: EopCommand::Load { file, config },
        } => {
            let config = config_from_env(config.as_deref())?;
            let text = std::fs::read_to_string(&file)
                .with_context(|| format!("reading {}", file.display()))?;
            let table = crate::domain::eop::parse_finals2000a(&text)
                .with_context(|| format!("parsing {}", file.display()))?;
            let rows = runtime()?
                .block_on(async {
                    let store = crate::storage::connect(&config.database.url).await?;
                    store.store_eop(table.samples()).await
                })
                .with_context(|| format!("storing EOP in {}", config.database.redacted_url()))?;
            let (first, last) = table.range();
            println!("stored {rows} EOP rows, {first} to {last}");
        }
        Command::Migrate { config } => {
            let config = config_from_env(config.as_deref())?;
            let url = config.database.redacted_url();
            runtime()?.block_on(async {
                crate::storage::connect(&config.database.url)
                    .await
                    .with_context(|| format!("migrating {url}"))
            })?;
            println!("migrations applied to {url}");
        }
        Command::Backup { config, out } => {
            let config = config_from_env(config.as_deref())?;
            let url = config.database.redacted_url();
            runtime()?.block_on(async {
                crate::storage::backup(&config.database.url, &out)
                    .await
                    .with_context(|| format!("backing up {url} to {}", out.display()))
            })?;
            println!("{url} copied to {}", out.display());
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
        Command::Ingest {
            service,
            concurrency,
            retries,
            no_progress,
            paths,
        } => {
            let files = ingest::discover(&paths)?;
            let client = service.client()?.with_retry(client::RetryPolicy {
                attempts: retries,
                ..client::RetryPolicy::default()
            });
            let options = ingest::IngestOptions {
                concurrency: usize::from(concurrency),
                progress: !no_progress && std::io::stderr().is_terminal(),
            };
            let summary = runtime()?
                .block_on(ingest::ingest(&client, &files, options))
                .with_context(|| format!("ingesting into {}", service.url))?;
            println!("{summary}");
        }
        Command::Export {
            service,
            pair,
            start,
            end,
            step,
            format,
            out,
            chunk,
            no_progress,
        } => {
            let client = service.client()?;
            let request = export::ExportRequest {
                pair,
                start,
                end,
                step_s: step,
                format,
                chunk: chunk as usize,
            };
            let progress = !no_progress && std::io::stderr().is_terminal();
            let bytes =
                runtime()?.block_on(export::export_to(&client, &request, &out, progress))?;
            if out != Path::new("-") {
                eprintln!("wrote {bytes} bytes to {}", out.display());
            }
        }
        Command::Demo {
            hours,
            calibration_hours,
            seed,
            check_points,
            data_dir,
            concurrency,
            no_progress,
        } => {
            let options = demo::DemoOptions {
                hours,
                calibration_hours: calibration_hours
                    .unwrap_or_else(|| demo::DemoOptions::default_calibration_hours(hours)),
                seed,
                check_points,
                data_dir,
                concurrency: concurrency.max(1),
                progress: !no_progress && std::io::stderr().is_terminal(),
            };
            let report = runtime()?.block_on(demo::run(&options))?;
            print!("{report}");
        }
        Command::Healthcheck { url, timeout } => {
            let url =
                url.unwrap_or_else(|| local_url(std::env::var("ALFE_LISTEN").ok().as_deref()));
            runtime()?.block_on(healthcheck(&url, timeout))?;
        }
        Command::Token(TokenCommand::Hash) => {
            let mut token = String::new();
            std::io::Read::read_to_string(&mut std::io::stdin(), &mut token)
                .context("reading the token from standard input")?;
            // A trailing newline (from `echo`) is not part of the token.
            let token = token.trim_end_matches(['\n', '\r']);
            anyhow::ensure!(!token.is_empty(), "no token on standard input");
            println!("{}", crate::http::auth::token_sha256(token));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory as _;

    #[test]
    fn the_command_line_is_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn the_health_check_follows_the_listen_port() {
        assert_eq!(local_url(Some("0.0.0.0:9090")), "http://127.0.0.1:9090");
        assert_eq!(local_url(Some("[::]:8081")), "http://127.0.0.1:8081");
        assert_eq!(local_url(None), "http://127.0.0.1:8080");
    }

    #[test]
    fn environment_overrides_apply_to_a_file() {
        let config = load_config(None, |k| {
            (k == "ALFE_LISTEN").then(|| "0.0.0.0:9999".to_owned())
        })
        .unwrap();
        assert_eq!(config.server.listen, "0.0.0.0:9999");
    }
}
