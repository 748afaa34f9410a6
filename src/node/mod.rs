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

mod clock;
pub mod diagnostics;
mod event_loop;
mod feeds;
pub mod input_log;
pub mod mocap;
mod publishers;
mod record;
mod record_queue;
pub mod ros_args;
mod setup;

pub use clock::{termination, NodeClock};
pub use diagnostics::{diagnostics_message, DiagnosticsInput, NodeStats};
pub use input_log::{InputLog, REJECTION_LOG_PERIOD};
pub use ros_args::{NodeNames, RosArgs, RosArgsError};
pub use setup::{parameter_value, NodeSetup};

use std::future::Future;
use std::time::Duration;

use tokio::sync::mpsc;
use tokio::time::Instant;

use crate::dds::{DdsError, RosContext, RosNode, SubscriptionError, WhenFull};
use crate::node::event_loop::LoopState;
use crate::node::feeds::{Feeds, Input};
use crate::node::mocap::{LiveAccuracy, MocapSummary};
use crate::node::publishers::Outputs;
use crate::node::record::Recorder;
use crate::params::DenkfParams;
use crate::pipeline::{Pipeline, PipelineCounters, PipelineModels};
use crate::sync::Nanos;

/// The node's default base name (`denkf run` without `-r __node:=`).
pub const DEFAULT_NODE_NAME: &str = "denkf";
/// How often `/diagnostics` is published.
pub const DIAGNOSTICS_PERIOD: Duration = Duration::from_secs(1);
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
    let mut node = create_node(&context, &setup)?;
    let spinner = node.start_spinner()?;
    let clock = NodeClock::start();
    let (tx, rx) = mpsc::channel::<Input>(1024);
    // The MoCap has its own channel: it is scored against, never an input of the pipeline,
    // so it neither ticks the filter nor moves the node's time floor (replay of a recording
    // without it gives the same estimates).
    let (mocap_tx, mocap_rx) = mpsc::channel(256);
    let feeds = Feeds::start(&mut node, &setup, clock, tx, mocap_tx)?;
    let outputs = Outputs::create(&mut node, &setup)?;
    let inputs = setup.input_topics();
    log_ready(&node, &context, &setup, pipeline.params(), &inputs);
    let mocap = setup
        .mocap_topic
        .as_ref()
        .map(|_| live_accuracy(pipeline.params()));
    let recorder = match &setup.record {
        Some(path) => Some(Recorder::create(path, &setup, pipeline.params())?),
        None => None,
    };
    let mut state = LoopState::new(pipeline, inputs, outputs, recorder, mocap);
    let started = Instant::now();
    let stopped_by = state.run(&setup, clock, &feeds, rx, mocap_rx, stop).await;
    tracing::info!("{stopped_by}: stopping");

    // Readers and writers first, then the node (its spinner ends), then the participant.
    let stats = state.stats(&feeds, false);
    feeds.stop().await;
    let (counters, published, mocap) = state.finish();
    let summary = NodeSummary {
        mocap,
        counters,
        stats,
        published,
        wall_s: started.elapsed().as_secs_f64(),
        stopped_by,
    };
    drop(node);
    RosNode::stop_spinner(spinner).await;
    drop(context);
    Ok(summary)
}

/// The node: no `/rosout`, and none of ros2-client's parameter services (they answer
/// rmw_fastrtps clients only): `Feeds::start` serves the setup's parameters itself
/// ([`crate::dds::parameters`]), to every client, read-only.
fn create_node(context: &RosContext, setup: &NodeSetup) -> Result<RosNode, NodeError> {
    Ok(context
        .node(&setup.names.name)
        .namespace(&setup.names.namespace)
        .bare()
        .build()?)
}

/// The MoCap is interpolated across gaps as replay's truth is
/// ([`crate::accuracy::truth_max_gap_ns`]); its stamps are trusted within `max_stamp_lead` (1 s
/// when that check is off) of their arrival.
fn live_accuracy(params: &DenkfParams) -> LiveAccuracy {
    let lead = match params.checks.max_stamp_lead {
        s if s > 0.0 => s,
        _ => 1.0,
    };
    LiveAccuracy::new(
        crate::accuracy::truth_max_gap_ns(params.schedule.rate_hz),
        (lead * 1e9) as Nanos,
    )
}

/// The start-up line: what the node listens to, publishes and serves.
fn log_ready(
    node: &RosNode,
    context: &RosContext,
    setup: &NodeSetup,
    params: &DenkfParams,
    inputs: &[String],
) {
    tracing::info!(
        node = %node.name(),
        domain_id = context.domain_id(),
        loopback_only = context.loopback_only(),
        rate_hz = params.schedule.rate_hz,
        step_on = params.schedule.step_on.name(),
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
}
