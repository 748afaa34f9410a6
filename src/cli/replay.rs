//! `denkf replay`: the estimator pipeline over a recorded bag, as fast as it goes.
//!
//! The bag's messages are fed in log-time order to the very [`Pipeline`] the live node runs,
//! ticking on bag time (log time) by the params' `step_on` rule (at `rate_hz` from the first
//! message, or at each set), before and after each message as the node does. Messages on
//! [`SET_POSE_TOPIC`] and [`RESET_TOPIC`] (where `denkf run --record` writes the node's
//! `~/set_pose` and `~/reset` calls) are replayed as those calls. The outputs go to a
//! rosbag2 MCAP bag; with ground truth in the bag the accuracy is printed (each estimate
//! against the truth interpolated at its stamp). The bag is streamed (memory stays flat over
//! long bags); a damaged bag is replayed up to the damage, then the command fails.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressStyle};
use tensegrity_denkf::bag::{BagSummary, BagWriter, BagWriterOptions};
use tensegrity_denkf::filter::FilterMode;
use tensegrity_denkf::msg::geometry_msgs::{PoseStamped, PoseWithCovarianceStamped};
use tensegrity_denkf::msg::sensor_msgs::Imu;
use tensegrity_denkf::msg::std_msgs::Empty;
use tensegrity_denkf::msg::PressureCommand;
use tensegrity_denkf::node::{InputLog, NodeSetup, RosArgs, DEFAULT_NODE_NAME};
use tensegrity_denkf::onnx::{
    choose_model_dir, is_model_dir, shared_environment, ChosenModel, Manifest, OnnxModels,
    MANIFEST_FILE, RATE_BANDS_FILE,
};
use tensegrity_denkf::outputs::{BagEstimates, EstimateTopics};
use tensegrity_denkf::params::DenkfParams;

use super::bag_feed::{
    check_inputs, configure_from_bag, survey, truth_topic, OrderedFeed, Role, TopicSurvey,
};
use super::latency::LatencyHistogram;
use super::params_load::{load_params, LoadedParams};
use super::replay_publish::{LivePublisher, PublishOptions, PublishSummary};
use tensegrity_denkf::accuracy::{Accuracy, Scorer, StampedPose};
use tensegrity_denkf::filter::FilterError;
use tensegrity_denkf::pipeline::{onnx_options, Input, Pipeline, PipelineCounters, StepOutput};

/// `set_pose` calls (`geometry_msgs/PoseWithCovarianceStamped`), replayed as such.
pub const SET_POSE_TOPIC: &str = tensegrity_denkf::node::RECORD_SET_POSE_TOPIC;
/// `reset` calls (`std_msgs/Empty`), replayed as such.
pub const RESET_TOPIC: &str = tensegrity_denkf::node::RECORD_RESET_TOPIC;

/// Replays a bag through the estimator pipeline and writes the estimates.
///
/// The model directory comes from the params file's `model_dir`; a relative one is looked up
/// against the params file's directory's parent (the repository root for `launch_configs/`),
/// then against the current directory. A rate-band set gives the model of the band holding
/// `schedule.rate_hz`.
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
    /// The ground-truth topic (geometry_msgs/PoseStamped) [default: /sim/tip_pose_true if the
    /// bag has it, else /mocap/tip_pose].
    #[arg(long)]
    pub truth_topic: Option<String>,
    /// Take the IMU topics, labels and rate from the bag (its `/arm/imu/mount_NN` topics), as
    /// for the simulator's data sets, instead of the params'.
    #[arg(long)]
    pub from_bag: bool,
    /// Write the figures (counters, speed, accuracy) as JSON to this file.
    #[arg(long)]
    pub summary_json: Option<PathBuf>,
    /// Write plots of the run to this directory (needs --out and the project's Python, set up
    /// by `scripts/setup.sh`): the trajectory with the ensemble's 2-sigma band against the
    /// ground truth, the error over time, the virtual force against the push windows.
    #[arg(long, requires = "out")]
    pub plots: Option<PathBuf>,
    /// Also play the replay onto DDS at the recorded rate, like `ros2 bag play --clock`: the
    /// bag's inputs and ground truth on their topics, the estimates on the node's, and
    /// `/clock` with the bag time (run beside it with `use_sim_time`).
    #[arg(long)]
    pub publish: bool,
    /// With --publish: playback speed (1 = the recorded rate).
    #[arg(long, default_value_t = 1.0, requires = "publish")]
    pub speed: f64,
    /// With --publish: seconds to wait after joining DDS, for discovery, before playing.
    #[arg(long, default_value_t = 1.0, requires = "publish")]
    pub delay: f64,
    /// ROS 2 arguments as for `denkf run`: `--ros-args -p name:=value --params-file FILE`
    /// (e.g. `-p schedule.rate_hz:=10 -p filter.estimator:=sensor_only`).
    #[arg(
        trailing_var_arg = true,
        allow_hyphen_values = true,
        value_name = "--ros-args ..."
    )]
    pub ros_args: Vec<String>,
}

/// A relative `model_dir`: the params file's directory's parent first, then the cwd. It is a
/// model directory or a rate-band set. (Shared with `denkf run`.)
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
        if is_model_dir(candidate) {
            return Ok(candidate.clone());
        }
    }
    bail!(
        "model_dir `{model_dir}`: no {MANIFEST_FILE} (a model) nor {RATE_BANDS_FILE} (a rate-band \
         set) in {}",
        tried
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(" nor ")
    )
}

/// The models the node runs: the model directory loaded (for a rate-band set, its band's at
/// `schedule.rate_hz`) and its modules.
pub(crate) struct LoadedModels {
    /// The directory loaded, and the band it was chosen from.
    pub chosen: ChosenModel,
    /// Its modules.
    pub models: OnnxModels,
}

impl LoadedModels {
    /// `name (dir)`, with the band of the set where there is one, for the logs and reports.
    pub fn describe(&self) -> String {
        let model = format!(
            "{} ({})",
            self.models.manifest().name,
            self.chosen.dir.display()
        );
        match &self.chosen.band {
            Some(band) => format!("{model}, {band}"),
            None => model,
        }
    }
}

/// The params' model directory resolved, its band chosen by `schedule.rate_hz` where it is a
/// rate-band set, and loaded with their ONNX options (shared with `denkf run`). Models trained
/// end to end through another filter than the params' estimator still run, with a warning:
/// their modules were fitted to that filter.
pub(crate) fn load_models(
    params: &DenkfParams,
    params_file: &Path,
) -> anyhow::Result<LoadedModels> {
    let model_dir = resolve_model_dir(&params.filter.model_dir, params_file)?;
    let chosen = choose_model_dir(&model_dir, params.schedule.rate_hz)
        .with_context(|| format!("choosing the model of {}", model_dir.display()))?;
    let (_, env) = shared_environment().context("loading ONNX Runtime")?;
    let models = OnnxModels::load(&chosen.dir, env, onnx_options(params))
        .with_context(|| format!("loading the models of {}", chosen.dir.display()))?;
    let estimator = params.filter.estimator;
    if let Some(trained) = models.manifest().training.trained_through {
        if trained != estimator {
            tracing::warn!(
                "{} was trained end to end through the {}; running it with filter.estimator {}",
                chosen.dir.display(),
                trained.name(),
                estimator.name()
            );
        }
    }
    Ok(LoadedModels { chosen, models })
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

struct Writer {
    bag: BagWriter,
    estimates: BagEstimates,
}

impl Writer {
    fn create(path: &Path, topics: &EstimateTopics) -> anyhow::Result<Self> {
        let mut bag = BagWriter::create(path, BagWriterOptions::default())
            .with_context(|| format!("creating {}", path.display()))?;
        let estimates = BagEstimates::add_to(&mut bag, topics)?;
        Ok(Self { bag, estimates })
    }

    fn write(&mut self, out: &StepOutput) -> anyhow::Result<()> {
        self.estimates.write(&mut self.bag, out)?;
        Ok(())
    }
}

/// Where a tick's output goes: the accuracy, the estimates bag, DDS.
struct Sinks {
    writer: Option<Writer>,
    scorer: Scorer,
    live: Option<LivePublisher>,
    latency: LatencyHistogram,
    /// When the pipeline was last handed work or gave an output: the next output's latency
    /// runs from there.
    mark: Instant,
}

impl Sinks {
    /// Where the estimates go: the `--out` bag, the scorer against the truth, and with
    /// `--publish` DDS.
    fn open(
        args: &ReplayArgs,
        setup: &NodeSetup,
        params: &DenkfParams,
        truth_topic: Option<&str>,
    ) -> anyhow::Result<Self> {
        let writer = match &args.out {
            Some(path) => Some(Writer::create(path, &EstimateTopics::of(setup))?),
            None => None,
        };
        let live = if args.publish {
            let options = PublishOptions {
                speed: args.speed,
                delay_s: args.delay,
            };
            Some(LivePublisher::start(setup, params, truth_topic, options)?)
        } else {
            None
        };
        let max_gap = tensegrity_denkf::accuracy::truth_max_gap_ns(params.schedule.rate_hz);
        Ok(Self {
            writer,
            scorer: Scorer::new(max_gap),
            live,
            latency: LatencyHistogram::default(),
            mark: Instant::now(),
        })
    }

    /// The ticks due at `now` ([`Pipeline::advance`]), each output taken by [`Self::take`].
    fn advance(
        &mut self,
        pipeline: &mut Pipeline<OnnxModels>,
        log: &mut InputLog,
        now: i64,
    ) -> anyhow::Result<()> {
        self.mark = Instant::now();
        pipeline.advance(now, &mut |out, error| self.take(log, out, error))
    }

    /// One input at `now` with the ticks due around it ([`Pipeline::handle`]), as the node
    /// hands it over; what it did is logged.
    fn handle(
        &mut self,
        pipeline: &mut Pipeline<OnnxModels>,
        log: &mut InputLog,
        now: i64,
        input: Input<'_>,
    ) -> anyhow::Result<()> {
        self.mark = Instant::now();
        let report = pipeline.handle(now, input, &mut |out, error| self.take(log, out, error))?;
        log.report(now, &report);
        Ok(())
    }

    /// One tick's output: timed, logged, scored, written and published.
    fn take(
        &mut self,
        log: &mut InputLog,
        out: StepOutput,
        error: Option<&FilterError>,
    ) -> anyhow::Result<()> {
        self.latency.record(self.mark.elapsed());
        if let Some(e) = error {
            log.filter_error(out.stamp_ns, e);
        }
        if let Some(m) = &out.messages {
            let pose = StampedPose::from_pose(out.stamp_ns, &m.pose.pose.pose);
            self.scorer.estimate(pose);
        }
        if let Some(w) = &mut self.writer {
            w.write(&out)?;
        }
        if let Some(live) = &mut self.live {
            live.estimates(out);
        }
        self.mark = Instant::now();
        Ok(())
    }
}

/// The figures of a replay, as `--summary-json` writes them.
#[derive(Debug, serde::Serialize)]
struct Summary<'a> {
    bag: String,
    model: &'a str,
    model_dir: String,
    /// The rate-band set `model_dir` was chosen from, if any.
    model_set: Option<&'a str>,
    model_set_dir: Option<String>,
    estimator: &'static str,
    rate_hz: f64,
    imu_labels: &'a [u8],
    seed: u64,
    ticks: u64,
    steps: u64,
    initialised: u64,
    updated: u64,
    predicted_only: u64,
    sensor_timeouts: u64,
    observation_refused: u64,
    waiting: u64,
    filter_errors: u64,
    ensemble_dropped: u64,
    sets: u64,
    partial_observations: u64,
    sync_dropped: u64,
    rejected: u64,
    undecodable: u64,
    out_of_order: u64,
    wall_s: f64,
    steps_per_s: f64,
    step_latency_mean_ms: f64,
    step_latency_p50_ms: f64,
    step_latency_p99_ms: f64,
    step_latency_max_ms: f64,
    steps_over_10_ms: u64,
    truth_topic: Option<&'a str>,
    matched: u64,
    unmatched: u64,
    pos_mae_mm: Option<f64>,
    pos_rmse_mm: Option<f64>,
    rot_mae_rad: Option<f64>,
    rot_rmse_rad: Option<f64>,
    damaged: Option<String>,
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

pub fn run(args: ReplayArgs) -> anyhow::Result<()> {
    let ros = RosArgs::parse(&args.ros_args)?;
    let (params, params_file, topics) = replay_params(&args, &ros)?;
    let loaded = load_models(&params, &params_file)?;
    let untrained = untrained(loaded.models.manifest());
    let model_name = loaded.models.manifest().name.clone();
    let model = loaded.describe();
    let LoadedModels { chosen, models } = loaded;
    let (rate_hz, seed, estimator) = (
        params.schedule.rate_hz,
        params.filter.seed,
        params.filter.estimator,
    );
    let step_on = params.schedule.step_on;
    let imu_labels = params.inputs.imu_labels.clone();
    let sync_topics = params.sync_topics();
    check_inputs(&args.bag, &topics, &params)?;
    let truth_topic = truth_topic(&topics, args.truth_topic.as_deref());
    let mut feed = OrderedFeed::open(&args.bag, &params, truth_topic.clone())?
        .with_calls(SET_POSE_TOPIC, RESET_TOPIC);
    // The node's wiring: the estimates go out under its resolved and remapped names.
    let setup = NodeSetup::new(&params, &ros, DEFAULT_NODE_NAME, &model);
    let mut sinks = Sinks::open(&args, &setup, &params, truth_topic.as_deref())?;
    let mut pipeline = Pipeline::new(params, models).context("building the pipeline")?;
    let mut log = InputLog::new(sync_topics.clone());
    let fed = replay_messages(&mut feed, &mut pipeline, &mut sinks, &mut log)?;
    let Sinks {
        writer,
        mut scorer,
        live,
        latency,
        ..
    } = sinks;
    let written = match writer {
        Some(w) => Some(w.bag.finish()?),
        None => None,
    };
    let report = Report {
        bag: &args.bag,
        model_name: &model_name,
        model: &model,
        chosen: &chosen,
        untrained,
        estimator,
        rate_hz,
        step_on: step_on.name(),
        seed,
        imu_labels: &imu_labels,
        sync_topics: &sync_topics,
        counters: *pipeline.counters(),
        out_of_order: feed.out_of_order,
        accuracy: scorer.finish(),
        unmatched: scorer.unmatched,
        truth_topic: truth_topic.as_deref(),
        latency,
        written,
        published: live.map(LivePublisher::finish),
        fed,
    };
    report.print();
    write_report(&args, report)
}

/// The params of a replay: the file (or the default), `--ros-args`, `--seed`, and with
/// `--from-bag` the bag's IMU topics, labels and rate; the file's path and the bag's topics.
fn replay_params(
    args: &ReplayArgs,
    ros: &RosArgs,
) -> anyhow::Result<(DenkfParams, PathBuf, Vec<TopicSurvey>)> {
    let params_file = args
        .params_file
        .clone()
        .unwrap_or_else(|| PathBuf::from("launch_configs/arm_default.yaml"));
    let LoadedParams { mut params, .. } = load_params(&params_file, ros, DEFAULT_NODE_NAME)?;
    if let Some(seed) = args.seed {
        params.filter.seed = seed;
    }
    let topics = survey(&args.bag)?;
    if args.from_bag {
        configure_from_bag(&topics, &mut params)?;
    }
    Ok((params, params_file, topics))
}

/// After the summary: the plots, the summary JSON, and the error for a damaged bag.
fn write_report(args: &ReplayArgs, report: Report<'_>) -> anyhow::Result<()> {
    if let (Some(dir), Some(s)) = (&args.plots, &report.written) {
        if report.fed.damaged.is_none() {
            super::plots::plot_estimates(&s.path, &args.bag, dir)?;
        }
    }
    if let Some(path) = &args.summary_json {
        let text = serde_json::to_string_pretty(&report.summary())?;
        std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(why) = report.fed.damaged {
        bail!(
            "{why} (the {} messages before the damage were replayed)",
            report.fed.used
        );
    }
    Ok(())
}

/// What feeding the bag to the pipeline did.
struct Fed {
    /// Messages read from the bag (inputs, calls and truth).
    used: u64,
    decode_errors: u64,
    /// Why the bag stopped early, if it did.
    damaged: Option<String>,
    wall: Duration,
}

/// Every message of the bag in log-time order into the pipeline, as the node's loop hands them
/// over: the ticks due before each, then the input; truth to the scorer. Stops at damage.
fn replay_messages(
    feed: &mut OrderedFeed,
    pipeline: &mut Pipeline<OnnxModels>,
    sinks: &mut Sinks,
    log: &mut InputLog,
) -> anyhow::Result<Fed> {
    let bar = ProgressBar::new_spinner();
    bar.set_style(
        ProgressStyle::with_template("replay {spinner} {pos} msgs ({per_sec}) {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    let (mut used, mut decode_errors, mut damaged) = (0u64, 0u64, None);
    let started = Instant::now();
    for item in feed.by_ref() {
        let (role, m) = match item {
            Ok(x) => x,
            Err(e) => {
                damaged = Some(format!("{e:#}"));
                break;
            }
        };
        used += 1;
        let now = m.log_time_ns as i64;
        if let Some(live) = &mut sinks.live {
            live.advance_to(now);
        }
        // The ticks due before the message, whatever it is, as the node's clock would.
        sinks.advance(pipeline, log, now)?;
        let decoded = match role {
            Role::Imu(i) => m.decode::<Imu>().map(|imu| {
                if let Some(l) = &mut sinks.live {
                    l.imu(i, &imu);
                }
                sinks.handle(pipeline, log, now, Input::Imu(i, &imu))
            }),
            Role::Pressure => m.decode::<PressureCommand>().map(|c| {
                if let Some(l) = &mut sinks.live {
                    l.pressure(&c);
                }
                sinks.handle(pipeline, log, now, Input::Pressure(&c))
            }),
            Role::SetPose => m
                .decode::<PoseWithCovarianceStamped>()
                .map(|pose| sinks.handle(pipeline, log, now, Input::SetPose(&pose))),
            Role::Reset => m
                .decode::<Empty>()
                .map(|_| sinks.handle(pipeline, log, now, Input::Reset)),
            Role::Truth => m.decode::<PoseStamped>().map(|p| {
                if let Some(l) = &mut sinks.live {
                    l.truth(&p);
                }
                let stamp_ns = p.header.stamp.as_nanos();
                sinks
                    .scorer
                    .truth(StampedPose::from_pose(stamp_ns, &p.pose));
                Ok(())
            }),
        };
        match decoded {
            Ok(written) => written?,
            Err(e) => {
                decode_errors += 1;
                tracing::warn!(topic = %m.topic.name, error = %e, "undecodable message skipped");
            }
        }
        if used % 512 == 0 {
            bar.set_position(used);
        }
    }
    bar.finish_and_clear();
    Ok(Fed {
        used,
        decode_errors,
        damaged,
        wall: started.elapsed(),
    })
}

/// A finished replay's figures: printed, and written by `--summary-json`.
struct Report<'a> {
    bag: &'a Path,
    model_name: &'a str,
    /// [`LoadedModels::describe`].
    model: &'a str,
    chosen: &'a ChosenModel,
    untrained: bool,
    estimator: FilterMode,
    rate_hz: f64,
    step_on: &'static str,
    seed: u64,
    imu_labels: &'a [u8],
    sync_topics: &'a [String],
    counters: PipelineCounters,
    out_of_order: u64,
    accuracy: Accuracy,
    unmatched: u64,
    truth_topic: Option<&'a str>,
    latency: LatencyHistogram,
    written: Option<BagSummary>,
    published: Option<PublishSummary>,
    fed: Fed,
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

impl Report<'_> {
    fn wall_s(&self) -> f64 {
        self.fed.wall.as_secs_f64().max(1e-9)
    }

    fn mean_latency_ms(&self) -> f64 {
        if self.latency.count() > 0 {
            ms(self.latency.sum()) / self.latency.count() as f64
        } else {
            0.0
        }
    }

    fn print(&self) {
        let c = &self.counters;
        println!(
            "replay: {} ({} messages used)",
            self.bag.display(),
            self.fed.used
        );
        println!("models: {}", self.model);
        if self.untrained {
            println!(
                "WARNING: the manifest says these models are untrained (random weights): the \
                 estimates and the accuracy below mean nothing"
            );
        }
        if self.estimator != FilterMode::Denkf {
            println!(
                "estimator: {} (a baseline, not the filter)",
                self.estimator.name()
            );
        }
        println!("rate_hz: {}  step_on: {}", self.rate_hz, self.step_on);
        println!("ticks: {}", c.ticks);
        println!("steps: {}", c.steps());
        super::counters_report::print_step_counters(c);
        for (name, ic) in self.sync_topics.iter().zip(c.inputs()) {
            println!(
                "  {name:<28} {:>6} msgs {:>7.2} Hz  rejected {}",
                ic.received,
                ic.rate_hz(),
                ic.rejected_total()
            );
        }
        if self.fed.decode_errors > 0 {
            println!("undecodable messages: {}", self.fed.decode_errors);
        }
        if self.out_of_order > 0 {
            println!(
                "messages out of log-time order beyond the reorder window: {}",
                self.out_of_order
            );
        }
        let secs = self.wall_s();
        println!(
            "wall: {:.3} s  steps/s: {:.1}  step latency: mean {:.3} ms, p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms",
            secs,
            c.steps() as f64 / secs,
            self.mean_latency_ms(),
            ms(self.latency.quantile(0.5)),
            ms(self.latency.quantile(0.99)),
            ms(self.latency.max())
        );
        let a = &self.accuracy;
        match (self.truth_topic, a.matched) {
            (Some(topic), 1..) => println!(
                "accuracy vs {topic} ({} matched, {} without truth around them): position MAE {:.2} mm RMSE {:.2} mm, orientation MAE {:.4} rad RMSE {:.4} rad",
                a.matched, self.unmatched, a.pos_mae_mm(), a.pos_rmse_mm(), a.rot_mae(), a.rot_rmse()
            ),
            (Some(topic), 0) => println!("accuracy: no estimate within the span of {topic}"),
            (None, _) => println!("accuracy: no ground truth in the bag"),
        }
        match &self.written {
            Some(s) => println!(
                "estimates: {} ({} messages)",
                s.path.display(),
                s.message_count
            ),
            None => println!("estimates: not written (no --out)"),
        }
        if let Some(p) = &self.published {
            super::replay_publish::print_summary(p);
        }
    }

    fn summary(&self) -> Summary<'_> {
        let c = &self.counters;
        let a = &self.accuracy;
        let secs = self.wall_s();
        Summary {
            bag: self.bag.display().to_string(),
            model: self.model_name,
            model_dir: self.chosen.dir.display().to_string(),
            model_set: self.chosen.band.as_ref().map(|b| b.set_name.as_str()),
            model_set_dir: self
                .chosen
                .band
                .as_ref()
                .map(|b| b.set_dir.display().to_string()),
            estimator: self.estimator.name(),
            rate_hz: self.rate_hz,
            imu_labels: self.imu_labels,
            seed: self.seed,
            ticks: c.ticks,
            steps: c.steps(),
            initialised: c.initialised,
            updated: c.updated,
            predicted_only: c.predicted_only,
            sensor_timeouts: c.timeouts,
            observation_refused: c.observation_refused,
            waiting: c.waiting,
            filter_errors: c.filter_errors,
            ensemble_dropped: c.ensemble_dropped,
            sets: c.sets,
            partial_observations: c.partial_observations,
            sync_dropped: c.sync_dropped,
            rejected: c.rejected_total(),
            undecodable: self.fed.decode_errors,
            out_of_order: self.out_of_order,
            wall_s: secs,
            steps_per_s: c.steps() as f64 / secs,
            step_latency_mean_ms: self.mean_latency_ms(),
            step_latency_p50_ms: ms(self.latency.quantile(0.5)),
            step_latency_p99_ms: ms(self.latency.quantile(0.99)),
            step_latency_max_ms: ms(self.latency.max()),
            steps_over_10_ms: self.latency.over(Duration::from_millis(10)),
            truth_topic: self.truth_topic,
            matched: a.matched,
            unmatched: self.unmatched,
            pos_mae_mm: finite(a.pos_mae_mm()),
            pos_rmse_mm: finite(a.pos_rmse_mm()),
            rot_mae_rad: finite(a.rot_mae()),
            rot_rmse_rad: finite(a.rot_rmse()),
            damaged: self.fed.damaged.clone(),
        }
    }
}
