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

mod handles;
mod tracking;

pub use handles::*;
pub use tracking::*;

#[cfg(test)]
mod tests {
    use super::*;

    /// The CRCs printed in NDI's Aurora API guide (CRC-16/ARC of the reply's text).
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
        let info = parse_phinf(body, 0x0021).unwrap();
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

    /// A BX reply written byte by byte from NDI's documented layout (`tracking.rs`), not by `encode_bx`.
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
