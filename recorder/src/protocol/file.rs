//! Protocol files (TOML): timed waypoints per joint, or of the tip.

use std::collections::BTreeMap;
use std::ops::Range;
use std::path::Path;

use cannula_model::JointKind;
use serde::Deserialize;
use toml::Spanned;

use super::{Protocol, ProtocolError, Segment, TipWaypoint};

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
    let src = Source {
        text,
        name: source_name,
    };
    let err = |span: Range<usize>, key: &str, message: String| src.err(span, key, message);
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
    let mut origins: BTreeMap<String, Vec<String>> = BTreeMap::new();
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
            tip_waypoints_of(points, &err, &|span| src.at(span))?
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
        let (joint, list, at) = src.joint_waypoints(key, points)?;
        duration = duration.max(list.last().map_or(0.0, |p| p.0));
        origins.entry(joint.to_owned()).or_default().extend(at);
        if waypoints.insert(joint.to_owned(), list).is_some() {
            return Err(err(
                key.span(),
                &format!("joints.{}", key.get_ref()),
                format!("joint `{joint}` is given twice"),
            ));
        }
    }
    let segments = raw
        .segment
        .iter()
        .map(|s| src.segment(s.get_ref(), duration))
        .collect::<Result<Vec<_>, _>>()?;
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
        origins,
    })
}

/// The protocol file's text and name, to say where in it a problem is.
struct Source<'a> {
    text: &'a str,
    name: &'a str,
}

impl Source<'_> {
    /// Line and column (1-based) of the start of `span`.
    fn locate(&self, span: &Range<usize>) -> (usize, usize) {
        let offset = span.start.min(self.text.len());
        let before = &self.text.as_bytes()[..offset];
        let line = before.iter().filter(|&&b| b == b'\n').count() + 1;
        (
            line,
            offset - before.iter().rposition(|&b| b == b'\n').map_or(0, |p| p + 1) + 1,
        )
    }

    /// `NAME:LINE:COLUMN` of `span`.
    fn at(&self, span: &Range<usize>) -> String {
        let (line, column) = self.locate(span);
        format!("{}:{line}:{column}", self.name)
    }

    fn err(&self, span: Range<usize>, key: &str, message: String) -> ProtocolError {
        let (line, column) = self.locate(&span);
        ProtocolError::File {
            source_name: self.name.to_owned(),
            line,
            column,
            key: key.to_owned(),
            message,
        }
    }

    /// One `[joints]` entry: the joint it names (its key less the unit),
    /// its waypoints in SI and where each waypoint is in the file.
    #[allow(clippy::type_complexity)]
    fn joint_waypoints<'k>(
        &self,
        key: &'k Spanned<String>,
        points: &Spanned<RawWaypoints>,
    ) -> Result<(&'k str, Vec<(f64, f64)>, Vec<String>), ProtocolError> {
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
            return Err(self.err(
                key.span(),
                &key_name,
                "must end in its unit: _mm, _deg, _m or _rad".to_owned(),
            ));
        };
        if points.get_ref().is_empty() {
            return Err(self.err(points.span(), &key_name, "has no waypoints".to_owned()));
        }
        let mut list: Vec<(f64, f64)> = Vec::with_capacity(points.get_ref().len());
        let mut origins = Vec::with_capacity(points.get_ref().len());
        for p in points.get_ref() {
            let &[t, v] = p.get_ref().as_slice() else {
                return Err(self.err(
                    p.span(),
                    &key_name,
                    format!("each waypoint is [t_s, value], got {} numbers", p.get_ref().len()),
                ));
            };
            if !(t.is_finite() && v.is_finite()) || t < 0.0 {
                return Err(self.err(
                    p.span(),
                    &key_name,
                    format!("waypoint [{t}, {v}]: time must be ≥ 0 and both finite"),
                ));
            }
            if let Some(&(prev, _)) = list.last()
                && t <= prev
            {
                return Err(self.err(
                    p.span(),
                    &key_name,
                    format!("waypoint times must increase: {t} s comes after {prev} s"),
                ));
            }
            list.push((t, scale(v)));
            origins.push(self.at(&p.span()));
        }
        Ok((joint, list, origins))
    }

    /// One `[[segment]]`, checked against the protocol's `duration`.
    fn segment(&self, s: &RawSegment, duration: f64) -> Result<Segment, ProtocolError> {
        let (a, b) = (*s.start_s.get_ref(), *s.end_s.get_ref());
        if !(a.is_finite() && b.is_finite()) || a < 0.0 || b <= a {
            return Err(self.err(
                s.start_s.span(),
                "segment.start_s",
                format!(
                    "segment `{}` must have 0 ≤ start_s < end_s, got {a} .. {b}",
                    s.name.get_ref()
                ),
            ));
        }
        if b > duration + 1e-9 {
            return Err(self.err(
                s.end_s.span(),
                "segment.end_s",
                format!(
                    "segment `{}` ends at {b} s, after the last waypoint at {duration} s",
                    s.name.get_ref()
                ),
            ));
        }
        Ok(Segment {
            name: s.name.get_ref().clone(),
            start_s: a,
            end_s: b,
        })
    }
}

/// `protocol` as a protocol file that [`from_toml_str`] reads back: its
/// joints' waypoints in mm and degrees (`<joint>_mm`, `<joint>_deg`), and its
/// segments. Tip waypoints are written as the joints they resolved to.
pub fn to_toml(protocol: &Protocol, robot: &cannula_model::Robot) -> Result<String, ProtocolError> {
    let arm = robot.arm(protocol.arm).map_err(|source| ProtocolError::Limits {
        protocol: protocol.name.clone(),
        source,
    })?;
    let quote = |s: &str| toml::Value::String(s.to_owned()).to_string();
    let mut out = String::new();
    out.push_str(&format!(
        "# Protocol `{}`. Keys are <joint>_<unit> (mm or deg); each waypoint is\n\
         # [t_s, value], linear between them.\n\n",
        protocol.name
    ));
    out.push_str(&format!("name = {}\n", quote(&protocol.name)));
    out.push_str(&format!("description = {}\n", quote(&protocol.description)));
    out.push_str(&format!("arm = {}\n\n[joints]\n", protocol.arm));
    for joint in &arm.joints {
        let Some(points) = protocol.waypoints.get(&joint.name) else {
            continue;
        };
        let unit = if joint.kind == JointKind::Insertion {
            "mm"
        } else {
            "deg"
        };
        let cells: Vec<String> = points
            .iter()
            .map(|&(t, v)| format!("[{}, {}]", round(t), round(joint.kind.to_display(v))))
            .collect();
        out.push_str(&format!("{}_{unit} = [{}]\n", joint.name, cells.join(", ")));
    }
    for s in &protocol.segments {
        out.push_str(&format!(
            "\n[[segment]]\nname = {}\nstart_s = {}\nend_s = {}\n",
            quote(&s.name),
            round(s.start_s),
            round(s.end_s)
        ));
    }
    Ok(out)
}

/// A value to 9 decimals, written as short as it reads back (no 23.999999999999996).
fn round(v: f64) -> f64 {
    let r = (v * 1e9).round() / 1e9;
    if r == 0.0 { 0.0 } else { r }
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
    use cannula_model::Robot;

    #[test]
    fn a_written_protocol_reads_back_as_itself() {
        let robot = Robot::three_arm_tool();
        for p in super::super::builtin_for(&robot, 2).unwrap() {
            let text = to_toml(&p, &robot).unwrap();
            let back = from_toml_str(&text, "w.toml").unwrap_or_else(|e| panic!("{}: {e}\n{text}", p.name));
            assert_eq!((&back.name, back.arm), (&p.name, p.arm));
            assert_eq!(back.segments.len(), p.segments.len(), "{}", p.name);
            for (a, b) in back.segments.iter().zip(&p.segments) {
                assert_eq!(a.name, b.name);
                assert!(
                    (a.start_s - b.start_s).abs() < 1e-9 && (a.end_s - b.end_s).abs() < 1e-9,
                    "{a:?} {b:?}"
                );
            }
            assert_eq!(back.description, p.description);
            for (joint, points) in &p.waypoints {
                let got = &back.waypoints[joint];
                assert_eq!(got.len(), points.len(), "{}: {joint}", p.name);
                for (a, b) in got.iter().zip(points) {
                    assert!(
                        (a.0 - b.0).abs() < 1e-9 && (a.1 - b.1).abs() < 1e-9,
                        "{}: {joint} {a:?} {b:?}",
                        p.name
                    );
                }
            }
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

#[cfg(test)]
mod tip_tests {
    use super::*;
    use crate::protocol::TIP_SAME_M;
    use cannula_model::Robot;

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
