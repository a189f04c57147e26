//! Reading a log (ours or any ROS 2 MCAP with a JointState and a PoseStamped
//! topic) into time-sorted joint and tip samples.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use cannula_model::Robot;
use cannula_schema::{LogMetadata, LogReader, ReadReport};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use crate::AnalyzeError;
use crate::rows::Rows;

mod gather;
mod plan;

use gather::read_from;
pub(crate) use plan::robot_of;

/// Which joint stream drives the model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum JointSource {
    /// `/cannula/joints/commanded`.
    #[default]
    Commanded,
    /// `/cannula/joints/measured` (encoders through the static models).
    Measured,
    /// `/cannula/joints/desired`: what a compensated recording wanted
    /// (`record --calibration`), its commands pre-compensated.
    Desired,
}

impl JointSource {
    /// As written in tables.
    pub fn as_str(self) -> &'static str {
        match self {
            JointSource::Commanded => "commanded",
            JointSource::Measured => "measured",
            JointSource::Desired => "desired",
        }
    }
}

/// How to find things in a log. Logs from our recorder need none of the overrides.
#[derive(Debug, Clone, Default)]
pub struct ReadOptions {
    pub joints: JointSource,
    /// JointState topic (default from `joints`).
    pub joints_topic: Option<String>,
    /// PoseStamped topic of the tracked tip (default `/tracker/tip_in_reference`).
    pub tip_topic: Option<String>,
    /// The arm (default: the log's metadata, else 1).
    pub arm: Option<usize>,
    /// Joint (robot name, e.g. `insertion`) → name in the JointState message.
    pub joint_names: BTreeMap<String, String>,
    /// Robot file (default: the log's attachment, else the built-in tool).
    pub robot: Option<Robot>,
    /// Also keep every arm's joints at every sample ([`LogData::all_arms_q`]),
    /// for drawing all arms; tables need only the analyzed arm.
    pub keep_all_arms: bool,
    /// Leave [`LogData::joint_log_t_ns`] and [`LogData::tip_log_t_ns`] empty:
    /// the tables need the stamps only (a replay draws on the log-time
    /// timeline too). A long log's log times are a megabyte of fresh memory
    /// for nothing there.
    pub skip_log_times: bool,
}

/// A log read into samples, sorted by stamp.
#[derive(Debug, Clone)]
pub struct LogData {
    pub path: PathBuf,
    pub metadata: Option<LogMetadata>,
    pub robot: Robot,
    /// The arm analyzed, 1-based.
    pub arm: usize,
    pub joint_source: JointSource,
    /// Joint sample stamps (device time where the message has one), ns.
    pub joint_t_ns: Vec<i64>,
    /// Log (receive) times of the joint samples, ns; empty when
    /// [`ReadOptions::skip_log_times`] asked for none.
    pub joint_log_t_ns: Vec<i64>,
    /// Per joint sample, the analyzed arm's joints (SI, robot order).
    pub joint_q: Rows,
    /// Per joint sample, every arm's joints one after another (arm 1's, then
    /// arm 2's, …; SI), for drawing, when [`ReadOptions::keep_all_arms`] asks
    /// for them; otherwise empty. [`LogData::arm_joints_at`] picks an arm's.
    pub all_arms_q: Rows,
    /// Per arm (robot order), whether the joint messages name any of its
    /// joints. A log of other tools names the analyzed arm's only: the
    /// others' positions are unknown, and a replay does not draw them.
    /// Empty when not known (every arm is drawn).
    pub arms_in_log: Vec<bool>,
    /// Tracked tip stamps, ns.
    pub tip_t_ns: Vec<i64>,
    /// Log (receive) times of the tracked tip samples, ns; empty when
    /// [`ReadOptions::skip_log_times`] asked for none.
    pub tip_log_t_ns: Vec<i64>,
    /// reference_from_tip for each tracked sample.
    pub reference_from_tip: Vec<Isometry3<f64>>,
    /// base_from_reference from `/tf_static`, if the log has it.
    pub base_from_reference_tf: Option<Isometry3<f64>>,
    /// Start of the log for segment times, ns.
    pub start_ns: i64,
    pub report: ReadReport,
    /// Things a person should know (skipped messages, reordered stamps).
    pub warnings: Vec<String>,
    /// Messages that could not be decoded and were skipped.
    pub skipped_messages: u64,
}

fn stamp_or(log_time_ns: i64, stamp_ns: i64) -> i64 {
    if stamp_ns > 0 { stamp_ns } else { log_time_ns }
}

fn iso_from_pose(p: &cannula_schema::Pose) -> Option<Isometry3<f64>> {
    let q = Quaternion::new(p.orientation.w, p.orientation.x, p.orientation.y, p.orientation.z);
    let values = [p.position.x, p.position.y, p.position.z, q.w, q.i, q.j, q.k];
    if values.iter().any(|v| !v.is_finite()) || q.norm() < 1e-9 {
        return None;
    }
    Some(Isometry3::from_parts(
        Translation3::new(p.position.x, p.position.y, p.position.z),
        UnitQuaternion::from_quaternion(q),
    ))
}

/// The (stable) order that sorts `t`.
fn stamp_order(t: &[i64]) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..t.len()).collect();
    idx.sort_by_key(|&i| t[i]);
    idx
}

/// Reorders `v` by `order`; an empty `v` (a column not kept) stays empty.
fn permute<T: Clone>(order: &[usize], v: &mut Vec<T>) {
    if !v.is_empty() {
        *v = order.iter().map(|&i| v[i].clone()).collect();
    }
}

/// Reads a log into samples.
pub fn read_log(path: &Path, options: &ReadOptions) -> Result<LogData, AnalyzeError> {
    read_from(LogReader::open(path)?, path, options, None)
}

/// Reads a log held in memory into samples; `label` names it in errors.
pub fn read_log_bytes(label: &Path, bytes: Vec<u8>, options: &ReadOptions) -> Result<LogData, AnalyzeError> {
    read_from(LogReader::from_bytes(label, bytes)?, label, options, None)
}

/// One sample as it is read, for a streaming consumer.
#[derive(Debug, Clone)]
pub enum Sample {
    /// The analyzed arm's joints (SI, robot order) at stamp `t_ns`, and every
    /// arm's one after another when [`ReadOptions::keep_all_arms`] asks for
    /// them (else empty).
    Joints {
        t_ns: i64,
        log_t_ns: i64,
        q: Vec<f64>,
        all: Vec<f64>,
    },
    /// reference_from_tip at stamp `t_ns`.
    Tip {
        t_ns: i64,
        log_t_ns: i64,
        reference_from_tip: Isometry3<f64>,
    },
}

/// What a streamed pass found besides its samples.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StreamOrder {
    /// Joint stamps never went backwards.
    pub joints_sorted: bool,
    /// Tip stamps never went backwards.
    pub tips_sorted: bool,
}

/// Reads a log and hands every sample to `sink` in file order, keeping none:
/// the returned [`LogData`] has the metadata, robot, warnings and report but
/// empty sample vectors. Memory stays flat however long the log.
pub fn stream_log(
    path: &Path,
    options: &ReadOptions,
    sink: &mut dyn FnMut(Sample),
) -> Result<(LogData, StreamOrder), AnalyzeError> {
    let mut order = StreamOrder {
        joints_sorted: true,
        tips_sorted: true,
    };
    let (mut last_j, mut last_t) = (i64::MIN, i64::MIN);
    let mut wrapped = |s: Sample| {
        match &s {
            Sample::Joints { t_ns, .. } => {
                order.joints_sorted &= *t_ns >= last_j;
                last_j = last_j.max(*t_ns);
            }
            Sample::Tip { t_ns, .. } => {
                order.tips_sorted &= *t_ns >= last_t;
                last_t = last_t.max(*t_ns);
            }
        }
        sink(s)
    };
    let data = read_from(LogReader::open(path)?, path, options, Some(&mut wrapped))?;
    Ok((data, order))
}

impl LogData {
    /// A log's description without samples, to be filled. The log starts at
    /// the metadata's start time (0 without metadata).
    pub fn empty(
        path: &Path,
        robot: Robot,
        arm: usize,
        joint_source: JointSource,
        metadata: Option<LogMetadata>,
    ) -> LogData {
        let width = robot.arms.get(arm.wrapping_sub(1)).map_or(0, |a| a.joints.len());
        LogData {
            path: path.to_owned(),
            start_ns: metadata.as_ref().map_or(0, |m| m.start_time_ns),
            metadata,
            robot,
            arm,
            joint_source,
            joint_t_ns: Vec::new(),
            joint_log_t_ns: Vec::new(),
            joint_q: Rows::with_capacity(width, 0),
            all_arms_q: Rows::default(),
            arms_in_log: Vec::new(),
            tip_t_ns: Vec::new(),
            tip_log_t_ns: Vec::new(),
            reference_from_tip: Vec::new(),
            base_from_reference_tf: None,
            report: ReadReport::default(),
            warnings: Vec::new(),
            skipped_messages: 0,
        }
    }

    /// Where arm `a`'s (0-based) joints are in a row of [`LogData::all_arms_q`].
    pub fn arm_columns(&self, a: usize) -> std::ops::Range<usize> {
        let start: usize = self.robot.arms[..a].iter().map(|arm| arm.joints.len()).sum();
        start..start + self.robot.arms[a].joints.len()
    }

    /// Arm `a`'s (0-based) joints at joint sample `i`, from [`LogData::all_arms_q`].
    pub fn arm_joints_at(&self, i: usize, a: usize) -> &[f64] {
        &self.all_arms_q.row(i)[self.arm_columns(a)]
    }
}
