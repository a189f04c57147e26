//! The report of many logs: each read once and drawn, or for an archive
//! first tabled and only the worst drawn, then the page.

use std::path::{Path, PathBuf};

use rayon::prelude::*;

use super::html::{OverviewRow, Page, render};
use super::{LogReport, log_report};
use crate::session::{LoadedCalibration, model_for, read_notes, rows_beside_nominal, rows_of};
use crate::{Align, AnalyzeError, ErrorRow, ReadOptions, analyze_with, read_log};

/// What became of one log.
enum Outcome {
    Drawn(Box<LogReport>),
    /// The rows, and with a calibration the nominal model's beside them.
    Rows(Vec<ErrorRow>, Vec<ErrorRow>),
    Failed(String),
}

/// One log read once, analyzed with the nominal model (and the calibrated
/// one), and turned into its section.
fn draw(
    path: &Path,
    options: &ReadOptions,
    align: Align,
    calibration: Option<&LoadedCalibration>,
) -> Result<(LogReport, Vec<String>), AnalyzeError> {
    let mut data = read_log(path, options)?;
    let nominal = analyze_with(&data, align, None)?;
    let calibrated = match model_for(calibration, &data)? {
        Some(model) => Some(analyze_with(&data, align, Some(&model))?),
        None => None,
    };
    let shown = calibrated.as_ref().unwrap_or(&nominal);
    let rows = shown.rows.clone();
    data.warnings.extend(shown.notes.iter().cloned());
    let notes = read_notes(path, &data);
    Ok((log_report(&data, &nominal, calibrated.as_ref(), rows), notes))
}

fn outcome_of(result: Result<(LogReport, Vec<String>), AnalyzeError>) -> (Outcome, Vec<String>) {
    match result {
        Ok((r, notes)) => (Outcome::Drawn(Box::new(r)), notes),
        Err(e) => (Outcome::Failed(e.to_string()), Vec::new()),
    }
}

/// A report page, and what went into it.
#[derive(Debug)]
pub struct Built {
    pub html: String,
    pub logs: usize,
    pub drawn: usize,
    /// No log could be analyzed: the page is only the problems.
    pub nothing_analyzed: bool,
    /// What could not be read or analyzed, one line each.
    pub problems: Vec<String>,
}

/// The report of `paths`: figures of at most `figures` logs.
pub fn build(
    paths: &[PathBuf],
    options: &ReadOptions,
    align: Align,
    calibration: Option<&LoadedCalibration>,
    figures: usize,
    progress: &(dyn Fn() + Sync),
) -> Result<Built, AnalyzeError> {
    // A few logs are read once and drawn; an archive is first tabled, then
    // only the logs to draw are read again.
    let draw_every_log = paths.len() <= figures;
    let mut outcomes: Vec<(Outcome, Vec<String>)> = paths
        .par_iter()
        .map(|path| {
            let out = if draw_every_log {
                outcome_of(draw(path, options, align, calibration))
            } else {
                let tabled = match calibration {
                    Some(c) => {
                        rows_beside_nominal(path, options, align, c).and_then(|b| Ok((b.data, b.rows, b.nominal?)))
                    }
                    None => rows_of(path, options, align, None).map(|(d, r)| (d, r, Vec::new())),
                };
                match tabled {
                    Ok((data, rows, nominal)) => (Outcome::Rows(rows, nominal), read_notes(path, &data)),
                    Err(e) => (Outcome::Failed(e.to_string()), Vec::new()),
                }
            };
            progress();
            out
        })
        .collect();
    let mut overview: Vec<OverviewRow> = paths
        .iter()
        .zip(&outcomes)
        .map(|(path, (outcome, _))| {
            let shown = path.display().to_string();
            match outcome {
                Outcome::Drawn(r) if calibration.is_some() => OverviewRow::compared(&shown, &r.rows, &r.nominal_rows),
                Outcome::Drawn(r) => OverviewRow::of(&shown, &r.rows),
                Outcome::Rows(rows, nominal) if calibration.is_some() => OverviewRow::compared(&shown, rows, nominal),
                Outcome::Rows(rows, _) => OverviewRow::of(&shown, rows),
                Outcome::Failed(reason) => OverviewRow {
                    problem: Some(reason.clone()),
                    ..OverviewRow::of(&shown, &[])
                },
            }
        })
        .collect();
    // The logs to draw: every one, or the worst by tip RMSE, worst first.
    let mut chosen: Vec<usize> = (0..paths.len())
        .filter(|&i| !matches!(outcomes[i].0, Outcome::Failed(_)))
        .collect();
    let mut summary = None;
    if !draw_every_log {
        chosen.sort_by(|&a, &b| {
            let (x, y) = (overview[a].rmse_norm_mm(), overview[b].rmse_norm_mm());
            y.partial_cmp(&x).unwrap_or_else(|| x.is_nan().cmp(&y.is_nan()))
        });
        chosen.truncate(figures);
        summary = Some(format!(
            "{} logs: the figures are of the {} with the largest whole-log tip RMSE, worst first; \
             the overview lists every log. `--figures N` draws more (each drawn log adds about 0.3 MB to the page).",
            paths.len(),
            chosen.len()
        ));
        let drawn: Vec<(Outcome, Vec<String>)> = chosen
            .par_iter()
            .map(|&i| outcome_of(draw(&paths[i], options, align, calibration)))
            .collect();
        for (&i, (outcome, _)) in chosen.iter().zip(drawn) {
            outcomes[i].0 = outcome;
        }
    }
    let mut problems = Vec::new();
    for (path, (outcome, notes)) in paths.iter().zip(&outcomes) {
        problems.extend(notes.iter().cloned());
        if let Outcome::Failed(reason) = outcome {
            problems.push(if reason.contains(&path.display().to_string()) {
                reason.clone()
            } else {
                format!("{}: {reason}", path.display())
            });
        }
    }
    let mut sections = Vec::new();
    for &i in &chosen {
        if let Outcome::Drawn(r) = &outcomes[i].0 {
            overview[i].anchor = Some(format!("log-{i}"));
            sections.push((**r).clone());
        }
    }
    let nothing = sections.is_empty() && overview.iter().all(|o| o.problem.is_some());
    let settings = format!(
        "align {}, joints {}, model {}",
        align.as_str(),
        options.joints.as_str(),
        match calibration {
            Some(c) => format!("calibrated ({}) beside the nominal one", c.path.display()),
            None => "nominal (the robot file's)".into(),
        }
    );
    let page = Page {
        settings,
        overview: &overview,
        sections: &sections,
        summary,
        problems: &problems,
    };
    let html = render(&page).map_err(AnalyzeError::Usage)?;
    Ok(Built {
        html,
        logs: paths.len(),
        drawn: sections.len(),
        problems,
        nothing_analyzed: nothing,
    })
}

impl Built {
    /// Writes the page to `out`; says what was written, for a person.
    pub fn write(&self, out: &Path) -> Result<String, AnalyzeError> {
        std::fs::write(out, &self.html).map_err(|e| AnalyzeError::Output {
            path: out.to_owned(),
            reason: e.to_string(),
        })?;
        Ok(format!(
            "wrote {} ({} KB): {} log(s), figures of {}",
            out.display(),
            self.html.len().div_ceil(1024),
            self.logs,
            self.drawn
        ))
    }
}
