//! `cannula errors`: error tables of one log or an archive of thousands.

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};

use anyhow::{Context, bail};
use cannula_analyzer::{ErrorRow, Format, error_rows_with, read_log, stream, table};
use cannula_model::calibration::Calibration;
use rayon::prelude::*;

use super::DataSkipped;
use super::analysis_args::AnalysisArgs;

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

/// Logs larger than this (bytes) are analyzed in two streamed passes; their
/// samples would take about 1.3× the file size in memory.
pub(crate) const STREAM_ABOVE_BYTES: u64 = 64 * 1024 * 1024;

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

/// A progress bar on standard error for `len` logs, when there are several
/// and a person is watching.
pub(crate) fn progress_bar(wanted: bool, len: usize, doing: &str) -> Option<indicatif::ProgressBar> {
    (wanted && len > 1 && std::io::stderr().is_terminal()).then(|| {
        let bar = indicatif::ProgressBar::new(len as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template(&format!(
                "{{spinner}} {doing} [{{bar:40}}] {{pos}}/{{len}} logs, {{eta}} left"
            ))
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        bar
    })
}

/// The rows of every log, and what went wrong where (path, reason).
pub fn rows_for(
    paths: &[PathBuf],
    analysis: &AnalysisArgs,
    calibration: Option<(&Calibration, &std::path::Path)>,
    progress: bool,
) -> anyhow::Result<(Vec<ErrorRow>, Vec<String>)> {
    let options = analysis.read_options()?;
    let align = analysis.align();
    let bar = progress_bar(progress, paths.len(), "analyzing");
    let done = AtomicU64::new(0);
    let one = |path: &PathBuf| {
        let out = match rows_of(path, &options, align, calibration) {
            Ok((data, rows)) => (rows, super::read_notes(path, &data)),
            Err(e) => (Vec::new(), vec![format!("{e}")]),
        };
        if let Some(bar) = &bar {
            bar.set_position(done.fetch_add(1, Ordering::Relaxed) + 1);
        }
        out
    };
    // One log is read on this thread (its reader decompresses on a thread of
    // its own); several share the pool, a log to a worker.
    let results: Vec<(Vec<ErrorRow>, Vec<String>)> = if paths.len() == 1 {
        paths.iter().map(one).collect()
    } else {
        paths.par_iter().map(one).collect()
    };
    if let Some(bar) = bar {
        bar.finish_and_clear();
    }
    let mut rows = Vec::new();
    let mut problems = Vec::new();
    for (r, p) in results {
        rows.extend(r);
        problems.extend(p);
    }
    Ok((rows, problems))
}

/// The calibrated model of `calibration` for the log `data`, if one is given.
pub(crate) fn model_for(
    calibration: Option<(&Calibration, &std::path::Path)>,
    data: &cannula_analyzer::LogData,
) -> Result<Option<cannula_model::calibration::CalibratedArm>, cannula_analyzer::AnalyzeError> {
    calibration
        .map(|(c, source)| {
            c.model_for(&data.robot, data.arm, &source.display().to_string())
                .map_err(|e| cannula_analyzer::AnalyzeError::Usage(format!("{}: {e}", data.path.display())))
        })
        .transpose()
}

/// One log's rows, with what was read of it.
pub(crate) fn rows_of(
    path: &std::path::Path,
    options: &cannula_analyzer::ReadOptions,
    align: cannula_analyzer::Align,
    calibration: Option<(&Calibration, &std::path::Path)>,
) -> Result<(cannula_analyzer::LogData, Vec<ErrorRow>), cannula_analyzer::AnalyzeError> {
    // A log up to STREAM_ABOVE_BYTES is analyzed in one pass with its
    // samples in memory; a longer one in two streamed passes in flat
    // memory, unless its stamps go backwards (then it is read whole, to
    // be sorted). Memory per log is so bounded whatever its length.
    let in_memory = || -> Result<_, cannula_analyzer::AnalyzeError> {
        let mut data = read_log(path, options)?;
        let model = model_for(calibration, &data)?;
        let (rows, notes) = error_rows_with(&data, align, model.as_ref())?;
        data.warnings.extend(notes);
        Ok((data, rows))
    };
    // The streamed passes know only the nominal model: with a
    // calibration every log is read whole.
    let big = calibration.is_none() && std::fs::metadata(path).is_ok_and(|m| m.len() > STREAM_ABOVE_BYTES);
    if big {
        stream::error_rows(path, options, align).and_then(|r| match r {
            Some(done) => Ok(done),
            None => in_memory(),
        })
    } else {
        in_memory()
    }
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
    let calibration = super::calibrate::load(args.calibration.as_deref())?;
    let (mut rows, problems) = rows_for(
        &paths,
        &args.analysis,
        calibration.as_ref().map(|(c, p)| (c, p.as_path())),
        true,
    )?;
    // A person's table puts the nominal model's RMSE beside the calibrated
    // one's; the machine formats stay the calibrated model's rows alone
    // (run without --calibration for the nominal ones).
    let text = matches!(format, Format::Table | Format::Markdown);
    let mut nominal = match &calibration {
        Some(_) if text => rows_for(&paths, &args.analysis, None, true)?.0,
        _ => Vec::new(),
    };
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
