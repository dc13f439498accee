//! TRPO (Schulman et al. 2015) with GAE, as sb3-contrib runs it: on-policy rollouts of
//! `n_steps`, normalised GAE advantages, the natural gradient direction by conjugate gradient on
//! exact Fisher-vector products (with damping), the step scaled to the KL bound and shrunk by a
//! backtracking line search until the mean KL is below `target_kl` and the surrogate improves,
//! then `n_critic_updates` epochs of minibatch regression of the value network.
//!
//! A per-iteration hook ([`Callback::before_iteration`]) may change the env between iterations:
//! egli-m545's curriculum ramps its reward coefficients this way.

use std::path::Path;

use excavo_nn::layers::{Activation, Mlp, MlpConfig};
use excavo_nn::optim::{Adam, AdamConfig};
use excavo_nn::{Module, Tensor, loss};
use rand::seq::SliceRandom;
use rand_distr::{Distribution, StandardNormal};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::agent::{Agent, Callback, Evaluation, progress, run_episodes};
use crate::checkpoint::{
    AdamState, Floats, StepCounters, check_optimiser_steps, load_json, restore_mlp, save_json,
};
use crate::gae::{Advantages, gae};
use crate::log::{TrainingLog, UpdateRecord};
use crate::policy::{GaussianPolicy, log_prob, mean_kl};
use crate::{Env, Error, Result, SerdeRng, Space, params};

/// TRPO's hyper-parameters (sb3-contrib's names and defaults unless a preset says otherwise).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrpoConfig {
    /// Env steps to train for.
    pub total_steps: u64,
    /// Steps per env per rollout (one policy update each; a rollout is `n_steps * n_envs`
    /// steps, as in stable-baselines3).
    pub n_steps: usize,
    /// Copies of the env collecting together (stable-baselines3's vectorised envs): copy `i`
    /// starts from seed `seed + i`, and the copies step through [`Env::step_all`], which an env
    /// such as the learned M545 simulator batches.
    #[serde(default = "one_usize")]
    pub n_envs: usize,
    /// Minibatch size of the value regression.
    pub batch_size: usize,
    /// Discount.
    pub gamma: f32,
    /// GAE lambda.
    pub gae_lambda: f32,
    /// Bound on the mean KL divergence of one update.
    pub target_kl: f64,
    /// Conjugate-gradient iterations.
    pub cg_max_steps: usize,
    /// Damping added to the Fisher matrix.
    pub cg_damping: f32,
    /// Line-search shrink factor.
    pub line_search_shrinking_factor: f32,
    /// Line-search attempts.
    pub line_search_max_iter: usize,
    /// Value-regression epochs per update.
    pub n_critic_updates: usize,
    /// Adam's learning rate for the value network.
    pub learning_rate: f64,
    /// Normalise advantages per rollout.
    pub normalize_advantage: bool,
    /// Hidden widths of the policy and value networks.
    pub hidden: Vec<usize>,
    /// Their activation.
    pub activation: Activation,
    /// Initial log standard deviation.
    pub log_std_init: f32,
    /// The policy step (gradient, Fisher-vector products, line search) uses every this-many-th
    /// row of the rollout, the value regression all of them (sb3-contrib's; 1 = every row).
    #[serde(default = "one_usize")]
    pub sub_sampling_factor: usize,
    /// Orthogonal initialisation (stable-baselines3's `ortho_init`).
    pub orthogonal_init: bool,
    /// Agent steps each draw of the exploration noise is held: 1 draws afresh every step
    /// (sb3-contrib's default); `n > 1` holds one draw for `n` steps and draws again at every
    /// episode start. That is gSDE (Raffin et al. 2022; sb3-contrib's `use_sde` with
    /// `sde_sample_freq = n`) with constant features: the per-step distribution, and so every
    /// log-probability and KL that TRPO computes, is unchanged, while the exploration is smooth
    /// in time, which a reward on action changes or a plant with a dead zone needs.
    #[serde(default = "one")]
    pub exploration_hold: u64,
    /// Weight of the mean action's temporal smoothness in the policy step (ours, beyond TRPO and
    /// sb3-contrib; CAPS's temporal term, squared): the step maximises the surrogate minus this
    /// times `mean |mu(s_{t+1}) - mu(s_t)|^2` over consecutive steps of an episode, in the
    /// gradient and in the line search. 0 (the default) is plain TRPO. A reward on action
    /// changes charges the exploration too; this charges only the policy's mean.
    #[serde(default)]
    pub smoothness_weight: f64,
    /// Evaluate the mean action every this many steps and at the end (0 = never).
    pub eval_every: u64,
    /// Episodes per evaluation.
    pub eval_episodes: u64,
    /// Seed.
    pub seed: u64,
}

impl Default for TrpoConfig {
    /// sb3-contrib's `TRPO` defaults: 64 x 64 tanh policy and value networks, 2048-step
    /// rollouts, value minibatches of 128 for 10 epochs at lr 1e-3, 15 conjugate-gradient steps
    /// with damping 0.1, KL bound 0.01, line search 0.8 x 10, orthogonal init; over 200,000 steps
    /// (sb3-contrib takes the total from `learn`), evaluating every 20,480 steps.
    fn default() -> Self {
        Self {
            total_steps: 200_000,
            n_steps: 2048,
            n_envs: 1,
            batch_size: 128,
            gamma: 0.99,
            gae_lambda: 0.95,
            target_kl: 0.01,
            cg_max_steps: 15,
            cg_damping: 0.1,
            line_search_shrinking_factor: 0.8,
            line_search_max_iter: 10,
            n_critic_updates: 10,
            learning_rate: 1e-3,
            normalize_advantage: true,
            hidden: vec![64, 64],
            activation: Activation::Tanh,
            log_std_init: 0.0,
            sub_sampling_factor: 1,
            orthogonal_init: true,
            exploration_hold: 1,
            smoothness_weight: 0.0,
            eval_every: 20_480,
            eval_episodes: 10,
            seed: 0,
        }
    }
}

impl TrpoConfig {
    /// The Pendulum-v1 proof and benchmark: the defaults with 10 conjugate-gradient steps (what
    /// `cargo xtask bench rl` gives sb3-contrib too).
    pub fn pendulum() -> Self {
        Self { cg_max_steps: 10, ..Self::default() }
    }

    /// egli-m545's networks: separate policy and value MLPs of 2 x 128 ReLU, gamma 0.99, the
    /// rest sb3-contrib's defaults with 10 conjugate-gradient steps; 500 iterations of 2048
    /// steps (16 arms x 128, which the learned simulator steps as one batch), so that the
    /// reward curriculum (complete at iteration 400) ends well inside.
    pub fn egli_m545() -> Self {
        Self {
            total_steps: 500 * 2048,
            n_steps: 128,
            n_envs: 16,
            hidden: vec![128, 128],
            activation: Activation::Relu,
            ..Self::pendulum()
        }
    }

    /// Env steps per rollout (and so per iteration): `n_steps * n_envs`.
    pub fn rollout_steps(&self) -> u64 {
        (self.n_steps as u64).saturating_mul(self.n_envs as u64)
    }

    /// Adam steps of the value regression per iteration: `n_critic_updates` epochs of
    /// minibatches of `batch_size` over the rollout.
    pub fn optimiser_steps_per_iteration(&self) -> u64 {
        let batches = self.rollout_steps().div_ceil(self.batch_size.max(1) as u64);
        (self.n_critic_updates as u64).saturating_mul(batches)
    }

    /// Checks the ranges.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, reason: &str| {
            Err(Error::InvalidConfig { field: field.into(), reason: reason.into() })
        };
        if self.n_steps < 2 || self.batch_size == 0 {
            return bad("n_steps/batch_size", "n_steps must be >= 2 and batch_size > 0");
        }
        if !(0.0..=1.0).contains(&self.gamma) || !(0.0..=1.0).contains(&self.gae_lambda) {
            return bad("gamma/gae_lambda", "must be in [0, 1]");
        }
        if !(self.target_kl > 0.0 && self.target_kl.is_finite()) {
            return bad("target_kl", "must be finite and > 0");
        }
        if self.cg_max_steps == 0 || !(self.cg_damping.is_finite() && self.cg_damping >= 0.0) {
            return bad("cg_max_steps/cg_damping", "need >= 1 step and a finite damping >= 0");
        }
        if !self.log_std_init.is_finite() {
            return bad("log_std_init", "must be finite");
        }
        self.activation.validate()?;
        if !(self.line_search_shrinking_factor > 0.0 && self.line_search_shrinking_factor < 1.0) {
            return bad("line_search_shrinking_factor", "must be in (0, 1)");
        }
        if self.line_search_max_iter == 0 || self.line_search_max_iter > 100 {
            return bad("line_search_max_iter", "must be 1..=100 (0 never changes the policy)");
        }
        if self.cg_max_steps > 1000 || self.n_critic_updates > 1000 || self.n_steps > 10_000_000 {
            return bad("cg_max_steps/n_critic_updates/n_steps", "at most 1000, 1000 and 10^7");
        }
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return bad("learning_rate", "must be finite and > 0");
        }
        excavo_nn::layers::mlp::check_widths("hidden", &self.hidden)?;
        if self.total_steps > crate::MAX_TOTAL_STEPS {
            return bad("total_steps", "at most 10^9 env steps");
        }
        if self.rollout_steps() > 10_000_000 {
            return bad("n_steps/n_envs", "a rollout (n_steps * n_envs) of at most 10^7 steps");
        }
        if self.eval_episodes > crate::MAX_EVAL_EPISODES
            || (self.eval_every > 0 && self.eval_episodes == 0)
        {
            return bad("eval_episodes", "1 to 100,000 where eval_every > 0");
        }
        if self.total_steps == 0 || self.n_critic_updates == 0 {
            return bad("total_steps/n_critic_updates", "must be > 0 (0 never learns)");
        }
        if self.n_envs == 0 || self.n_envs > 4096 {
            return bad("n_envs", "must be in 1..=4096");
        }
        if self.sub_sampling_factor == 0
            || self.sub_sampling_factor.saturating_mul(2) > self.n_steps * self.n_envs
        {
            return bad(
                "sub_sampling_factor",
                "must be >= 1 and leave at least 2 rows of a rollout",
            );
        }
        if !(self.smoothness_weight.is_finite() && (0.0..=1e6).contains(&self.smoothness_weight)) {
            return bad("smoothness_weight", "must be in [0, 1e6]");
        }
        if self.exploration_hold == 0 {
            return bad("exploration_hold", "must be >= 1 (1: a fresh draw every step)");
        }
        Ok(())
    }
}

fn one() -> u64 {
    1
}

fn one_usize() -> usize {
    1
}

/// Solves `A x = b` for symmetric positive definite `A` given as a product, by at most
/// `max_steps` conjugate-gradient iterations (stopping once the squared residual is below
/// 1e-10, as sb3-contrib).
pub fn conjugate_gradient(
    mut product: impl FnMut(&[f32]) -> Result<Vec<f32>>,
    b: &[f32],
    max_steps: usize,
) -> Result<Vec<f32>> {
    let dot = |x: &[f32], y: &[f32]| {
        x.iter().zip(y).map(|(a, b)| f64::from(*a) * f64::from(*b)).sum::<f64>()
    };
    let mut x = vec![0.0f32; b.len()];
    let mut r = b.to_vec();
    let mut p = b.to_vec();
    let mut rr = dot(&r, &r);
    for _ in 0..max_steps {
        if rr < 1e-10 {
            break;
        }
        let ap = product(&p)?;
        let alpha = rr / dot(&p, &ap);
        for i in 0..x.len() {
            x[i] += (alpha * f64::from(p[i])) as f32;
            r[i] -= (alpha * f64::from(ap[i])) as f32;
        }
        let rr_new = dot(&r, &r);
        let beta = rr_new / rr;
        for i in 0..p.len() {
            p[i] = r[i] + (beta * f64::from(p[i])) as f32;
        }
        rr = rr_new;
    }
    Ok(x)
}

/// One rollout's data.
#[derive(Default)]
struct Rollout {
    obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    done: Vec<bool>,
    values: Vec<f32>,
}

/// A TRPO run over env `E` (box actions and observations).
pub struct Trpo<E> {
    config: TrpoConfig,
    envs: Vec<E>,
    eval_env: E,
    policy: GaussianPolicy,
    value: Mlp,
    adam: Adam,
    rng: SerdeRng,
    step: u64,
    iteration: u64,
    /// Where each env's episode stands, in the order of `envs`.
    streams: Vec<Stream>,
    log: TrainingLog,
}

/// One env copy's episode in progress.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Stream {
    obs: Floats,
    /// The exploration noise in use, drawn whenever `episode_length` is a multiple of
    /// `exploration_hold`.
    noise: Floats,
    episode_return: f64,
    episode_length: u64,
}

impl Stream {
    fn new(obs: Vec<f32>) -> Self {
        Self { obs: Floats(obs), noise: Floats(Vec::new()), episode_return: 0.0, episode_length: 0 }
    }
}

#[derive(Serialize, Deserialize)]
struct TrpoState<E> {
    config: TrpoConfig,
    envs: Vec<E>,
    eval_env: E,
    policy: Floats,
    value: Floats,
    adam: AdamState,
    rng: SerdeRng,
    step: u64,
    iteration: u64,
    streams: Vec<Stream>,
    log: TrainingLog,
}

fn dims(env: &impl Env<Action = [f32]>) -> Result<(usize, usize)> {
    let action_space = env.action_space();
    let Space::Box { low, .. } = &action_space else {
        return Err(Error::UnsupportedSpace {
            algorithm: "TRPO",
            needs: "a box action space",
            found: action_space.describe(),
        });
    };
    Ok((env.observation_space().dim(), low.len()))
}

/// What the value network's Adam uses (stable-baselines3's actor-critic policies set eps 1e-5).
fn value_adam(lr: f64) -> AdamConfig {
    AdamConfig { eps: 1e-5, ..AdamConfig::new(lr) }
}

fn networks(
    config: &TrpoConfig,
    obs_dim: usize,
    act_dim: usize,
    rng: &mut SerdeRng,
) -> Result<(GaussianPolicy, Mlp)> {
    let policy = GaussianPolicy::new(
        obs_dim,
        act_dim,
        &config.hidden,
        config.activation,
        config.log_std_init,
        config.orthogonal_init,
        &mut rng.0,
    )?;
    let value_config =
        MlpConfig { activation: config.activation, ..MlpConfig::relu(obs_dim, &config.hidden, 1) };
    let mut value = value_config.init(&mut rng.0)?;
    if config.orthogonal_init {
        params::orthogonal_mlp(&mut value, 1.0, &mut rng.0);
    }
    Ok((policy, value))
}

impl<E: Env<Action = [f32]>> Trpo<E> {
    /// A fresh run over `config.n_envs` copies of `env` (clones of it); `eval_env` serves the
    /// periodic evaluations of the mean action.
    pub fn new(config: TrpoConfig, env: E, eval_env: E) -> Result<Self>
    where
        E: Clone,
    {
        config.validate()?;
        let (obs_dim, act_dim) = dims(&env)?;
        let mut rng = SerdeRng::from_seed(config.seed);
        let (policy, value) = networks(&config, obs_dim, act_dim, &mut rng)?;
        let mut envs = vec![env; config.n_envs];
        let mut streams = Vec::with_capacity(envs.len());
        for (i, env) in envs.iter_mut().enumerate() {
            streams.push(Stream::new(env.reset(Some(config.seed.wrapping_add(i as u64)))?.0));
        }
        Ok(Self {
            adam: Adam::new(value_adam(config.learning_rate)),
            config,
            envs,
            eval_env,
            policy,
            value,
            rng,
            step: 0,
            iteration: 0,
            streams,
            log: TrainingLog::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &TrpoConfig {
        &self.config
    }

    /// The policy.
    pub fn policy(&mut self) -> &mut GaussianPolicy {
        &mut self.policy
    }

    fn value_of(&self, obs: &[f32]) -> Result<f32> {
        Ok(self.values_of(obs)?[0])
    }

    /// Values of a batch of observations (rows of `obs`).
    fn values_of(&self, obs: &[f32]) -> Result<Vec<f32>> {
        let dim = self.streams[0].obs.0.len();
        Ok(self
            .value
            .forward(&Tensor::from_vec(&[obs.len() / dim, dim], obs.to_vec())?)?
            .into_vec())
    }

    /// `n_steps` steps of every env, time-major (row `t * n_envs + i` is env `i` at step `t`).
    fn collect(&mut self) -> Result<Rollout> {
        let (n, m) = (self.config.n_steps, self.envs.len());
        let d = self.policy.act_dim();
        let space = self.envs[0].action_space();
        let mut r = Rollout::default();
        let mut obs = Vec::new();
        let mut clipped = Vec::new();
        for _ in 0..n {
            for stream in &mut self.streams {
                if stream.episode_length % self.config.exploration_hold == 0 {
                    let rng = &mut self.rng.0;
                    stream.noise.0 =
                        (0..d).map(|_| -> f32 { StandardNormal.sample(rng) }).collect();
                }
            }
            obs.clear();
            obs.extend(self.streams.iter().flat_map(|s| s.obs.0.iter().copied()));
            let noise: Vec<f32> = self.streams.iter().flat_map(|s| s.noise.0.clone()).collect();
            let dim = obs.len() / m;
            let (actions, _) =
                self.policy.sample_rows(&Tensor::from_vec(&[m, dim], obs.clone())?, &noise)?;
            let values = self.values_of(&obs)?;
            clipped.clear();
            clipped.extend_from_slice(&actions);
            for row in clipped.chunks_exact_mut(d) {
                space.clip(row);
            }
            let rows: Vec<&[f32]> = clipped.chunks_exact(d).collect();
            let steps = E::step_all(&mut self.envs, &rows)?;
            for (i, step) in steps.into_iter().enumerate() {
                if step.obs.iter().any(|v| !v.is_finite()) || !step.reward.is_finite() {
                    return Err(Error::NonFinite {
                        what: "observation or reward",
                        step: self.step,
                    });
                }
                self.step += 1;
                // A time limit is not a terminal state: bootstrap from the value there.
                let bootstrap = if step.truncated && !step.terminated {
                    self.config.gamma * self.value_of(&step.obs)?
                } else {
                    0.0
                };
                r.rewards.push(step.reward as f32 + bootstrap);
                r.done.push(step.done());
                let stream = &mut self.streams[i];
                stream.episode_return += step.reward;
                stream.episode_length += 1;
                if step.done() {
                    let (ret, len) = (&mut stream.episode_return, &mut stream.episode_length);
                    self.log.end_episode(self.step, ret, len);
                    stream.obs.0 = self.envs[i].reset(None)?.0;
                } else {
                    stream.obs.0 = step.obs;
                }
            }
            r.obs.extend_from_slice(&obs);
            r.actions.extend_from_slice(&actions);
            r.values.extend_from_slice(&values);
        }
        Ok(r)
    }

    /// GAE per env over the time-major rollout, laid out as the rollout.
    fn advantages(&self, r: &Rollout) -> Result<Advantages> {
        let m = self.envs.len();
        let last: Vec<f32> = self.streams.iter().flat_map(|s| s.obs.0.iter().copied()).collect();
        let last_values = self.values_of(&last)?;
        let n = r.rewards.len();
        let mut out = Advantages { advantages: vec![0.0; n], returns: vec![0.0; n] };
        for (i, last_value) in last_values.into_iter().enumerate() {
            let column = |v: &[f32]| v.iter().skip(i).step_by(m).copied().collect::<Vec<f32>>();
            let done: Vec<bool> = r.done.iter().skip(i).step_by(m).copied().collect();
            let est = gae(
                &column(&r.rewards),
                &column(&r.values),
                &done,
                last_value,
                self.config.gamma,
                self.config.gae_lambda,
            );
            for (t, (a, ret)) in est.advantages.into_iter().zip(est.returns).enumerate() {
                out.advantages[t * m + i] = a;
                out.returns[t * m + i] = ret;
            }
        }
        Ok(out)
    }

    /// The policy step and the value regression; returns the logged values.
    fn update(&mut self, r: &Rollout) -> Result<Vec<(String, f64)>> {
        let c = self.config.clone();
        let n = r.rewards.len();
        let obs_dim = self.streams[0].obs.0.len();
        let est = self.advantages(r)?;
        // The policy step sees every `sub_sampling_factor`-th row (sb3-contrib's sub-sampling).
        let d = self.policy.act_dim();
        let rows: Vec<usize> = (0..n).step_by(c.sub_sampling_factor).collect();
        let pick = |v: &[f32], w: usize| -> Vec<f32> {
            rows.iter().flat_map(|&i| v[i * w..(i + 1) * w].iter().copied()).collect()
        };
        let (actions, p_obs, mut adv) =
            (pick(&r.actions, d), pick(&r.obs, obs_dim), pick(&est.advantages, 1));
        let n_value = n;
        let n = rows.len();
        if c.normalize_advantage {
            let mean = adv.iter().map(|a| f64::from(*a)).sum::<f64>() / n as f64;
            // torch.std: the unbiased estimate.
            let var =
                adv.iter().map(|a| (f64::from(*a) - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
            let std = var.sqrt();
            for a in &mut adv {
                *a = ((f64::from(*a) - mean) / (std + 1e-8)) as f32;
            }
        }
        let obs = Tensor::from_vec(&[n, obs_dim], p_obs)?;
        // Policy: natural gradient step with a KL line search.
        let old_mean = self.policy.means(&obs)?;
        let old_log_std = self.policy.log_std.clone();
        let old_logp: Vec<f64> = (0..n)
            .map(|i| log_prob(old_mean.row(i), &old_log_std, &actions[i * d..(i + 1) * d]))
            .collect();
        let (mut objective, mut grad) =
            self.policy.surrogate_grad(&obs, &actions, &adv, &old_logp)?;
        // The smoothness term over every row of the rollout: row `t * m + i` follows row
        // `(t - 1) * m + i` unless that step ended its episode.
        let m = self.envs.len();
        let smooth = if c.smoothness_weight > 0.0 {
            let pairs: Vec<(usize, usize)> = (0..n_value.saturating_sub(m))
                .filter(|&k| !r.done[k])
                .map(|k| (k, k + m))
                .collect();
            let all_obs = Tensor::from_vec(&[n_value, obs_dim], r.obs.clone())?;
            let (value, g) = self.policy.smoothness_grad(&all_obs, &pairs)?;
            objective -= c.smoothness_weight * value;
            for (a, b) in grad.iter_mut().zip(&g) {
                *a -= (c.smoothness_weight * f64::from(*b)) as f32;
            }
            Some((all_obs, pairs, value))
        } else {
            None
        };
        if grad.iter().any(|g| !g.is_finite()) {
            return Err(Error::NonFinite { what: "policy gradient", step: self.step });
        }
        let cache = self.policy.fisher_cache(&obs)?;
        let policy = &mut self.policy;
        let direction = conjugate_gradient(
            |v| policy.fisher_vector_product(&cache, v, c.cg_damping),
            &grad,
            c.cg_max_steps,
        )?;
        let f_dir = self.policy.fisher_vector_product(&cache, &direction, c.cg_damping)?;
        let shs: f64 =
            direction.iter().zip(&f_dir).map(|(a, b)| f64::from(*a) * f64::from(*b)).sum();
        let step_size = (2.0 * c.target_kl / shs.max(1e-12)).sqrt();
        let theta = self.policy.flat();
        let mut coef = 1.0f64;
        let (mut accepted, mut kl, mut new_objective) = (false, 0.0, objective);
        for _ in 0..c.line_search_max_iter {
            let candidate: Vec<f32> = theta
                .iter()
                .zip(&direction)
                .map(|(t, d)| t + (coef * step_size * f64::from(*d)) as f32)
                .collect();
            self.policy.set_flat(&candidate);
            let new_mean = self.policy.means(&obs)?;
            // KL(new || old), as sb3-contrib measures it (its Hessian at the old policy is the
            // same Fisher matrix as KL(old || new)'s).
            kl = mean_kl(&new_mean, &self.policy.log_std, &old_mean, &old_log_std);
            new_objective = (0..n)
                .map(|i| {
                    let lp = log_prob(
                        new_mean.row(i),
                        &self.policy.log_std,
                        &actions[i * d..(i + 1) * d],
                    );
                    (lp - old_logp[i]).exp() * f64::from(adv[i])
                })
                .sum::<f64>()
                / n as f64;
            if let Some((all_obs, pairs, _)) = &smooth {
                let means = self.policy.means(all_obs)?;
                new_objective -= c.smoothness_weight * crate::policy::smoothness(&means, pairs);
            }
            if kl < c.target_kl && new_objective > objective {
                accepted = true;
                break;
            }
            coef *= f64::from(c.line_search_shrinking_factor);
        }
        if !accepted {
            self.policy.set_flat(&theta);
            kl = 0.0;
            new_objective = objective;
        }
        // Value regression on the GAE returns.
        let mut order: Vec<usize> = (0..n_value).collect();
        let mut value_loss = 0.0;
        let mut batches = 0;
        for _ in 0..c.n_critic_updates {
            order.shuffle(&mut self.rng.0);
            for chunk in order.chunks(c.batch_size) {
                let x: Vec<f32> = chunk
                    .iter()
                    .flat_map(|&i| r.obs[i * obs_dim..(i + 1) * obs_dim].iter().copied())
                    .collect();
                let y: Vec<f32> = chunk.iter().map(|&i| est.returns[i]).collect();
                let x = Tensor::from_vec(&[chunk.len(), obs_dim], x)?;
                let y = Tensor::from_vec(&[chunk.len(), 1], y)?;
                self.value.zero_grad();
                let l = self.value.train_step(&x, &mut |pred| loss::mse(pred, &y))?;
                if !l.is_finite() {
                    return Err(Error::NonFinite { what: "value loss", step: self.step });
                }
                self.adam.step(&mut self.value);
                value_loss += f64::from(l);
                batches += 1;
            }
        }
        let mut logged = vec![
            ("kl".into(), kl),
            ("policy_improvement".into(), new_objective - objective),
            ("line_search_success".into(), if accepted { 1.0 } else { 0.0 }),
            ("value_loss".into(), value_loss / f64::from(batches.max(1))),
            ("std".into(), f64::from(self.policy.log_std[0]).exp()),
        ];
        if let Some((_, _, value)) = smooth {
            logged.push(("smoothness".into(), value));
        }
        Ok(logged)
    }
}

impl<E: Env<Action = [f32]>> Agent for Trpo<E> {
    type Env = E;

    /// Runs iterations (rollout + update) while fewer than `min(until, total_steps)` steps have
    /// been taken; `before_iteration(i, env)` runs before iteration `i`'s rollout.
    fn learn(&mut self, until: u64, callback: &mut dyn Callback<E>) -> Result<()> {
        let until = until.min(self.config.total_steps);
        while self.step < until {
            for env in &mut self.envs {
                callback.before_iteration(self.iteration, env);
            }
            let steps_before = self.step;
            let rollout = self.collect()?;
            let values = self.update(&rollout)?;
            self.iteration += 1;
            let every = self.config.eval_every;
            let mut values = values;
            let last = self.step >= self.config.total_steps;
            if every > 0 && (self.step / every > steps_before / every || last) {
                let seed = self.config.seed.wrapping_add(crate::dqn::EVAL_SEED_OFFSET);
                let eval = self.evaluate(self.config.eval_episodes, seed)?;
                values.push(("eval_return".into(), eval.mean_return()));
            }
            self.log.updates.push(UpdateRecord { step: self.step, values });
            callback.on_progress(&progress(self.step, self.config.total_steps, &self.log));
        }
        Ok(())
    }

    fn evaluate(&mut self, episodes: u64, first_seed: u64) -> Result<Evaluation> {
        let space = self.eval_env.action_space();
        let policy = &self.policy;
        run_episodes(&mut self.eval_env, episodes, first_seed, |obs| {
            let mut action = policy.mean_action(obs)?;
            space.clip(&mut action);
            Ok(action)
        })
    }

    fn steps(&self) -> u64 {
        self.step
    }

    fn log(&self) -> &TrainingLog {
        &self.log
    }

    fn env(&self) -> &E {
        &self.envs[0]
    }

    fn save_checkpoint(&self, path: &Path) -> Result<()>
    where
        E: Serialize,
    {
        let state = TrpoState {
            config: self.config.clone(),
            envs: self.envs.iter().collect(),
            eval_env: &self.eval_env,
            policy: Floats(self.policy.flat()),
            value: Floats(params::values(&self.value)),
            adam: self.adam.state().clone(),
            rng: self.rng.clone(),
            step: self.step,
            iteration: self.iteration,
            streams: self.streams.clone(),
            log: self.log.clone(),
        };
        save_json(path, &state)
    }

    fn load_checkpoint(path: &Path) -> Result<Self>
    where
        E: DeserializeOwned,
    {
        let state: TrpoState<E> = load_json(path)?;
        state.config.validate()?;
        let bad = |reason: String| Error::BadCheckpoint { path: path.to_path_buf(), reason };
        if state.envs.len() != state.config.n_envs || state.streams.len() != state.envs.len() {
            return Err(bad(format!(
                "{} envs and {} episode states for n_envs = {}",
                state.envs.len(),
                state.streams.len(),
                state.config.n_envs
            )));
        }
        let (obs_dim, act_dim) = dims(&state.envs[0])?;
        let (mut policy, mut value) =
            networks(&state.config, obs_dim, act_dim, &mut SerdeRng::from_seed(0))?;
        if state.policy.0.len() != policy.n_params() {
            return Err(Error::BadCheckpoint {
                path: path.to_path_buf(),
                reason: format!(
                    "policy has {} parameters, the config's {}",
                    state.policy.0.len(),
                    policy.n_params()
                ),
            });
        }
        policy.set_flat(&state.policy.0);
        restore_mlp(&mut value, &state.value, path, "value")?;
        for (i, s) in state.streams.iter().enumerate() {
            if s.obs.0.len() != obs_dim || (!s.noise.0.is_empty() && s.noise.0.len() != act_dim) {
                return Err(bad(format!(
                    "env {i}: an observation of {} and held noise of {} components for {obs_dim} \
                     and {act_dim}",
                    s.obs.0.len(),
                    s.noise.0.len()
                )));
            }
        }
        let c = &state.config;
        let rollout = c.rollout_steps();
        let iterations_to_end = c.total_steps.div_ceil(rollout);
        if state.iteration > iterations_to_end
            || state.iteration.checked_mul(rollout) != Some(state.step)
        {
            return Err(bad(format!(
                "iteration {} and step {} do not fit rollouts of {rollout} steps over a run of {}",
                state.iteration, state.step, c.total_steps
            )));
        }
        for (i, env) in state.envs.iter().chain([&state.eval_env]).enumerate() {
            env.check_restored().map_err(|reason| bad(format!("env {i}: {reason}")))?;
        }
        let in_progress: Vec<(u64, f64)> =
            state.streams.iter().map(|s| (s.episode_length, s.episode_return)).collect();
        StepCounters {
            steps: state.step,
            in_progress: &in_progress,
            log: &state.log,
            max_episode: state.envs[0].max_episode_steps(),
        }
        .check()
        .map_err(bad)?;
        let expected = state.iteration.checked_mul(c.optimiser_steps_per_iteration());
        check_optimiser_steps(&state.adam, expected).map_err(bad)?;
        Ok(Self {
            adam: Adam::resume(value_adam(state.config.learning_rate), state.adam, &value)?,
            config: state.config,
            envs: state.envs,
            eval_env: state.eval_env,
            policy,
            value,
            rng: state.rng,
            step: state.step,
            iteration: state.iteration,
            streams: state.streams,
            log: state.log,
        })
    }
}
