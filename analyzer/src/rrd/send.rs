//! Rows to Rerun as columns: scalars, points and line strips, in chunks, on
//! both timelines (`log_time`, `device_time`).

use super::rerun;
use std::path::Path;

use rerun::{RecordingStream, TimeColumn};

use super::{RrdError, err};

/// Rows per chunk of list-valued components (line strips, arrows). `rerun rrd
/// verify` (rerun 0.36) takes time quadratic in the rows of such a chunk
/// (the combined replay verifies in 1.2 s at 64 rows, 3.9 s at 256), while
/// the recording's file writer pays per chunk (the 120 s foreign replay takes
/// 91 ms at 64 rows, 58 ms at 256). The viewer compacts chunks to 1,024 rows
/// and more when it loads them, so only `verify` sees the difference.
pub(super) const LIST_ROWS_PER_CHUNK: usize = 256;
/// Rows per chunk of scalars and points, which have no such cost.
const ROWS_PER_CHUNK: usize = 4096;

pub(super) type Columns = Vec<rerun::SerializedComponentColumn>;

/// Sends rows to `entity` in chunks of `rows_per_chunk`, with both timelines;
/// `make(range)` builds the columns of those rows.
#[allow(clippy::too_many_arguments)]
pub(super) fn send_rows(
    rec: &RecordingStream,
    entity: &str,
    rows_per_chunk: usize,
    log_t: &[i64],
    device_t: &[i64],
    make: impl Fn(std::ops::Range<usize>) -> Result<Columns, rerun::SerializationError>,
    path: &Path,
    from_log_ns: i64,
) -> Result<(), RrdError> {
    let e = err(path);
    let n = log_t.len().min(device_t.len());
    let first = log_t[..n].partition_point(|&t| t < from_log_ns);
    for start in (first..n).step_by(rows_per_chunk) {
        let range = start..(start + rows_per_chunk).min(n);
        let times = [
            TimeColumn::new_timestamp_nanos_since_epoch("log_time", log_t[range.clone()].iter().copied()),
            TimeColumn::new_timestamp_nanos_since_epoch("device_time", device_t[range.clone()].iter().copied()),
        ];
        let columns = make(range).map_err(|x| e(x.to_string()))?;
        rec.send_columns(entity, times, columns).map_err(|x| e(x.to_string()))?;
    }
    Ok(())
}

/// The rows from `first` on that the lines of `series` (one slice per
/// series, row by row) need: of each run of rows in which no series
/// changes, the first and the last. The plot draws straight lines between
/// rows and queries the whole log's time range, so the rows inside a run lie
/// on the lines its ends draw: without them the plot is the same, and joints
/// at rest cost two rows instead of one per sample. The first and last rows
/// given are always kept (a window's edges).
pub(super) fn plotted_rows(series: &[&[f64]], first: usize) -> Vec<usize> {
    let n = series.iter().map(|s| s.len()).min().unwrap_or(0);
    let moves = |i: usize| series.iter().any(|s| s[i] != s[i - 1] || s[i] != s[i + 1]);
    (first..n).filter(|&i| i == first || i + 1 == n || moves(i)).collect()
}

/// The names and colours of the series of `entity` (static): a plot's
/// legend. The series that share an entity share its pair of time columns.
pub(super) fn send_series_style(
    rec: &RecordingStream,
    entity: &str,
    names: &[String],
    colors: &[[u8; 3]],
    path: &Path,
) -> Result<(), RrdError> {
    rec.log_static(
        entity,
        &rerun::SeriesLines::new()
            .with_names(names.iter().map(String::as_str))
            .with_colors(colors.iter().map(|&[r, g, b]| rerun::Color::from_rgb(r, g, b))),
    )
    .map_err(|x| err(path)(x.to_string()))
}

/// Scalars to `entity`, one per series in each row: the rows of
/// [`plotted_rows`], with one pair of time columns for all the series.
pub(super) fn send_series(
    rec: &RecordingStream,
    entity: &str,
    log_t: &[i64],
    device_t: &[i64],
    values: &[&[f64]],
    path: &Path,
    from_log_ns: i64,
) -> Result<(), RrdError> {
    let k = values.len();
    let n = values
        .iter()
        .map(|s| s.len())
        .fold(log_t.len().min(device_t.len()), usize::min);
    if k == 0 || n == 0 {
        return Ok(());
    }
    let values: Vec<&[f64]> = values.iter().map(|s| &s[..n]).collect();
    let first = log_t[..n].partition_point(|&t| t < from_log_ns);
    let kept = plotted_rows(&values, first);
    // Row-major: the row's value of each series in turn.
    let flat: Vec<f64> = kept.iter().flat_map(|&i| values.iter().map(move |s| s[i])).collect();
    let make = |r: std::ops::Range<usize>| -> Result<Columns, rerun::SerializationError> {
        let rows = r.len();
        Ok(rerun::Scalars::new(flat[r.start * k..r.end * k].iter().copied())
            .columns(std::iter::repeat_n(k, rows))?
            .collect())
    };
    if kept.len() == n - first {
        // Every row kept (a tip's series): the times as they are.
        return send_rows(
            rec,
            entity,
            ROWS_PER_CHUNK,
            &log_t[first..n],
            &device_t[first..n],
            make,
            path,
            i64::MIN,
        );
    }
    let pick = |xs: &[i64]| -> Vec<i64> { kept.iter().map(|&i| xs[i]).collect() };
    send_rows(
        rec,
        entity,
        ROWS_PER_CHUNK,
        &pick(log_t),
        &pick(device_t),
        make,
        path,
        i64::MIN,
    )
}

/// One point per row to `entity`.
pub(super) fn send_points(
    rec: &RecordingStream,
    entity: &str,
    log_t: &[i64],
    device_t: &[i64],
    points: &[[f32; 3]],
    path: &Path,
    from_log_ns: i64,
) -> Result<(), RrdError> {
    let make = |r: std::ops::Range<usize>| -> Result<Columns, rerun::SerializationError> {
        Ok(rerun::Points3D::update_fields()
            .with_positions(points[r].to_vec())
            .columns_of_unit_batches()?
            .collect())
    };
    send_rows(rec, entity, ROWS_PER_CHUNK, log_t, device_t, make, path, from_log_ns)
}

/// One line strip per row to `entity` (a backbone).
pub(super) fn send_strips(
    rec: &RecordingStream,
    entity: &str,
    log_t: &[i64],
    device_t: &[i64],
    strips: &[Vec<[f32; 3]>],
    path: &Path,
    from_log_ns: i64,
) -> Result<(), RrdError> {
    let make = |r: std::ops::Range<usize>| -> Result<Columns, rerun::SerializationError> {
        Ok(rerun::LineStrips3D::update_fields()
            .with_strips(strips[r].to_vec())
            .columns_of_unit_batches()?
            .collect())
    };
    send_rows(
        rec,
        entity,
        LIST_ROWS_PER_CHUNK,
        log_t,
        device_t,
        make,
        path,
        from_log_ns,
    )
}
