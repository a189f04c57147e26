//! `cannula calibrate` on the twin (the must-hold: held-out combined
//! run under 1 mm per axis), on a plant that is not the twin (logs written by
//! mcap-ros2-support from an independent FK with a known delay, gain and
//! backlash), and on bad inputs.

use std::path::{Path, PathBuf};

use crate::util::{assert_code, cannula, repo, run_py, stderr, stdout, tempdir};

fn record(dir: &Path, protocol: &str, seed: u64) -> PathBuf {
    let out = dir.join(format!("{protocol}-seed{seed}.mcap"));
    let o = cannula(
        dir,
        &[
            "record",
            "--protocol",
            protocol,
            "--seed",
            &seed.to_string(),
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert_code(&o, 0);
    out
}

fn json(o: &std::process::Output) -> serde_json::Value {
    serde_json::from_str(&stdout(o)).unwrap_or_else(|e| panic!("{e}: {}\n{}", stdout(o), stderr(o)))
}

fn param<'a>(j: &'a serde_json::Value, name: &str) -> &'a serde_json::Value {
    j["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == name)
        .unwrap_or_else(|| panic!("no parameter {name}"))
}

/// `errors LOG --format json --by log` with `extra` flags: each row of
/// `kind` (`tip`, `joint`) by axis, as (RMSE, samples).
fn rows_of(dir: &Path, log: &Path, kind: &str, extra: &[&str]) -> std::collections::BTreeMap<String, (f64, u64)> {
    let mut args = vec!["errors", log.to_str().unwrap(), "--format", "json", "--by", "log"];
    args.extend(extra);
    let o = cannula(dir, &args);
    assert_code(&o, 0);
    json(&o)
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["kind"] == kind)
        .map(|r| {
            (
                r["axis"].as_str().unwrap().to_owned(),
                (r["rmse"].as_f64().unwrap(), r["samples"].as_u64().unwrap()),
            )
        })
        .collect()
}

/// Each tip row's RMSE (mm) by axis (`x`, `y`, `z`, `norm`), as [`rows_of`].
fn tip_rmse_mm(dir: &Path, log: &Path, extra: &[&str]) -> std::collections::BTreeMap<String, f64> {
    rows_of(dir, log, "tip", extra)
        .into_iter()
        .map(|(a, (r, _))| (a, r))
        .collect()
}

const SINGLE_JOINT_RUNS: [&str; 8] = [
    "proximal-sweep",
    "distal-sweep",
    "rotation-sweep",
    "insertion-sweep",
    "fk-proximal",
    "fk-distal",
    "fk-rotation",
    "fk-insertion",
];

fn calibrate_json(dir: &Path, train: &[PathBuf], held_out: &Path, out: &Path, extra: &[&str]) -> serde_json::Value {
    let mut args: Vec<&str> = vec!["calibrate"];
    args.extend(extra);
    args.extend(train.iter().map(|p| p.to_str().unwrap()));
    args.extend([
        "--validate",
        held_out.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    let o = cannula(dir, &args);
    assert_code(&o, 0);
    json(&o)
}

/// The twin's runs both twin tests use, recorded once: the eight single-joint
/// runs and `combined` of seed 1, and `combined` of seed 2.
struct TwinRuns {
    _dir: tempfile::TempDir,
    single: Vec<PathBuf>,
    combined1: PathBuf,
    combined2: PathBuf,
}

fn twin_runs() -> &'static TwinRuns {
    static RUNS: std::sync::OnceLock<TwinRuns> = std::sync::OnceLock::new();
    RUNS.get_or_init(|| {
        let d = tempdir();
        TwinRuns {
            single: SINGLE_JOINT_RUNS.iter().map(|p| record(d.path(), p, 1)).collect(),
            combined1: record(d.path(), "combined", 1),
            combined2: record(d.path(), "combined", 2),
            _dir: d,
        }
    })
}

/// The protocol: the eight single-joint runs of seed 1, held-out
/// `combined` of seed 2. The twin's rotation dead band grows with the bend
/// (`rotation_windup_m_per_rad`, docs/twin.md): only a rotation while the arm
/// is bent shows it, and no single-joint run does. The calibration says so,
/// fixes what the runs do excite (Z, the insertion path), and cannot fix the
/// Y that the windup makes.
#[test]
fn calibrating_the_twin_on_single_joint_runs_fixes_what_they_excite_and_says_what_they_do_not() {
    let d = tempdir();
    let runs = twin_runs();
    let (train, held_out) = (&runs.single, &runs.combined2);
    // `play`: the dead band checked below is a single play's width (`auto`
    // picks PI here, whose widest play is twice the dead band it adds up to).
    let j = calibrate_json(
        d.path(),
        train,
        held_out,
        &d.path().join("cal.toml"),
        &["--hysteresis", "play"],
    );
    let not_excited = j["not_excited"].as_array().unwrap();
    assert!(
        not_excited.iter().any(|n| n == "rotation.play_per_bend_rad_per_rad"),
        "{not_excited:?}"
    );
    let v = &j["validate"];
    assert!(
        v["after"]["z_mm"].as_f64().unwrap() < 0.5 * v["before"]["z_mm"].as_f64().unwrap(),
        "{v}"
    );
    assert!(v["after"]["z_mm"].as_f64().unwrap() < 1.0, "{v}");
    // What the fit found for the insertion path, against the twin's own
    // parameters (docs/twin.md): +2.3 % lead-screw gain, a 1.8 mm dead band
    // and 1.5 mm of pull-back per rad of bend.
    let near = |name: &str, want: f64, tol: f64| {
        let got = param(&j, name)["value"].as_f64().unwrap();
        assert!((got - want).abs() <= tol, "{name} = {got}, the twin's {want}");
    };
    near("insertion.gain", 1.023, 0.005);
    near("insertion.play_m", 1.8e-3, 0.2e-3);
    near("insertion.pullback_m_per_rad", 1.5e-3, 0.3e-3);
}

/// The effective delay of the twin's commanded joints (docs/twin.md): its
/// motor loop's time constant 1 / `controller_gain_per_s` = 40 ms, half the
/// 10 ms for which a command is held before the next (the model interpolates
/// between samples), less the 1 ms step the tracker measures after.
const TWIN_DELAY_S: f64 = 0.044;

/// The must-hold: `identify` of seed 1 alone trains, `combined` of
/// seed 2 is held out. The protocol excites every parameter the three-arm
/// tool's arm has (those a home registration takes whole are said so), the
/// held-out run comes under 0.6 mm per axis and 0.9 mm in norm (nominal
/// 3.8 mm), `errors --calibration` says the same, every correlation printed
/// lies in [−1, 1], and the delay is the twin's within 10 ms. Commands
/// compensated for it put the tip where it predicts.
#[test]
fn calibrating_the_twin_on_identify_predicts_a_held_out_combined_run() {
    let d = tempdir();
    let identify = record(d.path(), "identify", 1);
    let held_out = &twin_runs().combined2;
    let cal = d.path().join("cal.toml");
    let j = calibrate_json(d.path(), &[identify], held_out, &cal, &["--hysteresis", "play"]);
    assert_eq!(j["not_excited"], serde_json::json!([]), "{}", j["not_excited"]);
    let absorbed = j["absorbed_by_registration"].as_array().unwrap();
    assert!(absorbed.iter().any(|n| n == "geometry.l_s_m"), "{absorbed:?}");
    let rows = tip_rmse_mm(d.path(), held_out, &["--calibration", cal.to_str().unwrap()]);
    let rmse = |axis: &str| rows[axis];
    for axis in ["x", "y", "z"] {
        assert!(rmse(axis) <= 0.6, "held-out {axis} {} mm", rmse(axis));
    }
    assert!(rmse("norm") <= 0.9, "held-out norm {} mm", rmse("norm"));
    assert!(
        j["validate"]["before"]["norm_mm"].as_f64().unwrap() > 3.0,
        "{}",
        j["validate"]
    );
    for c in j["correlated"].as_array().unwrap() {
        let r = c["correlation"].as_f64().unwrap();
        assert!((-1.0..=1.0).contains(&r), "{c}");
    }
    let delay = j["effective_delay_s"].as_f64().unwrap();
    assert!(
        (delay - TWIN_DELAY_S).abs() <= 0.010,
        "delay {delay} s, the twin's {TWIN_DELAY_S} s"
    );
    // The joint rows compare like with like: the calibrated ones over the
    // same samples as the nominal ones (the commanded joints say which
    // samples show a bend), and nearer the tracked joints.
    let nominal = rows_of(d.path(), held_out, "joint", &[]);
    let calibrated = rows_of(d.path(), held_out, "joint", &["--calibration", cal.to_str().unwrap()]);
    for joint in ["insertion", "rotation", "proximal", "distal"] {
        let ((n, ns), (c, cs)) = (nominal[joint], calibrated[joint]);
        assert_eq!(ns, cs, "{joint}: {ns} nominal samples, {cs} calibrated");
        assert!(c < n, "{joint}: calibrated {c} against nominal {n}");
    }
    // A person's table puts the nominal model's RMSE beside the calibrated
    // one's, with the change: the nominal one as `errors` without the
    // calibration gives it.
    let o = cannula(
        d.path(),
        &[
            "errors",
            held_out.to_str().unwrap(),
            "--calibration",
            cal.to_str().unwrap(),
            "--by",
            "log",
            "--format",
            "markdown",
        ],
    );
    assert_code(&o, 0);
    let text = stdout(&o);
    let line = text
        .lines()
        .find(|l| l.contains("| tip ") && l.contains("| norm "))
        .unwrap_or_else(|| panic!("no norm row in\n{text}"));
    let cells: Vec<&str> = line.split('|').map(str::trim).collect();
    let nominal_norm = tip_rmse_mm(d.path(), held_out, &[])["norm"];
    assert_eq!(cells[8], format!("{nominal_norm:.3}"), "{line}");
    assert_eq!(cells[9], format!("{:.3}", rmse("norm")), "{line}");
    assert_eq!(
        cells[10],
        format!("{:+.0}%", (rmse("norm") / nominal_norm - 1.0) * 100.0),
        "{line}"
    );
    compensation_puts_the_tip_where_the_calibration_predicts(d.path(), &cal, rmse("norm"));
}

/// Records `combined` of seed 2 with commands compensated for `cal` on the
/// default twin and on the twin with an ideal tracker (the same mechanics and
/// commands; its tracked pose is the true tip), against `predicted_mm`, the
/// calibration's residual on the plain run:
/// - the compensated run's nominal comparison (the coil against the nominal
///   tip, as Table I measures) stays under the 1.1 mm;
/// - the true tip comes within 25 % of the prediction (the coil sits 1 mm
///   beside the tip and tilted, and the nominal comparison counts that);
/// - the tracked tip as the calibration places it (`errors --joints desired
///   --calibration`) is a tip error, not the calibrated model of joints that
///   were never commanded.
fn compensation_puts_the_tip_where_the_calibration_predicts(dir: &Path, cal: &Path, predicted_mm: f64) {
    let record_compensated = |name: &str, twin: &[&str]| {
        let out = dir.join(name);
        let mut args = vec!["record", "--protocol", "combined", "--seed", "2"];
        args.extend_from_slice(twin);
        args.extend(["--calibration", cal.to_str().unwrap(), "--out", out.to_str().unwrap()]);
        assert_code(&cannula(dir, &args), 0);
        out
    };
    let ideal = repo().join("fixtures/twin/ideal-tracker.toml");
    let tracked = record_compensated("compensated.mcap", &[]);
    let truth = record_compensated(
        "compensated-ideal-tracker.mcap",
        &["--twin-config", ideal.to_str().unwrap()],
    );
    // The same motion: the same commands, the same encoder counts.
    for topic in ["/cannula/joints/commanded", "/cannula/joints/measured"] {
        let digest = |log: &Path| run_py("joint_digest.py", &[log.to_str().unwrap(), topic]);
        assert_eq!(digest(&tracked), digest(&truth), "{topic}");
    }
    let nominal = tip_rmse_mm(dir, &tracked, &["--joints", "desired"])["norm"];
    assert!(nominal <= 1.1, "compensated {nominal} mm against the desired joints");
    let true_tip = tip_rmse_mm(dir, &truth, &["--joints", "desired"])["norm"];
    assert!(
        true_tip <= 1.25 * predicted_mm,
        "the true tip: {true_tip} mm, the calibration predicts {predicted_mm} mm (the coil {nominal} mm)"
    );
    // The tracked tip as the calibration places it is only as good as the
    // fitted mount (docs/calibration.md); what it must never be again is the
    // calibrated model of the desired joints (3.74 mm here), as if they were
    // the commands.
    let placed = tip_rmse_mm(
        dir,
        &tracked,
        &["--joints", "desired", "--calibration", cal.to_str().unwrap()],
    )["norm"];
    assert!(placed <= 1.1, "the tip as the calibration places it: {placed} mm");
}

/// The two-DoF notched tool on its own `identify`: the held-out run of the
/// next seed comes within 1.5 × the noise floor, the error of the true model
/// (the twin with ideal mechanics and the same tracker: 0.253 mm on seed 2,
/// measured with `fixtures/twin/ideal-mechanics.toml`).
#[test]
fn calibrating_the_two_dof_tool_on_its_identify_reaches_the_noise_floor() {
    const FLOOR_MM: f64 = 0.253;
    let d = tempdir();
    let robot = repo().join("fixtures/robots/two-dof-notched-tool.toml");
    let robot = robot.to_str().unwrap();
    let rec = |seed: &str, extra: &[&str]| {
        let out = d.path().join(format!("id{seed}{}.mcap", extra.len()));
        let mut args = vec!["record", "--protocol", "identify", "--robot", robot, "--seed", seed];
        args.extend(extra);
        args.extend(["--out", out.to_str().unwrap()]);
        assert_code(&cannula(d.path(), &args), 0);
        out
    };
    let (train, held_out) = (rec("1", &[]), rec("2", &[]));
    // The floor itself, measured again: the nominal model of the ideal-mechanics twin.
    let ideal = repo().join("fixtures/twin/ideal-mechanics.toml");
    let floor_log = rec("2", &["--twin-config", ideal.to_str().unwrap()]);
    let floor = tip_rmse_mm(d.path(), &floor_log, &["--robot", robot])["norm"];
    assert!((floor - FLOOR_MM).abs() < 0.01, "floor {floor} mm");
    let cal = d.path().join("cal.toml");
    let j = calibrate_json(
        d.path(),
        &[train],
        &held_out,
        &cal,
        &["--robot", robot, "--hysteresis", "play"],
    );
    let after = j["validate"]["after"]["norm_mm"].as_f64().unwrap();
    assert!(after <= 1.5 * FLOOR_MM, "held-out {after} mm, floor {FLOOR_MM} mm");
    assert!(j["validate"]["before"]["norm_mm"].as_f64().unwrap() > 4.0 * FLOOR_MM);
    assert_eq!(j["not_excited"], serde_json::json!([]), "{}", j["not_excited"]);
}

/// With a combined run of another seed in the training set, the windup is
/// excited: the held-out combined run (seed 2) is then under 1 mm per axis
/// and its norm at most half the nominal model's, `errors --calibration`
/// reports the same, and the replay holds both models.
#[test]
fn calibrating_the_twin_with_a_combined_run_predicts_a_held_out_combined_run() {
    let d = tempdir();
    let runs = twin_runs();
    let held_out = &runs.combined2;
    let mut train = runs.single.clone();
    train.push(runs.combined1.clone());
    let cal = d.path().join("cal.toml");
    // `play`, which `auto` chooses here, to halve the test's time.
    let j = calibrate_json(d.path(), &train, held_out, &cal, &["--hysteresis", "play"]);
    let v = &j["validate"];
    let (before, after) = (&v["before"], &v["after"]);
    for axis in ["x_mm", "y_mm", "z_mm"] {
        assert!(after[axis].as_f64().unwrap() < 1.0, "held-out {axis}: {after}");
    }
    let (nb, na) = (before["norm_mm"].as_f64().unwrap(), after["norm_mm"].as_f64().unwrap());
    assert!(na <= 0.5 * nb, "held-out norm {na} mm against nominal {nb} mm");
    // The same numbers come back from `errors --calibration` on the held-out log.
    let norm = tip_rmse_mm(d.path(), held_out, &["--calibration", cal.to_str().unwrap()])["norm"];
    assert!((norm - na).abs() < 1e-6, "{norm} vs {na}");
    // And the replay holds both models.
    let rrd = d.path().join("combined.rrd");
    let o = cannula(
        d.path(),
        &[
            "replay",
            held_out.to_str().unwrap(),
            "--rrd",
            rrd.to_str().unwrap(),
            "--calibration",
            cal.to_str().unwrap(),
        ],
    );
    assert_code(&o, 0);
    let e: serde_json::Value = serde_json::from_str(&run_py("rrd_entities.py", &[rrd.to_str().unwrap()])).unwrap();
    let entities = e["entities"].as_object().unwrap();
    for name in [
        "/world/tip/model",
        "/world/tip/calibrated",
        "/world/arm1/calibrated_backbone",
        "/plots/error/calibrated",
    ] {
        assert!(entities.contains_key(name), "{name} missing from {:?}", entities.keys());
    }
    // Compensated: the same held-out combined run (seed 2) recorded with the
    // commands pre-compensated for this calibration is nearer the desired
    // trajectory (nominal model of the desired joints) than the plain run is
    // to its commands.
    let compensated = d.path().join("compensated.mcap");
    let o = cannula(
        d.path(),
        &[
            "record",
            "--protocol",
            "combined",
            "--seed",
            "2",
            "--calibration",
            cal.to_str().unwrap(),
            "--out",
            compensated.to_str().unwrap(),
        ],
    );
    assert_code(&o, 0);
    let tip_norm = |log: &Path, joints: &str| tip_rmse_mm(d.path(), log, &["--joints", joints])["norm"];
    let plain = tip_norm(held_out, "commanded");
    let with = tip_norm(&compensated, "desired");
    assert!(with < 0.8 * plain, "compensated {with} mm against plain {plain} mm");
    // `ik --calibration`: commands whose effective joints (through the
    // calibrated model, from rest) put the calibrated tip on the target.
    let o = cannula(
        d.path(),
        &[
            "ik",
            "--arm",
            "1",
            "--x-mm",
            "3",
            "--y-mm",
            "1",
            "--z-mm",
            "360",
            "--calibration",
            cal.to_str().unwrap(),
            "--json",
        ],
    );
    assert_code(&o, 0);
    let v = json(&o);
    let si = |m: &serde_json::Value| -> Vec<f64> {
        ["insertion_mm", "rotation_deg", "proximal_deg", "distal_deg"]
            .iter()
            .map(|k| {
                let x = m[*k].as_f64().unwrap();
                if k.ends_with("_mm") { x * 1e-3 } else { x.to_radians() }
            })
            .collect()
    };
    let (commands, effective) = (si(&v["joints"]), si(&v["effective_joints"]));
    let text = std::fs::read_to_string(&cal).unwrap();
    let model = cannula_model::calibration::Calibration::from_toml_str(&text, "cal.toml")
        .unwrap()
        .model_for(&cannula_model::Robot::three_arm_tool(), 1, "cal.toml")
        .unwrap();
    let through = model.effective_joints(&[commands]);
    for (a, b) in through.iter().zip(&effective) {
        assert!((a - b).abs() < 1e-9, "{through:?} vs {effective:?}");
    }
    let tip = model.arm.kinematics().tip_pose(&effective).translation.vector * 1e3;
    assert!((tip - nalgebra::Vector3::new(3.0, 1.0, 360.0)).norm() < 1e-6, "{tip}");
    // The plain run has no desired joints to give.
    let o = cannula(d.path(), &["errors", held_out.to_str().unwrap(), "--joints", "desired"]);
    assert_code(&o, 1);
    assert!(stderr(&o).contains("/cannula/joints/desired"), "{}", stderr(&o));
}

/// The plant that is not the twin (`calibration_plant.py`, with `plant`'s
/// flags), calibrated on its training motion and checked on the held-out one
/// with `--fit lag,static,hysteresis --hysteresis play` and `extra`: the
/// plant's truth and `calibrate --json`'s answer.
fn calibrate_plant(d: &Path, plant: &[&str], extra: &[&str]) -> (serde_json::Value, serde_json::Value) {
    let mut py = vec![d.to_str().unwrap()];
    py.extend(plant);
    run_py("calibration_plant.py", &py);
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("truth.json")).unwrap()).unwrap();
    let cal = d.join("cal.toml");
    let mut args = vec![
        "calibrate",
        "train.mcap",
        "--validate",
        "heldout.mcap",
        "--out",
        cal.to_str().unwrap(),
        "--json",
        "--joints-topic",
        "/robot/joint_states",
        "--tip-topic",
        "/em/tip",
        "--arm",
        "1",
        "--fit",
        "lag,static,hysteresis",
        "--hysteresis",
        "play",
    ];
    args.extend(extra);
    for n in [
        "insertion=arm1_insertion_joint",
        "rotation=arm1_rotation_joint",
        "proximal=arm1_proximal_joint",
        "distal=arm1_distal_joint",
    ] {
        args.extend(["--joint-name", n]);
    }
    let o = cannula(d, &args);
    assert_code(&o, 0);
    (truth, json(&o))
}

#[test]
fn calibrating_a_plant_that_is_not_the_twin_finds_its_delay_gain_and_backlash() {
    let d = tempdir();
    let (truth, j) = calibrate_plant(d.path(), &[], &[]);
    let delay = truth["delay_s"].as_f64().unwrap();
    let lag = j["effective_delay_s"].as_f64().unwrap();
    assert!((lag - delay).abs() < 0.005, "delay {lag} s, truth {delay} s");
    for joint in ["proximal", "distal"] {
        let gain = param(&j, &format!("{joint}.gain"))["value"].as_f64().unwrap();
        let want = truth["gain"][joint].as_f64().unwrap();
        assert!((gain / want - 1.0).abs() < 0.01, "{joint} gain {gain}, truth {want}");
        let play = param(&j, &format!("{joint}.play_rad"))["value"].as_f64().unwrap();
        let want = truth["play_rad"][joint].as_f64().unwrap();
        // The fitted play is applied after the gain, as the plant's is.
        assert!(
            (play / want - 1.0).abs() < 0.15,
            "{joint} play {play} rad, truth {want}"
        );
    }
    let floor = truth["heldout_floor_norm_mm"].as_f64().unwrap();
    let held_out = j["validate"]["after"]["norm_mm"].as_f64().unwrap();
    assert!(
        held_out <= 1.25 * floor,
        "held-out {held_out} mm, noise floor {floor} mm"
    );
    // Nominal is far from it: the check is not trivial.
    assert!(j["validate"]["before"]["norm_mm"].as_f64().unwrap() > 5.0 * floor);
}

/// A position-only tracker logged as a PoseStamped (orientation always the
/// identity), written by mcap-ros2-support: with default flags the fit sees
/// that the orientation says nothing, fits positions only, says so, and
/// reaches the noise floor and the plant's delay. Registered rigidly: home
/// registration takes its rotation from the tracked orientation.
#[test]
fn a_tracker_without_orientation_is_fitted_on_positions_and_says_so() {
    let d = tempdir();
    let (truth, j) = calibrate_plant(d.path(), &["--identity-orientation"], &["--align", "rigid"]);
    assert_eq!(truth["identity_orientation"], true);
    assert_eq!(j["orientation_fitted"], false, "{j}");
    let notes = j["notes"].to_string();
    assert!(
        notes.contains("orientation stays within") && notes.contains("positions only"),
        "{notes}"
    );
    let delay = truth["delay_s"].as_f64().unwrap();
    let lag = j["effective_delay_s"].as_f64().unwrap();
    assert!((lag - delay).abs() <= 0.005, "delay {lag} s, truth {delay} s");
    let floor = truth["heldout_rigid_floor_norm_mm"].as_f64().unwrap();
    let held_out = j["validate"]["after"]["norm_mm"].as_f64().unwrap();
    assert!(
        held_out <= 1.25 * floor,
        "held-out {held_out} mm, noise floor {floor} mm"
    );
}

#[test]
fn calibrate_refuses_bad_inputs_clearly() {
    let d = tempdir();
    let fk = record(d.path(), "fk-distal", 1);
    let cal = d.path().join("cal.toml");
    // --out over an existing file without --force.
    std::fs::write(&cal, "keep me").unwrap();
    let o = cannula(
        d.path(),
        &["calibrate", fk.to_str().unwrap(), "--out", cal.to_str().unwrap()],
    );
    assert_code(&o, 1);
    assert!(stderr(&o).contains("exists; give --force"), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(&cal).unwrap(), "keep me");
    // A malformed calibration file.
    let o = cannula(
        d.path(),
        &["errors", fk.to_str().unwrap(), "--calibration", cal.to_str().unwrap()],
    );
    assert_code(&o, 1);
    assert!(stderr(&o).contains("not a calibration file"), "{}", stderr(&o));
    // A log without motion: a protocol that holds still.
    let still = d.path().join("still.toml");
    std::fs::write(
        &still,
        "name = \"still\"\narm = 1\n[joints]\nproximal_deg = [[0, 0], [20, 0]]\n",
    )
    .unwrap();
    let still_log = d.path().join("still.mcap");
    let o = cannula(
        d.path(),
        &[
            "record",
            "--protocol",
            still.to_str().unwrap(),
            "--out",
            still_log.to_str().unwrap(),
        ],
    );
    assert_code(&o, 0);
    let o = cannula(
        d.path(),
        &["calibrate", still_log.to_str().unwrap(), "--out", "c2.toml"],
    );
    assert_code(&o, 1);
    assert!(stderr(&o).contains("no motion"), "{}", stderr(&o));
    assert!(!d.path().join("c2.toml").exists());
    // A log too short to calibrate on.
    let short = d.path().join("short.toml");
    std::fs::write(
        &short,
        "name = \"short\"\narm = 1\n[joints]\ndistal_deg = [[0, 0], [0.5, 0], [1.5, 10]]\n",
    )
    .unwrap();
    let short_log = d.path().join("short.mcap");
    let o = cannula(
        d.path(),
        &[
            "record",
            "--protocol",
            short.to_str().unwrap(),
            "--out",
            short_log.to_str().unwrap(),
        ],
    );
    assert_code(&o, 0);
    let o = cannula(
        d.path(),
        &["calibrate", short_log.to_str().unwrap(), "--out", "c3.toml"],
    );
    assert_code(&o, 1);
    assert!(stderr(&o).contains("too short"), "{}", stderr(&o));
    // A joint with no excitation: fk-distal never moves the insertion, so its
    // gain is left nominal and said so.
    let o = cannula(
        d.path(),
        &["calibrate", fk.to_str().unwrap(), "--out", "c4.toml", "--json"],
    );
    assert_code(&o, 0);
    let j = json(&o);
    let ins = param(&j, "insertion.gain");
    assert_eq!(ins["status"], "not excited", "{ins}");
    assert_eq!(ins["value"].as_f64().unwrap(), 1.0);
    assert!(
        j["not_excited"]
            .as_array()
            .unwrap()
            .iter()
            .any(|n| n == "insertion.gain")
    );
    // A calibration for another arm (and another robot) is refused, naming both.
    let c4 = d.path().join("c4.toml");
    let o = cannula(
        d.path(),
        &[
            "errors",
            fk.to_str().unwrap(),
            "--calibration",
            c4.to_str().unwrap(),
            "--arm",
            "2",
        ],
    );
    assert_code(&o, 1);
    assert!(
        stderr(&o).contains("is for robot `three-arm-tool` arm 1, but the log is robot `three-arm-tool` arm 2"),
        "{}",
        stderr(&o)
    );
    let other = std::fs::read_to_string(c4)
        .unwrap()
        .replace("robot = \"three-arm-tool\"", "robot = \"two-dof\"");
    std::fs::write(d.path().join("other.toml"), other).unwrap();
    let o = cannula(
        d.path(),
        &["errors", fk.to_str().unwrap(), "--calibration", "other.toml"],
    );
    assert_code(&o, 1);
    assert!(
        stderr(&o).contains("is for robot `two-dof` arm 1, but the log is robot `three-arm-tool` arm 1"),
        "{}",
        stderr(&o)
    );
}

/// At nominal values the calibrated model is the nominal one: `errors` with
/// a calibration whose every parameter is nominal gives the nominal table.
#[test]
fn a_nominal_calibration_gives_the_nominal_tables() {
    use cannula_analyzer::{Align, ReadOptions, analyze, analyze_with, read_log};
    use cannula_model::calibration::{CalibratedArm, HysteresisModel, parameters};
    for log in &twin_runs().single[4..6] {
        let data = read_log(log, &ReadOptions::default()).unwrap();
        let arm = &data.robot.arms[data.arm - 1];
        for model in [HysteresisModel::None, HysteresisModel::Play, HysteresisModel::Pi] {
            let specs = parameters(&data.robot, arm, model);
            let values: Vec<f64> = specs.iter().map(|s| s.nominal).collect();
            let cal = CalibratedArm::new(&data.robot, data.arm, model, &specs, &values);
            let a = analyze(&data, Align::Home).unwrap();
            let b = analyze_with(&data, Align::Home, Some(&cal)).unwrap();
            assert_eq!(a.rows.len(), b.rows.len());
            for (x, y) in a.rows.iter().zip(&b.rows) {
                assert_eq!((&x.segment, &x.kind, &x.axis), (&y.segment, &y.kind, &y.axis));
                assert!((x.rmse - y.rmse).abs() < 1e-9, "{x:?} vs {y:?}");
            }
        }
    }
}
