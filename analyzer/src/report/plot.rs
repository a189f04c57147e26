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

    /// The value of attribute `name` in an SVG element's text.
    fn attr(element: &str, name: &str) -> Option<f64> {
        element
            .split(&format!(" {name}=\""))
            .nth(1)?
            .split('"')
            .next()?
            .parse()
            .ok()
    }

    /// The bars: every rect in the count colour, with a height, as
    /// (x, height) in x order.
    fn bars(svg: &str) -> Vec<(f64, f64)> {
        let c = colour(Role::Count);
        let fill = format!("#{:02X}{:02X}{:02X}", c.0, c.1, c.2);
        let mut out: Vec<(f64, f64)> = svg
            .split("<rect")
            .skip(1)
            .map(|r| r.split('>').next().unwrap_or(""))
            .filter(|r| r.to_ascii_uppercase().contains(&fill))
            .filter_map(|r| Some((attr(r, "x")?, attr(r, "height")?)))
            .filter(|&(_, h)| h > 0.0)
            .collect();
        out.sort_by(|a, b| a.0.total_cmp(&b.0));
        out
    }

    #[test]
    fn a_histogram_draws_one_bar_per_bin() {
        let bins = super::super::histogram(&[0.1, 0.2, 0.2, 0.9], 4);
        let counts: Vec<u64> = bins.iter().map(|b| b.2).filter(|&n| n > 0).collect();
        assert!(counts.iter().any(|&n| n > 1), "samples share a bin: {bins:?}");
        let svg = svg(&figure(FigureKind::Histogram(bins.clone()))).unwrap();
        // One bar per non-empty bin, each as tall as its count (the frame's
        // rects are in other colours, and an empty bin has no height).
        let drawn = bars(&svg);
        assert_eq!(drawn.len(), counts.len(), "{drawn:?} for {bins:?}");
        let unit = drawn[0].1 / counts[0] as f64;
        for ((_, h), n) in drawn.iter().zip(&counts) {
            assert!(
                (h / unit - *n as f64).abs() < 0.05,
                "bar of {h} px for a count of {n}: {drawn:?}"
            );
        }
        // Two bins of one sample each draw two bars of one height.
        let fewer = svg_of_bins(&[(0.0, 0.5, 1), (0.5, 1.0, 1)]);
        assert_eq!(bars(&fewer).len(), 2);
    }

    fn svg_of_bins(bins: &[(f64, f64, u64)]) -> String {
        svg(&figure(FigureKind::Histogram(bins.to_vec()))).unwrap()
    }

    /// An empty series draws a frame and nothing else; a single point and a
    /// constant series draw each point, inside the plot (a range of zero
    /// width is widened, so no coordinate is NaN or infinite).
    #[test]
    fn empty_and_constant_series_still_draw() {
        for points in [vec![], vec![(1.0, 2.0)], vec![(0.0, 5.0), (1.0, 5.0)]] {
            let n = points.len();
            let svg = svg(&figure(FigureKind::Xy(vec![Line {
                role: Role::Model,
                mark: Mark::Dots,
                points,
                samples: n,
            }])))
            .unwrap();
            assert!(svg.starts_with("<svg") && svg.contains("a &lt;title&gt; &amp; more"));
            assert!(!svg.contains("NaN") && !svg.contains("inf"), "{svg}");
            let dots: Vec<(f64, f64)> = svg
                .split("<circle")
                .skip(1)
                .filter_map(|c| Some((attr(c, "cx")?, attr(c, "cy")?)))
                .collect();
            assert_eq!(dots.len(), n, "{n} points, {} dots", dots.len());
            for (x, y) in dots {
                assert!(
                    (0.0..SIZE.0 as f64).contains(&x) && (0.0..SIZE.1 as f64).contains(&y),
                    "a dot at ({x}, {y}) outside the figure"
                );
            }
        }
    }
}
