//! A thin ROS 2 shell over [`ros2_client`] (RustDDS underneath): a context that honours the
//! ROS 2 environment, named nodes, and publishers typed by the crate's [`RosMessage`] mirrors
//! with QoS given as the crate's own [`QosProfile`](crate::qos::QosProfile).
//!
//! ```no_run
//! # async fn demo() -> Result<(), tensegrity_denkf::dds::DdsError> {
//! use tensegrity_denkf::qos::QosProfile;
//! use tensegrity_denkf::dds::RosContext;
//! use tensegrity_denkf::msg::sensor_msgs::Imu;
//!
//! // Domain from ROS_DOMAIN_ID (default 0); loopback only if asked or if the environment says so.
//! let context = RosContext::builder().loopback_only(true).build()?;
//! let mut node = context.node("sim_arm").namespace("/").build()?;
//! node.start_spinner()?; // inside a tokio runtime
//! let imu = node.publisher::<Imu>("/arm/imu/mount_01", &QosProfile::sensor_data(5))?;
//! imu.publish(Imu::default())?;
//! # Ok(()) }
//! ```
//!
//! What the shell adds to ros2-client, which reads none of the ROS 2 environment:
//! - `ROS_DOMAIN_ID` (0..=232, empty means 0) picks the domain unless
//!   [`RosContextBuilder::domain_id`] is given; `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST` (Jazzy)
//!   or the older `ROS_LOCALHOST_ONLY=1` turn on loopback-only mode unless
//!   [`RosContextBuilder::loopback_only`] is given. Loopback-only restricts RustDDS's multicast and
//!   advertised locators to 127.0.0.1 (`DomainParticipantBuilder::with_only_networks`); it is not
//!   a firewall: unicast sockets still bind to the wildcard address.
//! - Topic names are ROS names (`/arm/imu/mount_01`, or relative to the node's namespace);
//!   ros2-client mangles them to DDS names (`rt/arm/imu/mount_01`). DDS type names come from
//!   `T::DEF` (`sensor_msgs::msg::dds_::Imu_`), so any ROS 2 peer (rmw_cyclonedds, rmw_fastrtps)
//!   matches them.
//! - Every [`QosProfile`](crate::qos::QosProfile) field is mapped explicitly (ros2-client's own
//!   defaults differ from rclcpp's). Reliable publishers need a [`WhenFull`] policy: what
//!   `publish` does when the reliable send window is full of unacknowledged samples;
//!   [`RosNode::publisher`] waits up to [`DEFAULT_WHEN_FULL`] (100 ms) and then fails with
//!   [`DdsError::WouldBlock`], [`RosNode::publisher_with`] chooses. A keep-last depth of 0 (ROS's
//!   "system default") becomes 1, as rmw_cyclonedds does.
//!
//! Learnt on this machine (RustDDS 0.15.1 publishing, Cyclone DDS 11.0.1 from Python reading,
//! both in `loopback-netns`: only `lo`, multicast routed to it), `tests/dds_sim_publish.rs`:
//! - Discovery is quick: the publisher saw the peer's readers on all 10 topics 0.04-0.10 s after
//!   creating its participant, and the peer's first samples arrived 0.08-0.16 s after the
//!   publisher process was spawned. Samples written before the match are gone (volatile, best
//!   effort or reliable alike): 1-5 of 150 per topic at 50 Hz. Without the multicast route on
//!   `lo` the same pair can take ~8 s (TOOLCHAIN.md).
//! - Once matched, nothing else was lost on an idle machine. With the 2 cores busy, best-effort
//!   topics lost a few samples more (4 of 150 with two busy loops; once 22 of 150 on two topics
//!   while other DDS tests ran alongside); reliable topics lost none.
//! - Loopback-only mode (`with_only_networks([127.0.0.1])`) discovers Cyclone fine.
//! - A reliable reader does not match a best-effort writer (DDS request/offer rules; RustDDS
//!   logs `QoS mismatch Reliability`): a ROS tool subscribing with rclpy's default (reliable)
//!   QoS gets nothing from a sensor-data topic. Checked: 0 samples, against 146 for a
//!   best-effort reader beside it.
//! - ros2-client's `Publisher::get_subscription_count` logs an error for every call until the
//!   first match; [`RosPublisher::subscription_count`] asks RustDDS's discovery instead (no
//!   spinner needed).
//! - Drop order matters: dropping the context while the spinner task still ran made RustDDS log
//!   `Cannot remove Writer ... Disconnected`. Drop publishers and node, await the spinner's
//!   `JoinHandle` (it ends when the node is dropped), then drop the context.
//! - RustDDS warns `Message size = ...` for discovery messages over 1500 bytes and logs socket
//!   set-up at INFO; ros2-client logs each topic at INFO and warns when `ROS_DISTRO` is unset
//!   (set it to `jazzy`). `RUST_LOG=info,rustdds=warn,ros2_client=warn` keeps logs readable.
//! - In loopback-only mode a publisher and a subscriber in the *same* context matched but
//!   delivered nothing (TOOLCHAIN.md); use two contexts (or two processes).

mod node;
pub mod parameters;
mod qos;
mod service;
mod subscription;

pub use node::{RosContext, RosContextBuilder, RosNode, RosNodeBuilder, RosPublisher};
pub use qos::{to_ros2_qos, DEFAULT_WHEN_FULL};
pub use ros2_client::qos::WhenFull;
pub use ros2_client::RmwRequestId;
pub use service::{service_qos, RequestError, RequestId, RequestMapping, RosServer};
pub use subscription::{Received, RosSubscription, SubscriptionError};

/// The largest ROS_DOMAIN_ID whose RTPS ports fit in 16 bits (7400 + 250 * id + offsets).
pub const MAX_DOMAIN_ID: u16 = 232;

/// What can go wrong in the ROS 2 shell; each variant names what was being done.
#[derive(Debug, thiserror::Error)]
pub enum DdsError {
    /// `ROS_DOMAIN_ID` (or an explicit id) is not a number in 0..=232.
    #[error("ROS_DOMAIN_ID={value:?} is not a domain id (a whole number 0..={MAX_DOMAIN_ID})")]
    BadDomainId {
        /// The offending text.
        value: String,
    },
    /// RustDDS could not create the domain participant (sockets, threads).
    #[error("creating the DDS participant on domain {domain_id}")]
    Participant {
        /// The domain.
        domain_id: u16,
        /// RustDDS's error.
        #[source]
        source: rustdds::dds::CreateError,
    },
    /// ros2-client could not set up its context on the participant.
    #[error("creating the ROS 2 context on domain {domain_id}")]
    Context {
        /// The domain.
        domain_id: u16,
        /// ros2-client's error.
        #[source]
        source: ros2_client::CreateError,
    },
    /// The node name or namespace breaks the ROS 2 naming rules.
    #[error("invalid node name {name:?} in namespace {namespace:?}")]
    NodeName {
        /// The base name given.
        name: String,
        /// The namespace given.
        namespace: String,
        /// What is wrong with it.
        #[source]
        source: ros2_client::names::NameError,
    },
    /// ros2-client could not create the node.
    #[error("creating node {node}")]
    Node {
        /// Fully qualified node name.
        node: String,
        /// ros2-client's error.
        #[source]
        source: ros2_client::NodeCreateError,
    },
    /// The topic name breaks the ROS 2 naming rules.
    #[error("invalid topic name {topic:?}")]
    TopicName {
        /// The name given.
        topic: String,
        /// What is wrong with it.
        #[source]
        source: ros2_client::names::NameError,
    },
    /// ros2-client could not create the topic or the publisher on it.
    #[error("creating a publisher of {type_name} on {topic}")]
    Publisher {
        /// The topic's ROS name.
        topic: String,
        /// The ROS 2 type name.
        type_name: &'static str,
        /// ros2-client's error.
        #[source]
        source: ros2_client::CreateError,
    },
    /// The spinner could not be created or started.
    #[error("starting the spinner of node {node}: {reason}")]
    Spinner {
        /// Fully qualified node name.
        node: String,
        /// Why.
        reason: String,
    },
    /// A reliable publisher's send window stayed full for its whole [`WhenFull`] wait:
    /// some reliable subscriber is not acknowledging. The sample was not sent.
    #[error("publishing on {topic}: the reliable send window stayed full (a subscriber is not keeping up)")]
    WouldBlock {
        /// The topic's ROS name.
        topic: String,
    },
    /// ros2-client could not create a service's request reader or reply writer.
    #[error("creating a server of {type_name} at {service}")]
    Service {
        /// The service's ROS name.
        service: String,
        /// The ROS 2 service type name.
        type_name: &'static str,
        /// ros2-client's error.
        #[source]
        source: ros2_client::CreateError,
    },
    /// A service reply could not be sent.
    #[error("replying on {service}: {reason}")]
    Respond {
        /// The service's ROS name.
        service: String,
        /// ros2-client's error, as text.
        reason: String,
    },
    /// Any other failure to publish (serialisation, I/O, a stopped background thread).
    #[error("publishing on {topic}")]
    Publish {
        /// The topic's ROS name.
        topic: String,
        /// ros2-client's error.
        #[source]
        source: ros2_client::WriteError<()>,
    },
}

/// Parses a `ROS_DOMAIN_ID` value as ROS 2 does: unset or empty (after trimming) means 0.
pub fn parse_domain_id(value: Option<&str>) -> Result<u16, DdsError> {
    let text = value.map(str::trim).unwrap_or("");
    if text.is_empty() {
        return Ok(0);
    }
    match text.parse::<u16>() {
        Ok(id) if id <= MAX_DOMAIN_ID => Ok(id),
        _ => Err(DdsError::BadDomainId {
            value: text.to_string(),
        }),
    }
}

/// Whether the ROS 2 environment asks for localhost-only discovery: Jazzy's
/// `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST` or the deprecated `ROS_LOCALHOST_ONLY=1`.
pub fn localhost_only_from(discovery_range: Option<&str>, localhost_only: Option<&str>) -> bool {
    discovery_range.is_some_and(|v| v.trim().eq_ignore_ascii_case("localhost"))
        || localhost_only.is_some_and(|v| v.trim() == "1")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn domain_ids_as_ros2_reads_them() {
        assert_eq!(parse_domain_id(None).unwrap(), 0);
        assert_eq!(parse_domain_id(Some("")).unwrap(), 0);
        assert_eq!(parse_domain_id(Some(" 42 ")).unwrap(), 42);
        assert_eq!(parse_domain_id(Some("232")).unwrap(), 232);
        for bad in ["233", "-1", "7x", "65536", "1.5"] {
            let err = parse_domain_id(Some(bad)).unwrap_err();
            assert!(
                matches!(&err, DdsError::BadDomainId { value } if value == bad),
                "{bad}: {err}"
            );
        }
    }

    #[test]
    fn localhost_only_environment() {
        assert!(localhost_only_from(Some("LOCALHOST"), None));
        assert!(localhost_only_from(Some("localhost"), Some("0")));
        assert!(localhost_only_from(None, Some("1")));
        assert!(!localhost_only_from(Some("SUBNET"), None));
        assert!(!localhost_only_from(None, Some("0")));
        assert!(!localhost_only_from(None, None));
    }
}
