//! The trainer's error type: configuration, environment, I/O, numerical divergence.

use super::config::ConfigError;

/// Everything that can stop a training run.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The experiment config is invalid (names the field).
    #[error("invalid experiment config: {0}")]
    Config(#[from] ConfigError),
    /// A NaN or infinity appeared; `quantity` names what diverged (e.g. `losses/value_loss`).
    #[error("training diverged: {quantity} is {value} at iteration {iteration}")]
    Diverged {
        /// The metric or tensor that went non-finite.
        quantity: String,
        /// Its value (NaN or ±inf).
        value: f64,
        /// The iteration at which it happened.
        iteration: u64,
    },
    /// The simulator refused a config or a step.
    #[error("environment: {0}")]
    Env(String),
    /// The demonstration dataset is missing, empty or does not match the environment.
    #[error("dataset: {0}")]
    Dataset(String),
    /// A checkpoint or policy file could not be read or does not fit this config.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    /// File-system failure.
    #[error("i/o on {path}: {source}")]
    Io {
        /// The file involved.
        path: String,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The job was cancelled or its lease lost during long work inside one call
    /// ([`crate::interrupt`]).
    #[error("{}", crate::interrupt::MESSAGE)]
    Interrupted,
    /// A tensor operation failed (shape mismatch, etc.): a bug, reported rather than panicking.
    #[error("tensor: {0}")]
    Tensor(#[from] candle_core::Error),
}

impl TrainError {
    pub(crate) fn io(path: impl AsRef<std::path::Path>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.as_ref().display().to_string(),
            source,
        }
    }
}

/// Checks that `value` is finite, else a [`TrainError::Diverged`] naming `quantity`.
pub(crate) fn check_finite(quantity: &str, value: f64, iteration: u64) -> Result<f64, TrainError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(TrainError::Diverged {
            quantity: quantity.to_string(),
            value,
            iteration,
        })
    }
}
