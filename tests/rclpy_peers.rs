//! The node beside ROS 2's own client: rclpy on rmw_fastrtps_cpp (ROS 2's default middleware,
//! PyPI wheels, `scripts/setup.sh --ros`) with `tensegrity_denkf_msgs` built by colcon
//! (`tests/interop/rclpy_peer.py`). rclpy drives the node as a robot driver does, echoes every
//! output (`/tf` through the tests' `tf2_msgs` stand-in, `tests/interop/tf2_msgs`), calls the
//! services and the parameter services, and follows `/clock` from
//! `denkf replay --publish` with `use_sim_time`. The Cyclone DDS peers of `tests/node_live.rs`
//! stay: one node answers both middlewares with the shipped params.
//!
//! Every DDS participant lives in a loopback-only network namespace (`scripts/loopback-netns`),
//! each test on its own ROS_DOMAIN_ID.

mod common;

use common::dds::{in_loopback_netns, Logged};
use serde_json::Value;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

fn denkf(domain: u16) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_denkf"));
    cmd.current_dir(common::root())
        .env("ROS_DOMAIN_ID", domain.to_string())
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        .env("RUST_LOG", "info");
    cmd
}

/// `rclpy_peer.py MODE JSON --seconds S` started on `domain` (ROS 2's default middleware).
fn start_rclpy_peer(domain: u16, dir: &Path, mode: &str, json: &Path, seconds: &str) -> Logged {
    let mut cmd = common::rclpy_script("rclpy_peer.py");
    cmd.args([mode, json.to_str().unwrap(), "--seconds", seconds])
        .env("ROS_DOMAIN_ID", domain.to_string())
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        .env_remove("RMW_IMPLEMENTATION");
    Logged::spawn(cmd, dir, &format!("rclpy_peer-{mode}"))
}

fn read_report(path: &Path, peer: &Logged) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap_or_default())
        .unwrap_or_else(|e| panic!("the rclpy peer's JSON: {e}\n{}", peer.describe()))
}

/// `denkf run` with the shipped sim_demo params (no per-middleware setting) on `domain`, then
/// `rclpy_peer.py MODE` beside it for `seconds`; the node stopped with SIGTERM; the peer's
/// report and the node (for its output).
fn run_beside_rclpy(domain: u16, dir: &Path, mode: &str, seconds: &str) -> (Value, Logged) {
    let mut node_cmd = denkf(domain);
    node_cmd.args(["run", "--params-file", "launch_configs/sim_demo.yaml"]);
    let mut node = Logged::spawn(node_cmd, dir, "denkf-run");
    node.wait_for("ready", Duration::from_secs(30), |_, err| {
        err.contains("ready: subscribed")
    });
    let json = dir.join(format!("{mode}.json"));
    let mut peer = start_rclpy_peer(domain, dir, mode, &json, seconds);
    peer.finish_ok(Duration::from_secs(90));
    node.signal("TERM");
    node.finish_ok(Duration::from_secs(10));
    let r = read_report(&json, &peer);
    eprintln!("rclpy {mode}: {r:#}");
    (r, node)
}

#[test]
fn rclpy_drives_echoes_calls_and_configures_the_node() {
    if !in_loopback_netns("rclpy_drives_echoes_calls_and_configures_the_node") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    // The shipped params as they are: no per-middleware setting.
    let (r, node) = run_beside_rclpy(81, dir.path(), "session", "10");

    // Driven by rclpy publishers, the node estimates at its rate; every output decodes in rclpy.
    let echo = &r["echo"];
    let poses = echo["pose"]["count"].as_u64().unwrap();
    assert!(
        poses >= 200,
        "{poses} poses in 10 s at 30 Hz\n{}",
        node.describe()
    );
    for topic in ["pose", "ensemble", "virtual_force", "tf"] {
        assert_eq!(echo[topic]["errors"], Value::Array(vec![]), "{topic}");
        let n = echo[topic]["count"].as_u64().unwrap();
        assert!(
            n + 3 >= poses && n <= poses + 3,
            "{topic}: {n} vs {poses} poses"
        );
    }
    assert_eq!(echo["ensemble"]["ensemble_size"], 32);
    // /tf as tf2_ros listens: one transform per pose, base -> tip (the params' frames).
    assert_eq!(echo["tf"]["transforms"], 1, "{echo}");
    assert_eq!(
        echo["tf"]["frames"],
        serde_json::json!(["base", "tip"]),
        "{echo}"
    );
    assert_eq!(echo["virtual_force"]["p"], 10.0);
    assert!(
        echo["diagnostics"]["count"].as_u64().unwrap() >= 5,
        "{echo}"
    );
    assert_eq!(echo["diagnostics"]["level"], 0, "{echo}");
    // The node counted what rclpy sent: the pressure topic is reliable, so every command after
    // discovery matched the two (a volatile writer drops what it wrote before: at most ~1 s).
    let out = node.stdout();
    let sent = r["sent"]["pressure"].as_u64().unwrap();
    let received: u64 = out
        .lines()
        .find(|l| l.trim_start().starts_with("/arm/pressure/command"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no pressure count in\n{out}"));
    assert!(
        received <= sent && received + 30 >= sent,
        "{received} of {sent} pressure commands\n{out}"
    );

    // Services from rclpy on Fast DDS, with the shipped params.
    let calls = &r["calls"];
    assert_eq!(calls["reset"]["success"], true, "{calls}");
    assert_eq!(calls["set_pose"]["success"], true, "{calls}");
    assert_eq!(calls["set_pose_bad_frame"]["success"], false, "{calls}");
    assert!(
        calls["set_pose_bad_frame"]["message"]
            .as_str()
            .unwrap()
            .contains("not_a_frame"),
        "{calls}"
    );
    assert!(
        out.contains("resets: 1  set_pose calls: 1 (refused 1)"),
        "{}",
        node.describe()
    );

    // Parameters listed, described, read; a set refused with the reason, the value unchanged.
    common::dds::assert_read_only_parameters(&r["parameters"]);

    // An rclpy subscriber asking for transient-local durability of a volatile topic is told so
    // (rmw's incompatible-QoS event) and gets nothing; the node carries on.
    let q = &r["incompatible_qos"];
    assert!(q["events"].as_u64().unwrap() >= 1, "{q}");
    assert!(q["policy"].as_str().unwrap().contains("DURABILITY"), "{q}");
    assert_eq!(q["messages"], 0);
}

#[test]
fn rclpy_follows_the_replay_clock_with_use_sim_time() {
    if !in_loopback_netns("rclpy_follows_the_replay_clock_with_use_sim_time") {
        return;
    }
    const DOMAIN: u16 = 82;
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("arm.mcap");
    common::run_ok(
        denkf(DOMAIN)
            .args(["sim", "--duration", "8", "--rate", "30", "--seed", "12"])
            .args(["--imu-locations", "1,5,9,14,18", "--out"])
            .arg(&bag),
    );

    let json = dir.path().join("clock.json");
    let mut peer = start_rclpy_peer(DOMAIN, dir.path(), "clock", &json, "14");
    peer.wait_for("ready", Duration::from_secs(30), |out, _| {
        out.contains("ready")
    });
    let mut replay = denkf(DOMAIN);
    replay.arg("replay").arg(&bag).args([
        "--params-file",
        "launch_configs/sim_demo.yaml",
        "--publish",
        "--delay",
        "2",
    ]);
    Logged::spawn(replay, dir.path(), "replay-publish").finish_ok(Duration::from_secs(40));
    peer.finish_ok(Duration::from_secs(40));
    let r = read_report(&json, &peer);
    eprintln!("rclpy clock: {r:#}");

    // rclpy's clock runs on /clock: bag time, not the wall's.
    let ticks = r["clock_ticks"].as_u64().unwrap();
    assert!(ticks >= 700, "{r}");
    let (first, last) = (
        r["clock_first_s"].as_f64().unwrap(),
        r["clock_last_s"].as_f64().unwrap(),
    );
    assert!((last - first - 8.0).abs() < 0.5, "{r}");
    let sim_now = r["sim_now_s"].as_f64().unwrap();
    assert!((sim_now - last).abs() < 1e-6, "{r}");
    assert!(
        (r["wall_now_s"].as_f64().unwrap() - sim_now).abs() > 60.0,
        "{r}"
    );
    // Each pose arrives stamped in that time, just after rclpy's clock reached it.
    assert!(r["poses"].as_u64().unwrap() >= 200, "{r}");
    let lag = &r["pose_lag_s"];
    assert!(lag["min"].as_f64().unwrap() >= -0.05, "{r}");
    assert!(lag["max"].as_f64().unwrap() < 0.2, "{r}");
}

#[test]
fn an_imu_driver_that_leaves_and_returns_with_another_qos_is_taken_back() {
    if !in_loopback_netns("an_imu_driver_that_leaves_and_returns_with_another_qos_is_taken_back") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (r, node) = run_beside_rclpy(83, dir.path(), "imu-return", "15");
    let topic = r["topic"].as_str().unwrap();
    let phase = |name: &str| &r["phases"][name];
    let levels = |name: &str| -> Vec<u64> {
        phase(name)["levels"]
            .as_array()
            .unwrap()
            .iter()
            .filter_map(Value::as_u64)
            .collect()
    };

    // Poses at the node's 30 Hz in every phase (5 s each): the four IMUs left carry the gap.
    for name in ["before", "gone", "back"] {
        let poses = phase(name)["poses"].as_u64().unwrap();
        assert!(poses >= 120, "{name}: {poses} poses\n{}", node.describe());
    }
    // While its driver is gone, /diagnostics warns and names it.
    let gone = phase("gone");
    assert!(levels("gone").contains(&1), "{gone}");
    let named = gone["messages"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .any(|m| m.contains("silent") && m.contains(topic));
    assert!(named, "{gone}");
    assert!(
        gone["silent"]
            .as_array()
            .unwrap()
            .contains(&Value::from("true")),
        "{gone}"
    );
    // Back on a reliable publisher (drivers use best effort; the node's best-effort reader
    // matches either): in the sets again, at its rate, and the node is OK.
    let back = phase("back");
    assert_eq!(levels("back").last(), Some(&0), "{back}");
    assert_eq!(
        back["silent"].as_array().unwrap().last(),
        Some(&Value::from("false")),
        "{back}"
    );
    let rate: f64 = back["rate_hz"]
        .as_array()
        .unwrap()
        .last()
        .and_then(Value::as_str)
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no rate for {topic} in {back}"));
    assert!((rate - 30.0).abs() < 3.0, "{rate} Hz\n{back}");
}
