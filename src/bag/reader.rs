//! Reading rosbag2 MCAP bags: bare files and rosbag2 directories, chunked or not, compressed
//! or not, with damage reported instead of panics.

use super::chunk_check::{first_chunk_overrun, ChunkOverrun};
use super::metadata::MetadataFile;
use super::qos::from_rosbag2_yaml;
use super::BagError;
use crate::msg::{cdr, RosMessage};
use crate::qos::QosProfile;
use mcap::records::{op, Record};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use std::collections::HashMap;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// One topic (MCAP channel) of a bag.
#[derive(Debug, Clone, PartialEq)]
pub struct TopicInfo {
    /// Topic name, e.g. `/imu/l1`.
    pub name: String,
    /// ROS 2 type name from the schema, e.g. `sensor_msgs/msg/Imu`.
    pub type_name: String,
    /// The schema's `ros2msg` text.
    pub schema_text: String,
    /// The channel's message encoding (`cdr`).
    pub message_encoding: String,
    /// The offered QoS profiles recorded for the topic (may be empty).
    pub qos: Vec<QosProfile>,
}

/// One recorded message.
#[derive(Debug, Clone)]
pub struct BagMessage {
    /// The topic it was recorded on.
    pub topic: Arc<TopicInfo>,
    /// Receive (log) time in ns.
    pub log_time_ns: u64,
    /// Publish time in ns.
    pub publish_time_ns: u64,
    /// The channel's sequence number.
    pub sequence: u32,
    /// The CDR payload, encapsulation header included.
    pub data: Vec<u8>,
}

impl BagMessage {
    /// Decodes the payload as `T`, refusing when the topic was recorded with another type.
    pub fn decode<T: RosMessage>(&self) -> Result<T, BagError> {
        if self.topic.type_name != T::type_name() {
            return Err(BagError::TypeMismatch {
                topic: self.topic.name.clone(),
                recorded: self.topic.type_name.clone(),
                requested: T::type_name(),
            });
        }
        cdr::decode(&self.data).map_err(|source| BagError::Decode {
            topic: self.topic.name.clone(),
            log_time_ns: self.log_time_ns,
            source,
        })
    }
}

/// A schema record: the type name, its encoding and its text.
#[derive(Debug, Clone, Default)]
struct SchemaInfo {
    name: String,
    encoding: String,
    text: String,
}

/// The longest record the reader accepts, chunks included, before decompression or after.
const RECORD_LENGTH_LIMIT: u64 = 1 << 30;
/// The largest ratio of decompressed to compressed size of the chunk compressions MCAP uses
/// (zstd: a 4-byte RLE block holds 128 KiB; lz4 stays below 256).
const MAX_COMPRESSION_RATIO: u64 = 1 << 15;
/// The most bytes read from the file at once.
const READ_SIZE: usize = 1 << 20;

/// The record length limit for a file of `file_len` bytes: no record, compressed or not, can be
/// longer than the file could hold, so a corrupt length field cannot make the reader allocate
/// more than that (nor more than [`RECORD_LENGTH_LIMIT`]).
fn record_length_limit(file_len: u64) -> usize {
    let limit = file_len
        .saturating_mul(MAX_COMPRESSION_RATIO)
        .min(RECORD_LENGTH_LIMIT);
    usize::try_from(limit).unwrap_or(usize::MAX)
}

/// Whether the length-prefixed strings, bytes and maps of a record fit inside it (and an
/// attachment has room for its CRC): checked before `mcap::parse_record`, which reserves the
/// lengths strings claim (up to 4 GiB each) and slices an attachment without checking.
fn fields_fit(opcode: u8, data: &[u8]) -> Option<()> {
    let mut f = Fields(data);
    match opcode {
        op::HEADER => {
            f.prefixed()?; // profile
            f.prefixed()?; // library
        }
        op::SCHEMA => {
            f.take(2)?; // id
            f.prefixed()?; // name
            f.prefixed()?; // encoding
            f.prefixed()?; // data
        }
        op::CHANNEL => {
            f.take(4)?; // id, schema id
            f.prefixed()?; // topic
            f.prefixed()?; // message encoding
            f.string_map()?; // metadata
        }
        op::CHUNK => {
            f.take(28)?; // times, uncompressed size and CRC
            f.prefixed()?; // compression
        }
        op::CHUNK_INDEX => {
            f.take(32)?; // times, chunk offset and length
            f.prefixed()?; // message index offsets
            f.take(8)?; // message index length
            f.prefixed()?; // compression
        }
        op::ATTACHMENT => {
            f.take(16)?; // times
            f.prefixed()?; // name
            f.prefixed()?; // media type
            f.take(8)?; // data length
            f.0.len().checked_sub(4)?; // data, then the CRC
        }
        op::ATTACHMENT_INDEX => {
            f.take(40)?; // offset, length, times, data size
            f.prefixed()?; // name
            f.prefixed()?; // media type
        }
        op::METADATA => {
            f.prefixed()?; // name
            f.string_map()?; // metadata
        }
        op::METADATA_INDEX => {
            f.take(16)?; // offset, length
            f.prefixed()?; // name
        }
        _ => {}
    }
    Some(())
}

/// The fields of a record, read front to back.
struct Fields<'a>(&'a [u8]);

impl<'a> Fields<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let (head, rest) = self.0.split_at_checked(n)?;
        self.0 = rest;
        Some(head)
    }

    /// A `u32` length, then that many bytes.
    fn prefixed(&mut self) -> Option<&'a [u8]> {
        let len = match *self.take(4)? {
            [a, b, c, d] => u32::from_le_bytes([a, b, c, d]),
            _ => return None,
        };
        self.take(usize::try_from(len).ok()?)
    }

    /// A `u32` length in bytes, then key and value strings filling exactly that many.
    fn string_map(&mut self) -> Option<()> {
        let mut entries = Fields(self.prefixed()?);
        while !entries.0.is_empty() {
            entries.prefixed()?;
            entries.prefixed()?;
        }
        Some(())
    }
}

/// The MCAP file being read and the sans-io reader over it.
struct FileStream {
    path: PathBuf,
    file: File,
    reader: LinearReader,
    /// Bytes handed to the reader so far: the file offset it has reached.
    offset: u64,
    /// An uncompressed chunk the reader must not be fed past its bad record (see
    /// [`super::chunk_check`]): the records before it are read, then the damage is reported.
    overrun: Option<ChunkOverrun>,
}

/// Iterates over the messages of a bag in file order (rosbag2 writes in receive order).
/// Each item is a message or, once, the error that ended the read.
pub struct BagReader {
    path: PathBuf,
    pending_files: std::vec::IntoIter<PathBuf>,
    current: Option<FileStream>,
    catalog: Catalog,
    failed: bool,
}

/// What the records read so far have declared, and how many messages came out.
#[derive(Default)]
struct Catalog {
    schemas: HashMap<u16, SchemaInfo>,
    topics: HashMap<u16, Arc<TopicInfo>>,
    messages_read: u64,
}

impl BagReader {
    /// Opens a bare `.mcap` file or a rosbag2 directory (its `metadata.yaml` lists the files;
    /// without one, every `.mcap` file in it is read in name order).
    pub fn open(path: impl AsRef<Path>) -> Result<Self, BagError> {
        let path = path.as_ref().to_path_buf();
        let meta = std::fs::metadata(&path).map_err(|source| BagError::Io {
            path: path.clone(),
            source,
        })?;
        let files = if meta.is_dir() {
            directory_files(&path)?
        } else {
            vec![path.clone()]
        };
        Ok(Self {
            path,
            pending_files: files.into_iter(),
            current: None,
            catalog: Catalog::default(),
            failed: false,
        })
    }

    /// The path given to [`BagReader::open`].
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The topics seen so far (all of them, once the read is complete).
    pub fn topics(&self) -> impl Iterator<Item = &Arc<TopicInfo>> {
        self.catalog.topics.values()
    }

    /// Reads the whole bag and returns its topics, sorted by name.
    pub fn list_topics(path: impl AsRef<Path>) -> Result<Vec<TopicInfo>, BagError> {
        let mut reader = Self::open(path)?;
        for item in reader.by_ref() {
            item?;
        }
        let mut topics: Vec<TopicInfo> = reader
            .catalog
            .topics
            .values()
            .map(|t| (**t).clone())
            .collect();
        topics.sort_by(|a, b| a.name.cmp(&b.name));
        Ok(topics)
    }

    fn open_next_file(&mut self) -> Option<Result<(), BagError>> {
        let path = self.pending_files.next()?;
        let opened = File::open(&path).and_then(|mut f| {
            let len = f.metadata()?.len();
            let overrun = first_chunk_overrun(&mut f, len)?;
            f.seek(SeekFrom::Start(0))?;
            Ok((len, f, overrun))
        });
        let (file_len, file, overrun) = match opened {
            Ok(opened) => opened,
            Err(source) => return Some(Err(BagError::Io { path, source })),
        };
        let options = LinearReaderOptions::default()
            .with_validate_chunk_crcs(true)
            .with_record_length_limit(record_length_limit(file_len));
        self.current = Some(FileStream {
            path,
            file,
            reader: LinearReader::new_with_options(options),
            offset: 0,
            overrun,
        });
        Some(Ok(()))
    }

    /// Advances the current file to its next message; `Ok(None)` at its clean end.
    fn next_in_file(&mut self) -> Result<Option<BagMessage>, BagError> {
        let Self {
            current, catalog, ..
        } = self;
        loop {
            let Some(stream) = current.as_mut() else {
                return Ok(None);
            };
            // A panic inside the third-party reader on a damaged file ends this file's reading
            // as damage (the reader is not touched again), never the process.
            let reader = &mut stream.reader;
            let next = std::panic::catch_unwind(std::panic::AssertUnwindSafe(move || {
                let reader = reader; // moved in: the closure is FnOnce, the event may borrow
                reader.next_event()
            }));
            let next = match next {
                Ok(next) => next,
                Err(panic) => {
                    let what = panic
                        .downcast_ref::<&str>()
                        .map(|s| s.to_string())
                        .or_else(|| panic.downcast_ref::<String>().cloned())
                        .unwrap_or_else(|| "a panic".to_string());
                    let (path, offset) = (stream.path.clone(), stream.offset);
                    *current = None;
                    return Err(catalog.damaged(
                        &path,
                        offset,
                        format!("the MCAP reader gave up on a malformed record ({what})"),
                    ));
                }
            };
            let event = match next {
                None => return Ok(None),
                Some(Ok(event)) => event,
                Some(Err(e)) => {
                    let (path, offset) = (stream.path.clone(), stream.offset);
                    let reason = match e {
                        mcap::McapError::UnexpectedEof => {
                            "file ends inside a record (truncated)".to_string()
                        }
                        other => other.to_string(),
                    };
                    return Err(catalog.damaged(&path, offset, reason));
                }
            };
            match event {
                LinearReadEvent::ReadRequest(need) => {
                    // The reader asks for what a record's length field claims; reading it in
                    // pieces makes the buffer grow with the bytes the file really holds.
                    let mut want = need.min(READ_SIZE);
                    if let Some(o) = stream.overrun {
                        if stream.offset >= o.record_at {
                            let path = stream.path.clone();
                            let reason = format!(
                                "a record of the uncompressed chunk at byte {} runs past the chunk's records",
                                o.chunk_at
                            );
                            return Err(catalog.damaged(&path, o.record_at, reason));
                        }
                        want = want.min((o.record_at - stream.offset) as usize);
                    }
                    let buf = stream.reader.insert(want);
                    match stream.file.read(buf) {
                        Ok(n) => {
                            stream.reader.notify_read(n);
                            stream.offset += n as u64;
                        }
                        Err(source) => {
                            return Err(BagError::Io {
                                path: stream.path.clone(),
                                source,
                            })
                        }
                    }
                }
                LinearReadEvent::Record { opcode, data } => {
                    if fields_fit(opcode, data).is_none() {
                        let (path, offset) = (stream.path.clone(), stream.offset);
                        let reason =
                            format!("record 0x{opcode:02x}: a field's length runs past the record");
                        return Err(catalog.damaged(&path, offset, reason));
                    }
                    let record = match mcap::parse_record(opcode, data) {
                        Ok(r) => r,
                        Err(e) => {
                            let (path, offset) = (stream.path.clone(), stream.offset);
                            return Err(catalog.damaged(&path, offset, e.to_string()));
                        }
                    };
                    if let Some(message) =
                        catalog.handle_record(record, &stream.path, stream.offset)?
                    {
                        return Ok(Some(message));
                    }
                }
            }
        }
    }
}

impl Catalog {
    fn damaged(&self, path: &Path, offset: u64, reason: String) -> BagError {
        BagError::Damaged {
            path: path.to_path_buf(),
            offset,
            messages_read: self.messages_read,
            reason,
        }
    }

    fn handle_record(
        &mut self,
        record: Record<'_>,
        path: &Path,
        offset: u64,
    ) -> Result<Option<BagMessage>, BagError> {
        match record {
            Record::Header(header) if header.profile != "ros2" && !header.profile.is_empty() => {
                tracing::warn!(file = %path.display(), profile = %header.profile, "MCAP profile is not ros2; reading anyway");
            }
            Record::Schema { header, data } => {
                self.schemas.insert(
                    header.id,
                    SchemaInfo {
                        name: header.name,
                        encoding: header.encoding,
                        text: String::from_utf8_lossy(&data).into_owned(),
                    },
                );
            }
            Record::Channel(channel) => {
                let schema = self
                    .schemas
                    .get(&channel.schema_id)
                    .cloned()
                    .unwrap_or_default();
                if !schema.encoding.is_empty() && schema.encoding != "ros2msg" {
                    return Err(BagError::Unsupported {
                        path: path.to_path_buf(),
                        topic: channel.topic.clone(),
                        what: "schema encoding",
                        found: schema.encoding,
                        expected: "ros2msg",
                    });
                }
                let qos = channel
                    .metadata
                    .get("offered_qos_profiles")
                    .map(|text| from_rosbag2_yaml(text))
                    .unwrap_or_default();
                self.topics.insert(
                    channel.id,
                    Arc::new(TopicInfo {
                        name: channel.topic.clone(),
                        type_name: schema.name,
                        schema_text: schema.text,
                        message_encoding: channel.message_encoding.clone(),
                        qos,
                    }),
                );
            }
            Record::Message { header, data } => {
                let Some(topic) = self.topics.get(&header.channel_id) else {
                    return Err(self.damaged(
                        path,
                        offset,
                        format!("message on unknown channel {}", header.channel_id),
                    ));
                };
                if topic.message_encoding != "cdr" {
                    return Err(BagError::Unsupported {
                        path: path.to_path_buf(),
                        topic: topic.name.clone(),
                        what: "message encoding",
                        found: topic.message_encoding.clone(),
                        expected: "cdr",
                    });
                }
                self.messages_read += 1;
                return Ok(Some(BagMessage {
                    topic: Arc::clone(topic),
                    log_time_ns: header.log_time,
                    publish_time_ns: header.publish_time,
                    sequence: header.sequence,
                    data: data.into_owned(),
                }));
            }
            _ => {}
        }
        Ok(None)
    }
}

impl Iterator for BagReader {
    type Item = Result<BagMessage, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        loop {
            if self.current.is_none() {
                match self.open_next_file()? {
                    Ok(()) => {}
                    Err(e) => {
                        self.failed = true;
                        return Some(Err(e));
                    }
                }
            }
            match self.next_in_file() {
                Ok(Some(message)) => return Some(Ok(message)),
                Ok(None) => {
                    self.current = None;
                }
                Err(e) => {
                    self.failed = true;
                    self.current = None;
                    return Some(Err(e));
                }
            }
        }
    }
}

/// The MCAP files of a rosbag2 directory, in the order they are to be read.
fn directory_files(dir: &Path) -> Result<Vec<PathBuf>, BagError> {
    let meta_path = dir.join("metadata.yaml");
    if meta_path.exists() {
        let text = std::fs::read_to_string(&meta_path).map_err(|source| BagError::Io {
            path: meta_path.clone(),
            source,
        })?;
        let parsed: MetadataFile = serde_yaml::from_str(&text).map_err(|e| BagError::NotABag {
            path: meta_path.clone(),
            reason: e.to_string(),
        })?;
        let info = parsed.rosbag2_bagfile_information;
        if info.storage_identifier != "mcap" {
            return Err(BagError::NotABag {
                path: dir.to_path_buf(),
                reason: format!(
                    "storage {:?}; only the mcap storage is supported",
                    info.storage_identifier
                ),
            });
        }
        if !info.relative_file_paths.is_empty() {
            return Ok(info
                .relative_file_paths
                .iter()
                .map(|p| dir.join(p))
                .collect());
        }
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|source| BagError::Io {
            path: dir.to_path_buf(),
            source,
        })?
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(BagError::NotABag {
            path: dir.to_path_buf(),
            reason: "no .mcap file in the directory".into(),
        });
    }
    Ok(files)
}
