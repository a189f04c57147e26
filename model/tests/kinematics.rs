//! The POE kinematics checked against things it does not compute itself: a
//! closed-form constant-curvature arc built from planar geometry, the paper's
//! printed twists and the reference values of docs/model.md.

// Test and bench helpers panic on purpose: a failed step is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use cannula_model::{Robot, SegmentKind, Twist, WorkspaceSampling, workspace_extents};
use nalgebra::{Isometry3, Vector3};
use proptest::prelude::*;

type M4 = [[f64; 4]; 4];

fn mul(a: &M4, b: &M4) -> M4 {
    let mut c = [[0.0; 4]; 4];
    for i in 0..4 {
        for j in 0..4 {
            c[i][j] = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

fn translate(x: f64, y: f64, z: f64) -> M4 {
    [
        [1.0, 0.0, 0.0, x],
        [0.0, 1.0, 0.0, y],
        [0.0, 0.0, 1.0, z],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

fn rot_z(a: f64) -> M4 {
    let (s, c) = a.sin_cos();
    [
        [c, -s, 0.0, 0.0],
        [s, c, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

/// A planar constant-curvature arc of length `l` bending by `theta` toward the
/// local direction at angle `toward` from x (about z): the end frame relative
/// to the start frame, from the circle's geometry.
fn arc(l: f64, theta: f64, toward: f64) -> M4 {
    // In the bending plane (u = toward direction, z): end at
    // (r(1 − cos θ), r sin θ), end tangent tilted by θ toward u.
    let (u, z) = if theta.abs() < 1e-9 {
        (l * theta / 2.0, l)
    } else {
        // 1 − cos θ = 2 sin²(θ/2), which keeps its digits for small θ.
        let r = l / theta;
        (2.0 * r * (theta / 2.0).sin().powi(2), r * theta.sin())
    };
    let (st, ct) = theta.sin_cos();
    // Bend in the local x–z plane, then turn that plane to `toward`.
    let planar: M4 = [
        [ct, 0.0, st, u],
        [0.0, 1.0, 0.0, 0.0],
        [-st, 0.0, ct, z],
        [0.0, 0.0, 0.0, 1.0],
    ];
    mul(&mul(&rot_z(toward), &planar), &rot_z(-toward))
}

/// The tip frame of an arm from its segment chain, by composing arcs.
fn closed_form_tip(robot: &Robot, arm_index: usize, q: &[f64]) -> M4 {
    let arm = &robot.arms[arm_index];
    let phi = arm.base_angle_rad;
    let [bx, by, _] = arm.base_position_m;
    let mut insertion = 0.0;
    let mut rotation = 0.0;
    for seg in &arm.segments {
        match seg.kind {
            SegmentKind::Insertion { joint } => insertion += q[joint],
            SegmentKind::Rotation { joint } => rotation += q[joint],
            _ => {}
        }
    }
    // Local frame: x radial (x_j), rotated by the rotation joint.
    let mut t = mul(&translate(bx, by, robot.tool.l_s_m + insertion), &rot_z(phi + rotation));
    for seg in &arm.segments {
        match &seg.kind {
            SegmentKind::Bend(b) => t = mul(&t, &arc(b.length_m, q[b.joint], b.bend_toward_rad)),
            SegmentKind::Straight { length_m } | SegmentKind::Tip { length_m } => {
                t = mul(&t, &translate(0.0, 0.0, *length_m))
            }
            _ => {}
        }
    }
    // The tip frame at home is aligned with the base frame, not with x_j.
    mul(&t, &rot_z(-phi))
}

fn assert_pose_close(g: &Isometry3<f64>, m: &M4, tol_m: f64, what: &str) {
    let h = g.to_homogeneous();
    for i in 0..3 {
        assert!(
            (h[(i, 3)] - m[i][3]).abs() < tol_m,
            "{what}: position {i}: {} vs {}",
            h[(i, 3)],
            m[i][3]
        );
        for j in 0..3 {
            assert!(
                (h[(i, j)] - m[i][j]).abs() < 1e-12,
                "{what}: rotation ({i},{j}): {} vs {}",
                h[(i, j)],
                m[i][j]
            );
        }
    }
}

fn random_q(robot: &Robot, arm: usize, unit: &[f64]) -> Vec<f64> {
    robot.arms[arm]
        .joints
        .iter()
        .zip(unit)
        .map(|(j, u)| j.min + (j.max - j.min) * u)
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    /// FK equals the constant-curvature arc to 1e-9 mm for every arm.
    #[test]
    fn fk_equals_constant_curvature_arc(arm in 0usize..3, u in proptest::collection::vec(0.0f64..=1.0, 4)) {
        let robot = Robot::three_arm_tool();
        let q = random_q(&robot, arm, &u);
        let g = robot.arms[arm].kinematics().tip_pose(&q);
        assert_pose_close(&g, &closed_form_tip(&robot, arm, &q), 1e-12, &format!("arm {} q {q:?}", arm + 1));
    }

    /// Near-zero bends take the series branch of the chord; it must agree too.
    #[test]
    fn fk_equals_arc_near_straight(arm in 0usize..3, p in -1e-4f64..1e-4, d in -1e-4f64..1e-4, r in -6.3f64..6.3) {
        let robot = Robot::three_arm_tool();
        let q = [0.01, r, p.abs(), d];
        let g = robot.arms[arm].kinematics().tip_pose(&q);
        assert_pose_close(&g, &closed_form_tip(&robot, arm, &q), 1e-12, "near straight");
    }

    /// g · g⁻¹ = I, and rotating the rotation joint rotates the tip about the arm axis.
    #[test]
    fn inverse_and_rotation_invariance(arm in 0usize..3, u in proptest::collection::vec(0.0f64..=1.0, 4), extra in -1.0f64..1.0) {
        let robot = Robot::three_arm_tool();
        let a = &robot.arms[arm];
        let mut q = random_q(&robot, arm, &u);
        q[1] = q[1].clamp(-5.0, 5.0);
        let g = a.kinematics().tip_pose(&q);
        let identity = g * g.inverse();
        prop_assert!(identity.translation.vector.norm() < 1e-15);
        prop_assert!(identity.rotation.angle() < 1e-12);
        let mut q2 = q.clone();
        q2[1] += extra;
        let g2 = a.kinematics().tip_pose(&q2);
        let axis = Vector3::new(a.base_position_m[0], a.base_position_m[1], 0.0);
        let spin = Isometry3::translation(axis.x, axis.y, 0.0)
            * Isometry3::rotation(Vector3::z() * extra)
            * Isometry3::translation(-axis.x, -axis.y, 0.0);
        let expected = spin * g;
        prop_assert!((expected.translation.vector - g2.translation.vector).norm() < 1e-13);
        prop_assert!(expected.rotation.angle_to(&g2.rotation) < 1e-12);
    }
}

#[test]
fn two_dof_tool_follows_the_closed_form_arc() {
    let text = include_str!("../../fixtures/robots/two-dof-notched-tool.toml");
    let robot = Robot::from_toml_str(text, "two-dof-notched-tool.toml").unwrap();
    assert_eq!(robot.arms.len(), 1);
    let arm = &robot.arms[0];
    assert_eq!(arm.joint_names(), ["insertion", "bend"]);
    for k in 0..=40 {
        let theta = -std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * k as f64 / 40.0;
        let q = [0.02 * (k as f64 / 40.0), theta];
        let g = arm.kinematics().tip_pose(&q);
        // Textbook arc on the tool axis, bending toward +x: l_s = 120, l = 12, tip 5 mm.
        let (l, t) = (0.012, 0.005);
        let (ux, uz) = if theta.abs() < 1e-12 {
            (0.0, l)
        } else {
            (l / theta * (1.0 - theta.cos()), l / theta * theta.sin())
        };
        let x = ux + t * theta.sin();
        let z = 0.120 + q[0] + uz + t * theta.cos();
        let p = g.translation.vector;
        assert!(
            (p.x - x).abs() < 1e-12 && p.y.abs() < 1e-12 && (p.z - z).abs() < 1e-12,
            "θ={theta}: {p:?} vs ({x}, 0, {z})"
        );
        let tip_z = g.rotation * Vector3::z();
        assert!((tip_z - Vector3::new(theta.sin(), 0.0, theta.cos())).norm() < 1e-12);
    }
}

#[test]
fn home_tip_matches_the_paper() {
    let robot = Robot::three_arm_tool();
    // L_tot = l_s + l_p + l_pd + l_d + l_t: 353.8 mm for arms 1 and 2, 358.0 for arm 3.
    let expected_mm = [[1.15, 1.99186, 353.8], [-2.3, 0.0, 353.8], [1.15, -1.99186, 358.0]];
    for (arm, e) in robot.arms.iter().zip(expected_mm) {
        let g = arm.kinematics().tip_pose(&[0.0; 4]);
        let p = g.translation.vector * 1e3;
        for i in 0..3 {
            assert!(
                (p[i] - e[i]).abs() < 1e-4,
                "arm {} axis {i}: {} vs {}",
                arm.index,
                p[i],
                e[i]
            );
        }
        assert!(g.rotation.angle() < 1e-15);
    }
}

#[test]
fn combined_pose_matches_the_reference() {
    let robot = Robot::three_arm_tool();
    let q = [0.010, 90f64.to_radians(), 8f64.to_radians(), 50f64.to_radians()];
    let g = robot.arms[0].kinematics().tip_pose(&q);
    let p = g.translation.vector * 1e3;
    for (got, want) in p.iter().zip([2.4067, 4.1686, 362.3071]) {
        assert!((got - want).abs() < 1e-4, "{got} vs {want}");
    }
    let z = g.rotation * Vector3::z();
    for (got, want) in z.iter().zip([0.3346, 0.5795, 0.7431]) {
        assert!((got - want).abs() < 1e-4, "{got} vs {want}");
    }
}

#[test]
fn workspace_extents_match_the_reference() {
    let robot = Robot::three_arm_tool();
    let w = workspace_extents(&robot, &WorkspaceSampling::default());
    let e = w.extents_m();
    for (got, want) in e.iter().zip([34.88, 35.41, 54.02]) {
        assert!((got * 1e3 - want).abs() < 0.05, "extent {} mm vs {want} mm", got * 1e3);
    }
    // …and within a few tenths of a millimetre of the paper's 34.77 / 35.47 / 53.99.
    for (got, paper) in e.iter().zip([34.77, 35.47, 53.99]) {
        assert!((got * 1e3 - paper).abs() < 0.2);
    }
}

/// The twists generated from the chain are the paper's Eq. 4 and 7 exactly,
/// except ξ8, whose printed linear part has the wrong sign.
#[test]
fn generated_twists_are_the_papers_with_xi8_corrected() {
    let robot = Robot::three_arm_tool();
    let (l_s, w0) = (robot.tool.l_s_m, robot.tool.w0_m);
    for arm in &robot.arms {
        let (s, c) = arm.base_angle_rad.sin_cos();
        let lengths: Vec<f64> = arm.segments.iter().map(|seg| seg.length_m()).collect();
        let (l_p, l_pd, l_d) = (lengths[2], lengths[3], lengths[4]);
        let (l5, l6, l8) = (l_s + l_p, l_s + l_p + l_pd, l_s + l_p + l_pd + l_d);
        let paper: [[f64; 6]; 8] = [
            [0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
            [w0 * s, -w0 * c, 0.0, 0.0, 0.0, 1.0],
            [l_s * s, -l_s * c, 0.0, -c, -s, 0.0],
            [0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
            [l5 * s, -l5 * c, 0.0, -c, -s, 0.0],
            [-l6 * s, l6 * c, 0.0, c, s, 0.0],
            [0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
            [l8 * s, -l8 * c, 0.0, c, s, 0.0], // as printed
        ];
        let ours = arm.kinematics().twists();
        assert_eq!(ours.len(), 8);
        for (i, ((_, t), p)) in ours.iter().zip(paper).enumerate() {
            let a = t.as_array();
            let sign = if i == 7 { -1.0 } else { 1.0 };
            for k in 0..6 {
                let want = if k < 3 { sign * p[k] } else { p[k] };
                assert!(
                    (a[k] - want).abs() < 1e-12,
                    "arm {} ξ{} [{k}]: {} vs {want}",
                    arm.index,
                    i + 1,
                    a[k]
                );
            }
        }
    }
}

/// Why ξ8 must be corrected: as printed, its axis (ω = +x_j) passes through
/// z = −L8 instead of the distal section's end, and a 30° distal bend throws
/// the tip about 150 mm off.
#[test]
fn printed_xi8_is_inconsistent() {
    let robot = Robot::three_arm_tool();
    let arm = &robot.arms[0];
    let (s, c) = arm.base_angle_rad.sin_cos();
    let l8: f64 = robot.tool.l_s_m + arm.segments[2..5].iter().map(|x| x.length_m()).sum::<f64>();
    let printed = Twist {
        v: Vector3::new(l8 * s, -l8 * c, 0.0),
        w: Vector3::new(c, s, 0.0),
    };
    // The point of the axis nearest the origin is ω × v for a unit ω ⟂ v.
    let foot = printed.w.cross(&printed.v);
    assert!(
        (foot.z + l8).abs() < 1e-12 && foot.xy().norm() < 1e-12,
        "axis foot {foot:?}"
    );

    let q = [0.0, 0.0, 0.0, 30f64.to_radians()];
    let twists = arm.kinematics().twists();
    let product = |xi8: Twist| {
        let mut g = Isometry3::identity();
        for (k, (joint, t)) in twists.iter().enumerate() {
            let t = if k == 7 { xi8 } else { *t };
            let value = match k {
                3 | 6 => {
                    cannula_model::chord_minus_length(arm.segments[if k == 3 { 2 } else { 4 }].length_m(), q[*joint])
                }
                2 | 4 | 5 | 7 => q[*joint] / 2.0,
                _ => q[*joint],
            };
            g *= t.exp(value);
        }
        g * arm.kinematics().home()
    };
    let corrected = product(twists[7].1);
    let wrong = product(printed);
    let arc = closed_form_tip(&robot, 0, &q);
    let arc_p = Vector3::new(arc[0][3], arc[1][3], arc[2][3]);
    assert!((corrected.translation.vector - arc_p).norm() < 1e-12);
    let off_mm = (wrong.translation.vector - arc_p).norm() * 1e3;
    assert!(
        (140.0..200.0).contains(&off_mm),
        "printed ξ8 puts the tip {off_mm} mm off"
    );
}

#[test]
fn backbone_runs_from_base_to_tip_along_the_arcs() {
    let robot = Robot::three_arm_tool();
    let arm = &robot.arms[2];
    let q = [0.02, 1.0, 0.4, -1.1];
    let pts = arm.kinematics().backbone(&q, 10);
    let tip = arm.kinematics().tip_pose(&q).translation.vector;
    assert!((pts.last().unwrap().coords - tip).norm() < 1e-12);
    assert!((pts[0].coords - Vector3::new(arm.base_position_m[0], arm.base_position_m[1], 0.02)).norm() < 1e-12);
    // The polyline's length approaches the arm's length (chords are a little shorter).
    let length: f64 = pts.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
    let total: f64 = robot.tool.l_s_m + arm.segments.iter().map(|s| s.length_m()).sum::<f64>();
    assert!(length <= total + 1e-12 && length > total - 1e-5, "{length} vs {total}");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    /// The fast FK (closed-form product per bending section) equals the literal
    /// product of the eight exponentials.
    #[test]
    fn fast_fk_equals_the_literal_product_of_exponentials(arm in 0usize..3, u in proptest::collection::vec(0.0f64..=1.0, 4)) {
        let robot = Robot::three_arm_tool();
        let q = random_q(&robot, arm, &u);
        let k = robot.arms[arm].kinematics();
        let (a, b) = (k.tip_pose(&q), k.tip_pose_poe(&q));
        prop_assert!((a.translation.vector - b.translation.vector).norm() < 1e-12);
        prop_assert!(a.rotation.angle_to(&b.rotation) < 1e-12);
    }
}

/// A chain longer than the eight factors `tip_pose` takes at a time (an
/// insertion, a rotation, four bends with straights between them and a tip:
/// ten segments) spans two of its batches, and equals the literal product.
#[test]
fn a_long_chain_equals_the_literal_product() {
    let notch = "notch = { outer_diameter_mm = 1.93, inner_diameter_mm = 1.49, depth_of_cut_mm = 1.60, count = 20, height_mm = 0.4 }, actuation = { gear_ratio = 379.17, spool_radius_mm = 2.0 }";
    let screw = "actuation = { gear_ratio = 100.37, lead_screw_pitch_mm = 0.5 }";
    let text = format!(
        r#"name = "long-chain"
[tool]
arm_count = 1
phi0_deg = 0.0
w0_mm = 1.5
l_s_mm = 100.0
[[arm]]
segments = [
  {{ kind = "insertion", joint = "insertion", min_mm = 0.0, max_mm = 25.0, {screw} }},
  {{ kind = "rotation", joint = "rotation", min_deg = -360.0, max_deg = 360.0, actuation = {{ gear_ratio = 50.0 }} }},
  {{ kind = "bend", joint = "a", length_mm = 8.0, min_deg = -80.0, max_deg = 80.0, bend_toward_deg = 0.0, {notch} }},
  {{ kind = "straight", length_mm = 4.0 }},
  {{ kind = "bend", joint = "b", length_mm = 6.0, min_deg = -80.0, max_deg = 80.0, bend_toward_deg = 90.0, {notch} }},
  {{ kind = "straight", length_mm = 3.0 }},
  {{ kind = "bend", joint = "c", length_mm = 5.0, min_deg = -80.0, max_deg = 80.0, bend_toward_deg = 200.0, {notch} }},
  {{ kind = "straight", length_mm = 2.0 }},
  {{ kind = "bend", joint = "d", length_mm = 4.0, min_deg = -80.0, max_deg = 80.0, bend_toward_deg = 45.0, {notch} }},
  {{ kind = "tip", length_mm = 5.0 }},
]
"#
    );
    let robot = match Robot::from_toml_str(&text, "long-chain.toml") {
        Ok(r) => r,
        Err(e) => panic!("{e}"),
    };
    let k = robot.arms[0].kinematics();
    let mut seed = 5u64;
    for _ in 0..2_000 {
        let q: Vec<f64> = robot.arms[0]
            .joints
            .iter()
            .map(|j| {
                seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                j.min + (j.max - j.min) * ((seed >> 11) as f64 / (1u64 << 53) as f64)
            })
            .collect();
        let (a, b) = (k.tip_pose(&q), k.tip_pose_poe(&q));
        assert!((a.translation.vector - b.translation.vector).norm() < 1e-12, "{q:?}");
        assert!(a.rotation.angle_to(&b.rotation) < 1e-12, "{q:?}");
    }
}
