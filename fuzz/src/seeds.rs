//! The seed corpora: small valid inputs of every target, made by our writers
//! and, for MCAP, also re-written by the plain `mcap` crate without compression
//! (so that mutations reach the records, not only the zstd frames).

use std::path::Path;
use std::sync::atomic::AtomicBool;

use anyhow::Context;
use cannula_devices::aurora::protocol::{self as p, HandleStatus, ToolInfo, ToolReading, ToolState, TrackingReply};
use cannula_devices::board::{BoardMessage, HostMessage};
use cannula_schema::*;

fn put(root: &Path, target: &str, name: &str, bytes: &[u8]) -> anyhow::Result<()> {
    let dir = root.join(target);
    std::fs::create_dir_all(&dir)?;
    std::fs::write(dir.join(format!("seed-{name}")), bytes).with_context(|| format!("{target}/{name}"))
}

/// The MCAP records of `bytes` from `at` on, as (offset, opcode): each is an
/// opcode, a u64 little-endian length and that many bytes. Stops at the
/// first whose header does not fit.
fn records(bytes: &[u8], mut at: usize) -> impl Iterator<Item = (usize, u8)> + '_ {
    std::iter::from_fn(move || {
        let head = bytes.get(at..at.checked_add(9)?)?;
        let len = usize::try_from(u64::from_le_bytes(head[1..].try_into().ok()?)).ok()?;
        let here = at;
        at = at.checked_add(9)?.checked_add(len)?;
        Some((here, head[0]))
    })
}

/// `log` up to its data-end record (opcode 0x0F), the records after the magic.
fn cut_at_data_end(log: &[u8]) -> Option<&[u8]> {
    records(log, 8).find(|&(_, op)| op == 0x0F).map(|(at, _)| &log[..at])
}

/// `log` (uncompressed chunks) with its first chunk's first message record
/// given a length past the chunk's end, and the chunk's CRC made right again.
/// A chunk's body: start and end time (u64 each), uncompressed size (u64),
/// uncompressed CRC (u32), compression (u32-prefixed string), records
/// (u64-prefixed).
fn damage_inside_chunk(log: &[u8]) -> Option<Vec<u8>> {
    let (at, _) = records(log, 8).find(|&(_, op)| op == 0x06)?;
    let crc_at = at + 9 + 24;
    let compression_len = u32::from_le_bytes(log.get(crc_at + 4..crc_at + 8)?.try_into().ok()?);
    if compression_len != 0 {
        return None;
    }
    let records_at = crc_at + 8 + 8;
    let records_len = usize::try_from(u64::from_le_bytes(
        log.get(records_at - 8..records_at)?.try_into().ok()?,
    ))
    .ok()?;
    let inside = log.get(records_at..records_at.checked_add(records_len)?)?;
    let (message, _) = records(inside, 0).find(|&(_, op)| op == 0x05)?;
    let mut out = log.to_vec();
    let len_at = records_at + message + 1;
    out[len_at..len_at + 8].copy_from_slice(&(records_len as u64 * 2).to_le_bytes());
    let crc = crc32fast::hash(&out[records_at..records_at + records_len]);
    out[crc_at..crc_at + 4].copy_from_slice(&crc.to_le_bytes());
    Some(out)
}

fn tiny_log() -> anyhow::Result<Vec<u8>> {
    use cannula_recorder::{Protocol, RecordOptions, TwinConfig};
    // Unique to this call and removed when it drops (it was a fixed per-pid path).
    let dir = tempfile::Builder::new().prefix("cannula-seed-").tempdir()?;
    let out = dir.path().join("tiny.mcap");
    let protocol = Protocol {
        name: "tiny".into(),
        description: "a fuzz seed".into(),
        arm: 1,
        waypoints: [("distal".to_owned(), vec![(0.0, 0.0), (0.05, 0.0), (0.2, 0.2)])]
            .into_iter()
            .collect(),
        segments: vec![ProtocolSegment {
            name: "rest".into(),
            start_s: 0.0,
            end_s: 0.05,
        }],
        duration_s: 0.2,
        tip_waypoints: Vec::new(),
        origins: Default::default(),
    };
    let options = RecordOptions {
        allow_slew: false,
        compensation: None,
        protocol,
        arm: None,
        seed: 1,
        start_time_ns: 1_767_225_600_000_000_000,
        realtime: false,
        out: out.clone(),
        overwrite: true,
        twin: TwinConfig {
            missing_fraction: 0.0,
            ..TwinConfig::default()
        },
        tap: None,
    };
    cannula_recorder::record(
        &cannula_model::Robot::three_arm_tool(),
        &options,
        &AtomicBool::new(false),
        |_, _| {},
    )?;
    Ok(std::fs::read(&out)?)
}

/// The same messages, written by the `mcap` crate with no compression and no chunk indexes' compression.
fn uncompressed(log: &[u8]) -> anyhow::Result<Vec<u8>> {
    let mut out = std::io::Cursor::new(Vec::new());
    let mut w = mcap::WriteOptions::new()
        .compression(None)
        .profile("ros2")
        .create(&mut out)?;
    for m in mcap::MessageStream::new(log)? {
        w.write(&m?)?;
    }
    w.finish()?;
    drop(w);
    Ok(out.into_inner())
}

fn header(ns: i64, frame: &str) -> Header {
    Header {
        stamp: Time::from_nanos(ns),
        frame_id: frame.into(),
    }
}

fn pose() -> Pose {
    Pose {
        position: Point {
            x: 0.01,
            y: -0.02,
            z: 0.3,
        },
        orientation: Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        },
    }
}

fn reply() -> TrackingReply {
    TrackingReply {
        tools: vec![
            ToolReading {
                handle: 0x0A,
                state: ToolState::Valid {
                    q: [1.0, 0.0, 0.0, 0.0],
                    position_mm: [10.0, -20.0, -300.0],
                    rms_error_mm: 0.2,
                },
                port_status: 0x31,
                frame_number: 1234,
            },
            ToolReading {
                handle: 0x0B,
                state: ToolState::Missing,
                port_status: 0x31,
                frame_number: 1234,
            },
        ],
        system_status: 0,
    }
}

/// Writes every target's seeds under `root`.
pub fn write_all(root: &Path) -> anyhow::Result<()> {
    let log = tiny_log()?;
    let plain = uncompressed(&log)?;
    for t in ["mcap_frames", "mcap_info", "mcap_file_vs_bytes", "mcap_recover"] {
        put(root, t, "twin-zstd.mcap", &log)?;
        put(root, t, "twin-uncompressed.mcap", &plain)?;
    }
    // A recording cut off mid-chunk, as a killed recorder leaves it: the
    // coverage report (scripts/fuzz-coverage.sh) found no corpus file without
    // a data-end record.
    put(root, "mcap_recover", "twin-cut.mcap", &plain[..plain.len() * 2 / 3])?;
    // And one cut just before its data-end record: every record whole, the
    // end missing (`schema/src/recover.rs`'s "cut off" without a damaged record).
    let whole = cut_at_data_end(&plain).context("the seed log has no data-end record")?;
    put(root, "mcap_recover", "twin-cut-at-record.mcap", whole)?;
    // And one whose first chunk's CRC is right but whose first message inside
    // it claims more bytes than the chunk holds: a mutation that damages a
    // record breaks the CRC first, so no run reached recover.rs's "a record
    // inside a chunk is damaged".
    let damaged = damage_inside_chunk(&plain).context("the seed log has no message in a chunk")?;
    put(root, "mcap_recover", "twin-record-damaged-under-crc.mcap", &damaged)?;
    let names = vec!["arm1/insertion".to_owned(), "arm1/distal".to_owned()];
    let js = JointState {
        header: header(5, ""),
        name: names.clone(),
        position: vec![0.01, 0.5],
        velocity: vec![],
        effort: vec![],
    };
    put(root, "cdr_joint_state", "joint-state", &encode(&js)?)?;
    put(root, "cdr_joint_positions", "joint-state", &encode(&js)?)?;
    put(
        root,
        "cdr_pose_stamped",
        "pose",
        &encode(&PoseStamped {
            header: header(7, "reference"),
            pose: pose(),
        })?,
    )?;
    let tf = TfMessage {
        transforms: vec![TransformStamped {
            header: header(0, "base"),
            child_frame_id: "reference".into(),
            transform: Transform {
                translation: Vector3 { x: 0.1, y: 0.0, z: 0.3 },
                rotation: pose().orientation,
            },
        }],
    };
    put(root, "cdr_tf_message", "tf", &encode(&tf)?)?;
    let ec = EncoderCounts {
        header: header(9, ""),
        name: names,
        counts: vec![-5, 1_000_000],
    };
    put(root, "cdr_encoder_counts", "counts", &encode(&ec)?)?;
    let sensor = |name: &str, status| SensorPose {
        name: name.into(),
        port_handle: 0x0A,
        status,
        pose: pose(),
        rms_error_m: 1e-4,
        port_status: 0x31,
    };
    let tf_frame = TrackerFrame {
        header: header(11, "tracker"),
        frame_number: 77,
        sensors: vec![sensor("reference", 1), sensor("tip", 2)],
    };
    put(root, "cdr_tracker_frame", "frame", &encode(&tf_frame)?)?;
    let ev = Event {
        header: header(13, ""),
        source: "tracker".into(),
        kind: event_kind::GAP_START.into(),
        text: "unplugged".into(),
    };
    put(root, "cdr_event", "event", &encode(&ev)?)?;

    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures");
    for name in ["three-arm-tool", "two-dof-notched-tool"] {
        let text = std::fs::read(fixtures.join(format!("robots/{name}.toml")))?;
        put(root, "robot_toml", &format!("{name}.toml"), &text)?;
    }
    // tip-square sets its arm by IK (`tip_mm`), which no mutation of
    // example.toml reached.
    for name in ["example", "tip-square"] {
        let text = std::fs::read(fixtures.join(format!("protocols/{name}.toml")))?;
        put(root, "protocol_toml", &format!("{name}.toml"), &text)?;
    }
    put(
        root,
        "commands_csv",
        "cmds.csv",
        b"t_s,arm1/distal,insertion\n0,0,0\n2,0.5,\n4,0,0.01\n",
    )?;
    put(
        root,
        "udp_command",
        "flat.json",
        br#"{"arm1/distal": 0.5, "insertion": 0.01}"#,
    )?;
    put(
        root,
        "udp_command",
        "nested.json",
        br#"{"t": 1.5, "joints": {"rotation": -1.0}}"#,
    )?;

    put(root, "aurora_bx", "two-tools", &p::encode_bx(&reply()))?;
    let key = cannula_recorder::bench::keyed::Key::from_bytes(vec![0x5a; 32], "fuzz.key".into())
        .map_err(anyhow::Error::msg)?;
    put(
        root,
        "udp_keyed",
        "signed",
        key.sign(r#"{"arm1/distal": 0.5, "seq": 7}"#).as_bytes(),
    )?;
    put(
        root,
        "udp_keyed",
        "signed-tip",
        key.sign(r#"{"tip_mm": [1, 2, 357.8], "seq": 8}"#).as_bytes(),
    )?;
    put(
        root,
        "twin_toml",
        "default.toml",
        cannula_recorder::TwinConfig::default().to_toml().as_bytes(),
    )?;
    put(
        root,
        "twin_toml",
        "two-keys.toml",
        b"distal_backlash_m = 1e-4\nlatency_s = 0.02\n",
    )?;
    let tx = p::text_reply(&p::format_tx(&reply()));
    put(root, "aurora_tx", "two-tools", &tx[..tx.len() - 1])?;
    let phsr = p::format_phsr(&[
        HandleStatus {
            handle: 0x0A,
            status: 0x31,
        },
        HandleStatus {
            handle: 0x0B,
            status: 0x01,
        },
    ]);
    put(root, "aurora_text", "phsr", phsr.as_bytes())?;
    let info = ToolInfo {
        tool_type: "0A000000".into(),
        manufacturer: "NDI".into(),
        revision: "001".into(),
        serial_number: "3A1B2C4D".into(),
        port: 2,
        channel: 0,
        system_type: '1',
        wired: true,
        ..ToolInfo::default()
    };
    let phinf = p::format_phinf(&info, p::phinf_option::DRIVER).unwrap_or_default();
    put(root, "aurora_text", "phinf", phinf.as_bytes())?;
    put(root, "aurora_text", "command", b"PHSR:0020FF")?;
    let session: Vec<u8> = [
        "INIT:",
        "COMM:50000",
        "PHSR:02",
        "PINIT:0A",
        "PHSR:03",
        "PENA:0AD",
        "PHINF:0A0021",
        "TSTART:",
        "BX:0001",
        "TX:0001",
        "TSTOP:",
    ]
    .iter()
    .flat_map(|c| p::command(c))
    .collect();
    put(root, "aurora_peer", "session", &session)?;
    let lines: Vec<Vec<u8>> = vec![
        BoardMessage::Enc {
            t_us: 1_000_000,
            counts: vec![0, -5, 12, 1540],
        }
        .to_line(),
        BoardMessage::Id {
            name: "teensy".into(),
            version: 1,
            motors: 12,
        }
        .to_line(),
        BoardMessage::Nak {
            seq: 3,
            reason: "count".into(),
        }
        .to_line(),
        HostMessage::Set {
            seq: 1,
            counts: vec![0; 12],
        }
        .to_line(),
        HostMessage::Rate(100).to_line(),
    ];
    for (i, l) in lines.iter().enumerate() {
        put(root, "board_line", &format!("line{i}"), l)?;
    }
    println!("seeds written under {}", root.display());
    Ok(())
}
