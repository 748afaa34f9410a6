//! Deterministic sample messages of the arm's topics, for the bag tests.

use tensegrity_denkf::msg::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use tensegrity_denkf::msg::geometry_msgs::{
    Point, Pose, PoseStamped, PoseWithCovariance, PoseWithCovarianceStamped, Quaternion, Transform,
    TransformStamped, Vector3, Wrench, WrenchStamped,
};
use tensegrity_denkf::msg::rosgraph_msgs::Clock;
use tensegrity_denkf::msg::sensor_msgs::Imu;
use tensegrity_denkf::msg::std_msgs::Header;
use tensegrity_denkf::msg::tf2_msgs::TFMessage;
use tensegrity_denkf::msg::{EnsembleState, PressureCommand, Time, VirtualForce};

/// A message of one of several types, with its topic.
#[derive(Debug, Clone, PartialEq)]
pub enum Sample {
    Imu(Imu),
    Pressure(PressureCommand),
    Mocap(PoseStamped),
    Pose(PoseWithCovarianceStamped),
    Ensemble(EnsembleState),
    Force(VirtualForce),
    Wrench(WrenchStamped),
    Diagnostics(DiagnosticArray),
    Tf(TFMessage),
    Clock(Clock),
}

fn header(t_ns: i64, frame: &str) -> Header {
    Header {
        stamp: Time::from_nanos(t_ns),
        frame_id: frame.to_string(),
    }
}

fn v3(a: f64, b: f64, c: f64) -> Vector3 {
    Vector3 { x: a, y: b, z: c }
}

/// `n` samples cycling through the types, at 10 ms steps from `t0_ns`, as (topic, log time, msg).
pub fn samples(n: usize, t0_ns: i64) -> Vec<(&'static str, u64, Sample)> {
    (0..n)
        .map(|i| {
            let t = t0_ns + i as i64 * 10_000_000;
            let f = i as f64;
            let s = match i % 10 {
                0 => (
                    "/imu/l1",
                    Sample::Imu(Imu {
                        header: header(t, "imu_1"),
                        orientation: Quaternion::default(),
                        orientation_covariance: [-1.0, 0., 0., 0., 0., 0., 0., 0., 0.],
                        angular_velocity: v3(0.01 * f, -0.02, 0.003),
                        angular_velocity_covariance: [1e-6; 9],
                        linear_acceleration: v3(0.1, 9.81 - 0.001 * f, -0.2),
                        linear_acceleration_covariance: [2e-4; 9],
                    }),
                ),
                1 => (
                    "/pressure/command",
                    Sample::Pressure(PressureCommand {
                        header: header(t, "base"),
                        pressures: (0..40).map(|k| 1000.0 * k as f64 + f).collect(),
                    }),
                ),
                2 => (
                    "/mocap/tip",
                    Sample::Mocap(PoseStamped {
                        header: header(t, "world"),
                        pose: Pose {
                            position: Point {
                                x: 0.1,
                                y: -0.2,
                                z: 0.9 + 1e-4 * f,
                            },
                            orientation: Quaternion {
                                x: 0.0,
                                y: 0.0,
                                z: 0.6,
                                w: 0.8,
                            },
                        },
                    }),
                ),
                3 => {
                    let mut covariance = [0.0; 36];
                    for (k, c) in covariance.iter_mut().enumerate() {
                        *c = k as f64 * 1e-3 + f;
                    }
                    (
                        "/denkf/pose",
                        Sample::Pose(PoseWithCovarianceStamped {
                            header: header(t, "base"),
                            pose: PoseWithCovariance {
                                pose: Pose::default(),
                                covariance,
                            },
                        }),
                    )
                }
                4 => (
                    "/denkf/ensemble",
                    Sample::Ensemble(EnsembleState {
                        header: header(t, "base"),
                        ensemble_size: 2,
                        state_dim: 7,
                        rate_hz: 30.0,
                        used_observation: i % 20 == 4,
                        mean: vec![0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0],
                        covariance: (0..49).map(|k| k as f64).collect(),
                        members: (0..14).map(|k| -(k as f64) * f).collect(),
                    }),
                ),
                5 => (
                    "/denkf/virtual_force",
                    Sample::Force(VirtualForce {
                        header: header(t, "base"),
                        delta: 12.5 + f,
                        p: 10.0,
                        position_scale: 1000.0,
                        residual: vec![1e-3, 0.0, -2e-3, 0.0, 0.0, 0.0, 0.0],
                        contact_score: 0.75 + f,
                        contact_threshold: 100.0,
                        contact: false,
                    }),
                ),
                6 => (
                    "/sim/push",
                    Sample::Wrench(WrenchStamped {
                        header: header(t, "tip"),
                        wrench: Wrench {
                            force: v3(f, 0.0, -1.0),
                            torque: v3(0.0, 0.0, 0.0),
                        },
                    }),
                ),
                7 => (
                    "/diagnostics",
                    Sample::Diagnostics(DiagnosticArray {
                        header: header(t, ""),
                        status: vec![DiagnosticStatus {
                            level: DiagnosticStatus::WARN,
                            name: "denkf: inputs".into(),
                            message: format!("{i} drops"),
                            hardware_id: "arm".into(),
                            values: vec![
                                KeyValue {
                                    key: "rate".into(),
                                    value: "30.0".into(),
                                },
                                KeyValue {
                                    key: "é".into(),
                                    value: String::new(),
                                },
                            ],
                        }],
                    }),
                ),
                8 => (
                    "/tf",
                    Sample::Tf(TFMessage {
                        transforms: vec![TransformStamped {
                            header: header(t, "base"),
                            child_frame_id: "tip".into(),
                            transform: Transform {
                                translation: v3(0.0, 0.1, f),
                                rotation: Quaternion::default(),
                            },
                        }],
                    }),
                ),
                _ => (
                    "/clock",
                    Sample::Clock(Clock {
                        clock: Time::from_nanos(t),
                    }),
                ),
            };
            (s.0, t as u64, s.1)
        })
        .collect()
}

/// Calls `$body` with `$msg` bound to the inner message of a [`Sample`].
#[macro_export]
macro_rules! with_sample {
    ($sample:expr, $msg:ident => $body:expr) => {
        match $sample {
            Sample::Imu($msg) => $body,
            Sample::Pressure($msg) => $body,
            Sample::Mocap($msg) => $body,
            Sample::Pose($msg) => $body,
            Sample::Ensemble($msg) => $body,
            Sample::Force($msg) => $body,
            Sample::Wrench($msg) => $body,
            Sample::Diagnostics($msg) => $body,
            Sample::Tf($msg) => $body,
            Sample::Clock($msg) => $body,
        }
    };
}
