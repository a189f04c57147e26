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

use cannula_model::{ActuationChain, Play, Robot};
use nalgebra::Isometry3;

use crate::protocol::Protocol;

mod config;
mod plant;

pub use config::{TwinConfig, TwinConfigError};
pub use plant::{Plant, PlantFrame};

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
    /// A command faster than its joint may move began to be slewed
    /// ([`crate::limit::Limiter`]); on `/cannula/events`.
    Slewed { t_ns: i64, text: String },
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
    let mut targets = vec![0.0; codec.len()];
    let mut limiter = crate::limit::Limiter::new(robot);
    let joint_dt = joint_every as f64 * dt;
    let mut desired = compensation.map(|_| vec![0.0; codec.len()]);
    let mut compensator = compensation.map(|cal| crate::compensate::Compensator::new(robot, protocol.arm, cal));

    for step in 0..=steps {
        let t = step as f64 * dt;
        let t_ns = (step as i128 * 1_000_000_000 / config.sim_rate_hz as i128) as i64;
        // Commands change at the joint rate, as a host would send them.
        if step % joint_every == 0 {
            let planned = compensator.as_mut().map(|c| c.commands(protocol, t));
            for (i, name) in &driven {
                let wanted = protocol.value(name, t);
                let q = match (&planned, &compensator) {
                    (Some(planned), Some(c)) => c.index(name).map_or(wanted, |k| planned[k]),
                    _ => wanted,
                };
                if let Some(d) = desired.as_mut() {
                    d[*i] = wanted;
                }
                targets[*i] = q;
            }
            // Every command, compensated or not, through the one limiter.
            for text in limiter.tick(t_ns, joint_dt, &targets) {
                if !sink(TwinEvent::Slewed { t_ns, text }) {
                    return Ok(());
                }
            }
            commanded.copy_from_slice(limiter.setpoints());
            if let (Some(c), Some(planned)) = (compensator.as_mut(), &planned) {
                let sent: Vec<f64> = (0..planned.len())
                    .map(|k| {
                        driven
                            .iter()
                            .find(|(_, n)| c.index(n) == Some(k))
                            .map_or(planned[k], |(i, _)| commanded[*i])
                    })
                    .collect();
                c.sent(&sent, planned);
            }
            for (i, _) in &driven {
                let counts = codec.counts_from_joint(*i, commanded[*i])?;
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
