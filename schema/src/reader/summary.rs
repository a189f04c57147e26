//! The summary section of a complete log: its statistics, channels and chunk
//! indexes, which say what each chunk holds so a pass can skip the chunks of
//! topics it does not read. Used only when its CRC (if written) matches.

use std::collections::HashMap;

use mcap::records::Record;

use super::{LogReader, MAGIC, MAX_RECORD, OP_FOOTER, Source};

/// What a log's summary says.
#[derive(Debug, Default)]
pub(super) struct Summary {
    /// From the statistics record.
    pub(super) message_count: Option<u64>,
    /// The largest chunk's uncompressed size, bytes, from the chunk indexes.
    pub(super) largest_chunk: u64,
    /// From the statistics record: messages per channel id.
    pub(super) channel_counts: Option<HashMap<u16, u64>>,
    /// Channel id → (topic, schema name, message encoding).
    pub(super) channels: HashMap<u16, (String, String, String)>,
    /// Chunk offset → the channels it holds, and its first and last log times (ns).
    /// Only chunks whose index lists their channels (their message index offsets).
    pub(super) chunks: HashMap<u64, (Vec<u16>, (i64, i64))>,
    /// Metadata records: (name, offset, length of the whole record).
    pub(super) metadata: Vec<(String, u64, u64)>,
    /// Attachments: (name, offset, length of the whole record).
    pub(super) attachments: Vec<(String, u64, u64)>,
    /// The statistics' metadata and attachment counts: when they match the
    /// indexes, the indexes list every one.
    pub(super) counts: Option<(u32, u32)>,
}

impl LogReader {
    /// The last bytes of the log: the footer record and the closing magic.
    pub(super) fn tail(&self) -> Option<Vec<u8>> {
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
    pub(super) fn summary_start(&self) -> Option<u64> {
        *self.summary_start.get_or_init(|| self.read_summary_start())
    }

    fn read_summary_start(&self) -> Option<u64> {
        let t = self.tail()?;
        if !t.ends_with(MAGIC) || t[0] != OP_FOOTER || t[1..9] != 20u64.to_le_bytes() {
            return None;
        }
        Some(u64::from_le_bytes(t[9..17].try_into().ok()?))
    }

    pub(super) fn is_complete(&self) -> bool {
        self.len_bytes() >= 2 * MAGIC.len() && self.summary_start().is_some()
    }

    /// The summary section, parsed (once); `None` for a log without one (cut
    /// off), a damaged one, or one whose CRC does not match.
    pub(super) fn summary(&self) -> Option<&Summary> {
        self.summary.get_or_init(|| self.read_summary()).as_ref()
    }

    /// Messages the summary says the log holds on `topic`; `None` without a
    /// summary or its statistics.
    pub fn expected_messages_on(&self, topic: &str) -> Option<u64> {
        let summary = self.summary()?;
        summary.channel_counts.as_ref().map(|counts| {
            summary
                .channels
                .iter()
                .filter(|(_, (t, ..))| t == topic)
                .map(|(id, _)| counts.get(id).copied().unwrap_or(0))
                .fold(0u64, u64::saturating_add)
        })
    }

    fn read_summary(&self) -> Option<Summary> {
        let start = self.summary_start()?;
        if start == 0 {
            return None;
        }
        let total = self.len_bytes() as u64;
        // The summary CRC covers the summary and the footer up to the CRC itself.
        let crc_at = total.checked_sub(MAGIC.len() as u64 + 4)?;
        let end = total - (9 + 20 + 8);
        if start < MAGIC.len() as u64 || start >= end || end - start > MAX_RECORD {
            return None;
        }
        let covered = match &self.source {
            Source::Bytes(d) => d.get(start as usize..total as usize - MAGIC.len())?.to_vec(),
            Source::File { .. } => {
                use std::io::{Read, Seek, SeekFrom};
                let mut f = std::fs::File::open(&self.path).ok()?;
                f.seek(SeekFrom::Start(start)).ok()?;
                let mut v = Vec::new();
                f.take(total - MAGIC.len() as u64 - start).read_to_end(&mut v).ok()?;
                v
            }
        };
        let crc_pos = (crc_at - start) as usize;
        let written = u32::from_le_bytes(covered.get(crc_pos..crc_pos + 4)?.try_into().ok()?);
        if written != 0 && crc32fast::hash(&covered[..crc_pos]) != written {
            return None;
        }
        if covered.get((end - start) as usize) != Some(&OP_FOOTER) {
            return None;
        }
        let section = &covered[..(end - start) as usize];
        let mut summary = Summary::default();
        let mut schemas: HashMap<u16, String> = HashMap::new();
        let mut at = 0usize;
        while at + 9 <= section.len() {
            let op = section[at];
            let len = usize::try_from(u64::from_le_bytes(section[at + 1..at + 9].try_into().ok()?)).ok()?;
            let body = section.get(at + 9..(at + 9).checked_add(len)?)?;
            match mcap::read::parse_record(op, body) {
                Ok(Record::Statistics(st)) => {
                    summary.message_count = Some(st.message_count);
                    summary.channel_counts = Some(st.channel_message_counts.into_iter().collect());
                    summary.counts = Some((st.metadata_count, st.attachment_count));
                }
                Ok(Record::MetadataIndex(m)) => summary.metadata.push((m.name, m.offset, m.length)),
                Ok(Record::AttachmentIndex(a)) => summary.attachments.push((a.name, a.offset, a.length)),
                Ok(Record::Schema { header, .. }) => {
                    schemas.insert(header.id, header.name);
                }
                Ok(Record::Channel(c)) => {
                    let schema = schemas.get(&c.schema_id).cloned().unwrap_or_default();
                    summary.channels.insert(c.id, (c.topic, schema, c.message_encoding));
                }
                Ok(Record::ChunkIndex(ci)) => {
                    summary.largest_chunk = summary.largest_chunk.max(ci.uncompressed_size);
                    if !ci.message_index_offsets.is_empty() {
                        let times = (
                            ci.message_start_time.min(i64::MAX as u64) as i64,
                            ci.message_end_time.min(i64::MAX as u64) as i64,
                        );
                        summary.chunks.insert(
                            ci.chunk_start_offset,
                            (ci.message_index_offsets.keys().copied().collect(), times),
                        );
                    }
                }
                Ok(_) => {}
                Err(_) => return None,
            }
            at += 9 + len;
        }
        Some(summary)
    }
}
