//! `cargo xtask`: excavo's thin orchestrator.
//!
//! It parses arguments, resolves configs, calls one library function per stage, shows progress,
//! owns the run folders and renders reports; no algorithm lives here. Commands:
//! `reproduce-paper` (a paper end to end, or all three), `collect` (a paper's collection stage
//! alone), `merge-runs` (join shard runs), `bench` (excavo against PyTorch and
//! stable-baselines3) and `tidy` (the repository's own lint).

mod bench;
mod bench_rl;
#[cfg(test)]
mod config_bounds;
mod figures;
mod layering;
mod logging;
mod machine;
mod merge;
mod papers;
mod pipeline;
mod profile;
mod report;
mod run_dir;
mod stats;
mod tidy;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::{Parser, Subcommand};
use excavo_sim::stage::Shard;

use crate::papers::PaperName;
use crate::pipeline::{Outcome, RunOptions, Target};
use crate::profile::Profile;
use crate::run_dir::RunDir;

/// excavo's task runner.
#[derive(Debug, Parser)]
#[command(name = "cargo xtask", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// What `reproduce-paper` and `collect` share.
#[derive(Debug, clap::Args)]
struct RunArgs {
    /// `smoke` (seconds, every stage), `quick` (every table at reduced scale), `full` (the paper's
    /// scale). Default: quick for a new run, the run's own with `--run`.
    #[arg(long, value_enum)]
    profile: Option<Profile>,
    /// A TOML config replacing the built-in profile (unknown keys are errors).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override one config value, `key.path=value` (TOML value; repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Set every stage's seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Where new run folders go.
    #[arg(long, default_value = "runs")]
    runs: PathBuf,
    /// Resume (or extend) this run folder: done stages are skipped.
    #[arg(long)]
    run: Option<PathBuf>,
    /// Do only shard `i` of `N` of the first shardable stage, then stop (merge with
    /// `merge-runs`); with `--run`, of the first stage not done in it, inside the run (a stage
    /// that shards in place: finish it with `--run` alone). See docs/scale.md.
    #[arg(long, value_name = "i/N")]
    shard: Option<Shard>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Reproduce a paper (or all three) end to end: every stage, then report.md and results.json.
    ReproducePaper {
        /// Which paper (`all`: the three into one folder with one report). Optional with `--run`.
        #[arg(value_enum)]
        paper: Option<PaperArg>,
        #[command(flatten)]
        args: RunArgs,
        /// Stop after this stage (by name, e.g. `pretrain`): to run the stages a later
        /// in-place sharded one reads once, before its shards start.
        #[arg(long, value_name = "STAGE")]
        until: Option<String>,
    },
    /// Run a paper's collection stage alone (a run folder that `reproduce-paper --run` extends).
    Collect {
        /// The paper whose data to collect.
        #[arg(long, value_enum)]
        paper: PaperName,
        #[command(flatten)]
        args: RunArgs,
    },
    /// Join the run folders of the shards of one stage into one run.
    MergeRuns {
        /// The shard run folders (all `N` of them).
        #[arg(required = true)]
        shards: Vec<PathBuf>,
        /// The merged run folder (new, or the run the shards continue).
        #[arg(long)]
        into: PathBuf,
    },
    /// Check formatting, clippy, crate layering, file headers, banned attributes, manifests,
    /// unused dependencies and the architecture doc.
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
}

/// A paper, or all three.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum PaperArg {
    /// Zhu et al.: fragmented rocks, Franka + bucket.
    ZhuRocks,
    /// Egli & Hutter: the M545 hydraulic excavator.
    EgliM545,
    /// Cloud et al.: RASSOR lunar excavation.
    CloudRassor,
    /// The three papers.
    All,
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

fn main() -> ExitCode {
    let cli = Cli::parse();
    logging::init();
    let result = match cli.command {
        Command::Tidy { no_clippy } => {
            tidy::run(&project_root(), tidy::Options { clippy: !no_clippy, machete: true })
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
        Command::ReproducePaper { paper, args, until } => reproduce(paper, args, until.as_deref()),
        Command::Collect { paper, args } => {
            reproduce(Some(paper_arg(paper)), args, Some("collect"))
        }
        Command::MergeRuns { shards, into } => merge::merge_runs(&shards, &into).map(|dir| {
            println!("merged into {}", dir.display());
            println!("continue with: cargo xtask reproduce-paper --run {}", dir.display());
        }),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

fn paper_arg(p: PaperName) -> PaperArg {
    match p {
        PaperName::ZhuRocks => PaperArg::ZhuRocks,
        PaperName::EgliM545 => PaperArg::EgliM545,
        PaperName::CloudRassor => PaperArg::CloudRassor,
    }
}

/// The marker file of a folder holding all three papers' runs.
const ALL_MARKER: &str = "all.toml";

/// `reproduce-paper` (and `collect`, which stops after the collection stage).
fn reproduce(paper: Option<PaperArg>, args: RunArgs, until: Option<&str>) -> anyhow::Result<()> {
    let opts = RunOptions {
        profile: args.profile,
        config_file: args.config.clone(),
        sets: args.sets.clone(),
        seed: args.seed,
        shard: args.shard,
        until: until.map(str::to_string),
    };
    // Which paper(s), and where.
    let (paper, target) = match &args.run {
        Some(dir) => {
            let found = if dir.join(ALL_MARKER).exists() {
                PaperArg::All
            } else {
                let (header, _) = pipeline::read_run_file(dir)?;
                let name = PaperName::from_name(&header.paper).ok_or_else(|| {
                    anyhow::anyhow!("{}: unknown paper `{}`", dir.display(), header.paper)
                })?;
                paper_arg(name)
            };
            if let Some(p) = paper
                && p != found
            {
                bail!("{} holds a {:?} run, not {p:?}", dir.display(), found);
            }
            (found, Target::At(dir.clone()))
        }
        None => (
            paper.ok_or_else(|| {
                anyhow::anyhow!("name a paper (or `all`), or resume one with --run")
            })?,
            Target::New(args.runs.clone()),
        ),
    };
    let one = |p: PaperName, target: Target| -> anyhow::Result<Outcome> {
        crate::with_paper!(p, P => pipeline::run_paper::<P>(target, &opts))
    };
    let outcome = match paper {
        PaperArg::All => return reproduce_all(target, &opts),
        PaperArg::ZhuRocks => one(PaperName::ZhuRocks, target)?,
        PaperArg::EgliM545 => one(PaperName::EgliM545, target)?,
        PaperArg::CloudRassor => one(PaperName::CloudRassor, target)?,
    };
    print_outcome(&outcome);
    Ok(())
}

fn print_outcome(o: &Outcome) {
    println!("run folder: {}", o.root.display());
    if !o.ran.is_empty() {
        println!("  stages run: {}", o.ran.join(", "));
    }
    if !o.skipped.is_empty() {
        println!("  stages already done: {}", o.skipped.join(", "));
    }
    if o.section.is_some() {
        println!("  report: {}", o.root.join("report.md").display());
    }
}

/// `reproduce-paper all`: each paper into `<folder>/<paper>/`, then one report over the three.
fn reproduce_all(target: Target, opts: &RunOptions) -> anyhow::Result<()> {
    if opts.shard.is_some() || opts.config_file.is_some() || !opts.sets.is_empty() {
        bail!(
            "`all` takes no --shard, --config or --set (they name one paper's keys); run that paper alone"
        );
    }
    let (run, profile) = match target {
        Target::New(runs) => {
            let profile = opts.profile.unwrap_or(Profile::Quick);
            let run = RunDir::create(&runs, "all", profile.name())?;
            let marker = toml::to_string(&serde_json::json!({
                "format": pipeline::RUN_FORMAT,
                "profile": profile,
            }))?;
            run.write(ALL_MARKER, marker.as_bytes())?;
            (run, profile)
        }
        Target::At(dir) => {
            let text = std::fs::read_to_string(dir.join(ALL_MARKER))
                .with_context(|| format!("reading {}/{ALL_MARKER}", dir.display()))?;
            #[derive(serde::Deserialize)]
            #[serde(deny_unknown_fields)]
            struct Marker {
                format: u32,
                profile: Profile,
            }
            let marker: Marker = toml::from_str(&text)
                .with_context(|| format!("parsing {}/{ALL_MARKER}", dir.display()))?;
            if marker.format != pipeline::RUN_FORMAT {
                bail!(
                    "{} was written by an incompatible excavo (run format {})",
                    dir.display(),
                    marker.format
                );
            }
            if let Some(p) = opts.profile
                && p != marker.profile
            {
                bail!(
                    "{} is a {} run; --profile {} does not apply",
                    dir.display(),
                    marker.profile.name(),
                    p.name()
                );
            }
            (RunDir::open(&dir)?, marker.profile)
        }
    };
    let mut rendered = Vec::new();
    let paper_opts = RunOptions { profile: Some(profile), ..opts.clone() };
    for paper in PaperName::ALL {
        let dir = run.root.join(paper.name());
        let outcome = crate::with_paper!(paper, P => pipeline::run_paper::<P>(Target::At(dir.clone()), &paper_opts))?;
        print_outcome(&outcome);
        let results = report::read_results(&dir.join("results.json"))?;
        let section =
            outcome.section.ok_or_else(|| anyhow::anyhow!("{} did not finish", paper.name()))?;
        let timing = std::fs::read_to_string(dir.join("report.md"))?
            .split_once("### Timing\n\n")
            .map(|(_, t)| t.to_string())
            .unwrap_or_default();
        let title = crate::with_paper!(paper, P => <P as pipeline::Paper>::TITLE).to_string();
        rendered.push(report::Rendered {
            paper: paper.name().into(),
            section,
            title,
            timing,
            results,
        });
    }
    crate::logging::set_run_log(None)?;
    let commit = rendered
        .first()
        .and_then(|r| r.results["commit"].as_str())
        .unwrap_or("unknown")
        .to_string();
    report::write_all(&run, profile.name(), &commit, &rendered)?;
    println!("report over all papers: {}", run.root.join("report.md").display());
    Ok(())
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
