//! The contact score: how far the estimate sits from where the arm would be without contact, in
//! units of the spread expected without contact, smoothed over a short window.
//!
//! Each scored step gives a position gap `nu` and its covariance without contact `S_pp`, and
//! the normalised gap squared `d2 = nu^T S_pp^-1 nu` (3 degrees of freedom). An exponential
//! window of time constant `tau` smooths it, `m <- m + alpha (d2 - m)` with
//! `alpha = 1 - exp(-1 / (f_s tau))`, and the score is `sqrt(m / 3)`: about 1 in free motion,
//! large while a push holds the arm where the pressures alone do not put it. The filter gives it
//! one of two gaps:
//! - with a free-motion model g_phi (the tip position the recent pressure commands alone give):
//!   `nu = xbar - g(a(t - lags))` on the position rows, `S_pp = diag(sigma_g^2)` (its error std in
//!   free motion), every step. A push holds the arm away from g for as long as it acts.
//! - without one: the update's mean innovation `nu = mean(Y~ - HX)[0..3]` and the position block
//!   of the innovation covariance (ensemble spread of HX plus the learned R); only updates score,
//!   and since the ensemble follows the observations, mostly a push's onset shows.

use nalgebra::{Matrix3, Vector3};

/// Degrees of freedom of the position innovation.
const POSITION_DOF: f64 = 3.0;

/// alpha = 1 - exp(-1 / (f_s tau)), the weight of a new value (1 without smoothing).
fn smoothing_weight(rate_hz: f64, tau_s: f64) -> f64 {
    if tau_s > 0.0 && rate_hz > 0.0 {
        1.0 - (-1.0 / (rate_hz * tau_s)).exp()
    } else {
        1.0
    }
}

/// The smoothed normalised innovation of the position rows. Sans-io, allocation-free.
#[derive(Debug, Clone, PartialEq)]
pub struct ContactScore {
    /// Smoothing weight of a new value, `1 - exp(-1 / (f_s tau))`.
    alpha: f64,
    /// Smoothed d2 (`None` before the first update).
    mean_d2: Option<f64>,
}

impl ContactScore {
    /// A score for a filter stepping at `rate_hz`, smoothed with time constant `tau_s` seconds
    /// (`tau_s = 0`: no smoothing).
    pub fn new(rate_hz: f64, tau_s: f64) -> Self {
        Self {
            alpha: smoothing_weight(rate_hz, tau_s),
            mean_d2: None,
        }
    }

    /// Keep the history, smooth at a new rate from now on.
    pub fn set_rate(&mut self, rate_hz: f64, tau_s: f64) {
        self.alpha = smoothing_weight(rate_hz, tau_s);
    }

    /// Forget the history (a reset or a re-initialised ensemble).
    pub fn reset(&mut self) {
        self.mean_d2 = None;
    }

    /// The current score (0 before the first update).
    pub fn value(&self) -> f64 {
        self.mean_d2.map_or(0.0, |m| (m / POSITION_DOF).sqrt())
    }

    /// Take one update's mean position innovation `nu` and innovation covariance block `s_pp`
    /// (model units); returns the new score. A singular or non-finite `s_pp` leaves the score
    /// as it was.
    pub fn update(&mut self, nu: &Vector3<f64>, s_pp: &Matrix3<f64>) -> f64 {
        // d2 = nu^T S_pp^-1 nu by Cholesky (S_pp is a covariance: symmetric positive definite)
        let Some(chol) = s_pp.cholesky() else {
            return self.value();
        };
        let d2 = nu.dot(&chol.solve(nu));
        if !d2.is_finite() {
            return self.value();
        }
        let m = match self.mean_d2 {
            None => d2,
            Some(m) => m + self.alpha * (d2 - m),
        };
        self.mean_d2 = Some(m);
        self.value()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_consistent_innovation_scores_about_one() {
        let mut c = ContactScore::new(30.0, 0.0);
        // nu of one standard deviation on every axis: d2 = 3, score 1.
        let s = Matrix3::from_diagonal(&Vector3::new(4.0, 1.0, 0.25));
        let v = c.update(&Vector3::new(2.0, -1.0, 0.5), &s);
        assert!((v - 1.0).abs() < 1e-12, "{v}");
    }

    #[test]
    fn smoothing_follows_the_time_constant() {
        let (rate, tau) = (10.0, 0.5);
        let mut c = ContactScore::new(rate, tau);
        let s = Matrix3::identity();
        c.update(&Vector3::zeros(), &s);
        // A step to d2 = 3 (score 1): after tau seconds the smoothed d2 is 1 - 1/e of it.
        let steps = (rate * tau) as usize;
        let mut v = 0.0;
        for _ in 0..steps {
            v = c.update(&Vector3::new(1.0, 1.0, 1.0), &s);
        }
        let expected = (1.0 - (-1.0f64).exp()).sqrt();
        assert!((v - expected).abs() < 1e-12, "{v} vs {expected}");
    }

    #[test]
    fn a_singular_covariance_leaves_the_score() {
        let mut c = ContactScore::new(30.0, 0.3);
        let before = c.update(&Vector3::new(1.0, 0.0, 0.0), &Matrix3::identity());
        let after = c.update(&Vector3::new(9.0, 0.0, 0.0), &Matrix3::zeros());
        assert_eq!(before, after);
        c.reset();
        assert_eq!(c.value(), 0.0);
    }
}
