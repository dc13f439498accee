//! Additive (Bahdanau) attention: `score_i = v^T tanh(W1 h_i + W2 s)`, `alpha = softmax(score)`,
//! `context = sum_i alpha_i h_i`, over encoder states `h_1..h_L` and a query `s`.

use serde::{Deserialize, Serialize};

use super::linear::{Linear, LinearConfig};
use crate::ops::gemm;
use crate::{ChaCha8Rng, Result, Tensor, error::check_shape};

/// Sizes of an [`AdditiveAttention`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdditiveAttentionConfig {
    /// Encoder state size.
    pub enc_dim: usize,
    /// Query (decoder state) size.
    pub query_dim: usize,
    /// Attention (score MLP) size.
    pub attn_dim: usize,
}

impl AdditiveAttentionConfig {
    /// Initialises (PyTorch Linear defaults; `W1` and `v` without bias, `W2` with).
    pub fn init(&self, rng: &mut ChaCha8Rng) -> AdditiveAttention {
        AdditiveAttention {
            w_enc: LinearConfig { d_in: self.enc_dim, d_out: self.attn_dim, bias: false }.init(rng),
            w_query: LinearConfig::new(self.query_dim, self.attn_dim).init(rng),
            v: LinearConfig { d_in: self.attn_dim, d_out: 1, bias: false }.init(rng),
        }
    }
}

/// Additive attention; PyTorch names `w_enc.weight`, `w_query.weight`, `w_query.bias`,
/// `v.weight`.
#[derive(Clone, Debug, PartialEq)]
pub struct AdditiveAttention {
    /// `W1`: encoder states to attention space.
    pub w_enc: Linear,
    /// `W2` (+ bias): query to attention space.
    pub w_query: Linear,
    /// `v`: attention space to a score.
    pub v: Linear,
}

/// What [`AdditiveAttention::backward`] needs.
#[derive(Clone, Debug)]
pub struct AttentionCache {
    enc: Tensor,
    query: Tensor,
    /// `tanh(W1 h_i + W2 s)`, `[B * L, A]`.
    e: Vec<f32>,
    /// `[B, L]`.
    alpha: Vec<f32>,
    len: usize,
}

impl AdditiveAttention {
    /// Encoder keys `W1 h_i` for `enc: [B, L, E]` (reusable for every query on the same states).
    pub fn keys(&self, enc: &Tensor) -> Tensor {
        let (rows, e) = (enc.numel() / self.w_enc.d_in().max(1), self.w_enc.d_in());
        let flat = Tensor::from_vec(&[rows, e], enc.data().to_vec()).unwrap_or_default();
        self.w_enc.forward_unchecked(&flat)
    }

    /// `enc: [B, L, E]`, `query: [B, Q]` -> `(context [B, E], alpha [B, L])`.
    pub fn forward(&self, enc: &Tensor, query: &Tensor) -> Result<(Tensor, Tensor)> {
        let (ctx, cache) = self.forward_train(enc, query)?;
        let b = query.rows();
        Ok((ctx, Tensor::from_vec(&[b, cache.len], cache.alpha)?))
    }

    /// As [`forward`](Self::forward), keeping what backward needs.
    pub fn forward_train(&self, enc: &Tensor, query: &Tensor) -> Result<(Tensor, AttentionCache)> {
        let e_dim = self.w_enc.d_in();
        let b = query.rows();
        if enc.shape().len() != 3 {
            return Err(crate::Error::Shape {
                context: "attention enc [B, L, E]".into(),
                expected: vec![b, 0, e_dim],
                got: enc.shape().to_vec(),
            });
        }
        let len = enc.shape()[1];
        check_shape("attention enc", &[b, len, e_dim], enc.shape())?;
        check_shape("attention query", &[b, self.w_query.d_in()], &[query.rows(), query.cols()])?;
        let a = self.w_enc.d_out();
        let keys = self.keys(enc);
        let q = self.w_query.forward_unchecked(query);
        let mut e = keys.into_vec();
        for bi in 0..b {
            let qrow = q.row(bi);
            for i in 0..len {
                let row = &mut e[(bi * len + i) * a..(bi * len + i + 1) * a];
                row.iter_mut().zip(qrow).for_each(|(x, qv)| *x = crate::fastmath::tanh(*x + qv));
            }
        }
        let v = self.v.weight.value.data();
        let mut alpha = vec![0.0f32; b * len];
        let mut ctx = Tensor::zeros(&[b, e_dim]);
        for bi in 0..b {
            let scores: Vec<f32> = (0..len)
                .map(|i| {
                    e[(bi * len + i) * a..(bi * len + i + 1) * a]
                        .iter()
                        .zip(v)
                        .map(|(x, w)| x * w)
                        .sum()
                })
                .collect();
            softmax_into(&scores, &mut alpha[bi * len..(bi + 1) * len]);
            let c = &mut ctx.data_mut()[bi * e_dim..(bi + 1) * e_dim];
            for i in 0..len {
                let w = alpha[bi * len + i];
                let h = &enc.data()[(bi * len + i) * e_dim..(bi * len + i + 1) * e_dim];
                c.iter_mut().zip(h).for_each(|(c, h)| *c += w * h);
            }
        }
        Ok((ctx, AttentionCache { enc: enc.clone(), query: query.clone(), e, alpha, len }))
    }

    /// Accumulates gradients from `dctx: [B, E]`; returns `(d_enc [B, L, E], d_query [B, Q])`.
    pub fn backward(&mut self, cache: &AttentionCache, dctx: &Tensor) -> (Tensor, Tensor) {
        let (e_dim, a, len) = (self.w_enc.d_in(), self.w_enc.d_out(), cache.len);
        let b = dctx.rows();
        let mut d_enc = Tensor::zeros(cache.enc.shape());
        let mut du = vec![0.0f32; b * len * a];
        let v = self.v.weight.value.data().to_vec();
        for bi in 0..b {
            let dc = dctx.row(bi);
            let al = &cache.alpha[bi * len..(bi + 1) * len];
            let mut dalpha = vec![0.0f32; len];
            for i in 0..len {
                let off = (bi * len + i) * e_dim;
                let h = &cache.enc.data()[off..off + e_dim];
                dalpha[i] = h.iter().zip(dc).map(|(h, d)| h * d).sum();
                d_enc.data_mut()[off..off + e_dim]
                    .iter_mut()
                    .zip(dc)
                    .for_each(|(g, d)| *g += al[i] * d);
            }
            let dot: f32 = al.iter().zip(&dalpha).map(|(p, d)| p * d).sum();
            for i in 0..len {
                let dscore = al[i] * (dalpha[i] - dot);
                let row = (bi * len + i) * a;
                let e = &cache.e[row..row + a];
                let vg = self.v.weight.grad.data_mut();
                for k in 0..a {
                    vg[k] += dscore * e[k];
                    du[row + k] = dscore * v[k] * (1.0 - e[k] * e[k]);
                }
            }
        }
        // Keys: u = W1 h + W2 s; gradients of both projections.
        let rows = b * len;
        gemm(
            self.w_enc.weight.grad.data_mut(),
            &du,
            cache.enc.data(),
            a,
            rows,
            e_dim,
            true,
            false,
            true,
        );
        gemm(
            d_enc.data_mut(),
            &du,
            self.w_enc.weight.value.data(),
            rows,
            a,
            e_dim,
            false,
            false,
            true,
        );
        let mut du_q = Tensor::zeros(&[b, a]);
        for bi in 0..b {
            for i in 0..len {
                let row = (bi * len + i) * a;
                du_q.data_mut()[bi * a..(bi + 1) * a]
                    .iter_mut()
                    .zip(&du[row..row + a])
                    .for_each(|(s, d)| *s += d);
            }
        }
        let d_query = self.w_query.backward(&cache.query, &du_q);
        (d_enc, d_query)
    }
}

/// Numerically stable softmax of `x` into `out`.
pub(crate) fn softmax_into(x: &[f32], out: &mut [f32]) {
    let max = x.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0;
    for (o, v) in out.iter_mut().zip(x) {
        *o = (v - max).exp();
        sum += *o;
    }
    out.iter_mut().for_each(|o| *o /= sum);
}

crate::module!(AdditiveAttention {
    child "w_enc" => w_enc,
    child "w_query" => w_query,
    child "v" => v,
});
