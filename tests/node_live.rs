//! `denkf run` live: the node beside `denkf sim --publish`, read by a Cyclone DDS peer
//! (`tests/interop/node_peer.py`, the DDS under rmw_cyclonedds) standing in for an rclpy tool.
//!
//! Every DDS participant here lives in a private network namespace with only loopback: each test
//! checks that it runs in one and otherwise re-runs itself inside
//! `scripts/loopback-netns`, so no discovery packet reaches the LAN. Each test uses its
//! own ROS_DOMAIN_ID.

mod common;

use common::dds::{in_loopback_netns, Logged};

use serde_json::Value;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

/// `denkf` with a domain, loopback-only discovery and quiet DDS logs.
fn denkf(domain: u16) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_denkf"));
    cmd.current_dir(common::root())
        .env("ROS_DOMAIN_ID", domain.to_string())
        .env("ROS_DISTRO", "jazzy")
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        .env("RUST_LOG", "info,rustdds=error,ros2_client=warn");
    cmd
}

/// `denkf run --params-file launch_configs/sim_demo.yaml ARGS...`, started and subscribed.
fn start_node(domain: u16, dir: &Path, args: &[&str]) -> Logged {
    let mut cmd = denkf(domain);
    cmd.args(["run", "--params-file", "launch_configs/sim_demo.yaml"])
        .args(args);
    let mut node = Logged::spawn(cmd, dir, "denkf-run");
    node.wait_for("ready", Duration::from_secs(30), |_, err| {
        err.contains("ready: subscribed")
    });
    node
}

/// `node_peer.py ARGS...`.
fn node_peer(args: &[&str]) -> Command {
    let mut cmd = Command::new(common::python());
    cmd.arg(common::root().join("tests/interop/node_peer.py"))
        .args(args);
    cmd
}

/// Runs `node_peer.py ARGS...` to its end; its stdout.
fn run_node_peer(args: &[&str]) -> String {
    let out = node_peer(args).output().unwrap();
    assert!(
        out.status.success(),
        "node_peer.py {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// `node_peer.py listen JSON --domain D ARGS...`, started and its readers up.
fn start_listener(domain: u16, dir: &Path, json: &Path, args: &[&str]) -> Logged {
    let mut cmd = node_peer(&["listen", json.to_str().unwrap()]);
    cmd.args(["--domain", &domain.to_string()]).args(args);
    let mut peer = Logged::spawn(cmd, dir, "node_peer.py-listen");
    peer.wait_for("ready", Duration::from_secs(30), |out, _| {
        out.contains("ready")
    });
    peer
}

/// The summary line of `topic` (`  TOPIC  N msgs ...`, `  TOPIC  N sent ...`).
fn topic_line<'a>(stdout: &'a str, topic: &str) -> &'a str {
    stdout
        .lines()
        .find(|l| l.trim_start().starts_with(topic))
        .unwrap_or_else(|| panic!("no {topic} line in\n{stdout}"))
}

/// The count after the topic on its summary line.
fn topic_count(stdout: &str, topic: &str) -> u64 {
    let line = topic_line(stdout, topic);
    line.split_whitespace()
        .nth(1)
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no count in {line:?}"))
}

#[test]
fn node_estimates_live_beside_the_simulator() {
    if !in_loopback_netns("node_estimates_live_beside_the_simulator") {
        return;
    }
    const DOMAIN: u16 = 64;
    const RATE_HZ: f64 = 30.0;
    let dir = tempfile::tempdir().unwrap();

    let recording = dir.path().join("live.mcap");
    let record = recording.to_str().unwrap();
    let mut node = start_node(
        DOMAIN,
        dir.path(),
        &[
            "--record",
            record,
            "--ros-args",
            "-p",
            "inputs.mocap_topic:=/mocap/tip_pose",
        ],
    );

    let peer_json = dir.path().join("peer.json");
    let listen = ["--timeout", "30", "--idle", "1.0", "--trim", "1.0"];
    let mut peer = start_listener(DOMAIN, dir.path(), &peer_json, &listen);

    let mut sim_cmd = denkf(DOMAIN);
    sim_cmd.args([
        "sim",
        "--publish",
        "--duration",
        "6",
        "--seed",
        "3",
        "--imu-locations",
        "1,5,9,14,18",
    ]);
    let mut sim = Logged::spawn(sim_cmd, dir.path(), "denkf-sim");
    let sim_status = sim.finish(Duration::from_secs(30));
    assert!(sim_status.success(), "{}", sim.describe());
    node.signal("TERM");
    let node_status = node.finish(Duration::from_secs(10));
    assert!(
        node_status.success(),
        "the node did not exit 0 on SIGTERM ({node_status})\n{}",
        node.describe()
    );
    let peer_status = peer.finish(Duration::from_secs(20));
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(&peer_json).unwrap_or_default())
            .unwrap_or_else(|e| panic!("the peer's JSON: {e}\n{}", peer.describe()));
    assert!(
        peer_status.success(),
        "the peer failed ({peer_status})\n{}\n{report:#}",
        peer.describe()
    );
    assert_eq!(report["errors"], Value::Array(vec![]), "peer errors");

    // The node's own summary: it ran the pipeline on all six inputs and exited on SIGTERM.
    let out = node.stdout();
    assert!(out.contains("stopped by SIGTERM"), "{}", node.describe());
    assert!(out.contains("rejections: 0"), "{}", node.describe());

    eprintln!("topic                  count  steady  arrival Hz  stamp Hz");
    for topic in [
        "/denkf/pose",
        "/denkf/ensemble",
        "/denkf/virtual_force",
        "/tf",
    ] {
        let t = &report["topics"][topic];
        let count = t["count"].as_u64().unwrap();
        let rate = t["rate_arrival_hz"].as_f64().unwrap();
        let stamp_rate = t["rate_stamp_hz"].as_f64().unwrap();
        eprintln!(
            "{topic:<22} {count:>5} {:>7} {rate:>11.3} {stamp_rate:>9.3}",
            t["steady_count"]
        );
        // 6 s of input at 30 Hz, less start-up: well over 100 estimates.
        assert!(count >= 100, "{topic}: {count} messages");
        assert!(
            (rate - RATE_HZ).abs() <= 0.05 * RATE_HZ,
            "{topic}: {rate:.2} Hz on arrival over the steady part, expected {RATE_HZ} +- 5%"
        );
        if topic != "/tf" {
            assert!(
                (stamp_rate - RATE_HZ).abs() <= 0.01 * RATE_HZ,
                "{topic}: stamps at {stamp_rate:.3} Hz"
            );
        }
    }
    eprintln!(
        "pose delivery delay after the tick time (ms): {}",
        report["pose_delay_ms"]
    );
    let pose = report["topics"]["/denkf/pose"]["count"].as_u64().unwrap();
    assert!(pose > 0);
    let ensembles = report["ensemble_count"].as_u64().unwrap();
    let used = report["used_observation"].as_u64().unwrap();
    eprintln!(
        "used_observation {used}/{ensembles}; min eigenvalue pose {} ensemble {}; max asymmetry pose {} ensemble {}",
        report["min_eig_pose"], report["min_eig_ensemble"], report["max_asym_pose"], report["max_asym_ensemble"]
    );
    assert!(
        used * 10 >= ensembles * 8,
        "only {used} of {ensembles} ensemble messages used an observation"
    );
    assert!(report["min_eig_pose"].as_f64().unwrap() >= -1e-9);
    assert!(report["min_eig_ensemble"].as_f64().unwrap() >= -1e-9);

    let diag = &report["diagnostics"];
    let n_diag = diag["count"].as_u64().unwrap();
    assert!(n_diag >= 4, "{n_diag} diagnostics messages in ~7 s at 1 Hz");
    let last = &diag["last"];
    assert_eq!(last["name"], "/denkf: estimator");
    let values = &last["values"];
    for key in [
        "input./arm/imu/mount_01.rate_hz",
        "input./arm/pressure/command.rate_hz",
        "sync_dropped",
        "rejected",
        "step_latency_mean_ms",
        "predict_only_share",
        "model",
    ] {
        assert!(
            values.get(key).is_some(),
            "diagnostics lack {key}: {last:#}"
        );
    }
    assert!(
        values["model"].as_str().unwrap().contains("denkf-pe-te"),
        "{last:#}"
    );
    // Live error figures against the simulator's MoCap (its stamps are on the simulator's
    // epoch, so they are taken at arrival).
    let mocap_mae: f64 = values["mocap.position_mae_mm"]
        .as_str()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no mocap.position_mae_mm: {last:#}"));
    assert!(mocap_mae > 0.0 && mocap_mae < 200.0, "{last:#}");
    let line = out
        .lines()
        .find(|l| l.starts_with("accuracy vs the MoCap"))
        .unwrap_or_else(|| panic!("no MoCap accuracy line\n{out}"));
    let matched: u64 = line.split(['(', ' ']).find_map(|w| w.parse().ok()).unwrap();
    assert!(matched >= 100, "{line}");
    eprintln!("{line}");
    eprintln!(
        "diagnostics: {n_diag} messages; last: level {} `{}`, step latency mean {} ms",
        last["level"], last["message"], values["step_latency_mean_ms"]
    );

    assert_replay_reproduces_the_live_run(dir.path(), &recording, DOMAIN);
}

/// Live and replay run the same pipeline: replaying the recorded inputs (log time = arrival)
/// with the same params and seed gives the very estimates the node published.
fn assert_replay_reproduces_the_live_run(dir: &Path, recording: &Path, domain: u16) {
    let replayed = dir.join("replayed.mcap");
    let out = denkf(domain)
        .arg("replay")
        .arg(recording)
        .args(["--params-file", "launch_configs/sim_demo.yaml", "--out"])
        .arg(&replayed)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cat = |bag: &Path, topic: &str| {
        let out = denkf(domain)
            .args(["bag", "cat", "--topic", topic])
            .arg(bag)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8(out.stdout).unwrap()
    };
    // Replay ticks only up to the last recorded input; the node went on predicting until
    // SIGTERM, so the replay's estimates are the live ones up to there.
    let mut compared = 0;
    for topic in ["/denkf/pose", "/denkf/ensemble", "/denkf/virtual_force"] {
        let live = cat(recording, topic);
        let again = cat(&replayed, topic);
        let (n, m) = (live.lines().count(), again.lines().count());
        assert!(
            m >= 100 && m <= n,
            "{topic}: {n} live, {m} replayed estimates"
        );
        assert!(
            live.starts_with(&again),
            "{topic}: the replay differs from the live run"
        );
        compared += m;
    }
    eprintln!("replay of the live recording: {compared} estimates identical to the live ones");
}

#[test]
fn run_refuses_bad_ros_args_and_params_before_joining_dds() {
    if !in_loopback_netns("run_refuses_bad_ros_args_and_params_before_joining_dds") {
        return;
    }
    let run = |extra: &[&str]| {
        let out = denkf(65)
            .args(["run", "--params-file", "launch_configs/sim_demo.yaml"])
            .args(extra)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{extra:?} accepted");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let e = run(&["--ros-args", "-p", "schedule.rate_hz:=-1.0"]);
    assert!(e.contains("rate_hz"), "{e}");
    let e = run(&["--ros-args", "-p", "no_such_key:=1"]);
    assert!(e.contains("no_such_key"), "{e}");
    let e = run(&["--ros-args", "-p", "sync.queue_size:=0"]);
    assert!(e.contains("sync.queue_size"), "{e}");
    let e = run(&["--ros-args", "--bogus"]);
    assert!(e.contains("--bogus"), "{e}");
    let e = run(&["--ros-args", "-r", "__ns:=relative"]);
    assert!(e.contains("__ns"), "{e}");
    let e = run(&["stray"]);
    assert!(e.contains("stray"), "{e}");
    // A renamed node needs its own section (or `/**`), as in ROS 2.
    let e = run(&["--ros-args", "-r", "__node:=other"]);
    assert!(e.contains("other"), "{e}");
}

#[test]
fn run_honours_namespace_name_and_sigint() {
    if !in_loopback_netns("run_honours_namespace_name_and_sigint") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    // A params file for the renamed node, via `--ros-args --params-file` under `/**`.
    let text = std::fs::read_to_string(common::root().join("launch_configs/sim_demo.yaml"))
        .unwrap()
        .replace("denkf:\n", "/**:\n");
    let wildcard = dir.path().join("wild.yaml");
    std::fs::write(&wildcard, text).unwrap();
    let mut cmd = denkf(66);
    cmd.args(["run", "--params-file"]).arg(&wildcard).args([
        "--ros-args",
        "-r",
        "__ns:=/arm1",
        "-r",
        "__node:=est",
        "-r",
        "/diagnostics:=/diag",
        "-p",
        "schedule.rate_hz:=10.0",
        "-p",
        "ros.publish_tf:=false",
    ]);
    let mut node = Logged::spawn(cmd, dir.path(), "denkf-run");
    node.wait_for("ready", Duration::from_secs(30), |_, err| {
        err.contains("ready: subscribed")
    });
    let err = node.stderr();
    assert!(err.contains("/arm1/est/pose"), "{err}");
    assert!(err.contains("/arm1/est/virtual_force"), "{err}");
    assert!(err.contains("/diag") && !err.contains("/tf"), "{err}");
    std::thread::sleep(Duration::from_millis(500));
    node.signal("INT");
    let status = node.finish(Duration::from_secs(10));
    assert!(status.success(), "SIGINT: {status}\n{}", node.describe());
    let out = node.stdout();
    assert!(out.contains("stopped by SIGINT"), "{}", node.describe());
    assert!(out.contains("rate_hz: 10"), "{}", node.describe());
}

#[test]
fn run_counts_and_survives_bad_inputs() {
    if !in_loopback_netns("run_counts_and_survives_bad_inputs") {
        return;
    }
    const DOMAIN: u16 = 67;
    let dir = tempfile::tempdir().unwrap();
    let mut node = start_node(DOMAIN, dir.path(), &[]);
    let domain = DOMAIN.to_string();
    run_node_peer(&["bad", "--domain", &domain, "--duration", "3"]);
    node.signal("INT");
    let status = node.finish(Duration::from_secs(10));
    assert!(status.success(), "{status}\n{}", node.describe());
    let stdout = node.stdout();
    let count = |key: &str| -> u64 {
        stdout
            .split_whitespace()
            .find_map(|w| w.strip_prefix(&format!("{key}=")))
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("no {key} in\n{stdout}"))
    };
    // ~60 messages per topic in 3 s at 20 Hz, a few lost before discovery.
    assert!(count("non_finite") >= 20, "{stdout}");
    assert!(count("zero_stamp") >= 20, "{stdout}");
    assert!(count("wrong_pressure_count") >= 40, "{stdout}");
    // Rate-limited: one line per topic and reason per 5 s, not one per message.
    let lines = node
        .stderr()
        .lines()
        .filter(|l| l.contains("input rejected"))
        .count();
    assert!(
        (3..=6).contains(&lines),
        "{lines} rejection lines\n{}",
        node.describe()
    );
    assert!(stdout.contains("published: 0"), "{stdout}");
}

#[test]
fn run_serves_its_parameters() {
    if !in_loopback_netns("run_serves_its_parameters") {
        return;
    }
    use ros2_client::rcl_interfaces::{ListParametersRequest, ListParametersResponse};
    use ros2_client::{Name, ServiceMapping, ServiceTypeName};
    use tensegrity_denkf::dds::{to_ros2_qos, RosContext, DEFAULT_WHEN_FULL};
    use tensegrity_denkf::qos::QosProfile;

    const DOMAIN: u16 = 68;
    let dir = tempfile::tempdir().unwrap();
    let mut node = start_node(
        DOMAIN,
        dir.path(),
        &["--ros-args", "-p", "sync.queue_size:=7"],
    );

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let names = runtime.block_on(async {
        let context = RosContext::builder()
            .domain_id(DOMAIN)
            .loopback_only(true)
            .build()
            .unwrap();
        let mut probe = context.node("param_probe").bare().build().unwrap();
        let _spinner = probe.start_spinner().unwrap();
        let qos = to_ros2_qos(&QosProfile::reliable(1), DEFAULT_WHEN_FULL);
        let client = probe
            .inner_mut()
            .create_client::<ListParametersRequest, ListParametersResponse>(
                ServiceMapping::Enhanced,
                &Name::new("/denkf", "list_parameters").unwrap(),
                &ServiceTypeName::new("rcl_interfaces", "ListParameters"),
                qos.clone(),
                qos,
            )
            .unwrap();
        tokio::time::timeout(
            Duration::from_secs(10),
            client.wait_for_service(probe.inner_mut()),
        )
        .await
        .expect("no list_parameters service in 10 s");
        let response = tokio::time::timeout(
            Duration::from_secs(10),
            client.async_call_service(ListParametersRequest {
                prefixes: vec![],
                depth: 0,
            }),
        )
        .await
        .expect("no answer in 10 s")
        .expect("list_parameters failed");
        response.result.names
    });
    node.signal("TERM");
    assert!(node.finish(Duration::from_secs(10)).success());
    for name in [
        "schedule.rate_hz",
        "inputs.imu_topics",
        "sync.queue_size",
        "filter.model_dir",
        "filter.seed",
    ] {
        assert!(
            names.iter().any(|n| n == name),
            "{name} not listed: {names:?}"
        );
    }
    eprintln!("list_parameters: {} names: {names:?}", names.len());
}

#[test]
fn run_serves_reset_set_pose_and_its_parameters_to_a_cyclone_client() {
    if !in_loopback_netns("run_serves_reset_set_pose_and_its_parameters_to_a_cyclone_client") {
        return;
    }
    const DOMAIN: u16 = 69;
    let dir = tempfile::tempdir().unwrap();
    let recording = dir.path().join("live.mcap");
    let mut node = start_node(
        DOMAIN,
        dir.path(),
        &["--record", recording.to_str().unwrap()],
    );
    assert!(
        node.stderr()
            .contains("services /denkf/reset, /denkf/set_pose"),
        "{}",
        node.describe()
    );

    // The Cyclone DDS peer calls the services as an rmw_cyclonedds client (std_srvs/Trigger,
    // tensegrity_denkf_msgs/SetPose, the 16-byte request header) while the simulator feeds
    // the node.
    let peer_json = dir.path().join("services.json");
    let mut peer_cmd = node_peer(&["services", peer_json.to_str().unwrap()]);
    peer_cmd.args(["--domain", &DOMAIN.to_string(), "--timeout", "30"]);
    let mut peer = Logged::spawn(peer_cmd, dir.path(), "node_peer.py");
    peer.wait_for("ready", Duration::from_secs(30), |out, _| {
        out.contains("ready")
    });
    let mut sim_cmd = denkf(DOMAIN);
    sim_cmd.args([
        "sim",
        "--publish",
        "--duration",
        "9",
        "--seed",
        "4",
        "--imu-locations",
        "1,5,9,14,18",
    ]);
    let mut sim = Logged::spawn(sim_cmd, dir.path(), "denkf-sim");
    let peer_status = peer.finish(Duration::from_secs(40));
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(&peer_json).unwrap_or_default())
            .unwrap_or_else(|e| panic!("the peer's JSON: {e}\n{}", peer.describe()));
    eprintln!("services: {:#}", report["calls"]);
    assert!(
        peer_status.success(),
        "the peer failed ({peer_status})\n{}\n{report:#}\n{}",
        peer.describe(),
        node.describe()
    );
    assert_eq!(report["errors"], Value::Array(vec![]), "peer errors");
    let calls = &report["calls"];
    assert_eq!(calls["set_pose"]["reply"]["success"], true);
    assert_eq!(calls["reset"]["reply"]["success"], true);
    assert_eq!(calls["set_pose_bad_frame"]["reply"]["success"], false);
    assert!(calls["set_pose"]["distance_m"].as_f64().unwrap() < 0.005);
    assert!(calls["set_pose_topic"]["distance_m"].as_f64().unwrap() < 0.01);

    // The parameter services answer the rmw_cyclonedds client too: listed, read, typed and
    // described as the node has them; every set refused with its reason, nothing changed.
    let p = &report["parameters"];
    eprintln!("parameters (rmw_cyclonedds client): {p:#}");
    common::dds::assert_read_only_parameters(p);
    assert!(
        p["prefixes"]
            .as_array()
            .unwrap()
            .contains(&Value::from("sync")),
        "{p}"
    );
    let under_sync = p["names_under_sync"].as_array().unwrap();
    assert!(!under_sync.is_empty(), "{p}");
    assert!(
        under_sync
            .iter()
            .all(|n| n.as_str().unwrap().starts_with("sync.")),
        "{p}"
    );
    assert_eq!(p["value_types"], serde_json::json!([3, 9, 0]), "{p}");
    assert_eq!(p["types"], serde_json::json!([3, 2, 1]), "{p}");
    let atomically = &p["set_atomically"];
    assert_eq!(atomically["successful"], false, "{p}");
    assert!(
        atomically["reason"]
            .as_str()
            .unwrap()
            .contains("start-up only"),
        "{p}"
    );

    let sim_status = sim.finish(Duration::from_secs(30));
    assert!(sim_status.success(), "{}", sim.describe());
    node.signal("TERM");
    assert!(node.finish(Duration::from_secs(10)).success());
    let out = node.stdout();
    assert!(
        out.contains("resets: 1  set_pose calls: 2 (refused 1)"),
        "{}",
        node.describe()
    );
    assert!(out.contains("pose set 2"), "{}", node.describe());

    // The recording holds the calls: replay makes them at their arrival times and gives the
    // very estimates the node published, drawn poses and re-initialisation included.
    let replayed = dir.path().join("replayed.mcap");
    let run = denkf(DOMAIN)
        .arg("replay")
        .arg(&recording)
        .args(["--params-file", "launch_configs/sim_demo.yaml", "--out"])
        .arg(&replayed)
        .output()
        .unwrap();
    let replay_out = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(
        replay_out.contains("resets: 1  set_pose calls: 2 (refused 1)"),
        "{replay_out}"
    );
    let cat = |bag: &Path, topic: &str| {
        let out = denkf(DOMAIN)
            .args(["bag", "cat", "--topic", topic])
            .arg(bag)
            .output()
            .unwrap();
        assert!(out.status.success());
        String::from_utf8(out.stdout).unwrap()
    };
    for topic in ["/denkf/pose", "/denkf/ensemble"] {
        let live = cat(&recording, topic);
        let again = cat(&replayed, topic);
        let (n, m) = (live.lines().count(), again.lines().count());
        assert!(m >= 100 && m <= n, "{topic}: {n} live, {m} replayed");
        assert!(
            live.starts_with(&again),
            "{topic}: the replay differs from the live run"
        );
    }
}

#[test]
fn run_survives_publishers_of_another_type_or_incompatible_qos() {
    if !in_loopback_netns("run_survives_publishers_of_another_type_or_incompatible_qos") {
        return;
    }
    const DOMAIN: u16 = 73;
    let dir = tempfile::tempdir().unwrap();
    let node = run_beside_mismatched_publishers(DOMAIN, dir.path(), &[]);
    // DDS matches neither writer: nothing reaches the pipeline, nothing is published, and the
    // summary shows the inputs as they are: no message received.
    let stdout = node.stdout();
    for topic in ["/arm/imu/mount_01", "/arm/pressure/command"] {
        assert_eq!(topic_count(&stdout, topic), 0, "{stdout}");
    }
    assert!(stdout.contains("published: 0"), "{stdout}");
}

/// `denkf run ARGS` while `node_peer.py mismatched` publishes for 3 s what the default
/// readers cannot match; stopped by SIGTERM, exited 0.
fn run_beside_mismatched_publishers(domain: u16, dir: &Path, args: &[&str]) -> Logged {
    let mut node = start_node(domain, dir, args);
    let d = domain.to_string();
    run_node_peer(&["mismatched", "--domain", &d, "--duration", "3"]);
    node.signal("TERM");
    let status = node.finish(Duration::from_secs(10));
    assert!(status.success(), "{status}\n{}", node.describe());
    node
}

#[test]
fn qos_overrides_from_the_params_set_a_subscription_s_qos() {
    if !in_loopback_netns("qos_overrides_from_the_params_set_a_subscription_s_qos") {
        return;
    }
    const DOMAIN: u16 = 76;
    let dir = tempfile::tempdir().unwrap();
    // The best-effort pressure publisher the default (reliable) reader never matches is
    // matched once the params make the subscription best effort, as rclcpp's qos_overrides.
    let args = [
        "--ros-args",
        "-p",
        "qos_overrides./arm/pressure/command.subscription.reliability:=best_effort",
        "-p",
        "qos_overrides./nowhere.subscription.depth:=3",
    ];
    let node = run_beside_mismatched_publishers(DOMAIN, dir.path(), &args);
    let stdout = node.stdout();
    let received = topic_count(&stdout, "/arm/pressure/command");
    assert!(received >= 40, "{stdout}");
    // The IMU of another type still is not matched; the unknown topic is warned about.
    assert_eq!(topic_count(&stdout, "/arm/imu/mount_01"), 0, "{stdout}");
    assert!(
        node.stderr().contains("qos_overrides names /nowhere"),
        "{}",
        node.describe()
    );
}

#[test]
fn replay_publish_plays_the_bag_with_clock_at_the_recorded_rate() {
    if !in_loopback_netns("replay_publish_plays_the_bag_with_clock_at_the_recorded_rate") {
        return;
    }
    const DOMAIN: u16 = 74;
    const RATE_HZ: f64 = 30.0;
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("arm.mcap");
    common::run_ok(
        denkf(DOMAIN)
            .args(["sim", "--duration", "12", "--rate", "30", "--seed", "11"])
            .args(["--imu-locations", "1,5,9,14,18", "--out"])
            .arg(&bag),
    );
    let replay = |publish: bool| {
        let mut cmd = denkf(DOMAIN);
        cmd.arg("replay")
            .arg(&bag)
            .args(["--params-file", "launch_configs/sim_demo.yaml"]);
        if publish {
            cmd.args(["--publish", "--delay", "2"]);
        }
        cmd
    };

    let peer_json = dir.path().join("peer.json");
    let listen = [
        "--clock",
        "--timeout",
        "40",
        "--idle",
        "2.0",
        "--trim",
        "1.0",
    ];
    let mut peer = start_listener(DOMAIN, dir.path(), &peer_json, &listen);
    let mut played = Logged::spawn(replay(true), dir.path(), "replay-publish");
    let status = played.finish(Duration::from_secs(60));
    assert!(status.success(), "{status}\n{}", played.describe());
    let status = peer.finish(Duration::from_secs(60));
    assert!(status.success(), "{status}\n{}", peer.describe());

    // Publishing changes nothing in the estimates: the figures equal a plain replay's.
    let plain = replay(false).output().unwrap();
    assert!(plain.status.success());
    let accuracy = |text: &str| {
        text.lines()
            .find(|l| l.starts_with("accuracy vs"))
            .map(str::to_string)
            .unwrap_or_else(|| panic!("no accuracy line in\n{text}"))
    };
    let played_out = played.stdout();
    assert_eq!(
        accuracy(&played_out),
        accuracy(&String::from_utf8_lossy(&plain.stdout))
    );
    let sent = |topic: &str| topic_count(&played_out, topic);

    let report: Value = serde_json::from_slice(&std::fs::read(&peer_json).unwrap()).unwrap();
    assert_eq!(report["errors"].as_array().unwrap().len(), 0, "{report}");
    let pose = &report["topics"]["/denkf/pose"];
    // Every estimate arrives, paced at the recorded rate and stamped with bag time.
    assert_eq!(pose["count"].as_u64().unwrap(), sent("/denkf/pose"));
    for key in ["rate_arrival_hz", "rate_stamp_hz"] {
        let hz = pose[key].as_f64().unwrap();
        assert!((hz - RATE_HZ).abs() < 0.05 * RATE_HZ, "{key} {hz}");
    }
    assert!(sent("/arm/imu/mount_01") >= 359, "{played_out}");
    // /clock: 100 Hz of bag time plus each estimate's stamp, never back, spanning the poses,
    // running at x1.
    let clock = &report["clock"];
    let ticks = clock["count"].as_u64().unwrap();
    assert_eq!(ticks, sent("/clock"), "{clock}");
    let grid = 1190..=1201 + sent("/denkf/pose");
    assert!(grid.contains(&ticks), "{clock}");
    let speed = clock["speed"].as_f64().unwrap();
    assert!((speed - 1.0).abs() < 0.05, "{clock}");
    assert!(
        report["min_eig_pose"].as_f64().unwrap() >= -1e-9,
        "{report}"
    );
}

#[test]
fn node_estimates_a_bag_played_by_a_cyclone_peer() {
    if !in_loopback_netns("node_estimates_a_bag_played_by_a_cyclone_peer") {
        return;
    }
    const DOMAIN: u16 = 75;
    const RATE_HZ: f64 = 30.0;
    let dir = tempfile::tempdir().unwrap();
    let recording = dir.path().join("live.mcap");
    let mut node = start_node(
        DOMAIN,
        dir.path(),
        &["--record", recording.to_str().unwrap()],
    );
    let peer_json = dir.path().join("peer.json");
    let listen = ["--timeout", "30", "--idle", "1.0", "--trim", "1.0"];
    let mut listener = start_listener(DOMAIN, dir.path(), &peer_json, &listen);

    // The inputs come from the shipped bag, written by Cyclone DDS, not by this crate.
    let bag = common::root().join("bags/demo_30hz.mcap");
    let domain = DOMAIN.to_string();
    let sent = run_node_peer(&[
        "play",
        bag.to_str().unwrap(),
        "--domain",
        &domain,
        "--duration",
        "8",
    ]);
    node.signal("TERM");
    let status = node.finish(Duration::from_secs(10));
    assert!(status.success(), "{status}\n{}", node.describe());
    let status = listener.finish(Duration::from_secs(20));
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(&peer_json).unwrap_or_default())
            .unwrap_or_else(|e| panic!("the peer's JSON: {e}\n{}", listener.describe()));
    assert!(status.success(), "{status}\n{report:#}");
    assert_eq!(report["errors"], Value::Array(vec![]), "peer errors");

    // 8 s of the bag, six topics at 30 Hz: all of it arrived and none was refused.
    let n_sent: u64 = sent
        .trim()
        .strip_prefix("sent ")
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{sent}"));
    assert!((1440..=1446).contains(&n_sent), "{sent}");
    let out = node.stdout();
    assert!(out.contains("rejections: 0"), "{}", node.describe());
    for topic in ["/arm/imu/mount_01", "/arm/pressure/command"] {
        assert!(topic_count(&out, topic) >= 235, "{out}");
    }
    let pose = &report["topics"]["/denkf/pose"];
    let rate = pose["rate_arrival_hz"].as_f64().unwrap();
    assert!((rate - RATE_HZ).abs() <= 0.05 * RATE_HZ, "{pose}");
    // At least 200 of the ~240 sets reached the node, each used by a tick or superseded by a
    // newer one within the same tick (a peer starved of CPU delivers in bursts).
    let superseded: u64 = report["diagnostics"]["last"]["values"]["superseded_sets"]
        .as_str()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no superseded_sets: {report}"));
    assert!(
        report["used_observation"].as_u64().unwrap() + superseded >= 200,
        "{report}"
    );
    assert!(report["min_eig_pose"].as_f64().unwrap() >= -1e-9);
    assert!(report["min_eig_ensemble"].as_f64().unwrap() >= -1e-9);
    assert_replay_reproduces_the_live_run(dir.path(), &recording, DOMAIN);
}

/// Counts the Message records of an MCAP file (argv[1]) up to where it stops, with the official
/// MCAP library's stream reader (no summary needed); prints why it stopped, then the count.
const COUNT_MCAP_MESSAGES: &str = r#"
import sys
from mcap.records import Message
from mcap.stream_reader import StreamReader
n = 0
try:
    for record in StreamReader(open(sys.argv[1], "rb")).records:
        n += isinstance(record, Message)
except Exception as e:
    print("stopped:", type(e).__name__)
print(n)
"#;

/// A recording disk that fills up costs the recording, not the estimates: the node warns,
/// saying what the system said, stops recording and goes on publishing to the end. (The disk
/// is a 300 KiB tmpfs in a private mount namespace; root, as the loopback namespace is.)
#[test]
fn run_keeps_estimating_when_the_recording_disk_fills() {
    if !in_loopback_netns("run_keeps_estimating_when_the_recording_disk_fills") {
        return;
    }
    const DOMAIN: u16 = 93;
    let dir = tempfile::tempdir().unwrap();
    let disk = dir.path().join("disk");
    std::fs::create_dir(&disk).unwrap();
    let bin = env!("CARGO_BIN_EXE_denkf");
    // The recording is copied out of the private mount when the node has exited.
    let kept = dir.path().join("rec.mcap");
    let script = format!(
        "mount -t tmpfs -o size=300k tmpfs {d} || exit 1; {bin} run --params-file \
         launch_configs/sim_demo.yaml --record {d}/rec.mcap & pid=$!; \
         trap 'kill -TERM $pid' TERM; wait $pid; wait $pid; st=$?; \
         cp {d}/rec.mcap {k}; exit $st",
        d = disk.display(),
        k = kept.display()
    );
    let mut cmd = Command::new("unshare");
    cmd.current_dir(common::root())
        .args(["-m", "sh", "-c", &script])
        .env("ROS_DOMAIN_ID", DOMAIN.to_string())
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        .env("RUST_LOG", "info,rustdds=error,ros2_client=warn");
    let mut node = Logged::spawn(cmd, dir.path(), "denkf-run-on-a-small-disk");
    node.wait_for("ready", Duration::from_secs(30), |_, err| {
        err.contains("ready: subscribed")
    });
    let mut sim_cmd = denkf(DOMAIN);
    sim_cmd.args(["sim", "--publish", "--duration", "6", "--seed", "3"]);
    sim_cmd.args(["--imu-locations", "1,5,9,14,18"]);
    let mut sim = Logged::spawn(sim_cmd, dir.path(), "denkf-sim");
    assert!(
        sim.finish(Duration::from_secs(30)).success(),
        "{}",
        sim.describe()
    );
    node.signal("TERM");
    let status = node.finish(Duration::from_secs(10));
    assert!(status.success(), "{status}\n{}", node.describe());
    let err = node.stderr();
    assert!(
        err.contains("No space left on device") && err.contains("recording stopped"),
        "{}",
        node.describe()
    );
    let out = node.stdout();
    let published: u64 = out
        .split_whitespace()
        .skip_while(|w| *w != "published:")
        .nth(1)
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no published count\n{out}"));
    // 6 s at 30 Hz: the estimates went on after the disk filled (within about 3 s).
    assert!(
        published >= 120,
        "{published} published\n{}",
        node.describe()
    );
    // What reached the disk before it filled is readable: every chunk but the one being built
    // (the official MCAP library's stream reader; the full disk cut off the summary). With
    // rosbag2's 768 KiB chunks nothing was.
    let read = Command::new(common::python())
        .args(["-c", COUNT_MCAP_MESSAGES, kept.to_str().unwrap()])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&read.stdout).into_owned();
    let messages: u64 = text
        .lines()
        .last()
        .and_then(|l| l.trim().parse().ok())
        .unwrap_or_else(|| panic!("{text}{}", String::from_utf8_lossy(&read.stderr)));
    let size = std::fs::metadata(&kept).unwrap().len();
    // About a second of the inputs and estimates at least (some 300 messages).
    assert!(
        messages >= 300,
        "{messages} messages readable of a {size}-byte recording: {text}"
    );
}
