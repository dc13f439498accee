//! zhu-rocks' dynamics study (Sec. VI-B) as units a driver runs one by one or side by side:
//! every model of Table I (the modality ablation and the pretrained-encoder rows, per seed),
//! the FF baseline of Fig. 5 and the final model for planning, each trained with
//! [`crate::dynamics_training`] into its own folder (resumable) and evaluated with
//! [`crate::dynamics_evaluation`]. [`train_units`] trains several units side by side, one per
//! thread: each unit is seeded on its own and trains on one core, so the thread count changes
//! how fast the study runs, never what it finds.

use std::path::Path;

use excavo_nn::Module;
use excavo_nn::layers::{ImageEncoder, ImageEncoderConfig};
use excavo_nn::models::{FeedForwardConfig, FeedForwardDynamics, Seq2SeqConfig, Seq2SeqDynamics};
use excavo_nn::train::{FitConfig, FitReport};
use excavo_sim::rocks::{CameraInput, PrimitiveParams, RocksConfig, Trajectory};
use serde::{Deserialize, Serialize};

use crate::dataset::{TrajectorySplit, WindowShape};
use crate::dynamics_evaluation::{TestErrors, eval_features, test_errors};
use crate::dynamics_training::{
    FfTraining, ImageInit, RnnTraining, load_dynamics, save_dynamics, train_ff, train_rnn,
};
use crate::learned::StateScaling;
use crate::pretraining::PretrainTask;
use crate::{Error, Result};

/// The study: seeds, schedules, the FF models and Fig. 5's grid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudyConfig {
    /// Seeds per Table I row (the issue: at least 3).
    pub seeds: usize,
    /// The RNN's stage 1 (horizon 1).
    pub stage1: FitConfig,
    /// The RNN's stage 2 (the window's horizon).
    pub stage2: FitConfig,
    /// The FF baseline's one stage.
    pub ff: FitConfig,
    /// FF's history lengths (the paper: 1, 3, 5).
    pub ff_histories: Vec<usize>,
    /// FF's horizon (the paper: 5).
    pub ff_horizon: usize,
    /// Fig. 5's largest history and horizon (the paper: 7).
    pub grid: usize,
    /// What the RNN's pose head predicts (ours, docs/papers.md).
    pub pose_output: PoseOutput,
    /// Units trained at once, one per thread (how fast, not what: results do not depend on it).
    pub threads: usize,
}

/// What the RNN's pose head predicts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PoseOutput {
    /// The pose itself (normalised).
    Absolute,
    /// Each step's pose change, summed onto the current pose
    /// ([`Seq2SeqConfig::residual_pose`]).
    Change,
    /// Each step's correction to its primitive's nominal displacement, summed onto the current
    /// pose ([`Seq2SeqConfig::pose_prior`]): the untrained model is kinematics.
    KinematicResidual,
}

impl StudyConfig {
    /// The RNN's pose prior under this study: each action's nominal displacement in the
    /// model's normalised units (`None` unless [`PoseOutput::KinematicResidual`]).
    pub fn pose_prior(
        &self,
        primitives: &PrimitiveParams,
        scaling: &StateScaling,
    ) -> Option<Vec<[f32; 4]>> {
        (self.pose_output == PoseOutput::KinematicResidual)
            .then(|| crate::kinematic::normalised_displacements(primitives, scaling))
    }

    /// Checks the ranges.
    pub fn validate(&self, window: WindowShape) -> Result<()> {
        for f in [&self.stage1, &self.stage2, &self.ff] {
            f.validate()?;
        }
        let bad = |field: &str, reason: String| {
            Err(Error::InvalidConfig { field: format!("dynamics.{field}"), reason })
        };
        if !(1..=20).contains(&self.seeds) {
            return bad("seeds", format!("{}: need 1 to 20", self.seeds));
        }
        if !(1..=256).contains(&self.threads) {
            return bad("threads", format!("{}: need 1 to 256", self.threads));
        }
        if !(1..=20).contains(&self.ff_horizon)
            || !self.ff_histories.iter().all(|h| (1..=20).contains(h))
        {
            return bad("ff_histories", "history lengths and ff_horizon: need 1 to 20".into());
        }
        if !(1..=window.history.max(window.horizon)).contains(&self.grid) {
            return bad(
                "grid",
                format!("{}: need 1 to the window's larger side ({window:?})", self.grid),
            );
        }
        Ok(())
    }
}

/// A Table I row (or the final model, or an FF model).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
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
    /// Image with its height channel (an RGB-D camera), pose and wrench (ours).
    AllRgbd,
    /// Image with its height channel and pose (ours).
    NoTactileRgbd,
    /// The FF baseline.
    FeedForward,
    /// All modalities on train + test, stopped at the best validation loss (for planning).
    Final,
}

impl Variant {
    /// The Table I rows, in the paper's order with ours after.
    pub const TABLE: [Variant; 9] = [
        Self::All,
        Self::ReconstructionFrozen,
        Self::NoVision,
        Self::NoTactile,
        Self::Neither,
        Self::HeightMapFrozen,
        Self::HeightMapTuned,
        Self::AllRgbd,
        Self::NoTactileRgbd,
    ];

    /// Its name in files and reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::All => "all",
            Self::NoVision => "no-vision",
            Self::NoTactile => "no-tactile",
            Self::Neither => "neither",
            Self::HeightMapFrozen => "height-map-frozen",
            Self::HeightMapTuned => "height-map-tuned",
            Self::ReconstructionFrozen => "reconstruction-frozen",
            Self::AllRgbd => "all-rgbd",
            Self::NoTactileRgbd => "no-tactile-rgbd",
            Self::FeedForward => "ff",
            Self::Final => "final",
        }
    }

    /// The pretrained encoder it starts from, and whether it stays frozen.
    pub fn pretrained(self) -> Option<(PretrainTask, bool)> {
        match self {
            Self::HeightMapFrozen => Some((PretrainTask::HeightMap, true)),
            Self::HeightMapTuned => Some((PretrainTask::HeightMap, false)),
            Self::ReconstructionFrozen => Some((PretrainTask::Reconstruction, true)),
            _ => None,
        }
    }

    /// What it reads from the camera (`None`: no vision).
    pub fn camera_input(self) -> Option<CameraInput> {
        match self {
            Self::NoVision | Self::Neither => None,
            Self::AllRgbd | Self::NoTactileRgbd => Some(CameraInput::RgbHeight),
            _ => Some(CameraInput::Rgb),
        }
    }
}

/// One model to train.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Unit {
    /// Folder and report name.
    pub name: String,
    /// Which model.
    pub variant: Variant,
    /// Initialisation and shuffle seed.
    pub seed: u64,
    /// Its history and horizon.
    pub shape: WindowShape,
}

/// Every model of the study, in order: the Table I rows per seed at `window`, the FF models,
/// the final one.
pub fn units(d: &StudyConfig, window: WindowShape) -> Vec<Unit> {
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

/// The image encoder every model with colour vision uses (the RGB-D rows: the same with a
/// fourth input channel).
pub fn image_encoder() -> ImageEncoderConfig {
    Seq2SeqConfig::zhu_rocks(1, true)
        .frame
        .image
        .unwrap_or_else(|| ImageEncoderConfig::small(48, 64).for_images(3, 48, 96))
}

/// Checks that `world`'s camera takes the images [`image_encoder`] reads (a world recorded at
/// another resolution fails only at pretraining, after its collection).
pub fn check_camera(world: &RocksConfig) -> Result<()> {
    let [h, w] = image_encoder().image_shape();
    let resolution = world.camera.resolution;
    if resolution != [w, h] {
        return Err(Error::InvalidConfig {
            field: "world.camera.resolution".into(),
            reason: format!("{resolution:?}: the image encoder takes {w} x {h} images"),
        });
    }
    Ok(())
}

/// The RNN's config for `variant` at `shape` in `study`, with `prior` from
/// [`StudyConfig::pose_prior`].
pub fn rnn_config(
    study: &StudyConfig,
    variant: Variant,
    shape: WindowShape,
    prior: Option<Vec<[f32; 4]>>,
) -> Seq2SeqConfig {
    let mut c = Seq2SeqConfig::zhu_rocks(shape.horizon, true);
    c.history = shape.history;
    c.residual_pose = study.pose_output != PoseOutput::Absolute;
    c.pose_prior = prior;
    c.frame.image = match variant.camera_input() {
        None => None,
        Some(input) => c.frame.image.map(|e| {
            let [h, w] = e.image_shape();
            e.for_images(input.channels(), h, w)
        }),
    };
    if matches!(variant, Variant::NoTactile | Variant::Neither | Variant::NoTactileRgbd) {
        c.frame.wrench_feature = None;
    }
    c
}

/// The FF config at `shape`.
pub fn ff_config(shape: WindowShape) -> FeedForwardConfig {
    FeedForwardConfig::zhu_rocks(shape.history, shape.horizon, true)
}

/// One trained model, as the training stage lists it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Trained {
    /// The unit.
    pub unit: Unit,
    /// Parameters beyond the per-frame encoders, and in all.
    pub params: [usize; 2],
    /// Epochs run per stage.
    pub epochs: Vec<usize>,
    /// Best epoch and validation loss (normalised, training's loss) of the last stage.
    pub best: (usize, Option<f64>),
    /// Per-epoch training and validation losses of each stage.
    pub curves: Vec<Vec<(f64, Option<f64>)>>,
    /// Wall time (s) of this unit's training.
    pub wall_s: f64,
}

impl Trained {
    /// The record of `unit`'s stages `fits` (wall time set by the caller).
    pub fn new(unit: &Unit, params: [usize; 2], fits: &[&FitReport]) -> Self {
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

/// The pretrained encoders the study's rows start from.
#[derive(Clone, Copy, Debug)]
pub struct Encoders<'a> {
    /// Pretrained on the height map.
    pub height_map: &'a ImageEncoder,
    /// Pretrained on reconstruction.
    pub reconstruction: &'a ImageEncoder,
}

/// The split with the test trajectories moved into training (the paper's final model).
pub fn with_test_in_training(split: &TrajectorySplit) -> TrajectorySplit {
    let mut s = split.clone();
    s.train.append(&mut s.test);
    s.train.sort_unstable();
    s
}

/// Epochs `unit` trains for (both RNN stages together).
pub fn epochs_of(study: &StudyConfig, unit: &Unit) -> usize {
    match unit.variant {
        Variant::FeedForward => study.ff.epochs,
        _ => study.stage1.epochs + study.stage2.epochs,
    }
}

/// Trains `unit` on `split` (the final model: with the test trajectories added), its
/// checkpoints in `dir`, and saves the model to `model_path`; `progress` counts its epochs.
/// `primitives` are the world's (the kinematic prior's displacements).
#[allow(clippy::too_many_arguments)]
pub fn train_unit(
    unit: &Unit,
    study: &StudyConfig,
    primitives: &PrimitiveParams,
    trajectories: &[Trajectory],
    split: &TrajectorySplit,
    scaling: StateScaling,
    encoders: Encoders<'_>,
    dir: &Path,
    model_path: &Path,
    progress: &mut dyn FnMut(usize),
) -> Result<Trained> {
    let mut n = 0;
    let mut tick = || {
        n += 1;
        progress(n)
    };
    if unit.variant == Variant::FeedForward {
        let ff =
            FfTraining { model: ff_config(unit.shape), fit: study.ff.clone(), seed: unit.seed };
        let (model, fit) = train_ff(&ff, trajectories, split, scaling, dir, &mut |_| tick())?;
        save_dynamics::<FeedForwardDynamics>(&model, &ff.model, &scaling, model_path)?;
        let params = [model.num_params() - model.frame.num_params(), model.num_params()];
        return Ok(Trained::new(unit, params, &[&fit]));
    }
    let prior = study.pose_prior(primitives, &scaling);
    let model_config = rnn_config(study, unit.variant, unit.shape, prior);
    let rnn = RnnTraining {
        model: model_config.clone(),
        stage1: FitConfig { seed: unit.seed, ..study.stage1.clone() },
        stage2: FitConfig { seed: unit.seed, ..study.stage2.clone() },
        seed: unit.seed,
    };
    let image = match unit.variant.pretrained() {
        Some((PretrainTask::HeightMap, frozen)) => {
            ImageInit::Pretrained { encoder: encoders.height_map, frozen }
        }
        Some((PretrainTask::Reconstruction, frozen)) => {
            ImageInit::Pretrained { encoder: encoders.reconstruction, frozen }
        }
        None => ImageInit::Fresh,
    };
    let split =
        if unit.variant == Variant::Final { with_test_in_training(split) } else { split.clone() };
    let (model, fits) =
        train_rnn(&rnn, trajectories, &split, scaling, image, dir, &mut |_, _| tick())?;
    save_dynamics::<Seq2SeqDynamics>(&model, &model_config, &scaling, model_path)?;
    let params = [model.num_params() - model.frame.num_params(), model.num_params()];
    Ok(Trained::new(unit, params, &[&fits.stage1, &fits.stage2]))
}

/// How [`train_units`] trains one unit: the unit, and a callback it calls with the epochs it
/// has finished.
pub type TrainOne<'a, E> =
    dyn Fn(&Unit, &mut dyn FnMut(usize)) -> std::result::Result<Trained, E> + Sync + 'a;

/// Trains `units` with `train` on `threads` threads at once, each thread taking the next unit
/// as it finishes one; returns the records in unit order. `train` gets a unit and a callback it
/// calls with the epochs it has finished; `progress` is called on this thread with the epochs
/// finished over all units. The first error stops the units not yet started and is returned
/// once the running ones end.
pub fn train_units<E: Send>(
    units: &[&Unit],
    threads: usize,
    train: &TrainOne<'_, E>,
    progress: &mut dyn FnMut(usize),
) -> std::result::Result<Vec<Trained>, E> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::sync::mpsc;
    enum Event<E> {
        Epochs(usize, usize),
        Done(usize, std::result::Result<Trained, E>),
    }
    let next = AtomicUsize::new(0);
    let n = units.len();
    let mut results: Vec<Option<std::result::Result<Trained, E>>> = (0..n).map(|_| None).collect();
    std::thread::scope(|scope| {
        let (tx, rx) = mpsc::channel::<Event<E>>();
        for _ in 0..threads.clamp(1, n.max(1)) {
            let (tx, next) = (tx.clone(), &next);
            scope.spawn(move || {
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(unit) = units.get(k) else { break };
                    let epochs = tx.clone();
                    let result = train(unit, &mut |e| {
                        let _ = epochs.send(Event::Epochs(k, e));
                    });
                    let failed = result.is_err();
                    if tx.send(Event::Done(k, result)).is_err() || failed {
                        next.store(n, Ordering::Relaxed);
                        break;
                    }
                }
            });
        }
        drop(tx);
        let mut epochs = vec![0usize; n];
        for event in rx {
            match event {
                Event::Epochs(k, e) => {
                    epochs[k] = e;
                    progress(epochs.iter().sum());
                }
                Event::Done(k, r) => results[k] = Some(r),
            }
        }
    });
    let mut out = Vec::with_capacity(n);
    for r in results {
        // A unit never started (after an error) has no result; the error is among the others.
        match r {
            Some(Ok(t)) => out.push(t),
            Some(Err(e)) => return Err(e),
            None => {}
        }
    }
    Ok(out)
}

/// `unit`'s model of `study` from `model_path` and its errors on `on` at its shape (`None`: no
/// window).
pub fn evaluate_unit(
    study: &StudyConfig,
    primitives: &PrimitiveParams,
    unit: &Unit,
    model_path: &Path,
    on: &[&Trajectory],
    scaling: StateScaling,
) -> Result<(Option<Seq2SeqDynamics>, Option<TestErrors>)> {
    if unit.variant == Variant::FeedForward {
        let (mut m, _) = load_dynamics::<FeedForwardDynamics>(
            model_path,
            &ff_config(unit.shape),
            Some(&scaling),
        )?;
        let f = eval_features(&mut m, on)?;
        return Ok((None, test_errors(&mut m, on, unit.shape, scaling, f.as_ref())?));
    }
    let prior = study.pose_prior(primitives, &scaling);
    let config = rnn_config(study, unit.variant, unit.shape, prior);
    let (mut m, _) = load_dynamics::<Seq2SeqDynamics>(model_path, &config, Some(&scaling))?;
    let f = eval_features(&mut m, on)?;
    let e = test_errors(&mut m, on, unit.shape, scaling, f.as_ref())?;
    Ok((Some(m), e))
}

/// `unit`'s RNN from `model_path` as the planners' model, and what it reads from the camera;
/// `scaling` (the dataset's statistics) must be the file's.
pub fn planning_model(
    study: &StudyConfig,
    primitives: &PrimitiveParams,
    unit: &Unit,
    model_path: &Path,
    scaling: StateScaling,
) -> Result<(crate::learned::Seq2SeqModel, Option<CameraInput>)> {
    let prior = study.pose_prior(primitives, &scaling);
    let config = rnn_config(study, unit.variant, unit.shape, prior);
    let (m, stored) = load_dynamics::<Seq2SeqDynamics>(model_path, &config, Some(&scaling))?;
    Ok((crate::learned::Seq2SeqModel::new(m, stored)?, unit.variant.camera_input()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn study() -> StudyConfig {
        let fit = FitConfig::zhu_rocks_stage1(0);
        StudyConfig {
            seeds: 3,
            stage1: fit.clone(),
            stage2: FitConfig::zhu_rocks_stage2(0),
            ff: fit,
            ff_histories: vec![1, 3, 5],
            ff_horizon: 5,
            grid: 7,
            pose_output: PoseOutput::KinematicResidual,
            threads: 2,
        }
    }

    #[test]
    fn the_units_are_every_row_per_seed_the_ff_models_and_the_final_one() {
        let window = WindowShape { history: 7, horizon: 7 };
        let all = units(&study(), window);
        assert_eq!(all.len(), 3 * Variant::TABLE.len() + 3 + 1);
        let mut names: Vec<&str> = all.iter().map(|u| u.name.as_str()).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), all.len(), "unique folders");
        let ff: Vec<_> = all.iter().filter(|u| u.variant == Variant::FeedForward).collect();
        assert!(ff.iter().all(|u| u.shape.horizon == 5));
        assert_eq!(epochs_of(&study(), ff[0]), 200);
        assert_eq!(epochs_of(&study(), &all[0]), 300);
        assert!(study().validate(window).is_ok());
        assert!(StudyConfig { grid: 8, ..study() }.validate(window).is_err());
        // The RGB-D rows read four channels of the same camera; the no-vision rows none.
        let prior = None;
        let rgbd = rnn_config(&study(), Variant::NoTactileRgbd, window, prior.clone());
        let image = rgbd.frame.image.unwrap();
        assert_eq!((image.in_channels, image.image_shape()), (4, image_encoder().image_shape()));
        assert!(rgbd.frame.wrench_feature.is_none());
        let rgb = rnn_config(&study(), Variant::All, window, prior.clone()).frame.image.unwrap();
        assert_eq!(rgb, image_encoder());
        assert!(rnn_config(&study(), Variant::NoVision, window, prior).frame.image.is_none());
    }

    /// Units run side by side come back in unit order, every one trained once, progress summed
    /// over them; an error is returned and stops the units not yet started.
    #[test]
    fn units_train_side_by_side_and_come_back_in_order() {
        let window = WindowShape { history: 7, horizon: 7 };
        let all = units(&study(), window);
        let refs: Vec<&Unit> = all.iter().collect();
        let calls = std::sync::atomic::AtomicUsize::new(0);
        let train = |u: &Unit, p: &mut dyn FnMut(usize)| -> std::result::Result<Trained, String> {
            calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            p(1);
            p(2);
            Ok(Trained::new(u, [0, 0], &[]))
        };
        let mut last = 0;
        let out = train_units(&refs, 3, &train, &mut |n| last = last.max(n)).unwrap();
        assert_eq!(out.iter().map(|t| &t.unit).collect::<Vec<_>>(), refs);
        assert_eq!(calls.load(std::sync::atomic::Ordering::Relaxed), refs.len());
        assert_eq!(last, 2 * refs.len(), "every unit's epochs counted");
        let failing =
            |u: &Unit, _: &mut dyn FnMut(usize)| -> std::result::Result<Trained, String> {
                if u.name == all[2].name {
                    Err(format!("{} failed", u.name))
                } else {
                    Ok(Trained::new(u, [0, 0], &[]))
                }
            };
        let err = train_units(&refs, 1, &failing, &mut |_| {}).unwrap_err();
        assert_eq!(err, format!("{} failed", all[2].name));
    }

    #[test]
    fn each_row_reads_its_modalities() {
        let shape = WindowShape { history: 7, horizon: 7 };
        let m = |v: Variant| {
            let f = rnn_config(&study(), v, shape, None).frame;
            [f.image.is_some(), f.pose_feature.is_some(), f.wrench_feature.is_some()]
        };
        assert_eq!(m(Variant::All), [true, true, true]);
        assert_eq!(m(Variant::NoVision), [false, true, true]);
        assert_eq!(m(Variant::NoTactile), [true, true, false]);
        assert_eq!(m(Variant::Neither), [false, true, false]);
        assert_eq!(m(Variant::HeightMapFrozen), [true, true, true]);
        assert_eq!(Variant::HeightMapFrozen.pretrained(), Some((PretrainTask::HeightMap, true)));
        assert_eq!(Variant::All.pretrained(), None);
        let split = TrajectorySplit {
            train: vec![0, 4],
            validation: vec![1],
            test: vec![2, 3],
            train_only: Vec::new(),
        };
        assert_eq!(with_test_in_training(&split).train, vec![0, 2, 3, 4]);
    }
}
