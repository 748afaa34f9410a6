//! The pipeline's counters as the lines `denkf replay` and `denkf run` print at the end.

use tensegrity_denkf::pipeline::{PipelineCounters, RejectReason};

/// Step outcomes, the predict-only share, synchronisation and rejections, one line each.
pub fn print_step_counters(c: &PipelineCounters) {
    println!(
        "  initialised {}, updated {}, predicted-only {} (sensor timeouts {}), observation refused {}, waiting {}, filter errors {} (ensembles dropped {}), pose set {}",
        c.initialised, c.updated, c.predicted_only, c.timeouts, c.observation_refused, c.waiting, c.filter_errors, c.ensemble_dropped, c.pose_set
    );
    println!(
        "resets: {}  set_pose calls: {} (refused {})",
        c.resets, c.set_pose_calls, c.set_pose_refused
    );
    println!("predict_only_share: {:.4}", c.predict_only_share());
    println!(
        "sets: {}  superseded: {}  sync_dropped: {}",
        c.sets, c.superseded_sets, c.sync_dropped
    );
    println!(
        "time_jumps: {}  imu_silenced: {}  imu_returned: {}  partial_sets: {}  partial_observations: {}",
        c.time_jumps, c.imu_silenced, c.imu_returned, c.partial_sets, c.partial_observations
    );
    let reasons: Vec<String> = RejectReason::ALL
        .iter()
        .map(|r| format!("{}={}", r.name(), c.rejected_for(*r)))
        .collect();
    println!("rejections: {} ({})", c.rejected_total(), reasons.join(" "));
}
