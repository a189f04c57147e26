//! One forward-kinematics evaluation (tip pose of one arm), and the default
//! workspace sampling of the three-arm tool.
//!
//! `cargo bench -p cannula-model --bench fk`

// Test and bench helpers panic on purpose: a failed step is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::hint::black_box;

use cannula_model::{Robot, WorkspaceSampling, workspace_extents};
use criterion::{Criterion, criterion_group, criterion_main};

fn fk(c: &mut Criterion) {
    let robot = Robot::three_arm_tool();
    let arm = robot.arm(1).map(|a| a.kinematics().clone());
    let Ok(kin) = arm else { return };
    let q = [0.010, 90f64.to_radians(), 8f64.to_radians(), 50f64.to_radians()];
    c.bench_function("fk_tip_pose_one_arm", |b| b.iter(|| kin.tip_pose(black_box(&q))));
    c.bench_function("fk_tip_pose_poe_one_arm", |b| {
        b.iter(|| kin.tip_pose_poe(black_box(&q)))
    });
    let mut group = c.benchmark_group("workspace");
    group.sample_size(10);
    group.bench_function("workspace_extents_three_arms", |b| {
        b.iter(|| workspace_extents(black_box(&robot), &WorkspaceSampling::default()))
    });
    group.finish();
}

criterion_group!(benches, fk);
criterion_main!(benches);
