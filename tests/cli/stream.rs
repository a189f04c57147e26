//! The flat-memory error tables (two streamed passes, running sums) against
//! the in-memory analysis of the same log: the same rows, every number.

use cannula_analyzer::{Align, ErrorRow, JointSource, ReadOptions, analyze, analyze_with, read_log, rrd, stream};
use cannula_model::calibration::Calibration;

use crate::util::{repo, run_py, shared_log};

/// Relative agreement (both paths sum in the same order, so this is tight).
fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * a.abs().max(b.abs()).max(1e-6)
}

/// The hand-edited calibration of `fixtures/calibrations/` whose every part acts.
fn fixture_calibration() -> Calibration {
    let path = repo().join("fixtures/calibrations/three-arm-tool-identify.toml");
    Calibration::from_toml_str(&std::fs::read_to_string(&path).unwrap(), "cal").unwrap()
}

/// Both replays read back with the Rerun SDK (rows per entity, and each
/// scalar entity's sum), asserted to have the same rows per entity: the rows
/// that change what the viewer draws (`rrd_rows.py --plotted`; a replay in
/// windows keeps a few more, on a joint at rest, at its windows' edges).
fn same_rows(
    whole: &std::path::Path,
    streamed: &std::path::Path,
    what: &str,
) -> (serde_json::Value, serde_json::Value) {
    let read = |p: &std::path::Path| -> serde_json::Value {
        serde_json::from_str(&run_py("rrd_rows.py", &[p.to_str().unwrap(), "--sums", "--plotted"])).unwrap()
    };
    let (w, s) = (read(whole), read(streamed));
    let (wr, sr) = (w["rows"].as_object().unwrap(), s["rows"].as_object().unwrap());
    let differ: Vec<String> = wr
        .keys()
        .chain(sr.keys())
        .filter(|k| wr.get(*k) != sr.get(*k))
        .map(|k| format!("{k}: {:?} whole, {:?} streamed", wr.get(k), sr.get(k)))
        .collect();
    assert!(differ.is_empty(), "{what}: {differ:?}");
    (w, s)
}

fn assert_rows_equal(streamed: &[ErrorRow], whole: &[ErrorRow], what: &str) {
    assert_eq!(streamed.len(), whole.len(), "{what}");
    for (s, w) in streamed.iter().zip(whole) {
        let what = format!("{what} {} {} {}", w.segment, w.kind, w.axis);
        assert_eq!(
            (&s.segment, &s.kind, &s.axis, s.samples),
            (&w.segment, &w.kind, &w.axis, w.samples),
            "{what}"
        );
        let tol = 1e-9;
        assert!(
            close(s.rmse, w.rmse, tol) && close(s.mae, w.mae, tol) && close(s.max, w.max, tol),
            "{what}: {s:?} vs {w:?}"
        );
    }
}

/// The streamed rows of three logs × two joint sources × four alignments
/// against the in-memory ones, with the nominal model or `calibration`.
fn streamed_rows_equal_in_memory(calibration: Option<&Calibration>) {
    for protocol in ["combined", "fk-distal", "rotation-sweep"] {
        let log = shared_log(protocol);
        for joints in [JointSource::Commanded, JointSource::Measured] {
            for align in [Align::Home, Align::Rigid, Align::Tf, Align::None] {
                let options = ReadOptions {
                    joints,
                    ..Default::default()
                };
                let data = read_log(&log, &options).unwrap();
                let model = calibration.map(|c| c.model_for(&data.robot, data.arm, "cal").unwrap());
                let whole = analyze_with(&data, align, model.as_ref()).unwrap();
                let (_, rows) = stream::error_rows(&log, &options, align, model.as_ref())
                    .unwrap()
                    .expect("sorted stamps");
                let what = format!("{protocol} {joints:?} {align:?} calibrated {}", model.is_some());
                assert_rows_equal(&rows, &whole.rows, &what);
            }
        }
    }
}

/// The tables read a log without its log times (`session::rows_of`): every
/// stamp, joint and pose of a full read, no log times, and the same rows.
#[test]
fn the_tables_read_every_sample_without_the_log_times() {
    let log = shared_log("combined");
    let full = read_log(&log, &ReadOptions::default()).unwrap();
    let lean = ReadOptions {
        skip_log_times: true,
        ..Default::default()
    };
    let lean = read_log(&log, &lean).unwrap();
    assert_eq!(full.joint_log_t_ns.len(), full.joint_t_ns.len());
    assert_eq!(full.tip_log_t_ns.len(), full.tip_t_ns.len());
    assert!(lean.joint_log_t_ns.is_empty() && lean.tip_log_t_ns.is_empty());
    assert_eq!(lean.joint_t_ns, full.joint_t_ns);
    assert_eq!(lean.joint_q, full.joint_q);
    assert_eq!(lean.tip_t_ns, full.tip_t_ns);
    assert_eq!(lean.reference_from_tip, full.reference_from_tip);
    for align in [Align::Home, Align::Rigid] {
        let (_, rows) = cannula_analyzer::session::rows_of(&log, &ReadOptions::default(), align, None).unwrap();
        assert_rows_equal(&rows, &analyze(&full, align).unwrap().rows, &format!("{align:?}"));
    }
}

#[test]
fn streamed_rows_equal_the_in_memory_rows() {
    streamed_rows_equal_in_memory(None);
}

/// With a calibrated model (plays, coupling, the first-order lag, a 40 ms
/// delay, the sensor's mount and a registration correction, all acting),
/// the streamed passes compute its effective joints forward and give the
/// in-memory rows.
#[test]
fn streamed_calibrated_rows_equal_the_in_memory_rows() {
    let calibration = fixture_calibration();
    let model = calibration
        .model_for(&cannula_model::Robot::three_arm_tool(), 1, "cal")
        .unwrap();
    assert!(model.lag_s > 0.03 && model.motor_tau_s > 0.0);
    streamed_rows_equal_in_memory(Some(&calibration));
}

#[test]
fn streamed_replay_holds_the_rows_of_the_in_memory_replay() {
    // fk-distal: 17,001 joint samples, so five windows of 4,096 with carries.
    let log = shared_log("fk-distal");
    let dir = crate::util::tempdir();
    let (whole_rrd, streamed_rrd) = (dir.path().join("whole.rrd"), dir.path().join("streamed.rrd"));
    for align in [Align::Home, Align::Rigid] {
        let options = ReadOptions {
            keep_all_arms: true,
            ..Default::default()
        };
        let data = read_log(&log, &options).unwrap();
        let a = analyze(&data, align).unwrap();
        rrd::write_replay(&data, &a, None, "table", &whole_rrd).unwrap();
        let rows = cannula_analyzer::session::replay_streamed(&log, &streamed_rrd, &options, align, None)
            .unwrap()
            .expect("sorted stamps")
            .rows;
        assert_eq!(rows.len(), a.rows.len());
        // Rows per entity, read back with the Rerun SDK: every entity, the
        // same number of rows (the styles and table are one static row each).
        let (w, _) = same_rows(&whole_rrd, &streamed_rrd, &format!("{align:?}"));
        // Arm 1 drawn at 25 Hz while it bends (1,502 of the 4,250 drawn samples
        // of its 170 s: it rests between the sweeps, where nothing is sent).
        let drawn = w["rows"]["/world/arm1/backbone"].as_u64().unwrap();
        assert!((1000..4250).contains(&drawn), "{w:?}");
    }
}

/// With a calibration, the streamed replay draws the calibrated model beside
/// the nominal one as the whole replay does: every entity with the same rows,
/// and every plotted series with the same values (their sums, read back with
/// the Rerun SDK, to 1e-9), the calibrated backbone from effective joints
/// computed forward over the windows.
#[test]
fn streamed_calibrated_replay_holds_the_rows_of_the_in_memory_replay() {
    let calibration = fixture_calibration();
    let log = shared_log("fk-distal");
    let dir = crate::util::tempdir();
    let (whole_rrd, streamed_rrd) = (dir.path().join("whole.rrd"), dir.path().join("streamed.rrd"));
    let options = ReadOptions {
        keep_all_arms: true,
        ..Default::default()
    };
    let data = read_log(&log, &options).unwrap();
    let model = calibration.model_for(&data.robot, data.arm, "cal").unwrap();
    let a = analyze(&data, Align::Home).unwrap();
    let c = analyze_with(&data, Align::Home, Some(&model)).unwrap();
    rrd::write_replay(&data, &a, Some((&c, &model)), "table", &whole_rrd).unwrap();
    cannula_analyzer::session::replay_streamed(&log, &streamed_rrd, &options, Align::Home, Some(&model))
        .unwrap()
        .expect("sorted stamps");
    let (w, s) = same_rows(&whole_rrd, &streamed_rrd, "calibrated");
    assert!(
        w["rows"]["/world/arm1/calibrated_backbone"].as_u64().unwrap() > 400,
        "{w:?}"
    );
    let (ws, ss) = (w["sums"].as_object().unwrap(), s["sums"].as_object().unwrap());
    assert!(ws.contains_key("/plots/error/calibrated"), "{ws:?}");
    for (k, v) in ws {
        let (a, b) = (v.as_f64().unwrap(), ss[k].as_f64().unwrap());
        assert!(close(a, b, 1e-9), "{k}: {a} whole, {b} streamed");
    }
}
