//! Experiment protocols (paper Section IV): timed waypoints per joint of one
//! arm, with named segments so that tables can be cut by them. Built in, or
//! loaded from a TOML file.
//!
//! Every protocol starts and ends at rest at home: `home` registration averages
//! the tracked tip over the first rest.
//!
//! Parts: this module (the protocol, its errors, its tip waypoints through IK,
//! the check against a robot), `builtin` (the paper's protocols), `file` (the
//! TOML file, joint or tip waypoints) and `csv` (timed joint commands).

mod builtin;
mod csv;
mod file;
pub mod identify;

use std::collections::BTreeMap;
use std::path::Path;

use cannula_model::Robot;

pub use builtin::builtin;
pub use cannula_schema::ProtocolSegment as Segment;
pub use csv::from_csv_str;
pub use file::{from_toml_str, to_toml};
pub use identify::identify;

/// Tip waypoints this close (m) to where the joints before put the tip keep them.
pub const TIP_SAME_M: f64 = 1e-6;

/// Seconds at rest at home at the start and end of every built-in protocol.
pub const REST_S: f64 = 10.0;

/// A protocol: waypoints `(t_s, value_si)` per joint of one arm.
#[derive(Debug, Clone, PartialEq)]
pub struct Protocol {
    pub name: String,
    pub description: String,
    /// The arm it drives, 1-based (overridable with `--arm`).
    pub arm: usize,
    /// Joint name → waypoints (t in s, value in SI), times increasing.
    pub waypoints: BTreeMap<String, Vec<(f64, f64)>>,
    pub segments: Vec<Segment>,
    pub duration_s: f64,
    /// Tip waypoints (`tip_mm` in a file), base frame, m; turned into every
    /// joint's waypoints by [`Protocol::resolve_tips`] for the robot and arm.
    pub tip_waypoints: Vec<TipWaypoint>,
    /// Where each waypoint was written (`file:line:column`), joint → one per
    /// waypoint; empty for a built-in protocol.
    pub origins: BTreeMap<String, Vec<String>>,
}

/// One `tip_mm` waypoint of a protocol file.
#[derive(Debug, Clone, PartialEq)]
pub struct TipWaypoint {
    pub t_s: f64,
    /// Tip position in the robot base frame, m.
    pub position_m: [f64; 3],
    /// Where the file gives it (`file:line:column`).
    pub at: String,
}

/// A protocol file that could not be loaded, or a protocol that does not fit the robot.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ProtocolError {
    #[error("{source_name}:{line}:{column}: {key}: {message}")]
    File {
        source_name: String,
        line: usize,
        column: usize,
        key: String,
        message: String,
    },
    #[error("cannot read protocol file {path}: {reason}")]
    Io { path: String, reason: String },
    #[error("unknown protocol `{name}` (built in: {available}; or give a .toml file)")]
    Unknown { name: String, available: String },
    #[error("protocol {protocol}: arm {arm} has no joint `{joint}` (it has: {available})")]
    NoSuchJoint {
        protocol: String,
        arm: usize,
        joint: String,
        available: String,
    },
    #[error(
        "{at}: tip_mm: the waypoint at {t_s} s, ({:.3}, {:.3}, {:.3}) mm, is out of reach of arm {arm}; the nearest point found is ({:.3}, {:.3}, {:.3}) mm, {distance_mm:.3} mm away",
        target_mm[0], target_mm[1], target_mm[2], nearest_mm[0], nearest_mm[1], nearest_mm[2]
    )]
    OutOfReach {
        at: String,
        t_s: f64,
        arm: usize,
        target_mm: [f64; 3],
        nearest_mm: [f64; 3],
        distance_mm: f64,
    },
    #[error(
        "{at}: {joint}: moves at {asked:.3} {unit}/s between {t0_s} s and {t1_s} s, faster than arm {arm}'s {joint} may move, {max:.3} {unit}/s (the robot file's max_speed_{unit}_s); slow the waypoints down, or let the recorder slew it"
    )]
    TooFast {
        at: String,
        arm: usize,
        joint: String,
        t0_s: f64,
        t1_s: f64,
        /// Display units (mm or deg) per second.
        asked: f64,
        max: f64,
        unit: &'static str,
    },
    #[error(
        "{at}: {joint}: starts at {value:.3} {unit}, not at rest at home ({home:.3} {unit}): the first tick would step there; start the protocol at home, or let the recorder slew it"
    )]
    StartsAway {
        at: String,
        joint: String,
        value: f64,
        home: f64,
        unit: &'static str,
    },
    #[error("protocol {protocol}: {source}")]
    Limits {
        protocol: String,
        source: cannula_model::ModelError,
    },
}

impl Protocol {
    /// The commanded value of `joint` at time `t_s`: linear between waypoints,
    /// held before the first and after the last; zero for joints not named.
    pub fn value(&self, joint: &str, t_s: f64) -> f64 {
        self.waypoints.get(joint).map_or(0.0, |w| interpolate(w, t_s))
    }

    /// Turns the tip waypoints into waypoints of every joint of the arm, by
    /// position IK within the limits, each from the one before (the first
    /// from home), so that the joints move as little as they can between
    /// them. Between waypoints the joints, not the tip, move linearly. A
    /// waypoint out of reach is refused with its time and place in the file.
    pub fn resolve_tips(&mut self, robot: &Robot) -> Result<(), ProtocolError> {
        if self.tip_waypoints.is_empty() {
            return Ok(());
        }
        let arm = robot.arm(self.arm).map_err(|source| ProtocolError::Limits {
            protocol: self.name.clone(),
            source,
        })?;
        let solver = cannula_model::ik::IkSolver::new(arm, cannula_model::ik::IkOptions::default()).map_err(|e| {
            ProtocolError::Io {
                path: self.name.clone(),
                reason: e.to_string(),
            }
        })?;
        let mut from = solver.home();
        let mut joints: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
        let mut origins: BTreeMap<String, Vec<String>> = BTreeMap::new();
        for w in &self.tip_waypoints {
            let target = nalgebra::Vector3::from(w.position_m);
            // A waypoint within a micrometre of where the joints before put
            // the tip (a rest, or home typed to 3 decimals) keeps them: near
            // the straight pose, reaching it exactly could take any rotation.
            // Home's tip likewise is home, so that a protocol can end at rest there.
            let home = solver.home();
            let kept = [&from, &home]
                .into_iter()
                .find(|q| (arm.kinematics().tip_pose(q).translation.vector - target).norm() <= TIP_SAME_M)
                .cloned();
            if let Some(q) = kept {
                for (j, v) in arm.joints.iter().zip(&q) {
                    joints.entry(j.name.clone()).or_default().push((w.t_s, *v));
                    origins.entry(j.name.clone()).or_default().push(w.at.clone());
                }
                from = q;
                continue;
            }
            let s = solver.solve(target, Some(&from)).map_err(|e| ProtocolError::Io {
                path: w.at.clone(),
                reason: e.to_string(),
            })?;
            if !s.reached {
                return Err(ProtocolError::OutOfReach {
                    at: w.at.clone(),
                    t_s: w.t_s,
                    arm: arm.index,
                    target_mm: w.position_m.map(|v| v * 1e3),
                    nearest_mm: [s.position_m.x * 1e3, s.position_m.y * 1e3, s.position_m.z * 1e3],
                    distance_mm: s.residual_m * 1e3,
                });
            }
            for (j, v) in arm.joints.iter().zip(&s.q) {
                joints.entry(j.name.clone()).or_default().push((w.t_s, *v));
                origins.entry(j.name.clone()).or_default().push(w.at.clone());
            }
            from = s.q;
        }
        self.waypoints = joints;
        self.origins = origins;
        Ok(())
    }

    /// Checks that no joint is asked to move faster than the robot file's
    /// maximum speed (`max_speed_*`), nor to start away from home (which would
    /// be a step at the first tick). The error names the waypoint's place in
    /// the file (or the protocol) and its times. Joints without a maximum
    /// speed are checked for the start only.
    pub fn check_speeds(&self, robot: &Robot) -> Result<(), ProtocolError> {
        let arm = robot.arm(self.arm).map_err(|source| ProtocolError::Limits {
            protocol: self.name.clone(),
            source,
        })?;
        for (name, points) in &self.waypoints {
            let Some(joint) = arm.joints.iter().find(|j| j.name == *name) else {
                continue;
            };
            let (unit, scale) = match joint.kind {
                cannula_model::JointKind::Insertion => ("mm", 1e3),
                _ => ("deg", 180.0 / std::f64::consts::PI),
            };
            let at = |k: usize| {
                self.origins
                    .get(name)
                    .and_then(|o| o.get(k))
                    .cloned()
                    .unwrap_or_else(|| format!("protocol {}", self.name))
            };
            let home = 0.0_f64.clamp(joint.min, joint.max);
            if let Some(&(_, v0)) = points.first()
                && (v0 - home).abs() > 1e-9
            {
                return Err(ProtocolError::StartsAway {
                    at: at(0),
                    joint: name.clone(),
                    value: v0 * scale,
                    home: home * scale,
                    unit,
                });
            }
            let Some(max) = joint.max_speed else { continue };
            for (k, pair) in points.windows(2).enumerate() {
                let [(t0, v0), (t1, v1)] = [pair[0], pair[1]];
                let speed = (v1 - v0).abs() / (t1 - t0);
                if speed > max * (1.0 + 1e-6) + 1e-12 {
                    return Err(ProtocolError::TooFast {
                        at: at(k + 1),
                        arm: self.arm,
                        joint: name.clone(),
                        t0_s: t0,
                        t1_s: t1,
                        asked: speed * scale,
                        max: max * scale,
                        unit,
                    });
                }
            }
        }
        Ok(())
    }

    /// Checks that the arm exists, has every joint named, and every waypoint
    /// is within the joint's limits.
    pub fn check(&self, robot: &Robot) -> Result<(), ProtocolError> {
        let arm = robot.arm(self.arm).map_err(|source| ProtocolError::Limits {
            protocol: self.name.clone(),
            source,
        })?;
        for (joint, points) in &self.waypoints {
            let Some(i) = arm.joint_index(joint) else {
                return Err(ProtocolError::NoSuchJoint {
                    protocol: self.name.clone(),
                    arm: self.arm,
                    joint: joint.clone(),
                    available: arm.joint_names().join(", "),
                });
            };
            for &(_, v) in points {
                let mut q = vec![0.0; arm.joints.len()];
                q[i] = v;
                // Other joints at zero may themselves be outside a limit that
                // excludes zero; clamp them so only this joint is judged.
                for (k, j) in arm.joints.iter().enumerate() {
                    if k != i {
                        q[k] = q[k].clamp(j.min, j.max);
                    }
                }
                arm.check_limits(&q).map_err(|source| ProtocolError::Limits {
                    protocol: self.name.clone(),
                    source,
                })?;
            }
        }
        Ok(())
    }
}

fn interpolate(points: &[(f64, f64)], t: f64) -> f64 {
    match points {
        [] => 0.0,
        [(_, v)] => *v,
        _ => {
            if t <= points[0].0 {
                return points[0].1;
            }
            let i = points.partition_point(|&(ti, _)| ti <= t);
            if i >= points.len() {
                return points[points.len() - 1].1;
            }
            let (t0, v0) = points[i - 1];
            let (t1, v1) = points[i];
            v0 + (v1 - v0) * (t - t0) / (t1 - t0)
        }
    }
}

/// The built-in protocols that fit `robot`, in the order `cannula
/// protocols` lists them: the paper's (where the robot has their joints) and
/// `identify`, generated for arm `arm` of this robot.
pub fn builtin_for(robot: &Robot, arm: usize) -> Result<Vec<Protocol>, ProtocolError> {
    let mut out: Vec<Protocol> = builtin().into_iter().filter(|p| p.check(robot).is_ok()).collect();
    out.push(identify(robot, arm)?);
    Ok(out)
}

/// A built-in protocol by name (`identify` generated for arm `arm` of
/// `robot`, 1 by default), or a protocol file by path (anything ending in
/// `.toml` or naming an existing file).
pub fn resolve(name_or_path: &str, robot: &Robot, arm: Option<usize>) -> Result<Protocol, ProtocolError> {
    if name_or_path == identify::NAME {
        return identify(robot, arm.unwrap_or(1));
    }
    if let Some(p) = builtin().into_iter().find(|p| p.name == name_or_path) {
        return Ok(p);
    }
    let path = Path::new(name_or_path);
    if name_or_path.ends_with(".toml") || path.exists() {
        let text = std::fs::read_to_string(path).map_err(|e| ProtocolError::Io {
            path: name_or_path.to_owned(),
            reason: e.to_string(),
        })?;
        return from_toml_str(&text, name_or_path);
    }
    Err(ProtocolError::Unknown {
        name: name_or_path.to_owned(),
        available: builtin()
            .iter()
            .map(|p| p.name.as_str())
            .chain([identify::NAME])
            .collect::<Vec<_>>()
            .join(", "),
    })
}

#[cfg(test)]
mod speed_tests {
    use super::*;

    fn robots() -> Vec<Robot> {
        let two = Robot::from_toml_str(
            include_str!("../../../fixtures/robots/two-dof-notched-tool.toml"),
            "two-dof-notched-tool.toml",
        )
        .unwrap();
        vec![Robot::three_arm_tool(), two]
    }

    #[test]
    fn every_built_in_protocol_is_within_the_robots_speeds() {
        for robot in robots() {
            for arm in 1..=robot.arms.len() {
                for p in builtin_for(&robot, arm).unwrap() {
                    let mut p = p;
                    p.arm = arm;
                    p.check_speeds(&robot)
                        .unwrap_or_else(|e| panic!("{} arm {arm}: {e}", robot.name));
                }
            }
        }
    }

    #[test]
    fn a_too_fast_waypoint_is_refused_with_its_line_and_time() {
        let robot = Robot::three_arm_tool();
        // distal 0 → 30° in 0.2 s is 150°/s; arm 1's distal may move at 90°/s.
        let text = "[joints]\ndistal_deg = [[0, 0], [1, 0],\n  [1.2, 30], [3, 0]]\n";
        let p = from_toml_str(text, "fast.toml").unwrap();
        let e = p.check_speeds(&robot).unwrap_err().to_string();
        assert!(
            e.starts_with("fast.toml:3:3: distal: moves at 150.000 deg/s between 1 s and 1.2 s"),
            "{e}"
        );
        assert!(
            e.contains("90.000 deg/s") && e.contains("let the recorder slew it"),
            "{e}"
        );
        // The same move over 0.4 s (75°/s) passes.
        let ok = from_toml_str(
            "[joints]\ndistal_deg = [[0, 0], [1, 0], [1.4, 30], [3, 0]]\n",
            "ok.toml",
        )
        .unwrap();
        ok.check_speeds(&robot).unwrap();
    }

    #[test]
    fn a_csv_that_starts_away_from_home_or_steps_is_refused_with_its_line() {
        let robot = Robot::three_arm_tool();
        let p = from_csv_str("t_s,distal\n0,0.5\n2,0\n", "away.csv", 1).unwrap();
        let e = p.check_speeds(&robot).unwrap_err().to_string();
        assert!(e.starts_with("away.csv:2: distal: starts at 28.648 deg"), "{e}");
        // Insertion 0 → 10 mm in 1 s: 10 mm/s against 4 mm/s.
        let p = from_csv_str("t_s,insertion\n0,0\n1,0\n2,0.01\n", "step.csv", 1).unwrap();
        let e = p.check_speeds(&robot).unwrap_err().to_string();
        assert!(e.starts_with("step.csv:4: insertion: moves at 10.000 mm/s"), "{e}");
    }

    #[test]
    fn a_tip_waypoint_too_far_for_its_time_names_the_tip_line() {
        let robot = Robot::three_arm_tool();
        let arm = &robot.arms[0];
        let far = arm.kinematics().tip_pose(&[0.02, 0.0, 0.0, 0.0]).translation.vector * 1e3;
        let home = arm.kinematics().tip_pose(&[0.0; 4]).translation.vector * 1e3;
        // 20 mm of insertion in 1 s: 20 mm/s.
        let text = format!(
            "tip_mm = [[0, {:.6}, {:.6}, {:.6}],\n  [1, {:.6}, {:.6}, {:.6}], [20, {:.6}, {:.6}, {:.6}]]\n",
            home.x, home.y, home.z, far.x, far.y, far.z, home.x, home.y, home.z
        );
        let mut p = from_toml_str(&text, "tip.toml").unwrap();
        p.resolve_tips(&robot).unwrap();
        let e = p.check_speeds(&robot).unwrap_err().to_string();
        assert!(e.starts_with("tip.toml:2:3: insertion: moves at"), "{e}");
    }
}
