//! The fault suite's short version (`benches/faults.py`, which runs each scenario in its own
//! loopback-only network namespace with iptables dropping packets there): the node beside the
//! simulator rides through 20% packet loss, a 2 s partition (and a 3 s one under 10% loss, whose
//! repair burst the reliable pressure subscription keeps whole) and a restart of the publisher,
//! measured against the same run without the fault, and a restarted node publishes again soon;
//! a recording disk slower than the recording costs the recording, never the estimates.

mod common;

use serde_json::Value;
use std::process::Command;

fn row<'a>(rows: &'a [Value], name: &str) -> &'a Value {
    rows.iter()
        .find(|r| r["scenario"] == name)
        .unwrap_or_else(|| panic!("no {name} row in {rows:?}"))
}

/// Whether a namespace (and so a fault) can be made here; says why not.
fn faults_can_be_injected() -> bool {
    let netns = common::root().join("scripts/loopback-netns");
    if !Command::new(&netns)
        .arg("--check")
        .status()
        .is_ok_and(|s| s.success())
    {
        eprintln!("skipped: no network namespace can be made here, so no fault can be injected");
        return false;
    }
    assert!(
        Command::new("iptables").arg("--version").output().is_ok(),
        "iptables is missing (scripts/setup.sh installs it)"
    );
    true
}

/// One fault run at a time: each is a node and a simulator at full rate, timed against a clean
/// run, which a second run beside it on a small machine would disturb.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// `benches/faults.py` over `scenarios` of `seconds` each from ROS domain `domain` on: its
/// rows and its table.
fn run_faults(scenarios: &str, seconds: u32, domain: u32) -> (Vec<Value>, String) {
    let _alone = ONE_AT_A_TIME
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("faults.json");
    let out = common::run_ok(Command::new(common::python()).args([
        common::root().join("benches/faults.py").to_str().unwrap(),
        "--exe",
        env!("CARGO_BIN_EXE_denkf"),
        "--scenarios",
        scenarios,
        "--duration",
        &seconds.to_string(),
        "--domain",
        &domain.to_string(),
        "--json",
        json.to_str().unwrap(),
    ]));
    let table = String::from_utf8_lossy(&out.stdout).into_owned();
    eprintln!("{table}");
    let rows = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    (rows, table)
}

#[test]
fn the_node_rides_through_packet_loss_a_partition_and_restarts() {
    if !faults_can_be_injected() {
        return;
    }
    // 20 s each, as the table in the README: in 10 s runs the error's run-to-run spread (the
    // clean run: 6.3 mm there, 9.5 over 20 s) once put 20% loss at 1.22x the clean run.
    let (rows, table) = run_faults(
        "clean,loss-20,partition-2,partition-3-loss-10,publisher-restart,node-restart",
        20,
        140,
    );
    let f = |r: &Value, k: &str| r[k].as_f64().unwrap_or_else(|| panic!("{k} in {r}"));
    let clean = row(&rows, "clean");
    for r in &rows {
        // Poses at the configured 30 Hz whatever the link does; no ensemble dropped; the
        // reliable pressure topic retransmits what was lost, and the node's deep pressure
        // history keeps what a repair burst delivers (a 3 s partition under 10% loss lost 1-2
        // commands in 5 of 15 runs at depth 10).
        assert!((f(r, "pose_rate_hz") - 30.0).abs() < 1.5, "{r}\n{table}");
        assert_eq!(f(r, "ensembles_dropped"), 0.0, "{r}");
        assert_eq!(f(r, "pressure_lost"), 0.0, "{r}");
        // A node with a recording on a disk that keeps up stops at once.
        if let Some(stop) = r["stop_s"].as_f64() {
            assert!(stop < 2.0, "{r}");
        }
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

/// The recording on a FUSE disk that writes 20 kB/s (`benches/slowfs.py`; the recording needs
/// about 60 kB/s): the queue fills after some 15 s, then records are dropped from the bag. A
/// DDS peer sees the poses at the configured rate and the recording's status WARN; the estimates
/// are those of the clean run; the stop waits for the disk a bounded time and the bag is closed
/// with its index.
#[test]
fn a_recording_disk_slower_than_the_recording_costs_the_recording_not_the_estimates() {
    if !faults_can_be_injected() {
        return;
    }
    if !std::path::Path::new("/dev/fuse").exists() {
        eprintln!("skipped: no /dev/fuse here, so no slow disk can be mounted");
        return;
    }
    let (rows, table) = run_faults("clean,slow-disk", 20, 150);
    let f = |r: &Value, k: &str| r[k].as_f64().unwrap_or_else(|| panic!("{k} in {r}"));
    let clean = row(&rows, "clean");
    let slow = row(&rows, "slow-disk");
    assert!(
        (f(slow, "pose_rate_hz") - 30.0).abs() < 1.5,
        "{slow}\n{table}"
    );
    assert!(
        f(slow, "position_mae_mm") <= 1.2 * f(clean, "position_mae_mm"),
        "{slow} vs {clean}"
    );
    assert!(f(slow, "recording_dropped") > 0.0, "{slow}");
    assert!(f(slow, "bag_messages") > 0.0, "{slow}");
    assert!(
        slow["diagnostics"]["recording"]
            .as_array()
            .unwrap()
            .contains(&Value::from(1)),
        "no WARN from the recording's status: {slow}"
    );
    // Inside the 10 s `ros2 launch` gives a process between SIGINT and SIGKILL.
    assert!(f(slow, "stop_s") < 10.0, "{slow}");
    assert_eq!(
        slow["peer_errors"],
        Value::from(Vec::<Value>::new()),
        "{slow}"
    );
}
