//! The node's `/diagnostics` (sans-io): the estimator's status, counters over the last window
//! and in total, and with `--record` the recording's status beside it.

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

/// Where the recording (`--record`) stands, from its writer queue.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RecordingHealth {
    /// Records written to the bag.
    pub written: u64,
    /// Records dropped because the queue was full (the disk behind), since the start.
    pub dropped: u64,
    /// Records waiting for the disk.
    pub backlog: u64,
    /// Room in the queue, records.
    pub capacity: u64,
    /// A write failed: the recording stopped.
    pub stopped: bool,
}

/// The recording now and one diagnostics window ago.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RecordingWindow {
    pub now: RecordingHealth,
    /// `dropped` at the start of the window.
    pub dropped_before: u64,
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
    /// The recording, with `--record`.
    pub recording: Option<RecordingWindow>,
}

fn kv(key: &str, value: impl ToString) -> KeyValue {
    KeyValue {
        key: key.to_string(),
        value: value.to_string(),
    }
}

/// The `/diagnostics` message at `stamp_ns`: the estimator's status (level WARN when the
/// window saw predict-only ticks for over half of its steps, rejections or sensor timeouts,
/// ERROR on filter errors or when nothing was estimated), then the recording's, if any.
pub fn diagnostics_message(stamp_ns: i64, d: &DiagnosticsInput<'_>) -> DiagnosticArray {
    let mut status = vec![estimator_status(d)];
    status.extend(d.recording.map(|r| recording_status(d, &r)));
    DiagnosticArray {
        header: Header {
            stamp: Time::from_nanos(stamp_ns),
            frame_id: String::new(),
        },
        status,
    }
}

/// `<node>: recording`: WARN while the disk is behind (records dropped in the window, or the
/// queue over half full), ERROR once a write failed (the recording stopped; the estimates go
/// on), else OK.
fn recording_status(d: &DiagnosticsInput<'_>, r: &RecordingWindow) -> DiagnosticStatus {
    let now = r.now;
    let dropped = now.dropped.saturating_sub(r.dropped_before);
    let w = d.window_s.max(1e-9);
    let verdict = if now.stopped {
        (
            DiagnosticStatus::ERROR,
            "recording stopped at a failed write (see the log); the estimates go on".to_string(),
        )
    } else if dropped > 0 {
        (
            DiagnosticStatus::WARN,
            format!(
                "the disk is behind: {dropped} records dropped from the recording in the last {w:.1} s (the estimates are not affected)"
            ),
        )
    } else if now.backlog * 2 > now.capacity {
        (
            DiagnosticStatus::WARN,
            format!(
                "the disk is behind: {} of {} queued records wait to be written",
                now.backlog, now.capacity
            ),
        )
    } else {
        (DiagnosticStatus::OK, "recording".to_string())
    };
    let values = vec![
        kv("written", now.written),
        kv("dropped", now.dropped),
        kv("backlog", now.backlog),
        kv("capacity", now.capacity),
        kv("stopped", now.stopped),
    ];
    status(d, "recording", verdict, values)
}

/// A status named `<node>: <component>`, its hardware id the models.
fn status(
    d: &DiagnosticsInput<'_>,
    component: &str,
    (level, message): (u8, String),
    values: Vec<KeyValue>,
) -> DiagnosticStatus {
    DiagnosticStatus {
        level,
        name: format!("{}: {component}", d.node),
        message,
        hardware_id: d.model.to_string(),
        values,
    }
}

/// `<node>: estimator`: the pipeline's counters and the level they call for.
fn estimator_status(d: &DiagnosticsInput<'_>) -> DiagnosticStatus {
    let window = Window::of(d);
    status(
        d,
        "estimator",
        verdict(d, &window),
        estimator_values(d, &window),
    )
}

/// What happened in the diagnostics window.
#[derive(Clone, Copy)]
struct Window {
    /// Window length, s.
    w: f64,
    ticks: u64,
    steps: u64,
    /// Share of the steps that predicted only.
    share: f64,
    rejected: u64,
    timeouts: u64,
    filter_errors: u64,
    partial: u64,
    jumps: u64,
}

impl Window {
    fn of(d: &DiagnosticsInput<'_>) -> Self {
        let (now, before) = (d.now, d.before);
        let steps = now.steps() - before.steps();
        let predict_only = (now.predicted_only + now.observation_refused)
            - (before.predicted_only + before.observation_refused);
        Self {
            w: d.window_s.max(1e-9),
            ticks: now.ticks - before.ticks,
            steps,
            share: if steps > 0 {
                predict_only as f64 / steps as f64
            } else {
                0.0
            },
            rejected: now.rejected_total() - before.rejected_total(),
            timeouts: now.timeouts - before.timeouts,
            filter_errors: now.filter_errors - before.filter_errors,
            partial: now.partial_observations - before.partial_observations,
            jumps: now.time_jumps - before.time_jumps,
        }
    }
}

/// The estimator status's key-values: the counters in total, the window's rates, per input.
fn estimator_values(d: &DiagnosticsInput<'_>, window: &Window) -> Vec<KeyValue> {
    let (now, before) = (d.now, d.before);
    let Window {
        w,
        ticks,
        steps,
        share,
        ..
    } = *window;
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
    values
}

/// The estimator's level and message for the window: ERROR on filter errors; WARN on a time
/// jump, no estimate, a silent IMU, lost inputs, timeouts, rejections or mostly predict-only
/// steps; else OK.
fn verdict(d: &DiagnosticsInput<'_>, window: &Window) -> (u8, String) {
    let now = d.now;
    let Window {
        w,
        steps,
        share,
        rejected,
        timeouts,
        filter_errors,
        partial,
        jumps,
        ..
    } = *window;
    let silent: Vec<&str> = d
        .inputs
        .iter()
        .enumerate()
        .filter(|(i, _)| *i < 32 && now.silent_imus & (1 << i) != 0)
        .map(|(_, t)| t.as_str())
        .collect();
    if filter_errors > 0 {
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
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The message of a node `/denkf` at 30 Hz over a 1 s window.
    fn message(
        inputs: &[String],
        now: &PipelineCounters,
        before: &PipelineCounters,
        recording: Option<RecordingWindow>,
    ) -> DiagnosticArray {
        diagnostics_message(
            5,
            &DiagnosticsInput {
                node: "/denkf",
                inputs,
                model: "m",
                rate_hz: 30.0,
                step_on: "timer",
                now,
                before,
                window_s: 1.0,
                stats: &NodeStats::default(),
                recording,
            },
        )
    }

    #[test]
    fn levels_follow_the_window() {
        let inputs = vec!["/a".to_string(), "/p".to_string()];
        let before = PipelineCounters {
            n_inputs: 2,
            ..Default::default()
        };
        let mut now = before;
        let input = |now: &PipelineCounters| message(&inputs, now, &before, None);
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
        assert_eq!(
            input(&now).status.len(),
            1,
            "no recording, no recording status"
        );
    }

    #[test]
    fn the_recording_status_warns_while_the_disk_is_behind_and_errs_once_it_stopped() {
        let inputs = vec!["/a".to_string(), "/p".to_string()];
        let counters = PipelineCounters {
            n_inputs: 2,
            ticks: 30,
            updated: 30,
            ..Default::default()
        };
        let status = |now: RecordingHealth, dropped_before: u64| {
            let window = RecordingWindow {
                now,
                dropped_before,
            };
            let m = message(&inputs, &counters, &counters, Some(window));
            assert_eq!(m.status.len(), 2);
            assert_eq!(m.status[1].name, "/denkf: recording");
            m.status[1].clone()
        };
        let keeping_up = RecordingHealth {
            written: 900,
            dropped: 0,
            backlog: 12,
            capacity: 4096,
            stopped: false,
        };
        assert_eq!(status(keeping_up, 0).level, DiagnosticStatus::OK);
        // Over half the queue waiting: the disk is behind before anything is lost.
        let filling = RecordingHealth {
            backlog: 3000,
            ..keeping_up
        };
        let s = status(filling, 0);
        assert_eq!(s.level, DiagnosticStatus::WARN);
        assert!(s.message.contains("3000 of 4096"), "{}", s.message);
        // Records dropped in this window: WARN; dropped only in earlier windows: OK again.
        let losing = RecordingHealth {
            dropped: 250,
            ..keeping_up
        };
        let s = status(losing, 100);
        assert_eq!(s.level, DiagnosticStatus::WARN);
        assert!(s.message.contains("150 records dropped"), "{}", s.message);
        assert_eq!(status(losing, 250).level, DiagnosticStatus::OK);
        let dropped = s.values.iter().find(|v| v.key == "dropped").unwrap();
        assert_eq!(dropped.value, "250");
        let stopped = RecordingHealth {
            stopped: true,
            backlog: 0,
            ..keeping_up
        };
        assert_eq!(status(stopped, 0).level, DiagnosticStatus::ERROR);
    }
}
