//! `cannula fk`: the tip pose of one arm for given joint values.

use std::path::PathBuf;

use anyhow::Context;
use cannula_model::{Arm, ModelError, Robot};
use nalgebra::Isometry3;
use serde_json::json;

use super::{fixed, load_robot};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Arm number (1-based).
    #[arg(long)]
    arm: usize,
    /// Insertion, mm.
    #[arg(long, allow_negative_numbers = true)]
    insertion_mm: Option<f64>,
    /// Rotation about the arm axis, degrees.
    #[arg(long, allow_negative_numbers = true)]
    rotation_deg: Option<f64>,
    /// Proximal bend, degrees.
    #[arg(long, allow_negative_numbers = true)]
    proximal_deg: Option<f64>,
    /// Distal bend, degrees.
    #[arg(long, allow_negative_numbers = true)]
    distal_deg: Option<f64>,
    /// Any joint by its name in the robot file, NAME=VALUE in mm (insertion
    /// joints) or degrees (others). Repeatable.
    #[arg(long = "joint", value_name = "NAME=VALUE", allow_negative_numbers = true)]
    joints: Vec<String>,
    /// Robot description file (default: the built-in three-arm tool).
    #[arg(long)]
    robot: Option<PathBuf>,
    /// Clamp joint values into the limits instead of refusing them.
    #[arg(long)]
    clamp: bool,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let robot = load_robot(args.robot.as_deref())?;
    let arm = robot.arm(args.arm)?;
    let mut q = joints_of(&args, arm)?;
    if args.clamp {
        clamp_and_say(arm, &mut q);
    }
    arm.check_limits(&q)?;
    let pose = arm.kinematics().tip_pose(&q);
    if args.json {
        print_json(&robot, arm, &q, &pose)
    } else {
        print_table(&robot, arm, &q, &pose);
        Ok(())
    }
}

/// The joints the flags name (display units), SI, in the arm's order; the
/// rest at zero.
fn joints_of(args: &Args, arm: &Arm) -> anyhow::Result<Vec<f64>> {
    let mut named: Vec<(String, f64)> = [
        ("insertion", args.insertion_mm),
        ("rotation", args.rotation_deg),
        ("proximal", args.proximal_deg),
        ("distal", args.distal_deg),
    ]
    .into_iter()
    .filter_map(|(n, v)| v.map(|v| (n.to_owned(), v)))
    .collect();
    for spec in &args.joints {
        let (name, value) = spec
            .split_once('=')
            .with_context(|| format!("--joint {spec}: expected NAME=VALUE"))?;
        let value: f64 = value
            .trim()
            .parse()
            .with_context(|| format!("--joint {spec}: `{value}` is not a number"))?;
        named.push((name.trim().to_owned(), value));
    }
    let mut q = vec![0.0; arm.joints.len()];
    for (name, shown) in &named {
        let Some(i) = arm.joint_index(name) else {
            return Err(ModelError::NoSuchJoint {
                arm: arm.index,
                joint: name.clone(),
                available: arm.joint_names().join(", "),
            }
            .into());
        };
        q[i] = arm.joints[i].kind.from_display(*shown);
    }
    Ok(q)
}

/// `q` within the arm's limits, with a note of each joint changed: a
/// clamped pose is not the one asked for.
fn clamp_and_say(arm: &Arm, q: &mut [f64]) {
    let asked = q.to_vec();
    arm.clamp(q);
    for ((joint, a), c) in arm.joints.iter().zip(&asked).zip(q.iter()) {
        if a != c {
            let (unit, shown) = (joint.kind.display_unit(), |v: f64| joint.kind.to_display(v));
            eprintln!(
                "note: arm {} {} = {} {unit} clamped to its limit, {} {unit}",
                arm.index,
                joint.name,
                super::fixed(shown(*a), 3),
                super::fixed(shown(*c), 3)
            );
        }
    }
}

fn print_json(robot: &Robot, arm: &Arm, q: &[f64], pose: &Isometry3<f64>) -> anyhow::Result<()> {
    let p_mm = pose.translation.vector * 1e3;
    let m = pose.rotation.to_rotation_matrix().into_inner();
    let rotation: Vec<[f64; 3]> = (0..3).map(|i| [m[(i, 0)], m[(i, 1)], m[(i, 2)]]).collect();
    let joints: serde_json::Map<String, serde_json::Value> = arm
        .joints
        .iter()
        .zip(q)
        .map(|(j, v)| {
            (
                format!("{}_{}", j.name, j.kind.display_unit()),
                json!(j.kind.to_display(*v)),
            )
        })
        .collect();
    let out = json!({
        "arm": arm.index,
        "robot": robot.name,
        "position_mm": [p_mm.x, p_mm.y, p_mm.z],
        "rotation": rotation,
        "joints": joints,
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}

fn print_table(robot: &Robot, arm: &Arm, q: &[f64], pose: &Isometry3<f64>) {
    let p_mm = pose.translation.vector * 1e3;
    let m = pose.rotation.to_rotation_matrix().into_inner();
    println!("{} arm {}: tip frame in the robot base frame", robot.name, arm.index);
    println!();
    println!("  {:<12} {:>12}   limits", "joint", "value");
    for (j, v) in arm.joints.iter().zip(q) {
        let unit = j.kind.display_unit();
        let shown = |x: f64| fixed(j.kind.to_display(x), 3);
        let value = format!("{} {unit}", shown(*v));
        println!(
            "  {:<12} {:>12}   {} .. {} {unit}",
            j.name,
            value,
            shown(j.min),
            shown(j.max)
        );
    }
    println!();
    println!(
        "  position (mm)   x {:>10}   y {:>10}   z {:>10}",
        fixed(p_mm.x, 4),
        fixed(p_mm.y, 4),
        fixed(p_mm.z, 4)
    );
    println!(
        "  rotation        [{} {} {}]",
        fixed(m[(0, 0)], 5),
        fixed(m[(0, 1)], 5),
        fixed(m[(0, 2)], 5)
    );
    println!(
        "                  [{} {} {}]",
        fixed(m[(1, 0)], 5),
        fixed(m[(1, 1)], 5),
        fixed(m[(1, 2)], 5)
    );
    println!(
        "                  [{} {} {}]",
        fixed(m[(2, 0)], 5),
        fixed(m[(2, 1)], 5),
        fixed(m[(2, 2)], 5)
    );
}
