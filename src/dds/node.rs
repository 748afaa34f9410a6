//! Context, node and typed publisher: ros2-client's, configured the way ROS 2 tools expect.

use super::qos::{to_ros2_qos, DEFAULT_WHEN_FULL};
use super::{localhost_only_from, parse_domain_id, DdsError, WhenFull};
use crate::msg::RosMessage;
use crate::qos::QosProfile;
use ros2_client::{MessageTypeName, Name, NodeName, NodeOptions};
use std::marker::PhantomData;
use std::net::Ipv4Addr;

/// Builds a [`RosContext`]: which DDS domain, and whether discovery stays on loopback.
#[derive(Debug, Clone, Default)]
pub struct RosContextBuilder {
    domain_id: Option<u16>,
    loopback_only: Option<bool>,
}

impl RosContextBuilder {
    /// Use this domain instead of `ROS_DOMAIN_ID`.
    pub fn domain_id(mut self, domain_id: u16) -> Self {
        self.domain_id = Some(domain_id);
        self
    }

    /// Multicast and advertised locators on 127.0.0.1 only (`true`), or on every interface
    /// (`false`), instead of what `ROS_AUTOMATIC_DISCOVERY_RANGE` / `ROS_LOCALHOST_ONLY` say.
    pub fn loopback_only(mut self, loopback_only: bool) -> Self {
        self.loopback_only = Some(loopback_only);
        self
    }

    /// Creates the DDS participant (its sockets and threads) and ros2-client's context on it.
    pub fn build(self) -> Result<RosContext, DdsError> {
        let env = |name: &str| std::env::var(name).ok();
        let domain_id = match self.domain_id {
            Some(id) if id <= super::MAX_DOMAIN_ID => id,
            Some(id) => {
                return Err(DdsError::BadDomainId {
                    value: id.to_string(),
                })
            }
            None => parse_domain_id(env("ROS_DOMAIN_ID").as_deref())?,
        };
        let loopback_only = self.loopback_only.unwrap_or_else(|| {
            localhost_only_from(
                env("ROS_AUTOMATIC_DISCOVERY_RANGE").as_deref(),
                env("ROS_LOCALHOST_ONLY").as_deref(),
            )
        });
        let mut builder = rustdds::DomainParticipantBuilder::new(domain_id);
        if loopback_only {
            builder = builder.with_only_networks([Ipv4Addr::LOCALHOST]);
        }
        let participant = builder
            .build()
            .map_err(|source| DdsError::Participant { domain_id, source })?;
        let context = ros2_client::Context::from_domain_participant(participant)
            .map_err(|source| DdsError::Context { domain_id, source })?;
        tracing::debug!(domain_id, loopback_only, "ROS 2 context up");
        Ok(RosContext {
            context,
            domain_id,
            loopback_only,
        })
    }
}

/// One DDS domain participant with ros2-client's bookkeeping (ROS graph, `ros_discovery_info`).
/// Cheap to clone (shared); the participant leaves the domain when the last clone and the last
/// node made from it are dropped.
#[derive(Clone)]
pub struct RosContext {
    context: ros2_client::Context,
    domain_id: u16,
    loopback_only: bool,
}

impl std::fmt::Debug for RosContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RosContext")
            .field("domain_id", &self.domain_id)
            .field("loopback_only", &self.loopback_only)
            .finish_non_exhaustive()
    }
}

impl RosContext {
    /// A builder; its defaults come from the ROS 2 environment variables.
    pub fn builder() -> RosContextBuilder {
        RosContextBuilder::default()
    }

    /// The DDS domain in use.
    pub fn domain_id(&self) -> u16 {
        self.domain_id
    }

    /// Whether discovery is restricted to loopback.
    pub fn loopback_only(&self) -> bool {
        self.loopback_only
    }

    /// Starts describing a node named `name` (namespace `/` unless set).
    pub fn node(&self, name: &str) -> RosNodeBuilder<'_> {
        RosNodeBuilder {
            context: self,
            name: name.to_string(),
            namespace: "/".to_string(),
            options: None,
        }
    }

    /// Escape hatch: ros2-client's context.
    pub fn inner(&self) -> &ros2_client::Context {
        &self.context
    }
}

/// Builds a [`RosNode`]: name, namespace and ros2-client's node options.
pub struct RosNodeBuilder<'a> {
    context: &'a RosContext,
    name: String,
    namespace: String,
    options: Option<NodeOptions>,
}

impl RosNodeBuilder<'_> {
    /// The node's namespace: absolute (`/`, `/arm`), no trailing slash.
    pub fn namespace(mut self, namespace: &str) -> Self {
        self.namespace = namespace.to_string();
        self
    }

    /// ros2-client's options (rosout, parameter services, declared parameters). Default:
    /// ros2-client's (`/rosout` logging and the parameter services on).
    pub fn options(mut self, options: NodeOptions) -> Self {
        self.options = Some(options);
        self
    }

    /// A bare node: no `/rosout`, none of ros2-client's parameter services (for tools that only
    /// play or probe traffic: `denkf sim --publish`, `denkf replay --publish`, test clients; and
    /// for `denkf run`, which serves its parameters itself: [`crate::dds::parameters`]).
    pub fn bare(self) -> Self {
        self.options(
            NodeOptions::new()
                .enable_rosout(false)
                .start_parameter_services(false),
        )
    }

    /// Creates the node.
    pub fn build(self) -> Result<RosNode, DdsError> {
        let node_name =
            NodeName::new(&self.namespace, &self.name).map_err(|source| DdsError::NodeName {
                name: self.name.clone(),
                namespace: self.namespace.clone(),
                source,
            })?;
        let fully_qualified = node_name.fully_qualified_name();
        let node = self
            .context
            .context
            .new_node(node_name.clone(), self.options.unwrap_or_default())
            .map_err(|source| DdsError::Node {
                node: fully_qualified,
                source,
            })?;
        Ok(RosNode {
            node,
            name: node_name,
            context: self.context.clone(),
        })
    }
}

/// A ROS 2 node: it owns its publishers' registration in the ROS graph.
pub struct RosNode {
    node: ros2_client::Node,
    name: NodeName,
    context: RosContext,
}

impl std::fmt::Debug for RosNode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RosNode")
            .field("name", &self.name.fully_qualified_name())
            .field("context", &self.context)
            .finish_non_exhaustive()
    }
}

impl RosNode {
    /// The fully qualified name, e.g. `/sim_arm`.
    pub fn name(&self) -> String {
        self.name.fully_qualified_name()
    }

    /// ros2-client's name of the node (DDS topic names of its endpoints derive from it).
    pub(super) fn node_name(&self) -> &NodeName {
        &self.name
    }

    /// The context the node lives in.
    pub fn context(&self) -> &RosContext {
        &self.context
    }

    /// Spawns ros2-client's spinner on the current tokio runtime. It keeps the ROS graph
    /// (`ros_discovery_info`, parameter services) going and ends when the node is dropped.
    /// Fails outside a tokio runtime or when a spinner was already started.
    pub fn start_spinner(&mut self) -> Result<tokio::task::JoinHandle<()>, DdsError> {
        let node = self.name();
        let handle = tokio::runtime::Handle::try_current().map_err(|e| DdsError::Spinner {
            node: node.clone(),
            reason: format!("no tokio runtime: {e}"),
        })?;
        let spinner = self.node.spinner().map_err(|e| DdsError::Spinner {
            node: node.clone(),
            reason: e.to_string(),
        })?;
        Ok(handle.spawn(async move {
            if let Err(e) = spinner.spin().await {
                tracing::warn!(node, "ROS 2 spinner stopped: {e}");
            }
        }))
    }

    /// Waits up to 1 s for the spinner of [`Self::start_spinner`] to end, once the node is
    /// dropped (a debug line if it does not).
    pub async fn stop_spinner(spinner: tokio::task::JoinHandle<()>) {
        if tokio::time::timeout(std::time::Duration::from_secs(1), spinner)
            .await
            .is_err()
        {
            tracing::debug!("the spinner did not stop within 1 s");
        }
    }

    /// A publisher of `T` on `topic` (absolute, or relative to the node's namespace) with `qos`;
    /// reliable ones wait up to [`DEFAULT_WHEN_FULL`] for a full send window.
    pub fn publisher<T: RosMessage>(
        &mut self,
        topic: &str,
        qos: &QosProfile,
    ) -> Result<RosPublisher<T>, DdsError> {
        self.publisher_with(topic, qos, DEFAULT_WHEN_FULL)
    }

    /// Same, choosing what `publish` does when a reliable send window is full.
    pub fn publisher_with<T: RosMessage>(
        &mut self,
        topic: &str,
        qos: &QosProfile,
        when_full: WhenFull,
    ) -> Result<RosPublisher<T>, DdsError> {
        let name = parse_topic_name(topic)?;
        let dds_topic = name.to_dds_name("rt", &self.name, "");
        let type_name = MessageTypeName::new(T::DEF.package(), T::DEF.short_name());
        let ros_qos = to_ros2_qos(qos, when_full);
        let creating = |source| DdsError::Publisher {
            topic: topic.to_string(),
            type_name: T::DEF.type_name,
            source,
        };
        let dds = self
            .node
            .create_topic(&name, type_name, &ros_qos)
            .map_err(creating)?;
        let inner = self
            .node
            .create_publisher::<T>(&dds, Some(ros_qos))
            .map_err(creating)?;
        log_endpoint::<T>("publisher", topic, &dds_topic, qos);
        Ok(RosPublisher {
            inner,
            topic: topic.to_string(),
            dds_topic,
            _type: PhantomData,
        })
    }

    /// Escape hatch: ros2-client's node (subscriptions, services, parameters).
    pub fn inner_mut(&mut self) -> &mut ros2_client::Node {
        &mut self.node
    }
}

/// The debug line of a new publisher or subscription (`kind`).
pub(crate) fn log_endpoint<T: RosMessage>(
    kind: &'static str,
    topic: &str,
    dds_topic: &str,
    qos: &QosProfile,
) {
    tracing::debug!(
        topic,
        dds_topic,
        type_name = T::DEF.type_name,
        ?qos,
        kind,
        "endpoint"
    );
}

fn parse_topic_name(topic: &str) -> Result<Name, DdsError> {
    let error = |source| DdsError::TopicName {
        topic: topic.to_string(),
        source,
    };
    if topic.is_empty() {
        return Err(error(ros2_client::names::NameError::Empty));
    }
    Name::parse(topic).map_err(error)
}

/// A typed publisher. Dropping it withdraws it from the graph.
pub struct RosPublisher<T: RosMessage> {
    inner: ros2_client::Publisher<T>,
    topic: String,
    dds_topic: String,
    _type: PhantomData<fn(T)>,
}

impl<T: RosMessage> std::fmt::Debug for RosPublisher<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RosPublisher")
            .field("topic", &self.topic)
            .field("dds_topic", &self.dds_topic)
            .field("type", &T::DEF.type_name)
            .finish()
    }
}

impl<T: RosMessage> RosPublisher<T> {
    /// Publishes `message`, stamped with the current time as its DDS source timestamp. A
    /// reliable publisher may block for its [`WhenFull`] wait.
    pub fn publish(&self, message: T) -> Result<(), DdsError> {
        self.inner
            .publish(message)
            .map_err(|e| self.write_error(e.forget_data()))
    }

    /// Same, waiting asynchronously instead of blocking the thread when a reliable send window
    /// is full.
    pub async fn async_publish(&self, message: T) -> Result<(), DdsError> {
        self.inner
            .async_publish(message)
            .await
            .map_err(|e| self.write_error(e.forget_data()))
    }

    fn write_error(&self, error: ros2_client::WriteError<()>) -> DdsError {
        match error {
            ros2_client::WriteError::WouldBlock { .. } => DdsError::WouldBlock {
                topic: self.topic.clone(),
            },
            source => DdsError::Publish {
                topic: self.topic.clone(),
                source,
            },
        }
    }

    /// The topic's ROS name as given.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// The DDS topic name on the wire (`rt/...`).
    pub fn dds_topic(&self) -> &str {
        &self.dds_topic
    }

    /// Readers on this DDS topic that discovery has announced, from any participant (QoS
    /// compatibility not checked). No spinner needed.
    pub fn subscription_count(&self, context: &RosContext) -> usize {
        context
            .context
            .domain_participant()
            .discovered_readers()
            .iter()
            .filter(|r| r.subscription_topic_data.topic_name == self.dds_topic)
            .count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topic_names_mangle_as_ros2_does() {
        let node = NodeName::new("/arm", "estimator").unwrap();
        let dds = |topic: &str| {
            parse_topic_name(topic)
                .unwrap()
                .to_dds_name("rt", &node, "")
        };
        assert_eq!(dds("/arm/imu/mount_01"), "rt/arm/imu/mount_01");
        assert_eq!(dds("estimate"), "rt/arm/estimate");
        assert!(matches!(
            parse_topic_name(""),
            Err(DdsError::TopicName { .. })
        ));
        assert!(matches!(
            parse_topic_name("/bad name"),
            Err(DdsError::TopicName { .. })
        ));
    }
}
