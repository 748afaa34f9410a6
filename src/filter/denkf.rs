//! The DEnKF driver: owns the ensemble, calls the models, runs the update, fills the estimate.

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::filter::commands::CommandHistory;
use crate::filter::config::{
    ContactReference, FilterConfig, FilterMode, POSE_DIM, POSITION_ROWS, QUATERNION_ROW,
};
use crate::filter::contact::ContactScore;
use crate::filter::ekf::EkfWorkspace;
use crate::filter::ensemble::{check_spread, draw_members};
use crate::filter::error::{FilterError, ModelError, ModelStage};
use crate::filter::estimate::{Estimate, StepKind};
use crate::filter::models::{Models, Observation};
use crate::filter::particle::ParticleWorkspace;
use crate::filter::stats::{
    average_quaternions, column_quaternion, covariance_into, normalise_quaternion, pose_covariance,
    quat_mul, rotation_exp, row_means, row_std,
};
use crate::filter::update::{all_finite, check_finite, check_noise, UpdateInfo, UpdateWorkspace};
use crate::filter::virtual_force::scaled_minkowski_norm;

mod baselines;

/// The filter's lifecycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FilterState {
    /// No ensemble yet (new, after `reset`, or after the ensemble became non-finite).
    Uninitialised,
    /// An ensemble exists; `step` predicts (and updates).
    Running,
}

/// Differentiable ensemble Kalman filter over a [`Models`] implementation.
///
/// All buffers are allocated in [`new`](Self::new); [`step`](Self::step) does not allocate
/// (beyond what the models themselves do, and the error value on a refused observation).
#[derive(Debug)]
pub struct DenkfFilter<M: Models> {
    config: FilterConfig,
    models: M,
    state: FilterState,
    rng: ChaCha8Rng,
    /// Ensemble X in model units, S x E.
    x: DMatrix<f64>,
    /// Transition output f(X), S x E (swapped with `x`).
    x_next: DMatrix<f64>,
    /// HX = h(X), O x E.
    hx: DMatrix<f64>,
    /// Learned observations Y~, O x E.
    y: DMatrix<f64>,
    /// Sensor features, F x E.
    features: DMatrix<f64>,
    /// Diagonal of R, O.
    r: DVector<f64>,
    /// Scratch of length S (model or physical units).
    scratch_s: DVector<f64>,
    /// Scratch of length O (mean sensor output).
    scratch_o: DVector<f64>,
    ws: UpdateWorkspace,
    est: Estimate,
    last_rejection: Option<FilterError>,
    contact: ContactScore,
    /// lambda, the per-step inflation of the predicted anomalies (1: none).
    inflation: f64,
    /// The contact threshold at the filter's rate.
    contact_threshold: f64,
    /// The free-motion reference of the contact score, when the models have one.
    free_motion: Option<FreeMotionReference>,
    /// The EKF's buffers ([`FilterMode::Dekf`] only).
    ekf: Option<EkfWorkspace>,
    /// The particle update's buffers ([`FilterMode::Dpf`] only).
    particles: Option<ParticleWorkspace>,
}

/// The contact score's reference when the models have a free-motion model g_phi: the commands
/// at its lags, and the unit of the score.
#[derive(Debug, Clone)]
struct FreeMotionReference {
    history: CommandHistory,
    /// The lagged commands, `lags x A` (preallocated).
    lagged: Vec<f64>,
    /// g_phi's free-motion position error std (model units): S = diag(std^2).
    residual_std: [f64; 3],
}

impl<M: Models> DenkfFilter<M> {
    /// Validate `config`, allocate every buffer. The filter starts [`FilterState::Uninitialised`].
    pub fn new(config: FilterConfig, models: M) -> Result<Self, FilterError> {
        config.validate()?;
        let (s, o, e) = (config.state_dim, config.obs_dim, config.ensemble_size);
        let f = models.feature_dim();
        let wants_free_motion = config.contact_reference == ContactReference::FreeMotion;
        let spec = models.free_motion_spec().filter(|_| wants_free_motion);
        let free_motion = spec.map(|spec| {
            let history = CommandHistory::new(&spec.lags_s, spec.action_dim, config.rate_hz);
            FreeMotionReference {
                lagged: vec![0.0; history.lagged_width()],
                history,
                residual_std: spec.residual_std,
            }
        });
        let ekf = match config.mode {
            FilterMode::Dekf => Some(EkfWorkspace::new(s, o, e)?),
            _ => None,
        };
        let particles = (config.mode == FilterMode::Dpf).then(|| ParticleWorkspace::new(s, e));
        Ok(Self {
            ekf,
            particles,
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            models,
            state: FilterState::Uninitialised,
            x: DMatrix::zeros(s, e),
            x_next: DMatrix::zeros(s, e),
            hx: DMatrix::zeros(o, e),
            y: DMatrix::zeros(o, e),
            features: DMatrix::zeros(f, e),
            r: DVector::zeros(o),
            scratch_s: DVector::zeros(s),
            scratch_o: DVector::zeros(o),
            ws: UpdateWorkspace::new(s, o, e)?,
            est: Estimate::new(s, e),
            last_rejection: None,
            contact: ContactScore::new(config.rate_hz, config.contact_window_s),
            inflation: config.inflation_per_step(),
            contact_threshold: config.contact_threshold_at(config.rate_hz),
            free_motion,
            config,
        })
    }

    /// The contact threshold in use: the configuration's at the filter's rate.
    pub fn contact_threshold(&self) -> f64 {
        self.contact_threshold
    }

    /// The configuration in use.
    pub fn config(&self) -> &FilterConfig {
        &self.config
    }

    /// The models.
    pub fn models(&self) -> &M {
        &self.models
    }

    /// The models, mutably (e.g. to change an implementation's own settings).
    pub fn models_mut(&mut self) -> &mut M {
        &mut self.models
    }

    /// Where the filter is in its lifecycle.
    pub fn state(&self) -> FilterState {
        self.state
    }

    /// The latest estimate, `None` while uninitialised.
    pub fn estimate(&self) -> Option<&Estimate> {
        match self.state {
            FilterState::Running => Some(&self.est),
            FilterState::Uninitialised => None,
        }
    }

    /// The ensemble in model units (S x E).
    pub fn members_model_units(&self) -> &DMatrix<f64> {
        &self.x
    }

    /// The update's workspace: S, K^T and the innovations of the last update, for diagnostics.
    pub fn update_workspace(&self) -> &UpdateWorkspace {
        &self.ws
    }

    /// Why the observation of the last [`StepKind::Rejected`] step was refused (cleared by a
    /// successful update and by `reset`).
    pub fn last_rejection(&self) -> Option<&FilterError> {
        self.last_rejection.as_ref()
    }

    /// Change the rate f_s given to the transition model (must be finite and > 0).
    pub fn set_rate_hz(&mut self, rate_hz: f64) -> Result<(), FilterError> {
        if !(rate_hz.is_finite() && rate_hz > 0.0) {
            return Err(FilterError::InvalidConfig {
                field: "rate_hz",
                reason: format!("{rate_hz} is not > 0"),
            });
        }
        self.config.rate_hz = rate_hz;
        self.inflation = self.config.inflation_per_step();
        self.contact_threshold = self.config.contact_threshold_at(rate_hz);
        self.contact.set_rate(rate_hz, self.config.contact_window_s);
        if let Some(f) = self.free_motion.as_mut() {
            f.history.set_rate(rate_hz);
        }
        Ok(())
    }

    /// Back to [`FilterState::Uninitialised`], the RNG reseeded and [`Models::reset`] called, so
    /// that the same inputs give the same estimates as after `new`.
    pub fn reset(&mut self) {
        self.state = FilterState::Uninitialised;
        self.rng = ChaCha8Rng::seed_from_u64(self.config.seed);
        self.models.reset();
        self.last_rejection = None;
        if let Some(f) = self.free_motion.as_mut() {
            f.history.clear();
        }
    }

    /// Draw the ensemble around a physical pose: position (metres) and orientation (x, y, z, w;
    /// normalised here). Extra state rows (S > 7) start at the normalisation mean.
    pub fn initialise_at_pose(
        &mut self,
        position: [f64; 3],
        orientation: [f64; 4],
    ) -> Result<&Estimate, FilterError> {
        check_finite("position", &position)?;
        check_finite("orientation", &orientation)?;
        let q = normalise_quaternion(orientation).ok_or(FilterError::DegenerateQuaternion {
            what: "initial orientation",
            norm: orientation.iter().map(|v| v * v).sum::<f64>().sqrt(),
        })?;
        let n = &self.config.normalisation;
        for i in 0..self.config.state_dim {
            self.scratch_s[i] = n.mean[i];
        }
        for (k, i) in POSITION_ROWS.enumerate() {
            self.scratch_s[i] = position[k];
        }
        for (k, v) in q.iter().enumerate() {
            self.scratch_s[QUATERNION_ROW + k] = *v;
        }
        self.initialise_from_scratch_physical()
    }

    /// The spread [`initialise_at_pose`](Self::initialise_at_pose) draws with, as physical
    /// standard deviations: position (metres per axis) and rotation (radians per axis of the
    /// rotation vector). Position: `initial_spread * normalisation.std`; rotation: twice the
    /// quaternion vector part's (`q ~ (r/2, 1)` for small rotations r).
    pub fn default_pose_spread(&self) -> ([f64; 3], [f64; 3]) {
        let n = &self.config.normalisation;
        let spread = &self.config.initial_spread;
        let mut position = [0.0; 3];
        for (k, i) in POSITION_ROWS.enumerate() {
            position[k] = spread[i] * n.std[i];
        }
        let mut rotation = [0.0; 3];
        for (k, r) in rotation.iter_mut().enumerate() {
            let i = QUATERNION_ROW + k;
            *r = 2.0 * spread[i] * n.std[i];
        }
        (position, rotation)
    }

    /// Draw the ensemble around a physical pose with the given spread: member j is at
    /// `position + position_std * z` and `orientation * exp(rotation_std * z')` (z, z' ~ N(0, I),
    /// the rotation vector about the pose as in [`Estimate::pose_covariance`], so a pose
    /// covariance's diagonal feeds straight back in). Standard deviations are metres and
    /// radians, finite and >= 0 (0: no spread on that axis). Extra state rows (S > 7) start at
    /// the normalisation mean with the configured initial spread. The filter is running after.
    pub fn initialise_at_pose_with_spread(
        &mut self,
        position: [f64; 3],
        orientation: [f64; 4],
        position_std: [f64; 3],
        rotation_std: [f64; 3],
    ) -> Result<&Estimate, FilterError> {
        check_finite("position", &position)?;
        check_finite("orientation", &orientation)?;
        for (what, v) in [
            ("position spread", &position_std),
            ("rotation spread", &rotation_std),
        ] {
            check_finite(what, v)?;
            if v.iter().any(|s| *s < 0.0) {
                return Err(FilterError::InvalidConfig {
                    field: what,
                    reason: format!("{v:?} has a negative standard deviation"),
                });
            }
        }
        let q = normalise_quaternion(orientation).ok_or(FilterError::DegenerateQuaternion {
            what: "initial orientation",
            norm: orientation.iter().map(|v| v * v).sum::<f64>().sqrt(),
        })?;
        self.state = FilterState::Uninitialised;
        let (s, e) = (self.config.state_dim, self.config.ensemble_size);
        let n = &self.config.normalisation;
        for j in 0..e {
            for (k, i) in POSITION_ROWS.enumerate() {
                let z: f64 = self.rng.sample(StandardNormal);
                self.x[(i, j)] = position[k] + position_std[k] * z;
            }
            let mut r = [0.0; 3];
            for (k, v) in r.iter_mut().enumerate() {
                let z: f64 = self.rng.sample(StandardNormal);
                *v = rotation_std[k] * z;
            }
            let qj = quat_mul(q, rotation_exp(r));
            for (k, v) in qj.iter().enumerate() {
                self.x[(QUATERNION_ROW + k, j)] = *v;
            }
            for i in POSE_DIM..s {
                let z: f64 = self.rng.sample(StandardNormal);
                self.x[(i, j)] = n.mean[i] + n.std[i] * self.config.initial_spread[i] * z;
            }
            for i in 0..s {
                self.x[(i, j)] = n.to_model(i, self.x[(i, j)]);
            }
        }
        self.finish_initialisation()
    }

    /// Draw the ensemble around a full physical state (length S; the quaternion is normalised).
    pub fn initialise_at_state(&mut self, physical: &[f64]) -> Result<&Estimate, FilterError> {
        let s = self.config.state_dim;
        if physical.len() != s {
            return Err(FilterError::ShapeMismatch {
                what: "initial state",
                expected: (s, 1),
                got: (physical.len(), 1),
            });
        }
        check_finite("initial state", physical)?;
        let q = [
            physical[QUATERNION_ROW],
            physical[QUATERNION_ROW + 1],
            physical[QUATERNION_ROW + 2],
            physical[QUATERNION_ROW + 3],
        ];
        let q = normalise_quaternion(q).ok_or(FilterError::DegenerateQuaternion {
            what: "initial state",
            norm: q.iter().map(|v| v * v).sum::<f64>().sqrt(),
        })?;
        self.scratch_s.copy_from_slice(physical);
        for (k, v) in q.iter().enumerate() {
            self.scratch_s[QUATERNION_ROW + k] = *v;
        }
        self.initialise_from_scratch_physical()
    }

    /// One filter step at the configured rate.
    ///
    /// - Uninitialised: with an observation (and `init_from_observation`), the ensemble is drawn
    ///   around the mean sensor output and returned as [`StepKind::Initialised`] (the action is
    ///   not applied); without one, [`FilterError::NotInitialised`].
    /// - Running: every member is predicted through the transition model; with an observation,
    ///   the observation, sensor and noise models run and the EnKF update corrects the members
    ///   ([`StepKind::Updated`]). Without one: [`StepKind::Predicted`]. A refused observation
    ///   leaves the prediction standing: [`StepKind::Rejected`], see [`Self::last_rejection`].
    ///
    /// Errors: a non-finite action or a transition-model failure leave the filter as it was;
    /// [`FilterError::NonFiniteEnsemble`] and [`FilterError::DegenerateQuaternion`] drop the
    /// ensemble (the filter is uninitialised again and the caller re-initialises).
    pub fn step(
        &mut self,
        action: &[f64],
        obs: Option<Observation<'_>>,
    ) -> Result<&Estimate, FilterError> {
        // The free-motion reference keeps every step's command, initialised or not.
        if let Some(f) = self.free_motion.as_mut() {
            if action.iter().all(|v| v.is_finite()) {
                f.history.push(action);
            }
        }
        // The sensor sees the step's action unless the caller gave it another.
        let obs = obs.map(|o| {
            if o.action.is_empty() {
                o.with_action(action)
            } else {
                o
            }
        });
        if self.state == FilterState::Uninitialised {
            return match obs {
                Some(o) if self.config.init_from_observation => {
                    self.initialise_from_observation(&o)
                }
                _ => Err(FilterError::NotInitialised),
            };
        }
        if self.config.mode == FilterMode::SensorOnly {
            return self.sensor_only_step(obs);
        }
        let obs = obs.filter(|_| self.config.mode != FilterMode::OpenLoop);
        check_finite("action", action)?;
        let (kind, info) = if self.config.mode == FilterMode::Dekf {
            self.ekf_predict_correct(action, obs)?
        } else {
            self.ensemble_predict_correct(action, obs)?
        };
        self.finish_step(kind, info)
    }

    /// Counts the step and fills the prior statistics xhat_{t|t-1} from the ensemble.
    fn count_prior(&mut self) -> Result<(), FilterError> {
        self.est.step += 1;
        self.fill_physical()
            .inspect_err(|_| self.state = FilterState::Uninitialised)?;
        self.est.prior_mean.copy_from(&self.est.mean);
        Ok(())
    }

    /// Predict every member through the transition model, then (with an observation) inflate
    /// and correct them: the EnKF update, or for [`FilterMode::Dpf`] the particle update.
    fn ensemble_predict_correct(
        &mut self,
        action: &[f64],
        obs: Option<Observation<'_>>,
    ) -> Result<(StepKind, Option<UpdateInfo>), FilterError> {
        // Predict: X <- f(X, a, f_s), member by member inside the model.
        self.models
            .transition(&self.x, action, self.config.rate_hz, &mut self.x_next)
            .map_err(|source| model_err(ModelStage::Transition, source))?;
        let shape = self.x.shape();
        check_shape_only(ModelStage::Transition, &mut self.x_next, shape)?;
        std::mem::swap(&mut self.x, &mut self.x_next);
        if !all_finite(self.x.as_slice()) {
            self.state = FilterState::Uninitialised;
            return Err(FilterError::NonFiniteEnsemble { after: "predict" });
        }
        // Prior statistics xhat_{t|t-1}.
        self.count_prior()?;

        let Some(o) = obs else {
            return Ok((StepKind::Predicted, None));
        };
        // Inflation widens the prior the update sees (predict-only steps keep theirs).
        inflate(&mut self.x, self.inflation);
        let outcome = if self.config.mode == FilterMode::Dpf {
            self.particle_correct(&o)
        } else {
            self.correct(&o)
        };
        match outcome {
            Ok(i) => {
                if !all_finite(self.x.as_slice()) {
                    self.state = FilterState::Uninitialised;
                    return Err(FilterError::NonFiniteEnsemble { after: "update" });
                }
                self.last_rejection = None;
                Ok((StepKind::Updated, Some(i)))
            }
            Err(e) if e.dropped_the_ensemble() => {
                self.state = FilterState::Uninitialised;
                Err(e)
            }
            Err(e) => {
                self.last_rejection = Some(e);
                Ok((StepKind::Rejected, None))
            }
        }
    }

    /// After a predict (and update): the estimate's statistics, the spread check, the virtual
    /// force and the contact score.
    fn finish_step(
        &mut self,
        kind: StepKind,
        info: Option<UpdateInfo>,
    ) -> Result<&Estimate, FilterError> {
        self.est.kind = kind;
        self.est.update = info;
        if kind == StepKind::Updated {
            self.fill_physical()
                .inspect_err(|_| self.state = FilterState::Uninitialised)?;
        }
        let status = check_spread(
            &self.est.model_spread,
            self.config.min_spread,
            self.config.max_spread,
        );
        if !status.is_healthy() {
            self.state = FilterState::Uninitialised;
            return Err(FilterError::SpreadOutOfBounds {
                after: if kind == StepKind::Updated {
                    "update"
                } else {
                    "predict"
                },
                status,
            });
        }
        if kind == StepKind::Updated {
            self.fill_virtual_force();
        } else {
            self.est.residual.fill(0.0);
            self.est.virtual_force = 0.0;
        }
        if self.free_motion.is_some() {
            self.fill_free_motion_score();
        } else if kind == StepKind::Updated {
            self.fill_contact_score();
        }
        self.est.contact = self.est.contact_score > self.contact_threshold;
        Ok(&self.est)
    }

    /// [`FilterMode::SensorOnly`]: X = s(y), the E stochastic sensor outputs; no observation
    /// leaves the last ensemble standing.
    fn sensor_only_step(&mut self, obs: Option<Observation<'_>>) -> Result<&Estimate, FilterError> {
        let Some(o) = obs else {
            self.est.kind = StepKind::Predicted;
            self.est.update = None;
            return Ok(&self.est);
        };
        let outcome = check_finite("observation", o.values).and_then(|_| self.run_sensor(&o));
        if let Err(e) = outcome {
            self.est.kind = StepKind::Rejected;
            self.last_rejection = Some(e);
            return Ok(&self.est);
        }
        self.est.step += 1;
        self.x.copy_from(&self.y);
        self.fill_physical()
            .inspect_err(|_| self.state = FilterState::Uninitialised)?;
        self.est.prior_mean.copy_from(&self.est.mean);
        self.est.kind = StepKind::Updated;
        self.est.update = None;
        self.est.residual.fill(0.0);
        self.est.virtual_force = 0.0;
        self.est.contact = false;
        self.last_rejection = None;
        Ok(&self.est)
    }

    /// Observation path: the models on the members and the observation, then the in-place
    /// EnKF update.
    fn correct(&mut self, obs: &Observation<'_>) -> Result<UpdateInfo, FilterError> {
        self.observe_members(obs)?;
        self.ws
            .update_in_place(&mut self.x, &self.hx, &self.y, &self.r)
    }

    /// HX = h(X), Y~ = s(y), r = r(features): what an ensemble update (EnKF or particles) reads.
    fn observe_members(&mut self, obs: &Observation<'_>) -> Result<(), FilterError> {
        check_finite("observation", obs.values)?;
        let (o, e) = (self.config.obs_dim, self.config.ensemble_size);
        self.models
            .observation(&self.x, &mut self.hx)
            .map_err(|source| model_err(ModelStage::Observation, source))?;
        check_output(ModelStage::Observation, &mut self.hx, (o, e))?;
        self.run_sensor(obs)?;
        self.run_noise()
    }

    /// R = diag(r) from the noise model on the sensor's features, times `noise_scale`.
    fn run_noise(&mut self) -> Result<(), FilterError> {
        self.models
            .noise(&self.features, &self.y, &mut self.r)
            .map_err(|source| model_err(ModelStage::Noise, source))?;
        check_output_vec(ModelStage::Noise, &mut self.r, self.config.obs_dim)?;
        if self.config.noise_scale != 1.0 {
            self.r *= self.config.noise_scale;
        }
        check_noise(&self.r)
    }

    fn run_sensor(&mut self, obs: &Observation<'_>) -> Result<(), FilterError> {
        let e = self.config.ensemble_size;
        let f = self.features.nrows();
        self.models
            .sensor(obs, &mut self.y, &mut self.features)
            .map_err(|source| model_err(ModelStage::Sensor, source))?;
        check_output(ModelStage::Sensor, &mut self.y, (self.config.obs_dim, e))?;
        check_output(ModelStage::Sensor, &mut self.features, (f, e))
    }

    /// The authors' start: the mean sensor output is taken as the state.
    fn initialise_from_observation(
        &mut self,
        obs: &Observation<'_>,
    ) -> Result<&Estimate, FilterError> {
        let (s, o) = (self.config.state_dim, self.config.obs_dim);
        if s != o {
            return Err(FilterError::CannotInitialiseFromObservation {
                state_dim: s,
                obs_dim: o,
            });
        }
        check_finite("observation", obs.values)?;
        self.run_sensor(obs)?;
        row_means(&self.y, &mut self.scratch_o);
        self.scratch_s.copy_from(&self.scratch_o);
        self.initialise_from_scratch_model()
    }

    /// `scratch_s` holds a physical state: convert to model units, then draw.
    fn initialise_from_scratch_physical(&mut self) -> Result<&Estimate, FilterError> {
        let n = &self.config.normalisation;
        for i in 0..self.config.state_dim {
            self.scratch_s[i] = n.to_model(i, self.scratch_s[i]);
        }
        self.initialise_from_scratch_model()
    }

    /// `scratch_s` holds a model-unit state: draw the members around it, fill the estimate.
    fn initialise_from_scratch_model(&mut self) -> Result<&Estimate, FilterError> {
        self.state = FilterState::Uninitialised;
        draw_members(
            &mut self.rng,
            &self.scratch_s,
            &self.config.initial_spread,
            &mut self.x,
        );
        self.finish_initialisation()
    }

    /// `self.x` holds freshly drawn members (model units): check them, fill the estimate.
    fn finish_initialisation(&mut self) -> Result<&Estimate, FilterError> {
        if !all_finite(self.x.as_slice()) {
            return Err(FilterError::NonFiniteEnsemble {
                after: "initialisation",
            });
        }
        self.fill_physical()?;
        self.est.prior_mean.copy_from(&self.est.mean);
        self.est.kind = StepKind::Initialised;
        self.est.step = 0;
        self.est.update = None;
        self.est.residual.fill(0.0);
        self.est.virtual_force = 0.0;
        self.contact.reset();
        self.est.contact_score = 0.0;
        self.est.contact = false;
        self.last_rejection = None;
        self.state = FilterState::Running;
        Ok(&self.est)
    }

    /// Physical members, mean, covariances and model-unit spread from `self.x`.
    fn fill_physical(&mut self) -> Result<(), FilterError> {
        let (s, e) = (self.config.state_dim, self.config.ensemble_size);
        let n = &self.config.normalisation;
        let members = &mut self.est.members;
        for j in 0..e {
            for i in 0..s {
                members[(i, j)] = n.to_physical(i, self.x[(i, j)]);
            }
            let q = column_quaternion(members, QUATERNION_ROW, j);
            let u = normalise_quaternion(q).ok_or(FilterError::DegenerateQuaternion {
                what: "ensemble member",
                norm: q.iter().map(|v| v * v).sum::<f64>().sqrt(),
            })?;
            for (k, v) in u.iter().enumerate() {
                members[(QUATERNION_ROW + k, j)] = *v;
            }
        }
        // q_mean: hemisphere-aligned average, renormalised (members flipped onto its side).
        let q_mean = average_quaternions(members, QUATERNION_ROW)?;
        // Sample covariance about the arithmetic mean of the aligned members.
        row_means(members, &mut self.scratch_s);
        covariance_into(members, &self.scratch_s, &mut self.est.covariance);
        self.est.mean.copy_from(&self.scratch_s);
        for (k, v) in q_mean.iter().enumerate() {
            self.est.mean[QUATERNION_ROW + k] = *v;
        }
        let p = POSITION_ROWS.start;
        let p_mean = [self.est.mean[p], self.est.mean[p + 1], self.est.mean[p + 2]];
        self.est.pose_covariance = pose_covariance(members, p, QUATERNION_ROW, p_mean, q_mean);
        row_std(&self.x, &mut self.est.model_spread);
        Ok(())
    }

    /// residual = xbar_{t|t} - xhat_{t|t-1}; delta = ||residual||_p (positions scaled).
    fn fill_virtual_force(&mut self) {
        let est = &mut self.est;
        let q = QUATERNION_ROW;
        let dot: f64 = (q..q + 4).map(|i| est.mean[i] * est.prior_mean[i]).sum();
        let sign = if dot < 0.0 { -1.0 } else { 1.0 };
        for i in 0..est.mean.len() {
            let prior = if (q..q + 4).contains(&i) {
                sign * est.prior_mean[i]
            } else {
                est.prior_mean[i]
            };
            est.residual[i] = est.mean[i] - prior;
        }
        est.virtual_force = scaled_minkowski_norm(
            est.residual.as_slice(),
            POSITION_ROWS,
            self.config.position_scale,
            self.config.virtual_force_p,
        );
    }

    /// The contact score from the gap between the estimate and where the commands alone put the
    /// tip: `nu = xbar[0..3] - g(a(t - lags))`, `S = diag(sigma_g^2)` (model units; sigma_g the
    /// model's per-step std when it gives one, else its `residual_std`), every step. A failed
    /// free-motion call holds the score.
    fn fill_free_motion_score(&mut self) {
        let Some(f) = self.free_motion.as_mut() else {
            return;
        };
        if !f.history.lagged_into(&mut f.lagged) {
            return;
        }
        let mut g = [0.0; 3];
        let mut sigma_g = f.residual_std;
        if self
            .models
            .free_motion(&f.lagged, &mut g, &mut sigma_g)
            .is_err()
        {
            return;
        }
        if !sigma_g.iter().all(|s| s.is_finite() && *s > 0.0) {
            // A per-step std that is no std: the constant one.
            sigma_g = f.residual_std;
        }
        let e = self.x.ncols() as f64;
        // nu = xbar - g on the position rows (model units)
        let nu = Vector3::from_fn(|i, _| self.x.row(i).sum() / e - g[i]);
        let s_pp = Matrix3::from_diagonal(&Vector3::from_fn(|i, _| sigma_g[i].powi(2)));
        self.est.contact_score = self.contact.update(&nu, &s_pp);
    }

    /// The contact score from the last update's mean position innovation and S's position block.
    fn fill_contact_score(&mut self) {
        if self.config.obs_dim < 3 {
            return;
        }
        let innovations = self.ws.innovations();
        let s = self.ws.innovation_covariance();
        let e = innovations.ncols() as f64;
        // nu = mean_j (Y~ - HX)[0..3, j]
        let nu = Vector3::from_fn(|i, _| innovations.row(i).sum() / e);
        let s_pp = Matrix3::from_fn(|i, j| s[(i, j)]);
        self.est.contact_score = self.contact.update(&nu, &s_pp);
    }
}

const _: () = assert!(POSE_DIM == QUATERNION_ROW + 4);

/// Multiplicative inflation in place: X <- xbar + lambda (X - xbar), row by row (S x E, no
/// allocation).
fn inflate(x: &mut DMatrix<f64>, lambda: f64) {
    if lambda == 1.0 {
        return;
    }
    let e = x.ncols() as f64;
    for mut row in x.row_iter_mut() {
        let xbar = row.sum() / e; // the row's ensemble mean
        for v in row.iter_mut() {
            *v = xbar + lambda * (*v - xbar);
        }
    }
}

fn model_err(stage: ModelStage, source: ModelError) -> FilterError {
    FilterError::Model { stage, source }
}

/// Like [`check_output`] without the finiteness check (the caller checks the ensemble itself).
fn check_shape_only(
    stage: ModelStage,
    m: &mut DMatrix<f64>,
    expected: (usize, usize),
) -> Result<(), FilterError> {
    if m.shape() != expected {
        let got = m.shape();
        *m = DMatrix::zeros(expected.0, expected.1);
        return Err(FilterError::ModelOutputShape {
            stage,
            expected,
            got,
        });
    }
    Ok(())
}

/// Check a model's output buffer; a buffer the model resized is put back to its shape (this
/// allocates, on the error path only) so that the next step can run.
fn check_output(
    stage: ModelStage,
    m: &mut DMatrix<f64>,
    expected: (usize, usize),
) -> Result<(), FilterError> {
    check_shape_only(stage, m, expected)?;
    if !all_finite(m.as_slice()) {
        return Err(FilterError::NonFiniteModelOutput { stage });
    }
    Ok(())
}

fn check_output_vec(
    stage: ModelStage,
    v: &mut DVector<f64>,
    len: usize,
) -> Result<(), FilterError> {
    if v.len() != len {
        let got = (v.len(), 1);
        *v = DVector::zeros(len);
        return Err(FilterError::ModelOutputShape {
            stage,
            expected: (len, 1),
            got,
        });
    }
    if !all_finite(v.as_slice()) {
        return Err(FilterError::NonFiniteModelOutput { stage });
    }
    Ok(())
}
