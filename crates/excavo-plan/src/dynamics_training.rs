//! zhu-rocks' dynamics training (Sec. VI-B). The RNN: stage 1 at horizon 1, stage 2 at the
//! window's horizon, one model re-shaped between them; the FF baseline: one stage at its own
//! horizon. Each stage is excavo-nn's `fit` with the best validation epoch kept and a
//! checkpoint it resumes from. The image encoder starts fresh or from a pretrained one
//! ([`crate::pretraining`]), fine-tuned or frozen (then its features are computed once per
//! image). A trained model is saved as safetensors with its config and state statistics in the
//! metadata; [`load_dynamics`] refuses a file whose config, modalities or statistics are not
//! the ones asked for, naming which.

use std::collections::BTreeMap;
use std::path::Path;

use excavo_nn::layers::ImageEncoder;
use excavo_nn::models::{
    DynamicsBatch, FeedForwardConfig, FeedForwardDynamics, FrameEncoder, FrameEncoderConfig,
    Seq2SeqConfig, Seq2SeqDynamics,
};
use excavo_nn::train::{Dataset, EpochRecord, FitConfig, FitReport, Trainable, fit};
use excavo_nn::{ChaCha8Rng, Module, Tensor};
use excavo_sim::rocks::{CameraInput, Trajectory};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::dataset::{
    DynamicsData, ImageFeatures, TrajectorySplit, WindowShape, camera_input, select, windows,
};
use crate::learned::StateScaling;
use crate::{Error, Result};

/// A dynamics network this module trains, saves and loads.
pub trait DynamicsNet: Trainable<Batch = excavo_nn::train::DynamicsTrainBatch> + Sized {
    /// Its sizes.
    type Config: Clone + std::fmt::Debug + PartialEq + Serialize + DeserializeOwned;
    /// What its file's `task` metadata says.
    const TASK: &'static str;
    /// A fresh network.
    fn build(config: &Self::Config, rng: &mut ChaCha8Rng) -> Result<Self>;
    /// The config's frame encoders.
    fn frame_config(config: &Self::Config) -> &FrameEncoderConfig;
    /// Its frame encoder.
    fn frame_mut(&mut self) -> &mut FrameEncoder;
    /// Eval-mode prediction, `[B * k, 7]` normalised.
    fn predict(&self, batch: &DynamicsBatch) -> Result<Tensor>;
}

impl DynamicsNet for Seq2SeqDynamics {
    type Config = Seq2SeqConfig;
    const TASK: &'static str = "ZhuRocksSeq2Seq";
    fn build(config: &Seq2SeqConfig, rng: &mut ChaCha8Rng) -> Result<Self> {
        Ok(config.init(rng)?)
    }
    fn frame_config(config: &Seq2SeqConfig) -> &FrameEncoderConfig {
        &config.frame
    }
    fn frame_mut(&mut self) -> &mut FrameEncoder {
        &mut self.frame
    }
    fn predict(&self, batch: &DynamicsBatch) -> Result<Tensor> {
        Ok(self.forward(batch)?)
    }
}

impl DynamicsNet for FeedForwardDynamics {
    type Config = FeedForwardConfig;
    const TASK: &'static str = "ZhuRocksFeedForward";
    fn build(config: &FeedForwardConfig, rng: &mut ChaCha8Rng) -> Result<Self> {
        Ok(config.init(rng)?)
    }
    fn frame_config(config: &FeedForwardConfig) -> &FrameEncoderConfig {
        &config.frame
    }
    fn frame_mut(&mut self) -> &mut FrameEncoder {
        &mut self.frame
    }
    fn predict(&self, batch: &DynamicsBatch) -> Result<Tensor> {
        Ok(self.forward(batch)?)
    }
}

/// Where a model's image encoder starts.
#[derive(Clone, Copy, Debug)]
pub enum ImageInit<'a> {
    /// Freshly initialised, trained end to end (or no image encoder at all).
    Fresh,
    /// A pretrained encoder's weights, fine-tuned (`frozen: false`) or kept (`frozen: true`).
    Pretrained {
        /// The encoder (its architecture must be the model's).
        encoder: &'a ImageEncoder,
        /// Keep it as it is.
        frozen: bool,
    },
}

fn apply_image_init<M: DynamicsNet>(model: &mut M, image: ImageInit<'_>) -> Result<()> {
    let ImageInit::Pretrained { encoder, frozen } = image else { return Ok(()) };
    let frame = model.frame_mut();
    let Some(own) = &frame.image else {
        return Err(Error::InvalidConfig {
            field: "image".into(),
            reason: "a pretrained encoder for a model without vision".into(),
        });
    };
    let shapes = |m: &dyn Module| {
        let mut v = Vec::new();
        m.visit_params("", &mut |name, p| v.push((name.to_string(), p.value.shape().to_vec())));
        v
    };
    if shapes(own) != shapes(encoder) {
        return Err(Error::InvalidConfig {
            field: "image".into(),
            reason: "the pretrained encoder's architecture is not the model's".into(),
        });
    }
    frame.image = Some(encoder.clone());
    frame.image_frozen = frozen;
    Ok(())
}

/// One stage of training: `model` at `shape` on the split's train and validation
/// trajectories, from and to `checkpoint`.
#[allow(clippy::too_many_arguments)]
fn train_stage<M: DynamicsNet>(
    model: &mut M,
    images: Option<CameraInput>,
    frozen: Option<&ImageEncoder>,
    train: &[&Trajectory],
    val: &[&Trajectory],
    shape: WindowShape,
    scaling: StateScaling,
    fit_config: &FitConfig,
    checkpoint: &Path,
    progress: &mut dyn FnMut(&EpochRecord),
) -> Result<FitReport> {
    if frozen.is_some() && fit_config.adam.weight_decay != 0.0 {
        return Err(Error::InvalidConfig {
            field: "adam.weight_decay".into(),
            reason: "a frozen encoder needs 0: decay would move the weights it keeps".into(),
        });
    }
    let (tw, vw) = (windows(train, shape)?, windows(val, shape)?);
    let mut t = DynamicsData::new(train.iter().copied(), tw.windows, scaling, images)?;
    let mut v = DynamicsData::new(val.iter().copied(), vw.windows, scaling, images)?;
    let features = match frozen {
        Some(enc) => Some((ImageFeatures::compute(enc, train)?, ImageFeatures::compute(enc, val)?)),
        None => None,
    };
    if let Some((ft, fv)) = &features {
        t = t.with_image_features(ft)?;
        v = v.with_image_features(fv)?;
    }
    let val = (!v.windows().is_empty()).then_some(&v as &dyn Dataset<_>);
    Ok(fit(model, &t, val, fit_config, Some(checkpoint), progress)?)
}

/// The RNN's training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RnnTraining {
    /// The model; its `history` and `horizon` are the windows of stage 2.
    pub model: Seq2SeqConfig,
    /// Stage 1, at horizon 1.
    pub stage1: FitConfig,
    /// Stage 2, at the model's horizon.
    pub stage2: FitConfig,
    /// Seed of the initialisation.
    pub seed: u64,
}

/// Both stages' epochs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RnnReport {
    /// Stage 1.
    pub stage1: FitReport,
    /// Stage 2.
    pub stage2: FitReport,
}

/// Trains the RNN on the `train` trajectories of `split`, validating on its validation
/// trajectories (none: every epoch counts as the best), with `scaling` (the training split's)
/// and its image encoder from `image`; checkpoints `rnn-stage1.ckpt` and `rnn-stage2.ckpt` in
/// `dir` let an interrupted run resume. `progress` gets each epoch with its stage (1 or 2).
pub fn train_rnn(
    config: &RnnTraining,
    trajectories: &[Trajectory],
    split: &TrajectorySplit,
    scaling: StateScaling,
    image: ImageInit<'_>,
    dir: &Path,
    progress: &mut dyn FnMut(u8, &EpochRecord),
) -> Result<(Seq2SeqDynamics, RnnReport)> {
    let (l, k) = (config.model.history, config.model.horizon);
    let images = camera_input(config.model.frame.image.as_ref())?;
    let mut model = config.model.init(&mut excavo_nn::rng_from_seed(config.seed))?;
    apply_image_init(&mut model, image)?;
    let frozen = match image {
        ImageInit::Pretrained { encoder, frozen: true } => Some(encoder),
        _ => None,
    };
    let train = select(trajectories, &split.train);
    let val = select(trajectories, &split.validation);
    let mut stages = Vec::new();
    for (n, horizon, fit_config) in [(1u8, 1, &config.stage1), (2, k, &config.stage2)] {
        model.set_shape(l, horizon)?;
        let shape = WindowShape { history: l, horizon };
        let ckpt = dir.join(format!("rnn-stage{n}.ckpt"));
        stages.push(train_stage(
            &mut model,
            images,
            frozen,
            &train,
            &val,
            shape,
            scaling,
            fit_config,
            &ckpt,
            &mut |e| progress(n, e),
        )?);
    }
    model.frame.image_frozen = false;
    let stage2 = stages.pop().unwrap_or_else(empty_report);
    let stage1 = stages.pop().unwrap_or_else(empty_report);
    Ok((model, RnnReport { stage1, stage2 }))
}

fn empty_report() -> FitReport {
    FitReport { epochs: Vec::new(), best_epoch: 0, best_val_loss: None, stopped_early: false }
}

/// The FF baseline's training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FfTraining {
    /// The model, with its history and horizon.
    pub model: FeedForwardConfig,
    /// Its one stage (the paper: the RNN's stage-1 schedule).
    pub fit: FitConfig,
    /// Seed of the initialisation.
    pub seed: u64,
}

/// Trains the FF baseline as [`train_rnn`] does the RNN, in one stage at its own horizon
/// (checkpoint `ff.ckpt` in `dir`).
pub fn train_ff(
    config: &FfTraining,
    trajectories: &[Trajectory],
    split: &TrajectorySplit,
    scaling: StateScaling,
    dir: &Path,
    progress: &mut dyn FnMut(&EpochRecord),
) -> Result<(FeedForwardDynamics, FitReport)> {
    let shape = WindowShape { history: config.model.history, horizon: config.model.horizon };
    let mut model = config.model.init(&mut excavo_nn::rng_from_seed(config.seed))?;
    let train = select(trajectories, &split.train);
    let val = select(trajectories, &split.validation);
    let images = camera_input(config.model.frame.image.as_ref())?;
    let report = train_stage(
        &mut model,
        images,
        None,
        &train,
        &val,
        shape,
        scaling,
        &config.fit,
        &dir.join("ff.ckpt"),
        progress,
    )?;
    Ok((model, report))
}

/// Writes `model` to `path` with `config` and `scaling` in its metadata.
pub fn save_dynamics<M: DynamicsNet>(
    model: &M,
    config: &M::Config,
    scaling: &StateScaling,
    path: &Path,
) -> Result<()> {
    let json = |v: serde_json::Result<String>| {
        v.map_err(|e| Error::InvalidConfig { field: "metadata".into(), reason: e.to_string() })
    };
    let mut meta = BTreeMap::new();
    meta.insert("task".to_string(), M::TASK.to_string());
    meta.insert("config".to_string(), json(serde_json::to_string(config))?);
    meta.insert("scaling".to_string(), json(serde_json::to_string(scaling))?);
    Ok(excavo_nn::io::save(model, path, &meta)?)
}

/// Loads a model written by [`save_dynamics`] that must have `config` (sizes and modalities)
/// and, when given, `scaling`; a mismatch is an error naming what differs.
pub fn load_dynamics<M: DynamicsNet>(
    path: &Path,
    config: &M::Config,
    scaling: Option<&StateScaling>,
) -> Result<(M, StateScaling)> {
    let bad = |reason: String| Error::InvalidConfig { field: path.display().to_string(), reason };
    let meta = excavo_nn::io::read_metadata(path)?;
    if meta.get("task").map(String::as_str) != Some(M::TASK) {
        return Err(bad(format!("not a {} model (task {:?})", M::TASK, meta.get("task"))));
    }
    let parse = |name: &str| meta.get(name).ok_or_else(|| bad(format!("no `{name}` metadata")));
    let stored: M::Config = serde_json::from_str(parse("config")?)
        .map_err(|e| bad(format!("`config` metadata: {e}")))?;
    let stored_scaling: StateScaling = serde_json::from_str(parse("scaling")?)
        .map_err(|e| bad(format!("`scaling` metadata: {e}")))?;
    let (a, b) = (modalities(M::frame_config(&stored)), modalities(M::frame_config(config)));
    if a != b {
        return Err(bad(format!("modalities differ: the file's {a:?}, asked for {b:?}")));
    }
    if stored != *config {
        return Err(bad(format!("sizes differ: the file's {stored:?}, asked for {config:?}")));
    }
    if let Some(s) = scaling
        && *s != stored_scaling
    {
        return Err(bad(format!(
            "state statistics differ: the file's {stored_scaling:?}, the dataset's {s:?}"
        )));
    }
    let mut model = M::build(config, &mut excavo_nn::rng_from_seed(0))?;
    excavo_nn::io::load(&mut model, path)?;
    Ok((model, stored_scaling))
}

/// Which modalities a frame encoder reads: image, pose, wrench.
fn modalities(c: &FrameEncoderConfig) -> [bool; 3] {
    [c.image.is_some(), c.pose_feature.is_some(), c.wrench_feature.is_some()]
}
