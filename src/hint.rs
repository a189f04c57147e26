//! The command line's part of an error: the flag that gets past it. The
//! libraries report what went wrong in their own terms, as typed errors; the
//! flags belong to the command line, so they are named here, where the error
//! is reported.

use cannula_analyzer::{AnalyzeError, Unregistered};
use cannula_recorder::{ProtocolError, RecordError};

/// The hint for the first error in `err`'s chain that has one, or "".
pub fn flag_hint(err: &anyhow::Error) -> &'static str {
    err.chain().map(hint).find(|h| !h.is_empty()).unwrap_or("")
}

/// An analysis error as the command line says it: its text and its hint.
pub fn with_hint(err: &AnalyzeError) -> String {
    format!("{err}{}", hint(err))
}

/// The hint for one error (not its sources), or "".
fn hint(err: &(dyn std::error::Error + 'static)) -> &'static str {
    if let Some(e) = err.downcast_ref::<AnalyzeError>() {
        return match e {
            AnalyzeError::MissingTopic { what: "joint", .. } => "; name it with --joints-topic",
            AnalyzeError::MissingTopic { .. } => "; name it with --tip-topic",
            AnalyzeError::JointNames { .. } => "; map them with --joint-name JOINT=NAME",
            AnalyzeError::UnknownJoint { .. } => " (--joint-name)",
            AnalyzeError::Registration {
                reason: Unregistered::NoStaticTransform,
                ..
            } => " (try --align home or rigid)",
            AnalyzeError::Registration {
                reason: Unregistered::NoHome,
                ..
            } => " (try --align rigid)",
            AnalyzeError::CalibrationFile { .. } => " (--calibration)",
            _ => "",
        };
    }
    // A transparent wrapper forwards `source()` past the protocol error,
    // so it is looked for inside the recorder's error too.
    let protocol = err
        .downcast_ref::<ProtocolError>()
        .or(match err.downcast_ref::<RecordError>() {
            Some(RecordError::Protocol(p)) => Some(p),
            _ => None,
        });
    if let Some(ProtocolError::TooFast { .. } | ProtocolError::StartsAway { .. }) = protocol {
        return " (--allow-slew)";
    }
    let exists = matches!(
        err.downcast_ref::<cannula_schema::WriteError>(),
        Some(cannula_schema::WriteError::Exists { .. })
    ) || matches!(
        err.downcast_ref::<cannula_schema::RecoverError>(),
        Some(cannula_schema::RecoverError::Exists { .. })
    );
    if exists { " (use --force to overwrite it)" } else { "" }
}
