//! A log replayed into a Rerun `.rrd` (the `rrd` feature): the analysis
//! runs here and the exporter writes what it is given, in memory or, for a
//! big log, in streamed passes.

use std::path::Path;

use cannula_model::calibration::CalibratedArm;

use super::{LoadedCalibration, notes_of, streamed};
use crate::metrics::{ErrorRow, analyze, analyze_with};
use crate::{Align, AnalyzeError, Format, ReadOptions, read_log, rrd, stream, table};

/// What a replay gives back: the nominal model's rows, the notes a person
/// must see (data lost or left out), and how many tracked samples lay
/// outside the joint stream's span (dropped, said but not a loss).
#[derive(Debug)]
pub struct Replayed {
    pub rows: Vec<ErrorRow>,
    pub notes: Vec<String>,
    pub dropped: usize,
}

/// Replays one log into the Rerun file `rrd_path`: the nominal model, and
/// the calibrated one beside it when a calibration is given. A log over
/// [`STREAM_ABOVE_BYTES`] is replayed in streamed passes in flat memory
/// ([`streamed`]), as [`rows_of`] analyzes it.
pub fn replay(
    log: &Path,
    rrd_path: &Path,
    options: &ReadOptions,
    align: Align,
    calibration: Option<&LoadedCalibration>,
) -> Result<Replayed, rrd::StreamedReplayError> {
    // The replay draws every arm, so it keeps every arm's joints.
    let options = ReadOptions {
        keep_all_arms: true,
        ..options.clone()
    };
    if streamed(log, &options, calibration) {
        let model = calibration.map(|c| c.model_for_path(log, &options)).transpose()?;
        if let Some(replayed) = replay_streamed(log, rrd_path, &options, align, model.as_ref())? {
            return Ok(replayed);
        }
    }
    let mut data = read_log(log, &options)?;
    let a = analyze(&data, align)?;
    data.warnings.extend(a.notes.iter().cloned());
    let calibrated = match calibration {
        Some(c) => {
            let model = c.model_for(&data)?;
            Some((analyze_with(&data, align, Some(&model))?, model))
        }
        None => None,
    };
    let md = replay_table(&a.rows, calibrated.as_ref().map(|(c, _)| c.rows.as_slice()), rrd_path)?;
    rrd::write_replay(&data, &a, calibrated.as_ref().map(|(a, m)| (a, m)), &md, rrd_path)?;
    Ok(Replayed {
        notes: notes_of(log, &data, "replayed"),
        dropped: a.association.dropped,
        rows: a.rows,
    })
}

/// [`replay`] in streamed passes, whatever the log's size: the
/// registration (the nominal model's, and the calibrated one's when
/// `calibrated` is given), then the samples, each handed to the Rerun writer
/// as it is measured. `None` when the log's stamps go backwards, which only
/// the in-memory path sorts.
pub fn replay_streamed(
    log: &Path,
    rrd_path: &Path,
    options: &ReadOptions,
    align: Align,
    calibrated: Option<&CalibratedArm>,
) -> Result<Option<Replayed>, rrd::StreamedReplayError> {
    // The replay draws every arm, so it keeps every arm's joints.
    let options = &ReadOptions {
        keep_all_arms: true,
        ..options.clone()
    };
    let Some(registered) = stream::register(log, options, align, None)? else {
        return Ok(None);
    };
    let registered_calibrated = match calibrated {
        Some(cal) => match stream::register(log, options, align, Some(cal))? {
            Some(r) => Some(r),
            None => return Ok(None),
        },
        None => None,
    };
    let writer = std::cell::RefCell::new(rrd::StreamedReplay::open(rrd_path, &registered, calibrated)?);
    let mut models = vec![&registered];
    models.extend(registered_calibrated.as_ref());
    let mut measured = stream::measure_all(
        log,
        options,
        &models,
        &mut |s| writer.borrow_mut().joints(s),
        &mut |k, a, tracked| match k {
            0 => writer.borrow_mut().tip(a, tracked),
            _ => writer.borrow_mut().calibrated_tip(a, tracked),
        },
    )?
    .into_iter();
    let (rows, notes) = measured.next().unwrap_or_default();
    let calibrated_rows = measured.next().map(|(rows, _)| rows);
    writer
        .into_inner()
        .finish(&replay_table(&rows, calibrated_rows.as_deref(), rrd_path)?)?;
    let stream::Registered { mut data, .. } = registered;
    data.warnings.extend(notes);
    Ok(Some(Replayed {
        notes: notes_of(log, &data, "replayed"),
        dropped: 0,
        rows,
    }))
}

/// The error table a replay shows (`errors/table`), Markdown: the nominal
/// model's rows, and the calibrated model's after them.
fn replay_table(
    nominal: &[ErrorRow],
    calibrated: Option<&[ErrorRow]>,
    rrd_path: &Path,
) -> Result<String, AnalyzeError> {
    let output = |e: table::TableError| AnalyzeError::Output {
        path: rrd_path.to_owned(),
        reason: format!("formatting the error table: {e}"),
    };
    let mut md = Vec::new();
    table::write(nominal, Format::Markdown, &mut md).map_err(output)?;
    if let Some(rows) = calibrated {
        md.extend_from_slice(b"\n\n**Calibrated model**\n\n");
        table::write(rows, Format::Markdown, &mut md).map_err(output)?;
    }
    Ok(String::from_utf8_lossy(&md).into_owned())
}
