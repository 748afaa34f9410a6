//! Ensemble drawing and health checks.

use nalgebra::{DMatrix, DVector};
use rand::Rng;
use rand_distr::StandardNormal;

/// Fill `members` (S x E) with `centre + spread ⊙ z_j`, z_j ~ N(0, I), drawn member by member,
/// dimension by dimension (the order is part of the reproducibility contract).
pub fn draw_members<R: Rng + ?Sized>(
    rng: &mut R,
    centre: &DVector<f64>,
    spread: &[f64],
    members: &mut DMatrix<f64>,
) {
    for j in 0..members.ncols() {
        for i in 0..members.nrows() {
            let z: f64 = rng.sample(StandardNormal);
            members[(i, j)] = centre[i] + spread[i] * z;
        }
    }
}

/// Whether the per-dimension ensemble spread is inside a healthy band.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SpreadStatus {
    /// Every dimension's std is within `[min, max]`.
    Healthy,
    /// Dimension `dim` has std `std` below `min`: the ensemble has (nearly) collapsed, the
    /// filter will stop listening to observations there.
    Collapsed {
        /// State dimension index.
        dim: usize,
        /// Its standard deviation.
        std: f64,
    },
    /// Dimension `dim` has std `std` above `max` (or not finite): the ensemble is diverging.
    Diverged {
        /// State dimension index.
        dim: usize,
        /// Its standard deviation.
        std: f64,
    },
}

impl SpreadStatus {
    /// True for [`SpreadStatus::Healthy`].
    pub fn is_healthy(&self) -> bool {
        matches!(self, SpreadStatus::Healthy)
    }
}

/// Check a per-dimension spread (standard deviations) against `[min, max]`. Divergence is
/// reported before collapse; the first offending dimension is named.
pub fn check_spread(std: &DVector<f64>, min: f64, max: f64) -> SpreadStatus {
    if let Some(dim) = std.iter().position(|s| s.is_nan() || *s > max) {
        return SpreadStatus::Diverged { dim, std: std[dim] };
    }
    if let Some(dim) = std.iter().position(|s| *s < min) {
        return SpreadStatus::Collapsed { dim, std: std[dim] };
    }
    SpreadStatus::Healthy
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_bands() {
        let s = DVector::from_vec(vec![0.1, 0.2]);
        assert!(check_spread(&s, 0.01, 1.0).is_healthy());
        assert_eq!(
            check_spread(&s, 0.15, 1.0),
            SpreadStatus::Collapsed { dim: 0, std: 0.1 }
        );
        assert_eq!(
            check_spread(&s, 0.0, 0.15),
            SpreadStatus::Diverged { dim: 1, std: 0.2 }
        );
        let n = DVector::from_vec(vec![0.1, f64::NAN]);
        assert!(matches!(
            check_spread(&n, 0.0, 1.0),
            SpreadStatus::Diverged { dim: 1, .. }
        ));
    }
}
