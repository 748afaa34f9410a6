//! Piecewise-constant-curvature (PCC) forward kinematics of the 5-segment arm.
//!
//! Base frame (= layer 1's bottom): z up, the unbent arm along +z. Each segment bends with a
//! constant curvature vector `k = (kx, ky, 0)` in its own base frame (no torsion), so that the frame
//! at arc length `s` is `R(s) = exp(s [k]x)`: `kx` rotates about the local x axis (the tangent
//! tilts toward -y), `ky` about local y (the tangent tilts toward +x). The segment's length is
//! `SEGMENT_LENGTH_M * (1 + strain)`.

use nalgebra::{Matrix3, Vector3};

use crate::sim::robot::{N_LAYERS, SEGMENT_LENGTH_M, TIP_OFFSET_M};

/// Shape of one segment: curvature vector and axial strain.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SegmentShape {
    /// Curvature about the segment's local x axis, rad/m (tilts the tangent toward local -y).
    pub kx: f64,
    /// Curvature about the segment's local y axis, rad/m (tilts the tangent toward local +x).
    pub ky: f64,
    /// Axial strain, dimensionless: length = rest length * (1 + strain).
    pub strain: f64,
}

/// Number of configuration coordinates (kx, ky, strain per segment).
pub const N_Q: usize = 3 * N_LAYERS;

impl SegmentShape {
    /// Segment `i` of a packed configuration `[kx0, ky0, e0, kx1, ...]`.
    pub fn from_q(q: &[f64; N_Q], i: usize) -> Self {
        SegmentShape {
            kx: q[3 * i],
            ky: q[3 * i + 1],
            strain: q[3 * i + 2],
        }
    }
}

/// A rigid frame: `world_point = rot * local_point + pos`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    /// Rotation of the frame in the base frame.
    pub rot: Matrix3<f64>,
    /// Origin of the frame in the base frame, m.
    pub pos: Vector3<f64>,
}

impl Frame {
    /// The base frame itself.
    pub fn identity() -> Self {
        Frame {
            rot: Matrix3::identity(),
            pos: Vector3::zeros(),
        }
    }

    /// `self * local`.
    pub fn compose(&self, local: &Frame) -> Frame {
        Frame {
            rot: self.rot * local.rot,
            pos: self.pos + self.rot * local.pos,
        }
    }
}

/// End frame of one PCC segment of length `len` with curvatures (kx, ky), in its base frame.
///
/// `R = I + s1 K + c2 K^2` (Rodrigues, `K = [k]x`) and `p = (c2 ky, -c2 kx, s1)`, with
/// `s1 = sin(th)/|k|`, `c2 = (1 - cos th)/|k|^2`, `th = |k| len` (series near `th = 0`).
pub fn segment_frame(kx: f64, ky: f64, len: f64) -> Frame {
    let k2 = kx * kx + ky * ky;
    let th2 = k2 * len * len;
    let (s1, c2) = if th2 < 1e-8 {
        (
            len * (1.0 - th2 / 6.0 + th2 * th2 / 120.0),
            len * len * (0.5 - th2 / 24.0 + th2 * th2 / 720.0),
        )
    } else {
        let k = k2.sqrt();
        let (s, c) = (k * len).sin_cos();
        (s / k, (1.0 - c) / k2)
    };
    let kxy = c2 * kx * ky;
    Frame {
        rot: Matrix3::new(
            1.0 - c2 * ky * ky,
            kxy,
            s1 * ky,
            kxy,
            1.0 - c2 * kx * kx,
            -s1 * kx,
            -s1 * ky,
            s1 * kx,
            1.0 - c2 * k2,
        ),
        pos: Vector3::new(c2 * ky, -c2 * kx, s1),
    }
}

/// The arm's frames for one configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmFrames {
    /// End frame of each segment (layer), in the base frame.
    pub ends: [Frame; N_LAYERS],
    /// The hand tip: the last segment's end frame moved `TIP_OFFSET_M` along its z axis.
    pub tip: Frame,
}

impl ArmFrames {
    /// Base frame of segment `i` (the base for 0, the end of `i - 1` otherwise).
    pub fn base_of(&self, i: usize) -> Frame {
        if i == 0 {
            Frame::identity()
        } else {
            self.ends[i - 1]
        }
    }
}

/// Forward kinematics of a packed configuration `[kx0, ky0, e0, kx1, ...]`.
pub fn forward(q: &[f64; N_Q]) -> ArmFrames {
    let mut ends = [Frame::identity(); N_LAYERS];
    let mut cur = Frame::identity();
    for (i, end) in ends.iter_mut().enumerate() {
        let seg = segment_frame(q[3 * i], q[3 * i + 1], segment_length(q[3 * i + 2]));
        cur = cur.compose(&seg);
        *end = cur;
    }
    let tip = Frame {
        rot: cur.rot,
        pos: cur.pos + cur.rot.column(2) * TIP_OFFSET_M,
    };
    ArmFrames { ends, tip }
}

/// Length of a segment with the given axial strain, m.
pub fn segment_length(strain: f64) -> f64 {
    SEGMENT_LENGTH_M * (1.0 + strain)
}

/// A point on segment `layer`'s axis at `fraction` (0 = its base, 1 = its end) of its length.
pub fn point_on_segment(
    frames: &ArmFrames,
    q: &[f64; N_Q],
    layer: usize,
    fraction: f64,
) -> Vector3<f64> {
    let base = frames.base_of(layer);
    let len = segment_length(q[3 * layer + 2]) * fraction;
    let seg = segment_frame(q[3 * layer], q[3 * layer + 1], len);
    base.pos + base.rot * seg.pos
}

/// Body angular velocity `w` with `r1 = r0 exp([w]x dt)`, rad/s.
pub fn body_rate(r0: &Matrix3<f64>, r1: &Matrix3<f64>, dt: f64) -> Vector3<f64> {
    let m = r0.transpose() * r1;
    let v = Vector3::new(
        0.5 * (m[(2, 1)] - m[(1, 2)]),
        0.5 * (m[(0, 2)] - m[(2, 0)]),
        0.5 * (m[(1, 0)] - m[(0, 1)]),
    );
    let s = v.norm();
    let scale = if s < 0.05 {
        // th / sin(th) for small th, to O(s^4)
        1.0 + s * s / 6.0
    } else {
        let c = 0.5 * (m.trace() - 1.0);
        s.atan2(c) / s
    };
    v * (scale / dt)
}
