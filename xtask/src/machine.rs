//! What a run records about where and how it ran: the commit, crate versions, the machine, and a
//! stage's CPU time and peak memory.

use std::collections::BTreeMap;
use std::process::Command;

/// `git rev-parse HEAD` of the project and whether tracked files have uncommitted changes
/// (`unknown`, false without git).
pub(crate) fn git_commit() -> (String, bool) {
    let root = crate::project_root();
    let commit = Command::new("git")
        .current_dir(&root)
        .args(["rev-parse", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".to_string());
    let dirty = Command::new("git")
        .current_dir(&root)
        .args(["status", "--porcelain", "--untracked-files=no"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .is_some_and(|o| !o.stdout.is_empty());
    (commit, dirty)
}

/// The versions of the crates a run uses (all are workspace members built together).
pub(crate) fn versions() -> BTreeMap<String, String> {
    [
        ("excavo-nn", excavo_nn::VERSION),
        ("excavo-sim", excavo_sim::VERSION),
        ("excavo-plan", excavo_plan::VERSION),
        ("excavo-rl", excavo_rl::VERSION),
        ("xtask", env!("CARGO_PKG_VERSION")),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v.to_string()))
    .collect()
}

/// Cores available to this process and the CPU model (from `/proc/cpuinfo` where it exists).
pub(crate) fn description() -> String {
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|text| {
            text.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, m)| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".to_string());
    format!("{cores} cores, {model}, {} {}", std::env::consts::OS, std::env::consts::ARCH)
}

/// CPU time and peak memory over a span of the process.
pub(crate) struct Usage {
    cpu_start_s: f64,
}

impl Usage {
    /// Starts measuring: notes the CPU time and resets the peak-RSS watermark (Linux).
    pub(crate) fn start() -> Self {
        // Writing 5 to clear_refs resets VmHWM, so the peak covers only this span.
        let _ = std::fs::write("/proc/self/clear_refs", "5");
        Self { cpu_start_s: cpu_seconds() }
    }

    /// CPU seconds since `start` (all threads) and the peak resident memory (MB) if known.
    pub(crate) fn finish(self) -> (f64, Option<f64>) {
        let peak = std::fs::read_to_string("/proc/self/status").ok().and_then(|text| {
            text.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
                .map(|kb| kb / 1024.0)
        });
        (cpu_seconds() - self.cpu_start_s, peak)
    }
}

/// User + system CPU time of the whole process (s).
fn cpu_seconds() -> f64 {
    // From /proc (getrusage would need unsafe code, which the workspace denies).
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else { return 0.0 };
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let Some(after) = stat.rsplit_once(')').map(|(_, rest)| rest) else { return 0.0 };
    let fields: Vec<&str> = after.split_whitespace().collect();
    let ticks = |i: usize| fields.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    // Field 3 is at index 0 here, so utime (14) is index 11 and stime (15) index 12; the clock
    // tick is 100 Hz on every Linux this runs on (USER_HZ).
    (ticks(11) + ticks(12)) / 100.0
}
