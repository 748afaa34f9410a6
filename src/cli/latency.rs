//! A fixed-size histogram of step latencies (1 µs buckets up to 100 ms, one overflow bucket):
//! quantiles and the maximum of millions of steps with no growth in memory.

use std::time::Duration;

const BUCKETS: usize = 100_000;

/// Step latencies, microsecond resolution.
pub struct LatencyHistogram {
    counts: Vec<u64>,
    total: u64,
    sum: Duration,
    max: Duration,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self {
            counts: vec![0; BUCKETS + 1],
            total: 0,
            sum: Duration::ZERO,
            max: Duration::ZERO,
        }
    }
}

impl LatencyHistogram {
    /// Counts one step.
    pub fn record(&mut self, d: Duration) {
        let us = d.as_micros().min(BUCKETS as u128) as usize;
        self.counts[us] += 1;
        self.total += 1;
        self.sum += d;
        self.max = self.max.max(d);
    }

    /// Steps counted.
    pub fn count(&self) -> u64 {
        self.total
    }

    /// Total time.
    pub fn sum(&self) -> Duration {
        self.sum
    }

    /// The longest step.
    pub fn max(&self) -> Duration {
        self.max
    }

    /// Steps that took longer than `d` (to the microsecond).
    pub fn over(&self, d: Duration) -> u64 {
        let from = (d.as_micros() as usize + 1).min(BUCKETS);
        self.counts[from..].iter().sum()
    }

    /// The `q` quantile (0..=1), as the upper edge of its bucket; zero when empty.
    pub fn quantile(&self, q: f64) -> Duration {
        if self.total == 0 {
            return Duration::ZERO;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.total as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (us, n) in self.counts.iter().enumerate() {
            seen += n;
            if seen >= rank {
                return if us == BUCKETS {
                    self.max
                } else {
                    Duration::from_micros(us as u64 + 1)
                };
            }
        }
        self.max
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_of_a_known_spread() {
        let mut h = LatencyHistogram::default();
        for us in 1..=1000 {
            h.record(Duration::from_micros(us));
        }
        h.record(Duration::from_millis(250));
        assert_eq!(h.count(), 1001);
        assert_eq!(h.quantile(0.5), Duration::from_micros(502));
        assert_eq!(h.quantile(0.99), Duration::from_micros(992));
        assert_eq!(h.quantile(1.0), Duration::from_millis(250));
        assert_eq!(h.max(), Duration::from_millis(250));
        assert_eq!(h.over(Duration::from_micros(990)), 11);
    }
}
