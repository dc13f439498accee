//! The one shape every trainer has ([`Agent`]): it owns its training and evaluation envs, learns
//! until a number of env steps (`learn`), evaluates its greedy or mean policy on seeded episodes
//! (`evaluate`), and saves and resumes its whole state (`save_checkpoint`, `load_checkpoint`), so
//! that an interrupted run resumed from its checkpoint ends bit-identical to an uninterrupted one.
//!
//! Progress everywhere counts env steps; [`Callback`] receives it, and may change the env before
//! each iteration (egli-m545's curriculum ramps its reward coefficients this way).

use std::path::Path;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::log::TrainingLog;
use crate::{Env, Result};

pub use excavo_sim::stage::Progress;

/// What a trainer calls back while learning. Both methods do nothing by default.
pub trait Callback<E> {
    /// After every finished episode and every update; `done` counts env steps.
    fn on_progress(&mut self, _progress: &Progress) {}

    /// Before iteration `iteration` (a TRPO rollout, a Q-learning episode, a DQN episode) with the
    /// env it will run on; a trainer with several env copies calls it once per copy.
    fn before_iteration(&mut self, _iteration: u64, _env: &mut E) {}
}

/// No callbacks.
impl<E> Callback<E> for () {}

/// A progress closure as a [`Callback`].
pub struct OnProgress<F>(pub F);

impl<E, F: FnMut(&Progress)> Callback<E> for OnProgress<F> {
    fn on_progress(&mut self, progress: &Progress) {
        (self.0)(progress)
    }
}

/// An iteration hook (a curriculum) as a [`Callback`].
pub struct BeforeIteration<F>(pub F);

impl<E, F: FnMut(u64, &mut E)> Callback<E> for BeforeIteration<F> {
    fn before_iteration(&mut self, iteration: u64, env: &mut E) {
        (self.0)(iteration, env)
    }
}

/// The episodes of an evaluation.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    /// Undiscounted return per episode.
    pub returns: Vec<f64>,
    /// Length per episode (steps).
    pub lengths: Vec<u64>,
}

impl Evaluation {
    /// The mean return (0 without episodes).
    pub fn mean_return(&self) -> f64 {
        if self.returns.is_empty() {
            0.0
        } else {
            self.returns.iter().sum::<f64>() / self.returns.len() as f64
        }
    }
}

/// A trainer over env `Self::Env`.
pub trait Agent {
    /// The env it learns in.
    type Env: Env;

    /// Learns until `until_steps` env steps have been taken in all (or the config's total, if
    /// smaller). Calling it again continues where it stopped.
    fn learn(&mut self, until_steps: u64, callback: &mut dyn Callback<Self::Env>) -> Result<()>;

    /// Runs `episodes` episodes of the greedy (or mean) policy on the evaluation env, episode `i`
    /// reset from seed `first_seed + i`; training state is not touched.
    fn evaluate(&mut self, episodes: u64, first_seed: u64) -> Result<Evaluation>;

    /// Env steps taken.
    fn steps(&self) -> u64;

    /// What training logged.
    fn log(&self) -> &TrainingLog;

    /// The training env.
    fn env(&self) -> &Self::Env;

    /// Writes the whole state to `path` (JSON, atomically).
    fn save_checkpoint(&self, path: &Path) -> Result<()>
    where
        Self::Env: Serialize;

    /// Resumes from [`Agent::save_checkpoint`]'s file; the loaded state is checked whole before
    /// anything is returned.
    fn load_checkpoint(path: &Path) -> Result<Self>
    where
        Self: Sized,
        Self::Env: DeserializeOwned;
}

/// Runs `episodes` episodes of `env`, episode `i` reset from seed `first_seed + i`, acting with
/// `policy(obs)` (every trainer's evaluation).
pub fn run_episodes<E, A>(
    env: &mut E,
    episodes: u64,
    first_seed: u64,
    mut policy: impl FnMut(&[f32]) -> Result<A>,
) -> Result<Evaluation>
where
    E: Env + ?Sized,
    A: std::borrow::Borrow<E::Action>,
{
    let mut eval = Evaluation::default();
    for i in 0..episodes {
        let (mut obs, _) = env.reset(Some(first_seed.wrapping_add(i)))?;
        let (mut ret, mut length) = (0.0, 0u64);
        loop {
            let step = env.step(policy(&obs)?.borrow())?;
            ret += step.reward;
            length += 1;
            if step.done() {
                break;
            }
            obs = step.obs;
        }
        eval.returns.push(ret);
        eval.lengths.push(length);
    }
    Ok(eval)
}

/// The progress of a trainer: `steps` of `total` env steps, the recent mean training return.
pub(crate) fn progress(steps: u64, total: u64, log: &TrainingLog) -> Progress {
    Progress {
        done: steps,
        total,
        unit: "env steps",
        metric: log.recent_return(100).map(|r| ("return", r)),
    }
}
