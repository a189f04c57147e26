//! Rerun export: a replayed log (tracked vs modelled tip, the arms' shapes,
//! the errors, time series and the error table) and a workspace point cloud,
//! written as `.rrd` files with a blueprint that opens on a 3D view beside the plots.
//!
//! Entities (mm in the 3D view; the base frame is `world`):
//! - `world/major_cannula` and `world/arm{j}/backbone` (each arm the log's joints name) from 10 mm before the
//!   major cannula's end (the 3D view frames the distal region), `world/reference` (frame axes)
//! - `world/tip/tracked`, `world/tip/model` (current point) and `…_path` (whole trajectory)
//! - `world/tip/error` (segment from model to tracked), `world/arm{j}/tip_frame`
//! - plots, each entity's series in one row of scalars (one pair of time columns for all of them;
//!   the series' names and colours in its static `SeriesLines`): `plots/tip/{x,y,z}` (tracked,
//!   model), `plots/error` (x, y, z, norm), `plots/joints/arm{j}/{mm,deg}` (the arm's joints shown
//!   in that unit, `{joint}_{unit}`)
//! - `errors/table` (Markdown)
//! - with a calibration: `world/tip/calibrated{,_path}`, `world/arm{j}/calibrated_backbone`,
//!   `plots/tip/{x,y,z}/calibrated`, `plots/error/calibrated` (`calibrated_{x,y,z,norm}`)
//!
//! Timelines: `log_time` (recorder receive time) and `device_time` (message stamps).

use std::path::Path;

use cannula_model::calibration::CalibratedArm;
use cannula_model::{Robot, WorkspaceSampling, for_each_sample};
use nalgebra::{Isometry3, Point3, Vector3};
pub use rerun::RecordingStream;
use rerun::RecordingStreamBuilder;

use crate::frames::LogData;
use crate::metrics::LogAnalysis;

/// rerun's SDK under the names the umbrella crate `rerun` gives it (its
/// prelude), for what this module uses; the umbrella crate itself is not a
/// dependency (the workspace's Cargo.toml says why).
pub(crate) mod rerun {
    pub use re_sdk::log::TimeColumn;
    pub use re_sdk::*;
    pub use re_sdk_types::archetypes::{
        Arrows3D, LineStrips3D, Points3D, Scalars, SeriesLines, TextDocument, Transform3D, ViewCoordinates,
    };
    pub use re_sdk_types::blueprint;
    pub use re_sdk_types::components::{Color, MediaType};
    pub use re_sdk_types::datatypes::Quaternion;

    pub mod external {
        pub use re_sdk::external::*;
        pub use re_sdk_types;
    }
}

mod arms;
mod blueprint;
mod calibrated;
mod file;
mod send;
mod streamed;
mod tip;
use arms::log_arms;
pub use blueprint::Framing;
use blueprint::send_blueprint;
pub use streamed::{StreamedReplay, StreamedReplayError};
use tip::{CYAN, ERROR_SERIES, RED, TipRows, error_series, log_tip, log_tip_plots};

/// Errors of Rerun export.
#[derive(Debug, thiserror::Error)]
#[error("writing {path}: {reason}")]
pub struct RrdError {
    pub path: String,
    pub reason: String,
}

const MM: f32 = 1e3;
const SAMPLES_PER_BEND: usize = 6;
/// Backbones are drawn at most this often (25 Hz of log time): between two, a
/// bend moves about a degree at the protocols' speeds, which nothing on screen
/// shows, and the joint-rate streams (100 Hz) would cost four times the rows.
const BACKBONE_PERIOD_NS: i64 = 40_000_000;

/// The joint samples whose backbone is drawn: the first of each
/// [`BACKBONE_PERIOD_NS`] of log time. Decided per sample from its predecessor
/// alone, so a live view sending the log in windows draws the same ones.
fn backbone_samples(log_t: &[i64]) -> Vec<usize> {
    let mut clock = calibrated::BackboneClock::default();
    (0..log_t.len()).filter(|&i| clock.draws(log_t[i])).collect()
}

/// How much of the major cannula, and of the arms inside it, a replay draws:
/// its last 10 mm. Inside it the arms run straight along the axis; drawn
/// whole, the 330 mm of tube set the 3D view's framing, and the 40 mm the
/// experiment is about were a few pixels at its top.
const SHOWN_INSIDE_M: f64 = 0.010;

/// Where (base z, m) a replay starts drawing the tool.
fn shown_from_z_m(robot: &Robot) -> f64 {
    (robot.tool.l_s_m - SHOWN_INSIDE_M).max(0.0)
}

/// The part of a backbone at or above `from_z_m` (base frame), mm, the cut
/// interpolated on the segment that crosses it. A backbone wholly below it
/// (an arm drawn back into the tube) keeps its last point.
fn distal_part(points: &[Point3<f64>], from_z_m: f64) -> Vec<[f32; 3]> {
    let Some(first) = points.iter().position(|p| p.z >= from_z_m) else {
        return points.last().map(|p| vec![mm(&p.coords)]).unwrap_or_default();
    };
    let mut out = Vec::with_capacity(points.len() - first + 1);
    if first > 0 {
        let (a, b) = (points[first - 1], points[first]);
        let w = (from_z_m - a.z) / (b.z - a.z);
        out.push(mm(&(a.coords + (b.coords - a.coords) * w)));
    }
    out.extend(points[first..].iter().map(|p| mm(&p.coords)));
    out
}

fn mm(p: &Vector3<f64>) -> [f32; 3] {
    [p.x as f32 * MM, p.y as f32 * MM, p.z as f32 * MM]
}

fn err(path: &Path) -> impl Fn(String) -> RrdError + '_ {
    move |reason| RrdError {
        path: path.display().to_string(),
        reason,
    }
}

/// A frame's axes: x red, y green, z blue (the frames' arrows and the error plots' x, y, z).
const AXIS_COLORS: [[u8; 3]; 3] = [[230, 60, 60], [60, 200, 60], [60, 90, 230]];

fn rgb([r, g, b]: [u8; 3]) -> rerun::Color {
    rerun::Color::from_rgb(r, g, b)
}

/// The axes of the frame `iso` (base frame, m) as arrows `length_mm` long.
fn frame_arrows(iso: &Isometry3<f64>, length_mm: f32) -> rerun::Arrows3D {
    let o = mm(&iso.translation.vector);
    let axes = [Vector3::x(), Vector3::y(), Vector3::z()].map(|a| {
        let v = iso.rotation * a * length_mm as f64;
        [v.x as f32, v.y as f32, v.z as f32]
    });
    rerun::Arrows3D::from_vectors(axes)
        .with_origins([o, o, o])
        .with_colors(AXIS_COLORS.map(rgb))
}

/// A whole trajectory (mm) as one thin line strip (a tip's `…_path`, static).
fn path_strip(points: Vec<[f32; 3]>, color: [u8; 3]) -> rerun::LineStrips3D {
    rerun::LineStrips3D::new([points])
        .with_radii([0.05f32])
        .with_colors([rgb(color)])
}

/// Writes the replay of one analyzed log; `table_markdown` goes in `errors/table`.
/// With `calibrated` (its analysis and model), the calibrated model's tip,
/// backbone and errors go in beside the nominal model's.
pub fn write_replay(
    data: &LogData,
    analysis: &LogAnalysis,
    calibrated: Option<(&LogAnalysis, &CalibratedArm)>,
    table_markdown: &str,
    path: &Path,
) -> Result<(), RrdError> {
    let file = file::RrdFile::create(path, "cannula")?;
    let rec = file.rec();
    send_blueprint(rec, &data.robot, &Framing::of(data, analysis), path)?;
    log_replay(rec, data, analysis, Some(table_markdown), &Window::ALL, path)?;
    if let Some((a, cal)) = calibrated {
        calibrated::log_calibrated(rec, data, a, cal, path)?;
    }
    file.finish()
}

/// Which part of a replay [`log_replay`] sends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    /// Joint-rate rows whose log time is at least this, ns.
    pub from_log_ns: i64,
    /// Tracker-rate rows (associated tips) whose log time is at least this,
    /// ns. Kept apart from `from_log_ns`: a tip received before the last joint
    /// sample may be stamped after it, so it is only associated (and drawn)
    /// by a later pass, which must not skip it.
    pub tips_from_log_ns: i64,
    /// The static entities (major cannula, reference, styles).
    pub statics: bool,
    /// The whole tracked and modelled trajectories as static line strips.
    pub paths: bool,
    /// The registration (`world/reference`): a live view sends it every time,
    /// as it may still change; a streamed replay once.
    pub registration: bool,
}

impl Window {
    /// Everything: a whole replay.
    pub const ALL: Window = Window {
        from_log_ns: i64::MIN,
        tips_from_log_ns: i64::MIN,
        statics: true,
        paths: true,
        registration: true,
    };
}

/// A live stream to a running viewer over gRPC (`rerun+http://HOST:PORT/proxy`),
/// with the replay's blueprint. The same [`log_replay`] then sends to it.
pub fn connect_live(url: &str, robot: &Robot) -> Result<RecordingStream, RrdError> {
    let label = Path::new(url);
    let rec = RecordingStreamBuilder::new("cannula")
        .connect_grpc_opts(url.to_owned())
        .map_err(|e| err(label)(e.to_string()))?;
    send_blueprint(&rec, robot, &Framing::default(), label)?;
    Ok(rec)
}

/// What every part of a replay sends with.
struct Part<'a> {
    rec: &'a RecordingStream,
    data: &'a LogData,
    analysis: &'a LogAnalysis,
    window: &'a Window,
    path: &'a Path,
}

/// Sends the replay of `data` (or the rows of it in `window`) to `rec`: the
/// one code path of `.rrd` files and the live view. `label` names the
/// destination in errors. One part per group of entities the blueprint
/// names: the scene, the arms, the tip in 3D, the tip and error plots.
pub fn log_replay(
    rec: &RecordingStream,
    data: &LogData,
    analysis: &LogAnalysis,
    table_markdown: Option<&str>,
    window: &Window,
    label: &Path,
) -> Result<(), RrdError> {
    let part = Part {
        rec,
        data,
        analysis,
        window,
        path: label,
    };
    log_scene(&part, table_markdown)?;
    let tips = TipRows::of(data, analysis);
    log_tip_plots(&part, &tips)?;
    log_tip(&part, &tips)?;
    log_arms(&part)
}

/// `world` (its axes), `world/major_cannula`, `world/reference` and `errors/table`.
fn log_scene(part: &Part<'_>, table_markdown: Option<&str>) -> Result<(), RrdError> {
    let Part {
        rec,
        data,
        analysis,
        window,
        path,
    } = *part;
    let e = err(path);
    let re = |r: Result<(), rerun::RecordingStreamError>| r.map_err(|x| e(x.to_string()));
    let robot = &data.robot;
    if window.statics {
        re(rec.log_static("world", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP()))?;
        re(rec.log_static(
            "world/major_cannula",
            &rerun::LineStrips3D::new([[
                [0.0, 0.0, shown_from_z_m(robot) as f32 * MM],
                [0.0, 0.0, robot.tool.l_s_m as f32 * MM],
            ]])
            .with_radii([3.57f32])
            .with_colors([rerun::Color::from_unmultiplied_rgba(160, 160, 170, 90)]),
        ))?;
    }
    if window.registration {
        re(rec.log_static("world/reference", &frame_arrows(&analysis.base_from_reference, 10.0)))?;
    }
    if let Some(table) = table_markdown {
        re(rec.log_static(
            "errors/table",
            &rerun::TextDocument::new(table).with_media_type(rerun::MediaType::markdown()),
        ))?;
    }
    Ok(())
}

/// Writes the reachable workspace of every arm as a point cloud (the paper's Fig. 5).
pub fn write_workspace(robot: &Robot, sampling: &WorkspaceSampling, path: &Path) -> Result<usize, RrdError> {
    let e = err(path);
    let file = file::RrdFile::create(path, "cannula-workspace")?;
    let rec = file.rec();
    let re = |r: Result<(), rerun::RecordingStreamError>| r.map_err(|x| e(x.to_string()));
    re(rec.log_static("world", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP()))?;
    let colors = [
        rerun::Color::from_rgb(240, 180, 60),
        rerun::Color::from_rgb(90, 170, 240),
        rerun::Color::from_rgb(150, 220, 120),
    ];
    let mut total = 0;
    for arm in &robot.arms {
        let mut points: Vec<[f32; 3]> = Vec::new();
        for_each_sample(arm, sampling, |_, p: Point3<f64>| points.push(mm(&p.coords)));
        total += points.len();
        re(rec.log_static(
            format!("world/arm{}/workspace", arm.index),
            &rerun::Points3D::new(points)
                .with_radii([0.15f32])
                .with_colors([colors[(arm.index - 1) % 3]]),
        ))?;
        let home = arm
            .kinematics()
            .backbone(&vec![0.0; arm.joints.len()], SAMPLES_PER_BEND);
        re(rec.log_static(
            format!("world/arm{}/home", arm.index),
            &rerun::LineStrips3D::new([home.iter().map(|p| mm(&p.coords)).collect::<Vec<_>>()]).with_radii([0.965f32]),
        ))?;
    }
    file.finish()?;
    Ok(total)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plot_keeps_the_ends_of_each_run_of_equal_values() {
        let v = [1.0, 1.0, 1.0, 2.0, 2.0, 3.0, 3.0, 3.0, 3.0];
        assert_eq!(send::plotted_rows(&[&v], 0), vec![0, 2, 3, 4, 5, 8]);
        // From a window's first row on: that row is kept, whatever its value.
        assert_eq!(send::plotted_rows(&[&v], 1), vec![1, 2, 3, 4, 5, 8]);
        assert_eq!(send::plotted_rows(&[&v], 6), vec![6, 8]);
        // A value that changes every row keeps every row; NaN is never equal.
        assert_eq!(send::plotted_rows(&[&[0.0, 1.0, 2.0]], 0), vec![0, 1, 2]);
        assert_eq!(send::plotted_rows(&[&[f64::NAN; 3]], 0), vec![0, 1, 2]);
        assert!(send::plotted_rows(&[&[]], 0).is_empty());
        assert!(send::plotted_rows(&[], 0).is_empty());
    }

    #[test]
    fn series_that_share_rows_keep_a_row_any_of_them_needs() {
        // One joint moves while the other rests, then the other way round:
        // a row is left out only where both rest.
        let a = [0.0, 1.0, 2.0, 2.0, 2.0, 2.0, 2.0];
        let b = [5.0, 5.0, 5.0, 5.0, 5.0, 6.0, 7.0];
        let both = send::plotted_rows(&[&a, &b], 0);
        assert_eq!(both, vec![0, 1, 2, 4, 5, 6]);
        // Each series' own rows are among them, so each line is drawn as alone.
        for s in [&a[..], &b[..]] {
            assert!(send::plotted_rows(&[s], 0).iter().all(|i| both.contains(i)));
        }
        // The shorter series sets the rows.
        assert_eq!(send::plotted_rows(&[&a, &b[..3]], 0), vec![0, 1, 2]);
    }

    #[test]
    fn the_backbone_is_cut_where_the_drawing_starts() {
        // Straight up the axis to 330 mm, then out sideways.
        let p = |x: f64, z: f64| Point3::new(x, 0.0, z);
        let points = [p(0.0, 0.0), p(0.0, 0.330), p(0.005, 0.340)];
        let cut = distal_part(&points, 0.320);
        assert_eq!(cut.len(), 3);
        assert_eq!(cut[0], [0.0, 0.0, 320.0]);
        assert_eq!(cut[2], [5.0, 0.0, 340.0]);
        // Across the bend: interpolated on the crossing segment.
        let cut = distal_part(&points, 0.335);
        assert_eq!(cut.len(), 2);
        assert!(
            (cut[0][0] - 2.5).abs() < 1e-4 && (cut[0][2] - 335.0).abs() < 1e-3,
            "{cut:?}"
        );
        // Wholly inside: the last point only.
        assert_eq!(distal_part(&points, 0.5), vec![[5.0, 0.0, 340.0]]);
    }
}
