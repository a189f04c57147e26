//! The bench's guards, end to end: who may command it (keyed UDP, loopback
//! without a key) and how fast (the robot file's maximum speeds, for every
//! command source). What was commanded is read back with mcap-ros2-support
//! (tests/interop/joint_speeds.py), and the datagrams are signed with Python's
//! own hmac (tests/interop/udp_sign.py), not with our code.

use std::collections::BTreeMap;
use std::io::BufRead;
use std::path::Path;
use std::process::{Command, Stdio};

use crate::util::{assert_code, bin, cannula, stderr, tempdir};

/// The three-arm tool's maximum speeds (fixtures/robots/three-arm-tool.toml), SI.
fn max_speed(joint: &str) -> f64 {
    match joint.split('/').nth(1).unwrap_or(joint) {
        "insertion" => 4.0e-3,
        "rotation" => 240f64.to_radians(),
        "proximal" => 30f64.to_radians(),
        "distal" => 90f64.to_radians(),
        other => panic!("no joint {other}"),
    }
}

/// Per joint: the fastest it moved on `topic` and its last value; and the
/// number of events of `kind`.
fn speeds(log: &Path, topic: &str, kind: &str) -> (BTreeMap<String, (f64, f64)>, u64) {
    let out = crate::util::run_py("joint_speeds.py", &[log.to_str().unwrap(), topic, kind]);
    let mut joints = BTreeMap::new();
    let mut events = 0;
    for line in out.lines() {
        let parts: Vec<&str> = line.split_whitespace().collect();
        match parts.as_slice() {
            ["events", n] => events = n.parse().unwrap(),
            [name, speed, last] => {
                joints.insert((*name).to_owned(), (speed.parse().unwrap(), last.parse().unwrap()));
            }
            _ => panic!("joint_speeds.py: {line}"),
        }
    }
    (joints, events)
}

/// Asserts that no commanded joint moved faster than the robot file allows.
#[track_caller]
fn within_speeds(log: &Path) -> BTreeMap<String, (f64, f64)> {
    let (joints, _) = speeds(log, "/cannula/joints/commanded", "slewed");
    assert!(!joints.is_empty());
    for (name, (speed, _)) in &joints {
        assert!(
            *speed <= max_speed(name) * (1.0 + 1e-6),
            "{name} commanded at {speed} /s, above its {} /s",
            max_speed(name)
        );
    }
    joints
}

#[test]
fn a_protocol_too_fast_is_refused_at_load_and_slewed_with_allow_slew() {
    let dir = tempdir();
    let p = dir.path().join("jump.toml");
    // Distal 0 → 60° in 0.1 s (600°/s), insertion 0 → 10 mm in 0.5 s (20 mm/s).
    std::fs::write(
        &p,
        "[joints]\ndistal_deg = [[0, 0], [0.5, 0], [0.6, 60], [2, 60], [2.1, 0], [3, 0]]\ninsertion_mm = [[0, 0], [0.5, 0], [1, 10], [3, 10]]\n",
    )
    .unwrap();
    let log = dir.path().join("jump.mcap");
    let args = [
        "record",
        "--protocol",
        p.to_str().unwrap(),
        "--out",
        log.to_str().unwrap(),
    ];
    let o = cannula(dir.path(), &args);
    assert_code(&o, 1);
    let err = stderr(&o);
    assert!(err.contains("jump.toml:2:") && err.contains("--allow-slew"), "{err}");
    assert!(!log.exists(), "nothing recorded");
    let o = cannula(dir.path(), &[&args[..], &["--allow-slew"]].concat());
    assert_code(&o, 0);
    assert!(stderr(&o).contains("slewed"), "{}", stderr(&o));
    let joints = within_speeds(&log);
    // The slews still get there: distal back home, insertion at 10 mm.
    assert!(joints["arm1/insertion"].1 > 0.0099, "{joints:?}");
    let (_, slews) = speeds(&log, "/cannula/joints/commanded", "slewed");
    assert!(slews >= 3, "{slews} slews noted (distal up, down, insertion)");
}

#[test]
fn csv_and_tip_protocols_on_the_emulated_board_stay_within_the_speeds() {
    let dir = tempdir();
    let emu = crate::bench::emulate(dir.path(), "encoder-board", &[]);
    let csv = dir.path().join("step.csv");
    std::fs::write(
        &csv,
        "t_s,distal,rotation\n0,0,0\n1,0,0\n1.01,1.0,1.5\n2.5,1.0,1.5\n2.51,0,0\n3,0,0\n",
    )
    .unwrap();
    let log = dir.path().join("csv.mcap");
    let o = cannula(
        dir.path(),
        &[
            "record",
            "--commands",
            csv.to_str().unwrap(),
            "--encoders",
            emu.board.as_deref().unwrap(),
            "--allow-slew",
            "--out",
            log.to_str().unwrap(),
        ],
    );
    assert_code(&o, 0);
    let joints = within_speeds(&log);
    assert!(
        joints["arm1/distal"].0 > 0.9 * max_speed("distal"),
        "slewed at its speed: {joints:?}"
    );
    // A tip protocol: every joint it solves for stays within its speed.
    let tip = crate::util::repo().join("fixtures/protocols/tip-square.toml");
    let log = dir.path().join("tip.mcap");
    let o = cannula(
        dir.path(),
        &[
            "record",
            "--protocol",
            tip.to_str().unwrap(),
            "--duration",
            "20",
            "--out",
            log.to_str().unwrap(),
        ],
    );
    assert_code(&o, 0);
    within_speeds(&log);
}

#[test]
fn pre_compensated_commands_are_slewed_too() {
    let dir = tempdir();
    let cal = crate::util::distal_calibration(dir.path());
    let log = dir.path().join("comp.mcap");
    let o = cannula(
        dir.path(),
        &[
            "record",
            "--protocol",
            "fk-distal",
            "--duration",
            "70",
            "--calibration",
            cal.to_str().unwrap(),
            "--out",
            log.to_str().unwrap(),
        ],
    );
    assert_code(&o, 0);
    // The play's inversion jumps at each reversal; the limiter slews it.
    within_speeds(&log);
}

#[test]
fn an_unkeyed_stream_on_a_network_address_is_refused() {
    let dir = tempdir();
    let o = cannula(
        dir.path(),
        &[
            "record",
            "--commands",
            "udp:0.0.0.0:9000",
            "--duration",
            "1",
            "--out",
            "x.mcap",
        ],
    );
    assert_code(&o, 1);
    let err = stderr(&o);
    assert!(err.contains("loopback") && err.contains("?key=FILE"), "{err}");
    assert!(!dir.path().join("x.mcap").exists());
}

/// A key file of 32 bytes, readable by its owner only.
fn key_file(dir: &Path, name: &str, byte: u8) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, format!("{}\n", format!("{byte:02x}").repeat(32))).unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).unwrap();
    }
    p
}

/// A datagram signed by Python's hmac.
fn signed(key: &Path, seq: i64, json: &str) -> String {
    crate::util::run_py("udp_sign.py", &[key.to_str().unwrap(), &seq.to_string(), json])
        .trim()
        .to_owned()
}

/// Starts `record` on a keyed stream bound to port 0 and returns it with the
/// port it printed; the rest of its stderr is collected by a thread.
fn keyed_recording(
    dir: &Path,
    key: &Path,
    log: &Path,
    seconds: &str,
) -> (std::process::Child, u16, std::thread::JoinHandle<String>) {
    let mut rec = Command::new(bin())
        .args(["record", "--commands"])
        .arg(format!("udp:127.0.0.1:0?key={}", key.display()))
        .args(["--duration", seconds, "--out"])
        .arg(log)
        .current_dir(dir)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = std::io::BufReader::new(rec.stderr.take().unwrap()).lines();
    let mut port = None;
    for line in lines.by_ref() {
        let line = line.unwrap();
        if let Some(rest) = line.strip_prefix("listening for commands on udp:127.0.0.1:") {
            port = rest.split_whitespace().next().and_then(|p| p.parse().ok());
            assert!(line.contains("keyed"), "{line}");
            break;
        }
    }
    let port = port.expect("record printed the port it bound");
    let rest = std::thread::spawn(move || lines.map_while(Result::ok).collect::<Vec<_>>().join("\n"));
    (rec, port, rest)
}

#[test]
fn a_keyed_stream_takes_only_signed_datagrams_with_a_rising_seq() {
    let dir = tempdir();
    let key = key_file(dir.path(), "lab.key", 0x5a);
    let wrong = key_file(dir.path(), "wrong.key", 0x17);
    let log = dir.path().join("keyed.mcap");
    let (rec, port, rest) = keyed_recording(dir.path(), &key, &log, "4");
    let to = format!("127.0.0.1:{port}");
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let send = |d: &[u8]| {
        sock.send_to(d, &to).unwrap();
        std::thread::sleep(std::time::Duration::from_millis(150));
    };
    let a = signed(&key, 1, r#"{"arm1/distal": 0.2}"#);
    let b = signed(&key, 2, r#"{"arm1/distal": 0.4}"#);
    send(a.as_bytes());
    send(b.as_bytes());
    // A replay of a, a flipped bit, a wrong key, no MAC at all.
    send(a.as_bytes());
    let mut flipped = signed(&key, 3, r#"{"arm1/distal": 0.7}"#).into_bytes();
    flipped[10] ^= 0x01;
    send(&flipped);
    send(signed(&wrong, 4, r#"{"arm1/distal": 0.7}"#).as_bytes());
    send(br#"{"arm1/distal": 0.7, "seq": 5}"#);
    // Signed by `cannula send` (its seq, the clock in µs, is above 2): taken.
    let o = cannula(
        dir.path(),
        &[
            "send",
            "--to",
            &to,
            "--key",
            key.to_str().unwrap(),
            r#"{"arm1/proximal": 0.1}"#,
        ],
    );
    assert_code(&o, 0);
    let o = rec.wait_with_output().unwrap();
    let err = rest.join().unwrap();
    assert_eq!(o.status.code(), Some(3), "{err}");
    assert!(err.contains("4 UDP datagrams dropped"), "{err}");
    let (joints, dropped) = speeds(&log, "/cannula/joints/commanded", "dropped_datagrams");
    assert!(dropped >= 1, "dropped datagrams on /cannula/events");
    let (distal, proximal) = (joints["arm1/distal"], joints["arm1/proximal"]);
    assert!((distal.1 - 0.4).abs() < 1e-12, "distal ends at b's 0.4 rad: {distal:?}");
    assert!(
        (proximal.1 - 0.1).abs() < 1e-12,
        "cannula send's command was taken: {proximal:?}"
    );
    let max = crate::util::topic_max(&log, "/cannula/joints/commanded", "arm1/distal");
    assert!(
        (max - 0.4).abs() < 1e-12,
        "no dropped datagram moved the distal: max {max}"
    );
    within_speeds(&log);
    // Each silence of over 0.5 s after a datagram is said once: at least
    // the one after the last (the Python signing between sends may make another).
    let (_, held) = speeds(&log, "/cannula/joints/commanded", "commands_held");
    assert!((1..=3).contains(&held), "{held} holds");
}

#[test]
fn a_key_file_others_can_read_is_refused() {
    let dir = tempdir();
    let key = key_file(dir.path(), "open.key", 1);
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).unwrap();
    }
    let o = cannula(
        dir.path(),
        &[
            "record",
            "--commands",
            &format!("udp:0.0.0.0:0?key={}", key.display()),
            "--duration",
            "1",
            "--out",
            "x.mcap",
        ],
    );
    assert_code(&o, 1);
    assert!(stderr(&o).contains("chmod 600"), "{}", stderr(&o));
}

#[test]
fn a_flood_of_forged_datagrams_is_counted_in_at_most_one_event_a_second() {
    let dir = tempdir();
    let key = key_file(dir.path(), "lab.key", 0x33);
    let log = dir.path().join("flood.mcap");
    let (rec, port, rest) = keyed_recording(dir.path(), &key, &log, "4");
    let to = format!("127.0.0.1:{port}");
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    // 10,000 forged datagrams in about a second (bounded: paced in bursts of 100).
    let forged =
        br#"{"arm1/distal": 1.2, "seq": 99} hmac=00000000000000000000000000000000000000000000000000000000000000ff"#;
    let start = std::time::Instant::now();
    let mut sent = 0u64;
    for burst in 0..100u32 {
        for _ in 0..100 {
            if sock.send_to(forged, &to).is_ok() {
                sent += 1;
            }
        }
        let due = std::time::Duration::from_millis(10) * (burst + 1);
        if let Some(wait) = due.checked_sub(start.elapsed()) {
            std::thread::sleep(wait);
        }
    }
    let valid = signed(&key, 1, r#"{"arm1/distal": 0.3}"#);
    sock.send_to(valid.as_bytes(), &to).unwrap();
    let o = rec.wait_with_output().unwrap();
    let err = rest.join().unwrap();
    assert_eq!(o.status.code(), Some(3), "{err}");
    // Every dropped datagram is counted, in events at most once a second.
    let counted: u64 = err
        .find(" UDP datagrams dropped")
        .and_then(|at| err[..at].rsplit(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no count of dropped datagrams in: {err}"));
    // (Loopback may itself drop datagrams when the socket's buffer is full.)
    assert!(counted <= sent && counted >= sent / 2, "{counted} of {sent} counted");
    let (joints, events) = speeds(&log, "/cannula/joints/commanded", "dropped_datagrams");
    assert!((1..=6).contains(&events), "{events} events in 4 s");
    let max = crate::util::topic_max(&log, "/cannula/joints/commanded", "arm1/distal");
    assert!(
        (max - 0.3).abs() < 1e-12,
        "only the valid datagram moved the distal: {max}, {joints:?}"
    );
}

/// Two minutes of the fault soak (tests/interop/bench_soak.py; one hour of it
/// is in BENCHMARKS.md): six faults, each marked, data lost only inside them,
/// nothing moved by a dropped datagram, memory flat, the log analyzable.
#[test]
fn a_two_minute_fault_soak_marks_every_fault_and_loses_data_only_inside_them() {
    let dir = tempdir();
    let out = crate::util::run_py("bench_soak.py", &[bin(), "2", dir.path().to_str().unwrap()]);
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out}"));
    assert_eq!(v["faults"], 6, "{v}");
    for (fault, marked) in v["marked"].as_object().unwrap() {
        assert_eq!(marked, true, "{fault} not marked on /cannula/events: {v}");
    }
    assert_eq!(v["gaps_outside_fault_windows"].as_array().unwrap().len(), 0, "{v}");
    assert!(
        v["commanded_distal_max"].as_f64().unwrap() <= 0.3 + 1e-9,
        "a forged datagram moved the distal: {v}"
    );
    assert_eq!(
        v["replayed_datagram_was_taken_once"], true,
        "the datagram replayed later was never taken, so the replay proves nothing: {v}"
    );
    assert_eq!(
        v["proximal_moved_after_start"], false,
        "a replayed datagram moved the proximal: {v}"
    );
    assert_eq!(v["record_exit"], 3, "{v}");
    assert!(matches!(v["errors_exit"].as_i64(), Some(0 | 3)), "{v}");
    let (first, second) = (
        v["rss_first_half_max_kib"].as_f64().unwrap(),
        v["rss_second_half_max_kib"].as_f64().unwrap(),
    );
    assert!(second <= first * 1.2 + 4096.0, "memory grew: {first} → {second} KiB");
}
