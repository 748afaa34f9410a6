//! Service servers: ros2-client's, typed by the crate's [`RosService`] mirrors.
//!
//! A ROS 2 service is two DDS topics, `rq/<name>Request` and `rr/<name>Reply`, typed
//! `<pkg>::srv::dds_::<Srv>_Request_` / `_Response_`. How a reply is matched to its request
//! depends on the middleware ([`ServiceMapping`]): rmw_cyclonedds puts a 16-byte header (the
//! client's id, 8 bytes, and a sequence number, 8 bytes) before the request's CDR payload and
//! expects it back verbatim before the reply's; rmw_fastrtps carries the request's identity in
//! the samples' inline QoS ("enhanced" DDS-RPC mapping). ros2-client implements both.

use super::qos::{to_ros2_qos, DEFAULT_WHEN_FULL};
use super::{DdsError, RosNode};
use crate::bag::QosProfile;
use crate::msg::RosService;
use ros2_client::{Name, RmwRequestId, ServiceMapping, ServiceTypeName};

impl ros2_client::Message for crate::msg::std_srvs::TriggerRequest {}
impl ros2_client::Message for crate::msg::std_srvs::TriggerResponse {}
impl ros2_client::Message for crate::msg::SetPoseRequest {}
impl ros2_client::Message for crate::msg::SetPoseResponse {}

/// The QoS rclcpp gives services (`rmw_qos_profile_services_default`): reliable, volatile,
/// keep last 10.
pub fn service_qos() -> QosProfile {
    QosProfile::reliable(10)
}

/// A typed service server. Dropping it withdraws it from the graph.
pub struct RosServer<S: RosService>
where
    S::Request: ros2_client::Message,
    S::Response: ros2_client::Message,
{
    inner: ros2_client::Server<S::Request, S::Response>,
    name: String,
}

impl<S: RosService> std::fmt::Debug for RosServer<S>
where
    S::Request: ros2_client::Message,
    S::Response: ros2_client::Message,
{
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RosServer")
            .field("name", &self.name)
            .field("type", &S::TYPE_NAME)
            .finish_non_exhaustive()
    }
}

impl RosNode {
    /// A server of `S` at `service` (a ROS name, absolute or relative to the node's
    /// namespace), mapped the way `mapping` says, requests and replies with `qos`.
    pub fn server<S: RosService>(
        &mut self,
        service: &str,
        mapping: ServiceMapping,
        qos: &QosProfile,
    ) -> Result<RosServer<S>, DdsError>
    where
        S::Request: ros2_client::Message + 'static,
        S::Response: ros2_client::Message + 'static,
    {
        let bad_name = |source| DdsError::TopicName {
            topic: service.to_string(),
            source,
        };
        if service.is_empty() {
            return Err(bad_name(ros2_client::names::NameError::Empty));
        }
        let name = Name::parse(service).map_err(bad_name)?;
        let (package, short) = S::package_and_name();
        let type_name = ServiceTypeName::new(package, short);
        let ros_qos = to_ros2_qos(qos, DEFAULT_WHEN_FULL);
        let inner = self
            .inner_mut()
            .create_server::<S::Request, S::Response>(
                mapping,
                &name,
                &type_name,
                ros_qos.clone(),
                ros_qos,
            )
            .map_err(|source| DdsError::Service {
                service: service.to_string(),
                type_name: S::TYPE_NAME,
                source,
            })?;
        tracing::debug!(
            service,
            type_name = S::TYPE_NAME,
            ?mapping,
            "service server"
        );
        Ok(RosServer {
            inner,
            name: service.to_string(),
        })
    }
}

impl<S: RosService> RosServer<S>
where
    S::Request: ros2_client::Message + 'static,
    S::Response: ros2_client::Message + 'static,
{
    /// The next request, with the id its reply must carry. A request that does not decode is
    /// an error (the caller logs it and goes on).
    pub async fn receive(&self) -> Result<(RmwRequestId, S::Request), ros2_client::ReadError> {
        self.inner.async_receive_request().await
    }

    /// Sends the reply to request `id`.
    pub async fn respond(&self, id: RmwRequestId, response: S::Response) -> Result<(), DdsError> {
        self.inner
            .async_send_response(id, response)
            .await
            .map_err(|e| DdsError::Respond {
                service: self.name.clone(),
                reason: e.to_string(),
            })
    }

    /// The service's ROS name as given.
    pub fn name(&self) -> &str {
        &self.name
    }
}
