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
