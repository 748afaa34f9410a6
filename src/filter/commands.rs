//! The pressure commands of the last steps, read at fixed lags in seconds: the input of the
//! free-motion model (what pose the pressures alone put the tip in).
//!
//! A ring of the last `N` step actions (`N = ceil(max lag * f_s) + 1`). The command in effect
//! `lag` seconds before the step is the one `round(lag * f_s)` steps back; before that many steps
//! have passed, the oldest one kept (the training data clamps at the run's start the same way).
//! Sans-io; the ring is sized when the rate is set, never in a step.

/// The last step actions and the lags they are read at.
#[derive(Debug, Clone, PartialEq)]
pub struct CommandHistory {
    /// Lags (s), as the free-motion model reads them.
    lags_s: Vec<f64>,
    /// Steps back of each lag at the current rate.
    offsets: Vec<usize>,
    /// Action width A.
    width: usize,
    /// Ring of `capacity` actions, `width` values each.
    ring: Vec<f64>,
    /// Ring slot of the newest action.
    newest: usize,
    /// Actions pushed since the last clear (at most the capacity).
    len: usize,
}

impl CommandHistory {
    /// A history of `width`-value actions read at `lags_s` for a filter stepping at `rate_hz`.
    pub fn new(lags_s: &[f64], width: usize, rate_hz: f64) -> Self {
        let mut h = Self {
            lags_s: lags_s.to_vec(),
            offsets: vec![0; lags_s.len()],
            width,
            ring: Vec::new(),
            newest: 0,
            len: 0,
        };
        h.set_rate(rate_hz);
        h
    }

    /// Read the lags at a new rate (the history is forgotten: its spacing was the old rate's).
    pub fn set_rate(&mut self, rate_hz: f64) {
        let rate = if rate_hz.is_finite() && rate_hz > 0.0 {
            rate_hz
        } else {
            1.0
        };
        for (o, lag) in self.offsets.iter_mut().zip(&self.lags_s) {
            *o = (lag.max(0.0) * rate).round() as usize;
        }
        let capacity = self.offsets.iter().copied().max().unwrap_or(0) + 1;
        self.ring = vec![0.0; capacity * self.width];
        self.clear();
    }

    /// Forget every action.
    pub fn clear(&mut self) {
        self.newest = 0;
        self.len = 0;
    }

    /// Width of the lagged vector [`Self::lagged_into`] writes: lags x A.
    pub fn lagged_width(&self) -> usize {
        self.lags_s.len() * self.width
    }

    /// Whether no action was pushed since the last clear.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Take the step's action (the newest). A wrong width is ignored (the caller checks it).
    pub fn push(&mut self, action: &[f64]) {
        if action.len() != self.width || self.width == 0 {
            return;
        }
        let capacity = self.ring.len() / self.width;
        self.newest = if self.len == 0 {
            0
        } else {
            (self.newest + 1) % capacity
        };
        let at = self.newest * self.width;
        self.ring[at..at + self.width].copy_from_slice(action);
        self.len = (self.len + 1).min(capacity);
    }

    /// `out = [a(t - lag_0), a(t - lag_1), ...]`, lag by lag; false (out untouched) while the
    /// history is empty or `out` has the wrong length.
    pub fn lagged_into(&self, out: &mut [f64]) -> bool {
        if self.len == 0 || out.len() != self.lagged_width() {
            return false;
        }
        let capacity = self.ring.len() / self.width;
        for (chunk, &back) in out.chunks_exact_mut(self.width).zip(&self.offsets) {
            // t - back, clamped to the oldest action kept.
            let back = back.min(self.len - 1);
            let slot = (self.newest + capacity - back) % capacity;
            let at = slot * self.width;
            chunk.copy_from_slice(&self.ring[at..at + self.width]);
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lags_read_the_commands_that_many_seconds_back() {
        // 10 Hz, lags 0, 0.1 s and 0.3 s: 0, 1 and 3 steps back.
        let mut h = CommandHistory::new(&[0.0, 0.1, 0.3], 2, 10.0);
        let mut out = [0.0; 6];
        assert!(!h.lagged_into(&mut out), "nothing pushed yet");
        for k in 0..6 {
            h.push(&[k as f64, -(k as f64)]);
        }
        assert!(h.lagged_into(&mut out));
        assert_eq!(out, [5.0, -5.0, 4.0, -4.0, 2.0, -2.0]);
    }

    #[test]
    fn a_short_history_repeats_its_oldest_command() {
        let mut h = CommandHistory::new(&[0.0, 0.5], 1, 10.0);
        h.push(&[7.0]);
        h.push(&[8.0]);
        let mut out = [0.0; 2];
        assert!(h.lagged_into(&mut out));
        assert_eq!(out, [8.0, 7.0]);
    }

    #[test]
    fn a_new_rate_rescales_the_lags_and_forgets() {
        let mut h = CommandHistory::new(&[0.2], 1, 10.0);
        for k in 0..5 {
            h.push(&[k as f64]);
        }
        h.set_rate(20.0);
        assert!(h.is_empty());
        for k in 0..10 {
            h.push(&[k as f64]);
        }
        let mut out = [0.0; 1];
        assert!(h.lagged_into(&mut out));
        // 0.2 s at 20 Hz: 4 steps back from 9.
        assert_eq!(out, [5.0]);
    }

    #[test]
    fn wrong_widths_are_refused() {
        let mut h = CommandHistory::new(&[0.0], 2, 10.0);
        h.push(&[1.0]);
        assert!(h.is_empty());
        h.push(&[1.0, 2.0]);
        assert!(!h.lagged_into(&mut [0.0; 3]));
    }
}
