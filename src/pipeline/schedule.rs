//! The tick rule, sans-io and knowing only times: when the next tick is due and why, for
//! `step_on: timer` and `step_on: set` (the rules are in the [pipeline docs](super)). The
//! [`super::InputStage`] owns the one schedule; the pipeline and `denkf extract` tick by it.
//!
//! Invariants: tick stamps strictly increase; with `timer` the k-th tick is stamped
//! `t0 + round(k * 1e9 / rate_hz)`, `t0` the clock value of the first query; nothing is due
//! with `set` before the first set or `set_pose`.

use crate::params::StepOn;
use crate::sync::Nanos;

/// Why a tick is due.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TickCause {
    /// The rate timer (`step_on: timer`): the newest set since the last tick, if any.
    Schedule,
    /// A complete set arrived (`step_on: set`).
    Set,
    /// No set within the timeout (`step_on: set`): a partial observation or predict only.
    Timeout,
    /// A `set_pose` call: the tick draws the ensemble around the pose.
    Pose,
}

/// When ticks are due (see the module docs).
#[derive(Debug, Clone)]
pub struct Schedule {
    step_on: StepOn,
    /// 1e9 / rate_hz.
    period_ns: f64,
    /// `sensor_timeout` in ns.
    timeout_ns: Nanos,
    /// `timer`: the clock value of the first query.
    t0_ns: Option<Nanos>,
    /// Ticks taken so far.
    ticks: u64,
    /// Stamp of the last tick.
    last_tick_ns: Option<Nanos>,
    /// Whether the last tick was a timeout tick.
    last_was_timeout: bool,
    /// When a `set_pose` call not yet applied came.
    pose_at_ns: Option<Nanos>,
}

impl Schedule {
    /// A schedule at `rate_hz` (> 0) with the `sensor_timeout` `timeout_ns`.
    pub fn new(step_on: StepOn, rate_hz: f64, timeout_ns: Nanos) -> Self {
        Self {
            step_on,
            period_ns: 1e9 / rate_hz,
            timeout_ns,
            t0_ns: None,
            ticks: 0,
            last_tick_ns: None,
            last_was_timeout: false,
            pose_at_ns: None,
        }
    }

    /// `sensor_timeout` in ns.
    pub fn timeout_ns(&self) -> Nanos {
        self.timeout_ns
    }

    /// Makes the next tick a pose tick (with `set`: due at `at_ns`).
    pub fn request_pose(&mut self, at_ns: Nanos) {
        self.pose_at_ns = Some(at_ns);
    }

    /// Forgets a pose tick not yet taken (a reset, a time jump).
    pub fn cancel_pose(&mut self) {
        self.pose_at_ns = None;
    }

    /// The `timer` schedule's k-th tick.
    fn tick_time(&self, k: u64) -> Nanos {
        self.t0_ns.unwrap_or(0) + (k as f64 * self.period_ns).round() as Nanos
    }

    /// The earliest tick due with `set_arrival_ns` the arrival of a set waiting, if one does:
    /// when, and why. `None` with `timer` before the first [`Self::take`] query, with `set`
    /// before the first set or pose.
    pub fn next_due(&self, set_arrival_ns: Option<Nanos>) -> Option<(Nanos, TickCause)> {
        match self.step_on {
            StepOn::Timer => {
                let cause = if self.pose_at_ns.is_some() {
                    TickCause::Pose
                } else {
                    TickCause::Schedule
                };
                self.t0_ns.map(|_| (self.tick_time(self.ticks), cause))
            }
            StepOn::Set => {
                let mut due: Option<(Nanos, TickCause)> = None;
                let mut consider = |t: Nanos, cause: TickCause| {
                    if due.is_none_or(|(best, _)| t < best) {
                        due = Some((t, cause));
                    }
                };
                if let Some(t) = self.pose_at_ns {
                    consider(t, TickCause::Pose);
                }
                if let Some(t) = set_arrival_ns {
                    consider(t, TickCause::Set);
                }
                if let Some(last) = self.last_tick_ns {
                    let wait = if self.last_was_timeout {
                        (self.period_ns.round() as Nanos).max(1)
                    } else {
                        self.timeout_ns.max(1)
                    };
                    consider(last.saturating_add(wait), TickCause::Timeout);
                }
                due
            }
        }
    }

    /// Takes the earliest tick due at `now_ns`, if any: its stamp (1 ns after the previous
    /// one if not later) and cause. With `timer` the first call fixes `t0 = now_ns`.
    pub fn take(
        &mut self,
        now_ns: Nanos,
        set_arrival_ns: Option<Nanos>,
    ) -> Option<(Nanos, TickCause)> {
        if self.step_on == StepOn::Timer && self.t0_ns.is_none() {
            self.t0_ns = Some(now_ns);
        }
        let (due_ns, cause) = self.next_due(set_arrival_ns)?;
        if now_ns < due_ns {
            return None;
        }
        let stamp_ns = match self.last_tick_ns {
            Some(last) => due_ns.max(last.saturating_add(1)),
            None => due_ns,
        };
        self.ticks += 1;
        self.last_tick_ns = Some(stamp_ns);
        self.last_was_timeout = cause == TickCause::Timeout;
        if cause == TickCause::Pose {
            self.pose_at_ns = None;
        }
        Some((stamp_ns, cause))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Nanos = 1_000_000;

    #[test]
    fn timer_ticks_on_the_rate_from_the_first_query() {
        let mut s = Schedule::new(StepOn::Timer, 30.0, 67 * MS);
        assert_eq!(s.next_due(None), None);
        assert_eq!(s.take(5 * MS, None), Some((5 * MS, TickCause::Schedule)));
        assert_eq!(s.take(20 * MS, None), None);
        // 1e9 / 30 = 33.33 ms: the k-th tick at t0 + round(k * period).
        assert_eq!(
            s.take(100 * MS, None),
            Some((5 * MS + 33_333_333, TickCause::Schedule))
        );
        assert_eq!(
            s.take(100 * MS, None),
            Some((5 * MS + 66_666_667, TickCause::Schedule))
        );
        assert_eq!(s.take(100 * MS, None), None);
        s.request_pose(80 * MS);
        assert_eq!(s.take(200 * MS, None), Some((105 * MS, TickCause::Pose)));
        assert_eq!(s.next_due(None).map(|d| d.1), Some(TickCause::Schedule));
    }

    #[test]
    fn set_mode_ticks_on_sets_poses_and_timeouts() {
        let mut s = Schedule::new(StepOn::Set, 10.0, 200 * MS);
        assert_eq!(
            s.take(1000 * MS, None),
            None,
            "nothing before the first set"
        );
        assert_eq!(
            s.take(1000 * MS, Some(900 * MS)),
            Some((900 * MS, TickCause::Set))
        );
        // A set arriving at the previous stamp is stamped 1 ns after it.
        assert_eq!(
            s.take(1000 * MS, Some(900 * MS)),
            Some((900 * MS + 1, TickCause::Set))
        );
        // The timeout after a set tick, then every period.
        assert_eq!(s.next_due(None), Some((1100 * MS + 1, TickCause::Timeout)));
        assert_eq!(
            s.take(1250 * MS, None),
            Some((1100 * MS + 1, TickCause::Timeout))
        );
        assert_eq!(
            s.take(1250 * MS, None),
            Some((1200 * MS + 1, TickCause::Timeout))
        );
        assert_eq!(s.take(1250 * MS, None), None);
        s.request_pose(1210 * MS);
        assert_eq!(s.take(1250 * MS, None), Some((1210 * MS, TickCause::Pose)));
        s.request_pose(1300 * MS);
        s.cancel_pose();
        assert_eq!(s.next_due(None), Some((1410 * MS, TickCause::Timeout)));
    }
}
