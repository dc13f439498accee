//! `cargo xtask bench rl`: excavo-rl's proofs on known problems, and its speed against
//! stable-baselines3 / sb3-contrib with the same hyper-parameters on this machine.
//!
//! Full: DQN (the zoo's CartPole settings) and TRPO (sb3-contrib's defaults on Pendulum) for
//! seeds 0, 1, 2 at 100,000 / 200,000 steps, checked against the bars (a best
//! evaluation of at least 475; a mean return of the last 100 training episodes above -200); DQN
//! with cloud-rassor's Table 2 preset on CartPole, reported; and seed 0 of each scenario run by
//! stable-baselines3 right after excavo's, when a Python with it is available
//! (`EXCAVO_TORCH_PYTHON`). `--quick`: the side-by-side timing only, at 20,480 steps. Writes
//! `runs/bench-rl-<profile>-<timestamp>/results.json`.

use std::path::Path;
use std::process::Command;

use anyhow::bail;
use serde::{Deserialize, Serialize};

use crate::bench::{build_example, python_with, run_json};
use crate::run_dir::RunDir;

/// One training run, as both programs print it.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct RunResult {
    #[serde(rename = "impl")]
    implementation: String,
    scenario: String,
    preset: String,
    seed: u64,
    steps: u64,
    wall_s: f64,
    steps_per_s: f64,
    final_return: Option<f64>,
    best_eval: Option<f64>,
    final_eval: Option<f64>,
}

/// A planned run.
struct Job {
    scenario: &'static str,
    preset: &'static str,
    seed: u64,
    steps: u64,
    /// Also run stable-baselines3 on it.
    baseline: bool,
    /// The bar the run must clear, if it is a proof.
    bar: Option<Bar>,
}

#[derive(Clone, Copy)]
enum Bar {
    BestEvalAtLeast(f64),
    FinalReturnAbove(f64),
}

fn plan(quick: bool) -> Vec<Job> {
    let job = |scenario, preset, seed, steps, baseline, bar| Job {
        scenario,
        preset,
        seed,
        steps,
        baseline,
        bar,
    };
    if quick {
        return vec![
            job("dqn-cartpole", "cloud-rassor", 0, 20_480, true, None),
            job("trpo-pendulum", "sb3-default", 0, 20_480, true, None),
        ];
    }
    let mut jobs = Vec::new();
    for seed in 0..3 {
        jobs.push(job(
            "dqn-cartpole",
            "zoo",
            seed,
            100_000,
            seed == 0,
            Some(Bar::BestEvalAtLeast(475.0)),
        ));
    }
    for seed in 0..3 {
        jobs.push(job(
            "trpo-pendulum",
            "sb3-default",
            seed,
            200_000,
            seed == 0,
            Some(Bar::FinalReturnAbove(-200.0)),
        ));
    }
    for seed in 0..3 {
        jobs.push(job("dqn-cartpole", "cloud-rassor", seed, 100_000, seed == 0, None));
    }
    jobs
}

fn command(program: &Path, prefix: &[&Path], job: &Job) -> Command {
    let mut cmd = Command::new(program);
    cmd.args(prefix).args([
        job.scenario,
        "--preset",
        job.preset,
        "--seed",
        &job.seed.to_string(),
        "--steps",
        &job.steps.to_string(),
    ]);
    cmd
}

fn passes(bar: Bar, r: &RunResult) -> bool {
    match bar {
        Bar::BestEvalAtLeast(v) => r.best_eval.is_some_and(|b| b >= v),
        Bar::FinalReturnAbove(v) => r.final_return.is_some_and(|f| f > v),
    }
}

/// Runs the suite.
pub(crate) fn rl(root: &Path, runs: &Path, quick: bool) -> anyhow::Result<()> {
    let exe = build_example(root, "excavo-rl", "rl_bench")?;
    let python = python_with("stable_baselines3, sb3_contrib");
    if python.is_none() {
        eprintln!("note: no Python with stable-baselines3 (set EXCAVO_TORCH_PYTHON); excavo only");
    }
    let script = root.join("crates/excavo-rl/benches/sb3_bench.py");
    let jobs = plan(quick);
    let bar = crate::progress_bar(jobs.len() as u64, "{bar:30} {pos}/{len} {msg}");
    let mut results = Vec::new();
    let mut failures = Vec::new();
    println!(
        "{:<14} {:<13} {:>4} {:>8} {:>10} {:>10} {:>8} {:>10} {:>10} {:>9}",
        "scenario",
        "preset",
        "seed",
        "steps",
        "excavo/s",
        "sb3/s",
        "speedup",
        "excavo ret",
        "sb3 ret",
        "best eval"
    );
    for job in &jobs {
        bar.set_message(format!("{} {} seed {}", job.scenario, job.preset, job.seed));
        let ours: RunResult = run_json(command(&exe, &[], job))?;
        let theirs: Option<RunResult> = match (&python, job.baseline) {
            (Some(py), true) => Some(run_json(command(Path::new(py), &[&script], job))?),
            _ => None,
        };
        bar.inc(1);
        let fmt = |v: Option<f64>, p: usize| v.map_or("-".to_string(), |v| format!("{v:.p$}"));
        let sb3_rate = theirs.as_ref().map(|t| t.steps_per_s);
        bar.suspend(|| {
            println!(
                "{:<14} {:<13} {:>4} {:>8} {:>10.0} {:>10} {:>8} {:>10} {:>10} {:>9}",
                job.scenario,
                job.preset,
                job.seed,
                job.steps,
                ours.steps_per_s,
                fmt(sb3_rate, 0),
                fmt(sb3_rate.map(|s| ours.steps_per_s / s), 1),
                fmt(ours.final_return, 1),
                fmt(theirs.as_ref().and_then(|t| t.final_return), 1),
                fmt(ours.best_eval, 1),
            )
        });
        if job.bar.is_some_and(|b| !passes(b, &ours)) {
            failures.push(format!("{} {} seed {}", job.scenario, job.preset, job.seed));
        }
        results.push(ours);
        results.extend(theirs);
    }
    bar.finish_and_clear();
    let run = RunDir::create(runs, "bench-rl", if quick { "quick" } else { "full" })?;
    let path = run.write("results.json", serde_json::to_string_pretty(&results)?.as_bytes())?;
    println!("wrote {}", path.display());
    if !failures.is_empty() {
        bail!("below the bar: {}", failures.join(", "));
    }
    Ok(())
}
