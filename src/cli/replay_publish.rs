//! `denkf replay --publish`: the replay onto DDS at the recorded rate, with `/clock`, as
//! `ros2 bag play --clock` would play the bag beside a node running on sim time.
//!
//! Each bag message the replay uses (the IMUs, the pressure command, the ground truth) is sent
//! on its bag topic when its log time comes, measured from the first message and divided by
//! `--speed`, and the estimates the replay computes go out on the node's topics (`~/pose`,
//! `~/ensemble`, `~/virtual_force`, `/tf`) at the same moment, stamped with bag time. `/clock`
//! (rosgraph_msgs/Clock) carries the bag time every 1/`CLOCK_HZ` of bag time from the first
//! message, and each estimate's stamp just before the estimate (so a node on sim time never
//! sees an estimate from its future). QoS: IMUs sensor data, the rest reliable; `/clock` reliable, depth 1 (it matches
//! rclcpp's best-effort clock subscription as well as a reliable one). The domain is
//! `ROS_DOMAIN_ID`; `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST` keeps discovery on loopback.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use anyhow::Context;
use tensegrity_denkf::dds::{DdsError, RosContext, RosNode, RosPublisher, DEFAULT_WHEN_FULL};
use tensegrity_denkf::msg::builtin_interfaces::Time;
use tensegrity_denkf::msg::geometry_msgs::PoseStamped;
use tensegrity_denkf::msg::rosgraph_msgs::Clock;
use tensegrity_denkf::msg::sensor_msgs::Imu;
use tensegrity_denkf::msg::{PressureCommand, RosMessage};
use tensegrity_denkf::node::NodeSetup;
use tensegrity_denkf::outputs::{DdsEstimates, EstimateTopics};
use tensegrity_denkf::params::DenkfParams;
use tensegrity_denkf::pipeline::StepOutput;
use tensegrity_denkf::qos::Endpoint;
use tensegrity_denkf::qos::QosProfile;

/// `/clock` messages per second of bag time (besides the ones at estimate stamps), as
/// `ros2 bag play --clock 100`.
pub const CLOCK_HZ: f64 = 100.0;
/// The DDS topic of the simulated clock.
pub const CLOCK_TOPIC: &str = "/clock";

/// What `--publish` was asked to do.
#[derive(Debug, Clone, Copy)]
pub struct PublishOptions {
    /// Playback speed: 1 the recorded rate, 2 twice as fast.
    pub speed: f64,
    /// Seconds to wait after joining DDS before the first message, for discovery.
    pub delay_s: f64,
}

/// The replay's DDS side: one publisher per topic, the pacing and the counts.
pub struct LivePublisher {
    runtime: tokio::runtime::Runtime,
    context: RosContext,
    node: RosNode,
    spinner: Option<tokio::task::JoinHandle<()>>,
    imus: Vec<RosPublisher<Imu>>,
    pressure: RosPublisher<PressureCommand>,
    truth: Option<RosPublisher<PoseStamped>>,
    estimates: DdsEstimates,
    clock: RosPublisher<Clock>,
    speed: f64,
    /// The wall instant and bag time of the first message.
    origin: Option<(Instant, i64)>,
    /// The last `/clock` sent, and the next on the grid.
    last_clock_ns: i64,
    next_clock_ns: Option<i64>,
    clock_period_ns: i64,
    sent: BTreeMap<String, u64>,
    failed: BTreeMap<String, u64>,
}

/// What was published, per topic.
#[derive(Debug, Default)]
pub struct PublishSummary {
    /// Messages sent, per topic.
    pub sent: BTreeMap<String, u64>,
    /// Messages a full send window or a DDS error kept from going out, per topic.
    pub failed: BTreeMap<String, u64>,
}

impl LivePublisher {
    /// Joins DDS as the node `setup` names and creates the publishers: the bag's input topics
    /// as `params` name them, `truth_topic` when given (their QoS as the params'
    /// `qos_overrides` give it for a publisher, else sensor data for the IMUs, reliable for
    /// the rest).
    pub fn start(
        setup: &NodeSetup,
        params: &DenkfParams,
        truth_topic: Option<&str>,
        options: PublishOptions,
    ) -> anyhow::Result<Self> {
        if !(options.speed > 0.0 && options.speed.is_finite()) {
            anyhow::bail!(
                "--speed must be a positive factor (1 = the recorded rate), got {}",
                options.speed
            );
        }
        if !(options.delay_s >= 0.0 && options.delay_s.is_finite()) {
            anyhow::bail!(
                "--delay must be a non-negative number of seconds, got {}",
                options.delay_s
            );
        }
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .context("starting the tokio runtime")?;
        let _guard = runtime.enter();
        let context = RosContext::builder().build().context("joining DDS")?;
        let mut node = context
            .node(&setup.names.name)
            .namespace(&setup.names.namespace)
            .bare()
            .build()?;
        let spinner = node.start_spinner()?;
        let qos = |t: &str, d| params.qos_overrides.profile(&[t], Endpoint::Publisher, d);
        let pressure_topic = params.inputs.pressure_topic.as_str();
        let imus = params
            .inputs
            .imu_topics
            .iter()
            .map(|t| node.publisher(t, &qos(t, QosProfile::sensor_data(5))))
            .collect::<Result<Vec<_>, DdsError>>()?;
        let me = Self {
            pressure: node.publisher(
                pressure_topic,
                &qos(pressure_topic, QosProfile::reliable(10)),
            )?,
            truth: truth_topic
                .map(|t| node.publisher(t, &qos(t, QosProfile::reliable(10))))
                .transpose()?,
            estimates: DdsEstimates::create(
                &mut node,
                &EstimateTopics::of(setup),
                DEFAULT_WHEN_FULL,
            )?,
            clock: node.publisher(CLOCK_TOPIC, &QosProfile::reliable(1))?,
            imus,
            speed: options.speed,
            origin: None,
            last_clock_ns: i64::MIN,
            next_clock_ns: None,
            clock_period_ns: (1e9 / CLOCK_HZ) as i64,
            sent: BTreeMap::new(),
            failed: BTreeMap::new(),
            spinner: Some(spinner),
            node,
            context,
            runtime,
        };
        tracing::info!(
            domain_id = me.context.domain_id(),
            loopback_only = me.context.loopback_only(),
            "publishing the replay as {} at x{} after {:.1} s for discovery",
            me.node.name(),
            options.speed,
            options.delay_s
        );
        std::thread::sleep(Duration::from_secs_f64(options.delay_s));
        Ok(me)
    }

    /// Sleeps until bag time `t_ns` is due, sending `/clock` on its grid (every 1/`CLOCK_HZ`
    /// of bag time from the first message) on the way.
    pub fn advance_to(&mut self, t_ns: i64) {
        let (start, t0) = *self.origin.get_or_insert((Instant::now(), t_ns));
        let speed = self.speed;
        let due =
            move |t: i64| start + Duration::from_secs_f64((t - t0).max(0) as f64 * 1e-9 / speed);
        let mut next = self.next_clock_ns.unwrap_or(t0);
        while next <= t_ns {
            sleep_until(due(next));
            if next > self.last_clock_ns {
                self.send_clock(next);
            }
            next += self.clock_period_ns;
        }
        self.next_clock_ns = Some(next);
        sleep_until(due(t_ns));
    }

    fn send_clock(&mut self, t_ns: i64) {
        let msg = Clock {
            clock: Time::from_nanos(t_ns),
        };
        record(&mut self.sent, &mut self.failed, &self.clock, msg);
        self.last_clock_ns = t_ns;
    }

    /// Sends a bag IMU message on input `i`'s topic.
    pub fn imu(&mut self, i: usize, msg: &Imu) {
        if let Some(p) = self.imus.get(i) {
            record(&mut self.sent, &mut self.failed, p, msg.clone());
        }
    }

    /// Sends a bag pressure command.
    pub fn pressure(&mut self, msg: &PressureCommand) {
        record(
            &mut self.sent,
            &mut self.failed,
            &self.pressure,
            msg.clone(),
        );
    }

    /// Sends a bag ground-truth pose.
    pub fn truth(&mut self, msg: &PoseStamped) {
        if let Some(p) = &self.truth {
            record(&mut self.sent, &mut self.failed, p, msg.clone());
        }
    }

    /// Sends a step's estimates, `/clock` at their stamp first.
    pub fn estimates(&mut self, out: StepOutput) {
        if out.messages.is_none() {
            return;
        }
        if out.stamp_ns > self.last_clock_ns {
            self.send_clock(out.stamp_ns);
        }
        let (sent, failed) = (&mut self.sent, &mut self.failed);
        self.estimates
            .publish(out, &mut |topic, r| count(sent, failed, topic, r));
    }

    /// Stops the spinner and leaves DDS; returns the counts.
    pub fn finish(mut self) -> PublishSummary {
        // Let reliable readers catch up on the last samples before leaving.
        std::thread::sleep(Duration::from_millis(200));
        if let Some(s) = self.spinner.take() {
            s.abort();
        }
        let summary = PublishSummary {
            sent: std::mem::take(&mut self.sent),
            failed: std::mem::take(&mut self.failed),
        };
        drop(self.node);
        drop(self.context);
        self.runtime.shutdown_timeout(Duration::from_secs(1));
        summary
    }
}

fn sleep_until(when: Instant) {
    let now = Instant::now();
    if when > now {
        std::thread::sleep(when - now);
    }
}

/// Publishes `msg`, counting it as sent or failed under its topic.
fn record<T: RosMessage>(
    sent: &mut BTreeMap<String, u64>,
    failed: &mut BTreeMap<String, u64>,
    p: &RosPublisher<T>,
    msg: T,
) {
    count(sent, failed, p.topic(), p.publish(msg));
}

/// Counts a send as sent or failed under its topic; the first failure per topic is logged.
fn count(
    sent: &mut BTreeMap<String, u64>,
    failed: &mut BTreeMap<String, u64>,
    topic: &str,
    result: Result<(), DdsError>,
) {
    match result {
        Ok(()) => *sent.entry(topic.to_string()).or_default() += 1,
        Err(e) => {
            let n = failed.entry(topic.to_string()).or_default();
            if *n == 0 {
                tracing::warn!(topic, "publishing failed: {e} (further failures counted)");
            }
            *n += 1;
        }
    }
}

/// Prints the per-topic counts.
pub fn print_summary(s: &PublishSummary) {
    println!("published:");
    for (topic, n) in &s.sent {
        let failed = s.failed.get(topic).copied().unwrap_or(0);
        println!("  {topic:<32} {n:>7} sent  {failed} failed");
    }
    for (topic, n) in s.failed.iter().filter(|(t, _)| !s.sent.contains_key(*t)) {
        println!("  {topic:<32} {:>7} sent  {n} failed", 0);
    }
}
