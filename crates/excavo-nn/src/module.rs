//! Parameters, buffers, and the `Module` trait that lets optimisers and serialisation walk a model.
//!
//! A module is walked read-only ([`Module::visit_params`], [`Module::visit_buffers`]: saving,
//! counting, `state_dict`, gradient norms) or mutably ([`Module::visit_params_mut`],
//! [`Module::visit_buffers_mut`]: optimisers, loading, zeroing gradients), always in the same
//! order and under PyTorch's `state_dict` names. The [`module!`](crate::module!) macro writes
//! all four walks from one list of a type's parts, so they can never disagree.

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

/// Non-trainable state a module serialises (BatchNorm's running statistics), read-only.
#[derive(Clone, Copy, Debug)]
pub enum Buffer<'a> {
    /// An f32 tensor (`running_mean`, `running_var`).
    F32(&'a Tensor),
    /// An integer counter (`num_batches_tracked`, stored as int64 like PyTorch).
    I64(&'a i64),
}

/// Non-trainable state a module serialises, mutably (loading).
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
    fn visit_params(&self, prefix: &str, f: &mut dyn FnMut(&str, &Param));

    /// Visits every trainable parameter mutably, in the order of [`Module::visit_params`].
    fn visit_params_mut(&mut self, prefix: &str, f: &mut dyn FnMut(&str, &mut Param));

    /// Visits every buffer; modules without buffers keep this default.
    fn visit_buffers(&self, _prefix: &str, _f: &mut dyn FnMut(&str, Buffer<'_>)) {}

    /// Visits every buffer mutably, in the order of [`Module::visit_buffers`].
    fn visit_buffers_mut(&mut self, _prefix: &str, _f: &mut dyn FnMut(&str, BufferMut<'_>)) {}

    /// Sets every gradient to zero.
    fn zero_grad(&mut self) {
        self.visit_params_mut("", &mut |_, p| p.grad.fill_zero());
    }

    /// Number of trainable scalars.
    fn num_params(&self) -> usize {
        let mut n = 0;
        self.visit_params("", &mut |_, p| n += p.value.numel());
        n
    }
}

/// `prefix` joined with `name` by a dot (no dot when `prefix` is empty).
pub fn join(prefix: &str, name: &str) -> String {
    if prefix.is_empty() { name.to_string() } else { format!("{prefix}.{name}") }
}

/// Implements [`Module`] for a type from one list of its parts, in `state_dict` order:
///
/// ```text
/// module!(Dense {
///     child "linear" => linear,      // a Module field
///     opt_child "bn" => bn,          // an Option<impl Module>
///     children "convs" => convs,     // a Vec<impl Module>: convs.0, convs.1, ...
///     param "weight" => weight,      // a Param
///     opt_param "bias" => bias,      // an Option<Param>
///     f32_buffer "running_mean" => running_mean,   // a Tensor buffer
///     i64_buffer "num_batches_tracked" => count,   // an i64 buffer
///     param "weight_ih_l0" => cell.weight_ih,      // a field of a field
/// });
/// ```
#[macro_export]
macro_rules! module {
    ($ty:ty { $($kind:ident $name:literal => $($field:ident).+),* $(,)? }) => {
        impl $crate::Module for $ty {
            fn visit_params(
                &self,
                prefix: &str,
                f: &mut dyn FnMut(&str, &$crate::Param),
            ) {
                $( $crate::module!(@params $kind, self.$($field).+, prefix, $name, f, visit_params, ref); )*
            }

            fn visit_params_mut(
                &mut self,
                prefix: &str,
                f: &mut dyn FnMut(&str, &mut $crate::Param),
            ) {
                $( $crate::module!(@params $kind, self.$($field).+, prefix, $name, f, visit_params_mut, mut); )*
            }

            fn visit_buffers(
                &self,
                prefix: &str,
                f: &mut dyn FnMut(&str, $crate::module::Buffer<'_>),
            ) {
                let _ = (prefix, &f); // unused by modules without buffers
                $( $crate::module!(@buffers $kind, self.$($field).+, prefix, $name, f, visit_buffers, Buffer, ref); )*
            }

            fn visit_buffers_mut(
                &mut self,
                prefix: &str,
                f: &mut dyn FnMut(&str, $crate::module::BufferMut<'_>),
            ) {
                let _ = (prefix, &f); // unused by modules without buffers
                $( $crate::module!(@buffers $kind, self.$($field).+, prefix, $name, f, visit_buffers_mut, BufferMut, mut); )*
            }
        }
    };
    // Parameters.
    (@params param, $e:expr, $prefix:ident, $name:literal, $f:ident, $visit:ident, ref) => {
        $f(&$crate::module::join($prefix, $name), &$e)
    };
    (@params param, $e:expr, $prefix:ident, $name:literal, $f:ident, $visit:ident, mut) => {
        $f(&$crate::module::join($prefix, $name), &mut $e)
    };
    (@params opt_param, $e:expr, $prefix:ident, $name:literal, $f:ident, $visit:ident, ref) => {
        if let Some(p) = &$e { $f(&$crate::module::join($prefix, $name), p) }
    };
    (@params opt_param, $e:expr, $prefix:ident, $name:literal, $f:ident, $visit:ident, mut) => {
        if let Some(p) = &mut $e { $f(&$crate::module::join($prefix, $name), p) }
    };
    (@params child, $e:expr, $prefix:ident, $name:literal, $f:ident, $visit:ident, $m:ident) => {
        $crate::Module::$visit($crate::module!(@borrow $m, $e), &$crate::module::join($prefix, $name), $f)
    };
    (@params opt_child, $e:expr, $prefix:ident, $name:literal, $f:ident, $visit:ident, ref) => {
        if let Some(c) = &$e { $crate::Module::$visit(c, &$crate::module::join($prefix, $name), $f) }
    };
    (@params opt_child, $e:expr, $prefix:ident, $name:literal, $f:ident, $visit:ident, mut) => {
        if let Some(c) = &mut $e { $crate::Module::$visit(c, &$crate::module::join($prefix, $name), $f) }
    };
    (@params children, $e:expr, $prefix:ident, $name:literal, $f:ident, $visit:ident, ref) => {
        for (i, c) in $e.iter().enumerate() {
            $crate::Module::$visit(c, &$crate::module::join($prefix, &format!("{}.{i}", $name)), $f)
        }
    };
    (@params children, $e:expr, $prefix:ident, $name:literal, $f:ident, $visit:ident, mut) => {
        for (i, c) in $e.iter_mut().enumerate() {
            $crate::Module::$visit(c, &$crate::module::join($prefix, &format!("{}.{i}", $name)), $f)
        }
    };
    (@params $buffer:ident, $e:expr, $prefix:ident, $name:literal, $f:ident, $visit:ident, $m:ident) => {};
    // Buffers.
    (@buffers f32_buffer, $e:expr, $prefix:ident, $name:literal, $f:ident, $visit:ident, $B:ident, $m:ident) => {
        $f(&$crate::module::join($prefix, $name), $crate::module::$B::F32($crate::module!(@borrow $m, $e)))
    };
    (@buffers i64_buffer, $e:expr, $prefix:ident, $name:literal, $f:ident, $visit:ident, $B:ident, $m:ident) => {
        $f(&$crate::module::join($prefix, $name), $crate::module::$B::I64($crate::module!(@borrow $m, $e)))
    };
    (@buffers param, $e:expr, $prefix:ident, $name:literal, $f:ident, $visit:ident, $B:ident, $m:ident) => {};
    (@buffers opt_param, $e:expr, $prefix:ident, $name:literal, $f:ident, $visit:ident, $B:ident, $m:ident) => {};
    (@buffers $kind:ident, $e:expr, $prefix:ident, $name:literal, $f:ident, $visit:ident, $B:ident, $m:ident) => {
        $crate::module!(@params $kind, $e, $prefix, $name, $f, $visit, $m)
    };
    (@borrow ref, $e:expr) => { &$e };
    (@borrow mut, $e:expr) => { &mut $e };
}
