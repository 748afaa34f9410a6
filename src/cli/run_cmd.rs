//! `denkf run`: the estimator as a live ROS 2 node (see [`tensegrity_denkf::node`]).
//!
//! `denkf run --params-file F [--seed N] [--ros-args -r __ns:=/arm1 -r __node:=name
//! -r from:=to -p name:=value --params-file G ...]`. The domain is `ROS_DOMAIN_ID`;
//! `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST` (or `ROS_LOCALHOST_ONLY=1`) keeps discovery on
//! loopback. Stops on SIGINT/SIGTERM with exit status 0 and prints a summary.

use super::params_load::{load_params, LoadedParams};
use super::replay::load_models;
use anyhow::Context;
use std::path::PathBuf;
use std::time::Duration;
use tensegrity_denkf::node::{run_node, termination, NodeSetup, RosArgs, DEFAULT_NODE_NAME};
use tensegrity_denkf::pipeline::Pipeline;

/// Runs the estimator as a ROS 2 node on the live topics.
///
/// Parameters come from the params file (section `<node name>`, `/<ns>/<node name>` or
/// `/**`), then `--ros-args --params-file` files, then `-p` overrides, all validated as the
/// file is. A relative `model_dir` is looked up against the params file's directory's parent,
/// then the current directory; a rate-band set gives the model of the band holding
/// `schedule.rate_hz`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// ROS 2 params file [default: launch_configs/arm_default.yaml].
    #[arg(long)]
    pub params_file: Option<PathBuf>,
    /// Override the params' `seed`.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Record the inputs (log time = arrival time, under the params' topic names) and the
    /// outputs to this bag (.mcap file or rosbag2 directory); `denkf replay` of it with the same
    /// params file and seed reproduces the estimates.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// ROS 2 arguments: `--ros-args` then -r/--remap FROM:=TO (`__ns`, `__node`, topics),
    /// -p/--param NAME:=VALUE, --params-file FILE, optionally ended by `--`.
    #[arg(
        trailing_var_arg = true,
        allow_hyphen_values = true,
        value_name = "--ros-args ..."
    )]
    pub ros_args: Vec<String>,
}

pub fn run(args: RunArgs) -> anyhow::Result<()> {
    let ros = RosArgs::parse(&args.ros_args)?;
    if let Some(level) = &ros.log_level {
        tracing::info!("--log-level {level} ignored: set RUST_LOG instead");
    }
    let params_file = args
        .params_file
        .clone()
        .unwrap_or_else(|| PathBuf::from("launch_configs/arm_default.yaml"));
    let LoadedParams {
        mut params,
        declared,
        ..
    } = load_params(&params_file, &ros, DEFAULT_NODE_NAME)?;
    if let Some(seed) = args.seed {
        params.filter.seed = seed;
    }

    let loaded = load_models(&params, &params_file)?;
    let model = loaded.describe();
    let models = loaded.models;
    let setup = NodeSetup::new(&params, &ros, DEFAULT_NODE_NAME, &model)
        .with_parameters(&declared)
        .with_record(args.record.clone());
    for topic in &setup.unknown_qos_topics {
        tracing::warn!("qos_overrides names {topic}, which is none of this node's topics: ignored");
    }
    let inputs = setup.input_topics();
    let rate_hz = params.schedule.rate_hz;
    let pipeline = Pipeline::new(params, models).context("building the pipeline")?;

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    let summary = runtime.block_on(run_node(pipeline, setup, async {
        match termination().await {
            Ok(name) => name,
            Err(e) => {
                tracing::warn!("cannot watch for SIGINT/SIGTERM: {e}");
                std::future::pending().await
            }
        }
    }))?;
    runtime.shutdown_timeout(Duration::from_secs(1));

    let c = summary.counters;
    println!(
        "run: {:.1} s, stopped by {} (models {model})",
        summary.wall_s, summary.stopped_by
    );
    println!("rate_hz: {rate_hz}");
    println!("ticks: {}  published: {}", c.ticks, summary.published);
    super::counters_report::print_step_counters(&c);
    for (i, (name, ic)) in inputs.iter().zip(c.inputs()).enumerate() {
        println!(
            "  {name:<28} {:>6} msgs {:>7.2} Hz  rejected {}  undecodable {}",
            ic.received,
            ic.rate_hz(),
            ic.rejected_total(),
            summary.stats.decode_errors.get(i).copied().unwrap_or(0)
        );
    }
    println!(
        "mean step latency: {:.3} ms  publish failures: {}",
        summary.stats.latency_total_mean_s * 1e3,
        summary.stats.publish_failures
    );
    if let Some(m) = &summary.mocap {
        let a = &m.accuracy;
        println!(
            "accuracy vs the MoCap ({} matched, {} without MoCap around them; {} MoCap samples, {} stamped by arrival): position MAE {:.2} mm RMSE {:.2} mm, orientation MAE {:.4} rad RMSE {:.4} rad",
            a.matched, m.unmatched, m.received, m.restamped, a.pos_mae_mm(), a.pos_rmse_mm(), a.rot_mae(), a.rot_rmse()
        );
    }
    Ok(())
}
