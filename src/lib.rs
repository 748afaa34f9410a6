//! A ROS 2 state estimator for a pneumatic tensegrity arm: a differentiable ensemble Kalman
//! filter (DEnKF) whose learned modules run in ONNX Runtime.
//!
//! The crate's map, one line per module:

/// Rosbag2-conformant MCAP bags: writing, reading (files and rosbag2 directories), damage reports.
pub mod bag;
/// Rust mirrors of the ROS 2 messages used, their `.msg` schemas and CDR encoding.
pub mod msg;
/// Locating and loading the ONNX Runtime shared library.
pub mod onnx;
