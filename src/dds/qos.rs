//! The crate's [`QosProfile`] as ros2-client's, which converts on to RustDDS `QosPolicies`.

use crate::qos::{Durability, History, QosProfile, Reliability};
use ros2_client::qos as rq;
use ros2_client::qos::WhenFull;
use std::time::Duration;

/// What a reliable [`RosNode::publisher`](super::RosNode::publisher) does when its send window
/// is full: wait up to 100 ms (ros2-client's historical default), then fail with
/// [`DdsError::WouldBlock`](super::DdsError::WouldBlock).
pub const DEFAULT_WHEN_FULL: WhenFull = WhenFull::Wait(Duration::from_millis(100));

/// Maps every field of `qos` to ros2-client's profile; `when_full` only matters when reliable.
/// The rest are ROS 2's defaults: infinite deadline, lifespan and lease, automatic liveliness.
/// A keep-last depth of 0 (ROS's "system default") becomes 1, as rmw_cyclonedds does.
pub fn to_ros2_qos(qos: &QosProfile, when_full: WhenFull) -> rq::QosProfile {
    let reliability = match qos.reliability {
        Reliability::Reliable => rq::Reliability::Reliable { when_full },
        Reliability::BestEffort => rq::Reliability::BestEffort,
    };
    let durability = match qos.durability {
        Durability::Volatile => rq::Durability::Volatile,
        Durability::TransientLocal => rq::Durability::TransientLocal,
    };
    let history = match qos.history {
        History::KeepLast => rq::History::KeepLast {
            depth: qos.depth.max(1) as usize,
        },
        History::KeepAll => rq::History::KeepAll,
    };
    rq::QosProfile {
        reliability,
        durability,
        history,
        deadline: None,
        lifespan: None,
        liveliness: rq::Liveliness::Automatic,
        liveliness_lease: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rustdds::policy;

    #[test]
    fn sensor_data_and_reliable_reach_rustdds() {
        let sensor = rustdds::QosPolicies::from(&to_ros2_qos(
            &QosProfile::sensor_data(5),
            DEFAULT_WHEN_FULL,
        ));
        assert_eq!(sensor.reliability(), Some(policy::Reliability::BestEffort));
        assert_eq!(
            sensor.history(),
            Some(policy::History::KeepLast { depth: 5 })
        );
        assert_eq!(sensor.durability(), Some(policy::Durability::Volatile));

        let reliable = rustdds::QosPolicies::from(&to_ros2_qos(
            &QosProfile::transient_local(10),
            WhenFull::Block,
        ));
        assert!(matches!(
            reliable.reliability(),
            Some(policy::Reliability::Reliable { max_blocking_time }) if max_blocking_time == rustdds::Duration::INFINITE
        ));
        assert_eq!(
            reliable.history(),
            Some(policy::History::KeepLast { depth: 10 })
        );
        assert_eq!(
            reliable.durability(),
            Some(policy::Durability::TransientLocal)
        );
    }

    #[test]
    fn depth_zero_and_keep_all() {
        let zero = QosProfile {
            depth: 0,
            ..QosProfile::reliable(0)
        };
        assert_eq!(
            to_ros2_qos(&zero, DEFAULT_WHEN_FULL).history,
            rq::History::KeepLast { depth: 1 }
        );
        let all = QosProfile {
            history: History::KeepAll,
            ..QosProfile::reliable(3)
        };
        assert_eq!(
            to_ros2_qos(&all, WhenFull::Fail).history,
            rq::History::KeepAll
        );
    }
}
