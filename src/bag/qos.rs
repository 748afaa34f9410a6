//! QoS profiles as rosbag2 records them in `offered_qos_profiles`.

use crate::qos::{Durability, History, QosProfile, Reliability};

/// rosbag2's "infinite" duration, written as seconds and nanoseconds.
const INFINITE: (i64, u32) = (9_223_372_036, 854_775_807);

/// The YAML list of profiles rosbag2 (Jazzy, metadata version 9) writes, with enum names as words.
pub(crate) fn to_rosbag2_yaml(profiles: &[QosProfile]) -> String {
    let mut out = String::new();
    for q in profiles {
        out.push_str(&format!(
            "- history: {}\n  depth: {}\n  reliability: {}\n  durability: {}\n  deadline:\n    sec: {s}\n    nsec: {n}\n  lifespan:\n    sec: {s}\n    nsec: {n}\n  liveliness: automatic\n  liveliness_lease_duration:\n    sec: {s}\n    nsec: {n}\n  avoid_ros_namespace_conventions: false\n",
            q.history.as_str(),
            q.depth,
            q.reliability.as_str(),
            q.durability.as_str(),
            s = INFINITE.0,
            n = INFINITE.1,
        ));
    }
    out
}

/// Parses `offered_qos_profiles` in either form rosbag2 has used: enum words (Jazzy) or the
/// numeric DDS policy kinds (Humble and before). Unknown or missing fields fall back to defaults.
pub(crate) fn from_rosbag2_yaml(text: &str) -> Vec<QosProfile> {
    let Ok(serde_yaml::Value::Sequence(items)) = serde_yaml::from_str::<serde_yaml::Value>(text)
    else {
        return Vec::new();
    };
    items
        .iter()
        .map(|item| {
            let field = |name: &str| item.get(name);
            let mut q = QosProfile::default();
            if let Some(v) = field("depth").and_then(|v| v.as_u64()) {
                q.depth = v as u32;
            }
            q.reliability = match field("reliability") {
                Some(v) if v.as_str() == Some("best_effort") || v.as_u64() == Some(2) => {
                    Reliability::BestEffort
                }
                _ => Reliability::Reliable,
            };
            q.durability = match field("durability") {
                Some(v) if v.as_str() == Some("transient_local") || v.as_u64() == Some(1) => {
                    Durability::TransientLocal
                }
                _ => Durability::Volatile,
            };
            q.history = match field("history") {
                Some(v) if v.as_str() == Some("keep_all") || v.as_u64() == Some(2) => {
                    History::KeepAll
                }
                _ => History::KeepLast,
            };
            q
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaml_round_trip_and_humble_numbers() {
        let profiles = [QosProfile::sensor_data(5), QosProfile::transient_local(1)];
        assert_eq!(from_rosbag2_yaml(&to_rosbag2_yaml(&profiles)), profiles);
        let humble = "- history: 1\n  depth: 7\n  reliability: 2\n  durability: 1\n";
        let parsed = from_rosbag2_yaml(humble);
        assert_eq!(parsed.len(), 1);
        assert_eq!(parsed[0].reliability, Reliability::BestEffort);
        assert_eq!(parsed[0].durability, Durability::TransientLocal);
        assert_eq!(parsed[0].depth, 7);
        assert!(from_rosbag2_yaml("not: [a list").is_empty());
    }
}
