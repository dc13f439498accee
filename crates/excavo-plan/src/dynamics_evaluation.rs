//! zhu-rocks' dynamics evaluation (Sec. VI-B): a trained model's errors on the test
//! trajectories in physical units (loss (1), position, angle, force; per horizon step), the
//! RNN over a grid of history lengths and horizons (Fig. 5: one model, re-shaped per cell), and
//! its predictions along one trajectory (Fig. 6). Evaluation runs in eval mode, so each image's
//! features are computed once ([`ImageFeatures`]) and shared by every window and cell. The
//! kinematic baseline ([`KinematicModel`]) is measured the same way, on the same windows.

use excavo_nn::Tensor;
use excavo_nn::models::{DynamicsBatch, Seq2SeqDynamics};
use excavo_sim::rocks::{CameraInput, Trajectory};
use serde::{Deserialize, Serialize};

use crate::dataset::{DynamicsData, ImageFeatures, PhysicalErrors, WindowShape, windows};
use crate::dynamics_training::DynamicsNet;
use crate::kinematic::KinematicModel;
use crate::learned::{StateScaling, state_array};
use crate::{Error, Result};

/// Windows per evaluation batch.
const BATCH: usize = 64;

/// A model's test errors at one window shape.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TestErrors {
    /// History length.
    pub history: usize,
    /// Horizon.
    pub horizon: usize,
    /// Windows evaluated.
    pub windows: usize,
    /// Per horizon step (index j is step j + 1).
    pub per_step: Vec<PhysicalErrors>,
    /// Over all steps.
    pub all: PhysicalErrors,
    /// Over each test trajectory's windows, by trajectory id (what intervals over the test
    /// data resample).
    #[serde(default)]
    pub per_trajectory: Vec<(u32, PhysicalErrors)>,
}

/// The features of `model`'s image encoder for `trajectories` (none without vision).
pub fn eval_features<M: DynamicsNet>(
    model: &mut M,
    trajectories: &[&Trajectory],
) -> Result<Option<ImageFeatures>> {
    match &model.frame_mut().image {
        Some(enc) => Ok(Some(ImageFeatures::compute(enc, trajectories)?)),
        None => Ok(None),
    }
}

/// `model`'s errors on `test` at `shape` (the model must predict `shape.horizon` steps from
/// `shape.history` frames), with `features` from [`eval_features`]; `None` when no window fits.
pub fn test_errors<M: DynamicsNet>(
    model: &mut M,
    test: &[&Trajectory],
    shape: WindowShape,
    scaling: StateScaling,
    features: Option<&ImageFeatures>,
) -> Result<Option<TestErrors>> {
    let features = match model_input(model)? {
        Some(input) => Some((
            input,
            features.ok_or_else(|| Error::InvalidHistory("no image features".into()))?,
        )),
        None => None,
    };
    // Eval mode reads the given features only with the encoder marked frozen.
    let was = std::mem::replace(&mut model.frame_mut().image_frozen, true);
    let result = errors_of(test, shape, scaling, features, &mut |b| model.predict(b));
    model.frame_mut().image_frozen = was;
    result
}

/// The kinematic baseline's errors on `test` at `shape`, on the windows a model is measured on.
pub fn kinematic_errors(
    baseline: &KinematicModel,
    test: &[&Trajectory],
    shape: WindowShape,
    scaling: StateScaling,
) -> Result<Option<TestErrors>> {
    let (l, k) = (shape.history, shape.horizon);
    errors_of(test, shape, scaling, None, &mut |b| baseline.predict_batch(b, l, k, &scaling))
}

/// What `model` reads from the camera.
fn model_input<M: DynamicsNet>(model: &mut M) -> Result<Option<CameraInput>> {
    let channels = model.frame_mut().image.as_ref().map(|e| e.in_channels());
    Ok(channels.map(CameraInput::from_channels).transpose()?)
}

/// The errors of the normalised predictions `predict` makes for the windows of `test` at
/// `shape` (with `features` in place of the images, for a predictor that reads them).
fn errors_of(
    test: &[&Trajectory],
    shape: WindowShape,
    scaling: StateScaling,
    features: Option<(CameraInput, &ImageFeatures)>,
    predict: &mut dyn FnMut(&DynamicsBatch) -> Result<Tensor>,
) -> Result<Option<TestErrors>> {
    let w = windows(test, shape)?;
    if w.windows.is_empty() {
        return Ok(None);
    }
    let n = w.windows.len();
    let images = features.map(|(input, _)| input);
    let mut data = DynamicsData::new(test.iter().copied(), w.windows, scaling, images)?;
    if let Some((_, f)) = features {
        data = data.with_image_features(f)?;
    }
    let (mut per_step, per_trajectory) = data.physical_errors_by_trajectory(BATCH, predict)?;
    let all = per_step.pop().unwrap_or_default();
    Ok(Some(TestErrors {
        history: shape.history,
        horizon: shape.horizon,
        windows: n,
        per_step,
        all,
        per_trajectory,
    }))
}

/// The kinematic baseline at every `(l, k)` of `histories` x `horizons` (Fig. 5's cells: it reads
/// only the last state, so l changes only which windows there are).
pub fn kinematic_grid(
    baseline: &KinematicModel,
    test: &[&Trajectory],
    scaling: StateScaling,
    histories: &[usize],
    horizons: &[usize],
) -> Result<Vec<TestErrors>> {
    let mut out = Vec::new();
    for &l in histories {
        for &k in horizons {
            let shape = WindowShape { history: l, horizon: k };
            out.extend(kinematic_errors(baseline, test, shape, scaling)?);
        }
    }
    Ok(out)
}

/// The RNN's test errors at every `(l, k)` of `histories` x `horizons`, re-shaping one trained
/// model (the paper's Fig. 5: one model trained at l = k = 7, not one per cell).
pub fn rnn_grid(
    model: &Seq2SeqDynamics,
    test: &[&Trajectory],
    scaling: StateScaling,
    histories: &[usize],
    horizons: &[usize],
) -> Result<Vec<TestErrors>> {
    let mut m = model.clone();
    let features = eval_features(&mut m, test)?;
    let mut out = Vec::new();
    for &l in histories {
        for &k in horizons {
            m.set_shape(l, k)?;
            let shape = WindowShape { history: l, horizon: k };
            if let Some(e) = test_errors(&mut m, test, shape, scaling, features.as_ref())? {
                out.push(e);
            }
        }
    }
    Ok(out)
}

/// The prediction made at one instant of a trajectory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    /// The step the prediction is made from (its last history state).
    pub step: usize,
    /// The true next states (x, y, z, pitch, force), physical units.
    pub truth: Vec<[f64; 7]>,
    /// The predicted ones.
    pub predicted: Vec<[f64; 7]>,
}

/// `model`'s predictions along `trajectory` from each step of `steps` (those with `k` states
/// after them; others are skipped), at the model's shape.
pub fn snapshots<M: DynamicsNet>(
    model: &mut M,
    shape: WindowShape,
    trajectory: &Trajectory,
    scaling: StateScaling,
    steps: &[usize],
) -> Result<Vec<Snapshot>> {
    let images = model_input(model)?;
    snapshots_of(shape, trajectory, scaling, steps, images, &mut |b| model.predict(b))
}

/// The kinematic baseline's predictions along `trajectory`, as [`snapshots`] gives a model's.
pub fn kinematic_snapshots(
    baseline: &KinematicModel,
    shape: WindowShape,
    trajectory: &Trajectory,
    scaling: StateScaling,
    steps: &[usize],
) -> Result<Vec<Snapshot>> {
    let (l, k) = (shape.history, shape.horizon);
    snapshots_of(shape, trajectory, scaling, steps, None, &mut |b| {
        baseline.predict_batch(b, l, k, &scaling)
    })
}

fn snapshots_of(
    shape: WindowShape,
    trajectory: &Trajectory,
    scaling: StateScaling,
    steps: &[usize],
    images: Option<CameraInput>,
    predict: &mut dyn FnMut(&DynamicsBatch) -> Result<Tensor>,
) -> Result<Vec<Snapshot>> {
    let all = windows(&[trajectory], shape)?.windows;
    let chosen: Vec<_> =
        all.into_iter().filter(|w| w.history.last().is_some_and(|s| steps.contains(s))).collect();
    if chosen.is_empty() {
        return Ok(Vec::new());
    }
    let at: Vec<usize> = chosen.iter().filter_map(|w| w.history.last().copied()).collect();
    let data = DynamicsData::new([trajectory], chosen, scaling, images)?;
    let idx: Vec<usize> = (0..at.len()).collect();
    let out = predict(&data.input(&idx)?)?;
    let k = shape.horizon;
    Ok(at
        .iter()
        .enumerate()
        .map(|(b, &step)| Snapshot {
            step,
            truth: data.truth(b),
            predicted: (0..k)
                .map(|j| state_array(&scaling.denormalise(out.row(b * k + j))))
                .collect(),
        })
        .collect())
}
