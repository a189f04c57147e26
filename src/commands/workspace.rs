//! `cannula workspace`: each arm's reachable extents over its joint limits.

use std::path::PathBuf;

use cannula_model::{WorkspaceSampling, workspace_extents};
use serde_json::json;

use super::{fixed, load_robot};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Robot description file (default: the built-in three-arm tool).
    #[arg(long)]
    robot: Option<PathBuf>,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
    /// Also write each arm's reachable workspace as a Rerun point cloud (the paper's Fig. 5).
    #[arg(long)]
    rrd: Option<PathBuf>,
}

fn mm(v: [f64; 3]) -> [f64; 3] {
    v.map(|x| x * 1e3)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let robot = load_robot(args.robot.as_deref())?;
    let w = workspace_extents(&robot, &WorkspaceSampling::default());
    if let Some(path) = &args.rrd {
        // A finer grid than the extents need, for a dense cloud.
        let cloud = WorkspaceSampling {
            insertion_steps: 9,
            rotation_steps: 73,
            bend_steps: 13,
        };
        let n = cannula_analyzer::rrd::write_workspace(&robot, &cloud, path)?;
        eprintln!(
            "wrote {n} workspace points to {} (open it with: rerun {})",
            path.display(),
            path.display()
        );
    }
    if args.json {
        let arms: Vec<_> = w
            .arms
            .iter()
            .map(|a| json!({"arm": a.arm, "extents_mm": mm(a.extents_m()), "min_mm": mm(a.min_m), "max_mm": mm(a.max_m)}))
            .collect();
        let out = json!({
            "robot": robot.name,
            "extents_mm": mm(w.extents_m()),
            "min_mm": mm(w.min_m),
            "max_mm": mm(w.max_m),
            "arms": arms,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!("{}: tip workspace over the joint limits, robot base frame", robot.name);
    println!();
    println!(
        "  {:<8} {:>9} {:>9} {:>9}   {:>9} {:>9} {:>9}   {:>9} {:>9} {:>9}",
        "", "dx (mm)", "dy (mm)", "dz (mm)", "min x", "min y", "min z", "max x", "max y", "max z"
    );
    let row = |name: String, e: [f64; 3], lo: [f64; 3], hi: [f64; 3]| {
        let f = |v: [f64; 3]| v.map(|x| fixed(x * 1e3, 2));
        let (e, lo, hi) = (f(e), f(lo), f(hi));
        println!(
            "  {name:<8} {:>9} {:>9} {:>9}   {:>9} {:>9} {:>9}   {:>9} {:>9} {:>9}",
            e[0], e[1], e[2], lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]
        );
    };
    for a in &w.arms {
        row(format!("arm {}", a.arm), a.extents_m(), a.min_m, a.max_m);
    }
    row("all".to_owned(), w.extents_m(), w.min_m, w.max_m);
    Ok(())
}
