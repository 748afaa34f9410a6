//! The particle filter's measurement update (the DPF baseline), allocation-free over fixed sizes.
//!
//! The particles are the E members, predicted through the stochastic transition as the
//! DEnKF's are. The learned observation likelihood weighs them, and they are resampled at every
//! update so that the members stay equally weighted (the rest of the filter then reads them as
//! it reads an ensemble):
//!
//! ```text
//! log w_j  = -1/2 sum_k (y_k - h(x_j)_k)^2 / r_k        Gaussian likelihood, R = diag(r)
//! w_j      = exp(log w_j - max) / sum                   normalised weights
//! x_j     <- x_{a(j)}                                   systematic resampling (one uniform)
//! x_j     <- x_j + b L z_j,  L L^T = Cov_w(x) + V, z ~ N(0, I)   regularisation (Musso et al.)
//! V        = diag(v_i p_i / (v_i + p_i))                 p_i: the prior's variance, v_i = r_i
//! b        = (4 / (E (S + 2)))^(1 / (S + 4))            the Gaussian kernel's optimal bandwidth
//! ```
//!
//! Without the regularisation one heavy particle would be copied E times and the spread would
//! collapse to zero. With a sensor much sharper than the prior the weights degenerate, and so
//! does their weighted covariance: V, the per-axis variance a direct observation of variance r
//! leaves of the prior's, is the kernel's floor.

use nalgebra::{DMatrix, DVector};
use rand::Rng;
use rand_distr::StandardNormal;

use crate::filter::error::FilterError;
use crate::filter::update::{cholesky_with_jitter, UpdateInfo};

/// Above this normalised squared innovation per dimension for its best particle (every
/// particle 10 sigma from the sensor on average over the axes, where a tracking set has one
/// within about 1) the particle set has lost the track: the filter drops it and re-initialises
/// from the sensor. Without the check a set that lost the sensor at a large inflation ran off
/// to 10^14 mm and stayed there.
pub const LOST_TRACK_NIS_PER_DIM: f64 = 100.0;

/// What one particle update did, beside the factorisation of the kernel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ResampleInfo {
    /// The effective sample size `1 / sum w_j^2` before resampling (1..=E).
    pub effective_size: f64,
    /// The best particle's normalised squared innovation per observation dimension,
    /// `min_j sum_k (y_k - h(x_j)_k)^2 / r_k / O`: about 1 while the set tracks the sensor.
    pub best_nis_per_dim: f64,
    /// The Cholesky attempt of the kernel's covariance.
    pub kernel: UpdateInfo,
}

/// Preallocated buffers of the particle update for S state dims and E particles.
#[derive(Debug, Clone)]
pub struct ParticleWorkspace {
    /// Normalised weights, E.
    w: DVector<f64>,
    /// The weighted mean (S) and covariance (S x S) of the particles before resampling.
    mean: DVector<f64>,
    cov: DMatrix<f64>,
    chol: DMatrix<f64>,
    /// Ancestor of each resampled particle, E.
    ancestors: Vec<usize>,
    /// One N(0, I) draw, S.
    z: DVector<f64>,
    /// The kernel's bandwidth b.
    bandwidth: f64,
}

impl ParticleWorkspace {
    /// Buffers for S state dims and E >= 2 particles.
    pub fn new(state_dim: usize, particles: usize) -> Self {
        let (s, e) = (state_dim, particles);
        Self {
            w: DVector::zeros(e),
            mean: DVector::zeros(s),
            cov: DMatrix::zeros(s, s),
            chol: DMatrix::zeros(s, s),
            ancestors: vec![0; e],
            z: DVector::zeros(s),
            bandwidth: (4.0 / (e as f64 * (s as f64 + 2.0))).powf(1.0 / (s as f64 + 4.0)),
        }
    }

    /// The normalised weights of the last update.
    pub fn weights(&self) -> &DVector<f64> {
        &self.w
    }

    /// Weigh the particles `x` (S x E) by the likelihood of `y` (O) given `hx` = h(x) (O x E)
    /// and R = diag(`r`), resample them into `out` (S x E) and regularise. `x` is left as it
    /// was; on `Err` `out` is unspecified.
    pub fn update_into<R: Rng + ?Sized>(
        &mut self,
        rng: &mut R,
        x: &DMatrix<f64>,
        hx: &DMatrix<f64>,
        y: &DVector<f64>,
        r: &DVector<f64>,
        out: &mut DMatrix<f64>,
    ) -> Result<ResampleInfo, FilterError> {
        let (s, e) = (x.nrows(), x.ncols());
        // log w_j = -1/2 sum_k (y_k - hx_kj)^2 / r_k
        let mut max = f64::NEG_INFINITY;
        for j in 0..e {
            let mut acc = 0.0;
            for k in 0..y.len() {
                let d = y[k] - hx[(k, j)];
                acc += d * d / r[k];
            }
            self.w[j] = -0.5 * acc;
            max = max.max(self.w[j]);
        }
        if !max.is_finite() {
            return Err(FilterError::NonFiniteEnsemble {
                after: "particle weighting",
            });
        }
        // w_j = exp(log w_j - max) / sum
        let mut total = 0.0;
        for j in 0..e {
            self.w[j] = (self.w[j] - max).exp();
            total += self.w[j];
        }
        self.w /= total;
        let effective_size = 1.0 / self.w.iter().map(|w| w * w).sum::<f64>();
        let best_nis_per_dim = -2.0 * max / y.len() as f64;
        // The weighted moments the kernel is shaped by.
        self.mean.fill(0.0);
        for j in 0..e {
            for i in 0..s {
                self.mean[i] += self.w[j] * x[(i, j)];
            }
        }
        self.cov.fill(0.0);
        for j in 0..e {
            for a in 0..s {
                let da = x[(a, j)] - self.mean[a];
                for b in 0..=a {
                    self.cov[(a, b)] += self.w[j] * da * (x[(b, j)] - self.mean[b]);
                }
            }
        }
        for a in 0..s {
            for b in 0..a {
                self.cov[(b, a)] = self.cov[(a, b)];
            }
        }
        // The kernel's floor: per axis the variance a direct observation with variance r
        // leaves of the prior's, v p / (v + p), so that degenerate weights cannot collapse it.
        for i in 0..s {
            let row = x.row(i);
            let m = row.sum() / e as f64;
            let prior = row.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (e as f64 - 1.0);
            let floor = match r.get(i) {
                Some(&v) if i < y.len() => prior * v / (prior + v),
                _ => prior,
            };
            self.cov[(i, i)] += floor;
        }
        let kernel = cholesky_with_jitter(&self.cov, &mut self.chol)?;
        systematic_ancestors(rng.random::<f64>(), &self.w, &mut self.ancestors);
        for (j, &a) in self.ancestors.iter().enumerate() {
            for i in 0..s {
                self.z[i] = rng.sample(StandardNormal);
            }
            for i in 0..s {
                let mut jitter = 0.0;
                for k in 0..=i {
                    jitter += self.chol[(i, k)] * self.z[k];
                }
                out[(i, j)] = x[(i, a)] + self.bandwidth * jitter;
            }
        }
        Ok(ResampleInfo {
            effective_size,
            best_nis_per_dim,
            kernel,
        })
    }
}

/// Systematic resampling: with one uniform `u` in [0, 1), particle j descends from the first i
/// whose cumulative weight exceeds `(j + u) / E`.
fn systematic_ancestors(u: f64, w: &DVector<f64>, ancestors: &mut [usize]) {
    let e = ancestors.len();
    let (mut i, mut cumulative) = (0, w[0]);
    for (j, a) in ancestors.iter_mut().enumerate() {
        let point = (j as f64 + u) / e as f64;
        while point > cumulative && i + 1 < w.len() {
            i += 1;
            cumulative += w[i];
        }
        *a = i;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn systematic_resampling_copies_in_proportion_to_weight() {
        let w = DVector::from_vec(vec![0.5, 0.25, 0.0, 0.25]);
        let mut a = [0; 8];
        systematic_ancestors(0.3, &w, &mut a);
        assert_eq!(a, [0, 0, 0, 0, 1, 1, 3, 3]);
    }

    #[test]
    fn update_moves_the_particles_to_the_likelihood() {
        // 1-D particles spread over [-2, 2], observed at 1 with R = 0.01: the resampled
        // particles gather near 1 (kernel bandwidth included).
        let e = 200;
        let x = DMatrix::from_fn(1, e, |_, j| -2.0 + 4.0 * j as f64 / (e - 1) as f64);
        let y = DVector::from_vec(vec![1.0]);
        let r = DVector::from_vec(vec![0.01]);
        let mut ws = ParticleWorkspace::new(1, e);
        let mut out = DMatrix::zeros(1, e);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let info = ws.update_into(&mut rng, &x, &x, &y, &r, &mut out).unwrap();
        let mean = out.row(0).sum() / e as f64;
        assert!((mean - 1.0).abs() < 0.05, "mean {mean}");
        assert!(info.effective_size > 1.0 && info.effective_size < e as f64 / 4.0);
        assert!(out.iter().all(|v| (v - 1.0).abs() < 0.6));
        // A particle sits within 0.01 of y = 1: its innovation is a fraction of sqrt(r).
        assert!(info.best_nis_per_dim < 0.1, "{info:?}");
    }

    #[test]
    fn particles_all_far_from_the_observation_say_so() {
        // Every particle at least 10 sqrt(r) from y: the best one's NIS per dimension is 100.
        let x = DMatrix::from_row_slice(2, 3, &[2.0, 3.0, 4.0, 1.0, 1.0, 1.0]);
        let y = DVector::from_vec(vec![1.0, 0.0]);
        let r = DVector::from_vec(vec![0.01, 0.01]);
        let mut ws = ParticleWorkspace::new(2, 3);
        let mut out = DMatrix::zeros(2, 3);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let info = ws.update_into(&mut rng, &x, &x, &y, &r, &mut out).unwrap();
        // min over particles of ((x0 - 1)^2 + 1) / 0.01 / 2 = (1 + 1) / 0.02
        assert!((info.best_nis_per_dim - 100.0).abs() < 1e-9, "{info:?}");
    }

    #[test]
    fn equal_likelihoods_keep_every_particle_once() {
        let x = DMatrix::from_row_slice(1, 4, &[0.0, 1.0, 2.0, 3.0]);
        let hx = DMatrix::zeros(1, 4);
        let mut ws = ParticleWorkspace::new(1, 4);
        let mut out = DMatrix::zeros(1, 4);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let y = DVector::from_vec(vec![0.0]);
        let r = DVector::from_vec(vec![1.0]);
        let info = ws.update_into(&mut rng, &x, &hx, &y, &r, &mut out).unwrap();
        assert!((info.effective_size - 4.0).abs() < 1e-12);
        assert!(ws.ancestors.iter().copied().eq(0..4));
    }
}
