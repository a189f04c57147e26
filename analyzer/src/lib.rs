//! Analysis of `cannula` logs, and of any ROS 2 MCAP log with a JointState and
//! a PoseStamped topic: time association of the tracked and modelled tip,
//! registration, error metrics and tables (Parquet through arrow-rs, with the
//! `parquet` feature), in memory or streamed
//! ([`stream`]); the calibration fit ([`calibrate`]); the HTML report
//! ([`report`]); and Rerun export ([`rrd`]). [`session`] is what a command
//! calls: calibrations loaded, the streamed or in-memory pass chosen, rows
//! with their notes, replays.

pub mod analysis;
pub mod calibrate;
pub mod calibrated;
pub mod frames;
pub mod metrics;
mod parts;
pub mod report;
pub mod rows;
#[cfg(feature = "rrd")]
pub mod rrd;
pub mod session;
pub mod stream;
pub mod table;

use std::path::{Path, PathBuf};

pub use analysis::Align;
pub use frames::{JointSource, LogData, ReadOptions, read_log, read_log_bytes};
pub use metrics::{ErrorRow, LogAnalysis, Stats, analyze, analyze_with, error_rows_with};
pub use rows::Rows;
pub use table::Format;

/// Errors of analysis, each naming the log.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AnalyzeError {
    #[error(transparent)]
    Read(#[from] cannula_schema::ReadError),
    #[error("robot: {0}")]
    Robot(cannula_model::ModelError),
    #[error("{path}: the log has no messages")]
    Empty { path: PathBuf },
    #[error("cancelled")]
    Cancelled,
    #[error("{path}: no message could be read: {reason}")]
    Unreadable { path: PathBuf, reason: String },
    #[error("{path}: no {what} topic `{topic}` (the log has: {available})")]
    MissingTopic {
        path: PathBuf,
        topic: String,
        what: &'static str,
        available: String,
    },
    #[error("{path}: topic `{topic}` has type {found}, expected {expected}")]
    WrongType {
        path: PathBuf,
        topic: String,
        found: String,
        expected: &'static str,
    },
    #[error("{path}: joint names on {topic} do not match the robot: missing {missing}; the log has [{found}]")]
    JointNames {
        path: PathBuf,
        topic: String,
        missing: String,
        found: String,
    },
    #[error("{path}: no valid samples on {topic}")]
    NoSamples { path: PathBuf, topic: String },
    #[error("{path}: no tracked sample lies within the joint stream's time span")]
    NoOverlap { path: PathBuf },
    #[error("{path}: registration: {reason}")]
    Registration { path: PathBuf, reason: Unregistered },
    /// A joint-name mapping names a joint the arm does not have.
    #[error("the joint name mapping {key}=…: arm {arm} has no joint `{key}` (it has: {has})")]
    UnknownJoint { key: String, arm: usize, has: String },
    /// A calibration file that does not fit the robot or arm it is used for.
    #[error("calibration {path}: {source}")]
    CalibrationFile {
        path: PathBuf,
        #[source]
        source: cannula_model::calibration::CalibrationError,
    },
    #[error("{path}: calibration: {reason}")]
    Calibration { path: PathBuf, reason: String },
    #[error("{0}")]
    Usage(String),
    #[error("{path}: cannot write: {reason}")]
    Output { path: PathBuf, reason: String },
}

/// Why a log could not be registered onto the model (`align`).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum Unregistered {
    /// `Align::Tf` on a log without the static transform.
    #[error("the log has no /tf_static transform between `base` and `reference`")]
    NoStaticTransform,
    /// `Align::Rigid` with fewer than three associated samples.
    #[error("a rigid fit needs at least 3 associated samples, got {0}")]
    TooFewForRigid(u64),
    #[error("no joint samples")]
    NoJointSamples,
    /// `Align::Home` on a log whose joints move before the tracker reports.
    #[error("no tracked samples before the joints first move, so there is no home to register on")]
    NoHome,
    /// Anything else, said in words.
    #[error("{0}")]
    Other(String),
}

/// Every `.mcap` file under `path` (sorted), or `path` itself if it is a file.
pub fn collect_logs(path: &Path) -> std::io::Result<Vec<PathBuf>> {
    if !path.is_dir() {
        return Ok(vec![path.to_owned()]);
    }
    let mut out = Vec::new();
    let mut stack = vec![path.to_owned()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir)? {
            let p = entry?.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|e| e == "mcap") {
                out.push(p);
            }
        }
    }
    out.sort();
    Ok(out)
}
