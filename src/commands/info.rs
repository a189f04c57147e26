//! `cannula info`: what a log holds.

use std::path::PathBuf;

use cannula_schema::LogReader;

use super::DataSkipped;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The log.
    log: PathBuf,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let reader = LogReader::open(&args.log)?;
    let info = reader.info()?;
    println!("log        {} ({} bytes)", args.log.display(), reader.len_bytes());
    println!(
        "written by {} (profile {})",
        if info.library.is_empty() { "?" } else { &info.library },
        info.profile
    );
    match &info.metadata {
        Some(m) => {
            println!("format     {}", m.format_version);
            println!(
                "protocol   {}{}",
                m.protocol,
                m.arm.map(|a| format!(" on arm {a}")).unwrap_or_default()
            );
            println!(
                "source     {}{}",
                m.source,
                m.seed.map(|s| format!(" (seed {s})")).unwrap_or_default()
            );
            println!(
                "robot      {}{}",
                m.robot,
                if info.robot_toml.is_some() {
                    " (robot file attached)"
                } else {
                    ""
                }
            );
            if !m.segments.is_empty() {
                let segs: Vec<String> = m
                    .segments
                    .iter()
                    .map(|s| format!("{} {:.0}–{:.0} s", s.name, s.start_s, s.end_s))
                    .collect();
                println!("segments   {}", segs.join(", "));
            }
        }
        None => println!("metadata   none (not written by cannula)"),
    }
    println!("duration   {:.3} s", info.duration_s());
    println!();
    println!("  {:<28} {:<34} {:>9} {:>9}", "topic", "type", "messages", "rate Hz");
    for t in &info.topics {
        println!(
            "  {:<28} {:<34} {:>9} {:>9.2}",
            t.topic,
            t.schema_name,
            t.messages,
            t.rate_hz()
        );
    }
    let r = &info.report;
    if !r.complete {
        let why = r
            .problem
            .clone()
            .unwrap_or_else(|| "it has no summary or footer".to_owned());
        let until = r
            .last_log_time_ns
            .zip(info.first_log_time_ns)
            .map(|(l, f)| (l - f) as f64 * 1e-9);
        return Err(DataSkipped(format!(
            "{} is broken: {why}. {} messages in {} complete chunks were read{}; anything after that is lost. \
             `cannula recover {} --out FIXED.mcap` keeps what is left, with new indexes and summary",
            args.log.display(),
            r.messages,
            r.chunks,
            until.map(|s| format!(", up to {s:.3} s")).unwrap_or_default(),
            args.log.display()
        ))
        .into());
    }
    if r.orphan_messages > 0 {
        return Err(DataSkipped(format!(
            "{} messages name a channel the log never defines",
            r.orphan_messages
        ))
        .into());
    }
    Ok(())
}
