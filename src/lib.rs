//! A ROS 2 state estimator for a pneumatic tensegrity arm: a differentiable ensemble Kalman
//! filter (DEnKF) whose learned modules run in ONNX Runtime.
//!
//! The crate's map, one line per module:

/// The arm's ROS 2 interface: topic names, frames, units.
pub mod arm;

/// Accuracy against ground truth: interpolated truth, MAE/RMSE, streamed.
pub mod accuracy;
/// Rosbag2-conformant MCAP bags: writing, reading (files and rosbag2 directories), damage reports.
pub mod bag;
/// A thin ROS 2 shell over ros2-client: a context that honours ROS_DOMAIN_ID, nodes, typed publishers.
pub mod dds;
/// The sans-io DEnKF: ensemble predict, EnKF update, covariances, virtual force.
pub mod filter;
/// Rust mirrors of the ROS 2 messages used, their `.msg` schemas and CDR encoding.
pub mod msg;
/// The live ROS 2 node: subscriptions, rate timer, publishers, diagnostics, `--ros-args`.
pub mod node;
/// Locating and loading the ONNX Runtime shared library.
pub mod onnx;
/// Where the estimates go: a bag or DDS, under the node's topic names.
pub mod outputs;
/// The estimator's parameters from a ROS 2 params file, validated.
pub mod params;
/// The sans-io estimator pipeline (validate, synchronise, tick the filter) that live and replay share.
pub mod pipeline;

/// ROS 2 QoS: profiles, policy words, the params file's per-topic overrides.
pub mod qos;
/// The simulated arm's samples as the ROS 2 messages of the arm, in delivery order.
pub mod recording;
/// The simulated tensegrity arm (sans-io, deterministic).
pub mod sim;
/// Time synchronisation with message_filters' ExactTime and ApproximateTime semantics.
pub mod sync;
