//! The tip in a replay: the tracked and modelled tips, the error between
//! them and the modelled tip frame in the 3D view, and their plots.

use super::rerun;
use nalgebra::Vector3;

use super::send::{LIST_ROWS_PER_CHUNK, send_points, send_rows, send_series, send_series_style};
use super::{AXIS_COLORS, LogAnalysis, LogData, Part, RrdError, err, frame_arrows, mm, path_strip, rgb};

/// The associated tracked samples' receive times and the tracked and
/// modelled tip positions (mm), shared by the 3D view and the plots.
pub(super) struct TipRows {
    log_t: Vec<i64>,
    tracked: Vec<[f32; 3]>,
    model: Vec<[f32; 3]>,
}

impl TipRows {
    pub(super) fn of(data: &LogData, analysis: &LogAnalysis) -> TipRows {
        let assoc = &analysis.association;
        TipRows {
            log_t: assoc.tip_index.iter().map(|&i| data.tip_log_t_ns[i]).collect(),
            tracked: analysis
                .base_from_tip_tracked
                .iter()
                .map(|g| mm(&g.translation.vector))
                .collect(),
            model: assoc
                .base_from_tip_model
                .iter()
                .map(|g| mm(&g.translation.vector))
                .collect(),
        }
    }
}

/// `world/tip/{tracked,model}{,_path}`, `world/tip/error` and `world/arm{j}/tip_frame`.
pub(super) fn log_tip(part: &Part<'_>, tips: &TipRows) -> Result<(), RrdError> {
    let Part {
        rec,
        data,
        analysis,
        window,
        path,
    } = *part;
    let e = err(path);
    let re = |r: Result<(), rerun::RecordingStreamError>| r.map_err(|x| e(x.to_string()));
    // Tracker-rate entities, from their own point in the log (see `Window`).
    let tips_from = window.tips_from_log_ns;
    let assoc = &analysis.association;
    let (tl, td) = (&tips.log_t, &assoc.t_ns);
    let (tracked, model) = (&tips.tracked, &tips.model);
    if window.paths {
        re(rec.log_static("world/tip/tracked_path", &path_strip(tracked.clone(), RED)))?;
        re(rec.log_static("world/tip/model_path", &path_strip(model.clone(), CYAN)))?;
    }
    for (name, points, color) in [("tracked", &tracked, RED), ("model", &model, CYAN)] {
        let entity = format!("world/tip/{name}");
        if window.statics {
            re(rec.log_static(
                entity.as_str(),
                &rerun::Points3D::update_fields()
                    .with_radii([0.25f32])
                    .with_colors([rgb(color)]),
            ))?;
        }
        send_points(rec, &entity, tl, td, points, path, tips_from)?;
    }
    if window.statics {
        re(rec.log_static(
            "world/tip/error",
            &rerun::LineStrips3D::update_fields()
                .with_radii([0.08f32])
                .with_colors([rerun::Color::from_rgb(255, 255, 255)]),
        ))?;
    }
    send_rows(
        rec,
        "world/tip/error",
        LIST_ROWS_PER_CHUNK,
        tl,
        td,
        |r| {
            let segments: Vec<[[f32; 3]; 2]> = r.map(|k| [model[k], tracked[k]]).collect();
            Ok(rerun::LineStrips3D::update_fields()
                .with_strips(segments)
                .columns_of_unit_batches()?
                .collect())
        },
        path,
        tips_from,
    )?;
    // The modelled tip frame of the analyzed arm: its three axes as arrows
    // (static, in the frame) and the frame's pose per sample, a translation
    // and a quaternion (28 bytes a row, where three arrows drawn in the base
    // frame took 72).
    let frame_entity = format!("world/arm{}/tip_frame", data.arm);
    if window.statics {
        re(rec.log_static(
            frame_entity.as_str(),
            &frame_arrows(&nalgebra::Isometry3::identity(), TIP_AXIS_MM),
        ))?;
    }
    send_rows(
        rec,
        &frame_entity,
        LIST_ROWS_PER_CHUNK,
        tl,
        td,
        |r| {
            let q = |k: usize| {
                let q = assoc.base_from_tip_model[k].rotation;
                rerun::Quaternion::from_xyzw([q.i as f32, q.j as f32, q.k as f32, q.w as f32])
            };
            Ok(rerun::Transform3D::update_fields()
                .with_many_translation(model[r.clone()].iter().copied())
                .with_many_quaternion(r.map(q))
                .columns_of_unit_batches()?
                .collect())
        },
        path,
        tips_from,
    )?;
    Ok(())
}

/// The length of the tip frame's arrows, mm.
const TIP_AXIS_MM: f32 = 3.0;

/// `plots/tip/{x,y,z}` (tracked, model) and `plots/error` (x, y, z, norm).
pub(super) fn log_tip_plots(part: &Part<'_>, tips: &TipRows) -> Result<(), RrdError> {
    let Part {
        rec,
        analysis,
        window,
        path,
        ..
    } = *part;
    let tips_from = window.tips_from_log_ns;
    let (tl, td) = (&tips.log_t, &analysis.association.t_ns);
    let (tracked, model) = (&tips.tracked, &tips.model);
    for (i, axis) in ["x", "y", "z"].into_iter().enumerate() {
        let entity = format!("plots/tip/{axis}");
        if window.statics {
            send_series_style(rec, &entity, &["tracked".into(), "model".into()], &[RED, CYAN], path)?;
        }
        let tracked_i: Vec<f64> = tracked.iter().map(|p| p[i] as f64).collect();
        let model_i: Vec<f64> = model.iter().map(|p| p[i] as f64).collect();
        send_series(rec, &entity, tl, td, &[&tracked_i, &model_i], path, tips_from)?;
    }
    if window.statics {
        let names = ERROR_SERIES.map(String::from);
        send_series_style(rec, "plots/error", &names, &ERROR_COLORS, path)?;
    }
    let errors = error_series(&analysis.tip_error_m);
    let errors: Vec<&[f64]> = errors.iter().map(Vec::as_slice).collect();
    send_series(rec, "plots/error", tl, td, &errors, path, tips_from)?;
    Ok(())
}

/// The series of `plots/error` (and, prefixed `calibrated_`, of
/// `plots/error/calibrated`), in the order of its rows.
pub(super) const ERROR_SERIES: [&str; 4] = ["x", "y", "z", "norm"];
const ERROR_COLORS: [[u8; 3]; 4] = [AXIS_COLORS[0], AXIS_COLORS[1], AXIS_COLORS[2], [235, 235, 235]];
/// The tracked and the modelled tip, in the 3D view and the plots.
pub(super) const RED: [u8; 3] = [255, 80, 80];
pub(super) const CYAN: [u8; 3] = [80, 220, 255];

/// Tip errors (tracked − model, m) as the series of [`ERROR_SERIES`], mm.
pub(super) fn error_series(error_m: &[Vector3<f64>]) -> [Vec<f64>; 4] {
    let axis = |i: usize| error_m.iter().map(|e| e[i] * 1e3).collect();
    [
        axis(0),
        axis(1),
        axis(2),
        error_m.iter().map(|e| e.norm() * 1e3).collect(),
    ]
}
