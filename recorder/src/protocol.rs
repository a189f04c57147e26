//! Experiment protocols (paper Section IV): timed waypoints per joint of one
//! arm, with named segments so that tables can be cut by them. Built in, or
//! loaded from a TOML file.
//!
//! Every protocol starts and ends at rest at home: `home` registration averages
//! the tracked tip over the first rest.

use std::collections::BTreeMap;
use std::ops::Range;
use std::path::Path;

use cannula_model::{JointKind, Robot};
use serde::Deserialize;
use toml::Spanned;

pub use cannula_schema::ProtocolSegment as Segment;

/// Tip waypoints this close (m) to where the joints before put the tip keep them.
pub const TIP_SAME_M: f64 = 1e-6;

/// Seconds at rest at home at the start and end of every built-in protocol.
pub const REST_S: f64 = 10.0;

/// A protocol: waypoints `(t_s, value_si)` per joint of one arm.
#[derive(Debug, Clone, PartialEq)]
pub struct Protocol {
    pub name: String,
    pub description: String,
    /// The arm it drives, 1-based (overridable with `--arm`).
    pub arm: usize,
    /// Joint name → waypoints (t in s, value in SI), times increasing.
    pub waypoints: BTreeMap<String, Vec<(f64, f64)>>,
    pub segments: Vec<Segment>,
    pub duration_s: f64,
    /// Tip waypoints (`tip_mm` in a file), base frame, m; turned into every
    /// joint's waypoints by [`Protocol::resolve_tips`] for the robot and arm.
    pub tip_waypoints: Vec<TipWaypoint>,
}

/// One `tip_mm` waypoint of a protocol file.
#[derive(Debug, Clone, PartialEq)]
pub struct TipWaypoint {
    pub t_s: f64,
    /// Tip position in the robot base frame, m.
    pub position_m: [f64; 3],
    /// Where the file gives it (`file:line:column`).
    pub at: String,
}

/// A protocol file that could not be loaded, or a protocol that does not fit the robot.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ProtocolError {
    #[error("{source_name}:{line}:{column}: {key}: {message}")]
    File {
        source_name: String,
        line: usize,
        column: usize,
        key: String,
        message: String,
    },
    #[error("cannot read protocol file {path}: {reason}")]
    Io { path: String, reason: String },
    #[error("unknown protocol `{name}` (built in: {available}; or give a .toml file)")]
    Unknown { name: String, available: String },
    #[error("protocol {protocol}: arm {arm} has no joint `{joint}` (it has: {available})")]
    NoSuchJoint {
        protocol: String,
        arm: usize,
        joint: String,
        available: String,
    },
    #[error(
        "{at}: tip_mm: the waypoint at {t_s} s, ({:.3}, {:.3}, {:.3}) mm, is out of reach of arm {arm}; the nearest point found is ({:.3}, {:.3}, {:.3}) mm, {distance_mm:.3} mm away",
        target_mm[0], target_mm[1], target_mm[2], nearest_mm[0], nearest_mm[1], nearest_mm[2]
    )]
    OutOfReach {
        at: String,
        t_s: f64,
        arm: usize,
        target_mm: [f64; 3],
        nearest_mm: [f64; 3],
        distance_mm: f64,
    },
    #[error("protocol {protocol}: {source}")]
    Limits {
        protocol: String,
        source: cannula_model::ModelError,
    },
}

impl Protocol {
    /// The commanded value of `joint` at time `t_s`: linear between waypoints,
    /// held before the first and after the last; zero for joints not named.
    pub fn value(&self, joint: &str, t_s: f64) -> f64 {
        self.waypoints.get(joint).map_or(0.0, |w| interpolate(w, t_s))
    }

    /// Turns the tip waypoints into waypoints of every joint of the arm, by
    /// position IK within the limits, each from the one before (the first
    /// from home), so that the joints move as little as they can between
    /// them. Between waypoints the joints, not the tip, move linearly. A
    /// waypoint out of reach is refused with its time and place in the file.
    pub fn resolve_tips(&mut self, robot: &Robot) -> Result<(), ProtocolError> {
        if self.tip_waypoints.is_empty() {
            return Ok(());
        }
        let arm = robot.arm(self.arm).map_err(|source| ProtocolError::Limits {
            protocol: self.name.clone(),
            source,
        })?;
        let solver = cannula_model::ik::IkSolver::new(arm, cannula_model::ik::IkOptions::default()).map_err(|e| {
            ProtocolError::Io {
                path: self.name.clone(),
                reason: e.to_string(),
            }
        })?;
        let mut from = solver.home();
        let mut joints: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
        for w in &self.tip_waypoints {
            let target = nalgebra::Vector3::from(w.position_m);
            // A waypoint within a micrometre of where the joints before put
            // the tip (a rest, or home typed to 3 decimals) keeps them: near
            // the straight pose, reaching it exactly could take any rotation.
            // Home's tip likewise is home, so that a protocol can end at rest there.
            let home = solver.home();
            let kept = [&from, &home]
                .into_iter()
                .find(|q| (arm.kinematics().tip_pose(q).translation.vector - target).norm() <= TIP_SAME_M)
                .cloned();
            if let Some(q) = kept {
                for (j, v) in arm.joints.iter().zip(&q) {
                    joints.entry(j.name.clone()).or_default().push((w.t_s, *v));
                }
                from = q;
                continue;
            }
            let s = solver.solve(target, Some(&from)).map_err(|e| ProtocolError::Io {
                path: w.at.clone(),
                reason: e.to_string(),
            })?;
            if !s.reached {
                return Err(ProtocolError::OutOfReach {
                    at: w.at.clone(),
                    t_s: w.t_s,
                    arm: arm.index,
                    target_mm: w.position_m.map(|v| v * 1e3),
                    nearest_mm: [s.position_m.x * 1e3, s.position_m.y * 1e3, s.position_m.z * 1e3],
                    distance_mm: s.residual_m * 1e3,
                });
            }
            for (j, v) in arm.joints.iter().zip(&s.q) {
                joints.entry(j.name.clone()).or_default().push((w.t_s, *v));
            }
            from = s.q;
        }
        self.waypoints = joints;
        Ok(())
    }

    /// Checks that the arm exists, has every joint named, and every waypoint
    /// is within the joint's limits.
    pub fn check(&self, robot: &Robot) -> Result<(), ProtocolError> {
        let arm = robot.arm(self.arm).map_err(|source| ProtocolError::Limits {
            protocol: self.name.clone(),
            source,
        })?;
        for (joint, points) in &self.waypoints {
            let Some(i) = arm.joint_index(joint) else {
                return Err(ProtocolError::NoSuchJoint {
                    protocol: self.name.clone(),
                    arm: self.arm,
                    joint: joint.clone(),
                    available: arm.joint_names().join(", "),
                });
            };
            for &(_, v) in points {
                let mut q = vec![0.0; arm.joints.len()];
                q[i] = v;
                // Other joints at zero may themselves be outside a limit that
                // excludes zero; clamp them so only this joint is judged.
                for (k, j) in arm.joints.iter().enumerate() {
                    if k != i {
                        q[k] = q[k].clamp(j.min, j.max);
                    }
                }
                arm.check_limits(&q).map_err(|source| ProtocolError::Limits {
                    protocol: self.name.clone(),
                    source,
                })?;
            }
        }
        Ok(())
    }
}

fn interpolate(points: &[(f64, f64)], t: f64) -> f64 {
    match points {
        [] => 0.0,
        [(_, v)] => *v,
        _ => {
            if t <= points[0].0 {
                return points[0].1;
            }
            let i = points.partition_point(|&(ti, _)| ti <= t);
            if i >= points.len() {
                return points[points.len() - 1].1;
            }
            let (t0, v0) = points[i - 1];
            let (t1, v1) = points[i];
            v0 + (v1 - v0) * (t - t0) / (t1 - t0)
        }
    }
}

/// Builds a protocol from segments, each moving some joints linearly to
/// targets over its span (SI), starting and ending with [`REST_S`] at home.
struct Builder {
    t: f64,
    current: BTreeMap<String, f64>,
    waypoints: BTreeMap<String, Vec<(f64, f64)>>,
    segments: Vec<Segment>,
}

impl Builder {
    fn new(joints: &[&str]) -> Builder {
        let mut b = Builder {
            t: 0.0,
            current: BTreeMap::new(),
            waypoints: BTreeMap::new(),
            segments: Vec::new(),
        };
        for j in joints {
            b.current.insert((*j).to_owned(), 0.0);
            b.waypoints.insert((*j).to_owned(), vec![(0.0, 0.0)]);
        }
        b.segment("rest", REST_S, &[]);
        b
    }

    /// A segment of `duration` s in which the joints in `moves` go linearly
    /// from where they are to their targets over the first `ramp` part and hold.
    fn segment_with_ramp(&mut self, name: &str, duration: f64, ramp: f64, moves: &[(&str, f64)]) {
        let start = self.t;
        for (joint, target) in moves {
            let from = self.current.get(*joint).copied().unwrap_or(0.0);
            let w = self
                .waypoints
                .entry((*joint).to_owned())
                .or_insert_with(|| vec![(0.0, 0.0)]);
            if w.last().is_some_and(|&(t, _)| t < start) {
                w.push((start, from));
            }
            w.push((start + ramp, *target));
            self.current.insert((*joint).to_owned(), *target);
        }
        self.t += duration;
        self.segments.push(Segment {
            name: name.to_owned(),
            start_s: start,
            end_s: self.t,
        });
    }

    fn segment(&mut self, name: &str, duration: f64, moves: &[(&str, f64)]) {
        self.segment_with_ramp(name, duration, duration, moves);
    }

    fn finish(mut self, name: &str, description: &str) -> Protocol {
        let homes: Vec<(String, f64)> = self
            .current
            .iter()
            .filter(|(_, v)| **v != 0.0)
            .map(|(k, _)| (k.clone(), 0.0))
            .collect();
        if !homes.is_empty() {
            let moves: Vec<(&str, f64)> = homes.iter().map(|(k, v)| (k.as_str(), *v)).collect();
            self.segment("home", 10.0, &moves);
        }
        self.segment("rest-end", REST_S, &[]);
        for w in self.waypoints.values_mut() {
            w.push((self.t, w.last().map_or(0.0, |p| p.1)));
            w.dedup_by(|a, b| a.0 == b.0 && a.1 == b.1);
        }
        Protocol {
            name: name.to_owned(),
            description: description.to_owned(),
            arm: 1,
            waypoints: self.waypoints,
            segments: self.segments,
            duration_s: self.t,
            tip_waypoints: Vec::new(),
        }
    }
}

const JOINTS: [&str; 4] = ["insertion", "rotation", "proximal", "distal"];

fn sweep(name: &str, description: &str, joint: &str, amplitude: f64, cycles: usize, half_period_s: f64) -> Protocol {
    let mut b = Builder::new(&JOINTS);
    for c in 1..=cycles {
        b.segment(&format!("cycle-{c}-up"), half_period_s, &[(joint, amplitude)]);
        b.segment(&format!("cycle-{c}-down"), half_period_s, &[(joint, 0.0)]);
    }
    b.finish(name, description)
}

fn steps(name: &str, description: &str, joint: &str, targets: &[(f64, &str)]) -> Protocol {
    let mut b = Builder::new(&JOINTS);
    for (value, label) in targets {
        b.segment_with_ramp(label, 30.0, 10.0, &[(joint, *value)]);
        b.segment_with_ramp(&format!("{label}-return"), 20.0, 10.0, &[(joint, 0.0)]);
    }
    b.finish(name, description)
}

/// The built-in protocols, in the order `cannula protocols` lists them.
pub fn builtin() -> Vec<Protocol> {
    let deg = f64::to_radians;
    let mm = |v: f64| v * 1e-3;
    let mut out = vec![
        sweep(
            "proximal-sweep",
            "static model: proximal 0→30°→0, four cycles",
            "proximal",
            deg(30.0),
            4,
            20.0,
        ),
        sweep(
            "distal-sweep",
            "static model: distal 0→60°→0, four cycles",
            "distal",
            deg(60.0),
            4,
            20.0,
        ),
        sweep(
            "rotation-sweep",
            "static model: rotation 0→360°→0, three cycles",
            "rotation",
            deg(360.0),
            3,
            40.0,
        ),
        sweep(
            "insertion-sweep",
            "static model: insertion 0→40 mm→0, three cycles",
            "insertion",
            mm(40.0),
            3,
            20.0,
        ),
        steps(
            "fk-proximal",
            "FK steps: proximal at 5, 15, 25°",
            "proximal",
            &[(deg(5.0), "5deg"), (deg(15.0), "15deg"), (deg(25.0), "25deg")],
        ),
        steps(
            "fk-distal",
            "FK steps: distal at 5, 15, 25°",
            "distal",
            &[(deg(5.0), "5deg"), (deg(15.0), "15deg"), (deg(25.0), "25deg")],
        ),
        steps(
            "fk-rotation",
            "FK steps: rotation at 5, 15, 25°",
            "rotation",
            &[(deg(5.0), "5deg"), (deg(15.0), "15deg"), (deg(25.0), "25deg")],
        ),
        steps(
            "fk-insertion",
            "FK steps: insertion at 5, 15, 25 mm",
            "insertion",
            &[(mm(5.0), "5mm"), (mm(15.0), "15mm"), (mm(25.0), "25mm")],
        ),
    ];
    // The paper's combined run: 10 mm insertion, 8° proximal, 50° distal, 90°
    // rotation, applied in turn, 620 s in all.
    let mut b = Builder::new(&JOINTS);
    b.segment_with_ramp("insertion", 120.0, 40.0, &[("insertion", mm(10.0))]);
    b.segment_with_ramp("proximal", 120.0, 40.0, &[("proximal", deg(8.0))]);
    b.segment_with_ramp("distal", 120.0, 40.0, &[("distal", deg(50.0))]);
    b.segment_with_ramp("rotation", 120.0, 40.0, &[("rotation", deg(90.0))]);
    b.segment_with_ramp(
        "return",
        120.0,
        60.0,
        &[
            ("insertion", 0.0),
            ("proximal", 0.0),
            ("distal", 0.0),
            ("rotation", 0.0),
        ],
    );
    out.push(b.finish(
        "combined",
        "the paper's 620 s combined run: 10 mm, 8°, 50°, 90° applied in turn",
    ));
    // A workspace sweep: full rotations at a few insertion and bend settings.
    let mut b = Builder::new(&JOINTS);
    for (i, (ins, prox, dist)) in [(20.0, 0.0, 60.0), (20.0, 30.0, -75.0), (40.0, 15.0, 30.0)]
        .iter()
        .enumerate()
    {
        b.segment(
            &format!("pose-{}", i + 1),
            20.0,
            &[
                ("insertion", mm(*ins)),
                ("proximal", deg(*prox)),
                ("distal", deg(*dist)),
            ],
        );
        b.segment(&format!("spin-{}", i + 1), 60.0, &[("rotation", deg(360.0))]);
        b.segment(&format!("unspin-{}", i + 1), 20.0, &[("rotation", 0.0)]);
    }
    out.push(b.finish("workspace-sweep", "full rotations at three insertion and bend settings"));
    out
}

/// A built-in protocol by name, or a protocol file by path (anything ending
/// in `.toml` or naming an existing file).
pub fn resolve(name_or_path: &str) -> Result<Protocol, ProtocolError> {
    if let Some(p) = builtin().into_iter().find(|p| p.name == name_or_path) {
        return Ok(p);
    }
    let path = Path::new(name_or_path);
    if name_or_path.ends_with(".toml") || path.exists() {
        let text = std::fs::read_to_string(path).map_err(|e| ProtocolError::Io {
            path: name_or_path.to_owned(),
            reason: e.to_string(),
        })?;
        return from_toml_str(&text, name_or_path);
    }
    Err(ProtocolError::Unknown {
        name: name_or_path.to_owned(),
        available: builtin().iter().map(|p| p.name.clone()).collect::<Vec<_>>().join(", "),
    })
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawProtocol {
    name: Option<String>,
    description: Option<String>,
    arm: Option<Spanned<i64>>,
    /// `<joint>_<unit>` → `[[t_s, value], ...]`, unit `mm` or `deg` (or SI `m`, `rad`).
    joints: Option<Spanned<BTreeMap<Spanned<String>, Spanned<RawWaypoints>>>>,
    /// `[[t_s, x, y, z], ...]`: the tip in the base frame, mm.
    tip_mm: Option<Spanned<RawWaypoints>>,
    #[serde(default)]
    segment: Vec<Spanned<RawSegment>>,
}

/// `[[t_s, value], ...]`, each waypoint with its span.
type RawWaypoints = Vec<Spanned<Vec<f64>>>;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSegment {
    name: Spanned<String>,
    start_s: Spanned<f64>,
    end_s: Spanned<f64>,
}

/// Parses a protocol file:
///
/// ```toml
/// name = "my-protocol"
/// arm = 1
/// [joints]
/// proximal_deg = [[0, 0], [10, 0], [30, 20], [50, 0], [60, 0]]   # [t_s, value]
/// [[segment]]
/// name = "bend"
/// start_s = 10
/// end_s = 50
/// ```
pub fn from_toml_str(text: &str, source_name: &str) -> Result<Protocol, ProtocolError> {
    let locate = |span: &Range<usize>| -> (usize, usize) {
        let offset = span.start.min(text.len());
        let before = &text.as_bytes()[..offset];
        let line = before.iter().filter(|&&b| b == b'\n').count() + 1;
        (
            line,
            offset - before.iter().rposition(|&b| b == b'\n').map_or(0, |p| p + 1) + 1,
        )
    };
    let err = |span: Range<usize>, key: &str, message: String| {
        let (line, column) = locate(&span);
        ProtocolError::File {
            source_name: source_name.to_owned(),
            line,
            column,
            key: key.to_owned(),
            message,
        }
    };
    let raw: RawProtocol = toml::from_str(text).map_err(|e| {
        let span = e.span().unwrap_or(0..0);
        let key = cannula_model::toml_error_key(text, span.start, e.message());
        err(span, &key, e.message().to_owned())
    })?;
    let arm = match &raw.arm {
        Some(a) if *a.get_ref() >= 1 => *a.get_ref() as usize,
        Some(a) => return Err(err(a.span(), "arm", format!("must be 1 or more, got {}", a.get_ref()))),
        None => 1,
    };
    let mut waypoints = BTreeMap::new();
    let mut duration: f64 = 0.0;
    let empty = Spanned::new(0..0, BTreeMap::new());
    let joints = raw.joints.as_ref().unwrap_or(&empty);
    let tip_waypoints = match &raw.tip_mm {
        None => Vec::new(),
        Some(points) => {
            if !joints.get_ref().is_empty() {
                return Err(err(
                    points.span(),
                    "tip_mm",
                    "sets every joint of the arm by IK: give either tip_mm or [joints], not both".to_owned(),
                ));
            }
            let at = |span: &Range<usize>| {
                let (line, column) = locate(span);
                format!("{source_name}:{line}:{column}")
            };
            tip_waypoints_of(points, &err, &at)?
        }
    };
    if let Some(last) = tip_waypoints.last() {
        duration = last.t_s;
    } else if joints.get_ref().is_empty() {
        return Err(err(
            joints.span(),
            "joints",
            "names no joint (give [joints] or tip_mm)".to_owned(),
        ));
    }
    for (key, points) in joints.get_ref() {
        let k = key.get_ref();
        let key_name = format!("joints.{k}");
        let (joint, scale): (&str, fn(f64) -> f64) = if let Some(j) = k.strip_suffix("_mm") {
            (j, |v| JointKind::Insertion.from_display(v))
        } else if let Some(j) = k.strip_suffix("_deg") {
            (j, f64::to_radians)
        } else if let Some(j) = k.strip_suffix("_rad") {
            (j, |v| v)
        } else if let Some(j) = k.strip_suffix("_m") {
            (j, |v| v)
        } else {
            return Err(err(
                key.span(),
                &key_name,
                "must end in its unit: _mm, _deg, _m or _rad".to_owned(),
            ));
        };
        let mut list: Vec<(f64, f64)> = Vec::with_capacity(points.get_ref().len());
        if points.get_ref().is_empty() {
            return Err(err(points.span(), &key_name, "has no waypoints".to_owned()));
        }
        for p in points.get_ref() {
            let &[t, v] = p.get_ref().as_slice() else {
                return Err(err(
                    p.span(),
                    &key_name,
                    format!("each waypoint is [t_s, value], got {} numbers", p.get_ref().len()),
                ));
            };
            if !(t.is_finite() && v.is_finite()) || t < 0.0 {
                return Err(err(
                    p.span(),
                    &key_name,
                    format!("waypoint [{t}, {v}]: time must be ≥ 0 and both finite"),
                ));
            }
            if let Some(&(prev, _)) = list.last()
                && t <= prev
            {
                return Err(err(
                    p.span(),
                    &key_name,
                    format!("waypoint times must increase: {t} s comes after {prev} s"),
                ));
            }
            list.push((t, scale(v)));
        }
        duration = duration.max(list.last().map_or(0.0, |p| p.0));
        if waypoints.insert(joint.to_owned(), list).is_some() {
            return Err(err(key.span(), &key_name, format!("joint `{joint}` is given twice")));
        }
    }
    let mut segments = Vec::new();
    for s in &raw.segment {
        let s = s.get_ref();
        let (a, b) = (*s.start_s.get_ref(), *s.end_s.get_ref());
        if !(a.is_finite() && b.is_finite()) || a < 0.0 || b <= a {
            return Err(err(
                s.start_s.span(),
                "segment.start_s",
                format!(
                    "segment `{}` must have 0 ≤ start_s < end_s, got {a} .. {b}",
                    s.name.get_ref()
                ),
            ));
        }
        if b > duration + 1e-9 {
            return Err(err(
                s.end_s.span(),
                "segment.end_s",
                format!(
                    "segment `{}` ends at {b} s, after the last waypoint at {duration} s",
                    s.name.get_ref()
                ),
            ));
        }
        segments.push(Segment {
            name: s.name.get_ref().clone(),
            start_s: a,
            end_s: b,
        });
    }
    if duration <= 0.0 {
        return Err(err(
            joints.span(),
            "joints",
            "the protocol has no duration (all waypoints at t = 0)".to_owned(),
        ));
    }
    let name = raw.name.unwrap_or_else(|| {
        Path::new(source_name)
            .file_stem()
            .map_or_else(|| source_name.to_owned(), |s| s.to_string_lossy().into_owned())
    });
    Ok(Protocol {
        name,
        description: raw.description.unwrap_or_default(),
        arm,
        waypoints,
        segments,
        duration_s: duration,
        tip_waypoints,
    })
}

/// The `tip_mm` waypoints: `[t_s, x, y, z]`, times increasing, mm to m.
fn tip_waypoints_of(
    points: &Spanned<RawWaypoints>,
    err: &dyn Fn(Range<usize>, &str, String) -> ProtocolError,
    at: &dyn Fn(&Range<usize>) -> String,
) -> Result<Vec<TipWaypoint>, ProtocolError> {
    if points.get_ref().is_empty() {
        return Err(err(points.span(), "tip_mm", "has no waypoints".to_owned()));
    }
    let mut out: Vec<TipWaypoint> = Vec::new();
    for p in points.get_ref() {
        let &[t, x, y, z] = p.get_ref().as_slice() else {
            return Err(err(
                p.span(),
                "tip_mm",
                format!(
                    "each waypoint is [t_s, x, y, z] (mm), got {} numbers",
                    p.get_ref().len()
                ),
            ));
        };
        if ![t, x, y, z].iter().all(|v| v.is_finite()) || t < 0.0 {
            return Err(err(
                p.span(),
                "tip_mm",
                format!("waypoint [{t}, {x}, {y}, {z}]: time must be ≥ 0 and all finite"),
            ));
        }
        if let Some(prev) = out.last()
            && t <= prev.t_s
        {
            return Err(err(
                p.span(),
                "tip_mm",
                format!("waypoint times must increase: {t} s comes after {} s", prev.t_s),
            ));
        }
        out.push(TipWaypoint {
            t_s: t,
            position_m: [x * 1e-3, y * 1e-3, z * 1e-3],
            at: at(&p.span()),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn combined_lasts_620_s_and_rests_at_both_ends() {
        let p = builtin().into_iter().find(|p| p.name == "combined").unwrap();
        assert!((p.duration_s - 620.0).abs() < 1e-9, "{}", p.duration_s);
        for j in JOINTS {
            assert_eq!(p.value(j, 0.0), 0.0);
            assert_eq!(p.value(j, REST_S), 0.0);
            assert_eq!(p.value(j, 615.0), 0.0);
        }
        assert!((p.value("insertion", 130.0) - 0.010).abs() < 1e-12);
        assert!((p.value("distal", 400.0) - 50f64.to_radians()).abs() < 1e-12);
        assert!((p.value("rotation", 480.0) - 90f64.to_radians()).abs() < 1e-12);
        let names: Vec<&str> = p.segments.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "rest",
                "insertion",
                "proximal",
                "distal",
                "rotation",
                "return",
                "rest-end"
            ]
        );
    }

    #[test]
    fn every_builtin_fits_the_three_arm_tool() {
        let robot = Robot::three_arm_tool();
        for p in builtin() {
            p.check(&robot).unwrap_or_else(|e| panic!("{}: {e}", p.name));
            assert!(
                p.segments.first().is_some_and(|s| s.name == "rest" && s.end_s >= 5.0),
                "{}",
                p.name
            );
            assert!(p.segments.windows(2).all(|w| w[0].end_s == w[1].start_s), "{}", p.name);
        }
    }

    #[test]
    fn protocol_file_round_trip_and_errors() {
        let text = "name = \"t\"\n[joints]\nproximal_deg = [[0, 0], [10, 0], [30, 20], [40, 0]]\n[[segment]]\nname = \"bend\"\nstart_s = 10\nend_s = 40\n";
        let p = from_toml_str(text, "t.toml").unwrap();
        assert!((p.value("proximal", 20.0) - 10f64.to_radians()).abs() < 1e-12);
        assert_eq!(p.duration_s, 40.0);
        let bad = |t: &str| from_toml_str(t, "bad.toml").unwrap_err().to_string();
        assert!(bad("[joints]\nproximal = [[0, 0]]\n").contains("bad.toml:2:1: joints.proximal: must end in its unit"));
        assert!(bad("[joints]\nproximal_deg = [[0, 0], [0, 1]]\n").contains("must increase"));
        assert!(bad("[joints]\nproximal_deg = [[0, 0, 3]]\n").contains("[t_s, value]"));
        assert!(
            bad("colour = 1\n[joints]\nproximal_deg = [[0, 0], [1, 1]]\n")
                .contains("bad.toml:1:1: colour: unknown field")
        );
        assert!(
            bad("[joints]\nproximal_deg = [[0, 0], [1, 1]]\n[[segment]]\nname = \"x\"\nstart_s = 0\nend_s = 5\n")
                .contains("after the last waypoint")
        );
        let robot = Robot::three_arm_tool();
        let p = from_toml_str("[joints]\nproximal_deg = [[0, 0], [1, 45]]\n", "x.toml").unwrap();
        assert!(
            p.check(&robot)
                .unwrap_err()
                .to_string()
                .contains("proximal = 45° is outside its limits 0° .. 30°")
        );
        let p = from_toml_str("[joints]\nelbow_deg = [[0, 0], [1, 4]]\n", "x.toml").unwrap();
        assert!(p.check(&robot).unwrap_err().to_string().contains("no joint `elbow`"));
    }
}

/// Reads a CSV of timed joint commands: a header `t_s,<joint>,...` where each
/// joint is a name of arm `arm` (`distal`) or `arm{j}/{name}`, then rows of
/// time (s, increasing) and values (SI). An empty cell leaves that joint's
/// waypoints alone. Values are linear between rows, as protocol waypoints are.
/// Values outside the joint limits are kept here: the recorder refuses them
/// when their time comes, and logs them.
pub fn from_csv_str(text: &str, source_name: &str, arm: usize) -> Result<Protocol, ProtocolError> {
    let err = |line: usize, column: usize, key: &str, message: String| ProtocolError::File {
        source_name: source_name.to_owned(),
        line,
        column,
        key: key.to_owned(),
        message,
    };
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#'));
    let Some((hl, header)) = lines.next() else {
        return Err(err(
            1,
            1,
            "header",
            "empty file; expected a header t_s,<joint>,...".into(),
        ));
    };
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    if cols.first() != Some(&"t_s") {
        return Err(err(
            hl + 1,
            1,
            "t_s",
            format!("the first column must be t_s, got `{}`", cols[0]),
        ));
    }
    let mut joints = Vec::new();
    for (c, name) in cols.iter().enumerate().skip(1) {
        let joint = match name.split_once('/') {
            Some((a, j)) if a == format!("arm{arm}") => j.to_owned(),
            Some((a, _)) => {
                return Err(err(
                    hl + 1,
                    c + 1,
                    name,
                    format!("column of `{a}`, but the commands drive arm{arm}"),
                ));
            }
            None if !name.is_empty() => (*name).to_owned(),
            None => return Err(err(hl + 1, c + 1, "header", "empty column name".into())),
        };
        if joints.contains(&joint) {
            return Err(err(hl + 1, c + 1, name, "named twice".into()));
        }
        joints.push(joint);
    }
    let mut waypoints: BTreeMap<String, Vec<(f64, f64)>> = joints.iter().map(|j| (j.clone(), Vec::new())).collect();
    let mut last_t = f64::NEG_INFINITY;
    for (ln, line) in lines {
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        if cells.len() != cols.len() {
            return Err(err(
                ln + 1,
                1,
                "row",
                format!("{} cells, the header has {}", cells.len(), cols.len()),
            ));
        }
        let t: f64 = cells[0]
            .parse()
            .map_err(|_| err(ln + 1, 1, "t_s", format!("`{}` is not a number", cells[0])))?;
        if !t.is_finite() || t < 0.0 || t <= last_t {
            return Err(err(
                ln + 1,
                1,
                "t_s",
                format!("{t}: times must be finite, from 0 and increasing"),
            ));
        }
        last_t = t;
        for (c, cell) in cells.iter().enumerate().skip(1) {
            if cell.is_empty() {
                continue;
            }
            let v: f64 = cell
                .parse()
                .map_err(|_| err(ln + 1, c + 1, cols[c], format!("`{cell}` is not a number")))?;
            if let Some(w) = waypoints.get_mut(&joints[c - 1]) {
                w.push((t, v));
            }
        }
    }
    if last_t == f64::NEG_INFINITY {
        return Err(err(hl + 1, 1, "rows", "no rows after the header".into()));
    }
    Ok(Protocol {
        name: Path::new(source_name)
            .file_stem()
            .map_or_else(|| source_name.to_owned(), |s| s.to_string_lossy().into_owned()),
        description: format!("timed joint commands from {source_name}"),
        arm,
        waypoints,
        segments: Vec::new(),
        duration_s: last_t,
        tip_waypoints: Vec::new(),
    })
}

#[cfg(test)]
mod tip_tests {
    use super::*;

    #[test]
    fn tip_waypoints_become_joints_whose_fk_is_the_tip() {
        let robot = Robot::three_arm_tool();
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../fixtures/protocols/tip-square.toml"
        ))
        .unwrap();
        let mut p = from_toml_str(&text, "tip-square.toml").unwrap();
        assert_eq!(p.tip_waypoints.len(), 9);
        assert_eq!(p.duration_s, 90.0);
        p.resolve_tips(&robot).unwrap();
        p.check(&robot).unwrap();
        let arm = robot.arm(1).unwrap();
        for w in &p.tip_waypoints {
            let q: Vec<f64> = arm.joints.iter().map(|j| p.value(&j.name, w.t_s)).collect();
            let tip = arm.kinematics().tip_pose(&q).translation.vector;
            let miss = (tip - nalgebra::Vector3::from(w.position_m)).norm();
            // Home is typed to 3 decimals (0.14 µm off): kept as home.
            assert!(miss <= TIP_SAME_M, "at {} s the tip is {miss} m off", w.t_s);
            if w.t_s > 10.0 && w.t_s < 80.0 {
                assert!(miss < 1e-9, "at {} s the tip is {miss} m off", w.t_s);
            }
        }
        // At rest at home at both ends: every joint at zero.
        for t in [0.0, 10.0, 80.0, 90.0] {
            assert!(arm.joints.iter().all(|j| p.value(&j.name, t) == 0.0), "at {t} s");
        }
    }

    #[test]
    fn a_tip_waypoint_out_of_reach_is_refused_with_its_time_and_line() {
        let robot = Robot::three_arm_tool();
        let text = "tip_mm = [\n  [0, 1.15, 1.992, 353.8],\n  [5, 1.15, 1.992, 500],\n]\n";
        let mut p = from_toml_str(text, "far.toml").unwrap();
        let e = p.resolve_tips(&robot).unwrap_err().to_string();
        assert!(e.starts_with("far.toml:3:3: tip_mm: the waypoint at 5 s"), "{e}");
        assert!(e.contains("out of reach of arm 1") && e.contains("mm away"), "{e}");
        let bad = |t: &str| from_toml_str(t, "bad.toml").unwrap_err().to_string();
        assert!(bad("tip_mm = [[0, 1, 2]]\n").contains("[t_s, x, y, z]"));
        assert!(bad("tip_mm = [[1, 1, 2, 3], [1, 1, 2, 3]]\n").contains("must increase"));
        assert!(
            bad("tip_mm = [[0, 1, 2, 3], [1, 1, 2, 3]]\n[joints]\ndistal_deg = [[0, 0], [1, 1]]\n")
                .contains("not both")
        );
        assert!(bad("name = \"x\"\n").contains("give [joints] or tip_mm"));
    }
}

#[cfg(test)]
mod csv_tests {
    #[test]
    fn csv_commands_load_and_interpolate() {
        let p = super::from_csv_str("t_s,arm1/distal,insertion\n0,0,0\n2,0.5,\n4,0,0.01\n", "cmds.csv", 1).unwrap();
        assert_eq!(p.name, "cmds");
        assert_eq!(p.duration_s, 4.0);
        assert!((p.value("distal", 1.0) - 0.25).abs() < 1e-12);
        // The empty cell leaves insertion linear from 0 s to 4 s.
        assert!((p.value("insertion", 2.0) - 0.005).abs() < 1e-12);
    }

    #[test]
    fn csv_errors_say_where() {
        let e = super::from_csv_str("t_s,distal\n0,0\n0,1\n", "c.csv", 1)
            .unwrap_err()
            .to_string();
        assert!(e.contains("c.csv:3:1") && e.contains("increasing"), "{e}");
        let e = super::from_csv_str("t_s,distal\n0,x\n", "c.csv", 1)
            .unwrap_err()
            .to_string();
        assert!(e.contains("c.csv:2:2"), "{e}");
        let e = super::from_csv_str("t_s,arm2/distal\n0,0\n", "c.csv", 1)
            .unwrap_err()
            .to_string();
        assert!(e.contains("arm1"), "{e}");
    }
}
