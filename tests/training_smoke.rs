//! The training pipeline end to end, in miniature (CI runs this, not a full training): a tiny
//! simulated bag -> `denkf extract` -> a few steps of every stage -> ONNX export with the torch
//! vs ONNX Runtime parity check -> the node replays the bag with the result. Also: the same seed
//! gives the same exported models, and `--resume` continues from the checkpoint.

mod common;

use std::path::Path;
use std::process::{Command, Output};

fn ok(what: &str, out: Output) -> String {
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{what} failed:\n--- stdout\n{stdout}\n--- stderr\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

/// The names of the entries of `dir`, sorted.
fn file_names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

fn denkf(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_denkf"))
        .current_dir(common::root())
        .args(args)
        .output()
        .unwrap()
}

/// `python -m models.training ARGS...`, its replays and simulations by the binary under test.
fn training(args: &[&str]) -> Output {
    Command::new(common::python())
        .current_dir(common::root())
        .env("DENKF_EXE", env!("CARGO_BIN_EXE_denkf"))
        .args(["-m", "models.training"])
        .args(args)
        .output()
        .unwrap()
}

/// `python -m models.training train --config CONFIG --data DIR/arrays --out DIR/OUT EXTRA...`
fn train_tiny(dir: &Path, config: &Path, out: &str, extra: &[&str]) -> Output {
    let data = dir.join("arrays");
    let out = dir.join(out);
    let mut args = vec![
        "train",
        "--config",
        config.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    training(&args)
}

/// A copy of the shipped PE+TE config with a handful of steps on the extracted runs.
fn tiny_config(dir: &Path, name: &str) -> std::path::PathBuf {
    let text =
        std::fs::read_to_string(common::root().join("models/training/configs/denkf-pe-te.json"))
            .unwrap();
    let mut c: serde_json::Value = serde_json::from_str(&text).unwrap();
    c["name"] = name.into();
    // The shipped config continues another run (`init_from`); the tiny one trains from scratch.
    c.as_object_mut().unwrap().remove("init_from");
    c["label_code"] = "sinusoidal".into();
    // The paper's form of the noise model here; the continuation below refits it calibrated,
    // as the shipped config does.
    c["noise_form"] = "square".into();
    c["train_runs"] = serde_json::json!(["*"]);
    c["free_motion_runs"] = serde_json::json!(["*"]);
    c["window"] = 4.into();
    c["end_to_end_window"] = 6.into();
    c["steps"] = serde_json::json!({"sensor": 6, "transition": 4, "noise": 3, "end_to_end": 2, "free_motion": 5});
    c["batch"] = serde_json::json!({"sensor": 32, "transition": 16, "noise": 32, "end_to_end": 2, "free_motion": 32});
    let path = dir.join(format!("{name}.json"));
    std::fs::write(&path, c.to_string()).unwrap();
    path
}

/// A 12 s simulated bag at 10 Hz (`DIR/bag.mcap`) and its extracted arrays (`DIR/arrays`).
fn tiny_runs(dir: &Path) {
    tiny_runs_at(dir, &[("bag", 10)]);
}

/// 12 s simulated bags `DIR/NAME.mcap` at their rates (Hz), extracted together into
/// `DIR/arrays` (one run per bag).
fn tiny_runs_at(dir: &Path, bags: &[(&str, u32)]) {
    let d = |p: &str| dir.join(p).to_str().unwrap().to_string();
    let mut paths = Vec::new();
    for (name, rate) in bags {
        let bag = d(&format!("{name}.mcap"));
        let rate = rate.to_string();
        ok(
            "denkf sim",
            denkf(&[
                "sim",
                "--duration",
                "12",
                "--rate",
                &rate,
                "--placement",
                "2",
                "--out",
                &bag,
            ]),
        );
        paths.push(bag);
    }
    let mut args: Vec<&str> = vec!["extract"];
    args.extend(paths.iter().map(String::as_str));
    let arrays = d("arrays");
    args.extend(["--from-bag", "--out", &arrays]);
    ok("denkf extract", denkf(&args));
}

/// `denkf replay DIR/bag.mcap --from-bag` with the model and estimator: (its summary, stderr).
fn replay_tiny(dir: &Path, model: &str, estimator: &str) -> (serde_json::Value, String) {
    let json = dir.join("summary.json");
    let out = denkf(&[
        "replay",
        dir.join("bag.mcap").to_str().unwrap(),
        "--from-bag",
        "--summary-json",
        json.to_str().unwrap(),
        "--",
        "--ros-args",
        "-p",
        &format!("filter.model_dir:={model}"),
        "-p",
        &format!("filter.estimator:={estimator}"),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    ok(&format!("denkf replay {model} with {estimator}"), out);
    let summary = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    (summary, stderr)
}

#[test]
fn train_export_and_replay_a_tiny_model() {
    let dir = tempfile::tempdir().unwrap();
    let d = |p: &str| dir.path().join(p).to_str().unwrap().to_string();
    tiny_runs(dir.path());
    let config = tiny_config(dir.path(), "tiny");
    let train = |out: &str| ok("training", train_tiny(dir.path(), &config, out, &[]));
    let log = train("train_a");
    assert!(log.contains("trained in"), "{log}");
    // Every stage ran and validated.
    let ck = dir.path().join("train_a/tiny/checkpoint.pt");
    assert!(ck.is_file());
    let export = |ck: &Path, out: &str| {
        ok(
            "export",
            training(&["export", "--checkpoint", ck.to_str().unwrap(), "--out", out]),
        )
    };
    let exported = export(&ck, &d("model_a"));
    // The parity figure is printed and within 1e-5 (export fails above it).
    let diff: f64 = exported
        .rsplit("max |diff| ")
        .next()
        .and_then(|s| s.trim().parse().ok())
        .unwrap_or_else(|| panic!("no parity figure in {exported}"));
    assert!(diff <= 1e-5, "{exported}");

    // The manifest tells what the model was trained on.
    let manifest: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("model_a/manifest.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(
        manifest["trained"]["imu_labels"],
        serde_json::json!([[1, 5, 9, 15, 19]])
    );
    assert_eq!(manifest["trained"]["rates_hz"], serde_json::json!([10.0]));
    assert!(
        manifest["training"]["metrics"]["after_end_to_end"]["filter_position_mae_mm"].is_number()
    );
    // The free-motion model of the contact score: 21 lags over 2 s, its error std measured.
    let free = &manifest["free_motion"];
    assert_eq!(free["lags_s"].as_array().map(Vec::len), Some(21), "{free}");
    assert_eq!(
        free["module"]["inputs"][0]["shape"],
        serde_json::json!(["E", 21 * 40])
    );
    let std = free["residual_std"].as_array().unwrap();
    assert!(
        std.iter()
            .all(|v| v.as_f64().is_some_and(|v| v > 0.0 && v.is_finite())),
        "{free}"
    );
    // With its per-step error std (the shipped config's `free_motion_std: per_step`), rescaled
    // on held-out ticks.
    assert_eq!(
        free["module"]["outputs"][1],
        serde_json::json!({"name": "position_std", "shape": ["E", 3]}),
        "{free}"
    );
    let fitted = &manifest["training"]["metrics"]["free_motion"];
    assert!(
        fitted["std_scale"].as_array().is_some_and(|s| s.len() == 3),
        "{fitted}"
    );

    // The node loads and runs it.
    let replay = |model: &str, estimator: &str| replay_tiny(dir.path(), &d(model), estimator).0;
    let s = replay("model_a", "denkf");
    assert!(s["updated"].as_u64().unwrap() > 100, "{s}");
    assert_eq!(s["filter_errors"], 0, "{s}");
    assert!(s["pos_mae_mm"].as_f64().unwrap().is_finite(), "{s}");

    // Same seed, same data: the same exported bytes.
    train("train_b");
    export(
        &dir.path().join("train_b/tiny/checkpoint.pt"),
        &d("model_b"),
    );
    for file in [
        "transition.onnx",
        "sensor.onnx",
        "observation.onnx",
        "noise.onnx",
        "free_motion.onnx",
    ] {
        let a = std::fs::read(dir.path().join("model_a").join(file)).unwrap();
        let b = std::fs::read(dir.path().join("model_b").join(file)).unwrap();
        assert!(a == b, "{file} differs between two runs with one seed");
    }

    // Resume: a finished run resumes at its end and trains nothing more.
    let again = ok(
        "resume",
        train_tiny(dir.path(), &config, "train_a", &["--resume"]),
    );
    assert!(again.contains("resumed"), "{again}");

    // A run that continues this one with one-hot labels (`init_from`, as the shipped config
    // does): the conversion keeps the sensor's function, the export says so, the node runs it
    // with every estimator.
    let text = std::fs::read_to_string(&config).unwrap();
    let mut c: serde_json::Value = serde_json::from_str(&text).unwrap();
    c["name"] = "tiny-onehot".into();
    c["label_code"] = "one_hot".into();
    c["noise_form"] = "calibrated".into();
    c["end_to_end_start"] = "sensor_error".into();
    c["init_from"] = serde_json::json!({"config": "tiny", "checkpoint": "checkpoint-modular.pt"});
    c["steps"] = serde_json::json!({"sensor": 3, "transition": 0, "noise": 2, "end_to_end": 1, "free_motion": 0});
    let onehot = dir.path().join("tiny-onehot.json");
    std::fs::write(&onehot, c.to_string()).unwrap();
    let log = ok(
        "training from another run",
        train_tiny(dir.path(), &onehot, "train_a", &[]),
    );
    let diff: f64 = log
        .split("sensor output max |diff| ")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no conversion figure in {log}"));
    assert!(diff < 1e-5, "{log}");
    assert!(log.contains("r calibrated on held-out time"), "{log}");
    export(
        &dir.path().join("train_a/tiny-onehot/checkpoint.pt"),
        &d("model_onehot"),
    );
    let manifest: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("model_onehot/manifest.json")).unwrap(),
    )
    .unwrap();
    let pe = &manifest["embeddings"]["positional"];
    assert_eq!(pe["code"], "one_hot", "{pe}");
    assert_eq!(pe["d_model"], 20, "{pe}");
    // The noise model refitted in the calibrated form: its scale set on held-out time, where
    // its NLL is finite; the end-to-end stage leaves it be and only rescales it.
    let metrics = &manifest["training"]["metrics"];
    assert_eq!(metrics["noise_form"], "calibrated", "{metrics}");
    for stage in ["noise_scale_after_noise", "noise_scale_after_end_to_end"] {
        let r0 = metrics[stage]["r0"].as_array().unwrap();
        assert!(
            r0.iter()
                .all(|v| v.as_f64().is_some_and(|v| v > 0.0 && v.is_finite())),
            "{stage}: {metrics}"
        );
        assert!(metrics[stage]["held_out_nll"].as_f64().unwrap().is_finite());
    }
    for estimator in ["denkf", "dekf", "dpf"] {
        let s = replay("model_onehot", estimator);
        assert!(s["updated"].as_u64().unwrap() > 100, "{estimator}: {s}");
        assert!(
            s["pos_mae_mm"].as_f64().unwrap().is_finite(),
            "{estimator}: {s}"
        );
    }
}

/// The baselines trained end to end, in miniature: a run that starts from the shipped model's
/// exported modules (`init_from: {model}`, rebuilt from its ONNX files and checked against
/// them) and trains a few steps through the dEKF and through the DPF; each export says which
/// filter it was trained through, the node replays it with that estimator, and warns when it is
/// run with another.
#[test]
fn baselines_train_end_to_end_from_the_shipped_modules() {
    let dir = tempfile::tempdir().unwrap();
    let d = |p: &str| dir.path().join(p).to_str().unwrap().to_string();
    tiny_runs(dir.path());
    let text =
        std::fs::read_to_string(common::root().join("models/training/configs/dekf-pe-te.json"))
            .unwrap();
    for estimator in ["dekf", "dpf"] {
        let mut c: serde_json::Value = serde_json::from_str(&text).unwrap();
        let name = format!("tiny-{estimator}");
        c["name"] = name.clone().into();
        c["end_to_end_filter"] = estimator.into();
        c["ensemble"] = 8.into();
        c["train_runs"] = serde_json::json!(["*"]);
        c["free_motion_runs"] = serde_json::json!(["*"]);
        c["window"] = 4.into();
        c["end_to_end_window"] = 6.into();
        c["steps"]["end_to_end"] = 3.into();
        c["batch"]["end_to_end"] = 2.into();
        let config = dir.path().join(format!("{name}.json"));
        std::fs::write(&config, c.to_string()).unwrap();
        let log = ok(
            &format!("training through the {estimator}"),
            train_tiny(dir.path(), &config, "train", &[]),
        );
        assert!(log.contains("trained in"), "{log}");
        let model = d(&format!("model-{estimator}"));
        ok(
            "export",
            training(&[
                "export",
                "--checkpoint",
                &d(&format!("train/{name}/checkpoint.pt")),
                "--out",
                &model,
            ]),
        );
        let manifest: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(Path::new(&model).join("manifest.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(manifest["training"]["trained_through"], estimator);
        // The config holds the sensor in the stage (`end_to_end_frozen`): rebuilt from the
        // shipped graphs and exported again, it is the shipped graph byte for byte.
        let shipped = std::fs::read(common::root().join("models/denkf-pe-te/sensor.onnx")).unwrap();
        let sensor = std::fs::read(Path::new(&model).join("sensor.onnx")).unwrap();
        assert!(
            sensor == shipped,
            "the held sensor's graph differs from the shipped one"
        );
        assert!(
            std::fs::read(Path::new(&model).join("transition.onnx")).unwrap()
                != std::fs::read(common::root().join("models/denkf-pe-te/transition.onnx"))
                    .unwrap(),
            "the transition did not train"
        );
        // The stage validated through the baseline filter.
        let curve = &manifest["training"]["metrics"]["learning_curves"]["end_to_end"]["val"];
        assert!(curve.as_array().is_some_and(|v| !v.is_empty()), "{curve}");
        for run_as in [estimator, "denkf"] {
            let (s, stderr) = replay_tiny(dir.path(), &model, run_as);
            assert!(s["updated"].as_u64().unwrap() > 50, "{run_as}: {s}");
            assert!(s["pos_mae_mm"].as_f64().unwrap().is_finite(), "{s}");
            let warned = stderr.contains(&format!("trained end to end through the {estimator}"));
            assert_eq!(warned, run_as != estimator, "{run_as}: {stderr}");
        }
    }
}

/// A sensor whose window is fixed in time (`obs_window_spacing_s`): the trainer builds the
/// windows of the shared case as the node does (`src/onnx/window.rs` checks the node's side),
/// the export declares the window's timing and the node replays the model with it.
#[test]
fn a_sensor_window_fixed_in_time_trains_exports_and_replays() {
    let check = Command::new(common::python())
        .current_dir(common::root())
        .args(["models/tools/make_window_case.py", "--check"])
        .output()
        .unwrap();
    ok("the trainer's windows of the shared case", check);
    let dir = tempfile::tempdir().unwrap();
    let d = |p: &str| dir.path().join(p).to_str().unwrap().to_string();
    tiny_runs(dir.path());
    let config = tiny_config(dir.path(), "tiny-timed");
    let mut c: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&config).unwrap()).unwrap();
    c["obs_window_spacing_s"] = 0.05.into();
    c["obs_window_max_gap_s"] = 0.25.into();
    std::fs::write(&config, c.to_string()).unwrap();
    ok("training", train_tiny(dir.path(), &config, "train", &[]));
    let model = d("model-timed");
    ok(
        "export",
        training(&[
            "export",
            "--checkpoint",
            &d("train/tiny-timed/checkpoint.pt"),
            "--out",
            &model,
        ]),
    );
    let manifest: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(Path::new(&model).join("manifest.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(
        manifest["dims"]["obs_window_time"],
        serde_json::json!({"spacing_s": 0.05, "max_gap_s": 0.25})
    );
    for estimator in ["denkf", "sensor_only"] {
        let (s, _) = replay_tiny(dir.path(), &model, estimator);
        assert!(s["updated"].as_u64().unwrap() > 50, "{estimator}: {s}");
        assert!(s["pos_mae_mm"].as_f64().unwrap().is_finite(), "{s}");
    }
}

/// The trainer reads its runs from disk one at a time and writes their ticks into arrays
/// allocated once: on runs at three rates its normalisation is numpy's over all the runs, and
/// its samples are the runs' ticks end to end, drawing the same batches as samples built from
/// the runs in memory (`models/tools/samples_check.py`, which fails naming any difference).
#[test]
fn the_trainer_builds_its_samples_one_run_at_a_time() {
    let dir = tempfile::tempdir().unwrap();
    tiny_runs_at(dir.path(), &[("a", 5), ("b", 12), ("c", 30)]);
    let check = Command::new(common::python())
        .current_dir(common::root())
        .args(["models/tools/samples_check.py", "--data"])
        .arg(dir.path().join("arrays"))
        .output()
        .unwrap();
    let out = ok("samples_check", check);
    assert!(
        out.contains("3 runs") && out.contains("no difference"),
        "{out}"
    );
}

/// `sensor_rate_weighting: inverse_mse` weighs each training tick by 1 / its rate's current
/// mean error: on runs at two rates the manifest records one weight per trained rate (averaging
/// 1, not equal) and the sensor's error per rate; an unknown weighting is refused by name.
#[test]
fn the_sensor_can_weigh_each_rate_by_its_error() {
    let dir = tempfile::tempdir().unwrap();
    let d = |p: &str| dir.path().join(p).to_str().unwrap().to_string();
    tiny_runs_at(dir.path(), &[("slow", 5), ("fast", 20)]);
    let config = tiny_config(dir.path(), "tiny-weighted");
    let mut c: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&config).unwrap()).unwrap();
    c["sensor_rate_weighting"] = "bogus".into();
    std::fs::write(&config, c.to_string()).unwrap();
    let refused = train_tiny(dir.path(), &config, "train", &[]);
    assert!(!refused.status.success());
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(
        stderr.contains("sensor_rate_weighting 'bogus': none or inverse_mse"),
        "{stderr}"
    );
    c["sensor_rate_weighting"] = "inverse_mse".into();
    std::fs::write(&config, c.to_string()).unwrap();
    ok("training", train_tiny(dir.path(), &config, "train", &[]));
    let model = d("model-weighted");
    ok(
        "export",
        training(&[
            "export",
            "--checkpoint",
            &d("train/tiny-weighted/checkpoint.pt"),
            "--out",
            &model,
        ]),
    );
    let manifest: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(Path::new(&model).join("manifest.json")).unwrap(),
    )
    .unwrap();
    let metrics = &manifest["training"]["metrics"];
    let weights = metrics["sensor_rate_weight"].as_object().unwrap();
    let mut rates: Vec<&str> = weights.keys().map(String::as_str).collect();
    rates.sort();
    assert_eq!(rates, ["20", "5"], "{weights:?}");
    let w = |r: &str| weights[r].as_f64().unwrap();
    assert!(((w("5") + w("20")) / 2.0 - 1.0).abs() < 1e-3, "{weights:?}");
    assert!(
        w("5") > 0.0 && w("20") > 0.0 && w("5") != w("20"),
        "{weights:?}"
    );
    let by_rate = metrics["after_sensor"]["sensor_position_mae_mm_by_rate"]
        .as_object()
        .unwrap();
    assert_eq!(by_rate.len(), 2, "{by_rate:?}");
    assert!(
        by_rate.values().all(|v| v.as_f64().unwrap() > 0.0),
        "{by_rate:?}"
    );
}

/// `prepare --sets calibration test` simulates the evaluation sets alone (what calibrating or
/// evaluating a shipped model needs: no training runs), and `calibrate` refuses a calibration
/// set that lacks one of the protocol's per-rate bags, naming it, before any replay (a stale
/// bag of another layout beside them is not counted as one).
#[test]
fn prepare_makes_the_evaluation_sets_alone_and_calibrate_names_a_missing_rate_bag() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_str().unwrap();
    let prepare = training(&[
        "prepare",
        "--out",
        out,
        "--sets",
        "calibration",
        "test",
        "--test-seconds",
        "1",
    ]);
    ok("prepare --sets calibration test", prepare);
    let data = dir.path().join("data");
    let names = |set: &str| file_names(&data.join(set));
    assert!(!data.join("train").exists(), "training runs were simulated");
    // The protocol's 7 held-out placements at 7 test rates; 8 `C*` bags and 6 `R*` bags at
    // each of the 11 training rates.
    assert_eq!(names("test").len(), 49, "{:?}", names("test"));
    let calibration = names("calibration");
    assert_eq!(calibration.iter().filter(|n| n.starts_with('C')).count(), 8);
    assert_eq!(
        calibration.iter().filter(|n| n.starts_with('R')).count(),
        66
    );
    // Bag k counts over the rates in turn: R05 is the sixth 5 Hz bag, R06 the first at 6 Hz.
    assert!(
        calibration.contains(&"R05_5hz.mcap".to_string()),
        "{calibration:?}"
    );
    assert!(
        calibration.contains(&"R06_6hz.mcap".to_string()),
        "{calibration:?}"
    );

    let cal = data.join("calibration");
    std::fs::rename(cal.join("R05_5hz.mcap"), cal.join("R05_6hz.mcap")).unwrap();
    let model = dir.path().join("model");
    let default_dir =
        common::root().join(tensegrity_denkf::params::FilterParams::default().model_dir);
    let shipped = tensegrity_denkf::onnx::choose_model_dir(&default_dir, 30.0)
        .unwrap()
        .dir;
    std::fs::create_dir(&model).unwrap();
    std::fs::copy(shipped.join("manifest.json"), model.join("manifest.json")).unwrap();
    let before = std::fs::read(model.join("manifest.json")).unwrap();
    let calibrate = training(&[
        "calibrate",
        "--model",
        model.to_str().unwrap(),
        "--calibration",
        cal.to_str().unwrap(),
        "--contact-only",
    ]);
    assert!(!calibrate.status.success(), "calibrated without R05_5hz");
    let stderr = String::from_utf8_lossy(&calibrate.stderr);
    assert!(
        stderr.contains("1 of the 66 per-rate calibration bags missing (R05_5hz.mcap)"),
        "{stderr}"
    );
    assert_eq!(
        std::fs::read(model.join("manifest.json")).unwrap(),
        before,
        "the manifest was touched"
    );
}

/// `prepare --extra-train-bags N` adds push runs `Q*` (training rates in turn, their own run
/// seeds) beside the first `--train-bags`, whose names stay; a second `prepare` re-merges
/// nothing already merged, also once the per-group parts are deleted; and `--train-bags` beyond
/// what the seeds allow is refused.
#[test]
fn prepare_adds_push_runs_without_renaming_the_first() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_str().unwrap();
    let prepare = |extra: &[&str]| {
        let mut args = vec![
            "prepare",
            "--out",
            out,
            "--sets",
            "train",
            "--train-seconds",
            "2",
        ];
        args.extend_from_slice(extra);
        training(&args)
    };
    ok(
        "prepare --train-bags 2 --extra-train-bags 2",
        prepare(&["--train-bags", "2", "--extra-train-bags", "2"]),
    );
    let arrays = dir.path().join("arrays").join("train");
    let runs = file_names(&arrays);
    assert_eq!(
        runs,
        ["M000_5hz", "M001_6hz", "P000_5hz", "P001_6hz", "Q000_5hz", "Q001_6hz"],
        "{runs:?}"
    );
    let state = |run: &str| std::fs::read(arrays.join(run).join("state.npy")).unwrap();
    assert_ne!(state("P000_5hz"), state("Q000_5hz"), "Q000 is P000 again");
    let merged = arrays.join("P000_5hz").join("meta.json");
    let stamp = std::fs::metadata(&merged).unwrap().modified().unwrap();
    // Prepares with `extra` push runs and checks that P000's merged run was left as it was.
    let prepare_leaves_merged = |what: &str, extra: &str| {
        ok(
            what,
            prepare(&["--train-bags", "2", "--extra-train-bags", extra]),
        );
        assert_eq!(
            std::fs::metadata(&merged).unwrap().modified().unwrap(),
            stamp,
            "{what}: a merged run was merged again"
        );
    };
    prepare_leaves_merged("prepare again", "2");
    // The per-group parts and the bags may go once merged: a later prepare simulates and
    // extracts only the new run.
    let parts = dir.path().join("arrays").join("parts");
    std::fs::remove_dir_all(&parts).unwrap();
    let bags = dir.path().join("data").join("train");
    std::fs::remove_dir_all(&bags).unwrap();
    prepare_leaves_merged("prepare of one more run without the parts and bags", "3");
    let simulated = file_names(&bags);
    assert_eq!(
        simulated,
        ["Q002_8hz.mcap"],
        "simulated again: {simulated:?}"
    );
    assert!(
        arrays.join("Q002_8hz").join("meta.json").is_file(),
        "Q002 was not merged"
    );
    let extracted = file_names(&parts.join("g0"));
    assert_eq!(extracted, ["Q002_8hz"], "extracted again: {extracted:?}");
    let refused = prepare(&["--train-bags", "1001"]);
    assert!(
        !refused.status.success(),
        "1001 training bags were accepted"
    );
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(
        stderr.contains("--train-bags 1001: at most 1000"),
        "{stderr}"
    );
}

/// A config names the runs it trained on also where more were prepared since:
/// `{"glob": "Q*hz", "numbered_below": 1920}` keeps `Q000`-`Q1919` in the glob's name order
/// (`Q1000` sorts before `Q100_`) and leaves `Q1920` on; a bound that leaves no run, or a
/// misspelt key, is refused.
#[test]
fn a_config_names_its_runs_by_number_where_more_were_prepared() {
    let dir = tempfile::tempdir().unwrap();
    for run in [
        "Q000_5hz",
        "Q100_5hz",
        "Q1000_5hz",
        "Q1919_6hz",
        "Q1920_5hz",
        "Q3839_6hz",
    ] {
        std::fs::create_dir(dir.path().join(run)).unwrap();
        std::fs::write(dir.path().join(run).join("meta.json"), "{}").unwrap();
    }
    let resolve = |patterns: &str| {
        Command::new(common::python())
            .current_dir(common::root())
            .args([
                "-c",
                "import json, sys; from pathlib import Path; \
                 from models.training.train import resolve_runs; \
                 print(' '.join(p.name for p in resolve_runs(json.loads(sys.argv[1]), Path(sys.argv[2]))))",
                patterns,
            ])
            .arg(dir.path())
            .output()
            .unwrap()
    };
    let named = ok(
        "resolve_runs",
        resolve(r#"[{"glob": "Q*hz", "numbered_below": 1920}]"#),
    );
    assert_eq!(
        named.trim(),
        "Q000_5hz Q1000_5hz Q100_5hz Q1919_6hz",
        "{named}"
    );
    let all = ok("resolve_runs", resolve(r#"["Q*hz"]"#));
    assert_eq!(all.split_whitespace().count(), 6, "{all}");
    let none = resolve(r#"[{"glob": "Q3*hz", "numbered_below": 1920}]"#);
    assert!(!none.status.success(), "an empty selection was accepted");
    let stderr = String::from_utf8_lossy(&none.stderr);
    assert!(stderr.contains("numbered below 1920"), "{stderr}");
    let misspelt = resolve(r#"[{"glob": "Q*hz", "numbered_blow": 1920}]"#);
    assert!(!misspelt.status.success(), "a misspelt key was accepted");
    let stderr = String::from_utf8_lossy(&misspelt.stderr);
    assert!(stderr.contains("exactly those keys"), "{stderr}");
}

/// `models/tools/average_sensor.py` on two shipped models of one line: the result's sensor is
/// the mean of theirs weight by weight, every other module is the last one's, its manifest
/// names both, and the node replays it.
#[test]
fn averaging_two_models_sensors_gives_a_model_the_node_runs() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("averaged");
    let parents = [
        "models/denkf-pe-te-timed-more-runs-4",
        "models/denkf-pe-te-timed-more-runs-5",
    ];
    let tool = Command::new(common::python())
        .current_dir(common::root())
        .arg("models/tools/average_sensor.py")
        .args(parents)
        .args(["--name", "averaged", "--out", model.to_str().unwrap()])
        .output()
        .unwrap();
    let log = ok("average_sensor.py", tool);
    assert!(
        log.contains("sensor tensors averaged over 2 models"),
        "{log}"
    );
    // Rebuilt from the three directories' graphs, weight by weight.
    let check = r#"
import sys, tempfile, torch
from pathlib import Path
from models.training.from_model import checkpoint_from_model
with tempfile.TemporaryDirectory() as t:
    a, b, m = (torch.load(checkpoint_from_model(Path(p), Path(t) / f'{i}.pt'),
                          weights_only=False)['nets'] for i, p in enumerate(sys.argv[1:]))
for k in m:
    want = (a[k] + b[k]) / 2 if k.startswith('sensor.') else b[k]
    assert torch.allclose(m[k], want, atol=1e-6), k
assert any(not torch.equal(a[k], b[k]) for k in a if k.startswith('sensor.'))
print('checked', len(m))
"#;
    let checked = Command::new(common::python())
        .current_dir(common::root())
        .args(["-c", check])
        .args(parents)
        .arg(&model)
        .output()
        .unwrap();
    let log = ok("the averaged weights", checked);
    assert!(log.contains("checked"), "{log}");
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(model.join("manifest.json")).unwrap())
            .unwrap();
    assert_eq!(manifest["name"], "averaged");
    let over = &manifest["training"]["metrics"]["sensor_weights_averaged_over"];
    assert_eq!(over.as_array().map(Vec::len), Some(2), "{over}");
    tiny_runs(dir.path());
    let (s, _) = replay_tiny(dir.path(), model.to_str().unwrap(), "denkf");
    assert!(s["updated"].as_u64().unwrap() > 50, "{s}");
    // Its error is its parents' kind of error, not a broken model's.
    let (last, _) = replay_tiny(dir.path(), parents[1], "denkf");
    let (mae, parent) = (
        s["pos_mae_mm"].as_f64().unwrap(),
        last["pos_mae_mm"].as_f64().unwrap(),
    );
    assert!(
        mae < 1.3 * parent,
        "averaged {mae} mm, {} {parent} mm",
        parents[1]
    );
}
