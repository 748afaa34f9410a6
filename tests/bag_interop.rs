//! Bags written here are read and fully decoded by the official MCAP tools (mcap +
//! mcap-ros2-support) and by rosbags; bags those tools write are read here.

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
