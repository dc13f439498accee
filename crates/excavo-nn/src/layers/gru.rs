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
//! (`[3H, H]`). [`Gru`] is `nn.GRU` (one layer, `batch_first=True`): the cell applied over time,
//! under `nn.GRU`'s names (`weight_ih_l0`, ...), so a PyTorch state dict loads as saved.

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

/// Sizes of a [`Gru`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GruConfig {
    /// Input features.
    pub input: usize,
    /// Hidden features.
    pub hidden: usize,
}

impl GruConfig {
    /// Initialises as PyTorch's `nn.GRU`: every tensor from U(-1/sqrt(hidden), 1/sqrt(hidden)).
    pub fn init(&self, rng: &mut ChaCha8Rng) -> Gru {
        Gru { cell: GruCellConfig { input: self.input, hidden: self.hidden }.init(rng) }
    }
}

/// `nn.GRU(input, hidden, batch_first=True)`: one layer over a sequence `[B, T, I]`, names
/// `weight_ih_l0`, `weight_hh_l0`, `bias_ih_l0`, `bias_hh_l0`.
#[derive(Clone, Debug, PartialEq)]
pub struct Gru {
    /// The cell applied at every step.
    pub cell: GruCell,
}

/// What [`Gru::backward`] needs: every step's cache.
#[derive(Clone, Debug)]
pub struct GruCache {
    steps: Vec<GruStepCache>,
    batch: usize,
}

impl Gru {
    /// The sequence's step `t` of `x: [B, T, F]` as `[B, F]`.
    fn step_of(x: &Tensor, t: usize) -> Result<Tensor> {
        let (b, steps, f) = (x.shape()[0], x.shape()[1], x.shape()[2]);
        let mut out = Vec::with_capacity(b * f);
        for row in 0..b {
            let start = (row * steps + t) * f;
            out.extend_from_slice(&x.data()[start..start + f]);
        }
        Tensor::from_vec(&[b, f], out)
    }

    fn check(&self, x: &Tensor, h0: Option<&Tensor>) -> Result<(usize, usize)> {
        let shape = x.shape();
        if shape.len() != 3 || shape[2] != self.cell.input() {
            return Err(crate::Error::Shape {
                context: "Gru x [B, T, I]".into(),
                expected: vec![
                    shape.first().copied().unwrap_or(0),
                    shape.get(1).copied().unwrap_or(0),
                    self.cell.input(),
                ],
                got: shape.to_vec(),
            });
        }
        if let Some(h) = h0 {
            check_shape("Gru h0 [B, H]", &[shape[0], self.cell.hidden()], h.shape())?;
        }
        Ok((shape[0], shape[1]))
    }

    /// `x: [B, T, I]`, initial state `h0: [B, H]` (zeros if `None`) -> (outputs `[B, T, H]`, last
    /// state `[B, H]`), as `nn.GRU` returns them (its `h_n` without the layer dimension).
    pub fn forward(&self, x: &Tensor, h0: Option<&Tensor>) -> Result<(Tensor, Tensor)> {
        Ok(self.forward_train(x, h0)?.0)
    }

    /// The forward pass, keeping what backward needs.
    pub fn forward_train(
        &self,
        x: &Tensor,
        h0: Option<&Tensor>,
    ) -> Result<((Tensor, Tensor), GruCache)> {
        let (b, steps) = self.check(x, h0)?;
        let hd = self.cell.hidden();
        let mut h = h0.cloned().unwrap_or_else(|| Tensor::zeros(&[b, hd]));
        let mut out = vec![0.0f32; b * steps * hd];
        let mut caches = Vec::with_capacity(steps);
        for t in 0..steps {
            let (next, cache) = self.cell.forward_train(&Self::step_of(x, t)?, &h)?;
            for row in 0..b {
                let start = (row * steps + t) * hd;
                out[start..start + hd].copy_from_slice(next.row(row));
            }
            caches.push(cache);
            h = next;
        }
        Ok(((Tensor::from_vec(&[b, steps, hd], out)?, h), GruCache { steps: caches, batch: b }))
    }

    /// Accumulates the gradients from `d_out: [B, T, H]` (of the outputs) and `d_last: [B, H]` (of
    /// the last state, if it feeds a loss); returns `(dx [B, T, I], dh0 [B, H])`.
    pub fn backward(
        &mut self,
        cache: &GruCache,
        d_out: &Tensor,
        d_last: Option<&Tensor>,
    ) -> Result<(Tensor, Tensor)> {
        let (b, steps, hd, i) =
            (cache.batch, cache.steps.len(), self.cell.hidden(), self.cell.input());
        check_shape("Gru d_out [B, T, H]", &[b, steps, hd], d_out.shape())?;
        let mut dh = d_last.cloned().unwrap_or_else(|| Tensor::zeros(&[b, hd]));
        check_shape("Gru d_last [B, H]", &[b, hd], dh.shape())?;
        let mut dx = vec![0.0f32; b * steps * i];
        for t in (0..steps).rev() {
            dh.add_assign(&Self::step_of(d_out, t)?);
            let (dxt, dh_prev) = self.cell.backward(&cache.steps[t], &dh);
            for row in 0..b {
                let start = (row * steps + t) * i;
                dx[start..start + i].copy_from_slice(dxt.row(row));
            }
            dh = dh_prev;
        }
        Ok((Tensor::from_vec(&[b, steps, i], dx)?, dh))
    }
}

crate::module!(Gru {
    param "weight_ih_l0" => cell.weight_ih,
    param "weight_hh_l0" => cell.weight_hh,
    param "bias_ih_l0" => cell.bias_ih,
    param "bias_hh_l0" => cell.bias_hh,
});
