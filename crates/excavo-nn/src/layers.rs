//! Layers, each `XConfig -> init(rng) -> forward`, with hand-derived backward passes.

pub mod activation;
pub mod attention;
pub mod batch_norm;
pub mod conv2d;
pub mod dense;
pub mod gru;
pub mod image_encoder;
pub mod linear;
pub mod mlp;

pub use activation::Activation;
pub use attention::{AdditiveAttention, AdditiveAttentionConfig};
pub use batch_norm::{BatchNorm1d, BatchNormConfig};
pub use conv2d::{Conv2d, Conv2dConfig};
pub use dense::{Dense, DenseConfig};
pub use gru::{Gru, GruCache, GruCell, GruCellConfig, GruConfig};
pub use image_encoder::{ImageEncoder, ImageEncoderConfig};
pub use linear::{Linear, LinearConfig};
pub use mlp::{Mlp, MlpCache, MlpConfig};
