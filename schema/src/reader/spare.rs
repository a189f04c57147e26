//! Buffers of chunks already handed on, for the next chunks to be read and
//! decompressed into: memory once touched is reused, not faulted in anew for
//! every chunk (a fresh page costs more than decompressing into it), and not
//! given back to the system either (an unmapping is a TLB shootdown on every
//! CPU the process runs on, which a virtual machine pays dearly for). The
//! pool is the process's, so that the next pass (the second of a streamed
//! analysis, the next log of an archive) reuses them too. It keeps a few, of
//! bounded size: at most [`KEEP`] buffers, none under [`KEEP_FROM`] or over
//! [`KEEP_BYTES`], all together at most [`KEEP_TOTAL`].

use std::sync::Mutex;

/// Buffers kept for reuse; [`SPARE`] is the process's.
pub(super) struct Pool(Mutex<Vec<Vec<u8>>>);

pub(super) static SPARE: Pool = Pool(Mutex::new(Vec::new()));
/// A pass has at most three batches in flight (`ahead::QUEUED_BATCHES`),
/// each with its compressed bodies and their decompressed records.
const KEEP: usize = 8;
/// Larger buffers are given back to the system.
pub(super) const KEEP_BYTES: usize = 16 << 20;
/// Smaller buffers are left to the allocator, which keeps freed small blocks
/// for reuse itself; only larger ones are mapped and unmapped (glibc's
/// threshold starts at 128 KiB), which is what the pool saves.
const KEEP_FROM: usize = 128 << 10;
const KEEP_TOTAL: usize = 32 << 20;

impl Pool {
    /// An empty buffer with room for at least `n` bytes: the smallest spare
    /// one that fits, or a new one.
    pub(super) fn take(&self, n: usize) -> Vec<u8> {
        if n < KEEP_FROM {
            return Vec::with_capacity(n);
        }
        let found = self.0.lock().ok().and_then(|mut spare| {
            let best = (0..spare.len())
                .filter(|&i| spare[i].capacity() >= n)
                .min_by_key(|&i| spare[i].capacity())?;
            Some(spare.swap_remove(best))
        });
        match found {
            Some(mut buf) => {
                buf.clear();
                buf
            }
            None => Vec::with_capacity(n),
        }
    }

    /// Keeps `buf` for a later [`Pool::take`], if the pool has room for it;
    /// when it is full, a larger buffer takes the place of its smallest.
    pub(super) fn give(&self, buf: Vec<u8>) {
        let size = buf.capacity();
        if !(KEEP_FROM..=KEEP_BYTES).contains(&size) {
            return;
        }
        let Ok(mut spare) = self.0.lock() else { return };
        let total: usize = spare.iter().map(Vec::capacity).sum();
        if spare.len() < KEEP && total + size <= KEEP_TOTAL {
            spare.push(buf);
            return;
        }
        if let Some(smallest) = (0..spare.len()).min_by_key(|&i| spare[i].capacity())
            && spare[smallest].capacity() < size
            && total - spare[smallest].capacity() + size <= KEEP_TOTAL
        {
            // The smaller one is freed after the lock is let go.
            let old = std::mem::replace(&mut spare[smallest], buf);
            drop(spare);
            drop(old);
        }
    }

    /// A buffer of `n` bytes with every page touched, into the pool.
    // `vec![0; n]` is calloc, whose fresh pages are not touched: the point here.
    #[allow(clippy::slow_vector_initialization)]
    pub(super) fn warm(&self, n: usize) {
        let mut buf = Vec::with_capacity(n);
        buf.resize(n, 0u8);
        self.give(buf);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn capacities(pool: &Pool) -> Vec<usize> {
        pool.0.lock().unwrap().iter().map(Vec::capacity).collect()
    }

    #[test]
    fn the_smallest_buffer_that_fits_is_taken_and_none_too_small() {
        let pool = Pool(Mutex::new(Vec::new()));
        for n in [KEEP_FROM, 1 << 20, 512 << 10] {
            pool.give(Vec::with_capacity(n));
        }
        let b = pool.take(500 << 10);
        assert_eq!(b.capacity(), 512 << 10);
        assert!(b.is_empty());
        // Nothing left holds 2 MiB: a new buffer, and the pool keeps its own.
        assert!(pool.take(2 << 20).capacity() >= 2 << 20);
        assert_eq!(capacities(&pool).len(), 2);
        let mut used = pool.take(KEEP_FROM);
        assert_eq!(used.capacity(), KEEP_FROM, "the smaller of the two left");
        used.extend_from_slice(b"records");
        pool.give(used);
        let again = pool.take(KEEP_FROM);
        assert!(again.is_empty(), "a buffer comes back empty");
        pool.give(again);
        // Small buffers are the allocator's: neither kept nor taken.
        pool.give(Vec::with_capacity(4096));
        assert_eq!(capacities(&pool).len(), 2);
        assert_eq!(pool.take(100).capacity(), 100);
        assert_eq!(capacities(&pool).len(), 2);
    }

    #[test]
    fn the_pool_stays_within_its_bounds() {
        let pool = Pool(Mutex::new(Vec::new()));
        pool.give(Vec::with_capacity(KEEP_BYTES + 1));
        assert!(capacities(&pool).is_empty(), "a buffer over the cap is not kept");
        for _ in 0..2 * KEEP {
            pool.give(Vec::with_capacity(KEEP_FROM));
        }
        assert_eq!(capacities(&pool).len(), KEEP);
        // A larger one replaces the smallest; the count stays.
        pool.give(Vec::with_capacity(1 << 20));
        assert_eq!(capacities(&pool).len(), KEEP);
        assert!(capacities(&pool).iter().any(|&c| c >= 1 << 20));
        assert!(capacities(&pool).iter().sum::<usize>() <= KEEP_TOTAL);
        for _ in 0..KEEP {
            pool.give(Vec::with_capacity(KEEP_BYTES));
        }
        assert!(capacities(&pool).iter().sum::<usize>() <= KEEP_TOTAL);
        assert_eq!(capacities(&pool).iter().filter(|&&c| c == KEEP_BYTES).count(), 1);
    }
}
