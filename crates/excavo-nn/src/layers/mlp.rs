//! Multi-layer perceptrons: hidden [`Dense`] blocks and a linear output layer.

use serde::{Deserialize, Serialize};

use super::activation::Activation;
use super::dense::{Dense, DenseCache, DenseConfig};
use super::linear::{Linear, LinearConfig};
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

    /// Widest layer a config may ask for (a 65536 x 65536 layer is 16 GiB of weights).
    pub const MAX_WIDTH: usize = 1 << 16;

    /// Checks the widths (non-zero, at most [`MlpConfig::MAX_WIDTH`]) and the activation's
    /// parameter (finite).
    pub fn validate(&self) -> Result<()> {
        self.activation.validate()?;
        check_widths("mlp", &self.hidden)?;
        if self.d_in == 0 || self.d_out == 0 || self.hidden.contains(&0) {
            return Err(Error::InvalidConfig {
                field: "mlp".into(),
                reason: "widths must be > 0".into(),
            });
        }
        let widths: Vec<usize> = std::iter::once(self.d_in)
            .chain(self.hidden.iter().copied())
            .chain([self.d_out])
            .collect();
        for pair in widths.windows(2) {
            if Tensor::checked_len(pair).is_none() {
                return Err(Error::InvalidConfig {
                    field: "mlp".into(),
                    reason: format!(
                        "a {} x {} layer exceeds {} weights",
                        pair[0],
                        pair[1],
                        Tensor::MAX_ELEMENTS
                    ),
                });
            }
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
        Ok(Mlp {
            layers,
            out: LinearConfig::new(d, self.d_out).init(rng),
            workspace: MlpWorkspace::default(),
        })
    }
}

/// Checks hidden widths: each in `1..=MlpConfig::MAX_WIDTH` (the error names `field`).
pub fn check_widths(field: &str, hidden: &[usize]) -> Result<()> {
    match hidden.iter().find(|w| **w == 0 || **w > MlpConfig::MAX_WIDTH) {
        Some(w) => Err(Error::InvalidConfig {
            field: field.into(),
            reason: format!("widths must be 1..={}, got {w}", MlpConfig::MAX_WIDTH),
        }),
        None => Ok(()),
    }
}

/// An MLP; PyTorch names `layers.{i}.linear.*`, `layers.{i}.bn.*`, `out.*`.
#[derive(Clone, Debug)]
pub struct Mlp {
    /// Hidden blocks.
    pub layers: Vec<Dense>,
    /// Linear output layer.
    pub out: Linear,
    /// Buffers reused by [`Mlp::train_step`] (not part of the model's value).
    workspace: MlpWorkspace,
}

impl PartialEq for Mlp {
    fn eq(&self, other: &Self) -> bool {
        self.layers == other.layers && self.out == other.out
    }
}

/// Activations and gradient buffers kept between training steps, so that a full-batch step on
/// hundreds of thousands of rows does not allocate (and page-fault) gigabytes every time.
#[derive(Clone, Debug, Default)]
struct MlpWorkspace {
    outputs: Vec<Vec<f32>>,
    /// Pre-activations, kept only for an activation whose backward needs its input.
    pre: Vec<Vec<f32>>,
    grad_a: Vec<f32>,
    grad_b: Vec<f32>,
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

    /// Outputs.
    pub fn d_out(&self) -> usize {
        self.out.d_out()
    }

    /// Eval mode.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for layer in &self.layers {
            h = layer.forward(&h)?;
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

    /// One training step: forward, `loss` (prediction -> value and gradient), backward with the
    /// gradients accumulated. Without BatchNorm it reuses internal buffers and skips the input
    /// gradient; with BatchNorm it is `forward_train` + `backward`.
    pub fn train_step(
        &mut self,
        x: &Tensor,
        loss: &mut dyn FnMut(&Tensor) -> Result<(f32, Tensor)>,
    ) -> Result<f32> {
        if self.layers.iter().any(|l| l.bn.is_some()) {
            let (pred, cache) = self.forward_train(x)?;
            let (value, grad) = loss(&pred)?;
            self.backward(&cache, &grad);
            return Ok(value);
        }
        crate::error::check_shape(
            "Mlp::train_step",
            &[x.rows(), self.d_in()],
            &[x.rows(), x.cols()],
        )?;
        let rows = x.rows();
        let mut ws = std::mem::take(&mut self.workspace);
        ws.outputs.resize(self.layers.len(), Vec::new());
        ws.pre.resize(self.layers.len(), Vec::new());
        for i in 0..self.layers.len() {
            let (done, rest) = ws.outputs.split_at_mut(i);
            let input: &[f32] = if i == 0 { x.data() } else { &done[i - 1] };
            let layer = &self.layers[i];
            let out = &mut rest[0];
            out.resize(rows * layer.d_out(), 0.0);
            layer.linear.forward_into(input, rows, out);
            ws.pre[i].clear();
            if layer.activation.backward_needs_input() {
                ws.pre[i].extend_from_slice(out);
            }
            layer.activation.forward(out);
        }
        let last: &[f32] = ws.outputs.last().map_or(x.data(), |v| v.as_slice());
        let mut pred = Tensor::zeros(&[rows, self.out.d_out()]);
        self.out.forward_into(last, rows, pred.data_mut());
        let (value, grad) = loss(&pred)?;
        crate::error::check_shape("Mlp::train_step loss gradient", pred.shape(), grad.shape())?;
        self.out.backward_params_slices(last, grad.data(), rows);
        if !self.layers.is_empty() {
            ws.grad_a.resize(rows * self.out.d_in(), 0.0);
            self.out.input_grad_into(grad.data(), rows, &mut ws.grad_a);
        }
        for i in (0..self.layers.len()).rev() {
            let input: &[f32] = if i == 0 { x.data() } else { &ws.outputs[i - 1] };
            let layer = &mut self.layers[i];
            let pre = layer.activation.backward_needs_input().then_some(ws.pre[i].as_slice());
            layer.activation.backward(pre, &ws.outputs[i], &mut ws.grad_a);
            layer.linear.backward_params_slices(input, &ws.grad_a, rows);
            if i > 0 {
                ws.grad_b.resize(rows * layer.linear.d_in(), 0.0);
                layer.linear.input_grad_into(&ws.grad_a, rows, &mut ws.grad_b);
                std::mem::swap(&mut ws.grad_a, &mut ws.grad_b);
            }
        }
        self.workspace = ws;
        Ok(value)
    }

    /// Forward-mode derivative along a parameter direction: returns `(y, dy)` where `dy` is the
    /// derivative of the eval-mode output w.r.t. the parameters, applied to `direction` (a flat
    /// vector in [`crate::Module::visit_params`] order). With [`Mlp::backward`] this gives exact
    /// Jacobian-transpose-Jacobian products without a tape (TRPO's Fisher-vector products).
    /// MLPs with BatchNorm are rejected: no caller needs them.
    pub fn param_jvp(&self, x: &Tensor, direction: &[f32]) -> Result<(Tensor, Tensor)> {
        self.check_jvp(x.rows(), x.cols(), direction)?;
        let rows = x.rows();
        let mut inputs: Vec<Vec<f32>> = vec![x.data().to_vec()];
        let mut outputs: Vec<Vec<f32>> = Vec::new();
        let mut pre: Vec<Option<Vec<f32>>> = Vec::new();
        for layer in &self.layers {
            let h = inputs.last().map_or(&[][..], |v| v.as_slice());
            let mut y = vec![0.0f32; rows * layer.d_out()];
            layer.linear.forward_into(h, rows, &mut y);
            pre.push(layer.activation.backward_needs_input().then(|| y.clone()));
            layer.activation.forward(&mut y);
            outputs.push(y.clone());
            inputs.push(y);
        }
        let last = inputs.last().map_or(&[][..], |v| v.as_slice());
        let mut y = Tensor::zeros(&[rows, self.out.d_out()]);
        self.out.forward_into(last, rows, y.data_mut());
        let ins: Vec<&[f32]> = inputs.iter().map(|v| v.as_slice()).collect();
        let outs: Vec<&[f32]> = outputs.iter().map(|v| v.as_slice()).collect();
        let pre: Vec<Option<&[f32]>> = pre.iter().map(|p| p.as_deref()).collect();
        Ok((y, self.jvp_through(&ins, &pre, &outs, rows, direction)?))
    }

    /// [`Mlp::param_jvp`]'s derivative from a training-mode forward pass's cache (same
    /// parameters, no BatchNorm), without recomputing the activations.
    pub fn param_jvp_cached(&self, cache: &MlpCache, direction: &[f32]) -> Result<Tensor> {
        let rows = cache.last_hidden.rows();
        let d_in = cache.layers.first().map_or(cache.last_hidden.cols(), |c| c.x.cols());
        self.check_jvp(rows, d_in, direction)?;
        let mut ins: Vec<&[f32]> = cache.layers.iter().map(|c| c.x.data()).collect();
        ins.push(cache.last_hidden.data());
        let outs: Vec<&[f32]> = cache.layers.iter().map(|c| c.y.data()).collect();
        let pre: Vec<Option<&[f32]>> =
            cache.layers.iter().map(|c| c.z.as_ref().map(Tensor::data)).collect();
        self.jvp_through(&ins, &pre, &outs, rows, direction)
    }

    fn check_jvp(&self, rows: usize, cols: usize, direction: &[f32]) -> Result<()> {
        if self.layers.iter().any(|l| l.bn.is_some()) {
            return Err(Error::InvalidConfig {
                field: "mlp.batch_norm".into(),
                reason: "param_jvp supports MLPs without BatchNorm".into(),
            });
        }
        crate::error::check_shape("Mlp::param_jvp", &[rows, self.d_in()], &[rows, cols])?;
        let n_params: usize = self
            .layers
            .iter()
            .map(|l| &l.linear)
            .chain([&self.out])
            .map(|l| l.weight.value.numel() + l.bias.as_ref().map_or(0, |b| b.value.numel()))
            .sum();
        crate::error::check_shape("Mlp::param_jvp direction", &[n_params], &[direction.len()])
    }

    /// Tangent propagation `dh' = act'(.) (dh W^T + h dW^T + db)` given every layer's input
    /// (`inputs`, one more than hidden layers: the last is the output layer's) and every hidden
    /// layer's activated output (and its pre-activation, where the activation's backward needs
    /// it).
    fn jvp_through(
        &self,
        inputs: &[&[f32]],
        pre: &[Option<&[f32]>],
        outputs: &[&[f32]],
        rows: usize,
        direction: &[f32],
    ) -> Result<Tensor> {
        let mut dh = vec![0.0f32; inputs[0].len()];
        let mut offset = 0;
        for (i, h) in inputs.iter().enumerate() {
            let (linear, activation) = match self.layers.get(i) {
                Some(layer) => (&layer.linear, layer.activation),
                None => (&self.out, Activation::Identity),
            };
            let (d_in, d_out) = (linear.d_in(), linear.d_out());
            let dw = &direction[offset..offset + d_in * d_out];
            offset += d_in * d_out;
            let mut dy = vec![0.0f32; rows * d_out];
            let w = linear.weight.value.data();
            crate::ops::gemm(&mut dy, &dh, w, rows, d_in, d_out, false, true, false);
            crate::ops::gemm(&mut dy, h, dw, rows, d_in, d_out, false, true, true);
            if linear.bias.is_some() {
                crate::ops::add_row_bias(&mut dy, &direction[offset..offset + d_out]);
                offset += d_out;
            }
            if let Some(y) = outputs.get(i) {
                activation.backward(pre[i], y, &mut dy);
            }
            dh = dy;
        }
        Tensor::from_vec(&[rows, self.out.d_out()], dh)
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

impl Mlp {
    /// The names `nn.Sequential` gives the same network (`Linear`, `BatchNorm1d`, activation,
    /// ..., `Linear`, numbered in order; activations hold no tensors, `Identity` has no module):
    /// ours -> PyTorch's, for [`crate::io::load_mapped`] and [`crate::io::to_bytes_mapped`].
    pub fn sequential_names(&self) -> std::collections::BTreeMap<String, String> {
        let mut names = std::collections::BTreeMap::new();
        let mut index = 0;
        let mut add = |ours: String, theirs: usize, leaf: &str| {
            names.insert(format!("{ours}.{leaf}"), format!("{theirs}.{leaf}"));
        };
        for (i, layer) in self.layers.iter().enumerate() {
            for leaf in ["weight", "bias"] {
                if leaf == "weight" || layer.linear.bias.is_some() {
                    add(format!("layers.{i}.linear"), index, leaf);
                }
            }
            index += 1;
            if layer.bn.is_some() {
                for leaf in ["weight", "bias", "running_mean", "running_var", "num_batches_tracked"]
                {
                    add(format!("layers.{i}.bn"), index, leaf);
                }
                index += 1;
            }
            if layer.activation != Activation::Identity {
                index += 1;
            }
        }
        add("out".into(), index, "weight");
        if self.out.bias.is_some() {
            add("out".into(), index, "bias");
        }
        names
    }
}

crate::module!(Mlp {
    children "layers" => layers,
    child "out" => out,
});
