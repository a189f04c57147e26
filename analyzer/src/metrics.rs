//! Error metrics of one log: per axis X, Y, Z and Euclidean (mm), and the
//! joint-space errors of the static models (mm, deg), for the whole log and
//! for each protocol segment.

use nalgebra::{Isometry3, Vector3};
use serde::Serialize;

use crate::AnalyzeError;
use cannula_model::calibration::CalibratedArm;

use crate::analysis::{Align, Association, associate, recover_joints, register, tips_within_joint_span};
use crate::frames::LogData;

/// One row of an error table: one (log, segment, quantity).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ErrorRow {
    pub log: String,
    pub protocol: String,
    /// `all` for the whole log.
    pub segment: String,
    pub arm: usize,
    /// `commanded` or `measured`.
    pub joints: String,
    pub align: String,
    /// `tip` or `joint`.
    pub kind: String,
    /// `x`, `y`, `z`, `norm` for tips; the joint's name for joints.
    pub axis: String,
    /// `mm` or `deg`.
    pub unit: String,
    pub rmse: f64,
    pub mae: f64,
    pub max: f64,
    pub samples: u64,
}

/// RMSE, MAE and max |e| of a set of errors.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Stats {
    pub rmse: f64,
    pub mae: f64,
    pub max: f64,
    pub samples: u64,
}

impl Stats {
    /// Of signed errors (or norms).
    pub fn of(errors: impl Iterator<Item = f64>) -> Stats {
        let (mut sq, mut abs, mut max, mut n) = (0.0, 0.0, 0.0f64, 0u64);
        for e in errors {
            sq += e * e;
            abs += e.abs();
            max = max.max(e.abs());
            n += 1;
        }
        if n == 0 {
            return Stats::default();
        }
        Stats {
            rmse: (sq / n as f64).sqrt(),
            mae: abs / n as f64,
            max,
            samples: n,
        }
    }
}

/// Everything computed for one log.
#[derive(Debug, Clone)]
pub struct LogAnalysis {
    pub association: Association,
    pub align: Align,
    pub base_from_reference: Isometry3<f64>,
    /// Tracked tip frames in the base frame, one per associated sample.
    pub base_from_tip_tracked: Vec<Isometry3<f64>>,
    /// Tracked − model tip position, m, per associated sample.
    pub tip_error_m: Vec<Vector3<f64>>,
    /// Recovered − model joint values (SI) per associated sample and joint.
    pub joint_error: Vec<Vec<Option<f64>>>,
    pub rows: Vec<ErrorRow>,
}

/// Associates, registers and measures one log with the nominal model.
pub fn analyze(data: &LogData, align: Align) -> Result<LogAnalysis, AnalyzeError> {
    analyze_with(data, align, None)
}

/// The association of `data` with a calibrated model: the effective joints
/// at each tracker stamp (delayed), and the modelled tip sensor's frame.
fn associate_calibrated(data: &LogData, cal: &CalibratedArm) -> Association {
    let tip_index = tips_within_joint_span(data);
    let t_ns: Vec<i64> = tip_index.iter().map(|&i| data.tip_t_ns[i]).collect();
    let effective = cal.effective_joints(&data.joint_q);
    let q = crate::calibrate::model::delayed_joints(cal, &data.joint_t_ns, &effective, &t_ns);
    let n = cal.joint_count().max(1);
    Association {
        dropped: data.tip_t_ns.len() - tip_index.len(),
        base_from_tip_model: crate::calibrate::model::sensor_poses(cal, &q),
        q: q.chunks_exact(n).map(<[f64]>::to_vec).collect(),
        t_ns,
        tip_index,
    }
}

fn register_calibrated(
    data: &LogData,
    association: &Association,
    align: Align,
    cal: &CalibratedArm,
) -> Result<Isometry3<f64>, AnalyzeError> {
    use crate::calibrate::model::{Registration, base_from_reference};
    let registration = Registration::of(data, align)?;
    let first = data
        .joint_q
        .first()
        .map(|q| cal.effective_joints(std::slice::from_ref(q)));
    let home = cal.base_from_sensor(first.as_deref().unwrap_or(&[]));
    let tracked: Vec<Vector3<f64>> = association
        .tip_index
        .iter()
        .map(|&i| data.reference_from_tip[i].translation.vector)
        .collect();
    base_from_reference(cal, &registration, &home, &tracked, &association.base_from_tip_model).ok_or_else(|| {
        AnalyzeError::Registration {
            path: data.path.clone(),
            reason: format!("a rigid fit needs at least 3 associated samples, got {}", tracked.len()),
        }
    })
}

/// Associates, registers and measures one log, with the calibrated model
/// when `calibration` is given (then the model's tip is the tip sensor's
/// frame, and joint errors are against the effective joints).
pub fn analyze_with(
    data: &LogData,
    align: Align,
    calibration: Option<&CalibratedArm>,
) -> Result<LogAnalysis, AnalyzeError> {
    let association = match calibration {
        Some(cal) => associate_calibrated(data, cal),
        None => associate(data),
    };
    if association.t_ns.is_empty() {
        return Err(AnalyzeError::NoOverlap {
            path: data.path.clone(),
        });
    }
    let base_from_reference = match calibration {
        Some(cal) => register_calibrated(data, &association, align, cal)?,
        None => register(data, &association, align)?,
    };
    let arm = calibration.map_or(&data.robot.arms[data.arm - 1], |c| &c.arm);
    let mut tracked = Vec::with_capacity(association.t_ns.len());
    let mut tip_error_m = Vec::with_capacity(association.t_ns.len());
    let mut joint_error = Vec::with_capacity(association.t_ns.len());
    for (k, &i) in association.tip_index.iter().enumerate() {
        let t = base_from_reference * data.reference_from_tip[i];
        let model = &association.base_from_tip_model[k];
        tip_error_m.push(t.translation.vector - model.translation.vector);
        let rec = recover_joints(arm, &association.q[k], model, &t);
        joint_error.push(
            (0..arm.joints.len())
                .map(|j| rec.values.get(j).copied().flatten().map(|v| v - association.q[k][j]))
                .collect(),
        );
        tracked.push(t);
    }
    let mut analysis = LogAnalysis {
        association,
        align,
        base_from_reference,
        base_from_tip_tracked: tracked,
        tip_error_m,
        joint_error,
        rows: Vec::new(),
    };
    analysis.rows = rows(data, &analysis);
    Ok(analysis)
}

/// The display name of a log in tables: its file name.
pub fn log_label(data: &LogData) -> String {
    data.path
        .file_name()
        .map_or_else(|| data.path.display().to_string(), |n| n.to_string_lossy().into_owned())
}

/// One table row of `data`: `what` is (kind, axis, unit).
pub(crate) fn error_row(data: &LogData, align: Align, segment: &str, what: (&str, &str, &str), s: Stats) -> ErrorRow {
    let (kind, axis, unit) = what;
    ErrorRow {
        log: log_label(data),
        protocol: data.metadata.as_ref().map(|m| m.protocol.clone()).unwrap_or_default(),
        segment: segment.to_owned(),
        arm: data.arm,
        joints: data.joint_source.as_str().to_owned(),
        align: align.as_str().to_owned(),
        kind: kind.to_owned(),
        axis: axis.to_owned(),
        unit: unit.to_owned(),
        rmse: s.rmse,
        mae: s.mae,
        max: s.max,
        samples: s.samples,
    }
}

fn rows(data: &LogData, a: &LogAnalysis) -> Vec<ErrorRow> {
    let arm = &data.robot.arms[data.arm - 1];
    let mut segments: Vec<(String, f64, f64)> = vec![("all".to_owned(), f64::NEG_INFINITY, f64::INFINITY)];
    if let Some(m) = &data.metadata {
        segments.extend(m.segments.iter().map(|s| (s.name.clone(), s.start_s, s.end_s)));
    }
    let t_rel: Vec<f64> = a
        .association
        .t_ns
        .iter()
        .map(|t| (t - data.start_ns) as f64 * 1e-9)
        .collect();
    let base = |segment: &str, kind: &str, axis: &str, unit: &str, s: Stats| {
        error_row(data, a.align, segment, (kind, axis, unit), s)
    };
    let mut out = Vec::new();
    for (name, start, end) in &segments {
        let inside: Vec<usize> = (0..t_rel.len())
            .filter(|&k| t_rel[k] >= *start && t_rel[k] < *end)
            .collect();
        if inside.is_empty() {
            continue;
        }
        for (axis_index, axis) in ["x", "y", "z"].into_iter().enumerate() {
            let s = Stats::of(inside.iter().map(|&k| a.tip_error_m[k][axis_index] * 1e3));
            out.push(base(name, "tip", axis, "mm", s));
        }
        out.push(base(
            name,
            "tip",
            "norm",
            "mm",
            Stats::of(inside.iter().map(|&k| a.tip_error_m[k].norm() * 1e3)),
        ));
        for (j, joint) in arm.joints.iter().enumerate() {
            let values: Vec<f64> = inside.iter().filter_map(|&k| a.joint_error[k][j]).collect();
            if values.is_empty() {
                continue;
            }
            let s = Stats::of(values.iter().map(|v| joint.kind.to_display(*v)));
            out.push(base(name, "joint", &joint.name, joint.kind.display_unit(), s));
        }
    }
    out
}
