//! Reading logs, ours or any ROS 2 MCAP: a linear pass over the records that
//! survives truncation (a killed recorder) by keeping every complete chunk,
//! and says what it could not read.
//!
//! Every length read from the file is checked against what is left of the file
//! or a cap before anything is allocated for it.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use mcap::records::Record;

use crate::writer::LogMetadata;
use crate::{FORMAT_MAJOR, METADATA_NAME, ROBOT_ATTACHMENT};

/// The largest chunk we decompress, bytes. The writer closes chunks at 4 MiB.
pub const MAX_CHUNK_UNCOMPRESSED: u64 = 512 * 1024 * 1024;

pub(crate) const MAGIC: &[u8] = b"\x89MCAP0\r\n";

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

pub(crate) const OP_HEADER: u8 = 0x01;
pub(crate) const OP_FOOTER: u8 = 0x02;
pub(crate) const OP_CHUNK: u8 = 0x06;
pub(crate) const OP_MESSAGE_INDEX: u8 = 0x07;
pub(crate) const OP_DATA_END: u8 = 0x0F;

/// One top-level record, not yet parsed: its opcode and body (borrowed).
pub(crate) struct RawRecord<'a> {
    pub(crate) op: u8,
    pub(crate) body: &'a [u8],
}

/// Walks the top-level records of an MCAP file without copying it. Each
/// record's length is checked against what is left of the file before use.
/// Yields `Err` once, at the first record that runs past the end.
pub(crate) struct TopLevel<'a> {
    data: &'a [u8],
    pos: usize,
    done: bool,
}

impl<'a> TopLevel<'a> {
    pub(crate) fn new(data: &'a [u8]) -> TopLevel<'a> {
        TopLevel {
            data,
            pos: MAGIC.len(),
            done: false,
        }
    }

    /// The bytes from the record the walk is at (after an error: the cut-off one).
    pub(crate) fn rest(&self) -> &'a [u8] {
        &self.data[self.pos.min(self.data.len())..]
    }
}

impl<'a> Iterator for TopLevel<'a> {
    type Item = Result<RawRecord<'a>, String>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        let rest = &self.data[self.pos.min(self.data.len())..];
        if rest.is_empty() || rest == MAGIC {
            self.done = true;
            return None;
        }
        if rest.len() < 9 {
            self.done = true;
            return Some(Err(format!(
                "the file ends inside a record header at byte {}",
                self.pos
            )));
        }
        let op = rest[0];
        let mut len_bytes = [0u8; 8];
        len_bytes.copy_from_slice(&rest[1..9]);
        let len = u64::from_le_bytes(len_bytes);
        if len > (rest.len() - 9) as u64 {
            self.done = true;
            return Some(Err(format!(
                "a record at byte {} claims {len} bytes but only {} remain",
                self.pos,
                rest.len() - 9
            )));
        }
        let body = &rest[9..9 + len as usize];
        self.pos += 9 + len as usize;
        if op == OP_FOOTER || op == OP_DATA_END {
            self.done = true;
        }
        Some(Ok(RawRecord { op, body }))
    }
}

/// Chunks decompressed at once (in parallel), which bounds the memory a read takes.
const CHUNK_BATCH: usize = 16;

/// The records of a chunk, decompressed and checked against the chunk's CRC.
/// Memory grows with the data actually decompressed, never with the size the
/// chunk claims.
/// A reader that decompresses a chunk's records, or `None` for uncompressed ones.
pub(crate) fn decoder<'a>(compression: &str, data: &'a [u8]) -> Result<Option<Box<dyn std::io::Read + 'a>>, String> {
    match compression {
        "" => Ok(None),
        "zstd" => Ok(Some(Box::new(
            zstd::stream::read::Decoder::with_buffer(data).map_err(|e| format!("zstd: {e}"))?,
        ))),
        "lz4" => Ok(Some(Box::new(lz4_flex::frame::FrameDecoder::new(data)))),
        other => Err(format!(
            "chunks compressed with `{other}` are not supported (only zstd, lz4 or none)"
        )),
    }
}

pub(crate) fn chunk_records<'a>(
    header: &mcap::records::ChunkHeader,
    data: &'a [u8],
) -> Result<std::borrow::Cow<'a, [u8]>, String> {
    use std::io::Read;
    let claimed = header.uncompressed_size;
    let out: std::borrow::Cow<'a, [u8]> = match decoder(&header.compression, data)? {
        None => std::borrow::Cow::Borrowed(data),
        Some(decoder) => {
            let mut buf = Vec::with_capacity((claimed as usize).min(data.len().saturating_mul(32)).min(64 << 20));
            decoder
                .take(claimed)
                .read_to_end(&mut buf)
                .map_err(|e| format!("{}: {e}", header.compression))?;
            std::borrow::Cow::Owned(buf)
        }
    };
    if out.len() as u64 != claimed {
        return Err(format!("it holds {} bytes, its header says {claimed}", out.len()));
    }
    if header.uncompressed_crc != 0 {
        let crc = crc32fast::hash(&out);
        if crc != header.uncompressed_crc {
            return Err(format!("CRC {crc:08x} does not match {:08x}", header.uncompressed_crc));
        }
    } else if let Some(Err(e)) = mcap::read::LinearReader::sans_magic(&out).find(|r| r.is_err()) {
        // Without a CRC, check the records parse before handing any on.
        return Err(e.to_string());
    }
    Ok(out)
}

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
}

#[derive(Debug)]
enum Source {
    Bytes(Vec<u8>),
    /// Read record by record on each pass; the file's length at opening.
    File {
        len: u64,
    },
}

/// Longest top-level record a streamed pass reads into memory; the chunk cap
/// plus room for its header.
const MAX_RECORD: u64 = MAX_CHUNK_UNCOMPRESSED + 1024 * 1024;

/// The top-level records of a file, read one at a time. Chunk and message
/// index bodies are skipped (seeked over) when `skip_chunks` is set.
struct FileTopLevel {
    file: std::io::BufReader<std::fs::File>,
    pos: u64,
    len: u64,
    done: bool,
    skip_chunks: bool,
}

impl Iterator for FileTopLevel {
    type Item = Result<(u8, Vec<u8>), String>;

    fn next(&mut self) -> Option<Self::Item> {
        use std::io::Read;
        if self.done {
            return None;
        }
        let left = self.len.saturating_sub(self.pos);
        if left == 0 {
            self.done = true;
            return None;
        }
        if left == MAGIC.len() as u64 {
            // The closing magic ends the walk; any other 8 bytes are a cut-off record header.
            self.done = true;
            let mut tail = [0u8; 8];
            return match self.file.read_exact(&mut tail) {
                Ok(()) if tail == MAGIC => None,
                _ => Some(Err(format!(
                    "the file ends inside a record header at byte {}",
                    self.pos
                ))),
            };
        }
        if left < 9 {
            self.done = true;
            return Some(Err(format!(
                "the file ends inside a record header at byte {}",
                self.pos
            )));
        }
        let mut head = [0u8; 9];
        if let Err(e) = self.file.read_exact(&mut head) {
            self.done = true;
            return Some(Err(format!("reading at byte {}: {e}", self.pos)));
        }
        let op = head[0];
        let mut len_bytes = [0u8; 8];
        len_bytes.copy_from_slice(&head[1..9]);
        let len = u64::from_le_bytes(len_bytes);
        if len > left - 9 {
            self.done = true;
            return Some(Err(format!(
                "a record at byte {} claims {len} bytes but only {} remain",
                self.pos,
                left - 9
            )));
        }
        let start = self.pos;
        self.pos += 9 + len;
        if op == OP_FOOTER || op == OP_DATA_END {
            self.done = true;
        }
        if self.skip_chunks && (op == OP_CHUNK || op == OP_MESSAGE_INDEX) {
            // Relative, so a skip inside the buffer costs no system call.
            return Some(match self.file.seek_relative(len as i64) {
                Ok(_) => Ok((op, Vec::new())),
                Err(e) => {
                    self.done = true;
                    Err(format!("seeking past the record at byte {start}: {e}"))
                }
            });
        }
        if len > MAX_RECORD {
            self.done = true;
            return Some(Err(format!(
                "a record at byte {start} claims {len} bytes, more than the {} MiB cap",
                MAX_RECORD >> 20
            )));
        }
        let mut body = Vec::new();
        match (&mut self.file).take(len).read_to_end(&mut body) {
            Ok(n) if n as u64 == len => Some(Ok((op, body))),
            Ok(n) => {
                self.done = true;
                Some(Err(format!(
                    "the file ends inside the record at byte {start} ({n} of {len} bytes)"
                )))
            }
            Err(e) => {
                self.done = true;
                Some(Err(format!("reading the record at byte {start}: {e}")))
            }
        }
    }
}

/// A top-level record, borrowed from memory or read from the file.
struct Rec<'a> {
    op: u8,
    body: std::borrow::Cow<'a, [u8]>,
}

type Records<'a> = Box<dyn Iterator<Item = Result<Rec<'a>, String>> + 'a>;

struct ChannelEntry {
    topic: String,
    schema_name: String,
    encoding: String,
}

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

    /// The last bytes of the log: the footer record and the closing magic.
    fn tail(&self) -> Option<Vec<u8>> {
        const TAIL: u64 = 9 + 20 + 8;
        match &self.source {
            Source::Bytes(d) => d.get(d.len().checked_sub(TAIL as usize)?..).map(<[u8]>::to_vec),
            Source::File { len } => {
                use std::io::{Read, Seek, SeekFrom};
                let mut f = std::fs::File::open(&self.path).ok()?;
                f.seek(SeekFrom::Start(len.checked_sub(TAIL)?)).ok()?;
                let mut t = vec![0u8; TAIL as usize];
                f.read_exact(&mut t).ok()?;
                Some(t)
            }
        }
    }

    /// Where the summary section starts, from a well-formed footer.
    fn summary_start(&self) -> Option<u64> {
        let t = self.tail()?;
        if !t.ends_with(MAGIC) || t[0] != OP_FOOTER || t[1..9] != 20u64.to_le_bytes() {
            return None;
        }
        Some(u64::from_le_bytes(t[9..17].try_into().ok()?))
    }

    fn is_complete(&self) -> bool {
        self.len_bytes() >= 2 * MAGIC.len() && self.summary_start().is_some()
    }

    /// The message count of the summary's statistics record, if there is one.
    fn summary_message_count(&self) -> Option<u64> {
        let start = self.summary_start()?;
        if start == 0 {
            return None;
        }
        let end = self.len_bytes() as u64 - (9 + 20 + 8);
        if start >= end || end - start > MAX_RECORD {
            return None;
        }
        let section = match &self.source {
            Source::Bytes(d) => d.get(start as usize..end as usize)?.to_vec(),
            Source::File { .. } => {
                use std::io::{Read, Seek, SeekFrom};
                let mut f = std::fs::File::open(&self.path).ok()?;
                f.seek(SeekFrom::Start(start)).ok()?;
                let mut v = Vec::new();
                f.take(end - start).read_to_end(&mut v).ok()?;
                v
            }
        };
        let mut at = 0usize;
        while at + 9 <= section.len() {
            let op = section[at];
            let len = u64::from_le_bytes(section[at + 1..at + 9].try_into().ok()?) as usize;
            let body = section.get(at + 9..at + 9 + len)?;
            if let Ok(Record::Statistics(st)) = mcap::read::parse_record(op, body) {
                return Some(st.message_count);
            }
            at += 9 + len;
        }
        None
    }

    /// The top-level records, in file order.
    fn records(&self, skip_chunks: bool) -> Result<Records<'_>, ReadError> {
        Ok(match &self.source {
            Source::Bytes(d) => Box::new(TopLevel::new(d).map(|r| {
                r.map(|r| Rec {
                    op: r.op,
                    body: std::borrow::Cow::Borrowed(r.body),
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
                        file: std::io::BufReader::with_capacity(if skip_chunks { 8 * 1024 } else { 256 * 1024 }, file),
                        pos: MAGIC.len() as u64,
                        len: *len,
                        done: false,
                        skip_chunks,
                    }
                    .map(|r| {
                        r.map(|(op, body)| Rec {
                            op,
                            body: std::borrow::Cow::Owned(body),
                        })
                    }),
                )
            }
        })
    }

    /// Header, metadata and attachments from a linear pass over the top-level
    /// records (chunks are skipped, not decompressed).
    fn top_level(&self) -> Result<LogHeader, ReadError> {
        let mut profile = String::new();
        let mut library = String::new();
        let mut metadata = None;
        let mut robot = None;
        let corrupt = |reason: String| ReadError::Corrupt {
            path: self.path.clone(),
            reason,
        };
        for (i, record) in self.records(true)?.enumerate() {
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
            if let Some(Ok(first)) = self.records(true)?.next()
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

    /// Calls `f` for every message, in file order. Stops early, without error,
    /// at the first damaged record, and says so in the report.
    pub fn for_each_message(&self, mut f: impl FnMut(RawMessage<'_>)) -> Result<ReadReport, ReadError> {
        let mut report = ReadReport {
            complete: self.is_complete(),
            ..Default::default()
        };
        if report.complete {
            report.expected_messages = self.summary_message_count();
        }
        let mut schemas: HashMap<u16, String> = HashMap::new();
        let mut channels: HashMap<u16, ChannelEntry> = HashMap::new();
        let mut handle = |record: Record<'_>, report: &mut ReadReport| match record {
            Record::Schema { header, .. } => {
                schemas.insert(header.id, header.name);
            }
            Record::Channel(c) => {
                let schema_name = schemas.get(&c.schema_id).cloned().unwrap_or_default();
                channels.insert(
                    c.id,
                    ChannelEntry {
                        topic: c.topic,
                        schema_name,
                        encoding: c.message_encoding,
                    },
                );
            }
            Record::Message { header, data } => match channels.get(&header.channel_id) {
                Some(ch) => {
                    let log_time_ns = header.log_time.min(i64::MAX as u64) as i64;
                    f(RawMessage {
                        channel_id: header.channel_id,
                        topic: &ch.topic,
                        schema_name: &ch.schema_name,
                        encoding: &ch.encoding,
                        log_time_ns,
                        publish_time_ns: header.publish_time.min(i64::MAX as u64) as i64,
                        data: &data,
                    });
                    report.messages += 1;
                    report.last_log_time_ns = Some(report.last_log_time_ns.map_or(log_time_ns, |t| t.max(log_time_ns)));
                }
                None => report.orphan_messages += 1,
            },
            _ => {}
        };
        // Chunks are gathered in batches and decompressed in parallel, then
        // their records are handed on in file order.
        // Each chunk with its whole record body (its data is sliced out when decoded).
        let mut batch: Vec<(mcap::records::ChunkHeader, std::borrow::Cow<'_, [u8]>)> = Vec::with_capacity(CHUNK_BATCH);
        let flush = |batch: &mut Vec<(mcap::records::ChunkHeader, std::borrow::Cow<'_, [u8]>)>,
                     report: &mut ReadReport,
                     handle: &mut dyn FnMut(Record<'_>, &mut ReadReport)|
         -> bool {
            use rayon::prelude::*;
            let taken = std::mem::take(batch);
            let decoded: Vec<Result<std::borrow::Cow<'_, [u8]>, String>> = taken
                .par_iter()
                .map(|(header, body)| {
                    // The chunk's data follows its fixed fields (start, end, size, CRC:
                    // 28 bytes), the compression string (4 + n) and the data length (8).
                    let at = 40 + header.compression.len();
                    let n = usize::try_from(header.compressed_size).unwrap_or(usize::MAX);
                    match body.get(at..at.saturating_add(n)) {
                        Some(data) => chunk_records(header, data),
                        None => Err("its data is longer than its record".to_owned()),
                    }
                })
                .collect();
            for records in decoded {
                let records = match records {
                    Ok(r) => r,
                    Err(reason) => {
                        report.problem = Some(format!("a chunk is damaged: {reason}; reading stopped there"));
                        report.complete = false;
                        return false;
                    }
                };
                for r in mcap::read::LinearReader::sans_magic(&records) {
                    match r {
                        Ok(r) => handle(r, report),
                        Err(e) => {
                            // Only reachable for chunks written without a CRC.
                            report.problem = Some(format!("a chunk is damaged: {e}; reading stopped there"));
                            report.complete = false;
                            return false;
                        }
                    }
                }
                report.chunks += 1;
            }
            true
        };
        // Stops the pass: what came before is handed on, then the problem is said.
        let stop = |batch: &mut Vec<(mcap::records::ChunkHeader, std::borrow::Cow<'_, [u8]>)>,
                    report: &mut ReadReport,
                    handle: &mut dyn FnMut(Record<'_>, &mut ReadReport),
                    problem: String| {
            if flush(batch, report, handle) {
                report.problem = Some(problem);
            }
            report.complete = false;
        };
        let mut ended = false;
        for record in self.records(false)? {
            let raw = match record {
                Ok(r) => r,
                Err(reason) => {
                    stop(
                        &mut batch,
                        &mut report,
                        &mut handle,
                        format!("the log is cut off or damaged: {reason}"),
                    );
                    ended = true;
                    break;
                }
            };
            match raw.op {
                OP_MESSAGE_INDEX => {}
                OP_DATA_END | OP_FOOTER => {
                    ended = true;
                    break;
                }
                OP_CHUNK => {
                    let header = match mcap::read::parse_record(OP_CHUNK, &raw.body) {
                        Ok(Record::Chunk { header, .. }) => header,
                        Ok(_) => continue,
                        Err(e) => {
                            stop(
                                &mut batch,
                                &mut report,
                                &mut handle,
                                format!("the log is cut off or damaged: {e}"),
                            );
                            ended = true;
                            break;
                        }
                    };
                    if header.uncompressed_size > MAX_CHUNK_UNCOMPRESSED {
                        let problem = format!(
                            "a chunk claims {} bytes uncompressed, more than the {} MiB cap; reading stopped there",
                            header.uncompressed_size,
                            MAX_CHUNK_UNCOMPRESSED >> 20
                        );
                        stop(&mut batch, &mut report, &mut handle, problem);
                        ended = true;
                        break;
                    }
                    batch.push((header, raw.body));
                    if batch.len() == CHUNK_BATCH && !flush(&mut batch, &mut report, &mut handle) {
                        ended = true;
                        break;
                    }
                }
                op => match mcap::read::parse_record(op, &raw.body) {
                    Ok(other) => {
                        // Records between chunks must come after the chunks before them.
                        if !flush(&mut batch, &mut report, &mut handle) {
                            ended = true;
                            break;
                        }
                        handle(other, &mut report)
                    }
                    Err(e) => {
                        stop(
                            &mut batch,
                            &mut report,
                            &mut handle,
                            format!("the log is cut off or damaged: {e}"),
                        );
                        ended = true;
                        break;
                    }
                },
            }
        }
        if !ended || report.problem.is_none() {
            flush(&mut batch, &mut report, &mut handle);
        }
        if !ended && report.problem.is_none() {
            report.complete = false;
            report.problem = Some("the log ends without its data-end record (cut off)".to_owned());
        }
        Ok(report)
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
