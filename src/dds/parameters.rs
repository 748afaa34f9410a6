//! A node's parameters for every client: the six `rcl_interfaces` services that `ros2 param`
//! and rclpy/rclcpp parameter clients call (`~/list_parameters`, `~/get_parameters`,
//! `~/get_parameter_types`, `~/describe_parameters`, `~/set_parameters`,
//! `~/set_parameters_atomically`), on [`RosServer`]s, so that rmw_fastrtps and rmw_cyclonedds
//! clients alike get answers (ros2-client's own parameter servers speak rmw_fastrtps' mapping
//! only).
//!
//! The parameters are read-only: the node reads them at start-up. They are listed, read and
//! described (`read_only: true`); every set is refused with the reason, nothing changes.
//! [`ReadOnlyParameters`] answers the requests (no I/O); [`serve`] puts it on the graph.

use std::collections::BTreeMap;
use std::sync::Arc;

use ros2_client::parameters::raw;
use ros2_client::rcl_interfaces::{
    DescribeParametersRequest, DescribeParametersResponse, GetParameterTypesRequest,
    GetParameterTypesResponse, GetParametersRequest, GetParametersResponse, ListParametersRequest,
    ListParametersResponse, ListParametersResult, SetParametersAtomicallyResponse,
    SetParametersRequest, SetParametersResponse,
};
use ros2_client::ParameterValue;
use serde::de::DeserializeOwned;
use serde::Serialize;
use tokio::task::JoinHandle;

use super::service::{service_qos, RequestMapping, RosServer};
use super::{DdsError, RosNode};
use crate::msg::RosService;

/// The parameter every ROS 2 node has; listed `false` unless declared (this node keeps the
/// system clock).
pub const USE_SIM_TIME: &str = "use_sim_time";

macro_rules! rcl_service {
    ($ty:ident, $name:literal, $request:ty, $response:ty) => {
        #[doc = concat!("`", $name, "`.")]
        #[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
        pub struct $ty;
        impl RosService for $ty {
            const TYPE_NAME: &'static str = $name;
            type Request = $request;
            type Response = $response;
        }
    };
}

rcl_service!(
    ListParameters,
    "rcl_interfaces/srv/ListParameters",
    ListParametersRequest,
    ListParametersResponse
);
rcl_service!(
    GetParameters,
    "rcl_interfaces/srv/GetParameters",
    GetParametersRequest,
    GetParametersResponse
);
rcl_service!(
    GetParameterTypes,
    "rcl_interfaces/srv/GetParameterTypes",
    GetParameterTypesRequest,
    GetParameterTypesResponse
);
rcl_service!(
    DescribeParameters,
    "rcl_interfaces/srv/DescribeParameters",
    DescribeParametersRequest,
    DescribeParametersResponse
);
rcl_service!(
    SetParameters,
    "rcl_interfaces/srv/SetParameters",
    SetParametersRequest,
    SetParametersResponse
);
// Its request is SetParameters' (`Parameter[] parameters`).
rcl_service!(
    SetParametersAtomically,
    "rcl_interfaces/srv/SetParametersAtomically",
    SetParametersRequest,
    SetParametersAtomicallyResponse
);

/// A node's parameters as read at start-up, answering the parameter services' requests.
#[derive(Debug, Clone)]
pub struct ReadOnlyParameters {
    values: BTreeMap<String, ParameterValue>,
}

impl ReadOnlyParameters {
    /// The declared parameters (a name declared twice: the last value), plus `use_sim_time`
    /// (`false`) unless declared.
    pub fn new(declared: impl IntoIterator<Item = (String, ParameterValue)>) -> Self {
        let mut values: BTreeMap<_, _> = declared.into_iter().collect();
        values
            .entry(USE_SIM_TIME.to_string())
            .or_insert(ParameterValue::Boolean(false));
        Self { values }
    }

    /// `ListParameters`, as rclcpp answers it: with no prefixes, the names with fewer than
    /// `depth` separators (`.`; depth 0: all); else the names equal to a prefix or under
    /// `prefix.` within `depth` further levels. `prefixes`: the listed names' namespaces (up to
    /// their last `.`), each once.
    pub fn list(&self, prefixes: &[String], depth: u64) -> ListParametersResult {
        let within = |s: &str| depth == 0 || (s.matches('.').count() as u64) < depth;
        let mut result = ListParametersResult {
            names: Vec::new(),
            prefixes: Vec::new(),
        };
        for name in self.values.keys() {
            let listed = if prefixes.is_empty() {
                within(name)
            } else {
                prefixes.iter().any(|prefix| {
                    name == prefix
                        || name
                            .strip_prefix(prefix.as_str())
                            .is_some_and(|rest| rest.starts_with('.') && within(rest))
                })
            };
            if !listed {
                continue;
            }
            result.names.push(name.clone());
            if let Some((namespace, _)) = name.rsplit_once('.') {
                if !result.prefixes.iter().any(|p| p == namespace) {
                    result.prefixes.push(namespace.to_string());
                }
            }
        }
        result
    }

    /// `GetParameters`: each name's value, not set (type 0) for a name the node does not have.
    pub fn get(&self, names: &[String]) -> Vec<raw::ParameterValue> {
        names.iter().map(|n| self.value(n).into()).collect()
    }

    /// `GetParameterTypes`: each name's `ParameterType` code (0 for an unknown name).
    pub fn types(&self, names: &[String]) -> Vec<u8> {
        names
            .iter()
            .map(|n| raw::ParameterValue::from(self.value(n)).ptype)
            .collect()
    }

    /// `DescribeParameters`: each name's type, read-only, with how to change it.
    pub fn describe(&self, names: &[String]) -> Vec<raw::ParameterDescriptor> {
        names
            .iter()
            .map(|name| {
                let known = self.values.contains_key(name);
                raw::ParameterDescriptor {
                    name: name.clone(),
                    r#type: raw::ParameterValue::from(self.value(name)).ptype,
                    description: if known {
                        format!("read at start-up; restart with -p {name}:=VALUE to change it")
                    } else {
                        "not a parameter of this node".to_string()
                    },
                    additional_constraints: String::new(),
                    read_only: known,
                    dynamic_typing: false,
                    floating_point_range: Vec::new(),
                    integer_range: Vec::new(),
                }
            })
            .collect()
    }

    /// `SetParameters`: every parameter refused, each with its reason.
    pub fn set(&self, parameters: &[raw::Parameter]) -> Vec<raw::SetParametersResult> {
        parameters
            .iter()
            .map(|p| raw::SetParametersResult {
                successful: false,
                reason: self.refusal(&p.name),
            })
            .collect()
    }

    /// `SetParametersAtomically`: refused as a whole, with the first parameter's reason.
    pub fn set_atomically(&self, parameters: &[raw::Parameter]) -> raw::SetParametersResult {
        raw::SetParametersResult {
            successful: false,
            reason: parameters.first().map_or_else(
                || "no parameters given".to_string(),
                |p| self.refusal(&p.name),
            ),
        }
    }

    fn value(&self, name: &str) -> ParameterValue {
        self.values
            .get(name)
            .cloned()
            .unwrap_or(ParameterValue::NotSet)
    }

    fn refusal(&self, name: &str) -> String {
        if self.values.contains_key(name) {
            format!(
                "{name}: the estimator reads its parameters at start-up only (restart with -p {name}:=...)"
            )
        } else {
            format!("{name}: not a parameter of this node")
        }
    }
}

/// Serves `parameters` on the six services under `node_name` (fully qualified, e.g.
/// `/denkf`), each request read in `mapping`; one task per service, answering until the node
/// stops (abort the handles to stop sooner).
pub fn serve(
    node: &mut RosNode,
    node_name: &str,
    parameters: ReadOnlyParameters,
    mapping: RequestMapping,
) -> Result<Vec<JoinHandle<()>>, DdsError> {
    let p = Arc::new(parameters);
    let name = |service: &str| format!("{}/{service}", node_name.trim_end_matches('/'));
    let qos = service_qos();
    let mut tasks = Vec::with_capacity(6);
    let server = node.server::<ListParameters>(&name("list_parameters"), mapping, &qos)?;
    tasks.push(answer(server, Arc::clone(&p), |p, r| {
        ListParametersResponse {
            result: p.list(&r.prefixes, r.depth),
        }
    }));
    let server = node.server::<GetParameters>(&name("get_parameters"), mapping, &qos)?;
    tasks.push(answer(server, Arc::clone(&p), |p, r| {
        GetParametersResponse {
            values: p.get(&r.names),
        }
    }));
    let server = node.server::<GetParameterTypes>(&name("get_parameter_types"), mapping, &qos)?;
    tasks.push(answer(server, Arc::clone(&p), |p, r| {
        GetParameterTypesResponse {
            values: p.types(&r.names),
        }
    }));
    let server = node.server::<DescribeParameters>(&name("describe_parameters"), mapping, &qos)?;
    tasks.push(answer(server, Arc::clone(&p), |p, r| {
        DescribeParametersResponse {
            values: p.describe(&r.names),
        }
    }));
    let server = node.server::<SetParameters>(&name("set_parameters"), mapping, &qos)?;
    tasks.push(answer(server, Arc::clone(&p), |p, r| {
        SetParametersResponse {
            results: p.set(&r.parameter),
        }
    }));
    let server =
        node.server::<SetParametersAtomically>(&name("set_parameters_atomically"), mapping, &qos)?;
    tasks.push(answer(server, p, |p, r| SetParametersAtomicallyResponse {
        result: p.set_atomically(&r.parameter),
    }));
    Ok(tasks)
}

/// One task answering each request of `server` with `respond`.
fn answer<S>(
    server: RosServer<S>,
    parameters: Arc<ReadOnlyParameters>,
    respond: impl Fn(&ReadOnlyParameters, S::Request) -> S::Response + Send + 'static,
) -> JoinHandle<()>
where
    S: RosService + Send + Sync + 'static,
    S::Request: DeserializeOwned + Send + 'static,
    S::Response: Serialize + Send + Sync + 'static,
{
    tokio::spawn(async move {
        server
            .answer_each(move |request| std::future::ready(Some(respond(&parameters, request))))
            .await;
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table() -> ReadOnlyParameters {
        ReadOnlyParameters::new([
            ("rate_hz".to_string(), ParameterValue::Double(30.0)),
            ("sync.queue_size".to_string(), ParameterValue::Integer(7)),
            ("sync.slop".to_string(), ParameterValue::Double(0.01)),
            (
                "virtual_force.contact.window".to_string(),
                ParameterValue::Double(0.1),
            ),
            (
                "imu_topics".to_string(),
                ParameterValue::StringArray(vec!["/a".into(), "/b".into()]),
            ),
        ])
    }

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn lists_by_depth_and_prefix_as_rclcpp_does() {
        let p = table();
        let all = p.list(&[], 0);
        assert_eq!(
            all.names,
            names(&[
                "imu_topics",
                "rate_hz",
                "sync.queue_size",
                "sync.slop",
                "use_sim_time",
                "virtual_force.contact.window"
            ])
        );
        assert_eq!(all.prefixes, names(&["sync", "virtual_force.contact"]));
        // depth 1: no separator; depth 2: at most one.
        assert_eq!(
            p.list(&[], 1).names,
            names(&["imu_topics", "rate_hz", "use_sim_time"])
        );
        assert_eq!(p.list(&[], 2).names.len(), 5);
        // Under a prefix: the remainder's separators, its leading one counted.
        assert_eq!(
            p.list(&names(&["sync"]), 0).names,
            names(&["sync.queue_size", "sync.slop"])
        );
        assert!(p.list(&names(&["sync"]), 1).names.is_empty());
        assert_eq!(p.list(&names(&["sync"]), 2).names.len(), 2);
        assert_eq!(
            p.list(&names(&["virtual_force"]), 2).names,
            Vec::<String>::new()
        );
        assert_eq!(p.list(&names(&["virtual_force"]), 3).names.len(), 1);
        // A prefix is a whole segment: "sync.q" names no parameter.
        assert!(p.list(&names(&["sync.q"]), 0).names.is_empty());
        assert_eq!(p.list(&names(&["rate_hz"]), 0).names, names(&["rate_hz"]));
    }

    #[test]
    fn gets_values_and_types_and_unknown_names_are_not_set() {
        let p = table();
        let got = p.get(&names(&["rate_hz", "imu_topics", "nope"]));
        assert_eq!((got[0].ptype, got[0].double_value), (3, 30.0));
        assert_eq!(
            (got[1].ptype, got[1].string_array.clone()),
            (9, names(&["/a", "/b"]))
        );
        assert_eq!(got[2].ptype, 0);
        assert_eq!(
            p.types(&names(&["sync.queue_size", "use_sim_time", "nope"])),
            vec![2, 1, 0]
        );
    }

    #[test]
    fn describes_read_only_parameters_and_says_how_to_change_them() {
        let d = table().describe(&names(&["sync.slop", "nope"]));
        assert_eq!(d[0].name, "sync.slop");
        assert_eq!(d[0].r#type, 3);
        assert!(d[0].read_only);
        assert!(
            d[0].description.contains("-p sync.slop:="),
            "{}",
            d[0].description
        );
        assert_eq!((d[1].r#type, d[1].read_only), (0, false));
        assert_eq!(d[1].description, "not a parameter of this node");
    }

    #[test]
    fn every_set_is_refused_with_its_reason() {
        let p = table();
        let params = [
            raw::Parameter {
                name: "rate_hz".into(),
                value: ParameterValue::Double(10.0).into(),
            },
            raw::Parameter {
                name: "nope".into(),
                value: ParameterValue::Integer(1).into(),
            },
        ];
        let results = p.set(&params);
        assert!(results.iter().all(|r| !r.successful));
        assert!(
            results[0].reason.contains("start-up only"),
            "{}",
            results[0].reason
        );
        assert!(results[0].reason.contains("-p rate_hz:="));
        assert_eq!(results[1].reason, "nope: not a parameter of this node");
        let atomic = p.set_atomically(&params);
        assert!(!atomic.successful);
        assert_eq!(atomic.reason, results[0].reason);
        assert!(!p.set_atomically(&[]).successful);
        // Nothing changed.
        assert_eq!(p.get(&names(&["rate_hz"]))[0].double_value, 30.0);
    }
}
