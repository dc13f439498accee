//! What training records: one row per finished episode and one per update, written as CSV or
//! JSON (atomically).

use std::fmt::Write as _;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// A finished training episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// Env steps taken by the trainer when it ended.
    pub step: u64,
    /// Undiscounted return.
    pub ret: f64,
    /// Length in steps.
    pub length: u64,
}

/// One update (gradient step batch, TRPO iteration, or evaluation).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct UpdateRecord {
    /// Env steps at the update.
    pub step: u64,
    /// Named values (`loss`, `kl`, `eval_return`, ...).
    pub values: Vec<(String, f64)>,
}

/// Everything a training run logged.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainingLog {
    /// Finished episodes, in order.
    pub episodes: Vec<EpisodeRecord>,
    /// Updates, in order.
    pub updates: Vec<UpdateRecord>,
}

impl TrainingLog {
    /// Records the episode that ended at env step `step` with the running `ret` and `length`,
    /// and zeroes them for the next.
    pub fn end_episode(&mut self, step: u64, ret: &mut f64, length: &mut u64) {
        self.episodes.push(EpisodeRecord { step, ret: *ret, length: *length });
        (*ret, *length) = (0.0, 0);
    }

    /// Mean return of the last `n` episodes (`None` before the first).
    pub fn recent_return(&self, n: usize) -> Option<f64> {
        let tail = &self.episodes[self.episodes.len().saturating_sub(n)..];
        (!tail.is_empty()).then(|| tail.iter().map(|e| e.ret).sum::<f64>() / tail.len() as f64)
    }

    /// The latest value named `name` among the updates.
    pub fn last_value(&self, name: &str) -> Option<f64> {
        self.updates
            .iter()
            .rev()
            .find_map(|u| u.values.iter().find(|(k, _)| k == name).map(|(_, v)| *v))
    }

    /// All values named `name`, with their steps.
    pub fn series(&self, name: &str) -> Vec<(u64, f64)> {
        self.updates
            .iter()
            .filter_map(|u| u.values.iter().find(|(k, _)| k == name).map(|(_, v)| (u.step, *v)))
            .collect()
    }

    /// The episodes as CSV (`step,return,length`).
    pub fn episodes_csv(&self) -> String {
        let mut out = String::from("step,return,length\n");
        for e in &self.episodes {
            let _ = writeln!(out, "{},{},{}", e.step, e.ret, e.length);
        }
        out
    }

    /// Writes the episodes as CSV to `path`, atomically.
    pub fn write_episodes_csv(&self, path: &Path) -> Result<()> {
        write_atomic(path, self.episodes_csv().as_bytes())
    }

    /// Writes the whole log as JSON to `path`, atomically.
    pub fn write_json(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string(self)
            .map_err(|e| Error::InvalidConfig { field: "log".into(), reason: e.to_string() })?;
        write_atomic(path, text.as_bytes())
    }
}

/// Writes through a temporary file in the same folder and a rename, so a crash never leaves a
/// half-written file under `path`.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    excavo_nn::io::write_atomic(path, bytes).map_err(Error::from)
}
