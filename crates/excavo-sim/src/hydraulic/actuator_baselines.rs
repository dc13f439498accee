//! The baselines the learned actuator model must beat, on the same held-out rows: the identity
//! (the velocity does not change: the paper's Table II) and ridge regression on the same 186
//! normalised features (a linear model is already much better than the identity, so the MLP has
//! to earn its place against it).

use serde::{Deserialize, Serialize};

use super::actuator_data::{FEATURES, Normalisation, Rows, TARGETS};
use crate::{Error, Result};

/// Root-mean-square error per joint, in the targets' units (velocity change per 0.01 s).
pub type JointRmse = [f64; TARGETS];

/// RMSE of `predict` on `rows`, both in normalised target units, mapped back to physical units
/// with `targets`.
pub fn rmse(
    rows: &Rows,
    targets: &Normalisation,
    mut predict: impl FnMut(&[f32], &mut [f32]),
) -> JointRmse {
    let mut sq = [0.0f64; TARGETS];
    let mut out = [0.0f32; TARGETS];
    for (x, y) in rows.inputs.chunks_exact(FEATURES).zip(rows.targets.chunks_exact(TARGETS)) {
        predict(x, &mut out);
        for j in 0..TARGETS {
            let e = f64::from(out[j] - y[j]) * f64::from(targets.std[j]);
            sq[j] += e * e;
        }
    }
    let n = rows.len().max(1) as f64;
    sq.map(|s| (s / n).sqrt())
}

/// The identity baseline: a velocity change of zero (in normalised units, `-mean / std`).
pub fn identity_rmse(rows: &Rows, targets: &Normalisation) -> JointRmse {
    let zero: Vec<f32> = (0..TARGETS).map(|j| -targets.mean[j] / targets.std[j]).collect();
    rmse(rows, targets, |_, out| out.copy_from_slice(&zero))
}

/// A linear model `y = W x + b` on the normalised features, fitted by ridge regression.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ridge {
    /// `TARGETS x FEATURES` weights, row-major.
    pub weights: Vec<f64>,
    /// Intercepts.
    pub bias: [f64; TARGETS],
    /// The L2 penalty it was fitted with (the intercept is not penalised).
    pub lambda: f64,
}

impl Ridge {
    /// Fits `(X^T X + lambda n I) w = X^T y` per target on `rows` (inputs centred by the
    /// normalisation, so the intercept is the targets' mean), in f64 by Cholesky.
    pub fn fit(rows: &Rows, lambda: f64) -> Result<Self> {
        if !(lambda.is_finite() && lambda > 0.0) {
            return Err(Error::invalid_config(
                "ridge.lambda",
                format!("must be > 0, got {lambda}"),
            ));
        }
        let n = rows.len();
        if n <= FEATURES {
            return Err(Error::invalid_config(
                "ridge",
                format!("{n} training rows for {FEATURES} features"),
            ));
        }
        let d = FEATURES + 1;
        let mut gram = vec![0.0f64; d * d];
        let mut xty = vec![0.0f64; d * TARGETS];
        let mut x = vec![0.0f64; d];
        for (xs, ys) in rows.inputs.chunks_exact(FEATURES).zip(rows.targets.chunks_exact(TARGETS)) {
            for (a, v) in x.iter_mut().zip(xs) {
                *a = f64::from(*v);
            }
            x[FEATURES] = 1.0;
            for i in 0..d {
                let xi = x[i];
                for k in 0..=i {
                    gram[i * d + k] += xi * x[k];
                }
                for (j, y) in ys.iter().enumerate() {
                    xty[j * d + i] += xi * f64::from(*y);
                }
            }
        }
        for i in 0..FEATURES {
            gram[i * d + i] += lambda * n as f64;
        }
        let l = cholesky(&mut gram, d).ok_or_else(|| {
            Error::invalid_config("ridge", "the regularised Gram matrix is not positive definite")
        })?;
        let mut weights = vec![0.0; TARGETS * FEATURES];
        let mut bias = [0.0; TARGETS];
        for j in 0..TARGETS {
            let w = solve(l, d, &xty[j * d..(j + 1) * d]);
            weights[j * FEATURES..(j + 1) * FEATURES].copy_from_slice(&w[..FEATURES]);
            bias[j] = w[FEATURES];
        }
        Ok(Self { weights, bias, lambda })
    }

    /// Predicts the normalised targets of one normalised input row.
    pub fn predict(&self, x: &[f32], out: &mut [f32]) {
        for (j, o) in out.iter_mut().enumerate().take(TARGETS) {
            let w = &self.weights[j * FEATURES..(j + 1) * FEATURES];
            let dot: f64 = w.iter().zip(x).map(|(w, x)| w * f64::from(*x)).sum();
            *o = (dot + self.bias[j]) as f32;
        }
    }
}

/// In-place Cholesky of the lower triangle of the `d x d` row-major `a`; `None` unless
/// positive definite.
fn cholesky(a: &mut [f64], d: usize) -> Option<&[f64]> {
    for j in 0..d {
        let mut s = a[j * d + j];
        for k in 0..j {
            s -= a[j * d + k] * a[j * d + k];
        }
        if !(s > 0.0 && s.is_finite()) {
            return None;
        }
        let diag = s.sqrt();
        a[j * d + j] = diag;
        for i in j + 1..d {
            let mut s = a[i * d + j];
            for k in 0..j {
                s -= a[i * d + k] * a[j * d + k];
            }
            a[i * d + j] = s / diag;
        }
    }
    Some(a)
}

/// Solves `L L^T w = b` with the factor from [`cholesky`].
fn solve(l: &[f64], d: usize, b: &[f64]) -> Vec<f64> {
    let mut y = b.to_vec();
    for i in 0..d {
        for k in 0..i {
            y[i] -= l[i * d + k] * y[k];
        }
        y[i] /= l[i * d + i];
    }
    for i in (0..d).rev() {
        for k in i + 1..d {
            y[i] -= l[k * d + i] * y[k];
        }
        y[i] /= l[i * d + i];
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rows whose targets are one known linear function (the same for every seed) of random
    /// inputs drawn from `seed`, plus a little noise.
    fn linear_rows(n: usize, seed: u64) -> (Rows, Vec<f64>) {
        use rand::RngExt;
        let mut rng = crate::rng_from_seed(0);
        let truth: Vec<f64> = (0..TARGETS * FEATURES).map(|_| rng.random::<f64>() - 0.5).collect();
        let mut rng = crate::rng_from_seed(seed);
        let mut rows = Rows::default();
        for i in 0..n {
            let x: Vec<f32> = (0..FEATURES).map(|_| rng.random::<f32>() * 2.0 - 1.0).collect();
            for j in 0..TARGETS {
                let w = &truth[j * FEATURES..(j + 1) * FEATURES];
                let y: f64 = w.iter().zip(&x).map(|(w, x)| w * f64::from(*x)).sum::<f64>()
                    + 0.25 * j as f64
                    + 1e-3 * (rng.random::<f64>() - 0.5);
                rows.targets.push(y as f32);
            }
            rows.inputs.extend_from_slice(&x);
            rows.time_s.push(i as f64 * 0.01);
        }
        (rows, truth)
    }

    #[test]
    fn ridge_recovers_a_linear_map_and_beats_the_identity() {
        let (train, truth) = linear_rows(2000, 1);
        let (test, _) = linear_rows(500, 2);
        let model = Ridge::fit(&train, 1e-8).unwrap();
        let worst =
            model.weights.iter().zip(&truth).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(worst < 1e-3, "largest weight error {worst}");
        assert!((model.bias[2] - 0.5).abs() < 1e-3, "{:?}", model.bias);
        let unit = Normalisation { mean: vec![0.0; TARGETS], std: vec![2.0; TARGETS] };
        let fitted = rmse(&test, &unit, |x, out| model.predict(x, out));
        let identity = identity_rmse(&test, &unit);
        for j in 0..TARGETS {
            assert!(fitted[j] < 2e-3, "joint {j}: {}", fitted[j]);
            assert!(identity[j] > 100.0 * fitted[j], "joint {j}: {} vs {}", identity[j], fitted[j]);
        }
        // A large penalty shrinks the weights towards zero.
        let shrunk = Ridge::fit(&train, 10.0).unwrap();
        let norm = |m: &Ridge| m.weights.iter().map(|w| w * w).sum::<f64>();
        assert!(norm(&shrunk) < 0.1 * norm(&model));
    }

    #[test]
    fn bad_fits_are_errors() {
        let (rows, _) = linear_rows(100, 3);
        assert!(Ridge::fit(&rows, 1e-3).unwrap_err().to_string().contains("training rows"));
        let (rows, _) = linear_rows(300, 3);
        assert!(Ridge::fit(&rows, 0.0).is_err());
        assert!(Ridge::fit(&rows, f64::NAN).is_err());
    }

    #[test]
    fn the_identity_rmse_is_the_targets_root_mean_square() {
        let rows = Rows {
            inputs: vec![0.0; 2 * FEATURES],
            // Normalised targets; physical = 3 z + 1.
            targets: vec![1.0, 0.0, -1.0, 2.0, -1.0, 0.0, 1.0, 0.0],
            still: vec![0.0; 2 * TARGETS],
            time_s: vec![0.0, 0.01],
        };
        let stats = Normalisation { mean: vec![1.0; TARGETS], std: vec![3.0; TARGETS] };
        let r = identity_rmse(&rows, &stats);
        // Physical targets of joint 0: 4 and -2 -> sqrt((16 + 4) / 2).
        assert!((r[0] - 10f64.sqrt()).abs() < 1e-6, "{r:?}");
        assert!((r[1] - 1.0).abs() < 1e-6, "both 1");
    }
}
