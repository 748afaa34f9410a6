//! The estimator pipeline, sans-io: validated inputs -> synchroniser -> DEnKF stepping at
//! `rate_hz` on a clock the caller gives. The live node and `denkf replay` drive this very code;
//! only where the messages and the clock come from differs (the network and the wall or ROS
//! clock, or a bag and its log time), so a replay reproduces a live run.
//!
//! ```no_run
//! use tensegrity_denkf::msg::{sensor_msgs::Imu, PressureCommand};
//! use tensegrity_denkf::onnx::OnnxModels;
//! use tensegrity_denkf::params::DenkfParams;
//! use tensegrity_denkf::pipeline::{onnx_options, Input, Pipeline};
//!
//! let text = std::fs::read_to_string("launch_configs/arm_default.yaml")?;
//! let params = DenkfParams::from_params_file(&text, "denkf")?;
//! let models = OnnxModels::open(&params.filter.model_dir, onnx_options(&params))?;
//! let mut pipeline = Pipeline::new(params, models)?;
//! # let (now_ns, imu, command) = (1_i64, Imu::default(), PressureCommand::default());
//! // What each tick produced: publish it, write it, score it.
//! let mut on_tick = |out: tensegrity_denkf::pipeline::StepOutput, _error: Option<&_>| {
//!     if let Some(m) = &out.messages {
//!         println!("{:?}", m.pose.pose.pose.position); // m.pose, m.ensemble, m.virtual_force
//!     }
//!     Ok::<(), std::convert::Infallible>(())
//! };
//! // Each input as it arrives (`now_ns` on the pipeline's clock): the ticks due by then, the
//! // input, the ticks it made due; the report says whether it was taken.
//! let report = pipeline.handle(now_ns, Input::Imu(0, &imu), &mut on_tick)?;
//! if let Err(why) = report.result {
//!     eprintln!("IMU 0 refused: {why}");
//! }
//! pipeline.handle(now_ns, Input::Pressure(&command), &mut on_tick)?;
//! // And when the clock reaches pipeline.next_tick_ns() with no input:
//! # let t = now_ns;
//! pipeline.advance(t, &mut on_tick)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! # Inputs
//! [`Pipeline::push_imu`] and [`Pipeline::push_pressure`] check each message before the
//! synchroniser sees it: the six values used (linear acceleration, angular velocity) or every
//! pressure finite, exactly `pressure_count` pressures, a non-zero header stamp, strictly after
//! the input's previous accepted stamp. A refused message is counted per input and
//! [`RejectReason`] and returned as a [`Rejection`] for the caller to log; nothing panics. The
//! synchroniser (`sync.*` params) is keyed by the header stamps; the arrival times only feed
//! the rate counters and the timeout.
//!
//! # The tick rule
//! [`Pipeline::handle`] hands an input over with the ticks due before and after it, and
//! [`Pipeline::advance`] performs the ticks due by a clock value (`src/pipeline/event.rs` has
//! the rule); both come down to [`Pipeline::tick`], which performs the earliest due tick, if
//! any, and returns its output (a caller that fell behind catches up tick by tick; a clock that
//! goes backwards just makes no tick due).
//! [`Pipeline::next_tick_ns`] says when the next tick is due. Outputs are stamped with the
//! tick time. What makes a tick due is `step_on`:
//!
//! **`step_on: timer`** (the default). Ticks are scheduled at `t0 + round(k * 1e9 / rate_hz)` ns,
//! `t0` being the clock value of the first `tick` call. At each tick:
//! - **the newest complete set that arrived since the previous tick** is the observation; sets
//!   it replaced before any tick could use them are counted as `superseded_sets` (a set is never
//!   used twice, and an older set is never used after a newer one);
//! - no new set: the IMUs heard since the last observation, when at least
//!   `sync.partial_min_imus` of them are (a **partial observation**: messages were lost; see
//!   [`InputStage`]);
//! - neither: the filter **predicts only**; the tick is flagged as a **sensor timeout** when
//!   no set has arrived for more than `sensor_timeout` (default 2 / rate_hz) on the pipeline's
//!   clock, or none ever did.
//!
//! **`step_on: set`**. No schedule: a tick is due
//! - at the arrival of each complete set (the arrival time of the input that completed it), and
//!   uses that set: the filter steps as soon as the set is there, the output stamped with the
//!   set's newest input arrival;
//! - at the time of an accepted `set_pose` call (see below);
//! - when neither came for `sensor_timeout` (default 2 / rate_hz) after the previous tick: a
//!   predict-only tick at the previous tick + `sensor_timeout`, then every 1 / rate_hz until a
//!   set comes, each flagged as a sensor timeout unless it finds a partial observation (as
//!   with `timer`). A gap shorter than `sensor_timeout` gives no
//!   extra tick: the next set's tick is one filter step, as one sensor period is.
//!
//! The earliest due tick goes first; stamps strictly increase (a tick due at or before the
//! previous stamp is stamped 1 ns after it). Nothing ticks before the first set or `set_pose`.
//! The models are told `rate_hz`, so with `set` the sets should come at that rate.
//!
//! In both modes:
//! - the action is the **newest accepted pressure command**, converted from pascals to the
//!   unit the models' manifest names (`kPa` for the test models: Pa / 1000);
//! - before a first set has initialised the ensemble (the authors' start: the sensor model's
//!   output is the state) the tick only counts as `waiting` and publishes nothing.
//!
//! # Reset and set pose
//! [`Pipeline::reset`] drops the ensemble at once (the filter's RNG and the models' mask stream
//! restart from the seed, as after [`Pipeline::new`]) and any set not yet used; the next set
//! re-initialises it, as at start-up. [`Pipeline::set_pose`] checks the pose (frame
//! `frames.base` or empty, finite values, a non-zero quaternion), drops any set not yet used
//! and makes the next tick (with `timer`: the next scheduled one; with `set`: one due at the
//! call) draw the ensemble around the pose instead of stepping ([`TickOutcome::PoseSet`]): the
//! output of that tick is the pose set. The covariance's diagonal gives the spread: position
//! variances (m²) and rotation variances (rad², about the pose's own axes, the convention of
//! the published covariance); a diagonal entry that is zero or negative is "not given" and
//! the configured initial spread is used for that axis. Off-diagonal terms are ignored. The
//! request's header stamp is not used: the pose is the state at that tick. A set arriving
//! between the call and that tick waits for the following tick. Both calls are counted.
//!
//! Per tick the pipeline copies 30 values and builds the output messages; nothing else
//! allocates (the filter and the synchroniser are preallocated).

mod counters;
mod error;
mod event;
mod inputs;
mod schedule;
#[cfg(test)]
mod tests;

pub use counters::{InputCounters, PipelineCounters};
pub use error::{PipelineError, RejectReason, Rejection, SetPoseError};
pub use event::{Input, InputRefused, InputReport, OnTick};
pub use inputs::{DueTick, InputStage};
pub use schedule::{Schedule, TickCause};

use crate::filter::{
    normalise_quaternion, DenkfFilter, Estimate, FilterConfig, FilterError, FilterMode, Models,
    Observation, StepKind,
};
use crate::msg::geometry_msgs::{
    Pose, PoseWithCovariance, PoseWithCovarianceStamped, Quaternion, Transform, TransformStamped,
    Vector3,
};
use crate::msg::sensor_msgs::Imu;
use crate::msg::std_msgs::Header;
use crate::msg::{EnsembleState, PressureCommand, Time, VirtualForce};
use crate::onnx::{OnnxModels, OnnxOptions};
use crate::params::DenkfParams;
use crate::sync::Nanos;

/// Values per IMU in the observation: accel xyz (m/s^2), then gyro xyz (rad/s).
pub const VALUES_PER_IMU: usize = 6;

/// What the pipeline needs from the models beyond [`Models`]: the filter configuration they
/// fit, and the shapes and units of their raw inputs.
pub trait PipelineModels: Models {
    /// A filter configuration matching the models (E, S, O, state normalisation, seed, the
    /// calibration for the estimator `mode`); the pipeline sets the rate and the virtual-force
    /// fields from the params.
    fn base_config(&self, mode: FilterMode) -> FilterConfig;
    /// Length of the raw observation the sensor model takes (6 per IMU).
    fn obs_raw_dim(&self) -> usize;
    /// Unit of each action value (`Pa`, `kPa`, `MPa` or `bar`); its length is the action size.
    fn action_units(&self) -> Vec<String>;
}

impl PipelineModels for OnnxModels {
    fn base_config(&self, mode: FilterMode) -> FilterConfig {
        self.filter_config_for(mode)
    }
    fn obs_raw_dim(&self) -> usize {
        self.manifest().dims.obs_raw
    }
    fn action_units(&self) -> Vec<String> {
        self.manifest().units.action.clone()
    }
}

/// The ONNX options the params ask for: ensemble size, seed, intra-op threads.
pub fn onnx_options(params: &DenkfParams) -> OnnxOptions {
    OnnxOptions::default()
        .with_ensemble_size(params.filter.ensemble_size)
        .with_seed(params.filter.seed)
        .with_intra_threads(params.filter.intra_op_threads)
        .with_rate_hz(params.schedule.rate_hz)
}

/// Factor from pascals to `unit`.
pub fn pascal_factor(unit: &str) -> Option<f64> {
    match unit.trim() {
        "Pa" => Some(1.0),
        "kPa" => Some(1e-3),
        "MPa" => Some(1e-6),
        "bar" => Some(1e-5),
        _ => None,
    }
}

/// What a tick did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TickOutcome {
    /// No estimate yet (no set has initialised the filter, or no pressure command yet).
    Waiting,
    /// The ensemble was drawn from this tick's set.
    Initialised,
    /// Predicted and corrected with this tick's set.
    Updated,
    /// Predicted only: no new set since the previous tick.
    PredictedOnly,
    /// Predicted only: the set was refused by the filter (see [`Pipeline::filter`]).
    ObservationRefused,
    /// The filter failed; the ensemble is dropped and the next set re-initialises it.
    FilterError,
    /// The ensemble was drawn around the pose of a [`Pipeline::set_pose`] call.
    PoseSet,
}

/// The messages one tick publishes.
#[derive(Debug, Clone, PartialEq)]
pub struct OutputMessages {
    /// The tip pose in `frames.base`, with the 6x6 (position, rotation vector) covariance.
    pub pose: PoseWithCovarianceStamped,
    /// Mean, covariance and members of the ensemble.
    pub ensemble: EnsembleState,
    /// The virtual force of this step.
    pub virtual_force: VirtualForce,
    /// `frames.base` -> `frames.tip`, when `publish_tf`.
    pub tf: Option<TransformStamped>,
}

/// The result of one tick.
#[derive(Debug, Clone, PartialEq)]
pub struct StepOutput {
    /// The tick time on the pipeline's clock (ns): scheduled (`step_on: timer`), or the set's
    /// arrival, the `set_pose` call or the timeout (`step_on: set`). The messages' header stamp.
    pub stamp_ns: Nanos,
    /// What the tick did.
    pub outcome: TickOutcome,
    /// Predicted only and no set for more than `sensor_timeout` (or never).
    pub sensor_timeout: bool,
    /// What to publish; `None` when the tick produced no estimate.
    pub messages: Option<OutputMessages>,
    /// The counters after this tick.
    pub counters: PipelineCounters,
}

/// A checked `set_pose` request, applied at the next tick.
#[derive(Debug, Clone, Copy, PartialEq)]
struct PendingPose {
    position: [f64; 3],
    orientation: [f64; 4],
    position_std: [f64; 3],
    rotation_std: [f64; 3],
}

/// The estimator pipeline (see the [module docs](self) for the rules): the [`InputStage`]
/// (checks, synchroniser, the newest set and action, the rate schedule) feeding the filter.
pub struct Pipeline<M: PipelineModels> {
    inputs: InputStage,
    filter: DenkfFilter<M>,
    pending_pose: Option<PendingPose>,
    last_filter_error: Option<FilterError>,
    /// The contact score's threshold in use (the params' or the model's).
    contact_threshold: f64,
}

impl<M: PipelineModels> std::fmt::Debug for Pipeline<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pipeline")
            .field("params", self.inputs.params())
            .field("counters", self.inputs.counters())
            .finish_non_exhaustive()
    }
}

impl<M: PipelineModels> Pipeline<M> {
    /// Builds the synchroniser and the filter from validated params and loaded models. Fails
    /// when they do not fit: 6 values per IMU topic, `pressure_count` actions in a known unit,
    /// `ensemble_size` members.
    pub fn new(params: DenkfParams, models: M) -> Result<Self, PipelineError> {
        let n_imu = params.inputs.imu_topics.len();
        if models.obs_raw_dim() != VALUES_PER_IMU * n_imu {
            return Err(PipelineError::Mismatch {
                key: "imu_topics",
                reason: format!(
                    "{n_imu} IMUs give {} values, the sensor model takes {}",
                    VALUES_PER_IMU * n_imu,
                    models.obs_raw_dim()
                ),
            });
        }
        let units = models.action_units();
        let base = models.base_config(params.filter.estimator);
        if base.ensemble_size != params.filter.ensemble_size {
            return Err(PipelineError::Mismatch {
                key: "ensemble_size",
                reason: format!(
                    "{} members asked, the models were loaded for {}",
                    params.filter.ensemble_size, base.ensemble_size
                ),
            });
        }
        let config = params.filter_config(base);
        let inputs = InputStage::new(params, &units)?;
        let filter = DenkfFilter::new(config, models)?;
        let contact_threshold = filter.contact_threshold();
        Ok(Self {
            contact_threshold,
            inputs,
            filter,
            pending_pose: None,
            last_filter_error: None,
        })
    }

    /// The params in use.
    pub fn params(&self) -> &DenkfParams {
        self.inputs.params()
    }

    /// The input stage (checks, synchroniser, schedule).
    pub fn inputs(&self) -> &InputStage {
        &self.inputs
    }

    /// The filter (its state, last rejection, models).
    pub fn filter(&self) -> &DenkfFilter<M> {
        &self.filter
    }

    /// The counters now.
    pub fn counters(&self) -> &PipelineCounters {
        self.inputs.counters()
    }

    /// Why the last [`TickOutcome::FilterError`] tick failed (for the caller to log).
    pub fn last_filter_error(&self) -> Option<&FilterError> {
        self.last_filter_error.as_ref()
    }

    /// Input index of the pressure command (after the IMUs).
    pub fn pressure_input(&self) -> usize {
        self.inputs.pressure_input()
    }

    /// Clock time at which the next tick is due ([`InputStage::next_tick_ns`]).
    pub fn next_tick_ns(&self) -> Option<Nanos> {
        self.inputs.next_tick_ns()
    }

    /// Drops the ensemble now (the filter's RNG and the models' masks restart from the seed)
    /// and any set not yet used, and forgets a pending `set_pose`: the next set
    /// re-initialises the filter. Counted as `resets`.
    pub fn reset(&mut self) {
        self.filter.reset();
        self.inputs.restart();
        self.pending_pose = None;
        self.inputs.counters_mut().resets += 1;
    }

    /// Makes the next tick draw the ensemble around `pose` (see the module docs), the call
    /// arriving at `now_ns` on the pipeline's clock. Drops any set not yet used. A refused
    /// request changes nothing and is counted as `set_pose_refused`.
    pub fn set_pose(
        &mut self,
        now_ns: Nanos,
        pose: &PoseWithCovarianceStamped,
    ) -> Result<(), SetPoseError> {
        match self.check_pose(pose) {
            Ok(p) => {
                self.inputs.request_pose_tick(now_ns);
                self.pending_pose = Some(p);
                self.inputs.counters_mut().set_pose_calls += 1;
                Ok(())
            }
            Err(e) => {
                self.inputs.counters_mut().set_pose_refused += 1;
                Err(e)
            }
        }
    }

    fn check_pose(&self, pose: &PoseWithCovarianceStamped) -> Result<PendingPose, SetPoseError> {
        let frame = &pose.header.frame_id;
        let base = &self.params().ros.frames.base;
        if !frame.is_empty() && frame != base {
            return Err(SetPoseError::WrongFrame {
                frame: frame.clone(),
                expected: base.clone(),
            });
        }
        let (p, o) = (&pose.pose.pose.position, &pose.pose.pose.orientation);
        let position = [p.x, p.y, p.z];
        let orientation = [o.x, o.y, o.z, o.w];
        if !position.iter().all(|v| v.is_finite()) {
            return Err(SetPoseError::NonFinite { what: "position" });
        }
        if !orientation.iter().all(|v| v.is_finite()) {
            return Err(SetPoseError::NonFinite {
                what: "orientation",
            });
        }
        if normalise_quaternion(orientation).is_none() {
            return Err(SetPoseError::DegenerateQuaternion {
                norm: orientation.iter().map(|v| v * v).sum::<f64>().sqrt(),
            });
        }
        let variances: [f64; 6] = std::array::from_fn(|i| pose.pose.covariance[i * 7]);
        if !variances.iter().all(|v| v.is_finite()) {
            return Err(SetPoseError::NonFinite {
                what: "covariance diagonal",
            });
        }
        let (mut position_std, mut rotation_std) = self.filter.default_pose_spread();
        for (k, v) in variances.iter().enumerate() {
            if *v > 0.0 {
                let std = v.sqrt();
                if k < 3 {
                    position_std[k] = std;
                } else {
                    rotation_std[k - 3] = std;
                }
            }
        }
        Ok(PendingPose {
            position,
            orientation,
            position_std,
            rotation_std,
        })
    }

    /// Hands an IMU message (topic `topic_index` in params order, arrived at `arrival_ns` on
    /// the pipeline's clock) to the input stage, then restarts the filter if its stamp was a
    /// time jump. A refused message is counted and returned for the caller to log.
    pub fn push_imu(
        &mut self,
        topic_index: usize,
        arrival_ns: Nanos,
        imu: &Imu,
    ) -> Result<(), Rejection> {
        let result = self.inputs.push_imu(topic_index, arrival_ns, imu);
        self.restart_after_time_jump();
        result
    }

    /// One pressure command (Pa), arrived at `arrival_ns`. The newest accepted one is the action.
    pub fn push_pressure(
        &mut self,
        arrival_ns: Nanos,
        command: &PressureCommand,
    ) -> Result<(), Rejection> {
        let result = self.inputs.push_pressure(arrival_ns, command);
        self.restart_after_time_jump();
        result
    }

    /// After a time jump the filter restarts too: the next set re-initialises it.
    fn restart_after_time_jump(&mut self) {
        if self.inputs.take_time_jump() {
            self.filter.reset();
            self.pending_pose = None;
        }
    }

    /// Performs the earliest tick due at `now_ns` (see the tick rule in the module docs), or
    /// returns `None` when none is due. Call in a loop until `None`.
    pub fn tick(&mut self, now_ns: Nanos) -> Option<StepOutput> {
        let due = self.inputs.take_due_tick(now_ns)?;
        let (outcome, messages) = match due.cause {
            TickCause::Pose => self.pose_tick(due.stamp_ns),
            _ => self.filter_tick(due.stamp_ns, due.has_observation),
        };
        let c = self.inputs.counters_mut();
        match outcome {
            TickOutcome::Waiting => c.waiting += 1,
            TickOutcome::Initialised => c.initialised += 1,
            TickOutcome::Updated => c.updated += 1,
            TickOutcome::PredictedOnly => c.predicted_only += 1,
            TickOutcome::ObservationRefused => c.observation_refused += 1,
            TickOutcome::FilterError => c.filter_errors += 1,
            TickOutcome::PoseSet => c.pose_set += 1,
        }
        let sensor_timeout = due.stale && outcome == TickOutcome::PredictedOnly;
        if sensor_timeout {
            c.timeouts += 1;
        }
        Some(StepOutput {
            stamp_ns: due.stamp_ns,
            outcome,
            sensor_timeout,
            messages,
            counters: *c,
        })
    }

    /// Draws the ensemble around the pending pose.
    fn pose_tick(&mut self, stamp_ns: Nanos) -> (TickOutcome, Option<OutputMessages>) {
        let Some(p) = self.pending_pose.take() else {
            return (TickOutcome::Waiting, None);
        };
        match self.filter.initialise_at_pose_with_spread(
            p.position,
            p.orientation,
            p.position_std,
            p.rotation_std,
        ) {
            Ok(est) => (
                TickOutcome::PoseSet,
                Some(build_messages(
                    self.inputs.params(),
                    self.contact_threshold,
                    stamp_ns,
                    est,
                )),
            ),
            Err(e) => {
                self.last_filter_error = Some(e);
                (TickOutcome::FilterError, None)
            }
        }
    }

    /// One filter step, corrected with the tick's observation when it has one.
    fn filter_tick(
        &mut self,
        stamp_ns: Nanos,
        have_obs: bool,
    ) -> (TickOutcome, Option<OutputMessages>) {
        let inputs = &self.inputs;
        let obs = have_obs.then(|| {
            Observation::new(inputs.obs(), inputs.labels(), inputs.present()).with_stamp(stamp_ns)
        });
        let result = inputs.action().map(|action| self.filter.step(action, obs));
        let (outcome, messages) = match result {
            None | Some(Err(FilterError::NotInitialised)) => (TickOutcome::Waiting, None),
            Some(Err(e)) => {
                if e.dropped_the_ensemble() {
                    self.inputs.counters_mut().ensemble_dropped += 1;
                }
                self.last_filter_error = Some(e);
                (TickOutcome::FilterError, None)
            }
            Some(Ok(est)) => {
                let outcome = match est.kind {
                    StepKind::Initialised => TickOutcome::Initialised,
                    StepKind::Updated => TickOutcome::Updated,
                    StepKind::Predicted => TickOutcome::PredictedOnly,
                    StepKind::Rejected => TickOutcome::ObservationRefused,
                };
                (
                    outcome,
                    Some(build_messages(
                        self.inputs.params(),
                        self.contact_threshold,
                        stamp_ns,
                        est,
                    )),
                )
            }
        };
        (outcome, messages)
    }
}

/// The messages of one estimate, stamped `stamp_ns`.
fn build_messages(
    params: &DenkfParams,
    contact_threshold: f64,
    stamp_ns: Nanos,
    est: &Estimate,
) -> OutputMessages {
    let header = Header {
        stamp: Time::from_nanos(stamp_ns),
        frame_id: params.ros.frames.base.clone(),
    };
    let position = est.position();
    let [x, y, z] = position;
    let orientation = est.orientation();
    let s = est.mean.len();
    let mut covariance = Vec::with_capacity(s * s);
    for r in 0..s {
        for c in 0..s {
            covariance.push(est.covariance[(r, c)]);
        }
    }
    let tf = params.ros.publish_tf.then(|| TransformStamped {
        header: header.clone(),
        child_frame_id: params.ros.frames.tip.clone(),
        transform: Transform {
            translation: Vector3 { x, y, z },
            rotation: Quaternion::from_xyzw(orientation),
        },
    });
    OutputMessages {
        pose: PoseWithCovarianceStamped {
            header: header.clone(),
            pose: PoseWithCovariance {
                pose: Pose::from_arrays(position, orientation),
                covariance: est.pose_covariance_row_major(),
            },
        },
        ensemble: EnsembleState {
            header: header.clone(),
            ensemble_size: est.ensemble_size as u32,
            state_dim: s as u32,
            rate_hz: params.schedule.rate_hz,
            used_observation: est.used_observation(),
            mean: est.mean.as_slice().to_vec(),
            covariance,
            // Members are S x E column-major: member by member, i.e. E x S row-major.
            members: est.members.as_slice().to_vec(),
        },
        virtual_force: VirtualForce {
            header,
            delta: est.virtual_force,
            p: params.virtual_force.p,
            position_scale: params.virtual_force.position_scale,
            residual: est.residual.as_slice().to_vec(),
            contact_score: est.contact_score,
            contact_threshold,
            contact: est.contact,
        },
        tf,
    }
}
