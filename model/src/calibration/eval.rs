//! The calibrated model of one arm, evaluated: joint stream → delay → static
//! correction → hysteresis → coupling → FK of the corrected geometry → tip
//! sensor → registration correction.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::params::{HysteresisModel, ParamSpec, Role, bend_joints};
use crate::robot::{Arm, JointKind, Robot, SegmentKind};

/// A play (backlash) centred on its input: the output stays within ± half the
/// width of the input and moves only when pushed. It starts at rest with its
/// output equal to its input, so at rest the model is the nominal one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CentredPlay {
    pub half_width: f64,
    pub output: Option<f64>,
}

impl CentredPlay {
    pub fn new(width: f64) -> CentredPlay {
        CentredPlay {
            half_width: 0.5 * width.max(0.0),
            output: None,
        }
    }

    /// The output for input `x` (the first call sets the rest state).
    #[inline]
    pub fn update(&mut self, x: f64) -> f64 {
        let y = match self.output {
            None => x,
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
}

/// The calibrated model of one arm for one set of parameter values.
#[derive(Debug, Clone)]
pub struct CalibratedArm {
    /// The arm with the corrected geometry.
    pub arm: Arm,
    pub lag_s: f64,
    joints: Vec<JointCorrection>,
    model: HysteresisModel,
    bends: Vec<usize>,
    rotation: Option<usize>,
    insertion: Option<usize>,
    rotation_play_per_bend: f64,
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
            joints: vec![
                JointCorrection {
                    gain: 1.0,
                    offset: 0.0,
                    plays: Vec::new(),
                };
                n
            ],
            model,
            rotation: nominal_arm.joints.iter().position(|j| j.kind == JointKind::Rotation),
            insertion: nominal_arm.joints.iter().position(|j| j.kind == JointKind::Insertion),
            from_beyond: vec![(0.0, 0.0); bends.len().saturating_sub(1)],
            bends,
            rotation_play_per_bend: 0.0,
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
                Role::Gain(j) => out.joints[j].gain = v,
                Role::Offset(j) => out.joints[j].offset = v,
                Role::PlayWidth(j) => widths[j] = v,
                Role::PiWeight(j, k) => weights[j][k - 1] = v,
                Role::RotationPlayPerBend => out.rotation_play_per_bend = v,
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
                .map(|c| c.plays.iter().map(|&(w, _)| CentredPlay::new(w)).collect())
                .collect(),
            friction: vec![None; self.from_beyond.len()],
            last_command: None,
        }
    }

    /// One sample of [`CalibratedArm::effective_joints`]: the effective joints
    /// `e` of the joint sample `sample`, moving `state` on.
    pub fn step(&self, state: &mut EffectiveState, sample: &[f64], e: &mut [f64]) {
        for (j, c) in self.joints.iter().enumerate() {
            e[j] = c.gain * sample.get(j).copied().unwrap_or(0.0) + c.offset;
        }
        let total_bend: f64 = self.bends.iter().map(|&b| e[b].abs()).sum();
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
            for (play, &(w, weight)) in state.plays[j].iter_mut().zip(&c.plays) {
                y += weight * play.update_with_width(x, w + extra);
            }
            e[j] = y;
        }
        self.couple(e, &mut state.friction);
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
    /// (which they then move on): the static correction, the plays and the
    /// coupling inverted. Each play is inverted exactly (pushed to the side
    /// the output must move to, or held where it is); the coupling by a few
    /// fixed-point steps. `lo`/`hi` bound the commands (the joint limits).
    pub fn command_for(&self, state: &mut EffectiveState, desired: &[f64], lo: &[f64], hi: &[f64]) -> Vec<f64> {
        let n = self.joints.len();
        let mut aim = desired.to_vec();
        let last = state.last_command.clone();
        let mut u = last.clone().unwrap_or_else(|| desired.to_vec());
        let mut e = vec![0.0; n];
        for _ in 0..6 {
            // The static-corrected value each play must see for output `aim`:
            // the bends first, whose inputs widen the rotation's play.
            let mut total_bend = 0.0;
            let order = self
                .bends
                .iter()
                .copied()
                .chain((0..n).filter(|j| !self.bends.contains(j)));
            for j in order {
                let c = &self.joints[j];
                let x = match (self.model, c.plays.as_slice(), state.plays[j].first()) {
                    (HysteresisModel::Play, [(w, _)], Some(play)) => {
                        let half = 0.5 * (w + self.play_extra(j, total_bend)).max(0.0);
                        let still = |y: f64| (aim[j] - y).abs() <= 1e-12 * (1.0 + y.abs());
                        match play.output {
                            None => aim[j],
                            // Held: any input within the band; the one nearest the last.
                            Some(y) if still(y) => {
                                let before = last.as_ref().map_or(y, |l| c.gain * l[j] + c.offset);
                                before.clamp(y - half, y + half)
                            }
                            // Pushed to the side the output must move to.
                            Some(y) if aim[j] > y => aim[j] + half,
                            Some(_) => aim[j] - half,
                        }
                    }
                    _ => aim[j],
                };
                let gain = if c.gain.abs() > 1e-9 { c.gain } else { 1.0 };
                u[j] = ((x - c.offset) / gain).clamp(lo[j].min(hi[j]), hi[j].max(lo[j]));
                if self.bends.contains(&j) {
                    total_bend += (c.gain * u[j] + c.offset).abs();
                }
            }
            let mut trial = state.clone();
            self.step(&mut trial, &u, &mut e);
            let mut worst = 0.0f64;
            for j in 0..n {
                let r = desired[j] - e[j];
                worst = worst.max(r.abs());
                aim[j] += r;
            }
            if worst < 1e-12 {
                break;
            }
        }
        self.step(state, &u, &mut e);
        state.last_command = Some(u.clone());
        u
    }

    /// Number of joints per sample of [`CalibratedArm::effective_joints`].
    pub fn joint_count(&self) -> usize {
        self.joints.len()
    }

    fn couple(&self, e: &mut [f64], friction: &mut [Option<f64>]) {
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
            e[r] += (self.twist_per_last_bend * e[d]).clamp(-room, room);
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
    fn distorted(model: HysteresisModel) -> CalibratedArm {
        let robot = Robot::three_arm_tool();
        let arm = &robot.arms[0];
        let specs = super::super::params::parameters(&robot, arm, model);
        let values: Vec<f64> = specs
            .iter()
            .map(|s| match s.role {
                Role::Gain(_) => 0.93,
                Role::Offset(j) => 0.001 * (j as f64 + 1.0),
                Role::PlayWidth(j) => [0.0004, 0.08, 0.04, 0.06][j.min(3)],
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
        for model in [HysteresisModel::Play, HysteresisModel::None] {
            let cal = distorted(model);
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
            assert!(worst < 1e-9, "{model:?}: effective joints off the desired by {worst}");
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
