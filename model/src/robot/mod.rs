//! The robot description file (TOML) and the validated robot it describes.
//!
//! Keys carry their unit in the name (`length_mm`, `min_deg`); everything is
//! converted to SI (m, rad) on load. Every validation error names the key and
//! the line it is on.

use std::fmt;
use std::path::Path;

use crate::actuation::{ActuationChain, NotchGeometry};
use crate::kinematics::ArmKinematics;

mod file;
mod segment;

pub use file::toml_error_key;

/// The paper's three-arm tool, as shipped in `fixtures/robots/three-arm-tool.toml`.
pub const DEFAULT_ROBOT_TOML: &str = include_str!("../../../fixtures/robots/three-arm-tool.toml");

const MM: f64 = 1e-3;
const DEG: f64 = std::f64::consts::PI / 180.0;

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
    /// The fastest it may be commanded to move, SI per second (m/s or rad/s):
    /// `max_speed_mm_s` / `max_speed_deg_s` in the file. `None` when the file
    /// gives none: the twin then runs it unlimited, and a real bench refuses it.
    pub max_speed: Option<f64>,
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
        file::parse(text, source_name)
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
