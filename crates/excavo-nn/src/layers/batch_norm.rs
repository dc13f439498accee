//! Batch normalisation over features (PyTorch `nn.BatchNorm1d` on `[batch, features]`).
//!
//! Training mode normalises with the batch mean and biased variance and updates the running
//! averages with momentum 0.1 using the *unbiased* variance, as PyTorch does; eval mode uses the
//! running averages. `eps` defaults to 1e-5.

use serde::{Deserialize, Serialize};

use crate::module::Param;
use crate::{Result, Tensor, error::check_shape};

/// Settings of a [`BatchNorm1d`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BatchNormConfig {
    /// Number of features.
    pub features: usize,
    /// Weight of the newest batch in the running averages (PyTorch: 0.1).
    pub momentum: f32,
    /// Added to the variance (PyTorch: 1e-5).
    pub eps: f32,
}

impl BatchNormConfig {
    /// PyTorch's defaults for `features`.
    pub fn new(features: usize) -> Self {
        Self { features, momentum: 0.1, eps: 1e-5 }
    }

    /// weight = 1, bias = 0, running mean 0, running variance 1, as PyTorch.
    pub fn init(&self) -> BatchNorm1d {
        let f = self.features;
        BatchNorm1d {
            weight: Param::new(Tensor::full(&[f], 1.0)),
            bias: Param::new(Tensor::zeros(&[f])),
            running_mean: Tensor::zeros(&[f]),
            running_var: Tensor::full(&[f], 1.0),
            num_batches_tracked: 0,
            momentum: self.momentum,
            eps: self.eps,
        }
    }
}

/// Batch normalisation with affine parameters and running statistics.
#[derive(Clone, Debug, PartialEq)]
pub struct BatchNorm1d {
    /// Scale `gamma`, `[features]`.
    pub weight: Param,
    /// Shift `beta`, `[features]`.
    pub bias: Param,
    /// Running mean, `[features]`.
    pub running_mean: Tensor,
    /// Running (unbiased) variance, `[features]`.
    pub running_var: Tensor,
    /// Training batches seen.
    pub num_batches_tracked: i64,
    momentum: f32,
    eps: f32,
}

/// What the training-mode backward pass needs.
#[derive(Clone, Debug)]
pub struct BatchNormCache {
    x_hat: Tensor,
    inv_std: Vec<f32>,
}

impl BatchNorm1d {
    /// Number of features.
    pub fn features(&self) -> usize {
        self.weight.value.numel()
    }

    /// Eval mode: normalise with the running statistics.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        check_shape("BatchNorm1d::forward", &[x.rows(), self.features()], &[x.rows(), x.cols()])?;
        let (scale, shift) = self.eval_affine();
        let mut y = x.clone();
        for row in y.data_mut().chunks_exact_mut(scale.len()) {
            for ((v, s), t) in row.iter_mut().zip(&scale).zip(&shift) {
                *v = *v * s + t;
            }
        }
        Ok(y)
    }

    /// The eval-mode layer as `y = x * scale + shift` per feature (for folding into a Linear).
    pub fn eval_affine(&self) -> (Vec<f32>, Vec<f32>) {
        let g = self.weight.value.data();
        let b = self.bias.value.data();
        let m = self.running_mean.data();
        let v = self.running_var.data();
        let scale: Vec<f32> = (0..g.len()).map(|i| g[i] / (v[i] + self.eps).sqrt()).collect();
        let shift = (0..g.len()).map(|i| b[i] - m[i] * scale[i]).collect();
        (scale, shift)
    }

    /// Training mode: normalise with batch statistics and update the running averages.
    pub fn forward_train(&mut self, x: &Tensor) -> Result<(Tensor, BatchNormCache)> {
        let f = self.features();
        check_shape("BatchNorm1d::forward_train", &[x.rows(), f], &[x.rows(), x.cols()])?;
        let n = x.rows();
        let mut mean = vec![0.0f64; f];
        for row in x.data().chunks_exact(f) {
            for (m, v) in mean.iter_mut().zip(row) {
                *m += f64::from(*v);
            }
        }
        mean.iter_mut().for_each(|m| *m /= n as f64);
        let mut var = vec![0.0f64; f];
        for row in x.data().chunks_exact(f) {
            for ((s, v), m) in var.iter_mut().zip(row).zip(&mean) {
                let d = f64::from(*v) - m;
                *s += d * d;
            }
        }
        let biased: Vec<f64> = var.iter().map(|s| s / n as f64).collect();
        let inv_std: Vec<f32> =
            biased.iter().map(|v| (1.0 / (v + f64::from(self.eps)).sqrt()) as f32).collect();
        let mut x_hat = x.clone();
        for row in x_hat.data_mut().chunks_exact_mut(f) {
            for i in 0..f {
                row[i] = ((f64::from(row[i]) - mean[i]) as f32) * inv_std[i];
            }
        }
        let mut y = x_hat.clone();
        let (g, b) = (self.weight.value.data(), self.bias.value.data());
        for row in y.data_mut().chunks_exact_mut(f) {
            for i in 0..f {
                row[i] = row[i] * g[i] + b[i];
            }
        }
        let mom = self.momentum;
        let unbias = if n > 1 { n as f64 / (n - 1) as f64 } else { 1.0 };
        for i in 0..f {
            let rm = &mut self.running_mean.data_mut()[i];
            *rm = (1.0 - mom) * *rm + mom * mean[i] as f32;
            let rv = &mut self.running_var.data_mut()[i];
            *rv = (1.0 - mom) * *rv + mom * (biased[i] * unbias) as f32;
        }
        self.num_batches_tracked += 1;
        Ok((y, BatchNormCache { x_hat, inv_std }))
    }

    /// Eval-mode backward (the running statistics frozen, as when fine-tuning through a frozen
    /// encoder): for `y = gamma (x - mean) / sqrt(var + eps) + beta` with the running `mean` and
    /// `var`, accumulates the gamma and beta gradients and returns `dy * gamma / sqrt(var + eps)`.
    /// `x` is the input of the [`BatchNorm1d::forward`] being differentiated.
    pub fn backward_eval(&mut self, x: &Tensor, dy: &Tensor) -> Tensor {
        let f = self.features();
        let (scale, _) = self.eval_affine();
        let (m, v) = (self.running_mean.data(), self.running_var.data());
        let inv_std: Vec<f32> = v.iter().map(|v| 1.0 / (v + self.eps).sqrt()).collect();
        let mut d_gamma = vec![0.0f32; f];
        let mut d_beta = vec![0.0f32; f];
        let mut dx = dy.clone();
        for ((dr, xr), dxr) in dy
            .data()
            .chunks_exact(f)
            .zip(x.data().chunks_exact(f))
            .zip(dx.data_mut().chunks_exact_mut(f))
        {
            for i in 0..f {
                d_gamma[i] += dr[i] * (xr[i] - m[i]) * inv_std[i];
                d_beta[i] += dr[i];
                dxr[i] = dr[i] * scale[i];
            }
        }
        for i in 0..f {
            self.weight.grad.data_mut()[i] += d_gamma[i];
            self.bias.grad.data_mut()[i] += d_beta[i];
        }
        dx
    }

    /// Training-mode backward: accumulates gamma/beta gradients, returns the input gradient.
    pub fn backward(&mut self, cache: &BatchNormCache, dy: &Tensor) -> Tensor {
        let f = self.features();
        let n = dy.rows() as f32;
        let mut sum_dy = vec![0.0f32; f];
        let mut sum_dy_xhat = vec![0.0f32; f];
        for (dr, xr) in dy.data().chunks_exact(f).zip(cache.x_hat.data().chunks_exact(f)) {
            for i in 0..f {
                sum_dy[i] += dr[i];
                sum_dy_xhat[i] += dr[i] * xr[i];
            }
        }
        for i in 0..f {
            self.weight.grad.data_mut()[i] += sum_dy_xhat[i];
            self.bias.grad.data_mut()[i] += sum_dy[i];
        }
        let g = self.weight.value.data();
        let mut dx = dy.clone();
        for (dr, xr) in dx.data_mut().chunks_exact_mut(f).zip(cache.x_hat.data().chunks_exact(f)) {
            for i in 0..f {
                dr[i] =
                    g[i] * cache.inv_std[i] / n * (n * dr[i] - sum_dy[i] - xr[i] * sum_dy_xhat[i]);
            }
        }
        dx
    }
}

crate::module!(BatchNorm1d {
    param "weight" => weight,
    param "bias" => bias,
    f32_buffer "running_mean" => running_mean,
    f32_buffer "running_var" => running_var,
    i64_buffer "num_batches_tracked" => num_batches_tracked,
});
