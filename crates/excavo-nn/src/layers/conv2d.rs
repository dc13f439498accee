//! 2-D convolution as im2col + matrix product, image by image.
//!
//! Images are `[B, C, H, W]` row-major, as PyTorch's NCHW.

use serde::{Deserialize, Serialize};

use crate::module::Param;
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
#[derive(Clone, Copy, Debug)]
pub(super) struct Sizes {
    pub oh: usize,
    pub ow: usize,
    pub k: usize,
    pub per_col: usize,
    pub per_in: usize,
    pub per_out: usize,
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

/// Images per thread for a batch of `b`: groups of images run on the configured threads, each
/// image's products sequentially, so a result does not depend on how the groups are scheduled.
pub(super) fn image_group(b: usize) -> usize {
    b.div_ceil(crate::num_threads().min(b).max(1)).max(1)
}

/// `dst[i] = src[i * S]` (`src` holds at least `S * dst.len()` values; a constant stride, so
/// that the loop vectorises).
#[inline]
fn strided_copy<const S: usize>(dst: &mut [f32], src: &[f32]) {
    let n = dst.len();
    dst.iter_mut().zip(src[..n * S].chunks_exact(S)).for_each(|(d, s)| *d = s[0]);
}

/// `dst[i * S] += src[i]`, the adjoint of [`strided_copy`].
#[inline]
fn strided_add<const S: usize>(dst: &mut [f32], src: &[f32]) {
    let n = src.len();
    dst[..n * S].chunks_exact_mut(S).zip(src).for_each(|(d, s)| d[0] += s);
}

/// Per-thread scratch of the unfolding: the padded image (or its gradient) and the column
/// gradients.
#[derive(Debug, Default)]
pub(super) struct ConvScratch {
    pad: Vec<f32>,
    dcols: Vec<f32>,
}

/// One group of images' partial gradients of a convolution, added to its parameters in group
/// order once every group is done.
#[derive(Debug)]
pub(super) struct ConvGrads {
    weight: Vec<f32>,
    bias: Vec<f32>,
}

impl ConvGrads {
    pub(super) fn zeros(conv: &Conv2d) -> Self {
        Self {
            weight: vec![0.0; conv.weight.value.numel()],
            bias: vec![0.0; conv.bias.value.numel()],
        }
    }
}

/// Runs `f` on every work item (one per group of images): on the rayon pool when there are
/// several, in order otherwise; the results come back in item order.
pub(super) fn for_groups<T: Send, R: Send>(
    work: Vec<T>,
    f: impl Fn(T) -> R + Sync + Send,
) -> Vec<R> {
    if work.len() > 1 {
        use rayon::prelude::*;
        work.into_par_iter().map(f).collect()
    } else {
        work.into_iter().map(f).collect()
    }
}

impl Conv2d {
    /// The configuration.
    pub fn config(&self) -> Conv2dConfig {
        self.config
    }

    /// The sizes of this convolution on an `h x w` input.
    pub(super) fn sizes(&self, h: usize, w: usize) -> Sizes {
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

    /// The padded planes' height and width, and the padded buffer's length: `stride` values of
    /// slack at the end let every strided row be read in whole strides.
    fn padded_layout(&self, h: usize, w: usize) -> (usize, usize, usize) {
        let c = self.config;
        let (hp, wp) = (h + 2 * c.padding, w + 2 * c.padding);
        (hp, wp, c.in_channels * hp * wp + c.stride)
    }

    /// Unfolds one image `[C, H, W]` into `cols: [C k k, OH OW]` (every value written once),
    /// from a copy of the image with its zero padding.
    pub(super) fn im2col(
        &self,
        img: &[f32],
        h: usize,
        w: usize,
        scratch: &mut ConvScratch,
        cols: &mut [f32],
    ) {
        let c = self.config;
        let (oh, ow, kk, s, p) = (c.out_size(h), c.out_size(w), c.kernel, c.stride, c.padding);
        let (hp, wp, len) = self.padded_layout(h, w);
        let buf = &mut scratch.pad;
        buf.clear();
        buf.resize(len, 0.0);
        for (plane, src) in buf.chunks_exact_mut(hp * wp).zip(img.chunks_exact(h * w)) {
            for (dst, src) in plane[p * wp..].chunks_exact_mut(wp).zip(src.chunks_exact(w)) {
                dst[p..p + w].copy_from_slice(src);
            }
        }
        for (r, row) in cols.chunks_exact_mut(oh * ow).enumerate() {
            let (ch, ky, kx) = (r / (kk * kk), r / kk % kk, r % kk);
            for (oy, dst) in row.chunks_exact_mut(ow).enumerate() {
                let line = &buf[(ch * hp + oy * s + ky) * wp + kx..];
                match s {
                    1 => dst.copy_from_slice(&line[..dst.len()]),
                    2 => strided_copy::<2>(dst, line),
                    _ => dst.iter_mut().zip(line.iter().step_by(s)).for_each(|(d, v)| *d = *v),
                }
            }
        }
    }

    /// Folds columns back into an image gradient, accumulating into `img`: the adjoint of
    /// `im2col`, through a padded gradient.
    pub(super) fn col2im(
        &self,
        cols: &[f32],
        h: usize,
        w: usize,
        pad: &mut Vec<f32>,
        img: &mut [f32],
    ) {
        let c = self.config;
        let (oh, ow, kk, s, p) = (c.out_size(h), c.out_size(w), c.kernel, c.stride, c.padding);
        let (hp, wp, len) = self.padded_layout(h, w);
        let buf = pad;
        buf.clear();
        buf.resize(len, 0.0);
        for (r, row) in cols.chunks_exact(oh * ow).enumerate() {
            let (ch, ky, kx) = (r / (kk * kk), r / kk % kk, r % kk);
            for (oy, src) in row.chunks_exact(ow).enumerate() {
                let line = &mut buf[(ch * hp + oy * s + ky) * wp + kx..];
                match s {
                    1 => line.iter_mut().zip(src).for_each(|(d, g)| *d += g),
                    2 => strided_add::<2>(line, src),
                    _ => line.iter_mut().step_by(s).zip(src).for_each(|(d, g)| *d += g),
                }
            }
        }
        for (plane, out) in buf.chunks_exact(hp * wp).zip(img.chunks_exact_mut(h * w)) {
            for (src, out) in plane[p * wp..].chunks_exact(wp).zip(out.chunks_exact_mut(w)) {
                out.iter_mut().zip(&src[p..p + w]).for_each(|(o, g)| *o += g);
            }
        }
    }

    /// `out: [O, OH OW] = W * cols` for one image's columns (the bias is left to the caller,
    /// which may fold it into a later pass).
    pub(super) fn product(&self, cols: &[f32], s: Sizes, out: &mut [f32]) {
        let o = self.config.out_channels;
        gemm(out, self.weight.value.data(), cols, o, s.k, s.oh * s.ow, false, false, false);
    }

    /// One image's backward from its columns and output gradient `dy: [O, OH OW]`: accumulates
    /// the weight and bias gradients into `grads`, and, given `dx` (the input's gradient and
    /// height and width), the input gradient into it.
    pub(super) fn backward_image(
        &self,
        cols: &[f32],
        dy: &[f32],
        s: Sizes,
        grads: &mut ConvGrads,
        dx: Option<(&mut [f32], usize, usize)>,
        scratch: &mut ConvScratch,
    ) {
        let o = self.config.out_channels;
        gemm(&mut grads.weight, dy, cols, o, s.oh * s.ow, s.k, false, true, true);
        for (b, plane) in grads.bias.iter_mut().zip(dy.chunks_exact(s.oh * s.ow)) {
            *b += plane.iter().sum::<f32>();
        }
        if let Some((dx, h, w)) = dx {
            let dcols = &mut scratch.dcols;
            dcols.resize(s.per_col, 0.0);
            gemm(dcols, self.weight.value.data(), dy, s.k, o, s.oh * s.ow, true, false, false);
            self.col2im(dcols, h, w, &mut scratch.pad, dx);
        }
    }

    fn check(&self, x: &Tensor) -> Result<(usize, usize, usize)> {
        let s = x.shape();
        let (k, p) = (self.config.kernel, self.config.padding);
        if s.len() != 4 || s[1] != self.config.in_channels || s[2] + 2 * p < k || s[3] + 2 * p < k {
            return Err(Error::Shape {
                context: "Conv2d input [B, C, H, W], padded at least as large as the kernel".into(),
                expected: vec![x.rows(), self.config.in_channels, k, k],
                got: s.to_vec(),
            });
        }
        Ok((s[0], s[2], s[3]))
    }

    /// `[B, C, H, W]` -> `[B, O, OH, OW]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, h, w) = self.check(x)?;
        let s = self.sizes(h, w);
        let mut out = Tensor::zeros(&[b, self.config.out_channels, s.oh, s.ow]);
        let group = image_group(b);
        let run = |(o, img): (&mut [f32], &[f32])| {
            let (mut cols, mut scratch) = (vec![0.0f32; s.per_col], ConvScratch::default());
            for (o, img) in o.chunks_exact_mut(s.per_out).zip(img.chunks_exact(s.per_in)) {
                self.im2col(img, h, w, &mut scratch, &mut cols);
                self.product(&cols, s, o);
                for (plane, bias) in o.chunks_exact_mut(s.oh * s.ow).zip(self.bias.value.data()) {
                    plane.iter_mut().for_each(|v| *v += bias);
                }
            }
        };
        let work =
            out.data_mut().chunks_mut(group * s.per_out).zip(x.data().chunks(group * s.per_in));
        for_groups(work.collect(), run);
        Ok(out)
    }

    /// Accumulates gradients for input `x` and output gradient `dy`; returns `dx`. With several
    /// threads, groups of images accumulate partial weight gradients that are summed in group
    /// order.
    pub fn backward(&mut self, x: &Tensor, dy: &Tensor) -> Tensor {
        let shape = x.shape();
        let (b, h, w) = (shape[0], shape[2], shape[3]);
        let s = self.sizes(h, w);
        let mut dx = Tensor::zeros(shape);
        let group = image_group(b);
        let this = &*self;
        let run = |(g, dx): (usize, &mut [f32])| {
            let mut grads = ConvGrads::zeros(this);
            let (mut cols, mut scratch) = (vec![0.0f32; s.per_col], ConvScratch::default());
            for (j, dx) in dx.chunks_exact_mut(s.per_in).enumerate() {
                let bi = g * group + j;
                let img = &x.data()[bi * s.per_in..(bi + 1) * s.per_in];
                this.im2col(img, h, w, &mut scratch, &mut cols);
                this.backward_image(
                    &cols,
                    &dy.data()[bi * s.per_out..(bi + 1) * s.per_out],
                    s,
                    &mut grads,
                    Some((dx, h, w)),
                    &mut scratch,
                );
            }
            grads
        };
        let partial =
            for_groups(dx.data_mut().chunks_mut(group * s.per_in).enumerate().collect(), run);
        for grads in &partial {
            self.add_grads(grads);
        }
        dx
    }

    /// Adds one group's partial gradients to the parameters' gradients.
    pub(super) fn add_grads(&mut self, grads: &ConvGrads) {
        let add = |acc: &mut Tensor, g: &[f32]| {
            acc.data_mut().iter_mut().zip(g).for_each(|(a, b)| *a += b);
        };
        add(&mut self.weight.grad, &grads.weight);
        add(&mut self.bias.grad, &grads.bias);
    }
}

crate::module!(Conv2d {
    param "weight" => weight,
    param "bias" => bias,
});
