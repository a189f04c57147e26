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
        let effective = self.effective(&ahead);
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
