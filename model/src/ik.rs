//! Position inverse kinematics of one arm, within its joint limits.
//!
//! Damped least squares (Levenberg–Marquardt) on the tip position, with the
//! Jacobian from the POE twists ([`ArmKinematics::tip_position_jacobian`]),
//! in joint coordinates scaled by each joint's range (so that a millimetre
//! of insertion and a degree of bend weigh alike). Joints at a limit that the
//! step would push past are held there (an active set), so a solution is
//! never outside the limits. The redundancy (four joints, three coordinates)
//! is resolved toward the start `from`: once the tip is on target, steps in
//! the Jacobian's null space move the joints toward `from` without moving
//! the tip. A start that does not converge is retried from the nearest points
//! of a coarse grid over the joint space; out of reach, the solver returns
//! the nearest point it found.

use std::f64::consts::TAU;

use nalgebra::{Matrix3, Vector3};

use crate::kinematics::ArmKinematics;
use crate::robot::{Arm, JointKind, ModelError};

/// Steps toward `from` once on target, at most.
const NULL_STEPS: usize = 25;

/// At most this many joints per arm.
const MAX_JOINTS: usize = 8;

/// Settings of the solver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkOptions {
    /// The tip is on target within this distance, m.
    pub tolerance_m: f64,
    /// Iterations per start.
    pub max_iterations: usize,
    /// Grid points per joint of the seed grid.
    pub grid_per_joint: usize,
    /// Seeds tried from the grid after `from`. Near the edge of the
    /// workspace a start can stall on a corner of the limits (insertion and
    /// a bend both at a limit): over 90,000 random reachable targets, 16
    /// seeds left 3 unsolved, 24 left 1 and 32 none. Only targets that the
    /// start `from` does not reach pay for them.
    pub grid_seeds: usize,
}

impl Default for IkOptions {
    fn default() -> Self {
        IkOptions {
            tolerance_m: 1e-10,
            max_iterations: 60,
            grid_per_joint: 7,
            grid_seeds: 32,
        }
    }
}

/// What a solve found.
#[derive(Debug, Clone, PartialEq)]
pub struct IkSolution {
    /// Joints (SI, the arm's order), within the limits.
    pub q: Vec<f64>,
    /// Their tip position, base frame, m.
    pub position_m: Vector3<f64>,
    /// Distance from the target, m.
    pub residual_m: f64,
    /// Iterations over all starts.
    pub iterations: usize,
    /// The residual is within the tolerance.
    pub reached: bool,
}

/// Errors of a solve.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum IkError {
    #[error("arm {arm}: the target ({x}, {y}, {z}) m is not a finite point")]
    TargetNotFinite { arm: usize, x: f64, y: f64, z: f64 },
    /// The joints to start from break the arm's limits.
    #[error("the start joints: {0}")]
    From(ModelError),
    #[error("arm {arm} has {joints} joints; the solver takes 1 to {MAX_JOINTS}")]
    JointCount { arm: usize, joints: usize },
}

/// A solver for one arm: its limits, scales and seed grid, made once.
#[derive(Debug, Clone)]
pub struct IkSolver<'a> {
    arm: &'a Arm,
    kin: &'a ArmKinematics,
    lo: Vec<f64>,
    hi: Vec<f64>,
    /// Joint range, the scale of each coordinate.
    scale: Vec<f64>,
    /// Grid points (joints) and their tip positions.
    grid: Vec<(Vec<f64>, Vector3<f64>)>,
    options: IkOptions,
}

/// A rotation joint whose range holds a whole turn.
fn full_turn(j: &crate::robot::Joint) -> bool {
    j.kind == JointKind::Rotation && j.max - j.min >= TAU - 1e-9
}

fn solve3(a: &Matrix3<f64>, b: &Vector3<f64>) -> Option<Vector3<f64>> {
    a.cholesky().map(|c| c.solve(b))
}

impl<'a> IkSolver<'a> {
    pub fn new(arm: &'a Arm, options: IkOptions) -> Result<IkSolver<'a>, IkError> {
        let n = arm.joints.len();
        if n == 0 || n > MAX_JOINTS {
            return Err(IkError::JointCount {
                arm: arm.index,
                joints: n,
            });
        }
        let lo: Vec<f64> = arm.joints.iter().map(|j| j.min).collect();
        let hi: Vec<f64> = arm.joints.iter().map(|j| j.max).collect();
        let scale: Vec<f64> = lo
            .iter()
            .zip(&hi)
            .map(|(l, h)| if h > l { h - l } else { 1.0 })
            .collect();
        let kin = arm.kinematics();
        // The tip is 2π-periodic in a rotation joint: the grid spans one turn
        // of it, more finely, and solutions are turned by whole turns toward
        // `from` afterwards.
        let per = options.grid_per_joint.max(2);
        let axes: Vec<Vec<f64>> = arm
            .joints
            .iter()
            .map(|j| {
                if full_turn(j) {
                    let k = 2 * per;
                    (0..k).map(|i| j.min + TAU * i as f64 / k as f64).collect()
                } else {
                    (0..per)
                        .map(|i| j.min + (j.max - j.min) * i as f64 / (per - 1) as f64)
                        .collect()
                }
            })
            .collect();
        let total: usize = axes.iter().map(Vec::len).product();
        let mut grid = Vec::with_capacity(total);
        for mut k in 0..total {
            let q: Vec<f64> = axes
                .iter()
                .map(|a| {
                    let v = a[k % a.len()];
                    k /= a.len();
                    v
                })
                .collect();
            let p = kin.tip_pose(&q).translation.vector;
            grid.push((q, p));
        }
        Ok(IkSolver {
            arm,
            kin,
            lo,
            hi,
            scale,
            grid,
            options,
        })
    }

    /// The arm's home (every joint at zero, or its limit nearest zero).
    pub fn home(&self) -> Vec<f64> {
        self.lo.iter().zip(&self.hi).map(|(l, h)| 0f64.clamp(*l, *h)).collect()
    }

    /// Joints that put the tip at `target_m` (base frame), nearest `from`
    /// (default: home). Out of reach, `reached` is false and the solution is
    /// the nearest point found.
    pub fn solve(&self, target_m: Vector3<f64>, from: Option<&[f64]>) -> Result<IkSolution, IkError> {
        if !(target_m.x.is_finite() && target_m.y.is_finite() && target_m.z.is_finite()) {
            return Err(IkError::TargetNotFinite {
                arm: self.arm.index,
                x: target_m.x,
                y: target_m.y,
                z: target_m.z,
            });
        }
        let from = match from {
            Some(f) => {
                self.arm.check_limits(f).map_err(IkError::From)?;
                f.to_vec()
            }
            None => self.home(),
        };
        let mut iterations = 0;
        let mut best = self.descend(&from, &target_m, &from, &mut iterations);
        self.turn_toward(&mut best.0, &from);
        if best.1 > self.options.tolerance_m {
            // The grid points nearest the target, best first.
            let mut near: Vec<(f64, usize)> = self
                .grid
                .iter()
                .enumerate()
                .map(|(i, (_, p))| ((p - target_m).norm_squared(), i))
                .collect();
            let k = self.options.grid_seeds.min(near.len());
            if k > 0 {
                near.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0));
                near.truncate(k);
                near.sort_by(|a, b| a.0.total_cmp(&b.0));
            }
            // The nearest seed that reaches; the steps toward `from` then
            // move it along the solutions as near `from` as they go.
            for (_, i) in near {
                let (mut q, r) = self.descend(&self.grid[i].0, &target_m, &from, &mut iterations);
                self.turn_toward(&mut q, &from);
                if r < best.1 {
                    best = (q, r);
                }
                if best.1 <= self.options.tolerance_m {
                    break;
                }
            }
        }
        let (q, _) = best;
        let position_m = self.kin.tip_pose(&q).translation.vector;
        let residual_m = (position_m - target_m).norm();
        Ok(IkSolution {
            reached: residual_m <= self.options.tolerance_m,
            q,
            position_m,
            residual_m,
            iterations,
        })
    }

    /// Turns each full-turn rotation joint by whole turns, within its
    /// limits, to the value nearest `from`'s: the same pose.
    fn turn_toward(&self, q: &mut [f64], from: &[f64]) {
        for (i, j) in self.arm.joints.iter().enumerate() {
            if !full_turn(j) {
                continue;
            }
            let turns = ((from[i] - q[i]) / TAU).round();
            for k in [turns, turns - 1.0, turns + 1.0] {
                let v = q[i] + k * TAU;
                if v >= j.min && v <= j.max && (v - from[i]).abs() < (q[i] - from[i]).abs() {
                    q[i] = v;
                }
            }
        }
    }

    /// Distance between joint vectors in scaled coordinates.
    fn distance(&self, a: &[f64], b: &[f64]) -> f64 {
        a.iter()
            .zip(b)
            .zip(&self.scale)
            .map(|((a, b), s)| ((a - b) / s).powi(2))
            .sum::<f64>()
            .sqrt()
    }

    /// From `start`: damped least squares onto the target, then steps toward
    /// `from` that stay on it. Returns the joints and their residual, m.
    fn descend(&self, start: &[f64], target: &Vector3<f64>, from: &[f64], iterations: &mut usize) -> (Vec<f64>, f64) {
        let mut q: Vec<f64> = start
            .iter()
            .zip(self.lo.iter().zip(&self.hi))
            .map(|(v, (l, h))| v.clamp(*l, *h))
            .collect();
        let mut err = self.converge(&mut q, target, self.options.max_iterations, iterations);
        if err > self.options.tolerance_m {
            return (q, err);
        }
        // On target: move along the null space toward `from`, and back onto
        // the target, while that brings the joints nearer `from`.
        let mut gain = 1.0;
        let mut distance = self.distance(&q, from);
        for _ in 0..NULL_STEPS {
            if gain < 1e-3 || distance < 1e-9 {
                break;
            }
            let n = q.len();
            let mut columns = [Vector3::zeros(); MAX_JOINTS];
            self.kin.tip_position_jacobian(&q, &mut columns[..n]);
            let mut j = [Vector3::zeros(); MAX_JOINTS];
            let mut toward = [0.0; MAX_JOINTS];
            let mut free = [false; MAX_JOINTS];
            for i in 0..n {
                j[i] = columns[i] * self.scale[i];
                toward[i] = gain * (from[i] - q[i]) / self.scale[i];
                // A joint at a limit that the move would push past stays.
                let at_lo = q[i] <= self.lo[i] && toward[i] < 0.0;
                let at_hi = q[i] >= self.hi[i] && toward[i] > 0.0;
                free[i] = !(at_lo || at_hi);
            }
            let a = normal_equations(&j[..n], &free[..n]);
            let null = null_project(&j[..n], &free[..n], &a, &toward[..n]);
            let step = (0..n).map(|i| null[i].abs()).fold(0.0, f64::max);
            if step < 1e-9 {
                break;
            }
            let mut trial: Vec<f64> = (0..n)
                .map(|i| (q[i] + null[i] * self.scale[i]).clamp(self.lo[i], self.hi[i]))
                .collect();
            let e = self.converge(&mut trial, target, 6, iterations);
            let d = self.distance(&trial, from);
            if e <= self.options.tolerance_m && d < distance {
                // Nearer than 1e-6 of each joint's range: done.
                let settled = distance - d < 1e-6;
                q = trial;
                err = e;
                distance = d;
                gain = (gain * 2.0).min(1.0);
                if settled {
                    break;
                }
            } else {
                gain *= 0.5;
            }
        }
        (q, err)
    }

    /// Damped least squares (Levenberg–Marquardt) on the tip position from
    /// `q`, in place, within the limits. Returns the residual, m.
    fn converge(&self, q: &mut Vec<f64>, target: &Vector3<f64>, max_iterations: usize, iterations: &mut usize) -> f64 {
        let n = q.len();
        let mut columns = [Vector3::zeros(); MAX_JOINTS];
        let mut p = self.kin.tip_position_jacobian(q, &mut columns[..n]);
        let mut err = (target - p).norm();
        let mut lambda = 1e-6;
        let mut slow = 0;
        for _ in 0..max_iterations {
            if err <= self.options.tolerance_m {
                break;
            }
            *iterations += 1;
            let e = target - p;
            let mut j = [Vector3::zeros(); MAX_JOINTS];
            for i in 0..n {
                j[i] = columns[i] * self.scale[i];
            }
            // Joints at a limit that the step pushes past are held there.
            let mut free = [true; MAX_JOINTS];
            let mut dq = [0.0; MAX_JOINTS];
            for _ in 0..=n {
                let a = normal_equations(&j[..n], &free[..n]);
                let damped = a + Matrix3::identity() * (lambda * (1.0 + a.trace()));
                let Some(y) = solve3(&damped, &e) else {
                    break;
                };
                // Δ = Jᵀ (J Jᵀ + λ)⁻¹ e: the least-norm damped step.
                let mut pushed = false;
                for i in 0..n {
                    dq[i] = if free[i] { j[i].dot(&y) } else { 0.0 };
                    let out_lo = q[i] <= self.lo[i] && dq[i] < 0.0;
                    let out_hi = q[i] >= self.hi[i] && dq[i] > 0.0;
                    if free[i] && (out_lo || out_hi) {
                        free[i] = false;
                        pushed = true;
                    }
                }
                if !pushed {
                    break;
                }
            }
            let trial: Vec<f64> = (0..n)
                .map(|i| (q[i] + dq[i] * self.scale[i]).clamp(self.lo[i], self.hi[i]))
                .collect();
            let mut trial_columns = [Vector3::zeros(); MAX_JOINTS];
            let trial_p = self.kin.tip_position_jacobian(&trial, &mut trial_columns[..n]);
            let trial_err = (target - trial_p).norm();
            if trial_err < err {
                // Crawling (a local minimum, or a limit in the way): give up
                // on this start rather than spend the iterations.
                // (Near the straight pose the last micrometres come slowly, but they come.)
                slow = if trial_err > 0.8 * err && err > 1e-6 {
                    slow + 1
                } else {
                    0
                };
                if slow >= 6 {
                    *q = trial;
                    err = trial_err;
                    break;
                }
                *q = trial;
                p = trial_p;
                err = trial_err;
                columns = trial_columns;
                lambda = (lambda * 0.2).max(1e-15);
            } else {
                lambda *= 8.0;
                if lambda > 1e6 {
                    break;
                }
            }
        }
        err
    }
}

/// `J Jᵀ = Σ_free j jᵀ` (3×3).
fn normal_equations(j: &[Vector3<f64>], free: &[bool]) -> Matrix3<f64> {
    let mut a = Matrix3::zeros();
    for (c, &f) in j.iter().zip(free) {
        if f {
            a += c * c.transpose();
        }
    }
    a
}

/// `(I − J⁺J) v` over the free columns: `v − Jᵀ (J Jᵀ)⁻¹ J v`, with a small
/// damping so that a rank-deficient `J` (the straight pose) stays finite.
fn null_project(j: &[Vector3<f64>], free: &[bool], a: &Matrix3<f64>, v: &[f64]) -> [f64; MAX_JOINTS] {
    let mut jv = Vector3::zeros();
    for ((c, &f), x) in j.iter().zip(free).zip(v) {
        if f {
            jv += c * *x;
        }
    }
    let mut out = [0.0; MAX_JOINTS];
    let damped = a + Matrix3::identity() * (1e-12 * (1.0 + a.trace()));
    let Some(y) = solve3(&damped, &jv) else {
        return out;
    };
    for (i, ((c, &f), x)) in j.iter().zip(free).zip(v).enumerate() {
        if f {
            out[i] = x - c.dot(&y);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Robot;

    fn lcg(seed: &mut u64) -> f64 {
        *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (*seed >> 11) as f64 / (1u64 << 53) as f64
    }

    #[test]
    fn the_twist_jacobian_matches_central_differences_of_the_fk() {
        let robot = Robot::three_arm_tool();
        let mut seed = 7;
        for arm in &robot.arms {
            let kin = arm.kinematics();
            for _ in 0..200 {
                let q: Vec<f64> = arm
                    .joints
                    .iter()
                    .map(|j| j.min + (j.max - j.min) * lcg(&mut seed))
                    .collect();
                let mut cols = vec![Vector3::zeros(); q.len()];
                let p = kin.tip_position_jacobian(&q, &mut cols);
                assert!((p - kin.tip_pose(&q).translation.vector).norm() < 1e-15);
                for i in 0..q.len() {
                    let h = 1e-6;
                    let (mut a, mut b) = (q.clone(), q.clone());
                    a[i] += h;
                    b[i] -= h;
                    let fd = (kin.tip_pose(&a).translation.vector - kin.tip_pose(&b).translation.vector) / (2.0 * h);
                    assert!(
                        (fd - cols[i]).norm() < 1e-7 * (1.0 + fd.norm()),
                        "arm {} joint {i}: {fd} vs {}",
                        arm.index,
                        cols[i]
                    );
                }
            }
            // At the straight pose the bends' columns are the small-angle limits.
            let mut cols = vec![Vector3::zeros(); 4];
            kin.tip_position_jacobian(&[0.0; 4], &mut cols);
            assert!(cols[1].norm() < 1e-15, "rotation does not move a straight arm's tip");
        }
    }

    /// 10,000 targets per arm, of random joints within the limits; a fifth
    /// with a joint at a limit, a fifth near the straight (singular) pose.
    #[test]
    fn ten_thousand_reachable_targets_are_solved_within_limits() {
        let robot = Robot::three_arm_tool();
        let mut seed = 11;
        for arm in &robot.arms {
            let solver = IkSolver::new(arm, IkOptions::default()).unwrap();
            let mut worst = 0.0f64;
            for k in 0..10_000 {
                let mut q: Vec<f64> = arm
                    .joints
                    .iter()
                    .map(|j| j.min + (j.max - j.min) * lcg(&mut seed))
                    .collect();
                match k % 5 {
                    1 => {
                        let i = k % q.len();
                        q[i] = if k % 2 == 0 {
                            arm.joints[i].min
                        } else {
                            arm.joints[i].max
                        };
                    }
                    2 => {
                        for (j, v) in arm.joints.iter().zip(q.iter_mut()) {
                            if j.kind == JointKind::Bend {
                                *v = (1e-4 * (lcg(&mut seed) - 0.5)).clamp(j.min, j.max);
                            }
                        }
                    }
                    _ => {}
                }
                let target = arm.kinematics().tip_pose(&q).translation.vector;
                let s = solver.solve(target, None).unwrap();
                assert!(
                    s.residual_m <= 1e-9,
                    "arm {} q {q:?}: residual {} m",
                    arm.index,
                    s.residual_m
                );
                assert!(arm.check_limits(&s.q).is_ok(), "{:?}", s.q);
                worst = worst.max(s.residual_m);
            }
            assert!(worst <= 1e-9, "arm {}: worst {worst} m", arm.index);
        }
    }

    #[test]
    fn another_labs_two_joint_tool_is_solved_too() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../fixtures/robots/two-dof-notched-tool.toml"
        );
        let robot = Robot::from_file(std::path::Path::new(path)).unwrap();
        let mut seed = 3;
        for arm in &robot.arms {
            let solver = IkSolver::new(arm, IkOptions::default()).unwrap();
            for _ in 0..2000 {
                let q: Vec<f64> = arm
                    .joints
                    .iter()
                    .map(|j| j.min + (j.max - j.min) * lcg(&mut seed))
                    .collect();
                let target = arm.kinematics().tip_pose(&q).translation.vector;
                let s = solver.solve(target, None).unwrap();
                assert!(s.residual_m <= 1e-9, "{q:?}: {} m", s.residual_m);
                // Two joints, three coordinates: the solution is the one.
                let d: f64 = s.q.iter().zip(&q).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
                assert!(d < 1e-6, "{q:?} vs {:?}", s.q);
            }
        }
    }

    #[test]
    fn out_of_reach_gives_the_nearest_point_and_bad_inputs_errors() {
        let robot = Robot::three_arm_tool();
        let arm = &robot.arms[0];
        let solver = IkSolver::new(arm, IkOptions::default()).unwrap();
        // Straight above the arm at full insertion, half a metre higher: the
        // nearest reachable point is full insertion, straight.
        let top = arm
            .kinematics()
            .tip_pose(
                &arm.joints
                    .iter()
                    .map(|j| if j.kind == JointKind::Insertion { j.max } else { 0.0 })
                    .collect::<Vec<_>>(),
            )
            .translation
            .vector;
        let s = solver.solve(top + Vector3::new(0.0, 0.0, 0.5), None).unwrap();
        assert!(!s.reached);
        assert!(arm.check_limits(&s.q).is_ok());
        assert!((s.position_m - top).norm() < 1e-9, "{:?} vs {top:?}", s.position_m);
        assert!((s.residual_m - 0.5).abs() < 1e-9);
        assert!(matches!(
            solver.solve(Vector3::new(f64::NAN, 0.0, 0.3), None),
            Err(IkError::TargetNotFinite { .. })
        ));
        assert!(matches!(
            solver.solve(top, Some(&[0.0, 0.0, 99.0, 0.0])),
            Err(IkError::From(_))
        ));
        assert!(matches!(solver.solve(top, Some(&[0.0])), Err(IkError::From(_))));
    }

    #[test]
    fn the_redundancy_goes_to_the_solution_nearest_from() {
        let robot = Robot::three_arm_tool();
        let arm = &robot.arms[1];
        let solver = IkSolver::new(arm, IkOptions::default()).unwrap();
        let q = [0.01, 0.4, 0.2, 0.5];
        let target = arm.kinematics().tip_pose(&q).translation.vector;
        // Started at the very joints that made the target, it stays there.
        let s = solver.solve(target, Some(&q)).unwrap();
        assert!(s.reached);
        let d: f64 = s.q.iter().zip(&q).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(d < 1e-8, "moved {d} from a start already on target: {:?}", s.q);
    }
}
