//! The extended Kalman filter's algebra (the dEKF baseline), allocation-free over fixed sizes.
//!
//! The learned modules are batched over E columns, so a Jacobian costs one call: the columns
//! are the mean and its central-difference probes, `mu +- eps e_i` (needs E >= 2S + 1):
//!
//! ```text
//! J[:, i]  = (g(mu + eps e_i) - g(mu - eps e_i)) / (2 eps)      F = df/dx, H = dh/dx
//! P-       = lambda^2 (F P F^T + Q)                             predicted covariance (S x S)
//! S        = H P- H^T + R                                       innovation covariance (O x O)
//! K        = P- H^T S^-1                                        Kalman gain (S x O)
//! mu       = mu- + K (y - h(mu-))                               y: the sensor's mean output
//! P        = (I - K H) P- (I - K H)^T + K R K^T                 Joseph form (stays symmetric)
//! ```
//!
//! Q is the covariance of the stochastic transition's outputs from E copies of the mean: the
//! same learned process noise (dropout and the calibrated sigma) the DEnKF's ensemble carries.
//! The state (mu, P) is handed to the rest of the filter as E sigma points whose sample mean
//! and covariance are exactly mu and P ([`EkfWorkspace::sigma_points_into`]).

use nalgebra::{DMatrix, DVector};

use crate::filter::error::{FilterError, ModelStage};
use crate::filter::models::Models;
use crate::filter::stats::{covariance_into, row_means};
use crate::filter::update::{
    all_finite, cholesky_with_jitter, solve_lower, solve_lower_transposed, UpdateInfo,
};

/// Central-difference step of the Jacobians, in model (normalised) units: large against the
/// modules' f32 rounding (1e-7 relative), small against their curvature.
pub const JACOBIAN_STEP: f64 = 1e-3;

/// Preallocated buffers of the EKF for S state dims, O observation dims and E batch columns.
#[derive(Debug, Clone)]
pub struct EkfWorkspace {
    state_dim: usize,
    obs_dim: usize,
    /// mu, the mean (model units), S.
    pub(crate) mu: DVector<f64>,
    /// P, the covariance (model units), S x S.
    pub(crate) p: DMatrix<f64>,
    /// F = df/dx at mu, S x S.
    f: DMatrix<f64>,
    /// Q, the process noise, S x S.
    q: DMatrix<f64>,
    /// H = dh/dx at mu-, O x S.
    h: DMatrix<f64>,
    /// h(mu-), O.
    h_mu: DVector<f64>,
    /// S x S scratch (F P, then (I - K H) P-).
    tmp: DMatrix<f64>,
    /// H P-, O x S.
    hp: DMatrix<f64>,
    /// S = H P- H^T + R, O x O.
    s_cov: DMatrix<f64>,
    /// Lower Cholesky factor of S (O x O) or of P (S x S, for the sigma points).
    chol_o: DMatrix<f64>,
    chol_s: DMatrix<f64>,
    /// K^T, O x S.
    gain_t: DMatrix<f64>,
    /// I - K H, S x S.
    ikh: DMatrix<f64>,
    /// The batch the modules are probed with, and their outputs: S x E and O x E.
    pub(crate) probe: DMatrix<f64>,
    pub(crate) probe_out: DMatrix<f64>,
    pub(crate) probe_obs: DMatrix<f64>,
    /// A mean of length S (Q's sample mean).
    scratch: DVector<f64>,
}

impl EkfWorkspace {
    /// Buffers for S state dims, O observation dims and E >= 2S + 1 batch columns.
    pub fn new(
        state_dim: usize,
        obs_dim: usize,
        ensemble_size: usize,
    ) -> Result<Self, FilterError> {
        if ensemble_size < 2 * state_dim + 1 {
            return Err(FilterError::InvalidConfig {
                field: "ensemble_size",
                reason: format!(
                    "the dEKF probes its Jacobians in one batch: needs E >= 2S + 1 = {}, got {}",
                    2 * state_dim + 1,
                    ensemble_size
                ),
            });
        }
        let (s, o, e) = (state_dim, obs_dim, ensemble_size);
        Ok(Self {
            state_dim: s,
            obs_dim: o,
            mu: DVector::zeros(s),
            p: DMatrix::zeros(s, s),
            f: DMatrix::zeros(s, s),
            q: DMatrix::zeros(s, s),
            h: DMatrix::zeros(o, s),
            h_mu: DVector::zeros(o),
            tmp: DMatrix::zeros(s, s),
            hp: DMatrix::zeros(o, s),
            s_cov: DMatrix::zeros(o, o),
            chol_o: DMatrix::zeros(o, o),
            chol_s: DMatrix::zeros(s, s),
            gain_t: DMatrix::zeros(o, s),
            ikh: DMatrix::zeros(s, s),
            probe: DMatrix::zeros(s, e),
            probe_out: DMatrix::zeros(s, e),
            probe_obs: DMatrix::zeros(o, e),
            scratch: DVector::zeros(s),
        })
    }

    /// mu, P <- the sample mean and covariance of the members `x` (S x E).
    pub fn moments_from(&mut self, x: &DMatrix<f64>) {
        row_means(x, &mut self.mu);
        covariance_into(x, &self.mu, &mut self.p);
    }

    /// The probe batch around mu: column 0 is mu, 1..=S are `mu + eps e_i`, S+1..=2S are
    /// `mu - eps e_i`, the rest mu.
    pub fn fill_probe(&mut self) {
        let s = self.state_dim;
        for j in 0..self.probe.ncols() {
            for i in 0..s {
                self.probe[(i, j)] = self.mu[i];
            }
        }
        for i in 0..s {
            self.probe[(i, 1 + i)] += JACOBIAN_STEP;
            self.probe[(i, 1 + s + i)] -= JACOBIAN_STEP;
        }
    }

    /// Every probe column at mu (the batch the stochastic transition samples Q from).
    pub fn fill_probe_at_mean(&mut self) {
        for j in 0..self.probe.ncols() {
            for i in 0..self.state_dim {
                self.probe[(i, j)] = self.mu[i];
            }
        }
    }

    /// F from the transition's outputs on the probe batch (`probe_out`), and mu <- f(mu).
    pub fn transition_jacobian(&mut self) {
        central_differences(&self.probe_out, self.state_dim, &mut self.f);
        for i in 0..self.state_dim {
            self.mu[i] = self.probe_out[(i, 0)];
        }
    }

    /// Q <- the sample covariance of the stochastic transition's outputs (`probe_out`, every
    /// column from mu).
    pub fn process_noise_from_samples(&mut self) {
        row_means(&self.probe_out, &mut self.scratch);
        covariance_into(&self.probe_out, &self.scratch, &mut self.q);
    }

    /// P <- F P F^T + Q.
    pub fn predict_covariance(&mut self) {
        // tmp = F P; P = tmp F^T + Q
        mul_into(&self.f, &self.p, &mut self.tmp);
        mul_transposed_into(&self.tmp, &self.f, &mut self.p);
        self.p += &self.q;
        symmetrise(&mut self.p);
    }

    /// P <- lambda^2 P (the DEnKF's multiplicative inflation of the anomalies by lambda).
    pub fn inflate(&mut self, lambda: f64) {
        if lambda != 1.0 {
            self.p *= lambda * lambda;
        }
    }

    /// H and h(mu-) from the observation model's outputs on the probe batch (`probe_obs`).
    pub fn observation_jacobian(&mut self) {
        central_differences(&self.probe_obs, self.state_dim, &mut self.h);
        for p in 0..self.obs_dim {
            self.h_mu[p] = self.probe_obs[(p, 0)];
        }
    }

    /// The Kalman update with the observation `y` (O) and R = diag(`r`): mu and P in place.
    /// On `Err` (S not positive definite at any jitter) mu and P are unchanged.
    pub fn update(
        &mut self,
        y: &DVector<f64>,
        r: &DVector<f64>,
    ) -> Result<UpdateInfo, FilterError> {
        let (s, o) = (self.state_dim, self.obs_dim);
        // HP = H P-; S = HP H^T + R
        mul_into(&self.h, &self.p, &mut self.hp);
        mul_transposed_into(&self.hp, &self.h, &mut self.s_cov);
        for k in 0..o {
            self.s_cov[(k, k)] += r[k];
        }
        symmetrise(&mut self.s_cov);
        let info = cholesky_with_jitter(&self.s_cov, &mut self.chol_o)?;
        // K^T = S^-1 H P- (P- symmetric): two triangular solves per column
        self.gain_t.copy_from(&self.hp);
        for col in 0..s {
            solve_lower(&self.chol_o, &mut self.gain_t, col);
            solve_lower_transposed(&self.chol_o, &mut self.gain_t, col);
        }
        // mu += K (y - h(mu-))
        for i in 0..s {
            let mut acc = 0.0;
            for k in 0..o {
                acc += self.gain_t[(k, i)] * (y[k] - self.h_mu[k]);
            }
            self.mu[i] += acc;
        }
        // I - K H
        for i in 0..s {
            for j in 0..s {
                let mut kh = 0.0;
                for k in 0..o {
                    kh += self.gain_t[(k, i)] * self.h[(k, j)];
                }
                self.ikh[(i, j)] = if i == j { 1.0 - kh } else { -kh };
            }
        }
        // P = (I - K H) P- (I - K H)^T + K R K^T
        mul_into(&self.ikh, &self.p, &mut self.tmp);
        mul_transposed_into(&self.tmp, &self.ikh, &mut self.p);
        for a in 0..s {
            for b in 0..s {
                let mut acc = 0.0;
                for k in 0..o {
                    acc += self.gain_t[(k, a)] * r[k] * self.gain_t[(k, b)];
                }
                self.p[(a, b)] += acc;
            }
        }
        symmetrise(&mut self.p);
        Ok(info)
    }

    /// `x` (S x E) <- mu +- sqrt((E - 1) / 2) L e_i (L L^T = P) in columns 0..2S, mu in the
    /// rest: their sample mean is mu and their sample covariance P, exactly.
    pub fn sigma_points_into(&mut self, x: &mut DMatrix<f64>) -> Result<UpdateInfo, FilterError> {
        if !all_finite(self.mu.as_slice()) || !all_finite(self.p.as_slice()) {
            return Err(FilterError::NonFiniteEnsemble { after: "EKF step" });
        }
        let info = cholesky_with_jitter(&self.p, &mut self.chol_s)?;
        let s = self.state_dim;
        let c = ((x.ncols() as f64 - 1.0) / 2.0).sqrt();
        for j in 0..x.ncols() {
            for i in 0..s {
                x[(i, j)] = self.mu[i];
            }
        }
        for k in 0..s {
            for i in 0..s {
                let d = c * self.chol_s[(i, k)];
                x[(i, 1 + k)] += d;
                x[(i, 1 + s + k)] -= d;
            }
        }
        Ok(info)
    }

    /// F (S x S) of the last prediction.
    pub fn transition_jacobian_matrix(&self) -> &DMatrix<f64> {
        &self.f
    }

    /// H (O x S) of the last update.
    pub fn observation_jacobian_matrix(&self) -> &DMatrix<f64> {
        &self.h
    }

    /// Q (S x S) of the last prediction.
    pub fn process_noise(&self) -> &DMatrix<f64> {
        &self.q
    }
}

/// F = df/dx and H = dh/dx of `models` at the state `x` (model units), by the dEKF's central
/// differences, one batch of `ensemble_size` columns each (the deterministic passes; the models
/// are left deterministic). For checks and tools: the filter keeps its own buffers.
pub fn module_jacobians<M: Models>(
    models: &mut M,
    x: &[f64],
    action: &[f64],
    rate_hz: f64,
    obs_dim: usize,
    ensemble_size: usize,
) -> Result<(DMatrix<f64>, DMatrix<f64>), FilterError> {
    let model = |stage| move |source| FilterError::Model { stage, source };
    let mut ws = EkfWorkspace::new(x.len(), obs_dim, ensemble_size)?;
    ws.mu.copy_from_slice(x);
    models
        .set_deterministic(true)
        .map_err(model(ModelStage::Transition))?;
    ws.fill_probe();
    models
        .observation(&ws.probe, &mut ws.probe_obs)
        .map_err(model(ModelStage::Observation))?;
    ws.observation_jacobian();
    models
        .transition(&ws.probe, action, rate_hz, &mut ws.probe_out)
        .map_err(model(ModelStage::Transition))?;
    ws.transition_jacobian();
    Ok((ws.f, ws.h))
}

/// `jac[:, i] = (out[:, 1 + i] - out[:, 1 + S + i]) / (2 eps)` for the probe layout of
/// [`EkfWorkspace::fill_probe`].
fn central_differences(out: &DMatrix<f64>, state_dim: usize, jac: &mut DMatrix<f64>) {
    let c = 0.5 / JACOBIAN_STEP;
    for i in 0..state_dim {
        for r in 0..jac.nrows() {
            jac[(r, i)] = c * (out[(r, 1 + i)] - out[(r, 1 + state_dim + i)]);
        }
    }
}

/// out <- a b (loops: nalgebra's `gemm` packs through a heap buffer at these sizes).
fn mul_into(a: &DMatrix<f64>, b: &DMatrix<f64>, out: &mut DMatrix<f64>) {
    for j in 0..b.ncols() {
        for i in 0..a.nrows() {
            let mut acc = 0.0;
            for k in 0..a.ncols() {
                acc += a[(i, k)] * b[(k, j)];
            }
            out[(i, j)] = acc;
        }
    }
}

/// out <- a b^T (no allocation).
fn mul_transposed_into(a: &DMatrix<f64>, b: &DMatrix<f64>, out: &mut DMatrix<f64>) {
    for i in 0..a.nrows() {
        for j in 0..b.nrows() {
            let mut acc = 0.0;
            for k in 0..a.ncols() {
                acc += a[(i, k)] * b[(j, k)];
            }
            out[(i, j)] = acc;
        }
    }
}

/// m <- (m + m^T) / 2 (square m), against rounding drift.
fn symmetrise(m: &mut DMatrix<f64>) {
    let n = m.nrows();
    for a in 0..n {
        for b in (a + 1)..n {
            let v = 0.5 * (m[(a, b)] + m[(b, a)]);
            m[(a, b)] = v;
            m[(b, a)] = v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn workspace(s: usize, o: usize) -> EkfWorkspace {
        EkfWorkspace::new(s, o, 2 * s + 3).unwrap()
    }

    #[test]
    fn needs_room_for_the_probe_batch() {
        assert!(EkfWorkspace::new(10, 10, 20).is_err());
        assert!(EkfWorkspace::new(10, 10, 21).is_ok());
    }

    #[test]
    fn central_differences_recover_a_linear_map_and_its_value() {
        let mut ws = workspace(3, 2);
        ws.mu = DVector::from_vec(vec![0.5, -1.0, 2.0]);
        ws.fill_probe();
        let a = DMatrix::from_row_slice(2, 3, &[1.0, 2.0, 0.0, -0.5, 0.0, 3.0]);
        ws.probe_obs = &a * &ws.probe;
        ws.observation_jacobian();
        assert!((&ws.h - &a).abs().max() < 1e-9);
        assert!((&ws.h_mu - &a * &ws.mu).abs().max() < 1e-12);
    }

    #[test]
    fn sigma_points_carry_mean_and_covariance_exactly() {
        let mut ws = workspace(3, 3);
        ws.mu = DVector::from_vec(vec![1.0, 2.0, 3.0]);
        ws.p = DMatrix::from_row_slice(3, 3, &[2.0, 0.3, 0.1, 0.3, 1.0, -0.2, 0.1, -0.2, 0.5]);
        let mut x = DMatrix::zeros(3, 9);
        ws.sigma_points_into(&mut x).unwrap();
        let (mu, p) = (ws.mu.clone(), ws.p.clone());
        ws.moments_from(&x);
        assert!((&ws.mu - mu).abs().max() < 1e-12);
        assert!((&ws.p - p).abs().max() < 1e-12);
    }

    #[test]
    fn update_matches_the_textbook_scalar_kalman_filter() {
        // One state, observed directly: K = P / (P + R), mu += K (y - mu), P = (1 - K) P.
        let mut ws = workspace(1, 1);
        ws.mu[0] = 1.0;
        ws.p[(0, 0)] = 4.0;
        ws.fill_probe();
        ws.probe_obs.copy_from(&ws.probe);
        ws.observation_jacobian();
        let y = DVector::from_vec(vec![3.0]);
        let r = DVector::from_vec(vec![1.0]);
        ws.update(&y, &r).unwrap();
        let k = 4.0 / 5.0;
        assert!((ws.mu[0] - (1.0 + k * 2.0)).abs() < 1e-12);
        assert!((ws.p[(0, 0)] - (1.0 - k) * 4.0).abs() < 1e-12);
    }

    #[test]
    fn prediction_propagates_the_covariance_through_the_jacobian() {
        // f(x) = A x: P- = A P A^T + Q.
        let mut ws = workspace(2, 2);
        ws.mu = DVector::from_vec(vec![0.2, -0.1]);
        ws.p = DMatrix::from_row_slice(2, 2, &[1.0, 0.2, 0.2, 0.5]);
        let a = DMatrix::from_row_slice(2, 2, &[1.0, 0.1, 0.0, 0.9]);
        ws.fill_probe();
        ws.probe_out = &a * &ws.probe;
        ws.transition_jacobian();
        let p0 = ws.p.clone();
        ws.q = DMatrix::from_diagonal(&DVector::from_vec(vec![0.01, 0.02]));
        ws.predict_covariance();
        let expected = &a * p0 * a.transpose() + &ws.q;
        assert!((&ws.p - expected).abs().max() < 1e-9);
        assert!((ws.mu[0] - (0.2 - 0.01)).abs() < 1e-12);
    }
}
