//! Reading a log (ours or any ROS 2 MCAP with a JointState and a PoseStamped
//! topic) into time-sorted joint and tip samples, and into polars DataFrames.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use cannula_model::Robot;
use cannula_schema::{
    JointState, LogMetadata, LogReader, PoseStamped, ReadReport, RosMessage, TfMessage, decode,
    decode_joint_positions_after, decode_pose_stamped, joint_name, topics,
};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use polars::prelude::{Column, DataFrame, NamedFrom, PolarsError, Series};

use crate::AnalyzeError;
use crate::rows::Rows;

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
    /// Log (receive) times of the joint samples, ns.
    pub joint_log_t_ns: Vec<i64>,
    /// Per joint sample, the analyzed arm's joints (SI, robot order).
    pub joint_q: Rows,
    /// Per joint sample, every arm's joints one after another (arm 1's, then
    /// arm 2's, …; SI), for drawing, when [`ReadOptions::keep_all_arms`] asks
    /// for them; otherwise empty. [`LogData::arm_joints_at`] picks an arm's.
    pub all_arms_q: Rows,
    /// Tracked tip stamps, ns.
    pub tip_t_ns: Vec<i64>,
    /// Log (receive) times of the tracked tip samples, ns.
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

/// Reorders `v` by `order`.
fn permute<T: Clone>(order: &[usize], v: &mut Vec<T>) {
    *v = order.iter().map(|&i| v[i].clone()).collect();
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

/// What a read looks for, resolved before the pass: the robot and arm, the
/// topics, and the joint names to find in the JointState messages.
struct Plan {
    robot: Robot,
    metadata: Option<LogMetadata>,
    arm_index: usize,
    joints_topic: String,
    tip_topic: String,
    /// Per joint of the analyzed arm, its name in the messages.
    wanted: Vec<String>,
    /// Per arm, its joints' names in the messages (for drawing every arm).
    all_names: Vec<Vec<String>>,
}

/// The robot a read uses: the options', else the log's attached robot file
/// (`robot_toml`), else the built-in tool.
pub(crate) fn robot_of(path: &Path, options: &ReadOptions, robot_toml: Option<String>) -> Result<Robot, AnalyzeError> {
    // The last attached file parsed, and its robot: an archive's logs mostly
    // carry the same file, and parsing it took longer than reading a short log's header.
    static LAST: std::sync::Mutex<Option<(String, Robot)>> = std::sync::Mutex::new(None);
    Ok(match &options.robot {
        Some(r) => r.clone(),
        None => match robot_toml {
            Some(text) => {
                let cached = LAST.lock().ok().and_then(|last| {
                    last.as_ref()
                        .filter(|(t, _)| *t == text)
                        .map(|(_, robot)| robot.clone())
                });
                match cached {
                    Some(robot) => robot,
                    None => {
                        let robot = Robot::from_toml_str(&text, &format!("{} (attached robot.toml)", path.display()))
                            .map_err(|e| AnalyzeError::Robot(e.into()))?;
                        if let Ok(mut last) = LAST.lock() {
                            *last = Some((text, robot.clone()));
                        }
                        robot
                    }
                }
            }
            None => Robot::three_arm_tool(),
        },
    })
}

fn plan(reader: &LogReader, path: &Path, options: &ReadOptions) -> Result<Plan, AnalyzeError> {
    let header = reader.header()?;
    let metadata = header.metadata;
    let robot = robot_of(path, options, header.robot_toml)?;
    let arm_index = options.arm.or(metadata.as_ref().and_then(|m| m.arm)).unwrap_or(1);
    let arm = robot.arm(arm_index).map_err(AnalyzeError::Robot)?;
    let joints_topic = options.joints_topic.clone().unwrap_or_else(|| {
        match options.joints {
            JointSource::Commanded => topics::JOINTS_COMMANDED,
            JointSource::Measured => topics::JOINTS_MEASURED,
            JointSource::Desired => topics::JOINTS_DESIRED,
        }
        .to_owned()
    });
    let tip_topic = options
        .tip_topic
        .clone()
        .unwrap_or_else(|| topics::TIP_IN_REFERENCE.to_owned());
    let wanted: Vec<String> = arm
        .joints
        .iter()
        .map(|j| {
            options
                .joint_names
                .get(&j.name)
                .cloned()
                .unwrap_or_else(|| joint_name(arm_index, &j.name))
        })
        .collect();
    for key in options.joint_names.keys() {
        if arm.joint_index(key).is_none() {
            return Err(AnalyzeError::Usage(format!(
                "--joint-name {key}=…: arm {arm_index} has no joint `{key}` (it has: {})",
                arm.joint_names().join(", ")
            )));
        }
    }
    let all_names = robot
        .arms
        .iter()
        .map(|a| a.joints.iter().map(|j| joint_name(a.index, &j.name)).collect())
        .collect();
    Ok(Plan {
        robot,
        metadata,
        arm_index,
        joints_topic,
        tip_topic,
        wanted,
        all_names,
    })
}

/// Room in `data` for the samples the summary announces on the (joint, tip)
/// topics, so that the vectors are not moved as they grow; bounded by the
/// file's size, whatever the summary says.
fn reserve(
    data: &mut LogData,
    reader: &LogReader,
    (joints_topic, tip_topic): (&str, &str),
    all_arms: bool,
    every_width: usize,
) {
    let bound = reader.len_bytes() / 8;
    let expected = |topic: &str| {
        reader
            .expected_messages_on(topic)
            .map_or(0, |n| (n as usize).min(bound))
    };
    let (joints, tips) = (expected(joints_topic), expected(tip_topic));
    data.joint_t_ns.reserve_exact(joints);
    data.joint_log_t_ns.reserve_exact(joints);
    data.joint_q = Rows::with_capacity(data.joint_q.width(), joints);
    if all_arms {
        data.all_arms_q = Rows::with_capacity(every_width, joints);
    }
    data.tip_t_ns.reserve_exact(tips);
    data.tip_log_t_ns.reserve_exact(tips);
    data.reference_from_tip.reserve_exact(tips);
}

fn read_from(
    reader: LogReader,
    path: &Path,
    options: &ReadOptions,
    mut sink: Option<&mut dyn FnMut(Sample)>,
) -> Result<LogData, AnalyzeError> {
    let (mut n_joints, mut n_tips) = (0u64, 0u64);
    let Plan {
        robot,
        metadata,
        arm_index,
        joints_topic,
        tip_topic,
        wanted,
        all_names,
    } = plan(&reader, path, options)?;
    let mut data = LogData::empty(path, robot.clone(), arm_index, options.joints, metadata.clone());
    let mut seen_topics: BTreeMap<String, String> = BTreeMap::new();
    let mut names_in_log: Option<Vec<String>> = None;
    let mut names_seen: Option<Vec<u8>> = None;
    let mut name_index: Vec<Option<usize>> = Vec::new();
    let mut all_index: Vec<Vec<Option<usize>>> = Vec::new();
    let mut decode_errors: BTreeMap<String, (u64, String)> = BTreeMap::new();
    let mut first_log_ns: Option<i64> = None;
    // What each channel is for, decided once per channel (not per message).
    #[derive(Clone, Copy, PartialEq)]
    enum Role {
        Joints,
        Tip,
        Tf,
        Other,
    }
    let mut roles: cannula_schema::ChannelMap<Role> = Default::default();
    // The analyzed arm's joints of the message at hand, and every arm's.
    let mut q: Vec<f64> = Vec::with_capacity(wanted.len());
    let every_width: usize = all_names.iter().map(Vec::len).sum();
    let mut every: Vec<f64> = Vec::with_capacity(every_width);
    if sink.is_none() {
        reserve(
            &mut data,
            &reader,
            (&joints_topic, &tip_topic),
            options.keep_all_arms,
            every_width,
        );
    }
    // Only these topics are read; a log of ours keeps each topic in chunks of
    // its own, and the chunks of the others are skipped unread.
    let read_topic = |topic: &str, _: &str| topic == joints_topic || topic == tip_topic || topic == topics::TF_STATIC;
    let report = reader.for_each_message_of(&read_topic, |m| {
        first_log_ns.get_or_insert(m.log_time_ns);
        let role = *roles.entry(m.channel_id).or_insert_with(|| {
            seen_topics
                .entry(m.topic.to_owned())
                .or_insert_with(|| m.schema_name.to_owned());
            // A topic of another type is named by check_topic after the pass.
            if m.topic == joints_topic && m.schema_name == JointState::TYPE_NAME {
                Role::Joints
            } else if m.topic == tip_topic && m.schema_name == PoseStamped::TYPE_NAME {
                Role::Tip
            } else if m.topic == topics::TF_STATIC {
                Role::Tf
            } else {
                Role::Other
            }
        });
        if role == Role::Other {
            return;
        }
        let mut fail = |e: String| {
            let entry = decode_errors.entry(m.topic.to_owned()).or_insert((0, e));
            entry.0 += 1;
        };
        if role == Role::Joints {
            let js = match decode_joint_positions_after(m.data, names_seen.as_deref().unwrap_or_default()) {
                Ok(js) => js,
                Err(e) => return fail(e.to_string()),
            };
            if names_seen.as_deref() != Some(js.names_cdr) {
                // The names changed (or this is the first message): read them.
                let full = match decode::<JointState>(m.data) {
                    Ok(full) => full,
                    Err(e) => return fail(e.to_string()),
                };
                name_index = wanted.iter().map(|w| full.name.iter().position(|n| n == w)).collect();
                all_index = all_names
                    .iter()
                    .map(|arm_names| {
                        arm_names
                            .iter()
                            .map(|w| full.name.iter().position(|n| n == w))
                            .collect()
                    })
                    .collect();
                names_seen = Some(js.names_cdr.to_vec());
                names_in_log = Some(full.name);
            }
            if name_index.iter().any(|i| i.is_none()) {
                return;
            }
            let get = |i: usize| js.position(i).filter(|v| v.is_finite());
            q.clear();
            for i in &name_index {
                match i.and_then(get) {
                    Some(v) => q.push(v),
                    None => {
                        fail("a joint position is missing or not finite".to_owned());
                        return;
                    }
                }
            }
            n_joints += 1;
            let t_ns = stamp_or(m.log_time_ns, js.stamp.as_nanos());
            // Every arm's joints, zeros for the ones the messages lack.
            every.clear();
            if options.keep_all_arms {
                every.extend(all_index.iter().flatten().map(|i| i.and_then(get).unwrap_or(0.0)));
            }
            if let Some(sink) = sink.as_mut() {
                sink(Sample::Joints {
                    t_ns,
                    log_t_ns: m.log_time_ns,
                    q: q.clone(),
                    all: every.clone(),
                });
                return;
            }
            data.joint_t_ns.push(t_ns);
            data.joint_log_t_ns.push(m.log_time_ns);
            data.joint_q.push(&q);
            if options.keep_all_arms {
                data.all_arms_q.push(&every);
            }
        } else if role == Role::Tip {
            match decode_pose_stamped(m.data) {
                Ok((stamp, pose)) => match iso_from_pose(&pose) {
                    Some(iso) => {
                        n_tips += 1;
                        let t_ns = stamp_or(m.log_time_ns, stamp.as_nanos());
                        match sink.as_mut() {
                            Some(sink) => sink(Sample::Tip {
                                t_ns,
                                log_t_ns: m.log_time_ns,
                                reference_from_tip: iso,
                            }),
                            None => {
                                data.tip_t_ns.push(t_ns);
                                data.tip_log_t_ns.push(m.log_time_ns);
                                data.reference_from_tip.push(iso);
                            }
                        }
                    }
                    None => fail("a pose is not finite or its quaternion is zero".to_owned()),
                },
                Err(e) => fail(e.to_string()),
            }
        } else if role == Role::Tf && m.schema_name == TfMessage::TYPE_NAME {
            match decode::<TfMessage>(m.data) {
                Ok(tf) => {
                    for t in tf.transforms {
                        let tr = &t.transform;
                        let pose = cannula_schema::Pose {
                            position: cannula_schema::Point {
                                x: tr.translation.x,
                                y: tr.translation.y,
                                z: tr.translation.z,
                            },
                            orientation: tr.rotation,
                        };
                        let Some(iso) = iso_from_pose(&pose) else { continue };
                        match (t.header.frame_id.as_str(), t.child_frame_id.as_str()) {
                            ("base", "reference") => data.base_from_reference_tf = Some(iso),
                            ("reference", "base") => data.base_from_reference_tf = Some(iso.inverse()),
                            _ => {}
                        }
                    }
                }
                Err(e) => fail(e.to_string()),
            }
        }
    })?;
    // Every topic the log defines, to name them when one is missing (the pass read only three).
    let mut available: std::collections::BTreeSet<String> = report.topics.keys().cloned().collect();
    available.extend(seen_topics.keys().cloned());
    data.report = report;
    if metadata.is_none() {
        data.start_ns = first_log_ns.unwrap_or(0);
    }
    if data.report.messages == 0 {
        return Err(match data.report.lost(data.start_ns) {
            Some(reason) => AnalyzeError::Unreadable {
                path: path.to_owned(),
                reason,
            },
            None => AnalyzeError::Empty { path: path.to_owned() },
        });
    }
    // Each topic must be in the log, with the type we decode.
    let check_topic = |topic: &str, what: &'static str, expected: &'static str| match seen_topics.get(topic) {
        None => Err(AnalyzeError::MissingTopic {
            path: path.to_owned(),
            topic: topic.to_owned(),
            what,
            available: available.iter().cloned().collect::<Vec<_>>().join(", "),
        }),
        Some(found) if found != expected => Err(AnalyzeError::WrongType {
            path: path.to_owned(),
            topic: topic.to_owned(),
            found: found.clone(),
            expected,
        }),
        Some(_) => Ok(()),
    };
    check_topic(&joints_topic, "joint", JointState::TYPE_NAME)?;
    check_topic(&tip_topic, "tracked tip", PoseStamped::TYPE_NAME)?;
    if n_joints == 0 {
        let have = names_in_log.unwrap_or_default();
        let missing: Vec<&str> = wanted
            .iter()
            .filter(|w| !have.contains(w))
            .map(|s| s.as_str())
            .collect();
        return Err(AnalyzeError::JointNames {
            path: path.to_owned(),
            topic: joints_topic,
            missing: missing.join(", "),
            found: have.join(", "),
        });
    }
    if n_tips == 0 {
        return Err(AnalyzeError::NoSamples {
            path: path.to_owned(),
            topic: tip_topic,
        });
    }
    for (topic, (n, first)) in &decode_errors {
        data.skipped_messages += n;
        data.warnings.push(format!(
            "{n} messages on {topic} could not be decoded and were skipped (first: {first})"
        ));
    }
    if !data.joint_t_ns.is_sorted() {
        let order = stamp_order(&data.joint_t_ns);
        permute(&order, &mut data.joint_t_ns);
        permute(&order, &mut data.joint_log_t_ns);
        data.joint_q = data.joint_q.permuted(&order);
        if !data.all_arms_q.is_empty() {
            data.all_arms_q = data.all_arms_q.permuted(&order);
        }
        data.warnings.push(format!(
            "joint stamps on {joints_topic} go backwards; analyzed in stamp order"
        ));
    }
    if !data.tip_t_ns.is_sorted() {
        let order = stamp_order(&data.tip_t_ns);
        permute(&order, &mut data.tip_t_ns);
        permute(&order, &mut data.tip_log_t_ns);
        permute(&order, &mut data.reference_from_tip);
        data.warnings.push(format!(
            "tip stamps on {tip_topic} go backwards; analyzed in stamp order"
        ));
    }
    Ok(data)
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

    /// The joint samples as a DataFrame: `t_s` (from the log start) and one
    /// column per joint of the analyzed arm, SI, named `arm{j}/{joint}`.
    pub fn joints_frame(&self) -> Result<DataFrame, PolarsError> {
        let arm = &self.robot.arms[self.arm - 1];
        let mut columns = vec![Column::new(
            "t_s".into(),
            self.joint_t_ns
                .iter()
                .map(|t| (t - self.start_ns) as f64 * 1e-9)
                .collect::<Vec<f64>>(),
        )];
        for (k, j) in arm.joints.iter().enumerate() {
            let values: Vec<f64> = self.joint_q.iter().map(|q| q[k]).collect();
            columns.push(Series::new(joint_name(self.arm, &j.name).into(), values).into());
        }
        DataFrame::new(self.joint_t_ns.len(), columns)
    }

    /// The tracked tip samples as a DataFrame: `t_s` and reference_from_tip as
    /// `x_m, y_m, z_m, qx, qy, qz, qw`.
    pub fn tip_frame(&self) -> Result<DataFrame, PolarsError> {
        let col = |name: &str, f: &dyn Fn(&Isometry3<f64>) -> f64| -> Column {
            Series::new(name.into(), self.reference_from_tip.iter().map(f).collect::<Vec<f64>>()).into()
        };
        let t: Vec<f64> = self
            .tip_t_ns
            .iter()
            .map(|t| (t - self.start_ns) as f64 * 1e-9)
            .collect();
        DataFrame::new(
            t.len(),
            vec![
                Column::new("t_s".into(), t),
                col("x_m", &|p| p.translation.x),
                col("y_m", &|p| p.translation.y),
                col("z_m", &|p| p.translation.z),
                col("qx", &|p| p.rotation.i),
                col("qy", &|p| p.rotation.j),
                col("qz", &|p| p.rotation.k),
                col("qw", &|p| p.rotation.w),
            ],
        )
    }
}
