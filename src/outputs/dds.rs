//! The estimates onto DDS.

use crate::dds::{DdsError, RosNode, RosPublisher, WhenFull};
use crate::msg::geometry_msgs::PoseWithCovarianceStamped;
use crate::msg::tf2_msgs::TFMessage;
use crate::msg::{EnsembleState, RosMessage, VirtualForce};
use crate::outputs::EstimateTopics;
use crate::pipeline::StepOutput;

/// One publisher per estimate topic.
pub struct DdsEstimates {
    pose: RosPublisher<PoseWithCovarianceStamped>,
    ensemble: RosPublisher<EnsembleState>,
    virtual_force: RosPublisher<VirtualForce>,
    tf: Option<RosPublisher<TFMessage>>,
}

impl DdsEstimates {
    /// Creates the publishers on `node`; a full send window is handled as `when_full` says.
    pub fn create(
        node: &mut RosNode,
        topics: &EstimateTopics,
        when_full: WhenFull,
    ) -> Result<Self, DdsError> {
        let (pose, ensemble, vf) = (&topics.pose, &topics.ensemble, &topics.virtual_force);
        Ok(Self {
            pose: node.publisher_with(&pose.0, &pose.1, when_full)?,
            ensemble: node.publisher_with(&ensemble.0, &ensemble.1, when_full)?,
            virtual_force: node.publisher_with(&vf.0, &vf.1, when_full)?,
            tf: topics
                .tf
                .as_ref()
                .map(|(name, qos)| node.publisher_with(name, qos, when_full))
                .transpose()?,
        })
    }

    /// Publishes a tick's messages, telling `sent` each topic's result; false when it has none.
    pub fn publish(
        &self,
        out: StepOutput,
        sent: &mut dyn FnMut(&str, Result<(), DdsError>),
    ) -> bool {
        let Some(m) = out.messages else {
            return false;
        };
        send(sent, &self.pose, m.pose);
        send(sent, &self.ensemble, m.ensemble);
        send(sent, &self.virtual_force, m.virtual_force);
        if let (Some(p), Some(tf)) = (&self.tf, m.tf) {
            let msg = TFMessage {
                transforms: vec![tf],
            };
            send(sent, p, msg);
        }
        true
    }
}

fn send<T: RosMessage>(
    sent: &mut dyn FnMut(&str, Result<(), DdsError>),
    p: &RosPublisher<T>,
    msg: T,
) {
    sent(p.topic(), p.publish(msg));
}
