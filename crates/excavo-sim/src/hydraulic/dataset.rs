//! egli-m545's data-collection stage (Sec. III-B): the excitation recorded from a machine into
//! one MCAP log, read back to check it, and summarised (counts, joint-range coverage, the ranges
//! of rpm and oil temperature the actuator model will be trained on).

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::config::{M545Config, OperatingConditions};
use super::excitation::{ExcitationConfig, collect};
use super::machine::{M545, STEP_S};
use super::record::{M545LogWriter, MachineRecord, read_log};
use crate::stage::Progress;
use crate::{Error, Result};

/// Bins of each joint's coverage histogram in [`DatasetSummary`].
pub const COVERAGE_BINS: usize = 20;

/// Everything an egli-m545 collection depends on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetConfig {
    /// Seed of the excitation's random choices (targets, ramps, sine phases).
    pub seed: u64,
    /// The machine recorded from (the nominal M545 unless given).
    #[serde(default)]
    pub machine: M545Config,
    /// Where the machine starts.
    #[serde(default)]
    pub conditions: OperatingConditions,
    /// The excitation signal.
    pub excitation: ExcitationConfig,
}

impl DatasetConfig {
    /// Checks the machine, the conditions and the excitation, and the excitation against the
    /// machine's joint ranges: everything a collection would refuse, before it starts.
    pub fn validate(&self) -> Result<()> {
        self.machine.validate()?;
        self.conditions.validate(&self.machine)?;
        self.excitation.validate()?;
        let g = &self.machine.geometry;
        self.excitation.check_margins(g.joint_min, g.joint_max)
    }
}

/// What a collection produced (deterministic for its config: no wall-clock figures).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetSummary {
    /// Samples written (and read back).
    pub samples: u64,
    /// Recorded time (s).
    pub duration_s: f64,
    /// Sample rate (Hz).
    pub rate_hz: f64,
    /// Steps at which the true arm was in ground or self-collision.
    pub collision_steps: u64,
    /// Steps at which the operator's clearance reflex overrode the base signal.
    pub reflex_steps: u64,
    /// Lowest height of the shovel contact above the ground (m).
    pub min_ground_clearance_m: f64,
    /// Each joint's lowest and highest measured position (rad, rad, m, rad).
    pub joint_range: [[f64; 2]; 4],
    /// The joint limits of the machine, same order.
    pub joint_limits: [[f64; 2]; 4],
    /// Fraction of each joint's range the recording visited.
    pub joint_coverage: [f64; 4],
    /// Per joint, samples in each of [`COVERAGE_BINS`] equal bins over its limits.
    pub joint_histogram: [[u64; COVERAGE_BINS]; 4],
    /// Fraction of samples with a valve setpoint saturated at +-1, per joint.
    pub valve_saturation: [f64; 4],
    /// Engine speed range (rpm).
    pub rpm_range: [f64; 2],
    /// Oil temperature range (deg C).
    pub oil_temp_range_c: [f64; 2],
}

/// Records the excitation of `config` into the MCAP log at `log_path` (atomically), reads it
/// back, and summarises it. `progress` counts samples.
pub fn collect_dataset(
    config: &DatasetConfig,
    log_path: &Path,
    progress: &mut dyn FnMut(Progress),
) -> Result<DatasetSummary> {
    config.validate()?;
    let mut machine = M545::new(config.machine.clone(), config.conditions.clone())?;
    let record =
        MachineRecord { config: config.machine.clone(), conditions: config.conditions.clone() };
    let mut writer = M545LogWriter::create(log_path, &record)?;
    let total = (config.excitation.duration_s / STEP_S).round() as u64;
    let mut rng = crate::rng_from_seed(config.seed);
    let g = &config.machine.geometry;
    let limits: [[f64; 2]; 4] = std::array::from_fn(|j| [g.joint_min[j], g.joint_max[j]]);
    let mut acc = Accumulator::new(limits);
    let mut done = 0u64;
    let summary = collect(&mut machine, &config.excitation, &mut rng, |sample| {
        acc.add(sample);
        done += 1;
        if done.is_multiple_of(1000) || done == total {
            progress(Progress::new(done, total, "samples"));
        }
        writer.write(sample)
    })?;
    writer.finish()?;
    let bytes = crate::mcap_log::read_file(log_path)?;
    let log = read_log(&bytes)?;
    if log.samples.len() as u64 != summary.samples {
        return Err(Error::invalid_config(
            "dataset",
            format!("read back {} samples, wrote {}", log.samples.len(), summary.samples),
        ));
    }
    let n = summary.samples.max(1) as f64;
    Ok(DatasetSummary {
        samples: summary.samples,
        duration_s: summary.samples as f64 * STEP_S,
        rate_hz: 1.0 / STEP_S,
        collision_steps: summary.collision_steps,
        reflex_steps: summary.reflex_steps,
        min_ground_clearance_m: summary.min_ground_clearance_m,
        joint_range: acc.range,
        joint_limits: limits,
        joint_coverage: std::array::from_fn(|j| {
            (acc.range[j][1] - acc.range[j][0]) / (limits[j][1] - limits[j][0])
        }),
        joint_histogram: acc.histogram,
        valve_saturation: acc.saturated.map(|s| s as f64 / n),
        rpm_range: acc.rpm,
        oil_temp_range_c: acc.oil,
    })
}

/// The running statistics of a collection.
struct Accumulator {
    limits: [[f64; 2]; 4],
    range: [[f64; 2]; 4],
    histogram: [[u64; COVERAGE_BINS]; 4],
    saturated: [u64; 4],
    rpm: [f64; 2],
    oil: [f64; 2],
}

impl Accumulator {
    fn new(limits: [[f64; 2]; 4]) -> Self {
        let empty = [f64::INFINITY, f64::NEG_INFINITY];
        Self {
            limits,
            range: [empty; 4],
            histogram: [[0; COVERAGE_BINS]; 4],
            saturated: [0; 4],
            rpm: empty,
            oil: empty,
        }
    }

    fn add(&mut self, s: &super::record::M545Sample) {
        let widen = |r: &mut [f64; 2], x: f64| *r = [r[0].min(x), r[1].max(x)];
        for j in 0..4 {
            let q = s.joint_pos[j];
            widen(&mut self.range[j], q);
            let [lo, hi] = self.limits[j];
            let bin = ((q - lo) / (hi - lo) * COVERAGE_BINS as f64).floor();
            self.histogram[j][(bin.max(0.0) as usize).min(COVERAGE_BINS - 1)] += 1;
            self.saturated[j] += u64::from(s.valve_cmd[j].abs() >= 1.0);
        }
        widen(&mut self.rpm, s.engine_rpm);
        widen(&mut self.oil, s.oil_temp_c);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_short_collection_is_recorded_read_back_and_summarised() {
        let dir = std::env::temp_dir().join(format!("excavo-m545-dataset-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let config = DatasetConfig {
            seed: 3,
            machine: M545Config::default(),
            conditions: OperatingConditions::default(),
            excitation: ExcitationConfig { duration_s: 5.0, ..ExcitationConfig::default() },
        };
        let mut calls = Vec::new();
        let path = dir.join("m545.mcap");
        let summary = collect_dataset(&config, &path, &mut |p| calls.push(p.done)).unwrap();
        assert_eq!(summary.samples, 500);
        assert_eq!(calls.last(), Some(&500));
        assert_eq!(summary.joint_histogram[0].iter().sum::<u64>(), 500);
        assert!(summary.joint_coverage.iter().all(|c| *c > 0.0 && *c <= 1.0));
        assert_eq!(summary.rate_hz, 100.0);
        // The same config gives the same summary (no wall-clock figures in it).
        let again = collect_dataset(&config, &path, &mut |_| {}).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(summary, again);
        let bad = DatasetConfig {
            excitation: ExcitationConfig { duration_s: -1.0, ..ExcitationConfig::default() },
            ..config
        };
        assert!(matches!(
            collect_dataset(&bad, &dir.join("x.mcap"), &mut |_| {}),
            Err(Error::InvalidConfig { .. })
        ));
    }
}
