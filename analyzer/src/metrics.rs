//! Error metrics of one log: per axis X, Y, Z and Euclidean (mm), and the
//! joint-space errors of the static models (mm, deg), for the whole log and
//! for each protocol segment.

use nalgebra::{Isometry3, Vector3};
use serde::Serialize;

use crate::AnalyzeError;
use cannula_model::calibration::{Aim, CalibratedArm};
use cannula_model::{Arm, JointKind};

use crate::analysis::{
    Align, Association, JointRecovery, Turns, associate, joints_at, register, tips_within_joint_span,
};
use crate::frames::{JointSource, LogData};
use crate::parts::each_in_order;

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
        let mut acc = Acc::default();
        errors.for_each(|e| acc.add(e));
        acc.stats()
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
    /// What a reader of the rows must know (joint rows left out, and why).
    pub notes: Vec<String>,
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
    let effective = cal.effective_joints_of(&data.joint_q);
    let q = crate::calibrated::delayed_joints(cal, &data.joint_t_ns, &effective, &t_ns);
    let n = cal.joint_count().max(1);
    Association {
        dropped: data.tip_t_ns.len() - tip_index.len(),
        base_from_tip_model: crate::calibrated::sensor_poses(cal, &q),
        q: crate::Rows::from_flat(n, q),
        t_ns,
        tip_index,
    }
}

/// What the tracked tip of a log is compared with.
#[derive(Clone, Copy)]
enum Against<'a> {
    /// The nominal model of the log's joints.
    Nominal,
    /// The calibrated model of the log's joints (commanded or measured):
    /// the modelled tip sensor against the tracked one.
    Calibrated(&'a CalibratedArm),
    /// A compensated run's desired joints (`record --calibration`) with the
    /// calibration it was compensated for: the tracked tip, placed by the
    /// calibration (its registration and the sensor's mount in the tip),
    /// against where the compensation aims it ([`Aim`]). The calibrated model
    /// of the desired joints would mean nothing: they are not commands.
    Compensated(&'a CalibratedArm, Aim),
}

impl<'a> Against<'a> {
    fn of(data: &LogData, calibration: Option<&'a CalibratedArm>) -> Against<'a> {
        match calibration {
            None => Against::Nominal,
            Some(cal) if data.joint_source == JointSource::Desired => {
                Against::Compensated(cal, Aim::new(&data.robot.arms[data.arm - 1], cal))
            }
            Some(cal) => Against::Calibrated(cal),
        }
    }

    /// The arm whose joints the log's joints are.
    fn arm(self, data: &'a LogData) -> &'a Arm {
        match self {
            Against::Calibrated(cal) => &cal.arm,
            Against::Nominal | Against::Compensated(..) => &data.robot.arms[data.arm - 1],
        }
    }

    /// The tip frame of a tracked sensor frame (the calibration's mount), if
    /// the model's frames are tips rather than sensors.
    fn sensor_from_tip(self) -> Option<Isometry3<f64>> {
        match self {
            Against::Compensated(cal, _) => Some(cal.tip_from_sensor.inverse()),
            Against::Nominal | Against::Calibrated(_) => None,
        }
    }
}

fn register_calibrated(
    data: &LogData,
    association: &Association,
    align: Align,
    cal: &CalibratedArm,
    sensors: &[Isometry3<f64>],
    home: &Isometry3<f64>,
) -> Result<Isometry3<f64>, AnalyzeError> {
    use crate::calibrated::{Registration, base_from_reference};
    let registration = Registration::of(data, align)?;
    let tracked: Vec<Vector3<f64>> = association
        .tip_index
        .iter()
        .map(|&i| data.reference_from_tip[i].translation.vector)
        .collect();
    base_from_reference(cal, &registration, home, &tracked, sensors).ok_or_else(|| AnalyzeError::Registration {
        path: data.path.clone(),
        reason: crate::Unregistered::TooFewForRigid(tracked.len() as u64),
    })
}

/// The association and registration of one log against `against`.
fn associate_and_register(
    data: &LogData,
    align: Align,
    against: Against<'_>,
) -> Result<(Association, Isometry3<f64>), AnalyzeError> {
    let mut association = match against {
        Against::Calibrated(cal) => associate_calibrated(data, cal),
        Against::Nominal | Against::Compensated(..) => associate(data),
    };
    if association.t_ns.is_empty() {
        return Err(AnalyzeError::NoOverlap {
            path: data.path.clone(),
        });
    }
    let base_from_reference = match against {
        Against::Nominal => register(data, &association, align)?,
        Against::Calibrated(cal) => {
            let first = data.joint_q.first().map(|q| cal.effective_joints_of([q]));
            let home = cal.base_from_sensor(first.as_deref().unwrap_or(&[]));
            register_calibrated(data, &association, align, cal, &association.base_from_tip_model, &home)?
        }
        Against::Compensated(cal, aim) => {
            // The model's frames become the aimed tips; the registration
            // puts the tracked sensor where the aim would put the
            // calibration's sensor (at home, the compensation aims the
            // calibrated tip at home itself).
            for pose in &mut association.base_from_tip_model {
                *pose = aim.pose(pose);
            }
            let sensors: Vec<Isometry3<f64>> = association
                .base_from_tip_model
                .iter()
                .map(|p| p * cal.tip_from_sensor)
                .collect();
            let kin = data.robot.arms[data.arm - 1].kinematics();
            let home = data.joint_q.first().map_or_else(|| kin.home(), |q| kin.tip_pose(q));
            let home = aim.pose(&home) * cal.tip_from_sensor;
            register_calibrated(data, &association, align, cal, &sensors, &home)?
        }
    };
    Ok((association, base_from_reference))
}

/// Called with an associated sample's tracked frame, tip error and joint
/// errors (by joint index).
type EachSample<'a> = dyn FnMut(Isometry3<f64>, Vector3<f64>, &dyn Fn(usize) -> Option<f64>) + 'a;

/// Associates, registers and measures one log: its association, its
/// registration and its rows. `each` is handed every associated sample's
/// tracked frame (base frame), tip error and recovered joints.
fn measure(
    data: &LogData,
    align: Align,
    calibration: Option<&CalibratedArm>,
    each: &mut EachSample<'_>,
) -> Result<Measured, AnalyzeError> {
    let against = Against::of(data, calibration);
    let (association, base_from_reference) = associate_and_register(data, align, against)?;
    let arm = against.arm(data);
    let recovery = JointRecovery::new(arm);
    // With a calibration the joints are recovered like the nominal ones: over
    // the samples the commanded joints make observable, and in the tip's
    // frame (the tracked sensor through the calibration's own sensor pose).
    let (commanded, sensor_from_tip) = match against {
        Against::Calibrated(cal) => (joints_at(data, &association.t_ns), Some(cal.tip_from_sensor.inverse())),
        Against::Nominal | Against::Compensated(..) => (None, None),
    };
    let tracked_tip = against.sensor_from_tip();
    // Each sample's tracked frame, tip error and recovered joints, in parts
    // (one per core); the tables then take them in order, one at a time, as
    // the streamed pass does, so both sum the same numbers in the same order.
    let sample = |k: usize| {
        let sensor = base_from_reference * data.reference_from_tip[association.tip_index[k]];
        let t = tracked_tip.map_or(sensor, |s| sensor * s);
        let model = &association.base_from_tip_model[k];
        let error = t.translation.vector - model.translation.vector;
        let calibrated = commanded
            .as_ref()
            .zip(sensor_from_tip.as_ref())
            .map(|(c, s)| (c.row(k), s));
        let rec = recovery.recover_sample(association.q.row(k), calibrated, model, &t);
        (t, error, rec)
    };
    let mut tables = Tables::new(data);
    each_in_order(association.tip_index.len(), sample, |k, (t, error, rec)| {
        let q = association.q.row(k);
        let joint_error = |j: usize| rec.error(j, q);
        tables.add(
            association.t_ns[k],
            (&t, &association.base_from_tip_model[k]),
            &error,
            &joint_error,
        );
        each(t, error, &joint_error);
    });
    Ok(Measured {
        rows: tables.rows(data, align),
        notes: tables.notes(),
        recoverable: (0..arm.joints.len()).map(|j| tables.recoverable(j)).collect(),
        association,
        base_from_reference,
    })
}

/// What [`measure`] finds of one log.
struct Measured {
    association: Association,
    base_from_reference: Isometry3<f64>,
    rows: Vec<ErrorRow>,
    notes: Vec<String>,
    /// Per joint, whether the tracker can show it ([`Tables::recoverable`]).
    recoverable: Vec<bool>,
}

/// Associates, registers and measures one log, with the calibrated model
/// when `calibration` is given (then the model's tip is the tip sensor's
/// frame, and joint errors are against the effective joints).
pub fn analyze_with(
    data: &LogData,
    align: Align,
    calibration: Option<&CalibratedArm>,
) -> Result<LogAnalysis, AnalyzeError> {
    let joints = calibration
        .map_or(&data.robot.arms[data.arm - 1], |c| &c.arm)
        .joints
        .len();
    let (mut tracked, mut tip_error_m, mut joint_error) = (Vec::new(), Vec::new(), Vec::<Vec<Option<f64>>>::new());
    let m = measure(data, align, calibration, &mut |t, e, joint| {
        tracked.push(t);
        tip_error_m.push(e);
        joint_error.push((0..joints).map(joint).collect());
    })?;
    // What cannot be recovered is not drawn either (Fig. 8).
    for sample in &mut joint_error {
        for (e, ok) in sample.iter_mut().zip(&m.recoverable) {
            if !ok {
                *e = None;
            }
        }
    }
    Ok(LogAnalysis {
        association: m.association,
        align,
        base_from_reference: m.base_from_reference,
        base_from_tip_tracked: tracked,
        tip_error_m,
        joint_error,
        rows: m.rows,
        notes: m.notes,
    })
}

/// The rows [`analyze_with`] gives, and its notes, without keeping what it
/// computes per sample: what `cannula errors` needs of a log in memory.
pub fn error_rows_with(
    data: &LogData,
    align: Align,
    calibration: Option<&CalibratedArm>,
) -> Result<(Vec<ErrorRow>, Vec<String>), AnalyzeError> {
    let m = measure(data, align, calibration, &mut |_, _, _| {})?;
    Ok((m.rows, m.notes))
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

/// RMSE, MAE and max |e|, accumulated one error at a time ([`Stats::of`]
/// of a whole sequence).
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Acc {
    sq: f64,
    abs: f64,
    max: f64,
    pub(crate) n: u64,
}

impl Acc {
    pub(crate) fn add(&mut self, e: f64) {
        self.sq += e * e;
        self.abs += e.abs();
        self.max = self.max.max(e.abs());
        self.n += 1;
    }

    pub(crate) fn stats(&self) -> Stats {
        if self.n == 0 {
            return Stats::default();
        }
        Stats {
            rmse: (self.sq / self.n as f64).sqrt(),
            mae: self.abs / self.n as f64,
            max: self.max,
            samples: self.n,
        }
    }
}

/// A log's error tables, accumulated sample by sample: per segment (`all`
/// first, then the protocol's), the tip's x, y, z and norm (mm) and each
/// joint of the log's arm (display units). Every path that makes tables
/// (in memory, streamed) adds its samples here, so they agree to the digit.
#[derive(Debug)]
pub(crate) struct Tables<'a> {
    arm: &'a Arm,
    start_ns: i64,
    segments: Vec<(String, f64, f64)>,
    /// Per segment: x, y, z, norm, then each joint.
    acc: Vec<Vec<Acc>>,
    turns: Turns,
}

impl<'a> Tables<'a> {
    pub(crate) fn new(data: &'a LogData) -> Tables<'a> {
        let arm = &data.robot.arms[data.arm - 1];
        let mut segments: Vec<(String, f64, f64)> = vec![("all".to_owned(), f64::NEG_INFINITY, f64::INFINITY)];
        if let Some(m) = &data.metadata {
            segments.extend(m.segments.iter().map(|s| (s.name.clone(), s.start_s, s.end_s)));
        }
        Tables {
            arm,
            start_ns: data.start_ns,
            acc: vec![vec![Acc::default(); 4 + arm.joints.len()]; segments.len()],
            segments,
            turns: Turns::default(),
        }
    }

    /// One associated sample at stamp `t_ns`: the tracked and the modelled
    /// tip frame (the same frame of both), its tip error (m) and each
    /// joint's recovered − model value (SI), where recovered.
    pub(crate) fn add(
        &mut self,
        t_ns: i64,
        (tracked, model): (&Isometry3<f64>, &Isometry3<f64>),
        error_m: &Vector3<f64>,
        joint_error: &dyn Fn(usize) -> Option<f64>,
    ) {
        self.turns.add(&tracked.rotation, &model.rotation);
        let t_rel = (t_ns - self.start_ns) as f64 * 1e-9;
        for (k, (_, s0, s1)) in self.segments.iter().enumerate() {
            if !(t_rel >= *s0 && t_rel < *s1) {
                continue;
            }
            let acc = &mut self.acc[k];
            for i in 0..3 {
                acc[i].add(error_m[i] * 1e3);
            }
            acc[3].add(error_m.norm() * 1e3);
            for (j, joint) in self.arm.joints.iter().enumerate() {
                if let Some(v) = joint_error(j) {
                    acc[4 + j].add(joint.kind.to_display(v));
                }
            }
        }
    }

    /// What a reader of the rows must know: why joint rows are missing.
    pub(crate) fn notes(&self) -> Vec<String> {
        self.turns
            .uninformative()
            .map(|why| format!("{why}: the joints recovered from it (rotation and bends) are left out"))
            .into_iter()
            .collect()
    }

    /// Whether joint `j` can be recovered from this log's tracker: the
    /// insertion always (from positions), the others only when the tracked
    /// orientation carries information.
    pub(crate) fn recoverable(&self, j: usize) -> bool {
        self.arm
            .joints
            .get(j)
            .is_some_and(|joint| joint.kind == JointKind::Insertion)
            || !self.turns.says_nothing()
    }

    /// The rows: a segment without samples has none, a joint never
    /// recovered none, nor one that cannot be ([`Tables::recoverable`]).
    pub(crate) fn rows(&self, data: &LogData, align: Align) -> Vec<ErrorRow> {
        let row = |segment: &str, kind: &str, axis: &str, unit: &str, s: Stats| {
            error_row(data, align, segment, (kind, axis, unit), s)
        };
        let mut rows = Vec::new();
        for ((name, _, _), acc) in self.segments.iter().zip(&self.acc) {
            if acc[3].n == 0 {
                continue;
            }
            for (i, axis) in ["x", "y", "z", "norm"].into_iter().enumerate() {
                rows.push(row(name, "tip", axis, "mm", acc[i].stats()));
            }
            for (j, joint) in self.arm.joints.iter().enumerate() {
                if acc[4 + j].n > 0 && self.recoverable(j) {
                    rows.push(row(
                        name,
                        "joint",
                        &joint.name,
                        joint.kind.display_unit(),
                        acc[4 + j].stats(),
                    ));
                }
            }
        }
        rows
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frames::JointSource;
    use cannula_model::Robot;
    use cannula_schema::{LogMetadata, ProtocolSegment as Segment};
    use nalgebra::{Translation3, UnitQuaternion};

    /// Two segments of arm 1 moving, tracked with a known offset and a
    /// small deterministic wobble, in the base frame (no registration).
    fn log() -> LogData {
        let metadata = LogMetadata {
            segments: vec![
                Segment {
                    name: "first".into(),
                    start_s: 0.0,
                    end_s: 1.0,
                },
                Segment {
                    name: "second".into(),
                    start_s: 1.0,
                    end_s: 2.5,
                },
            ],
            ..Default::default()
        };
        let mut data = LogData::empty(
            std::path::Path::new("t.mcap"),
            Robot::three_arm_tool(),
            1,
            JointSource::Commanded,
            Some(metadata),
        );
        let kin = data.robot.arms[0].kinematics().clone();
        for k in 0..=250i64 {
            // At rest for the first 0.2 s (a home to register on), then moving.
            let s = (k - 20).max(0) as f64 / 230.0;
            let q = [0.01 + 0.02 * s, 0.3 * s, 0.4 * s, 0.5 * (1.0 - s)];
            data.joint_t_ns.push(k * 10_000_000);
            data.joint_log_t_ns.push(k * 10_000_000);
            data.joint_q.push(&q);
            if k % 4 == 1 {
                let wobble = Translation3::new(1e-4 * (k as f64).sin(), 2e-4, -1e-4 * (k as f64).cos());
                let tilt = UnitQuaternion::from_euler_angles(0.01 * (k as f64 * 0.3).sin(), 0.02, 0.0);
                data.tip_t_ns.push(k * 10_000_000);
                data.tip_log_t_ns.push(k * 10_000_000);
                data.reference_from_tip.push(wobble * kin.tip_pose(&q) * tilt);
            }
        }
        data
    }

    #[test]
    fn the_rows_are_the_statistics_of_the_errors_kept_per_sample() {
        // The accumulated tables against the statistics of the per-sample
        // errors that analyze_with keeps, selected here segment by segment
        // (which samples, which joints, in which order); and the fast path
        // that keeps none gives the same rows.
        let data = log();
        let a = analyze_with(&data, Align::None, None).unwrap();
        let arm = &data.robot.arms[0];
        let mut want = Vec::new();
        for (name, lo, hi) in [
            ("all", f64::NEG_INFINITY, f64::INFINITY),
            ("first", 0.0, 1.0),
            ("second", 1.0, 2.5),
        ] {
            let inside: Vec<usize> = (0..a.association.t_ns.len())
                .filter(|&k| {
                    let t = a.association.t_ns[k] as f64 * 1e-9;
                    t >= lo && t < hi
                })
                .collect();
            assert!(inside.len() > 10, "{name}: {} samples", inside.len());
            for (i, axis) in ["x", "y", "z"].into_iter().enumerate() {
                let s = Stats::of(inside.iter().map(|&k| a.tip_error_m[k][i] * 1e3));
                want.push((name.to_owned(), axis.to_owned(), s));
            }
            let s = Stats::of(inside.iter().map(|&k| a.tip_error_m[k].norm() * 1e3));
            want.push((name.to_owned(), "norm".to_owned(), s));
            for (j, joint) in arm.joints.iter().enumerate() {
                let values: Vec<f64> = inside.iter().filter_map(|&k| a.joint_error[k][j]).collect();
                if !values.is_empty() {
                    let s = Stats::of(values.iter().map(|v| joint.kind.to_display(*v)));
                    want.push((name.to_owned(), joint.name.clone(), s));
                }
            }
        }
        let got: Vec<(String, String, Stats)> = a
            .rows
            .iter()
            .map(|r| {
                let s = Stats {
                    rmse: r.rmse,
                    mae: r.mae,
                    max: r.max,
                    samples: r.samples,
                };
                (r.segment.clone(), r.axis.clone(), s)
            })
            .collect();
        assert_eq!(got, want);
        assert!(a.rows.iter().any(|r| r.kind == "joint"), "some joints are recovered");
        assert_eq!(error_rows_with(&data, Align::None, None).unwrap().0, a.rows);
        for align in [Align::Home, Align::Rigid] {
            let full = analyze_with(&data, align, None).unwrap().rows;
            assert_eq!(error_rows_with(&data, align, None).unwrap().0, full, "{align:?}");
        }
    }
}
