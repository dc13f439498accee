//! The one error type of excavo-plan.

/// Everything that can go wrong while planning.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A config value is out of range.
    #[error("invalid config `{field}`: {reason}")]
    InvalidConfig {
        /// The field.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// A reference path cannot be built from the given points.
    #[error("invalid reference path: {0}")]
    InvalidPath(String),
    /// A history has the wrong length or a non-finite value.
    #[error("invalid history: {0}")]
    InvalidHistory(String),
    /// A model returned something unusable (wrong count, NaN).
    #[error("model {model}: {reason}")]
    BadPrediction {
        /// The model.
        model: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The plant failed.
    #[error("plant: {0}")]
    Plant(String),
    /// An error from the network library.
    #[error(transparent)]
    Nn(#[from] excavo_nn::Error),
    /// An error from the simulator crate.
    #[error(transparent)]
    Sim(#[from] excavo_sim::Error),
}

/// `Result` with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
