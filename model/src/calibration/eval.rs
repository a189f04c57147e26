//! The calibrated model of one arm, evaluated: joint stream → delay → static
//! correction → hysteresis → coupling → FK of the corrected geometry → tip
//! sensor → registration correction.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::params::{HysteresisModel, ParamSpec, Role, bend_joints, host_backlash};
use crate::actuation::Play;
use crate::robot::{Arm, JointKind, Robot, SegmentKind};

/// A play (backlash) centred on its input: the output stays within ± half the
/// width of the input and moves only when pushed. It starts at rest with its
/// output at `start` × half the width from its input (0: equal to it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CentredPlay {
    pub half_width: f64,
    pub output: Option<f64>,
    /// Where the output starts in the band, −1 (bottom) to +1 (top).
    pub start: f64,
}

impl CentredPlay {
    pub fn new(width: f64) -> CentredPlay {
        CentredPlay::starting_at(width, 0.0)
    }

    /// A play whose output starts at `start` (−1 to 1) of its band.
    pub fn starting_at(width: f64, start: f64) -> CentredPlay {
        CentredPlay {
            half_width: 0.5 * width.max(0.0),
            output: None,
            start: start.clamp(-1.0, 1.0),
        }
    }

    /// The output for input `x` (the first call sets the rest state).
    #[inline]
    pub fn update(&mut self, x: f64) -> f64 {
        let y = match self.output {
            None => x + self.start * self.half_width,
            Some(y) => y.clamp(x - self.half_width, x + self.half_width),
        };
        self.output = Some(y);
        y
    }

    /// As [`CentredPlay::update`], with a width that changes with time.
    #[inline]
    pub fn update_with_width(&mut self, x: f64, width: f64) -> f64 {
        self.half_width = 0.5 * width.max(0.0);
        self.update(x)
    }
}

/// The memory of a calibrated model between samples: each joint's plays and
/// the coupling's friction.
#[derive(Debug, Clone, PartialEq)]
pub struct EffectiveState {
    plays: Vec<Vec<CentredPlay>>,
    /// The host's compensation of each joint's slack, as `JointCodec` keeps
    /// it (joint units), where the model has it.
    host: Vec<Option<Play>>,
    friction: Vec<Option<f64>>,
    /// The last commands [`CalibratedArm::command_for`] gave.
    last_command: Option<Vec<f64>>,
}

#[derive(Debug, Clone)]
struct JointCorrection {
    gain: f64,
    offset: f64,
    /// (width, weight) of each play; the input's own weight is 1 − Σ weights.
    plays: Vec<(f64, f64)>,
    /// Where the plays start in their bands (−1 to 1).
    start: f64,
    /// The slack the host compensates, joint units (0: none).
    host: f64,
}

/// The calibrated model of one arm for one set of parameter values.
#[derive(Debug, Clone)]
pub struct CalibratedArm {
    /// The arm with the corrected geometry.
    pub arm: Arm,
    /// The pure delay, s.
    pub lag_s: f64,
    /// The time constant of a first-order lag before it, s (0: none): the
    /// tracked motion follows the joints as a motor's position loop follows
    /// its setpoint. For a ramp it is a delay of `motor_tau_s`; at a start or
    /// a reversal it rounds the corner.
    pub motor_tau_s: f64,
    joints: Vec<JointCorrection>,
    model: HysteresisModel,
    bends: Vec<usize>,
    rotation: Option<usize>,
    insertion: Option<usize>,
    rotation_play_per_bend: f64,
    /// The share of the bend's widening below the drive.
    rotation_play_below: f64,
    /// Per bend but the last: (loss per rad of the bends beyond, friction).
    from_beyond: Vec<(f64, f64)>,
    twist_per_last_bend: f64,
    twist_room: f64,
    pullback_per_bend: f64,
    /// The tip sensor's frame in the tip frame.
    pub tip_from_sensor: Isometry3<f64>,
    /// Applied after the log's registration: base_from_reference ← this · base_from_reference.
    pub registration_correction: Isometry3<f64>,
}

impl CalibratedArm {
    /// The model of arm `arm_index` (1-based) of `robot` with `values` for `specs`.
    pub fn new(
        robot: &Robot,
        arm_index: usize,
        model: HysteresisModel,
        specs: &[ParamSpec],
        values: &[f64],
    ) -> CalibratedArm {
        let mut robot = robot.clone();
        let nominal_arm = &robot.arms[arm_index - 1];
        let n = nominal_arm.joints.len();
        let bends = bend_joints(nominal_arm);
        let mut out = CalibratedArm {
            arm: nominal_arm.clone(),
            lag_s: 0.0,
            motor_tau_s: 0.0,
            joints: vec![
                JointCorrection {
                    gain: 1.0,
                    offset: 0.0,
                    plays: Vec::new(),
                    start: 0.0,
                    host: 0.0,
                };
                n
            ],
            model,
            rotation: nominal_arm.joints.iter().position(|j| j.kind == JointKind::Rotation),
            insertion: nominal_arm.joints.iter().position(|j| j.kind == JointKind::Insertion),
            from_beyond: vec![(0.0, 0.0); bends.len().saturating_sub(1)],
            bends,
            rotation_play_per_bend: 0.0,
            rotation_play_below: 0.5,
            twist_per_last_bend: 0.0,
            twist_room: 0.0,
            pullback_per_bend: 0.0,
            tip_from_sensor: Isometry3::identity(),
            registration_correction: Isometry3::identity(),
        };
        let extra = model.extra_plays();
        let mut widths = vec![0.0; n];
        let mut weights = vec![vec![0.0; extra]; n];
        let (mut sensor_p, mut sensor_r) = (Vector3::zeros(), Vector3::zeros());
        let (mut reg_p, mut reg_r) = (Vector3::zeros(), Vector3::zeros());
        let mut geometry_changed = false;
        let mut bend_lengths: Vec<(usize, f64)> = Vec::new();
        let mut tip_length = None;
        for (spec, &v) in specs.iter().zip(values) {
            match spec.role {
                Role::Lag => out.lag_s = v,
                Role::MotorTau => out.motor_tau_s = v,
                Role::Gain(j) => out.joints[j].gain = v,
                Role::Offset(j) => out.joints[j].offset = v,
                Role::PlayWidth(j) => widths[j] = v,
                Role::PiWeight(j, k) => weights[j][k - 1] = v,
                Role::PlayStart(j) => out.joints[j].start = v,
                Role::RotationPlayPerBend => out.rotation_play_per_bend = v,
                Role::RotationPlayBelow => out.rotation_play_below = v,
                Role::BendFromBeyond(k) => out.from_beyond[k].0 = v,
                Role::BendFromBeyondFriction(k) => out.from_beyond[k].1 = v,
                Role::TwistPerLastBend => out.twist_per_last_bend = v,
                Role::TwistRoom => out.twist_room = v,
                Role::PullbackPerBend => out.pullback_per_bend = v,
                Role::LS => {
                    geometry_changed |= robot.tool.l_s_m != v;
                    robot.tool.l_s_m = v;
                }
                Role::W0 => {
                    geometry_changed |= robot.tool.w0_m != v;
                    robot.tool.w0_m = v;
                }
                Role::BendLength(j) => bend_lengths.push((j, v)),
                Role::TipLength => tip_length = Some(v),
                Role::SensorOffset(i) => sensor_p[i] = v,
                Role::SensorRotation(i) => sensor_r[i] = v,
                Role::RegistrationTranslation(i) => reg_p[i] = v,
                Role::RegistrationRotation(i) => reg_r[i] = v,
            }
        }
        for (j, c) in out.joints.iter_mut().enumerate() {
            c.host = host_backlash(&nominal_arm.joints[j], model);
            c.plays = match model {
                HysteresisModel::None => Vec::new(),
                HysteresisModel::Play => vec![(widths[j], 1.0)],
                HysteresisModel::Pi => (1..=extra)
                    .map(|k| (widths[j] * k as f64 / extra as f64, weights[j][k - 1]))
                    .collect(),
            };
        }
        let arm = &mut robot.arms[arm_index - 1];
        for seg in &mut arm.segments {
            match &mut seg.kind {
                SegmentKind::Bend(b) => {
                    if let Some(&(_, l)) = bend_lengths.iter().find(|(j, _)| *j == b.joint) {
                        geometry_changed |= b.length_m != l;
                        b.length_m = l;
                    }
                }
                SegmentKind::Tip { length_m } => {
                    if let Some(l) = tip_length {
                        geometry_changed |= *length_m != l;
                        *length_m = l;
                    }
                }
                _ => {}
            }
        }
        if geometry_changed {
            robot.rebuild();
        }
        out.arm = robot.arms[arm_index - 1].clone();
        out.tip_from_sensor =
            Isometry3::from_parts(Translation3::from(sensor_p), UnitQuaternion::from_scaled_axis(sensor_r));
        out.registration_correction =
            Isometry3::from_parts(Translation3::from(reg_p), UnitQuaternion::from_scaled_axis(reg_r));
        out
    }

    /// The delay a slow ramp sees: the pure delay plus the first-order lag's time constant, s.
    pub fn effective_delay_s(&self) -> f64 {
        self.lag_s + self.motor_tau_s.max(0.0)
    }

    /// The hysteresis model in use.
    pub fn hysteresis(&self) -> HysteresisModel {
        self.model
    }

    /// The effective joints at every sample of a joint stream (in time order,
    /// starting from rest at its first sample): static correction, hysteresis
    /// and coupling, flat (`joint_count` values per sample). The delay is not
    /// applied here (plays are rate-independent, so the delay commutes with
    /// them): evaluate at `t − lag`.
    pub fn effective_joints(&self, q: &[Vec<f64>]) -> Vec<f64> {
        self.effective_joints_of(q.iter().map(Vec::as_slice))
    }

    /// [`CalibratedArm::effective_joints`] of samples given as slices (rows
    /// of a flat buffer).
    pub fn effective_joints_of<'q>(&self, q: impl IntoIterator<Item = &'q [f64]>) -> Vec<f64> {
        let n = self.joints.len();
        let mut state = self.rest_state();
        let q = q.into_iter();
        let mut out = Vec::with_capacity(q.size_hint().0 * n);
        let mut e = vec![0.0; n];
        for sample in q {
            self.step(&mut state, sample, &mut e);
            out.extend_from_slice(&e);
        }
        out
    }

    /// The calibrated arm with each joint's limits moved through the static
    /// correction (gain, offset): the effective joints that commands within
    /// the limits reach at rest (before the plays and the coupling).
    pub fn effective_arm(&self) -> Arm {
        let mut arm = self.arm.clone();
        for (j, c) in arm.joints.iter_mut().zip(&self.joints) {
            let (a, b) = (c.gain * j.min + c.offset, c.gain * j.max + c.offset);
            (j.min, j.max) = (a.min(b), a.max(b));
        }
        arm
    }

    /// The state of the plays and the coupling's friction before the first sample.
    pub fn rest_state(&self) -> EffectiveState {
        EffectiveState {
            plays: self
                .joints
                .iter()
                .map(|c| {
                    c.plays
                        .iter()
                        .map(|&(w, _)| CentredPlay::starting_at(w, c.start))
                        .collect()
                })
                .collect(),
            host: self
                .joints
                .iter()
                .map(|c| (c.host > 0.0).then(|| Play::new(c.host)))
                .collect(),
            friction: vec![None; self.from_beyond.len()],
            last_command: None,
        }
    }

    /// One sample of [`CalibratedArm::effective_joints`]: the effective joints
    /// `e` of the joint sample `sample`, moving `state` on.
    pub fn step(&self, state: &mut EffectiveState, sample: &[f64], e: &mut [f64]) {
        for (j, c) in self.joints.iter().enumerate() {
            let q = sample.get(j).copied().unwrap_or(0.0);
            e[j] = c.gain * self.drive(state, j, q) + c.offset;
        }
        let total_bend: f64 = self.bends.iter().map(|&b| e[b].abs()).sum();
        let mut slack = None;
        for (j, c) in self.joints.iter().enumerate() {
            if c.plays.is_empty() {
                continue;
            }
            let x = e[j];
            // Play: the play alone; PI: the input weighted by what the plays leave.
            let mut y = match self.model {
                HysteresisModel::Pi => x * (1.0 - c.plays.iter().map(|p| p.1).sum::<f64>()),
                _ => 0.0,
            };
            let extra = self.play_extra(j, total_bend);
            // The band widened by `extra`, its centre moved so that the
            // share `below` of it lies below the drive.
            let centre = x + self.play_shift(j, extra);
            for (play, &(w, weight)) in state.plays[j].iter_mut().zip(&c.plays) {
                y += weight * play.update_with_width(centre, w + extra);
            }
            if Some(j) == self.rotation {
                // How far the tube may still turn each way inside its widest
                // play's band before a tendon takes it up.
                let half = 0.5 * (c.plays.iter().map(|p| p.0).fold(0.0, f64::max) + extra).max(0.0);
                slack = Some((centre - half - y, centre + half - y));
            }
            e[j] = y;
        }
        self.couple(e, &mut state.friction, slack);
    }

    /// What joint `j`'s drive does for command `q`, in joint units, moving
    /// the host's compensation on: the command itself, or where the host
    /// compensates a slack, the command plus that slack after a move up
    /// (`Play::input_for`, as `JointCodec` sends it), less half the slack,
    /// so that a play of that width starting at the top of its band
    /// (`play_start` = 1) gives the command back: the nominal model.
    #[inline]
    fn drive(&self, state: &mut EffectiveState, j: usize, q: f64) -> f64 {
        match state.host.get_mut(j).and_then(Option::as_mut) {
            Some(h) => {
                let m = h.input_for(q);
                h.update(m);
                m - 0.5 * h.width_m
            }
            None => q,
        }
    }

    /// How far the centre of joint `j`'s band moves when the bends widen it
    /// by `extra`: none when the widening is shared alike, `extra`/2 down
    /// when all of it lies below the drive.
    #[inline]
    fn play_shift(&self, j: usize, extra: f64) -> f64 {
        if Some(j) == self.rotation {
            (0.5 - self.rotation_play_below) * extra
        } else {
            0.0
        }
    }

    /// The widening of joint `j`'s play by the bends (the rotation's dead band).
    fn play_extra(&self, j: usize, total_bend: f64) -> f64 {
        if Some(j) == self.rotation {
            self.rotation_play_per_bend * total_bend
        } else {
            0.0
        }
    }

    /// The joint commands whose effective joints are `desired`, from `state`
    /// (which they then move on), within `lo`/`hi` (the joint limits).
    ///
    /// Each joint's effective value is monotone non-decreasing in its own
    /// command (the host's compensation, the static correction, the plays,
    /// and the twist clamped into the rotation's band all keep the order), so
    /// each command is found by bisection through [`CalibratedArm::step`]
    /// itself, one joint at a time in the order the coupling runs (the last
    /// bend first, whose tendon acts on the bends before it, the rotation and
    /// the insertion after the bends that widen and pull them), in sweeps
    /// until every joint is met. A command that already gives its joint is
    /// kept (a held play stays held). Where no command gives the desired
    /// value (a slack narrower than the one the host compensates jumps at a
    /// reversal; a limit), the nearest is taken.
    pub fn command_for(&self, state: &mut EffectiveState, desired: &[f64], lo: &[f64], hi: &[f64]) -> Vec<f64> {
        let n = self.joints.len();
        let mut u = state.last_command.clone().unwrap_or_else(|| desired.to_vec());
        let mut e = vec![0.0; n];
        let order: Vec<usize> = self
            .bends
            .iter()
            .rev()
            .copied()
            .chain((0..n).filter(|j| !self.bends.contains(j)))
            .collect();
        let tolerance = |j: usize| 1e-12 * (1.0 + desired[j].abs());
        for _ in 0..4 {
            let mut met = true;
            for &j in &order {
                let (a0, b0) = (lo[j].min(hi[j]), hi[j].max(lo[j]));
                let mut miss = |v: f64, u: &mut [f64]| {
                    let keep = u[j];
                    u[j] = v;
                    let mut trial = state.clone();
                    self.step(&mut trial, u, &mut e);
                    u[j] = keep;
                    e[j] - desired[j]
                };
                if miss(u[j], &mut u).abs() <= tolerance(j) {
                    continue;
                }
                met = false;
                let (mut a, mut b) = (a0, b0);
                let (fa, fb) = (miss(a, &mut u), miss(b, &mut u));
                if fa >= 0.0 {
                    u[j] = a;
                    continue;
                }
                if fb <= 0.0 {
                    u[j] = b;
                    continue;
                }
                let (mut best, mut best_miss) = (a, fa.abs());
                for _ in 0..64 {
                    let mid = 0.5 * (a + b);
                    if mid <= a || mid >= b {
                        break;
                    }
                    let f = miss(mid, &mut u);
                    if f.abs() < best_miss {
                        (best, best_miss) = (mid, f.abs());
                    }
                    if f < 0.0 {
                        a = mid;
                    } else {
                        b = mid;
                    }
                    if best_miss <= tolerance(j) {
                        break;
                    }
                }
                u[j] = best;
            }
            if met {
                break;
            }
        }
        self.step(state, &u, &mut e);
        state.last_command = Some(u.clone());
        u
    }

    /// What [`CalibratedArm::command_for`] did to `state`, redone for the
    /// commands actually sent (a speed limiter may have slewed some):
    /// `before` is the state `command_for` started from.
    pub fn sent(&self, state: &mut EffectiveState, before: &EffectiveState, sent: &[f64]) {
        *state = before.clone();
        let mut e = vec![0.0; self.joints.len()];
        self.step(state, sent, &mut e);
        state.last_command = Some(sent.to_vec());
    }

    /// Home: every joint at zero, clamped into the calibrated arm's limits
    /// (as the IK's home).
    pub fn home(&self) -> Vec<f64> {
        self.arm.joints.iter().map(|j| 0f64.clamp(j.min, j.max)).collect()
    }

    /// Number of joints per sample of [`CalibratedArm::effective_joints`].
    pub fn joint_count(&self) -> usize {
        self.joints.len()
    }

    /// The joints' action on each other (`e` holds each joint's own
    /// effective value and becomes the coupled one). `slack` is the room the
    /// rotation's play leaves its tube each way, where it has one: the last
    /// bend's tendon twists the tube only that far (and within ± the twist's
    /// room), as a torque turns a tube freely only inside its slack.
    fn couple(&self, e: &mut [f64], friction: &mut [Option<f64>], slack: Option<(f64, f64)>) {
        let total_bend: f64 = self.bends.iter().map(|&b| e[b].abs()).sum();
        for (k, &(gain, _)) in self.from_beyond.iter().enumerate() {
            let beyond: f64 = self.bends[k + 1..].iter().map(|&o| e[o]).sum();
            let j = self.bends[k];
            // The loss follows the tension up at once and lags its release by
            // the friction: it stays within [x, x + f] of its input x.
            let x = gain * beyond;
            let f = self.from_beyond[k].1;
            let (lo, hi) = (x.min(x + f), x.max(x + f));
            let loss = friction[k].map_or(x, |y| y.clamp(lo, hi));
            friction[k] = Some(loss);
            e[j] -= loss;
        }
        if let (Some(r), Some(&d)) = (self.rotation, self.bends.last()) {
            let room = self.twist_room.max(0.0);
            let (lo, hi) = slack.map_or((-room, room), |(lo, hi)| {
                (lo.max(-room).min(0.0), hi.min(room).max(0.0))
            });
            e[r] += (self.twist_per_last_bend * e[d]).clamp(lo, hi);
        }
        if let Some(i) = self.insertion {
            e[i] -= self.pullback_per_bend * total_bend;
        }
    }

    /// The tip sensor's frame in the base frame for effective joints `q`.
    #[inline]
    pub fn base_from_sensor(&self, q: &[f64]) -> Isometry3<f64> {
        self.arm.kinematics().tip_pose(q) * self.tip_from_sensor
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_centred_play_lags_by_half_its_width_and_rests_where_it_started() {
        let mut p = CentredPlay::new(2.0);
        assert_eq!(p.update(5.0), 5.0);
        assert_eq!(p.update(5.5), 5.0);
        assert_eq!(p.update(7.0), 6.0);
        assert_eq!(p.update(6.5), 6.0);
        assert_eq!(p.update(3.0), 4.0);
    }

    /// A calibrated arm with every joint-space effect switched on.
    /// `host`: the robot file's rotation backlash, which the host
    /// compensates (the three-arm tool's 0.9 mm), or none.
    fn distorted(model: HysteresisModel, host: bool) -> CalibratedArm {
        let robot = if host {
            Robot::three_arm_tool()
        } else {
            let text = crate::robot::DEFAULT_ROBOT_TOML.replace("backlash_mm = 0.9", "backlash_mm = 0.0");
            Robot::from_toml_str(&text, "no-backlash.toml").unwrap()
        };
        let arm = &robot.arms[0];
        let specs = super::super::params::parameters(&robot, arm, model);
        let values: Vec<f64> = specs
            .iter()
            .map(|s| match s.role {
                Role::Gain(_) => 0.93,
                Role::Offset(j) => 0.001 * (j as f64 + 1.0),
                // The rotation's slack wider than the 0.36 rad the host
                // compensates (as the twin's is): every trajectory reachable.
                Role::PlayWidth(j) => [0.0004, 0.5, 0.04, 0.06][j.min(3)],
                Role::PiWeight(_, _) => 0.2,
                Role::RotationPlayPerBend => 0.1,
                Role::BendFromBeyond(_) => 0.05,
                Role::BendFromBeyondFriction(_) => 0.01,
                Role::TwistPerLastBend => 0.03,
                Role::TwistRoom => 0.02,
                Role::PullbackPerBend => 0.0005,
                _ => s.nominal,
            })
            .collect();
        CalibratedArm::new(&robot, 1, model, &specs, &values)
    }

    #[test]
    fn commands_for_a_trajectory_give_it_back_as_effective_joints() {
        for (model, host) in [
            (HysteresisModel::Play, false),
            (HysteresisModel::Play, true),
            (HysteresisModel::None, false),
        ] {
            let cal = distorted(model, host);
            let (lo, hi) = (vec![-1.0, -10.0, -1.0, -2.0], vec![1.0, 10.0, 2.0, 2.0]);
            // Up and down each joint, overlapping: the plays reverse, the coupling acts.
            let desired: Vec<Vec<f64>> = (0..4000)
                .map(|k| {
                    let t = k as f64 * 0.01;
                    vec![
                        0.01 * (0.3 * t).sin().abs(),
                        1.2 * (0.2 * t).sin(),
                        0.25 * (0.5 * t).sin().abs(),
                        0.6 * (0.35 * t).sin(),
                    ]
                })
                .collect();
            let mut state = cal.rest_state();
            let sent: Vec<Vec<f64>> = desired
                .iter()
                .map(|d| cal.command_for(&mut state, d, &lo, &hi))
                .collect();
            // Replayed through the model from rest, independently of the inversion's state.
            let effective = cal.effective_joints(&sent);
            let worst = effective
                .chunks_exact(4)
                .zip(&desired)
                .flat_map(|(e, d)| e.iter().zip(d).map(|(a, b)| (a - b).abs()))
                .fold(0.0, f64::max);
            let missed = effective
                .chunks_exact(4)
                .zip(&desired)
                .filter(|(e, d)| e.iter().zip(d.iter()).any(|(a, b)| (a - b).abs() > 1e-9))
                .count();
            if host {
                // The host's compensation moves the drive by its slack at a
                // reversal, and with it the band edges that bound the twist:
                // the rotation jumps there, by at most the twist's room (0.02
                // rad here), and no command reaches inside the jump.
                assert!(
                    worst <= 0.02 + 1e-9,
                    "{model:?} with the host's compensation: off by {worst}"
                );
                assert!(
                    missed * 20 <= desired.len(),
                    "{missed} of {} samples missed",
                    desired.len()
                );
            } else {
                assert!(worst < 1e-9, "{model:?}: effective joints off the desired by {worst}");
            }
            // Without compensation the model is visibly off.
            let plain = cal.effective_joints(&desired);
            let off = plain
                .chunks_exact(4)
                .zip(&desired)
                .flat_map(|(e, d)| e.iter().zip(d).map(|(a, b)| (a - b).abs()))
                .fold(0.0, f64::max);
            assert!(off > 1e-3, "{model:?}: {off}");
        }
    }
}
