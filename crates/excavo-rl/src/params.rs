//! Flat parameter vectors over an excavo-nn [`Module`], in its `visit_params` order (the same as `visit_params_mut`'s): what
//! Polyak averaging, conjugate gradient and line searches work on.

use excavo_nn::Module;
use excavo_nn::layers::{Linear, Mlp};
use rand_distr::{Distribution, StandardNormal};

use crate::ChaCha8Rng;

/// All parameter values, concatenated.
pub fn values(model: &dyn Module) -> Vec<f32> {
    let mut out = Vec::new();
    model.visit_params("", &mut |_, p| out.extend_from_slice(p.value.data()));
    out
}

/// All accumulated gradients, concatenated.
pub fn grads(model: &dyn Module) -> Vec<f32> {
    let mut out = Vec::new();
    model.visit_params("", &mut |_, p| out.extend_from_slice(p.grad.data()));
    out
}

/// Sets every parameter from `flat` (as produced by [`values`]).
pub fn set_values(model: &mut dyn Module, flat: &[f32]) {
    let mut offset = 0;
    model.visit_params_mut("", &mut |_, p| {
        let n = p.value.numel();
        p.value.data_mut().copy_from_slice(&flat[offset..offset + n]);
        offset += n;
    });
    debug_assert_eq!(offset, flat.len());
}

/// Polyak averaging `target = tau * source + (1 - tau) * target` (stable-baselines3's
/// `polyak_update`).
pub fn polyak(target: &mut dyn Module, source: &dyn Module, tau: f32) {
    let src = values(source);
    let mut offset = 0;
    target.visit_params_mut("", &mut |_, p| {
        for t in p.value.data_mut() {
            *t = tau * src[offset] + (1.0 - tau) * *t;
            offset += 1;
        }
    });
}

/// Orthogonal initialisation (`torch.nn.init.orthogonal_` in distribution, with zero bias), as
/// stable-baselines3 initialises its policy and value networks: rows (or columns, whichever are
/// fewer) of a Gaussian matrix orthonormalised by modified Gram-Schmidt, times `gain`.
pub fn orthogonal_init(layer: &mut Linear, gain: f32, rng: &mut ChaCha8Rng) {
    let (rows, cols) = (layer.d_out(), layer.d_in());
    let mut w: Vec<f64> = (0..rows * cols).map(|_| StandardNormal.sample(rng)).collect();
    // Orthonormalise the shorter dimension's vectors: rows when rows <= cols, else columns.
    let (n_vec, len, stride_vec, stride_el) =
        if rows <= cols { (rows, cols, cols, 1) } else { (cols, rows, 1, cols) };
    for i in 0..n_vec {
        for j in 0..i {
            let dot: f64 = (0..len)
                .map(|k| w[i * stride_vec + k * stride_el] * w[j * stride_vec + k * stride_el])
                .sum();
            for k in 0..len {
                w[i * stride_vec + k * stride_el] -= dot * w[j * stride_vec + k * stride_el];
            }
        }
        let norm = (0..len).map(|k| w[i * stride_vec + k * stride_el].powi(2)).sum::<f64>().sqrt();
        for k in 0..len {
            w[i * stride_vec + k * stride_el] /= norm.max(1e-12);
        }
    }
    for (dst, src) in layer.weight.value.data_mut().iter_mut().zip(&w) {
        *dst = gain * *src as f32;
    }
    if let Some(b) = &mut layer.bias {
        b.value.fill_zero();
    }
}

/// stable-baselines3's `ortho_init` of an MLP: hidden layers with gain sqrt(2), the output layer
/// with `output_gain` (0.01 for a policy's action mean, 1 for a value).
pub fn orthogonal_mlp(mlp: &mut Mlp, output_gain: f32, rng: &mut ChaCha8Rng) {
    for layer in &mut mlp.layers {
        orthogonal_init(&mut layer.linear, std::f32::consts::SQRT_2, rng);
    }
    orthogonal_init(&mut mlp.out, output_gain, rng);
}

#[cfg(test)]
mod tests {
    use excavo_nn::layers::LinearConfig;

    use super::*;
    use crate::rng_from_seed;

    #[test]
    fn orthogonal_rows_are_orthonormal() {
        let mut rng = rng_from_seed(1);
        for (o, i) in [(3, 8), (8, 3)] {
            let mut l = LinearConfig::new(i, o).init(&mut rng);
            orthogonal_init(&mut l, 2.0, &mut rng);
            let w = l.weight.value.data();
            // W W^T = 4 I (rows) or W^T W = 4 I (columns).
            let (n, m) = if o <= i { (o, i) } else { (i, o) };
            for a in 0..n {
                for b in 0..n {
                    let dot: f32 = (0..m)
                        .map(|k| {
                            if o <= i {
                                w[a * i + k] * w[b * i + k]
                            } else {
                                w[k * i + a] * w[k * i + b]
                            }
                        })
                        .sum();
                    let want = if a == b { 4.0 } else { 0.0 };
                    assert!((dot - want).abs() < 1e-4, "{o}x{i} ({a},{b}): {dot}");
                }
            }
        }
    }

    #[test]
    fn polyak_moves_by_tau() {
        let mut rng = rng_from_seed(2);
        let mut a = LinearConfig::new(2, 2).init(&mut rng);
        let b = LinearConfig::new(2, 2).init(&mut rng);
        let (va, vb) = (values(&a), values(&b));
        polyak(&mut a, &b, 0.25);
        for ((x, y), z) in values(&a).iter().zip(&va).zip(&vb) {
            assert!((x - (0.25 * z + 0.75 * y)).abs() < 1e-7);
        }
    }
}
