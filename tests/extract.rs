//! `denkf extract`: a bag's per-tick inputs through the node's own input stage, as NumPy arrays
//! that numpy reads; the ticks agree with `denkf replay`'s, the truth is interpolated.

mod common;

use std::process::Command;

fn denkf(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_denkf"))
        .current_dir(common::root())
        .args(args)
        .output()
        .unwrap()
}

/// Runs the Python `code` with numpy on the arrays in `dir` (its `sys.argv[1]`); it must pass.
fn check_with_numpy(code: &str, dir: &std::path::Path) {
    let py = Command::new(common::python())
        .args(["-c", code, dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        py.status.success(),
        "{}{}",
        String::from_utf8_lossy(&py.stdout),
        String::from_utf8_lossy(&py.stderr)
    );
}

#[test]
fn the_demo_bag_becomes_arrays_numpy_reads() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("arrays");
    let run = denkf(&[
        "extract",
        "bags/demo_30hz.mcap",
        "--params-file",
        "launch_configs/replay_test_models.yaml",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let run_dir = out.join("demo_30hz");
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["imu_labels"], serde_json::json!([1, 5, 9, 14, 18]));
    assert_eq!(meta["truth_topic"], "/mocap/tip_pose");
    // The same schedule as replay's: 1800 ticks of the 60 s bag at 30 Hz.
    assert_eq!(meta["ticks"], 1800);
    // numpy reads every array with the documented shapes; values are plausible.
    let check = r#"
import numpy as np, sys
d = sys.argv[1]
t = np.load(d + '/stamp_ns.npy'); n = len(t)
assert t.dtype == np.int64 and n == 1800 and np.all(np.diff(t) > 0)
obs = np.load(d + '/obs.npy'); assert obs.shape == (n, 30) and obs.dtype == np.float32
has = np.load(d + '/has_obs.npy').astype(bool); assert has.sum() > 1790
acc = obs[has].reshape(-1, 5, 6)[:, :, :3]
g = np.linalg.norm(acc, axis=2).mean(); assert 8.5 < g < 11.0, g
pres = np.load(d + '/present.npy'); assert pres.shape == (n, 5) and pres[has].all()
act = np.load(d + '/action.npy'); assert act.shape == (n, 40)
assert 0 < act.max() < 1000, act.max()  # kPa
s = np.load(d + '/state.npy'); assert s.shape == (n, 7)
ok = np.isfinite(s).all(axis=1); assert ok.sum() > 1790
q = s[ok, 3:]; assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
assert (np.sum(q[1:] * q[:-1], axis=1) > 0).all()  # one hemisphere along the run
print('ok', n)
"#;
    check_with_numpy(check, &run_dir);
}

#[test]
fn bad_arguments_are_refused_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_str().unwrap();
    let r = denkf(&[
        "extract",
        "bags/demo_30hz.mcap",
        "--out",
        out,
        "--action-unit",
        "psi",
    ]);
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("psi"));
    let r = denkf(&[
        "extract",
        "bags/demo_30hz.mcap",
        "--out",
        out,
        "--truth-topic",
        "/nope",
    ]);
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("/nope"));
}

/// With `step_on: set` extract ticks on the sets, as replay does: one tick per set, at its
/// arrival, each with its observation (the timer's grid of the same bag is 1800 ticks).
#[test]
fn extract_ticks_as_replay_does_with_step_on_set() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("arrays");
    let summary = dir.path().join("replay.json");
    let params = "launch_configs/replay_test_models.yaml";
    let set = ["--", "--ros-args", "-p", "schedule.step_on:=set"];
    for (command, flag, path) in [
        ("extract", "--out", &out),
        ("replay", "--summary-json", &summary),
    ] {
        let mut args = vec![command, "bags/demo_30hz.mcap", "--params-file", params];
        args.extend([flag, path.to_str().unwrap()]);
        args.extend(set);
        let run = denkf(&args);
        assert!(
            run.status.success(),
            "{command}: {}",
            String::from_utf8_lossy(&run.stderr)
        );
    }
    let replay: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let run_dir = out.join("demo_30hz");
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["ticks"], replay["ticks"]);
    assert_eq!(meta["ticks"], meta["sets"]);
    assert_eq!(meta["ticks_with_obs"], meta["ticks"]);
    assert_ne!(meta["ticks"], 1800, "the timer's schedule, not the sets'");
    // Stamped with the sets' arrivals: not the timer's grid from the first message.
    let check = r#"
import numpy as np, sys
t = np.load(sys.argv[1] + '/stamp_ns.npy')
assert np.all(np.diff(t) > 0)
period = np.diff(t).astype(float)
assert abs(np.median(period) - 1e9 / 30) < 2e6, np.median(period)
print('ok', len(t))
"#;
    check_with_numpy(check, &run_dir);
}
