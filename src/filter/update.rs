//! The EnKF analysis (update) step: a pure function and an allocation-free in-place variant.
//!
//! With X the S x E predicted members, HX = h(X) the O x E predicted observations, Y the O x E
//! learned (perturbed) observations and R = diag(r):
//!
//! ```text
//! A  = X  - mean(X)                       state anomalies            (S x E)
//! HA = HX - mean(HX)                      observation anomalies      (O x E)
//! S  = HA HA^T / (E-1) + R                innovation covariance      (O x O)
//! K  = A HA^T S^-1 / (E-1)                Kalman gain                (S x O)
//! X <- X + K (Y - HX)                     Y - HX: the innovations    (O x E)
//! ```
//!
//! S is factorised by Cholesky (never inverted). Should the factorisation fail (S only
//! numerically positive definite), it is retried with `eps * trace(S) / O` added to the diagonal,
//! for `eps` in [`JITTER_LADDER`]; [`UpdateInfo`] says which rung was used.

use nalgebra::{DMatrix, DVector};

use crate::filter::error::FilterError;
use crate::filter::stats::row_means;

/// Relative jitters tried in turn when the Cholesky factorisation of S fails: the absolute jitter
/// added to the diagonal of S is `eps * trace(S) / O`. The first rung is the plain factorisation.
pub const JITTER_LADDER: [f64; 4] = [0.0, 1e-9, 1e-6, 1e-3];

/// What one update did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct UpdateInfo {
    /// Relative jitter `eps` from [`JITTER_LADDER`] that made S factorisable (0: none needed).
    pub jitter_eps: f64,
    /// Absolute value added to the diagonal of S (`eps * trace(S) / O`).
    pub jitter: f64,
    /// Number of Cholesky attempts (1 when no jitter was needed).
    pub attempts: u8,
}

/// Preallocated buffers for an EnKF update of fixed sizes (S state dims, O observation dims,
/// E members). Once built, [`update_in_place`](Self::update_in_place) never allocates.
#[derive(Debug, Clone)]
pub struct UpdateWorkspace {
    state_dim: usize,
    obs_dim: usize,
    ensemble_size: usize,
    /// mean(X), S.
    x_mean: DVector<f64>,
    /// mean(HX), O.
    hx_mean: DVector<f64>,
    /// A = X - mean(X), S x E.
    a: DMatrix<f64>,
    /// HA = HX - mean(HX), O x E.
    ha: DMatrix<f64>,
    /// Innovations Y - HX, O x E.
    innovation: DMatrix<f64>,
    /// S = HA HA^T / (E-1) + R, O x O (without jitter).
    s_cov: DMatrix<f64>,
    /// Lower Cholesky factor L of S + jitter I, O x O.
    chol: DMatrix<f64>,
    /// K^T, O x S (first the cross covariance HA A^T / (E-1), then solved in place).
    gain_t: DMatrix<f64>,
}

impl UpdateWorkspace {
    /// Buffers for S state dims, O observation dims and E members (E >= 2, S, O >= 1).
    pub fn new(
        state_dim: usize,
        obs_dim: usize,
        ensemble_size: usize,
    ) -> Result<Self, FilterError> {
        if state_dim == 0 {
            return Err(FilterError::EmptyDimension { what: "state_dim" });
        }
        if obs_dim == 0 {
            return Err(FilterError::EmptyDimension { what: "obs_dim" });
        }
        if ensemble_size < 2 {
            return Err(FilterError::EnsembleTooSmall {
                size: ensemble_size,
            });
        }
        Ok(Self {
            state_dim,
            obs_dim,
            ensemble_size,
            x_mean: DVector::zeros(state_dim),
            hx_mean: DVector::zeros(obs_dim),
            a: DMatrix::zeros(state_dim, ensemble_size),
            ha: DMatrix::zeros(obs_dim, ensemble_size),
            innovation: DMatrix::zeros(obs_dim, ensemble_size),
            s_cov: DMatrix::zeros(obs_dim, obs_dim),
            chol: DMatrix::zeros(obs_dim, obs_dim),
            gain_t: DMatrix::zeros(obs_dim, state_dim),
        })
    }

    /// State dimension S.
    pub fn state_dim(&self) -> usize {
        self.state_dim
    }

    /// Observation dimension O.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Ensemble size E.
    pub fn ensemble_size(&self) -> usize {
        self.ensemble_size
    }

    /// The innovation covariance S (O x O, without jitter) of the last successful update.
    pub fn innovation_covariance(&self) -> &DMatrix<f64> {
        &self.s_cov
    }

    /// The transposed Kalman gain K^T (O x S) of the last successful update.
    pub fn gain_transposed(&self) -> &DMatrix<f64> {
        &self.gain_t
    }

    /// The innovations Y - HX (O x E) of the last successful update.
    pub fn innovations(&self) -> &DMatrix<f64> {
        &self.innovation
    }

    /// Update the members `x` (S x E) in place from `hx` (O x E), `y` (O x E) and `r` (O).
    ///
    /// All inputs are validated before anything is written: on `Err`, `x` is unchanged.
    pub fn update_in_place(
        &mut self,
        x: &mut DMatrix<f64>,
        hx: &DMatrix<f64>,
        y: &DMatrix<f64>,
        r: &DVector<f64>,
    ) -> Result<UpdateInfo, FilterError> {
        let (n_s, n_o, n_e) = (self.state_dim, self.obs_dim, self.ensemble_size);
        check_shape("x", x.shape(), (n_s, n_e))?;
        check_shape("hx", hx.shape(), (n_o, n_e))?;
        check_shape("y", y.shape(), (n_o, n_e))?;
        check_shape("r", r.shape(), (n_o, 1))?;
        check_finite("x", x.as_slice())?;
        check_finite("hx", hx.as_slice())?;
        check_finite("y", y.as_slice())?;
        check_finite("r", r.as_slice())?;
        check_noise(r)?;

        let c = 1.0 / (n_e as f64 - 1.0);
        // mean(X), mean(HX)
        row_means(x, &mut self.x_mean);
        row_means(hx, &mut self.hx_mean);
        // A = X - mean(X); HA = HX - mean(HX); innovations Y - HX
        for j in 0..n_e {
            for i in 0..n_s {
                self.a[(i, j)] = x[(i, j)] - self.x_mean[i];
            }
            for p in 0..n_o {
                self.ha[(p, j)] = hx[(p, j)] - self.hx_mean[p];
                self.innovation[(p, j)] = y[(p, j)] - hx[(p, j)];
            }
        }
        // S = HA HA^T / (E-1) + R (filled symmetric from the lower triangle)
        for q in 0..n_o {
            for p in q..n_o {
                let mut acc = 0.0;
                for j in 0..n_e {
                    acc += self.ha[(p, j)] * self.ha[(q, j)];
                }
                acc *= c;
                self.s_cov[(p, q)] = acc;
                self.s_cov[(q, p)] = acc;
            }
            self.s_cov[(q, q)] += r[q];
        }
        // K^T starts as the cross covariance (A HA^T / (E-1))^T = HA A^T / (E-1), O x S
        for i in 0..n_s {
            for p in 0..n_o {
                let mut acc = 0.0;
                for j in 0..n_e {
                    acc += self.ha[(p, j)] * self.a[(i, j)];
                }
                self.gain_t[(p, i)] = acc * c;
            }
        }
        // L L^T = S + jitter I, down the jitter ladder
        let info = self.factorise()?;
        // K^T = S^-1 (HA A^T / (E-1)): two triangular solves per column
        for col in 0..n_s {
            solve_lower(&self.chol, &mut self.gain_t, col);
            solve_lower_transposed(&self.chol, &mut self.gain_t, col);
        }
        // X <- X + K (Y - HX)
        for j in 0..n_e {
            for i in 0..n_s {
                let mut acc = 0.0;
                for p in 0..n_o {
                    acc += self.gain_t[(p, i)] * self.innovation[(p, j)];
                }
                x[(i, j)] += acc;
            }
        }
        Ok(info)
    }

    /// Cholesky of S down the jitter ladder into `self.chol`.
    fn factorise(&mut self) -> Result<UpdateInfo, FilterError> {
        cholesky_with_jitter(&self.s_cov, &mut self.chol)
    }
}

/// `chol` <- the lower Cholesky factor of `m + jitter I` (both n x n), down [`JITTER_LADDER`]
/// (jitter `eps * trace(m) / n`); [`FilterError::NotPositiveDefinite`] when every rung fails.
pub(crate) fn cholesky_with_jitter(
    m: &DMatrix<f64>,
    chol: &mut DMatrix<f64>,
) -> Result<UpdateInfo, FilterError> {
    let n = m.nrows();
    let scale = m.trace() / n as f64;
    let mut max_jitter = 0.0;
    for (rung, &eps) in JITTER_LADDER.iter().enumerate() {
        let jitter = eps * scale;
        max_jitter = jitter;
        chol.copy_from(m);
        for p in 0..n {
            chol[(p, p)] += jitter;
        }
        if cholesky_in_place(chol) {
            return Ok(UpdateInfo {
                jitter_eps: eps,
                jitter,
                attempts: rung as u8 + 1,
            });
        }
    }
    Err(FilterError::NotPositiveDefinite { max_jitter })
}

/// The EnKF update as a pure function: returns the updated members (S x E).
///
/// `x_pred` S x E predicted members, `hx` O x E observation-model output per member,
/// `y_samples` O x E learned observations, `r_diag` the diagonal of R (length O, all > 0).
/// Shapes, E >= 2, finiteness and r > 0 are checked and reported as [`FilterError`]s.
/// It allocates a fresh [`UpdateWorkspace`]; the hot path keeps one and calls
/// [`UpdateWorkspace::update_in_place`].
pub fn enkf_update(
    x_pred: &DMatrix<f64>,
    hx: &DMatrix<f64>,
    y_samples: &DMatrix<f64>,
    r_diag: &DVector<f64>,
) -> Result<DMatrix<f64>, FilterError> {
    let (n_s, n_e) = x_pred.shape();
    let n_o = hx.nrows();
    check_shape("hx", hx.shape(), (n_o, n_e))?;
    check_shape("y_samples", y_samples.shape(), (n_o, n_e))?;
    check_shape("r_diag", r_diag.shape(), (n_o, 1))?;
    let mut ws = UpdateWorkspace::new(n_s, n_o, n_e)?;
    let mut x = x_pred.clone();
    ws.update_in_place(&mut x, hx, y_samples, r_diag)?;
    Ok(x)
}

pub(crate) fn check_shape(
    what: &'static str,
    got: (usize, usize),
    expected: (usize, usize),
) -> Result<(), FilterError> {
    if got == expected {
        Ok(())
    } else {
        Err(FilterError::ShapeMismatch {
            what,
            expected,
            got,
        })
    }
}

/// Whether every value is finite. Branch-free (an OR over the exponent test of each value), so
/// the compiler vectorises it: the hot path scans every model output once per step.
pub(crate) fn all_finite(values: &[f64]) -> bool {
    const EXPONENT: u64 = 0x7ff0_0000_0000_0000;
    values.iter().fold(0u64, |any, v| {
        any | u64::from(v.to_bits() & EXPONENT == EXPONENT)
    }) == 0
}

pub(crate) fn check_finite(what: &'static str, values: &[f64]) -> Result<(), FilterError> {
    if all_finite(values) {
        Ok(())
    } else {
        Err(FilterError::NonFinite { what })
    }
}

pub(crate) fn check_noise(r: &DVector<f64>) -> Result<(), FilterError> {
    match r.iter().position(|&v| v <= 0.0 || v.is_nan()) {
        None => Ok(()),
        Some(index) => Err(FilterError::NonPositiveNoise {
            index,
            value: r[index],
        }),
    }
}

/// Lower Cholesky factor of the symmetric matrix `m`, in place (upper triangle zeroed).
/// Returns false (leaving `m` partly overwritten) when a pivot is not strictly positive.
fn cholesky_in_place(m: &mut DMatrix<f64>) -> bool {
    let n = m.nrows();
    for j in 0..n {
        let mut d = m[(j, j)];
        for k in 0..j {
            d -= m[(j, k)] * m[(j, k)];
        }
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let l_jj = d.sqrt();
        m[(j, j)] = l_jj;
        for i in (j + 1)..n {
            let mut v = m[(i, j)];
            for k in 0..j {
                v -= m[(i, k)] * m[(j, k)];
            }
            m[(i, j)] = v / l_jj;
        }
        for i in 0..j {
            m[(i, j)] = 0.0;
        }
    }
    true
}

/// Solve L w = b in place for column `col` of `b` (forward substitution).
pub(crate) fn solve_lower(l: &DMatrix<f64>, b: &mut DMatrix<f64>, col: usize) {
    let n = l.nrows();
    for i in 0..n {
        let mut v = b[(i, col)];
        for k in 0..i {
            v -= l[(i, k)] * b[(k, col)];
        }
        b[(i, col)] = v / l[(i, i)];
    }
}

/// Solve L^T z = w in place for column `col` of `b` (back substitution).
pub(crate) fn solve_lower_transposed(l: &DMatrix<f64>, b: &mut DMatrix<f64>, col: usize) {
    let n = l.nrows();
    for i in (0..n).rev() {
        let mut v = b[(i, col)];
        for k in (i + 1)..n {
            v -= l[(k, i)] * b[(k, col)];
        }
        b[(i, col)] = v / l[(i, i)];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_matches_known_factor() {
        // [[4, 2], [2, 3]] = L L^T with L = [[2, 0], [1, sqrt 2]]
        let mut m = DMatrix::from_row_slice(2, 2, &[4.0, 2.0, 2.0, 3.0]);
        assert!(cholesky_in_place(&mut m));
        assert_eq!(m[(0, 0)], 2.0);
        assert_eq!(m[(1, 0)], 1.0);
        assert_eq!(m[(0, 1)], 0.0);
        assert!((m[(1, 1)] - 2f64.sqrt()).abs() < 1e-15);
    }

    #[test]
    fn cholesky_refuses_indefinite() {
        let mut m = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert!(!cholesky_in_place(&mut m));
        let mut z = DMatrix::from_row_slice(1, 1, &[0.0]);
        assert!(!cholesky_in_place(&mut z));
    }

    #[test]
    fn triangular_solves_invert_l_lt() {
        let mut l = DMatrix::from_row_slice(3, 3, &[4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 2.0]);
        let s = l.clone();
        assert!(cholesky_in_place(&mut l));
        let mut b = DMatrix::from_row_slice(3, 2, &[1.0, 0.0, 2.0, 1.0, -1.0, 3.0]);
        let b0 = b.clone();
        for c in 0..2 {
            solve_lower(&l, &mut b, c);
            solve_lower_transposed(&l, &mut b, c);
        }
        let back = &s * &b;
        assert!((back - b0).amax() < 1e-12);
    }

    #[test]
    fn jitter_ladder_rescues_semidefinite_s() {
        // S = [[1, 1], [1, 1]] is singular: plain Cholesky meets a zero pivot, the first rung
        // (1e-9 * trace/O = 1e-9) makes it factorisable.
        let mut ws = UpdateWorkspace::new(1, 2, 2).unwrap();
        ws.s_cov.fill(1.0);
        let info = ws.factorise().unwrap();
        assert_eq!(info.attempts, 2);
        assert_eq!(info.jitter_eps, 1e-9);
        assert_eq!(info.jitter, 1e-9);
        // Indefinite S (eigenvalues 3 and -1) stays refused down the whole ladder.
        ws.s_cov.copy_from_slice(&[1.0, 2.0, 2.0, 1.0]);
        match ws.factorise() {
            Err(FilterError::NotPositiveDefinite { max_jitter }) => assert_eq!(max_jitter, 1e-3),
            other => panic!("expected NotPositiveDefinite, got {other:?}"),
        }
    }

    #[test]
    fn workspace_rejects_bad_sizes() {
        assert!(matches!(
            UpdateWorkspace::new(0, 1, 2),
            Err(FilterError::EmptyDimension { what: "state_dim" })
        ));
        assert!(matches!(
            UpdateWorkspace::new(1, 0, 2),
            Err(FilterError::EmptyDimension { what: "obs_dim" })
        ));
        assert!(matches!(
            UpdateWorkspace::new(1, 1, 1),
            Err(FilterError::EnsembleTooSmall { size: 1 })
        ));
    }
}

#[cfg(test)]
mod finite_tests {
    use super::all_finite;

    #[test]
    fn all_finite_finds_every_kind_of_non_finite() {
        let mut values = vec![0.0, -1.5, 1e308, f64::MIN_POSITIVE, -0.0, 5e-324];
        assert!(all_finite(&values));
        assert!(all_finite(&[]));
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -f64::NAN] {
            values.push(bad);
            assert!(!all_finite(&values), "{bad} not found");
            values.pop();
        }
    }
}
