//! The replay's blueprint: what the viewer opens on.
//!
//! Logged by hand, archetype by archetype, as the SDK's `Blueprint` does
//! (`view/{id}`, `view/{id}/ViewContents`, `container/{id}`, `viewport`),
//! because rerun 0.36's Rust builders cannot set a view's properties: the 3D
//! view's camera (`view/{id}/EyeControls3D`) and the plots' time axis and
//! range (`view/{id}/TimeAxis`, `view/{id}/VisibleTimeRanges`) are only
//! reachable this way.

use super::rerun;
use std::path::Path;

use cannula_model::Robot;
use nalgebra::Vector3;
use rerun::RecordingStream;
use rerun::blueprint::components::{
    AutoViews, ContainerKind, IncludedContent, QueryExpression, RootContainer, ViewClass, VisibleTimeRange,
};
use rerun::external::re_log_types::{BlueprintActivationCommand, LogMsg, RecordingId};
use rerun::external::re_sdk_types::blueprint::archetypes::{
    ContainerBlueprint, EyeControls3D, TimeAxis, ViewBlueprint, ViewContents, ViewportBlueprint, VisibleTimeRanges,
};
use rerun::external::re_sdk_types::blueprint::components::{Eye3DKind, TimeRange as BlueprintTimeRange};
use rerun::external::re_sdk_types::datatypes::{self, TimeInt, TimeRange, TimeRangeBoundary};

use super::{RrdError, err};

/// The timelines a replay logs on (both in ns since the epoch).
pub(super) const TIMELINES: [&str; 2] = ["log_time", "device_time"];

/// What a blueprint needs to know of the log beyond the robot.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Framing {
    /// The log's first and last time per timeline (`log_time`, `device_time`),
    /// ns: the plots show exactly this. `None` for a live view, whose end is
    /// not known: the plots then follow the data.
    pub time_ns: Option<[(i64, i64); 2]>,
    /// The box (base frame, m) of the tracked and modelled tip paths, which
    /// the 3D view opens on; `None`: the arms' reach.
    pub tip_box_m: Option<(Vector3<f64>, Vector3<f64>)>,
    /// The analyzed arm (1-based), whose joints' tab the plots open on; 0:
    /// the first arm's.
    pub arm: usize,
}

/// The smallest box holding `points`.
pub fn bounding_box(points: impl IntoIterator<Item = Vector3<f64>>) -> Option<(Vector3<f64>, Vector3<f64>)> {
    points
        .into_iter()
        .filter(|p| p.iter().all(|v| v.is_finite()))
        .fold(None, |b, p| {
            Some(match b {
                None => (p, p),
                Some((lo, hi)) => (lo.inf(&p), hi.sup(&p)),
            })
        })
}

impl Framing {
    /// The framing of a log read whole and analyzed.
    pub fn of(data: &crate::frames::LogData, analysis: &crate::metrics::LogAnalysis) -> Framing {
        let span = |a: &[i64], b: &[i64]| -> Option<(i64, i64)> {
            let lo = a.first().into_iter().chain(b.first()).min()?;
            let hi = a.last().into_iter().chain(b.last()).max()?;
            Some((*lo, *hi))
        };
        let log = span(&data.joint_log_t_ns, &data.tip_log_t_ns);
        let device = span(&data.joint_t_ns, &data.tip_t_ns);
        let tips = analysis
            .base_from_tip_tracked
            .iter()
            .chain(&analysis.association.base_from_tip_model)
            .map(|g| g.translation.vector);
        Framing {
            time_ns: log.zip(device).map(|(l, d)| [l, d]),
            tip_box_m: bounding_box(tips),
            arm: data.arm,
        }
    }

    /// Of the spans a streamed pass found (`(i64::MAX, i64::MIN)` for none),
    /// the box of the tracked tips, and the analyzed arm.
    pub fn of_spans(spans: [(i64, i64); 2], tip_box_m: Option<(Vector3<f64>, Vector3<f64>)>, arm: usize) -> Framing {
        Framing {
            time_ns: spans.iter().all(|s| s.0 <= s.1).then_some(spans),
            tip_box_m,
            arm,
        }
    }
}

/// A view or container of the layout, with the id its entity path is made of.
enum Node {
    View {
        id: u128,
        class: &'static str,
        name: String,
        origin: String,
        contents: Vec<String>,
        properties: Vec<(&'static str, Vec<rerun::SerializedComponentBatch>)>,
    },
    Container {
        id: u128,
        kind: ContainerKind,
        name: Option<String>,
        children: Vec<Node>,
        /// Of a tab container, the child it opens on.
        active: Option<usize>,
    },
}

/// Hands out the ids of one blueprint: fixed, so that the same log gives
/// the same `.rrd`.
struct Ids(u128);

impl Ids {
    fn next(&mut self) -> u128 {
        self.0 += 1;
        // A version-4, variant-1 UUID's fixed bits, over a counter.
        (0x6361_6e6e_756c_4000_8000_0000_0000_0000u128) | self.0
    }
}

fn uuid_text(id: u128) -> String {
    let h = format!("{id:032x}");
    format!("{}-{}-{}-{}-{}", &h[..8], &h[8..12], &h[12..16], &h[16..20], &h[20..])
}

fn uuid(id: u128) -> datatypes::Uuid {
    datatypes::Uuid {
        bytes: id.to_be_bytes(),
    }
}

impl Node {
    fn path(&self) -> String {
        match self {
            Node::View { id, .. } => format!("view/{}", uuid_text(*id)),
            Node::Container { id, .. } => format!("container/{}", uuid_text(*id)),
        }
    }

    fn id(&self) -> u128 {
        match self {
            Node::View { id, .. } | Node::Container { id, .. } => *id,
        }
    }

    fn log(&self, rec: &RecordingStream) -> rerun::RecordingStreamResult<()> {
        let path = self.path();
        match self {
            Node::View {
                class,
                name,
                origin,
                contents,
                properties,
                ..
            } => {
                rec.log(
                    format!("{path}/ViewContents"),
                    &ViewContents::new(contents.iter().map(|q| QueryExpression(q.clone().into()))),
                )?;
                rec.log(
                    path.clone(),
                    &ViewBlueprint::new(ViewClass((*class).into()))
                        .with_display_name(name.clone())
                        .with_space_origin(origin.clone()),
                )?;
                for (property, batches) in properties {
                    rec.log_serialized_batches(format!("{path}/{property}"), false, batches.iter().cloned())?;
                }
            }
            Node::Container {
                kind,
                name,
                children,
                active,
                ..
            } => {
                for c in children {
                    c.log(rec)?;
                }
                let mut arch = ContainerBlueprint::new(*kind)
                    .with_contents(children.iter().map(|c| IncludedContent(c.path().as_str().into())));
                if let Some(name) = name {
                    arch = arch.with_display_name(name.clone());
                }
                if let Some(child) = active.and_then(|k| children.get(k)) {
                    arch = arch.with_active_tab(child.path().as_str());
                }
                rec.log(path, &arch)?;
            }
        }
        Ok(())
    }
}

/// Where the 3D view's eye starts: looking at the tip paths (or, without a
/// log, the arms' reach) from a little above and to the side, the tool's
/// axis (+z) up, near enough that they fill the view.
pub(super) fn eye(robot: &Robot, framing: &Framing) -> EyeControls3D {
    let (target, half_size) = match framing.tip_box_m {
        Some((lo, hi)) => ((lo + hi) / 2.0, (hi - lo).norm() / 2.0),
        None => {
            let mut points: Vec<Vector3<f64>> = Vec::new();
            for arm in &robot.arms {
                for insertion in [0.0, 1.0] {
                    let q: Vec<f64> = arm
                        .joints
                        .iter()
                        .map(|j| match j.kind {
                            cannula_model::JointKind::Insertion => j.min + insertion * (j.max - j.min),
                            _ => 0.0,
                        })
                        .collect();
                    points.push(arm.kinematics().tip_pose(&q).translation.vector);
                }
            }
            match bounding_box(points) {
                Some((lo, hi)) => ((lo + hi) / 2.0, (hi - lo).norm() / 2.0),
                None => (Vector3::new(0.0, 0.0, robot.tool.l_s_m), 0.02),
            }
        }
    };
    // A few mm around the paths, so that the arms' ends show too.
    let radius = half_size.max(0.004) + 0.008;
    let position = target + Vector3::new(1.0, -1.3, 0.45).normalize() * radius * 2.6;
    let mm = |p: Vector3<f64>| [(p.x * 1e3) as f32, (p.y * 1e3) as f32, (p.z * 1e3) as f32];
    EyeControls3D::new()
        .with_kind(Eye3DKind::Orbital)
        .with_position(mm(position))
        .with_look_target(mm(target))
        .with_eye_up([0.0f32, 0.0, 1.0])
}

/// The plots' time axis: the log's span of stamps (`device_time`, the
/// timeline the viewer opens on; on our logs receive times differ from the
/// stamps by the transport's few ms).
fn time_axis(framing: &Framing) -> Option<TimeAxis> {
    let [_, (start, end)] = framing.time_ns?;
    Some(TimeAxis::new().with_view_range(BlueprintTimeRange(TimeRange {
        start: TimeRangeBoundary::Absolute(TimeInt(start)),
        end: TimeRangeBoundary::Absolute(TimeInt(end.max(start))),
    })))
}

/// The data the plots query: the log's, on each timeline.
fn time_ranges(framing: &Framing) -> Option<VisibleTimeRanges> {
    let ranges = framing.time_ns?;
    Some(VisibleTimeRanges::new(TIMELINES.iter().zip(ranges).map(
        |(timeline, (start, end))| {
            VisibleTimeRange(datatypes::VisibleTimeRange {
                timeline: (*timeline).into(),
                range: TimeRange {
                    start: TimeRangeBoundary::Absolute(TimeInt(start)),
                    end: TimeRangeBoundary::Absolute(TimeInt(end.max(start))),
                },
            })
        },
    )))
}

/// The replay's layout: the 3D view beside the plots; the tip in one plot per
/// axis (tracked, model and, with a calibration, calibrated), the errors, and
/// each arm's joints in two plots (mm and degrees), one tab per arm.
fn layout(robot: &Robot, framing: &Framing) -> Node {
    let mut ids = Ids(0);
    let mut time: Vec<(&'static str, Vec<rerun::SerializedComponentBatch>)> = Vec::new();
    if let Some(r) = time_ranges(framing) {
        time.push(("VisibleTimeRanges", rerun::AsComponents::as_serialized_batches(&r)));
    }
    if let Some(a) = time_axis(framing) {
        time.push(("TimeAxis", rerun::AsComponents::as_serialized_batches(&a)));
    }
    let plot = |ids: &mut Ids, name: String, origin: &str, contents: Vec<String>| Node::View {
        id: ids.next(),
        class: "TimeSeries",
        name,
        origin: origin.to_owned(),
        contents,
        properties: time.clone(),
    };
    let tip: Vec<Node> = ["x", "y", "z"]
        .into_iter()
        .map(|axis| {
            plot(
                &mut ids,
                format!("tip {axis} (mm)"),
                &format!("/plots/tip/{axis}"),
                vec!["$origin/**".into()],
            )
        })
        .collect();
    let error = plot(&mut ids, "error (mm)".into(), "/plots/error", vec!["$origin/**".into()]);
    let arms: Vec<Node> = robot
        .arms
        .iter()
        .map(|arm| {
            let mut plots = Vec::new();
            for unit in ["mm", "deg"] {
                if arm.joints.iter().any(|j| j.kind.display_unit() == unit) {
                    let contents = vec![format!("+ /{}", super::arms::joints_entity(arm.index, unit))];
                    plots.push(plot(
                        &mut ids,
                        format!("arm {} joints ({unit})", arm.index),
                        "/",
                        contents,
                    ));
                }
            }
            Node::Container {
                id: ids.next(),
                kind: ContainerKind::Horizontal,
                name: Some(format!("arm {}", arm.index)),
                children: plots,
                active: None,
            }
        })
        .collect();
    let table = Node::View {
        id: ids.next(),
        class: "TextDocument",
        name: "error table".into(),
        origin: "/errors/table".into(),
        contents: vec!["$origin/**".into()],
        properties: Vec::new(),
    };
    let container = |ids: &mut Ids, kind, children| Node::Container {
        id: ids.next(),
        kind,
        name: None,
        children,
        active: None,
    };
    let tip_row = container(&mut ids, ContainerKind::Horizontal, tip);
    // The tabs open on the analyzed arm's joints.
    let analyzed = robot.arms.iter().position(|a| a.index == framing.arm);
    let mut arm_tabs = container(&mut ids, ContainerKind::Tabs, arms);
    if let Node::Container { active, .. } = &mut arm_tabs {
        *active = analyzed;
    }
    let plots = container(&mut ids, ContainerKind::Vertical, vec![tip_row, error, arm_tabs, table]);
    let scene = Node::View {
        id: ids.next(),
        class: "3D",
        name: "robot (mm)".into(),
        origin: "/world".into(),
        contents: vec!["$origin/**".into()],
        properties: vec![(
            "EyeControls3D",
            rerun::AsComponents::as_serialized_batches(&eye(robot, framing)),
        )],
    };
    container(&mut ids, ContainerKind::Horizontal, vec![scene, plots])
}

/// The blueprint's messages, as the SDK's `Blueprint::send` makes them.
fn blueprint_messages(
    app: rerun::ApplicationId,
    robot: &Robot,
    framing: &Framing,
) -> rerun::RecordingStreamResult<Vec<LogMsg>> {
    let (rec, storage) = rerun::RecordingStreamBuilder::new(app)
        .recording_id(RecordingId::random())
        .blueprint()
        .memory()?;
    // The viewer tells blueprint data by this timeline.
    rec.set_time_sequence("blueprint", 0);
    let root = layout(robot, framing);
    root.log(&rec)?;
    rec.log(
        "viewport",
        &ViewportBlueprint::new()
            .with_root_container(RootContainer(uuid(root.id())))
            .with_auto_views(AutoViews(false.into())),
    )?;
    Ok(storage.take())
}

pub(super) fn send_blueprint(
    rec: &RecordingStream,
    robot: &Robot,
    framing: &Framing,
    path: &Path,
) -> Result<(), RrdError> {
    // The blueprint goes with the recording's application, as the SDK's does.
    let app = rec
        .store_info()
        .map_or_else(|| rerun::ApplicationId::from("cannula"), |i| i.application_id().clone());
    let msgs = blueprint_messages(app, robot, framing).map_err(|e| err(path)(e.to_string()))?;
    let Some(blueprint_id) = msgs.first().map(|m| m.store_id().clone()) else {
        return Err(err(path)("the blueprint came out empty".into()));
    };
    rec.send_blueprint(
        msgs,
        BlueprintActivationCommand {
            blueprint_id,
            make_active: true,
            make_default: true,
        },
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_are_uuid_text_of_version_4() {
        let mut ids = Ids(0);
        let a = uuid_text(ids.next());
        assert_eq!(a.len(), 36);
        assert_eq!(&a[14..15], "4", "{a}");
        assert!(matches!(&a[19..20], "8" | "9" | "a" | "b"), "{a}");
        assert_ne!(a, uuid_text(ids.next()));
    }

    #[test]
    fn the_eye_looks_at_the_arms_from_outside_their_reach() {
        let robot = Robot::three_arm_tool();
        let e = eye(&robot, &Framing::default());
        let read = |b: &Option<rerun::SerializedComponentBatch>| -> Vec<f32> {
            let array = b.as_ref().unwrap().array.clone();
            let list = array
                .as_any()
                .downcast_ref::<rerun::external::arrow::array::FixedSizeListArray>()
                .unwrap()
                .value(0);
            let values = list
                .as_any()
                .downcast_ref::<rerun::external::arrow::array::Float32Array>()
                .unwrap();
            values.values().to_vec()
        };
        let target = read(&e.look_target);
        let position = read(&e.position);
        // The target is on the tool's axis, between the arms' tips at no and
        // at full insertion (mm).
        let tip_z = |insertion: f64| {
            robot.arms[0]
                .kinematics()
                .tip_pose(&[insertion, 0.0, 0.0, 0.0])
                .translation
                .z
                * 1e3
        };
        let (low, high) = (tip_z(0.0) as f32, tip_z(robot.arms[0].joints[0].max) as f32);
        assert!(target[2] > low && target[2] < high, "{target:?} outside {low}..{high}");
        assert!(target[0].hypot(target[1]) < 1.0, "{target:?}");
        let d: f32 = target
            .iter()
            .zip(&position)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f32>()
            .sqrt();
        assert!((60.0..400.0).contains(&d), "eye {d} mm from the target");
        assert!(position[2] > target[2], "the eye is above the target");
    }
}
