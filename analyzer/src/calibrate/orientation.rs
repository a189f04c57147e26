//! Whether a log's tracked orientation carries information the fit can use.
//!
//! A position-only tracker logged as a pose (its orientation always the
//! identity), or a sensor whose orientation is not the tip's, would pull the
//! fit away from the positions. A fixed sensor rotation S cannot hide a
//! turn: the tracked rotation from the first sample, `R_t(0)⁻¹ R_t(k)`, is
//! `S⁻¹ R_m(0)⁻¹ R_m(k) S` for the model's `R_m`, a conjugate, so its angle is
//! the model's. Two cases are refused, each against the nominal model:
//! - the tracked orientation stays within [`STILL_DEG`] while the model's
//!   turns by more than [`TURNS_DEG`];
//! - the tilt of the tip's axis from its first direction differs from the
//!   model's by more than [`OFF_DEG`] + [`OFF_FRACTION`] of the model's (RMS
//!   over the samples). The tilt is the bends' doing alone: a rotation of
//!   the tube turns the axis about the tool's axis but does not tilt it
//!   further, so a rotation joint far off its command (a tube twisting in
//!   its slack) does not count, and a bend's few tens of per cent of gain do
//!   not reach the bound. A fixed sensor tilt of a few degrees moves it by
//!   at most that much.

use cannula_model::calibration::CalibratedArm;

use super::PreparedLog;
use super::model::sensor_poses_at;

use crate::analysis::Turns;
pub use crate::analysis::{STILL_DEG, TURNS_DEG};
pub const OFF_DEG: f64 = 3.0;
pub const OFF_FRACTION: f64 = 0.5;

/// Why `log`'s tracked orientation says nothing the fit can use, or `None`.
pub fn uninformative(log: &PreparedLog, nominal: &CalibratedArm) -> Option<String> {
    if log.tracked_rot.is_empty() {
        return None;
    }
    let model = sensor_poses_at(nominal, &log.joint_t_ns, &log.joint_q, &log.tip_t_ns);
    let (t0, m0) = (log.tracked_rot[0], model.first()?.rotation);
    let axis = nalgebra::Vector3::z();
    let tilt = |a: &nalgebra::UnitQuaternion<f64>, b: &nalgebra::UnitQuaternion<f64>| {
        (a * axis).angle(&(b * axis)).to_degrees()
    };
    let mut turns = Turns::default();
    let (mut diff2, mut model2) = (0.0, 0.0);
    for (t, m) in log.tracked_rot.iter().zip(&model) {
        turns.add(t, &m.rotation);
        let (a_t, a_m) = (tilt(&t0, t), tilt(&m0, &m.rotation));
        diff2 += (a_t - a_m).powi(2);
        model2 += a_m * a_m;
    }
    let n = log.tracked_rot.len().min(model.len()).max(1) as f64;
    let (diff, model_rms) = ((diff2 / n).sqrt(), (model2 / n).sqrt());
    if turns.model_deg() <= TURNS_DEG {
        return None;
    }
    if let Some(why) = turns.uninformative() {
        return Some(why);
    }
    if diff > OFF_DEG + OFF_FRACTION * model_rms {
        return Some(format!(
            "its tracked tip axis tilts unlike the model's by {diff:.1}° RMS (the model's tilts {model_rms:.1}° RMS), which no sensor rotation explains"
        ));
    }
    None
}
