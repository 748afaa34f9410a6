//! Writing rosbag2-conformant MCAP bags.

use super::metadata::{
    BagMetadata, FileInformation, MetadataFile, Nanoseconds, NanosecondsSinceEpoch, TopicMetadata,
    TopicWithCount,
};
use super::qos::to_rosbag2_yaml;
use super::BagError;
use crate::msg::{cdr, RosMessage};
use crate::qos::QosProfile;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// The ROS 2 distribution recorded in the bag's metadata.
pub const ROS_DISTRO: &str = "jazzy";

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BagCompression {
    /// Uncompressed chunks (rosbag2's default storage preset).
    None,
    /// zstd-compressed chunks.
    #[default]
    Zstd,
    /// lz4-compressed chunks.
    Lz4,
}

/// How a bag is written.
#[derive(Debug, Clone)]
pub struct BagWriterOptions {
    /// Chunk compression (default zstd).
    pub compression: BagCompression,
    /// Target uncompressed chunk size in bytes (default 768 KiB, as rosbag2).
    pub chunk_size: u64,
}

impl Default for BagWriterOptions {
    fn default() -> Self {
        Self {
            compression: BagCompression::default(),
            chunk_size: 768 * 1024,
        }
    }
}

impl BagWriterOptions {
    /// Sets the chunk compression.
    pub fn with_compression(mut self, compression: BagCompression) -> Self {
        self.compression = compression;
        self
    }

    /// Sets the target chunk size in bytes.
    pub fn with_chunk_size(mut self, bytes: u64) -> Self {
        self.chunk_size = bytes;
        self
    }
}

/// A topic added to a [`BagWriter`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicId(usize);

struct TopicRecord {
    name: String,
    type_name: String,
    qos: QosProfile,
    channel_id: u16,
    count: u64,
    sequence: u32,
}

/// What a finished bag holds.
#[derive(Debug, Clone)]
pub struct BagSummary {
    /// The bag's path: the `.mcap` file or the rosbag2 directory.
    pub path: PathBuf,
    /// Messages written.
    pub message_count: u64,
    /// Messages per topic, in the order the topics were added.
    pub topics: Vec<(String, u64)>,
    /// First and last log time (ns), if any message was written.
    pub time_range_ns: Option<(u64, u64)>,
}

/// Writes a rosbag2 MCAP bag. A path ending in `.mcap` gives one bare file; any other path
/// gives a rosbag2 directory (`PATH/NAME_0.mcap` and `PATH/metadata.yaml`).
pub struct BagWriter {
    mcap: mcap::Writer<BufWriter<File>>,
    mcap_path: PathBuf,
    directory: Option<PathBuf>,
    topics: Vec<TopicRecord>,
    time_range: Option<(u64, u64)>,
    compression: BagCompression,
    buffer: Vec<u8>,
}

impl BagWriter {
    /// Creates the bag (and its directory, for the directory layout).
    pub fn create(path: impl AsRef<Path>, options: BagWriterOptions) -> Result<Self, BagError> {
        let path = path.as_ref();
        let io_err = |source| BagError::Io {
            path: path.to_path_buf(),
            source,
        };
        let (mcap_path, directory) = if path.extension().is_some_and(|e| e == "mcap") {
            (path.to_path_buf(), None)
        } else {
            std::fs::create_dir_all(path).map_err(io_err)?;
            let stem = path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_else(|| "bag".into());
            (
                path.join(format!("{stem}_0.mcap")),
                Some(path.to_path_buf()),
            )
        };
        let file = File::create(&mcap_path).map_err(|source| BagError::Io {
            path: mcap_path.clone(),
            source,
        })?;
        let compression = match options.compression {
            BagCompression::None => None,
            BagCompression::Zstd => Some(mcap::Compression::Zstd),
            BagCompression::Lz4 => Some(mcap::Compression::Lz4),
        };
        let mcap = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("tensegrity-denkf ", env!("CARGO_PKG_VERSION")))
            .compression(compression)
            .chunk_size(Some(options.chunk_size))
            .create(BufWriter::new(file))
            .map_err(|source| write_error(&mcap_path, source))?;
        Ok(Self {
            mcap,
            mcap_path,
            directory,
            topics: Vec::new(),
            time_range: None,
            compression: options.compression,
            buffer: Vec::with_capacity(1024),
        })
    }

    /// Adds a topic of message type `T` offered with `qos`.
    pub fn add_topic<T: RosMessage>(
        &mut self,
        topic: &str,
        qos: &QosProfile,
    ) -> Result<TopicId, BagError> {
        self.add_topic_raw(topic, T::type_name(), &T::schema_text(), qos)
    }

    /// Adds a topic given its type name and `ros2msg` schema text (for copying bags).
    pub fn add_topic_raw(
        &mut self,
        topic: &str,
        type_name: &str,
        schema_text: &str,
        qos: &QosProfile,
    ) -> Result<TopicId, BagError> {
        let schema_id = self
            .mcap
            .add_schema(type_name, "ros2msg", schema_text.as_bytes())
            .map_err(|source| write_error(&self.mcap_path, source))?;
        let mut metadata = BTreeMap::new();
        metadata.insert(
            "offered_qos_profiles".to_string(),
            to_rosbag2_yaml(std::slice::from_ref(qos)),
        );
        let channel_id = self
            .mcap
            .add_channel(schema_id, topic, "cdr", &metadata)
            .map_err(|source| write_error(&self.mcap_path, source))?;
        self.topics.push(TopicRecord {
            name: topic.to_string(),
            type_name: type_name.to_string(),
            qos: *qos,
            channel_id,
            count: 0,
            sequence: 0,
        });
        Ok(TopicId(self.topics.len() - 1))
    }

    /// Serialises `msg` to CDR and writes it on `topic` at the given log and publish times (ns).
    pub fn write<T: RosMessage>(
        &mut self,
        topic: TopicId,
        log_time_ns: u64,
        publish_time_ns: u64,
        msg: &T,
    ) -> Result<(), BagError> {
        let mut buffer = std::mem::take(&mut self.buffer);
        let encoded = cdr::encode_into(msg, &mut buffer).map_err(|source| BagError::Encode {
            topic: self
                .topics
                .get(topic.0)
                .map(|t| t.name.clone())
                .unwrap_or_default(),
            source,
        });
        let result =
            encoded.and_then(|()| self.write_raw(topic, log_time_ns, publish_time_ns, &buffer));
        self.buffer = buffer;
        result
    }

    /// Writes an already serialised CDR payload on `topic`.
    pub fn write_raw(
        &mut self,
        topic: TopicId,
        log_time_ns: u64,
        publish_time_ns: u64,
        data: &[u8],
    ) -> Result<(), BagError> {
        let record = self
            .topics
            .get_mut(topic.0)
            .ok_or(BagError::UnknownTopic(topic.0))?;
        let header = mcap::records::MessageHeader {
            channel_id: record.channel_id,
            sequence: record.sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        record.sequence = record.sequence.wrapping_add(1);
        record.count += 1;
        self.time_range = Some(match self.time_range {
            None => (log_time_ns, log_time_ns),
            Some((a, b)) => (a.min(log_time_ns), b.max(log_time_ns)),
        });
        self.mcap
            .write_to_known_channel(&header, data)
            .map_err(|source| write_error(&self.mcap_path, source))
    }

    fn bag_metadata(&self) -> BagMetadata {
        let (start, end) = self.time_range.unwrap_or((0, 0));
        let count: u64 = self.topics.iter().map(|t| t.count).sum();
        let file_name = self
            .mcap_path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let duration = Nanoseconds {
            nanoseconds: end - start,
        };
        let starting_time = NanosecondsSinceEpoch {
            nanoseconds_since_epoch: start,
        };
        BagMetadata {
            version: 9,
            storage_identifier: "mcap".into(),
            relative_file_paths: vec![file_name.clone()],
            duration,
            starting_time,
            message_count: count,
            topics_with_message_count: self
                .topics
                .iter()
                .map(|t| TopicWithCount {
                    topic_metadata: TopicMetadata {
                        name: t.name.clone(),
                        type_name: t.type_name.clone(),
                        serialization_format: "cdr".into(),
                        offered_qos_profiles: serde_yaml::from_str(&to_rosbag2_yaml(&[t.qos]))
                            .unwrap_or(serde_yaml::Value::Null),
                        type_description_hash: String::new(),
                    },
                    message_count: t.count,
                })
                .collect(),
            compression_format: match self.compression {
                BagCompression::None => String::new(),
                BagCompression::Zstd => "zstd".into(),
                BagCompression::Lz4 => "lz4".into(),
            },
            compression_mode: String::new(),
            files: vec![FileInformation {
                path: file_name,
                starting_time,
                duration,
                message_count: count,
            }],
            custom_data: None,
            ros_distro: ROS_DISTRO.into(),
        }
    }

    /// Writes the `rosbag2` metadata record, the summary and (directory layout) `metadata.yaml`.
    pub fn finish(mut self) -> Result<BagSummary, BagError> {
        let info = self.bag_metadata();
        let serialized = serde_yaml::to_string(&info).unwrap_or_default();
        let mut record = BTreeMap::new();
        record.insert("serialized_metadata".to_string(), serialized);
        record.insert("ros_distro".to_string(), ROS_DISTRO.to_string());
        self.mcap
            .write_metadata(&mcap::records::Metadata {
                name: "rosbag2".into(),
                metadata: record,
            })
            .map_err(|source| write_error(&self.mcap_path, source))?;
        self.mcap
            .finish()
            .map_err(|source| write_error(&self.mcap_path, source))?;
        let mcap_path = self.mcap_path.clone();
        self.mcap
            .into_inner()
            .flush()
            .map_err(|source| BagError::Io {
                path: mcap_path,
                source,
            })?;
        let path = match &self.directory {
            Some(dir) => {
                let yaml = serde_yaml::to_string(&MetadataFile {
                    rosbag2_bagfile_information: info.clone(),
                })
                .unwrap_or_default();
                let meta_path = dir.join("metadata.yaml");
                std::fs::write(&meta_path, yaml).map_err(|source| BagError::Io {
                    path: meta_path,
                    source,
                })?;
                dir.clone()
            }
            None => self.mcap_path.clone(),
        };
        Ok(BagSummary {
            path,
            message_count: info.message_count,
            topics: self
                .topics
                .iter()
                .map(|t| (t.name.clone(), t.count))
                .collect(),
            time_range_ns: self.time_range,
        })
    }
}

fn write_error(path: &Path, source: mcap::McapError) -> BagError {
    BagError::Write {
        path: path.to_path_buf(),
        source,
    }
}
