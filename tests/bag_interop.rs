//! Bags written here are read and fully decoded by the official MCAP tools (mcap +
//! mcap-ros2-support) and by rosbags; bags those tools write are read here. The shipped bags and a
//! replay's estimates are decoded by Foxglove's TypeScript stack (@mcap/core, @foxglove/rosmsg,
//! @foxglove/rosmsg2-serialization: tests/interop/foxglove, set up by scripts/setup-foxglove.sh).

mod common;

use common::samples::{samples, Sample};
use std::collections::HashMap;
use std::path::Path;
use tensegrity_denkf::bag::{BagCompression, BagReader, BagWriter, BagWriterOptions, TopicId};
use tensegrity_denkf::msg::RosMessage;
use tensegrity_denkf::qos::QosProfile;

fn add_topic_for<T: RosMessage>(writer: &mut BagWriter, _: &T, topic: &str) -> TopicId {
    writer
        .add_topic::<T>(topic, &QosProfile::sensor_data(5))
        .unwrap()
}

fn type_name_of<T: RosMessage>(_: &T) -> &'static str {
    T::type_name()
}

/// Writes the samples as a bag and the JSON lines the Python side must read back.
fn write_ours(path: &Path, compression: BagCompression, expected: &Path) {
    let options = BagWriterOptions::default()
        .with_compression(compression)
        .with_chunk_size(2048);
    let mut writer = BagWriter::create(path, options).unwrap();
    let mut topics: HashMap<&str, TopicId> = HashMap::new();
    let mut lines = Vec::new();
    for (topic, t, sample) in samples(120, 1_700_000_000_000_000_000) {
        with_sample!(&sample, msg => {
            let id = match topics.get(topic) {
                Some(id) => *id,
                None => {
                    let id = add_topic_for(&mut writer, msg, topic);
                    topics.insert(topic, id);
                    id
                }
            };
            writer.write(id, t, t - 500, msg).unwrap();
            lines.push(serde_json::json!({
                "topic": topic,
                "type": type_name_of(msg),
                "log_time_ns": t,
                "publish_time_ns": t - 500,
                "message": serde_json::to_value(msg).unwrap(),
            }).to_string());
        });
    }
    writer.finish().unwrap();
    std::fs::write(expected, lines.join("\n") + "\n").unwrap();
}

#[test]
fn our_bags_are_read_by_mcap_ros2_support_and_rosbags() {
    let dir = tempfile::tempdir().unwrap();
    for (name, compression) in [
        ("zstd.mcap", BagCompression::Zstd),
        ("lz4.mcap", BagCompression::Lz4),
        ("plain.mcap", BagCompression::None),
        ("rosbag2_dir", BagCompression::Zstd),
    ] {
        let bag = dir.path().join(name);
        let expected = dir.path().join(format!("{name}.jsonl"));
        write_ours(&bag, compression, &expected);
        let report = common::run_python(
            "bag_tools.py",
            ["read".as_ref(), bag.as_os_str(), expected.as_os_str()],
        );
        assert!(
            report.contains(
                "read 120 messages with mcap-ros2-support and 120 with rosbags, 0 problems"
            ),
            "{name}: {report}"
        );
    }
}

/// Decodes a message read here into JSON through the Rust type its topic names.
fn decode_to_json(message: &tensegrity_denkf::bag::BagMessage) -> serde_json::Value {
    macro_rules! try_type {
        ($ty:ty) => {
            if message.topic.type_name == <$ty as RosMessage>::type_name() {
                let value: $ty = message.decode().unwrap();
                return serde_json::to_value(value).unwrap();
            }
        };
    }
    tensegrity_denkf::for_each_message_type!(try_type);
    panic!("unexpected type {}", message.topic.type_name)
}

/// Reads `bag` here and checks every message against the JSON lines its writer produced, with
/// the expected values first passed through the Rust type (so 1 and 1.0 compare equal).
fn read_ours_and_compare(bag: &Path, expected: &Path) {
    let expected: Vec<serde_json::Value> = std::fs::read_to_string(expected)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let got: Vec<_> = BagReader::open(bag)
        .unwrap()
        .collect::<Result<Vec<_>, _>>()
        .unwrap();
    assert_eq!(got.len(), expected.len(), "{}", bag.display());
    for (message, want) in got.iter().zip(&expected) {
        assert_eq!(message.topic.name, want["topic"].as_str().unwrap());
        assert_eq!(message.topic.type_name, want["type"].as_str().unwrap());
        assert_eq!(message.log_time_ns, want["log_time_ns"].as_u64().unwrap());
        if let Some(p) = want.get("publish_time_ns") {
            assert_eq!(message.publish_time_ns, p.as_u64().unwrap());
        }
        let decoded = decode_to_json(message);
        macro_rules! normalise {
            ($ty:ty) => {
                if message.topic.type_name == <$ty as RosMessage>::type_name() {
                    let typed: $ty = serde_json::from_value(want["message"].clone()).unwrap();
                    assert_eq!(
                        decoded,
                        serde_json::to_value(typed).unwrap(),
                        "{}",
                        message.topic.name
                    );
                }
            };
        }
        tensegrity_denkf::for_each_message_type!(normalise);
    }
}

#[test]
fn bags_written_by_mcap_ros2_support_are_read() {
    let dir = tempfile::tempdir().unwrap();
    for compression in ["zstd", "lz4", "none"] {
        let bag = dir.path().join(format!("{compression}.mcap"));
        let expected = dir.path().join(format!("{compression}.jsonl"));
        common::run_python(
            "bag_tools.py",
            [
                "write-mcap".as_ref(),
                bag.as_os_str(),
                compression.as_ref(),
                expected.as_os_str(),
            ],
        );
        read_ours_and_compare(&bag, &expected);
    }
}

#[test]
fn rosbag2_directories_written_by_rosbags_are_read() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("recording");
    let expected = dir.path().join("recording.jsonl");
    common::run_python(
        "bag_tools.py",
        [
            "write-rosbags".as_ref(),
            bag.as_os_str(),
            expected.as_os_str(),
        ],
    );
    assert!(bag.join("metadata.yaml").exists());
    read_ours_and_compare(&bag, &expected);
    let topics = BagReader::list_topics(&bag).unwrap();
    assert_eq!(topics.len(), 5);
}

/// The shipped bags' topics (IMU mounts, pressures, mocap and simulator truth) with their types.
fn shipped_topics(imu_mounts: [u32; 5]) -> Vec<(String, &'static str)> {
    let mut topics: Vec<(String, &'static str)> = imu_mounts
        .iter()
        .map(|m| (format!("/arm/imu/mount_{m:02}"), "sensor_msgs/msg/Imu"))
        .collect();
    for (topic, type_name) in [
        (
            "/arm/pressure/command",
            "tensegrity_denkf_msgs/msg/PressureCommand",
        ),
        (
            "/arm/pressure/current",
            "tensegrity_denkf_msgs/msg/PressureCommand",
        ),
        ("/mocap/tip_pose", "geometry_msgs/msg/PoseStamped"),
        ("/sim/tip_pose_true", "geometry_msgs/msg/PoseStamped"),
        ("/sim/push_wrench", "geometry_msgs/msg/WrenchStamped"),
    ] {
        topics.push((topic.to_string(), type_name));
    }
    topics
}

/// `tests/interop/foxglove/decode_bags.mjs`, once `scripts/setup-foxglove.sh` has installed
/// Foxglove's TypeScript packages beside it (a failure saying so otherwise, not a skip).
fn foxglove_script() -> std::path::PathBuf {
    let dir = common::root().join("tests/interop/foxglove");
    assert!(
        dir.join("node_modules").is_dir(),
        "the Foxglove interop test needs Foxglove's TypeScript packages in {}: run \
         scripts/setup-foxglove.sh first (npm ci; needs node 20+ and npm)",
        dir.join("node_modules").display()
    );
    dir.join("decode_bags.mjs")
}

/// Runs `node tests/interop/foxglove/decode_bags.mjs BAGS...` (Foxglove's TypeScript stack) from
/// the repository root, panicking with its output unless it succeeds; returns its JSON report.
fn foxglove_decode(bags: &[&std::ffi::OsStr]) -> serde_json::Value {
    let output = std::process::Command::new("node")
        .current_dir(common::root())
        .arg(foxglove_script())
        .args(bags)
        .output()
        .unwrap_or_else(|e| {
            panic!("starting node ({e}): install Node.js 20+ and run scripts/setup-foxglove.sh")
        });
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success(),
        "decode_bags.mjs failed ({}):\n--- stderr\n{stderr}\n--- stdout\n{stdout}",
        output.status
    );
    serde_json::from_str(&stdout)
        .unwrap_or_else(|e| panic!("decode_bags.mjs printed no JSON ({e}):\n{stdout}"))
}

#[test]
fn foxglove_typescript_decodes_every_message_of_the_shipped_bags_and_a_replay() {
    foxglove_script();
    let dir = tempfile::tempdir().unwrap();
    let estimates = dir.path().join("estimates.mcap");
    common::run_ok(
        std::process::Command::new(env!("CARGO_BIN_EXE_denkf"))
            .current_dir(common::root())
            .args(["replay", "bags/demo_30hz.mcap", "--out"])
            .arg(&estimates),
    );
    let estimate_topics: Vec<(String, &str)> = [
        ("/denkf/pose", "geometry_msgs/msg/PoseWithCovarianceStamped"),
        ("/denkf/ensemble", "tensegrity_denkf_msgs/msg/EnsembleState"),
        (
            "/denkf/virtual_force",
            "tensegrity_denkf_msgs/msg/VirtualForce",
        ),
        ("/tf", "tf2_msgs/msg/TFMessage"),
    ]
    .into_iter()
    .map(|(t, s)| (t.to_string(), s))
    .collect();
    let expected = [
        ("bags/demo_30hz.mcap", shipped_topics([1, 5, 9, 14, 18])),
        ("bags/d3_10hz.mcap", shipped_topics([2, 6, 10, 15, 19])),
        ("bags/faults_50hz.mcap", shipped_topics([1, 5, 9, 14, 18])),
        (estimates.to_str().unwrap(), estimate_topics),
    ];
    let bags: Vec<&std::ffi::OsStr> = expected.iter().map(|(b, _)| b.as_ref()).collect();
    let report = foxglove_decode(&bags);
    assert_eq!(report["ok"], true, "{report:#}");
    for (bag, topics) in &expected {
        let got = &report["bags"][bag];
        assert_eq!(got["profile"], "ros2", "{bag}: {got:#}");
        assert_eq!(got["errors"], serde_json::json!([]), "{bag}: {got:#}");
        let mut names: Vec<&str> = got["topics"]
            .as_object()
            .unwrap_or_else(|| panic!("{bag}: no topics in {report:#}"))
            .keys()
            .map(String::as_str)
            .collect();
        names.sort_unstable();
        let mut want: Vec<&str> = topics.iter().map(|(t, _)| t.as_str()).collect();
        want.sort_unstable();
        assert_eq!(names, want, "{bag}: topics");
        for (topic, schema) in topics {
            let t = &got["topics"][topic];
            let count = t["count"].as_u64().unwrap();
            assert_eq!(t["schema"], *schema, "{bag} {topic}: {t:#}");
            assert!(count > 0, "{bag} {topic}: no messages: {t:#}");
            assert_eq!(t["decoded"].as_u64(), Some(count), "{bag} {topic}: {t:#}");
            assert_eq!(t["streamed"].as_u64(), Some(count), "{bag} {topic}: {t:#}");
            assert_eq!(
                t["statistics"].as_u64(),
                Some(count),
                "{bag} {topic}: {t:#}"
            );
            assert_eq!(t["error_count"], 0, "{bag} {topic}: {t:#}");
        }
    }
    // One of each estimate per filter step.
    let est = &report["bags"][estimates.to_str().unwrap()]["topics"];
    let steps = est["/denkf/pose"]["count"].as_u64().unwrap();
    for topic in ["/denkf/ensemble", "/denkf/virtual_force", "/tf"] {
        assert_eq!(
            est[topic]["count"].as_u64(),
            Some(steps),
            "{topic}: {est:#}"
        );
    }
}
