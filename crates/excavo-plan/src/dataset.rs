//! zhu-rocks' dataset for dynamics learning (Sec. IV, VI-B): training windows cut from the
//! collected trajectories with the paper's padding, the 8:1:1 split of the trajectories, and
//! loss (1) in the paper's physical units.
//!
//! - [`padded`] pads a trajectory's start as the paper does: `l - 1` copies of the first state,
//!   joined to it by `l - 1` null actions (the bucket stays put). [`windows`] cuts every window
//!   of `l` history states, the `k` actions after them and the `k` states they lead to from that
//!   padded stream. A window never runs past the last state, so a trajectory of `n` states gives
//!   `n - 1 - k + 1 = n - k` windows, and one of at most `k` states gives none (it is counted).
//!   The decoder reads only the `k` actions after the history (Fig. 4), and those always follow
//!   a real state: the pads' null actions are in the stream the windows are cut from, never in a
//!   window's actions.
//! - [`stratified_split`] splits by trajectory, never by window, stratified by collection policy
//!   and path depth: each policy's trajectories are shuffled within their depths (seeded), dealt
//!   out depth by depth in turn, and the first ones of that order go to test, the next to
//!   validation. Every policy with at least three trajectories is in every split; the collection
//!   lays policies out in contiguous blocks, so a contiguous split would not be.
//! - [`PhysicalErrors`] is loss (1) in metres, radians and newtons under the reading that makes
//!   the paper's example come out (docs/papers.md): per predicted step `sum_d c_d e_d^2` with
//!   `c = 10` on the pose (x, y, z, pitch) and 1 on the force, averaged over windows and steps.
//!   An error of 4.5 mm in position, 0.18 rad in angle and 0.10 N in force is
//!   `10 (0.0045^2 + 0.18^2) + 0.10^2 = 0.334`, the paper's "about 0.3".

use std::collections::BTreeMap;

use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

use excavo_nn::Tensor;
use excavo_nn::layers::{ImageEncoder, ImageEncoderConfig};
use excavo_nn::models::{DynamicsBatch, Frames};
use excavo_nn::train::{Dataset, DynamicsTrainBatch};
use excavo_sim::rocks::{CameraInput, Trajectory, TrajectoryStep};

use crate::collection::{CollectionPolicy, TrajectoryRecord};
use crate::learned::{StateScaling, state_array};
use crate::path::Depth;
use crate::{Error, Result};

/// The null action's index in the one-hot encoding (after the nine primitives).
pub const NULL_ACTION: usize = excavo_nn::models::N_ACTIONS - 1;

/// A window's shape: `l` history states, `k` predicted ones.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WindowShape {
    /// History length `l`.
    pub history: usize,
    /// Prediction horizon `k`.
    pub horizon: usize,
}

impl WindowShape {
    /// Checks that both are at least 1.
    pub fn validate(&self) -> Result<()> {
        let max = crate::collection::MAX_ACTIONS;
        if !(1..=max).contains(&self.history) || !(1..=max).contains(&self.horizon) {
            return Err(Error::InvalidConfig {
                field: "window".into(),
                reason: format!(
                    "l and k must be 1..={max} (a trajectory's most primitives), got {} and {}",
                    self.history, self.horizon
                ),
            });
        }
        Ok(())
    }
}

/// A trajectory's padded stream: `states[i]` indexes the trajectory's steps (`l - 1` zeros in
/// front), and `actions[i]` leads from `states[i]` to `states[i + 1]`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Padded {
    /// Step indices, padded.
    pub states: Vec<usize>,
    /// Action indices (`NULL_ACTION` for the pads), one fewer than the states.
    pub actions: Vec<usize>,
}

/// The padded stream of `trajectory` for history `l` (module docs). A step after the first
/// without its action is a damaged record: an error naming the trajectory and step.
pub fn padded(trajectory: &Trajectory, history: usize) -> Result<Padded> {
    let pad = history.saturating_sub(1);
    let mut states = vec![0; pad];
    let mut actions = vec![NULL_ACTION; pad];
    for (i, step) in trajectory.steps.iter().enumerate() {
        states.push(i);
        if i > 0 {
            let Some(a) = step.action else {
                return Err(Error::InvalidConfig {
                    field: "trajectory".into(),
                    reason: format!("trajectory {} step {i} has no action", trajectory.id),
                });
            };
            actions.push(a.index());
        }
    }
    Ok(Padded { states, actions })
}

/// One training point of trajectory `trajectory`: step indices of its history (oldest first,
/// padded), the actions after it and the steps they lead to.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Window {
    /// Index of the trajectory in the list the windows were cut from.
    pub trajectory: usize,
    /// `l` step indices.
    pub history: Vec<usize>,
    /// `k` action indices.
    pub actions: Vec<usize>,
    /// `k` step indices: the prediction targets.
    pub targets: Vec<usize>,
}

/// The windows of a list of trajectories.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Windows {
    /// Every window, trajectory by trajectory, in time order.
    pub windows: Vec<Window>,
    /// Ids of the trajectories too short for one window (at most `k` states).
    pub too_short: Vec<u32>,
}

/// Every window of `shape` in `trajectories` (module docs).
pub fn windows<T: std::borrow::Borrow<Trajectory>>(
    trajectories: &[T],
    shape: WindowShape,
) -> Result<Windows> {
    shape.validate()?;
    let (l, k) = (shape.history, shape.horizon);
    let mut out = Windows::default();
    for (t, trajectory) in trajectories.iter().enumerate() {
        let trajectory = trajectory.borrow();
        let p = padded(trajectory, l)?;
        if p.states.len() < l + k {
            out.too_short.push(trajectory.id);
            continue;
        }
        for start in 0..=p.states.len() - l - k {
            out.windows.push(Window {
                trajectory: t,
                history: p.states[start..start + l].to_vec(),
                actions: p.actions[start + l - 1..start + l - 1 + k].to_vec(),
                targets: p.states[start + l..start + l + k].to_vec(),
            });
        }
    }
    Ok(out)
}

/// The windows of one split over the trajectories they were cut from, as minibatches for
/// excavo-nn's training loop: frames and targets normalised by the training split's
/// [`StateScaling`], images as `[C, H, W]` floats when the model reads them ([`CameraInput`]),
/// and loss (1)'s weights.
pub struct DynamicsData<'a> {
    trajectories: Vec<&'a Trajectory>,
    windows: Vec<Window>,
    scaling: StateScaling,
    images: Option<CameraInput>,
    /// Given to the model in place of the images.
    image_features: Option<&'a ImageFeatures>,
}

/// An image encoder's eval-mode features of every recorded image, by trajectory id and step
/// (empty for a step without an image): computed once per image rather than once per window
/// that shows it, for a model whose encoder is frozen
/// ([`excavo_nn::models::FrameEncoder::image_frozen`]) and for evaluation, where eval mode
/// makes the features a function of the image alone.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ImageFeatures(BTreeMap<u32, Vec<Vec<f32>>>);

/// What an image encoder of `config` reads from the camera (`None` without one).
pub fn camera_input(config: Option<&ImageEncoderConfig>) -> Result<Option<CameraInput>> {
    config.map(|c| CameraInput::from_channels(c.in_channels)).transpose().map_err(Error::from)
}

/// The camera tensor `input` takes from `step` (`None` where the step lacks an image it reads).
fn step_tensor(input: CameraInput, step: &TrajectoryStep) -> Option<Vec<f32>> {
    input.tensor(step.image.as_ref(), step.height_image.as_ref())
}

/// Whether `step` has the images `input` reads.
fn step_has(input: CameraInput, step: &TrajectoryStep) -> bool {
    input.available(step.image.as_ref(), step.height_image.as_ref())
}

impl ImageFeatures {
    /// `encoder`'s features of the images of `trajectories`.
    pub fn compute<T: std::borrow::Borrow<Trajectory>>(
        encoder: &ImageEncoder,
        trajectories: &[T],
    ) -> Result<Self> {
        const CHUNK: usize = 64;
        let input = CameraInput::from_channels(encoder.in_channels())?;
        let mut all = BTreeMap::new();
        for t in trajectories {
            let t = t.borrow();
            let mut per_step = vec![Vec::new(); t.steps.len()];
            let with: Vec<usize> =
                (0..t.steps.len()).filter(|s| step_has(input, &t.steps[*s])).collect();
            for chunk in with.chunks(CHUNK) {
                let mut size = (0, 0);
                let mut data = Vec::new();
                for s in chunk {
                    let step = &t.steps[*s];
                    size = step.image.as_ref().map_or(size, |im| (im.height, im.width));
                    data.extend(step_tensor(input, step).unwrap_or_default());
                }
                let shape = [chunk.len(), input.channels(), size.0, size.1];
                let f = encoder.forward(&Tensor::from_vec(&shape, data)?)?;
                for (j, &s) in chunk.iter().enumerate() {
                    per_step[s] = f.row(j).to_vec();
                }
            }
            all.insert(t.id, per_step);
        }
        Ok(Self(all))
    }
}

impl<'a> DynamicsData<'a> {
    /// The windows `windows` (cut from `trajectories`, in that order); with `images`, every
    /// state they reference must carry the images it names.
    pub fn new(
        trajectories: impl IntoIterator<Item = &'a Trajectory>,
        windows: Vec<Window>,
        scaling: StateScaling,
        images: Option<CameraInput>,
    ) -> Result<Self> {
        scaling.validate()?;
        let trajectories: Vec<&Trajectory> = trajectories.into_iter().collect();
        for (i, w) in windows.iter().enumerate() {
            let Some(t) = trajectories.get(w.trajectory) else {
                return Err(Error::InvalidConfig {
                    field: "windows".into(),
                    reason: format!(
                        "window {i} names trajectory {} of {}",
                        w.trajectory,
                        trajectories.len()
                    ),
                });
            };
            let steps = w.history.iter().chain(&w.targets);
            if let Some(s) = steps.clone().find(|s| **s >= t.steps.len()) {
                return Err(Error::InvalidConfig {
                    field: "windows".into(),
                    reason: format!(
                        "window {i} names step {s} of trajectory {}'s {}",
                        t.id,
                        t.steps.len()
                    ),
                });
            }
            if let Some(input) = images
                && w.history.iter().any(|s| !step_has(input, &t.steps[*s]))
            {
                return Err(Error::InvalidHistory(format!(
                    "trajectory {} lacks images the model reads",
                    t.id
                )));
            }
        }
        Ok(Self { trajectories, windows, scaling, images, image_features: None })
    }

    /// Gives the model `features` in place of the images (see [`ImageFeatures`]); every
    /// trajectory must be in them.
    pub fn with_image_features(mut self, features: &'a ImageFeatures) -> Result<Self> {
        if let Some(t) = self.trajectories.iter().find(|t| !features.0.contains_key(&t.id)) {
            return Err(Error::InvalidHistory(format!(
                "no image features for trajectory {}",
                t.id
            )));
        }
        self.image_features = Some(features);
        Ok(self)
    }

    /// The windows, in batch index order.
    pub fn windows(&self) -> &[Window] {
        &self.windows
    }

    /// The model input of the windows at `indices`.
    pub fn input(&self, indices: &[usize]) -> Result<DynamicsBatch> {
        let mut poses = Vec::new();
        let mut wrenches = Vec::new();
        let mut images = Vec::new();
        let mut features = Vec::new();
        let mut actions = Vec::new();
        let mut size = (0, 0);
        for &i in indices {
            let w = &self.windows[i];
            let steps = &self.trajectories[w.trajectory].steps;
            for &s in &w.history {
                let n = self.scaling.normalise(&steps[s].state);
                poses.extend_from_slice(&n[..4]);
                wrenches.extend_from_slice(&n[4..]);
                let Some(input) = self.images else { continue };
                let id = self.trajectories[w.trajectory].id;
                if let Some(f) = self.image_features.and_then(|f| f.0.get(&id)) {
                    features.extend_from_slice(&f[s]);
                } else if let Some(t) = step_tensor(input, &steps[s]) {
                    size = steps[s].image.as_ref().map_or(size, |im| (im.height, im.width));
                    images.extend(t);
                }
            }
            actions.extend_from_slice(&w.actions);
        }
        let rows = poses.len() / 4;
        let (images, image_features) = match (self.images, self.image_features) {
            (None, _) => (None, None),
            (Some(_), Some(_)) => {
                let width = features.len() / rows.max(1);
                (None, Some(Tensor::from_vec(&[rows, width], features)?))
            }
            (Some(input), None) => {
                let shape = [rows, input.channels(), size.0, size.1];
                (Some(Tensor::from_vec(&shape, images)?), None)
            }
        };
        Ok(DynamicsBatch {
            batch: indices.len(),
            frames: Frames {
                image_features,
                images,
                poses: Tensor::from_vec(&[rows, 4], poses)?,
                wrenches: Tensor::from_vec(&[rows, 3], wrenches)?,
            },
            actions,
        })
    }

    /// The true states window `i` predicts, in physical units, one row per step.
    pub fn truth(&self, i: usize) -> Vec<[f64; 7]> {
        let w = &self.windows[i];
        let steps = &self.trajectories[w.trajectory].steps;
        w.targets.iter().map(|s| state_array(&steps[*s].state)).collect()
    }

    /// Loss (1) and the mean errors per horizon step (index `j`) and over all steps (last), in
    /// physical units, of the normalised predictions `predict` makes for batches of
    /// `batch_size` windows (rows `b * k + j`, as the models give them).
    pub fn physical_errors(
        &self,
        batch_size: usize,
        predict: &mut dyn FnMut(&DynamicsBatch) -> Result<Tensor>,
    ) -> Result<Vec<PhysicalErrors>> {
        Ok(self.physical_errors_by_trajectory(batch_size, predict)?.0)
    }

    /// [`physical_errors`](Self::physical_errors), and the errors over each trajectory's windows
    /// (by trajectory id, in the order of the trajectories): the units an interval over test
    /// data resamples, since windows of one trajectory overlap and are not independent.
    #[allow(clippy::type_complexity)]
    pub fn physical_errors_by_trajectory(
        &self,
        batch_size: usize,
        predict: &mut dyn FnMut(&DynamicsBatch) -> Result<Tensor>,
    ) -> Result<(Vec<PhysicalErrors>, Vec<(u32, PhysicalErrors)>)> {
        let k = self.windows.first().map_or(0, |w| w.targets.len());
        let mut pred: Vec<Vec<[f64; 7]>> = vec![Vec::new(); k];
        let mut truth: Vec<Vec<[f64; 7]>> = vec![Vec::new(); k];
        let n = self.trajectories.len();
        let mut by_trajectory: Vec<(Vec<[f64; 7]>, Vec<[f64; 7]>)> = vec![Default::default(); n];
        let all: Vec<usize> = (0..self.windows.len()).collect();
        for chunk in all.chunks(batch_size.max(1)) {
            let out = predict(&self.input(chunk)?)?;
            if out.shape() != [chunk.len() * k, 7] {
                return Err(Error::InvalidConfig {
                    field: "predict".into(),
                    reason: format!(
                        "gave {:?} for {} windows of {k} steps",
                        out.shape(),
                        chunk.len()
                    ),
                });
            }
            for (b, &i) in chunk.iter().enumerate() {
                let own = &mut by_trajectory[self.windows[i].trajectory];
                for (j, t) in self.truth(i).into_iter().enumerate() {
                    let p = state_array(&self.scaling.denormalise(out.row(b * k + j)));
                    own.0.push(p);
                    own.1.push(t);
                    pred[j].push(p);
                    truth[j].push(t);
                }
            }
        }
        let std = &self.scaling.std;
        let mut per_step: Vec<PhysicalErrors> = pred
            .iter()
            .zip(&truth)
            .map(|(p, t)| PhysicalErrors::scaled(p, t, std))
            .collect::<Result<_>>()?;
        let (p, t): (Vec<[f64; 7]>, Vec<[f64; 7]>) = (pred.concat(), truth.concat());
        per_step.push(PhysicalErrors::scaled(&p, &t, std)?);
        let mut per_trajectory = Vec::new();
        for (traj, (p, t)) in self.trajectories.iter().zip(&by_trajectory) {
            if !p.is_empty() {
                per_trajectory.push((traj.id, PhysicalErrors::scaled(p, t, std)?));
            }
        }
        Ok((per_step, per_trajectory))
    }
}

impl Dataset<DynamicsTrainBatch> for DynamicsData<'_> {
    fn len(&self) -> usize {
        self.windows.len()
    }

    fn batch(&self, indices: &[usize]) -> excavo_nn::Result<DynamicsTrainBatch> {
        let input = self.input(indices).map_err(|e| excavo_nn::Error::InvalidConfig {
            field: "dynamics batch".into(),
            reason: e.to_string(),
        })?;
        let mut target = Vec::with_capacity(indices.len() * 7 * 8);
        for &i in indices {
            let w = &self.windows[i];
            let steps = &self.trajectories[w.trajectory].steps;
            for s in &w.targets {
                target.extend_from_slice(&self.scaling.normalise(&steps[*s].state));
            }
        }
        let rows = target.len() / 7;
        Ok(DynamicsTrainBatch {
            input,
            target: Tensor::from_vec(&[rows, 7], target)?,
            weights: LOSS_WEIGHTS.map(|w| w as f32).to_vec(),
        })
    }
}

/// How the trajectories are divided.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SplitConfig {
    /// Share of each policy's trajectories held out for validation (the paper: 0.1).
    pub validation: f64,
    /// Share held out for testing (the paper: 0.1).
    pub test: f64,
    /// Seed of the shuffles.
    pub seed: u64,
}

impl Default for SplitConfig {
    fn default() -> Self {
        Self { validation: 0.1, test: 0.1, seed: 0 }
    }
}

impl SplitConfig {
    /// Checks the shares.
    pub fn validate(&self) -> Result<()> {
        let ok = |s: f64| s.is_finite() && (0.0..1.0).contains(&s);
        if ok(self.validation) && ok(self.test) && self.validation + self.test < 1.0 {
            Ok(())
        } else {
            Err(Error::InvalidConfig {
                field: "split".into(),
                reason: format!(
                    "validation and test shares in [0, 1) summing below 1, got {} and {}",
                    self.validation, self.test
                ),
            })
        }
    }
}

/// Trajectory ids per split, each list ascending.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TrajectorySplit {
    /// Training trajectories.
    pub train: Vec<u32>,
    /// Validation trajectories.
    pub validation: Vec<u32>,
    /// Test trajectories.
    pub test: Vec<u32>,
    /// Policies with fewer than three trajectories, kept whole in training.
    pub train_only: Vec<CollectionPolicy>,
}

/// Held-out count of `n` for `share`: rounded, and at least one when `n >= 3` and the share is
/// not zero.
fn held_out(n: usize, share: f64) -> usize {
    if share == 0.0 {
        return 0;
    }
    let k = (share * n as f64).round() as usize;
    if n >= 3 { k.max(1) } else { k }
}

/// The 8:1:1 split of `records` by trajectory, stratified by policy and depth (module docs).
pub fn stratified_split(
    records: &[TrajectoryRecord],
    config: &SplitConfig,
) -> Result<TrajectorySplit> {
    config.validate()?;
    let mut groups: BTreeMap<CollectionPolicy, BTreeMap<Depth, Vec<u32>>> = BTreeMap::new();
    for r in records {
        groups.entry(r.policy).or_default().entry(r.depth).or_default().push(r.id);
    }
    let mut rng = excavo_sim::rng_from_seed(config.seed);
    let mut split = TrajectorySplit::default();
    for (policy, depths) in groups {
        // Shuffled within each depth, then dealt depth by depth in turn.
        let mut columns: Vec<Vec<u32>> = depths.into_values().collect();
        for c in &mut columns {
            c.shuffle(&mut rng);
        }
        let longest = columns.iter().map(Vec::len).max().unwrap_or(0);
        let order: Vec<u32> = (0..longest)
            .flat_map(|i| columns.iter().filter_map(move |c| c.get(i).copied()))
            .collect();
        let n = order.len();
        if n < 3 {
            split.train_only.push(policy);
            split.train.extend(&order);
            continue;
        }
        let (n_test, n_val) = (held_out(n, config.test), held_out(n, config.validation));
        if n_test + n_val >= n {
            return Err(Error::InvalidConfig {
                field: "split".into(),
                reason: format!(
                    "policy {} has {n} trajectories: {n_test} test and {n_val} validation leave \
                     none to train on",
                    policy.name()
                ),
            });
        }
        split.test.extend(&order[..n_test]);
        split.validation.extend(&order[n_test..n_test + n_val]);
        split.train.extend(&order[n_test + n_val..]);
    }
    for ids in [&mut split.train, &mut split.validation, &mut split.test] {
        ids.sort_unstable();
    }
    Ok(split)
}

/// The dataset stage's settings ([`Default`]: Table I's l = k = 7 and the paper's 8:1:1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetConfig {
    /// The window shape the split's windows are counted at (the paper's Table I: l = k = 7).
    pub window: WindowShape,
    /// The split.
    #[serde(default)]
    pub split: SplitConfig,
}

impl Default for DatasetConfig {
    fn default() -> Self {
        Self { window: WindowShape { history: 7, horizon: 7 }, split: SplitConfig::default() }
    }
}

/// What the dataset stage decided, once per run for every model trained on it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetReport {
    /// Trajectories the collection announced.
    pub expected: usize,
    /// Complete trajectories read back from the log.
    pub read: usize,
    /// The damage the reader stopped at, if any (the trajectories before it are used).
    pub damage: Option<String>,
    /// The split.
    pub split: TrajectorySplit,
    /// State statistics of the training split (each recorded state once).
    pub scaling: StateScaling,
    /// Windows of `window` per split: train, validation, test.
    pub windows: [usize; 3],
    /// Trajectories too short for one window.
    pub too_short: Vec<u32>,
}

/// The trajectories of `trajectories` whose ids are in `ids` (ascending, as a split lists
/// them), in their order.
pub fn select<'a>(trajectories: &'a [Trajectory], ids: &[u32]) -> Vec<&'a Trajectory> {
    trajectories.iter().filter(|t| ids.binary_search(&t.id).is_ok()).collect()
}

/// The stage: reads the collection's log at `log` (keeping every complete trajectory before
/// any damage), splits the trajectories listed in `records` (the collection's summary, which
/// knows each one's policy and depth) and fits the state statistics on the training split. A
/// trajectory in the log without a record, or whose policy disagrees with it, is an error.
pub fn prepare_dataset(
    log: &std::path::Path,
    records: &[TrajectoryRecord],
    config: &DatasetConfig,
) -> Result<(DatasetReport, Vec<Trajectory>)> {
    config.window.validate()?;
    let salvaged = excavo_sim::rocks::read_log_file(log)?;
    let trajectories = salvaged.value.trajectories;
    if trajectories.is_empty() {
        return Err(Error::InvalidConfig {
            field: "dataset".into(),
            reason: format!(
                "{} holds no complete trajectory{}",
                log.display(),
                salvaged.damage.map(|e| format!(" ({e})")).unwrap_or_default()
            ),
        });
    }
    let by_id: BTreeMap<u32, &TrajectoryRecord> = records.iter().map(|r| (r.id, r)).collect();
    let mut kept = Vec::with_capacity(trajectories.len());
    for t in &trajectories {
        match by_id.get(&t.id) {
            Some(r) if r.policy.name() == t.policy => kept.push((*r).clone()),
            Some(r) => {
                return Err(Error::InvalidConfig {
                    field: "dataset".into(),
                    reason: format!(
                        "trajectory {} was recorded by {}, its record says {}",
                        t.id,
                        t.policy,
                        r.policy.name()
                    ),
                });
            }
            None => {
                return Err(Error::InvalidConfig {
                    field: "dataset".into(),
                    reason: format!("trajectory {} of the log has no record", t.id),
                });
            }
        }
    }
    let split = stratified_split(&kept, &config.split)?;
    let train = select(&trajectories, &split.train);
    let scaling = StateScaling::fit(train.iter().flat_map(|t| t.steps.iter().map(|s| &s.state)))?;
    let mut counts = [0; 3];
    let mut too_short = Vec::new();
    for (n, ids) in counts.iter_mut().zip([&split.train, &split.validation, &split.test]) {
        let w = windows(&select(&trajectories, ids), config.window)?;
        *n = w.windows.len();
        too_short.extend(w.too_short);
    }
    too_short.sort_unstable();
    let report = DatasetReport {
        expected: records.len(),
        read: trajectories.len(),
        damage: salvaged.damage.map(|e| e.to_string()),
        split,
        scaling,
        windows: counts,
        too_short,
    };
    Ok((report, trajectories))
}

/// The weights `c` of loss (1): 10 on the pose (x, y, z, pitch), 1 on the force.
pub const LOSS_WEIGHTS: [f64; 7] = [10.0, 10.0, 10.0, 10.0, 1.0, 1.0, 1.0];

/// Prediction errors in physical units over predicted steps (pose x, y, z in m, pitch in rad,
/// force in N).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PhysicalErrors {
    /// Loss (1): mean over steps of `sum_d c_d e_d^2` ([`LOSS_WEIGHTS`]).
    pub loss: f64,
    /// The force terms' part of `loss` (the rest is the pose part).
    pub loss_force: f64,
    /// Loss (1) on the standardised state (each dimension's error over the training split's
    /// deviation; the same weights): what training minimises, comparable across force scales.
    #[serde(default)]
    pub loss_standardised: f64,
    /// Mean Euclidean position error (mm).
    pub position_mm: f64,
    /// Mean absolute pitch error (rad).
    pub angle_rad: f64,
    /// Mean Euclidean force error (N).
    pub force_n: f64,
    /// Steps measured.
    pub steps: usize,
}

impl PhysicalErrors {
    /// The errors of `predicted` against `truth`, one `[x, y, z, pitch, fx, fy, fz]` row per
    /// predicted step; rows of different counts or non-finite values are errors. The
    /// standardised loss is the physical one (unit deviations).
    pub fn of(predicted: &[[f64; 7]], truth: &[[f64; 7]]) -> Result<Self> {
        Self::scaled(predicted, truth, &[1.0; 7])
    }

    /// [`of`](Self::of), the standardised loss over the deviations `std`.
    pub fn scaled(predicted: &[[f64; 7]], truth: &[[f64; 7]], std: &[f64; 7]) -> Result<Self> {
        if predicted.len() != truth.len() {
            return Err(Error::InvalidConfig {
                field: "physical_errors".into(),
                reason: format!("{} predictions for {} targets", predicted.len(), truth.len()),
            });
        }
        let mut out = Self { steps: predicted.len(), ..Self::default() };
        for (i, (p, t)) in predicted.iter().zip(truth).enumerate() {
            if p.iter().chain(t).any(|v| !v.is_finite()) {
                return Err(Error::InvalidConfig {
                    field: "physical_errors".into(),
                    reason: format!("row {i} is not finite"),
                });
            }
            let e: [f64; 7] = std::array::from_fn(|d| p[d] - t[d]);
            out.loss += e.iter().zip(LOSS_WEIGHTS).map(|(e, c)| c * e * e).sum::<f64>();
            out.loss_force +=
                e[4..].iter().zip(&LOSS_WEIGHTS[4..]).map(|(e, c)| c * e * e).sum::<f64>();
            out.loss_standardised +=
                (0..7).map(|d| LOSS_WEIGHTS[d] * (e[d] / std[d]).powi(2)).sum::<f64>();
            out.position_mm += 1000.0 * (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
            out.angle_rad += e[3].abs();
            out.force_n += (e[4] * e[4] + e[5] * e[5] + e[6] * e[6]).sqrt();
        }
        let n = out.steps.max(1) as f64;
        out.loss /= n;
        out.loss_force /= n;
        out.loss_standardised /= n;
        out.position_mm /= n;
        out.angle_rad /= n;
        out.force_n /= n;
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use excavo_nn::models::DynamicsBatch;
    use excavo_sim::rocks::{BucketPose, BucketState, Primitive, TrajectoryStep};

    use super::*;

    fn records(per_policy: &[(CollectionPolicy, usize)]) -> Vec<TrajectoryRecord> {
        let mut out = Vec::new();
        for &(policy, n) in per_policy {
            for _ in 0..n {
                let id = out.len() as u32;
                out.push(TrajectoryRecord {
                    id,
                    seed: u64::from(id),
                    policy,
                    depth: [Depth::Shallow, Depth::Medium, Depth::Deep][id as usize % 3],
                    depth_m: None,
                    states: 10,
                    jammed: false,
                    mass_kg: 0.0,
                    simulated_s: 1.0,
                });
            }
        }
        out
    }

    fn trajectory(id: u32, actions: &[Primitive]) -> Trajectory {
        let state = |i: usize| BucketState {
            pose: BucketPose { x: 0.5 - 0.01 * i as f64, y: 0.0, z: 0.1, pitch: 0.0 },
            force: [i as f64, 0.0, 0.0],
        };
        let mut steps = vec![TrajectoryStep {
            time: 0.0,
            action: None,
            jammed: false,
            state: state(0),
            image: None,
            height_image: None,
        }];
        for (i, a) in actions.iter().enumerate() {
            steps.push(TrajectoryStep {
                time: (i + 1) as f64,
                action: Some(*a),
                jammed: false,
                state: state(i + 1),
                image: None,
                height_image: None,
            });
        }
        Trajectory { id, seed: 0, policy: "random".into(), steps, jammed: false, mass: 0.0 }
    }

    #[test]
    fn windows_pad_the_start_with_null_actions_and_stop_at_the_last_state() {
        use Primitive::*;
        let acts = [XPlus, XMinus, ZPlus, ZMinus, PitchPlus, PitchMinus];
        let long = trajectory(4, &acts); // 7 states
        let (l, k) = (3, 2);
        let p = padded(&long, l).unwrap();
        // l - 1 = 2 copies of the first state, joined to it by 2 null actions, then the trajectory.
        assert_eq!(p.states, [0, 0, 0, 1, 2, 3, 4, 5, 6]);
        assert_eq!(p.actions[..2], [NULL_ACTION; 2]);
        assert_eq!(p.actions.iter().filter(|a| **a == NULL_ACTION).count(), l - 1);
        assert_eq!(p.actions[2..], acts.map(Primitive::index));
        let short = trajectory(9, &[XPlus, XPlus]); // 3 states: one window at k = 2
        let tiny = trajectory(10, &[XPlus]); // 2 states: none
        let trajectories = [long.clone(), short, tiny];
        let w = windows(&trajectories, WindowShape { history: l, horizon: k }).unwrap();
        // n - k windows per trajectory: 7 - 2 = 5, 3 - 2 = 1; the 2-state one is counted.
        assert_eq!(w.windows.len(), 5 + 1);
        assert_eq!(w.too_short, [10]);
        // The first window: the first state three times, the first two actions, states 1 and 2.
        let first = &w.windows[0];
        assert_eq!((first.history.clone(), first.targets.clone()), (vec![0, 0, 0], vec![1, 2]));
        assert_eq!(first.actions, [XPlus.index(), XMinus.index()]);
        // The last stops at the last state: history 2, 3, 4, targets 5, 6.
        let last = &w.windows[4];
        assert_eq!((last.history.clone(), last.targets.clone()), (vec![2, 3, 4], vec![5, 6]));
        assert_eq!(last.actions, [PitchPlus.index(), PitchMinus.index()]);
        // Targets follow their actions: target j is reached by action j from the step before.
        for win in &w.windows {
            let steps = &trajectories[win.trajectory].steps;
            for (j, t) in win.targets.iter().enumerate() {
                assert_eq!(steps[*t].action.map(Primitive::index), Some(win.actions[j]));
            }
            assert!(!win.actions.contains(&NULL_ACTION), "the decoder never reads a pad");
        }
        // l = 1: no padding.
        assert_eq!(padded(&long, 1).unwrap().states.len(), 7);
        let mut broken = long;
        broken.steps[3].action = None;
        assert!(windows(&[broken], WindowShape { history: l, horizon: k }).is_err());
        assert!(windows::<Trajectory>(&[], WindowShape { history: 0, horizon: 1 }).is_err());
    }

    #[test]
    fn dynamics_data_batches_normalised_windows_and_measures_in_physical_units() {
        use Primitive::*;
        let trajectories = [
            trajectory(0, &[XPlus, XMinus, ZPlus, ZMinus]),
            trajectory(1, &[PitchPlus, PitchMinus, XPlus]),
        ];
        let shape = WindowShape { history: 2, horizon: 2 };
        let w = windows(&trajectories, shape).unwrap();
        assert_eq!(w.windows.len(), 3 + 2);
        let states = trajectories.iter().flat_map(|t| t.steps.iter().map(|s| &s.state));
        let scaling = StateScaling::fit(states).unwrap();
        let data = DynamicsData::new(&trajectories, w.windows.clone(), scaling, None).unwrap();
        let b = data.batch(&[0, 4]).unwrap();
        assert_eq!(b.input.batch, 2);
        assert_eq!(b.input.frames.poses.shape(), [4, 4]);
        assert_eq!(
            b.input.actions,
            [XPlus.index(), XMinus.index(), PitchMinus.index(), XPlus.index()]
        );
        assert_eq!(b.target.shape(), [4, 7]);
        assert_eq!(b.weights, LOSS_WEIGHTS.map(|w| w as f32));
        // Window 0's first target is state 1: x = 0.49.
        let x = f64::from(b.target.row(0)[0]) * scaling.std[0] + scaling.mean[0];
        assert!((x - 0.49).abs() < 1e-6, "{x}");
        // Batches of one window: the predictor finds its window by its input.
        let index_of = |batch: &DynamicsBatch| {
            (0..data.len()).find(|i| data.input(&[*i]).unwrap() == *batch).unwrap()
        };
        // A perfect predictor has no error; one 1 cm off in x everywhere costs 10 * 0.01^2.
        let mut exact = |batch: &DynamicsBatch| Ok(data.batch(&[index_of(batch)]).unwrap().target);
        let zero = data.physical_errors(1, &mut exact).unwrap();
        assert_eq!(zero.len(), 2 + 1, "two steps and all");
        assert!(zero.iter().all(|e| e.loss < 1e-9 && e.position_mm < 1e-3), "{zero:?}");
        let mut off = |batch: &DynamicsBatch| {
            let mut t = data.batch(&[index_of(batch)]).unwrap().target;
            for r in 0..t.rows() {
                t.data_mut()[r * 7] += (0.01 / scaling.std[0]) as f32;
            }
            Ok(t)
        };
        let e = data.physical_errors(1, &mut off).unwrap();
        let all = e.last().unwrap();
        assert!((all.loss - 10.0 * 0.01 * 0.01).abs() < 1e-6, "{}", all.loss);
        assert!((all.position_mm - 10.0).abs() < 1e-3);
        assert_eq!(all.steps, 5 * 2);
        let expected = 10.0 * (0.01 / scaling.std[0]).powi(2);
        assert!((all.loss_standardised - expected).abs() < 1e-4 * expected, "standardised");
        // Per trajectory: each one's windows on their own, the same error in each.
        let (_, per) = data.physical_errors_by_trajectory(1, &mut off).unwrap();
        let steps: usize = per.iter().map(|(_, e)| e.steps).sum();
        assert_eq!(steps, all.steps, "every step in one trajectory");
        assert!(per.iter().all(|(_, e)| (e.loss - 10.0 * 0.01 * 0.01).abs() < 1e-6), "{per:?}");
        // Windows naming steps that do not exist, or images the data lacks, are refused.
        let mut bad = w.windows.clone();
        bad[0].targets[0] = 99;
        assert!(DynamicsData::new(&trajectories, bad, scaling, None).is_err());
        assert!(
            DynamicsData::new(&trajectories, w.windows, scaling, Some(CameraInput::Rgb)).is_err()
        );
    }

    #[test]
    fn the_split_is_by_trajectory_stratified_and_seeded() {
        use CollectionPolicy::*;
        // Contiguous blocks per policy, as the collection lays them out.
        let recs = records(&[
            (Random, 120),
            (Follow, 45),
            (ClosedLoop, 45),
            (OpenLoop, 45),
            (StochasticFollow, 45),
        ]);
        let split = stratified_split(&recs, &SplitConfig::default()).unwrap();
        let all: Vec<u32> =
            split.train.iter().chain(&split.validation).chain(&split.test).copied().collect();
        let mut sorted = all.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), recs.len(), "every trajectory in exactly one split");
        assert_eq!(all.len(), recs.len());
        let policy_of = |id: &u32| recs[*id as usize].policy;
        for ids in [&split.train, &split.validation, &split.test] {
            for p in CollectionPolicy::ALL {
                assert!(ids.iter().any(|id| policy_of(id) == p), "{} missing", p.name());
            }
        }
        // 8:1:1 per policy: 120 -> 12 / 12 / 96, 45 -> 5 (4.5 rounds up) / 5 / 35.
        assert_eq!(split.test.len(), 12 + 4 * 5);
        assert_eq!(split.validation.len(), 12 + 4 * 5);
        // Depths are dealt in turn: a policy's 12 test trajectories hold 4 of each depth.
        let random_test: Vec<&u32> =
            split.test.iter().filter(|id| policy_of(id) == Random).collect();
        for depth in [Depth::Shallow, Depth::Medium, Depth::Deep] {
            let n = random_test.iter().filter(|id| recs[***id as usize].depth == depth).count();
            assert_eq!(n, 4, "{depth:?}");
        }
        assert_eq!(stratified_split(&recs, &SplitConfig::default()).unwrap(), split);
        let other = stratified_split(&recs, &SplitConfig { seed: 1, ..SplitConfig::default() });
        assert_ne!(other.unwrap().test, split.test, "the seed matters");
        // A policy too small to split stays in training, and says so.
        let tiny =
            stratified_split(&records(&[(Random, 30), (Follow, 2)]), &SplitConfig::default())
                .unwrap();
        assert_eq!(tiny.train_only, vec![Follow]);
        assert!(tiny.train.contains(&30) && tiny.train.contains(&31));
        assert!(SplitConfig { validation: 0.6, test: 0.5, seed: 0 }.validate().is_err());
    }

    #[test]
    fn the_loss_in_physical_units_matches_the_papers_example_and_a_hand_computation() {
        // The paper's scale: 4.5 mm in position, 0.18 rad in angle, 0.10 N in force.
        let truth = [[0.3, 0.0, 0.1, 0.5, 1.0, 0.0, 2.0]];
        let pred = [[0.3 + 0.0045, 0.0, 0.1, 0.5 + 0.18, 1.0, 0.0, 2.1]];
        let e = PhysicalErrors::of(&pred, &truth).unwrap();
        assert!((e.loss - 0.334_202_5).abs() < 1e-9, "{}", e.loss);
        assert!((e.loss - 0.3).abs() < 0.05, "the paper's 'about 0.3'");
        assert!((e.position_mm - 4.5).abs() < 1e-9 && (e.angle_rad - 0.18).abs() < 1e-12);
        assert!((e.force_n - 0.1).abs() < 1e-9);
        assert!((e.loss_force - 0.01).abs() < 1e-9, "the force's part: 0.10^2");
        // Two steps: the means. Step 2 errs 3 cm in z and 1 N in fx: 10 * 0.03^2 + 1 = 1.009.
        let truth2 = [truth[0], [0.0; 7]];
        let pred2 = [pred[0], [0.0, 0.0, 0.03, 0.0, 1.0, 0.0, 0.0]];
        let e2 = PhysicalErrors::of(&pred2, &truth2).unwrap();
        assert!((e2.loss - (0.334_202_5 + 1.009) / 2.0).abs() < 1e-9, "{}", e2.loss);
        assert!((e2.position_mm - (4.5 + 30.0) / 2.0).abs() < 1e-9);
        assert!((e2.loss_force - (0.01 + 1.0) / 2.0).abs() < 1e-9);
        assert_eq!(e2.steps, 2);
        assert!(PhysicalErrors::of(&pred2, &truth).is_err(), "counts differ");
        let nan = [[f64::NAN; 7]];
        assert!(PhysicalErrors::of(&nan, &truth).is_err());
    }
}
