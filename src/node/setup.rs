//! The node's wiring from the params and `--ros-args`: its names, every topic and service
//! resolved and remapped, the QoS of each endpoint (`qos_overrides` applied), the parameters
//! it declares. Pure: nothing here touches DDS.

use ros2_client::ParameterValue;

use crate::dds::RequestMapping;
use crate::node::{NodeNames, RosArgs};
use crate::params::ServiceMappingName;
use crate::qos::Endpoint;
use crate::qos::QosProfile;

/// History depth of the (reliable) pressure subscription: 10 s of commands at 50 Hz. RustDDS
/// 0.15.1 trims a topic's reader cache to max(64, depth) samples by arrival time; most likely,
/// while the repair burst after an outage arrives, that trim takes a newer command it has
/// received (and acknowledged) but not yet handed over. With depth 10, 5 of 15 runs of a 3 s
/// partition with 10% loss lost 1-2 commands; with this depth none of 25 did
/// (`benches/faults.py`, `partition-3-loss-10`).
pub const PRESSURE_DEPTH: u32 = 500;

/// Everything about the node's wiring: names, topics (resolved and remapped), QoS, parameters.
#[derive(Debug, Clone)]
pub struct NodeSetup {
    /// Namespace and base name.
    pub names: NodeNames,
    /// The IMU topics, resolved and remapped, params order.
    pub imu_topics: Vec<String>,
    /// The pressure topic.
    pub pressure_topic: String,
    /// `~/pose`.
    pub pose_topic: String,
    /// `~/ensemble`.
    pub ensemble_topic: String,
    /// `~/virtual_force`.
    pub virtual_force_topic: String,
    /// `/tf`, when `publish_tf`.
    pub tf_topic: Option<String>,
    /// `/diagnostics`.
    pub diagnostics_topic: String,
    /// `~/reset` (service).
    pub reset_service: String,
    /// `~/set_pose` (service).
    pub set_pose_service: String,
    /// `~/set_pose` (topic).
    pub set_pose_topic: String,
    /// How the services map onto DDS.
    pub service_mapping: RequestMapping,
    /// QoS of each IMU subscription (default sensor data, depth 5), `imu_topics` order.
    pub imu_qos: Vec<QosProfile>,
    /// QoS of the pressure subscription (default reliable, depth [`PRESSURE_DEPTH`]).
    pub pressure_qos: QosProfile,
    /// QoS of the `~/pose` publisher (default reliable, depth 10).
    pub pose_qos: QosProfile,
    /// QoS of the `~/ensemble` publisher (same default).
    pub ensemble_qos: QosProfile,
    /// QoS of the `~/virtual_force` publisher (same default).
    pub virtual_force_qos: QosProfile,
    /// QoS of the `/tf` publisher (default reliable, depth 100).
    pub tf_qos: QosProfile,
    /// `qos_overrides` topics that are none of the node's (for a warning).
    pub unknown_qos_topics: Vec<String>,
    /// The MoCap pose topic scored against (`mocap_topic`), when set.
    pub mocap_topic: Option<String>,
    /// Its QoS (default sensor data, depth 5).
    pub mocap_qos: QosProfile,
    /// Parameters to declare (served by the parameter services, read-only).
    pub parameters: Vec<(String, ParameterValue)>,
    /// The models' name, for the logs and the diagnostics.
    pub model: String,
    /// Record inputs (at their arrival times) and outputs to this bag.
    pub record: Option<std::path::PathBuf>,
}

impl NodeSetup {
    /// The wiring for `params` under `args` (`default_name` unless `-r __node:=`).
    pub fn new(
        params: &crate::params::DenkfParams,
        args: &RosArgs,
        default_name: &str,
        model: &str,
    ) -> Self {
        let names = args.names(default_name);
        let topic = |t: &str| args.remap(&names, t);
        let imu_topics: Vec<String> = params.inputs.imu_topics.iter().map(|t| topic(t)).collect();
        let pressure_topic = topic(&params.inputs.pressure_topic);
        let pose_topic = topic("~/pose");
        let ensemble_topic = topic("~/ensemble");
        let virtual_force_topic = topic("~/virtual_force");
        let tf_topic = topic("/tf");
        let mocap_topic =
            (!params.inputs.mocap_topic.is_empty()).then(|| topic(&params.inputs.mocap_topic));
        let o = &params.qos_overrides;
        let sub = |names: &[&str], d| o.profile(names, Endpoint::Subscription, d);
        let publ = |name: &str, d| o.profile(&[name], Endpoint::Publisher, d);
        let imu_qos = imu_topics
            .iter()
            .zip(&params.inputs.imu_topics)
            .map(|(resolved, given)| sub(&[resolved, given], QosProfile::sensor_data(5)))
            .collect();
        let pressure_qos = sub(
            &[&pressure_topic, &params.inputs.pressure_topic],
            QosProfile::reliable(PRESSURE_DEPTH),
        );
        let mut known: Vec<&str> = imu_topics.iter().map(String::as_str).collect();
        known.extend(params.inputs.imu_topics.iter().map(String::as_str));
        known.extend([
            pressure_topic.as_str(),
            params.inputs.pressure_topic.as_str(),
            pose_topic.as_str(),
            ensemble_topic.as_str(),
            virtual_force_topic.as_str(),
            tf_topic.as_str(),
            params.inputs.mocap_topic.as_str(),
        ]);
        known.extend(mocap_topic.as_deref());
        let unknown_qos_topics = o
            .unknown_topics(&known)
            .into_iter()
            .map(str::to_string)
            .collect();
        Self {
            imu_qos,
            pressure_qos,
            pose_qos: publ(&pose_topic, QosProfile::reliable(10)),
            ensemble_qos: publ(&ensemble_topic, QosProfile::reliable(10)),
            virtual_force_qos: publ(&virtual_force_topic, QosProfile::reliable(10)),
            tf_qos: publ(&tf_topic, QosProfile::reliable(100)),
            unknown_qos_topics,
            mocap_qos: sub(
                &[
                    mocap_topic.as_deref().unwrap_or(""),
                    &params.inputs.mocap_topic,
                ],
                QosProfile::sensor_data(5),
            ),
            mocap_topic,
            imu_topics,
            pressure_topic,
            pose_topic,
            ensemble_topic,
            virtual_force_topic,
            tf_topic: params.ros.publish_tf.then_some(tf_topic),
            diagnostics_topic: topic("/diagnostics"),
            reset_service: topic("~/reset"),
            set_pose_service: topic("~/set_pose"),
            set_pose_topic: topic("~/set_pose"),
            service_mapping: match params.ros.service_mapping {
                ServiceMappingName::Auto => RequestMapping::PerRequest,
                ServiceMappingName::Cyclone => RequestMapping::Cyclone,
                ServiceMappingName::Enhanced => RequestMapping::Enhanced,
            },
            parameters: Vec::new(),
            model: model.to_string(),
            record: None,
            names,
        }
    }

    /// The input topics as resolved: the IMUs (params order), then the pressure command.
    pub fn input_topics(&self) -> Vec<String> {
        let mut topics = self.imu_topics.clone();
        topics.push(self.pressure_topic.clone());
        topics
    }

    /// The same, recording to `path` (a `.mcap` file or a rosbag2 directory).
    pub fn with_record(mut self, path: Option<std::path::PathBuf>) -> Self {
        self.record = path;
        self
    }

    /// The same, declaring these parameters (dotted names, YAML values).
    pub fn with_parameters(mut self, parameters: &[(String, serde_yaml::Value)]) -> Self {
        self.parameters = parameters
            .iter()
            .map(|(k, v)| (k.clone(), parameter_value(v)))
            .collect();
        self
    }
}

/// A YAML value as a ROS 2 parameter value (arrays typed by their elements; an empty one is a
/// double array; mappings and mixed arrays as their YAML text).
pub fn parameter_value(v: &serde_yaml::Value) -> ParameterValue {
    use serde_yaml::Value as Y;
    match v {
        Y::Null => ParameterValue::NotSet,
        Y::Bool(b) => ParameterValue::Boolean(*b),
        Y::Number(n) => match n.as_i64() {
            Some(i) => ParameterValue::Integer(i),
            None => ParameterValue::Double(n.as_f64().unwrap_or(f64::NAN)),
        },
        Y::String(s) => ParameterValue::String(s.clone()),
        Y::Sequence(items) => {
            if items.is_empty() {
                ParameterValue::DoubleArray(Vec::new())
            } else if items.iter().all(|i| i.is_bool()) {
                ParameterValue::BooleanArray(items.iter().filter_map(Y::as_bool).collect())
            } else if items.iter().all(|i| i.is_i64()) {
                ParameterValue::IntegerArray(items.iter().filter_map(Y::as_i64).collect())
            } else if items.iter().all(|i| i.is_number()) {
                ParameterValue::DoubleArray(items.iter().filter_map(Y::as_f64).collect())
            } else if items.iter().all(|i| i.is_string()) {
                ParameterValue::StringArray(
                    items
                        .iter()
                        .filter_map(|i| i.as_str().map(str::to_string))
                        .collect(),
                )
            } else {
                ParameterValue::String(serde_yaml::to_string(v).unwrap_or_default())
            }
        }
        other => ParameterValue::String(serde_yaml::to_string(other).unwrap_or_default()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::node::DEFAULT_NODE_NAME;

    #[test]
    fn yaml_values_become_typed_parameters() {
        let y = |t: &str| parameter_value(&serde_yaml::from_str(t).unwrap());
        assert_eq!(y("3"), ParameterValue::Integer(3));
        assert_eq!(y("3.5"), ParameterValue::Double(3.5));
        assert_eq!(y("true"), ParameterValue::Boolean(true));
        assert_eq!(y("base"), ParameterValue::String("base".into()));
        assert_eq!(y("[1, 5]"), ParameterValue::IntegerArray(vec![1, 5]));
        assert_eq!(y("[1, 0.5]"), ParameterValue::DoubleArray(vec![1.0, 0.5]));
        assert_eq!(y("[]"), ParameterValue::DoubleArray(vec![]));
        assert_eq!(
            y("[/a, /b]"),
            ParameterValue::StringArray(vec!["/a".into(), "/b".into()])
        );
    }

    #[test]
    fn private_names_and_remaps_reach_the_setup() {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/launch_configs/sim_demo.yaml"
        ))
        .unwrap();
        let params = crate::params::DenkfParams::from_params_file(&text, "denkf").unwrap();
        let setup = NodeSetup::new(&params, &RosArgs::default(), DEFAULT_NODE_NAME, "m");
        assert_eq!(setup.pose_topic, "/denkf/pose");
        assert_eq!(setup.ensemble_topic, "/denkf/ensemble");
        assert_eq!(setup.virtual_force_topic, "/denkf/virtual_force");
        assert_eq!(setup.tf_topic.as_deref(), Some("/tf"));
        assert_eq!(setup.diagnostics_topic, "/diagnostics");
        assert_eq!(setup.reset_service, "/denkf/reset");
        assert_eq!(setup.set_pose_service, "/denkf/set_pose");
        assert_eq!(setup.service_mapping, RequestMapping::PerRequest);
        let args = RosArgs::parse([
            "--ros-args",
            "-r",
            "__ns:=/arm1",
            "-r",
            "/arm/imu/mount_01:=imu1",
            "-r",
            "~/pose:=/pose",
        ])
        .unwrap();
        let setup = NodeSetup::new(&params, &args, DEFAULT_NODE_NAME, "m");
        assert_eq!(setup.imu_topics[0], "/arm1/imu1");
        assert_eq!(setup.imu_topics[1], "/arm/imu/mount_05");
        assert_eq!(setup.pose_topic, "/pose");
        assert_eq!(setup.ensemble_topic, "/arm1/denkf/ensemble");
        assert_eq!(setup.imu_qos, vec![QosProfile::sensor_data(5); 5]);
        assert_eq!(setup.pressure_qos, QosProfile::reliable(PRESSURE_DEPTH));
    }
}
