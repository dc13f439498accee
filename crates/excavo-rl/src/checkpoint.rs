//! Checkpoints: a trainer's whole state as one JSON document, written atomically, from which a
//! resumed run continues bit-identically.
//!
//! f32 arrays (weights, optimiser moments, replay memory) are stored as their IEEE bit patterns
//! ([`bits`]), so that nothing depends on decimal round-tripping; the optimiser in excavo-nn's
//! [`AdamState`]; generators as their stream positions ([`crate::SerdeRng`]); the env as whatever
//! its own `Serialize` writes. A checkpoint is parsed and checked whole before a trainer is built
//! from it.

use std::path::Path;

use excavo_nn::layers::Mlp;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::log::TrainingLog;
use crate::{Error, Result, params};

/// Serde helpers storing `f32` vectors as `u32` bit patterns (excavo-nn's, shared by every
/// checkpoint).
pub use excavo_nn::io::f32_bits as bits;

/// A flat f32 vector stored as bit patterns.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Floats(#[serde(with = "bits")] pub Vec<f32>);

/// Adam's state in a checkpoint: excavo-nn's one format.
pub use excavo_nn::optim::AdamState;

/// Loads flat `values` into `mlp`, checking the count (a checkpoint from another architecture
/// is an error, not a panic).
pub(crate) fn restore_mlp(mlp: &mut Mlp, values: &Floats, path: &Path, what: &str) -> Result<()> {
    let n = params::values(mlp).len();
    if values.0.len() != n {
        return Err(Error::BadCheckpoint {
            path: path.to_path_buf(),
            reason: format!("{what} has {} parameters, the config's network {n}", values.0.len()),
        });
    }
    params::set_values(mlp, &values.0);
    Ok(())
}

/// Where a checkpoint's step counters stand: the trainer's env steps, the lengths (and returns)
/// of the episodes in progress, and the log of finished ones.
pub(crate) struct StepCounters<'a> {
    /// Env steps the trainer has taken.
    pub steps: u64,
    /// The episodes in progress: length and running return, one per env copy.
    pub in_progress: &'a [(u64, f64)],
    /// The finished episodes.
    pub log: &'a TrainingLog,
    /// The env's time limit, where it has one.
    pub max_episode: Option<u64>,
}

impl StepCounters<'_> {
    /// Checks the counters against each other: every episode (finished or in progress) within
    /// the time limit and the steps taken, the log in order, and every step counted once — the
    /// finished episodes' lengths and those in progress add up to `steps`. The arithmetic is
    /// checked, so no counter can overflow on the way.
    pub(crate) fn check(&self) -> std::result::Result<(), String> {
        let limit = self.max_episode.unwrap_or(u64::MAX);
        let mut counted: u64 = 0;
        for (i, &(length, ret)) in self.in_progress.iter().enumerate() {
            if length > limit || length > self.steps || !ret.is_finite() {
                return Err(format!(
                    "episode in progress {i}: length {length} (time limit {limit}, {} steps \
                     taken), return {ret}",
                    self.steps
                ));
            }
            counted = counted.checked_add(length).ok_or("episode lengths overflow")?;
        }
        let mut previous = 0;
        for (i, e) in self.log.episodes.iter().enumerate() {
            let fits = e.length >= 1
                && e.length <= limit
                && e.length <= e.step
                && e.step >= previous
                && e.step <= self.steps
                && e.ret.is_finite();
            if !fits {
                return Err(format!(
                    "logged episode {i}: length {} ending at step {} (the one before at \
                     {previous}, {} steps taken, time limit {limit}), return {}",
                    e.length, e.step, self.steps, e.ret
                ));
            }
            previous = e.step;
            counted = counted.checked_add(e.length).ok_or("episode lengths overflow")?;
        }
        if counted != self.steps {
            return Err(format!(
                "{} steps taken, but the episodes (finished and in progress) hold {counted}",
                self.steps
            ));
        }
        let mut previous = 0;
        for (i, u) in self.log.updates.iter().enumerate() {
            if u.step < previous || u.step > self.steps {
                return Err(format!(
                    "logged update {i} at step {} (the one before at {previous}, {} steps taken)",
                    u.step, self.steps
                ));
            }
            previous = u.step;
        }
        Ok(())
    }
}

/// Checks that the optimiser took exactly `expected` steps (`None`: the expected count itself
/// overflows, so no checkpoint can hold it).
pub(crate) fn check_optimiser_steps(
    adam: &AdamState,
    expected: Option<u64>,
) -> std::result::Result<(), String> {
    match expected {
        Some(n) if n == adam.step => Ok(()),
        Some(n) => {
            Err(format!("the optimiser took {} steps; the run's counters imply {n}", adam.step))
        }
        None => Err(format!("the optimiser's {} steps cannot be a run's", adam.step)),
    }
}

/// Writes `state` as JSON to `path`, atomically.
pub fn save_json<T: Serialize>(path: &Path, state: &T) -> Result<()> {
    let text = serde_json::to_vec(state).map_err(|e| Error::BadCheckpoint {
        path: path.to_path_buf(),
        reason: format!("cannot serialise: {e}"),
    })?;
    crate::log::write_atomic(path, &text)
}

/// Reads a JSON checkpoint; a truncated or foreign file is [`Error::BadCheckpoint`] with the
/// line and column where parsing stopped.
pub fn load_json<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let bytes =
        std::fs::read(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
    serde_json::from_slice(&bytes)
        .map_err(|e| Error::BadCheckpoint { path: path.to_path_buf(), reason: e.to_string() })
}
