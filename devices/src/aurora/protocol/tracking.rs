//! The tracking replies: `BX` (binary, with its header and body CRCs) and
//! `TX` (text), parsed and encoded.

use super::*;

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

impl ToolReading {
    /// A disabled tool's entry: no pose, and no port status or frame number
    /// (neither reply carries them for one).
    fn disabled(handle: u8) -> ToolReading {
        ToolReading {
            handle,
            state: ToolState::Disabled,
            port_status: 0,
            frame_number: 0,
        }
    }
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
                tools.push(ToolReading::disabled(handle));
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
            tools.push(ToolReading::disabled(handle));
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
