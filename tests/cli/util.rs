//! A temp-dir helper, a way to run `cannula`, and the Python venv for the
//! interoperability checks.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

pub fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_cannula")
}

/// Runs `cannula` with `args` in `dir`.
pub fn cannula(dir: &Path, args: &[&str]) -> Output {
    Command::new(bin())
        .args(args)
        .current_dir(dir)
        .output()
        .expect("cannula runs")
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Asserts the exit code, printing both streams otherwise.
#[track_caller]
pub fn assert_code(o: &Output, code: i32) {
    assert_eq!(
        o.status.code(),
        Some(code),
        "stdout:\n{}\nstderr:\n{}",
        stdout(o),
        stderr(o)
    );
}

pub fn tempdir() -> tempfile::TempDir {
    tempfile::tempdir().expect("temp dir")
}

/// A loopback port that no other test of this binary has been given.
///
/// The kernel's free port (bind to 0, then close) can be handed out again
/// before its taker binds it, and the tests of one binary run in parallel
/// threads: so every port given out is remembered, and a repeat is skipped.
/// The probe binds TCP and UDP both, so either kind of listener may use it.
pub fn free_port() -> u16 {
    use std::collections::HashSet;
    use std::sync::Mutex;
    static GIVEN: Mutex<Option<HashSet<u16>>> = Mutex::new(None);
    let mut given = GIVEN.lock().unwrap_or_else(|e| e.into_inner());
    let given = given.get_or_insert_with(HashSet::new);
    loop {
        let tcp = std::net::TcpListener::bind("127.0.0.1:0").expect("a free TCP port");
        let port = tcp.local_addr().expect("bound address").port();
        if std::net::UdpSocket::bind(("127.0.0.1", port)).is_ok() && given.insert(port) {
            return port;
        }
    }
}

/// A log recorded once per test binary and shared (read-only) by many tests.
pub fn shared_log(protocol: &str) -> PathBuf {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let dir = DIR.get_or_init(tempdir);
    let _guard = LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let path = dir.path().join(format!("{protocol}.mcap"));
    if !path.exists() {
        let o = cannula(
            dir.path(),
            &[
                "record",
                "--protocol",
                protocol,
                "--seed",
                "3",
                "--start-time",
                "1767225600",
                "--out",
                path.to_str().unwrap(),
            ],
        );
        assert_code(&o, 0);
    }
    path
}

/// Flips `len` bytes inside the compressed data of the first chunk holding
/// `topic` that starts at or after `fraction` of the file (found with the
/// mcap crate's reading of the summary, not ours); the chunk's length fields
/// stay intact. Returns the chunk's first and last message log times, ns.
pub fn damage_chunk(bytes: &mut [u8], topic: &str, fraction: f64, len: usize) -> (u64, u64) {
    let summary = mcap::Summary::read(bytes).unwrap().unwrap();
    let holds = |ci: &mcap::records::ChunkIndex| {
        ci.message_index_offsets
            .keys()
            .any(|id| summary.channels.get(id).is_some_and(|c| c.topic == topic))
    };
    let from = (bytes.len() as f64 * fraction) as u64;
    let ci = summary
        .chunk_indexes
        .iter()
        .filter(|ci| ci.chunk_start_offset >= from && holds(ci))
        .min_by_key(|ci| ci.chunk_start_offset)
        .unwrap_or_else(|| panic!("no chunk of {topic} after {from}"));
    let data_at = ci.chunk_start_offset as usize + 9 + 40 + ci.compression.len();
    let at = data_at + (ci.compressed_size as usize).saturating_sub(len) / 2;
    for (i, b) in bytes[at..at + len].iter_mut().enumerate() {
        *b ^= 0xa5 ^ (i as u8).wrapping_mul(37);
    }
    (ci.message_start_time, ci.message_end_time)
}

/// The repository root.
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `scripts/test-env.sh PART` (the one place that makes the tests'
/// environment), or what it printed when it failed. `dir` is where it
/// makes the part, passed as the script's `$CANNULA_VENV` / `$CANNULA_NODE`.
fn test_env(part: &str, dir: Option<(&str, &Path)>) -> Result<(), String> {
    let mut cmd = Command::new("bash");
    cmd.arg(repo().join("scripts/test-env.sh")).arg(part);
    if let Some((var, dir)) = dir {
        cmd.env(var, dir);
    }
    let o = cmd
        .output()
        .map_err(|e| format!("bash scripts/test-env.sh {part}: {e}"))?;
    if o.status.success() {
        Ok(())
    } else {
        Err(format!(
            "scripts/test-env.sh {part} failed ({}):\n{}{}",
            o.status,
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        ))
    }
}

/// `$var`, else `~/.cache/{name}` (`/tmp/.cache/{name}` without a home).
fn cache_dir(var: &str, name: &str) -> PathBuf {
    std::env::var_os(var).map(PathBuf::from).unwrap_or_else(|| {
        PathBuf::from(std::env::var_os("HOME").unwrap_or_else(|| "/tmp".into()))
            .join(".cache")
            .join(name)
    })
}

/// The Python of the interoperability venv, made on first use from
/// `tests/interop/requirements.txt` by `scripts/test-env.sh` (at
/// `$CANNULA_VENV`, default `~/.cache/cannula-venv`). Panics with the reason
/// when it cannot be made: these checks never pass silently.
pub fn python() -> PathBuf {
    static PY: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    PY.get_or_init(|| {
        let venv = cache_dir("CANNULA_VENV", "cannula-venv");
        test_env("venv", Some(("CANNULA_VENV", &venv)))?;
        Ok(venv.join("bin/python"))
    })
    .clone()
    .unwrap_or_else(|e| panic!("cannot set up the interoperability venv: {e}"))
}

/// The `node_modules` of Foxglove's decoders, installed on first use with npm
/// from `tests/interop/package.json` by `scripts/test-env.sh` (at
/// `$CANNULA_NODE`, default `~/.cache/cannula-node`, beside the venv). Panics
/// with the reason when they cannot be installed.
pub fn node_modules() -> PathBuf {
    static DIR: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = cache_dir("CANNULA_NODE", "cannula-node");
        test_env("node", Some(("CANNULA_NODE", &dir)))?;
        Ok(dir.join("node_modules"))
    })
    .clone()
    .unwrap_or_else(|e| panic!("cannot install Foxglove's decoders: {e}"))
}

/// Runs a tool from the venv (`rerun`, `evo_traj`, …).
pub fn venv_tool(name: &str) -> PathBuf {
    python().parent().expect("venv bin").join(name)
}

/// A calibration of the distal joint's delay, static model and play, fitted
/// on the shared distal-sweep log, written into `dir`.
pub fn distal_calibration(dir: &Path) -> PathBuf {
    let cal = dir.join("cal.toml");
    let sweep = shared_log("distal-sweep");
    let o = cannula(
        dir,
        &[
            "calibrate",
            sweep.to_str().unwrap(),
            "--fit",
            "lag,static,hysteresis",
            "--hysteresis",
            "play",
            "--out",
            cal.to_str().unwrap(),
        ],
    );
    assert_code(&o, 0);
    cal
}

/// The largest value of `joint` on the JointState topic `topic` of `log`, read
/// by mcap-ros2-support (tests/interop/read_topic_max.py), not by our reader.
pub fn topic_max(log: &Path, topic: &str, joint: &str) -> f64 {
    let out = run_py("read_topic_max.py", &[log.to_str().unwrap(), topic, joint]);
    out.trim()
        .parse()
        .unwrap_or_else(|_| panic!("read_topic_max.py: {out}"))
}

/// Runs a Python script from tests/interop with the venv, returning stdout; panics on failure.
pub fn run_py(script: &str, args: &[&str]) -> String {
    let o = Command::new(python())
        .arg(repo().join("tests/interop").join(script))
        .args(args)
        .env("MPLBACKEND", "Agg")
        .output()
        .expect("python runs");
    assert!(
        o.status.success(),
        "{script} failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Debian's Chromium (`$CANNULA_CHROMIUM`, default `/usr/bin/chromium`),
/// installed with apt-get by `scripts/test-env.sh` on first use when missing
/// (as the venv is made on first use). Panics with the reason when it cannot be.
pub fn chromium() -> PathBuf {
    static BIN: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    BIN.get_or_init(|| {
        let bin = PathBuf::from(std::env::var_os("CANNULA_CHROMIUM").unwrap_or_else(|| "/usr/bin/chromium".into()));
        if !bin.exists() {
            test_env("chromium", None)?;
        }
        if bin.exists() {
            Ok(bin)
        } else {
            Err(format!("{} is still missing", bin.display()))
        }
    })
    .clone()
    .unwrap_or_else(|e| panic!("cannot install Chromium (Debian package chromium): {e}"))
}

/// Chromium's command line for one headless run on a page: no network of its
/// own (this machine's is closed), a fresh profile in `profile`.
pub fn headless_chromium(profile: &Path) -> Command {
    let mut c = Command::new(chromium());
    c.args([
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--hide-scrollbars",
    ])
    .arg(format!("--user-data-dir={}", profile.display()));
    c
}
