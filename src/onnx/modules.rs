//! [`OnnxModels`]: the four learned modules in ONNX Runtime, behind [`crate::filter::Models`].
//!
//! One session per module; the E members go through each module in one batched call. Inputs are
//! wired by name (see `models/README.md` for the contract) into float32 tensors allocated once;
//! the observation and the action are normalised here with the manifest's statistics (the state
//! already is in model units, as the filter keeps it). Masks come from one seeded
//! [`MaskSampler`]: transition masks at each predict, sensor masks at each update, each mask in
//! manifest order. Once warm, a step allocates nothing on the Rust side.
//!
//! ```no_run
//! use tensegrity_denkf::filter::{DenkfFilter, Observation};
//! use tensegrity_denkf::onnx::{OnnxModels, OnnxOptions};
//!
//! let models = OnnxModels::open("models/test-paper-sized", OnnxOptions::default().with_seed(7))?;
//! let mut filter = DenkfFilter::new(models.filter_config(), models)?;
//! let (imu, labels, present) = ([0.0; 30], [1u8, 5, 9, 14, 18], [true; 5]);
//! filter.step(&[100.0; 40], Some(Observation::new(&imu, &labels, &present)))?; // initialises
//! let est = filter.step(&[100.0; 40], Some(Observation::new(&imu, &labels, &present)))?;
//! println!("{:?}", est.position());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Duration;

use nalgebra::{DMatrix, DVector};
use ort::environment::Environment;

use crate::filter::{
    FilterConfig, FilterMode, FreeMotionSpec, ModelError, ModelStage, Models, Observation,
};
use crate::onnx::manifest::{stage_key, Manifest, ManifestError, ModuleSpec, Shape, Stats, STAGES};
use crate::onnx::masks::{DropoutRule, MaskSampler};
use crate::onnx::runtime::{init_runtime, RuntimeLocation};
use crate::onnx::session::{Direction, ModuleSession, Optimization, SessionError};
use crate::onnx::window::{ObservationWindow, WindowError};

/// Options of [`OnnxModels`]. Build with `OnnxOptions::default()` and the `with_*` methods.
#[derive(Debug, Clone, PartialEq)]
pub struct OnnxOptions {
    /// Ensemble size E: the batch of every call. Default 32.
    pub ensemble_size: usize,
    /// ONNX Runtime intra-op threads per session (>= 1). Default 1.
    pub intra_threads: usize,
    /// Seed of the mask stream (and of the filter config [`OnnxModels::filter_config`] makes).
    /// Default 0.
    pub seed: u64,
    /// Graph optimisation level. Default [`Optimization::All`].
    pub optimization: Optimization,
    /// Draw dropout masks (true) or feed all-ones masks, the deterministic networks (false).
    /// Default true.
    pub stochastic: bool,
    /// The rate the sensor's observation window comes at, for sensor graphs that read `rate_hz`
    /// (before the first transition call; each transition call then sets it to its own rate).
    /// Default 30 Hz; the pipeline sets the node's `rate_hz`.
    pub rate_hz: f64,
}

impl Default for OnnxOptions {
    fn default() -> Self {
        OnnxOptions {
            ensemble_size: 32,
            intra_threads: 1,
            seed: 0,
            optimization: Optimization::All,
            stochastic: true,
            rate_hz: 30.0,
        }
    }
}

impl OnnxOptions {
    /// Set the ensemble size E.
    pub fn with_ensemble_size(mut self, e: usize) -> Self {
        self.ensemble_size = e;
        self
    }

    /// Set the intra-op threads per session.
    pub fn with_intra_threads(mut self, n: usize) -> Self {
        self.intra_threads = n;
        self
    }

    /// Set the mask seed.
    pub fn with_seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }

    /// Set the graph optimisation level.
    pub fn with_optimization(mut self, o: Optimization) -> Self {
        self.optimization = o;
        self
    }

    /// Draw masks (true) or use all-ones masks (false).
    pub fn with_stochastic(mut self, on: bool) -> Self {
        self.stochastic = on;
        self
    }

    /// Set the sensor window's rate until the first transition call.
    pub fn with_rate_hz(mut self, rate_hz: f64) -> Self {
        self.rate_hz = rate_hz;
        self
    }
}

/// Why the models could not be loaded. Every variant names the manifest or the file.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// ONNX Runtime itself is not available (see [`crate::onnx::runtime`]).
    #[error("ONNX Runtime is not available: {0}")]
    Runtime(String),
    /// The manifest was refused.
    #[error(transparent)]
    Manifest(#[from] ManifestError),
    /// A module file was refused.
    #[error(transparent)]
    Session(#[from] SessionError),
    /// An option is out of range.
    #[error("invalid ONNX model option `{field}`: {reason}")]
    InvalidOptions {
        /// The option.
        field: &'static str,
        /// Why.
        reason: String,
    },
}

/// The process's ONNX Runtime environment, created on first use by
/// [`init_runtime`] and shared afterwards (ONNX Runtime allows one
/// environment per process: code that also needs one should take it from here).
pub fn shared_environment() -> Result<(&'static RuntimeLocation, &'static Environment), LoadError> {
    static ENV: OnceLock<Result<(RuntimeLocation, Environment), String>> = OnceLock::new();
    match ENV.get_or_init(|| init_runtime().map_err(|e| e.to_string())) {
        Ok((loc, env)) => Ok((loc, env)),
        Err(e) => Err(LoadError::Runtime(e.clone())),
    }
}

/// Time spent inside ONNX Runtime, per module, since the last [`OnnxModels::reset_timing`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RunTiming {
    /// Transition: total time inside `Run` and number of runs.
    pub transition: (Duration, u64),
    /// Sensor.
    pub sensor: (Duration, u64),
    /// Observation.
    pub observation: (Duration, u64),
    /// Noise.
    pub noise: (Duration, u64),
    /// The free-motion model (zero without one).
    pub free_motion: (Duration, u64),
}

impl RunTiming {
    /// The total time inside ONNX Runtime.
    pub fn total(&self) -> Duration {
        self.transition.0 + self.sensor.0 + self.observation.0 + self.noise.0 + self.free_motion.0
    }
}

/// A mask input: session input index and its rule.
#[derive(Debug, Clone, Copy)]
struct MaskInput {
    index: usize,
    rule: DropoutRule,
}

/// A session plus where its contract inputs/outputs sit.
#[derive(Debug)]
struct Module {
    session: ModuleSession,
    masks: Vec<MaskInput>,
}

impl Module {
    /// Session index of the contract tensor `name` (present: the session was checked against the
    /// validated manifest; an error otherwise rather than a panic later).
    fn find(&self, direction: Direction, name: &str) -> Result<usize, SessionError> {
        let index = match direction {
            Direction::Input => self.session.input_index(name),
            Direction::Output => self.session.output_index(name),
        };
        index.ok_or_else(|| SessionError::MissingTensor {
            path: self.session.path().to_path_buf(),
            direction,
            name: name.to_string(),
            expected: Shape(vec![]),
        })
    }

    fn input(&self, name: &str) -> Result<usize, SessionError> {
        self.find(Direction::Input, name)
    }

    fn output(&self, name: &str) -> Result<usize, SessionError> {
        self.find(Direction::Output, name)
    }
}

/// Indices of the contract tensors in each session.
#[derive(Debug, Clone, Copy)]
struct Wiring {
    t_state: usize,
    t_action: usize,
    t_rate: usize,
    t_next: usize,
    s_obs: usize,
    s_loc: usize,
    s_present: usize,
    /// The sensor's optional `rate_hz` and `action` inputs.
    s_rate: Option<usize>,
    s_action: Option<usize>,
    s_latent: usize,
    s_features: usize,
    o_state: usize,
    o_pred: usize,
    n_input: usize,
    /// Whether the noise model reads `features` (true) or `obs_latent` (false).
    n_reads_features: bool,
    n_r: usize,
}

/// The optional free-motion model: its session (batch of one) and where its tensors sit.
#[derive(Debug)]
struct FreeMotionModule {
    module: Module,
    commands: usize,
    position: usize,
    /// The per-step error std output, when the graph has one.
    position_std: Option<usize>,
}

/// The ONNX-backed [`Models`]: transition, sensor, observation and noise sessions.
#[derive(Debug)]
pub struct OnnxModels {
    dir: PathBuf,
    manifest: Manifest,
    options: OnnxOptions,
    transition: Module,
    sensor: Module,
    observation: Module,
    noise: Module,
    /// The optional free-motion model.
    free_motion: Option<FreeMotionModule>,
    wiring: Wiring,
    sampler: MaskSampler,
    /// The sensor's observation window, normalised `(value - mean) / std` in f64 then rounded
    /// to f32 (one row of `obs` and of `imu_present`).
    window: ObservationWindow,
    /// The normalised action, likewise.
    action_norm: Vec<f32>,
    /// IMU labels as f32 (one row of `imu_location`).
    labels: Vec<f32>,
}

/// Load `dir/spec.file` as `stage` with `[batch, width]` tensors and its masks.
fn open_module(
    env: &Environment,
    stage: ModelStage,
    dir: &Path,
    spec: &ModuleSpec,
    batch: usize,
    options: &OnnxOptions,
) -> Result<Module, LoadError> {
    let session = ModuleSession::open(
        env,
        stage,
        dir,
        spec,
        batch,
        options.intra_threads,
        options.optimization,
    )?;
    let mut module = Module {
        session,
        masks: Vec::with_capacity(spec.masks.len()),
    };
    for m in &spec.masks {
        let index = module.input(&m.name)?;
        module.masks.push(MaskInput {
            index,
            rule: DropoutRule::new(m.p),
        });
    }
    Ok(module)
}

impl OnnxModels {
    /// Load `dir` (manifest + four ONNX files) with the process's shared environment
    /// ([`shared_environment`]).
    pub fn open(dir: impl AsRef<Path>, options: OnnxOptions) -> Result<Self, LoadError> {
        let (_, env) = shared_environment()?;
        Self::load(dir, env, options)
    }

    /// Load `dir` with a given ONNX Runtime environment. Checks the manifest, then every file's
    /// inputs and outputs (names, float32, `[E, width]` with a dynamic E) against it.
    pub fn load(
        dir: impl AsRef<Path>,
        env: &Environment,
        options: OnnxOptions,
    ) -> Result<Self, LoadError> {
        if options.ensemble_size < 2 {
            return Err(LoadError::InvalidOptions {
                field: "ensemble_size",
                reason: format!("{} < 2", options.ensemble_size),
            });
        }
        if !(options.rate_hz.is_finite() && options.rate_hz > 0.0) {
            return Err(LoadError::InvalidOptions {
                field: "rate_hz",
                reason: format!("{} is not a rate > 0", options.rate_hz),
            });
        }
        if options.intra_threads == 0 {
            return Err(LoadError::InvalidOptions {
                field: "intra_threads",
                reason: "must be >= 1".into(),
            });
        }
        let dir = dir.as_ref().to_path_buf();
        let manifest = Manifest::load(&dir)?;
        let e = options.ensemble_size;
        let m = &manifest.modules;
        let transition = open_module(
            env,
            ModelStage::Transition,
            &dir,
            &m.transition,
            e,
            &options,
        )?;
        let sensor = open_module(env, ModelStage::Sensor, &dir, &m.sensor, e, &options)?;
        let observation = open_module(
            env,
            ModelStage::Observation,
            &dir,
            &m.observation,
            e,
            &options,
        )?;
        let noise = open_module(env, ModelStage::Noise, &dir, &m.noise, e, &options)?;
        let free_motion = match &manifest.free_motion {
            Some(f) => {
                let module =
                    open_module(env, ModelStage::FreeMotion, &dir, &f.module, 1, &options)?;
                Some(FreeMotionModule {
                    commands: module.input("commands")?,
                    position: module.output("position")?,
                    position_std: f
                        .module
                        .output("position_std")
                        .map(|_| module.output("position_std"))
                        .transpose()?,
                    module,
                })
            }
            None => None,
        };
        let n_reads_features = noise.session.input_index("features").is_some();
        let wiring = Wiring {
            t_state: transition.input("state")?,
            t_action: transition.input("action")?,
            t_rate: transition.input("rate_hz")?,
            t_next: transition.output("state_next")?,
            s_obs: sensor.input("obs")?,
            s_loc: sensor.input("imu_location")?,
            s_present: sensor.input("imu_present")?,
            s_rate: sensor.session.input_index("rate_hz"),
            s_action: sensor.session.input_index("action"),
            s_latent: sensor.output("obs_latent")?,
            s_features: sensor.output("features")?,
            o_state: observation.input("state")?,
            o_pred: observation.output("obs_pred")?,
            n_input: noise.input(if n_reads_features {
                "features"
            } else {
                "obs_latent"
            })?,
            n_reads_features,
            n_r: noise.output("r_diag")?,
        };
        let d = manifest.dims;
        let largest_mask = STAGES
            .iter()
            .filter_map(|s| manifest.modules.get(*s))
            .flat_map(|m| m.masks.iter())
            .map(|m| m.size * options.ensemble_size)
            .max()
            .unwrap_or(0);
        let mut models = OnnxModels {
            sampler: MaskSampler::with_capacity(options.seed, largest_mask),
            window: ObservationWindow::new(d.obs_raw, d.imu_slots, d.obs_window, d.obs_window_time),
            action_norm: vec![0.0; d.action],
            labels: vec![0.0; d.imu_slots],
            dir,
            manifest,
            options,
            transition,
            sensor,
            observation,
            noise,
            free_motion,
            wiring,
        };
        // Deterministic mode: the all-ones masks are written once here.
        if !models.options.stochastic {
            for stage in [ModelStage::Transition, ModelStage::Sensor] {
                models.fill_masks(stage).map_err(|e| SessionError::Setup {
                    stage,
                    path: models.dir.join(stage_key(stage)),
                    what: "mask initialisation",
                    source: e,
                })?;
            }
        }
        tracing::debug!(dir = %models.dir.display(), name = %models.manifest.name, "ONNX models loaded");
        Ok(models)
    }

    /// The model directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The checked manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The options in use.
    pub fn options(&self) -> &OnnxOptions {
        &self.options
    }

    /// Ensemble size E (the batch of every call).
    pub fn ensemble_size(&self) -> usize {
        self.options.ensemble_size
    }

    /// A filter configuration that matches these models: E, S, O, the state normalisation and
    /// the seed, and the DEnKF's calibration. The other fields keep their defaults.
    pub fn filter_config(&self) -> FilterConfig {
        self.filter_config_for(FilterMode::Denkf)
    }

    /// [`Self::filter_config`] for the estimator `mode`, with the inflation calibrated for it
    /// (see [`crate::onnx::FilterCalibration::inflation_for`]).
    pub fn filter_config_for(&self, mode: FilterMode) -> FilterConfig {
        let d = &self.manifest.dims;
        let config = FilterConfig::default()
            .with_mode(mode)
            .with_ensemble_size(self.options.ensemble_size)
            .with_dims(d.state, d.obs_latent)
            .with_normalisation(self.manifest.state_normalisation())
            .with_seed(self.options.seed);
        let config = match &self.manifest.filter {
            Some(f) => config.with_inflation(f.inflation_for(mode)),
            None => config,
        };
        match &self.manifest.contact {
            Some(c) => config
                .with_contact_threshold(c.threshold)
                .with_contact_threshold_by_rate(
                    c.threshold_by_rate
                        .iter()
                        .map(|r| (r.rate_hz, r.threshold))
                        .collect(),
                )
                .with_contact_window(c.window_s),
            None => config,
        }
    }

    /// `action_norm <- (action - mean) / std`, checked for length and finiteness.
    fn normalise_action(&mut self, action: &[f64]) -> Result<(), ModelError> {
        if action.len() != self.manifest.dims.action {
            return Err(ModelError::InputLength {
                what: "action",
                expected: self.manifest.dims.action,
                got: action.len(),
            });
        }
        normalise_actions_into(
            &mut self.action_norm,
            action,
            &self.manifest.normalisation.action,
            "action",
        )
    }

    /// Forget the observation window: its entries are absent until the next observations.
    pub fn clear_window(&mut self) {
        self.window.clear();
    }

    /// Switch between drawn masks (true) and all-ones masks (false).
    pub fn set_stochastic(&mut self, on: bool) -> Result<(), ModelError> {
        self.options.stochastic = on;
        if !on {
            for stage in [ModelStage::Transition, ModelStage::Sensor] {
                self.fill_masks(stage)
                    .map_err(|e| ModelError::backend("writing the all-ones masks", e))?;
            }
        }
        Ok(())
    }

    /// Restart the mask stream from a new seed.
    pub fn reseed(&mut self, seed: u64) {
        self.options.seed = seed;
        self.sampler.reseed(seed);
    }

    /// The graph input names of a module, in session order.
    pub fn input_names(&self, stage: ModelStage) -> &[String] {
        self.module(stage).map_or(&[], |m| m.session.input_names())
    }

    /// The graph output names of a module, in session order.
    pub fn output_names(&self, stage: ModelStage) -> &[String] {
        self.module(stage).map_or(&[], |m| m.session.output_names())
    }

    /// The module's input `name` as fed in its last call (`[E, width]` row-major, model
    /// units), e.g. the masks drawn: for diagnostics, recording and tests.
    pub fn last_input(&self, stage: ModelStage, name: &str) -> Option<&[f32]> {
        let s = &self.module(stage)?.session;
        s.input_index(name).and_then(|i| s.input(i))
    }

    /// Time spent inside ONNX Runtime since the last [`Self::reset_timing`].
    pub fn timing(&self) -> RunTiming {
        RunTiming {
            transition: self.transition.session.run_stats(),
            sensor: self.sensor.session.run_stats(),
            observation: self.observation.session.run_stats(),
            noise: self.noise.session.run_stats(),
            free_motion: self
                .free_motion
                .as_ref()
                .map_or((Duration::ZERO, 0), |f| f.module.session.run_stats()),
        }
    }

    /// Zero the run timing.
    pub fn reset_timing(&mut self) {
        for stage in STAGES.iter().copied().chain([ModelStage::FreeMotion]) {
            if let Some(m) = self.module_mut(stage) {
                m.session.reset_run_stats();
            }
        }
    }

    fn module(&self, stage: ModelStage) -> Option<&Module> {
        match stage {
            ModelStage::Transition => Some(&self.transition),
            ModelStage::Sensor => Some(&self.sensor),
            ModelStage::Observation => Some(&self.observation),
            ModelStage::Noise => Some(&self.noise),
            ModelStage::FreeMotion => self.free_motion.as_ref().map(|f| &f.module),
        }
    }

    fn module_mut(&mut self, stage: ModelStage) -> Option<&mut Module> {
        match stage {
            ModelStage::Transition => Some(&mut self.transition),
            ModelStage::Sensor => Some(&mut self.sensor),
            ModelStage::Observation => Some(&mut self.observation),
            ModelStage::Noise => Some(&mut self.noise),
            ModelStage::FreeMotion => self.free_motion.as_mut().map(|f| &mut f.module),
        }
    }

    /// Draw (or, deterministic, set to 1) every mask of a module.
    fn fill_masks(&mut self, stage: ModelStage) -> Result<(), ort::Error> {
        let stochastic = self.options.stochastic;
        let module = match stage {
            ModelStage::Transition => &mut self.transition,
            ModelStage::Sensor => &mut self.sensor,
            ModelStage::Observation => &mut self.observation,
            ModelStage::Noise => &mut self.noise,
            ModelStage::FreeMotion => match self.free_motion.as_mut() {
                Some(f) => &mut f.module,
                None => return Ok(()),
            },
        };
        for m in &module.masks {
            let data = module.session.input_mut(m.index)?;
            if stochastic {
                self.sampler.fill(data, m.rule);
            } else {
                data.fill(1.0);
            }
        }
        Ok(())
    }

    /// Run a module; `read(k, data)` gets every output (session order).
    fn run(
        &mut self,
        stage: ModelStage,
        read: impl FnMut(usize, &[f32]),
    ) -> Result<(), ModelError> {
        let Some(module) = self.module_mut(stage) else {
            return Err(ModelError::InvalidInput {
                what: "module",
                reason: format!("these models have no {stage} model"),
            });
        };
        module.session.run(read).map_err(|e| {
            ModelError::backend(
                format!(
                    "running the {stage} model {}",
                    module.session.path().display()
                ),
                e,
            )
        })
    }

    fn check_ensemble(
        &self,
        what: &'static str,
        m: &DMatrix<f64>,
        rows: usize,
    ) -> Result<(), ModelError> {
        if m.nrows() != rows {
            return Err(ModelError::InputLength {
                what,
                expected: rows,
                got: m.nrows(),
            });
        }
        if m.ncols() != self.options.ensemble_size {
            return Err(ModelError::InputLength {
                what: "ensemble size (columns)",
                expected: self.options.ensemble_size,
                got: m.ncols(),
            });
        }
        Ok(())
    }
}

fn backend(stage: ModelStage, e: ort::Error) -> ModelError {
    ModelError::backend(format!("writing the {stage} model's inputs"), e)
}

/// `dst <- (src - mean) / std` for one or more actions end to end (action element `k % A`),
/// in f64 then rounded to f32; an error when a value is not finite after normalisation.
fn normalise_actions_into(
    dst: &mut [f32],
    src: &[f64],
    stats: &Stats,
    what: &'static str,
) -> Result<(), ModelError> {
    let a = stats.mean.len();
    for (k, (d, v)) in dst.iter_mut().zip(src).enumerate() {
        *d = ((v - stats.mean[k % a]) / stats.std[k % a]) as f32;
    }
    if !dst.iter().all(|v| v.is_finite()) {
        return Err(ModelError::InvalidInput {
            what,
            reason: "not finite after normalisation".into(),
        });
    }
    Ok(())
}

/// `dst[j*w..(j+1)*w] = row` for every member j.
fn broadcast_rows(dst: &mut [f32], row: &[f32]) {
    for chunk in dst.chunks_exact_mut(row.len()) {
        chunk.copy_from_slice(row);
    }
}

/// f64 (column-major S x E = row-major [E, S]) into f32 (round to nearest), AVX2 where present.
fn cast_into(dst: &mut [f32], src: &[f64]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above; the body is safe code.
        unsafe { cast_avx2(dst, src) };
        return;
    }
    cast_any(dst, src);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn cast_avx2(dst: &mut [f32], src: &[f64]) {
    cast_any(dst, src);
}

#[inline(always)]
fn cast_any(dst: &mut [f32], src: &[f64]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d = *s as f32;
    }
}

/// f32 into f64 (exact), AVX2 where present.
fn widen_into(dst: &mut [f64], src: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above; the body is safe code.
        unsafe { widen_avx2(dst, src) };
        return;
    }
    widen_any(dst, src);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn widen_avx2(dst: &mut [f64], src: &[f32]) {
    widen_any(dst, src);
}

#[inline(always)]
fn widen_any(dst: &mut [f64], src: &[f32]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d = *s as f64;
    }
}

impl Models for OnnxModels {
    fn set_deterministic(&mut self, on: bool) -> Result<(), ModelError> {
        if self.options.stochastic != on {
            return Ok(());
        }
        self.set_stochastic(!on)
    }

    fn feature_dim(&self) -> usize {
        self.manifest.dims.features
    }

    fn free_motion_spec(&self) -> Option<FreeMotionSpec> {
        let f = self.manifest.free_motion.as_ref()?;
        Some(FreeMotionSpec {
            lags_s: f.lags_s.clone(),
            action_dim: self.manifest.dims.action,
            residual_std: [f.residual_std[0], f.residual_std[1], f.residual_std[2]],
        })
    }

    fn free_motion(
        &mut self,
        commands: &[f64],
        position: &mut [f64; 3],
        std: &mut [f64; 3],
    ) -> Result<(), ModelError> {
        let stage = ModelStage::FreeMotion;
        let Some(f) = self.free_motion.as_mut() else {
            return Err(ModelError::InvalidInput {
                what: "free_motion",
                reason: "these models have no free-motion model".into(),
            });
        };
        let input = f
            .module
            .session
            .input_mut(f.commands)
            .map_err(|e| backend(stage, e))?;
        if commands.len() != input.len() {
            return Err(ModelError::InputLength {
                what: "free-motion commands",
                expected: input.len(),
                got: commands.len(),
            });
        }
        // The commands lag by lag, each normalised as the action.
        let stats = &self.manifest.normalisation.action;
        normalise_actions_into(input, commands, stats, "free-motion commands")?;
        let (k_position, k_std) = (f.position, f.position_std);
        self.run(stage, |k, y| {
            if k == k_position {
                widen_into(position, y)
            } else if Some(k) == k_std {
                widen_into(std, y)
            }
        })
    }

    fn transition(
        &mut self,
        x: &DMatrix<f64>,
        action: &[f64],
        rate_hz: f64,
        out: &mut DMatrix<f64>,
    ) -> Result<(), ModelError> {
        let stage = ModelStage::Transition;
        let d = self.manifest.dims;
        self.check_ensemble("state rows", x, d.state)?;
        self.check_ensemble("transition output rows", out, d.state)?;
        if !(rate_hz.is_finite() && rate_hz > 0.0) {
            return Err(ModelError::InvalidInput {
                what: "rate_hz",
                reason: format!("{rate_hz} is not a rate > 0"),
            });
        }
        self.normalise_action(action)?;
        let w = self.wiring;
        let s = &mut self.transition.session;
        cast_into(
            s.input_mut(w.t_state).map_err(|e| backend(stage, e))?,
            x.as_slice(),
        );
        broadcast_rows(
            s.input_mut(w.t_action).map_err(|e| backend(stage, e))?,
            &self.action_norm,
        );
        s.input_mut(w.t_rate)
            .map_err(|e| backend(stage, e))?
            .fill(rate_hz as f32);
        // The sensor's window comes at the rate the filter predicts at.
        self.options.rate_hz = rate_hz;
        if self.options.stochastic {
            self.fill_masks(stage).map_err(|e| backend(stage, e))?;
        }
        // Output lengths are checked by the session against [E, width]; `out` is S x E (checked).
        self.run(stage, |k, y| {
            if k == w.t_next {
                widen_into(out.as_mut_slice(), y)
            }
        })
    }

    fn sensor(
        &mut self,
        obs: &Observation<'_>,
        y_out: &mut DMatrix<f64>,
        features_out: &mut DMatrix<f64>,
    ) -> Result<(), ModelError> {
        let stage = ModelStage::Sensor;
        let d = self.manifest.dims;
        self.check_ensemble("sensor output rows", y_out, d.obs_latent)?;
        self.check_ensemble("sensor feature rows", features_out, d.features)?;
        if obs.values.len() != d.obs_raw {
            return Err(ModelError::InputLength {
                what: "observation values",
                expected: d.obs_raw,
                got: obs.values.len(),
            });
        }
        if obs.imu_labels.len() != d.imu_slots {
            return Err(ModelError::InputLength {
                what: "imu_labels",
                expected: d.imu_slots,
                got: obs.imu_labels.len(),
            });
        }
        if !(obs.imu_present.is_empty() || obs.imu_present.len() == d.imu_slots) {
            return Err(ModelError::InputLength {
                what: "imu_present",
                expected: d.imu_slots,
                got: obs.imu_present.len(),
            });
        }
        let positions = self.manifest.embeddings.positional.positions;
        for (k, &l) in obs.imu_labels.iter().enumerate() {
            if l == 0 || l as usize > positions {
                return Err(ModelError::InvalidInput {
                    what: "imu_labels",
                    reason: format!("slot {k} has label {l}, expected 1..={positions}"),
                });
            }
        }
        if self.wiring.s_action.is_some() {
            self.normalise_action(obs.action)?;
        }
        let stats = &self.manifest.normalisation.obs;
        let finite = obs
            .values
            .iter()
            .enumerate()
            .all(|(i, v)| ((v - stats.mean[i]) / stats.std[i]).is_finite());
        if !finite {
            return Err(ModelError::InvalidInput {
                what: "observation values",
                reason: "not finite after normalisation".into(),
            });
        }
        // Unstamped: one period of the filter's rate after the previous observation.
        let period_ns = (1e9 / self.options.rate_hz).round() as i64;
        let stamp = obs.stamp_ns.unwrap_or_else(|| {
            self.window
                .newest_stamp()
                .map_or(0, |t| t.saturating_add(period_ns))
        });
        self.window
            .push(
                stamp,
                |i| ((obs.values[i] - stats.mean[i]) / stats.std[i]) as f32,
                |k| obs.imu_present.get(k).copied().unwrap_or(true),
            )
            .map_err(|WindowError::StampBackwards| ModelError::InvalidInput {
                what: "observation stamp",
                reason: format!(
                    "{stamp} ns is earlier than the previous observation's \
                     (the window is fixed in time, dims.obs_window_time)"
                ),
            })?;
        for (k, &l) in obs.imu_labels.iter().enumerate() {
            self.labels[k] = l as f32;
        }
        let w = self.wiring;
        let s = &mut self.sensor.session;
        broadcast_rows(
            s.input_mut(w.s_obs).map_err(|e| backend(stage, e))?,
            self.window.obs(),
        );
        broadcast_rows(
            s.input_mut(w.s_loc).map_err(|e| backend(stage, e))?,
            &self.labels,
        );
        broadcast_rows(
            s.input_mut(w.s_present).map_err(|e| backend(stage, e))?,
            self.window.present(),
        );
        if let Some(index) = w.s_rate {
            s.input_mut(index)
                .map_err(|e| backend(stage, e))?
                .fill(self.options.rate_hz as f32);
        }
        if let Some(index) = w.s_action {
            broadcast_rows(
                s.input_mut(index).map_err(|e| backend(stage, e))?,
                &self.action_norm,
            );
        }
        if self.options.stochastic {
            self.fill_masks(stage).map_err(|e| backend(stage, e))?;
        }
        self.run(stage, |k, v| {
            if k == w.s_latent {
                widen_into(y_out.as_mut_slice(), v)
            } else if k == w.s_features {
                widen_into(features_out.as_mut_slice(), v)
            }
        })
    }

    fn observation(
        &mut self,
        x: &DMatrix<f64>,
        hx_out: &mut DMatrix<f64>,
    ) -> Result<(), ModelError> {
        let stage = ModelStage::Observation;
        let d = self.manifest.dims;
        self.check_ensemble("state rows", x, d.state)?;
        self.check_ensemble("observation output rows", hx_out, d.obs_latent)?;
        let w = self.wiring;
        cast_into(
            self.observation
                .session
                .input_mut(w.o_state)
                .map_err(|e| backend(stage, e))?,
            x.as_slice(),
        );
        self.run(stage, |k, y| {
            if k == w.o_pred {
                widen_into(hx_out.as_mut_slice(), y)
            }
        })
    }

    /// r_zeta per member (`r_diag [E, O]`), reduced to one diagonal: the mean over the members
    /// (computed in f64).
    fn noise(
        &mut self,
        features: &DMatrix<f64>,
        y: &DMatrix<f64>,
        r_out: &mut DVector<f64>,
    ) -> Result<(), ModelError> {
        let stage = ModelStage::Noise;
        let d = self.manifest.dims;
        let w = self.wiring;
        let src = if w.n_reads_features {
            self.check_ensemble("feature rows", features, d.features)?;
            features
        } else {
            self.check_ensemble("sensor output rows", y, d.obs_latent)?;
            y
        };
        if r_out.len() != d.obs_latent {
            return Err(ModelError::InputLength {
                what: "r_diag",
                expected: d.obs_latent,
                got: r_out.len(),
            });
        }
        cast_into(
            self.noise
                .session
                .input_mut(w.n_input)
                .map_err(|e| backend(stage, e))?,
            src.as_slice(),
        );
        let (o, e) = (d.obs_latent, self.options.ensemble_size);
        r_out.fill(0.0);
        self.run(stage, |k, r| {
            if k == w.n_r {
                for row in r.chunks_exact(o) {
                    for (acc, v) in r_out.iter_mut().zip(row) {
                        *acc += *v as f64;
                    }
                }
            }
        })?;
        *r_out /= e as f64;
        Ok(())
    }

    fn reset(&mut self) {
        self.sampler.reset();
        self.clear_window();
    }
}

// The node moves the filter into its own task: the models must be `Send`.
const _: fn() = || {
    fn assert_send<T: Send>() {}
    assert_send::<OnnxModels>();
};
