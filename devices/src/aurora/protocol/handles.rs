//! The port-handle replies: `PHSR` (which handles there are, and their
//! status) and `PHINF` (what is plugged into one, by the reply options asked).

use super::*;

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
