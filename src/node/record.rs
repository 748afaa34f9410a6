//! `--record`: what the node took and published, into a bag that `denkf replay` reproduces.

use crate::msg::diagnostic_msgs::DiagnosticArray;
use crate::msg::geometry_msgs::PoseWithCovarianceStamped;
use crate::msg::sensor_msgs::Imu;
use crate::msg::std_msgs::Empty;
use crate::msg::PressureCommand;
use crate::node::feeds::Input;
use crate::node::{NodeError, NodeSetup, RECORD_RESET_TOPIC, RECORD_SET_POSE_TOPIC};
use crate::outputs::{BagEstimates, EstimateTopics};
use crate::pipeline::StepOutput;
use crate::qos::QosProfile;
use crate::sync::Nanos;

/// Writes what the node took and published to a rosbag2 MCAP bag: the inputs under the params'
/// topic names with their **arrival** times as log times (so `denkf replay` with the same params
/// file and seed reproduces the estimates), `reset` and `set_pose` calls likewise under
/// [`RECORD_RESET_TOPIC`] and [`RECORD_SET_POSE_TOPIC`], the outputs at their stamps.
pub(super) struct Recorder {
    bag: crate::bag::BagWriter,
    imus: Vec<crate::bag::TopicId>,
    pressure: crate::bag::TopicId,
    estimates: BagEstimates,
    diagnostics: crate::bag::TopicId,
    reset: crate::bag::TopicId,
    set_pose: crate::bag::TopicId,
    failed: bool,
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
        for (t, q) in params.imu_topics.iter().zip(&setup.imu_qos) {
            imus.push(bag.add_topic::<Imu>(t, q).map_err(fail)?);
        }
        Ok(Self {
            pressure: bag
                .add_topic::<PressureCommand>(&params.pressure_topic, &setup.pressure_qos)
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
            failed: false,
        })
    }

    fn check(&mut self, r: Result<(), crate::bag::BagError>) {
        if let Err(e) = r {
            if !self.failed {
                tracing::warn!("recording: {e} (recording stopped)");
            }
            self.failed = true;
        }
    }

    pub(super) fn input(&mut self, input: &Input) {
        if self.failed {
            return;
        }
        let t = input.arrival_ns().max(0) as u64;
        let r = match input {
            Input::Imu(i, imu, _) => self.bag.write(self.imus[*i], t, t, imu.as_ref()),
            Input::Pressure(c, _) => self.bag.write(self.pressure, t, t, c),
            Input::Reset(..) => self.bag.write(self.reset, t, t, &Empty::default()),
            Input::SetPose(pose, ..) => self.bag.write(self.set_pose, t, t, pose.as_ref()),
        };
        self.check(r);
    }

    pub(super) fn output(&mut self, out: &StepOutput) {
        if self.failed {
            return;
        }
        let r = self.estimates.write(&mut self.bag, out).map(|_| ());
        self.check(r);
    }

    /// A `/diagnostics` message as published, logged at `stamp_ns`.
    pub(super) fn diagnostics(&mut self, stamp_ns: Nanos, msg: &DiagnosticArray) {
        if self.failed {
            return;
        }
        let t = stamp_ns.max(0) as u64;
        let r = self.bag.write(self.diagnostics, t, t, msg);
        self.check(r);
    }

    pub(super) fn finish(self) {
        if self.failed {
            tracing::warn!(
                "the recording stopped at its first failed write: the file holds only the chunks written before it"
            );
            return;
        }
        match self.bag.finish() {
            Ok(s) => tracing::info!(
                "recorded {} messages to {}",
                s.message_count,
                s.path.display()
            ),
            Err(e) => tracing::warn!("finishing the recording: {e}"),
        }
    }
}
