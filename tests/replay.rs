//! `denkf replay` as a user runs it, with the random-weight test models (and the shipped default
//! for its contact thresholds per rate): one pose per tick,
//! symmetric PSD covariances, bit-for-bit reproducible per seed, the faults bag's rejections and
//! predict-only steps reported, bad params refused with the key named, IMU messages lost on the
//! bus ridden through.

mod common;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use nalgebra::Matrix6;
use tensegrity_denkf::bag::BagReader;
use tensegrity_denkf::msg::geometry_msgs::PoseWithCovarianceStamped;
use tensegrity_denkf::msg::sensor_msgs::Imu;
use tensegrity_denkf::msg::EnsembleState;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn replay(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_denkf"))
        .current_dir(root())
        .arg("replay")
        .args(args)
        .output()
        .unwrap()
}

fn replay_ok(args: &[&str]) -> String {
    let out = replay(args);
    assert!(
        out.status.success(),
        "denkf replay {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The number after `key` in the summary (e.g. `"non_finite="`).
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

/// The raw CDR payloads of a topic, in log-time order.
fn payloads(bag: &Path, topic: &str) -> Vec<Vec<u8>> {
    let mut v: Vec<_> = BagReader::open(bag)
        .unwrap()
        .map(Result::unwrap)
        .filter(|m| m.topic.name == topic)
        .map(|m| (m.log_time_ns, m.data))
        .collect();
    v.sort_by_key(|(t, _)| *t);
    v.into_iter().map(|(_, d)| d).collect()
}

fn topic_names(bag: &Path) -> BTreeSet<String> {
    BagReader::open(bag)
        .unwrap()
        .map(Result::unwrap)
        .map(|m| m.topic.name.clone())
        .collect()
}

fn decoded<T: tensegrity_denkf::msg::RosMessage>(bag: &Path, topic: &str) -> Vec<T> {
    let mut v: Vec<_> = BagReader::open(bag)
        .unwrap()
        .map(Result::unwrap)
        .filter(|m| m.topic.name == topic)
        .map(|m| (m.log_time_ns, m.decode::<T>().unwrap()))
        .collect();
    v.sort_by_key(|(t, _)| *t);
    v.into_iter().map(|(_, m)| m).collect()
}

#[test]
fn demo_bag_one_pose_per_tick_psd_and_reproducible() {
    let dir = tempfile::tempdir().unwrap();
    let out = |name: &str| dir.path().join(name);
    let params = "launch_configs/replay_test_models.yaml";
    let run = |name: &str, seed: &str| {
        let path = out(name);
        let stdout = replay_ok(&[
            "bags/demo_30hz.mcap",
            "--params-file",
            params,
            "--out",
            path.to_str().unwrap(),
            "--seed",
            seed,
        ]);
        (path, stdout)
    };
    let (a, stdout) = run("a.mcap", "3");
    assert!(stdout.contains("untrained"), "{stdout}");
    assert!(
        stdout.contains("accuracy vs /sim/tip_pose_true"),
        "{stdout}"
    );
    assert!(stdout.contains("steps/s"), "{stdout}");

    // One pose per tick: duration 59.97 s at 30 Hz.
    let poses: Vec<PoseWithCovarianceStamped> = decoded(&a, "/denkf/pose");
    let expected = 59.969 * 30.0;
    assert!(
        (poses.len() as f64 - expected).abs() <= 2.0,
        "{} poses",
        poses.len()
    );
    assert_eq!(payloads(&a, "/tf").len(), poses.len());
    assert_eq!(payloads(&a, "/denkf/virtual_force").len(), poses.len());
    let period_ns = 1e9 / 30.0;
    for w in poses.windows(2) {
        let dt = (w[1].header.stamp.as_nanos() - w[0].header.stamp.as_nanos()) as f64;
        assert!((dt - period_ns).abs() <= 1.0, "tick spacing {dt} ns");
    }
    for p in &poses {
        assert_eq!(p.header.frame_id, "base");
        let c = Matrix6::from_row_slice(&p.pose.covariance);
        let scale = c.amax().max(1e-300);
        assert!(
            (c - c.transpose()).amax() <= 1e-12 * scale,
            "asymmetric {c}"
        );
        let min_eig = c.symmetric_eigen().eigenvalues.min();
        assert!(min_eig >= -1e-9 * scale, "not PSD: {min_eig}");
    }
    let ensembles: Vec<EnsembleState> = decoded(&a, "/denkf/ensemble");
    assert_eq!(ensembles.len(), poses.len());
    assert_eq!(ensembles[5].members.len(), 32 * 7);
    assert_eq!(ensembles[5].covariance.len(), 49);

    // Same seed: the same bits; another seed: other estimates.
    let (b, _) = run("b.mcap", "3");
    let (c, _) = run("c.mcap", "4");
    for topic in [
        "/denkf/pose",
        "/denkf/ensemble",
        "/denkf/virtual_force",
        "/tf",
    ] {
        assert_eq!(payloads(&a, topic), payloads(&b, topic), "{topic}");
    }
    assert_ne!(payloads(&a, "/denkf/pose"), payloads(&c, "/denkf/pose"));
}

#[test]
fn faults_bag_reports_rejections_and_estimates_through_the_silent_window() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(root().join("launch_configs/replay_test_models.yaml"))
        .unwrap()
        .replace("rate_hz: 30.0", "rate_hz: 50.0")
        .replace(
            "model_dir: models/test-paper-sized",
            &format!(
                "model_dir: {}",
                root().join("models/test-paper-sized").display()
            ),
        );
    let params = dir.path().join("faults.yaml");
    std::fs::write(&params, text).unwrap();
    let out = dir.path().join("faults_est.mcap");
    let args = [
        "bags/faults_50hz.mcap",
        "--params-file",
        params.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    let run = replay(&args);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let stdout = String::from_utf8_lossy(&run.stdout).into_owned();
    assert!(number_after(&stdout, "non_finite=") > 0, "{stdout}");
    // Every refusal counted, the log rate-limited as the node's (per topic and reason, on log
    // time): a line per burst, not one per message.
    let refused = number_after(&stdout, "rejections:");
    let stderr = String::from_utf8_lossy(&run.stderr);
    let lines = stderr
        .lines()
        .filter(|l| l.contains("input rejected"))
        .count() as u64;
    assert!(
        refused >= 20 && (1..=refused / 4).contains(&lines),
        "{refused} refused, {lines} lines\n{stderr}"
    );
    // The ticks whose set a refused (NaN) or missing message broke are corrected with the IMUs
    // that did arrive: none predicts only.
    assert!(
        number_after(&stdout, "partial_observations:") > 0,
        "{stdout}"
    );
    assert_eq!(number_after(&stdout, "predicted-only"), 0, "{stdout}");
    assert_eq!(number_after(&stdout, "filter errors"), 0, "{stdout}");
    // With complete sets only (message_filters' behaviour) those ticks predict only.
    let sets_only = replay_ok(&[
        "bags/faults_50hz.mcap",
        "--params-file",
        params.to_str().unwrap(),
        "--",
        "--ros-args",
        "-p",
        "sync.partial_min_imus:=0",
    ]);
    assert_eq!(
        number_after(&sets_only, "partial_observations:"),
        0,
        "{sets_only}"
    );
    assert!(
        number_after(&sets_only, "sensor timeouts") > 0,
        "{sets_only}"
    );
    assert!(
        number_after(&sets_only, "predicted-only") > 0,
        "{sets_only}"
    );

    // The silent IMU: the longest gap between its messages.
    let stamps: Vec<i64> =
        decoded::<Imu>(&root().join("bags/faults_50hz.mcap"), "/arm/imu/mount_09")
            .iter()
            .map(|m| m.header.stamp.as_nanos())
            .collect();
    let (gap_start, gap_end) = stamps
        .windows(2)
        .map(|w| (w[0], w[1]))
        .max_by_key(|(a, b)| b - a)
        .unwrap();
    assert!(gap_end - gap_start > 1_000_000_000, "no silent window");
    let ensembles: Vec<EnsembleState> = decoded(&out, "/denkf/ensemble");
    let margin = 100_000_000; // sets complete a little after their stamps
    let inside: Vec<&EnsembleState> = ensembles
        .iter()
        .filter(|e| {
            let t = e.header.stamp.as_nanos();
            t > gap_start + margin && t < gap_end
        })
        .collect();
    assert!(inside.len() > 40, "{} steps in the window", inside.len());
    // IMU 9 is left out of the sets after sensor_timeout: the others keep the filter updating.
    let updated = inside.iter().filter(|e| e.used_observation).count();
    assert!(
        updated * 10 >= inside.len() * 9,
        "{updated} of {} updated",
        inside.len()
    );
    assert!(number_after(&stdout, "imu_silenced:") >= 1, "{stdout}");
    assert!(number_after(&stdout, "imu_returned:") >= 1, "{stdout}");
    assert!(number_after(&stdout, "partial_sets:") > 100, "{stdout}");
    // And the filter updates again afterwards.
    assert!(ensembles
        .iter()
        .any(|e| e.header.stamp.as_nanos() > gap_end + margin && e.used_observation));
}

#[test]
fn bad_params_fail_with_the_key_named() {
    let dir = tempfile::tempdir().unwrap();
    let base =
        std::fs::read_to_string(root().join("launch_configs/replay_test_models.yaml")).unwrap();
    for (from, to, key) in [
        ("ensemble_size: 32", "ensemble_sise: 32", "ensemble_sise"),
        (
            "contact_threshold: 3.0",
            "contact_threshold: -1.0",
            "virtual_force.contact_threshold",
        ),
        (
            "intra_op_threads: 1",
            "intra_op_threads: 0",
            "intra_op_threads",
        ),
    ] {
        assert!(base.contains(from), "{from}");
        let params = dir.path().join("bad.yaml");
        std::fs::write(&params, base.replace(from, to)).unwrap();
        let out = replay(&[
            "bags/demo_30hz.mcap",
            "--params-file",
            params.to_str().unwrap(),
        ]);
        assert!(!out.status.success());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(key), "{key}: {stderr}");
    }
}

/// Runs `denkf replay BAG --summary-json FILE ARGS...` and returns the summary.
fn summary(args: &[&str]) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("summary.json");
    let mut all = args.to_vec();
    all.splice(1..1, ["--summary-json", json.to_str().unwrap()]);
    replay_ok(&all);
    serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap()
}

/// The summary of the demo bag replayed with `params` and `-p PARAM` after `--ros-args`.
fn demo_with(params: &str, param: &str) -> serde_json::Value {
    summary(&[
        "bags/demo_30hz.mcap",
        "--params-file",
        params,
        "--",
        "--ros-args",
        "-p",
        param,
    ])
}

#[test]
fn ros_args_overrides_baselines_and_the_summary_json() {
    let params = "launch_configs/replay_test_models.yaml";
    let base = summary(&["bags/demo_30hz.mcap", "--params-file", params]);
    assert_eq!(base["estimator"], "denkf");
    assert_eq!(base["rate_hz"], 30.0);
    assert_eq!(base["truth_topic"], "/sim/tip_pose_true");
    let matched = base["matched"].as_u64().unwrap();
    assert!(matched + 3 >= base["ticks"].as_u64().unwrap(), "{base}");
    assert!(base["pos_mae_mm"].as_f64().unwrap() > 0.0);
    assert!(base["model_set"].is_null(), "{base}");

    // The default params' model_dir is a rate-band set: the summary names the set and the
    // model of the band at the rate.
    let default_dir = root().join(tensegrity_denkf::params::FilterParams::default().model_dir);
    let set = tensegrity_denkf::onnx::RateBands::load(&default_dir).unwrap();
    for rate in ["10", "30"] {
        let banded = summary(&[
            "bags/demo_30hz.mcap",
            "--",
            "--ros-args",
            "-p",
            &format!("schedule.rate_hz:={rate}"),
        ]);
        assert_eq!(banded["model_set"], set.name.as_str(), "{banded}");
        let chosen =
            tensegrity_denkf::onnx::choose_model_dir(&default_dir, rate.parse().unwrap()).unwrap();
        let dir = std::path::PathBuf::from(banded["model_dir"].as_str().unwrap());
        assert_eq!(dir.file_name(), chosen.dir.file_name(), "{banded}");
    }

    // -p after --ros-args: another rate gives as many more ticks.
    let ten = demo_with(params, "schedule.rate_hz:=10.0");
    let (t30, t10) = (
        base["ticks"].as_u64().unwrap(),
        ten["ticks"].as_u64().unwrap(),
    );
    assert!(
        (t30 as f64 / t10 as f64 - 3.0).abs() < 0.01,
        "{t30} vs {t10}"
    );

    // A healthy band the ensemble cannot stay in: every ensemble is dropped after its first
    // step and re-initialised from the next set; counted, never fatal.
    let narrow = demo_with(params, "filter.max_spread:=1e-6");
    let dropped = narrow["ensemble_dropped"].as_u64().unwrap();
    assert!(dropped > 100, "{narrow}");
    assert_eq!(narrow["filter_errors"].as_u64().unwrap(), dropped);
    assert!(
        narrow["initialised"].as_u64().unwrap() >= dropped,
        "{narrow}"
    );
    assert_eq!(base["ensemble_dropped"].as_u64().unwrap(), 0, "{base}");

    // The baselines: the open loop never updates, the sensor alone never predicts.
    let open = demo_with(params, "filter.estimator:=open_loop");
    assert_eq!(open["estimator"], "open_loop");
    assert_eq!(open["updated"], 0);
    assert!(open["predicted_only"].as_u64().unwrap() > 1000);
    let sensor = demo_with(params, "filter.estimator:=sensor_only");
    assert!(sensor["updated"].as_u64().unwrap() > 1000);
    assert_ne!(sensor["pos_mae_mm"], base["pos_mae_mm"]);

    // A bad override is refused with the key named.
    let out = replay(&[
        "bags/demo_30hz.mcap",
        "--params-file",
        params,
        "--",
        "--ros-args",
        "-p",
        "filter.estimator:=kalman",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("estimator"), "{err}");
}

#[test]
fn from_bag_takes_the_placement_and_rate_of_the_bag() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("d3.mcap");
    common::run_ok(
        Command::new(env!("CARGO_BIN_EXE_denkf"))
            .current_dir(root())
            .args([
                "sim",
                "--duration",
                "8",
                "--rate",
                "10",
                "--placement",
                "3",
                "--out",
            ])
            .arg(&bag),
    );
    let s = summary(&[
        bag.to_str().unwrap(),
        "--from-bag",
        "--params-file",
        "launch_configs/replay_test_models.yaml",
    ]);
    assert_eq!(s["rate_hz"], 10.0);
    assert_eq!(s["imu_labels"], serde_json::json!([2, 6, 10, 15, 19]));
    assert!(s["updated"].as_u64().unwrap() > 70, "{s}");
}

#[test]
fn a_truncated_bag_is_replayed_up_to_the_damage_then_fails() {
    let dir = tempfile::tempdir().unwrap();
    let whole = std::fs::read(root().join("bags/demo_30hz.mcap")).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &whole[..whole.len() / 2]).unwrap();
    let json = dir.path().join("s.json");
    let out = replay(&[
        cut.to_str().unwrap(),
        "--params-file",
        "launch_configs/replay_test_models.yaml",
        "--summary-json",
        json.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("cut.mcap") && err.contains("before the damage"),
        "{err}"
    );
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap();
    let ticks = s["ticks"].as_u64().unwrap();
    // About half of the 1800 ticks, all accounted for, and the damage named.
    assert!((600..1200).contains(&ticks), "{s}");
    assert!(s["damaged"].as_str().unwrap().contains("cut.mcap"), "{s}");
}

#[test]
fn plots_are_written_beside_the_estimates() {
    let dir = tempfile::tempdir().unwrap();
    let est = dir.path().join("e.mcap");
    let plots = dir.path().join("plots");
    let (e, p) = (est.to_str().unwrap(), plots.to_str().unwrap());
    let out = replay_ok(&["bags/d3_10hz.mcap", "--from-bag", "--out", e, "--plots", p]);
    assert!(out.contains("accuracy vs"), "{out}");
    for name in [
        "estimate_trajectory.png",
        "estimate_error.png",
        "virtual_force.png",
    ] {
        let bytes = std::fs::read(plots.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "{name} is no PNG");
        assert!(bytes.len() > 10_000, "{name}: {} bytes", bytes.len());
    }
    // Without --out there is nothing to plot from: refused before replaying.
    let refused = replay(&["bags/d3_10hz.mcap", "--from-bag", "--plots", p]);
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--out"));
}

#[test]
fn the_estimates_topics_follow_the_node_name_and_remaps() {
    let dir = tempfile::tempdir().unwrap();
    let est = dir.path().join("e.mcap");
    let plots = dir.path().join("plots");
    replay_ok(&[
        "bags/demo_30hz.mcap",
        "--out",
        est.to_str().unwrap(),
        "--plots",
        plots.to_str().unwrap(),
        "--",
        "--ros-args",
        "-r",
        "__ns:=/arm1",
        "-r",
        "~/pose:=/tip_pose",
    ]);
    let topics = topic_names(&est);
    for t in [
        "/tip_pose",
        "/arm1/denkf/ensemble",
        "/arm1/denkf/virtual_force",
    ] {
        assert!(topics.contains(t), "{t} not in {topics:?}");
    }
    assert!(!topics.contains("/denkf/pose"), "{topics:?}");
    // The plots find the estimates by type, whatever their names.
    assert!(plots.join("virtual_force.png").is_file());
}

#[test]
fn a_bag_without_the_configured_inputs_is_an_error_that_says_what_it_has() {
    // The default params name the demo placement; d3 has other mounts.
    let out = replay(&["bags/d3_10hz.mcap"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    for needle in [
        "/arm/imu/mount_01",
        "/arm/imu/mount_02, /arm/imu/mount_06",
        "--from-bag",
    ] {
        assert!(err.contains(needle), "{needle} not in {err}");
    }
    // A missing pressure topic likewise, naming the bag's pressure topics.
    let out = replay(&[
        "bags/demo_30hz.mcap",
        "--",
        "--ros-args",
        "-p",
        "inputs.pressure_topic:=/arm/pressure/none",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("/arm/pressure/none") && err.contains("/arm/pressure/command"),
        "{err}"
    );
}

#[test]
fn the_default_model_flags_contact_against_its_threshold_at_the_rate() {
    // The shipped default is a rate-band set: at each rate the node loads the band's model and
    // flags against that model's contact threshold at the rate (set for one false-alarm rate at
    // each training rate).
    use tensegrity_denkf::filter::FilterConfig;
    use tensegrity_denkf::msg::VirtualForce;
    use tensegrity_denkf::onnx::{choose_model_dir, Manifest};
    let default_dir = root().join(tensegrity_denkf::params::FilterParams::default().model_dir);
    let dir = tempfile::tempdir().unwrap();
    let mut seen = Vec::new();
    let mut models = Vec::new();
    for rate in ["7", "30"] {
        let chosen = choose_model_dir(&default_dir, rate.parse().unwrap()).unwrap();
        let manifest = Manifest::load(&chosen.dir).unwrap();
        let contact = manifest
            .contact
            .expect("the default's bands are calibrated");
        assert!(contact.threshold_by_rate.len() >= 5, "{contact:?}");
        let table = FilterConfig::default().with_contact_threshold_by_rate(
            contact
                .threshold_by_rate
                .iter()
                .map(|r| (r.rate_hz, r.threshold))
                .collect(),
        );
        let out = dir.path().join(format!("{rate}.mcap"));
        let printed = replay_ok(&[
            "bags/demo_30hz.mcap",
            "--out",
            out.to_str().unwrap(),
            "--",
            "--ros-args",
            "-p",
            &format!("schedule.rate_hz:={rate}"),
        ]);
        assert!(
            printed.contains(&format!("models: {} (", manifest.name)),
            "{printed}"
        );
        let forces: Vec<VirtualForce> = decoded(&out, "/denkf/virtual_force");
        let expected = table.contact_threshold_at(rate.parse().unwrap());
        assert!(!forces.is_empty());
        for f in &forces {
            assert_eq!(f.contact_threshold, expected, "at {rate} Hz");
            assert_eq!(f.contact, f.contact_score > expected);
        }
        seen.push(expected);
        models.push(manifest.name);
    }
    assert_ne!(models[0], models[1], "one model per band");
    assert!(
        seen[0] > seen[1],
        "the score spreads more at 7 Hz: {seen:?}"
    );
}

/// A lossy bus, replayed: each of the five IMUs silent in a fifth of its 50 Hz periods (chosen
/// by a fixed generator, so the same messages are lost every run) costs the default model at
/// most 5% over the same run with nothing lost; the ticks take the IMUs that arrived. (Before
/// the window was built IMU by IMU, an IMU missing from one set lost its entries at that time:
/// 14% here.)
#[test]
fn imu_messages_lost_on_the_bus_cost_the_default_model_little() {
    let dir = tempfile::tempdir().unwrap();
    let sim = |name: &str, extra: &[String]| {
        let bag = dir.path().join(name);
        common::run_ok(
            Command::new(env!("CARGO_BIN_EXE_denkf"))
                .current_dir(root())
                .args(["sim", "--duration", "20", "--rate", "50", "--seed", "11"])
                .args(["--imu-locations", "1,5,9,14,18", "--out"])
                .arg(&bag)
                .args(extra),
        );
        bag
    };
    let mut silent = Vec::new();
    for label in [1u64, 5, 9, 14, 18] {
        let mut x = label * 7919 + 1;
        for k in 25..1000 {
            x = (x * 1_103_515_245 + 12_345) % (1 << 31);
            if (x as f64) < 0.2 * (1u64 << 31) as f64 {
                let t = k as f64 * 0.02;
                silent.push(format!(
                    "--silent={label}:{:.3}:{:.3}",
                    t - 0.005,
                    t + 0.005
                ));
            }
        }
    }
    assert!(silent.len() > 800, "{}", silent.len());
    let clean = sim("clean.mcap", &[]);
    let lossy = sim("lossy.mcap", &silent);
    let run = |bag: &Path| {
        summary(&[
            bag.to_str().unwrap(),
            "--params-file",
            "launch_configs/sim_demo.yaml",
        ])
    };
    let (c, l) = (run(&clean), run(&lossy));
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k}: {v}"));
    assert_eq!(f(&c, "partial_observations"), 0.0, "{c}");
    assert!(f(&l, "partial_observations") > 200.0, "{l}");
    assert!(
        f(&l, "pos_mae_mm") <= 1.05 * f(&c, "pos_mae_mm"),
        "lossy {l}\nclean {c}"
    );
}
