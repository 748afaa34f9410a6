//! `--record`: what the node took and published, into a bag that `denkf replay` reproduces.

use crate::msg::diagnostic_msgs::DiagnosticArray;
use crate::msg::geometry_msgs::PoseWithCovarianceStamped;
use crate::msg::sensor_msgs::Imu;
use crate::msg::std_msgs::Empty;
use crate::msg::PressureCommand;
use crate::node::feeds::Input;
use crate::node::record_queue::{Outcome, RecordQueue, RecordSink};
use crate::node::{NodeError, NodeSetup, RECORD_RESET_TOPIC, RECORD_SET_POSE_TOPIC};
use crate::outputs::{BagEstimates, EstimateTopics};
use crate::pipeline::StepOutput;
use crate::qos::QosProfile;
use crate::sync::Nanos;

/// Writes what the node took and published to a rosbag2 MCAP bag: the inputs under the params'
/// topic names with their **arrival** times as log times (so `denkf replay` with the same params
/// file and seed reproduces the estimates), `reset` and `set_pose` calls likewise under
/// [`RECORD_RESET_TOPIC`] and [`RECORD_SET_POSE_TOPIC`], the outputs at their stamps. The writes
/// happen on a thread of their own behind a bounded queue ([`RecordQueue`]): a slow or full disk
/// costs the recording, never the event loop.
pub(super) struct Recorder {
    queue: RecordQueue<Record>,
}

/// One thing to record, owned by the queue.
pub(super) enum Record {
    Imu(usize, Box<Imu>, u64),
    Pressure(PressureCommand, u64),
    Reset(u64),
    SetPose(Box<PoseWithCovarianceStamped>, u64),
    Output(Box<StepOutput>),
    Diagnostics(DiagnosticArray, u64),
}

/// How long the stop waits for a disk that is behind before it leaves what is still queued and
/// closes the bag: well inside the 5 s `ros2 launch` (and most service managers) wait after
/// SIGINT or SIGTERM before they escalate.
pub const RECORDING_STOP_GRACE: std::time::Duration = std::time::Duration::from_secs(3);

/// Records queued at most (about 12 s of the arm's traffic at 30 Hz with five IMUs at 50 Hz,
/// a few MiB): what a disk that stalls for longer costs the recording.
pub const RECORDING_QUEUE: usize = 4096;

/// The bag and its topics, on the writer thread.
struct BagRecording {
    bag: crate::bag::BagWriter,
    imus: Vec<crate::bag::TopicId>,
    pressure: crate::bag::TopicId,
    estimates: BagEstimates,
    diagnostics: crate::bag::TopicId,
    reset: crate::bag::TopicId,
    set_pose: crate::bag::TopicId,
}

impl RecordSink for BagRecording {
    type Record = Record;
    type Error = crate::bag::BagError;

    fn write(&mut self, record: &Record) -> Result<(), Self::Error> {
        match record {
            Record::Imu(i, imu, t) => self.bag.write(self.imus[*i], *t, *t, imu.as_ref()),
            Record::Pressure(c, t) => self.bag.write(self.pressure, *t, *t, c),
            Record::Reset(t) => self.bag.write(self.reset, *t, *t, &Empty::default()),
            Record::SetPose(pose, t) => self.bag.write(self.set_pose, *t, *t, pose.as_ref()),
            Record::Output(out) => self.estimates.write(&mut self.bag, out).map(|_| ()),
            Record::Diagnostics(msg, t) => self.bag.write(self.diagnostics, *t, *t, msg),
        }
    }

    fn finish(self) -> Result<String, Self::Error> {
        let s = self.bag.finish()?;
        Ok(format!(
            "recorded {} messages to {}",
            s.message_count,
            s.path.display()
        ))
    }
}

/// Uncompressed chunk size of `--record` (rosbag2 uses 768 KiB): a chunk is readable once it is
/// written whole, so on a disk that fills (or a crash) what is lost is the chunk being built, 64
/// KiB before compression. With 768 KiB a 300 KiB disk kept no readable message; with this, the
/// 1019 messages (3 s) before the failure (`tests/node_live.rs`).
pub const RECORDING_CHUNK_SIZE: u64 = 64 * 1024;

impl Recorder {
    pub(super) fn create(
        path: &std::path::Path,
        setup: &NodeSetup,
        params: &crate::params::DenkfParams,
    ) -> Result<Self, NodeError> {
        let fail = |e: crate::bag::BagError| NodeError::Record(e.to_string());
        let options = crate::bag::BagWriterOptions::default().with_chunk_size(RECORDING_CHUNK_SIZE);
        let mut bag = crate::bag::BagWriter::create(path, options).map_err(fail)?;
        let mut imus = Vec::new();
        for (t, q) in params.inputs.imu_topics.iter().zip(&setup.imu_qos) {
            imus.push(bag.add_topic::<Imu>(t, q).map_err(fail)?);
        }
        let recording = BagRecording {
            pressure: bag
                .add_topic::<PressureCommand>(&params.inputs.pressure_topic, &setup.pressure_qos)
                .map_err(fail)?,
            estimates: BagEstimates::add_to(&mut bag, &EstimateTopics::of(setup)).map_err(fail)?,
            diagnostics: bag
                .add_topic::<DiagnosticArray>(&setup.diagnostics_topic, &QosProfile::reliable(10))
                .map_err(fail)?,
            reset: bag
                .add_topic::<Empty>(RECORD_RESET_TOPIC, &QosProfile::reliable(10))
                .map_err(fail)?,
            set_pose: bag
                .add_topic::<PoseWithCovarianceStamped>(
                    RECORD_SET_POSE_TOPIC,
                    &QosProfile::reliable(10),
                )
                .map_err(fail)?,
            imus,
            bag,
        };
        let queue = RecordQueue::spawn(recording, RECORDING_QUEUE)
            .map_err(|e| NodeError::Record(format!("starting the recording's writer: {e}")))?;
        Ok(Self { queue })
    }

    pub(super) fn input(&mut self, input: &Input) {
        let t = input.arrival_ns().max(0) as u64;
        self.queue.push(match input {
            Input::Imu(i, imu, _) => Record::Imu(*i, imu.clone(), t),
            Input::Pressure(c, _) => Record::Pressure(c.clone(), t),
            Input::Reset(..) => Record::Reset(t),
            Input::SetPose(pose, ..) => Record::SetPose(pose.clone(), t),
        });
    }

    pub(super) fn output(&mut self, out: &StepOutput) {
        if out.messages.is_some() {
            self.queue.push(Record::Output(Box::new(out.clone())));
        }
    }

    /// A `/diagnostics` message as published, logged at `stamp_ns`.
    pub(super) fn diagnostics(&mut self, stamp_ns: Nanos, msg: &DiagnosticArray) {
        self.queue
            .push(Record::Diagnostics(msg.clone(), stamp_ns.max(0) as u64));
    }

    /// Where the recording stands.
    pub(super) fn health(&self) -> crate::node::diagnostics::RecordingHealth {
        self.queue.health()
    }

    /// Writes what is queued (for up to [`RECORDING_STOP_GRACE`]) and closes the bag.
    pub(super) fn finish(self) {
        let end = self.queue.finish(RECORDING_STOP_GRACE);
        let total = end.dropped + end.abandoned + end.written;
        if end.dropped > 0 {
            tracing::warn!(
                "recording: {} of {total} records dropped while the disk was behind",
                end.dropped,
            );
        }
        if end.abandoned > 0 {
            tracing::warn!(
                "recording: {} of {total} records still queued for the disk after {} s at the stop, not written",
                end.abandoned,
                RECORDING_STOP_GRACE.as_secs()
            );
        }
        match end.outcome {
            Outcome::Finished(summary) => tracing::info!("{summary}"),
            Outcome::WriteFailed(_) => tracing::warn!(
                "the recording stopped at its first failed write: the file holds only the chunks written before it"
            ),
            Outcome::FinishFailed(e) => tracing::warn!("finishing the recording: {e}"),
        }
    }
}
