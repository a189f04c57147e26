//! `cannula emulate`: the Aurora on a pseudo-terminal and the encoder board on
//! TCP or a pseudo-terminal, byte-level peers driven by one twin plant on the
//! wall clock. Faults are injected on the bytes.

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use cannula_devices::aurora::protocol::{ToolInfo, ToolReading, ToolState, TrackingReply};
use cannula_devices::board::{BoardMessage, MAX_LINE};
use cannula_devices::emulate::{AuroraPeer, BoardPeer};
use cannula_model::Robot;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::protocol::Protocol;
use crate::twin::{JointCodec, Plant, PlantFrame, SensorReading, TwinConfig};

/// Which device a fault hits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultDevice {
    Aurora,
    Board,
}

/// What goes wrong.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultKind {
    /// Replies carry a wrong CRC (Aurora) or checksum (board).
    Crc,
    /// Random bytes before the replies.
    Garbage,
    /// The tip tool is reported missing (Aurora).
    MissingTool,
    /// No replies and no stream.
    Stall,
    /// The link goes away (pty closed, TCP dropped and not listening) and comes back.
    Unplug,
    /// Every setpoint is refused with `NAK` and not applied (board).
    Nak,
}

/// A fault over a window of time, from the device's start (`TSTART`, board `START`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fault {
    pub device: FaultDevice,
    pub kind: FaultKind,
    pub start_s: f64,
    pub duration_s: f64,
}

impl std::str::FromStr for Fault {
    type Err = String;
    /// `aurora:unplug@5+2`: the Aurora is unplugged 5 s after tracking starts, for 2 s.
    fn from_str(s: &str) -> Result<Fault, String> {
        let usage = || format!("`{s}`: expected DEVICE:KIND@START[+DURATION] (s), e.g. aurora:unplug@5+2");
        let (device, rest) = s.split_once(':').ok_or_else(usage)?;
        let device = match device {
            "aurora" => FaultDevice::Aurora,
            "board" | "encoder-board" => FaultDevice::Board,
            _ => return Err(format!("`{s}`: the device is aurora or board")),
        };
        let (kind, when) = rest.split_once('@').ok_or_else(usage)?;
        let kind = match kind {
            "crc" => FaultKind::Crc,
            "garbage" => FaultKind::Garbage,
            "missing-tool" => FaultKind::MissingTool,
            "stall" => FaultKind::Stall,
            "unplug" => FaultKind::Unplug,
            "nak" => FaultKind::Nak,
            _ => {
                return Err(format!(
                    "`{s}`: the kind is crc, garbage, missing-tool, stall, unplug or nak"
                ));
            }
        };
        if kind == FaultKind::MissingTool && device == FaultDevice::Board {
            return Err(format!("`{s}`: missing-tool is an Aurora fault"));
        }
        if kind == FaultKind::Nak && device == FaultDevice::Aurora {
            return Err(format!("`{s}`: nak is a board fault"));
        }
        let (start, dur) = when.split_once('+').unwrap_or((when, "0.1"));
        let start_s: f64 = start.parse().map_err(|_| usage())?;
        let duration_s: f64 = dur.parse().map_err(|_| usage())?;
        if !(start_s.is_finite() && start_s >= 0.0 && duration_s.is_finite() && duration_s > 0.0) {
            return Err(usage());
        }
        Ok(Fault {
            device,
            kind,
            start_s,
            duration_s,
        })
    }
}

/// Where the board listens.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BoardListen {
    Tcp(String),
    /// A pseudo-terminal, with an optional stable symlink to it.
    Pty(Option<PathBuf>),
}

impl std::str::FromStr for BoardListen {
    type Err = String;
    fn from_str(s: &str) -> Result<BoardListen, String> {
        if let Some(a) = s.strip_prefix("tcp:") {
            return Ok(BoardListen::Tcp(a.to_owned()));
        }
        if s == "pty" {
            return Ok(BoardListen::Pty(None));
        }
        if let Some(p) = s.strip_prefix("pty:") {
            return Ok(BoardListen::Pty(Some(PathBuf::from(p))));
        }
        Err(format!("`{s}`: expected tcp:HOST:PORT, pty or pty:LINK"))
    }
}

/// What to emulate.
#[derive(Debug, Clone)]
pub struct EmulatorOptions {
    /// Run the Aurora, with an optional stable symlink to its pseudo-terminal.
    pub aurora: Option<Option<PathBuf>>,
    pub board: Option<BoardListen>,
    pub seed: u64,
    /// The tracked arm.
    pub arm: usize,
    /// Drives the robot when there is no board.
    pub protocol: Option<Protocol>,
    pub faults: Vec<Fault>,
    pub twin: TwinConfig,
}

/// Errors of the emulator.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EmulatorError {
    #[error("{what}: {reason}")]
    Setup { what: String, reason: String },
}

fn setup(what: &str, e: impl std::fmt::Display) -> EmulatorError {
    EmulatorError::Setup {
        what: what.to_owned(),
        reason: e.to_string(),
    }
}

/// The plant on the wall clock, stepped at the twin's simulation rate.
struct Sim {
    plant: Plant,
    t0: Instant,
    steps: u64,
    rate_hz: u32,
    tracker_every: u64,
    latest: Option<PlantFrame>,
    driver: Option<(JointCodec, Protocol)>,
}

impl Sim {
    fn advance(&mut self) {
        let due = (self.t0.elapsed().as_secs_f64() * self.rate_hz as f64) as u64;
        // After a long pause, jump rather than replay seconds of steps.
        let due = due.min(self.steps + self.rate_hz as u64);
        let dt = 1.0 / self.rate_hz as f64;
        while self.steps < due {
            if let Some((codec, protocol)) = &mut self.driver
                && self.steps.is_multiple_of(10)
            {
                let t = self.steps as f64 * dt;
                for i in 0..codec.len() {
                    let (arm, name) = codec.joints[i].clone();
                    if arm == protocol.arm
                        && let Ok(c) = codec.counts_from_joint(i, protocol.value(&name, t))
                    {
                        self.plant.set_target_counts(i, c);
                    }
                }
            }
            self.plant.step(dt);
            self.steps += 1;
            if self.steps.is_multiple_of(self.tracker_every) {
                self.latest = Some(self.plant.tracker_frame());
            }
        }
    }
}

fn lock(sim: &Mutex<Sim>) -> MutexGuard<'_, Sim> {
    sim.lock().unwrap_or_else(|p| p.into_inner())
}

/// Time since the device's start, for fault windows.
#[derive(Debug, Default)]
struct FaultClock {
    started: Option<Instant>,
}

impl FaultClock {
    fn active(&self, faults: &[Fault], device: FaultDevice, kind: FaultKind) -> Option<Fault> {
        let t = self.started?.elapsed().as_secs_f64();
        faults
            .iter()
            .find(|f| f.device == device && f.kind == kind && t >= f.start_s && t < f.start_s + f.duration_s)
            .copied()
    }
}

fn tool(port: u8, seed: u64) -> ToolInfo {
    ToolInfo {
        tool_type: "0A000000".into(),
        manufacturer: "NDI".into(),
        revision: "001".into(),
        serial_number: format!("{:06X}{port:02X}", seed & 0xFF_FFFF),
        port,
        channel: 0,
        system_type: '1',
        wired: true,
        ..ToolInfo::default()
    }
}

fn reading(handle: u8, r: &SensorReading, frame_number: u32) -> ToolReading {
    let state = if r.status == 1 {
        let q = r.tracker_from_sensor.rotation;
        let p = r.tracker_from_sensor.translation.vector * 1e3;
        ToolState::Valid {
            q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
            position_mm: [p.x as f32, p.y as f32, p.z as f32],
            rms_error_mm: (r.rms_error_m * 1e3) as f32,
        }
    } else {
        ToolState::Missing
    };
    ToolReading {
        handle,
        state,
        port_status: r.port_status,
        frame_number,
    }
}

/// Runs the emulated devices until `stop`. `announce` gets one line per device
/// (`aurora PATH`, `encoder-board tcp:ADDR` or `encoder-board PATH`) once it is ready.
pub fn run(
    robot: &Robot,
    options: &EmulatorOptions,
    stop: &AtomicBool,
    announce: impl Fn(String) + Send + Sync,
) -> Result<(), EmulatorError> {
    let rate_hz = options.twin.sim_rate_hz.max(1);
    let sim = Arc::new(Mutex::new(Sim {
        plant: Plant::new(robot, &options.twin, options.seed, options.arm),
        t0: Instant::now(),
        steps: 0,
        rate_hz,
        tracker_every: (rate_hz / options.twin.tracker_rate_hz.max(1)).max(1) as u64,
        latest: None,
        driver: match (&options.board, &options.protocol) {
            (None, Some(p)) => Some((JointCodec::new(robot), p.clone())),
            _ => None,
        },
    }));
    let motors = robot.arms.iter().map(|a| a.joints.len()).sum::<usize>();
    let announce = &announce;
    std::thread::scope(|scope| -> Result<(), EmulatorError> {
        let mut handles = Vec::new();
        if let Some(link) = &options.aurora {
            let sim = sim.clone();
            let link = link.clone();
            let (ready_tx, ready_rx) = std::sync::mpsc::channel();
            handles.push(scope.spawn(move || aurora_loop(&sim, link.as_deref(), options, stop, &ready_tx)));
            match ready_rx.recv() {
                Ok(Ok(path)) => announce(format!("aurora {path}")),
                Ok(Err(e)) => return Err(e),
                Err(_) => return Err(setup("aurora", "the emulator thread ended")),
            }
        }
        if let Some(listen) = &options.board {
            let sim = sim.clone();
            let (ready_tx, ready_rx) = std::sync::mpsc::channel();
            handles.push(scope.spawn(move || board_loop(&sim, listen, motors, options, stop, &ready_tx)));
            match ready_rx.recv() {
                Ok(Ok(path)) => announce(format!("encoder-board {path}")),
                Ok(Err(e)) => return Err(e),
                Err(_) => return Err(setup("encoder board", "the emulator thread ended")),
            }
        }
        announce("ready".to_owned());
        while !stop.load(Ordering::Relaxed) {
            lock(&sim).advance();
            std::thread::sleep(Duration::from_millis(1));
        }
        for h in handles {
            let _ = h.join();
        }
        Ok(())
    })
}

/// A pseudo-terminal: the master end we serve on, the slave kept open so the
/// link does not hang up between clients, and the path clients open.
struct Pty {
    master: serialport::TTYPort,
    _slave: serialport::TTYPort,
    path: String,
}

fn open_pty(link: Option<&Path>) -> Result<Pty, EmulatorError> {
    let (mut master, slave) = serialport::TTYPort::pair().map_err(|e| setup("pseudo-terminal", e))?;
    use serialport::SerialPort;
    master
        .set_timeout(Duration::from_millis(5))
        .map_err(|e| setup("pseudo-terminal", e))?;
    let name = slave.name().unwrap_or_default();
    let path = match link {
        Some(l) => {
            let _ = std::fs::remove_file(l);
            std::os::unix::fs::symlink(&name, l).map_err(|e| setup(&format!("link {}", l.display()), e))?;
            l.display().to_string()
        }
        None => name,
    };
    Ok(Pty {
        master,
        _slave: slave,
        path,
    })
}

fn aurora_loop(
    sim: &Mutex<Sim>,
    link: Option<&Path>,
    options: &EmulatorOptions,
    stop: &AtomicBool,
    ready: &std::sync::mpsc::Sender<Result<String, EmulatorError>>,
) {
    let mut pty = match open_pty(link) {
        Ok(p) => p,
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    let _ = ready.send(Ok(pty.path.clone()));
    let mut peer = AuroraPeer::new(vec![tool(1, options.seed), tool(2, options.seed)]);
    let (ref_handle, tip_handle) = (peer.handle_of_port(1), peer.handle_of_port(2));
    let mut clock = FaultClock::default();
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed ^ 0xA0A0);
    let faults = &options.faults;
    let mut line = Vec::new();
    let mut buf = [0u8; 1024];
    while !stop.load(Ordering::Relaxed) {
        if let Some(f) = clock.active(faults, FaultDevice::Aurora, FaultKind::Unplug) {
            drop(pty);
            if let Some(l) = link {
                let _ = std::fs::remove_file(l);
            }
            let until = clock.started.map_or(Instant::now(), |s| {
                s + Duration::from_secs_f64(f.start_s + f.duration_s)
            });
            while Instant::now() < until && !stop.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(10));
            }
            // Plugged back in: a fresh device, at 9600 baud, not tracking.
            peer.reset();
            line.clear();
            pty = match open_pty(link) {
                Ok(p) => p,
                Err(_) => return,
            };
            continue;
        }
        let n = match pty.master.read(&mut buf) {
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => 0,
            Err(_) => {
                std::thread::sleep(Duration::from_millis(5));
                0
            }
        };
        for &b in &buf[..n] {
            if b != b'\r' {
                if line.len() < 512 {
                    line.push(b);
                }
                continue;
            }
            let stalled = clock.active(faults, FaultDevice::Aurora, FaultKind::Stall).is_some();
            if stalled {
                line.clear();
                continue;
            }
            let missing = clock
                .active(faults, FaultDevice::Aurora, FaultKind::MissingTool)
                .is_some();
            let mut frame_source = |handles: &[u8]| -> TrackingReply {
                let mut s = lock(sim);
                s.advance();
                s.plant.tip_missing = missing;
                let Some(f) = s.latest else {
                    return TrackingReply {
                        tools: Vec::new(),
                        system_status: 0,
                    };
                };
                let tools = handles
                    .iter()
                    .map(|&h| {
                        if Some(h) == ref_handle {
                            reading(h, &f.reference, f.frame_number)
                        } else if Some(h) == tip_handle {
                            reading(h, &f.tip, f.frame_number)
                        } else {
                            ToolReading {
                                handle: h,
                                state: ToolState::Missing,
                                port_status: 0x31,
                                frame_number: f.frame_number,
                            }
                        }
                    })
                    .collect();
                TrackingReply {
                    tools,
                    system_status: 0,
                }
            };
            let mut reply = peer.reply(&line, &mut frame_source);
            line.clear();
            if peer.tracking() && clock.started.is_none() {
                clock.started = Some(Instant::now());
            }
            if clock.active(faults, FaultDevice::Aurora, FaultKind::Crc).is_some() {
                // Flip a bit of the CRC: the last byte of a binary reply, the last hex digit of a text one.
                let at = if reply.last() == Some(&b'\r') {
                    reply.len() - 2
                } else {
                    reply.len() - 1
                };
                reply[at] = if reply[at] == b'0' {
                    b'1'
                } else if reply[at].is_ascii_hexdigit() {
                    b'0'
                } else {
                    reply[at] ^ 1
                };
            }
            if clock.active(faults, FaultDevice::Aurora, FaultKind::Garbage).is_some() {
                let junk: Vec<u8> = (0..16).map(|_| rng.random::<u8>()).collect();
                let _ = pty.master.write_all(&junk);
            }
            let _ = pty.master.write_all(&reply);
        }
    }
}

/// A connection to the board: TCP or the pty master.
trait BoardLink: Read + Write {}
impl BoardLink for TcpStream {}
impl BoardLink for serialport::TTYPort {}

fn board_loop(
    sim: &Mutex<Sim>,
    listen: &BoardListen,
    motors: usize,
    options: &EmulatorOptions,
    stop: &AtomicBool,
    ready: &std::sync::mpsc::Sender<Result<String, EmulatorError>>,
) {
    let faults = &options.faults;
    let mut clock = FaultClock::default();
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed ^ 0xB0B0);
    let t0 = Instant::now();
    // The listening socket or the pty; recreated after an unplug.
    let mut listener: Option<TcpListener> = None;
    let mut pty: Option<Pty> = None;
    let mut tcp_addr = String::new();
    let open =
        |listener: &mut Option<TcpListener>, pty: &mut Option<Pty>, addr: &str| -> Result<String, EmulatorError> {
            match listen {
                BoardListen::Tcp(a) => {
                    let l = TcpListener::bind(if addr.is_empty() { a.as_str() } else { addr })
                        .map_err(|e| setup(&format!("listening on {a}"), e))?;
                    l.set_nonblocking(true).map_err(|e| setup("listener", e))?;
                    let local = l.local_addr().map_err(|e| setup("listener", e))?.to_string();
                    *listener = Some(l);
                    Ok(local)
                }
                BoardListen::Pty(link) => {
                    let p = open_pty(link.as_deref())?;
                    let path = p.path.clone();
                    *pty = Some(p);
                    Ok(path)
                }
            }
        };
    match open(&mut listener, &mut pty, "") {
        Ok(where_) => {
            let shown = if matches!(listen, BoardListen::Tcp(_)) {
                tcp_addr = where_.clone();
                format!("tcp:{where_}")
            } else {
                where_
            };
            let _ = ready.send(Ok(shown));
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    }
    let mut peer = BoardPeer::new(motors);
    let mut conn: Option<TcpStream> = None;
    let mut line = Vec::new();
    let mut buf = [0u8; 2048];
    let mut next_sample = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        if let Some(f) = clock.active(faults, FaultDevice::Board, FaultKind::Unplug) {
            if let Some(c) = conn.take() {
                let _ = c.shutdown(std::net::Shutdown::Both);
            }
            listener = None;
            if let (Some(p), BoardListen::Pty(Some(l))) = (pty.take(), listen) {
                drop(p);
                let _ = std::fs::remove_file(l);
            }
            let until = clock.started.map_or(Instant::now(), |s| {
                s + Duration::from_secs_f64(f.start_s + f.duration_s)
            });
            while Instant::now() < until && !stop.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(10));
            }
            peer = BoardPeer::new(motors);
            line.clear();
            if open(&mut listener, &mut pty, &tcp_addr).is_err() {
                return;
            }
            continue;
        }
        if let Some(l) = &listener
            && let Ok((s, _)) = l.accept()
        {
            let _ = s.set_nonblocking(false);
            let _ = s.set_read_timeout(Some(Duration::from_millis(2)));
            let _ = s.set_nodelay(true);
            conn = Some(s);
            peer = BoardPeer::new(motors);
        }
        let is_tcp = conn.is_some();
        let link: Option<&mut dyn BoardLink> = match (&mut conn, &mut pty) {
            (Some(c), _) => Some(c),
            (None, Some(p)) => Some(&mut p.master),
            _ => None,
        };
        let Some(link) = link else {
            std::thread::sleep(Duration::from_millis(5));
            continue;
        };
        let stalled = clock.active(faults, FaultDevice::Board, FaultKind::Stall).is_some();
        let mut closed = false;
        let n = match link.read(&mut buf) {
            Ok(0) if is_tcp => {
                closed = true;
                0
            }
            Ok(n) => n,
            Err(e) if matches!(e.kind(), std::io::ErrorKind::TimedOut | std::io::ErrorKind::WouldBlock) => 0,
            Err(_) => {
                closed = is_tcp;
                std::thread::sleep(Duration::from_millis(2));
                0
            }
        };
        let mut out = Vec::new();
        for &b in &buf[..n] {
            if line.len() <= MAX_LINE {
                line.push(b);
            }
            if b != b'\n' {
                continue;
            }
            let refusing = clock.active(faults, FaultDevice::Board, FaultKind::Nak).is_some();
            if refusing
                && let Ok(cannula_devices::board::HostMessage::Set { seq, .. }) =
                    cannula_devices::board::HostMessage::parse(&line)
            {
                out.extend_from_slice(&cannula_devices::board::frame(&format!(
                    "NAK {seq} fault: refusing setpoints"
                )));
                line.clear();
                continue;
            }
            if !stalled {
                let action = peer.handle(&line);
                if let Some(sp) = action.setpoints {
                    let mut s = lock(sim);
                    for (i, c) in sp.iter().enumerate() {
                        s.plant.set_target_counts(i, *c);
                    }
                }
                out.extend_from_slice(&action.reply);
                if peer.streaming && clock.started.is_none() {
                    clock.started = Some(Instant::now());
                }
            }
            line.clear();
        }
        let now = Instant::now();
        if peer.streaming && now >= next_sample {
            let period = Duration::from_secs_f64(1.0 / peer.rate_hz.max(1) as f64);
            // On schedule, not from now: late loops do not lower the rate.
            next_sample = if now > next_sample + period * 5 {
                now + period
            } else {
                next_sample + period
            };
            if !stalled {
                let mut s = lock(sim);
                s.advance();
                let counts = s.plant.counts();
                drop(s);
                let t_us = t0.elapsed().as_micros() as u64;
                out.extend_from_slice(&BoardMessage::Enc { t_us, counts }.to_line());
            }
        }
        if !out.is_empty() {
            if clock.active(faults, FaultDevice::Board, FaultKind::Garbage).is_some() {
                let junk: Vec<u8> = (0..24).map(|_| rng.random_range(b' '..=b'~')).chain([b'\n']).collect();
                let _ = link.write_all(&junk);
            }
            if clock.active(faults, FaultDevice::Board, FaultKind::Crc).is_some()
                && let Some(star) = out.iter().rposition(|&b| b == b'*')
            {
                out[star + 1] = if out[star + 1] == b'0' { b'1' } else { b'0' };
            }
            if link.write_all(&out).is_err() {
                closed = is_tcp;
            }
        }
        if closed {
            conn = None;
            peer = BoardPeer::new(motors);
        }
    }
}
