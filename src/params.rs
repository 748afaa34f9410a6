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
    /// At a tick with no complete set: the IMU messages a set would have been made of by then
    /// are the observation, the others absent, when at least this many IMUs are among them
    /// (capped at the number of IMUs; a lossy link still feeds the filter; the rule is in
    /// [`crate::pipeline::InputStage`]); 0: complete sets only.
    pub partial_min_imus: usize,
}

impl Default for SyncParams {
    fn default() -> Self {
        Self {
            policy: SyncPolicyName::Approximate,
            queue_size: 10,
            max_interval: 0.01,
            age_penalty: crate::sync::DEFAULT_AGE_PENALTY,
            inter_message_lower_bound: Vec::new(),
            partial_min_imus: 3,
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

/// What makes the pipeline step (see the tick rule in [`crate::pipeline`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StepOn {
    /// A rate timer: a tick every 1 / rate_hz, using the newest set that arrived since the last.
    #[default]
    Timer,
    /// Each synchronised set, as soon as it completes (predict-only ticks only when no set
    /// arrives within `sensor_timeout`).
    Set,
}

impl StepOn {
    /// The params-file spelling.
    pub fn name(self) -> &'static str {
        match self {
            StepOn::Timer => "timer",
            StepOn::Set => "set",
        }
    }
}

/// How the node's services (`~/reset`, `~/set_pose`) read requests: the request-id mapping
/// differs between ROS 2 middlewares.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ServiceMappingName {
    /// Per request, from the request itself (answers rmw_fastrtps and rmw_cyclonedds clients).
    #[default]
    Auto,
    /// rmw_cyclonedds: a 16-byte request header (client id, sequence number) before the payload.
    Cyclone,
    /// rmw_fastrtps (DDS-RPC "enhanced"): no header, the request id in the sample's inline QoS.
    Enhanced,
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
    /// The model directory (manifest + the ONNX files). A relative path is resolved by the
    /// caller (`denkf replay`: against the params file's directory's parent, then the cwd).
    /// Default `models/denkf-pe-te`, the shipped model.
    #[serde(default = "default_model_dir")]
    pub model_dir: String,
    /// Ensemble size E (2..=1024).
    #[serde(default = "default_ensemble_size")]
    pub ensemble_size: usize,
    /// Seed of the filter's initial draw and of the models' mask stream.
    #[serde(default)]
    pub seed: u64,
    /// Seconds (on the pipeline's clock) without a new synchronised set after which a
    /// predict-only tick is flagged as a sensor timeout. 0 (the default) means 2 / rate_hz.
    /// With `step_on: set`, also how long after a tick a predict-only tick comes.
    #[serde(default)]
    pub sensor_timeout: f64,
    /// `timer` (default): step at `rate_hz`; `set`: step as soon as a synchronised set
    /// completes (the set's sensors should then come at `rate_hz`, the rate the models know).
    #[serde(default)]
    pub step_on: StepOn,
    /// The services' DDS mapping: `cyclone` (default, rmw_cyclonedds) or `enhanced`
    /// (rmw_fastrtps).
    #[serde(default)]
    pub service_mapping: ServiceMappingName,
    /// ONNX Runtime intra-op threads per session (1..=64).
    #[serde(default = "default_threads")]
    pub intra_op_threads: usize,
    /// The virtual-force (contact) signal.
    #[serde(default)]
    pub virtual_force: VirtualForceParams,
    /// Frames of the published pose and transform.
    #[serde(default)]
    pub frames: FrameParams,
    /// Whether to publish the base -> tip transform on /tf.
    #[serde(default = "default_true")]
    pub publish_tf: bool,
    /// Seconds an input's header stamp may go back before it counts as a time jump (a looped
    /// bag, a restarted driver): the inputs and the filter restart instead of refusing every
    /// message until the stamps catch up. Smaller steps back are refused. 0: never.
    #[serde(default = "default_time_jump")]
    pub time_jump: f64,
    /// Seconds a header stamp may be ahead of the message's arrival on the node's clock (bag
    /// log time in replay); beyond, it is refused as a future stamp. 0: not checked.
    #[serde(default = "default_max_stamp_lead")]
    pub max_stamp_lead: f64,
    /// The `header.frame_id` of each IMU topic, same order; empty: not checked.
    #[serde(default)]
    pub imu_frames: Vec<String>,
    /// The estimator: `denkf` (the filter), or a baseline for comparisons on the same modules:
    /// `dekf` (the extended Kalman filter, Jacobians by central differences; needs
    /// `ensemble_size` >= 2S + 1), `dpf` (the particle filter, `ensemble_size` particles),
    /// `sensor_only` (the sensor model alone) or `open_loop` (the transition model alone after
    /// the first set). Each takes the inflation its model calibrated for it (manifest `filter`).
    #[serde(default)]
    pub estimator: crate::filter::FilterMode,
    /// Per-topic QoS, as ROS 2's `qos_overrides.<topic>.<publisher|subscription>.<policy>`
    /// (see [`crate::qos_overrides`]). Default: none (IMUs sensor data, the rest reliable).
    #[serde(default)]
    pub qos_overrides: crate::qos::QosOverrides,
    /// A MoCap pose topic (geometry_msgs/PoseStamped, base frame) for live error figures in
    /// `/diagnostics` and the end summary (`mocap.*`); empty (the default): none. It never
    /// feeds the filter.
    #[serde(default)]
    pub mocap_topic: String,
    /// Smallest per-dimension ensemble standard deviation (model units: training-data std
    /// devs) after a step; below, the ensemble has collapsed: it is dropped and the next set
    /// re-initialises it. Default 1e-9.
    #[serde(default = "default_min_spread")]
    pub min_spread: f64,
    /// Largest one; above, the ensemble is diverging: dropped likewise. Default 100.
    #[serde(default = "default_max_spread")]
    pub max_spread: f64,
    /// Multiplicative inflation of the predicted ensemble's anomalies before each update, per
    /// second (>= 1; the factor per step is `inflation^(1 / rate_hz)`). 0 (the default): the model's calibrated
    /// one (its manifest's `filter.inflation_per_s`), else none.
    #[serde(default)]
    pub inflation: f64,
    /// Factor on the noise module's R before every update (> 0). 0 (the default): 1, R as
    /// learned.
    #[serde(default)]
    pub noise_scale: f64,
}

/// The virtual force delta = || corrected - predicted ||_p (paper: p = 10, mm), and the
/// contact flag from the contact score.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VirtualForceParams {
    /// Minkowski exponent p (>= 1; `.inf` for the max norm).
    pub p: f64,
    /// Factor on the position residual before the norm (1000: metres to mm).
    pub position_scale: f64,
    /// Contact is flagged when the contact score exceeds this; 0 (the default): the model's
    /// calibrated threshold (manifest `contact.threshold`).
    pub contact_threshold: f64,
    /// Time constant (s) of the contact score's window; 0 (the default): the model's
    /// (manifest `contact.window_s`).
    pub contact_window: f64,
    /// What the contact score measures the estimate against: `free_motion` (the default: the
    /// model's free-motion model when it has one, else the innovation) or `innovation`.
    pub contact_reference: crate::filter::ContactReference,
}

impl Default for VirtualForceParams {
    fn default() -> Self {
        Self {
            p: 10.0,
            position_scale: 1000.0,
            contact_threshold: 0.0,
            contact_window: 0.0,
            contact_reference: crate::filter::ContactReference::FreeMotion,
        }
    }
}

/// Frames of the outputs (REP 105 style names).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FrameParams {
    /// The frame the pose is expressed in (`header.frame_id`).
    pub base: String,
    /// The estimated end effector (`child_frame_id` of the transform).
    pub tip: String,
}

impl Default for FrameParams {
    fn default() -> Self {
        Self {
            base: crate::arm::BASE_FRAME.to_string(),
            tip: crate::arm::TIP_FRAME.to_string(),
        }
    }
}

fn default_min_spread() -> f64 {
    1e-9
}

fn default_max_spread() -> f64 {
    100.0
}

fn default_time_jump() -> f64 {
    1.0
}

fn default_max_stamp_lead() -> f64 {
    1.0
}

/// The params key of a [`crate::filter::FilterConfig`] field.
fn param_key(field: &'static str) -> &'static str {
    match field {
        "virtual_force_p" => "virtual_force.p",
        "position_scale" => "virtual_force.position_scale",
        "contact_threshold" => "virtual_force.contact_threshold",
        "contact_window_s" => "virtual_force.contact_window",
        "inflation_per_s" => "inflation",
        "min_spread/max_spread" => "min_spread",
        other => other,
    }
}

fn default_model_dir() -> String {
    "models/denkf-pe-te".to_string()
}

fn default_ensemble_size() -> usize {
    32
}

fn default_threads() -> usize {
    1
}

fn default_true() -> bool {
    true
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
        if self.model_dir.trim().is_empty() {
            return bad("model_dir", "must not be empty".into());
        }
        if !(2..=1024).contains(&self.ensemble_size) {
            return bad(
                "ensemble_size",
                format!("{} is not in 2..=1024", self.ensemble_size),
            );
        }
        if !(self.sensor_timeout >= 0.0 && self.sensor_timeout.is_finite()) {
            return bad(
                "sensor_timeout",
                format!(
                    "{} is not a non-negative number of seconds (0: 2 / rate_hz)",
                    self.sensor_timeout
                ),
            );
        }
        if !(1..=64).contains(&self.intra_op_threads) {
            return bad(
                "intra_op_threads",
                format!("{} is not in 1..=64", self.intra_op_threads),
            );
        }
        for (key, v) in [
            ("time_jump", self.time_jump),
            ("max_stamp_lead", self.max_stamp_lead),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return bad(key, format!("{v} is not a non-negative number of seconds"));
            }
        }
        if !self.imu_frames.is_empty() && self.imu_frames.len() != self.imu_topics.len() {
            return bad(
                "imu_frames",
                format!(
                    "{} frames for {} imu_topics (or leave it empty)",
                    self.imu_frames.len(),
                    self.imu_topics.len()
                ),
            );
        }
        for (key, frame) in [
            ("frames.base", &self.frames.base),
            ("frames.tip", &self.frames.tip),
        ] {
            if frame.trim().is_empty() || frame.starts_with('/') {
                return bad(key, format!("{frame:?} is empty or starts with '/'"));
            }
        }
        if self.frames.base == self.frames.tip {
            return bad("frames.tip", "must differ from frames.base".into());
        }
        // The filter's own section is checked by the filter's rules, the one place they are.
        if let Err(crate::filter::FilterError::InvalidConfig { field, reason }) = self
            .filter_config(crate::filter::FilterConfig::default())
            .validate()
        {
            return bad(param_key(field), reason);
        }
        if let Some(why) = self.qos_overrides.problem() {
            return bad("qos_overrides", why);
        }
        Ok(())
    }

    /// `base` (the models' configuration) with the filter's section of the params: the
    /// estimator, seed, rate, virtual force, spread bounds; a contact threshold, contact window
    /// or inflation of 0 keeps `base`'s (the model's calibration).
    pub fn filter_config(&self, base: crate::filter::FilterConfig) -> crate::filter::FilterConfig {
        let vf = &self.virtual_force;
        let mut config = base
            .with_seed(self.seed)
            .with_mode(self.estimator)
            .with_rate_hz(self.rate_hz)
            .with_virtual_force_p(vf.p)
            .with_position_scale(vf.position_scale)
            .with_contact_reference(vf.contact_reference)
            .with_spread_bounds(self.min_spread, self.max_spread);
        if vf.contact_threshold != 0.0 {
            config = config.with_contact_threshold(vf.contact_threshold);
        }
        if vf.contact_window != 0.0 {
            config = config.with_contact_window(vf.contact_window);
        }
        if self.inflation != 0.0 {
            config = config.with_inflation(self.inflation);
        }
        if self.noise_scale != 0.0 {
            config = config.with_noise_scale(self.noise_scale);
        }
        config
    }

    /// The sensor timeout in seconds: `sensor_timeout`, or 2 / rate_hz when it is 0.
    pub fn sensor_timeout_s(&self) -> f64 {
        if self.sensor_timeout > 0.0 {
            self.sensor_timeout
        } else {
            2.0 / self.rate_hz
        }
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
        assert_eq!(p.ensemble_size, 32);
        assert_eq!(p.virtual_force.p, 10.0);
        assert!((p.sensor_timeout_s() - 2.0 / 30.0).abs() < 1e-12);
        assert!(p.publish_tf);
        assert_eq!(p.step_on, StepOn::Timer);
        assert_eq!(p.service_mapping, ServiceMappingName::Auto);
    }

    #[test]
    fn step_on_and_service_mapping() {
        let p = with("step_on: timer", "step_on: set").unwrap();
        assert_eq!(p.step_on, StepOn::Set);
        let e = with("step_on: timer", "step_on: sets")
            .unwrap_err()
            .to_string();
        assert!(e.contains("step_on"), "{e}");
        let p = with("service_mapping: auto", "service_mapping: enhanced").unwrap();
        assert_eq!(p.service_mapping, ServiceMappingName::Enhanced);
        let e = with("service_mapping: auto", "service_mapping: basic")
            .unwrap_err()
            .to_string();
        assert!(e.contains("service_mapping"), "{e}");
    }

    #[test]
    fn new_keys_default_when_absent() {
        let minimal = "denkf:\n  ros__parameters:\n    imu_topics: [/a, /b]\n    imu_labels: [1, 2]\n    pressure_topic: /p\n";
        let p = DenkfParams::from_params_file(minimal, "denkf").unwrap();
        assert_eq!(p.model_dir, "models/denkf-pe-te");
        assert_eq!((p.ensemble_size, p.seed, p.intra_op_threads), (32, 0, 1));
        assert_eq!(p.virtual_force, VirtualForceParams::default());
        assert_eq!(p.frames, FrameParams::default());
        assert!(p.publish_tf);
        assert_eq!(p.step_on, StepOn::Timer);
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
        let e = with("ensemble_size: 32", "ensemble_size: 1")
            .unwrap_err()
            .to_string();
        assert!(e.contains("ensemble_size"), "{e}");
        let e = with("p: 10.0", "p: 0.5").unwrap_err().to_string();
        assert!(e.contains("virtual_force.p"), "{e}");
        let e = with("p: 10.0", "q: 10.0").unwrap_err().to_string();
        assert!(e.contains("virtual_force") && e.contains('q'), "{e}");
        let e = with("sensor_timeout: 0.0", "sensor_timeout: -1.0")
            .unwrap_err()
            .to_string();
        assert!(e.contains("sensor_timeout"), "{e}");
        let e = with("tip: tip", "tip: base").unwrap_err().to_string();
        assert!(e.contains("frames.tip"), "{e}");
        let qos = |o: &str| with("qos_overrides: {}", &format!("qos_overrides:\n{o}"));
        let e = qos("      /arm/imu/mount_01:\n        subscription: {depth: 0}")
            .unwrap_err()
            .to_string();
        assert!(e.contains("qos_overrides") && e.contains("depth"), "{e}");
        let e = qos("      /arm/imu/mount_01:\n        subscription: {reliability: maybe}")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("qos_overrides") && e.contains("reliability"),
            "{e}"
        );
        let p =
            qos("      /arm/imu/mount_01:\n        subscription: {reliability: reliable}").unwrap();
        assert_eq!(p.qos_overrides.0.len(), 1);
        let e = with(
            "rate_hz: 30.0",
            "rate_hz: 30.0\n    min_spread: 5.0\n    max_spread: 1.0",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("min_spread"), "{e}");
        let e = DenkfParams::from_params_file(ARM, "other_node")
            .unwrap_err()
            .to_string();
        assert!(e.contains("other_node"), "{e}");
    }
}
