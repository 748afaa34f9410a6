//! Valves, relaxation toward the static equilibrium, gravity sag and pushes.
//!
//! Per internal step (`dt`):
//! 1. valves: `p += clamp((p_cmd - p) (1 - exp(-dt / tau)), +-slew dt)` (exact first-order lag,
//!    with the valve's flow limit bounding the pressure rate on large steps);
//! 2. target: `q* = map(p) + C(p) * loads(current pose)`, where the loads are the gravity moment of
//!    the distal masses and the push moments about each segment's base, expressed in that base
//!    frame (bending) and the distal force along its axis (strain); the compliance falls as the
//!    layer's mean pressure stiffens it;
//! 3. relaxation: `q'' = w^2 (q* - q) - 2 zeta w q'`, semi-implicit Euler (`v` first, then `q`),
//!    `w` growing with stiffness as `sqrt`.

use nalgebra::Vector3;

use crate::sim::kinematics::{ArmFrames, N_Q};
use crate::sim::robot::{RobotSpec, GRAVITY_MPS2, N_LAYERS, N_PRESSURES};

/// A force applied at a point, both in the base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct AppliedForce {
    /// Application point, m.
    pub point: Vector3<f64>,
    /// Force, N.
    pub force: Vector3<f64>,
}

/// The arm's physical state.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ArmState {
    /// Configuration `[kx, ky, strain] x 5`.
    pub q: [f64; N_Q],
    /// Its rate of change.
    pub v: [f64; N_Q],
    /// Current (valve) pressures, MPa.
    pub p: [f64; N_PRESSURES],
    /// Static equilibrium of the current pressures (no load).
    pub q_eq: [f64; N_Q],
    /// Stiffness factor of each layer.
    pub stiffness: [f64; N_LAYERS],
}

/// Per-run constants derived from the robot and the step.
#[derive(Debug, Clone)]
pub(crate) struct StepConsts {
    valve_alpha: [f64; N_PRESSURES],
    valve_max_step: [f64; N_PRESSURES],
}

impl StepConsts {
    pub fn new(robot: &RobotSpec, dt: f64) -> Self {
        StepConsts {
            valve_alpha: std::array::from_fn(|i| 1.0 - (-dt / robot.valve_tau[i]).exp()),
            valve_max_step: std::array::from_fn(|i| robot.valve_slew[i] * dt),
        }
    }
}

impl ArmState {
    /// At rest at the static equilibrium of `pressures`, sag included (a fixed-point iteration).
    pub fn settled(
        robot: &RobotSpec,
        pressures: &[f64; N_PRESSURES],
        forward: impl Fn(&[f64; N_Q]) -> ArmFrames,
    ) -> Self {
        let mut s = ArmState {
            q: [0.0; N_Q],
            v: [0.0; N_Q],
            p: *pressures,
            q_eq: [0.0; N_Q],
            stiffness: [1.0; N_LAYERS],
        };
        robot.equilibrium_into(&s.p, &mut s.q_eq, &mut s.stiffness);
        s.q = s.q_eq;
        let mut dq = [0.0; N_Q];
        for _ in 0..30 {
            let frames = forward(&s.q);
            load_offsets(robot, &frames, &s.stiffness, &[], &mut dq);
            for ((q, &e), &d) in s.q.iter_mut().zip(&s.q_eq).zip(&dq) {
                *q = e + d;
            }
        }
        s
    }

    /// One step of valves and relaxation; `frames` is the pose before the step.
    pub fn step(
        &mut self,
        robot: &RobotSpec,
        consts: &StepConsts,
        command: &[f64; N_PRESSURES],
        frames: &ArmFrames,
        pushes: &[AppliedForce],
        dt: f64,
    ) {
        let valves = consts.valve_alpha.iter().zip(&consts.valve_max_step);
        for ((p, &c), (&a, &m)) in self.p.iter_mut().zip(command).zip(valves) {
            *p += ((c - *p) * a).clamp(-m, m);
        }
        robot.equilibrium_into(&self.p, &mut self.q_eq, &mut self.stiffness);
        let mut dq = [0.0; N_Q];
        load_offsets(robot, frames, &self.stiffness, pushes, &mut dq);
        for layer in 0..N_LAYERS {
            let sp = &robot.segments[layer];
            let wb = sp.omega_bend * self.stiffness[layer].sqrt();
            for c in 0..3 {
                let i = 3 * layer + c;
                let (w, z) = if c < 2 {
                    (wb, sp.zeta_bend)
                } else {
                    (sp.omega_axial, sp.zeta_axial)
                };
                let target = self.q_eq[i] + dq[i];
                let acc = w * w * (target - self.q[i]) - 2.0 * z * w * self.v[i];
                self.v[i] += acc * dt;
                self.q[i] += self.v[i] * dt;
            }
        }
    }
}

/// Configuration offsets caused by gravity and the given forces at the pose `frames`.
///
/// All pushes are taken to act distal to every segment's base (they are applied on the last
/// layer).
pub(crate) fn load_offsets(
    robot: &RobotSpec,
    frames: &ArmFrames,
    stiffness: &[f64; N_LAYERS],
    pushes: &[AppliedForce],
    dq: &mut [f64; N_Q],
) {
    let g = Vector3::new(0.0, 0.0, -GRAVITY_MPS2);
    // Distal sums from the tip: mass and mass-weighted position.
    let mut mass = robot.tip_mass;
    let mut first_moment = frames.tip.pos * robot.tip_mass;
    let push_force: Vector3<f64> = pushes.iter().map(|f| f.force).sum();
    for layer in (0..N_LAYERS).rev() {
        mass += robot.masses[layer];
        first_moment += frames.ends[layer].pos * robot.masses[layer];
        let base = frames.base_of(layer);
        let mut moment = (first_moment - base.pos * mass).cross(&g);
        for f in pushes {
            moment += (f.point - base.pos).cross(&f.force);
        }
        let force = g * mass + push_force;
        let m_loc = base.rot.transpose() * moment;
        let f_axial = base.rot.column(2).dot(&force);
        let sp = &robot.segments[layer];
        let cb = sp.compliance_bend / stiffness[layer];
        dq[3 * layer] = cb * m_loc.x;
        dq[3 * layer + 1] = cb * m_loc.y;
        dq[3 * layer + 2] = sp.compliance_axial * f_axial;
    }
}
