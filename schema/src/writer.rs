//! Writing logs: MCAP, profile `ros2`, CDR messages with `ros2msg` schemas,
//! zstd chunks closed at least once a second of log time (and on every
//! [`LogWriter::flush`]), so a killed recorder loses at most the last second.
//!
//! Each topic has chunks of its own (format 1.1): the messages of a second
//! are held per channel and written as one chunk per channel. The chunks of a
//! second overlap in time, which MCAP allows, and the summary's chunk indexes
//! say which channel each holds, so a reader that needs two topics of six
//! skips the other chunks without decompressing them.

use std::collections::{BTreeMap, HashMap};
use std::fs::{File, OpenOptions};
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::messages::{CdrError, RosMessage, encode};
use crate::{FORMAT_VERSION, METADATA_NAME, ROBOT_ATTACHMENT, library_string};

/// A named time span of a protocol, seconds from the start of the log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    pub name: String,
    pub start_s: f64,
    pub end_s: f64,
}

/// What the `cannula` metadata record says about a log.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LogMetadata {
    pub format_version: String,
    pub software_version: String,
    /// Protocol name (or file) that drove the recording.
    pub protocol: String,
    pub segments: Vec<Segment>,
    pub seed: Option<u64>,
    /// `sim`, or the devices used (`aurora:/dev/ttyUSB0 encoders:tcp:…`).
    pub source: String,
    /// Robot name from the robot file.
    pub robot: String,
    /// The arm the protocol drives (1-based), when it drives one.
    pub arm: Option<usize>,
    /// Start of the log, ns since the Unix epoch.
    pub start_time_ns: i64,
    /// Anything else, kept as it is.
    pub extra: BTreeMap<String, String>,
}

impl LogMetadata {
    /// As the MCAP metadata map.
    pub fn to_map(&self) -> BTreeMap<String, String> {
        let mut m = self.extra.clone();
        m.insert("format_version".into(), self.format_version.clone());
        m.insert("software_version".into(), self.software_version.clone());
        m.insert("protocol".into(), self.protocol.clone());
        m.insert(
            "segments".into(),
            serde_json::to_string(&self.segments).unwrap_or_else(|_| "[]".into()),
        );
        if let Some(seed) = self.seed {
            m.insert("seed".into(), seed.to_string());
        }
        m.insert("source".into(), self.source.clone());
        m.insert("robot".into(), self.robot.clone());
        if let Some(arm) = self.arm {
            m.insert("arm".into(), arm.to_string());
        }
        m.insert("start_time_ns".into(), self.start_time_ns.to_string());
        m
    }

    /// From the MCAP metadata map; unknown keys go to `extra`.
    pub fn from_map(map: &BTreeMap<String, String>) -> Result<LogMetadata, String> {
        let mut extra = map.clone();
        let mut take = |k: &str| extra.remove(k);
        let format_version = take("format_version").ok_or("no format_version")?;
        let segments = match take("segments") {
            Some(s) => serde_json::from_str(&s).map_err(|e| format!("segments: {e}"))?,
            None => Vec::new(),
        };
        let parse_opt = |v: Option<String>, what: &str| -> Result<Option<u64>, String> {
            v.map(|s| s.parse::<u64>().map_err(|e| format!("{what} `{s}`: {e}")))
                .transpose()
        };
        let software_version = take("software_version").unwrap_or_default();
        let protocol = take("protocol").unwrap_or_default();
        let seed = parse_opt(take("seed"), "seed")?;
        let source = take("source").unwrap_or_default();
        let robot = take("robot").unwrap_or_default();
        let arm = parse_opt(take("arm"), "arm")?.map(|a| a as usize);
        let start_time_ns = match take("start_time_ns") {
            Some(s) => s.parse().map_err(|e| format!("start_time_ns `{s}`: {e}"))?,
            None => 0,
        };
        Ok(LogMetadata {
            format_version,
            software_version,
            protocol,
            segments,
            seed,
            source,
            robot,
            arm,
            start_time_ns,
            extra,
        })
    }
}

/// Errors while writing a log.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum WriteError {
    #[error("{path} already exists (use --force to overwrite it)")]
    Exists { path: PathBuf },
    #[error("cannot create {path}: {source}")]
    Create { path: PathBuf, source: std::io::Error },
    #[error("writing {path}: {source}")]
    Mcap { path: PathBuf, source: mcap::McapError },
    #[error("encoding a {type_name} message: {source}")]
    Encode { type_name: &'static str, source: CdrError },
    #[error("timestamp {ns} ns is before 1970 and cannot go in an MCAP log")]
    NegativeTime { ns: i64 },
}

/// Seconds of log time after which an open chunk is closed.
const CHUNK_SPAN_NS: i64 = 1_000_000_000;

/// A log being written.
pub struct LogWriter {
    inner: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    channels: HashMap<String, u16>,
    sequences: HashMap<u16, u32>,
    chunk_start_ns: Option<i64>,
    /// The messages of the open second, per channel (in channel order).
    pending: BTreeMap<u16, Vec<(mcap::records::MessageHeader, Vec<u8>)>>,
}

impl std::fmt::Debug for LogWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LogWriter")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

impl LogWriter {
    /// Creates a log at `path`. Refuses an existing file unless `overwrite`.
    pub fn create(path: &Path, overwrite: bool) -> Result<LogWriter, WriteError> {
        let mut open = OpenOptions::new();
        open.write(true);
        if overwrite {
            open.create(true).truncate(true);
        } else {
            open.create_new(true);
        }
        let file = open.open(path).map_err(|source| {
            if source.kind() == std::io::ErrorKind::AlreadyExists {
                WriteError::Exists { path: path.to_owned() }
            } else {
                WriteError::Create {
                    path: path.to_owned(),
                    source,
                }
            }
        })?;
        let inner = mcap::WriteOptions::new()
            .profile("ros2")
            .library(library_string())
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(4 * 1024 * 1024))
            // Chunks are small (a second of one topic): zstd's worker threads
            // cost more in hand-offs than they save.
            .compression_threads(0)
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(|source| WriteError::Mcap {
                path: path.to_owned(),
                source,
            })?;
        Ok(LogWriter {
            inner,
            path: path.to_owned(),
            channels: HashMap::new(),
            sequences: HashMap::new(),
            chunk_start_ns: None,
            pending: BTreeMap::new(),
        })
    }

    fn mcap_err(&self) -> impl Fn(mcap::McapError) -> WriteError + use<> {
        let path = self.path.clone();
        move |source| WriteError::Mcap {
            path: path.clone(),
            source,
        }
    }

    /// The channel for `topic` carrying `T`, added on first use.
    fn channel<T: RosMessage>(&mut self, topic: &str) -> Result<u16, WriteError> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let schema = T::schema();
        let err = self.mcap_err();
        let schema_id = self
            .inner
            .add_schema(T::TYPE_NAME, "ros2msg", schema.as_bytes())
            .map_err(&err)?;
        let id = self
            .inner
            .add_channel(schema_id, topic, "cdr", &BTreeMap::new())
            .map_err(err)?;
        self.channels.insert(topic.to_owned(), id);
        Ok(id)
    }

    /// Writes one message. `log_time_ns` is the recorder's receive time;
    /// `publish_time_ns` the source's (device) time where it has one.
    pub fn write<T: RosMessage>(
        &mut self,
        topic: &str,
        log_time_ns: i64,
        publish_time_ns: i64,
        message: &T,
    ) -> Result<(), WriteError> {
        if log_time_ns < 0 || publish_time_ns < 0 {
            return Err(WriteError::NegativeTime {
                ns: log_time_ns.min(publish_time_ns),
            });
        }
        let channel_id = self.channel::<T>(topic)?;
        let data = encode(message).map_err(|source| WriteError::Encode {
            type_name: T::TYPE_NAME,
            source,
        })?;
        self.hold(channel_id, log_time_ns, publish_time_ns, data)
    }

    /// Writes the held messages, one chunk per channel.
    fn write_pending(&mut self) -> Result<(), WriteError> {
        let err = self.mcap_err();
        for (_, messages) in std::mem::take(&mut self.pending) {
            for (header, data) in &messages {
                self.inner.write_to_known_channel(header, data).map_err(&err)?;
            }
            // Closes the chunk (and hands it to the operating system).
            self.inner.flush().map_err(&err)?;
        }
        Ok(())
    }

    /// Writes one message already encoded as CDR (by [`crate::RepeatedNamesEncoder`],
    /// say) on `topic`'s channel for `T`.
    pub fn write_encoded<T: RosMessage>(
        &mut self,
        topic: &str,
        log_time_ns: i64,
        publish_time_ns: i64,
        data: Vec<u8>,
    ) -> Result<(), WriteError> {
        if log_time_ns < 0 || publish_time_ns < 0 {
            return Err(WriteError::NegativeTime {
                ns: log_time_ns.min(publish_time_ns),
            });
        }
        let channel_id = self.channel::<T>(topic)?;
        self.hold(channel_id, log_time_ns, publish_time_ns, data)
    }

    /// Holds an encoded message for its channel's chunk of the open second.
    fn hold(
        &mut self,
        channel_id: u16,
        log_time_ns: i64,
        publish_time_ns: i64,
        data: Vec<u8>,
    ) -> Result<(), WriteError> {
        match self.chunk_start_ns {
            Some(start) if log_time_ns - start >= CHUNK_SPAN_NS => {
                self.write_pending()?;
                self.chunk_start_ns = Some(log_time_ns);
            }
            None => self.chunk_start_ns = Some(log_time_ns),
            Some(_) => {}
        }
        let sequence = self.sequences.entry(channel_id).or_insert(0);
        *sequence = sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: *sequence,
            log_time: log_time_ns as u64,
            publish_time: publish_time_ns as u64,
        };
        self.pending.entry(channel_id).or_default().push((header, data));
        Ok(())
    }

    /// Writes the `cannula` metadata record. The format version is ours,
    /// whatever `meta.format_version` says.
    pub fn write_metadata(&mut self, meta: &LogMetadata) -> Result<(), WriteError> {
        let mut meta = meta.clone();
        meta.format_version = FORMAT_VERSION.to_owned();
        let record = mcap::records::Metadata {
            name: METADATA_NAME.to_owned(),
            metadata: meta.to_map(),
        };
        let err = self.mcap_err();
        self.inner.write_metadata(&record).map_err(err)
    }

    /// Attaches the robot file's text.
    pub fn attach_robot(&mut self, toml_text: &str, log_time_ns: i64) -> Result<(), WriteError> {
        let t = log_time_ns.max(0) as u64;
        let attachment = mcap::Attachment {
            log_time: t,
            create_time: t,
            name: ROBOT_ATTACHMENT.to_owned(),
            media_type: "application/toml".to_owned(),
            data: std::borrow::Cow::Borrowed(toml_text.as_bytes()),
        };
        let err = self.mcap_err();
        self.inner.attach(&attachment).map_err(err)
    }

    /// Closes the open chunk and pushes everything to the operating system.
    pub fn flush(&mut self) -> Result<(), WriteError> {
        self.chunk_start_ns = None;
        self.write_pending()?;
        let err = self.mcap_err();
        self.inner.flush().map_err(err)
    }

    /// Writes the summary, indexes and footer, and syncs the file.
    pub fn finish(mut self) -> Result<(), WriteError> {
        self.write_pending()?;
        let path = self.path.clone();
        let err = |source| WriteError::Mcap {
            path: path.clone(),
            source,
        };
        self.inner.finish().map_err(err)?;
        let buf = self.inner.into_inner();
        let file = buf.into_inner().map_err(|e| WriteError::Create {
            path: path.clone(),
            source: e.into_error(),
        })?;
        file.sync_all().map_err(|source| WriteError::Create { path, source })?;
        Ok(())
    }
}
