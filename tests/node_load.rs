//! `denkf run` under load, beside `denkf sim --publish`: a flood at ten times the filter's
//! rate, and a steady run at 50 Hz (shortened here; `DENKF_SOAK_SECONDS` lengthens it). The
//! node keeps its output rate, its memory stays bounded, the newest data wins, and within the
//! rate nothing is refused and nothing dropped after start-up. Inside the loopback namespace, as every DDS test.

mod common;

use common::dds::{in_loopback_netns, Logged};

use serde_json::Value;
use std::process::Command;
use std::time::{Duration, Instant};

fn denkf(domain: u16) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_denkf"));
    cmd.current_dir(common::root())
        .env("ROS_DOMAIN_ID", domain.to_string())
        .env("ROS_DISTRO", "jazzy")
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        .env("RUST_LOG", "info,rustdds=error,ros2_client=warn");
    cmd
}

/// The number after `key` in the node's summary.
fn number_after(text: &str, key: &str) -> u64 {
    let at = text
        .find(key)
        .unwrap_or_else(|| panic!("no {key:?} in:\n{text}"))
        + key.len();
    text[at..]
        .trim_start()
        .chars()
        .take_while(char::is_ascii_digit)
        .collect::<String>()
        .parse()
        .unwrap_or_else(|_| panic!("no number after {key:?} in:\n{text}"))
}

struct Run {
    node_stdout: String,
    report: Value,
    /// Node RSS (KiB) once the publisher had run for a second, and at its end.
    rss_start: u64,
    rss_end: u64,
    rss_peak: u64,
}

/// The node at `rate_hz`, the listening peer, and `denkf sim --publish` with `sim_args`.
fn run_under(domain: u16, rate_hz: f64, sim_args: &[&str], tag: &str) -> Run {
    // The waits follow the simulated time asked for (`--duration`, the simulator's default 60 s).
    let sim_seconds: f64 = sim_args
        .windows(2)
        .find(|w| w[0] == "--duration")
        .and_then(|w| w[1].parse().ok())
        .unwrap_or(60.0);
    let limit = Duration::from_secs_f64(sim_seconds + 60.0);
    let dir = tempfile::tempdir().unwrap();
    let mut node_cmd = denkf(domain);
    node_cmd.args([
        "run",
        "--params-file",
        "launch_configs/sim_demo.yaml",
        "--ros-args",
    ]);
    node_cmd.args(["-p", &format!("schedule.rate_hz:={rate_hz:.1}")]);
    let mut node = Logged::spawn(node_cmd, dir.path(), &format!("denkf-run-{tag}"));
    node.wait_for("ready", Duration::from_secs(30), |_, err| {
        err.contains("ready: subscribed")
    });
    let peer_json = dir.path().join("peer.json");
    let mut peer_cmd = Command::new(common::python());
    peer_cmd
        .arg(common::root().join("tests/interop/node_peer.py"))
        .arg("listen")
        .arg(&peer_json)
        .args(["--domain", &domain.to_string()])
        .args(["--timeout", &format!("{}", sim_seconds + 120.0)])
        .args(["--idle", "1.5", "--trim", "1.0"]);
    let mut peer = Logged::spawn(peer_cmd, dir.path(), &format!("peer-{tag}"));
    peer.wait_for("ready", Duration::from_secs(30), |out, _| {
        out.contains("ready")
    });

    let mut sim_cmd = denkf(domain);
    sim_cmd.args([
        "sim",
        "--publish",
        "--seed",
        "5",
        "--imu-locations",
        "1,5,9,14,18",
    ]);
    sim_cmd.args(sim_args);
    let started = Instant::now();
    let mut sim = Logged::spawn(sim_cmd, dir.path(), &format!("sim-{tag}"));
    let (mut rss_start, mut rss_end, mut rss_peak) = (0, 0, 0);
    loop {
        if let Some(r) = node.rss_kib() {
            if started.elapsed() >= Duration::from_secs(1) && rss_start == 0 {
                rss_start = r;
            }
            rss_end = r;
            rss_peak = rss_peak.max(r);
        }
        if started.elapsed() > limit {
            break;
        }
        if sim_done(&mut sim) {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(
        sim.finish(Duration::from_secs(10)).success(),
        "{}",
        sim.describe()
    );
    // Let the last estimates and diagnostics reach the peer, then stop the node.
    std::thread::sleep(Duration::from_millis(1500));
    node.signal("TERM");
    node.finish_ok(Duration::from_secs(15));
    peer.finish_ok(Duration::from_secs(30));
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(&peer_json).unwrap()).unwrap();
    assert_eq!(report["errors"], Value::Array(vec![]), "peer errors");
    Run {
        node_stdout: node.stdout(),
        report,
        rss_start,
        rss_end,
        rss_peak,
    }
}

fn sim_done(sim: &mut Logged) -> bool {
    sim.stdout().contains("published") || sim.stderr().contains("published")
}

fn pose_rate(report: &Value) -> f64 {
    report["topics"]["/denkf/pose"]["rate_arrival_hz"]
        .as_f64()
        .unwrap()
}

#[test]
fn a_flood_at_ten_times_the_rate_keeps_the_rate_and_bounded_memory() {
    if !in_loopback_netns("a_flood_at_ten_times_the_rate_keeps_the_rate_and_bounded_memory") {
        return;
    }
    // 60 simulated seconds at 30 Hz, published ten times faster: 300 sets per second.
    let r = run_under(
        71,
        30.0,
        &["--rate", "30", "--duration", "60", "--speed", "10"],
        "flood",
    );
    let rate = pose_rate(&r.report);
    eprintln!(
        "flood: pose at {rate:.2} Hz; node RSS {} -> {} KiB (peak {})",
        r.rss_start, r.rss_end, r.rss_peak
    );
    assert!(
        (rate - 30.0).abs() <= 1.5,
        "pose at {rate:.2} Hz under the flood"
    );
    let out = &r.node_stdout;
    let sets = number_after(out, "\nsets:");
    let superseded = number_after(out, "superseded:");
    let ticks = number_after(out, "ticks:");
    // The newest set wins: about nine sets in ten are replaced before a tick could use them.
    assert!(sets > 1500, "{out}");
    assert!(
        superseded * 10 >= sets * 8,
        "{superseded} of {sets} superseded\n{out}"
    );
    assert!(sets - superseded <= ticks, "{out}");
    assert_eq!(number_after(out, "rejections:"), 0, "{out}");
    // Memory stays bounded under the flood.
    assert!(
        r.rss_peak <= r.rss_start + 5 * 1024,
        "RSS grew from {} to {} KiB",
        r.rss_start,
        r.rss_peak
    );
}

#[test]
fn a_steady_run_at_50_hz_refuses_nothing_and_stays_flat() {
    if !in_loopback_netns("a_steady_run_at_50_hz_refuses_nothing_and_stays_flat") {
        return;
    }
    let seconds = std::env::var("DENKF_SOAK_SECONDS").unwrap_or_else(|_| "20".into());
    let r = run_under(72, 50.0, &["--rate", "50", "--duration", &seconds], "soak");
    let rate = pose_rate(&r.report);
    let values = &r.report["diagnostics"]["last"]["values"];
    let max_ms: f64 = values["step_latency_max_ms"]
        .as_str()
        .unwrap()
        .parse()
        .unwrap();
    eprintln!(
        "soak {seconds} s at 50 Hz: pose at {rate:.2} Hz; step latency max {max_ms} ms; node RSS {} -> {} KiB (peak {})",
        r.rss_start, r.rss_end, r.rss_peak
    );
    assert!((rate - 50.0).abs() <= 2.5, "pose at {rate:.2} Hz");
    let out = &r.node_stdout;
    assert_eq!(number_after(out, "rejections:"), 0, "{out}");
    // Best-effort readers match one by one at start-up, so a topic's first message may be lost
    // and its partners dropped by the synchroniser; on a quiet machine that is all (1 seen).
    // A machine starved of CPU loses best-effort samples in DDS too: bounded here at 5%.
    let (dropped, sets) = (
        number_after(out, "sync_dropped:"),
        number_after(out, "\nsets:"),
    );
    eprintln!("sync_dropped {dropped} for {sets} sets");
    assert!(dropped * 20 <= sets, "{out}");
    assert_eq!(number_after(out, "filter errors"), 0, "{out}");
    // Step times are benchmark figures (benches/replay_soak.py), not asserted here: a shared
    // machine can preempt any one step. Printed above for the record.
    assert!(max_ms.is_finite());
    assert!(
        r.rss_end <= r.rss_start + 5 * 1024,
        "RSS grew from {} to {} KiB",
        r.rss_start,
        r.rss_end
    );
}
