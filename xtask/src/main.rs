//! `cargo xtask`: excavo's thin orchestrator.
//!
//! It parses arguments, calls library functions and shows results; no algorithm lives here. Today it
//! provides `tidy` (the repository's own lint), `collect` (egli-m545, zhu-rocks), `bench nn`
//! (excavo-nn against PyTorch), `bench plan` (planner decisions against PyTorch) and `bench rl` (excavo-rl's proofs, and its speed against
//! stable-baselines3); `train`, `eval` and `reproduce-paper` arrive with the issues that
//! build their stages.

mod bench;
mod bench_rl;
mod collect;
mod collect_rocks;
mod layering;
mod run_dir;
mod tidy;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// excavo's task runner.
#[derive(Debug, Parser)]
#[command(name = "cargo xtask", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Check formatting, clippy, crate layering, file headers, banned attributes, manifests and
    /// the architecture doc.
    Tidy {
        /// Skip `cargo clippy` (the slowest check; `cargo test` runs tidy this way).
        #[arg(long)]
        no_clippy: bool,
    },
    /// Benchmarks measured side by side with their baselines (`nn`, `plan`: vs PyTorch; `rl`:
    /// vs stable-baselines3).
    Bench {
        /// What to benchmark.
        #[arg(value_enum)]
        suite: BenchSuite,
        /// Only these scenarios (default: all).
        #[arg(long)]
        scenario: Vec<String>,
        /// Skip the slow scenarios (nn: the training epoch; rl: the proofs).
        #[arg(long)]
        quick: bool,
        /// Where the results folder goes.
        #[arg(long, default_value = "runs")]
        runs: PathBuf,
    },
    /// Record a paper's dataset from its simulator into `runs/<paper>-<profile>-<timestamp>/`.
    Collect {
        /// The paper whose data to collect.
        #[arg(long, value_enum)]
        paper: Paper,
        /// `smoke` (seconds), `quick` (minutes) or `full` (the paper's scale).
        #[arg(long, default_value = "quick")]
        profile: String,
        /// Override the profile's seed.
        #[arg(long)]
        seed: Option<u64>,
        /// A TOML config replacing the built-in profile (unknown keys are errors).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Where run folders go.
        #[arg(long, default_value = "runs")]
        runs: PathBuf,
    },
}

/// Benchmark suites.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum BenchSuite {
    /// excavo-nn against PyTorch (planner batch, actuator MLP step, seq2seq training epoch).
    Nn,
    /// excavo-plan's decisions (brute force k = 5, random shooting and MCTS at k = 7) against
    /// PyTorch evaluating as many sequences in one batch.
    Plan,
    /// excavo-rl's proofs (DQN on CartPole, TRPO on Pendulum) and its speed against
    /// stable-baselines3.
    Rl,
}

/// The three reproduced papers.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum Paper {
    /// Zhu et al.: fragmented rocks, Franka + bucket.
    ZhuRocks,
    /// Egli & Hutter: the M545 hydraulic excavator.
    EgliM545,
    /// Cloud et al.: RASSOR lunar excavation.
    CloudRassor,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let result = match cli.command {
        Command::Tidy { no_clippy } => {
            tidy::run(&project_root(), tidy::Options { clippy: !no_clippy })
        }
        Command::Bench { suite: BenchSuite::Nn, scenario, quick, runs } => {
            bench::compare(&project_root(), &runs, &bench::NN, &scenario, quick)
        }
        Command::Bench { suite: BenchSuite::Plan, scenario, quick, runs } => {
            bench::compare(&project_root(), &runs, &bench::PLAN, &scenario, quick)
        }
        Command::Bench { suite: BenchSuite::Rl, quick, runs, .. } => {
            bench_rl::rl(&project_root(), &runs, quick)
        }
        Command::Collect { paper, profile, seed, config, runs } => {
            run_collect(paper, &profile, seed, config.as_deref(), &runs)
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

fn run_collect(
    paper: Paper,
    profile: &str,
    seed: Option<u64>,
    config: Option<&Path>,
    runs: &Path,
) -> anyhow::Result<()> {
    match paper {
        Paper::EgliM545 => {
            let mut config = collect::load_config(config, profile)?;
            if let Some(seed) = seed {
                config.seed = seed;
            }
            let report = collect::egli_m545(runs, profile, config)?;
            println!("{}", serde_json::to_string_pretty(&report)?);
            Ok(())
        }
        Paper::ZhuRocks => {
            let mut config = match config {
                Some(path) => collect::load_toml(path)?,
                None => collect_rocks::ZhuCollectConfig::profile(profile)?,
            };
            if let Some(seed) = seed {
                config.seed = seed;
            }
            let report = collect_rocks::zhu_rocks(runs, profile, config)?;
            println!("{}", serde_json::to_string_pretty(&report)?);
            Ok(())
        }
        Paper::CloudRassor => anyhow::bail!(
            "collection for {paper:?} arrives with its pipeline (the regolith task environments)"
        ),
    }
}

/// The workspace root: the parent of this crate's manifest folder.
pub(crate) fn project_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .nth(1)
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

/// The cargo that runs us (as cargo-xtask recommends), falling back to the one on PATH.
pub(crate) fn cargo() -> String {
    std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_string())
}

/// A progress bar over `len` items drawn with indicatif's `template` (its default style if the
/// template does not parse).
pub(crate) fn progress_bar(len: u64, template: &str) -> indicatif::ProgressBar {
    indicatif::ProgressBar::new(len).with_style(
        indicatif::ProgressStyle::with_template(template)
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    )
}
