//! The one call that drives the pipeline: [`Pipeline::handle`] takes an input as it arrives
//! and hands out every output it made due, in the order of the tick rule (the ticks due by the
//! input's arrival, the input, the ticks it made due); [`Pipeline::advance`] does the same for
//! the clock alone. The node, `denkf replay` and `denkf replay --publish` drive the pipeline
//! only through these two, so the same inputs at the same clock values give the same outputs.

use crate::filter::FilterError;
use crate::msg::geometry_msgs::PoseWithCovarianceStamped;
use crate::msg::sensor_msgs::Imu;
use crate::msg::PressureCommand;
use crate::pipeline::{Pipeline, PipelineModels, Rejection, SetPoseError, StepOutput, TickOutcome};
use crate::sync::Nanos;

/// One input to the pipeline, as it arrives.
#[derive(Debug, Clone, Copy)]
pub enum Input<'a> {
    /// A message of the IMU topic with this index (params order).
    Imu(usize, &'a Imu),
    /// A pressure command (Pa).
    Pressure(&'a PressureCommand),
    /// A `set_pose` call.
    SetPose(&'a PoseWithCovarianceStamped),
    /// A `reset` call.
    Reset,
}

/// Why an input changed nothing.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InputRefused {
    /// A message failed its checks (counted per input and reason).
    #[error("{0}")]
    Message(Rejection),
    /// A `set_pose` request was refused (counted).
    #[error("set_pose refused: {0}")]
    Pose(SetPoseError),
}

/// What became of one input, for the caller to log or answer.
#[derive(Debug, Clone, PartialEq)]
pub struct InputReport {
    /// The input of a message: the IMUs in params order, then the pressure command.
    pub input: Option<usize>,
    /// Taken, or why not.
    pub result: Result<(), InputRefused>,
    /// The message's stamp went back by more than `time_jump`: the inputs and the filter
    /// restarted.
    pub time_jump: bool,
    /// The set of IMUs left out as silent changed: the new mask (bit i: IMU i).
    pub silent_imus: Option<u32>,
}

/// One tick's output as [`Pipeline::handle`] hands it out, with why the filter failed when
/// the outcome is [`TickOutcome::FilterError`].
pub type OnTick<'f, E> = dyn FnMut(StepOutput, Option<&FilterError>) -> Result<(), E> + 'f;

impl<M: PipelineModels> Pipeline<M> {
    /// Every tick due at `now_ns`, each output handed to `on_tick` (with `step_on: timer` the
    /// first call fixes the schedule there). Stops at the first error `on_tick` returns.
    pub fn advance<E>(&mut self, now_ns: Nanos, on_tick: &mut OnTick<'_, E>) -> Result<(), E> {
        while let Some(out) = self.tick(now_ns) {
            let error = match out.outcome {
                TickOutcome::FilterError => self.last_filter_error(),
                _ => None,
            };
            on_tick(out, error)?;
        }
        Ok(())
    }

    /// An input arrived at `now_ns` on the pipeline's clock: the ticks due by then (a tick due
    /// exactly then comes first), the input, the ticks it made due (`step_on: set`: the set it
    /// completed, a `set_pose`), each output handed to `on_tick`.
    pub fn handle<E>(
        &mut self,
        now_ns: Nanos,
        input: Input<'_>,
        on_tick: &mut OnTick<'_, E>,
    ) -> Result<InputReport, E> {
        self.advance(now_ns, on_tick)?;
        let before = *self.counters();
        let (index, result) = match input {
            Input::Imu(i, imu) => (
                Some(i),
                self.push_imu(i, now_ns, imu).map_err(InputRefused::Message),
            ),
            Input::Pressure(c) => (
                Some(self.pressure_input()),
                self.push_pressure(now_ns, c).map_err(InputRefused::Message),
            ),
            Input::SetPose(pose) => (
                None,
                self.set_pose(now_ns, pose).map_err(InputRefused::Pose),
            ),
            Input::Reset => {
                self.reset();
                (None, Ok(()))
            }
        };
        let after = self.counters();
        let report = InputReport {
            input: index,
            result,
            time_jump: after.time_jumps > before.time_jumps,
            silent_imus: (after.silent_imus != before.silent_imus).then_some(after.silent_imus),
        };
        self.advance(now_ns, on_tick)?;
        Ok(report)
    }
}
