//! The estimator's parameters, read from a ROS 2 params file (`NODE: ros__parameters: ...`).
//! Every key is named and typed; an unknown key, a wrong type or an out-of-range value is an
//! error that names the key. Sans-io: parses text, the caller reads the file.

use serde::Deserialize;

/// Why a params file was refused.
#[derive(Debug, thiserror::Error)]
pub enum ParamsError {
    /// Not YAML, or a key unknown / of the wrong type (serde's message names it).
    #[error("params file: {0}")]
    Syntax(String),
    /// The node's section is missing.
    #[error("params file has no `{node}: ros__parameters:` section (nor `/**:`)")]
    MissingNode { node: String },
    /// A value is out of its range.
    #[error("parameter `{key}`: {reason}")]
    OutOfRange { key: &'static str, reason: String },
}

/// Synchronisation of the inputs (message_filters ApproximateTime or ExactTime).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SyncParams {
    /// `approximate` or `exact`.
    pub policy: SyncPolicyName,
    /// Messages kept per input (message_filters' queue_size).
    pub queue_size: usize,
    /// Largest span of a set, seconds (ApproximateTime's max_interval_duration).
    pub max_interval: f64,
    /// ApproximateTime's age_penalty.
    pub age_penalty: f64,
    /// Inter-message lower bound per input (IMUs in order, then pressure), seconds; empty: none.
    pub inter_message_lower_bound: Vec<f64>,
}

impl Default for SyncParams {
    fn default() -> Self {
        Self {
            policy: SyncPolicyName::Approximate,
            queue_size: 10,
            max_interval: 0.01,
            age_penalty: crate::sync::DEFAULT_AGE_PENALTY,
            inter_message_lower_bound: Vec::new(),
        }
    }
}

/// The synchronisation policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SyncPolicyName {
    Approximate,
    Exact,
}

/// The estimator's parameters.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DenkfParams {
    /// The IMU topics (sensor_msgs/Imu), in the order of the observation vector.
    pub imu_topics: Vec<String>,
    /// The mount label (1..20) of each IMU topic, same order.
    pub imu_labels: Vec<u8>,
    /// The pressure command topic (tensegrity_denkf_msgs/PressureCommand).
    pub pressure_topic: String,
    /// Number of cylinder pressures expected in each command.
    #[serde(default = "default_cylinders")]
    pub pressure_count: usize,
    /// The rate the filter steps at, Hz (and tells the temporal embedding).
    #[serde(default = "default_rate")]
    pub rate_hz: f64,
    /// Synchronisation of the IMUs and the pressure command.
    #[serde(default)]
    pub sync: SyncParams,
}

fn default_cylinders() -> usize {
    crate::arm::N_CYLINDERS
}

fn default_rate() -> f64 {
    30.0
}

#[derive(Deserialize)]
struct NodeSection {
    #[serde(rename = "ros__parameters")]
    parameters: serde_yaml::Value,
}

impl DenkfParams {
    /// Parses the section of `node` (or the wildcard `/**`) of a ROS 2 params file.
    pub fn from_params_file(text: &str, node: &str) -> Result<Self, ParamsError> {
        let doc: serde_yaml::Mapping =
            serde_yaml::from_str(text).map_err(|e| ParamsError::Syntax(e.to_string()))?;
        let slashed = format!("/{node}");
        let key = [node, slashed.as_str(), "/**"]
            .into_iter()
            .find(|k| doc.contains_key(*k))
            .ok_or_else(|| ParamsError::MissingNode {
                node: node.to_string(),
            })?;
        let section: NodeSection = serde_yaml::from_value(doc[key].clone())
            .map_err(|e| ParamsError::Syntax(format!("{key}: {e}")))?;
        let params: DenkfParams =
            serde_path_to_error::deserialize(section.parameters).map_err(|e| {
                let path = e.path().to_string();
                ParamsError::Syntax(format!(
                    "{key}.ros__parameters: `{path}`: {}",
                    e.into_inner()
                ))
            })?;
        params.validate()?;
        Ok(params)
    }

    /// Checks ranges and consistency.
    pub fn validate(&self) -> Result<(), ParamsError> {
        let bad = |key, reason: String| Err(ParamsError::OutOfRange { key, reason });
        if self.imu_topics.len() != self.imu_labels.len() {
            return bad(
                "imu_labels",
                format!(
                    "{} labels for {} imu_topics",
                    self.imu_labels.len(),
                    self.imu_topics.len()
                ),
            );
        }
        let inputs = self.imu_topics.len() + 1;
        if !(2..=9).contains(&inputs) {
            return bad(
                "imu_topics",
                format!(
                    "{} IMUs: the synchroniser takes 1 to 8 IMUs plus the pressure topic",
                    self.imu_topics.len()
                ),
            );
        }
        for (i, l) in self.imu_labels.iter().enumerate() {
            if !(1..=20).contains(l) {
                return bad("imu_labels", format!("label {l} is not a mount 1..20"));
            }
            if self.imu_labels[..i].contains(l) {
                return bad("imu_labels", format!("label {l} appears twice"));
            }
        }
        if self.pressure_count == 0 {
            return bad("pressure_count", "must be at least 1".into());
        }
        if !(self.rate_hz > 0.0 && self.rate_hz <= 1000.0) {
            return bad("rate_hz", format!("{} is not in (0, 1000]", self.rate_hz));
        }
        let s = &self.sync;
        if s.queue_size == 0 {
            return bad("sync.queue_size", "must be at least 1".into());
        }
        if !(s.max_interval > 0.0 && s.max_interval.is_finite()) {
            return bad(
                "sync.max_interval",
                format!("{} is not a positive number of seconds", s.max_interval),
            );
        }
        if !(s.age_penalty >= 0.0 && s.age_penalty.is_finite()) {
            return bad(
                "sync.age_penalty",
                format!("{} is negative or not finite", s.age_penalty),
            );
        }
        if !s.inter_message_lower_bound.is_empty() && s.inter_message_lower_bound.len() != inputs {
            return bad(
                "sync.inter_message_lower_bound",
                format!(
                    "{} values for {inputs} inputs",
                    s.inter_message_lower_bound.len()
                ),
            );
        }
        if s.inter_message_lower_bound
            .iter()
            .any(|b| !(*b >= 0.0 && b.is_finite()))
        {
            return bad(
                "sync.inter_message_lower_bound",
                "values must be non-negative seconds".into(),
            );
        }
        Ok(())
    }

    /// The synchronised topics in input order: the IMUs, then the pressure command.
    pub fn sync_topics(&self) -> Vec<String> {
        let mut topics = self.imu_topics.clone();
        topics.push(self.pressure_topic.clone());
        topics
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ARM: &str = include_str!("../launch_configs/arm_default.yaml");

    #[test]
    fn the_arm_default_parses() {
        let p = DenkfParams::from_params_file(ARM, "denkf").unwrap();
        assert_eq!(p.imu_labels, vec![1, 5, 9, 14, 18]);
        assert_eq!(p.sync_topics().len(), 6);
        assert_eq!(p.sync.policy, SyncPolicyName::Approximate);
    }

    fn with(replace: &str, by: &str) -> Result<DenkfParams, ParamsError> {
        assert!(ARM.contains(replace), "{replace}");
        DenkfParams::from_params_file(&ARM.replace(replace, by), "denkf")
    }

    #[test]
    fn errors_name_the_key() {
        let e = with("rate_hz: 30.0", "rate_hz: 30.0\n    rate_hx: 3")
            .unwrap_err()
            .to_string();
        assert!(e.contains("rate_hx"), "{e}");
        let e = with("rate_hz: 30.0", "rate_hz: fast")
            .unwrap_err()
            .to_string();
        assert!(e.contains("rate_hz"), "{e}");
        let e = with("rate_hz: 30.0", "rate_hz: -1.0")
            .unwrap_err()
            .to_string();
        assert!(e.contains("rate_hz"), "{e}");
        let e = with("queue_size: 10", "queue_size: 0")
            .unwrap_err()
            .to_string();
        assert!(e.contains("sync.queue_size"), "{e}");
        let e = with("[1, 5, 9, 14, 18]", "[1, 5, 9, 14, 21]")
            .unwrap_err()
            .to_string();
        assert!(e.contains("imu_labels"), "{e}");
        let e = DenkfParams::from_params_file(ARM, "other_node")
            .unwrap_err()
            .to_string();
        assert!(e.contains("other_node"), "{e}");
    }
}
