//! `fk` and `workspace` as scripts use them.

use crate::util::*;

#[test]
fn fk_json_matches_design_reference() {
    let d = tempdir();
    let o = cannula(
        d.path(),
        &[
            "fk",
            "--arm",
            "1",
            "--insertion-mm",
            "10",
            "--rotation-deg",
            "90",
            "--proximal-deg",
            "8",
            "--distal-deg",
            "50",
            "--json",
        ],
    );
    assert_code(&o, 0);
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["arm"], 1);
    let p: Vec<f64> = v["position_mm"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    for (got, want) in p.iter().zip([2.4067, 4.1686, 362.3071]) {
        assert!((got - want).abs() < 1e-4, "{got} vs {want}");
    }
    // Third column of the rotation is the tip z axis.
    let r = &v["rotation"];
    for (i, want) in [0.3346, 0.5795, 0.7431].iter().enumerate() {
        assert!((r[i][2].as_f64().unwrap() - want).abs() < 1e-4);
    }
}

#[test]
fn fk_refuses_out_of_range_and_unknown() {
    let d = tempdir();
    let o = cannula(d.path(), &["fk", "--arm", "1", "--proximal-deg", "45"]);
    assert_code(&o, 1);
    assert!(
        stderr(&o).contains("arm 1 proximal = 45° is outside its limits 0° .. 30°"),
        "{}",
        stderr(&o)
    );
    // --clamp takes the joint to its limit, and the tip is the limit's.
    let fk = |args: &[&str]| -> serde_json::Value {
        let mut all = vec!["fk", "--arm", "1", "--json"];
        all.extend(args);
        let o = cannula(d.path(), &all);
        assert_code(&o, 0);
        serde_json::from_str(&stdout(&o)).unwrap()
    };
    let o = cannula(
        d.path(),
        &["fk", "--arm", "1", "--json", "--proximal-deg", "45", "--clamp"],
    );
    assert!(
        stderr(&o).contains("arm 1 proximal = 45.000 deg clamped to its limit, 30.000 deg"),
        "the clamp is said: {}",
        stderr(&o)
    );
    let clamped = fk(&["--proximal-deg", "45", "--clamp"]);
    let at_limit = fk(&["--proximal-deg", "30"]);
    assert!(
        (clamped["joints"]["proximal_deg"].as_f64().unwrap() - 30.0).abs() < 1e-9,
        "{}",
        clamped["joints"]
    );
    for k in 0..3 {
        let (a, b) = (&clamped["position_mm"][k], &at_limit["position_mm"][k]);
        assert!(
            (a.as_f64().unwrap() - b.as_f64().unwrap()).abs() < 1e-9,
            "{a} against {b}"
        );
    }
    assert_ne!(
        clamped["position_mm"],
        fk(&[])["position_mm"],
        "the clamped tip is not home"
    );
    let o = cannula(d.path(), &["fk", "--arm", "4"]);
    assert_code(&o, 1);
    assert!(stderr(&o).contains("arm 4 does not exist"), "{}", stderr(&o));
    let o = cannula(d.path(), &["fk", "--arm", "1", "--joint", "elbow=3"]);
    assert_code(&o, 1);
    assert!(stderr(&o).contains("no joint named `elbow`"));
    let o = cannula(d.path(), &["fk"]);
    assert_code(&o, 2);
}

#[test]
fn bad_robot_file_names_key_and_line() {
    let d = tempdir();
    let text = std::fs::read_to_string(repo().join("fixtures/robots/three-arm-tool.toml")).unwrap();
    let bad = d.path().join("bad.toml");
    std::fs::write(&bad, text.replacen("arm_count = 3", "arm_count = 2", 1)).unwrap();
    let o = cannula(d.path(), &["fk", "--arm", "1", "--robot", bad.to_str().unwrap()]);
    assert_code(&o, 1);
    let line = text[..text.find("arm_count").unwrap()].matches('\n').count() + 1;
    assert!(
        stderr(&o).contains(&format!("bad.toml:{line}:")) && stderr(&o).contains("tool.arm_count"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn other_labs_tool_loads_without_code_changes() {
    let d = tempdir();
    let robot = repo().join("fixtures/robots/two-dof-notched-tool.toml");
    let o = cannula(
        d.path(),
        &[
            "fk",
            "--arm",
            "1",
            "--robot",
            robot.to_str().unwrap(),
            "--joint",
            "bend=90",
            "--insertion-mm",
            "0",
            "--json",
        ],
    );
    assert_code(&o, 0);
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    // Quarter circle of 12 mm plus a 5 mm tip, on the tool axis: x = r + 5, z = 120 + r.
    let r = 12.0 / std::f64::consts::FRAC_PI_2;
    assert!((v["position_mm"][0].as_f64().unwrap() - (r + 5.0)).abs() < 1e-9);
    assert!((v["position_mm"][2].as_f64().unwrap() - (120.0 + r)).abs() < 1e-9);
    let o = cannula(d.path(), &["workspace", "--robot", robot.to_str().unwrap(), "--json"]);
    assert_code(&o, 0);
}

#[test]
fn workspace_json_extents() {
    let d = tempdir();
    let o = cannula(d.path(), &["workspace", "--json"]);
    assert_code(&o, 0);
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    for (i, want) in [34.88, 35.41, 54.02].iter().enumerate() {
        assert!((v["extents_mm"][i].as_f64().unwrap() - want).abs() < 0.05);
    }
    assert_eq!(v["arms"].as_array().unwrap().len(), 3);
}

/// A reader that closes the pipe early (`| head`) ends the output quietly.
#[test]
fn a_closed_pipe_is_not_a_panic() {
    use std::process::{Command, Stdio};
    for args in [vec!["protocols"], vec!["workspace", "--json"]] {
        let mut child = Command::new(crate::util::bin())
            .args(&args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        drop(child.stdout.take());
        let o = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert_eq!(o.status.code(), Some(0), "{args:?}: {err}");
    }
}

#[test]
fn ik_solutions_reach_the_targets_of_an_independent_arc_model() {
    let d = tempdir();
    let targets: Vec<serde_json::Value> = serde_json::from_str(&run_py("ik_arcs.py", &["targets", "40", "9"])).unwrap();
    let mut solved = Vec::new();
    for t in &targets {
        let p: Vec<String> = t["target_mm"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| format!("{}", v.as_f64().unwrap()))
            .collect();
        let arm = t["arm"].to_string();
        let o = cannula(
            d.path(),
            &[
                "ik", "--arm", &arm, "--x-mm", &p[0], "--y-mm", &p[1], "--z-mm", &p[2], "--json",
            ],
        );
        assert_code(&o, 0);
        let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
        assert!(v["residual_mm"].as_f64().unwrap() <= 1e-6, "{v}");
        solved.push(serde_json::json!({"arm": t["arm"], "target_mm": t["target_mm"], "joints": v["joints"]}));
    }
    let file = d.path().join("solved.json");
    std::fs::write(&file, serde_json::to_string(&solved).unwrap()).unwrap();
    let checked: Vec<serde_json::Value> =
        serde_json::from_str(&run_py("ik_arcs.py", &["check", file.to_str().unwrap()])).unwrap();
    for (c, s) in checked.iter().zip(&solved) {
        assert_eq!(c["within_limits"], true, "{s}");
        let miss = c["distance_mm"].as_f64().unwrap();
        assert!(
            miss <= 1e-6,
            "the arc model puts the tip {miss} mm from the target: {s}"
        );
    }
}

#[test]
fn ik_refuses_bad_inputs_and_says_how_far_out_of_reach() {
    let d = tempdir();
    let ik = |extra: &[&str]| {
        let mut args = vec!["ik", "--arm", "1", "--x-mm", "1.15", "--y-mm", "1.99"];
        args.extend_from_slice(extra);
        cannula(d.path(), &args)
    };
    let o = ik(&["--z-mm", "NaN"]);
    assert_code(&o, 1);
    assert!(stderr(&o).contains("not a finite point"), "{}", stderr(&o));
    let o = cannula(
        d.path(),
        &["ik", "--arm", "9", "--x-mm", "0", "--y-mm", "0", "--z-mm", "360"],
    );
    assert_code(&o, 1);
    assert!(stderr(&o).contains('9'), "{}", stderr(&o));
    let o = ik(&["--z-mm", "360", "--from", "0,0,99,0"]);
    assert_code(&o, 1);
    assert!(
        stderr(&o).contains("--from") && stderr(&o).contains("proximal"),
        "{}",
        stderr(&o)
    );
    let o = ik(&["--z-mm", "360", "--from", "0,0"]);
    assert_code(&o, 1);
    assert!(stderr(&o).contains("4 joints"), "{}", stderr(&o));
    // Half a metre above the arm: out of reach, exit 3, with the nearest point.
    let o = ik(&["--z-mm", "900", "--json"]);
    assert_code(&o, 3);
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["reached"], false);
    let z = v["position_mm"][2].as_f64().unwrap();
    assert!((z - 393.8).abs() < 0.05, "nearest is full insertion, straight: z {z}");
    assert!(
        stderr(&o).contains("out of reach") && stderr(&o).contains("mm from it"),
        "{}",
        stderr(&o)
    );
    assert!(!stderr(&o).contains("panicked"));
}

#[test]
fn a_tip_space_protocol_records_joints_that_put_the_tip_on_its_waypoints() {
    let d = tempdir();
    let protocol = repo().join("fixtures/protocols/tip-square.toml");
    let log = d.path().join("tip.mcap");
    let o = cannula(
        d.path(),
        &[
            "record",
            "--protocol",
            protocol.to_str().unwrap(),
            "--start-time",
            "1767225600",
            "--out",
            log.to_str().unwrap(),
        ],
    );
    assert_code(&o, 0);
    // The commanded joints, read with mcap-ros2-support, through the arc model.
    let v: Vec<serde_json::Value> = serde_json::from_str(&run_py(
        "tip_protocol_check.py",
        &[protocol.to_str().unwrap(), log.to_str().unwrap()],
    ))
    .unwrap();
    assert_eq!(v.len(), 9);
    for w in &v {
        let t = w["t_s"].as_f64().unwrap();
        assert_eq!(w["at_ns"].as_i64().unwrap(), (t * 1e9) as i64, "{w}");
        let miss = w["distance_mm"].as_f64().unwrap();
        // Home, typed to 3 decimals, is kept as home (0.14 µm off); the
        // corners are solved to the solver's tolerance.
        let allowed = if t > 10.0 && t < 80.0 { 1e-6 } else { 1e-3 };
        assert!(miss <= allowed, "waypoint at {t} s: the tip is {miss} mm off");
    }
    // A waypoint out of reach is refused with its time and line; nothing is written.
    let far = d.path().join("far.toml");
    std::fs::write(
        &far,
        "tip_mm = [\n  [0, 1.15, 1.992, 353.8],\n  [5, 1.15, 1.992, 500],\n]\n",
    )
    .unwrap();
    let out = d.path().join("far.mcap");
    let o = cannula(
        d.path(),
        &[
            "record",
            "--protocol",
            far.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert_code(&o, 1);
    let e = stderr(&o);
    assert!(
        e.contains("far.toml:3:3: tip_mm: the waypoint at 5 s") && e.contains("out of reach"),
        "{e}"
    );
    assert!(!out.exists());
}
