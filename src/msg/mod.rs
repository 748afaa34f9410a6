//! Rust mirrors of the ROS 2 messages the estimator reads and writes, and their CDR encoding.
//!
//! Every type implements [`RosMessage`]: its ROS 2 type name, its `.msg` definition text and the
//! definitions it depends on, so that bags can carry rosbag2-conformant `ros2msg` schemas and DDS
//! topics can be typed. Field order matches the `.msg` files, which is what CDR needs.
//! The project's own messages are generated from `msgs/tensegrity_denkf_msgs/msg/*.msg` at build
//! time (the `.msg` text is embedded verbatim), so the files stay the one source of truth.
//!
//! ```
//! use tensegrity_denkf::msg::{cdr, std_msgs::Header, RosMessage};
//! let header = Header { stamp: tensegrity_denkf::msg::Time { sec: 3, nanosec: 5 }, frame_id: "base".into() };
//! let bytes = cdr::encode(&header).unwrap();
//! assert_eq!(cdr::decode::<Header>(&bytes).unwrap(), header);
//! assert!(Header::schema_text().contains("MSG: builtin_interfaces/Time"));
//! ```

pub mod cdr;
pub mod denkf;
mod fixed_array;
pub mod std_types;

pub use denkf::{
    EnsembleState, PressureCommand, SetPose, SetPoseRequest, SetPoseResponse, VirtualForce,
};
pub use std_types::{
    builtin_interfaces, builtin_interfaces::Time, diagnostic_msgs, geometry_msgs, rosgraph_msgs,
    sensor_msgs, std_msgs, std_srvs, tf2_msgs,
};

use serde::{de::DeserializeOwned, Serialize};

/// The static description of one ROS 2 message type.
#[derive(Debug)]
pub struct MessageDef {
    /// Full ROS 2 type name, e.g. `sensor_msgs/msg/Imu`.
    pub type_name: &'static str,
    /// The `.msg` definition text.
    pub definition: &'static str,
    /// The message types its fields use directly.
    pub dependencies: &'static [&'static MessageDef],
}

impl MessageDef {
    /// The package part of the type name (`sensor_msgs`).
    pub fn package(&self) -> &'static str {
        self.type_name.split('/').next().unwrap_or(self.type_name)
    }

    /// The name without the package (`Imu`).
    pub fn short_name(&self) -> &'static str {
        self.type_name.rsplit('/').next().unwrap_or(self.type_name)
    }

    /// `package/Name`, the form rosbag2 uses after `MSG:` in concatenated schemas.
    pub fn dependency_name(&self) -> String {
        format!("{}/{}", self.package(), self.short_name())
    }

    /// The interface kind: `msg`, or `srv` for the request and response parts of a service.
    pub fn kind(&self) -> &'static str {
        self.type_name.split('/').nth(1).unwrap_or("msg")
    }

    /// The DDS type name ROS 2 registers (`sensor_msgs::msg::dds_::Imu_`,
    /// `std_srvs::srv::dds_::Trigger_Request_`).
    pub fn dds_type_name(&self) -> String {
        format!(
            "{}::{}::dds_::{}_",
            self.package(),
            self.kind(),
            self.short_name()
        )
    }

    /// The schema text rosbag2 writes for this type: its own definition, then every dependency
    /// (depth first, each once) after a line of 80 `=` and a `MSG: package/Name` line.
    pub fn schema_text(&'static self) -> String {
        let mut seen: Vec<&'static str> = Vec::new();
        let mut order: Vec<&'static MessageDef> = Vec::new();
        collect_dependencies(self, &mut seen, &mut order);
        let mut text = String::from(self.definition.trim_end());
        text.push('\n');
        for dep in order {
            text.push_str(&"=".repeat(80));
            text.push_str("\nMSG: ");
            text.push_str(&dep.dependency_name());
            text.push('\n');
            text.push_str(dep.definition.trim_end());
            text.push('\n');
        }
        text
    }
}

fn collect_dependencies(
    def: &'static MessageDef,
    seen: &mut Vec<&'static str>,
    order: &mut Vec<&'static MessageDef>,
) {
    for dep in def.dependencies {
        if !seen.contains(&dep.type_name) {
            seen.push(dep.type_name);
            order.push(dep);
            collect_dependencies(dep, seen, order);
        }
    }
}

/// A Rust mirror of a ROS 2 message: serde-serialisable in `.msg` field order, with its schema.
pub trait RosMessage: Serialize + DeserializeOwned + Clone + PartialEq + std::fmt::Debug {
    /// The type's static description.
    const DEF: &'static MessageDef;

    /// Full ROS 2 type name, e.g. `sensor_msgs/msg/Imu`.
    fn type_name() -> &'static str {
        Self::DEF.type_name
    }

    /// The rosbag2 `ros2msg` schema text (own definition plus dependencies).
    fn schema_text() -> String {
        Self::DEF.schema_text()
    }
}

/// A ROS 2 service: its type name and the mirrors of its request and response.
pub trait RosService {
    /// Full ROS 2 type name, e.g. `std_srvs/srv/Trigger`.
    const TYPE_NAME: &'static str;
    /// The request (`<Srv>_Request`), in `.srv` field order.
    type Request: Serialize + DeserializeOwned + std::fmt::Debug;
    /// The response (`<Srv>_Response`), in `.srv` field order.
    type Response: Serialize + DeserializeOwned + std::fmt::Debug;

    /// The package and the service's own name (`("std_srvs", "Trigger")`).
    fn package_and_name() -> (&'static str, &'static str) {
        let t = Self::TYPE_NAME;
        (
            t.split('/').next().unwrap_or(t),
            t.rsplit('/').next().unwrap_or(t),
        )
    }
}

/// Implements [`RosMessage`] for a struct, naming its definition and dependencies.
macro_rules! ros_message {
    ($ty:ty, $def:ident, $name:literal, $text:expr, [$($dep:path),* $(,)?]) => {
        #[doc = concat!("Static description of `", $name, "`.")]
        pub static $def: $crate::msg::MessageDef = $crate::msg::MessageDef {
            type_name: $name,
            definition: $text,
            dependencies: &[$(&$dep),*],
        };
        impl $crate::msg::RosMessage for $ty {
            const DEF: &'static $crate::msg::MessageDef = &$def;
        }
    };
}
pub(crate) use ros_message;

/// Calls `$m!(Type)` for every message type of the crate, the request and response parts of
/// its services included; used by the layout tests and tools.
#[macro_export]
macro_rules! for_each_message_type {
    ($m:ident) => {
        $m!($crate::msg::builtin_interfaces::Time);
        $m!($crate::msg::std_msgs::Header);
        $m!($crate::msg::std_msgs::Empty);
        $m!($crate::msg::geometry_msgs::Point);
        $m!($crate::msg::geometry_msgs::Quaternion);
        $m!($crate::msg::geometry_msgs::Vector3);
        $m!($crate::msg::geometry_msgs::Pose);
        $m!($crate::msg::geometry_msgs::PoseStamped);
        $m!($crate::msg::geometry_msgs::PoseWithCovariance);
        $m!($crate::msg::geometry_msgs::PoseWithCovarianceStamped);
        $m!($crate::msg::geometry_msgs::Transform);
        $m!($crate::msg::geometry_msgs::TransformStamped);
        $m!($crate::msg::geometry_msgs::Wrench);
        $m!($crate::msg::geometry_msgs::WrenchStamped);
        $m!($crate::msg::sensor_msgs::Imu);
        $m!($crate::msg::tf2_msgs::TFMessage);
        $m!($crate::msg::diagnostic_msgs::KeyValue);
        $m!($crate::msg::diagnostic_msgs::DiagnosticStatus);
        $m!($crate::msg::diagnostic_msgs::DiagnosticArray);
        $m!($crate::msg::rosgraph_msgs::Clock);
        $m!($crate::msg::PressureCommand);
        $m!($crate::msg::EnsembleState);
        $m!($crate::msg::VirtualForce);
        $m!($crate::msg::std_srvs::TriggerRequest);
        $m!($crate::msg::std_srvs::TriggerResponse);
        $m!($crate::msg::SetPoseRequest);
        $m!($crate::msg::SetPoseResponse);
    };
}
