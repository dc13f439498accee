//! Parameters, buffers, and the `Module` trait that lets optimisers and serialisation walk a model.

use crate::Tensor;

/// A trainable tensor with its accumulated gradient (same shape).
#[derive(Clone, Debug, PartialEq)]
pub struct Param {
    /// The value.
    pub value: Tensor,
    /// The gradient accumulated by backward passes since the last [`Module::zero_grad`].
    pub grad: Tensor,
}

impl Param {
    /// A parameter with a zero gradient.
    pub fn new(value: Tensor) -> Self {
        let grad = Tensor::zeros(value.shape());
        Self { value, grad }
    }
}

/// Non-trainable state a module serialises (BatchNorm's running statistics).
#[derive(Debug)]
pub enum BufferMut<'a> {
    /// An f32 tensor (`running_mean`, `running_var`).
    F32(&'a mut Tensor),
    /// An integer counter (`num_batches_tracked`, stored as int64 like PyTorch).
    I64(&'a mut i64),
}

/// A model or layer: exposes its parameters and buffers under PyTorch `state_dict` names.
pub trait Module {
    /// Visits every trainable parameter, named `prefix` + its name (e.g. `encoder.weight_ih`).
    fn visit_params(&mut self, prefix: &str, f: &mut dyn FnMut(&str, &mut Param));

    /// Visits every buffer; modules without buffers keep this default.
    fn visit_buffers(&mut self, _prefix: &str, _f: &mut dyn FnMut(&str, BufferMut<'_>)) {}

    /// Sets every gradient to zero.
    fn zero_grad(&mut self) {
        self.visit_params("", &mut |_, p| p.grad.fill_zero());
    }

    /// Number of trainable scalars.
    fn num_params(&mut self) -> usize {
        let mut n = 0;
        self.visit_params("", &mut |_, p| n += p.value.numel());
        n
    }
}

/// `prefix` joined with `name` by a dot (no dot when `prefix` is empty).
pub fn join(prefix: &str, name: &str) -> String {
    if prefix.is_empty() { name.to_string() } else { format!("{prefix}.{name}") }
}
