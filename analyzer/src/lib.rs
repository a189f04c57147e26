//! Analysis of `cannula` logs, and of any ROS 2 MCAP log with a JointState and
//! a PoseStamped topic: time association of the tracked and modelled tip,
//! registration, error metrics and tables (polars), in memory or streamed
//! ([`stream`]); the calibration fit ([`calibrate`]); the HTML report
//! ([`report`]); and Rerun export ([`rrd`]). [`session`] is what a command
//! calls: calibrations loaded, the streamed or in-memory pass chosen, rows
//! with their notes, replays.

pub mod analysis;
pub mod calibrate;
pub mod calibrated;
pub mod frames;
pub mod metrics;
pub mod report;
pub mod rows;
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
    #[error("{path}: no message could be read: {reason}")]
    Unreadable { path: PathBuf, reason: String },
    #[error("{path}: no {what} topic `{topic}` (the log has: {available}); name it with --{}-topic", if *what == "joint" { "joints" } else { "tip" })]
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
    #[error(
        "{path}: joint names on {topic} do not match the robot: missing {missing}; the log has [{found}]; map them with --joint-name JOINT=NAME"
    )]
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
    Registration { path: PathBuf, reason: String },
    #[error("{path}: calibration: {reason}")]
    Calibration { path: PathBuf, reason: String },
    #[error("{0}")]
    Usage(String),
    #[error("{path}: cannot write: {reason}")]
    Output { path: PathBuf, reason: String },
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
