//! Per-topic QoS from the params file, the way ROS 2 spells it: the parameters
//! `qos_overrides.<topic>.<publisher|subscription>.<policy>` (rclcpp's QoS overrides), e.g.
//!
//! ```yaml
//! denkf:
//!   ros__parameters:
//!     qos_overrides:
//!       /arm/imu/mount_01:
//!         subscription: {reliability: reliable, depth: 20}
//!       /denkf/pose:
//!         publisher: {durability: transient_local, depth: 1}
//! ```
//!
//! or `--ros-args -p qos_overrides./arm/imu/mount_01.subscription.depth:=20`. Policies:
//! `reliability` (reliable, best_effort), `durability` (volatile, transient_local), `history`
//! (keep_last, keep_all), `depth`. A topic is the fully qualified name after remapping (or the
//! name in the params file); what is not overridden keeps the node's default for that topic.

use std::collections::BTreeMap;

use serde::Deserialize;

use crate::qos::{Durability, History, QosProfile, Reliability};

/// The policies one endpoint overrides; absent ones keep the default.
#[derive(Debug, Clone, Default, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QosOverride {
    /// `reliable` or `best_effort`.
    pub reliability: Option<Reliability>,
    /// `volatile` or `transient_local`.
    pub durability: Option<Durability>,
    /// `keep_last` or `keep_all`.
    pub history: Option<History>,
    /// History depth (keep_last), at least 1.
    pub depth: Option<u32>,
}

impl QosOverride {
    /// `default` with these policies applied.
    pub fn apply(&self, default: QosProfile) -> QosProfile {
        QosProfile {
            reliability: self.reliability.unwrap_or(default.reliability),
            durability: self.durability.unwrap_or(default.durability),
            history: self.history.unwrap_or(default.history),
            depth: self.depth.unwrap_or(default.depth),
        }
    }
}

/// Overrides of one topic, per endpoint kind.
#[derive(Debug, Clone, Default, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TopicOverrides {
    /// For the node's publisher on the topic.
    pub publisher: Option<QosOverride>,
    /// For the node's subscription to the topic.
    pub subscription: Option<QosOverride>,
}

/// Which side of a topic an endpoint is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Endpoint {
    /// The node publishes.
    Publisher,
    /// The node subscribes.
    Subscription,
}

/// `qos_overrides`: topic -> overrides.
#[derive(Debug, Clone, Default, PartialEq, Eq, Deserialize)]
#[serde(transparent)]
pub struct QosOverrides(pub BTreeMap<String, TopicOverrides>);

impl QosOverrides {
    /// The profile of `endpoint` on `topic`: `default` with the overrides of the first of
    /// `names` (the resolved name, then the name as configured) that has any.
    pub fn profile(&self, names: &[&str], endpoint: Endpoint, default: QosProfile) -> QosProfile {
        names
            .iter()
            .filter_map(|n| self.0.get(*n))
            .find_map(|t| match endpoint {
                Endpoint::Publisher => t.publisher.as_ref(),
                Endpoint::Subscription => t.subscription.as_ref(),
            })
            .map_or(default, |o| o.apply(default))
    }

    /// Why the overrides cannot be used: a topic that is not absolute, a depth of 0.
    pub fn problem(&self) -> Option<String> {
        for (topic, t) in &self.0 {
            if !topic.starts_with('/') {
                return Some(format!(
                    "`{topic}`: give the fully qualified topic name (starting with '/')"
                ));
            }
            let sides = [
                ("publisher", &t.publisher),
                ("subscription", &t.subscription),
            ];
            for (side, o) in sides {
                if let Some(QosOverride { depth: Some(0), .. }) = o {
                    return Some(format!("`{topic}.{side}.depth`: must be at least 1"));
                }
            }
        }
        None
    }

    /// The topics overridden that are none of `known` (a typo, or another node's topic).
    pub fn unknown_topics<'a>(&'a self, known: &[&str]) -> Vec<&'a str> {
        self.0
            .keys()
            .map(String::as_str)
            .filter(|t| !known.contains(t))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(yaml: &str) -> QosOverrides {
        serde_yaml::from_str(yaml).unwrap()
    }

    #[test]
    fn overrides_apply_per_endpoint_and_keep_the_rest() {
        let o = parse(
            "/arm/imu/mount_01:\n  subscription: {reliability: reliable, depth: 20}\n\
             /denkf/pose:\n  publisher: {durability: transient_local, history: keep_all}\n",
        );
        let imu = o.profile(
            &["/arm/imu/mount_01"],
            Endpoint::Subscription,
            QosProfile::sensor_data(5),
        );
        assert_eq!(imu, QosProfile::reliable(20));
        // The publisher side of the IMU topic is not overridden.
        let other = o.profile(
            &["/arm/imu/mount_01"],
            Endpoint::Publisher,
            QosProfile::sensor_data(5),
        );
        assert_eq!(other, QosProfile::sensor_data(5));
        let pose = o.profile(
            &["/ns/pose", "/denkf/pose"],
            Endpoint::Publisher,
            QosProfile::reliable(10),
        );
        assert_eq!(pose.durability, Durability::TransientLocal);
        assert_eq!(pose.history, History::KeepAll);
        assert_eq!((pose.reliability, pose.depth), (Reliability::Reliable, 10));
        assert_eq!(
            o.unknown_topics(&["/denkf/pose"]),
            vec!["/arm/imu/mount_01"]
        );
        assert_eq!(o.problem(), None);
    }

    #[test]
    fn bad_overrides_are_refused_with_the_key() {
        let e = serde_yaml::from_str::<QosOverrides>("/a:\n  subscription: {reliability: sure}\n")
            .unwrap_err();
        assert!(e.to_string().contains("reliability"), "{e}");
        let e =
            serde_yaml::from_str::<QosOverrides>("/a:\n  subscriber: {depth: 1}\n").unwrap_err();
        assert!(e.to_string().contains("subscriber"), "{e}");
        let p = parse("/a:\n  subscription: {depth: 0}\n")
            .problem()
            .unwrap();
        assert!(p.contains("/a.subscription.depth"), "{p}");
        let p = parse("a/b:\n  publisher: {depth: 3}\n").problem().unwrap();
        assert!(p.contains("fully qualified"), "{p}");
    }
}
