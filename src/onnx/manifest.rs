//! The model manifest: `manifest.json` beside the four `.onnx` files of a model directory.
//!
//! It names the dimensions, every module's file and tensors (names and shapes, the batch axis
//! written `"E"`), the dropout masks (size and p), the normalisation statistics of state,
//! observation and action, units, the rates and IMU placements the model was trained for, and
//! where it came from. [`Manifest::load`] parses and checks it against itself and the ONNX
//! contract (see `models/README.md`); [`crate::onnx::OnnxModels`] then checks every ONNX file
//! against it. Every error names the manifest and the field.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::filter::{check_threshold_table, ModelStage, Normalisation};

/// The manifest's file name inside a model directory.
pub const MANIFEST_FILE: &str = "manifest.json";
/// The manifest format version this crate reads.
pub const FORMAT_VERSION: u32 = 1;
/// How the batch (ensemble) axis is written in tensor shapes.
pub const BATCH_SYMBOL: &str = "E";
/// Values per IMU in the raw observation: accel xyz, gyro xyz.
pub const VALUES_PER_IMU: usize = 6;

/// One axis of a tensor shape: the dynamic batch axis `"E"` or a fixed size.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "DimRepr", into = "DimRepr")]
pub enum Dim {
    /// The batch axis, E (the ensemble size), dynamic in the ONNX file.
    Batch,
    /// A fixed size.
    Fixed(usize),
}

#[derive(Serialize, Deserialize)]
#[serde(untagged)]
enum DimRepr {
    Fixed(usize),
    Symbol(String),
}

impl TryFrom<DimRepr> for Dim {
    type Error = String;
    fn try_from(r: DimRepr) -> Result<Self, String> {
        match r {
            DimRepr::Fixed(n) => Ok(Dim::Fixed(n)),
            DimRepr::Symbol(s) if s == BATCH_SYMBOL => Ok(Dim::Batch),
            DimRepr::Symbol(s) => Err(format!(
                "axis `{s}`: only \"{BATCH_SYMBOL}\" (the batch axis) or a size is allowed"
            )),
        }
    }
}

impl From<Dim> for DimRepr {
    fn from(d: Dim) -> Self {
        match d {
            Dim::Batch => DimRepr::Symbol(BATCH_SYMBOL.to_string()),
            Dim::Fixed(n) => DimRepr::Fixed(n),
        }
    }
}

impl fmt::Display for Dim {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Dim::Batch => f.write_str(BATCH_SYMBOL),
            Dim::Fixed(n) => write!(f, "{n}"),
        }
    }
}

/// A tensor shape as the manifest writes it, e.g. `["E", 7]`; displayed `[E, 7]`.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Shape(pub Vec<Dim>);

impl Shape {
    /// `[E, width]`: the only shape the contract uses.
    pub fn batch(width: usize) -> Self {
        Shape(vec![Dim::Batch, Dim::Fixed(width)])
    }

    /// The width of a `[E, width]` shape, `None` for any other shape.
    pub fn batch_width(&self) -> Option<usize> {
        match self.0.as_slice() {
            [Dim::Batch, Dim::Fixed(w)] => Some(*w),
            _ => None,
        }
    }
}

impl fmt::Display for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("[")?;
        for (i, d) in self.0.iter().enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            write!(f, "{d}")?;
        }
        f.write_str("]")
    }
}

/// The complete manifest of a model directory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Format version; this crate reads [`FORMAT_VERSION`].
    pub format_version: u32,
    /// Short model name, e.g. `"test-paper-sized"`.
    pub name: String,
    /// Free text: what the model is for.
    #[serde(default)]
    pub description: String,
    /// Dimensions shared by the modules.
    pub dims: Dims,
    /// The four modules' files and tensors.
    pub modules: Modules,
    /// Normalisation statistics (physical units): model = (physical - mean) / std.
    pub normalisation: NormalisationSet,
    /// Physical units per dimension (free text, e.g. `"m"`, `"kPa"`).
    pub units: Units,
    /// The embeddings computed inside the graphs (documentation and checks of the node's inputs).
    pub embeddings: Embeddings,
    /// What the model was trained for.
    pub trained: Trained,
    /// Where the weights came from.
    pub training: Training,
    /// The contact score's calibration for this model; absent: the filter's defaults.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub contact: Option<ContactCalibration>,
    /// The filter's calibration for this model; absent: the filter's defaults.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub filter: Option<FilterCalibration>,
    /// The free-motion model g_phi, the contact score's reference; absent: the score is the
    /// update's normalised innovation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub free_motion: Option<FreeMotionModule>,
    /// Reference values the node's computations are checked against (the tests read them).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checks: Option<Checks>,
}

/// The free-motion model g_phi: the tip position the recent pressure commands alone give
/// (input `commands [E, lags x A]`, physical commands normalised with `normalisation.action`
/// lag by lag; output `position [E, 3]`, model units of the state's position rows; optional
/// output `position_std [E, 3]`, its expected error std for these commands, which the contact
/// score then uses in place of `residual_std`). The node runs it once per step with E = 1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FreeMotionModule {
    /// Its ONNX file and tensors.
    pub module: ModuleSpec,
    /// Lags (s, ascending, 0..=MAX_FREE_MOTION_LAG_S) of the commands it reads, in input order:
    /// `commands = [a(t - lag_0), a(t - lag_1), ...]`.
    pub lags_s: Vec<f64>,
    /// Standard deviation of its position error in free motion, model units (x y z, > 0): the
    /// contact score's unit.
    pub residual_std: Vec<f64>,
    /// The data it was trained and measured on (free text).
    #[serde(default)]
    pub calibration: String,
}

/// The longest lag a free-motion model may read, s.
pub const MAX_FREE_MOTION_LAG_S: f64 = 30.0;

/// Reference values written at export.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Checks {
    /// The training framework's Jacobians of the deterministic modules at one point, for the
    /// dEKF's central differences.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub jacobians: Option<JacobianCheck>,
}

/// Autograd Jacobians of the transition (F = df/dx) and observation (H = dh/dx) modules.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JacobianCheck {
    /// The state (model units), length S.
    pub state: Vec<f64>,
    /// The action (physical units), length A.
    pub action: Vec<f64>,
    /// The rate given to the transition.
    pub rate_hz: f64,
    /// F, S rows of S.
    pub transition: Vec<Vec<f64>>,
    /// H, O rows of S.
    pub observation: Vec<Vec<f64>>,
    /// How they were computed (free text).
    #[serde(default)]
    pub note: String,
}

/// Filter settings set for this model on training-side data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FilterCalibration {
    /// Per-second multiplicative inflation of the predicted ensemble (>= 1): the DEnKF's.
    pub inflation_per_s: f64,
    /// The data it was set on (free text).
    #[serde(default)]
    pub calibration: String,
    /// The baselines' own calibration, by estimator name (`dekf`, `dpf`); a baseline without
    /// an entry runs without inflation.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub estimators: BTreeMap<String, EstimatorCalibration>,
}

/// A baseline estimator's filter settings, set as the DEnKF's are.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimatorCalibration {
    /// Per-second multiplicative inflation of its predicted ensemble or covariance (>= 1).
    pub inflation_per_s: f64,
    /// The data it was set on (free text).
    #[serde(default)]
    pub calibration: String,
}

impl FilterCalibration {
    /// The per-second inflation calibrated for `mode`: the DEnKF's, a baseline's own entry, or
    /// 1 (none) for a baseline without one.
    pub fn inflation_for(&self, mode: crate::filter::FilterMode) -> f64 {
        match mode {
            crate::filter::FilterMode::Denkf => self.inflation_per_s,
            other => self
                .estimators
                .get(other.name())
                .map_or(1.0, |c| c.inflation_per_s),
        }
    }
}

/// How the contact flag is decided for this model: a threshold on the contact score (see
/// `filter::ContactScore`) set on training data for a stated false-alarm rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContactCalibration {
    /// Threshold on the contact score (> 0).
    pub threshold: f64,
    /// Time constant (s) of the score's window (>= 0).
    pub window_s: f64,
    /// Share of free-motion steps above the threshold on the calibration data.
    pub false_alarm_rate: f64,
    /// Thresholds set per rate for the same false-alarm rate, by ascending rate (optional; the
    /// node interpolates them in ln(rate), see `FilterConfig::contact_threshold_at`);
    /// `threshold` is then the one over every rate pooled.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub threshold_by_rate: Vec<RateThreshold>,
    /// The data the threshold was set on (free text).
    #[serde(default)]
    pub calibration: String,
}

/// A contact threshold set on the calibration data at one rate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RateThreshold {
    /// The rate (Hz, > 0).
    pub rate_hz: f64,
    /// The threshold on the contact score at that rate (> 0).
    pub threshold: f64,
}

/// Dimensions of the state, observations, action and features.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Dims {
    /// State dimension S (7: position xyz, quaternion xyzw).
    pub state: usize,
    /// Raw observation values: 6 per IMU slot (30 for 5 IMUs).
    pub obs_raw: usize,
    /// IMU slots in the raw observation (5, one per layer).
    pub imu_slots: usize,
    /// Learned observation dimension O (sensor `obs_latent`, observation `obs_pred`, noise `r_diag`).
    pub obs_latent: usize,
    /// Action dimension A (40 pressures).
    pub action: usize,
    /// Sensor feature dimension F (the noise model's input).
    pub features: usize,
    /// Observation window W: the sensor sees the last W observations it was given (the newest
    /// last), `obs [E, W * obs_raw]` and `imu_present [E, W * imu_slots]`; entries before the
    /// first observation after a reset are absent (values 0, present 0). Default 1.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub obs_window: usize,
    /// A window fixed in time instead of the last W observations: entry j (newest last) is the
    /// observation interpolated at `t_n - (W - 1 - j) * spacing_s`, `t_n` the newest one's stamp
    /// (see `crate::onnx::window`). The same input at every rate. None: the last W observations.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obs_window_time: Option<WindowTime>,
}

/// The timing of a window fixed in time (`dims.obs_window_time`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WindowTime {
    /// Seconds between the window's entries (> 0).
    pub spacing_s: f64,
    /// An entry between two observations further apart than this (s) is absent.
    pub max_gap_s: f64,
}

/// The longest span a window fixed in time may cover, (W - 1) * spacing_s.
pub const MAX_WINDOW_SPAN_S: f64 = 10.0;

/// The largest observation window a manifest may ask for.
pub const MAX_OBS_WINDOW: usize = 256;

fn one() -> usize {
    1
}

fn is_one(v: &usize) -> bool {
    *v == 1
}

/// The four modules.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Modules {
    /// Transition model f_theta.
    pub transition: ModuleSpec,
    /// Sensor model s_xi.
    pub sensor: ModuleSpec,
    /// Observation model h_psi.
    pub observation: ModuleSpec,
    /// Noise model r_zeta.
    pub noise: ModuleSpec,
}

impl Modules {
    /// The spec of one of the four modules (`None` for the optional free-motion model, which
    /// lives in [`Manifest::free_motion`]).
    pub fn get(&self, stage: ModelStage) -> Option<&ModuleSpec> {
        match stage {
            ModelStage::Transition => Some(&self.transition),
            ModelStage::Sensor => Some(&self.sensor),
            ModelStage::Observation => Some(&self.observation),
            ModelStage::Noise => Some(&self.noise),
            ModelStage::FreeMotion => None,
        }
    }
}

/// All four stages in call order of a step.
pub const STAGES: [ModelStage; 4] = [
    ModelStage::Transition,
    ModelStage::Observation,
    ModelStage::Sensor,
    ModelStage::Noise,
];

/// One module: its ONNX file and its graph inputs and outputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModuleSpec {
    /// File name relative to the manifest's directory.
    pub file: String,
    /// Every graph input, masks included, with its shape.
    pub inputs: Vec<TensorSpec>,
    /// Every graph output with its shape.
    pub outputs: Vec<TensorSpec>,
    /// The mask inputs (a subset of `inputs`): size and dropout probability. Empty for a
    /// deterministic module.
    #[serde(default)]
    pub masks: Vec<MaskSpec>,
}

impl ModuleSpec {
    /// The input named `name`.
    pub fn input(&self, name: &str) -> Option<&TensorSpec> {
        self.inputs.iter().find(|t| t.name == name)
    }

    /// The output named `name`.
    pub fn output(&self, name: &str) -> Option<&TensorSpec> {
        self.outputs.iter().find(|t| t.name == name)
    }

    /// The mask named `name`.
    pub fn mask(&self, name: &str) -> Option<&MaskSpec> {
        self.masks.iter().find(|m| m.name == name)
    }
}

/// A named tensor and its shape.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TensorSpec {
    /// Graph input/output name.
    pub name: String,
    /// Shape, batch axis `"E"` first.
    pub shape: Shape,
}

/// A dropout-mask input `[E, size]`: every value is 0 (probability `p`) or `1 / (1 - p)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaskSpec {
    /// Graph input name.
    pub name: String,
    /// Mask width (the masked layer's width).
    pub size: usize,
    /// Dropout probability, in [0, 1).
    pub p: f64,
}

/// Per-dimension mean and standard deviation in physical units.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stats {
    /// Mean per dimension.
    pub mean: Vec<f64>,
    /// Standard deviation per dimension, finite and > 0.
    pub std: Vec<f64>,
}

impl Stats {
    /// Identity statistics (mean 0, std 1).
    pub fn identity(dim: usize) -> Self {
        Stats {
            mean: vec![0.0; dim],
            std: vec![1.0; dim],
        }
    }
}

/// Normalisation of the three physical signals.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NormalisationSet {
    /// State (S values): the filter maps members to physical units with it.
    pub state: Stats,
    /// Raw observation (`obs_raw` values): the node normalises before the sensor model.
    pub obs: Stats,
    /// Action (A values): the node normalises before the transition model.
    pub action: Stats,
}

/// Physical units per dimension.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Units {
    /// S units, e.g. `["m", "m", "m", "1", "1", "1", "1"]`.
    pub state: Vec<String>,
    /// `obs_raw` units, e.g. `"m/s^2"` and `"rad/s"`.
    pub obs: Vec<String>,
    /// A units, e.g. `"kPa"`.
    pub action: Vec<String>,
}

/// The embeddings inside the graphs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Embeddings {
    /// Sinusoidal positional embedding of the IMU labels (sensor model).
    pub positional: PositionalEmbedding,
    /// Sinusoidal temporal embedding of the rate (transition model).
    pub temporal: TemporalEmbedding,
}

/// The label's code: row `label - 1` of a `positions x d_model` table (the sinusoidal PE, or
/// the identity for one-hot labels), combined with each IMU's values inside the sensor graph.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PositionalEmbedding {
    /// Width of a row: the values per IMU (6) for the sinusoidal PE, `positions` one-hot.
    pub d_model: usize,
    /// The table: `"sinusoidal"` (the paper's PE, the default when absent) or `"one_hot"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub code: Option<String>,
    /// Number of mount labels (20): valid labels are `1..=positions`.
    pub positions: usize,
    /// How the row meets the IMU's values: `"add"` (the paper's, the default when absent) or
    /// `"concat"` (beside them, into an encoder shared by every IMU).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub combine: Option<String>,
}

/// TE: a row chosen by the rate is added to the merged state+action feature.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TemporalEmbedding {
    /// Width of a row (128).
    pub d_model: usize,
    /// `"nearest"`: the table's rates, row order (e.g. `[50, 30, 10, 5]`); `"continuous"`: the
    /// rates the embedding's scale spans (e.g. `[50, 5]`).
    pub rates_hz: Vec<f64>,
    /// How the rate becomes the embedding: `"nearest"`, the row of the nearest table rate (ties
    /// to the earlier row); `"continuous"`, a learned linear map of smooth functions of the
    /// log-rate (`u = ln(f / f_low) / ln(f_high / f_low)`, then `u, sin(k pi u), cos(k pi u)`
    /// for `k = 1..=harmonics`), so every rate has its own embedding.
    pub lookup: String,
    /// With `"continuous"`: the number of harmonics K.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub harmonics: Option<usize>,
}

/// What the weights were trained on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Trained {
    /// Sampling rates f_s seen in training (Hz).
    pub rates_hz: Vec<f64>,
    /// IMU placements seen in training, one label per slot.
    pub imu_labels: Vec<Vec<u8>>,
}

/// Provenance and results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Training {
    /// The training data (a description, a path, a hash...).
    pub data: String,
    /// Training seed.
    #[serde(default)]
    pub seed: Option<u64>,
    /// Epochs trained.
    #[serde(default)]
    pub epochs: Option<u64>,
    /// Free-form metrics (e.g. RMSE per placement).
    #[serde(default)]
    pub metrics: serde_json::Value,
    /// The filter the end-to-end stage trained the modules through (`denkf`, `dekf`, `dpf`);
    /// absent: no end-to-end stage, or the DEnKF's. Another estimator still runs them (the
    /// node says so at start-up).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trained_through: Option<crate::filter::FilterMode>,
}

/// Why a manifest was refused. Every variant names the manifest file.
#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    /// The file could not be read (missing, unreadable).
    #[error("cannot read model manifest {}: {source}", path.display())]
    Io {
        /// The manifest path.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The JSON is malformed or does not have the manifest's fields.
    #[error("model manifest {} is not valid: {source}", path.display())]
    Parse {
        /// The manifest path.
        path: PathBuf,
        /// serde_json's error (with line and column).
        #[source]
        source: serde_json::Error,
    },
    /// The format version is not the one this crate reads.
    #[error(
        "model manifest {} has format_version {found}; this build reads version {supported}",
        path.display()
    )]
    Version {
        /// The manifest path.
        path: PathBuf,
        /// The version in the file.
        found: u32,
        /// [`FORMAT_VERSION`].
        supported: u32,
    },
    /// A field disagrees with the contract or with another field.
    #[error("model manifest {}: `{field}` {reason}", path.display())]
    Invalid {
        /// The manifest path.
        path: PathBuf,
        /// The offending field, as a JSON path (e.g. `modules.transition.inputs.state`).
        field: String,
        /// What is wrong, with the expected value.
        reason: String,
    },
}

/// The inputs a module's graph may have besides its masks, and the outputs it must have.
struct Contract {
    /// (name, width) of the required inputs.
    required_inputs: Vec<(&'static str, usize)>,
    /// Alternative inputs of which exactly one must be present (the noise model's source).
    one_of_inputs: Vec<(&'static str, usize)>,
    /// (name, width) of inputs a graph may have or not (the sensor's `rate_hz`).
    optional_inputs: Vec<(&'static str, usize)>,
    /// (name, width) of the outputs, all required.
    outputs: Vec<(&'static str, usize)>,
    /// (name, width) of outputs a graph may have or not (the free-motion model's per-step std).
    optional_outputs: Vec<(&'static str, usize)>,
}

impl Dims {
    /// The contract of a module; `lags`: the free-motion model's lag count.
    fn contract(&self, stage: ModelStage, lags: usize) -> Contract {
        match stage {
            ModelStage::Transition => Contract {
                required_inputs: vec![
                    ("state", self.state),
                    ("action", self.action),
                    ("rate_hz", 1),
                ],
                one_of_inputs: vec![],
                optional_inputs: vec![],
                outputs: vec![("state_next", self.state)],
                optional_outputs: vec![],
            },
            ModelStage::Sensor => Contract {
                required_inputs: vec![
                    ("obs", self.obs_raw * self.obs_window),
                    ("imu_location", self.imu_slots),
                    ("imu_present", self.imu_slots * self.obs_window),
                ],
                one_of_inputs: vec![],
                // The rate the window's entries come at (a window of W entries spans W / f_s),
                // and the step's pressure command.
                optional_inputs: vec![("rate_hz", 1), ("action", self.action)],
                outputs: vec![("obs_latent", self.obs_latent), ("features", self.features)],
                optional_outputs: vec![],
            },
            ModelStage::Observation => Contract {
                required_inputs: vec![("state", self.state)],
                one_of_inputs: vec![],
                optional_inputs: vec![],
                outputs: vec![("obs_pred", self.obs_latent)],
                optional_outputs: vec![],
            },
            ModelStage::Noise => Contract {
                required_inputs: vec![],
                one_of_inputs: vec![("features", self.features), ("obs_latent", self.obs_latent)],
                optional_inputs: vec![],
                outputs: vec![("r_diag", self.obs_latent)],
                optional_outputs: vec![],
            },
            ModelStage::FreeMotion => Contract {
                required_inputs: vec![("commands", lags * self.action)],
                one_of_inputs: vec![],
                optional_inputs: vec![],
                outputs: vec![("position", 3)],
                // Its error std for these commands (model units), in place of `residual_std`.
                optional_outputs: vec![("position_std", 3)],
            },
        }
    }
}

/// The JSON name of a module.
pub fn stage_key(stage: ModelStage) -> &'static str {
    match stage {
        ModelStage::Transition => "transition",
        ModelStage::Sensor => "sensor",
        ModelStage::Observation => "observation",
        ModelStage::Noise => "noise",
        ModelStage::FreeMotion => "free_motion",
    }
}

impl Manifest {
    /// Read and check `dir/manifest.json`.
    pub fn load(dir: impl AsRef<Path>) -> Result<Self, ManifestError> {
        let path = dir.as_ref().join(MANIFEST_FILE);
        let text = std::fs::read_to_string(&path).map_err(|source| ManifestError::Io {
            path: path.clone(),
            source,
        })?;
        Self::from_json(&text, &path)
    }

    /// Parse and check a manifest's text; `path` is only used in error messages.
    pub fn from_json(text: &str, path: &Path) -> Result<Self, ManifestError> {
        // The version first, so that a newer format is reported as such and not as a parse error.
        #[derive(Deserialize)]
        struct Version {
            format_version: Option<u32>,
        }
        if let Ok(Version {
            format_version: Some(found),
        }) = serde_json::from_str::<Version>(text)
        {
            if found != FORMAT_VERSION {
                return Err(ManifestError::Version {
                    path: path.to_path_buf(),
                    found,
                    supported: FORMAT_VERSION,
                });
            }
        }
        let manifest: Manifest =
            serde_json::from_str(text).map_err(|source| ManifestError::Parse {
                path: path.to_path_buf(),
                source,
            })?;
        manifest.validate(path)?;
        Ok(manifest)
    }

    /// The manifest as pretty JSON.
    pub fn to_json(&self) -> String {
        // Serialising plain structs of strings and numbers cannot fail.
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// The filter's state normalisation (model units to physical units).
    pub fn state_normalisation(&self) -> Normalisation {
        Normalisation::new(
            self.normalisation.state.mean.clone(),
            self.normalisation.state.std.clone(),
        )
    }

    /// Check the manifest against the contract and itself; `path` names it in errors.
    pub fn validate(&self, path: &Path) -> Result<(), ManifestError> {
        let bad = |field: &str, reason: String| ManifestError::Invalid {
            path: path.to_path_buf(),
            field: field.to_string(),
            reason,
        };
        if self.format_version != FORMAT_VERSION {
            return Err(ManifestError::Version {
                path: path.to_path_buf(),
                found: self.format_version,
                supported: FORMAT_VERSION,
            });
        }
        let d = &self.dims;
        for (field, v) in [
            ("dims.state", d.state),
            ("dims.obs_raw", d.obs_raw),
            ("dims.imu_slots", d.imu_slots),
            ("dims.obs_latent", d.obs_latent),
            ("dims.action", d.action),
            ("dims.features", d.features),
            ("dims.obs_window", d.obs_window),
        ] {
            if v == 0 {
                return Err(bad(field, "is 0".into()));
            }
        }
        if d.state < crate::filter::POSE_DIM {
            return Err(bad(
                "dims.state",
                format!("is {}, the pose needs at least 7", d.state),
            ));
        }
        // Checked: a huge `imu_slots` must be refused, not overflow.
        let expected_obs_raw = VALUES_PER_IMU.checked_mul(d.imu_slots);
        if expected_obs_raw != Some(d.obs_raw) {
            let expected =
                expected_obs_raw.map_or("more than fits in usize".to_string(), |n| n.to_string());
            return Err(bad(
                "dims.obs_raw",
                format!(
                    "is {}, expected {VALUES_PER_IMU} values per IMU slot x {} slots = {expected}",
                    d.obs_raw, d.imu_slots,
                ),
            ));
        }
        // The window's widths must fit too (a huge window is refused, not overflowed).
        if d.obs_window > MAX_OBS_WINDOW {
            return Err(bad(
                "dims.obs_window",
                format!("is {}, expected 1..={MAX_OBS_WINDOW}", d.obs_window),
            ));
        }
        if let Some(t) = d.obs_window_time {
            let span = t.spacing_s * (d.obs_window - 1) as f64;
            if !(t.spacing_s > 0.0 && span <= MAX_WINDOW_SPAN_S) {
                return Err(bad(
                    "dims.obs_window_time.spacing_s",
                    format!(
                        "is {}, expected > 0 with a span (obs_window - 1) x spacing_s of at \
                         most {MAX_WINDOW_SPAN_S} s",
                        t.spacing_s
                    ),
                ));
            }
            if !(t.max_gap_s > 0.0 && t.max_gap_s.is_finite()) {
                return Err(bad(
                    "dims.obs_window_time.max_gap_s",
                    format!("is {}, expected a finite time > 0", t.max_gap_s),
                ));
            }
        }
        for stage in STAGES {
            if let Some(spec) = self.modules.get(stage) {
                self.validate_module(stage, spec, path)?;
            }
        }
        if let Some(f) = &self.free_motion {
            self.validate_free_motion(f, path)?;
        }
        for (name, stats, dim) in [
            ("state", &self.normalisation.state, d.state),
            ("obs", &self.normalisation.obs, d.obs_raw),
            ("action", &self.normalisation.action, d.action),
        ] {
            if stats.mean.len() != dim || stats.std.len() != dim {
                return Err(bad(
                    &format!("normalisation.{name}"),
                    format!(
                        "has mean/std lengths {}/{}, expected {dim}",
                        stats.mean.len(),
                        stats.std.len()
                    ),
                ));
            }
            if let Some(i) = stats.mean.iter().position(|v| !v.is_finite()) {
                return Err(bad(
                    &format!("normalisation.{name}.mean[{i}]"),
                    "is not finite".into(),
                ));
            }
            if let Some(i) = stats.std.iter().position(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(bad(
                    &format!("normalisation.{name}.std[{i}]"),
                    format!("is {}, expected finite and > 0", stats.std[i]),
                ));
            }
        }
        for (name, units, dim) in [
            ("state", &self.units.state, d.state),
            ("obs", &self.units.obs, d.obs_raw),
            ("action", &self.units.action, d.action),
        ] {
            if units.len() != dim {
                return Err(bad(
                    &format!("units.{name}"),
                    format!("has {} entries, expected {dim}", units.len()),
                ));
            }
        }
        let pe = &self.embeddings.positional;
        let width = match pe.code.as_deref() {
            None | Some("sinusoidal") => VALUES_PER_IMU,
            Some("one_hot") => pe.positions,
            Some(other) => {
                return Err(bad(
                    "embeddings.positional.code",
                    format!("is \"{other}\", expected \"sinusoidal\" or \"one_hot\""),
                ))
            }
        };
        if pe.d_model != width {
            return Err(bad(
                "embeddings.positional.d_model",
                format!("is {}, expected {width}", pe.d_model),
            ));
        }
        if pe.positions == 0 || pe.positions > u8::MAX as usize {
            return Err(bad(
                "embeddings.positional.positions",
                format!("is {}, expected 1..=255", pe.positions),
            ));
        }
        let te = &self.embeddings.temporal;
        if te.rates_hz.is_empty() || !te.rates_hz.iter().all(|r| r.is_finite() && *r > 0.0) {
            return Err(bad(
                "embeddings.temporal.rates_hz",
                "must be a non-empty list of rates > 0".into(),
            ));
        }
        if let Some(f) = &self.filter {
            if !(f.inflation_per_s.is_finite() && f.inflation_per_s >= 1.0) {
                return Err(bad(
                    "filter.inflation_per_s",
                    format!("is {}, expected a finite factor >= 1", f.inflation_per_s),
                ));
            }
            for (name, c) in &f.estimators {
                let baseline = crate::filter::FilterMode::from_name(name)
                    .is_some_and(|m| m.calibrates_own_inflation());
                if !baseline {
                    return Err(bad(
                        "filter.estimators",
                        format!("has \"{name}\", expected \"dekf\" or \"dpf\""),
                    ));
                }
                if !(c.inflation_per_s.is_finite() && c.inflation_per_s >= 1.0) {
                    return Err(bad(
                        "filter.estimators.inflation_per_s",
                        format!(
                            "is {} for {name}, expected a finite factor >= 1",
                            c.inflation_per_s
                        ),
                    ));
                }
            }
        }
        if let Some(c) = &self.contact {
            if !(c.threshold.is_finite() && c.threshold > 0.0) {
                return Err(bad(
                    "contact.threshold",
                    format!("is {}, expected > 0", c.threshold),
                ));
            }
            if !(c.window_s.is_finite() && c.window_s >= 0.0) {
                return Err(bad(
                    "contact.window_s",
                    format!("is {}, expected >= 0", c.window_s),
                ));
            }
            check_threshold_table(c.threshold_by_rate.iter().map(|r| (r.rate_hz, r.threshold)))
                .map_err(|fault| {
                    let (k, part) = (fault.index(), fault.part());
                    bad(
                        &format!("contact.threshold_by_rate[{k}].{part}"),
                        fault.to_string(),
                    )
                })?;
            if !(0.0..=1.0).contains(&c.false_alarm_rate) {
                return Err(bad(
                    "contact.false_alarm_rate",
                    format!("is {}, expected 0..=1", c.false_alarm_rate),
                ));
            }
        }
        match (te.lookup.as_str(), te.harmonics) {
            ("nearest", None) | ("continuous", Some(1..)) => {}
            ("nearest", Some(_)) => {
                return Err(bad(
                    "embeddings.temporal.harmonics",
                    "is only defined with lookup \"continuous\"".into(),
                ))
            }
            ("continuous", _) => {
                return Err(bad(
                    "embeddings.temporal.harmonics",
                    "must be >= 1 with lookup \"continuous\"".into(),
                ))
            }
            (other, _) => {
                return Err(bad(
                    "embeddings.temporal.lookup",
                    format!("is \"{other}\", expected \"nearest\" or \"continuous\""),
                ))
            }
        }
        if let Some(c) = pe
            .combine
            .as_deref()
            .filter(|c| !matches!(*c, "add" | "concat"))
        {
            return Err(bad(
                "embeddings.positional.combine",
                format!("is \"{c}\", expected \"add\" or \"concat\""),
            ));
        }
        if !self
            .trained
            .rates_hz
            .iter()
            .all(|r| r.is_finite() && *r > 0.0)
        {
            return Err(bad("trained.rates_hz", "must hold rates > 0".into()));
        }
        for (k, placement) in self.trained.imu_labels.iter().enumerate() {
            if placement.len() != d.imu_slots {
                return Err(bad(
                    &format!("trained.imu_labels[{k}]"),
                    format!(
                        "has {} labels, expected {} (one per IMU slot)",
                        placement.len(),
                        d.imu_slots
                    ),
                ));
            }
            if let Some(l) = placement
                .iter()
                .find(|l| **l == 0 || **l as usize > pe.positions)
            {
                return Err(bad(
                    &format!("trained.imu_labels[{k}]"),
                    format!("has label {l}, expected 1..={}", pe.positions),
                ));
            }
        }
        Ok(())
    }

    fn validate_free_motion(&self, f: &FreeMotionModule, path: &Path) -> Result<(), ManifestError> {
        let bad = |field: &str, reason: String| ManifestError::Invalid {
            path: path.to_path_buf(),
            field: format!("free_motion.{field}"),
            reason,
        };
        if f.lags_s.is_empty() || f.lags_s.len() > MAX_OBS_WINDOW {
            return Err(bad(
                "lags_s",
                format!("has {} lags, expected 1..={MAX_OBS_WINDOW}", f.lags_s.len()),
            ));
        }
        let in_range = |v: &f64| v.is_finite() && (0.0..=MAX_FREE_MOTION_LAG_S).contains(v);
        if !f.lags_s.iter().all(in_range) || f.lags_s.windows(2).any(|w| w[1] <= w[0]) {
            return Err(bad(
                "lags_s",
                format!("must ascend strictly within 0..={MAX_FREE_MOTION_LAG_S} s"),
            ));
        }
        if f.residual_std.len() != 3 || !f.residual_std.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err(bad(
                "residual_std",
                format!("is {:?}, expected 3 finite values > 0", f.residual_std),
            ));
        }
        self.validate_module(ModelStage::FreeMotion, &f.module, path)
    }

    fn validate_module(
        &self,
        stage: ModelStage,
        spec: &ModuleSpec,
        path: &Path,
    ) -> Result<(), ManifestError> {
        let key = stage_key(stage);
        // Where the spec sits in the JSON: `modules.<key>`, the free-motion model's
        // `free_motion.module`.
        let prefix = match stage {
            ModelStage::FreeMotion => "free_motion.module".to_string(),
            _ => format!("modules.{key}"),
        };
        let bad = |field: String, reason: String| ManifestError::Invalid {
            path: path.to_path_buf(),
            field,
            reason,
        };
        if spec.file.is_empty() {
            return Err(bad(format!("{prefix}.file"), "is empty".into()));
        }
        let lags = self.free_motion.as_ref().map_or(0, |f| f.lags_s.len());
        let contract = self.dims.contract(stage, lags);
        let mut seen = BTreeSet::new();
        for t in &spec.inputs {
            if !seen.insert(t.name.as_str()) {
                return Err(bad(
                    format!("{prefix}.inputs.{}", t.name),
                    "appears twice".into(),
                ));
            }
        }
        let mut mask_names = BTreeSet::new();
        for (k, m) in spec.masks.iter().enumerate() {
            let field = format!("{prefix}.masks[{k}]");
            if !mask_names.insert(m.name.as_str()) {
                return Err(bad(field, format!("`{}` appears twice", m.name)));
            }
            if m.size == 0 {
                return Err(bad(field, format!("`{}` has size 0", m.name)));
            }
            if !(m.p.is_finite() && (0.0..1.0).contains(&m.p)) {
                return Err(bad(
                    field,
                    format!("`{}` has p = {}, expected 0 <= p < 1", m.name, m.p),
                ));
            }
            let known = contract
                .required_inputs
                .iter()
                .chain(&contract.one_of_inputs)
                .chain(&contract.optional_inputs)
                .any(|(n, _)| *n == m.name);
            if known {
                return Err(bad(
                    field,
                    format!("`{}` is a data input of the contract, not a mask", m.name),
                ));
            }
            match spec.input(&m.name) {
                None => {
                    return Err(bad(
                        field,
                        format!("`{}` is not listed in {prefix}.inputs", m.name),
                    ))
                }
                Some(t) if t.shape != Shape::batch(m.size) => {
                    return Err(bad(
                        format!("{prefix}.inputs.{}", m.name),
                        format!(
                            "has shape {}, expected {} (the mask's size)",
                            t.shape,
                            Shape::batch(m.size)
                        ),
                    ))
                }
                Some(_) => {}
            }
        }
        for t in &spec.inputs {
            if mask_names.contains(t.name.as_str()) {
                continue;
            }
            let width = contract
                .required_inputs
                .iter()
                .chain(&contract.one_of_inputs)
                .chain(&contract.optional_inputs)
                .find(|(n, _)| *n == t.name)
                .map(|(_, w)| *w);
            let Some(width) = width else {
                let mut known: Vec<&str> = contract
                    .required_inputs
                    .iter()
                    .chain(&contract.one_of_inputs)
                    .chain(&contract.optional_inputs)
                    .map(|(n, _)| *n)
                    .collect();
                known.extend(mask_names.iter().copied());
                return Err(bad(
                    format!("{prefix}.inputs.{}", t.name),
                    format!(
                        "is not an input of the {key} contract nor a declared mask (known: {})",
                        known.join(", ")
                    ),
                ));
            };
            if t.shape != Shape::batch(width) {
                return Err(bad(
                    format!("{prefix}.inputs.{}", t.name),
                    format!("has shape {}, expected {}", t.shape, Shape::batch(width)),
                ));
            }
        }
        for (name, _) in &contract.required_inputs {
            if spec.input(name).is_none() {
                return Err(bad(
                    format!("{prefix}.inputs"),
                    format!("lacks the required input `{name}`"),
                ));
            }
        }
        if !contract.one_of_inputs.is_empty() {
            let present: Vec<&str> = contract
                .one_of_inputs
                .iter()
                .filter(|(n, _)| spec.input(n).is_some())
                .map(|(n, _)| *n)
                .collect();
            if present.len() != 1 {
                let names: Vec<&str> = contract.one_of_inputs.iter().map(|(n, _)| *n).collect();
                return Err(bad(
                    format!("{prefix}.inputs"),
                    format!(
                        "must have exactly one of {}, has {}",
                        names.join(", "),
                        if present.is_empty() {
                            "none".to_string()
                        } else {
                            present.join(", ")
                        }
                    ),
                ));
            }
        }
        let mut seen = BTreeSet::new();
        for t in &spec.outputs {
            if !seen.insert(t.name.as_str()) {
                return Err(bad(
                    format!("{prefix}.outputs.{}", t.name),
                    "appears twice".into(),
                ));
            }
            let declared = contract.outputs.iter().chain(&contract.optional_outputs);
            let Some((_, width)) = declared.clone().find(|(n, _)| *n == t.name) else {
                let known: Vec<&str> = declared.map(|(n, _)| *n).collect();
                return Err(bad(
                    format!("{prefix}.outputs.{}", t.name),
                    format!(
                        "is not an output of the {key} contract (known: {})",
                        known.join(", ")
                    ),
                ));
            };
            if t.shape != Shape::batch(*width) {
                return Err(bad(
                    format!("{prefix}.outputs.{}", t.name),
                    format!("has shape {}, expected {}", t.shape, Shape::batch(*width)),
                ));
            }
        }
        for (name, _) in &contract.outputs {
            if spec.output(name).is_none() {
                return Err(bad(
                    format!("{prefix}.outputs"),
                    format!("lacks the required output `{name}`"),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn test_manifest_text() -> String {
        std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("models/test-paper-sized/manifest.json"),
        )
        .unwrap()
    }

    fn edited(f: impl FnOnce(&mut serde_json::Value)) -> Result<Manifest, ManifestError> {
        let mut v: serde_json::Value = serde_json::from_str(&test_manifest_text()).unwrap();
        f(&mut v);
        Manifest::from_json(&v.to_string(), Path::new("m/manifest.json"))
    }

    fn invalid_field(r: Result<Manifest, ManifestError>) -> (String, String) {
        match r {
            Err(ManifestError::Invalid { field, reason, .. }) => (field, reason),
            other => panic!("expected Invalid, got {other:?}"),
        }
    }

    #[test]
    fn test_manifest_parses_and_round_trips() {
        let m = Manifest::from_json(&test_manifest_text(), Path::new("x")).unwrap();
        assert_eq!(m.dims.state, 7);
        assert_eq!(m.dims.obs_raw, 30);
        assert_eq!(m.modules.transition.masks.len(), 2);
        assert_eq!(
            m.modules.sensor.input("obs").unwrap().shape,
            Shape::batch(30)
        );
        assert_eq!(m.modules.noise.outputs[0].shape.to_string(), "[E, 7]");
        let back = Manifest::from_json(&m.to_json(), Path::new("x")).unwrap();
        assert_eq!(back, m);
        assert_eq!(m.state_normalisation().mean.len(), 7);
    }

    #[test]
    fn contact_thresholds_per_rate_are_optional_ascending_and_positive() {
        let contact = |by_rate: serde_json::Value| {
            edited(|v| {
                v["contact"] = serde_json::json!({"threshold": 2.5, "window_s": 0.1,
                                                  "false_alarm_rate": 0.01});
                if !by_rate.is_null() {
                    v["contact"]["threshold_by_rate"] = by_rate;
                }
            })
        };
        let older = contact(serde_json::Value::Null).unwrap();
        assert!(older.contact.unwrap().threshold_by_rate.is_empty());
        let m = contact(serde_json::json!([{"rate_hz": 5.0, "threshold": 4.0},
                                           {"rate_hz": 30.0, "threshold": 2.0}]))
        .unwrap();
        let c = m.contact.clone().unwrap();
        assert_eq!(
            c.threshold_by_rate[1],
            RateThreshold {
                rate_hz: 30.0,
                threshold: 2.0
            }
        );
        assert_eq!(
            Manifest::from_json(&m.to_json(), Path::new("x")).unwrap(),
            m
        );
        let (field, _) = invalid_field(contact(serde_json::json!([
            {"rate_hz": 30.0, "threshold": 2.0}, {"rate_hz": 5.0, "threshold": 4.0}])));
        assert_eq!(field, "contact.threshold_by_rate[1].rate_hz");
        let (field, _) = invalid_field(contact(serde_json::json!([
            {"rate_hz": 5.0, "threshold": 0.0}])));
        assert_eq!(field, "contact.threshold_by_rate[0].threshold");
    }

    #[test]
    fn version_is_reported_before_parse_errors() {
        let r = edited(|v| {
            v["format_version"] = 2.into();
            v["dims"] = serde_json::Value::Null;
        });
        assert!(matches!(
            r,
            Err(ManifestError::Version {
                found: 2,
                supported: 1,
                ..
            })
        ));
    }

    #[test]
    fn bad_batch_symbol_is_a_parse_error() {
        let r = edited(|v| v["modules"]["noise"]["outputs"][0]["shape"][0] = "B".into());
        let e = r.unwrap_err();
        assert!(matches!(e, ManifestError::Parse { .. }));
        assert!(e.to_string().contains("only \"E\""), "{e}");
    }

    #[test]
    fn a_window_fixed_in_time_round_trips_and_bad_timings_are_refused() {
        let timed = |spacing: f64, gap: f64| {
            edited(|v| {
                v["dims"]["obs_window_time"] =
                    serde_json::json!({"spacing_s": spacing, "max_gap_s": gap});
            })
        };
        let m = timed(0.05, 0.5).unwrap();
        assert_eq!(
            m.dims.obs_window_time,
            Some(WindowTime {
                spacing_s: 0.05,
                max_gap_s: 0.5
            })
        );
        assert_eq!(
            Manifest::from_json(&m.to_json(), Path::new("x")).unwrap(),
            m
        );
        for spacing in [0.0, -0.1] {
            let (f, r) = invalid_field(timed(spacing, 0.5));
            assert_eq!(f, "dims.obs_window_time.spacing_s", "{r}");
        }
        let (f, _) = invalid_field(edited(|v| {
            v["dims"]["obs_window"] = 12.into();
            v["dims"]["obs_window_time"] = serde_json::json!({"spacing_s": 1.0, "max_gap_s": 0.5});
        }));
        assert_eq!(f, "dims.obs_window_time.spacing_s", "an 11 s span");
        let (f, _) = invalid_field(timed(0.05, 0.0));
        assert_eq!(f, "dims.obs_window_time.max_gap_s");
    }

    #[test]
    fn huge_imu_slots_is_refused_without_overflow() {
        // Regression: 6 x imu_slots overflowed (a panic with overflow checks on).
        let (f, r) = invalid_field(edited(|v| v["dims"]["imu_slots"] = u64::MAX.into()));
        assert_eq!(f, "dims.obs_raw");
        assert!(r.contains("more than fits"), "{r}");
    }

    #[test]
    fn inconsistent_fields_are_named() {
        let (f, r) = invalid_field(edited(|v| {
            v["modules"]["transition"]["inputs"][0]["shape"][1] = 8.into()
        }));
        assert_eq!(f, "modules.transition.inputs.state");
        assert!(r.contains("[E, 8]") && r.contains("[E, 7]"), "{r}");

        let (f, _) = invalid_field(edited(|v| {
            v["normalisation"]["action"]["std"][3] = 0.into()
        }));
        assert_eq!(f, "normalisation.action.std[3]");

        let (f, r) = invalid_field(edited(|v| {
            v["modules"]["sensor"]["inputs"]
                .as_array_mut()
                .unwrap()
                .push(serde_json::json!({"name": "temperature", "shape": ["E", 1]}))
        }));
        assert_eq!(f, "modules.sensor.inputs.temperature");
        assert!(r.contains("not an input"), "{r}");

        let (f, r) = invalid_field(edited(|v| {
            v["modules"]["transition"]["masks"][0]["p"] = 1.into()
        }));
        assert_eq!(f, "modules.transition.masks[0]");
        assert!(r.contains("p = 1"), "{r}");

        let (f, _) = invalid_field(edited(|v| v["dims"]["obs_raw"] = 31.into()));
        assert_eq!(f, "dims.obs_raw");

        let (f, r) = invalid_field(edited(|v| {
            v["modules"]["noise"]["inputs"]
                .as_array_mut()
                .unwrap()
                .push(serde_json::json!({"name": "obs_latent", "shape": ["E", 7]}))
        }));
        assert_eq!(f, "modules.noise.inputs");
        assert!(r.contains("exactly one"), "{r}");

        let (f, _) = invalid_field(edited(|v| v["trained"]["imu_labels"][0][2] = 21.into()));
        assert_eq!(f, "trained.imu_labels[0]");
    }

    fn with_free_motion(v: &mut serde_json::Value) {
        v["free_motion"] = serde_json::json!({
            "module": {
                "file": "free_motion.onnx",
                "inputs": [{"name": "commands", "shape": ["E", 80]}],
                "outputs": [{"name": "position", "shape": ["E", 3]}]
            },
            "lags_s": [0.0, 0.5],
            "residual_std": [0.1, 0.1, 0.2]
        });
    }

    #[test]
    fn a_free_motion_model_is_checked_against_its_lags() {
        let m = edited(with_free_motion).unwrap();
        let f = m.free_motion.as_ref().unwrap();
        assert_eq!(f.lags_s, vec![0.0, 0.5]);
        let again = Manifest::from_json(&m.to_json(), Path::new("m")).unwrap();
        assert_eq!(again, m);

        // `commands` is lags x A wide.
        let (f, r) = invalid_field(edited(|v| {
            with_free_motion(v);
            v["free_motion"]["lags_s"] = serde_json::json!([0.0, 0.5, 1.0]);
        }));
        assert_eq!(f, "free_motion.module.inputs.commands");
        assert!(r.contains("[E, 120]"), "{r}");
        for (lags, what) in [
            (serde_json::json!([]), "no lag"),
            (serde_json::json!([0.5, 0.0]), "descending"),
            (serde_json::json!([0.0, -1.0]), "negative"),
            (serde_json::json!([0.0, 100.0]), "beyond the longest"),
        ] {
            let (f, _) = invalid_field(edited(|v| {
                with_free_motion(v);
                v["free_motion"]["lags_s"] = lags;
            }));
            assert_eq!(f, "free_motion.lags_s", "{what}");
        }
        let (f, _) = invalid_field(edited(|v| {
            with_free_motion(v);
            v["free_motion"]["residual_std"] = serde_json::json!([0.1, 0.0, 0.2]);
        }));
        assert_eq!(f, "free_motion.residual_std");
        let (f, r) = invalid_field(edited(|v| {
            with_free_motion(v);
            v["free_motion"]["module"]["outputs"][0]["name"] = "pose".into();
        }));
        assert_eq!(f, "free_motion.module.outputs.pose");
        assert!(r.contains("position"), "{r}");

        // The per-step error std is an optional output, 3 wide; it does not replace `position`.
        let with_std = |v: &mut serde_json::Value| {
            with_free_motion(v);
            v["free_motion"]["module"]["outputs"] = serde_json::json!([
                {"name": "position", "shape": ["E", 3]},
                {"name": "position_std", "shape": ["E", 3]}
            ]);
        };
        let m = edited(with_std).unwrap();
        let spec = &m.free_motion.as_ref().unwrap().module;
        assert!(spec.output("position_std").is_some());
        let (f, r) = invalid_field(edited(|v| {
            with_std(v);
            v["free_motion"]["module"]["outputs"][1]["shape"] = serde_json::json!(["E", 1]);
        }));
        assert_eq!(f, "free_motion.module.outputs.position_std");
        assert!(r.contains("[E, 3]"), "{r}");
        let (f, r) = invalid_field(edited(|v| {
            with_std(v);
            v["free_motion"]["module"]["outputs"][0]["name"] = "position_var".into();
        }));
        assert_eq!(f, "free_motion.module.outputs.position_var");
        assert!(r.contains("position_std"), "{r}");
    }

    #[test]
    fn noise_may_read_obs_latent() {
        let m = edited(|v| {
            v["modules"]["noise"]["inputs"] =
                serde_json::json!([{"name": "obs_latent", "shape": ["E", 7]}])
        })
        .unwrap();
        assert!(m.modules.noise.input("obs_latent").is_some());
    }

    #[test]
    fn sensor_may_read_the_rate_at_width_one_only() {
        let with_rate = |width: usize| {
            edited(move |v| {
                v["modules"]["sensor"]["inputs"]
                    .as_array_mut()
                    .unwrap()
                    .push(serde_json::json!({"name": "rate_hz", "shape": ["E", width]}))
            })
        };
        let m = with_rate(1).unwrap();
        assert!(m.modules.sensor.input("rate_hz").is_some());
        let (field, reason) = invalid_field(with_rate(2));
        assert_eq!(field, "modules.sensor.inputs.rate_hz");
        assert!(reason.contains("expected [E, 1]"), "{reason}");
    }
}
