//! `denkf sim` and `denkf datasets`: recordings of the simulated arm as rosbag2 MCAP bags.

use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressStyle};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use tensegrity_denkf::arm;
use tensegrity_denkf::bag::{BagCompression, BagSummary, BagWriter, BagWriterOptions, TopicId};
use tensegrity_denkf::msg::geometry_msgs::{PoseStamped, WrenchStamped};
use tensegrity_denkf::msg::sensor_msgs::Imu;
use tensegrity_denkf::msg::PressureCommand;
use tensegrity_denkf::qos::QosProfile;
use tensegrity_denkf::recording::{ArmMessage, ArmTraffic};
use tensegrity_denkf::sim::{
    FaultConfig, FaultKind, Placement, PushConfig, RobotSpec, ScriptedPush, SimConfig, Simulator,
    PAPER_PLACEMENTS,
};

#[path = "sim_publish.rs"]
mod sim_publish;

/// Simulate the arm and record a rosbag2 MCAP bag with the real robot's topics
/// (5 IMUs, pressures, MoCap) plus ground truth (/sim/tip_pose_true, /sim/push_wrench).
#[derive(Debug, clap::Args)]
pub struct SimArgs {
    /// Output bag: a path ending in .mcap gives one file, any other a rosbag2 directory.
    #[arg(long, required_unless_present = "publish")]
    pub out: Option<PathBuf>,
    /// Simulated duration in seconds.
    #[arg(long, default_value_t = 60.0)]
    pub duration: f64,
    /// Output (sampling) rate in Hz; the paper uses 5, 10, 30 and 50.
    #[arg(long, default_value_t = 50.0)]
    pub rate: f64,
    /// IMU placement Z: the mount labels (1..20), one per layer typically.
    #[arg(long, value_delimiter = ',', conflicts_with_all = ["placement", "all_mounts"])]
    pub imu_locations: Option<Vec<u8>>,
    /// IMU placement as the paper's D1..D10 (a number 1..10).
    #[arg(long, conflicts_with = "all_mounts")]
    pub placement: Option<usize>,
    /// Record all 20 IMU mounts.
    #[arg(long)]
    pub all_mounts: bool,
    /// Seed of the run: motions, pushes, noise, faults.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Seed of the robot's build variation; default: the arm the shipped models are trained for.
    #[arg(long)]
    pub robot: Option<u64>,
    /// Random external pushes (human contact), with ground truth on /sim/push_wrench.
    #[arg(long)]
    pub pushes: bool,
    /// A scripted push START_S:DURATION_S:FX,FY,FZ (newtons, base frame); repeatable.
    #[arg(long = "push-at", value_parser = parse_push)]
    pub push_at: Vec<ScriptedPush>,
    /// Internal physics rate in Hz (at least 500).
    #[arg(long, default_value_t = 500)]
    pub internal_rate: u32,
    /// Ideal IMUs: no noise, bias, scale, misalignment or quantisation.
    #[arg(long)]
    pub ideal_imus: bool,
    /// IMU fault LABEL:START_S:END_S, the IMU silent in the window; repeatable.
    #[arg(long, value_parser = parse_window)]
    pub silent: Vec<(u8, f64, f64)>,
    /// IMU fault LABEL:START_S:END_S, values stuck in the window; repeatable.
    #[arg(long, value_parser = parse_window)]
    pub stuck: Vec<(u8, f64, f64)>,
    /// IMU fault LABEL:START_S:END_S, NaN values in the window; repeatable.
    #[arg(long, value_parser = parse_window)]
    pub nan: Vec<(u8, f64, f64)>,
    /// IMU fault LABEL:START_S:END_S:DELAY_S, messages delivered late; repeatable.
    #[arg(long, value_parser = parse_late)]
    pub late: Vec<(u8, f64, f64, f64)>,
    /// IMU stamp jitter, standard deviation in milliseconds (drivers stamp at reception).
    #[arg(long, default_value_t = 0.5)]
    pub jitter_ms: f64,
    /// IMU clock offset LABEL=MILLISECONDS; repeatable.
    #[arg(long, value_parser = parse_offset)]
    pub clock_offset: Vec<(u8, f64)>,
    /// Probability that an IMU message is lost.
    #[arg(long, default_value_t = 0.0)]
    pub drop_probability: f64,
    /// IMU transport latency in milliseconds.
    #[arg(long, default_value_t = 2.0)]
    pub latency_ms: f64,
    /// Leave out the simulator's ground-truth topics.
    #[arg(long)]
    pub no_ground_truth: bool,
    /// Chunk compression of the bag.
    #[arg(long, value_enum, default_value = "zstd")]
    pub compression: Compression,
    /// Publish live on DDS (domain ROS_DOMAIN_ID), paced in real time, instead of recording.
    #[arg(long, conflicts_with = "out")]
    pub publish: bool,
    /// With --publish: playback speed, 2 for twice real time [default: 1].
    #[arg(long)]
    pub speed: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Compression {
    Zstd,
    Lz4,
    None,
}

fn parse_window(text: &str) -> Result<(u8, f64, f64), String> {
    let parts: Vec<&str> = text.split(':').collect();
    let [label, start, end] = parts.as_slice() else {
        return Err(format!("expected LABEL:START_S:END_S, got {text:?}"));
    };
    let num = |s: &str| s.parse::<f64>().map_err(|e| format!("{text:?}: {e}"));
    Ok((
        label.parse().map_err(|e| format!("{text:?}: label: {e}"))?,
        num(start)?,
        num(end)?,
    ))
}

fn parse_late(text: &str) -> Result<(u8, f64, f64, f64), String> {
    let (window, delay) = text
        .rsplit_once(':')
        .ok_or_else(|| format!("expected LABEL:START_S:END_S:DELAY_S, got {text:?}"))?;
    let (label, start, end) = parse_window(window)?;
    Ok((
        label,
        start,
        end,
        delay.parse().map_err(|e| format!("{text:?}: delay: {e}"))?,
    ))
}

fn parse_offset(text: &str) -> Result<(u8, f64), String> {
    let (label, ms) = text
        .split_once('=')
        .ok_or_else(|| format!("expected LABEL=MS, got {text:?}"))?;
    Ok((
        label.parse().map_err(|e| format!("{text:?}: label: {e}"))?,
        ms.parse().map_err(|e| format!("{text:?}: ms: {e}"))?,
    ))
}

fn parse_push(text: &str) -> Result<ScriptedPush, String> {
    let parts: Vec<&str> = text.splitn(3, ':').collect();
    let [start, duration, force] = parts.as_slice() else {
        return Err(format!(
            "expected START_S:DURATION_S:FX,FY,FZ, got {text:?}"
        ));
    };
    let f: Vec<f64> = force
        .split(',')
        .map(|v| v.parse::<f64>().map_err(|e| format!("{text:?}: {e}")))
        .collect::<Result<_, _>>()?;
    let [fx, fy, fz] = f.as_slice() else {
        return Err(format!("{text:?}: the force needs three components"));
    };
    Ok(ScriptedPush {
        start_s: start.parse().map_err(|e| format!("{text:?}: {e}"))?,
        duration_s: duration.parse().map_err(|e| format!("{text:?}: {e}"))?,
        force_n: [*fx, *fy, *fz],
        fraction: 1.0,
    })
}

fn seconds_ns(s: f64) -> i64 {
    (s * 1e9).round() as i64
}

impl SimArgs {
    /// The simulator configuration these arguments describe.
    pub fn config(&self) -> anyhow::Result<SimConfig> {
        let placement = if let Some(labels) = &self.imu_locations {
            Placement::Labels(labels.clone())
        } else if let Some(d) = self.placement {
            Placement::Paper(d)
        } else if self.all_mounts {
            Placement::All
        } else {
            Placement::default()
        };
        let robot = self
            .robot
            .map(RobotSpec::from_seed)
            .unwrap_or_else(RobotSpec::the_arm);
        let mut pushes = if self.pushes {
            PushConfig::random()
        } else {
            PushConfig::off()
        };
        for p in &self.push_at {
            pushes = pushes.with_scripted(*p);
        }
        let mut faults = FaultConfig::none()
            .with_stamp_jitter_ns(self.jitter_ms * 1e6)
            .with_drop_probability(self.drop_probability)
            .with_latency_ns(seconds_ns(self.latency_ms * 1e-3));
        for &(label, start, end) in &self.silent {
            faults =
                faults.with_window(label, seconds_ns(start), seconds_ns(end), FaultKind::Silent);
        }
        for &(label, start, end) in &self.stuck {
            faults =
                faults.with_window(label, seconds_ns(start), seconds_ns(end), FaultKind::Stuck);
        }
        for &(label, start, end) in &self.nan {
            faults = faults.with_window(label, seconds_ns(start), seconds_ns(end), FaultKind::NaN);
        }
        for &(label, start, end, delay) in &self.late {
            faults = faults.with_window(
                label,
                seconds_ns(start),
                seconds_ns(end),
                FaultKind::Late {
                    delay_ns: seconds_ns(delay),
                },
            );
        }
        for &(label, ms) in &self.clock_offset {
            faults = faults.with_clock_offset_ns(label, seconds_ns(ms * 1e-3));
        }
        let config = SimConfig::new()
            .with_robot(robot)
            .with_run_seed(self.seed)
            .with_output_rate_hz(self.rate)
            .with_internal_rate_hz(self.internal_rate)
            .with_placement(placement)
            .with_pushes(pushes)
            .with_faults(faults)
            .with_sensor_errors(!self.ideal_imus);
        config.validate().context("simulator configuration")?;
        Ok(config)
    }
}

/// The transport of a real ROS 2 graph: 0.5 ms of stamp jitter, 2 ms of latency (the `sim` defaults).
fn realistic_transport() -> FaultConfig {
    FaultConfig::none()
        .with_stamp_jitter_ns(0.5e6)
        .with_latency_ns(2_000_000)
}

fn compression(c: Compression) -> BagCompression {
    match c {
        Compression::Zstd => BagCompression::Zstd,
        Compression::Lz4 => BagCompression::Lz4,
        Compression::None => BagCompression::None,
    }
}

/// Records `duration_s` of the simulator into a bag, calling `progress` with simulated ns.
pub fn record(
    config: SimConfig,
    duration_s: f64,
    out: &Path,
    ground_truth: bool,
    bag_compression: BagCompression,
    mut progress: impl FnMut(i64),
) -> anyhow::Result<BagSummary> {
    if !(duration_s > 0.0 && duration_s.is_finite()) {
        bail!("--duration must be a positive number of seconds, got {duration_s}");
    }
    let sim = Simulator::new(config).context("starting the simulator")?;
    let labels = sim.labels().to_vec();
    let mut writer = BagWriter::create(
        out,
        BagWriterOptions::default().with_compression(bag_compression),
    )?;
    let mut imu_topics: HashMap<u8, TopicId> = HashMap::new();
    for &label in &labels {
        imu_topics.insert(
            label,
            writer.add_topic::<Imu>(&arm::imu_topic(label), &QosProfile::sensor_data(5))?,
        );
    }
    let command = writer
        .add_topic::<PressureCommand>(arm::PRESSURE_COMMAND_TOPIC, &QosProfile::reliable(10))?;
    let current = writer
        .add_topic::<PressureCommand>(arm::PRESSURE_CURRENT_TOPIC, &QosProfile::sensor_data(5))?;
    let mocap = writer.add_topic::<PoseStamped>(arm::MOCAP_TOPIC, &QosProfile::sensor_data(5))?;
    let (tip_true, push) = if ground_truth {
        (
            Some(
                writer
                    .add_topic::<PoseStamped>(arm::SIM_TIP_TRUE_TOPIC, &QosProfile::reliable(10))?,
            ),
            Some(
                writer
                    .add_topic::<WrenchStamped>(arm::SIM_PUSH_TOPIC, &QosProfile::reliable(10))?,
            ),
        )
    } else {
        (None, None)
    };
    let mut traffic = ArmTraffic::new(sim, duration_s, ground_truth);
    let mut last_reported = 0;
    while let Some(timed) = traffic.next() {
        let t = timed.deliver_ns.max(0) as u64;
        match &timed.message {
            ArmMessage::Imu { label, msg } => writer.write(imu_topics[label], t, t, &**msg)?,
            ArmMessage::PressureCommand(m) => writer.write(command, t, t, m)?,
            ArmMessage::PressureCurrent(m) => writer.write(current, t, t, m)?,
            ArmMessage::Mocap(m) => writer.write(mocap, t, t, m)?,
            ArmMessage::TipTrue(m) => {
                if let Some(id) = tip_true {
                    writer.write(id, t, t, m)?
                }
            }
            ArmMessage::Push(m) => {
                if let Some(id) = push {
                    writer.write(id, t, t, m)?
                }
            }
        }
        let now = traffic.sim_time_ns();
        if now - last_reported >= 1_000_000_000 {
            progress(now);
            last_reported = now;
        }
    }
    progress(traffic.sim_time_ns());
    Ok(writer.finish()?)
}

fn seconds_bar(total_s: f64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new((total_s * 1e3) as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix} [{bar:40}] {pos}/{len} sim ms ({per_sec}, eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_prefix(what.to_string());
    bar
}

pub fn run(args: SimArgs) -> anyhow::Result<()> {
    // Not clap's `requires`: a SetTrue flag's default `false` satisfies it.
    if args.speed.is_some() && !args.publish {
        bail!("--speed applies to --publish only");
    }
    if args.publish {
        return sim_publish::run(
            args.config()?,
            sim_publish::PublishOptions {
                duration_s: args.duration,
                speed: args.speed.unwrap_or(1.0),
                ground_truth: !args.no_ground_truth,
            },
        );
    }
    let out = args
        .out
        .as_deref()
        .context("--out is required without --publish")?;
    let config = args.config()?;
    let bar = seconds_bar(args.duration, "simulating");
    let summary = record(
        config,
        args.duration,
        out,
        !args.no_ground_truth,
        compression(args.compression),
        |ns| bar.set_position((ns / 1_000_000) as u64),
    )?;
    bar.finish_and_clear();
    print_summary(&summary);
    Ok(())
}

fn print_summary(summary: &BagSummary) {
    let (a, b) = summary.time_range_ns.unwrap_or((0, 0));
    println!(
        "wrote {} ({} messages, {:.1} s)",
        summary.path.display(),
        summary.message_count,
        (b - a) as f64 * 1e-9
    );
    for (topic, count) in &summary.topics {
        println!("  {topic:<28} {count:>8}");
    }
}

/// Write the training data sets: the paper's placements D1..D10 at each rate, one bag each,
/// all from the same robot, each with its own run seed.
#[derive(Debug, clap::Args)]
pub struct DatasetsArgs {
    /// Output directory (created); bags are named D{n}_{rate}hz.mcap.
    #[arg(long)]
    pub out: PathBuf,
    /// Simulated seconds per bag.
    #[arg(long, default_value_t = 300.0)]
    pub duration: f64,
    /// Rates in Hz.
    #[arg(long, value_delimiter = ',', default_value = "5,10,30,50")]
    pub rates: Vec<f64>,
    /// Placements D1..D10 to write (numbers 1..10).
    #[arg(long, value_delimiter = ',', default_value = "1,2,3,4,5,6,7,8,9,10")]
    pub placements: Vec<usize>,
    /// Run seed of the first bag; bag k uses seed-base + k. Keep held-out test seeds outside.
    #[arg(long, default_value_t = 1000)]
    pub seed_base: u64,
    /// Seed of the robot; default: the arm the shipped models are trained for.
    #[arg(long)]
    pub robot: Option<u64>,
    /// Random pushes in the data (off by default: training data free of contact).
    #[arg(long)]
    pub pushes: bool,
}

pub fn run_datasets(args: DatasetsArgs) -> anyhow::Result<()> {
    for &d in &args.placements {
        if !(1..=PAPER_PLACEMENTS.len()).contains(&d) {
            bail!("--placements: D{d} does not exist (1..10)");
        }
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let jobs: Vec<(usize, f64)> = args
        .placements
        .iter()
        .flat_map(|&d| args.rates.iter().map(move |&r| (d, r)))
        .collect();
    let total_s = args.duration * jobs.len() as f64;
    let bar = seconds_bar(total_s, "data sets");
    let robot = args
        .robot
        .map(RobotSpec::from_seed)
        .unwrap_or_else(RobotSpec::the_arm);
    let mut rows = Vec::new();
    for (k, &(d, rate)) in jobs.iter().enumerate() {
        let seed = args.seed_base + k as u64;
        let config = SimConfig::new()
            .with_robot(robot.clone())
            .with_run_seed(seed)
            .with_output_rate_hz(rate)
            .with_paper_placement(d)
            .with_pushes(if args.pushes {
                PushConfig::random()
            } else {
                PushConfig::off()
            })
            .with_faults(realistic_transport());
        let path = args.out.join(format!("D{d}_{}hz.mcap", rate));
        let done_before = k as f64 * args.duration;
        let summary = record(
            config,
            args.duration,
            &path,
            true,
            BagCompression::Zstd,
            |ns| bar.set_position(((done_before + ns as f64 * 1e-9) * 1e3) as u64),
        )?;
        let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
        rows.push((path, d, rate, seed, summary.message_count, bytes));
    }
    bar.finish_and_clear();
    println!(
        "{:<34} {:>4} {:>6} {:>6} {:>9} {:>9}",
        "bag", "D", "Hz", "seed", "messages", "KiB"
    );
    for (path, d, rate, seed, count, bytes) in &rows {
        println!(
            "{:<34} {:>4} {:>6} {:>6} {:>9} {:>9}",
            path.file_name()
                .map(|n| n.to_string_lossy())
                .unwrap_or_default(),
            format!("D{d}"),
            rate,
            seed,
            count,
            bytes / 1024
        );
    }
    println!(
        "{} bags, {:.0} simulated s each, robot seed {:#x}, in {}",
        rows.len(),
        args.duration,
        robot.seed(),
        args.out.display()
    );
    Ok(())
}
