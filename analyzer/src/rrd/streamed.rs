//! The replay of a log too long to hold in memory, written as the analysis
//! hands it over: the session runs the two streamed passes of
//! [`crate::stream`] (the registration, then the samples as they are read)
//! and gives each sample to a [`StreamedReplay`], which sends them to Rerun in
//! windows of [`WINDOW_JOINTS`] joint samples through the same [`log_replay`]
//! as a whole replay. Memory stays at a window, the error accumulators and
//! the tip paths (24 bytes per tracked sample), whatever the log's length.

use super::rerun;
use std::path::Path;

use nalgebra::{Isometry3, Vector3};

use cannula_model::calibration::CalibratedArm;

use super::calibrated::{self, BackboneClock, CalibratedRows};
use super::file::RrdFile;
use super::{CYAN, Framing, RED, RrdError, Window, err, log_replay, mm, path_strip, send_blueprint};
use crate::AnalyzeError;
use crate::analysis::{Align, Association};
use crate::frames::{LogData, Sample};
use crate::metrics::LogAnalysis;
use crate::stream::merge::Effective;
use crate::stream::{Associated, Registered};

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

/// The calibrated model of a streamed replay: its effective joints computed
/// forward over the joint stream (for the backbones), the window's rows and
/// the whole tip path, mm.
struct Calibrated<'a> {
    cal: &'a CalibratedArm,
    effective: Effective<'a>,
    clock: BackboneClock,
    rows: CalibratedRows,
    path_mm: Vec<[f32; 3]>,
}

/// A streamed replay being written: the window being filled, and what the
/// whole replay keeps. [`StreamedReplay::open`], then the samples as the
/// second pass measures them, then [`StreamedReplay::finish`].
pub struct StreamedReplay<'a> {
    file: RrdFile,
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
    calibrated: Option<Calibrated<'a>>,
    failed: Option<RrdError>,
}

impl std::fmt::Debug for StreamedReplay<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StreamedReplay")
            .field("rrd_path", &self.file.path())
            .field("windows_sent", &self.windows_sent)
            .finish_non_exhaustive()
    }
}

impl<'a> StreamedReplay<'a> {
    /// Opens `rrd_path` for the log `registered` (the first pass's result)
    /// and sends the blueprint; with `calibrated`, its model is drawn beside
    /// the nominal one ([`StreamedReplay::calibrated_tip`]).
    pub fn open(
        rrd_path: &Path,
        registered: &Registered,
        calibrated: Option<&'a CalibratedArm>,
    ) -> Result<StreamedReplay<'a>, RrdError> {
        let file = RrdFile::create(rrd_path, "cannula")?;
        let rec = file.rec();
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
            rec,
            &registered.data.robot,
            &Framing::of_spans(registered.time_spans_ns, tip_box, registered.data.arm),
            rrd_path,
        )?;
        if calibrated.is_some() {
            calibrated::send_statics(rec, registered.data.arm, rrd_path)?;
        }
        Ok(StreamedReplay {
            file,
            // The first pass's log holds no samples: the window fills it.
            data: registered.data.clone(),
            association: Association::default(),
            tracked: Vec::new(),
            error_m: Vec::new(),
            base_from_reference: registered.base_from_reference,
            align: registered.align,
            carried: None,
            statics_sent: false,
            windows_sent: 0,
            tracked_path: Vec::new(),
            model_path: Vec::new(),
            calibrated: calibrated.map(|cal| Calibrated {
                cal,
                effective: Effective::new(cal),
                clock: BackboneClock::default(),
                rows: CalibratedRows::default(),
                path_mm: Vec::new(),
            }),
            failed: None,
        })
    }

    /// A joint sample of the second pass.
    pub fn joints(&mut self, s: &Sample) {
        if let Sample::Joints { t_ns, log_t_ns, q, all } = s {
            self.data.joint_t_ns.push(*t_ns);
            self.data.joint_log_t_ns.push(*log_t_ns);
            self.data.joint_q.push(q);
            self.data.all_arms_q.push(all);
            if let Some(c) = &mut self.calibrated {
                // The calibrated backbone at this sample: its effective
                // joints a delay earlier (the delay is ≥ 0, so they are in).
                c.effective.push(*t_ns, q);
                if c.clock.draws(*log_t_ns) {
                    c.rows.backbone_log_t.push(*log_t_ns);
                    c.rows.backbone_t.push(*t_ns);
                    c.rows.backbone_q.extend(c.effective.at(*t_ns));
                }
                c.effective.prune(*t_ns);
            }
            if self.data.joint_t_ns.len() >= WINDOW_JOINTS {
                self.send();
            }
        }
    }

    /// An associated tip of the second pass, `tracked` registered.
    pub fn tip(&mut self, a: &Associated, tracked: &Isometry3<f64>) {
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

    /// An associated tip of the calibrated model (its sensor), `tracked`
    /// registered by the calibration.
    pub fn calibrated_tip(&mut self, a: &Associated, tracked: &Isometry3<f64>) {
        if let Some(c) = &mut self.calibrated {
            let model = mm(&a.model.translation.vector);
            c.rows.tip_log_t.push(a.log_t_ns);
            c.rows.tip_t.push(a.t_ns);
            c.rows.model_mm.push(model);
            c.rows
                .error_m
                .push(tracked.translation.vector - a.model.translation.vector);
            c.path_mm.push(model);
        }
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
        if let Err(e) = log_replay(self.file.rec(), &self.data, &analysis, None, &window, self.file.path()) {
            self.failed = Some(e);
        }
        if let Some(c) = &mut self.calibrated
            && let Err(e) = c.rows.send(self.file.rec(), &self.data, c.cal, self.file.path())
        {
            self.failed = Some(e);
        }
        // The recording's queue to its file grows while the passes outrun the
        // encoder: waiting for it every few windows keeps memory flat.
        self.windows_sent += 1;
        if self.windows_sent.is_multiple_of(FLUSH_EVERY_WINDOWS)
            && let Err(e) = self.file.rec().flush_blocking()
        {
            self.failed = Some(err(self.file.path())(e.to_string()));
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

impl StreamedReplay<'_> {
    /// Sends the last window, the whole tip paths and `table_markdown` (in
    /// `errors/table`), and waits for the file to be written.
    pub fn finish(mut self, table_markdown: &str) -> Result<(), RrdError> {
        self.send();
        if let Some(e) = self.failed.take() {
            return Err(e);
        }
        // The path owned here: the error closures outlive `rec`'s borrow of the file.
        let rrd_path = self.file.path().to_owned();
        let (rec, e) = (self.file.rec(), err(&rrd_path));
        let re = |r: Result<(), rerun::RecordingStreamError>| r.map_err(|x| e(x.to_string()));
        // The two paths are the whole log's: the largest things a streamed
        // replay holds. Each is handed over (not copied), and written out before
        // the next is built, so the peak holds one path and its chunk, not four.
        for (entity, path, color) in [
            ("world/tip/tracked_path", std::mem::take(&mut self.tracked_path), RED),
            ("world/tip/model_path", std::mem::take(&mut self.model_path), CYAN),
        ] {
            re(rec.log_static(entity, &path_strip(path, color)))?;
            rec.flush_blocking().map_err(|x| e(x.to_string()))?;
        }
        if let Some(c) = self.calibrated.as_mut() {
            calibrated::send_path(rec, std::mem::take(&mut c.path_mm), &rrd_path)?;
            rec.flush_blocking().map_err(|x| e(x.to_string()))?;
        }
        re(rec.log_static(
            "errors/table",
            &rerun::TextDocument::new(table_markdown.to_owned()).with_media_type(rerun::MediaType::markdown()),
        ))?;
        self.file.finish()
    }
}
