//! A pass over a log's samples split into consecutive parts, one per core:
//! what one log's analysis does with the core its reading no longer needs.
//! Both passes write where the one-thread pass would: into slices of the
//! output made once, or a block at a time into the caller's hands, so that a
//! part costs no copy and no memory of its own (fresh memory is paid for in
//! page faults, which cost as much as the arithmetic here).

use std::ops::Range;

use rayon::prelude::*;

/// Samples per part below which a pass stays on one thread (a part's
/// handover costs tens of microseconds; a sample's pose about 0.2).
const SAMPLES_PER_PART: usize = 8192;

/// Samples each part of [`each_in_order`] makes in one round: a round's
/// handover costs tens of microseconds, and what a part holds (a few hundred
/// bytes a sample) stays within a megabyte.
const SAMPLES_HELD_PER_PART: usize = 4096;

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

/// `f(range, items, rows)` for each of the [`parts`] ranges of
/// `0..items.len()`, in parallel: `items` is the range's slice of `items`,
/// `rows` its slice of `rows`, `width` values per item. The same as one call
/// over everything whenever what `f` writes of a range depends on that range
/// alone.
pub(crate) fn fill_in_parts<T: Send>(
    items: &mut [T],
    rows: &mut [f64],
    width: usize,
    f: impl Fn(Range<usize>, &mut [T], &mut [f64]) + Sync,
) {
    debug_assert_eq!(
        rows.len(),
        items.len() * width,
        "rows of {width} for {} items",
        items.len()
    );
    let (n, parts) = (items.len(), parts(items.len()));
    if parts == 1 {
        return f(0..n, items, rows);
    }
    let mut pieces = Vec::with_capacity(parts);
    let (mut items, mut rows) = (items, rows);
    for range in cut(0..n, parts) {
        let (these, rest) = items.split_at_mut(range.len());
        let (these_rows, rest_rows) = rows.split_at_mut(range.len() * width);
        pieces.push((range, these, these_rows));
        (items, rows) = (rest, rest_rows);
    }
    pieces
        .into_par_iter()
        .for_each(|(range, items, rows)| f(range, items, rows));
}

/// `make(k)` for every `k` in `0..n`, computed in parts, and handed to
/// `take(k, made)` in the order of `k` on the calling thread: a pass whose
/// sums must come out as one thread's, with its costly part on every core.
/// The parts take [`SAMPLES_HELD_PER_PART`] samples at a time into buffers
/// kept from round to round. On one part (a short log, or one thread) each
/// sample is made and taken in turn, nothing held.
pub(crate) fn each_in_order<T: Send>(n: usize, make: impl Fn(usize) -> T + Sync, mut take: impl FnMut(usize, T)) {
    let parts = parts(n);
    if parts == 1 {
        return (0..n).for_each(|k| take(k, make(k)));
    }
    let mut held: Vec<Vec<T>> = (0..parts).map(|_| Vec::new()).collect();
    let mut start = 0;
    while start < n {
        let end = (start + parts * SAMPLES_HELD_PER_PART).min(n);
        held.par_iter_mut()
            .zip(cut(start..end, parts).collect::<Vec<_>>())
            .for_each(|(made, range)| {
                made.clear();
                made.extend(range.map(&make));
            });
        for (k, t) in (start..end).zip(held.iter_mut().flat_map(|made| made.drain(..))) {
            take(k, t);
        }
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
    fn filled_parts_write_each_item_and_its_row_in_place() {
        for n in SIZES {
            for width in [0, 3] {
                let mut items = vec![usize::MAX; n];
                let mut rows = vec![f64::NAN; n * width];
                fill_in_parts(&mut items, &mut rows, width, |range, items, rows| {
                    assert_eq!(items.len(), range.len());
                    for (j, k) in range.enumerate() {
                        items[j] = k;
                        rows[j * width..(j + 1) * width].fill(k as f64);
                    }
                });
                assert_eq!(items, (0..n).collect::<Vec<_>>(), "n = {n}, width {width}");
                let expected: Vec<f64> = (0..n).flat_map(|k| std::iter::repeat_n(k as f64, width)).collect();
                assert_eq!(rows, expected, "n = {n}, width {width}");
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
