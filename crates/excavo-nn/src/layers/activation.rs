//! Element-wise activations: forward in place, backward from the outputs.

use serde::{Deserialize, Serialize};

/// An element-wise activation. Backward passes use the activation's *output*, which determines
/// the derivative for all of these (for ReLU-like ones because the slope is positive: `y > 0`
/// exactly when `x > 0`). At `x = ±0` the derivative is PyTorch's: 0 for ReLU, the slope for
/// LeakyReLU (its backward is `x > 0 ? 1 : slope`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Activation {
    /// `max(0, x)`.
    Relu,
    /// `x` for x > 0, `slope * x` otherwise (PyTorch's default slope 0.01).
    LeakyRelu(f32),
    /// `tanh(x)`.
    Tanh,
    /// `1 / (1 + exp(-x))`.
    Sigmoid,
    /// `x`.
    Identity,
}

impl Activation {
    /// Leaky ReLU with PyTorch's default slope 0.01.
    pub const LEAKY_RELU: Activation = Activation::LeakyRelu(0.01);

    /// Applies the activation in place. (The ReLU-like arms are written as selects, not
    /// branches, so the loops vectorise.)
    pub fn forward(self, x: &mut [f32]) {
        match self {
            Self::Relu => x.iter_mut().for_each(|v| *v = v.max(0.0)),
            Self::LeakyRelu(slope) => {
                x.iter_mut().for_each(|v| *v *= if *v < 0.0 { slope } else { 1.0 })
            }
            // The vectorisable forms: libm's tanhf was two thirds of a TRPO run's time.
            Self::Tanh => x.iter_mut().for_each(|v| *v = crate::fastmath::tanh(*v)),
            Self::Sigmoid => x.iter_mut().for_each(|v| *v = crate::fastmath::sigmoid(*v)),
            Self::Identity => {}
        }
    }

    /// Turns `dy` (gradient w.r.t. the output `y`) into the gradient w.r.t. the input, in place.
    pub fn backward(self, y: &[f32], dy: &mut [f32]) {
        match self {
            Self::Relu => {
                dy.iter_mut().zip(y).for_each(|(d, y)| *d = if *y > 0.0 { *d } else { 0.0 })
            }
            Self::LeakyRelu(slope) => {
                dy.iter_mut().zip(y).for_each(|(d, y)| *d *= if *y > 0.0 { 1.0 } else { slope })
            }
            Self::Tanh => dy.iter_mut().zip(y).for_each(|(d, y)| *d *= 1.0 - y * y),
            Self::Sigmoid => dy.iter_mut().zip(y).for_each(|(d, y)| *d *= y * (1.0 - y)),
            Self::Identity => {}
        }
    }
}

/// The logistic function.
#[inline]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_derivative_at_zero_is_pytorchs() {
        // torch: leaky_relu backward is grad * (x > 0 ? 1 : slope); relu's is grad * (y > 0).
        for x in [0.0f32, -0.0] {
            let mut y = [x];
            Activation::LEAKY_RELU.forward(&mut y);
            let mut dy = [2.0f32];
            Activation::LEAKY_RELU.backward(&y, &mut dy);
            assert_eq!(dy, [0.02], "LeakyReLU at {x:?}");
            let mut y = [x];
            Activation::Relu.forward(&mut y);
            let mut dy = [2.0f32];
            Activation::Relu.backward(&y, &mut dy);
            assert_eq!(dy, [0.0], "ReLU at {x:?}");
        }
        let mut dy = [1.0f32, 1.0];
        Activation::LEAKY_RELU.backward(&[0.5, -0.005], &mut dy);
        assert_eq!(dy, [1.0, 0.01]);
    }
}
