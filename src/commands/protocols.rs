//! `cannula protocols`: the built-in protocols with duration and segments.

use cannula_recorder::protocol;

#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    println!(
        "{:<16} {:>9}  {:<4}  description / segments",
        "protocol", "duration", "arm"
    );
    for p in protocol::builtin() {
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
    println!("A protocol file (TOML) of timed waypoints per joint works too: see fixtures/protocols/.");
    Ok(())
}
