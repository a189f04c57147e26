//! `cannula replay`: a log through the kinematic model into a Rerun `.rrd`.

use std::path::PathBuf;

use cannula_analyzer::session::{self, LoadedCalibration};

use super::DataSkipped;
use crate::analysis_args::AnalysisArgs;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The log.
    log: PathBuf,
    /// Output Rerun recording. Written beside it first: it is replaced only by a whole replay.
    #[arg(long)]
    rrd: PathBuf,
    /// A calibration file: the calibrated model's tip, backbone and errors go in beside the nominal's.
    #[arg(long)]
    calibration: Option<PathBuf>,
    #[command(flatten)]
    analysis: AnalysisArgs,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let calibration = LoadedCalibration::load_if(args.calibration.as_deref())?;
    let replayed = session::replay(
        &args.log,
        &args.rrd,
        &args.analysis.read_options()?,
        args.analysis.align(),
        calibration.as_ref(),
    )?;
    if replayed.dropped > 0 {
        eprintln!(
            "note: {} tracked samples outside the joint stream's time span were dropped",
            replayed.dropped
        );
    }
    eprintln!(
        "wrote {} (open it with: rerun {})",
        args.rrd.display(),
        args.rrd.display()
    );
    if !replayed.notes.is_empty() {
        return Err(DataSkipped(replayed.notes.join("; ")).into());
    }
    Ok(())
}
