//! `cannula calibrate`: fits lag, static models, hysteresis, coupling and
//! geometry to training logs, checks them on held-out logs, and writes the
//! calibration file that `errors` and `replay` take with `--calibration`.

use std::collections::BTreeSet;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use cannula_analyzer::calibrate::{CalibrateOptions, CalibrationResult, calibrate};
use cannula_analyzer::{LogData, ReadOptions, read_log};
use cannula_model::calibration::{Group, HysteresisModel, TipRmse};
use rayon::prelude::*;

use super::fixed;
use crate::analysis_args::AnalysisArgs;

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum HysteresisArg {
    /// Fit both, keep the one with the lower held-out error (or BIC without held-out logs).
    Auto,
    /// One centred play (backlash) per joint.
    Play,
    /// Prandtl–Ishlinskii: the input and three weighted plays per joint.
    Pi,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Training logs, or directories: every .mcap under them.
    #[arg(required = true)]
    logs: Vec<PathBuf>,
    /// The calibration file to write (TOML).
    #[arg(long)]
    out: PathBuf,
    /// Held-out logs to validate on (not fitted).
    #[arg(long, num_args = 1..)]
    validate: Vec<PathBuf>,
    /// What to fit: lag, static, hysteresis, coupling, geometry, registration
    /// (default: all but registration; registration too with --align tf|none).
    #[arg(long, value_delimiter = ',')]
    fit: Vec<String>,
    /// The hysteresis model.
    #[arg(long, value_enum, default_value = "auto")]
    hysteresis: HysteresisArg,
    /// Fit the tracked positions only (a 5-DoF sensor, or orientations not to be trusted).
    #[arg(long)]
    positions_only: bool,
    /// Print one JSON object on standard output.
    #[arg(long)]
    json: bool,
    /// Replace --out if it exists, and write it even when the calibrated
    /// model fits the training logs, or the held-out ones, worse than the
    /// nominal one.
    #[arg(long)]
    force: bool,
    #[command(flatten)]
    analysis: AnalysisArgs,
}

fn read_all(paths: &[PathBuf], options: &ReadOptions) -> anyhow::Result<Vec<LogData>> {
    paths
        .par_iter()
        .map(|p| read_log(p, options).map_err(anyhow::Error::from))
        .collect()
}

/// A parameter in the unit people read: m → mm, rad → deg.
fn shown(unit: &str, si: f64) -> (String, f64) {
    match unit {
        "m" => ("mm".into(), si * 1e3),
        "rad" => ("deg".into(), si.to_degrees()),
        "m/rad" => ("mm/rad".into(), si * 1e3),
        "s" => ("ms".into(), si * 1e3),
        u => (u.to_owned(), si),
    }
}

const NOT_EXCITED: &str = "not excited";
const ABSORBED: &str = "absorbed by the registration";

/// The names of the parameters whose status is `status`.
fn with_status<'a>(result: &'a CalibrationResult, status: &str) -> Vec<&'a str> {
    result
        .parameters
        .iter()
        .filter(|p| p.status == status)
        .map(|p| p.spec.name.as_str())
        .collect()
}

fn rmse_json(r: &TipRmse) -> serde_json::Value {
    serde_json::json!({"x_mm": r.x_mm, "y_mm": r.y_mm, "z_mm": r.z_mm, "norm_mm": r.norm_mm, "samples": r.samples})
}

fn to_json(result: &CalibrationResult, out: &Path) -> serde_json::Value {
    let c = &result.calibration;
    let before_after = |b: &cannula_model::calibration::BeforeAfter| serde_json::json!({"before": rmse_json(&b.before), "after": rmse_json(&b.after)});
    serde_json::json!({
        "out": out.display().to_string(),
        "robot": c.robot,
        "arm": c.arm,
        "joints": c.joints,
        "align": c.align,
        "lag_s": c.lag_s,
        "lag_seed_s": result.lag_seed_s,
        "motor_tau_s": result.model.motor_tau_s,
        "effective_delay_s": result.model.effective_delay_s(),
        "orientation_fitted": result.orientation_fitted,
        "hysteresis": c.hysteresis.as_str(),
        "hysteresis_chosen_by": c.hysteresis_chosen_by,
        "parameters": result.parameters.iter().map(|p| serde_json::json!({
            "name": p.spec.name, "value": p.value, "unit": p.spec.unit, "std": p.std,
            "nominal": p.spec.nominal, "group": p.spec.group.as_str(), "status": p.status,
        })).collect::<Vec<_>>(),
        "train": before_after(&c.errors.train),
        "validate": c.errors.validate.as_ref().map(before_after),
        "correlated": result.correlated.iter().map(|(a, b, r)| serde_json::json!({"a": a, "b": b, "correlation": r})).collect::<Vec<_>>(),
        "not_separable": result.combinations.iter().map(|c| serde_json::json!({
            "combination": c.text(),
            "terms": c.terms.iter().map(|(n, k)| serde_json::json!({"name": n, "coefficient": k})).collect::<Vec<_>>(),
            "std_typical_changes": c.std_scales,
        })).collect::<Vec<_>>(),
        "design": result.design.as_ref().map(|d| serde_json::json!({
            "parameters": d.parameters,
            "min_rms_mm": d.min_rms_mm,
            "mean_log10_rms_mm": d.mean_log10_rms_mm,
            "blind_directions": d.blind_directions,
            "weakest": d.weakest,
        })),
        "not_excited": with_status(result, NOT_EXCITED),
        "absorbed_by_registration": with_status(result, ABSORBED),
        "evaluations": result.iterations,
        "notes": result.notes,
    })
}

fn print_table(result: &CalibrationResult, out: Option<&Path>) {
    let c = &result.calibration;
    println!(
        "calibration of {} arm {} ({} joints, --align {}), hysteresis `{}` ({})",
        c.robot,
        c.arm,
        c.joints,
        c.align,
        c.hysteresis.as_str(),
        c.hysteresis_chosen_by
    );
    println!(
        "delay {} ms in all: {} ms pure, then a first-order lag of {} ms (cross-correlation seed {} ms)",
        fixed(result.model.effective_delay_s() * 1e3, 1),
        fixed(c.lag_s * 1e3, 1),
        fixed(result.model.motor_tau_s * 1e3, 1),
        fixed(result.lag_seed_s * 1e3, 0)
    );
    println!();
    println!(
        "| {:<42} | {:<7} | {:>10} | {:>10} | {:>9} | {:<11} |",
        "parameter", "unit", "nominal", "fitted", "± std", "status"
    );
    println!(
        "|{:-<44}|{:-<9}|{:->12}|{:->12}|{:->11}|{:-<13}|",
        "", "", "", "", "", ""
    );
    for p in result.parameters.iter().filter(|p| p.status != "not fitted") {
        let (unit, nominal) = shown(p.spec.unit, p.spec.nominal);
        let (_, value) = shown(p.spec.unit, p.value);
        let std = p.std.map_or("–".to_owned(), |s| fixed(shown(p.spec.unit, s).1, 4));
        println!(
            "| {:<42} | {:<7} | {:>10} | {:>10} | {:>9} | {:<11} |",
            p.spec.name,
            unit,
            fixed(nominal, 4),
            fixed(value, 4),
            std,
            p.status
        );
    }
    println!();
    println!("tip RMSE (mm)            |      x |      y |      z |   norm | samples");
    println!("-------------------------|--------|--------|--------|--------|--------");
    let row = |label: &str, r: &TipRmse| {
        println!(
            "{label:<24} | {:>6} | {:>6} | {:>6} | {:>6} | {}",
            fixed(r.x_mm, 3),
            fixed(r.y_mm, 3),
            fixed(r.z_mm, 3),
            fixed(r.norm_mm, 3),
            r.samples
        )
    };
    row("train, nominal", &c.errors.train.before);
    row("train, calibrated", &c.errors.train.after);
    if let Some(v) = &c.errors.validate {
        row("held out, nominal", &v.before);
        row("held out, calibrated", &v.after);
    }
    let not_excited = with_status(result, NOT_EXCITED);
    if !not_excited.is_empty() {
        println!();
        println!("not excited by these logs, left nominal: {}", not_excited.join(", "));
    }
    let absorbed = with_status(result, ABSORBED);
    if !absorbed.is_empty() {
        println!();
        println!(
            "absorbed by the registration (--align {}), left nominal: {} (each moves the tip by one constant vector, which registering the log takes whole)",
            c.align,
            absorbed.join(", ")
        );
    }
    if !result.correlated.is_empty() {
        println!();
        println!("correlated in these logs (|correlation| > 0.95):");
        for (a, b, r) in &result.correlated {
            println!("  {a} ~ {b} ({r:+.3})");
        }
    }
    if !result.combinations.is_empty() {
        println!();
        println!("not separable by these logs (combinations the data fix to no better than one typical change):");
        for c in &result.combinations {
            match c.std_scales {
                Some(s) => println!("  {} (± {s:.1} typical changes)", c.text()),
                None => println!("  {} (not fixed at all)", c.text()),
            }
        }
    }
    if let Some(d) = &result.design {
        println!();
        println!(
            "design: the {} parameters asked for, at the probe point; the least-seen combination moves the tip {} mm RMS per typical change ({}), {} direction(s) under {} mm",
            d.parameters,
            fixed(d.min_rms_mm, 5),
            d.weakest,
            d.blind_directions,
            cannula_analyzer::calibrate::EXCITATION_MM
        );
    }
    for n in &result.notes {
        println!("note: {n}");
    }
    println!();
    match out {
        Some(out) => println!("wrote {}", out.display()),
        None => println!("wrote nothing: the fit is worse than the nominal model (see below)"),
    }
}

fn write_atomically(path: &Path, text: &str) -> anyhow::Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let mut tmp = tempfile::NamedTempFile::new_in(dir).with_context(|| format!("writing {}", path.display()))?;
    std::io::Write::write_all(&mut tmp, text.as_bytes()).with_context(|| format!("writing {}", path.display()))?;
    tmp.persist(path)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.out.exists() && !args.force {
        bail!("{} exists; give --force to replace it", args.out.display());
    }
    let align = args.analysis.align();
    let groups: BTreeSet<Group> = if args.fit.is_empty() {
        CalibrateOptions::default_groups(align)
    } else {
        args.fit
            .iter()
            .map(|g| {
                Group::parse(g.trim()).with_context(|| {
                    format!(
                        "--fit {g}: expected some of {}",
                        Group::ALL.map(Group::as_str).join(", ")
                    )
                })
            })
            .collect::<anyhow::Result<_>>()?
    };
    let options = args.analysis.read_options()?;
    let train_paths = super::log_paths(&args.logs)?;
    let validate_paths = super::log_paths(&args.validate)?;
    let train = read_all(&train_paths, &options)?;
    let validate = read_all(&validate_paths, &options)?;
    // A log read only in part (cut off, a damaged chunk) still calibrates on
    // what it holds, and says so.
    let problems: Vec<String> = train_paths
        .iter()
        .zip(&train)
        .chain(validate_paths.iter().zip(&validate))
        .flat_map(|(p, d)| cannula_analyzer::session::read_notes(p, d))
        .collect();
    for p in &problems {
        eprintln!("warning: {p}");
    }
    let bar = std::io::stderr().is_terminal().then(|| {
        let bar = indicatif::ProgressBar::new_spinner();
        bar.set_style(
            indicatif::ProgressStyle::with_template("{spinner} calibrating: {msg} ({elapsed})")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner()),
        );
        bar.enable_steady_tick(std::time::Duration::from_millis(120));
        bar
    });
    let progress = |msg: &str| {
        if let Some(b) = &bar {
            b.set_message(msg.to_owned());
        }
    };
    let calibrate_options = CalibrateOptions {
        groups,
        align,
        hysteresis: match args.hysteresis {
            HysteresisArg::Auto => None,
            HysteresisArg::Play => Some(HysteresisModel::Play),
            HysteresisArg::Pi => Some(HysteresisModel::Pi),
        },
        orientation: !args.positions_only,
        cancel: None,
    };
    let result = calibrate(&train, &validate, &calibrate_options, &progress);
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let result = result?;
    let worse = result.worse_than_nominal();
    let written = worse.is_none() || args.force;
    if written {
        write_atomically(&args.out, &result.calibration.to_toml()?)?;
    }
    if args.json {
        let mut j = to_json(&result, &args.out);
        j["written"] = serde_json::json!(written);
        println!("{j}");
    } else {
        print_table(&result, written.then_some(args.out.as_path()));
    }
    let partly = (!problems.is_empty()).then(|| {
        format!(
            "; {} problem(s) reading the logs above: the fit used what could be read",
            problems.len()
        )
    });
    if let Some(what) = worse {
        let what = format!("{what}{}", partly.unwrap_or_default());
        if written {
            return Err(super::DataSkipped(format!("{what}; wrote {} anyway (--force)", args.out.display())).into());
        }
        return Err(super::DataSkipped(format!(
            "{what}; wrote no calibration (give --force to write it anyway)"
        ))
        .into());
    }
    if let Some(partly) = partly {
        return Err(super::DataSkipped(format!("wrote {}{partly}", args.out.display())).into());
    }
    Ok(())
}
