//! `cannula report`: one self-contained HTML page (inline SVG, nothing from the
//! network) with each log's Table I rows and the paper's figures: the tip per
//! axis over time (Fig. 10), the tip displacement of FK step runs (Fig. 9), the
//! joints' static-model curves (Fig. 8) and a histogram of the tip error.
//!
//! This module turns an analyzed log into [`Figure`]s in display units (mm,
//! degrees, seconds); [`plot`] draws them with plotters' SVG backend and
//! [`html`] lays out the page.

pub mod build;
pub mod html;
pub mod plot;

use cannula_model::{JointKind, Transmission};

use crate::frames::LogData;
use crate::metrics::{ErrorRow, LogAnalysis, log_label};

/// At most this many points are drawn per line; longer series are decimated
/// (the minimum and maximum of each bucket are kept, so peaks stay).
pub const MAX_POINTS_PER_LINE: usize = 1200;

/// At most this many dots are drawn per scatter (every k-th sample).
pub const MAX_DOTS: usize = 400;

/// Bins of the tip-error histogram.
const HISTOGRAM_BINS: usize = 40;

/// How a line is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mark {
    Line,
    Dots,
}

/// What a line shows, which fixes its colour and legend name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Tracked,
    Model,
    Calibrated,
    /// Histogram bars.
    Count,
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Role::Tracked => "tracked",
            Role::Model => "model",
            Role::Calibrated => "calibrated",
            Role::Count => "samples",
        }
    }
}

/// One drawn series, in display units.
#[derive(Debug, Clone, PartialEq)]
pub struct Line {
    pub role: Role,
    pub mark: Mark,
    pub points: Vec<(f64, f64)>,
    /// Points before decimation.
    pub samples: usize,
}

/// What a figure is.
#[derive(Debug, Clone, PartialEq)]
pub enum FigureKind {
    /// Lines or dots over x.
    Xy(Vec<Line>),
    /// Bars: (bin start, bin end, count).
    Histogram(Vec<(f64, f64, u64)>),
}

/// One plot of a log's section.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// Stable name (`tip-x`, `displacement`, `static-distal`, `error-histogram`),
    /// written into the page as `data-plot`.
    pub id: String,
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub kind: FigureKind,
}

/// Everything the page shows of one log.
#[derive(Debug, Clone, PartialEq)]
pub struct LogReport {
    /// The file name, as in tables.
    pub label: String,
    pub path: String,
    pub protocol: String,
    pub arm: usize,
    pub duration_s: f64,
    pub rows: Vec<ErrorRow>,
    /// Which model the rows are of: `nominal` or `calibrated`.
    pub rows_model: &'static str,
    /// With a calibration, the nominal model's rows, drawn beside `rows`
    /// with the change; empty otherwise.
    pub nominal_rows: Vec<ErrorRow>,
    pub figures: Vec<Figure>,
    /// Things a reader should know (decimation, missing figures).
    pub notes: Vec<String>,
}

/// Keeps at most `max` points of `points` (sorted by x): in each of `max / 2`
/// buckets, the points with the smallest and largest y, in x order.
pub fn decimate(points: &[(f64, f64)], max: usize) -> Vec<(f64, f64)> {
    if points.len() <= max || max < 2 {
        return points.to_vec();
    }
    let buckets = max / 2;
    let size = points.len().div_ceil(buckets);
    let mut out = Vec::with_capacity(2 * buckets);
    for chunk in points.chunks(size) {
        let (mut lo, mut hi) = (0, 0);
        for (i, p) in chunk.iter().enumerate() {
            if p.1 < chunk[lo].1 {
                lo = i;
            }
            if p.1 > chunk[hi].1 {
                hi = i;
            }
        }
        out.push(chunk[lo.min(hi)]);
        if lo != hi {
            out.push(chunk[lo.max(hi)]);
        }
    }
    out
}

/// Every `k`-th point, so that at most `max` remain (for dots, where the
/// order carries no meaning but the density does).
fn thin(points: &[(f64, f64)], max: usize) -> Vec<(f64, f64)> {
    let step = points.len().div_ceil(max.max(1)).max(1);
    points.iter().step_by(step).copied().collect()
}

fn line(role: Role, mark: Mark, points: Vec<(f64, f64)>) -> Line {
    let samples = points.len();
    let points = match mark {
        Mark::Line => decimate(&points, MAX_POINTS_PER_LINE),
        Mark::Dots => thin(&points, MAX_DOTS),
    };
    Line {
        role,
        mark,
        points,
        samples,
    }
}

/// The tip's bins: `HISTOGRAM_BINS` equal bins from 0 to the largest value.
pub fn histogram(values: &[f64], bins: usize) -> Vec<(f64, f64, u64)> {
    let top = values.iter().copied().filter(|v| v.is_finite()).fold(0.0f64, f64::max);
    let width = if top > 0.0 {
        top / bins as f64
    } else {
        1.0 / bins as f64
    };
    let mut counts = vec![0u64; bins.max(1)];
    for v in values.iter().copied().filter(|v| v.is_finite()) {
        let i = ((v / width) as usize).min(counts.len() - 1);
        counts[i] += 1;
    }
    counts
        .into_iter()
        .enumerate()
        .map(|(i, c)| (i as f64 * width, (i + 1) as f64 * width, c))
        .collect()
}

/// The report of one log: `nominal` is its analysis with the robot file's
/// model, `calibrated` the same log with a calibrated one; `rows` are the
/// table rows shown (those of the calibrated model when there is one).
pub fn log_report(
    data: &LogData,
    nominal: &LogAnalysis,
    calibrated: Option<&LogAnalysis>,
    rows: Vec<ErrorRow>,
) -> LogReport {
    let primary = calibrated.unwrap_or(nominal);
    let t0 = data.start_ns;
    let seconds =
        |a: &LogAnalysis| -> Vec<f64> { a.association.t_ns.iter().map(|&t| (t - t0) as f64 * 1e-9).collect() };
    let t = seconds(primary);
    let tracked_mm: Vec<[f64; 3]> = primary
        .base_from_tip_tracked
        .iter()
        .map(|p| (p.translation.vector * 1e3).into())
        .collect();
    let model_mm = |a: &LogAnalysis| -> Vec<[f64; 3]> {
        a.association
            .base_from_tip_model
            .iter()
            .map(|p| (p.translation.vector * 1e3).into())
            .collect()
    };
    let nominal_model = model_mm(nominal);
    let nominal_t = seconds(nominal);
    let calibrated_model = calibrated.map(model_mm);

    let mut figures = Vec::new();
    for (axis, name) in ["x", "y", "z"].into_iter().enumerate() {
        let series =
            |t: &[f64], p: &[[f64; 3]]| -> Vec<(f64, f64)> { t.iter().zip(p).map(|(&t, p)| (t, p[axis])).collect() };
        let mut lines = vec![
            line(Role::Tracked, Mark::Line, series(&t, &tracked_mm)),
            line(Role::Model, Mark::Line, series(&nominal_t, &nominal_model)),
        ];
        if let Some(c) = &calibrated_model {
            lines.push(line(Role::Calibrated, Mark::Line, series(&t, c)));
        }
        figures.push(Figure {
            id: format!("tip-{name}"),
            title: format!("tip {} (Fig. 10)", name.to_uppercase()),
            x_label: "time (s)".into(),
            y_label: format!("{} (mm)", name.to_uppercase()),
            kind: FigureKind::Xy(lines),
        });
    }
    let protocol = data.metadata.as_ref().map(|m| m.protocol.clone()).unwrap_or_default();
    if protocol.starts_with("fk-") {
        let displacement = |t: &[f64], p: &[[f64; 3]]| -> Vec<(f64, f64)> {
            let Some(first) = p.first() else { return Vec::new() };
            t.iter()
                .zip(p)
                .map(|(&t, p)| {
                    let d: f64 = (0..3).map(|i| (p[i] - first[i]).powi(2)).sum();
                    (t, d.sqrt())
                })
                .collect()
        };
        let mut lines = vec![
            line(Role::Tracked, Mark::Line, displacement(&t, &tracked_mm)),
            line(Role::Model, Mark::Line, displacement(&nominal_t, &nominal_model)),
        ];
        if let Some(c) = &calibrated_model {
            lines.push(line(Role::Calibrated, Mark::Line, displacement(&t, c)));
        }
        figures.push(Figure {
            id: "displacement".into(),
            title: format!("tip displacement of the {protocol} steps (Fig. 9)"),
            x_label: "time (s)".into(),
            y_label: "|p − p₀| (mm)".into(),
            kind: FigureKind::Xy(lines),
        });
    }
    let mut notes = Vec::new();
    figures.extend(static_curves(data, nominal, calibrated, &mut notes));
    let errors_mm: Vec<f64> = primary.tip_error_m.iter().map(|e| e.norm() * 1e3).collect();
    figures.push(Figure {
        id: "error-histogram".into(),
        title: format!("tip error, {} samples", errors_mm.len()),
        x_label: "|tracked − model| (mm)".into(),
        y_label: "samples".into(),
        kind: FigureKind::Histogram(histogram(&errors_mm, HISTOGRAM_BINS)),
    });
    let longest = figures
        .iter()
        .filter_map(|f| match &f.kind {
            FigureKind::Xy(lines) => lines.iter().map(|l| l.samples).max(),
            FigureKind::Histogram(_) => None,
        })
        .max()
        .unwrap_or(0);
    if longest > MAX_POINTS_PER_LINE {
        notes.push(format!(
            "lines of up to {longest} samples are drawn with at most {MAX_POINTS_PER_LINE} points each \
             (each bucket's lowest and highest value; dots: every k-th); the tables use every sample"
        ));
    }
    LogReport {
        label: log_label(data),
        path: data.path.display().to_string(),
        protocol,
        arm: data.arm,
        duration_s: t.last().copied().unwrap_or(0.0),
        rows,
        rows_model: if calibrated.is_some() { "calibrated" } else { "nominal" },
        nominal_rows: if calibrated.is_some() {
            nominal.rows.clone()
        } else {
            Vec::new()
        },
        figures,
        notes,
    }
}

/// Fig. 8: each joint that moved, against its drive (tendon stroke or screw
/// travel): the static model's value, the value recovered from the tracker,
/// and the calibrated model's effective joint.
fn static_curves(
    data: &LogData,
    nominal: &LogAnalysis,
    calibrated: Option<&LogAnalysis>,
    notes: &mut Vec<String>,
) -> Vec<Figure> {
    let arm = &data.robot.arms[data.arm - 1];
    let q = &nominal.association.q;
    let mut out = Vec::new();
    for (j, joint) in arm.joints.iter().enumerate() {
        let (lo, hi) = q
            .iter()
            .filter_map(|v| v.get(j))
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
                (lo.min(v), hi.max(v))
            });
        let moved = match joint.kind {
            JointKind::Insertion => hi - lo > 1e-4,
            _ => hi - lo > 0.5f64.to_radians(),
        };
        if !moved {
            continue;
        }
        let chain = &joint.actuation;
        let drive_mm = |v: f64| chain.drive_from_joint(v) * 1e3;
        let shown = |v: f64| joint.kind.to_display(v);
        let mut model: Vec<(f64, f64)> = q.iter().map(|v| (drive_mm(v[j]), shown(v[j]))).collect();
        model.sort_by(|a, b| a.0.total_cmp(&b.0));
        let tracked: Vec<(f64, f64)> = q
            .iter()
            .zip(&nominal.joint_error)
            .filter_map(|(v, e)| e.get(j).copied().flatten().map(|e| (drive_mm(v[j]), shown(v[j] + e))))
            .collect();
        if tracked.is_empty() {
            notes.push(format!(
                "{}: no joint value could be recovered from the tracker, so it has no static-model figure",
                joint.name
            ));
            continue;
        }
        let mut lines = vec![
            line(Role::Tracked, Mark::Dots, tracked),
            line(Role::Model, Mark::Line, model),
        ];
        if let Some(c) = calibrated
            && c.association.q.len() == q.len()
        {
            let points = q
                .iter()
                .zip(&c.association.q)
                .filter_map(|(v, e)| e.get(j).map(|&e| (drive_mm(v[j]), shown(e))))
                .collect();
            // In time order: the calibrated model's hysteresis loops.
            lines.push(line(Role::Calibrated, Mark::Line, points));
        }
        let drive = match chain.transmission {
            Transmission::LeadScrew { .. } => "screw travel (mm)",
            _ => "tendon stroke (mm)",
        };
        out.push(Figure {
            id: format!("static-{}", joint.name),
            title: format!("{} static model (Fig. 8)", joint.name),
            x_label: drive.into(),
            y_label: format!("{} ({})", joint.name, joint.kind.display_unit()),
            kind: FigureKind::Xy(lines),
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimation_keeps_every_bucket_extreme_and_the_order() {
        // A sine with one spike: the spike and the sine's extremes survive.
        let mut points: Vec<(f64, f64)> = (0..10_000)
            .map(|i| {
                let x = i as f64 * 1e-3;
                (x, (x * 3.0).sin())
            })
            .collect();
        points[4321].1 = 7.5;
        let kept = decimate(&points, 200);
        assert!(kept.len() <= 200);
        assert!(kept.windows(2).all(|w| w[0].0 < w[1].0));
        assert!(kept.contains(&points[4321]));
        let min = kept.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
        assert!((min + 1.0).abs() < 1e-3, "the sine's minimum −1 is kept, got {min}");
        assert_eq!(decimate(&points[..50], 200), points[..50].to_vec());
    }

    #[test]
    fn histogram_counts_every_finite_value_once() {
        let values: Vec<f64> = (0..1000).map(|i| i as f64 / 10.0).chain([f64::NAN]).collect();
        let bins = histogram(&values, 10);
        assert_eq!(bins.len(), 10);
        assert_eq!(bins.iter().map(|b| b.2).sum::<u64>(), 1000);
        // 0..99.9 in 10 bins of 9.99: about 100 each; the top value lands in the last.
        assert!(bins.iter().all(|b| (99..=101).contains(&b.2)), "{bins:?}");
        assert!((bins[9].1 - 99.9).abs() < 1e-9);
    }
}
