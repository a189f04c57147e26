//! A pass over a log's samples split into consecutive parts, one per core:
//! what one log's analysis does with the core its reading no longer needs.
//! Both passes write where the one-thread pass would: straight into the
//! output, made once, or a block at a time into the caller's hands, so that
//! a part costs no copy and no memory of its own (fresh memory is paid for
//! in page faults, which cost as much as the arithmetic here).

use std::ops::Range;

use rayon::prelude::*;

/// Samples per part below which a pass stays on one thread (a part's
/// handover costs tens of microseconds; a sample's pose about 0.2).
const SAMPLES_PER_PART: usize = 8192;

/// Samples each part of [`each_in_order`] makes in one round: a round's
/// handover costs tens of microseconds, and what the parts hold (a few
/// hundred bytes a sample, in two rounds' buffers: the one being taken and
/// the one being made) stays within a megabyte or two.
const SAMPLES_HELD_PER_PART: usize = 2048;

/// How many parts a pass over `n` samples takes: one per thread of rayon's
/// pool, at most one per [`SAMPLES_PER_PART`] samples, and at least one. A
/// pass too short for two parts does not ask rayon: asking starts its pool
/// (a thread per core, and the cgroup's CPU quota read from /sys), which a
/// short log's `errors` would pay for nothing.
fn parts(n: usize) -> usize {
    match n / SAMPLES_PER_PART {
        0 | 1 => 1,
        most => rayon::current_num_threads().min(most).max(1),
    }
}

/// `range` cut into `parts` consecutive ranges of nearly equal length.
fn cut(range: Range<usize>, parts: usize) -> impl Iterator<Item = Range<usize>> {
    let (start, len) = (range.start, range.len());
    (0..parts).map(move |p| start + p * len / parts..start + (p + 1) * len / parts)
}

/// `make(state, k, row)` for every `k` in `0..rows.len() / width`, collected
/// in order: each part writes its values straight into the vector returned
/// and its rows into its slice of `rows` (`width` values a row, `width` > 0),
/// and keeps a `state` of its own from `init()` (a walk's position, say).
/// No value is written twice: a vector filled with placeholders first would
/// take its page faults on the calling thread alone, before the parts start.
pub(crate) fn collect_with_rows<T: Send, S>(
    rows: &mut [f64],
    width: usize,
    init: impl Fn() -> S + Sync + Send,
    make: impl Fn(&mut S, usize, &mut [f64]) -> T + Sync + Send,
) -> Vec<T> {
    debug_assert!(width > 0 && rows.len().is_multiple_of(width), "rows of {width}");
    let n = rows.len() / width;
    let parts = parts(n);
    if parts == 1 {
        let mut state = init();
        return rows
            .chunks_exact_mut(width)
            .enumerate()
            .map(|(k, row)| make(&mut state, k, row))
            .collect();
    }
    let mut out = Vec::new();
    rows.par_chunks_exact_mut(width)
        .enumerate()
        // Not rounded up: an odd count's halves would fall below it, and the
        // pass would stay on one thread.
        .with_min_len(n / parts)
        .map_init(init, |state, (k, row)| make(state, k, row))
        .collect_into_vec(&mut out);
    out
}

/// `make(k)` for every `k` in `0..n`, computed in parts, and handed to
/// `take(k, made)` in the order of `k` on the calling thread: a pass whose
/// sums must come out as one thread's, with its costly part on every core.
/// The parts make [`SAMPLES_HELD_PER_PART`] samples each a round, into
/// buffers kept from round to round, and make the next round on rayon's pool
/// while the calling thread takes this one. On one part (a short log, or one
/// thread) each sample is made and taken in turn, nothing held.
pub(crate) fn each_in_order<T: Send>(n: usize, make: impl Fn(usize) -> T + Sync, mut take: impl FnMut(usize, T)) {
    let parts = parts(n);
    if parts == 1 {
        return (0..n).for_each(|k| take(k, make(k)));
    }
    let round = parts * SAMPLES_HELD_PER_PART;
    let make_round = |held: &mut Vec<Vec<T>>, start: usize| {
        held.par_iter_mut()
            .zip(cut(start..(start + round).min(n), parts).collect::<Vec<_>>())
            .for_each(|(made, range)| {
                made.clear();
                made.extend(range.map(&make));
            });
    };
    let held = || (0..parts).map(|_| Vec::new()).collect::<Vec<Vec<T>>>();
    let (mut ready, mut next) = (held(), held());
    make_round(&mut ready, 0);
    let mut start = 0;
    while start < n {
        let end = (start + round).min(n);
        rayon::in_place_scope(|scope| {
            if end < n {
                scope.spawn(|_| make_round(&mut next, end));
            }
            for (k, t) in (start..end).zip(ready.iter_mut().flat_map(|made| made.drain(..))) {
                take(k, t);
            }
        });
        std::mem::swap(&mut ready, &mut next);
        start = end;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SIZES: [usize; 6] = [
        0,
        1,
        SAMPLES_PER_PART - 1,
        2 * SAMPLES_PER_PART,
        5 * SAMPLES_PER_PART + 3,
        7 * SAMPLES_HELD_PER_PART + 1,
    ];

    #[test]
    fn the_parts_cover_every_sample_once_in_order() {
        for n in SIZES {
            for range in [0..n, 5..5 + n] {
                let pieces: Vec<Range<usize>> = cut(range.clone(), parts(n)).collect();
                let covered: Vec<usize> = pieces.iter().flat_map(|r| r.clone()).collect();
                assert_eq!(covered, range.clone().collect::<Vec<_>>(), "{range:?}");
                assert!(pieces.iter().all(|r| !r.is_empty() || n == 0), "{pieces:?}");
            }
        }
    }

    #[test]
    fn collected_values_and_rows_are_the_one_thread_pass() {
        for n in SIZES {
            for width in [1, 3] {
                let mut rows = vec![f64::NAN; n * width];
                // Each part's state counts what it made: a part starts from zero.
                let made = collect_with_rows(
                    &mut rows,
                    width,
                    || 0usize,
                    |count, k, row| {
                        *count += 1;
                        row.fill(k as f64);
                        (k, *count)
                    },
                );
                assert_eq!(made.iter().map(|m| m.0).collect::<Vec<_>>(), (0..n).collect::<Vec<_>>());
                let expected: Vec<f64> = (0..n).flat_map(|k| std::iter::repeat_n(k as f64, width)).collect();
                assert_eq!(rows, expected, "n = {n}, width {width}");
                // The state is per part: never more than one count per sample, and it restarts.
                assert!(made.iter().all(|&(k, c)| c <= k + 1), "n = {n}");
                if parts(n) > 1 {
                    assert!(
                        made.iter().skip(1).any(|&(_, c)| c == 1),
                        "a second part starts afresh: n = {n}"
                    );
                }
            }
        }
    }

    #[test]
    fn each_in_order_hands_every_sample_on_in_order() {
        for n in SIZES {
            let mut seen = Vec::with_capacity(n);
            each_in_order(
                n,
                |k| 2 * k,
                |k, made| {
                    assert_eq!(made, 2 * k);
                    seen.push(k);
                },
            );
            assert_eq!(seen, (0..n).collect::<Vec<_>>(), "n = {n}");
        }
    }
}
