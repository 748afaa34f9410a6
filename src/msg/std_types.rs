//! Mirrors of the standard ROS 2 (Jazzy) messages the estimator uses, with their definitions.
//! Definitions are the fields of the upstream `.msg` files, comments left out.

use super::ros_message;
use serde::{Deserialize, Serialize};

pub mod builtin_interfaces {
    use super::*;

    /// `builtin_interfaces/msg/Time`: seconds and nanoseconds since the epoch (or of the clock).
    #[derive(
        Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
    )]
    pub struct Time {
        pub sec: i32,
        pub nanosec: u32,
    }
    ros_message!(
        Time,
        TIME,
        "builtin_interfaces/msg/Time",
        "int32 sec\nuint32 nanosec\n",
        []
    );

    impl Time {
        /// From nanoseconds; negative values are floored (so `nanosec` stays in 0..1e9).
        pub fn from_nanos(ns: i64) -> Self {
            let sec = ns.div_euclid(1_000_000_000);
            let nanosec = ns.rem_euclid(1_000_000_000) as u32;
            Self {
                sec: sec.clamp(i32::MIN as i64, i32::MAX as i64) as i32,
                nanosec,
            }
        }

        /// Nanoseconds since the epoch.
        pub fn as_nanos(&self) -> i64 {
            self.sec as i64 * 1_000_000_000 + self.nanosec as i64
        }
    }
}

pub mod std_msgs {
    use super::builtin_interfaces::{Time, TIME};
    use super::*;

    /// `std_msgs/msg/Header`: stamp and coordinate frame.
    #[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
    pub struct Header {
        pub stamp: Time,
        pub frame_id: String,
    }
    ros_message!(
        Header,
        HEADER,
        "std_msgs/msg/Header",
        "builtin_interfaces/Time stamp\nstring frame_id\n",
        [TIME]
    );

    /// `std_msgs/msg/Empty`: no fields; on the wire the one byte rosidl gives every empty
    /// structure.
    #[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
    pub struct Empty {
        #[serde(default)]
        pub structure_needs_at_least_one_member: u8,
    }
    ros_message!(Empty, EMPTY, "std_msgs/msg/Empty", "", []);
}

pub mod std_srvs {
    //! `std_srvs/srv/Trigger`, as its request and response parts (rosidl's
    //! `Trigger_Request` / `Trigger_Response`).
    use super::*;

    /// `std_srvs/srv/Trigger` request: no fields (one byte on the wire).
    #[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
    pub struct TriggerRequest {
        #[serde(default)]
        pub structure_needs_at_least_one_member: u8,
    }
    ros_message!(
        TriggerRequest,
        TRIGGER_REQUEST,
        "std_srvs/srv/Trigger_Request",
        "",
        []
    );

    /// `std_srvs/srv/Trigger` response.
    #[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
    pub struct TriggerResponse {
        /// Whether the service did what it was asked.
        pub success: bool,
        /// Informational: what was done, or why not.
        pub message: String,
    }
    /// `std_srvs/srv/Trigger`.
    #[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
    pub struct Trigger;

    impl crate::msg::RosService for Trigger {
        const TYPE_NAME: &'static str = "std_srvs/srv/Trigger";
        type Request = TriggerRequest;
        type Response = TriggerResponse;
    }

    ros_message!(
        TriggerResponse,
        TRIGGER_RESPONSE,
        "std_srvs/srv/Trigger_Response",
        "bool success\nstring message\n",
        []
    );
}

pub mod geometry_msgs {
    use super::std_msgs::{Header, HEADER};
    use super::*;

    /// `geometry_msgs/msg/Point`.
    #[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
    pub struct Point {
        pub x: f64,
        pub y: f64,
        pub z: f64,
    }
    ros_message!(
        Point,
        POINT,
        "geometry_msgs/msg/Point",
        "float64 x\nfloat64 y\nfloat64 z\n",
        []
    );

    /// `geometry_msgs/msg/Quaternion` (x, y, z, w).
    #[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
    pub struct Quaternion {
        pub x: f64,
        pub y: f64,
        pub z: f64,
        pub w: f64,
    }
    impl Default for Quaternion {
        fn default() -> Self {
            Self {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 1.0,
            }
        }
    }
    impl Quaternion {
        /// The quaternion [x, y, z, w].
        pub fn from_xyzw([x, y, z, w]: [f64; 4]) -> Self {
            Self { x, y, z, w }
        }
    }
    ros_message!(
        Quaternion,
        QUATERNION,
        "geometry_msgs/msg/Quaternion",
        "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
        []
    );

    /// `geometry_msgs/msg/Vector3`.
    #[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
    pub struct Vector3 {
        pub x: f64,
        pub y: f64,
        pub z: f64,
    }
    ros_message!(
        Vector3,
        VECTOR3,
        "geometry_msgs/msg/Vector3",
        "float64 x\nfloat64 y\nfloat64 z\n",
        []
    );

    /// `geometry_msgs/msg/Pose`.
    #[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
    pub struct Pose {
        pub position: Point,
        pub orientation: Quaternion,
    }
    impl Pose {
        /// The pose of a position [x, y, z] and a quaternion [x, y, z, w].
        pub fn from_arrays([x, y, z]: [f64; 3], xyzw: [f64; 4]) -> Self {
            Self {
                position: Point { x, y, z },
                orientation: Quaternion::from_xyzw(xyzw),
            }
        }
    }
    ros_message!(
        Pose,
        POSE,
        "geometry_msgs/msg/Pose",
        "Point position\nQuaternion orientation\n",
        [POINT, QUATERNION]
    );

    /// `geometry_msgs/msg/PoseStamped`.
    #[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
    pub struct PoseStamped {
        pub header: Header,
        pub pose: Pose,
    }
    ros_message!(
        PoseStamped,
        POSE_STAMPED,
        "geometry_msgs/msg/PoseStamped",
        "std_msgs/Header header\nPose pose\n",
        [HEADER, POSE]
    );

    /// `geometry_msgs/msg/PoseWithCovariance`: covariance row-major over (x, y, z, rot x, rot y, rot z).
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct PoseWithCovariance {
        pub pose: Pose,
        #[serde(with = "crate::msg::fixed_array")]
        pub covariance: [f64; 36],
    }
    impl Default for PoseWithCovariance {
        fn default() -> Self {
            Self {
                pose: Pose::default(),
                covariance: [0.0; 36],
            }
        }
    }
    ros_message!(
        PoseWithCovariance,
        POSE_WITH_COVARIANCE,
        "geometry_msgs/msg/PoseWithCovariance",
        "Pose pose\nfloat64[36] covariance\n",
        [POSE]
    );

    /// `geometry_msgs/msg/PoseWithCovarianceStamped`.
    #[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
    pub struct PoseWithCovarianceStamped {
        pub header: Header,
        pub pose: PoseWithCovariance,
    }
    ros_message!(
        PoseWithCovarianceStamped,
        POSE_WITH_COVARIANCE_STAMPED,
        "geometry_msgs/msg/PoseWithCovarianceStamped",
        "std_msgs/Header header\nPoseWithCovariance pose\n",
        [HEADER, POSE_WITH_COVARIANCE]
    );

    /// `geometry_msgs/msg/Transform`.
    #[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
    pub struct Transform {
        pub translation: Vector3,
        pub rotation: Quaternion,
    }
    ros_message!(
        Transform,
        TRANSFORM,
        "geometry_msgs/msg/Transform",
        "Vector3 translation\nQuaternion rotation\n",
        [VECTOR3, QUATERNION]
    );

    /// `geometry_msgs/msg/TransformStamped`.
    #[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
    pub struct TransformStamped {
        pub header: Header,
        pub child_frame_id: String,
        pub transform: Transform,
    }
    ros_message!(
        TransformStamped,
        TRANSFORM_STAMPED,
        "geometry_msgs/msg/TransformStamped",
        "std_msgs/Header header\nstring child_frame_id\nTransform transform\n",
        [HEADER, TRANSFORM]
    );

    /// `geometry_msgs/msg/Wrench`.
    #[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
    pub struct Wrench {
        pub force: Vector3,
        pub torque: Vector3,
    }
    ros_message!(
        Wrench,
        WRENCH,
        "geometry_msgs/msg/Wrench",
        "Vector3 force\nVector3 torque\n",
        [VECTOR3]
    );

    /// `geometry_msgs/msg/WrenchStamped`.
    #[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
    pub struct WrenchStamped {
        pub header: Header,
        pub wrench: Wrench,
    }
    ros_message!(
        WrenchStamped,
        WRENCH_STAMPED,
        "geometry_msgs/msg/WrenchStamped",
        "std_msgs/Header header\nWrench wrench\n",
        [HEADER, WRENCH]
    );
}

pub mod sensor_msgs {
    use super::geometry_msgs::{Quaternion, Vector3, QUATERNION, VECTOR3};
    use super::std_msgs::{Header, HEADER};
    use super::*;

    /// `sensor_msgs/msg/Imu` (REP 145: data in the sensor frame; orientation_covariance[0] = -1
    /// when the orientation is not estimated).
    #[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
    pub struct Imu {
        pub header: Header,
        pub orientation: Quaternion,
        pub orientation_covariance: [f64; 9],
        pub angular_velocity: Vector3,
        pub angular_velocity_covariance: [f64; 9],
        pub linear_acceleration: Vector3,
        pub linear_acceleration_covariance: [f64; 9],
    }
    ros_message!(
        Imu,
        IMU,
        "sensor_msgs/msg/Imu",
        "std_msgs/Header header\n\
         geometry_msgs/Quaternion orientation\n\
         float64[9] orientation_covariance\n\
         geometry_msgs/Vector3 angular_velocity\n\
         float64[9] angular_velocity_covariance\n\
         geometry_msgs/Vector3 linear_acceleration\n\
         float64[9] linear_acceleration_covariance\n",
        [HEADER, QUATERNION, VECTOR3]
    );
}

pub mod tf2_msgs {
    use super::geometry_msgs::{TransformStamped, TRANSFORM_STAMPED};
    use super::*;

    /// `tf2_msgs/msg/TFMessage`, what `/tf` carries.
    #[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
    pub struct TFMessage {
        pub transforms: Vec<TransformStamped>,
    }
    ros_message!(
        TFMessage,
        TF_MESSAGE,
        "tf2_msgs/msg/TFMessage",
        "geometry_msgs/TransformStamped[] transforms\n",
        [TRANSFORM_STAMPED]
    );
}

pub mod diagnostic_msgs {
    use super::std_msgs::{Header, HEADER};
    use super::*;

    /// `diagnostic_msgs/msg/KeyValue`.
    #[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
    pub struct KeyValue {
        pub key: String,
        pub value: String,
    }
    ros_message!(
        KeyValue,
        KEY_VALUE,
        "diagnostic_msgs/msg/KeyValue",
        "string key\nstring value\n",
        []
    );

    /// `diagnostic_msgs/msg/DiagnosticStatus`.
    #[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
    pub struct DiagnosticStatus {
        /// One of [`DiagnosticStatus::OK`], `WARN`, `ERROR`, `STALE`.
        pub level: u8,
        pub name: String,
        pub message: String,
        pub hardware_id: String,
        pub values: Vec<KeyValue>,
    }
    impl DiagnosticStatus {
        pub const OK: u8 = 0;
        pub const WARN: u8 = 1;
        pub const ERROR: u8 = 2;
        pub const STALE: u8 = 3;
    }
    ros_message!(
        DiagnosticStatus,
        DIAGNOSTIC_STATUS,
        "diagnostic_msgs/msg/DiagnosticStatus",
        "byte OK=0\nbyte WARN=1\nbyte ERROR=2\nbyte STALE=3\n\
         byte level\nstring name\nstring message\nstring hardware_id\nKeyValue[] values\n",
        [KEY_VALUE]
    );

    /// `diagnostic_msgs/msg/DiagnosticArray`, what `/diagnostics` carries.
    #[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
    pub struct DiagnosticArray {
        pub header: Header,
        pub status: Vec<DiagnosticStatus>,
    }
    ros_message!(
        DiagnosticArray,
        DIAGNOSTIC_ARRAY,
        "diagnostic_msgs/msg/DiagnosticArray",
        "std_msgs/Header header\nDiagnosticStatus[] status\n",
        [HEADER, DIAGNOSTIC_STATUS]
    );
}

pub mod rosgraph_msgs {
    use super::builtin_interfaces::{Time, TIME};
    use super::*;

    /// `rosgraph_msgs/msg/Clock`, what `/clock` carries during replay.
    #[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
    pub struct Clock {
        pub clock: Time,
    }
    ros_message!(
        Clock,
        CLOCK,
        "rosgraph_msgs/msg/Clock",
        "builtin_interfaces/Time clock\n",
        [TIME]
    );
}
