//! What feeds the main loop: one task per subscription and service, each stamping what it
//! takes with its arrival on the node's clock and sending it down one channel (the MoCap down
//! its own: it is scored against, never an input of the pipeline).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use tokio::sync::{mpsc, oneshot};
use tokio::task::JoinHandle;

use crate::dds::parameters::ReadOnlyParameters;
use crate::dds::{service_qos, RosNode, RosServer, RosSubscription};
use crate::msg::geometry_msgs::{PoseStamped, PoseWithCovarianceStamped};
use crate::msg::sensor_msgs::Imu;
use crate::msg::std_srvs::{Trigger, TriggerResponse};
use crate::msg::{PressureCommand, RosMessage, SetPose, SetPoseResponse};
use crate::node::{NodeClock, NodeError, NodeSetup};
use crate::qos::QosProfile;
use crate::sync::Nanos;

/// A service's answer: `Ok(what was done)` or `Err(why not)`.
pub(super) type Reply = oneshot::Sender<Result<String, String>>;

/// An input for the main loop, with its arrival on the node's clock.
pub(super) enum Input {
    Imu(usize, Box<Imu>, Nanos),
    Pressure(PressureCommand, Nanos),
    /// A `~/reset` call.
    Reset(Nanos, Option<Reply>),
    /// A `~/set_pose` call (service, with a reply) or message (topic).
    SetPose(Box<PoseWithCovarianceStamped>, Nanos, Option<Reply>),
}

impl Input {
    pub(super) fn arrival_ns(&self) -> Nanos {
        match self {
            Input::Imu(_, _, t)
            | Input::Pressure(_, t)
            | Input::Reset(t, _)
            | Input::SetPose(_, t, _) => *t,
        }
    }

    pub(super) fn set_arrival_ns(&mut self, ns: Nanos) {
        match self {
            Input::Imu(_, _, t)
            | Input::Pressure(_, t)
            | Input::Reset(t, _)
            | Input::SetPose(_, t, _) => *t = ns,
        }
    }
}

/// Hands each request of `server` to the main loop and answers with what it replies.
fn serve<S, F>(
    server: RosServer<S>,
    tx: mpsc::Sender<Input>,
    clock: NodeClock,
    input: impl Fn(S::Request, Nanos, Reply) -> Input + Send + 'static,
    response: F,
) -> tokio::task::JoinHandle<()>
where
    S: crate::msg::RosService + Send + Sync + 'static,
    S::Request: serde::de::DeserializeOwned + Send + 'static,
    S::Response: serde::Serialize + Send + Sync + 'static,
    F: Fn(Result<String, String>) -> S::Response + Send + Sync + 'static,
{
    let response = Arc::new(response);
    tokio::spawn(async move {
        server
            .answer_each(move |request| {
                let (reply_tx, reply_rx) = oneshot::channel();
                let item = input(request, clock.now_ns(), reply_tx);
                let (tx, response) = (tx.clone(), Arc::clone(&response));
                async move {
                    // The main loop gone: the node is stopping.
                    tx.send(item).await.ok()?;
                    let answer = reply_rx
                        .await
                        .unwrap_or_else(|_| Err("the node is stopping".to_string()));
                    Some(response(answer))
                }
            })
            .await;
    })
}

/// The tasks feeding the main loop.
pub(super) struct Feeds {
    tasks: Vec<JoinHandle<()>>,
    /// Undecodable samples per input (IMUs, then the pressure command).
    decode_errors: Vec<Arc<AtomicU64>>,
}

impl Feeds {
    /// Subscribes to the inputs and serves `reset` and `set_pose`, each sending into `tx`, and
    /// the (read-only) parameters;
    /// with `mocap_topic`, the MoCap poses go into `mocap_tx` (else it is dropped).
    pub(super) fn start(
        node: &mut RosNode,
        setup: &NodeSetup,
        clock: NodeClock,
        tx: mpsc::Sender<Input>,
        mocap_tx: mpsc::Sender<(Box<PoseStamped>, Nanos)>,
    ) -> Result<Self, NodeError> {
        let mut feeds = Self {
            tasks: Vec::new(),
            decode_errors: Vec::new(),
        };
        for (i, topic) in setup.imu_topics.iter().enumerate() {
            let sub: RosSubscription<Imu> = node.subscription(topic, &setup.imu_qos[i])?;
            feeds.decode_errors.push(sub.decode_error_counter());
            feeds.forward(sub, clock, tx.clone(), move |m, t| {
                Input::Imu(i, Box::new(m), t)
            });
        }
        let sub: RosSubscription<PressureCommand> =
            node.subscription(&setup.pressure_topic, &setup.pressure_qos)?;
        feeds.decode_errors.push(sub.decode_error_counter());
        feeds.forward(sub, clock, tx.clone(), Input::Pressure);
        let sub: RosSubscription<PoseWithCovarianceStamped> =
            node.subscription(&setup.set_pose_topic, &QosProfile::reliable(10))?;
        feeds.forward(sub, clock, tx.clone(), |m, t| {
            Input::SetPose(Box::new(m), t, None)
        });
        if let Some(topic) = &setup.mocap_topic {
            let sub: RosSubscription<PoseStamped> = node.subscription(topic, &setup.mocap_qos)?;
            feeds.forward(sub, clock, mocap_tx, |m, t| (Box::new(m), t));
        }
        let reset: RosServer<Trigger> =
            node.server(&setup.reset_service, setup.service_mapping, &service_qos())?;
        feeds.tasks.push(serve(
            reset,
            tx.clone(),
            clock,
            |_, t, reply| Input::Reset(t, Some(reply)),
            |answer| TriggerResponse {
                success: answer.is_ok(),
                message: answer.unwrap_or_else(|e| e),
            },
        ));
        let parameters = ReadOnlyParameters::new(setup.parameters.iter().cloned());
        let name = node.name();
        feeds.tasks.extend(crate::dds::parameters::serve(
            node,
            &name,
            parameters,
            setup.service_mapping,
        )?);
        let set_pose: RosServer<SetPose> = node.server(
            &setup.set_pose_service,
            setup.service_mapping,
            &service_qos(),
        )?;
        feeds.tasks.push(serve(
            set_pose,
            tx,
            clock,
            |request, t, reply| Input::SetPose(Box::new(request.pose), t, Some(reply)),
            |answer| SetPoseResponse {
                success: answer.is_ok(),
                message: answer.unwrap_or_else(|e| e),
            },
        ));
        Ok(feeds)
    }

    /// One task: each sample of `sub`, stamped with its arrival, made an item by `item` and
    /// sent into `tx`, until the channel closes.
    fn forward<T, I>(
        &mut self,
        sub: RosSubscription<T>,
        clock: NodeClock,
        tx: mpsc::Sender<I>,
        item: impl Fn(T, Nanos) -> I + Send + 'static,
    ) where
        T: RosMessage + Send + Sync + 'static,
        I: Send + 'static,
    {
        self.tasks.push(tokio::spawn(async move {
            loop {
                let r = sub.take().await;
                let arrival = clock.now_ns();
                if tx.send(item(r.message, arrival)).await.is_err() {
                    break;
                }
            }
        }));
    }

    /// Undecodable samples so far, per input.
    pub(super) fn decode_errors(&self) -> Vec<u64> {
        self.decode_errors
            .iter()
            .map(|c| c.load(Ordering::Relaxed))
            .collect()
    }

    /// Stops every task (the subscriptions and servers go with them).
    pub(super) async fn stop(self) {
        for t in &self.tasks {
            t.abort();
        }
        for t in self.tasks {
            let _ = t.await;
        }
    }
}
