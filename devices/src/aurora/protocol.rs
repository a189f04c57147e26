//! The bytes of NDI's Combined API, as the Aurora speaks it: commands with
//! their CRC, text replies, `PHSR`, `PHINF`, and the `BX` (binary) and `TX`
//! (text) tracking replies. Pure functions, no I/O: the driver and the
//! emulator both build on them, and the fuzz targets feed them arbitrary bytes.
//!
//! Units are the device's (mm, quaternion q0 qx qy qz); the driver converts to
//! SI at its edge.

/// CRC-16/ARC (polynomial 0x8005 reflected, init 0), the CRC of every reply.
pub const CRC16: crc::Crc<u16> = crc::Crc::<u16>::new(&crc::CRC_16_ARC);

/// The two bytes that start a binary reply (`0xA5C4` little-endian).
pub const BX_START: [u8; 2] = [0xC4, 0xA5];
/// Longest reply a driver accepts, bytes; a longer one is garbage.
pub const MAX_REPLY: usize = 64 * 1024;

/// Port status bits.
pub mod port_status {
    pub const OCCUPIED: u32 = 0x01;
    pub const INITIALIZED: u32 = 0x10;
    pub const ENABLED: u32 = 0x20;
    pub const OUT_OF_VOLUME: u32 = 0x40;
    pub const PARTIALLY_OUT_OF_VOLUME: u32 = 0x80;
}

/// CRC-16/ARC of `bytes`.
pub fn crc16(bytes: &[u8]) -> u16 {
    CRC16.checksum(bytes)
}

/// What went wrong with a reply.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ParseError {
    #[error("reply too short ({0} bytes)")]
    Short(usize),
    #[error("CRC mismatch: reply says {said:04X}, computed {computed:04X}")]
    Crc { said: u16, computed: u16 },
    #[error("not a hex CRC at the end of the reply")]
    NoCrc,
    #[error("the device replied ERROR{code:02X}")]
    Device { code: u8 },
    #[error("malformed {what} at byte {at}")]
    Malformed { what: &'static str, at: usize },
    #[error("not a binary reply (starts {0:02X} {1:02X})")]
    NotBinary(u8, u8),
}

/// A command in the colon form with its CRC and the closing CR:
/// `command("INIT:")` is `INIT:E3A5\r`.
pub fn command(text: &str) -> Vec<u8> {
    let mut out = Vec::with_capacity(text.len() + 5);
    out.extend_from_slice(text.as_bytes());
    out.extend_from_slice(format!("{:04X}", crc16(text.as_bytes())).as_bytes());
    out.push(b'\r');
    out
}

/// A text reply as the device sends it: `body`, 4 hex of CRC, CR.
pub fn text_reply(body: &str) -> Vec<u8> {
    command(body)
}

/// A command as the device receives it, CRC checked when there is one.
/// `INIT:E3A5` gives `("INIT", "")`; `PHSR:00` with its CRC gives `("PHSR", "00")`.
/// The space form (`COMM 50000`) carries no CRC.
pub fn parse_command(line: &[u8]) -> Result<(String, String), ParseError> {
    let text = std::str::from_utf8(line).map_err(|e| ParseError::Malformed {
        what: "command text",
        at: e.valid_up_to(),
    })?;
    if let Some((name, rest)) = text.split_once(' ') {
        return Ok((name.to_owned(), rest.to_owned()));
    }
    let Some((name, rest)) = text.split_once(':') else {
        return Err(ParseError::Malformed {
            what: "command (no `:` or space)",
            at: 0,
        });
    };
    // (A non-ASCII byte before the CRC would put the split inside a character.)
    if rest.len() >= 4 && rest.is_char_boundary(rest.len() - 4) {
        let (args, tail) = rest.split_at(rest.len() - 4);
        if let Ok(said) = u16::from_str_radix(tail, 16)
            && tail.bytes().all(|b| b.is_ascii_hexdigit())
        {
            let computed = crc16(&line[..line.len() - 4]);
            if said == computed {
                return Ok((name.to_owned(), args.to_owned()));
            }
        }
    }
    // The colon form without a CRC.
    Ok((name.to_owned(), rest.to_owned()))
}

/// The body of a text reply (`line` without its CR), its CRC checked.
/// `ERRORxx` replies become [`ParseError::Device`].
pub fn check_text_reply(line: &[u8]) -> Result<&str, ParseError> {
    if line.len() < 4 {
        return Err(ParseError::Short(line.len()));
    }
    let (body, tail) = line.split_at(line.len() - 4);
    let tail = std::str::from_utf8(tail).map_err(|_| ParseError::NoCrc)?;
    if !tail.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(ParseError::NoCrc);
    }
    let said = u16::from_str_radix(tail, 16).map_err(|_| ParseError::NoCrc)?;
    let computed = crc16(body);
    if said != computed {
        return Err(ParseError::Crc { said, computed });
    }
    let body = std::str::from_utf8(body).map_err(|e| ParseError::Malformed {
        what: "reply text",
        at: e.valid_up_to(),
    })?;
    if let Some(code) = body.strip_prefix("ERROR") {
        let code = u8::from_str_radix(code.get(..2).unwrap_or(""), 16).map_err(|_| ParseError::Malformed {
            what: "error code",
            at: 5,
        })?;
        return Err(ParseError::Device { code });
    }
    Ok(body)
}

/// What an Aurora error code means (the common ones).
pub fn error_text(code: u8) -> &'static str {
    match code {
        0x01 => "invalid command",
        0x02 => "command too long",
        0x03 => "command too short",
        0x04 => "invalid CRC calculated for command",
        0x05 => "time-out on command execution",
        0x06 => "unable to set up new communication parameters",
        0x07 => "incorrect number of command parameters",
        0x08 => "invalid port handle selected",
        0x09 => "invalid tracking priority selected",
        0x0A => "invalid LED selected",
        0x0B => "invalid LED state selected",
        0x0C => "command invalid in current operating mode",
        0x0D => "no tool is assigned to the selected port handle",
        0x0E => "selected port handle not initialized",
        0x0F => "selected port handle not enabled",
        0x10 => "system not initialized",
        0x14 => "hardware error",
        _ => "see the Aurora API guide",
    }
}

fn hex<T: num_from_hex::FromHex>(s: &str, at: usize, what: &'static str) -> Result<T, ParseError> {
    T::from_hex(s).ok_or(ParseError::Malformed { what, at })
}

mod num_from_hex {
    pub trait FromHex: Sized {
        fn from_hex(s: &str) -> Option<Self>;
    }
    macro_rules! impl_hex {
        ($($t:ty),*) => {$(
            impl FromHex for $t {
                fn from_hex(s: &str) -> Option<Self> {
                    if s.is_empty() || !s.bytes().all(|b| b.is_ascii_hexdigit()) {
                        return None;
                    }
                    <$t>::from_str_radix(s, 16).ok()
                }
            }
        )*};
    }
    impl_hex!(u8, u16, u32);
}

fn field<'a>(text: &'a str, at: usize, len: usize, what: &'static str) -> Result<&'a str, ParseError> {
    text.get(at..at + len).ok_or(ParseError::Malformed { what, at })
}

/// One port handle of a `PHSR` reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HandleStatus {
    pub handle: u8,
    /// The 3-hex port status.
    pub status: u16,
}

/// A `PHSR` reply body: 2 hex of count, then 2 hex handle and 3 hex status per handle.
pub fn parse_phsr(body: &str) -> Result<Vec<HandleStatus>, ParseError> {
    let n: u8 = hex(field(body, 0, 2, "PHSR count")?, 0, "PHSR count")?;
    let mut out = Vec::with_capacity(n as usize);
    for i in 0..n as usize {
        let at = 2 + 5 * i;
        out.push(HandleStatus {
            handle: hex(field(body, at, 2, "PHSR handle")?, at, "PHSR handle")?,
            status: hex(field(body, at + 2, 3, "PHSR status")?, at + 2, "PHSR status")?,
        });
    }
    Ok(out)
}

/// The `PHSR` reply body for `handles`.
pub fn format_phsr(handles: &[HandleStatus]) -> String {
    let mut s = format!("{:02X}", handles.len());
    for h in handles {
        s.push_str(&format!("{:02X}{:03X}", h.handle, h.status & 0xFFF));
    }
    s
}

/// What a `PHINF` reply says of a tool: the parts that the reply options
/// asked for are filled, the rest keep their defaults (empty, 0).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct ToolInfo {
    /// 8 characters of tool type (option 0001).
    pub tool_type: String,
    /// 12 characters of manufacturer id (option 0001).
    pub manufacturer: String,
    /// 3 characters of tool revision (option 0001).
    pub revision: String,
    /// 8 hex characters of serial number (option 0001).
    pub serial_number: String,
    /// The port status of option 0001 (2 hex: [`port_status`] bits 0x01–0x80).
    pub port_status: u32,
    /// 20 characters of part number (option 0004).
    pub part_number: String,
    /// 8 characters of device id, from the port location (option 0020).
    pub device: String,
    /// System type from the port location: `1` for an Aurora.
    pub system_type: char,
    /// Whether the tool is wired (port location character `0`) or wireless (`1`).
    pub wired: bool,
    /// The physical port (1-based), from the port location (option 0020).
    pub port: u8,
    /// The channel on that port (0 for a 6-DoF sensor), from the port location.
    pub channel: u8,
}

/// The `PHINF` reply options (reply-option bits), each with the length of its
/// part of the reply. A reply holds the asked parts in bit order, lowest first
/// (NDI Combined API; ndicapi's `ndiPHINFHelper` copies them in this order and
/// with these lengths).
pub mod phinf_option {
    /// Tool information: type 8, manufacturer 12, revision 3, serial number 8, port status 2.
    pub const BASIC: u16 = 0x0001;
    /// The current test of an active tool, 8.
    pub const TESTING: u16 = 0x0002;
    /// Part number, 20.
    pub const PART_NUMBER: u16 = 0x0004;
    /// Accessories summary, 2 hex.
    pub const ACCESSORIES: u16 = 0x0008;
    /// Marker type, 2 hex.
    pub const MARKER_TYPE: u16 = 0x0010;
    /// Port location: device 8, system type 1, wired 1, port 2, channel 2.
    pub const PORT_LOCATION: u16 = 0x0020;
    /// GPIO status (Aurora), 2 hex.
    pub const GPIO_STATUS: u16 = 0x0040;
    /// Every option, in reply order, with its length in characters.
    pub const PARTS: [(u16, usize); 7] = [
        (BASIC, 33),
        (TESTING, 8),
        (PART_NUMBER, 20),
        (ACCESSORIES, 2),
        (MARKER_TYPE, 2),
        (PORT_LOCATION, 14),
        (GPIO_STATUS, 2),
    ];
    /// The options the driver asks for: tool information and port location.
    pub const DRIVER: u16 = BASIC | PORT_LOCATION;
}

/// Length of a `PHINF` reply body with reply options `options`, or None when
/// an option is one this module does not know.
pub fn phinf_reply_len(options: u16) -> Option<usize> {
    let known: u16 = phinf_option::PARTS.iter().map(|(bit, _)| bit).sum();
    (options & !known == 0).then(|| {
        phinf_option::PARTS
            .iter()
            .filter(|(bit, _)| options & bit != 0)
            .map(|(_, len)| len)
            .sum()
    })
}

/// A `PHINF` reply body for reply options `options`: its parts in bit order
/// (see [`phinf_option`]). The tool information is type 8, manufacturer 12,
/// revision 3, serial number 8 and port status 2 hex (33 characters; ndicapi's
/// `ndiGetPHINFToolInfo` hands out only the first 31, `ndiGetPHINFPortStatus`
/// the last 2); the port location is device 8, system type 1, wired 1, port 2
/// and channel 2 decimal (14). `UNOCCUPIED` is refused: there is no tool.
pub fn parse_phinf(body: &str, options: u16) -> Result<ToolInfo, ParseError> {
    if let Some(at) = body.bytes().position(|b| !b.is_ascii()) {
        return Err(ParseError::Malformed { what: "PHINF text", at });
    }
    if body.starts_with("UNOCCUPIED") {
        return Err(ParseError::Malformed {
            what: "PHINF reply (the port is unoccupied)",
            at: 0,
        });
    }
    let Some(len) = phinf_reply_len(options) else {
        return Err(ParseError::Malformed {
            what: "PHINF reply option",
            at: 0,
        });
    };
    if body.len() != len {
        return Err(ParseError::Malformed {
            what: "PHINF reply length for its options",
            at: body.len().min(len),
        });
    }
    let decimal = |s: &str, at: usize| -> Result<u8, ParseError> {
        if !s.bytes().all(|b| b.is_ascii_digit()) {
            return Err(ParseError::Malformed {
                what: "PHINF port number",
                at,
            });
        }
        s.parse().map_err(|_| ParseError::Malformed {
            what: "PHINF port number",
            at,
        })
    };
    let mut info = ToolInfo::default();
    let mut at = 0;
    for (bit, n) in phinf_option::PARTS {
        if options & bit == 0 {
            continue;
        }
        let part = field(body, at, n, "PHINF part")?;
        match bit {
            phinf_option::BASIC => {
                info.tool_type = part[0..8].trim().to_owned();
                info.manufacturer = part[8..20].trim().to_owned();
                info.revision = part[20..23].to_owned();
                info.serial_number = part[23..31].to_owned();
                info.port_status = hex(&part[31..33], at + 31, "PHINF port status")?;
            }
            phinf_option::PART_NUMBER => info.part_number = part.trim().to_owned(),
            phinf_option::PORT_LOCATION => {
                info.device = part[0..8].to_owned();
                info.system_type = char::from(part.as_bytes()[8]);
                info.wired = match part.as_bytes()[9] {
                    b'0' => true,
                    b'1' => false,
                    _ => {
                        return Err(ParseError::Malformed {
                            what: "PHINF wired/wireless flag",
                            at: at + 9,
                        });
                    }
                };
                info.port = decimal(&part[10..12], at + 10)?;
                info.channel = decimal(&part[12..14], at + 12)?;
            }
            _ => {}
        }
        at += n;
    }
    Ok(info)
}

/// The `PHINF` reply body for a tool and the reply options asked for, laid out
/// as [`parse_phinf`] reads it; None for an option this module does not know.
pub fn format_phinf(info: &ToolInfo, options: u16) -> Option<String> {
    phinf_reply_len(options)?;
    let mut s = String::new();
    for (bit, _) in phinf_option::PARTS {
        if options & bit == 0 {
            continue;
        }
        match bit {
            phinf_option::BASIC => s.push_str(&format!(
                "{:<8.8}{:<12.12}{:<3.3}{:<8.8}{:02X}",
                info.tool_type,
                info.manufacturer,
                info.revision,
                info.serial_number,
                info.port_status & 0xFF
            )),
            phinf_option::TESTING => s.push_str("00000000"),
            phinf_option::PART_NUMBER => s.push_str(&format!("{:<20.20}", info.part_number)),
            phinf_option::PORT_LOCATION => s.push_str(&format!(
                "{:<8.8}{}{}{:02}{:02}",
                if info.device.is_empty() {
                    "00000000"
                } else {
                    &info.device
                },
                if info.system_type == '\0' {
                    '1'
                } else {
                    info.system_type
                },
                if info.wired { '0' } else { '1' },
                info.port,
                info.channel
            )),
            _ => s.push_str("00"),
        }
    }
    Some(s)
}

/// One tool in one tracking reply.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ToolState {
    /// A pose: quaternion (q0, qx, qy, qz), position in mm, RMS error in mm.
    Valid {
        q: [f32; 4],
        position_mm: [f32; 3],
        rms_error_mm: f32,
    },
    /// Seen by no field generator, or out of volume.
    Missing,
    /// Not enabled: nothing else is reported.
    Disabled,
}

/// One handle of a `BX`/`TX` reply.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ToolReading {
    pub handle: u8,
    pub state: ToolState,
    /// Port status bits ([`port_status`]); 0 when disabled.
    pub port_status: u32,
    /// The device's frame number; 0 when disabled.
    pub frame_number: u32,
}

/// One tracking reply.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackingReply {
    pub tools: Vec<ToolReading>,
    pub system_status: u16,
}

/// The BX status byte of each state.
const BX_VALID: u8 = 0x01;
const BX_MISSING: u8 = 0x02;
const BX_DISABLED: u8 = 0x04;

/// Length of a whole `BX` reply from its 6-byte header (header CRC checked), or
/// `None` while fewer than 6 bytes are there.
pub fn bx_reply_len(bytes: &[u8]) -> Result<Option<usize>, ParseError> {
    if bytes.len() < 2 {
        return Ok(None);
    }
    if bytes[..2] != BX_START {
        return Err(ParseError::NotBinary(bytes[0], bytes[1]));
    }
    if bytes.len() < 6 {
        return Ok(None);
    }
    let said = u16::from_le_bytes([bytes[4], bytes[5]]);
    let computed = crc16(&bytes[..4]);
    if said != computed {
        return Err(ParseError::Crc { said, computed });
    }
    let body = u16::from_le_bytes([bytes[2], bytes[3]]) as usize;
    Ok(Some(6 + body + 2))
}

/// A whole `BX` reply (header, body, body CRC).
pub fn parse_bx(bytes: &[u8]) -> Result<TrackingReply, ParseError> {
    let Some(len) = bx_reply_len(bytes)? else {
        return Err(ParseError::Short(bytes.len()));
    };
    if bytes.len() < len {
        return Err(ParseError::Short(bytes.len()));
    }
    let body = &bytes[6..len - 2];
    let said = u16::from_le_bytes([bytes[len - 2], bytes[len - 1]]);
    let computed = crc16(body);
    if said != computed {
        return Err(ParseError::Crc { said, computed });
    }
    let mut at = 0usize;
    let mut take = |n: usize, what: &'static str| -> Result<&[u8], ParseError> {
        let s = body.get(at..at + n).ok_or(ParseError::Malformed { what, at: 6 + at })?;
        at += n;
        Ok(s)
    };
    let u32_of = |s: &[u8]| u32::from_le_bytes([s[0], s[1], s[2], s[3]]);
    let f32_of = |s: &[u8]| f32::from_le_bytes([s[0], s[1], s[2], s[3]]);
    let n = take(1, "BX handle count")?[0];
    let mut tools = Vec::with_capacity(n as usize);
    for _ in 0..n {
        let hs = take(2, "BX handle")?;
        let (handle, status) = (hs[0], hs[1]);
        let state = match status {
            BX_VALID => {
                let v = take(32, "BX transformation")?;
                let f: Vec<f32> = v.chunks_exact(4).map(f32_of).collect();
                ToolState::Valid {
                    q: [f[0], f[1], f[2], f[3]],
                    position_mm: [f[4], f[5], f[6]],
                    rms_error_mm: f[7],
                }
            }
            BX_MISSING => ToolState::Missing,
            BX_DISABLED => {
                tools.push(ToolReading {
                    handle,
                    state: ToolState::Disabled,
                    port_status: 0,
                    frame_number: 0,
                });
                continue;
            }
            _ => {
                return Err(ParseError::Malformed {
                    what: "BX handle status",
                    at: 6 + at - 1,
                });
            }
        };
        let port = u32_of(take(4, "BX port status")?);
        let frame = u32_of(take(4, "BX frame number")?);
        tools.push(ToolReading {
            handle,
            state,
            port_status: port,
            frame_number: frame,
        });
    }
    let s = take(2, "BX system status")?;
    let system_status = u16::from_le_bytes([s[0], s[1]]);
    if at != body.len() {
        return Err(ParseError::Malformed {
            what: "BX trailing bytes",
            at: 6 + at,
        });
    }
    Ok(TrackingReply { tools, system_status })
}

/// The `BX` reply bytes of `reply`.
pub fn encode_bx(reply: &TrackingReply) -> Vec<u8> {
    let mut body = vec![reply.tools.len() as u8];
    for t in &reply.tools {
        body.push(t.handle);
        match t.state {
            ToolState::Valid {
                q,
                position_mm,
                rms_error_mm,
            } => {
                body.push(BX_VALID);
                for v in q.iter().chain(&position_mm).chain(std::iter::once(&rms_error_mm)) {
                    body.extend_from_slice(&v.to_le_bytes());
                }
            }
            ToolState::Missing => body.push(BX_MISSING),
            ToolState::Disabled => {
                body.push(BX_DISABLED);
                continue;
            }
        }
        body.extend_from_slice(&t.port_status.to_le_bytes());
        body.extend_from_slice(&t.frame_number.to_le_bytes());
    }
    body.extend_from_slice(&reply.system_status.to_le_bytes());
    let mut out = Vec::with_capacity(body.len() + 8);
    out.extend_from_slice(&BX_START);
    out.extend_from_slice(&(body.len() as u16).to_le_bytes());
    let header_crc = crc16(&out);
    out.extend_from_slice(&header_crc.to_le_bytes());
    out.extend_from_slice(&body);
    out.extend_from_slice(&crc16(&body).to_le_bytes());
    out
}

fn signed_fixed(s: &str, at: usize, scale: f32, what: &'static str) -> Result<f32, ParseError> {
    let bad = ParseError::Malformed { what, at };
    let (sign, digits) = match s.as_bytes().first() {
        Some(b'+') => (1.0, &s[1..]),
        Some(b'-') => (-1.0, &s[1..]),
        _ => return Err(bad),
    };
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return Err(bad);
    }
    let v: u32 = digits.parse().map_err(|_| bad)?;
    Ok(sign * v as f32 * scale)
}

fn format_signed(v: f32, width: usize, scale: f32) -> String {
    let n = (v / scale).round();
    let max = 10f32.powi(width as i32 - 1) - 1.0;
    let n = n.clamp(-max, max) as i64;
    format!("{}{:0w$}", if n < 0 { '-' } else { '+' }, n.abs(), w = width - 1)
}

/// The position after the newline that must end a TX line at `at`.
fn line_end(body: &str, at: usize) -> Result<usize, ParseError> {
    if body.as_bytes().get(at) != Some(&b'\n') {
        return Err(ParseError::Malformed {
            what: "TX line end",
            at,
        });
    }
    Ok(at + 1)
}

/// A `TX:0001` reply body (CRC already checked and removed): 2 hex of handle
/// count; per handle a line of 2 hex handle, then `MISSING`, `DISABLED` or
/// q0 qx qy qz (signed, 6 characters, ×1e-4), x y z (signed, 7 characters,
/// ×1e-2 mm) and the error (signed, 6 characters, ×1e-4 mm); then 8 hex of port
/// status and 8 hex of frame number (not after `DISABLED`), and a newline;
/// after the handles 4 hex of system status.
pub fn parse_tx(body: &str) -> Result<TrackingReply, ParseError> {
    let n: u8 = hex(field(body, 0, 2, "TX handle count")?, 0, "TX handle count")?;
    let mut at = 2usize;
    let mut tools = Vec::with_capacity(n as usize);
    for _ in 0..n {
        let handle: u8 = hex(field(body, at, 2, "TX handle")?, at, "TX handle")?;
        at += 2;
        let rest = body.get(at..).unwrap_or("");
        let state = if rest.starts_with("MISSING") {
            at += 7;
            ToolState::Missing
        } else if rest.starts_with("DISABLED") {
            at += 8;
            at = line_end(body, at)?;
            tools.push(ToolReading {
                handle,
                state: ToolState::Disabled,
                port_status: 0,
                frame_number: 0,
            });
            continue;
        } else {
            let mut q = [0f32; 4];
            for v in &mut q {
                *v = signed_fixed(field(body, at, 6, "TX quaternion")?, at, 1e-4, "TX quaternion")?;
                at += 6;
            }
            let mut p = [0f32; 3];
            for v in &mut p {
                *v = signed_fixed(field(body, at, 7, "TX position")?, at, 1e-2, "TX position")?;
                at += 7;
            }
            let e = signed_fixed(field(body, at, 6, "TX error")?, at, 1e-4, "TX error")?;
            at += 6;
            ToolState::Valid {
                q,
                position_mm: p,
                rms_error_mm: e,
            }
        };
        let port: u32 = hex(field(body, at, 8, "TX port status")?, at, "TX port status")?;
        let frame: u32 = hex(field(body, at + 8, 8, "TX frame number")?, at + 8, "TX frame number")?;
        at += 16;
        at = line_end(body, at)?;
        tools.push(ToolReading {
            handle,
            state,
            port_status: port,
            frame_number: frame,
        });
    }
    let system_status: u16 = hex(field(body, at, 4, "TX system status")?, at, "TX system status")?;
    if body.len() != at + 4 {
        return Err(ParseError::Malformed {
            what: "TX trailing text",
            at: at + 4,
        });
    }
    Ok(TrackingReply { tools, system_status })
}

/// The `TX:0001` reply body of `reply` (without CRC).
pub fn format_tx(reply: &TrackingReply) -> String {
    let mut s = format!("{:02X}", reply.tools.len());
    for t in &reply.tools {
        s.push_str(&format!("{:02X}", t.handle));
        match t.state {
            ToolState::Valid {
                q,
                position_mm,
                rms_error_mm,
            } => {
                for v in q {
                    s.push_str(&format_signed(v, 6, 1e-4));
                }
                for v in position_mm {
                    s.push_str(&format_signed(v, 7, 1e-2));
                }
                s.push_str(&format_signed(rms_error_mm, 6, 1e-4));
            }
            ToolState::Missing => s.push_str("MISSING"),
            ToolState::Disabled => {
                s.push_str("DISABLED\n");
                continue;
            }
        }
        s.push_str(&format!("{:08X}{:08X}\n", t.port_status, t.frame_number));
    }
    s.push_str(&format!("{:04X}", reply.system_status));
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The CRCs printed in NDI's documents and in DESIGN.md.
    #[test]
    fn crc_matches_published_replies() {
        assert_eq!(crc16(b"OKAY"), 0xA896);
        assert_eq!(crc16(b"RESET"), 0xBE6F);
        assert_eq!(command("INIT:"), b"INIT:E3A5\r");
        assert_eq!(check_text_reply(b"OKAYA896"), Ok("OKAY"));
        assert!(matches!(check_text_reply(b"OKAYA897"), Err(ParseError::Crc { .. })));
    }

    #[test]
    fn error_replies_carry_their_code() {
        let r = text_reply("ERROR0D");
        assert_eq!(
            check_text_reply(&r[..r.len() - 1]),
            Err(ParseError::Device { code: 0x0D })
        );
    }

    #[test]
    fn commands_parse_with_and_without_crc() {
        assert_eq!(parse_command(b"INIT:E3A5").unwrap(), ("INIT".into(), "".into()));
        let c = command("PHSR:02");
        assert_eq!(parse_command(&c[..c.len() - 1]).unwrap(), ("PHSR".into(), "02".into()));
        assert_eq!(parse_command(b"COMM 50000").unwrap(), ("COMM".into(), "50000".into()));
        assert_eq!(parse_command(b"PENA:0AD").unwrap(), ("PENA".into(), "0AD".into()));
    }

    #[test]
    fn phsr_round_trips() {
        let h = vec![
            HandleStatus {
                handle: 0x0A,
                status: 0x031,
            },
            HandleStatus {
                handle: 0x0B,
                status: 0x001,
            },
        ];
        let body = format_phsr(&h);
        assert_eq!(body, "020A0310B001");
        assert_eq!(parse_phsr(&body).unwrap(), h);
        assert!(parse_phsr("030A031").is_err());
    }

    #[test]
    fn phinf_round_trips() {
        let info = ToolInfo {
            tool_type: "0A000000".into(),
            manufacturer: "NDI".into(),
            revision: "001".into(),
            serial_number: "3A1B2C4D".into(),
            port_status: 0x31,
            device: "00000000".into(),
            system_type: '1',
            wired: true,
            port: 2,
            channel: 0,
            ..ToolInfo::default()
        };
        let body = format_phinf(&info, phinf_option::DRIVER).unwrap();
        assert_eq!(body.len(), 33 + 14);
        assert_eq!(parse_phinf(&body, phinf_option::DRIVER).unwrap(), info);
        // Every known option, in bit order.
        let all = 0x007F;
        let body = format_phinf(&info, all).unwrap();
        assert_eq!(body.len(), 33 + 8 + 20 + 2 + 2 + 14 + 2);
        let back = parse_phinf(&body, all).unwrap();
        assert_eq!(
            (back.port, back.serial_number.as_str(), back.port_status),
            (2, "3A1B2C4D", 0x31)
        );
        assert!(format_phinf(&info, 0x0100).is_none());
    }

    /// A reply typed by hand from NDI's layout, not made by `format_phinf`:
    /// tool information 33 characters (type 8, manufacturer 12, revision 3,
    /// serial number 8, port status 2), then the port location 14 (device 8,
    /// system type `1` = Aurora, wired `0`, port 2, channel 2).
    #[test]
    fn phinf_reads_ndis_layout() {
        let body = concat!(
            "0A000000",     // tool type
            "NDI         ", // manufacturer, 12
            "001",          // revision
            "3A8B1C02",     // serial number
            "31",           // port status: occupied, initialized, enabled
            "00000000",     // device
            "1",            // system type: Aurora
            "0",            // wired
            "02",           // port
            "00",           // channel
        );
        assert_eq!(body.len(), 47);
        let info = parse_phinf(&body, 0x0021).unwrap();
        assert_eq!(info.tool_type, "0A000000");
        assert_eq!(info.manufacturer, "NDI");
        assert_eq!(info.revision, "001");
        assert_eq!(info.serial_number, "3A8B1C02");
        assert_eq!(info.port_status, 0x31);
        assert_eq!(info.device, "00000000");
        assert_eq!(info.system_type, '1');
        assert!(info.wired);
        assert_eq!(info.port, 2);
        assert_eq!(info.channel, 0);
        // Option 0001 alone: 33 characters, no location.
        let basic = parse_phinf(&body[..33], 0x0001).unwrap();
        assert_eq!((basic.serial_number.as_str(), basic.port), ("3A8B1C02", 0));
        // The old 31-character reading is refused, not misread.
        assert!(parse_phinf(&body[..31 + 14], 0x0021).is_err());
        assert!(parse_phinf("UNOCCUPIED", 0x0021).is_err());
    }

    fn sample() -> TrackingReply {
        TrackingReply {
            tools: vec![
                ToolReading {
                    handle: 0x0A,
                    state: ToolState::Valid {
                        q: [0.5, -0.5, 0.5, -0.5],
                        position_mm: [12.34, -56.78, -300.0],
                        rms_error_mm: 0.1234,
                    },
                    port_status: 0x31,
                    frame_number: 123_456,
                },
                ToolReading {
                    handle: 0x0B,
                    state: ToolState::Missing,
                    port_status: 0x31,
                    frame_number: 123_456,
                },
                ToolReading {
                    handle: 0x0C,
                    state: ToolState::Disabled,
                    port_status: 0,
                    frame_number: 0,
                },
            ],
            system_status: 0,
        }
    }

    /// A BX reply written byte by byte from the layout in DESIGN.md, not by `encode_bx`.
    #[test]
    fn bx_decodes_a_hand_built_reply() {
        let mut body = vec![1u8, 0x0A, 0x01];
        for v in [1.0f32, 0.0, 0.0, 0.0, 10.0, 20.0, -30.0, 0.25] {
            body.extend_from_slice(&v.to_le_bytes());
        }
        body.extend_from_slice(&0x31u32.to_le_bytes());
        body.extend_from_slice(&7u32.to_le_bytes());
        body.extend_from_slice(&[0, 0]);
        let mut bytes = vec![0xC4, 0xA5, body.len() as u8, 0];
        let hc = crc16(&bytes);
        bytes.extend_from_slice(&hc.to_le_bytes());
        bytes.extend_from_slice(&body);
        bytes.extend_from_slice(&crc16(&body).to_le_bytes());
        let r = parse_bx(&bytes).unwrap();
        assert_eq!(r.tools.len(), 1);
        assert_eq!(r.tools[0].frame_number, 7);
        assert_eq!(
            r.tools[0].state,
            ToolState::Valid {
                q: [1.0, 0.0, 0.0, 0.0],
                position_mm: [10.0, 20.0, -30.0],
                rms_error_mm: 0.25
            }
        );
        assert_eq!(encode_bx(&r), bytes);
        let mut bad = bytes.clone();
        bad[10] ^= 1;
        assert!(matches!(parse_bx(&bad), Err(ParseError::Crc { .. })));
    }

    #[test]
    fn bx_and_tx_round_trip() {
        let r = sample();
        assert_eq!(parse_bx(&encode_bx(&r)).unwrap(), r);
        let tx = format_tx(&r);
        let back = parse_tx(&tx).unwrap();
        assert_eq!(back.tools[1], r.tools[1]);
        assert_eq!(back.tools[2], r.tools[2]);
        let ToolState::Valid {
            q,
            position_mm,
            rms_error_mm,
        } = back.tools[0].state
        else {
            panic!("valid expected");
        };
        assert!((q[0] - 0.5).abs() < 1e-4 && (q[3] + 0.5).abs() < 1e-4);
        assert!((position_mm[1] + 56.78).abs() < 1e-2 && (rms_error_mm - 0.1234).abs() < 1e-4);
    }

    /// A TX line as the API guide lays it out, typed by hand.
    #[test]
    fn tx_decodes_a_hand_typed_reply() {
        let body = "010A+05000-05000+05000-05000+001234-005678-030000+012340000003100000100\n0000";
        let r = parse_tx(body).unwrap();
        let ToolState::Valid { q, position_mm, .. } = r.tools[0].state else {
            panic!("valid expected");
        };
        assert_eq!(q, [0.5, -0.5, 0.5, -0.5]);
        assert!((position_mm[0] - 12.34).abs() < 1e-4 && (position_mm[2] + 300.0).abs() < 1e-3);
        assert_eq!(r.tools[0].port_status, 0x31);
        assert_eq!(r.tools[0].frame_number, 0x100);
    }

    proptest::proptest! {
        #[test]
        fn parsers_never_panic(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..200)) {
            let _ = parse_bx(&bytes);
            let _ = check_text_reply(&bytes);
            let _ = parse_command(&bytes);
            if let Ok(s) = std::str::from_utf8(&bytes) {
                let _ = parse_tx(s);
                let _ = parse_phsr(s);
                let _ = parse_phinf(s, phinf_option::DRIVER);
            }
        }
    }
}
