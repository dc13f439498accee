//! An image encoder with a linear head, for pretraining the dynamics models' image encoder on an
//! auxiliary task (zhu-rocks: the pile's height map under the camera, or the image itself at a
//! lower resolution) before it is moved into a [`super::FrameEncoder`].

use serde::{Deserialize, Serialize};

use crate::layers::image_encoder::ImageEncoderCache;
use crate::layers::{ImageEncoder, ImageEncoderConfig, Linear, LinearConfig};
use crate::{ChaCha8Rng, Result, Tensor};

/// Sizes of an [`ImageRegressor`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImageRegressorConfig {
    /// The encoder (the dynamics model's, so that its weights move across).
    pub encoder: ImageEncoderConfig,
    /// Outputs of the linear head.
    pub outputs: usize,
}

impl ImageRegressorConfig {
    /// Initialises (PyTorch defaults).
    pub fn init(&self, rng: &mut ChaCha8Rng) -> Result<ImageRegressor> {
        let encoder = self.encoder.init(rng)?;
        let head = LinearConfig::new(encoder.feature_dim(), self.outputs).init(rng);
        Ok(ImageRegressor { encoder, head })
    }
}

/// `images [n, 3, S, S]` -> encoder -> linear -> `[n, outputs]`; PyTorch names `encoder.*`,
/// `head.*`.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageRegressor {
    /// The image encoder being pretrained.
    pub encoder: ImageEncoder,
    /// The task's head (dropped after pretraining).
    pub head: Linear,
}

/// What [`ImageRegressor::backward`] needs.
#[derive(Clone, Debug)]
pub struct ImageRegressorCache {
    encoder: ImageEncoderCache,
    features: Tensor,
}

impl ImageRegressor {
    /// Eval mode.
    pub fn forward(&self, images: &Tensor) -> Result<Tensor> {
        self.head.forward(&self.encoder.forward(images)?)
    }

    /// Training mode.
    pub fn forward_train(&mut self, images: &Tensor) -> Result<(Tensor, ImageRegressorCache)> {
        let (features, encoder) = self.encoder.forward_train(images)?;
        let y = self.head.forward(&features)?;
        Ok((y, ImageRegressorCache { encoder, features }))
    }

    /// Accumulates the gradients of every parameter from `dy: [n, outputs]`.
    pub fn backward(&mut self, cache: &ImageRegressorCache, dy: &Tensor) {
        let d_features = self.head.backward(&cache.features, dy);
        self.encoder.backward_params(&cache.encoder, &d_features);
    }

    /// Hands a finished step's scratch buffers back.
    pub fn recycle(&mut self, cache: ImageRegressorCache) {
        self.encoder.recycle(cache.encoder);
    }
}

crate::module!(ImageRegressor {
    child "encoder" => encoder,
    child "head" => head,
});
