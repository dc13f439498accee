//! Losses: each returns the mean loss and its gradient w.r.t. the prediction.
//!
//! Reductions follow PyTorch's `reduction="mean"`: the sum over all elements divided by their
//! count. Sums are accumulated in f64.

use crate::{Result, Tensor, error::check_shape};

/// Mean squared error `mean((pred - target)^2)` and its gradient.
pub fn mse(pred: &Tensor, target: &Tensor) -> Result<(f32, Tensor)> {
    let w = vec![1.0; pred.cols().max(1)];
    weighted_mse(pred, target, &w)
}

/// Per-dimension weighted MSE `mean(w_d (pred - target)^2)` over rows and the `D = w.len()`
/// columns (zhu-rocks' loss (1) with w = 10 on pose, 1 on wrench); `pred: [N, D]`.
pub fn weighted_mse(pred: &Tensor, target: &Tensor, weights: &[f32]) -> Result<(f32, Tensor)> {
    check_shape("loss target", pred.shape(), target.shape())?;
    check_shape("loss weights", &[pred.cols()], &[weights.len()])?;
    let n = pred.numel().max(1) as f64;
    let mut grad = Tensor::zeros(pred.shape());
    let mut sum = 0.0f64;
    let d = weights.len().max(1);
    for (i, ((p, t), g)) in pred.data().iter().zip(target.data()).zip(grad.data_mut()).enumerate() {
        let w = weights[i % d];
        let e = p - t;
        sum += f64::from(w) * f64::from(e) * f64::from(e);
        *g = (2.0 * f64::from(w) * f64::from(e) / n) as f32;
    }
    Ok(((sum / n) as f32, grad))
}

/// Binary cross-entropy on logits (PyTorch `BCEWithLogitsLoss`, mean over elements):
/// `mean(max(z, 0) - z y + ln(1 + exp(-|z|)))`, stable for any logit, and its gradient
/// `(sigmoid(z) - y) / n`. Targets are probabilities in [0, 1].
pub fn bce_with_logits(logits: &Tensor, target: &Tensor) -> Result<(f32, Tensor)> {
    check_shape("loss target", logits.shape(), target.shape())?;
    let n = logits.numel().max(1) as f64;
    let mut grad = Tensor::zeros(logits.shape());
    let mut sum = 0.0f64;
    for ((z, y), g) in logits.data().iter().zip(target.data()).zip(grad.data_mut()) {
        let (z, y) = (f64::from(*z), f64::from(*y));
        sum += z.max(0.0) - z * y + (-z.abs()).exp().ln_1p();
        *g = ((1.0 / (1.0 + (-z).exp()) - y) / n) as f32;
    }
    Ok(((sum / n) as f32, grad))
}

/// Huber loss with threshold `delta` (PyTorch `HuberLoss`), mean over elements.
pub fn huber(pred: &Tensor, target: &Tensor, delta: f32) -> Result<(f32, Tensor)> {
    check_shape("loss target", pred.shape(), target.shape())?;
    let n = pred.numel().max(1) as f64;
    let mut grad = Tensor::zeros(pred.shape());
    let mut sum = 0.0f64;
    for ((p, t), g) in pred.data().iter().zip(target.data()).zip(grad.data_mut()) {
        let e = f64::from(p - t);
        let d = f64::from(delta);
        if e.abs() <= d {
            sum += 0.5 * e * e;
            *g = (e / n) as f32;
        } else {
            sum += d * (e.abs() - 0.5 * d);
            *g = (d * e.signum() / n) as f32;
        }
    }
    Ok(((sum / n) as f32, grad))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bce_with_logits_matches_its_definition_and_stays_finite() {
        // ln 2 at z = 0 whatever y; -ln(sigmoid(2)) for y = 1 at z = 2.
        let z = Tensor::from_vec(&[1, 3], vec![0.0, 2.0, -80.0]).unwrap();
        let y = Tensor::from_vec(&[1, 3], vec![0.3, 1.0, 1.0]).unwrap();
        let (v, g) = bce_with_logits(&z, &y).unwrap();
        let sig2 = 1.0 / (1.0 + (-2.0f64).exp());
        let expected = (std::f64::consts::LN_2 - sig2.ln() + 80.0) / 3.0;
        assert!((f64::from(v) - expected).abs() < 1e-4, "{v} against {expected}");
        assert!((f64::from(g.data()[0]) - (0.5 - 0.3) / 3.0).abs() < 1e-7);
        assert!((f64::from(g.data()[2]) + 1.0 / 3.0).abs() < 1e-7, "saturated, not NaN");
    }
}
