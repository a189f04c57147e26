//! `cannula report`: one self-contained HTML page with each log's Table I
//! rows and the paper's figures (Figs. 8–10), and for several logs a sortable
//! overview.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use cannula_analyzer::report::html::{OverviewRow, Page, render};
use cannula_analyzer::report::{LogReport, log_report};
use cannula_analyzer::{Align, AnalyzeError, ErrorRow, ReadOptions, analyze_with, read_log};
use cannula_model::calibration::Calibration;
use rayon::prelude::*;

use super::DataSkipped;
use super::analysis_args::AnalysisArgs;
use super::errors::{model_for, progress_bar, rows_of};
use super::read_notes;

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
    calibration: Option<(&Calibration, &Path)>,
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
pub struct Built {
    pub html: String,
    pub logs: usize,
    pub drawn: usize,
    /// What could not be read or analyzed, one line each.
    pub problems: Vec<String>,
}

/// The report of `paths`: figures of at most `figures` logs.
pub fn build(
    paths: &[PathBuf],
    options: &ReadOptions,
    align: Align,
    calibration: Option<(&Calibration, &Path)>,
    figures: usize,
) -> anyhow::Result<Built> {
    // A few logs are read once and drawn; an archive is first tabled, then
    // only the logs to draw are read again.
    let draw_every_log = paths.len() <= figures;
    let bar = progress_bar(true, paths.len(), "analyzing");
    let mut outcomes: Vec<(Outcome, Vec<String>)> = paths
        .par_iter()
        .map(|path| {
            let out = if draw_every_log {
                outcome_of(draw(path, options, align, calibration))
            } else {
                let nominal = || match calibration {
                    Some(_) => rows_of(path, options, align, None).map(|(_, rows)| rows),
                    None => Ok(Vec::new()),
                };
                match rows_of(path, options, align, calibration).and_then(|(d, r)| Ok((d, r, nominal()?))) {
                    Ok((data, rows, nominal)) => (Outcome::Rows(rows, nominal), read_notes(path, &data)),
                    Err(e) => (Outcome::Failed(e.to_string()), Vec::new()),
                }
            };
            if let Some(bar) = &bar {
                bar.inc(1);
            }
            out
        })
        .collect();
    if let Some(bar) = bar {
        bar.finish_and_clear();
    }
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
    if sections.is_empty() && overview.iter().all(|o| o.problem.is_some()) {
        for p in &problems {
            eprintln!("warning: {p}");
        }
        bail!("no log could be analyzed ({} tried)", paths.len());
    }
    let settings = format!(
        "align {}, joints {}, model {}",
        align.as_str(),
        options.joints.as_str(),
        match calibration {
            Some((_, p)) => format!("calibrated ({}) beside the nominal one", p.display()),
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
    let html = render(&page).map_err(anyhow::Error::msg)?;
    Ok(Built {
        html,
        logs: paths.len(),
        drawn: sections.len(),
        problems,
    })
}

/// Writes the page to `out` and says so.
pub fn write(built: &Built, out: &Path) -> anyhow::Result<()> {
    std::fs::write(out, &built.html).with_context(|| format!("writing {}", out.display()))?;
    eprintln!(
        "wrote {} ({} KB): {} log(s), figures of {}",
        out.display(),
        built.html.len().div_ceil(1024),
        built.logs,
        built.drawn
    );
    Ok(())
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
    let loaded = super::calibrate::load(args.calibration.as_deref())?;
    let calibration = loaded.as_ref().map(|(c, p)| (c, p.as_path()));
    let options = args.analysis.read_options()?;
    let built = build(&paths, &options, args.analysis.align(), calibration, args.figures)?;
    for p in &built.problems {
        eprintln!("warning: {p}");
    }
    write(&built, &args.out)?;
    if !built.problems.is_empty() {
        return Err(DataSkipped(format!(
            "{} problem(s) above; the report holds what could be read",
            built.problems.len()
        ))
        .into());
    }
    Ok(())
}
