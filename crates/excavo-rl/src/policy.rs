//! A diagonal-Gaussian policy: an MLP for the action mean and a state-independent log standard
//! deviation, with the quantities TRPO needs computed exactly (no tape): log-probabilities, the
//! surrogate objective's gradient, the mean KL divergence, and Fisher-vector products.
//!
//! Flat parameter vectors are the mean network's parameters (in `visit_params` order) followed
//! by the log standard deviations.

use excavo_nn::layers::{Activation, Mlp, MlpCache, MlpConfig};
use excavo_nn::{Module, Tensor};
use rand_distr::{Distribution, StandardNormal};

use crate::{ChaCha8Rng, Error, Result, params};

const LN_2PI: f64 = 1.837_877_066_409_345_3;

/// `pi(a | s) = N(mean(s), diag(exp(log_std))^2)`.
#[derive(Clone, Debug)]
pub struct GaussianPolicy {
    /// The mean network.
    pub mean: Mlp,
    /// Log standard deviation per action component.
    pub log_std: Vec<f32>,
}

impl GaussianPolicy {
    /// A policy with `hidden` layers of `activation`, orthogonally initialised as
    /// stable-baselines3 does when `orthogonal` (gain sqrt(2) hidden, 0.01 output), with every
    /// log standard deviation `log_std_init`.
    pub fn new(
        obs_dim: usize,
        act_dim: usize,
        hidden: &[usize],
        activation: Activation,
        log_std_init: f32,
        orthogonal: bool,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        let config = MlpConfig { activation, ..MlpConfig::relu(obs_dim, hidden, act_dim) };
        let mut mean = config.init(rng)?;
        if orthogonal {
            params::orthogonal_mlp(&mut mean, 0.01, rng);
        }
        Ok(Self { mean, log_std: vec![log_std_init; act_dim] })
    }

    /// Action dimension.
    pub fn act_dim(&self) -> usize {
        self.log_std.len()
    }

    /// Number of scalars in the flat vector.
    pub fn n_params(&self) -> usize {
        self.mean.num_params() + self.log_std.len()
    }

    /// The flat parameter vector.
    pub fn flat(&self) -> Vec<f32> {
        let mut v = params::values(&self.mean);
        v.extend_from_slice(&self.log_std);
        v
    }

    /// Sets the parameters from a flat vector.
    pub fn set_flat(&mut self, flat: &[f32]) {
        let n = flat.len() - self.log_std.len();
        params::set_values(&mut self.mean, &flat[..n]);
        self.log_std.copy_from_slice(&flat[n..]);
    }

    /// Means of a batch of observations `[n, obs_dim]`.
    pub fn means(&self, obs: &Tensor) -> Result<Tensor> {
        Ok(self.mean.forward(obs)?)
    }

    /// Samples an action for one observation; returns it with its log-probability.
    pub fn sample(&self, obs: &[f32], rng: &mut ChaCha8Rng) -> Result<(Vec<f32>, f64)> {
        let eps: Vec<f32> = (0..self.act_dim()).map(|_| StandardNormal.sample(rng)).collect();
        self.sample_with(obs, &eps)
    }

    /// The action `mean + std * eps` for one observation and standard-normal noise `eps` drawn
    /// by the caller (who may hold it over several steps); returns it with its log-probability.
    pub fn sample_with(&self, obs: &[f32], eps: &[f32]) -> Result<(Vec<f32>, f64)> {
        let (action, logp) =
            self.sample_rows(&Tensor::from_vec(&[1, obs.len()], obs.to_vec())?, eps)?;
        Ok((action, logp[0]))
    }

    /// [`Self::sample_with`] for every row of `obs` (`[n, obs_dim]`) with the rows of `eps`
    /// (`n * act_dim`): the actions, row after row, and their log-probabilities.
    pub fn sample_rows(&self, obs: &Tensor, eps: &[f32]) -> Result<(Vec<f32>, Vec<f64>)> {
        let d = self.act_dim();
        if eps.len() != obs.rows() * d {
            return Err(Error::InvalidConfig {
                field: "eps".into(),
                reason: format!(
                    "{} noise values for {} rows of {d} actions",
                    eps.len(),
                    obs.rows()
                ),
            });
        }
        let mean = self.means(obs)?;
        let std: Vec<f32> = self.log_std.iter().map(|ls| ls.exp()).collect();
        let action: Vec<f32> =
            mean.data().iter().zip(eps).enumerate().map(|(k, (m, e))| m + std[k % d] * e).collect();
        let logp = (0..obs.rows())
            .map(|i| log_prob(mean.row(i), &self.log_std, &action[i * d..(i + 1) * d]))
            .collect();
        Ok((action, logp))
    }

    /// The deterministic action (the mean) for one observation.
    pub fn mean_action(&self, obs: &[f32]) -> Result<Vec<f32>> {
        Ok(self.means(&Tensor::from_vec(&[1, obs.len()], obs.to_vec())?)?.into_vec())
    }

    /// Surrogate `L = mean_n exp(log pi(a_n|s_n) - old_logp_n) adv_n` and its flat gradient.
    pub fn surrogate_grad(
        &mut self,
        obs: &Tensor,
        actions: &[f32],
        adv: &[f32],
        old_logp: &[f64],
    ) -> Result<(f64, Vec<f32>)> {
        let (n, d) = (obs.rows(), self.act_dim());
        let (mean, cache) = self.mean.forward_train(obs)?;
        let inv_var: Vec<f32> = self.log_std.iter().map(|ls| (-2.0 * ls).exp()).collect();
        let mut d_mean = Tensor::zeros(&[n, d]);
        let mut d_log_std = vec![0.0f64; d];
        let mut objective = 0.0f64;
        for i in 0..n {
            let (mu, a) = (mean.row(i), &actions[i * d..(i + 1) * d]);
            let ratio = (log_prob(mu, &self.log_std, a) - old_logp[i]).exp();
            let w = ratio * f64::from(adv[i]) / n as f64;
            objective += ratio * f64::from(adv[i]);
            for j in 0..d {
                let diff = f64::from(a[j] - mu[j]);
                d_mean.data_mut()[i * d + j] = (w * diff * f64::from(inv_var[j])) as f32;
                d_log_std[j] += w * (diff * diff * f64::from(inv_var[j]) - 1.0);
            }
        }
        self.mean.zero_grad();
        self.mean.backward(&cache, &d_mean);
        let mut grad = params::grads(&self.mean);
        grad.extend(d_log_std.iter().map(|g| *g as f32));
        Ok((objective / n as f64, grad))
    }

    /// The mean action's temporal smoothness (CAPS's temporal term, Mysore et al. 2021, squared):
    /// over the `pairs` of rows of `obs` that follow each other in an episode,
    /// `mean_pairs sum_k (mu_k(s_b) - mu_k(s_a))^2`, with its gradient with respect to the flat
    /// parameters (zero for the log standard deviations). No pairs: zero.
    pub fn smoothness_grad(
        &mut self,
        obs: &Tensor,
        pairs: &[(usize, usize)],
    ) -> Result<(f64, Vec<f32>)> {
        let d = self.act_dim();
        let (mean, cache) = self.mean.forward_train(obs)?;
        let value = smoothness(&mean, pairs);
        let mut d_mean = Tensor::zeros(&[obs.rows(), d]);
        let scale = 2.0 / pairs.len().max(1) as f32;
        for &(a, b) in pairs {
            for j in 0..d {
                let diff = mean.row(b)[j] - mean.row(a)[j];
                d_mean.data_mut()[b * d + j] += scale * diff;
                d_mean.data_mut()[a * d + j] -= scale * diff;
            }
        }
        self.mean.zero_grad();
        self.mean.backward(&cache, &d_mean);
        let mut grad = params::grads(&self.mean);
        grad.extend(std::iter::repeat_n(0.0, d));
        Ok((value, grad))
    }

    /// The mean network's forward cache at `obs`, which [`GaussianPolicy::fisher_vector_product`]
    /// reuses for every product at the same parameters.
    pub fn fisher_cache(&mut self, obs: &Tensor) -> Result<MlpCache> {
        Ok(self.mean.forward_train(obs)?.1)
    }

    /// `(F + damping I) v`, with F the Hessian of the mean KL divergence from the current
    /// policy, at the current policy, over the observations of `cache`: `mean_n J_n^T
    /// diag(1/sigma^2) J_n` for the mean network (J_n the Jacobian of the mean at `s_n`) and 2
    /// for each log standard deviation.
    pub fn fisher_vector_product(
        &mut self,
        cache: &MlpCache,
        v: &[f32],
        damping: f32,
    ) -> Result<Vec<f32>> {
        let d = self.act_dim();
        let n_mean = v.len() - d;
        let mut weighted = self.mean.param_jvp_cached(cache, &v[..n_mean])?;
        let n = weighted.rows() as f32;
        for (k, x) in weighted.data_mut().iter_mut().enumerate() {
            *x *= (-2.0 * self.log_std[k % d]).exp() / n;
        }
        self.mean.zero_grad();
        self.mean.backward(cache, &weighted);
        let mut out = params::grads(&self.mean);
        out.extend(v[n_mean..].iter().map(|x| 2.0 * x));
        for (o, x) in out.iter_mut().zip(v) {
            *o += damping * x;
        }
        Ok(out)
    }
}

/// [`GaussianPolicy::smoothness_grad`]'s value for means already computed (`[rows, act_dim]`).
pub fn smoothness(mean: &Tensor, pairs: &[(usize, usize)]) -> f64 {
    let sum: f64 = pairs
        .iter()
        .map(|&(a, b)| {
            mean.row(a).iter().zip(mean.row(b)).map(|(x, y)| f64::from(y - x).powi(2)).sum::<f64>()
        })
        .sum();
    sum / pairs.len().max(1) as f64
}

/// `log N(a; mean, diag(exp(log_std))^2)`.
pub fn log_prob(mean: &[f32], log_std: &[f32], action: &[f32]) -> f64 {
    let mut lp = 0.0f64;
    for ((m, ls), a) in mean.iter().zip(log_std).zip(action) {
        let z = f64::from(a - m) / f64::from(*ls).exp();
        lp += -0.5 * z * z - f64::from(*ls) - 0.5 * LN_2PI;
    }
    lp
}

/// `KL(p || q)` of two diagonal Gaussians, averaged over the rows of the means.
pub fn mean_kl(p_mean: &Tensor, p_log_std: &[f32], q_mean: &Tensor, q_log_std: &[f32]) -> f64 {
    let (n, d) = (p_mean.rows(), p_log_std.len());
    let mut kl = 0.0f64;
    for i in 0..n {
        for j in 0..d {
            let (lp, lq) = (f64::from(p_log_std[j]), f64::from(q_log_std[j]));
            let dm = f64::from(p_mean.row(i)[j] - q_mean.row(i)[j]);
            kl += lq - lp + ((2.0 * lp).exp() + dm * dm) / (2.0 * (2.0 * lq).exp()) - 0.5;
        }
    }
    kl / n.max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng_from_seed;
    use rand::RngExt;

    fn tiny() -> (GaussianPolicy, Tensor) {
        let mut rng = rng_from_seed(4);
        let mut policy =
            GaussianPolicy::new(2, 2, &[3], Activation::Tanh, -0.3, false, &mut rng).unwrap();
        policy.log_std = vec![-0.3, 0.2];
        let obs =
            Tensor::from_vec(&[4, 2], (0..8).map(|_| rng.random_range(-1.0f32..1.0)).collect())
                .unwrap();
        (policy, obs)
    }

    /// The Fisher matrix built explicitly from finite-difference Jacobians of the mean network
    /// (in f64 differences of f32 outputs) against the exact products, column by column.
    #[test]
    #[allow(clippy::needless_range_loop)] // index notation mirrors the matrix formula
    fn fisher_vector_product_matches_the_explicit_fisher() {
        let (mut policy, obs) = tiny();
        let theta = policy.flat();
        let p = theta.len();
        let d = policy.act_dim();
        let n = obs.rows();
        let n_mean = p - d;
        let h = 1e-2f32;
        // J[i][k][j]: d mean_{i,k} / d theta_j.
        let mut jac = vec![vec![vec![0.0f64; n_mean]; d]; n];
        for j in 0..n_mean {
            let mut plus = theta.clone();
            plus[j] += h;
            let mut minus = theta.clone();
            minus[j] -= h;
            policy.set_flat(&plus);
            let mp = policy.means(&obs).unwrap();
            policy.set_flat(&minus);
            let mm = policy.means(&obs).unwrap();
            for i in 0..n {
                for k in 0..d {
                    jac[i][k][j] = f64::from(mp.row(i)[k] - mm.row(i)[k]) / (2.0 * f64::from(h));
                }
            }
        }
        policy.set_flat(&theta);
        let mut fisher = vec![vec![0.0f64; p]; p];
        for a in 0..n_mean {
            for b in 0..n_mean {
                for i in 0..n {
                    for k in 0..d {
                        let inv_var = (-2.0 * f64::from(policy.log_std[k])).exp();
                        fisher[a][b] += jac[i][k][a] * inv_var * jac[i][k][b] / n as f64;
                    }
                }
            }
        }
        for k in 0..d {
            fisher[n_mean + k][n_mean + k] = 2.0;
        }
        let scale = fisher.iter().flatten().fold(0.0f64, |m, x| m.max(x.abs()));
        for col in 0..p {
            let mut e = vec![0.0f32; p];
            e[col] = 1.0;
            let cache = policy.fisher_cache(&obs).unwrap();
            let fv = policy.fisher_vector_product(&cache, &e, 0.0).unwrap();
            for row in 0..p {
                let (got, want) = (f64::from(fv[row]), fisher[row][col]);
                assert!((got - want).abs() < 2e-3 * scale, "F[{row}][{col}]: {got} vs {want}");
            }
        }
    }

    #[test]
    fn surrogate_gradient_matches_differences_and_kl_vanishes_at_home() {
        let (mut policy, obs) = tiny();
        let mut rng = rng_from_seed(9);
        let mut actions = Vec::new();
        let mut old_logp = Vec::new();
        for i in 0..obs.rows() {
            let (a, lp) = policy.sample(obs.row(i), &mut rng).unwrap();
            actions.extend(a);
            old_logp.push(lp);
        }
        let adv = [1.0f32, -0.5, 2.0, 0.3];
        let theta = policy.flat();
        let (objective, grad) = policy.surrogate_grad(&obs, &actions, &adv, &old_logp).unwrap();
        let mean_adv = adv.iter().map(|a| f64::from(*a)).sum::<f64>() / 4.0;
        assert!((objective - mean_adv).abs() < 1e-5, "ratio 1 at the old policy");
        let h = 1e-2f32;
        for j in 0..theta.len() {
            let mut eval = |delta: f32| {
                let mut t = theta.clone();
                t[j] += delta;
                policy.set_flat(&t);
                policy.surrogate_grad(&obs, &actions, &adv, &old_logp).unwrap().0
            };
            let fd = (eval(h) - eval(-h)) / (2.0 * f64::from(h));
            assert!(
                (fd - f64::from(grad[j])).abs() < 2e-3 * (1.0 + fd.abs()),
                "param {j}: {fd} vs {}",
                grad[j]
            );
        }
        policy.set_flat(&theta);
        let m = policy.means(&obs).unwrap();
        assert!(mean_kl(&m, &policy.log_std, &m, &policy.log_std).abs() < 1e-12);
    }
}
