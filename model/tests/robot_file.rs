//! Robot files: the shipped ones load; each kind of bad file is refused with
//! the key and the line it is on.

// Test and bench helpers panic on purpose: a failed step is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use cannula_model::{DEFAULT_ROBOT_TOML, ModelError, Robot, RobotFileError};

/// 1-based line of the first occurrence of `needle`, found by plain text search.
fn line_of(text: &str, needle: &str) -> usize {
    let at = text.find(needle).unwrap_or_else(|| panic!("{needle:?} not in text"));
    text[..at].matches('\n').count() + 1
}

fn load_modified(from: &str, to: &str) -> (String, RobotFileError) {
    assert!(DEFAULT_ROBOT_TOML.contains(from), "fixture lacks {from:?}");
    let text = DEFAULT_ROBOT_TOML.replacen(from, to, 1);
    let err = Robot::from_toml_str(&text, "bad.toml").expect_err("must be refused");
    (text, err)
}

#[test]
fn shipped_robots_load() {
    let robot = Robot::three_arm_tool();
    assert_eq!(robot.arms.len(), 3);
    for arm in &robot.arms {
        assert_eq!(arm.joint_names(), ["insertion", "rotation", "proximal", "distal"]);
    }
    let two = Robot::from_toml_str(
        include_str!("../../fixtures/robots/two-dof-notched-tool.toml"),
        "two-dof",
    )
    .unwrap();
    assert_eq!(two.arms[0].joints.len(), 2);
}

#[test]
fn unknown_key_is_named_with_its_line() {
    let (text, err) = load_modified("w0_mm = 2.3", "w0_mm = 2.3\ncolour = \"red\"");
    assert_eq!(err.key, "colour");
    assert_eq!(err.line, line_of(&text, "colour"));
    assert!(err.to_string().starts_with(&format!("bad.toml:{}:", err.line)), "{err}");
    assert!(err.message.contains("unknown field"), "{err}");
}

#[test]
fn unknown_key_in_a_segment_is_named() {
    let (text, err) = load_modified(
        "{ kind = \"straight\", length_mm = 8.8 }",
        "{ kind = \"straight\", length_mm = 8.8, lenght_mm = 1 }",
    );
    assert_eq!(err.key, "lenght_mm");
    assert_eq!(err.line, line_of(&text, "lenght_mm"));
}

#[test]
fn key_of_another_kind_is_refused() {
    let (text, err) = load_modified(
        "{ kind = \"straight\", length_mm = 8.8 }",
        "{ kind = \"straight\", length_mm = 8.8, max_deg = 3.0 }",
    );
    assert_eq!(err.key, "arm[1].segments[3].max_deg");
    assert_eq!(err.line, line_of(&text, "max_deg = 3.0"));
}

#[test]
fn negative_length_is_refused() {
    let (text, err) = load_modified("l_s_mm = 330.0", "l_s_mm = -330.0");
    assert_eq!(err.key, "tool.l_s_mm");
    assert_eq!(err.line, line_of(&text, "l_s_mm"));
    assert!(err.message.contains("positive"), "{err}");
}

#[test]
fn zero_segment_length_is_refused() {
    let (text, err) = load_modified(
        "{ kind = \"straight\", length_mm = 8.8 }",
        "{ kind = \"straight\", length_mm = 0.0 }",
    );
    assert_eq!(err.key, "arm[1].segments[3].length_mm");
    assert_eq!(err.line, line_of(&text, "length_mm = 0.0"));
    assert!(err.message.contains("got 0"), "{err}");
}

#[test]
fn arm_count_must_match_n() {
    let (text, err) = load_modified("arm_count = 3", "arm_count = 2");
    assert_eq!(err.key, "tool.arm_count");
    assert_eq!(err.line, line_of(&text, "arm_count = 2"));
    assert!(err.message.contains("3 `[[arm]]` tables"), "{err}");
}

#[test]
fn minimum_above_maximum_is_refused() {
    let (text, err) = load_modified("min_mm = 0.0, max_mm = 40.0", "min_mm = 50.0, max_mm = 40.0");
    assert_eq!(err.key, "arm[1].segments[0].min_mm");
    assert_eq!(err.line, line_of(&text, "min_mm = 50.0"));
    assert!(err.message.contains("exceeds maximum"), "{err}");
}

#[test]
fn bend_beyond_the_notch_hard_stop_is_refused() {
    let (_, err) = load_modified("min_deg = -75.0, max_deg = 75.0", "min_deg = -75.0, max_deg = 175.0");
    assert!(
        err.key.ends_with("max_deg") && err.message.contains("hard stop"),
        "{err}"
    );
}

#[test]
fn syntax_errors_give_a_line() {
    let err = Robot::from_toml_str("[tool\narm_count = 1", "x.toml").unwrap_err();
    assert_eq!(err.line, 1);
    let err = Robot::from_toml_str("name = \"x\"\n", "x.toml").unwrap_err();
    assert!(err.message.contains("tool"), "{err}");
}

#[test]
fn missing_file_is_an_error_not_a_panic() {
    let err = Robot::from_file(std::path::Path::new("/nonexistent/robot.toml")).unwrap_err();
    assert!(matches!(err, ModelError::Io { .. }), "{err}");
}

#[test]
fn out_of_range_joint_names_joint_value_and_limit() {
    let robot = Robot::three_arm_tool();
    let arm = robot.arm(1).unwrap();
    let err = arm.check_limits(&[0.0, 0.0, 45f64.to_radians(), 0.0]).unwrap_err();
    assert_eq!(err.to_string(), "arm 1 proximal = 45° is outside its limits 0° .. 30°");
    let err = arm.check_limits(&[0.05, 0.0, 0.0, 0.0]).unwrap_err();
    assert_eq!(
        err.to_string(),
        "arm 1 insertion = 50 mm is outside its limits 0 mm .. 40 mm"
    );
    assert!(matches!(robot.arm(4), Err(ModelError::NoSuchArm { arm: 4, count: 3 })));
}

/// A bend without its gearmotor ratio was silently given the distal 379.17:1,
/// 2.6× off for a proximal section (986.41:1): it is refused with its line.
#[test]
fn bend_without_gear_ratio_is_refused_with_its_line() {
    let (text, err) = load_modified(
        "actuation = { gear_ratio = 986.41, counts_per_motor_rev = 12, spool_radius_mm = 2.0 }",
        "actuation = { counts_per_motor_rev = 12, spool_radius_mm = 2.0 }",
    );
    assert_eq!(err.key, "arm[1].segments[2].actuation.gear_ratio", "{err}");
    assert_eq!(err.line, line_of(&text, "joint = \"proximal\""));
    assert!(err.message.contains("gear_ratio"), "{err}");
    // No actuation table at all is refused the same way.
    let text = DEFAULT_ROBOT_TOML.replacen(
        ", actuation = { gear_ratio = 986.41, counts_per_motor_rev = 12, spool_radius_mm = 2.0 }",
        "",
        1,
    );
    let err = Robot::from_toml_str(&text, "bad.toml").expect_err("must be refused");
    assert!(err.key.ends_with("actuation.gear_ratio"), "{err}");
}

#[test]
fn maximum_speeds_load_in_si_and_bad_ones_are_named() {
    let robot = Robot::three_arm_tool();
    let speeds: Vec<f64> = robot.arms[0].joints.iter().map(|j| j.max_speed.unwrap()).collect();
    let want = [4.0e-3, 240f64.to_radians(), 30f64.to_radians(), 90f64.to_radians()];
    for (got, want) in speeds.iter().zip(want) {
        assert!((got - want).abs() < 1e-12, "{speeds:?}");
    }
    // SI keys are taken as they are.
    let text = DEFAULT_ROBOT_TOML.replacen("max_speed_mm_s = 4.0", "max_speed_m_s = 0.002", 1);
    let r = Robot::from_toml_str(&text, "si.toml").unwrap();
    assert_eq!(r.arms[0].joints[0].max_speed, Some(0.002));
    // Without one, the joint has none.
    let text = DEFAULT_ROBOT_TOML.replacen("max_speed_deg_s = 240.0, ", "", 1);
    assert_eq!(
        Robot::from_toml_str(&text, "none.toml").unwrap().arms[0].joints[1].max_speed,
        None
    );
    let (text, err) = load_modified("max_speed_mm_s = 4.0", "max_speed_mm_s = -4.0");
    assert_eq!(err.key, "arm[1].segments[0].max_speed_mm_s");
    assert_eq!(err.line, line_of(&text, "-4.0"));
    let (_, err) = load_modified("max_speed_mm_s = 4.0", "max_speed_mm_s = 4.0, max_speed_m_s = 0.004");
    assert!(err.message.contains("not both"), "{err}");
    // A rotation's speed is an angle's.
    let (_, err) = load_modified("max_speed_deg_s = 240.0", "max_speed_mm_s = 240.0");
    assert_eq!(err.key, "arm[1].segments[1].max_speed_mm_s");
}
