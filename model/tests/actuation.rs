//! The joint static models against hand-computed values (docs/model.md) and the
//! paper, and their round trips.

// Test and bench helpers panic on purpose: a failed step is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use cannula_model::{Robot, Transmission};

fn robot() -> Robot {
    Robot::three_arm_tool()
}

#[test]
fn notch_model_strokes_match_the_reference() {
    let r = robot();
    let arm = r.arm(1).unwrap();
    let proximal = &arm.joints[2].actuation;
    let distal = &arm.joints[3].actuation;
    let stroke_p_mm = proximal.drive_from_joint(30f64.to_radians()) * 1e3;
    let stroke_d_mm = distal.drive_from_joint(60f64.to_radians()) * 1e3;
    assert!((stroke_p_mm - 0.82).abs() < 0.005, "proximal stroke {stroke_p_mm}");
    assert!((stroke_d_mm - 1.61).abs() < 0.005, "distal stroke {stroke_d_mm}");
    // ȳ for the proximal cut (g = 1.68) computed by hand in Python: lever r_i + ȳ = 1.564705 mm.
    let Transmission::TendonNotch { lever_m, .. } = proximal.transmission else {
        panic!()
    };
    assert!((lever_m * 1e3 - 1.564705).abs() < 1e-5, "{lever_m}");
}

#[test]
fn lead_screw_follows_the_papers_equation() {
    let r = robot();
    let chain = r.arm(1).unwrap().joints[0].actuation;
    // θ_pris = π x / p: 40 mm with p = 0.5 mm is 80π rad of motor output.
    let angle = chain.motor_angle_from_drive(0.040);
    assert!((angle - 80.0 * std::f64::consts::PI).abs() < 1e-9);
    // counts = θ · 12 · 100.37 / 2π
    let counts = chain.counts_from_motor_angle(angle).unwrap();
    assert_eq!(counts, (40.0 * 12.0 * 100.37_f64).round() as i64);
}

#[test]
fn counts_round_trip_to_one_count() {
    let r = robot();
    for arm in &r.arms {
        for joint in &arm.joints {
            let chain = joint.actuation;
            let mut play = chain.new_play();
            let lo = chain
                .counts_from_motor_angle(chain.motor_angle_from_drive(chain.drive_from_joint(joint.min)))
                .unwrap();
            let hi = chain
                .counts_from_motor_angle(chain.motor_angle_from_drive(chain.drive_from_joint(joint.max)))
                .unwrap();
            // A motor sweep up and back down over the whole range, a count at a time
            // for short ranges and in strides for long ones.
            let stride = ((hi - lo) / 5000).max(1);
            let up = (lo..=hi).step_by(stride as usize);
            let down = (lo..=hi).rev().step_by(stride as usize);
            let mut fwd = chain.new_play();
            let mut checked = 0;
            for counts in up.chain(down) {
                let before = fwd.output_m;
                let q = chain.joint_from_counts(counts, &mut fwd);
                let back = chain.counts_from_joint(q, &mut play).unwrap();
                // Inside the slack's dead band after a reversal the joint stands
                // still, so no inverse can know where the motor is: skip only those.
                if chain.backlash_m > 0.0 && fwd.output_m == before && counts != lo {
                    play = fwd;
                    continue;
                }
                assert!(
                    (back - counts).abs() <= 1,
                    "arm {} {}: {counts} → {q} → {back}",
                    arm.index,
                    joint.name
                );
                checked += 1;
            }
            assert!(checked > 1000, "{checked}");
        }
    }
}

#[test]
fn rotation_slack_gives_a_dead_band_of_0_9_mm_on_reversal() {
    let r = robot();
    let rotation = &r.arm(1).unwrap().joints[1];
    let chain = rotation.actuation;
    let Transmission::TendonSleeve { spool_radius_m, .. } = chain.transmission else {
        panic!()
    };
    let mut play = chain.new_play();
    // Wind the motor forward 2 rad, then back, in small count steps.
    let counts_per_rad = chain.counts_per_motor_rev * chain.gear_ratio / std::f64::consts::TAU;
    let top = (2.0 * counts_per_rad) as i64;
    let mut at_top = 0.0;
    for c in 0..=top {
        at_top = chain.joint_from_counts(c, &mut play);
    }
    let mut reversal_stroke_mm = None;
    for c in (0..top).rev() {
        let q = chain.joint_from_counts(c, &mut play);
        if q < at_top - 1e-12 {
            let stroke = chain.motor_angle_from_counts(top - c) * spool_radius_m;
            reversal_stroke_mm = Some(stroke * 1e3);
            break;
        }
    }
    let dead = reversal_stroke_mm.expect("the joint came back");
    assert!((dead - 0.9).abs() < 0.01, "dead band {dead} mm");
}
