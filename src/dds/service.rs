//! Service servers that answer rmw_fastrtps and rmw_cyclonedds clients alike.
//!
//! A ROS 2 service is two DDS topics, `rq/<name>Request` and `rr/<name>Reply`, typed
//! `<pkg>::srv::dds_::<Srv>_Request_` / `_Response_`. How a reply is matched to its request
//! depends on the client's middleware:
//! - rmw_fastrtps (the ROS 2 default; the DDS-RPC "enhanced" mapping): the payload is the bare
//!   request; the request's identity travels in the sample's inline QoS (related sample
//!   identity), and the reply carries it back the same way;
//! - rmw_cyclonedds: a 16-byte header (the client's id, 8 bytes, and a sequence number, 8 bytes)
//!   before the request's CDR body, expected back verbatim before the reply's.
//!
//! ros2-client's `Server` speaks one of them, fixed at creation. This server reads each request
//! raw and picks the mapping per request ([`RequestMapping::PerRequest`]): a request with a
//! related sample identity is rmw_fastrtps', one without is rmw_cyclonedds' (unless it cannot
//! be: then ros2-client's, [`read_request`]). So one server
//! answers both kinds of client with no setting. Requests come through a subscription on the
//! request topic (it shows the inline QoS; it is the node's, so the graph lists the service
//! under the node); replies through a DDS writer on the reply topic that sets the related
//! sample identity on each reply (rmw_cyclonedds clients ignore it and match the header).
//! Exactly one reader and one writer: rmw_fastrtps clients see a server as available only when
//! the two topics have as many readers as writers. Bodies are little-endian CDR, as every ROS 2
//! platform writes them.

use super::qos::{to_ros2_qos, DEFAULT_WHEN_FULL};
use super::{DdsError, RosNode};
use crate::msg::cdr::{self, CdrError};
use crate::msg::RosService;
use crate::qos::QosProfile;
use ros2_client::{Name, RmwRequestId};
use serde::de::{DeserializeOwned, SeqAccess, Visitor};
use serde::ser::SerializeTuple;
use std::marker::PhantomData;

/// The length of rmw_cyclonedds' request/reply header: client id (8 bytes), sequence number (8).
pub const CYCLONE_HEADER_LEN: usize = 16;

/// The QoS rclcpp gives services (`rmw_qos_profile_services_default`): reliable, volatile,
/// keep last 10.
pub fn service_qos() -> QosProfile {
    QosProfile::reliable(10)
}

/// How a server reads its requests' identities (the params' `service_mapping`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RequestMapping {
    /// Per request: with a related sample identity in its inline QoS, rmw_fastrtps' enhanced
    /// mapping; without, rmw_cyclonedds' header. Answers both kinds of client.
    #[default]
    PerRequest,
    /// Every request as rmw_cyclonedds writes it (16-byte header before the body).
    Cyclone,
    /// Every request as rmw_fastrtps writes it (bare body; identity in the inline QoS, else the
    /// sample's own writer and sequence number).
    Enhanced,
}

impl std::fmt::Display for RequestMapping {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            RequestMapping::PerRequest => "per-request (rmw_fastrtps and rmw_cyclonedds)",
            RequestMapping::Cyclone => "rmw_cyclonedds",
            RequestMapping::Enhanced => "rmw_fastrtps enhanced",
        })
    }
}

/// Who a reply goes to, and in which mapping: from [`RosServer::receive`], for
/// [`RosServer::respond`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RequestId {
    /// The identity the reply's related sample identity names.
    identity: RmwRequestId,
    /// rmw_cyclonedds' header to put back before the reply's body; `None` for enhanced.
    cyclone_header: Option<[u8; CYCLONE_HEADER_LEN]>,
}

impl RequestId {
    /// The mapping the request came in (and its reply goes out) in.
    pub fn mapping(&self) -> RequestMapping {
        match self.cyclone_header {
            Some(_) => RequestMapping::Cyclone,
            None => RequestMapping::Enhanced,
        }
    }
}

/// Why a request could not be taken.
#[derive(Debug, thiserror::Error)]
pub enum RequestError {
    /// The request reader is gone (the node is stopping).
    #[error("the request reader is closed")]
    Closed,
    /// The DDS layer could not read a sample.
    #[error("reading a request: {0}")]
    Read(ros2_client::ReadError),
    /// A request without a related sample identity (so rmw_cyclonedds') shorter than its header.
    #[error(
        "a request of {len} bytes cannot carry rmw_cyclonedds' {CYCLONE_HEADER_LEN}-byte header"
    )]
    ShortCyclone {
        /// The payload's length after the encapsulation header.
        len: usize,
    },
    /// The request's body does not decode as the service's request type.
    #[error("{mapping:?} request of {len} bytes does not decode: {source}")]
    Decode {
        /// The mapping it was read in.
        mapping: RequestMapping,
        /// The payload's length after the encapsulation header.
        len: usize,
        /// The CDR decoder's error.
        #[source]
        source: CdrError,
    },
}

/// The bytes of a CDR payload after its encapsulation header, read and written as they are:
/// the request (and reply) type the DDS layer handles, so that the mapping is ours to pick.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RawPayload(pub Vec<u8>);

impl serde::Serialize for RawPayload {
    fn serialize<Ser: serde::Serializer>(&self, serializer: Ser) -> Result<Ser::Ok, Ser::Error> {
        // A tuple is written element by element without a length; bytes need no alignment.
        let mut tuple = serializer.serialize_tuple(self.0.len())?;
        for b in &self.0 {
            tuple.serialize_element(b)?;
        }
        tuple.end()
    }
}

impl<'de> serde::Deserialize<'de> for RawPayload {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct ToTheEnd;
        impl<'de> Visitor<'de> for ToTheEnd {
            type Value = RawPayload;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("the bytes of a CDR payload")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<RawPayload, A::Error> {
                let mut bytes = Vec::new();
                // The CDR decoder reports the end of its input as an error: that ends the bytes.
                while let Ok(Some(b)) = seq.next_element::<u8>() {
                    bytes.push(b);
                }
                Ok(RawPayload(bytes))
            }
        }
        deserializer.deserialize_tuple(usize::MAX, ToTheEnd)
    }
}

/// Splits a request payload (after the encapsulation header) into who to answer and its body.
/// `related`: the related sample identity of the sample's inline QoS, if any; `sample`: the
/// sample's own identity (its writer and sequence number).
pub fn split_request(
    payload: &[u8],
    related: Option<RmwRequestId>,
    sample: RmwRequestId,
    mapping: RequestMapping,
) -> Result<(RequestId, &[u8]), RequestError> {
    let cyclone = match mapping {
        RequestMapping::PerRequest => related.is_none(),
        RequestMapping::Cyclone => true,
        RequestMapping::Enhanced => false,
    };
    if cyclone {
        if payload.len() < CYCLONE_HEADER_LEN {
            return Err(RequestError::ShortCyclone { len: payload.len() });
        }
        let (header, body) = payload.split_at(CYCLONE_HEADER_LEN);
        let mut h = [0u8; CYCLONE_HEADER_LEN];
        h.copy_from_slice(header);
        let id = RequestId {
            identity: sample,
            cyclone_header: Some(h),
        };
        return Ok((id, body));
    }
    let mut identity = related.unwrap_or(sample);
    // rmw_fastrtps names its reply reader with an unknown sequence number: the request's own.
    if identity.sequence_number == i64::from(rustdds::SequenceNumber::UNKNOWN) {
        identity.sequence_number = sample.sequence_number;
    }
    let id = RequestId {
        identity,
        cyclone_header: None,
    };
    Ok((id, payload))
}

/// Reads a request payload (after the encapsulation header): who to answer and the request,
/// as [`split_request`] splits it. Per request, a payload without a related sample identity
/// that cannot be rmw_cyclonedds' (shorter than its header, or a body that does not decode) is
/// read whole, answered by its own sample identity: ros2-client's clients in their "enhanced"
/// mapping send no related sample identity.
pub fn read_request<T: DeserializeOwned>(
    payload: &[u8],
    related: Option<RmwRequestId>,
    sample: RmwRequestId,
    mapping: RequestMapping,
) -> Result<(RequestId, T), RequestError> {
    let decode = |(id, body): (RequestId, &[u8])| {
        cdr::decode_body(body)
            .map(|request| (id, request))
            .map_err(|source| RequestError::Decode {
                mapping: id.mapping(),
                len: payload.len(),
                source,
            })
    };
    let first = split_request(payload, related, sample, mapping).and_then(decode);
    match first {
        Err(e) if mapping == RequestMapping::PerRequest && related.is_none() => {
            split_request(payload, None, sample, RequestMapping::Enhanced)
                .and_then(decode)
                .map_err(|_| e)
        }
        other => other,
    }
}

/// The reply payload (after the encapsulation header) for request `id`: rmw_cyclonedds' header
/// back, then the body.
pub fn reply_payload(id: &RequestId, body: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(CYCLONE_HEADER_LEN + body.len());
    if let Some(h) = &id.cyclone_header {
        out.extend_from_slice(h);
    }
    out.extend_from_slice(body);
    out
}

/// A typed service server answering every client in its own mapping. Dropping it withdraws it
/// from the graph.
type ReplyWriter =
    rustdds::no_key::DataWriter<RawPayload, rustdds::CDRSerializerAdapter<RawPayload>>;

pub struct RosServer<S: RosService> {
    requests: ros2_client::Subscription<RawPayload>,
    replies: ReplyWriter,
    mapping: RequestMapping,
    name: String,
    _service: PhantomData<S>,
}

impl<S: RosService> std::fmt::Debug for RosServer<S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RosServer")
            .field("name", &self.name)
            .field("type", &S::TYPE_NAME)
            .field("mapping", &self.mapping)
            .finish_non_exhaustive()
    }
}

impl RosNode {
    /// A server of `S` at `service` (a ROS name, absolute or relative to the node's
    /// namespace), reading requests the way `mapping` says, requests and replies with `qos`.
    pub fn server<S: RosService>(
        &mut self,
        service: &str,
        mapping: RequestMapping,
        qos: &QosProfile,
    ) -> Result<RosServer<S>, DdsError> {
        let bad_name = |source| DdsError::TopicName {
            topic: service.to_string(),
            source,
        };
        if service.is_empty() {
            return Err(bad_name(ros2_client::names::NameError::Empty));
        }
        let name = Name::parse(service).map_err(bad_name)?;
        let (package, short) = S::package_and_name();
        let creating = |source| DdsError::Service {
            service: service.to_string(),
            type_name: S::TYPE_NAME,
            source,
        };
        let ros_qos = to_ros2_qos(qos, DEFAULT_WHEN_FULL);
        let dds_qos: rustdds::QosPolicies = (&ros_qos).into();
        let participant = self.context().inner().domain_participant();
        let topic = |kind: &str, suffix: &str, type_suffix: &str| {
            participant
                .create_topic(
                    name.to_dds_name(kind, self.node_name(), suffix),
                    format!("{package}::srv::dds_::{short}_{type_suffix}_"),
                    &dds_qos,
                    rustdds::TopicKind::NoKey,
                )
                .map_err(|e| creating(e.into()))
        };
        let request_topic = topic("rq", "Request", "Request")?;
        let reply_topic = topic("rr", "Reply", "Response")?;
        let replies = participant
            .create_publisher(&dds_qos)
            .and_then(|p| p.create_datawriter_no_key(&reply_topic, Some(dds_qos.clone())))
            .map_err(|e| creating(e.into()))?;
        let requests = self
            .inner_mut()
            .create_subscription::<RawPayload>(&request_topic, Some(ros_qos))
            .map_err(creating)?;
        tracing::debug!(
            service,
            type_name = S::TYPE_NAME,
            ?mapping,
            "service server"
        );
        Ok(RosServer {
            requests,
            replies,
            mapping,
            name: service.to_string(),
            _service: PhantomData,
        })
    }
}

impl<S: RosService> RosServer<S> {
    /// The next request, with who its reply goes to. A request that does not decode is an
    /// error (the caller logs it and goes on).
    pub async fn receive(&self) -> Result<(RequestId, S::Request), RequestError>
    where
        S::Request: DeserializeOwned,
    {
        let (raw, info) = self.requests.async_take().await.map_err(|e| match e {
            ros2_client::ReadError::Closed => RequestError::Closed,
            e => RequestError::Read(e),
        })?;
        let sample = RmwRequestId {
            writer_gid: info.publisher_gid(),
            sequence_number: info.sequence_number(),
        };
        read_request(&raw.0, info.related_request_id(), sample, self.mapping)
    }

    /// Sends the reply to request `id`, in the mapping it came in.
    pub async fn respond(&self, id: RequestId, response: S::Response) -> Result<(), DdsError>
    where
        S::Response: serde::Serialize,
    {
        let failed = |reason: String| DdsError::Respond {
            service: self.name.clone(),
            reason,
        };
        let body = cdr::encode_body(&response).map_err(|e| failed(e.to_string()))?;
        let options = rustdds::WriteOptionsBuilder::new()
            .source_timestamp(rustdds::Timestamp::now())
            .related_sample_identity(rustdds::SampleIdentity::from(id.identity))
            .build();
        self.replies
            .async_write_with_options(RawPayload(reply_payload(&id, &body)), options)
            .await
            .map(|_| ())
            .map_err(|e| failed(e.to_string()))
    }

    /// Answers each request with what `handle` makes of it, until the request reader closes or
    /// `handle` gives `None`. A request that cannot be read, or a reply that cannot be sent, is
    /// logged and the server goes on.
    pub async fn answer_each<F, Fut>(&self, mut handle: F)
    where
        S::Request: DeserializeOwned,
        S::Response: serde::Serialize,
        F: FnMut(S::Request) -> Fut,
        Fut: std::future::Future<Output = Option<S::Response>>,
    {
        loop {
            let (id, request) = match self.receive().await {
                Ok(r) => r,
                Err(RequestError::Closed) => break,
                Err(e) => {
                    tracing::warn!(service = self.name(), "request not readable: {e}");
                    tokio::time::sleep(std::time::Duration::from_millis(10)).await;
                    continue;
                }
            };
            let Some(response) = handle(request).await else {
                break;
            };
            if let Err(e) = self.respond(id, response).await {
                tracing::warn!(service = self.name(), "{e}");
            }
        }
    }

    /// The service's ROS name as given.
    pub fn name(&self) -> &str {
        &self.name
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::std_srvs::TriggerResponse;

    /// A sample identity: writer `gid` (16 bytes), sequence number `seq`.
    fn request_identity(gid: [u8; 16], seq: i64) -> RmwRequestId {
        RmwRequestId {
            writer_gid: ros2_client::Gid::from(rustdds::GUID::from_bytes(gid)),
            sequence_number: seq,
        }
    }

    fn sample() -> RmwRequestId {
        request_identity([1; 16], 5)
    }

    #[test]
    fn a_request_with_a_related_identity_is_enhanced_one_without_is_cyclone() {
        let fastrtps = request_identity([7; 16], i64::from(rustdds::SequenceNumber::UNKNOWN));
        let body = [1u8, 0, 0, 0];
        let (id, b) =
            split_request(&body, Some(fastrtps), sample(), RequestMapping::PerRequest).unwrap();
        assert_eq!(id.mapping(), RequestMapping::Enhanced);
        assert_eq!(b, &body);
        // The unknown sequence number becomes the request sample's own.
        assert_eq!(id.identity, request_identity([7; 16], 5));

        let mut cyclone = vec![9u8; CYCLONE_HEADER_LEN];
        cyclone.extend_from_slice(&body);
        let (id, b) = split_request(&cyclone, None, sample(), RequestMapping::PerRequest).unwrap();
        assert_eq!(id.mapping(), RequestMapping::Cyclone);
        assert_eq!(b, &body);
        assert_eq!(id.cyclone_header, Some([9u8; CYCLONE_HEADER_LEN]));
    }

    #[test]
    fn forced_mappings_override_what_the_sample_says() {
        let mut cyclone = vec![3u8; CYCLONE_HEADER_LEN];
        cyclone.push(0);
        let (id, b) =
            split_request(&cyclone, Some(sample()), sample(), RequestMapping::Cyclone).unwrap();
        assert_eq!((id.mapping(), b.len()), (RequestMapping::Cyclone, 1));
        let (id, b) = split_request(&cyclone, None, sample(), RequestMapping::Enhanced).unwrap();
        assert_eq!((id.mapping(), b.len()), (RequestMapping::Enhanced, 17));
        assert_eq!(id.identity, sample());
    }

    #[test]
    fn a_cyclone_request_shorter_than_its_header_is_refused() {
        let err = split_request(&[0; 5], None, sample(), RequestMapping::PerRequest).unwrap_err();
        assert!(
            matches!(err, RequestError::ShortCyclone { len: 5 }),
            "{err}"
        );
        assert!(err.to_string().contains("16-byte header"), "{err}");
    }

    #[test]
    fn a_request_that_cannot_be_cyclone_is_read_whole_as_ros2_clients_enhanced_clients_send_it() {
        use ros2_client::rcl_interfaces::ListParametersRequest;
        // ros2-client's enhanced client: the bare body, no related identity (16 bytes here).
        let bare = cdr::encode_body(&ListParametersRequest {
            prefixes: vec![],
            depth: 0,
        })
        .unwrap();
        let (id, r): (_, ListParametersRequest) =
            read_request(&bare, None, sample(), RequestMapping::PerRequest).unwrap();
        assert_eq!(id.mapping(), RequestMapping::Enhanced);
        assert_eq!(id.identity, sample());
        assert_eq!((r.prefixes.len(), r.depth), (0, 0));
        // Shorter than the header: the same.
        let (id, _): (_, crate::msg::std_srvs::TriggerRequest) =
            read_request(&[0], None, sample(), RequestMapping::PerRequest).unwrap();
        assert_eq!(id.mapping(), RequestMapping::Enhanced);
        // A real rmw_cyclonedds request still reads as one.
        let mut cyclone = vec![4u8; CYCLONE_HEADER_LEN];
        cyclone.extend_from_slice(&bare);
        let (id, r): (_, ListParametersRequest) =
            read_request(&cyclone, None, sample(), RequestMapping::PerRequest).unwrap();
        assert_eq!(id.mapping(), RequestMapping::Cyclone);
        assert_eq!(r.depth, 0);
        // Forced to rmw_cyclonedds' mapping: no second reading, the error stays.
        let err =
            read_request::<ListParametersRequest>(&[0; 5], None, sample(), RequestMapping::Cyclone)
                .unwrap_err();
        assert!(
            matches!(err, RequestError::ShortCyclone { len: 5 }),
            "{err}"
        );
        // Neither reading decodes: the first reading's error.
        let err = read_request::<ListParametersRequest>(
            &[0; 3],
            None,
            sample(),
            RequestMapping::PerRequest,
        )
        .unwrap_err();
        assert!(
            matches!(err, RequestError::ShortCyclone { len: 3 }),
            "{err}"
        );
    }

    #[test]
    fn replies_carry_the_cyclone_header_back_verbatim() {
        let mut payload: Vec<u8> = (0..CYCLONE_HEADER_LEN as u8).collect();
        payload.push(0);
        let (id, _) = split_request(&payload, None, sample(), RequestMapping::PerRequest).unwrap();
        let body = cdr::encode_body(&TriggerResponse {
            success: true,
            message: "ok".into(),
        })
        .unwrap();
        let reply = reply_payload(&id, &body);
        assert_eq!(&reply[..CYCLONE_HEADER_LEN], &payload[..CYCLONE_HEADER_LEN]);
        assert_eq!(&reply[CYCLONE_HEADER_LEN..], &body[..]);
        let enhanced = RequestId {
            identity: sample(),
            cyclone_header: None,
        };
        assert_eq!(reply_payload(&enhanced, &body), body);
    }

    #[test]
    fn raw_payloads_pass_through_cdr_unchanged() {
        let bytes = RawPayload(vec![0, 1, 2, 3, 250, 7, 8]);
        let encoded = cdr::encode_body(&bytes).unwrap();
        assert_eq!(encoded, bytes.0);
        assert_eq!(cdr::decode_body::<RawPayload>(&encoded).unwrap(), bytes);
        // It reads the whole body.
        let (_, used) =
            cdr_encoding::from_bytes::<RawPayload, byteorder::LittleEndian>(&encoded).unwrap();
        assert_eq!(used, encoded.len());
        assert_eq!(
            cdr::decode_body::<RawPayload>(&[]).unwrap(),
            RawPayload::default()
        );
    }
}
