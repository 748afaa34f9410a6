//! Faults on request: they change only what is emitted, never the physics or the noise streams.
//!
//! Windows are half-open, `[start_ns, end_ns)`, on the true output time (the sample's
//! `stamp_ns`). Per emitted IMU message, in this order: a drop (probability
//! `drop_probability`) or a `Silent` window omits it; `Stuck` repeats the last values emitted
//! before the window; `NaN` sets all six values to NaN; its stamp is the true time plus the
//! label's clock offset plus Gaussian jitter (`stamp_jitter_std_ns`, rounded to ns); its delivery
//! time is the true time plus `latency_ns` plus any `Late` window's delay.

use crate::sim::error::{non_negative, SimError};
use crate::sim::placements::{check_label, N_MOUNTS};

/// What a fault window does to one IMU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultKind {
    /// The IMU emits nothing.
    Silent,
    /// The IMU repeats its last values from before the window.
    Stuck,
    /// The IMU emits NaN in all six values.
    NaN,
    /// The IMU's messages arrive `delay_ns` late (delivery time later than the stamp).
    Late {
        /// Extra delivery delay, ns (>= 0).
        delay_ns: i64,
    },
}

/// A fault on one IMU for a time window.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FaultWindow {
    /// IMU label, 1..=20 (a label not placed has no effect).
    pub label: u8,
    /// Start (inclusive) on the true time axis, ns from t = 0.
    pub start_ns: i64,
    /// End (exclusive), ns from t = 0.
    pub end_ns: i64,
    /// What happens in the window.
    pub kind: FaultKind,
}

/// Faults to inject (the default injects none).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FaultConfig {
    /// Per-IMU fault windows.
    pub windows: Vec<FaultWindow>,
    /// Standard deviation of the IMU stamp jitter, ns (0: none).
    pub stamp_jitter_std_ns: f64,
    /// Constant clock offset of an IMU's stamps, ns: `(label, offset)`.
    pub clock_offsets_ns: Vec<(u8, i64)>,
    /// Probability that any one IMU message is dropped, 0..=1.
    pub drop_probability: f64,
    /// Transport latency added to every IMU message's delivery time, ns (>= 0).
    pub latency_ns: i64,
}

impl FaultConfig {
    /// No faults.
    pub fn none() -> Self {
        Self::default()
    }

    /// Adds a fault window.
    pub fn with_window(mut self, label: u8, start_ns: i64, end_ns: i64, kind: FaultKind) -> Self {
        self.windows.push(FaultWindow {
            label,
            start_ns,
            end_ns,
            kind,
        });
        self
    }

    /// Sets the stamp jitter, ns (std).
    pub fn with_stamp_jitter_ns(mut self, std_ns: f64) -> Self {
        self.stamp_jitter_std_ns = std_ns;
        self
    }

    /// Sets IMU `label`'s clock offset, ns.
    pub fn with_clock_offset_ns(mut self, label: u8, offset_ns: i64) -> Self {
        self.clock_offsets_ns.push((label, offset_ns));
        self
    }

    /// Sets the per-message drop probability.
    pub fn with_drop_probability(mut self, p: f64) -> Self {
        self.drop_probability = p;
        self
    }

    /// Sets the transport latency, ns.
    pub fn with_latency_ns(mut self, latency_ns: i64) -> Self {
        self.latency_ns = latency_ns;
        self
    }

    pub(crate) fn validate(&self) -> Result<(), SimError> {
        for w in &self.windows {
            check_label(w.label)?;
            if w.end_ns < w.start_ns {
                return Err(SimError::param("faults.windows", "end_ns < start_ns"));
            }
            if let FaultKind::Late { delay_ns } = w.kind {
                if delay_ns < 0 {
                    return Err(SimError::param("faults.windows.delay_ns", "must be >= 0"));
                }
            }
        }
        for &(label, _) in &self.clock_offsets_ns {
            check_label(label)?;
        }
        non_negative("faults.stamp_jitter_std_ns", self.stamp_jitter_std_ns)?;
        if !(0.0..=1.0).contains(&self.drop_probability) {
            return Err(SimError::param(
                "faults.drop_probability",
                "must be in 0..=1",
            ));
        }
        if self.latency_ns < 0 {
            return Err(SimError::param("faults.latency_ns", "must be >= 0"));
        }
        Ok(())
    }

    /// Clock offset of each label (index label - 1), ns; later entries win.
    pub(crate) fn offsets(&self) -> [i64; N_MOUNTS] {
        let mut o = [0; N_MOUNTS];
        for &(label, off) in &self.clock_offsets_ns {
            o[label as usize - 1] = off;
        }
        o
    }

    /// Effects of the windows on `label` at true time `t_ns`.
    pub(crate) fn effects(&self, label: u8, t_ns: i64) -> Effects {
        let mut e = Effects::default();
        for w in &self.windows {
            if w.label != label || t_ns < w.start_ns || t_ns >= w.end_ns {
                continue;
            }
            match w.kind {
                FaultKind::Silent => e.silent = true,
                FaultKind::Stuck => e.stuck = true,
                FaultKind::NaN => e.nan = true,
                FaultKind::Late { delay_ns } => e.delay_ns += delay_ns,
            }
        }
        e
    }
}

/// What the fault windows do to one message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(crate) struct Effects {
    pub silent: bool,
    pub stuck: bool,
    pub nan: bool,
    pub delay_ns: i64,
}
