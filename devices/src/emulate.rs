//! Byte-level peers of the Aurora and the encoder board: they take the bytes a
//! driver sends and give the bytes the device would answer. What they report
//! (poses, counts) comes from the caller, which is the twin's plant in
//! `cannula emulate`; faults are injected by the caller on the bytes.

use crate::aurora::protocol::{self, HandleStatus, ToolInfo, TrackingReply, port_status};
use crate::board::{BoardMessage, HostMessage, MAX_MOTORS};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum AuroraState {
    Reset,
    Initialized,
    Tracking,
}

/// One emulated port.
#[derive(Debug, Clone)]
struct Port {
    handle: u8,
    info: ToolInfo,
    initialized: bool,
    enabled: bool,
}

/// The Aurora's command interpreter.
#[derive(Debug, Clone)]
pub struct AuroraPeer {
    state: AuroraState,
    ports: Vec<Port>,
    /// The baud rate `COMM` asked for.
    pub baud: u32,
    /// Commands seen, by name (for tests and logs).
    pub commands: u64,
}

/// What a tracking command needs: handles in order; the caller fills them.
pub type FrameSource<'a> = &'a mut dyn FnMut(&[u8]) -> TrackingReply;

impl AuroraPeer {
    /// A device with one tool per entry of `tools`, on handles 0x0A, 0x0B, …
    pub fn new(tools: Vec<ToolInfo>) -> AuroraPeer {
        AuroraPeer {
            state: AuroraState::Reset,
            ports: tools
                .into_iter()
                .enumerate()
                .map(|(i, info)| Port {
                    handle: 0x0A + i as u8,
                    info,
                    initialized: false,
                    enabled: false,
                })
                .collect(),
            baud: 9600,
            commands: 0,
        }
    }

    /// The handle of the tool on `port`.
    pub fn handle_of_port(&self, port: u8) -> Option<u8> {
        self.ports.iter().find(|p| p.info.port == port).map(|p| p.handle)
    }

    /// Whether `TSTART` has been seen (and no `TSTOP`/reset since).
    pub fn tracking(&self) -> bool {
        self.state == AuroraState::Tracking
    }

    /// The power-on state, as after a serial break.
    pub fn reset(&mut self) {
        let tools = self.ports.iter().map(|p| p.info.clone()).collect();
        *self = AuroraPeer::new(tools);
    }

    fn status(p: &Port) -> u16 {
        let mut s = port_status::OCCUPIED;
        if p.initialized {
            s |= port_status::INITIALIZED;
        }
        if p.enabled {
            s |= port_status::ENABLED;
        }
        s as u16
    }

    /// The reply bytes (with CRC and CR) to one command line (without its CR).
    pub fn reply(&mut self, line: &[u8], frame: FrameSource<'_>) -> Vec<u8> {
        self.commands += 1;
        let err = |code: u8| protocol::text_reply(&format!("ERROR{code:02X}"));
        let okay = || protocol::text_reply("OKAY");
        let Ok((name, args)) = protocol::parse_command(line) else {
            return err(0x01);
        };
        let handle_arg = |args: &str| u8::from_str_radix(args.get(..2).unwrap_or(""), 16).ok();
        let port_index = |ports: &[Port], args: &str| {
            let h = handle_arg(args)?;
            ports.iter().position(|p| p.handle == h)
        };
        match name.as_str() {
            "RESET" => {
                self.reset();
                protocol::text_reply("RESET")
            }
            "INIT" => {
                if self.state == AuroraState::Tracking {
                    return err(0x0C);
                }
                self.state = AuroraState::Initialized;
                okay()
            }
            "COMM" => match comm_baud(&args) {
                Some(baud) => {
                    self.baud = baud;
                    okay()
                }
                None => err(0x06),
            },
            _ if self.state == AuroraState::Reset => err(0x10),
            "PHSR" => self.phsr(&args).unwrap_or_else(|| err(0x07)),
            "PHF" => match port_index(&self.ports, &args) {
                Some(_) => okay(),
                None => err(0x08),
            },
            "PINIT" => match port_index(&self.ports, &args) {
                Some(i) => {
                    self.ports[i].initialized = true;
                    okay()
                }
                None => err(0x08),
            },
            "PHINF" => match port_index(&self.ports, &args) {
                Some(i) => self.phinf(i, &args).unwrap_or_else(|| err(0x07)),
                None => err(0x08),
            },
            "PENA" => match port_index(&self.ports, &args) {
                Some(i) if !self.ports[i].initialized => err(0x0E),
                Some(i) => {
                    self.ports[i].enabled = true;
                    okay()
                }
                None => err(0x08),
            },
            "TSTART" => {
                if self.state == AuroraState::Tracking {
                    return err(0x0C);
                }
                self.state = AuroraState::Tracking;
                okay()
            }
            "TSTOP" => {
                if self.state != AuroraState::Tracking {
                    return err(0x0C);
                }
                self.state = AuroraState::Initialized;
                okay()
            }
            "BX" | "TX" => {
                if self.state != AuroraState::Tracking {
                    return err(0x0C);
                }
                let handles: Vec<u8> = self.ports.iter().filter(|p| p.enabled).map(|p| p.handle).collect();
                let reply = frame(&handles);
                if name == "BX" {
                    protocol::encode_bx(&reply)
                } else {
                    protocol::text_reply(&protocol::format_tx(&reply))
                }
            }
            _ => err(0x01),
        }
    }
}

impl AuroraPeer {
    /// `PHSR`'s reply: the handles of the asked status; `None` for an
    /// option the device does not have.
    fn phsr(&self, args: &str) -> Option<Vec<u8>> {
        let option = u8::from_str_radix(args.get(..2).unwrap_or("00"), 16).unwrap_or(0xFF);
        if option > 0x04 {
            return None;
        }
        let list: Vec<HandleStatus> = self
            .ports
            .iter()
            .filter(|p| match option {
                0x00 => true,
                0x02 => !p.initialized,
                0x03 => p.initialized && !p.enabled,
                0x04 => p.enabled,
                _ => false,
            })
            .map(|p| HandleStatus {
                handle: p.handle,
                status: Self::status(p),
            })
            .collect();
        Some(protocol::text_reply(&protocol::format_phsr(&list)))
    }

    /// `PHINF`'s reply for port `i`; `None` for a bad reply option.
    fn phinf(&self, i: usize, args: &str) -> Option<Vec<u8>> {
        // `PHINF:hh` alone asks for option 0001, as on the device.
        let options = match args.get(2..).filter(|o| !o.is_empty()) {
            None => protocol::phinf_option::BASIC,
            Some(o) if o.len() == 4 => u16::from_str_radix(o, 16).ok()?,
            Some(_) => return None,
        };
        let mut info = self.ports[i].info.clone();
        info.port_status = u32::from(Self::status(&self.ports[i]));
        protocol::format_phinf(&info, options).map(|body| protocol::text_reply(&body))
    }
}

/// The baud rate of `COMM`'s first argument character, as NDI lists them.
/// Written apart from the driver's [`crate::aurora::comm_code`] on purpose:
/// an emulator that shared the driver's table would share its mistakes.
fn comm_baud(args: &str) -> Option<u32> {
    Some(match args.chars().next()? {
        '0' => 9600,
        '1' => 14_400,
        '2' => 19_200,
        '3' => 38_400,
        '4' => 57_600,
        '5' => 115_200,
        '6' => 921_600,
        '7' => 1_228_739,
        'A' => 230_400,
        _ => return None,
    })
}

/// The encoder board's line interpreter.
#[derive(Debug, Clone)]
pub struct BoardPeer {
    pub name: String,
    pub motors: usize,
    pub rate_hz: u32,
    pub streaming: bool,
}

/// What one host line asks of the board.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct BoardAction {
    /// Bytes to send back.
    pub reply: Vec<u8>,
    /// New setpoints, counts per motor.
    pub setpoints: Option<Vec<i64>>,
}

impl BoardPeer {
    pub fn new(motors: usize) -> BoardPeer {
        BoardPeer {
            name: "cannula-emulated-board".to_owned(),
            motors: motors.min(MAX_MOTORS),
            rate_hz: 100,
            streaming: false,
        }
    }

    pub fn handle(&mut self, line: &[u8]) -> BoardAction {
        let reply = |m: BoardMessage| m.to_line();
        match HostMessage::parse(line) {
            Err(e) => BoardAction {
                reply: reply(BoardMessage::Err(e.to_string())),
                setpoints: None,
            },
            Ok(HostMessage::Hello) => BoardAction {
                reply: reply(BoardMessage::Id {
                    name: self.name.clone(),
                    version: crate::board::PROTOCOL_VERSION,
                    motors: self.motors,
                }),
                setpoints: None,
            },
            Ok(HostMessage::Rate(hz)) if (1..=1000).contains(&hz) => {
                self.rate_hz = hz;
                BoardAction {
                    reply: reply(BoardMessage::Ok("RATE".into())),
                    setpoints: None,
                }
            }
            Ok(HostMessage::Rate(hz)) => BoardAction {
                reply: reply(BoardMessage::Err(format!("rate {hz} Hz outside 1-1000"))),
                setpoints: None,
            },
            Ok(HostMessage::Start) => {
                self.streaming = true;
                BoardAction {
                    reply: reply(BoardMessage::Ok("START".into())),
                    setpoints: None,
                }
            }
            Ok(HostMessage::Stop) => {
                self.streaming = false;
                BoardAction {
                    reply: reply(BoardMessage::Ok("STOP".into())),
                    setpoints: None,
                }
            }
            Ok(HostMessage::Set { seq, counts }) if counts.len() != self.motors => BoardAction {
                reply: reply(BoardMessage::Nak {
                    seq,
                    reason: format!("{} setpoints for {} motors", counts.len(), self.motors),
                }),
                setpoints: None,
            },
            Ok(HostMessage::Set { seq, counts }) => BoardAction {
                reply: reply(BoardMessage::Ack(seq)),
                setpoints: Some(counts),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::aurora::protocol::{ToolReading, ToolState};

    fn tool(port: u8) -> ToolInfo {
        ToolInfo {
            tool_type: "0A000000".into(),
            manufacturer: "NDI".into(),
            revision: "001".into(),
            serial_number: format!("3A1B2C{port:02X}"),
            port,
            channel: 0,
            system_type: '1',
            wired: true,
            ..ToolInfo::default()
        }
    }

    fn body(reply: &[u8]) -> String {
        protocol::check_text_reply(&reply[..reply.len() - 1])
            .map(str::to_owned)
            .unwrap_or_else(|e| format!("{e}"))
    }

    #[test]
    fn aurora_peer_runs_the_sequence() {
        let mut peer = AuroraPeer::new(vec![tool(1), tool(2)]);
        let mut frame = |handles: &[u8]| TrackingReply {
            tools: handles
                .iter()
                .map(|&h| ToolReading {
                    handle: h,
                    state: ToolState::Missing,
                    port_status: 0x31,
                    frame_number: 5,
                })
                .collect(),
            system_status: 0,
        };
        let mut send = |peer: &mut AuroraPeer, cmd: &str| {
            let c = protocol::command(cmd);
            peer.reply(&c[..c.len() - 1], &mut frame)
        };
        assert!(body(&send(&mut peer, "PHSR:00")).contains("ERROR10"));
        assert_eq!(body(&send(&mut peer, "INIT:")), "OKAY");
        assert_eq!(body(&send(&mut peer, "PHSR:02")), "020A0010B001");
        assert_eq!(body(&send(&mut peer, "PINIT:0A")), "OKAY");
        assert!(body(&send(&mut peer, "PENA:0BD")).contains("ERROR0E"));
        assert_eq!(body(&send(&mut peer, "PENA:0AD")), "OKAY");
        assert_eq!(body(&send(&mut peer, "PHSR:04")), "010A031");
        assert!(body(&send(&mut peer, "BX:0001")).contains("ERROR0C"));
        assert_eq!(body(&send(&mut peer, "TSTART:")), "OKAY");
        let bx = send(&mut peer, "BX:0001");
        let r = protocol::parse_bx(&bx).unwrap();
        assert_eq!(r.tools.len(), 1);
        assert_eq!(r.tools[0].handle, 0x0A);
    }

    #[test]
    fn board_peer_acks_and_refuses() {
        let mut b = BoardPeer::new(3);
        let a = b.handle(
            &HostMessage::Set {
                seq: 1,
                counts: vec![1, 2, 3],
            }
            .to_line(),
        );
        assert_eq!(BoardMessage::parse(&a.reply), Ok(BoardMessage::Ack(1)));
        assert_eq!(a.setpoints, Some(vec![1, 2, 3]));
        let a = b.handle(
            &HostMessage::Set {
                seq: 2,
                counts: vec![1],
            }
            .to_line(),
        );
        assert!(matches!(
            BoardMessage::parse(&a.reply),
            Ok(BoardMessage::Nak { seq: 2, .. })
        ));
        let a = b.handle(b"garbage\n");
        assert!(matches!(BoardMessage::parse(&a.reply), Ok(BoardMessage::Err(_))));
    }
}
