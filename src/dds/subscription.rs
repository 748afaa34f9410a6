//! Typed subscriptions: ros2-client's, with decoding failures counted instead of surfacing.

use super::qos::{to_ros2_qos, DEFAULT_WHEN_FULL};
use super::{RosContext, RosNode};
use crate::msg::RosMessage;
use crate::qos::QosProfile;
use ros2_client::{MessageTypeName, Name, NodeName};
use std::marker::PhantomData;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// Why a subscription could not be created.
#[derive(Debug, thiserror::Error)]
pub enum SubscriptionError {
    /// The topic name breaks the ROS 2 naming rules.
    #[error("invalid topic name {topic:?}")]
    TopicName {
        /// The name given.
        topic: String,
        /// What is wrong with it.
        #[source]
        source: ros2_client::names::NameError,
    },
    /// ros2-client could not create the topic or the reader on it.
    #[error("creating a subscription to {type_name} on {topic}")]
    Create {
        /// The topic's ROS name.
        topic: String,
        /// The ROS 2 type name.
        type_name: &'static str,
        /// ros2-client's error.
        #[source]
        source: ros2_client::CreateError,
    },
}

/// One sample taken from a [`RosSubscription`].
#[derive(Debug, Clone, PartialEq)]
pub struct Received<T> {
    /// The decoded message.
    pub message: T,
    /// When this process took it: wall-clock nanoseconds since the Unix epoch.
    pub arrival_ns: i64,
    /// The writer's DDS source timestamp (ns since the Unix epoch), when it sent one.
    pub source_ns: Option<i64>,
}

/// A typed subscription. Samples that do not decode as `T` are counted
/// ([`RosSubscription::decode_errors`]) and skipped, never returned nor panicked on. Dropping
/// it withdraws the reader from the graph.
pub struct RosSubscription<T: RosMessage> {
    inner: ros2_client::Subscription<T>,
    topic: String,
    dds_topic: String,
    decode_errors: Arc<AtomicU64>,
    _type: PhantomData<fn() -> T>,
}

impl<T: RosMessage> std::fmt::Debug for RosSubscription<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RosSubscription")
            .field("topic", &self.topic)
            .field("dds_topic", &self.dds_topic)
            .field("type", &T::DEF.type_name)
            .field("decode_errors", &self.decode_errors.load(Ordering::Relaxed))
            .finish()
    }
}

fn wall_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

impl RosNode {
    /// A subscription to `T` on `topic` (absolute, or relative to the node's namespace) with
    /// `qos` (mapped field by field, as for publishers). A reliable reader does not match a
    /// best-effort writer: subscribe to sensor-data topics with best effort.
    pub fn subscription<T: RosMessage + 'static>(
        &mut self,
        topic: &str,
        qos: &QosProfile,
    ) -> Result<RosSubscription<T>, SubscriptionError> {
        let bad_name = |source| SubscriptionError::TopicName {
            topic: topic.to_string(),
            source,
        };
        if topic.is_empty() {
            return Err(bad_name(ros2_client::names::NameError::Empty));
        }
        let name = Name::parse(topic).map_err(bad_name)?;
        let fqn = self.name();
        let namespace = self.inner_mut().namespace().to_string();
        let base = fqn.rsplit('/').next().unwrap_or(&fqn).to_string();
        let node_name = NodeName::new(&namespace, &base).map_err(bad_name)?;
        let dds_topic = name.to_dds_name("rt", &node_name, "");
        let type_name = MessageTypeName::new(T::DEF.package(), T::DEF.short_name());
        let ros_qos = to_ros2_qos(qos, DEFAULT_WHEN_FULL);
        let creating = |source| SubscriptionError::Create {
            topic: topic.to_string(),
            type_name: T::DEF.type_name,
            source,
        };
        let node = self.inner_mut();
        let dds = node
            .create_topic(&name, type_name, &ros_qos)
            .map_err(creating)?;
        let inner = node
            .create_subscription::<T>(&dds, Some(ros_qos))
            .map_err(creating)?;
        super::node::log_endpoint::<T>("subscription", topic, &dds_topic, qos);
        Ok(RosSubscription {
            inner,
            topic: topic.to_string(),
            dds_topic,
            decode_errors: Arc::new(AtomicU64::new(0)),
            _type: PhantomData,
        })
    }
}

impl<T: RosMessage + 'static> RosSubscription<T> {
    fn received(&self, (message, info): (T, ros2_client::MessageInfo)) -> Received<T> {
        Received {
            message,
            arrival_ns: wall_ns(),
            source_ns: info.source_timestamp().map(|t| t.to_nanos()),
        }
    }

    fn count_error(&self, error: &ros2_client::ReadError) {
        let n = self.decode_errors.fetch_add(1, Ordering::Relaxed) + 1;
        // The first failure is a warning; later ones only at debug level (one bad writer
        // can send thousands).
        if n == 1 {
            tracing::warn!(topic = %self.topic, "sample skipped: {error} (further ones: RUST_LOG=debug)");
        } else {
            tracing::debug!(topic = %self.topic, "sample skipped: {error}");
        }
    }

    /// Waits for the next sample that decodes. Failures in between are counted and skipped.
    pub async fn take(&self) -> Received<T> {
        loop {
            match self.inner.async_take().await {
                Ok(sample) => return self.received(sample),
                Err(e) => {
                    self.count_error(&e);
                    if !matches!(e, ros2_client::ReadError::Deserialization { .. }) {
                        // Not the sample's fault (a stopped RustDDS thread): do not spin.
                        tokio::time::sleep(std::time::Duration::from_millis(10)).await;
                    }
                }
            }
        }
    }

    /// The next sample that decodes, if one is waiting; failures in between are counted.
    pub fn try_take(&self) -> Option<Received<T>> {
        loop {
            match self.inner.take() {
                Ok(Some(sample)) => return Some(self.received(sample)),
                Ok(None) => return None,
                Err(e) => {
                    self.count_error(&e);
                    if !matches!(e, ros2_client::ReadError::Deserialization { .. }) {
                        return None;
                    }
                }
            }
        }
    }

    /// Samples that could not be taken or decoded so far.
    pub fn decode_errors(&self) -> u64 {
        self.decode_errors.load(Ordering::Relaxed)
    }

    /// A shared handle on the decode-error counter, readable after the subscription moved into
    /// a task.
    pub fn decode_error_counter(&self) -> Arc<AtomicU64> {
        Arc::clone(&self.decode_errors)
    }

    /// The topic's ROS name as given.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// The DDS topic name on the wire (`rt/...`).
    pub fn dds_topic(&self) -> &str {
        &self.dds_topic
    }

    /// Writers on this DDS topic that discovery has announced (QoS compatibility not checked).
    pub fn publisher_count(&self, context: &RosContext) -> usize {
        context
            .inner()
            .domain_participant()
            .discovered_writers()
            .iter()
            .filter(|w| w.publication_topic_data.topic_name == self.dds_topic)
            .count()
    }
}
