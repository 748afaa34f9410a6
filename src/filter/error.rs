//! Typed errors of the filter core and of the learned models it drives.

use std::fmt;

/// Which learned module a model error or a bad model output came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ModelStage {
    /// The transition model f_theta (predict step).
    Transition,
    /// The sensor model s_xi (learned observations).
    Sensor,
    /// The observation model h_psi (state to observation space).
    Observation,
    /// The noise model r_zeta (diagonal of R).
    Noise,
    /// The free-motion model g_phi (the contact score's reference, optional).
    FreeMotion,
}

impl fmt::Display for ModelStage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ModelStage::Transition => "transition",
            ModelStage::Sensor => "sensor",
            ModelStage::Observation => "observation",
            ModelStage::Noise => "noise",
            ModelStage::FreeMotion => "free-motion",
        })
    }
}

/// An error raised by an implementation of [`Models`](crate::filter::Models).
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// An input had the wrong length (e.g. an action of 39 values where 40 are expected).
    #[error("model input `{what}` has length {got}, expected {expected}")]
    InputLength {
        /// Which input.
        what: &'static str,
        /// The length the model needs.
        expected: usize,
        /// The length it was given.
        got: usize,
    },
    /// An input had a value the model cannot take (e.g. an IMU label out of range, an untrained rate).
    #[error("model input `{what}` is invalid: {reason}")]
    InvalidInput {
        /// Which input.
        what: &'static str,
        /// Why it is refused.
        reason: String,
    },
    /// The backend (e.g. ONNX Runtime) failed; `source` carries its error.
    #[error("model backend failed: {context}")]
    Backend {
        /// What was being done.
        context: String,
        /// The backend's own error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync + 'static>,
    },
}

impl ModelError {
    /// Wrap a backend error with a short context line.
    pub fn backend<E>(context: impl Into<String>, source: E) -> Self
    where
        E: Into<Box<dyn std::error::Error + Send + Sync + 'static>>,
    {
        ModelError::Backend {
            context: context.into(),
            source: source.into(),
        }
    }
}

/// Every way the filter core can refuse or fail. Never a panic.
#[derive(Debug, thiserror::Error)]
pub enum FilterError {
    /// A matrix or vector does not have the shape the operation needs.
    #[error("`{what}` has shape {got:?}, expected {expected:?}")]
    ShapeMismatch {
        /// Which argument or buffer.
        what: &'static str,
        /// (rows, columns) needed; vectors are (len, 1).
        expected: (usize, usize),
        /// (rows, columns) given.
        got: (usize, usize),
    },
    /// The ensemble has fewer than two members, so no anomalies/covariance exist.
    #[error("ensemble size {size} is too small: at least 2 members are needed")]
    EnsembleTooSmall {
        /// The size given.
        size: usize,
    },
    /// A dimension that must be at least one is zero.
    #[error("dimension `{what}` is zero")]
    EmptyDimension {
        /// Which dimension.
        what: &'static str,
    },
    /// An input contains NaN or an infinity.
    #[error("`{what}` contains a non-finite value")]
    NonFinite {
        /// Which input.
        what: &'static str,
    },
    /// A measurement-noise variance is zero, negative or NaN.
    #[error("measurement noise r[{index}] = {value} is not strictly positive")]
    NonPositiveNoise {
        /// Index into r.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// The innovation covariance S stayed non-positive-definite after the whole jitter ladder.
    #[error("innovation covariance S is not positive definite, even with jitter {max_jitter:e}")]
    NotPositiveDefinite {
        /// The largest absolute jitter tried.
        max_jitter: f64,
    },
    /// A learned module returned an error.
    #[error("{stage} model failed")]
    Model {
        /// Which module.
        stage: ModelStage,
        /// Its error.
        #[source]
        source: ModelError,
    },
    /// A learned module changed the shape of its preallocated output buffer.
    #[error("{stage} model output has shape {got:?}, expected {expected:?}")]
    ModelOutputShape {
        /// Which module.
        stage: ModelStage,
        /// (rows, columns) needed.
        expected: (usize, usize),
        /// (rows, columns) found after the call.
        got: (usize, usize),
    },
    /// A learned module wrote NaN or an infinity.
    #[error("{stage} model output contains a non-finite value")]
    NonFiniteModelOutput {
        /// Which module.
        stage: ModelStage,
    },
    /// The ensemble itself became non-finite after a step. The filter has dropped it and is
    /// uninitialised again: the caller re-initialises (the next observation does so by itself).
    #[error("ensemble became non-finite after the {after} step; the filter needs re-initialising")]
    NonFiniteEnsemble {
        /// "predict" or "update".
        after: &'static str,
    },
    /// The ensemble's spread left `[min_spread, max_spread]` (model units) in some dimension:
    /// collapsed (the filter would stop listening to observations) or diverging. The filter
    /// has dropped it and is uninitialised again; the next observation re-initialises it from
    /// the sensor.
    #[error("ensemble spread out of bounds after the {after} step: {status:?}; re-initialising from the sensor")]
    SpreadOutOfBounds {
        /// "predict" or "update".
        after: &'static str,
        /// Which dimension, and its standard deviation.
        status: crate::filter::SpreadStatus,
    },
    /// Every particle of the particle filter is far from the observation (the best one's
    /// normalised squared innovation per dimension above [`crate::filter::LOST_TRACK_NIS_PER_DIM`]):
    /// the set has lost the track, and its weights no longer say which particle is nearer. The
    /// filter has dropped it and is uninitialised again; the next observation re-initialises it
    /// from the sensor.
    #[error("particle set lost the track: the best particle's innovation is {nis_per_dim:.3e} sigma^2 per dimension; re-initialising from the sensor")]
    LostTrack {
        /// The best particle's normalised squared innovation per observation dimension.
        nis_per_dim: f64,
    },
    /// A quaternion (a member's, a mean's or a given pose's) has (near) zero norm.
    #[error("quaternion of `{what}` has norm {norm}, cannot normalise")]
    DegenerateQuaternion {
        /// Which quaternion.
        what: &'static str,
        /// Its norm.
        norm: f64,
    },
    /// `step` was called without an observation before the filter was initialised.
    #[error("filter is not initialised: give an observation or call initialise_at_pose")]
    NotInitialised,
    /// Initialising from an observation needs the sensor output to live in state space.
    #[error("cannot initialise from an observation: obs_dim {obs_dim} != state_dim {state_dim}")]
    CannotInitialiseFromObservation {
        /// Configured state dimension S.
        state_dim: usize,
        /// Configured observation dimension O.
        obs_dim: usize,
    },
    /// A configuration field is out of range.
    #[error("invalid filter config `{field}`: {reason}")]
    InvalidConfig {
        /// The field.
        field: &'static str,
        /// Why.
        reason: String,
    },
}

impl FilterError {
    /// True when the filter dropped its ensemble as unhealthy (a non-finite member, a spread
    /// out of bounds, or a particle set that lost the track): it is uninitialised and the next
    /// observation re-initialises it.
    pub fn dropped_the_ensemble(&self) -> bool {
        matches!(
            self,
            FilterError::SpreadOutOfBounds { .. }
                | FilterError::NonFiniteEnsemble { .. }
                | FilterError::LostTrack { .. }
        )
    }
}
