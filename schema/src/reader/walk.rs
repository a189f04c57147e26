//! The top-level records of an MCAP file, walked in memory or from the file,
//! and the decoding of one chunk. Every length read from the file is checked
//! against what is left of the file or a cap before anything is allocated.

use std::collections::HashSet;

/// The largest chunk we decompress, bytes. The writer closes chunks at 4 MiB.
pub const MAX_CHUNK_UNCOMPRESSED: u64 = 512 * 1024 * 1024;

pub(crate) const MAGIC: &[u8] = b"\x89MCAP0\r\n";

pub(crate) const OP_HEADER: u8 = 0x01;
pub(crate) const OP_FOOTER: u8 = 0x02;
pub(crate) const OP_MESSAGE: u8 = 0x05;
pub(crate) const OP_CHUNK: u8 = 0x06;
pub(crate) const OP_MESSAGE_INDEX: u8 = 0x07;
pub(crate) const OP_DATA_END: u8 = 0x0F;

/// One top-level record, not yet parsed: its opcode and body (borrowed).
pub(crate) struct RawRecord<'a> {
    /// Where the record starts in the file (its opcode byte).
    pub(crate) offset: u64,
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
        let offset = self.pos as u64;
        self.pos += 9 + len as usize;
        if op == OP_FOOTER || op == OP_DATA_END {
            self.done = true;
        }
        Some(Ok(RawRecord { offset, op, body }))
    }
}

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

/// The largest claimed chunk decompressed in one call into a buffer of the
/// claimed size; larger ones are streamed, so that what a damaged header
/// claims is never allocated up front.
const BULK_MAX: u64 = 16 << 20;

/// The room a chunk's records are decompressed into before any is decoded:
/// the size it claims for the chunks decompressed in one call, a guess
/// bounded by its data (×32) and 64 MiB for streamed ones (the buffer grows
/// past it only with data actually decompressed), none for stored ones
/// (their records are the data itself).
pub(crate) fn records_room(header: &mcap::records::ChunkHeader, data_len: usize) -> usize {
    let claimed = header.uncompressed_size;
    if header.compression.is_empty() {
        0
    } else if header.compression == "zstd" && claimed <= BULK_MAX {
        claimed as usize
    } else {
        (claimed as usize).min(data_len.saturating_mul(32)).min(64 << 20)
    }
}

/// The records of a chunk, decompressed (into `buf`, whose memory is reused)
/// and checked against the chunk's CRC. Memory grows with the data actually
/// decompressed (or, up to 16 MiB, with the size the chunk claims), never
/// with a larger claim.
pub(crate) fn chunk_records<'a>(
    header: &mcap::records::ChunkHeader,
    data: &'a [u8],
    mut buf: Vec<u8>,
) -> Result<std::borrow::Cow<'a, [u8]>, String> {
    buf.clear();
    use std::io::Read;
    let claimed = header.uncompressed_size;
    let bulk = header.compression == "zstd" && claimed <= BULK_MAX;
    let out: std::borrow::Cow<'a, [u8]> = match if bulk {
        Ok(None)
    } else {
        decoder(&header.compression, data)
    }? {
        // Chunks of a sane size go through one zstd context per thread, kept:
        // making a context costs more than decompressing a second of one topic.
        None if bulk => {
            thread_local! {
                static DCTX: std::cell::RefCell<Option<zstd::bulk::Decompressor<'static>>> =
                    const { std::cell::RefCell::new(None) };
            }
            buf.reserve(records_room(header, data.len()));
            DCTX.with(|cell| -> Result<usize, String> {
                let mut cell = cell.borrow_mut();
                if cell.is_none() {
                    *cell = Some(zstd::bulk::Decompressor::new().map_err(|e| format!("zstd: {e}"))?);
                }
                match cell.as_mut() {
                    Some(d) => d.decompress_to_buffer(data, &mut buf).map_err(|e| format!("zstd: {e}")),
                    None => Err("zstd: no context".to_owned()),
                }
            })?;
            std::borrow::Cow::Owned(buf)
        }
        None => std::borrow::Cow::Borrowed(data),
        Some(decoder) => {
            buf.reserve(records_room(header, data.len()));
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

/// Longest top-level record a streamed pass reads into memory; the chunk cap
/// plus room for its header.
pub(super) const MAX_RECORD: u64 = MAX_CHUNK_UNCOMPRESSED + 1024 * 1024;

/// The top-level records of a file, read one at a time, with where each
/// starts. Message index bodies are always skipped (seeked over: no pass uses
/// them), chunk bodies when `skip_chunks` is set or the chunk starts at an
/// offset in `skip`. A skipped body is yielded empty.
pub(super) struct FileTopLevel {
    pub(super) file: std::io::BufReader<std::fs::File>,
    pub(super) pos: u64,
    pub(super) len: u64,
    pub(super) done: bool,
    pub(super) skip_chunks: bool,
    pub(super) skip: HashSet<u64>,
}

impl Iterator for FileTopLevel {
    type Item = Result<(u64, u8, Vec<u8>), String>;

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
        let skipped = op == OP_MESSAGE_INDEX || (op == OP_CHUNK && (self.skip_chunks || self.skip.contains(&start)));
        if skipped {
            // Relative, so a skip inside the buffer costs no system call.
            return Some(match self.file.seek_relative(len as i64) {
                Ok(_) => Ok((start, op, Vec::new())),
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
        // `len` is within the file and the cap: its buffer is made once,
        // whole; a chunk's is a spare one (it goes back once handed on).
        let mut body = if op == OP_CHUNK {
            super::spare::SPARE.take(len as usize)
        } else {
            Vec::with_capacity(len as usize)
        };
        match (&mut self.file).take(len).read_to_end(&mut body) {
            Ok(n) if n as u64 == len => Some(Ok((start, op, body))),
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
