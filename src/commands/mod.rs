//! One module per command, each an `Args` struct and a `run`.

use std::path::Path;

use anyhow::Context;
use cannula_model::Robot;

pub mod calibrate;
pub mod demo;
pub mod emulate;
pub mod errors;
pub mod fk;
pub mod ik;
pub mod info;
pub mod protocols;
pub mod record;
pub mod recover;
pub mod replay;
pub mod report;
pub mod send;
pub mod workspace;

/// The command finished, but some data was skipped or lost (exit code 3).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct DataSkipped(pub String);

/// Every `.mcap` log a command was given: the files, and every log under the
/// directories; a directory without one is an error.
pub fn log_paths(inputs: &[std::path::PathBuf]) -> anyhow::Result<Vec<std::path::PathBuf>> {
    let mut out = Vec::new();
    for p in inputs {
        let found = cannula_analyzer::collect_logs(p).with_context(|| format!("listing {}", p.display()))?;
        if found.is_empty() {
            anyhow::bail!("{} holds no .mcap logs", p.display());
        }
        out.extend(found);
    }
    Ok(out)
}

/// The robot file at `path`, or the built-in three-arm tool.
pub fn load_robot(path: Option<&Path>) -> anyhow::Result<Robot> {
    match path {
        Some(p) => Robot::from_file(p).with_context(|| format!("loading robot file {}", p.display())),
        None => Ok(Robot::three_arm_tool()),
    }
}

/// Formats a number in mm or degrees for tables: fixed decimals, no `-0.000`.
pub fn fixed(value: f64, decimals: usize) -> String {
    let s = format!("{value:.decimals$}");
    if s.trim_start_matches('-').chars().all(|c| c == '0' || c == '.') {
        s.trim_start_matches('-').to_owned()
    } else {
        s
    }
}
