//! What both recording loops write, and how they count it: the log writer
//! with a tally of messages per topic, events (warnings, refused commands,
//! gaps), joint samples and tracker frames, and the sensor messages of the
//! twin and of a real Aurora. The twin loop (`lib.rs`) and the bench loop
//! (`bench/`) both write through [`Out`], so their logs have one shape.

use std::collections::BTreeMap;

use cannula_schema::{
    EncoderCounts, Event, Header, JointState, LogWriter, PoseStamped, RepeatedNamesEncoder, SensorPose, TrackerFrame,
    WriteError, event_kind, topics,
};
use nalgebra::Isometry3;

use crate::twin::SensorReading;
use crate::{LiveSample, RecordError, pose_of, tap, time};

/// Device warnings logged per source; more are only counted.
pub const MAX_WARNINGS: usize = 20;

/// A stretch of time a device gave nothing.
#[derive(Debug, Clone, PartialEq)]
pub struct Gap {
    pub source: &'static str,
    pub start_s: f64,
    /// `None` when the recording ended inside the gap.
    pub end_s: Option<f64>,
    pub reason: String,
}

/// What a recording wrote, counted as it was written.
#[derive(Debug, Clone, Default)]
pub struct Tally {
    /// Messages per topic.
    pub messages: BTreeMap<String, u64>,
    pub tracker_frames: u64,
    /// Tracker frames without a valid tip-in-reference pose.
    pub frames_without_tip: u64,
    pub gaps: Vec<Gap>,
    /// Device warnings, `source: text`, the first [`MAX_WARNINGS`] per source.
    pub warnings: Vec<String>,
}

/// The log writer of one recording, with its tally.
pub(crate) struct Out<'a> {
    pub writer: &'a mut LogWriter,
    pub tally: Tally,
    /// The log's start, ns since the Unix epoch.
    pub start: i64,
    /// Samples for a live view.
    pub tap: &'a Option<std::sync::mpsc::SyncSender<LiveSample>>,
    /// The joint-rate messages' names, encoded once per topic
    /// ([`Out::set_joint_names`]).
    encoders: Option<[RepeatedNamesEncoder; 4]>,
}

/// Which of [`Out`]'s encoders a joint-rate topic uses.
const COMMANDED: usize = 0;
const DESIRED: usize = 3;
const MEASURED: usize = 1;
const COUNTS: usize = 2;

fn header(stamp: i64, frame_id: &str) -> Header {
    Header {
        stamp: time(stamp),
        frame_id: frame_id.to_owned(),
    }
}

impl<'a> Out<'a> {
    pub fn new(
        writer: &'a mut LogWriter,
        start: i64,
        tap: &'a Option<std::sync::mpsc::SyncSender<LiveSample>>,
    ) -> Out<'a> {
        Out {
            writer,
            tally: Tally::default(),
            start,
            tap,
            encoders: None,
        }
    }

    /// The joint names of the joint-rate topics (commanded, desired,
    /// measured, encoder counts), in their order, for the whole recording:
    /// encoded here once.
    pub fn set_joint_names(&mut self, names: &[String]) -> Result<(), RecordError> {
        let enc = || {
            RepeatedNamesEncoder::with_names("", names).map_err(|source| WriteError::Encode {
                type_name: <JointState as cannula_schema::RosMessage>::TYPE_NAME,
                source,
            })
        };
        self.encoders = Some([enc()?, enc()?, enc()?, enc()?]);
        Ok(())
    }

    fn encoder(&self, which: usize) -> Result<&RepeatedNamesEncoder, RecordError> {
        match &self.encoders {
            Some(e) => Ok(&e[which]),
            None => Err(RecordError::Internal(
                "the joint names were not set before the first joint message",
            )),
        }
    }

    /// Writes one message and counts it.
    pub fn write<M: cannula_schema::RosMessage + serde::Serialize>(
        &mut self,
        topic: &str,
        log_ns: i64,
        stamp: i64,
        m: &M,
    ) -> Result<(), RecordError> {
        self.writer.write(topic, log_ns, stamp, m)?;
        self.count(topic);
        Ok(())
    }

    /// Writes one message already encoded for `M` and counts it.
    fn write_encoded<M: cannula_schema::RosMessage>(
        &mut self,
        topic: &str,
        log_ns: i64,
        stamp: i64,
        data: Vec<u8>,
    ) -> Result<(), RecordError> {
        self.writer.write_encoded::<M>(topic, log_ns, stamp, data)?;
        self.count(topic);
        Ok(())
    }

    fn count(&mut self, topic: &str) {
        match self.tally.messages.get_mut(topic) {
            Some(n) => *n += 1,
            None => {
                self.tally.messages.insert(topic.to_owned(), 1);
            }
        }
    }

    /// The commanded joints at `stamp`.
    pub fn commanded(&mut self, stamp: i64, position: &[f64]) -> Result<(), RecordError> {
        let data = self.encoder(COMMANDED)?.joint_state_of(time(stamp), position, &[], &[]);
        self.write_encoded::<JointState>(topics::JOINTS_COMMANDED, stamp, stamp, data)
    }

    /// The desired joints at `stamp`, when the commands pre-compensate them.
    pub fn desired(&mut self, stamp: i64, position: &[f64]) -> Result<(), RecordError> {
        let data = self.encoder(DESIRED)?.joint_state_of(time(stamp), position, &[], &[]);
        self.write_encoded::<JointState>(topics::JOINTS_DESIRED, stamp, stamp, data)
    }

    /// One encoder sample: the counts and the joints measured from them.
    pub fn measured(
        &mut self,
        log_ns: i64,
        stamp: i64,
        counts: Vec<i64>,
        measured: Vec<f64>,
    ) -> Result<(), RecordError> {
        tap(self.tap, || LiveSample::Joints {
            log_ns,
            stamp_ns: stamp,
            measured: measured.clone(),
        });
        let data = self.encoder(COUNTS)?.encoder_counts_of(time(stamp), &counts);
        self.write_encoded::<EncoderCounts>(topics::ENCODERS, log_ns, stamp, data)?;
        let data = self.encoder(MEASURED)?.joint_state_of(time(stamp), &measured, &[], &[]);
        self.write_encoded::<JointState>(topics::JOINTS_MEASURED, log_ns, stamp, data)
    }

    /// One tracker frame (received at `log_ns`, measured at `stamp`) and the
    /// tip in the reference when both sensors were valid.
    pub fn tracker_frame(
        &mut self,
        log_ns: i64,
        stamp: i64,
        frame_number: u32,
        sensors: [SensorPose; 2],
        reference_from_tip: Option<Isometry3<f64>>,
    ) -> Result<(), RecordError> {
        let frame = TrackerFrame {
            header: header(stamp, "tracker"),
            frame_number,
            sensors: sensors.to_vec(),
        };
        self.write(topics::TRACKER_FRAMES, log_ns, stamp, &frame)?;
        self.tally.tracker_frames += 1;
        match reference_from_tip {
            Some(reference_from_tip) => {
                tap(self.tap, || LiveSample::Tip {
                    log_ns,
                    stamp_ns: stamp,
                    reference_from_tip,
                });
                let msg = PoseStamped {
                    header: header(stamp, "reference"),
                    pose: pose_of(&reference_from_tip),
                };
                self.write(topics::TIP_IN_REFERENCE, log_ns, stamp, &msg)
            }
            None => {
                self.tally.frames_without_tip += 1;
                Ok(())
            }
        }
    }

    /// An event on `/cannula/events`.
    pub fn event(&mut self, at_ns: i64, source: &str, kind: &str, text: &str) -> Result<(), RecordError> {
        let e = Event {
            header: header(at_ns, ""),
            source: source.to_owned(),
            kind: kind.to_owned(),
            text: text.to_owned(),
        };
        self.write(topics::EVENTS, at_ns, at_ns, &e)
    }

    /// A device warning on the events topic; after [`MAX_WARNINGS`] per source only counted.
    pub fn warning(&mut self, at_ns: i64, source: &str, text: &str) -> Result<(), RecordError> {
        let n = self.tally.warnings.iter().filter(|w| w.starts_with(source)).count();
        if n < MAX_WARNINGS {
            self.tally.warnings.push(format!("{source}: {text}"));
            let text = if n + 1 == MAX_WARNINGS {
                format!("{text} (further warnings from {source} are counted, not logged)")
            } else {
                text.to_owned()
            };
            self.event(at_ns, source, event_kind::WARNING, &text)?;
        }
        Ok(())
    }

    /// A device went away at `at_ns`.
    pub fn gap_start(&mut self, at_ns: i64, source: &'static str, reason: String) -> Result<(), RecordError> {
        let start_s = (at_ns - self.start) as f64 * 1e-9;
        self.event(at_ns, source, event_kind::GAP_START, &reason)?;
        eprintln!("warning: {source} lost at {start_s:.2} s: {reason}; recording goes on");
        self.tally.gaps.push(Gap {
            source,
            start_s,
            end_s: None,
            reason,
        });
        Ok(())
    }

    /// A device that went away is back at `at_ns`.
    pub fn gap_end(&mut self, at_ns: i64, source: &'static str) -> Result<(), RecordError> {
        let end_s = (at_ns - self.start) as f64 * 1e-9;
        self.event(at_ns, source, event_kind::GAP_END, "back")?;
        eprintln!("{source} back at {end_s:.2} s");
        if let Some(g) = self
            .tally
            .gaps
            .iter_mut()
            .rev()
            .find(|g| g.source == source && g.end_s.is_none())
        {
            g.end_s = Some(end_s);
        }
        Ok(())
    }
}

fn sensor_pose(name: &str, handle: u8, status: u8, pose: &Isometry3<f64>, rms: f64, port: u32) -> SensorPose {
    SensorPose {
        name: name.to_owned(),
        port_handle: handle,
        status,
        pose: pose_of(pose),
        rms_error_m: rms,
        port_status: port,
    }
}

/// A sensor of a real Aurora's frame as the log keeps it.
pub(crate) fn from_device(name: &str, s: &cannula_devices::aurora::Sensor) -> SensorPose {
    use cannula_devices::aurora::SensorState;
    match s.state {
        SensorState::Ok {
            tracker_from_sensor,
            rms_error_m,
        } => sensor_pose(name, s.handle, 1, &tracker_from_sensor, rms_error_m, s.port_status),
        SensorState::OutOfVolume => sensor_pose(name, s.handle, 3, &Isometry3::identity(), 0.0, s.port_status),
        SensorState::Missing | SensorState::Disabled => {
            sensor_pose(name, s.handle, 2, &Isometry3::identity(), 0.0, s.port_status)
        }
    }
}

/// A sensor of the twin's tracker as the log keeps it.
pub(crate) fn from_twin(name: &str, handle: u8, r: &SensorReading) -> SensorPose {
    sensor_pose(
        name,
        handle,
        r.status,
        &r.tracker_from_sensor,
        r.rms_error_m,
        r.port_status,
    )
}
