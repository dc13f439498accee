//! `cargo xtask collect`: record a paper's dataset from its simulator into a run folder.
//!
//! egli-m545 here (the M545 excitation of Sec. III-B); zhu-rocks in `collect_rocks.rs`. The
//! regolith (cloud-rassor) collection arrives with its task environments.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use excavo_sim::hydraulic::{
    self, ExcitationConfig, M545, M545Config, M545LogWriter, MachineRecord, OperatingConditions,
};
use serde::{Deserialize, Serialize};

use crate::run_dir::RunDir;

/// Everything an egli-m545 collection depends on; written resolved to `config.toml`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct EgliCollectConfig {
    /// Seed of the excitation's random choices (targets, ramps, sine phases).
    pub(crate) seed: u64,
    /// The machine recorded from.
    pub(crate) machine: M545Config,
    /// Where the machine starts.
    pub(crate) conditions: OperatingConditions,
    /// The excitation signal.
    pub(crate) excitation: ExcitationConfig,
}

impl EgliCollectConfig {
    /// The built-in profiles: `smoke` (20 s, for tests), `quick` (10 min), `full` (the paper's 2 h).
    pub(crate) fn profile(name: &str) -> anyhow::Result<Self> {
        let duration_s = match name {
            "smoke" => 20.0,
            "quick" => 600.0,
            "full" => 7200.0,
            other => bail!("unknown profile `{other}` (expected smoke, quick or full)"),
        };
        Ok(Self {
            seed: 1,
            machine: M545Config::default(),
            conditions: OperatingConditions::default(),
            excitation: ExcitationConfig { duration_s, ..ExcitationConfig::default() },
        })
    }
}

/// What a collection produced, written to `data/summary.json`.
#[derive(Debug, Serialize)]
pub(crate) struct CollectReport {
    pub(crate) run_dir: PathBuf,
    pub(crate) log: PathBuf,
    pub(crate) samples: u64,
    pub(crate) samples_read_back: usize,
    pub(crate) collision_steps: u64,
    pub(crate) reflex_steps: u64,
    pub(crate) min_ground_clearance_m: f64,
    /// Fraction of each joint's range the recording visited.
    pub(crate) joint_coverage: [f64; 4],
    pub(crate) simulate_and_write_s: f64,
    pub(crate) read_back_s: f64,
}

/// Runs the egli-m545 collection into a new run folder under `runs`.
pub(crate) fn egli_m545(
    runs: &Path,
    profile: &str,
    config: EgliCollectConfig,
) -> anyhow::Result<CollectReport> {
    let run = RunDir::create(runs, "egli-m545", profile)?;
    run.write_atomic("config.toml", &toml::to_string(&config).context("serialising the config")?)?;
    let mut machine = M545::new(config.machine.clone(), config.conditions.clone())?;
    let log_path = run.data("m545.mcap");
    let record =
        MachineRecord { config: config.machine.clone(), conditions: config.conditions.clone() };
    let mut writer = M545LogWriter::create(&log_path, &record)?;
    let n_steps = (config.excitation.duration_s / hydraulic::STEP_S).round() as u64;
    let bar = crate::progress_bar(n_steps, "{msg} {bar:40} {pos}/{len} samples ({eta})")
        .with_message("egli-m545: collecting");
    let (mut lo, mut hi) = ([f64::INFINITY; 4], [f64::NEG_INFINITY; 4]);
    let start = Instant::now();
    let mut rng = excavo_sim::rng_from_seed(config.seed);
    let summary = hydraulic::collect(&mut machine, &config.excitation, &mut rng, |sample| {
        for j in 0..4 {
            lo[j] = lo[j].min(sample.joint_pos[j]);
            hi[j] = hi[j].max(sample.joint_pos[j]);
        }
        if sample.time_s.fract() < 0.5 * hydraulic::STEP_S {
            bar.set_position((sample.time_s / hydraulic::STEP_S).round() as u64);
        }
        writer.write(sample)
    })?;
    writer.finish()?;
    bar.finish_and_clear();
    let simulate_and_write_s = start.elapsed().as_secs_f64();

    let start = Instant::now();
    let bytes = excavo_sim::mcap_log::read_file(&log_path)?;
    let log = hydraulic::read_log(&bytes)?;
    let read_back_s = start.elapsed().as_secs_f64();
    if log.samples.len() as u64 != summary.samples {
        bail!("read back {} samples, wrote {}", log.samples.len(), summary.samples);
    }
    let g = &config.machine.geometry;
    let joint_coverage =
        std::array::from_fn(|j| (hi[j] - lo[j]) / (g.joint_max[j] - g.joint_min[j]));
    let report = CollectReport {
        run_dir: run.root.clone(),
        log: log_path,
        samples: summary.samples,
        samples_read_back: log.samples.len(),
        collision_steps: summary.collision_steps,
        reflex_steps: summary.reflex_steps,
        min_ground_clearance_m: summary.min_ground_clearance_m,
        joint_coverage,
        simulate_and_write_s,
        read_back_s,
    };
    run.write_atomic("data/summary.json", &serde_json::to_string_pretty(&report)?)?;
    tracing::info!(
        samples = report.samples,
        seconds = simulate_and_write_s,
        "egli-m545 collection done"
    );
    Ok(report)
}

/// Loads a config file (TOML, unknown keys rejected) or the profile's built-in config.
pub(crate) fn load_config(path: Option<&Path>, profile: &str) -> anyhow::Result<EgliCollectConfig> {
    match path {
        Some(path) => load_toml(path),
        None => EgliCollectConfig::profile(profile),
    }
}

/// Reads a TOML config file; the types' `deny_unknown_fields` reject unknown keys.
pub(crate) fn load_toml<T: serde::de::DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smoke_collection_writes_a_readable_run() {
        let runs =
            std::env::temp_dir().join(format!("excavo-xtask-collect-{}", std::process::id()));
        let report =
            egli_m545(&runs, "smoke", EgliCollectConfig::profile("smoke").unwrap()).unwrap();
        assert_eq!(report.samples, 2000);
        assert_eq!(report.samples_read_back, 2000);
        assert_eq!(report.collision_steps, 0);
        let config: EgliCollectConfig =
            toml::from_str(&std::fs::read_to_string(report.run_dir.join("config.toml")).unwrap())
                .unwrap();
        assert_eq!(config.excitation.duration_s, 20.0);
        assert!(report.run_dir.join("data/summary.json").exists());
        std::fs::remove_dir_all(&runs).unwrap();
    }

    #[test]
    fn config_files_with_unknown_keys_are_rejected() {
        let dir = std::env::temp_dir().join(format!("excavo-xtask-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("bad.toml");
        let mut text = toml::to_string(&EgliCollectConfig::profile("smoke").unwrap()).unwrap();
        text = text.replacen("seed = 1", "seed = 1\nsede = 2", 1);
        std::fs::write(&path, text).unwrap();
        let err = load_config(Some(&path), "smoke").unwrap_err();
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(format!("{err:#}").contains("sede"), "{err:#}");
        assert!(EgliCollectConfig::profile("huge").is_err());
    }
}
