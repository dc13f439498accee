//! The per-time-step encoder shared by both dynamics models: image CNN, pose FC, wrench FC, each
//! switchable, fused by an FC into the latent `z` (every FC with BatchNorm + LeakyReLU).
//!
//! The image CNN can be frozen (a pretrained encoder kept as it is): it then runs in eval mode
//! and gets no gradient, and its features may be given in place of the images, computed once
//! per frame rather than once per window that shows it.

use serde::{Deserialize, Serialize};

use super::{POSE_DIM, WRENCH_DIM};
use crate::layers::dense::DenseCache;
use crate::layers::image_encoder::ImageEncoderCache;
use crate::layers::{Dense, DenseConfig, ImageEncoder, ImageEncoderConfig};
use crate::{ChaCha8Rng, Error, Result, Tensor};

/// Which modalities are used and how wide their features are.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameEncoderConfig {
    /// The image encoder, or `None` for no vision.
    pub image: Option<ImageEncoderConfig>,
    /// Pose feature width, or `None` to leave the pose out.
    pub pose_feature: Option<usize>,
    /// Wrench (tactile) feature width, or `None` to leave the wrench out.
    pub wrench_feature: Option<usize>,
    /// Width of the fused latent `z`.
    pub latent: usize,
}

impl FrameEncoderConfig {
    /// Initialises; at least one modality must be on.
    pub fn init(&self, rng: &mut ChaCha8Rng) -> Result<FrameEncoder> {
        let image = self.image.as_ref().map(|c| c.init(rng)).transpose()?;
        let pose = self.pose_feature.map(|w| DenseConfig::bn_leaky(POSE_DIM, w).init(rng));
        let wrench = self.wrench_feature.map(|w| DenseConfig::bn_leaky(WRENCH_DIM, w).init(rng));
        let fused_in = image.as_ref().map_or(0, |i| i.feature_dim())
            + self.pose_feature.unwrap_or(0)
            + self.wrench_feature.unwrap_or(0);
        if fused_in == 0 || self.latent == 0 {
            return Err(Error::InvalidConfig {
                field: "frame".into(),
                reason: "needs at least one modality and latent > 0".into(),
            });
        }
        let fuse = DenseConfig::bn_leaky(fused_in, self.latent).init(rng);
        Ok(FrameEncoder { image, pose, wrench, fuse, image_frozen: false })
    }
}

/// Observations of `n` frames (rows): images `[n, 3, S, S]`, poses `[n, 4]`, wrenches `[n, 3]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Frames {
    /// Camera images, when the model uses vision.
    pub images: Option<Tensor>,
    /// A frozen image encoder's features of the same images `[n, feature_dim]`, given instead
    /// of `images` (see [`FrameEncoder::image_frozen`]).
    pub image_features: Option<Tensor>,
    /// Bucket poses (x, y, z, pitch).
    pub poses: Tensor,
    /// Contact forces.
    pub wrenches: Tensor,
}

/// The frame encoder; PyTorch names `image.*`, `pose.*`, `wrench.*`, `fuse.*`.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameEncoder {
    /// Image CNN.
    pub image: Option<ImageEncoder>,
    /// Pose FC.
    pub pose: Option<Dense>,
    /// Wrench FC.
    pub wrench: Option<Dense>,
    /// Fusion FC.
    pub fuse: Dense,
    /// Whether the image CNN is frozen: it runs in eval mode (running statistics kept), gets
    /// no gradient, and reads [`Frames::image_features`] when they are given. Not saved: a
    /// training choice, not part of the model.
    pub image_frozen: bool,
}

/// What [`FrameEncoder::backward`] needs.
#[derive(Clone, Debug)]
pub struct FrameCache {
    image: Option<ImageEncoderCache>,
    pose: Option<DenseCache>,
    wrench: Option<DenseCache>,
    fuse: DenseCache,
    widths: Vec<usize>,
}

impl FrameEncoder {
    /// Latent width.
    pub fn latent(&self) -> usize {
        self.fuse.d_out()
    }

    /// The image features in eval mode: the given ones (frozen encoder only) or the encoder's.
    fn image_eval(&self, enc: &ImageEncoder, frames: &Frames) -> Result<Tensor> {
        let n = frames.poses.rows();
        match (&frames.image_features, &frames.images) {
            (Some(f), _) if self.image_frozen => {
                if f.shape() != [n, enc.feature_dim()] {
                    return Err(Error::Shape {
                        context: "frames: image features [n, feature_dim]".into(),
                        expected: vec![n, enc.feature_dim()],
                        got: f.shape().to_vec(),
                    });
                }
                Ok(f.clone())
            }
            (Some(_), _) => Err(Error::InvalidConfig {
                field: "frames.image_features".into(),
                reason: "given to an image encoder that is not frozen".into(),
            }),
            (None, Some(images)) => enc.forward(images),
            (None, None) => Err(missing_images(n)),
        }
    }

    /// Eval mode: `[n, latent]`.
    pub fn forward(&self, frames: &Frames) -> Result<Tensor> {
        let mut parts = Vec::new();
        if let Some(enc) = &self.image {
            parts.push(self.image_eval(enc, frames)?);
        }
        if let Some(p) = &self.pose {
            parts.push(p.forward(&frames.poses)?);
        }
        if let Some(w) = &self.wrench {
            parts.push(w.forward(&frames.wrenches)?);
        }
        let refs: Vec<&Tensor> = parts.iter().collect();
        self.fuse.forward(&Tensor::concat_cols(&refs)?)
    }

    /// Training mode.
    pub fn forward_train(&mut self, frames: &Frames) -> Result<(Tensor, FrameCache)> {
        let mut parts = Vec::new();
        let n = frames.poses.rows();
        let image = if self.image_frozen {
            if let Some(enc) = &self.image {
                parts.push(self.image_eval(enc, frames)?);
            }
            None
        } else if let Some(enc) = &mut self.image {
            if frames.image_features.is_some() {
                return Err(Error::InvalidConfig {
                    field: "frames.image_features".into(),
                    reason: "given to an image encoder that is not frozen".into(),
                });
            }
            let images = frames.images.as_ref().ok_or_else(|| missing_images(n))?;
            let (y, c) = enc.forward_train(images)?;
            parts.push(y);
            Some(c)
        } else {
            None
        };
        let pose = match &mut self.pose {
            Some(p) => {
                let (y, c) = p.forward_train(&frames.poses)?;
                parts.push(y);
                Some(c)
            }
            None => None,
        };
        let wrench = match &mut self.wrench {
            Some(w) => {
                let (y, c) = w.forward_train(&frames.wrenches)?;
                parts.push(y);
                Some(c)
            }
            None => None,
        };
        let widths = parts.iter().map(|p| p.cols()).collect();
        let refs: Vec<&Tensor> = parts.iter().collect();
        let (z, fuse) = self.fuse.forward_train(&Tensor::concat_cols(&refs)?)?;
        Ok((z, FrameCache { image, pose, wrench, fuse, widths }))
    }

    /// Hands a finished step's scratch buffers back for the next training step.
    pub fn recycle(&mut self, cache: FrameCache) {
        if let (Some(enc), Some(c)) = (&mut self.image, cache.image) {
            enc.recycle(c);
        }
    }

    /// Accumulates gradients from `dz: [n, latent]` (input gradients are not needed).
    pub fn backward(&mut self, cache: &FrameCache, dz: &Tensor) {
        let d = self.fuse.backward(&cache.fuse, dz);
        let mut parts = d.split_cols(&cache.widths).unwrap_or_default().into_iter();
        // The parts come in the forward pass's order: image, pose, wrench (those present); a
        // frozen image encoder's part is skipped.
        if let Some(enc) = &mut self.image {
            let dp = parts.next();
            if let (Some(c), Some(dp)) = (&cache.image, dp) {
                enc.backward_params(c, &dp);
            }
        }
        if let (Some(p), Some(c)) = (&mut self.pose, &cache.pose)
            && let Some(dp) = parts.next()
        {
            p.backward(c, &dp);
        }
        if let (Some(w), Some(c)) = (&mut self.wrench, &cache.wrench)
            && let Some(dp) = parts.next()
        {
            w.backward(c, &dp);
        }
    }
}

fn missing_images(n: usize) -> Error {
    Error::Shape {
        context: "frames: the model uses images, none given".into(),
        expected: vec![n],
        got: vec![],
    }
}

crate::module!(FrameEncoder {
    opt_child "image" => image,
    opt_child "pose" => pose,
    opt_child "wrench" => wrench,
    child "fuse" => fuse,
});
