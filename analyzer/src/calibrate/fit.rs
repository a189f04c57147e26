//! The Levenberg–Marquardt fit (the `levenberg-marquardt` crate, MINPACK's
//! algorithm) with bounded parameters, its excitation check and its
//! standard errors.
//!
//! Bounds: each free parameter p in [lo, hi] is p = lo + (hi − lo)(1 + sin u)/2
//! over an unbounded u (MINUIT's transform), so every step stays inside.
//! The Jacobian is by forward differences, one column per thread.

use std::sync::atomic::{AtomicBool, Ordering};

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::storage::Owned;
// levenberg-marquardt takes nalgebra's dynamic matrices (of the same nalgebra 0.34 as the workspace).
use nalgebra::{DMatrix as LmMatrix, DVector as LmVector, Dyn};
use rayon::prelude::*;

use super::identifiability::{self, Identifiability};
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
    cancel: Option<&'a AtomicBool>,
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
        // No residuals end the minimization at once.
        self.r = match self.cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
            true => None,
            false => self.ctx.residuals(&values),
        };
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

/// How each parameter's typical change moves the residuals (mm), at a
/// probe point a little off nominal (so that parameters that only act
/// together with another, like a coupling's friction, show): a forward
/// difference of one typical step, so a column of the scaled Jacobian.
/// `None` where the model cannot be registered there.
fn excitation(ctx: &Context<'_>, candidates: &[usize]) -> Vec<Option<Vec<f64>>> {
    let mut probe = nominal(&ctx.specs);
    for (i, s) in ctx.specs.iter().enumerate() {
        if s.group == Group::Coupling || s.name.contains(".play_") {
            probe[i] = (s.nominal + 5.0 * s.scale).clamp(s.min, s.max);
        }
        // A wide rotation slack, a twist that stays inside it while the
        // last bend is small and a room that stops it when the bend is
        // large: so that the twist, its room and the slack all show.
        match s.name.as_str() {
            "rotation.play_rad" => probe[i] = (20.0f64.to_radians()).clamp(s.min, s.max),
            "rotation.play_per_bend_rad_per_rad" => probe[i] = 0.5f64.clamp(s.min, s.max),
            "rotation.twist_per_last_bend_rad_per_rad" => probe[i] = (-0.2f64).clamp(s.min, s.max),
            "rotation.twist_room_rad" => probe[i] = (5.0f64.to_radians()).clamp(s.min, s.max),
            _ => {}
        }
        // A sensor off the tip's axis, so that a rotation of a straight arm shows.
        if s.name.starts_with("sensor.offset_") {
            probe[i] = (s.nominal + 10.0 * s.scale).clamp(s.min, s.max);
        }
    }
    let Some(r0) = ctx.residuals(&probe) else {
        return vec![None; candidates.len()];
    };
    candidates
        .par_iter()
        .map(|&i| {
            let s = &ctx.specs[i];
            let mut v = probe.clone();
            let step = if v[i] + s.scale <= s.max { s.scale } else { -s.scale };
            v[i] += step;
            ctx.residuals(&v)
                .map(|r| r.iter().zip(&r0).map(|(a, b)| (a - b) * step.signum()).collect())
        })
        .collect()
}

/// Those of `candidates` whose typical change moves the modelled tip by one
/// constant vector at every sample (more than the excitation threshold, its
/// spread less than a tenth of that): a translation the log's registration
/// takes whole, so that no log registered by `home` or `rigid` can show it.
fn absorbed_by_registration(ctx: &Context<'_>, candidates: &[usize]) -> Vec<usize> {
    let tips = |values: &[f64]| -> Vec<nalgebra::Vector3<f64>> {
        let cal = ctx.arm_model(values);
        ctx.logs
            .iter()
            .flat_map(|l| super::model::sensor_poses_at(&cal, &l.joint_t_ns, &l.joint_q, &l.tip_t_ns))
            .map(|p| p.translation.vector)
            .collect()
    };
    let base = nominal(&ctx.specs);
    let at_base = tips(&base);
    candidates
        .iter()
        .copied()
        .filter(|&i| {
            let mut moved = base.clone();
            moved[i] = (moved[i] + ctx.specs[i].scale).min(ctx.specs[i].max);
            let d: Vec<nalgebra::Vector3<f64>> = at_base.iter().zip(tips(&moved)).map(|(a, b)| (b - a) * 1e3).collect();
            let n = d.len().max(1) as f64;
            let mean = d.iter().sum::<nalgebra::Vector3<f64>>() / n;
            let spread = (d.iter().map(|v| (v - mean).norm_squared()).sum::<f64>() / n).sqrt();
            mean.norm() > EXCITATION_MM && spread < 0.1 * EXCITATION_MM
        })
        .collect()
}

/// RMS of a residual column, mm.
fn rms(column: &[f64]) -> f64 {
    (column.iter().map(|x| x * x).sum::<f64>() / column.len().max(1) as f64).sqrt()
}

/// Standard errors, correlations and the combinations left free, of the
/// free parameters `free` at `values` (those at a bound left out by the
/// caller), from the central-difference Jacobian (identifiability.rs).
fn covariance(ctx: &Context<'_>, free: &[usize], values: &[f64], r0: &[f64]) -> Option<Identifiability> {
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
    let cols: Vec<Vec<f64>> = columns.into_iter().collect::<Option<Vec<_>>>()?;
    let s2 = r0.iter().map(|e| e * e).sum::<f64>() / (m - n) as f64;
    let names: Vec<String> = free.iter().map(|&i| ctx.specs[i].name.clone()).collect();
    let scales: Vec<f64> = free.iter().map(|&i| ctx.specs[i].scale).collect();
    identifiability::analyze(&cols, &names, &scales, s2)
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
    let cancel = options.cancel.as_deref();
    let cancelled = || cancel.is_some_and(|c| c.load(Ordering::Relaxed));
    if cancelled() {
        return Err(AnalyzeError::Cancelled);
    }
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
    let columns = excitation(ctx, &asked);
    let moved = |i: usize, c: &Option<Vec<f64>>| {
        // Any motion excites the delay: the tip follows the joints later.
        ctx.specs[i].group == Group::Lag || c.as_deref().is_some_and(|c| rms(c) >= EXCITATION_MM)
    };
    let free: Vec<usize> = asked
        .iter()
        .zip(&columns)
        .filter(|(i, c)| moved(**i, c))
        .map(|(i, _)| *i)
        .collect();
    // What no log registered by `home` or `rigid` can show, for any protocol.
    let absorbed: Vec<usize> = if matches!(
        options.align,
        crate::analysis::Align::Home | crate::analysis::Align::Rigid
    ) {
        let unexcited: Vec<usize> = asked.iter().copied().filter(|i| !free.contains(i)).collect();
        absorbed_by_registration(ctx, &unexcited)
    } else {
        Vec::new()
    };
    // The design criterion, over what some protocol could show.
    let design = {
        let known: Vec<(usize, Vec<f64>)> = asked
            .iter()
            .zip(columns)
            .filter(|(i, _)| !absorbed.contains(i))
            .filter_map(|(i, c)| c.map(|c| (*i, c)))
            .collect();
        let names: Vec<String> = known.iter().map(|(i, _)| ctx.specs[*i].name.clone()).collect();
        // On the positions alone, which every tracker gives, so that logs
        // compare whatever their orientation's weight.
        let cols: Vec<Vec<f64>> = known
            .into_iter()
            .map(|(_, c)| {
                c.chunks_exact(super::model::PER_SAMPLE)
                    .flat_map(|e| e[..3].to_vec())
                    .collect()
            })
            .collect();
        identifiability::design(&cols, &names, EXCITATION_MM)
    };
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
        cancel,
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
    if cancelled() {
        return Err(AnalyzeError::Cancelled);
    }
    let values = problem.values(problem.u.as_slice());
    let after_r = residuals(&ctx.arm_model(&values), ctx.report_logs)
        .ok_or_else(|| calibration_error(format!("the fit failed: {:?}", report.termination)))?;
    let fit_r = ctx.residuals(&values).unwrap_or_default();
    let inside: Vec<usize> = free
        .iter()
        .copied()
        .filter(|&i| !at_bound(&ctx.specs[i], values[i]))
        .collect();
    let id = covariance(ctx, &inside, &values, &fit_r);
    let parameters = fitted_parameters(ctx, (&asked, &absorbed), &free, &inside, &values, id.as_ref());
    let correlated = correlated_pairs(ctx, &inside, id.as_ref());
    let combinations = id.as_ref().map(|i| i.combinations.clone()).unwrap_or_default();
    let train = BeforeAfter {
        before: tip_rmse(&before_r),
        after: tip_rmse(&after_r),
    };
    let mut notes = fit_notes(&train, &parameters, options.align, &report.termination);
    notes.extend(delay_note(ctx, &values, &after_r));
    let model = ctx.arm_model(&values);
    let calibration = calibration_file(ctx, ctx.joints, options.align, &parameters, train);
    Ok(super::CalibrationResult {
        calibration,
        model,
        parameters,
        correlated,
        combinations,
        design,
        orientation_fitted: ctx.logs.iter().any(|l| l.orientation_mm_per_rad > 0.0),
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
            super::model::sensor_poses_at(&nominal_arm, &log.joint_t_ns, &log.joint_q, &log.tip_t_ns)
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

/// Whether a fitted value sits at (within 0.1 % of the span of) a bound.
fn at_bound(spec: &ParamSpec, value: f64) -> bool {
    let span = spec.max - spec.min;
    value - spec.min < 1e-3 * span || spec.max - value < 1e-3 * span
}

/// Every parameter as reported: fitted with its standard error, at a bound
/// (no standard error: the bound, not the data, holds it), not separable
/// (in a combination the logs do not fix), absorbed by the registration (a
/// constant translation of the tip), not excited, or not fitted. `inside`
/// are the free parameters off their bounds, the covariance's columns.
fn fitted_parameters(
    ctx: &Context<'_>,
    (asked, absorbed): (&[usize], &[usize]),
    free: &[usize],
    inside: &[usize],
    values: &[f64],
    id: Option<&Identifiability>,
) -> Vec<Fitted> {
    let mut parameters = Vec::with_capacity(ctx.specs.len());
    for (i, spec) in ctx.specs.iter().enumerate() {
        let k = inside.iter().position(|&f| f == i);
        let (value, std, status) = match k {
            Some(k) if id.is_some_and(|id| id.unfixed[k]) => (values[i], None, "not separable"),
            Some(k) => (values[i], id.map(|c| c.covariance[(k, k)].max(0.0).sqrt()), "fitted"),
            None if free.contains(&i) => (values[i], None, "at bound"),
            None if absorbed.contains(&i) => (spec.nominal, None, "absorbed by the registration"),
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

/// Pairs of fitted parameters whose estimates correlate beyond [`CORRELATED`]
/// (within [−1, 1]; identifiability.rs), leaving out those the logs do not fix at all.
fn correlated_pairs(ctx: &Context<'_>, inside: &[usize], id: Option<&Identifiability>) -> Vec<(String, String, f64)> {
    let mut correlated = Vec::new();
    if let Some(id) = id {
        for a in 0..inside.len() {
            for b in a + 1..inside.len() {
                let r = id.correlation[(a, b)];
                if !id.unfixed[a] && !id.unfixed[b] && r.abs() > CORRELATED {
                    correlated.push((ctx.specs[inside[a]].name.clone(), ctx.specs[inside[b]].name.clone(), r));
                }
            }
        }
    }
    correlated
}

/// Which delay fits better: the fitted pure delay with its first-order lag,
/// or a pure delay of the same effective length alone (the lag's time
/// constant moved into the delay), on the training logs.
fn delay_note(ctx: &Context<'_>, values: &[f64], after: &[f64]) -> Option<String> {
    let lag = ctx.specs.iter().position(|s| s.name == "lag_s")?;
    let tau = ctx.specs.iter().position(|s| s.name == "motor_tau_s")?;
    let effective = values[lag] + values[tau];
    let mut pure = values.to_vec();
    pure[lag] = effective.min(ctx.specs[lag].max);
    pure[tau] = 0.0;
    let pure_norm = tip_rmse(&residuals(&ctx.arm_model(&pure), ctx.report_logs)?).norm_mm;
    let with_norm = tip_rmse(after).norm_mm;
    let ms = |s: f64| s * 1e3;
    Some(if values[tau] < 1e-3 || pure_norm <= with_norm {
        format!(
            "delay: a pure delay of {:.1} ms fits as well as any first-order lag ({pure_norm:.3} mm norm RMSE)",
            ms(effective)
        )
    } else {
        format!(
            "delay: a first-order lag of {:.1} ms (a motor's position loop) after a pure delay of {:.1} ms, {:.1} ms in all, fits better than a pure delay of {:.1} ms ({with_norm:.3} against {pure_norm:.3} mm norm RMSE)",
            ms(values[tau]),
            ms(values[lag]),
            ms(effective),
            ms(effective)
        )
    })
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
            "the calibrated model still misses the tracked tip by {:.1} mm RMS: the registration (align {}) is probably wrong for these logs; try the rigid or the home alignment",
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
