//! What the DDS tests share: running inside a loopback-only network namespace (re-running the
//! test through `scripts/loopback-netns` when needed, so no discovery packet reaches the LAN) and
//! child processes whose output goes to files. Where no namespace can be made (no root, no user
//! namespaces) the test re-runs with localhost-only discovery
//! (`ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`, and the Cyclone DDS peers confined to loopback by
//! `CYCLONEDDS_URI`) on its own `ROS_DOMAIN_ID`, and says so. `DENKF_TEST_NO_NETNS=1` takes that
//! path where a namespace could be made.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

const IN_NETNS: &str = "DENKF_TEST_IN_LOOPBACK_NETNS";
/// Set in a re-run with localhost-only discovery (no namespace could be made).
const LOCALHOST_ONLY: &str = "DENKF_TEST_LOCALHOST_ONLY";
/// Set to behave as where no namespace can be made.
const NO_NETNS: &str = "DENKF_TEST_NO_NETNS";
/// Cyclone DDS on the loopback interface only, multicast there even where `lo` is not flagged
/// for it, and 127.0.0.1 as a unicast discovery peer: the Cyclone peers' configuration in the
/// localhost-only re-run.
const CYCLONE_LOOPBACK_ONLY: &str = "<CycloneDDS><Domain id=\"any\"><General><Interfaces>\
    <NetworkInterface name=\"lo\" multicast=\"true\"/></Interfaces></General><Discovery><Peers>\
    <Peer address=\"127.0.0.1\"/></Peers><ParticipantIndex>auto</ParticipantIndex></Discovery>\
    </Domain></CycloneDDS>";

pub fn interfaces() -> Vec<String> {
    std::fs::read_to_string("/proc/self/net/dev")
        .unwrap_or_default()
        .lines()
        .skip(2)
        .filter_map(|l| l.split(':').next())
        .map(|n| n.trim().to_string())
        .collect()
}

/// True when the caller is already in a loopback-only namespace and should run the test body;
/// otherwise runs `test` again inside `loopback-netns` and returns false (the re-run's result
/// is asserted here).
pub fn in_loopback_netns(test: &str) -> bool {
    let ifaces = interfaces();
    if ifaces == ["lo"] || std::env::var_os(LOCALHOST_ONLY).is_some() {
        return true;
    }
    assert!(
        std::env::var_os(IN_NETNS).is_none(),
        "inside loopback-netns but the namespace has {ifaces:?}, not just lo"
    );
    let netns = super::root().join("scripts/loopback-netns");
    let exe = std::env::current_exe().expect("the test binary's path");
    let args = ["--exact", test, "--nocapture", "--test-threads=1"];
    // DENKF_TEST_NO_NETNS: take the localhost-only path even where a namespace could be made
    // (how that path is checked on a machine that can make them).
    let can_netns = std::env::var_os(NO_NETNS).is_none()
        && Command::new(&netns)
            .arg("--check")
            .status()
            .is_ok_and(|s| s.success());
    let status = if can_netns {
        Command::new(&netns)
            .arg(exe)
            .args(args)
            .env(IN_NETNS, "1")
            .status()
            .expect("starting scripts/loopback-netns")
    } else {
        eprintln!(
            "{test}: no network namespace can be made here: running with localhost-only \
             discovery on the test's own ROS_DOMAIN_ID"
        );
        let mut rerun = Command::new(exe);
        rerun
            .args(args)
            .env(LOCALHOST_ONLY, "1")
            .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST");
        // The Cyclone DDS peers read no ROS variable: confined to loopback by their own
        // configuration (else they discover on the machine's other interfaces).
        if std::env::var_os("CYCLONEDDS_URI").is_none() {
            rerun.env("CYCLONEDDS_URI", CYCLONE_LOOPBACK_ONLY);
        }
        rerun.status().expect("re-running the test")
    };
    assert!(status.success(), "{test} failed in its re-run: {status}");
    false
}

/// A child whose stdout and stderr go to files in `dir`.
pub struct Logged {
    child: Child,
    out: PathBuf,
    err: PathBuf,
    name: String,
}

impl Logged {
    pub fn spawn(mut cmd: Command, dir: &Path, name: &str) -> Self {
        let out = dir.join(format!("{name}.out"));
        let err = dir.join(format!("{name}.err"));
        let child = cmd
            .stdin(Stdio::null())
            .stdout(File::create(&out).unwrap())
            .stderr(File::create(&err).unwrap())
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        Self {
            child,
            out,
            err,
            name: name.to_string(),
        }
    }

    /// The child's process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// The child's resident set size (KiB, VmRSS), while it runs.
    pub fn rss_kib(&self) -> Option<u64> {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id())).ok()?;
        status
            .lines()
            .find_map(|l| l.strip_prefix("VmRSS:"))
            .and_then(|v| v.split_whitespace().next()?.parse().ok())
    }

    pub fn stdout(&self) -> String {
        std::fs::read_to_string(&self.out).unwrap_or_default()
    }

    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.err).unwrap_or_default()
    }

    pub fn describe(&self) -> String {
        format!(
            "--- {0} stdout\n{1}\n--- {0} stderr\n{2}",
            self.name,
            self.stdout(),
            self.stderr()
        )
    }

    /// Waits until `pred(stdout, stderr)` holds; panics after `limit` or if the child exits.
    pub fn wait_for(&mut self, what: &str, limit: Duration, pred: impl Fn(&str, &str) -> bool) {
        let deadline = Instant::now() + limit;
        loop {
            if pred(&self.stdout(), &self.stderr()) {
                return;
            }
            if let Some(status) = self.child.try_wait().unwrap() {
                panic!(
                    "{} exited ({status}) before {what}\n{}",
                    self.name,
                    self.describe()
                );
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                panic!(
                    "no {what} from {} in {limit:?}\n{}",
                    self.name,
                    self.describe()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits for the exit; kills the child and panics after `limit`.
    pub fn finish(&mut self, limit: Duration) -> ExitStatus {
        let deadline = Instant::now() + limit;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status;
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                let _ = self.child.wait();
                panic!(
                    "{} still running after {limit:?}\n{}",
                    self.name,
                    self.describe()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits for the exit as [`finish`](Self::finish) does and asserts that it succeeded.
    pub fn finish_ok(&mut self, limit: Duration) {
        let status = self.finish(limit);
        assert!(
            status.success(),
            "{} {status}\n{}",
            self.name,
            self.describe()
        );
    }

    /// Sends a signal (`TERM`, `INT`) with kill(1).
    pub fn signal(&self, signal: &str) {
        let ok = Command::new("kill")
            .arg(format!("-{signal}"))
            .arg(self.child.id().to_string())
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill -{signal} {}", self.name);
    }
}

impl Drop for Logged {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// What every parameter client's report must say of the node's read-only parameters (the
/// `parameters` of `tests/interop/rclpy_peer.py session` and `node_peer.py services`, run
/// against `launch_configs/sim_demo.yaml`): the usual names listed (`names`),
/// `schedule.rate_hz` and `inputs.imu_topics` read (`values`), `schedule.rate_hz` described as
/// read-only (`descriptors`), its set refused with the reason (`set`), the value unchanged
/// after it (`rate_hz_after_set`).
pub fn assert_read_only_parameters(p: &serde_json::Value) {
    let names: Vec<&str> = p["names"]
        .as_array()
        .unwrap_or_else(|| panic!("no parameter list: {p}"))
        .iter()
        .filter_map(serde_json::Value::as_str)
        .collect();
    for name in [
        "schedule.rate_hz",
        "inputs.imu_topics",
        "filter.model_dir",
        "sync.queue_size",
        "use_sim_time",
    ] {
        assert!(names.contains(&name), "{name} not listed: {names:?}");
    }
    assert_eq!(p["values"][0], 30.0, "{p}");
    assert_eq!(p["values"][1][0], "/arm/imu/mount_01", "{p}");
    assert_eq!(p["descriptors"][0]["name"], "schedule.rate_hz", "{p}");
    assert_eq!(p["descriptors"][0]["read_only"], true, "{p}");
    assert_eq!(p["set"][0]["successful"], false, "{p}");
    let reason = p["set"][0]["reason"].as_str().unwrap_or_default();
    assert!(reason.contains("start-up only"), "{p}");
    assert_eq!(p["rate_hz_after_set"], 30.0, "{p}");
}
