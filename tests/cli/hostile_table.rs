//! Runs every row of `tests/hostile-inputs.md`.

use std::path::{Path, PathBuf};

use cannula_schema::RosMessage;

use crate::util::*;

/// A ROS 2 MCAP written with the mcap crate, not ours: the channels
/// (topic, type) and five PoseStamped messages on the one named `on`.
fn ros2_log(channels: &[(&str, &str)], on: &str) -> Vec<u8> {
    let mut buf = std::io::Cursor::new(Vec::new());
    let mut w = mcap::WriteOptions::new().profile("ros2").create(&mut buf).unwrap();
    let pose = cannula_schema::encode(&cannula_schema::PoseStamped::default()).unwrap();
    for &(topic, type_name) in channels {
        let text = if type_name == cannula_schema::JointState::TYPE_NAME {
            cannula_schema::schemas::joint_state()
        } else {
            cannula_schema::schemas::pose_stamped()
        };
        let schema = w.add_schema(type_name, "ros2msg", text.as_bytes()).unwrap();
        let ch = w.add_channel(schema, topic, "cdr", &Default::default()).unwrap();
        if topic != on {
            continue;
        }
        for i in 0..5u32 {
            let header = mcap::records::MessageHeader {
                channel_id: ch,
                sequence: i,
                log_time: u64::from(i) * 1_000_000,
                publish_time: u64::from(i) * 1_000_000,
            };
            w.write_to_known_channel(&header, &pose).unwrap();
        }
    }
    w.finish().unwrap();
    drop(w);
    buf.into_inner()
}

/// Makes the input a row names, in `dir`.
fn make(input: &str, dir: &Path) -> PathBuf {
    let path = |name: &str| dir.join(name);
    let log = |p: &str| std::fs::read(shared_log(p)).unwrap();
    let robot = std::fs::read_to_string(repo().join("fixtures/robots/three-arm-tool.toml")).unwrap();
    let (name, bytes): (&str, Vec<u8>) = match input {
        "text file named `.mcap`" => ("notes.mcap", b"not a log\n".to_vec()),
        "empty file" => ("empty.mcap", Vec::new()),
        "valid MCAP without messages" => {
            let p = path("none.mcap");
            cannula_schema::LogWriter::create(&p, false).unwrap().finish().unwrap();
            return p;
        }
        "magic, then a record claiming 2⁶⁰ bytes" => {
            let mut b = b"\x89MCAP0\r\n".to_vec();
            b.push(0x01);
            b.extend((1u64 << 60).to_le_bytes());
            b.extend([0u8; 32]);
            ("huge.mcap", b)
        }
        "log cut at 60 % (recorder killed)" => {
            let b = log("combined");
            ("cut.mcap", b[..b.len() * 6 / 10].to_vec())
        }
        "log with 16 flipped bytes in a chunk" => {
            let mut b = log("fk-distal");
            damage_chunk(&mut b, "/tracker/tip_in_reference", 0.4, 16);
            ("flipped.mcap", b)
        }
        "log whose third chunk of tips claims 1 TiB uncompressed" => {
            let mut b = log("fk-distal");
            // The third chunk of tracked tips, found with the mcap crate; its
            // body starts with start time, end time, then the uncompressed size.
            let summary = mcap::Summary::read(&b).unwrap().unwrap();
            let mut tips: Vec<u64> = summary
                .chunk_indexes
                .iter()
                .filter(|ci| {
                    let topic = |id: &u16| summary.channels[id].topic.as_str();
                    ci.message_index_offsets
                        .keys()
                        .any(|id| topic(id) == "/tracker/tip_in_reference")
                })
                .map(|ci| ci.chunk_start_offset)
                .collect();
            tips.sort();
            let pos = tips[2] as usize;
            b[pos + 9 + 16..pos + 9 + 24].copy_from_slice(&(1u64 << 40).to_le_bytes());
            ("claims.mcap", b)
        }
        "magic and header, then a cut-off record" => {
            let b = log("fk-distal");
            // The first record is the header; keep it and 20 bytes of the next.
            let len = u64::from_le_bytes(b[9..17].try_into().unwrap()) as usize;
            ("header-only.mcap", b[..8 + 9 + len + 20].to_vec())
        }
        "log of format version 2.0" => {
            let mut buf = std::io::Cursor::new(Vec::new());
            let mut w = mcap::WriteOptions::new().profile("ros2").create(&mut buf).unwrap();
            let meta = [("format_version".to_owned(), "2.0".to_owned())].into_iter().collect();
            w.write_metadata(&mcap::records::Metadata {
                name: "cannula".into(),
                metadata: meta,
            })
            .unwrap();
            w.finish().unwrap();
            drop(w);
            ("future.mcap", buf.into_inner())
        }
        "robot file whose arm count differs from its arms" => (
            "robot.toml",
            robot.replacen("arm_count = 3", "arm_count = 2", 1).into_bytes(),
        ),
        "robot file with an unknown key" => (
            "robot.toml",
            robot
                .replacen("w0_mm = 2.3", "w0_mm = 2.3\ncolour = \"red\"", 1)
                .into_bytes(),
        ),
        "protocol file with a waypoint over a limit" => {
            ("p.toml", b"[joints]\ndistal_deg = [[0, 0], [5, 80]]\n".to_vec())
        }
        "protocol file whose times go backwards" => {
            ("p.toml", b"[joints]\ndistal_deg = [[0, 0], [5, 10], [4, 0]]\n".to_vec())
        }
        "existing output file" => ("exists.mcap", b"precious".to_vec()),
        "protocol file with a tip waypoint out of reach" => (
            "p.toml",
            b"tip_mm = [\n  [0, 1.15, 1.992, 353.8],\n  [5, 1.15, 1.992, 500],\n]\n".to_vec(),
        ),
        "protocol file with a tip waypoint of three numbers" => ("p.toml", b"tip_mm = [[0, 1, 2]]\n".to_vec()),
        "report of a text file named `.mcap`" => ("text.mcap", b"hello, not a log".to_vec()),
        "compensated recording of UDP commands" => ("cal.toml", b"unused".to_vec()),
        "log whose JointState channel carries PoseStamped bytes" => (
            "mismatch.mcap",
            ros2_log(&[("/joints", cannula_schema::JointState::TYPE_NAME)], "/joints"),
        ),
        "log whose joint and tip topics are defined but empty" => (
            "quiet.mcap",
            ros2_log(
                &[
                    ("/cannula/joints/commanded", cannula_schema::JointState::TYPE_NAME),
                    ("/tracker/tip_in_reference", cannula_schema::PoseStamped::TYPE_NAME),
                    ("/other", cannula_schema::PoseStamped::TYPE_NAME),
                ],
                "/other",
            ),
        ),
        "CSV of commands with a cell that is not a number" => ("cmds.csv", b"t_s,distal\n0,0\n1,oops\n".to_vec()),
        "protocol file that moves a joint faster than its maximum speed (too fast)" => (
            "fast.toml",
            b"[joints]\ndistal_deg = [[0, 0], [1, 0], [1.2, 30], [3, 0]]\n".to_vec(),
        ),
        "CSV of commands that starts away from home (a step at the first tick)" => {
            ("away.csv", b"t_s,distal\n0,0.5\n2,0\n".to_vec())
        }
        "robot file without a maximum speed, on an encoder board" => (
            "robot.toml",
            robot.replacen("max_speed_deg_s = 90.0, ", "", 1).into_bytes(),
        ),
        "key file that others can read" | "key file of 16 bytes" => {
            let p = path("lab.key");
            let n = if input == "key file of 16 bytes" { 16 } else { 32 };
            std::fs::write(&p, "ab".repeat(n)).unwrap();
            use std::os::unix::fs::PermissionsExt;
            let mode = if n == 16 { 0o600 } else { 0o644 };
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
            return p;
        }
        "twin config with a misspelt key" => ("twin.toml", b"jitter_m = 2e-5\ndistal_backlash = 1e-4\n".to_vec()),
        "twin config with a negative backlash" => ("twin.toml", b"\ndistal_backlash_m = -1e-4\n".to_vec()),
        "robot file whose proximal bend has no gear ratio" => (
            "robot.toml",
            cannula_model::DEFAULT_ROBOT_TOML
                .replacen("gear_ratio = 986.41, ", "", 1)
                .into_bytes(),
        ),
        "log whose joints never move" | "log of a 1.5 s protocol" => {
            let protocol = if input.contains("never") {
                "name = \"still\"\narm = 1\n[joints]\nproximal_deg = [[0, 0], [20, 0]]\n"
            } else {
                "name = \"short\"\narm = 1\n[joints]\ndistal_deg = [[0, 0], [0.5, 0], [1.5, 10]]\n"
            };
            std::fs::write(path("p.toml"), protocol).unwrap();
            let log = path("p.mcap");
            let o = cannula(dir, &["record", "--protocol", "p.toml", "--out", log.to_str().unwrap()]);
            assert_code(&o, 0);
            return log;
        }
        "calibration file made for arm 1" | "calibration file made for another robot" => {
            let cal = path("cal.toml");
            let good = shared_log("fk-distal");
            let o = cannula(
                dir,
                &[
                    "calibrate",
                    good.to_str().unwrap(),
                    "--out",
                    cal.to_str().unwrap(),
                    "--fit",
                    "lag,static",
                ],
            );
            assert_code(&o, 0);
            if input.contains("another robot") {
                let text = std::fs::read_to_string(&cal).unwrap();
                std::fs::write(&cal, text.replace("robot = \"three-arm-tool\"", "robot = \"two-dof\"")).unwrap();
            }
            return cal;
        }
        "compensated log (`record --calibration`), its calibration beside it as `{f}.toml`" => {
            let cal = make("calibration file made for arm 1", dir);
            let log = path("compensated.mcap");
            std::fs::copy(&cal, path("compensated.mcap.toml")).unwrap();
            let args = [
                "record",
                "--protocol",
                "fk-distal",
                "--calibration",
                cal.to_str().unwrap(),
            ];
            let o = cannula(dir, &[&args[..], &["--out", log.to_str().unwrap()]].concat());
            assert_code(&o, 0);
            return log;
        }
        "calibration file of version 1 (an older cannula's calibrated model)" => {
            let cal = make("calibration file made for arm 1", dir);
            let text = std::fs::read_to_string(&cal).unwrap();
            assert!(text.contains("version = 2"), "{text}");
            std::fs::write(&cal, text.replacen("version = 2", "version = 1", 1)).unwrap();
            return cal;
        }
        "log of a tracker without orientation (identity quaternions, written by mcap-ros2-support)" => {
            run_py(
                "calibration_plant.py",
                &[dir.to_str().unwrap(), "--identity-orientation"],
            );
            return dir.join("train.mcap");
        }
        "held-out log of the twin without mechanical errors, for a fit on the default twin's" => {
            // The nominal model is this twin's truth: what the default
            // twin's calibration corrects, it gets wrong here.
            let p = path("ideal.mcap");
            let twin = repo().join("fixtures/twin/ideal-mechanics.toml");
            let o = cannula(
                dir,
                &[
                    "record",
                    "--protocol",
                    "fk-distal",
                    "--seed",
                    "3",
                    "--twin-config",
                    twin.to_str().unwrap(),
                    "--out",
                    p.to_str().unwrap(),
                ],
            );
            assert_code(&o, 0);
            return p;
        }
        "good log, its delay fitted alone" | "protocol `identify` for an arm the robot does not have" => {
            return PathBuf::new();
        }
        "malformed calibration file" => (
            "cal.toml",
            b"format = \"cannula-calibration\"\nversion = \"one\"\n".to_vec(),
        ),
        "existing calibration file" => ("cal.toml", b"precious".to_vec()),
        "good log (fk-distal: only the distal moves)" => return PathBuf::new(),
        // Linux's device that takes no bytes: every write fails with ENOSPC,
        // on the log's writer thread.
        "a disk that is full (`/dev/full`)" => return PathBuf::from("/dev/full"),
        "encoder board URL without a port"
        | "Aurora URL with a baud rate the Aurora lacks"
        | "emulator fault that does not parse" => {
            return PathBuf::new();
        }
        "good log, tip topic that is not there"
        | "good log, neither topic there (a ROS log read without naming its topics)"
        | "good log, arm that does not exist"
        | "joint value outside its limit"
        | "IK target that is not a number"
        | "IK target out of reach"
        | "IK start outside the limits"
        | "report into a directory that is not there"
        | "unkeyed UDP commands on a network address" => {
            return PathBuf::new();
        }
        other => panic!("tests/hostile-inputs.md names an input this test cannot make: {other}"),
    };
    let p = path(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

/// Runs one row; `Err` says what did not hold.
fn run_row(row: &[String], good: &Path) -> Result<(), String> {
    let [input, command, exit, message] = row else {
        return Err(format!("bad row {row:?}"));
    };
    let d = tempdir();
    let f = make(input, d.path());
    let out = d.path().join("out.mcap");
    let line = command
        .trim_matches('`')
        .replace("{f}", f.to_str().unwrap())
        .replace("{log}", good.to_str().unwrap())
        .replace("{out}", out.to_str().unwrap());
    let args: Vec<&str> = line.split_whitespace().collect();
    let o = cannula(d.path(), &args);
    let text = format!("{}{}", stdout(&o), stderr(&o));
    let want: i32 = exit
        .parse()
        .map_err(|_| format!("{input}: exit `{exit}` is not a number"))?;
    if o.status.code() != Some(want) {
        return Err(format!(
            "{input} / {command}: exit {:?}, not {want}: {text}",
            o.status.code()
        ));
    }
    if !text.contains(message.as_str()) {
        return Err(format!("{input} / {command}: expected `{message}` in:\n{text}"));
    }
    if text.contains("panicked") {
        return Err(format!("{input}: {text}"));
    }
    if (input == "existing output file" || input == "existing calibration file")
        && std::fs::read(&f).ok().as_deref() != Some(b"precious".as_slice())
    {
        return Err(format!("{input}: the existing file was changed"));
    }
    Ok(())
}

/// Every row runs, and every row that fails is reported, not only the first.
#[test]
fn every_row_of_the_hostile_inputs_table() {
    let text = std::fs::read_to_string(repo().join("tests/hostile-inputs.md")).unwrap();
    // The live inputs after it are tests of their own.
    let table = text.split("\n## ").next().unwrap_or_default();
    let rows: Vec<Vec<String>> = table
        .lines()
        .filter(|l| l.starts_with('|') && !l.starts_with("| input") && !l.starts_with("|---"))
        .map(|l| l.trim_matches('|').split(" | ").map(|c| c.trim().to_owned()).collect())
        .collect();
    assert!(rows.len() >= 15, "the table has {} rows", rows.len());
    let good = shared_log("fk-distal");
    let failures: Vec<String> = rows
        .iter()
        .filter_map(|row| {
            // A row whose input cannot be made panics in `make`: that too is a failure of its row.
            std::panic::catch_unwind(|| run_row(row, &good))
                .unwrap_or_else(|_| Err(format!("{}: panicked while making or running it", row[0])))
                .err()
        })
        .collect();
    assert!(
        failures.is_empty(),
        "{} of {} rows failed:\n{}",
        failures.len(),
        rows.len(),
        failures.join("\n\n")
    );
}
