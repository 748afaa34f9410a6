//! The learned modules as one trait, batched over the E ensemble members.

use nalgebra::{DMatrix, DVector};

use crate::filter::error::ModelError;

/// One synchronised raw observation, borrowed from the caller (no copy, no allocation).
#[derive(Debug, Clone, Copy)]
pub struct Observation<'a> {
    /// The raw sensor vector, e.g. 5 IMUs x (accel xyz, gyro xyz) = 30 values.
    pub values: &'a [f64],
    /// Mount label (1..=20) of each IMU slot, e.g. `[1, 5, 9, 14, 18]`.
    pub imu_labels: &'a [u8],
    /// Whether each IMU slot delivered data; a missing IMU is masked at the model's input.
    pub imu_present: &'a [bool],
    /// The pressure command of the step (the action the transition predicts with), for sensor
    /// models that read it; empty when not given ([`crate::filter::DenkfFilter::step`] fills in
    /// its own action).
    pub action: &'a [f64],
    /// The observation's time (ns, the tick it corrects), for sensor models whose window is
    /// fixed in time; `None`: one period of the filter's rate after the previous observation.
    pub stamp_ns: Option<i64>,
}

impl<'a> Observation<'a> {
    /// An observation with its IMU labels and presence flags.
    pub fn new(values: &'a [f64], imu_labels: &'a [u8], imu_present: &'a [bool]) -> Self {
        Self {
            values,
            imu_labels,
            imu_present,
            action: &[],
            stamp_ns: None,
        }
    }

    /// The same observation stamped with its time (ns).
    pub fn with_stamp(self, stamp_ns: i64) -> Self {
        Self {
            stamp_ns: Some(stamp_ns),
            ..self
        }
    }

    /// The same observation with the step's pressure command.
    pub fn with_action(self, action: &'a [f64]) -> Self {
        Self { action, ..self }
    }
}

/// What the free-motion model reads and how far its position strays without contact.
#[derive(Debug, Clone, PartialEq)]
pub struct FreeMotionSpec {
    /// Lags (s, >= 0) of the commands it reads, in input order.
    pub lags_s: Vec<f64>,
    /// Values per command (A).
    pub action_dim: usize,
    /// Standard deviation (model units, x y z) of its position error in free motion: the
    /// contact score's unit.
    pub residual_std: [f64; 3],
}

/// The four learned modules of the DEnKF, all in the model's normalised units.
///
/// Every method writes into a buffer the filter preallocated (column j = member j), so an
/// ONNX-backed implementation can convert into its own reused input tensors and copy the outputs
/// back without allocating. An implementation must not resize the buffers (the filter checks the
/// shapes after each call and refuses a changed one). The stochastic forward passes (dropout or
/// flipout noise) are the implementation's business: the filter neither knows nor seeds them.
pub trait Models {
    /// Rows F of the feature matrix the sensor model emits and the noise model consumes
    /// (e.g. the 64-d encoding). May be 0 when the noise model needs no features.
    fn feature_dim(&self) -> usize;

    /// Predict step f_theta: `out[:, j] = f(x[:, j], action, rate_hz)` for every member.
    /// `x` and `out` are S x E.
    fn transition(
        &mut self,
        x: &DMatrix<f64>,
        action: &[f64],
        rate_hz: f64,
        out: &mut DMatrix<f64>,
    ) -> Result<(), ModelError>;

    /// Sensor model s_xi: E learned observations (the perturbed observations of the EnKF) into
    /// `y_out` (O x E) and the per-member features into `features_out` (F x E).
    fn sensor(
        &mut self,
        obs: &Observation<'_>,
        y_out: &mut DMatrix<f64>,
        features_out: &mut DMatrix<f64>,
    ) -> Result<(), ModelError>;

    /// Observation model h_psi: `hx_out[:, j] = h(x[:, j])`; `x` is S x E, `hx_out` O x E.
    fn observation(
        &mut self,
        x: &DMatrix<f64>,
        hx_out: &mut DMatrix<f64>,
    ) -> Result<(), ModelError>;

    /// Noise model r_zeta: the diagonal of R (length O, strictly positive) from the sensor's
    /// features (F x E) and learned observations (O x E). A per-member network output is reduced
    /// to one diagonal here (e.g. the member mean).
    fn noise(
        &mut self,
        features: &DMatrix<f64>,
        y: &DMatrix<f64>,
        r_out: &mut DVector<f64>,
    ) -> Result<(), ModelError>;

    /// The free-motion model g_phi, when these models have one (see [`FreeMotionSpec`]).
    /// `None` (the default): the contact score is the update's normalised innovation.
    fn free_motion_spec(&self) -> Option<FreeMotionSpec> {
        None
    }

    /// Free-motion model g_phi: the tip position (model units, x y z) the pressure commands alone
    /// put the tip at without contact, from the commands at the spec's lags (`lags x A` values,
    /// physical units, lag by lag) into `position`. `std` holds the spec's `residual_std` on
    /// entry; a model that knows its error std for these commands (larger while the arm is in
    /// transit after a command change) writes it there. Called once per step (not per member).
    fn free_motion(
        &mut self,
        commands: &[f64],
        position: &mut [f64; 3],
        std: &mut [f64; 3],
    ) -> Result<(), ModelError> {
        let _ = (commands, position, std);
        Err(ModelError::InvalidInput {
            what: "free_motion",
            reason: "these models have no free-motion model".into(),
        })
    }

    /// Switch the stochastic forward passes off (`true`: every mask all ones, the deterministic
    /// networks, whose Jacobians the dEKF probes) or back on. The default refuses: models that
    /// cannot run deterministically cannot serve [`crate::filter::FilterMode::Dekf`].
    fn set_deterministic(&mut self, on: bool) -> Result<(), ModelError> {
        let _ = on;
        Err(ModelError::InvalidInput {
            what: "set_deterministic",
            reason: "these models cannot switch their randomness off".into(),
        })
    }

    /// Called by [`DenkfFilter::reset`](crate::filter::DenkfFilter::reset): an implementation
    /// that draws its own masks from a seeded RNG reseeds it here, so a reset run repeats exactly.
    fn reset(&mut self) {}
}
