//! The flat-memory error tables (two streamed passes, running sums) against
//! the in-memory analysis of the same log: the same rows, every number.

use cannula_analyzer::{Align, JointSource, ReadOptions, analyze, read_log, stream};

use crate::util::shared_log;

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
