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
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::agent::{Agent, Callback, Evaluation, progress, run_episodes};
use crate::checkpoint::{AdamState, Floats, load_json, restore_mlp, save_json};
use crate::gae::gae;
use crate::log::{EpisodeRecord, TrainingLog, UpdateRecord};
use crate::policy::{GaussianPolicy, log_prob, mean_kl};
use crate::{Env, Error, Result, SerdeRng, Space, params};

/// TRPO's hyper-parameters (sb3-contrib's names and defaults unless a preset says otherwise).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrpoConfig {
    /// Env steps to train for.
    pub total_steps: u64,
    /// Steps per rollout (one policy update each).
    pub n_steps: usize,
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
    /// Orthogonal initialisation (stable-baselines3's `ortho_init`).
    pub orthogonal_init: bool,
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
            orthogonal_init: true,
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
    /// steps, so that the reward curriculum (complete at iteration 400) ends well inside.
    pub fn egli_m545() -> Self {
        Self {
            total_steps: 500 * 2048,
            hidden: vec![128, 128],
            activation: Activation::Relu,
            ..Self::pendulum()
        }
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
        if self.cg_max_steps == 0 || self.cg_damping.is_nan() || self.cg_damping < 0.0 {
            return bad("cg_max_steps/cg_damping", "need >= 1 step and damping >= 0");
        }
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
        if self.hidden.contains(&0) {
            return bad("hidden", "widths must be > 0");
        }
        Ok(())
    }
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
    logp: Vec<f64>,
}

/// A TRPO run over env `E` (box actions and observations).
pub struct Trpo<E> {
    config: TrpoConfig,
    env: E,
    eval_env: E,
    policy: GaussianPolicy,
    value: Mlp,
    adam: Adam,
    rng: SerdeRng,
    step: u64,
    iteration: u64,
    obs: Vec<f32>,
    episode_return: f64,
    episode_length: u64,
    log: TrainingLog,
}

#[derive(Serialize, Deserialize)]
struct TrpoState<E> {
    config: TrpoConfig,
    env: E,
    eval_env: E,
    policy: Floats,
    value: Floats,
    adam: AdamState,
    rng: SerdeRng,
    step: u64,
    iteration: u64,
    obs: Floats,
    episode_return: f64,
    episode_length: u64,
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
    /// A fresh run; `eval_env` serves the periodic evaluations of the mean action.
    pub fn new(config: TrpoConfig, mut env: E, eval_env: E) -> Result<Self> {
        config.validate()?;
        let (obs_dim, act_dim) = dims(&env)?;
        let mut rng = SerdeRng::from_seed(config.seed);
        let (policy, value) = networks(&config, obs_dim, act_dim, &mut rng)?;
        let (obs, _) = env.reset(Some(config.seed))?;
        Ok(Self {
            adam: Adam::new(value_adam(config.learning_rate)),
            config,
            env,
            eval_env,
            policy,
            value,
            rng,
            step: 0,
            iteration: 0,
            obs,
            episode_return: 0.0,
            episode_length: 0,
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
        let v = self.value.forward(&Tensor::from_vec(&[1, obs.len()], obs.to_vec())?)?;
        Ok(v.data()[0])
    }

    fn collect(&mut self) -> Result<Rollout> {
        let n = self.config.n_steps;
        let space = self.env.action_space();
        let mut r = Rollout::default();
        let mut clipped = Vec::new();
        for _ in 0..n {
            let (action, logp) = self.policy.sample(&self.obs, &mut self.rng.0)?;
            let value = self.value_of(&self.obs)?;
            clipped.clear();
            clipped.extend_from_slice(&action);
            space.clip(&mut clipped);
            let step = self.env.step(&clipped)?;
            if step.obs.iter().any(|v| !v.is_finite()) || !step.reward.is_finite() {
                return Err(Error::NonFinite { what: "observation or reward", step: self.step });
            }
            self.step += 1;
            self.episode_return += step.reward;
            self.episode_length += 1;
            let mut reward = step.reward as f32;
            if step.truncated && !step.terminated {
                reward += self.config.gamma * self.value_of(&step.obs)?;
            }
            r.obs.extend_from_slice(&self.obs);
            r.actions.extend_from_slice(&action);
            r.rewards.push(reward);
            r.done.push(step.done());
            r.values.push(value);
            r.logp.push(logp);
            if step.done() {
                self.log.episodes.push(EpisodeRecord {
                    step: self.step,
                    ret: self.episode_return,
                    length: self.episode_length,
                });
                self.episode_return = 0.0;
                self.episode_length = 0;
                self.obs = self.env.reset(None)?.0;
            } else {
                self.obs = step.obs;
            }
        }
        Ok(r)
    }

    /// The policy step and the value regression; returns the logged values.
    fn update(&mut self, r: &Rollout) -> Result<Vec<(String, f64)>> {
        let c = self.config.clone();
        let n = r.rewards.len();
        let obs_dim = self.obs.len();
        let last_value = self.value_of(&self.obs)?;
        let est = gae(&r.rewards, &r.values, &r.done, last_value, c.gamma, c.gae_lambda);
        let mut adv = est.advantages.clone();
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
        let obs = Tensor::from_vec(&[n, obs_dim], r.obs.clone())?;
        // Policy: natural gradient step with a KL line search.
        let old_mean = self.policy.means(&obs)?;
        let old_log_std = self.policy.log_std.clone();
        let old_logp: Vec<f64> = (0..n)
            .map(|i| {
                let d = old_log_std.len();
                log_prob(old_mean.row(i), &old_log_std, &r.actions[i * d..(i + 1) * d])
            })
            .collect();
        let (objective, grad) = self.policy.surrogate_grad(&obs, &r.actions, &adv, &old_logp)?;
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
            let d = old_log_std.len();
            new_objective = (0..n)
                .map(|i| {
                    let lp = log_prob(
                        new_mean.row(i),
                        &self.policy.log_std,
                        &r.actions[i * d..(i + 1) * d],
                    );
                    (lp - old_logp[i]).exp() * f64::from(adv[i])
                })
                .sum::<f64>()
                / n as f64;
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
        let mut order: Vec<usize> = (0..n).collect();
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
        Ok(vec![
            ("kl".into(), kl),
            ("policy_improvement".into(), new_objective - objective),
            ("line_search_success".into(), if accepted { 1.0 } else { 0.0 }),
            ("value_loss".into(), value_loss / f64::from(batches.max(1))),
            ("std".into(), f64::from(self.policy.log_std[0]).exp()),
        ])
    }
}

impl<E: Env<Action = [f32]>> Agent for Trpo<E> {
    type Env = E;

    /// Runs iterations (rollout + update) while fewer than `min(until, total_steps)` steps have
    /// been taken; `before_iteration(i, env)` runs before iteration `i`'s rollout.
    fn learn(&mut self, until: u64, callback: &mut dyn Callback<E>) -> Result<()> {
        let until = until.min(self.config.total_steps);
        while self.step < until {
            callback.before_iteration(self.iteration, &mut self.env);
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
        &self.env
    }

    fn save_checkpoint(&self, path: &Path) -> Result<()>
    where
        E: Serialize,
    {
        let state = TrpoState {
            config: self.config.clone(),
            env: &self.env,
            eval_env: &self.eval_env,
            policy: Floats(self.policy.flat()),
            value: Floats(params::values(&self.value)),
            adam: self.adam.state().clone(),
            rng: self.rng.clone(),
            step: self.step,
            iteration: self.iteration,
            obs: Floats(self.obs.clone()),
            episode_return: self.episode_return,
            episode_length: self.episode_length,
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
        let (obs_dim, act_dim) = dims(&state.env)?;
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
        Ok(Self {
            adam: Adam::resume(value_adam(state.config.learning_rate), state.adam, &value)?,
            config: state.config,
            env: state.env,
            eval_env: state.eval_env,
            policy,
            value,
            rng: state.rng,
            step: state.step,
            iteration: state.iteration,
            obs: state.obs.0,
            episode_return: state.episode_return,
            episode_length: state.episode_length,
            log: state.log,
        })
    }
}
