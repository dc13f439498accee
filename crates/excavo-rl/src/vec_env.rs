//! N copies of an env stepped together, with automatic reset (stable-baselines3's `VecEnv`
//! semantics: a finished copy is reset at once and its last observation kept in `final_obs`).

use crate::{Env, Result, Space};

/// What one step of all copies returns.
#[derive(Clone, Debug, PartialEq)]
pub struct VecStep {
    /// Observation of each copy after the step (the first of a new episode where one ended).
    pub obs: Vec<Vec<f32>>,
    /// Rewards.
    pub rewards: Vec<f64>,
    /// Terminal flags.
    pub terminated: Vec<bool>,
    /// Truncation flags.
    pub truncated: Vec<bool>,
    /// The last observation of each episode that ended in this step (to bootstrap truncations).
    pub final_obs: Vec<Option<Vec<f32>>>,
}

/// `n` copies of one env.
#[derive(Clone, Debug)]
pub struct VecEnv<E> {
    envs: Vec<E>,
}

impl<E: Env> VecEnv<E> {
    /// `n` copies made by `make(i)`.
    pub fn new(n: usize, make: impl FnMut(usize) -> E) -> Self {
        Self { envs: (0..n).map(make).collect() }
    }

    /// Number of copies.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// Whether there are no copies.
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// The copies.
    pub fn envs(&self) -> &[E] {
        &self.envs
    }

    /// The observation space of the copies.
    pub fn observation_space(&self) -> Option<Space> {
        self.envs.first().map(Env::observation_space)
    }

    /// Resets every copy; copy `i` is seeded `seed + i` when a seed is given.
    pub fn reset(&mut self, seed: Option<u64>) -> Result<Vec<Vec<f32>>> {
        let mut out = Vec::with_capacity(self.envs.len());
        for (i, env) in self.envs.iter_mut().enumerate() {
            out.push(env.reset(seed.map(|s| s.wrapping_add(i as u64)))?.0);
        }
        Ok(out)
    }

    /// Steps copy `i` with `actions[i]`; copies whose episode ended are reset.
    pub fn step<A: std::borrow::Borrow<E::Action>>(&mut self, actions: &[A]) -> Result<VecStep> {
        let n = self.envs.len();
        if actions.len() != n {
            return Err(crate::Error::InvalidAction {
                env: "VecEnv",
                reason: format!("{} actions for {n} envs", actions.len()),
            });
        }
        let mut out = VecStep {
            obs: Vec::with_capacity(n),
            rewards: Vec::with_capacity(n),
            terminated: Vec::with_capacity(n),
            truncated: Vec::with_capacity(n),
            final_obs: Vec::with_capacity(n),
        };
        for (env, action) in self.envs.iter_mut().zip(actions) {
            let step = env.step(action.borrow())?;
            out.rewards.push(step.reward);
            out.terminated.push(step.terminated);
            out.truncated.push(step.truncated);
            if step.done() {
                out.final_obs.push(Some(step.obs));
                out.obs.push(env.reset(None)?.0);
            } else {
                out.final_obs.push(None);
                out.obs.push(step.obs);
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::cartpole_v1;

    #[test]
    fn finished_copies_reset_and_keep_their_final_observation() {
        let mut venv = VecEnv::new(2, |_| cartpole_v1());
        venv.reset(Some(1)).unwrap();
        let mut ended = 0;
        for _ in 0..200 {
            let step = venv.step(&[0usize, 0]).unwrap();
            for i in 0..2 {
                if step.terminated[i] {
                    ended += 1;
                    assert!(step.final_obs[i].is_some());
                    assert!(step.obs[i].iter().all(|v| v.abs() <= 0.05));
                }
            }
        }
        assert!(ended >= 4, "always pushing left ends episodes quickly ({ended})");
    }
}
