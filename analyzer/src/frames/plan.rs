//! What a read looks for, resolved from the options and the log's header
//! before its pass: the robot, the arm, the topics and the joint names.

use std::path::Path;

use cannula_model::Robot;
use cannula_schema::{LogMetadata, LogReader, joint_name, topics};

use super::{JointSource, LogData, ReadOptions};
use crate::AnalyzeError;
use crate::rows::Rows;

/// What a read looks for, resolved before the pass: the robot and arm, and
/// what to find in the log.
pub(super) struct Plan {
    pub(super) robot: Robot,
    pub(super) metadata: Option<LogMetadata>,
    pub(super) arm_index: usize,
    pub(super) wanted: Wanted,
}

/// The topics to read, and the joint names to find in their JointState messages.
pub(super) struct Wanted {
    pub(super) joints_topic: String,
    pub(super) tip_topic: String,
    /// Per joint of the analyzed arm, its name in the messages.
    pub(super) joints: Vec<String>,
    /// Per arm, its joints' names in the messages (for drawing every arm).
    pub(super) all_arms: Vec<Vec<String>>,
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

pub(super) fn plan(reader: &LogReader, path: &Path, options: &ReadOptions) -> Result<Plan, AnalyzeError> {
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
            return Err(AnalyzeError::UnknownJoint {
                key: key.clone(),
                arm: arm_index,
                has: arm.joint_names().join(", "),
            });
        }
    }
    // The analyzed arm's joints by the names the options map them to (a
    // foreign log's), the other arms' by ours.
    let all_names = robot
        .arms
        .iter()
        .map(|a| match a.index == arm_index {
            true => wanted.clone(),
            false => a.joints.iter().map(|j| joint_name(a.index, &j.name)).collect(),
        })
        .collect();
    Ok(Plan {
        robot,
        metadata,
        arm_index,
        wanted: Wanted {
            joints_topic,
            tip_topic,
            joints: wanted,
            all_arms: all_names,
        },
    })
}

/// Room in `data` for the samples the summary announces on the (joint, tip)
/// topics, so that the vectors are not moved as they grow; bounded by the
/// file's size, whatever the summary says.
pub(super) fn reserve(
    data: &mut LogData,
    reader: &LogReader,
    wanted: &Wanted,
    options: &ReadOptions,
    every_width: usize,
) {
    let bound = reader.len_bytes() / 8;
    let expected = |topic: &str| {
        reader
            .expected_messages_on(topic)
            .map_or(0, |n| (n as usize).min(bound))
    };
    let (joints, tips) = (expected(&wanted.joints_topic), expected(&wanted.tip_topic));
    data.joint_t_ns.reserve_exact(joints);
    let log_times = |n: usize| if options.skip_log_times { 0 } else { n };
    data.joint_log_t_ns.reserve_exact(log_times(joints));
    data.joint_q = Rows::with_capacity(data.joint_q.width(), joints);
    if options.keep_all_arms {
        data.all_arms_q = Rows::with_capacity(every_width, joints);
    }
    data.tip_t_ns.reserve_exact(tips);
    data.tip_log_t_ns.reserve_exact(log_times(tips));
    data.reference_from_tip.reserve_exact(tips);
}
