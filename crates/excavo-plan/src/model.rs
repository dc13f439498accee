//! The batched model interface the planners search over, and the observation history it
//! conditions on.

use excavo_sim::rocks::{BucketState, N_PRIMITIVES, Primitive};

use crate::{Error, Result};

/// The last `l` observations, oldest first (the newest is the current state). Histories shorter
/// than `l` are padded at the front with copies of the first observation, as the paper pads
/// trajectory starts.
#[derive(Clone, Debug, PartialEq)]
pub struct History {
    /// Bucket states.
    pub states: Vec<BucketState>,
    /// Camera images `[3, S, S]` (row-major, one per state) for models that use vision.
    pub images: Option<Vec<Vec<f32>>>,
    /// The primitive that led to the current state (`None` at the start).
    pub last_action: Option<Primitive>,
}

impl History {
    /// The history of the last `l` of `states` (padded at the front when fewer).
    pub fn padded(states: &[BucketState], images: Option<&[Vec<f32>]>, l: usize) -> Result<Self> {
        let (Some(first), true) = (states.first(), l > 0) else {
            return Err(Error::InvalidHistory("need at least one state and l >= 1".into()));
        };
        if let Some(images) = images
            && images.len() != states.len()
        {
            let n = images.len();
            return Err(Error::InvalidHistory(format!("{n} images for {} states", states.len())));
        }
        let finite =
            |s: &BucketState| s.pose.to_array().iter().chain(&s.force).all(|v| v.is_finite());
        if let Some(i) = states.iter().position(|s| !finite(s)) {
            return Err(Error::InvalidHistory(format!("state {i} is not finite: {:?}", states[i])));
        }
        let start = states.len().saturating_sub(l);
        let pad = l - (states.len() - start);
        let mut out: Vec<BucketState> = std::iter::repeat_n(*first, pad).collect();
        out.extend_from_slice(&states[start..]);
        let images = images.map(|im| {
            let mut v: Vec<Vec<f32>> = std::iter::repeat_n(im[0].clone(), pad).collect();
            v.extend_from_slice(&im[start..]);
            v
        });
        Ok(Self { states: out, images, last_action: None })
    }

    /// This history with the primitive that led to its current state.
    pub fn after(mut self, action: Option<Primitive>) -> Self {
        self.last_action = action;
        self
    }

    /// The current (newest) state.
    pub fn current(&self) -> &BucketState {
        &self.states[self.states.len() - 1]
    }
}

/// Predicted states of every sequence of `depth` primitives: `levels[d]` holds `9^(d+1)` states,
/// node `i` of level `d` being the sequence whose base-9 digits (most significant first) are `i`.
#[derive(Clone, Debug, PartialEq)]
pub struct TreeStates {
    /// States per level.
    pub levels: Vec<Vec<BucketState>>,
}

impl TreeStates {
    /// The state after step `step` of leaf sequence `leaf`.
    pub fn state(&self, leaf: usize, step: usize) -> &BucketState {
        let depth = self.levels.len();
        &self.levels[step][leaf / N_PRIMITIVES.pow((depth - 1 - step) as u32)]
    }

    /// Number of sequences (leaves).
    pub fn leaves(&self) -> usize {
        self.levels.last().map_or(0, Vec::len)
    }
}

/// The primitives of leaf `leaf` of a depth-`depth` tree.
pub fn leaf_sequence(leaf: usize, depth: usize) -> Vec<Primitive> {
    (0..depth)
        .map(|j| Primitive::ALL[(leaf / N_PRIMITIVES.pow((depth - 1 - j) as u32)) % N_PRIMITIVES])
        .collect()
}

/// A model that predicts the states after each primitive of a sequence, from a history.
pub trait DynamicsModel {
    /// A short name for errors and reports.
    fn name(&self) -> &'static str;

    /// The history length the model conditions on.
    fn history_len(&self) -> usize;

    /// Predictions for `n` sequences of length `k`, given flat (`sequences[s * k + j]`); returns
    /// the `n * k` states in the same order.
    fn predict(
        &mut self,
        history: &History,
        sequences: &[Primitive],
        k: usize,
    ) -> Result<Vec<BucketState>>;

    /// Predictions for all `9^depth` sequences. The default evaluates every sequence; models
    /// with a recurrent state override it to share prefixes (9 + 81 + ... + 9^depth steps).
    fn predict_tree(&mut self, history: &History, depth: usize) -> Result<TreeStates> {
        let n = N_PRIMITIVES.pow(depth as u32);
        let sequences: Vec<Primitive> =
            (0..n).flat_map(|leaf| leaf_sequence(leaf, depth)).collect();
        let states = self.predict(history, &sequences, depth)?;
        let levels = (0..depth)
            .map(|d| {
                let stride = N_PRIMITIVES.pow((depth - 1 - d) as u32);
                (0..N_PRIMITIVES.pow(d as u32 + 1))
                    .map(|node| states[node * stride * depth + d])
                    .collect()
            })
            .collect();
        Ok(TreeStates { levels })
    }
}

impl<T: DynamicsModel + ?Sized> DynamicsModel for Box<T> {
    fn name(&self) -> &'static str {
        (**self).name()
    }

    fn history_len(&self) -> usize {
        (**self).history_len()
    }

    fn predict(
        &mut self,
        history: &History,
        sequences: &[Primitive],
        k: usize,
    ) -> Result<Vec<BucketState>> {
        (**self).predict(history, sequences, k)
    }

    fn predict_tree(&mut self, history: &History, depth: usize) -> Result<TreeStates> {
        (**self).predict_tree(history, depth)
    }
}

/// Checks `sequences` is a whole number of sequences of `k >= 1` primitives (what
/// [`DynamicsModel::predict`] takes).
pub(crate) fn check_sequences(sequences: &[Primitive], k: usize) -> Result<()> {
    if k == 0 || !sequences.len().is_multiple_of(k) {
        return Err(Error::InvalidConfig {
            field: "k".into(),
            reason: format!("{} actions in sequences of {k}", sequences.len()),
        });
    }
    Ok(())
}

/// Checks a model returned `expected` finite states.
pub(crate) fn check_predictions(
    model: &'static str,
    states: &[BucketState],
    expected: usize,
) -> Result<()> {
    if states.len() != expected {
        return Err(Error::BadPrediction {
            model,
            reason: format!("{} states for {expected}", states.len()),
        });
    }
    if states.iter().any(|s| s.pose.to_array().iter().chain(&s.force).any(|v| !v.is_finite())) {
        return Err(Error::BadPrediction { model, reason: "non-finite state".into() });
    }
    Ok(())
}
