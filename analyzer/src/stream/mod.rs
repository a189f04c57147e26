//! Error tables in flat memory: two streamed passes over the log, keeping
//! only running sums, never the samples. Pass 1 finds the registration: the
//! home pose (running mean) or the rigid fit (sums of the cross-covariance);
//! pass 2 computes the errors into per-segment accumulators. The rows are the
//! ones [`crate::analyze_with`] gives from the whole log in memory, with the
//! nominal model or a calibrated one (a test holds the two equal); `cannula
//! errors` and `replay` use this path for logs over
//! [`crate::session::STREAM_ABOVE_BYTES`].
//!
//! Association is the same linear interpolation as [`crate::analysis::associate`]
//! ([`merge`]): a tracked sample waits until the joint stream has a sample
//! after it, so only the joints around the pending tracked samples are held.

pub(crate) mod merge;

use std::path::Path;

use cannula_model::Arm;
use cannula_model::calibration::CalibratedArm;
use nalgebra::{Isometry3, Vector3};

pub use merge::Associated;
use merge::Merger;

use crate::AnalyzeError;
use crate::analysis::{Align, JointRecovery, Registering};
use crate::frames::{LogData, ReadOptions, Sample, stream_log};
use crate::metrics::{ErrorRow, Tables};

/// The robot and arm (1-based) a read will use (as `read_log` resolves them).
pub fn robot_for(path: &Path, options: &ReadOptions) -> Result<(cannula_model::Robot, usize), AnalyzeError> {
    let header = cannula_schema::LogReader::open(path)?.header()?;
    let robot = crate::frames::robot_of(path, options, header.robot_toml)?;
    let arm = options
        .arm
        .or(header.metadata.as_ref().and_then(|m| m.arm))
        .unwrap_or(1);
    robot.arm(arm).map_err(AnalyzeError::Robot)?;
    Ok((robot, arm))
}

/// The arm a read will use.
fn arm_for(path: &Path, options: &ReadOptions) -> Result<Arm, AnalyzeError> {
    let (robot, arm) = robot_for(path, options)?;
    Ok(robot.arm(arm).map_err(AnalyzeError::Robot)?.clone())
}

/// The rows of `errors` for one log, from two streamed passes; `None` when
/// the log's stamps go backwards (then the in-memory path sorts them first).
pub fn error_rows(
    path: &Path,
    options: &ReadOptions,
    align: Align,
    calibrated: Option<&CalibratedArm>,
) -> Result<Option<(LogData, Vec<ErrorRow>)>, AnalyzeError> {
    let options = ReadOptions {
        keep_all_arms: false,
        ..options.clone()
    };
    let Some(registered) = register(path, &options, align, calibrated)? else {
        return Ok(None);
    };
    let (rows, notes) = measure(path, &options, &registered, &mut |_| {}, &mut |_, _| {})?;
    let mut data = registered.data;
    data.warnings.extend(notes);
    Ok(Some((data, rows)))
}

/// What the first pass finds: the log (header, robot, warnings; no samples),
/// the arm and the registration.
#[derive(Debug)]
pub struct Registered {
    pub data: LogData,
    /// The samples' first and last receive time and stamp, ns (each
    /// `(i64::MAX, i64::MIN)` when there were none).
    pub time_spans_ns: [(i64, i64); 2],
    /// The box of the tracked tip positions in the reference frame, m.
    pub reference_tip_box_m: Option<(Vector3<f64>, Vector3<f64>)>,
    pub arm: Arm,
    /// The calibrated model the log is registered and measured with, if any.
    pub calibrated: Option<CalibratedArm>,
    pub align: Align,
    pub base_from_reference: Isometry3<f64>,
}

/// Pass 1: what the registration needs, from running sums, with the
/// nominal model or `calibrated`. `None` when the log's stamps go backwards
/// (then the in-memory path sorts them first).
pub fn register(
    path: &Path,
    options: &ReadOptions,
    align: Align,
    calibrated: Option<&CalibratedArm>,
) -> Result<Option<Registered>, AnalyzeError> {
    let arm = arm_for(path, options)?;

    // Pass 1: what the registration needs.
    let mut q0: Option<Vec<f64>> = None;
    let mut moved_t: Option<i64> = None;
    let mut sums = Registering::default();
    let mut decided = |moved: Option<i64>, a: Option<Associated>, t: i64, iso: &Isometry3<f64>| {
        // Every joint at or before `t` has been seen here: if none moved yet, `t` is home.
        if moved.is_none_or(|m| t < m) {
            sums.home.add(iso);
        }
        if let Some(a) = a {
            sums.rigid
                .add(&a.reference_from_tip.translation.vector, &a.model.translation.vector);
        }
    };
    let mut merger = Merger::new(&arm, calibrated);
    let mut spans = [(i64::MAX, i64::MIN); 2];
    let mut tip_box: Option<(Vector3<f64>, Vector3<f64>)> = None;
    let mut sink = |s: Sample| {
        let (Sample::Joints { t_ns, log_t_ns, .. } | Sample::Tip { t_ns, log_t_ns, .. }) = &s;
        for (span, t) in spans.iter_mut().zip([*log_t_ns, *t_ns]) {
            *span = (span.0.min(t), span.1.max(t));
        }
        if let Sample::Tip { reference_from_tip, .. } = &s {
            let p = reference_from_tip.translation.vector;
            tip_box = Some(tip_box.map_or((p, p), |(lo, hi)| (lo.inf(&p), hi.sup(&p))));
        }
        if let Sample::Joints { t_ns, q, .. } = &s {
            match &q0 {
                None => q0 = Some(q.clone()),
                Some(first) if moved_t.is_none() && q.iter().zip(first).any(|(a, b)| (a - b).abs() > 1e-7) => {
                    moved_t = Some(*t_ns);
                }
                Some(_) => {}
            }
        }
        let moved = moved_t;
        merger.push(s, &mut |a, t, iso| decided(moved, a, t, iso));
    };
    let (data, order) = stream_log(path, options, &mut sink)?;
    if !(order.joints_sorted && order.tips_sorted) {
        return Ok(None);
    }
    let moved = moved_t;
    merger.push_end(&mut |a, t, iso| decided(moved, a, t, iso));
    if sums.rigid.n == 0 {
        return Err(AnalyzeError::NoOverlap {
            path: data.path.clone(),
        });
    }
    // The model at the first joint sample: the calibrated one's tip sensor
    // from rest (as `metrics::register_calibrated`), then its correction.
    let model_home = q0.as_ref().map(|q0| match calibrated {
        Some(cal) => cal.base_from_sensor(&cal.effective_joints_of([q0.as_slice()])),
        None => arm.kinematics().tip_pose(q0),
    });
    let base_from_reference = sums.finish(&data.path, align, data.base_from_reference_tf, model_home)?;
    let base_from_reference =
        calibrated.map_or(base_from_reference, |c| c.registration_correction * base_from_reference);
    Ok(Some(Registered {
        data,
        time_spans_ns: spans,
        reference_tip_box_m: tip_box,
        arm,
        calibrated: calibrated.cloned(),
        align,
        base_from_reference,
    }))
}

/// Pass 2: the errors, into accumulators per segment, and their notes. Every sample is also
/// handed on as it is read: the joints to `on_joints` (with every arm's when
/// `options` keeps them), each associated tracked sample to `on_tip` with its
/// tracked frame in the base frame. A replay draws from these.
pub fn measure(
    path: &Path,
    options: &ReadOptions,
    registered: &Registered,
    on_joints: &mut dyn FnMut(&Sample),
    on_tip: &mut dyn FnMut(&Associated, &Isometry3<f64>),
) -> Result<Measured, AnalyzeError> {
    let mut out = measure_all(path, options, &[registered], on_joints, &mut |_, a, t| on_tip(a, t))?;
    Ok(out.swap_remove(0))
}

/// One model's rows of pass 2, and their notes.
pub type Measured = (Vec<ErrorRow>, Vec<String>);

/// One model being measured in pass 2.
struct Measuring<'a> {
    registered: &'a Registered,
    tables: Tables<'a>,
    recovery: JointRecovery,
    /// The tip frame of a calibrated model's sensor frame.
    sensor_from_tip: Option<Isometry3<f64>>,
    merger: Merger<'a>,
}

impl<'a> Measuring<'a> {
    fn new(registered: &'a Registered) -> Measuring<'a> {
        let calibrated = registered.calibrated.as_ref();
        Measuring {
            registered,
            tables: Tables::new(&registered.data),
            // With a calibration, the joints are recovered as
            // `metrics::measure` recovers them: in the tip's frame, over the
            // samples the log's own joints make observable.
            recovery: JointRecovery::new(calibrated.map_or(&registered.arm, |c| &c.arm)),
            sensor_from_tip: calibrated.map(|c| c.tip_from_sensor.inverse()),
            merger: Merger::new(&registered.arm, calibrated),
        }
    }
}

/// One associated sample into `tables`, handed to `on_tip` first.
fn account(
    (tables, recovery, sensor_from_tip): (&mut Tables<'_>, &JointRecovery, Option<&Isometry3<f64>>),
    base_from_reference: &Isometry3<f64>,
    a: &Associated,
    on_tip: &mut dyn FnMut(&Associated, &Isometry3<f64>),
) {
    let tracked = base_from_reference * a.reference_from_tip;
    on_tip(a, &tracked);
    let e = tracked.translation.vector - a.model.translation.vector;
    let calibrated = a.commanded.as_deref().zip(sensor_from_tip);
    let rec = recovery.recover_sample(&a.q, calibrated, &a.model, &tracked);
    tables.add(a.t_ns, (&tracked, &a.model), &e, &|j| rec.error(j, &a.q));
}

/// [`measure`] of several registrations of one log (the nominal model's and
/// a calibrated one's) in one read: their rows and notes in their order;
/// `on_tip` is told whose sample it is.
pub fn measure_all(
    path: &Path,
    options: &ReadOptions,
    registered: &[&Registered],
    on_joints: &mut dyn FnMut(&Sample),
    on_tip: &mut dyn FnMut(usize, &Associated, &Isometry3<f64>),
) -> Result<Vec<Measured>, AnalyzeError> {
    let mut models: Vec<Measuring<'_>> = registered.iter().map(|r| Measuring::new(r)).collect();
    let mut feed = |models: &mut [Measuring<'_>], mut s: Option<Sample>| {
        let last = models.len().saturating_sub(1);
        let at_end = s.is_none();
        for (k, m) in models.iter_mut().enumerate() {
            let Measuring {
                registered,
                tables,
                recovery,
                sensor_from_tip,
                merger,
            } = m;
            let base = registered.base_from_reference;
            let mut decided = |a: Option<Associated>, _: i64, _: &Isometry3<f64>| {
                if let Some(a) = a {
                    account((tables, recovery, sensor_from_tip.as_ref()), &base, &a, &mut |a, t| {
                        on_tip(k, a, t)
                    });
                }
            };
            // The last model takes the sample itself; the others a copy.
            let sample = if k == last { s.take() } else { s.clone() };
            match sample {
                Some(sample) => merger.push(sample, &mut decided),
                None if at_end => merger.push_end(&mut decided),
                None => {}
            }
        }
    };
    let mut sink = |s: Sample| {
        on_joints(&s);
        feed(&mut models, Some(s));
    };
    let (data2, _) = stream_log(path, options, &mut sink)?;
    feed(&mut models, None);
    drop(data2);
    Ok(models
        .iter()
        .map(|m| (m.tables.rows(&m.registered.data, m.registered.align), m.tables.notes()))
        .collect())
}
