//! `pignav`: the command line. It only wires the stages and tools together; each
//! subcommand's work lives in its crate.

mod config;
mod feed;
mod operator;
mod run;
mod stages;

use anyhow::Result;
use clap::{Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "pignav",
    version,
    about = "Navigation engine for pipeline inspection gauges"
)]
struct Cli {
    /// Only errors on stderr.
    #[arg(long, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Simulate the default scenario into a temporary folder, run the pipeline on it and
    /// print the accuracy summary.
    Demo {
        /// Scenario to simulate.
        #[arg(long, default_value = "corridor")]
        scenario: String,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Keep the folders here instead of a temporary folder.
        #[arg(long)]
        keep: Option<PathBuf>,
    },
    /// Run the navigation pipeline on a run folder.
    Run(run::RunArgs),
    /// Play a run folder's sensor streams as UDP frames to `pignav run --udp ADDR`.
    Feed(feed::FeedArgs),
    /// One stage of the pipeline as its own process (started by `pignav run`).
    #[command(hide = true)]
    Stage(run::StageArgs),
    /// Write a simulated run folder with truth.
    Simulate {
        /// Built-in scenario name (corridor, pipeline, static) or a scenario TOML file.
        #[arg(long)]
        scenario: String,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Write OUT/report.html: plots of the result folder (and errors against truth).
    Report {
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        truth: Option<PathBuf>,
    },
    /// Score a result folder against a run folder's truth; writes OUT/score.json.
    Score {
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        truth: PathBuf,
    },
}

/// Replay pace (FORMATS.md `--speed max|realtime|N`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Speed {
    Max,
    Factor(f64),
}

impl std::str::FromStr for Speed {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "max" => Ok(Speed::Max),
            "realtime" => Ok(Speed::Factor(1.0)),
            n => match n.parse::<f64>() {
                Ok(f) if f > 0.0 && f.is_finite() => Ok(Speed::Factor(f)),
                _ => Err(format!("expected max, realtime or a positive factor, got '{n}'")),
            },
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Mode {
    Processes,
    Threads,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SmootherMode {
    None,
    FixedLag,
    Full,
}

impl SmootherMode {
    /// The value as `--smoother` takes it.
    pub fn as_str(self) -> &'static str {
        match self {
            SmootherMode::None => "none",
            SmootherMode::FixedLag => "fixed-lag",
            SmootherMode::Full => "full",
        }
    }
}

fn init_logging(quiet: bool) {
    let default = if quiet { "error" } else { "warn" };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .init();
}

/// One line of a command's report on stdout. A reader that went away (`pignav score |
/// head -1`) ends the report, not the program: println! panicked on the broken pipe.
pub(crate) fn say(line: impl std::fmt::Display) -> Result<()> {
    use std::io::Write;
    match writeln!(std::io::stdout().lock(), "{line}") {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(anyhow::Error::new(e).context("stdout")),
        _ => Ok(()),
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logging(cli.quiet);
    if let Command::Stage(args) = &cli.command {
        return ExitCode::from(run::stage(args).clamp(0, 255) as u8);
    }
    match dispatch(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // One line: the innermost cause names file, line and field.
            eprintln!(
                "error: {}",
                e.chain().map(|c| c.to_string()).collect::<Vec<_>>().join(": ")
            );
            ExitCode::from(1)
        }
    }
}

fn dispatch(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Demo { scenario, seed, keep } => run::demo(&scenario, seed, keep.as_deref(), cli.quiet),
        Command::Run(args) => run::run(&args, cli.quiet),
        Command::Feed(args) => feed::feed(&args, cli.quiet),
        Command::Stage(_) => unreachable!("handled in main"),
        Command::Simulate { scenario, out, seed } => {
            let s = pignav_sim::load_scenario(&scenario)?;
            let summary = pignav_sim::simulate(&s, seed, &out)?;
            if !cli.quiet {
                say(summary)?;
            }
            Ok(())
        }
        Command::Report { out, truth } => {
            let path = pignav_report::write_report(&out, truth.as_deref())?;
            if !cli.quiet {
                say(path.display())?;
            }
            Ok(())
        }
        Command::Score { out, truth } => {
            let score = pignav_score::score(&out, &truth)?;
            score.write_json(&out.join(pignav_core::runfolder::names::SCORE))?;
            if !cli.quiet {
                say(score)?;
            }
            Ok(())
        }
    }
}
