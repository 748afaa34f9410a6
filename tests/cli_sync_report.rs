//! `denkf sync-report` as a user runs it: on a bag with jittered IMU and pressure topics.

use std::process::Command;
use tensegrity_denkf::bag::BagWriter;
use tensegrity_denkf::msg::sensor_msgs::Imu;
use tensegrity_denkf::msg::std_msgs::Header;
use tensegrity_denkf::msg::{PressureCommand, Time};
use tensegrity_denkf::qos::QosProfile;

/// Three IMUs at 50 Hz with a few ms of stamp jitter and a pressure topic at 50 Hz; IMU 2 loses
/// every 10th message.
fn write_bag(path: &std::path::Path) {
    let mut writer = BagWriter::create(path, Default::default()).unwrap();
    let imus: Vec<_> = (0..3)
        .map(|k| {
            writer
                .add_topic::<Imu>(&format!("/imu/m{k}"), &QosProfile::sensor_data(5))
                .unwrap()
        })
        .collect();
    let pressure = writer
        .add_topic::<PressureCommand>("/pressure", &QosProfile::reliable(10))
        .unwrap();
    for step in 0..200i64 {
        let t = 1_000_000_000 + step * 20_000_000;
        for (k, topic) in imus.iter().enumerate() {
            if k == 2 && step % 10 == 5 {
                continue;
            }
            let jitter = ((step * 7 + k as i64 * 3) % 5 - 2) * 1_000_000;
            let stamp = t + jitter;
            let msg = Imu {
                header: Header {
                    stamp: Time::from_nanos(stamp),
                    frame_id: format!("m{k}"),
                },
                ..Default::default()
            };
            writer
                .write(
                    *topic,
                    (stamp + 2_000_000) as u64,
                    (stamp + 2_000_000) as u64,
                    &msg,
                )
                .unwrap();
        }
        let msg = PressureCommand {
            header: Header {
                stamp: Time::from_nanos(t),
                frame_id: "base".into(),
            },
            pressures: vec![0.0; 40],
        };
        writer
            .write(pressure, (t + 1_000_000) as u64, t as u64, &msg)
            .unwrap();
    }
    writer.finish().unwrap();
}

fn run(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_denkf"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn json_report_has_one_set_per_step_and_counts_drops() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("arm.mcap");
    write_bag(&bag);
    let topics = "/imu/m0,/imu/m1,/imu/m2,/pressure";
    let (ok, stdout, stderr) = run(&[
        "sync-report",
        bag.to_str().unwrap(),
        "--topics",
        topics,
        "--max-interval",
        "0.008",
        "--json",
    ]);
    assert!(ok, "{stderr}");
    let lines: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let (sets, summary) = lines.split_at(lines.len() - 1);
    let summary = &summary[0]["summary"];
    assert_eq!(summary["sets"].as_u64().unwrap() as usize, sets.len());
    // 20 of the 200 steps lack IMU 2; all others form a set (the last may still be queued).
    assert!((178..=180).contains(&sets.len()), "{} sets", sets.len());
    let mut previous = [i64::MIN; 4];
    for set in sets {
        let stamps: Vec<i64> = set["stamps_ns"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_i64().unwrap())
            .collect();
        assert_eq!(stamps.len(), 4);
        let span = stamps.iter().max().unwrap() - stamps.iter().min().unwrap();
        assert!(span <= 8_000_000, "span {span}");
        for (p, s) in previous.iter_mut().zip(&stamps) {
            assert!(s > p, "stamps must increase per topic");
            *p = *s;
        }
    }
    let topics = summary["topics"].as_array().unwrap();
    assert_eq!(topics[2]["pushed"].as_u64(), Some(180));
    assert!(
        topics[0]["dropped"].as_u64().unwrap() >= 19,
        "IMU 0's unmatched messages are dropped"
    );
    assert!(summary["largest_span_ns"].as_i64().unwrap() <= 8_000_000);
}

#[test]
fn exact_policy_and_bad_arguments() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("arm.mcap");
    write_bag(&bag);
    // Jittered stamps never match exactly across IMUs: no sets, drops counted.
    let (ok, stdout, _) = run(&[
        "sync-report",
        bag.to_str().unwrap(),
        "--topics",
        "/imu/m0,/pressure",
        "--policy",
        "exact",
    ]);
    assert!(ok);
    assert!(stdout.contains("summary:"), "{stdout}");
    let (ok, _, stderr) = run(&["sync-report", bag.to_str().unwrap(), "--topics", "/imu/m0"]);
    assert!(!ok);
    assert!(stderr.contains("2 to 9"), "{stderr}");
    let (ok, _, stderr) = run(&[
        "sync-report",
        bag.to_str().unwrap(),
        "--topics",
        "/imu/m0,/imu/m1",
        "--lower-bound",
        "/nope=0.01",
    ]);
    assert!(!ok);
    assert!(stderr.contains("/nope"), "{stderr}");
    let (ok, _, stderr) = run(&["sync-report", "/no/such.mcap", "--topics", "/a,/b"]);
    assert!(!ok);
    assert!(stderr.contains("/no/such.mcap"), "{stderr}");
}

/// The arm's six synchronised inputs, as in launch_configs/arm_default.yaml.
const ARM_TOPICS: &str = "/arm/imu/mount_01,/arm/imu/mount_05,/arm/imu/mount_09,/arm/imu/mount_14,/arm/imu/mount_18,/arm/pressure/command";

#[test]
fn shipped_bags_synchronise() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let report = |bag: &str| -> serde_json::Value {
        let path = root.join("bags").join(bag);
        let (ok, stdout, stderr) = run(&[
            "sync-report",
            path.to_str().unwrap(),
            "--topics",
            ARM_TOPICS,
            "--max-interval",
            "0.01",
            "--json",
        ]);
        assert!(ok, "{stderr}");
        serde_json::from_str(stdout.lines().last().unwrap()).unwrap()
    };
    // The demo bag: 60 s at 30 Hz with 0.5 ms jitter; every step forms a set.
    let demo = &report("demo_30hz.mcap")["summary"];
    assert!(demo["sets"].as_u64().unwrap() >= 1799, "{demo}");
    assert_eq!(demo["dropped_total"].as_u64(), Some(0), "{demo}");
    // The faults bag: IMU 9 silent 3 s (150 steps), IMU 18 late for 1 s: sets are lost there and
    // the other inputs' messages dropped, but the rest synchronises.
    let faults = &report("faults_50hz.mcap")["summary"];
    let sets = faults["sets"].as_u64().unwrap();
    assert!((700..=850).contains(&sets), "{faults}");
    assert!(
        faults["dropped_total"].as_u64().unwrap() >= 150 * 5,
        "{faults}"
    );
}

#[test]
fn the_arm_default_params_file_drives_the_report() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let bag = root.join("bags/demo_30hz.mcap");
    let params = root.join("launch_configs/arm_default.yaml");
    let (ok, stdout, stderr) = run(&[
        "sync-report",
        bag.to_str().unwrap(),
        "--params-file",
        params.to_str().unwrap(),
        "--json",
    ]);
    assert!(ok, "{stderr}");
    let summary: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    let topics: Vec<&str> = summary["summary"]["topics"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["topic"].as_str().unwrap())
        .collect();
    assert_eq!(topics.join(","), ARM_TOPICS);
    assert!(summary["summary"]["largest_span_ns"].as_i64().unwrap() <= 10_000_000);
    // A flag overrides the file: a 1 ms bound drops sets the 10 ms one kept.
    let (ok, stdout, _) = run(&[
        "sync-report",
        bag.to_str().unwrap(),
        "--params-file",
        params.to_str().unwrap(),
        "--max-interval",
        "0.001",
        "--json",
    ]);
    assert!(ok);
    let tight: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    assert!(tight["summary"]["sets"].as_u64() < summary["summary"]["sets"].as_u64());
}
