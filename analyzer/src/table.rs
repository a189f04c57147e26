//! Error tables in the formats of `cannula errors`: a table for a person,
//! Markdown, CSV, JSON and Parquet, all with the columns of DESIGN.md.

use std::io::Write;

use polars::prelude::{Column, CsvWriter, DataFrame, ParquetWriter, PolarsError, SerWriter};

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

/// The rows as a DataFrame with the columns
/// `log, protocol, segment, arm, joints, align, kind, axis, unit, rmse, mae, max, samples`.
pub fn to_dataframe(rows: &[ErrorRow]) -> Result<DataFrame, PolarsError> {
    let s = |f: &dyn Fn(&ErrorRow) -> String| rows.iter().map(f).collect::<Vec<String>>();
    let n = |f: &dyn Fn(&ErrorRow) -> f64| rows.iter().map(f).collect::<Vec<f64>>();
    DataFrame::new(
        rows.len(),
        vec![
            Column::new("log".into(), s(&|r| r.log.clone())),
            Column::new("protocol".into(), s(&|r| r.protocol.clone())),
            Column::new("segment".into(), s(&|r| r.segment.clone())),
            Column::new("arm".into(), rows.iter().map(|r| r.arm as u32).collect::<Vec<u32>>()),
            Column::new("joints".into(), s(&|r| r.joints.clone())),
            Column::new("align".into(), s(&|r| r.align.clone())),
            Column::new("kind".into(), s(&|r| r.kind.clone())),
            Column::new("axis".into(), s(&|r| r.axis.clone())),
            Column::new("unit".into(), s(&|r| r.unit.clone())),
            Column::new("rmse".into(), n(&|r| r.rmse)),
            Column::new("mae".into(), n(&|r| r.mae)),
            Column::new("max".into(), n(&|r| r.max)),
            Column::new("samples".into(), rows.iter().map(|r| r.samples).collect::<Vec<u64>>()),
        ],
    )
}

/// Writes `rows` in `format`.
pub fn write(rows: &[ErrorRow], format: Format, out: &mut dyn Write) -> Result<(), TableError> {
    match format {
        Format::Csv => {
            let mut df = to_dataframe(rows)?;
            CsvWriter::new(out).include_header(true).finish(&mut df)?;
        }
        Format::Parquet => {
            let mut df = to_dataframe(rows)?;
            ParquetWriter::new(out).finish(&mut df)?;
        }
        Format::Json => {
            serde_json::to_writer_pretty(&mut *out, rows)?;
            writeln!(out)?;
        }
        Format::Table | Format::Markdown => write_text(rows, format == Format::Markdown, out)?,
    }
    Ok(())
}

/// The person-readable table; registration and joint source in the header.
fn write_text(rows: &[ErrorRow], markdown: bool, out: &mut dyn Write) -> std::io::Result<()> {
    let mut settings: Vec<String> = rows
        .iter()
        .map(|r| format!("align {}, joints {}", r.align, r.joints))
        .collect();
    settings.sort();
    settings.dedup();
    let head = [
        "log", "protocol", "segment", "arm", "kind", "axis", "unit", "RMSE", "MAE", "max", "samples",
    ];
    let cells: Vec<[String; 11]> = rows
        .iter()
        .map(|r| {
            [
                r.log.clone(),
                r.protocol.clone(),
                r.segment.clone(),
                r.arm.to_string(),
                r.kind.clone(),
                r.axis.clone(),
                r.unit.clone(),
                format!("{:.3}", r.rmse),
                format!("{:.3}", r.mae),
                format!("{:.3}", r.max),
                r.samples.to_string(),
            ]
        })
        .collect();
    let mut width: Vec<usize> = head.iter().map(|h| h.len()).collect();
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
    if markdown {
        writeln!(
            out,
            "Tip errors in mm, joint errors in mm (insertion) or deg; {}.",
            settings.join("; ")
        )?;
        writeln!(out)?;
    } else {
        writeln!(
            out,
            "errors: tip in mm, joints in mm (insertion) or deg; {}",
            settings.join("; ")
        )?;
    }
    line(out, &head.map(str::to_owned))?;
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
    #[error("{0}")]
    Polars(#[from] polars::prelude::PolarsError),
    #[error("{0}")]
    Json(#[from] serde_json::Error),
}
