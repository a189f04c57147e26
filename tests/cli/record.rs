//! `record`, `protocols` and `info`.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::util::*;

fn info_counts(text: &str) -> std::collections::BTreeMap<String, u64> {
    text.lines()
        .filter_map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            (f.len() >= 4 && f[0].starts_with('/')).then(|| (f[0].to_owned(), f[2].parse().unwrap_or(0)))
        })
        .collect()
}

#[test]
fn combined_counts_match_rates_times_duration() {
    let log = shared_log("combined");
    let o = cannula(log.parent().unwrap(), &["info", log.to_str().unwrap()]);
    assert_code(&o, 0);
    let text = stdout(&o);
    assert!(text.contains("protocol   combined on arm 1"), "{text}");
    assert!(text.contains("duration   620.0"), "{text}");
    let c = info_counts(&text);
    // 100 Hz joints over 620 s, both ends included; 40 Hz tracker frames.
    assert_eq!(c["/cannula/joints/commanded"], 62_001);
    assert_eq!(c["/cannula/joints/measured"], 62_001);
    assert_eq!(c["/cannula/motors/encoders"], 62_001);
    assert_eq!(c["/tracker/frames"], 24_801);
    assert_eq!(c["/tf_static"], 1);
    let tips = c["/tracker/tip_in_reference"];
    assert!(
        (22_000..24_801).contains(&tips),
        "a few percent of frames are missing: {tips}"
    );
}

#[test]
fn same_seed_and_start_give_identical_bytes() {
    let d = tempdir();
    let run = |name: &str, seed: &str| {
        let out = d.path().join(name);
        let o = cannula(
            d.path(),
            &[
                "record",
                "--protocol",
                "fk-distal",
                "--seed",
                seed,
                "--start-time",
                "2026-01-01T00:00:00Z",
                "--out",
                out.to_str().unwrap(),
            ],
        );
        assert_code(&o, 0);
        std::fs::read(out).unwrap()
    };
    let (a, b, c) = (run("a.mcap", "5"), run("b.mcap", "5"), run("c.mcap", "6"));
    assert!(a == b, "same seed, different bytes");
    assert!(a != c, "another seed must change the noise");
}

#[test]
fn bad_inputs_write_nothing() {
    let d = tempdir();
    let out = d.path().join("x.mcap");
    let o = cannula(
        d.path(),
        &[
            "record",
            "--protocol",
            "combined",
            "--arm",
            "7",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert_code(&o, 1);
    assert!(stderr(&o).contains("arm 7 does not exist"), "{}", stderr(&o));
    assert!(!out.exists());
    // Bad protocol files: each is refused with where and why, and writes nothing.
    let bad = d.path().join("p.toml");
    for (text, message) in [
        (
            "[joints]\nproximal_deg = [[0, 0], [5, 60]]\n",
            "proximal = 60° is outside its limits",
        ),
        (
            "[joints]\nproximal_deg = [[0, 0], [5, 6]]\nspeed = 3\n",
            "p.toml:3:9: speed: invalid type: integer `3`, expected a sequence",
        ),
        (
            "[joints]\nproximal = [[0, 0], [5, 6]]\n",
            "p.toml:2:1: joints.proximal: must end in its unit",
        ),
    ] {
        std::fs::write(&bad, text).unwrap();
        let o = cannula(
            d.path(),
            &[
                "record",
                "--protocol",
                bad.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ],
        );
        assert_code(&o, 1);
        assert!(stderr(&o).contains(message), "{}", stderr(&o));
        assert!(!out.exists());
    }
    let o = cannula(
        d.path(),
        &[
            "record",
            "--protocol",
            "no-such-protocol",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert_code(&o, 1);
    assert!(stderr(&o).contains("unknown protocol `no-such-protocol`"));
    assert!(!out.exists());
    // An existing file is kept as it is without --force.
    std::fs::write(&out, b"precious").unwrap();
    let o = cannula(
        d.path(),
        &["record", "--protocol", "fk-distal", "--out", out.to_str().unwrap()],
    );
    assert_code(&o, 1);
    assert!(stderr(&o).contains("already exists (use --force"), "{}", stderr(&o));
    assert_eq!(std::fs::read(&out).unwrap(), b"precious");
    let o = cannula(
        d.path(),
        &[
            "record",
            "--protocol",
            "fk-distal",
            "--force",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert_code(&o, 0);
}

#[test]
fn protocol_file_records() {
    let d = tempdir();
    let out = d.path().join("e.mcap");
    let file = repo().join("fixtures/protocols/example.toml");
    let o = cannula(
        d.path(),
        &[
            "record",
            "--protocol",
            file.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert_code(&o, 0);
    let o = cannula(d.path(), &["info", out.to_str().unwrap()]);
    assert_code(&o, 0);
    assert!(
        stdout(&o).contains("segments   rest 0–5 s, proximal 5–35 s, distal 35–65 s, rest-end 65–70 s"),
        "{}",
        stdout(&o)
    );
}

#[test]
fn protocols_lists_durations_and_segments() {
    let d = tempdir();
    let o = cannula(d.path(), &["protocols"]);
    assert_code(&o, 0);
    let text = stdout(&o);
    assert!(
        text.lines().any(|l| l.starts_with("combined") && l.contains("620 s")),
        "{text}"
    );
    for p in [
        "proximal-sweep",
        "distal-sweep",
        "rotation-sweep",
        "insertion-sweep",
        "fk-proximal",
        "fk-distal",
        "fk-rotation",
        "fk-insertion",
        "workspace-sweep",
    ] {
        assert!(text.contains(p), "{p} missing");
    }
}

fn spawn_realtime(d: &std::path::Path, out: &std::path::Path) -> std::process::Child {
    Command::new(bin())
        .args([
            "record",
            "--protocol",
            "combined",
            "--realtime",
            "--out",
            out.to_str().unwrap(),
        ])
        .current_dir(d)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn")
}

fn signal(child: &std::process::Child, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .expect("kill")
        .success();
    assert!(ok);
}

/// Seconds of log time in a log, from `info`'s duration line.
fn duration_s(text: &str) -> f64 {
    text.lines()
        .find_map(|l| l.strip_prefix("duration   "))
        .and_then(|s| s.trim_end_matches(" s").parse().ok())
        .unwrap_or(-1.0)
}

#[test]
fn sigint_finishes_the_file() {
    let d = tempdir();
    let out = d.path().join("int.mcap");
    let child = spawn_realtime(d.path(), &out);
    std::thread::sleep(Duration::from_millis(2500));
    signal(&child, "-INT");
    let o = child.wait_with_output().unwrap();
    assert_code(&o, 0);
    assert!(stderr(&o).contains("stopped at"), "{}", stderr(&o));
    let o = cannula(d.path(), &["info", out.to_str().unwrap()]);
    assert_code(&o, 0); // complete: summary and footer
    let dur = duration_s(&stdout(&o));
    assert!((1.5..3.5).contains(&dur), "{dur}");
}

#[test]
fn sigkill_loses_at_most_the_last_second() {
    let d = tempdir();
    let out = d.path().join("kill.mcap");
    let mut child = spawn_realtime(d.path(), &out);
    let started = Instant::now();
    std::thread::sleep(Duration::from_millis(3500));
    signal(&child, "-KILL");
    let elapsed = started.elapsed().as_secs_f64();
    let _ = child.wait();
    let o = cannula(d.path(), &["info", out.to_str().unwrap()]);
    assert_code(&o, 3);
    assert!(stderr(&o).contains("is broken"), "{}", stderr(&o));
    let dur = duration_s(&stdout(&o));
    // Start-up takes a little of the elapsed time; the log may lose its last chunk (≤ 1 s).
    assert!(
        dur >= elapsed - 1.0 - 0.5 && dur <= elapsed,
        "kept {dur} s of {elapsed} s"
    );
    // And it analyzes, with exit 3 and a line on what was lost.
    let o = cannula(d.path(), &["errors", out.to_str().unwrap(), "--format", "csv"]);
    assert_code(&o, 3);
    assert!(
        stderr(&o).contains("analyzed the") && stderr(&o).contains("complete chunks"),
        "{}",
        stderr(&o)
    );
    assert!(stdout(&o).lines().count() > 4);
}
