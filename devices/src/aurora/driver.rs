//! The driver itself: the state machine of the module's doc, over a serial
//! port (or anything that reads and writes bytes), from reset to tracking.

use std::io::{Read, Write};
use std::time::{Duration, Instant};

use super::protocol::{self, ParseError, ToolInfo, TrackingReply};
use super::*;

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
pub(super) fn describe_tools(tools: &[(u8, ToolInfo)]) -> String {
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
