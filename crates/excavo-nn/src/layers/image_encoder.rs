//! The small CNN that encodes a camera image into a feature vector: convolutions, each followed
//! by LeakyReLU and 2x2 max pooling, then a Dense block (zhu-rocks' visual encoder, small enough
//! to train on 2 cores instead of the paper's ResNet50).
//!
//! The convolution stack runs image by image: each image's unfolding, product, bias, activation
//! and pooling happen while its data is in cache, groups of images run on the configured threads,
//! and a training pass keeps per image only what backward needs (the columns, the pooled values
//! and each pooled value's position in its window). Run layer by layer over a whole batch, the
//! element-wise passes were serial and streamed every intermediate through memory.

use serde::{Deserialize, Serialize};

use super::activation::Activation;
use super::conv2d::{Conv2d, Conv2dConfig, ConvGrads, ConvScratch, Sizes, for_groups, image_group};
use super::dense::{Dense, DenseCache, DenseConfig};
use crate::{ChaCha8Rng, Error, Result, Tensor};

/// The image encoder's architecture.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImageEncoderConfig {
    /// Image height (rows), and its width unless `image_width` says otherwise, e.g. 48.
    pub image_size: usize,
    /// Image width (columns) of a non-square image, e.g. 96 (`None`: square; files written
    /// before non-square images have no key).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image_width: Option<usize>,
    /// Input channels (3 for RGB).
    pub in_channels: usize,
    /// Convolutions, each followed by LeakyReLU and 2x2 max pooling.
    pub convs: Vec<Conv2dConfig>,
    /// Size of the output feature (a Dense block with BatchNorm + LeakyReLU).
    pub feature_dim: usize,
}

impl ImageEncoderConfig {
    /// Our default for square RGB images of side `image_size` (e.g. 64; [`Self::for_images`]
    /// for others): conv 5x5/2 (16) -> pool -> conv 3x3 (32) -> pool -> conv 3x3
    /// (32) -> pool -> flat (512 at 64 x 64) -> Dense -> `feature_dim`.
    pub fn small(image_size: usize, feature_dim: usize) -> Self {
        Self {
            image_size,
            image_width: None,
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

    /// The same encoder for images of `channels` channels, `height` x `width` pixels.
    pub fn for_images(mut self, channels: usize, height: usize, width: usize) -> Self {
        self.in_channels = channels;
        if let Some(first) = self.convs.first_mut() {
            first.in_channels = channels;
        }
        self.image_size = height;
        self.image_width = (width != height).then_some(width);
        self
    }

    /// Image `[height, width]` (px).
    pub fn image_shape(&self) -> [usize; 2] {
        [self.image_size, self.image_width.unwrap_or(self.image_size)]
    }

    /// Flattened size after the convolutions and pools (at least one convolution).
    pub fn flat_dim(&self) -> Result<usize> {
        if self.convs.is_empty() {
            return Err(Error::InvalidConfig {
                field: "convs".into(),
                reason: "needs at least one convolution".into(),
            });
        }
        let [mut h, mut w] = self.image_shape();
        let mut ch = self.in_channels;
        for (i, c) in self.convs.iter().enumerate() {
            if c.in_channels != ch || c.kernel == 0 || c.stride == 0 {
                return Err(Error::InvalidConfig {
                    field: format!("convs[{i}]"),
                    reason: "channels do not chain, or zero kernel/stride".into(),
                });
            }
            (h, w) = (c.out_size(h) / 2, c.out_size(w) / 2);
            ch = c.out_channels;
            if h == 0 || w == 0 {
                return Err(Error::InvalidConfig {
                    field: format!("convs[{i}]"),
                    reason: "image shrinks to nothing".into(),
                });
            }
        }
        Ok(ch * h * w)
    }

    /// Initialises the encoder.
    pub fn init(&self, rng: &mut ChaCha8Rng) -> Result<ImageEncoder> {
        let flat = self.flat_dim()?;
        Ok(ImageEncoder {
            convs: self.convs.iter().map(|c| c.init(rng)).collect(),
            fc: DenseConfig::bn_leaky(flat, self.feature_dim).init(rng),
            image_shape: self.image_shape(),
            pool: TracePool::default(),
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
    image_shape: [usize; 2],
    pool: TracePool,
}

/// The convolutions' activation. It must be monotonic: it is applied after the pooling's max.
const CONV_ACT: Activation = Activation::LEAKY_RELU;

/// Where a convolution sits in the stack: its input size, its sizes, its pooled output size.
#[derive(Clone, Copy, Debug)]
struct Stage {
    h: usize,
    w: usize,
    s: Sizes,
    channels: usize,
    ph: usize,
    pw: usize,
}

impl Stage {
    fn pooled_len(&self) -> usize {
        self.channels * self.ph * self.pw
    }
}

/// One image's record of a training pass through the convolutions, per stage: the unfolded
/// input columns, the pooled (activated) output, and which element of its 2x2 window each pooled
/// value came from.
#[derive(Clone, Debug, Default)]
struct ImageTrace {
    cols: Vec<Vec<f32>>,
    pooled: Vec<Vec<f32>>,
    argmax: Vec<Vec<u8>>,
}

impl ImageTrace {
    /// Sizes the buffers for `stages` (nothing to do for a trace recycled from the same shapes).
    fn fit(&mut self, stages: &[Stage]) {
        let n = stages.len();
        self.cols.resize_with(n, Vec::new);
        self.pooled.resize_with(n, Vec::new);
        self.argmax.resize_with(n, Vec::new);
        for (i, st) in stages.iter().enumerate() {
            self.cols[i].resize(st.s.per_col, 0.0);
            self.pooled[i].resize(st.pooled_len(), 0.0);
            self.argmax[i].resize(st.pooled_len(), 0);
        }
    }
}

/// Traces handed back by [`ImageEncoder::recycle`] for the next training step: a step records
/// the same shapes every time, and fresh buffers would be mapped and page-faulted on every step.
/// Scratch memory, not part of the model: a clone starts empty and any two pools compare equal.
#[derive(Debug, Default)]
struct TracePool(Vec<ImageTrace>);

impl Clone for TracePool {
    fn clone(&self) -> Self {
        Self::default()
    }
}

impl PartialEq for TracePool {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

/// What [`ImageEncoder::backward`] needs.
#[derive(Clone, Debug)]
pub struct ImageEncoderCache {
    traces: Vec<ImageTrace>,
    stages: Vec<Stage>,
    input_shape: Vec<usize>,
    fc: DenseCache,
}

/// 2x2 max pooling with stride 2 of one image's convolution output `y: [O, OH, OW]` (without
/// its bias), then the bias and the activation: `nn.MaxPool2d(2)` after the activation, as both
/// are monotonic. `argmax` gets each window's position of the maximum (row-major, the first on a
/// tie, as PyTorch); a NaN anywhere in a window gives NaN, as in PyTorch.
fn pool_activate(y: &[f32], bias: &[f32], st: &Stage, pooled: &mut [f32], argmax: &mut [u8]) {
    let (oh, ow, pw) = (st.s.oh, st.s.ow, st.pw);
    let rows = pooled.chunks_exact_mut(pw).zip(argmax.chunks_exact_mut(pw));
    let windows = y.chunks_exact(oh * ow).zip(bias).flat_map(|(plane, &b)| {
        (0..st.ph).map(move |py| (&plane[2 * py * ow..(2 * py + 2) * ow], b))
    });
    for ((out, arg), (pair, b)) in rows.zip(windows) {
        let (top, bottom) = pair.split_at(ow);
        let cells = top.chunks_exact(2).zip(bottom.chunks_exact(2));
        // Selects only, no branches, so the loop vectorises.
        for ((o, a), (t, u)) in out.iter_mut().zip(arg.iter_mut()).zip(cells) {
            let m = t[0].max(t[1]).max(u[0].max(u[1]));
            let nan = t[0].is_nan() | t[1].is_nan() | u[0].is_nan() | u[1].is_nan();
            *o = if nan { f32::NAN } else { m + b };
            *a = if t[0] == m {
                0
            } else if t[1] == m {
                1
            } else if u[0] == m {
                2
            } else {
                3
            };
        }
    }
    CONV_ACT.forward(pooled);
}

/// Backward of the pooling: `dy: [O, OH, OW]` gets each pooled gradient at its window's argmax
/// and zero elsewhere.
fn unpool(d_pooled: &[f32], argmax: &[u8], st: &Stage, dy: &mut [f32]) {
    let (oh, ow, pw) = (st.s.oh, st.s.ow, st.pw);
    if oh % 2 == 1 || ow % 2 == 1 {
        // The last row or column is in no window.
        dy.fill(0.0);
    }
    let rows = d_pooled.chunks_exact(pw).zip(argmax.chunks_exact(pw));
    let windows =
        dy.chunks_exact_mut(oh * ow).flat_map(|plane| plane.chunks_exact_mut(2 * ow).take(st.ph));
    for ((g, arg), pair) in rows.zip(windows) {
        let (top, bottom) = pair.split_at_mut(ow);
        let cells = top.chunks_exact_mut(2).zip(bottom.chunks_exact_mut(2));
        for ((&g, &a), (t, u)) in g.iter().zip(arg).zip(cells) {
            t[0] = if a == 0 { g } else { 0.0 };
            t[1] = if a == 1 { g } else { 0.0 };
            u[0] = if a == 2 { g } else { 0.0 };
            u[1] = if a == 3 { g } else { 0.0 };
        }
    }
}

/// Per-thread buffers of a pass: the convolution output (or its gradient), the gradients of
/// the pooled output and of the input, and the unfolding's scratch.
#[derive(Default)]
struct Scratch {
    y: Vec<f32>,
    d_pooled: Vec<f32>,
    d_input: Vec<f32>,
    conv: ConvScratch,
}

impl ImageEncoder {
    /// Input channels.
    pub fn in_channels(&self) -> usize {
        self.convs.first().map_or(0, |c| c.config().in_channels)
    }

    /// The image `[height, width]` it reads (px).
    pub fn image_shape(&self) -> [usize; 2] {
        self.image_shape
    }

    /// Output feature size.
    pub fn feature_dim(&self) -> usize {
        self.fc.d_out()
    }

    /// Checks `x: [B, C, H, W]` and lays out the stages for it.
    fn stages(&self, x: &[usize]) -> Result<Vec<Stage>> {
        let c0 = self.convs.first().map_or(0, |c| c.config().in_channels);
        let [ih, iw] = self.image_shape;
        if x.len() != 4 || x[1] != c0 || x[2] != ih || x[3] != iw {
            return Err(Error::Shape {
                context: "ImageEncoder input [B, C, H, W]".into(),
                expected: vec![x.first().copied().unwrap_or(0), c0, ih, iw],
                got: x.to_vec(),
            });
        }
        let (mut h, mut w) = (x[2], x[3]);
        Ok(self
            .convs
            .iter()
            .map(|conv| {
                let s = conv.sizes(h, w);
                let st = Stage {
                    h,
                    w,
                    s,
                    channels: conv.config().out_channels,
                    ph: s.oh / 2,
                    pw: s.ow / 2,
                };
                (h, w) = (st.ph, st.pw);
                st
            })
            .collect())
    }

    /// One image through the convolutions, recording into `trace`; the last pooled output is
    /// the image's flat feature.
    fn forward_image(
        &self,
        stages: &[Stage],
        img: &[f32],
        trace: &mut ImageTrace,
        sc: &mut Scratch,
    ) {
        trace.fit(stages);
        for (i, (conv, st)) in self.convs.iter().zip(stages).enumerate() {
            let (done, rest) = trace.pooled.split_at_mut(i);
            let input: &[f32] = done.last().map_or(img, |p| p);
            conv.im2col(input, st.h, st.w, &mut sc.conv, &mut trace.cols[i]);
            sc.y.resize(st.s.per_out, 0.0);
            conv.product(&trace.cols[i], st.s, &mut sc.y);
            let bias = conv.bias.value.data();
            pool_activate(&sc.y, bias, st, &mut rest[0], &mut trace.argmax[i]);
        }
    }

    /// The convolution stack on `x`: the flat features `[B, flat]`. With `traces` (one per
    /// image), each image's record is kept for backward.
    fn convs_forward(
        &self,
        x: &Tensor,
        stages: &[Stage],
        traces: Option<&mut [ImageTrace]>,
    ) -> Tensor {
        let b = x.rows();
        let (per_in, flat) = (stages[0].s.per_in, stages[stages.len() - 1].pooled_len());
        let mut out = Tensor::zeros(&[b, flat]);
        let group = image_group(b);
        // Without traces to keep, each group reuses one.
        let mut own =
            vec![ImageTrace::default(); if traces.is_some() { 0 } else { b.div_ceil(group) }];
        let slots: Vec<&mut [ImageTrace]> = match traces {
            Some(t) => t.chunks_mut(group).collect(),
            None => own.chunks_mut(1).collect(),
        };
        let work: Vec<_> = out
            .data_mut()
            .chunks_mut(group * flat)
            .zip(x.data().chunks(group * per_in))
            .zip(slots)
            .collect();
        for_groups(work, |((out, imgs), slot)| {
            let mut scratch = Scratch::default();
            for (j, (row, img)) in
                out.chunks_exact_mut(flat).zip(imgs.chunks_exact(per_in)).enumerate()
            {
                let trace = &mut slot[j % slot.len()];
                self.forward_image(stages, img, trace, &mut scratch);
                row.copy_from_slice(&trace.pooled[stages.len() - 1]);
            }
        });
        out
    }

    /// Eval mode: `[B, C, H, W]` -> `[B, feature_dim]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let stages = self.stages(x.shape())?;
        self.fc.forward(&self.convs_forward(x, &stages, None))
    }

    /// Training mode.
    pub fn forward_train(&mut self, x: &Tensor) -> Result<(Tensor, ImageEncoderCache)> {
        let stages = self.stages(x.shape())?;
        let mut traces: Vec<ImageTrace> =
            (0..x.rows()).map(|_| self.pool.0.pop().unwrap_or_default()).collect();
        let flat = self.convs_forward(x, &stages, Some(&mut traces));
        let (out, fc) = self.fc.forward_train(&flat)?;
        let input_shape = x.shape().to_vec();
        Ok((out, ImageEncoderCache { traces, stages, input_shape, fc }))
    }

    /// Hands a finished step's traces back for the next [`forward_train`](Self::forward_train).
    pub fn recycle(&mut self, cache: ImageEncoderCache) {
        self.pool.0.extend(cache.traces);
    }

    /// Accumulates gradients; returns the image gradient.
    pub fn backward(&mut self, cache: &ImageEncoderCache, dy: &Tensor) -> Tensor {
        self.backward_impl(cache, dy, true)
    }

    /// Accumulates gradients only (the image needs no gradient when training the model).
    pub fn backward_params(&mut self, cache: &ImageEncoderCache, dy: &Tensor) {
        self.backward_impl(cache, dy, false);
    }

    /// One image's backward from its trace and flat-feature gradient: accumulates every
    /// convolution's gradients into `grads` and, given `dx`, the image gradient into it.
    fn backward_image(
        &self,
        stages: &[Stage],
        trace: &ImageTrace,
        d_flat: &[f32],
        grads: &mut [ConvGrads],
        scratch: &mut Scratch,
        mut dx: Option<&mut [f32]>,
    ) {
        let sc = scratch;
        sc.d_pooled.clear();
        sc.d_pooled.extend_from_slice(d_flat);
        for (i, (conv, st)) in self.convs.iter().zip(stages).enumerate().rev() {
            CONV_ACT.backward(None, &trace.pooled[i], &mut sc.d_pooled);
            sc.y.resize(st.s.per_out, 0.0);
            unpool(&sc.d_pooled, &trace.argmax[i], st, &mut sc.y);
            let d_input: Option<&mut [f32]> = if i > 0 {
                sc.d_input.clear();
                sc.d_input.resize(st.s.per_in, 0.0);
                Some(&mut sc.d_input)
            } else {
                dx.take()
            };
            let dx_args = d_input.map(|d| (d, st.h, st.w));
            conv.backward_image(&trace.cols[i], &sc.y, st.s, &mut grads[i], dx_args, &mut sc.conv);
            std::mem::swap(&mut sc.d_pooled, &mut sc.d_input);
        }
    }

    /// With several threads, groups of images accumulate partial gradients that are summed in
    /// group order.
    fn backward_impl(
        &mut self,
        cache: &ImageEncoderCache,
        dy: &Tensor,
        image_grad: bool,
    ) -> Tensor {
        let d = self.fc.backward(&cache.fc, dy);
        let stages = &cache.stages;
        let b = cache.input_shape[0];
        let (per_in, flat) = (stages[0].s.per_in, stages[stages.len() - 1].pooled_len());
        let mut dx = Tensor::zeros(if image_grad { &cache.input_shape } else { &[0] });
        let group = image_group(b);
        let dx_parts: Vec<Option<&mut [f32]>> = if image_grad {
            dx.data_mut().chunks_mut(group * per_in).map(Some).collect()
        } else {
            (0..b.div_ceil(group)).map(|_| None).collect()
        };
        let work: Vec<_> = dx_parts
            .into_iter()
            .zip(cache.traces.chunks(group))
            .zip(d.data().chunks(group * flat))
            .collect();
        let this = &*self;
        let partial = for_groups(work, |((mut dx, traces), d)| {
            let mut grads: Vec<ConvGrads> = this.convs.iter().map(ConvGrads::zeros).collect();
            let mut scratch = Scratch::default();
            for (j, (trace, d)) in traces.iter().zip(d.chunks_exact(flat)).enumerate() {
                let dxj = dx.as_deref_mut().map(|dx| &mut dx[j * per_in..(j + 1) * per_in]);
                this.backward_image(stages, trace, d, &mut grads, &mut scratch, dxj);
            }
            grads
        });
        for grads in &partial {
            for (conv, g) in self.convs.iter_mut().zip(grads) {
                conv.add_grads(g);
            }
        }
        dx
    }
}

crate::module!(ImageEncoder {
    children "convs" => convs,
    child "fc" => fc,
});
