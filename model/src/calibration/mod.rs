//! The calibrated model of an arm and its file (`cannula calibrate --out
//! CAL.toml`): a format version, the robot's name and digest, the arm, every
//! parameter with its unit and standard error, the training and validation
//! logs and their errors.
//!
//! The fit itself needs logs and lives in `cannula-analyzer`; the model and
//! its file live here, so that every crate that evaluates the robot (the
//! analyzer, the recorder) can use them.

mod aim;
mod eval;
mod params;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

pub use aim::Aim;
pub use eval::{CalibratedArm, CentredPlay, EffectiveState};
pub use params::{Group, HysteresisModel, ParamSpec, parameters};

use crate::robot::Robot;

/// The `format` key of every calibration file.
pub const CALIBRATION_FORMAT: &str = "cannula-calibration";
/// The file layout's version; a reader refuses newer ones, and older ones
/// whose model differs. Version 2: a first-order lag (`motor_tau_s`) beside
/// the delay, and the distal twist bounded by the rotation's play.
pub const CALIBRATION_VERSION: u32 = 2;

/// SHA-256 of `bytes`, as lowercase hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let digest = Sha256::digest(bytes);
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

/// A calibration that cannot be used, with why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CalibrationError {
    #[error("{source_name}: not a calibration file: {reason}")]
    Malformed { source_name: String, reason: String },
    #[error(
        "{source_name}: this calibration is for robot `{file_robot}` arm {file_arm}, but the log is robot `{robot}` arm {arm}{}",
        if *digest_differs { " (a robot file of that name with different contents)" } else { "" }
    )]
    OtherRobot {
        source_name: String,
        file_robot: String,
        file_arm: usize,
        robot: String,
        arm: usize,
        digest_differs: bool,
    },
    #[error("{source_name}: parameter {name}: {reason}")]
    Parameter {
        source_name: String,
        name: String,
        reason: String,
    },
}

/// One parameter's value in the file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParameterValue {
    pub name: String,
    pub unit: String,
    pub group: Group,
    pub nominal: f64,
    pub value: f64,
    /// Standard error from the fit's Jacobian (absent when not fitted).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub std: Option<f64>,
    /// `fitted`, `at bound`, `not excited` (left nominal: the logs do not move
    /// it), `not fitted` (its group was not asked for) or `not separable`.
    pub status: String,
}

/// A log the calibration was made or checked on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LogDigest {
    pub name: String,
    pub sha256: String,
}

/// Tip RMSE per axis and of the norm, mm.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TipRmse {
    pub x_mm: f64,
    pub y_mm: f64,
    pub z_mm: f64,
    pub norm_mm: f64,
    pub samples: u64,
}

/// The nominal and the calibrated model's errors on some logs.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BeforeAfter {
    pub before: TipRmse,
    pub after: TipRmse,
}

/// Errors on the training and (if any) the validation logs.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ErrorSummary {
    pub train: BeforeAfter,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validate: Option<BeforeAfter>,
}

/// A calibration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    pub format: String,
    pub version: u32,
    /// The robot's name and the SHA-256 of its file's text.
    pub robot: String,
    pub robot_sha256: String,
    /// 1-based.
    pub arm: usize,
    /// The joint stream it was fitted on (`commanded` or `measured`).
    pub joints: String,
    /// The registration it was fitted with.
    pub align: String,
    /// The hysteresis model chosen, and how it was chosen.
    pub hysteresis: HysteresisModel,
    pub hysteresis_chosen_by: String,
    /// How long the tracked motion lags the joint stream, s (also a parameter).
    pub lag_s: f64,
    pub errors: ErrorSummary,
    #[serde(rename = "training_log")]
    pub training: Vec<LogDigest>,
    #[serde(rename = "validation_log", default, skip_serializing_if = "Vec::is_empty")]
    pub validation: Vec<LogDigest>,
    #[serde(rename = "parameter")]
    pub parameters: Vec<ParameterValue>,
}

impl Calibration {
    /// Parses a calibration file's text; `source_name` appears in errors.
    pub fn from_toml_str(text: &str, source_name: &str) -> Result<Calibration, CalibrationError> {
        let malformed = |reason: String| CalibrationError::Malformed {
            source_name: source_name.to_owned(),
            reason,
        };
        let cal: Calibration = toml::from_str(text).map_err(|e| malformed(e.message().to_owned()))?;
        if cal.format != CALIBRATION_FORMAT {
            return Err(malformed(format!(
                "format is `{}`, expected `{CALIBRATION_FORMAT}`",
                cal.format
            )));
        }
        if cal.version == 0 || cal.version > CALIBRATION_VERSION {
            return Err(malformed(format!(
                "version {} (this cannula reads up to {CALIBRATION_VERSION})",
                cal.version
            )));
        }
        if cal.version < CALIBRATION_VERSION {
            return Err(malformed(format!(
                "version {}, made by an older cannula whose calibrated model differs from this one's (version {CALIBRATION_VERSION}: a first-order lag beside the delay, the twist bounded by the rotation's play); calibrate again",
                cal.version
            )));
        }
        for p in &cal.parameters {
            let bad = |reason: &str| CalibrationError::Parameter {
                source_name: source_name.to_owned(),
                name: p.name.clone(),
                reason: reason.to_owned(),
            };
            if !p.value.is_finite() || !p.nominal.is_finite() {
                return Err(bad("value is not a finite number"));
            }
            if p.std.is_some_and(|s| s.is_nan() || s < 0.0) {
                return Err(bad("std must be ≥ 0"));
            }
        }
        Ok(cal)
    }

    /// The file's text.
    pub fn to_toml(&self) -> Result<String, CalibrationError> {
        toml::to_string(self).map_err(|e| CalibrationError::Malformed {
            source_name: "calibration".into(),
            reason: format!("cannot be written as TOML: {e}"),
        })
    }

    /// The calibrated model of this calibration's arm of `robot`, after
    /// checking that it was made for that robot and arm.
    pub fn model_for(&self, robot: &Robot, arm: usize, source_name: &str) -> Result<CalibratedArm, CalibrationError> {
        let digest = sha256_hex(robot.source_toml.as_bytes());
        if self.robot != robot.name || self.robot_sha256 != digest || self.arm != arm {
            return Err(CalibrationError::OtherRobot {
                source_name: source_name.to_owned(),
                file_robot: self.robot.clone(),
                file_arm: self.arm,
                robot: robot.name.clone(),
                arm,
                digest_differs: self.robot == robot.name && self.robot_sha256 != digest,
            });
        }
        let Ok(nominal_arm) = robot.arm(arm) else {
            return Err(CalibrationError::Malformed {
                source_name: source_name.to_owned(),
                reason: format!("arm {arm} does not exist"),
            });
        };
        let specs = parameters(robot, nominal_arm, self.hysteresis);
        let mut values: Vec<f64> = specs.iter().map(|s| s.nominal).collect();
        for p in &self.parameters {
            let Some(k) = specs.iter().position(|s| s.name == p.name) else {
                return Err(CalibrationError::Parameter {
                    source_name: source_name.to_owned(),
                    name: p.name.clone(),
                    reason: format!(
                        "this arm's calibrated model (hysteresis `{}`) has no such parameter",
                        self.hysteresis.as_str()
                    ),
                });
            };
            if p.unit != specs[k].unit {
                return Err(CalibrationError::Parameter {
                    source_name: source_name.to_owned(),
                    name: p.name.clone(),
                    reason: format!("unit `{}`, expected `{}`", p.unit, specs[k].unit),
                });
            }
            values[k] = p.value;
        }
        Ok(CalibratedArm::new(robot, arm, self.hysteresis, &specs, &values))
    }
}
