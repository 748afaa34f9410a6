//! Virtual force (paper, sec. "Virtual Force Estimation"): the Minkowski distance
//! delta = || xbar_{t|t} - xhat_{t|t-1} ||_p between the corrected and the predicted mean, taken on
//! the residual with the position components scaled (metres -> mm by default, the paper's units).

use std::ops::Range;

/// Minkowski p-norm `(sum_i |v_i|^p)^(1/p)` of `scale_i * v_i`, where `scale_i` is
/// `position_scale` for `i` in `position_rows` and 1 elsewhere. `p = f64::INFINITY` gives the
/// maximum norm. Computed as `m * (sum (|v_i|/m)^p)^(1/p)` with `m = max |v_i|`, so large p
/// neither overflows nor underflows. Needs p >= 1 (checked by the filter config).
pub fn scaled_minkowski_norm(
    residual: &[f64],
    position_rows: Range<usize>,
    position_scale: f64,
    p: f64,
) -> f64 {
    let scaled = |i: usize| {
        let v = residual[i].abs();
        if position_rows.contains(&i) {
            v * position_scale
        } else {
            v
        }
    };
    let m = (0..residual.len()).map(scaled).fold(0.0, f64::max);
    if m == 0.0 || !m.is_finite() || p == f64::INFINITY {
        return m;
    }
    let sum: f64 = (0..residual.len()).map(|i| (scaled(i) / m).powf(p)).sum();
    m * sum.powf(1.0 / p)
}

/// Minkowski p-norm of `v` (no scaling).
pub fn minkowski_norm(v: &[f64], p: f64) -> f64 {
    scaled_minkowski_norm(v, 0..0, 1.0, p)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn p_norms_of_a_known_vector() {
        let v = [3.0, -4.0];
        assert!((minkowski_norm(&v, 2.0) - 5.0).abs() < 1e-12);
        assert!((minkowski_norm(&v, 1.0) - 7.0).abs() < 1e-12);
        assert_eq!(minkowski_norm(&v, f64::INFINITY), 4.0);
        assert_eq!(minkowski_norm(&[0.0, 0.0], 10.0), 0.0);
    }

    #[test]
    fn scaling_applies_to_position_rows_only() {
        // (0.003 m, 0.004 m, 0) -> (3, 4, 0) mm; quaternion part 0.5 stays as is.
        let v = [0.003, 0.004, 0.0, 0.5];
        let d = scaled_minkowski_norm(&v, 0..3, 1000.0, 1.0);
        assert!((d - 7.5).abs() < 1e-12);
    }

    #[test]
    fn large_p_does_not_overflow() {
        let v = [1e40, 1e40];
        let d = minkowski_norm(&v, 10.0);
        assert!((d / (1e40 * 2f64.powf(0.1)) - 1.0).abs() < 1e-12);
    }
}
