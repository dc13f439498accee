//! zhu-rocks' multimodal seq2seq dynamics: per-frame encoders fused into `z`, an encoder GRU over
//! `l` history vectors, and a decoder GRU whose input is an FC of the one-hot action concatenated
//! with the additive-attention context over the encoder states; separate heads for pose (4) and
//! force (3).
//!
//! The decoder starts from the encoder's last state; at step j the attention query is the
//! decoder state before the step (Bahdanau). Outputs are rows `b * k + j`.
//!
//! With [`Seq2SeqConfig::residual_pose`] the pose head predicts each step's pose *change*, and
//! the predicted pose is the last history pose plus the changes so far. With a
//! [`Seq2SeqConfig::pose_prior`] as well, each step's change is the prior change of its action
//! (the primitive's nominal displacement) plus the head's correction, and the head's output
//! layer starts at zero: the untrained model is kinematics, and the network spends its capacity
//! on how the rocks make the motion differ from it.

use serde::{Deserialize, Serialize};

use super::frame::{FrameCache, FrameEncoder, FrameEncoderConfig, Frames};
use super::{N_ACTIONS, POSE_DIM, STATE_DIM, WRENCH_DIM};
use crate::layers::attention::AttentionCache;
use crate::layers::dense::DenseCache;
use crate::layers::gru::GruStepCache;
use crate::layers::mlp::MlpCache;
use crate::layers::{
    Activation, AdditiveAttention, AdditiveAttentionConfig, Dense, DenseConfig, GruCell,
    GruCellConfig, Mlp, MlpConfig,
};
use crate::{ChaCha8Rng, Error, Result, Tensor};

/// Sizes of a [`Seq2SeqDynamics`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Seq2SeqConfig {
    /// History length `l`.
    pub history: usize,
    /// Prediction horizon `k`.
    pub horizon: usize,
    /// The per-frame encoders (modalities switchable).
    pub frame: FrameEncoderConfig,
    /// GRU hidden size (encoder and decoder).
    pub hidden: usize,
    /// Width of the action FC.
    pub action_feature: usize,
    /// Attention width.
    pub attn_dim: usize,
    /// Hidden width of each output head.
    pub head_hidden: usize,
    /// Whether the pose head predicts pose changes, summed onto the last history pose (module
    /// docs); `false` (absolute poses, the paper's reading) in files written before it existed.
    #[serde(default)]
    pub residual_pose: bool,
    /// With a residual pose: each action's expected pose change (one row per action slot, in
    /// the units the model predicts), which the pose head corrects; `None`: the head predicts
    /// the whole change.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose_prior: Option<Vec<[f32; POSE_DIM]>>,
}

impl Seq2SeqConfig {
    /// excavo's zhu-rocks configuration (history 7, hidden 128: the benchmark shapes;
    /// docs/papers.md lists the sizes) with `horizon` decoder steps, with or without the encoder
    /// of the zhu-rocks camera's 96 x 48 RGB images.
    pub fn zhu_rocks(horizon: usize, images: bool) -> Self {
        Self {
            history: 7,
            horizon,
            frame: super::FrameEncoderConfig {
                image: images.then(|| {
                    crate::layers::ImageEncoderConfig::small(48, 64).for_images(3, 48, 96)
                }),
                pose_feature: Some(32),
                wrench_feature: Some(32),
                latent: 128,
            },
            hidden: 128,
            action_feature: 32,
            attn_dim: 64,
            head_hidden: 64,
            residual_pose: true,
            pose_prior: None,
        }
    }

    /// Initialises the model (PyTorch defaults for every layer).
    pub fn init(&self, rng: &mut ChaCha8Rng) -> Result<Seq2SeqDynamics> {
        if self.history == 0 || self.horizon == 0 || self.hidden == 0 {
            return Err(Error::InvalidConfig {
                field: "seq2seq".into(),
                reason: "history, horizon and hidden must be > 0".into(),
            });
        }
        if let Some(prior) = &self.pose_prior {
            if !self.residual_pose || prior.len() != N_ACTIONS {
                return Err(Error::InvalidConfig {
                    field: "seq2seq.pose_prior".into(),
                    reason: format!(
                        "needs residual_pose and one row per action ({N_ACTIONS}), got {} rows",
                        prior.len()
                    ),
                });
            }
            if prior.iter().flatten().any(|v| !v.is_finite()) {
                return Err(Error::InvalidConfig {
                    field: "seq2seq.pose_prior".into(),
                    reason: "not finite".into(),
                });
            }
        }
        let frame = self.frame.init(rng)?;
        let latent = frame.latent();
        let head = |d_out| MlpConfig {
            d_in: self.hidden,
            hidden: vec![self.head_hidden],
            d_out,
            activation: Activation::LEAKY_RELU,
            batch_norm: true,
        };
        let mut pose_head = head(POSE_DIM).init(rng)?;
        if self.pose_prior.is_some() {
            // Start at the prior (zero correction): the head learns what kinematics misses.
            pose_head.out.weight.value.data_mut().iter_mut().for_each(|w| *w = 0.0);
            if let Some(b) = &mut pose_head.out.bias {
                b.value.data_mut().iter_mut().for_each(|w| *w = 0.0);
            }
        }
        Ok(Seq2SeqDynamics {
            encoder: GruCellConfig { input: latent, hidden: self.hidden }.init(rng),
            action: DenseConfig::bn_leaky(N_ACTIONS, self.action_feature).init(rng),
            attention: AdditiveAttentionConfig {
                enc_dim: self.hidden,
                query_dim: self.hidden,
                attn_dim: self.attn_dim,
            }
            .init(rng),
            decoder: GruCellConfig {
                input: self.action_feature + self.hidden,
                hidden: self.hidden,
            }
            .init(rng),
            pose_head,
            force_head: head(WRENCH_DIM).init(rng)?,
            frame,
            history: self.history,
            horizon: self.horizon,
            residual_pose: self.residual_pose,
            pose_prior: self.pose_prior.clone(),
        })
    }
}

/// A batch for the dynamics models: `batch` windows of `l` history frames and `k` actions.
#[derive(Clone, Debug, PartialEq)]
pub struct DynamicsBatch {
    /// Number of windows `B`.
    pub batch: usize,
    /// History frames, row `b * l + t`.
    pub frames: Frames,
    /// Future actions in `0..10`, index `b * k + j`.
    pub actions: Vec<usize>,
}

impl DynamicsBatch {
    /// The actions as one-hot rows `[B * k, 10]`.
    pub fn one_hot_actions(&self) -> Result<Tensor> {
        let mut t = Tensor::zeros(&[self.actions.len(), N_ACTIONS]);
        for (i, &a) in self.actions.iter().enumerate() {
            if a >= N_ACTIONS {
                return Err(Error::Shape {
                    context: format!("action {i} out of range"),
                    expected: vec![N_ACTIONS],
                    got: vec![a],
                });
            }
            t.data_mut()[i * N_ACTIONS + a] = 1.0;
        }
        Ok(t)
    }

    pub(crate) fn check(&self, history: usize, horizon: usize) -> Result<()> {
        let rows = self.frames.poses.rows();
        if rows != self.batch * history || self.actions.len() != self.batch * horizon {
            return Err(Error::Shape {
                context: "DynamicsBatch (frames = B * l, actions = B * k)".into(),
                expected: vec![self.batch * history, self.batch * horizon],
                got: vec![rows, self.actions.len()],
            });
        }
        Ok(())
    }
}

/// The seq2seq model; PyTorch names `frame.*`, `encoder.*`, `action.*`, `attention.*`,
/// `decoder.*`, `pose_head.*`, `force_head.*`.
#[derive(Clone, Debug, PartialEq)]
pub struct Seq2SeqDynamics {
    /// Per-frame encoders.
    pub frame: FrameEncoder,
    /// Encoder GRU.
    pub encoder: GruCell,
    /// Action FC.
    pub action: Dense,
    /// Attention over encoder states.
    pub attention: AdditiveAttention,
    /// Decoder GRU.
    pub decoder: GruCell,
    /// Pose head.
    pub pose_head: Mlp,
    /// Force head.
    pub force_head: Mlp,
    history: usize,
    horizon: usize,
    residual_pose: bool,
    pose_prior: Option<Vec<[f32; POSE_DIM]>>,
}

/// What [`Seq2SeqDynamics::backward`] needs.
#[derive(Clone, Debug)]
pub struct Seq2SeqCache {
    frame: FrameCache,
    encoder: Vec<GruStepCache>,
    action: DenseCache,
    attention: Vec<AttentionCache>,
    decoder: Vec<GruStepCache>,
    pose_head: MlpCache,
    force_head: MlpCache,
    batch: usize,
}

/// Rows `b * n + t` of `x` for every b, as `[B, cols]`.
///
/// Rows are `last dimension` wide, so `x` may be `[B * n, c]` or `[B, n, c]`.
pub(crate) fn gather_step(x: &Tensor, batch: usize, n: usize, t: usize) -> Tensor {
    let c = x.shape().last().copied().unwrap_or(1);
    let mut out = Tensor::zeros(&[batch, c]);
    for b in 0..batch {
        let at = (b * n + t) * c;
        out.data_mut()[b * c..(b + 1) * c].copy_from_slice(&x.data()[at..at + c]);
    }
    out
}

/// Adds `src` rows into rows `b * n + t` of `dst` (`[B * n, c]` or `[B, n, c]`).
pub(crate) fn scatter_step(dst: &mut Tensor, src: &Tensor, n: usize, t: usize) {
    let c = src.cols();
    for b in 0..src.rows() {
        let row = &mut dst.data_mut()[(b * n + t) * c..(b * n + t + 1) * c];
        row.iter_mut().zip(src.row(b)).for_each(|(d, s)| *d += s);
    }
}

impl Seq2SeqDynamics {
    /// History length `l`.
    pub fn history(&self) -> usize {
        self.history
    }

    /// Horizon `k`.
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// Hidden size.
    pub fn hidden(&self) -> usize {
        self.encoder.hidden()
    }

    /// Whether the pose head predicts pose changes ([`Seq2SeqConfig::residual_pose`]).
    pub fn residual_pose(&self) -> bool {
        self.residual_pose
    }

    /// Each action's prior pose change ([`Seq2SeqConfig::pose_prior`]).
    pub fn pose_prior(&self) -> Option<&[[f32; POSE_DIM]]> {
        self.pose_prior.as_deref()
    }

    /// With a residual pose, `changes: [B * k, 4]` (plus each action's prior change) summed
    /// onto each window's last history pose (rows `b * l + l - 1` of `poses`); otherwise
    /// `changes` as they are.
    fn poses_from(&self, batch: &DynamicsBatch, changes: Tensor) -> Tensor {
        let (poses, actions, batch) = (&batch.frames.poses, &batch.actions, batch.batch);
        if !self.residual_pose {
            return changes;
        }
        let (l, k) = (self.history, self.horizon);
        let mut out = changes;
        for b in 0..batch {
            let mut acc: [f32; POSE_DIM] =
                std::array::from_fn(|d| poses.data()[(b * l + l - 1) * POSE_DIM + d]);
            for j in 0..k {
                let prior =
                    self.pose_prior.as_ref().map_or([0.0; POSE_DIM], |p| p[actions[b * k + j]]);
                let row = &mut out.data_mut()[(b * k + j) * POSE_DIM..(b * k + j + 1) * POSE_DIM];
                for ((a, r), p) in acc.iter_mut().zip(row.iter_mut()).zip(prior) {
                    *a += *r + p;
                    *r = *a;
                }
            }
        }
        out
    }

    /// The gradient with respect to the pose head's outputs from that with respect to the
    /// poses: with a residual pose, step j's change moves every later pose, so it collects the
    /// gradients of steps j..k.
    fn pose_head_gradient(&self, d_pose: Tensor, batch: usize) -> Tensor {
        if !self.residual_pose {
            return d_pose;
        }
        let k = self.horizon;
        let mut out = d_pose;
        for b in 0..batch {
            let mut acc = [0.0f32; POSE_DIM];
            for j in (0..k).rev() {
                let row = &mut out.data_mut()[(b * k + j) * POSE_DIM..(b * k + j + 1) * POSE_DIM];
                for (a, r) in acc.iter_mut().zip(row.iter_mut()) {
                    *a += *r;
                    *r = *a;
                }
            }
        }
        out
    }

    /// Reads `history` states and predicts `horizon` steps from now on: no weight depends on
    /// either (the GRUs step, the attention spans whatever the encoder saw), so one model trains
    /// at horizon 1, then at k, and is measured at every (l, k) (zhu-rocks' Fig. 5).
    pub fn set_shape(&mut self, history: usize, horizon: usize) -> Result<()> {
        if history == 0 || horizon == 0 {
            return Err(Error::InvalidConfig {
                field: "seq2seq".into(),
                reason: format!("history and horizon must be > 0, got {history} and {horizon}"),
            });
        }
        self.history = history;
        self.horizon = horizon;
        Ok(())
    }

    /// Eval mode: predicted states `[B * k, 7]` (pose, force), rows `b * k + j`.
    pub fn forward(&self, batch: &DynamicsBatch) -> Result<Tensor> {
        batch.check(self.history, self.horizon)?;
        let z = self.frame.forward(&batch.frames)?;
        let a_emb = self.action.forward(&batch.one_hot_actions()?)?;
        let (enc, mut s) = self.encode(&z, batch.batch)?;
        let mut dec = Tensor::zeros(&[batch.batch * self.horizon, self.hidden()]);
        for j in 0..self.horizon {
            let (ctx, _) = self.attention.forward(&enc, &s)?;
            let x =
                Tensor::concat_cols(&[&gather_step(&a_emb, batch.batch, self.horizon, j), &ctx])?;
            s = self.decoder.forward(&x, &s)?;
            scatter_step(&mut dec, &s, self.horizon, j);
        }
        let pose = self.poses_from(batch, self.pose_head.forward(&dec)?);
        let force = self.force_head.forward(&dec)?;
        Tensor::concat_cols(&[&pose, &force])
    }

    /// Encoder states `[B, l, H]` and the last state `[B, H]` for latents `z: [B * l, latent]`.
    pub(crate) fn encode(&self, z: &Tensor, batch: usize) -> Result<(Tensor, Tensor)> {
        let hd = self.hidden();
        let mut h = Tensor::zeros(&[batch, hd]);
        let mut enc = Tensor::zeros(&[batch, self.history, hd]);
        for t in 0..self.history {
            h = self.encoder.forward(&gather_step(z, batch, self.history, t), &h)?;
            scatter_step(&mut enc, &h, self.history, t);
        }
        Ok((enc, h))
    }

    /// Training mode: predictions and the cache for [`backward`](Self::backward).
    pub fn forward_train(&mut self, batch: &DynamicsBatch) -> Result<(Tensor, Seq2SeqCache)> {
        batch.check(self.history, self.horizon)?;
        let (b, l, k, hd) = (batch.batch, self.history, self.horizon, self.hidden());
        let (z, frame) = self.frame.forward_train(&batch.frames)?;
        let mut h = Tensor::zeros(&[b, hd]);
        let mut enc = Tensor::zeros(&[b, l, hd]);
        let mut encoder = Vec::with_capacity(l);
        for t in 0..l {
            let (next, c) = self.encoder.forward_train(&gather_step(&z, b, l, t), &h)?;
            encoder.push(c);
            h = next;
            scatter_step(&mut enc, &h, l, t);
        }
        let (a_emb, action) = self.action.forward_train(&batch.one_hot_actions()?)?;
        let mut s = h;
        let mut dec = Tensor::zeros(&[b * k, hd]);
        let (mut attention, mut decoder) = (Vec::with_capacity(k), Vec::with_capacity(k));
        for j in 0..k {
            let (ctx, ac) = self.attention.forward_train(&enc, &s)?;
            let x = Tensor::concat_cols(&[&gather_step(&a_emb, b, k, j), &ctx])?;
            let (next, dc) = self.decoder.forward_train(&x, &s)?;
            attention.push(ac);
            decoder.push(dc);
            s = next;
            scatter_step(&mut dec, &s, k, j);
        }
        let (pose, pose_head) = self.pose_head.forward_train(&dec)?;
        let pose = self.poses_from(batch, pose);
        let (force, force_head) = self.force_head.forward_train(&dec)?;
        let out = Tensor::concat_cols(&[&pose, &force])?;
        Ok((
            out,
            Seq2SeqCache {
                frame,
                encoder,
                action,
                attention,
                decoder,
                pose_head,
                force_head,
                batch: b,
            },
        ))
    }

    /// Hands a finished step's scratch buffers (the image encoder's traces) back for the next step.
    pub fn recycle(&mut self, cache: Seq2SeqCache) {
        self.frame.recycle(cache.frame);
    }

    /// Accumulates every parameter's gradient from `d_out: [B * k, 7]` (backprop through time).
    pub fn backward(&mut self, cache: &Seq2SeqCache, d_out: &Tensor) -> Result<()> {
        let (b, l, k, hd) = (cache.batch, self.history, self.horizon, self.hidden());
        crate::error::check_shape(
            "Seq2SeqDynamics::backward",
            &[b * k, STATE_DIM],
            &[d_out.rows(), d_out.cols()],
        )?;
        let mut parts = d_out.split_cols(&[POSE_DIM, WRENCH_DIM])?.into_iter();
        let (d_pose, d_force) =
            (parts.next().unwrap_or_default(), parts.next().unwrap_or_default());
        let d_pose = self.pose_head_gradient(d_pose, b);
        let mut d_dec = self.pose_head.backward(&cache.pose_head, &d_pose);
        let d_force = self.force_head.backward(&cache.force_head, &d_force);
        d_dec.add_assign(&d_force);
        let a_dim = self.action.d_out();
        let mut d_enc = Tensor::zeros(&[b, l, hd]);
        let mut d_a = Tensor::zeros(&[b * k, a_dim]);
        let mut ds = Tensor::zeros(&[b, hd]);
        for j in (0..k).rev() {
            let step = gather_step(&d_dec, b, k, j);
            ds.add_assign(&step);
            let (dx, ds_prev) = self.decoder.backward(&cache.decoder[j], &ds);
            let split = dx.split_cols(&[a_dim, hd])?;
            scatter_step(&mut d_a, &split[0], k, j);
            let (de, dq) = self.attention.backward(&cache.attention[j], &split[1]);
            d_enc.add_assign(&de);
            ds = ds_prev;
            ds.add_assign(&dq);
        }
        self.action.backward(&cache.action, &d_a);
        let mut dh = ds;
        let mut dz = Tensor::zeros(&[b * l, self.frame.latent()]);
        for t in (0..l).rev() {
            dh.add_assign(&gather_step(&d_enc, b, l, t));
            let (dx, dh_prev) = self.encoder.backward(&cache.encoder[t], &dh);
            scatter_step(&mut dz, &dx, l, t);
            dh = dh_prev;
        }
        self.frame.backward(&cache.frame, &dz);
        Ok(())
    }
}

crate::module!(Seq2SeqDynamics {
    child "frame" => frame,
    child "encoder" => encoder,
    child "action" => action,
    child "attention" => attention,
    child "decoder" => decoder,
    child "pose_head" => pose_head,
    child "force_head" => force_head,
});
