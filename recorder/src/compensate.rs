//! Commands pre-compensated for a calibrated model (`record --calibration`),
//! for the twin's loop and the bench's alike: the protocol gives the desired
//! joints; the commands sent are those whose effective joints under the
//! calibrated model are the desired ones a lag later — led by the fitted
//! delay, the calibrated geometry's tip aimed at the nominal model's
//! displacement from home (position IK, [`Aim`]), and the static correction,
//! the plays and the coupling inverted ([`CalibratedArm::command_for`]).

use cannula_model::calibration::{Aim, CalibratedArm, EffectiveState};
use cannula_model::ik::{IkOptions, IkSolver};
use cannula_model::{Arm, Robot};
use nalgebra::Vector3;

use crate::Protocol;

/// The compensation of one arm, with the calibrated model's state between ticks.
pub(crate) struct Compensator<'a> {
    nominal: Option<&'a Arm>,
    cal: &'a CalibratedArm,
    state: EffectiveState,
    /// The state before the last [`Compensator::commands`], to redo it with
    /// what was sent ([`Compensator::sent`]).
    before: EffectiveState,
    /// Position IK on the calibrated geometry.
    solver: Option<IkSolver<'a>>,
    /// Where the calibrated tip is aimed, as the analysis of the run looks
    /// for it (`errors --joints desired --calibration`).
    aim: Aim,
    /// The calibrated arm's joint names, in its order, and their limits.
    names: Vec<String>,
    lo: Vec<f64>,
    hi: Vec<f64>,
}

fn tip(arm: &Arm, q: &[f64]) -> Vector3<f64> {
    arm.kinematics().tip_pose(q).translation.vector
}

impl<'a> Compensator<'a> {
    /// For arm `arm` of `robot`, calibrated as `cal`.
    pub(crate) fn new(robot: &'a Robot, arm: usize, cal: &'a CalibratedArm) -> Compensator<'a> {
        let nominal = robot.arm(arm).ok();
        let solver = IkSolver::new(&cal.arm, IkOptions::default()).ok();
        let aim = nominal.map_or(
            Aim {
                home_offset_m: Vector3::zeros(),
            },
            |n| Aim::new(n, cal),
        );
        Compensator {
            nominal,
            cal,
            state: cal.rest_state(),
            before: cal.rest_state(),
            solver,
            aim,
            names: cal.arm.joints.iter().map(|j| j.name.clone()).collect(),
            lo: cal.arm.joints.iter().map(|j| j.min).collect(),
            hi: cal.arm.joints.iter().map(|j| j.max).collect(),
        }
    }

    /// The commands at `t_s` for `protocol`'s desired joints, in the
    /// calibrated arm's joint order ([`Compensator::index`]); moves the
    /// calibrated model's state on.
    pub(crate) fn commands(&mut self, protocol: &Protocol, t_s: f64) -> Vec<f64> {
        let ahead: Vec<f64> = self
            .names
            .iter()
            .map(|n| protocol.value(n, t_s + self.cal.effective_delay_s()))
            .collect();
        self.commands_for(&ahead)
    }

    /// The commands now for the desired joints a delay ahead, `ahead`
    /// (calibrated arm's order); moves the calibrated model's state on.
    fn commands_for(&mut self, ahead: &[f64]) -> Vec<f64> {
        let effective = self.effective(ahead);
        self.before = self.state.clone();
        self.cal.command_for(&mut self.state, &effective, &self.lo, &self.hi)
    }

    /// The commands that were sent after the last [`Compensator::commands`]
    /// (calibrated arm's order): where the speed limiter slewed one, the
    /// calibrated model's state follows what was sent, not what was planned.
    pub(crate) fn sent(&mut self, sent: &[f64], planned: &[f64]) {
        if sent.iter().zip(planned).any(|(a, b)| a != b) {
            self.cal.sent(&mut self.state, &self.before, sent);
        }
    }

    /// Where `joint` is in [`Compensator::commands`], if the arm has it.
    pub(crate) fn index(&self, joint: &str) -> Option<usize> {
        self.names.iter().position(|n| n == joint)
    }

    /// The effective joints whose tip under the calibrated geometry moves from
    /// its home as the nominal model's tip of `desired` moves from its (nearest
    /// `desired`); `desired` itself when the geometry is the nominal one or the
    /// point is out of the calibrated reach.
    fn effective(&self, desired: &[f64]) -> Vec<f64> {
        let (Some(nominal), Some(solver)) = (self.nominal, &self.solver) else {
            return desired.to_vec();
        };
        let target = self.aim.tip_m(&tip(nominal, desired));
        if (tip(&self.cal.arm, desired) - target).norm() < 1e-12 {
            return desired.to_vec();
        }
        let mut from = desired.to_vec();
        self.cal.arm.clamp(&mut from);
        match solver.solve(target, Some(&from)) {
            Ok(s) if s.reached => s.q,
            _ => desired.to_vec(),
        }
    }
}

/// The commands [`compensate_stream`] makes for a desired joint stream.
#[derive(Debug, Clone, PartialEq)]
pub struct CompensatedStream {
    /// Per sample, the arm's commands (SI, the robot file's joint order).
    pub commands: Vec<Vec<f64>>,
    /// The speed limiter's notes of the slews it began (`/cannula/events`
    /// in a recording), with the sample they began at.
    pub slews: Vec<(usize, String)>,
    /// Commands outside a joint's limits, clamped to them.
    pub clamped: u64,
}

/// What is wrong with a desired joint stream.
#[derive(Debug, thiserror::Error)]
pub enum StreamError {
    #[error("the robot has no arm {0}")]
    NoArm(usize),
    #[error("sample {sample}: {count} desired joints, but arm {arm} has {joints}")]
    Width {
        sample: usize,
        count: usize,
        arm: usize,
        joints: usize,
    },
    #[error("sample {sample}: the time {t_s} s is not after the one before ({before_s} s)")]
    Time { sample: usize, t_s: f64, before_s: f64 },
    #[error("sample {sample}: a time or desired joint is not a finite number")]
    NotFinite { sample: usize },
}

/// The commands `record --calibration` sends for a desired joint stream of
/// arm `arm`: at each sample, the desired joints a delay ahead (linear
/// between samples, held after the last), pre-compensated for `cal`
/// ([`CalibratedArm::command_for`]), then through the speed limiter
/// ([`crate::limit::Limiter`]) that every command passes, with the
/// calibrated model's state following what was sent. As in a recording, the
/// arm starts at rest at home (the calibration's rest state), and the
/// limiter's first tick is as long as the stream's first interval. `t_s`
/// rises strictly; `desired[i]` holds the arm's joints in the robot file's
/// order, SI.
pub fn compensate_stream(
    robot: &Robot,
    arm: usize,
    cal: &CalibratedArm,
    t_s: &[f64],
    desired: &[Vec<f64>],
) -> Result<CompensatedStream, StreamError> {
    let nominal = robot.arm(arm).map_err(|_| StreamError::NoArm(arm))?;
    let joints = nominal.joints.len();
    check_stream(arm, joints, t_s, desired)?;
    let n = t_s.len().min(desired.len());
    let mut compensator = Compensator::new(robot, arm, cal);
    let mut limiter = crate::limit::Limiter::new(robot);
    // Where the arm's joints are among the limiter's (every arm's, robot
    // order), and where each is among the compensator's.
    let first = robot
        .arms
        .iter()
        .take_while(|a| a.index != arm)
        .map(|a| a.joints.len())
        .sum::<usize>();
    let slot: Vec<Option<usize>> = nominal.joints.iter().map(|j| compensator.index(&j.name)).collect();
    let delay_s = cal.effective_delay_s();
    let mut out = CompensatedStream {
        commands: Vec::with_capacity(n),
        slews: Vec::new(),
        clamped: 0,
    };
    let mut at = 0; // the last sample at or before the time looked ahead to
    for i in 0..n {
        let ahead_t = t_s[i] + delay_s;
        while at + 1 < n && t_s[at + 1] <= ahead_t {
            at += 1;
        }
        let wanted: Vec<f64> = (0..joints)
            .map(|k| match at + 1 < n && t_s[at] < ahead_t {
                true => {
                    let w = (ahead_t - t_s[at]) / (t_s[at + 1] - t_s[at]);
                    desired[at][k] + (desired[at + 1][k] - desired[at][k]) * w
                }
                false => desired[at][k],
            })
            .collect();
        let mut ahead = vec![0.0; compensator.names.len()];
        scatter(&mut ahead, &slot, &wanted);
        let planned = compensator.commands_for(&ahead);
        let mut targets = vec![f64::NAN; limiter.setpoints().len()];
        for k in 0..joints {
            targets[first + k] = slot[k].map_or(desired[i][k], |s| planned[s]);
        }
        let dt = match i {
            0 => t_s.get(1).map_or(0.0, |t1| t1 - t_s[0]),
            _ => t_s[i] - t_s[i - 1],
        };
        let now_ns = (t_s[i] * 1e9).round() as i64;
        out.slews
            .extend(limiter.tick(now_ns, dt, &targets).into_iter().map(|text| (i, text)));
        let sent_arm = limiter.setpoints()[first..first + joints].to_vec();
        let mut sent = planned.clone();
        scatter(&mut sent, &slot, &sent_arm);
        compensator.sent(&sent, &planned);
        out.commands.push(sent_arm);
    }
    out.clamped = limiter.clamped;
    Ok(out)
}

/// Refuses a stream with a row of the wrong width, a value not finite, or a
/// time not after the one before, naming the first such sample.
fn check_stream(arm: usize, joints: usize, t_s: &[f64], desired: &[Vec<f64>]) -> Result<(), StreamError> {
    for (i, (t, q)) in t_s.iter().zip(desired).enumerate() {
        if q.len() != joints {
            return Err(StreamError::Width {
                sample: i,
                count: q.len(),
                arm,
                joints,
            });
        }
        if !t.is_finite() || q.iter().any(|v| !v.is_finite()) {
            return Err(StreamError::NotFinite { sample: i });
        }
        if i > 0 && *t <= t_s[i - 1] {
            return Err(StreamError::Time {
                sample: i,
                t_s: *t,
                before_s: t_s[i - 1],
            });
        }
    }
    Ok(())
}

/// Writes `values` (the arm's joint order) into `into` (the compensator's)
/// where `slot` places them; a joint the compensator lacks is left as is.
fn scatter(into: &mut [f64], slot: &[Option<usize>], values: &[f64]) {
    for (s, v) in slot.iter().zip(values) {
        if let Some(s) = s {
            into[*s] = *v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cannula_model::calibration::Calibration;

    /// The fixture calibration of arm 1 (plays, coupling, registration), with
    /// its delay a whole number of the stream's 10 ms samples: looked ahead
    /// to, the stream's samples are then the protocol's own values.
    fn calibrated(robot: &Robot) -> CalibratedArm {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../fixtures/calibrations/three-arm-tool-identify.toml"
        );
        let text = std::fs::read_to_string(path).unwrap();
        let mut cal = Calibration::from_toml_str(&text, path)
            .unwrap()
            .model_for(robot, 1, path)
            .unwrap();
        cal.lag_s = 0.04;
        cal.motor_tau_s = 0.0;
        cal
    }

    #[test]
    fn a_desired_stream_gets_the_commands_of_a_compensated_recording() {
        let robot = Robot::three_arm_tool();
        let cal = calibrated(&robot);
        // Reversals (the plays act), a joint faster than its limit (slewed),
        // rests, and every joint of arm 1.
        let protocol = crate::protocol::from_toml_str(
            "name = \"reversals\"\n[joints]\n\
             insertion_mm = [[0, 0], [1, 6], [2, 6], [3, 2]]\n\
             rotation_deg = [[0, 0], [1.5, 40], [3, -20], [4, 0]]\n\
             proximal_deg = [[0, 0], [1, 30], [2, -10], [3, 20], [4, 0]]\n\
             distal_deg = [[0, 0], [0.02, 25], [2.5, -30], [4, 0]]\n",
            "reversals.toml",
        )
        .unwrap();
        let config = crate::TwinConfig::default();
        let (mut t_s, mut desired, mut commanded) = (Vec::new(), Vec::new(), Vec::new());
        crate::twin::run_compensated(&robot, &protocol, &config, 1, Some(&cal), |e| {
            if let crate::TwinEvent::Joints {
                t_ns,
                commanded: c,
                desired: Some(d),
                ..
            } = e
            {
                t_s.push(t_ns as f64 * 1e-9);
                desired.push(d[..4].to_vec());
                commanded.push(c[..4].to_vec());
            }
            true
        })
        .unwrap();
        assert!(t_s.len() > 400);
        let out = compensate_stream(&robot, 1, &cal, &t_s, &desired).unwrap();
        let mut worst = 0.0_f64;
        for (got, want) in out.commands.iter().zip(&commanded) {
            for (g, w) in got.iter().zip(want) {
                worst = worst.max((g - w).abs());
            }
        }
        assert!(worst < 1e-9, "largest difference {worst}");
        // The compensation is not the identity, and the fast distal step slewed.
        let moved = out
            .commands
            .iter()
            .zip(&desired)
            .map(|(c, d)| (c[3] - d[3]).abs())
            .fold(0.0, f64::max);
        assert!(moved > 1e-3, "{moved}");
        assert!(
            out.slews.iter().any(|(_, text)| text.contains("arm1/distal")),
            "{:?}",
            out.slews
        );
    }

    #[test]
    fn a_bad_stream_is_refused_with_its_sample() {
        let robot = Robot::three_arm_tool();
        let cal = calibrated(&robot);
        let q = vec![vec![0.0; 4]; 3];
        let e = compensate_stream(&robot, 1, &cal, &[0.0, 0.01, 0.01], &q).unwrap_err();
        assert_eq!(
            e.to_string(),
            "sample 2: the time 0.01 s is not after the one before (0.01 s)"
        );
        let e = compensate_stream(&robot, 1, &cal, &[0.0, 0.01], &[vec![0.0; 4], vec![0.0; 3]]).unwrap_err();
        assert_eq!(e.to_string(), "sample 1: 3 desired joints, but arm 1 has 4");
        let e = compensate_stream(&robot, 1, &cal, &[0.0, f64::NAN], &q[..2]).unwrap_err();
        assert!(e.to_string().contains("sample 1"), "{e}");
        assert!(matches!(
            compensate_stream(&robot, 4, &cal, &[0.0], &q[..1]),
            Err(StreamError::NoArm(4))
        ));
        assert!(
            compensate_stream(&robot, 1, &cal, &[], &[])
                .unwrap()
                .commands
                .is_empty()
        );
    }
}
