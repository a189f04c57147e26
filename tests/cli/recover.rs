//! `recover`: what a killed recorder or a damaged file still holds, kept in a
//! log that other tools accept.

use std::process::{Command, Output, Stdio};
use std::time::Duration;

use crate::util::*;

fn counts(info: &str) -> u64 {
    info.lines()
        .filter(|l| l.trim_start().starts_with('/'))
        .filter_map(|l| l.split_whitespace().nth(2)?.parse::<u64>().ok())
        .sum()
}

#[test]
fn sigkilled_recording_recovers_into_a_valid_log() {
    let d = tempdir();
    let out = d.path().join("kill.mcap");
    let mut child = Command::new(bin())
        .args([
            "record",
            "--protocol",
            "combined",
            "--realtime",
            "--out",
            out.to_str().unwrap(),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(3300));
    child.kill().unwrap(); // SIGKILL
    let _ = child.wait();
    let broken = cannula(d.path(), &["info", "kill.mcap"]);
    assert_code(&broken, 3);
    assert!(stderr(&broken).contains("cannula recover"), "{}", stderr(&broken));
    let o = cannula(d.path(), &["recover", "kill.mcap", "--out", "fixed.mcap"]);
    assert_code(&o, 3);
    assert!(stderr(&o).contains("cut off"), "{}", stderr(&o));
    let fixed = cannula(d.path(), &["info", "fixed.mcap"]);
    assert_code(&fixed, 0);
    // Everything the broken log still held is kept.
    assert_eq!(counts(&stdout(&fixed)), counts(&stdout(&broken)));
    assert!(counts(&stdout(&fixed)) > 500);
    // Tools that are not ours accept it.
    let check = Command::new(venv_tool("rerun"))
        .args(["mcap", "check"])
        .arg(d.path().join("fixed.mcap"))
        .output()
        .unwrap();
    assert!(check.status.success(), "{}", String::from_utf8_lossy(&check.stderr));
    let v: serde_json::Value =
        serde_json::from_str(&run_py("read_log.py", &[d.path().join("fixed.mcap").to_str().unwrap()])).unwrap();
    let read: u64 = v["counts"]
        .as_object()
        .unwrap()
        .values()
        .map(|n| n.as_u64().unwrap())
        .sum();
    assert_eq!(read, counts(&stdout(&fixed)));
    // It analyzes like any complete log.
    let e = cannula(d.path(), &["errors", "fixed.mcap", "--by", "log"]);
    assert_code(&e, 0);
}

#[test]
fn damaged_chunk_is_dropped_and_counted() {
    let d = tempdir();
    let mut bytes = std::fs::read(shared_log("fk-distal")).unwrap();
    damage_chunk(&mut bytes, "/cannula/joints/commanded", 0.4, 16);
    std::fs::write(d.path().join("bad.mcap"), &bytes).unwrap();
    let o = cannula(d.path(), &["recover", "bad.mcap", "--out", "fixed.mcap"]);
    assert_code(&o, 3);
    assert!(stderr(&o).contains("damaged"), "{}", stderr(&o));
    assert!(stderr(&o).contains("lost messages per topic"), "{}", stderr(&o));
    let fixed = stdout(&cannula(d.path(), &["info", "fixed.mcap"]));
    let whole = stdout(&cannula(d.path(), &["info", shared_log("fk-distal").to_str().unwrap()]));
    let (kept, all) = (counts(&fixed), counts(&whole));
    assert!(kept < all && kept > all / 2, "kept {kept} of {all}");
}

#[test]
fn complete_log_recovers_whole_and_bad_inputs_are_refused() {
    let d = tempdir();
    let log = shared_log("fk-rotation");
    let o = cannula(d.path(), &["recover", log.to_str().unwrap(), "--out", "same.mcap"]);
    assert_code(&o, 0);
    assert!(stdout(&o).contains("nothing was lost"), "{}", stdout(&o));
    let a = counts(&stdout(&cannula(d.path(), &["info", log.to_str().unwrap()])));
    assert_eq!(counts(&stdout(&cannula(d.path(), &["info", "same.mcap"]))), a);
    let o = cannula(d.path(), &["recover", log.to_str().unwrap(), "--out", "same.mcap"]);
    assert_code(&o, 1);
    assert!(stderr(&o).contains("already exists"), "{}", stderr(&o));
    std::fs::write(d.path().join("text.mcap"), b"hello").unwrap();
    let o = cannula(d.path(), &["recover", "text.mcap", "--out", "x.mcap"]);
    assert_code(&o, 1);
    assert!(stderr(&o).contains("is not an MCAP file"), "{}", stderr(&o));
}

#[test]
fn a_damaged_chunk_in_the_middle_costs_that_chunk_only_in_errors_info_and_replay() {
    let d = tempdir();
    let clean = shared_log("fk-distal");
    let mut bytes = std::fs::read(&clean).unwrap();
    // 64 bytes of noise in a chunk of tracked tips a third of the way in.
    let (first_ns, last_ns) = damage_chunk(&mut bytes, "/tracker/tip_in_reference", 1.0 / 3.0, 64);
    std::fs::write(d.path().join("bad.mcap"), &bytes).unwrap();
    let samples = |o: &Output| -> u64 {
        let rows: serde_json::Value = serde_json::from_str(&stdout(o)).unwrap();
        rows.as_array()
            .unwrap()
            .iter()
            .find(|r| r["kind"] == "tip" && r["axis"] == "norm" && r["segment"] == "all")
            .map(|r| r["samples"].as_u64().unwrap())
            .unwrap()
    };
    let whole = cannula(d.path(), &["errors", clean.to_str().unwrap(), "--format", "json"]);
    assert_code(&whole, 0);
    let o = cannula(d.path(), &["errors", "bad.mcap", "--format", "json"]);
    assert_code(&o, 3);
    let said = stderr(&o);
    assert!(said.contains("1 damaged chunk skipped, the rest read"), "{said}");
    // It names the topic and the chunk's time range (from the log's start, 1767225600 s).
    let since_start = |ns: u64| (ns - 1_767_225_600_000_000_000) as f64 * 1e-9;
    let (from_s, to_s) = (since_start(first_ns), since_start(last_ns));
    let range = format!("of /tracker/tip_in_reference, {from_s:.3}–{to_s:.3} s");
    assert!(said.contains(&range), "{range} in {said}");
    // The tracked samples lost are those of one chunk (one second of one
    // topic at most), not the two thirds of the log after the damage.
    let (all, kept) = (samples(&whole), samples(&o));
    assert!(kept < all + 1 && all - kept <= 41, "kept {kept} of {all}: {said}");
    // `recover`, which walks the file its own way, keeps the same messages.
    let r = cannula(d.path(), &["recover", "bad.mcap", "--out", "fixed.mcap"]);
    assert_code(&r, 3);
    let fixed = cannula(d.path(), &["errors", "fixed.mcap", "--format", "json"]);
    assert_code(&fixed, 0);
    assert_eq!(samples(&fixed), kept);
    let info = cannula(d.path(), &["info", "bad.mcap"]);
    assert_code(&info, 3);
    assert!(
        stderr(&info).contains("is damaged: 1 damaged chunk skipped"),
        "{}",
        stderr(&info)
    );
    assert_eq!(
        counts(&stdout(&info)),
        counts(&stdout(&cannula(d.path(), &["info", "fixed.mcap"])))
    );
    let rp = cannula(d.path(), &["replay", "bad.mcap", "--rrd", "bad.rrd"]);
    assert_code(&rp, 3);
    assert!(stderr(&rp).contains("1 damaged chunk skipped"), "{}", stderr(&rp));
}
