//! The robot model of `cannula`: the robot description file (with each
//! joint's limits and maximum speed), the paper's product-of-exponentials
//! (POE) forward kinematics, position inverse kinematics ([`ik`]), the joint
//! static models (actuation chain), workspace sampling, and the calibrated
//! model with its file ([`calibration`]). docs/model.md states the model and
//! its reference values.
//!
//! Units are SI everywhere inside (m, rad); only the robot file's keys carry mm
//! and degrees, and say so in their names (`w0_mm`, `phi0_deg`).
//!
//! Frames: the robot base frame has its origin on the major cannula's axis at
//! its base, `z` along that axis toward the tip. Arm `j` sits at angle
//! `phi_j = phi0 + (j-1)·2π/n` about `z`, at radius `w0`; its own frame `x_j`
//! points radially outward and `y_j = z × x_j`.

mod actuation;
pub mod calibration;
pub mod ik;
mod kinematics;
mod robot;
mod trig;
mod workspace;

pub use actuation::{ActuationChain, ActuationError, NotchGeometry, Play, Transmission, neutral_axis_offset_m};
pub use kinematics::{ArmKinematics, Twist, chord_minus_length, chord_minus_length_rate};
pub use robot::{
    Arm, BendSection, DEFAULT_ROBOT_TOML, Joint, JointKind, ModelError, Robot, RobotFileError, Segment, SegmentKind,
    Tool, toml_error_key,
};
pub use workspace::{ArmExtents, WorkspaceExtents, WorkspaceSampling, for_each_sample, workspace_extents};
