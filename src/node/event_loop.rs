//! The node's main loop: inputs from the channel to the pipeline in arrival order
//! ([`Pipeline::handle`]), the ticks the clock makes due, the outputs to the publishers, the
//! recording and the live error figures, `/diagnostics` every [`DIAGNOSTICS_PERIOD`].

use std::convert::Infallible;
use std::future::Future;
use std::time::Duration;

use tokio::sync::mpsc;
use tokio::time::Instant;

use crate::filter::FilterError;
use crate::msg::geometry_msgs::PoseStamped;
use crate::node::diagnostics::RecordingWindow;
use crate::node::feeds::{Feeds, Input};
use crate::node::mocap::{LiveAccuracy, MocapSummary};
use crate::node::publishers::Outputs;
use crate::node::record::Recorder;
use crate::node::{
    diagnostics_message, DiagnosticsInput, InputLog, NodeClock, NodeSetup, NodeStats,
    DIAGNOSTICS_PERIOD,
};
use crate::pipeline::{
    Input as PipelineInput, InputReport, Pipeline, PipelineCounters, PipelineModels, StepOutput,
};
use crate::sync::Nanos;

/// The main loop's state: the pipeline, the inputs waiting for it, and where outputs go.
pub(super) struct LoopState<M: PipelineModels> {
    pipeline: Pipeline<M>,
    /// Inputs taken from the channel, not yet handed to the pipeline (arrival order).
    queue: std::collections::VecDeque<Input>,
    log: InputLog,
    /// The input topics' names (IMUs, then the pressure command).
    inputs: Vec<String>,
    sink: OutputSide,
}

/// Where the node's outputs go, and what it measures of them.
pub(super) struct OutputSide {
    outputs: Outputs,
    recorder: Option<Recorder>,
    /// Live error figures, with `mocap_topic` set.
    mocap: Option<LiveAccuracy>,
    /// Step latency in the diagnostics window: sum, max (s), count.
    latency_window: (f64, f64, u64),
    /// Since the start: sum (s), count.
    latency_total: (f64, u64),
    /// When the pipeline was last handed work or gave an output: the next output's latency
    /// runs from there.
    mark: Instant,
    published: u64,
    first_output: bool,
    /// No input is given an arrival time before this: the previous input's, or the previous
    /// tick's stamp. So arrival times increase in push order and no input lands before a tick
    /// already performed, which is the order replay rebuilds from log times.
    time_floor: Nanos,
}

impl OutputSide {
    fn latency_total_mean_s(&self) -> f64 {
        if self.latency_total.1 > 0 {
            self.latency_total.0 / self.latency_total.1 as f64
        } else {
            0.0
        }
    }

    /// One tick's output: measured, logged, recorded, scored and published.
    fn take(&mut self, log: &mut InputLog, out: StepOutput, error: Option<&FilterError>) {
        let dt = self.mark.elapsed().as_secs_f64();
        self.time_floor = self.time_floor.max(out.stamp_ns);
        self.latency_window.0 += dt;
        self.latency_window.1 = self.latency_window.1.max(dt);
        self.latency_window.2 += 1;
        self.latency_total.0 += dt;
        self.latency_total.1 += 1;
        if let Some(e) = error {
            log.filter_error(out.stamp_ns, e);
        }
        if let Some(r) = &mut self.recorder {
            r.output(&out);
        }
        if let Some(m) = &mut self.mocap {
            m.estimate(&out);
        }
        if self.outputs.publish(out) {
            self.published += 1;
            if self.first_output {
                self.first_output = false;
                tracing::info!("first estimate published");
            }
        }
        self.mark = Instant::now();
    }
}

impl<M: PipelineModels> LoopState<M> {
    /// An input taken from the channel, its arrival time raised to the floor if below it.
    fn admit(&mut self, mut input: Input) -> Input {
        if input.arrival_ns() < self.sink.time_floor {
            input.set_arrival_ns(self.sink.time_floor);
        }
        self.sink.time_floor = input.arrival_ns();
        input
    }

    /// Hands one input to the pipeline (recorded first) with the ticks due around it
    /// ([`Pipeline::handle`]); logs what it did and answers a service call.
    fn push(&mut self, input: Input) {
        if let Some(r) = &mut self.sink.recorder {
            r.input(&input);
        }
        let at = input.arrival_ns();
        match input {
            Input::Imu(i, imu, _) => {
                self.handle(at, PipelineInput::Imu(i, &imu));
            }
            Input::Pressure(c, _) => {
                self.handle(at, PipelineInput::Pressure(&c));
            }
            Input::Reset(_, reply) => {
                self.handle(at, PipelineInput::Reset);
                tracing::info!(
                    "reset: the ensemble is dropped; the next synchronised set re-initialises it"
                );
                if let Some(reply) = reply {
                    let _ = reply.send(Ok(
                        "ensemble dropped; the next synchronised set re-initialises it".into(),
                    ));
                }
            }
            Input::SetPose(pose, _, reply) => {
                let answer = match self.handle(at, PipelineInput::SetPose(&pose)).result {
                    Ok(()) => {
                        let p = &pose.pose.pose.position;
                        tracing::info!(
                            x = p.x,
                            y = p.y,
                            z = p.z,
                            "set_pose: the next step draws the ensemble around this pose"
                        );
                        Ok("pose taken: the next step draws the ensemble around it".to_string())
                    }
                    Err(e) => Err(e.to_string()),
                };
                if let Some(reply) = reply {
                    let _ = reply.send(answer);
                }
            }
        }
    }

    /// [`Pipeline::handle`] with the outputs going to the sink; the report logged.
    fn handle(&mut self, at: Nanos, input: PipelineInput<'_>) -> InputReport {
        let (sink, log) = (&mut self.sink, &mut self.log);
        sink.mark = Instant::now();
        let Ok(report) = self.pipeline.handle(at, input, &mut |out, error| {
            sink.take(log, out, error);
            Ok::<(), Infallible>(())
        });
        self.log.report(at, &report);
        report
    }

    /// Takes what the channel holds, then hands the inputs over in arrival order (each with
    /// the ticks due around it, [`Pipeline::handle`]) and performs the ticks due now: the order
    /// replay follows with log times. With `step_on: timer` the schedule starts at the first
    /// input's arrival (tick 0, which only waits).
    fn advance(&mut self, clock: &NodeClock, rx: &mut mpsc::Receiver<Input>) {
        while let Ok(input) = rx.try_recv() {
            let input = self.admit(input);
            self.queue.push_back(input);
        }
        // Read after the channel: every queued arrival is at or before `now`.
        let now = clock.now_ns();
        while let Some(input) = self.queue.pop_front() {
            self.push(input);
        }
        let (sink, log) = (&mut self.sink, &mut self.log);
        sink.mark = Instant::now();
        let Ok(()) = self.pipeline.advance(now, &mut |out, error| {
            sink.take(log, out, error);
            Ok::<(), Infallible>(())
        });
    }

    /// The loop's state before the first input.
    pub(super) fn new(
        pipeline: Pipeline<M>,
        inputs: Vec<String>,
        outputs: Outputs,
        recorder: Option<Recorder>,
        mocap: Option<LiveAccuracy>,
    ) -> Self {
        Self {
            pipeline,
            queue: std::collections::VecDeque::new(),
            log: InputLog::new(inputs.clone()),
            inputs,
            sink: OutputSide {
                outputs,
                recorder,
                mocap,
                latency_window: (0.0, 0.0, 0),
                latency_total: (0.0, 0),
                mark: Instant::now(),
                published: 0,
                first_output: true,
                time_floor: Nanos::MIN,
            },
        }
    }

    /// Runs until `stop` resolves or the inputs end; returns what stopped it.
    pub(super) async fn run(
        &mut self,
        setup: &NodeSetup,
        clock: NodeClock,
        feeds: &Feeds,
        mut rx: mpsc::Receiver<Input>,
        mut mocap_rx: mpsc::Receiver<(Box<PoseStamped>, Nanos)>,
        stop: impl Future<Output = &'static str>,
    ) -> &'static str {
        let mut stop = std::pin::pin!(stop);
        let mut window = DiagnosticsWindow {
            before: *self.pipeline.counters(),
            at: Instant::now(),
            recording_dropped: 0,
        };
        let mut next_diag = window.at + DIAGNOSTICS_PERIOD;
        loop {
            // The schedule starts at the first input's arrival (as replay's at the first message).
            let tick_at = self
                .pipeline
                .next_tick_ns()
                .map(|ns| clock.instant_at(ns))
                .unwrap_or_else(|| Instant::now() + Duration::from_secs(3600));
            tokio::select! {
                biased;
                name = &mut stop => return name,
                _ = tokio::time::sleep_until(tick_at) => self.advance(&clock, &mut rx),
                _ = tokio::time::sleep_until(next_diag) => {
                    self.publish_diagnostics(setup, clock, feeds, &mut window);
                    while next_diag <= window.at {
                        next_diag += DIAGNOSTICS_PERIOD;
                    }
                }
                Some((pose, arrival)) = mocap_rx.recv() => {
                    if let Some(m) = &mut self.sink.mocap {
                        m.truth(&pose, arrival);
                    }
                }
                input = rx.recv() => match input {
                    Some(input) => {
                        let input = self.admit(input);
                        self.queue.push_back(input);
                        self.advance(&clock, &mut rx);
                    }
                    None => return "the subscriptions ended",
                },
            }
        }
    }

    /// Ends the run: the recording finished; the counters, the outputs published and the live
    /// error figures.
    pub(super) fn finish(mut self) -> (PipelineCounters, u64, Option<MocapSummary>) {
        if let Some(r) = self.sink.recorder.take() {
            r.finish();
        }
        let mocap = self.sink.mocap.as_ref().map(LiveAccuracy::summary);
        (*self.pipeline.counters(), self.sink.published, mocap)
    }

    /// The node's figures: over the diagnostics window when `window`, else over the run.
    pub(super) fn stats(&self, feeds: &Feeds, window: bool) -> NodeStats {
        let (sum, max, n) = self.sink.latency_window;
        NodeStats {
            latency_mean_s: if window && n > 0 { sum / n as f64 } else { 0.0 },
            latency_max_s: if window { max } else { 0.0 },
            latency_total_mean_s: self.sink.latency_total_mean_s(),
            decode_errors: feeds.decode_errors(),
            publish_failures: self.sink.outputs.failures,
        }
    }

    /// Publishes (and records) `/diagnostics` over the window since the last, and starts the
    /// next window.
    fn publish_diagnostics(
        &mut self,
        setup: &NodeSetup,
        clock: NodeClock,
        feeds: &Feeds,
        window: &mut DiagnosticsWindow,
    ) {
        let now_i = Instant::now();
        let now = *self.pipeline.counters();
        let stats = self.stats(feeds, true);
        let fq = setup.names.fully_qualified();
        let recording = self.sink.recorder.as_ref().map(|r| RecordingWindow {
            now: r.health(),
            dropped_before: window.recording_dropped,
        });
        let mut msg = diagnostics_message(
            clock.now_ns(),
            &DiagnosticsInput {
                node: &fq,
                inputs: &self.inputs,
                model: &setup.model,
                rate_hz: self.pipeline.params().schedule.rate_hz,
                step_on: self.pipeline.params().schedule.step_on.name(),
                now: &now,
                before: &window.before,
                window_s: now_i.duration_since(window.at).as_secs_f64(),
                stats: &stats,
                recording,
            },
        );
        if let (Some(m), Some(status)) = (&mut self.sink.mocap, msg.status.first_mut()) {
            status.values.extend(m.diagnostics());
        }
        if let Some(r) = &mut self.sink.recorder {
            r.diagnostics(clock.now_ns(), &msg);
        }
        self.sink.outputs.diagnostics(msg);
        *window = DiagnosticsWindow {
            before: now,
            at: now_i,
            recording_dropped: recording.map_or(0, |r| r.now.dropped),
        };
        self.sink.latency_window = (0.0, 0.0, 0);
    }
}

/// Where the current diagnostics window started: the counters, the instant and the records the
/// recording had dropped.
struct DiagnosticsWindow {
    before: PipelineCounters,
    at: Instant,
    recording_dropped: u64,
}
