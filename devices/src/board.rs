//! The encoder board: a line protocol that a motor microcontroller can
//! implement in a page of C (see `docs/encoder-board-protocol.md`), and the
//! host side of it over a serial port or TCP.
//!
//! Every line is ASCII: a payload, `*`, two hex digits of the XOR of the
//! payload's bytes, and `\n` (NMEA's checksum). Fields are separated by one space.
//!
//! | direction | payload | meaning |
//! |---|---|---|
//! | host → board | `HELLO` | who are you |
//! | board → host | `ID <name> <protocol version> <motors>` | reply to `HELLO` |
//! | host → board | `RATE <hz>` | stream rate (1–1000) |
//! | host → board | `START` / `STOP` | start / stop streaming |
//! | board → host | `OK <command>` | `RATE`, `START`, `STOP` done |
//! | host → board | `SET <seq> <c1> … <cN>` | position setpoints, encoder counts |
//! | board → host | `ACK <seq>` / `NAK <seq> <reason>` | setpoint taken / refused |
//! | board → host | `ENC <t_us> <c1> … <cN>` | board time (µs since boot) and counts |
//! | board → host | `ERR <text>` | a line the board could not take |

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::sync::mpsc;
use std::time::Duration;

/// The protocol version this host speaks.
pub const PROTOCOL_VERSION: u32 = 1;
/// Longest line either side sends, bytes (with checksum and newline).
pub const MAX_LINE: usize = 512;
/// Most motors a board may have.
pub const MAX_MOTORS: usize = 64;

/// What went wrong with a line.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum LineError {
    #[error("line longer than {MAX_LINE} bytes")]
    TooLong,
    #[error("not ASCII")]
    NotAscii,
    #[error("no `*XX` checksum")]
    NoChecksum,
    #[error("checksum {said:02X}, computed {computed:02X}")]
    Checksum { said: u8, computed: u8 },
    #[error("unknown message `{0}`")]
    Unknown(String),
    #[error("{0}: bad field `{1}`")]
    Field(&'static str, String),
    #[error("{0}: {1} counts, at most {MAX_MOTORS}")]
    TooManyMotors(&'static str, usize),
}

/// A message from the board.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BoardMessage {
    Id { name: String, version: u32, motors: usize },
    Ok(String),
    Ack(u32),
    Nak { seq: u32, reason: String },
    Enc { t_us: u64, counts: Vec<i64> },
    Err(String),
}

/// A message from the host.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum HostMessage {
    Hello,
    Rate(u32),
    Start,
    Stop,
    Set { seq: u32, counts: Vec<i64> },
}

fn xor(bytes: &[u8]) -> u8 {
    bytes.iter().fold(0, |a, b| a ^ b)
}

/// A line with its checksum and newline.
pub fn frame(payload: &str) -> Vec<u8> {
    format!("{payload}*{:02X}\n", xor(payload.as_bytes())).into_bytes()
}

/// The payload of a line (with or without its `\n`/`\r\n`), checksum checked.
pub fn unframe(line: &[u8]) -> Result<&str, LineError> {
    if line.len() > MAX_LINE {
        return Err(LineError::TooLong);
    }
    let line = line.strip_suffix(b"\n").unwrap_or(line);
    let line = line.strip_suffix(b"\r").unwrap_or(line);
    if !line.is_ascii() {
        return Err(LineError::NotAscii);
    }
    let star = line.iter().rposition(|&b| b == b'*').ok_or(LineError::NoChecksum)?;
    let (payload, sum) = (&line[..star], &line[star + 1..]);
    if sum.len() != 2 || !sum.iter().all(u8::is_ascii_hexdigit) {
        return Err(LineError::NoChecksum);
    }
    let said = u8::from_str_radix(std::str::from_utf8(sum).map_err(|_| LineError::NotAscii)?, 16)
        .map_err(|_| LineError::NoChecksum)?;
    let computed = xor(payload);
    if said != computed {
        return Err(LineError::Checksum { said, computed });
    }
    std::str::from_utf8(payload).map_err(|_| LineError::NotAscii)
}

fn num<T: std::str::FromStr>(what: &'static str, s: Option<&str>) -> Result<T, LineError> {
    let s = s.ok_or(LineError::Field(what, String::new()))?;
    s.parse()
        .map_err(|_| LineError::Field(what, s.chars().take(24).collect()))
}

fn counts<'a>(what: &'static str, fields: impl Iterator<Item = &'a str>) -> Result<Vec<i64>, LineError> {
    let mut out = Vec::new();
    for f in fields {
        if out.len() == MAX_MOTORS {
            return Err(LineError::TooManyMotors(what, out.len() + 1));
        }
        out.push(num(what, Some(f))?);
    }
    Ok(out)
}

impl BoardMessage {
    pub fn parse(line: &[u8]) -> Result<BoardMessage, LineError> {
        let payload = unframe(line)?;
        let mut f = payload.split(' ');
        let kind = f.next().unwrap_or("");
        Ok(match kind {
            "ID" => BoardMessage::Id {
                name: f.next().unwrap_or("").to_owned(),
                version: num("ID version", f.next())?,
                motors: num("ID motors", f.next())?,
            },
            "OK" => BoardMessage::Ok(f.collect::<Vec<_>>().join(" ")),
            "ACK" => BoardMessage::Ack(num("ACK seq", f.next())?),
            "NAK" => BoardMessage::Nak {
                seq: num("NAK seq", f.next())?,
                reason: f.collect::<Vec<_>>().join(" "),
            },
            "ENC" => BoardMessage::Enc {
                t_us: num("ENC time", f.next())?,
                counts: counts("ENC", f)?,
            },
            "ERR" => BoardMessage::Err(f.collect::<Vec<_>>().join(" ")),
            other => return Err(LineError::Unknown(other.chars().take(24).collect())),
        })
    }

    pub fn to_line(&self) -> Vec<u8> {
        let join = |c: &[i64]| c.iter().map(i64::to_string).collect::<Vec<_>>().join(" ");
        frame(&match self {
            BoardMessage::Id { name, version, motors } => format!("ID {name} {version} {motors}"),
            BoardMessage::Ok(what) => format!("OK {what}"),
            BoardMessage::Ack(seq) => format!("ACK {seq}"),
            BoardMessage::Nak { seq, reason } => format!("NAK {seq} {reason}"),
            BoardMessage::Enc { t_us, counts } => format!("ENC {t_us} {}", join(counts)),
            BoardMessage::Err(text) => format!("ERR {text}"),
        })
    }
}

impl HostMessage {
    pub fn parse(line: &[u8]) -> Result<HostMessage, LineError> {
        let payload = unframe(line)?;
        let mut f = payload.split(' ');
        Ok(match f.next().unwrap_or("") {
            "HELLO" => HostMessage::Hello,
            "RATE" => HostMessage::Rate(num("RATE hz", f.next())?),
            "START" => HostMessage::Start,
            "STOP" => HostMessage::Stop,
            "SET" => HostMessage::Set {
                seq: num("SET seq", f.next())?,
                counts: counts("SET", f)?,
            },
            other => return Err(LineError::Unknown(other.chars().take(24).collect())),
        })
    }

    pub fn to_line(&self) -> Vec<u8> {
        frame(&match self {
            HostMessage::Hello => "HELLO".to_owned(),
            HostMessage::Rate(hz) => format!("RATE {hz}"),
            HostMessage::Start => "START".to_owned(),
            HostMessage::Stop => "STOP".to_owned(),
            HostMessage::Set { seq, counts } => format!(
                "SET {seq} {}",
                counts.iter().map(i64::to_string).collect::<Vec<_>>().join(" ")
            ),
        })
    }
}

/// Where the board is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BoardAddress {
    Serial { path: String, baud: u32 },
    Tcp(String),
}

impl std::fmt::Display for BoardAddress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BoardAddress::Serial { path, baud } => write!(f, "serial:{path}?baud={baud}"),
            BoardAddress::Tcp(a) => write!(f, "tcp:{a}"),
        }
    }
}

/// Errors of the board link, each naming the board.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BoardError {
    #[error("{address}: cannot connect: {reason}")]
    Connect { address: String, reason: String },
    #[error("{address}: {doing}: {reason}")]
    Io {
        address: String,
        doing: String,
        reason: String,
    },
    #[error("{address}: no reply to {doing} within {ms} ms")]
    Timeout { address: String, doing: String, ms: u128 },
    #[error("{address}: the board has {found} motors, the robot {expected}")]
    Motors {
        address: String,
        found: usize,
        expected: usize,
    },
    #[error("{address}: the board speaks protocol {found}, this host {PROTOCOL_VERSION}")]
    Version { address: String, found: u32 },
}

trait Link: Read + Write + Send {
    fn try_clone_link(&self) -> std::io::Result<Box<dyn Link>>;
}

impl Link for TcpStream {
    fn try_clone_link(&self) -> std::io::Result<Box<dyn Link>> {
        Ok(Box::new(self.try_clone()?))
    }
}

struct Serial(Box<dyn serialport::SerialPort>);

impl Read for Serial {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        self.0.read(buf)
    }
}

impl Write for Serial {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.0.flush()
    }
}

impl Link for Serial {
    fn try_clone_link(&self) -> std::io::Result<Box<dyn Link>> {
        Ok(Box::new(Serial(self.0.try_clone().map_err(std::io::Error::other)?)))
    }
}

/// What the reader thread hands on.
#[derive(Debug, Clone, PartialEq)]
pub enum BoardEvent {
    Message(BoardMessage),
    /// A line that did not parse (kept short).
    BadLine(String),
    /// The link ended or failed; no more events follow.
    Closed(String),
}

/// A connected board: setpoints go out from the caller's thread; a reader
/// thread hands every line in on `events`.
pub struct EncoderBoard {
    address: BoardAddress,
    writer: Box<dyn Link>,
    pub events: mpsc::Receiver<BoardEvent>,
    pub name: String,
    pub motors: usize,
    seq: u32,
}

impl std::fmt::Debug for EncoderBoard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EncoderBoard")
            .field("address", &self.address)
            .field("name", &self.name)
            .field("motors", &self.motors)
            .finish()
    }
}

/// Reads lines of at most [`MAX_LINE`] bytes; a longer one is cut and reported.
fn read_line(r: &mut impl BufRead, line: &mut Vec<u8>) -> std::io::Result<usize> {
    line.clear();
    loop {
        let buf = match r.fill_buf() {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e),
        };
        if buf.is_empty() {
            return Ok(line.len());
        }
        let (used, done) = match buf.iter().position(|&b| b == b'\n') {
            Some(i) => (i + 1, true),
            None => (buf.len(), false),
        };
        let room = (MAX_LINE + 1).saturating_sub(line.len());
        line.extend_from_slice(&buf[..used.min(room)]);
        r.consume(used);
        if done {
            return Ok(line.len());
        }
    }
}

impl EncoderBoard {
    /// Connects, says `HELLO`, checks the motor count, sets the rate and starts streaming.
    pub fn connect(address: &BoardAddress, motors: usize, rate_hz: u32) -> Result<EncoderBoard, BoardError> {
        let name = address.to_string();
        let connect_err = |reason: String| BoardError::Connect {
            address: name.clone(),
            reason,
        };
        let link: Box<dyn Link> = match address {
            BoardAddress::Tcp(a) => {
                use std::net::ToSocketAddrs;
                let addr = a
                    .to_socket_addrs()
                    .map_err(|e| connect_err(e.to_string()))?
                    .next()
                    .ok_or_else(|| connect_err("no address".into()))?;
                let s = TcpStream::connect_timeout(&addr, Duration::from_secs(2))
                    .map_err(|e| connect_err(e.to_string()))?;
                let _ = s.set_nodelay(true);
                s.set_read_timeout(None).map_err(|e| connect_err(e.to_string()))?;
                Box::new(s)
            }
            BoardAddress::Serial { path, baud } => {
                let p = serialport::new(path, *baud)
                    .timeout(Duration::from_secs(3600))
                    .open()
                    .map_err(|e| connect_err(e.to_string()))?;
                Box::new(Serial(p))
            }
        };
        let reader = link.try_clone_link().map_err(|e| connect_err(e.to_string()))?;
        let (tx, events) = mpsc::channel();
        std::thread::Builder::new()
            .name("encoder-board".into())
            .spawn(move || {
                let mut r = BufReader::new(reader);
                let mut line = Vec::with_capacity(MAX_LINE);
                loop {
                    let event = match read_line(&mut r, &mut line) {
                        Ok(0) => BoardEvent::Closed("the board closed the link".into()),
                        Ok(_) => match BoardMessage::parse(&line) {
                            Ok(m) => BoardEvent::Message(m),
                            Err(e) => BoardEvent::BadLine(format!(
                                "{e}: {}",
                                String::from_utf8_lossy(&line[..line.len().min(60)]).trim_end()
                            )),
                        },
                        Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
                        Err(e) => BoardEvent::Closed(e.to_string()),
                    };
                    let closed = matches!(event, BoardEvent::Closed(_));
                    if tx.send(event).is_err() || closed {
                        return;
                    }
                }
            })
            .map_err(|e| connect_err(e.to_string()))?;
        let mut board = EncoderBoard {
            address: address.clone(),
            writer: link,
            events,
            name: String::new(),
            motors: 0,
            seq: 0,
        };
        board.send(&HostMessage::Stop)?;
        board.send(&HostMessage::Hello)?;
        let id = board.wait("HELLO", |m| matches!(m, BoardMessage::Id { .. }))?;
        if let BoardMessage::Id {
            name,
            version,
            motors: n,
        } = id
        {
            if version != PROTOCOL_VERSION {
                return Err(BoardError::Version {
                    address: address.to_string(),
                    found: version,
                });
            }
            if n != motors {
                return Err(BoardError::Motors {
                    address: address.to_string(),
                    found: n,
                    expected: motors,
                });
            }
            board.name = name;
            board.motors = n;
        }
        board.send(&HostMessage::Rate(rate_hz))?;
        board.wait("RATE", |m| matches!(m, BoardMessage::Ok(w) if w == "RATE"))?;
        board.send(&HostMessage::Start)?;
        board.wait("START", |m| matches!(m, BoardMessage::Ok(w) if w == "START"))?;
        Ok(board)
    }

    fn wait(&self, doing: &str, want: impl Fn(&BoardMessage) -> bool) -> Result<BoardMessage, BoardError> {
        let deadline = std::time::Instant::now() + Duration::from_secs(2);
        loop {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            match self.events.recv_timeout(left) {
                Ok(BoardEvent::Message(m)) if want(&m) => return Ok(m),
                Ok(BoardEvent::Closed(reason)) => {
                    return Err(BoardError::Io {
                        address: self.address.to_string(),
                        doing: doing.to_owned(),
                        reason,
                    });
                }
                Ok(_) => {}
                Err(_) => {
                    return Err(BoardError::Timeout {
                        address: self.address.to_string(),
                        doing: doing.to_owned(),
                        ms: 2000,
                    });
                }
            }
        }
    }

    fn send(&mut self, m: &HostMessage) -> Result<(), BoardError> {
        self.writer
            .write_all(&m.to_line())
            .and_then(|()| self.writer.flush())
            .map_err(|e| BoardError::Io {
                address: self.address.to_string(),
                doing: "sending".into(),
                reason: e.to_string(),
            })
    }

    /// Sends position setpoints (counts, one per motor); returns the sequence number.
    pub fn set(&mut self, counts: &[i64]) -> Result<u32, BoardError> {
        self.seq = self.seq.wrapping_add(1);
        let seq = self.seq;
        self.send(&HostMessage::Set {
            seq,
            counts: counts.to_vec(),
        })?;
        Ok(seq)
    }

    /// Stops streaming; errors are ignored, the board may be gone.
    pub fn stop(mut self) {
        let _ = self.send(&HostMessage::Stop);
    }
}

/// Board time to host time: the first sample anchors board µs to the host
/// clock; re-anchored when the board restarts or the clocks drift apart by
/// more than `max_drift_ns`.
#[derive(Debug, Clone, Default)]
pub struct BoardClock {
    anchor: Option<(u64, i64)>,
}

impl BoardClock {
    pub const MAX_DRIFT_NS: i64 = 100_000_000;

    pub fn reset(&mut self) {
        self.anchor = None;
    }

    pub fn stamp(&mut self, t_us: u64, host_ns: i64) -> i64 {
        if let Some((u0, h0)) = self.anchor
            && t_us >= u0
        {
            let t = h0.saturating_add(((t_us - u0).min(i64::MAX as u64 / 1000) as i64) * 1000);
            if (t - host_ns).abs() <= Self::MAX_DRIFT_NS {
                return t;
            }
        }
        self.anchor = Some((t_us, host_ns));
        host_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// NMEA's checksum on a sentence from the NMEA 0183 examples.
    #[test]
    fn checksum_matches_nmea() {
        let gga = b"GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47";
        assert_eq!(
            unframe(gga),
            Ok("GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,")
        );
        assert!(matches!(unframe(b"ACK 1*00\n"), Err(LineError::Checksum { .. })));
    }

    #[test]
    fn messages_round_trip() {
        let board = [
            BoardMessage::Id {
                name: "teensy".into(),
                version: 1,
                motors: 12,
            },
            BoardMessage::Ok("RATE".into()),
            BoardMessage::Ack(7),
            BoardMessage::Nak {
                seq: 8,
                reason: "motor 3 out of range".into(),
            },
            BoardMessage::Enc {
                t_us: 123_456_789,
                counts: vec![0, -5, 1_000_000],
            },
            BoardMessage::Err("bad line".into()),
        ];
        for m in board {
            assert_eq!(BoardMessage::parse(&m.to_line()), Ok(m));
        }
        let host = [
            HostMessage::Hello,
            HostMessage::Rate(100),
            HostMessage::Start,
            HostMessage::Stop,
            HostMessage::Set {
                seq: 3,
                counts: vec![1, 2, -3],
            },
        ];
        for m in host {
            assert_eq!(HostMessage::parse(&m.to_line()), Ok(m));
        }
    }

    #[test]
    fn a_line_typed_by_hand_parses() {
        // Lower-case hex and CR LF are accepted too.
        let payload = "ENC 10 1 2";
        let sum = payload.bytes().fold(0u8, |a, b| a ^ b);
        let line = format!("{payload}*{sum:02x}\r\n");
        assert_eq!(
            BoardMessage::parse(line.as_bytes()),
            Ok(BoardMessage::Enc {
                t_us: 10,
                counts: vec![1, 2]
            })
        );
        assert!(BoardMessage::parse(b"ENC 10 x*").is_err());
        assert!(HostMessage::parse(&frame("SET 1 99999999999999999999")).is_err());
    }

    /// The example session in docs/encoder-board-protocol.md (checksums worked out outside this code).
    #[test]
    fn the_documented_session_parses() {
        let doc = include_str!("../../docs/encoder-board-protocol.md");
        let mut seen = 0;
        for line in doc.lines() {
            let line = line.trim();
            if let Some(l) = line.strip_prefix("host : ") {
                assert!(HostMessage::parse(l.as_bytes()).is_ok(), "{l}");
                seen += 1;
            } else if let Some(l) = line.strip_prefix("board: ") {
                assert!(BoardMessage::parse(l.as_bytes()).is_ok(), "{l}");
                seen += 1;
            }
        }
        assert_eq!(seen, 10);
    }

    #[test]
    fn board_clock_anchors_and_follows() {
        let mut c = BoardClock::default();
        assert_eq!(c.stamp(1_000, 5_000_000_000), 5_000_000_000);
        assert_eq!(c.stamp(11_000, 5_012_000_000), 5_010_000_000);
        // Restarted board: time went back.
        assert_eq!(c.stamp(10, 6_000_000_000), 6_000_000_000);
    }

    proptest::proptest! {
        #[test]
        fn line_parsers_never_panic(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..600)) {
            let _ = BoardMessage::parse(&bytes);
            let _ = HostMessage::parse(&bytes);
        }
    }
}
