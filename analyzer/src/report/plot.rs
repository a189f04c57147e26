//! A [`Figure`] drawn as an SVG string with plotters' SVG backend.

use plotters::prelude::*;

use super::{Figure, FigureKind, Line, Mark, Role};

/// Width and height of every figure, px.
pub const SIZE: (u32, u32) = (560, 300);

fn colour(role: Role) -> RGBColor {
    match role {
        Role::Tracked => RGBColor(0x22, 0x22, 0x22),
        Role::Model => RGBColor(0x1f, 0x77, 0xb4),
        Role::Calibrated => RGBColor(0xe0, 0x6c, 0x00),
        Role::Count => RGBColor(0x4c, 0x72, 0xb0),
    }
}

/// The range `lo..hi` widened by 4 % on each side; a single value gets ±1.
fn padded(lo: f64, hi: f64) -> std::ops::Range<f64> {
    if !lo.is_finite() || !hi.is_finite() {
        return 0.0..1.0;
    }
    let span = hi - lo;
    if span <= 1e-12 * lo.abs().max(1.0) {
        return lo - 1.0..hi + 1.0;
    }
    lo - 0.04 * span..hi + 0.04 * span
}

fn bounds(lines: &[Line]) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let mut b = [f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY];
    for p in lines.iter().flat_map(|l| &l.points) {
        if p.0.is_finite() && p.1.is_finite() {
            b = [b[0].min(p.0), b[1].max(p.0), b[2].min(p.1), b[3].max(p.1)];
        }
    }
    (padded(b[0], b[1]), padded(b[2], b[3]))
}

/// The figure as `<svg>…</svg>`.
pub fn svg(figure: &Figure) -> Result<String, String> {
    let mut out = String::new();
    draw(figure, &mut out).map_err(|e| format!("drawing {}: {e}", figure.id))?;
    Ok(out)
}

type DrawResult = Result<(), Box<dyn std::error::Error>>;

fn draw(figure: &Figure, out: &mut String) -> DrawResult {
    let root = SVGBackend::with_string(out, SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let (x, y) = match &figure.kind {
        FigureKind::Xy(lines) => bounds(lines),
        FigureKind::Histogram(bins) => {
            let top = bins.iter().map(|b| b.1).fold(0.0, f64::max);
            let most = bins.iter().map(|b| b.2).max().unwrap_or(0) as f64;
            (0.0..top.max(1e-9), 0.0..(most * 1.05).max(1.0))
        }
    };
    let mut chart = ChartBuilder::on(&root)
        .caption(&figure.title, ("sans-serif", 15))
        .margin(8)
        .x_label_area_size(36)
        .y_label_area_size(58)
        .build_cartesian_2d(x, y)?;
    chart
        .configure_mesh()
        .x_desc(&figure.x_label)
        .y_desc(&figure.y_label)
        .x_labels(8)
        .y_labels(6)
        .light_line_style(RGBColor(0xee, 0xee, 0xee))
        .label_style(("sans-serif", 11))
        .draw()?;
    match &figure.kind {
        FigureKind::Xy(lines) => {
            for l in lines {
                let c = colour(l.role);
                let drawn = match l.mark {
                    Mark::Line => chart.draw_series(LineSeries::new(l.points.iter().copied(), c.stroke_width(1)))?,
                    Mark::Dots => {
                        chart.draw_series(l.points.iter().map(|&p| Circle::new(p, 2, c.mix(0.5).filled())))?
                    }
                };
                drawn
                    .label(l.role.name())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], c.stroke_width(2)));
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperLeft)
                .background_style(WHITE.mix(0.85))
                .border_style(RGBColor(0xbb, 0xbb, 0xbb))
                .label_font(("sans-serif", 11))
                .draw()?;
        }
        FigureKind::Histogram(bins) => {
            let c = colour(Role::Count);
            chart.draw_series(
                bins.iter()
                    .map(|&(a, b, n)| Rectangle::new([(a, 0.0), (b, n as f64)], c.mix(0.8).filled())),
            )?;
        }
    }
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn figure(kind: FigureKind) -> Figure {
        Figure {
            id: "t".into(),
            title: "a <title> & more".into(),
            x_label: "time (s)".into(),
            y_label: "X (mm)".into(),
            kind,
        }
    }

    #[test]
    fn a_line_is_one_polyline_with_every_point_and_the_title_is_escaped() {
        let points: Vec<(f64, f64)> = (0..100).map(|i| (i as f64, (i as f64).sqrt())).collect();
        let svg = svg(&figure(FigureKind::Xy(vec![Line {
            role: Role::Tracked,
            mark: Mark::Line,
            points,
            samples: 100,
        }])))
        .unwrap();
        assert!(svg.starts_with("<svg"), "{}", &svg[..80]);
        // The mesh is drawn in polylines of two points; the line is the longest.
        let longest = svg
            .split("<polyline")
            .skip(1)
            .map(|p| {
                p.split("points=\"")
                    .nth(1)
                    .unwrap()
                    .split('"')
                    .next()
                    .unwrap()
                    .split_whitespace()
                    .count()
            })
            .max();
        assert_eq!(longest, Some(100));
        assert!(svg.contains("a &lt;title&gt; &amp; more"));
        assert!(!svg.contains("<title>"));
    }

    #[test]
    fn a_histogram_draws_one_bar_per_bin() {
        let bins = super::super::histogram(&[0.1, 0.2, 0.2, 0.9], 4);
        let svg = svg(&figure(FigureKind::Histogram(bins))).unwrap();
        // The background and the plot area are rects too; bins of 0 have no height.
        let bars = svg.matches("<rect").count();
        assert!(bars >= 4, "{bars} rects");
    }

    #[test]
    fn empty_and_constant_series_still_draw() {
        for points in [vec![], vec![(1.0, 2.0)], vec![(0.0, 5.0), (1.0, 5.0)]] {
            let svg = svg(&figure(FigureKind::Xy(vec![Line {
                role: Role::Model,
                mark: Mark::Dots,
                points,
                samples: 0,
            }])));
            assert!(svg.is_ok(), "{svg:?}");
        }
    }
}
