//! `cannula report`: one self-contained HTML page with each log's Table I
//! rows and the paper's figures (Figs. 8–10), and for several logs a sortable
//! overview.

use std::path::PathBuf;

use anyhow::bail;
use cannula_analyzer::report::build::{Built, build};
use cannula_analyzer::session::LoadedCalibration;

use super::DataSkipped;
use crate::analysis_args::AnalysisArgs;
use crate::progress::progress_bar;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Logs, or directories: every .mcap under them.
    #[arg(required = true)]
    logs: Vec<PathBuf>,
    /// The page to write (HTML).
    #[arg(long)]
    out: PathBuf,
    /// A calibration file (`cannula calibrate --out`): the tables are of the
    /// calibrated model, and the figures draw it beside the nominal one.
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Draw the figures of at most this many logs, those with the largest
    /// tip RMSE; the overview lists every log.
    #[arg(long, default_value_t = 20)]
    figures: usize,
    #[command(flatten)]
    analysis: AnalysisArgs,
}

/// [`build`] with a progress bar on standard error.
pub fn build_with_progress(
    paths: &[PathBuf],
    options: &cannula_analyzer::ReadOptions,
    align: cannula_analyzer::Align,
    calibration: Option<&LoadedCalibration>,
    figures: usize,
) -> anyhow::Result<Built> {
    let bar = progress_bar(true, paths.len(), "analyzing");
    let built = build(paths, options, align, calibration, figures, &|| {
        if let Some(bar) = &bar {
            bar.inc(1);
        }
    });
    if let Some(bar) = bar {
        bar.finish_and_clear();
    }
    Ok(built?)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty())
        && !dir.is_dir()
    {
        bail!(
            "--out {}: the directory {} does not exist",
            args.out.display(),
            dir.display()
        );
    }
    let paths = super::log_paths(&args.logs)?;
    let calibration = LoadedCalibration::load_if(args.calibration.as_deref())?;
    let options = args.analysis.read_options()?;
    let built = build_with_progress(
        &paths,
        &options,
        args.analysis.align(),
        calibration.as_ref(),
        args.figures,
    )?;
    for p in &built.problems {
        eprintln!("warning: {p}");
    }
    if built.nothing_analyzed {
        bail!("no log could be analyzed ({} tried)", paths.len());
    }
    eprintln!("{}", built.write(&args.out)?);
    if !built.problems.is_empty() {
        return Err(DataSkipped(format!(
            "{} problem(s) above; the report holds what could be read",
            built.problems.len()
        ))
        .into());
    }
    Ok(())
}
