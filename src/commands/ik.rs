//! `cannula ik`: joints that put one arm's tip at a point, within the limits,
//! nearest a start (`--from`, default home).

use std::path::PathBuf;

use anyhow::{Context, bail};
use cannula_model::ik::{IkOptions, IkSolver};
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
    let from = match &args.from {
        None => None,
        Some(text) => {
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
            Some(
                arm.joints
                    .iter()
                    .zip(values)
                    .map(|(j, v)| j.kind.from_display(v))
                    .collect::<Vec<f64>>(),
            )
        }
    };
    let calibrated = match cannula_analyzer::session::LoadedCalibration::load_if(args.calibration.as_deref())? {
        Some(cal) => Some(cal.for_arm(&robot, arm.index)?),
        None => None,
    };
    // With a calibration: the calibrated geometry, within the effective
    // joints' limits (the command limits through the static correction).
    let effective_arm = calibrated.as_ref().map(|c| c.effective_arm());
    let solved_arm = effective_arm.as_ref().unwrap_or(arm);
    let solver = IkSolver::new(solved_arm, IkOptions::default())?;
    let target_m = Vector3::new(args.x_mm, args.y_mm, args.z_mm) * 1e-3;
    let mut s = solver.solve(target_m, from.as_deref())?;
    // With a calibration, the solution is the effective joints; the commands
    // are what the calibrated model turns into them.
    let effective = calibrated.as_ref().map(|cal| {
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
    let shown = |q: &[f64]| -> serde_json::Map<String, serde_json::Value> {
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
    };
    let p_mm = s.position_m * 1e3;
    let residual_mm = s.residual_m * 1e3;
    if args.json {
        let joints = shown(&s.q);
        let mut out = json!({
            "arm": arm.index,
            "robot": robot.name,
            "joints": joints,
            "position_mm": [p_mm.x, p_mm.y, p_mm.z],
            "residual_mm": residual_mm,
            "iterations": s.iterations,
            "reached": s.reached,
        });
        if let Some(e) = &effective {
            out["effective_joints"] = json!(shown(e));
            out["calibration"] = json!(args.calibration.as_ref().map(|p| p.display().to_string()));
        }
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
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
        if let Some(e) = &effective {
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
            residual_mm,
            s.iterations
        );
    }
    if !s.reached {
        return Err(DataSkipped(format!(
            "arm {}: the target ({}, {}, {}) mm is out of reach within the joint limits; the nearest point found, \
             ({:.4}, {:.4}, {:.4}) mm, is {:.4} mm from it",
            arm.index, args.x_mm, args.y_mm, args.z_mm, p_mm.x, p_mm.y, p_mm.z, residual_mm
        ))
        .into());
    }
    Ok(())
}
