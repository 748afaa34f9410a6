//! The node's publishers.

use crate::dds::{DdsError, RosNode, RosPublisher};
use crate::msg::diagnostic_msgs::DiagnosticArray;
use crate::node::{NodeSetup, OUTPUT_WHEN_FULL};
use crate::outputs::{DdsEstimates, EstimateTopics};
use crate::pipeline::StepOutput;
use crate::qos::QosProfile;

/// The node's publishers: the estimates and `/diagnostics`.
pub(super) struct Outputs {
    estimates: DdsEstimates,
    diagnostics: RosPublisher<DiagnosticArray>,
    /// Sends that failed (a full window, a DDS error).
    pub(super) failures: u64,
}

impl Outputs {
    pub(super) fn create(node: &mut RosNode, setup: &NodeSetup) -> Result<Self, DdsError> {
        Ok(Self {
            estimates: DdsEstimates::create(node, &EstimateTopics::of(setup), OUTPUT_WHEN_FULL)?,
            diagnostics: node.publisher_with(
                &setup.diagnostics_topic,
                &QosProfile::reliable(10),
                OUTPUT_WHEN_FULL,
            )?,
            failures: 0,
        })
    }

    /// Counts and logs a failed send.
    fn sent(failures: &mut u64, topic: &str, result: Result<(), DdsError>) {
        match result {
            Ok(()) => {}
            Err(DdsError::WouldBlock { .. }) => {
                *failures += 1;
                tracing::debug!(topic, "send window full: output dropped");
            }
            Err(e) => {
                *failures += 1;
                tracing::warn!(topic, "publishing failed: {e}");
            }
        }
    }

    /// Publishes a step's messages; true when there were any.
    pub(super) fn publish(&mut self, out: StepOutput) -> bool {
        let failures = &mut self.failures;
        self.estimates
            .publish(out, &mut |topic, r| Self::sent(failures, topic, r))
    }

    /// Publishes a `/diagnostics` message.
    pub(super) fn diagnostics(&mut self, msg: DiagnosticArray) {
        let topic = self.diagnostics.topic().to_string();
        Self::sent(&mut self.failures, &topic, self.diagnostics.publish(msg));
    }
}
