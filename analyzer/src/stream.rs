//! Error tables in flat memory: two streamed passes over the log, keeping
//! only running sums, never the samples. Pass 1 finds the registration: the
//! home pose (running mean) or the rigid fit (sums of the cross-covariance);
//! pass 2 computes the errors into per-segment accumulators. The rows are the
//! ones [`crate::analyze`] gives from the whole log in memory (a test holds
//! the two equal); `cannula errors` uses this path, `replay` the other.
//!
//! Association is the same linear interpolation as [`crate::analysis::associate`]:
//! a tracked sample waits until the joint stream has a sample after it, so
//! only the joints around the pending tracked samples are held.

use std::collections::VecDeque;
use std::path::Path;

use cannula_model::{Arm, ArmKinematics};
use nalgebra::{Isometry3, Vector3};

use crate::AnalyzeError;
use crate::analysis::{Align, JointRecovery, Registering};
use crate::frames::{LogData, ReadOptions, Sample, stream_log};
use crate::metrics::{ErrorRow, Tables};

/// One tracked sample with the model evaluated at its stamp.
#[derive(Debug)]
pub struct Associated {
    /// Tracker stamp, ns.
    pub t_ns: i64,
    /// Receive time of the tracked sample, ns.
    pub log_t_ns: i64,
    pub reference_from_tip: Isometry3<f64>,
    /// The arm's joints interpolated at the stamp, SI.
    pub q: Vec<f64>,
    /// The model's tip frame in the base frame.
    pub model: Isometry3<f64>,
}

/// Called once per tracked sample when its association is decided: the
/// associated sample (or `None` outside the joint stream), its stamp and pose.
type Decided<'a> = dyn FnMut(Option<Associated>, i64, &Isometry3<f64>) + 'a;

/// The time association of two sorted streams, holding only what pending
/// tracked samples need.
struct Merger {
    kin: ArmKinematics,
    joints: VecDeque<(i64, Vec<f64>)>,
    tips: VecDeque<(i64, i64, Isometry3<f64>)>,
    first_joint_t: Option<i64>,
    last_done_t: i64,
}

impl Merger {
    fn new(arm: &Arm) -> Merger {
        Merger {
            kin: arm.kinematics().clone(),
            joints: VecDeque::new(),
            tips: VecDeque::new(),
            first_joint_t: None,
            last_done_t: i64::MIN,
        }
    }

    /// The joints at `t` (the last sample at or before `t`, and the next), as
    /// `interpolate` in analysis.rs computes them; `None` before the stream.
    fn at(&self, t: i64) -> Option<Vec<f64>> {
        let i = self.joints.iter().rposition(|(tj, _)| *tj <= t)?;
        let (t0, q0) = &self.joints[i];
        match self.joints.get(i + 1) {
            Some((t1, q1)) if t1 != t0 => {
                let w = (t - t0) as f64 / (t1 - t0) as f64;
                Some(q0.iter().zip(q1).map(|(a, b)| a + (b - a) * w).collect())
            }
            _ => Some(q0.clone()),
        }
    }

    fn drain(&mut self, at_end: bool, out: &mut Decided<'_>) {
        let last_joint_t = self.joints.back().map(|(t, _)| *t);
        while let Some(&(t, log_t, iso)) = self.tips.front() {
            // Decided once a joint sample after it is in, or at the end.
            let ready = at_end || last_joint_t.is_some_and(|lj| lj > t);
            if !ready {
                break;
            }
            self.tips.pop_front();
            let inside = last_joint_t.is_some_and(|lj| t <= lj) && self.first_joint_t.is_some_and(|f| t >= f);
            let assoc = inside.then(|| self.at(t)).flatten().map(|q| Associated {
                t_ns: t,
                log_t_ns: log_t,
                reference_from_tip: iso,
                model: self.kin.tip_pose(&q),
                q,
            });
            out(assoc, t, &iso);
            self.last_done_t = t;
        }
        // Keep the last joint at or before the next tracked sample, and all after it.
        let keep_from = self.tips.front().map_or(self.last_done_t, |(t, ..)| *t);
        while self.joints.len() > 2 && self.joints[1].0 <= keep_from {
            self.joints.pop_front();
        }
    }

    /// The end of the log: every pending tracked sample is decided.
    fn push_end(&mut self, out: &mut Decided<'_>) {
        self.drain(true, out);
    }

    fn push(&mut self, s: Sample, out: &mut Decided<'_>) {
        match s {
            Sample::Joints { t_ns, q, .. } => {
                self.first_joint_t.get_or_insert(t_ns);
                self.joints.push_back((t_ns, q));
            }
            Sample::Tip {
                t_ns,
                log_t_ns,
                reference_from_tip,
            } => self.tips.push_back((t_ns, log_t_ns, reference_from_tip)),
        }
        self.drain(false, out);
    }
}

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
) -> Result<Option<(LogData, Vec<ErrorRow>)>, AnalyzeError> {
    let options = ReadOptions {
        keep_all_arms: false,
        ..options.clone()
    };
    let Some(registered) = register(path, &options, align)? else {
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
    pub align: Align,
    pub base_from_reference: Isometry3<f64>,
}

/// Pass 1: what the registration needs, from running sums. `None` when the
/// log's stamps go backwards (then the in-memory path sorts them first).
pub fn register(path: &Path, options: &ReadOptions, align: Align) -> Result<Option<Registered>, AnalyzeError> {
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
    let mut merger = Merger::new(&arm);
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
    let model_home = q0.as_ref().map(|q0| arm.kinematics().tip_pose(q0));
    let base_from_reference = sums.finish(&data.path, align, data.base_from_reference_tf, model_home)?;
    Ok(Some(Registered {
        data,
        time_spans_ns: spans,
        reference_tip_box_m: tip_box,
        arm,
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
) -> Result<(Vec<ErrorRow>, Vec<String>), AnalyzeError> {
    let Registered {
        data,
        arm,
        align,
        base_from_reference,
        ..
    } = registered;
    let (align, base_from_reference) = (*align, *base_from_reference);

    let mut tables = Tables::new(data);
    let recovery = JointRecovery::new(arm);
    let mut account = |a: Associated| {
        let tracked = base_from_reference * a.reference_from_tip;
        on_tip(&a, &tracked);
        let e = tracked.translation.vector - a.model.translation.vector;
        let rec = recovery.recover(&a.q, &a.model, &tracked);
        tables.add(a.t_ns, (&tracked, &a.model), &e, &|j| rec.error(j, &a.q));
    };
    let mut merger = Merger::new(arm);
    let mut sink = |s: Sample| {
        on_joints(&s);
        merger.push(s, &mut |a, _, _| {
            if let Some(a) = a {
                account(a);
            }
        })
    };
    let (data2, _) = stream_log(path, options, &mut sink)?;
    merger.push_end(&mut |a, _, _| {
        if let Some(a) = a {
            account(a);
        }
    });
    drop(data2);

    Ok((tables.rows(data, align), tables.notes()))
}
