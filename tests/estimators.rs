//! The baseline estimators (`estimator: dekf`, `dpf`) on the shipped model `models/denkf-pe-te`:
//! the dEKF's central-difference Jacobians of the ONNX modules against the training framework's
//! autograd Jacobians written at export (manifest `checks.jacobians`), and every estimator
//! through `denkf replay` of the shipped demo bag.

mod common;

use std::process::Command;

use nalgebra::DMatrix;
use tensegrity_denkf::filter::module_jacobians;
use tensegrity_denkf::onnx::{OnnxModels, OnnxOptions};

fn shipped() -> std::path::PathBuf {
    common::root().join("models/denkf-pe-te")
}

fn rows_to_matrix(rows: &[Vec<f64>]) -> DMatrix<f64> {
    DMatrix::from_fn(rows.len(), rows[0].len(), |i, j| rows[i][j])
}

#[test]
fn dekf_jacobians_match_the_autograd_ones_of_the_export() {
    let mut models =
        OnnxModels::open(shipped(), OnnxOptions::default().with_ensemble_size(32)).unwrap();
    let check = models
        .manifest()
        .checks
        .as_ref()
        .and_then(|c| c.jacobians.clone())
        .expect("the shipped manifest carries checks.jacobians (written by the export)");
    let obs_dim = models.manifest().dims.obs_latent;
    let (f, h) = module_jacobians(
        &mut models,
        &check.state,
        &check.action,
        check.rate_hz,
        obs_dim,
        32,
    )
    .unwrap();
    for (name, got, want) in [
        ("transition", f, rows_to_matrix(&check.transition)),
        ("observation", h, rows_to_matrix(&check.observation)),
    ] {
        assert_eq!(got.shape(), want.shape(), "{name}");
        // f32 modules, step 1e-3: about 1e-4 of rounding; the Jacobians' entries are O(1).
        let worst = (&got - &want).amax();
        assert!(
            worst < 2e-3 * want.amax().max(1.0),
            "{name}: max |FD - autograd| {worst}\nFD {got}\nautograd {want}"
        );
        // Not trivially small: the modules are not the identity.
        assert!(want.amax() > 0.1, "{name}: {want}");
    }
}

fn replay_mae(estimator: &str, extra: &[&str]) -> serde_json::Value {
    replay_bag(&["bags/demo_30hz.mcap"], estimator, extra)
}

/// `denkf replay BAG_ARGS... -- --ros-args -p filter.estimator:=ESTIMATOR EXTRA...`: its summary.
fn replay_bag(bag_args: &[&str], estimator: &str, extra: &[&str]) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("s.json");
    let out = Command::new(env!("CARGO_BIN_EXE_denkf"))
        .current_dir(common::root())
        .arg("replay")
        .args(bag_args)
        .args([
            "--summary-json",
            json.to_str().unwrap(),
            "--",
            "--ros-args",
            "-p",
            &format!("filter.estimator:={estimator}"),
        ])
        .args(extra)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{estimator}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap()
}

#[test]
fn every_estimator_replays_the_demo_bag() {
    // The Kalman filters beat the open loop; the particle filter gains with particles (with
    // the shipped model 10.4 mm at 32 and 8.5 at 128, open loop 26.2) and beats the open loop.
    let mae = |estimator: &str, extra: &[&str]| {
        let s = replay_mae(estimator, extra);
        assert_eq!(s["estimator"], estimator, "{s}");
        assert_eq!(s["filter_errors"], 0, "{estimator} {extra:?}: {s}");
        // Every step but the open loop's an update.
        let (updated, steps) = (s["updated"].as_u64().unwrap(), s["steps"].as_u64().unwrap());
        let expected = if estimator == "open_loop" {
            0
        } else {
            steps * 95 / 100
        };
        assert!(updated >= expected, "{estimator} {extra:?}: {s}");
        s["pos_mae_mm"].as_f64().unwrap()
    };
    let open_loop = mae("open_loop", &[]);
    for estimator in ["denkf", "dekf"] {
        let m = mae(estimator, &[]);
        assert!(
            m < open_loop,
            "{estimator}: {m} mm, open loop {open_loop} mm"
        );
    }
    let dpf_32 = mae("dpf", &[]);
    assert!(
        dpf_32 < open_loop,
        "dpf: {dpf_32} mm, open loop {open_loop} mm"
    );
    let dpf_128 = mae("dpf", &["-p", "filter.ensemble_size:=128"]);
    assert!(
        dpf_128 < dpf_32,
        "dpf: {dpf_128} mm at 128 particles, {dpf_32} at 32"
    );
    assert!(
        dpf_128 < open_loop,
        "dpf: {dpf_128} mm, open loop {open_loop} mm"
    );
}

#[test]
fn a_particle_set_that_lost_the_track_is_dropped_and_restarted_from_the_sensor() {
    // At an inflation far above the calibrated one the regularised particles scatter beyond
    // the sensor's reach on the 10 Hz bag; without the check the set ran off (10^14 mm on the
    // calibration bags) and never came back. With it, each loss is a counted drop and the
    // next observation restarts the set around the sensor.
    let s = replay_bag(
        &["bags/d3_10hz.mcap", "--from-bag"],
        "dpf",
        &["-p", "filter.inflation:=1e10"],
    );
    let dropped = s["ensemble_dropped"].as_u64().unwrap();
    assert!(dropped > 0, "{s}");
    assert_eq!(s["filter_errors"].as_u64().unwrap(), dropped, "{s}");
    let mae = s["pos_mae_mm"].as_f64().unwrap();
    assert!(mae < 100.0, "{mae} mm: {s}");
    // At the calibrated inflation the set tracks: no drop.
    let calibrated = replay_bag(&["bags/d3_10hz.mcap", "--from-bag"], "dpf", &[]);
    assert_eq!(calibrated["ensemble_dropped"], 0, "{calibrated}");
}

/// `denkf replay bags/demo_30hz.mcap --params-file launch_configs/CONFIG.yaml`: its summary and
/// stderr (a user's way to run a shipped baseline).
fn replay_with_config(config: &str) -> (serde_json::Value, String) {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("s.json");
    let out = Command::new(env!("CARGO_BIN_EXE_denkf"))
        .current_dir(common::root())
        .args(["replay", "bags/demo_30hz.mcap", "--params-file"])
        .arg(format!("launch_configs/{config}.yaml"))
        .args(["--summary-json", json.to_str().unwrap()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{config}: {stderr}");
    let summary = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    (summary, stderr)
}

#[test]
fn the_baselines_trained_end_to_end_run_from_their_launch_configs() {
    // models/dekf-pe-te and models/dpf-pe-te: a shipped DEnKF's modules trained on through
    // their own filter. Each launch config runs its model with the filter it was trained
    // through (no warning), tracks the demo bag as well as that filter on the modules it
    // started from (within 10%; the start named by its manifest, not the default model), and
    // beats the open loop.
    // (launch config, its model, its estimator and ensemble size)
    for (config, model, estimator, size) in [
        ("dekf_pe_te", "models/dekf-pe-te", "dekf", 32),
        ("dpf_pe_te", "models/dpf-pe-te", "dpf", 32),
    ] {
        let manifest = tensegrity_denkf::onnx::Manifest::load(common::root().join(model)).unwrap();
        let start_name = manifest.training.metrics["init_from"]["config"]
            .as_str()
            .unwrap_or_else(|| panic!("{model}: no training.metrics.init_from.config"));
        let start_dir = format!("filter.model_dir:=models/{start_name}");
        let open_loop = replay_mae("open_loop", &["-p", &start_dir])["pos_mae_mm"]
            .as_f64()
            .unwrap();
        let (s, stderr) = replay_with_config(config);
        assert_eq!(s["estimator"], estimator, "{s}");
        assert_eq!(s["filter_errors"], 0, "{config}: {s}");
        assert!(!stderr.contains("trained end to end through"), "{stderr}");
        let (updated, steps) = (s["updated"].as_u64().unwrap(), s["steps"].as_u64().unwrap());
        assert!(updated >= steps * 95 / 100, "{config}: {s}");
        let trained = s["pos_mae_mm"].as_f64().unwrap();
        let ensemble = format!("filter.ensemble_size:={size}");
        let start = replay_mae(estimator, &["-p", &start_dir, "-p", &ensemble])["pos_mae_mm"]
            .as_f64()
            .unwrap();
        assert!(
            trained < 1.1 * start,
            "{config}: {trained} mm, its start's modules ({start_name}) {start} mm"
        );
        assert!(
            trained < open_loop,
            "{config}: {trained} mm, open loop {open_loop} mm"
        );
    }
}
