//! `denkf extract`: a bag's per-tick inputs as the estimator sees them, written as NumPy
//! arrays for training. The bag goes through the node's own input stage
//! ([`InputStage`]: message checks, the synchroniser, the tick rule at `rate_hz` on log time),
//! so the models learn from exactly what the node will feed them; the ground truth is
//! interpolated at each tick's stamp.
//!
//! Per bag, `OUT/<bag stem>/` holds (T ticks, N IMUs, A pressures):
//!
//! | file | dtype, shape | what |
//! |---|---|---|
//! | `stamp_ns.npy` | int64 [T] | the tick's scheduled time (log time, ns) |
//! | `has_obs.npy` | uint8 [T] | 1: a new synchronised set arrived since the previous tick |
//! | `obs.npy` | float32 [T, 6N] | that set's IMU values (accel m/s^2, gyro rad/s per IMU) |
//! | `present.npy` | uint8 [T, N] | which IMUs the set holds |
//! | `has_action.npy` | uint8 [T] | 1: a pressure command has arrived |
//! | `action.npy` | float32 [T, A] | the newest command, in `--action-unit` |
//! | `state.npy` | float64 [T, 7] | truth x, y, z (m), qx, qy, qz, qw at the stamp; NaN: none |
//! | `meta.json` | | labels, topics, rate, units, counters, the bag |
//!
//! Quaternions are kept on one hemisphere along the run (q and -q are one orientation).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressStyle};
use tensegrity_denkf::arm;
use tensegrity_denkf::msg::geometry_msgs::PoseStamped;
use tensegrity_denkf::msg::sensor_msgs::Imu;
use tensegrity_denkf::msg::PressureCommand;
use tensegrity_denkf::node::{RosArgs, DEFAULT_NODE_NAME};
use tensegrity_denkf::pipeline::{pascal_factor, InputStage};

use super::bag_feed::{check_inputs, configure_from_bag, survey, OrderedFeed, Role};
use super::npy::write_npy;
use super::params_load::{load_params, LoadedParams};
use tensegrity_denkf::accuracy::{StampedPose, TruthAt, TruthTrack};

/// Writes the per-tick training arrays of bags.
#[derive(Debug, clap::Args)]
pub struct ExtractArgs {
    /// The bags (.mcap files or rosbag2 directories).
    #[arg(required = true)]
    pub bags: Vec<PathBuf>,
    /// Output directory; each bag gets `OUT/<bag stem>/`.
    #[arg(long)]
    pub out: PathBuf,
    /// ROS 2 params file (node `denkf`): topics, labels, rate, sync settings
    /// [default: launch_configs/arm_default.yaml].
    #[arg(long)]
    pub params_file: Option<PathBuf>,
    /// Take the IMU topics, labels and rate from each bag (its `/arm/imu/mount_NN` topics).
    #[arg(long)]
    pub from_bag: bool,
    /// The ground-truth topic (geometry_msgs/PoseStamped): what a real arm's MoCap gives.
    #[arg(long, default_value = arm::MOCAP_TOPIC)]
    pub truth_topic: String,
    /// Unit of the action arrays (`Pa`, `kPa`, `MPa` or `bar`); the manifest records it.
    #[arg(long, default_value = "kPa")]
    pub action_unit: String,
    /// ROS 2 arguments as for `denkf run`, after `--`: `-- --ros-args -p name:=value`.
    #[arg(last = true, value_name = "--ros-args ...")]
    pub ros_args: Vec<String>,
}

/// Per-tick rows of one bag.
#[derive(Default)]
struct Rows {
    stamp_ns: Vec<i64>,
    has_obs: Vec<u8>,
    obs: Vec<f32>,
    present: Vec<u8>,
    has_action: Vec<u8>,
    action: Vec<f32>,
}

impl Rows {
    /// The ticks due at `now`, one row each: the stage's observation, presence and action.
    fn take_ticks(&mut self, stage: &mut InputStage, now: i64, n_act: usize) {
        while let Some(due) = stage.take_due_tick(now) {
            self.stamp_ns.push(due.stamp_ns);
            self.has_obs.push(due.has_observation as u8);
            self.obs.extend(stage.obs().iter().map(|v| *v as f32));
            self.present
                .extend(stage.present().iter().map(|p| *p as u8));
            match stage.action() {
                Some(a) => {
                    self.has_action.push(1);
                    self.action.extend(a.iter().map(|v| *v as f32));
                }
                None => {
                    self.has_action.push(0);
                    self.action.extend(std::iter::repeat_n(0f32, n_act));
                }
            }
        }
    }

    /// The rows and the truth `state` [T, 7] as NumPy arrays in `dir`.
    fn write(&self, dir: &Path, state: &[f64], n_imu: usize, n_act: usize) -> anyhow::Result<()> {
        let t = self.stamp_ns.len();
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        write_npy(&dir.join("stamp_ns.npy"), &[t], &self.stamp_ns)?;
        write_npy(&dir.join("has_obs.npy"), &[t], &self.has_obs)?;
        write_npy(&dir.join("obs.npy"), &[t, 6 * n_imu], &self.obs)?;
        write_npy(&dir.join("present.npy"), &[t, n_imu], &self.present)?;
        write_npy(&dir.join("has_action.npy"), &[t], &self.has_action)?;
        write_npy(&dir.join("action.npy"), &[t, n_act], &self.action)?;
        write_npy(&dir.join("state.npy"), &[t, 7], state)?;
        Ok(())
    }
}

/// The truth at each tick of `stamps` ([T, 7]: position, quaternion kept in one hemisphere
/// along the run; NaN where none is near, the gaps as `accuracy::truth_max_gap_ns`) and the
/// ticks that have one.
fn truth_states(mut truth: Vec<StampedPose>, stamps: &[i64], rate_hz: f64) -> (Vec<f64>, usize) {
    let mut track = TruthTrack::new(tensegrity_denkf::accuracy::truth_max_gap_ns(rate_hz));
    truth.sort_by_key(|t| t.stamp_ns);
    truth.into_iter().for_each(|t| track.push(t));
    let mut state = Vec::with_capacity(stamps.len() * 7);
    let mut previous: Option<[f64; 4]> = None;
    let mut with_truth = 0usize;
    for &t in stamps {
        match track.at(t) {
            TruthAt::Pose(mut p) => {
                let reference = previous.unwrap_or([0.0, 0.0, 0.0, 1.0]);
                if (0..4).map(|k| p.q[k] * reference[k]).sum::<f64>() < 0.0 {
                    p.q.iter_mut().for_each(|v| *v = -*v);
                }
                previous = Some(p.q);
                state.extend(p.p.iter().chain(p.q.iter()));
                with_truth += 1;
            }
            _ => state.extend([f64::NAN; 7]),
        }
    }
    (state, with_truth)
}

pub fn run(args: ExtractArgs) -> anyhow::Result<()> {
    if pascal_factor(&args.action_unit).is_none() {
        bail!(
            "--action-unit {}: not one of Pa, kPa, MPa, bar",
            args.action_unit
        );
    }
    let ros = RosArgs::parse(&args.ros_args)?;
    let params_file = args
        .params_file
        .clone()
        .unwrap_or_else(|| PathBuf::from("launch_configs/arm_default.yaml"));
    let LoadedParams { params, .. } = load_params(&params_file, &ros, DEFAULT_NODE_NAME)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let bar = ProgressBar::new(args.bags.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("extract [{bar:40}] {pos}/{len} bags {msg} (eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let mut total = 0usize;
    for bag in &args.bags {
        bar.set_message(bag.display().to_string());
        let mut p = params.clone();
        let topics = survey(bag)?;
        if args.from_bag {
            configure_from_bag(&topics, &mut p)?;
        }
        check_inputs(bag, &topics, &p)?;
        if !topics.iter().any(|t| t.name == args.truth_topic) {
            bail!("{}: no ground truth on {}", bag.display(), args.truth_topic);
        }
        let stem = bag
            .file_stem()
            .and_then(|s| s.to_str())
            .with_context(|| format!("{}: no file name", bag.display()))?;
        let dir = args.out.join(stem);
        total += extract_one(bag, &dir, p, &args)?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    println!(
        "extract: {} bags, {total} ticks -> {}",
        args.bags.len(),
        args.out.display()
    );
    Ok(())
}

fn extract_one(
    bag: &Path,
    dir: &Path,
    params: tensegrity_denkf::params::DenkfParams,
    args: &ExtractArgs,
) -> anyhow::Result<usize> {
    let n_imu = params.inputs.imu_topics.len();
    let n_act = params.inputs.pressure_count;
    let units = vec![args.action_unit.clone(); n_act];
    let mut feed = OrderedFeed::open(bag, &params, Some(args.truth_topic.clone()))?;
    let meta_params = params.clone();
    let mut stage = InputStage::new(params, &units)?;
    let mut rows = Rows::default();
    let mut truth = Vec::new();
    let mut undecodable = 0u64;
    for item in feed.by_ref() {
        let (role, m) = item?;
        let now = m.log_time_ns as i64;
        rows.take_ticks(&mut stage, now, n_act);
        let decoded = match role {
            Role::Imu(i) => m.decode::<Imu>().map(|imu| {
                let _ = stage.push_imu(i, now, &imu);
            }),
            Role::Pressure => m.decode::<PressureCommand>().map(|c| {
                let _ = stage.push_pressure(now, &c);
            }),
            Role::SetPose | Role::Reset => Ok(()),
            Role::Truth => m.decode::<PoseStamped>().map(|p| {
                truth.push(StampedPose::from_pose(p.header.stamp.as_nanos(), &p.pose));
            }),
        };
        if decoded.is_err() {
            undecodable += 1;
        }
    }
    let t_count = rows.stamp_ns.len();
    let (state, with_truth) = truth_states(truth, &rows.stamp_ns, meta_params.schedule.rate_hz);
    rows.write(dir, &state, n_imu, n_act)?;
    let c = stage.counters();
    let meta = serde_json::json!({
        "bag": bag.display().to_string(),
        "rate_hz": meta_params.schedule.rate_hz,
        "imu_topics": meta_params.inputs.imu_topics,
        "imu_labels": meta_params.inputs.imu_labels,
        "pressure_topic": meta_params.inputs.pressure_topic,
        "truth_topic": args.truth_topic,
        "action_unit": args.action_unit,
        "ticks": t_count,
        "ticks_with_obs": rows.has_obs.iter().filter(|v| **v == 1).count(),
        "ticks_with_truth": with_truth,
        "sets": c.sets,
        "sync_dropped": c.sync_dropped,
        "superseded_sets": c.superseded_sets,
        "rejected": c.rejected_total(),
        "undecodable": undecodable,
    });
    std::fs::write(
        dir.join("meta.json"),
        serde_json::to_string_pretty(&meta)? + "\n",
    )
    .with_context(|| format!("writing {}", dir.display()))?;
    Ok(t_count)
}
