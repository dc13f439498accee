//! A training loop: minibatches shuffled from a seed, Adam with step decay and gradient
//! clipping, early stopping on a validation loss, and checkpoint/resume.
//!
//! Each epoch's shuffle is drawn from `rng_from_seed(seed ^ epoch)`, so an epoch does not depend
//! on how the run got there: a run interrupted after any epoch and resumed from its checkpoint
//! ends bit-identical to an uninterrupted one. The checkpoint (`<path>`, plus `<path>.best` for
//! the best weights so far) is written atomically after every epoch.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rand::seq::SliceRandom;
use safetensors::SafeTensors;
use serde::{Deserialize, Serialize};

use crate::io::{load_from, to_bytes, write_atomic};
use crate::layers::Mlp;
use crate::models::{DynamicsBatch, FeedForwardDynamics, ImageRegressor, Seq2SeqDynamics};
use crate::module::Module;
use crate::optim::{Adam, AdamConfig, AdamState, clip_grad_norm, grad_norm, step_lr};
use crate::{Error, Result, Tensor, loss, rng_from_seed};

/// A model the loop can train: one training step's loss and gradients, and an eval loss.
pub trait Trainable: Module {
    /// What one minibatch holds.
    type Batch;
    /// Training-mode forward, loss and backward (gradients accumulated); returns the loss.
    fn train_batch(&mut self, batch: &Self::Batch) -> Result<f32>;
    /// Eval-mode loss.
    fn eval_batch(&self, batch: &Self::Batch) -> Result<f32>;
}

/// Indexed examples that can be assembled into minibatches.
pub trait Dataset<B> {
    /// Number of examples.
    fn len(&self) -> usize;
    /// True when there are no examples.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The minibatch of the examples at `indices`.
    fn batch(&self, indices: &[usize]) -> Result<B>;
}

/// Inputs and targets for regression with an MSE loss.
#[derive(Clone, Debug, PartialEq)]
pub struct RegressionBatch {
    /// `[N, d_in]`.
    pub x: Tensor,
    /// `[N, d_out]`.
    pub y: Tensor,
}

impl Trainable for Mlp {
    type Batch = RegressionBatch;

    fn train_batch(&mut self, batch: &RegressionBatch) -> Result<f32> {
        self.train_step(&batch.x, &mut |pred| loss::mse(pred, &batch.y))
    }

    fn eval_batch(&self, batch: &RegressionBatch) -> Result<f32> {
        Ok(loss::mse(&self.forward(&batch.x)?, &batch.y)?.0)
    }
}

/// Images and their regression targets, with an MSE loss.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageRegressionBatch {
    /// `[N, 3, S, S]`.
    pub images: Tensor,
    /// `[N, outputs]`.
    pub target: Tensor,
}

impl Trainable for ImageRegressor {
    type Batch = ImageRegressionBatch;

    fn train_batch(&mut self, batch: &ImageRegressionBatch) -> Result<f32> {
        let (pred, cache) = self.forward_train(&batch.images)?;
        let (value, grad) = loss::mse(&pred, &batch.target)?;
        self.backward(&cache, &grad);
        self.recycle(cache);
        Ok(value)
    }

    fn eval_batch(&self, batch: &ImageRegressionBatch) -> Result<f32> {
        Ok(loss::mse(&self.forward(&batch.images)?, &batch.target)?.0)
    }
}

/// A dynamics minibatch with its targets `[B * k, 7]` and the per-dimension loss weights
/// (zhu-rocks' c: 10 on pose, 1 on force).
#[derive(Clone, Debug, PartialEq)]
pub struct DynamicsTrainBatch {
    /// Inputs.
    pub input: DynamicsBatch,
    /// Targets, rows `b * k + j`.
    pub target: Tensor,
    /// Loss weight per state dimension.
    pub weights: Vec<f32>,
}

/// Both dynamics models train the same way: forward, weighted MSE, backward.
macro_rules! impl_dynamics_trainable {
    ($($model:ty),*) => {$(
        impl Trainable for $model {
            type Batch = DynamicsTrainBatch;

            fn train_batch(&mut self, batch: &DynamicsTrainBatch) -> Result<f32> {
                let (pred, cache) = self.forward_train(&batch.input)?;
                let (value, grad) = loss::weighted_mse(&pred, &batch.target, &batch.weights)?;
                self.backward(&cache, &grad)?;
                self.recycle(cache);
                Ok(value)
            }

            fn eval_batch(&self, batch: &DynamicsTrainBatch) -> Result<f32> {
                Ok(loss::weighted_mse(&self.forward(&batch.input)?, &batch.target, &batch.weights)?.0)
            }
        }
    )*};
}

impl_dynamics_trainable!(Seq2SeqDynamics, FeedForwardDynamics);

/// How to train.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitConfig {
    /// Epochs to run (at most; early stopping may end sooner).
    pub epochs: usize,
    /// Minibatch size; the last, smaller batch of an epoch is kept.
    pub batch_size: usize,
    /// Seed of the shuffles.
    pub seed: u64,
    /// Adam's hyper-parameters (`lr` is the initial rate).
    pub adam: AdamConfig,
    /// Multiply the rate by `lr_decay_gamma` every `lr_decay_epochs` epochs (1.0 = constant).
    pub lr_decay_gamma: f64,
    /// See `lr_decay_gamma`.
    pub lr_decay_epochs: usize,
    /// Clip the global gradient norm to this value, if any.
    pub clip_grad_norm: Option<f32>,
    /// Stop after this many epochs without a better validation loss, if any.
    pub patience: Option<usize>,
}

impl FitConfig {
    /// zhu-rocks' schedule (Sec. VI-B) for the RNN's first stage (at horizon 1) and the FF
    /// baseline: Adam at 1e-4 decayed x0.7 every 10 epochs, 200 epochs, batch 16, gradient norm
    /// clipped at 1; the best validation epoch kept.
    pub fn zhu_rocks_stage1(seed: u64) -> Self {
        Self {
            epochs: 200,
            batch_size: 16,
            seed,
            adam: AdamConfig::new(1e-4),
            lr_decay_gamma: 0.7,
            lr_decay_epochs: 10,
            clip_grad_norm: Some(1.0),
            patience: None,
        }
    }

    /// The RNN's second stage at the full horizon: lr 1e-5 for 100 epochs, the rest as
    /// [`Self::zhu_rocks_stage1`].
    pub fn zhu_rocks_stage2(seed: u64) -> Self {
        Self { epochs: 100, adam: AdamConfig::new(1e-5), ..Self::zhu_rocks_stage1(seed) }
    }

    /// Checks the values.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, reason: &str| {
            Err(Error::InvalidConfig { field: field.into(), reason: reason.into() })
        };
        if self.batch_size == 0 {
            return bad("batch_size", "must be > 0");
        }
        if !(1..=MAX_EPOCHS).contains(&self.epochs) {
            return bad("epochs", "1 to 1,000,000 (50 times egli-m545's 20,000)");
        }
        self.adam.validate()?;
        if !(self.lr_decay_gamma.is_finite() && self.lr_decay_gamma > 0.0)
            || self.lr_decay_epochs == 0
        {
            return bad("lr_decay", "gamma must be finite and > 0, epochs > 0");
        }
        if self.patience == Some(0) {
            return bad("patience", "must be > 0 (0 stops after the first epoch)");
        }
        if self.clip_grad_norm.is_some_and(|c| !(c.is_finite() && c > 0.0)) {
            return bad("clip_grad_norm", "must be finite and > 0");
        }
        Ok(())
    }
}

/// Most epochs a fit may ask for. A `batch_size` above the data's size is one full batch, and
/// `lr_decay_epochs` or `patience` above `epochs` never act.
pub const MAX_EPOCHS: usize = 1_000_000;

/// One epoch's record.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    /// Epoch (0-based).
    pub epoch: usize,
    /// Mean training loss over the epoch's minibatches.
    pub train_loss: f64,
    /// Validation loss (mean over minibatches), when a validation set was given.
    pub val_loss: Option<f64>,
    /// Learning rate used.
    pub lr: f64,
}

/// What a run did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitReport {
    /// Every epoch so far.
    pub epochs: Vec<EpochRecord>,
    /// The epoch with the best validation loss (or the last, without validation).
    pub best_epoch: usize,
    /// Its validation loss.
    pub best_val_loss: Option<f64>,
    /// Whether early stopping ended the run.
    pub stopped_early: bool,
}

/// Trains `model` on `train`, validating on `val`, and leaves it at its best validation epoch.
///
/// With `checkpoint`, resumes from it when it exists and rewrites it after every epoch.
/// `progress` is called after each epoch. A non-finite loss or gradient is an error naming the
/// epoch and step; the model then holds the last finite state.
pub fn fit<M: Trainable>(
    model: &mut M,
    train: &dyn Dataset<M::Batch>,
    val: Option<&dyn Dataset<M::Batch>>,
    config: &FitConfig,
    checkpoint: Option<&Path>,
    progress: &mut dyn FnMut(&EpochRecord),
) -> Result<FitReport> {
    config.validate()?;
    let mut adam = Adam::new(config.adam);
    let mut report =
        FitReport { epochs: Vec::new(), best_epoch: 0, best_val_loss: None, stopped_early: false };
    let mut best_bytes: Option<Vec<u8>> = None;
    let mut since_best = 0usize;
    if let Some(path) = checkpoint.filter(|p| p.exists()) {
        let state = load_checkpoint(model, &mut adam, path)?;
        report = state.report;
        since_best = state.since_best;
        best_bytes = Some(read_file(&best_path(path))?);
    }
    let start = report.epochs.len();
    for epoch in start..config.epochs {
        if report.stopped_early {
            break;
        }
        let lr = step_lr(config.adam.lr, config.lr_decay_gamma, config.lr_decay_epochs, epoch);
        adam.config.lr = lr;
        let mut order: Vec<usize> = (0..train.len()).collect();
        order.shuffle(&mut rng_from_seed(
            config.seed ^ (epoch as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15),
        ));
        let mut sum = 0.0f64;
        let mut n_batches = 0usize;
        for (step, chunk) in order.chunks(config.batch_size).enumerate() {
            let batch = train.batch(chunk)?;
            model.zero_grad();
            let value = model.train_batch(&batch)?;
            if !value.is_finite() {
                return Err(Error::NonFinite { what: "loss", epoch, step });
            }
            let norm = match config.clip_grad_norm {
                Some(max) => clip_grad_norm(model, max),
                None => grad_norm(model),
            };
            if !norm.is_finite() {
                return Err(Error::NonFinite { what: "gradient", epoch, step });
            }
            adam.step(model);
            sum += f64::from(value);
            n_batches += 1;
        }
        let val_loss = match val {
            Some(v) => Some(evaluate(model, v, config.batch_size)?),
            None => None,
        };
        let record = EpochRecord { epoch, train_loss: sum / n_batches.max(1) as f64, val_loss, lr };
        let improved = match (val_loss, report.best_val_loss) {
            (Some(v), Some(best)) => v < best,
            (Some(_), None) => true,
            (None, _) => true,
        };
        if improved {
            report.best_epoch = epoch;
            report.best_val_loss = val_loss;
            best_bytes = Some(to_bytes(model, "", &BTreeMap::new(), &[])?);
            since_best = 0;
        } else {
            since_best += 1;
        }
        report.epochs.push(record.clone());
        if config.patience.is_some_and(|p| since_best >= p) {
            report.stopped_early = true;
        }
        if let Some(path) = checkpoint {
            if let Some(best) = &best_bytes {
                write_atomic(&best_path(path), best)?;
            }
            save_checkpoint(model, &adam, &report, since_best, path)?;
        }
        progress(&record);
    }
    if let Some(best) = &best_bytes {
        let st = SafeTensors::deserialize(best)
            .map_err(|source| Error::SafeTensors { path: "<best weights>".into(), source })?;
        load_from(model, &st, "")?;
    }
    Ok(report)
}

/// Mean eval loss over `data` in minibatches of `batch_size`.
pub fn evaluate<M: Trainable>(
    model: &M,
    data: &dyn Dataset<M::Batch>,
    batch_size: usize,
) -> Result<f64> {
    let idx: Vec<usize> = (0..data.len()).collect();
    let mut sum = 0.0f64;
    let mut n = 0usize;
    for chunk in idx.chunks(batch_size.max(1)) {
        sum += f64::from(model.eval_batch(&data.batch(chunk)?)?);
        n += 1;
    }
    Ok(sum / n.max(1) as f64)
}

fn best_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(".best");
    PathBuf::from(s)
}

fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })
}

/// Prefix of the model's tensors in a checkpoint (the optimiser's: [`ADAM_PREFIX`]).
const MODEL_PREFIX: &str = "model.";

#[derive(Serialize, Deserialize)]
struct CheckpointMeta {
    report: FitReport,
    since_best: usize,
    adam_step: u64,
    n_moments: usize,
}

struct CheckpointState {
    report: FitReport,
    since_best: usize,
}

/// Prefix of the optimiser's tensors in a checkpoint.
const ADAM_PREFIX: &str = "__adam.";

fn save_checkpoint(
    model: &dyn Module,
    adam: &Adam,
    report: &FitReport,
    since_best: usize,
    path: &Path,
) -> Result<()> {
    let state = adam.state();
    let meta = CheckpointMeta {
        report: report.clone(),
        since_best,
        adam_step: state.step,
        n_moments: state.moments.len(),
    };
    let json = serde_json::to_string(&meta)
        .map_err(|e| Error::BadCheckpoint { path: path.to_path_buf(), reason: e.to_string() })?;
    let meta = BTreeMap::from([("excavo.checkpoint".to_string(), json)]);
    let bytes = to_bytes(model, MODEL_PREFIX, &meta, &state.to_tensors(ADAM_PREFIX))?;
    write_atomic(path, &bytes)
}

/// Restores the model and the optimiser from a checkpoint, all or nothing: everything is read
/// and checked before either is changed.
fn load_checkpoint(
    model: &mut dyn Module,
    adam: &mut Adam,
    path: &Path,
) -> Result<CheckpointState> {
    let bytes = read_file(path)?;
    let bad = |reason: String| Error::BadCheckpoint { path: path.to_path_buf(), reason };
    let (st, metadata) = crate::io::parse(&bytes, path)?;
    let json = metadata
        .get("excavo.checkpoint")
        .ok_or_else(|| bad("no excavo.checkpoint metadata".into()))?;
    let meta: CheckpointMeta = serde_json::from_str(json).map_err(|e| bad(e.to_string()))?;
    let state = AdamState::from_tensors(&st, ADAM_PREFIX, meta.n_moments, meta.adam_step)?;
    state.check_fits(model).map_err(|e| bad(e.to_string()))?;
    load_from(model, &st, MODEL_PREFIX)?;
    *adam = Adam::resume(adam.config, state, model)?;
    Ok(CheckpointState { report: meta.report, since_best: meta.since_best })
}
