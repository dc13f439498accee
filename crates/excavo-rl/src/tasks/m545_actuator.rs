//! egli-m545's actuator-model stage (Sec. III-C): the MLP that maps Table I's 186 inputs to the
//! next velocity change of the four joints, learnt from a recording of the machine, measured on
//! held-out blocks against the identity (Table II's baseline) and a ridge regression on the same
//! features.
//!
//! With `still_head` (ours, beyond the paper) the network has four more outputs, each joint's
//! logit of standing still at the next step, trained by binary cross-entropy beside the
//! paper's MSE on the velocity changes; the learned simulator stops a joint whose logit is
//! positive. Table II's RMSE is the velocity-change outputs' (the paper's model); the
//! simulator's gated step is reported beside it. [`RestDrift`] measures what this is for:
//! how far the learned simulator's contact moves with every setpoint zero.
//!
//! Minibatch Adam with early stopping on the validation blocks stands in for the paper's
//! 20,000 full-batch epochs; a full-batch schedule is `batch_size` = the training rows. The
//! weights go to `actuator.safetensors` with the normalisation statistics in its metadata, so
//! that the learned simulator rebuilds exactly the inputs the model was trained on.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use excavo_nn::Tensor;
use excavo_nn::layers::{Mlp, MlpConfig};
use excavo_nn::module::{Module, Param};
use excavo_nn::optim::AdamConfig;
use excavo_nn::train::{Dataset, FitConfig, FitReport, Trainable, fit};
use excavo_sim::hydraulic::actuator_baselines::{JointRmse, Ridge, identity_rmse, rmse};
use excavo_sim::hydraulic::actuator_data::{
    self, FEATURES, Normalisation, Rows, Split, SplitConfig, TARGETS,
};
use serde::{Deserialize, Serialize};

use excavo_sim::hydraulic::{ArmKinematics, GeometryConfig, M545Config};

use crate::tasks::m545_reach::sample_allowed_joints;
use crate::tasks::m545_sim::{
    ActuatorModel, EndStops, HISTORY_LEN, OpenLoopRollout, SampleHistory, model_outputs,
    open_loop_rollout, step_arms,
};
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
    /// Whether the network also predicts which joints stand still next (ours; `false`: the
    /// paper's velocity changes alone).
    pub still_head: bool,
    /// Weight of the still logits' cross-entropy against the velocity changes' MSE.
    pub still_weight: f32,
    /// How the learned simulator's holding still is measured.
    pub rest: RestCheck,
}

/// The holding-still measurement: the learned simulator started at rest (closed valves, zero
/// velocity, as the reaching episodes start) at `starts` configurations drawn inside the joint
/// limits that violate nothing, run with every setpoint zero for `duration_s`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RestCheck {
    /// Start configurations: 12.
    pub starts: usize,
    /// How long each is held (s): 10, a reaching episode.
    pub duration_s: f64,
    /// Seed of the configurations.
    pub seed: u64,
}

impl Default for RestCheck {
    fn default() -> Self {
        Self { starts: 12, duration_s: 10.0, seed: 0 }
    }
}

/// What [`RestCheck`] measured: per start, the contact's largest distance from where it started.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RestDrift {
    /// How long each start was held (s).
    pub duration_s: f64,
    /// Largest contact displacement per start (m).
    pub contact_m: Vec<f64>,
    /// Largest joint speed reached per start (rad/s or m/s, the largest over the joints).
    pub max_joint_speed: Vec<f64>,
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
            still_head: true,
            still_weight: 1.0,
            rest: RestCheck::default(),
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
        if !(self.still_weight.is_finite() && self.still_weight > 0.0 && self.still_weight <= 1e6) {
            return Err(Error::InvalidConfig {
                field: "still_weight".into(),
                reason: format!("must be in (0, 1e6], got {}", self.still_weight),
            });
        }
        let r = &self.rest;
        let duration_ok = (0.01..=3600.0).contains(&r.duration_s);
        if !((1..=10_000).contains(&r.starts) && duration_ok) {
            return Err(Error::InvalidConfig {
                field: "rest".into(),
                reason: format!(
                    "needs 1 to 10,000 starts and 0.01 to 3600 s, got {} and {}",
                    r.starts, r.duration_s
                ),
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
    /// Every window of the same length that fits the test blocks back to back (this rollout the
    /// first): per window and joint, the end error as a share of the machine's travel in it.
    #[serde(default)]
    pub windows_end_error_share: Vec<[f64; 4]>,
}

/// What the stage measured (deterministic for its config and recording).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActuatorReport {
    /// Rows of the training, validation and test splits.
    pub rows: [usize; 3],
    /// Of the training rows, those from deployment logs.
    #[serde(default)]
    pub deployment_rows: usize,
    /// Test RMSE per joint of the identity (no velocity change).
    pub identity_rmse: JointRmse,
    /// Test RMSE of the ridge regression.
    pub ridge_rmse: JointRmse,
    /// Test RMSE of the MLP's velocity changes.
    pub mlp_rmse: JointRmse,
    /// With a still head: test RMSE of the learned simulator's step (the velocity change, or
    /// a stop where the still logit is positive).
    pub simulator_rmse: Option<JointRmse>,
    /// The MLP's epochs.
    pub fit: FitReport,
    /// The weights' file name in the stage folder.
    pub weights: String,
    /// Fig. 6: the MLP rolled forward on its own predictions against the machine.
    pub rollout: RolloutSummary,
    /// With a still head: the share of test entries (rows x joints) whose standing still it
    /// predicts right.
    pub still_accuracy: Option<f64>,
    /// The share of test entries in which the joint stands still next.
    pub still_share: f64,
    /// The learned simulator holding still with every setpoint zero.
    pub rest: RestDrift,
}

/// One minibatch: inputs, velocity-change targets and standing-still flags (all normalised
/// rows of [`Rows`]).
struct ActuatorBatch {
    x: Tensor,
    dv: Tensor,
    still: Tensor,
}

struct RowsData<'a>(&'a Rows);

impl Dataset<ActuatorBatch> for RowsData<'_> {
    fn len(&self) -> usize {
        self.0.len()
    }

    fn batch(&self, indices: &[usize]) -> excavo_nn::Result<ActuatorBatch> {
        let mut x = Vec::with_capacity(indices.len() * FEATURES);
        let mut y = Vec::with_capacity(indices.len() * TARGETS);
        let mut still = Vec::with_capacity(indices.len() * TARGETS);
        for &i in indices {
            x.extend_from_slice(&self.0.inputs[i * FEATURES..(i + 1) * FEATURES]);
            y.extend_from_slice(&self.0.targets[i * TARGETS..(i + 1) * TARGETS]);
            still.extend_from_slice(&self.0.still[i * TARGETS..(i + 1) * TARGETS]);
        }
        Ok(ActuatorBatch {
            x: Tensor::from_vec(&[indices.len(), FEATURES], x)?,
            dv: Tensor::from_vec(&[indices.len(), TARGETS], y)?,
            still: Tensor::from_vec(&[indices.len(), TARGETS], still)?,
        })
    }
}

/// The actuator network as the training loop sees it: the paper's MSE on the velocity changes,
/// plus with a still head the weighted cross-entropy of the still logits. Its parameters are the MLP's under the MLP's names.
struct ActuatorNet {
    mlp: Mlp,
    still_weight: Option<f32>,
}

impl Module for ActuatorNet {
    fn visit_params(&self, prefix: &str, f: &mut dyn FnMut(&str, &Param)) {
        self.mlp.visit_params(prefix, f);
    }

    fn visit_params_mut(&mut self, prefix: &str, f: &mut dyn FnMut(&str, &mut Param)) {
        self.mlp.visit_params_mut(prefix, f);
    }
}

/// The loss of predictions `pred` (`rows x outputs`) and its gradient, with the still logits'
/// weight where the network has a still head.
fn actuator_loss(
    still_weight: Option<f32>,
    pred: &Tensor,
    batch: &ActuatorBatch,
) -> excavo_nn::Result<(f32, Tensor)> {
    let Some(weight) = still_weight else {
        return excavo_nn::loss::mse(pred, &batch.dv);
    };
    let rows = pred.rows();
    let (mut dv, mut logits) = (Vec::with_capacity(rows * TARGETS), Vec::new());
    for r in pred.data().chunks_exact(2 * TARGETS) {
        dv.extend_from_slice(&r[..TARGETS]);
        logits.extend_from_slice(&r[TARGETS..]);
    }
    let dv = Tensor::from_vec(&[rows, TARGETS], dv)?;
    let logits = Tensor::from_vec(&[rows, TARGETS], logits)?;
    let (l_dv, g_dv) = excavo_nn::loss::mse(&dv, &batch.dv)?;
    let (l_still, g_still) = excavo_nn::loss::bce_with_logits(&logits, &batch.still)?;
    let mut grad = Vec::with_capacity(rows * 2 * TARGETS);
    for (a, b) in g_dv.data().chunks_exact(TARGETS).zip(g_still.data().chunks_exact(TARGETS)) {
        grad.extend_from_slice(a);
        grad.extend(b.iter().map(|g| g * weight));
    }
    Ok((l_dv + weight * l_still, Tensor::from_vec(pred.shape(), grad)?))
}

impl Trainable for ActuatorNet {
    type Batch = ActuatorBatch;

    fn train_batch(&mut self, batch: &ActuatorBatch) -> excavo_nn::Result<f32> {
        let weight = self.still_weight;
        self.mlp.train_step(&batch.x, &mut |pred| actuator_loss(weight, pred, batch))
    }

    fn eval_batch(&self, batch: &ActuatorBatch) -> excavo_nn::Result<f32> {
        Ok(actuator_loss(self.still_weight, &self.mlp.forward(&batch.x)?, batch)?.0)
    }
}

/// The stage: reads the recording at `log`, builds the dataset, adds to its training rows every
/// row of the logs at `deployments` (a policy's runs on the machine, each episode a segment;
/// [`actuator_data::extra_rows`], scaled with the recording's statistics), fits the ridge
/// baseline and the MLP (checkpointed to `dir/actuator.ckpt`, resumed from it), and measures
/// all three on the recording's test blocks. `progress` counts epochs.
pub fn train_actuator_model(
    config: &ActuatorTraining,
    log: &Path,
    deployments: &[PathBuf],
    dir: &Path,
    progress: &mut dyn FnMut(Progress),
) -> Result<ActuatorReport> {
    config.validate()?;
    let recording = excavo_sim::hydraulic::read_log(&excavo_sim::mcap_log::read_file(log)?)?;
    let (machine, samples) = (recording.machine, recording.samples);
    let mut data = actuator_data::build(&samples, &config.split)?;
    let mut deployment_rows = 0;
    for path in deployments {
        let deployed = excavo_sim::hydraulic::read_log(&excavo_sim::mcap_log::read_file(path)?)?;
        let rows = actuator_data::extra_rows(&deployed.samples, &data.inputs, &data.targets)?;
        deployment_rows += rows.len();
        data.train.extend(&rows);
    }
    let identity = identity_rmse(&data.test, &data.targets);
    let ridge = Ridge::fit(&data.train, config.ridge_lambda)?;
    let ridge_rmse = rmse(&data.test, &data.targets, |x, out| ridge.predict(x, out));

    let outputs = model_outputs(config.still_head);
    let mlp = MlpConfig::relu(FEATURES, &config.hidden, outputs)
        .init(&mut crate::rng_from_seed(config.seed))?;
    let mut net =
        ActuatorNet { mlp, still_weight: config.still_head.then_some(config.still_weight) };
    let epochs = config.fit.epochs as u64;
    let report = fit(
        &mut net,
        &RowsData(&data.train),
        Some(&RowsData(&data.validation)),
        &config.fit,
        Some(&dir.join("actuator.ckpt")),
        &mut |e| progress(Progress::new(e.epoch as u64 + 1, epochs, "epochs")),
    )?;
    let mlp = net.mlp;
    let weights = "actuator.safetensors".to_string();
    let mut meta = BTreeMap::new();
    meta.insert("task".into(), TASK.into());
    meta.insert("hidden".into(), to_json(&config.hidden)?);
    meta.insert("inputs".into(), to_json(&data.inputs)?);
    meta.insert("targets".into(), to_json(&data.targets)?);
    meta.insert("still_head".into(), to_json(&config.still_head)?);
    let stop_speed = config.still_head.then(|| stop_speeds(&data.train, &data.inputs));
    if let Some(speeds) = stop_speed {
        meta.insert("stop_speed".into(), to_json(&speeds)?);
    }
    excavo_nn::io::save(&mlp, &dir.join(&weights), &meta)?;
    let mut model = ActuatorModel::new(mlp, config.hidden.clone(), data.inputs, data.targets)?;
    if let Some(speeds) = stop_speed {
        model = model.with_stop_speed(speeds)?;
    }
    let scores = test_scores(&model, &data.test)?;
    let geometry = machine.map_or_else(|| M545Config::default().geometry, |m| m.config.geometry);
    let stops = EndStops::of(&geometry);
    let rollout =
        rollout_in_first_test_block(&model, &stops, &samples, &data.blocks, config.rollout_s)?;
    excavo_sim::stage::write_json(&dir.join("rollout.json"), &rollout.trace)?;
    let windows = test_windows_end_error_share(
        &model,
        &stops,
        &samples,
        &data.blocks,
        rollout.trace.time_s.len(),
    )?;
    let rest = rest_drift(&model, &geometry, &samples, &config.rest)?;
    let still = &data.test.still;
    Ok(ActuatorReport {
        rows: [data.train.len(), data.validation.len(), data.test.len()],
        deployment_rows,
        identity_rmse: identity,
        ridge_rmse,
        mlp_rmse: scores.regression,
        simulator_rmse: scores.gated,
        fit: report,
        weights,
        rollout: RolloutSummary { windows_end_error_share: windows, ..rollout.summary(&samples) },
        still_accuracy: scores.still_accuracy,
        still_share: still.iter().map(|s| f64::from(*s)).sum::<f64>() / still.len().max(1) as f64,
        rest,
    })
}

/// Per joint, the speed below which the recording's moving joints came to a stop: the 99th
/// percentile of `|v_t|` over the training rows where `v_t != 0` and `v_{t+1} = 0` (0 where
/// none did: the model then only keeps a resting joint at rest).
pub fn stop_speeds(rows: &Rows, inputs: &Normalisation) -> [f32; TARGETS] {
    std::array::from_fn(|j| {
        let mut speeds: Vec<f32> = rows
            .inputs
            .chunks_exact(FEATURES)
            .zip(rows.still.chunks_exact(TARGETS))
            .filter(|(_, still)| still[j] > 0.5)
            .map(|(x, _)| (x[4 + j] * inputs.std[4 + j] + inputs.mean[4 + j]).abs())
            .filter(|v| *v > 0.0)
            .collect();
        if speeds.is_empty() {
            return 0.0;
        }
        speeds.sort_by(f32::total_cmp);
        speeds[((speeds.len() - 1) as f64 * 0.99).round() as usize]
    })
}

/// [`RestCheck`] on `model` over an arm of `geometry`, at the recording's first engine speed
/// and oil temperature.
pub fn rest_drift(
    model: &ActuatorModel,
    geometry: &GeometryConfig,
    samples: &[excavo_sim::hydraulic::M545Sample],
    check: &RestCheck,
) -> Result<RestDrift> {
    let kin = ArmKinematics::new(geometry.clone());
    let stops = EndStops::of(geometry);
    let (rpm, temp) = samples.first().map_or((1800.0, 50.0), |s| (s.engine_rpm, s.oil_temp_c));
    let mut rng = crate::rng_from_seed(check.seed);
    let steps = (check.duration_s / excavo_sim::hydraulic::STEP_S).round() as usize;
    let mut features = Vec::new();
    let mut out = RestDrift { duration_s: check.duration_s, ..RestDrift::default() };
    for _ in 0..check.starts {
        // Where the reaching task starts.
        let margin = super::m545_reach::ReachConfig::default().start_margin;
        let q = sample_allowed_joints(&kin, margin, &mut rng, "rest")?;
        let start = kin.shovel_position(&q);
        let mut history = SampleHistory::at_rest(q, rpm, temp);
        let (mut far, mut fast) = (0.0f64, 0.0f64);
        for _ in 0..steps {
            step_arms(model, &stops, &mut [&mut history], &mut features)?;
            let now = history.now();
            let x = kin.shovel_position(&now.joint_pos);
            far = far.max((x[0] - start[0]).hypot(x[1] - start[1]));
            fast = now.joint_vel.iter().fold(fast, |m, v| m.max(v.abs()));
        }
        out.contact_m.push(far);
        out.max_joint_speed.push(fast);
    }
    Ok(out)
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
            windows_end_error_share: Vec::new(),
        }
    }
}

/// Fig. 6 on held-out data: from the first test block's first sample with a full history, as
/// long as `seconds` or the block allows.
fn rollout_in_first_test_block(
    model: &ActuatorModel,
    stops: &EndStops,
    samples: &[excavo_sim::hydraulic::M545Sample],
    blocks: &[Split],
    seconds: f64,
) -> Result<Rollout> {
    let block_len = samples.len() / blocks.len();
    let b = blocks.iter().position(|s| *s == Split::Test).unwrap_or(0);
    let start = b * block_len + HISTORY_LEN;
    let room = (b + 1) * block_len - start - 1;
    let steps = ((seconds / excavo_sim::hydraulic::STEP_S).round() as usize).min(room);
    Ok(Rollout { start, trace: open_loop_rollout(model, stops, samples, start, steps)? })
}

/// Per window of `steps` that fits each test block back to back (from its first sample with a
/// full history), the open-loop end error per joint as a share of the machine's travel.
fn test_windows_end_error_share(
    model: &ActuatorModel,
    stops: &EndStops,
    samples: &[excavo_sim::hydraulic::M545Sample],
    blocks: &[Split],
    steps: usize,
) -> Result<Vec<[f64; 4]>> {
    let block_len = samples.len() / blocks.len();
    let mut out = Vec::new();
    if steps == 0 {
        return Ok(out);
    }
    for (b, _) in blocks.iter().enumerate().filter(|(_, s)| **s == Split::Test) {
        let mut start = b * block_len + HISTORY_LEN;
        while start + steps < (b + 1) * block_len {
            let t = open_loop_rollout(model, stops, samples, start, steps)?;
            let (err, travel) = (t.final_position_error(), t.machine_travel());
            out.push(std::array::from_fn(|j| err[j] / travel[j].max(1e-9)));
            start += steps;
        }
    }
    Ok(out)
}

fn to_json<T: Serialize>(value: &T) -> Result<String> {
    serde_json::to_string(value)
        .map_err(|e| Error::InvalidConfig { field: "metadata".into(), reason: e.to_string() })
}

/// The model on the test rows, predicted in one batch.
struct TestScores {
    /// RMSE of the velocity-change outputs (Table II).
    regression: JointRmse,
    /// With a still head: RMSE of the learned simulator's step, `-v` (the next velocity zero)
    /// where the model stops the joint ([`ActuatorModel::stops`]), the predicted velocity
    /// change elsewhere.
    gated: Option<JointRmse>,
    /// With a still head: the share of entries whose standing still it gets right.
    still_accuracy: Option<f64>,
}

fn test_scores(model: &ActuatorModel, rows: &Rows) -> Result<TestScores> {
    let (inputs, targets) = (model.input_statistics(), model.target_statistics());
    let x = Tensor::from_vec(&[rows.len(), FEATURES], rows.inputs.clone())?;
    let pred = model.mlp().forward(&x)?;
    let width = pred.cols();
    let mut k = 0;
    let regression = rmse(rows, targets, |_, out| {
        out.copy_from_slice(&pred.data()[k * width..k * width + TARGETS]);
        k += 1;
    });
    if !model.has_still_head() {
        return Ok(TestScores { regression, gated: None, still_accuracy: None });
    }
    let (mut k, mut right) = (0, 0usize);
    let gated = rmse(rows, targets, |x, out| {
        let r = &pred.data()[k * width..(k + 1) * width];
        out.copy_from_slice(&r[..TARGETS]);
        for j in 0..TARGETS {
            let v = x[4 + j] * inputs.std[4 + j] + inputs.mean[4 + j];
            let predicted_still = model.stops(j, r[TARGETS + j], v);
            if predicted_still {
                out[j] = (-v - targets.mean[j]) / targets.std[j];
            }
            right += usize::from(predicted_still == (rows.still[k * TARGETS + j] > 0.5));
        }
        k += 1;
    });
    let entries = (rows.len() * TARGETS).max(1) as f64;
    Ok(TestScores { regression, gated: Some(gated), still_accuracy: Some(right as f64 / entries) })
}

/// Loads a model written by [`train_actuator_model`] (`hidden` as trained) with its input and
/// target normalisation; a file of another task or architecture is an error.
pub fn load_actuator_model(
    path: &Path,
    hidden: &[usize],
) -> Result<(Mlp, Normalisation, Normalisation)> {
    load_actuator_file(path, hidden).map(|f| (f.mlp, f.inputs, f.targets))
}

/// Everything a model file of [`train_actuator_model`] holds.
pub(crate) struct ActuatorFile {
    pub(crate) mlp: Mlp,
    pub(crate) inputs: Normalisation,
    pub(crate) targets: Normalisation,
    /// The still head's stop speeds (`None`: a model without a still head).
    pub(crate) stop_speed: Option<[f32; TARGETS]>,
}

/// Reads a model file once (its header first, for the output width the still head needs).
pub(crate) fn load_actuator_file(path: &Path, hidden: &[usize]) -> Result<ActuatorFile> {
    let bad = |reason: String| Error::BadCheckpoint { path: path.to_path_buf(), reason };
    let header = excavo_nn::io::read_metadata(path)?;
    // A file without the key predates the still head: velocity changes alone.
    let still_head = match header.get("still_head").map(String::as_str) {
        None | Some("false") => false,
        Some("true") => true,
        Some(other) => return Err(bad(format!("`still_head` metadata {other:?}"))),
    };
    let mut mlp = MlpConfig::relu(FEATURES, hidden, model_outputs(still_head))
        .init(&mut crate::rng_from_seed(0))?;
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
    let stop_speed = match meta.get("stop_speed") {
        None => None,
        Some(text) => Some(
            serde_json::from_str(text).map_err(|e| bad(format!("`stop_speed` metadata: {e}")))?,
        ),
    };
    Ok(ActuatorFile { mlp, inputs, targets, stop_speed })
}
