//! `cannula emulate`: the Aurora on a pseudo-terminal and the encoder board on
//! TCP or a pseudo-terminal, byte-level peers driven by one twin plant on the
//! wall clock. Faults are injected on the bytes.
//!
//! Parts: this module (the options, the faults and their clock, the shared
//! plant, `run`), `aurora` (the Aurora's loop) and `board` (the board's loop).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use cannula_devices::aurora::protocol::{ToolInfo, ToolReading, ToolState};
use cannula_model::Robot;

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

mod aurora;
mod board;

use aurora::aurora_loop;
use board::board_loop;
