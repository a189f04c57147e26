//! `cannula calibrate`: fits the calibrated model (delay, static models,
//! hysteresis, coupling, geometry, registration) to the tracked tip of one or
//! more logs by Levenberg–Marquardt, and says how well it fits held-out logs.

mod fit;
pub mod identifiability;
mod lag;
pub use crate::calibrated as model;
pub mod orientation;
mod weights;

use std::collections::BTreeSet;
use std::path::PathBuf;

use cannula_model::calibration::{
    BeforeAfter, CALIBRATION_FORMAT, CALIBRATION_VERSION, CalibratedArm, Calibration, Group, HysteresisModel,
    LogDigest, ParamSpec, ParameterValue, TipRmse, parameters, sha256_hex,
};
use cannula_model::{JointKind, Robot};
use nalgebra::{UnitQuaternion, Vector3};

use crate::AnalyzeError;
use crate::analysis::{Align, tips_within_joint_span};
use crate::frames::LogData;
use model::Registration;

/// The most tracked samples the fit itself uses (see [`thin`]).
pub const MAX_FIT_SAMPLES: usize = 5000;
/// The fewest associated tracker samples a training log must have.
pub const MIN_SAMPLES: usize = 100;
/// A parameter whose typical change moves the tip by less than this (RMS, mm)
/// is not excited by the logs, and stays nominal.
pub const EXCITATION_MM: f64 = 1e-3;
/// Parameters whose estimates correlate more than this are reported as not separable.
pub const CORRELATED: f64 = 0.95;
/// The orientation residuals' lever: 1° of tracked-vs-model rotation weighs
/// as much as this many mm × π/180 of position (about the 10–20 mm from the
/// bends to the tip).
pub const ORIENTATION_MM_PER_RAD: f64 = 10.0;

/// What to fit and how.
#[derive(Debug, Clone)]
pub struct CalibrateOptions {
    pub groups: BTreeSet<Group>,
    pub align: Align,
    /// The hysteresis model, or `None` to choose between play and PI.
    pub hysteresis: Option<HysteresisModel>,
    /// Fit the tracked orientation too (6-DoF sensors), not only positions.
    pub orientation: bool,
    /// Set from elsewhere (a Ctrl-C) to stop the fit: it ends at its next
    /// evaluation with [`AnalyzeError::Cancelled`].
    pub cancel: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
}

impl CalibrateOptions {
    /// Lag, static, hysteresis, coupling and geometry; the registration only
    /// when the logs do not register themselves (`tf`, `none`).
    pub fn default_groups(align: Align) -> BTreeSet<Group> {
        let mut g: BTreeSet<Group> = [
            Group::Lag,
            Group::Static,
            Group::Hysteresis,
            Group::Coupling,
            Group::Geometry,
        ]
        .into_iter()
        .collect();
        if matches!(align, Align::Tf | Align::None) {
            g.insert(Group::Registration);
        }
        g
    }
}

/// One log, ready for the fit: its joint stream, and its tracked samples inside it.
#[derive(Debug, Clone)]
pub struct PreparedLog {
    pub path: PathBuf,
    pub name: String,
    pub sha256: String,
    pub joint_t_ns: Vec<i64>,
    pub joint_q: crate::Rows,
    pub tip_t_ns: Vec<i64>,
    /// Tracked tip sensor positions in the reference frame, m.
    pub tracked_ref: Vec<Vector3<f64>>,
    /// Tracked tip sensor orientations in the reference frame.
    pub tracked_rot: Vec<UnitQuaternion<f64>>,
    /// Weight of the orientation residuals, mm per rad (0: positions only).
    pub orientation_mm_per_rad: f64,
    pub registration: Registration,
}

fn digest_of(path: &std::path::Path) -> Result<String, AnalyzeError> {
    std::fs::read(path)
        .map(|b| sha256_hex(&b))
        .map_err(|e| AnalyzeError::Calibration {
            path: path.to_owned(),
            reason: format!("cannot read the log again for its digest: {e}"),
        })
}

/// Checks a log is fit for training or validation and keeps what the fit uses.
pub fn prepare(data: &LogData, align: Align, orientation: bool, training: bool) -> Result<PreparedLog, AnalyzeError> {
    let too = |reason: String| AnalyzeError::Calibration {
        path: data.path.clone(),
        reason,
    };
    let tip_index = tips_within_joint_span(data);
    if tip_index.len() < MIN_SAMPLES {
        return Err(too(format!(
            "too short: {} tracked samples lie within the joint stream, a calibration needs at least {MIN_SAMPLES}",
            tip_index.len()
        )));
    }
    let arm = &data.robot.arms[data.arm - 1];
    if training {
        let moved = arm.joints.iter().enumerate().any(|(j, joint)| {
            let (lo, hi) = data
                .joint_q
                .iter()
                .map(|q| q[j])
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
            hi - lo > if joint.kind == JointKind::Insertion { 1e-4 } else { 1e-3 }
        });
        if !moved {
            return Err(too(
                "no motion: no joint moves by more than 0.1 mm or 0.06°, so there is nothing to calibrate".into(),
            ));
        }
    }
    let registration = Registration::of(data, align)?;
    Ok(PreparedLog {
        path: data.path.clone(),
        name: crate::metrics::log_label(data),
        sha256: digest_of(&data.path)?,
        joint_t_ns: data.joint_t_ns.clone(),
        joint_q: data.joint_q.clone(),
        tracked_ref: tip_index
            .iter()
            .map(|&i| data.reference_from_tip[i].translation.vector)
            .collect(),
        tracked_rot: tip_index.iter().map(|&i| data.reference_from_tip[i].rotation).collect(),
        orientation_mm_per_rad: if orientation { ORIENTATION_MM_PER_RAD } else { 0.0 },
        tip_t_ns: tip_index.iter().map(|&i| data.tip_t_ns[i]).collect(),
        registration,
    })
}

/// The residuals (mm, [`model::PER_SAMPLE`] per tracked sample) of `cal`
/// on `logs`, or `None` when a registration cannot be computed.
pub fn residuals(cal: &CalibratedArm, logs: &[PreparedLog]) -> Option<Vec<f64>> {
    let effective: Vec<Vec<f64>> = logs.iter().map(|l| cal.effective_joints_of(&l.joint_q)).collect();
    residuals_with(cal, logs, &effective)
}

/// [`residuals`] with each log's effective joint stream already computed.
fn residuals_with(cal: &CalibratedArm, logs: &[PreparedLog], effective: &[Vec<f64>]) -> Option<Vec<f64>> {
    let mut out = Vec::with_capacity(logs.iter().map(|l| model::PER_SAMPLE * l.tip_t_ns.len()).sum());
    for (log, effective) in logs.iter().zip(effective) {
        let q = model::delayed_joints(cal, &log.joint_t_ns, effective, &log.tip_t_ns);
        let poses = model::sensor_poses(cal, &q);
        let home = cal.base_from_sensor(&effective[..cal.joint_count()]);
        let b = model::base_from_reference(cal, &log.registration, &home, &log.tracked_ref, &poses)?;
        model::push_residuals_mm(
            &b,
            &log.tracked_ref,
            &log.tracked_rot,
            &poses,
            log.orientation_mm_per_rad,
            &mut out,
        );
    }
    Some(out)
}

/// RMSE per axis and of the norm of the position residuals laid out as [`residuals`].
pub fn tip_rmse(r: &[f64]) -> TipRmse {
    let n = r.len() / model::PER_SAMPLE;
    if n == 0 {
        return TipRmse::default();
    }
    let mut sq = [0.0; 4];
    for e in r.chunks_exact(model::PER_SAMPLE) {
        for a in 0..3 {
            sq[a] += e[a] * e[a];
        }
        sq[3] += e[0] * e[0] + e[1] * e[1] + e[2] * e[2];
    }
    let rms = |s: f64| (s / n as f64).sqrt();
    TipRmse {
        x_mm: rms(sq[0]),
        y_mm: rms(sq[1]),
        z_mm: rms(sq[2]),
        norm_mm: rms(sq[3]),
        samples: n as u64,
    }
}

/// A fitted parameter as reported.
#[derive(Debug, Clone, PartialEq)]
pub struct Fitted {
    pub spec: ParamSpec,
    pub value: f64,
    pub std: Option<f64>,
    pub status: String,
}

/// What `calibrate` found.
#[derive(Debug, Clone)]
pub struct CalibrationResult {
    pub calibration: Calibration,
    pub model: CalibratedArm,
    pub parameters: Vec<Fitted>,
    /// Pairs of fitted parameters the data cannot separate, with their correlation (in [−1, 1]).
    pub correlated: Vec<(String, String, f64)>,
    /// Combinations of parameters the logs do not fix (identifiability.rs).
    pub combinations: Vec<identifiability::Combination>,
    /// Whether the tracked orientation took part in the fit.
    pub orientation_fitted: bool,
    /// The training logs' design criterion at the probe point.
    pub design: Option<identifiability::Design>,
    /// The lag the cross-correlation seeded, s.
    pub lag_seed_s: f64,
    /// Held-out (or training) norm RMSE of each hysteresis model tried.
    pub candidates: Vec<(HysteresisModel, f64)>,
    pub iterations: usize,
    pub notes: Vec<String>,
}

/// Everything the fit needs about the robot.
#[derive(Debug)]
pub(crate) struct Context<'a> {
    pub robot: &'a Robot,
    pub arm: usize,
    pub model: HysteresisModel,
    pub specs: Vec<ParamSpec>,
    /// The logs the fit sees: every log's tracked samples, thinned to at most
    /// [`MAX_FIT_SAMPLES`] in all (the joint streams stay whole).
    pub logs: &'a [PreparedLog],
    /// The logs whole, for the errors reported.
    pub report_logs: &'a [PreparedLog],
    /// The joint stream fitted on (`commanded`, `measured`).
    pub joints: &'static str,
    /// The effective joint streams of the last point remembered.
    pub effective: EffectiveCache,
}

type EffectiveCache = std::sync::Mutex<Option<(Vec<f64>, std::sync::Arc<Vec<Vec<f64>>>)>>;

impl Context<'_> {
    pub fn arm_model(&self, values: &[f64]) -> CalibratedArm {
        CalibratedArm::new(self.robot, self.arm, self.model, &self.specs, values)
    }

    /// The values of the parameters that shape the effective joint stream.
    fn joint_key(&self, values: &[f64]) -> Vec<f64> {
        self.specs
            .iter()
            .zip(values)
            .filter(|(s, _)| matches!(s.group, Group::Static | Group::Hysteresis | Group::Coupling))
            .map(|(_, v)| *v)
            .collect()
    }

    pub fn residuals(&self, values: &[f64]) -> Option<Vec<f64>> {
        let cal = self.arm_model(values);
        let key = self.joint_key(values);
        let cached = self
            .effective
            .lock()
            .ok()
            .and_then(|c| c.as_ref().filter(|(k, _)| *k == key).map(|(_, e)| e.clone()));
        let effective = match cached {
            Some(e) => e,
            None => std::sync::Arc::new(self.logs.iter().map(|l| cal.effective_joints_of(&l.joint_q)).collect()),
        };
        residuals_with(&cal, self.logs, &effective)
    }

    /// Keeps the effective joints of `values` for the calls that differ from
    /// it only in the delay, geometry or registration (most Jacobian columns).
    pub fn remember(&self, values: &[f64]) {
        let cal = self.arm_model(values);
        let effective: Vec<Vec<f64>> = self.logs.iter().map(|l| cal.effective_joints_of(&l.joint_q)).collect();
        if let Ok(mut c) = self.effective.lock() {
            *c = Some((self.joint_key(values), std::sync::Arc::new(effective)));
        }
    }
}

/// How much above the nominal model's error (relative) counts as a worse
/// fit, on the training logs or the held-out ones: more than rounding (a fit
/// that changes nothing the positions show ends a few ulps either way).
pub const WORSE_TOLERANCE: f64 = 1e-9;

impl CalibrationResult {
    /// Why this calibration must not replace the nominal model, if it must
    /// not: it fits its own training logs worse than the nominal model does,
    /// or the held-out ones (a calibration that makes the held-out logs worse
    /// would make the robot worse). Every caller refuses to write it unless
    /// told to, and says this.
    pub fn worse_than_nominal(&self) -> Option<String> {
        let worse = |b: &BeforeAfter| b.after.norm_mm > b.before.norm_mm * (1.0 + WORSE_TOLERANCE);
        let (train, validate) = (&self.calibration.errors.train, &self.calibration.errors.validate);
        if worse(train) {
            return Some(format!(
                "the calibrated model fits its own training logs worse than the nominal one (norm RMSE {:.3} mm against {:.3} mm)",
                train.after.norm_mm, train.before.norm_mm
            ));
        }
        validate.as_ref().filter(|v| worse(v)).map(|v| {
            format!(
                "the calibrated model fits the held-out logs worse than the nominal one (norm RMSE {:.3} mm against {:.3} mm), though it fits its training logs better ({:.3} mm against {:.3}): it does not carry over to them",
                v.after.norm_mm, v.before.norm_mm, train.after.norm_mm, train.before.norm_mm
            )
        })
    }
}

/// Fits the calibrated model on `train` and checks it on `validate`.
/// `progress` hears what the fit is doing (for a terminal).
pub fn calibrate(
    train: &[LogData],
    validate: &[LogData],
    options: &CalibrateOptions,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<CalibrationResult, AnalyzeError> {
    let first = one_arm(train, validate)?;
    let robot = &first.robot;
    let arm = first.arm;
    let mut train_logs = train
        .iter()
        .map(|d| prepare(d, options.align, options.orientation, true))
        .collect::<Result<Vec<_>, _>>()?;
    let mut validate_logs = validate
        .iter()
        .map(|d| prepare(d, options.align, options.orientation, false))
        .collect::<Result<Vec<_>, _>>()?;
    let mut pre_notes = Vec::new();
    if options.orientation {
        let specs = parameters(robot, &robot.arms[arm - 1], HysteresisModel::None);
        let nominal_arm = CalibratedArm::new(robot, arm, HysteresisModel::None, &specs, &nominal(&specs));
        if let Some((log, why)) = train_logs
            .iter()
            .find_map(|l| orientation::uninformative(l, &nominal_arm).map(|w| (l.name.clone(), w)))
        {
            pre_notes.push(format!(
                "{log}: {why}; fitting positions only, as for a tracker without orientation"
            ));
            for l in train_logs.iter_mut().chain(validate_logs.iter_mut()) {
                l.orientation_mm_per_rad = 0.0;
            }
        }
    }
    let fit_logs = thin(&train_logs, MAX_FIT_SAMPLES);
    let candidates: Vec<HysteresisModel> = match (options.hysteresis, options.groups.contains(&Group::Hysteresis)) {
        (_, false) => vec![HysteresisModel::None],
        (Some(m), true) => vec![m],
        (None, true) => vec![HysteresisModel::Play, HysteresisModel::Pi],
    };
    let mut best: Option<(f64, CalibrationResult)> = None;
    let mut tried = Vec::new();
    let by_validation = !validate_logs.is_empty();
    for model in candidates.iter().copied() {
        let input = weights::FitInput {
            robot,
            arm,
            model,
            fit_logs: &fit_logs,
            train_logs: &train_logs,
            validate_logs: &validate_logs,
            joints: first.joint_source.as_str(),
        };
        let specs = parameters(robot, &robot.arms[arm - 1], model);
        progress(&format!("fitting with hysteresis `{}`", model.as_str()));
        // PI starts from the play's fit: one play of the same width, carrying
        // most of the weight.
        let warm: Option<Vec<(String, f64)>> =
            (model == HysteresisModel::Pi)
                .then_some(best.as_ref())
                .flatten()
                .map(|(_, r)| {
                    let mut w: Vec<(String, f64)> =
                        r.parameters.iter().map(|p| (p.spec.name.clone(), p.value)).collect();
                    for p in specs.iter().filter(|p| p.name.contains(".pi_weight_")) {
                        w.push((p.name.clone(), if p.name.ends_with("_3") { 0.9 } else { 0.05 }));
                    }
                    w
                });
        let mut result = weights::fit(&input, options, warm.as_deref(), progress)?;
        let score = model_score(
            &mut result,
            || CalibratedArm::new(robot, arm, model, &specs, &nominal(&specs)),
            &validate_logs,
        )?;
        tried.push((model, score));
        if best.as_ref().is_none_or(|(s, _)| score < *s) {
            best = Some((score, result));
        }
    }
    let Some((_, mut result)) = best else {
        return Err(AnalyzeError::Usage("no hysteresis model to fit".into()));
    };
    result.calibration.hysteresis_chosen_by = chosen_by(candidates.len(), by_validation, &tried);
    pre_notes.append(&mut result.notes);
    result.notes = pre_notes;
    result.orientation_fitted &= train_logs.iter().any(|l| l.orientation_mm_per_rad > 0.0);
    result.candidates = tried;
    result.calibration.validation = validate_logs
        .iter()
        .map(|l| LogDigest {
            name: l.name.clone(),
            sha256: l.sha256.clone(),
        })
        .collect();
    Ok(result)
}

/// The first training log, once every log is of its robot and arm.
fn one_arm<'a>(train: &'a [LogData], validate: &[LogData]) -> Result<&'a LogData, AnalyzeError> {
    let Some(first) = train.first() else {
        return Err(AnalyzeError::Usage("calibrate needs at least one training log".into()));
    };
    let (robot, arm) = (&first.robot, first.arm);
    for d in train.iter().chain(validate) {
        if d.robot.name != robot.name || d.robot.source_toml != robot.source_toml || d.arm != arm {
            return Err(AnalyzeError::Calibration {
                path: d.path.clone(),
                reason: format!(
                    "robot `{}` arm {}, but {} is robot `{}` arm {}: calibrate one arm of one robot at a time",
                    d.robot.name,
                    d.arm,
                    first.path.display(),
                    robot.name,
                    arm
                ),
            });
        }
    }
    Ok(first)
}

/// How well a hysteresis model's fit does, lower better: the held-out
/// norm RMSE (mm) when there are validation logs (set in `result` beside
/// the nominal's, `nominal_model` made only then), else the Bayesian
/// information criterion on the training residuals.
fn model_score(
    result: &mut CalibrationResult,
    nominal_model: impl FnOnce() -> CalibratedArm,
    validate_logs: &[PreparedLog],
) -> Result<f64, AnalyzeError> {
    if validate_logs.is_empty() {
        let after_train = result.calibration.errors.train.after;
        let m = 3.0 * after_train.samples as f64;
        let k = result.parameters.iter().filter(|p| p.std.is_some()).count() as f64;
        return Ok(m * (after_train.norm_mm.powi(2) / 3.0).max(1e-300).ln() + k * m.ln());
    }
    let before = residuals(&nominal_model(), validate_logs);
    let after = residuals(&result.model, validate_logs);
    let (Some(before), Some(after)) = (before, after) else {
        return Err(AnalyzeError::Calibration {
            path: validate_logs[0].path.clone(),
            reason: "the validation logs cannot be registered".into(),
        });
    };
    let v = BeforeAfter {
        before: tip_rmse(&before),
        after: tip_rmse(&after),
    };
    result.calibration.errors.validate = Some(v);
    Ok(v.after.norm_mm)
}

/// Every `k`-th tracked sample of each log, `k` chosen so that at most
/// `max` samples remain in all. The tracker's 40 Hz is far more than the
/// motions' bandwidth; the fit's cost (a QR of the Jacobian) grows with the
/// samples.
fn thin(logs: &[PreparedLog], max: usize) -> Vec<PreparedLog> {
    let total: usize = logs.iter().map(|l| l.tip_t_ns.len()).sum();
    let k = total.div_ceil(max.max(1)).max(1);
    logs.iter()
        .map(|l| {
            let pick = |n: usize| (0..n).step_by(k);
            PreparedLog {
                tip_t_ns: pick(l.tip_t_ns.len()).map(|i| l.tip_t_ns[i]).collect(),
                tracked_ref: pick(l.tracked_ref.len()).map(|i| l.tracked_ref[i]).collect(),
                tracked_rot: pick(l.tracked_rot.len()).map(|i| l.tracked_rot[i]).collect(),
                ..l.clone()
            }
        })
        .collect()
}

/// How the hysteresis model was chosen, for the file and the output.
fn chosen_by(candidates: usize, by_validation: bool, tried: &[(HysteresisModel, f64)]) -> String {
    if candidates == 1 {
        "asked for".into()
    } else if by_validation {
        format!(
            "lowest held-out norm RMSE ({})",
            tried
                .iter()
                .map(|(m, s)| format!("{} {s:.3} mm", m.as_str()))
                .collect::<Vec<_>>()
                .join(", ")
        )
    } else {
        format!(
            "lowest BIC on the training logs ({})",
            tried
                .iter()
                .map(|(m, s)| format!("{} {s:.0}", m.as_str()))
                .collect::<Vec<_>>()
                .join(", ")
        )
    }
}

pub(crate) fn nominal(specs: &[ParamSpec]) -> Vec<f64> {
    specs.iter().map(|s| s.nominal).collect()
}

/// The calibration file of a fit.
pub(crate) fn calibration_file(
    ctx: &Context<'_>,
    joints: &str,
    align: Align,
    fitted: &[Fitted],
    train: BeforeAfter,
) -> Calibration {
    let lag = fitted.iter().find(|f| f.spec.name == "lag_s").map_or(0.0, |f| f.value);
    Calibration {
        format: CALIBRATION_FORMAT.into(),
        version: CALIBRATION_VERSION,
        robot: ctx.robot.name.clone(),
        robot_sha256: sha256_hex(ctx.robot.source_toml.as_bytes()),
        arm: ctx.arm,
        joints: joints.into(),
        align: align.as_str().into(),
        hysteresis: ctx.model,
        hysteresis_chosen_by: String::new(),
        lag_s: lag,
        errors: cannula_model::calibration::ErrorSummary { train, validate: None },
        training: ctx
            .logs
            .iter()
            .map(|l| LogDigest {
                name: l.name.clone(),
                sha256: l.sha256.clone(),
            })
            .collect(),
        validation: Vec::new(),
        parameters: fitted
            .iter()
            .map(|f| ParameterValue {
                name: f.spec.name.clone(),
                unit: f.spec.unit.into(),
                group: f.spec.group,
                nominal: f.spec.nominal,
                value: f.value,
                std: f.std,
                status: f.status.clone(),
            })
            .collect(),
    }
}
