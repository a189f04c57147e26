//! `cannula errors`: error tables of one log or an archive of thousands.

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};

use anyhow::{Context, bail};
use cannula_analyzer::session::{LoadedCalibration, read_notes, rows_beside_nominal, rows_of};
use cannula_analyzer::{ErrorRow, Format, table};
use rayon::prelude::*;

use super::DataSkipped;
use crate::analysis_args::AnalysisArgs;
use crate::progress::progress_bar;

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum FormatArg {
    Table,
    Markdown,
    Csv,
    Json,
    Parquet,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum ByArg {
    /// A row set per protocol segment and one for the whole log (`all`).
    Segment,
    /// Only the whole log.
    Log,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Logs, or directories: every .mcap under them.
    #[arg(required = true)]
    logs: Vec<PathBuf>,
    #[arg(long, value_enum, default_value = "table")]
    format: FormatArg,
    /// Write here instead of standard output.
    #[arg(long)]
    out: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "segment")]
    by: ByArg,
    /// A calibration file (`cannula calibrate --out`): the tables are of the calibrated model.
    #[arg(long)]
    calibration: Option<PathBuf>,
    #[command(flatten)]
    analysis: AnalysisArgs,
}

/// The rows of every log, with a calibration and `beside` the nominal
/// model's rows of each too (read with the same pass; where the nominal
/// model alone fails, its rows are missing), and what went wrong where.
pub fn rows_for(
    paths: &[PathBuf],
    analysis: &AnalysisArgs,
    calibration: Option<&LoadedCalibration>,
    beside: bool,
    progress: bool,
) -> anyhow::Result<(Vec<ErrorRow>, Vec<ErrorRow>, Vec<String>)> {
    let options = analysis.read_options()?;
    let align = analysis.align();
    let bar = progress_bar(progress, paths.len(), "analyzing");
    let done = AtomicU64::new(0);
    let one = |path: &PathBuf| {
        let tabled = match calibration {
            Some(c) if beside => {
                rows_beside_nominal(path, &options, align, c).map(|b| (b.data, b.rows, b.nominal.unwrap_or_default()))
            }
            _ => rows_of(path, &options, align, calibration).map(|(data, rows)| (data, rows, Vec::new())),
        };
        let out = match tabled {
            Ok((data, rows, nominal)) => (rows, nominal, read_notes(path, &data)),
            Err(e) => (Vec::new(), Vec::new(), vec![crate::hint::with_hint(&e)]),
        };
        if let Some(bar) = &bar {
            bar.set_position(done.fetch_add(1, Ordering::Relaxed) + 1);
        }
        out
    };
    // One log is read on this thread (its reader decompresses on a thread of
    // its own); several share the pool, a log to a worker.
    let results: Vec<(Vec<ErrorRow>, Vec<ErrorRow>, Vec<String>)> = if paths.len() == 1 {
        paths.iter().map(one).collect()
    } else {
        paths.par_iter().map(one).collect()
    };
    if let Some(bar) = bar {
        bar.finish_and_clear();
    }
    let (mut rows, mut nominal, mut problems) = (Vec::new(), Vec::new(), Vec::new());
    for (r, n, p) in results {
        rows.extend(r);
        nominal.extend(n);
        problems.extend(p);
    }
    Ok((rows, nominal, problems))
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let paths = super::log_paths(&args.logs)?;
    let format = match args.format {
        FormatArg::Table => Format::Table,
        FormatArg::Markdown => Format::Markdown,
        FormatArg::Csv => Format::Csv,
        FormatArg::Json => Format::Json,
        FormatArg::Parquet => Format::Parquet,
    };
    if matches!(format, Format::Parquet) && args.out.is_none() && std::io::stdout().is_terminal() {
        bail!("Parquet is binary: give --out FILE.parquet");
    }
    let calibration = LoadedCalibration::load_if(args.calibration.as_deref())?;
    // A person's table puts the nominal model's RMSE beside the calibrated
    // one's; the machine formats stay the calibrated model's rows alone
    // (run without --calibration for the nominal ones).
    let text = matches!(format, Format::Table | Format::Markdown);
    let (mut rows, mut nominal, problems) = rows_for(&paths, &args.analysis, calibration.as_ref(), text, true)?;
    if matches!(args.by, ByArg::Log) {
        rows.retain(|r| r.segment == "all");
        nominal.retain(|r| r.segment == "all");
    }
    for p in &problems {
        eprintln!("warning: {p}");
    }
    if rows.is_empty() {
        bail!("no log could be analyzed ({} tried)", paths.len());
    }
    let mut out: Box<dyn Write> = match &args.out {
        Some(p) => Box::new(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?,
        )),
        // Stdout is line-buffered: one write per line of the table without this.
        None => Box::new(std::io::BufWriter::with_capacity(64 * 1024, std::io::stdout().lock())),
    };
    let written = if calibration.is_some() && text {
        let beside = table::nominal_beside(&nominal, &rows);
        table::write_compared(&rows, &beside, matches!(format, Format::Markdown), &mut out).map_err(anyhow::Error::from)
    } else {
        table::write(&rows, format, &mut out).map_err(anyhow::Error::from)
    };
    let written = written.and_then(|()| out.flush().map_err(anyhow::Error::from));
    if let Err(e) = written {
        // A reader that stopped early (`| head`) got what it wanted.
        let broken_pipe = e.chain().any(|c| {
            c.downcast_ref::<std::io::Error>()
                .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
        }) || e.to_string().contains("Broken pipe");
        if !(args.out.is_none() && broken_pipe) {
            return Err(e.context("writing the table"));
        }
    }
    if !problems.is_empty() {
        return Err(DataSkipped(format!(
            "{} problem(s) above; the table holds what could be read",
            problems.len()
        ))
        .into());
    }
    Ok(())
}
