//! The papers' fully connected block: Linear, optionally BatchNorm, then an activation.

use serde::{Deserialize, Serialize};

use super::activation::Activation;
use super::batch_norm::{BatchNorm1d, BatchNormCache, BatchNormConfig};
use super::linear::{Linear, LinearConfig};
use crate::module::Param;
use crate::{ChaCha8Rng, Result, Tensor};

/// Sizes and options of a [`Dense`] block.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DenseConfig {
    /// Input features.
    pub d_in: usize,
    /// Output features.
    pub d_out: usize,
    /// BatchNorm between the Linear and the activation.
    pub batch_norm: bool,
    /// The activation.
    pub activation: Activation,
}

impl DenseConfig {
    /// Linear + BatchNorm + LeakyReLU(0.01): zhu-rocks' "every FC layer".
    pub fn bn_leaky(d_in: usize, d_out: usize) -> Self {
        Self { d_in, d_out, batch_norm: true, activation: Activation::LEAKY_RELU }
    }

    /// Initialises the block (PyTorch defaults).
    pub fn init(&self, rng: &mut ChaCha8Rng) -> Dense {
        Dense {
            linear: LinearConfig::new(self.d_in, self.d_out).init(rng),
            bn: self.batch_norm.then(|| BatchNormConfig::new(self.d_out).init()),
            activation: self.activation,
        }
    }
}

/// `activation(bn(linear(x)))`; PyTorch names `linear.*` and `bn.*`.
#[derive(Clone, Debug, PartialEq)]
pub struct Dense {
    /// The linear map.
    pub linear: Linear,
    /// The optional batch normalisation.
    pub bn: Option<BatchNorm1d>,
    /// The activation.
    pub activation: Activation,
}

/// What [`Dense::backward`] needs from the forward pass.
#[derive(Clone, Debug)]
pub struct DenseCache {
    pub(crate) x: Tensor,
    bn: Option<BatchNormCache>,
    /// The activation's input, kept only where its backward needs it.
    pub(crate) z: Option<Tensor>,
    pub(crate) y: Tensor,
}

impl Dense {
    /// Output features.
    pub fn d_out(&self) -> usize {
        self.linear.d_out()
    }

    /// Eval mode (BatchNorm with running statistics).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut y = self.linear.forward(x)?;
        if let Some(bn) = &self.bn {
            y = bn.forward(&y)?;
        }
        self.activation.forward(y.data_mut());
        Ok(y)
    }

    /// Training mode (BatchNorm with batch statistics; running averages updated).
    pub fn forward_train(&mut self, x: &Tensor) -> Result<(Tensor, DenseCache)> {
        let mut y = self.linear.forward(x)?;
        let bn = match &mut self.bn {
            Some(bn) => {
                let (out, cache) = bn.forward_train(&y)?;
                y = out;
                Some(cache)
            }
            None => None,
        };
        let z = self.activation.backward_needs_input().then(|| y.clone());
        self.activation.forward(y.data_mut());
        Ok((y.clone(), DenseCache { x: x.clone(), bn, z, y }))
    }

    /// Accumulates gradients; returns the input gradient.
    pub fn backward(&mut self, cache: &DenseCache, dy: &Tensor) -> Tensor {
        let mut d = dy.clone();
        self.activation.backward(cache.z.as_ref().map(Tensor::data), cache.y.data(), d.data_mut());
        if let (Some(bn), Some(bn_cache)) = (&mut self.bn, &cache.bn) {
            d = bn.backward(bn_cache, &d);
        }
        self.linear.backward(&cache.x, &d)
    }

    /// The eval-mode block with BatchNorm folded into the Linear: one matrix product.
    pub fn folded(&self) -> (Linear, Activation) {
        let mut linear = self.linear.clone();
        if let Some(bn) = &self.bn {
            let (scale, shift) = bn.eval_affine();
            let d_in = linear.d_in();
            let w = linear.weight.value.data_mut();
            for (o, s) in scale.iter().enumerate() {
                w[o * d_in..(o + 1) * d_in].iter_mut().for_each(|v| *v *= s);
            }
            let mut bias = match &linear.bias {
                Some(b) => b.value.data().to_vec(),
                None => vec![0.0; scale.len()],
            };
            for o in 0..scale.len() {
                bias[o] = bias[o] * scale[o] + shift[o];
            }
            let n = bias.len();
            linear.bias = Some(Param::new(
                Tensor::from_vec(&[n], bias).unwrap_or_else(|_| Tensor::zeros(&[n])),
            ));
        }
        (linear, self.activation)
    }
}

crate::module!(Dense {
    child "linear" => linear,
    opt_child "bn" => bn,
});
