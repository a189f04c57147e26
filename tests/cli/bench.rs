//! The real drivers against the byte-level emulators (`cannula emulate`):
//! a recording from the emulated bench matches one from the twin, faults
//! mid-run leave the recording going, and commands outside the limits are
//! refused. These run on the wall clock, a few seconds each.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use crate::util::{assert_code, bin, cannula, free_port, stderr, stdout, tempdir};

/// A running emulator, killed when dropped.
pub(crate) struct Emulator {
    child: Child,
    pub aurora: Option<String>,
    pub board: Option<String>,
}

impl Drop for Emulator {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

pub(crate) fn emulate(dir: &Path, device: &str, extra: &[&str]) -> Emulator {
    let link = dir.join("aurora");
    let mut child = Command::new(bin())
        .args(["emulate", device, "--board", "tcp:127.0.0.1:0", "--aurora-link"])
        .arg(&link)
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("emulator starts");
    let mut lines = BufReader::new(child.stdout.take().expect("stdout"));
    let (mut aurora, mut board) = (None, None);
    loop {
        let mut line = String::new();
        assert!(
            lines.read_line(&mut line).expect("emulator output") > 0,
            "emulator ended early"
        );
        let line = line.trim();
        if let Some(p) = line.strip_prefix("aurora ") {
            aurora = Some(p.to_owned());
        } else if let Some(p) = line.strip_prefix("encoder-board ") {
            board = Some(p.to_owned());
        } else if line == "ready" {
            break;
        }
    }
    Emulator { child, aurora, board }
}

fn short_protocol(dir: &Path) -> PathBuf {
    let p = dir.join("short.toml");
    std::fs::write(
        &p,
        "name = \"short\"\narm = 1\n[joints]\ndistal_deg = [[0, 0], [1.5, 0], [3, 30], [4.5, 0], [6, 0]]\n",
    )
    .unwrap();
    p
}

/// Messages per topic, from `cannula info`.
fn counts(dir: &Path, log: &Path) -> std::collections::BTreeMap<String, u64> {
    let o = cannula(dir, &["info", log.to_str().unwrap()]);
    stdout(&o)
        .lines()
        .filter_map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            (f.len() == 4 && f[0].starts_with('/')).then(|| (f[0].to_owned(), f[2].parse().unwrap_or(0)))
        })
        .collect()
}

#[test]
fn emulated_bench_records_what_the_twin_records() {
    let dir = tempdir();
    let protocol = short_protocol(dir.path());
    let emu = emulate(dir.path(), "bench", &["--seed", "4"]);
    let bench = dir.path().join("bench.mcap");
    let o = cannula(
        dir.path(),
        &[
            "record",
            "--protocol",
            protocol.to_str().unwrap(),
            "--tracker",
            &format!("aurora:{}", emu.aurora.as_deref().unwrap()),
            "--encoders",
            emu.board.as_deref().unwrap(),
            "--out",
            bench.to_str().unwrap(),
        ],
    );
    assert_code(&o, 0);
    let twin = dir.path().join("twin.mcap");
    let o = cannula(
        dir.path(),
        &[
            "record",
            "--protocol",
            protocol.to_str().unwrap(),
            "--out",
            twin.to_str().unwrap(),
        ],
    );
    assert_code(&o, 0);
    let (b, t) = (counts(dir.path(), &bench), counts(dir.path(), &twin));
    for topic in [
        "/cannula/joints/commanded",
        "/cannula/joints/measured",
        "/cannula/motors/encoders",
        "/tracker/frames",
        "/tracker/tip_in_reference",
    ] {
        let (nb, nt) = (b[topic] as f64, t[topic] as f64);
        // The bench runs on the wall clock: a few samples either way. The
        // tracker's frames are the Aurora's, not the recorder's ticks: a
        // poll that comes late (a loaded machine; seen at -15 % with a cold
        // build beside the tests) gets the newest frame and the ones between
        // are not seen, so only a fifth fewer is let through there.
        // The board's samples (measured joints, counts) are the emulator
        // process's 100 Hz ticks: when the tests load both cores it misses
        // some (seen at -3.7 %, 579 of 601, in a full CI run), so a tenth
        // fewer is let through there. The commanded joints are the
        // recorder's own ticks and keep the tight bound.
        let tolerance = if topic.starts_with("/tracker") {
            0.20 * nt
        } else if topic == "/cannula/joints/commanded" {
            0.03 * nt + 3.0
        } else {
            0.10 * nt
        };
        assert!(
            nb - nt <= 0.03 * nt + 3.0 && nt - nb <= tolerance,
            "{topic}: bench {nb}, twin {nt}"
        );
    }
    assert!(!b.contains_key("/cannula/events"), "no events without faults: {b:?}");
    // It analyzes into the same kind of table, with errors of the twin's order.
    let o = cannula(dir.path(), &["errors", bench.to_str().unwrap(), "--format", "csv"]);
    assert_code(&o, 0);
    let table = stdout(&o);
    let norm = table
        .lines()
        .find(|l| l.contains(",all,") && l.contains(",tip,norm,"))
        .expect("a norm row");
    let rmse: f64 = norm.split(',').nth(10).unwrap().parse().unwrap();
    assert!(rmse > 0.0 && rmse < 3.0, "tip RMSE {rmse} mm: {norm}");
    let o = cannula(dir.path(), &["errors", twin.to_str().unwrap(), "--format", "csv"]);
    let header = |t: &str| t.lines().next().unwrap_or("").to_owned();
    assert_eq!(header(&table), header(&stdout(&o)));
}

#[test]
fn faults_mid_run_leave_the_recording_going() {
    let dir = tempdir();
    let protocol = short_protocol(dir.path());
    let emu = emulate(
        dir.path(),
        "bench",
        &[
            "--fault",
            "aurora:unplug@1.5+1",
            "--fault",
            "aurora:crc@4.5+0.3",
            "--fault",
            "aurora:missing-tool@5+0.5",
            "--fault",
            "board:stall@2+1",
        ],
    );
    let log = dir.path().join("fault.mcap");
    let o = cannula(
        dir.path(),
        &[
            "record",
            "--protocol",
            protocol.to_str().unwrap(),
            "--tracker",
            &format!("aurora:{}", emu.aurora.as_deref().unwrap()),
            "--encoders",
            emu.board.as_deref().unwrap(),
            "--duration",
            "7",
            "--out",
            log.to_str().unwrap(),
        ],
    );
    assert_code(&o, 3);
    let err = stderr(&o);
    assert!(err.contains("tracker gap") && err.contains("encoders gap"), "{err}");
    // The log is whole, the gaps are counted, and both devices came back.
    let o = cannula(dir.path(), &["info", log.to_str().unwrap()]);
    assert_code(&o, 0);
    let info = stdout(&o);
    assert!(info.contains("gaps       tracker: 1"), "{info}");
    assert!(info.contains("gaps       encoders: 1"), "{info}");
    assert!(!info.contains("to the end"), "a device did not come back:\n{info}");
    let c = counts(dir.path(), &log);
    // 7 s at 40 Hz less the unplugged second and the reconnect.
    assert!(c["/tracker/frames"] > 120, "{c:?}");
    assert!(c["/cannula/motors/encoders"] > 450, "{c:?}");
    // The missing tool: frames without a tip pose.
    assert!(c["/tracker/frames"] - c["/tracker/tip_in_reference"] >= 10, "{c:?}");
    let o = cannula(dir.path(), &["errors", log.to_str().unwrap()]);
    assert_code(&o, 0);
}

#[test]
fn a_device_that_is_not_there_is_a_clear_error() {
    let dir = tempdir();
    let log = dir.path().join("x.mcap");
    let o = cannula(
        dir.path(),
        &[
            "record",
            "--protocol",
            "fk-distal",
            "--tracker",
            "aurora:/dev/ttyNOPE0",
            "--out",
            log.to_str().unwrap(),
        ],
    );
    assert_code(&o, 1);
    let err = stderr(&o);
    assert!(err.contains("/dev/ttyNOPE0") && err.contains("cannot open"), "{err}");
    let o = cannula(
        dir.path(),
        &[
            "record",
            "--protocol",
            "fk-distal",
            "--encoders",
            "tcp:127.0.0.1",
            "--out",
            "y.mcap",
        ],
    );
    assert_code(&o, 1);
    assert!(stderr(&o).contains("tcp:HOST:PORT"), "{}", stderr(&o));
}

/// A 3 s recording of UDP commands on `port` into `log`, started and given
/// 0.7 s to listen.
fn udp_recording(dir: &Path, port: u16, extra: &[&str], log: &Path) -> std::process::Child {
    let rec = Command::new(bin())
        .args([
            "record",
            "--commands",
            &format!("udp:127.0.0.1:{port}"),
            "--duration",
            "3",
        ])
        .args(extra)
        .arg("--out")
        .arg(log)
        .current_dir(dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(700));
    rec
}

#[test]
fn commands_outside_the_limits_are_refused_and_logged() {
    let dir = tempdir();
    let emu = emulate(dir.path(), "encoder-board", &[]);
    let log = dir.path().join("udp.mcap");
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    // A port for the recorder to listen on, given to no other test.
    let port = free_port();
    let rec = udp_recording(dir.path(), port, &["--encoders", emu.board.as_deref().unwrap()], &log);
    let to = format!("127.0.0.1:{port}");
    sock.send_to(br#"{"arm1/distal": 0.4}"#, &to).unwrap();
    sock.send_to(br#"{"distal": 9.0}"#, &to).unwrap();
    sock.send_to(br#"{"arm1/elbow": 0.1}"#, &to).unwrap();
    sock.send_to(b"not json", &to).unwrap();
    let o = rec.wait_with_output().unwrap();
    assert_code(&o, 3);
    let err = stderr(&o);
    assert!(err.contains("3 commands refused"), "{err}");
    assert!(err.contains("arm1/distal = 9 outside"), "{err}");
    let o = cannula(dir.path(), &["info", log.to_str().unwrap()]);
    assert!(stdout(&o).contains("refused    3 commands"), "{}", stdout(&o));
    // The accepted command reached the board: measured distal (read by
    // mcap-ros2-support) moved toward 0.4 rad, never toward 9.
    let max = crate::util::topic_max(&log, "/cannula/joints/measured", "arm1/distal");
    assert!(max > 0.2 && max < 0.45, "measured distal peaked at {max} rad");
}

#[test]
fn udp_tip_commands_go_through_ik_and_out_of_reach_is_refused() {
    let dir = tempdir();
    let log = dir.path().join("tip.mcap");
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = free_port();
    let rec = udp_recording(dir.path(), port, &[], &log);
    let to = format!("127.0.0.1:{port}");
    // Arm 1's home tip raised 4 mm: 4 mm of insertion, nothing else.
    sock.send_to(br#"{"tip_mm": [1.15, 1.991858428704209, 357.8]}"#, &to)
        .unwrap();
    sock.send_to(br#"{"tip_mm": [0, 0, 900]}"#, &to).unwrap();
    let o = rec.wait_with_output().unwrap();
    assert_code(&o, 3);
    let err = stderr(&o);
    assert!(
        err.contains("1 commands refused") || err.contains("1 command refused"),
        "{err}"
    );
    let o = cannula(dir.path(), &["info", log.to_str().unwrap()]);
    assert!(stdout(&o).contains("refused    1 commands"), "{}", stdout(&o));
    let max = crate::util::topic_max(&log, "/cannula/joints/commanded", "arm1/insertion");
    assert!(
        (max - 0.004).abs() < 1e-9,
        "commanded insertion {max} m, the IK of 4 mm up"
    );
}

#[test]
fn a_bench_recording_pre_compensates_a_protocol_for_a_calibration() {
    let dir = tempdir();
    // short_protocol's peak held for a second: the desired stream reaches
    // exactly 30° however late the wall-clock ticks come on a loaded machine
    // (a 3 s peak was missed by 8 ms, 3e-3 rad, while another job ran).
    let protocol = dir.path().join("plateau.toml");
    std::fs::write(
        &protocol,
        "name = \"plateau\"\narm = 1\n[joints]\ndistal_deg = [[0, 0], [1.5, 0], [3, 30], [4, 30], [5.5, 0], [6, 0]]\n",
    )
    .unwrap();
    // A calibration of the distal joint's static model and play, from a sweep.
    let cal = crate::util::distal_calibration(dir.path());
    let emu = emulate(dir.path(), "encoder-board", &[]);
    let log = dir.path().join("comp.mcap");
    let o = cannula(
        dir.path(),
        &[
            "record",
            "--protocol",
            protocol.to_str().unwrap(),
            "--encoders",
            emu.board.as_deref().unwrap(),
            "--calibration",
            cal.to_str().unwrap(),
            "--out",
            log.to_str().unwrap(),
        ],
    );
    assert_code(&o, 0);
    let c = counts(dir.path(), &log);
    assert_eq!(c["/cannula/joints/desired"], c["/cannula/joints/commanded"], "{c:?}");
    // Read with mcap-ros2-support: the desired distal is the protocol's 30°;
    // the commands sent are not (the fitted gain and play are inverted).
    let max = |topic: &str| crate::util::topic_max(&log, topic, "arm1/distal");
    let (desired, sent) = (max("/cannula/joints/desired"), max("/cannula/joints/commanded"));
    assert!((desired - 30f64.to_radians()).abs() < 1e-9, "desired {desired}");
    assert!((sent - desired).abs() > 0.01, "sent {sent} rad, desired {desired} rad");
    // UDP commands are not a trajectory to compensate: refused, clearly.
    let o = cannula(
        dir.path(),
        &[
            "record",
            "--commands",
            "udp:127.0.0.1:9",
            "--calibration",
            cal.to_str().unwrap(),
            "--out",
            "u.mcap",
        ],
    );
    assert_code(&o, 1);
    assert!(
        stderr(&o).contains("UDP commands are sent as they come"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn csv_commands_drive_the_twin() {
    let dir = tempdir();
    let csv = dir.path().join("cmds.csv");
    std::fs::write(&csv, "t_s,distal,insertion\n0,0,0\n1,0.5,0.003\n2,0,0\n").unwrap();
    let log = dir.path().join("csv.mcap");
    let o = cannula(
        dir.path(),
        &[
            "record",
            "--commands",
            &format!("csv:{}", csv.display()),
            "--out",
            log.to_str().unwrap(),
        ],
    );
    assert_code(&o, 0);
    let c = counts(dir.path(), &log);
    assert_eq!(c["/cannula/joints/commanded"], 201, "{c:?}");
    let bad = dir.path().join("bad.csv");
    std::fs::write(&bad, "t_s,distal\n0,0\n1,oops\n").unwrap();
    let o = cannula(
        dir.path(),
        &[
            "record",
            "--commands",
            bad.to_str().unwrap(),
            "--out",
            dir.path().join("b.mcap").to_str().unwrap(),
        ],
    );
    assert_code(&o, 1);
    assert!(stderr(&o).contains("bad.csv:3:2"), "{}", stderr(&o));
    assert!(!dir.path().join("b.mcap").exists());
}

/// While `record` waits for its devices it says what it waits for and what
/// each device last said; Ctrl-C then says nothing was recorded, exits 1, and
/// leaves no log behind.
#[test]
fn the_wait_for_devices_says_what_it_waits_for_and_ctrl_c_leaves_nothing() {
    let dir = tempdir();
    let log = dir.path().join("never.mcap");
    let mut child = Command::new(bin())
        .args([
            "record",
            "--protocol",
            "fk-distal",
            "--tracker",
            "aurora:/dev/ttyNOPE7",
            "--out",
        ])
        .arg(&log)
        .current_dir(dir.path())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("record starts");
    let mut err = BufReader::new(child.stderr.take().expect("stderr"));
    let mut first = String::new();
    // The first report comes after 3 s.
    loop {
        first.clear();
        assert!(
            err.read_line(&mut first).expect("stderr line") > 0,
            "record ended early"
        );
        if first.starts_with("waiting") {
            break;
        }
    }
    assert!(
        first.contains("the Aurora at /dev/ttyNOPE7 to start tracking") && first.contains("cannot open"),
        "{first}"
    );
    let _ = Command::new("kill")
        .args(["-s", "INT", &child.id().to_string()])
        .status();
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut err, &mut rest).expect("stderr");
    let status = child.wait().expect("record ends");
    assert_eq!(status.code(), Some(1), "{rest}");
    assert!(
        rest.contains("nothing was recorded") && rest.contains("stopped after"),
        "{rest}"
    );
    assert!(!log.exists(), "a log was left behind");
}
