//! Position IK of one arm: one solve, cycling over 1,000 random reachable
//! targets (FK of random joints within limits), from home (criterion: the
//! mean over the cycle); then each of 10,000 targets timed alone, for the
//! median and tail that the mean hides.
//!
//! `cargo bench -p cannula-model --bench ik`

// Test and bench helpers panic on purpose: a failed step is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::hint::black_box;

use cannula_model::Robot;
use cannula_model::ik::{IkOptions, IkSolver};
use criterion::{Criterion, criterion_group};
use nalgebra::Vector3;

/// `n` targets of `arm` from random joints within its limits.
fn targets(arm: &cannula_model::Arm, n: usize, mut seed: u64) -> Vec<Vector3<f64>> {
    let mut next = || {
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    (0..n)
        .map(|_| {
            let q: Vec<f64> = arm.joints.iter().map(|j| j.min + (j.max - j.min) * next()).collect();
            arm.kinematics().tip_pose(&q).translation.vector
        })
        .collect()
}

fn ik(c: &mut Criterion) {
    let robot = Robot::three_arm_tool();
    let Some(arm) = robot.arms.first() else { return };
    let Ok(solver) = IkSolver::new(arm, IkOptions::default()) else {
        return;
    };
    let targets = targets(arm, 1000, 5);
    let mut i = 0;
    c.bench_function("ik_solve_position_one_arm", |b| {
        b.iter(|| {
            i = (i + 1) % targets.len();
            solver.solve(black_box(targets[i]), None)
        })
    });
}

/// Each of 10,000 targets solved alone, timed with the monotonic clock.
fn distribution() {
    let robot = Robot::three_arm_tool();
    let Some(arm) = robot.arms.first() else { return };
    let Ok(solver) = IkSolver::new(arm, IkOptions::default()) else {
        return;
    };
    let mut us: Vec<f64> = targets(arm, 10_000, 17)
        .into_iter()
        .map(|t| {
            let start = std::time::Instant::now();
            let _ = black_box(solver.solve(black_box(t), None));
            start.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    us.sort_by(f64::total_cmp);
    let at = |p: f64| us[((us.len() - 1) as f64 * p) as usize];
    println!(
        "ik_solve_position_one_arm, 10,000 targets one by one: median {:.1} µs, p90 {:.1} µs, p99 {:.1} µs, max {:.1} µs",
        at(0.5),
        at(0.9),
        at(0.99),
        at(1.0)
    );
}

criterion_group!(benches, ik);

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
    distribution();
}
