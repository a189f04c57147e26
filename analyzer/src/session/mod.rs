//! What a command needs to analyze logs, in one place: a calibration
//! loaded and checked against each log's robot, the choice between the
//! in-memory and the streamed pass, a log's rows with what a person must
//! know of it, and a log replayed into a Rerun file. `errors`, `report`,
//! `replay`, `demo`, `calibrate`, `record` and `ik` call these; no command
//! calls another.

use std::path::{Path, PathBuf};

use cannula_model::calibration::{CalibratedArm, Calibration};

use crate::metrics::{ErrorRow, error_rows_with};
use crate::{Align, AnalyzeError, JointSource, LogData, ReadOptions, read_log, stream};

#[cfg(feature = "rrd")]
mod replay;
#[cfg(feature = "rrd")]
pub use replay::{Replayed, replay, replay_streamed};

/// Logs larger than this (bytes) are analyzed in two streamed passes; their
/// samples would take about 1.3× the file size in memory.
pub const STREAM_ABOVE_BYTES: u64 = 64 * 1024 * 1024;

/// A calibration file, read and parsed, with where it came from.
#[derive(Debug, Clone)]
pub struct LoadedCalibration {
    pub calibration: Calibration,
    pub path: PathBuf,
}

impl LoadedCalibration {
    /// Reads and checks the calibration file at `path`.
    pub fn load(path: &Path) -> Result<LoadedCalibration, AnalyzeError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| AnalyzeError::Usage(format!("reading calibration {}: {e}", path.display())))?;
        let calibration = Calibration::from_toml_str(&text, &path.display().to_string())
            .map_err(|e| AnalyzeError::Usage(e.to_string()))?;
        Ok(LoadedCalibration {
            calibration,
            path: path.to_owned(),
        })
    }

    /// [`LoadedCalibration::load`] of `path`, if one is given.
    pub fn load_if(path: Option<&Path>) -> Result<Option<LoadedCalibration>, AnalyzeError> {
        path.map(LoadedCalibration::load).transpose()
    }

    /// The calibrated model of arm `arm` (1-based) of `robot`, for commands
    /// that move it (`record --calibration`, `ik --calibration`).
    pub fn for_arm(&self, robot: &cannula_model::Robot, arm: usize) -> Result<CalibratedArm, AnalyzeError> {
        self.calibration
            .model_for(robot, arm, &self.path.display().to_string())
            .map_err(|source| AnalyzeError::CalibrationFile {
                path: self.path.clone(),
                source,
            })
    }

    /// The calibrated model for the log `data`'s robot and arm; an error
    /// naming both when the calibration was made for another.
    pub fn model_for(&self, data: &LogData) -> Result<CalibratedArm, AnalyzeError> {
        self.model_for_log(&data.path, &data.robot, data.arm)
    }

    /// [`LoadedCalibration::model_for`] the log at `log`, of robot `robot`
    /// and arm `arm`, before it is read (the streamed passes need it from
    /// the first sample).
    fn model_for_log(
        &self,
        log: &Path,
        robot: &cannula_model::Robot,
        arm: usize,
    ) -> Result<CalibratedArm, AnalyzeError> {
        self.calibration
            .model_for(robot, arm, &self.path.display().to_string())
            .map_err(|e| AnalyzeError::Usage(format!("{}: {e}", log.display())))
    }

    /// The calibrated model for the log at `path`, read as `options` say.
    fn model_for_path(&self, path: &Path, options: &ReadOptions) -> Result<CalibratedArm, AnalyzeError> {
        let (robot, arm) = stream::robot_for(path, options)?;
        self.model_for_log(path, &robot, arm)
    }
}

/// The calibrated model of `calibration` for the log `data`, if one is given.
pub fn model_for(
    calibration: Option<&LoadedCalibration>,
    data: &LogData,
) -> Result<Option<CalibratedArm>, AnalyzeError> {
    calibration.map(|c| c.model_for(data)).transpose()
}

/// Whether the log at `path` is analyzed in two streamed passes rather than
/// read whole: a log over [`STREAM_ABOVE_BYTES`], with the nominal model or
/// a calibrated one. A compensated run's desired joints against its
/// calibration (the tracked tip placed by it, against the compensation's
/// aim) are compared in memory.
pub fn streamed(path: &Path, options: &ReadOptions, calibration: Option<&LoadedCalibration>) -> bool {
    let compensated = calibration.is_some() && options.joints == JointSource::Desired;
    !compensated && std::fs::metadata(path).is_ok_and(|m| m.len() > STREAM_ABOVE_BYTES)
}

/// What the tables read of a log: no log times, which only a replay draws.
fn for_tables(options: &ReadOptions) -> ReadOptions {
    ReadOptions {
        skip_log_times: true,
        ..options.clone()
    }
}

/// One log's error rows, with what was read of it (its warnings carry the
/// rows' notes). Memory per log is bounded whatever its length: a log over
/// [`STREAM_ABOVE_BYTES`] is analyzed in two streamed passes in flat memory,
/// unless its stamps go backwards (then it is read whole, to be sorted).
/// The data returned has no log times ([`ReadOptions::skip_log_times`]).
pub fn rows_of(
    path: &Path,
    options: &ReadOptions,
    align: Align,
    calibration: Option<&LoadedCalibration>,
) -> Result<(LogData, Vec<ErrorRow>), AnalyzeError> {
    let in_memory = || -> Result<_, AnalyzeError> {
        let mut data = read_log(path, &for_tables(options))?;
        let model = model_for(calibration, &data)?;
        let (rows, notes) = error_rows_with(&data, align, model.as_ref())?;
        data.warnings.extend(notes);
        Ok((data, rows))
    };
    if streamed(path, options, calibration) {
        let model = calibration.map(|c| c.model_for_path(path, options)).transpose()?;
        match stream::error_rows(path, options, align, model.as_ref())? {
            Some(done) => Ok(done),
            None => in_memory(),
        }
    } else {
        in_memory()
    }
}

/// One log's rows of a calibrated model with the nominal model's beside
/// them ([`rows_beside_nominal`]).
#[derive(Debug)]
pub struct Beside {
    /// What was read of the log (its warnings carry the rows' notes).
    pub data: LogData,
    /// The calibrated model's rows.
    pub rows: Vec<ErrorRow>,
    /// The nominal model's rows, or why it alone could not be registered.
    pub nominal: Result<Vec<ErrorRow>, AnalyzeError>,
}

/// [`rows_of`] of a calibrated model, and the nominal model's rows of the
/// same log: read once for both, or (over [`STREAM_ABOVE_BYTES`]) streamed
/// twice for each, in flat memory.
pub fn rows_beside_nominal(
    path: &Path,
    options: &ReadOptions,
    align: Align,
    calibration: &LoadedCalibration,
) -> Result<Beside, AnalyzeError> {
    if streamed(path, options, Some(calibration)) {
        let model = calibration.model_for_path(path, options)?;
        if let Some((data, rows)) = stream::error_rows(path, options, align, Some(&model))? {
            let nominal = stream::error_rows(path, options, align, None)
                .map(|done| done.map(|(_, rows)| rows).unwrap_or_default());
            return Ok(Beside { data, rows, nominal });
        }
    }
    let mut data = read_log(path, &for_tables(options))?;
    let model = calibration.model_for(&data)?;
    let (rows, notes) = error_rows_with(&data, align, Some(&model))?;
    let nominal = error_rows_with(&data, align, None).map(|(rows, _)| rows);
    data.warnings.extend(notes);
    Ok(Beside { data, rows, nominal })
}

/// What a person should know about a log that was read: its warnings (each
/// naming the log) and what was lost.
pub fn read_notes(path: &Path, data: &LogData) -> Vec<String> {
    notes_of(path, data, "analyzed")
}

/// The notes of [`read_notes`], with `done` (analyzed, replayed) saying what
/// was made of the complete chunks of a cut-off log.
pub(crate) fn notes_of(path: &Path, data: &LogData, done: &str) -> Vec<String> {
    let mut notes: Vec<String> = data
        .warnings
        .iter()
        .map(|w| format!("{}: {w}", path.display()))
        .collect();
    if !data.report.complete {
        notes.push(format!(
            "{}: {}; {done} the {} complete chunks ({} messages){}",
            path.display(),
            data.report
                .lost(data.start_ns)
                .unwrap_or_else(|| "the log has no summary (cut off)".into()),
            data.report.chunks,
            data.report.messages,
            data.report
                .last_log_time_ns
                .map(|t| format!(", up to {:.3} s", (t - data.start_ns) as f64 * 1e-9))
                .unwrap_or_default()
        ));
    }
    notes
}
