//! `denkf sim` as a user runs it: deterministic bags, the shipped bags reproducible from the
//! documented command, readable by the official MCAP tools and rosbags.

mod common;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use tensegrity_denkf::bag::BagReader;
use tensegrity_denkf::msg::sensor_msgs::Imu;

fn denkf(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_denkf"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "denkf {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn counts(bag: &Path) -> BTreeMap<String, u64> {
    let mut counts = BTreeMap::new();
    for m in BagReader::open(bag).unwrap() {
        *counts.entry(m.unwrap().topic.name.clone()).or_default() += 1;
    }
    counts
}

#[test]
fn same_seed_same_bytes_other_placement_other_signals() {
    let dir = tempfile::tempdir().unwrap();
    // The file name is part of the bag's rosbag2 metadata: same name, separate folders.
    let bag = |name: &str, extra: &[&str]| {
        std::fs::create_dir_all(dir.path().join(name)).unwrap();
        let path = dir.path().join(name).join("run.mcap");
        let mut args = vec![
            "sim",
            "--out",
            path.to_str().unwrap(),
            "--duration",
            "5",
            "--rate",
            "50",
        ];
        args.extend_from_slice(extra);
        denkf(&args);
        path
    };
    let a = bag("a.mcap", &["--imu-locations", "1,5,9,14,18", "--seed", "4"]);
    let b = bag("b.mcap", &["--imu-locations", "1,5,9,14,18", "--seed", "4"]);
    assert!(
        std::fs::read(&a).unwrap() == std::fs::read(&b).unwrap(),
        "same seed, other bytes"
    );
    let c = bag(
        "c.mcap",
        &["--imu-locations", "2,6,10,14,18", "--seed", "4"],
    );
    let counts_a = counts(&a);
    assert_eq!(counts_a["/arm/imu/mount_01"], 250);
    assert_eq!(counts_a["/arm/pressure/command"], 250);
    assert_eq!(counts_a["/mocap/tip_pose"], 250);
    let counts_c = counts(&c);
    assert!(
        counts_c.contains_key("/arm/imu/mount_02") && !counts_c.contains_key("/arm/imu/mount_01")
    );
    // Layer-4 mount 14 is in both placements and reads the same; mount 1 and 2 read differently.
    let imu = |bag: &Path, topic: &str| -> Vec<Imu> {
        BagReader::open(bag)
            .unwrap()
            .map(Result::unwrap)
            .filter(|m| m.topic.name == topic)
            .map(|m| m.decode::<Imu>().unwrap())
            .collect()
    };
    assert_eq!(imu(&a, "/arm/imu/mount_14"), imu(&c, "/arm/imu/mount_14"));
    let (m1, m2) = (imu(&a, "/arm/imu/mount_01"), imu(&c, "/arm/imu/mount_02"));
    assert!(m1
        .iter()
        .zip(&m2)
        .any(|(x, y)| x.linear_acceleration != y.linear_acceleration));
    let d = bag("d.mcap", &["--imu-locations", "1,5,9,14,18", "--seed", "5"]);
    assert!(
        std::fs::read(&a).unwrap() != std::fs::read(&d).unwrap(),
        "other seed, same bytes"
    );
}

/// The `denkf sim` lines of scripts/make_bags.sh, continuation lines joined.
fn documented_bag_commands() -> Vec<Vec<String>> {
    let script = std::fs::read_to_string(common::root().join("scripts/make_bags.sh")).unwrap();
    let joined = script.replace("\\\n", " ");
    joined
        .lines()
        .filter_map(|l| l.trim().strip_prefix("$denkf "))
        .map(|l| l.split_whitespace().map(str::to_string).collect())
        .collect()
}

#[test]
fn shipped_bags_are_reproduced_by_the_documented_command() {
    let dir = tempfile::tempdir().unwrap();
    let commands = documented_bag_commands();
    assert!(commands.len() >= 3);
    for mut args in commands {
        let out_at = args.iter().position(|a| a == "--out").unwrap() + 1;
        let shipped = common::root().join(&args[out_at]);
        let fresh = dir.path().join(shipped.file_name().unwrap());
        args[out_at] = fresh.to_str().unwrap().to_string();
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        denkf(&refs);
        assert!(
            std::fs::read(&shipped).unwrap() == std::fs::read(&fresh).unwrap(),
            "{} differs from what its command writes now: run scripts/make_bags.sh",
            shipped.display()
        );
    }
}

#[test]
fn shipped_bags_decode_with_mcap_ros2_support_and_rosbags() {
    for name in ["demo_30hz.mcap", "faults_50hz.mcap", "d3_10hz.mcap"] {
        let bag = common::root().join("bags").join(name);
        let ours = counts(&bag);
        let report = common::run_python("bag_tools.py", ["summary".as_ref(), bag.as_os_str()]);
        let theirs: serde_json::Value = serde_json::from_str(report.trim()).unwrap();
        assert_eq!(
            theirs["problems"].as_array().unwrap().len(),
            0,
            "{name}: {report}"
        );
        for tool in ["mcap", "rosbags"] {
            let got: BTreeMap<String, u64> = serde_json::from_value(theirs[tool].clone()).unwrap();
            assert_eq!(got, ours, "{name}: {tool} decoded other counts");
        }
    }
}

#[test]
fn faults_show_in_the_faults_bag() {
    let bag = common::root().join("bags/faults_50hz.mcap");
    let c = counts(&bag);
    // IMU 9 is silent for 3 of 20 s.
    assert_eq!(c["/arm/imu/mount_01"], 1000);
    assert_eq!(c["/arm/imu/mount_09"], 1000 - 150);
    let nan = BagReader::open(&bag)
        .unwrap()
        .map(Result::unwrap)
        .filter(|m| m.topic.name == "/arm/imu/mount_14")
        .filter(|m| m.decode::<Imu>().unwrap().linear_acceleration.x.is_nan())
        .count();
    assert_eq!(nan, 50);
}

#[test]
fn bad_sim_arguments_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.mcap");
    for (args, needle) in [
        (vec!["--imu-locations", "1,5,21"], "21"),
        (vec!["--rate", "0"], "rate"),
        (vec!["--duration=-1"], "duration"),
        (vec!["--placement", "11"], "11"),
    ] {
        let mut full = vec!["sim", "--out", out.to_str().unwrap()];
        full.extend(args.iter().copied());
        let o = Command::new(env!("CARGO_BIN_EXE_denkf"))
            .args(&full)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
    }
}
