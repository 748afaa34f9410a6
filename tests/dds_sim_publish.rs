//! `denkf sim --publish` on DDS against a Cyclone DDS peer (`tests/interop/dds_peer.py`), the DDS
//! under rmw_cyclonedds, standing in for an rclpy tool.
//!
//! Every DDS participant here lives in a private network namespace with only loopback: each test
//! checks that it runs in one (`scripts/test.sh` runs `cargo test` inside
//! `scripts/loopback-netns`) and otherwise re-runs itself inside one, so no discovery
//! packet can reach the LAN. Each test uses its own ROS_DOMAIN_ID.

mod common;

use common::dds::{in_loopback_netns, Logged};

use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use tensegrity_denkf::bag::BagReader;
use tensegrity_denkf::msg::geometry_msgs::{PoseStamped, WrenchStamped};
use tensegrity_denkf::msg::sensor_msgs::Imu;
use tensegrity_denkf::msg::{PressureCommand, RosMessage};

/// Set on the re-run inside the namespace, so that a namespace with more than loopback fails
/// instead of recursing.
const SIM_EPOCH_NS: i64 = tensegrity_denkf::arm::SIM_EPOCH_NS;

fn denkf() -> Command {
    Command::new(env!("CARGO_BIN_EXE_denkf"))
}

/// The publisher's environment: its own domain, loopback-only discovery, quiet RustDDS.
fn publish_command(domain: u16, args: &[&str]) -> Command {
    let mut cmd = denkf();
    cmd.arg("sim")
        .arg("--publish")
        .args(args)
        .env("ROS_DOMAIN_ID", domain.to_string())
        .env("ROS_DISTRO", "jazzy")
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        .env("RUST_LOG", "info,rustdds=warn");
    cmd
}

fn stamp_ns(v: &Value) -> i64 {
    let stamp = &v["header"]["stamp"];
    stamp["sec"].as_i64().unwrap() * 1_000_000_000 + stamp["nanosec"].as_i64().unwrap()
}

/// Every message of the bag, per topic, as plain values (the same shape the peer writes).
fn bag_messages(path: &Path) -> BTreeMap<String, Vec<Value>> {
    fn plain<T: RosMessage>(m: &tensegrity_denkf::bag::BagMessage) -> Value {
        serde_json::to_value(m.decode::<T>().unwrap()).unwrap()
    }
    let mut out: BTreeMap<String, Vec<Value>> = BTreeMap::new();
    for m in BagReader::open(path).unwrap() {
        let m = m.unwrap();
        let value = match m.topic.type_name.as_str() {
            "sensor_msgs/msg/Imu" => plain::<Imu>(&m),
            "tensegrity_denkf_msgs/msg/PressureCommand" => plain::<PressureCommand>(&m),
            "geometry_msgs/msg/PoseStamped" => plain::<PoseStamped>(&m),
            "geometry_msgs/msg/WrenchStamped" => plain::<WrenchStamped>(&m),
            other => panic!("unexpected type {other} in the bag"),
        };
        out.entry(m.topic.name.clone()).or_default().push(value);
    }
    out
}

/// JSON values equal, numbers compared as f64 (Python writes 0.0 where Rust may write 0).
fn same(a: &Value, b: &Value) -> bool {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => x.as_f64() == y.as_f64(),
        (Value::Array(x), Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(p, q)| same(p, q))
        }
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| same(v, w)))
        }
        _ => a == b,
    }
}

/// `  /topic   N` lines of `denkf sim`'s summary.
fn summary_counts(stdout: &str) -> BTreeMap<String, u64> {
    stdout
        .lines()
        .filter_map(|l| {
            let mut words = l.split_whitespace();
            let topic = words.next()?;
            let count = words.next()?.parse().ok()?;
            topic.starts_with('/').then(|| (topic.to_string(), count))
        })
        .collect()
}

fn wall_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

#[test]
fn publishes_the_arm_live_to_a_cyclone_peer() {
    if !in_loopback_netns("publishes_the_arm_live_to_a_cyclone_peer") {
        return;
    }
    const DOMAIN: u16 = 61;
    let dir = tempfile::tempdir().unwrap();
    let run = ["--duration", "3", "--speed", "1", "--seed", "1"];

    // The same traffic recorded (deterministic): what the peer should see, message for message.
    let bag = dir.path().join("reference.mcap");
    let out = denkf()
        .args(["sim", "--out", bag.to_str().unwrap()])
        .args(&run[..2])
        .args(&run[4..])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let expected = bag_messages(&bag);
    let labels: Vec<String> = expected
        .keys()
        .filter_map(|t| t.strip_prefix("/arm/imu/mount_"))
        .map(|l| l.trim_start_matches('0').to_string())
        .collect();
    assert_eq!(labels.len(), 5, "topics {:?}", expected.keys());
    for (topic, messages) in &expected {
        assert!(
            (148..=151).contains(&messages.len()),
            "{topic}: {} messages in 3 s at 50 Hz",
            messages.len()
        );
    }

    let peer_json = dir.path().join("peer.json");
    let mut peer_cmd = Command::new(common::python());
    peer_cmd
        .arg(common::root().join("tests/interop/dds_peer.py"))
        .arg("listen")
        .arg(&peer_json)
        .args(["--domain", &DOMAIN.to_string()])
        .args(["--imus", &labels.join(",")])
        .args(["--ground-truth", "--timeout", "40", "--idle", "1.5"]);
    let mut peer = Logged::spawn(peer_cmd, dir.path(), "dds_peer.py");
    peer.wait_for("ready", Duration::from_secs(30), |out, _| {
        out.contains("ready")
    });

    let spawned_wall = wall_s();
    let spawned = Instant::now();
    let mut publisher = Logged::spawn(publish_command(DOMAIN, &run), dir.path(), "denkf");
    let status = publisher.finish(Duration::from_secs(30));
    let publish_wall = spawned.elapsed().as_secs_f64();
    assert!(status.success(), "denkf failed\n{}", publisher.describe());
    let peer_status = peer.finish(Duration::from_secs(30));
    assert!(
        peer_status.success(),
        "the peer failed ({peer_status})\n{}\n{}",
        peer.describe(),
        std::fs::read_to_string(&peer_json).unwrap_or_default()
    );

    // The live traffic is the bag's.
    let sent = summary_counts(&publisher.stdout());
    let expected_counts: BTreeMap<String, u64> = expected
        .iter()
        .map(|(t, m)| (t.clone(), m.len() as u64))
        .collect();
    assert_eq!(sent, expected_counts, "{}", publisher.describe());
    let log = publisher.stderr();
    // One progress line per wall second (the simulated time it shows depends on the load).
    let progress_lines = log
        .lines()
        .filter(|l| l.contains(" / 3.0 s simulated,"))
        .count();
    assert!(
        progress_lines >= 2,
        "{progress_lines} progress lines\n{log}"
    );
    assert!(
        (2.9..8.0).contains(&publish_wall),
        "3 s at x1 took {publish_wall:.2} s (start-up included)"
    );

    let report: Value = serde_json::from_str(&std::fs::read_to_string(&peer_json).unwrap())
        .expect("the peer's JSON");
    assert_eq!(report["errors"], Value::Array(vec![]), "peer errors");
    eprintln!(
        "topic                          sent  received  lost: at start, later  first sample after spawn"
    );
    for (topic, messages) in &expected {
        let got = &report["topics"][topic];
        let received = got["messages"].as_array().expect("messages");
        assert_eq!(got["count"].as_u64(), Some(received.len() as u64));
        let n = messages.len();
        assert!(
            received.len() * 10 >= n * 6,
            "{topic}: {} of {n} messages arrived (< 60%)",
            received.len()
        );
        assert!(received.len() <= n, "{topic}: duplicates");
        // Every sample decodes to exactly the bag's message with that stamp, in order.
        let mut next = 0;
        for r in received {
            let t = stamp_ns(r);
            let at = messages[next..]
                .iter()
                .position(|m| stamp_ns(m) == t)
                .unwrap_or_else(|| panic!("{topic}: stamp {t} not in the bag or out of order"));
            let m = &messages[next + at];
            assert!(same(r, m), "{topic} at {t}:\n peer {r}\n bag  {m}");
            next += at + 1;
        }
        let first_stamp = stamp_ns(&received[0]);
        let lost_at_start = messages
            .iter()
            .take_while(|m| stamp_ns(m) < first_stamp)
            .count();
        let lost_later = n - lost_at_start - received.len();
        let first_after = got["first_wall_s"].as_f64().unwrap() - spawned_wall;
        eprintln!(
            "{topic:<28} {n:>6} {:>9} {lost_at_start:>15} {lost_later:>6}   {first_after:.3} s (sample at t = {:.3} s)",
            received.len(),
            (first_stamp - SIM_EPOCH_NS) as f64 * 1e-9
        );
    }
    if let Some(line) = log.lines().find(|l| l.contains("readers discovered")) {
        eprintln!("publisher: {}", line.trim());
    }
    eprintln!("publisher ran {publish_wall:.3} s");
}

#[test]
fn stops_cleanly_on_sigterm_and_sigint() {
    if !in_loopback_netns("stops_cleanly_on_sigterm_and_sigint") {
        return;
    }
    const DOMAIN: u16 = 62;
    let dir = tempfile::tempdir().unwrap();
    for signal in ["TERM", "INT"] {
        let mut publisher = Logged::spawn(
            publish_command(DOMAIN, &["--duration", "60", "--speed", "2"]),
            dir.path(),
            &format!("denkf-{signal}"),
        );
        publisher.wait_for("progress", Duration::from_secs(20), |_, err| {
            err.contains(" / 60.0 s simulated,")
        });
        publisher.signal(signal);
        let status = publisher.finish(Duration::from_secs(5));
        assert!(
            status.success(),
            "SIG{signal}: exit {status}\n{}",
            publisher.describe()
        );
        let out = publisher.stdout();
        assert!(
            out.contains(&format!("stopped by SIG{signal}")),
            "{}",
            publisher.describe()
        );
        let sent = summary_counts(&out);
        assert!(
            sent.get("/arm/imu/mount_01")
                .is_some_and(|&n| (40..2000).contains(&n)),
            "{sent:?}"
        );
    }
}

#[test]
fn refuses_bad_publish_arguments_before_joining_dds() {
    if !in_loopback_netns("refuses_bad_publish_arguments_before_joining_dds") {
        return;
    }
    let run = |args: &[&str]| {
        let out = denkf()
            .args(args)
            .env("ROS_DOMAIN_ID", "63")
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?} accepted");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    assert!(run(&["sim", "--publish", "--speed", "0"]).contains("--speed"));
    assert!(run(&["sim", "--publish", "--speed", "inf"]).contains("--speed"));
    assert!(run(&["sim", "--publish", "--duration=-1"]).contains("--duration"));
    assert!(run(&["sim", "--publish", "--out", "x.mcap"]).contains("cannot be used"));
    assert!(run(&["sim", "--out", "x.mcap", "--speed", "2"]).contains("--publish"));
    let bad_domain = denkf()
        .args(["sim", "--publish", "--duration", "1"])
        .env("ROS_DOMAIN_ID", "300")
        .output()
        .unwrap();
    assert!(!bad_domain.status.success());
    assert!(
        String::from_utf8_lossy(&bad_domain.stderr).contains("ROS_DOMAIN_ID=\"300\""),
        "{}",
        String::from_utf8_lossy(&bad_domain.stderr)
    );
}
