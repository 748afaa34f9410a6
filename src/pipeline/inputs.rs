//! The pipeline's input stage, sans-io: the message checks, the synchroniser, the newest
//! unused set, the newest action and the tick schedule (the rules are in the
//! [pipeline docs](super)). It knows no models: [`super::Pipeline`] steps the filter on what a
//! due tick hands out, and `denkf extract` writes the same per-tick inputs as training data.
//!
//! Besides the per-message checks ([`Rejection`]), two rules keep the sets coming:
//! - **Time jumps.** A stamp more than `time_jump` behind its input's previous one (a bag
//!   played in a loop, a driver restarted) restarts the stage: the synchroniser is emptied,
//!   every input's stamp history forgotten, the message accepted, and the jump counted and
//!   reported ([`InputStage::take_time_jump`]) so that the filter restarts too.
//! - **Silent IMUs.** An IMU with no accepted message for `sensor_timeout` while others keep
//!   coming is left out: the synchroniser is rebuilt over the other inputs and its sets carry
//!   `imu_present = 0` for it (the models' way of handling a missing modality). Its next
//!   message brings it back. With no IMU left, no set forms (the filter predicts). Both are
//!   counted, and the silent IMUs are in the counters as a bit mask.
//!
//! And one for lossy links: a tick that finds no complete set takes the IMUs heard since the
//! last observation instead (**partial observation**, `sync.partial_min_imus`, counted as
//! `partial_observations`): per IMU its newest message of the newest group a set would have
//! been made of by now (with ApproximateTime, which emits a set once newer messages came, the
//! group before the newest messages; with ExactTime the newest), those within
//! `sync.max_interval` of the group's newest present, the others absent; when fewer than
//! `partial_min_imus` are, the tick has no observation. So a lost message costs the filter that
//! IMU for one step, with the latency a set has. Observations never go back in time: a complete
//! set no newer than the last observation is dropped (counted as superseded).

use crate::msg::sensor_msgs::Imu;
use crate::msg::PressureCommand;
use crate::params::{DenkfParams, SyncPolicyName};
use crate::pipeline::counters::PipelineCounters;
use crate::pipeline::error::{PipelineError, Rejection};
use crate::pipeline::schedule::{Schedule, TickCause};
use crate::pipeline::{pascal_factor, VALUES_PER_IMU};
use crate::sync::{
    ApproximateTime, ApproximateTimeOptions, ExactTime, ExactTimeOptions, MatchedSet, Nanos,
    SyncPolicy,
};

/// Inputs as the synchroniser holds them: `Copy`, no allocation. An IMU carries its input
/// index, as the synchroniser may run over a subset of the inputs.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Slot {
    Imu(usize, [f64; VALUES_PER_IMU]),
    Pressure,
}

/// An IMU message heard but not yet in an observation.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Unobserved {
    stamp_ns: Nanos,
    arrival_ns: Nanos,
    values: [f64; VALUES_PER_IMU],
}

/// Forgets the messages of `pair` stamped at or before `stamp` (an observation covered them).
fn forget_up_to(pair: &mut [Option<Unobserved>; 2], stamp: Nanos) {
    for u in pair.iter_mut() {
        if u.is_some_and(|u| u.stamp_ns <= stamp) {
            *u = None;
        }
    }
}

/// A tick that has come due; the observation and action it uses are read from the stage
/// ([`InputStage::obs`], [`InputStage::present`], [`InputStage::action`]) until the next one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DueTick {
    /// The tick's stamp (ns on the caller's clock).
    pub stamp_ns: Nanos,
    /// What made it due.
    pub cause: TickCause,
    /// [`InputStage::obs`] holds an observation for it (a set, or a partial observation).
    pub has_observation: bool,
    /// No observation, and a timeout tick or no set for more than `sensor_timeout` (or
    /// never); false for a pose tick.
    pub stale: bool,
}

/// Checks, synchronises and schedules the inputs (see the [module docs](self)).
pub struct InputStage {
    params: DenkfParams,
    /// Over the live inputs; `None` while every IMU is silent.
    sync: Option<Box<dyn SyncPolicy<Slot> + Send>>,
    /// The synchroniser's inputs (indices into the params' inputs).
    live: Vec<usize>,
    /// Arrival of the last accepted message per input.
    last_accept_ns: Vec<Option<Nanos>>,
    /// First arrival of any message.
    first_arrival_ns: Option<Nanos>,
    /// Drops of synchronisers since replaced.
    dropped_before: u64,
    /// A time jump not yet handed to the pipeline.
    time_jump_pending: bool,
    /// Scratch the synchroniser appends to.
    emitted: Vec<MatchedSet<Slot>>,
    /// The newest set not yet used by a tick.
    latest: Option<MatchedSet<Slot>>,
    /// Per IMU, its two newest accepted messages not yet in an observation, the newest first.
    unobserved: Vec<[Option<Unobserved>; 2]>,
    /// Newest IMU header stamp of the last observation taken (no later one may be older).
    observed_up_to: Option<Nanos>,
    /// Clock value of the last set's arrival.
    last_set_arrival_ns: Option<Nanos>,
    /// Last accepted header stamp per input.
    last_stamp: Vec<Option<Nanos>>,
    /// Pa -> model unit, per action value.
    action_factor: Vec<f64>,
    /// The newest command in the models' unit.
    action: Vec<f64>,
    have_action: bool,
    obs: Vec<f64>,
    present: Vec<bool>,
    labels: Vec<u8>,
    /// When ticks are due (and `sensor_timeout`).
    schedule: Schedule,
    counters: PipelineCounters,
}

fn seconds_to_ns(s: f64) -> Nanos {
    (s * 1e9).round() as Nanos
}

/// The params' synchroniser over `inputs` (indices into the IMUs then the pressure command).
fn build_sync(
    params: &DenkfParams,
    inputs: &[usize],
) -> Result<Box<dyn SyncPolicy<Slot> + Send>, PipelineError> {
    let s = &params.sync;
    Ok(match s.policy {
        SyncPolicyName::Approximate => {
            let mut options = ApproximateTimeOptions::new(s.queue_size)
                .with_max_interval(seconds_to_ns(s.max_interval))
                .with_age_penalty(s.age_penalty);
            if !s.inter_message_lower_bound.is_empty() {
                let bounds: Vec<Nanos> = inputs
                    .iter()
                    .map(|i| seconds_to_ns(s.inter_message_lower_bound[*i]))
                    .collect();
                options = options.with_inter_message_lower_bounds(&bounds);
            }
            Box::new(ApproximateTime::new(inputs.len(), options)?)
        }
        SyncPolicyName::Exact => Box::new(ExactTime::new(
            inputs.len(),
            ExactTimeOptions::new(s.queue_size),
        )?),
    })
}

impl InputStage {
    /// Builds the synchroniser from validated params; `action_units` (one per pressure, e.g.
    /// `kPa`) is the unit the action is handed out in.
    pub fn new(params: DenkfParams, action_units: &[String]) -> Result<Self, PipelineError> {
        let n_imu = params.inputs.imu_topics.len();
        let n_inputs = n_imu + 1;
        if action_units.len() != params.inputs.pressure_count {
            return Err(PipelineError::Mismatch {
                key: "pressure_count",
                reason: format!(
                    "{} pressures, the transition model takes {} actions",
                    params.inputs.pressure_count,
                    action_units.len()
                ),
            });
        }
        let action_factor = action_units
            .iter()
            .map(|u| pascal_factor(u).ok_or_else(|| PipelineError::ActionUnit { unit: u.clone() }))
            .collect::<Result<Vec<_>, _>>()?;
        let live: Vec<usize> = (0..n_inputs).collect();
        let sync = Some(build_sync(&params, &live)?);
        let counters = PipelineCounters {
            n_inputs,
            ..PipelineCounters::default()
        };
        Ok(Self {
            schedule: Schedule::new(
                params.schedule.step_on,
                params.schedule.rate_hz,
                seconds_to_ns(params.schedule.sensor_timeout_s()),
            ),
            labels: params.inputs.imu_labels.clone(),
            obs: vec![0.0; VALUES_PER_IMU * n_imu],
            present: vec![false; n_imu],
            action: vec![0.0; params.inputs.pressure_count],
            action_factor,
            have_action: false,
            last_stamp: vec![None; n_inputs],
            emitted: Vec::with_capacity(4),
            live,
            last_accept_ns: vec![None; n_inputs],
            first_arrival_ns: None,
            dropped_before: 0,
            time_jump_pending: false,
            latest: None,
            unobserved: vec![[None; 2]; n_imu],
            observed_up_to: None,
            last_set_arrival_ns: None,
            counters,
            sync,
            params,
        })
    }

    /// The params in use.
    pub fn params(&self) -> &DenkfParams {
        &self.params
    }

    /// The counters now.
    pub fn counters(&self) -> &PipelineCounters {
        &self.counters
    }

    pub(crate) fn counters_mut(&mut self) -> &mut PipelineCounters {
        &mut self.counters
    }

    /// Input index of the pressure command (after the IMUs).
    pub fn pressure_input(&self) -> usize {
        self.params.inputs.imu_topics.len()
    }

    /// Clock time at which the next tick is due: with `step_on: timer`, the next scheduled one
    /// once the first [`Self::take_due_tick`] call has fixed the schedule; with `step_on: set`,
    /// the earliest of a waiting set's arrival, a pose tick's call and the timeout, `None`
    /// before the first set or pose.
    pub fn next_tick_ns(&self) -> Option<Nanos> {
        self.schedule
            .next_due(self.waiting_set_arrival_ns())
            .map(|(t, _)| t)
    }

    /// Makes the next tick a pose tick ([`TickCause::Pose`]; with `step_on: set` due at
    /// `at_ns`), dropping the inputs not yet used: a `set_pose` call.
    pub fn request_pose_tick(&mut self, at_ns: Nanos) {
        self.drop_unused_inputs();
        self.schedule.request_pose(at_ns);
    }

    /// Drops the inputs not yet used and a pose tick not yet taken: a reset.
    pub fn restart(&mut self) {
        self.drop_unused_inputs();
        self.schedule.cancel_pose();
    }

    /// The raw observation of the last due tick's set: 6 values per IMU slot (accel m/s^2,
    /// gyro rad/s), params order; slots absent from the set keep their previous values.
    pub fn obs(&self) -> &[f64] {
        &self.obs
    }

    /// Which IMU slots the last due tick's set holds.
    pub fn present(&self) -> &[bool] {
        &self.present
    }

    /// The IMU mount labels, params order.
    pub fn labels(&self) -> &[u8] {
        &self.labels
    }

    /// The newest accepted command in the action unit, once one has arrived.
    pub fn action(&self) -> Option<&[f64]> {
        self.have_action.then_some(&self.action[..])
    }

    /// Counts the arrival and checks the stamp; the value checks are the caller's. A time jump
    /// restarts the stage and lets the message through.
    fn admit(&mut self, input: usize, arrival_ns: Nanos, stamp: Nanos) -> Result<(), Rejection> {
        let c = &mut self.counters.input[input];
        c.received += 1;
        c.first_arrival_ns.get_or_insert(arrival_ns);
        c.last_arrival_ns = Some(arrival_ns);
        self.first_arrival_ns.get_or_insert(arrival_ns);
        if stamp == 0 {
            return Err(Rejection::ZeroStamp);
        }
        let lead = seconds_to_ns(self.params.checks.max_stamp_lead);
        if lead > 0 && stamp.saturating_sub(arrival_ns) > lead {
            return Err(Rejection::FutureStamp {
                stamp,
                lead_ns: stamp - arrival_ns,
            });
        }
        if let Some(previous) = self.last_stamp[input] {
            let jump = seconds_to_ns(self.params.checks.time_jump);
            if jump > 0 && stamp < previous.saturating_sub(jump) {
                self.restart_on_time_jump();
            } else if stamp == previous {
                return Err(Rejection::Duplicate { stamp });
            } else if stamp < previous {
                return Err(Rejection::StampBackwards { previous, stamp });
            }
        }
        Ok(())
    }

    /// Empties the synchroniser and forgets the stamps: the inputs start over.
    fn restart_on_time_jump(&mut self) {
        self.counters.time_jumps += 1;
        self.time_jump_pending = true;
        self.last_stamp.iter_mut().for_each(|s| *s = None);
        self.observed_up_to = None;
        self.restart();
        self.rebuild_sync();
    }

    /// Whether a time jump restarted the stage since the last call (the pipeline then restarts
    /// the filter).
    pub fn take_time_jump(&mut self) -> bool {
        std::mem::take(&mut self.time_jump_pending)
    }

    /// A new synchroniser over the live inputs (none while no IMU is live).
    fn rebuild_sync(&mut self) {
        if let Some(old) = &self.sync {
            self.dropped_before += old.stats().total_dropped();
        }
        let n_imu = self.params.inputs.imu_topics.len();
        self.sync = if self.live.iter().any(|i| *i < n_imu) {
            // The params were validated and the live inputs are a subset: this cannot fail.
            build_sync(&self.params, &self.live).ok()
        } else {
            None
        };
    }

    /// Brings back `input` if it was silent; when `input` itself keeps coming (its `previous`
    /// message within `sensor_timeout`), leaves out the IMUs quiet for `sensor_timeout` at
    /// `now_ns` (a gap in every input is a late set, not a silent IMU). Rebuilds the
    /// synchroniser when that changes who is live.
    fn update_live(&mut self, input: usize, now_ns: Nanos, previous: Option<Nanos>) {
        let n_imu = self.params.inputs.imu_topics.len();
        let since = self.first_arrival_ns.unwrap_or(now_ns);
        let steady =
            previous.is_some_and(|p| now_ns.saturating_sub(p) <= self.schedule.timeout_ns());
        let mut changed = false;
        for i in 0..n_imu {
            let silent_bit = 1u32 << i;
            let is_silent = self.counters.silent_imus & silent_bit != 0;
            if i == input {
                if is_silent {
                    self.counters.silent_imus &= !silent_bit;
                    self.counters.imu_returned += 1;
                    changed = true;
                }
                continue;
            }
            let last = self.last_accept_ns[i].unwrap_or(since);
            if steady && !is_silent && now_ns.saturating_sub(last) > self.schedule.timeout_ns() {
                self.counters.silent_imus |= silent_bit;
                self.counters.imu_silenced += 1;
                changed = true;
            }
        }
        if changed {
            self.live = (0..=n_imu)
                .filter(|i| *i == n_imu || self.counters.silent_imus & (1 << i) == 0)
                .collect();
            self.drop_waiting_set();
            self.rebuild_sync();
        }
    }

    fn reject(&mut self, input: usize, why: Rejection) -> Rejection {
        self.counters.input[input].rejected[why.reason().index()] += 1;
        why
    }

    fn feed(&mut self, input: usize, arrival_ns: Nanos, stamp: Nanos, slot: Slot) {
        self.last_stamp[input] = Some(stamp);
        let previous = self.last_accept_ns[input].replace(arrival_ns);
        self.counters.input[input].accepted += 1;
        self.update_live(input, arrival_ns, previous);
        let Some(k) = self.live.iter().position(|i| *i == input) else {
            return;
        };
        let Some(sync) = self.sync.as_mut() else {
            return;
        };
        // The index is in range by construction: push cannot fail.
        if sync.push(k, stamp, slot, &mut self.emitted).is_ok() {
            let partial = self.live.len() < self.params.inputs.imu_topics.len() + 1;
            for set in self.emitted.drain(..) {
                self.counters.sets += 1;
                if partial {
                    self.counters.partial_sets += 1;
                }
                if self.latest.replace(set).is_some() {
                    self.counters.superseded_sets += 1;
                }
                self.last_set_arrival_ns = Some(arrival_ns);
            }
        }
        self.counters.sync_dropped = self.dropped_before + sync.stats().total_dropped();
    }

    /// One IMU message of the IMU topic `topic_index` (params order), arrived at `arrival_ns`
    /// on the caller's clock. A refused message is counted and returned for the caller to log.
    pub fn push_imu(
        &mut self,
        topic_index: usize,
        arrival_ns: Nanos,
        imu: &Imu,
    ) -> Result<(), Rejection> {
        if topic_index >= self.params.inputs.imu_topics.len() {
            return Err(Rejection::UnknownInput { index: topic_index });
        }
        let stamp = imu.header.stamp.as_nanos();
        if let Err(why) = self.admit(topic_index, arrival_ns, stamp) {
            return Err(self.reject(topic_index, why));
        }
        if let Some(frame) = self.params.inputs.imu_frames.get(topic_index) {
            if imu.header.frame_id != *frame {
                return Err(self.reject(topic_index, Rejection::WrongFrame));
            }
        }
        let (a, w) = (&imu.linear_acceleration, &imu.angular_velocity);
        let values = [a.x, a.y, a.z, w.x, w.y, w.z];
        if !values.iter().all(|v| v.is_finite()) {
            return Err(self.reject(topic_index, Rejection::NonFinite));
        }
        self.feed(
            topic_index,
            arrival_ns,
            stamp,
            Slot::Imu(topic_index, values),
        );
        let heard = &mut self.unobserved[topic_index];
        heard[1] = heard[0].replace(Unobserved {
            stamp_ns: stamp,
            arrival_ns,
            values,
        });
        Ok(())
    }

    /// One pressure command (Pa), arrived at `arrival_ns`. The newest accepted one is the action.
    pub fn push_pressure(
        &mut self,
        arrival_ns: Nanos,
        command: &PressureCommand,
    ) -> Result<(), Rejection> {
        let input = self.pressure_input();
        let stamp = command.header.stamp.as_nanos();
        if let Err(why) = self.admit(input, arrival_ns, stamp) {
            return Err(self.reject(input, why));
        }
        if command.pressures.len() != self.action.len() {
            let why = Rejection::WrongPressureCount {
                expected: self.action.len(),
                got: command.pressures.len(),
            };
            return Err(self.reject(input, why));
        }
        if !command.pressures.iter().all(|v| v.is_finite()) {
            return Err(self.reject(input, Rejection::NonFinite));
        }
        for ((a, p), f) in self
            .action
            .iter_mut()
            .zip(&command.pressures)
            .zip(&self.action_factor)
        {
            *a = p * f;
        }
        self.have_action = true;
        self.feed(input, arrival_ns, stamp, Slot::Pressure);
        Ok(())
    }

    /// Arrival of the newest set not yet used by a tick, if one waits.
    fn waiting_set_arrival_ns(&self) -> Option<Nanos> {
        self.latest.as_ref().and(self.last_set_arrival_ns)
    }

    /// Drops the waiting set, if any (counted as superseded), and the IMU messages heard
    /// since the last observation (no partial observation is made of them): a reset, a
    /// `set_pose`, a time jump.
    fn drop_unused_inputs(&mut self) {
        self.unobserved.iter_mut().for_each(|u| *u = [None; 2]);
        self.drop_waiting_set();
    }

    /// Drops the waiting set, if any (counted as superseded).
    fn drop_waiting_set(&mut self) {
        if self.latest.take().is_some() {
            self.counters.superseded_sets += 1;
        }
    }

    /// Moves the waiting set, if any, into [`Self::obs`] / [`Self::present`]; false if none
    /// (or if it is no newer than the last observation: dropped, counted as superseded).
    fn take_waiting_set(&mut self) -> bool {
        let Some(set) = self.latest.take() else {
            return false;
        };
        let imu_stamps = (0..self.live.len())
            .filter(|k| matches!(set.message(*k), Some(Slot::Imu(..))))
            .map(|k| set.stamps()[k]);
        let newest = imu_stamps.max().unwrap_or(Nanos::MIN);
        if self.observed_up_to.is_some_and(|t| newest <= t) {
            self.counters.superseded_sets += 1;
            return false;
        }
        self.present.iter_mut().for_each(|p| *p = false);
        for k in 0..self.live.len() {
            if let Some(Slot::Imu(i, v)) = set.message(k) {
                self.obs[VALUES_PER_IMU * i..VALUES_PER_IMU * (i + 1)].copy_from_slice(v);
                self.present[*i] = true;
                let stamp = set.stamps()[k];
                forget_up_to(&mut self.unobserved[*i], stamp);
            }
        }
        self.observed_up_to = Some(newest);
        true
    }

    /// A partial observation (see the [module docs](self)) of the messages arrived by `at_ns`
    /// into [`Self::obs`] / [`Self::present`]: false, changing nothing, when fewer than
    /// `sync.partial_min_imus` IMUs qualify (or it is 0).
    fn take_partial_observation(&mut self, at_ns: Nanos) -> bool {
        let min = self.params.sync.partial_min_imus.min(self.unobserved.len());
        if min == 0 {
            return false;
        }
        let window = seconds_to_ns(self.params.sync.max_interval);
        let after = self.observed_up_to.unwrap_or(Nanos::MIN);
        let heard =
            |u: &Option<Unobserved>| u.filter(|u| u.arrival_ns <= at_ns && u.stamp_ns > after);
        // ApproximateTime emits a set only once newer messages have come: the newest messages
        // (within max_interval of the newest heard) may still complete one, only older ones
        // are taken. ExactTime emits a set as it completes: the newest are taken.
        let Some(newest) = self
            .unobserved
            .iter()
            .flatten()
            .filter_map(heard)
            .map(|u| u.stamp_ns)
            .max()
        else {
            return false;
        };
        let pending_from = match self.params.sync.policy {
            SyncPolicyName::Approximate => newest.saturating_sub(window),
            SyncPolicyName::Exact => Nanos::MAX,
        };
        let pick = |pair: &[Option<Unobserved>; 2]| {
            pair.iter()
                .filter_map(heard)
                .find(|u| u.stamp_ns < pending_from)
        };
        let Some(group_end) = self
            .unobserved
            .iter()
            .filter_map(pick)
            .map(|u| u.stamp_ns)
            .max()
        else {
            return false;
        };
        let group_start = group_end.saturating_sub(window);
        let count = self
            .unobserved
            .iter()
            .filter_map(pick)
            .filter(|u| u.stamp_ns >= group_start)
            .count();
        if count < min {
            return false;
        }
        for (i, pair) in self.unobserved.iter_mut().enumerate() {
            let taken = pick(pair).filter(|u| u.stamp_ns >= group_start);
            self.present[i] = taken.is_some();
            if let Some(u) = taken {
                self.obs[VALUES_PER_IMU * i..VALUES_PER_IMU * (i + 1)].copy_from_slice(&u.values);
            }
            forget_up_to(pair, group_end);
        }
        self.observed_up_to = Some(group_end);
        self.counters.partial_observations += 1;
        true
    }

    /// The observation of a tick at `at_ns`: the waiting complete set, else a partial
    /// observation.
    fn take_observation(&mut self, at_ns: Nanos) -> bool {
        self.take_waiting_set() || self.take_partial_observation(at_ns)
    }

    /// No set has arrived for more than `sensor_timeout` before `stamp_ns` (or none ever).
    fn stale_at(&self, stamp_ns: Nanos) -> bool {
        self.last_set_arrival_ns
            .is_none_or(|t| stamp_ns.saturating_sub(t) > self.schedule.timeout_ns())
    }

    /// Takes the earliest tick due at `now_ns` (the tick rule of the [pipeline docs](super)),
    /// if any, counts it and, unless it is a pose tick, moves its observation into
    /// [`Self::obs`] / [`Self::present`]: the waiting set, else a partial observation. Call in
    /// a loop until `None`. The pipeline steps the filter on it; `denkf extract` writes it.
    pub fn take_due_tick(&mut self, now_ns: Nanos) -> Option<DueTick> {
        let (stamp_ns, cause) = self.schedule.take(now_ns, self.waiting_set_arrival_ns())?;
        self.counters.ticks += 1;
        let has_observation = match cause {
            TickCause::Pose => false,
            TickCause::Timeout => self.take_partial_observation(stamp_ns),
            TickCause::Schedule | TickCause::Set => self.take_observation(stamp_ns),
        };
        let stale = !has_observation
            && match cause {
                TickCause::Pose => false,
                TickCause::Timeout => true,
                TickCause::Schedule | TickCause::Set => self.stale_at(stamp_ns),
            };
        Some(DueTick {
            stamp_ns,
            cause,
            has_observation,
            stale,
        })
    }
}
