//! `cannula info`: what a log holds.

use std::path::PathBuf;

use std::collections::BTreeMap;

use cannula_schema::{Event, LogReader, check_decodes, decode, event_kind, topics};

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
    let mismatched = check_schemas(&reader)?;
    if info.topics.iter().any(|t| t.topic == topics::EVENTS) {
        print_events(&reader, info.first_log_time_ns.unwrap_or(0))?;
    }
    let r = &info.report;
    if !r.complete {
        let first = info.first_log_time_ns.unwrap_or(0);
        let why = r
            .lost(first)
            .unwrap_or_else(|| "it has no summary or footer".to_owned());
        let read = format!("{} messages in {} whole chunks were read", r.messages, r.chunks);
        let fix = format!(
            "`cannula recover {} --out FIXED.mcap` keeps what is left, with new indexes and summary",
            args.log.display()
        );
        if r.problem.is_none() {
            // Damaged chunks only: the rest of the log was read.
            return Err(DataSkipped(format!("{} is damaged: {why}. {read}. {fix}", args.log.display())).into());
        }
        let until = r.last_log_time_ns.map(|l| (l - first) as f64 * 1e-9);
        return Err(DataSkipped(format!(
            "{} is broken: {why}. {read}{}; anything after that is lost. {fix}",
            args.log.display(),
            until.map(|s| format!(", up to {s:.3} s")).unwrap_or_default(),
        ))
        .into());
    }
    if !mismatched.is_empty() {
        return Err(DataSkipped(format!(
            "messages that do not fit their channel's schema: {}",
            mismatched.join("; ")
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

/// Gaps per device (from `gap_start`/`gap_end` events) and refused commands.
fn print_events(reader: &LogReader, first_ns: i64) -> anyhow::Result<()> {
    let mut open: BTreeMap<String, i64> = BTreeMap::new();
    let mut gaps: BTreeMap<String, Vec<(f64, Option<f64>, String)>> = BTreeMap::new();
    let mut refused = 0u64;
    let mut warnings = 0u64;
    let mut last_ns = first_ns;
    let s = |ns: i64| (ns - first_ns) as f64 * 1e-9;
    reader.for_each_message(|m| {
        last_ns = last_ns.max(m.log_time_ns);
        if m.topic != topics::EVENTS {
            return;
        }
        let Ok(e) = decode::<Event>(m.data) else {
            return;
        };
        let at = e.header.stamp.as_nanos();
        match e.kind.as_str() {
            event_kind::GAP_START => {
                open.insert(e.source.clone(), at);
                gaps.entry(e.source).or_default().push((s(at), None, e.text));
            }
            event_kind::GAP_END => {
                open.remove(&e.source);
                if let Some(g) = gaps.get_mut(&e.source).and_then(|v| v.last_mut()) {
                    g.1 = Some(s(at));
                }
            }
            event_kind::REFUSED_COMMAND => refused += 1,
            _ => warnings += 1,
        }
    })?;
    println!();
    if gaps.is_empty() {
        println!("gaps       none");
    }
    for (source, list) in &gaps {
        let total: f64 = list.iter().map(|(a, b, _)| b.unwrap_or(s(last_ns)) - a).sum();
        println!("gaps       {source}: {} ({total:.2} s without data)", list.len());
        for (a, b, why) in list {
            match b {
                Some(b) => println!("             {a:.2}–{b:.2} s: {why}"),
                None => println!("             {a:.2} s to the end: {why}"),
            }
        }
    }
    println!("refused    {refused} commands");
    if warnings > 0 {
        println!("warnings   {warnings} (device messages on {})", topics::EVENTS);
    }
    Ok(())
}

/// Decodes every message whose schema is one of ours and reports, per
/// channel, the messages that do not fit it. Returns one line per such channel.
fn check_schemas(reader: &LogReader) -> anyhow::Result<Vec<String>> {
    // channel id → (topic, schema, checked, bad, first error)
    let mut per: BTreeMap<u16, (String, String, u64, u64, String)> = BTreeMap::new();
    reader.for_each_message(|m| {
        let Some(result) = check_decodes(m.schema_name, m.data) else {
            return;
        };
        let e = per
            .entry(m.channel_id)
            .or_insert_with(|| (m.topic.to_owned(), m.schema_name.to_owned(), 0, 0, String::new()));
        e.2 += 1;
        if let Err(err) = result {
            if e.3 == 0 {
                e.4 = err.to_string();
            }
            e.3 += 1;
        }
    })?;
    let bad: Vec<String> = per
        .iter()
        .filter(|(_, e)| e.3 > 0)
        .map(|(id, (topic, schema, n, bad, first))| {
            format!("channel {id} {topic} ({schema}): {bad} of {n} messages (first: {first})")
        })
        .collect();
    if !bad.is_empty() {
        println!();
        for b in &bad {
            println!("schema     {b}");
        }
    }
    Ok(bad)
}
