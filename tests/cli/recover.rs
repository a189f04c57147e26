//! `recover`: what a killed recorder or a damaged file still holds, kept in a
//! log that other tools accept.

use std::process::{Command, Stdio};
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
    let at = bytes.len() * 4 / 10;
    for b in &mut bytes[at..at + 16] {
        *b ^= 0x5a;
    }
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
