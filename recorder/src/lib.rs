//! What `cannula record` runs: protocols, the digital twin, the bench's
//! devices and command streams, the speed limiter every command passes
//! ([`limit`]), and the loops that write what they record through
//! `cannula-schema`'s log writer.
//!
//! Everything is stamped on one clock: the virtual clock of the twin, started
//! at `start_time_ns` (Unix epoch ns), paced to the wall clock on request.

pub mod bench;
mod compensate;
pub mod emulator;
pub mod limit;
mod output;
pub mod protocol;
pub mod twin;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use cannula_model::Robot;
use cannula_schema::{
    Header, LogMetadata, LogWriter, Pose, TfMessage, Time, TransformStamped, WriteError, joint_name, topics,
};
use nalgebra::Isometry3;

pub use compensate::{CompensatedStream, StreamError, compensate_stream};
pub use output::{Gap, MAX_WARNINGS, Tally};
pub use protocol::{Protocol, ProtocolError};
pub use twin::{JointCodec, Plant, PlantFrame, TwinConfig, TwinEvent};

/// A sample for a live view, as it is written: `cannula record --live` turns
/// these into the replay overlays while recording.
#[derive(Debug, Clone, PartialEq)]
pub enum LiveSample {
    /// Measured joints of every motor (robot order, SI).
    Joints {
        log_ns: i64,
        stamp_ns: i64,
        measured: Vec<f64>,
    },
    /// The tracked tip in the reference frame.
    Tip {
        log_ns: i64,
        stamp_ns: i64,
        reference_from_tip: Isometry3<f64>,
    },
}

/// Hands a sample to the live view without ever blocking the recording: when
/// the view falls behind, samples are dropped.
pub fn tap(tap: &Option<std::sync::mpsc::SyncSender<LiveSample>>, sample: impl FnOnce() -> LiveSample) {
    if let Some(t) = tap {
        let _ = t.try_send(sample());
    }
}

/// What to record and where.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    pub protocol: Protocol,
    /// Overrides the protocol's arm.
    pub arm: Option<usize>,
    pub seed: u64,
    /// Start of the log, ns since the Unix epoch.
    pub start_time_ns: i64,
    /// Pace the virtual clock to the wall clock.
    pub realtime: bool,
    pub out: PathBuf,
    /// Overwrite an existing file.
    pub overwrite: bool,
    pub twin: TwinConfig,
    /// Samples for a live view.
    pub tap: Option<std::sync::mpsc::SyncSender<LiveSample>>,
    /// Pre-compensate the commands for this calibrated model of the recorded
    /// arm; the protocol's joints are then logged as the desired ones.
    pub compensation: Option<cannula_model::calibration::CalibratedArm>,
    /// Let the speed limiter slew a protocol that asks a joint to move faster
    /// than the robot file allows, instead of refusing it at load.
    pub allow_slew: bool,
}

/// What a recording wrote.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RecordSummary {
    /// Messages per topic.
    pub messages: BTreeMap<String, u64>,
    /// Seconds of protocol recorded.
    pub recorded_s: f64,
    /// The protocol's full length, s.
    pub protocol_s: f64,
    /// Stopped early (Ctrl-C).
    pub interrupted: bool,
    pub tracker_frames: u64,
    /// Tracker frames without a valid tip-in-reference pose.
    pub frames_without_tip: u64,
    /// Slews noted on `/cannula/events` (commands faster than a joint may move).
    pub slewed: u64,
}

/// Errors of recording.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecordError {
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
    /// Its text is the writer's; the writer's error is its source, so that
    /// the command line can see what it was (an existing file, say).
    #[error("{0}")]
    Write(#[from] WriteError),
    #[error("actuation: {0}")]
    Actuation(#[from] cannula_model::ActuationError),
    #[error("{0}")]
    Device(String),
    /// The devices never all came up (or the wait was stopped): the log was
    /// removed, since it held nothing but its metadata.
    #[error("{0}")]
    NothingRecorded(String),
    /// A recording loop used its output out of order (a bug, not the input).
    #[error("internal error: {0}")]
    Internal(&'static str),
}

fn time(ns: i64) -> Time {
    Time::from_nanos(ns)
}

fn pose_of(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation;
    Pose {
        position: cannula_schema::Point { x: t.x, y: t.y, z: t.z },
        orientation: cannula_schema::Quaternion {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        },
    }
}

/// Records `options.protocol` on the digital twin into an MCAP log.
///
/// Nothing is written when the protocol does not fit the robot or the output
/// exists (without `overwrite`). `stop` ends the recording early, cleanly;
/// `progress(t_s, total_s)` is called about ten times a second of log time.
pub fn record(
    robot: &Robot,
    options: &RecordOptions,
    stop: &AtomicBool,
    mut progress: impl FnMut(f64, f64),
) -> Result<RecordSummary, RecordError> {
    let mut protocol = options.protocol.clone();
    if let Some(arm) = options.arm {
        protocol.arm = arm;
    }
    protocol.resolve_tips(robot)?;
    protocol.check(robot)?;
    if !options.allow_slew {
        protocol.check_speeds(robot)?;
    }
    let mut writer = LogWriter::create(&options.out, options.overwrite)?;
    let result = record_into(&mut writer, robot, &protocol, options, stop, &mut progress);
    // Whatever happened, close the file so that what was recorded stays readable.
    let finished = writer.finish();
    let summary = result?;
    finished?;
    Ok(summary)
}

fn record_into(
    writer: &mut LogWriter,
    robot: &Robot,
    protocol: &Protocol,
    options: &RecordOptions,
    stop: &AtomicBool,
    progress: &mut impl FnMut(f64, f64),
) -> Result<RecordSummary, RecordError> {
    let start = options.start_time_ns;
    write_preamble(writer, robot, protocol, options)?;
    let mut out = output::Out::new(writer, start, &options.tap);
    out.write(topics::TF_STATIC, start, start, &static_transform(options))?;
    let mut summary = RecordSummary {
        protocol_s: protocol.duration_s,
        ..Default::default()
    };
    let names: Vec<String> = robot
        .arms
        .iter()
        .flat_map(|a| a.joints.iter().map(move |j| joint_name(a.index, &j.name)))
        .collect();
    out.set_joint_names(&names)?;
    let wall_start = Instant::now();
    let mut last_progress = -1.0;
    let mut failure: Option<RecordError> = None;
    let twin_result = twin::run_compensated(
        robot,
        protocol,
        &options.twin,
        options.seed,
        options.compensation.as_ref(),
        |event| {
            if stop.load(Ordering::Relaxed) {
                summary.interrupted = true;
                return false;
            }
            let t_ns = match &event {
                TwinEvent::Joints { t_ns, .. } | TwinEvent::Tracker { t_ns, .. } | TwinEvent::Slewed { t_ns, .. } => {
                    *t_ns
                }
            };
            if options.realtime {
                let due = Duration::from_nanos(t_ns.max(0) as u64);
                if let Some(wait) = due.checked_sub(wall_start.elapsed()) {
                    std::thread::sleep(wait);
                }
                if stop.load(Ordering::Relaxed) {
                    summary.interrupted = true;
                    return false;
                }
            }
            let t_s = t_ns as f64 * 1e-9;
            if t_s - last_progress >= 0.1 {
                progress(t_s, protocol.duration_s);
                last_progress = t_s;
            }
            summary.recorded_s = t_s;
            match write_event(&mut out, start + t_ns, event, &mut summary) {
                Ok(()) => true,
                Err(e) => {
                    failure = Some(e);
                    false
                }
            }
        },
    );
    summary.messages = std::mem::take(&mut out.tally.messages);
    summary.tracker_frames = out.tally.tracker_frames;
    summary.frames_without_tip = out.tally.frames_without_tip;
    if let Some(e) = failure {
        return Err(e);
    }
    twin_result?;
    Ok(summary)
}

/// The log's metadata and the robot file it was recorded with.
fn write_preamble(
    writer: &mut LogWriter,
    robot: &Robot,
    protocol: &Protocol,
    options: &RecordOptions,
) -> Result<(), RecordError> {
    let start = options.start_time_ns;
    writer.write_metadata(&LogMetadata {
        software_version: env!("CARGO_PKG_VERSION").to_owned(),
        protocol: protocol.name.clone(),
        segments: protocol.segments.clone(),
        seed: Some(options.seed),
        source: "sim".to_owned(),
        robot: robot.name.clone(),
        arm: Some(protocol.arm),
        start_time_ns: start,
        ..Default::default()
    })?;
    writer.attach_robot(&robot.source_toml, start)?;
    Ok(())
}

/// The twin's `base` to `reference` transform, for `/tf_static`.
fn static_transform(options: &RecordOptions) -> TfMessage {
    let p = pose_of(&options.twin.base_from_reference);
    TfMessage {
        transforms: vec![TransformStamped {
            header: Header {
                stamp: time(options.start_time_ns),
                frame_id: "base".to_owned(),
            },
            child_frame_id: "reference".to_owned(),
            transform: cannula_schema::Transform {
                translation: cannula_schema::Vector3 {
                    x: p.position.x,
                    y: p.position.y,
                    z: p.position.z,
                },
                rotation: p.orientation,
            },
        }],
    }
}

/// One event of the twin, written at log time `stamp`.
fn write_event(
    out: &mut output::Out<'_>,
    stamp: i64,
    event: TwinEvent,
    summary: &mut RecordSummary,
) -> Result<(), RecordError> {
    match event {
        TwinEvent::Joints {
            commanded,
            desired,
            measured,
            counts,
            ..
        } => {
            out.commanded(stamp, &commanded)?;
            if let Some(d) = &desired {
                out.desired(stamp, d)?;
            }
            out.measured(stamp, stamp, counts, measured)
        }
        TwinEvent::Slewed { text, .. } => {
            summary.slewed += 1;
            out.event(stamp, "commands", cannula_schema::event_kind::SLEWED, &text)
        }
        TwinEvent::Tracker {
            latency_ns,
            frame_number,
            reference,
            tip,
            ..
        } => out.tracker_frame(
            stamp + latency_ns,
            stamp,
            frame_number,
            [
                output::from_twin("reference", 0x0A, &reference),
                output::from_twin("tip", 0x0B, &tip),
            ],
            twin::reference_from_tip(&reference, &tip),
        ),
    }
}
