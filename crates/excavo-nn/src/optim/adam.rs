//! Adam with PyTorch's arithmetic (`torch.optim.Adam`, L2 weight decay, not AdamW).

use serde::{Deserialize, Serialize};

use crate::module::Module;

/// Adam's hyper-parameters (PyTorch defaults but the learning rate).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f32,
    /// First-moment decay (0.9).
    pub beta1: f32,
    /// Second-moment decay (0.999).
    pub beta2: f32,
    /// Denominator epsilon (1e-8).
    pub eps: f32,
    /// L2 penalty added to the gradient (0).
    pub weight_decay: f32,
}

impl AdamConfig {
    /// PyTorch's defaults with learning rate `lr`.
    pub fn new(lr: f32) -> Self {
        Self { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.0 }
    }
}

/// Adam's state: step count and the two moments of every parameter, in visiting order.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    /// Hyper-parameters; `lr` may be changed between steps (schedules).
    pub config: AdamConfig,
    /// Steps taken.
    pub step: u64,
    /// First moments.
    pub m: Vec<Vec<f32>>,
    /// Second moments.
    pub v: Vec<Vec<f32>>,
}

impl Adam {
    /// A fresh optimiser.
    pub fn new(config: AdamConfig) -> Self {
        Self { config, step: 0, m: Vec::new(), v: Vec::new() }
    }

    /// One update of every parameter of `model` from its accumulated gradient.
    pub fn step(&mut self, model: &mut dyn Module) {
        self.step += 1;
        let c = self.config;
        let t = self.step as i32;
        let bias1 = 1.0 - c.beta1.powi(t);
        let bias2_sqrt = (1.0 - c.beta2.powi(t)).sqrt();
        let step_size = c.lr / bias1;
        let (m_all, v_all) = (&mut self.m, &mut self.v);
        let mut idx = 0;
        model.visit_params_mut("", &mut |_, p| {
            if m_all.len() <= idx {
                m_all.push(vec![0.0; p.value.numel()]);
                v_all.push(vec![0.0; p.value.numel()]);
            }
            let (m, v) = (&mut m_all[idx], &mut v_all[idx]);
            let grad = p.grad.data();
            for (((w, g), m), v) in p.value.data_mut().iter_mut().zip(grad).zip(m).zip(v) {
                let g = g + c.weight_decay * *w;
                *m = flush_subnormal(*m + (1.0 - c.beta1) * (g - *m));
                *v = flush_subnormal(*v * c.beta2 + (1.0 - c.beta2) * g * g);
                let denom = v.sqrt() / bias2_sqrt + c.eps;
                *w -= step_size * *m / denom;
            }
            idx += 1;
        });
    }
}

/// Moments of parameters whose gradient stays zero (dead ReLU units) decay geometrically into
/// the subnormal range, where every arithmetic operation on them costs ~100x (measured: Adam took
/// 85 % of a DQN run on CartPole). Flushing them to zero changes a step by less than
/// `lr * 1e-38`.
#[inline]
fn flush_subnormal(x: f32) -> f32 {
    if x.abs() < f32::MIN_POSITIVE { 0.0 } else { x }
}
