//! The live ROS 2 shell around the estimator [`Pipeline`]: subscriptions, the rate timer,
//! publishers, `/diagnostics`, declared parameters. It drives the very pipeline `denkf replay`
//! drives, so a live run and the replay of its recording give the same estimates for the same
//! seed; only where messages and the clock come from differs.
//!
//! ```no_run
//! # async fn demo(pipeline: tensegrity_denkf::pipeline::Pipeline<tensegrity_denkf::onnx::OnnxModels>) -> Result<(), Box<dyn std::error::Error>> {
//! use tensegrity_denkf::node::{run_node, termination, NodeSetup, RosArgs};
//! let args = RosArgs::parse(["--ros-args", "-r", "__ns:=/arm1"])?;
//! let setup = NodeSetup::new(pipeline.params(), &args, "denkf", "test-paper-sized");
//! let summary = run_node(pipeline, setup, async { termination().await.unwrap_or("error") }).await?;
//! println!("{} ticks", summary.counters.ticks);
//! # Ok(()) }
//! ```
//!
//! # Topics and QoS
//! | topic | type | QoS |
//! |---|---|---|
//! | each of `imu_topics` (in) | `sensor_msgs/Imu` | sensor data: best effort, keep last 5, volatile |
//! | `pressure_topic` (in) | `tensegrity_denkf_msgs/PressureCommand` | reliable, keep last 10, volatile |
//! | `~/pose` | `geometry_msgs/PoseWithCovarianceStamped` | reliable, keep last 10 |
//! | `~/ensemble` | `tensegrity_denkf_msgs/EnsembleState` | reliable, keep last 10 |
//! | `~/virtual_force` | `tensegrity_denkf_msgs/VirtualForce` | reliable, keep last 10 |
//! | `/tf` (when `publish_tf`) | `tf2_msgs/TFMessage` | reliable, keep last 100 (tf2's broadcaster) |
//! | `/diagnostics` (1 Hz) | `diagnostic_msgs/DiagnosticArray` | reliable, keep last 10 |
//! | `~/set_pose` (in) | `geometry_msgs/PoseWithCovarianceStamped` | reliable, keep last 10 |
//!
//! # Services
//! | service | type | what |
//! |---|---|---|
//! | `~/reset` | `std_srvs/srv/Trigger` | drops the ensemble; the next synchronised set re-initialises it |
//! | `~/set_pose` | `tensegrity_denkf_msgs/srv/SetPose` | the next step draws the ensemble around the pose |
//!
//! `~/set_pose` is also a topic (as robot_localization offers both): a pose published there is
//! taken like a service call, without a reply. The rules (spread from the covariance's
//! diagonal, frame, which sets are dropped) are [`Pipeline::set_pose`]'s and
//! [`Pipeline::reset`]'s; the calls reach the pipeline through the same queue as the inputs,
//! in arrival order, between ticks. `~/reset` is a `std_srvs/Trigger` rather than an `Empty`:
//! a reset cannot fail, but the reply's message says what it did, and a client learns the node
//! took the call. Both services answer after the call has been handed to the pipeline. Each
//! request is answered in its client's request/reply mapping (rmw_fastrtps' related sample
//! identity or rmw_cyclonedds' 16-byte header, told apart per request: [`crate::dds::RosServer`]);
//! the params' `service_mapping` (`auto`, the default; `cyclone`; `enhanced`) can force one.
//! Checked against rclpy on rmw_fastrtps_cpp and a Cyclone DDS client in `tests/node_live.rs`. QoS: reliable, volatile, keep last 10, as
//! rclcpp's services.
//!
//! `~/x` is the ROS 2 private name `<namespace>/<node name>/x` (`/denkf/pose` by default). Every
//! name goes through `--ros-args -r from:=to` remapping ([`RosArgs::remap`]). A best-effort
//! subscription matches both best-effort and reliable IMU writers.
//!
//! # Clock and stamps
//! The node's clock is ROS time without `/clock`: the system clock read once at start-up,
//! advanced by the monotonic clock (so an NTP step does not make the filter catch up or stall).
//! - Each input's **arrival** time is read on that clock when it is taken from DDS (raised, if
//!   need be, so that arrivals never decrease and never precede a tick already performed); the
//!   pipeline's rate counters and sensor timeout use it.
//! - With `step_on: timer`, ticks are due at `t0 + round(k * 1e9 / rate_hz)` ns on it, `t0`
//!   being the **first input's arrival** (as replay's schedule starts at the first message); a
//!   timer wakes the node at each due time. Each tick comes after the inputs that arrived
//!   before its due time; an input arriving exactly at it comes after, as in `denkf replay`.
//!   With `step_on: set`, the node steps right after the input that completes a set, and the
//!   timer only wakes it for the predict-only ticks of a sensor timeout
//!   ([the pipeline's tick rule](crate::pipeline)).
//! - The outputs' **header stamps are the tick times** on the node's clock, not the inputs'
//!   stamps: an estimate stamped T is the filter's state at T, made from the inputs that had
//!   arrived by T (with `step_on: set`, T is the arrival of the set's last input).
//! - The **inputs' header stamps** only key the synchroniser (and must increase per topic);
//!   they need not be on the node's clock (the simulator stamps from 2026-01-01).
//!
//! So a recording of the inputs with their arrival times as log times (`denkf run --record`)
//! replays (`denkf replay`, same params file and seed) to the very estimates the node
//! published, up to its last input (checked in `tests/node_live.rs`).
//!
//! # Robustness
//! Undecodable samples are counted per input ([`RosSubscription`]); refused inputs
//! ([`Rejection`](crate::pipeline::Rejection)) are counted by the pipeline and logged by
//! [`InputLog`], as `denkf replay` logs them: at most once per [`REJECTION_LOG_PERIOD`] of the
//! pipeline's clock per input and reason; filter errors likewise. Nothing here panics on input.

pub mod diagnostics;
pub mod input_log;
pub mod mocap;

use mocap::{LiveAccuracy, MocapSummary};
pub mod ros_args;

pub use diagnostics::{diagnostics_message, DiagnosticsInput, NodeStats};
pub use input_log::{InputLog, REJECTION_LOG_PERIOD};
pub use ros_args::{NodeNames, RosArgs, RosArgsError};

use crate::bag::QosProfile;
use crate::dds::{
    service_qos, DdsError, RequestError, RequestMapping, RosContext, RosNode, RosPublisher,
    RosServer, RosSubscription, SubscriptionError, WhenFull,
};
use crate::filter::FilterError;
use crate::msg::diagnostic_msgs::DiagnosticArray;
use crate::msg::geometry_msgs::{PoseStamped, PoseWithCovarianceStamped};
use crate::msg::sensor_msgs::Imu;
use crate::msg::std_msgs::Empty;
use crate::msg::std_srvs::{Trigger, TriggerResponse};
use crate::msg::{PressureCommand, SetPose, SetPoseResponse};
use crate::outputs::{BagEstimates, DdsEstimates, EstimateTopics};
use crate::params::ServiceMappingName;
use crate::pipeline::{
    Input as PipelineInput, InputReport, Pipeline, PipelineCounters, PipelineModels, StepOutput,
};
use crate::qos_overrides::Endpoint;
use crate::sync::Nanos;
use ros2_client::ParameterValue;
use std::convert::Infallible;
use std::future::Future;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{mpsc, oneshot};
use tokio::time::Instant;

/// The node's default base name (`denkf run` without `-r __node:=`).
pub const DEFAULT_NODE_NAME: &str = "denkf";
/// How often `/diagnostics` is published.
pub const DIAGNOSTICS_PERIOD: Duration = Duration::from_secs(1);
/// The widest gap between two MoCap samples the live error figures interpolate across.
pub const MOCAP_MAX_GAP: Duration = Duration::from_millis(250);
/// How long a reliable output publisher waits for a full send window before dropping.
pub const OUTPUT_WHEN_FULL: WhenFull = WhenFull::Wait(Duration::from_millis(10));
/// Where `--record` writes `set_pose` calls (service or topic) and where `denkf replay` reads
/// them: the default node's `~/set_pose`, whatever the node's name (as the inputs are recorded
/// under the params' names).
pub const RECORD_SET_POSE_TOPIC: &str = "/denkf/set_pose";
/// Where `--record` writes `reset` calls (`std_msgs/Empty`) and `denkf replay` reads them.
pub const RECORD_RESET_TOPIC: &str = "/denkf/reset";

/// Why the node could not run.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    /// Joining DDS, creating the node or a publisher.
    #[error(transparent)]
    Dds(#[from] DdsError),
    /// Creating a subscription.
    #[error(transparent)]
    Subscription(#[from] SubscriptionError),
    /// Creating the recording.
    #[error("recording: {0}")]
    Record(String),
}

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
    /// QoS of the pressure subscription (default reliable, depth 10).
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
        let imu_topics: Vec<String> = params.imu_topics.iter().map(|t| topic(t)).collect();
        let pressure_topic = topic(&params.pressure_topic);
        let pose_topic = topic("~/pose");
        let ensemble_topic = topic("~/ensemble");
        let virtual_force_topic = topic("~/virtual_force");
        let tf_topic = topic("/tf");
        let mocap_topic = (!params.mocap_topic.is_empty()).then(|| topic(&params.mocap_topic));
        let o = &params.qos_overrides;
        let sub = |names: &[&str], d| o.profile(names, Endpoint::Subscription, d);
        let publ = |name: &str, d| o.profile(&[name], Endpoint::Publisher, d);
        let imu_qos = imu_topics
            .iter()
            .zip(&params.imu_topics)
            .map(|(resolved, given)| sub(&[resolved, given], QosProfile::sensor_data(5)))
            .collect();
        let pressure_qos = sub(
            &[&pressure_topic, &params.pressure_topic],
            QosProfile::reliable(10),
        );
        let mut known: Vec<&str> = imu_topics.iter().map(String::as_str).collect();
        known.extend(params.imu_topics.iter().map(String::as_str));
        known.extend([
            pressure_topic.as_str(),
            params.pressure_topic.as_str(),
            pose_topic.as_str(),
            ensemble_topic.as_str(),
            virtual_force_topic.as_str(),
            tf_topic.as_str(),
            params.mocap_topic.as_str(),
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
                &[mocap_topic.as_deref().unwrap_or(""), &params.mocap_topic],
                QosProfile::sensor_data(5),
            ),
            mocap_topic,
            imu_topics,
            pressure_topic,
            pose_topic,
            ensemble_topic,
            virtual_force_topic,
            tf_topic: params.publish_tf.then_some(tf_topic),
            diagnostics_topic: topic("/diagnostics"),
            reset_service: topic("~/reset"),
            set_pose_service: topic("~/set_pose"),
            set_pose_topic: topic("~/set_pose"),
            service_mapping: match params.service_mapping {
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

/// The node's clock: the system clock at start, advanced by the monotonic clock.
#[derive(Debug, Clone, Copy)]
pub struct NodeClock {
    start: Instant,
    wall0_ns: Nanos,
}

impl NodeClock {
    /// Reads the system clock now.
    pub fn start() -> Self {
        let wall0_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() as Nanos)
            .unwrap_or(0);
        Self {
            start: Instant::now(),
            wall0_ns,
        }
    }

    /// Nanoseconds since the Unix epoch, now.
    pub fn now_ns(&self) -> Nanos {
        self.wall0_ns + self.start.elapsed().as_nanos() as Nanos
    }

    /// The monotonic instant of clock value `ns`.
    pub fn instant_at(&self, ns: Nanos) -> Instant {
        self.start + Duration::from_nanos((ns - self.wall0_ns).max(0) as u64)
    }
}

/// Resolves on SIGINT or SIGTERM with the signal's name.
pub async fn termination() -> std::io::Result<&'static str> {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        let mut term = signal(SignalKind::terminate())?;
        tokio::select! {
            r = tokio::signal::ctrl_c() => r.map(|()| "SIGINT"),
            _ = term.recv() => Ok("SIGTERM"),
        }
    }
    #[cfg(not(unix))]
    {
        tokio::signal::ctrl_c().await.map(|()| "SIGINT")
    }
}

/// What a run did.
#[derive(Debug, Clone)]
pub struct NodeSummary {
    /// The pipeline's counters at the end.
    pub counters: PipelineCounters,
    /// Node-side measurements over the whole run.
    pub stats: NodeStats,
    /// Output sets published.
    pub published: u64,
    /// Seconds run.
    pub wall_s: f64,
    /// What stopped it.
    pub stopped_by: &'static str,
    /// The live error figures, with `mocap_topic` set.
    pub mocap: Option<MocapSummary>,
}

/// A service's answer: `Ok(what was done)` or `Err(why not)`.
type Reply = oneshot::Sender<Result<String, String>>;

enum Input {
    Imu(usize, Box<Imu>, Nanos),
    Pressure(PressureCommand, Nanos),
    /// A `~/reset` call.
    Reset(Nanos, Option<Reply>),
    /// A `~/set_pose` call (service, with a reply) or message (topic).
    SetPose(Box<PoseWithCovarianceStamped>, Nanos, Option<Reply>),
}

impl Input {
    fn arrival_ns(&self) -> Nanos {
        match self {
            Input::Imu(_, _, t)
            | Input::Pressure(_, t)
            | Input::Reset(t, _)
            | Input::SetPose(_, t, _) => *t,
        }
    }

    fn set_arrival_ns(&mut self, ns: Nanos) {
        match self {
            Input::Imu(_, _, t)
            | Input::Pressure(_, t)
            | Input::Reset(t, _)
            | Input::SetPose(_, t, _) => *t = ns,
        }
    }
}

/// Hands each request of `server` to the main loop and answers with what it replies.
fn serve<S, F>(
    server: RosServer<S>,
    tx: mpsc::Sender<Input>,
    clock: NodeClock,
    input: impl Fn(S::Request, Nanos, Reply) -> Input + Send + 'static,
    response: F,
) -> tokio::task::JoinHandle<()>
where
    S: crate::msg::RosService + Send + Sync + 'static,
    S::Request: serde::de::DeserializeOwned + Send + 'static,
    S::Response: serde::Serialize + Send + Sync + 'static,
    F: Fn(Result<String, String>) -> S::Response + Send + 'static,
{
    tokio::spawn(async move {
        loop {
            let (id, request) = match server.receive().await {
                Ok(r) => r,
                Err(RequestError::Closed) => break,
                Err(e) => {
                    tracing::warn!(service = server.name(), "request not readable: {e}");
                    tokio::time::sleep(Duration::from_millis(10)).await;
                    continue;
                }
            };
            let (reply_tx, reply_rx) = oneshot::channel();
            if tx
                .send(input(request, clock.now_ns(), reply_tx))
                .await
                .is_err()
            {
                break;
            }
            let answer = reply_rx
                .await
                .unwrap_or_else(|_| Err("the node is stopping".to_string()));
            if let Err(e) = server.respond(id, response(answer)).await {
                tracing::warn!(service = server.name(), "{e}");
            }
        }
    })
}

struct Outputs {
    estimates: DdsEstimates,
    diagnostics: RosPublisher<DiagnosticArray>,
    failures: u64,
}

impl Outputs {
    fn create(node: &mut RosNode, setup: &NodeSetup) -> Result<Self, DdsError> {
        Ok(Self {
            estimates: DdsEstimates::create(node, &EstimateTopics::of(setup), OUTPUT_WHEN_FULL)?,
            diagnostics: node.publisher_with(
                &setup.diagnostics_topic,
                &QosProfile::reliable(10),
                OUTPUT_WHEN_FULL,
            )?,
            failures: 0,
        })
    }

    /// Counts and logs a failed send.
    fn sent(failures: &mut u64, topic: &str, result: Result<(), DdsError>) {
        match result {
            Ok(()) => {}
            Err(DdsError::WouldBlock { .. }) => {
                *failures += 1;
                tracing::debug!(topic, "send window full: output dropped");
            }
            Err(e) => {
                *failures += 1;
                tracing::warn!(topic, "publishing failed: {e}");
            }
        }
    }

    /// Publishes a step's messages; true when there were any.
    fn publish(&mut self, out: StepOutput) -> bool {
        let failures = &mut self.failures;
        self.estimates
            .publish(out, &mut |topic, r| Self::sent(failures, topic, r))
    }

    /// Publishes a `/diagnostics` message.
    fn diagnostics(&mut self, msg: DiagnosticArray) {
        let topic = self.diagnostics.topic().to_string();
        Self::sent(&mut self.failures, &topic, self.diagnostics.publish(msg));
    }
}

/// Subscribes, publishes and ticks `pipeline` until `stop` resolves (with a name for the log),
/// then leaves the graph in order (readers and writers, node, spinner, participant). Needs a
/// tokio runtime with the time driver.
pub async fn run_node<M, F>(
    pipeline: Pipeline<M>,
    setup: NodeSetup,
    stop: F,
) -> Result<NodeSummary, NodeError>
where
    M: PipelineModels,
    F: Future<Output = &'static str>,
{
    let context = RosContext::builder().build()?;
    // The validator also sees the declarations: it refuses sets only once the node is up.
    let frozen = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let frozen_in = Arc::clone(&frozen);
    let mut options = ros2_client::NodeOptions::new()
        .enable_rosout(false)
        .start_parameter_services(true)
        .parameter_validator(Box::new(move |name, _| {
            if frozen_in.load(Ordering::Relaxed) {
                Err(format!(
                    "{name}: the estimator reads its parameters at start-up only (restart with -p {name}:=...)"
                ))
            } else {
                Ok(())
            }
        }));
    for (name, value) in &setup.parameters {
        options = options.declare_parameter(name, value.clone());
    }
    let mut node = context
        .node(&setup.names.name)
        .namespace(&setup.names.namespace)
        .options(options)
        .build()?;
    frozen.store(true, Ordering::Relaxed);
    let spinner = node.start_spinner()?;
    let clock = NodeClock::start();

    let (tx, mut rx) = mpsc::channel::<Input>(1024);
    let mut decode_counters: Vec<Arc<AtomicU64>> = Vec::new();
    let mut forwarders = Vec::new();
    for (i, topic) in setup.imu_topics.iter().enumerate() {
        let sub: RosSubscription<Imu> = node.subscription(topic, &setup.imu_qos[i])?;
        decode_counters.push(sub.decode_error_counter());
        let tx = tx.clone();
        forwarders.push(tokio::spawn(async move {
            loop {
                let r = sub.take().await;
                let arrival = clock.now_ns();
                if tx
                    .send(Input::Imu(i, Box::new(r.message), arrival))
                    .await
                    .is_err()
                {
                    break;
                }
            }
        }));
    }
    let sub: RosSubscription<PressureCommand> =
        node.subscription(&setup.pressure_topic, &setup.pressure_qos)?;
    decode_counters.push(sub.decode_error_counter());
    let tx_pressure = tx.clone();
    forwarders.push(tokio::spawn(async move {
        loop {
            let r = sub.take().await;
            let arrival = clock.now_ns();
            if tx_pressure
                .send(Input::Pressure(r.message, arrival))
                .await
                .is_err()
            {
                break;
            }
        }
    }));
    let sub: RosSubscription<PoseWithCovarianceStamped> =
        node.subscription(&setup.set_pose_topic, &QosProfile::reliable(10))?;
    let tx_pose = tx.clone();
    forwarders.push(tokio::spawn(async move {
        loop {
            let r = sub.take().await;
            let arrival = clock.now_ns();
            let input = Input::SetPose(Box::new(r.message), arrival, None);
            if tx_pose.send(input).await.is_err() {
                break;
            }
        }
    }));
    // The MoCap has its own channel: it is scored against, never an input of the pipeline,
    // so it neither ticks the filter nor moves the node's time floor (replay of a recording
    // without it gives the same estimates).
    let (mocap_tx, mut mocap_rx) = mpsc::channel::<(Box<PoseStamped>, Nanos)>(256);
    if let Some(topic) = &setup.mocap_topic {
        let sub: RosSubscription<PoseStamped> = node.subscription(topic, &setup.mocap_qos)?;
        forwarders.push(tokio::spawn(async move {
            loop {
                let r = sub.take().await;
                let arrival = clock.now_ns();
                if mocap_tx.send((Box::new(r.message), arrival)).await.is_err() {
                    break;
                }
            }
        }));
    } else {
        drop(mocap_tx);
    }
    let reset: RosServer<Trigger> =
        node.server(&setup.reset_service, setup.service_mapping, &service_qos())?;
    forwarders.push(serve(
        reset,
        tx.clone(),
        clock,
        |_, t, reply| Input::Reset(t, Some(reply)),
        |answer| TriggerResponse {
            success: answer.is_ok(),
            message: answer.unwrap_or_else(|e| e),
        },
    ));
    let set_pose: RosServer<SetPose> = node.server(
        &setup.set_pose_service,
        setup.service_mapping,
        &service_qos(),
    )?;
    forwarders.push(serve(
        set_pose,
        tx,
        clock,
        |request, t, reply| Input::SetPose(Box::new(request.pose), t, Some(reply)),
        |answer| SetPoseResponse {
            success: answer.is_ok(),
            message: answer.unwrap_or_else(|e| e),
        },
    ));
    let outputs = Outputs::create(&mut node, &setup)?;
    let inputs: Vec<String> = setup
        .imu_topics
        .iter()
        .chain([&setup.pressure_topic])
        .cloned()
        .collect();
    tracing::info!(
        node = %node.name(),
        domain_id = context.domain_id(),
        loopback_only = context.loopback_only(),
        rate_hz = pipeline.params().rate_hz,
        step_on = pipeline.params().step_on.name(),
        model = %setup.model,
        "ready: subscribed to {} topics {:?}, publishing {}, {}, {}{}, {}; services {}, {} ({} mapping)",
        inputs.len(),
        inputs,
        setup.pose_topic,
        setup.ensemble_topic,
        setup.virtual_force_topic,
        setup.tf_topic.as_deref().map(|t| format!(", {t}")).unwrap_or_default(),
        setup.diagnostics_topic,
        setup.reset_service,
        setup.set_pose_service,
        setup.service_mapping,
    );

    // The MoCap is interpolated across gaps up to MOCAP_MAX_GAP; its stamps are trusted within
    // max_stamp_lead (1 s when that check is off) of their arrival.
    let mocap = setup.mocap_topic.as_ref().map(|_| {
        let lead = match pipeline.params().max_stamp_lead {
            s if s > 0.0 => s,
            _ => 1.0,
        };
        LiveAccuracy::new(MOCAP_MAX_GAP.as_nanos() as Nanos, (lead * 1e9) as Nanos)
    });
    let recorder = match &setup.record {
        Some(path) => Some(Recorder::create(path, &setup, pipeline.params())?),
        None => None,
    };
    let mut state = LoopState {
        pipeline,
        queue: std::collections::VecDeque::new(),
        log: InputLog::new(inputs.clone()),
        inputs,
        sink: OutputSide {
            outputs,
            recorder,
            mocap,
            latency_window: (0.0, 0.0, 0),
            latency_total: (0.0, 0),
            mark: Instant::now(),
            published: 0,
            first_output: true,
            time_floor: Nanos::MIN,
        },
    };
    let mut stop = std::pin::pin!(stop);
    let mut diag_before = *state.pipeline.counters();
    let mut diag_at = Instant::now();
    let mut next_diag = diag_at + DIAGNOSTICS_PERIOD;
    let started = Instant::now();
    let fq = setup.names.fully_qualified();

    let stopped_by = loop {
        // The schedule starts at the first input's arrival (as replay's at the first message).
        let tick_at = state
            .pipeline
            .next_tick_ns()
            .map(|ns| clock.instant_at(ns))
            .unwrap_or_else(|| Instant::now() + Duration::from_secs(3600));
        tokio::select! {
            biased;
            name = &mut stop => break name,
            _ = tokio::time::sleep_until(tick_at) => state.advance(&clock, &mut rx),
            _ = tokio::time::sleep_until(next_diag) => {
                let now_i = Instant::now();
                let now = *state.pipeline.counters();
                let (sum, max, n) = state.sink.latency_window;
                let stats = NodeStats {
                    latency_mean_s: if n > 0 { sum / n as f64 } else { 0.0 },
                    latency_max_s: max,
                    latency_total_mean_s: state.sink.latency_total_mean_s(),
                    decode_errors: decode_counters.iter().map(|c| c.load(Ordering::Relaxed)).collect(),
                    publish_failures: state.sink.outputs.failures,
                };
                let msg = diagnostics_message(clock.now_ns(), &DiagnosticsInput {
                    node: &fq,
                    inputs: &state.inputs,
                    model: &setup.model,
                    rate_hz: state.pipeline.params().rate_hz,
                    step_on: state.pipeline.params().step_on.name(),
                    now: &now,
                    before: &diag_before,
                    window_s: now_i.duration_since(diag_at).as_secs_f64(),
                    stats: &stats,
                });
                let mut msg = msg;
                if let (Some(m), Some(status)) = (&mut state.sink.mocap, msg.status.first_mut()) {
                    status.values.extend(m.diagnostics());
                }
                if let Some(r) = &mut state.sink.recorder {
                    r.diagnostics(clock.now_ns(), &msg);
                }
                state.sink.outputs.diagnostics(msg);
                diag_before = now;
                diag_at = now_i;
                state.sink.latency_window = (0.0, 0.0, 0);
                while next_diag <= now_i {
                    next_diag += DIAGNOSTICS_PERIOD;
                }
            }
            Some((pose, arrival)) = mocap_rx.recv() => {
                if let Some(m) = &mut state.sink.mocap {
                    m.truth(&pose, arrival);
                }
            }
            input = rx.recv() => match input {
                Some(input) => {
                    let input = state.admit(input);
                    state.queue.push_back(input);
                    state.advance(&clock, &mut rx);
                }
                None => break "the subscriptions ended",
            },
        }
    };
    tracing::info!("{stopped_by}: stopping");

    // Readers and writers first, then the node (its spinner ends), then the participant.
    for f in &forwarders {
        f.abort();
    }
    for f in forwarders {
        let _ = f.await;
    }
    let stats = NodeStats {
        latency_mean_s: 0.0,
        latency_max_s: 0.0,
        latency_total_mean_s: state.sink.latency_total_mean_s(),
        decode_errors: decode_counters
            .iter()
            .map(|c| c.load(Ordering::Relaxed))
            .collect(),
        publish_failures: state.sink.outputs.failures,
    };
    if let Some(r) = state.sink.recorder.take() {
        r.finish();
    }
    drop(state.sink.outputs);
    drop(node);
    if tokio::time::timeout(Duration::from_secs(1), spinner)
        .await
        .is_err()
    {
        tracing::debug!("the spinner did not stop within 1 s");
    }
    drop(context);
    Ok(NodeSummary {
        mocap: state.sink.mocap.as_ref().map(LiveAccuracy::summary),
        counters: *state.pipeline.counters(),
        stats,
        published: state.sink.published,
        wall_s: started.elapsed().as_secs_f64(),
        stopped_by,
    })
}

/// The main loop's state: the pipeline, the inputs waiting for it, and where outputs go.
struct LoopState<M: PipelineModels> {
    pipeline: Pipeline<M>,
    /// Inputs taken from the channel, not yet handed to the pipeline (arrival order).
    queue: std::collections::VecDeque<Input>,
    log: InputLog,
    /// The input topics' names (IMUs, then the pressure command).
    inputs: Vec<String>,
    sink: OutputSide,
}

/// Where the node's outputs go, and what it measures of them.
struct OutputSide {
    outputs: Outputs,
    recorder: Option<Recorder>,
    /// Live error figures, with `mocap_topic` set.
    mocap: Option<LiveAccuracy>,
    /// Step latency in the diagnostics window: sum, max (s), count.
    latency_window: (f64, f64, u64),
    /// Since the start: sum (s), count.
    latency_total: (f64, u64),
    /// When the pipeline was last handed work or gave an output: the next output's latency
    /// runs from there.
    mark: Instant,
    published: u64,
    first_output: bool,
    /// No input is given an arrival time before this: the previous input's, or the previous
    /// tick's stamp. So arrival times increase in push order and no input lands before a tick
    /// already performed, which is the order replay rebuilds from log times.
    time_floor: Nanos,
}

impl OutputSide {
    fn latency_total_mean_s(&self) -> f64 {
        if self.latency_total.1 > 0 {
            self.latency_total.0 / self.latency_total.1 as f64
        } else {
            0.0
        }
    }

    /// One tick's output: measured, logged, recorded, scored and published.
    fn take(&mut self, log: &mut InputLog, out: StepOutput, error: Option<&FilterError>) {
        let dt = self.mark.elapsed().as_secs_f64();
        self.time_floor = self.time_floor.max(out.stamp_ns);
        self.latency_window.0 += dt;
        self.latency_window.1 = self.latency_window.1.max(dt);
        self.latency_window.2 += 1;
        self.latency_total.0 += dt;
        self.latency_total.1 += 1;
        if let Some(e) = error {
            log.filter_error(out.stamp_ns, e);
        }
        if let Some(r) = &mut self.recorder {
            r.output(&out);
        }
        if let Some(m) = &mut self.mocap {
            m.estimate(&out);
        }
        if self.outputs.publish(out) {
            self.published += 1;
            if self.first_output {
                self.first_output = false;
                tracing::info!("first estimate published");
            }
        }
        self.mark = Instant::now();
    }
}

impl<M: PipelineModels> LoopState<M> {
    /// An input taken from the channel, its arrival time raised to the floor if below it.
    fn admit(&mut self, mut input: Input) -> Input {
        if input.arrival_ns() < self.sink.time_floor {
            input.set_arrival_ns(self.sink.time_floor);
        }
        self.sink.time_floor = input.arrival_ns();
        input
    }

    /// Hands one input to the pipeline (recorded first) with the ticks due around it
    /// ([`Pipeline::handle`]); logs what it did and answers a service call.
    fn push(&mut self, input: Input) {
        if let Some(r) = &mut self.sink.recorder {
            r.input(&input);
        }
        let at = input.arrival_ns();
        match input {
            Input::Imu(i, imu, _) => {
                self.handle(at, PipelineInput::Imu(i, &imu));
            }
            Input::Pressure(c, _) => {
                self.handle(at, PipelineInput::Pressure(&c));
            }
            Input::Reset(_, reply) => {
                self.handle(at, PipelineInput::Reset);
                tracing::info!(
                    "reset: the ensemble is dropped; the next synchronised set re-initialises it"
                );
                if let Some(reply) = reply {
                    let _ = reply.send(Ok(
                        "ensemble dropped; the next synchronised set re-initialises it".into(),
                    ));
                }
            }
            Input::SetPose(pose, _, reply) => {
                let answer = match self.handle(at, PipelineInput::SetPose(&pose)).result {
                    Ok(()) => {
                        let p = &pose.pose.pose.position;
                        tracing::info!(
                            x = p.x,
                            y = p.y,
                            z = p.z,
                            "set_pose: the next step draws the ensemble around this pose"
                        );
                        Ok("pose taken: the next step draws the ensemble around it".to_string())
                    }
                    Err(e) => Err(e.to_string()),
                };
                if let Some(reply) = reply {
                    let _ = reply.send(answer);
                }
            }
        }
    }

    /// [`Pipeline::handle`] with the outputs going to the sink; the report logged.
    fn handle(&mut self, at: Nanos, input: PipelineInput<'_>) -> InputReport {
        let (sink, log) = (&mut self.sink, &mut self.log);
        sink.mark = Instant::now();
        let Ok(report) = self.pipeline.handle(at, input, &mut |out, error| {
            sink.take(log, out, error);
            Ok::<(), Infallible>(())
        });
        self.log.report(at, &report);
        report
    }

    /// Takes what the channel holds, then hands the inputs over in arrival order (each with
    /// the ticks due around it, [`Pipeline::handle`]) and performs the ticks due now: the order
    /// replay follows with log times. With `step_on: timer` the schedule starts at the first
    /// input's arrival (tick 0, which only waits).
    fn advance(&mut self, clock: &NodeClock, rx: &mut mpsc::Receiver<Input>) {
        while let Ok(input) = rx.try_recv() {
            let input = self.admit(input);
            self.queue.push_back(input);
        }
        // Read after the channel: every queued arrival is at or before `now`.
        let now = clock.now_ns();
        while let Some(input) = self.queue.pop_front() {
            self.push(input);
        }
        let (sink, log) = (&mut self.sink, &mut self.log);
        sink.mark = Instant::now();
        let Ok(()) = self.pipeline.advance(now, &mut |out, error| {
            sink.take(log, out, error);
            Ok::<(), Infallible>(())
        });
    }
}

/// Writes what the node took and published to a rosbag2 MCAP bag: the inputs under the params'
/// topic names with their **arrival** times as log times (so `denkf replay` with the same params
/// file and seed reproduces the estimates), `reset` and `set_pose` calls likewise under
/// [`RECORD_RESET_TOPIC`] and [`RECORD_SET_POSE_TOPIC`], the outputs at their stamps.
struct Recorder {
    bag: crate::bag::BagWriter,
    imus: Vec<crate::bag::TopicId>,
    pressure: crate::bag::TopicId,
    estimates: BagEstimates,
    diagnostics: crate::bag::TopicId,
    reset: crate::bag::TopicId,
    set_pose: crate::bag::TopicId,
    failed: bool,
}

impl Recorder {
    fn create(
        path: &std::path::Path,
        setup: &NodeSetup,
        params: &crate::params::DenkfParams,
    ) -> Result<Self, NodeError> {
        let fail = |e: crate::bag::BagError| NodeError::Record(e.to_string());
        let mut bag = crate::bag::BagWriter::create(path, crate::bag::BagWriterOptions::default())
            .map_err(fail)?;
        let mut imus = Vec::new();
        for (t, q) in params.imu_topics.iter().zip(&setup.imu_qos) {
            imus.push(bag.add_topic::<Imu>(t, q).map_err(fail)?);
        }
        Ok(Self {
            pressure: bag
                .add_topic::<PressureCommand>(&params.pressure_topic, &setup.pressure_qos)
                .map_err(fail)?,
            estimates: BagEstimates::add_to(&mut bag, &EstimateTopics::of(setup)).map_err(fail)?,
            diagnostics: bag
                .add_topic::<DiagnosticArray>(&setup.diagnostics_topic, &QosProfile::reliable(10))
                .map_err(fail)?,
            reset: bag
                .add_topic::<Empty>(RECORD_RESET_TOPIC, &QosProfile::reliable(10))
                .map_err(fail)?,
            set_pose: bag
                .add_topic::<PoseWithCovarianceStamped>(
                    RECORD_SET_POSE_TOPIC,
                    &QosProfile::reliable(10),
                )
                .map_err(fail)?,
            imus,
            bag,
            failed: false,
        })
    }

    fn check(&mut self, r: Result<(), crate::bag::BagError>) {
        if let Err(e) = r {
            if !self.failed {
                tracing::warn!("recording: {e} (recording stopped)");
            }
            self.failed = true;
        }
    }

    fn input(&mut self, input: &Input) {
        if self.failed {
            return;
        }
        let t = input.arrival_ns().max(0) as u64;
        let r = match input {
            Input::Imu(i, imu, _) => self.bag.write(self.imus[*i], t, t, imu.as_ref()),
            Input::Pressure(c, _) => self.bag.write(self.pressure, t, t, c),
            Input::Reset(..) => self.bag.write(self.reset, t, t, &Empty::default()),
            Input::SetPose(pose, ..) => self.bag.write(self.set_pose, t, t, pose.as_ref()),
        };
        self.check(r);
    }

    fn output(&mut self, out: &StepOutput) {
        if self.failed {
            return;
        }
        let r = self.estimates.write(&mut self.bag, out).map(|_| ());
        self.check(r);
    }

    /// A `/diagnostics` message as published, logged at `stamp_ns`.
    fn diagnostics(&mut self, stamp_ns: Nanos, msg: &DiagnosticArray) {
        if self.failed {
            return;
        }
        let t = stamp_ns.max(0) as u64;
        let r = self.bag.write(self.diagnostics, t, t, msg);
        self.check(r);
    }

    fn finish(self) {
        match self.bag.finish() {
            Ok(s) => tracing::info!(
                "recorded {} messages to {}",
                s.message_count,
                s.path.display()
            ),
            Err(e) => tracing::warn!("finishing the recording: {e}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        assert_eq!(setup.pressure_qos, QosProfile::reliable(10));
    }
}
