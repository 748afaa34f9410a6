//! The project's own messages (package `tensegrity_denkf_msgs`). The definitions are the `.msg`
//! files of `msgs/tensegrity_denkf_msgs/msg/`, embedded verbatim, and the two halves of the
//! `.srv` files of `msgs/tensegrity_denkf_msgs/srv/` (rosidl's `<Service>_Request` and
//! `<Service>_Response` messages).

use super::ros_message;
use super::std_types::geometry_msgs::{PoseWithCovarianceStamped, POSE_WITH_COVARIANCE_STAMPED};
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
    pub contact_score: f64,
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

/// The request (`half == 0`) or response (`half == 1`) part of a `.srv` text: the lines before
/// or after the `---` line.
const fn srv_part(text: &'static str, half: usize) -> &'static str {
    let b = text.as_bytes();
    let mut line = 0;
    while line + 3 <= b.len() {
        let at_line_start = line == 0 || b[line - 1] == b'\n';
        let ends = line + 3 == b.len() || b[line + 3] == b'\n';
        if at_line_start && b[line] == b'-' && b[line + 1] == b'-' && b[line + 2] == b'-' && ends {
            let (request, rest) = b.split_at(line);
            let response = if rest.len() > 4 {
                rest.split_at(4).1
            } else {
                &[]
            };
            let part = if half == 0 { request } else { response };
            return match std::str::from_utf8(part) {
                Ok(s) => s,
                Err(_) => panic!("not UTF-8"),
            };
        }
        line += 1;
    }
    panic!("no --- line in the .srv text")
}

const SET_POSE_SRV: &str = include_str!("../../msgs/tensegrity_denkf_msgs/srv/SetPose.srv");

/// `tensegrity_denkf_msgs/srv/SetPose` request: the pose to set (see the `.srv` file).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SetPoseRequest {
    pub pose: PoseWithCovarianceStamped,
}
ros_message!(
    SetPoseRequest,
    SET_POSE_REQUEST,
    "tensegrity_denkf_msgs/srv/SetPose_Request",
    srv_part(SET_POSE_SRV, 0),
    [POSE_WITH_COVARIANCE_STAMPED]
);

/// `tensegrity_denkf_msgs/srv/SetPose` response.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SetPoseResponse {
    /// Whether the pose was taken.
    pub success: bool,
    /// If not, why.
    pub message: String,
}
ros_message!(
    SetPoseResponse,
    SET_POSE_RESPONSE,
    "tensegrity_denkf_msgs/srv/SetPose_Response",
    srv_part(SET_POSE_SRV, 1),
    []
);

/// `tensegrity_denkf_msgs/srv/SetPose`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SetPose;

impl super::RosService for SetPose {
    const TYPE_NAME: &'static str = "tensegrity_denkf_msgs/srv/SetPose";
    type Request = SetPoseRequest;
    type Response = SetPoseResponse;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn srv_halves() {
        assert_eq!(srv_part("a\n---\nb\n", 0), "a\n");
        assert_eq!(srv_part("a\n---\nb\n", 1), "b\n");
        assert_eq!(srv_part("---\n", 0), "");
        assert_eq!(srv_part("---\n", 1), "");
        assert_eq!(srv_part("---", 1), "");
        assert!(SET_POSE_REQUEST
            .definition
            .contains("geometry_msgs/PoseWithCovarianceStamped pose"));
        assert!(!SET_POSE_REQUEST.definition.contains("bool success"));
        assert!(SET_POSE_RESPONSE.definition.contains("bool success"));
        assert_eq!(
            SET_POSE_REQUEST.dds_type_name(),
            "tensegrity_denkf_msgs::srv::dds_::SetPose_Request_"
        );
    }
}
