//! The simulated tensegrity arm: sans-io, deterministic, caller-driven.
//!
//! A 5-layer arm of piecewise-constant-curvature segments (2 bending curvatures and an axial
//! strain each, rest length 0.2 m), driven by 40 pressures (MPa, 0..0.6) through a static map
//! with per-robot build errors, first-order valves, a damped second-order relaxation toward each
//! new equilibrium, posture-dependent gravity sag and pushes near the tip. 20 IMU mounts
//! (labels 1..=20, 4 per layer) with a MEMS error model, and a MoCap tip pose. The physics runs
//! at a fixed internal rate (>= 500 Hz); each output instant box-averages the IMU samples of its
//! period and samples the poses at the instant.
//!
//! Two seeds: the **robot** ([`RobotSpec::from_seed`]; [`RobotSpec::the_arm`] is the one the
//! shipped models are trained for) fixes the build variation; the **run** seed
//! ([`SimConfig::run_seed`]) fixes motions, pushes, noise and fault draws. Same config,
//! bit-identical samples. No I/O, clocks or threads: the caller drives it.
//!
//! Units: stamps in ns from t = 0; pressures in MPa; positions in m (base frame = layer 1's
//! bottom, z up, gravity (0, 0, -9.81)); quaternions (x, y, z, w); IMU specific force in m/s^2
//! and angular rate in rad/s, both in the IMU's own frame (REP 145; orientation unknown); forces
//! in N.
//!
//! A blocking caller (a publisher, or a recorder) pulls samples and paces them itself:
//! ```
//! use tensegrity_denkf::sim::{SimConfig, Simulator};
//!
//! let config = SimConfig::new()
//!     .with_run_seed(7)
//!     .with_output_rate_hz(10.0)
//!     .with_paper_placement(2);
//! let mut sim = Simulator::new(config)?;
//! for _ in 0..20 {
//!     let s = sim.next_sample();
//!     // publish s.imus (each at its deliver_ns), s.pressure_current, s.tip_mocap ...
//!     assert_eq!(s.imus.len(), 5);
//! }
//! assert_eq!(sim.time_ns(), 2_000_000_000);
//! # Ok::<(), tensegrity_denkf::sim::SimError>(())
//! ```
//! An event-loop caller keeps the simulator in its state and calls `next_sample` from its timer
//! (or ahead of time, holding messages until their `deliver_ns`); a controller may call
//! [`Simulator::set_pressure_command`] between samples:
//! ```
//! use tensegrity_denkf::sim::{MotionConfig, SimConfig, Simulator};
//!
//! let mut sim = Simulator::new(SimConfig::new().with_motion(MotionConfig::rest()))?;
//! let mut p = [0.0; 40];
//! p[0] = 0.5; // layer 1, cylinder 0 (toward +x)
//! sim.set_pressure_command(p)?;
//! let s = sim.by_ref().take(100).last().unwrap();
//! assert!(s.tip_true.position[0] > 0.0);
//! # Ok::<(), tensegrity_denkf::sim::SimError>(())
//! ```

/// The options: [`SimConfig`] and [`MocapConfig`].
pub mod config;
/// Valves, relaxation, gravity sag and pushes (internal).
mod dynamics;
/// Typed configuration errors.
pub mod error;
/// Fault injection on the emitted IMU messages.
pub mod faults;
/// IMU mounts and the MEMS error model (its constants are public).
pub mod imu;
/// Piecewise-constant-curvature forward kinematics.
pub mod kinematics;
/// Commanded pressures: random targets or a held vector.
pub mod motion;
/// Mount labels and the paper's placements D1..D10.
pub mod placements;
/// External pushes.
pub mod push;
/// One arm's build variation from a robot seed.
pub mod robot;
/// The output types.
pub mod sample;
/// The caller-driven simulator.
mod simulator;

pub use config::{MocapConfig, SimConfig};
pub use error::SimError;
pub use faults::{FaultConfig, FaultKind, FaultWindow};
pub use kinematics::SegmentShape;
pub use motion::MotionConfig;
pub use placements::{Placement, PAPER_PLACEMENTS};
pub use push::{PushConfig, ScriptedPush};
pub use robot::{RobotSpec, N_LAYERS, N_PRESSURES, P_MAX_MPA, THE_ARM_SEED};
pub use sample::{ImuReading, ImuStatus, Pose, Push, Sample};
pub use simulator::Simulator;
