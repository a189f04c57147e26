//! Fuzz targets for every parser that reads bytes from outside, and a small
//! seeded mutation fuzzer to drive them on the stable toolchain (`cargo fuzz`
//! needs nightly, which these machines do not have).
//!
//! The fuzzer has no coverage instrumentation. Its feedback is the outcome:
//! an input that ends in an outcome not seen before (Ok, or an error whose
//! text, digits removed, is new) joins the corpus. Errors say where parsing
//! stopped, so a new outcome usually means the input got somewhere new.
//! Every target runs under `catch_unwind`; a panic is a crash, saved for a
//! regression test.
//!
//! `cargo run --release -p cannula-fuzz -- run all --execs 1000000` fuzzes,
//! `-- seed` rewrites the seed corpora, and the `replay` test runs every
//! corpus and crash file through its target (in `.ci/run`, via `cargo test`).

use std::collections::HashSet;
use std::hash::{Hash, Hasher};
use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// What one execution ended in, for feedback: `Ok` or the error kind.
pub type Outcome = String;

/// A fuzz target: a name and the function that feeds it one input.
#[derive(Debug, Clone, Copy)]
pub struct Target {
    pub name: &'static str,
    /// Tokens worth inserting (keywords of a text format).
    pub dictionary: &'static [&'static str],
    pub run: fn(&[u8]) -> Outcome,
}

fn outcome<T, E: std::fmt::Display>(r: Result<T, E>) -> Outcome {
    match r {
        Ok(_) => "ok".to_owned(),
        Err(e) => kind_of(&e.to_string()),
    }
}

/// The kind of an error message: its first three words made only of letters,
/// after the `file:line:column:` location. Numbers, hex, quoted text and keys
/// name what the input held, not where parsing stopped.
pub fn kind_of(text: &str) -> Outcome {
    let rest = text
        .strip_prefix("fuzz.")
        .map_or(text, |r| r.split_once(": ").map_or(r, |(_, m)| m));
    rest.split_whitespace()
        .filter(|w| {
            w.len() > 1
                && w.chars().all(|c| c.is_ascii_lowercase() || c == ':' || c == ',')
                && !w.chars().all(|c| c.is_ascii_hexdigit())
        })
        .take(3)
        .collect::<Vec<_>>()
        .join(" ")
}

fn text(bytes: &[u8]) -> Option<&str> {
    std::str::from_utf8(bytes).ok()
}

/// Targets that need the `analyzer` feature (the AFL++ harness has it off).
pub const NEEDS_ANALYZER: &[&str] = &["mcap_frames"];

#[cfg(not(feature = "analyzer"))]
fn mcap_frames(_: &[u8]) -> Outcome {
    "built without the analyzer".to_owned()
}

#[cfg(feature = "analyzer")]
fn mcap_frames(bytes: &[u8]) -> Outcome {
    use cannula_analyzer::{Align, ReadOptions, analyze, read_log_bytes};
    let options = ReadOptions {
        keep_all_arms: true,
        ..Default::default()
    };
    let data = match read_log_bytes(Path::new("fuzz.mcap"), bytes.to_vec(), &options) {
        Ok(d) => d,
        Err(e) => return outcome::<(), _>(Err(e)),
    };
    for align in [Align::Home, Align::Rigid, Align::None] {
        let _ = analyze(&data, align);
    }
    "ok".to_owned()
}

fn mcap_info(bytes: &[u8]) -> Outcome {
    match cannula_schema::LogReader::from_bytes(Path::new("fuzz.mcap"), bytes.to_vec()) {
        Ok(r) => outcome(r.info()),
        Err(e) => outcome::<(), _>(Err(e)),
    }
}

/// The streamed file reader against the in-memory one: the same messages,
/// the same report, on any input (a differential check of two walkers).
fn mcap_file_vs_bytes(bytes: &[u8]) -> Outcome {
    use cannula_schema::LogReader;
    // A scratch directory of this call alone, removed when it drops: parallel
    // callers (the tests of one binary share a pid) never see each other's file.
    let Some(dir) = scratch() else { return "io".to_owned() };
    let path = dir.path().join("stream.mcap");
    if std::fs::write(&path, bytes).is_err() {
        return "io".to_owned();
    }
    let from_file = LogReader::open(&path);
    let from_bytes = LogReader::from_bytes(&path, bytes.to_vec());
    let (f, b) = match (from_file, from_bytes) {
        (Ok(f), Ok(b)) => (f, b),
        (Err(e1), Err(e2)) => {
            assert_eq!(e1.to_string(), e2.to_string(), "open and from_bytes refuse differently");
            return outcome::<(), _>(Err(e1));
        }
        (f, b) => panic!("open gave {:?}, from_bytes {:?}", f.is_ok(), b.is_ok()),
    };
    let collect = |r: &LogReader| {
        let mut msgs: Vec<(String, i64, usize)> = Vec::new();
        let report = r.for_each_message(|m| msgs.push((m.topic.to_owned(), m.log_time_ns, m.data.len())));
        (
            msgs,
            report
                .map(|r| (r.messages, r.complete, r.expected_messages, r.problem))
                .map_err(|e| e.to_string()),
        )
    };
    let (a, c) = (collect(&f), collect(&b));
    assert_eq!(a, c, "the streamed and the in-memory reader disagree");
    let (h1, h2) = (
        f.header().map_err(|e| e.to_string()),
        b.header().map_err(|e| e.to_string()),
    );
    assert_eq!(h1, h2, "the headers differ");
    match a.1 {
        Ok((_, _, _, Some(problem))) => kind_of(&problem),
        Ok(_) => "complete".to_owned(),
        Err(e) => kind_of(&e),
    }
}

/// A fresh scratch directory, unique to the caller and removed when dropped.
fn scratch() -> Option<tempfile::TempDir> {
    tempfile::Builder::new().prefix("cannula-fuzz-").tempdir().ok()
}

fn mcap_recover(bytes: &[u8]) -> Outcome {
    let Some(dir) = scratch() else { return "io".to_owned() };
    let input = dir.path().join("in.mcap");
    let output = dir.path().join("out.mcap");
    if std::fs::write(&input, bytes).is_err() {
        return "io".to_owned();
    }
    let r = cannula_schema::recover(&input, &output, true);
    let o = outcome(r);
    if o == "ok" {
        // What recover writes must read back.
        if let Ok(r) = cannula_schema::LogReader::open(&output) {
            let _ = r.info();
        }
    }
    o
}

macro_rules! cdr_target {
    ($fn:ident, $t:ty) => {
        fn $fn(bytes: &[u8]) -> Outcome {
            outcome(cannula_schema::decode::<$t>(bytes))
        }
    };
}

cdr_target!(cdr_joint_state, cannula_schema::JointState);
cdr_target!(cdr_pose_stamped, cannula_schema::PoseStamped);
cdr_target!(cdr_tf_message, cannula_schema::TfMessage);
cdr_target!(cdr_encoder_counts, cannula_schema::EncoderCounts);
cdr_target!(cdr_tracker_frame, cannula_schema::TrackerFrame);
cdr_target!(cdr_event, cannula_schema::Event);

fn cdr_joint_positions(bytes: &[u8]) -> Outcome {
    outcome(cannula_schema::decode_joint_positions(bytes))
}

fn robot_toml(bytes: &[u8]) -> Outcome {
    let Some(t) = text(bytes) else { return "utf8".into() };
    match cannula_model::Robot::from_toml_str(t, "fuzz.toml") {
        Ok(robot) => {
            // A robot that loads must be usable: FK, backbone and actuation at its limits.
            for arm in &robot.arms {
                let lo: Vec<f64> = arm.joints.iter().map(|j| j.min).collect();
                let hi: Vec<f64> = arm.joints.iter().map(|j| j.max).collect();
                let k = arm.kinematics();
                let _ = k.tip_pose(&lo);
                let _ = k.backbone(&hi, 4);
                for j in &arm.joints {
                    let mut play = j.actuation.new_play();
                    let _ = j.actuation.counts_from_joint(j.max, &mut play);
                }
            }
            "ok".into()
        }
        Err(e) => outcome::<(), _>(Err(e)),
    }
}

fn protocol_toml(bytes: &[u8]) -> Outcome {
    let Some(t) = text(bytes) else { return "utf8".into() };
    match cannula_recorder::protocol::from_toml_str(t, "fuzz.toml") {
        Ok(p) => {
            let _ = p.check(&cannula_model::Robot::three_arm_tool());
            for name in p.waypoints.keys() {
                let _ = p.value(name, p.duration_s * 0.5);
            }
            "ok".into()
        }
        Err(e) => outcome::<(), _>(Err(e)),
    }
}

fn commands_csv(bytes: &[u8]) -> Outcome {
    let Some(t) = text(bytes) else { return "utf8".into() };
    outcome(cannula_recorder::protocol::from_csv_str(t, "fuzz.csv", 1))
}

fn udp_command(bytes: &[u8]) -> Outcome {
    let Some(t) = text(bytes) else { return "utf8".into() };
    outcome(cannula_recorder::bench::parse_udp_command(t, 1))
}

/// A keyed datagram under a fixed key: the MAC check, then the command.
fn udp_keyed(bytes: &[u8]) -> Outcome {
    use cannula_recorder::bench::keyed::Key;
    let key = Key::from_bytes(vec![0x5a; 32], "fuzz.key".into()).unwrap_or_else(|e| panic!("{e}"));
    match key.verify(bytes) {
        Ok((json, _)) => outcome(cannula_recorder::bench::parse_udp_command(json, 1)),
        Err(why) => why.reason().to_owned(),
    }
}

fn twin_toml(bytes: &[u8]) -> Outcome {
    let Some(t) = text(bytes) else { return "utf8".into() };
    match cannula_recorder::TwinConfig::from_toml_str(t, "fuzz.toml") {
        // A config that loads must build a plant that steps.
        Ok(c) => {
            let robot = cannula_model::Robot::three_arm_tool();
            let mut plant = cannula_recorder::Plant::new(&robot, &c, 1, 1);
            plant.set_target_counts(3, 500);
            for _ in 0..20 {
                plant.step(1e-3);
            }
            let _ = plant.tracker_frame();
            "ok".into()
        }
        Err(e) => outcome::<(), _>(Err(e)),
    }
}

fn calibration_toml(bytes: &[u8]) -> Outcome {
    let Some(t) = text(bytes) else { return "utf8".into() };
    match cannula_model::calibration::Calibration::from_toml_str(t, "fuzz.toml") {
        // One that loads for the robot must evaluate and invert.
        Ok(c) => {
            let robot = cannula_model::Robot::three_arm_tool();
            match c.model_for(&robot, c.arm, "fuzz.toml") {
                Ok(cal) => {
                    let mut state = cal.rest_state();
                    let n = cal.joint_count();
                    let mut e = vec![0.0; n];
                    cal.step(&mut state, &vec![0.1; n], &mut e);
                    let lo: Vec<f64> = cal.arm.joints.iter().map(|j| j.min).collect();
                    let hi: Vec<f64> = cal.arm.joints.iter().map(|j| j.max).collect();
                    let _ = cal.command_for(&mut state, &vec![0.05; n], &lo, &hi);
                    "ok".into()
                }
                Err(e) => outcome::<(), _>(Err(e)),
            }
        }
        Err(e) => outcome::<(), _>(Err(e)),
    }
}

fn aurora_bx(bytes: &[u8]) -> Outcome {
    use cannula_devices::aurora::protocol as p;
    let _ = p::bx_reply_len(bytes);
    outcome(p::parse_bx(bytes))
}

fn aurora_tx(bytes: &[u8]) -> Outcome {
    use cannula_devices::aurora::protocol as p;
    // A whole text reply: CRC checked, then the TX body.
    outcome(p::check_text_reply(bytes).and_then(p::parse_tx))
}

fn aurora_text(bytes: &[u8]) -> Outcome {
    use cannula_devices::aurora::protocol as p;
    let _ = p::parse_command(bytes);
    match text(bytes) {
        Some(t) => {
            let _ = p::parse_phsr(t);
            let _ = p::parse_tx(t);
            let _ = p::parse_phinf(t, 0x007F);
            outcome(p::parse_phinf(t, p::phinf_option::DRIVER))
        }
        None => "utf8".into(),
    }
}

fn aurora_peer(bytes: &[u8]) -> Outcome {
    use cannula_devices::aurora::protocol::{ToolInfo, TrackingReply};
    use cannula_devices::emulate::AuroraPeer;
    let tool = |port| ToolInfo {
        tool_type: "0A000000".into(),
        manufacturer: "NDI".into(),
        revision: "001".into(),
        serial_number: "3A1B2C4D".into(),
        port,
        channel: 0,
        system_type: '1',
        wired: true,
        ..ToolInfo::default()
    };
    let mut peer = AuroraPeer::new(vec![tool(1), tool(2)]);
    let mut frame = |_: &[u8]| TrackingReply {
        tools: Vec::new(),
        system_status: 0,
    };
    let mut n = 0;
    for line in bytes.split(|&b| b == b'\r') {
        let _ = peer.reply(line, &mut frame);
        n += 1;
    }
    format!("{}", n.min(8))
}

fn board_line(bytes: &[u8]) -> Outcome {
    use cannula_devices::board::{BoardMessage, HostMessage};
    let _ = HostMessage::parse(bytes);
    let mut peer = cannula_devices::emulate::BoardPeer::new(12);
    let _ = peer.handle(bytes);
    outcome(BoardMessage::parse(bytes))
}

/// Every target.
pub const TARGETS: &[Target] = &[
    Target {
        name: "mcap_frames",
        dictionary: &["\u{89}MCAP0\r\n", "ros2", "cdr", "zstd", "/tracker/tip_in_reference"],
        run: mcap_frames,
    },
    Target {
        name: "mcap_info",
        dictionary: &["\u{89}MCAP0\r\n"],
        run: mcap_info,
    },
    Target {
        name: "mcap_file_vs_bytes",
        dictionary: &["\u{89}MCAP0\r\n"],
        run: mcap_file_vs_bytes,
    },
    Target {
        name: "mcap_recover",
        dictionary: &["\u{89}MCAP0\r\n"],
        run: mcap_recover,
    },
    Target {
        name: "cdr_joint_state",
        dictionary: &[],
        run: cdr_joint_state,
    },
    Target {
        name: "cdr_joint_positions",
        dictionary: &[],
        run: cdr_joint_positions,
    },
    Target {
        name: "cdr_pose_stamped",
        dictionary: &[],
        run: cdr_pose_stamped,
    },
    Target {
        name: "cdr_tf_message",
        dictionary: &[],
        run: cdr_tf_message,
    },
    Target {
        name: "cdr_encoder_counts",
        dictionary: &[],
        run: cdr_encoder_counts,
    },
    Target {
        name: "cdr_tracker_frame",
        dictionary: &[],
        run: cdr_tracker_frame,
    },
    Target {
        name: "cdr_event",
        dictionary: &[],
        run: cdr_event,
    },
    Target {
        name: "robot_toml",
        dictionary: &[
            "[[arm]]",
            "[[arm.segment]]",
            "kind = \"bend\"",
            "kind = \"tip\"",
            "kind = \"insertion\"",
            "kind = \"rotation\"",
            "kind = \"straight\"",
            "length_mm",
            "min_deg",
            "max_deg",
            "=",
            "\n",
            "-",
            "1e308",
            "nan",
            "inf",
            "0",
        ],
        run: robot_toml,
    },
    Target {
        name: "protocol_toml",
        dictionary: &[
            "[joints]",
            "[[segment]]",
            "distal_deg",
            "proximal_mm",
            "insertion_m",
            "rotation_rad",
            "arm = ",
            "start_s",
            "end_s",
            "[[0, 0], [1, 2]]",
            "1e308",
            "nan",
            "-",
        ],
        run: protocol_toml,
    },
    Target {
        name: "commands_csv",
        dictionary: &["t_s", ",", "\n", "arm1/", "distal", "insertion", "nan", "1e308", "-"],
        run: commands_csv,
    },
    Target {
        name: "udp_command",
        dictionary: &[
            "{",
            "}",
            "\"joints\"",
            "\"arm1/distal\"",
            ":",
            ",",
            "1e308",
            "null",
            "[",
            "]",
        ],
        run: udp_command,
    },
    Target {
        name: "udp_keyed",
        dictionary: &[
            " hmac=",
            "\"seq\"",
            ":",
            "{",
            "}",
            "\"arm1/distal\"",
            "0123456789abcdef",
        ],
        run: udp_keyed,
    },
    Target {
        name: "twin_toml",
        dictionary: &[
            "=",
            "\n",
            "_m",
            "_rad",
            "_s",
            "_hz",
            "seed",
            "latency_s",
            "sim_rate_hz",
            "1e308",
            "nan",
            "-",
            "0",
        ],
        run: twin_toml,
    },
    Target {
        name: "calibration_toml",
        dictionary: &[
            "version = 2",
            "robot",
            "robot_sha256",
            "arm = 1",
            "[joints",
            "=",
            "\n",
            "nan",
            "1e308",
            "-",
        ],
        run: calibration_toml,
    },
    Target {
        name: "aurora_bx",
        dictionary: &["\u{c4}\u{a5}"],
        run: aurora_bx,
    },
    Target {
        name: "aurora_tx",
        dictionary: &["MISSING", "DISABLED", "\n", "+", "-", "0A", "ERROR"],
        run: aurora_tx,
    },
    Target {
        name: "aurora_text",
        dictionary: &["PHSR:", "PHINF:", "INIT:", "OKAY", "ERROR", ":", " "],
        run: aurora_text,
    },
    Target {
        name: "aurora_peer",
        dictionary: &[
            "INIT:",
            "TSTART:",
            "TSTOP:",
            "BX:0001",
            "TX:0001",
            "PHSR:00",
            "PHSR:04",
            "PINIT:0A",
            "PENA:0AD",
            "PHINF:0A0021",
            "COMM:50000",
            "RESET:",
            "\r",
        ],
        run: aurora_peer,
    },
    Target {
        name: "board_line",
        dictionary: &[
            "ENC ", "SET ", "ACK ", "NAK ", "ID ", "OK ", "HELLO", "RATE ", "*", "\n", " -1", " 9",
        ],
        run: board_line,
    },
];

/// The target called `name`.
pub fn target(name: &str) -> Option<&'static Target> {
    TARGETS.iter().find(|t| t.name == name)
}

/// The directory of committed corpora, one sub-directory per target.
pub fn corpus_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("corpus")
}

/// The directory of crash cases (regression tests), one sub-directory per target.
pub fn crash_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("crashes")
}

/// The files under `dir`, sorted.
pub fn files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.is_file())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// Runs one input, turning a panic into `Err(message)`.
pub fn run_one(t: &Target, input: &[u8]) -> Result<Outcome, String> {
    std::panic::catch_unwind(|| (t.run)(input)).map_err(|p| {
        p.downcast_ref::<String>()
            .cloned()
            .or_else(|| p.downcast_ref::<&str>().map(|s| (*s).to_owned()))
            .unwrap_or_else(|| "panic".to_owned())
    })
}

/// A short stable name for an input.
pub fn digest(bytes: &[u8]) -> String {
    let mut h = std::collections::hash_map::DefaultHasher::new();
    bytes.hash(&mut h);
    format!("{:016x}", h.finish())
}

/// What a fuzzing run did.
#[derive(Debug, Clone, Default)]
pub struct FuzzReport {
    pub executions: u64,
    pub outcomes: usize,
    pub corpus: usize,
    /// Inputs that panicked, with the panic message.
    pub crashes: Vec<(Vec<u8>, String)>,
    /// New corpus entries found (not yet saved).
    pub found: Vec<Vec<u8>>,
}

/// Largest input the fuzzer makes, bytes.
pub const MAX_INPUT: usize = 256 * 1024;

const INTERESTING_32: [u32; 10] = [0, 1, 2, 0x7F, 0x80, 0xFF, 0xFFFF, 0x7FFF_FFFF, 0x8000_0000, 0xFFFF_FFFF];

fn mutate(rng: &mut ChaCha8Rng, input: &mut Vec<u8>, corpus: &[Vec<u8>], dictionary: &[&str]) {
    let rounds = 1 + rng.random_range(0..4);
    for _ in 0..rounds {
        let len = input.len();
        match rng.random_range(0..11) {
            0 if len > 0 => {
                let i = rng.random_range(0..len);
                input[i] ^= 1 << rng.random_range(0..8);
            }
            1 if len > 0 => {
                let i = rng.random_range(0..len);
                input[i] = rng.random();
            }
            2 if len > 0 => {
                let i = rng.random_range(0..len);
                input[i] = [0u8, 0xFF, 0x7F, 0x80, b'\n', b'\r', b'0', b' '][rng.random_range(0..8)];
            }
            3 if len >= 4 => {
                // A length field somewhere: little-endian u32 (or u64's low half).
                let i = rng.random_range(0..len - 3);
                let v = INTERESTING_32[rng.random_range(0..INTERESTING_32.len())];
                let v = if rng.random_bool(0.3) {
                    (len as u32).wrapping_add(rng.random_range(0..16))
                } else {
                    v
                };
                input[i..i + 4].copy_from_slice(&v.to_le_bytes());
            }
            4 if len > 0 => {
                let a = rng.random_range(0..len);
                let b = (a + rng.random_range(1..=64.min(len - a).max(1))).min(len);
                input.drain(a..b);
            }
            5 => {
                let at = rng.random_range(0..=len);
                let n = rng.random_range(1..=16);
                let bytes: Vec<u8> = (0..n).map(|_| rng.random()).collect();
                input.splice(at..at, bytes);
            }
            6 if len > 0 => {
                // Duplicate a block.
                let a = rng.random_range(0..len);
                let b = (a + rng.random_range(1..=128)).min(len);
                let block = input[a..b].to_vec();
                let at = rng.random_range(0..=len);
                input.splice(at..at, block);
            }
            7 if !dictionary.is_empty() => {
                let token = dictionary[rng.random_range(0..dictionary.len())].as_bytes().to_vec();
                let at = rng.random_range(0..=len);
                input.splice(at..at, token);
            }
            8 if !corpus.is_empty() => {
                // Splice with another entry.
                let other = &corpus[rng.random_range(0..corpus.len())];
                if !other.is_empty() {
                    let cut = rng.random_range(0..=len);
                    let from = rng.random_range(0..other.len());
                    input.truncate(cut);
                    input.extend_from_slice(&other[from..]);
                }
            }
            9 if len > 0 => {
                input.truncate(rng.random_range(0..len));
            }
            _ if len > 1 => {
                // Swap two bytes (digits, fields).
                let (a, b) = (rng.random_range(0..len), rng.random_range(0..len));
                input.swap(a, b);
            }
            _ => input.push(rng.random()),
        }
    }
    input.truncate(MAX_INPUT);
}

/// Fuzzes `target` for `executions` runs from `seeds`, deterministically for `seed`.
pub fn fuzz(
    target: &Target,
    seeds: &[Vec<u8>],
    executions: u64,
    seed: u64,
    mut progress: impl FnMut(u64),
) -> FuzzReport {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut corpus: Vec<Vec<u8>> = if seeds.is_empty() {
        vec![Vec::new()]
    } else {
        seeds.to_vec()
    };
    let mut seen: HashSet<Outcome> = HashSet::new();
    let mut crashed: HashSet<String> = HashSet::new();
    let mut report = FuzzReport::default();
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    for c in &corpus {
        if let Ok(o) = run_one(target, c) {
            seen.insert(o);
        }
    }
    let mut input = Vec::with_capacity(MAX_INPUT);
    for i in 0..executions {
        let base = &corpus[rng.random_range(0..corpus.len())];
        input.clear();
        input.extend_from_slice(base);
        mutate(&mut rng, &mut input, &corpus, target.dictionary);
        report.executions += 1;
        match run_one(target, &input) {
            Ok(o) => {
                if seen.insert(o) && corpus.len() < 4096 {
                    corpus.push(input.clone());
                    report.found.push(input.clone());
                }
            }
            Err(msg) => {
                if crashed.insert(msg.clone()) {
                    report.crashes.push((input.clone(), msg));
                }
            }
        }
        if i % 100_000 == 0 {
            progress(i);
        }
    }
    std::panic::set_hook(hook);
    report.outcomes = seen.len();
    report.corpus = corpus.len();
    report
}

#[cfg(test)]
mod tests {
    #[test]
    fn error_kinds_drop_values() {
        assert_eq!(
            super::kind_of("CRC mismatch: reply says 30D8, computed 39D8"),
            "mismatch: reply says"
        );
        assert_eq!(
            super::kind_of("fuzz.csv:3:2: distal: `x` is not a number"),
            "distal: is not"
        );
        assert_eq!(
            super::kind_of("unsupported CDR encapsulation aaff (expected"),
            "unsupported encapsulation"
        );
    }
}
