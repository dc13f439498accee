//! zhu-rocks' dynamics learning stages (Sec. VI-B): the image encoders pretrained on auxiliary
//! tasks, every unit of excavo-plan's `dynamics_study` trained (resumable per unit and per
//! epoch, sharded in place), then evaluated on the test split in physical units.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use excavo_nn::models::Seq2SeqDynamics;
use excavo_nn::train::FitConfig;
use excavo_plan::collection::CollectionSummary;
use excavo_plan::dataset::{WindowShape, prepare_dataset, select};
use excavo_plan::dynamics_evaluation::{
    Snapshot, TestErrors, kinematic_errors, kinematic_grid, kinematic_snapshots, rnn_grid,
    snapshots,
};
use excavo_plan::dynamics_study::{
    Encoders, Trained, Unit, Variant, epochs_of, evaluate_unit, image_encoder, train_unit,
    train_units, units,
};
use excavo_plan::image_readout::{PatchChannels, Readout, ReadoutConfig, patch_readout};
use excavo_plan::kinematic::KinematicModel;
use excavo_plan::pretraining::{
    AuxiliaryDataConfig, PretrainConfig, PretrainReport, PretrainTask, collect_auxiliary,
    load_encoder, pretrain_encoder, save_encoder,
};
use excavo_sim::stage::Progress;
use serde::{Deserialize, Serialize};

use super::{Config, LOG};
use crate::pipeline::{StageEnv, StageOutput};

/// The pretraining stage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct PretrainStage {
    /// The auxiliary images (fresh piles).
    pub(crate) data: AuxiliaryDataConfig,
    /// The training loop of both tasks.
    pub(crate) fit: FitConfig,
    /// Share of the piles held out.
    pub(crate) validation: f64,
    /// Side of the reconstruction target (px).
    pub(crate) reconstruction_size: usize,
    /// Seed of the initialisation.
    pub(crate) seed: u64,
}

impl PretrainStage {
    /// The library's pretraining config.
    pub(crate) fn training(&self) -> PretrainConfig {
        PretrainConfig {
            fit: self.fit.clone(),
            seed: self.seed,
            validation: self.validation,
            reconstruction_size: self.reconstruction_size,
        }
    }
}

/// What the pretraining stage reports.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct PretrainSummary {
    /// Auxiliary images recorded.
    pub(crate) images: usize,
    /// Height-map grid points per image.
    pub(crate) grid_points: usize,
    /// Each task's training.
    pub(crate) tasks: Vec<PretrainReport>,
    /// A linear reader's R² of the pile's height from each channel set's patches (runs before
    /// the readers have none).
    #[serde(default)]
    pub(crate) readouts: Vec<Readout>,
    /// Wall time of the recording (s).
    pub(crate) record_s: f64,
}

fn encoder_file(task: PretrainTask) -> String {
    format!("encoder-{}.safetensors", task.name())
}

/// Stage `pretrain`: records the auxiliary images and pretrains one encoder per task.
pub(crate) fn pretrain(config: &Config, env: &mut StageEnv<'_>) -> anyhow::Result<StageOutput> {
    let p = &config.pretrain;
    let start = Instant::now();
    let samples = collect_auxiliary(&p.data, env.sink())?;
    let record_s = start.elapsed().as_secs_f64();
    let readout = ReadoutConfig { validation: p.validation, ..ReadoutConfig::default() };
    let readouts = [false, true]
        .into_iter()
        .flat_map(|visible| PatchChannels::ALL.map(|channels| (channels, visible)))
        .map(|(channels, visible)| {
            patch_readout(&samples, &p.data.world.camera, channels, visible, &readout)
        })
        .filter_map(Result::transpose)
        .collect::<Result<Vec<_>, _>>()?;
    let encoder = image_encoder();
    let pre = p.training();
    let mut tasks = Vec::new();
    let total = 2 * p.fit.epochs as u64;
    for (i, task) in [PretrainTask::HeightMap, PretrainTask::Reconstruction].into_iter().enumerate()
    {
        let ckpt = env.file(&format!("{}.ckpt", task.name()));
        let done = (i as u64) * p.fit.epochs as u64;
        let sink = env.sink();
        let (enc, report) =
            pretrain_encoder(&encoder, task, &samples, &pre, Some(&ckpt), &mut |e| {
                sink(Progress::new(done + e.epoch as u64 + 1, total, "pretraining epochs"))
            })?;
        save_encoder(&enc, &encoder, task, &env.file(&encoder_file(task)))?;
        tasks.push(report);
    }
    let summary = PretrainSummary {
        images: samples.len(),
        grid_points: samples.first().map_or(0, |s| s.height_map.heights.len()),
        tasks,
        readouts,
        record_s,
    };
    let counts: Vec<(&str, f64)> = vec![("images", samples.len() as f64)];
    StageOutput::new(&summary, &counts)
}

/// What the training stage reports.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct TrainSummary {
    /// The models, in unit order.
    pub(crate) models: Vec<Trained>,
}

pub(super) fn model_file(dir: &Path, unit: &Unit) -> PathBuf {
    dir.join("models").join(format!("{}.safetensors", unit.name))
}

fn read_dataset(
    config: &Config,
    env: &StageEnv<'_>,
) -> anyhow::Result<(excavo_plan::dataset::DatasetReport, Vec<excavo_sim::rocks::Trajectory>)> {
    let dir = env.inputs.get("collect").context("no collect input")?;
    let bytes = std::fs::read(dir.join("summary.json"))?;
    let collected: CollectionSummary = serde_json::from_slice(&bytes)?;
    Ok(prepare_dataset(&dir.join(LOG), &collected.trajectories, &config.dataset)?)
}

/// Stage `train-dynamics`: every unit of [`units`] the shard owns (unit `u` belongs to shard
/// `u % N`; sharded in place, see `Sharding::InPlace`), each resumable: a finished one is read
/// back, an interrupted one continues from its checkpoints.
pub(crate) fn train(config: &Config, env: &mut StageEnv<'_>) -> anyhow::Result<StageOutput> {
    let (report, trajectories) = read_dataset(config, env)?;
    let pretrain_dir = env.inputs.get("pretrain").context("no pretrain input")?.clone();
    let encoder = image_encoder();
    let height = load_encoder(&pretrain_dir.join(encoder_file(PretrainTask::HeightMap)), &encoder)?;
    let recon =
        load_encoder(&pretrain_dir.join(encoder_file(PretrainTask::Reconstruction)), &encoder)?;
    let encoders = Encoders { height_map: &height, reconstruction: &recon };
    let d = &config.dynamics;
    let all = units(d, config.dataset.window);
    let shard = env.shard;
    let mine: Vec<&Unit> =
        all.iter().enumerate().filter(|(u, _)| shard.owns(*u)).map(|p| p.1).collect();
    let total: u64 = mine.iter().map(|u| epochs_of(d, u) as u64).sum();
    std::fs::create_dir_all(env.dir.join("models"))?;
    let dir = env.dir.clone();
    let record_of = |unit: &Unit| dir.join("units").join(&unit.name).join("trained.json");
    // A finished unit is read back; the others train `d.threads` at a time.
    let (finished, todo): (Vec<&Unit>, Vec<&Unit>) =
        mine.iter().partition(|u| record_of(u).exists());
    let done: u64 = finished.iter().map(|u| epochs_of(d, u) as u64).sum();
    let train_one = |unit: &Unit, epochs: &mut dyn FnMut(usize)| -> anyhow::Result<Trained> {
        let unit_dir = dir.join("units").join(&unit.name);
        std::fs::create_dir_all(&unit_dir)?;
        let start = Instant::now();
        let trained = train_unit(
            unit,
            d,
            &config.collect.world.primitives,
            &trajectories,
            &report.split,
            report.scaling,
            encoders,
            &unit_dir,
            &model_file(&dir, unit),
            epochs,
        )?;
        let trained = Trained { wall_s: start.elapsed().as_secs_f64(), ..trained };
        excavo_sim::stage::write_atomic(&record_of(unit), &serde_json::to_vec_pretty(&trained)?)?;
        Ok(trained)
    };
    let sink = env.sink();
    let trained = train_units(&todo, d.threads, &train_one, &mut |n| {
        sink(Progress::new(done + n as u64, total, "training epochs"))
    })?;
    let mut by_name: std::collections::BTreeMap<String, Trained> =
        trained.into_iter().map(|t| (t.unit.name.clone(), t)).collect();
    for unit in &finished {
        by_name
            .insert(unit.name.clone(), serde_json::from_slice(&std::fs::read(record_of(unit))?)?);
    }
    let models: Vec<Trained> = mine.iter().filter_map(|u| by_name.remove(&u.name)).collect();
    let n = models.len() as f64;
    StageOutput::new(&TrainSummary { models }, &[("models", n)])
}

/// One model's test errors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Evaluated {
    /// The unit.
    pub(crate) unit: Unit,
    /// On the test split at the unit's shape (for the final model, which trained on it: on the
    /// validation split).
    pub(crate) errors: Option<TestErrors>,
}

/// Fig. 6's trajectory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Along {
    /// The test trajectory's id.
    pub(crate) trajectory: u32,
    /// Its bucket path `(x, z)`, one point per state.
    pub(crate) path: Vec<(f64, f64)>,
    /// The predictions at four instants.
    pub(crate) snapshots: Vec<Snapshot>,
    /// The kinematic baseline's at the same instants.
    #[serde(default)]
    pub(crate) kinematic: Vec<Snapshot>,
}

/// What the evaluation stage reports.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct EvalSummary {
    /// Every model.
    pub(crate) models: Vec<Evaluated>,
    /// Fig. 5: the seed-0 all-modalities RNN at every (l, k) up to the grid size.
    pub(crate) grid: Vec<TestErrors>,
    /// The kinematic baseline (current pose plus nominal displacements, last force held) on the
    /// test split at the Table I shape.
    #[serde(default)]
    pub(crate) kinematic: Option<TestErrors>,
    /// The kinematic baseline at every cell of the grid.
    #[serde(default)]
    pub(crate) kinematic_grid: Vec<TestErrors>,
    /// Fig. 6.
    pub(crate) along: Option<Along>,
    /// Test trajectories and windows at the Table I shape.
    pub(crate) test: (usize, usize),
}

/// Stage `evaluate-dynamics`: every trained model on the test split, the grid and Fig. 6.
pub(crate) fn evaluate(config: &Config, env: &mut StageEnv<'_>) -> anyhow::Result<StageOutput> {
    let (report, trajectories) = read_dataset(config, env)?;
    let train_dir = env.inputs.get("train-dynamics").context("no train-dynamics input")?.clone();
    let test = select(&trajectories, &report.split.test);
    let val = select(&trajectories, &report.split.validation);
    let all = units(&config.dynamics, config.dataset.window);
    let baseline = KinematicModel::new(config.collect.world.primitives)?;
    let mut models = Vec::new();
    let mut grid = Vec::new();
    let mut along = None;
    for (i, unit) in all.iter().enumerate() {
        env.sink()(Progress::new(i as u64, all.len() as u64, "models evaluated"));
        // The final model trained on the test split: it is measured on validation.
        let on = if unit.variant == Variant::Final { &val } else { &test };
        let file = model_file(&train_dir, unit);
        let primitives = &config.collect.world.primitives;
        let (rnn, errors) =
            evaluate_unit(&config.dynamics, primitives, unit, &file, on, report.scaling)?;
        if let Some(mut m) = rnn.filter(|_| unit.variant == Variant::All && unit.seed == 0) {
            let g: Vec<usize> = (1..=config.dynamics.grid).collect();
            grid = rnn_grid(&m, &test, report.scaling, &g, &g)?;
            along = fig6(&mut m, &baseline, unit.shape, &test, report.scaling)?;
        }
        models.push(Evaluated { unit: unit.clone(), errors });
    }
    let windows = excavo_plan::dataset::windows(&test, config.dataset.window)?.windows.len();
    let g: Vec<usize> = (1..=config.dynamics.grid).collect();
    let summary = EvalSummary {
        models,
        grid,
        kinematic: kinematic_errors(&baseline, &test, config.dataset.window, report.scaling)?,
        kinematic_grid: kinematic_grid(&baseline, &test, report.scaling, &g, &g)?,
        along,
        test: (test.len(), windows),
    };
    StageOutput::new(&summary, &[("models", all.len() as f64)])
}

/// Predictions at four instants, evenly spread, of the longest test trajectory.
fn fig6(
    model: &mut Seq2SeqDynamics,
    baseline: &KinematicModel,
    shape: WindowShape,
    test: &[&excavo_sim::rocks::Trajectory],
    scaling: excavo_plan::learned::StateScaling,
) -> anyhow::Result<Option<Along>> {
    let Some(t) = test.iter().max_by_key(|t| (t.steps.len(), std::cmp::Reverse(t.id))) else {
        return Ok(None);
    };
    let last = t.steps.len().saturating_sub(shape.horizon + 1);
    if last == 0 {
        return Ok(None);
    }
    let steps: Vec<usize> = (0..4).map(|i| i * last / 3).collect();
    let snaps = snapshots(model, shape, t, scaling, &steps)?;
    let kinematic = kinematic_snapshots(baseline, shape, t, scaling, &steps)?;
    let path = t.steps.iter().map(|s| (s.state.pose.x, s.state.pose.z)).collect();
    Ok(Some(Along { trajectory: t.id, path, snapshots: snaps, kinematic }))
}
