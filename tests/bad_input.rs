//! Bad input refused at start-up, as a user meets it: a model directory with a file missing,
//! corrupt or of the wrong shapes, and a params file with an unknown key, a wrong type or an
//! out-of-range value. Each is an error that names the culprit, with a non-zero exit, before
//! any estimate (the rows of the README's bad-input table that are start-up errors).

mod common;

use std::path::Path;
use std::process::{Command, Output};

fn replay(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_denkf"))
        .current_dir(common::root())
        .arg("replay")
        .args(args)
        .output()
        .unwrap()
}

/// A copy of the shipped model in `dir/model`.
fn model_copy(dir: &Path) -> std::path::PathBuf {
    let src = common::root().join("models/denkf-pe-te");
    let dst = dir.join("model");
    std::fs::create_dir_all(&dst).unwrap();
    for e in std::fs::read_dir(src).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), dst.join(e.file_name())).unwrap();
    }
    dst
}

/// Replays the demo bag with `model`, expecting failure; returns stderr.
fn refused_with_model(model: &Path) -> String {
    let out = replay(&[
        "bags/demo_30hz.mcap",
        "--",
        "--ros-args",
        "-p",
        &format!("filter.model_dir:={}", model.display()),
    ]);
    assert!(!out.status.success(), "accepted a broken model");
    assert_eq!(out.status.code(), Some(1));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(!stdout.contains("accuracy"), "estimated anyway:\n{stdout}");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn a_missing_model_file_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let model = model_copy(dir.path());
    std::fs::remove_file(model.join("sensor.onnx")).unwrap();
    let err = refused_with_model(&model);
    assert!(err.contains("sensor.onnx"), "{err}");
}

#[test]
fn a_corrupt_model_file_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let model = model_copy(dir.path());
    let path = model.join("transition.onnx");
    let mut bytes = std::fs::read(&path).unwrap();
    bytes.truncate(bytes.len() / 3);
    std::fs::write(&path, bytes).unwrap();
    let err = refused_with_model(&model);
    assert!(err.contains("transition.onnx"), "{err}");
}

#[test]
fn a_model_file_of_the_wrong_shapes_names_the_tensor() {
    let dir = tempfile::tempdir().unwrap();
    let model = model_copy(dir.path());
    // The test models' transition takes `state` [E, 7] where this manifest declares [E, 10]
    // (and other masks).
    std::fs::copy(
        common::root().join("models/test-paper-sized/transition.onnx"),
        model.join("transition.onnx"),
    )
    .unwrap();
    let err = refused_with_model(&model);
    assert!(err.contains("transition.onnx"), "{err}");
    assert!(err.contains("graph input `state`"), "{err}");
}

#[test]
fn a_manifest_that_does_not_parse_names_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let model = model_copy(dir.path());
    let path = model.join("manifest.json");
    let text =
        std::fs::read_to_string(&path)
            .unwrap()
            .replacen("\"obs_raw\": 30", "\"obs_raw\": 31", 1);
    std::fs::write(&path, text).unwrap();
    let err = refused_with_model(&model);
    assert!(err.contains("obs_raw"), "{err}");
}

/// A rate-band set (`bands.json`) in `dir/set` with `bands` (its JSON array).
fn band_set(dir: &Path, bands: &str) -> std::path::PathBuf {
    let set = dir.join("set");
    std::fs::create_dir_all(&set).unwrap();
    std::fs::write(
        set.join("bands.json"),
        format!(r#"{{"format_version": 1, "name": "set", "bands": {bands}}}"#),
    )
    .unwrap();
    set
}

#[test]
fn a_rate_band_set_with_a_band_missing_or_out_of_order_is_named() {
    let dir = tempfile::tempdir().unwrap();
    model_copy(dir.path());
    let missing = band_set(
        dir.path(),
        r#"[{"from_hz": 0, "model_dir": "../model"}, {"from_hz": 25, "model_dir": "../gone"}]"#,
    );
    // Refused whichever band the rate (30 Hz) falls in: every band is checked at start-up.
    let err = refused_with_model(&missing);
    assert!(
        err.contains("bands.json") && err.contains("band 1's model_dir") && err.contains("gone"),
        "{err}"
    );
    let unordered = band_set(
        dir.path(),
        r#"[{"from_hz": 0, "model_dir": "../model"}, {"from_hz": 0, "model_dir": "../model"}]"#,
    );
    let err = refused_with_model(&unordered);
    assert!(err.contains("band 1 starts at 0 Hz"), "{err}");
    // A band whose model is broken is named by its file, as a model directory is.
    let model = dir.path().join("model");
    std::fs::remove_file(model.join("noise.onnx")).unwrap();
    let broken = band_set(dir.path(), r#"[{"from_hz": 0, "model_dir": "../model"}]"#);
    let err = refused_with_model(&broken);
    assert!(err.contains("noise.onnx"), "{err}");
}

#[test]
fn params_errors_name_the_key() {
    for (override_, key) in [
        ("rate_hx:=30.0", "rate_hx"),
        // A key of the flat layout before the sections: refused with where it went.
        ("rate_hz:=10.0", "is now `schedule.rate_hz`"),
        ("schedule.rate_hz:=fast", "rate_hz"),
        ("schedule.rate_hz:=-3.0", "rate_hz"),
        ("filter.ensemble_size:=1", "ensemble_size"),
        ("sync.queue_size:=0", "sync.queue_size"),
        ("inputs.imu_labels:=[1, 5, 9, 14, 21]", "imu_labels"),
    ] {
        let out = replay(&["bags/demo_30hz.mcap", "--", "--ros-args", "-p", override_]);
        assert!(!out.status.success(), "{override_} accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(key), "{override_}: {err}");
    }
}
