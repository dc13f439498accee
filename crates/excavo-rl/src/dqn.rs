//! DQN (Mnih et al. 2015) as stable-baselines3 runs it: a replay memory, an online Q-network
//! trained on `r + gamma (1 - terminated) max_a' Q_target(s', a')` with Huber (or MSE) loss,
//! Adam and gradient clipping, a target network updated by Polyak averaging every
//! `target_update_interval` steps, and epsilon-greedy exploration decaying linearly over the
//! first `exploration_fraction` of training (random actions before `learning_starts`).
//! Optionally Double DQN (van Hasselt et al. 2016), which stable-baselines3's DQN does not have:
//! the online network picks the next action and the target network values it.

use std::path::Path;

use excavo_nn::layers::{Mlp, MlpConfig};
use excavo_nn::optim::{Adam, AdamConfig, clip_grad_norm};
use excavo_nn::{Module, Tensor, loss};
use rand::RngExt;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::agent::{Agent, Callback, Evaluation, progress, run_episodes};
use crate::checkpoint::{
    AdamState, Floats, StepCounters, check_optimiser_steps, load_json, restore_mlp, save_json,
};
use crate::log::{TrainingLog, UpdateRecord};
use crate::replay::{Batch, ReplayBuffer};
use crate::{Env, Error, Result, SerdeRng, Space, params};

/// The regression loss on the TD target.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum QLoss {
    /// Smooth L1 with delta 1 (stable-baselines3's default).
    Huber,
    /// Squared error.
    Mse,
}

/// DQN's hyper-parameters (stable-baselines3's names and meanings).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DqnConfig {
    /// Env steps to train for.
    pub total_steps: u64,
    /// Adam's learning rate.
    pub learning_rate: f64,
    /// Replay capacity.
    pub buffer_size: usize,
    /// Steps of random actions before learning starts.
    pub learning_starts: u64,
    /// Minibatch size.
    pub batch_size: usize,
    /// Polyak coefficient (1 = hard copy).
    pub tau: f32,
    /// Discount.
    pub gamma: f32,
    /// Train every this many env steps ...
    pub train_freq: u64,
    /// ... with this many gradient steps.
    pub gradient_steps: usize,
    /// Update the target network every this many env steps.
    pub target_update_interval: u64,
    /// Fraction of `total_steps` over which epsilon decays.
    pub exploration_fraction: f64,
    /// Epsilon at the start.
    pub exploration_initial_eps: f64,
    /// Epsilon after the decay.
    pub exploration_final_eps: f64,
    /// Gradient clipping by global norm.
    pub max_grad_norm: f32,
    /// Hidden widths of the ReLU Q-network.
    pub hidden: Vec<usize>,
    /// TD loss.
    pub loss: QLoss,
    /// Double DQN's target `r + gamma Q_target(s', argmax_a' Q(s', a'))` in place of the max
    /// over the target network, which over-estimates where the values are noisy (absent in a
    /// config = false, stable-baselines3's DQN; not written when false, so that configs and
    /// stage hashes from before it existed stay as they were).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub double_q: bool,
    /// Evaluate the greedy policy every this many steps and at the end (0 = never).
    pub eval_every: u64,
    /// Episodes per evaluation.
    pub eval_episodes: u64,
    /// Seed of initialisation, exploration, sampling and env resets.
    pub seed: u64,
}

impl Default for DqnConfig {
    /// stable-baselines3's `DQN` defaults (lr 1e-4, buffer 10^6, learning starts 100, batch 32,
    /// hard target update every 10,000 steps, train every 4 steps, epsilon 1 -> 0.05 over the
    /// first 10 %, 64 x 64 ReLU, Huber, gradient clip 10) over 100,000 steps (stable-baselines3
    /// takes the total from `learn`), no periodic evaluation.
    fn default() -> Self {
        Self {
            total_steps: 100_000,
            learning_rate: 1e-4,
            buffer_size: 1_000_000,
            learning_starts: 100,
            batch_size: 32,
            tau: 1.0,
            gamma: 0.99,
            train_freq: 4,
            gradient_steps: 1,
            target_update_interval: 10_000,
            exploration_fraction: 0.1,
            exploration_initial_eps: 1.0,
            exploration_final_eps: 0.05,
            max_grad_norm: 10.0,
            hidden: vec![64, 64],
            loss: QLoss::Huber,
            double_q: false,
            eval_every: 0,
            eval_episodes: 10,
            seed: 0,
        }
    }
}

impl DqnConfig {
    /// The RL Baselines3 Zoo's tuned CartPole-v1 settings (256 x 256, updates in bursts) over a
    /// 100,000-step budget, keeping the zoo's 8,000-step epsilon decay (its fraction 0.16 of
    /// 50,000 steps).
    pub fn cartpole_zoo() -> Self {
        Self {
            total_steps: 100_000,
            learning_rate: 2.3e-3,
            buffer_size: 100_000,
            learning_starts: 1_000,
            batch_size: 64,
            tau: 1.0,
            gamma: 0.99,
            train_freq: 256,
            gradient_steps: 128,
            target_update_interval: 10,
            exploration_fraction: 0.08,
            exploration_initial_eps: 1.0,
            exploration_final_eps: 0.04,
            max_grad_norm: 10.0,
            hidden: vec![256, 256],
            loss: QLoss::Huber,
            double_q: false,
            eval_every: 5_000,
            eval_episodes: 10,
            seed: 0,
        }
    }

    /// cloud-rassor's Table 2: lr 2.7e-4, epsilon 0.1, gamma 0.99, tau 0.01, buffer 50,000,
    /// 2 x 64; the rest stable-baselines3's defaults with an update every step (the paper names
    /// no other values; epsilon 0.1 is read as the final exploration rate).
    pub fn cloud_rassor() -> Self {
        Self {
            total_steps: 189_000,
            learning_rate: 2.7e-4,
            buffer_size: 50_000,
            learning_starts: 100,
            batch_size: 32,
            tau: 0.01,
            gamma: 0.99,
            train_freq: 1,
            gradient_steps: 1,
            target_update_interval: 1,
            exploration_fraction: 0.1,
            exploration_initial_eps: 1.0,
            exploration_final_eps: 0.1,
            max_grad_norm: 10.0,
            hidden: vec![64, 64],
            loss: QLoss::Huber,
            double_q: false,
            eval_every: 10_000,
            eval_episodes: 10,
            seed: 0,
        }
    }

    /// Checks the ranges.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, reason: &str| {
            Err(Error::InvalidConfig { field: field.into(), reason: reason.into() })
        };
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return bad("learning_rate", "must be finite and > 0");
        }
        if self.buffer_size == 0 || self.batch_size == 0 || self.train_freq == 0 {
            return bad("buffer_size/batch_size/train_freq", "must be > 0");
        }
        if self.buffer_size > MAX_BUFFER {
            return bad("buffer_size", "at most 10^8 transitions");
        }
        if self.batch_size > 1 << 20 || self.gradient_steps > 10_000 {
            return bad("batch_size/gradient_steps", "at most 2^20 and 10,000");
        }
        if self.target_update_interval == 0 {
            return bad("target_update_interval", "must be > 0");
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return bad("tau", "must be in (0, 1]");
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return bad("gamma", "must be in [0, 1]");
        }
        for (field, eps) in [
            ("exploration_initial_eps", self.exploration_initial_eps),
            ("exploration_final_eps", self.exploration_final_eps),
            ("exploration_fraction", self.exploration_fraction),
        ] {
            if !(0.0..=1.0).contains(&eps) {
                return bad(field, "must be in [0, 1]");
            }
        }
        if !(self.max_grad_norm.is_finite() && self.max_grad_norm > 0.0) {
            return bad("max_grad_norm", "must be finite and > 0");
        }
        excavo_nn::layers::mlp::check_widths("hidden", &self.hidden)?;
        if self.total_steps > crate::MAX_TOTAL_STEPS {
            return bad("total_steps", "at most 10^9 env steps");
        }
        // (A target update interval past the total keeps the target network at its
        // initialisation: stable-baselines3 accepts it, and so do we.)
        for (field, v) in
            [("learning_starts", self.learning_starts), ("train_freq", self.train_freq)]
        {
            if v >= self.total_steps.max(1) {
                return bad(field, "must be below total_steps (past it nothing is learned)");
            }
        }
        if self.eval_episodes > crate::MAX_EVAL_EPISODES
            || (self.eval_every > 0 && self.eval_episodes == 0)
        {
            return bad("eval_episodes", "1 to 100,000 where eval_every > 0");
        }
        if self.gradient_steps == 0 {
            return bad("gradient_steps", "must be > 0 (0 never learns)");
        }
        Ok(())
    }

    /// Adam steps taken after `step` env steps: `gradient_steps` at every `train_freq`-th step
    /// past `learning_starts` (`None` if the count overflows).
    pub fn optimiser_steps(&self, step: u64) -> Option<u64> {
        let updates = if step > self.learning_starts {
            step / self.train_freq - self.learning_starts / self.train_freq
        } else {
            0
        };
        updates.checked_mul(self.gradient_steps as u64)
    }

    /// Epsilon after `step` env steps.
    pub fn epsilon(&self, step: u64) -> f64 {
        let ramp = self.exploration_fraction * self.total_steps as f64;
        let progress = if ramp <= 0.0 { 1.0 } else { (step as f64 / ramp).min(1.0) };
        self.exploration_initial_eps
            + (self.exploration_final_eps - self.exploration_initial_eps) * progress
    }
}

/// Most transitions a replay memory may hold.
pub const MAX_BUFFER: usize = 100_000_000;

/// A DQN run over env `E` (discrete actions, box or finite observations).
pub struct Dqn<E> {
    config: DqnConfig,
    env: E,
    eval_env: E,
    q: Mlp,
    target: Mlp,
    adam: Adam,
    replay: ReplayBuffer,
    rng: SerdeRng,
    step: u64,
    obs: Vec<f32>,
    episode_return: f64,
    episode_length: u64,
    log: TrainingLog,
    batch: Batch,
}

/// [`Dqn`]'s state in a checkpoint.
#[derive(Serialize, Deserialize)]
struct DqnState<E> {
    config: DqnConfig,
    env: E,
    eval_env: E,
    q: Floats,
    target: Floats,
    adam: AdamState,
    replay: ReplayBuffer,
    rng: SerdeRng,
    step: u64,
    obs: Floats,
    episode_return: f64,
    episode_length: u64,
    log: TrainingLog,
}

fn n_actions(space: &Space) -> Result<usize> {
    match space {
        Space::Discrete { n } => Ok(*n),
        other => Err(Error::UnsupportedSpace {
            algorithm: "DQN",
            needs: "a discrete action space",
            found: other.describe(),
        }),
    }
}

impl<E: Env<Action = usize>> Dqn<E> {
    /// A fresh run: networks initialised from the seed, `env` reset with it; `eval_env` is used
    /// for the periodic greedy evaluations.
    pub fn new(config: DqnConfig, mut env: E, eval_env: E) -> Result<Self> {
        config.validate()?;
        let actions = n_actions(&env.action_space())?;
        let obs_dim = env.observation_space().dim();
        if config.buffer_size.checked_mul(obs_dim).is_none_or(|n| n > 1 << 32) {
            return Err(Error::InvalidConfig {
                field: "buffer_size".into(),
                reason: format!(
                    "{} transitions of {obs_dim} values exceed 2^32 floats",
                    config.buffer_size
                ),
            });
        }
        let mut rng = SerdeRng::from_seed(config.seed);
        let net = MlpConfig::relu(obs_dim, &config.hidden, actions);
        let q = net.init(&mut rng.0)?;
        let target = q.clone();
        let (obs, _) = env.reset(Some(config.seed))?;
        Ok(Self {
            adam: Adam::new(AdamConfig::new(config.learning_rate)),
            replay: ReplayBuffer::new(config.buffer_size, obs_dim),
            config,
            env,
            eval_env,
            q,
            target,
            rng,
            step: 0,
            obs,
            episode_return: 0.0,
            episode_length: 0,
            log: TrainingLog::default(),
            batch: Batch::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &DqnConfig {
        &self.config
    }

    /// The online Q-network.
    pub fn q_network(&mut self) -> &mut Mlp {
        &mut self.q
    }

    /// The greedy action for `obs` (first of equal maxima).
    pub fn act_greedy(&self, obs: &[f32]) -> Result<usize> {
        greedy_action(&self.q, obs)
    }

    /// `gradient_steps` minibatch updates; returns the mean loss.
    fn gradient_steps(&mut self) -> Result<f32> {
        let (b, gamma) = (self.config.batch_size, self.config.gamma);
        let obs_dim = self.obs.len();
        let mut total = 0.0;
        for _ in 0..self.config.gradient_steps {
            self.replay.sample_into(b, &mut self.rng.0, &mut self.batch);
            let next = Tensor::from_vec(&[b, obs_dim], std::mem::take(&mut self.batch.next_obs))?;
            let next_q = self.target.forward(&next)?;
            let next_online =
                if self.config.double_q { Some(self.q.forward(&next)?) } else { None };
            self.batch.next_obs = next.into_vec();
            let a = next_q.cols();
            let targets = td_targets(
                &self.batch.rewards,
                &self.batch.terminated,
                &next_q,
                next_online.as_ref(),
                gamma,
            );
            let target = Tensor::from_vec(&[b, 1], targets)?;
            let obs = Tensor::from_vec(&[b, obs_dim], std::mem::take(&mut self.batch.obs))?;
            let actions = &self.batch.actions;
            let kind = self.config.loss;
            self.q.zero_grad();
            let value = self.q.train_step(&obs, &mut |pred| {
                let chosen: Vec<f32> = (0..b).map(|i| pred.row(i)[actions[i] as usize]).collect();
                let chosen = Tensor::from_vec(&[b, 1], chosen)?;
                let (value, g) = match kind {
                    QLoss::Huber => loss::huber(&chosen, &target, 1.0)?,
                    QLoss::Mse => loss::mse(&chosen, &target)?,
                };
                let mut grad = Tensor::zeros(&[b, a]);
                for ((row, &action), g) in grad.data_mut().chunks_mut(a).zip(actions).zip(g.data())
                {
                    row[action as usize] = *g;
                }
                Ok((value, grad))
            })?;
            self.batch.obs = obs.into_vec();
            if !value.is_finite() {
                return Err(Error::NonFinite { what: "loss", step: self.step });
            }
            let norm = clip_grad_norm(&mut self.q, self.config.max_grad_norm);
            if !norm.is_finite() {
                return Err(Error::NonFinite { what: "gradient", step: self.step });
            }
            self.adam.step(&mut self.q);
            total += value;
        }
        Ok(total / self.config.gradient_steps.max(1) as f32)
    }
}

/// The periodic evaluations' episodes start from seed `config.seed + EVAL_SEED_OFFSET` (the same
/// episodes at every evaluation, never the training episodes).
pub const EVAL_SEED_OFFSET: u64 = 1_000_000;

impl<E: Env<Action = usize>> Agent for Dqn<E> {
    type Env = E;

    fn learn(&mut self, until: u64, callback: &mut dyn Callback<E>) -> Result<()> {
        let until = until.min(self.config.total_steps);
        if self.episode_length == 0 {
            callback.before_iteration(self.log.episodes.len() as u64, &mut self.env);
        }
        let n = n_actions(&self.env.action_space())?;
        while self.step < until {
            let action = if self.step < self.config.learning_starts
                || self.rng.0.random::<f64>() < self.config.epsilon(self.step)
            {
                self.rng.0.random_range(0..n)
            } else {
                self.act_greedy(&self.obs)?
            };
            let step = self.env.step(&action)?;
            if step.obs.iter().any(|v| !v.is_finite()) || !step.reward.is_finite() {
                return Err(Error::NonFinite { what: "observation or reward", step: self.step });
            }
            self.replay.push(&self.obs, action, step.reward as f32, &step.obs, step.terminated);
            self.episode_return += step.reward;
            self.episode_length += 1;
            self.step += 1;
            if step.done() {
                self.log.end_episode(self.step, &mut self.episode_return, &mut self.episode_length);
                callback.before_iteration(self.log.episodes.len() as u64, &mut self.env);
                self.obs = self.env.reset(None)?.0;
                callback.on_progress(&progress(self.step, self.config.total_steps, &self.log));
            } else {
                self.obs = step.obs;
            }
            if self.step > self.config.learning_starts
                && self.step.is_multiple_of(self.config.train_freq)
            {
                let loss = self.gradient_steps()?;
                self.log.updates.push(UpdateRecord {
                    step: self.step,
                    values: vec![("loss".into(), f64::from(loss))],
                });
            }
            if self.step.is_multiple_of(self.config.target_update_interval) {
                params::polyak(&mut self.target, &self.q, self.config.tau);
            }
            let last = self.step == self.config.total_steps;
            if self.config.eval_every > 0
                && (self.step.is_multiple_of(self.config.eval_every) || last)
            {
                let seed = self.config.seed.wrapping_add(EVAL_SEED_OFFSET);
                let ret = self.evaluate(self.config.eval_episodes, seed)?.mean_return();
                self.log.updates.push(UpdateRecord {
                    step: self.step,
                    values: vec![("eval_return".into(), ret)],
                });
                callback.on_progress(&progress(self.step, self.config.total_steps, &self.log));
            }
        }
        Ok(())
    }

    fn evaluate(&mut self, episodes: u64, first_seed: u64) -> Result<Evaluation> {
        let q = &self.q;
        run_episodes(&mut self.eval_env, episodes, first_seed, |obs| greedy_action(q, obs))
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
        let state = DqnState {
            config: self.config.clone(),
            env: &self.env,
            eval_env: &self.eval_env,
            q: Floats(params::values(&self.q)),
            target: Floats(params::values(&self.target)),
            adam: self.adam.state().clone(),
            replay: self.replay.clone(),
            rng: self.rng.clone(),
            step: self.step,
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
        let state: DqnState<E> = load_json(path)?;
        state.config.validate()?;
        let actions = n_actions(&state.env.action_space())?;
        let obs_dim = state.env.observation_space().dim();
        let net = MlpConfig::relu(obs_dim, &state.config.hidden, actions);
        let mut q = net.init(&mut crate::rng_from_seed(0))?;
        let mut target = q.clone();
        restore_mlp(&mut q, &state.q, path, "q")?;
        restore_mlp(&mut target, &state.target, path, "target")?;
        state
            .replay
            .check_fits(state.config.buffer_size, obs_dim, actions)
            .map_err(|reason| Error::BadCheckpoint { path: path.to_path_buf(), reason })?;
        let bad = |reason: String| Error::BadCheckpoint { path: path.to_path_buf(), reason };
        if state.step > state.config.total_steps {
            return Err(bad(format!(
                "step {} is past the run's total of {}",
                state.step, state.config.total_steps
            )));
        }
        for (what, env) in [("env", &state.env), ("eval_env", &state.eval_env)] {
            env.check_restored().map_err(|reason| bad(format!("{what}: {reason}")))?;
        }
        StepCounters {
            steps: state.step,
            in_progress: &[(state.episode_length, state.episode_return)],
            log: &state.log,
            max_episode: state.env.max_episode_steps(),
        }
        .check()
        .map_err(bad)?;
        check_optimiser_steps(&state.adam, state.config.optimiser_steps(state.step))
            .map_err(bad)?;
        if state.obs.0.len() != obs_dim {
            return Err(Error::BadCheckpoint {
                path: path.to_path_buf(),
                reason: format!(
                    "the current observation has {} values, not {obs_dim}",
                    state.obs.0.len()
                ),
            });
        }
        Ok(Self {
            adam: Adam::resume(AdamConfig::new(state.config.learning_rate), state.adam, &q)?,
            config: state.config,
            env: state.env,
            eval_env: state.eval_env,
            q,
            target,
            replay: state.replay,
            rng: state.rng,
            step: state.step,
            obs: state.obs.0,
            episode_return: state.episode_return,
            episode_length: state.episode_length,
            log: state.log,
            batch: Batch::default(),
        })
    }
}

/// The action of largest `q(obs)` (first of equal maxima): the greedy policy of a Q-network.
pub fn greedy_action(q: &Mlp, obs: &[f32]) -> Result<usize> {
    let x = Tensor::from_vec(&[1, obs.len()], obs.to_vec())?;
    Ok(argmax(q.forward(&x)?.data()))
}

/// The TD targets of a minibatch: `r + gamma (1 - terminated) v'`, where `v'` is the largest of
/// `next_target`'s row, or with `next_online` (Double DQN) `next_target`'s value at the online
/// row's first largest.
fn td_targets(
    rewards: &[f32],
    terminated: &[bool],
    next_target: &Tensor,
    next_online: Option<&Tensor>,
    gamma: f32,
) -> Vec<f32> {
    (0..rewards.len())
        .map(|i| {
            let values = next_target.row(i);
            let next = match next_online {
                Some(online) => values[argmax(online.row(i))],
                None => values.iter().copied().fold(f32::NEG_INFINITY, f32::max),
            };
            let not_done = if terminated[i] { 0.0 } else { 1.0 };
            rewards[i] + not_done * gamma * next
        })
        .collect()
}

/// Index of the first maximum.
pub(crate) fn argmax(values: &[f32]) -> usize {
    let mut best = 0;
    for (i, &v) in values.iter().enumerate() {
        if v > values[best] {
            best = i;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn td_targets_take_the_max_or_the_target_value_at_the_online_choice() {
        let next_target = Tensor::from_vec(&[2, 3], vec![1.0, 5.0, 2.0, 4.0, 0.0, 3.0]).unwrap();
        // The online network prefers action 2 in row 0 and action 1 in row 1.
        let next_online = Tensor::from_vec(&[2, 3], vec![0.0, 1.0, 9.0, 0.0, 7.0, 7.0]).unwrap();
        let (rewards, done) = ([1.0, -1.0], [false, false]);
        assert_eq!(td_targets(&rewards, &done, &next_target, None, 0.5), vec![3.5, 1.0]);
        let double = td_targets(&rewards, &done, &next_target, Some(&next_online), 0.5);
        assert_eq!(double, vec![2.0, -1.0]);
        // A terminal transition's target is its reward under both.
        let done = [true, false];
        assert_eq!(td_targets(&rewards, &done, &next_target, None, 0.5)[0], 1.0);
        assert_eq!(td_targets(&rewards, &done, &next_target, Some(&next_online), 0.5)[0], 1.0);
    }
}
