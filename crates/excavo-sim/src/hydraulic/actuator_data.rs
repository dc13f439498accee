//! egli-m545's actuator-model dataset (Table I): the 186 inputs and the 4 targets of every 100 Hz
//! sample of an M545 recording, split by contiguous time blocks and normalised with statistics of
//! the training part alone.
//!
//! The inputs of sample `t`, in this order:
//! - the joint positions `q_t` (4);
//! - the joint velocities at `t, t - 0.01 s, ..., t - 0.1 s` (11 lags x 4, lag-major);
//! - the valve setpoints at `t, t - 0.03 s, ..., t - 0.99 s` (34 lags x 4, lag-major);
//! - the engine speed (rpm) and the oil temperature (deg C) at `t`.
//!
//! The target is the velocity change to the next sample, `v_{t+1} - v_t` (4), with beside it
//! whether each joint is measured standing still at `t + 1` (`v_{t+1} = 0` exactly: the
//! draw-wire position did not change by one resolution step), which a model that holds still
//! where the machine does learns separately from the velocity change. A sample needs
//! [`HISTORY`] samples before it and one after it, all inside its block: windows never reach
//! across a block boundary, so no input of one split is a sample of another.
//!
//! The learned simulator of egli-m545 builds the same inputs from its own history with
//! [`features_at`], so that the layout has one definition.

use serde::{Deserialize, Serialize};

use super::M545Sample;
use crate::{Error, Result};

/// Velocity lags: `t` and ten earlier samples at 0.01 s.
pub const VELOCITY_LAGS: usize = 11;
/// Setpoint lags: `t` and 33 earlier ones at 0.03 s.
pub const SETPOINT_LAGS: usize = 34;
/// Samples between two setpoint lags (0.03 s at 100 Hz).
pub const SETPOINT_LAG_STEP: usize = 3;
/// Samples a feature row needs before its own: 0.99 s.
pub const HISTORY: usize = (SETPOINT_LAGS - 1) * SETPOINT_LAG_STEP;
/// Inputs per sample: 4 + 44 + 136 + 2.
pub const FEATURES: usize = 4 + 4 * VELOCITY_LAGS + 4 * SETPOINT_LAGS + 2;
/// Targets per sample: the four joints' velocity changes.
pub const TARGETS: usize = 4;

/// Writes the [`FEATURES`] inputs of sample `t` of `samples` into `out`. `t` must have
/// [`HISTORY`] samples before it.
pub fn features_at(samples: &[M545Sample], t: usize, out: &mut [f32]) -> Result<()> {
    if t < HISTORY || t >= samples.len() || out.len() != FEATURES {
        return Err(Error::invalid_config(
            "actuator_data.features_at",
            format!(
                "sample {t} of {} needs {HISTORY} samples before it and {FEATURES} outputs, got {}",
                samples.len(),
                out.len()
            ),
        ));
    }
    let s = &samples[t];
    let mut k = 0;
    let mut put = |v: f64| {
        out[k] = v as f32;
        k += 1;
    };
    s.joint_pos.iter().for_each(|v| put(*v));
    for lag in 0..VELOCITY_LAGS {
        samples[t - lag].joint_vel.iter().for_each(|v| put(*v));
    }
    for lag in 0..SETPOINT_LAGS {
        samples[t - lag * SETPOINT_LAG_STEP].valve_cmd.iter().for_each(|v| put(*v));
    }
    put(s.engine_rpm);
    put(s.oil_temp_c);
    Ok(())
}

/// How a recording is split (contiguous blocks of time, never shuffled rows).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SplitConfig {
    /// Equal blocks the recording is cut into: 20 (of 6 min each for the paper's 2 h).
    pub blocks: usize,
    /// Share of the blocks held out for validation: 0.1.
    pub validation: f64,
    /// Share of the blocks held out for the test: 0.1.
    pub test: f64,
    /// Seed of the blocks' assignment to the splits.
    pub seed: u64,
}

impl Default for SplitConfig {
    fn default() -> Self {
        Self { blocks: 20, validation: 0.1, test: 0.1, seed: 0 }
    }
}

impl SplitConfig {
    /// Checks the values: at least three blocks, and at least one block for each split.
    pub fn validate(&self) -> Result<()> {
        let invalid =
            |field: &str, reason: String| Error::invalid_config(format!("split.{field}"), reason);
        if !(3..=100_000).contains(&self.blocks) {
            return Err(invalid("blocks", format!("must be in 3..=100000, got {}", self.blocks)));
        }
        for (field, v) in [("validation", self.validation), ("test", self.test)] {
            if !(v.is_finite() && v > 0.0 && v < 1.0) {
                return Err(invalid(field, format!("must be in (0, 1), got {v}")));
            }
        }
        let (val, test) = self.counts();
        if val == 0 || test == 0 || val + test >= self.blocks {
            return Err(invalid(
                "blocks",
                format!(
                    "{} blocks give {val} validation and {test} test blocks: each needs at \
                     least one and training the rest",
                    self.blocks
                ),
            ));
        }
        Ok(())
    }

    /// Validation and test block counts.
    fn counts(&self) -> (usize, usize) {
        let n = self.blocks as f64;
        ((self.validation * n).round() as usize, (self.test * n).round() as usize)
    }
}

/// Which split a block belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    /// Fitted on.
    Train,
    /// Early stopping and model choice.
    Validation,
    /// Reported once.
    Test,
}

/// Rows of one split: inputs and targets row-major, each row's sample time beside it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Rows {
    /// `len x FEATURES` inputs.
    pub inputs: Vec<f32>,
    /// `len x TARGETS` targets.
    pub targets: Vec<f32>,
    /// `len x TARGETS`: 1 where the joint's next measured velocity is exactly zero, else 0.
    pub still: Vec<f32>,
    /// Time of each row's sample (s).
    pub time_s: Vec<f64>,
}

impl Rows {
    /// The number of rows.
    pub fn len(&self) -> usize {
        self.time_s.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.time_s.is_empty()
    }
}

/// Per-column mean and standard deviation; `apply` maps a column to mean 0 and std 1.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalisation {
    /// Column means.
    pub mean: Vec<f32>,
    /// Column standard deviations (a constant column gets 1, so that it maps to 0).
    pub std: Vec<f32>,
}

impl Normalisation {
    /// The statistics of the `width`-column rows in `data` (f64 accumulation).
    pub fn fit(data: &[f32], width: usize) -> Self {
        let n = (data.len() / width.max(1)).max(1) as f64;
        let mut sum = vec![0.0f64; width];
        let mut sq = vec![0.0f64; width];
        for row in data.chunks_exact(width) {
            for (c, v) in row.iter().enumerate() {
                sum[c] += f64::from(*v);
            }
        }
        let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
        for row in data.chunks_exact(width) {
            for (c, v) in row.iter().enumerate() {
                sq[c] += (f64::from(*v) - mean[c]).powi(2);
            }
        }
        let std = sq
            .iter()
            .map(|s| {
                let sd = (s / n).sqrt();
                if sd > 1e-9 { sd as f32 } else { 1.0 }
            })
            .collect();
        Self { mean: mean.iter().map(|m| *m as f32).collect(), std }
    }

    /// Normalises `data` (rows of `mean.len()` columns) in place.
    pub fn apply(&self, data: &mut [f32]) {
        for row in data.chunks_exact_mut(self.mean.len()) {
            for ((v, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
                *v = (*v - m) / s;
            }
        }
    }

    /// Maps normalised `data` back to its units in place.
    pub fn invert(&self, data: &mut [f32]) {
        for row in data.chunks_exact_mut(self.mean.len()) {
            for ((v, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
                *v = *v * s + m;
            }
        }
    }
}

/// The dataset: three splits, normalised, with the statistics used.
#[derive(Clone, Debug, PartialEq)]
pub struct ActuatorDataset {
    /// Fitted on.
    pub train: Rows,
    /// For early stopping.
    pub validation: Rows,
    /// Held out.
    pub test: Rows,
    /// Each block's split, in time order.
    pub blocks: Vec<Split>,
    /// The inputs' statistics (of the training rows).
    pub inputs: Normalisation,
    /// The targets' statistics (of the training rows).
    pub targets: Normalisation,
}

/// Builds the dataset of `samples` (one 100 Hz recording): checks every value, cuts the
/// recording into `split.blocks` blocks, assigns them to the splits by a seeded shuffle, builds
/// every row whose window lies inside its block, and normalises all splits with the training
/// rows' statistics. A non-finite value or a time step other than 0.01 s is an error naming the
/// sample; so is a block too short for one row.
pub fn build(samples: &[M545Sample], split: &SplitConfig) -> Result<ActuatorDataset> {
    split.validate()?;
    check_samples(samples)?;
    let block_len = samples.len() / split.blocks;
    if block_len < HISTORY + 2 {
        return Err(Error::invalid_config(
            "actuator_data",
            format!(
                "{} samples in {} blocks leave {block_len} per block; a row needs {} (0.99 s of \
                 history, the sample and the next)",
                samples.len(),
                split.blocks,
                HISTORY + 2
            ),
        ));
    }
    let blocks = assign(split);
    let mut parts = [Rows::default(), Rows::default(), Rows::default()];
    let mut row = vec![0.0f32; FEATURES];
    for (b, which) in blocks.iter().enumerate() {
        let start = b * block_len;
        // The last block takes the remainder.
        let end = if b + 1 == split.blocks { samples.len() } else { start + block_len };
        push_rows(&samples[start..end], &mut parts[*which as usize], &mut row)?;
    }
    let [mut train, mut validation, mut test] = parts;
    let inputs = Normalisation::fit(&train.inputs, FEATURES);
    let targets = Normalisation::fit(&train.targets, TARGETS);
    for rows in [&mut train, &mut validation, &mut test] {
        inputs.apply(&mut rows.inputs);
        targets.apply(&mut rows.targets);
    }
    Ok(ActuatorDataset { train, validation, test, blocks, inputs, targets })
}

/// Appends the unnormalised rows of every sample of `segment` whose window lies inside it.
fn push_rows(segment: &[M545Sample], part: &mut Rows, row: &mut [f32]) -> Result<()> {
    for t in HISTORY..segment.len().saturating_sub(1) {
        features_at(segment, t, row)?;
        part.inputs.extend_from_slice(row);
        for j in 0..TARGETS {
            let next = segment[t + 1].joint_vel[j];
            part.targets.push((next - segment[t].joint_vel[j]) as f32);
            part.still.push(if next == 0.0 { 1.0 } else { 0.0 });
        }
        part.time_s.push(segment[t].time_s);
    }
    Ok(())
}

/// The contiguous 100 Hz runs of `samples`: a new one starts wherever the time step is not
/// 0.01 s, so that a log of several episodes, written with a gap between them, yields each
/// episode on its own.
pub fn segments(samples: &[M545Sample]) -> Vec<&[M545Sample]> {
    let mut out = Vec::new();
    let mut start = 0;
    for i in 1..=samples.len() {
        let gap = i == samples.len()
            || ((samples[i].time_s - samples[i - 1].time_s) - super::STEP_S).abs() > 1e-6;
        if gap {
            out.push(&samples[start..i]);
            start = i;
        }
    }
    out
}

/// Training rows from another recording (a policy's deployment, say): every row of every
/// segment ([`segments`]) whose window lies inside it, normalised with `inputs` and `targets`
/// (an existing dataset's statistics, so that a model keeps its input scaling). A non-finite
/// value is an error naming the sample; segments too short for one row give none.
pub fn extra_rows(
    samples: &[M545Sample],
    inputs: &Normalisation,
    targets: &Normalisation,
) -> Result<Rows> {
    if inputs.mean.len() != FEATURES || targets.mean.len() != TARGETS {
        return Err(Error::invalid_config(
            "actuator_data.extra_rows",
            format!(
                "statistics of {} inputs and {} targets, Table I has {FEATURES} and {TARGETS}",
                inputs.mean.len(),
                targets.mean.len()
            ),
        ));
    }
    let mut rows = Rows::default();
    let mut row = vec![0.0f32; FEATURES];
    for segment in segments(samples) {
        check_samples(segment)?;
        push_rows(segment, &mut rows, &mut row)?;
    }
    inputs.apply(&mut rows.inputs);
    targets.apply(&mut rows.targets);
    Ok(rows)
}

impl Rows {
    /// Appends every row of `other`.
    pub fn extend(&mut self, other: &Rows) {
        self.inputs.extend_from_slice(&other.inputs);
        self.targets.extend_from_slice(&other.targets);
        self.still.extend_from_slice(&other.still);
        self.time_s.extend_from_slice(&other.time_s);
    }
}

/// Every value finite and the samples 0.01 s apart (within 1 us).
fn check_samples(samples: &[M545Sample]) -> Result<()> {
    let bad = |i: usize, reason: String| {
        Error::invalid_config(format!("actuator_data.samples[{i}]"), reason)
    };
    for (i, s) in samples.iter().enumerate() {
        let fields = [
            ("joint_pos", &s.joint_pos[..]),
            ("joint_vel", &s.joint_vel[..]),
            ("valve_cmd", &s.valve_cmd[..]),
            ("engine_rpm", std::slice::from_ref(&s.engine_rpm)),
            ("oil_temp_c", std::slice::from_ref(&s.oil_temp_c)),
            ("time_s", std::slice::from_ref(&s.time_s)),
        ];
        for (name, values) in fields {
            if let Some(v) = values.iter().find(|v| !v.is_finite()) {
                return Err(bad(i, format!("{name} is {v} at t = {} s", s.time_s)));
            }
        }
        if i > 0 {
            let dt = s.time_s - samples[i - 1].time_s;
            if (dt - super::STEP_S).abs() > 1e-6 {
                return Err(bad(i, format!("{dt} s after the sample before it, not 0.01 s")));
            }
        }
    }
    Ok(())
}

/// Each block's split: a seeded shuffle of the block indices, the first ones to validation and
/// test (so that the held-out blocks lie anywhere in the recording, not only at its end).
fn assign(split: &SplitConfig) -> Vec<Split> {
    use rand::seq::SliceRandom;
    let (val, test) = split.counts();
    let mut order: Vec<usize> = (0..split.blocks).collect();
    order.shuffle(&mut crate::rng_from_seed(split.seed));
    let mut blocks = vec![Split::Train; split.blocks];
    for (k, b) in order.iter().enumerate() {
        if k < val {
            blocks[*b] = Split::Validation;
        } else if k < val + test {
            blocks[*b] = Split::Test;
        }
    }
    blocks
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A synthetic recording whose every value says where it came from.
    fn recording(n: usize) -> Vec<M545Sample> {
        (0..n)
            .map(|i| {
                let f = i as f64;
                M545Sample {
                    time_s: f * 0.01,
                    joint_pos: [f, f + 0.1, f + 0.2, f + 0.3],
                    joint_vel: [1000.0 + f, 2000.0 + f, 3000.0 + f, 4000.0 + f * f],
                    valve_cmd: [-f, -f - 0.1, -f - 0.2, -f - 0.3],
                    engine_rpm: 1500.0 + f,
                    oil_temp_c: 40.0 + f,
                }
            })
            .collect()
    }

    #[test]
    fn table_1_has_186_inputs_in_the_documented_order() {
        assert_eq!(FEATURES, 186);
        assert_eq!(HISTORY, 99, "0.99 s at 100 Hz");
        let s = recording(150);
        let mut row = vec![0.0; FEATURES];
        features_at(&s, 120, &mut row).unwrap();
        assert_eq!(&row[..4], &[120.0, 120.1, 120.2, 120.3]);
        // Velocity lag 0 then lag 10 (t - 0.1 s).
        assert_eq!(&row[4..8], &[1120.0, 2120.0, 3120.0, 4000.0 + 120.0 * 120.0]);
        assert_eq!(row[4 + 4 * 10], 1110.0);
        // Setpoint lag 0 then lag 33 (t - 0.99 s).
        let cmd = 4 + 4 * VELOCITY_LAGS;
        assert_eq!(row[cmd], -120.0);
        assert_eq!(row[cmd + 4], -117.0, "lag 1 is 0.03 s earlier");
        assert_eq!(row[cmd + 4 * 33 + 3], -21.3);
        assert_eq!(&row[FEATURES - 2..], &[1620.0, 160.0]);
        assert!(features_at(&s, 98, &mut row).is_err(), "not enough history");
        assert!(features_at(&s, 150, &mut row).is_err());
    }

    #[test]
    fn splits_are_contiguous_blocks_with_windows_inside_them() {
        let s = recording(2000);
        let split = SplitConfig { blocks: 10, validation: 0.2, test: 0.1, seed: 3 };
        let d = build(&s, &split).unwrap();
        let count = |w: Split| d.blocks.iter().filter(|b| **b == w).count();
        assert_eq!((count(Split::Train), count(Split::Validation), count(Split::Test)), (7, 2, 1));
        // 200 samples per block: rows 99..199 of each (the last needs its successor).
        assert_eq!(d.train.len(), 7 * 100);
        assert_eq!(d.validation.len() + d.test.len(), 3 * 100);
        for (rows, which) in
            [(&d.train, Split::Train), (&d.validation, Split::Validation), (&d.test, Split::Test)]
        {
            for t in &rows.time_s {
                let i = (t / 0.01).round() as usize;
                assert_eq!(d.blocks[i / 200], which, "row at {t} s in its block's split");
                assert!(i % 200 >= HISTORY && i % 200 < 199, "window inside the block");
            }
        }
        // Another seed holds out other blocks; the same seed the same ones.
        assert_eq!(build(&s, &split).unwrap().blocks, d.blocks);
        let other = build(&s, &SplitConfig { seed: 4, ..split }).unwrap();
        assert_ne!(other.blocks, d.blocks);
    }

    #[test]
    fn training_rows_are_normalised_and_targets_invert() {
        let s = recording(3000);
        let d = build(&s, &SplitConfig::default()).unwrap();
        let stats = Normalisation::fit(&d.train.inputs, FEATURES);
        for c in 0..FEATURES {
            assert!(stats.mean[c].abs() < 1e-3, "column {c} mean {}", stats.mean[c]);
            assert!((stats.std[c] - 1.0).abs() < 1e-3, "column {c} std {}", stats.std[c]);
        }
        // Targets: v_{t+1} - v_t is 1 for the first three joints (constant: std 1, mean 1).
        assert_eq!(d.targets.mean[0], 1.0);
        assert_eq!(d.targets.std[0], 1.0);
        let mut back = d.test.targets.clone();
        d.targets.invert(&mut back);
        let t0 = (d.test.time_s[0] / 0.01).round();
        assert!((back[3] - (2.0 * t0 + 1.0) as f32).abs() < 1e-2, "shovel: (t+1)^2 - t^2");
        assert_eq!(d.test.still.len(), d.test.targets.len());
        assert!(d.train.still.iter().all(|s| *s == 0.0), "every joint of the recording moves");
    }

    #[test]
    fn still_flags_mark_a_next_velocity_of_exactly_zero() {
        let mut s = recording(3000);
        for (i, sample) in s.iter_mut().enumerate() {
            if i.is_multiple_of(3) {
                sample.joint_vel[1] = 0.0;
            }
        }
        let d = build(&s, &SplitConfig::default()).unwrap();
        for (k, t) in d.train.time_s.iter().enumerate() {
            let next = (t / 0.01).round() as usize + 1;
            let expected = if next.is_multiple_of(3) { 1.0 } else { 0.0 };
            assert_eq!(d.train.still[k * TARGETS + 1], expected, "row at {t} s");
            assert_eq!(d.train.still[k * TARGETS], 0.0);
        }
    }

    #[test]
    fn bad_recordings_are_errors_that_name_the_sample() {
        let mut s = recording(3000);
        s[1234].joint_vel[2] = f64::NAN;
        let err = build(&s, &SplitConfig::default()).unwrap_err().to_string();
        assert!(err.contains("samples[1234]") && err.contains("joint_vel"), "{err}");
        let mut s = recording(3000);
        s[77].time_s += 0.005;
        let err = build(&s, &SplitConfig::default()).unwrap_err().to_string();
        assert!(err.contains("samples[77]"), "{err}");
        let err = build(&recording(1500), &SplitConfig::default()).unwrap_err().to_string();
        assert!(err.contains("per block"), "too short for 20 blocks: {err}");
        let bad = SplitConfig { validation: 0.0, ..SplitConfig::default() };
        assert!(build(&recording(3000), &bad).unwrap_err().to_string().contains("validation"));
        let bad = SplitConfig { blocks: 3, validation: 0.5, test: 0.5, seed: 0 };
        assert!(bad.validate().is_err(), "nothing left to train on");
        let text = toml::to_string(&SplitConfig::default()).unwrap() + "bogus = 1\n";
        assert!(toml::from_str::<SplitConfig>(&text).is_err());
    }

    #[test]
    fn extra_rows_stay_inside_each_episode_and_take_the_given_statistics() {
        // Two episodes of 150 samples with a 1 s gap between them: 50 rows each, none across.
        let mut s = recording(150);
        let second: Vec<M545Sample> = recording(150)
            .into_iter()
            .map(|mut x| {
                x.time_s += 2.5;
                x
            })
            .collect();
        s.extend(second);
        assert_eq!(segments(&s).len(), 2);
        assert_eq!(segments(&s)[1][0].time_s, 2.5);
        let d = build(&recording(3000), &SplitConfig::default()).unwrap();
        let rows = extra_rows(&s, &d.inputs, &d.targets).unwrap();
        assert_eq!(rows.len(), 2 * (150 - HISTORY - 1));
        assert!(rows.time_s.iter().all(|t| (0.99..1.49).contains(t) || (3.48..3.99).contains(t)));
        // Normalised with the dataset's statistics: the first row's position column.
        let expected = (99.0 - d.inputs.mean[0]) / d.inputs.std[0];
        assert!((rows.inputs[0] - expected).abs() < 1e-4, "{} vs {expected}", rows.inputs[0]);
        // A NaN is an error naming it; statistics of another layout too.
        s[200].joint_vel[2] = f64::NAN;
        assert!(
            extra_rows(&s, &d.inputs, &d.targets).unwrap_err().to_string().contains("joint_vel")
        );
        assert!(extra_rows(&s, &d.targets, &d.targets).is_err());
        // An episode shorter than one window gives no rows, not an error.
        assert!(extra_rows(&recording(50), &d.inputs, &d.targets).unwrap().is_empty());
    }
}
