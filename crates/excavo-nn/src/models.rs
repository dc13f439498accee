//! The architectures of the papers, built from [`crate::layers`].
//!
//! - [`Seq2SeqDynamics`]: zhu-rocks' multimodal GRU encoder-decoder with additive attention.
//! - [`FeedForwardDynamics`]: zhu-rocks' feed-forward baseline over the same encoders.
//! - [`ImageRegressor`]: an image encoder with a linear head, to pretrain the encoder on an
//!   auxiliary task.
//! - Plain MLPs (actuator models, policies, values, Q-functions) are [`crate::layers::Mlp`].

mod feed_forward;
mod frame;
mod image_regressor;
mod seq2seq;

pub use feed_forward::{FeedForwardConfig, FeedForwardDynamics};
pub use frame::{FrameEncoder, FrameEncoderConfig, Frames};
pub use image_regressor::{ImageRegressor, ImageRegressorCache, ImageRegressorConfig};
pub use seq2seq::{DynamicsBatch, Seq2SeqConfig, Seq2SeqDynamics};

/// Pose size: x, y, z, pitch.
pub const POSE_DIM: usize = 4;
/// Contact force size.
pub const WRENCH_DIM: usize = 3;
/// Predicted state per step: pose then force.
pub const STATE_DIM: usize = POSE_DIM + WRENCH_DIM;
/// One-hot action size: 9 primitives + the null action used for padding.
pub const N_ACTIONS: usize = 10;
