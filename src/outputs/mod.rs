//! Where a tick's estimates go. The estimate topics are the node's, resolved and remapped
//! ([`EstimateTopics`], from the [`NodeSetup`]); [`BagEstimates`] writes them into a bag (the
//! node's `--record`, `denkf replay --out`) and [`DdsEstimates`] publishes them (the node,
//! `denkf replay --publish`), each the one place its kind of output is made. A new output
//! topic is added here: a field of [`EstimateTopics`], then its writer in both sinks.

mod bag;
mod dds;

pub use bag::BagEstimates;
pub use dds::DdsEstimates;

use crate::node::NodeSetup;
use crate::qos::QosProfile;

/// The estimate topics: names as resolved and remapped, and the QoS they are offered with.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimateTopics {
    /// `~/pose`.
    pub pose: (String, QosProfile),
    /// `~/ensemble`.
    pub ensemble: (String, QosProfile),
    /// `~/virtual_force`.
    pub virtual_force: (String, QosProfile),
    /// `/tf`, when `publish_tf`.
    pub tf: Option<(String, QosProfile)>,
}

impl EstimateTopics {
    /// The topics of the node `setup` describes.
    pub fn of(setup: &NodeSetup) -> Self {
        Self {
            pose: (setup.pose_topic.clone(), setup.pose_qos),
            ensemble: (setup.ensemble_topic.clone(), setup.ensemble_qos),
            virtual_force: (setup.virtual_force_topic.clone(), setup.virtual_force_qos),
            tf: setup.tf_topic.as_ref().map(|t| (t.clone(), setup.tf_qos)),
        }
    }
}
