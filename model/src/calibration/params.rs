//! The calibrated model's parameters: which ones an arm has, their units,
//! nominal values and bounds, and the groups `--fit` selects.

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

use crate::robot::{Arm, JointKind, Robot, SegmentKind};

const MM: f64 = 1e-3;
const DEG: f64 = PI / 180.0;

/// What part of the chain a parameter belongs to (`--fit` names them).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Group {
    /// The delay of the tracked motion behind the joint stream.
    Lag,
    /// Per-joint gain and offset of the static models.
    Static,
    /// The play (backlash) operators of each joint.
    Hysteresis,
    /// Joints acting on each other: a tendon's tension on the sections before
    /// it, on the rotation and on the insertion.
    Coupling,
    /// l_s, w0, φ0, bending-section and tip lengths, the tip sensor's pose.
    Geometry,
    /// A correction of the tracker-to-base registration.
    Registration,
}

impl Group {
    pub const ALL: [Group; 6] = [
        Group::Lag,
        Group::Static,
        Group::Hysteresis,
        Group::Coupling,
        Group::Geometry,
        Group::Registration,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Group::Lag => "lag",
            Group::Static => "static",
            Group::Hysteresis => "hysteresis",
            Group::Coupling => "coupling",
            Group::Geometry => "geometry",
            Group::Registration => "registration",
        }
    }

    pub fn parse(s: &str) -> Option<Group> {
        Group::ALL.into_iter().find(|g| g.as_str() == s)
    }
}

/// How each tendon-driven joint's hysteresis is modelled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HysteresisModel {
    /// No hysteresis (the nominal model).
    None,
    /// One centred play (backlash) per joint: the simplest model.
    Play,
    /// Prandtl–Ishlinskii: the input and three centred plays of widths w/3,
    /// 2w/3 and w, weighted (the weights sum to one, so the gain stays the
    /// static model's).
    Pi,
}

impl HysteresisModel {
    pub fn as_str(self) -> &'static str {
        match self {
            HysteresisModel::None => "none",
            HysteresisModel::Play => "play",
            HysteresisModel::Pi => "pi",
        }
    }

    /// Number of weighted plays past the first.
    pub(crate) fn extra_plays(self) -> usize {
        match self {
            HysteresisModel::Pi => 3,
            _ => 0,
        }
    }
}

/// What a parameter does, for the evaluator (indices into the arm's joints).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Role {
    Lag,
    /// Time constant of a first-order lag (a motor's position loop).
    MotorTau,
    Gain(usize),
    Offset(usize),
    /// Full width of joint j's play (or of the widest PI play).
    PlayWidth(usize),
    /// Weight of PI play k (1-based) of joint j.
    PiWeight(usize, usize),
    /// Where joint j's play output starts in its band, from −1 (bottom) to +1 (top).
    PlayStart(usize),
    /// Extra rotation play width per rad of total bend.
    RotationPlayPerBend,
    /// The share of that extra width below the drive (0.5: both ways alike).
    RotationPlayBelow,
    /// Bend k (index into the arm's bend joints) loses this much per rad of the bends beyond it.
    BendFromBeyond(usize),
    /// ... with this much friction (lags the release).
    BendFromBeyondFriction(usize),
    /// The rotation turns this much per rad of the last bend ...
    TwistPerLastBend,
    /// ... inside ± this room.
    TwistRoom,
    /// The insertion is pulled back by this much per rad of total bend.
    PullbackPerBend,
    LS,
    W0,
    /// Length of the bend section driven by joint j.
    BendLength(usize),
    TipLength,
    SensorOffset(usize),
    SensorRotation(usize),
    RegistrationTranslation(usize),
    RegistrationRotation(usize),
}

/// One parameter of the calibrated model.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamSpec {
    /// Name with its unit (`proximal.gain`, `lag_s`, `sensor.offset_x_m`).
    pub name: String,
    /// SI unit: `s`, `m`, `rad`, `1`, `rad/rad`, `m/rad`.
    pub unit: &'static str,
    pub group: Group,
    pub nominal: f64,
    pub min: f64,
    pub max: f64,
    /// A typical change, for excitation checks and finite differences.
    pub scale: f64,
    pub(crate) role: Role,
}

fn unit_of(kind: JointKind) -> (&'static str, &'static str) {
    match kind {
        JointKind::Insertion => ("m", "m"),
        _ => ("rad", "rad"),
    }
}

/// Every parameter the calibrated model of `arm` has under `hysteresis`, in a fixed order.
pub fn parameters(robot: &Robot, arm: &Arm, hysteresis: HysteresisModel) -> Vec<ParamSpec> {
    let mut out = Vec::new();
    let mut push =
        |name: String, unit: &'static str, group: Group, nominal: f64, range: (f64, f64), scale: f64, role: Role| {
            out.push(ParamSpec {
                name,
                unit,
                group,
                nominal,
                min: range.0,
                max: range.1,
                scale,
                role,
            });
        };
    push("lag_s".into(), "s", Group::Lag, 0.0, (0.0, 1.0), 0.01, Role::Lag);
    push(
        "motor_tau_s".into(),
        "s",
        Group::Lag,
        0.0,
        (0.0, 0.5),
        0.01,
        Role::MotorTau,
    );
    for (j, joint) in arm.joints.iter().enumerate() {
        let (unit, suffix) = unit_of(joint.kind);
        let linear = joint.kind == JointKind::Insertion;
        let (off_range, off_scale) = if linear {
            (5.0 * MM, 0.1 * MM)
        } else {
            (10.0 * DEG, 0.2 * DEG)
        };
        push(
            format!("{}.gain", joint.name),
            "1",
            Group::Static,
            1.0,
            (0.5, 1.5),
            0.01,
            Role::Gain(j),
        );
        push(
            format!("{}.offset_{suffix}", joint.name),
            unit,
            Group::Static,
            0.0,
            (-off_range, off_range),
            off_scale,
            Role::Offset(j),
        );
    }
    if hysteresis != HysteresisModel::None {
        for (j, joint) in arm.joints.iter().enumerate() {
            let (unit, suffix) = unit_of(joint.kind);
            // A rotation's slack (a tendon pair on a sleeve) can be wide: the
            // three-arm tool's is 0.9 mm of tendon on a 2.5 mm sleeve, 21°.
            let (max, scale) = match joint.kind {
                JointKind::Insertion => (5.0 * MM, 0.1 * MM),
                JointKind::Rotation => (180.0 * DEG, 0.5 * DEG),
                JointKind::Bend => (30.0 * DEG, 0.2 * DEG),
            };
            // A joint whose slack the host compensates (the robot file's
            // backlash, which `JointCodec` adds to the drive on every move
            // up) starts, nominally, with that slack: the compensation then
            // cancels it and the model is the nominal one (eval.rs).
            let host = host_backlash(joint, hysteresis);
            push(
                format!("{}.play_{suffix}", joint.name),
                unit,
                Group::Hysteresis,
                host,
                (0.0, max.max(2.0 * host)),
                scale,
                Role::PlayWidth(j),
            );
            push(
                format!("{}.play_start", joint.name),
                "1",
                Group::Hysteresis,
                if host > 0.0 { 1.0 } else { 0.0 },
                (-1.0, 1.0),
                0.05,
                Role::PlayStart(j),
            );
            for k in 1..=hysteresis.extra_plays() {
                push(
                    format!("{}.pi_weight_{k}", joint.name),
                    "1",
                    Group::Hysteresis,
                    1.0 / (hysteresis.extra_plays() + 1) as f64,
                    (0.0, 1.0),
                    0.02,
                    Role::PiWeight(j, k),
                );
            }
        }
        if has_rotation(arm) && !bend_joints(arm).is_empty() {
            push(
                "rotation.play_per_bend_rad_per_rad".into(),
                "rad/rad",
                Group::Hysteresis,
                0.0,
                (0.0, 5.0),
                0.01,
                Role::RotationPlayPerBend,
            );
            // A tendon pair whose pretensions differ winds up more one way:
            // the share of the widening on the lower side of the band.
            push(
                "rotation.play_per_bend_below".into(),
                "1",
                Group::Hysteresis,
                0.5,
                (0.0, 1.0),
                0.05,
                Role::RotationPlayBelow,
            );
        }
    }
    let bends = bend_joints(arm);
    for (k, &j) in bends.iter().enumerate().take(bends.len().saturating_sub(1)) {
        let name = &arm.joints[j].name;
        push(
            format!("{name}.from_beyond_rad_per_rad"),
            "rad/rad",
            Group::Coupling,
            0.0,
            (-0.5, 0.5),
            0.01,
            Role::BendFromBeyond(k),
        );
        push(
            format!("{name}.from_beyond_friction_rad"),
            "rad",
            Group::Coupling,
            0.0,
            (-10.0 * DEG, 10.0 * DEG),
            0.2 * DEG,
            Role::BendFromBeyondFriction(k),
        );
    }
    if has_rotation(arm) && !bends.is_empty() {
        push(
            "rotation.twist_per_last_bend_rad_per_rad".into(),
            "rad/rad",
            Group::Coupling,
            0.0,
            (-3.0, 3.0),
            0.01,
            Role::TwistPerLastBend,
        );
        // Nominally as wide as it can be, so that it does not bind and the
        // twist's gain has a gradient at the nominal model: the rotation's
        // play bounds the twist (eval.rs, `couple`), and this only narrows it.
        push(
            "rotation.twist_room_rad".into(),
            "rad",
            Group::Coupling,
            180.0 * DEG,
            (0.0, 180.0 * DEG),
            0.5 * DEG,
            Role::TwistRoom,
        );
    }
    if has_insertion(arm) && !bends.is_empty() {
        push(
            "insertion.pullback_m_per_rad".into(),
            "m/rad",
            Group::Coupling,
            0.0,
            (-5.0 * MM, 5.0 * MM),
            0.05 * MM,
            Role::PullbackPerBend,
        );
    }
    let t = &robot.tool;
    push(
        "geometry.l_s_m".into(),
        "m",
        Group::Geometry,
        t.l_s_m,
        (t.l_s_m - 5.0 * MM, t.l_s_m + 5.0 * MM),
        0.1 * MM,
        Role::LS,
    );
    push(
        "geometry.w0_m".into(),
        "m",
        Group::Geometry,
        t.w0_m,
        ((t.w0_m - 1.0 * MM).max(0.0), t.w0_m + 1.0 * MM),
        0.05 * MM,
        Role::W0,
    );
    for seg in &arm.segments {
        match &seg.kind {
            SegmentKind::Bend(b) => {
                let l = b.length_m;
                push(
                    format!("{}.length_m", arm.joints[b.joint].name),
                    "m",
                    Group::Geometry,
                    l,
                    (0.5 * l, 1.5 * l),
                    0.01 * l,
                    Role::BendLength(b.joint),
                );
            }
            SegmentKind::Tip { length_m } => push(
                "tip.length_m".into(),
                "m",
                Group::Geometry,
                *length_m,
                ((length_m - 3.0 * MM).max(0.0), length_m + 3.0 * MM),
                0.05 * MM,
                Role::TipLength,
            ),
            _ => {}
        }
    }
    // The sensor's offset along the tip's axis is the tip length's: one
    // parameter (`tip.length_m`) for both. φ0 is left out for the same
    // reason: under home registration turning the arms' placement about the
    // tool axis moves the tip as the sensor's roll does.
    for (i, axis) in ["x", "y"].iter().enumerate() {
        push(
            format!("sensor.offset_{axis}_m"),
            "m",
            Group::Geometry,
            0.0,
            (-5.0 * MM, 5.0 * MM),
            0.05 * MM,
            Role::SensorOffset(i),
        );
    }
    for (i, axis) in ["x", "y", "z"].iter().enumerate() {
        push(
            format!("sensor.rotation_{axis}_rad"),
            "rad",
            Group::Geometry,
            0.0,
            (-20.0 * DEG, 20.0 * DEG),
            0.2 * DEG,
            Role::SensorRotation(i),
        );
    }
    for (i, axis) in ["x", "y", "z"].iter().enumerate() {
        push(
            format!("registration.translation_{axis}_m"),
            "m",
            Group::Registration,
            0.0,
            (-10.0 * MM, 10.0 * MM),
            0.05 * MM,
            Role::RegistrationTranslation(i),
        );
    }
    for (i, axis) in ["x", "y", "z"].iter().enumerate() {
        push(
            format!("registration.rotation_{axis}_rad"),
            "rad",
            Group::Registration,
            0.0,
            (-10.0 * DEG, 10.0 * DEG),
            0.1 * DEG,
            Role::RegistrationRotation(i),
        );
    }
    out
}

/// The slack of `joint` the host compensates, in the joint's unit: the robot
/// file's backlash through its transmission, under the `play` model (the
/// other models leave the compensation out, and are nominal without it).
pub(crate) fn host_backlash(joint: &crate::robot::Joint, hysteresis: HysteresisModel) -> f64 {
    if hysteresis != HysteresisModel::Play || joint.actuation.backlash_m <= 0.0 {
        return 0.0;
    }
    let a = &joint.actuation;
    (a.joint_from_drive(a.backlash_m) - a.joint_from_drive(0.0)).abs()
}

/// The arm's bend joints in chain order.
pub(crate) fn bend_joints(arm: &Arm) -> Vec<usize> {
    arm.segments
        .iter()
        .filter_map(|s| match &s.kind {
            SegmentKind::Bend(b) => Some(b.joint),
            _ => None,
        })
        .collect()
}

fn has_rotation(arm: &Arm) -> bool {
    arm.joints.iter().any(|j| j.kind == JointKind::Rotation)
}

fn has_insertion(arm: &Arm) -> bool {
    arm.joints.iter().any(|j| j.kind == JointKind::Insertion)
}
