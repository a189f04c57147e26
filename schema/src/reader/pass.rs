//! One pass over a log's messages, in file order. Chunks are decompressed in
//! batches ahead of the one whose records are being handed on (see `ahead`:
//! on a decoder thread, and on the pass's own whenever it would wait), and
//! handed on in order. A damaged chunk (or
//! record) whose length field is intact costs that chunk only: it is named in
//! the report with its time range, and the pass goes on after it. A pass that
//! asks for some topics only skips, unread, the chunks the summary says hold
//! none of them.

use std::borrow::Cow;
use std::collections::{HashMap, HashSet};

use mcap::records::Record;

use super::ahead::{Ahead, Decoded, Pending, Sink, with_decoder};
use super::pin::Pinned;
use super::spare::{KEEP_BYTES, SPARE};
use super::summary::Summary;
use super::{
    DamagedChunk, LogReader, MAX_CHUNK_UNCOMPRESSED, OP_CHUNK, OP_DATA_END, OP_FOOTER, OP_MESSAGE, OP_MESSAGE_INDEX,
    RawMessage, ReadError, ReadReport,
};

/// Chunks decompressed as one batch: at most this many, and at most
/// [`BATCH_BYTES`] of them uncompressed, which bounds the memory a read takes.
/// Small chunks (a second of one topic) go in large batches, so the decoder
/// is woken once per batch, not once per few chunks.
const CHUNK_BATCH: usize = 256;
/// The uncompressed bytes a batch may claim (a chunk larger than this is a batch alone).
const BATCH_BYTES: u64 = 1 << 20;
struct ChannelEntry {
    topic: String,
    schema_name: String,
    encoding: String,
    /// The caller asked for this channel's messages.
    wanted: bool,
}

/// What a pass keeps while it walks: the channels, the summary, the report.
struct Pass<'s, F> {
    schemas: HashMap<u16, String>,
    channels: super::ChannelMap<ChannelEntry>,
    summary: &'s Summary,
    wanted: &'s dyn Fn(&str, &str) -> bool,
    report: ReadReport,
    f: F,
}

impl<F: FnMut(RawMessage<'_>)> Pass<'_, F> {
    fn handle(&mut self, record: Record<'_>) {
        match record {
            Record::Schema { header, .. } => {
                self.schemas.insert(header.id, header.name);
            }
            Record::Channel(c) => {
                let schema_name = self.schemas.get(&c.schema_id).cloned().unwrap_or_default();
                self.report.topics.insert(c.topic.clone(), schema_name.clone());
                let wanted = (self.wanted)(&c.topic, &schema_name);
                self.channels.insert(
                    c.id,
                    ChannelEntry {
                        topic: c.topic,
                        schema_name,
                        encoding: c.message_encoding,
                        wanted,
                    },
                );
            }
            Record::Message { header, data } => {
                self.message(header.channel_id, header.log_time, header.publish_time, &data)
            }
            _ => {}
        }
    }

    fn message(&mut self, channel_id: u16, log_time: u64, publish_time: u64, data: &[u8]) {
        match self.channels.get(&channel_id) {
            Some(ch) if ch.wanted => {
                let log_time_ns = clamp(log_time);
                (self.f)(RawMessage {
                    channel_id,
                    topic: &ch.topic,
                    schema_name: &ch.schema_name,
                    encoding: &ch.encoding,
                    log_time_ns,
                    publish_time_ns: clamp(publish_time),
                    data,
                });
                let report = &mut self.report;
                report.messages += 1;
                report.last_log_time_ns = Some(report.last_log_time_ns.map_or(log_time_ns, |t| t.max(log_time_ns)));
            }
            Some(_) => {}
            None => self.report.orphan_messages += 1,
        }
    }

    /// Hands on the records of a decompressed chunk. Message records (nearly
    /// all of them) are read here, the others by `mcap`'s parser. Stops at the
    /// first record that does not parse and says why.
    fn chunk(&mut self, records: &[u8]) -> Result<(), String> {
        let mut at = 0usize;
        while at < records.len() {
            let Some(head) = records.get(at..at + 9) else {
                return Err(format!("a record header is cut off at byte {at}"));
            };
            let op = head[0];
            let mut len = [0u8; 8];
            len.copy_from_slice(&head[1..9]);
            let len = u64::from_le_bytes(len);
            let body = usize::try_from(len)
                .ok()
                .and_then(|n| records.get(at + 9..(at + 9).checked_add(n)?))
                .ok_or_else(|| format!("a record at byte {at} claims {len} bytes, past the chunk's end"))?;
            if op == OP_MESSAGE {
                // channel id (2), sequence (4), log time (8), publish time (8), data.
                if body.len() < 22 {
                    return Err(format!("a message record at byte {at} has {} bytes", body.len()));
                }
                let u64_at = |i: usize| {
                    let mut b = [0u8; 8];
                    b.copy_from_slice(&body[i..i + 8]);
                    u64::from_le_bytes(b)
                };
                let channel_id = u16::from_le_bytes([body[0], body[1]]);
                self.message(channel_id, u64_at(6), u64_at(14), &body[22..]);
            } else {
                let record = mcap::read::parse_record(op, body).map_err(|e| e.to_string())?;
                self.handle(record);
            }
            at += 9 + body.len();
        }
        Ok(())
    }

    /// Notes a chunk that could not be read; `header_times` are what its own
    /// header claims, used when the summary does not know it.
    fn damaged(&mut self, offset: u64, header_times: Option<(i64, i64)>, reason: String) {
        let known = self.summary.chunks.get(&offset);
        let topics = known
            .map(|(ids, _)| {
                let mut t: Vec<String> = ids
                    .iter()
                    .filter_map(|id| self.summary.channels.get(id).map(|(topic, ..)| topic.clone()))
                    .collect();
                t.sort();
                t.dedup();
                t
            })
            .unwrap_or_default();
        self.report.damaged.push(DamagedChunk {
            offset,
            log_time_ns: known.map(|(_, times)| *times).or(header_times),
            topics,
            reason,
        });
        self.report.complete = false;
    }
}

impl<'a, F: FnMut(RawMessage<'_>)> Sink<'a> for Pass<'_, F> {
    /// Hands on the records of a decompressed batch, in file order, and
    /// gives their buffers back to be reused.
    fn hand_on(&mut self, decoded: Decoded<'a>) {
        for (p, records) in decoded {
            let times = Some((clamp(p.header.message_start_time), clamp(p.header.message_end_time)));
            match records {
                Ok(records) => {
                    match self.chunk(&records) {
                        Ok(()) => self.report.chunks += 1,
                        // Only reachable for chunks written without a CRC: what came
                        // before the bad record was handed on.
                        Err(e) => self.damaged(p.offset, times, format!("a record inside it cannot be read: {e}")),
                    }
                    if let Cow::Owned(buf) = records {
                        SPARE.give(buf);
                    }
                }
                Err(reason) => self.damaged(p.offset, times, reason),
            }
            if let Cow::Owned(body) = p.body {
                SPARE.give(body);
            }
        }
    }

    fn decoder_stopped(&mut self) {
        self.report.problem = Some("the chunk decoder stopped".to_owned());
    }
}

/// Chunks this large (uncompressed) or larger have buffers warmed for them:
/// faulted in while the threads would otherwise wait (the decoder for its
/// first batch, the pass when nothing is left for it to decompress), not
/// during a decompression that the pass is waiting for.
const WARM_FROM: u64 = 256 << 10;

/// Walks the top-level records, batching chunks for the decoder and handing
/// their records on in file order; true if it reached the data's end.
fn walk<'a, F: FnMut(RawMessage<'_>)>(
    pass: &mut Pass<'_, F>,
    ahead: &mut Ahead<'_, 'a>,
    records: super::Records<'a>,
    skip: &HashSet<u64>,
) -> bool {
    let mut batch = Batch::default();
    for record in records {
        let raw = match record {
            Ok(r) => r,
            Err(reason) => {
                pass.report.problem = Some(format!("the log is cut off or damaged: {reason}"));
                ahead.push(pass, batch.take());
                return true;
            }
        };
        match raw.op {
            OP_MESSAGE_INDEX => {}
            OP_DATA_END | OP_FOOTER => {
                ahead.push(pass, batch.take());
                return true;
            }
            OP_CHUNK if skip.contains(&raw.offset) => pass.report.unread_chunks += 1,
            OP_CHUNK => match mcap::read::parse_record(OP_CHUNK, &raw.body) {
                Ok(Record::Chunk { header, .. }) if header.uncompressed_size > MAX_CHUNK_UNCOMPRESSED => {
                    let times = (clamp(header.message_start_time), clamp(header.message_end_time));
                    let reason = format!(
                        "it claims {} bytes uncompressed, more than the {} MiB cap",
                        header.uncompressed_size,
                        MAX_CHUNK_UNCOMPRESSED >> 20
                    );
                    // Named in file order, after the chunks before it.
                    ahead.push(pass, batch.take());
                    ahead.settle(pass, 0);
                    pass.damaged(raw.offset, Some(times), reason);
                }
                Ok(Record::Chunk { header, .. }) => {
                    if !batch.chunks.is_empty() && batch.bytes + header.uncompressed_size > BATCH_BYTES {
                        ahead.push(pass, batch.take());
                    }
                    batch.bytes += header.uncompressed_size;
                    batch.chunks.push(Pending {
                        offset: raw.offset,
                        header,
                        body: raw.body,
                    });
                    // A full batch goes at once: waiting for the next chunk's
                    // header would delay its decompression by a read.
                    if batch.chunks.len() == CHUNK_BATCH || batch.bytes >= BATCH_BYTES {
                        ahead.push(pass, batch.take());
                    }
                }
                Ok(_) => {}
                Err(e) => {
                    ahead.push(pass, batch.take());
                    ahead.settle(pass, 0);
                    pass.damaged(raw.offset, None, format!("its header cannot be read: {e}"));
                }
            },
            op => match mcap::read::parse_record(op, &raw.body) {
                Ok(other) => {
                    // Records between chunks must come after the chunks before them.
                    ahead.push(pass, batch.take());
                    ahead.settle(pass, 0);
                    pass.handle(other);
                }
                Err(e) => pass.damaged(
                    raw.offset,
                    None,
                    format!("a record (opcode 0x{op:02x}) there cannot be read: {e}"),
                ),
            },
        }
    }
    ahead.push(pass, batch.take());
    false
}

/// The chunks gathered for the next batch, and their uncompressed bytes.
#[derive(Default)]
struct Batch<'a> {
    chunks: Vec<Pending<'a>>,
    bytes: u64,
}

impl<'a> Batch<'a> {
    /// The chunks, leaving the batch empty.
    fn take(&mut self) -> Vec<Pending<'a>> {
        self.bytes = 0;
        std::mem::take(&mut self.chunks)
    }
}

fn clamp(t: u64) -> i64 {
    t.min(i64::MAX as u64) as i64
}

impl LogReader {
    /// Calls `f` for every message, in file order. A damaged chunk is skipped
    /// and named in the report; the pass stops early, without error, only
    /// where the file's records can no longer be walked (cut off, or a damaged
    /// length), and says so in the report.
    pub fn for_each_message(&self, f: impl FnMut(RawMessage<'_>)) -> Result<ReadReport, ReadError> {
        self.for_each_message_of(&|_, _| true, f)
    }

    /// As [`LogReader::for_each_message`], for the messages of the channels
    /// `wanted(topic, schema_name)` accepts. Chunks the summary says hold only
    /// other channels are not read at all (a log written by cannula keeps each
    /// topic in chunks of its own); the rest are read and filtered.
    pub fn for_each_message_of(
        &self,
        wanted: &dyn Fn(&str, &str) -> bool,
        f: impl FnMut(RawMessage<'_>),
    ) -> Result<ReadReport, ReadError> {
        let complete = self.is_complete();
        let no_summary = Summary::default();
        let summary = if complete { self.summary() } else { None }.unwrap_or(&no_summary);
        // A chunk is skipped only if every channel it holds is known and unwanted.
        let skip: HashSet<u64> = summary
            .chunks
            .iter()
            .filter(|(_, (ids, _))| {
                ids.iter()
                    .all(|id| summary.channels.get(id).is_some_and(|(t, s, _)| !wanted(t, s)))
            })
            .map(|(offset, _)| *offset)
            .collect();
        // The summary's channels are known from the start: a channel's record
        // may sit in a chunk that is skipped (unwanted, or damaged).
        let channels = summary
            .channels
            .iter()
            .map(|(id, (topic, schema_name, encoding))| {
                let entry = ChannelEntry {
                    topic: topic.clone(),
                    schema_name: schema_name.clone(),
                    encoding: encoding.clone(),
                    wanted: wanted(topic, schema_name),
                };
                (*id, entry)
            })
            .collect();
        let mut pass = Pass {
            schemas: HashMap::new(),
            channels,
            summary,
            wanted,
            report: ReadReport {
                complete,
                expected_messages: summary.message_count,
                topics: summary
                    .channels
                    .values()
                    .map(|(t, s, _)| (t.clone(), s.clone()))
                    .collect(),
                ..Default::default()
            },
            f,
        };
        let records = self.records(false, skip.clone())?;
        // A decoder thread decompresses ahead while this one hands records on;
        // not in a pool's worker (the pool is busy with other logs then), nor
        // where there is no other CPU for it.
        let pinned = if rayon::current_thread_index().is_none() {
            Pinned::here()
        } else {
            None
        };
        let warm = (summary.largest_chunk >= WARM_FROM).then(|| summary.largest_chunk.min(KEEP_BYTES as u64) as usize);
        let ended = with_decoder(pinned.as_ref(), warm, |ahead| {
            let ended = walk(&mut pass, ahead, records, &skip);
            ahead.settle(&mut pass, 0);
            ended
        });
        drop(pinned);
        let mut report = pass.report;
        report.damaged.sort_by_key(|d| d.offset);
        if report.problem.is_some() {
            report.complete = false;
        } else if !ended {
            report.complete = false;
            report.problem = Some("the log ends without its data-end record (cut off)".to_owned());
        }
        Ok(report)
    }
}
