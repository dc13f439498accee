//! The environment interface, with Gymnasium's semantics.
//!
//! `reset(seed)` starts an episode (re-seeding the env's generator when a seed is given, as
//! `env.reset(seed=...)` does); `step(action)` returns the next observation, the reward, and the
//! two ways an episode ends: `terminated` (a terminal state of the MDP: no bootstrapping past it)
//! and `truncated` (cut off from outside, e.g. by a time limit: the value of the next state still
//! counts). Stepping with an action outside the action space is an [`Error::InvalidAction`], not
//! a panic or a silent clamp.

use std::collections::BTreeMap;

use crate::{Error, Result, Space};

/// Extra facts about a step, by name (Gymnasium's `info` dict, numbers only).
pub type Info = BTreeMap<&'static str, f64>;

/// What one step returns.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    /// The observation after the step.
    pub obs: Vec<f32>,
    /// The reward for the step.
    pub reward: f64,
    /// The episode reached a terminal state.
    pub terminated: bool,
    /// The episode was cut off (time limit) in a non-terminal state.
    pub truncated: bool,
    /// Extra facts.
    pub info: Info,
}

impl Step {
    /// Whether the episode is over either way.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// One action per env for [`Env::step_all`] (an error naming the env otherwise).
pub(crate) fn check_counts<E: Env>(envs: &[E], actions: usize) -> Result<()> {
    if envs.len() == actions {
        return Ok(());
    }
    Err(Error::InvalidAction {
        env: envs.first().map_or("step_all", |e| e.name()),
        reason: format!("{actions} actions for {} envs", envs.len()),
    })
}

/// A reinforcement-learning environment.
///
/// `Action` is `usize` for discrete action spaces and `[f32]` for boxes.
pub trait Env {
    /// The action type.
    type Action: ?Sized;

    /// The env's name (for errors and logs).
    fn name(&self) -> &'static str;

    /// The space observations lie in.
    fn observation_space(&self) -> Space;

    /// The space actions must lie in.
    fn action_space(&self) -> Space;

    /// Starts an episode; `Some(seed)` re-seeds the env's generator first.
    fn reset(&mut self, seed: Option<u64>) -> Result<(Vec<f32>, Info)>;

    /// Advances one step.
    fn step(&mut self, action: &Self::Action) -> Result<Step>;

    /// The most steps an episode can last (its time limit), where the env has one. Trainers
    /// check a resumed checkpoint's episode lengths against it.
    fn max_episode_steps(&self) -> Option<u64> {
        None
    }

    /// Checks the env's own state after it was read back from a checkpoint: its counters within
    /// its limits, its statistics finite. The reason names the field; the default has nothing to
    /// check.
    fn check_restored(&self) -> std::result::Result<(), String> {
        Ok(())
    }

    /// Advances each of `envs` one step with its action in `actions` (no resets): what a
    /// trainer with several copies of an env calls. The default steps them one by one; an env
    /// whose step is one batched computation over all copies (the learned M545 simulator's
    /// actuator model) overrides it, with the results of stepping them one by one up to
    /// floating-point summation order.
    fn step_all(envs: &mut [Self], actions: &[&Self::Action]) -> Result<Vec<Step>>
    where
        Self: Sized,
    {
        check_counts(envs, actions.len())?;
        envs.iter_mut().zip(actions).map(|(env, action)| env.step(action)).collect()
    }
}

/// Checks a discrete action against `Discrete(n)`.
pub fn check_discrete(env: &'static str, action: usize, n: usize) -> Result<()> {
    if action < n {
        Ok(())
    } else {
        Err(Error::InvalidAction { env, reason: format!("action {action} not in 0..{n}") })
    }
}

/// Checks a continuous action's length and finiteness (bounds are the env's business: most
/// clip, as Gymnasium's do).
pub fn check_continuous(env: &'static str, action: &[f32], dim: usize) -> Result<()> {
    if action.len() != dim {
        return Err(Error::InvalidAction {
            env,
            reason: format!("expected {dim} components, got {}", action.len()),
        });
    }
    if let Some(i) = action.iter().position(|a| !a.is_finite()) {
        return Err(Error::InvalidAction {
            env,
            reason: format!("component {i} is not finite ({})", action[i]),
        });
    }
    Ok(())
}
