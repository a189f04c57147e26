//! Arbitrary and mutated inputs never panic: CDR decoding of every message type,
//! the log reader, recovery, and the robot and protocol file parsers
//! (proptest-driven; a step toward the fuzzing of issue 6).

use cannula_model::{DEFAULT_ROBOT_TOML, Robot};
use cannula_schema::{
    EncoderCounts, JointState, LogReader, PoseStamped, TfMessage, TrackerFrame, decode, decode_joint_positions,
};
use proptest::prelude::*;

use crate::util::shared_log;

fn mutate(base: &[u8], edits: &[(usize, u8)], cut: usize) -> Vec<u8> {
    let mut v = base.to_vec();
    for &(at, b) in edits {
        if !v.is_empty() {
            let i = at % v.len();
            v[i] ^= b;
        }
    }
    v.truncate(cut.max(8).min(v.len()));
    v
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 3000, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn cdr_decoding_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        let _ = decode::<JointState>(&bytes);
        let _ = decode::<PoseStamped>(&bytes);
        let _ = decode::<TfMessage>(&bytes);
        let _ = decode::<EncoderCounts>(&bytes);
        let _ = decode::<TrackerFrame>(&bytes);
        let _ = decode_joint_positions(&bytes);
    }

    #[test]
    fn robot_parser_never_panics(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..6), cut in 0usize..20_000) {
        let text = String::from_utf8_lossy(&mutate(DEFAULT_ROBOT_TOML.as_bytes(), &edits, cut)).into_owned();
        let _ = Robot::from_toml_str(&text, "fuzz.toml");
    }

    #[test]
    fn protocol_parser_never_panics(text in "[a-z_\\[\\]=0-9., \\n\"-]{0,200}") {
        let _ = cannula_recorder::protocol::from_toml_str(&text, "fuzz.toml");
        let full = format!("[joints]\n{text}");
        let _ = cannula_recorder::protocol::from_toml_str(&full, "fuzz.toml");
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 120, failure_persistence: None, ..ProptestConfig::default() })]

    /// A real log with bytes flipped and its end cut: reading, inspecting and
    /// recovering give results or errors, never a panic.
    #[test]
    fn mutated_logs_never_panic(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8), cut in 0usize..2_000_000) {
        static LOG: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
        let base = LOG.get_or_init(|| std::fs::read(shared_log("fk-insertion")).unwrap());
        let bytes = mutate(base, &edits, cut);
        let path = std::path::Path::new("mutated.mcap");
        if let Ok(reader) = LogReader::from_bytes(path, bytes.clone()) {
            let _ = reader.info();
            let _ = reader.for_each_message(|m| {
                let _ = decode::<JointState>(m.data);
            });
        }
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("in.mcap");
        std::fs::write(&input, &bytes).unwrap();
        let _ = cannula_schema::recover(&input, &dir.path().join("out.mcap"), false);
        let _ = cannula_analyzer::read_log(&input, &Default::default())
            .and_then(|d| cannula_analyzer::analyze(&d, cannula_analyzer::Align::Home));
    }
}
