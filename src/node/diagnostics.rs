//! The node's `/diagnostics` status (sans-io): counters over the last window and in total.

use crate::msg::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use crate::msg::std_msgs::Header;
use crate::msg::Time;
use crate::pipeline::{PipelineCounters, RejectReason};

/// What the node measured besides the pipeline's counters.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NodeStats {
    /// Step latency (the `tick` call) per tick in the window, seconds: mean and max.
    pub latency_mean_s: f64,
    /// Largest step latency in the window.
    pub latency_max_s: f64,
    /// Mean step latency since the start.
    pub latency_total_mean_s: f64,
    /// Samples that did not decode, per input (IMUs, then pressure).
    pub decode_errors: Vec<u64>,
    /// Output messages a full reliable send window kept from going out.
    pub publish_failures: u64,
}

/// Everything one status message reports.
#[derive(Debug, Clone)]
pub struct DiagnosticsInput<'a> {
    /// The node's fully qualified name (the status name is `<node>: estimator`).
    pub node: &'a str,
    /// Input topic names (IMUs, then pressure).
    pub inputs: &'a [String],
    /// The models' name and directory.
    pub model: &'a str,
    /// Configured rate.
    pub rate_hz: f64,
    /// What steps the filter (`timer` or `set`).
    pub step_on: &'a str,
    /// Counters now and at the start of the window.
    pub now: &'a PipelineCounters,
    /// The counters one window ago.
    pub before: &'a PipelineCounters,
    /// Window length, seconds.
    pub window_s: f64,
    /// Node-side measurements.
    pub stats: &'a NodeStats,
}

fn kv(key: &str, value: impl ToString) -> KeyValue {
    KeyValue {
        key: key.to_string(),
        value: value.to_string(),
    }
}

/// The `/diagnostics` message at `stamp_ns`: one status, level WARN when the window saw
/// predict-only ticks for over half of its steps, rejections or sensor timeouts, ERROR on
/// filter errors or when nothing was estimated.
pub fn diagnostics_message(stamp_ns: i64, d: &DiagnosticsInput<'_>) -> DiagnosticArray {
    let (now, before) = (d.now, d.before);
    let w = d.window_s.max(1e-9);
    let ticks = now.ticks - before.ticks;
    let steps = now.steps() - before.steps();
    let predict_only = (now.predicted_only + now.observation_refused)
        - (before.predicted_only + before.observation_refused);
    let share = if steps > 0 {
        predict_only as f64 / steps as f64
    } else {
        0.0
    };
    let rejected = now.rejected_total() - before.rejected_total();
    let timeouts = now.timeouts - before.timeouts;
    let filter_errors = now.filter_errors - before.filter_errors;
    let partial = now.partial_observations - before.partial_observations;
    let mut values = vec![
        kv("model", d.model),
        kv("rate_hz", d.rate_hz),
        kv("step_on", d.step_on),
        kv("output_rate_hz", format!("{:.2}", steps as f64 / w)),
        kv("tick_rate_hz", format!("{:.2}", ticks as f64 / w)),
        kv("ticks", now.ticks),
        kv("steps", now.steps()),
        kv("waiting_ticks", now.waiting),
        kv("updated", now.updated),
        kv("predict_only_share", format!("{share:.4}")),
        kv(
            "predict_only_share_total",
            format!("{:.4}", now.predict_only_share()),
        ),
        kv("sensor_timeouts", now.timeouts),
        kv("filter_errors", now.filter_errors),
        kv("ensemble_dropped", now.ensemble_dropped),
        kv("sets", now.sets),
        kv("sync_dropped", now.sync_dropped),
        kv("superseded_sets", now.superseded_sets),
        kv("rejected", now.rejected_total()),
        kv("resets", now.resets),
        kv("set_pose_calls", now.set_pose_calls),
        kv("set_pose_refused", now.set_pose_refused),
        kv("time_jumps", now.time_jumps),
        kv("imu_silenced", now.imu_silenced),
        kv("imu_returned", now.imu_returned),
        kv("partial_sets", now.partial_sets),
        kv("partial_observations", now.partial_observations),
    ];
    for r in RejectReason::ALL.iter() {
        values.push(kv(&format!("rejected.{}", r.name()), now.rejected_for(*r)));
    }
    values.push(kv(
        "step_latency_mean_ms",
        format!("{:.3}", d.stats.latency_mean_s * 1e3),
    ));
    values.push(kv(
        "step_latency_max_ms",
        format!("{:.3}", d.stats.latency_max_s * 1e3),
    ));
    values.push(kv(
        "step_latency_total_mean_ms",
        format!("{:.3}", d.stats.latency_total_mean_s * 1e3),
    ));
    values.push(kv("publish_failures", d.stats.publish_failures));
    for (i, (topic, (c, b))) in d
        .inputs
        .iter()
        .zip(now.inputs().iter().zip(before.inputs()))
        .enumerate()
    {
        values.push(kv(
            &format!("input.{topic}.rate_hz"),
            format!("{:.2}", (c.received - b.received) as f64 / w),
        ));
        values.push(kv(&format!("input.{topic}.received"), c.received));
        values.push(kv(&format!("input.{topic}.rejected"), c.rejected_total()));
        let decode = d.stats.decode_errors.get(i).copied().unwrap_or(0);
        values.push(kv(&format!("input.{topic}.decode_errors"), decode));
        if i < 32 {
            let silent = now.silent_imus & (1 << i) != 0;
            values.push(kv(&format!("input.{topic}.silent"), silent));
        }
    }
    let jumps = now.time_jumps - before.time_jumps;
    let silent: Vec<&str> = d
        .inputs
        .iter()
        .enumerate()
        .filter(|(i, _)| *i < 32 && now.silent_imus & (1 << i) != 0)
        .map(|(_, t)| t.as_str())
        .collect();
    let (level, message) = if filter_errors > 0 {
        (
            DiagnosticStatus::ERROR,
            format!("{filter_errors} filter errors in the last {w:.1} s"),
        )
    } else if jumps > 0 {
        (
            DiagnosticStatus::WARN,
            format!("time jump: input stamps went back, inputs and filter restarted ({jumps} in the last {w:.1} s)"),
        )
    } else if steps == 0 {
        (
            DiagnosticStatus::WARN,
            "no estimate: waiting for a synchronised set and a pressure command".to_string(),
        )
    } else if !silent.is_empty() {
        (
            DiagnosticStatus::WARN,
            format!("silent, left out of the sets: {}", silent.join(", ")),
        )
    } else if partial * 10 > steps {
        (
            DiagnosticStatus::WARN,
            format!(
                "inputs lost: {partial} of {steps} steps corrected with the IMUs that arrived (partial observations) in the last {w:.1} s"
            ),
        )
    } else if timeouts > 0 || share > 0.5 || rejected > 0 {
        (
            DiagnosticStatus::WARN,
            format!(
                "predict-only share {share:.2}, {timeouts} sensor timeouts, {rejected} rejected inputs in the last {w:.1} s"
            ),
        )
    } else {
        (DiagnosticStatus::OK, "estimating".to_string())
    };
    DiagnosticArray {
        header: Header {
            stamp: Time::from_nanos(stamp_ns),
            frame_id: String::new(),
        },
        status: vec![DiagnosticStatus {
            level,
            name: format!("{}: estimator", d.node),
            message,
            hardware_id: d.model.to_string(),
            values,
        }],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn levels_follow_the_window() {
        let inputs = vec!["/a".to_string(), "/p".to_string()];
        let before = PipelineCounters {
            n_inputs: 2,
            ..Default::default()
        };
        let mut now = before;
        let stats = NodeStats::default();
        let input = |now: &PipelineCounters| {
            diagnostics_message(
                5,
                &DiagnosticsInput {
                    node: "/denkf",
                    inputs: &inputs,
                    model: "m",
                    rate_hz: 30.0,
                    step_on: "timer",
                    now,
                    before: &before,
                    window_s: 1.0,
                    stats: &stats,
                },
            )
        };
        assert_eq!(input(&now).status[0].level, DiagnosticStatus::WARN);
        now.ticks = 30;
        now.updated = 30;
        now.input[0].received = 50;
        let m = input(&now);
        assert_eq!(m.status[0].level, DiagnosticStatus::OK);
        let rate = m.status[0]
            .values
            .iter()
            .find(|v| v.key == "input./a.rate_hz")
            .unwrap();
        assert_eq!(rate.value, "50.00");
        now.filter_errors = 1;
        assert_eq!(input(&now).status[0].level, DiagnosticStatus::ERROR);
    }
}
