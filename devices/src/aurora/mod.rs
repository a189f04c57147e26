//! NDI Aurora driver over a serial port, speaking the Combined API.
//!
//! # State machine
//!
//! ```text
//!  Closed ──open 9600 8N1──▶ Opened ──break, wait RESET──▶ Reset ──INIT──▶ Initialized
//!                                 (no RESET reply: TSTOP, then INIT anyway)          │
//!                                                                        COMM:<baud>  │
//!                                                                                    ▼
//!  Tracking ◀──TSTART── Enabled ◀──PINIT/PHINF/PENA per handle── Ports ◀──PHSR── Fast
//!     │  BX:0001 (binary) or TX:0001 (text), polled; a new frame number is a new frame
//!     ├─ a bad CRC or garbage: the reply is dropped, the input flushed, counted; go on
//!     ├─ ERROR on BX: switch to TX and go on
//!     └─ I/O error, unplugged device, or no good reply for `max_bad_time`:
//!        the driver gives up (`AuroraError::is_lost`); the caller drops it and
//!        reconnects from Closed, which runs the whole sequence again.
//! ```
//!
//! * **Reset.** A serial break resets the Aurora to 9600 baud; it answers
//!   `RESETBE6F`. Adapters and pseudo-terminals that cannot send a break get no
//!   answer; the driver then stops any tracking (`TSTOP`, errors ignored) and
//!   sends `INIT` regardless.
//! * **Baud.** `COMM:<code>0000` (8N1, no handshake) is acknowledged at the old
//!   rate; both sides switch 100 ms later.
//! * **Ports.** `PHSR:01` handles are freed (`PHF`), `PHSR:02` ones initialized
//!   (`PINIT`), `PHSR:03` ones enabled as dynamic tools (`PENA:xxD`). Every
//!   `PHSR:04` (enabled) handle is asked for its tool (`PHINF:xx0021`: serial
//!   number, port), and the reference and tip tools are found among them by
//!   port or serial number.
//! * **Frames.** `BX`/`TX` return the latest frame; polling faster than the
//!   device's ~40 Hz returns the same frame number again, which is skipped.
//! * **Tip in reference.** T_ref⁻¹·T_tip, only when both sensors are valid.
//!
//! Every reply's CRC-16/ARC is checked ([`protocol::CRC16`]).

pub mod protocol;

use std::io::{Read, Write};
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use protocol::{ParseError, ToolInfo, ToolState, TrackingReply};

/// How a tool is found among the Aurora's port handles.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ToolSelector {
    /// The physical port, 1-based.
    Port(u8),
    /// The tool's 8-hex serial number.
    Serial(String),
}

impl std::fmt::Display for ToolSelector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ToolSelector::Port(p) => write!(f, "port:{p}"),
            ToolSelector::Serial(s) => write!(f, "serial:{s}"),
        }
    }
}

impl std::str::FromStr for ToolSelector {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if let Some(p) = s.strip_prefix("port:") {
            let port: u8 = p.parse().map_err(|_| format!("`{s}`: the port is a number from 1"))?;
            if port == 0 {
                return Err(format!("`{s}`: ports count from 1"));
            }
            return Ok(ToolSelector::Port(port));
        }
        if let Some(serial) = s.strip_prefix("serial:") {
            if serial.is_empty() || serial.len() > 8 || !serial.bytes().all(|b| b.is_ascii_hexdigit()) {
                return Err(format!("`{s}`: a serial number is up to 8 hex digits"));
            }
            return Ok(ToolSelector::Serial(serial.to_ascii_uppercase()));
        }
        Err(format!("`{s}`: expected port:N or serial:HEX"))
    }
}

/// How to talk to the Aurora.
#[derive(Debug, Clone)]
pub struct AuroraConfig {
    /// Serial device, e.g. `/dev/ttyUSB0`.
    pub path: String,
    /// Baud rate after `COMM`.
    pub baud: u32,
    pub reference: ToolSelector,
    pub tip: ToolSelector,
    /// Poll with `TX` (text) instead of `BX` (binary).
    pub text_mode: bool,
    /// How long a reply may take.
    pub reply_timeout: Duration,
    /// How long replies may stay bad (CRC, garbage) before the device counts as lost.
    pub max_bad_time: Duration,
}

impl Default for AuroraConfig {
    fn default() -> Self {
        AuroraConfig {
            path: String::new(),
            baud: 115_200,
            reference: ToolSelector::Port(1),
            tip: ToolSelector::Port(2),
            text_mode: false,
            reply_timeout: Duration::from_millis(1000),
            max_bad_time: Duration::from_secs(1),
        }
    }
}

/// The `COMM` code of a baud rate.
pub fn comm_code(baud: u32) -> Option<char> {
    Some(match baud {
        9600 => '0',
        14_400 => '1',
        19_200 => '2',
        38_400 => '3',
        57_600 => '4',
        115_200 => '5',
        921_600 => '6',
        1_228_739 => '7',
        230_400 => 'A',
        _ => return None,
    })
}

/// Errors of the Aurora driver, each saying which device and what it was doing.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AuroraError {
    #[error("{path}: cannot open: {reason}")]
    Open { path: String, reason: String },
    #[error("{path}: {doing}: {reason}")]
    Io {
        path: String,
        doing: String,
        reason: String,
    },
    #[error("{path}: {doing}: no reply within {timeout_ms} ms")]
    Timeout {
        path: String,
        doing: String,
        timeout_ms: u128,
    },
    #[error("{path}: {doing}: {error}")]
    Reply {
        path: String,
        doing: String,
        error: ParseError,
    },
    #[error("{path}: {doing}: ERROR{code:02X} ({})", protocol::error_text(*code))]
    Device { path: String, doing: String, code: u8 },
    #[error("{path}: no {role} tool at {selector}; enabled tools: {available}")]
    NoTool {
        path: String,
        role: &'static str,
        selector: ToolSelector,
        available: String,
    },
    #[error(
        "{path}: baud rate {baud} is not one the Aurora knows (9600, 14400, 19200, 38400, 57600, 115200, 230400, 921600)"
    )]
    Baud { path: String, baud: u32 },
    #[error("{path}: {count} bad replies in a row over a second; the last: {last}")]
    TooManyBadReplies { path: String, count: u32, last: String },
}

impl AuroraError {
    /// The device is gone or stuck: drop the driver and reconnect.
    pub fn is_lost(&self) -> bool {
        !matches!(self, AuroraError::Reply { .. })
    }
}

/// What a sensor gave in one frame, in SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SensorState {
    /// Tracker frame ← sensor, and the RMS error (m).
    Ok {
        tracker_from_sensor: Isometry3<f64>,
        rms_error_m: f64,
    },
    Missing,
    OutOfVolume,
    Disabled,
}

/// One sensor in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sensor {
    pub handle: u8,
    pub state: SensorState,
    pub port_status: u32,
}

impl Sensor {
    fn from_reading(r: &protocol::ToolReading) -> Sensor {
        let out_of_volume = r.port_status & protocol::port_status::OUT_OF_VOLUME != 0;
        let state = match r.state {
            ToolState::Valid {
                q,
                position_mm,
                rms_error_mm,
            } => {
                let quat = Quaternion::new(q[0] as f64, q[1] as f64, q[2] as f64, q[3] as f64);
                if !(quat.norm() > 0.5 && quat.norm() < 1.5) || position_mm.iter().any(|v| !v.is_finite()) {
                    SensorState::Missing
                } else {
                    SensorState::Ok {
                        tracker_from_sensor: Isometry3::from_parts(
                            Translation3::from(
                                Vector3::new(position_mm[0] as f64, position_mm[1] as f64, position_mm[2] as f64)
                                    * 1e-3,
                            ),
                            UnitQuaternion::from_quaternion(quat),
                        ),
                        rms_error_m: rms_error_mm as f64 * 1e-3,
                    }
                }
            }
            ToolState::Missing if out_of_volume => SensorState::OutOfVolume,
            ToolState::Missing => SensorState::Missing,
            ToolState::Disabled => SensorState::Disabled,
        };
        Sensor {
            handle: r.handle,
            state,
            port_status: r.port_status,
        }
    }

    /// The pose, when the sensor is valid.
    pub fn pose(&self) -> Option<Isometry3<f64>> {
        match self.state {
            SensorState::Ok {
                tracker_from_sensor, ..
            } => Some(tracker_from_sensor),
            _ => None,
        }
    }
}

/// One tracker frame: the reference and the tip sensor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    pub frame_number: u32,
    pub reference: Sensor,
    pub tip: Sensor,
    pub system_status: u16,
}

impl Frame {
    /// reference ← tip = (tracker ← reference)⁻¹ · (tracker ← tip), when both are valid.
    pub fn reference_from_tip(&self) -> Option<Isometry3<f64>> {
        Some(self.reference.pose()?.inverse() * self.tip.pose()?)
    }
}

/// A connected, tracking Aurora.
pub struct Aurora {
    port: Box<dyn serialport::SerialPort>,
    config: AuroraConfig,
    buf: Vec<u8>,
    reference_handle: u8,
    tip_handle: u8,
    text_mode: bool,
    last_frame: Option<u32>,
    bad_in_a_row: u32,
    first_bad: Option<Instant>,
    /// Replies dropped for a bad CRC or bad bytes since connecting.
    pub bad_replies: u64,
    /// Tools found while connecting: (handle, info).
    pub tools: Vec<(u8, ToolInfo)>,
}

impl std::fmt::Debug for Aurora {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Aurora")
            .field("path", &self.config.path)
            .field("reference_handle", &self.reference_handle)
            .field("tip_handle", &self.tip_handle)
            .field("text_mode", &self.text_mode)
            .finish()
    }
}

/// A reply as read: text (without CR) or a whole binary reply.
enum Raw {
    Text(Vec<u8>),
    Binary(Vec<u8>),
}

impl Aurora {
    /// Opens the port and runs the whole sequence up to tracking.
    pub fn connect(config: &AuroraConfig) -> Result<Aurora, AuroraError> {
        let code = comm_code(config.baud).ok_or_else(|| AuroraError::Baud {
            path: config.path.clone(),
            baud: config.baud,
        })?;
        let port = serialport::new(&config.path, 9600)
            .timeout(Duration::from_millis(50))
            .open()
            .map_err(|e| AuroraError::Open {
                path: config.path.clone(),
                reason: e.to_string(),
            })?;
        let mut a = Aurora {
            port,
            config: config.clone(),
            buf: Vec::new(),
            reference_handle: 0,
            tip_handle: 0,
            text_mode: config.text_mode,
            last_frame: None,
            bad_in_a_row: 0,
            first_bad: None,
            bad_replies: 0,
            tools: Vec::new(),
        };
        a.reset()?;
        a.text("INIT:")?;
        a.text(&format!("COMM:{code}0000"))?;
        std::thread::sleep(Duration::from_millis(100));
        a.port
            .set_baud_rate(config.baud)
            .map_err(|e| a.io("setting the baud rate", e))?;
        a.enable_ports()?;
        a.text("TSTART:")?;
        Ok(a)
    }

    /// The port handles of the reference and the tip tool.
    pub fn handles(&self) -> (u8, u8) {
        (self.reference_handle, self.tip_handle)
    }

    fn io(&self, doing: &str, e: impl std::fmt::Display) -> AuroraError {
        AuroraError::Io {
            path: self.config.path.clone(),
            doing: doing.to_owned(),
            reason: e.to_string(),
        }
    }

    fn reset(&mut self) -> Result<(), AuroraError> {
        let broke = self.port.set_break().is_ok();
        std::thread::sleep(Duration::from_millis(10));
        let _ = self.port.clear_break();
        if broke {
            // A real Aurora answers RESETBE6F after about a second.
            if let Ok(Raw::Text(line)) = self.read_reply("waiting for RESET", Duration::from_millis(1500))
                && protocol::check_text_reply(&line) == Ok("RESET")
            {
                return Ok(());
            }
        }
        // No break or no answer: make sure the device is not tracking, then go on.
        self.flush();
        let _ = self.send("TSTOP:");
        let _ = self.read_reply("TSTOP", self.config.reply_timeout);
        self.flush();
        Ok(())
    }

    fn flush(&mut self) {
        self.buf.clear();
        let _ = self.port.clear(serialport::ClearBuffer::Input);
    }

    fn send(&mut self, cmd: &str) -> Result<(), AuroraError> {
        let bytes = protocol::command(cmd);
        self.port
            .write_all(&bytes)
            .and_then(|()| self.port.flush())
            .map_err(|e| self.io(cmd, e))
    }

    /// Reads one reply within `timeout`.
    fn read_reply(&mut self, doing: &str, timeout: Duration) -> Result<Raw, AuroraError> {
        let deadline = Instant::now() + timeout;
        let mut chunk = [0u8; 4096];
        loop {
            // Bytes that start neither a text reply (printable ASCII) nor a
            // binary one are line noise: drop them up to the next possible start.
            let junk = self
                .buf
                .iter()
                .enumerate()
                .position(|(i, &b)| {
                    (b.is_ascii_graphic() && b != b'\r')
                        || (b == protocol::BX_START[0]
                            && self.buf.get(i + 1).is_none_or(|&n| n == protocol::BX_START[1]))
                })
                .unwrap_or(self.buf.len());
            if junk > 0 {
                self.buf.drain(..junk);
                self.bad_replies += 1;
            }
            // Printable noise before a binary reply: a binary start before any CR ends it.
            let cr = self.buf.iter().position(|&b| b == b'\r');
            let bx = self.buf.windows(2).position(|w| w == protocol::BX_START);
            if let Some(bx) = bx
                && bx > 0
                && cr.is_none_or(|cr| bx < cr)
            {
                self.buf.drain(..bx);
                self.bad_replies += 1;
            }
            if self.buf.len() >= 2 && self.buf[..2] == protocol::BX_START {
                match protocol::bx_reply_len(&self.buf) {
                    Ok(Some(len)) if self.buf.len() >= len => {
                        let rest = self.buf.split_off(len);
                        return Ok(Raw::Binary(std::mem::replace(&mut self.buf, rest)));
                    }
                    Ok(_) => {}
                    Err(error) => {
                        self.flush();
                        return Err(self.reply_error(doing, error));
                    }
                }
            } else if let Some(cr) = self.buf.iter().position(|&b| b == b'\r') {
                let rest = self.buf.split_off(cr + 1);
                let mut line = std::mem::replace(&mut self.buf, rest);
                line.pop();
                return Ok(Raw::Text(line));
            }
            if self.buf.len() > protocol::MAX_REPLY {
                self.flush();
                return Err(self.reply_error(doing, ParseError::Short(protocol::MAX_REPLY)));
            }
            if Instant::now() >= deadline {
                return Err(AuroraError::Timeout {
                    path: self.config.path.clone(),
                    doing: doing.to_owned(),
                    timeout_ms: timeout.as_millis(),
                });
            }
            match self.port.read(&mut chunk) {
                Ok(0) => {
                    return Err(self.io(doing, "the device closed the link"));
                }
                Ok(n) => self.buf.extend_from_slice(&chunk[..n]),
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut || e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(self.io(doing, e)),
            }
        }
    }

    fn reply_error(&self, doing: &str, error: ParseError) -> AuroraError {
        match error {
            ParseError::Device { code } => AuroraError::Device {
                path: self.config.path.clone(),
                doing: doing.to_owned(),
                code,
            },
            error => AuroraError::Reply {
                path: self.config.path.clone(),
                doing: doing.to_owned(),
                error,
            },
        }
    }

    /// Sends a command and returns its text reply's body; a bad CRC is retried twice.
    fn text(&mut self, cmd: &str) -> Result<String, AuroraError> {
        let mut last = None;
        for _ in 0..3 {
            self.send(cmd)?;
            match self.read_reply(cmd, self.config.reply_timeout)? {
                Raw::Text(line) => match protocol::check_text_reply(&line) {
                    Ok(body) => return Ok(body.to_owned()),
                    Err(ParseError::Device { code }) => {
                        return Err(self.reply_error(cmd, ParseError::Device { code }));
                    }
                    Err(e) => {
                        self.bad_replies += 1;
                        last = Some(e);
                        std::thread::sleep(Duration::from_millis(20));
                        self.flush();
                    }
                },
                Raw::Binary(_) => {
                    last = Some(ParseError::Malformed {
                        what: "binary reply to a text command",
                        at: 0,
                    });
                    self.flush();
                }
            }
        }
        Err(self.reply_error(cmd, last.unwrap_or(ParseError::Short(0))))
    }

    fn phsr(&mut self, option: u8) -> Result<Vec<protocol::HandleStatus>, AuroraError> {
        let cmd = format!("PHSR:{option:02X}");
        let body = self.text(&cmd)?;
        protocol::parse_phsr(&body).map_err(|e| self.reply_error(&cmd, e))
    }

    fn enable_ports(&mut self) -> Result<(), AuroraError> {
        for h in self.phsr(0x01)? {
            self.text(&format!("PHF:{:02X}", h.handle))?;
        }
        for h in self.phsr(0x02)? {
            self.text(&format!("PINIT:{:02X}", h.handle))?;
        }
        for h in self.phsr(0x03)? {
            self.text(&format!("PENA:{:02X}D", h.handle))?;
        }
        // Every enabled tool, also those a previous session left enabled.
        let enabled: Vec<u8> = self.phsr(0x04)?.iter().map(|h| h.handle).collect();
        self.tools.clear();
        for &h in &enabled {
            let options = protocol::phinf_option::DRIVER;
            let cmd = format!("PHINF:{h:02X}{options:04X}");
            let body = self.text(&cmd)?;
            let info = protocol::parse_phinf(&body, options).map_err(|e| self.reply_error(&cmd, e))?;
            self.tools.push((h, info));
        }
        let find = |sel: &ToolSelector| select_tool(&self.tools, &enabled, sel);
        let no_tool = |role, selector: &ToolSelector| AuroraError::NoTool {
            path: self.config.path.clone(),
            role,
            selector: selector.clone(),
            available: describe_tools(&self.tools),
        };
        let reference = find(&self.config.reference).ok_or_else(|| no_tool("reference", &self.config.reference))?;
        let tip = find(&self.config.tip).ok_or_else(|| no_tool("tip", &self.config.tip))?;
        (self.reference_handle, self.tip_handle) = (reference, tip);
        Ok(())
    }

    /// Polls until the device reports a frame number not seen before.
    ///
    /// A reply with a bad CRC or bad bytes gives [`AuroraError::Reply`] (not
    /// lost: call again); after `max_bad_time` of nothing but those, or on an
    /// I/O error or time-out, the error [`is_lost`](AuroraError::is_lost).
    pub fn next_frame(&mut self) -> Result<Frame, AuroraError> {
        loop {
            let reply = match self.poll() {
                Ok(r) => {
                    self.bad_in_a_row = 0;
                    self.first_bad = None;
                    r
                }
                Err(e @ AuroraError::Reply { .. }) => {
                    self.bad_replies += 1;
                    self.bad_in_a_row += 1;
                    let since = *self.first_bad.get_or_insert_with(Instant::now);
                    if since.elapsed() >= self.config.max_bad_time {
                        return Err(AuroraError::TooManyBadReplies {
                            path: self.config.path.clone(),
                            count: self.bad_in_a_row,
                            last: e.to_string(),
                        });
                    }
                    // Give the line a moment to settle before the next poll.
                    std::thread::sleep(Duration::from_millis(5));
                    return Err(e);
                }
                Err(AuroraError::Device { code, .. }) if !self.text_mode && code == 0x01 => {
                    // The device does not know BX: fall back to TX.
                    self.text_mode = true;
                    continue;
                }
                Err(e) => return Err(e),
            };
            let find = |h: u8| reply.tools.iter().find(|t| t.handle == h);
            let (Some(r), Some(t)) = (find(self.reference_handle), find(self.tip_handle)) else {
                let error = ParseError::Malformed {
                    what: "reply without the reference or tip handle",
                    at: 0,
                };
                self.bad_replies += 1;
                return Err(self.reply_error("tracking", error));
            };
            let frame_number = if r.frame_number != 0 {
                r.frame_number
            } else {
                t.frame_number
            };
            if self.last_frame == Some(frame_number) {
                std::thread::sleep(Duration::from_millis(4));
                continue;
            }
            self.last_frame = Some(frame_number);
            return Ok(Frame {
                frame_number,
                reference: Sensor::from_reading(r),
                tip: Sensor::from_reading(t),
                system_status: reply.system_status,
            });
        }
    }

    fn poll(&mut self) -> Result<TrackingReply, AuroraError> {
        let cmd = if self.text_mode { "TX:0001" } else { "BX:0001" };
        self.send(cmd)?;
        match self.read_reply(cmd, self.config.reply_timeout)? {
            Raw::Binary(bytes) => protocol::parse_bx(&bytes).map_err(|e| {
                self.flush();
                self.reply_error(cmd, e)
            }),
            Raw::Text(line) => {
                let parsed = protocol::check_text_reply(&line).and_then(protocol::parse_tx);
                parsed.map_err(|e| {
                    if !matches!(e, ParseError::Device { .. }) {
                        self.flush();
                    }
                    self.reply_error(cmd, e)
                })
            }
        }
    }

    /// Stops tracking (`TSTOP`); errors are ignored, the device may be gone.
    pub fn stop(mut self) {
        let _ = self.text("TSTOP:");
    }
}

/// Device time from frame numbers: `anchor + (frame − anchor frame) · period`,
/// re-anchored on the host clock when the frame counter restarts or the two
/// clocks drift apart by more than `max_drift_ns`.
#[derive(Debug, Clone)]
pub struct FrameClock {
    pub period_ns: i64,
    pub max_drift_ns: i64,
    anchor: Option<(u32, i64)>,
}

impl FrameClock {
    /// The Aurora's frame rate is about 40 Hz.
    pub fn new(period_s: f64) -> FrameClock {
        FrameClock {
            period_ns: (period_s * 1e9).round() as i64,
            max_drift_ns: 250_000_000,
            anchor: None,
        }
    }

    /// Forget the anchor (after a reconnect).
    pub fn reset(&mut self) {
        self.anchor = None;
    }

    /// The stamp of `frame`, received at `host_ns`.
    pub fn stamp(&mut self, frame: u32, host_ns: i64) -> i64 {
        if let Some((f0, t0)) = self.anchor {
            let df = frame.wrapping_sub(f0);
            if df < u32::MAX / 2 {
                let t = t0 + df as i64 * self.period_ns;
                if (t - host_ns).abs() <= self.max_drift_ns {
                    return t;
                }
            }
        }
        self.anchor = Some((frame, host_ns));
        host_ns
    }
}

/// The handle of the enabled tool that `sel` names: by the port of its
/// PHINF port location, or by its serial number (any case).
pub fn select_tool(tools: &[(u8, ToolInfo)], enabled: &[u8], sel: &ToolSelector) -> Option<u8> {
    tools
        .iter()
        .find(|(h, info)| {
            enabled.contains(h)
                && match sel {
                    ToolSelector::Port(p) => info.port == *p,
                    ToolSelector::Serial(s) => info.serial_number.eq_ignore_ascii_case(s),
                }
        })
        .map(|(h, _)| *h)
}

/// The tools a device reported, for an error message.
fn describe_tools(tools: &[(u8, ToolInfo)]) -> String {
    let list: Vec<String> = tools
        .iter()
        .map(|(h, i)| format!("handle {h:02X} port {} serial {}", i.port, i.serial_number))
        .collect();
    if list.is_empty() {
        "none".to_owned()
    } else {
        list.join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The driver picks its tools from PHINF 0021 replies typed by hand from
    /// NDI's layout (33 characters of tool information with the port status,
    /// then the 14-character port location), not made by `format_phinf`: by
    /// port and by serial number. Read with 31 characters, as before, both
    /// ports were 10 and `port:1` found nothing.
    #[test]
    fn tools_are_selected_from_replies_in_ndis_layout() {
        let replies = [
            (0x0A, "0A000000NDI         0013A8B1C0131000000001001".to_owned() + "00"),
            (0x0B, "0A000000NDI         0013A8B1C0231000000001002".to_owned() + "00"),
        ];
        let tools: Vec<(u8, ToolInfo)> = replies
            .iter()
            .map(|(h, r)| (*h, protocol::parse_phinf(r, protocol::phinf_option::DRIVER).unwrap()))
            .collect();
        let enabled = [0x0A, 0x0B];
        let by = |s: &str| select_tool(&tools, &enabled, &s.parse().unwrap());
        assert_eq!(by("port:1"), Some(0x0A));
        assert_eq!(by("port:2"), Some(0x0B));
        assert_eq!(by("serial:3a8b1c02"), Some(0x0B));
        assert_eq!(by("port:3"), None);
        // A tool that is not enabled is not picked.
        assert_eq!(select_tool(&tools, &[0x0B], &"port:1".parse().unwrap()), None);
        assert_eq!(
            describe_tools(&tools),
            "handle 0A port 1 serial 3A8B1C01, handle 0B port 2 serial 3A8B1C02"
        );
    }

    #[test]
    fn selectors_parse() {
        assert_eq!("port:2".parse::<ToolSelector>(), Ok(ToolSelector::Port(2)));
        assert_eq!(
            "serial:3a1b".parse::<ToolSelector>(),
            Ok(ToolSelector::Serial("3A1B".into()))
        );
        assert!("port:0".parse::<ToolSelector>().is_err());
        assert!("usb:1".parse::<ToolSelector>().is_err());
    }

    #[test]
    fn frame_clock_follows_frames_and_reanchors() {
        let mut c = FrameClock::new(0.025);
        assert_eq!(c.stamp(100, 1_000_000_000), 1_000_000_000);
        // Two frames later, arriving 3 ms late: device time wins.
        assert_eq!(c.stamp(102, 1_053_000_000), 1_050_000_000);
        // Counter restarted (device reset): re-anchored on the host clock.
        assert_eq!(c.stamp(5, 2_000_000_000), 2_000_000_000);
        // Wraps around u32.
        let mut c = FrameClock::new(0.025);
        c.stamp(u32::MAX, 0);
        assert_eq!(c.stamp(1, 50_000_000), 50_000_000);
    }

    #[test]
    fn tip_in_reference_needs_both_sensors() {
        let ok = |x: f64| Sensor {
            handle: 1,
            state: SensorState::Ok {
                tracker_from_sensor: Isometry3::translation(x, 0.0, 0.0),
                rms_error_m: 0.0,
            },
            port_status: 0x31,
        };
        let mut f = Frame {
            frame_number: 1,
            reference: ok(0.1),
            tip: ok(0.3),
            system_status: 0,
        };
        let p = f.reference_from_tip().unwrap().translation.vector;
        assert!((p.x - 0.2).abs() < 1e-12);
        f.tip.state = SensorState::Missing;
        assert!(f.reference_from_tip().is_none());
    }
}
