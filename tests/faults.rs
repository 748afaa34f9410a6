//! The fault suite's short version (`benches/faults.py`, which runs each scenario in its own
//! loopback-only network namespace with iptables dropping packets there): the node beside the
//! simulator rides through 20% packet loss, a 2 s partition and a restart of the publisher,
//! measured against the same run without the fault, and a restarted node publishes again soon.

mod common;

use serde_json::Value;
use std::process::Command;

fn row<'a>(rows: &'a [Value], name: &str) -> &'a Value {
    rows.iter()
        .find(|r| r["scenario"] == name)
        .unwrap_or_else(|| panic!("no {name} row in {rows:?}"))
}

#[test]
fn the_node_rides_through_packet_loss_a_partition_and_restarts() {
    let root = common::root();
    let netns = root.join("scripts/loopback-netns");
    if !Command::new(&netns)
        .arg("--check")
        .status()
        .is_ok_and(|s| s.success())
    {
        eprintln!("skipped: no network namespace can be made here, so no fault can be injected");
        return;
    }
    assert!(
        Command::new("iptables").arg("--version").output().is_ok(),
        "iptables is missing (scripts/setup.sh installs it)"
    );
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("faults.json");
    let out = common::run_ok(Command::new(common::python()).args([
        root.join("benches/faults.py").to_str().unwrap(),
        "--exe",
        env!("CARGO_BIN_EXE_denkf"),
        "--scenarios",
        "clean,loss-20,partition-2,publisher-restart,node-restart",
        "--duration",
        "10",
        "--domain",
        "140",
        "--json",
        json.to_str().unwrap(),
    ]));
    let table = String::from_utf8_lossy(&out.stdout);
    eprintln!("{table}");
    let rows: Vec<Value> = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let f = |r: &Value, k: &str| r[k].as_f64().unwrap_or_else(|| panic!("{k} in {r}"));
    let clean = row(&rows, "clean");
    for r in &rows {
        // Poses at the configured 30 Hz whatever the link does; no ensemble dropped; the
        // reliable pressure topic retransmits what was lost.
        assert!((f(r, "pose_rate_hz") - 30.0).abs() < 1.5, "{r}\n{table}");
        assert_eq!(f(r, "ensembles_dropped"), 0.0, "{r}");
        assert_eq!(f(r, "pressure_lost"), 0.0, "{r}");
    }
    // 20% loss: the IMUs that arrive are used (fewer than 10% of steps predict-only), the
    // error within 20% of the clean run's.
    let loss = row(&rows, "loss-20");
    assert!(f(loss, "partial_observations") > 0.0, "{loss}");
    assert!(f(loss, "predict_only_share") < 0.10, "{loss}\n{table}");
    assert!(
        f(loss, "position_mae_mm") <= 1.2 * f(clean, "position_mae_mm"),
        "{loss} vs {clean}"
    );
    // The partition: corrected poses within 1 s of the link's return, WARN while it lasts,
    // OK after.
    let cut = row(&rows, "partition-2");
    assert!(f(cut, "recovery_s") < 1.0, "{cut}");
    assert!(
        cut["diagnostics"]["during"]
            .as_array()
            .unwrap()
            .contains(&Value::from(1)),
        "{cut}"
    );
    assert_eq!(cut["diagnostics"]["after"], Value::from(vec![0]), "{cut}");
    // A driver restart (its stamps start over: a time jump) is ridden through within 1 s; a
    // node killed and started again publishes within 2 s.
    let driver = row(&rows, "publisher-restart");
    assert!(f(driver, "recovery_s") < 1.0, "{driver}");
    let node = row(&rows, "node-restart");
    assert!(f(node, "first_pose_s") < 2.0, "{node}");
    assert!(f(node, "recovery_s") < 2.0, "{node}");
}
