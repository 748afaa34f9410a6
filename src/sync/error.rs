//! Typed errors of the synchronisation policies.

use thiserror::Error;

use crate::sync::Nanos;

/// Everything that can go wrong when configuring or feeding a policy.
///
/// Nothing in [`crate::sync`] panics on bad input; it reports one of these instead.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SyncError {
    /// The number of inputs is outside `2..=9` (message_filters supports 2 to 9 topics).
    #[error("number of inputs must be in 2..=9, got {0}")]
    InputCount(usize),
    /// `queue_size` was 0.
    #[error("queue_size must be at least 1")]
    ZeroQueueSize,
    /// `age_penalty` was negative, NaN or infinite.
    #[error("age_penalty must be finite and >= 0, got {0}")]
    InvalidAgePenalty(f64),
    /// `max_interval` was negative.
    #[error("max_interval must be >= 0 ns, got {0} ns")]
    NegativeMaxInterval(Nanos),
    /// An inter-message lower bound was negative.
    #[error("inter-message lower bound of input {input} must be >= 0 ns, got {bound} ns")]
    NegativeLowerBound {
        /// The input the bound was given for.
        input: usize,
        /// The offending bound.
        bound: Nanos,
    },
    /// An input index (in a push or in the options) is not below the number of inputs.
    #[error("input index {index} is out of range for {n_inputs} inputs")]
    InputOutOfRange {
        /// The index that was used.
        index: usize,
        /// The number of inputs of the policy.
        n_inputs: usize,
    },
}

/// Checks `2..=9`.
pub(crate) fn check_n_inputs(n_inputs: usize) -> Result<(), SyncError> {
    if (2..=crate::sync::MAX_INPUTS).contains(&n_inputs) {
        Ok(())
    } else {
        Err(SyncError::InputCount(n_inputs))
    }
}

/// Checks `index < n_inputs`.
pub(crate) fn check_index(index: usize, n_inputs: usize) -> Result<(), SyncError> {
    if index < n_inputs {
        Ok(())
    } else {
        Err(SyncError::InputOutOfRange { index, n_inputs })
    }
}
