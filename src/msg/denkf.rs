//! The project's own messages (package `tensegrity_denkf_msgs`). The definitions are the `.msg`
//! files of `msgs/tensegrity_denkf_msgs/msg/`, embedded verbatim.

use super::ros_message;
use super::std_types::std_msgs::{Header, HEADER};
use serde::{Deserialize, Serialize};

/// `tensegrity_denkf_msgs/msg/PressureCommand`: one pressure per cylinder, in pascals.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PressureCommand {
    pub header: Header,
    /// Gauge pressures (Pa); cylinder c of layer l at index 8*l + c.
    pub pressures: Vec<f64>,
}
ros_message!(
    PressureCommand,
    PRESSURE_COMMAND,
    "tensegrity_denkf_msgs/msg/PressureCommand",
    include_str!("../../msgs/tensegrity_denkf_msgs/msg/PressureCommand.msg"),
    [HEADER]
);

/// `tensegrity_denkf_msgs/msg/EnsembleState`: the whole ensemble after one step.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EnsembleState {
    pub header: Header,
    pub ensemble_size: u32,
    pub state_dim: u32,
    pub rate_hz: f64,
    pub used_observation: bool,
    /// Mean state [x, y, z, qx, qy, qz, qw] (metres, unit quaternion).
    pub mean: Vec<f64>,
    /// S x S covariance, row-major.
    pub covariance: Vec<f64>,
    /// E x S members, row-major.
    pub members: Vec<f64>,
}
ros_message!(
    EnsembleState,
    ENSEMBLE_STATE,
    "tensegrity_denkf_msgs/msg/EnsembleState",
    include_str!("../../msgs/tensegrity_denkf_msgs/msg/EnsembleState.msg"),
    [HEADER]
);

/// `tensegrity_denkf_msgs/msg/VirtualForce`: the contact signal delta of one step.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct VirtualForce {
    pub header: Header,
    pub delta: f64,
    pub p: f64,
    pub position_scale: f64,
    /// Corrected minus predicted state mean (unscaled).
    pub residual: Vec<f64>,
    pub contact_threshold: f64,
    pub contact: bool,
}
ros_message!(
    VirtualForce,
    VIRTUAL_FORCE,
    "tensegrity_denkf_msgs/msg/VirtualForce",
    include_str!("../../msgs/tensegrity_denkf_msgs/msg/VirtualForce.msg"),
    [HEADER]
);
