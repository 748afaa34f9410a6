//! `denkf sim --publish`: the simulated arm's traffic live on DDS, paced in real time.
//!
//! The messages are the bag recorder's ([`ArmTraffic`], same bytes, same ROS-epoch stamps; no
//! `/clock`), each sent when its delivery time comes, measured from the start of publishing and
//! divided by `--speed`. Topics and QoS are the bag's: IMUs sensor data (best effort, depth 5),
//! the pressure command and ground truth reliable (depth 10), the measured pressures and the
//! MoCap pose sensor data, as `record` writes them into `offered_qos_profiles`. The domain is
//! `ROS_DOMAIN_ID`; `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST` keeps discovery on loopback.
//! Stops after `--duration` simulated seconds, or on SIGINT/SIGTERM.

use anyhow::{bail, Context};
use std::collections::{BTreeMap, HashMap};
use std::time::Duration;
use tensegrity_denkf::arm;
use tensegrity_denkf::dds::{DdsError, RosContext, RosNode, RosPublisher};
use tensegrity_denkf::msg::geometry_msgs::{PoseStamped, WrenchStamped};
use tensegrity_denkf::msg::sensor_msgs::Imu;
use tensegrity_denkf::msg::{PressureCommand, RosMessage};
use tensegrity_denkf::node::termination;
use tensegrity_denkf::qos::QosProfile;
use tensegrity_denkf::recording::{ArmMessage, ArmTraffic};
use tensegrity_denkf::sim::{SimConfig, Simulator};
use tokio::sync::watch;
use tokio::time::Instant;

/// The node's name on the graph.
const NODE_NAME: &str = "denkf_sim";
/// How often the publisher looks for the first reader on each topic (for the log).
const READER_POLL: Duration = Duration::from_millis(10);
/// How long it keeps looking.
const READER_POLL_FOR: Duration = Duration::from_secs(30);

/// What `--publish` was asked to do.
#[derive(Debug, Clone, Copy)]
pub struct PublishOptions {
    /// Simulated seconds to publish.
    pub duration_s: f64,
    /// Playback speed: 1 real time, 2 twice as fast.
    pub speed: f64,
    /// Publish the simulator's ground-truth topics too.
    pub ground_truth: bool,
}

/// One publisher per topic of the arm.
struct Publishers {
    imus: HashMap<u8, RosPublisher<Imu>>,
    command: RosPublisher<PressureCommand>,
    current: RosPublisher<PressureCommand>,
    mocap: RosPublisher<PoseStamped>,
    tip_true: Option<RosPublisher<PoseStamped>>,
    push: Option<RosPublisher<WrenchStamped>>,
}

impl Publishers {
    fn create(node: &mut RosNode, labels: &[u8], ground_truth: bool) -> Result<Self, DdsError> {
        let mut imus = HashMap::new();
        for &label in labels {
            imus.insert(
                label,
                node.publisher(&arm::imu_topic(label), &QosProfile::sensor_data(5))?,
            );
        }
        Ok(Self {
            imus,
            command: node.publisher(arm::PRESSURE_COMMAND_TOPIC, &QosProfile::reliable(10))?,
            current: node.publisher(arm::PRESSURE_CURRENT_TOPIC, &QosProfile::sensor_data(5))?,
            mocap: node.publisher(arm::MOCAP_TOPIC, &QosProfile::sensor_data(5))?,
            tip_true: ground_truth
                .then(|| node.publisher(arm::SIM_TIP_TRUE_TOPIC, &QosProfile::reliable(10)))
                .transpose()?,
            push: ground_truth
                .then(|| node.publisher(arm::SIM_PUSH_TOPIC, &QosProfile::reliable(10)))
                .transpose()?,
        })
    }

    /// The topics, for progress reports, with their reader counts.
    fn reader_counts(&self, context: &RosContext) -> Vec<(String, usize)> {
        fn row<T: RosMessage>(p: &RosPublisher<T>, c: &RosContext) -> (String, usize) {
            (p.topic().to_string(), p.subscription_count(c))
        }
        let mut rows: Vec<_> = self.imus.values().map(|p| row(p, context)).collect();
        rows.push(row(&self.command, context));
        rows.push(row(&self.current, context));
        rows.push(row(&self.mocap, context));
        rows.extend(self.tip_true.iter().map(|p| row(p, context)));
        rows.extend(self.push.iter().map(|p| row(p, context)));
        rows
    }

    /// Sends one message; `Ok(false)` when its topic is not published (no ground truth).
    async fn send(&self, message: ArmMessage) -> Result<bool, DdsError> {
        match message {
            ArmMessage::Imu { label, msg } => match self.imus.get(&label) {
                Some(p) => p.async_publish(*msg).await.map(|()| true),
                None => Ok(false),
            },
            ArmMessage::PressureCommand(m) => self.command.async_publish(m).await.map(|()| true),
            ArmMessage::PressureCurrent(m) => self.current.async_publish(m).await.map(|()| true),
            ArmMessage::Mocap(m) => self.mocap.async_publish(m).await.map(|()| true),
            ArmMessage::TipTrue(m) => match &self.tip_true {
                Some(p) => p.async_publish(m).await.map(|()| true),
                None => Ok(false),
            },
            ArmMessage::Push(m) => match &self.push {
                Some(p) => p.async_publish(m).await.map(|()| true),
                None => Ok(false),
            },
        }
    }
}

/// What was published, per topic.
#[derive(Debug, Default)]
pub struct PublishSummary {
    /// Messages sent, per topic.
    pub sent: BTreeMap<String, u64>,
    /// Messages a full reliable send window kept from going out, per topic.
    pub dropped: BTreeMap<String, u64>,
    /// Simulated seconds published.
    pub simulated_s: f64,
    /// Wall-clock seconds taken.
    pub wall_s: f64,
    /// The signal that stopped it early, if any.
    pub stopped_by: Option<&'static str>,
}

/// Publishes `config`'s traffic live; blocks until done. Builds its own tokio runtime.
pub fn run(config: SimConfig, options: PublishOptions) -> anyhow::Result<()> {
    if !(options.duration_s > 0.0 && options.duration_s.is_finite()) {
        bail!(
            "--duration must be a positive number of seconds, got {}",
            options.duration_s
        );
    }
    if !(options.speed > 0.0 && options.speed.is_finite()) {
        bail!(
            "--speed must be a positive factor (1 = real time), got {}",
            options.speed
        );
    }
    let sim = Simulator::new(config).context("starting the simulator")?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    let summary = runtime.block_on(publish(sim, options))?;
    runtime.shutdown_timeout(Duration::from_secs(1));
    print_summary(&summary);
    Ok(())
}

async fn publish(sim: Simulator, options: PublishOptions) -> anyhow::Result<PublishSummary> {
    let (stop_tx, mut stop_rx) = watch::channel(None::<&'static str>);
    tokio::spawn(async move {
        match termination().await {
            Ok(name) => {
                let _ = stop_tx.send(Some(name));
            }
            Err(e) => {
                tracing::warn!("cannot watch for SIGINT/SIGTERM: {e}");
                // Keep the sender: a closed channel would read as a stop request.
                std::future::pending::<()>().await;
                drop(stop_tx);
            }
        }
    });

    let context = RosContext::builder().build().context("joining DDS")?;
    let mut node = context.node(NODE_NAME).bare().build()?;
    let spinner = node.start_spinner()?;
    let labels = sim.labels().to_vec();
    let publishers = Publishers::create(&mut node, &labels, options.ground_truth)?;
    tracing::info!(
        domain_id = context.domain_id(),
        loopback_only = context.loopback_only(),
        "publishing {:.1} s of the simulated arm (IMUs {labels:?}) at x{} as {}",
        options.duration_s,
        options.speed,
        node.name()
    );

    let mut summary = PublishSummary::default();
    let traffic = ArmTraffic::new(sim, options.duration_s, options.ground_truth);
    let start = Instant::now();
    let mut next_report = start + Duration::from_secs(1);
    let mut next_poll = start;
    let mut without_reader: Vec<String> = publishers
        .reader_counts(&context)
        .into_iter()
        .map(|(topic, _)| topic)
        .collect();
    let n_topics = without_reader.len();
    let mut last_sim_ns = 0_i64;
    for timed in traffic {
        if let Some(name) = *stop_rx.borrow() {
            summary.stopped_by = Some(name);
            break;
        }
        let sim_ns = (timed.deliver_ns - arm::SIM_EPOCH_NS).max(0);
        let due = start + Duration::from_secs_f64(sim_ns as f64 * 1e-9 / options.speed);
        let now = Instant::now();
        if due > now {
            tokio::select! {
                _ = tokio::time::sleep_until(due) => {}
                _ = stop_rx.changed() => {
                    summary.stopped_by = *stop_rx.borrow();
                    break;
                }
            }
        }
        let topic = timed.message.topic();
        match publishers.send(timed.message).await {
            Ok(true) => *summary.sent.entry(topic).or_default() += 1,
            Ok(false) => {}
            Err(DdsError::WouldBlock { .. }) => {
                *summary.dropped.entry(topic.clone()).or_default() += 1;
                tracing::debug!("{topic}: send window full, message dropped");
            }
            Err(e) => return Err(e.into()),
        }
        last_sim_ns = sim_ns;

        let now = Instant::now();
        if !without_reader.is_empty() && now >= next_poll && now - start < READER_POLL_FOR {
            next_poll = now + READER_POLL;
            let counts: HashMap<String, usize> =
                publishers.reader_counts(&context).into_iter().collect();
            without_reader.retain(|topic| {
                let found = counts.get(topic).copied().unwrap_or(0) > 0;
                if found {
                    tracing::debug!(
                        "first reader on {topic} after {:.3} s",
                        (now - start).as_secs_f64()
                    );
                }
                !found
            });
            if without_reader.is_empty() {
                tracing::info!(
                    "readers discovered on all {n_topics} topics after {:.3} s",
                    (now - start).as_secs_f64()
                );
            }
        }
        if now >= next_report {
            while next_report <= now {
                next_report += Duration::from_secs(1);
            }
            let sent: u64 = summary.sent.values().sum();
            let dropped: u64 = summary.dropped.values().sum();
            let with_readers = publishers
                .reader_counts(&context)
                .iter()
                .filter(|(_, n)| *n > 0)
                .count();
            let lag_s = now.saturating_duration_since(due).as_secs_f64();
            let behind = if lag_s > 0.1 {
                format!(", {lag_s:.1} s behind schedule")
            } else {
                String::new()
            };
            tracing::info!(
                "t = {:.1} / {:.1} s simulated, {sent} messages sent, {dropped} dropped, \
                 readers on {with_readers}/{n_topics} topics{behind}",
                last_sim_ns as f64 * 1e-9,
                options.duration_s,
            );
        }
    }
    summary.simulated_s = last_sim_ns as f64 * 1e-9;
    summary.wall_s = start.elapsed().as_secs_f64();
    if let Some(name) = summary.stopped_by {
        tracing::info!(
            "{name}: stopping after {:.1} s simulated",
            summary.simulated_s
        );
    }
    // Publishers, then the node (its spinner stops), then the participant, which announces
    // that it leaves.
    drop(publishers);
    drop(node);
    RosNode::stop_spinner(spinner).await;
    drop(context);
    Ok(summary)
}

fn print_summary(summary: &PublishSummary) {
    let sent: u64 = summary.sent.values().sum();
    println!(
        "published {sent} messages ({:.1} s simulated in {:.1} s{})",
        summary.simulated_s,
        summary.wall_s,
        summary
            .stopped_by
            .map(|s| format!(", stopped by {s}"))
            .unwrap_or_default()
    );
    for (topic, count) in &summary.sent {
        let dropped = summary.dropped.get(topic).copied().unwrap_or(0);
        if dropped > 0 {
            println!("  {topic:<28} {count:>8}  ({dropped} dropped: send window full)");
        } else {
            println!("  {topic:<28} {count:>8}");
        }
    }
}
