//! The digital twin: a simulated bench that runs on a virtual clock,
//! deterministically for a seed.
//!
//! command protocol → per-joint motor position controller (gearmotor speed
//! limits) → encoder counts → the plant (the static models plus deviations the
//! nominal model does not know: backlash on every drive, starting centred; a
//! wider rotation slack that widens further with bend; compliance; the distal
//! tendon straightening the proximal bend through friction, twisting the tube
//! inside its slack and pulling it back; geometric offsets; a sensor glued
//! beside the tip and turned) → true joints → FK → tracker frame through a
//! fixed robot-to-tracker placement → Aurora-like measurement of the tip and
//! reference sensors → tip relative to reference. docs/twin.md lists every
//! parameter with its cause, the paper's evidence and the rows it moves.

use cannula_model::{ActuationChain, JointKind, Play, Robot, SegmentKind, Transmission};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::protocol::Protocol;

/// Parameters of the twin. The defaults reproduce the paper's Table I within 25 %
/// (docs/twin.md gives each one's cause, evidence and the rows it moves).
///
/// A TOML file of overrides (`record --twin-config`, `demo --twin-config`)
/// names fields as here, in SI units; fields it leaves out keep their defaults.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct TwinConfig {
    /// Simulation step rate, Hz.
    pub sim_rate_hz: u32,
    /// Commanded, measured and encoder topics' rate, Hz (divides `sim_rate_hz`).
    pub joint_rate_hz: u32,
    /// Tracker frame rate, Hz (divides `sim_rate_hz`).
    pub tracker_rate_hz: u32,
    /// Gearmotor free-running speed at the motor shaft, rev/min (Pololu HPCB 6 V ≈ 31 000).
    pub motor_free_speed_rpm: f64,
    /// Proportional gain of the motor position controllers, 1/s.
    pub controller_gain_per_s: f64,
    /// Relative error of the lead screw travel.
    pub insertion_gain_error: f64,
    /// Backlash of the insertion drive, m.
    pub insertion_backlash_m: f64,
    /// Tendon load pulls the tube back through the insertion drive's
    /// compliance: m of insertion lost per rad of bend in the arm.
    pub axial_pullback_m_per_rad: f64,
    /// Tendon backlash of the proximal bends (every bend but the last), m of stroke.
    pub proximal_backlash_m: f64,
    /// Relative error of the proximal notch lever arm r_i + ȳ.
    pub proximal_lever_error: f64,
    /// Fraction of proximal bend lost to compliance under load.
    pub proximal_compliance: f64,
    /// Tendon backlash of the distal bend (the arm's last), m of stroke.
    pub distal_backlash_m: f64,
    /// Relative error of the distal notch lever arm r_i + ȳ.
    pub distal_lever_error: f64,
    /// Fraction of distal bend lost to compliance under load.
    pub distal_compliance: f64,
    /// Tendon coupling: the tendons of the bends beyond a bend run through it,
    /// and their tension straightens it by this many rad per rad of those bends.
    pub coupling_rad_per_rad: f64,
    /// Friction of that coupling, rad of the coupled loss: the straightening
    /// follows the tension up at once but lags it down by this much, so a
    /// bend springs back only partly when the tendons beyond it are released
    /// (it depends on direction: a play operator on the loss).
    pub coupling_friction_rad: f64,
    /// The distal tendon runs off the tube's axis: its tension twists the tube
    /// about its axis, rad of twist per rad of distal bend, but only as far as
    /// the rotation's slack lets it (the tendons take up the rest).
    pub distal_twist_rad_per_rad: f64,
    /// True rotation tendon slack, m (the nominal model says 0.9 mm).
    pub rotation_slack_m: f64,
    /// The plant's plays start in the middle of their band (the slack taken
    /// up in neither direction, as after a homing nobody knows the last
    /// direction of); `false` starts them as the nominal model's do, at the
    /// top of the band.
    pub plays_start_centred: bool,
    /// Extra rotation dead band per radian of bend in the arm, m of stroke: the
    /// bent tube's friction winds the rotation tendon up before the tip turns.
    pub rotation_windup_m_per_rad: f64,
    /// Relative error of the rotation sleeve radius.
    pub sleeve_radius_error: f64,
    /// Offset of l_s, m.
    pub l_s_offset_m: f64,
    /// Offset of w0, m.
    pub w0_offset_m: f64,
    /// Offset of φ0, rad.
    pub phi0_offset_rad: f64,
    /// Scale of the bending sections' lengths.
    pub bend_length_scale: f64,
    /// Offset of the tip length, m.
    pub tip_length_offset_m: f64,
    /// Where the tip sensor's coil sits in the tip frame, m: glued beside the
    /// tube, its centre a little distal of the model's tip frame (the tip
    /// segment with the coil's cap is longer than drawn). The nominal model
    /// does not know it.
    #[serde(deserialize_with = "vector3", serialize_with = "vector3_out")]
    pub tip_sensor_offset_m: Vector3<f64>,
    /// How the tip sensor's frame is turned in the tip frame (a rotation
    /// vector, rad): a coil glued by hand is rolled and tilted a little.
    #[serde(deserialize_with = "vector3", serialize_with = "vector3_out")]
    pub tip_sensor_rotation_rad: Vector3<f64>,
    /// Tracker white jitter per axis (1σ), m.
    pub jitter_m: f64,
    /// Tracker orientation jitter per axis (1σ), rad.
    pub orientation_jitter_rad: f64,
    /// Amplitude of the smooth field distortion per axis, m.
    pub distortion_m: f64,
    /// Amplitude of the orientation distortion per axis, rad.
    pub orientation_distortion_rad: f64,
    /// Fraction of frames missing in mid-volume (more near the edge).
    pub missing_fraction: f64,
    /// Transport latency from device to recorder, s.
    pub latency_s: f64,
    /// Tracker (field generator) frame ← robot base frame (not in config files).
    #[serde(skip)]
    pub tracker_from_base: Isometry3<f64>,
    /// Robot base frame ← reference sensor (not in config files).
    #[serde(skip)]
    pub base_from_reference: Isometry3<f64>,
}

fn vector3_out<S: serde::Serializer>(v: &Vector3<f64>, s: S) -> Result<S::Ok, S::Error> {
    serde::Serialize::serialize(&[v.x, v.y, v.z], s)
}

fn vector3<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vector3<f64>, D::Error> {
    let [x, y, z] = <[f64; 3] as serde::Deserialize>::deserialize(d)?;
    Ok(Vector3::new(x, y, z))
}

/// A twin configuration file that cannot be used, with where and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{source_name}{at}: {message}")]
pub struct TwinConfigError {
    pub source_name: String,
    /// `:line:column`, when the problem has a place.
    pub at: String,
    pub message: String,
}

impl TwinConfig {
    /// The twin with nothing to hide: every plant deviation and all tracker
    /// noise off, the rotation slack as the nominal model says (0.9 mm). Its
    /// tracked tip is the model's up to controller lag and encoder quantization.
    pub fn ideal() -> TwinConfig {
        TwinConfig {
            insertion_gain_error: 0.0,
            insertion_backlash_m: 0.0,
            axial_pullback_m_per_rad: 0.0,
            proximal_backlash_m: 0.0,
            proximal_lever_error: 0.0,
            proximal_compliance: 0.0,
            distal_backlash_m: 0.0,
            distal_lever_error: 0.0,
            distal_compliance: 0.0,
            coupling_rad_per_rad: 0.0,
            coupling_friction_rad: 0.0,
            distal_twist_rad_per_rad: 0.0,
            rotation_slack_m: 0.9e-3,
            plays_start_centred: false,
            rotation_windup_m_per_rad: 0.0,
            sleeve_radius_error: 0.0,
            l_s_offset_m: 0.0,
            w0_offset_m: 0.0,
            phi0_offset_rad: 0.0,
            bend_length_scale: 1.0,
            tip_length_offset_m: 0.0,
            tip_sensor_offset_m: Vector3::zeros(),
            tip_sensor_rotation_rad: Vector3::zeros(),
            jitter_m: 0.0,
            orientation_jitter_rad: 0.0,
            distortion_m: 0.0,
            orientation_distortion_rad: 0.0,
            ..TwinConfig::default()
        }
    }

    /// The defaults overridden by a TOML text (fields in SI, as in this struct).
    /// Refuses unknown keys, values that are not finite, and values out of
    /// their physical range, naming the key and its line.
    pub fn from_toml_str(text: &str, source_name: &str) -> Result<TwinConfig, TwinConfigError> {
        let err = |at: String, message: String| TwinConfigError {
            source_name: source_name.to_owned(),
            at,
            message,
        };
        let config: TwinConfig = toml::from_str(text).map_err(|e| {
            let at = e.span().map_or(String::new(), |sp| {
                let before = &text[..sp.start.min(text.len())];
                let line = before.matches('\n').count() + 1;
                let column = sp.start - before.rfind('\n').map_or(0, |p| p + 1) + 1;
                format!(":{line}:{column}")
            });
            err(at, e.message().to_owned())
        })?;
        let line_of = |key: &str| {
            text.lines()
                .position(|l| l.trim_start().starts_with(key))
                .map_or(String::new(), |i| format!(":{}:1", i + 1))
        };
        config
            .check()
            .map_err(|(key, why)| err(line_of(&key), format!("{key}: {why}")))?;
        Ok(config)
    }

    /// Reads [`TwinConfig::from_toml_str`] from a file.
    pub fn from_file(path: &std::path::Path) -> Result<TwinConfig, TwinConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| TwinConfigError {
            source_name: path.display().to_string(),
            at: String::new(),
            message: format!("cannot read: {e}"),
        })?;
        TwinConfig::from_toml_str(&text, &path.display().to_string())
    }

    /// The configuration as a TOML text that [`TwinConfig::from_toml_str`] reads back.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// Every real-valued field by name (a vector field once per component).
    pub fn scalars(&self) -> Vec<(String, f64)> {
        let Ok(toml::Value::Table(t)) = toml::Value::try_from(self) else {
            return Vec::new();
        };
        let mut out = Vec::new();
        for (k, v) in t {
            match v {
                toml::Value::Float(x) => out.push((k, x)),
                toml::Value::Array(a) => out.extend(a.iter().filter_map(|x| x.as_float()).map(|x| (k.clone(), x))),
                _ => {}
            }
        }
        out
    }

    /// The first field out of its range, with why.
    fn check(&self) -> Result<(), (String, String)> {
        let scalars = self.scalars();
        for (key, v) in &scalars {
            if !v.is_finite() {
                return Err((key.clone(), format!("must be finite, got {v}")));
            }
        }
        for (key, v) in [
            ("sim_rate_hz", self.sim_rate_hz),
            ("joint_rate_hz", self.joint_rate_hz),
            ("tracker_rate_hz", self.tracker_rate_hz),
        ] {
            if v == 0 || v > self.sim_rate_hz {
                return Err((
                    key.into(),
                    format!("must be in 1..=sim_rate_hz ({}), got {v}", self.sim_rate_hz),
                ));
            }
        }
        if self.missing_fraction < 0.0 || self.missing_fraction > 1.0 {
            return Err((
                "missing_fraction".into(),
                format!("must be in [0, 1], got {}", self.missing_fraction),
            ));
        }
        for (key, &v) in scalars.iter().map(|(k, v)| (k.as_str(), v)) {
            let nonnegative = key.ends_with("backlash_m")
                || key.ends_with("slack_m")
                || key.contains("jitter")
                || key.contains("distortion")
                || key.starts_with("latency")
                || key.contains("speed")
                || key.contains("gain_per_s")
                || key.contains("hysteresis")
                || key.contains("windup");
            if nonnegative && v < 0.0 {
                return Err((key.into(), format!("must be ≥ 0, got {v}")));
            }
        }
        if self.motor_free_speed_rpm <= 0.0 || self.controller_gain_per_s <= 0.0 {
            return Err((
                "motor_free_speed_rpm".into(),
                "and controller_gain_per_s must be > 0".to_owned(),
            ));
        }
        if self.bend_length_scale <= 0.0 {
            return Err((
                "bend_length_scale".into(),
                format!("must be > 0, got {}", self.bend_length_scale),
            ));
        }
        Ok(())
    }
}

impl Default for TwinConfig {
    fn default() -> Self {
        TwinConfig {
            sim_rate_hz: 1000,
            joint_rate_hz: 100,
            tracker_rate_hz: 40,
            motor_free_speed_rpm: 31_000.0,
            controller_gain_per_s: 25.0,
            insertion_gain_error: 0.023,
            insertion_backlash_m: 1.8e-3,
            axial_pullback_m_per_rad: 1.5e-3,
            proximal_backlash_m: 0.02e-3,
            proximal_lever_error: 0.027,
            proximal_compliance: 0.037,
            distal_backlash_m: 0.20e-3,
            distal_lever_error: 0.098,
            distal_compliance: 0.13,
            coupling_rad_per_rad: 0.217,
            coupling_friction_rad: 0.028,
            distal_twist_rad_per_rad: -1.5,
            rotation_slack_m: 1.45e-3,
            plays_start_centred: true,
            rotation_windup_m_per_rad: 6.2e-3,
            sleeve_radius_error: 0.02,
            l_s_offset_m: 0.6e-3,
            w0_offset_m: 0.1e-3,
            phi0_offset_rad: 3f64.to_radians(),
            bend_length_scale: 1.15,
            tip_length_offset_m: 0.3e-3,
            tip_sensor_offset_m: Vector3::new(0.63e-3, 0.47e-3, 0.99e-3),
            tip_sensor_rotation_rad: Vector3::new(0.0243, 0.0168, -0.254),
            jitter_m: 0.015e-3,
            orientation_jitter_rad: 0.05f64.to_radians(),
            distortion_m: 0.5e-3,
            orientation_distortion_rad: 0.3f64.to_radians(),
            missing_fraction: 0.02,
            latency_s: 0.003,
            tracker_from_base: Isometry3::from_parts(
                Translation3::new(0.010, -0.020, 0.055),
                UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 25f64.to_radians()),
            ),
            base_from_reference: Isometry3::from_parts(
                Translation3::new(0.025, 0.010, 0.335),
                UnitQuaternion::from_euler_angles(10f64.to_radians(), 0.0, std::f64::consts::FRAC_PI_2),
            ),
        }
    }
}

/// One sensor in one tracker frame, as a device reports it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorReading {
    /// 1 ok, 2 missing, 3 out of volume (`cannula_msgs/SensorPose` constants).
    pub status: u8,
    /// Tracker frame ← sensor; identity unless ok.
    pub tracker_from_sensor: Isometry3<f64>,
    pub rms_error_m: f64,
    pub port_status: u32,
}

/// reference ← tip = (tracker ← reference)⁻¹ · (tracker ← tip), when both sensors are ok.
pub fn reference_from_tip(reference: &SensorReading, tip: &SensorReading) -> Option<Isometry3<f64>> {
    (reference.status == 1 && tip.status == 1)
        .then(|| reference.tracker_from_sensor.inverse() * tip.tracker_from_sensor)
}

/// What the twin produces, in time order.
#[derive(Debug, Clone, PartialEq)]
pub enum TwinEvent {
    /// Joint-rate sample of all arms' joints, in robot order (arm 1 joints, arm 2 …).
    Joints {
        t_ns: i64,
        commanded: Vec<f64>,
        /// The joints wanted, when `commanded` pre-compensates a calibrated model.
        desired: Option<Vec<f64>>,
        measured: Vec<f64>,
        counts: Vec<i64>,
    },
    /// One tracker frame. `t_ns` is device time; it reaches the recorder `latency_ns` later.
    Tracker {
        t_ns: i64,
        latency_ns: i64,
        frame_number: u32,
        reference: SensorReading,
        tip: SensorReading,
    },
}

struct Motor {
    arm: usize,
    joint: usize,
    nominal: ActuationChain,
    actual: ActuationChain,
    /// The plant's play state. It starts centred (see [`centred_play`]).
    plant_play: Play,
    /// Drive added to the play's output so that the centred start reads as the joint's zero, m.
    play_offset_m: f64,
    kind: JointKind,
    angle_rad: f64,
    target_rad: f64,
    max_speed_rad_s: f64,
    compliance: f64,
}

/// The host's side of the actuation: joints → setpoint counts (with the
/// nominal slack compensation) and encoder counts → measured joints (through
/// the static models). The twin and a real encoder board share it, so both
/// benches measure joints the same way.
#[derive(Debug, Clone)]
pub struct JointCodec {
    chains: Vec<ActuationChain>,
    command_play: Vec<Play>,
    measure_play: Vec<Play>,
    /// (arm, joint name) of each motor, in robot order.
    pub joints: Vec<(usize, String)>,
}

impl JointCodec {
    pub fn new(robot: &Robot) -> JointCodec {
        let mut c = JointCodec {
            chains: Vec::new(),
            command_play: Vec::new(),
            measure_play: Vec::new(),
            joints: Vec::new(),
        };
        for arm in &robot.arms {
            for joint in &arm.joints {
                c.chains.push(joint.actuation);
                c.command_play.push(joint.actuation.new_play());
                c.measure_play.push(joint.actuation.new_play());
                c.joints.push((arm.index, joint.name.clone()));
            }
        }
        c
    }

    /// Number of motors.
    pub fn len(&self) -> usize {
        self.chains.len()
    }

    pub fn is_empty(&self) -> bool {
        self.chains.is_empty()
    }

    /// Setpoint counts of motor `i` for joint value `q` (SI).
    pub fn counts_from_joint(&mut self, i: usize, q: f64) -> Result<i64, cannula_model::ActuationError> {
        self.chains[i].counts_from_joint(q, &mut self.command_play[i])
    }

    /// Measured joint of motor `i` from its encoder counts.
    pub fn joint_from_counts(&mut self, i: usize, counts: i64) -> f64 {
        self.chains[i].joint_from_counts(counts, &mut self.measure_play[i])
    }
}

/// The simulated hardware: gearmotors under position control, the tendon
/// plant with its deviations, and the tracker. It runs one step at a time,
/// so the twin's virtual clock and the emulators' wall clock both drive it.
pub struct Plant {
    config: TwinConfig,
    rng: ChaCha8Rng,
    field: Field,
    actual: Robot,
    motors: Vec<Motor>,
    arm_index: usize,
    /// The tracked arm's bend joints, base first.
    bend_joints: Vec<usize>,
    /// The tracked arm's rotation and insertion joints (among its first 8).
    rotation_joint: Option<usize>,
    insertion_joint: Option<usize>,
    /// The friction of each of those bends' coupling (rad of coupled loss).
    coupling: Vec<Play>,
    /// Total |bend| per arm at the last step, which widens the rotation's dead band.
    bend_load: Vec<f64>,
    bend_now: Vec<f64>,
    /// How far the tracked arm's tube may turn each way inside its rotation slack, rad.
    rotation_room: (f64, f64),
    q_true: [f64; 8],
    first_frame: u32,
    frames: u64,
    tracker_from_reference_true: Isometry3<f64>,
    /// Force the tip sensor missing (fault injection).
    pub tip_missing: bool,
}

impl std::fmt::Debug for Plant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Plant")
            .field("motors", &self.motors.len())
            .field("arm", &self.arm_index)
            .finish()
    }
}

/// One tracker frame of the plant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantFrame {
    pub frame_number: u32,
    pub reference: SensorReading,
    pub tip: SensorReading,
}

impl Plant {
    /// The plant of `robot` with the tracked tip on arm `arm_index` (1-based).
    pub fn new(robot: &Robot, config: &TwinConfig, seed: u64, arm_index: usize) -> Plant {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let field = Field::new(&mut rng);
        let actual = actual_robot(robot, config);
        let mut motors: Vec<Motor> = Vec::new();
        for arm in &robot.arms {
            let last_bend = arm.joints.iter().rposition(|j| j.kind == JointKind::Bend);
            for (k, joint) in arm.joints.iter().enumerate() {
                let speed_rad_s =
                    config.motor_free_speed_rpm / joint.actuation.gear_ratio * std::f64::consts::TAU / 60.0;
                let distal = last_bend == Some(k);
                let actual_chain = actual_chain(&joint.actuation, joint.kind, distal, config);
                motors.push(Motor {
                    arm: arm.index,
                    joint: k,
                    nominal: joint.actuation,
                    actual: actual_chain,
                    plant_play: if config.plays_start_centred {
                        centred_play(actual_chain.backlash_m)
                    } else {
                        actual_chain.new_play()
                    },
                    play_offset_m: if config.plays_start_centred {
                        actual_chain.backlash_m / 2.0
                    } else {
                        0.0
                    },
                    kind: joint.kind,
                    angle_rad: 0.0,
                    target_rad: 0.0,
                    max_speed_rad_s: speed_rad_s,
                    compliance: match (joint.kind, distal) {
                        (JointKind::Bend, true) => config.distal_compliance,
                        (JointKind::Bend, false) => config.proximal_compliance,
                        _ => 0.0,
                    },
                });
            }
        }
        let arm_index = arm_index.clamp(1, robot.arms.len().max(1));
        let bend_joints: Vec<usize> = robot
            .arms
            .get(arm_index - 1)
            .map(|a| {
                a.joints
                    .iter()
                    .enumerate()
                    .filter(|(k, j)| j.kind == JointKind::Bend && *k < 8)
                    .map(|(k, _)| k)
                    .collect()
            })
            .unwrap_or_default();
        let coupling = vec![Play::new(config.coupling_friction_rad); bend_joints.len()];
        let rotation_joint = tracked_joint(&actual, arm_index, JointKind::Rotation);
        let insertion_joint = tracked_joint(&actual, arm_index, JointKind::Insertion);
        let first_frame: u32 = rng.random_range(1_000..100_000);
        Plant {
            config: config.clone(),
            rng,
            field,
            actual,
            motors,
            arm_index,
            bend_joints,
            rotation_joint,
            insertion_joint,
            coupling,
            bend_load: vec![0.0; robot.arms.len()],
            bend_now: vec![0.0; robot.arms.len()],
            rotation_room: (0.0, 0.0),
            q_true: [0.0; 8],
            first_frame,
            frames: 0,
            tracker_from_reference_true: config.tracker_from_base * config.base_from_reference,
            tip_missing: false,
        }
    }

    /// Number of motors.
    pub fn motors(&self) -> usize {
        self.motors.len()
    }

    /// The position setpoint of motor `i`, in encoder counts.
    pub fn set_target_counts(&mut self, i: usize, counts: i64) {
        if let Some(m) = self.motors.get_mut(i) {
            m.target_rad = m.nominal.motor_angle_from_counts(counts);
        }
    }

    /// Moves the motors toward their setpoints for `dt_s`, and the plant with them.
    pub fn step(&mut self, dt_s: f64) {
        let gain = self.config.controller_gain_per_s;
        for m in &mut self.motors {
            let v = (gain * (m.target_rad - m.angle_rad)).clamp(-m.max_speed_rad_s, m.max_speed_rad_s);
            m.angle_rad += v * dt_s;
        }
        // The plant moves every step (its play is path dependent).
        let mut q_true = [0.0f64; 8];
        for m in &mut self.motors {
            if m.kind == JointKind::Rotation {
                m.plant_play.width_m =
                    m.actual.backlash_m + self.config.rotation_windup_m_per_rad * self.bend_load[m.arm - 1];
            }
            let drive = m.actual.drive_from_motor_angle(m.angle_rad);
            let out = m.plant_play.update(drive);
            let q = m.actual.joint_from_drive(out + m.play_offset_m) * (1.0 - m.compliance);
            if m.arm == self.arm_index && m.joint < q_true.len() {
                q_true[m.joint] = q;
                if m.kind == JointKind::Rotation {
                    // How far the tube may turn inside the slack before a tendon takes it up.
                    let per_m = m.actual.joint_from_drive(1.0) - m.actual.joint_from_drive(0.0);
                    let up = (m.plant_play.input_m - out) * per_m;
                    let down = (out - (m.plant_play.input_m - m.plant_play.width_m)) * per_m;
                    self.rotation_room = (-down.abs(), up.abs());
                }
            }
            if m.kind == JointKind::Bend {
                self.bend_now[m.arm - 1] += q.abs();
            }
        }
        self.couple(&mut q_true);
        self.q_true = q_true;
        std::mem::swap(&mut self.bend_load, &mut self.bend_now);
        self.bend_now.iter_mut().for_each(|b| *b = 0.0);
    }

    /// What the joints do to each other on the tracked arm (`q` holds each
    /// joint's own value and becomes the true joints):
    /// - the tendons of the bends beyond a bend run through it, and their
    ///   tension straightens it, through friction (a play operator on the loss);
    /// - the off-axis distal tendon twists the tube about its axis;
    /// - the tendons' load pulls the tube back through the insertion drive.
    fn couple(&mut self, q: &mut [f64; 8]) {
        let c = &self.config;
        let bends = &self.bend_joints;
        let total_bend: f64 = bends.iter().map(|&j| q[j].abs()).sum();
        for (k, &j) in bends.iter().enumerate() {
            let beyond: f64 = bends[k + 1..].iter().map(|&o| q[o]).sum();
            // The loss follows the tension up at once and lags it down by the
            // friction: it stays in [input, input + friction] (a play on the
            // negated input), so a bend straightened by the tendons beyond it
            // springs back only partly when they are released.
            let loss = -self.coupling[k].update(-c.coupling_rad_per_rad * beyond);
            q[j] -= loss;
        }
        if let (Some(r), Some(&d)) = (self.rotation_joint, bends.last()) {
            // A torque turns the tube freely only inside the rotation's slack.
            let (lo, hi) = self.rotation_room;
            q[r] += (c.distal_twist_rad_per_rad * q[d]).clamp(lo, hi);
        }
        if let Some(i) = self.insertion_joint {
            q[i] -= c.axial_pullback_m_per_rad * total_bend;
        }
    }

    /// The encoder counts of every motor.
    pub fn counts(&self) -> Vec<i64> {
        self.motors
            .iter()
            .map(|m| {
                (m.angle_rad * m.nominal.counts_per_motor_rev * m.nominal.gear_ratio / std::f64::consts::TAU).floor()
                    as i64
            })
            .collect()
    }

    /// Sets every motor to the angle its encoder counts say (the plant then
    /// follows a real board's motors).
    pub fn follow_counts(&mut self, counts: &[i64]) {
        for (m, &c) in self.motors.iter_mut().zip(counts) {
            m.angle_rad = m.nominal.motor_angle_from_counts(c);
            m.target_rad = m.angle_rad;
        }
    }

    /// Measures the reference and tip sensors now; frame numbers count up from a seeded start.
    pub fn tracker_frame(&mut self) -> PlantFrame {
        let frame_number = self.first_frame.wrapping_add(self.frames as u32);
        self.frames += 1;
        let config = &self.config;
        let (sigma_p, sigma_r) = (config.jitter_m, config.orientation_jitter_rad);
        let arm = &self.actual.arms[self.arm_index - 1];
        let n = arm.joints.len().min(self.q_true.len());
        let base_from_tip = arm.kinematics().tip_pose(&self.q_true[..n]);
        let tip_from_sensor = Isometry3::from_parts(
            Translation3::from(config.tip_sensor_offset_m),
            UnitQuaternion::from_scaled_axis(config.tip_sensor_rotation_rad),
        );
        let tracker_from_tip_true = config.tracker_from_base * base_from_tip * tip_from_sensor;
        let (rng, field) = (&mut self.rng, &self.field);
        let mut measure = |truth: &Isometry3<f64>, wave: usize| -> SensorReading {
            let p = truth.translation.vector;
            let center = Vector3::new(0.0, 0.0, -0.30);
            let half = Vector3::new(0.24, 0.24, 0.25);
            let r = (p - center).component_div(&half);
            let edge = r.abs().max();
            if edge > 1.0 {
                return SensorReading {
                    status: 3,
                    tracker_from_sensor: Isometry3::identity(),
                    rms_error_m: 0.0,
                    port_status: 0x31 | 0x40,
                };
            }
            let p_missing = config.missing_fraction * (1.0 + 4.0 * edge * edge);
            if rng.random::<f64>() < p_missing {
                return SensorReading {
                    status: 2,
                    tracker_from_sensor: Isometry3::identity(),
                    rms_error_m: 0.0,
                    port_status: 0x31,
                };
            }
            let dp = field.at(&p, wave) * config.distortion_m + gaussian3(rng) * sigma_p;
            let dr = field.at(&p, wave + 3) * config.orientation_distortion_rad + gaussian3(rng) * sigma_r;
            let measured = Isometry3::from_parts(
                Translation3::from(p + dp),
                UnitQuaternion::from_scaled_axis(dr) * truth.rotation,
            );
            SensorReading {
                status: 1,
                tracker_from_sensor: measured,
                rms_error_m: 0.1e-3 + 0.2e-3 * rng.random::<f64>(),
                port_status: if edge > 0.9 { 0x31 | 0x80 } else { 0x31 },
            }
        };
        let reference = measure(&self.tracker_from_reference_true, 0);
        let mut tip = measure(&tracker_from_tip_true, 1);
        if self.tip_missing {
            tip = SensorReading {
                status: 2,
                tracker_from_sensor: Isometry3::identity(),
                rms_error_m: 0.0,
                port_status: 0x31,
            };
        }
        PlantFrame {
            frame_number,
            reference,
            tip,
        }
    }

    /// A latency draw for the frame just measured, ns.
    pub fn latency_ns(&mut self) -> i64 {
        (self.config.latency_s * 1e9) as i64 + (self.rng.random::<f64>() * 2e6) as i64
    }
}

/// The first joint of `kind` among the first 8 of arm `arm_index` (1-based).
fn tracked_joint(robot: &Robot, arm_index: usize, kind: JointKind) -> Option<usize> {
    robot
        .arms
        .get(arm_index - 1)?
        .joints
        .iter()
        .take(8)
        .position(|j| j.kind == kind)
}

/// A play of width `width_m` whose output sits in the middle of its band:
/// the plant's slack is taken up in neither direction at the start, as after
/// assembly or a homing whose last direction nobody knows. (The nominal
/// model's compensation, [`JointCodec`], starts with the output at the top of
/// the band instead; see `cannula_model::Play`.) A first move either way
/// then waits half the band.
fn centred_play(width_m: f64) -> Play {
    Play {
        width_m,
        input_m: 0.0,
        output_m: -width_m / 2.0,
    }
}

/// The twin's copy of the robot as it really is (perturbed geometry).
fn actual_robot(nominal: &Robot, c: &TwinConfig) -> Robot {
    let mut r = nominal.clone();
    r.tool.l_s_m += c.l_s_offset_m;
    r.tool.w0_m += c.w0_offset_m;
    r.tool.phi0_rad += c.phi0_offset_rad;
    for arm in &mut r.arms {
        for seg in &mut arm.segments {
            match &mut seg.kind {
                SegmentKind::Bend(b) => b.length_m *= c.bend_length_scale,
                SegmentKind::Tip { length_m } => *length_m += c.tip_length_offset_m,
                _ => {}
            }
        }
    }
    r.rebuild();
    r
}

fn actual_chain(nominal: &ActuationChain, kind: JointKind, distal: bool, c: &TwinConfig) -> ActuationChain {
    let mut a = *nominal;
    match (&mut a.transmission, kind) {
        (Transmission::LeadScrew { pitch_m }, _) => {
            *pitch_m *= 1.0 + c.insertion_gain_error;
            a.backlash_m = c.insertion_backlash_m;
        }
        (Transmission::TendonNotch { lever_m, .. }, _) => {
            let (lever_error, backlash) = if distal {
                (c.distal_lever_error, c.distal_backlash_m)
            } else {
                (c.proximal_lever_error, c.proximal_backlash_m)
            };
            *lever_m *= 1.0 + lever_error;
            a.backlash_m = backlash;
        }
        (Transmission::TendonSleeve { sleeve_radius_m, .. }, _) => {
            *sleeve_radius_m *= 1.0 + c.sleeve_radius_error;
            a.backlash_m = c.rotation_slack_m;
        }
    }
    a
}

/// Smooth, position-dependent field distortion: a sum of plane waves with seeded directions.
struct Field {
    waves: [(Vector3<f64>, f64); 6],
}

impl Field {
    fn new(rng: &mut ChaCha8Rng) -> Field {
        let wavelength = 0.25;
        let waves = std::array::from_fn(|_| {
            let d = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            let d = if d.norm() < 1e-3 { Vector3::x() } else { d.normalize() };
            (
                d * std::f64::consts::TAU / wavelength,
                rng.random_range(0.0..std::f64::consts::TAU),
            )
        });
        Field { waves }
    }

    /// Three smooth values in [−1, 1] at tracker position `p`, starting at wave `first`.
    fn at(&self, p: &Vector3<f64>, first: usize) -> Vector3<f64> {
        Vector3::from_fn(|i, _| {
            let (k, phase) = self.waves[(first + i) % 6];
            (k.dot(p) + phase).sin()
        })
    }
}

fn gaussian3(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    Vector3::new(
        rng.sample(StandardNormal),
        rng.sample(StandardNormal),
        rng.sample(StandardNormal),
    )
}

/// Runs the twin over `protocol` and hands every event to `sink`, which
/// returns `false` to stop early. `t_ns` values start at 0.
pub fn run(
    robot: &Robot,
    protocol: &Protocol,
    config: &TwinConfig,
    seed: u64,
    sink: impl FnMut(TwinEvent) -> bool,
) -> Result<(), cannula_model::ActuationError> {
    run_compensated(robot, protocol, config, seed, None, sink)
}

/// As [`run`]; with `compensation`, the protocol gives the desired joints and
/// the commands sent are pre-compensated for the calibrated model
/// ([`crate::compensate`]).
pub fn run_compensated(
    robot: &Robot,
    protocol: &Protocol,
    config: &TwinConfig,
    seed: u64,
    compensation: Option<&cannula_model::calibration::CalibratedArm>,
    mut sink: impl FnMut(TwinEvent) -> bool,
) -> Result<(), cannula_model::ActuationError> {
    let mut plant = Plant::new(robot, config, seed, protocol.arm);
    let mut codec = JointCodec::new(robot);
    // Arm joints as the protocol names them: (motor index, name).
    let driven: Vec<(usize, String)> = codec
        .joints
        .iter()
        .enumerate()
        .filter(|(_, (arm, _))| *arm == protocol.arm)
        .map(|(i, (_, name))| (i, name.clone()))
        .collect();
    let dt = 1.0 / config.sim_rate_hz as f64;
    let joint_every = (config.sim_rate_hz / config.joint_rate_hz.max(1)).max(1) as u64;
    let tracker_every = (config.sim_rate_hz / config.tracker_rate_hz.max(1)).max(1) as u64;
    let steps = (protocol.duration_s * config.sim_rate_hz as f64).round() as u64;
    let mut commanded = vec![0.0; codec.len()];
    let mut desired = compensation.map(|_| vec![0.0; codec.len()]);
    let mut compensator = compensation.map(|cal| crate::compensate::Compensator::new(robot, protocol.arm, cal));

    for step in 0..=steps {
        let t = step as f64 * dt;
        let t_ns = (step as i128 * 1_000_000_000 / config.sim_rate_hz as i128) as i64;
        // Commands change at the joint rate, as a host would send them.
        if step % joint_every == 0 {
            let sent = compensator.as_mut().map(|c| c.commands(protocol, t));
            for (i, name) in &driven {
                let wanted = protocol.value(name, t);
                let q = match (&sent, &compensator) {
                    (Some(sent), Some(c)) => c.index(name).map_or(wanted, |k| sent[k]),
                    _ => wanted,
                };
                if let Some(d) = desired.as_mut() {
                    d[*i] = wanted;
                }
                commanded[*i] = q;
                let counts = codec.counts_from_joint(*i, q)?;
                plant.set_target_counts(*i, counts);
            }
        }
        plant.step(dt);
        if step % joint_every == 0 {
            let counts = plant.counts();
            let measured = counts
                .iter()
                .enumerate()
                .map(|(i, &c)| codec.joint_from_counts(i, c))
                .collect();
            if !sink(TwinEvent::Joints {
                t_ns,
                commanded: commanded.clone(),
                desired: desired.clone(),
                measured,
                counts,
            }) {
                return Ok(());
            }
        }
        if step % tracker_every == 0 {
            let frame = plant.tracker_frame();
            let latency_ns = plant.latency_ns();
            if !sink(TwinEvent::Tracker {
                t_ns,
                latency_ns,
                frame_number: frame.frame_number,
                reference: frame.reference,
                tip: frame.tip,
            }) {
                return Ok(());
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every deviation of the plant and the tracker is off in `ideal()`: a
    /// field added later with a non-zero default must be named there too.
    #[test]
    fn ideal_turns_every_deviation_off() {
        let not_deviations = [
            "motor_free_speed_rpm",
            "controller_gain_per_s",
            "missing_fraction",
            "latency_s",
            "rotation_slack_m",
        ];
        for (name, v) in TwinConfig::ideal().scalars() {
            if not_deviations.contains(&name.as_str()) {
                continue;
            }
            let neutral = if name == "bend_length_scale" { 1.0 } else { 0.0 };
            assert_eq!(v, neutral, "{name} is a deviation that ideal() leaves on");
        }
        assert_eq!(TwinConfig::ideal().rotation_slack_m, 0.9e-3);
    }

    /// A config file is read back as written, and bad ones are refused with
    /// the key and its line.
    #[test]
    fn config_files_round_trip_and_refuse_with_the_line() {
        let c = TwinConfig::default();
        assert_eq!(TwinConfig::from_toml_str(&c.to_toml(), "t.toml").unwrap(), c);
        let e = TwinConfig::from_toml_str("jitter_m = 0.0\nbend_lenght_scale = 1.0\n", "t.toml").unwrap_err();
        assert!(e.to_string().starts_with("t.toml:2:"), "{e}");
        assert!(e.to_string().contains("bend_lenght_scale"), "{e}");
        let e = TwinConfig::from_toml_str("\n\ndistal_backlash_m = -1e-4\n", "t.toml").unwrap_err();
        assert_eq!(e.to_string(), "t.toml:3:1: distal_backlash_m: must be ≥ 0, got -0.0001");
        let e = TwinConfig::from_toml_str("missing_fraction = 2.0\n", "t.toml").unwrap_err();
        assert!(e.to_string().contains("missing_fraction"), "{e}");
        let e = TwinConfig::from_toml_str("tip_sensor_offset_m = [1.0, 2.0]\n", "t.toml").unwrap_err();
        assert!(e.to_string().starts_with("t.toml:1:"), "{e}");
    }

    /// A centred play waits half its band for a first move either way.
    #[test]
    fn centred_play_waits_half_the_band_either_way() {
        for sign in [1.0, -1.0] {
            let mut p = centred_play(1e-3);
            let offset = 0.5e-3;
            assert_eq!(p.update(sign * 0.4e-3) + offset, 0.0);
            assert!((p.update(sign * 0.9e-3) + offset - sign * 0.4e-3).abs() < 1e-15);
        }
    }
}
