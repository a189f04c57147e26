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
            }
            from = s.q;
        }
        self.waypoints = joints;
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
