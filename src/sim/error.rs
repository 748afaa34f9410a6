//! The simulator's typed configuration errors.

use thiserror::Error;

/// Why a [`SimConfig`](crate::sim::SimConfig) (or a run-time command) was refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SimError {
    /// An IMU label outside 1..=20.
    #[error("IMU label {0} is outside 1..=20")]
    BadLabel(u8),
    /// The same label twice in one placement.
    #[error("IMU label {0} appears twice in the placement")]
    DuplicateLabel(u8),
    /// A placement with no label.
    #[error("the placement names no IMU")]
    EmptyPlacement,
    /// A paper placement other than D1..D10.
    #[error("paper placement D{0} does not exist (D1..D10)")]
    BadPaperPlacement(usize),
    /// An output rate that is not finite and > 0.
    #[error("output rate {0} Hz must be finite and > 0")]
    BadOutputRate(f64),
    /// An output rate above the internal rate (an output period would hold no internal sample).
    #[error("output rate {output_hz} Hz is above the internal rate {internal_hz} Hz")]
    OutputAboveInternal {
        /// The requested output rate, Hz.
        output_hz: f64,
        /// The internal rate, Hz.
        internal_hz: u32,
    },
    /// An internal rate below 500 Hz (or above 100 kHz).
    #[error("internal rate {0} Hz is outside 500..=100000 Hz")]
    BadInternalRate(u32),
    /// Any other parameter out of its range.
    #[error("invalid {field}: {reason}")]
    BadParameter {
        /// The offending field, as `struct.field`.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
}

impl SimError {
    pub(crate) fn param(field: &'static str, reason: impl Into<String>) -> Self {
        SimError::BadParameter {
            field,
            reason: reason.into(),
        }
    }
}

/// Checks that `x` is finite and `>= 0`.
pub(crate) fn non_negative(field: &'static str, x: f64) -> Result<(), SimError> {
    if x.is_finite() && x >= 0.0 {
        Ok(())
    } else {
        Err(SimError::param(
            field,
            format!("{x} must be finite and >= 0"),
        ))
    }
}

/// Checks `0 <= lo <= hi`, both finite.
pub(crate) fn range(field: &'static str, lo: f64, hi: f64) -> Result<(), SimError> {
    non_negative(field, lo)?;
    non_negative(field, hi)?;
    if lo <= hi {
        Ok(())
    } else {
        Err(SimError::param(field, format!("min {lo} > max {hi}")))
    }
}
