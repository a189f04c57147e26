//! `cannula replay`: a log through the kinematic model into a Rerun `.rrd`.

use std::path::PathBuf;

use anyhow::Context;
use cannula_analyzer::{Align, ErrorRow, Format, LogData, ReadOptions, analyze, analyze_with, read_log, rrd, table};
use cannula_model::calibration::Calibration;

use super::DataSkipped;
use super::analysis_args::AnalysisArgs;
use super::errors::STREAM_ABOVE_BYTES;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The log.
    log: PathBuf,
    /// Output Rerun recording.
    #[arg(long)]
    rrd: PathBuf,
    /// A calibration file: the calibrated model's tip, backbone and errors go in beside the nominal's.
    #[arg(long)]
    calibration: Option<PathBuf>,
    #[command(flatten)]
    analysis: AnalysisArgs,
}

/// Replays one log into `rrd_path`; returns the error rows and the notes a person should see.
pub fn replay(
    log: &std::path::Path,
    rrd_path: &std::path::Path,
    options: &ReadOptions,
    align: Align,
    calibration: Option<(&Calibration, &std::path::Path)>,
) -> anyhow::Result<(Vec<ErrorRow>, Vec<String>)> {
    // A log over the streaming threshold is replayed in two streamed passes
    // in flat memory, as `errors` analyzes it (nominal model only; a log
    // whose stamps go backwards is read whole, to be sorted).
    let big = calibration.is_none() && std::fs::metadata(log).is_ok_and(|m| m.len() > STREAM_ABOVE_BYTES);
    if big && let Some((data, rows)) = rrd::write_replay_streamed(log, options, align, rrd_path)? {
        return Ok((rows, notes(log, &data)));
    }
    // The replay draws every arm, so it keeps every arm's joints.
    let options = ReadOptions {
        keep_all_arms: true,
        ..options.clone()
    };
    let mut data = read_log(log, &options)?;
    let a = analyze(&data, align)?;
    data.warnings.extend(a.notes.iter().cloned());
    let calibrated = match calibration {
        Some((c, source)) => {
            let model = c.model_for(&data.robot, data.arm, &source.display().to_string())?;
            let analysis = analyze_with(&data, align, Some(&model))?;
            Some((analysis, model))
        }
        None => None,
    };
    let mut md = Vec::new();
    table::write(&a.rows, Format::Markdown, &mut md).context("formatting the error table")?;
    if let Some((c, _)) = &calibrated {
        md.extend_from_slice(b"\n\n**Calibrated model**\n\n");
        table::write(&c.rows, Format::Markdown, &mut md).context("formatting the error table")?;
    }
    rrd::write_replay(
        &data,
        &a,
        calibrated.as_ref().map(|(a, m)| (a, m)),
        &String::from_utf8_lossy(&md),
        rrd_path,
    )?;
    if a.association.dropped > 0 {
        eprintln!(
            "note: {} tracked samples outside the joint stream's time span were dropped",
            a.association.dropped
        );
    }
    Ok((a.rows, notes(log, &data)))
}

/// What a person should know about a replayed log: its warnings and what was lost.
fn notes(log: &std::path::Path, data: &LogData) -> Vec<String> {
    let mut notes = data.warnings.clone();
    if !data.report.complete {
        notes.push(format!(
            "{}: {}; replayed the {} complete chunks",
            log.display(),
            data.report
                .lost(data.start_ns)
                .unwrap_or_else(|| "the log has no summary (cut off)".into()),
            data.report.chunks
        ));
    }
    notes
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let calibration = super::calibrate::load(args.calibration.as_deref())?;
    let (_, notes) = replay(
        &args.log,
        &args.rrd,
        &args.analysis.read_options()?,
        args.analysis.align(),
        calibration.as_ref().map(|(c, p)| (c, p.as_path())),
    )?;
    eprintln!(
        "wrote {} (open it with: rerun {})",
        args.rrd.display(),
        args.rrd.display()
    );
    if !notes.is_empty() {
        return Err(DataSkipped(notes.join("; ")).into());
    }
    Ok(())
}
