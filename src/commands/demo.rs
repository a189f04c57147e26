//! `cannula demo`: the paper's experiments on the twin, replayed to `.rrd`,
//! with tables laid out like the paper's Table I and the paper's values beside
//! the twin's.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use anyhow::Context;
use cannula_analyzer::{Align, ErrorRow, JointSource, ReadOptions};
use cannula_model::Robot;
use cannula_model::calibration::CalibratedArm;
use cannula_recorder::{RecordOptions, TwinConfig, protocol};

use cannula_analyzer::report::build::build;
use cannula_analyzer::session::{self, LoadedCalibration};

use super::fixed;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Where the logs and recordings go.
    #[arg(long, default_value = "cannula-demo")]
    out: PathBuf,
    /// Seed of the twin.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// A TOML file of twin parameters (SI, names as in docs/twin.md); the rest keep their defaults.
    #[arg(long, value_name = "FILE")]
    twin_config: Option<PathBuf>,
    /// Print the table as one JSON object on stdout instead.
    #[arg(long)]
    json: bool,
    /// Print the twin's parameters as TOML (the defaults, with --twin-config applied) and stop.
    #[arg(long)]
    show_twin_config: bool,
    /// Skip the calibration column (the twin's own rows only, in a third of the time).
    #[arg(long)]
    no_calibration: bool,
}

/// 2026-01-01T00:00:00Z: a fixed start so that the demo's files are reproducible.
const DEMO_START_NS: i64 = 1_767_225_600_000_000_000;

/// One row of the paper's Table I (and Section IV's joint static models): where
/// the twin's value comes from, and the paper's.
#[derive(Debug, Clone, Copy)]
pub struct PaperRow {
    pub label: &'static str,
    /// `tip` (Euclidean or per axis, mm) or `joint` (deg or mm).
    pub kind: &'static str,
    /// The protocol whose log gives the row.
    pub protocol: &'static str,
    /// `norm`, `x`, `y`, `z` for tips; the joint's name for joints.
    pub axis: &'static str,
    pub paper_rmse: f64,
    pub paper_mae: f64,
}

const fn row(
    label: &'static str,
    kind: &'static str,
    protocol: &'static str,
    axis: &'static str,
    paper_rmse: f64,
    paper_mae: f64,
) -> PaperRow {
    PaperRow {
        label,
        kind,
        protocol,
        axis,
        paper_rmse,
        paper_mae,
    }
}

/// The paper's rows: Table I (tip, mm; commanded joints) and the joint static
/// models of Section IV (measured joints; deg, insertion in mm).
pub const PAPER_ROWS: [PaperRow; 11] = [
    row("Proximal", "tip", "fk-proximal", "norm", 1.43, 0.99),
    row("Distal", "tip", "fk-distal", "norm", 1.09, 0.99),
    row("Rotational", "tip", "fk-rotation", "norm", 0.22, 0.21),
    row("Prismatic", "tip", "fk-insertion", "norm", 0.92, 0.82),
    row("Combined X", "tip", "combined", "x", 1.15, 0.84),
    row("Combined Y", "tip", "combined", "y", 3.15, 2.19),
    row("Combined Z", "tip", "combined", "z", 1.29, 1.05),
    row("Proximal", "joint", "proximal-sweep", "proximal", 1.10, 0.92),
    row("Distal", "joint", "distal-sweep", "distal", 4.38, 3.66),
    row("Rotational", "joint", "rotation-sweep", "rotation", 13.56, 10.27),
    row("Prismatic", "joint", "insertion-sweep", "insertion", 0.92, 0.82),
];

fn record(robot: &Robot, name: &str, dir: &Path, seed: u64, twin: &TwinConfig) -> anyhow::Result<PathBuf> {
    record_as(robot, name, &dir.join(format!("{name}.mcap")), seed, twin, None)
}

fn record_as(
    robot: &Robot,
    name: &str,
    out: &Path,
    seed: u64,
    twin: &TwinConfig,
    compensation: Option<cannula_model::calibration::CalibratedArm>,
) -> anyhow::Result<PathBuf> {
    let out = out.to_owned();
    let options = RecordOptions {
        allow_slew: false,
        compensation,
        protocol: protocol::resolve(name, robot, None)?,
        arm: None,
        seed,
        start_time_ns: DEMO_START_NS,
        realtime: false,
        out: out.clone(),
        overwrite: true,
        twin: twin.clone(),
        tap: None,
    };
    cannula_recorder::record(robot, &options, &AtomicBool::new(false), |_, _| {})
        .with_context(|| format!("recording {}", out.display()))?;
    Ok(out)
}

/// `report.html` of this seed's logs (not the held-out ones), with the
/// calibrated model beside the nominal one when there is a calibration.
fn demo_report(args: &Args, calibration: Option<&Path>) -> anyhow::Result<PathBuf> {
    let mut logs: Vec<PathBuf> = std::fs::read_dir(&args.out)
        .with_context(|| format!("listing {}", args.out.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    logs.sort();
    let loaded = LoadedCalibration::load_if(calibration)?;
    let built = build(
        &logs,
        &ReadOptions::default(),
        Align::Home,
        loaded.as_ref(),
        logs.len(),
        &|| {},
    )?;
    for p in &built.problems {
        eprintln!("note: {p}");
    }
    let out = args.out.join("report.html");
    eprintln!("{}", built.write(&out)?);
    Ok(out)
}

fn find<'a>(rows: &'a [ErrorRow], kind: &str, axis: &str) -> Option<&'a ErrorRow> {
    rows.iter()
        .find(|r| r.segment == "all" && r.kind == kind && r.axis == axis)
}

/// The held-out combined run against the desired trajectory, one tip axis
/// each: plain commands, commands pre-compensated for the calibration
/// (`record --calibration`) as the coil sees them, the true tip of the same
/// compensated motion (the twin with an ideal tracker), and what the
/// calibration predicts (its residual on the plain run).
struct CompensatedAxis {
    plain: ErrorRow,
    compensated: ErrorRow,
    true_tip: ErrorRow,
    predicted: ErrorRow,
}

type Compensation = Vec<CompensatedAxis>;

/// Records `identify` with the demo's seed and calibrates on it alone
/// (commanded joints), records the tip rows' runs again with the next seed,
/// and returns each tip row of the calibrated model on those held-out runs,
/// the calibration's path and the compensated combined run's rows.
fn calibrated_held_out(
    args: &Args,
    twin: &TwinConfig,
) -> anyhow::Result<(Vec<Option<ErrorRow>>, PathBuf, Compensation)> {
    let robot = Robot::three_arm_tool();
    let options = ReadOptions::default();
    let identify = record(&robot, protocol::identify::NAME, &args.out, args.seed, twin)?;
    let train = vec![cannula_analyzer::read_log(&identify, &options)?];
    let held_dir = args.out.join(format!("held-out-seed{}", args.seed + 1));
    std::fs::create_dir_all(&held_dir).with_context(|| format!("creating {}", held_dir.display()))?;
    let mut tip_protocols: Vec<&str> = PAPER_ROWS
        .iter()
        .filter(|r| r.kind == "tip")
        .map(|r| r.protocol)
        .collect();
    tip_protocols.dedup();
    let held: Vec<PathBuf> = tip_protocols
        .iter()
        .map(|p| record(&robot, p, &held_dir, args.seed + 1, twin))
        .collect::<anyhow::Result<_>>()?;
    let combined = cannula_analyzer::read_log(&held_dir.join("combined.mcap"), &options)?;
    let cal_options = cannula_analyzer::calibrate::CalibrateOptions {
        groups: cannula_analyzer::calibrate::CalibrateOptions::default_groups(Align::Home),
        align: Align::Home,
        // `auto` chooses `play` on the twin; fitting only that keeps the demo quick.
        hysteresis: Some(cannula_model::calibration::HysteresisModel::Play),
        orientation: true,
        cancel: None,
    };
    let result = cannula_analyzer::calibrate::calibrate(&train, &[combined], &cal_options, &|_| {})?;
    let cal_path = args.out.join("calibration.toml");
    std::fs::write(&cal_path, result.calibration.to_toml()?)
        .with_context(|| format!("writing {}", cal_path.display()))?;
    // The held-out combined run again, its commands pre-compensated.
    let compensated = record_as(
        &robot,
        "combined",
        &held_dir.join("combined-compensated.mcap"),
        args.seed + 1,
        twin,
        Some(result.model.clone()),
    )?;
    // The same compensated motion on the twin with an ideal tracker: its
    // tracked pose is the true tip (the coil of the default twin sits 1 mm
    // beside it, tilted).
    let true_tip = record_as(
        &robot,
        "combined",
        &held_dir.join("combined-compensated-ideal-tracker.mcap"),
        args.seed + 1,
        &twin.with_ideal_tracker(),
        Some(result.model.clone()),
    )?;
    let tip_rows = |log: &Path, joints: JointSource, model: Option<&CalibratedArm>| -> anyhow::Result<Vec<ErrorRow>> {
        let data = cannula_analyzer::read_log(
            log,
            &ReadOptions {
                joints,
                ..Default::default()
            },
        )?;
        Ok(cannula_analyzer::analyze_with(&data, Align::Home, model)?
            .rows
            .into_iter()
            .filter(|r| r.segment == "all" && r.kind == "tip")
            .collect())
    };
    let plain = held_dir.join("combined.mcap");
    let compensation: Compensation = tip_rows(&plain, JointSource::Commanded, None)?
        .into_iter()
        .zip(tip_rows(&compensated, JointSource::Desired, None)?)
        .zip(tip_rows(&true_tip, JointSource::Desired, None)?)
        .zip(tip_rows(&plain, JointSource::Commanded, Some(&result.model))?)
        .map(|(((plain, compensated), true_tip), predicted)| CompensatedAxis {
            plain,
            compensated,
            true_tip,
            predicted,
        })
        .collect();
    let mut out: Vec<Option<ErrorRow>> = vec![None; PAPER_ROWS.len()];
    for (log, name) in held.iter().zip(&tip_protocols) {
        let data = cannula_analyzer::read_log(log, &options)?;
        let a = cannula_analyzer::analyze_with(&data, Align::Home, Some(&result.model))?;
        for (i, r) in PAPER_ROWS.iter().enumerate() {
            if r.protocol == *name && r.kind == "tip" {
                out[i] = find(&a.rows, r.kind, r.axis).cloned();
            }
        }
    }
    Ok((out, cal_path, compensation))
}

/// Records every protocol the paper's rows need, replays each to `.rrd`, and
/// returns each row's twin values (None where a log gave no such row).
fn measure(args: &Args, twin: &TwinConfig) -> anyhow::Result<(Vec<Option<ErrorRow>>, Vec<String>)> {
    let robot = Robot::three_arm_tool();
    let mut notes = Vec::new();
    let mut out: Vec<Option<ErrorRow>> = vec![None; PAPER_ROWS.len()];
    let mut protocols: Vec<&str> = PAPER_ROWS.iter().map(|r| r.protocol).collect();
    protocols.dedup();
    for name in protocols {
        let joints = if PAPER_ROWS.iter().any(|r| r.protocol == name && r.kind == "joint") {
            JointSource::Measured
        } else {
            JointSource::Commanded
        };
        let options = ReadOptions {
            joints,
            ..Default::default()
        };
        let log = record(&robot, name, &args.out, args.seed, twin)?;
        let replayed = session::replay(&log, &log.with_extension("rrd"), &options, Align::Home, None)?;
        let rows = replayed.rows;
        notes.extend(replayed.notes);
        for (i, r) in PAPER_ROWS.iter().enumerate() {
            if r.protocol == name {
                out[i] = find(&rows, r.kind, r.axis).cloned();
            }
        }
    }
    Ok((out, notes))
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let twin = match &args.twin_config {
        Some(p) => TwinConfig::from_file(p)?,
        None => TwinConfig::default(),
    };
    if args.show_twin_config {
        print!("{}", twin.to_toml());
        return Ok(());
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let (rows, notes) = measure(&args, &twin)?;
    for n in &notes {
        eprintln!("note: {n}");
    }
    let (calibrated, cal_path, compensation) = if args.no_calibration {
        (vec![None; PAPER_ROWS.len()], None, Vec::new())
    } else {
        let (rows, path, compensation) = calibrated_held_out(&args, &twin)?;
        (rows, Some(path), compensation)
    };
    if args.json {
        let json: Vec<serde_json::Value> = PAPER_ROWS
            .iter()
            .zip(&rows)
            .map(|(p, r)| {
                serde_json::json!({
                    "row": p.label,
                    "kind": p.kind,
                    "protocol": p.protocol,
                    "axis": p.axis,
                    "unit": r.as_ref().map(|r| r.unit.clone()),
                    "paper_rmse": p.paper_rmse,
                    "paper_mae": p.paper_mae,
                    "rmse": r.as_ref().map(|r| r.rmse),
                    "mae": r.as_ref().map(|r| r.mae),
                    "samples": r.as_ref().map(|r| r.samples),
                })
            })
            .collect();
        let mut json = json;
        for (v, c) in json.iter_mut().zip(&calibrated) {
            v["calibrated_held_out_rmse"] = serde_json::json!(c.as_ref().map(|r| r.rmse));
            v["calibrated_held_out_mae"] = serde_json::json!(c.as_ref().map(|r| r.mae));
        }
        let compensated: Vec<serde_json::Value> = compensation
            .iter()
            .map(|c| {
                serde_json::json!({
                    "axis": c.plain.axis,
                    "plain_rmse_mm": c.plain.rmse,
                    "compensated_rmse_mm": c.compensated.rmse,
                    "plain_mae_mm": c.plain.mae,
                    "compensated_mae_mm": c.compensated.mae,
                    "true_tip_rmse_mm": c.true_tip.rmse,
                    "predicted_rmse_mm": c.predicted.rmse,
                })
            })
            .collect();
        println!(
            "{}",
            serde_json::json!({ "seed": args.seed, "rows": json, "compensated_held_out": compensated })
        );
        return Ok(());
    }
    let report = demo_report(&args, cal_path.as_deref())?;
    print_tables(&rows, &calibrated, args.seed + 1);
    print_compensation(&compensation, args.seed + 1);
    if let Some(p) = &cal_path {
        println!("Calibration (fitted on this seed's `identify` run): {}", p.display());
    }
    println!("Logs and recordings are in {}/. Open one with:", args.out.display());
    println!("  rerun {}", args.out.join("combined.rrd").display());
    println!("The report with the paper's figures: {}", report.display());
    println!("Tables of any log: cannula errors {}", args.out.display());
    Ok(())
}

/// The held-out combined run with plain and compensated commands, against
/// the desired trajectory, and the change; the compensated motion's true tip
/// and the calibration's prediction beside them.
fn print_compensation(rows: &Compensation, seed: u64) {
    if rows.is_empty() {
        return;
    }
    println!();
    println!(
        "Compensated commands (record --calibration): Combined, seed {seed}, tip error against the desired joints, mm"
    );
    println!(
        "{:<8} {:>13}   {:>13}   {:>7}   {:>8}   {:>9}",
        "", "plain", "compensated", "change", "true tip", "predicted"
    );
    println!(
        "{:<8} {:>6} {:>6}   {:>6} {:>6}   {:>7}   {:>8}   {:>9}",
        "axis", "RMSE", "MAE", "RMSE", "MAE", "RMSE", "RMSE", "RMSE"
    );
    for c in rows {
        let change = if c.plain.rmse > 0.0 {
            100.0 * (c.compensated.rmse / c.plain.rmse - 1.0)
        } else {
            0.0
        };
        println!(
            "{:<8} {:>6} {:>6}   {:>6} {:>6}   {:>6}%   {:>8}   {:>9}",
            c.plain.axis,
            fixed(c.plain.rmse, 2),
            fixed(c.plain.mae, 2),
            fixed(c.compensated.rmse, 2),
            fixed(c.compensated.mae, 2),
            fixed(change, 0),
            fixed(c.true_tip.rmse, 2),
            fixed(c.predicted.rmse, 2),
        );
    }
    println!(
        "(compensated: the tracked coil, which sits 1 mm beside the tip and tilted; true tip: the same motion \
         on the twin with an ideal tracker; predicted: the calibrated model's error on the plain run)"
    );
}

fn print_tables(rows: &[Option<ErrorRow>], calibrated: &[Option<ErrorRow>], held_out_seed: u64) {
    let cell = |r: &Option<ErrorRow>, f: fn(&ErrorRow) -> f64| r.as_ref().map_or("–".to_owned(), |r| fixed(f(r), 2));
    let line = |p: &PaperRow, r: &Option<ErrorRow>, unit: &str| {
        println!(
            "{:<12} {:>6} {:>6}   {:>6} {:>6}  {unit:<4}  {:>7}",
            p.label,
            fixed(p.paper_rmse, 2),
            fixed(p.paper_mae, 2),
            cell(r, |r| r.rmse),
            cell(r, |r| r.mae),
            r.as_ref().map_or("–".to_owned(), |r| r.samples.to_string()),
        );
    };
    println!("Kinematic model (tip error, mm): align home, commanded joints");
    println!("{:<12} {:>13}   {:>13}   {:>17}", "", "paper", "twin", "calibrated,");
    println!(
        "{:<12} {:>13}   {:>13}   {:>17}",
        "",
        "",
        "",
        format!("held out (seed {held_out_seed})")
    );
    println!(
        "{:<12} {:>6} {:>6}   {:>6} {:>6}   {:>8} {:>8}",
        "Experiment", "RMSE", "MAE", "RMSE", "MAE", "RMSE", "MAE"
    );
    for ((p, r), c) in PAPER_ROWS
        .iter()
        .zip(rows)
        .zip(calibrated)
        .filter(|((p, _), _)| p.kind == "tip")
    {
        println!(
            "{:<12} {:>6} {:>6}   {:>6} {:>6}   {:>8} {:>8}  mm",
            p.label,
            fixed(p.paper_rmse, 2),
            fixed(p.paper_mae, 2),
            cell(r, |r| r.rmse),
            cell(r, |r| r.mae),
            cell(c, |r| r.rmse),
            cell(c, |r| r.mae),
        );
    }
    println!();
    println!("Joint static models: align home, measured joints");
    println!("{:<12} {:>13}   {:>13}", "", "paper", "twin");
    println!(
        "{:<12} {:>6} {:>6}   {:>6} {:>6}  unit  samples",
        "Joint", "RMSE", "MAE", "RMSE", "MAE"
    );
    for (p, r) in PAPER_ROWS.iter().zip(rows).filter(|(p, _)| p.kind == "joint") {
        let unit = r.as_ref().map_or("", |r| if r.unit == "mm" { "mm" } else { "deg" });
        line(p, r, unit);
    }
    println!();
    println!("Single-joint tip rows are the Euclidean tip error of the FK step runs; Combined rows per axis.");
    println!("Paper: Table I and Section IV of the reference paper; twin: this seed's run.");
    if calibrated.iter().any(Option::is_some) {
        println!(
            "Calibrated: `cannula calibrate` on this seed's `identify` run (the identification protocol, `cannula protocols`), evaluated on runs recorded with seed {held_out_seed}."
        );
    }
}
