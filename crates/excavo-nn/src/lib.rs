//! excavo-nn: the neural-network core that every learned part of excavo runs on.
//!
//! Dense row-major f32 [`Tensor`]s with matrix products on faer ([`set_num_threads`]), layers
//! with hand-derived backward passes that are checked against finite differences and PyTorch
//! ([`layers`]: Linear, BatchNorm1d, activations, Conv2d image encoder, GRU cell, additive
//! attention, MLP), the papers' models ([`models`]: zhu-rocks' multimodal `Seq2SeqDynamics` and
//! `FeedForwardDynamics`), losses ([`loss`]), optimisers ([`optim`]: Adam and SGD with PyTorch's
//! arithmetic, gradient clipping, step decay), a training loop with checkpoint/resume
//! ([`train`]), safetensors weights with PyTorch's `state_dict` names ([`io`]), and the no-tape
//! inference path the planner uses ([`infer`]: BatchNorm folded, a whole tree of action prefixes
//! evaluated level by level).
//!
//! **Never depends on** another excavo crate, and knows nothing about excavation: its vocabulary
//! is tensors, layers and optimisers.
//!
//! Conventions: the first dimension is the batch; parameters carry their gradient ([`Param`]);
//! `forward_train` returns a cache that `backward` consumes and accumulates gradients from;
//! `forward`/`forward` need no cache (inference).

pub mod error;
mod fastmath;
pub mod infer;
pub mod init;
pub mod io;
pub mod layers;
pub mod loss;
pub mod models;
pub mod module;
mod ops;
pub mod optim;
pub mod tensor;
pub mod train;

#[cfg(test)]
mod gradcheck;

pub use error::{Error, Result};
pub use module::{Buffer, BufferMut, Module, Param};
pub use ops::{num_threads, set_num_threads};
pub use rand::rngs::ChaCha8Rng;
pub use tensor::Tensor;

/// The seeded generator of excavo (same as `excavo_sim::rng_from_seed`).
pub fn rng_from_seed(seed: u64) -> ChaCha8Rng {
    use rand::SeedableRng;
    ChaCha8Rng::seed_from_u64(seed)
}

/// This crate's version (the workspace's).
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
