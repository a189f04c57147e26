//! Recovering a truncated or partly corrupt log: every complete chunk, and
//! every complete message of a chunk that was cut off, into a new log with
//! indexes and a summary.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::io::{BufWriter, Read};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::records::Record;

use crate::library_string;
use crate::reader::{MAGIC, OP_CHUNK, OP_DATA_END, OP_FOOTER, OP_MESSAGE_INDEX, TopLevel, chunk_records, decoder};

/// What a recovery kept and what it could not.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RecoverReport {
    /// Messages kept per topic.
    pub kept: BTreeMap<String, u64>,
    /// Messages the input's summary says were there but could not be kept, per
    /// topic (only when the input still has its summary).
    pub lost: BTreeMap<String, u64>,
    /// Log-time span of the kept messages, ns.
    pub kept_span_ns: Option<(i64, i64)>,
    /// Log-time spans of chunks that were lost whole or in part, ns.
    pub lost_spans_ns: Vec<(i64, i64)>,
    /// Messages recovered from a chunk that was cut off.
    pub from_partial_chunk: u64,
    /// What was wrong with the input, in order.
    pub problems: Vec<String>,
    /// The input was already complete and undamaged.
    pub input_was_complete: bool,
}

/// Errors that stop a recovery.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecoverError {
    #[error("cannot read {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("{path} is not an MCAP file (it does not start with the MCAP magic bytes)")]
    NotMcap { path: PathBuf },
    /// The output exists; the command line says how to overwrite it.
    #[error("{path} already exists")]
    Exists { path: PathBuf },
    #[error("writing {path}: {reason}")]
    Write { path: PathBuf, reason: String },
}

struct Recovery<W: std::io::Write + std::io::Seek> {
    writer: mcap::Writer<W>,
    schemas: HashMap<u16, Arc<mcap::Schema<'static>>>,
    channels: HashMap<u16, Arc<mcap::Channel<'static>>>,
    report: RecoverReport,
}

impl<W: std::io::Write + std::io::Seek> Recovery<W> {
    fn handle(&mut self, record: Record<'_>, from_partial: bool) -> Result<(), mcap::McapError> {
        match record {
            Record::Schema { header, data } => {
                let schema = mcap::Schema {
                    id: header.id,
                    name: header.name,
                    encoding: header.encoding,
                    data: Cow::Owned(data.into_owned()),
                };
                self.schemas.insert(header.id, Arc::new(schema));
            }
            Record::Channel(c) => {
                let channel = mcap::Channel {
                    id: c.id,
                    topic: c.topic,
                    schema: self.schemas.get(&c.schema_id).cloned(),
                    message_encoding: c.message_encoding,
                    metadata: c.metadata,
                };
                self.channels.insert(c.id, Arc::new(channel));
            }
            Record::Message { header, data } => {
                let Some(channel) = self.channels.get(&header.channel_id).cloned() else {
                    self.report.problems.push(format!(
                        "a message names channel {} that is never defined; skipped",
                        header.channel_id
                    ));
                    return Ok(());
                };
                let t = header.log_time.min(i64::MAX as u64) as i64;
                self.report.kept_span_ns = Some(self.report.kept_span_ns.map_or((t, t), |(a, b)| (a.min(t), b.max(t))));
                *self.report.kept.entry(channel.topic.clone()).or_default() += 1;
                if from_partial {
                    self.report.from_partial_chunk += 1;
                }
                self.writer.write(&mcap::Message {
                    channel,
                    sequence: header.sequence,
                    log_time: header.log_time,
                    publish_time: header.publish_time,
                    data,
                })?;
            }
            Record::Metadata(m) => self.writer.write_metadata(&m)?,
            Record::Attachment { header, data, .. } => self.writer.attach(&mcap::Attachment {
                log_time: header.log_time,
                create_time: header.create_time,
                name: header.name,
                media_type: header.media_type,
                data,
            })?,
            _ => {}
        }
        Ok(())
    }
}

/// The chunk header of a cut-off chunk record, and its compressed bytes so far.
fn partial_chunk(rest: &[u8]) -> Option<(u64, u64, String, &[u8])> {
    let body = rest.get(9..)?;
    if rest.first() != Some(&OP_CHUNK) {
        return None;
    }
    let u64_at = |o: usize| {
        body.get(o..o + 8)
            .map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0; 8])))
    };
    let start = u64_at(0)?;
    let end = u64_at(8)?;
    let len = body
        .get(28..32)
        .map(|b| u32::from_le_bytes(b.try_into().unwrap_or([0; 4])))? as usize;
    let compression = String::from_utf8_lossy(body.get(32..32 + len)?).into_owned();
    let data = body.get(32 + len + 8..)?;
    Some((start, end, compression, data))
}

/// Decompresses as much of a cut-off chunk as there is.
fn partial_records(compression: &str, data: &[u8]) -> Vec<u8> {
    let mut decoder = match decoder(compression, data) {
        Ok(None) => return data.to_vec(),
        Ok(Some(decoder)) => decoder,
        Err(_) => return Vec::new(),
    };
    let mut out = Vec::new();
    let mut buf = [0u8; 64 * 1024];
    // Read until the data runs out or breaks off: what came out before stands.
    while let Ok(n @ 1..) = decoder.read(&mut buf) {
        out.extend_from_slice(&buf[..n]);
    }
    out
}

/// Recovers `input` into `output`.
pub fn recover(input: &Path, output: &Path, overwrite: bool) -> Result<RecoverReport, RecoverError> {
    let data = std::fs::read(input).map_err(|source| RecoverError::Read {
        path: input.to_owned(),
        source,
    })?;
    if !data.starts_with(MAGIC) {
        return Err(RecoverError::NotMcap { path: input.to_owned() });
    }
    let file = create_output(output, overwrite)?;
    let werr = |e: mcap::McapError| RecoverError::Write {
        path: output.to_owned(),
        reason: e.to_string(),
    };
    let summary = mcap::Summary::read(&data).ok().flatten();
    let mut profile = "ros2".to_owned();
    if let Some(Ok(first)) = TopLevel::new(&data).next()
        && let Ok(Record::Header(h)) = mcap::read::parse_record(first.op, first.body)
    {
        profile = h.profile;
    }
    let writer = mcap::WriteOptions::new()
        .profile(profile)
        .library(format!("{} (recovered)", library_string()))
        .compression(Some(mcap::Compression::Zstd))
        .create(BufWriter::new(file))
        .map_err(werr)?;
    let mut r = Recovery {
        writer,
        schemas: HashMap::new(),
        channels: HashMap::new(),
        report: RecoverReport::default(),
    };
    let ended = r.copy_records(&data).map_err(werr)?;
    if !ended && r.report.problems.is_empty() {
        r.report
            .problems
            .push("the log is cut off: it ends without its data-end record".to_owned());
    }
    r.report.input_was_complete = ended && r.report.problems.is_empty() && data.ends_with(MAGIC);
    if let Some(summary) = &summary {
        r.count_lost(summary);
    }
    r.writer.finish().map_err(werr)?;
    Ok(r.report)
}

/// The recovered log's file: a new one, or `output` emptied with `overwrite`.
fn create_output(output: &Path, overwrite: bool) -> Result<std::fs::File, RecoverError> {
    let mut open = std::fs::OpenOptions::new();
    open.write(true).read(true);
    if overwrite {
        open.create(true).truncate(true);
    } else {
        open.create_new(true);
    }
    open.open(output).map_err(|e| {
        if e.kind() == std::io::ErrorKind::AlreadyExists {
            RecoverError::Exists {
                path: output.to_owned(),
            }
        } else {
            RecoverError::Write {
                path: output.to_owned(),
                reason: e.to_string(),
            }
        }
    })
}

impl<W: std::io::Write + std::io::Seek> Recovery<W> {
    /// Copies every readable record of `data` (the whole log) to the
    /// writer, noting what was damaged; whether the log reached its data end.
    fn copy_records(&mut self, data: &[u8]) -> Result<bool, mcap::McapError> {
        let mut walk = TopLevel::new(data);
        while let Some(raw) = walk.next() {
            let raw = match raw {
                Ok(raw) => raw,
                Err(reason) => {
                    self.report.problems.push(format!("the log is cut off: {reason}"));
                    self.salvage_partial_chunk(walk.rest())?;
                    return Ok(false);
                }
            };
            match raw.op {
                OP_MESSAGE_INDEX => {}
                OP_DATA_END | OP_FOOTER => return Ok(true),
                op => match mcap::read::parse_record(op, raw.body) {
                    Ok(Record::Chunk { header, data }) => self.copy_chunk(&header, &data)?,
                    Ok(other) => self.handle(other, false)?,
                    Err(e) => self
                        .report
                        .problems
                        .push(format!("a record is damaged and was skipped: {e}")),
                },
            }
        }
        Ok(false)
    }

    /// The complete messages of the chunk being written when the log broke off.
    fn salvage_partial_chunk(&mut self, rest: &[u8]) -> Result<(), mcap::McapError> {
        let Some((start, end, compression, compressed)) = partial_chunk(rest) else {
            return Ok(());
        };
        // A writer fills in a chunk's times when it closes it: zeros mean unknown.
        if start > 0 && end >= start {
            self.report.lost_spans_ns.push((start as i64, end as i64));
        }
        let records = partial_records(&compression, compressed);
        for rec in mcap::read::LinearReader::sans_magic(&records) {
            match rec {
                Ok(rec) => self.handle(rec, true)?,
                Err(_) => break,
            }
        }
        Ok(())
    }

    /// One whole chunk's records, up to the first damaged one.
    fn copy_chunk(&mut self, header: &mcap::records::ChunkHeader, data: &[u8]) -> Result<(), mcap::McapError> {
        let span = (header.message_start_time as i64, header.message_end_time as i64);
        match chunk_records(header, data, Vec::new()) {
            Ok(records) => {
                for rec in mcap::read::LinearReader::sans_magic(&records) {
                    match rec {
                        Ok(rec) => self.handle(rec, false)?,
                        Err(e) => {
                            self.report
                                .problems
                                .push(format!("a record inside a chunk is damaged: {e}"));
                            self.report.lost_spans_ns.push(span);
                            break;
                        }
                    }
                }
            }
            Err(reason) => {
                // The record's length was sound, so the walk goes on past it.
                self.report
                    .problems
                    .push(format!("a chunk is damaged and was dropped: {reason}"));
                self.report.lost_spans_ns.push(span);
            }
        }
        Ok(())
    }

    /// The messages the summary counted per channel that were not kept.
    fn count_lost(&mut self, summary: &mcap::Summary) {
        let Some(stats) = &summary.stats else {
            return;
        };
        for (id, n) in &stats.channel_message_counts {
            let topic = summary
                .channels
                .get(id)
                .map_or_else(|| format!("channel {id}"), |c| c.topic.clone());
            let kept = self.report.kept.get(&topic).copied().unwrap_or(0);
            if *n > kept {
                *self.report.lost.entry(topic).or_default() += n - kept;
            }
        }
    }
}
