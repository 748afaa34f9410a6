//! The simulated arm as ROS 2 traffic: each [`Sample`](crate::sim::Sample) becomes the messages
//! the real robot's graph would carry, released in delivery order. Used by the bag recorder
//! (`denkf sim --out`) and the live publisher alike, so both carry the same bytes.

use crate::arm;
use crate::msg::geometry_msgs::{Pose, PoseStamped, Quaternion, Vector3, Wrench, WrenchStamped};
use crate::msg::sensor_msgs::Imu;
use crate::msg::std_msgs::Header;
use crate::msg::{PressureCommand, Time};
use crate::sim::{Sample, Simulator};
use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// One message of the arm's graph.
#[derive(Debug, Clone, PartialEq)]
pub enum ArmMessage {
    /// An IMU reading, from the mount `label`.
    Imu { label: u8, msg: Box<Imu> },
    /// The commanded pressures.
    PressureCommand(PressureCommand),
    /// The measured pressures.
    PressureCurrent(PressureCommand),
    /// The motion-capture tip pose.
    Mocap(PoseStamped),
    /// Simulator ground truth: the exact tip pose.
    TipTrue(PoseStamped),
    /// Simulator ground truth: the push on the arm.
    Push(WrenchStamped),
}

impl ArmMessage {
    /// The topic this message is published on.
    pub fn topic(&self) -> String {
        match self {
            ArmMessage::Imu { label, .. } => arm::imu_topic(*label),
            ArmMessage::PressureCommand(_) => arm::PRESSURE_COMMAND_TOPIC.into(),
            ArmMessage::PressureCurrent(_) => arm::PRESSURE_CURRENT_TOPIC.into(),
            ArmMessage::Mocap(_) => arm::MOCAP_TOPIC.into(),
            ArmMessage::TipTrue(_) => arm::SIM_TIP_TRUE_TOPIC.into(),
            ArmMessage::Push(_) => arm::SIM_PUSH_TOPIC.into(),
        }
    }
}

/// A message and the ROS time (ns) at which it reaches a subscriber.
#[derive(Debug, Clone, PartialEq)]
pub struct TimedMessage {
    /// Delivery (receive) time on the ROS clock, ns: a bag's log time.
    pub deliver_ns: i64,
    /// The message.
    pub message: ArmMessage,
}

fn header(sim_ns: i64, frame: &str) -> Header {
    Header {
        stamp: Time::from_nanos(arm::SIM_EPOCH_NS + sim_ns),
        frame_id: frame.to_string(),
    }
}

fn pose(p: &crate::sim::Pose) -> Pose {
    Pose::from_arrays(p.position, p.orientation)
}

fn pressures(sim_ns: i64, mpa: &[f64]) -> PressureCommand {
    PressureCommand {
        header: header(sim_ns, arm::BASE_FRAME),
        pressures: mpa.iter().map(|p| p * arm::PA_PER_MPA).collect(),
    }
}

/// Unknown orientation (REP 145), no covariance estimate for rates and accelerations.
const UNKNOWN: [f64; 9] = [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];

/// The messages of one sample, with their delivery times. `ground_truth` adds the sim topics.
pub fn sample_messages(sample: &Sample, ground_truth: bool, out: &mut Vec<TimedMessage>) {
    let t = sample.stamp_ns;
    for r in &sample.imus {
        let [ax, ay, az] = r.linear_acceleration;
        let [gx, gy, gz] = r.angular_velocity;
        out.push(TimedMessage {
            deliver_ns: arm::SIM_EPOCH_NS + r.deliver_ns,
            message: ArmMessage::Imu {
                label: r.label,
                msg: Box::new(Imu {
                    header: header(r.stamp_ns, &arm::imu_frame(r.label)),
                    orientation: Quaternion {
                        x: 0.0,
                        y: 0.0,
                        z: 0.0,
                        w: 0.0,
                    },
                    orientation_covariance: UNKNOWN,
                    angular_velocity: Vector3 {
                        x: gx,
                        y: gy,
                        z: gz,
                    },
                    angular_velocity_covariance: [0.0; 9],
                    linear_acceleration: Vector3 {
                        x: ax,
                        y: ay,
                        z: az,
                    },
                    linear_acceleration_covariance: [0.0; 9],
                }),
            },
        });
    }
    let at = arm::SIM_EPOCH_NS + t;
    let mut push = |message| {
        out.push(TimedMessage {
            deliver_ns: at,
            message,
        })
    };
    push(ArmMessage::PressureCommand(pressures(
        t,
        &sample.pressure_command,
    )));
    push(ArmMessage::PressureCurrent(pressures(
        t,
        &sample.pressure_current,
    )));
    push(ArmMessage::Mocap(PoseStamped {
        header: header(t, arm::BASE_FRAME),
        pose: pose(&sample.tip_mocap),
    }));
    if ground_truth {
        push(ArmMessage::TipTrue(PoseStamped {
            header: header(t, arm::BASE_FRAME),
            pose: pose(&sample.tip_true),
        }));
        let [fx, fy, fz] = sample.push.force;
        push(ArmMessage::Push(WrenchStamped {
            header: header(t, arm::BASE_FRAME),
            wrench: Wrench {
                force: Vector3 {
                    x: fx,
                    y: fy,
                    z: fz,
                },
                torque: Vector3::default(),
            },
        }));
    }
}

/// Runs a simulator and releases its messages in delivery order (ties in production order):
/// every message delivered by the current sample instant is released before the next sample,
/// since later samples deliver nothing earlier than their own true time.
pub struct ArmTraffic {
    sim: Simulator,
    ground_truth: bool,
    end_sim_ns: i64,
    pending: BinaryHeap<Reverse<(i64, u64, usize)>>,
    slots: Vec<Option<TimedMessage>>,
    free: Vec<usize>,
    sequence: u64,
    scratch: Vec<TimedMessage>,
    finished: bool,
}

impl ArmTraffic {
    /// Traffic of `sim` for `duration_s` simulated seconds.
    pub fn new(sim: Simulator, duration_s: f64, ground_truth: bool) -> Self {
        Self {
            end_sim_ns: sim.time_ns() + (duration_s * 1e9).round() as i64,
            sim,
            ground_truth,
            pending: BinaryHeap::new(),
            slots: Vec::new(),
            free: Vec::new(),
            sequence: 0,
            scratch: Vec::new(),
            finished: false,
        }
    }

    /// Simulated time reached, ns from t = 0.
    pub fn sim_time_ns(&self) -> i64 {
        self.sim.time_ns()
    }

    /// The simulator.
    pub fn simulator(&self) -> &Simulator {
        &self.sim
    }

    fn enqueue(&mut self, message: TimedMessage) {
        let key = message.deliver_ns;
        let slot = match self.free.pop() {
            Some(i) => {
                self.slots[i] = Some(message);
                i
            }
            None => {
                self.slots.push(Some(message));
                self.slots.len() - 1
            }
        };
        self.pending.push(Reverse((key, self.sequence, slot)));
        self.sequence += 1;
    }

    fn pop_if(&mut self, due: impl Fn(i64) -> bool) -> Option<TimedMessage> {
        let &Reverse((key, _, slot)) = self.pending.peek()?;
        if !due(key) {
            return None;
        }
        self.pending.pop();
        self.free.push(slot);
        self.slots[slot].take()
    }
}

impl Iterator for ArmTraffic {
    type Item = TimedMessage;

    fn next(&mut self) -> Option<TimedMessage> {
        loop {
            if self.finished {
                return self.pop_if(|_| true);
            }
            let horizon = arm::SIM_EPOCH_NS + self.sim.time_ns();
            if let Some(m) = self.pop_if(|t| t <= horizon) {
                return Some(m);
            }
            if self.sim.time_ns() >= self.end_sim_ns {
                self.finished = true;
                continue;
            }
            let sample = self.sim.next_sample();
            let mut scratch = std::mem::take(&mut self.scratch);
            sample_messages(&sample, self.ground_truth, &mut scratch);
            for m in scratch.drain(..) {
                self.enqueue(m);
            }
            self.scratch = scratch;
        }
    }
}
