//! The dEKF and DPF steps of [`DenkfFilter`]: the paper's baselines on the same learned modules.
//! Their algebra is in `filter::ekf` and `filter::particle`; this is the driving of the models.

use super::{check_output, check_shape_only, model_err, DenkfFilter};
use crate::filter::denkf::FilterState;
use crate::filter::error::{FilterError, ModelStage};
use crate::filter::estimate::StepKind;
use crate::filter::models::{Models, Observation};
use crate::filter::particle::LOST_TRACK_NIS_PER_DIM;
use crate::filter::stats::row_means;
use crate::filter::update::{check_finite, UpdateInfo};

impl<M: Models> DenkfFilter<M> {
    /// [`crate::filter::FilterMode::Dekf`]: (mu, P) from the members (the last step's sigma
    /// points), Q from the stochastic transition at mu, F and mu- from the deterministic one,
    /// then (with an observation) the inflated Kalman update with H from the deterministic
    /// observation model, y the sensor's mean output and R the noise model's. The members are
    /// the sigma points of the result.
    pub(super) fn ekf_predict_correct(
        &mut self,
        action: &[f64],
        obs: Option<Observation<'_>>,
    ) -> Result<(StepKind, Option<UpdateInfo>), FilterError> {
        let rate = self.config.rate_hz;
        let shape = self.x.shape();
        let ekf = self
            .ekf
            .as_mut()
            .expect("the dEKF's buffers exist in dekf mode");
        ekf.moments_from(&self.x);
        let transition = |e| model_err(ModelStage::Transition, e);
        // Q: the stochastic transition from E copies of mu.
        self.models.set_deterministic(false).map_err(transition)?;
        ekf.fill_probe_at_mean();
        self.models
            .transition(&ekf.probe, action, rate, &mut ekf.probe_out)
            .map_err(transition)?;
        check_shape_only(ModelStage::Transition, &mut ekf.probe_out, shape)?;
        ekf.process_noise_from_samples();
        // F and mu- = f(mu): the deterministic transition on the probes.
        self.models.set_deterministic(true).map_err(transition)?;
        ekf.fill_probe();
        self.models
            .transition(&ekf.probe, action, rate, &mut ekf.probe_out)
            .map_err(transition)?;
        check_shape_only(ModelStage::Transition, &mut ekf.probe_out, shape)?;
        ekf.transition_jacobian();
        ekf.predict_covariance();
        // Prior statistics xhat_{t|t-1}: the sigma points of (mu-, P-).
        ekf.sigma_points_into(&mut self.x).inspect_err(|_| {
            self.state = FilterState::Uninitialised;
        })?;
        self.count_prior()?;

        let Some(o) = obs else {
            return Ok((StepKind::Predicted, None));
        };
        match self.ekf_correct(&o) {
            Ok(info) => {
                self.last_rejection = None;
                Ok((StepKind::Updated, Some(info)))
            }
            Err(e) => {
                // The prior's sigma points stand.
                self.last_rejection = Some(e);
                Ok((StepKind::Rejected, None))
            }
        }
    }

    /// The dEKF's update: P- inflated, H and h(mu-) probed, y and R from the sensor and noise
    /// models, the Kalman update, the posterior's sigma points into the members. On `Err` the
    /// members are the prior's.
    fn ekf_correct(&mut self, obs: &Observation<'_>) -> Result<UpdateInfo, FilterError> {
        check_finite("observation", obs.values)?;
        let (o, e) = (self.config.obs_dim, self.config.ensemble_size);
        let ekf = self
            .ekf
            .as_mut()
            .expect("the dEKF's buffers exist in dekf mode");
        ekf.fill_probe();
        self.models
            .observation(&ekf.probe, &mut ekf.probe_obs)
            .map_err(|source| model_err(ModelStage::Observation, source))?;
        check_output(ModelStage::Observation, &mut ekf.probe_obs, (o, e))?;
        ekf.observation_jacobian();
        self.run_sensor(obs)?;
        self.run_noise()?;
        // y: the sensor's mean output (one column each when the sensor is deterministic).
        row_means(&self.y, &mut self.scratch_o);
        let ekf = self
            .ekf
            .as_mut()
            .expect("the dEKF's buffers exist in dekf mode");
        ekf.inflate(self.inflation);
        let info = ekf.update(&self.scratch_o, &self.r)?;
        ekf.sigma_points_into(&mut self.x)?;
        Ok(info)
    }

    /// The DPF's update: h(X), y and R as the EnKF's, then the particles weighed by the
    /// likelihood of y, resampled and regularised ([`crate::filter::ParticleWorkspace`]).
    pub(super) fn particle_correct(
        &mut self,
        obs: &Observation<'_>,
    ) -> Result<UpdateInfo, FilterError> {
        self.observe_members(obs)?;
        row_means(&self.y, &mut self.scratch_o);
        let particles = self
            .particles
            .as_mut()
            .expect("the particle buffers exist in dpf mode");
        let info = particles.update_into(
            &mut self.rng,
            &self.x,
            &self.hx,
            &self.scratch_o,
            &self.r,
            &mut self.x_next,
        )?;
        std::mem::swap(&mut self.x, &mut self.x_next);
        if info.best_nis_per_dim > LOST_TRACK_NIS_PER_DIM {
            return Err(FilterError::LostTrack {
                nis_per_dim: info.best_nis_per_dim,
            });
        }
        Ok(info.kernel)
    }
}
