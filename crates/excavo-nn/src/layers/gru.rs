//! GRU cell with PyTorch's equations and gate order (`nn.GRUCell`):
//!
//! ```text
//! r = sigmoid(W_ir x + b_ir + W_hr h + b_hr)
//! z = sigmoid(W_iz x + b_iz + W_hz h + b_hz)
//! n = tanh(W_in x + b_in + r * (W_hn h + b_hn))
//! h' = (1 - z) * n + z * h
//! ```
//!
//! with `weight_ih = [W_ir; W_iz; W_in]` (`[3H, I]`) and `weight_hh = [W_hr; W_hz; W_hn]`
//! (`[3H, H]`). A multi-step GRU is this cell applied over time (see the models).

use serde::{Deserialize, Serialize};

use crate::fastmath;
use crate::module::Param;
use crate::ops::{add_col_sums, add_row_bias, gemm};
use crate::{ChaCha8Rng, Result, Tensor, error::check_shape, init};

/// Sizes of a [`GruCell`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GruCellConfig {
    /// Input features.
    pub input: usize,
    /// Hidden features.
    pub hidden: usize,
}

impl GruCellConfig {
    /// Initialises as PyTorch: every tensor from U(-1/sqrt(hidden), 1/sqrt(hidden)).
    pub fn init(&self, rng: &mut ChaCha8Rng) -> GruCell {
        let (i, h) = (self.input, self.hidden);
        let k = init::fan_in_bound(h);
        GruCell {
            weight_ih: Param::new(init::uniform(&[3 * h, i], k, rng)),
            weight_hh: Param::new(init::uniform(&[3 * h, h], k, rng)),
            bias_ih: Param::new(init::uniform(&[3 * h], k, rng)),
            bias_hh: Param::new(init::uniform(&[3 * h], k, rng)),
        }
    }
}

/// A GRU cell; PyTorch names `weight_ih`, `weight_hh`, `bias_ih`, `bias_hh`.
#[derive(Clone, Debug, PartialEq)]
pub struct GruCell {
    /// `[3H, I]`, gates r, z, n.
    pub weight_ih: Param,
    /// `[3H, H]`.
    pub weight_hh: Param,
    /// `[3H]`.
    pub bias_ih: Param,
    /// `[3H]`.
    pub bias_hh: Param,
}

/// What one step's backward pass needs.
#[derive(Clone, Debug)]
pub struct GruStepCache {
    x: Tensor,
    h: Tensor,
    r: Vec<f32>,
    z: Vec<f32>,
    n: Vec<f32>,
    /// `W_hn h + b_hn`.
    hn: Vec<f32>,
}

impl GruCell {
    /// Hidden size.
    pub fn hidden(&self) -> usize {
        self.weight_hh.value.shape()[1]
    }

    /// Input size.
    pub fn input(&self) -> usize {
        self.weight_ih.value.shape()[1]
    }

    /// `gi = x W_ih^T + b_ih`, `[B, 3H]`.
    pub(crate) fn input_gates(&self, x: &Tensor) -> Vec<f32> {
        let (b, i, h3) = (x.rows(), self.input(), 3 * self.hidden());
        let mut gi = vec![0.0; b * h3];
        gemm(&mut gi, x.data(), self.weight_ih.value.data(), b, i, h3, false, true, false);
        add_row_bias(&mut gi, self.bias_ih.value.data());
        gi
    }

    /// `gh = h W_hh^T + b_hh`, `[B, 3H]`.
    pub(crate) fn hidden_gates(&self, h: &Tensor) -> Vec<f32> {
        let (b, hd) = (h.rows(), self.hidden());
        let mut gh = vec![0.0; b * 3 * hd];
        gemm(&mut gh, h.data(), self.weight_hh.value.data(), b, hd, 3 * hd, false, true, false);
        add_row_bias(&mut gh, self.bias_hh.value.data());
        gh
    }

    /// One step: `x: [B, I]`, `h: [B, H]` -> `h': [B, H]`.
    pub fn forward(&self, x: &Tensor, h: &Tensor) -> Result<Tensor> {
        Ok(self.forward_train(x, h)?.0)
    }

    /// One step, keeping what backward needs.
    pub fn forward_train(&self, x: &Tensor, h: &Tensor) -> Result<(Tensor, GruStepCache)> {
        let hd = self.hidden();
        check_shape("GruCell x", &[x.rows(), self.input()], &[x.rows(), x.cols()])?;
        check_shape("GruCell h", &[x.rows(), hd], &[h.rows(), h.cols()])?;
        let b = x.rows();
        let gi = self.input_gates(x);
        let gh = self.hidden_gates(h);
        let mut out = Tensor::zeros(&[b, hd]);
        let (mut r, mut z, mut n, mut hn) =
            (vec![0.0; b * hd], vec![0.0; b * hd], vec![0.0; b * hd], vec![0.0; b * hd]);
        for row in 0..b {
            let (gi, gh) =
                (&gi[row * 3 * hd..(row + 1) * 3 * hd], &gh[row * 3 * hd..(row + 1) * 3 * hd]);
            let hrow = h.row(row);
            for j in 0..hd {
                let k = row * hd + j;
                r[k] = fastmath::sigmoid(gi[j] + gh[j]);
                z[k] = fastmath::sigmoid(gi[hd + j] + gh[hd + j]);
                hn[k] = gh[2 * hd + j];
                n[k] = fastmath::tanh(gi[2 * hd + j] + r[k] * hn[k]);
                out.data_mut()[k] = (1.0 - z[k]) * n[k] + z[k] * hrow[j];
            }
        }
        Ok((out, GruStepCache { x: x.clone(), h: h.clone(), r, z, n, hn }))
    }

    /// Accumulates gradients for one step; returns `(dx, dh)` from `dh'`.
    pub fn backward(&mut self, cache: &GruStepCache, dh_next: &Tensor) -> (Tensor, Tensor) {
        let hd = self.hidden();
        let b = cache.x.rows();
        let mut dgi = vec![0.0; b * 3 * hd];
        let mut dgh = vec![0.0; b * 3 * hd];
        let mut dh = Tensor::zeros(&[b, hd]);
        for row in 0..b {
            let hrow = cache.h.row(row);
            for j in 0..hd {
                let k = row * hd + j;
                let d = dh_next.data()[k];
                let (r, z, n, hn) = (cache.r[k], cache.z[k], cache.n[k], cache.hn[k]);
                let dn_pre = d * (1.0 - z) * (1.0 - n * n);
                let dz_pre = d * (hrow[j] - n) * z * (1.0 - z);
                let dr_pre = dn_pre * hn * r * (1.0 - r);
                dh.data_mut()[k] = d * z;
                let g = row * 3 * hd;
                dgi[g + j] = dr_pre;
                dgi[g + hd + j] = dz_pre;
                dgi[g + 2 * hd + j] = dn_pre;
                dgh[g + j] = dr_pre;
                dgh[g + hd + j] = dz_pre;
                dgh[g + 2 * hd + j] = dn_pre * r;
            }
        }
        let i = self.input();
        gemm(self.weight_ih.grad.data_mut(), &dgi, cache.x.data(), 3 * hd, b, i, true, false, true);
        add_col_sums(self.bias_ih.grad.data_mut(), &dgi);
        gemm(
            self.weight_hh.grad.data_mut(),
            &dgh,
            cache.h.data(),
            3 * hd,
            b,
            hd,
            true,
            false,
            true,
        );
        add_col_sums(self.bias_hh.grad.data_mut(), &dgh);
        let mut dx = Tensor::zeros(&[b, i]);
        gemm(dx.data_mut(), &dgi, self.weight_ih.value.data(), b, 3 * hd, i, false, false, false);
        gemm(dh.data_mut(), &dgh, self.weight_hh.value.data(), b, 3 * hd, hd, false, false, true);
        (dx, dh)
    }
}

crate::module!(GruCell {
    param "weight_ih" => weight_ih,
    param "weight_hh" => weight_hh,
    param "bias_ih" => bias_ih,
    param "bias_hh" => bias_hh,
});
