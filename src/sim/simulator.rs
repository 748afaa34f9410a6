//! The caller-driven simulator: one call, one output instant.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::sim::config::SimConfig;
use crate::sim::dynamics::{AppliedForce, ArmState, StepConsts};
use crate::sim::error::SimError;
use crate::sim::imu::{mount_frame, ImuChannel, NoiseScale};
use crate::sim::kinematics::{forward, point_on_segment, ArmFrames, Frame, SegmentShape};
use crate::sim::motion::{check_pressures, MotionGen};
use crate::sim::placements::{check_label, layer_of, N_MOUNTS};
use crate::sim::push::{ActivePush, PushGen};
use crate::sim::robot::{RobotSpec, N_LAYERS, N_PRESSURES};
use crate::sim::sample::{ImuReading, ImuStatus, Pose, Push, Sample};

/// Random streams of a run (one ChaCha8 stream each, so that switching one feature off leaves
/// the others' draws unchanged).
mod stream {
    pub const MOTION: u64 = 1;
    pub const PUSH: u64 = 2;
    pub const MOCAP: u64 = 3;
    pub const PRESSURE: u64 = 4;
    pub const FAULTS: u64 = 5;
    /// IMU `label` uses `IMU_BASE + label`: its noise does not depend on the other IMUs placed.
    pub const IMU_BASE: u64 = 100;
}

fn run_rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(stream);
    r
}

fn pose_of(frame: &Frame) -> Pose {
    quat_pose(frame.pos, rotation_quat(&frame.rot))
}

fn rotation_quat(rot: &Matrix3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*rot))
}

fn quat_pose(pos: Vector3<f64>, q: UnitQuaternion<f64>) -> Pose {
    let c = q.coords; // (i, j, k, w)
    let s = if c.w < 0.0 { -1.0 } else { 1.0 };
    Pose {
        position: pos.into(),
        orientation: [s * c.x, s * c.y, s * c.z, s * c.w],
    }
}

/// The simulated arm. Create it with [`Simulator::new`], then call [`Simulator::next_sample`]
/// (or iterate) to advance to each output instant.
#[derive(Debug, Clone)]
pub struct Simulator {
    config: SimConfig,
    labels: Vec<u8>,
    dt: f64,
    /// Internal steps taken.
    step: u64,
    /// Outputs emitted.
    index: u64,
    consts: StepConsts,
    noise: NoiseScale,
    state: ArmState,
    frames: ArmFrames,
    motion: MotionGen,
    pushes: PushGen,
    active: Vec<ActivePush>,
    applied: Vec<AppliedForce>,
    imus: Vec<ImuChannel>,
    last_emitted: Vec<Option<([f64; 3], [f64; 3])>>,
    offsets: [i64; N_MOUNTS],
    rng_mocap: ChaCha8Rng,
    rng_pressure: ChaCha8Rng,
    rng_faults: ChaCha8Rng,
}

impl Simulator {
    /// Validates `config` and sets the arm at rest at the equilibrium of the first command.
    pub fn new(config: SimConfig) -> Result<Self, SimError> {
        let labels = config.validate()?;
        let hz = config.internal_rate_hz as f64;
        let dt = 1.0 / hz;
        let seed = config.run_seed;
        let robot = &config.robot;
        let motion = MotionGen::new(config.motion.clone(), run_rng(seed, stream::MOTION), hz);
        let pushes = PushGen::new(config.pushes.clone(), run_rng(seed, stream::PUSH), hz);
        let state = ArmState::settled(robot, &motion.command, forward);
        let frames = forward(&state.q);
        let imus = labels
            .iter()
            .map(|&l| {
                let rng = run_rng(seed, stream::IMU_BASE + l as u64);
                ImuChannel::new(l, robot, &frames, rng)
            })
            .collect();
        Ok(Simulator {
            consts: StepConsts::new(robot, dt),
            noise: NoiseScale::new(hz),
            offsets: config.faults.offsets(),
            last_emitted: vec![None; labels.len()],
            labels,
            dt,
            step: 0,
            index: 0,
            state,
            frames,
            motion,
            pushes,
            active: Vec::new(),
            applied: Vec::new(),
            imus,
            rng_mocap: run_rng(seed, stream::MOCAP),
            rng_pressure: run_rng(seed, stream::PRESSURE),
            rng_faults: run_rng(seed, stream::FAULTS),
            config,
        })
    }

    /// The configuration this run was made from.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// The arm.
    pub fn robot(&self) -> &RobotSpec {
        &self.config.robot
    }

    /// The emitted labels, in order.
    pub fn labels(&self) -> &[u8] {
        &self.labels
    }

    /// Time of the last internal step, ns from t = 0.
    pub fn time_ns(&self) -> i64 {
        self.step_time_ns(self.step)
    }

    /// Internal steps taken so far.
    pub fn internal_steps(&self) -> u64 {
        self.step
    }

    /// True segment shapes now.
    pub fn segments(&self) -> [SegmentShape; N_LAYERS] {
        std::array::from_fn(|i| SegmentShape::from_q(&self.state.q, i))
    }

    /// True tip pose now.
    pub fn tip_true(&self) -> Pose {
        pose_of(&self.frames.tip)
    }

    /// True pose of IMU `label` (placed or not) now, in the base frame.
    pub fn mount_pose(&self, label: u8) -> Result<Pose, SimError> {
        check_label(label)?;
        let mount = &self.config.robot.mounts[label as usize - 1];
        Ok(pose_of(&mount_frame(
            mount,
            &self.frames.ends[layer_of(label)],
        )))
    }

    /// Commands these pressures (MPa, each 0..=0.6) from the next internal step on; random
    /// targets stop (caller-driven control).
    pub fn set_pressure_command(&mut self, pressures: [f64; N_PRESSURES]) -> Result<(), SimError> {
        check_pressures("pressure_command", &pressures)?;
        self.motion.hold(pressures);
        Ok(())
    }

    fn step_time_ns(&self, n: u64) -> i64 {
        (n as u128 * 1_000_000_000u128 / self.config.internal_rate_hz as u128) as i64
    }

    fn internal_step(&mut self) {
        self.step += 1;
        let n = self.step;
        self.motion.update(n);
        self.pushes.active(n, &mut self.active);
        self.applied.clear();
        for a in &self.active {
            let point = point_on_segment(&self.frames, &self.state.q, N_LAYERS - 1, a.fraction);
            self.applied.push(AppliedForce {
                point,
                force: a.force,
            });
        }
        self.state.step(
            &self.config.robot,
            &self.consts,
            &self.motion.command,
            &self.frames,
            &self.applied,
            self.dt,
        );
        self.frames = forward(&self.state.q);
        let errors = self.config.sensor_errors;
        for ch in &mut self.imus {
            ch.sample(&self.frames, self.dt, &self.noise, errors);
        }
    }

    /// Advances to the next output instant and returns what is emitted there.
    pub fn next_sample(&mut self) -> Sample {
        self.index += 1;
        let t_k = (self.index as f64 * 1e9 / self.config.output_rate_hz).round() as i64;
        let first_step = self.step;
        while self.step_time_ns(self.step + 1) <= t_k {
            self.internal_step();
        }
        let faults = &self.config.faults;
        let mut imus = Vec::with_capacity(self.imus.len());
        let mut missing = Vec::new();
        let internal_steps = (self.step - first_step) as u32;
        for (ch, last) in self.imus.iter_mut().zip(self.last_emitted.iter_mut()) {
            let (acc, gyr, _) = ch.take_mean();
            let label = ch.label;
            let e = faults.effects(label, t_k);
            let dropped = faults.drop_probability > 0.0
                && self.rng_faults.random::<f64>() < faults.drop_probability;
            let jitter = if faults.stamp_jitter_std_ns > 0.0 {
                let z: f64 = StandardNormal.sample(&mut self.rng_faults);
                (z * faults.stamp_jitter_std_ns).round() as i64
            } else {
                0
            };
            if e.silent || dropped {
                missing.push(label);
                continue;
            }
            let (acc, gyr, status) = if e.nan {
                ([f64::NAN; 3], [f64::NAN; 3], ImuStatus::NaN)
            } else if e.stuck {
                let (a, g) = last.unwrap_or((acc, gyr));
                (a, g, ImuStatus::Stuck)
            } else {
                *last = Some((acc, gyr));
                let s = if e.delay_ns > 0 {
                    ImuStatus::Late
                } else {
                    ImuStatus::Ok
                };
                (acc, gyr, s)
            };
            imus.push(ImuReading {
                label,
                stamp_ns: t_k + self.offsets[label as usize - 1] + jitter,
                deliver_ns: t_k + faults.latency_ns + e.delay_ns,
                linear_acceleration: acc,
                angular_velocity: gyr,
                valid: acc.iter().chain(&gyr).all(|v| v.is_finite()),
                status,
            });
        }

        let mut pressure_current = self.state.p;
        let p_std = self.config.pressure_noise_std_mpa;
        if p_std > 0.0 {
            for p in pressure_current.iter_mut() {
                let z: f64 = StandardNormal.sample(&mut self.rng_pressure);
                *p += z * p_std;
            }
        }

        let tip = &self.frames.tip;
        let q_true = rotation_quat(&tip.rot);
        let m = self.config.mocap;
        let mut n3 = || -> Vector3<f64> {
            Vector3::from_fn(|_, _| StandardNormal.sample(&mut self.rng_mocap))
        };
        let pos_noise = n3() * m.position_std_m;
        let rot_noise = n3() * m.rotation_std_rad;
        let tip_mocap = quat_pose(
            tip.pos + pos_noise,
            q_true * UnitQuaternion::from_scaled_axis(rot_noise),
        );

        let push = match self.applied.first() {
            Some(first) => Push {
                force: self
                    .applied
                    .iter()
                    .map(|a| a.force)
                    .sum::<Vector3<f64>>()
                    .into(),
                active: true,
                point: first.point.into(),
            },
            None => Push {
                force: [0.0; 3],
                active: false,
                point: [0.0; 3],
            },
        };

        Sample {
            index: self.index,
            stamp_ns: t_k,
            internal_steps,
            imus,
            missing_labels: missing,
            pressure_command: self.motion.command,
            pressure_current,
            tip_true: quat_pose(tip.pos, q_true),
            tip_mocap,
            push,
            segments: self.segments(),
            trial: self.motion.trial,
        }
    }
}

impl Iterator for Simulator {
    type Item = Sample;

    /// Never ends: each call is [`Simulator::next_sample`].
    fn next(&mut self) -> Option<Sample> {
        Some(self.next_sample())
    }
}
