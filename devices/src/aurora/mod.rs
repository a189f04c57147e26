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

mod driver;
pub mod protocol;

pub use driver::{Aurora, select_tool};

use std::time::Duration;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use protocol::{ParseError, ToolState};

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

#[cfg(test)]
mod tests {
    use super::driver::describe_tools;
    use super::protocol::ToolInfo;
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
