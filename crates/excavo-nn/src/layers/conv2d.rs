//! 2-D convolution (im2col + matrix product), 2x2 max pooling, and the small CNN that encodes a
//! camera image into a feature vector (zhu-rocks' visual encoder, small enough to train on 2
//! cores instead of the paper's ResNet50).
//!
//! Images are `[B, C, H, W]` row-major, as PyTorch's NCHW.

use serde::{Deserialize, Serialize};

use super::activation::Activation;
use super::dense::{Dense, DenseCache, DenseConfig};
use crate::module::{BufferMut, Module, Param, join};
use crate::ops::gemm;
use crate::{ChaCha8Rng, Error, Result, Tensor, init};

/// A convolution's sizes.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Conv2dConfig {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// Square kernel size.
    pub kernel: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding on every side.
    pub padding: usize,
}

impl Conv2dConfig {
    /// Initialises as PyTorch (U(-1/sqrt(fan_in), 1/sqrt(fan_in)), fan_in = C k^2).
    pub fn init(&self, rng: &mut ChaCha8Rng) -> Conv2d {
        let fan_in = self.in_channels * self.kernel * self.kernel;
        let bound = init::fan_in_bound(fan_in);
        Conv2d {
            weight: Param::new(init::uniform(
                &[self.out_channels, self.in_channels, self.kernel, self.kernel],
                bound,
                rng,
            )),
            bias: Param::new(init::uniform(&[self.out_channels], bound, rng)),
            config: *self,
        }
    }

    /// Output height/width for an input of `size`.
    pub fn out_size(&self, size: usize) -> usize {
        (size + 2 * self.padding).saturating_sub(self.kernel) / self.stride.max(1) + 1
    }
}

/// Sizes of a convolution on one input size: output height/width, column rows `k = C k^2`, and
/// per-image element counts of the columns, the input and the output.
struct Sizes {
    oh: usize,
    ow: usize,
    k: usize,
    per_col: usize,
    per_in: usize,
    per_out: usize,
}

/// A convolution with bias; PyTorch names `weight` (`[O, C, k, k]`) and `bias`.
#[derive(Clone, Debug, PartialEq)]
pub struct Conv2d {
    /// `[O, C, k, k]`.
    pub weight: Param,
    /// `[O]`.
    pub bias: Param,
    config: Conv2dConfig,
}

impl Conv2d {
    /// The sizes of this convolution on an `h x w` input.
    fn sizes(&self, h: usize, w: usize) -> Sizes {
        let c = self.config;
        let (oh, ow) = (c.out_size(h), c.out_size(w));
        let k = c.in_channels * c.kernel * c.kernel;
        Sizes {
            oh,
            ow,
            k,
            per_col: k * oh * ow,
            per_in: c.in_channels * h * w,
            per_out: c.out_channels * oh * ow,
        }
    }

    /// The output columns `[lo, hi)` whose input column `ox * stride + k - padding` lies in
    /// `[0, size)`.
    fn valid_range(&self, k: usize, size: usize, out: usize) -> (usize, usize) {
        let c = self.config;
        let (s, p) = (c.stride, c.padding);
        // ox * s + k >= p  and  ox * s + k < size + p
        let lo = if k >= p { 0 } else { (p - k).div_ceil(s) };
        let hi = if size + p > k { ((size + p - k).div_ceil(s)).min(out) } else { 0 };
        (lo.min(hi), hi)
    }

    /// Unfolds one image `[C, H, W]` into columns `[C k k, OH OW]`, appended to `cols` (no
    /// pre-zeroed buffer: every value is written exactly once, in order).
    fn im2col(&self, img: &[f32], h: usize, w: usize, cols: &mut Vec<f32>) {
        let c = self.config;
        let (oh, ow) = (c.out_size(h), c.out_size(w));
        let zeros = |cols: &mut Vec<f32>, n: usize| cols.extend(std::iter::repeat_n(0.0f32, n));
        for ch in 0..c.in_channels {
            let plane = &img[ch * h * w..(ch + 1) * h * w];
            for ky in 0..c.kernel {
                let (oy0, oy1) = self.valid_range(ky, h, oh);
                for kx in 0..c.kernel {
                    let (ox0, ox1) = self.valid_range(kx, w, ow);
                    zeros(cols, oy0 * ow);
                    for oy in oy0..oy1 {
                        let iy = oy * c.stride + ky - c.padding;
                        let src = &plane[iy * w..(iy + 1) * w];
                        let ix0 = ox0 * c.stride + kx - c.padding;
                        zeros(cols, ox0);
                        if c.stride == 1 {
                            cols.extend_from_slice(&src[ix0..ix0 + (ox1 - ox0)]);
                        } else {
                            let (start, n) = (cols.len(), ox1 - ox0);
                            cols.resize(start + n, 0.0);
                            let (dst, src) = (&mut cols[start..], &src[ix0..]);
                            for (i, d) in dst.iter_mut().enumerate() {
                                *d = src[i * c.stride];
                            }
                        }
                        zeros(cols, ow - ox1);
                    }
                    zeros(cols, (oh - oy1) * ow);
                }
            }
        }
    }

    /// Folds columns back into an image gradient (accumulating): the adjoint of `im2col`.
    fn col2im(&self, cols: &[f32], h: usize, w: usize, img: &mut [f32]) {
        let c = self.config;
        let (oh, ow) = (c.out_size(h), c.out_size(w));
        let mut r = 0;
        for ch in 0..c.in_channels {
            let plane = &mut img[ch * h * w..(ch + 1) * h * w];
            for ky in 0..c.kernel {
                let (oy0, oy1) = self.valid_range(ky, h, oh);
                for kx in 0..c.kernel {
                    let (ox0, ox1) = self.valid_range(kx, w, ow);
                    let row = &cols[r * oh * ow..(r + 1) * oh * ow];
                    for oy in oy0..oy1 {
                        let src = &row[oy * ow + ox0..oy * ow + ox1];
                        let iy = oy * c.stride + ky - c.padding;
                        let ix0 = ox0 * c.stride + kx - c.padding;
                        let dst = &mut plane[iy * w..(iy + 1) * w];
                        if c.stride == 1 {
                            dst[ix0..ix0 + src.len()]
                                .iter_mut()
                                .zip(src)
                                .for_each(|(d, s)| *d += s);
                        } else {
                            for (d, s) in dst[ix0..].iter_mut().step_by(c.stride).zip(src) {
                                *d += s;
                            }
                        }
                    }
                    r += 1;
                }
            }
        }
    }

    fn check(&self, x: &Tensor) -> Result<(usize, usize, usize)> {
        let s = x.shape();
        if s.len() != 4 || s[1] != self.config.in_channels {
            return Err(Error::Shape {
                context: "Conv2d input [B, C, H, W]".into(),
                expected: vec![x.rows(), self.config.in_channels, 0, 0],
                got: s.to_vec(),
            });
        }
        Ok((s[0], s[2], s[3]))
    }

    /// `[B, C, H, W]` -> `[B, O, OH, OW]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(self.forward_cols(x, None)?.0)
    }

    /// Forward; with `keep`, every image's columns are unfolded into buffers taken from that
    /// pool and returned (in image order) for a backward pass without redoing the unfolding.
    fn forward_cols(
        &self,
        x: &Tensor,
        keep: Option<&mut Vec<Vec<f32>>>,
    ) -> Result<(Tensor, Vec<Vec<f32>>)> {
        let (b, h, w) = self.check(x)?;
        let c = self.config;
        let Sizes { oh, ow, k, per_col, per_in, per_out } = self.sizes(h, w);
        let mut out = Tensor::zeros(&[b, c.out_channels, oh, ow]);
        // Kept columns reuse the pool's buffers (a training step unfolds the same shapes every
        // time: fresh buffers would be mapped and page-faulted on every step). Without keeping,
        // one buffer per group of images.
        let keeping = keep.is_some();
        let mut kept: Vec<Vec<f32>> = match keep {
            Some(pool) => (0..b).map(|_| pool.pop().unwrap_or_default()).collect(),
            None => Vec::new(),
        };
        // Images are independent: groups of them run on the configured threads, each image's
        // product sequentially, so the result does not depend on the thread count.
        let group = b.div_ceil(crate::num_threads().min(b).max(1)).max(1);
        let run = |(o, img, bufs): (&mut [f32], &[f32], &mut [Vec<f32>])| {
            let mut own = Vec::new();
            for (j, (o, img)) in
                o.chunks_exact_mut(per_out).zip(img.chunks_exact(per_in)).enumerate()
            {
                let cols = if keeping { &mut bufs[j] } else { &mut own };
                cols.clear();
                cols.reserve(per_col);
                self.im2col(img, h, w, cols);
                gemm(
                    o,
                    self.weight.value.data(),
                    cols,
                    c.out_channels,
                    k,
                    oh * ow,
                    false,
                    false,
                    false,
                );
                for (oc, chunk) in o.chunks_exact_mut(oh * ow).enumerate() {
                    let bias = self.bias.value.data()[oc];
                    chunk.iter_mut().for_each(|v| *v += bias);
                }
            }
        };
        let mut no_bufs: Vec<Vec<f32>> = vec![Vec::new(); b.div_ceil(group)];
        let bufs: Vec<&mut [Vec<f32>]> = if keeping {
            kept.chunks_mut(group).collect()
        } else {
            no_bufs.chunks_mut(1).collect()
        };
        let work: Vec<_> = out
            .data_mut()
            .chunks_mut(group * per_out)
            .zip(x.data().chunks(group * per_in))
            .zip(bufs)
            .map(|((o, img), bufs)| (o, img, bufs))
            .collect();
        if group < b {
            use rayon::prelude::*;
            work.into_par_iter().for_each(run);
        } else {
            work.into_iter().for_each(run);
        }
        Ok((out, kept))
    }

    /// Accumulates gradients for input `x` and output gradient `dy`; returns `dx`.
    pub fn backward(&mut self, x: &Tensor, dy: &Tensor) -> Tensor {
        self.backward_cols(x, None, dy, true)
    }

    /// Backward with the forward pass's columns (`None`: recompute them), returning `dx` when
    /// `input_grad` (an empty tensor otherwise). With several threads, groups of images
    /// accumulate partial weight gradients that are summed in group order.
    fn backward_cols(
        &mut self,
        x: &Tensor,
        kept: Option<&[Vec<f32>]>,
        dy: &Tensor,
        input_grad: bool,
    ) -> Tensor {
        let s = x.shape();
        let (b, h, w) = (s[0], s[2], s[3]);
        let c = self.config;
        let Sizes { oh, ow, k, per_col, per_in, per_out } = self.sizes(h, w);
        let mut dx = Tensor::zeros(if input_grad { s } else { &[0] });
        let group = b.div_ceil(crate::num_threads().min(b).max(1)).max(1);
        let n_groups = b.div_ceil(group);
        let this = &*self;
        let run = |g: usize, dx: &mut [f32]| -> (Vec<f32>, Vec<f32>) {
            let mut wgrad = vec![0.0f32; this.weight.value.numel()];
            let mut bgrad = vec![0.0f32; c.out_channels];
            let mut cols = Vec::with_capacity(if kept.is_some() { 0 } else { per_col });
            let mut dcols = vec![0.0f32; if input_grad { per_col } else { 0 }];
            for bi in g * group..((g + 1) * group).min(b) {
                let d = &dy.data()[bi * per_out..(bi + 1) * per_out];
                let col: &[f32] = match kept {
                    Some(all) => &all[bi],
                    None => {
                        cols.clear();
                        this.im2col(&x.data()[bi * per_in..(bi + 1) * per_in], h, w, &mut cols);
                        &cols
                    }
                };
                gemm(&mut wgrad, d, col, c.out_channels, oh * ow, k, false, true, true);
                for (oc, chunk) in d.chunks_exact(oh * ow).enumerate() {
                    bgrad[oc] += chunk.iter().sum::<f32>();
                }
                if input_grad {
                    gemm(
                        &mut dcols,
                        this.weight.value.data(),
                        d,
                        k,
                        c.out_channels,
                        oh * ow,
                        true,
                        false,
                        false,
                    );
                    let local = bi - g * group;
                    this.col2im(&dcols, h, w, &mut dx[local * per_in..(local + 1) * per_in]);
                }
            }
            (wgrad, bgrad)
        };
        let partial: Vec<(Vec<f32>, Vec<f32>)> = if input_grad {
            let chunks: Vec<(usize, &mut [f32])> =
                dx.data_mut().chunks_mut(group * per_in).enumerate().collect();
            if n_groups > 1 {
                use rayon::prelude::*;
                chunks.into_par_iter().map(|(g, dx)| run(g, dx)).collect()
            } else {
                chunks.into_iter().map(|(g, dx)| run(g, dx)).collect()
            }
        } else if n_groups > 1 {
            use rayon::prelude::*;
            (0..n_groups).into_par_iter().map(|g| run(g, &mut [])).collect()
        } else {
            (0..n_groups).map(|g| run(g, &mut [])).collect()
        };
        for (wg, bg) in partial {
            self.weight.grad.data_mut().iter_mut().zip(&wg).for_each(|(a, b)| *a += b);
            self.bias.grad.data_mut().iter_mut().zip(&bg).for_each(|(a, b)| *a += b);
        }
        dx
    }
}

impl Module for Conv2d {
    fn visit_params(&mut self, prefix: &str, f: &mut dyn FnMut(&str, &mut Param)) {
        f(&join(prefix, "weight"), &mut self.weight);
        f(&join(prefix, "bias"), &mut self.bias);
    }
}

/// 2x2 max pooling with stride 2 (`nn.MaxPool2d(2)`); returns the output and argmax indices.
pub fn max_pool2(x: &Tensor) -> (Tensor, Vec<usize>) {
    let s = x.shape();
    let (bc, h, w) = (s[0] * s[1], s[2], s[3]);
    let (oh, ow) = (h / 2, w / 2);
    let mut out = Tensor::zeros(&[s[0], s[1], oh, ow]);
    let mut idx = vec![0usize; bc * oh * ow];
    for p in 0..bc {
        for oy in 0..oh {
            for ox in 0..ow {
                let mut best = (f32::NEG_INFINITY, 0);
                for (dy, dx) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                    let i = (p * h + 2 * oy + dy) * w + 2 * ox + dx;
                    if x.data()[i] > best.0 {
                        best = (x.data()[i], i);
                    }
                }
                let o = (p * oh + oy) * ow + ox;
                out.data_mut()[o] = best.0;
                idx[o] = best.1;
            }
        }
    }
    (out, idx)
}

/// Backward of [`max_pool2`]: routes each output gradient to its argmax.
pub fn max_pool2_backward(input_shape: &[usize], idx: &[usize], dy: &Tensor) -> Tensor {
    let mut dx = Tensor::zeros(input_shape);
    for (o, &i) in idx.iter().enumerate() {
        dx.data_mut()[i] += dy.data()[o];
    }
    dx
}

/// The image encoder's architecture.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImageEncoderConfig {
    /// Image side (square images), e.g. 64.
    pub image_size: usize,
    /// Input channels (3 for RGB).
    pub in_channels: usize,
    /// Convolutions, each followed by LeakyReLU and 2x2 max pooling.
    pub convs: Vec<Conv2dConfig>,
    /// Size of the output feature (a Dense block with BatchNorm + LeakyReLU).
    pub feature_dim: usize,
}

impl ImageEncoderConfig {
    /// Our default for 64x64 RGB: conv 5x5/2 (16) -> pool -> conv 3x3 (32) -> pool -> conv 3x3
    /// (32) -> pool -> 512 -> Dense -> `feature_dim`.
    pub fn small(image_size: usize, feature_dim: usize) -> Self {
        Self {
            image_size,
            in_channels: 3,
            convs: vec![
                Conv2dConfig { in_channels: 3, out_channels: 16, kernel: 5, stride: 2, padding: 2 },
                Conv2dConfig {
                    in_channels: 16,
                    out_channels: 32,
                    kernel: 3,
                    stride: 1,
                    padding: 1,
                },
                Conv2dConfig {
                    in_channels: 32,
                    out_channels: 32,
                    kernel: 3,
                    stride: 1,
                    padding: 1,
                },
            ],
            feature_dim,
        }
    }

    /// Flattened size after the convolutions and pools.
    pub fn flat_dim(&self) -> Result<usize> {
        let mut size = self.image_size;
        let mut ch = self.in_channels;
        for (i, c) in self.convs.iter().enumerate() {
            if c.in_channels != ch || c.kernel == 0 || c.stride == 0 {
                return Err(Error::InvalidConfig {
                    field: format!("convs[{i}]"),
                    reason: "channels do not chain, or zero kernel/stride".into(),
                });
            }
            size = c.out_size(size) / 2;
            ch = c.out_channels;
            if size == 0 {
                return Err(Error::InvalidConfig {
                    field: format!("convs[{i}]"),
                    reason: "image shrinks to nothing".into(),
                });
            }
        }
        Ok(ch * size * size)
    }

    /// Initialises the encoder.
    pub fn init(&self, rng: &mut ChaCha8Rng) -> Result<ImageEncoder> {
        let flat = self.flat_dim()?;
        Ok(ImageEncoder {
            convs: self.convs.iter().map(|c| c.init(rng)).collect(),
            fc: DenseConfig::bn_leaky(flat, self.feature_dim).init(rng),
            pool: ColumnPool::default(),
        })
    }
}

/// CNN image encoder; PyTorch names `convs.{i}.*`, `fc.linear.*`, `fc.bn.*`.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageEncoder {
    /// The convolutions.
    pub convs: Vec<Conv2d>,
    /// The final Dense block.
    pub fc: Dense,
    pool: ColumnPool,
}

/// Column buffers handed back by [`ImageEncoder::recycle`] for the next training step, one list
/// per convolution (their sizes differ). Scratch
/// memory, not part of the model: a clone starts empty and any two pools compare equal.
#[derive(Debug, Default)]
struct ColumnPool(Vec<Vec<Vec<f32>>>);

impl Clone for ColumnPool {
    fn clone(&self) -> Self {
        Self::default()
    }
}

impl PartialEq for ColumnPool {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

/// What [`ImageEncoder::backward`] needs.
#[derive(Clone, Debug)]
pub struct ImageEncoderCache {
    inputs: Vec<Tensor>,
    cols: Vec<Vec<Vec<f32>>>,
    activated: Vec<Tensor>,
    pool_idx: Vec<Vec<usize>>,
    fc: DenseCache,
    flat_shape: Vec<usize>,
}

const CONV_ACT: Activation = Activation::LEAKY_RELU;

impl ImageEncoder {
    /// Output feature size.
    pub fn feature_dim(&self) -> usize {
        self.fc.d_out()
    }

    fn convs_forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for conv in &self.convs {
            let mut y = conv.forward(&h)?;
            CONV_ACT.forward(y.data_mut());
            h = max_pool2(&y).0;
        }
        Ok(h)
    }

    /// Eval mode: `[B, C, H, W]` -> `[B, feature_dim]`.
    pub fn forward_eval(&self, x: &Tensor) -> Result<Tensor> {
        let h = self.convs_forward(x)?;
        let (b, n) = (h.rows(), h.cols());
        self.fc.forward_eval(&h.reshape(&[b, n])?)
    }

    /// Training mode.
    pub fn forward_train(&mut self, x: &Tensor) -> Result<(Tensor, ImageEncoderCache)> {
        let mut h = x.clone();
        let (mut inputs, mut activated, mut pool_idx, mut cols) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        self.pool.0.resize_with(self.convs.len(), Vec::new);
        for (conv, pool) in self.convs.iter().zip(&mut self.pool.0) {
            let (mut y, c) = conv.forward_cols(&h, Some(pool))?;
            cols.push(c);
            CONV_ACT.forward(y.data_mut());
            let (p, idx) = max_pool2(&y);
            inputs.push(h);
            activated.push(y);
            pool_idx.push(idx);
            h = p;
        }
        let flat_shape = h.shape().to_vec();
        let (b, n) = (h.rows(), h.cols());
        let (out, fc) = self.fc.forward_train(&h.reshape(&[b, n])?)?;
        Ok((out, ImageEncoderCache { inputs, cols, activated, pool_idx, fc, flat_shape }))
    }

    /// Accumulates gradients; returns the image gradient.
    pub fn backward(&mut self, cache: &ImageEncoderCache, dy: &Tensor) -> Tensor {
        self.backward_impl(cache, dy, true)
    }

    /// Hands a finished step's column buffers back for the next [`forward_train`](Self::forward_train).
    pub fn recycle(&mut self, cache: ImageEncoderCache) {
        self.pool.0.resize_with(self.convs.len(), Vec::new);
        for (pool, cols) in self.pool.0.iter_mut().zip(cache.cols) {
            pool.extend(cols);
        }
    }

    /// Accumulates gradients only (the image needs no gradient when training the model).
    pub fn backward_params(&mut self, cache: &ImageEncoderCache, dy: &Tensor) {
        self.backward_impl(cache, dy, false);
    }

    fn backward_impl(
        &mut self,
        cache: &ImageEncoderCache,
        dy: &Tensor,
        image_grad: bool,
    ) -> Tensor {
        let d = self.fc.backward(&cache.fc, dy);
        let mut d = d.reshape(&cache.flat_shape).unwrap_or_default();
        for (i, conv) in self.convs.iter_mut().enumerate().rev() {
            let act = &cache.activated[i];
            let mut da = max_pool2_backward(act.shape(), &cache.pool_idx[i], &d);
            CONV_ACT.backward(act.data(), da.data_mut());
            d = conv.backward_cols(
                &cache.inputs[i],
                Some(&cache.cols[i]),
                &da,
                i > 0 || image_grad,
            );
        }
        d
    }
}

impl Module for ImageEncoder {
    fn visit_params(&mut self, prefix: &str, f: &mut dyn FnMut(&str, &mut Param)) {
        for (i, c) in self.convs.iter_mut().enumerate() {
            c.visit_params(&join(prefix, &format!("convs.{i}")), f);
        }
        self.fc.visit_params(&join(prefix, "fc"), f);
    }

    fn visit_buffers(&mut self, prefix: &str, f: &mut dyn FnMut(&str, BufferMut<'_>)) {
        self.fc.visit_buffers(&join(prefix, "fc"), f);
    }
}
