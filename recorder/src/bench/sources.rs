//! Where a bench recording's inputs come from, by URL: the tracker
//! (`twin` or `aurora:PATH?...`), the encoders (`twin`, `serial:PATH?baud=`,
//! `tcp:HOST:PORT`), and JSON joint commands over UDP.

use std::net::UdpSocket;
use std::sync::mpsc;
use std::time::Duration;

use cannula_devices::aurora::AuroraConfig;
use cannula_devices::board::BoardAddress;
use cannula_schema::joint_name;

use super::{EncoderSource, TrackerSource};

/// Each UDP datagram line: joint commands, or why it was refused.
pub(super) type UdpCommands = mpsc::Receiver<Result<Vec<(String, f64)>, String>>;

/// Parses one UDP JSON command: an object of joint name → value (SI), or
/// `{"joints": {...}}`. Names are `arm{j}/{joint}`, or a bare joint name of the
/// recorded arm.
pub fn parse_udp_command(text: &str, arm: usize) -> Result<Vec<(String, f64)>, String> {
    let v: serde_json::Value = serde_json::from_str(text).map_err(|e| format!("not JSON: {e}"))?;
    let obj = v
        .get("joints")
        .unwrap_or(&v)
        .as_object()
        .ok_or_else(|| "expected an object of joint name → value".to_owned())?;
    let mut out = Vec::new();
    for (k, val) in obj {
        if k == "t" || k == "stamp" {
            continue;
        }
        let x = val.as_f64().ok_or_else(|| format!("`{k}`: not a number"))?;
        let name = if k.contains('/') { k.clone() } else { joint_name(arm, k) };
        out.push((name, x));
    }
    Ok(out)
}

/// Listens for JSON command lines on `addr`; every 200 ms without one, an
/// empty command checks that the recorder is still listening.
pub(super) fn spawn_udp(addr: &str, arm: usize) -> Result<UdpCommands, String> {
    let socket = UdpSocket::bind(addr).map_err(|e| format!("udp:{addr}: cannot listen: {e}"))?;
    socket
        .set_read_timeout(Some(Duration::from_millis(200)))
        .map_err(|e| e.to_string())?;
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut buf = vec![0u8; 65_536];
        loop {
            match socket.recv(&mut buf) {
                Ok(n) => {
                    let text = String::from_utf8_lossy(&buf[..n]);
                    for line in text.lines().filter(|l| !l.trim().is_empty()) {
                        if tx.send(parse_udp_command(line, arm)).is_err() {
                            return;
                        }
                    }
                }
                Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {
                    // Checks that the recorder is still listening.
                    if tx.send(Ok(Vec::new())).is_err() {
                        return;
                    }
                }
                Err(_) => return,
            }
        }
    });
    Ok(rx)
}

fn split_query(s: &str) -> (&str, Vec<(&str, &str)>) {
    match s.split_once('?') {
        Some((base, q)) => (
            base,
            q.split('&')
                .filter(|kv| !kv.is_empty())
                .map(|kv| kv.split_once('=').unwrap_or((kv, "")))
                .collect(),
        ),
        None => (s, Vec::new()),
    }
}

/// `twin`, or `aurora:/dev/ttyUSB0[?baud=115200&reference=port:1&tip=serial:3A1B2C4D&mode=bx|tx]`.
pub fn parse_tracker_url(url: &str) -> Result<TrackerSource, String> {
    if url == "twin" {
        return Ok(TrackerSource::Twin);
    }
    let Some(rest) = url.strip_prefix("aurora:") else {
        return Err(format!(
            "--tracker `{url}`: expected twin or aurora:/dev/PORT[?baud=N&reference=port:N&tip=port:N&mode=bx|tx]"
        ));
    };
    let (path, query) = split_query(rest);
    if path.is_empty() {
        return Err(format!("--tracker `{url}`: no serial device after aurora:"));
    }
    let mut c = AuroraConfig {
        path: path.to_owned(),
        ..Default::default()
    };
    for (k, v) in query {
        match k {
            "baud" => {
                c.baud = v
                    .parse()
                    .map_err(|_| format!("--tracker `{url}`: baud `{v}` is not a number"))?;
                if cannula_devices::aurora::comm_code(c.baud).is_none() {
                    return Err(format!(
                        "--tracker `{url}`: the Aurora has no {} baud setting (9600, 14400, 19200, 38400, 57600, 115200, 230400, 921600)",
                        c.baud
                    ));
                }
            }
            "reference" => c.reference = v.parse().map_err(|e| format!("--tracker reference: {e}"))?,
            "tip" => c.tip = v.parse().map_err(|e| format!("--tracker tip: {e}"))?,
            "mode" => {
                c.text_mode = match v {
                    "bx" => false,
                    "tx" => true,
                    _ => return Err(format!("--tracker `{url}`: mode is bx or tx")),
                }
            }
            _ => {
                return Err(format!(
                    "--tracker `{url}`: unknown option `{k}` (baud, reference, tip, mode)"
                ));
            }
        }
    }
    if c.reference == c.tip {
        return Err(format!(
            "--tracker `{url}`: the reference and the tip are the same tool ({})",
            c.tip
        ));
    }
    Ok(TrackerSource::Aurora(c))
}

/// `twin`, `serial:/dev/ttyACM0[?baud=115200]` or `tcp:HOST:PORT`.
pub fn parse_encoder_url(url: &str) -> Result<EncoderSource, String> {
    if url == "twin" {
        return Ok(EncoderSource::Twin);
    }
    if let Some(addr) = url.strip_prefix("tcp:") {
        if addr.rsplit_once(':').is_none_or(|(_, p)| p.parse::<u16>().is_err()) {
            return Err(format!("--encoders `{url}`: expected tcp:HOST:PORT"));
        }
        return Ok(EncoderSource::Board(BoardAddress::Tcp(addr.to_owned())));
    }
    if let Some(rest) = url.strip_prefix("serial:") {
        let (path, query) = split_query(rest);
        let mut baud = 115_200;
        for (k, v) in query {
            match k {
                "baud" => {
                    baud = v
                        .parse()
                        .map_err(|_| format!("--encoders `{url}`: baud `{v}` is not a number"))?
                }
                _ => return Err(format!("--encoders `{url}`: unknown option `{k}` (baud)")),
            }
        }
        if path.is_empty() {
            return Err(format!("--encoders `{url}`: no serial device after serial:"));
        }
        return Ok(EncoderSource::Board(BoardAddress::Serial {
            path: path.to_owned(),
            baud,
        }));
    }
    Err(format!(
        "--encoders `{url}`: expected twin, serial:/dev/PORT[?baud=N] or tcp:HOST:PORT"
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn source_urls_parse() {
        let TrackerSource::Aurora(c) =
            parse_tracker_url("aurora:/dev/ttyUSB0?baud=230400&tip=serial:3a1b&mode=tx").unwrap()
        else {
            panic!("aurora expected");
        };
        assert_eq!((c.path.as_str(), c.baud, c.text_mode), ("/dev/ttyUSB0", 230_400, true));
        assert!(
            parse_tracker_url("aurora:/dev/x?baud=12345")
                .unwrap_err()
                .contains("baud")
        );
        assert!(
            parse_tracker_url("aurora:/dev/x?reference=port:2")
                .unwrap_err()
                .contains("same tool")
        );
        assert!(matches!(parse_tracker_url("twin"), Ok(TrackerSource::Twin)));
        assert!(matches!(
            parse_encoder_url("serial:/dev/ttyACM0?baud=115200"),
            Ok(EncoderSource::Board(BoardAddress::Serial { baud: 115_200, .. }))
        ));
        assert!(parse_encoder_url("tcp:127.0.0.1").is_err());
        assert!(parse_encoder_url("usb:1").is_err());
    }

    #[test]
    fn udp_commands_parse() {
        let c = parse_udp_command(r#"{"distal": 0.5, "arm2/rotation": 1}"#, 1).unwrap();
        assert_eq!(c, vec![("arm2/rotation".into(), 1.0), ("arm1/distal".into(), 0.5)]);
        let c = parse_udp_command(r#"{"t": 3, "joints": {"insertion": 0.01}}"#, 3).unwrap();
        assert_eq!(c, vec![("arm3/insertion".into(), 0.01)]);
        assert!(parse_udp_command("[1,2]", 1).is_err());
        assert!(parse_udp_command(r#"{"distal": "x"}"#, 1).is_err());
    }
}
