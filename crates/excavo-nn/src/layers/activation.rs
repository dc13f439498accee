//! Element-wise activations: forward in place, backward from the outputs.

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// An element-wise activation. Backward passes use the activation's *output*, which determines
/// the derivative for all of these but one: LeakyReLU with a negative slope is positive on both
/// sides of 0, so its derivative is taken from the *input*'s sign, as PyTorch's
/// (`x > 0 ? 1 : slope`), and layers keep the input for it
/// ([`Activation::backward_needs_input`]). At `x = ±0` the derivative is PyTorch's: 0 for ReLU,
/// the slope for LeakyReLU.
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

    /// Checks the parameter: LeakyReLU's slope must be finite (any sign).
    pub fn validate(self) -> Result<()> {
        match self {
            Self::LeakyRelu(slope) if !slope.is_finite() => Err(Error::InvalidConfig {
                field: "activation".into(),
                reason: format!("LeakyRelu's slope must be finite, got {slope}"),
            }),
            _ => Ok(()),
        }
    }

    /// Whether [`Activation::backward`] needs the input: only LeakyReLU with a negative slope,
    /// whose output does not tell which side of 0 the input was on.
    pub fn backward_needs_input(self) -> bool {
        matches!(self, Self::LeakyRelu(slope) if slope < 0.0)
    }

    /// Turns `dy` (gradient w.r.t. the output `y`) into the gradient w.r.t. the input, in place.
    /// `x` is the input, which must be given where [`Activation::backward_needs_input`] (and
    /// is otherwise not read).
    ///
    /// # Panics
    /// If the input is needed and `x` is `None`: a layer that forgot to keep it.
    pub fn backward(self, x: Option<&[f32]>, y: &[f32], dy: &mut [f32]) {
        match self {
            Self::Relu => {
                dy.iter_mut().zip(y).for_each(|(d, y)| *d = if *y > 0.0 { *d } else { 0.0 })
            }
            Self::LeakyRelu(slope) => {
                // y > 0 exactly when x > 0 for a slope >= 0; for a negative one only x tells.
                let sign = match x {
                    Some(x) => x,
                    None => {
                        assert!(slope >= 0.0, "LeakyRelu({slope})'s backward needs its input");
                        y
                    }
                };
                dy.iter_mut().zip(sign).for_each(|(d, x)| *d *= if *x > 0.0 { 1.0 } else { slope })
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
            Activation::LEAKY_RELU.backward(None, &y, &mut dy);
            assert_eq!(dy, [0.02], "LeakyReLU at {x:?}");
            let mut y = [x];
            Activation::Relu.forward(&mut y);
            let mut dy = [2.0f32];
            Activation::Relu.backward(None, &y, &mut dy);
            assert_eq!(dy, [0.0], "ReLU at {x:?}");
        }
        let mut dy = [1.0f32, 1.0];
        Activation::LEAKY_RELU.backward(None, &[0.5, -0.005], &mut dy);
        assert_eq!(dy, [1.0, 0.01]);
    }

    /// A negative slope: both sides map to positive outputs, and the derivative follows the
    /// input's sign (torch.nn.functional.leaky_relu(x, -0.5) backward: 1 for x > 0, -0.5 else).
    #[test]
    fn a_negative_slope_takes_its_derivative_from_the_input() {
        let act = Activation::LeakyRelu(-0.5);
        assert!(act.backward_needs_input());
        let x = [2.0f32, -2.0, 0.0];
        let mut y = x;
        act.forward(&mut y);
        assert_eq!(y, [2.0, 1.0, 0.0]);
        let mut dy = [1.0f32; 3];
        act.backward(Some(&x), &y, &mut dy);
        assert_eq!(dy, [1.0, -0.5, -0.5]);
        assert!(Activation::LeakyRelu(f32::NAN).validate().is_err());
        assert!(Activation::LeakyRelu(-3.0).validate().is_ok());
    }
}
