//! The estimates into a bag, logged at their stamps.

use crate::bag::{BagError, BagWriter, TopicId};
use crate::msg::geometry_msgs::PoseWithCovarianceStamped;
use crate::msg::tf2_msgs::TFMessage;
use crate::msg::{EnsembleState, VirtualForce};
use crate::outputs::EstimateTopics;
use crate::pipeline::StepOutput;

/// The estimate topics of one bag.
#[derive(Debug, Clone, Copy)]
pub struct BagEstimates {
    pose: TopicId,
    ensemble: TopicId,
    virtual_force: TopicId,
    tf: Option<TopicId>,
}

impl BagEstimates {
    /// Adds the estimate topics to `bag`.
    pub fn add_to(bag: &mut BagWriter, topics: &EstimateTopics) -> Result<Self, BagError> {
        let (pose, ensemble, vf) = (&topics.pose, &topics.ensemble, &topics.virtual_force);
        Ok(Self {
            pose: bag.add_topic::<PoseWithCovarianceStamped>(&pose.0, &pose.1)?,
            ensemble: bag.add_topic::<EnsembleState>(&ensemble.0, &ensemble.1)?,
            virtual_force: bag.add_topic::<VirtualForce>(&vf.0, &vf.1)?,
            tf: match &topics.tf {
                Some((name, qos)) => Some(bag.add_topic::<TFMessage>(name, qos)?),
                None => None,
            },
        })
    }

    /// Writes a tick's messages at its stamp (log and publish time); false when it has none.
    pub fn write(&self, bag: &mut BagWriter, out: &StepOutput) -> Result<bool, BagError> {
        let Some(m) = &out.messages else {
            return Ok(false);
        };
        let t = out.stamp_ns.max(0) as u64;
        bag.write(self.pose, t, t, &m.pose)?;
        bag.write(self.ensemble, t, t, &m.ensemble)?;
        bag.write(self.virtual_force, t, t, &m.virtual_force)?;
        if let (Some(topic), Some(tf)) = (self.tf, &m.tf) {
            let msg = TFMessage {
                transforms: vec![tf.clone()],
            };
            bag.write(topic, t, t, &msg)?;
        }
        Ok(true)
    }
}
