//! Applying a calibration to one log: the calibrated model's effective
//! joints at the tracker stamps (through the first-order lag and the
//! delay), the modelled tip sensor, and the registration. The tables and
//! the replay (`metrics`, `rrd`) and the fit (`calibrate`) all call these,
//! so what the fit minimises is what the tables report, and neither the
//! tables nor the replay depend on the fitter.

use cannula_model::calibration::CalibratedArm;
use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};

use crate::AnalyzeError;
use crate::analysis::{Align, Registering, RigidSums, home_reference_from_tip};
use crate::frames::LogData;

/// The effective joint stream through a first-order lag of time constant
/// `tau_s`, exactly for an input linear between its samples: with slope s
/// over a step dt and a = e^(−dt/τ), y₁ = x₁ − τs + (y₀ − x₀ + τs)·a. It
/// starts at rest on the first sample.
pub fn first_order(joint_t_ns: &[i64], effective: &[f64], n: usize, tau_s: f64) -> Vec<f64> {
    let mut out = effective.to_vec();
    if tau_s <= 0.0 || n == 0 {
        return out;
    }
    for k in 1..joint_t_ns.len().min(effective.len() / n) {
        let dt_s = (joint_t_ns[k] - joint_t_ns[k - 1]) as f64 * 1e-9;
        let (done, rest) = out.split_at_mut(k * n);
        first_order_step(
            tau_s,
            dt_s,
            &effective[(k - 1) * n..k * n],
            &effective[k * n..(k + 1) * n],
            &done[(k - 1) * n..],
            &mut rest[..n],
        );
    }
    out
}

/// One step of [`first_order`] over `dt_s`: from input `x0` and output `y0`
/// to input `x1`, the output `y1` (held when the step is not forward). The
/// streamed passes (`stream::merge`) take the same step sample by sample.
pub fn first_order_step(tau_s: f64, dt_s: f64, x0: &[f64], x1: &[f64], y0: &[f64], y1: &mut [f64]) {
    if dt_s <= 0.0 {
        y1.copy_from_slice(y0);
        return;
    }
    let a = (-dt_s / tau_s).exp();
    for (((y1, &x1), &x0), &y0) in y1.iter_mut().zip(x1).zip(x0).zip(y0) {
        let ts = tau_s * (x1 - x0) / dt_s;
        *y1 = x1 - ts + (y0 - x0 + ts) * a;
    }
}

/// The effective joints at `t_ns − lag` for each stamp, flat (`n` per stamp),
/// interpolated linearly in the effective joint stream (after the first-order
/// lag, if the model has one) and held at its ends.
pub fn delayed_joints(cal: &CalibratedArm, joint_t_ns: &[i64], effective: &[f64], stamps_ns: &[i64]) -> Vec<f64> {
    let n = cal.joint_count();
    let filtered;
    let effective = if cal.motor_tau_s > 0.0 {
        filtered = first_order(joint_t_ns, effective, n, cal.motor_tau_s);
        filtered.as_slice()
    } else {
        effective
    };
    let lag_ns = (cal.lag_s * 1e9).round() as i64;
    let mut out = Vec::with_capacity(stamps_ns.len() * n);
    let mut i = 0usize;
    let last = joint_t_ns.len().saturating_sub(1);
    for &t in stamps_ns {
        let s = t - lag_ns;
        if joint_t_ns.is_empty() {
            out.extend(std::iter::repeat_n(0.0, n));
            continue;
        }
        if s <= joint_t_ns[0] {
            out.extend_from_slice(&effective[..n]);
            continue;
        }
        if s >= joint_t_ns[last] {
            out.extend_from_slice(&effective[last * n..(last + 1) * n]);
            continue;
        }
        while i + 1 < joint_t_ns.len() && joint_t_ns[i + 1] <= s {
            i += 1;
        }
        while i > 0 && joint_t_ns[i] > s {
            i -= 1;
        }
        let (t0, t1) = (joint_t_ns[i], joint_t_ns[i + 1]);
        let w = if t1 > t0 {
            (s - t0) as f64 / (t1 - t0) as f64
        } else {
            0.0
        };
        let (a, b) = (&effective[i * n..(i + 1) * n], &effective[(i + 1) * n..(i + 2) * n]);
        out.extend(a.iter().zip(b).map(|(a, b)| a + (b - a) * w));
    }
    out
}

/// The modelled tip sensor frames of `cal` at `stamps_ns` along a joint
/// stream from rest: its effective joints, delayed ([`delayed_joints`]), then FK.
pub fn sensor_poses_at(
    cal: &CalibratedArm,
    joint_t_ns: &[i64],
    joint_q: &crate::Rows,
    stamps_ns: &[i64],
) -> Vec<Isometry3<f64>> {
    let effective = cal.effective_joints_of(joint_q);
    sensor_poses(cal, &delayed_joints(cal, joint_t_ns, &effective, stamps_ns))
}

/// The modelled tip sensor frames for flat joints.
pub fn sensor_poses(cal: &CalibratedArm, q_flat: &[f64]) -> Vec<Isometry3<f64>> {
    q_flat
        .chunks_exact(cal.joint_count().max(1))
        .map(|q| cal.base_from_sensor(q))
        .collect()
}

/// What registers a log, fixed for the log whatever the parameters.
#[derive(Debug, Clone)]
pub enum Registration {
    /// The mean tracked pose at rest before the joints move, registered onto
    /// the model's pose at the first joint sample.
    Home { reference_from_sensor: Isometry3<f64> },
    /// Least-squares SE(3) of tracked onto model positions.
    Rigid,
    /// A fixed base_from_reference (`tf`, or identity for `none`).
    Fixed(Isometry3<f64>),
}

impl Registration {
    /// What registers `data` under `align`: the parts of [`register`] that do
    /// not depend on the model.
    pub fn of(data: &LogData, align: Align) -> Result<Registration, AnalyzeError> {
        Ok(match align {
            Align::Home => Registration::Home {
                reference_from_sensor: home_reference_from_tip(data)?,
            },
            Align::Rigid => Registration::Rigid,
            // The finaliser of both analyses, with nothing gathered: the
            // identity, or the log's transform.
            Align::None | Align::Tf => Registration::Fixed(Registering::default().finish(
                &data.path,
                align,
                data.base_from_reference_tf,
                None,
            )?),
        })
    }
}

/// base_from_reference (as [`crate::analysis::register`]) for the model `model_poses` (and `home_model`, the
/// model at the first joint sample), with the calibration's correction.
pub fn base_from_reference(
    cal: &CalibratedArm,
    registration: &Registration,
    home_model: &Isometry3<f64>,
    tracked_ref: &[Vector3<f64>],
    model_poses: &[Isometry3<f64>],
) -> Option<Isometry3<f64>> {
    let base = match registration {
        Registration::Home { reference_from_sensor } => home_model * reference_from_sensor.inverse(),
        Registration::Rigid => {
            let mut sums = RigidSums::default();
            for (a, b) in tracked_ref.iter().zip(model_poses) {
                sums.add(a, &b.translation.vector);
            }
            sums.fit()?
        }
        Registration::Fixed(iso) => *iso,
    };
    Some(cal.registration_correction * base)
}

/// Residuals per tracked sample: the position error (mm) and the
/// orientation error (rad, times a lever in mm per rad).
pub const PER_SAMPLE: usize = 6;

/// Tracked − model, [`PER_SAMPLE`] per sample, appended to `out`: the
/// position (mm), then the rotation vector of model⁻¹·tracked times
/// `mm_per_rad` (0 leaves orientation out of the fit).
pub fn push_residuals_mm(
    base_from_reference: &Isometry3<f64>,
    tracked_ref: &[Vector3<f64>],
    tracked_rot: &[UnitQuaternion<f64>],
    model_poses: &[Isometry3<f64>],
    mm_per_rad: f64,
    out: &mut Vec<f64>,
) {
    for ((p, r), m) in tracked_ref.iter().zip(tracked_rot).zip(model_poses) {
        let t = base_from_reference * Point3::from(*p);
        let e = (t.coords - m.translation.vector) * 1e3;
        let w = if mm_per_rad > 0.0 {
            (m.rotation.inverse() * base_from_reference.rotation * r).scaled_axis() * mm_per_rad
        } else {
            Vector3::zeros()
        };
        out.extend_from_slice(&[e.x, e.y, e.z, w.x, w.y, w.z]);
    }
}
