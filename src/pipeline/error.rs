//! Typed errors of the pipeline: construction failures and input rejections.

use crate::filter::FilterError;
use crate::sync::{Nanos, SyncError};

/// Why a [`Pipeline`](super::Pipeline) could not be built. Never raised while running.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// The synchroniser refused the params' `sync.*` settings.
    #[error("synchroniser settings: {0}")]
    Sync(#[from] SyncError),
    /// The filter refused its configuration.
    #[error("filter configuration: {0}")]
    Filter(#[from] FilterError),
    /// The params do not fit the models (a count of IMUs, pressures or members).
    #[error("parameter `{key}` does not fit the models: {reason}")]
    Mismatch {
        /// The parameter.
        key: &'static str,
        /// What the models expect.
        reason: String,
    },
    /// The models' manifest names an action unit this crate cannot convert pascals to.
    #[error("the models take the action in `{unit}`, which is not one of Pa, kPa, MPa, bar")]
    ActionUnit {
        /// The unit the manifest names.
        unit: String,
    },
}

/// Why one input message was refused (counted per input and reason; the caller logs it).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum Rejection {
    /// The topic index is not one of the params' IMU topics.
    #[error("input {index} is not an IMU topic of the params")]
    UnknownInput {
        /// The index given.
        index: usize,
    },
    /// A value used by the filter is NaN or infinite.
    #[error("non-finite value")]
    NonFinite,
    /// The pressure command does not hold `pressure_count` values.
    #[error("{got} pressures, expected {expected}")]
    WrongPressureCount {
        /// `pressure_count`.
        expected: usize,
        /// The command's length.
        got: usize,
    },
    /// The header stamp is zero (an unstamped message).
    #[error("header stamp is zero")]
    ZeroStamp,
    /// The header stamp is before the previous accepted one of the same input (by less than
    /// `time_jump`: a bigger step back is a time jump, which restarts the inputs instead).
    #[error("header stamp {stamp} ns is before the previous {previous} ns")]
    StampBackwards {
        /// The previous accepted stamp.
        previous: Nanos,
        /// This message's stamp.
        stamp: Nanos,
    },
    /// The header stamp equals the previous accepted one of the same input (a duplicate).
    #[error("duplicate: header stamp {stamp} ns again")]
    Duplicate {
        /// The repeated stamp.
        stamp: Nanos,
    },
    /// The header stamp is more than `max_stamp_lead` ahead of the message's arrival.
    #[error("header stamp {stamp} ns is {lead_ns} ns ahead of its arrival")]
    FutureStamp {
        /// This message's stamp.
        stamp: Nanos,
        /// How far ahead of the arrival it is.
        lead_ns: Nanos,
    },
    /// The IMU message's `header.frame_id` is not the one `imu_frames` gives for its topic.
    #[error("frame_id is not the IMU's frame in imu_frames")]
    WrongFrame,
}

/// A rejection's reason without its details: the counters' index.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum RejectReason {
    /// [`Rejection::UnknownInput`].
    UnknownInput,
    /// [`Rejection::NonFinite`].
    NonFinite,
    /// [`Rejection::WrongPressureCount`].
    WrongPressureCount,
    /// [`Rejection::ZeroStamp`].
    ZeroStamp,
    /// [`Rejection::StampBackwards`].
    StampBackwards,
    /// [`Rejection::Duplicate`].
    Duplicate,
    /// [`Rejection::FutureStamp`].
    FutureStamp,
    /// [`Rejection::WrongFrame`].
    WrongFrame,
}

impl RejectReason {
    /// Every reason, in counter order.
    pub const ALL: [RejectReason; 8] = [
        RejectReason::UnknownInput,
        RejectReason::NonFinite,
        RejectReason::WrongPressureCount,
        RejectReason::ZeroStamp,
        RejectReason::StampBackwards,
        RejectReason::Duplicate,
        RejectReason::FutureStamp,
        RejectReason::WrongFrame,
    ];

    /// A short snake_case name for logs and diagnostics.
    pub fn name(self) -> &'static str {
        match self {
            RejectReason::UnknownInput => "unknown_input",
            RejectReason::NonFinite => "non_finite",
            RejectReason::WrongPressureCount => "wrong_pressure_count",
            RejectReason::ZeroStamp => "zero_stamp",
            RejectReason::StampBackwards => "stamp_backwards",
            RejectReason::Duplicate => "duplicate",
            RejectReason::FutureStamp => "future_stamp",
            RejectReason::WrongFrame => "wrong_frame",
        }
    }

    /// Index into [`InputCounters::rejected`](super::InputCounters::rejected).
    pub fn index(self) -> usize {
        self as usize
    }
}

impl Rejection {
    /// The reason, for counting.
    pub fn reason(&self) -> RejectReason {
        match self {
            Rejection::UnknownInput { .. } => RejectReason::UnknownInput,
            Rejection::NonFinite => RejectReason::NonFinite,
            Rejection::WrongPressureCount { .. } => RejectReason::WrongPressureCount,
            Rejection::ZeroStamp => RejectReason::ZeroStamp,
            Rejection::StampBackwards { .. } => RejectReason::StampBackwards,
            Rejection::Duplicate { .. } => RejectReason::Duplicate,
            Rejection::FutureStamp { .. } => RejectReason::FutureStamp,
            Rejection::WrongFrame => RejectReason::WrongFrame,
        }
    }
}

/// Why a [`Pipeline::set_pose`](super::Pipeline::set_pose) request was refused (counted; the
/// state is left as it was).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SetPoseError {
    /// The pose is in another frame than `frames.base` (no transforms are looked up).
    #[error(
        "the pose is in frame `{frame}`; poses are taken in `{expected}` (or an empty frame_id)"
    )]
    WrongFrame {
        /// The request's `header.frame_id`.
        frame: String,
        /// `frames.base`.
        expected: String,
    },
    /// A position, orientation or covariance-diagonal value is NaN or infinite.
    #[error("non-finite {what}")]
    NonFinite {
        /// Which part.
        what: &'static str,
    },
    /// The orientation quaternion has (nearly) zero length.
    #[error("the orientation quaternion has length {norm}")]
    DegenerateQuaternion {
        /// Its length.
        norm: f64,
    },
}
