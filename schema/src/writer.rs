//! Writing logs: MCAP, profile `ros2`, CDR messages with `ros2msg` schemas,
//! zstd chunks closed at least once a second of log time (and on every
//! [`LogWriter::flush`]), so a killed recorder loses at most the last second.
//!
//! Each topic has chunks of its own (format 1.1): the messages of a second
//! are held per channel and written as one chunk per channel. The chunks of a
//! second overlap in time, which MCAP allows, and the summary's chunk indexes
//! say which channel each holds, so a reader that needs two topics of six
//! skips the other chunks without decompressing them.
//!
//! Compression and the file are on a thread of their own (`log-writer`),
//! fed a second at a time, so the recording loop does not wait for zstd.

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
    /// The output exists; the command line says how to overwrite it.
    #[error("{path} already exists")]
    Exists { path: PathBuf },
    #[error("cannot create {path}: {source}")]
    Create { path: PathBuf, source: std::io::Error },
    #[error("writing {path}: {source}")]
    Mcap { path: PathBuf, source: mcap::McapError },
    #[error("encoding a {type_name} message: {source}")]
    Encode { type_name: &'static str, source: CdrError },
    #[error("timestamp {ns} ns is before 1970 and cannot go in an MCAP log")]
    NegativeTime { ns: i64 },
    #[error("writing {path}: the writer stopped ({why})")]
    WriterStopped { path: PathBuf, why: &'static str },
}

/// Seconds of log time after which an open chunk is closed.
const CHUNK_SPAN_NS: i64 = 1_000_000_000;

/// Seconds of messages that may wait for the writer thread. The recording
/// loop blocks when the thread falls behind, so memory stays bounded. A
/// recorder killed outright loses the open second and what waits here; on
/// the wall clock nothing waits (a second's messages take the thread about
/// a millisecond), so a bench recording still loses at most the last second.
const QUEUED_SECONDS: usize = 2;

/// One channel's messages of one second: their headers, and their data
/// end to end in one buffer. The writer thread gets a few buffers a second,
/// not a few hundred messages to free (freeing another thread's allocations
/// contends for the allocator's lock: it had doubled `record`'s CPU time).
#[derive(Default)]
struct ChannelSecond {
    headers: Vec<(mcap::records::MessageHeader, usize)>,
    data: Vec<u8>,
}

/// One second of messages, per channel in channel order.
type Second = BTreeMap<u16, ChannelSecond>;

/// What the writer thread is asked to do, in order.
enum Job {
    /// Writes each channel's messages as a chunk of its own.
    Second(Second),
    Channel {
        type_name: &'static str,
        schema: String,
        topic: String,
        reply: std::sync::mpsc::Sender<Result<u16, mcap::McapError>>,
    },
    Metadata(mcap::records::Metadata),
    Attachment(mcap::Attachment<'static>),
    Flush(std::sync::mpsc::Sender<Result<(), mcap::McapError>>),
}

type Inner = mcap::Writer<BufWriter<File>>;

/// Sends `result` back to [`LogWriter::ask`]; false when it is an error,
/// after which the thread stops.
fn answer<T>(reply: &std::sync::mpsc::Sender<Result<T, mcap::McapError>>, result: Result<T, mcap::McapError>) -> bool {
    let ok = result.is_ok();
    let _ = reply.send(result);
    ok
}

/// The writer thread: compression (zstd, the larger part of a twin
/// recording's time) and the file, off the recording loop's thread. Ends
/// at the first error, which `join` returns, or when the log is finished.
fn write_jobs(mut inner: Inner, jobs: std::sync::mpsc::Receiver<Job>) -> Result<Inner, mcap::McapError> {
    for job in jobs {
        match job {
            Job::Second(second) => {
                for (_, messages) in second {
                    let mut start = 0;
                    for (header, end) in &messages.headers {
                        inner.write_to_known_channel(header, &messages.data[start..*end])?;
                        start = *end;
                    }
                    // Closes the chunk (and hands it to the operating system).
                    inner.flush()?;
                }
            }
            Job::Channel {
                type_name,
                schema,
                topic,
                reply,
            } => {
                let id = inner
                    .add_schema(type_name, "ros2msg", schema.as_bytes())
                    .and_then(|schema_id| inner.add_channel(schema_id, &topic, "cdr", &BTreeMap::new()));
                if !answer(&reply, id) {
                    break;
                }
            }
            Job::Metadata(record) => inner.write_metadata(&record)?,
            Job::Attachment(attachment) => inner.attach(&attachment)?,
            Job::Flush(reply) => {
                if !answer(&reply, inner.flush()) {
                    break;
                }
            }
        }
    }
    Ok(inner)
}

/// A log being written. Messages are held per channel for a second of log
/// time, then handed to a thread of its own that compresses and writes them.
pub struct LogWriter {
    jobs: Option<std::sync::mpsc::SyncSender<Job>>,
    thread: Option<std::thread::JoinHandle<Result<Inner, mcap::McapError>>>,
    path: PathBuf,
    channels: HashMap<String, u16>,
    sequences: HashMap<u16, u32>,
    chunk_start_ns: Option<i64>,
    /// The messages of the open second, per channel (in channel order).
    pending: Second,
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
        let (jobs, queue) = std::sync::mpsc::sync_channel(QUEUED_SECONDS);
        let thread = std::thread::Builder::new()
            .name("log-writer".to_owned())
            .spawn(move || write_jobs(inner, queue))
            .map_err(|source| WriteError::Create {
                path: path.to_owned(),
                source,
            })?;
        Ok(LogWriter {
            jobs: Some(jobs),
            thread: Some(thread),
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

    /// Ends the writer thread (after what is queued) and takes back the
    /// `mcap` writer, or the error that ended the thread.
    fn join(&mut self) -> Result<Inner, WriteError> {
        self.jobs = None;
        match self.thread.take().map(std::thread::JoinHandle::join) {
            Some(Ok(Ok(inner))) => Ok(inner),
            Some(Ok(Err(source))) => Err(self.mcap_err()(source)),
            Some(Err(_)) => Err(WriteError::WriterStopped {
                path: self.path.clone(),
                why: "its thread panicked",
            }),
            None => Err(WriteError::WriterStopped {
                path: self.path.clone(),
                why: "an earlier write failed",
            }),
        }
    }

    /// Why the writer thread stopped taking jobs. One that ended without an
    /// error of its own stopped after a failure it already answered.
    fn stopped(&mut self) -> WriteError {
        match self.join() {
            Err(e) => e,
            Ok(_) => WriteError::WriterStopped {
                path: self.path.clone(),
                why: "an earlier write failed",
            },
        }
    }

    /// Sends the job that `make` builds around a reply channel and waits for
    /// the answer. The thread stops after a failed answer; this joins it.
    fn ask<T>(
        &mut self,
        make: impl FnOnce(std::sync::mpsc::Sender<Result<T, mcap::McapError>>) -> Job,
    ) -> Result<T, WriteError> {
        let (reply, answer) = std::sync::mpsc::channel();
        self.send(make(reply))?;
        match answer.recv() {
            Ok(Ok(t)) => Ok(t),
            Ok(Err(source)) => {
                let _ = self.join();
                Err(self.mcap_err()(source))
            }
            Err(_) => Err(self.stopped()),
        }
    }

    /// Hands `job` to the writer thread (waiting while a second is queued).
    fn send(&mut self, job: Job) -> Result<(), WriteError> {
        let sent = match &self.jobs {
            Some(jobs) => jobs.send(job).is_ok(),
            None => false,
        };
        if sent { Ok(()) } else { Err(self.stopped()) }
    }

    /// The channel for `topic` carrying `T`, added on first use.
    fn channel<T: RosMessage>(&mut self, topic: &str) -> Result<u16, WriteError> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let id = self.ask(|reply| Job::Channel {
            type_name: T::TYPE_NAME,
            schema: T::schema(),
            topic: topic.to_owned(),
            reply,
        })?;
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

    /// Hands the held messages to the writer thread, one chunk per channel.
    fn write_pending(&mut self) -> Result<(), WriteError> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let second = std::mem::take(&mut self.pending);
        self.send(Job::Second(second))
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
        let held = self.pending.entry(channel_id).or_default();
        held.data.extend_from_slice(&data);
        held.headers.push((header, held.data.len()));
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
        self.send(Job::Metadata(record))
    }

    /// Attaches the robot file's text.
    pub fn attach_robot(&mut self, toml_text: &str, log_time_ns: i64) -> Result<(), WriteError> {
        let t = log_time_ns.max(0) as u64;
        let attachment = mcap::Attachment {
            log_time: t,
            create_time: t,
            name: ROBOT_ATTACHMENT.to_owned(),
            media_type: "application/toml".to_owned(),
            data: std::borrow::Cow::Owned(toml_text.as_bytes().to_vec()),
        };
        self.send(Job::Attachment(attachment))
    }

    /// Closes the open chunk and pushes everything to the operating system.
    pub fn flush(&mut self) -> Result<(), WriteError> {
        self.chunk_start_ns = None;
        self.write_pending()?;
        self.ask(Job::Flush)
    }

    /// Writes the summary, indexes and footer, and syncs the file.
    pub fn finish(mut self) -> Result<(), WriteError> {
        self.write_pending()?;
        // The thread writes what is queued and returns the writer.
        let mut inner = self.join()?;
        let path = self.path.clone();
        let err = |source| WriteError::Mcap {
            path: path.clone(),
            source,
        };
        inner.finish().map_err(err)?;
        let buf = inner.into_inner();
        let file = buf.into_inner().map_err(|e| WriteError::Create {
            path: path.clone(),
            source: e.into_error(),
        })?;
        file.sync_all().map_err(|source| WriteError::Create { path, source })?;
        Ok(())
    }
}

impl Drop for LogWriter {
    /// A writer dropped unfinished (an error in the recording loop) still
    /// leaves a readable file: the thread writes what was queued, and the
    /// `mcap` writer writes the summary when it is dropped. The open second
    /// is lost, as it was before the thread.
    fn drop(&mut self) {
        let _ = self.join();
    }
}
