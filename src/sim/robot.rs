//! One physical arm: its nominal geometry and its build variation, drawn from a robot seed.
//!
//! Nominal numbers (chosen to be credible for a ~1 m pneumatic tensegrity arm):
//! - 5 layers of rest length 0.2 m (arm 1.0 m, plus a 0.05 m hand to the tip), 0.35 kg each,
//!   0.15 kg hand.
//! - 8 cylinders per layer at 45° spacing, pressures 0..0.6 MPa (gauge). A single cylinder bends
//!   its layer toward itself at 1.6 rad/m per MPa; the layer's mean pressure shortens it by
//!   0.035 per MPa (the stiff cables keep the length nearly fixed) and stiffens it
//!   (x(1 + 0.8 p_mean / p_max) against external loads). Bending saturates softly at 3.5 rad/m
//!   (tanh); 8 % of each layer's bending couples into its neighbours; each cylinder's gain varies
//!   mildly with its own pressure.
//! - Valves: first-order lag, time constant 80 ms +- 15 % per cylinder (clamped to 50..110 ms),
//!   with a flow limit of 1.5 MPa/s +- 10 % on the pressure rate (large steps ramp).
//! - Relaxation: second order, bending 0.9 Hz +- 8 % with damping ratio 0.6 +- 0.03 (about 9 %
//!   overshoot), axial 4 Hz with damping 0.8.
//! - Compliance: 0.02 rad/m per N m of bending moment at a segment's base, 2e-4 strain per N of
//!   axial force (gravity sag and pushes both act through it).
//!
//! Build variation per robot seed: cylinder gains (8 %), cylinder angles (2°), gain nonlinearity,
//! coupling, rest curvature (0.12 rad/m per axis), rest strain (0.3 %), saturation, dynamics,
//! compliance, masses, valve time constants, IMU mounting rotations (2° per axis) and positions
//! (1 mm), IMU scale (0.15 % accel, 0.3 % gyro), misalignment (0.1°) and turn-on biases.

use std::f64::consts::PI;

use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::sim::imu::{
    ACCEL_BIAS_STD, ACCEL_SCALE_STD, GYRO_BIAS_STD, GYRO_SCALE_STD, MISALIGNMENT_STD_RAD,
};
use crate::sim::kinematics::{SegmentShape, N_Q};
use crate::sim::placements::{strut_of, N_MOUNTS};

/// Number of layers (PCC segments).
pub const N_LAYERS: usize = 5;
/// Cylinders per layer.
pub const CYLINDERS_PER_LAYER: usize = 8;
/// Number of pressures (the action), 8 per layer; index `8 * layer + cylinder`.
pub const N_PRESSURES: usize = N_LAYERS * CYLINDERS_PER_LAYER;
/// Rest length of one segment, m.
pub const SEGMENT_LENGTH_M: f64 = 0.2;
/// Hand length from the last layer's end to the tip (the MoCap marker frame), m.
pub const TIP_OFFSET_M: f64 = 0.05;
/// Radius of the IMU mounts around a layer's axis, m.
pub const MOUNT_RADIUS_M: f64 = 0.045;
/// Nominal tilt of a strut-mounted IMU about its radial axis (tensegrity struts lean), rad.
pub const STRUT_TILT_RAD: f64 = 25.0 * PI / 180.0;
/// Largest pressure, MPa (gauge). Pressures are carried in MPa throughout the simulator.
pub const P_MAX_MPA: f64 = 0.6;
/// Gravity magnitude, m/s^2; gravity is (0, 0, -GRAVITY) in the base frame.
pub const GRAVITY_MPS2: f64 = 9.81;
/// The default robot seed: [`RobotSpec::the_arm`], the arm the shipped models are trained for.
pub const THE_ARM_SEED: u64 = 0x7E45_E6A1_2023_0005;

/// Nominal angle of cylinder `j` (0..8) around its layer's axis, rad.
pub fn cylinder_angle(j: usize) -> f64 {
    j as f64 * PI / 4.0
}

/// Dynamic and compliance parameters of one segment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegmentParams {
    /// Bending natural frequency at zero pressure, rad/s.
    pub omega_bend: f64,
    /// Bending damping ratio.
    pub zeta_bend: f64,
    /// Axial natural frequency, rad/s.
    pub omega_axial: f64,
    /// Axial damping ratio.
    pub zeta_axial: f64,
    /// Bending compliance at zero pressure, rad/m per N m.
    pub compliance_bend: f64,
    /// Axial compliance, strain per N.
    pub compliance_axial: f64,
    /// Stiffening by the layer's mean pressure: stiffness x (1 + gain p_mean / P_MAX_MPA).
    pub stiffening: f64,
    /// Soft saturation of the actuated bending, rad/m.
    pub bend_saturation: f64,
}

/// Where an IMU sits on its layer's end frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MountSpec {
    /// Origin of the IMU in its layer's end frame, m.
    pub offset: Vector3<f64>,
    /// IMU axes in its layer's end frame (nominal strut frame times the mounting error).
    pub rotation: Matrix3<f64>,
}

/// Build errors of one IMU (fixed per robot).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuBuild {
    /// Accelerometer scale and misalignment: `measured = accel_matrix * true + bias`.
    pub accel_matrix: Matrix3<f64>,
    /// Gyroscope scale and misalignment.
    pub gyro_matrix: Matrix3<f64>,
    /// Accelerometer turn-on bias, m/s^2 (|each axis| <= 3 sigma).
    pub accel_bias: Vector3<f64>,
    /// Gyroscope turn-on bias, rad/s (|each axis| <= 3 sigma).
    pub gyro_bias: Vector3<f64>,
}

/// One physical arm. Same seed, same arm.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotSpec {
    seed: u64,
    /// Rows `2 i` (kx) and `2 i + 1` (ky) of layer i's actuated bending, rad/m per effective MPa.
    pub(crate) bend_rows: [[f64; N_PRESSURES]; 2 * N_LAYERS],
    /// Axial strain per effective MPa of each cylinder of its own layer (negative: shortening).
    pub(crate) axial_gain: [f64; N_PRESSURES],
    /// Per-cylinder gain nonlinearity: `p_eff = p (1 + beta (p / P_MAX - 0.5))`.
    pub(crate) cyl_beta: [f64; N_PRESSURES],
    /// Rest configuration (kx, ky, strain per layer) at zero pressure and no load.
    pub(crate) rest: [f64; N_Q],
    /// Strain lost to bending: `strain -= shortening * (|k| L0)^2`.
    pub(crate) shortening: f64,
    pub(crate) segments: [SegmentParams; N_LAYERS],
    /// Valve time constant of each cylinder, s.
    pub(crate) valve_tau: [f64; N_PRESSURES],
    /// Largest pressure rate of each cylinder (valve flow limit), MPa/s.
    pub(crate) valve_slew: [f64; N_PRESSURES],
    /// Mass lumped at each layer's end, kg.
    pub(crate) masses: [f64; N_LAYERS],
    /// Mass lumped at the tip, kg.
    pub(crate) tip_mass: f64,
    pub(crate) mounts: [MountSpec; N_MOUNTS],
    pub(crate) imus: [ImuBuild; N_MOUNTS],
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

/// A normal draw with standard deviation `std`, clipped to +-3 std.
pub(crate) fn clipped(rng: &mut ChaCha8Rng, std: f64) -> f64 {
    (normal(rng) * std).clamp(-3.0 * std, 3.0 * std)
}

fn small_rotation(rng: &mut ChaCha8Rng, std: f64) -> Matrix3<f64> {
    let v = Vector3::new(clipped(rng, std), clipped(rng, std), clipped(rng, std));
    *Rotation3::new(v).matrix()
}

fn scale_misalignment(rng: &mut ChaCha8Rng, scale_std: f64) -> Matrix3<f64> {
    let mut m = Matrix3::identity();
    for r in 0..3 {
        for c in 0..3 {
            m[(r, c)] = if r == c {
                1.0 + clipped(rng, scale_std)
            } else {
                clipped(rng, MISALIGNMENT_STD_RAD)
            };
        }
    }
    m
}

impl RobotSpec {
    /// The arm the shipped models are trained for (robot seed [`THE_ARM_SEED`]).
    pub fn the_arm() -> Self {
        Self::from_seed(THE_ARM_SEED)
    }

    /// Draws a robot's build variation from `seed`.
    pub fn from_seed(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let deg = PI / 180.0;

        // Static map: own-layer bending per cylinder, then neighbour coupling.
        let mut own = [[[0.0; N_PRESSURES]; 2]; N_LAYERS];
        let mut axial_gain = [0.0; N_PRESSURES];
        let mut cyl_beta = [0.0; N_PRESSURES];
        for (layer, own_rows) in own.iter_mut().enumerate() {
            for j in 0..CYLINDERS_PER_LAYER {
                let idx = layer * CYLINDERS_PER_LAYER + j;
                let gain = 1.6 * (1.0 + clipped(&mut rng, 0.08));
                let phi = cylinder_angle(j) + clipped(&mut rng, 2.0 * deg);
                // Bending toward the cylinder at phi: tangent tilts to (cos, sin), k = (-sin, cos).
                own_rows[0][idx] = -gain * phi.sin();
                own_rows[1][idx] = gain * phi.cos();
                axial_gain[idx] =
                    -0.035 / CYLINDERS_PER_LAYER as f64 * (1.0 + clipped(&mut rng, 0.1));
                cyl_beta[idx] = 0.15 + clipped(&mut rng, 0.05);
            }
        }
        let mut bend_rows = [[0.0; N_PRESSURES]; 2 * N_LAYERS];
        for layer in 0..N_LAYERS {
            for axis in 0..2 {
                let row = &mut bend_rows[2 * layer + axis];
                for (c, v) in row.iter_mut().enumerate() {
                    *v += own[layer][axis][c];
                }
                for nb in [layer.wrapping_sub(1), layer + 1] {
                    if nb < N_LAYERS {
                        let cpl = 0.08 * (1.0 + clipped(&mut rng, 0.2));
                        for (c, v) in row.iter_mut().enumerate() {
                            *v += cpl * own[nb][axis][c];
                        }
                    }
                }
            }
        }
        let mut rest = [0.0; N_Q];
        for layer in 0..N_LAYERS {
            rest[3 * layer] = clipped(&mut rng, 0.12);
            rest[3 * layer + 1] = clipped(&mut rng, 0.12);
            rest[3 * layer + 2] = clipped(&mut rng, 0.003);
        }
        let shortening = 0.02 * (1.0 + clipped(&mut rng, 0.2));

        let segments = std::array::from_fn(|_| SegmentParams {
            omega_bend: 2.0 * PI * 0.9 * (1.0 + clipped(&mut rng, 0.08)),
            zeta_bend: 0.6 + clipped(&mut rng, 0.03),
            omega_axial: 2.0 * PI * 4.0 * (1.0 + clipped(&mut rng, 0.08)),
            zeta_axial: 0.8 + clipped(&mut rng, 0.03),
            compliance_bend: 0.02 * (1.0 + clipped(&mut rng, 0.1)),
            compliance_axial: 2e-4 * (1.0 + clipped(&mut rng, 0.1)),
            stiffening: 0.8 * (1.0 + clipped(&mut rng, 0.1)),
            bend_saturation: 3.5 * (1.0 + clipped(&mut rng, 0.05)),
        });
        let valve_tau =
            std::array::from_fn(|_| (0.08 * (1.0 + clipped(&mut rng, 0.15))).clamp(0.05, 0.11));
        let valve_slew = std::array::from_fn(|_| 1.5 * (1.0 + clipped(&mut rng, 0.1)));
        let masses = std::array::from_fn(|_| 0.35 * (1.0 + clipped(&mut rng, 0.05)));
        let tip_mass = 0.15 * (1.0 + clipped(&mut rng, 0.05));

        let mounts = std::array::from_fn(|m| {
            let label = m as u8 + 1;
            let psi = strut_of(label) as f64 * PI / 2.0;
            let radial = *Rotation3::from_axis_angle(&Vector3::z_axis(), psi).matrix();
            let tilt = *Rotation3::from_axis_angle(&Vector3::x_axis(), STRUT_TILT_RAD).matrix();
            let err = small_rotation(&mut rng, 2.0 * deg);
            let pos_err = Vector3::new(
                clipped(&mut rng, 1e-3),
                clipped(&mut rng, 1e-3),
                clipped(&mut rng, 1e-3),
            );
            MountSpec {
                offset: radial * Vector3::new(MOUNT_RADIUS_M, 0.0, 0.0) + pos_err,
                rotation: radial * tilt * err,
            }
        });
        let imus = std::array::from_fn(|_| ImuBuild {
            accel_matrix: scale_misalignment(&mut rng, ACCEL_SCALE_STD),
            gyro_matrix: scale_misalignment(&mut rng, GYRO_SCALE_STD),
            accel_bias: Vector3::new(
                clipped(&mut rng, ACCEL_BIAS_STD),
                clipped(&mut rng, ACCEL_BIAS_STD),
                clipped(&mut rng, ACCEL_BIAS_STD),
            ),
            gyro_bias: Vector3::new(
                clipped(&mut rng, GYRO_BIAS_STD),
                clipped(&mut rng, GYRO_BIAS_STD),
                clipped(&mut rng, GYRO_BIAS_STD),
            ),
        });
        RobotSpec {
            seed,
            bend_rows,
            axial_gain,
            cyl_beta,
            rest,
            shortening,
            segments,
            valve_tau,
            valve_slew,
            masses,
            tip_mass,
            mounts,
            imus,
        }
    }

    /// The robot seed this arm was drawn from.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Static equilibrium of each segment under `pressures` (MPa), without gravity or pushes.
    pub fn equilibrium(&self, pressures: &[f64; N_PRESSURES]) -> [SegmentShape; N_LAYERS] {
        let mut q = [0.0; N_Q];
        let mut stiff = [0.0; N_LAYERS];
        self.equilibrium_into(pressures, &mut q, &mut stiff);
        std::array::from_fn(|i| SegmentShape::from_q(&q, i))
    }

    /// Static map: packed equilibrium configuration and each layer's stiffness factor (>= 1).
    pub(crate) fn equilibrium_into(
        &self,
        pressures: &[f64; N_PRESSURES],
        q: &mut [f64; N_Q],
        stiffness: &mut [f64; N_LAYERS],
    ) {
        let mut p_eff = [0.0; N_PRESSURES];
        for ((e, &p), &b) in p_eff.iter_mut().zip(pressures).zip(&self.cyl_beta) {
            *e = p * (1.0 + b * (p / P_MAX_MPA - 0.5));
        }
        for layer in 0..N_LAYERS {
            let sp = &self.segments[layer];
            let dot = |row: &[f64; N_PRESSURES]| -> f64 {
                row.iter().zip(&p_eff).map(|(a, b)| a * b).sum()
            };
            let bx = dot(&self.bend_rows[2 * layer]);
            let by = dot(&self.bend_rows[2 * layer + 1]);
            let mag = (bx * bx + by * by).sqrt();
            let sat = if mag > 1e-12 {
                sp.bend_saturation * (mag / sp.bend_saturation).tanh() / mag
            } else {
                1.0
            };
            let kx = self.rest[3 * layer] + sat * bx;
            let ky = self.rest[3 * layer + 1] + sat * by;
            let lay = layer * CYLINDERS_PER_LAYER..(layer + 1) * CYLINDERS_PER_LAYER;
            let axial: f64 = self.axial_gain[lay.clone()]
                .iter()
                .zip(&p_eff[lay.clone()])
                .map(|(a, b)| a * b)
                .sum();
            let bend_len = (kx * kx + ky * ky).sqrt() * SEGMENT_LENGTH_M;
            q[3 * layer] = kx;
            q[3 * layer + 1] = ky;
            q[3 * layer + 2] =
                self.rest[3 * layer + 2] + axial - self.shortening * bend_len * bend_len;
            let p_mean: f64 = pressures[lay].iter().sum::<f64>() / CYLINDERS_PER_LAYER as f64;
            stiffness[layer] = 1.0 + sp.stiffening * (p_mean / P_MAX_MPA).max(0.0);
        }
    }

    /// Dynamic and compliance parameters of each segment.
    pub fn segment_params(&self) -> &[SegmentParams; N_LAYERS] {
        &self.segments
    }

    /// Flow limit of each cylinder's valve, MPa/s.
    pub fn valve_slew_limits(&self) -> &[f64; N_PRESSURES] {
        &self.valve_slew
    }

    /// Valve time constant of each cylinder, s.
    pub fn valve_time_constants(&self) -> &[f64; N_PRESSURES] {
        &self.valve_tau
    }

    /// Where IMU `label` (1..=20) sits, or `None` for a bad label.
    pub fn mount(&self, label: u8) -> Option<&MountSpec> {
        (1..=N_MOUNTS as u8)
            .contains(&label)
            .then(|| &self.mounts[label as usize - 1])
    }

    /// Build errors of IMU `label` (1..=20), or `None` for a bad label.
    pub fn imu_build(&self, label: u8) -> Option<&ImuBuild> {
        (1..=N_MOUNTS as u8)
            .contains(&label)
            .then(|| &self.imus[label as usize - 1])
    }
}
