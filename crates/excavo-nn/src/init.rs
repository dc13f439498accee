//! Initialisation as PyTorch does it, drawn from excavo's seeded generator.
//!
//! The distributions match PyTorch's defaults (`nn.Linear`: Kaiming-uniform with a = sqrt(5),
//! i.e. U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for weight and bias; `nn.GRUCell`:
//! U(-1/sqrt(hidden), 1/sqrt(hidden)) for everything; `nn.Conv2d` like Linear with
//! fan_in = in_channels x kernel area). The numbers differ from PyTorch's, whose generator is
//! not ours; weights move between the two through safetensors instead.

use rand::RngExt;

use crate::{ChaCha8Rng, Tensor};

/// A tensor of `shape` with elements drawn from U(-bound, bound).
pub fn uniform(shape: &[usize], bound: f32, rng: &mut ChaCha8Rng) -> Tensor {
    let n: usize = shape.iter().product();
    let data = (0..n).map(|_| rng.random_range(-bound..=bound)).collect();
    Tensor::from_vec(shape, data).unwrap_or_else(|_| Tensor::zeros(shape))
}

/// PyTorch's default bound for a layer with `fan_in` inputs: 1/sqrt(fan_in).
pub fn fan_in_bound(fan_in: usize) -> f32 {
    1.0 / (fan_in.max(1) as f32).sqrt()
}
