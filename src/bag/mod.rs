//! Rosbag2-conformant MCAP bags.
//!
//! Writing follows what rosbag2's MCAP storage plugin produces: profile `ros2`, one schema per
//! message type with encoding `ros2msg` (the type's definition followed by its dependencies, the
//! way rosbag2 concatenates them), message encoding `cdr`, log and publish times, per-channel
//! `offered_qos_profiles`, and a `rosbag2` metadata record. A path ending in `.mcap` gives a bare
//! file; any other path gives the rosbag2 directory layout (`NAME/NAME_0.mcap` + `metadata.yaml`).
//!
//! Reading accepts bare `.mcap` files and rosbag2 directories written by other tools, chunked or
//! not, zstd- or lz4-compressed. A truncated or corrupt file yields every message readable
//! before the damage, then one [`BagError::Damaged`] naming the file and the byte offset.
//!
//! ```
//! use tensegrity_denkf::bag::{BagReader, BagWriter};
//! use tensegrity_denkf::qos::QosProfile;
//! use tensegrity_denkf::msg::geometry_msgs::Point;
//! let dir = tempfile::tempdir().unwrap();
//! let path = dir.path().join("demo.mcap");
//! let mut writer = BagWriter::create(&path, Default::default()).unwrap();
//! let topic = writer.add_topic::<Point>("/point", &QosProfile::reliable(10)).unwrap();
//! writer.write(topic, 1_000, 1_000, &Point { x: 1.0, y: 2.0, z: 3.0 }).unwrap();
//! writer.finish().unwrap();
//!
//! let mut reader = BagReader::open(&path).unwrap();
//! let message = reader.next().unwrap().unwrap();
//! assert_eq!(message.topic.name, "/point");
//! assert_eq!(message.decode::<Point>().unwrap().y, 2.0);
//! ```

mod chunk_check;
mod metadata;
mod qos;
mod reader;
mod writer;

pub use metadata::BagMetadata;
pub use reader::{BagMessage, BagReader, TopicInfo};
pub use writer::{BagCompression, BagSummary, BagWriter, BagWriterOptions, TopicId};

use std::path::PathBuf;

/// What went wrong with a bag, always naming the file.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    /// The file or directory could not be opened, read or written.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The MCAP writer refused an operation.
    #[error("{path}: writing MCAP: {}", with_causes(source))]
    Write {
        path: PathBuf,
        #[source]
        source: mcap::McapError,
    },
    /// The file is truncated or corrupt at `offset`; what came before it was read.
    #[error("{path}: damaged at byte offset {offset} after {messages_read} messages: {reason}")]
    Damaged {
        path: PathBuf,
        offset: u64,
        messages_read: u64,
        reason: String,
    },
    /// A rosbag2 directory without any `.mcap` file or with an unreadable `metadata.yaml`.
    #[error("{path}: not a rosbag2 MCAP bag: {reason}")]
    NotABag { path: PathBuf, reason: String },
    /// The file is MCAP but not rosbag2's flavour (profile, encodings).
    #[error("{path}: topic {topic}: unsupported {what} {found:?} (expected {expected:?})")]
    Unsupported {
        path: PathBuf,
        topic: String,
        what: &'static str,
        found: String,
        expected: &'static str,
    },
    /// A message was asked to decode as a type other than its channel's.
    #[error("topic {topic}: recorded as {recorded}, asked to decode as {requested}")]
    TypeMismatch {
        topic: String,
        recorded: String,
        requested: &'static str,
    },
    /// The CDR payload of a message did not decode.
    #[error("topic {topic}: message at log time {log_time_ns} ns: {source}")]
    Decode {
        topic: String,
        log_time_ns: u64,
        #[source]
        source: crate::msg::cdr::CdrError,
    },
    /// A message could not be encoded.
    #[error("topic {topic}: encoding: {source}")]
    Encode {
        topic: String,
        #[source]
        source: crate::msg::cdr::CdrError,
    },
    /// A topic id that this writer did not hand out.
    #[error("unknown topic id {0}")]
    UnknownTopic(usize),
}

/// An error and its causes, `error: cause: cause` (the MCAP writer's I/O errors say what the
/// operating system said only in their cause, e.g. "No space left on device").
fn with_causes(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        text.push_str(": ");
        text.push_str(&c.to_string());
        cause = c.source();
    }
    text
}
