//! Tests of the ONNX-backed models (`tensegrity_denkf::onnx`) with the paper-sized test models in
//! `models/test-paper-sized/`: start-up checks and their errors, reproducibility by seed, a long
//! run with missing data, the embeddings and IMU masking inside the graphs, no allocation once
//! warm, and parity with the numpy + onnxruntime reference `tests/interop/denkf_reference.py`.
//!
//! The parity exchange: the test runs the filter for 200 steps through a recording wrapper and
//! writes, into a temporary directory, `exchange.json` (sizes, mask names) and raw little-endian
//! arrays: `start.f64` [E,S] (members after initialisation, model units), per step `actions.f64`
//! [T,A], `rates.f64` [T], `has_obs.u8` [T], `obs.f64` [T,30], `labels.f32`/`present.f32` [T,5],
//! `mask_{transition,sensor}_<name>.f32` [T,E,M] (the masks the sampler drew; zeros when the
//! sensor did not run), and the results `prior.f64` / `members.f64` [T,E,S] and `r.f64` [T,O].
//! The reference recomputes each step from Rust's previous members (one-step) and the whole run
//! from the start ensemble alone (free-run); both must agree to 1e-5 absolute in model units.

mod common;

use std::path::{Path, PathBuf};

use nalgebra::{DMatrix, DVector, SymmetricEigen};
use tensegrity_denkf::filter::{
    DenkfFilter, Estimate, FilterError, ModelError, ModelStage, Models, Observation, StepKind,
};
use tensegrity_denkf::onnx::{
    Direction, LoadError, ManifestError, OnnxModels, OnnxOptions, SessionError,
};

#[path = "common/alloc_counter.rs"]
mod alloc_counter;
use alloc_counter::allocations_during;

// ---------------------------------------------------------------------------------------------
// Helpers.

fn models_dir() -> PathBuf {
    common::root().join("models/test-paper-sized")
}

fn open(e: usize, seed: u64) -> OnnxModels {
    OnnxModels::open(
        models_dir(),
        OnnxOptions::default().with_ensemble_size(e).with_seed(seed),
    )
    .expect("loading the test models")
}

/// A copy of the test models in a temporary directory, to break.
fn copy_models() -> tempfile::TempDir {
    let tmp = tempfile::tempdir().unwrap();
    for f in std::fs::read_dir(models_dir()).unwrap() {
        let f = f.unwrap().path();
        std::fs::copy(&f, tmp.path().join(f.file_name().unwrap())).unwrap();
    }
    tmp
}

fn edit_manifest(dir: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let path = dir.join("manifest.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

fn load_err(dir: &Path) -> LoadError {
    match OnnxModels::open(dir, OnnxOptions::default().with_ensemble_size(4)) {
        Ok(_) => panic!("{} loaded, an error was expected", dir.display()),
        Err(e) => e,
    }
}

const PLACEMENTS: [[u8; 5]; 2] = [[1, 5, 9, 14, 18], [2, 6, 10, 13, 17]];

/// A deterministic synthetic step input: pressures (kPa), 5 IMUs (m/s^2, rad/s).
fn action_at(t: usize) -> [f64; 40] {
    let mut a = [0.0; 40];
    for (i, v) in a.iter_mut().enumerate() {
        *v = 100.0 + 60.0 * ((t as f64) * 0.05 + i as f64 * 0.7).sin();
    }
    a
}

fn imu_at(t: usize) -> [f64; 30] {
    let mut y = [0.0; 30];
    for k in 0..5 {
        let ph = t as f64 * 0.07 + k as f64;
        y[6 * k] = 0.8 * ph.sin();
        y[6 * k + 1] = 0.6 * (1.3 * ph).cos();
        y[6 * k + 2] = 9.81 + 0.3 * (0.7 * ph).sin();
        y[6 * k + 3] = 0.2 * (0.9 * ph).sin();
        y[6 * k + 4] = 0.15 * (1.1 * ph).cos();
        y[6 * k + 5] = 0.1 * (0.5 * ph).sin();
    }
    y
}

fn filter(e: usize, seed: u64) -> DenkfFilter<OnnxModels> {
    let models = open(e, seed);
    let config = models.filter_config();
    let mut f = DenkfFilter::new(config, models).unwrap();
    f.initialise_at_pose([0.0, 0.0, -0.55], [0.0, 0.0, 0.0, 1.0])
        .unwrap();
    f
}

fn assert_symmetric_psd(est: &Estimate) {
    let c = &est.covariance;
    assert!(c.iter().all(|v| v.is_finite()));
    assert_eq!((c - c.transpose()).amax(), 0.0, "covariance not symmetric");
    let eig = SymmetricEigen::new(c.clone());
    let scale = c.diagonal().amax().max(1e-300);
    assert!(
        eig.eigenvalues.iter().all(|l| *l >= -1e-12 * scale),
        "covariance not PSD: {:?}",
        eig.eigenvalues
    );
}

// ---------------------------------------------------------------------------------------------
// Loading and start-up errors.

#[test]
fn loads_the_paper_sized_models() {
    let m = open(8, 0);
    assert_eq!(m.ensemble_size(), 8);
    assert_eq!(m.feature_dim(), 128);
    assert_eq!(m.manifest().dims.action, 40);
    let mut t = m.input_names(ModelStage::Transition).to_vec();
    t.sort();
    assert_eq!(t, ["action", "mask_0", "mask_1", "rate_hz", "state"]);
    assert_eq!(
        m.output_names(ModelStage::Sensor),
        ["obs_latent".to_string(), "features".to_string()]
    );
    let c = m.filter_config();
    assert_eq!((c.ensemble_size, c.state_dim, c.obs_dim), (8, 7, 7));
    assert_eq!(c.normalisation.mean[2], -0.55);
}

#[test]
fn missing_manifest_names_the_path() {
    let tmp = tempfile::tempdir().unwrap();
    let e = load_err(tmp.path());
    assert!(
        matches!(e, LoadError::Manifest(ManifestError::Io { .. })),
        "{e:?}"
    );
    assert!(e.to_string().contains("manifest.json"), "{e}");
}

#[test]
fn missing_model_file_names_the_file() {
    let tmp = copy_models();
    std::fs::remove_file(tmp.path().join("sensor.onnx")).unwrap();
    let e = load_err(tmp.path());
    match &e {
        LoadError::Session(SessionError::MissingFile { stage, path }) => {
            assert_eq!(*stage, ModelStage::Sensor);
            assert!(path.ends_with("sensor.onnx"));
        }
        other => panic!("expected MissingFile, got {other:?}"),
    }
    assert!(e.to_string().contains("sensor.onnx"), "{e}");
}

#[test]
fn corrupt_model_file_names_the_file() {
    let tmp = copy_models();
    std::fs::write(tmp.path().join("noise.onnx"), b"this is not an onnx model").unwrap();
    let e = load_err(tmp.path());
    assert!(
        matches!(
            &e,
            LoadError::Session(SessionError::Load {
                stage: ModelStage::Noise,
                ..
            })
        ),
        "{e:?}"
    );
    assert!(e.to_string().contains("noise.onnx"), "{e}");
    // A truncated file as well.
    let bytes = std::fs::read(models_dir().join("transition.onnx")).unwrap();
    std::fs::write(
        tmp.path().join("transition.onnx"),
        &bytes[..bytes.len() / 3],
    )
    .unwrap();
    let e = load_err(tmp.path());
    assert!(e.to_string().contains("transition.onnx"), "{e}");
}

#[test]
fn wrong_input_width_names_file_tensor_and_shape() {
    // The manifest says the action has 41 values; transition.onnx takes 40.
    let tmp = copy_models();
    edit_manifest(tmp.path(), |v| {
        v["dims"]["action"] = 41.into();
        v["modules"]["transition"]["inputs"][1]["shape"][1] = 41.into();
        v["normalisation"]["action"]["mean"]
            .as_array_mut()
            .unwrap()
            .push(100.0.into());
        v["normalisation"]["action"]["std"]
            .as_array_mut()
            .unwrap()
            .push(50.0.into());
        v["units"]["action"]
            .as_array_mut()
            .unwrap()
            .push("kPa".into());
    });
    let e = load_err(tmp.path());
    match &e {
        LoadError::Session(SessionError::ShapeMismatch {
            path,
            direction,
            name,
            expected,
            found,
        }) => {
            assert!(path.ends_with("transition.onnx"));
            assert_eq!(*direction, Direction::Input);
            assert_eq!(name, "action");
            assert_eq!(expected.to_string(), "[E, 41]");
            assert!(found.ends_with("40]"), "{found}");
        }
        other => panic!("expected ShapeMismatch, got {other:?}"),
    }
    let msg = e.to_string();
    assert!(
        msg.contains("transition.onnx") && msg.contains("`action`") && msg.contains("[E, 41]"),
        "{msg}"
    );
}

#[test]
fn fixed_batch_axis_is_refused() {
    let tmp = copy_models();
    let out = std::process::Command::new(common::python())
        .arg(common::root().join("models/tools/make_test_models.py"))
        .args(["--variant", "fixed-batch", "--out"])
        .arg(tmp.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let e = load_err(tmp.path());
    match &e {
        LoadError::Session(SessionError::ShapeMismatch {
            path, name, found, ..
        }) => {
            assert!(path.ends_with("observation.onnx"));
            assert_eq!(name, "state");
            assert_eq!(found, "[32, 7]");
        }
        other => panic!("expected ShapeMismatch, got {other:?}"),
    }
    assert!(e.to_string().contains("[E, 7]"), "{e}");
}

#[test]
fn non_float_input_is_refused() {
    let tmp = copy_models();
    let out = std::process::Command::new(common::python())
        .arg(common::root().join("models/tools/make_test_models.py"))
        .args(["--variant", "double-input", "--out"])
        .arg(tmp.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let e = load_err(tmp.path());
    match &e {
        LoadError::Session(SessionError::ElementType {
            path, name, found, ..
        }) => {
            assert!(path.ends_with("noise.onnx"));
            assert_eq!(name, "features");
            assert!(found.contains("f64"), "{found}");
        }
        other => panic!("expected ElementType, got {other:?}"),
    }
}

#[test]
fn unknown_graph_input_is_a_start_up_error() {
    // The manifest forgets the transition's second mask: the graph's `mask_1` would otherwise
    // be fed zeros by nobody. It must be refused, naming file, tensor and shape.
    let tmp = copy_models();
    edit_manifest(tmp.path(), |v| {
        let t = &mut v["modules"]["transition"];
        t["inputs"]
            .as_array_mut()
            .unwrap()
            .retain(|i| i["name"] != "mask_1");
        t["masks"]
            .as_array_mut()
            .unwrap()
            .retain(|i| i["name"] != "mask_1");
    });
    let e = load_err(tmp.path());
    match &e {
        LoadError::Session(SessionError::UnknownTensor {
            path,
            direction,
            name,
            found,
            ..
        }) => {
            assert!(path.ends_with("transition.onnx"));
            assert_eq!(*direction, Direction::Input);
            assert_eq!(name, "mask_1");
            assert!(found.ends_with("128]"), "{found}");
        }
        other => panic!("expected UnknownTensor, got {other:?}"),
    }
    assert!(e.to_string().contains("mask_1"), "{e}");
}

#[test]
fn baseline_calibrations_are_read_per_estimator_and_checked() {
    use tensegrity_denkf::filter::FilterMode;
    let tmp = copy_models();
    let calibration = |estimators: serde_json::Value| {
        edit_manifest(tmp.path(), |m| {
            m["filter"] = serde_json::json!({"inflation_per_s": 100.0, "estimators": estimators});
        })
    };
    calibration(serde_json::json!({"dekf": {"inflation_per_s": 1e4}}));
    let models =
        OnnxModels::open(tmp.path(), OnnxOptions::default().with_ensemble_size(32)).unwrap();
    // The DEnKF's own, the dEKF's entry, none for a baseline without one.
    assert_eq!(
        models.filter_config_for(FilterMode::Denkf).inflation_per_s,
        100.0
    );
    assert_eq!(
        models.filter_config_for(FilterMode::Dekf).inflation_per_s,
        1e4
    );
    assert_eq!(
        models.filter_config_for(FilterMode::Dpf).inflation_per_s,
        1.0
    );
    for (bad, field) in [
        (
            serde_json::json!({"sensor_only": {"inflation_per_s": 2.0}}),
            "filter.estimators",
        ),
        (
            serde_json::json!({"dpf": {"inflation_per_s": 0.5}}),
            "filter.estimators.inflation_per_s",
        ),
    ] {
        calibration(bad.clone());
        let err = load_err(tmp.path()).to_string();
        assert!(err.contains(field), "{bad}: {err}");
    }
}

#[test]
fn manifest_file_mismatch_is_named() {
    // The noise file is put where the observation model should be: its input `features` is not
    // declared for the observation module.
    let tmp = copy_models();
    std::fs::copy(
        models_dir().join("noise.onnx"),
        tmp.path().join("observation.onnx"),
    )
    .unwrap();
    let e = load_err(tmp.path());
    match &e {
        LoadError::Session(SessionError::UnknownTensor { path, name, .. }) => {
            assert!(path.ends_with("observation.onnx"));
            assert_eq!(name, "features");
        }
        other => panic!("expected UnknownTensor, got {other:?}"),
    }
    // A declared output the graph lacks.
    let tmp = copy_models();
    edit_manifest(tmp.path(), |v| {
        v["modules"]["noise"]["inputs"] =
            serde_json::json!([{"name": "obs_latent", "shape": ["E", 7]}]);
    });
    let e = load_err(tmp.path());
    assert!(
        matches!(&e, LoadError::Session(SessionError::UnknownTensor { name, .. }) if name == "features"),
        "{e:?}"
    );
    // And a manifest inconsistent with itself.
    let tmp = copy_models();
    edit_manifest(tmp.path(), |v| {
        v["normalisation"]["obs"]["std"][4] = 0.0.into()
    });
    let e = load_err(tmp.path());
    match &e {
        LoadError::Manifest(ManifestError::Invalid { field, .. }) => {
            assert_eq!(field, "normalisation.obs.std[4]")
        }
        other => panic!("expected Invalid, got {other:?}"),
    }
    let tmp = copy_models();
    edit_manifest(tmp.path(), |v| v["format_version"] = 7.into());
    assert!(matches!(
        load_err(tmp.path()),
        LoadError::Manifest(ManifestError::Version { found: 7, .. })
    ));
}

#[test]
fn option_errors_are_typed() {
    let e =
        OnnxModels::open(models_dir(), OnnxOptions::default().with_ensemble_size(1)).unwrap_err();
    assert!(matches!(
        e,
        LoadError::InvalidOptions {
            field: "ensemble_size",
            ..
        }
    ));
    let e =
        OnnxModels::open(models_dir(), OnnxOptions::default().with_intra_threads(0)).unwrap_err();
    assert!(matches!(
        e,
        LoadError::InvalidOptions {
            field: "intra_threads",
            ..
        }
    ));
}

// ---------------------------------------------------------------------------------------------
// Behaviour.

fn run(f: &mut DenkfFilter<OnnxModels>, steps: usize) -> Vec<DVector<f64>> {
    let present = [true; 5];
    (0..steps)
        .map(|t| {
            let y = imu_at(t);
            let obs = (t % 4 != 3).then(|| Observation::new(&y, &PLACEMENTS[0], &present));
            f.step(&action_at(t), obs).unwrap().mean.clone()
        })
        .collect()
}

#[test]
fn same_seed_same_estimates_different_seed_differs() {
    let a = run(&mut filter(16, 42), 30);
    let b = run(&mut filter(16, 42), 30);
    assert_eq!(a, b, "same seed must give identical estimates");
    let c = run(&mut filter(16, 43), 30);
    assert_ne!(a, c, "a different seed must give different estimates");
    // reset() repeats the run exactly.
    let mut f = filter(16, 42);
    let _ = run(&mut f, 10);
    f.reset();
    f.initialise_at_pose([0.0, 0.0, -0.55], [0.0, 0.0, 0.0, 1.0])
        .unwrap();
    assert_eq!(run(&mut f, 30), a);
}

#[test]
fn long_run_with_missing_observations_stays_finite_and_psd() {
    let mut f = filter(32, 5);
    let mut spread_gap = 0.0;
    let mut spread_before = 0.0;
    for t in 0..200 {
        let y = imu_at(t);
        // Steps 60..80: no observation at all; elsewhere every 5th missing and IMU 2 absent on 100..140.
        let mut present = [true; 5];
        if (100..140).contains(&t) {
            present[2] = false;
        }
        let labels = &PLACEMENTS[(t / 50) % 2];
        let obs =
            (!(60..80).contains(&t) && t % 5 != 4).then(|| Observation::new(&y, labels, &present));
        let had_obs = obs.is_some();
        let est = f.step(&action_at(t), obs).unwrap();
        assert_eq!(
            est.kind,
            if had_obs {
                StepKind::Updated
            } else {
                StepKind::Predicted
            }
        );
        assert!(est.mean.iter().all(|v| v.is_finite()));
        assert!(est.members.iter().all(|v| v.is_finite()));
        assert_symmetric_psd(est);
        let spread = est.model_spread.sum();
        if t == 59 {
            spread_before = spread;
        }
        if t == 79 {
            spread_gap = spread;
        }
    }
    assert!(
        spread_gap > spread_before,
        "the spread grows without data: {spread_before} -> {spread_gap}"
    );
}

#[test]
fn deterministic_mode_ignores_the_seed() {
    let x = DMatrix::from_fn(7, 4, |i, j| 0.1 * (i as f64 - j as f64));
    let mut outs = Vec::new();
    for seed in [1, 2] {
        let mut m = OnnxModels::open(
            models_dir(),
            OnnxOptions::default()
                .with_ensemble_size(4)
                .with_seed(seed)
                .with_stochastic(false),
        )
        .unwrap();
        let mut out = DMatrix::zeros(7, 4);
        m.transition(&x, &action_at(0), 10.0, &mut out).unwrap();
        assert!(m
            .last_input(ModelStage::Transition, "mask_0")
            .unwrap()
            .iter()
            .all(|v| *v == 1.0));
        outs.push(out);
    }
    assert_eq!(outs[0], outs[1]);
    // Stochastic: masks are 0 or 1/(1-p), and differ between members.
    let mut m = open(4, 1);
    let mut out = DMatrix::zeros(7, 4);
    m.transition(&x, &action_at(0), 10.0, &mut out).unwrap();
    let mask = m.last_input(ModelStage::Transition, "mask_0").unwrap();
    let scale = (1.0 / 0.9) as f32;
    assert!(mask.iter().all(|v| *v == 0.0 || *v == scale));
    assert!(mask.contains(&0.0));
    assert_ne!(&mask[..128], &mask[128..256]);
}

#[test]
fn rate_picks_the_nearest_temporal_embedding() {
    let mut m = OnnxModels::open(
        models_dir(),
        OnnxOptions::default()
            .with_ensemble_size(2)
            .with_stochastic(false),
    )
    .unwrap();
    let x = DMatrix::from_fn(7, 2, |i, j| 0.05 * (i + j) as f64);
    let mut at = |hz: f64| {
        let mut out = DMatrix::zeros(7, 2);
        m.transition(&x, &action_at(3), hz, &mut out).unwrap();
        out
    };
    let (r5, r10, r30, r50) = (at(5.0), at(10.0), at(30.0), at(50.0));
    assert_ne!(r10, r30);
    assert_ne!(r5, r10);
    assert_eq!(at(12.0), r10, "12 Hz uses the 10 Hz row");
    assert_eq!(at(1.0), r5, "below the table: the 5 Hz row");
    assert_eq!(at(500.0), r50, "above the table: the 50 Hz row");
    assert_eq!(at(40.0), r50, "a tie goes to the earlier row (50 Hz)");
    assert_eq!(at(33.0), r30);
    let err = m
        .transition(&x, &action_at(3), 0.0, &mut DMatrix::zeros(7, 2))
        .unwrap_err();
    assert!(matches!(
        err,
        ModelError::InvalidInput {
            what: "rate_hz",
            ..
        }
    ));
}

#[test]
fn a_missing_imu_is_zeroed_inside_the_graph() {
    let mut m = OnnxModels::open(
        models_dir(),
        OnnxOptions::default()
            .with_ensemble_size(3)
            .with_stochastic(false),
    )
    .unwrap();
    let mut sense = |values: &[f64; 30], present: &[bool; 5], labels: &[u8; 5]| {
        let (mut y, mut f) = (DMatrix::zeros(7, 3), DMatrix::zeros(128, 3));
        m.sensor(&Observation::new(values, labels, present), &mut y, &mut f)
            .unwrap();
        y
    };
    let a = imu_at(1);
    let mut b = a;
    for v in &mut b[12..18] {
        *v += 5.0; // IMU slot 2 changes
    }
    let all = [true; 5];
    let mut without2 = all;
    without2[2] = false;
    assert_ne!(
        sense(&a, &all, &PLACEMENTS[0]),
        sense(&b, &all, &PLACEMENTS[0])
    );
    assert_eq!(
        sense(&a, &without2, &PLACEMENTS[0]),
        sense(&b, &without2, &PLACEMENTS[0]),
        "an absent IMU's values must not matter"
    );
    // Its label does not matter either (its PE is zeroed with it); another slot's label does.
    let mut other = PLACEMENTS[0];
    other[2] = 12;
    assert_eq!(
        sense(&a, &without2, &PLACEMENTS[0]),
        sense(&a, &without2, &other)
    );
    other[0] = 3;
    assert_ne!(
        sense(&a, &without2, &PLACEMENTS[0]),
        sense(&a, &without2, &other)
    );
    // All members see the same (deterministic) output.
    let y = sense(&a, &all, &PLACEMENTS[0]);
    assert_eq!(y.column(0), y.column(2));
}

#[test]
fn bad_inputs_are_errors_not_panics() {
    let mut f = filter(8, 0);
    let err = f.step(&[100.0; 39], None).unwrap_err();
    assert!(
        matches!(
            err,
            FilterError::Model {
                stage: ModelStage::Transition,
                source: ModelError::InputLength {
                    what: "action",
                    expected: 40,
                    got: 39
                }
            }
        ),
        "{err:?}"
    );
    let y = imu_at(0);
    let present = [true; 5];
    // A label outside 1..=20: the observation is refused, the prediction stands.
    let est = f
        .step(
            &action_at(0),
            Some(Observation::new(&y, &[1, 5, 9, 14, 21], &present)),
        )
        .unwrap();
    assert_eq!(est.kind, StepKind::Rejected);
    assert!(matches!(
        f.last_rejection(),
        Some(FilterError::Model {
            stage: ModelStage::Sensor,
            source: ModelError::InvalidInput {
                what: "imu_labels",
                ..
            }
        })
    ));
    // Wrong observation length and missing labels likewise.
    let est = f
        .step(
            &action_at(1),
            Some(Observation::new(&y[..24], &PLACEMENTS[0], &present)),
        )
        .unwrap();
    assert_eq!(est.kind, StepKind::Rejected);
    let est = f
        .step(&action_at(2), Some(Observation::new(&y, &[], &[])))
        .unwrap();
    assert_eq!(est.kind, StepKind::Rejected);
    // Empty presence flags mean all present.
    let est = f
        .step(
            &action_at(3),
            Some(Observation::new(&y, &PLACEMENTS[0], &[])),
        )
        .unwrap();
    assert_eq!(est.kind, StepKind::Updated);
}

#[test]
fn a_warm_step_allocates_nothing() {
    let mut f = filter(32, 1);
    let y = imu_at(0);
    let a = action_at(0);
    let present = [true; 5];
    for _ in 0..3 {
        f.step(&a, Some(Observation::new(&y, &PLACEMENTS[0], &present)))
            .unwrap();
        f.step(&a, None).unwrap();
    }
    let n = allocations_during(|| {
        for _ in 0..10 {
            f.step(&a, Some(Observation::new(&y, &PLACEMENTS[0], &present)))
                .unwrap();
            f.step(&a, None).unwrap();
        }
    });
    assert_eq!(n, 0, "{n} Rust allocations in 20 warm steps");
}

#[test]
fn timing_counts_the_runs() {
    let mut f = filter(8, 1);
    f.models_mut().reset_timing();
    let y = imu_at(0);
    f.step(
        &action_at(0),
        Some(Observation::new(&y, &PLACEMENTS[0], &[])),
    )
    .unwrap();
    f.step(&action_at(1), None).unwrap();
    let t = f.models().timing();
    assert_eq!(
        (t.transition.1, t.observation.1, t.sensor.1, t.noise.1),
        (2, 1, 1, 1)
    );
    assert!(t.total() > std::time::Duration::ZERO);
}

// ---------------------------------------------------------------------------------------------
// Parity with the numpy + onnxruntime reference.

/// Delegates to [`OnnxModels`] and records what each call fed and returned.
struct Recorder {
    inner: OnnxModels,
    /// This step's transition masks (per mask, [E, M]) and prior members [E, S].
    masks_t: Vec<Vec<f32>>,
    prior: Vec<f64>,
    /// This step's sensor masks, `None` when the sensor did not run.
    masks_s: Option<Vec<Vec<f32>>>,
    r: Vec<f64>,
}

impl Recorder {
    fn mask_names(&self, stage: ModelStage) -> Vec<(String, usize)> {
        let key = match stage {
            ModelStage::Transition => &self.inner.manifest().modules.transition,
            _ => &self.inner.manifest().modules.sensor,
        };
        key.masks.iter().map(|m| (m.name.clone(), m.size)).collect()
    }

    fn take(&self, stage: ModelStage) -> Vec<Vec<f32>> {
        self.mask_names(stage)
            .iter()
            .map(|(n, _)| self.inner.last_input(stage, n).unwrap().to_vec())
            .collect()
    }
}

impl Models for Recorder {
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
        self.inner.transition(x, action, rate_hz, out)?;
        self.masks_t = self.take(ModelStage::Transition);
        self.prior = out.as_slice().to_vec();
        Ok(())
    }
    fn sensor(
        &mut self,
        obs: &Observation<'_>,
        y: &mut DMatrix<f64>,
        f: &mut DMatrix<f64>,
    ) -> Result<(), ModelError> {
        self.inner.sensor(obs, y, f)?;
        self.masks_s = Some(self.take(ModelStage::Sensor));
        Ok(())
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
        self.inner.noise(f, y, r)?;
        self.r = r.as_slice().to_vec();
        Ok(())
    }
    fn reset(&mut self) {
        self.inner.reset()
    }
}

fn write_le<T: Copy, const N: usize>(path: &Path, data: &[T], bytes: impl Fn(T) -> [u8; N]) {
    let mut buf = Vec::with_capacity(data.len() * N);
    for v in data {
        buf.extend_from_slice(&bytes(*v));
    }
    std::fs::write(path, buf).unwrap();
}

#[test]
fn matches_the_python_reference() {
    const E: usize = 32;
    const T: usize = 200;
    let models = open(E, 2024);
    let config = models.filter_config();
    let recorder = Recorder {
        inner: models,
        masks_t: vec![],
        prior: vec![],
        masks_s: None,
        r: vec![],
    };
    let names_t = recorder.mask_names(ModelStage::Transition);
    let names_s = recorder.mask_names(ModelStage::Sensor);
    let mut f = DenkfFilter::new(config, recorder).unwrap();
    f.initialise_at_pose([0.01, -0.02, -0.55], [0.0, 0.0, 0.0, 1.0])
        .unwrap();
    let start = f.members_model_units().as_slice().to_vec();

    let (mut actions, mut rates, mut has_obs, mut obs) = (vec![], vec![], vec![], vec![]);
    let (mut labels, mut present, mut members, mut priors, mut rs) =
        (vec![], vec![], vec![], vec![], vec![]);
    let mut masks_t: Vec<Vec<f32>> = vec![vec![]; names_t.len()];
    let mut masks_s: Vec<Vec<f32>> = vec![vec![]; names_s.len()];
    for t in 0..T {
        // Rates: table rates, a tie (40 Hz) and an off-table rate (7 Hz).
        let hz = match t {
            100..=119 => 40.0,
            120..=139 => 7.0,
            140..=159 => 50.0,
            _ => 10.0,
        };
        f.set_rate_hz(hz).unwrap();
        let a = action_at(t);
        let y = imu_at(t);
        let lab = PLACEMENTS[(t / 50) % 2];
        let mut pres = [true; 5];
        if (60..90).contains(&t) {
            pres[1] = false;
        }
        let with_obs = t % 5 != 2;
        f.models_mut().masks_s = None;
        let est = f
            .step(&a, with_obs.then(|| Observation::new(&y, &lab, &pres)))
            .unwrap();
        assert_eq!(
            est.kind,
            if with_obs {
                StepKind::Updated
            } else {
                StepKind::Predicted
            }
        );
        if let Some(u) = est.update {
            assert_eq!(u.attempts, 1, "the update needed jitter at step {t}");
        }
        let rec = f.models();
        actions.extend_from_slice(&a);
        rates.push(hz);
        has_obs.push(with_obs as u8);
        obs.extend_from_slice(&y);
        labels.extend(lab.iter().map(|l| *l as f32));
        present.extend(pres.iter().map(|p| *p as u8 as f32));
        priors.extend_from_slice(&rec.prior);
        for (k, m) in rec.masks_t.iter().enumerate() {
            masks_t[k].extend_from_slice(m);
        }
        for (k, (_, size)) in names_s.iter().enumerate() {
            match &rec.masks_s {
                Some(m) => masks_s[k].extend_from_slice(&m[k]),
                None => masks_s[k].extend(std::iter::repeat_n(0.0f32, E * size)),
            }
        }
        if with_obs {
            rs.extend_from_slice(&rec.r);
        } else {
            rs.extend(std::iter::repeat_n(1.0, 7));
        }
        members.extend_from_slice(f.members_model_units().as_slice());
    }

    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let f64le = |v: f64| v.to_le_bytes();
    let f32le = |v: f32| v.to_le_bytes();
    write_le(&d.join("start.f64"), &start, f64le);
    write_le(&d.join("actions.f64"), &actions, f64le);
    write_le(&d.join("rates.f64"), &rates, f64le);
    write_le(&d.join("has_obs.u8"), &has_obs, |v: u8| [v]);
    write_le(&d.join("obs.f64"), &obs, f64le);
    write_le(&d.join("labels.f32"), &labels, f32le);
    write_le(&d.join("present.f32"), &present, f32le);
    write_le(&d.join("prior.f64"), &priors, f64le);
    write_le(&d.join("members.f64"), &members, f64le);
    write_le(&d.join("r.f64"), &rs, f64le);
    for ((name, _), data) in names_t.iter().zip(&masks_t) {
        write_le(&d.join(format!("mask_transition_{name}.f32")), data, f32le);
    }
    for ((name, _), data) in names_s.iter().zip(&masks_s) {
        write_le(&d.join(format!("mask_sensor_{name}.f32")), data, f32le);
    }
    let spec = |names: &[(String, usize)]| {
        names
            .iter()
            .map(|(n, s)| serde_json::json!({"name": n, "size": s}))
            .collect::<Vec<_>>()
    };
    let exchange = serde_json::json!({
        "models_dir": models_dir(),
        "ensemble_size": E,
        "steps": T,
        "state_dim": 7,
        "obs_dim": 7,
        "action_dim": 40,
        "obs_raw_dim": 30,
        "imu_slots": 5,
        "masks": {"transition": spec(&names_t), "sensor": spec(&names_s)},
    });
    std::fs::write(d.join("exchange.json"), exchange.to_string()).unwrap();

    let out = common::run_python(
        "denkf_reference.py",
        [std::ffi::OsStr::new("compare"), d.as_os_str()],
    );
    let result: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    eprintln!("parity: {result}");
    assert_eq!(result["ok"], true, "{result}");
    assert!(result["updates"].as_u64().unwrap() > 150);
    for key in ["prior_max_abs", "one_step_max_abs", "free_run_max_abs"] {
        assert!(result[key].as_f64().unwrap() <= 1e-5, "{key}: {result}");
    }
}

/// The shipped models' sensor sees a window of the last W observations: each call moves it by
/// one entry (the newest last, normalised), entries before the first call after a reset are
/// absent, and a reset clears it. Beside the window it reads the step's pressure command
/// (normalised) and the rate the filter predicts at.
#[test]
fn the_sensor_sees_a_window_of_the_last_observations() {
    let dir = common::root().join("models/denkf-pe-te");
    let manifest = tensegrity_denkf::onnx::Manifest::load(&dir).unwrap();
    let d = manifest.dims;
    let w = d.obs_window;
    assert!(w > 2, "the shipped sensor takes a window (obs_window {w})");
    let e = 3;
    let mut m = OnnxModels::open(
        &dir,
        OnnxOptions::default()
            .with_ensemble_size(e)
            .with_stochastic(false)
            .with_rate_hz(12.5),
    )
    .unwrap();
    let (mut y, mut f) = (
        DMatrix::zeros(d.obs_latent, e),
        DMatrix::zeros(d.features, e),
    );
    let labels = PLACEMENTS[0];
    let stats = &manifest.normalisation.obs;
    let normalised = |t: usize| -> Vec<f32> {
        let v = imu_at(t);
        (0..30)
            .map(|i| ((v[i] - stats.mean[i]) / stats.std[i]) as f32)
            .collect()
    };
    let mut sense = |m: &mut OnnxModels, t: usize, rate_hz: f32| {
        let (imu, action) = (imu_at(t), action_at(t));
        let obs = Observation::new(&imu, &labels, &[true; 5]).with_action(&action);
        m.sensor(&obs, &mut y, &mut f).unwrap();
        let a = &manifest.normalisation.action;
        let want: Vec<f32> = (0..40)
            .map(|i| ((action[i] - a.mean[i]) / a.std[i]) as f32)
            .collect();
        let fed = m.last_input(ModelStage::Sensor, "action").unwrap();
        assert_eq!(&fed[..40], &want[..], "the step's action, normalised");
        let rate = m.last_input(ModelStage::Sensor, "rate_hz").unwrap();
        assert!(rate.iter().all(|r| *r == rate_hz), "{rate:?}");
        let obs = m.last_input(ModelStage::Sensor, "obs").unwrap().to_vec();
        let present = m
            .last_input(ModelStage::Sensor, "imu_present")
            .unwrap()
            .to_vec();
        (obs, present)
    };
    for t in 0..2 {
        sense(&mut m, t, 12.5);
    }
    let (obs, present) = sense(&mut m, 2, 12.5);
    let row = &obs[..w * 30];
    assert_eq!(
        &row[(w - 1) * 30..],
        &normalised(2)[..],
        "newest entry last"
    );
    assert_eq!(&row[(w - 2) * 30..(w - 1) * 30], &normalised(1)[..]);
    assert_eq!(&row[(w - 3) * 30..(w - 2) * 30], &normalised(0)[..]);
    assert!(
        row[..(w - 3) * 30].iter().all(|v| *v == 0.0),
        "not yet seen: zero"
    );
    let p = &present[..w * 5];
    assert!(
        p[..(w - 3) * 5].iter().all(|v| *v == 0.0),
        "not yet seen: absent"
    );
    assert!(p[(w - 3) * 5..].iter().all(|v| *v == 1.0));
    // Every member sees the same window.
    assert_eq!(&obs[..w * 30], &obs[(e - 1) * w * 30..]);
    // A reset clears it: one call later only the newest entry is present.
    m.reset();
    let (_, present) = sense(&mut m, 5, 12.5);
    assert!(present[..(w - 1) * 5].iter().all(|v| *v == 0.0));
    assert!(present[(w - 1) * 5..w * 5].iter().all(|v| *v == 1.0));
    // After a predict the sensor reads the rate the filter predicted at.
    let x = DMatrix::zeros(d.state, e);
    let mut x_next = x.clone();
    m.transition(&x, &action_at(6), 20.0, &mut x_next).unwrap();
    sense(&mut m, 6, 20.0);
    // Without the step's action the shipped sensor refuses the observation.
    let err = m
        .sensor(
            &Observation::new(&imu_at(6), &labels, &[true; 5]),
            &mut y,
            &mut f,
        )
        .unwrap_err();
    assert!(err.to_string().contains("action"), "{err}");
}

/// The default model's sensor reads a window fixed in time (`dims.obs_window_time`): after a
/// run of observations its entries are the observations at t_n - k * spacing, interpolated
/// (here exact: observations every spacing); observations given without a stamp come one
/// period of the filter's rate apart, so the same run unstamped at that rate feeds the same
/// window; a stamp that goes back is refused with a typed error.
#[test]
fn the_default_sensor_reads_a_window_fixed_in_time() {
    let default_dir =
        common::root().join(tensegrity_denkf::params::FilterParams::default().model_dir);
    // The model the default's rate band gives at the params' default rate.
    let default_rate_hz = tensegrity_denkf::params::ScheduleParams::default().rate_hz;
    let dir = tensegrity_denkf::onnx::choose_model_dir(&default_dir, default_rate_hz)
        .unwrap()
        .dir;
    let manifest = tensegrity_denkf::onnx::Manifest::load(&dir).unwrap();
    let d = manifest.dims;
    let timing = d.obs_window_time.expect("a window fixed in time");
    let w = d.obs_window;
    let rate_hz = 1.0 / timing.spacing_s;
    let open = || {
        OnnxModels::open(
            &dir,
            OnnxOptions::default()
                .with_ensemble_size(2)
                .with_stochastic(false)
                .with_rate_hz(rate_hz),
        )
        .unwrap()
    };
    let (mut stamped, mut unstamped) = (open(), open());
    let (mut y, mut f) = (
        DMatrix::zeros(d.obs_latent, 2),
        DMatrix::zeros(d.features, 2),
    );
    let labels = PLACEMENTS[0];
    let period_ns = (1e9 / rate_hz).round() as i64;
    let t0 = 1_766_000_000_000_000_000_i64;
    let fed = |m: &OnnxModels| m.last_input(ModelStage::Sensor, "obs").unwrap().to_vec();
    for t in 0..(w + 3) {
        let (imu, action) = (imu_at(t), action_at(t));
        let obs = Observation::new(&imu, &labels, &[true; 5]).with_action(&action);
        stamped
            .sensor(&obs.with_stamp(t0 + t as i64 * period_ns), &mut y, &mut f)
            .unwrap();
        unstamped.sensor(&obs, &mut y, &mut f).unwrap();
        assert_eq!(
            fed(&stamped),
            fed(&unstamped),
            "window after observation {t}"
        );
    }
    // Full: entry j is observation t_n - (W - 1 - j).
    let stats = &manifest.normalisation.obs;
    let row = fed(&stamped);
    let newest = w + 2;
    for j in 0..w {
        let v = imu_at(newest - (w - 1 - j));
        for i in 0..30 {
            let want = ((v[i] - stats.mean[i]) / stats.std[i]) as f32;
            assert!((row[j * 30 + i] - want).abs() < 1e-5, "entry {j} value {i}");
        }
    }
    let (imu, action) = (imu_at(0), action_at(0));
    let back = Observation::new(&imu, &labels, &[true; 5])
        .with_action(&action)
        .with_stamp(t0);
    let err = stamped.sensor(&back, &mut y, &mut f).unwrap_err();
    assert!(err.to_string().contains("earlier"), "{err}");
}

/// The shipped model's free-motion model (the contact score's reference) reads the commands at
/// its lags, normalised with the action's statistics, in a batch of one; bad commands are typed
/// errors; in the filter it runs once per step, allocation-free once warm.
#[test]
fn the_free_motion_model_reads_the_lagged_commands() {
    let dir = common::root().join("models/denkf-pe-te");
    let manifest = tensegrity_denkf::onnx::Manifest::load(&dir).unwrap();
    let declared = manifest
        .free_motion
        .as_ref()
        .expect("the shipped model has a free-motion model");
    let mut m = OnnxModels::open(&dir, OnnxOptions::default().with_ensemble_size(4)).unwrap();
    let spec = m.free_motion_spec().unwrap();
    assert_eq!(spec.lags_s, declared.lags_s);
    assert_eq!(spec.action_dim, 40);
    let l = spec.lags_s.len();
    let commands: Vec<f64> = (0..l).flat_map(action_at).collect();
    let mut g = [0.0; 3];
    let mut std = spec.residual_std;
    m.free_motion(&commands, &mut g, &mut std).unwrap();
    assert!(g.iter().all(|v| v.is_finite()), "{g:?}");
    // Its per-step error std, when its graph has one, replaces the constant.
    let per_step = declared.module.output("position_std").is_some();
    assert!(std.iter().all(|v| v.is_finite() && *v > 0.0), "{std:?}");
    assert_eq!(std != spec.residual_std, per_step, "{std:?}");
    let fed = m.last_input(ModelStage::FreeMotion, "commands").unwrap();
    assert_eq!(fed.len(), l * 40, "one row");
    let a = &manifest.normalisation.action;
    for (k, v) in fed.iter().enumerate() {
        assert_eq!(*v, ((commands[k] - a.mean[k % 40]) / a.std[k % 40]) as f32);
    }
    let other: Vec<f64> = (0..l).flat_map(|_| action_at(40)).collect();
    let mut g2 = [0.0; 3];
    m.free_motion(&other, &mut g2, &mut std).unwrap();
    assert_ne!(g, g2, "other commands, another position");
    assert!(matches!(
        m.free_motion(&commands[1..], &mut g, &mut std),
        Err(ModelError::InputLength { .. })
    ));
    let mut bad = commands.clone();
    bad[3] = f64::NAN;
    assert!(matches!(
        m.free_motion(&bad, &mut g, &mut std),
        Err(ModelError::InvalidInput { .. })
    ));

    let config = m.filter_config();
    let mut f = DenkfFilter::new(config, m).unwrap();
    f.models_mut().reset_timing();
    let y = imu_at(0);
    let present = [true; 5];
    let labels = [1, 5, 9, 14, 18];
    for t in 0..3 {
        f.step(&action_at(t), Some(Observation::new(&y, &labels, &present)))
            .unwrap();
        f.step(&action_at(t), None).unwrap();
    }
    let t = f.models().timing();
    // Initialisation takes no step; the five steps after it each score once.
    assert_eq!(t.free_motion.1, 5, "{:?}", t.free_motion);
    let n = allocations_during(|| {
        for t in 3..13 {
            f.step(&action_at(t), Some(Observation::new(&y, &labels, &present)))
                .unwrap();
            f.step(&action_at(t), None).unwrap();
        }
    });
    assert_eq!(n, 0, "{n} Rust allocations in 20 warm steps");
}

/// The Python tools (evaluation, benchmarks) read a rate-band set as the node does: the same
/// model directory at every rate, for the shipped default and for a set of three bands.
#[test]
fn the_python_tools_choose_the_band_the_node_chooses() {
    use tensegrity_denkf::onnx::choose_model_dir;
    let tmp = tempfile::tempdir().unwrap();
    for name in ["a", "b", "c"] {
        std::fs::create_dir(tmp.path().join(name)).unwrap();
        std::fs::write(tmp.path().join(name).join("manifest.json"), "{}").unwrap();
    }
    let three = tmp.path().join("set");
    std::fs::create_dir(&three).unwrap();
    std::fs::write(
        three.join("bands.json"),
        r#"{"format_version": 1, "name": "three", "bands": [
            {"from_hz": 0, "model_dir": "../a"}, {"from_hz": 12.5, "model_dir": "../b"},
            {"from_hz": 40, "model_dir": "../c"}]}"#,
    )
    .unwrap();
    let default_dir =
        common::root().join(tensegrity_denkf::params::FilterParams::default().model_dir);
    let rates = [1.0, 5.0, 12.5, 20.0, 24.99, 25.0, 30.0, 40.0, 50.0];
    let mut chosen_dirs = std::collections::BTreeSet::new();
    for set in [&default_dir, &three] {
        let script = format!(
            "from models.training import rate_bands\nfor r in {rates:?}:\n    \
             print(rate_bands.model_dir_at({:?}, r).resolve())",
            set.display().to_string()
        );
        let out = common::run_ok(
            std::process::Command::new(common::python())
                .current_dir(common::root())
                .args(["-c", &script]),
        );
        let python: Vec<PathBuf> = String::from_utf8(out.stdout)
            .unwrap()
            .lines()
            .map(PathBuf::from)
            .collect();
        assert_eq!(python.len(), rates.len());
        for (rate, py) in rates.iter().zip(&python) {
            let rust = choose_model_dir(set, *rate)
                .unwrap()
                .dir
                .canonicalize()
                .unwrap();
            assert_eq!(&rust, py, "{} at {rate} Hz", set.display());
            chosen_dirs.insert(rust);
        }
    }
    // The default's two bands and the three of the test set.
    assert_eq!(chosen_dirs.len(), 5, "{chosen_dirs:?}");
}
