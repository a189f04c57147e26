//! The log format's version gate and round trips through our writer and reader.

// Test and bench helpers panic on purpose: a failed step is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;

use cannula_schema::{
    FORMAT_VERSION, Header, JointState, LogMetadata, LogReader, LogWriter, ReadError, Time, library_string, topics,
};

/// A log whose `cannula` metadata says `version`, written with the mcap crate directly.
fn log_with_version(version: &str) -> Vec<u8> {
    let mut buf = std::io::Cursor::new(Vec::new());
    let mut w = mcap::WriteOptions::new().profile("ros2").create(&mut buf).unwrap();
    let mut meta = BTreeMap::new();
    meta.insert("format_version".to_owned(), version.to_owned());
    w.write_metadata(&mcap::records::Metadata {
        name: "cannula".into(),
        metadata: meta,
    })
    .unwrap();
    w.finish().unwrap();
    drop(w);
    buf.into_inner()
}

#[test]
fn unknown_major_version_is_refused() {
    let path = std::path::Path::new("future.mcap");
    let r = LogReader::from_bytes(path, log_with_version("2.0")).unwrap();
    let err = r.metadata().unwrap_err();
    assert!(matches!(err, ReadError::FormatVersion { .. }), "{err}");
    assert!(
        err.to_string().contains("log format version 2.0 is not supported"),
        "{err}"
    );
    // A newer minor version of the same major reads.
    let r = LogReader::from_bytes(path, log_with_version("1.7")).unwrap();
    assert_eq!(r.metadata().unwrap().unwrap().format_version, "1.7");
}

#[test]
fn writer_round_trip_with_metadata_and_library() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("x.mcap");
    let mut w = LogWriter::create(&path, false).unwrap();
    let meta = LogMetadata {
        protocol: "p".into(),
        seed: Some(9),
        source: "sim".into(),
        arm: Some(2),
        ..Default::default()
    };
    w.write_metadata(&meta).unwrap();
    w.attach_robot("name = \"r\"", 0).unwrap();
    for k in 0..250i64 {
        // 2.5 s at 100 Hz: the writer must close chunks at least once a second.
        let t = 1_000_000_000 + k * 10_000_000;
        let js = JointState {
            header: Header {
                stamp: Time::from_nanos(t),
                frame_id: String::new(),
            },
            name: vec!["arm2/insertion".into()],
            position: vec![k as f64 * 1e-4],
            ..Default::default()
        };
        w.write(topics::JOINTS_COMMANDED, t, t, &js).unwrap();
    }
    w.finish().unwrap();
    let r = LogReader::open(&path).unwrap();
    let info = r.info().unwrap();
    assert_eq!(info.library, library_string());
    assert_eq!(info.profile, "ros2");
    let m = info.metadata.unwrap();
    assert_eq!(
        (m.format_version.as_str(), m.protocol.as_str(), m.seed, m.arm),
        (FORMAT_VERSION, "p", Some(9), Some(2))
    );
    assert_eq!(info.robot_toml.as_deref(), Some("name = \"r\""));
    assert!(info.report.complete);
    assert_eq!(info.topics[0].messages, 250);
    assert!(info.report.chunks >= 3, "chunks: {}", info.report.chunks);
    assert!((info.topics[0].rate_hz() - 100.0).abs() < 1e-6);
    // An existing file is not overwritten.
    assert!(LogWriter::create(&path, false).is_err());
}
