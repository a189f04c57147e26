//! `cannula report`: the page as a browser sees it (headless Chromium), an
//! archive's overview and summary, and bad inputs.

use std::collections::BTreeMap;

use crate::util::{
    assert_code, cannula, distal_calibration, headless_chromium, run_py, shared_log, stderr, stdout, tempdir,
};

/// Each `<figure class="plot" ...>…</figure>` of a page: its attributes' text and body.
fn figures(dom: &str) -> Vec<(String, String)> {
    dom.split("<figure class=\"plot\"")
        .skip(1)
        .map(|rest| {
            let (head, body) = rest.split_once('>').unwrap();
            let body = body.split("</figure>").next().unwrap();
            (head.to_owned(), body.to_owned())
        })
        .collect()
}

fn attr<'a>(head: &'a str, name: &str) -> &'a str {
    head.split(&format!("{name}=\""))
        .nth(1)
        .unwrap()
        .split('"')
        .next()
        .unwrap()
}

/// The point count of the longest polyline drawn in `colour` (the legend's
/// sample is a polyline of two points in the same colour).
fn longest_polyline(svg: &str, colour: &str) -> usize {
    svg.split("<polyline")
        .skip(1)
        .filter(|p| {
            p.split('>')
                .next()
                .unwrap()
                .to_ascii_lowercase()
                .contains(&format!("stroke=\"{colour}\""))
        })
        .map(|p| attr(p, "points").split_whitespace().count())
        .max()
        .unwrap_or(0)
}

#[test]
fn the_report_renders_in_chromium_with_its_tables_plots_and_data() {
    let dir = tempdir();
    let log = shared_log("fk-distal");
    let page = dir.path().join("report.html");
    let o = cannula(
        dir.path(),
        &["report", log.to_str().unwrap(), "--out", page.to_str().unwrap()],
    );
    assert_code(&o, 0);
    assert!(stderr(&o).contains("figures of 1"), "{}", stderr(&o));
    let html = std::fs::read_to_string(&page).unwrap();
    // Self-contained: nothing is fetched.
    for outside in ["src=\"http", "href=\"http", "<link", "@import", "url("] {
        assert!(!html.contains(outside), "the page loads {outside}");
    }

    let profile = tempdir();
    let o = headless_chromium(profile.path())
        .arg("--dump-dom")
        .arg(format!("file://{}", page.display()))
        .output()
        .unwrap();
    assert!(o.status.success(), "chromium: {}", String::from_utf8_lossy(&o.stderr));
    let dom = String::from_utf8_lossy(&o.stdout).into_owned();

    // The whole-log rows are those of `errors`, to the 3 decimals shown.
    let json = stdout(&cannula(
        dir.path(),
        &["errors", log.to_str().unwrap(), "--format", "json", "--by", "log"],
    ));
    let rows: Vec<serde_json::Value> = serde_json::from_str(&json).unwrap();
    assert!(rows.len() >= 4, "{json}");
    let section = dom.split("<section class=\"log\"").nth(1).expect("a log section");
    for r in &rows {
        let rmse = r["rmse"].as_f64().unwrap();
        assert!(
            section.contains(&format!(">{rmse:.3}<")),
            "row {} {} rmse {rmse:.3} missing from the page",
            r["kind"],
            r["axis"]
        );
    }
    let tip_samples = rows.iter().find(|r| r["kind"] == "tip" && r["axis"] == "norm").unwrap()["samples"]
        .as_u64()
        .unwrap() as usize;

    let figs = figures(section);
    let ids: Vec<&str> = figs.iter().map(|(h, _)| attr(h, "data-plot")).collect();
    for want in [
        "tip-x",
        "tip-y",
        "tip-z",
        "displacement",
        "static-distal",
        "error-histogram",
    ] {
        assert!(ids.contains(&want), "no {want} plot in {ids:?}");
    }
    // fk-distal moves only the distal joint: no other static-model figure.
    assert!(!ids.contains(&"static-proximal"), "{ids:?}");
    let by_id: BTreeMap<&str, &(String, String)> = figs.iter().map(|f| (attr(&f.0, "data-plot"), f)).collect();
    for id in ["tip-x", "tip-y", "tip-z", "displacement"] {
        let (head, svg) = by_id[id];
        assert!(svg.contains("<svg"), "{id} has no svg");
        // `tracked:DRAWN/SAMPLES model:DRAWN/SAMPLES`
        let lines: BTreeMap<&str, (usize, usize)> = attr(head, "data-lines")
            .split_whitespace()
            .map(|l| {
                let (name, n) = l.split_once(':').unwrap();
                let (drawn, of) = n.split_once('/').unwrap();
                (name, (drawn.parse().unwrap(), of.parse().unwrap()))
            })
            .collect();
        let (drawn, of) = lines["tracked"];
        assert_eq!(of, tip_samples, "{id}: the tracked line is of every associated sample");
        assert!(drawn <= 1200 && drawn >= 1000.min(of), "{id}: {drawn} of {of} drawn");
        assert_eq!(longest_polyline(svg, "#222222"), drawn, "{id}: the tracked polyline");
        assert_eq!(
            longest_polyline(svg, "#1f77b4"),
            lines["model"].0,
            "{id}: the model polyline"
        );
    }
    let (_, hist) = by_id["error-histogram"];
    assert!(hist.matches("<rect").count() >= 40, "the histogram's bars");
    for label in ["time (s)", "X (mm)", "tendon stroke (mm)", "distal (deg)"] {
        assert!(section.contains(label), "axis label {label}");
    }

    // What a person sees: the screenshot is not blank.
    let png = dir.path().join("report.png");
    let o = headless_chromium(profile.path())
        .arg(format!("--screenshot={}", png.display()))
        .arg("--window-size=1400,1800")
        .arg(format!("file://{}", page.display()))
        .output()
        .unwrap();
    assert!(o.status.success(), "chromium: {}", String::from_utf8_lossy(&o.stderr));
    let ink: serde_json::Value = serde_json::from_str(&run_py("png_ink.py", &[png.to_str().unwrap()])).unwrap();
    assert_eq!(ink["width"], 1400, "{ink}");
    assert!(
        ink["ink"].as_f64().unwrap() > 0.03,
        "the screenshot is nearly blank: {ink}"
    );
    assert!(
        ink["colours"].as_u64().unwrap() > 50,
        "the screenshot has few colours: {ink}"
    );
}

/// A directory `archive` in `dir` with a copy of each of the shared logs named.
fn archive_of(dir: &std::path::Path, logs: &[&str]) -> std::path::PathBuf {
    let archive = dir.join("archive");
    std::fs::create_dir(&archive).unwrap();
    for p in logs {
        std::fs::copy(shared_log(p), archive.join(format!("{p}.mcap"))).unwrap();
    }
    archive
}

/// The page's overview table, from its id to its end.
fn overview_table(html: &str) -> &str {
    html.split("id=\"overview-table\"")
        .nth(1)
        .expect("an overview")
        .split("</table>")
        .next()
        .unwrap()
}

/// `errors --by log` of `archive` as JSON rows: the nominal whole-log errors.
fn whole_log_rows(dir: &std::path::Path, archive: &std::path::Path) -> Vec<serde_json::Value> {
    let errors = stdout(&cannula(
        dir,
        &["errors", archive.to_str().unwrap(), "--format", "json", "--by", "log"],
    ));
    serde_json::from_str(&errors).unwrap()
}

#[test]
fn an_archive_gets_a_sortable_overview_and_only_its_worst_logs_drawn() {
    let dir = tempdir();
    let archive = archive_of(dir.path(), &["fk-distal", "fk-proximal", "fk-rotation"]);
    std::fs::write(archive.join("broken.mcap"), b"not an mcap file at all").unwrap();
    let page = dir.path().join("r.html");
    let o = cannula(
        dir.path(),
        &[
            "report",
            archive.to_str().unwrap(),
            "--out",
            page.to_str().unwrap(),
            "--figures",
            "2",
        ],
    );
    // The broken log is skipped and said: exit 3, the page holds the rest.
    assert_code(&o, 3);
    assert!(stderr(&o).contains("broken.mcap"), "{}", stderr(&o));
    let html = std::fs::read_to_string(&page).unwrap();
    let table = overview_table(&html);
    assert_eq!(table.matches("<tr title=").count(), 4, "one overview row per log");
    assert!(table.contains("broken.mcap") && table.contains("class=\"t problem\""));
    assert_eq!(html.matches("<section class=\"log\"").count(), 2, "--figures 2");
    assert!(html.contains("id=\"summary\""), "the page says how it was summarized");
    assert!(html.contains("the 2 with the largest whole-log tip RMSE"));
    // The drawn logs are the two worst, and the overview links to them.
    let rows = whole_log_rows(dir.path(), &archive);
    let mut norms: Vec<(f64, String)> = rows
        .iter()
        .filter(|r| r["kind"] == "tip" && r["axis"] == "norm")
        .map(|r| (r["rmse"].as_f64().unwrap(), r["log"].as_str().unwrap().to_owned()))
        .collect();
    norms.sort_by(|a, b| b.0.total_cmp(&a.0));
    for (_, log) in &norms[..2] {
        assert!(html.contains(&format!("data-log=\"{log}\"")), "{log} is drawn");
    }
    assert!(
        !html.contains(&format!("data-log=\"{}\"", norms[2].1)),
        "the best log is not drawn"
    );
    assert_eq!(html.matches("<a href=\"#log-").count(), 2);
    assert!(html.contains("table.sortable th"), "the sorting script");
}

#[test]
fn bad_inputs_give_the_same_errors_as_errors_does() {
    let dir = tempdir();
    let out = dir.path().join("r.html");
    let missing = dir.path().join("missing.mcap");
    let garbage = dir.path().join("garbage.mcap");
    std::fs::write(&garbage, [0u8; 300]).unwrap();
    for bad in [&missing, &garbage] {
        let e = cannula(dir.path(), &["errors", bad.to_str().unwrap()]);
        let r = cannula(
            dir.path(),
            &["report", bad.to_str().unwrap(), "--out", out.to_str().unwrap()],
        );
        assert_code(&r, 1);
        assert_eq!(e.status.code(), r.status.code());
        let first = |o: &std::process::Output| stderr(o).lines().next().unwrap_or("").to_owned();
        assert_eq!(first(&e), first(&r), "{}", bad.display());
        assert!(!out.exists(), "no page for nothing");
    }
    let log = shared_log("fk-distal");
    let r = cannula(
        dir.path(),
        &["report", log.to_str().unwrap(), "--out", "/nonexistent-dir/r.html"],
    );
    assert_code(&r, 1);
    assert!(stderr(&r).contains("/nonexistent-dir does not exist"), "{}", stderr(&r));
    let r = cannula(dir.path(), &["report", log.to_str().unwrap()]);
    assert_code(&r, 2);
    assert!(stderr(&r).contains("--out"), "{}", stderr(&r));
}

/// With a calibration, the overview and each log's table put the nominal
/// model's RMSE beside the calibrated one's, with the change: the nominal
/// numbers as `errors` without the calibration gives them, for the drawn
/// logs and for those only tabled.
#[test]
fn a_calibrated_report_shows_the_nominal_errors_beside_with_the_change() {
    let dir = tempdir();
    let cal = distal_calibration(dir.path());
    let archive = archive_of(dir.path(), &["fk-distal", "distal-sweep", "fk-rotation"]);
    let page = dir.path().join("r.html");
    let o = cannula(
        dir.path(),
        &[
            "report",
            archive.to_str().unwrap(),
            "--calibration",
            cal.to_str().unwrap(),
            "--figures",
            "1",
            "--out",
            page.to_str().unwrap(),
        ],
    );
    assert_code(&o, 0);
    let html = std::fs::read_to_string(&page).unwrap();
    let rows = whole_log_rows(dir.path(), &archive);
    let overview = overview_table(&html);
    assert!(
        overview.contains("<th>nominal RMSE</th><th>RMSE</th><th>change</th>"),
        "{overview}"
    );
    for r in rows.iter().filter(|r| r["kind"] == "tip" && r["axis"] == "norm") {
        let log = r["log"].as_str().unwrap();
        let row = overview
            .split("<tr title=")
            .find(|row| row.contains(&format!(">{log}<")))
            .unwrap_or_else(|| panic!("{log} in the overview"));
        let nominal = format!("{:.3}", r["rmse"].as_f64().unwrap());
        assert!(
            row.contains(&format!(">{nominal}</td>")),
            "{log}: nominal {nominal} in {row}"
        );
        assert!(row.contains("class=\"change\""), "{row}");
    }
    let section = html.split("<section class=\"log\"").nth(1).unwrap();
    assert!(section.contains("beside the nominal model's"), "the drawn log's table");
    assert!(section.contains("<th>nominal RMSE</th>"));
}
