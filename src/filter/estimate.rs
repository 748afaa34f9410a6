//! The filter's output, preallocated once and refilled by every step.

use nalgebra::{DMatrix, DVector, Matrix6};

use crate::filter::config::{POSITION_ROWS, QUATERNION_ROW};
use crate::filter::ensemble::{check_spread, SpreadStatus};
use crate::filter::update::UpdateInfo;

/// What the step that produced an [`Estimate`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum StepKind {
    /// The ensemble was (re)drawn: from an observation's sensor output or from a given pose.
    /// No prediction was made; the prior equals the estimate.
    Initialised,
    /// Predicted and corrected with an observation.
    Updated,
    /// Predicted only: no observation was given.
    Predicted,
    /// Predicted only: an observation was given but refused (non-finite values, a model error,
    /// S not positive definite...). [`DenkfFilter::last_rejection`] says why.
    ///
    /// [`DenkfFilter::last_rejection`]: crate::filter::DenkfFilter::last_rejection
    Rejected,
}

impl StepKind {
    /// Whether an observation went into this estimate (initialisation from an observation counts;
    /// for a pose initialisation this is true as well: the ensemble was set from outside).
    pub fn used_observation(self) -> bool {
        matches!(self, StepKind::Initialised | StepKind::Updated)
    }
}

/// The estimate after a step, in physical units (metres, unit quaternion (x, y, z, w)).
///
/// Member quaternions are normalised and flipped onto the mean's hemisphere; the mean quaternion
/// is the renormalised average of the aligned members.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// What this step did.
    pub kind: StepKind,
    /// Steps since the last initialisation (0 for the initialising step).
    pub step: u64,
    /// Ensemble size E.
    pub ensemble_size: usize,
    /// Posterior mean (S): position mean, quaternion average, mean of any extra rows.
    pub mean: DVector<f64>,
    /// Sample covariance (S x S, exactly symmetric) of the physical, hemisphere-aligned members.
    pub covariance: DMatrix<f64>,
    /// 6 x 6 pose covariance, ROS convention: (x, y, z, rot_x, rot_y, rot_z) with member
    /// rotation deviations r_i = log(q_mean^-1 q_i) about the mean orientation.
    pub pose_covariance: Matrix6<f64>,
    /// Every member in physical units (S x E).
    pub members: DMatrix<f64>,
    /// Predicted (prior) mean xhat_{t|t-1}, before the update (equal to `mean` without one).
    pub prior_mean: DVector<f64>,
    /// Corrected minus predicted mean, physical units, the prior quaternion taken on the
    /// posterior's hemisphere (zero unless `kind == Updated`).
    pub residual: DVector<f64>,
    /// Virtual force delta = || residual ||_p with the position rows scaled (default: mm).
    pub virtual_force: f64,
    /// The contact score (see [`crate::filter::ContactScore`]): the smoothed normalised gap
    /// between the estimate and the free-motion model's position when the models have one, else
    /// the smoothed normalised position innovation; about 1 without contact.
    pub contact_score: f64,
    /// `contact_score > contact_threshold`.
    pub contact: bool,
    /// Jitter used by the update (`None` unless `kind == Updated`).
    pub update: Option<UpdateInfo>,
    /// Per-dimension standard deviation of the members in model units (for health checks).
    pub model_spread: DVector<f64>,
}

impl Estimate {
    /// Zeroed buffers for S state dims and E members.
    pub fn new(state_dim: usize, ensemble_size: usize) -> Self {
        Self {
            kind: StepKind::Initialised,
            step: 0,
            ensemble_size,
            mean: DVector::zeros(state_dim),
            covariance: DMatrix::zeros(state_dim, state_dim),
            pose_covariance: Matrix6::zeros(),
            members: DMatrix::zeros(state_dim, ensemble_size),
            prior_mean: DVector::zeros(state_dim),
            residual: DVector::zeros(state_dim),
            virtual_force: 0.0,
            contact_score: 0.0,
            contact: false,
            update: None,
            model_spread: DVector::zeros(state_dim),
        }
    }

    /// Whether this step used an observation (see [`StepKind::used_observation`]).
    pub fn used_observation(&self) -> bool {
        self.kind.used_observation()
    }

    /// Mean position (metres).
    pub fn position(&self) -> [f64; 3] {
        let r = POSITION_ROWS.start;
        [self.mean[r], self.mean[r + 1], self.mean[r + 2]]
    }

    /// Mean orientation as a unit quaternion (x, y, z, w).
    pub fn orientation(&self) -> [f64; 4] {
        let r = QUATERNION_ROW;
        [
            self.mean[r],
            self.mean[r + 1],
            self.mean[r + 2],
            self.mean[r + 3],
        ]
    }

    /// The pose covariance as the row-major `float64[36]` of geometry_msgs/PoseWithCovariance.
    pub fn pose_covariance_row_major(&self) -> [f64; 36] {
        let mut out = [0.0; 36];
        for r in 0..6 {
            for c in 0..6 {
                out[r * 6 + c] = self.pose_covariance[(r, c)];
            }
        }
        out
    }

    /// Check the model-unit spread against `[min, max]`.
    pub fn check_spread(&self, min: f64, max: f64) -> SpreadStatus {
        check_spread(&self.model_spread, min, max)
    }
}
