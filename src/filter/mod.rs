//! The sans-io DEnKF core: an ensemble of E members predicted through a learned transition model
//! and corrected by an EnKF update against learned observations (paper eqs. 3-10).
//!
//! No I/O, clocks or threads: the caller hands in an action and maybe an [`Observation`], and
//! [`DenkfFilter::step`] answers with a borrowed [`Estimate`] (physical units, ROS conventions).
//! The learned modules sit behind the [`Models`] trait and fill preallocated buffers; the pure
//! update [`enkf_update`] is usable on its own.
//!
//! ```
//! use nalgebra::{DMatrix, DVector};
//! use rand::SeedableRng;
//! use rand_chacha::ChaCha8Rng;
//! use rand_distr::{Distribution, Normal};
//! use tensegrity_denkf::filter::{
//!     DenkfFilter, FilterConfig, ModelError, Models, Observation, StepKind,
//! };
//!
//! /// Linear toy: x' = x + u, the sensor sees the state plus noise, h = identity, R fixed.
//! struct Linear {
//!     rng: ChaCha8Rng,
//! }
//!
//! impl Models for Linear {
//!     fn feature_dim(&self) -> usize {
//!         0
//!     }
//!     fn transition(&mut self, x: &DMatrix<f64>, u: &[f64], _hz: f64, out: &mut DMatrix<f64>)
//!         -> Result<(), ModelError> {
//!         let noise = Normal::new(0.0, 0.01).unwrap(); // process noise: stochastic passes
//!         for j in 0..x.ncols() {
//!             for i in 0..x.nrows() {
//!                 out[(i, j)] = x[(i, j)] + u[i] + noise.sample(&mut self.rng);
//!             }
//!         }
//!         Ok(())
//!     }
//!     fn sensor(&mut self, obs: &Observation<'_>, y: &mut DMatrix<f64>, _f: &mut DMatrix<f64>)
//!         -> Result<(), ModelError> {
//!         let noise = Normal::new(0.0, 0.05).unwrap();
//!         for j in 0..y.ncols() {
//!             for i in 0..y.nrows() {
//!                 y[(i, j)] = obs.values[i] + noise.sample(&mut self.rng);
//!             }
//!         }
//!         Ok(())
//!     }
//!     fn observation(&mut self, x: &DMatrix<f64>, hx: &mut DMatrix<f64>)
//!         -> Result<(), ModelError> {
//!         hx.copy_from(x);
//!         Ok(())
//!     }
//!     fn noise(&mut self, _f: &DMatrix<f64>, _y: &DMatrix<f64>, r: &mut DVector<f64>)
//!         -> Result<(), ModelError> {
//!         r.fill(0.05 * 0.05);
//!         Ok(())
//!     }
//! }
//!
//! let config = FilterConfig::default().with_ensemble_size(16).with_seed(7);
//! let models = Linear { rng: ChaCha8Rng::seed_from_u64(1) };
//! let mut filter = DenkfFilter::new(config, models)?;
//!
//! // Pose 0.1 m along x, identity orientation (x, y, z, w). No IMU metadata in this toy.
//! let pose = [0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
//! let obs = || Observation::new(&pose, &[], &[]);
//! let still = [0.0; 7];
//! let first = filter.step(&still, Some(obs()))?; // the first observation initialises
//! assert_eq!(first.kind, StepKind::Initialised);
//!
//! let predicted = filter.step(&still, None)?; // no data: predict only, spread grows
//! assert_eq!(predicted.kind, StepKind::Predicted);
//!
//! let est = filter.step(&still, Some(obs()))?; // predict + EnKF update
//! assert_eq!(est.kind, StepKind::Updated);
//! assert!((est.position()[0] - 0.1).abs() < 0.05);
//! let q = est.orientation();
//! assert!((q.iter().map(|v| v * v).sum::<f64>() - 1.0).abs() < 1e-12);
//! println!("virtual force {:.1}, contact {}", est.virtual_force, est.contact);
//! # Ok::<(), tensegrity_denkf::filter::FilterError>(())
//! ```

mod commands;
mod config;
mod contact;
mod denkf;
mod ekf;
mod ensemble;
mod error;
mod estimate;
mod models;
mod particle;
mod stats;
mod update;
mod virtual_force;

pub use commands::CommandHistory;
pub use config::{
    check_threshold_table, ContactReference, FilterConfig, FilterMode, Normalisation,
    ThresholdTableFault, POSE_DIM, POSITION_ROWS, QUATERNION_ROW,
};
pub use contact::ContactScore;
pub use denkf::{DenkfFilter, FilterState};
pub use ekf::{module_jacobians, EkfWorkspace, JACOBIAN_STEP};
pub use ensemble::{check_spread, draw_members, SpreadStatus};
pub use error::{FilterError, ModelError, ModelStage};
pub use estimate::{Estimate, StepKind};
pub use models::{FreeMotionSpec, Models, Observation};
pub use particle::{ParticleWorkspace, ResampleInfo, LOST_TRACK_NIS_PER_DIM};
pub use stats::{
    average_quaternions, covariance_into, normalise_quaternion, pose_covariance, quat_conj,
    quat_mul, rotation_exp, rotation_vector, row_means, row_std, QUATERNION_NORM_EPS,
};
pub use update::{enkf_update, UpdateInfo, UpdateWorkspace, JITTER_LADDER};
pub use virtual_force::{minkowski_norm, scaled_minkowski_norm};
