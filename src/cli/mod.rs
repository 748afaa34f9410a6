//! Subcommands of `denkf`. Each lives in its own module; this one only parses and dispatches.

pub mod bag_cmd;
pub mod bag_feed;
pub mod counters_report;
pub mod extract;
pub mod latency;
pub mod logging;
pub mod npy;
pub mod params_load;
pub mod plots;
pub mod replay;
pub mod replay_publish;
pub mod run_cmd;
pub mod runtime_cmd;
pub mod sim_cmd;
pub mod sync_report;

use clap::{Parser, Subcommand};

/// State estimation for a pneumatic tensegrity arm with a differentiable ensemble Kalman filter.
///
/// Logs go to stderr; set RUST_LOG (e.g. RUST_LOG=debug) for more detail.
#[derive(Debug, Parser)]
#[command(name = "denkf", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Inspect rosbag2 MCAP bags: list topics, print messages as JSON.
    #[command(subcommand)]
    Bag(bag_cmd::BagCommand),
    /// Simulate the arm and record a rosbag2 MCAP bag (IMUs, pressures, MoCap, ground truth).
    Sim(sim_cmd::SimArgs),
    /// Write the training data sets: the paper's placements D1..D10 at each rate.
    Datasets(sim_cmd::DatasetsArgs),
    /// Synchronise a bag's topics with a message_filters policy and report the sets and drops.
    SyncReport(sync_report::SyncReportArgs),
    /// Run the estimator as a live ROS 2 node (IMU and pressure topics in; pose, ensemble,
    /// virtual force, /tf, /diagnostics out).
    Run(run_cmd::RunArgs),
    /// Run the estimator over a bag on bag time; write the estimates, print a summary and accuracy.
    Replay(replay::ReplayArgs),
    /// Write a bag's per-tick inputs and ground truth as NumPy arrays for training (the node's
    /// own checks, synchroniser and tick rule).
    Extract(extract::ExtractArgs),
    /// Check that ONNX Runtime can be found and loaded; print where it came from.
    Runtime(runtime_cmd::RuntimeArgs),
}

/// Runs one parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Bag(cmd) => bag_cmd::run(cmd),
        Command::Replay(args) => replay::run(args),
        Command::Extract(args) => extract::run(args),
        Command::Run(args) => run_cmd::run(args),
        Command::Runtime(args) => runtime_cmd::run(args),
        Command::SyncReport(args) => sync_report::run(args),
        Command::Sim(args) => sim_cmd::run(args),
        Command::Datasets(args) => sim_cmd::run_datasets(args),
    }
}
