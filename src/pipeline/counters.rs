//! Diagnostics counters of the pipeline: plain `Copy` values, no allocation to hand out.

use crate::pipeline::error::RejectReason;
use crate::sync::{Nanos, MAX_INPUTS};

/// Counters of one input (an IMU topic or the pressure command).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct InputCounters {
    /// Messages pushed.
    pub received: u64,
    /// Messages accepted (handed to the synchroniser).
    pub accepted: u64,
    /// Messages refused, indexed by [`RejectReason::index`].
    pub rejected: [u64; RejectReason::ALL.len()],
    /// Arrival time of the first and the last message (caller's clock, ns).
    pub first_arrival_ns: Option<Nanos>,
    /// Arrival time of the last message.
    pub last_arrival_ns: Option<Nanos>,
}

impl InputCounters {
    /// Mean arrival rate (Hz) between the first and the last message; 0 with fewer than two.
    pub fn rate_hz(&self) -> f64 {
        match (self.first_arrival_ns, self.last_arrival_ns) {
            (Some(a), Some(b)) if b > a && self.received > 1 => {
                (self.received - 1) as f64 * 1e9 / (b - a) as f64
            }
            _ => 0.0,
        }
    }

    /// Messages refused for `reason`.
    pub fn rejected_for(&self, reason: RejectReason) -> u64 {
        self.rejected[reason.index()]
    }

    /// Messages refused for any reason.
    pub fn rejected_total(&self) -> u64 {
        self.rejected.iter().sum()
    }
}

/// Counters of the whole pipeline (inputs, synchroniser, ticks).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PipelineCounters {
    /// Number of inputs in use: the IMUs in params order, then the pressure command.
    pub n_inputs: usize,
    /// Per input; only the first `n_inputs` are meaningful (see [`Self::inputs`]).
    pub input: [InputCounters; MAX_INPUTS],
    /// Complete sets the synchroniser emitted.
    pub sets: u64,
    /// Messages the synchroniser dropped (never part of a set).
    pub sync_dropped: u64,
    /// Sets no tick used: replaced by a newer one before a tick, or dropped by a `reset` or
    /// `set_pose` call.
    pub superseded_sets: u64,
    /// Ticks performed.
    pub ticks: u64,
    /// Ticks that produced no estimate: no observation has initialised the filter yet, or no
    /// pressure command has arrived.
    pub waiting: u64,
    /// Ticks that (re)initialised the ensemble from an observation.
    pub initialised: u64,
    /// Ticks that predicted and corrected.
    pub updated: u64,
    /// Ticks that predicted only, no set being available.
    pub predicted_only: u64,
    /// Of those, the ticks flagged as a sensor timeout (no set for over `sensor_timeout`).
    pub timeouts: u64,
    /// Ticks whose set the filter refused (predicted only; e.g. S not positive definite).
    pub observation_refused: u64,
    /// Ticks where the filter failed (the ensemble is dropped and re-initialised later).
    pub filter_errors: u64,
    /// Of those, the ensembles dropped as unhealthy: spread out of `[min_spread, max_spread]`
    /// (collapse or divergence) or a non-finite member. The next set re-initialises them.
    pub ensemble_dropped: u64,
    /// Ticks that drew the ensemble around a pose given by `set_pose`.
    pub pose_set: u64,
    /// `reset` calls.
    pub resets: u64,
    /// Accepted `set_pose` calls.
    pub set_pose_calls: u64,
    /// Refused `set_pose` calls (wrong frame, non-finite values).
    pub set_pose_refused: u64,
    /// Time jumps: an input's stamp went back by more than `time_jump` (a looped bag, a
    /// restarted driver); the inputs and the filter restarted.
    pub time_jumps: u64,
    /// Times an IMU fell silent for `sensor_timeout` and was left out of the sets.
    pub imu_silenced: u64,
    /// Times a silent IMU came back into the sets.
    pub imu_returned: u64,
    /// Sets made without one or more silent IMUs (`imu_present` 0 for them).
    pub partial_sets: u64,
    /// Ticks with no complete set whose observation was the IMUs heard since the last one
    /// (`sync.partial_min_imus`; the others absent): messages lost on the way.
    pub partial_observations: u64,
    /// IMUs silent now, one bit per IMU input (params order).
    pub silent_imus: u32,
}

impl PipelineCounters {
    /// The counters of the inputs in use.
    pub fn inputs(&self) -> &[InputCounters] {
        &self.input[..self.n_inputs]
    }

    /// Ticks that produced an estimate.
    pub fn steps(&self) -> u64 {
        self.initialised
            + self.updated
            + self.predicted_only
            + self.observation_refused
            + self.pose_set
    }

    /// Share of the estimating ticks that used no observation (predicted only or refused).
    pub fn predict_only_share(&self) -> f64 {
        let steps = self.steps();
        if steps == 0 {
            0.0
        } else {
            (self.predicted_only + self.observation_refused) as f64 / steps as f64
        }
    }

    /// Rejections over all inputs for `reason`.
    pub fn rejected_for(&self, reason: RejectReason) -> u64 {
        self.inputs().iter().map(|c| c.rejected_for(reason)).sum()
    }

    /// Rejections over all inputs and reasons.
    pub fn rejected_total(&self) -> u64 {
        self.inputs()
            .iter()
            .map(InputCounters::rejected_total)
            .sum()
    }
}
