//! A bag's messages for the estimator, streamed in log-time order: the IMU topics, the
//! pressure command and one ground-truth topic, each tagged with its [`Role`]. Memory stays
//! bounded by a reorder window (MCAP does not promise log-time order across chunks); a message
//! older than what has already been handed out is still handed out, and counted. A damaged
//! bag yields every message read before the damage, then the error.

use std::cmp::Reverse;
use std::collections::{BTreeMap, BinaryHeap};
use std::path::Path;

use anyhow::{bail, Context};
use tensegrity_denkf::arm;
use tensegrity_denkf::bag::{BagMessage, BagReader};
use tensegrity_denkf::msg::{sensor_msgs::Imu, PressureCommand, RosMessage};
use tensegrity_denkf::params::DenkfParams;

/// Log-time span (ns) a message may arrive out of order and still be put back in order.
pub const REORDER_WINDOW_NS: u64 = 2_000_000_000;

/// What a bag message is to the estimator.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The IMU topic of this index in the params.
    Imu(usize),
    /// The pressure command.
    Pressure,
    /// The ground-truth pose.
    Truth,
    /// A recorded `set_pose` call.
    SetPose,
    /// A recorded `reset` call.
    Reset,
}

/// One topic of a bag as a first pass over it saw it.
#[derive(Debug, Clone)]
pub struct TopicSurvey {
    pub name: String,
    /// ROS 2 type name, e.g. `sensor_msgs/msg/Imu`.
    pub type_name: String,
    pub count: u64,
    pub first_log_ns: u64,
    pub last_log_ns: u64,
}

impl TopicSurvey {
    /// Mean message rate (Hz) from the log times; 0 with fewer than two messages.
    pub fn rate_hz(&self) -> f64 {
        if self.count < 2 || self.last_log_ns <= self.first_log_ns {
            return 0.0;
        }
        (self.count - 1) as f64 * 1e9 / (self.last_log_ns - self.first_log_ns) as f64
    }
}

/// The topics of a bag with their counts, up to any damage (which the replay reports).
pub fn survey(bag: &Path) -> anyhow::Result<Vec<TopicSurvey>> {
    let reader = BagReader::open(bag).with_context(|| format!("opening {}", bag.display()))?;
    let mut topics: BTreeMap<String, TopicSurvey> = BTreeMap::new();
    for item in reader {
        let Ok(m) = item else { break };
        let t = topics
            .entry(m.topic.name.clone())
            .or_insert_with(|| TopicSurvey {
                name: m.topic.name.clone(),
                type_name: m.topic.type_name.clone(),
                count: 0,
                first_log_ns: m.log_time_ns,
                last_log_ns: m.log_time_ns,
            });
        t.count += 1;
        t.first_log_ns = t.first_log_ns.min(m.log_time_ns);
        t.last_log_ns = t.last_log_ns.max(m.log_time_ns);
    }
    Ok(topics.into_values().collect())
}

/// The ground-truth topic: `preferred` if given (and present), else the simulator's exact
/// pose, else the MoCap pose; `None` when the bag has none of them.
pub fn truth_topic(topics: &[TopicSurvey], preferred: Option<&str>) -> Option<String> {
    let has = |name: &str| topics.iter().any(|t| t.name == name);
    if let Some(p) = preferred {
        return has(p).then(|| p.to_string());
    }
    [arm::SIM_TIP_TRUE_TOPIC, arm::MOCAP_TOPIC]
        .into_iter()
        .find(|t| has(t))
        .map(str::to_string)
}

/// Checks the configured inputs against the bag: a missing IMU topic is warned about; none of
/// the IMU topics, or no pressure topic, is an error (nothing could be estimated) naming the
/// bag's topics of that type and suggesting `--from-bag`.
pub fn check_inputs(
    bag: &Path,
    topics: &[TopicSurvey],
    params: &DenkfParams,
) -> anyhow::Result<()> {
    let has = |name: &str| topics.iter().any(|t| t.name == name);
    let of_type = |type_name: &str| -> String {
        let names: Vec<&str> = topics
            .iter()
            .filter(|t| t.type_name == type_name)
            .map(|t| t.name.as_str())
            .collect();
        if names.is_empty() {
            format!("none of type {type_name}")
        } else {
            format!("{type_name}: {}", names.join(", "))
        }
    };
    if !params.inputs.imu_topics.iter().any(|t| has(t)) {
        bail!(
            "{}: none of the configured IMU topics ({}) is in the bag; its IMU topics are {}. \
             Pass --from-bag to take the IMU topics, labels and rate from the bag, or set \
             imu_topics and imu_labels in the params file",
            bag.display(),
            params.inputs.imu_topics.join(", "),
            of_type(Imu::DEF.type_name)
        );
    }
    if !has(&params.inputs.pressure_topic) {
        bail!(
            "{}: the pressure topic {} is not in the bag; its pressure topics are {}. Set \
             pressure_topic in the params file (or remap it with -r)",
            bag.display(),
            params.inputs.pressure_topic,
            of_type(PressureCommand::DEF.type_name)
        );
    }
    for t in &params.inputs.imu_topics {
        if !has(t) {
            tracing::warn!(topic = %t, "no such IMU topic in the bag: its slot stays absent");
        }
    }
    Ok(())
}

/// Takes the IMU topics, their labels and the rate from the bag: every `/arm/imu/mount_NN`
/// topic in label order, and the first one's message rate rounded to 0.1 Hz.
pub fn configure_from_bag(topics: &[TopicSurvey], params: &mut DenkfParams) -> anyhow::Result<()> {
    let mut imus: Vec<(u8, &TopicSurvey)> = topics
        .iter()
        .filter_map(|t| arm::label_of_imu_topic(&t.name).map(|l| (l, t)))
        .collect();
    imus.sort_by_key(|(l, _)| *l);
    let Some((_, first)) = imus.first() else {
        bail!("--from-bag: the bag has no /arm/imu/mount_NN topic");
    };
    let rate = (first.rate_hz() * 10.0).round() / 10.0;
    if rate <= 0.0 {
        bail!("--from-bag: {} has too few messages for a rate", first.name);
    }
    params.inputs.imu_topics = imus.iter().map(|(_, t)| t.name.clone()).collect();
    params.inputs.imu_labels = imus.iter().map(|(l, _)| *l).collect();
    params.schedule.rate_hz = rate;
    params
        .validate()
        .context("--from-bag: the bag's IMU topics do not make valid params")?;
    tracing::info!(labels = ?params.inputs.imu_labels, rate_hz = rate, "IMU topics and rate from the bag");
    Ok(())
}

struct Pending {
    log_time_ns: u64,
    seq: u64,
    role: Role,
    message: BagMessage,
}

impl PartialEq for Pending {
    fn eq(&self, other: &Self) -> bool {
        (self.log_time_ns, self.seq) == (other.log_time_ns, other.seq)
    }
}
impl Eq for Pending {}
impl PartialOrd for Pending {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Pending {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        (self.log_time_ns, self.seq).cmp(&(other.log_time_ns, other.seq))
    }
}

/// The estimator's messages of a bag in log-time order (see the [module docs](self)).
pub struct OrderedFeed {
    reader: BagReader,
    imu_topics: Vec<String>,
    pressure_topic: String,
    truth_topic: Option<String>,
    /// Topics of recorded `set_pose` and `reset` calls, when they are replayed.
    calls: Option<(String, String)>,
    heap: BinaryHeap<Reverse<Pending>>,
    newest_ns: u64,
    handed_out_ns: u64,
    seq: u64,
    done: bool,
    /// The reader's error, handed out after the messages read before it.
    damage: Option<anyhow::Error>,
    /// Messages handed out with a log time older than one already handed out.
    pub out_of_order: u64,
    /// Messages read (all topics, used or not).
    pub read: u64,
}

impl OrderedFeed {
    /// Opens `bag` for the params' inputs and `truth_topic`.
    pub fn open(
        bag: &Path,
        params: &DenkfParams,
        truth_topic: Option<String>,
    ) -> anyhow::Result<Self> {
        let reader = BagReader::open(bag).with_context(|| format!("opening {}", bag.display()))?;
        Ok(Self {
            reader,
            imu_topics: params.inputs.imu_topics.clone(),
            pressure_topic: params.inputs.pressure_topic.clone(),
            truth_topic,
            calls: None,
            heap: BinaryHeap::new(),
            newest_ns: 0,
            handed_out_ns: 0,
            seq: 0,
            done: false,
            damage: None,
            out_of_order: 0,
            read: 0,
        })
    }

    /// Also hands out the recorded `set_pose` and `reset` calls on these topics.
    pub fn with_calls(mut self, set_pose_topic: &str, reset_topic: &str) -> Self {
        self.calls = Some((set_pose_topic.to_string(), reset_topic.to_string()));
        self
    }

    fn role(&self, topic: &str) -> Option<Role> {
        if let Some((set_pose, reset)) = &self.calls {
            if topic == set_pose {
                return Some(Role::SetPose);
            }
            if topic == reset {
                return Some(Role::Reset);
            }
        }
        if let Some(i) = self.imu_topics.iter().position(|t| t == topic) {
            Some(Role::Imu(i))
        } else if topic == self.pressure_topic {
            Some(Role::Pressure)
        } else if self.truth_topic.as_deref() == Some(topic) {
            Some(Role::Truth)
        } else {
            None
        }
    }

    fn hand_out(&mut self, p: Pending) -> (Role, BagMessage) {
        if p.log_time_ns < self.handed_out_ns {
            self.out_of_order += 1;
        }
        self.handed_out_ns = self.handed_out_ns.max(p.log_time_ns);
        (p.role, p.message)
    }
}

impl Iterator for OrderedFeed {
    type Item = anyhow::Result<(Role, BagMessage)>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(Reverse(top)) = self.heap.peek() {
                if self.done || top.log_time_ns + REORDER_WINDOW_NS <= self.newest_ns {
                    let Reverse(p) = self.heap.pop()?;
                    return Some(Ok(self.hand_out(p)));
                }
            } else if self.done {
                return self.damage.take().map(Err);
            }
            match self.reader.next() {
                None => self.done = true,
                Some(Err(e)) => {
                    self.done = true;
                    let path = self.reader.path().display().to_string();
                    self.damage = Some(anyhow::Error::new(e).context(format!("reading {path}")));
                }
                Some(Ok(m)) => {
                    self.read += 1;
                    if let Some(role) = self.role(&m.topic.name) {
                        self.newest_ns = self.newest_ns.max(m.log_time_ns);
                        self.seq += 1;
                        self.heap.push(Reverse(Pending {
                            log_time_ns: m.log_time_ns,
                            seq: self.seq,
                            role,
                            message: m,
                        }));
                    }
                }
            }
        }
    }
}
