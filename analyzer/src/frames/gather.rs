//! The pass that reads a log's samples: each message by the role of its
//! channel (joints, tracked tip, static transforms), then the checks that say
//! what was missing and the sort into stamp order.

use std::collections::BTreeMap;
use std::path::Path;

use cannula_schema::reader::RawMessage;
use cannula_schema::{
    JointState, LogReader, PoseStamped, ReadReport, RosMessage, TfMessage, decode, decode_joint_positions_after,
    decode_pose_stamped, topics,
};

use super::plan::{Plan, Wanted, plan, reserve};
use super::{LogData, ReadOptions, Sample, iso_from_pose, permute, stamp_or, stamp_order};
use crate::AnalyzeError;

/// What each channel is for, decided once per channel (not per message).
#[derive(Clone, Copy, PartialEq)]
enum Role {
    Joints,
    Tip,
    Tf,
    Other,
}

/// What the pass keeps between messages.
struct Gather<'w, 's> {
    wanted: &'w Wanted,
    options: &'w ReadOptions,
    /// Where samples go when streamed; `None` keeps them in `data`.
    sink: Option<&'s mut (dyn FnMut(Sample) + 's)>,
    data: LogData,
    n_joints: u64,
    n_tips: u64,
    roles: cannula_schema::ChannelMap<Role>,
    /// The last message's channel and its role: a log's messages come in
    /// runs of one channel or alternate between two, so most need no lookup.
    last_role: Option<(u16, Role)>,
    /// Every topic met, with its type.
    seen_topics: BTreeMap<String, String>,
    /// The joint names of the last JointState read in full, as names and as
    /// their bytes in the message, and where the wanted joints are among them:
    /// the analyzed arm's, and every arm's.
    names_in_log: Option<Vec<String>>,
    names_seen: Option<Vec<u8>>,
    /// `None` while one of the analyzed arm's joints is not among the names.
    name_index: Option<Vec<usize>>,
    all_index: Vec<Vec<Option<usize>>>,
    /// Per topic, how many messages could not be decoded, and the first reason.
    decode_errors: BTreeMap<String, (u64, String)>,
    first_log_ns: Option<i64>,
    /// The analyzed arm's joints of the message at hand, and every arm's.
    q: Vec<f64>,
    every: Vec<f64>,
}

impl Gather<'_, '_> {
    fn message(&mut self, m: RawMessage<'_>) {
        self.first_log_ns.get_or_insert(m.log_time_ns);
        let read = match self.role(&m) {
            Role::Joints => self.joints(&m),
            Role::Tip => self.tip(&m),
            Role::Tf if m.schema_name == TfMessage::TYPE_NAME => self.tf(&m),
            Role::Tf | Role::Other => Ok(()),
        };
        if let Err(e) = read {
            let entry = self.decode_errors.entry(m.topic.to_owned()).or_insert((0, e));
            entry.0 += 1;
        }
    }

    fn role(&mut self, m: &RawMessage<'_>) -> Role {
        if let Some((id, role)) = self.last_role
            && id == m.channel_id
        {
            return role;
        }
        let role = self.role_of(m);
        self.last_role = Some((m.channel_id, role));
        role
    }

    fn role_of(&mut self, m: &RawMessage<'_>) -> Role {
        let Gather {
            roles,
            seen_topics,
            wanted,
            ..
        } = self;
        *roles.entry(m.channel_id).or_insert_with(|| {
            seen_topics
                .entry(m.topic.to_owned())
                .or_insert_with(|| m.schema_name.to_owned());
            // A topic of another type is named by `check_topics` after the pass.
            if m.topic == wanted.joints_topic && m.schema_name == JointState::TYPE_NAME {
                Role::Joints
            } else if m.topic == wanted.tip_topic && m.schema_name == PoseStamped::TYPE_NAME {
                Role::Tip
            } else if m.topic == topics::TF_STATIC {
                Role::Tf
            } else {
                Role::Other
            }
        })
    }

    /// A JointState: the analyzed arm's joints (and every arm's, if asked).
    /// A message without all of them is passed over, and named after the
    /// pass if none had them.
    fn joints(&mut self, m: &RawMessage<'_>) -> Result<(), String> {
        let (js, same_names) = decode_joint_positions_after(m.data, self.names_seen.as_deref().unwrap_or_default())
            .map_err(|e| e.to_string())?;
        if !same_names {
            // The names changed (or this is the first message): read them.
            self.learn_names(m.data, js.names_cdr)?;
        }
        let Some(name_index) = &self.name_index else {
            return Ok(());
        };
        let get = |i: usize| js.position(i).filter(|v| v.is_finite());
        self.q.clear();
        for &i in name_index {
            let v = get(i).ok_or_else(|| "a joint position is missing or not finite".to_owned())?;
            self.q.push(v);
        }
        self.n_joints += 1;
        let t_ns = stamp_or(m.log_time_ns, js.stamp.as_nanos());
        // Every arm's joints, zeros for the ones the messages lack.
        self.every.clear();
        if self.options.keep_all_arms {
            let every = self.all_index.iter().flatten().map(|i| i.and_then(get).unwrap_or(0.0));
            self.every.extend(every);
        }
        match self.sink.as_mut() {
            Some(sink) => sink(Sample::Joints {
                t_ns,
                log_t_ns: m.log_time_ns,
                q: self.q.clone(),
                all: self.every.clone(),
            }),
            None => {
                let data = &mut self.data;
                data.joint_t_ns.push(t_ns);
                if !self.options.skip_log_times {
                    data.joint_log_t_ns.push(m.log_time_ns);
                }
                data.joint_q.push(&self.q);
                if self.options.keep_all_arms {
                    data.all_arms_q.push(&self.every);
                }
            }
        }
        Ok(())
    }

    /// Where the wanted joints are among a JointState's names.
    fn learn_names(&mut self, message: &[u8], names_cdr: &[u8]) -> Result<(), String> {
        let full = decode::<JointState>(message).map_err(|e| e.to_string())?;
        let position = |w: &String| full.name.iter().position(|n| n == w);
        self.name_index = self.wanted.joints.iter().map(position).collect();
        self.all_index = self
            .wanted
            .all_arms
            .iter()
            .map(|arm| arm.iter().map(position).collect())
            .collect();
        self.names_seen = Some(names_cdr.to_vec());
        self.names_in_log = Some(full.name);
        Ok(())
    }

    /// A PoseStamped of the tracked tip.
    fn tip(&mut self, m: &RawMessage<'_>) -> Result<(), String> {
        let (stamp, pose) = decode_pose_stamped(m.data).map_err(|e| e.to_string())?;
        let iso = iso_from_pose(&pose).ok_or_else(|| "a pose is not finite or its quaternion is zero".to_owned())?;
        self.n_tips += 1;
        let t_ns = stamp_or(m.log_time_ns, stamp.as_nanos());
        match self.sink.as_mut() {
            Some(sink) => sink(Sample::Tip {
                t_ns,
                log_t_ns: m.log_time_ns,
                reference_from_tip: iso,
            }),
            None => {
                self.data.tip_t_ns.push(t_ns);
                if !self.options.skip_log_times {
                    self.data.tip_log_t_ns.push(m.log_time_ns);
                }
                self.data.reference_from_tip.push(iso);
            }
        }
        Ok(())
    }

    /// `/tf_static`: base_from_reference, if it is there (either way round).
    fn tf(&mut self, m: &RawMessage<'_>) -> Result<(), String> {
        let tf = decode::<TfMessage>(m.data).map_err(|e| e.to_string())?;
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
                ("base", "reference") => self.data.base_from_reference_tf = Some(iso),
                ("reference", "base") => self.data.base_from_reference_tf = Some(iso.inverse()),
                _ => {}
            }
        }
        Ok(())
    }

    /// The log read: what the pass found, or why it cannot be analyzed.
    fn finish(mut self, report: ReadReport, path: &Path) -> Result<LogData, AnalyzeError> {
        let metadata_start = self.data.metadata.is_some();
        self.data.report = report;
        if !metadata_start {
            self.data.start_ns = self.first_log_ns.unwrap_or(0);
        }
        if self.data.report.messages == 0 {
            if let Some(reason) = self.data.report.lost(self.data.start_ns) {
                return Err(AnalyzeError::Unreadable {
                    path: path.to_owned(),
                    reason,
                });
            }
            // Only the topics wanted were read: a log of other topics (a ROS
            // log read without --joints-topic) is named as such, not empty.
            if !self.data.report.topics.is_empty() {
                self.check_topics(path)?;
            }
            // Both topics are there; the log's other topics have messages, these none.
            if self.data.report.expected_messages.is_some_and(|n| n > 0) {
                return Err(AnalyzeError::NoSamples {
                    path: path.to_owned(),
                    topic: self.wanted.joints_topic.clone(),
                });
            }
            return Err(AnalyzeError::Empty { path: path.to_owned() });
        }
        self.check_topics(path)?;
        if self.n_joints == 0 {
            let have = self.names_in_log.unwrap_or_default();
            let missing: Vec<&str> = self
                .wanted
                .joints
                .iter()
                .filter(|w| !have.contains(w))
                .map(|s| s.as_str())
                .collect();
            return Err(AnalyzeError::JointNames {
                path: path.to_owned(),
                topic: self.wanted.joints_topic.clone(),
                missing: missing.join(", "),
                found: have.join(", "),
            });
        }
        if self.n_tips == 0 {
            return Err(AnalyzeError::NoSamples {
                path: path.to_owned(),
                topic: self.wanted.tip_topic.clone(),
            });
        }
        let mut data = self.data;
        data.arms_in_log = self.all_index.iter().map(|a| a.iter().any(Option::is_some)).collect();
        for (topic, (n, first)) in &self.decode_errors {
            data.skipped_messages += n;
            data.warnings.push(format!(
                "{n} messages on {topic} could not be decoded and were skipped (first: {first})"
            ));
        }
        into_stamp_order(&mut data, self.wanted);
        Ok(data)
    }

    /// Each topic must be in the log, with the type we decode.
    fn check_topics(&self, path: &Path) -> Result<(), AnalyzeError> {
        // Every topic the log defines, to name them when one is missing (the pass read only three).
        let mut available: std::collections::BTreeSet<&str> =
            self.data.report.topics.keys().map(String::as_str).collect();
        available.extend(self.seen_topics.keys().map(String::as_str));
        // A topic defined without a message read from it has the type its channel says.
        let found = |topic: &str| {
            self.seen_topics
                .get(topic)
                .or_else(|| self.data.report.topics.get(topic))
        };
        let check = |topic: &str, what: &'static str, expected: &'static str| match found(topic) {
            None => Err(AnalyzeError::MissingTopic {
                path: path.to_owned(),
                topic: topic.to_owned(),
                what,
                available: available.iter().copied().collect::<Vec<_>>().join(", "),
            }),
            Some(found) if found != expected => Err(AnalyzeError::WrongType {
                path: path.to_owned(),
                topic: topic.to_owned(),
                found: found.clone(),
                expected,
            }),
            Some(_) => Ok(()),
        };
        check(&self.wanted.joints_topic, "joint", JointState::TYPE_NAME)?;
        check(&self.wanted.tip_topic, "tracked tip", PoseStamped::TYPE_NAME)
    }
}

/// Samples whose stamps go backwards are sorted, and a warning says so.
fn into_stamp_order(data: &mut LogData, wanted: &Wanted) {
    if !data.joint_t_ns.is_sorted() {
        let order = stamp_order(&data.joint_t_ns);
        permute(&order, &mut data.joint_t_ns);
        permute(&order, &mut data.joint_log_t_ns);
        data.joint_q = data.joint_q.permuted(&order);
        if !data.all_arms_q.is_empty() {
            data.all_arms_q = data.all_arms_q.permuted(&order);
        }
        data.warnings.push(format!(
            "joint stamps on {} go backwards; analyzed in stamp order",
            wanted.joints_topic
        ));
    }
    if !data.tip_t_ns.is_sorted() {
        let order = stamp_order(&data.tip_t_ns);
        permute(&order, &mut data.tip_t_ns);
        permute(&order, &mut data.tip_log_t_ns);
        permute(&order, &mut data.reference_from_tip);
        data.warnings.push(format!(
            "tip stamps on {} go backwards; analyzed in stamp order",
            wanted.tip_topic
        ));
    }
}

/// Reads a log's samples: into the returned [`LogData`], or, given `sink`,
/// handed to it as they are read (the returned data then has none).
pub(super) fn read_from(
    reader: LogReader,
    path: &Path,
    options: &ReadOptions,
    sink: Option<&mut dyn FnMut(Sample)>,
) -> Result<LogData, AnalyzeError> {
    let Plan {
        robot,
        metadata,
        arm_index,
        wanted,
    } = plan(&reader, path, options)?;
    let mut data = LogData::empty(path, robot, arm_index, options.joints, metadata);
    let every_width = wanted.all_arms.iter().map(Vec::len).sum();
    if sink.is_none() {
        reserve(&mut data, &reader, &wanted, options, every_width);
    }
    let mut gather = Gather {
        wanted: &wanted,
        options,
        sink,
        data,
        n_joints: 0,
        n_tips: 0,
        roles: Default::default(),
        last_role: None,
        seen_topics: BTreeMap::new(),
        names_in_log: None,
        names_seen: None,
        name_index: None,
        all_index: Vec::new(),
        decode_errors: BTreeMap::new(),
        first_log_ns: None,
        q: Vec::with_capacity(wanted.joints.len()),
        every: Vec::with_capacity(every_width),
    };
    // Only these topics are read; a log of ours keeps each topic in chunks of
    // its own, and the chunks of the others are skipped unread.
    let read_topic =
        |topic: &str, _: &str| topic == wanted.joints_topic || topic == wanted.tip_topic || topic == topics::TF_STATIC;
    let report = reader.for_each_message_of(&read_topic, |m| gather.message(m))?;
    gather.finish(report, path)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A read without log times (the tables') whose stamps go backwards is
    /// sorted as a full read is, its log-time columns left empty.
    #[test]
    fn stamps_are_sorted_with_the_log_times_left_out() {
        let robot = cannula_model::Robot::three_arm_tool();
        let mut data = LogData::empty(
            Path::new("t.mcap"),
            robot,
            1,
            super::super::JointSource::Commanded,
            None,
        );
        data.joint_t_ns = vec![30, 10, 20];
        for q in [[3.0; 4], [1.0; 4], [2.0; 4]] {
            data.joint_q.push(&q);
        }
        data.tip_t_ns = vec![25, 15];
        data.reference_from_tip = [2.0, 1.0]
            .map(|x| nalgebra::Isometry3::translation(x, 0.0, 0.0))
            .to_vec();
        let wanted = Wanted {
            joints_topic: "/j".to_owned(),
            tip_topic: "/t".to_owned(),
            joints: Vec::new(),
            all_arms: Vec::new(),
        };
        into_stamp_order(&mut data, &wanted);
        assert_eq!(data.joint_t_ns, [10, 20, 30]);
        assert_eq!(data.joint_q.row(0), [1.0; 4]);
        assert_eq!(data.joint_q.row(2), [3.0; 4]);
        assert_eq!(data.tip_t_ns, [15, 25]);
        assert_eq!(data.reference_from_tip[0].translation.x, 1.0);
        assert!(data.joint_log_t_ns.is_empty() && data.tip_log_t_ns.is_empty());
        assert_eq!(data.warnings.len(), 2, "{:?}", data.warnings);
    }
}
