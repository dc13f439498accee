//! Fully connected layer `y = x W^T + b` (PyTorch `nn.Linear`).

use serde::{Deserialize, Serialize};

use crate::module::Param;
use crate::ops::{add_col_sums, add_row_bias, gemm};
use crate::{ChaCha8Rng, Result, Tensor, init};

/// Sizes of a [`Linear`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinearConfig {
    /// Input features.
    pub d_in: usize,
    /// Output features.
    pub d_out: usize,
    /// Whether the layer has a bias.
    pub bias: bool,
}

impl LinearConfig {
    /// A layer with bias.
    pub fn new(d_in: usize, d_out: usize) -> Self {
        Self { d_in, d_out, bias: true }
    }

    /// Initialises as PyTorch does (U(-1/sqrt(d_in), 1/sqrt(d_in)) for weight and bias).
    pub fn init(&self, rng: &mut ChaCha8Rng) -> Linear {
        let bound = init::fan_in_bound(self.d_in);
        let weight = Param::new(init::uniform(&[self.d_out, self.d_in], bound, rng));
        let bias = self.bias.then(|| Param::new(init::uniform(&[self.d_out], bound, rng)));
        Linear { weight, bias }
    }
}

/// `y = x W^T + b` with `weight` of shape `[d_out, d_in]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Linear {
    /// `[d_out, d_in]`.
    pub weight: Param,
    /// `[d_out]`.
    pub bias: Option<Param>,
}

impl Linear {
    /// Input features.
    pub fn d_in(&self) -> usize {
        self.weight.value.shape()[1]
    }

    /// Output features.
    pub fn d_out(&self) -> usize {
        self.weight.value.shape()[0]
    }

    /// `x: [batch, d_in]` -> `[batch, d_out]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        crate::error::check_shape(
            "Linear::forward",
            &[x.rows(), self.d_in()],
            &[x.rows(), x.cols()],
        )?;
        Ok(self.forward_unchecked(x))
    }

    pub(crate) fn forward_unchecked(&self, x: &Tensor) -> Tensor {
        let mut y = Tensor::zeros(&[x.rows(), self.d_out()]);
        self.forward_into(x.data(), x.rows(), y.data_mut());
        y
    }

    /// `out = x W^T + b` on raw row-major slices (`x: [rows, d_in]`, `out: [rows, d_out]`).
    pub(crate) fn forward_into(&self, x: &[f32], rows: usize, out: &mut [f32]) {
        gemm(out, x, self.weight.value.data(), rows, self.d_in(), self.d_out(), false, true, false);
        if let Some(bias) = &self.bias {
            add_row_bias(out, bias.value.data());
        }
    }

    /// Accumulates the parameter gradients from raw slices.
    pub(crate) fn backward_params_slices(&mut self, x: &[f32], dy: &[f32], rows: usize) {
        let (i, o) = (self.d_in(), self.d_out());
        gemm(self.weight.grad.data_mut(), dy, x, o, rows, i, true, false, true);
        if let Some(bias) = &mut self.bias {
            add_col_sums(bias.grad.data_mut(), dy);
        }
    }

    /// `dx = dy W` into `dx: [rows, d_in]`.
    pub(crate) fn input_grad_into(&self, dy: &[f32], rows: usize, dx: &mut [f32]) {
        gemm(
            dx,
            dy,
            self.weight.value.data(),
            rows,
            self.d_out(),
            self.d_in(),
            false,
            false,
            false,
        );
    }

    /// Accumulates the parameter gradients for input `x` and output gradient `dy`, and returns
    /// the gradient w.r.t. `x`.
    pub fn backward(&mut self, x: &Tensor, dy: &Tensor) -> Tensor {
        self.backward_params(x, dy);
        let mut dx = Tensor::zeros(&[x.rows(), self.d_in()]);
        self.input_grad_into(dy.data(), x.rows(), dx.data_mut());
        dx
    }

    /// Accumulates only the parameter gradients (for a first layer whose input needs none).
    pub fn backward_params(&mut self, x: &Tensor, dy: &Tensor) {
        self.backward_params_slices(x.data(), dy.data(), x.rows());
    }
}

crate::module!(Linear {
    param "weight" => weight,
    opt_param "bias" => bias,
});
