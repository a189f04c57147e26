//! Each residual weighed by its own noise and misfit, not by a constant.
//!
//! The tracked orientation and position are in different units, and the
//! model fits them unequally well: a mechanism the model lacks (or a field
//! distortion of the orientation alone) leaves an orientation misfit that a
//! fixed lever (mm per rad) would trade position accuracy for. So the fit
//! runs twice: on positions alone, then with the orientation weighted by the
//! ratio of the first fit's position and orientation misfits (RMS per axis,
//! mm over rad), so that each kind of residual counts as its own scatter
//! says it should, started from the first fit. With held-out logs the fit
//! with the lower held-out position error is kept, as the hysteresis model
//! is chosen; without them the weighted fit is kept unless it costs more
//! than [`KEEP_WITHIN`] of the positions-only fit's training position error.
//! Either way the output says which, and why.

use cannula_model::Robot;
use cannula_model::calibration::HysteresisModel;

use super::{CalibrateOptions, CalibrationResult, Context, PreparedLog, fit, model, residuals};
use crate::AnalyzeError;

/// The weighted fit may cost this fraction of the positions-only fit's
/// training position RMSE before the orientation is left out.
pub const KEEP_WITHIN: f64 = 0.10;
/// Bounds of the orientation weight, mm per rad.
const WEIGHT_MM_PER_RAD: (f64, f64) = (0.1, 1000.0);

/// What the fit of one hysteresis model runs on.
pub(crate) struct FitInput<'a> {
    pub robot: &'a Robot,
    pub arm: usize,
    pub model: HysteresisModel,
    /// The thinned logs the fit sees, and the whole ones reported on.
    pub fit_logs: &'a [PreparedLog],
    pub train_logs: &'a [PreparedLog],
    /// Held-out logs, if any: they choose between the two fits.
    pub validate_logs: &'a [PreparedLog],
    pub joints: &'static str,
}

impl FitInput<'_> {
    fn context<'a>(&'a self, logs: &'a [PreparedLog], report: &'a [PreparedLog]) -> Context<'a> {
        Context {
            robot: self.robot,
            arm: self.arm,
            model: self.model,
            specs: cannula_model::calibration::parameters(self.robot, &self.robot.arms[self.arm - 1], self.model),
            logs,
            report_logs: report,
            joints: self.joints,
            effective: std::sync::Mutex::new(None),
        }
    }
}

fn weighted(logs: &[PreparedLog], mm_per_rad: f64) -> Vec<PreparedLog> {
    logs.iter()
        .map(|l| PreparedLog {
            orientation_mm_per_rad: mm_per_rad,
            ..l.clone()
        })
        .collect()
}

/// RMS per axis of the position (mm) and orientation (rad) residuals of `r`
/// (laid out as [`residuals`] with a weight of 1 mm per rad).
fn misfits(r: &[f64]) -> (f64, f64) {
    let (mut p, mut o, mut n) = (0.0, 0.0, 0usize);
    for e in r.chunks_exact(model::PER_SAMPLE) {
        p += e[0] * e[0] + e[1] * e[1] + e[2] * e[2];
        o += e[3] * e[3] + e[4] * e[4] + e[5] * e[5];
        n += 3;
    }
    let n = n.max(1) as f64;
    ((p / n).sqrt(), (o / n).sqrt())
}

/// Fits `input`'s model with each residual weighed by its own misfit (see
/// the module's doc); logs without orientation are fitted once.
pub(crate) fn fit(
    input: &FitInput<'_>,
    options: &CalibrateOptions,
    warm: Option<&[(String, f64)]>,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<CalibrationResult, AnalyzeError> {
    let oriented = input.fit_logs.iter().any(|l| l.orientation_mm_per_rad > 0.0);
    if !oriented {
        return fit::fit(
            &input.context(input.fit_logs, input.train_logs),
            options,
            warm,
            progress,
        );
    }
    progress("fitting the positions alone");
    let (fit0, train0) = (weighted(input.fit_logs, 0.0), weighted(input.train_logs, 0.0));
    let first = fit::fit(&input.context(&fit0, &train0), options, warm, progress)?;
    let unit = weighted(input.fit_logs, 1.0);
    let Some(r) = residuals(&first.model, &unit) else {
        return Ok(first);
    };
    let (position_mm, orientation_rad) = misfits(&r);
    if !(orientation_rad > 0.0 && position_mm > 0.0) {
        return Ok(first);
    }
    let w = (position_mm / orientation_rad).clamp(WEIGHT_MM_PER_RAD.0, WEIGHT_MM_PER_RAD.1);
    progress(&format!("fitting positions and orientation, {w:.1} mm per rad"));
    let (fit_w, train_w) = (weighted(input.fit_logs, w), weighted(input.train_logs, w));
    let start: Vec<(String, f64)> = first
        .parameters
        .iter()
        .map(|p| (p.spec.name.clone(), p.value))
        .collect();
    let mut second = fit::fit(&input.context(&fit_w, &train_w), options, Some(&start), progress)?;
    let (p1, p2) = (
        first.calibration.errors.train.after.norm_mm,
        second.calibration.errors.train.after.norm_mm,
    );
    let misfit = format!(
        "after a fit of the positions alone the misfit is {position_mm:.3} mm and {:.3}° RMS per axis",
        orientation_rad.to_degrees()
    );
    let held_out =
        |r: &CalibrationResult| residuals(&r.model, input.validate_logs).map(|r| super::tip_rmse(&r).norm_mm);
    let by_held_out = match (input.validate_logs.is_empty(), held_out(&first), held_out(&second)) {
        (false, Some(h1), Some(h2)) => Some((h1, h2)),
        _ => None,
    };
    let keep_first = match by_held_out {
        Some((h1, h2)) => h1 < h2,
        None => p2 > (1.0 + KEEP_WITHIN) * p1,
    };
    if keep_first {
        let mut first = first;
        first.notes.push(match by_held_out {
            Some((h1, h2)) => format!(
                "orientation left out: {misfit}; weighed by their ratio ({w:.1} mm per rad) it gives a held-out position error of {h2:.3} mm against {h1:.3} mm on positions alone (the model lacks an orientation mechanism these logs show, or the sensor's orientation is distorted)"
            ),
            None => format!(
                "orientation left out: {misfit}, and weighing the orientation by their ratio ({w:.1} mm per rad) makes the training position error {p2:.3} mm against {p1:.3} mm (the model lacks an orientation mechanism these logs show, or the sensor's orientation is distorted)"
            ),
        });
        first.orientation_fitted = false;
        return Ok(first);
    }
    second.notes.push(match by_held_out {
        Some((h1, h2)) => format!(
            "orientation weighed by its misfit: {misfit}, so {w:.1} mm per rad (held-out position error {h2:.3} mm; {h1:.3} mm on positions alone)"
        ),
        None => format!(
            "orientation weighed by its misfit: {misfit}, so {w:.1} mm per rad (training position error {p2:.3} mm; {p1:.3} mm on positions alone)"
        ),
    });
    Ok(second)
}
