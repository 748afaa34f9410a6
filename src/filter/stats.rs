//! Ensemble statistics without allocation: means, sample covariance, quaternion averaging and the
//! 6 x 6 pose covariance (ROS convention). Quaternions are (x, y, z, w) as in geometry_msgs.

use nalgebra::{DMatrix, DVector, Matrix6};

use crate::filter::error::FilterError;

/// Norms below this are treated as zero when normalising a quaternion.
pub const QUATERNION_NORM_EPS: f64 = 1e-9;

/// `out[i]` = mean over the columns (members) of row `i` of `m`.
pub fn row_means(m: &DMatrix<f64>, out: &mut DVector<f64>) {
    let n = m.ncols() as f64;
    for i in 0..m.nrows() {
        let mut acc = 0.0;
        for j in 0..m.ncols() {
            acc += m[(i, j)];
        }
        out[i] = acc / n;
    }
}

/// Sample covariance `sum_j (m_j - mean)(m_j - mean)^T / (E-1)` of the columns of `m` (n x E)
/// about `mean` (n) into `out` (n x n); `out` is exactly symmetric. Needs E >= 2.
pub fn covariance_into(m: &DMatrix<f64>, mean: &DVector<f64>, out: &mut DMatrix<f64>) {
    let n = m.nrows();
    let c = 1.0 / (m.ncols() as f64 - 1.0);
    for q in 0..n {
        for p in q..n {
            let mut acc = 0.0;
            for j in 0..m.ncols() {
                acc += (m[(p, j)] - mean[p]) * (m[(q, j)] - mean[q]);
            }
            acc *= c;
            out[(p, q)] = acc;
            out[(q, p)] = acc;
        }
    }
}

/// Per-row sample standard deviation of the columns of `m` into `out`. Needs E >= 2.
pub fn row_std(m: &DMatrix<f64>, out: &mut DVector<f64>) {
    let c = 1.0 / (m.ncols() as f64 - 1.0);
    for i in 0..m.nrows() {
        let mut mean = 0.0;
        for j in 0..m.ncols() {
            mean += m[(i, j)];
        }
        mean /= m.ncols() as f64;
        let mut acc = 0.0;
        for j in 0..m.ncols() {
            let d = m[(i, j)] - mean;
            acc += d * d;
        }
        out[i] = (acc * c).sqrt();
    }
}

/// Unit quaternion `q / |q|`, or `None` when `|q|` is below [`QUATERNION_NORM_EPS`] or not finite.
pub fn normalise_quaternion(q: [f64; 4]) -> Option<[f64; 4]> {
    let n = dot4(&q, &q).sqrt();
    if n.is_finite() && n > QUATERNION_NORM_EPS {
        Some([q[0] / n, q[1] / n, q[2] / n, q[3] / n])
    } else {
        None
    }
}

/// Hamilton product `a * b` of (x, y, z, w) quaternions.
pub fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [ax, ay, az, aw] = a;
    let [bx, by, bz, bw] = b;
    [
        aw * bx + bw * ax + ay * bz - az * by,
        aw * by + bw * ay + az * bx - ax * bz,
        aw * bz + bw * az + ax * by - ay * bx,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

/// Conjugate (the inverse of a unit quaternion).
pub fn quat_conj(q: [f64; 4]) -> [f64; 4] {
    [-q[0], -q[1], -q[2], q[3]]
}

/// Unit quaternion of a rotation vector (axis * angle): the exp map, inverse of
/// [`rotation_vector`] for angles below pi.
pub fn rotation_exp(r: [f64; 3]) -> [f64; 4] {
    let angle = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
    let half = 0.5 * angle;
    // sin(angle/2)/angle tends to 1/2 as angle -> 0
    let k = if angle < 1e-12 {
        0.5
    } else {
        half.sin() / angle
    };
    [k * r[0], k * r[1], k * r[2], half.cos()]
}

/// Rotation vector (axis * angle, angle in [0, pi]) of a unit quaternion: the log map, taken on the
/// w >= 0 hemisphere so that q and -q give the same vector.
pub fn rotation_vector(q: [f64; 4]) -> [f64; 3] {
    let s = if q[3] < 0.0 { -1.0 } else { 1.0 };
    let (x, y, z, w) = (s * q[0], s * q[1], s * q[2], s * q[3]);
    let n = (x * x + y * y + z * z).sqrt();
    // angle = 2 atan2(|v|, w); the ratio angle/|v| tends to 2/w as |v| -> 0
    let k = if n < 1e-12 {
        2.0 / w.max(1e-300)
    } else {
        2.0 * n.atan2(w) / n
    };
    [k * x, k * y, k * z]
}

/// Read member `j`'s quaternion from rows `row..row+4` of `m`.
pub fn column_quaternion(m: &DMatrix<f64>, row: usize, j: usize) -> [f64; 4] {
    [
        m[(row, j)],
        m[(row + 1, j)],
        m[(row + 2, j)],
        m[(row + 3, j)],
    ]
}

fn set_column_quaternion(m: &mut DMatrix<f64>, row: usize, j: usize, q: [f64; 4]) {
    for (k, v) in q.iter().enumerate() {
        m[(row + k, j)] = *v;
    }
}

fn dot4(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
}

/// Average the unit quaternions held in rows `row..row+4` of the columns of `members`.
///
/// Each member is flipped onto the hemisphere of a reference (first member 0, then the first
/// mean), the aligned members are averaged and the sum renormalised. On return every member in
/// `members` lies on the hemisphere of the returned unit mean (q and -q are the same rotation).
pub fn average_quaternions(
    members: &mut DMatrix<f64>,
    row: usize,
) -> Result<[f64; 4], FilterError> {
    if members.ncols() == 0 || members.nrows() < row + 4 {
        return Err(FilterError::ShapeMismatch {
            what: "quaternion members",
            expected: (row + 4, 1),
            got: members.shape(),
        });
    }
    let mut reference = column_quaternion(members, row, 0);
    for _pass in 0..2 {
        let mut sum = [0.0; 4];
        for j in 0..members.ncols() {
            let q = column_quaternion(members, row, j);
            let s = if dot4(&q, &reference) < 0.0 {
                -1.0
            } else {
                1.0
            };
            for k in 0..4 {
                sum[k] += s * q[k];
            }
        }
        let norm = dot4(&sum, &sum).sqrt();
        reference = normalise_quaternion(sum).ok_or(FilterError::DegenerateQuaternion {
            what: "ensemble mean",
            norm,
        })?;
    }
    for j in 0..members.ncols() {
        let q = column_quaternion(members, row, j);
        if dot4(&q, &reference) < 0.0 {
            set_column_quaternion(members, row, j, [-q[0], -q[1], -q[2], -q[3]]);
        }
    }
    Ok(reference)
}

/// The 6 x 6 pose covariance in the ROS convention (x, y, z, rot_x, rot_y, rot_z): for each
/// member i, d_i = [p_i - p_mean; log(q_mean^-1 q_i)] with positions in rows `pos_row..pos_row+3`
/// and unit quaternions in rows `quat_row..quat_row+4` of `members`; returns
/// `sum_i d_i d_i^T / (E-1)`, exactly symmetric. Needs E >= 2.
pub fn pose_covariance(
    members: &DMatrix<f64>,
    pos_row: usize,
    quat_row: usize,
    position_mean: [f64; 3],
    quaternion_mean: [f64; 4],
) -> Matrix6<f64> {
    let q_inv = quat_conj(quaternion_mean);
    let mut out = Matrix6::zeros();
    for j in 0..members.ncols() {
        let r = rotation_vector(quat_mul(q_inv, column_quaternion(members, quat_row, j)));
        let d = [
            members[(pos_row, j)] - position_mean[0],
            members[(pos_row + 1, j)] - position_mean[1],
            members[(pos_row + 2, j)] - position_mean[2],
            r[0],
            r[1],
            r[2],
        ];
        for q in 0..6 {
            for p in q..6 {
                out[(p, q)] += d[p] * d[q];
            }
        }
    }
    let c = 1.0 / (members.ncols() as f64 - 1.0);
    for q in 0..6 {
        for p in q..6 {
            let v = out[(p, q)] * c;
            out[(p, q)] = v;
            out[(q, p)] = v;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_vector_of_known_rotations() {
        // 90 degrees about z: q = (0, 0, sin 45, cos 45)
        let h = std::f64::consts::FRAC_PI_4;
        let r = rotation_vector([0.0, 0.0, h.sin(), h.cos()]);
        assert!((r[2] - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!(r[0].abs() < 1e-15 && r[1].abs() < 1e-15);
        // -q gives the same rotation vector
        let r2 = rotation_vector([0.0, 0.0, -h.sin(), -h.cos()]);
        assert!((r2[2] - r[2]).abs() < 1e-12);
        // identity
        assert_eq!(rotation_vector([0.0, 0.0, 0.0, 1.0]), [0.0, 0.0, 0.0]);
    }

    #[test]
    fn rotation_exp_inverts_rotation_vector() {
        for r in [
            [0.3, -0.2, 0.1],
            [0.0, 0.0, 0.0],
            [1e-14, 0.0, -2e-14],
            [0.0, 2.5, 0.0],
        ] {
            let q = rotation_exp(r);
            let n: f64 = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            assert!((n - 1.0).abs() < 1e-15, "{q:?}");
            let back = rotation_vector(q);
            for k in 0..3 {
                assert!((back[k] - r[k]).abs() < 1e-12, "{r:?} -> {back:?}");
            }
        }
    }

    #[test]
    fn quat_mul_with_conjugate_is_identity() {
        let q = normalise_quaternion([0.1, -0.3, 0.2, 0.9]).unwrap();
        let p = quat_mul(quat_conj(q), q);
        assert!((p[3] - 1.0).abs() < 1e-15);
        assert!(p[0].abs() < 1e-15 && p[1].abs() < 1e-15 && p[2].abs() < 1e-15);
    }

    #[test]
    fn quat_mul_matches_nalgebra() {
        use nalgebra::{Quaternion, UnitQuaternion};
        let a = normalise_quaternion([0.1, -0.3, 0.2, 0.9]).unwrap();
        let b = normalise_quaternion([-0.5, 0.2, 0.7, 0.1]).unwrap();
        let na = UnitQuaternion::from_quaternion(Quaternion::new(a[3], a[0], a[1], a[2]));
        let nb = UnitQuaternion::from_quaternion(Quaternion::new(b[3], b[0], b[1], b[2]));
        let nab = na * nb;
        let ab = quat_mul(a, b);
        assert!((nab.i - ab[0]).abs() < 1e-15);
        assert!((nab.j - ab[1]).abs() < 1e-15);
        assert!((nab.k - ab[2]).abs() < 1e-15);
        assert!((nab.w - ab[3]).abs() < 1e-15);
        let sa = (na.inverse() * nb).scaled_axis();
        let r = rotation_vector(quat_mul(quat_conj(a), b));
        for k in 0..3 {
            assert!((sa[k] - r[k]).abs() < 1e-12);
        }
    }

    #[test]
    fn normalise_refuses_zero_and_nan() {
        assert!(normalise_quaternion([0.0; 4]).is_none());
        assert!(normalise_quaternion([f64::NAN, 0.0, 0.0, 1.0]).is_none());
        assert_eq!(
            normalise_quaternion([0.0, 0.0, 0.0, 2.0]),
            Some([0.0, 0.0, 0.0, 1.0])
        );
    }

    #[test]
    fn covariance_is_symmetric_sample_covariance() {
        let m = DMatrix::from_row_slice(2, 3, &[1.0, 2.0, 3.0, 2.0, 4.0, 9.0]);
        let mut mean = DVector::zeros(2);
        row_means(&m, &mut mean);
        assert_eq!(mean.as_slice(), &[2.0, 5.0]);
        let mut c = DMatrix::zeros(2, 2);
        covariance_into(&m, &mean, &mut c);
        // var row0 = (1+0+1)/2 = 1; var row1 = (9+1+16)/2 = 13; cov = (3+0+4)/2 = 3.5
        assert_eq!(c[(0, 0)], 1.0);
        assert_eq!(c[(1, 1)], 13.0);
        assert_eq!(c[(0, 1)], 3.5);
        assert_eq!(c[(1, 0)], 3.5);
        let mut sd = DVector::zeros(2);
        row_std(&m, &mut sd);
        assert_eq!(sd[0], 1.0);
        assert!((sd[1] - 13f64.sqrt()).abs() < 1e-15);
    }
}
