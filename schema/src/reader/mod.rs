//! Reading logs, ours or any ROS 2 MCAP: a linear pass over the records that
//! survives truncation (a killed recorder) by keeping every complete chunk,
//! and says what it could not read.
//!
//! Every length read from the file is checked against what is left of the file
//! or a cap before anything is allocated for it.

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};

use mcap::records::Record;

use crate::writer::LogMetadata;
use crate::{FORMAT_MAJOR, METADATA_NAME, ROBOT_ATTACHMENT};

mod ahead;
mod pass;
mod pin;
mod spare;
mod summary;
mod walk;

use walk::FileTopLevel;
pub use walk::MAX_CHUNK_UNCOMPRESSED;
use walk::MAX_RECORD;
pub(crate) use walk::{
    MAGIC, OP_CHUNK, OP_DATA_END, OP_FOOTER, OP_HEADER, OP_MESSAGE, OP_MESSAGE_INDEX, TopLevel, chunk_records, decoder,
};

/// Errors that stop reading a log.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReadError {
    #[error("cannot read {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path} is not an MCAP file (it does not start with the MCAP magic bytes)")]
    NotMcap { path: PathBuf },
    #[error("{path} is empty")]
    Empty { path: PathBuf },
    #[error("{path}: log format version {found} is not supported (this cannula reads {FORMAT_MAJOR}.x)")]
    FormatVersion { path: PathBuf, found: String },
    #[error("{path}: bad `cannula` metadata record: {reason}")]
    BadMetadata { path: PathBuf, reason: String },
    #[error("{path}: corrupt before any data could be read: {reason}")]
    Corrupt { path: PathBuf, reason: String },
}

/// Hashes a channel id (a `u16`) by one multiplication: the maps looked up
/// once per message are keyed by it, and SipHash was a few percent of a pass.
#[derive(Debug, Default, Clone, Copy)]
pub struct ChannelIdHasher(u64);

impl std::hash::Hasher for ChannelIdHasher {
    fn finish(&self) -> u64 {
        self.0
    }

    fn write(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.0 = (self.0.rotate_left(8) ^ u64::from(*b)).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        }
    }

    fn write_u16(&mut self, id: u16) {
        // Fibonacci hashing: the high bits, which the table probes by, vary.
        self.0 = u64::from(id).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    }
}

/// A map keyed by channel id, with [`ChannelIdHasher`].
pub type ChannelMap<V> = std::collections::HashMap<u16, V, std::hash::BuildHasherDefault<ChannelIdHasher>>;

/// A message as it is in the log.
#[derive(Debug, Clone, Copy)]
pub struct RawMessage<'a> {
    /// The channel's id in this file: the same for every message of a topic,
    /// so a reader can look up what it wants once per channel.
    pub channel_id: u16,
    pub topic: &'a str,
    /// Schema name, e.g. `sensor_msgs/msg/JointState`; empty if none.
    pub schema_name: &'a str,
    /// Message encoding, e.g. `cdr`.
    pub encoding: &'a str,
    /// Recorder receive time, ns.
    pub log_time_ns: i64,
    /// Source time, ns.
    pub publish_time_ns: i64,
    pub data: &'a [u8],
}

/// What a pass over the messages found.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReadReport {
    /// The file ended with a footer and summary: nothing was lost.
    pub complete: bool,
    /// Messages handed to the caller.
    pub messages: u64,
    /// Chunks read whole.
    pub chunks: u64,
    /// What stopped the pass early, if anything (truncation, corruption).
    pub problem: Option<String>,
    /// Log time of the last message read, ns.
    pub last_log_time_ns: Option<i64>,
    /// Messages the summary says the log holds, when it has one.
    pub expected_messages: Option<u64>,
    /// Messages whose channel was never defined, skipped.
    pub orphan_messages: u64,
    /// Damaged chunks that were skipped (the pass went on after each), in file order.
    pub damaged: Vec<DamagedChunk>,
    /// Chunks not read because the summary says they hold none of the topics asked for.
    pub unread_chunks: u64,
    /// Every topic the log defines (in the chunks read or in its summary), with its schema name.
    pub topics: BTreeMap<String, String>,
}

/// A chunk that could not be read and was skipped.
#[derive(Debug, Clone, PartialEq)]
pub struct DamagedChunk {
    /// Where the chunk record starts in the file.
    pub offset: u64,
    /// The log times of its first and last message, from the summary's chunk
    /// index or else the chunk's own header, ns; `None` when neither can be read.
    pub log_time_ns: Option<(i64, i64)>,
    /// The topics it held, from the summary; empty when the log has none.
    pub topics: Vec<String>,
    pub reason: String,
}

impl ReadReport {
    /// What was lost, for a person: the damaged chunks (times in seconds from
    /// `start_ns`) and what stopped the pass, if anything; `None` when nothing was.
    pub fn lost(&self, start_ns: i64) -> Option<String> {
        let mut parts = Vec::new();
        if !self.damaged.is_empty() {
            let each: Vec<String> = self
                .damaged
                .iter()
                .map(|d| {
                    let when = d
                        .log_time_ns
                        .map(|(a, b)| {
                            format!(
                                "{:.3}–{:.3} s",
                                (a - start_ns) as f64 * 1e-9,
                                (b - start_ns) as f64 * 1e-9
                            )
                        })
                        .unwrap_or_else(|| "unknown times".to_owned());
                    let of = if d.topics.is_empty() {
                        String::new()
                    } else {
                        format!(" of {}", d.topics.join(", "))
                    };
                    format!("at byte {}{of}, {when} ({})", d.offset, d.reason)
                })
                .collect();
            parts.push(format!(
                "{} damaged chunk{} skipped, the rest read: {}",
                self.damaged.len(),
                if self.damaged.len() == 1 { "" } else { "s" },
                each.join("; ")
            ));
        }
        if let Some(p) = &self.problem {
            parts.push(p.clone());
        } else if !self.complete && self.damaged.is_empty() {
            parts.push("the log has no summary (cut off)".to_owned());
        }
        (!parts.is_empty()).then(|| parts.join("; then "))
    }
}

/// A topic in a log.
#[derive(Debug, Clone, PartialEq)]
pub struct TopicInfo {
    pub topic: String,
    pub schema_name: String,
    pub message_encoding: String,
    pub messages: u64,
    pub first_log_time_ns: i64,
    pub last_log_time_ns: i64,
}

impl TopicInfo {
    /// Messages per second over the topic's own span.
    pub fn rate_hz(&self) -> f64 {
        let span = (self.last_log_time_ns - self.first_log_time_ns) as f64 * 1e-9;
        if self.messages > 1 && span > 0.0 {
            (self.messages - 1) as f64 / span
        } else {
            0.0
        }
    }
}

/// A log's overview, for `cannula info`.
#[derive(Debug, Clone, PartialEq)]
pub struct LogInfo {
    pub profile: String,
    pub library: String,
    pub metadata: Option<LogMetadata>,
    pub robot_toml: Option<String>,
    pub topics: Vec<TopicInfo>,
    pub first_log_time_ns: Option<i64>,
    pub last_log_time_ns: Option<i64>,
    pub report: ReadReport,
}

impl LogInfo {
    /// Seconds from the first to the last message.
    pub fn duration_s(&self) -> f64 {
        match (self.first_log_time_ns, self.last_log_time_ns) {
            (Some(a), Some(b)) => (b - a) as f64 * 1e-9,
            _ => 0.0,
        }
    }
}

/// What a log says about itself outside its messages.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LogHeader {
    /// MCAP profile, e.g. `ros2`.
    pub profile: String,
    /// The writing library, e.g. `cannula/0.1.0 mcap-rust/0.26.0`.
    pub library: String,
    /// The `cannula` metadata record, if any.
    pub metadata: Option<LogMetadata>,
    /// The attached robot file, if any.
    pub robot_toml: Option<String>,
}

/// A log opened for reading: streamed from its file (a pass holds a batch of
/// chunks at a time, never the whole file), or held in memory.
#[derive(Debug)]
pub struct LogReader {
    path: PathBuf,
    source: Source,
    /// Where the summary starts (from the footer), read once.
    summary_start: std::sync::OnceLock<Option<u64>>,
    /// The summary, read and parsed once.
    summary: std::sync::OnceLock<Option<summary::Summary>>,
}

#[derive(Debug)]
enum Source {
    Bytes(Vec<u8>),
    /// Read record by record on each pass; the file's length at opening.
    File {
        len: u64,
    },
}
/// A top-level record, borrowed from memory or read from the file.
pub(super) struct Rec<'a> {
    offset: u64,
    op: u8,
    body: std::borrow::Cow<'a, [u8]>,
}

pub(super) type Records<'a> = Box<dyn Iterator<Item = Result<Rec<'a>, String>> + 'a>;

impl LogReader {
    /// Opens a log and checks it is MCAP.
    pub fn open(path: &Path) -> Result<LogReader, ReadError> {
        use std::io::Read;
        let io = |source| ReadError::Io {
            path: path.to_owned(),
            source,
        };
        let mut file = std::fs::File::open(path).map_err(io)?;
        let len = file.metadata().map_err(io)?.len();
        if len == 0 {
            return Err(ReadError::Empty { path: path.to_owned() });
        }
        let mut magic = [0u8; 8];
        if len < MAGIC.len() as u64 || file.read_exact(&mut magic).is_err() || magic != MAGIC {
            return Err(ReadError::NotMcap { path: path.to_owned() });
        }
        Ok(LogReader {
            path: path.to_owned(),
            source: Source::File { len },
            summary_start: Default::default(),
            summary: Default::default(),
        })
    }

    /// A log already in memory; `path` is for messages.
    pub fn from_bytes(path: &Path, data: Vec<u8>) -> Result<LogReader, ReadError> {
        if data.is_empty() {
            return Err(ReadError::Empty { path: path.to_owned() });
        }
        if !data.starts_with(MAGIC) {
            return Err(ReadError::NotMcap { path: path.to_owned() });
        }
        Ok(LogReader {
            path: path.to_owned(),
            source: Source::Bytes(data),
            summary_start: Default::default(),
            summary: Default::default(),
        })
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The file's size, bytes.
    pub fn len_bytes(&self) -> usize {
        match &self.source {
            Source::Bytes(d) => d.len(),
            Source::File { len } => *len as usize,
        }
    }

    /// The top-level records, in file order.
    /// Chunk bodies are not read when `skip_chunks` is set, nor those of the
    /// chunks starting at the offsets in `skip` (both are yielded with empty bodies).
    fn records(&self, skip_chunks: bool, skip: HashSet<u64>) -> Result<Records<'_>, ReadError> {
        Ok(match &self.source {
            Source::Bytes(d) => Box::new(TopLevel::new(d).map(move |r| {
                r.map(|r| {
                    let unread = r.op == OP_CHUNK && (skip_chunks || skip.contains(&r.offset));
                    Rec {
                        offset: r.offset,
                        op: r.op,
                        body: std::borrow::Cow::Borrowed(if unread { &[] } else { r.body }),
                    }
                })
            })),
            Source::File { len } => {
                use std::io::{Seek, SeekFrom};
                let io = |source| ReadError::Io {
                    path: self.path.clone(),
                    source,
                };
                let mut file = std::fs::File::open(&self.path).map_err(io)?;
                file.seek(SeekFrom::Start(MAGIC.len() as u64)).map_err(io)?;
                Box::new(
                    FileTopLevel {
                        // Small when skipping chunks (seeks), large when reading them.
                        // Small: a chunk's body is read straight into its own buffer.
                        file: std::io::BufReader::with_capacity(if skip_chunks { 8 * 1024 } else { 32 * 1024 }, file),
                        pos: MAGIC.len() as u64,
                        len: *len,
                        done: false,
                        skip_chunks,
                        skip,
                    }
                    .map(|r| {
                        r.map(|(offset, op, body)| Rec {
                            offset,
                            op,
                            body: std::borrow::Cow::Owned(body),
                        })
                    }),
                )
            }
        })
    }

    /// The record at `offset`: its opcode and body; `None` if it does not fit the file.
    fn record_at(&self, offset: u64) -> Option<(u8, Vec<u8>)> {
        let len_of = |head: &[u8]| -> Option<u64> {
            let len = u64::from_le_bytes(head.get(1..9)?.try_into().ok()?);
            (len <= MAX_RECORD).then_some(len)
        };
        match &self.source {
            Source::Bytes(d) => {
                let at = usize::try_from(offset).ok()?;
                let head = d.get(at..at.checked_add(9)?)?;
                let len = usize::try_from(len_of(head)?).ok()?;
                Some((head[0], d.get(at + 9..(at + 9).checked_add(len)?)?.to_vec()))
            }
            Source::File { len: file_len } => {
                use std::io::{Read, Seek, SeekFrom};
                let mut f = std::fs::File::open(&self.path).ok()?;
                f.seek(SeekFrom::Start(offset)).ok()?;
                let mut head = [0u8; 9];
                f.read_exact(&mut head).ok()?;
                let len = len_of(&head)?;
                if len > file_len.saturating_sub(offset.saturating_add(9)) {
                    return None;
                }
                let mut body = Vec::with_capacity(usize::try_from(len).ok()?);
                f.take(len).read_to_end(&mut body).ok()?;
                (body.len() as u64 == len).then_some((head[0], body))
            }
        }
    }

    /// Header, metadata and robot file of a complete log, read where its
    /// summary's indexes say they are: no walk over the chunks. `None` when
    /// the summary does not list them all (the walk then finds them).
    fn header_from_summary(&self) -> Option<Result<LogHeader, ReadError>> {
        let summary = self.summary()?;
        let (metadata_count, attachment_count) = summary.counts?;
        if summary.metadata.len() != metadata_count as usize || summary.attachments.len() != attachment_count as usize {
            return None;
        }
        let parse = |offset: u64| {
            let (op, body) = self.record_at(offset)?;
            mcap::read::parse_record(op, &body).ok().map(Record::into_owned)
        };
        let Some(Record::Header(h)) = parse(MAGIC.len() as u64) else {
            return None;
        };
        let mut header = LogHeader {
            profile: h.profile,
            library: h.library,
            metadata: None,
            robot_toml: None,
        };
        if let Some((_, offset, _)) = summary.metadata.iter().find(|(name, ..)| name == METADATA_NAME) {
            let Some(Record::Metadata(m)) = parse(*offset) else {
                return None;
            };
            match LogMetadata::from_map(&m.metadata) {
                Ok(meta) => header.metadata = Some(meta),
                Err(reason) => {
                    return Some(Err(ReadError::BadMetadata {
                        path: self.path.clone(),
                        reason,
                    }));
                }
            }
        }
        if let Some((_, offset, _)) = summary.attachments.iter().find(|(name, ..)| name == ROBOT_ATTACHMENT) {
            let Some(Record::Attachment { data, .. }) = parse(*offset) else {
                return None;
            };
            header.robot_toml = Some(String::from_utf8_lossy(&data).into_owned());
        }
        Some(Ok(header))
    }

    /// Header, metadata and attachments: from the summary's indexes in a
    /// complete log, else from a linear pass over the top-level records
    /// (chunks are skipped, not decompressed).
    fn top_level(&self) -> Result<LogHeader, ReadError> {
        if self.is_complete()
            && let Some(header) = self.header_from_summary()
        {
            return header;
        }
        let mut profile = String::new();
        let mut library = String::new();
        let mut metadata = None;
        let mut robot = None;
        let corrupt = |reason: String| ReadError::Corrupt {
            path: self.path.clone(),
            reason,
        };
        for (i, record) in self.records(true, HashSet::new())?.enumerate() {
            let raw = match record {
                Ok(r) => r,
                Err(reason) if i == 0 => return Err(corrupt(reason)),
                Err(_) => break, // truncated: what came before stands
            };
            if raw.op == OP_CHUNK || raw.op == OP_MESSAGE_INDEX {
                continue;
            }
            let record = match mcap::read::parse_record(raw.op, &raw.body) {
                Ok(r) => r,
                Err(e) if i == 0 => return Err(corrupt(e.to_string())),
                Err(_) => continue,
            };
            match record {
                Record::Header(h) => {
                    profile = h.profile;
                    library = h.library;
                }
                Record::Metadata(m) if m.name == METADATA_NAME && metadata.is_none() => {
                    let meta = LogMetadata::from_map(&m.metadata).map_err(|reason| ReadError::BadMetadata {
                        path: self.path.clone(),
                        reason,
                    })?;
                    metadata = Some(meta);
                }
                Record::Attachment { header, data, .. } if header.name == ROBOT_ATTACHMENT && robot.is_none() => {
                    robot = Some(String::from_utf8_lossy(&data).into_owned());
                }
                _ => {}
            }
        }
        if profile.is_empty() && library.is_empty() && metadata.is_none() {
            // A file that starts with the magic but no header record.
            if let Some(Ok(first)) = self.records(true, HashSet::new())?.next()
                && first.op != OP_HEADER
            {
                return Err(corrupt(format!(
                    "the first record is opcode 0x{:02x}, not a header",
                    first.op
                )));
            }
        }
        Ok(LogHeader {
            profile,
            library,
            metadata,
            robot_toml: robot,
        })
    }

    /// Header, `cannula` metadata and robot file, from one pass over the
    /// top-level records. Refuses an unknown major format version.
    pub fn header(&self) -> Result<LogHeader, ReadError> {
        let header = self.top_level()?;
        if let Some(m) = &header.metadata {
            let major = m.format_version.split('.').next().and_then(|s| s.parse::<u32>().ok());
            if major != Some(FORMAT_MAJOR) {
                return Err(ReadError::FormatVersion {
                    path: self.path.clone(),
                    found: m.format_version.clone(),
                });
            }
        }
        Ok(header)
    }

    /// The `cannula` metadata, if the log has it. Refuses an unknown major format version.
    pub fn metadata(&self) -> Result<Option<LogMetadata>, ReadError> {
        Ok(self.header()?.metadata)
    }

    /// Topics, counts, rates and time span, plus header and metadata.
    pub fn info(&self) -> Result<LogInfo, ReadError> {
        let LogHeader {
            profile,
            library,
            metadata,
            robot_toml,
        } = self.header()?;
        let mut topics: BTreeMap<String, TopicInfo> = BTreeMap::new();
        let report = self.for_each_message(|m| {
            let entry = topics.entry(m.topic.to_owned()).or_insert_with(|| TopicInfo {
                topic: m.topic.to_owned(),
                schema_name: m.schema_name.to_owned(),
                message_encoding: m.encoding.to_owned(),
                messages: 0,
                first_log_time_ns: m.log_time_ns,
                last_log_time_ns: m.log_time_ns,
            });
            entry.messages += 1;
            entry.first_log_time_ns = entry.first_log_time_ns.min(m.log_time_ns);
            entry.last_log_time_ns = entry.last_log_time_ns.max(m.log_time_ns);
        })?;
        let first = topics.values().map(|t| t.first_log_time_ns).min();
        let last = topics.values().map(|t| t.last_log_time_ns).max();
        Ok(LogInfo {
            profile,
            library,
            metadata,
            robot_toml,
            topics: topics.into_values().collect(),
            first_log_time_ns: first,
            last_log_time_ns: last,
            report,
        })
    }
}
