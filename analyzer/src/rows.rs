//! Samples of a fixed number of values each (an arm's joints), in one flat
//! buffer: one allocation for a whole log instead of one per sample.

/// `len()` rows of `width()` values, row after row.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Rows {
    width: usize,
    values: Vec<f64>,
}

impl Rows {
    /// No rows of `width` values, with room for `rows` of them.
    pub fn with_capacity(width: usize, rows: usize) -> Rows {
        Rows {
            width,
            values: Vec::with_capacity(width.saturating_mul(rows)),
        }
    }

    /// The rows of `values`, `width` values each (a last partial row is dropped).
    pub fn from_flat(width: usize, mut values: Vec<f64>) -> Rows {
        let whole = values.len() - values.len().checked_rem(width).unwrap_or(values.len());
        values.truncate(whole);
        Rows { width, values }
    }

    /// Rows from separate vectors; each must have `width` values.
    pub fn from_rows(width: usize, rows: &[Vec<f64>]) -> Rows {
        let mut out = Rows::with_capacity(width, rows.len());
        for r in rows {
            out.push(r);
        }
        out
    }

    /// Values per row.
    pub fn width(&self) -> usize {
        self.width
    }

    pub fn len(&self) -> usize {
        self.values.len().checked_div(self.width).unwrap_or(0)
    }

    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// Appends a row. The first row of rows made without a width (`default`)
    /// sets it; a row of another width is cut or padded with zeros, so that
    /// every row keeps its place.
    pub fn push(&mut self, row: &[f64]) {
        if self.width == 0 && self.values.is_empty() {
            self.width = row.len();
        }
        debug_assert_eq!(
            row.len(),
            self.width,
            "a row of {} values in rows of {}",
            row.len(),
            self.width
        );
        let n = row.len().min(self.width);
        self.values.extend_from_slice(&row[..n]);
        self.values.extend(std::iter::repeat_n(0.0, self.width - n));
    }

    /// Row `i`; panics past the end, as slice indexing does.
    pub fn row(&self, i: usize) -> &[f64] {
        &self.values[i * self.width..(i + 1) * self.width]
    }

    /// Row `i`, or `None` past the end.
    pub fn get(&self, i: usize) -> Option<&[f64]> {
        self.values.get(i * self.width..(i + 1) * self.width)
    }

    pub fn first(&self) -> Option<&[f64]> {
        self.get(0)
    }

    /// The rows in order.
    pub fn iter(&self) -> RowIter<'_> {
        RowIter {
            rows: self.values.chunks_exact(self.width.max(1)),
        }
    }

    /// Every value, row after row.
    pub fn as_flat(&self) -> &[f64] {
        &self.values
    }

    /// Removes the first `n` rows.
    pub fn drain_front(&mut self, n: usize) {
        let n = n.min(self.len());
        self.values.drain(..n * self.width);
    }

    /// The rows reordered: row `k` of the result is row `order[k]`.
    pub fn permuted(&self, order: &[usize]) -> Rows {
        let mut out = Rows::with_capacity(self.width, order.len());
        for &i in order {
            out.values.extend_from_slice(self.row(i));
        }
        out
    }
}

/// The rows of [`Rows`], as slices.
#[derive(Debug, Clone)]
pub struct RowIter<'a> {
    rows: std::slice::ChunksExact<'a, f64>,
}

impl<'a> Iterator for RowIter<'a> {
    type Item = &'a [f64];

    fn next(&mut self) -> Option<&'a [f64]> {
        self.rows.next()
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        self.rows.size_hint()
    }
}

impl ExactSizeIterator for RowIter<'_> {}

impl<'a> DoubleEndedIterator for RowIter<'a> {
    fn next_back(&mut self) -> Option<&'a [f64]> {
        self.rows.next_back()
    }
}

impl<'a> IntoIterator for &'a Rows {
    type Item = &'a [f64];
    type IntoIter = RowIter<'a>;

    fn into_iter(self) -> RowIter<'a> {
        self.iter()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_are_the_vectors_they_were_made_of() {
        let v = vec![vec![1.0, 2.0, 3.0], vec![4.0, 5.0, 6.0], vec![7.0, 8.0, 9.0]];
        let r = Rows::from_rows(3, &v);
        assert_eq!((r.len(), r.width(), r.is_empty()), (3, 3, false));
        assert_eq!(r.iter().map(<[f64]>::to_vec).collect::<Vec<_>>(), v);
        assert_eq!(r.row(1), &[4.0, 5.0, 6.0]);
        assert_eq!(r.get(3), None);
        assert_eq!(r.first(), Some(&[1.0, 2.0, 3.0][..]));
        assert_eq!(r.iter().next_back(), Some(&[7.0, 8.0, 9.0][..]));
        assert_eq!(r.permuted(&[2, 0]).as_flat(), &[7.0, 8.0, 9.0, 1.0, 2.0, 3.0]);
        let mut d = r.clone();
        d.drain_front(2);
        assert_eq!(d.as_flat(), &[7.0, 8.0, 9.0]);
        d.drain_front(5);
        assert!(d.is_empty());
    }

    #[test]
    fn zero_width_rows_and_partial_flat_data_do_not_panic() {
        let z = Rows::with_capacity(0, 4);
        assert_eq!((z.len(), z.iter().count()), (0, 0));
        let mut d = Rows::default();
        d.push(&[1.0, 2.0]);
        d.push(&[3.0, 4.0]);
        assert_eq!((d.width(), d.len(), d.row(1)), (2, 2, &[3.0, 4.0][..]));
        assert_eq!(Rows::from_flat(0, vec![1.0]).len(), 0);
        assert_eq!(Rows::from_flat(2, vec![1.0, 2.0, 3.0]).as_flat(), &[1.0, 2.0]);
    }
}
