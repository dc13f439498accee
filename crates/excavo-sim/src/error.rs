//! The one error type of excavo-sim.

use std::path::PathBuf;

/// Everything that can go wrong in excavo-sim. Stepping a simulator never fails; building one from
/// a config, and reading or writing logs, can.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A config value is non-finite, out of range or inconsistent with another.
    #[error("invalid config `{field}`: {reason}")]
    InvalidConfig {
        /// Dotted path of the offending field, e.g. `actuators.boom.delay_s`.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A file could not be created, written, renamed or read.
    #[error("I/O error on {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The MCAP library refused to write or read a record.
    #[error("MCAP error while {context}: {source}")]
    Mcap {
        /// What was being done.
        context: String,
        /// The underlying error.
        source: mcap::McapError,
    },
    /// A log is damaged (truncated or corrupt) at byte `offset`: nothing at or after it is used.
    #[error("damaged MCAP log at byte {offset}: {reason}")]
    DamagedLog {
        /// Byte offset of the damaged record (the file's length for a missing end).
        offset: u64,
        /// What is wrong.
        reason: String,
    },
    /// A message payload did not decode as the expected JSON type.
    #[error("message {index} on topic `{topic}` is not valid JSON for its type: {source}")]
    BadMessage {
        /// The topic.
        topic: String,
        /// Index of the message on its topic.
        index: usize,
        /// The underlying error.
        source: serde_json::Error,
    },
    /// A robot description could not be used.
    #[error("invalid URDF ({origin}): {reason}")]
    InvalidUrdf {
        /// The file (or a name for embedded text).
        origin: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A commanded pose has no joint solution within the joint limits.
    #[error("unreachable pose {pose}: {reason}")]
    Unreachable {
        /// The pose.
        pose: String,
        /// Why the inverse kinematics gave up.
        reason: String,
    },
    /// The arm halted on a jam; nothing moves until the world is reset.
    #[error("the arm has halted on a jam; reset the world before moving it again")]
    Halted,
    /// A topic expected in a log is not there.
    #[error("topic `{topic}` not found in the log")]
    MissingTopic {
        /// The topic.
        topic: String,
    },
}

/// `Result` with excavo-sim's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// Shorthand for [`Error::InvalidConfig`].
    pub fn invalid_config(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::InvalidConfig { field: field.into(), reason: reason.into() }
    }
}
