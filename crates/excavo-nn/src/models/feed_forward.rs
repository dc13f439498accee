//! zhu-rocks' feed-forward baseline: the same per-frame encoders, the `l` latents and `k` action
//! features concatenated, five FC layers of widths (l+k)x512, (l+k)x1024, (l+k)x512, kx512, kx64
//! (BatchNorm + LeakyReLU), and a linear layer predicting all `k` states at once.

use serde::{Deserialize, Serialize};

use super::frame::{FrameCache, FrameEncoder, FrameEncoderConfig};
use super::seq2seq::DynamicsBatch;
use super::{N_ACTIONS, STATE_DIM};
use crate::layers::dense::DenseCache;
use crate::layers::mlp::MlpCache;
use crate::layers::{Activation, Dense, DenseConfig, Mlp, MlpConfig};
use crate::{ChaCha8Rng, Error, Result, Tensor};

/// Sizes of a [`FeedForwardDynamics`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FeedForwardConfig {
    /// History length `l`.
    pub history: usize,
    /// Horizon `k`.
    pub horizon: usize,
    /// The per-frame encoders.
    pub frame: FrameEncoderConfig,
    /// Width of the action FC.
    pub action_feature: usize,
    /// The paper's width unit (512); the layers are (l+k)u, 2(l+k)u, (l+k)u, ku, ku/8.
    pub width_unit: usize,
}

impl FeedForwardConfig {
    /// excavo's zhu-rocks FF baseline: the seq2seq model's encoders ([`Seq2SeqConfig::zhu_rocks`])
    /// and a width unit of 60 instead of the paper's 512, so that, excluding the encoders, the
    /// RNN is about 1/3 of FF with `l = 1` (the paper's comparison; with our RNN's hidden 128, a
    /// unit of 512 would make it 1/190).
    ///
    /// [`Seq2SeqConfig::zhu_rocks`]: super::Seq2SeqConfig::zhu_rocks
    pub fn zhu_rocks(history: usize, horizon: usize, images: bool) -> Self {
        let rnn = super::Seq2SeqConfig::zhu_rocks(horizon, images);
        Self {
            history,
            horizon,
            frame: rnn.frame,
            action_feature: rnn.action_feature,
            width_unit: 60,
        }
    }

    /// The hidden widths for this config.
    pub fn widths(&self) -> Vec<usize> {
        let (lk, k, u) = (self.history + self.horizon, self.horizon, self.width_unit);
        vec![lk * u, 2 * lk * u, lk * u, k * u, (k * u / 8).max(1)]
    }

    /// Initialises the model.
    pub fn init(&self, rng: &mut ChaCha8Rng) -> Result<FeedForwardDynamics> {
        if self.history == 0 || self.horizon == 0 || self.width_unit == 0 {
            return Err(Error::InvalidConfig {
                field: "feed_forward".into(),
                reason: "history, horizon and width_unit must be > 0".into(),
            });
        }
        let frame = self.frame.init(rng)?;
        let d_in = self.history * frame.latent() + self.horizon * self.action_feature;
        let mlp = MlpConfig {
            d_in,
            hidden: self.widths(),
            d_out: self.horizon * STATE_DIM,
            activation: Activation::LEAKY_RELU,
            batch_norm: true,
        };
        Ok(FeedForwardDynamics {
            action: DenseConfig::bn_leaky(N_ACTIONS, self.action_feature).init(rng),
            mlp: mlp.init(rng)?,
            frame,
            history: self.history,
            horizon: self.horizon,
        })
    }
}

/// The FF baseline; PyTorch names `frame.*`, `action.*`, `mlp.*`.
#[derive(Clone, Debug, PartialEq)]
pub struct FeedForwardDynamics {
    /// Per-frame encoders.
    pub frame: FrameEncoder,
    /// Action FC.
    pub action: Dense,
    /// The five FC layers and the output layer.
    pub mlp: Mlp,
    history: usize,
    horizon: usize,
}

/// What [`FeedForwardDynamics::backward`] needs.
#[derive(Clone, Debug)]
pub struct FeedForwardCache {
    frame: FrameCache,
    action: DenseCache,
    mlp: MlpCache,
    batch: usize,
}

impl FeedForwardDynamics {
    /// History length `l`.
    pub fn history(&self) -> usize {
        self.history
    }

    /// Horizon `k` (the model predicts exactly `k` states).
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    fn assemble(&self, z: &Tensor, a: &Tensor, batch: usize) -> Result<Tensor> {
        let z = z.clone().reshape(&[batch, self.history * z.cols()])?;
        let a = a.clone().reshape(&[batch, self.horizon * a.cols()])?;
        Tensor::concat_cols(&[&z, &a])
    }

    /// Eval mode: `[B * k, 7]`.
    pub fn forward(&self, batch: &DynamicsBatch) -> Result<Tensor> {
        batch.check(self.history, self.horizon)?;
        let z = self.frame.forward(&batch.frames)?;
        let a = self.action.forward(&batch.one_hot_actions()?)?;
        let y = self.mlp.forward(&self.assemble(&z, &a, batch.batch)?)?;
        y.reshape(&[batch.batch * self.horizon, STATE_DIM])
    }

    /// Training mode.
    pub fn forward_train(&mut self, batch: &DynamicsBatch) -> Result<(Tensor, FeedForwardCache)> {
        batch.check(self.history, self.horizon)?;
        let (z, frame) = self.frame.forward_train(&batch.frames)?;
        let (a, action) = self.action.forward_train(&batch.one_hot_actions()?)?;
        let x = self.assemble(&z, &a, batch.batch)?;
        let (y, mlp) = self.mlp.forward_train(&x)?;
        Ok((
            y.reshape(&[batch.batch * self.horizon, STATE_DIM])?,
            FeedForwardCache { frame, action, mlp, batch: batch.batch },
        ))
    }

    /// Hands a finished step's scratch buffers (the image encoder's traces) back for the next step.
    pub fn recycle(&mut self, cache: FeedForwardCache) {
        self.frame.recycle(cache.frame);
    }

    /// Accumulates gradients from `d_out: [B * k, 7]`.
    pub fn backward(&mut self, cache: &FeedForwardCache, d_out: &Tensor) -> Result<()> {
        let b = cache.batch;
        let d = d_out.clone().reshape(&[b, self.horizon * STATE_DIM])?;
        let dx = self.mlp.backward(&cache.mlp, &d);
        let latent = self.frame.latent();
        let parts = dx.split_cols(&[self.history * latent, self.horizon * self.action.d_out()])?;
        let dz = parts[0].clone().reshape(&[b * self.history, latent])?;
        let da = parts[1].clone().reshape(&[b * self.horizon, self.action.d_out()])?;
        self.action.backward(&cache.action, &da);
        self.frame.backward(&cache.frame, &dz);
        Ok(())
    }
}

crate::module!(FeedForwardDynamics {
    child "frame" => frame,
    child "action" => action,
    child "mlp" => mlp,
});

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Module;
    use crate::models::Seq2SeqConfig;

    /// Trainable scalars outside the per-frame encoders (`frame.*`).
    fn beyond_encoders(m: &dyn Module) -> usize {
        let mut n = 0;
        m.visit_params("", &mut |name, p| {
            if !name.starts_with("frame.") {
                n += p.value.numel();
            }
        });
        n
    }

    #[test]
    fn the_rnn_is_about_a_third_of_ff_with_one_history_step_beyond_the_encoders() {
        let rng = &mut crate::rng_from_seed(0);
        let rnn = Seq2SeqConfig::zhu_rocks(7, false).init(rng).unwrap();
        let ff = FeedForwardConfig::zhu_rocks(1, 5, false).init(rng).unwrap();
        let (r, f) = (beyond_encoders(&rnn), beyond_encoders(&ff));
        eprintln!(
            "beyond the encoders: RNN {r}, FF(l = 1, k = 5) {f}, ratio {:.3}",
            r as f64 / f as f64
        );
        let ratio = r as f64 / f as f64;
        assert!((0.28..0.38).contains(&ratio), "RNN {r} / FF {f} = {ratio}");
        // The encoders are the same modules in both.
        assert_eq!(rnn.num_params() - r, ff.num_params() - f);
    }
}
