//! Multi-layer perceptrons: hidden [`Dense`] blocks and a linear output layer.

use serde::{Deserialize, Serialize};

use super::activation::Activation;
use super::dense::{Dense, DenseCache, DenseConfig};
use super::linear::{Linear, LinearConfig};
use crate::module::{BufferMut, Module, Param, join};
use crate::{ChaCha8Rng, Error, Result, Tensor};

/// An MLP's shape: `d_in -> hidden[0] -> ... -> d_out`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MlpConfig {
    /// Input features.
    pub d_in: usize,
    /// Hidden widths.
    pub hidden: Vec<usize>,
    /// Output features (the last layer is linear).
    pub d_out: usize,
    /// Activation after every hidden layer.
    pub activation: Activation,
    /// BatchNorm in every hidden layer.
    pub batch_norm: bool,
}

impl MlpConfig {
    /// A plain ReLU MLP without BatchNorm (egli-m545's actuator, policy and value networks).
    pub fn relu(d_in: usize, hidden: &[usize], d_out: usize) -> Self {
        Self {
            d_in,
            hidden: hidden.to_vec(),
            d_out,
            activation: Activation::Relu,
            batch_norm: false,
        }
    }

    /// Checks the widths are non-zero.
    pub fn validate(&self) -> Result<()> {
        if self.d_in == 0 || self.d_out == 0 || self.hidden.contains(&0) {
            return Err(Error::InvalidConfig {
                field: "mlp".into(),
                reason: "widths must be > 0".into(),
            });
        }
        Ok(())
    }

    /// Initialises (PyTorch defaults).
    pub fn init(&self, rng: &mut ChaCha8Rng) -> Result<Mlp> {
        self.validate()?;
        let mut layers = Vec::new();
        let mut d = self.d_in;
        for &h in &self.hidden {
            let cfg = DenseConfig {
                d_in: d,
                d_out: h,
                batch_norm: self.batch_norm,
                activation: self.activation,
            };
            layers.push(cfg.init(rng));
            d = h;
        }
        Ok(Mlp { layers, out: LinearConfig::new(d, self.d_out).init(rng) })
    }
}

/// An MLP; PyTorch names `layers.{i}.linear.*`, `layers.{i}.bn.*`, `out.*`.
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp {
    /// Hidden blocks.
    pub layers: Vec<Dense>,
    /// Linear output layer.
    pub out: Linear,
}

/// What [`Mlp::backward`] needs.
#[derive(Clone, Debug)]
pub struct MlpCache {
    layers: Vec<DenseCache>,
    last_hidden: Tensor,
}

impl Mlp {
    /// Input features.
    pub fn d_in(&self) -> usize {
        self.layers.first().map(|l| l.linear.d_in()).unwrap_or_else(|| self.out.d_in())
    }

    /// Eval mode.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for layer in &self.layers {
            h = layer.forward_eval(&h)?;
        }
        self.out.forward(&h)
    }

    /// Training mode.
    pub fn forward_train(&mut self, x: &Tensor) -> Result<(Tensor, MlpCache)> {
        let mut h = x.clone();
        let mut caches = Vec::with_capacity(self.layers.len());
        for layer in &mut self.layers {
            let (out, cache) = layer.forward_train(&h)?;
            caches.push(cache);
            h = out;
        }
        let y = self.out.forward(&h)?;
        Ok((y, MlpCache { layers: caches, last_hidden: h }))
    }

    /// Accumulates gradients; returns the input gradient.
    pub fn backward(&mut self, cache: &MlpCache, dy: &Tensor) -> Tensor {
        let mut d = self.out.backward(&cache.last_hidden, dy);
        for (layer, c) in self.layers.iter_mut().zip(&cache.layers).rev() {
            d = layer.backward(c, &d);
        }
        d
    }
}

impl Module for Mlp {
    fn visit_params(&mut self, prefix: &str, f: &mut dyn FnMut(&str, &mut Param)) {
        for (i, layer) in self.layers.iter_mut().enumerate() {
            layer.visit_params(&join(prefix, &format!("layers.{i}")), f);
        }
        self.out.visit_params(&join(prefix, "out"), f);
    }

    fn visit_buffers(&mut self, prefix: &str, f: &mut dyn FnMut(&str, BufferMut<'_>)) {
        for (i, layer) in self.layers.iter_mut().enumerate() {
            layer.visit_buffers(&join(prefix, &format!("layers.{i}")), f);
        }
    }
}
