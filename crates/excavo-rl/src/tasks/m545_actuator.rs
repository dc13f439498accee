//! egli-m545's actuator-model stage (Sec. III-C): the MLP that maps Table I's 186 inputs to the
//! next velocity change of the four joints, learnt from a recording of the machine, measured on
//! held-out blocks against the identity (Table II's baseline) and a ridge regression on the same
//! features.
//!
//! Minibatch Adam with early stopping on the validation blocks stands in for the paper's
//! 20,000 full-batch epochs; a full-batch schedule is `batch_size` = the training rows. The
//! weights go to `actuator.safetensors` with the normalisation statistics in its metadata, so
//! that the learned simulator rebuilds exactly the inputs the model was trained on.

use std::collections::BTreeMap;
use std::path::Path;

use excavo_nn::Tensor;
use excavo_nn::layers::{Mlp, MlpConfig};
use excavo_nn::optim::AdamConfig;
use excavo_nn::train::{Dataset, FitConfig, FitReport, RegressionBatch, fit};
use excavo_sim::hydraulic::actuator_baselines::{JointRmse, Ridge, identity_rmse, rmse};
use excavo_sim::hydraulic::actuator_data::{
    self, FEATURES, Normalisation, Rows, Split, SplitConfig, TARGETS,
};
use serde::{Deserialize, Serialize};

use crate::tasks::m545_sim::{ActuatorModel, HISTORY_LEN, OpenLoopRollout, open_loop_rollout};
use crate::{Error, Progress, Result};

/// What the weights file's `task` metadata says.
pub const TASK: &str = "M545Actuator";

/// The stage's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActuatorTraining {
    /// How the recording is split.
    pub split: SplitConfig,
    /// Hidden widths: the paper's 3 x 128.
    pub hidden: Vec<usize>,
    /// The optimiser schedule.
    pub fit: FitConfig,
    /// Ridge penalty of the linear baseline (per row, on normalised features): 1e-4.
    pub ridge_lambda: f64,
    /// Seed of the MLP's initialisation.
    pub seed: u64,
    /// Length of the open-loop rollout of Fig. 6 (s), in the first test block (shortened to fit
    /// it).
    pub rollout_s: f64,
}

impl Default for ActuatorTraining {
    fn default() -> Self {
        Self {
            split: SplitConfig::default(),
            hidden: vec![128, 128, 128],
            fit: FitConfig {
                epochs: 200,
                batch_size: 256,
                seed: 0,
                adam: AdamConfig::new(1e-3),
                lr_decay_gamma: 0.5,
                lr_decay_epochs: 50,
                clip_grad_norm: None,
                patience: Some(20),
            },
            ridge_lambda: 1e-4,
            seed: 0,
            rollout_s: 15.0,
        }
    }
}

impl ActuatorTraining {
    /// Checks every part, naming the field at fault.
    pub fn validate(&self) -> Result<()> {
        self.split.validate()?;
        self.fit.validate()?;
        if self.hidden.is_empty() {
            return Err(Error::InvalidConfig {
                field: "hidden".into(),
                reason: "needs at least one layer".into(),
            });
        }
        excavo_nn::layers::mlp::check_widths("hidden", &self.hidden)?;
        if !(self.ridge_lambda.is_finite() && self.ridge_lambda > 0.0) {
            return Err(Error::InvalidConfig {
                field: "ridge_lambda".into(),
                reason: format!("must be > 0, got {}", self.ridge_lambda),
            });
        }
        if !(self.rollout_s.is_finite() && self.rollout_s > 0.0) {
            return Err(Error::InvalidConfig {
                field: "rollout_s".into(),
                reason: format!("must be > 0, got {}", self.rollout_s),
            });
        }
        Ok(())
    }
}

/// The open-loop rollout's errors (the trace is `rollout.json` in the stage folder).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RolloutSummary {
    /// Recording time of the first sample (s).
    pub start_s: f64,
    /// Length (s).
    pub duration_s: f64,
    /// Per joint, RMSE of the model's positions against the machine's.
    pub position_rmse: [f64; 4],
    /// Per joint, RMSE of the velocities.
    pub velocity_rmse: [f64; 4],
    /// Per joint, position error at the end.
    pub final_position_error: [f64; 4],
    /// Per joint, the machine's travel over the rollout (sum of |dq|).
    pub machine_travel: [f64; 4],
}

/// What the stage measured (deterministic for its config and recording).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActuatorReport {
    /// Rows of the training, validation and test splits.
    pub rows: [usize; 3],
    /// Test RMSE per joint of the identity (no velocity change).
    pub identity_rmse: JointRmse,
    /// Test RMSE of the ridge regression.
    pub ridge_rmse: JointRmse,
    /// Test RMSE of the MLP.
    pub mlp_rmse: JointRmse,
    /// The MLP's epochs.
    pub fit: FitReport,
    /// The weights' file name in the stage folder.
    pub weights: String,
    /// Fig. 6: the MLP rolled forward on its own predictions against the machine.
    pub rollout: RolloutSummary,
}

struct RowsData<'a>(&'a Rows);

impl Dataset<RegressionBatch> for RowsData<'_> {
    fn len(&self) -> usize {
        self.0.len()
    }

    fn batch(&self, indices: &[usize]) -> excavo_nn::Result<RegressionBatch> {
        let mut x = Vec::with_capacity(indices.len() * FEATURES);
        let mut y = Vec::with_capacity(indices.len() * TARGETS);
        for &i in indices {
            x.extend_from_slice(&self.0.inputs[i * FEATURES..(i + 1) * FEATURES]);
            y.extend_from_slice(&self.0.targets[i * TARGETS..(i + 1) * TARGETS]);
        }
        Ok(RegressionBatch {
            x: Tensor::from_vec(&[indices.len(), FEATURES], x)?,
            y: Tensor::from_vec(&[indices.len(), TARGETS], y)?,
        })
    }
}

/// The stage: reads the recording at `log`, builds the dataset, fits the ridge baseline and the
/// MLP (checkpointed to `dir/actuator.ckpt`, resumed from it), and measures all three on the
/// test blocks. `progress` counts epochs.
pub fn train_actuator_model(
    config: &ActuatorTraining,
    log: &Path,
    dir: &Path,
    progress: &mut dyn FnMut(Progress),
) -> Result<ActuatorReport> {
    config.validate()?;
    let samples = excavo_sim::hydraulic::read_log(&excavo_sim::mcap_log::read_file(log)?)?.samples;
    let data = actuator_data::build(&samples, &config.split)?;
    let identity = identity_rmse(&data.test, &data.targets);
    let ridge = Ridge::fit(&data.train, config.ridge_lambda)?;
    let ridge_rmse = rmse(&data.test, &data.targets, |x, out| ridge.predict(x, out));

    let mut mlp = MlpConfig::relu(FEATURES, &config.hidden, TARGETS)
        .init(&mut crate::rng_from_seed(config.seed))?;
    let epochs = config.fit.epochs as u64;
    let report = fit(
        &mut mlp,
        &RowsData(&data.train),
        Some(&RowsData(&data.validation)),
        &config.fit,
        Some(&dir.join("actuator.ckpt")),
        &mut |e| progress(Progress::new(e.epoch as u64 + 1, epochs, "epochs")),
    )?;
    let mlp_rmse = mlp_test_rmse(&mlp, &data.test, &data.targets)?;
    let weights = "actuator.safetensors".to_string();
    let mut meta = BTreeMap::new();
    meta.insert("task".into(), TASK.into());
    meta.insert("hidden".into(), to_json(&config.hidden)?);
    meta.insert("inputs".into(), to_json(&data.inputs)?);
    meta.insert("targets".into(), to_json(&data.targets)?);
    excavo_nn::io::save(&mlp, &dir.join(&weights), &meta)?;
    let model = ActuatorModel::new(mlp, config.hidden.clone(), data.inputs, data.targets)?;
    let rollout = rollout_in_first_test_block(&model, &samples, &data.blocks, config.rollout_s)?;
    excavo_sim::stage::write_json(&dir.join("rollout.json"), &rollout.trace)?;
    Ok(ActuatorReport {
        rows: [data.train.len(), data.validation.len(), data.test.len()],
        identity_rmse: identity,
        ridge_rmse,
        mlp_rmse,
        fit: report,
        weights,
        rollout: rollout.summary(&samples),
    })
}

struct Rollout {
    start: usize,
    trace: OpenLoopRollout,
}

impl Rollout {
    fn summary(&self, samples: &[excavo_sim::hydraulic::M545Sample]) -> RolloutSummary {
        let t = &self.trace;
        RolloutSummary {
            start_s: samples[self.start].time_s,
            duration_s: t.time_s.last().copied().unwrap_or(0.0),
            position_rmse: t.position_rmse(),
            velocity_rmse: t.velocity_rmse(),
            final_position_error: t.final_position_error(),
            machine_travel: t.machine_travel(),
        }
    }
}

/// Fig. 6 on held-out data: from the first test block's first sample with a full history, as
/// long as `seconds` or the block allows.
fn rollout_in_first_test_block(
    model: &ActuatorModel,
    samples: &[excavo_sim::hydraulic::M545Sample],
    blocks: &[Split],
    seconds: f64,
) -> Result<Rollout> {
    let block_len = samples.len() / blocks.len();
    let b = blocks.iter().position(|s| *s == Split::Test).unwrap_or(0);
    let start = b * block_len + HISTORY_LEN;
    let room = (b + 1) * block_len - start - 1;
    let steps = ((seconds / excavo_sim::hydraulic::STEP_S).round() as usize).min(room);
    Ok(Rollout { start, trace: open_loop_rollout(model, samples, start, steps)? })
}

fn to_json<T: Serialize>(value: &T) -> Result<String> {
    serde_json::to_string(value)
        .map_err(|e| Error::InvalidConfig { field: "metadata".into(), reason: e.to_string() })
}

/// The MLP's test RMSE, predicting the whole split in one batch.
fn mlp_test_rmse(mlp: &Mlp, rows: &Rows, targets: &Normalisation) -> Result<JointRmse> {
    let x = Tensor::from_vec(&[rows.len(), FEATURES], rows.inputs.clone())?;
    let pred = mlp.forward(&x)?;
    let mut k = 0;
    Ok(rmse(rows, targets, |_, out| {
        out.copy_from_slice(&pred.data()[k * TARGETS..(k + 1) * TARGETS]);
        k += 1;
    }))
}

/// Loads a model written by [`train_actuator_model`] (`hidden` as trained) with its input and
/// target normalisation; a file of another task or architecture is an error.
pub fn load_actuator_model(
    path: &Path,
    hidden: &[usize],
) -> Result<(Mlp, Normalisation, Normalisation)> {
    let bad = |reason: String| Error::BadCheckpoint { path: path.to_path_buf(), reason };
    let mut mlp = MlpConfig::relu(FEATURES, hidden, TARGETS).init(&mut crate::rng_from_seed(0))?;
    let meta = excavo_nn::io::load(&mut mlp, path)?;
    if meta.get("task").map(String::as_str) != Some(TASK) {
        return Err(bad(format!("not an {TASK} model (task {:?})", meta.get("task"))));
    }
    let stats = |name: &str| -> Result<Normalisation> {
        let text = meta.get(name).ok_or_else(|| bad(format!("no `{name}` metadata")))?;
        serde_json::from_str(text).map_err(|e| bad(format!("`{name}` metadata: {e}")))
    };
    let (inputs, targets) = (stats("inputs")?, stats("targets")?);
    if inputs.mean.len() != FEATURES || targets.mean.len() != TARGETS {
        return Err(bad("normalisation of another feature layout".into()));
    }
    Ok((mlp, inputs, targets))
}
