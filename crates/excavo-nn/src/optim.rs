//! Optimisers, gradient clipping and learning-rate schedules.

mod adam;
mod sgd;

pub use adam::{Adam, AdamConfig, AdamState, Moments};
pub use sgd::Sgd;

use crate::module::Module;

/// The global L2 norm of all gradients (f32 partial sums in eight lanes, gathered in f64 every
/// 1,024 values: vectorised, and still more exact than PyTorch's f32 norm).
pub fn grad_norm(model: &dyn Module) -> f32 {
    let mut sq = 0.0f64;
    model.visit_params("", &mut |_, p| sq += sum_of_squares(p.grad.data()));
    sq.sqrt() as f32
}

fn sum_of_squares(x: &[f32]) -> f64 {
    let mut total = 0.0f64;
    for chunk in x.chunks(1024) {
        let mut lanes = [0.0f32; 8];
        let mut eights = chunk.chunks_exact(8);
        for c in &mut eights {
            for (l, v) in lanes.iter_mut().zip(c) {
                *l += v * v;
            }
        }
        let rest: f32 = eights.remainder().iter().map(|v| v * v).sum();
        total += lanes.iter().map(|l| f64::from(*l)).sum::<f64>() + f64::from(rest);
    }
    total
}

/// Scales all gradients so that their global L2 norm is at most `max_norm`
/// (`torch.nn.utils.clip_grad_norm_`); returns the norm before clipping.
pub fn clip_grad_norm(model: &mut dyn Module, max_norm: f32) -> f32 {
    let norm = grad_norm(model);
    let coef = max_norm / (norm + 1e-6);
    if coef < 1.0 {
        model.visit_params_mut("", &mut |_, p| {
            p.grad.data_mut().iter_mut().for_each(|g| *g *= coef)
        });
    }
    norm
}

/// Exponential decay every `step_epochs` epochs: `lr(epoch) = lr0 * gamma^(epoch / step_epochs)`
/// (`torch.optim.lr_scheduler.StepLR`).
pub fn step_lr(lr0: f64, gamma: f64, step_epochs: usize, epoch: usize) -> f64 {
    lr0 * gamma.powi((epoch / step_epochs.max(1)) as i32)
}
