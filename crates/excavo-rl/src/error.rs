//! The one error type of excavo-rl.

use std::path::PathBuf;

/// Everything that can go wrong in excavo-rl: bad actions and configs, training, checkpoints.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// An action outside the env's action space (wrong index, wrong length, NaN).
    #[error("invalid action for {env}: {reason}")]
    InvalidAction {
        /// The env's name.
        env: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// `step` called before `reset`.
    #[error("{env}: step called before reset")]
    NotReset {
        /// The env's name.
        env: &'static str,
    },
    /// A config value is out of range.
    #[error("invalid config `{field}`: {reason}")]
    InvalidConfig {
        /// The field.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// The algorithm needs a different kind of space than the env has.
    #[error("{algorithm} needs {needs}, the env has {found}")]
    UnsupportedSpace {
        /// The algorithm.
        algorithm: &'static str,
        /// The kind of space it needs.
        needs: &'static str,
        /// What the env offers.
        found: String,
    },
    /// Training produced a non-finite value.
    #[error("non-finite {what} at env step {step}")]
    NonFinite {
        /// What (loss, gradient, observation).
        what: &'static str,
        /// The env step at which it appeared.
        step: u64,
    },
    /// A checkpoint is damaged or was written by another configuration.
    #[error("bad checkpoint {path}: {reason}")]
    BadCheckpoint {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// Reading or writing a file failed.
    #[error("I/O error on {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// An error from the network library.
    #[error(transparent)]
    Nn(#[from] excavo_nn::Error),
    /// An error from a simulator (its config, its logs).
    #[error(transparent)]
    Sim(#[from] excavo_sim::Error),
}

impl Error {
    /// The error with `prefix` put before an invalid config's field name (a caller that nests
    /// a config adds its path); other errors as they are.
    pub fn prefixed(self, prefix: &str) -> Self {
        match self {
            Error::InvalidConfig { field, reason } => {
                Error::InvalidConfig { field: format!("{prefix}{field}"), reason }
            }
            other => other,
        }
    }
}

/// `Result` with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
