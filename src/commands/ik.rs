//! `cannula ik`: joints that put one arm's tip at a point, within the limits,
//! nearest a start (`--from`, default home).

use std::path::PathBuf;

use anyhow::{Context, bail};
use cannula_model::calibration::CalibratedArm;
use cannula_model::ik::{IkError, IkOptions, IkSolution, IkSolver};
use cannula_model::{Arm, Robot};
use nalgebra::Vector3;
use serde_json::json;

use super::{DataSkipped, fixed, load_robot};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Arm number (1-based).
    #[arg(long)]
    arm: usize,
    /// Target tip position in the robot base frame, mm (as `fk` prints it).
    #[arg(long, allow_negative_numbers = true)]
    x_mm: f64,
    #[arg(long, allow_negative_numbers = true)]
    y_mm: f64,
    #[arg(long, allow_negative_numbers = true)]
    z_mm: f64,
    /// The start, and the joints the answer stays nearest: one value per
    /// joint in the arm's order (insertion mm, rotation, proximal, distal
    /// degrees), comma-separated. Default: home.
    #[arg(long, value_name = "I,R,P,D", allow_negative_numbers = true)]
    from: Option<String>,
    /// Robot description file (default: the built-in three-arm tool).
    #[arg(long)]
    robot: Option<PathBuf>,
    /// A calibration file (`cannula calibrate --out`): solve on the calibrated
    /// geometry, and give the joints to command, the static correction
    /// inverted (from rest: the plays pass their input through), beside the
    /// effective joints they become.
    #[arg(long, value_name = "CAL.toml")]
    calibration: Option<PathBuf>,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let robot = load_robot(args.robot.as_deref())?;
    let arm = robot.arm(args.arm)?;
    let from = args.from.as_deref().map(|text| parse_from(text, arm)).transpose()?;
    let calibrated = match cannula_analyzer::session::LoadedCalibration::load_if(args.calibration.as_deref())? {
        Some(cal) => Some(cal.for_arm(&robot, arm.index)?),
        None => None,
    };
    let target_m = Vector3::new(args.x_mm, args.y_mm, args.z_mm) * 1e-3;
    let (s, effective) = solve(arm, calibrated.as_ref(), target_m, from.as_deref())?;
    if args.json {
        print_json(&args, &robot, arm, &s, effective.as_deref())?;
    } else {
        print_table(&args, &robot, arm, &s, effective.as_deref());
    }
    if !s.reached {
        let p_mm = s.position_m * 1e3;
        return Err(DataSkipped(format!(
            "arm {}: the target ({}, {}, {}) mm is out of reach within the joint limits; the nearest point found, \
             ({:.4}, {:.4}, {:.4}) mm, is {:.4} mm from it",
            arm.index,
            args.x_mm,
            args.y_mm,
            args.z_mm,
            p_mm.x,
            p_mm.y,
            p_mm.z,
            s.residual_m * 1e3
        ))
        .into());
    }
    Ok(())
}

/// `--from I,R,P,D` (display units) as SI joints of `arm`.
fn parse_from(text: &str, arm: &Arm) -> anyhow::Result<Vec<f64>> {
    let values: Vec<f64> = text
        .split(',')
        .map(|v| {
            v.trim()
                .parse::<f64>()
                .with_context(|| format!("--from {text}: `{}` is not a number", v.trim()))
        })
        .collect::<anyhow::Result<_>>()?;
    if values.len() != arm.joints.len() {
        bail!(
            "--from {text}: arm {} has {} joints ({}), got {} values",
            arm.index,
            arm.joints.len(),
            arm.joint_names().join(", "),
            values.len()
        );
    }
    Ok(arm
        .joints
        .iter()
        .zip(values)
        .map(|(j, v)| j.kind.from_display(v))
        .collect())
}

/// The solution for `target_m`; with a calibration, its joints are the
/// commands and the effective joints they become come beside them.
fn solve(
    arm: &Arm,
    calibrated: Option<&CalibratedArm>,
    target_m: Vector3<f64>,
    from: Option<&[f64]>,
) -> anyhow::Result<(IkSolution, Option<Vec<f64>>)> {
    // With a calibration: the calibrated geometry, within the effective
    // joints' limits (the command limits through the static correction).
    let effective_arm = calibrated.map(|c| c.effective_arm());
    let solved_arm = effective_arm.as_ref().unwrap_or(arm);
    let solver = IkSolver::new(solved_arm, IkOptions::default())?;
    let mut s = solver.solve(target_m, from).map_err(|e| match e {
        IkError::From(why) => anyhow::anyhow!("--from: {why}"),
        other => other.into(),
    })?;
    // With a calibration, the solution is the effective joints; the commands
    // are what the calibrated model turns into them.
    let effective = calibrated.map(|cal| {
        let lo: Vec<f64> = arm.joints.iter().map(|j| j.min).collect();
        let hi: Vec<f64> = arm.joints.iter().map(|j| j.max).collect();
        let wanted = s.q.clone();
        s.q = cal.command_for(&mut cal.rest_state(), &wanted, &lo, &hi);
        // What the commands become, and where that puts the tip: the
        // coupling may leave them a little off what was solved.
        let effective = cal.effective_joints(std::slice::from_ref(&s.q));
        s.position_m = cal.arm.kinematics().tip_pose(&effective).translation.vector;
        s.residual_m = (s.position_m - target_m).norm();
        s.reached = s.residual_m <= 1e-9;
        effective
    });
    Ok((s, effective))
}

/// Joints keyed `<name>_<unit>` in display units.
fn shown(arm: &Arm, q: &[f64]) -> serde_json::Map<String, serde_json::Value> {
    arm.joints
        .iter()
        .zip(q)
        .map(|(j, v)| {
            (
                format!("{}_{}", j.name, j.kind.display_unit()),
                json!(j.kind.to_display(*v)),
            )
        })
        .collect()
}

fn print_json(args: &Args, robot: &Robot, arm: &Arm, s: &IkSolution, effective: Option<&[f64]>) -> anyhow::Result<()> {
    let p_mm = s.position_m * 1e3;
    let mut out = json!({
        "arm": arm.index,
        "robot": robot.name,
        "joints": shown(arm, &s.q),
        "position_mm": [p_mm.x, p_mm.y, p_mm.z],
        "residual_mm": s.residual_m * 1e3,
        "iterations": s.iterations,
        "reached": s.reached,
    });
    if let Some(e) = effective {
        out["effective_joints"] = json!(shown(arm, e));
        out["calibration"] = json!(args.calibration.as_ref().map(|p| p.display().to_string()));
    }
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}

fn print_table(args: &Args, robot: &Robot, arm: &Arm, s: &IkSolution, effective: Option<&[f64]>) {
    let p_mm = s.position_m * 1e3;
    println!(
        "{} arm {}: joints for the tip at ({}, {}, {}) mm",
        robot.name, arm.index, args.x_mm, args.y_mm, args.z_mm
    );
    println!();
    println!("  {:<12} {:>12}   limits", "joint", "value");
    for (j, v) in arm.joints.iter().zip(&s.q) {
        let unit = j.kind.display_unit();
        let shown = |x: f64| fixed(j.kind.to_display(x), 4);
        println!(
            "  {:<12} {:>12}   {} .. {} {unit}",
            j.name,
            format!("{} {unit}", shown(*v)),
            shown(j.min),
            shown(j.max)
        );
    }
    if let Some(e) = effective {
        println!();
        println!("  the calibrated model turns these commands into the effective joints");
        for (j, v) in arm.joints.iter().zip(e) {
            let unit = j.kind.display_unit();
            println!(
                "  {:<12} {:>12}",
                j.name,
                format!("{} {unit}", fixed(j.kind.to_display(*v), 4))
            );
        }
    }
    println!();
    println!(
        "  tip (mm)     x {}  y {}  z {}   off the target by {:.2e} mm, {} iterations",
        fixed(p_mm.x, 4),
        fixed(p_mm.y, 4),
        fixed(p_mm.z, 4),
        s.residual_m * 1e3,
        s.iterations
    );
}
