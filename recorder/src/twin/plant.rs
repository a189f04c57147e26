//! The simulated hardware the twin steps: gearmotors under position
//! control, the tendon plant with its deviations, and the tracker.

use cannula_model::{ActuationChain, JointKind, Play, Robot, SegmentKind, Transmission};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::{SensorReading, TwinConfig};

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

#[cfg(test)]
mod tests {
    use super::*;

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
