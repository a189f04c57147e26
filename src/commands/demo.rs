//! `cannula demo`: the paper's experiments on the twin, replayed to `.rrd`,
//! with tables laid out like the paper's Table I.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use anyhow::Context;
use cannula_analyzer::{Align, ErrorRow, JointSource, ReadOptions};
use cannula_model::Robot;
use cannula_recorder::{RecordOptions, TwinConfig, protocol};

use super::fixed;
use super::replay::replay;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Where the logs and recordings go.
    #[arg(long, default_value = "cannula-demo")]
    out: PathBuf,
    /// Seed of the twin.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

/// 2026-01-01T00:00:00Z: a fixed start so that the demo's files are reproducible.
const DEMO_START_NS: i64 = 1_767_225_600_000_000_000;

fn record(robot: &Robot, name: &str, dir: &Path, seed: u64) -> anyhow::Result<PathBuf> {
    let out = dir.join(format!("{name}.mcap"));
    let options = RecordOptions {
        protocol: protocol::resolve(name)?,
        arm: None,
        seed,
        start_time_ns: DEMO_START_NS,
        realtime: false,
        out: out.clone(),
        overwrite: true,
        twin: TwinConfig::default(),
        tap: None,
    };
    cannula_recorder::record(robot, &options, &AtomicBool::new(false), |_, _| {})
        .with_context(|| format!("recording {}", out.display()))?;
    Ok(out)
}

fn find<'a>(rows: &'a [ErrorRow], kind: &str, axis: &str) -> Option<&'a ErrorRow> {
    rows.iter()
        .find(|r| r.segment == "all" && r.kind == kind && r.axis == axis)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let robot = Robot::three_arm_tool();
    let commanded = ReadOptions {
        joints: JointSource::Commanded,
        ..Default::default()
    };
    let measured = ReadOptions {
        joints: JointSource::Measured,
        ..Default::default()
    };
    let mut table1: Vec<(String, Option<ErrorRow>)> = Vec::new();
    let mut notes = Vec::new();
    for (label, name) in [
        ("Proximal", "fk-proximal"),
        ("Distal", "fk-distal"),
        ("Rotational", "fk-rotation"),
        ("Prismatic", "fk-insertion"),
    ] {
        let log = record(&robot, name, &args.out, args.seed)?;
        let (rows, n) = replay(&log, &log.with_extension("rrd"), &commanded, Align::Home)?;
        notes.extend(n);
        table1.push((label.to_owned(), find(&rows, "tip", "norm").cloned()));
    }
    let log = record(&robot, "combined", &args.out, args.seed)?;
    let (rows, n) = replay(&log, &log.with_extension("rrd"), &commanded, Align::Home)?;
    notes.extend(n);
    for axis in ["x", "y", "z"] {
        table1.push((
            format!("Combined {}", axis.to_uppercase()),
            find(&rows, "tip", axis).cloned(),
        ));
    }
    let mut joint_table: Vec<(String, String, Option<ErrorRow>)> = Vec::new();
    for (label, name, joint) in [
        ("Proximal", "proximal-sweep", "proximal"),
        ("Distal", "distal-sweep", "distal"),
        ("Rotational", "rotation-sweep", "rotation"),
        ("Prismatic", "insertion-sweep", "insertion"),
    ] {
        let log = record(&robot, name, &args.out, args.seed)?;
        let (rows, n) = replay(&log, &log.with_extension("rrd"), &measured, Align::Home)?;
        notes.extend(n);
        let row = find(&rows, "joint", joint).cloned();
        let unit = row
            .as_ref()
            .map_or("", |r| if r.unit == "mm" { "mm" } else { "deg" })
            .to_owned();
        joint_table.push((label.to_owned(), unit, row));
    }
    let cell = |r: &Option<ErrorRow>, f: fn(&ErrorRow) -> f64| r.as_ref().map_or("–".to_owned(), |r| fixed(f(r), 2));
    println!("Kinematic model (tip, mm)          Joint static models");
    println!("align home, commanded joints       align home, measured joints");
    println!();
    println!(
        "{:<12} {:>6} {:>6}           {:<11} {:>6} {:>6}  unit",
        "Experiment", "RMSE", "MAE", "Joint", "RMSE", "MAE"
    );
    for (i, (label, row)) in table1.iter().enumerate() {
        let right = joint_table
            .get(i)
            .map(|(l, unit, r)| format!("{:<11} {:>6} {:>6}  {unit}", l, cell(r, |r| r.rmse), cell(r, |r| r.mae)))
            .unwrap_or_default();
        let line = format!(
            "{:<12} {:>6} {:>6}           {right}",
            label,
            cell(row, |r| r.rmse),
            cell(row, |r| r.mae)
        );
        println!("{}", line.trim_end());
    }
    println!();
    println!("Single-joint rows are the Euclidean tip error of the FK step runs; Combined rows per axis.");
    for n in &notes {
        eprintln!("note: {n}");
    }
    println!("Logs and recordings are in {}/. Open one with:", args.out.display());
    println!("  rerun {}", args.out.join("combined.rrd").display());
    println!("Tables of any log: cannula errors {}", args.out.display());
    Ok(())
}
