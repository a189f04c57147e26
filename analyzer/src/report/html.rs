//! The report page: a head with the settings, an overview with one row per log
//! (sortable, linking to each log's section), and a section per drawn log
//! with its Table I rows and figures. Self-contained: inline CSS, SVG and a
//! few lines of script, nothing from the network.

use std::fmt::Write as _;

use super::{FigureKind, LogReport, plot};
use crate::metrics::ErrorRow;

/// One row of the overview: a log's whole-log tip errors.
#[derive(Debug, Clone, PartialEq)]
pub struct OverviewRow {
    pub label: String,
    pub path: String,
    pub protocol: String,
    pub arm: usize,
    /// RMSE of x, y, z and the norm, mm.
    pub rmse_mm: [f64; 4],
    pub mae_norm_mm: f64,
    pub max_norm_mm: f64,
    pub samples: u64,
    /// With a calibration (the row is then the calibrated model's), the
    /// nominal model's RMSE of the norm, mm.
    pub nominal_rmse_norm_mm: Option<f64>,
    /// The section's anchor, when the log is drawn.
    pub anchor: Option<String>,
    /// Why the log has no rows, when it could not be analyzed.
    pub problem: Option<String>,
}

impl OverviewRow {
    /// Of a log's rows (the `all` segment's tip rows).
    pub fn of(path: &str, rows: &[ErrorRow]) -> OverviewRow {
        let tip = |axis: &str| {
            rows.iter()
                .find(|r| r.segment == "all" && r.kind == "tip" && r.axis == axis)
        };
        let norm = tip("norm");
        let first = rows.first();
        OverviewRow {
            label: first.map_or_else(|| path.to_owned(), |r| r.log.clone()),
            path: path.to_owned(),
            protocol: first.map(|r| r.protocol.clone()).unwrap_or_default(),
            arm: first.map_or(0, |r| r.arm),
            rmse_mm: ["x", "y", "z", "norm"].map(|a| tip(a).map_or(f64::NAN, |r| r.rmse)),
            mae_norm_mm: norm.map_or(f64::NAN, |r| r.mae),
            max_norm_mm: norm.map_or(f64::NAN, |r| r.max),
            samples: norm.map_or(0, |r| r.samples),
            nominal_rmse_norm_mm: None,
            anchor: None,
            problem: None,
        }
    }

    /// The row of a calibrated model's `rows`, with the nominal model's
    /// RMSE of the norm from `nominal` beside it.
    pub fn compared(path: &str, rows: &[ErrorRow], nominal: &[ErrorRow]) -> OverviewRow {
        OverviewRow {
            nominal_rmse_norm_mm: Some(OverviewRow::of(path, nominal).rmse_norm_mm()),
            ..OverviewRow::of(path, rows)
        }
    }

    /// The tip RMSE used to pick which logs to draw (NaN sorts last).
    pub fn rmse_norm_mm(&self) -> f64 {
        self.rmse_mm[3]
    }
}

/// What the page holds.
#[derive(Debug, Clone)]
pub struct Page<'a> {
    /// How the logs were analyzed (align, joints, model).
    pub settings: String,
    pub overview: &'a [OverviewRow],
    pub sections: &'a [LogReport],
    /// How a large archive was summarized, when it was.
    pub summary: Option<String>,
    /// What could not be read or analyzed.
    pub problems: &'a [String],
}

/// Text escaped for HTML content and attribute values.
pub fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '&' => out.push_str("&amp;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

fn number(v: f64) -> String {
    if v.is_finite() { format!("{v:.3}") } else { "–".into() }
}

const STYLE: &str = "body{font-family:system-ui,sans-serif;margin:1.5em;color:#222;max-width:1800px}\
h1{font-size:1.5em}h2{font-size:1.2em;margin-top:2em;border-top:1px solid #ccc;padding-top:.8em}\
table{border-collapse:collapse;font-size:.85em;margin:.5em 0}\
th,td{padding:.2em .6em;border-bottom:1px solid #e4e4e4;text-align:right}\
th{background:#f4f4f4;cursor:pointer;user-select:none}td.t,th.t{text-align:left}\
.figures{display:flex;flex-wrap:wrap;gap:8px}figure{margin:0}figcaption{font-size:.75em;color:#666}\
.note{color:#8a5a00}.problem{color:#a00}";

/// Clicking a header sorts the table by that column (numbers as numbers).
const SORT_SCRIPT: &str = "document.querySelectorAll('table.sortable th').forEach(function(th,i){\
th.addEventListener('click',function(){var tb=th.closest('table').tBodies[0];\
var asc=th.dataset.asc!=='1';th.dataset.asc=asc?'1':'0';\
var rows=Array.from(tb.rows);rows.sort(function(a,b){\
var x=a.cells[i].dataset.v||a.cells[i].textContent,y=b.cells[i].dataset.v||b.cells[i].textContent;\
var nx=parseFloat(x),ny=parseFloat(y);var c=(isNaN(nx)||isNaN(ny))?x.localeCompare(y):nx-ny;\
return asc?c:-c;});rows.forEach(function(r){tb.appendChild(r);});});});";

/// The page as one HTML document.
pub fn render(page: &Page) -> Result<String, String> {
    let mut h = String::with_capacity(64 * 1024 + page.sections.len() * 256 * 1024);
    h.push_str("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">");
    h.push_str("<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">");
    h.push_str("<title>cannula report</title><style>");
    h.push_str(STYLE);
    h.push_str("</style></head><body>\n<h1>cannula report</h1>\n");
    let _ = writeln!(
        h,
        "<p>{} log(s); {}. Errors in mm (tip) and mm or degrees (joints); the paper's Table I layout.</p>",
        page.overview.len(),
        escape(&page.settings)
    );
    if let Some(s) = &page.summary {
        let _ = writeln!(h, "<p class=\"note\" id=\"summary\">{}</p>", escape(s));
    }
    if !page.problems.is_empty() {
        h.push_str("<details open><summary class=\"problem\">problems</summary><ul>");
        for p in page.problems {
            let _ = write!(h, "<li class=\"problem\">{}</li>", escape(p));
        }
        h.push_str("</ul></details>\n");
    }
    if page.overview.len() > 1 {
        overview(&mut h, page.overview);
    }
    for (i, section) in page.sections.iter().enumerate() {
        log_section(&mut h, section, &section_anchor(page.overview, section, i))?;
    }
    h.push_str("<script>");
    h.push_str(SORT_SCRIPT);
    h.push_str("</script>\n</body></html>\n");
    Ok(h)
}

fn section_anchor(overview: &[OverviewRow], section: &LogReport, i: usize) -> String {
    overview
        .iter()
        .find(|o| o.path == section.path)
        .and_then(|o| o.anchor.clone())
        .unwrap_or_else(|| format!("log-s{i}"))
}

fn overview(h: &mut String, rows: &[OverviewRow]) {
    let compared = rows.iter().any(|r| r.nominal_rmse_norm_mm.is_some());
    h.push_str("<h2 id=\"overview\">overview</h2>\n<p>Whole-log tip errors (mm)");
    if compared {
        h.push_str(" of the calibrated model, with the nominal model's RMSE and the change");
    }
    h.push_str(". Click a header to sort.</p>\n");
    h.push_str("<table class=\"sortable\" id=\"overview-table\"><thead><tr><th class=\"t\">log</th><th class=\"t\">protocol</th>");
    h.push_str("<th>arm</th><th>RMSE x</th><th>RMSE y</th><th>RMSE z</th>");
    if compared {
        h.push_str("<th>nominal RMSE</th><th>RMSE</th><th>change</th>");
    } else {
        h.push_str("<th>RMSE</th>");
    }
    h.push_str("<th>MAE</th><th>max</th><th>samples</th></tr></thead><tbody>\n");
    for r in rows {
        let name = match &r.anchor {
            Some(a) => format!("<a href=\"#{}\">{}</a>", escape(a), escape(&r.label)),
            None => escape(&r.label),
        };
        let _ = write!(
            h,
            "<tr title=\"{}\"><td class=\"t\">{name}</td><td class=\"t\">{}</td><td>{}</td>",
            escape(&r.path),
            escape(&r.protocol),
            r.arm
        );
        if let Some(p) = &r.problem {
            let span = if compared { 9 } else { 7 };
            let _ = writeln!(h, "<td class=\"t problem\" colspan=\"{span}\">{}</td></tr>", escape(p));
            continue;
        }
        let cell = |h: &mut String, v: f64| {
            let _ = write!(h, "<td data-v=\"{v}\">{}</td>", number(v));
        };
        for &v in &r.rmse_mm[..3] {
            cell(h, v);
        }
        if compared {
            let nominal = r.nominal_rmse_norm_mm.unwrap_or(f64::NAN);
            cell(h, nominal);
            cell(h, r.rmse_mm[3]);
            change_cell(h, nominal, r.rmse_mm[3]);
        } else {
            cell(h, r.rmse_mm[3]);
        }
        for v in [r.mae_norm_mm, r.max_norm_mm] {
            cell(h, v);
        }
        let _ = writeln!(h, "<td>{}</td></tr>", r.samples);
    }
    h.push_str("</tbody></table>\n");
}

/// A cell with the change from `nominal` to `now`, per cent (sorts by it).
fn change_cell(h: &mut String, nominal: f64, now: f64) {
    let v = (now / nominal - 1.0) * 100.0;
    let _ = write!(
        h,
        "<td class=\"change\" data-v=\"{v}\">{}</td>",
        crate::table::change_percent(nominal, now)
    );
}

/// The rows, and with `nominal` (one per row) the nominal model's RMSE and
/// the change beside each.
fn rows_table(h: &mut String, rows: &[&ErrorRow], nominal: Option<&[Option<&ErrorRow>]>) {
    h.push_str("<table class=\"sortable rows\"><thead><tr><th class=\"t\">segment</th><th class=\"t\">kind</th>");
    h.push_str("<th class=\"t\">axis</th><th class=\"t\">unit</th>");
    if nominal.is_some() {
        h.push_str("<th>nominal RMSE</th><th>RMSE</th><th>change</th><th>nominal samples</th>");
    } else {
        h.push_str("<th>RMSE</th>");
    }
    h.push_str("<th>MAE</th><th>max</th><th>samples</th></tr></thead><tbody>\n");
    for (k, r) in rows.iter().enumerate() {
        let _ = write!(
            h,
            "<tr><td class=\"t\">{}</td><td class=\"t\">{}</td><td class=\"t\">{}</td><td class=\"t\">{}</td>",
            escape(&r.segment),
            escape(&r.kind),
            escape(&r.axis),
            escape(&r.unit),
        );
        if let Some(nominal) = nominal {
            let beside = nominal.get(k).copied().flatten();
            let n = beside.map_or(f64::NAN, |n| n.rmse);
            let _ = write!(h, "<td data-v=\"{n}\">{}</td>", number(n));
            let _ = write!(h, "<td data-v=\"{}\">{}</td>", r.rmse, number(r.rmse));
            change_cell(h, n, r.rmse);
            let _ = write!(h, "<td>{}</td>", beside.map_or(0, |n| n.samples));
        } else {
            let _ = write!(h, "<td data-v=\"{}\">{}</td>", r.rmse, number(r.rmse));
        }
        let _ = writeln!(
            h,
            "<td data-v=\"{}\">{}</td><td data-v=\"{}\">{}</td><td>{}</td></tr>",
            r.mae,
            number(r.mae),
            r.max,
            number(r.max),
            r.samples
        );
    }
    h.push_str("</tbody></table>\n");
}

fn log_section(h: &mut String, s: &LogReport, anchor: &str) -> Result<(), String> {
    let _ = writeln!(
        h,
        "<section class=\"log\" id=\"{}\" data-log=\"{}\"><h2>{}</h2>\n<p>{} · protocol {} · arm {} · {:.1} s analyzed</p>",
        escape(anchor),
        escape(&s.label),
        escape(&s.label),
        escape(&s.path),
        escape(if s.protocol.is_empty() { "(none)" } else { &s.protocol }),
        s.arm,
        s.duration_s
    );
    for n in &s.notes {
        let _ = writeln!(h, "<p class=\"note\">{}</p>", escape(n));
    }
    let whole: Vec<&ErrorRow> = s.rows.iter().filter(|r| r.segment == "all").collect();
    let segments: Vec<&ErrorRow> = s.rows.iter().filter(|r| r.segment != "all").collect();
    let beside = |rows: &[&ErrorRow]| crate::table::nominal_beside(&s.nominal_rows, rows.iter().copied());
    let (whole_nominal, segments_nominal) = (beside(&whole), beside(&segments));
    let compared = !s.nominal_rows.is_empty();
    let _ = writeln!(
        h,
        "<p class=\"rows-model\">Errors of the {} model, tracked − model{}:</p>",
        s.rows_model,
        if compared { ", beside the nominal model's" } else { "" }
    );
    rows_table(h, &whole, compared.then_some(&whole_nominal[..]));
    if !segments.is_empty() {
        h.push_str("<details><summary>per segment</summary>");
        rows_table(h, &segments, compared.then_some(&segments_nominal[..]));
        h.push_str("</details>\n");
    }
    h.push_str("<div class=\"figures\">\n");
    for f in &s.figures {
        let (lines, kind) = match &f.kind {
            FigureKind::Xy(lines) => (
                lines
                    .iter()
                    .map(|l| format!("{}:{}/{}", l.role.name(), l.points.len(), l.samples))
                    .collect::<Vec<_>>()
                    .join(" "),
                "xy",
            ),
            FigureKind::Histogram(bins) => (
                format!("bins:{}/{}", bins.len(), bins.iter().map(|b| b.2).sum::<u64>()),
                "histogram",
            ),
        };
        let _ = write!(
            h,
            "<figure class=\"plot\" data-plot=\"{}\" data-kind=\"{kind}\" data-lines=\"{}\">",
            escape(&f.id),
            escape(&lines)
        );
        h.push_str(&plot::svg(f)?);
        h.push_str("</figure>\n");
    }
    h.push_str("</div></section>\n");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escape_covers_markup_and_quotes() {
        assert_eq!(escape("<a href=\"x\">&'"), "&lt;a href=&quot;x&quot;&gt;&amp;&#39;");
    }
}
