//! The Levenberg–Marquardt fit (the `levenberg-marquardt` crate, MINPACK's
//! algorithm) with bounded parameters, its excitation check and its
//! standard errors.
//!
//! Bounds: each free parameter p in [lo, hi] is p = lo + (hi − lo)(1 + sin u)/2
//! over an unbounded u (MINUIT's transform), so every step stays inside.
//! The Jacobian is by forward differences, one column per thread.

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::DMatrix;
use nalgebra_lm::storage::Owned;
use nalgebra_lm::{DMatrix as LmMatrix, DVector as LmVector, Dyn};
use rayon::prelude::*;

use super::{
    CORRELATED, CalibrateOptions, Context, EXCITATION_MM, Fitted, calibration_file, lag, nominal, residuals, tip_rmse,
};
use crate::AnalyzeError;
use cannula_model::calibration::{BeforeAfter, Group, ParamSpec};

fn to_p(spec: &ParamSpec, u: f64) -> f64 {
    spec.min + (spec.max - spec.min) * 0.5 * (1.0 + u.sin())
}

fn to_u(spec: &ParamSpec, p: f64) -> f64 {
    let s = (2.0 * (p - spec.min) / (spec.max - spec.min) - 1.0).clamp(-1.0, 1.0);
    s.asin()
}

fn dp_du(spec: &ParamSpec, u: f64) -> f64 {
    (spec.max - spec.min) * 0.5 * u.cos()
}

struct Problem<'a, 'b> {
    ctx: &'a Context<'b>,
    free: Vec<usize>,
    base: Vec<f64>,
    u: LmVector<f64>,
    r: Option<Vec<f64>>,
    evaluations: usize,
    progress: &'a (dyn Fn(&str) + Sync),
}

impl Problem<'_, '_> {
    fn values(&self, u: &[f64]) -> Vec<f64> {
        let mut v = self.base.clone();
        for (k, &i) in self.free.iter().enumerate() {
            v[i] = to_p(&self.ctx.specs[i], u[k]);
        }
        v
    }
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for Problem<'_, '_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, u: &LmVector<f64>) {
        self.u.copy_from(u);
        let values = self.values(u.as_slice());
        self.ctx.remember(&values);
        self.r = self.ctx.residuals(&values);
        self.evaluations += 1;
        if let Some(r) = &self.r {
            (self.progress)(&format!(
                "evaluation {}: tip RMSE {:.3} mm",
                self.evaluations,
                tip_rmse(r).norm_mm
            ));
        }
    }

    fn params(&self) -> LmVector<f64> {
        self.u.clone()
    }

    fn residuals(&self) -> Option<LmVector<f64>> {
        self.r.as_ref().map(|r| LmVector::from_column_slice(r))
    }

    fn jacobian(&self) -> Option<LmMatrix<f64>> {
        let r0 = self.r.as_ref()?;
        let u: Vec<f64> = self.u.iter().copied().collect();
        let columns: Vec<Option<Vec<f64>>> = (0..self.free.len())
            .into_par_iter()
            .map(|k| {
                let spec = &self.ctx.specs[self.free[k]];
                // A step of a tenth of the parameter's typical change.
                let slope = dp_du(spec, u[k]).abs().max(1e-6 * (spec.max - spec.min));
                let h = (0.1 * spec.scale / slope).clamp(1e-7, 1e-1);
                let mut up = u.clone();
                up[k] += h;
                let r = self.ctx.residuals(&self.values(&up))?;
                Some(r.iter().zip(r0).map(|(a, b)| (a - b) / h).collect())
            })
            .collect();
        let m = r0.len();
        let mut j = LmMatrix::zeros(m, self.free.len());
        for (k, c) in columns.into_iter().enumerate() {
            j.column_mut(k).copy_from_slice(&c?);
        }
        Some(j)
    }
}

/// RMS (mm) by which each parameter's typical change moves the tip, at a
/// probe point a little off nominal (so that parameters that only act
/// together with another, like a coupling's friction, show).
fn excitation(ctx: &Context<'_>, candidates: &[usize]) -> Vec<f64> {
    let mut probe = nominal(&ctx.specs);
    for (i, s) in ctx.specs.iter().enumerate() {
        if s.group == Group::Coupling || s.name.contains(".play_") {
            probe[i] = (s.nominal + 5.0 * s.scale).clamp(s.min, s.max);
        }
        // A sensor off the tip's axis, so that a rotation of a straight arm shows.
        if s.name.starts_with("sensor.offset_") {
            probe[i] = (s.nominal + 10.0 * s.scale).clamp(s.min, s.max);
        }
    }
    let Some(r0) = ctx.residuals(&probe) else {
        return vec![0.0; candidates.len()];
    };
    let m = (r0.len().max(1)) as f64;
    candidates
        .par_iter()
        .map(|&i| {
            let s = &ctx.specs[i];
            let mut v = probe.clone();
            let step = if v[i] + s.scale <= s.max { s.scale } else { -s.scale };
            v[i] += step;
            ctx.residuals(&v).map_or(0.0, |r| {
                (r.iter().zip(&r0).map(|(a, b)| (a - b) * (a - b)).sum::<f64>() / m).sqrt()
            })
        })
        .collect()
}

/// Standard errors and correlations of the free parameters at `values`,
/// from the Jacobian in the parameters' own units.
fn covariance(ctx: &Context<'_>, free: &[usize], values: &[f64], r0: &[f64]) -> Option<DMatrix<f64>> {
    let columns: Vec<Option<Vec<f64>>> = free
        .par_iter()
        .map(|&i| {
            let s = &ctx.specs[i];
            let h = 0.1 * s.scale;
            let mut v = values.to_vec();
            let (lo, hi) = ((v[i] - h).max(s.min), (v[i] + h).min(s.max));
            v[i] = hi;
            let rp = ctx.residuals(&v)?;
            v[i] = lo;
            let rm = ctx.residuals(&v)?;
            let d = hi - lo;
            (d > 0.0).then(|| rp.iter().zip(&rm).map(|(a, b)| (a - b) / d).collect())
        })
        .collect();
    let m = r0.len();
    let n = free.len();
    if m <= n {
        return None;
    }
    let mut jtj = DMatrix::<f64>::zeros(n, n);
    let cols: Vec<Vec<f64>> = columns.into_iter().collect::<Option<Vec<_>>>()?;
    for a in 0..n {
        for b in a..n {
            let v: f64 = cols[a].iter().zip(&cols[b]).map(|(x, y)| x * y).sum();
            jtj[(a, b)] = v;
            jtj[(b, a)] = v;
        }
    }
    let s2 = r0.iter().map(|e| e * e).sum::<f64>() / (m - n) as f64;
    let inv = jtj.pseudo_inverse(1e-12).ok()?;
    Some(inv * s2)
}

/// Fits `ctx`'s model; `warm` gives start values by parameter name (a
/// previous fit's), otherwise the fit starts at nominal with the delay seeded
/// by cross-correlation.
pub(crate) fn fit(
    ctx: &Context<'_>,
    options: &CalibrateOptions,
    warm: Option<&[(String, f64)]>,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<super::CalibrationResult, AnalyzeError> {
    let path = ctx.logs[0].path.clone();
    let calibration_error = |reason: String| AnalyzeError::Calibration {
        path: path.clone(),
        reason,
    };
    let nominal_values = nominal(&ctx.specs);
    let before_r = residuals(&ctx.arm_model(&nominal_values), ctx.report_logs)
        .ok_or_else(|| calibration_error("the nominal model cannot be registered to the tracked tip".into()))?;
    let asked: Vec<usize> = (0..ctx.specs.len())
        .filter(|&i| options.groups.contains(&ctx.specs[i].group))
        .collect();
    progress("checking which parameters the logs excite");
    let excited_mm = excitation(ctx, &asked);
    let free: Vec<usize> = asked
        .iter()
        .zip(&excited_mm)
        .filter(|(_, e)| **e >= EXCITATION_MM)
        .map(|(i, _)| *i)
        .collect();
    if free.is_empty() {
        return Err(calibration_error(
            "the logs excite none of the parameters asked for (the joints barely move the tip)".into(),
        ));
    }
    let (start, lag_seed) = start_values(ctx, &free, warm, progress);
    let problem = Problem {
        ctx,
        u: LmVector::from_iterator(free.len(), free.iter().map(|&i| to_u(&ctx.specs[i], start[i]))),
        free: free.clone(),
        base: nominal_values.clone(),
        r: None,
        evaluations: 0,
        progress,
    };
    let mut problem = problem;
    let u0 = problem.u.clone();
    problem.set_params(&u0);
    let (problem, report) = LevenbergMarquardt::new()
        .with_ftol(1e-7)
        .with_xtol(1e-7)
        .with_gtol(1e-9)
        .with_patience(4)
        .minimize(problem);
    let values = problem.values(problem.u.as_slice());
    let after_r = residuals(&ctx.arm_model(&values), ctx.report_logs)
        .ok_or_else(|| calibration_error(format!("the fit failed: {:?}", report.termination)))?;
    let fit_r = ctx.residuals(&values).unwrap_or_default();
    let cov = covariance(ctx, &free, &values, &fit_r);
    let parameters = fitted_parameters(ctx, &asked, &free, &values, cov.as_ref());
    let correlated = correlated_pairs(ctx, &free, cov.as_ref());
    let train = BeforeAfter {
        before: tip_rmse(&before_r),
        after: tip_rmse(&after_r),
    };
    let notes = fit_notes(&train, &parameters, options.align, &report.termination);
    let model = ctx.arm_model(&values);
    let calibration = calibration_file(ctx, ctx.joints, options.align, &parameters, train);
    Ok(super::CalibrationResult {
        calibration,
        model,
        parameters,
        correlated,
        lag_seed_s: lag_seed,
        candidates: Vec::new(),
        iterations: report.number_of_evaluations,
        notes,
    })
}

/// Where the fit starts: nominal, the delay from the cross-correlation (or a
/// previous fit's values, `warm`), every free parameter a little inside its
/// bounds (a play's width has no gradient at exactly zero from the inside).
/// Returns the start and the delay's seed.
fn start_values(
    ctx: &Context<'_>,
    free: &[usize],
    warm: Option<&[(String, f64)]>,
    progress: &(dyn Fn(&str) + Sync),
) -> (Vec<f64>, f64) {
    let nominal_values = nominal(&ctx.specs);
    let mut start = nominal_values.clone();
    let nominal_arm = ctx.arm_model(&nominal_values);
    let model_positions: Vec<Vec<nalgebra::Vector3<f64>>> = ctx
        .logs
        .iter()
        .map(|log| {
            let eff = nominal_arm.effective_joints_of(&log.joint_q);
            let q = super::model::delayed_joints(&nominal_arm, &log.joint_t_ns, &eff, &log.tip_t_ns);
            super::model::sensor_poses(&nominal_arm, &q)
                .iter()
                .map(|p| p.translation.vector)
                .collect()
        })
        .collect();
    progress("seeding the delay by cross-correlation");
    let lag_seed = lag::seed_lag(ctx.logs, &model_positions).unwrap_or(0.0);
    for &i in free {
        let s = &ctx.specs[i];
        if s.name == "lag_s" {
            start[i] = lag_seed.clamp(s.min, s.max);
        }
        if let Some(&(_, v)) = warm.and_then(|w| w.iter().find(|(n, _)| *n == s.name)) {
            start[i] = v;
        }
        let margin = 0.02 * (s.max - s.min);
        start[i] = start[i].clamp(s.min + margin, s.max - margin);
    }
    (start, lag_seed)
}

/// Every parameter as reported: fitted (or at a bound) with its standard
/// error, not excited, or not fitted.
fn fitted_parameters(
    ctx: &Context<'_>,
    asked: &[usize],
    free: &[usize],
    values: &[f64],
    cov: Option<&DMatrix<f64>>,
) -> Vec<Fitted> {
    let mut parameters = Vec::with_capacity(ctx.specs.len());
    for (i, spec) in ctx.specs.iter().enumerate() {
        let k = free.iter().position(|&f| f == i);
        let (value, std, status) = match k {
            Some(k) => {
                let at_bound = {
                    let span = spec.max - spec.min;
                    values[i] - spec.min < 1e-3 * span || spec.max - values[i] < 1e-3 * span
                };
                let std = cov.map(|c| c[(k, k)].max(0.0).sqrt());
                (values[i], std, if at_bound { "at bound" } else { "fitted" })
            }
            None if asked.contains(&i) => (spec.nominal, None, "not excited"),
            None => (spec.nominal, None, "not fitted"),
        };
        parameters.push(Fitted {
            spec: spec.clone(),
            value,
            std,
            status: status.to_owned(),
        });
    }
    parameters
}

/// Pairs of free parameters whose estimates correlate beyond [`CORRELATED`].
fn correlated_pairs(ctx: &Context<'_>, free: &[usize], cov: Option<&DMatrix<f64>>) -> Vec<(String, String, f64)> {
    let mut correlated = Vec::new();
    if let Some(c) = cov {
        for a in 0..free.len() {
            for b in a + 1..free.len() {
                let d = (c[(a, a)] * c[(b, b)]).sqrt();
                if d > 0.0 && (c[(a, b)] / d).abs() > CORRELATED {
                    correlated.push((
                        ctx.specs[free[a]].name.clone(),
                        ctx.specs[free[b]].name.clone(),
                        c[(a, b)] / d,
                    ));
                }
            }
        }
    }
    correlated
}

/// What a person should know about a fit.
fn fit_notes(
    train: &BeforeAfter,
    parameters: &[Fitted],
    align: crate::analysis::Align,
    termination: &levenberg_marquardt::TerminationReason,
) -> Vec<String> {
    let mut notes = Vec::new();
    if train.after.norm_mm > 10.0 {
        notes.push(format!(
            "the calibrated model still misses the tracked tip by {:.1} mm RMS: the registration (--align {}) is probably wrong for these logs; try --align rigid or home",
            train.after.norm_mm,
            align.as_str()
        ));
    }
    let at_bound: Vec<&str> = parameters
        .iter()
        .filter(|p| p.status == "at bound")
        .map(|p| p.spec.name.as_str())
        .collect();
    if at_bound.len() > 3 {
        notes.push(format!(
            "{} parameters ended at a bound ({}): the model may be missing a mechanism these logs show",
            at_bound.len(),
            at_bound.join(", ")
        ));
    }
    if !termination.was_successful() {
        notes.push(format!("the fit stopped: {termination:?}"));
    }
    notes
}
