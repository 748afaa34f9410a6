//! What the simulator emits at each output instant.

use crate::sim::kinematics::SegmentShape;
use crate::sim::robot::{N_LAYERS, N_PRESSURES};

/// A pose in the base frame (REP 103: x, y, z in metres; z up).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Position, m.
    pub position: [f64; 3],
    /// Orientation quaternion (x, y, z, w), unit, `w >= 0`.
    pub orientation: [f64; 4],
}

/// External push ground truth at the output instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Push {
    /// Total push force in the base frame, N (zero when none acts).
    pub force: [f64; 3],
    /// True while a push window is open (its force may be ramping).
    pub active: bool,
    /// Application point of the (first) push in the base frame, m (zero when none acts).
    pub point: [f64; 3],
}

/// Ground truth of what the faults did to one emitted message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImuStatus {
    /// No fault.
    Ok,
    /// Values repeated from before a `Stuck` window.
    Stuck,
    /// Values replaced by NaN.
    NaN,
    /// Delivered late (`deliver_ns` includes a `Late` window's delay).
    Late,
}

/// One IMU message (REP 145: sensor frame, SI units; orientation unknown).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuReading {
    /// Mount label, 1..=20.
    pub label: u8,
    /// Header stamp: true time plus the IMU's clock offset and jitter, ns from t = 0.
    pub stamp_ns: i64,
    /// When the message reaches the receiver (true time plus latency and lateness), ns.
    pub deliver_ns: i64,
    /// Specific force in the IMU frame, m/s^2 (at rest about +9.81 "up").
    pub linear_acceleration: [f64; 3],
    /// Angular rate in the IMU frame, rad/s.
    pub angular_velocity: [f64; 3],
    /// All six values are finite.
    pub valid: bool,
    /// What the faults did to it.
    pub status: ImuStatus,
}

/// Everything at one output instant.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Output index, 1 for the first sample.
    pub index: u64,
    /// True time of this output instant, ns from t = 0 (`round(index * 1e9 / rate)`).
    pub stamp_ns: i64,
    /// Internal samples averaged into the IMU values of this output.
    pub internal_steps: u32,
    /// Emitted IMU messages, in placement order (silent and dropped ones left out).
    pub imus: Vec<ImuReading>,
    /// Placed labels with no message at this instant (silent window or drop).
    pub missing_labels: Vec<u8>,
    /// Commanded (desired) pressures, MPa, index `8 * layer + cylinder`.
    pub pressure_command: [f64; N_PRESSURES],
    /// Current (valve) pressures as reported, MPa (valve lag plus reading noise).
    pub pressure_current: [f64; N_PRESSURES],
    /// True tip (end-effector) pose.
    pub tip_true: Pose,
    /// MoCap tip pose (true pose plus sub-mm / sub-degree noise).
    pub tip_mocap: Pose,
    /// Push ground truth.
    pub push: Push,
    /// True segment shapes (kx, ky in rad/m; strain).
    pub segments: [SegmentShape; N_LAYERS],
    /// Index of the current motion target (trial), 0 for the first.
    pub trial: u64,
}
