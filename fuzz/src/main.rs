//! `cannula-fuzz`: run the fuzz targets, or write their seed corpora.
//!
//!     cargo run --release -p cannula-fuzz -- list
//!     cargo run --release -p cannula-fuzz -- run all --execs 1000000 [--seed N] [--save]
//!     cargo run --release -p cannula-fuzz -- seed
//!     cargo run --release -p cannula-fuzz -- replay <target|all> [--corpus DIR]
//!
//! `--save` adds inputs with new outcomes to `fuzz/corpus/<target>/` (at most
//! 32 per target per run); crashes always go to `fuzz/crashes/<target>/`.
//! `replay` runs every file of each target's corpus (of `DIR/<target>/` with
//! `--corpus`, e.g. an older commit's) once: `scripts/fuzz-coverage.sh` runs
//! it under source-based coverage to measure the lines the corpora reach.

use std::time::Instant;

use anyhow::Context;
use cannula_fuzz::{TARGETS, corpus_root, crash_root, digest, files, fuzz, target};

mod seeds;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let flag = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    match args.first().map(String::as_str) {
        Some("list") => {
            for t in TARGETS {
                println!("{}", t.name);
            }
            Ok(())
        }
        Some("seed") => seeds::write_all(&corpus_root()),
        Some("replay") => {
            let which = args.get(1).context("replay <target|all>")?;
            let root = flag("--corpus").map_or_else(corpus_root, std::path::PathBuf::from);
            let targets: Vec<_> = if which == "all" {
                TARGETS.iter().collect()
            } else {
                vec![target(which).with_context(|| format!("no target `{which}`; see `list`"))?]
            };
            let mut panics = 0;
            for t in targets {
                let corpus = files(&root.join(t.name));
                for path in &corpus {
                    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
                    if let Err(msg) = cannula_fuzz::run_one(t, &bytes) {
                        panics += 1;
                        eprintln!("PANIC {}: {msg} ({})", t.name, path.display());
                    }
                }
                println!("{:<22} {:>6} inputs", t.name, corpus.len());
            }
            anyhow::ensure!(panics == 0, "{panics} inputs panicked");
            Ok(())
        }
        Some("run") => {
            let which = args.get(1).context("run <target|all>")?;
            let execs: u64 = flag("--execs").map_or(Ok(100_000), |s| s.parse()).context("--execs")?;
            let seed: u64 = flag("--seed").map_or(Ok(1), |s| s.parse()).context("--seed")?;
            let save = args.iter().any(|a| a == "--save");
            let targets: Vec<_> = if which == "all" {
                TARGETS.iter().collect()
            } else {
                vec![target(which).with_context(|| format!("no target `{which}`; see `list`"))?]
            };
            let mut crashed = false;
            println!("target                  executions   outcomes  corpus  crashes   seconds   execs/s");
            for t in targets {
                let dir = corpus_root().join(t.name);
                let seeds: Vec<Vec<u8>> = files(&dir).iter().filter_map(|p| std::fs::read(p).ok()).collect();
                let start = Instant::now();
                let report = fuzz(t, &seeds, execs, seed, |_| {});
                let secs = start.elapsed().as_secs_f64();
                println!(
                    "{:<22} {:>11} {:>10} {:>7} {:>8} {:>9.1} {:>9.0}",
                    t.name,
                    report.executions,
                    report.outcomes,
                    report.corpus,
                    report.crashes.len(),
                    secs,
                    report.executions as f64 / secs.max(1e-9)
                );
                if save {
                    std::fs::create_dir_all(&dir)?;
                    for input in report.found.iter().filter(|i| i.len() <= 64 * 1024).take(32) {
                        std::fs::write(dir.join(format!("found-{}", digest(input))), input)?;
                    }
                }
                for (input, msg) in &report.crashes {
                    crashed = true;
                    let cdir = crash_root().join(t.name);
                    std::fs::create_dir_all(&cdir)?;
                    let path = cdir.join(digest(input));
                    std::fs::write(&path, input)?;
                    eprintln!("CRASH {}: {msg} (saved {})", t.name, path.display());
                }
            }
            anyhow::ensure!(!crashed, "crashes found; they are saved under fuzz/crashes");
            Ok(())
        }
        _ => {
            eprintln!(
                "usage: cannula-fuzz list | seed | run <target|all> [--execs N] [--seed N] [--save] | replay <target|all> [--corpus DIR]"
            );
            std::process::exit(2);
        }
    }
}
