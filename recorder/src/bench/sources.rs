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

/// What the UDP thread hands on, in order.
pub(super) type UdpCommands = mpsc::Receiver<UdpMsg>;

/// One UDP command: joint values, or a tip position to reach by IK.
#[derive(Debug, Clone, PartialEq)]
pub enum UdpCommand {
    /// Joint name (`arm{j}/{joint}`) → value, SI.
    Joints(Vec<(String, f64)>),
    /// `{"tip_mm": [x, y, z]}`: the recorded arm's tip, base frame, mm.
    TipMm([f64; 3]),
}

/// Parses one UDP JSON command: an object of joint name → value (SI), or
/// `{"joints": {...}}`, or `{"tip_mm": [x, y, z]}`. Names are `arm{j}/{joint}`,
/// or a bare joint name of the recorded arm; `t`, `stamp` and `seq` are not joints.
pub fn parse_udp_command(text: &str, arm: usize) -> Result<UdpCommand, String> {
    let v: serde_json::Value = serde_json::from_str(text).map_err(|e| format!("not JSON: {e}"))?;
    if let Some(tip) = v.get("tip_mm") {
        let p: Vec<f64> = tip
            .as_array()
            .map(|a| a.iter().filter_map(serde_json::Value::as_f64).collect())
            .unwrap_or_default();
        return match p.as_slice() {
            &[x, y, z] if p.iter().all(|v| v.is_finite()) => Ok(UdpCommand::TipMm([x, y, z])),
            _ => Err(format!("tip_mm: expected [x, y, z] in mm, got {tip}")),
        };
    }
    let obj = v
        .get("joints")
        .unwrap_or(&v)
        .as_object()
        .ok_or_else(|| "expected an object of joint name → value, or {\"tip_mm\": [x, y, z]}".to_owned())?;
    let mut out = Vec::new();
    for (k, val) in obj {
        if k == "t" || k == "stamp" || k == "seq" {
            continue;
        }
        let x = val.as_f64().ok_or_else(|| format!("`{k}`: not a number"))?;
        let name = if k.contains('/') { k.clone() } else { joint_name(arm, k) };
        out.push((name, x));
    }
    Ok(UdpCommand::Joints(out))
}

/// Turns UDP commands into joint commands: a tip position through IK of
/// `arm`, from the joints it last solved (home at first), so that the arm
/// moves as little as it can. Out of reach, the command is refused with the
/// nearest point.
struct TipSolver<'a> {
    arm: &'a cannula_model::Arm,
    solver: Option<cannula_model::ik::IkSolver<'a>>,
    from: Vec<f64>,
}

impl<'a> TipSolver<'a> {
    fn new(arm: &'a cannula_model::Arm) -> TipSolver<'a> {
        let solver = cannula_model::ik::IkSolver::new(arm, cannula_model::ik::IkOptions::default()).ok();
        let from = solver.as_ref().map(|s| s.home()).unwrap_or_default();
        TipSolver { arm, solver, from }
    }

    fn joints(&mut self, command: UdpCommand) -> Result<Vec<(String, f64)>, String> {
        let p = match command {
            UdpCommand::Joints(j) => return Ok(j),
            UdpCommand::TipMm(p) => p,
        };
        let solver = self
            .solver
            .as_ref()
            .ok_or_else(|| format!("tip_mm: arm {} has no joints to solve for", self.arm.index))?;
        let target = nalgebra::Vector3::new(p[0], p[1], p[2]) * 1e-3;
        let s = solver
            .solve(target, Some(&self.from))
            .map_err(|e| format!("tip_mm: {e}"))?;
        if !s.reached {
            let n = s.position_m * 1e3;
            return Err(format!(
                "tip_mm [{}, {}, {}]: out of reach of arm {}; the nearest point found, ({:.3}, {:.3}, {:.3}) mm, is {:.3} mm away",
                p[0],
                p[1],
                p[2],
                self.arm.index,
                n.x,
                n.y,
                n.z,
                s.residual_m * 1e3
            ));
        }
        self.from = s.q.clone();
        Ok(self
            .arm
            .joints
            .iter()
            .zip(s.q)
            .map(|(j, v)| (joint_name(self.arm.index, &j.name), v))
            .collect())
    }
}

/// What the UDP thread hands the recording loop.
pub(super) enum UdpMsg {
    /// A datagram taken: its joint commands (empty for a keyed keep-alive),
    /// or why they were refused.
    Command(Result<Vec<(String, f64)>, String>),
    /// Datagrams dropped since the last report (at most one a second):
    /// how many, and what and from whom.
    Dropped { count: u64, text: String },
    /// Nothing came for 200 ms; the thread is still listening.
    Alive,
}

/// Dropped datagrams, reported at most once a second.
struct Drops {
    pending: u64,
    from: std::collections::BTreeMap<String, u64>,
    why: std::collections::BTreeMap<&'static str, u64>,
    last_report: Option<std::time::Instant>,
}

impl Drops {
    fn add(&mut self, from: std::net::SocketAddr, why: super::keyed::Drop) {
        self.pending += 1;
        *self.from.entry(from.to_string()).or_default() += 1;
        *self.why.entry(why.reason()).or_default() += 1;
    }

    /// The report due now, if a second has passed since the last one.
    fn due(&mut self) -> Option<UdpMsg> {
        if self.pending == 0 || self.last_report.is_some_and(|t| t.elapsed() < Duration::from_secs(1)) {
            return None;
        }
        self.last_report = Some(std::time::Instant::now());
        fn list<K: std::fmt::Display>(m: &std::collections::BTreeMap<K, u64>) -> String {
            m.iter()
                .map(|(k, n)| format!("{k} ×{n}"))
                .collect::<Vec<_>>()
                .join(", ")
        }
        let text = format!(
            "{} datagrams dropped, never sent to a joint ({}); from {}",
            self.pending,
            list(&self.why),
            list(&self.from)
        );
        let count = std::mem::take(&mut self.pending);
        self.from.clear();
        self.why.clear();
        Some(UdpMsg::Dropped { count, text })
    }
}

/// Listens for JSON command lines on `source`; every 200 ms without one, an
/// [`UdpMsg::Alive`] checks that the recorder is still listening. A keyed
/// stream takes only signed datagrams with a rising `seq` ([`super::keyed`]).
/// Says on stderr where it listens (the port bound, for port 0).
pub(super) fn spawn_udp(source: &super::keyed::UdpSource, arm: &cannula_model::Arm) -> Result<UdpCommands, String> {
    let arm = arm.clone();
    let addr = &source.addr;
    let socket = UdpSocket::bind(addr).map_err(|e| format!("udp:{addr}: cannot listen: {e}"))?;
    socket
        .set_read_timeout(Some(Duration::from_millis(200)))
        .map_err(|e| e.to_string())?;
    let bound = socket.local_addr().map_err(|e| format!("udp:{addr}: {e}"))?;
    eprintln!(
        "listening for commands on udp:{bound}{}",
        match &source.key {
            Some(k) => format!(" (keyed: {})", k.path.display()),
            None => " (loopback, no key)".to_owned(),
        }
    );
    let key = source.key.clone();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut tips = TipSolver::new(&arm);
        let mut buf = vec![0u8; 65_536];
        let mut last_seq: Option<i64> = None;
        let mut drops = Drops {
            pending: 0,
            from: Default::default(),
            why: Default::default(),
            last_report: None,
        };
        // Reused: a flood of datagrams allocates nothing per datagram.
        let mut out: Vec<UdpMsg> = Vec::new();
        loop {
            let got = socket.recv_from(&mut buf);
            match got {
                Ok((n, from)) => match &key {
                    Some(key) => match key.verify(&buf[..n]) {
                        Ok((_, seq)) if last_seq.is_some_and(|l| seq <= l) => {
                            drops.add(from, super::keyed::Drop::Replayed)
                        }
                        Ok((json, seq)) => {
                            last_seq = Some(seq);
                            let command = parse_udp_command(json, arm.index).and_then(|c| tips.joints(c));
                            out.push(UdpMsg::Command(command));
                        }
                        Err(why) => drops.add(from, why),
                    },
                    None => {
                        let text = String::from_utf8_lossy(&buf[..n]);
                        for line in text.lines().filter(|l| !l.trim().is_empty()) {
                            let command = parse_udp_command(line, arm.index).and_then(|c| tips.joints(c));
                            out.push(UdpMsg::Command(command));
                        }
                    }
                },
                Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {
                    out.push(UdpMsg::Alive);
                }
                Err(_) => return,
            }
            out.extend(drops.due());
            for m in out.drain(..) {
                if tx.send(m).is_err() {
                    return;
                }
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

/// A `--tracker` or `--encoders` URL that says no device this recorder
/// knows: the URL, and what is wrong with it. The command line names the flag.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{url}`: {reason}")]
pub struct SourceUrlError {
    pub url: String,
    pub reason: String,
}

impl SourceUrlError {
    fn new(url: &str, reason: impl Into<String>) -> SourceUrlError {
        SourceUrlError {
            url: url.to_owned(),
            reason: reason.into(),
        }
    }
}

/// `twin`, or `aurora:/dev/ttyUSB0[?baud=115200&reference=port:1&tip=serial:3A1B2C4D&mode=bx|tx]`.
pub fn parse_tracker_url(url: &str) -> Result<TrackerSource, SourceUrlError> {
    let bad = |reason: String| SourceUrlError::new(url, reason);
    if url == "twin" {
        return Ok(TrackerSource::Twin);
    }
    let Some(rest) = url.strip_prefix("aurora:") else {
        return Err(bad(
            "expected twin or aurora:/dev/PORT[?baud=N&reference=port:N&tip=port:N&mode=bx|tx]".into(),
        ));
    };
    let (path, query) = split_query(rest);
    if path.is_empty() {
        return Err(bad("no serial device after aurora:".into()));
    }
    let mut c = AuroraConfig {
        path: path.to_owned(),
        ..Default::default()
    };
    for (k, v) in query {
        match k {
            "baud" => {
                c.baud = v.parse().map_err(|_| bad(format!("baud `{v}` is not a number")))?;
                if cannula_devices::aurora::comm_code(c.baud).is_none() {
                    return Err(bad(format!(
                        "the Aurora has no {} baud setting (9600, 14400, 19200, 38400, 57600, 115200, 230400, 921600)",
                        c.baud
                    )));
                }
            }
            "reference" => c.reference = v.parse().map_err(|e| bad(format!("reference: {e}")))?,
            "tip" => c.tip = v.parse().map_err(|e| bad(format!("tip: {e}")))?,
            "mode" => {
                c.text_mode = match v {
                    "bx" => false,
                    "tx" => true,
                    _ => return Err(bad("mode is bx or tx".into())),
                }
            }
            _ => return Err(bad(format!("unknown option `{k}` (baud, reference, tip, mode)"))),
        }
    }
    if c.reference == c.tip {
        return Err(bad(format!("the reference and the tip are the same tool ({})", c.tip)));
    }
    Ok(TrackerSource::Aurora(c))
}

/// `twin`, `serial:/dev/ttyACM0[?baud=115200]` or `tcp:HOST:PORT`.
pub fn parse_encoder_url(url: &str) -> Result<EncoderSource, SourceUrlError> {
    let bad = |reason: String| SourceUrlError::new(url, reason);
    if url == "twin" {
        return Ok(EncoderSource::Twin);
    }
    if let Some(addr) = url.strip_prefix("tcp:") {
        if addr.rsplit_once(':').is_none_or(|(_, p)| p.parse::<u16>().is_err()) {
            return Err(bad("expected tcp:HOST:PORT".into()));
        }
        return Ok(EncoderSource::Board(BoardAddress::Tcp(addr.to_owned())));
    }
    if let Some(rest) = url.strip_prefix("serial:") {
        let (path, query) = split_query(rest);
        let mut baud = 115_200;
        for (k, v) in query {
            match k {
                "baud" => baud = v.parse().map_err(|_| bad(format!("baud `{v}` is not a number")))?,
                _ => return Err(bad(format!("unknown option `{k}` (baud)"))),
            }
        }
        if path.is_empty() {
            return Err(bad("no serial device after serial:".into()));
        }
        return Ok(EncoderSource::Board(BoardAddress::Serial {
            path: path.to_owned(),
            baud,
        }));
    }
    Err(bad("expected twin, serial:/dev/PORT[?baud=N] or tcp:HOST:PORT".into()))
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
        let e = parse_tracker_url("aurora:/dev/x?baud=12345").unwrap_err();
        assert_eq!(e.url, "aurora:/dev/x?baud=12345");
        assert!(e.reason.contains("no 12345 baud"), "{e}");
        assert!(
            !e.to_string().contains("--"),
            "the flag is the command line's to add: {e}"
        );
        let e = parse_tracker_url("aurora:/dev/x?reference=port:2").unwrap_err();
        assert!(e.reason.contains("same tool"), "{e}");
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
        assert_eq!(
            c,
            UdpCommand::Joints(vec![("arm2/rotation".into(), 1.0), ("arm1/distal".into(), 0.5)])
        );
        let c = parse_udp_command(r#"{"t": 3, "joints": {"insertion": 0.01}}"#, 3).unwrap();
        assert_eq!(c, UdpCommand::Joints(vec![("arm3/insertion".into(), 0.01)]));
        assert!(parse_udp_command("[1,2]", 1).is_err());
        assert!(parse_udp_command(r#"{"distal": "x"}"#, 1).is_err());
        assert_eq!(
            parse_udp_command(r#"{"tip_mm": [1, 2, 360.5]}"#, 1).unwrap(),
            UdpCommand::TipMm([1.0, 2.0, 360.5])
        );
        for bad in [
            r#"{"tip_mm": [1, 2]}"#,
            r#"{"tip_mm": "x"}"#,
            r#"{"tip_mm": [1, 2, null]}"#,
        ] {
            assert!(parse_udp_command(bad, 1).unwrap_err().contains("tip_mm"), "{bad}");
        }
    }

    #[test]
    fn a_tip_command_becomes_joints_whose_fk_is_the_tip() {
        let robot = cannula_model::Robot::three_arm_tool();
        let arm = &robot.arms[1];
        let mut tips = TipSolver::new(arm);
        let q = [0.012, 0.7, 0.2, -0.4];
        let p = arm.kinematics().tip_pose(&q).translation.vector * 1e3;
        let joints = tips.joints(UdpCommand::TipMm([p.x, p.y, p.z])).unwrap();
        let names: Vec<&str> = joints.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(
            names,
            ["arm2/insertion", "arm2/rotation", "arm2/proximal", "arm2/distal"]
        );
        let solved: Vec<f64> = joints.iter().map(|(_, v)| *v).collect();
        let reached = arm.kinematics().tip_pose(&solved).translation.vector * 1e3;
        assert!((reached - p).norm() < 1e-6, "{reached} vs {p}");
        let far = tips.joints(UdpCommand::TipMm([0.0, 0.0, 900.0])).unwrap_err();
        assert!(far.contains("out of reach") && far.contains("mm away"), "{far}");
    }
}
