//! `denkf replay`: the estimator pipeline over a recorded bag, as fast as it goes.
//!
//! The bag's messages are fed in log-time order to the very [`Pipeline`] the live node runs,
//! ticking on bag time (log time) by the params' `step_on` rule (at `rate_hz` from the first
//! message, or at each set), before and after each message as the node does. Messages on
//! [`SET_POSE_TOPIC`] and [`RESET_TOPIC`] (where `denkf run --record` writes the node's
//! `~/set_pose` and `~/reset` calls) are replayed as those calls. The outputs go to a rosbag2
//! MCAP bag; with ground truth in the bag the accuracy is printed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressStyle};
use tensegrity_denkf::arm;
use tensegrity_denkf::bag::{
    BagMessage, BagReader, BagWriter, BagWriterOptions, QosProfile, TopicId,
};
use tensegrity_denkf::msg::geometry_msgs::{PoseStamped, PoseWithCovarianceStamped};
use tensegrity_denkf::msg::sensor_msgs::Imu;
use tensegrity_denkf::msg::std_msgs::Empty;
use tensegrity_denkf::msg::tf2_msgs::TFMessage;
use tensegrity_denkf::msg::{EnsembleState, PressureCommand, VirtualForce};
use tensegrity_denkf::onnx::{shared_environment, Manifest, OnnxModels, MANIFEST_FILE};
use tensegrity_denkf::params::DenkfParams;
use tensegrity_denkf::pipeline::{onnx_options, Pipeline, RejectReason, StepOutput, TickOutcome};

/// Output topics.
pub const POSE_TOPIC: &str = "/denkf/pose";
/// The ensemble (mean, covariance, members).
pub const ENSEMBLE_TOPIC: &str = "/denkf/ensemble";
/// The virtual force.
pub const VIRTUAL_FORCE_TOPIC: &str = "/denkf/virtual_force";
/// The base -> tip transform.
pub const TF_TOPIC: &str = "/tf";
/// `set_pose` calls (`geometry_msgs/PoseWithCovarianceStamped`), replayed as such.
pub const SET_POSE_TOPIC: &str = tensegrity_denkf::node::RECORD_SET_POSE_TOPIC;
/// `reset` calls (`std_msgs/Empty`), replayed as such.
pub const RESET_TOPIC: &str = tensegrity_denkf::node::RECORD_RESET_TOPIC;

/// Replays a bag through the estimator pipeline and writes the estimates.
///
/// The model directory comes from the params file's `model_dir`; a relative one is looked up
/// against the params file's directory's parent (the repository root for `launch_configs/`),
/// then against the current directory.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The bag: a .mcap file or a rosbag2 directory.
    pub bag: PathBuf,
    /// ROS 2 params file (node `denkf`) [default: launch_configs/arm_default.yaml].
    #[arg(long)]
    pub params_file: Option<PathBuf>,
    /// Where to write the estimates (a .mcap file, or a rosbag2 directory); none: not written.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Override the params' `seed`.
    #[arg(long)]
    pub seed: Option<u64>,
}

/// A relative `model_dir`: the params file's directory's parent first, then the cwd.
/// (Shared with `denkf run`.)
pub(crate) fn resolve_model_dir(model_dir: &str, params_file: &Path) -> anyhow::Result<PathBuf> {
    let dir = Path::new(model_dir);
    if dir.is_absolute() {
        return Ok(dir.to_path_buf());
    }
    let mut tried = Vec::new();
    if let Some(root) = params_file.parent().and_then(Path::parent) {
        tried.push(root.join(dir));
    }
    tried.push(dir.to_path_buf());
    for candidate in &tried {
        if candidate.join(MANIFEST_FILE).is_file() {
            return Ok(candidate.clone());
        }
    }
    bail!(
        "model_dir `{model_dir}`: no {MANIFEST_FILE} in {}",
        tried
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(" nor ")
    )
}

/// Whether the manifest says the weights are not trained (random test models).
fn untrained(m: &Manifest) -> bool {
    let note = m
        .training
        .metrics
        .get("note")
        .and_then(|n| n.as_str())
        .unwrap_or_default();
    m.training.epochs == Some(0)
        || note.contains("untrained")
        || m.training.data.trim_start().starts_with("none")
}

/// A ground-truth or estimated pose: stamp, position (m), quaternion (x, y, z, w).
#[derive(Debug, Clone, Copy)]
struct StampedPose {
    stamp_ns: i64,
    p: [f64; 3],
    q: [f64; 4],
}

struct Writer {
    bag: BagWriter,
    pose: TopicId,
    ensemble: TopicId,
    virtual_force: TopicId,
    tf: Option<TopicId>,
}

impl Writer {
    fn create(path: &Path, tf: bool) -> anyhow::Result<Self> {
        let mut bag = BagWriter::create(path, BagWriterOptions::default())
            .with_context(|| format!("creating {}", path.display()))?;
        let q = QosProfile::reliable(10);
        Ok(Self {
            pose: bag.add_topic::<PoseWithCovarianceStamped>(POSE_TOPIC, &q)?,
            ensemble: bag.add_topic::<EnsembleState>(ENSEMBLE_TOPIC, &q)?,
            virtual_force: bag.add_topic::<VirtualForce>(VIRTUAL_FORCE_TOPIC, &q)?,
            tf: if tf {
                Some(bag.add_topic::<TFMessage>(TF_TOPIC, &QosProfile::reliable(100))?)
            } else {
                None
            },
            bag,
        })
    }

    fn write(&mut self, out: &StepOutput) -> anyhow::Result<()> {
        let Some(m) = &out.messages else {
            return Ok(());
        };
        let t = out.stamp_ns.max(0) as u64;
        self.bag.write(self.pose, t, t, &m.pose)?;
        self.bag.write(self.ensemble, t, t, &m.ensemble)?;
        self.bag.write(self.virtual_force, t, t, &m.virtual_force)?;
        if let (Some(topic), Some(tf)) = (self.tf, &m.tf) {
            let msg = TFMessage {
                transforms: vec![tf.clone()],
            };
            self.bag.write(topic, t, t, &msg)?;
        }
        Ok(())
    }
}

/// Errors (m and rad) of the estimates against the nearest ground truth within `tolerance_ns`.
struct Accuracy {
    matched: usize,
    pos_mae_mm: f64,
    pos_rmse_mm: f64,
    rot_mae: f64,
    rot_rmse: f64,
}

fn accuracy(est: &[StampedPose], truth: &[StampedPose], tolerance_ns: i64) -> Option<Accuracy> {
    let (mut n, mut pa, mut p2, mut ra, mut r2) = (0usize, 0.0, 0.0, 0.0, 0.0);
    for e in est {
        let i = truth.partition_point(|t| t.stamp_ns < e.stamp_ns);
        let nearest = [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter_map(|k| truth.get(k))
            .min_by_key(|t| (t.stamp_ns - e.stamp_ns).abs());
        let Some(t) = nearest.filter(|t| (t.stamp_ns - e.stamp_ns).abs() <= tolerance_ns) else {
            continue;
        };
        let d = (0..3)
            .map(|k| (e.p[k] - t.p[k]).powi(2))
            .sum::<f64>()
            .sqrt()
            * 1e3;
        let dot = (0..4).map(|k| e.q[k] * t.q[k]).sum::<f64>().abs().min(1.0);
        let angle = 2.0 * dot.acos();
        n += 1;
        pa += d;
        p2 += d * d;
        ra += angle;
        r2 += angle * angle;
    }
    (n > 0).then(|| {
        let k = n as f64;
        Accuracy {
            matched: n,
            pos_mae_mm: pa / k,
            pos_rmse_mm: (p2 / k).sqrt(),
            rot_mae: ra / k,
            rot_rmse: (r2 / k).sqrt(),
        }
    })
}

/// What one bag message is to the pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    Imu(usize),
    Pressure,
    /// Index into the ground-truth topics, in order of preference.
    Truth(usize),
    /// A `set_pose` call.
    SetPose,
    /// A `reset` call.
    Reset,
}

pub fn run(args: ReplayArgs) -> anyhow::Result<()> {
    let params_file = args
        .params_file
        .clone()
        .unwrap_or_else(|| PathBuf::from("launch_configs/arm_default.yaml"));
    let text = std::fs::read_to_string(&params_file)
        .with_context(|| format!("reading {}", params_file.display()))?;
    let mut params = DenkfParams::from_params_file(&text, "denkf")
        .with_context(|| params_file.display().to_string())?;
    if let Some(seed) = args.seed {
        params.seed = seed;
    }
    let model_dir = resolve_model_dir(&params.model_dir, &params_file)?;
    let (_, env) = shared_environment().context("loading ONNX Runtime")?;
    let models = OnnxModels::load(&model_dir, env, onnx_options(&params))
        .with_context(|| format!("loading the models of {}", model_dir.display()))?;
    let untrained = untrained(models.manifest());
    let model_name = models.manifest().name.clone();
    let rate_hz = params.rate_hz;
    let step_on = params.step_on;
    let publish_tf = params.publish_tf;
    let imu_topics = params.imu_topics.clone();
    let pressure_topic = params.pressure_topic.clone();
    let mut pipeline = Pipeline::new(params, models).context("building the pipeline")?;

    // The messages the pipeline and the metrics need, in log-time order.
    let reader = BagReader::open(&args.bag)?;
    let truth_topics = [arm::SIM_TIP_TRUE_TOPIC, arm::MOCAP_TOPIC];
    let role = |name: &str| -> Option<Role> {
        if let Some(i) = imu_topics.iter().position(|t| t == name) {
            Some(Role::Imu(i))
        } else if name == pressure_topic {
            Some(Role::Pressure)
        } else if name == SET_POSE_TOPIC {
            Some(Role::SetPose)
        } else if name == RESET_TOPIC {
            Some(Role::Reset)
        } else {
            truth_topics
                .iter()
                .position(|t| *t == name)
                .map(Role::Truth)
        }
    };
    let mut messages: Vec<(Role, BagMessage)> = Vec::new();
    for item in reader {
        let m = item.with_context(|| format!("reading {}", args.bag.display()))?;
        if let Some(r) = role(&m.topic.name) {
            messages.push((r, m));
        }
    }
    // Ground truth: the simulator's exact pose, else the MoCap pose.
    let truth_index =
        (0..truth_topics.len()).find(|k| messages.iter().any(|(r, _)| *r == Role::Truth(*k)));
    let truth_topic = truth_index.map(|k| truth_topics[k]);
    messages.retain(|(r, _)| !matches!(r, Role::Truth(k) if Some(*k) != truth_index));
    messages.sort_by_key(|(_, m)| m.log_time_ns);
    for (i, t) in imu_topics.iter().chain([&pressure_topic]).enumerate() {
        let wanted = if i < imu_topics.len() {
            Role::Imu(i)
        } else {
            Role::Pressure
        };
        if !messages.iter().any(|(r, _)| *r == wanted) {
            tracing::warn!(topic = %t, "no message on this topic in the bag");
        }
    }

    let mut writer = match &args.out {
        Some(path) => Some(Writer::create(path, publish_tf)?),
        None => None,
    };
    let bar = ProgressBar::new(messages.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("replay [{bar:40}] {pos}/{len} msgs ({per_sec}, eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let mut truth = Vec::new();
    let mut estimates = Vec::new();
    let mut decode_errors = 0u64;
    let mut logged: BTreeMap<(usize, RejectReason), ()> = BTreeMap::new();
    let mut step_time = Duration::ZERO;
    let started = Instant::now();

    let mut handle = |out: StepOutput, writer: &mut Option<Writer>| -> anyhow::Result<()> {
        if let Some(m) = &out.messages {
            let p = &m.pose.pose.pose;
            estimates.push(StampedPose {
                stamp_ns: out.stamp_ns,
                p: [p.position.x, p.position.y, p.position.z],
                q: [
                    p.orientation.x,
                    p.orientation.y,
                    p.orientation.z,
                    p.orientation.w,
                ],
            });
        }
        if let Some(w) = writer {
            w.write(&out)?;
        }
        Ok(())
    };

    // The ticks due at `now`, as the node performs them.
    let mut tick_all = |pipeline: &mut Pipeline<OnnxModels>,
                        now: i64,
                        writer: &mut Option<Writer>|
     -> anyhow::Result<()> {
        loop {
            let t = Instant::now();
            let Some(out) = pipeline.tick(now) else { break };
            step_time += t.elapsed();
            if out.outcome == TickOutcome::FilterError {
                if let Some(e) = pipeline.last_filter_error() {
                    tracing::warn!(error = %e, stamp_ns = out.stamp_ns, "filter step failed; the next set re-initialises");
                }
            }
            handle(out, writer)?;
        }
        Ok(())
    };

    for (k, (role, m)) in messages.iter().enumerate() {
        let now = m.log_time_ns as i64;
        tick_all(&mut pipeline, now, &mut writer)?;
        let result = match role {
            Role::Imu(i) => m
                .decode::<Imu>()
                .map(|imu| pipeline.push_imu(*i, now, &imu)),
            Role::Pressure => m
                .decode::<PressureCommand>()
                .map(|c| pipeline.push_pressure(now, &c)),
            Role::Truth(_) => m.decode::<PoseStamped>().map(|p| {
                let (o, q) = (&p.pose.position, &p.pose.orientation);
                truth.push(StampedPose {
                    stamp_ns: p.header.stamp.as_nanos(),
                    p: [o.x, o.y, o.z],
                    q: [q.x, q.y, q.z, q.w],
                });
                Ok(())
            }),
            Role::SetPose => m.decode::<PoseWithCovarianceStamped>().map(|pose| {
                if let Err(e) = pipeline.set_pose(now, &pose) {
                    tracing::warn!(log_time_ns = m.log_time_ns, "set_pose refused: {e}");
                }
                Ok(())
            }),
            Role::Reset => m.decode::<Empty>().map(|_| {
                pipeline.reset();
                Ok(())
            }),
        };
        match result {
            Err(e) => {
                decode_errors += 1;
                tracing::warn!(error = %e, "undecodable message skipped");
            }
            Ok(Err(why)) => {
                let input = match role {
                    Role::Imu(i) => *i,
                    _ => imu_topics.len(),
                };
                // The first rejection per input and reason is a warning, the rest debug.
                if logged.insert((input, why.reason()), ()).is_none() {
                    tracing::warn!(topic = %m.topic.name, log_time_ns = m.log_time_ns, %why, "message rejected (further ones of this kind: RUST_LOG=debug)");
                } else {
                    tracing::debug!(topic = %m.topic.name, log_time_ns = m.log_time_ns, %why, "message rejected");
                }
            }
            Ok(Ok(())) => {}
        }
        tick_all(&mut pipeline, now, &mut writer)?;
        if k % 512 == 0 {
            bar.set_position(k as u64);
        }
    }
    bar.finish_and_clear();
    let wall = started.elapsed();
    let summary = match writer {
        Some(w) => Some(w.bag.finish()?),
        None => None,
    };

    let c = *pipeline.counters();
    println!(
        "replay: {} ({} messages)",
        args.bag.display(),
        messages.len()
    );
    println!("models: {model_name} ({})", model_dir.display());
    if untrained {
        println!(
            "WARNING: the manifest says these models are untrained (random weights): the \
             estimates and the accuracy below mean nothing"
        );
    }
    println!("rate_hz: {rate_hz}  step_on: {}", step_on.name());
    println!("ticks: {}", c.ticks);
    println!("steps: {}", c.steps());
    super::counters_report::print_step_counters(&c);
    for (name, ic) in imu_topics.iter().chain([&pressure_topic]).zip(c.inputs()) {
        println!(
            "  {name:<28} {:>6} msgs {:>7.2} Hz  rejected {}",
            ic.received,
            ic.rate_hz(),
            ic.rejected_total()
        );
    }
    if decode_errors > 0 {
        println!("undecodable messages: {decode_errors}");
    }
    let secs = wall.as_secs_f64().max(1e-9);
    println!(
        "wall: {:.3} s  steps/s: {:.1}  mean step latency: {:.3} ms",
        secs,
        c.steps() as f64 / secs,
        if c.ticks > 0 {
            step_time.as_secs_f64() * 1e3 / c.ticks as f64
        } else {
            0.0
        }
    );
    match (truth_topic, accuracy(&estimates, &truth, (0.5e9 / rate_hz) as i64)) {
        (Some(topic), Some(a)) => println!(
            "accuracy vs {topic} ({} matched): position MAE {:.2} mm RMSE {:.2} mm, orientation MAE {:.4} rad RMSE {:.4} rad",
            a.matched, a.pos_mae_mm, a.pos_rmse_mm, a.rot_mae, a.rot_rmse
        ),
        (Some(topic), None) => println!("accuracy: no estimate within half a period of {topic}"),
        (None, _) => println!("accuracy: no ground truth in the bag"),
    }
    match summary {
        Some(s) => println!(
            "estimates: {} ({} messages)",
            s.path.display(),
            s.message_count
        ),
        None => println!("estimates: not written (no --out)"),
    }
    Ok(())
}
