//! Recording a bench on the wall clock: an NDI Aurora, the encoder board and
//! a command source, each falling back to the twin when not given.
//!
//! ```text
//!  commands (protocol | CSV | UDP JSON) ──limits gate──▶ JointCodec ──SET──▶ board thread ──▶ board
//!        │ refused: /cannula/events                                             │ ENC lines
//!        ▼                                                                      ▼
//!  /cannula/joints/commanded            /cannula/motors/encoders, /cannula/joints/measured
//!  Aurora thread ──frames──▶ /tracker/frames, /tracker/tip_in_reference
//!  a device that goes away: gap_start … gap_end on /cannula/events, reconnect, go on
//! ```
//!
//! Its parts: [`sources`] (devices and commands by URL), [`devices`] (a
//! thread per device and the wait for them), [`gate`] (the limits gate) and
//! [`recording`] (the loop); what it writes goes through `output::Out`, as
//! the twin's loop does.
//!
//! Everything is stamped on one clock: `start_time_ns` plus the host's
//! monotonic time since the start. Board time and Aurora frame numbers are
//! mapped onto it ([`BoardClock`], [`FrameClock`]).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use cannula_devices::aurora::AuroraConfig;
use cannula_devices::board::BoardAddress;
use cannula_model::Robot;
use cannula_schema::{LogMetadata, LogWriter};

use crate::RecordError;
use crate::output::{Gap, Out};
use crate::protocol::Protocol;
use crate::twin::TwinConfig;

pub mod devices;
mod gate;
pub mod keyed;
mod recording;
pub mod sources;

pub use devices::{CONNECT_TIMEOUT, WAIT_REPORT_EVERY};
pub use sources::{SourceUrlError, UdpCommand, parse_encoder_url, parse_tracker_url, parse_udp_command};

/// Where tracker frames come from.
#[derive(Debug, Clone)]
pub enum TrackerSource {
    Twin,
    Aurora(AuroraConfig),
}

/// Where encoder counts come from (and setpoints go).
#[derive(Debug, Clone)]
pub enum EncoderSource {
    Twin,
    Board(BoardAddress),
}

/// Where joint commands come from.
#[derive(Debug, Clone)]
pub enum CommandSource {
    /// A built-in or file protocol, or a CSV of timed commands.
    Protocol(Protocol),
    /// JSON lines over UDP, `{"arm1/distal": 0.5, ...}` (SI), the latest value
    /// held; keyed ([`keyed`]) or on loopback only.
    Udp(keyed::UdpSource),
}

/// What to record on the bench.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    pub tracker: TrackerSource,
    pub encoders: EncoderSource,
    pub commands: CommandSource,
    /// The tracked arm (and the protocol's arm).
    pub arm: usize,
    pub seed: u64,
    pub start_time_ns: i64,
    /// Seconds to record; default the protocol's length (UDP: until stopped).
    pub duration_s: Option<f64>,
    pub out: PathBuf,
    pub overwrite: bool,
    pub twin: TwinConfig,
    /// How the recording was asked for, for the metadata.
    pub source_text: String,
    /// Samples for a live view.
    pub tap: Option<std::sync::mpsc::SyncSender<crate::LiveSample>>,
    /// Pre-compensate a protocol's commands for this calibrated model of the
    /// arm (as the twin recording does); the protocol's joints are then
    /// logged as the desired ones.
    pub compensation: Option<cannula_model::calibration::CalibratedArm>,
    /// Let the speed limiter slew a protocol or CSV that asks a joint to move
    /// faster than the robot file allows, instead of refusing it at load.
    pub allow_slew: bool,
}

/// What a bench recording wrote, and what it lost.
#[derive(Debug, Clone, Default)]
pub struct BenchSummary {
    pub messages: BTreeMap<String, u64>,
    pub recorded_s: f64,
    pub interrupted: bool,
    pub gaps: Vec<Gap>,
    pub refused_commands: u64,
    /// Commands slewed to their joints' maximum speeds (noted on `/cannula/events`).
    pub slewed: u64,
    /// Datagrams of a UDP stream dropped (bad or missing MAC, `seq` not rising).
    pub dropped_datagrams: u64,
    /// Aurora replies dropped for a bad CRC or bad bytes; board lines that did not parse.
    pub bad_replies: u64,
    pub tracker_frames: u64,
    pub frames_without_tip: u64,
    pub warnings: Vec<String>,
}

impl BenchSummary {
    /// What was lost, for the exit-3 message; `None` when nothing was.
    pub fn losses(&self) -> Option<String> {
        let mut parts = Vec::new();
        for g in &self.gaps {
            parts.push(match g.end_s {
                Some(e) => format!(
                    "{} gap {:.2}–{:.2} s ({:.2} s: {})",
                    g.source,
                    g.start_s,
                    e,
                    e - g.start_s,
                    g.reason
                ),
                None => format!("{} gap from {:.2} s to the end ({})", g.source, g.start_s, g.reason),
            });
        }
        if self.refused_commands > 0 {
            parts.push(format!(
                "{} commands refused (outside the joint limits, unknown joints, malformed, or tips out of reach; see /cannula/events)",
                self.refused_commands
            ));
        }
        if self.dropped_datagrams > 0 {
            parts.push(format!(
                "{} UDP datagrams dropped (wrong or missing hmac, or a replayed seq; see /cannula/events)",
                self.dropped_datagrams
            ));
        }
        if self.bad_replies > 0 {
            parts.push(format!(
                "{} device replies dropped (bad CRC or bytes)",
                self.bad_replies
            ));
        }
        (!parts.is_empty()).then(|| parts.join("; "))
    }
}

/// Records the bench into `options.out`. The file is closed whatever
/// happens, so what was recorded stays readable.
pub fn record_bench(
    robot: &Robot,
    options: &BenchOptions,
    stop: &'static AtomicBool,
    mut progress: impl FnMut(f64, Option<f64>),
) -> Result<BenchSummary, RecordError> {
    if let CommandSource::Protocol(p) = &options.commands {
        robot.arm(p.arm).map_err(|source| crate::ProtocolError::Limits {
            protocol: p.name.clone(),
            source,
        })?;
        if !options.allow_slew {
            p.check_speeds(robot)?;
        }
    }
    // A real board moves real motors: every joint must have a speed limit.
    if matches!(options.encoders, EncoderSource::Board(_)) {
        for arm in &robot.arms {
            if let Some(j) = arm.joints.iter().find(|j| j.max_speed.is_none()) {
                return Err(RecordError::Device(format!(
                    "robot {}: arm {}'s joint `{}` has no maximum speed; a bench with an encoder board needs one for every joint (max_speed_mm_s or max_speed_deg_s on its segment)",
                    robot.name, arm.index, j.name
                )));
            }
        }
    }
    robot.arm(options.arm).map_err(|source| crate::ProtocolError::Limits {
        protocol: "bench".into(),
        source,
    })?;
    let udp = match &options.commands {
        CommandSource::Udp(source) => {
            let arm = robot.arm(options.arm).map_err(|source| crate::ProtocolError::Limits {
                protocol: "bench".into(),
                source,
            })?;
            Some(sources::spawn_udp(source, arm).map_err(RecordError::Device)?)
        }
        CommandSource::Protocol(_) => None,
    };
    let mut writer = LogWriter::create(&options.out, options.overwrite)?;
    let mut summary = BenchSummary::default();
    let result = (|| -> Result<(), RecordError> {
        write_header(&mut writer, robot, options)?;
        let mut out = Out::new(&mut writer, options.start_time_ns, &options.tap);
        let end = recording::bench_into(&mut out, robot, options, udp, stop, &mut progress);
        let tally = out.tally;
        summary.messages = tally.messages;
        summary.tracker_frames = tally.tracker_frames;
        summary.frames_without_tip = tally.frames_without_tip;
        summary.gaps = tally.gaps;
        summary.warnings = tally.warnings;
        let end = end?;
        summary.recorded_s = end.recorded_s;
        summary.interrupted = end.interrupted;
        summary.refused_commands = end.refused_commands;
        summary.slewed = end.slewed;
        summary.dropped_datagrams = end.dropped_datagrams;
        summary.bad_replies = end.bad_replies;
        Ok(())
    })();
    // Whatever happened, close the file so that what was recorded stays readable.
    let finished = writer.finish();
    if let Err(RecordError::NothingRecorded(_)) = &result {
        // It holds only the metadata: leave nothing behind that looks like a recording.
        let _ = std::fs::remove_file(&options.out);
    }
    result?;
    finished?;
    Ok(summary)
}

/// The log's metadata and the robot file, before any sample.
fn write_header(writer: &mut LogWriter, robot: &Robot, options: &BenchOptions) -> Result<(), RecordError> {
    let (protocol, segments) = match &options.commands {
        CommandSource::Protocol(p) => (p.name.clone(), p.segments.clone()),
        CommandSource::Udp(a) => (
            format!("udp:{}{}", a.addr, if a.key.is_some() { " (keyed)" } else { "" }),
            Vec::new(),
        ),
    };
    writer.write_metadata(&LogMetadata {
        software_version: env!("CARGO_PKG_VERSION").to_owned(),
        protocol,
        segments,
        seed: Some(options.seed),
        source: options.source_text.clone(),
        robot: robot.name.clone(),
        arm: Some(options.arm),
        start_time_ns: options.start_time_ns,
        ..Default::default()
    })?;
    writer.attach_robot(&robot.source_toml, options.start_time_ns)?;
    Ok(())
}
