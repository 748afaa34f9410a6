//! Ground truth at the estimates' stamps, streamed: the truth pose interpolated between the two
//! samples around a stamp (position linearly, orientation by normalised lerp on one
//! hemisphere), and the accuracy of a run accumulated estimate by estimate. Sans-io: replay
//! scores against a bag's ground truth with it, the live node against a MoCap topic.

use std::collections::VecDeque;

/// A pose: stamp, position (m), quaternion (x, y, z, w).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StampedPose {
    pub stamp_ns: i64,
    pub p: [f64; 3],
    pub q: [f64; 4],
}

impl StampedPose {
    /// A `geometry_msgs/Pose` at `stamp_ns`.
    pub fn from_pose(stamp_ns: i64, pose: &crate::msg::geometry_msgs::Pose) -> Self {
        let (o, q) = (&pose.position, &pose.orientation);
        Self {
            stamp_ns,
            p: [o.x, o.y, o.z],
            q: [q.x, q.y, q.z, q.w],
        }
    }

    /// True when every value is finite.
    pub fn is_finite(&self) -> bool {
        self.p.iter().chain(&self.q).all(|v| v.is_finite())
    }
}

/// What the truth says about a stamp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TruthAt {
    /// The interpolated truth.
    Pose(StampedPose),
    /// No sample after the stamp yet: ask again when more truth has arrived.
    Pending,
    /// No truth around the stamp (before the first sample, or in a gap wider than allowed).
    Unavailable,
}

/// The shortest gap between truth samples that is still interpolated across, whatever the rate.
pub const TRUTH_MIN_GAP_NS: i64 = 250_000_000;

/// The widest gap between truth (MoCap) samples interpolated across, for a filter at `rate_hz`:
/// three periods or [`TRUTH_MIN_GAP_NS`], whichever is longer. One rule for the node's live
/// figures, replay's and extract's training arrays.
pub fn truth_max_gap_ns(rate_hz: f64) -> i64 {
    TRUTH_MIN_GAP_NS.max((3e9 / rate_hz) as i64)
}

/// The truth samples still needed, in stamp order.
#[derive(Debug)]
pub struct TruthTrack {
    samples: VecDeque<StampedPose>,
    max_gap_ns: i64,
    /// Samples refused for a stamp not after the previous one.
    pub out_of_order: u64,
}

fn dot4(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    (0..4).map(|k| a[k] * b[k]).sum()
}

impl TruthTrack {
    /// Interpolates across gaps up to `max_gap_ns` between samples.
    pub fn new(max_gap_ns: i64) -> Self {
        Self {
            samples: VecDeque::new(),
            max_gap_ns,
            out_of_order: 0,
        }
    }

    /// Adds a sample (stamps must increase; others are counted and dropped).
    pub fn push(&mut self, s: StampedPose) {
        if self
            .samples
            .back()
            .is_some_and(|b| s.stamp_ns <= b.stamp_ns)
        {
            self.out_of_order += 1;
            return;
        }
        self.samples.push_back(s);
    }

    /// The truth at `t`, and forgets the samples no later stamp than `t` needs.
    pub fn at(&mut self, t: i64) -> TruthAt {
        while self.samples.len() >= 2 && self.samples[1].stamp_ns <= t {
            self.samples.pop_front();
        }
        let (Some(a), b) = (self.samples.front(), self.samples.get(1)) else {
            return TruthAt::Pending;
        };
        if a.stamp_ns == t {
            return TruthAt::Pose(*a);
        }
        if a.stamp_ns > t {
            return TruthAt::Unavailable;
        }
        let Some(b) = b else {
            return TruthAt::Pending;
        };
        if b.stamp_ns - a.stamp_ns > self.max_gap_ns {
            return TruthAt::Unavailable;
        }
        let w = (t - a.stamp_ns) as f64 / (b.stamp_ns - a.stamp_ns) as f64;
        let p = std::array::from_fn(|k| a.p[k] + w * (b.p[k] - a.p[k]));
        let sign = if dot4(&a.q, &b.q) < 0.0 { -1.0 } else { 1.0 };
        let mut q: [f64; 4] = std::array::from_fn(|k| a.q[k] + w * (sign * b.q[k] - a.q[k]));
        let n = dot4(&q, &q).sqrt();
        if n > 0.0 {
            q.iter_mut().for_each(|v| *v /= n);
        }
        TruthAt::Pose(StampedPose { stamp_ns: t, p, q })
    }
}

/// Position (mm) and orientation (rad) errors of a run.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Accuracy {
    pub matched: u64,
    sum_d: f64,
    sum_d2: f64,
    sum_a: f64,
    sum_a2: f64,
}

impl Accuracy {
    /// Adds one estimate against its truth.
    pub fn add(&mut self, est: &StampedPose, truth: &StampedPose) {
        let d = (0..3)
            .map(|k| (est.p[k] - truth.p[k]).powi(2))
            .sum::<f64>()
            .sqrt()
            * 1e3;
        // Angle between the orientations: 2 acos |<q_est, q_true>|.
        let angle = 2.0 * dot4(&est.q, &truth.q).abs().min(1.0).acos();
        self.matched += 1;
        self.sum_d += d;
        self.sum_d2 += d * d;
        self.sum_a += angle;
        self.sum_a2 += angle * angle;
    }

    fn mean(&self, s: f64) -> f64 {
        if self.matched == 0 {
            f64::NAN
        } else {
            s / self.matched as f64
        }
    }

    /// Position MAE (mm).
    pub fn pos_mae_mm(&self) -> f64 {
        self.mean(self.sum_d)
    }
    /// Position RMSE (mm).
    pub fn pos_rmse_mm(&self) -> f64 {
        self.mean(self.sum_d2).sqrt()
    }
    /// Orientation MAE (rad).
    pub fn rot_mae(&self) -> f64 {
        self.mean(self.sum_a)
    }
    /// Orientation RMSE (rad).
    pub fn rot_rmse(&self) -> f64 {
        self.mean(self.sum_a2).sqrt()
    }

    /// The estimates added since `before` (an earlier copy of this one).
    pub fn since(&self, before: &Accuracy) -> Accuracy {
        Accuracy {
            matched: self.matched - before.matched,
            sum_d: self.sum_d - before.sum_d,
            sum_d2: self.sum_d2 - before.sum_d2,
            sum_a: self.sum_a - before.sum_a,
            sum_a2: self.sum_a2 - before.sum_a2,
        }
    }
}

/// Estimates a [`Scorer`] keeps waiting for truth; beyond, the oldest counts as unmatched (a
/// truth source that stopped must not grow the node's memory).
pub const MAX_PENDING: usize = 4096;

/// Estimates waiting for the truth after their stamp, scored as it arrives.
#[derive(Debug)]
pub struct Scorer {
    pub truth: TruthTrack,
    pending: VecDeque<StampedPose>,
    pub accuracy: Accuracy,
    /// Estimates with no truth around them.
    pub unmatched: u64,
}

impl Scorer {
    /// See [`TruthTrack::new`].
    pub fn new(max_gap_ns: i64) -> Self {
        Self {
            truth: TruthTrack::new(max_gap_ns),
            pending: VecDeque::new(),
            accuracy: Accuracy::default(),
            unmatched: 0,
        }
    }

    /// An estimate to score.
    pub fn estimate(&mut self, e: StampedPose) {
        if self.pending.len() == MAX_PENDING {
            self.pending.pop_front();
            self.unmatched += 1;
        }
        self.pending.push_back(e);
        self.resolve();
    }

    /// A truth sample.
    pub fn truth(&mut self, t: StampedPose) {
        self.truth.push(t);
        self.resolve();
    }

    fn resolve(&mut self) {
        while let Some(e) = self.pending.front().copied() {
            match self.truth.at(e.stamp_ns) {
                TruthAt::Pending => return,
                TruthAt::Unavailable => self.unmatched += 1,
                TruthAt::Pose(t) => self.accuracy.add(&e, &t),
            }
            self.pending.pop_front();
        }
    }

    /// Ends the run: estimates still waiting have no truth after them.
    pub fn finish(&mut self) -> Accuracy {
        self.resolve();
        self.unmatched += self.pending.len() as u64;
        self.pending.clear();
        self.accuracy
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(t: i64, x: f64, q: [f64; 4]) -> StampedPose {
        StampedPose {
            stamp_ns: t,
            p: [x, 0.0, 0.0],
            q,
        }
    }
    const I: [f64; 4] = [0.0, 0.0, 0.0, 1.0];

    #[test]
    fn interpolates_between_samples_and_waits_for_the_next() {
        let mut tr = TruthTrack::new(100);
        tr.push(pose(0, 0.0, I));
        assert_eq!(tr.at(50), TruthAt::Pending);
        tr.push(pose(100, 1.0, [0.0, 0.0, 0.0, -1.0]));
        let TruthAt::Pose(p) = tr.at(25) else {
            panic!()
        };
        assert!((p.p[0] - 0.25).abs() < 1e-12);
        // q and -q are one orientation: the lerp stays on the first sample's hemisphere.
        assert!((p.q[3] - 1.0).abs() < 1e-12);
        assert_eq!(
            tr.at(100),
            TruthAt::Pose(pose(100, 1.0, [0.0, 0.0, 0.0, -1.0]))
        );
    }

    #[test]
    fn one_gap_rule_for_every_rate() {
        // Three periods at low rates, 250 ms at high ones (where three periods are short).
        assert_eq!(truth_max_gap_ns(5.0), 600_000_000);
        assert_eq!(truth_max_gap_ns(10.0), 300_000_000);
        assert_eq!(truth_max_gap_ns(30.0), TRUTH_MIN_GAP_NS);
        assert_eq!(truth_max_gap_ns(50.0), TRUTH_MIN_GAP_NS);
    }

    #[test]
    fn gaps_and_stamps_before_the_first_sample_are_unavailable() {
        let mut tr = TruthTrack::new(100);
        tr.push(pose(1000, 0.0, I));
        assert_eq!(tr.at(10), TruthAt::Unavailable);
        tr.push(pose(1500, 0.0, I));
        assert_eq!(tr.at(1200), TruthAt::Unavailable);
        tr.push(pose(1400, 0.0, I));
        assert_eq!(tr.out_of_order, 1);
    }

    #[test]
    fn the_scorer_scores_each_estimate_once() {
        let mut s = Scorer::new(1000);
        s.estimate(pose(50, 0.001, I));
        s.truth(pose(0, 0.0, I));
        s.truth(pose(100, 0.0, I));
        s.estimate(pose(150, 0.0, I));
        s.estimate(pose(-5, 0.0, I));
        let a = s.finish();
        assert_eq!(a.matched, 1);
        assert!((a.pos_mae_mm() - 1.0).abs() < 1e-9);
        assert_eq!(s.unmatched, 2);
    }

    #[test]
    fn pending_estimates_are_bounded_and_windows_subtract() {
        let mut s = Scorer::new(1000);
        s.truth(pose(0, 0.0, I));
        // The truth stopped: estimates past it wait, up to MAX_PENDING.
        for t in 1..=(MAX_PENDING as i64 + 10) {
            s.estimate(pose(t, 0.0, I));
        }
        assert_eq!(s.unmatched, 10);
        s.truth(pose(20_000, 0.0, I));
        let before = s.accuracy;
        s.estimate(pose(20_000, 0.002, I));
        let window = s.accuracy.since(&before);
        assert_eq!(window.matched, 1);
        assert!((window.pos_mae_mm() - 2.0).abs() < 1e-9);
    }
}
