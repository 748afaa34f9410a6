//! Live error figures against a MoCap pose topic (sans-io): each published estimate scored
//! against the MoCap pose interpolated at its stamp, over the last diagnostics window and since
//! the start.
//!
//! Both must be on the node's clock. A MoCap stamp within `max_lead_ns` of its arrival is taken
//! as is (the MoCap and the node share ROS time); one further off (another clock, e.g. a
//! simulator's epoch) is replaced by its arrival time, so its delivery delay counts as error.

use crate::accuracy::{Accuracy, Scorer, StampedPose};
use crate::msg::diagnostic_msgs::KeyValue;
use crate::msg::geometry_msgs::PoseStamped;
use crate::pipeline::StepOutput;
use crate::sync::Nanos;

/// The live error figures of a run against the MoCap.
#[derive(Debug, Clone, Copy)]
pub struct MocapSummary {
    /// Position and orientation errors of the scored estimates.
    pub accuracy: Accuracy,
    /// Estimates with no MoCap around their stamp.
    pub unmatched: u64,
    /// MoCap samples received.
    pub received: u64,
    /// Of those, stamped by arrival (their stamp was off the node's clock).
    pub restamped: u64,
}

/// The running scores.
#[derive(Debug)]
pub struct LiveAccuracy {
    scorer: Scorer,
    max_lead_ns: Nanos,
    window_start: Accuracy,
    /// MoCap samples stamped by arrival (their stamp was off the node's clock).
    pub restamped: u64,
    /// MoCap samples received.
    pub received: u64,
}

impl LiveAccuracy {
    /// Interpolates the MoCap across gaps up to `max_gap_ns`; stamps more than `max_lead_ns`
    /// from their arrival are replaced by it.
    pub fn new(max_gap_ns: Nanos, max_lead_ns: Nanos) -> Self {
        Self {
            scorer: Scorer::new(max_gap_ns),
            max_lead_ns,
            window_start: Accuracy::default(),
            restamped: 0,
            received: 0,
        }
    }

    /// A MoCap sample that arrived at `arrival_ns` (node clock).
    pub fn truth(&mut self, msg: &PoseStamped, arrival_ns: Nanos) {
        self.received += 1;
        let stamp = msg.header.stamp.as_nanos();
        let stamp_ns = if (stamp - arrival_ns).abs() <= self.max_lead_ns {
            stamp
        } else {
            self.restamped += 1;
            arrival_ns
        };
        let truth = StampedPose::from_pose(stamp_ns, &msg.pose);
        if truth.is_finite() {
            self.scorer.truth(truth);
        }
    }

    /// A step's output, scored once the MoCap around its stamp is in.
    pub fn estimate(&mut self, out: &StepOutput) {
        let Some(m) = &out.messages else {
            return;
        };
        self.scorer
            .estimate(StampedPose::from_pose(out.stamp_ns, &m.pose.pose.pose));
    }

    /// The figures since the start.
    pub fn summary(&self) -> MocapSummary {
        MocapSummary {
            accuracy: self.scorer.accuracy,
            unmatched: self.scorer.unmatched,
            received: self.received,
            restamped: self.restamped,
        }
    }

    /// The `/diagnostics` values (`mocap.*`), the window restarting after each call.
    pub fn diagnostics(&mut self) -> Vec<KeyValue> {
        let total = self.scorer.accuracy;
        let window = total.since(&self.window_start);
        self.window_start = total;
        // "-" while nothing is matched (the means are NaN).
        let num = |v: f64, digits: usize| {
            if v.is_finite() {
                format!("{v:.digits$}")
            } else {
                "-".to_string()
            }
        };
        let (f, fr) = (|v| num(v, 2), |v| num(v, 4));
        let kv = |key: &str, value: String| KeyValue {
            key: key.to_string(),
            value,
        };
        vec![
            kv("mocap.received", self.received.to_string()),
            kv("mocap.restamped", self.restamped.to_string()),
            kv("mocap.matched", total.matched.to_string()),
            kv("mocap.unmatched", self.scorer.unmatched.to_string()),
            kv("mocap.position_error_mm", f(window.pos_mae_mm())),
            kv("mocap.position_mae_mm", f(total.pos_mae_mm())),
            kv("mocap.position_rmse_mm", f(total.pos_rmse_mm())),
            kv("mocap.rotation_error_rad", fr(window.rot_mae())),
            kv("mocap.rotation_mae_rad", fr(total.rot_mae())),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::geometry_msgs::{Point, Pose, Quaternion};
    use crate::msg::std_msgs::Header;
    use crate::msg::Time;

    fn mocap(stamp_ns: Nanos, x: f64) -> PoseStamped {
        PoseStamped {
            header: Header {
                stamp: Time::from_nanos(stamp_ns),
                frame_id: "base".into(),
            },
            pose: Pose {
                position: Point { x, y: 0.0, z: 0.0 },
                orientation: Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    w: 1.0,
                },
            },
        }
    }

    #[test]
    fn stamps_off_the_node_clock_are_replaced_by_arrival() {
        let mut a = LiveAccuracy::new(100_000_000, 1_000_000_000);
        let now = 2_000_000_000_000;
        // On the node's clock: kept.
        a.truth(&mocap(now - 1_000_000, 0.0), now);
        // A simulator's epoch, hours away: arrival time.
        a.truth(&mocap(5, 0.0), now + 10_000_000);
        assert_eq!((a.received, a.restamped), (2, 1));
        // NaN samples are counted as received and skipped.
        let mut bad = mocap(now, 0.0);
        bad.pose.position.y = f64::NAN;
        a.truth(&bad, now + 20_000_000);
        assert_eq!(a.received, 3);
        let values = a.diagnostics();
        let get = |k: &str| values.iter().find(|v| v.key == k).unwrap().value.clone();
        assert_eq!(get("mocap.matched"), "0");
        assert_eq!(get("mocap.position_mae_mm"), "-");
    }
}
