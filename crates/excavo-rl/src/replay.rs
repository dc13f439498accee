//! A ring-buffer replay memory of transitions, sampled uniformly.

use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::ChaCha8Rng;

/// Transitions `(obs, action, reward, next_obs, terminated)` in flat arrays; the oldest is
/// overwritten when full. (A truncated transition is stored as not terminated, so that its
/// target bootstraps: stable-baselines3's `handle_timeout_termination`.)
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReplayBuffer {
    capacity: usize,
    obs_dim: usize,
    #[serde(with = "crate::checkpoint::bits")]
    obs: Vec<f32>,
    #[serde(with = "crate::checkpoint::bits")]
    next_obs: Vec<f32>,
    actions: Vec<u32>,
    #[serde(with = "crate::checkpoint::bits")]
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    /// Where the next transition goes.
    head: usize,
    len: usize,
}

/// A sampled minibatch, rows aligned.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Batch {
    /// `[n, obs_dim]` row-major.
    pub obs: Vec<f32>,
    /// `[n, obs_dim]` row-major.
    pub next_obs: Vec<f32>,
    /// Actions.
    pub actions: Vec<u32>,
    /// Rewards.
    pub rewards: Vec<f32>,
    /// Terminal flags.
    pub terminated: Vec<bool>,
}

impl ReplayBuffer {
    /// An empty buffer for `capacity` transitions of `obs_dim`-vectors.
    pub fn new(capacity: usize, obs_dim: usize) -> Self {
        Self {
            capacity,
            obs_dim,
            obs: vec![0.0; capacity * obs_dim],
            next_obs: vec![0.0; capacity * obs_dim],
            actions: vec![0; capacity],
            rewards: vec![0.0; capacity],
            terminated: vec![false; capacity],
            head: 0,
            len: 0,
        }
    }

    /// Checks that a buffer read from a checkpoint fits a run: `capacity` transitions of
    /// `obs_dim` values, its arrays of those sizes, its head and length inside it, its actions
    /// below `n_actions`, its values finite.
    pub fn check_fits(
        &self,
        capacity: usize,
        obs_dim: usize,
        n_actions: usize,
    ) -> Result<(), String> {
        if self.capacity != capacity || self.obs_dim != obs_dim {
            return Err(format!(
                "replay buffer of {} x {}, the run needs {capacity} x {obs_dim}",
                self.capacity, self.obs_dim
            ));
        }
        let n = capacity.saturating_mul(obs_dim);
        let sizes_ok = self.obs.len() == n
            && self.next_obs.len() == n
            && self.actions.len() == capacity
            && self.rewards.len() == capacity
            && self.terminated.len() == capacity;
        if !sizes_ok {
            return Err("replay arrays do not match its capacity".into());
        }
        if self.head >= capacity
            || self.len > capacity
            || (self.len < capacity && self.head != self.len)
        {
            return Err(format!(
                "replay head {} / length {} do not fit capacity {capacity}",
                self.head, self.len
            ));
        }
        if self.actions[..self.len].iter().any(|a| *a as usize >= n_actions) {
            return Err(format!("replay holds an action outside 0..{n_actions}"));
        }
        let m = self.len * obs_dim;
        let finite =
            self.obs[..m].iter().chain(&self.next_obs[..m]).chain(&self.rewards[..self.len]);
        if finite.into_iter().any(|v| !v.is_finite()) {
            return Err("replay holds non-finite values".into());
        }
        Ok(())
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether it holds none.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Stores one transition.
    pub fn push(
        &mut self,
        obs: &[f32],
        action: usize,
        reward: f32,
        next_obs: &[f32],
        terminated: bool,
    ) {
        let (i, d) = (self.head, self.obs_dim);
        self.obs[i * d..(i + 1) * d].copy_from_slice(obs);
        self.next_obs[i * d..(i + 1) * d].copy_from_slice(next_obs);
        self.actions[i] = action as u32;
        self.rewards[i] = reward;
        self.terminated[i] = terminated;
        self.head = (self.head + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// Samples `n` transitions uniformly with replacement into `batch`.
    pub fn sample_into(&self, n: usize, rng: &mut ChaCha8Rng, batch: &mut Batch) {
        let d = self.obs_dim;
        batch.obs.clear();
        batch.next_obs.clear();
        batch.actions.clear();
        batch.rewards.clear();
        batch.terminated.clear();
        for _ in 0..n {
            let i = rng.random_range(0..self.len);
            batch.obs.extend_from_slice(&self.obs[i * d..(i + 1) * d]);
            batch.next_obs.extend_from_slice(&self.next_obs[i * d..(i + 1) * d]);
            batch.actions.push(self.actions[i]);
            batch.rewards.push(self.rewards[i]);
            batch.terminated.push(self.terminated[i]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng_from_seed;

    #[test]
    fn ring_overwrites_the_oldest() {
        let mut buf = ReplayBuffer::new(3, 1);
        for k in 0..5 {
            buf.push(&[k as f32], k, k as f32, &[k as f32 + 1.0], false);
        }
        assert_eq!(buf.len(), 3);
        let mut batch = Batch::default();
        buf.sample_into(200, &mut rng_from_seed(0), &mut batch);
        let mut seen: Vec<u32> = batch.actions.clone();
        seen.sort_unstable();
        seen.dedup();
        assert_eq!(seen, [2, 3, 4]);
        for (o, n) in batch.obs.iter().zip(&batch.next_obs) {
            assert_eq!(*n, o + 1.0);
        }
    }
}
