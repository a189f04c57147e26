//! Reachable workspace: each arm's tip sampled over its joint limits.
//!
//! A grid over every joint finds the extremes; each extreme is then refined by
//! a bounded pattern search, so the extents do not depend on the grid step.

use nalgebra::Point3;

use crate::robot::{Arm, JointKind, Robot};

/// How finely to sample each joint's range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorkspaceSampling {
    /// Samples over an insertion range.
    pub insertion_steps: usize,
    /// Samples over a rotation range.
    pub rotation_steps: usize,
    /// Samples over a bend range.
    pub bend_steps: usize,
}

impl Default for WorkspaceSampling {
    fn default() -> Self {
        WorkspaceSampling {
            insertion_steps: 9,
            rotation_steps: 73,
            bend_steps: 16,
        }
    }
}

impl WorkspaceSampling {
    fn steps(&self, kind: JointKind) -> usize {
        match kind {
            JointKind::Insertion => self.insertion_steps,
            JointKind::Rotation => self.rotation_steps,
            JointKind::Bend => self.bend_steps,
        }
        .max(2)
    }
}

/// One arm's tip extremes, base frame, m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmExtents {
    /// 1-based arm number.
    pub arm: usize,
    pub min_m: [f64; 3],
    pub max_m: [f64; 3],
}

impl ArmExtents {
    /// max − min per axis, m.
    pub fn extents_m(&self) -> [f64; 3] {
        std::array::from_fn(|i| self.max_m[i] - self.min_m[i])
    }
}

/// The tip extremes of every arm and of all arms together, base frame, m.
#[derive(Debug, Clone, PartialEq)]
pub struct WorkspaceExtents {
    pub min_m: [f64; 3],
    pub max_m: [f64; 3],
    pub arms: Vec<ArmExtents>,
}

impl WorkspaceExtents {
    /// max − min per axis over all arms, m.
    pub fn extents_m(&self) -> [f64; 3] {
        std::array::from_fn(|i| self.max_m[i] - self.min_m[i])
    }
}

/// Calls `f(q, tip)` for every grid sample of the arm's joint space.
pub fn for_each_sample(arm: &Arm, sampling: &WorkspaceSampling, mut f: impl FnMut(&[f64], Point3<f64>)) {
    let axes: Vec<Vec<f64>> = arm
        .joints
        .iter()
        .map(|j| {
            let n = if j.max > j.min { sampling.steps(j.kind) } else { 1 };
            (0..n)
                .map(|k| j.min + (j.max - j.min) * k as f64 / (n.max(2) - 1) as f64)
                .collect()
        })
        .collect();
    let mut index = vec![0usize; axes.len()];
    let mut q: Vec<f64> = axes.iter().map(|a| a[0]).collect();
    let kin = arm.kinematics();
    loop {
        let tip = kin.tip_pose(&q);
        f(&q, Point3::from(tip.translation.vector));
        // Odometer increment over the joint grid.
        let mut d = 0;
        loop {
            if d == axes.len() {
                return;
            }
            index[d] += 1;
            if index[d] < axes[d].len() {
                q[d] = axes[d][index[d]];
                break;
            }
            index[d] = 0;
            q[d] = axes[d][0];
            d += 1;
        }
    }
}

/// The workspace extents of every arm of `robot` over its joint limits.
pub fn workspace_extents(robot: &Robot, sampling: &WorkspaceSampling) -> WorkspaceExtents {
    let arms: Vec<ArmExtents> = robot.arms.iter().map(|arm| arm_extents(arm, sampling)).collect();
    let mut min_m = [f64::INFINITY; 3];
    let mut max_m = [f64::NEG_INFINITY; 3];
    for a in &arms {
        for i in 0..3 {
            min_m[i] = min_m[i].min(a.min_m[i]);
            max_m[i] = max_m[i].max(a.max_m[i]);
        }
    }
    WorkspaceExtents { min_m, max_m, arms }
}

fn arm_extents(arm: &Arm, sampling: &WorkspaceSampling) -> ArmExtents {
    // Best grid sample for each of the six objectives: ±x, ±y, ±z.
    let mut best: [(f64, Vec<f64>); 6] = std::array::from_fn(|_| (f64::NEG_INFINITY, Vec::new()));
    for_each_sample(arm, sampling, |q, p| {
        for axis in 0..3 {
            for (sign_index, sign) in [1.0, -1.0].into_iter().enumerate() {
                let slot = &mut best[axis * 2 + sign_index];
                let value = sign * p[axis];
                if value > slot.0 {
                    *slot = (value, q.to_vec());
                }
            }
        }
    });
    let mut min_m = [0.0; 3];
    let mut max_m = [0.0; 3];
    for axis in 0..3 {
        for (sign_index, sign) in [1.0, -1.0].into_iter().enumerate() {
            let (_, start) = &best[axis * 2 + sign_index];
            let value = refine(arm, start, axis, sign, sampling);
            if sign > 0.0 {
                max_m[axis] = value;
            } else {
                min_m[axis] = -value;
            }
        }
    }
    ArmExtents {
        arm: arm.index,
        min_m,
        max_m,
    }
}

/// Maximizes `sign · tip[axis]` from `start` by a pattern search that stays
/// inside the joint limits; returns the maximum.
fn refine(arm: &Arm, start: &[f64], axis: usize, sign: f64, sampling: &WorkspaceSampling) -> f64 {
    let kin = arm.kinematics();
    let value = |q: &[f64]| sign * kin.tip_pose(q).translation.vector[axis];
    let mut q = start.to_vec();
    let mut best = value(&q);
    let mut steps: Vec<f64> = arm
        .joints
        .iter()
        .map(|j| (j.max - j.min) / (sampling.steps(j.kind) - 1) as f64)
        .collect();
    for _ in 0..400 {
        let mut improved = false;
        for i in 0..q.len() {
            for dir in [1.0, -1.0] {
                let j = &arm.joints[i];
                let trial_value = (q[i] + dir * steps[i]).clamp(j.min, j.max);
                if trial_value == q[i] {
                    continue;
                }
                let old = q[i];
                q[i] = trial_value;
                let v = value(&q);
                if v > best {
                    best = v;
                    improved = true;
                } else {
                    q[i] = old;
                }
            }
        }
        if !improved {
            for s in &mut steps {
                *s *= 0.5;
            }
            if steps
                .iter()
                .zip(&arm.joints)
                .all(|(s, j)| *s < 1e-10 * (1.0 + j.max - j.min))
            {
                break;
            }
        }
    }
    best
}
