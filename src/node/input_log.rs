//! What the node and `denkf replay` log about the inputs and the filter, in one place and one
//! way: a refused input, a time jump, a change of the silent IMUs, a failed filter step. The
//! refusals and filter errors are rate-limited per input and reason on the pipeline's clock
//! (the node's clock live, the bag's log time in replay): at most one line per
//! [`REJECTION_LOG_PERIOD`], saying how many were left out since; the counters count them all.

use std::collections::HashMap;
use std::time::Duration;

use crate::filter::FilterError;
use crate::pipeline::{InputRefused, InputReport, RejectReason};
use crate::sync::Nanos;

/// Each input's refusals of one reason (and the filter's errors) are logged at most once in
/// this span of the pipeline's clock.
pub const REJECTION_LOG_PERIOD: Duration = Duration::from_secs(5);

/// The rate-limit key of the filter's errors (no input has this index).
const FILTER_KEY: (usize, Option<RejectReason>) = (usize::MAX, None);

/// Rate-limited lines, one key at a time, on the pipeline's clock.
#[derive(Debug, Default)]
struct RateLimited {
    last: HashMap<(usize, Option<RejectReason>), (Nanos, u64)>,
}

impl RateLimited {
    /// `Some(suppressed since the last line)` when a line may be logged at `now_ns`.
    fn allow(&mut self, key: (usize, Option<RejectReason>), now_ns: Nanos) -> Option<u64> {
        let period = REJECTION_LOG_PERIOD.as_nanos() as Nanos;
        match self.last.get_mut(&key) {
            None => {
                self.last.insert(key, (now_ns, 0));
                Some(0)
            }
            Some((at, suppressed)) if now_ns.saturating_sub(*at) >= period => {
                let n = std::mem::take(suppressed);
                *at = now_ns;
                Some(n)
            }
            Some((_, suppressed)) => {
                *suppressed += 1;
                None
            }
        }
    }
}

/// Logs input reports and filter errors against the input topics' names.
#[derive(Debug)]
pub struct InputLog {
    /// The IMU topics then the pressure topic, params order.
    topics: Vec<String>,
    limited: RateLimited,
}

impl InputLog {
    /// A log for the inputs `topics` (the IMU topics then the pressure topic).
    pub fn new(topics: Vec<String>) -> Self {
        Self {
            topics,
            limited: RateLimited::default(),
        }
    }

    fn topic(&self, input: usize) -> &str {
        self.topics.get(input).map_or("?", String::as_str)
    }

    /// Logs what an input at `now_ns` did, when it is worth a line.
    pub fn report(&mut self, now_ns: Nanos, report: &InputReport) {
        let topic = report.input.map_or("", |i| self.topic(i));
        if report.time_jump {
            tracing::warn!(
                topic,
                "time jump: the stamps went back by more than time_jump; the inputs and the filter restart"
            );
        }
        if let Some(mask) = report.silent_imus {
            let n_imu = self.topics.len().saturating_sub(1);
            let names: Vec<&str> = (0..n_imu)
                .filter(|i| mask & (1 << i) != 0)
                .map(|i| self.topic(i))
                .collect();
            tracing::warn!(silent = ?names, "IMUs silent for sensor_timeout are left out of the sets");
        }
        match &report.result {
            Ok(()) => {}
            Err(InputRefused::Message(why)) => {
                let input = report.input.unwrap_or(usize::MAX - 1);
                if let Some(suppressed) = self.limited.allow((input, Some(why.reason())), now_ns) {
                    tracing::warn!(
                        topic = self.topic(input),
                        stamp_ns = now_ns,
                        suppressed,
                        "input rejected: {why} (at most one line per {} s per topic and reason)",
                        REJECTION_LOG_PERIOD.as_secs()
                    );
                }
            }
            Err(e @ InputRefused::Pose(_)) => tracing::warn!("{e}"),
        }
    }

    /// Logs a failed filter step of the tick at `stamp_ns`.
    pub fn filter_error(&mut self, stamp_ns: Nanos, error: &FilterError) {
        if let Some(suppressed) = self.limited.allow(FILTER_KEY, stamp_ns) {
            tracing::warn!(
                error = %error,
                stamp_ns,
                suppressed,
                "filter step failed; the next set re-initialises"
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_are_rate_limited_per_input_and_reason_on_the_pipeline_clock() {
        let mut r = RateLimited::default();
        let s = 1_000_000_000;
        let key = (0, Some(RejectReason::NonFinite));
        assert_eq!(r.allow(key, 10 * s), Some(0));
        assert_eq!(r.allow(key, 11 * s), None);
        assert_eq!(r.allow(key, 12 * s), None);
        assert_eq!(r.allow((1, Some(RejectReason::NonFinite)), 12 * s), Some(0));
        assert_eq!(r.allow(FILTER_KEY, 12 * s), Some(0));
        assert_eq!(r.allow(key, 15 * s), Some(2));
        assert_eq!(r.allow(key, 16 * s), None);
    }
}
