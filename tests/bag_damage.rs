//! Round trips through our own writer and reader, and damaged bags: a truncated or corrupt file
//! yields the messages before the damage, then one error naming the file and the offset.

mod common;

use common::samples::{samples, Sample};
use std::path::Path;
use tensegrity_denkf::bag::{BagCompression, BagError, BagReader, BagWriter, BagWriterOptions};
use tensegrity_denkf::msg::sensor_msgs::Imu;
use tensegrity_denkf::msg::RosMessage;
use tensegrity_denkf::qos::QosProfile;

fn write_imu_bag(path: &Path, n: usize, compression: BagCompression) -> Vec<Imu> {
    let options = BagWriterOptions::default()
        .with_compression(compression)
        .with_chunk_size(4096);
    let mut writer = BagWriter::create(path, options).unwrap();
    let topic = writer
        .add_topic::<Imu>("/imu/l1", &QosProfile::sensor_data(5))
        .unwrap();
    let imus: Vec<Imu> = samples(n * 10, 0)
        .into_iter()
        .filter_map(|(_, _, s)| match s {
            Sample::Imu(m) => Some(m),
            _ => None,
        })
        .collect();
    for (i, m) in imus.iter().enumerate() {
        writer
            .write(topic, i as u64 * 1000, i as u64 * 1000, m)
            .unwrap();
    }
    writer.finish().unwrap();
    imus
}

#[test]
fn round_trip_every_sample_type_both_layouts() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["bare.mcap", "as_directory"] {
        let path = dir.path().join(name);
        let mut writer = BagWriter::create(&path, Default::default()).unwrap();
        let all = samples(50, 5_000_000_000);
        let mut ids = std::collections::HashMap::new();
        fn add<T: RosMessage>(
            w: &mut BagWriter,
            _: &T,
            topic: &str,
        ) -> tensegrity_denkf::bag::TopicId {
            w.add_topic::<T>(topic, &QosProfile::reliable(10)).unwrap()
        }
        for (topic, t, sample) in &all {
            with_sample!(sample, msg => {
                let id = *ids.entry(*topic).or_insert_with(|| add(&mut writer, msg, topic));
                writer.write(id, *t, *t, msg).unwrap();
            });
        }
        let summary = writer.finish().unwrap();
        assert_eq!(summary.message_count, 50);
        assert_eq!(summary.topics.len(), 10);
        let read: Vec<_> = BagReader::open(&summary.path)
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(read.len(), 50);
        for ((topic, t, sample), message) in all.iter().zip(&read) {
            assert_eq!(message.topic.name, *topic);
            assert_eq!(message.log_time_ns, *t);
            assert_eq!(message.topic.qos, vec![QosProfile::reliable(10)]);
            fn same<T: RosMessage>(m: &tensegrity_denkf::bag::BagMessage, want: &T) {
                assert_eq!(&m.decode::<T>().unwrap(), want);
            }
            with_sample!(sample, msg => same(message, msg));
        }
        // Decoding as the wrong type is refused, not garbage.
        assert!(matches!(
            read[0].decode::<tensegrity_denkf::msg::rosgraph_msgs::Clock>(),
            Err(BagError::TypeMismatch { .. })
        ));
    }
    assert!(dir.path().join("as_directory/metadata.yaml").exists());
    assert!(dir.path().join("as_directory/as_directory_0.mcap").exists());
}

#[test]
fn truncated_bag_yields_prefix_then_error_with_file_and_offset() {
    let dir = tempfile::tempdir().unwrap();
    for compression in [
        BagCompression::Zstd,
        BagCompression::Lz4,
        BagCompression::None,
    ] {
        let full = dir.path().join("full.mcap");
        let written = write_imu_bag(&full, 300, compression);
        let bytes = std::fs::read(&full).unwrap();
        let mut saw_partial = false;
        for fraction in [0.02, 0.1, 0.37, 0.5, 0.73, 0.9, 0.999] {
            let cut = (bytes.len() as f64 * fraction) as usize;
            let path = dir.path().join(format!("cut_{cut}.mcap"));
            std::fs::write(&path, &bytes[..cut]).unwrap();
            let mut good = Vec::new();
            let mut error = None;
            for item in BagReader::open(&path).unwrap() {
                match item {
                    Ok(m) => good.push(m.decode::<Imu>().unwrap()),
                    Err(e) => {
                        assert!(error.is_none(), "more than one error");
                        error = Some(e);
                    }
                }
            }
            assert!(good.len() <= written.len());
            assert_eq!(
                &written[..good.len()],
                &good[..],
                "the prefix read must be what was written"
            );
            saw_partial |= !good.is_empty() && good.len() < written.len();
            match error.unwrap_or_else(|| panic!("cut at {cut}/{} gave no error", bytes.len())) {
                BagError::Damaged {
                    path: p,
                    offset,
                    messages_read,
                    ..
                } => {
                    assert_eq!(p, path);
                    assert!(offset <= cut as u64);
                    assert_eq!(messages_read, good.len() as u64);
                    let text = format!(
                        "{}",
                        BagError::Damaged {
                            path: p,
                            offset,
                            messages_read,
                            reason: String::new()
                        }
                    );
                    assert!(text.contains("cut_") && text.contains(&offset.to_string()));
                }
                other => panic!("unexpected error {other}"),
            }
        }
        assert!(saw_partial, "{compression:?}: no cut gave a partial read");
    }
}

#[test]
fn corrupt_bytes_give_an_error_never_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let full = dir.path().join("full.mcap");
    write_imu_bag(&full, 200, BagCompression::Zstd);
    let bytes = std::fs::read(&full).unwrap();
    let mut errors = 0;
    for k in 0..64usize {
        let mut damaged = bytes.clone();
        let at = 8 + (k * 7919) % (bytes.len() - 16);
        for b in &mut damaged[at..at + 4] {
            *b ^= 0xa5;
        }
        let path = dir.path().join("damaged.mcap");
        std::fs::write(&path, &damaged).unwrap();
        for item in BagReader::open(&path).unwrap() {
            match item {
                Ok(m) => {
                    let _ = m.decode::<Imu>();
                }
                Err(_) => errors += 1,
            }
        }
    }
    assert!(errors > 32, "only {errors} of 64 corruptions were detected");
}

#[test]
fn not_a_bag() {
    let dir = tempfile::tempdir().unwrap();
    assert!(matches!(
        BagReader::open(dir.path().join("missing.mcap")),
        Err(BagError::Io { .. })
    ));
    assert!(matches!(
        BagReader::open(dir.path()),
        Err(BagError::NotABag { .. })
    ));
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"this is not an mcap file at all").unwrap();
    let items: Vec<_> = BagReader::open(&junk).unwrap().collect();
    assert_eq!(items.len(), 1);
    assert!(matches!(items[0], Err(BagError::Damaged { offset: _, .. })));
}

/// A fuzzing finding: an uncompressed chunk whose record runs past the chunk's stated size
/// (mcap's reader subtracts it from the chunk's remaining bytes unchecked and panics with
/// overflow checks on). The reader is never fed that record: reading ends with one damage
/// error naming it, never a panic.
#[test]
fn a_record_overrunning_its_uncompressed_chunk_is_damage_not_a_panic() {
    fn string(s: &str) -> Vec<u8> {
        let mut r = (s.len() as u32).to_le_bytes().to_vec();
        r.extend_from_slice(s.as_bytes());
        r
    }
    fn record(opcode: u8, body: &[u8]) -> Vec<u8> {
        let mut r = vec![opcode];
        r.extend_from_slice(&(body.len() as u64).to_le_bytes());
        r.extend_from_slice(body);
        r
    }
    // A message record of 9 + 15 bytes in a chunk that says its records take 20.
    let mut records = vec![0x05];
    records.extend_from_slice(&15u64.to_le_bytes());
    records.extend_from_slice(&[0; 15]);
    let mut chunk = Vec::new();
    chunk.extend_from_slice(&0u64.to_le_bytes()); // start time
    chunk.extend_from_slice(&0u64.to_le_bytes()); // end time
    chunk.extend_from_slice(&20u64.to_le_bytes()); // uncompressed size
    chunk.extend_from_slice(&0u32.to_le_bytes()); // uncompressed CRC (none)
    chunk.extend(string("")); // no compression
    chunk.extend_from_slice(&20u64.to_le_bytes()); // records' size: 4 bytes short
    chunk.extend_from_slice(&records);
    let mut bytes = b"\x89MCAP0\r\n".to_vec();
    bytes.extend(record(0x01, &[string("ros2"), string("test")].concat()));
    bytes.extend(record(0x06, &chunk));
    bytes.extend_from_slice(&[0; 64]);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("overrun.mcap");
    std::fs::write(&path, &bytes).unwrap();
    let items: Vec<_> = BagReader::open(&path).unwrap().collect();
    let errors: Vec<_> = items.iter().filter_map(|i| i.as_ref().err()).collect();
    assert_eq!(errors.len(), 1, "{items:?}");
    assert!(
        matches!(errors[0], BagError::Damaged { path: p, reason, .. }
            if p == &path && reason.contains("runs past the chunk's records")),
        "{:?}",
        errors[0]
    );
}
