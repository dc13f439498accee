//! zhu-rocks' dynamics learning stages (Sec. VI-B): the image encoders pretrained on auxiliary
//! tasks, every model of Table I and Fig. 5 trained (one unit each, resumable per unit and per
//! epoch), then evaluated on the test split in physical units.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use excavo_nn::Module;
use excavo_nn::layers::ImageEncoderConfig;
use excavo_nn::models::{FeedForwardConfig, FeedForwardDynamics, Seq2SeqConfig, Seq2SeqDynamics};
use excavo_nn::train::FitConfig;
use excavo_plan::collection::CollectionSummary;
use excavo_plan::dataset::{TrajectorySplit, WindowShape, prepare_dataset, select};
use excavo_plan::dynamics_evaluation::{
    Snapshot, TestErrors, eval_features, rnn_grid, snapshots, test_errors,
};
use excavo_plan::dynamics_training::{
    FfTraining, ImageInit, RnnTraining, load_dynamics, save_dynamics, train_ff, train_rnn,
};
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

/// The dynamics models' training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct DynamicsStage {
    /// Seeds per Table I row (the issue: at least 3).
    pub(crate) seeds: usize,
    /// The RNN's stage 1 (horizon 1).
    pub(crate) stage1: FitConfig,
    /// The RNN's stage 2 (the window's horizon).
    pub(crate) stage2: FitConfig,
    /// The FF baseline's one stage.
    pub(crate) ff: FitConfig,
    /// FF's history lengths (the paper: 1, 3, 5).
    pub(crate) ff_histories: Vec<usize>,
    /// FF's horizon (the paper: 5).
    pub(crate) ff_horizon: usize,
    /// Fig. 5's largest history and horizon (the paper: 7).
    pub(crate) grid: usize,
}

impl DynamicsStage {
    /// Checks the ranges.
    pub(crate) fn validate(&self, window: WindowShape) -> anyhow::Result<()> {
        for f in [&self.stage1, &self.stage2, &self.ff] {
            f.validate()?;
        }
        anyhow::ensure!((1..=20).contains(&self.seeds), "dynamics.seeds: need 1 to 20");
        anyhow::ensure!(
            (1..=20).contains(&self.ff_horizon)
                && self.ff_histories.iter().all(|h| (1..=20).contains(h)),
            "dynamics.ff_histories and ff_horizon: need 1 to 20"
        );
        anyhow::ensure!(
            (1..=window.history.max(window.horizon)).contains(&self.grid),
            "dynamics.grid: need 1 to the window's larger side ({window:?})"
        );
        Ok(())
    }
}

/// A Table I row (or the final model, or an FF model).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub(crate) enum Variant {
    /// Image, pose and wrench.
    All,
    /// Pose and wrench.
    NoVision,
    /// Image and pose.
    NoTactile,
    /// Pose only.
    Neither,
    /// The height-map encoder, frozen.
    HeightMapFrozen,
    /// The height-map encoder, fine-tuned.
    HeightMapTuned,
    /// The reconstruction encoder, frozen.
    ReconstructionFrozen,
    /// The FF baseline.
    FeedForward,
    /// All modalities on train + test, stopped at the best validation loss (for planning).
    Final,
}

impl Variant {
    /// The Table I rows, in the paper's order with ours after.
    pub(crate) const TABLE: [Variant; 7] = [
        Self::All,
        Self::ReconstructionFrozen,
        Self::NoVision,
        Self::NoTactile,
        Self::Neither,
        Self::HeightMapFrozen,
        Self::HeightMapTuned,
    ];

    /// Its name in files and reports.
    pub(crate) fn name(self) -> &'static str {
        match self {
            Self::All => "all",
            Self::NoVision => "no-vision",
            Self::NoTactile => "no-tactile",
            Self::Neither => "neither",
            Self::HeightMapFrozen => "height-map-frozen",
            Self::HeightMapTuned => "height-map-tuned",
            Self::ReconstructionFrozen => "reconstruction-frozen",
            Self::FeedForward => "ff",
            Self::Final => "final",
        }
    }

    fn pretrained(self) -> Option<(PretrainTask, bool)> {
        match self {
            Self::HeightMapFrozen => Some((PretrainTask::HeightMap, true)),
            Self::HeightMapTuned => Some((PretrainTask::HeightMap, false)),
            Self::ReconstructionFrozen => Some((PretrainTask::Reconstruction, true)),
            _ => None,
        }
    }
}

/// One model to train.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Unit {
    /// Folder and report name.
    pub(crate) name: String,
    /// Which model.
    pub(crate) variant: Variant,
    /// Initialisation and shuffle seed.
    pub(crate) seed: u64,
    /// Its history and horizon.
    pub(crate) shape: WindowShape,
}

/// Every model of the stage, in order: the Table I rows per seed, the FF models, the final one.
pub(crate) fn units(config: &Config) -> Vec<Unit> {
    let d = &config.dynamics;
    let window = config.dataset.window;
    let mut out = Vec::new();
    for seed in 0..d.seeds as u64 {
        for v in Variant::TABLE {
            out.push(Unit {
                name: format!("{}-seed{seed}", v.name()),
                variant: v,
                seed,
                shape: window,
            });
        }
    }
    for &h in &d.ff_histories {
        let shape = WindowShape { history: h, horizon: d.ff_horizon };
        out.push(Unit { name: format!("ff-l{h}"), variant: Variant::FeedForward, seed: 0, shape });
    }
    out.push(Unit { name: "final".into(), variant: Variant::Final, seed: 0, shape: window });
    out
}

/// The image encoder every model with vision uses.
pub(crate) fn image_encoder() -> ImageEncoderConfig {
    Seq2SeqConfig::zhu_rocks(1, true)
        .frame
        .image
        .unwrap_or_else(|| ImageEncoderConfig::small(64, 64))
}

/// The RNN's config for `variant` at `shape`.
pub(crate) fn rnn_config(variant: Variant, shape: WindowShape) -> Seq2SeqConfig {
    let mut c = Seq2SeqConfig::zhu_rocks(shape.horizon, true);
    c.history = shape.history;
    if matches!(variant, Variant::NoVision | Variant::Neither) {
        c.frame.image = None;
    }
    if matches!(variant, Variant::NoTactile | Variant::Neither) {
        c.frame.wrench_feature = None;
    }
    c
}

/// The FF config at `shape`.
pub(crate) fn ff_config(shape: WindowShape) -> FeedForwardConfig {
    FeedForwardConfig::zhu_rocks(shape.history, shape.horizon, true)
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
    let encoder = image_encoder();
    let pre = PretrainConfig {
        fit: p.fit.clone(),
        seed: p.seed,
        validation: p.validation,
        reconstruction_size: p.reconstruction_size,
    };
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
        grid_points: samples.first().map_or(0, |s| s.heights.len()),
        tasks,
        record_s,
    };
    let counts: Vec<(&str, f64)> = vec![("images", samples.len() as f64)];
    StageOutput::new(&summary, &counts)
}

/// One trained model, as the training stage lists it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Trained {
    /// The unit.
    pub(crate) unit: Unit,
    /// Parameters beyond the per-frame encoders, and in all.
    pub(crate) params: [usize; 2],
    /// Epochs run per stage.
    pub(crate) epochs: Vec<usize>,
    /// Best epoch and validation loss (normalised, training's loss) of the last stage.
    pub(crate) best: (usize, Option<f64>),
    /// Per-epoch training and validation losses of each stage.
    pub(crate) curves: Vec<Vec<(f64, Option<f64>)>>,
    /// Wall time (s) of this unit's training.
    pub(crate) wall_s: f64,
}

impl Trained {
    /// The record of `unit`'s stages `fits` (wall time set by the caller).
    fn new(unit: &Unit, params: [usize; 2], fits: &[&excavo_nn::train::FitReport]) -> Self {
        Self {
            unit: unit.clone(),
            params,
            epochs: fits.iter().map(|f| f.epochs.len()).collect(),
            best: fits.last().map_or((0, None), |f| (f.best_epoch, f.best_val_loss)),
            curves: fits
                .iter()
                .map(|f| f.epochs.iter().map(|e| (e.train_loss, e.val_loss)).collect())
                .collect(),
            wall_s: 0.0,
        }
    }
}

/// What the training stage reports.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct TrainSummary {
    /// The models, in unit order.
    pub(crate) models: Vec<Trained>,
}

fn model_file(dir: &Path, unit: &Unit) -> PathBuf {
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
    let d = &config.dynamics;
    let all = units(config);
    let epochs_of = |u: &Unit| match u.variant {
        Variant::FeedForward => d.ff.epochs,
        _ => d.stage1.epochs + d.stage2.epochs,
    };
    let shard = env.shard;
    let mine: Vec<&Unit> =
        all.iter().enumerate().filter(|(u, _)| shard.owns(*u)).map(|p| p.1).collect();
    let total: u64 = mine.iter().map(|u| epochs_of(u) as u64).sum();
    let mut done = 0u64;
    let mut models = Vec::new();
    for unit in mine {
        let unit_dir = env.dir.join("units").join(&unit.name);
        std::fs::create_dir_all(&unit_dir)?;
        std::fs::create_dir_all(env.dir.join("models"))?;
        let record = unit_dir.join("trained.json");
        if record.exists() {
            models.push(serde_json::from_slice(&std::fs::read(&record)?)?);
            done += epochs_of(unit) as u64;
            continue;
        }
        let start = Instant::now();
        let base = done;
        let sink = env.sink();
        let mut progress =
            |n: usize| sink(Progress::new(base + n as u64, total, "training epochs"));
        let trained = match unit.variant {
            Variant::FeedForward => {
                let ff =
                    FfTraining { model: ff_config(unit.shape), fit: d.ff.clone(), seed: unit.seed };
                let mut n = 0;
                let (model, fit) = train_ff(
                    &ff,
                    &trajectories,
                    &report.split,
                    report.scaling,
                    &unit_dir,
                    &mut |_| {
                        n += 1;
                        progress(n)
                    },
                )?;
                save_dynamics::<FeedForwardDynamics>(
                    &model,
                    &ff.model,
                    &report.scaling,
                    &model_file(&env.dir, unit),
                )?;
                let params = [model.num_params() - model.frame.num_params(), model.num_params()];
                Trained::new(unit, params, &[&fit])
            }
            v => {
                let model_config = rnn_config(v, unit.shape);
                let rnn = RnnTraining {
                    model: model_config.clone(),
                    stage1: FitConfig { seed: unit.seed, ..d.stage1.clone() },
                    stage2: FitConfig { seed: unit.seed, ..d.stage2.clone() },
                    seed: unit.seed,
                };
                let image = match v.pretrained() {
                    Some((PretrainTask::HeightMap, frozen)) => {
                        ImageInit::Pretrained { encoder: &height, frozen }
                    }
                    Some((PretrainTask::Reconstruction, frozen)) => {
                        ImageInit::Pretrained { encoder: &recon, frozen }
                    }
                    None => ImageInit::Fresh,
                };
                let split = if v == Variant::Final {
                    with_test_in_training(&report.split)
                } else {
                    report.split.clone()
                };
                let mut n = 0;
                let (model, fits) = train_rnn(
                    &rnn,
                    &trajectories,
                    &split,
                    report.scaling,
                    image,
                    &unit_dir,
                    &mut |_, _| {
                        n += 1;
                        progress(n)
                    },
                )?;
                save_dynamics::<Seq2SeqDynamics>(
                    &model,
                    &model_config,
                    &report.scaling,
                    &model_file(&env.dir, unit),
                )?;
                let params = [model.num_params() - model.frame.num_params(), model.num_params()];
                Trained::new(unit, params, &[&fits.stage1, &fits.stage2])
            }
        };
        let trained = Trained { wall_s: start.elapsed().as_secs_f64(), ..trained };
        excavo_sim::stage::write_atomic(&record, &serde_json::to_vec_pretty(&trained)?)?;
        done += epochs_of(unit) as u64;
        models.push(trained);
    }
    let n = models.len() as f64;
    StageOutput::new(&TrainSummary { models }, &[("models", n)])
}

/// The split with the test trajectories moved into training (the paper's final model).
fn with_test_in_training(split: &TrajectorySplit) -> TrajectorySplit {
    let mut s = split.clone();
    s.train.append(&mut s.test);
    s.train.sort_unstable();
    s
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
}

/// What the evaluation stage reports.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct EvalSummary {
    /// Every model.
    pub(crate) models: Vec<Evaluated>,
    /// Fig. 5: the seed-0 all-modalities RNN at every (l, k) up to the grid size.
    pub(crate) grid: Vec<TestErrors>,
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
    let all = units(config);
    let mut models = Vec::new();
    let mut grid = Vec::new();
    let mut along = None;
    for (i, unit) in all.iter().enumerate() {
        env.sink()(Progress::new(i as u64, all.len() as u64, "models evaluated"));
        let path = model_file(&train_dir, unit);
        let on = if unit.variant == Variant::Final { &val } else { &test };
        let errors = match unit.variant {
            Variant::FeedForward => {
                let (mut m, _) = load_dynamics::<FeedForwardDynamics>(
                    &path,
                    &ff_config(unit.shape),
                    Some(&report.scaling),
                )?;
                let f = eval_features(&mut m, on)?;
                test_errors(&mut m, on, unit.shape, report.scaling, f.as_ref())?
            }
            v => {
                let (mut m, _) = load_dynamics::<Seq2SeqDynamics>(
                    &path,
                    &rnn_config(v, unit.shape),
                    Some(&report.scaling),
                )?;
                let f = eval_features(&mut m, on)?;
                let e = test_errors(&mut m, on, unit.shape, report.scaling, f.as_ref())?;
                if v == Variant::All && unit.seed == 0 {
                    let g: Vec<usize> = (1..=config.dynamics.grid).collect();
                    grid = rnn_grid(&m, &test, report.scaling, &g, &g)?;
                    along = fig6(&mut m, unit.shape, &test, report.scaling)?;
                }
                e
            }
        };
        models.push(Evaluated { unit: unit.clone(), errors });
    }
    let windows = excavo_plan::dataset::windows(&test, config.dataset.window)?.windows.len();
    let summary = EvalSummary { models, grid, along, test: (test.len(), windows) };
    StageOutput::new(&summary, &[("models", all.len() as f64)])
}

/// Predictions at four instants, evenly spread, of the longest test trajectory.
fn fig6(
    model: &mut Seq2SeqDynamics,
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
    let path = t.steps.iter().map(|s| (s.state.pose.x, s.state.pose.z)).collect();
    Ok(Some(Along { trajectory: t.id, path, snapshots: snaps }))
}
