//! `identify`: an identification run designed for the calibrated model of
//! any arm of any robot, generated from the robot file.
//!
//! Each phase excites a group of the calibrated model's parameters and makes
//! them separable from the others (docs/calibration.md measures it with
//! calibrate's own Jacobian):
//!
//! - **each bend alone**, out and back with reversals of three sizes (gain
//!   and offset from the amplitudes, the play from the reversals, the coupling
//!   of the bends before it from their change while it moves);
//! - **each bend while the others are held** off home (the coupling and its
//!   friction, apart from the bend's own gain);
//! - **the rotation both ways at several bends** (the sensor's offset off the
//!   axis straight; the dead band that widens with the bend, and the twist,
//!   bent), with reversals of two sizes;
//! - **the insertion straight and while bent** (its gain and dead band; the
//!   pull-back that grows with the bend);
//! - **the last bend and the rotation at three speeds** (a pure delay grows
//!   with speed in joint space, a dead band does not; a motor loop's lag shows
//!   at the reversals of the fast ones);
//! - **every joint at once** on a path of incommensurate periods (the
//!   correlations that single moves leave).
//!
//! It starts and ends at rest at home, as every protocol does, and lasts at
//! most [`MAX_S`].

use cannula_model::{Arm, JointKind, Robot};

use super::builtin::Builder;
use super::{Protocol, ProtocolError};

/// The longest an identification run may last, s.
pub const MAX_S: f64 = 600.0;

/// The name `record --protocol` and `protocols` know it by.
pub const NAME: &str = "identify";

/// Speeds of the moves (SI): bends, rotation, insertion. Well under the
/// three-arm tool's drives (docs/calibration.md), so that the controllers
/// follow and the run measures the mechanisms, not the motors' saturation.
const BEND_RAD_S: f64 = 20.0 * std::f64::consts::PI / 180.0;
const ROTATION_RAD_S: f64 = 60.0 * std::f64::consts::PI / 180.0;
const INSERTION_M_S: f64 = 3.0e-3;
/// Hold at every waypoint, s: the tip settles and the tracker averages it.
const HOLD_S: f64 = 1.0;
/// The fraction of a joint's range from home to a limit the run uses.
const REACH: f64 = 0.8;
/// The largest bend the run asks for, rad.
const MAX_BEND_RAD: f64 = 70.0 * std::f64::consts::PI / 180.0;
/// The largest rotation the run asks for, rad: beyond the widest dead band
/// a bent tube has, so that the tip turns both ways.
const MAX_ROTATION_RAD: f64 = 150.0 * std::f64::consts::PI / 180.0;
/// The speed factors of the speed phase.
const SPEEDS: [f64; 3] = [0.5, 1.5, 4.0];

/// One joint's place in the run.
#[derive(Debug, Clone)]
struct Axis {
    name: String,
    home: f64,
    /// How far the run goes from home each way (0 where the limits do not allow).
    up: f64,
    down: f64,
    speed: f64,
    /// The fastest the run moves it: just under the robot file's maximum
    /// speed (infinite where it gives none).
    max_speed: f64,
}

impl Axis {
    fn of(joint: &cannula_model::Joint) -> Axis {
        let home = 0.0f64.clamp(joint.min, joint.max);
        let cap = match joint.kind {
            JointKind::Bend => MAX_BEND_RAD,
            JointKind::Rotation => MAX_ROTATION_RAD,
            JointKind::Insertion => f64::INFINITY,
        };
        Axis {
            name: joint.name.clone(),
            home,
            up: (REACH * (joint.max - home)).min(cap).max(0.0),
            down: (REACH * (home - joint.min)).min(cap).max(0.0),
            speed: match joint.kind {
                JointKind::Bend => BEND_RAD_S,
                JointKind::Rotation => ROTATION_RAD_S,
                JointKind::Insertion => INSERTION_M_S,
            },
            max_speed: joint.max_speed.map_or(f64::INFINITY, |v| 0.98 * v),
        }
    }

    /// The side with the longer reach: +1 or −1 (times its reach).
    fn far(&self) -> f64 {
        if self.up >= self.down {
            self.home + self.up
        } else {
            self.home - self.down
        }
    }

    /// `f` of the way from home toward the limit on side `sign`.
    fn at(&self, sign: f64, f: f64) -> f64 {
        if sign >= 0.0 {
            self.home + f * self.up
        } else {
            self.home - f * self.down
        }
    }

    fn two_sided(&self) -> bool {
        self.up > 0.0 && self.down > 0.0
    }
}

/// Moves joints at their speeds (times `speed`) and holds: one segment.
struct Run {
    b: Builder,
    axes: Vec<Axis>,
}

impl Run {
    /// The joint `name` (one of the arm's: the run names no other).
    fn axis(&self, name: &str) -> &Axis {
        static STILL: Axis = Axis {
            name: String::new(),
            home: 0.0,
            up: 0.0,
            down: 0.0,
            speed: 1.0,
            max_speed: f64::INFINITY,
        };
        self.axes.iter().find(|a| a.name == name).unwrap_or(&STILL)
    }

    /// Every joint in `moves` to its target, at `speed` × its speed, then a hold.
    fn go(&mut self, name: &str, moves: &[(&str, f64)], speed: f64) {
        let ramp = moves
            .iter()
            .map(|(j, v)| {
                let a = self.axis(j);
                (v - self.b.value(j)).abs() / (a.speed * speed).min(a.max_speed)
            })
            .fold(0.0, f64::max);
        if ramp <= 0.0 {
            return;
        }
        let ramp = (ramp * 10.0).ceil() / 10.0;
        self.b.segment_with_ramp(name, ramp + HOLD_S, ramp, moves);
    }

    /// Every joint in `joints` to `f` of the way from home to its far reach
    /// (home at 0), at its speed: one move of `phase`.
    fn pose(&mut self, phase: &str, joints: &[String], f: f64) {
        let targets: Vec<(String, f64)> = joints
            .iter()
            .map(|j| {
                let ax = self.axis(j);
                (j.clone(), ax.home + f * (ax.far() - ax.home))
            })
            .collect();
        let moves: Vec<(&str, f64)> = targets.iter().map(|(n, v)| (n.as_str(), *v)).collect();
        self.go(phase, &moves, 1.0);
    }

    /// One joint through `fractions` of its reach on its sides (reversals of
    /// several sizes), then home.
    fn reversals(&mut self, name: &str, label: &str, fractions: &[f64]) {
        let a = self.axis(name).clone();
        let sides: Vec<f64> = if a.two_sided() {
            vec![1.0, -1.0]
        } else if a.up > 0.0 {
            vec![1.0]
        } else {
            vec![-1.0]
        };
        for s in sides {
            for f in fractions {
                self.go(label, &[(name, a.at(s, *f))], 1.0);
            }
            self.go(label, &[(name, a.home)], 1.0);
        }
    }
}

/// The identification run of arm `arm` (1-based) of `robot`.
pub fn identify(robot: &Robot, arm: usize) -> Result<Protocol, ProtocolError> {
    let a: &Arm = robot.arm(arm).map_err(|source| ProtocolError::Limits {
        protocol: NAME.to_owned(),
        source,
    })?;
    let names: Vec<&str> = a.joints.iter().map(|j| j.name.as_str()).collect();
    let axes: Vec<Axis> = a.joints.iter().map(Axis::of).collect();
    let of_kind = |k: JointKind| -> Vec<String> {
        a.joints
            .iter()
            .zip(&axes)
            .filter(|(j, ax)| j.kind == k && (ax.up > 0.0 || ax.down > 0.0))
            .map(|(j, _)| j.name.clone())
            .collect()
    };
    let (bends, rotation, insertion) = (
        of_kind(JointKind::Bend),
        of_kind(JointKind::Rotation).into_iter().next(),
        of_kind(JointKind::Insertion).into_iter().next(),
    );
    let mut run = Run {
        b: Builder::new(&names),
        axes,
    };
    // Each bend alone: out, back by a part, further, back, to the reach, home.
    for bend in &bends {
        run.reversals(bend, &format!("{bend}-alone"), &[0.35, 0.15, 0.7, 0.45, 1.0]);
    }
    // Each bend while the others are held at half their far reach.
    if bends.len() > 1 {
        for bend in &bends {
            let others: Vec<String> = bends.iter().filter(|o| *o != bend).cloned().collect();
            let phase = format!("{bend}-with-others");
            run.pose(&phase, &others, 0.5);
            run.reversals(bend, &phase, &[0.5, 1.0]);
            run.pose(&phase, &others, 0.0);
        }
    }
    // The rotation both ways, straight and at three bends (each bend at that
    // fraction of its far reach; the last one also to its other side).
    if let Some(r) = &rotation {
        let mut phase = String::new();
        for f in [0.0, 0.4, 0.8] {
            phase = format!("{r}-at-bend-{:.0}", 100.0 * f);
            run.pose(&phase, &bends, f);
            run.reversals(r, &phase, &[1.0, 0.5]);
        }
        if let Some(last) = bends.last().filter(|b| run.axis(b).two_sided()) {
            let ax = run.axis(last);
            let other_side = if ax.far() >= ax.home { -1.0 } else { 1.0 };
            let other = ax.at(other_side, 0.8);
            phase = format!("{r}-at-bend-other");
            run.go(&phase, &[(last.as_str(), other)], 1.0);
            run.reversals(r, &phase, &[1.0, 0.5]);
        }
        run.pose(&phase, &bends, 0.0);
    }
    // The insertion straight, then while bent.
    if let Some(i) = &insertion {
        run.reversals(i, &format!("{i}-straight"), &[0.6, 0.3]);
        let phase = format!("{i}-bent");
        run.pose(&phase, &bends, 0.7);
        run.reversals(i, &phase, &[0.8, 0.4]);
        run.pose(&phase, &bends, 0.0);
    }
    // Speeds: the last bend, and the rotation with the arm half bent.
    if let Some(last) = bends.last() {
        let far = run.axis(last).far();
        let home = run.axis(last).home;
        for s in SPEEDS {
            run.go(&format!("{last}-speeds"), &[(last, home + 0.8 * (far - home))], s);
            run.go(&format!("{last}-speeds"), &[(last, home)], s);
        }
    }
    if let Some(r) = &rotation {
        let phase = format!("{r}-speeds");
        run.pose(&phase, &bends, 0.5);
        let ax = run.axis(r).clone();
        for s in SPEEDS {
            run.go(&phase, &[(r, ax.at(1.0, 0.7))], s);
            run.go(&phase, &[(r, ax.at(-1.0, 0.7))], s);
        }
        run.go(&phase, &[(r, ax.home)], 1.0);
        run.pose(&phase, &bends, 0.0);
    }
    // Every joint at once: waypoints every 2 s on incommensurate periods.
    all_at_once(&mut run, 60.0);
    let protocol = run.b.finish(
        NAME,
        &format!(
            "identification of arm {arm}: each bend with reversals, alone and with the others held, the rotation at several bends, the insertion straight and bent, three speeds, all joints at once"
        ),
    );
    let mut protocol = protocol;
    protocol.arm = arm;
    // Times to the microsecond: the sums of the moves' ramps carry rounding.
    let us = |t: f64| (t * 1e6).round() / 1e6;
    for points in protocol.waypoints.values_mut() {
        for p in points.iter_mut() {
            p.0 = us(p.0);
        }
        points.dedup_by(|b, a| a.0 == b.0);
    }
    for seg in &mut protocol.segments {
        (seg.start_s, seg.end_s) = (us(seg.start_s), us(seg.end_s));
    }
    protocol.duration_s = us(protocol.duration_s);
    // One segment per phase: the moves of a phase one after another.
    protocol.segments.dedup_by(|b, a| {
        let same = a.name == b.name && a.end_s == b.start_s;
        if same {
            a.end_s = b.end_s;
        }
        same
    });
    protocol.check(robot)?;
    Ok(protocol)
}

/// Every joint moving at once for `duration` s: each through its range on a
/// path of its own period (incommensurate ones, so that no two joints move
/// in step), waypoints every 2 s, at most each joint's speed.
fn all_at_once(run: &mut Run, duration: f64) {
    const PERIODS_S: [f64; 6] = [17.0, 23.0, 13.0, 29.0, 19.0, 31.0];
    let axes = run.axes.clone();
    let steps = (duration / 2.0) as usize;
    for k in 1..=steps {
        let t = 2.0 * k as f64;
        let moves: Vec<(&str, f64)> = axes
            .iter()
            .enumerate()
            .filter(|(_, a)| a.up > 0.0 || a.down > 0.0)
            .map(|(i, a)| {
                let s = (std::f64::consts::TAU * t / PERIODS_S[i % PERIODS_S.len()]).sin();
                // Half the reach, so that the path stays within what a speed allows in 2 s.
                let v = if k == steps { a.home } else { a.at(s, 0.5 * s.abs()) };
                (a.name.as_str(), v)
            })
            .collect();
        let ramp = moves
            .iter()
            .map(|(j, v)| (v - run.b.value(j)).abs() / run.axis(j).speed.min(run.axis(j).max_speed))
            .fold(0.0, f64::max)
            .max(2.0);
        run.b.segment_with_ramp("all-joints", ramp, ramp, &moves);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn robots() -> Vec<Robot> {
        let two = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../fixtures/robots/two-dof-notched-tool.toml"
        ))
        .unwrap();
        vec![
            Robot::three_arm_tool(),
            Robot::from_toml_str(&two, "two-dof-notched-tool.toml").unwrap(),
        ]
    }

    #[test]
    fn identify_fits_every_arm_of_every_robot_within_its_limits_and_ten_minutes() {
        for robot in robots() {
            for arm in 1..=robot.arms.len() {
                let p = identify(&robot, arm).unwrap_or_else(|e| panic!("{} arm {arm}: {e}", robot.name));
                assert!(p.duration_s <= MAX_S, "{}: {} s", robot.name, p.duration_s);
                assert!(p.duration_s >= 120.0, "{}: {} s", robot.name, p.duration_s);
                assert_eq!(p.arm, arm);
                // At rest at home at both ends.
                let a = robot.arm(arm).unwrap();
                for j in &a.joints {
                    for t in [0.0, 9.9, p.duration_s - 0.1, p.duration_s] {
                        assert_eq!(p.value(&j.name, t), 0.0f64.clamp(j.min, j.max), "{} at {t}", j.name);
                    }
                }
                assert!(p.segments.windows(2).all(|w| w[0].end_s == w[1].start_s));
            }
        }
    }

    /// What the run is designed to contain, read back from its joint paths
    /// (not from the generator's phases): each joint moves, reverses, moves
    /// at several speeds; the rotation turns both ways while the arm is bent;
    /// the insertion moves while it is bent.
    #[test]
    fn identify_contains_what_the_calibrated_model_needs() {
        let deg = f64::to_radians;
        for robot in robots() {
            let p = identify(&robot, 1).unwrap();
            let a = robot.arm(1).unwrap();
            let dt = 0.01;
            let n = (p.duration_s / dt) as usize;
            let q = |t: f64| -> Vec<f64> { a.joints.iter().map(|j| p.value(&j.name, t)).collect() };
            let bend_of = |q: &[f64]| -> f64 {
                a.joints
                    .iter()
                    .zip(q)
                    .filter(|(j, _)| j.kind == JointKind::Bend)
                    .map(|(_, v)| v.abs())
                    .sum()
            };
            for (k, j) in a.joints.iter().enumerate() {
                let (mut reversals, mut last_sign, mut speeds) = (0, 0.0f64, Vec::<f64>::new());
                for i in 1..n {
                    let (t0, t1) = ((i - 1) as f64 * dt, i as f64 * dt);
                    let v = (q(t1)[k] - q(t0)[k]) / dt;
                    if v.abs() > 1e-9 {
                        if last_sign != 0.0 && v.signum() != last_sign {
                            reversals += 1;
                        }
                        last_sign = v.signum();
                        if !speeds.iter().any(|s| (s / v.abs() - 1.0).abs() < 0.2) {
                            speeds.push(v.abs());
                        }
                    }
                }
                assert!(reversals >= 6, "{} {}: {reversals} reversals", robot.name, j.name);
                assert!(speeds.len() >= 3, "{} {}: speeds {speeds:?}", robot.name, j.name);
            }
            if let Some(r) = a.joints.iter().position(|j| j.kind == JointKind::Rotation) {
                let (mut pos, mut neg) = (false, false);
                for i in 1..n {
                    let (t0, t1) = ((i - 1) as f64 * dt, i as f64 * dt);
                    let (q0, q1) = (q(t0), q(t1));
                    if bend_of(&q1) > deg(30.0) && bend_of(&q0) > deg(30.0) {
                        pos |= q1[r] > q0[r];
                        neg |= q1[r] < q0[r];
                    }
                }
                assert!(pos && neg, "{}: rotation both ways while bent", robot.name);
            }
            if let Some(ins) = a.joints.iter().position(|j| j.kind == JointKind::Insertion) {
                let moved_bent = (1..n).any(|i| {
                    let (q0, q1) = (q((i - 1) as f64 * dt), q(i as f64 * dt));
                    bend_of(&q1) > deg(20.0) && (q1[ins] - q0[ins]).abs() > 1e-9
                });
                assert!(moved_bent, "{}: insertion while bent", robot.name);
            }
        }
    }
}
