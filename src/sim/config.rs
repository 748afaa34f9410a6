//! The simulator's options: one struct, a doc comment on every field, `with_*` builders.

use crate::sim::error::{non_negative, SimError};
use crate::sim::faults::FaultConfig;
use crate::sim::motion::MotionConfig;
use crate::sim::placements::Placement;
use crate::sim::push::PushConfig;
use crate::sim::robot::RobotSpec;

/// Lowest internal rate, Hz.
pub const MIN_INTERNAL_RATE_HZ: u32 = 500;
/// Highest internal rate, Hz.
pub const MAX_INTERNAL_RATE_HZ: u32 = 100_000;

/// Motion-capture noise on the tip pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MocapConfig {
    /// Position noise std per axis, m (default 0.3 mm).
    pub position_std_m: f64,
    /// Orientation noise std per axis of a small rotation, rad (default 0.1°).
    pub rotation_std_rad: f64,
}

impl Default for MocapConfig {
    fn default() -> Self {
        MocapConfig {
            position_std_m: 3e-4,
            rotation_std_rad: 0.1_f64.to_radians(),
        }
    }
}

/// Everything that defines a run. Same config, bit-identical samples.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// The physical arm (its build variation); default [`RobotSpec::the_arm`].
    pub robot: RobotSpec,
    /// Seed of this recording: motions, pushes, noise, bias walks, MoCap noise, fault draws.
    pub run_seed: u64,
    /// Output rate, Hz (finite, > 0, at most `internal_rate_hz`); default 50.
    pub output_rate_hz: f64,
    /// Internal (physics and IMU sampling) rate, Hz, 500..=100000; default 500.
    pub internal_rate_hz: u32,
    /// Which IMUs are emitted, in which order; default the paper's example `[1,5,9,14,18]`.
    pub placement: Placement,
    /// How the commanded pressures evolve; default random targets held 1-4 s.
    pub motion: MotionConfig,
    /// External pushes; default none.
    pub pushes: PushConfig,
    /// Faults to inject into the emitted IMU messages; default none.
    pub faults: FaultConfig,
    /// Apply the MEMS error model (noise, biases, scale, misalignment, quantisation, range);
    /// false gives ideal IMUs. Default true.
    pub sensor_errors: bool,
    /// MoCap noise on the tip pose.
    pub mocap: MocapConfig,
    /// Noise std of the reported current pressures, MPa (default 0.001).
    pub pressure_noise_std_mpa: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            robot: RobotSpec::the_arm(),
            run_seed: 0,
            output_rate_hz: 50.0,
            internal_rate_hz: MIN_INTERNAL_RATE_HZ,
            placement: Placement::default(),
            motion: MotionConfig::default(),
            pushes: PushConfig::default(),
            faults: FaultConfig::default(),
            sensor_errors: true,
            mocap: MocapConfig::default(),
            pressure_noise_std_mpa: 0.001,
        }
    }
}

impl SimConfig {
    /// The defaults: the shipped arm, run seed 0, 50 Hz out, 500 Hz inside, Z = `[1,5,9,14,18]`,
    /// random motions, no pushes, no faults.
    pub fn new() -> Self {
        Self::default()
    }

    /// Sets the robot.
    pub fn with_robot(mut self, robot: RobotSpec) -> Self {
        self.robot = robot;
        self
    }

    /// Sets the robot from a robot seed.
    pub fn with_robot_seed(self, robot_seed: u64) -> Self {
        self.with_robot(RobotSpec::from_seed(robot_seed))
    }

    /// Sets the run seed.
    pub fn with_run_seed(mut self, run_seed: u64) -> Self {
        self.run_seed = run_seed;
        self
    }

    /// Sets the output rate, Hz.
    pub fn with_output_rate_hz(mut self, hz: f64) -> Self {
        self.output_rate_hz = hz;
        self
    }

    /// Sets the internal rate, Hz.
    pub fn with_internal_rate_hz(mut self, hz: u32) -> Self {
        self.internal_rate_hz = hz;
        self
    }

    /// Sets the placement.
    pub fn with_placement(mut self, placement: Placement) -> Self {
        self.placement = placement;
        self
    }

    /// Emits these labels, in this order.
    pub fn with_labels(self, labels: &[u8]) -> Self {
        self.with_placement(Placement::Labels(labels.to_vec()))
    }

    /// Emits the paper's placement `D{d}` (1..=10).
    pub fn with_paper_placement(self, d: usize) -> Self {
        self.with_placement(Placement::Paper(d))
    }

    /// Emits all 20 mounts, in label order.
    pub fn with_all_mounts(self) -> Self {
        self.with_placement(Placement::All)
    }

    /// Sets the motion.
    pub fn with_motion(mut self, motion: MotionConfig) -> Self {
        self.motion = motion;
        self
    }

    /// Sets the pushes.
    pub fn with_pushes(mut self, pushes: PushConfig) -> Self {
        self.pushes = pushes;
        self
    }

    /// Sets the faults.
    pub fn with_faults(mut self, faults: FaultConfig) -> Self {
        self.faults = faults;
        self
    }

    /// Switches the MEMS error model on or off.
    pub fn with_sensor_errors(mut self, on: bool) -> Self {
        self.sensor_errors = on;
        self
    }

    /// Sets the MoCap noise.
    pub fn with_mocap(mut self, mocap: MocapConfig) -> Self {
        self.mocap = mocap;
        self
    }

    /// Sets the reported-pressure noise, MPa.
    pub fn with_pressure_noise_std_mpa(mut self, std: f64) -> Self {
        self.pressure_noise_std_mpa = std;
        self
    }

    /// Checks every field; returns the resolved placement.
    pub fn validate(&self) -> Result<Vec<u8>, SimError> {
        if !(MIN_INTERNAL_RATE_HZ..=MAX_INTERNAL_RATE_HZ).contains(&self.internal_rate_hz) {
            return Err(SimError::BadInternalRate(self.internal_rate_hz));
        }
        if !(self.output_rate_hz.is_finite() && self.output_rate_hz > 0.0) {
            return Err(SimError::BadOutputRate(self.output_rate_hz));
        }
        if self.output_rate_hz > self.internal_rate_hz as f64 {
            return Err(SimError::OutputAboveInternal {
                output_hz: self.output_rate_hz,
                internal_hz: self.internal_rate_hz,
            });
        }
        let labels = self.placement.resolve()?;
        self.motion.validate()?;
        self.pushes.validate()?;
        self.faults.validate()?;
        non_negative("mocap.position_std_m", self.mocap.position_std_m)?;
        non_negative("mocap.rotation_std_rad", self.mocap.rotation_std_rad)?;
        non_negative("pressure_noise_std_mpa", self.pressure_noise_std_mpa)?;
        Ok(labels)
    }
}
