//! The learned models as planner models: zhu-rocks' `Seq2SeqDynamics` through excavo-nn's
//! prefix-tree inference, and the feed-forward baseline.
//!
//! Both read normalised frames and predict normalised states; [`StateScaling`] holds the
//! statistics the model was trained with (per dimension of `[x, y, z, pitch, Fx, Fy, Fz]`).

use excavo_nn::Tensor;
use excavo_nn::infer::{HistoryContext, Seq2SeqInference};
use excavo_nn::models::{DynamicsBatch, FeedForwardDynamics, Frames, Seq2SeqDynamics};
use excavo_sim::rocks::{BucketPose, BucketState, N_PRIMITIVES, Primitive};
use serde::{Deserialize, Serialize};

use crate::model::{DynamicsModel, History, TreeStates, check_predictions};
use crate::{Error, Result};

/// Mean and standard deviation of each state dimension `[x, y, z, pitch, Fx, Fy, Fz]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateScaling {
    /// Means.
    pub mean: [f64; 7],
    /// Standard deviations (> 0).
    pub std: [f64; 7],
}

impl StateScaling {
    /// No scaling.
    pub fn identity() -> Self {
        Self { mean: [0.0; 7], std: [1.0; 7] }
    }

    /// The statistics of `states` (the training split's, each recorded state once): means and
    /// population standard deviations, a deviation below 1e-9 replaced by 1 (a dimension the
    /// data never varies, such as y in the x-z plane, passes through unscaled). Fewer than two
    /// states or a non-finite one is an error.
    pub fn fit<'a>(states: impl IntoIterator<Item = &'a BucketState>) -> Result<Self> {
        let (mut n, mut sum, mut sq) = (0usize, [0.0f64; 7], [0.0f64; 7]);
        for (i, s) in states.into_iter().enumerate() {
            let v = state_array(s);
            if v.iter().any(|x| !x.is_finite()) {
                return Err(Error::InvalidHistory(format!("state {i} is not finite: {s:?}")));
            }
            for d in 0..7 {
                sum[d] += v[d];
                sq[d] += v[d] * v[d];
            }
            n += 1;
        }
        if n < 2 {
            return Err(Error::InvalidHistory(format!("{n} states give no statistics")));
        }
        let mean = sum.map(|x| x / n as f64);
        let std = std::array::from_fn(|d| {
            let var = (sq[d] / n as f64 - mean[d] * mean[d]).max(0.0);
            if var.sqrt() < 1e-9 { 1.0 } else { var.sqrt() }
        });
        Ok(Self { mean, std })
    }

    /// Checks the deviations are positive and everything finite.
    pub fn validate(&self) -> Result<()> {
        if self.mean.iter().chain(&self.std).any(|v| !v.is_finite())
            || self.std.iter().any(|s| *s <= 0.0)
        {
            return Err(Error::InvalidConfig {
                field: "scaling".into(),
                reason: "finite, std > 0".into(),
            });
        }
        Ok(())
    }

    pub(crate) fn normalise(&self, s: &BucketState) -> [f32; 7] {
        let raw = state_array(s);
        std::array::from_fn(|i| ((raw[i] - self.mean[i]) / self.std[i]) as f32)
    }

    pub(crate) fn denormalise(&self, row: &[f32]) -> BucketState {
        let v: [f64; 7] = std::array::from_fn(|i| f64::from(row[i]) * self.std[i] + self.mean[i]);
        BucketState {
            pose: BucketPose::from_array([v[0], v[1], v[2], v[3]]),
            force: [v[4], v[5], v[6]],
        }
    }

    /// The frames of `history`, normalised, with its images when the model reads images of
    /// `image` = `[channels, height, width]`.
    fn frames(&self, history: &History, image: Option<[usize; 3]>) -> Result<Frames> {
        let l = history.states.len();
        let mut poses = Vec::with_capacity(l * 4);
        let mut wrenches = Vec::with_capacity(l * 3);
        for s in &history.states {
            let n = self.normalise(s);
            poses.extend_from_slice(&n[..4]);
            wrenches.extend_from_slice(&n[4..]);
        }
        let images = if let Some([c, h, w]) = image {
            let ims = history
                .images
                .as_ref()
                .ok_or_else(|| Error::InvalidHistory("the model needs camera images".into()))?;
            if let Some(im) = ims.iter().find(|im| im.len() != c * h * w) {
                return Err(Error::InvalidHistory(format!(
                    "the model reads [{c}, {h}, {w}] images, got {} values",
                    im.len()
                )));
            }
            Some(Tensor::from_vec(&[l, c, h, w], ims.concat())?)
        } else {
            None
        };
        Ok(Frames {
            image_features: None,
            images,
            poses: Tensor::from_vec(&[l, 4], poses)?,
            wrenches: Tensor::from_vec(&[l, 3], wrenches)?,
        })
    }
}

/// What a frame encoder reads from the camera: `[channels, height, width]`, or `None`.
fn image_input(frame: &excavo_nn::models::FrameEncoder) -> Option<[usize; 3]> {
    frame.image.as_ref().map(|e| {
        let [h, w] = e.image_shape();
        [e.in_channels(), h, w]
    })
}

pub(crate) fn state_array(s: &BucketState) -> [f64; 7] {
    let p = s.pose.to_array();
    [p[0], p[1], p[2], p[3], s.force[0], s.force[1], s.force[2]]
}

/// zhu-rocks' multimodal GRU seq2seq model, evaluated through the prefix tree.
pub struct Seq2SeqModel {
    model: Seq2SeqDynamics,
    inference: Seq2SeqInference,
    scaling: StateScaling,
    /// The last history and its encoding: MCTS asks about one history a thousand times.
    encoded: Option<(History, HistoryContext)>,
}

impl Seq2SeqModel {
    /// Prepares `model` (eval mode, BatchNorm folded) with its training statistics.
    pub fn new(model: Seq2SeqDynamics, scaling: StateScaling) -> Result<Self> {
        scaling.validate()?;
        let inference = Seq2SeqInference::new(&model)?;
        Ok(Self { model, inference, scaling, encoded: None })
    }

    /// The encoding of `history`, computed once per distinct history.
    fn context(&mut self, history: &History) -> Result<HistoryContext> {
        if let Some((h, ctx)) = &self.encoded
            && h == history
        {
            return Ok(ctx.clone());
        }
        let frames = self.scaling.frames(history, image_input(&self.model.frame))?;
        let ctx = self.inference.context(&self.model, &frames)?;
        self.encoded = Some((history.clone(), ctx.clone()));
        Ok(ctx)
    }

    fn rows(&self, t: &Tensor) -> Vec<BucketState> {
        (0..t.rows()).map(|i| self.scaling.denormalise(t.row(i))).collect()
    }
}

impl DynamicsModel for Seq2SeqModel {
    fn name(&self) -> &'static str {
        "seq2seq"
    }

    fn history_len(&self) -> usize {
        self.model.history()
    }

    fn predict(
        &mut self,
        history: &History,
        sequences: &[Primitive],
        k: usize,
    ) -> Result<Vec<BucketState>> {
        let ctx = self.context(history)?;
        let actions: Vec<usize> = sequences.iter().map(|p| p.index()).collect();
        let pred = self.inference.evaluate_sequences(&ctx, &actions, k)?;
        let states = self.rows(&pred);
        check_predictions(self.name(), &states, sequences.len())?;
        Ok(states)
    }

    fn predict_tree(&mut self, history: &History, depth: usize) -> Result<TreeStates> {
        let ctx = self.context(history)?;
        let all: Vec<usize> = (0..N_PRIMITIVES).collect();
        let tree = self.inference.evaluate_tree(&ctx, &all, depth)?;
        let levels: Vec<Vec<BucketState>> = tree.levels.iter().map(|t| self.rows(t)).collect();
        for (d, level) in levels.iter().enumerate() {
            check_predictions(self.name(), level, N_PRIMITIVES.pow(d as u32 + 1))?;
        }
        Ok(TreeStates { levels })
    }
}

/// The paper's feed-forward baseline (predicts all `k` states at once; `k` is fixed by the
/// model). Sequences are evaluated in chunks of `chunk` windows that share the history.
pub struct FeedForwardModel {
    model: FeedForwardDynamics,
    scaling: StateScaling,
    /// Windows per forward pass.
    pub chunk: usize,
}

impl FeedForwardModel {
    /// Wraps `model` with its training statistics.
    pub fn new(model: FeedForwardDynamics, scaling: StateScaling) -> Result<Self> {
        scaling.validate()?;
        Ok(Self { model, scaling, chunk: 1024 })
    }
}

impl DynamicsModel for FeedForwardModel {
    fn name(&self) -> &'static str {
        "feed-forward"
    }

    fn history_len(&self) -> usize {
        self.model.history()
    }

    fn predict(
        &mut self,
        history: &History,
        sequences: &[Primitive],
        k: usize,
    ) -> Result<Vec<BucketState>> {
        if k != self.model.horizon() {
            return Err(Error::InvalidConfig {
                field: "horizon".into(),
                reason: format!(
                    "the feed-forward model predicts {} steps, asked for {k}",
                    self.model.horizon()
                ),
            });
        }
        let one = self.scaling.frames(history, image_input(&self.model.frame))?;
        let mut out = Vec::with_capacity(sequences.len());
        for chunk in sequences.chunks(self.chunk.max(1) * k) {
            let b = chunk.len() / k;
            let repeat = |t: &Tensor| -> Result<Tensor> {
                let mut shape = t.shape().to_vec();
                shape[0] *= b;
                Ok(Tensor::from_vec(&shape, t.data().repeat(b))?)
            };
            let frames = Frames {
                image_features: None,
                images: one.images.as_ref().map(repeat).transpose()?,
                poses: repeat(&one.poses)?,
                wrenches: repeat(&one.wrenches)?,
            };
            let batch = DynamicsBatch {
                batch: b,
                frames,
                actions: chunk.iter().map(|p| p.index()).collect(),
            };
            let pred = self.model.forward(&batch)?;
            out.extend((0..pred.rows()).map(|i| self.scaling.denormalise(pred.row(i))));
        }
        check_predictions(self.name(), &out, sequences.len())?;
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scaling_is_fit_from_states_and_passes_constant_dimensions_through() {
        let state = |x: f64, fz: f64| BucketState {
            pose: BucketPose { x, y: 0.0, z: 0.1, pitch: 0.2 },
            force: [0.0, 0.0, fz],
        };
        let states = [state(0.4, 1.0), state(0.6, 3.0)];
        let s = StateScaling::fit(&states).unwrap();
        // x: mean 0.5, population std 0.1; fz: mean 2, std 1; y, z, pitch, fx, fy constant.
        assert!((s.mean[0] - 0.5).abs() < 1e-12 && (s.std[0] - 0.1).abs() < 1e-12);
        assert!((s.mean[6] - 2.0).abs() < 1e-12 && (s.std[6] - 1.0).abs() < 1e-12);
        assert_eq!((s.mean[2], s.std[2]), (0.1, 1.0));
        assert_eq!(s.std[1], 1.0);
        s.validate().unwrap();
        assert!(StateScaling::fit(&states[..1]).is_err(), "one state");
        assert!(StateScaling::fit(&[state(f64::NAN, 0.0), state(0.0, 0.0)]).is_err());
        // A round trip through the normalisation.
        let back = s.denormalise(&s.normalise(&states[1]));
        assert!((back.pose.x - 0.6).abs() < 1e-6 && (back.force[2] - 3.0).abs() < 1e-6);
    }
}
