//! External pushes near the tip (the ground truth for virtual force).
//!
//! A push is a force of fixed direction applied at a point on the last layer's axis
//! (`fraction` of its length from its base; 1 = its end), with a raised-cosine envelope that
//! ramps up and down over `ramp_s` inside its window. Random pushes arrive after `start_after_s`,
//! separated by `min_gap_s` plus an exponential wait of mean `mean_interval_s`; direction mostly
//! horizontal (elevation within +-`elevation_max_rad`), magnitude and duration uniform in their
//! ranges. Scripted pushes add to them.

use std::f64::consts::PI;

use nalgebra::Vector3;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::sim::error::{non_negative, range, SimError};

/// One push at a given time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScriptedPush {
    /// Start, s from t = 0.
    pub start_s: f64,
    /// Duration, s (> 0).
    pub duration_s: f64,
    /// Peak force in the base frame, N.
    pub force_n: [f64; 3],
    /// Application point along the last layer, 0..=1 (1 = its end).
    pub fraction: f64,
}

/// External pushes.
#[derive(Debug, Clone, PartialEq)]
pub struct PushConfig {
    /// Draw random pushes (false: only the scripted ones).
    pub random: bool,
    /// Mean of the exponential wait between pushes (after `min_gap_s`), s.
    pub mean_interval_s: f64,
    /// Least time between the end of a push and the start of the next, s.
    pub min_gap_s: f64,
    /// No random push starts before this time, s.
    pub start_after_s: f64,
    /// Smallest peak force, N.
    pub force_min_n: f64,
    /// Largest peak force, N.
    pub force_max_n: f64,
    /// Shortest push, s.
    pub duration_min_s: f64,
    /// Longest push, s.
    pub duration_max_s: f64,
    /// Raised-cosine ramp at each end of a push, s (at most half its duration is used).
    pub ramp_s: f64,
    /// Largest elevation of a random push's direction above or below horizontal, rad.
    pub elevation_max_rad: f64,
    /// Application points of random pushes: fraction of the last layer, lower end (0..=1).
    pub fraction_min: f64,
    /// Application points of random pushes: fraction of the last layer, upper end (0..=1).
    pub fraction_max: f64,
    /// Pushes at given times, in addition to the random ones.
    pub scripted: Vec<ScriptedPush>,
}

impl Default for PushConfig {
    /// No pushes.
    fn default() -> Self {
        PushConfig {
            random: false,
            mean_interval_s: 8.0,
            min_gap_s: 1.0,
            start_after_s: 2.0,
            force_min_n: 5.0,
            force_max_n: 30.0,
            duration_min_s: 0.3,
            duration_max_s: 1.5,
            ramp_s: 0.1,
            elevation_max_rad: 0.3,
            fraction_min: 0.5,
            fraction_max: 1.0,
            scripted: Vec::new(),
        }
    }
}

impl PushConfig {
    /// No pushes at all (the default).
    pub fn off() -> Self {
        Self::default()
    }

    /// Random pushes with the default settings (5-30 N, 0.3-1.5 s, about one per 9 s).
    pub fn random() -> Self {
        PushConfig {
            random: true,
            ..Self::default()
        }
    }

    /// Adds a scripted push.
    pub fn with_scripted(mut self, push: ScriptedPush) -> Self {
        self.scripted.push(push);
        self
    }

    pub(crate) fn validate(&self) -> Result<(), SimError> {
        non_negative("pushes.mean_interval_s", self.mean_interval_s)?;
        non_negative("pushes.min_gap_s", self.min_gap_s)?;
        non_negative("pushes.start_after_s", self.start_after_s)?;
        non_negative("pushes.ramp_s", self.ramp_s)?;
        non_negative("pushes.elevation_max_rad", self.elevation_max_rad)?;
        range("pushes.force_n", self.force_min_n, self.force_max_n)?;
        range(
            "pushes.duration_s",
            self.duration_min_s,
            self.duration_max_s,
        )?;
        range("pushes.fraction", self.fraction_min, self.fraction_max)?;
        if self.fraction_max > 1.0 {
            return Err(SimError::param("pushes.fraction_max", "must be <= 1"));
        }
        if self.random && self.duration_max_s <= 0.0 {
            return Err(SimError::param("pushes.duration_max_s", "must be > 0"));
        }
        if self.random && self.mean_interval_s + self.min_gap_s <= 0.0 {
            return Err(SimError::param(
                "pushes.mean_interval_s",
                "mean_interval_s + min_gap_s must be > 0",
            ));
        }
        for s in &self.scripted {
            non_negative("pushes.scripted.start_s", s.start_s)?;
            non_negative("pushes.scripted.duration_s", s.duration_s)?;
            range("pushes.scripted.fraction", s.fraction, 1.0)?;
            if s.force_n.iter().any(|f| !f.is_finite()) {
                return Err(SimError::param("pushes.scripted.force_n", "must be finite"));
            }
        }
        Ok(())
    }
}

/// One push, in internal steps.
#[derive(Debug, Clone, Copy, PartialEq)]
struct PushEvent {
    start: u64,
    end: u64,
    ramp: u64,
    force: Vector3<f64>,
    fraction: f64,
}

impl PushEvent {
    fn envelope(&self, step: u64) -> f64 {
        if step < self.start || step >= self.end {
            return 0.0;
        }
        let from_start = (step - self.start) as f64;
        let to_end = (self.end - step) as f64;
        let ramp = self.ramp as f64;
        let edge = from_start.min(to_end);
        if ramp > 0.0 && edge < ramp {
            0.5 * (1.0 - (PI * edge / ramp).cos())
        } else {
            1.0
        }
    }
}

/// A push acting now: force (N, base frame) and its point on the last layer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ActivePush {
    pub force: Vector3<f64>,
    pub fraction: f64,
}

/// The push schedule of one run.
#[derive(Debug, Clone)]
pub(crate) struct PushGen {
    config: PushConfig,
    rng: ChaCha8Rng,
    hz: f64,
    /// The current or next random push.
    next: Option<PushEvent>,
    scripted: Vec<PushEvent>,
}

impl PushGen {
    pub fn new(config: PushConfig, rng: ChaCha8Rng, internal_hz: f64) -> Self {
        let steps = |s: f64| (s * internal_hz).round() as u64;
        let scripted = config
            .scripted
            .iter()
            .map(|s| {
                let len = steps(s.duration_s).max(1);
                PushEvent {
                    start: steps(s.start_s),
                    end: steps(s.start_s) + len,
                    ramp: steps(config.ramp_s).min(len / 2),
                    force: Vector3::from(s.force_n),
                    fraction: s.fraction,
                }
            })
            .collect();
        let mut g = PushGen {
            config,
            rng,
            hz: internal_hz,
            next: None,
            scripted,
        };
        if g.config.random {
            let first = g.steps(g.config.start_after_s);
            g.next = Some(g.draw(first));
        }
        g
    }

    fn steps(&self, s: f64) -> u64 {
        (s * self.hz).round() as u64
    }

    fn draw(&mut self, after: u64) -> PushEvent {
        let c = &self.config;
        let u: f64 = self.rng.random();
        let wait = c.min_gap_s - c.mean_interval_s * (1.0 - u).ln();
        let dur = uniform(&mut self.rng, c.duration_min_s, c.duration_max_s);
        let mag = uniform(&mut self.rng, c.force_min_n, c.force_max_n);
        let az = self.rng.random_range(0.0..2.0 * PI);
        let el = uniform(&mut self.rng, -c.elevation_max_rad, c.elevation_max_rad);
        let fraction = uniform(&mut self.rng, c.fraction_min, c.fraction_max);
        let force = Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin()) * mag;
        let ramp_s = c.ramp_s;
        let start = after + self.steps(wait);
        let len = self.steps(dur).max(1);
        PushEvent {
            start,
            end: start + len,
            ramp: self.steps(ramp_s).min(len / 2),
            force,
            fraction,
        }
    }

    /// Pushes acting at internal step `step` (call with increasing steps).
    pub fn active(&mut self, step: u64, out: &mut Vec<ActivePush>) {
        out.clear();
        if let Some(ev) = self.next {
            if step >= ev.end {
                self.next = Some(self.draw(ev.end));
            }
        }
        let events = self.next.iter().chain(self.scripted.iter());
        for ev in events {
            let e = ev.envelope(step);
            if step >= ev.start && step < ev.end {
                out.push(ActivePush {
                    force: ev.force * e,
                    fraction: ev.fraction,
                });
            }
        }
    }
}

fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}
