//! Stochastic gradient descent with optional momentum (`torch.optim.SGD`).

use crate::module::Module;

/// SGD with momentum `momentum` (0 = plain) and L2 `weight_decay`.
#[derive(Clone, Debug, PartialEq)]
pub struct Sgd {
    /// Learning rate.
    pub lr: f32,
    /// Momentum factor.
    pub momentum: f32,
    /// L2 penalty.
    pub weight_decay: f32,
    buffers: Vec<Vec<f32>>,
}

impl Sgd {
    /// Plain SGD.
    pub fn new(lr: f32) -> Self {
        Self { lr, momentum: 0.0, weight_decay: 0.0, buffers: Vec::new() }
    }

    /// SGD with momentum (PyTorch: the first step's buffer is the gradient itself).
    pub fn with_momentum(lr: f32, momentum: f32) -> Self {
        Self { momentum, ..Self::new(lr) }
    }

    /// One update from the accumulated gradients.
    pub fn step(&mut self, model: &mut dyn Module) {
        let (lr, mom, wd) = (self.lr, self.momentum, self.weight_decay);
        let buffers = &mut self.buffers;
        let mut idx = 0;
        model.visit_params_mut("", &mut |_, p| {
            let fresh = buffers.len() <= idx;
            if fresh {
                buffers.push(vec![0.0; p.value.numel()]);
            }
            let buf = &mut buffers[idx];
            let grad = p.grad.data();
            for (i, w) in p.value.data_mut().iter_mut().enumerate() {
                let mut g = grad[i] + wd * *w;
                if mom != 0.0 {
                    buf[i] = if fresh { g } else { mom * buf[i] + g };
                    g = buf[i];
                }
                *w -= lr * g;
            }
            idx += 1;
        });
    }
}
