//! `errors`, `replay` and their bad inputs.

use crate::util::*;

#[test]
fn errors_formats_have_the_design_columns() {
    let log = shared_log("fk-distal");
    let d = tempdir();
    let o = cannula(d.path(), &["errors", log.to_str().unwrap(), "--format", "csv"]);
    assert_code(&o, 0);
    let csv = stdout(&o);
    let mut lines = csv.lines();
    assert_eq!(
        lines.next().unwrap(),
        "log,protocol,segment,arm,joints,align,kind,axis,unit,rmse,mae,max,samples"
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert!(
        rows.iter()
            .any(|r| r[2] == "all" && r[6] == "tip" && r[7] == "norm" && r[8] == "mm")
    );
    assert!(
        rows.iter()
            .any(|r| r[2] == "25deg" && r[6] == "joint" && r[7] == "distal" && r[8] == "deg")
    );
    assert!(rows.iter().all(|r| r[5] == "home" && r[4] == "commanded"));
    let o = cannula(
        d.path(),
        &[
            "errors",
            log.to_str().unwrap(),
            "--format",
            "json",
            "--by",
            "log",
            "--align",
            "rigid",
            "--joints",
            "measured",
        ],
    );
    assert_code(&o, 0);
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let rows = v.as_array().unwrap();
    assert!(
        rows.iter()
            .all(|r| r["segment"] == "all" && r["align"] == "rigid" && r["joints"] == "measured")
    );
    let norm = rows.iter().find(|r| r["axis"] == "norm").unwrap();
    // Errors of the paper's order: tenths of a millimetre to a few millimetres.
    let rmse = norm["rmse"].as_f64().unwrap();
    assert!((0.05..5.0).contains(&rmse), "{rmse}");
    // A person's table says how it was registered.
    let o = cannula(d.path(), &["errors", log.to_str().unwrap()]);
    assert_code(&o, 0);
    assert!(stdout(&o).contains("align home, joints commanded"), "{}", stdout(&o));
    let o = cannula(
        d.path(),
        &["errors", log.to_str().unwrap(), "--format", "markdown", "--out", "t.md"],
    );
    assert_code(&o, 0);
    assert!(
        std::fs::read_to_string(d.path().join("t.md"))
            .unwrap()
            .contains("| log ")
    );
}

#[test]
fn tf_and_none_alignments() {
    let log = shared_log("fk-distal");
    let d = tempdir();
    // The twin publishes the true base ↔ reference placement: tf registration gives
    // errors of the same order as home.
    for align in ["tf", "none"] {
        let o = cannula(
            d.path(),
            &[
                "errors",
                log.to_str().unwrap(),
                "--format",
                "json",
                "--by",
                "log",
                "--align",
                align,
            ],
        );
        assert_code(&o, 0);
        let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
        let norm = v.as_array().unwrap().iter().find(|r| r["axis"] == "norm").unwrap()["rmse"]
            .as_f64()
            .unwrap();
        if align == "tf" {
            assert!(norm < 5.0, "{norm}");
        } else {
            assert!(norm > 100.0, "without registration the frames are far apart: {norm}");
        }
    }
}

#[test]
fn not_mcap_empty_and_missing_arm_are_clear_errors() {
    let d = tempdir();
    std::fs::write(d.path().join("notes.mcap"), b"this is not a log").unwrap();
    let o = cannula(d.path(), &["errors", "notes.mcap"]);
    assert_code(&o, 1);
    assert!(stderr(&o).contains("notes.mcap is not an MCAP file"), "{}", stderr(&o));
    std::fs::write(d.path().join("zero.mcap"), b"").unwrap();
    let o = cannula(d.path(), &["errors", "zero.mcap"]);
    assert_code(&o, 1);
    assert!(stderr(&o).contains("zero.mcap is empty"), "{}", stderr(&o));
    // A valid MCAP without messages.
    let w = cannula_schema::LogWriter::create(&d.path().join("none.mcap"), false).unwrap();
    w.finish().unwrap();
    let o = cannula(d.path(), &["errors", "none.mcap"]);
    assert_code(&o, 1);
    assert!(stderr(&o).contains("the log has no messages"), "{}", stderr(&o));
    let log = shared_log("fk-distal");
    let o = cannula(d.path(), &["errors", log.to_str().unwrap(), "--arm", "5"]);
    assert_code(&o, 1);
    assert!(stderr(&o).contains("arm 5 does not exist"), "{}", stderr(&o));
    let o = cannula(d.path(), &["errors", log.to_str().unwrap(), "--tip-topic", "/nope"]);
    assert_code(&o, 1);
    assert!(stderr(&o).contains("no tracked tip topic `/nope`"), "{}", stderr(&o));
    let o = cannula(d.path(), &["replay", "/no/such.mcap", "--rrd", "x.rrd"]);
    assert_code(&o, 1);
    assert!(stderr(&o).contains("cannot read /no/such.mcap"), "{}", stderr(&o));
}

#[test]
fn one_bad_log_in_an_archive_still_gives_the_table() {
    let d = tempdir();
    let archive = d.path().join("archive");
    std::fs::create_dir_all(archive.join("day2")).unwrap();
    std::fs::copy(shared_log("fk-distal"), archive.join("a.mcap")).unwrap();
    std::fs::copy(shared_log("fk-proximal"), archive.join("day2/b.mcap")).unwrap();
    std::fs::write(archive.join("day2/broken.mcap"), b"\x89MCAP0\r\ngarbage").unwrap();
    let o = cannula(d.path(), &["errors", "archive", "--format", "csv", "--by", "log"]);
    assert_code(&o, 3);
    assert!(stderr(&o).contains("broken.mcap"), "{}", stderr(&o));
    let csv = stdout(&o);
    assert!(csv.lines().any(|l| l.starts_with("a.mcap,fk-distal,all")));
    assert!(csv.lines().any(|l| l.starts_with("b.mcap,fk-proximal,all")));
}

#[test]
fn truncated_log_is_analyzed_from_complete_chunks() {
    let d = tempdir();
    let bytes = std::fs::read(shared_log("combined")).unwrap();
    let cut = d.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let o = cannula(d.path(), &["errors", "cut.mcap", "--format", "csv", "--by", "log"]);
    assert_code(&o, 3);
    let err = stderr(&o);
    assert!(err.contains("cut off or damaged") && err.contains("up to"), "{err}");
    assert!(stdout(&o).contains("cut.mcap,combined,all"));
    let o = cannula(d.path(), &["info", "cut.mcap"]);
    assert_code(&o, 3);
}

#[test]
fn replay_writes_an_rrd() {
    let d = tempdir();
    let rrd = d.path().join("r.rrd");
    std::fs::write(&rrd, b"a replay before").unwrap();
    let log = shared_log("fk-rotation");
    let o = cannula(d.path(), &["replay", log.to_str().unwrap(), "--rrd", "r.rrd"]);
    assert_code(&o, 0);
    assert!(stderr(&o).contains("rerun r.rrd"), "{}", stderr(&o));
    let written = std::fs::read(&rrd).unwrap();
    assert!(written.len() > 10_000 && written.starts_with(b"RRF2"));
    let names: Vec<_> = std::fs::read_dir(d.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(
        names,
        vec![std::ffi::OsString::from("r.rrd")],
        "no partial file is left"
    );
    // A replay that fails leaves the one before as it was.
    let o = cannula(
        d.path(),
        &[
            "replay",
            log.to_str().unwrap(),
            "--rrd",
            "r.rrd",
            "--calibration",
            "missing.toml",
        ],
    );
    assert_code(&o, 1);
    assert_eq!(std::fs::read(&rrd).unwrap(), written);
}
