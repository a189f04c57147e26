//! Error tables in the formats of `cannula errors`: a table for a person,
//! Markdown, CSV, JSON and Parquet, all with the columns of docs/model.md
//! (*Error tables*).

use std::io::Write;

use crate::metrics::ErrorRow;

/// Output formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Table,
    Markdown,
    Csv,
    Json,
    Parquet,
}

/// Writes `rows` in `format`.
pub fn write(rows: &[ErrorRow], format: Format, out: &mut dyn Write) -> Result<(), TableError> {
    match format {
        Format::Csv => write_csv(rows, out)?,
        Format::Parquet => write_parquet(rows, out)?,
        Format::Json => {
            serde_json::to_writer_pretty(&mut *out, rows)?;
            writeln!(out)?;
        }
        Format::Table | Format::Markdown => write_text(rows, format == Format::Markdown, out)?,
    }
    Ok(())
}

/// The tables' columns, in their order (docs/model.md, *Error tables*).
pub const COLUMNS: [&str; 13] = [
    "log", "protocol", "segment", "arm", "joints", "align", "kind", "axis", "unit", "rmse", "mae", "max", "samples",
];

/// The rows as CSV with a header of [`COLUMNS`] (as polars' `CsvWriter`
/// wrote them until 2026-12-25, byte for byte). Strings are quoted when they
/// hold a comma, a quote or a line break (quotes doubled), and an empty one
/// is `""`; floats are the shortest text that reads back the same (`zmij`).
fn write_csv(rows: &[ErrorRow], out: &mut dyn Write) -> std::io::Result<()> {
    fn text(buf: &mut Vec<u8>, s: &str) {
        if s.is_empty() {
            buf.extend_from_slice(b"\"\"");
            return;
        }
        let quoted = s.bytes().any(|b| matches!(b, b',' | b'"' | b'\n' | b'\r'));
        if !quoted {
            buf.extend_from_slice(s.as_bytes());
            return;
        }
        buf.push(b'"');
        for b in s.bytes() {
            if b == b'"' {
                buf.push(b'"');
            }
            buf.push(b);
        }
        buf.push(b'"');
    }
    let mut float = zmij::Buffer::new();
    let mut buf = Vec::with_capacity(128 * (rows.len() + 1));
    buf.extend_from_slice(COLUMNS.join(",").as_bytes());
    buf.push(b'\n');
    for r in rows {
        for s in [&r.log, &r.protocol, &r.segment] {
            text(&mut buf, s);
            buf.push(b',');
        }
        buf.extend_from_slice(r.arm.to_string().as_bytes());
        for s in [&r.joints, &r.align, &r.kind, &r.axis, &r.unit] {
            buf.push(b',');
            text(&mut buf, s);
        }
        for x in [r.rmse, r.mae, r.max] {
            buf.push(b',');
            buf.extend_from_slice(float.format(x).as_bytes());
        }
        buf.push(b',');
        buf.extend_from_slice(r.samples.to_string().as_bytes());
        buf.push(b'\n');
    }
    out.write_all(&buf)
}

/// The rows as a Parquet file with the columns of [`COLUMNS`]: strings
/// UTF-8, `arm` u32, `samples` u64, the rest f64 (all nullable, none null, as
/// polars wrote them), zstd-compressed. Built whole in memory (a table of
/// thousands of logs is a few MB), then written.
#[cfg(feature = "parquet")]
fn write_parquet(rows: &[ErrorRow], out: &mut dyn Write) -> Result<(), TableError> {
    use std::sync::Arc;

    use arrow_array::{ArrayRef, Float64Array, RecordBatch, StringArray, UInt32Array, UInt64Array};
    use arrow_schema::{Field, Schema};
    use parquet::arrow::ArrowWriter;
    use parquet::basic::{Compression, ZstdLevel};
    use parquet::file::properties::WriterProperties;

    let parquet = |e: &dyn std::fmt::Display| TableError::Parquet(e.to_string());
    let text = |f: fn(&ErrorRow) -> &str| -> ArrayRef { Arc::new(StringArray::from_iter_values(rows.iter().map(f))) };
    let float = |f: fn(&ErrorRow) -> f64| -> ArrayRef { Arc::new(Float64Array::from_iter_values(rows.iter().map(f))) };
    let columns: [ArrayRef; 13] = [
        text(|r| &r.log),
        text(|r| &r.protocol),
        text(|r| &r.segment),
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.arm as u32))),
        text(|r| &r.joints),
        text(|r| &r.align),
        text(|r| &r.kind),
        text(|r| &r.axis),
        text(|r| &r.unit),
        float(|r| r.rmse),
        float(|r| r.mae),
        float(|r| r.max),
        Arc::new(UInt64Array::from_iter_values(rows.iter().map(|r| r.samples))),
    ];
    let fields: Vec<Field> = COLUMNS
        .iter()
        .zip(&columns)
        .map(|(name, c)| Field::new(*name, c.data_type().clone(), true))
        .collect();
    let batch = RecordBatch::try_new(Arc::new(Schema::new(fields)), columns.to_vec()).map_err(|e| parquet(&e))?;
    let properties = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::default()))
        .build();
    let mut file = Vec::new();
    let mut writer = ArrowWriter::try_new(&mut file, batch.schema(), Some(properties)).map_err(|e| parquet(&e))?;
    writer.write(&batch).map_err(|e| parquet(&e))?;
    writer.close().map_err(|e| parquet(&e))?;
    out.write_all(&file)?;
    Ok(())
}

/// Without the `parquet` feature (the Python module's build), Parquet is
/// refused, not written wrong.
#[cfg(not(feature = "parquet"))]
fn write_parquet(_rows: &[ErrorRow], _out: &mut dyn Write) -> Result<(), TableError> {
    Err(TableError::Parquet(
        "this build of cannula-analyzer has no Parquet writer (its `parquet` feature is off)".into(),
    ))
}

/// The nominal model's row beside each of `calibrated` (the same log,
/// segment, arm, kind and axis), where `nominal` has one.
pub fn nominal_beside<'a, 'b>(
    nominal: &'a [ErrorRow],
    calibrated: impl IntoIterator<Item = &'b ErrorRow>,
) -> Vec<Option<&'a ErrorRow>> {
    let key = |r: &'a ErrorRow| {
        (
            r.log.as_str(),
            r.segment.as_str(),
            r.arm,
            r.kind.as_str(),
            r.axis.as_str(),
        )
    };
    let by_key: std::collections::HashMap<_, &ErrorRow> = nominal.iter().map(|r| (key(r), r)).collect();
    calibrated
        .into_iter()
        .map(|r| {
            by_key
                .get(&(
                    r.log.as_str(),
                    r.segment.as_str(),
                    r.arm,
                    r.kind.as_str(),
                    r.axis.as_str(),
                ))
                .copied()
        })
        .collect()
}

/// The change from `nominal` to `now`, in per cent, as a table shows it.
pub fn change_percent(nominal: f64, now: f64) -> String {
    if nominal.is_finite() && now.is_finite() && nominal > 0.0 {
        format!("{:+.0}%", (now / nominal - 1.0) * 100.0)
    } else {
        "–".into()
    }
}

/// The person-readable table; registration and joint source in the header.
fn write_text(rows: &[ErrorRow], markdown: bool, out: &mut dyn Write) -> std::io::Result<()> {
    write_text_beside(rows, None, markdown, out)
}

/// The person-readable table of a calibrated model's `rows`, with the
/// nominal model's RMSE and the change beside each (`nominal`, one per row).
pub fn write_compared(
    rows: &[ErrorRow],
    nominal: &[Option<&ErrorRow>],
    markdown: bool,
    out: &mut dyn Write,
) -> std::io::Result<()> {
    write_text_beside(rows, Some(nominal), markdown, out)
}

fn write_text_beside(
    rows: &[ErrorRow],
    nominal: Option<&[Option<&ErrorRow>]>,
    markdown: bool,
    out: &mut dyn Write,
) -> std::io::Result<()> {
    let mut settings: Vec<String> = rows
        .iter()
        .map(|r| format!("align {}, joints {}", r.align, r.joints))
        .collect();
    settings.sort();
    settings.dedup();
    let mut head: Vec<&str> = vec!["log", "protocol", "segment", "arm", "kind", "axis", "unit"];
    if nominal.is_some() {
        head.extend(["nominal RMSE", "RMSE", "change", "nominal samples"]);
    } else {
        head.push("RMSE");
    }
    head.extend(["MAE", "max", "samples"]);
    let cells: Vec<Vec<String>> = rows
        .iter()
        .enumerate()
        .map(|(k, r)| {
            let mut c = vec![
                r.log.clone(),
                r.protocol.clone(),
                r.segment.clone(),
                r.arm.to_string(),
                r.kind.clone(),
                r.axis.clone(),
                r.unit.clone(),
            ];
            match nominal.map(|n| n.get(k).copied().flatten()) {
                Some(beside) => c.extend([
                    beside.map_or_else(|| "–".into(), |n| format!("{:.3}", n.rmse)),
                    format!("{:.3}", r.rmse),
                    beside.map_or_else(|| "–".into(), |n| change_percent(n.rmse, r.rmse)),
                    beside.map_or_else(|| "–".into(), |n| n.samples.to_string()),
                ]),
                None => c.push(format!("{:.3}", r.rmse)),
            }
            c.extend([format!("{:.3}", r.mae), format!("{:.3}", r.max), r.samples.to_string()]);
            c
        })
        .collect();
    let mut width: Vec<usize> = head.iter().map(|h| h.chars().count()).collect();
    for row in &cells {
        for (w, c) in width.iter_mut().zip(row) {
            *w = (*w).max(c.chars().count());
        }
    }
    let numeric = |i: usize| i == 3 || i >= 7;
    let line = |out: &mut dyn Write, row: &[String]| -> std::io::Result<()> {
        let parts: Vec<String> = row
            .iter()
            .enumerate()
            .map(|(i, c)| {
                if numeric(i) {
                    format!("{c:>w$}", w = width[i])
                } else {
                    format!("{c:<w$}", w = width[i])
                }
            })
            .collect();
        if markdown {
            writeln!(out, "| {} |", parts.join(" | "))
        } else {
            writeln!(out, "{}", parts.join("  ").trim_end())
        }
    };
    let model = match nominal {
        // A compensated run's desired joints: the calibration places the
        // tracked tip, the compensation's aim is the model (metrics' `Against`).
        Some(_) if rows.iter().all(|r| r.joints == "desired") => {
            "; the tracked tip as the calibration places it (its registration and the sensor's mount) \
             against the compensation's aim, with the nominal comparison's RMSE and the change"
        }
        Some(_) => "; the calibrated model, with the nominal one's RMSE and the change",
        None => "",
    };
    if markdown {
        writeln!(
            out,
            "Tip errors in mm, joint errors in mm (insertion) or deg; {}{model}.",
            settings.join("; ")
        )?;
        writeln!(out)?;
    } else {
        writeln!(
            out,
            "errors: tip in mm, joints in mm (insertion) or deg; {}{model}",
            settings.join("; ")
        )?;
    }
    line(out, &head.iter().map(|h| (*h).to_owned()).collect::<Vec<_>>())?;
    if markdown {
        let rule: Vec<String> = width
            .iter()
            .enumerate()
            .map(|(i, w)| {
                if numeric(i) {
                    format!("{}:", "-".repeat(w - 1))
                } else {
                    "-".repeat(*w)
                }
            })
            .collect();
        writeln!(out, "| {} |", rule.join(" | "))?;
    }
    for row in &cells {
        line(out, row)?;
    }
    Ok(())
}

/// Anything writing a table can fail with.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TableError {
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("writing Parquet: {0}")]
    Parquet(String),
    #[error("{0}")]
    Json(#[from] serde_json::Error),
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(log: &str, axis: &str, x: f64, samples: u64) -> ErrorRow {
        ErrorRow {
            log: log.to_owned(),
            protocol: "combined".to_owned(),
            segment: String::new(),
            arm: 2,
            joints: "commanded".to_owned(),
            align: "rigid".to_owned(),
            kind: "tip".to_owned(),
            axis: axis.to_owned(),
            unit: "mm".to_owned(),
            rmse: x,
            mae: -x / 3.0,
            max: x * 1e300,
            samples,
        }
    }

    /// Names that need quoting, an empty field, and floats from 0 and NaN to
    /// the extremes.
    fn hostile_rows() -> Vec<ErrorRow> {
        let mut rows = Vec::new();
        for (i, x) in [
            0.0,
            -0.0,
            1.0,
            0.1,
            0.179_260_320_764_558_8,
            1e-20,
            123_456_789.125,
            f64::MIN_POSITIVE,
            5e-324,
            f64::NAN,
            f64::INFINITY,
        ]
        .into_iter()
        .enumerate()
        {
            rows.push(row(
                [
                    "run.mcap",
                    "a,b.mcap",
                    "say \"hi\".mcap",
                    "two\nlines.mcap",
                    "cr\r.mcap",
                    "ü ünïcode.mcap",
                ][i % 6],
                ["x", "norm", "arm2_distal_joint", ""][i % 4],
                x,
                i as u64 * 1_000_003,
            ));
        }
        rows
    }

    fn same_float(a: f64, b: f64) -> bool {
        a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
    }

    /// Our CSV read back by the `csv` crate (a reader that is not ours):
    /// the header, and every field of every row as written, floats to the
    /// bit (and -0 kept).
    #[test]
    fn the_csv_reads_back_as_written() {
        let rows = hostile_rows();
        let mut ours = Vec::new();
        write_csv(&rows, &mut ours).unwrap();
        let mut reader = csv::Reader::from_reader(ours.as_slice());
        assert_eq!(reader.headers().unwrap().iter().collect::<Vec<_>>(), COLUMNS);
        let back: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
        assert_eq!(back.len(), rows.len());
        for (r, b) in rows.iter().zip(&back) {
            let text = [
                &r.log,
                &r.protocol,
                &r.segment,
                &r.joints,
                &r.align,
                &r.kind,
                &r.axis,
                &r.unit,
            ];
            let at = [0, 1, 2, 4, 5, 6, 7, 8];
            for (s, k) in text.iter().zip(at) {
                assert_eq!(&b[k], s.as_str(), "{k} of {b:?}");
            }
            assert_eq!(b[3].parse::<usize>().unwrap(), r.arm);
            for (x, k) in [(r.rmse, 9), (r.mae, 10), (r.max, 11)] {
                let got: f64 = b[k].parse().unwrap();
                assert!(same_float(got, x), "{k}: {} read as {got}, wrote {x}", &b[k]);
            }
            assert_eq!(b[12].parse::<u64>().unwrap(), r.samples);
        }
        // Without rows: the header alone.
        let mut none = Vec::new();
        write_csv(&[], &mut none).unwrap();
        assert_eq!(String::from_utf8(none).unwrap(), format!("{}\n", COLUMNS.join(",")));
    }

    /// The text polars' `CsvWriter` wrote for these rows, byte for byte:
    /// `fixtures/tables/hostile-rows-by-polars.csv`, written by polars 0.55
    /// (Rust, the tables' writer until 2026-12-25) and equal to what Python's
    /// polars 2.2 `write_csv` writes for them.
    #[test]
    fn the_csv_is_the_text_polars_writes() {
        let mut ours = Vec::new();
        write_csv(&hostile_rows(), &mut ours).unwrap();
        let theirs = include_str!("../../fixtures/tables/hostile-rows-by-polars.csv");
        assert_eq!(String::from_utf8_lossy(&ours), theirs);
    }
}
