//! The replay of a log too long to hold in memory: the two streamed passes of
//! [`crate::stream`] (the registration, then the samples as they are read), sent to Rerun in windows of [`WINDOW_JOINTS`] joint samples
//! through the same [`log_replay`] as a whole replay. Memory stays at a
//! window, the error accumulators and the tip paths (24 bytes per tracked
//! sample), whatever the log's length.

use std::path::Path;

use nalgebra::{Isometry3, Vector3};

use super::{Framing, RrdError, Window, err, log_replay, mm, open, send_blueprint};
use crate::analysis::{Align, Association};
use crate::frames::{LogData, ReadOptions, Sample};
use crate::metrics::{ErrorRow, LogAnalysis};
use crate::stream::{Associated, Registered, measure, register, robot_for};
use crate::{AnalyzeError, table};

/// Joint samples per window sent to Rerun.
const WINDOW_JOINTS: usize = 4096;
/// Windows between two waits for the recording's file writer.
const FLUSH_EVERY_WINDOWS: usize = 4;

/// Errors of a streamed replay: reading and analysis, or writing the .rrd.
#[derive(Debug, thiserror::Error)]
pub enum StreamedReplayError {
    #[error(transparent)]
    Analyze(#[from] AnalyzeError),
    #[error(transparent)]
    Rrd(#[from] RrdError),
}

/// The window being filled, and what the whole replay keeps.
struct Windows<'a> {
    rec: &'a rerun::RecordingStream,
    rrd_path: &'a Path,
    /// Joint and tip samples of the window (no other fields change).
    data: LogData,
    association: Association,
    tracked: Vec<Isometry3<f64>>,
    error_m: Vec<Vector3<f64>>,
    /// Set once the first pass has registered the log.
    base_from_reference: Isometry3<f64>,
    align: Align,
    /// The window's first joint sample is the last one of the window before,
    /// already sent: it only decides which backbone comes next.
    carried: Option<i64>,
    statics_sent: bool,
    windows_sent: usize,
    /// The whole tracked and modelled tip paths, mm.
    tracked_path: Vec<[f32; 3]>,
    model_path: Vec<[f32; 3]>,
    failed: Option<RrdError>,
}

impl Windows<'_> {
    fn joints(&mut self, s: &Sample) {
        if let Sample::Joints { t_ns, log_t_ns, q, all } = s {
            self.data.joint_t_ns.push(*t_ns);
            self.data.joint_log_t_ns.push(*log_t_ns);
            self.data.joint_q.push(q);
            self.data.all_arms_q.push(all);
            if self.data.joint_t_ns.len() >= WINDOW_JOINTS {
                self.send();
            }
        }
    }

    fn tip(&mut self, a: &Associated, tracked: &Isometry3<f64>) {
        let data = &mut self.data;
        self.association.tip_index.push(data.tip_t_ns.len());
        data.tip_t_ns.push(a.t_ns);
        data.tip_log_t_ns.push(a.log_t_ns);
        data.reference_from_tip.push(a.reference_from_tip);
        self.association.t_ns.push(a.t_ns);
        self.association.q.push(&a.q);
        self.association.base_from_tip_model.push(a.model);
        self.tracked.push(*tracked);
        self.error_m
            .push(tracked.translation.vector - a.model.translation.vector);
        self.tracked_path.push(mm(&tracked.translation.vector));
        self.model_path.push(mm(&a.model.translation.vector));
    }

    /// Sends the window and starts the next one from its last joint sample.
    fn send(&mut self) {
        if self.failed.is_some() || self.data.joint_t_ns.is_empty() {
            return;
        }
        let analysis = LogAnalysis {
            association: std::mem::take(&mut self.association),
            align: self.align,
            base_from_reference: self.base_from_reference,
            base_from_tip_tracked: std::mem::take(&mut self.tracked),
            tip_error_m: std::mem::take(&mut self.error_m),
            joint_error: Vec::new(),
            rows: Vec::new(),
            notes: Vec::new(),
        };
        let window = Window {
            from_log_ns: self.carried.map_or(i64::MIN, |t| t.saturating_add(1)),
            tips_from_log_ns: i64::MIN,
            statics: !self.statics_sent,
            paths: false,
            registration: !self.statics_sent,
        };
        if let Err(e) = log_replay(self.rec, &self.data, &analysis, None, &window, self.rrd_path) {
            self.failed = Some(e);
        }
        // The recording's queue to its file grows while the passes outrun the
        // encoder: waiting for it every few windows keeps memory flat.
        self.windows_sent += 1;
        if self.windows_sent.is_multiple_of(FLUSH_EVERY_WINDOWS)
            && let Err(e) = self.rec.flush_blocking()
        {
            self.failed = Some(err(self.rrd_path)(e.to_string()));
        }
        self.statics_sent = true;
        let d = &mut self.data;
        let last = d.joint_t_ns.len() - 1;
        self.carried = Some(d.joint_log_t_ns[last]);
        for v in [&mut d.joint_t_ns, &mut d.joint_log_t_ns] {
            v.drain(..last);
        }
        d.joint_q.drain_front(last);
        d.all_arms_q.drain_front(last);
        d.tip_t_ns.clear();
        d.tip_log_t_ns.clear();
        d.reference_from_tip.clear();
    }
}

/// Writes the replay of `log` to `rrd_path` from two streamed passes, with the
/// entities, timelines and blueprint of [`super::write_replay`]. Returns the
/// log (header, warnings, report) and its error rows; `None` when the log's
/// stamps go backwards, which only the in-memory path sorts.
pub fn write_replay_streamed(
    log: &Path,
    options: &ReadOptions,
    align: Align,
    rrd_path: &Path,
) -> Result<Option<(LogData, Vec<ErrorRow>)>, StreamedReplayError> {
    let options = ReadOptions {
        keep_all_arms: true,
        ..options.clone()
    };
    let (robot, _) = robot_for(log, &options)?;
    let Some(registered) = register(log, &options, align)? else {
        return Ok(None);
    };
    let rec = open(rrd_path, "cannula")?;
    // The box of the tracked tips in the base frame: of the reference-frame
    // box's corners, moved by the registration.
    let tip_box = registered.reference_tip_box_m.and_then(|(lo, hi)| {
        super::blueprint::bounding_box((0..8).map(|k| {
            let corner = Vector3::new(
                if k & 1 == 0 { lo.x } else { hi.x },
                if k & 2 == 0 { lo.y } else { hi.y },
                if k & 4 == 0 { lo.z } else { hi.z },
            );
            (registered.base_from_reference * nalgebra::Point3::from(corner)).coords
        }))
    });
    send_blueprint(
        &rec,
        &robot,
        &Framing::of_spans(registered.time_spans_ns, tip_box),
        rrd_path,
    )?;
    let mut w = Windows {
        rec: &rec,
        rrd_path,
        // The first pass's log holds no samples: the window fills it.
        data: registered.data.clone(),
        association: Association::default(),
        tracked: Vec::new(),
        error_m: Vec::new(),
        base_from_reference: registered.base_from_reference,
        align,
        carried: None,
        statics_sent: false,
        windows_sent: 0,
        tracked_path: Vec::new(),
        model_path: Vec::new(),
        failed: None,
    };
    let w = std::cell::RefCell::new(&mut w);
    let (rows, notes) = measure(
        log,
        &options,
        &registered,
        &mut |s| w.borrow_mut().joints(s),
        &mut |a, tracked| w.borrow_mut().tip(a, tracked),
    )?;
    let w = w.into_inner();
    w.send();
    if let Some(e) = w.failed.take() {
        return Err(e.into());
    }
    let e = err(rrd_path);
    let re = |r: Result<(), rerun::RecordingStreamError>| r.map_err(|x| e(x.to_string()));
    let red = rerun::Color::from_rgb(255, 80, 80);
    let cyan = rerun::Color::from_rgb(80, 220, 255);
    // The two paths are the whole log's: the largest things a streamed
    // replay holds. Each is handed over (not copied), and written out before
    // the next is built, so the peak holds one path and its chunk, not four.
    for (entity, path, color) in [
        ("world/tip/tracked_path", std::mem::take(&mut w.tracked_path), red),
        ("world/tip/model_path", std::mem::take(&mut w.model_path), cyan),
    ] {
        re(rec.log_static(
            entity,
            &rerun::LineStrips3D::new([path])
                .with_radii([0.05f32])
                .with_colors([color]),
        ))?;
        rec.flush_blocking().map_err(|x| e(x.to_string()))?;
    }
    let mut md = Vec::new();
    table::write(&rows, table::Format::Markdown, &mut md).map_err(|x| e(x.to_string()))?;
    re(rec.log_static(
        "errors/table",
        &rerun::TextDocument::new(String::from_utf8_lossy(&md).into_owned())
            .with_media_type(rerun::MediaType::markdown()),
    ))?;
    rec.flush_blocking().map_err(|x| e(x.to_string()))?;
    let Registered { mut data, .. } = registered;
    data.warnings.extend(notes);
    Ok(Some((data, rows)))
}
