//! The robot description file (TOML) and the validated robot it describes.
//!
//! Keys carry their unit in the name (`length_mm`, `min_deg`); everything is
//! converted to SI (m, rad) on load. Every validation error names the key and
//! the line it is on.

use std::fmt;
use std::ops::Range;
use std::path::Path;

use serde::Deserialize;
use toml::Spanned;

use crate::actuation::{ActuationChain, NotchGeometry, Transmission, neutral_axis_offset_m};
use crate::kinematics::ArmKinematics;

/// The paper's three-arm tool, as shipped in `fixtures/robots/three-arm-tool.toml`.
pub const DEFAULT_ROBOT_TOML: &str = include_str!("../../fixtures/robots/three-arm-tool.toml");

const MM: f64 = 1e-3;

/// A robot file that could not be loaded, with where in the file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{source_name}:{line}:{column}: {key}: {message}")]
#[non_exhaustive]
pub struct RobotFileError {
    /// The file's path, or another name for where the text came from.
    pub source_name: String,
    /// 1-based line of the offending key or value.
    pub line: usize,
    /// 1-based column.
    pub column: usize,
    /// The key (dotted path) that is wrong.
    pub key: String,
    /// What is wrong with it.
    pub message: String,
}

/// Errors of the model: bad robot files and bad joint values.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    /// The robot file is invalid.
    #[error(transparent)]
    RobotFile(#[from] RobotFileError),
    /// The robot file could not be read.
    #[error("cannot read robot file {path}: {reason}")]
    Io { path: String, reason: String },
    /// A joint value outside the joint's limits.
    #[error(
        "arm {arm} {joint} = {} is outside its limits {} .. {}",
        JointKind::show(*kind, *value),
        JointKind::show(*kind, *min),
        JointKind::show(*kind, *max)
    )]
    JointOutOfRange {
        arm: usize,
        joint: String,
        kind: JointKind,
        /// SI (m or rad).
        value: f64,
        min: f64,
        max: f64,
    },
    /// A joint value that is NaN or infinite.
    #[error("arm {arm} {joint} is not a finite number ({value})")]
    JointNotFinite { arm: usize, joint: String, value: f64 },
    /// An arm number the robot does not have.
    #[error("arm {arm} does not exist: this robot has arms 1..={count}")]
    NoSuchArm { arm: usize, count: usize },
    /// A joint name the arm does not have.
    #[error("arm {arm} has no joint named `{joint}` (it has: {available})")]
    NoSuchJoint {
        arm: usize,
        joint: String,
        available: String,
    },
    /// A joint vector of the wrong length.
    #[error("arm {arm} has {expected} joints, got {got} values")]
    JointCount { arm: usize, expected: usize, got: usize },
}

/// What a joint moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum JointKind {
    /// Prismatic insertion along the arm axis (m).
    Insertion,
    /// Revolute rotation about the arm axis (rad).
    Rotation,
    /// A notched bending section (rad of total bend).
    Bend,
}

impl JointKind {
    /// The unit shown to people: `mm` or `deg`.
    pub fn display_unit(self) -> &'static str {
        match self {
            JointKind::Insertion => "mm",
            _ => "deg",
        }
    }

    /// SI value to the unit shown to people.
    pub fn to_display(self, si: f64) -> f64 {
        match self {
            JointKind::Insertion => si / MM,
            _ => si.to_degrees(),
        }
    }

    /// Value in the unit shown to people to SI.
    pub fn from_display(self, shown: f64) -> f64 {
        match self {
            JointKind::Insertion => shown * MM,
            _ => shown.to_radians(),
        }
    }

    fn show(self, si: f64) -> String {
        let unit = match self {
            JointKind::Insertion => " mm",
            _ => "°",
        };
        format!("{}{unit}", round_for_display(self.to_display(si)))
    }
}

fn round_for_display(v: f64) -> f64 {
    (v * 1e6).round() / 1e6
}

/// One actuated joint of an arm.
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    /// Name within the arm (`insertion`, `rotation`, `proximal`, `distal`, ...).
    pub name: String,
    pub kind: JointKind,
    /// Lower limit, SI (m or rad).
    pub min: f64,
    /// Upper limit, SI (m or rad).
    pub max: f64,
    /// Encoder counts ↔ joint value.
    pub actuation: ActuationChain,
}

/// A bending section: a constant-curvature arc modelled as revolute θ/2,
/// prismatic (chord − length), revolute θ/2.
#[derive(Debug, Clone, PartialEq)]
pub struct BendSection {
    /// Index of the joint that drives it, into [`Arm::joints`].
    pub joint: usize,
    /// Arc length, m.
    pub length_m: f64,
    /// Direction, in the arm frame (angle from `x_j` about `z`), toward which a
    /// positive bend tilts the tip. `+90°` is `+y_j`.
    pub bend_toward_rad: f64,
    /// Notch geometry, when the section is a notched tube.
    pub notch: Option<NotchGeometry>,
}

/// What a segment of an arm's chain is.
#[derive(Debug, Clone, PartialEq)]
pub enum SegmentKind {
    /// Prismatic along the arm axis, driven by joint `joint`.
    Insertion { joint: usize },
    /// Rotation about the arm axis, driven by joint `joint`.
    Rotation { joint: usize },
    /// A bending section.
    Bend(BendSection),
    /// A straight spacer, m.
    Straight { length_m: f64 },
    /// The straight tip, m; always last.
    Tip { length_m: f64 },
}

/// One segment of an arm's chain, with where it starts at home.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    pub kind: SegmentKind,
    /// Distance along `z` from the robot base where the segment starts, at home, m.
    pub start_z_m: f64,
}

impl Segment {
    /// Length along the arm axis at home, m (zero for joints at the base).
    pub fn length_m(&self) -> f64 {
        match &self.kind {
            SegmentKind::Bend(b) => b.length_m,
            SegmentKind::Straight { length_m } | SegmentKind::Tip { length_m } => *length_m,
            SegmentKind::Insertion { .. } | SegmentKind::Rotation { .. } => 0.0,
        }
    }
}

/// The tool-wide geometry.
#[derive(Debug, Clone, PartialEq)]
pub struct Tool {
    /// Number of arms, n.
    pub arm_count: usize,
    /// Angle of arm 1 about the major cannula axis, rad.
    pub phi0_rad: f64,
    /// Radial offset of the arms' axes from the major cannula axis, m.
    pub w0_m: f64,
    /// Distance from the base to the start of the arms' chains (first bend), m.
    pub l_s_m: f64,
}

/// One arm: its chain of segments, its joints and its compiled kinematics.
#[derive(Debug, Clone)]
pub struct Arm {
    /// 1-based arm number.
    pub index: usize,
    /// φ_j, rad.
    pub base_angle_rad: f64,
    /// The arm axis' point at `z = 0` in the base frame, m.
    pub base_position_m: [f64; 3],
    pub segments: Vec<Segment>,
    pub joints: Vec<Joint>,
    pub(crate) kinematics: ArmKinematics,
}

impl Arm {
    /// The compiled POE kinematics of this arm.
    pub fn kinematics(&self) -> &ArmKinematics {
        &self.kinematics
    }

    /// Index of the joint named `name`.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Joint names in order.
    pub fn joint_names(&self) -> Vec<&str> {
        self.joints.iter().map(|j| j.name.as_str()).collect()
    }

    /// Checks a joint vector (SI, in [`Arm::joints`] order) against the limits.
    pub fn check_limits(&self, q: &[f64]) -> Result<(), ModelError> {
        if q.len() != self.joints.len() {
            return Err(ModelError::JointCount {
                arm: self.index,
                expected: self.joints.len(),
                got: q.len(),
            });
        }
        for (joint, &value) in self.joints.iter().zip(q) {
            if !value.is_finite() {
                return Err(ModelError::JointNotFinite {
                    arm: self.index,
                    joint: joint.name.clone(),
                    value,
                });
            }
            // A hair of tolerance so that limits round-tripped through degrees pass.
            let tol = 1e-12 * (1.0 + joint.max.abs().max(joint.min.abs()));
            if value < joint.min - tol || value > joint.max + tol {
                return Err(ModelError::JointOutOfRange {
                    arm: self.index,
                    joint: joint.name.clone(),
                    kind: joint.kind,
                    value,
                    min: joint.min,
                    max: joint.max,
                });
            }
        }
        Ok(())
    }

    /// Clamps a joint vector into the limits (only on explicit request).
    pub fn clamp(&self, q: &mut [f64]) {
        for (joint, v) in self.joints.iter().zip(q.iter_mut()) {
            *v = v.clamp(joint.min, joint.max);
        }
    }
}

/// A validated robot.
#[derive(Debug, Clone)]
pub struct Robot {
    pub name: String,
    pub tool: Tool,
    pub arms: Vec<Arm>,
    /// The file's text, as loaded (recorded logs carry it as an attachment).
    pub source_toml: String,
}

impl Robot {
    /// The paper's three-arm tool.
    pub fn three_arm_tool() -> Robot {
        // Parsed once per process (90 µs; a copy takes 1): an archive of
        // other writers' logs asks for it once per log.
        static TOOL: std::sync::OnceLock<Robot> = std::sync::OnceLock::new();
        TOOL.get_or_init(|| {
            // The shipped file is checked by the tests; failing here is a build defect.
            #[allow(clippy::expect_used)]
            Robot::from_toml_str(DEFAULT_ROBOT_TOML, "three-arm-tool.toml").expect("the built-in robot file is valid")
        })
        .clone()
    }

    /// Loads a robot file from disk.
    pub fn from_file(path: &Path) -> Result<Robot, ModelError> {
        let text = std::fs::read_to_string(path).map_err(|e| ModelError::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        Ok(Robot::from_toml_str(&text, &path.display().to_string())?)
    }

    /// Parses and validates a robot file's text. `source_name` appears in errors.
    pub fn from_toml_str(text: &str, source_name: &str) -> Result<Robot, RobotFileError> {
        let ctx = Ctx { text, source_name };
        let raw: RawRobot = toml::from_str(text).map_err(|e| {
            let span = e.span().unwrap_or(0..0);
            ctx.error_at(
                span.clone(),
                &toml_error_key(text, span.start, e.message()),
                e.message(),
            )
        })?;
        build(&ctx, raw)
    }

    /// Recomputes every arm's base, segment positions and kinematics from
    /// [`Robot::tool`] and the segments' lengths, after either was changed
    /// (the digital twin perturbs a copy of the nominal robot this way).
    pub fn rebuild(&mut self) {
        let tool = self.tool.clone();
        for arm in &mut self.arms {
            let phi = tool.phi0_rad + (arm.index as f64 - 1.0) * std::f64::consts::TAU / tool.arm_count as f64;
            arm.base_angle_rad = phi;
            arm.base_position_m = [tool.w0_m * phi.cos(), tool.w0_m * phi.sin(), 0.0];
            let mut z = tool.l_s_m;
            for seg in &mut arm.segments {
                seg.start_z_m = z;
                z += seg.length_m();
            }
            arm.kinematics = ArmKinematics::new(arm.base_position_m, phi, &arm.segments, arm.joints.len());
        }
    }

    /// Arm `arm` (1-based).
    pub fn arm(&self, arm: usize) -> Result<&Arm, ModelError> {
        if arm == 0 || arm > self.arms.len() {
            return Err(ModelError::NoSuchArm {
                arm,
                count: self.arms.len(),
            });
        }
        Ok(&self.arms[arm - 1])
    }
}

// ---------------------------------------------------------------- raw file

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRobot {
    name: Option<String>,
    tool: Spanned<RawTool>,
    #[serde(default)]
    arm: Vec<Spanned<RawArm>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTool {
    arm_count: Spanned<i64>,
    phi0_deg: Spanned<f64>,
    w0_mm: Spanned<f64>,
    l_s_mm: Spanned<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawArm {
    segments: Spanned<Vec<Spanned<RawSegment>>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSegment {
    kind: Spanned<String>,
    joint: Option<Spanned<String>>,
    length_mm: Option<Spanned<f64>>,
    min_mm: Option<Spanned<f64>>,
    max_mm: Option<Spanned<f64>>,
    min_deg: Option<Spanned<f64>>,
    max_deg: Option<Spanned<f64>>,
    bend_toward_deg: Option<Spanned<f64>>,
    notch: Option<Spanned<RawNotch>>,
    actuation: Option<Spanned<RawActuation>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawNotch {
    outer_diameter_mm: Spanned<f64>,
    inner_diameter_mm: Spanned<f64>,
    depth_of_cut_mm: Spanned<f64>,
    count: Spanned<i64>,
    height_mm: Spanned<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawActuation {
    gear_ratio: Option<Spanned<f64>>,
    counts_per_motor_rev: Option<Spanned<i64>>,
    lead_screw_pitch_mm: Option<Spanned<f64>>,
    spool_radius_mm: Option<Spanned<f64>>,
    sleeve_radius_mm: Option<Spanned<f64>>,
    backlash_mm: Option<Spanned<f64>>,
}

struct Ctx<'a> {
    text: &'a str,
    source_name: &'a str,
}

impl Ctx<'_> {
    fn error_at(&self, span: Range<usize>, key: &str, message: impl fmt::Display) -> RobotFileError {
        let (line, column) = line_column(self.text, span.start);
        RobotFileError {
            source_name: self.source_name.to_owned(),
            line,
            column,
            key: key.to_owned(),
            message: message.to_string(),
        }
    }

    fn positive(&self, v: &Spanned<f64>, key: &str) -> Result<f64, RobotFileError> {
        let x = *v.get_ref();
        if !(x.is_finite() && x > 0.0) {
            return Err(self.error_at(v.span(), key, format!("must be a positive length, got {x}")));
        }
        Ok(x)
    }

    fn finite(&self, v: &Spanned<f64>, key: &str) -> Result<f64, RobotFileError> {
        let x = *v.get_ref();
        if !x.is_finite() {
            return Err(self.error_at(v.span(), key, format!("must be a finite number, got {x}")));
        }
        Ok(x)
    }

    fn required<'v, T>(
        &self,
        v: &'v Option<Spanned<T>>,
        segment_span: Range<usize>,
        key: &str,
        kind: &str,
    ) -> Result<&'v Spanned<T>, RobotFileError> {
        v.as_ref()
            .ok_or_else(|| self.error_at(segment_span, key, format!("a `{kind}` segment needs `{key}`")))
    }
}

fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text.as_bytes()[..offset];
    let line = before.iter().filter(|&&b| b == b'\n').count() + 1;
    let line_start = before.iter().rposition(|&b| b == b'\n').map_or(0, |p| p + 1);
    (line, offset - line_start + 1)
}

/// The key a TOML parse error is about: named in the message ("unknown field
/// `foo`"), else the key on the line where the error is, else `file`.
pub fn toml_error_key(text: &str, span_start: usize, message: &str) -> String {
    for marker in [
        "unknown field `",
        "missing field `",
        "duplicate key `",
        "duplicate field `",
    ] {
        if let Some(rest) = message.split(marker).nth(1)
            && let Some(key) = rest.split('`').next()
        {
            return key.to_owned();
        }
    }
    let offset = span_start.min(text.len());
    let line_start = text.as_bytes()[..offset]
        .iter()
        .rposition(|&b| b == b'\n')
        .map_or(0, |p| p + 1);
    let line = text[line_start..].lines().next().unwrap_or("");
    match line.split_once('=') {
        Some((key, _)) if !key.trim().is_empty() && !key.contains(['{', '[']) => key.trim().to_owned(),
        _ => "file".to_owned(),
    }
}

fn build(ctx: &Ctx<'_>, raw: RawRobot) -> Result<Robot, RobotFileError> {
    let t = raw.tool.into_inner();
    let arm_count = *t.arm_count.get_ref();
    if arm_count < 1 {
        return Err(ctx.error_at(t.arm_count.span(), "tool.arm_count", "must be at least 1"));
    }
    if arm_count as usize != raw.arm.len() {
        return Err(ctx.error_at(
            t.arm_count.span(),
            "tool.arm_count",
            format!(
                "says {arm_count} arms, but the file describes {} `[[arm]]` tables",
                raw.arm.len()
            ),
        ));
    }
    let tool = Tool {
        arm_count: arm_count as usize,
        phi0_rad: ctx.finite(&t.phi0_deg, "tool.phi0_deg")?.to_radians(),
        w0_m: {
            let w = *t.w0_mm.get_ref();
            if !(w.is_finite() && w >= 0.0) {
                return Err(ctx.error_at(t.w0_mm.span(), "tool.w0_mm", format!("must be ≥ 0, got {w}")));
            }
            w * MM
        },
        l_s_m: ctx.positive(&t.l_s_mm, "tool.l_s_mm")? * MM,
    };

    let mut arms = Vec::with_capacity(raw.arm.len());
    for (i, raw_arm) in raw.arm.iter().enumerate() {
        arms.push(build_arm(ctx, &tool, i + 1, raw_arm)?);
    }
    Ok(Robot {
        name: raw.name.unwrap_or_else(|| ctx.source_name.to_owned()),
        tool,
        arms,
        source_toml: ctx.text.to_owned(),
    })
}

fn build_arm(ctx: &Ctx<'_>, tool: &Tool, index: usize, raw: &Spanned<RawArm>) -> Result<Arm, RobotFileError> {
    let phi = tool.phi0_rad + (index as f64 - 1.0) * std::f64::consts::TAU / tool.arm_count as f64;
    let base = [tool.w0_m * phi.cos(), tool.w0_m * phi.sin(), 0.0];
    let mut segments = Vec::new();
    let mut joints: Vec<Joint> = Vec::new();
    let mut z = tool.l_s_m;
    let raw_segments = raw.get_ref().segments.get_ref();
    if raw_segments.is_empty() {
        return Err(ctx.error_at(
            raw.get_ref().segments.span(),
            &format!("arm[{index}].segments"),
            "is empty",
        ));
    }
    let n_segments = raw_segments.len();
    for (k, rs) in raw_segments.iter().enumerate() {
        let span = rs.span();
        let s = rs.get_ref();
        let prefix = format!("arm[{index}].segments[{k}]");
        let key = |name: &str| format!("{prefix}.{name}");
        let kind_name = s.kind.get_ref().as_str();
        // Which keys each kind takes; anything else is refused with its key.
        let allowed: &[&str] = match kind_name {
            "insertion" => &["joint", "min_mm", "max_mm", "actuation"],
            "rotation" => &["joint", "min_deg", "max_deg", "actuation"],
            "bend" => &[
                "joint",
                "length_mm",
                "min_deg",
                "max_deg",
                "bend_toward_deg",
                "notch",
                "actuation",
            ],
            "straight" | "tip" => &["length_mm"],
            other => {
                return Err(ctx.error_at(
                    s.kind.span(),
                    &key("kind"),
                    format!("unknown segment kind `{other}` (expected insertion, rotation, bend, straight or tip)"),
                ));
            }
        };
        for (name, present) in s.present_keys() {
            if let Some(present_span) = present
                && !allowed.contains(&name)
            {
                return Err(ctx.error_at(
                    present_span,
                    &key(name),
                    format!(
                        "is not a key of a `{kind_name}` segment (it takes: kind, {})",
                        allowed.join(", ")
                    ),
                ));
            }
        }
        if kind_name == "tip" && k + 1 != n_segments {
            return Err(ctx.error_at(s.kind.span(), &key("kind"), "the `tip` segment must be the last one"));
        }
        if kind_name != "tip" && k + 1 == n_segments {
            return Err(ctx.error_at(s.kind.span(), &key("kind"), "an arm's last segment must be a `tip`"));
        }
        let joint_name = |default: Option<&str>| -> Result<(String, Range<usize>), RobotFileError> {
            match (&s.joint, default) {
                (Some(j), _) => {
                    let name = j.get_ref().trim().to_owned();
                    if name.is_empty() || name.contains('/') || name.contains('=') {
                        return Err(ctx.error_at(
                            j.span(),
                            &key("joint"),
                            "must be a non-empty name without `/` or `=`",
                        ));
                    }
                    Ok((name, j.span()))
                }
                (None, Some(d)) => Ok((d.to_owned(), span.clone())),
                (None, None) => Err(ctx.error_at(
                    span.clone(),
                    &key("joint"),
                    format!("a `{kind_name}` segment needs `joint`"),
                )),
            }
        };
        let limits = |min: &Option<Spanned<f64>>,
                      max: &Option<Spanned<f64>>,
                      unit: &str|
         -> Result<(f64, f64), RobotFileError> {
            let (min_key, max_key) = (key(&format!("min_{unit}")), key(&format!("max_{unit}")));
            let lo = ctx
                .required(min, span.clone(), &format!("min_{unit}"), kind_name)
                .map_err(|mut e| {
                    e.key = min_key.clone();
                    e
                })?;
            let hi = ctx
                .required(max, span.clone(), &format!("max_{unit}"), kind_name)
                .map_err(|mut e| {
                    e.key = max_key.clone();
                    e
                })?;
            let (lo_v, hi_v) = (ctx.finite(lo, &min_key)?, ctx.finite(hi, &max_key)?);
            if lo_v > hi_v {
                return Err(ctx.error_at(
                    lo.span(),
                    &min_key,
                    format!("minimum {lo_v} {unit} exceeds maximum {hi_v} {unit}"),
                ));
            }
            Ok((lo_v, hi_v))
        };
        let act = s.actuation.as_ref().map(|a| a.get_ref());
        let act_key = |name: &str| key(&format!("actuation.{name}"));
        let act_positive = |get: fn(&RawActuation) -> &Option<Spanned<f64>>,
                            name: &str,
                            default: f64|
         -> Result<f64, RobotFileError> {
            match act.and_then(|a| get(a).as_ref()) {
                Some(v) => ctx.positive(v, &act_key(name)),
                None => Ok(default),
            }
        };
        let act_only = |allowed: &[&str]| -> Result<(), RobotFileError> {
            if let Some(a) = act {
                for (name, present) in a.present_keys() {
                    if let Some(sp) = present
                        && !allowed.contains(&name)
                    {
                        return Err(ctx.error_at(
                            sp,
                            &act_key(name),
                            format!("does not apply to a `{kind_name}` joint"),
                        ));
                    }
                }
            }
            Ok(())
        };
        let counts_per_rev = match act.and_then(|a| a.counts_per_motor_rev.as_ref()) {
            Some(c) if *c.get_ref() > 0 => *c.get_ref() as f64,
            Some(c) => {
                return Err(ctx.error_at(c.span(), &act_key("counts_per_motor_rev"), "must be a positive count"));
            }
            None => 12.0,
        };
        let backlash_m = match act.and_then(|a| a.backlash_mm.as_ref()) {
            Some(b) if b.get_ref().is_finite() && *b.get_ref() >= 0.0 => *b.get_ref() * MM,
            Some(b) => {
                return Err(ctx.error_at(
                    b.span(),
                    &act_key("backlash_mm"),
                    format!("must be ≥ 0, got {}", b.get_ref()),
                ));
            }
            None if kind_name == "rotation" => 0.9 * MM,
            None => 0.0,
        };
        let check_unique = |name: &str, sp: Range<usize>, joints: &[Joint]| -> Result<(), RobotFileError> {
            if joints.iter().any(|j| j.name == name) {
                return Err(ctx.error_at(
                    sp,
                    &key("joint"),
                    format!("joint `{name}` appears twice in arm {index}"),
                ));
            }
            Ok(())
        };
        let kind = match kind_name {
            "insertion" => {
                let (name, jspan) = joint_name(Some("insertion"))?;
                check_unique(&name, jspan, &joints)?;
                let (lo, hi) = limits(&s.min_mm, &s.max_mm, "mm")?;
                act_only(&[
                    "gear_ratio",
                    "counts_per_motor_rev",
                    "lead_screw_pitch_mm",
                    "backlash_mm",
                ])?;
                let chain = ActuationChain {
                    gear_ratio: act_positive(|a| &a.gear_ratio, "gear_ratio", 100.37)?,
                    counts_per_motor_rev: counts_per_rev,
                    transmission: Transmission::LeadScrew {
                        pitch_m: act_positive(|a| &a.lead_screw_pitch_mm, "lead_screw_pitch_mm", 0.5)? * MM,
                    },
                    backlash_m,
                };
                joints.push(Joint {
                    name,
                    kind: JointKind::Insertion,
                    min: lo * MM,
                    max: hi * MM,
                    actuation: chain,
                });
                SegmentKind::Insertion {
                    joint: joints.len() - 1,
                }
            }
            "rotation" => {
                let (name, jspan) = joint_name(Some("rotation"))?;
                check_unique(&name, jspan, &joints)?;
                let (lo, hi) = limits(&s.min_deg, &s.max_deg, "deg")?;
                act_only(&[
                    "gear_ratio",
                    "counts_per_motor_rev",
                    "spool_radius_mm",
                    "sleeve_radius_mm",
                    "backlash_mm",
                ])?;
                let chain = ActuationChain {
                    gear_ratio: act_positive(|a| &a.gear_ratio, "gear_ratio", 379.17)?,
                    counts_per_motor_rev: counts_per_rev,
                    transmission: Transmission::TendonSleeve {
                        spool_radius_m: act_positive(|a| &a.spool_radius_mm, "spool_radius_mm", 2.0)? * MM,
                        sleeve_radius_m: act_positive(|a| &a.sleeve_radius_mm, "sleeve_radius_mm", 2.5)? * MM,
                    },
                    backlash_m,
                };
                joints.push(Joint {
                    name,
                    kind: JointKind::Rotation,
                    min: lo.to_radians(),
                    max: hi.to_radians(),
                    actuation: chain,
                });
                SegmentKind::Rotation {
                    joint: joints.len() - 1,
                }
            }
            "bend" => {
                let (name, jspan) = joint_name(None)?;
                check_unique(&name, jspan, &joints)?;
                let length = ctx
                    .required(&s.length_mm, span.clone(), "length_mm", kind_name)
                    .map_err(|mut e| {
                        e.key = key("length_mm");
                        e
                    })?;
                let length_m = ctx.positive(length, &key("length_mm"))? * MM;
                let (lo, hi) = limits(&s.min_deg, &s.max_deg, "deg")?;
                let toward = ctx
                    .required(&s.bend_toward_deg, span.clone(), "bend_toward_deg", kind_name)
                    .map_err(|mut e| {
                        e.key = key("bend_toward_deg");
                        e
                    })?;
                let bend_toward_rad = ctx.finite(toward, &key("bend_toward_deg"))?.to_radians();
                let notch = match &s.notch {
                    Some(n) => Some(build_notch(ctx, n, &key("notch"))?),
                    None => None,
                };
                act_only(&["gear_ratio", "counts_per_motor_rev", "spool_radius_mm", "backlash_mm"])?;
                let spool_radius_m = act_positive(|a| &a.spool_radius_mm, "spool_radius_mm", 2.0)? * MM;
                // The static model needs the notch's lever arm: refuse rather than guess one.
                let Some(notch) = notch else {
                    return Err(ctx.error_at(
                        span,
                        &key("notch"),
                        "a `bend` segment needs `notch` geometry for its static model",
                    ));
                };
                let hard_stop = notch.hard_stop_rad();
                let (lo_r, hi_r) = (lo.to_radians(), hi.to_radians());
                if hi_r.abs().max(lo_r.abs()) > hard_stop + 1e-9 {
                    let sp = if hi_r.abs() >= lo_r.abs() {
                        s.max_deg.as_ref()
                    } else {
                        s.min_deg.as_ref()
                    };
                    return Err(ctx.error_at(
                        sp.map_or(span.clone(), |v| v.span()),
                        &key(if hi_r.abs() >= lo_r.abs() { "max_deg" } else { "min_deg" }),
                        format!(
                            "exceeds the notch hard stop of {:.2}° (count × height / (r_o + ȳ))",
                            hard_stop.to_degrees()
                        ),
                    ));
                }
                // The bends of one arm use different gearmotors (the paper's
                // proximal 986.41:1, distal 379.17:1): a default would be wrong for
                // one of them, so the ratio must be said.
                let gear = match act.and_then(|a| a.gear_ratio.as_ref()) {
                    Some(v) => ctx.positive(v, &act_key("gear_ratio"))?,
                    None => {
                        return Err(ctx.error_at(
                            s.actuation.as_ref().map_or(span.clone(), |a| a.span()),
                            &act_key("gear_ratio"),
                            "a `bend` segment needs `actuation.gear_ratio` (its gearmotor's ratio; \
                             there is no default, the proximal and distal gearmotors differ)",
                        ));
                    }
                };
                let chain = ActuationChain {
                    gear_ratio: gear,
                    counts_per_motor_rev: counts_per_rev,
                    transmission: Transmission::TendonNotch {
                        spool_radius_m,
                        lever_m: notch.inner_radius_m() + neutral_axis_offset_m(&notch),
                    },
                    backlash_m,
                };
                joints.push(Joint {
                    name,
                    kind: JointKind::Bend,
                    min: lo_r,
                    max: hi_r,
                    actuation: chain,
                });
                SegmentKind::Bend(BendSection {
                    joint: joints.len() - 1,
                    length_m,
                    bend_toward_rad,
                    notch: Some(notch),
                })
            }
            "straight" | "tip" => {
                let length = ctx
                    .required(&s.length_mm, span.clone(), "length_mm", kind_name)
                    .map_err(|mut e| {
                        e.key = key("length_mm");
                        e
                    })?;
                let length_m = ctx.positive(length, &key("length_mm"))? * MM;
                if kind_name == "tip" {
                    SegmentKind::Tip { length_m }
                } else {
                    SegmentKind::Straight { length_m }
                }
            }
            _ => unreachable!("kinds were matched above"),
        };
        let segment = Segment { kind, start_z_m: z };
        z += segment.length_m();
        segments.push(segment);
    }
    let kinematics = ArmKinematics::new(base, phi, &segments, joints.len());
    Ok(Arm {
        index,
        base_angle_rad: phi,
        base_position_m: base,
        segments,
        joints,
        kinematics,
    })
}

fn build_notch(ctx: &Ctx<'_>, n: &Spanned<RawNotch>, prefix: &str) -> Result<NotchGeometry, RobotFileError> {
    let r = n.get_ref();
    let key = |k: &str| format!("{prefix}.{k}");
    let od = ctx.positive(&r.outer_diameter_mm, &key("outer_diameter_mm"))? * MM;
    let id = ctx.positive(&r.inner_diameter_mm, &key("inner_diameter_mm"))? * MM;
    let depth = ctx.positive(&r.depth_of_cut_mm, &key("depth_of_cut_mm"))? * MM;
    let height = ctx.positive(&r.height_mm, &key("height_mm"))? * MM;
    let count = *r.count.get_ref();
    if count < 1 {
        return Err(ctx.error_at(r.count.span(), &key("count"), "must be at least 1"));
    }
    if id >= od {
        return Err(ctx.error_at(
            r.inner_diameter_mm.span(),
            &key("inner_diameter_mm"),
            "must be smaller than outer_diameter_mm",
        ));
    }
    // The cut must pass the inner wall (so both circular segments exist) and leave a spine.
    let (ro, ri) = (od / 2.0, id / 2.0);
    if depth <= ro - ri || depth >= ro + ri {
        return Err(ctx.error_at(
            r.depth_of_cut_mm.span(),
            &key("depth_of_cut_mm"),
            format!(
                "must cut through the inner wall and leave a spine: between {:.3} and {:.3} mm",
                (ro - ri) / MM,
                (ro + ri) / MM
            ),
        ));
    }
    Ok(NotchGeometry {
        outer_radius_m: ro,
        inner_radius_m: ri,
        depth_of_cut_m: depth,
        count: count as u32,
        height_m: height,
    })
}

impl RawSegment {
    fn present_keys(&self) -> [(&'static str, Option<Range<usize>>); 9] {
        [
            ("joint", self.joint.as_ref().map(|v| v.span())),
            ("length_mm", self.length_mm.as_ref().map(|v| v.span())),
            ("min_mm", self.min_mm.as_ref().map(|v| v.span())),
            ("max_mm", self.max_mm.as_ref().map(|v| v.span())),
            ("min_deg", self.min_deg.as_ref().map(|v| v.span())),
            ("max_deg", self.max_deg.as_ref().map(|v| v.span())),
            ("bend_toward_deg", self.bend_toward_deg.as_ref().map(|v| v.span())),
            ("notch", self.notch.as_ref().map(|v| v.span())),
            ("actuation", self.actuation.as_ref().map(|v| v.span())),
        ]
    }
}

impl RawActuation {
    fn present_keys(&self) -> [(&'static str, Option<Range<usize>>); 6] {
        [
            ("gear_ratio", self.gear_ratio.as_ref().map(|v| v.span())),
            (
                "counts_per_motor_rev",
                self.counts_per_motor_rev.as_ref().map(|v| v.span()),
            ),
            (
                "lead_screw_pitch_mm",
                self.lead_screw_pitch_mm.as_ref().map(|v| v.span()),
            ),
            ("spool_radius_mm", self.spool_radius_mm.as_ref().map(|v| v.span())),
            ("sleeve_radius_mm", self.sleeve_radius_mm.as_ref().map(|v| v.span())),
            ("backlash_mm", self.backlash_mm.as_ref().map(|v| v.span())),
        ]
    }
}
