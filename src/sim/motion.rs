//! Commanded pressures: random desired pressure vectors held for a while, or a held vector.
//!
//! A random target (all in MPa, clamped to 0..P_MAX_MPA) is, with probability 0.2, uniform per
//! cylinder; otherwise each layer gets a base level U(0.06, 0.24) plus a directional part
//! `a cos(phi_j - psi_layer)` (a ~ U(0, 0.3)), the layers' directions spread around a common
//! direction by a random amount (C- and S-shaped bends alike), plus N(0, 0.02) per cylinder.
//! Each target is held for U(hold_min_s, hold_max_s): a trial from one equilibrium to the next.

use std::f64::consts::PI;

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::sim::error::SimError;
use crate::sim::robot::{cylinder_angle, CYLINDERS_PER_LAYER, N_LAYERS, N_PRESSURES, P_MAX_MPA};

/// How the commanded pressures evolve.
// A config value made once per run: the 320-byte `Hold` variant is not worth a Box.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum MotionConfig {
    /// Random desired pressure vectors, each held for U(hold_min_s, hold_max_s) seconds.
    Random {
        /// Shortest hold, s (> 0).
        hold_min_s: f64,
        /// Longest hold, s (>= hold_min_s).
        hold_max_s: f64,
    },
    /// One fixed command, MPa (each in 0..=P_MAX_MPA); all zeros is "no commands".
    Hold {
        /// The commanded pressures, MPa.
        pressures: [f64; N_PRESSURES],
    },
}

impl Default for MotionConfig {
    fn default() -> Self {
        MotionConfig::Random {
            hold_min_s: 1.0,
            hold_max_s: 4.0,
        }
    }
}

impl MotionConfig {
    /// No commands: all pressures held at zero.
    pub fn rest() -> Self {
        MotionConfig::Hold {
            pressures: [0.0; N_PRESSURES],
        }
    }

    pub(crate) fn validate(&self) -> Result<(), SimError> {
        match self {
            MotionConfig::Random {
                hold_min_s,
                hold_max_s,
            } => {
                crate::sim::error::range("motion.hold_s", *hold_min_s, *hold_max_s)?;
                if *hold_min_s <= 0.0 {
                    return Err(SimError::param("motion.hold_min_s", "must be > 0"));
                }
                Ok(())
            }
            MotionConfig::Hold { pressures } => check_pressures("motion.pressures", pressures),
        }
    }
}

/// `Ok` when every pressure is finite and within 0..=P_MAX_MPA.
pub(crate) fn check_pressures(
    field: &'static str,
    pressures: &[f64; N_PRESSURES],
) -> Result<(), SimError> {
    match pressures
        .iter()
        .position(|p| !(p.is_finite() && (0.0..=P_MAX_MPA).contains(p)))
    {
        None => Ok(()),
        Some(i) => Err(SimError::param(
            field,
            format!(
                "pressure {i} = {} is outside 0..={P_MAX_MPA} MPa",
                pressures[i]
            ),
        )),
    }
}

/// Draws one random desired pressure vector, MPa.
pub fn random_target(rng: &mut ChaCha8Rng) -> [f64; N_PRESSURES] {
    let mut p = [0.0; N_PRESSURES];
    if rng.random::<f64>() < 0.2 {
        for v in p.iter_mut() {
            *v = rng.random_range(0.0..P_MAX_MPA);
        }
        return p;
    }
    let psi0 = rng.random_range(0.0..2.0 * PI);
    let spread = rng.random_range(0.0..PI);
    for layer in 0..N_LAYERS {
        let base = rng.random_range(0.1..0.4) * P_MAX_MPA;
        let amp = rng.random_range(0.0..0.5) * P_MAX_MPA;
        let n: f64 = StandardNormal.sample(rng);
        let psi = psi0 + spread * n;
        for j in 0..CYLINDERS_PER_LAYER {
            let jit: f64 = StandardNormal.sample(rng);
            let v = base + amp * (cylinder_angle(j) - psi).cos() + 0.02 * jit;
            p[layer * CYLINDERS_PER_LAYER + j] = v.clamp(0.0, P_MAX_MPA);
        }
    }
    p
}

/// The command schedule of one run.
#[derive(Debug, Clone)]
pub(crate) struct MotionGen {
    config: MotionConfig,
    rng: ChaCha8Rng,
    internal_hz: f64,
    /// Internal step at which the next target starts (`u64::MAX`: never).
    next_change: u64,
    /// Number of targets so far (the trial index).
    pub trial: u64,
    /// The current command, MPa.
    pub command: [f64; N_PRESSURES],
}

impl MotionGen {
    pub fn new(config: MotionConfig, mut rng: ChaCha8Rng, internal_hz: f64) -> Self {
        let (command, next_change) = match &config {
            MotionConfig::Random {
                hold_min_s,
                hold_max_s,
            } => {
                let c = random_target(&mut rng);
                let hold = draw_hold(&mut rng, *hold_min_s, *hold_max_s);
                (c, (hold * internal_hz).round().max(1.0) as u64)
            }
            MotionConfig::Hold { pressures } => (*pressures, u64::MAX),
        };
        MotionGen {
            config,
            rng,
            internal_hz,
            next_change,
            trial: 0,
            command,
        }
    }

    /// Advances to internal step `step`; true when a new target starts at it.
    pub fn update(&mut self, step: u64) -> bool {
        if step < self.next_change {
            return false;
        }
        if let MotionConfig::Random {
            hold_min_s,
            hold_max_s,
        } = self.config
        {
            self.command = random_target(&mut self.rng);
            let hold = draw_hold(&mut self.rng, hold_min_s, hold_max_s);
            self.next_change = step + (hold * self.internal_hz).round().max(1.0) as u64;
            self.trial += 1;
            true
        } else {
            self.next_change = u64::MAX;
            false
        }
    }

    /// Caller-driven command from now on (random targets stop).
    pub fn hold(&mut self, pressures: [f64; N_PRESSURES]) {
        self.config = MotionConfig::Hold { pressures };
        self.command = pressures;
        self.next_change = u64::MAX;
        self.trial += 1;
    }
}

fn draw_hold(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}
