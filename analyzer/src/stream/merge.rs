//! The time association of the joint and tracker streams as they are read,
//! holding only what pending tracked samples need, and the model evaluated
//! at each tracked stamp: the nominal arm at the joints interpolated there,
//! or a calibrated arm at its effective joints a delay earlier, computed
//! forward over the joint stream (the plays, the coupling's friction and the
//! first-order lag are causal). Both give, sample for sample, what the
//! in-memory association gives (`analysis::associate`,
//! `metrics::associate_calibrated` with `calibrated::delayed_joints`).

use std::collections::VecDeque;

use cannula_model::calibration::{CalibratedArm, EffectiveState};
use cannula_model::{Arm, ArmKinematics};
use nalgebra::Isometry3;

use crate::frames::Sample;

/// One tracked sample with the model evaluated at its stamp.
#[derive(Debug)]
pub struct Associated {
    /// Tracker stamp, ns.
    pub t_ns: i64,
    /// Receive time of the tracked sample, ns.
    pub log_t_ns: i64,
    pub reference_from_tip: Isometry3<f64>,
    /// The model's joints at the stamp, SI: the log's joints interpolated
    /// there (nominal), or the calibrated arm's effective joints a delay
    /// earlier.
    pub q: Vec<f64>,
    /// With a calibrated model, the log's own joints interpolated at the
    /// stamp (they say which samples show a joint).
    pub commanded: Option<Vec<f64>>,
    /// The model's tip frame in the base frame (the tip sensor's, for a
    /// calibrated model).
    pub model: Isometry3<f64>,
}

/// Called once per tracked sample when its association is decided: the
/// associated sample (or `None` outside the joint stream), its stamp and pose.
pub(crate) type Decided<'a> = dyn FnMut(Option<Associated>, i64, &Isometry3<f64>) + 'a;

/// A calibrated arm's effective joint stream, computed as the joints arrive:
/// static correction, hysteresis and coupling from rest at the first sample
/// ([`CalibratedArm::step`]), then the first-order lag by
/// [`crate::calibrated::first_order`]'s own step.
pub(crate) struct Effective<'a> {
    cal: &'a CalibratedArm,
    state: EffectiveState,
    /// The last sample's stamp, its effective joints before the lag and after.
    last: Option<(i64, Vec<f64>, Vec<f64>)>,
    /// (stamp, effective joints after the lag).
    stream: VecDeque<(i64, Vec<f64>)>,
    lag_ns: i64,
}

impl<'a> Effective<'a> {
    pub(crate) fn new(cal: &'a CalibratedArm) -> Effective<'a> {
        Effective {
            cal,
            state: cal.rest_state(),
            last: None,
            stream: VecDeque::new(),
            lag_ns: (cal.lag_s * 1e9).round() as i64,
        }
    }

    pub(crate) fn push(&mut self, t_ns: i64, q: &[f64]) {
        let mut e = vec![0.0; self.cal.joint_count()];
        self.cal.step(&mut self.state, q, &mut e);
        let tau = self.cal.motor_tau_s;
        let filtered = match &self.last {
            Some((t0, x0, y0)) if tau > 0.0 => {
                let mut y1 = vec![0.0; e.len()];
                crate::calibrated::first_order_step(tau, (t_ns - t0) as f64 * 1e-9, x0, &e, y0, &mut y1);
                y1
            }
            _ => e.clone(),
        };
        self.stream.push_back((t_ns, filtered.clone()));
        self.last = Some((t_ns, e, filtered));
    }

    /// The effective joints at `t_ns − lag`, interpolated linearly and held
    /// at the stream's ends (the end is the last sample read: call this
    /// once a sample after `t_ns − lag` is in, or at the end of the log).
    pub(crate) fn at(&self, t_ns: i64) -> Vec<f64> {
        let s = t_ns - self.lag_ns;
        let (Some(first), Some(last)) = (self.stream.front(), self.stream.back()) else {
            return vec![0.0; self.cal.joint_count()];
        };
        if s <= first.0 {
            return first.1.clone();
        }
        if s >= last.0 {
            return last.1.clone();
        }
        let i = self.stream.iter().rposition(|(tj, _)| *tj <= s).unwrap_or(0);
        let ((t0, a), (t1, b)) = (&self.stream[i], &self.stream[i + 1]);
        let w = if t1 > t0 {
            (s - t0) as f64 / (t1 - t0) as f64
        } else {
            0.0
        };
        a.iter().zip(b).map(|(a, b)| a + (b - a) * w).collect()
    }

    /// Keeps the last sample at or before `t_ns − lag`, and all after it.
    pub(crate) fn prune(&mut self, t_ns: i64) {
        let s = t_ns.saturating_sub(self.lag_ns);
        while self.stream.len() > 2 && self.stream[1].0 <= s {
            self.stream.pop_front();
        }
    }
}

/// What the model is evaluated with.
enum Evaluator<'a> {
    Nominal(ArmKinematics),
    Calibrated(Effective<'a>),
}

/// The time association of two sorted streams, holding only what pending
/// tracked samples need.
pub(crate) struct Merger<'a> {
    evaluator: Evaluator<'a>,
    joints: VecDeque<(i64, Vec<f64>)>,
    tips: VecDeque<(i64, i64, Isometry3<f64>)>,
    first_joint_t: Option<i64>,
    last_done_t: i64,
}

impl<'a> Merger<'a> {
    /// With the nominal model of `arm`, or `calibrated` when given.
    pub(crate) fn new(arm: &Arm, calibrated: Option<&'a CalibratedArm>) -> Merger<'a> {
        Merger {
            evaluator: match calibrated {
                Some(cal) => Evaluator::Calibrated(Effective::new(cal)),
                None => Evaluator::Nominal(arm.kinematics().clone()),
            },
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

    /// The model at the tracked stamp `t`, from the log's joints `q` there.
    fn associate(&self, t: i64, log_t: i64, iso: Isometry3<f64>, q: Vec<f64>) -> Associated {
        match &self.evaluator {
            Evaluator::Nominal(kin) => Associated {
                t_ns: t,
                log_t_ns: log_t,
                reference_from_tip: iso,
                model: kin.tip_pose(&q),
                q,
                commanded: None,
            },
            Evaluator::Calibrated(eff) => {
                let e = eff.at(t);
                Associated {
                    t_ns: t,
                    log_t_ns: log_t,
                    reference_from_tip: iso,
                    model: eff.cal.base_from_sensor(&e),
                    q: e,
                    commanded: Some(q),
                }
            }
        }
    }

    fn drain(&mut self, at_end: bool, out: &mut Decided<'_>) {
        let last_joint_t = self.joints.back().map(|(t, _)| *t);
        let lag_ns = match &self.evaluator {
            Evaluator::Calibrated(eff) => eff.lag_ns,
            Evaluator::Nominal(_) => 0,
        };
        while let Some(&(t, log_t, iso)) = self.tips.front() {
            // Decided once a joint sample after it (and after its delayed
            // stamp) is in, or at the end.
            let ready = at_end || last_joint_t.is_some_and(|lj| lj > t && lj > t.saturating_sub(lag_ns));
            if !ready {
                break;
            }
            self.tips.pop_front();
            let inside = last_joint_t.is_some_and(|lj| t <= lj) && self.first_joint_t.is_some_and(|f| t >= f);
            let assoc = inside
                .then(|| self.at(t))
                .flatten()
                .map(|q| self.associate(t, log_t, iso, q));
            out(assoc, t, &iso);
            self.last_done_t = t;
        }
        // Keep the last joint at or before the next tracked sample, and all after it.
        let keep_from = self.tips.front().map_or(self.last_done_t, |(t, ..)| *t);
        while self.joints.len() > 2 && self.joints[1].0 <= keep_from {
            self.joints.pop_front();
        }
        if let Evaluator::Calibrated(eff) = &mut self.evaluator {
            eff.prune(keep_from);
        }
    }

    /// The end of the log: every pending tracked sample is decided.
    pub(crate) fn push_end(&mut self, out: &mut Decided<'_>) {
        self.drain(true, out);
    }

    pub(crate) fn push(&mut self, s: Sample, out: &mut Decided<'_>) {
        match s {
            Sample::Joints { t_ns, q, .. } => {
                self.first_joint_t.get_or_insert(t_ns);
                if let Evaluator::Calibrated(eff) = &mut self.evaluator {
                    eff.push(t_ns, &q);
                }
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
