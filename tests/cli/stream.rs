//! The flat-memory error tables (two streamed passes, running sums) against
//! the in-memory analysis of the same log: the same rows, every number.

use cannula_analyzer::{Align, JointSource, ReadOptions, analyze, read_log, rrd, stream};

use crate::util::{run_py, shared_log};

/// Relative agreement (both paths sum in the same order, so this is tight).
fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * a.abs().max(b.abs()).max(1e-6)
}

#[test]
fn streamed_rows_equal_the_in_memory_rows() {
    for protocol in ["combined", "fk-distal", "rotation-sweep"] {
        let log = shared_log(protocol);
        for joints in [JointSource::Commanded, JointSource::Measured] {
            for align in [Align::Home, Align::Rigid, Align::Tf, Align::None] {
                let options = ReadOptions {
                    joints,
                    ..Default::default()
                };
                let whole = analyze(&read_log(&log, &options).unwrap(), align).unwrap();
                let (_, rows) = stream::error_rows(&log, &options, align)
                    .unwrap()
                    .expect("sorted stamps");
                assert_eq!(rows.len(), whole.rows.len(), "{protocol} {align:?}");
                for (s, w) in rows.iter().zip(&whole.rows) {
                    let what = format!("{protocol} {joints:?} {align:?} {} {} {}", w.segment, w.kind, w.axis);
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
        }
    }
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
        let rows = cannula_analyzer::session::replay_streamed(&log, &streamed_rrd, &options, align)
            .unwrap()
            .expect("sorted stamps")
            .rows;
        assert_eq!(rows.len(), a.rows.len());
        // Rows per entity, read back with the Rerun SDK: every entity, the
        // same number of rows (the styles and table are one static row each).
        let count = |p: &std::path::Path| -> serde_json::Value {
            serde_json::from_str(&run_py("rrd_rows.py", &[p.to_str().unwrap()])).unwrap()
        };
        let (w, s) = (count(&whole_rrd), count(&streamed_rrd));
        let (w, s) = (w["rows"].as_object().unwrap(), s["rows"].as_object().unwrap());
        let differ: Vec<String> = w
            .keys()
            .chain(s.keys())
            .filter(|k| w.get(*k) != s.get(*k))
            .map(|k| format!("{k}: {:?} whole, {:?} streamed", w.get(k), s.get(k)))
            .collect();
        assert!(differ.is_empty(), "{align:?}: {differ:?}");
        assert!(w["/world/arm1/backbone"].as_u64().unwrap() > 4000, "{w:?}");
    }
}
