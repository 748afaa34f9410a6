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

/// The estimator's parameters, one section per job (the params file's layout). The filter is
/// configured from `filter`, `virtual_force` and the rate only ([`DenkfParams::filter_config`]).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DenkfParams {
    /// The topics the node reads.
    pub inputs: InputParams,
    /// Synchronisation of the IMUs and the pressure command.
    #[serde(default)]
    pub sync: SyncParams,
    /// What makes the filter step, and when a missing input is a timeout.
    #[serde(default)]
    pub schedule: ScheduleParams,
    /// The input checks beyond the synchroniser's.
    #[serde(default)]
    pub checks: CheckParams,
    /// The estimator: models, ensemble, seed, tuning and its health bounds.
    #[serde(default)]
    pub filter: FilterParams,
    /// The virtual-force (contact) signal.
    #[serde(default)]
    pub virtual_force: VirtualForceParams,
    /// How the node appears on ROS 2: frames, `/tf`, the services' mapping.
    #[serde(default)]
    pub ros: RosParams,
    /// Per-topic QoS, at the top level as rclcpp names it:
    /// `qos_overrides.<topic>.<publisher|subscription>.<policy>` (see [`crate::qos_overrides`]).
    /// Default: none (IMUs sensor data, the rest reliable).
    #[serde(default)]
    pub qos_overrides: crate::qos::QosOverrides,
}

/// `inputs`: the topics the node reads.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputParams {
    /// The IMU topics (sensor_msgs/Imu), in the order of the observation vector.
    pub imu_topics: Vec<String>,
    /// The mount label (1..20) of each IMU topic, same order.
    pub imu_labels: Vec<u8>,
    /// The `header.frame_id` of each IMU topic, same order; empty: not checked.
    #[serde(default)]
    pub imu_frames: Vec<String>,
    /// The pressure command topic (tensegrity_denkf_msgs/PressureCommand).
    pub pressure_topic: String,
    /// Number of cylinder pressures expected in each command.
    #[serde(default = "default_cylinders")]
    pub pressure_count: usize,
    /// A MoCap pose topic (geometry_msgs/PoseStamped, base frame) for live error figures in
    /// `/diagnostics` and the end summary (`mocap.*`); empty (the default): none. It never
    /// feeds the filter.
    #[serde(default)]
    pub mocap_topic: String,
}

/// `schedule`: what makes the pipeline step (the tick rule in [`crate::pipeline`]).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScheduleParams {
    /// The rate the filter steps at, Hz (and tells the temporal embedding).
    pub rate_hz: f64,
    /// `timer` (default): step at `rate_hz`; `set`: step as soon as a synchronised set
    /// completes (the set's sensors should then come at `rate_hz`, the rate the models know).
    pub step_on: StepOn,
    /// Seconds (on the pipeline's clock) without a new synchronised set after which a
    /// predict-only tick is flagged as a sensor timeout. 0 (the default) means 2 / rate_hz.
    /// With `step_on: set`, also how long after a tick a predict-only tick comes.
    pub sensor_timeout: f64,
}

impl Default for ScheduleParams {
    fn default() -> Self {
        Self {
            rate_hz: 30.0,
            step_on: StepOn::Timer,
            sensor_timeout: 0.0,
        }
    }
}

impl ScheduleParams {
    /// The sensor timeout in seconds: `sensor_timeout`, or 2 / rate_hz when it is 0.
    pub fn sensor_timeout_s(&self) -> f64 {
        if self.sensor_timeout > 0.0 {
            self.sensor_timeout
        } else {
            2.0 / self.rate_hz
        }
    }
}

/// `checks`: what the input stage refuses besides the synchroniser's rules.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CheckParams {
    /// Seconds an input's header stamp may go back before it counts as a time jump (a looped
    /// bag, a restarted driver): the inputs and the filter restart instead of refusing every
    /// message until the stamps catch up. Smaller steps back are refused. 0: never.
    pub time_jump: f64,
    /// Seconds a header stamp may be ahead of the message's arrival on the node's clock (bag
    /// log time in replay); beyond, it is refused as a future stamp. 0: not checked.
    pub max_stamp_lead: f64,
}

impl Default for CheckParams {
    fn default() -> Self {
        Self {
            time_jump: 1.0,
            max_stamp_lead: 1.0,
        }
    }
}

/// `filter`: the estimator and its models. Defaults and ranges of the tuning values are the
/// filter's own ([`crate::filter::FilterConfig`]).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FilterParams {
    /// The model directory (manifest + the ONNX files), or a rate-band set (`bands.json`: a
    /// model directory per band of `schedule.rate_hz`, [`crate::onnx::rate_bands`]). A relative
    /// path is resolved by the caller (against the params file's directory's parent, then the
    /// cwd). The default is the shipped default.
    pub model_dir: String,
    /// The estimator: `denkf` (the filter), or a baseline for comparisons on the same modules:
    /// `dekf` (the extended Kalman filter, Jacobians by central differences; needs
    /// `ensemble_size` >= 2S + 1), `dpf` (the particle filter, `ensemble_size` particles),
    /// `sensor_only` (the sensor model alone) or `open_loop` (the transition model alone after
    /// the first set). Each takes the inflation its model calibrated for it (manifest `filter`).
    pub estimator: crate::filter::FilterMode,
    /// Ensemble size E (2..=1024).
    pub ensemble_size: usize,
    /// Seed of the filter's initial draw and of the models' mask stream.
    pub seed: u64,
    /// Multiplicative inflation of the predicted ensemble's anomalies before each update, per
    /// second (>= 1; the factor per step is `inflation^(1 / rate_hz)`). 0 (the default): the
    /// model's calibrated one (its manifest's `filter.inflation_per_s`), else none.
    pub inflation: f64,
    /// Factor on the noise module's R before every update (> 0). 0 (the default): 1, R as
    /// learned.
    pub noise_scale: f64,
    /// Smallest per-dimension ensemble standard deviation (model units: training-data std
    /// devs) after a step; below, the ensemble has collapsed: it is dropped and the next set
    /// re-initialises it.
    pub min_spread: f64,
    /// Largest one; above, the ensemble is diverging: dropped likewise.
    pub max_spread: f64,
    /// ONNX Runtime intra-op threads per session (1..=64).
    pub intra_op_threads: usize,
}

impl Default for FilterParams {
    fn default() -> Self {
        let filter = crate::filter::FilterConfig::default();
        Self {
            model_dir: "models/denkf-pe-te-bands".to_string(),
            estimator: filter.mode,
            ensemble_size: filter.ensemble_size,
            seed: filter.seed,
            inflation: 0.0,
            noise_scale: 0.0,
            min_spread: filter.min_spread,
            max_spread: filter.max_spread,
            intra_op_threads: 1,
        }
    }
}

/// `ros`: how the node appears on ROS 2.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RosParams {
    /// Frames of the published pose and transform.
    pub frames: FrameParams,
    /// Whether to publish the base -> tip transform on /tf.
    pub publish_tf: bool,
    /// How the services read requests: `auto` (per request), `cyclone` (rmw_cyclonedds) or
    /// `enhanced` (rmw_fastrtps).
    pub service_mapping: ServiceMappingName,
}

impl Default for RosParams {
    fn default() -> Self {
        Self {
            frames: FrameParams::default(),
            publish_tf: true,
            service_mapping: ServiceMappingName::Auto,
        }
    }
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
    /// Contact is flagged when the contact score exceeds this, at every rate; 0 (the default):
    /// the model's calibrated threshold (manifest `contact.threshold`, or the one its
    /// `contact.threshold_by_rate` gives at `schedule.rate_hz`).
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
        let filter = crate::filter::FilterConfig::default();
        Self {
            p: filter.virtual_force_p,
            position_scale: filter.position_scale,
            contact_threshold: 0.0,
            contact_window: 0.0,
            contact_reference: filter.contact_reference,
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

/// The params key of a [`crate::filter::FilterConfig`] field.
fn param_key(field: &'static str) -> &'static str {
    match field {
        "virtual_force_p" => "virtual_force.p",
        "position_scale" => "virtual_force.position_scale",
        "contact_threshold" => "virtual_force.contact_threshold",
        "contact_window_s" => "virtual_force.contact_window",
        "contact_reference" => "virtual_force.contact_reference",
        "inflation_per_s" => "filter.inflation",
        "noise_scale" => "filter.noise_scale",
        "min_spread/max_spread" => "filter.min_spread",
        "ensemble_size" => "filter.ensemble_size",
        "seed" => "filter.seed",
        "mode" => "filter.estimator",
        "rate_hz" => "schedule.rate_hz",
        other => other,
    }
}

/// Where each key of the flat layout (before the sections) went: a params file or `-p` of
/// that layout gets an error naming the new key.
const MOVED: &[(&str, &str)] = &[
    ("imu_topics", "inputs.imu_topics"),
    ("imu_labels", "inputs.imu_labels"),
    ("imu_frames", "inputs.imu_frames"),
    ("pressure_topic", "inputs.pressure_topic"),
    ("pressure_count", "inputs.pressure_count"),
    ("mocap_topic", "inputs.mocap_topic"),
    ("rate_hz", "schedule.rate_hz"),
    ("step_on", "schedule.step_on"),
    ("sensor_timeout", "schedule.sensor_timeout"),
    ("time_jump", "checks.time_jump"),
    ("max_stamp_lead", "checks.max_stamp_lead"),
    ("model_dir", "filter.model_dir"),
    ("estimator", "filter.estimator"),
    ("ensemble_size", "filter.ensemble_size"),
    ("seed", "filter.seed"),
    ("inflation", "filter.inflation"),
    ("noise_scale", "filter.noise_scale"),
    ("min_spread", "filter.min_spread"),
    ("max_spread", "filter.max_spread"),
    ("intra_op_threads", "filter.intra_op_threads"),
    ("frames", "ros.frames"),
    ("publish_tf", "ros.publish_tf"),
    ("service_mapping", "ros.service_mapping"),
];

fn default_cylinders() -> usize {
    crate::arm::N_CYLINDERS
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
        let moved: Vec<String> = section
            .parameters
            .as_mapping()
            .map(|m| {
                MOVED
                    .iter()
                    .filter(|(old, _)| m.contains_key(serde_yaml::Value::from(*old)))
                    .map(|(old, new)| format!("`{old}` is now `{new}`"))
                    .collect()
            })
            .unwrap_or_default();
        if !moved.is_empty() {
            return Err(ParamsError::Syntax(format!(
                "{key}.ros__parameters: {} (the parameters are grouped by section: see \
                 launch_configs/arm_default.yaml)",
                moved.join(", ")
            )));
        }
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

    /// Checks ranges and consistency; the filter's values by the filter's own rules.
    pub fn validate(&self) -> Result<(), ParamsError> {
        let bad = |key, reason: String| Err(ParamsError::OutOfRange { key, reason });
        self.inputs.validate()?;
        let inputs = self.inputs.imu_topics.len() + 1;
        let rate_hz = self.schedule.rate_hz;
        if !(rate_hz > 0.0 && rate_hz <= 1000.0) {
            return bad("schedule.rate_hz", format!("{rate_hz} is not in (0, 1000]"));
        }
        self.sync.validate(inputs)?;
        let timeout = self.schedule.sensor_timeout;
        if !(timeout >= 0.0 && timeout.is_finite()) {
            return bad(
                "schedule.sensor_timeout",
                format!("{timeout} is not a non-negative number of seconds (0: 2 / rate_hz)"),
            );
        }
        for (key, v) in [
            ("checks.time_jump", self.checks.time_jump),
            ("checks.max_stamp_lead", self.checks.max_stamp_lead),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return bad(key, format!("{v} is not a non-negative number of seconds"));
            }
        }
        let f = &self.filter;
        if f.model_dir.trim().is_empty() {
            return bad("filter.model_dir", "must not be empty".into());
        }
        if !(2..=1024).contains(&f.ensemble_size) {
            return bad(
                "filter.ensemble_size",
                format!("{} is not in 2..=1024", f.ensemble_size),
            );
        }
        if !(1..=64).contains(&f.intra_op_threads) {
            return bad(
                "filter.intra_op_threads",
                format!("{} is not in 1..=64", f.intra_op_threads),
            );
        }
        self.ros.frames.validate()?;
        // The filter's own values are checked by the filter's rules, the one place they are.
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

    /// `base` (the models' configuration) with the filter's sections of the params: `filter`,
    /// `virtual_force` and the rate; a contact threshold, contact window, inflation or noise
    /// scale of 0 keeps `base`'s (the model's calibration).
    pub fn filter_config(&self, base: crate::filter::FilterConfig) -> crate::filter::FilterConfig {
        let (f, vf) = (&self.filter, &self.virtual_force);
        let mut config = base
            .with_seed(f.seed)
            .with_mode(f.estimator)
            .with_rate_hz(self.schedule.rate_hz)
            .with_virtual_force_p(vf.p)
            .with_position_scale(vf.position_scale)
            .with_contact_reference(vf.contact_reference)
            .with_spread_bounds(f.min_spread, f.max_spread);
        if vf.contact_threshold != 0.0 {
            config = config.with_contact_threshold(vf.contact_threshold);
        }
        if vf.contact_window != 0.0 {
            config = config.with_contact_window(vf.contact_window);
        }
        if f.inflation != 0.0 {
            config = config.with_inflation(f.inflation);
        }
        if f.noise_scale != 0.0 {
            config = config.with_noise_scale(f.noise_scale);
        }
        config
    }

    /// The synchronised topics in input order: the IMUs, then the pressure command.
    pub fn sync_topics(&self) -> Vec<String> {
        let mut topics = self.inputs.imu_topics.clone();
        topics.push(self.inputs.pressure_topic.clone());
        topics
    }
}

impl InputParams {
    fn validate(&self) -> Result<(), ParamsError> {
        let bad = |key, reason: String| Err(ParamsError::OutOfRange { key, reason });
        let (topics, labels) = (&self.imu_topics, &self.imu_labels);
        if topics.len() != labels.len() {
            return bad(
                "inputs.imu_labels",
                format!("{} labels for {} imu_topics", labels.len(), topics.len()),
            );
        }
        if !(1..=8).contains(&topics.len()) {
            return bad(
                "inputs.imu_topics",
                format!(
                    "{} IMUs: the synchroniser takes 1 to 8 IMUs plus the pressure topic",
                    topics.len()
                ),
            );
        }
        for (i, l) in labels.iter().enumerate() {
            if !(1..=20).contains(l) {
                return bad(
                    "inputs.imu_labels",
                    format!("label {l} is not a mount 1..20"),
                );
            }
            if labels[..i].contains(l) {
                return bad("inputs.imu_labels", format!("label {l} appears twice"));
            }
        }
        if !self.imu_frames.is_empty() && self.imu_frames.len() != topics.len() {
            return bad(
                "inputs.imu_frames",
                format!(
                    "{} frames for {} imu_topics (or leave it empty)",
                    self.imu_frames.len(),
                    topics.len()
                ),
            );
        }
        if self.pressure_count == 0 {
            return bad("inputs.pressure_count", "must be at least 1".into());
        }
        Ok(())
    }
}

impl SyncParams {
    /// Checks the section for `inputs` synchronised inputs.
    fn validate(&self, inputs: usize) -> Result<(), ParamsError> {
        let bad = |key, reason: String| Err(ParamsError::OutOfRange { key, reason });
        if self.queue_size == 0 {
            return bad("sync.queue_size", "must be at least 1".into());
        }
        if !(self.max_interval > 0.0 && self.max_interval.is_finite()) {
            return bad(
                "sync.max_interval",
                format!("{} is not a positive number of seconds", self.max_interval),
            );
        }
        if !(self.age_penalty >= 0.0 && self.age_penalty.is_finite()) {
            return bad(
                "sync.age_penalty",
                format!("{} is negative or not finite", self.age_penalty),
            );
        }
        let bounds = &self.inter_message_lower_bound;
        if !bounds.is_empty() && bounds.len() != inputs {
            return bad(
                "sync.inter_message_lower_bound",
                format!("{} values for {inputs} inputs", bounds.len()),
            );
        }
        if bounds.iter().any(|b| !(*b >= 0.0 && b.is_finite())) {
            return bad(
                "sync.inter_message_lower_bound",
                "values must be non-negative seconds".into(),
            );
        }
        Ok(())
    }
}

impl FrameParams {
    fn validate(&self) -> Result<(), ParamsError> {
        let bad = |key, reason: String| Err(ParamsError::OutOfRange { key, reason });
        for (key, frame) in [
            ("ros.frames.base", &self.base),
            ("ros.frames.tip", &self.tip),
        ] {
            if frame.trim().is_empty() || frame.starts_with('/') {
                return bad(key, format!("{frame:?} is empty or starts with '/'"));
            }
        }
        if self.base == self.tip {
            return bad("ros.frames.tip", "must differ from ros.frames.base".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ARM: &str = include_str!("../launch_configs/arm_default.yaml");

    #[test]
    fn the_arm_default_parses() {
        let p = DenkfParams::from_params_file(ARM, "denkf").unwrap();
        assert_eq!(p.inputs.imu_labels, vec![1, 5, 9, 14, 18]);
        assert_eq!(p.sync_topics().len(), 6);
        assert_eq!(p.sync.policy, SyncPolicyName::Approximate);
        assert_eq!(p.filter.ensemble_size, 32);
        assert_eq!(p.virtual_force.p, 10.0);
        assert!((p.schedule.sensor_timeout_s() - 2.0 / 30.0).abs() < 1e-12);
        assert!(p.ros.publish_tf);
        assert_eq!(p.schedule.step_on, StepOn::Timer);
        assert_eq!(p.ros.service_mapping, ServiceMappingName::Auto);
    }

    #[test]
    fn the_arm_default_states_every_default() {
        // The documented file and the code's defaults are the same values: a file holding only
        // the required keys parses to what arm_default.yaml spells out.
        let minimal = "denkf:\n  ros__parameters:\n    inputs:\n      imu_topics: [/arm/imu/mount_01, \
                       /arm/imu/mount_05, /arm/imu/mount_09, /arm/imu/mount_14, /arm/imu/mount_18]\n      \
                       imu_labels: [1, 5, 9, 14, 18]\n      pressure_topic: /arm/pressure/command\n";
        assert_eq!(
            DenkfParams::from_params_file(minimal, "denkf").unwrap(),
            DenkfParams::from_params_file(ARM, "denkf").unwrap()
        );
    }

    #[test]
    fn every_shipped_params_file_parses() {
        for text in [
            include_str!("../launch_configs/denkf_fix.yaml"),
            include_str!("../launch_configs/denkf_pe.yaml"),
            include_str!("../launch_configs/denkf_pe_te.yaml"),
            include_str!("../launch_configs/dekf_pe_te.yaml"),
            include_str!("../launch_configs/dpf_pe_te.yaml"),
            include_str!("../launch_configs/replay_test_models.yaml"),
            include_str!("../launch_configs/sim_demo.yaml"),
        ] {
            DenkfParams::from_params_file(text, "denkf").unwrap();
        }
    }

    #[test]
    fn step_on_and_service_mapping() {
        let p = with("step_on: timer", "step_on: set").unwrap();
        assert_eq!(p.schedule.step_on, StepOn::Set);
        let e = with("step_on: timer", "step_on: sets")
            .unwrap_err()
            .to_string();
        assert!(e.contains("schedule.step_on"), "{e}");
        let p = with("service_mapping: auto", "service_mapping: enhanced").unwrap();
        assert_eq!(p.ros.service_mapping, ServiceMappingName::Enhanced);
        let e = with("service_mapping: auto", "service_mapping: basic")
            .unwrap_err()
            .to_string();
        assert!(e.contains("ros.service_mapping"), "{e}");
    }

    #[test]
    fn sections_default_when_absent() {
        let minimal = "denkf:\n  ros__parameters:\n    inputs:\n      imu_topics: [/a, /b]\n      imu_labels: [1, 2]\n      pressure_topic: /p\n";
        let p = DenkfParams::from_params_file(minimal, "denkf").unwrap();
        assert_eq!(p.filter.model_dir, "models/denkf-pe-te-bands");
        assert_eq!(p.filter, FilterParams::default());
        assert_eq!(
            (
                p.filter.ensemble_size,
                p.filter.seed,
                p.filter.intra_op_threads
            ),
            (32, 0, 1)
        );
        assert_eq!(p.virtual_force, VirtualForceParams::default());
        assert_eq!(p.ros, RosParams::default());
        assert_eq!(p.schedule, ScheduleParams::default());
        assert_eq!(p.checks, CheckParams::default());
        assert_eq!(p.inputs.pressure_count, crate::arm::N_CYLINDERS);
    }

    #[test]
    fn a_key_of_the_flat_layout_names_where_it_went() {
        for (old, new) in MOVED {
            let text = ARM.replace(
                "  ros__parameters:\n",
                &format!("  ros__parameters:\n    {old}: 1\n"),
            );
            let e = DenkfParams::from_params_file(&text, "denkf")
                .unwrap_err()
                .to_string();
            assert!(e.contains(&format!("`{old}` is now `{new}`")), "{old}: {e}");
            // And the new place exists: the moved key is a real one.
            let (section, key) = new.split_once('.').unwrap();
            assert!(ARM.contains(&format!("    {section}:\n")), "{new}");
            assert!(
                ARM.contains(&format!(" {}:", key.rsplit('.').next().unwrap())),
                "{new}"
            );
        }
    }

    #[test]
    fn a_file_of_the_flat_layout_is_told_every_key_that_moved() {
        let flat =
            "denkf:\n  ros__parameters:\n    imu_topics: [/a, /b]\n    imu_labels: [1, 2]\n    \
                    pressure_topic: /p\n    rate_hz: 10.0\n    ensemble_size: 16\n";
        let e = DenkfParams::from_params_file(flat, "denkf")
            .unwrap_err()
            .to_string();
        for (old, new) in [
            ("imu_topics", "inputs.imu_topics"),
            ("imu_labels", "inputs.imu_labels"),
            ("pressure_topic", "inputs.pressure_topic"),
            ("rate_hz", "schedule.rate_hz"),
            ("ensemble_size", "filter.ensemble_size"),
        ] {
            assert!(e.contains(&format!("`{old}` is now `{new}`")), "{old}: {e}");
        }
    }

    fn with(replace: &str, by: &str) -> Result<DenkfParams, ParamsError> {
        assert!(ARM.contains(replace), "{replace}");
        DenkfParams::from_params_file(&ARM.replacen(replace, by, 1), "denkf")
    }

    #[test]
    fn errors_name_the_key() {
        let e = with("rate_hz: 30.0", "rate_hz: 30.0\n      rate_hx: 3")
            .unwrap_err()
            .to_string();
        assert!(e.contains("schedule") && e.contains("rate_hx"), "{e}");
        let e = with("rate_hz: 30.0", "rate_hz: fast")
            .unwrap_err()
            .to_string();
        assert!(e.contains("schedule.rate_hz"), "{e}");
        let e = with("rate_hz: 30.0", "rate_hz: -1.0")
            .unwrap_err()
            .to_string();
        assert!(e.contains("schedule.rate_hz"), "{e}");
        let e = with("queue_size: 10", "queue_size: 0")
            .unwrap_err()
            .to_string();
        assert!(e.contains("sync.queue_size"), "{e}");
        let e = with(
            "imu_labels: [1, 5, 9, 14, 18]",
            "imu_labels: [1, 5, 9, 14, 21]",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("inputs.imu_labels"), "{e}");
        let e = with("ensemble_size: 32", "ensemble_size: 1")
            .unwrap_err()
            .to_string();
        assert!(e.contains("filter.ensemble_size"), "{e}");
        let e = with("p: 10.0", "p: 0.5").unwrap_err().to_string();
        assert!(e.contains("virtual_force.p"), "{e}");
        let e = with("p: 10.0", "q: 10.0").unwrap_err().to_string();
        assert!(e.contains("virtual_force") && e.contains('q'), "{e}");
        let e = with("contact_threshold: 0.0", "contact_threshold: -2.0")
            .unwrap_err()
            .to_string();
        assert!(e.contains("virtual_force.contact_threshold"), "{e}");
        let e = with("sensor_timeout: 0.0", "sensor_timeout: -1.0")
            .unwrap_err()
            .to_string();
        assert!(e.contains("schedule.sensor_timeout"), "{e}");
        let e = with("time_jump: 1.0", "time_jump: -1.0")
            .unwrap_err()
            .to_string();
        assert!(e.contains("checks.time_jump"), "{e}");
        let e = with("noise_scale: 0.0", "noise_scale: -1.0")
            .unwrap_err()
            .to_string();
        assert!(e.contains("filter.noise_scale"), "{e}");
        let e = with("tip: tip", "tip: base").unwrap_err().to_string();
        assert!(e.contains("ros.frames.tip"), "{e}");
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
        let e = with("min_spread: 1.0e-9", "min_spread: 500.0")
            .unwrap_err()
            .to_string();
        assert!(e.contains("filter.min_spread"), "{e}");
        let e = DenkfParams::from_params_file(ARM, "other_node")
            .unwrap_err()
            .to_string();
        assert!(e.contains("other_node"), "{e}");
    }
}
