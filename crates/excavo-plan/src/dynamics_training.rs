//! zhu-rocks' RNN training (Sec. VI-B): stage 1 at horizon 1, stage 2 at the window's horizon,
//! one model re-shaped between them, each stage excavo-nn's `fit` with the best validation
//! epoch kept and a checkpoint it resumes from. The trained model is saved as safetensors with
//! its config, window and state statistics in the metadata; [`load_rnn`] refuses a file whose
//! config, modalities or statistics are not the ones asked for, naming which.

use std::collections::BTreeMap;
use std::path::Path;

use excavo_nn::models::{Seq2SeqConfig, Seq2SeqDynamics};
use excavo_nn::train::{Dataset, EpochRecord, FitConfig, FitReport, fit};
use excavo_sim::rocks::Trajectory;
use serde::{Deserialize, Serialize};

use crate::dataset::{DynamicsData, TrajectorySplit, WindowShape, select, windows};
use crate::learned::StateScaling;
use crate::{Error, Result};

/// What the weights file's `task` metadata says.
pub const TASK: &str = "ZhuRocksSeq2Seq";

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
/// trajectories (none: every epoch counts as the best), with `scaling` (the training split's);
/// checkpoints `rnn-stage1.ckpt` and `rnn-stage2.ckpt` in `dir` let an interrupted run resume.
/// `progress` gets each epoch with its stage (1 or 2).
pub fn train_rnn(
    config: &RnnTraining,
    trajectories: &[Trajectory],
    split: &TrajectorySplit,
    scaling: StateScaling,
    dir: &Path,
    progress: &mut dyn FnMut(u8, &EpochRecord),
) -> Result<(Seq2SeqDynamics, RnnReport)> {
    let (l, k) = (config.model.history, config.model.horizon);
    let images = config.model.frame.image.is_some();
    let mut model = config.model.init(&mut excavo_nn::rng_from_seed(config.seed))?;
    let train = select(trajectories, &split.train);
    let val = select(trajectories, &split.validation);
    let mut stage = |model: &mut Seq2SeqDynamics, horizon: usize, fit_config: &FitConfig, n: u8| {
        model.set_shape(l, horizon)?;
        let shape = WindowShape { history: l, horizon };
        let (tw, vw) = (windows(&train, shape)?, windows(&val, shape)?);
        let t = DynamicsData::new(train.iter().copied(), tw.windows, scaling, images)?;
        let v = DynamicsData::new(val.iter().copied(), vw.windows, scaling, images)?;
        let val = (!v.windows().is_empty()).then_some(&v as &dyn Dataset<_>);
        let ckpt = dir.join(format!("rnn-stage{n}.ckpt"));
        Ok::<_, Error>(fit(model, &t, val, fit_config, Some(&ckpt), &mut |e| progress(n, e))?)
    };
    let stage1 = stage(&mut model, 1, &config.stage1, 1)?;
    let stage2 = stage(&mut model, k, &config.stage2, 2)?;
    Ok((model, RnnReport { stage1, stage2 }))
}

/// Writes `model` to `path` with `config` and `scaling` in its metadata.
pub fn save_rnn(
    model: &Seq2SeqDynamics,
    config: &Seq2SeqConfig,
    scaling: &StateScaling,
    path: &Path,
) -> Result<()> {
    let json = |v: serde_json::Result<String>| {
        v.map_err(|e| Error::InvalidConfig { field: "metadata".into(), reason: e.to_string() })
    };
    let mut meta = BTreeMap::new();
    meta.insert("task".to_string(), TASK.to_string());
    meta.insert("config".to_string(), json(serde_json::to_string(config))?);
    meta.insert("scaling".to_string(), json(serde_json::to_string(scaling))?);
    Ok(excavo_nn::io::save(model, path, &meta)?)
}

/// Loads a model written by [`save_rnn`] that must have `config` (sizes and modalities) and,
/// when given, `scaling`; a mismatch is an error naming what differs.
pub fn load_rnn(
    path: &Path,
    config: &Seq2SeqConfig,
    scaling: Option<&StateScaling>,
) -> Result<(Seq2SeqDynamics, StateScaling)> {
    let bad = |reason: String| Error::InvalidConfig { field: path.display().to_string(), reason };
    let meta = excavo_nn::io::read_metadata(path)?;
    if meta.get("task").map(String::as_str) != Some(TASK) {
        return Err(bad(format!("not a {TASK} model (task {:?})", meta.get("task"))));
    }
    let parse = |name: &str| meta.get(name).ok_or_else(|| bad(format!("no `{name}` metadata")));
    let stored: Seq2SeqConfig = serde_json::from_str(parse("config")?)
        .map_err(|e| bad(format!("`config` metadata: {e}")))?;
    let stored_scaling: StateScaling = serde_json::from_str(parse("scaling")?)
        .map_err(|e| bad(format!("`scaling` metadata: {e}")))?;
    if stored.frame.image.is_some() != config.frame.image.is_some()
        || stored.frame.pose_feature.is_some() != config.frame.pose_feature.is_some()
        || stored.frame.wrench_feature.is_some() != config.frame.wrench_feature.is_some()
    {
        return Err(bad(format!(
            "modalities differ: the file's {:?}, asked for {:?}",
            modalities(&stored),
            modalities(config)
        )));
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
    let mut model = config.init(&mut excavo_nn::rng_from_seed(0))?;
    excavo_nn::io::load(&mut model, path)?;
    Ok((model, stored_scaling))
}

fn modalities(c: &Seq2SeqConfig) -> [bool; 3] {
    [c.frame.image.is_some(), c.frame.pose_feature.is_some(), c.frame.wrench_feature.is_some()]
}
