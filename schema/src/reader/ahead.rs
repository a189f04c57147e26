//! Chunks decompressed ahead of the pass that hands their records on.
//!
//! Batches of chunks wait in a queue shared by two workers: a decoder thread
//! of its own, and the pass itself whenever the batch it must hand on next
//! is not ready yet. The pass then decompresses the next waiting batch
//! rather than wait, so that a log of a few large chunks (a foreign writer's
//! 1 MiB ones) is decompressed on both CPUs, and batches are still handed on
//! in file order. At most [`QUEUED_BATCHES`] are in flight, which bounds the
//! memory a pass takes. Without a decoder thread (a pass inside a pool that
//! is already busy with other logs) each batch is decompressed as it comes.

use std::borrow::Cow;
use std::collections::{BTreeMap, VecDeque};
use std::sync::mpsc::{Receiver, SyncSender};
use std::sync::{Condvar, Mutex};

use mcap::records::ChunkHeader;

use super::chunk_records;
use super::pin::Pinned;
use super::spare::SPARE;
use super::walk::records_room;

/// Batches in flight: two being decompressed (one on each worker) and one
/// waiting, so that the decoder has the next at hand when it finishes one.
/// More would only take memory: each holds up to a batch's bytes, or one
/// larger chunk.
pub(super) const QUEUED_BATCHES: usize = 3;

/// A chunk waiting in a batch: where it starts, its header, its whole record body.
pub(super) struct Pending<'a> {
    pub(super) offset: u64,
    pub(super) header: ChunkHeader,
    pub(super) body: Cow<'a, [u8]>,
}

/// A batch's chunks, each with its records or why they cannot be read.
pub(super) type Decoded<'a> = Vec<(Pending<'a>, Result<Cow<'a, [u8]>, String>)>;

/// Where decompressed batches go, in file order.
pub(super) trait Sink<'a> {
    fn hand_on(&mut self, decoded: Decoded<'a>);
    /// The decoder thread ended before its batches were done (only a panic
    /// on it can do that; the scope re-raises it).
    fn decoder_stopped(&mut self);
}

/// Decompresses one chunk of a batch, into a spare buffer.
fn decompress<'a>(p: &Pending<'a>) -> Result<Cow<'a, [u8]>, String> {
    // The chunk's data follows its fixed fields (start, end, size, CRC:
    // 28 bytes), the compression string (4 + n) and the data length (8).
    let at = 40 + p.header.compression.len();
    let n = usize::try_from(p.header.compressed_size).unwrap_or(usize::MAX);
    fn data_of(body: &[u8], at: usize, n: usize) -> Result<&[u8], String> {
        body.get(at..at.saturating_add(n))
            .ok_or_else(|| "its data is longer than its record".to_owned())
    }
    // The data is `n` bytes once found; stored records are handed on from
    // the body itself, with no room taken for them.
    let room = || SPARE.take(records_room(&p.header, n));
    match &p.body {
        Cow::Borrowed(body) => chunk_records(&p.header, data_of(body, at, n)?, room()),
        // An owned body's records are copied out if it is stored uncompressed.
        Cow::Owned(body) => chunk_records(&p.header, data_of(body, at, n)?, room()).map(|r| Cow::Owned(r.into_owned())),
    }
}

/// Decompresses a batch.
fn decode_batch(batch: Vec<Pending<'_>>) -> Decoded<'_> {
    batch
        .into_iter()
        .map(|p| {
            let records = decompress(&p);
            (p, records)
        })
        .collect()
}

/// Batches waiting for a worker, each with its place in file order.
#[derive(Default)]
struct Queue<'a> {
    waiting: Mutex<Waiting<'a>>,
    /// Signalled when a batch is queued or the queue closes.
    changed: Condvar,
    /// The decoder runs where it was pinned.
    started: std::sync::atomic::AtomicBool,
}

#[derive(Default)]
struct Waiting<'a> {
    batches: VecDeque<(u64, Vec<Pending<'a>>)>,
    closed: bool,
}

impl<'a> Queue<'a> {
    fn put(&self, seq: u64, batch: Vec<Pending<'a>>) {
        if let Ok(mut w) = self.waiting.lock() {
            w.batches.push_back((seq, batch));
        }
        self.changed.notify_one();
    }

    /// The oldest waiting batch, without waiting for one.
    fn try_take(&self) -> Option<(u64, Vec<Pending<'a>>)> {
        self.waiting.lock().ok()?.batches.pop_front()
    }

    /// The oldest waiting batch, waiting for one; `None` once closed.
    fn take(&self) -> Option<(u64, Vec<Pending<'a>>)> {
        let mut w = self.waiting.lock().ok()?;
        loop {
            if let Some(b) = w.batches.pop_front() {
                return Some(b);
            }
            if w.closed {
                return None;
            }
            w = self.changed.wait(w).ok()?;
        }
    }

    /// No more batches: what still waits is dropped, and the decoder ends.
    fn close(&self) {
        let left = self.waiting.lock().map(|mut w| {
            w.closed = true;
            std::mem::take(&mut w.batches)
        });
        self.changed.notify_all();
        drop(left);
    }
}

/// The pass's side of the queue.
pub(super) struct Ahead<'q, 'a> {
    /// Shared with the decoder thread; `None` when there is none.
    queue: Option<&'q Queue<'a>>,
    done: Receiver<(u64, Decoded<'a>)>,
    /// Batches decompressed out of turn: by the pass, or received while it
    /// waited for an older one.
    early: BTreeMap<u64, Decoded<'a>>,
    /// The place of the next batch queued, and of the next handed on.
    next_in: u64,
    next_out: u64,
    /// The size of a buffer to warm before the pass first waits, if any.
    warm: Option<usize>,
}

impl<'a> Ahead<'_, 'a> {
    /// Queues `batch`, once the batches before it leave room for it (the
    /// oldest are handed on first, so that their buffers are reused).
    pub(super) fn push(&mut self, sink: &mut impl Sink<'a>, batch: Vec<Pending<'a>>) {
        if batch.is_empty() {
            return;
        }
        self.settle(sink, QUEUED_BATCHES - 1);
        match self.queue {
            Some(queue) => {
                queue.put(self.next_in, batch);
                self.next_in += 1;
            }
            None => sink.hand_on(decode_batch(batch)),
        }
    }

    /// Hands on the oldest batches, in order, until at most `keep` are in
    /// flight; while the oldest is not ready, the pass decompresses the next
    /// waiting one itself, and only waits when none is left to take.
    pub(super) fn settle(&mut self, sink: &mut impl Sink<'a>, keep: usize) {
        while self.next_in - self.next_out > keep as u64 {
            while let Ok((seq, decoded)) = self.done.try_recv() {
                self.early.insert(seq, decoded);
            }
            if let Some(decoded) = self.early.remove(&self.next_out) {
                self.next_out += 1;
                sink.hand_on(decoded);
                continue;
            }
            if let Some((seq, batch)) = self.queue.and_then(Queue::try_take) {
                self.early.insert(seq, decode_batch(batch));
                continue;
            }
            // The oldest is on the decoder, and nothing else waits.
            if let Some(n) = self.warm.take() {
                SPARE.warm(n);
            }
            match self.done.recv() {
                Ok((seq, decoded)) => {
                    self.early.insert(seq, decoded);
                }
                Err(_) => {
                    sink.decoder_stopped();
                    self.early.clear();
                    self.next_out = self.next_in;
                }
            }
        }
    }
}

impl Drop for Ahead<'_, '_> {
    fn drop(&mut self) {
        if let Some(queue) = self.queue {
            queue.close();
        }
    }
}

/// Runs `walk` with a decoder thread beside it, on another CPU than the
/// pass's if `pinned` says which; without `pinned`, or if the thread cannot
/// be made, with none. `warm` is the size of the buffers the first
/// decompressions want, faulted in while each worker would otherwise wait.
pub(super) fn with_decoder<'a, R>(
    pinned: Option<&Pinned>,
    warm: Option<usize>,
    walk: impl FnOnce(&mut Ahead<'_, 'a>) -> R,
) -> R {
    let queue = Queue::default();
    std::thread::scope(|scope| {
        let (finished, done) = std::sync::mpsc::sync_channel(QUEUED_BATCHES);
        let spawned = pinned.is_some_and(|pinned| {
            let queue = &queue;
            let spawned = std::thread::Builder::new()
                .name("chunk-decoder".to_owned())
                .spawn_scoped(scope, move || decode_until_closed(pinned, queue, warm, finished))
                .is_ok();
            // A new thread starts on its parent's CPU (see `pin`), where it
            // would wait for the pass to block before it could move to its
            // own: this CPU is given up until it has moved (a few times at
            // most: on a CPU of its own it needs none).
            for _ in 0..8 {
                if !spawned || queue.started.load(std::sync::atomic::Ordering::Acquire) {
                    break;
                }
                std::thread::yield_now();
            }
            spawned
        });
        let mut ahead = Ahead {
            queue: spawned.then_some(&queue),
            done,
            early: BTreeMap::new(),
            next_in: 0,
            next_out: 0,
            warm: warm.filter(|_| spawned),
        };
        walk(&mut ahead)
        // `ahead` is dropped here, which closes the queue: the decoder ends
        // and the scope joins it.
    })
}

/// The decoder thread: the oldest waiting batch, decompressed, until the queue closes.
fn decode_until_closed<'a>(
    pinned: &Pinned,
    queue: &Queue<'a>,
    warm: Option<usize>,
    finished: SyncSender<(u64, Decoded<'a>)>,
) {
    pinned.keep_off();
    queue.started.store(true, std::sync::atomic::Ordering::Release);
    // The first batch's buffer, while the pass reads its chunk.
    if let Some(n) = warm {
        SPARE.warm(n);
    }
    while let Some((seq, batch)) = queue.take() {
        if finished.send((seq, decode_batch(batch))).is_err() {
            break;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A zstd chunk whose records are `records`, as a chunk record's body.
    fn chunk(offset: u64, records: &[u8]) -> Pending<'static> {
        let data = zstd::encode_all(records, 3).unwrap();
        let header = ChunkHeader {
            message_start_time: offset,
            message_end_time: offset,
            uncompressed_size: records.len() as u64,
            uncompressed_crc: crc32fast::hash(records),
            compression: "zstd".to_owned(),
            compressed_size: data.len() as u64,
        };
        // Start, end, size, CRC (28 bytes), the compression string (4 + 4), the data length (8).
        let mut body = vec![0u8; 28 + 8 + 8];
        body.extend_from_slice(&data);
        Pending {
            offset,
            header,
            body: Cow::Owned(body),
        }
    }

    #[derive(Default)]
    struct Seen(Vec<(u64, Vec<u8>)>, bool);

    impl<'a> Sink<'a> for Seen {
        fn hand_on(&mut self, decoded: Decoded<'a>) {
            for (p, records) in decoded {
                self.0.push((p.offset, records.unwrap().into_owned()));
            }
        }
        fn decoder_stopped(&mut self) {
            self.1 = true;
        }
    }

    fn records_of(i: u64) -> Vec<u8> {
        (0..50_000u64).flat_map(|k| (k * 7 + i).to_le_bytes()).collect()
    }

    /// With no thread taking from the queue, the pass decompresses every
    /// batch itself: nothing waits forever, and all come out in order.
    #[test]
    fn the_pass_takes_every_batch_the_decoder_does_not_and_keeps_their_order() {
        let queue = Queue::default();
        // Kept, so that the pass never sees the decoder as stopped.
        let (_finished, done) = std::sync::mpsc::sync_channel(QUEUED_BATCHES);
        let mut ahead = Ahead {
            queue: Some(&queue),
            done,
            early: BTreeMap::new(),
            next_in: 0,
            next_out: 0,
            warm: None,
        };
        let mut seen = Seen::default();
        for i in 0..10 {
            ahead.push(&mut seen, vec![chunk(i, &records_of(i))]);
        }
        ahead.settle(&mut seen, 0);
        let offsets: Vec<u64> = seen.0.iter().map(|(o, _)| *o).collect();
        assert_eq!(offsets, (0..10).collect::<Vec<_>>());
        for (i, records) in &seen.0 {
            assert_eq!(records, &records_of(*i), "chunk {i}");
        }
        assert!(!seen.1);
    }

    /// With a decoder thread beside it, both take batches, and they come out
    /// in order: run many times, so that the two interleave differently.
    #[test]
    fn batches_come_out_in_order_whoever_decompresses_them() {
        let batches: Vec<Vec<u8>> = (0..12).map(records_of).collect();
        for _ in 0..20 {
            let pinned = Pinned::here();
            // Where no second CPU is allowed, a thread unpinned does the same work.
            let any = std::thread::available_parallelism().map_or(1, |n| n.get()) > 1;
            let seen = with_decoder(pinned.as_ref(), None, |ahead| {
                let mut seen = Seen::default();
                for (i, records) in batches.iter().enumerate() {
                    ahead.push(&mut seen, vec![chunk(i as u64, records)]);
                }
                ahead.settle(&mut seen, 0);
                seen
            });
            drop(pinned);
            assert!(!seen.1);
            let offsets: Vec<u64> = seen.0.iter().map(|(o, _)| *o).collect();
            assert_eq!(
                offsets,
                (0..12).collect::<Vec<_>>(),
                "on {} CPUs",
                if any { "several" } else { "one" }
            );
            for (i, records) in &seen.0 {
                assert_eq!(records, &batches[*i as usize]);
            }
        }
    }

    /// A pass that ends early (its walk panics) closes the queue: the
    /// decoder ends, and the panic reaches the caller instead of a hang.
    #[test]
    fn a_walk_that_panics_does_not_leave_the_decoder_waiting() {
        let pinned = Pinned::here();
        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            with_decoder(pinned.as_ref(), None, |ahead| {
                let mut seen = Seen::default();
                ahead.push(&mut seen, vec![chunk(0, &records_of(0))]);
                panic!("the walk stops");
            })
        }));
        assert!(result.is_err());
    }
}
