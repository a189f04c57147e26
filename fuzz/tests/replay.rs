//! Every committed corpus and crash file runs through its target without a
//! panic, and a short seeded fuzzing run of every target finds no crash.
//! `.ci/run` runs this through `cargo test --release --workspace`.

// Test and bench helpers panic on purpose: a failed step is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use cannula_fuzz::{TARGETS, corpus_root, crash_root, files, fuzz, run_one};

#[test]
fn corpora_and_crash_cases_replay_without_a_panic() {
    let mut ran = 0;
    let mut failures = Vec::new();
    for t in TARGETS {
        let corpus = files(&corpus_root().join(t.name));
        assert!(
            !corpus.is_empty(),
            "{}: no corpus under fuzz/corpus (run `cannula-fuzz seed`)",
            t.name
        );
        for path in corpus.iter().chain(&files(&crash_root().join(t.name))) {
            let Ok(bytes) = std::fs::read(path) else {
                failures.push(format!("{}: unreadable", path.display()));
                continue;
            };
            ran += 1;
            if let Err(msg) = run_one(t, &bytes) {
                failures.push(format!("{}: {msg}", path.display()));
            }
        }
    }
    assert!(failures.is_empty(), "panics:\n{}", failures.join("\n"));
    assert!(ran >= TARGETS.len());
}

#[test]
fn a_short_fuzzing_run_finds_no_crash() {
    for t in TARGETS {
        let seeds: Vec<Vec<u8>> = files(&corpus_root().join(t.name))
            .iter()
            .filter_map(|p| std::fs::read(p).ok())
            .collect();
        let execs = if t.name.starts_with("mcap") { 300 } else { 3000 };
        let report = fuzz(t, &seeds, execs, 20_261_213, |_| {});
        assert!(
            report.crashes.is_empty(),
            "{}: {:?}",
            t.name,
            report.crashes.iter().map(|(_, m)| m).collect::<Vec<_>>()
        );
        assert_eq!(report.executions, execs);
    }
}

/// The fuzzer must be able to fail: a target that panics on a byte is caught.
#[test]
fn the_fuzzer_catches_a_planted_panic() {
    fn planted(bytes: &[u8]) -> String {
        assert!(!bytes.contains(&0x42), "planted");
        "ok".into()
    }
    let t = cannula_fuzz::Target {
        name: "planted",
        dictionary: &[],
        run: planted,
    };
    let report = fuzz(&t, &[b"hello".to_vec()], 5000, 1, |_| {});
    assert!(!report.crashes.is_empty());
    assert!(report.crashes[0].0.contains(&0x42));
}
