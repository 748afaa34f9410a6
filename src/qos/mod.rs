//! ROS 2 QoS as the estimator speaks of it: the profile of an endpoint ([`QosProfile`]), the
//! policy words ROS 2 and rosbag2 use for it, and the per-topic overrides of the params file
//! ([`overrides`]). DDS ([`crate::dds`]) maps a profile onto its endpoints, a bag
//! ([`crate::bag`]) records the profiles a topic was offered with.

pub mod overrides;

pub use overrides::{Endpoint, QosOverrides};

use serde::{Deserialize, Serialize};

/// DDS reliability.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reliability {
    Reliable,
    BestEffort,
}

/// DDS durability.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Durability {
    Volatile,
    TransientLocal,
}

/// DDS history.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum History {
    KeepLast,
    KeepAll,
}

/// The parts of a ROS 2 QoS profile the estimator sets; the rest are ROS 2's defaults
/// (infinite deadline, lifespan and lease, automatic liveliness).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QosProfile {
    /// Reliable or best effort.
    pub reliability: Reliability,
    /// Volatile or transient local.
    pub durability: Durability,
    /// Keep last `depth`, or keep all.
    pub history: History,
    /// The history depth.
    pub depth: u32,
}

impl QosProfile {
    /// rclcpp's default: reliable, volatile, keep last `depth`.
    pub fn reliable(depth: u32) -> Self {
        Self {
            reliability: Reliability::Reliable,
            durability: Durability::Volatile,
            history: History::KeepLast,
            depth,
        }
    }

    /// rclcpp's sensor-data profile: best effort, volatile, keep last `depth` (5 in rclcpp).
    pub fn sensor_data(depth: u32) -> Self {
        Self {
            reliability: Reliability::BestEffort,
            ..Self::reliable(depth)
        }
    }

    /// Same, transient local (latched), as for static topics.
    pub fn transient_local(depth: u32) -> Self {
        Self {
            durability: Durability::TransientLocal,
            ..Self::reliable(depth)
        }
    }
}

impl Default for QosProfile {
    fn default() -> Self {
        Self::reliable(10)
    }
}

macro_rules! policy_words {
    ($ty:ident { $($variant:ident => $word:literal),* $(,)? }) => {
        impl $ty {
            /// The lower-case word ROS 2 (and rosbag2) uses for this value.
            pub fn as_str(&self) -> &'static str {
                match self {
                    $($ty::$variant => $word),*
                }
            }
        }
    };
}
policy_words!(Reliability { Reliable => "reliable", BestEffort => "best_effort" });
policy_words!(Durability { Volatile => "volatile", TransientLocal => "transient_local" });
policy_words!(History { KeepLast => "keep_last", KeepAll => "keep_all" });
