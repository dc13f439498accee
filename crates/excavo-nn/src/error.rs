//! The one error type of excavo-nn.

use std::path::PathBuf;

/// Everything that can go wrong in excavo-nn: shapes at the public API, weights files, training.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A tensor given to a public function has the wrong shape.
    #[error("shape mismatch in {context}: expected {expected:?}, got {got:?}")]
    Shape {
        /// Where (function or tensor name).
        context: String,
        /// The shape required.
        expected: Vec<usize>,
        /// The shape given.
        got: Vec<usize>,
    },
    /// A config is invalid (zero width, non-finite rate, ...).
    #[error("invalid config `{field}`: {reason}")]
    InvalidConfig {
        /// The field.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// A weights file lacks a tensor the model needs.
    #[error("tensor `{name}` missing from the weights")]
    MissingTensor {
        /// The state_dict name.
        name: String,
    },
    /// A weights file has a tensor the model does not know.
    #[error("unexpected tensor `{name}` in the weights")]
    UnexpectedTensor {
        /// The state_dict name.
        name: String,
    },
    /// A tensor in a weights file has the wrong shape or dtype.
    #[error("tensor `{name}`: expected {expected}, found {found}")]
    TensorMismatch {
        /// The state_dict name.
        name: String,
        /// What the model needs.
        expected: String,
        /// What the file holds.
        found: String,
    },
    /// The safetensors library rejected a file.
    #[error("safetensors error in {path}: {source}")]
    SafeTensors {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: safetensors::SafeTensorError,
    },
    /// A file's data do not match its digest: it was damaged after it was written.
    #[error("{path} is corrupt: {reason}")]
    CorruptFile {
        /// The file.
        path: PathBuf,
        /// What does not match.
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
    /// A checkpoint's metadata is not what this code writes.
    #[error("bad checkpoint {path}: {reason}")]
    BadCheckpoint {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// Training produced a non-finite loss or gradient.
    #[error("non-finite {what} at epoch {epoch}, step {step}")]
    NonFinite {
        /// `loss` or `gradient`.
        what: &'static str,
        /// Epoch (0-based).
        epoch: usize,
        /// Optimiser step within the epoch (0-based).
        step: usize,
    },
}

/// `Result` with excavo-nn's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

/// Returns a shape error unless `got == expected`.
pub(crate) fn check_shape(context: &str, expected: &[usize], got: &[usize]) -> Result<()> {
    if expected == got {
        Ok(())
    } else {
        Err(Error::Shape {
            context: context.to_string(),
            expected: expected.to_vec(),
            got: got.to_vec(),
        })
    }
}
