//! `cannula protocols`: the built-in protocols that fit a robot, with
//! duration and segments; `--write NAME --out FILE` writes one as a protocol
//! file to edit.

use std::path::PathBuf;

use anyhow::Context;
use cannula_recorder::protocol;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The robot file (default: the built-in three-arm tool): `identify` is
    /// generated for it, and only the protocols its joints fit are listed.
    #[arg(long, value_name = "FILE")]
    robot: Option<PathBuf>,
    /// The arm `identify` is generated for.
    #[arg(long, default_value_t = 1)]
    arm: usize,
    /// Write this protocol as a protocol file (TOML, mm and degrees) to --out.
    #[arg(long, value_name = "NAME", requires = "out")]
    write: Option<String>,
    /// Where --write puts the file.
    #[arg(long, value_name = "FILE", requires = "write")]
    out: Option<PathBuf>,
    /// Replace --out if it exists.
    #[arg(long)]
    force: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let robot = super::load_robot(args.robot.as_deref())?;
    robot.arm(args.arm).with_context(|| format!("--arm {}", args.arm))?;
    if let (Some(name), Some(out)) = (&args.write, &args.out) {
        anyhow::ensure!(
            args.force || !out.exists(),
            "{} exists; give --force to replace it",
            out.display()
        );
        let p = protocol::resolve(name, &robot, Some(args.arm))?;
        let text = format!(
            "# Written by `cannula protocols --write {name}`. Edit it and record it with:\n\
             # cannula record --protocol THIS.toml --out LOG.mcap\n{}",
            protocol::to_toml(&p, &robot)?
        );
        std::fs::write(out, text).with_context(|| format!("writing {}", out.display()))?;
        eprintln!(
            "wrote {} ({:.0} s, arm {}); record it with: cannula record --protocol {}{} --out LOG.mcap",
            out.display(),
            p.duration_s,
            p.arm,
            out.display(),
            args.robot
                .as_ref()
                .map(|r| format!(" --robot {}", r.display()))
                .unwrap_or_default()
        );
        return Ok(());
    }
    println!(
        "{:<16} {:>9}  {:<4}  description / segments",
        "protocol", "duration", "arm"
    );
    for p in protocol::builtin_for(&robot, args.arm)? {
        println!(
            "{:<16} {:>7.0} s  {:<4}  {}",
            p.name, p.duration_s, p.arm, p.description
        );
        let segments: Vec<String> = p
            .segments
            .iter()
            .map(|s| format!("{} {:.0}–{:.0} s", s.name, s.start_s, s.end_s))
            .collect();
        println!("{:<16} {:>9}  {:<4}  {}", "", "", "", segments.join(", "));
    }
    println!();
    println!(
        "A protocol file (TOML) of timed waypoints per joint works too: see fixtures/protocols/, or write one of these with --write NAME --out FILE."
    );
    Ok(())
}
