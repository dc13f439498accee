//! Optimisers, gradient clipping and learning-rate schedules.

mod adam;
mod sgd;

pub use adam::{Adam, AdamConfig};
pub use sgd::Sgd;

use crate::module::Module;

/// The global L2 norm of all gradients (accumulated in f64).
pub fn grad_norm(model: &mut dyn Module) -> f32 {
    let mut sq = 0.0f64;
    model.visit_params("", &mut |_, p| {
        sq += p.grad.data().iter().map(|g| f64::from(*g) * f64::from(*g)).sum::<f64>();
    });
    sq.sqrt() as f32
}

/// Scales all gradients so that their global L2 norm is at most `max_norm`
/// (`torch.nn.utils.clip_grad_norm_`); returns the norm before clipping.
pub fn clip_grad_norm(model: &mut dyn Module, max_norm: f32) -> f32 {
    let norm = grad_norm(model);
    let coef = max_norm / (norm + 1e-6);
    if coef < 1.0 {
        model.visit_params("", &mut |_, p| p.grad.data_mut().iter_mut().for_each(|g| *g *= coef));
    }
    norm
}

/// Exponential decay every `step_epochs` epochs: `lr(epoch) = lr0 * gamma^(epoch / step_epochs)`
/// (`torch.optim.lr_scheduler.StepLR`).
pub fn step_lr(lr0: f32, gamma: f32, step_epochs: usize, epoch: usize) -> f32 {
    lr0 * gamma.powi((epoch / step_epochs.max(1)) as i32)
}
