//! Tests of the sans-io DEnKF core (`tensegrity_denkf::filter`): the pure EnKF update against
//! hand-computed cases and a dense reference, its error cases, and the filter driven by a linear
//! test model (missing observations, reproducibility, covariance health, quaternion averaging,
//! virtual force, no allocation once warm).

use nalgebra::{DMatrix, DVector, SymmetricEigen};
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use tensegrity_denkf::filter::{
    average_quaternions, enkf_update, minkowski_norm, pose_covariance, scaled_minkowski_norm,
    ContactReference, DenkfFilter, FilterConfig, FilterError, FilterMode, FilterState,
    FreeMotionSpec, ModelError, ModelStage, Models, Normalisation, Observation, SpreadStatus,
    StepKind, UpdateWorkspace, POSITION_ROWS,
};

#[path = "common/alloc_counter.rs"]
mod alloc_counter;
use alloc_counter::allocations_during;

// ---------------------------------------------------------------------------------------------
// The linear test model: x' = x + u + process noise, sensor = obs + noise, h = first O rows of x,
// R = r I. Switches make it misbehave on purpose.

#[derive(Debug)]
struct Linear {
    seed: u64,
    rng: ChaCha8Rng,
    process: Normal<f64>,
    sensor: Normal<f64>,
    r: f64,
    fail_sensor: bool,
    resize_hx: bool,
    nan_transition: bool,
    flip_odd_quaternions: bool,
    /// No process noise while set (the dEKF's deterministic passes).
    deterministic: bool,
}

impl Linear {
    fn new(seed: u64, process_std: f64, sensor_std: f64, r: f64) -> Self {
        Self {
            seed,
            rng: ChaCha8Rng::seed_from_u64(seed),
            process: Normal::new(0.0, process_std).unwrap(),
            sensor: Normal::new(0.0, sensor_std).unwrap(),
            r,
            fail_sensor: false,
            resize_hx: false,
            nan_transition: false,
            flip_odd_quaternions: false,
            deterministic: false,
        }
    }
}

#[derive(Debug)]
struct Broken;

impl std::fmt::Display for Broken {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("broken on purpose")
    }
}

impl std::error::Error for Broken {}

impl Models for Linear {
    fn feature_dim(&self) -> usize {
        2
    }

    fn transition(
        &mut self,
        x: &DMatrix<f64>,
        action: &[f64],
        _rate_hz: f64,
        out: &mut DMatrix<f64>,
    ) -> Result<(), ModelError> {
        if action.len() != x.nrows() {
            return Err(ModelError::InputLength {
                what: "action",
                expected: x.nrows(),
                got: action.len(),
            });
        }
        for j in 0..x.ncols() {
            for (i, u) in action.iter().enumerate() {
                let w = if self.deterministic {
                    0.0
                } else {
                    self.process.sample(&mut self.rng)
                };
                out[(i, j)] = x[(i, j)] + u + w;
            }
            if self.flip_odd_quaternions && j % 2 == 1 {
                for i in 3..7 {
                    out[(i, j)] = -out[(i, j)];
                }
            }
        }
        if self.nan_transition {
            out[(0, 0)] = f64::NAN;
        }
        Ok(())
    }

    fn sensor(
        &mut self,
        obs: &Observation<'_>,
        y_out: &mut DMatrix<f64>,
        features_out: &mut DMatrix<f64>,
    ) -> Result<(), ModelError> {
        if self.fail_sensor {
            return Err(ModelError::backend("sensor forward pass", Broken));
        }
        for j in 0..y_out.ncols() {
            for i in 0..y_out.nrows() {
                y_out[(i, j)] = obs.values[i] + self.sensor.sample(&mut self.rng);
            }
            features_out[(0, j)] = 1.0;
            features_out[(1, j)] = j as f64;
        }
        Ok(())
    }

    fn observation(
        &mut self,
        x: &DMatrix<f64>,
        hx_out: &mut DMatrix<f64>,
    ) -> Result<(), ModelError> {
        if self.resize_hx {
            *hx_out = DMatrix::zeros(1, 1);
            return Ok(());
        }
        let o = hx_out.nrows();
        hx_out.copy_from(&x.rows(0, o));
        Ok(())
    }

    fn noise(
        &mut self,
        _features: &DMatrix<f64>,
        _y: &DMatrix<f64>,
        r_out: &mut DVector<f64>,
    ) -> Result<(), ModelError> {
        r_out.fill(self.r);
        Ok(())
    }

    fn set_deterministic(&mut self, on: bool) -> Result<(), ModelError> {
        self.deterministic = on;
        Ok(())
    }

    fn reset(&mut self) {
        self.rng = ChaCha8Rng::seed_from_u64(self.seed);
    }
}

const IDENTITY_POSE: [f64; 7] = [0.1, -0.2, 0.3, 0.0, 0.0, 0.0, 1.0];

fn obs(values: &[f64]) -> Observation<'_> {
    Observation::new(values, &[1, 5, 9, 14, 18], &[true; 5])
}

fn filter(seed: u64, model_seed: u64) -> DenkfFilter<Linear> {
    let config = FilterConfig::default().with_seed(seed);
    DenkfFilter::new(config, Linear::new(model_seed, 0.01, 0.02, 4e-4)).unwrap()
}

fn position_trace(cov: &DMatrix<f64>) -> f64 {
    (0..3).map(|i| cov[(i, i)]).sum()
}

fn min_eigenvalue(m: &DMatrix<f64>) -> f64 {
    SymmetricEigen::new(m.clone())
        .eigenvalues
        .iter()
        .cloned()
        .fold(f64::INFINITY, f64::min)
}

fn assert_close(a: &DMatrix<f64>, b: &DMatrix<f64>, tol: f64) {
    assert_eq!(a.shape(), b.shape());
    let d = (a - b).amax();
    assert!(d <= tol, "max |a - b| = {d} > {tol}\na = {a}\nb = {b}");
}

// ---------------------------------------------------------------------------------------------
// enkf_update: hand-computed cases.

#[test]
fn update_hand_case_s1_o1_e2() {
    // X = [0, 2], HX = X, Y = [1, 1], r = 2.
    // mean 1; A = HA = [-1, 1]; HA HA^T/(E-1) = 2; S = 2 + 2 = 4; A HA^T/(E-1) = 2; K = 2/4 = 0.5
    // innovations Y - HX = [1, -1]; X' = [0 + 0.5, 2 - 0.5] = [0.5, 1.5]
    let x = DMatrix::from_row_slice(1, 2, &[0.0, 2.0]);
    let y = DMatrix::from_row_slice(1, 2, &[1.0, 1.0]);
    let r = DVector::from_vec(vec![2.0]);
    let out = enkf_update(&x, &x, &y, &r).unwrap();
    assert_eq!(out, DMatrix::from_row_slice(1, 2, &[0.5, 1.5]));
}

#[test]
fn update_hand_case_s2_o1_e3() {
    // X = [[0, 1, 2], [0, 0, 3]], HX = first row, Y = [1, 1, 1], r = 1.
    // mean(X) = (1, 1); A = [[-1, 0, 1], [-1, -1, 2]]; HA = [-1, 0, 1]
    // HA HA^T/2 = 1; S = 2; A HA^T/2 = (2/2, 3/2) = (1, 1.5); K = (0.5, 0.75)
    // innovations = [1, 0, -1]
    // X' = [[0.5, 1, 1.5], [0.75, 0, 2.25]]
    let x = DMatrix::from_row_slice(2, 3, &[0.0, 1.0, 2.0, 0.0, 0.0, 3.0]);
    let hx = DMatrix::from_row_slice(1, 3, &[0.0, 1.0, 2.0]);
    let y = DMatrix::from_row_slice(1, 3, &[1.0, 1.0, 1.0]);
    let r = DVector::from_vec(vec![1.0]);
    let out = enkf_update(&x, &hx, &y, &r).unwrap();
    let expected = DMatrix::from_row_slice(2, 3, &[0.5, 1.0, 1.5, 0.75, 0.0, 2.25]);
    assert_close(&out, &expected, 1e-15);
}

#[test]
fn update_hand_case_s1_o2_e3() {
    // X = [0, 1, 2]; HX = [[0, 1, 2], [1, -2, 1]]; Y = [[1, 1, 1], [0, 0, 0]]; r = (1, 1).
    // HA = [[-1, 0, 1], [1, -2, 1]] (rows orthogonal); HA HA^T/2 = diag(1, 3); S = diag(2, 4)
    // A HA^T/2 = (1, 0); K = (1/2, 0); innovations row 0 = [1, 0, -1]
    // X' = [0.5, 1, 1.5]
    let x = DMatrix::from_row_slice(1, 3, &[0.0, 1.0, 2.0]);
    let hx = DMatrix::from_row_slice(2, 3, &[0.0, 1.0, 2.0, 1.0, -2.0, 1.0]);
    let y = DMatrix::from_row_slice(2, 3, &[1.0, 1.0, 1.0, 0.0, 0.0, 0.0]);
    let r = DVector::from_vec(vec![1.0, 1.0]);
    let out = enkf_update(&x, &hx, &y, &r).unwrap();
    assert_close(
        &out,
        &DMatrix::from_row_slice(1, 3, &[0.5, 1.0, 1.5]),
        1e-15,
    );
}

#[test]
fn update_in_place_matches_pure_and_reports_no_jitter() {
    let x0 = DMatrix::from_row_slice(2, 3, &[0.0, 1.0, 2.0, 0.0, 0.0, 3.0]);
    let hx = DMatrix::from_row_slice(1, 3, &[0.0, 1.0, 2.0]);
    let y = DMatrix::from_row_slice(1, 3, &[1.0, 1.0, 1.0]);
    let r = DVector::from_vec(vec![1.0]);
    let mut ws = UpdateWorkspace::new(2, 1, 3).unwrap();
    let mut x = x0.clone();
    let info = ws.update_in_place(&mut x, &hx, &y, &r).unwrap();
    assert_eq!(info.attempts, 1);
    assert_eq!(info.jitter, 0.0);
    assert_eq!(info.jitter_eps, 0.0);
    assert_eq!(x, enkf_update(&x0, &hx, &y, &r).unwrap());
    // S = 2, K^T = (0.5, 0.75)
    assert_eq!(ws.innovation_covariance()[(0, 0)], 2.0);
    assert_close(
        ws.gain_transposed(),
        &DMatrix::from_row_slice(1, 2, &[0.5, 0.75]),
        1e-15,
    );
}

#[test]
fn update_in_place_does_not_allocate() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let n = Normal::new(0.0, 1.0).unwrap();
    let (s, o, e) = (7, 7, 32);
    let x0 = DMatrix::from_fn(s, e, |_, _| n.sample(&mut rng));
    let hx = DMatrix::from_fn(o, e, |_, _| n.sample(&mut rng));
    let y = DMatrix::from_fn(o, e, |_, _| n.sample(&mut rng));
    let r = DVector::from_element(o, 0.1);
    let mut ws = UpdateWorkspace::new(s, o, e).unwrap();
    let mut x = x0.clone();
    // The counter does count (guards against a silently broken allocator hook).
    assert!(allocations_during(|| drop(std::hint::black_box(vec![1u8; 3]))) > 0);
    let allocs = allocations_during(|| {
        for _ in 0..10 {
            x.copy_from(&x0);
            ws.update_in_place(&mut x, &hx, &y, &r).unwrap();
        }
    });
    assert_eq!(allocs, 0);
}

// ---------------------------------------------------------------------------------------------
// enkf_update against a dense reference (an inverse by LU with partial pivoting, in this test
// only; nalgebra's closed-form 4 x 4 inverse loses 1e-7 on an S of condition 4500, the case in
// filter_core.proptest-regressions, where the Cholesky update agrees with 50-digit arithmetic).

fn reference_update(
    x: &DMatrix<f64>,
    hx: &DMatrix<f64>,
    y: &DMatrix<f64>,
    r: &DVector<f64>,
) -> DMatrix<f64> {
    let e = x.ncols() as f64;
    let ones = DMatrix::from_element(x.ncols(), x.ncols(), 1.0 / e);
    let a = x - x * &ones; // A = X - mean(X)
    let ha = hx - hx * &ones; // HA = HX - mean(HX)
    let s = &ha * ha.transpose() / (e - 1.0) + DMatrix::from_diagonal(r); // S
    let k = &a * ha.transpose() * s.lu().try_inverse().unwrap() / (e - 1.0); // K
    x + k * (y - hx)
}

type UpdateCase = (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>, DVector<f64>);

fn update_case() -> impl Strategy<Value = UpdateCase> {
    (1usize..6, 1usize..6, 2usize..12).prop_flat_map(|(s, o, e)| {
        (
            prop::collection::vec(-10.0..10.0f64, s * e),
            prop::collection::vec(-10.0..10.0f64, o * e),
            prop::collection::vec(-10.0..10.0f64, o * e),
            prop::collection::vec(0.05..5.0f64, o),
        )
            .prop_map(move |(xv, hv, yv, rv)| {
                (
                    DMatrix::from_vec(s, e, xv),
                    DMatrix::from_vec(o, e, hv),
                    DMatrix::from_vec(o, e, yv),
                    DVector::from_vec(rv),
                )
            })
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn update_matches_dense_reference((x, hx, y, r) in update_case()) {
        let ours = enkf_update(&x, &hx, &y, &r).unwrap();
        let reference = reference_update(&x, &hx, &y, &r);
        let scale = 1.0 + reference.amax();
        prop_assert!((&ours - &reference).amax() <= 1e-9 * scale,
            "ours {} reference {}", ours, reference);
    }

    #[test]
    fn update_leaves_mean_unchanged_for_zero_mean_innovations(
        (x, hx, _y, r) in update_case()
    ) {
        // Y = HX gives zero innovations: the members must not move.
        let out = enkf_update(&x, &hx, &hx, &r).unwrap();
        prop_assert_eq!(out, x);
    }
}

// ---------------------------------------------------------------------------------------------
// enkf_update error cases.

fn good() -> UpdateCase {
    (
        DMatrix::from_row_slice(2, 3, &[0.0, 1.0, 2.0, 0.0, 0.0, 3.0]),
        DMatrix::from_row_slice(1, 3, &[0.0, 1.0, 2.0]),
        DMatrix::from_row_slice(1, 3, &[1.0, 1.0, 1.0]),
        DVector::from_vec(vec![1.0]),
    )
}

#[test]
fn update_rejects_every_shape_mismatch() {
    let (x, hx, y, r) = good();
    let shape_err = |res: Result<DMatrix<f64>, FilterError>, name: &str| match res {
        Err(FilterError::ShapeMismatch { what, .. }) => assert_eq!(what, name),
        other => panic!("expected ShapeMismatch({name}), got {other:?}"),
    };
    // hx with the wrong number of members
    shape_err(enkf_update(&x, &DMatrix::zeros(1, 2), &y, &r), "hx");
    // y with the wrong number of rows / members
    shape_err(enkf_update(&x, &hx, &DMatrix::zeros(2, 3), &r), "y_samples");
    shape_err(enkf_update(&x, &hx, &DMatrix::zeros(1, 4), &r), "y_samples");
    // r of the wrong length
    shape_err(
        enkf_update(&x, &hx, &y, &DVector::from_vec(vec![1.0, 1.0])),
        "r_diag",
    );
    shape_err(enkf_update(&x, &hx, &y, &DVector::zeros(0)), "r_diag");

    // the in-place variant checks x against its workspace too
    let mut ws = UpdateWorkspace::new(2, 1, 3).unwrap();
    let mut wrong_x = DMatrix::zeros(3, 3);
    assert!(matches!(
        ws.update_in_place(&mut wrong_x, &hx, &y, &r),
        Err(FilterError::ShapeMismatch { what: "x", .. })
    ));
    let mut x2 = x.clone();
    assert!(matches!(
        ws.update_in_place(&mut x2, &DMatrix::zeros(2, 3), &y, &r),
        Err(FilterError::ShapeMismatch { what: "hx", .. })
    ));
    assert!(matches!(
        ws.update_in_place(&mut x2, &hx, &DMatrix::zeros(1, 2), &r),
        Err(FilterError::ShapeMismatch { what: "y", .. })
    ));
    assert!(matches!(
        ws.update_in_place(&mut x2, &hx, &y, &DVector::zeros(2)),
        Err(FilterError::ShapeMismatch { what: "r", .. })
    ));
    assert_eq!(x2, x, "a refused update leaves x unchanged");
}

#[test]
fn update_rejects_small_ensembles_and_empty_dims() {
    let x = DMatrix::from_row_slice(1, 1, &[1.0]);
    let r = DVector::from_vec(vec![1.0]);
    assert!(matches!(
        enkf_update(&x, &x, &x, &r),
        Err(FilterError::EnsembleTooSmall { size: 1 })
    ));
    let x0 = DMatrix::<f64>::zeros(1, 0);
    assert!(matches!(
        enkf_update(&x0, &x0, &x0, &r),
        Err(FilterError::EnsembleTooSmall { size: 0 })
    ));
    let empty_s = DMatrix::<f64>::zeros(0, 3);
    let hx = DMatrix::from_row_slice(1, 3, &[0.0, 1.0, 2.0]);
    assert!(matches!(
        enkf_update(&empty_s, &hx, &hx, &r),
        Err(FilterError::EmptyDimension { what: "state_dim" })
    ));
    let empty_o = DMatrix::<f64>::zeros(0, 3);
    assert!(matches!(
        enkf_update(&hx, &empty_o, &empty_o, &DVector::zeros(0)),
        Err(FilterError::EmptyDimension { what: "obs_dim" })
    ));
}

#[test]
fn update_rejects_non_finite_inputs() {
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let (x, hx, y, r) = good();
        let mut xb = x.clone();
        xb[(1, 2)] = bad;
        assert!(matches!(
            enkf_update(&xb, &hx, &y, &r),
            Err(FilterError::NonFinite { what: "x" })
        ));
        let mut hb = hx.clone();
        hb[(0, 1)] = bad;
        assert!(matches!(
            enkf_update(&x, &hb, &y, &r),
            Err(FilterError::NonFinite { what: "hx" })
        ));
        let mut yb = y.clone();
        yb[(0, 0)] = bad;
        assert!(matches!(
            enkf_update(&x, &hx, &yb, &r),
            Err(FilterError::NonFinite { what: "y" })
        ));
        let rb = DVector::from_vec(vec![bad]);
        assert!(matches!(
            enkf_update(&x, &hx, &y, &rb),
            Err(FilterError::NonFinite { what: "r" })
        ));
    }
}

#[test]
fn update_rejects_non_positive_noise() {
    let (x, _, _, _) = good();
    let hx = DMatrix::from_row_slice(2, 3, &[0.0, 1.0, 2.0, 1.0, -2.0, 1.0]);
    for bad in [0.0, -0.0, -1.0, -1e-300] {
        let r = DVector::from_vec(vec![1.0, bad]);
        match enkf_update(&x, &hx, &hx, &r) {
            Err(FilterError::NonPositiveNoise { index, value }) => {
                assert_eq!(index, 1);
                assert_eq!(value.to_bits(), bad.to_bits());
            }
            other => panic!("expected NonPositiveNoise, got {other:?}"),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The filter with the linear model.

#[test]
fn missing_observations_grow_then_shrink_the_spread() {
    let config = FilterConfig::default().with_seed(11);
    let mut f = DenkfFilter::new(config, Linear::new(5, 0.02, 0.01, 1e-4)).unwrap();
    let still = [0.0; 7];
    let init = f.step(&still, Some(obs(&IDENTITY_POSE))).unwrap();
    assert_eq!(init.kind, StepKind::Initialised);
    assert!(init.used_observation());
    let mut traces = vec![position_trace(&init.covariance)];
    for _ in 0..50 {
        let e = f.step(&still, None).unwrap();
        assert_eq!(e.kind, StepKind::Predicted);
        assert!(!e.used_observation());
        assert_eq!(e.update, None);
        assert_eq!(e.virtual_force, 0.0);
        assert!(!e.contact);
        assert_eq!(e.prior_mean, e.mean);
        traces.push(position_trace(&e.covariance));
    }
    assert!(traces[10] > traces[0]);
    assert!(traces[30] > traces[10]);
    assert!(traces[50] > traces[30]);
    let peak = traces[50];
    for _ in 0..5 {
        let e = f.step(&still, Some(obs(&IDENTITY_POSE))).unwrap();
        assert_eq!(e.kind, StepKind::Updated);
        assert!(e.used_observation());
        assert!(e.update.is_some());
        traces.push(position_trace(&e.covariance));
    }
    let last = *traces.last().unwrap();
    assert!(
        last < peak / 4.0,
        "spread {last} did not shrink from {peak}"
    );
    // and the estimate converged to the observed pose
    let p = f.estimate().unwrap().position();
    for k in 0..3 {
        assert!((p[k] - IDENTITY_POSE[k]).abs() < 0.02, "{p:?}");
    }
}

/// Inflation scales the predicted anomalies by inflation_per_s^(1 / f_s) before an update:
/// predict-only steps keep their spread, and the update trusts the observation more.
#[test]
fn inflation_acts_before_updates_and_pulls_them_to_the_observation() {
    let run = |inflation: f64| {
        let config = FilterConfig::default()
            .with_seed(3)
            .with_rate_hz(10.0)
            .with_inflation(inflation);
        let mut f = DenkfFilter::new(config, Linear::new(7, 0.0, 0.01, 1e-2)).unwrap();
        let still = [0.0; 7];
        f.step(&still, Some(obs(&IDENTITY_POSE))).unwrap();
        let before = position_trace(&f.estimate().unwrap().covariance);
        let after = position_trace(&f.step(&still, None).unwrap().covariance);
        let mut moved = IDENTITY_POSE;
        moved[0] += 0.05;
        let updated = f.step(&still, Some(obs(&moved))).unwrap().position()[0];
        (after / before, updated - IDENTITY_POSE[0])
    };
    let (grow_1, pulled_1) = run(1.0);
    let (grow_100, pulled_100) = run(100.0);
    // The transition of `Linear` with no process noise keeps the spread, inflated or not.
    assert!((grow_1 - 1.0).abs() < 1e-9, "{grow_1}");
    assert!((grow_100 - 1.0).abs() < 1e-9, "{grow_100}");
    // With 100/s at 10 Hz the prior's variance is lambda^2 = 100^(2/10) = 2.5 times larger at
    // the update: the gain, and so the pull toward the observation, grows.
    assert!(pulled_1 > 0.0 && pulled_1 < 0.05, "{pulled_1}");
    assert!(pulled_100 > pulled_1 * 1.1, "{pulled_100} vs {pulled_1}");
}

fn run_sequence(f: &mut DenkfFilter<Linear>, steps: usize) -> Vec<(Vec<u64>, Vec<u64>)> {
    let mut out = Vec::new();
    let mut pose = IDENTITY_POSE;
    for t in 0..steps {
        let action = [0.001 * t as f64, -0.002, 0.0005, 0.001, -0.001, 0.0, 0.0];
        for (p, a) in pose.iter_mut().zip(action.iter()) {
            *p += a;
        }
        let o = if t % 3 == 2 { None } else { Some(obs(&pose)) };
        let e = f.step(&action, o).unwrap();
        out.push((
            e.mean.iter().map(|v| v.to_bits()).collect(),
            e.members.iter().map(|v| v.to_bits()).collect(),
        ));
    }
    out
}

#[test]
fn same_seed_is_bit_identical_and_different_seed_differs() {
    let a = run_sequence(&mut filter(1, 2), 30);
    let b = run_sequence(&mut filter(1, 2), 30);
    assert_eq!(a, b);
    let c = run_sequence(&mut filter(9, 2), 30);
    assert_ne!(a[0], c[0], "the filter seed changes the initial draw");
    assert_ne!(a[29], c[29]);
}

#[test]
fn reset_repeats_a_fresh_run() {
    let mut f = filter(4, 4);
    let first = run_sequence(&mut f, 12);
    f.reset();
    assert_eq!(f.state(), FilterState::Uninitialised);
    assert!(f.estimate().is_none());
    let again = run_sequence(&mut f, 12);
    assert_eq!(first, again);
}

#[test]
fn covariances_stay_symmetric_and_psd_over_a_random_run() {
    // Non-identity normalisation: positions around 0.5 m with std 0.05 m.
    let norm = Normalisation::new(
        vec![0.5, 0.0, 0.4, 0.0, 0.0, 0.0, 0.9],
        vec![0.05, 0.05, 0.05, 0.3, 0.3, 0.3, 0.1],
    );
    let config = FilterConfig::default()
        .with_seed(21)
        .with_normalisation(norm)
        .with_initial_spread(vec![0.3; 7]);
    let mut f = DenkfFilter::new(config, Linear::new(8, 0.05, 0.1, 0.01)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let n = Normal::new(0.0, 0.1).unwrap();
    let mut z = [0.0; 7];
    f.step(&z, Some(obs(&z))).unwrap();
    for t in 0..200 {
        let action: Vec<f64> = (0..7).map(|_| n.sample(&mut rng)).collect();
        for (zi, a) in z.iter_mut().zip(&action) {
            *zi += a;
        }
        let o = if t % 4 == 3 { None } else { Some(obs(&z)) };
        let e = f.step(&action, o).unwrap();
        let c = &e.covariance;
        assert_eq!(c, &c.transpose(), "covariance exactly symmetric");
        assert!(min_eigenvalue(c) >= -1e-12);
        let pc = DMatrix::from_fn(6, 6, |r, k| e.pose_covariance[(r, k)]);
        assert_eq!(pc, pc.transpose(), "pose covariance exactly symmetric");
        assert!(min_eigenvalue(&pc) >= -1e-12);
        let q = e.orientation();
        let norm: f64 = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!((norm - 1.0).abs() < 1e-12);
        for j in 0..e.ensemble_size {
            let qj: f64 = (3..7).map(|i| e.members[(i, j)] * e.mean[i]).sum();
            assert!(qj >= 0.0, "member {j} on the mean's hemisphere");
        }
        let rm = e.pose_covariance_row_major();
        assert_eq!(rm[1], rm[6]);
        assert_eq!(rm[35], e.pose_covariance[(5, 5)]);
    }
}

#[test]
fn quaternion_average_handles_both_hemispheres() {
    // Rotations about z by 0.2 and 0.4 rad, each present as q and -q.
    let qz = |a: f64| [0.0, 0.0, (a / 2.0).sin(), (a / 2.0).cos()];
    let (q1, q2) = (qz(0.2), qz(0.4));
    let neg = |q: [f64; 4]| [-q[0], -q[1], -q[2], -q[3]];
    let cols = [q1, neg(q1), neg(q2), q2, neg(q1)];
    let mut m = DMatrix::from_fn(4, cols.len(), |i, j| cols[j][i]);
    let mean = average_quaternions(&mut m, 0).unwrap();
    // Aligned members: 3 x q1 and 2 x q2; the renormalised average of those.
    let mut expected = [0.0; 4];
    for k in 0..4 {
        expected[k] = 3.0 * q1[k] + 2.0 * q2[k];
    }
    let n: f64 = expected.iter().map(|v| v * v).sum::<f64>().sqrt();
    let s = if mean[3] < 0.0 { -1.0 } else { 1.0 };
    for k in 0..4 {
        assert!((s * mean[k] - expected[k] / n).abs() < 1e-14, "{mean:?}");
    }
    assert!((mean.iter().map(|v| v * v).sum::<f64>() - 1.0).abs() < 1e-14);
    for j in 0..m.ncols() {
        let d: f64 = (0..4).map(|k| m[(k, j)] * mean[k]).sum();
        assert!(d > 0.0, "member {j} flipped onto the mean's hemisphere");
    }
    // A rotation of about 0.28 rad about z, as expected.
    let angle = 2.0 * mean[2].abs().atan2(mean[3].abs());
    assert!((angle - 0.28).abs() < 1e-3);
}

#[test]
fn quaternion_average_refuses_a_degenerate_set() {
    // Unit members always have a non-zero aligned sum; zero "quaternions" do not.
    let mut m = DMatrix::<f64>::zeros(4, 3);
    assert!(matches!(
        average_quaternions(&mut m, 0),
        Err(FilterError::DegenerateQuaternion { .. })
    ));
    let mut short = DMatrix::<f64>::zeros(3, 3);
    assert!(matches!(
        average_quaternions(&mut short, 0),
        Err(FilterError::ShapeMismatch { .. })
    ));
}

#[test]
fn members_flipped_to_minus_q_give_the_same_estimate() {
    let mk = |flip: bool| {
        let config = FilterConfig::default().with_seed(3);
        let mut m = Linear::new(6, 0.02, 0.01, 1e-4);
        m.flip_odd_quaternions = flip;
        let mut f = DenkfFilter::new(config, m).unwrap();
        // Near the w = 0 boundary: 180 degrees about an axis close to z.
        f.initialise_at_pose([0.0, 0.0, 0.5], [0.05, 0.0, 1.0, 0.02])
            .unwrap();
        f.step(&[0.0; 7], None).unwrap().clone()
    };
    let (a, b) = (mk(false), mk(true));
    let dot: f64 = (3..7).map(|i| a.mean[i] * b.mean[i]).sum();
    assert!((dot.abs() - 1.0).abs() < 1e-12);
    for r in 0..6 {
        for c in 0..6 {
            assert!((a.pose_covariance[(r, c)] - b.pose_covariance[(r, c)]).abs() < 1e-12);
        }
    }
    assert_close(&a.covariance, &b.covariance, 1e-12);
}

#[test]
fn pose_covariance_of_known_rotations() {
    // Two members at the same position, rotated +-0.1 rad about x from identity: the mean is
    // identity, r = (+-0.1, 0, 0), so var(rot_x) = (0.01 + 0.01) / (2 - 1) = 0.02, rest 0.
    let (s, c) = (0.05f64.sin(), 0.05f64.cos());
    #[rustfmt::skip]
    let members = DMatrix::from_row_slice(7, 2, &[
        0.0, 0.0, // x
        0.0, 0.0, // y
        0.0, 0.0, // z
        s, -s,    // qx
        0.0, 0.0, // qy
        0.0, 0.0, // qz
        c, c,     // qw
    ]);
    let pc = pose_covariance(&members, 0, 3, [0.0; 3], [0.0, 0.0, 0.0, 1.0]);
    for r in 0..6 {
        for k in 0..6 {
            let expected = if (r, k) == (3, 3) { 0.02 } else { 0.0 };
            assert!((pc[(r, k)] - expected).abs() < 1e-15, "{pc}");
        }
    }
    // A zero-spread ensemble has zero pose covariance and the given orientation.
    let config = FilterConfig::default()
        .with_ensemble_size(2)
        .with_initial_spread(vec![0.0; 7]);
    let mut f = DenkfFilter::new(config, Linear::new(0, 0.0, 0.0, 1.0)).unwrap();
    let e = f
        .initialise_at_pose([0.0; 3], [0.0, 0.0, 0.0, 1.0])
        .unwrap();
    assert_eq!(e.pose_covariance, nalgebra::Matrix6::zeros());
    assert_eq!(e.orientation(), [0.0, 0.0, 0.0, 1.0]);
}

#[test]
fn virtual_force_of_a_known_residual() {
    // residual (0.010, -0.020, 0.005) m and qx 0.001 -> (10, -20, 5) mm and 0.001:
    // ||.||_10 = (10^10 + 20^10 + 5^10 + 0.001^10)^(1/10) = 20 (1 + 2^-10 + 4^-10)^(1/10)
    //          = 20.001954172896586...
    let residual = [0.010, -0.020, 0.005, 0.001, 0.0, 0.0, 0.0];
    let d = scaled_minkowski_norm(&residual, POSITION_ROWS, 1000.0, 10.0);
    assert!((d - 20.001954172896586).abs() < 1e-9, "{d}");
    // p = 2, unscaled: sqrt(1e-4 + 4e-4 + 0.25e-4 + 1e-6)
    let d2 = minkowski_norm(&residual, 2.0);
    assert!((d2 - (5.26e-4f64).sqrt()).abs() < 1e-15);
}

#[test]
fn virtual_force_and_contact_in_the_filter() {
    let config = FilterConfig::default()
        .with_seed(2)
        .with_contact_threshold(3.0);
    let mut f = DenkfFilter::new(config, Linear::new(2, 0.002, 0.002, 1e-5)).unwrap();
    let still = [0.0; 7];
    f.step(&still, Some(obs(&IDENTITY_POSE))).unwrap();
    for _ in 0..10 {
        f.step(&still, Some(obs(&IDENTITY_POSE))).unwrap();
    }
    // At rest: the correction is small, the innovation as the filter expects it: no contact.
    let e = f.step(&still, Some(obs(&IDENTITY_POSE))).unwrap();
    assert!(e.virtual_force < 50.0, "{}", e.virtual_force);
    assert!(e.contact_score < 3.0, "{}", e.contact_score);
    assert!(!e.contact);
    // A push: the sensor sees the tip 0.2 m away while the prediction stays put.
    let mut pushed = IDENTITY_POSE;
    pushed[0] += 0.2;
    let e = f.step(&still, Some(obs(&pushed))).unwrap();
    assert_eq!(e.kind, StepKind::Updated);
    for i in 0..7 {
        let expected = e.mean[i] - e.prior_mean[i];
        assert!((e.residual[i] - expected).abs() < 1e-15);
    }
    let d = scaled_minkowski_norm(e.residual.as_slice(), 0..3, 1000.0, 10.0);
    assert_eq!(e.virtual_force, d);
    // The gain K ~ P / (P + R) moves the mean part of the way: tens of mm.
    assert!(e.virtual_force > 50.0, "{}", e.virtual_force);
    // The innovation is many of its standard deviations: the contact score flags it.
    assert!(e.contact_score > 3.0, "{}", e.contact_score);
    assert!(e.contact);
    // A step without an observation holds the score.
    let held = e.contact_score;
    let e = f.step(&still, None).unwrap();
    assert_eq!(e.contact_score, held);
}

/// The linear model with a free-motion model: g is a fixed position, and the commands it was
/// last given are kept.
#[derive(Debug)]
struct WithFreeMotion {
    inner: Linear,
    g: [f64; 3],
    /// The per-step std it gives (`None`: it leaves the spec's `residual_std`).
    std: Option<[f64; 3]>,
    commands: Vec<f64>,
    fail: bool,
}

const FREE_MOTION_STD: [f64; 3] = [0.1, 0.2, 0.4];

impl Models for WithFreeMotion {
    fn feature_dim(&self) -> usize {
        self.inner.feature_dim()
    }
    fn transition(
        &mut self,
        x: &DMatrix<f64>,
        action: &[f64],
        rate_hz: f64,
        out: &mut DMatrix<f64>,
    ) -> Result<(), ModelError> {
        self.inner.transition(x, action, rate_hz, out)
    }
    fn sensor(
        &mut self,
        obs: &Observation<'_>,
        y_out: &mut DMatrix<f64>,
        features_out: &mut DMatrix<f64>,
    ) -> Result<(), ModelError> {
        self.inner.sensor(obs, y_out, features_out)
    }
    fn observation(&mut self, x: &DMatrix<f64>, hx: &mut DMatrix<f64>) -> Result<(), ModelError> {
        self.inner.observation(x, hx)
    }
    fn noise(
        &mut self,
        f: &DMatrix<f64>,
        y: &DMatrix<f64>,
        r: &mut DVector<f64>,
    ) -> Result<(), ModelError> {
        self.inner.noise(f, y, r)
    }
    fn free_motion_spec(&self) -> Option<FreeMotionSpec> {
        Some(FreeMotionSpec {
            lags_s: vec![0.0, 0.2],
            action_dim: 7,
            residual_std: FREE_MOTION_STD,
        })
    }
    fn free_motion(
        &mut self,
        commands: &[f64],
        position: &mut [f64; 3],
        std: &mut [f64; 3],
    ) -> Result<(), ModelError> {
        if self.fail {
            return Err(ModelError::backend("free motion", Broken));
        }
        assert_eq!(*std, FREE_MOTION_STD, "std holds residual_std on entry");
        self.commands = commands.to_vec();
        *position = self.g;
        if let Some(v) = self.std {
            *std = v;
        }
        Ok(())
    }
}

#[test]
fn the_contact_score_measures_the_estimate_against_the_free_motion_model() {
    // 10 Hz, no smoothing: the score is sqrt(sum(((xbar - g) / sigma)^2) / 3) every step.
    let config = FilterConfig::default()
        .with_seed(3)
        .with_contact_window(0.0)
        .with_contact_threshold(2.0);
    let models = WithFreeMotion {
        inner: Linear::new(3, 0.001, 0.001, 1e-4),
        g: [0.1, -0.2, 0.3],
        std: None,
        commands: vec![],
        fail: false,
    };
    let mut f = DenkfFilter::new(config, models).unwrap();
    let expected = |f: &DenkfFilter<WithFreeMotion>| {
        let x = f.members_model_units();
        let g = f.models().g;
        let sigma = f.models().std.unwrap_or(FREE_MOTION_STD);
        let d2: f64 = (0..3)
            .map(|i| ((x.row(i).mean() - g[i]) / sigma[i]).powi(2))
            .sum();
        (d2 / 3.0).sqrt()
    };
    let action = |k: usize| {
        let mut a = [0.0; 7];
        a[6] = k as f64 * 1e-6;
        a
    };
    f.step(&action(0), Some(obs(&IDENTITY_POSE))).unwrap();
    for k in 1..6 {
        let e = f.step(&action(k), Some(obs(&IDENTITY_POSE))).unwrap();
        let (score, contact) = (e.contact_score, e.contact);
        assert!((score - expected(&f)).abs() < 1e-9, "{score}");
        assert!(!contact, "the estimate sits on g: {score}");
        // g read the step's command and the one 0.2 s (2 steps) back, clamped at the first.
        let c = &f.models().commands;
        assert_eq!(c[6], action(k)[6]);
        assert_eq!(c[13], action(k.saturating_sub(2))[6]);
    }
    // Steps without an observation are scored too: a push holds the estimate away from g.
    f.models_mut().g = [0.1 - 0.6, -0.2, 0.3];
    let e = f.step(&action(6), None).unwrap();
    let (kind, held, contact) = (e.kind, e.contact_score, e.contact);
    assert_eq!(kind, StepKind::Predicted);
    assert!(held > 2.0 && contact, "{held}");
    assert!((held - expected(&f)).abs() < 1e-9);
    // A model that gives its per-step std is scored in that unit: the same gap at a quarter of
    // the std scores four times as high; a std that is no std (0, NaN) falls back to the constant.
    f.models_mut().std = Some(FREE_MOTION_STD.map(|s| s / 4.0));
    let sharp = f.step(&action(6), None).unwrap().contact_score;
    assert!((sharp - expected(&f)).abs() < 1e-9, "{sharp}");
    assert!(sharp > 3.0 * held, "{sharp} vs {held}");
    f.models_mut().std = Some([0.1, f64::NAN, 0.0]);
    let fallback = f.step(&action(6), None).unwrap().contact_score;
    f.models_mut().std = None;
    assert!((fallback - expected(&f)).abs() < 1e-9, "{fallback}");
    let held = fallback;
    // A failing free-motion model holds the score.
    f.models_mut().fail = true;
    f.models_mut().g = [0.1, -0.2, 0.3];
    let e = f.step(&action(7), None).unwrap();
    assert_eq!(e.contact_score, held);
    // A reset forgets the commands: the first step after it reads its own command at every lag.
    f.models_mut().fail = false;
    f.reset();
    f.step(&action(100), Some(obs(&IDENTITY_POSE))).unwrap();
    f.step(&action(101), Some(obs(&IDENTITY_POSE))).unwrap();
    let c = &f.models().commands;
    assert_eq!((c[6], c[13]), (action(101)[6], action(100)[6]));

    // With the innovation as the reference the free-motion model is never called.
    let config = FilterConfig::default().with_contact_reference(ContactReference::Innovation);
    let models = WithFreeMotion {
        inner: Linear::new(3, 0.001, 0.001, 1e-4),
        g: [0.0; 3],
        std: None,
        commands: vec![],
        fail: true,
    };
    let mut f = DenkfFilter::new(config, models).unwrap();
    for k in 0..4 {
        f.step(&action(k), Some(obs(&IDENTITY_POSE))).unwrap();
    }
    assert!(f.models().commands.is_empty());
    assert!(
        f.estimate().unwrap().contact_score > 0.0,
        "scored by the innovation"
    );
}

#[test]
fn the_filter_flags_contact_against_the_threshold_at_its_rate() {
    // Thresholds per rate: the filter's is the table's at its rate, and follows a rate change;
    // the flag is the score above it.
    let config = FilterConfig::default()
        .with_rate_hz(10.0)
        .with_contact_window(0.0)
        .with_contact_threshold_by_rate(vec![(5.0, 1e6), (10.0, 1e-9), (40.0, 1e6)]);
    let models = WithFreeMotion {
        inner: Linear::new(3, 0.001, 0.001, 1e-4),
        g: [0.5, -0.2, 0.3],
        std: None,
        commands: vec![],
        fail: false,
    };
    let mut f = DenkfFilter::new(config, models).unwrap();
    assert_eq!(f.contact_threshold(), 1e-9);
    f.step(&[0.0; 7], Some(obs(&IDENTITY_POSE))).unwrap();
    let e = f.step(&[0.0; 7], None).unwrap();
    assert!(e.contact_score > 1e-9 && e.contact, "{}", e.contact_score);
    f.set_rate_hz(40.0).unwrap();
    assert_eq!(f.contact_threshold(), 1e6);
    let e = f.step(&[0.0; 7], None).unwrap();
    assert!(!e.contact, "{} against 1e6", e.contact_score);
}

#[test]
fn refused_observations_leave_the_prediction_standing() {
    let mut f = filter(1, 1);
    let still = [0.0; 7];
    f.step(&still, Some(obs(&IDENTITY_POSE))).unwrap();

    // A non-finite observation.
    let mut bad = IDENTITY_POSE;
    bad[2] = f64::NAN;
    let e = f.step(&still, Some(obs(&bad))).unwrap();
    assert_eq!(e.kind, StepKind::Rejected);
    assert!(!e.used_observation());
    assert_eq!(e.mean, e.prior_mean);
    assert!(matches!(
        f.last_rejection(),
        Some(FilterError::NonFinite {
            what: "observation"
        })
    ));

    // A failing sensor model: the typed source is kept.
    f.models_mut().fail_sensor = true;
    let e = f.step(&still, Some(obs(&IDENTITY_POSE))).unwrap();
    assert_eq!(e.kind, StepKind::Rejected);
    match f.last_rejection() {
        Some(
            err @ FilterError::Model {
                stage: ModelStage::Sensor,
                source,
            },
        ) => {
            assert!(matches!(source, ModelError::Backend { .. }));
            assert!(std::error::Error::source(err).is_some());
        }
        other => panic!("unexpected {other:?}"),
    }
    f.models_mut().fail_sensor = false;

    // A model that resizes its output buffer is refused, and the next step works again.
    f.models_mut().resize_hx = true;
    f.step(&still, Some(obs(&IDENTITY_POSE))).unwrap();
    assert!(matches!(
        f.last_rejection(),
        Some(FilterError::ModelOutputShape {
            stage: ModelStage::Observation,
            expected: (7, 32),
            got: (1, 1)
        })
    ));
    f.models_mut().resize_hx = false;
    let e = f.step(&still, Some(obs(&IDENTITY_POSE))).unwrap();
    assert_eq!(e.kind, StepKind::Updated);
    assert!(f.last_rejection().is_none());
}

#[test]
fn step_errors_and_recovery() {
    let mut f = filter(1, 1);
    assert!(matches!(
        f.step(&[0.0; 7], None),
        Err(FilterError::NotInitialised)
    ));
    f.step(&[0.0; 7], Some(obs(&IDENTITY_POSE))).unwrap();
    let before = f.members_model_units().clone();

    // A non-finite action or a model refusing the action leave the filter as it was.
    assert!(matches!(
        f.step(&[f64::NAN; 7], None),
        Err(FilterError::NonFinite { what: "action" })
    ));
    assert!(matches!(
        f.step(&[0.0; 3], None),
        Err(FilterError::Model {
            stage: ModelStage::Transition,
            source: ModelError::InputLength { .. }
        })
    ));
    assert_eq!(f.members_model_units(), &before);
    assert_eq!(f.state(), FilterState::Running);

    // A non-finite ensemble drops it; the next observation re-initialises.
    f.models_mut().nan_transition = true;
    assert!(matches!(
        f.step(&[0.0; 7], None),
        Err(FilterError::NonFiniteEnsemble { after: "predict" })
    ));
    assert_eq!(f.state(), FilterState::Uninitialised);
    f.models_mut().nan_transition = false;
    let e = f.step(&[0.0; 7], Some(obs(&IDENTITY_POSE))).unwrap();
    assert_eq!(e.kind, StepKind::Initialised);
    assert_eq!(e.step, 0);
}

#[test]
fn config_is_validated() {
    let model = || Linear::new(0, 0.01, 0.01, 0.01);
    let bad = |c: FilterConfig| DenkfFilter::new(c, model()).unwrap_err();
    assert!(matches!(
        bad(FilterConfig::default().with_ensemble_size(1)),
        FilterError::EnsembleTooSmall { size: 1 }
    ));
    let field = |e: FilterError| match e {
        FilterError::InvalidConfig { field, .. } => field,
        other => panic!("{other:?}"),
    };
    assert_eq!(
        field(bad(FilterConfig::default().with_dims(6, 6))),
        "state_dim"
    );
    assert_eq!(
        field(bad(FilterConfig::default().with_normalisation(
            Normalisation::new(vec![0.0; 7], vec![0.0; 7])
        ))),
        "normalisation"
    );
    assert_eq!(
        field(bad(
            FilterConfig::default().with_normalisation(Normalisation::identity(6))
        )),
        "normalisation"
    );
    assert_eq!(
        field(bad(
            FilterConfig::default().with_initial_spread(vec![-1.0; 7])
        )),
        "initial_spread"
    );
    assert_eq!(
        field(bad(FilterConfig::default().with_rate_hz(0.0))),
        "rate_hz"
    );
    assert_eq!(
        field(bad(FilterConfig::default().with_inflation(0.9))),
        "inflation_per_s"
    );
    assert_eq!(
        field(bad(FilterConfig::default().with_virtual_force_p(0.5))),
        "virtual_force_p"
    );
    assert_eq!(
        field(bad(FilterConfig::default().with_virtual_force_p(f64::NAN))),
        "virtual_force_p"
    );
    assert_eq!(
        field(bad(FilterConfig::default().with_position_scale(0.0))),
        "position_scale"
    );
    assert_eq!(
        field(bad(FilterConfig::default().with_contact_threshold(f64::NAN))),
        "contact_threshold"
    );
    assert!(DenkfFilter::new(
        FilterConfig::default().with_virtual_force_p(f64::INFINITY),
        model()
    )
    .is_ok());
}

#[test]
fn larger_state_and_pose_initialisation() {
    // S = 8 (an extra carried row), O = 7: no initialisation from an observation.
    let config = FilterConfig::default()
        .with_dims(8, 7)
        .with_ensemble_size(2);
    let mut f = DenkfFilter::new(config, Linear::new(0, 0.01, 0.01, 0.01)).unwrap();
    assert!(matches!(
        f.step(&[0.0; 8], Some(obs(&IDENTITY_POSE))),
        Err(FilterError::CannotInitialiseFromObservation {
            state_dim: 8,
            obs_dim: 7
        })
    ));
    assert!(matches!(
        f.initialise_at_pose([0.0; 3], [0.0; 4]),
        Err(FilterError::DegenerateQuaternion { .. })
    ));
    let e = f
        .initialise_at_pose([0.1, 0.2, 0.3], [0.0, 0.0, 0.0, 2.0])
        .unwrap();
    assert_eq!(e.kind, StepKind::Initialised);
    assert_eq!(e.members.shape(), (8, 2));
    for _ in 0..3 {
        let e = f.step(&[0.0; 8], Some(obs(&IDENTITY_POSE))).unwrap();
        assert_eq!(e.kind, StepKind::Updated);
        assert_eq!(e.covariance.shape(), (8, 8));
    }
    let state = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 5.0];
    let e = f.initialise_at_state(&state).unwrap();
    assert!((e.mean[7] - 5.0).abs() < 0.5);
    assert!(matches!(
        f.initialise_at_state(&state[..7]),
        Err(FilterError::ShapeMismatch { .. })
    ));
}

#[test]
fn spread_check_flags_collapse() {
    let config = FilterConfig::default().with_initial_spread(vec![0.1; 7]);
    let mut f = DenkfFilter::new(config, Linear::new(0, 0.0, 0.0, 1e-10)).unwrap();
    let e = f.step(&[0.0; 7], Some(obs(&IDENTITY_POSE))).unwrap();
    assert!(e.check_spread(1e-3, 10.0).is_healthy());
    // Noise-free process and sensor with tiny R: the ensemble collapses onto the observation.
    for _ in 0..3 {
        f.step(&[0.0; 7], Some(obs(&IDENTITY_POSE))).unwrap();
    }
    let e = f.estimate().unwrap();
    assert!(matches!(
        e.check_spread(1e-3, 10.0),
        SpreadStatus::Collapsed { .. }
    ));
}

#[test]
fn any_ensemble_size_from_two() {
    for size in [2, 3, 5, 64] {
        let config = FilterConfig::default().with_ensemble_size(size);
        let mut f = DenkfFilter::new(config, Linear::new(1, 0.01, 0.01, 1e-3)).unwrap();
        f.step(&[0.0; 7], Some(obs(&IDENTITY_POSE))).unwrap();
        let e = f.step(&[0.0; 7], Some(obs(&IDENTITY_POSE))).unwrap();
        assert_eq!(e.ensemble_size, size);
        assert_eq!(e.members.ncols(), size);
        assert!(e.mean.iter().all(|v| v.is_finite()));
    }
}

#[test]
fn step_does_not_allocate_once_warm() {
    for mode in FilterMode::ALL {
        let config = FilterConfig::default().with_seed(5).with_mode(mode);
        let f = DenkfFilter::new(config, Linear::new(5, 0.01, 0.02, 4e-4)).unwrap();
        assert_step_does_not_allocate(f, mode);
    }
}

fn assert_step_does_not_allocate(mut f: DenkfFilter<Linear>, mode: FilterMode) {
    let still = [0.0; 7];
    f.step(&still, Some(obs(&IDENTITY_POSE))).unwrap();
    f.step(&still, Some(obs(&IDENTITY_POSE))).unwrap();
    f.step(&still, None).unwrap();
    let allocs = allocations_during(|| {
        for t in 0..100 {
            let o = if t % 5 == 4 {
                None
            } else {
                Some(obs(&IDENTITY_POSE))
            };
            let e = f.step(&still, o).unwrap();
            assert!(e.mean[0].is_finite());
        }
        f.initialise_at_pose([0.0; 3], [0.0, 0.0, 0.0, 1.0])
            .unwrap();
    });
    assert_eq!(allocs, 0, "{}", mode.name());
}

// ---------------------------------------------------------------------------------------------
// The single-model baselines an evaluation compares the filter with.

fn filter_in(mode: FilterMode) -> DenkfFilter<Linear> {
    let config = FilterConfig::default().with_seed(3).with_mode(mode);
    DenkfFilter::new(config, Linear::new(4, 0.01, 0.02, 4e-4)).unwrap()
}

#[test]
fn sensor_only_follows_each_observation_and_holds_without_one() {
    let mut f = filter_in(FilterMode::SensorOnly);
    let action = [0.05; 7];
    f.step(&action, Some(obs(&IDENTITY_POSE))).unwrap();
    let moved = [0.5, -0.2, 0.3, 0.0, 0.0, 0.0, 1.0];
    let est = f.step(&action, Some(obs(&moved))).unwrap();
    assert_eq!(est.kind, StepKind::Updated);
    // The ensemble is the sensor's E samples: mean within a few sensor sigmas of the observation,
    // no transition applied (the action would add 0.05).
    assert!((est.mean[0] - 0.5).abs() < 0.02, "{}", est.mean[0]);
    let held = est.mean.clone();
    let est = f.step(&action, None).unwrap();
    assert_eq!(est.kind, StepKind::Predicted);
    assert_eq!(est.mean, held);
}

#[test]
fn open_loop_ignores_observations_after_the_first() {
    let mut f = filter_in(FilterMode::OpenLoop);
    let action = [0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    f.step(&action, Some(obs(&IDENTITY_POSE))).unwrap();
    let far = [5.0, -0.2, 0.3, 0.0, 0.0, 0.0, 1.0];
    let mut x = 0.0;
    for _ in 0..10 {
        let est = f.step(&action, Some(obs(&far))).unwrap();
        assert_eq!(est.kind, StepKind::Predicted);
        x = est.mean[0];
    }
    // Ten predictions of +0.05 from 0.1, never pulled towards x = 5.
    assert!((x - 0.6).abs() < 0.05, "{x}");
}

/// Sample mean and covariance of the columns of `x`.
fn moments(x: &DMatrix<f64>) -> (DVector<f64>, DMatrix<f64>) {
    let e = x.ncols() as f64;
    let mean = x.column_mean();
    let a = x - &mean * DMatrix::from_element(1, x.ncols(), 1.0);
    (mean, &a * a.transpose() / (e - 1.0))
}

#[test]
fn dekf_is_the_kalman_filter_on_a_linear_model() {
    // x' = x + u, h(x) = x, a noiseless sensor, R = r I: the dEKF's Jacobians are I, Q = 0, and
    // its step is the textbook Kalman update of the members' mean and covariance.
    let r = 4e-4;
    let config = FilterConfig::default()
        .with_seed(3)
        .with_mode(FilterMode::Dekf);
    let mut f = DenkfFilter::new(config, Linear::new(4, 0.0, 0.0, r)).unwrap();
    f.step(&[0.0; 7], Some(obs(&IDENTITY_POSE))).unwrap();
    f.initialise_at_pose_with_spread([0.1, -0.2, 0.3], [0.0, 0.0, 0.0, 1.0], [0.02; 3], [0.01; 3])
        .unwrap();
    let action = [0.01, 0.0, -0.01, 0.0, 0.0, 0.0, 0.0];
    for target in [
        [0.15, -0.18, 0.31, 0.0, 0.0, 0.0, 1.0],
        [0.17, -0.2, 0.29, 0.01, 0.0, 0.0, 1.0],
    ] {
        let (mu0, p0) = moments(f.members_model_units());
        let mu_pred = &mu0 + DVector::from_row_slice(&action);
        let k = &p0 * (&p0 + DMatrix::identity(7, 7) * r).try_inverse().unwrap();
        let y = DVector::from_row_slice(&target);
        let mu = &mu_pred + &k * (&y - &mu_pred);
        let p = (DMatrix::identity(7, 7) - &k) * &p0;
        let est = f.step(&action, Some(obs(&target))).unwrap();
        assert_eq!(est.kind, StepKind::Updated);
        let (got_mu, got_p) = moments(f.members_model_units());
        assert_close(
            &DMatrix::from_column_slice(7, 1, got_mu.as_slice()),
            &DMatrix::from_column_slice(7, 1, mu.as_slice()),
            1e-9,
        );
        assert_close(&got_p, &p, 1e-9);
    }
    // Without an observation the covariance is carried unchanged (Q = 0, F = I).
    let (_, before) = moments(f.members_model_units());
    assert_eq!(f.step(&action, None).unwrap().kind, StepKind::Predicted);
    let (_, after) = moments(f.members_model_units());
    assert_close(&after, &before, 1e-12);
}

#[test]
fn dekf_process_noise_comes_from_the_stochastic_transition() {
    // Predict-only steps grow P by Q, the spread of E stochastic transitions from the mean.
    let config = FilterConfig::default()
        .with_seed(3)
        .with_mode(FilterMode::Dekf);
    let mut f = DenkfFilter::new(config, Linear::new(4, 0.01, 0.02, 4e-4)).unwrap();
    f.step(&[0.0; 7], Some(obs(&IDENTITY_POSE))).unwrap();
    let (_, p0) = moments(f.members_model_units());
    for _ in 0..50 {
        f.step(&[0.0; 7], None).unwrap();
    }
    let (_, p) = moments(f.members_model_units());
    let grown = (p[(0, 0)] - p0[(0, 0)]) / 50.0;
    // Q_00 ~ 0.01^2 per step (sampled from 32 draws a step, so within a factor of 1.5 over 50).
    assert!((grown / 1e-4 - 1.0).abs() < 0.5, "{grown}");
}

#[test]
fn noise_scale_sets_how_far_each_update_trusts_the_sensor() {
    // The same prior and observation: a smaller R pulls the mean closer to the observation,
    // in every estimator that updates; 0 and non-finite scales are refused.
    let moved = [0.3, -0.2, 0.3, 0.0, 0.0, 0.0, 1.0];
    for mode in [FilterMode::Denkf, FilterMode::Dekf, FilterMode::Dpf] {
        let gap = |scale: f64| {
            let config = FilterConfig::default()
                .with_seed(3)
                .with_mode(mode)
                .with_noise_scale(scale);
            // A wide prior (r = 0.01 against a 0.1 spread), so R decides the gain.
            let mut f = DenkfFilter::new(config, Linear::new(4, 0.0, 0.0, 1e-2)).unwrap();
            f.step(&[0.0; 7], Some(obs(&IDENTITY_POSE))).unwrap();
            let est = f.step(&[0.0; 7], Some(obs(&moved))).unwrap();
            (est.mean[0] - moved[0]).abs()
        };
        let (tight, learned, loose) = (gap(0.01), gap(1.0), gap(100.0));
        assert!(
            tight < learned && learned < loose,
            "{}: {tight} {learned} {loose}",
            mode.name()
        );
    }
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let config = FilterConfig::default().with_noise_scale(bad);
        let err = DenkfFilter::new(config, Linear::new(4, 0.01, 0.02, 4e-4)).unwrap_err();
        assert!(err.to_string().contains("noise_scale"), "{bad}: {err}");
    }
}

#[test]
fn dekf_needs_room_for_its_jacobian_probes() {
    let config = FilterConfig::default()
        .with_ensemble_size(14)
        .with_mode(FilterMode::Dekf);
    let err = DenkfFilter::new(config, Linear::new(4, 0.01, 0.02, 4e-4)).unwrap_err();
    assert!(err.to_string().contains("2S + 1 = 15"), "{err}");
}

#[test]
fn dpf_follows_the_observations_reproducibly() {
    let run = |seed| {
        let config = FilterConfig::default()
            .with_seed(seed)
            .with_ensemble_size(64)
            .with_mode(FilterMode::Dpf);
        let mut f = DenkfFilter::new(config, Linear::new(4, 0.01, 0.0, 4e-4)).unwrap();
        f.step(&[0.0; 7], Some(obs(&IDENTITY_POSE))).unwrap();
        let action = [0.005, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let mut truth = IDENTITY_POSE;
        let mut errors = Vec::new();
        for _ in 0..60 {
            truth[0] += 0.005;
            let est = f.step(&action, Some(obs(&truth))).unwrap();
            assert_eq!(est.kind, StepKind::Updated);
            assert!(est.model_spread.iter().all(|s| *s > 1e-6), "collapsed");
            errors.push((est.mean[0] - truth[0]).abs());
        }
        (errors, f.members_model_units().clone())
    };
    let (errors, members) = run(3);
    // The particles stay on the observed pose (sensor 0.02 std, r = 4e-4).
    let late: f64 = errors[20..].iter().sum::<f64>() / 40.0;
    assert!(late < 0.02, "{late}");
    assert_eq!(run(3).1, members, "same seed, same particles");
    assert_ne!(run(4).1, members, "another seed, other resampling");
}

#[test]
fn sensor_only_needs_the_observation_in_state_space() {
    let config = FilterConfig::default()
        .with_dims(7, 3)
        .with_mode(FilterMode::SensorOnly);
    let err = DenkfFilter::new(config, Linear::new(4, 0.01, 0.02, 4e-4)).unwrap_err();
    assert!(err.to_string().contains("mode"), "{err}");
}

#[test]
fn pose_initialisation_with_a_given_spread() {
    // E = 4000: the sample pose covariance's diagonal is the variance asked for, within a few %.
    let config = FilterConfig::default()
        .with_ensemble_size(4000)
        .with_dims(8, 7)
        .with_initial_spread(vec![0.1; 8]);
    let mut f = DenkfFilter::new(config, Linear::new(0, 0.0, 0.0, 1.0)).unwrap();
    let pos_std = [0.01, 0.02, 0.0];
    let rot_std = [0.05, 0.0, 0.1];
    let h = 0.3f64;
    let q = [0.0, (0.5 * h).sin(), 0.0, (0.5 * h).cos()];
    let e = f
        .initialise_at_pose_with_spread([0.1, -0.2, 0.5], q, pos_std, rot_std)
        .unwrap();
    assert_eq!(e.kind, StepKind::Initialised);
    let want = [
        pos_std[0], pos_std[1], pos_std[2], rot_std[0], rot_std[1], rot_std[2],
    ];
    for (i, s) in want.iter().enumerate() {
        let var = e.pose_covariance[(i, i)];
        assert!(
            (var - s * s).abs() <= 0.08 * s * s + 1e-8,
            "axis {i}: variance {var}, expected {}",
            s * s
        );
    }
    let p = e.position();
    assert!((p[0] - 0.1).abs() < 1e-3 && (p[1] + 0.2).abs() < 2e-3);
    assert_eq!(p[2], 0.5);
    let o = e.orientation();
    let dot: f64 = (0..4).map(|k| o[k] * q[k]).sum();
    assert!(dot.abs() > 1.0 - 1e-5, "{o:?} vs {q:?}");
    // The extra row keeps its configured spread about the normalisation mean (0).
    assert!(e.mean[7].abs() < 0.01 && (e.covariance[(7, 7)] - 0.01).abs() < 1e-3);
    // Defaults: position initial_spread * std (identity: 0.1 m); rotation twice the vector part's.
    assert_eq!(f.default_pose_spread(), ([0.1; 3], [0.2; 3]));
    assert!(matches!(
        f.initialise_at_pose_with_spread([0.0; 3], q, [-1.0, 0.0, 0.0], [0.0; 3]),
        Err(FilterError::InvalidConfig { .. })
    ));
    assert!(matches!(
        f.initialise_at_pose_with_spread([0.0; 3], q, [0.0; 3], [f64::NAN, 0.0, 0.0]),
        Err(FilterError::NonFinite { .. })
    ));
}

#[test]
fn a_collapsed_ensemble_is_dropped_and_reinitialised_from_the_sensor() {
    let config = FilterConfig::default()
        .with_initial_spread(vec![0.1; 7])
        .with_spread_bounds(1e-3, 10.0);
    // Noise-free process and sensor with tiny R: the ensemble collapses onto the observation.
    let mut f = DenkfFilter::new(config, Linear::new(0, 0.0, 0.0, 1e-10)).unwrap();
    f.step(&[0.0; 7], Some(obs(&IDENTITY_POSE))).unwrap();
    let err = (0..5)
        .find_map(|_| f.step(&[0.0; 7], Some(obs(&IDENTITY_POSE))).err())
        .expect("the ensemble collapses within five updates");
    match err {
        FilterError::SpreadOutOfBounds {
            after: "update",
            status: SpreadStatus::Collapsed { std, .. },
        } => assert!(std < 1e-3, "std {std}"),
        other => panic!("expected a collapse, got {other:?}"),
    }
    assert_eq!(f.state(), FilterState::Uninitialised);
    assert!(matches!(
        f.step(&[0.0; 7], None),
        Err(FilterError::NotInitialised)
    ));
    let e = f.step(&[0.0; 7], Some(obs(&IDENTITY_POSE))).unwrap();
    assert_eq!(e.kind, StepKind::Initialised);
    assert!(e.check_spread(1e-3, 10.0).is_healthy());
}

#[test]
fn a_diverging_ensemble_is_dropped_after_the_predict_step() {
    let config = FilterConfig::default().with_spread_bounds(1e-9, 10.0);
    // Process noise of std 40 per step: the first predict leaves the healthy band.
    let mut f = DenkfFilter::new(config, Linear::new(3, 40.0, 0.01, 1e-3)).unwrap();
    f.step(&[0.0; 7], Some(obs(&IDENTITY_POSE))).unwrap();
    match f.step(&[0.0; 7], None) {
        Err(FilterError::SpreadOutOfBounds {
            after: "predict",
            status: SpreadStatus::Diverged { std, .. },
        }) => assert!(std > 10.0, "std {std}"),
        other => panic!("expected a divergence, got {other:?}"),
    }
    assert_eq!(f.state(), FilterState::Uninitialised);
    let e = f.step(&[0.0; 7], Some(obs(&IDENTITY_POSE))).unwrap();
    assert_eq!(e.kind, StepKind::Initialised);
}
