//! IMU mounts and the MEMS error model.
//!
//! Each internal step, every emitted IMU takes one sample (its output data rate is the internal
//! rate): the true specific force `f = R^T (a - g)` (g = (0, 0, -9.81) in the base frame, `a` the
//! second difference of the mount's position) and the body rate `w` (from `R_prev^T R`), both in
//! the IMU frame. The measurement is
//! `y = T (x) + b_turn_on + b_walk + n`, clipped to the range and quantised to 16 bits, where `T`
//! is scale and misalignment (per robot), `b_turn_on` per robot, `b_walk` a random walk starting
//! at zero each run and `n` white noise of the given density at the sample rate
//! (`std = density * sqrt(rate / 2)`). Outputs are box averages of these samples over each output
//! period, so the noise density is preserved. The signals lag the pose by at most one internal
//! step.

use std::f64::consts::PI;

use nalgebra::{Matrix3, Vector3};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::sim::kinematics::{body_rate, ArmFrames, Frame};
use crate::sim::placements::layer_of;
use crate::sim::robot::{ImuBuild, MountSpec, RobotSpec, GRAVITY_MPS2};

/// Standard gravity used for the accelerometer's range, m/s^2.
pub const STANDARD_GRAVITY: f64 = 9.80665;
/// Accelerometer white noise density, m/s^2/sqrt(Hz) (150 ug/sqrt(Hz)).
pub const ACCEL_NOISE_DENSITY: f64 = 150e-6 * STANDARD_GRAVITY;
/// Gyroscope white noise density, rad/s/sqrt(Hz) (0.007 deg/s/sqrt(Hz)).
pub const GYRO_NOISE_DENSITY: f64 = 0.007 * PI / 180.0;
/// Accelerometer turn-on bias std per axis, m/s^2 (about 1.5 mg; drawn per robot).
pub const ACCEL_BIAS_STD: f64 = 0.015;
/// Gyroscope turn-on bias std per axis, rad/s (0.2 deg/s; drawn per robot).
pub const GYRO_BIAS_STD: f64 = 0.2 * PI / 180.0;
/// Largest turn-on accelerometer bias per axis (draws are clipped to 3 std), m/s^2.
pub const ACCEL_BIAS_BOUND: f64 = 3.0 * ACCEL_BIAS_STD;
/// Largest turn-on gyroscope bias per axis (draws are clipped to 3 std), rad/s.
pub const GYRO_BIAS_BOUND: f64 = 3.0 * GYRO_BIAS_STD;
/// Accelerometer bias random walk, m/s^2/sqrt(s) (per run).
pub const ACCEL_BIAS_WALK: f64 = 2e-4;
/// Gyroscope bias random walk, rad/s/sqrt(s) (per run).
pub const GYRO_BIAS_WALK: f64 = 2e-5;
/// Accelerometer scale error std (per robot, clipped to 3 std).
pub const ACCEL_SCALE_STD: f64 = 0.0015;
/// Gyroscope scale error std (per robot, clipped to 3 std).
pub const GYRO_SCALE_STD: f64 = 0.003;
/// Axis misalignment std (each off-diagonal term, per robot, clipped to 3 std), rad.
pub const MISALIGNMENT_STD_RAD: f64 = 0.1 * PI / 180.0;
/// Accelerometer full scale, m/s^2 (+-4 g).
pub const ACCEL_RANGE: f64 = 4.0 * STANDARD_GRAVITY;
/// Gyroscope full scale, rad/s (+-500 deg/s).
pub const GYRO_RANGE: f64 = 500.0 * PI / 180.0;
/// Accelerometer quantisation step (16 bits over +-4 g), m/s^2.
pub const ACCEL_LSB: f64 = 2.0 * ACCEL_RANGE / 65536.0;
/// Gyroscope quantisation step (16 bits over +-500 deg/s), rad/s.
pub const GYRO_LSB: f64 = 2.0 * GYRO_RANGE / 65536.0;

fn quantise(x: f64, lsb: f64) -> f64 {
    (x / lsb).round().clamp(-32768.0, 32767.0) * lsb
}

fn normal3(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    Vector3::new(
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
    )
}

/// Noise amplitudes for one internal rate.
#[derive(Debug, Clone, Copy)]
pub(crate) struct NoiseScale {
    accel_white: f64,
    gyro_white: f64,
    accel_walk: f64,
    gyro_walk: f64,
}

impl NoiseScale {
    pub fn new(internal_hz: f64) -> Self {
        let dt = 1.0 / internal_hz;
        NoiseScale {
            accel_white: ACCEL_NOISE_DENSITY * (internal_hz / 2.0).sqrt(),
            gyro_white: GYRO_NOISE_DENSITY * (internal_hz / 2.0).sqrt(),
            accel_walk: ACCEL_BIAS_WALK * dt.sqrt(),
            gyro_walk: GYRO_BIAS_WALK * dt.sqrt(),
        }
    }
}

/// One emitted IMU: its mount, history for the finite differences, errors and the running
/// average of the current output period.
#[derive(Debug, Clone)]
pub(crate) struct ImuChannel {
    pub label: u8,
    layer: usize,
    mount: MountSpec,
    build: ImuBuild,
    rng: ChaCha8Rng,
    p1: Vector3<f64>,
    p2: Vector3<f64>,
    r1: Matrix3<f64>,
    walk_acc: Vector3<f64>,
    walk_gyr: Vector3<f64>,
    sum_acc: Vector3<f64>,
    sum_gyr: Vector3<f64>,
    count: u32,
    last_acc: [f64; 3],
    last_gyr: [f64; 3],
}

impl ImuChannel {
    /// A channel at rest at `frames`, with its own noise stream.
    pub fn new(label: u8, robot: &RobotSpec, frames: &ArmFrames, rng: ChaCha8Rng) -> Self {
        let mount = robot.mounts[label as usize - 1];
        let build = robot.imus[label as usize - 1];
        let layer = layer_of(label);
        let pose = mount_frame(&mount, &frames.ends[layer]);
        ImuChannel {
            label,
            layer,
            mount,
            build,
            rng,
            p1: pose.pos,
            p2: pose.pos,
            r1: pose.rot,
            walk_acc: Vector3::zeros(),
            walk_gyr: Vector3::zeros(),
            sum_acc: Vector3::zeros(),
            sum_gyr: Vector3::zeros(),
            count: 0,
            last_acc: [f64::NAN; 3],
            last_gyr: [f64::NAN; 3],
        }
    }

    /// Takes one internal sample at the (new) pose `frames`.
    pub fn sample(&mut self, frames: &ArmFrames, dt: f64, noise: &NoiseScale, errors: bool) {
        let pose = mount_frame(&self.mount, &frames.ends[self.layer]);
        let acc = (pose.pos - 2.0 * self.p1 + self.p2) / (dt * dt);
        let gravity = Vector3::new(0.0, 0.0, -GRAVITY_MPS2);
        let f = self.r1.transpose() * (acc - gravity);
        let w = body_rate(&self.r1, &pose.rot, dt);
        self.p2 = self.p1;
        self.p1 = pose.pos;
        self.r1 = pose.rot;
        let (f, w) = if errors {
            let na = normal3(&mut self.rng);
            let ng = normal3(&mut self.rng);
            let wa = normal3(&mut self.rng);
            let wg = normal3(&mut self.rng);
            self.walk_acc += wa * noise.accel_walk;
            self.walk_gyr += wg * noise.gyro_walk;
            let f = self.build.accel_matrix * f
                + self.build.accel_bias
                + self.walk_acc
                + na * noise.accel_white;
            let w = self.build.gyro_matrix * w
                + self.build.gyro_bias
                + self.walk_gyr
                + ng * noise.gyro_white;
            (
                f.map(|x| quantise(x, ACCEL_LSB)),
                w.map(|x| quantise(x, GYRO_LSB)),
            )
        } else {
            (f, w)
        };
        self.sum_acc += f;
        self.sum_gyr += w;
        self.count += 1;
    }

    /// The box average since the last call (accel m/s^2, gyro rad/s) and the number of samples
    /// in it; an empty period repeats the previous average.
    pub fn take_mean(&mut self) -> ([f64; 3], [f64; 3], u32) {
        let n = self.count;
        if n > 0 {
            let inv = 1.0 / n as f64;
            self.last_acc = (self.sum_acc * inv).into();
            self.last_gyr = (self.sum_gyr * inv).into();
        }
        self.sum_acc = Vector3::zeros();
        self.sum_gyr = Vector3::zeros();
        self.count = 0;
        (self.last_acc, self.last_gyr, n)
    }
}

/// Pose of an IMU in the base frame, given its layer's end frame.
pub fn mount_frame(mount: &MountSpec, layer_end: &Frame) -> Frame {
    layer_end.compose(&Frame {
        rot: mount.rotation,
        pos: mount.offset,
    })
}
