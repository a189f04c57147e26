//! The calibrated model beside the nominal one in a replay:
//! `world/tip/calibrated` (and `_path`), `world/arm{j}/calibrated_backbone`,
//! `plots/tip/{x,y,z}/calibrated` and `plots/error/calibrated` (its series
//! `calibrated_{x,y,z,norm}`).
//! A whole replay sends them at once; a streamed one in windows of samples,
//! as its second pass measures them, and the path at the end. Both go
//! through [`CalibratedRows::send`], so they write the same rows.

use super::rerun;
use std::path::Path;

use cannula_model::calibration::CalibratedArm;
use nalgebra::Vector3;
use rerun::RecordingStream;

use super::send::{send_points, send_series, send_series_style, send_strips};
use super::{
    BACKBONE_PERIOD_NS, ERROR_SERIES, RrdError, SAMPLES_PER_BEND, distal_part, err, error_series, mm, path_strip,
    shown_from_z_m,
};
use crate::frames::{JointSource, LogData};
use crate::metrics::LogAnalysis;

const GREEN: [u8; 3] = [120, 255, 120];
/// The calibrated errors' lines: the nominal ones' hues, paler, and the norm green.
const ERROR_COLORS: [[u8; 3]; 4] = [[255, 160, 160], [170, 240, 170], [160, 180, 255], GREEN];

/// The styles of the calibrated entities (static), for arm `arm`.
pub(super) fn send_statics(rec: &RecordingStream, arm: usize, path: &Path) -> Result<(), RrdError> {
    let e = err(path);
    let re = |r: Result<(), rerun::RecordingStreamError>| r.map_err(|x| e(x.to_string()));
    let [r, g, b] = GREEN;
    re(rec.log_static(
        "world/tip/calibrated",
        &rerun::Points3D::update_fields()
            .with_radii([0.25f32])
            .with_colors([rerun::Color::from_rgb(r, g, b)]),
    ))?;
    re(rec.log_static(
        format!("world/arm{arm}/calibrated_backbone").as_str(),
        &rerun::LineStrips3D::update_fields()
            .with_radii([0.5f32])
            .with_colors([rerun::Color::from_unmultiplied_rgba(r, g, b, 160)]),
    ))?;
    for axis in ["x", "y", "z"] {
        send_series_style(
            rec,
            &format!("plots/tip/{axis}/calibrated"),
            &["calibrated".into()],
            &[GREEN],
            path,
        )?;
    }
    let names = ERROR_SERIES.map(|s| format!("calibrated_{s}"));
    send_series_style(rec, "plots/error/calibrated", &names, &ERROR_COLORS, path)
}

/// The whole calibrated tip path, mm (static).
pub(super) fn send_path(rec: &RecordingStream, model_mm: Vec<[f32; 3]>, path: &Path) -> Result<(), RrdError> {
    rec.log_static("world/tip/calibrated_path", &path_strip(model_mm, GREEN))
        .map_err(|x| err(path)(x.to_string()))
}

/// Whether a joint sample's backbone is drawn: the first of each
/// [`BACKBONE_PERIOD_NS`] of log time, one sample at a time (what
/// `backbone_samples` chooses for the nominal arms, too).
#[derive(Debug, Default)]
pub(crate) struct BackboneClock {
    last_period: Option<i64>,
}

impl BackboneClock {
    pub(crate) fn draws(&mut self, log_t_ns: i64) -> bool {
        let period = log_t_ns.div_euclid(BACKBONE_PERIOD_NS);
        let draw = self.last_period != Some(period);
        self.last_period = Some(period);
        draw
    }
}

/// A run of the calibrated model's rows: its tips (receive time, stamp,
/// modelled sensor position mm, tracked − model m) and the backbones drawn
/// (receive time, stamp, effective joints delayed).
#[derive(Debug, Default)]
pub(crate) struct CalibratedRows {
    pub tip_log_t: Vec<i64>,
    pub tip_t: Vec<i64>,
    pub model_mm: Vec<[f32; 3]>,
    pub error_m: Vec<Vector3<f64>>,
    pub backbone_log_t: Vec<i64>,
    pub backbone_t: Vec<i64>,
    /// Flat, `cal.joint_count()` per drawn backbone.
    pub backbone_q: Vec<f64>,
}

impl CalibratedRows {
    /// The whole log's rows from its calibrated analysis: the effective
    /// joints' backbones unless the joints are a compensated run's desired
    /// ones (no commands; the points are then the compensation's aim).
    pub(super) fn of(data: &LogData, analysis: &LogAnalysis, cal: &CalibratedArm) -> CalibratedRows {
        let assoc = &analysis.association;
        let mut rows = CalibratedRows {
            tip_log_t: assoc.tip_index.iter().map(|&i| data.tip_log_t_ns[i]).collect(),
            tip_t: assoc.t_ns.clone(),
            model_mm: assoc
                .base_from_tip_model
                .iter()
                .map(|g| mm(&g.translation.vector))
                .collect(),
            error_m: analysis.tip_error_m.clone(),
            ..Default::default()
        };
        if data.joint_source != JointSource::Desired {
            let effective = cal.effective_joints_of(&data.joint_q);
            let q = crate::calibrated::delayed_joints(cal, &data.joint_t_ns, &effective, &data.joint_t_ns);
            let per = cal.joint_count().max(1);
            let mut clock = BackboneClock::default();
            let (jl, jd) = (&data.joint_log_t_ns, &data.joint_t_ns);
            for i in 0..jl.len().min(q.len() / per) {
                if clock.draws(jl[i]) {
                    rows.backbone_log_t.push(jl[i]);
                    rows.backbone_t.push(jd[i]);
                    rows.backbone_q.extend_from_slice(&q[i * per..(i + 1) * per]);
                }
            }
        }
        rows
    }

    /// Sends these rows for arm `arm` of `data`'s robot, and empties them.
    pub(crate) fn send(
        &mut self,
        rec: &RecordingStream,
        data: &LogData,
        cal: &CalibratedArm,
        path: &Path,
    ) -> Result<(), RrdError> {
        let (tl, td) = (&self.tip_log_t, &self.tip_t);
        send_points(rec, "world/tip/calibrated", tl, td, &self.model_mm, path, i64::MIN)?;
        let kin = cal.arm.kinematics();
        let per = cal.joint_count().max(1);
        let strips: Vec<Vec<[f32; 3]>> = self
            .backbone_q
            .chunks_exact(per)
            .map(|q| distal_part(&kin.backbone(q, SAMPLES_PER_BEND), shown_from_z_m(&data.robot)))
            .collect();
        let entity = format!("world/arm{}/calibrated_backbone", data.arm);
        send_strips(
            rec,
            &entity,
            &self.backbone_log_t,
            &self.backbone_t,
            &strips,
            path,
            i64::MIN,
        )?;
        for (i, axis) in ["x", "y", "z"].into_iter().enumerate() {
            let model_i: Vec<f64> = self.model_mm.iter().map(|p| p[i] as f64).collect();
            let entity = format!("plots/tip/{axis}/calibrated");
            send_series(rec, &entity, tl, td, &[&model_i], path, i64::MIN)?;
        }
        let errors = error_series(&self.error_m);
        let errors: Vec<&[f64]> = errors.iter().map(Vec::as_slice).collect();
        send_series(rec, "plots/error/calibrated", tl, td, &errors, path, i64::MIN)?;
        *self = CalibratedRows::default();
        Ok(())
    }
}

/// The calibrated model of a whole replay.
pub(super) fn log_calibrated(
    rec: &RecordingStream,
    data: &LogData,
    analysis: &LogAnalysis,
    cal: &CalibratedArm,
    path: &Path,
) -> Result<(), RrdError> {
    let mut rows = CalibratedRows::of(data, analysis, cal);
    send_path(rec, rows.model_mm.clone(), path)?;
    send_statics(rec, data.arm, path)?;
    rows.send(rec, data, cal, path)
}
