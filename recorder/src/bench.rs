//! Recording a bench on the wall clock: an NDI Aurora, the encoder board and
//! a command source, each falling back to the twin when not given.
//!
//! ```text
//!  commands (protocol | CSV | UDP JSON) ──limits gate──▶ JointCodec ──SET──▶ board thread ──▶ board
//!        │ refused: /cannula/events                                             │ ENC lines
//!        ▼                                                                      ▼
//!  /cannula/joints/commanded            /cannula/motors/encoders, /cannula/joints/measured
//!  Aurora thread ──frames──▶ /tracker/frames, /tracker/tip_in_reference
//!  a device that goes away: gap_start … gap_end on /cannula/events, reconnect, go on
//! ```
//!
//! Everything is stamped on one clock: `start_time_ns` plus the host's
//! monotonic time since the start. Board time and Aurora frame numbers are
//! mapped onto it ([`BoardClock`], [`FrameClock`]).

use std::collections::BTreeMap;
use std::net::UdpSocket;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use cannula_devices::aurora::{Aurora, AuroraConfig, FrameClock, SensorState};
use cannula_devices::board::{BoardAddress, BoardClock, BoardEvent, BoardMessage, EncoderBoard};
use cannula_model::Robot;
use cannula_schema::{
    EncoderCounts, Event, Header, JointState, LogMetadata, LogWriter, PoseStamped, SensorPose, TrackerFrame,
    event_kind, joint_name, topics,
};
use nalgebra::Isometry3;

use crate::protocol::Protocol;
use crate::twin::{JointCodec, Plant, SensorReading, TwinConfig};
use crate::{RecordError, pose_of, time};

/// Where tracker frames come from.
#[derive(Debug, Clone)]
pub enum TrackerSource {
    Twin,
    Aurora(AuroraConfig),
}

/// Where encoder counts come from (and setpoints go).
#[derive(Debug, Clone)]
pub enum EncoderSource {
    Twin,
    Board(BoardAddress),
}

/// Where joint commands come from.
#[derive(Debug, Clone)]
pub enum CommandSource {
    /// A built-in or file protocol, or a CSV of timed commands.
    Protocol(Protocol),
    /// JSON lines over UDP, `{"arm1/distal": 0.5, ...}` (SI), the latest value held.
    Udp(String),
}

/// What to record on the bench.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    pub tracker: TrackerSource,
    pub encoders: EncoderSource,
    pub commands: CommandSource,
    /// The tracked arm (and the protocol's arm).
    pub arm: usize,
    pub seed: u64,
    pub start_time_ns: i64,
    /// Seconds to record; default the protocol's length (UDP: until stopped).
    pub duration_s: Option<f64>,
    pub out: PathBuf,
    pub overwrite: bool,
    pub twin: TwinConfig,
    /// How the recording was asked for, for the metadata.
    pub source_text: String,
    /// Samples for a live view.
    pub tap: Option<std::sync::mpsc::SyncSender<crate::LiveSample>>,
}

/// A stretch of time a device gave nothing.
#[derive(Debug, Clone, PartialEq)]
pub struct Gap {
    pub source: &'static str,
    pub start_s: f64,
    /// `None` when the recording ended inside the gap.
    pub end_s: Option<f64>,
    pub reason: String,
}

/// What a bench recording wrote, and what it lost.
#[derive(Debug, Clone, Default)]
pub struct BenchSummary {
    pub messages: BTreeMap<String, u64>,
    pub recorded_s: f64,
    pub interrupted: bool,
    pub gaps: Vec<Gap>,
    pub refused_commands: u64,
    /// Aurora replies dropped for a bad CRC or bad bytes; board lines that did not parse.
    pub bad_replies: u64,
    pub tracker_frames: u64,
    pub frames_without_tip: u64,
    pub warnings: Vec<String>,
}

impl BenchSummary {
    /// What was lost, for the exit-3 message; `None` when nothing was.
    pub fn losses(&self) -> Option<String> {
        let mut parts = Vec::new();
        for g in &self.gaps {
            parts.push(match g.end_s {
                Some(e) => format!(
                    "{} gap {:.2}–{:.2} s ({:.2} s: {})",
                    g.source,
                    g.start_s,
                    e,
                    e - g.start_s,
                    g.reason
                ),
                None => format!("{} gap from {:.2} s to the end ({})", g.source, g.start_s, g.reason),
            });
        }
        if self.refused_commands > 0 {
            parts.push(format!(
                "{} commands refused (outside the joint limits or unknown joints; see /cannula/events)",
                self.refused_commands
            ));
        }
        if self.bad_replies > 0 {
            parts.push(format!(
                "{} device replies dropped (bad CRC or bytes)",
                self.bad_replies
            ));
        }
        (!parts.is_empty()).then(|| parts.join("; "))
    }
}

enum TrackerMsg {
    Frame {
        at: Instant,
        frame: cannula_devices::aurora::Frame,
    },
    Lost {
        at: Instant,
        reason: String,
    },
    Back {
        at: Instant,
    },
    Bad,
}

enum BoardMsg {
    Counts { at: Instant, t_us: u64, counts: Vec<i64> },
    Lost { at: Instant, reason: String },
    Back { at: Instant },
    Bad(String),
    Nak(String),
}

/// Parses one UDP JSON command: an object of joint name → value (SI), or
/// `{"joints": {...}}`. Names are `arm{j}/{joint}`, or a bare joint name of the
/// recorded arm.
pub fn parse_udp_command(text: &str, arm: usize) -> Result<Vec<(String, f64)>, String> {
    let v: serde_json::Value = serde_json::from_str(text).map_err(|e| format!("not JSON: {e}"))?;
    let obj = v
        .get("joints")
        .unwrap_or(&v)
        .as_object()
        .ok_or_else(|| "expected an object of joint name → value".to_owned())?;
    let mut out = Vec::new();
    for (k, val) in obj {
        if k == "t" || k == "stamp" {
            continue;
        }
        let x = val.as_f64().ok_or_else(|| format!("`{k}`: not a number"))?;
        let name = if k.contains('/') { k.clone() } else { joint_name(arm, k) };
        out.push((name, x));
    }
    Ok(out)
}

/// Host time of `at` on the log's clock: `start` plus the time since `t0`
/// (moments before `t0` read as `start`).
fn host_ns(at: Instant, t0: Instant, start: i64) -> i64 {
    start + at.saturating_duration_since(t0).as_nanos().min(i64::MAX as u128 / 2) as i64
}

fn spawn_tracker(
    config: AuroraConfig,
    stop: &'static AtomicBool,
    done: std::sync::Arc<AtomicBool>,
) -> mpsc::Receiver<TrackerMsg> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut aurora: Option<Aurora> = None;
        let mut lost = false;
        while !stop.load(Ordering::Relaxed) && !done.load(Ordering::Relaxed) {
            let Some(a) = aurora.as_mut() else {
                match Aurora::connect(&config) {
                    Ok(a) => {
                        let (r, t) = a.handles();
                        let describe = |h: u8| {
                            a.tools
                                .iter()
                                .find(|(x, _)| *x == h)
                                .map_or(format!("handle {h:02X}"), |(_, i)| {
                                    format!("handle {h:02X}, port {}, serial {}", i.port, i.serial_number)
                                })
                        };
                        eprintln!(
                            "aurora {}: tracking; reference {}; tip {}",
                            config.path,
                            describe(r),
                            describe(t)
                        );
                        if lost {
                            let _ = tx.send(TrackerMsg::Back { at: Instant::now() });
                            lost = false;
                        }
                        aurora = Some(a);
                    }
                    Err(e) => {
                        if !lost {
                            let _ = tx.send(TrackerMsg::Lost {
                                at: Instant::now(),
                                reason: e.to_string(),
                            });
                            lost = true;
                        }
                        std::thread::sleep(Duration::from_millis(300));
                    }
                }
                continue;
            };
            match a.next_frame() {
                Ok(frame) => {
                    let _ = tx.send(TrackerMsg::Frame {
                        at: Instant::now(),
                        frame,
                    });
                }
                Err(e) if !e.is_lost() => {
                    let _ = tx.send(TrackerMsg::Bad);
                }
                Err(e) => {
                    let _ = tx.send(TrackerMsg::Lost {
                        at: Instant::now(),
                        reason: e.to_string(),
                    });
                    lost = true;
                    aurora = None;
                }
            }
        }
        if let Some(a) = aurora {
            a.stop();
        }
    });
    rx
}

fn spawn_board(
    address: BoardAddress,
    motors: usize,
    rate_hz: u32,
    stop: &'static AtomicBool,
    done: std::sync::Arc<AtomicBool>,
) -> (mpsc::Sender<Vec<i64>>, mpsc::Receiver<BoardMsg>) {
    let (set_tx, set_rx) = mpsc::channel::<Vec<i64>>();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut board: Option<EncoderBoard> = None;
        let mut lost = false;
        let mut last_enc = Instant::now();
        while !stop.load(Ordering::Relaxed) && !done.load(Ordering::Relaxed) {
            let Some(b) = board.as_mut() else {
                match EncoderBoard::connect(&address, motors, rate_hz) {
                    Ok(b) => {
                        if lost {
                            let _ = tx.send(BoardMsg::Back { at: Instant::now() });
                            lost = false;
                        }
                        last_enc = Instant::now();
                        board = Some(b);
                    }
                    Err(e) => {
                        if !lost {
                            let _ = tx.send(BoardMsg::Lost {
                                at: Instant::now(),
                                reason: e.to_string(),
                            });
                            lost = true;
                        }
                        std::thread::sleep(Duration::from_millis(300));
                    }
                }
                continue;
            };
            // The latest setpoints only; older ones are stale.
            let mut latest = None;
            while let Ok(sp) = set_rx.try_recv() {
                latest = Some(sp);
            }
            let mut failure = None;
            if let Some(sp) = latest
                && let Err(e) = b.set(&sp)
            {
                failure = Some(e.to_string());
            }
            while failure.is_none() {
                match b.events.recv_timeout(Duration::from_millis(2)) {
                    Ok(BoardEvent::Message(BoardMessage::Enc { t_us, counts })) => {
                        last_enc = Instant::now();
                        if lost {
                            let _ = tx.send(BoardMsg::Back { at: Instant::now() });
                            lost = false;
                        }
                        let _ = tx.send(BoardMsg::Counts {
                            at: Instant::now(),
                            t_us,
                            counts,
                        });
                    }
                    Ok(BoardEvent::Message(BoardMessage::Nak { seq, reason })) => {
                        let _ = tx.send(BoardMsg::Nak(format!("setpoint {seq}: {reason}")));
                    }
                    Ok(BoardEvent::Message(BoardMessage::Err(text))) => {
                        let _ = tx.send(BoardMsg::Bad(format!("the board said: {text}")));
                    }
                    Ok(BoardEvent::Message(_)) => {}
                    Ok(BoardEvent::BadLine(l)) => {
                        let _ = tx.send(BoardMsg::Bad(l));
                    }
                    Ok(BoardEvent::Closed(reason)) => failure = Some(reason),
                    Err(mpsc::RecvTimeoutError::Timeout) => break,
                    Err(mpsc::RecvTimeoutError::Disconnected) => failure = Some("the link ended".into()),
                }
            }
            // A board that goes quiet is a gap; one quiet for long is dropped and reconnected
            // (it may have restarted and need START again).
            if failure.is_none() && !lost && last_enc.elapsed() > Duration::from_millis(500) {
                let _ = tx.send(BoardMsg::Lost {
                    // The gap began after the last sample, not when it was noticed.
                    at: last_enc,
                    reason: "no counts for 0.5 s (the board stopped streaming)".into(),
                });
                lost = true;
            }
            if failure.is_none() && last_enc.elapsed() > Duration::from_secs(3) {
                failure = Some("no counts for 3 s; reconnecting".into());
            }
            if let Some(reason) = failure {
                if !lost {
                    let _ = tx.send(BoardMsg::Lost {
                        at: Instant::now(),
                        reason,
                    });
                }
                lost = true;
                if let Some(b) = board.take() {
                    b.stop();
                }
            }
        }
        if let Some(b) = board {
            b.stop();
        }
    });
    (set_tx, rx)
}

/// Device warnings logged per source; more are only counted.
pub const MAX_WARNINGS: usize = 20;

/// Each UDP datagram line: joint commands, or why it was refused.
type UdpCommands = mpsc::Receiver<Result<Vec<(String, f64)>, String>>;

/// A tracker frame to write: log time, stamp, frame number, the two sensors,
/// and the tip in the reference when both are valid.
type FrameOut = (i64, i64, u32, SensorPose, SensorPose, Option<Isometry3<f64>>);

/// How long a device may take to connect and send its first sample.
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(15);

/// Waits for the first tracker frame and the first encoder sample. A device
/// that does not come up is an error that says what it last said; nothing
/// is recorded then but the metadata. `false` when stopped while waiting.
fn wait_for_devices(
    tracker: Option<&mpsc::Receiver<TrackerMsg>>,
    board: Option<&(mpsc::Sender<Vec<i64>>, mpsc::Receiver<BoardMsg>)>,
    options: &BenchOptions,
    stop: &AtomicBool,
) -> Result<bool, RecordError> {
    let deadline = Instant::now() + CONNECT_TIMEOUT;
    let (mut tracker_ok, mut board_ok) = (tracker.is_none(), board.is_none());
    let (mut tracker_why, mut board_why) = (String::from("no answer"), String::from("no answer"));
    while !(tracker_ok && board_ok) {
        if stop.load(Ordering::Relaxed) {
            return Ok(false);
        }
        if Instant::now() > deadline {
            let mut parts = Vec::new();
            if !tracker_ok && let TrackerSource::Aurora(c) = &options.tracker {
                parts.push(format!(
                    "the Aurora at {} did not start tracking: {tracker_why}",
                    c.path
                ));
            }
            if !board_ok && let EncoderSource::Board(a) = &options.encoders {
                parts.push(format!("the encoder board at {a} sent no counts: {board_why}"));
            }
            return Err(RecordError::Device(format!(
                "{} (waited {} s; nothing was recorded)",
                parts.join("; "),
                CONNECT_TIMEOUT.as_secs()
            )));
        }
        if let Some(rx) = tracker {
            while let Ok(m) = rx.try_recv() {
                match m {
                    TrackerMsg::Frame { .. } => tracker_ok = true,
                    TrackerMsg::Lost { reason, .. } => tracker_why = reason,
                    _ => {}
                }
            }
        }
        if let Some((_, rx)) = board {
            while let Ok(m) = rx.try_recv() {
                match m {
                    BoardMsg::Counts { .. } => board_ok = true,
                    BoardMsg::Lost { reason, .. } => board_why = reason,
                    _ => {}
                }
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(true)
}

fn spawn_udp(addr: &str, arm: usize) -> Result<UdpCommands, String> {
    let socket = UdpSocket::bind(addr).map_err(|e| format!("udp:{addr}: cannot listen: {e}"))?;
    socket
        .set_read_timeout(Some(Duration::from_millis(200)))
        .map_err(|e| e.to_string())?;
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut buf = vec![0u8; 65_536];
        loop {
            match socket.recv(&mut buf) {
                Ok(n) => {
                    let text = String::from_utf8_lossy(&buf[..n]);
                    for line in text.lines().filter(|l| !l.trim().is_empty()) {
                        if tx.send(parse_udp_command(line, arm)).is_err() {
                            return;
                        }
                    }
                }
                Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {
                    // Checks that the recorder is still listening.
                    if tx.send(Ok(Vec::new())).is_err() {
                        return;
                    }
                }
                Err(_) => return,
            }
        }
    });
    Ok(rx)
}

fn sensor_pose(name: &str, handle: u8, status: u8, pose: &Isometry3<f64>, rms: f64, port: u32) -> SensorPose {
    SensorPose {
        name: name.to_owned(),
        port_handle: handle,
        status,
        pose: pose_of(pose),
        rms_error_m: rms,
        port_status: port,
    }
}

fn from_device(name: &str, s: &cannula_devices::aurora::Sensor) -> SensorPose {
    match s.state {
        SensorState::Ok {
            tracker_from_sensor,
            rms_error_m,
        } => sensor_pose(name, s.handle, 1, &tracker_from_sensor, rms_error_m, s.port_status),
        SensorState::OutOfVolume => sensor_pose(name, s.handle, 3, &Isometry3::identity(), 0.0, s.port_status),
        SensorState::Missing | SensorState::Disabled => {
            sensor_pose(name, s.handle, 2, &Isometry3::identity(), 0.0, s.port_status)
        }
    }
}

pub(crate) fn from_twin(name: &str, handle: u8, r: &SensorReading) -> SensorPose {
    sensor_pose(
        name,
        handle,
        r.status,
        &r.tracker_from_sensor,
        r.rms_error_m,
        r.port_status,
    )
}

struct Out<'a> {
    writer: &'a mut LogWriter,
    summary: &'a mut BenchSummary,
    start: i64,
}

impl Out<'_> {
    fn write<M: cannula_schema::RosMessage + serde::Serialize>(
        &mut self,
        topic: &str,
        log_ns: i64,
        stamp: i64,
        m: &M,
    ) -> Result<(), RecordError> {
        self.writer.write(topic, log_ns, stamp, m)?;
        *self.summary.messages.entry(topic.to_owned()).or_default() += 1;
        Ok(())
    }

    fn event(&mut self, at_ns: i64, source: &str, kind: &str, text: &str) -> Result<(), RecordError> {
        let e = Event {
            header: Header {
                stamp: time(at_ns),
                frame_id: String::new(),
            },
            source: source.to_owned(),
            kind: kind.to_owned(),
            text: text.to_owned(),
        };
        self.write(topics::EVENTS, at_ns, at_ns, &e)
    }

    /// A device warning on the events topic; after [`MAX_WARNINGS`] per source only counted.
    fn warning(&mut self, at_ns: i64, source: &str, text: &str) -> Result<(), RecordError> {
        let n = self.summary.warnings.iter().filter(|w| w.starts_with(source)).count();
        if n < MAX_WARNINGS {
            self.summary.warnings.push(format!("{source}: {text}"));
            let text = if n + 1 == MAX_WARNINGS {
                format!("{text} (further warnings from {source} are counted, not logged)")
            } else {
                text.to_owned()
            };
            self.event(at_ns, source, event_kind::WARNING, &text)?;
        }
        Ok(())
    }

    fn gap_start(&mut self, at_ns: i64, source: &'static str, reason: String) -> Result<(), RecordError> {
        let start_s = (at_ns - self.start) as f64 * 1e-9;
        self.event(at_ns, source, event_kind::GAP_START, &reason)?;
        eprintln!("warning: {source} lost at {start_s:.2} s: {reason}; recording goes on");
        self.summary.gaps.push(Gap {
            source,
            start_s,
            end_s: None,
            reason,
        });
        Ok(())
    }

    fn gap_end(&mut self, at_ns: i64, source: &'static str) -> Result<(), RecordError> {
        let end_s = (at_ns - self.start) as f64 * 1e-9;
        self.event(at_ns, source, event_kind::GAP_END, "back")?;
        eprintln!("{source} back at {end_s:.2} s");
        if let Some(g) = self
            .summary
            .gaps
            .iter_mut()
            .rev()
            .find(|g| g.source == source && g.end_s.is_none())
        {
            g.end_s = Some(end_s);
        }
        Ok(())
    }
}

/// Records the bench into `options.out`. The file is closed whatever
/// happens, so what was recorded stays readable.
pub fn record_bench(
    robot: &Robot,
    options: &BenchOptions,
    stop: &'static AtomicBool,
    mut progress: impl FnMut(f64, Option<f64>),
) -> Result<BenchSummary, RecordError> {
    if let CommandSource::Protocol(p) = &options.commands {
        robot.arm(p.arm).map_err(|source| crate::ProtocolError::Limits {
            protocol: p.name.clone(),
            source,
        })?;
    }
    robot.arm(options.arm).map_err(|source| crate::ProtocolError::Limits {
        protocol: "bench".into(),
        source,
    })?;
    let udp = match &options.commands {
        CommandSource::Udp(addr) => Some(spawn_udp(addr, options.arm).map_err(RecordError::Device)?),
        CommandSource::Protocol(_) => None,
    };
    let mut writer = LogWriter::create(&options.out, options.overwrite)?;
    let mut summary = BenchSummary::default();
    let result = bench_into(&mut writer, &mut summary, robot, options, udp, stop, &mut progress);
    let finished = writer.finish();
    result?;
    finished?;
    Ok(summary)
}

#[allow(clippy::too_many_arguments)]
fn bench_into(
    writer: &mut LogWriter,
    summary: &mut BenchSummary,
    robot: &Robot,
    options: &BenchOptions,
    udp: Option<UdpCommands>,
    stop: &'static AtomicBool,
    progress: &mut impl FnMut(f64, Option<f64>),
) -> Result<(), RecordError> {
    let start = options.start_time_ns;
    let (protocol_name, segments, duration_s) = match &options.commands {
        CommandSource::Protocol(p) => (
            p.name.clone(),
            p.segments.clone(),
            options.duration_s.or(Some(p.duration_s)),
        ),
        CommandSource::Udp(a) => (format!("udp:{a}"), Vec::new(), options.duration_s),
    };
    writer.write_metadata(&LogMetadata {
        software_version: env!("CARGO_PKG_VERSION").to_owned(),
        protocol: protocol_name,
        segments,
        seed: Some(options.seed),
        source: options.source_text.clone(),
        robot: robot.name.clone(),
        arm: Some(options.arm),
        start_time_ns: start,
        ..Default::default()
    })?;
    writer.attach_robot(&robot.source_toml, start)?;

    let mut codec = JointCodec::new(robot);
    let names: Vec<String> = codec.joints.iter().map(|(a, j)| joint_name(*a, j)).collect();
    let limits: Vec<(f64, f64)> = robot
        .arms
        .iter()
        .flat_map(|a| a.joints.iter().map(|j| (j.min, j.max)))
        .collect();
    let joint_rate = options.twin.joint_rate_hz.max(1);
    let mut plant = Plant::new(robot, &options.twin, options.seed, options.arm);
    let done = std::sync::Arc::new(AtomicBool::new(false));
    let tracker_rx = match &options.tracker {
        TrackerSource::Aurora(c) => Some(spawn_tracker(c.clone(), stop, done.clone())),
        TrackerSource::Twin => None,
    };
    let board = match &options.encoders {
        EncoderSource::Board(a) => Some(spawn_board(a.clone(), codec.len(), joint_rate, stop, done.clone())),
        EncoderSource::Twin => None,
    };
    let mut out = Out { writer, summary, start };
    let result = (|| -> Result<(), RecordError> {
        // The clock starts when every device has answered, so the protocol
        // does not run while the Aurora is still initializing.
        let ready = wait_for_devices(tracker_rx.as_ref(), board.as_ref(), options, stop)?;
        if !ready {
            out.summary.interrupted = true;
            return Ok(());
        }
        let t0 = Instant::now();
        let mut commanded = vec![0.0; codec.len()];
        let mut setpoints = vec![0i64; codec.len()];
        let mut frame_clock = FrameClock::new(1.0 / options.twin.tracker_rate_hz.max(1) as f64);
        let mut board_clock = BoardClock::default();
        let tick = Duration::from_secs_f64(1.0 / joint_rate as f64);
        let tracker_every = (joint_rate / options.twin.tracker_rate_hz.max(1)).max(1) as u64;
        let sim_dt = 1.0 / options.twin.sim_rate_hz.max(1) as f64;
        let mut sim_steps: u64 = 0;
        let mut ticks: u64 = 0;
        let mut last_progress = -1.0;
        let mut refused_shown = 0;
        let header = |stamp: i64| Header {
            stamp: time(stamp),
            frame_id: String::new(),
        };
        loop {
            if stop.load(Ordering::Relaxed) {
                out.summary.interrupted = true;
                break;
            }
            let due = t0 + tick * ticks as u32;
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            let now_ns = host_ns(Instant::now(), t0, start);
            let t_s = (now_ns - start) as f64 * 1e-9;
            if duration_s.is_some_and(|d| t_s > d + 1e-9) {
                break;
            }
            out.summary.recorded_s = t_s;
            if t_s - last_progress >= 0.1 {
                progress(t_s, duration_s);
                last_progress = t_s;
            }
            ticks += 1;

            // Commands: the source's wish, through the limits gate.
            let mut wishes: Vec<(String, f64)> = Vec::new();
            match (&options.commands, &udp) {
                (CommandSource::Protocol(p), _) => {
                    for (i, (arm, name)) in codec.joints.iter().enumerate() {
                        if *arm == p.arm && p.waypoints.contains_key(name) {
                            wishes.push((names[i].clone(), p.value(name, t_s)));
                        }
                    }
                }
                (CommandSource::Udp(_), Some(rx)) => {
                    while let Ok(msg) = rx.try_recv() {
                        match msg {
                            Ok(w) => wishes.extend(w),
                            Err(e) => {
                                out.event(now_ns, "commands", event_kind::REFUSED_COMMAND, &e)?;
                                out.summary.refused_commands += 1;
                            }
                        }
                    }
                }
                (CommandSource::Udp(_), None) => {}
            }
            for (name, q) in wishes {
                let Some(i) = names.iter().position(|n| *n == name) else {
                    out.event(
                        now_ns,
                        "commands",
                        event_kind::REFUSED_COMMAND,
                        &format!("no joint `{name}`"),
                    )?;
                    out.summary.refused_commands += 1;
                    continue;
                };
                let (lo, hi) = limits[i];
                if !(q.is_finite() && q >= lo - 1e-12 && q <= hi + 1e-12) {
                    let text = format!("{name} = {q} outside [{lo}, {hi}] (SI); not sent");
                    if refused_shown < 5 {
                        eprintln!("warning: refused command: {text}");
                        refused_shown += 1;
                    }
                    out.event(now_ns, "commands", event_kind::REFUSED_COMMAND, &text)?;
                    out.summary.refused_commands += 1;
                    continue;
                }
                if q != commanded[i] || ticks == 1 {
                    setpoints[i] = codec.counts_from_joint(i, q)?;
                    commanded[i] = q;
                }
            }
            let h = header(now_ns);
            out.write(
                topics::JOINTS_COMMANDED,
                now_ns,
                now_ns,
                &JointState {
                    header: h.clone(),
                    name: names.clone(),
                    position: commanded.clone(),
                    velocity: Vec::new(),
                    effort: Vec::new(),
                },
            )?;

            // Encoders: the board's stream, or the twin's motors.
            let mut samples: Vec<(i64, i64, Vec<i64>)> = Vec::new();
            match &board {
                Some((set_tx, rx)) => {
                    let _ = set_tx.send(setpoints.clone());
                    while let Ok(m) = rx.try_recv() {
                        match m {
                            BoardMsg::Counts { at, t_us, counts } => {
                                if counts.len() == codec.len() {
                                    let host = host_ns(at, t0, start);
                                    let stamp = board_clock.stamp(t_us, host);
                                    samples.push((host, stamp, counts));
                                } else {
                                    out.summary.bad_replies += 1;
                                }
                            }
                            BoardMsg::Lost { at, reason } => {
                                board_clock.reset();
                                out.gap_start(host_ns(at, t0, start), "encoders", reason)?;
                            }
                            BoardMsg::Back { at } => out.gap_end(host_ns(at, t0, start), "encoders")?,
                            BoardMsg::Bad(text) => {
                                out.summary.bad_replies += 1;
                                out.warning(now_ns, "encoders", &text)?;
                            }
                            BoardMsg::Nak(text) => out.warning(now_ns, "encoders", &text)?,
                        }
                    }
                }
                None => {
                    for (i, &c) in setpoints.iter().enumerate() {
                        plant.set_target_counts(i, c);
                    }
                    samples.push((now_ns, now_ns, Vec::new()));
                }
            }
            // The twin's plant runs on the host clock: to now.
            let due_steps = ((now_ns - start) as f64 / 1e9 / sim_dt) as u64;
            while sim_steps < due_steps {
                plant.step(sim_dt);
                sim_steps += 1;
            }
            for (log_ns, stamp, counts) in samples {
                let counts = if counts.is_empty() { plant.counts() } else { counts };
                if board.is_some() {
                    plant.follow_counts(&counts);
                }
                let measured: Vec<f64> = counts
                    .iter()
                    .enumerate()
                    .map(|(i, &c)| codec.joint_from_counts(i, c))
                    .collect();
                crate::tap(&options.tap, || crate::LiveSample::Joints {
                    log_ns,
                    stamp_ns: stamp,
                    measured: measured.clone(),
                });
                let h = header(stamp);
                out.write(
                    topics::ENCODERS,
                    log_ns,
                    stamp,
                    &EncoderCounts {
                        header: h.clone(),
                        name: names.clone(),
                        counts,
                    },
                )?;
                out.write(
                    topics::JOINTS_MEASURED,
                    log_ns,
                    stamp,
                    &JointState {
                        header: h,
                        name: names.clone(),
                        position: measured,
                        velocity: Vec::new(),
                        effort: Vec::new(),
                    },
                )?;
            }

            // Tracker: the Aurora's frames, or the twin's at its rate.
            let mut frames: Vec<FrameOut> = Vec::new();
            match &tracker_rx {
                Some(rx) => {
                    while let Ok(m) = rx.try_recv() {
                        match m {
                            TrackerMsg::Frame { at, frame } => {
                                let host = host_ns(at, t0, start);
                                let stamp = frame_clock.stamp(frame.frame_number, host);
                                frames.push((
                                    host,
                                    stamp,
                                    frame.frame_number,
                                    from_device("reference", &frame.reference),
                                    from_device("tip", &frame.tip),
                                    frame.reference_from_tip(),
                                ));
                            }
                            TrackerMsg::Lost { at, reason } => {
                                frame_clock.reset();
                                out.gap_start(host_ns(at, t0, start), "tracker", reason)?;
                            }
                            TrackerMsg::Back { at } => out.gap_end(host_ns(at, t0, start), "tracker")?,
                            TrackerMsg::Bad => out.summary.bad_replies += 1,
                        }
                    }
                }
                None => {
                    if (ticks - 1).is_multiple_of(tracker_every) {
                        let f = plant.tracker_frame();
                        let lat = plant.latency_ns();
                        let rel = crate::twin::reference_from_tip(&f.reference, &f.tip);
                        frames.push((
                            now_ns + lat,
                            now_ns,
                            f.frame_number,
                            from_twin("reference", 0x0A, &f.reference),
                            from_twin("tip", 0x0B, &f.tip),
                            rel,
                        ));
                    }
                }
            }
            for (log_ns, stamp, frame_number, reference, tip, rel) in frames {
                out.write(
                    topics::TRACKER_FRAMES,
                    log_ns,
                    stamp,
                    &TrackerFrame {
                        header: Header {
                            stamp: time(stamp),
                            frame_id: "tracker".to_owned(),
                        },
                        frame_number,
                        sensors: vec![reference, tip],
                    },
                )?;
                out.summary.tracker_frames += 1;
                if let Some(reference_from_tip) = rel {
                    crate::tap(&options.tap, || crate::LiveSample::Tip {
                        log_ns,
                        stamp_ns: stamp,
                        reference_from_tip,
                    });
                }
                match rel {
                    Some(reference_from_tip) => out.write(
                        topics::TIP_IN_REFERENCE,
                        log_ns,
                        stamp,
                        &PoseStamped {
                            header: Header {
                                stamp: time(stamp),
                                frame_id: "reference".to_owned(),
                            },
                            pose: pose_of(&reference_from_tip),
                        },
                    )?,
                    None => out.summary.frames_without_tip += 1,
                }
            }
        }
        Ok(())
    })();
    done.store(true, Ordering::Relaxed);
    // Close the gaps still open at the end, so the log says where they stopped.
    result
}

fn split_query(s: &str) -> (&str, Vec<(&str, &str)>) {
    match s.split_once('?') {
        Some((base, q)) => (
            base,
            q.split('&')
                .filter(|kv| !kv.is_empty())
                .map(|kv| kv.split_once('=').unwrap_or((kv, "")))
                .collect(),
        ),
        None => (s, Vec::new()),
    }
}

/// `twin`, or `aurora:/dev/ttyUSB0[?baud=115200&reference=port:1&tip=serial:3A1B2C4D&mode=bx|tx]`.
pub fn parse_tracker_url(url: &str) -> Result<TrackerSource, String> {
    if url == "twin" {
        return Ok(TrackerSource::Twin);
    }
    let Some(rest) = url.strip_prefix("aurora:") else {
        return Err(format!(
            "--tracker `{url}`: expected twin or aurora:/dev/PORT[?baud=N&reference=port:N&tip=port:N&mode=bx|tx]"
        ));
    };
    let (path, query) = split_query(rest);
    if path.is_empty() {
        return Err(format!("--tracker `{url}`: no serial device after aurora:"));
    }
    let mut c = AuroraConfig {
        path: path.to_owned(),
        ..Default::default()
    };
    for (k, v) in query {
        match k {
            "baud" => {
                c.baud = v
                    .parse()
                    .map_err(|_| format!("--tracker `{url}`: baud `{v}` is not a number"))?;
                if cannula_devices::aurora::comm_code(c.baud).is_none() {
                    return Err(format!(
                        "--tracker `{url}`: the Aurora has no {} baud setting (9600, 14400, 19200, 38400, 57600, 115200, 230400, 921600)",
                        c.baud
                    ));
                }
            }
            "reference" => c.reference = v.parse().map_err(|e| format!("--tracker reference: {e}"))?,
            "tip" => c.tip = v.parse().map_err(|e| format!("--tracker tip: {e}"))?,
            "mode" => {
                c.text_mode = match v {
                    "bx" => false,
                    "tx" => true,
                    _ => return Err(format!("--tracker `{url}`: mode is bx or tx")),
                }
            }
            _ => {
                return Err(format!(
                    "--tracker `{url}`: unknown option `{k}` (baud, reference, tip, mode)"
                ));
            }
        }
    }
    if c.reference == c.tip {
        return Err(format!(
            "--tracker `{url}`: the reference and the tip are the same tool ({})",
            c.tip
        ));
    }
    Ok(TrackerSource::Aurora(c))
}

/// `twin`, `serial:/dev/ttyACM0[?baud=115200]` or `tcp:HOST:PORT`.
pub fn parse_encoder_url(url: &str) -> Result<EncoderSource, String> {
    if url == "twin" {
        return Ok(EncoderSource::Twin);
    }
    if let Some(addr) = url.strip_prefix("tcp:") {
        if addr.rsplit_once(':').is_none_or(|(_, p)| p.parse::<u16>().is_err()) {
            return Err(format!("--encoders `{url}`: expected tcp:HOST:PORT"));
        }
        return Ok(EncoderSource::Board(BoardAddress::Tcp(addr.to_owned())));
    }
    if let Some(rest) = url.strip_prefix("serial:") {
        let (path, query) = split_query(rest);
        let mut baud = 115_200;
        for (k, v) in query {
            match k {
                "baud" => {
                    baud = v
                        .parse()
                        .map_err(|_| format!("--encoders `{url}`: baud `{v}` is not a number"))?
                }
                _ => return Err(format!("--encoders `{url}`: unknown option `{k}` (baud)")),
            }
        }
        if path.is_empty() {
            return Err(format!("--encoders `{url}`: no serial device after serial:"));
        }
        return Ok(EncoderSource::Board(BoardAddress::Serial {
            path: path.to_owned(),
            baud,
        }));
    }
    Err(format!(
        "--encoders `{url}`: expected twin, serial:/dev/PORT[?baud=N] or tcp:HOST:PORT"
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn source_urls_parse() {
        let TrackerSource::Aurora(c) =
            parse_tracker_url("aurora:/dev/ttyUSB0?baud=230400&tip=serial:3a1b&mode=tx").unwrap()
        else {
            panic!("aurora expected");
        };
        assert_eq!((c.path.as_str(), c.baud, c.text_mode), ("/dev/ttyUSB0", 230_400, true));
        assert!(
            parse_tracker_url("aurora:/dev/x?baud=12345")
                .unwrap_err()
                .contains("baud")
        );
        assert!(
            parse_tracker_url("aurora:/dev/x?reference=port:2")
                .unwrap_err()
                .contains("same tool")
        );
        assert!(matches!(parse_tracker_url("twin"), Ok(TrackerSource::Twin)));
        assert!(matches!(
            parse_encoder_url("serial:/dev/ttyACM0?baud=115200"),
            Ok(EncoderSource::Board(BoardAddress::Serial { baud: 115_200, .. }))
        ));
        assert!(parse_encoder_url("tcp:127.0.0.1").is_err());
        assert!(parse_encoder_url("usb:1").is_err());
    }

    #[test]
    fn udp_commands_parse() {
        let c = parse_udp_command(r#"{"distal": 0.5, "arm2/rotation": 1}"#, 1).unwrap();
        assert_eq!(c, vec![("arm2/rotation".into(), 1.0), ("arm1/distal".into(), 0.5)]);
        let c = parse_udp_command(r#"{"t": 3, "joints": {"insertion": 0.01}}"#, 3).unwrap();
        assert_eq!(c, vec![("arm3/insertion".into(), 0.01)]);
        assert!(parse_udp_command("[1,2]", 1).is_err());
        assert!(parse_udp_command(r#"{"distal": "x"}"#, 1).is_err());
    }
}
