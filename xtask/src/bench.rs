//! `cargo xtask bench nn` and `bench plan`: excavo against PyTorch, side by side on this machine.
//!
//! Builds the suite's example in release (`excavo-nn`'s `nn_bench`, `excavo-plan`'s
//! `plan_bench`), runs every scenario at 1 and 2 threads, and, when a Python with PyTorch is
//! available (`EXCAVO_TORCH_PYTHON`, else `python3`), runs the matching scenario of
//! `crates/excavo-nn/benches/pytorch_bench.py` right after each excavo run. Each program times
//! its work in-process (PyTorch's import and set-up are not counted). Prints a table and writes
//! `runs/bench-<suite>-<profile>-<timestamp>/results.json`.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};

use crate::run_dir::RunDir;

/// One program's timing of one scenario, as both bench programs print it.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Timing {
    #[serde(rename = "impl")]
    implementation: String,
    scenario: String,
    threads: usize,
    seconds: Vec<f64>,
    median_s: f64,
}

/// One row of the report.
#[derive(Debug, Serialize)]
struct Row {
    scenario: String,
    threads: usize,
    excavo_s: f64,
    pytorch_s: Option<f64>,
    /// PyTorch time over excavo time (>1: excavo is faster).
    speedup: Option<f64>,
}

/// A suite: which example runs it, and each scenario with the PyTorch scenario it is timed
/// against.
pub(crate) struct Suite {
    name: &'static str,
    package: &'static str,
    example: &'static str,
    scenarios: &'static [(&'static str, &'static str)],
    /// Scenarios `--quick` skips.
    slow: &'static [&'static str],
}

/// excavo-nn: the planner batch, a full-batch actuator-MLP step, a seq2seq training epoch.
pub(crate) const NN: Suite = Suite {
    name: "nn",
    package: "excavo-nn",
    example: "nn_bench",
    scenarios: &[
        ("planner", "planner"),
        ("actuator-step", "actuator-step"),
        ("train-epoch", "train-epoch"),
    ],
    slow: &["train-epoch"],
};

/// excavo-plan: whole decisions (history encoding, search, cost) against PyTorch evaluating
/// the same number of sequences as one batch.
pub(crate) const PLAN: Suite = Suite {
    name: "plan",
    package: "excavo-plan",
    example: "plan_bench",
    scenarios: &[
        ("brute-force-k5", "planner"),
        ("random-shooting-k7", "planner-k7"),
        ("mcts-k7", "planner-k7"),
    ],
    slow: &[],
};

/// The Python that runs the baselines (`EXCAVO_TORCH_PYTHON`, else `python3`), if it can import
/// `modules` (comma-separated).
pub(crate) fn python_with(modules: &str) -> Option<String> {
    let python = std::env::var("EXCAVO_TORCH_PYTHON").unwrap_or_else(|_| "python3".into());
    let ok = Command::new(&python)
        .args(["-c", &format!("import {modules}")])
        .output()
        .is_ok_and(|o| o.status.success());
    ok.then_some(python)
}

/// Runs `cmd` and parses the last line of its stdout that starts with `{` as JSON.
pub(crate) fn run_json<T: serde::de::DeserializeOwned>(mut cmd: Command) -> anyhow::Result<T> {
    let out = cmd.output().with_context(|| format!("running {cmd:?}"))?;
    if !out.status.success() {
        bail!("{cmd:?} failed: {}", String::from_utf8_lossy(&out.stderr));
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line =
        stdout.lines().rev().find(|l| l.starts_with('{')).context("no JSON line in the output")?;
    serde_json::from_str(line).with_context(|| format!("parsing {line}"))
}

/// Builds `package`'s example `example` in release and returns the executable's path.
pub(crate) fn build_example(root: &Path, package: &str, example: &str) -> anyhow::Result<PathBuf> {
    let status = Command::new(crate::cargo())
        .current_dir(root)
        .args(["build", "--release", "--locked", "-p", package, "--example", example])
        .status()
        .with_context(|| format!("building {example}"))?;
    if !status.success() {
        bail!("building {example} failed");
    }
    Ok(root.join("target/release/examples").join(example))
}

/// Runs `suite`; `only` empty means every scenario, `quick` skips the slow ones.
pub(crate) fn compare(
    root: &Path,
    runs: &Path,
    suite: &Suite,
    only: &[String],
    quick: bool,
) -> anyhow::Result<()> {
    let exe = build_example(root, suite.package, suite.example)?;
    let python = python_with("torch");
    if python.is_none() {
        eprintln!("note: no Python with torch (set EXCAVO_TORCH_PYTHON); excavo numbers only");
    }
    let script = root.join("crates/excavo-nn/benches/pytorch_bench.py");
    let mut rows = Vec::new();
    let mut timings = Vec::new();
    let chosen =
        suite.scenarios.iter().filter(|(s, _)| only.is_empty() || only.iter().any(|o| o == s));
    for (scenario, baseline) in chosen {
        if quick && suite.slow.contains(scenario) {
            continue;
        }
        for threads in [1usize, 2] {
            let mut cmd = Command::new(&exe);
            cmd.args([scenario, "--threads", &threads.to_string()]);
            let ours: Timing = run_json(cmd)?;
            let theirs = match &python {
                Some(py) => {
                    let mut cmd = Command::new(py);
                    cmd.arg(&script).args([baseline, "--threads", &threads.to_string()]);
                    Some(run_json::<Timing>(cmd)?)
                }
                None => None,
            };
            let pytorch_s = theirs.as_ref().map(|t| t.median_s);
            rows.push(Row {
                scenario: scenario.to_string(),
                threads,
                excavo_s: ours.median_s,
                pytorch_s,
                speedup: pytorch_s.map(|p| p / ours.median_s),
            });
            timings.push(ours);
            timings.extend(theirs);
        }
    }
    println!(
        "{:<18} {:>7} {:>12} {:>12} {:>9}",
        "scenario", "threads", "excavo (s)", "PyTorch (s)", "speedup"
    );
    for r in &rows {
        let fmt = |v: Option<f64>, p: usize| v.map_or("-".to_string(), |v| format!("{v:.p$}"));
        println!(
            "{:<18} {:>7} {:>12.4} {:>12} {:>9}",
            r.scenario,
            r.threads,
            r.excavo_s,
            fmt(r.pytorch_s, 4),
            fmt(r.speedup, 2)
        );
    }
    let name = format!("bench-{}", suite.name);
    let run = RunDir::create(runs, &name, if quick { "quick" } else { "full" })?;
    let json =
        serde_json::to_string_pretty(&serde_json::json!({ "rows": rows, "timings": timings }))?;
    let path = run.write("results.json", json.as_bytes())?;
    println!("wrote {}", path.display());
    Ok(())
}
