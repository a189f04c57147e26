//! `cannula recover`: keep what a truncated or partly corrupt log still holds.

use std::path::PathBuf;

use cannula_schema::recover;

use super::DataSkipped;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The broken log.
    log: PathBuf,
    /// The recovered log (with indexes and a summary).
    #[arg(long)]
    out: PathBuf,
    /// Overwrite the output if it exists.
    #[arg(long)]
    force: bool,
}

fn seconds(ns: i64, origin: i64) -> f64 {
    (ns - origin) as f64 * 1e-9
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let report = recover(&args.log, &args.out, args.force)?;
    let origin = report.kept_span_ns.map_or(0, |s| s.0);
    let total: u64 = report.kept.values().sum();
    println!("recovered {total} messages into {}", args.out.display());
    for (topic, n) in &report.kept {
        println!("  {topic:<28} {n:>9}");
    }
    if let Some((a, b)) = report.kept_span_ns {
        println!("  log time {:.3} .. {:.3} s", 0.0, seconds(b, a));
    }
    if report.input_was_complete {
        println!("{} was complete: nothing was lost", args.log.display());
        return Ok(());
    }
    let mut lost = Vec::new();
    for p in &report.problems {
        lost.push(p.clone());
    }
    if report.from_partial_chunk > 0 {
        lost.push(format!(
            "{} messages were saved from the chunk that was cut off",
            report.from_partial_chunk
        ));
    }
    for (a, b) in &report.lost_spans_ns {
        lost.push(format!(
            "messages in {:.3} .. {:.3} s may be lost",
            seconds(*a, origin),
            seconds(*b, origin)
        ));
    }
    if report.lost.is_empty() {
        lost.push("the log had no summary, so what came after the cut cannot be counted".to_owned());
    } else {
        let per_topic: Vec<String> = report.lost.iter().map(|(t, n)| format!("{t}: {n}")).collect();
        lost.push(format!("lost messages per topic: {}", per_topic.join(", ")));
    }
    Err(DataSkipped(lost.join("; ")).into())
}
