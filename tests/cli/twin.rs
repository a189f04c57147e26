//! The twin and the analyzer agree when the twin has nothing to hide: with
//! every deviation and all tracker noise off, the tracked tip is the model's
//! (up to controller lag and encoder quantization), so the errors vanish; with
//! the defaults they are of the paper's order.

use std::sync::atomic::AtomicBool;

use cannula_analyzer::{Align, JointSource, ReadOptions, analyze, read_log};
use cannula_model::Robot;
use cannula_recorder::{RecordOptions, TwinConfig, protocol};

use crate::util::tempdir;

fn ideal() -> TwinConfig {
    TwinConfig::ideal()
}

fn norm_rmse_mm(twin: TwinConfig, joints: JointSource) -> f64 {
    let (rows, _) = rows_of(twin, "combined", 1, joints);
    rows.iter()
        .find(|r| r.segment == "all" && r.axis == "norm")
        .unwrap()
        .rmse
}

/// Records `protocol_name` on a twin into a fresh temp dir: the log, the
/// recording's summary, and the dir that holds it.
fn record_twin(
    twin: TwinConfig,
    protocol_name: &str,
    seed: u64,
) -> (std::path::PathBuf, cannula_recorder::RecordSummary, tempfile::TempDir) {
    let d = tempdir();
    let out = d.path().join("t.mcap");
    let robot = Robot::three_arm_tool();
    let options = RecordOptions {
        allow_slew: false,
        compensation: None,
        protocol: protocol::resolve(protocol_name, &robot, None).unwrap(),
        arm: None,
        seed,
        start_time_ns: 0,
        realtime: false,
        out: out.clone(),
        overwrite: false,
        tap: None,
        twin,
    };
    let s = cannula_recorder::record(&robot, &options, &AtomicBool::new(false), |_, _| {}).unwrap();
    (out, s, d)
}

#[test]
fn ideal_twin_gives_no_error() {
    let measured = norm_rmse_mm(ideal(), JointSource::Measured);
    assert!(measured < 0.02, "measured joints: {measured} mm");
    let commanded = norm_rmse_mm(ideal(), JointSource::Commanded);
    assert!(commanded < 0.05, "commanded joints: {commanded} mm");
}

#[test]
fn default_twin_errors_are_of_the_papers_order() {
    let e = norm_rmse_mm(TwinConfig::default(), JointSource::Commanded);
    assert!((0.3..5.0).contains(&e), "{e} mm");
}

/// `cannula demo --json` for one seed: (rmse, mae, paper rmse, paper mae) per row.
fn demo_rows(seed: u64) -> Vec<(String, f64, f64, f64, f64)> {
    let dir = tempdir();
    let o = crate::util::cannula(
        dir.path(),
        &["demo", "--json", "--seed", &seed.to_string(), "--out", "demo"],
    );
    crate::util::assert_code(&o, 0);
    let v: serde_json::Value = serde_json::from_str(&crate::util::stdout(&o)).expect("demo --json is JSON");
    // The held-out combined run with pre-compensated commands is nearer the
    // desired trajectory than with plain ones (issue 16's must-hold).
    let norm = v["compensated_held_out"]
        .as_array()
        .expect("compensated_held_out")
        .iter()
        .find(|r| r["axis"] == "norm")
        .expect("a norm row");
    let (plain, with) = (
        norm["plain_rmse_mm"].as_f64().unwrap(),
        norm["compensated_rmse_mm"].as_f64().unwrap(),
    );
    assert!(with < plain, "seed {seed}: compensated {with} mm, plain {plain} mm");
    // The compensated motion's true tip (the twin with an ideal tracker)
    // comes within 25 % of what the calibration predicts (issue 24's item 6).
    let (true_tip, predicted) = (
        norm["true_tip_rmse_mm"].as_f64().unwrap(),
        norm["predicted_rmse_mm"].as_f64().unwrap(),
    );
    assert!(
        true_tip <= 1.25 * predicted,
        "seed {seed}: true tip {true_tip} mm, predicted {predicted} mm"
    );
    v["rows"]
        .as_array()
        .expect("rows")
        .iter()
        .map(|r| {
            let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
            (
                format!("{} {} {}", r["kind"], r["row"], r["axis"]),
                f("rmse"),
                f("mae"),
                f("paper_rmse"),
                f("paper_mae"),
            )
        })
        .collect()
}

/// The twin reproduces the paper's Table I and the joint static models of
/// Section IV: every row's RMSE and MAE within 25 % of the paper's as the mean
/// of seeds 1–3, and within 40 % for each of seeds 1–5. The paper's numbers
/// are typed into `demo` from the paper; this catches a change that moves the
/// twin away from them.
#[test]
fn twin_reproduces_the_papers_table_one() {
    let runs: Vec<_> = (1..=5).map(demo_rows).collect();
    assert_eq!(runs[0].len(), 11);
    let mut out_of_band = Vec::new();
    for i in 0..runs[0].len() {
        let (name, _, _, paper_rmse, paper_mae) = runs[0][i].clone();
        let mean = |f: fn(&(String, f64, f64, f64, f64)) -> f64| runs[..3].iter().map(|r| f(&r[i])).sum::<f64>() / 3.0;
        let (rmse, mae) = (mean(|r| r.1), mean(|r| r.2));
        for (what, v, paper) in [("RMSE", rmse, paper_rmse), ("MAE", mae, paper_mae)] {
            // NaN (a row the demo did not give) is outside too.
            if (v / paper - 1.0).abs() <= 0.25 {
                continue;
            }
            out_of_band.push(format!("{name} {what}: mean {v:.2} vs paper {paper:.2}"));
        }
        for (k, r) in runs.iter().enumerate() {
            for (what, v, paper) in [("RMSE", r[i].1, paper_rmse), ("MAE", r[i].2, paper_mae)] {
                if (v / paper - 1.0).abs() <= 0.40 {
                    continue;
                }
                out_of_band.push(format!("{name} {what}: seed {} {v:.2} vs paper {paper:.2}", k + 1));
            }
        }
    }
    assert!(out_of_band.is_empty(), "outside the bands:\n{}", out_of_band.join("\n"));
}

/// Reads a log's tracked tip (reference frame) and how many tracker frames had none.
fn tips(twin: TwinConfig, protocol_name: &str, seed: u64) -> (Vec<(i64, nalgebra::Vector3<f64>)>, u64, u64) {
    let (out, s, _dir) = record_twin(twin, protocol_name, seed);
    let data = read_log(&out, &ReadOptions::default()).unwrap();
    let tips = data
        .tip_t_ns
        .iter()
        .zip(&data.reference_from_tip)
        .map(|(&t, p)| (t, p.translation.vector))
        .collect();
    (tips, s.tracker_frames, s.frames_without_tip)
}

/// The default twin stays like a real Aurora where one is known: at rest the
/// jitter is 0.01–0.04 mm (1σ per axis), 1–6 % of frames are missing, and
/// the field distortion moves a tip by about half a millimetre.
#[test]
fn default_tracker_is_like_an_aurora() {
    for seed in 1..=3 {
        let (tips, frames, missing) = tips(TwinConfig::default(), "fk-rotation", seed);
        // The first 10 s are rest (REST_S): the tip does not move.
        let rest: Vec<_> = tips
            .iter()
            .filter(|(t, _)| *t < 9_000_000_000)
            .map(|(_, p)| *p)
            .collect();
        assert!(rest.len() > 100, "{} rest samples", rest.len());
        let mean = rest.iter().sum::<nalgebra::Vector3<f64>>() / rest.len() as f64;
        for axis in 0..3 {
            let var = rest.iter().map(|p| (p[axis] - mean[axis]).powi(2)).sum::<f64>() / rest.len() as f64;
            let sigma_mm = var.sqrt() * 1e3;
            assert!(
                (0.01..=0.04).contains(&sigma_mm),
                "seed {seed} axis {axis}: σ {sigma_mm} mm"
            );
        }
        let fraction = missing as f64 / frames as f64;
        assert!(
            (0.01..=0.06).contains(&fraction),
            "seed {seed}: {fraction} of frames missing"
        );
    }
    // Distortion alone (an ideal plant, no jitter): over the workspace sweep
    // the tracked tip strays from the true one by the field's change across
    // the 35 mm it covers, about half a millimetre at most.
    let distorted = TwinConfig {
        distortion_m: TwinConfig::default().distortion_m,
        orientation_distortion_rad: TwinConfig::default().orientation_distortion_rad,
        ..ideal()
    };
    let worst: Vec<f64> = (1..=3)
        .map(|seed| {
            let (rows, _) = rows_of(distorted.clone(), "workspace-sweep", seed, JointSource::Measured);
            rows.iter()
                .find(|r| r.segment == "all" && r.axis == "norm")
                .expect("norm row")
                .max
        })
        .collect();
    let most = worst.iter().cloned().fold(0.0, f64::max);
    assert!(
        (0.2..=1.0).contains(&most),
        "distortion alone: max tip error {worst:?} mm"
    );
    assert!(worst.iter().all(|&w| w > 0.05), "{worst:?}");
}

/// The error rows of one protocol on a twin.
fn rows_of(
    twin: TwinConfig,
    protocol_name: &str,
    seed: u64,
    joints: JointSource,
) -> (Vec<cannula_analyzer::ErrorRow>, tempfile::TempDir) {
    let (out, _, d) = record_twin(twin, protocol_name, seed);
    let data = read_log(
        &out,
        &ReadOptions {
            joints,
            ..Default::default()
        },
    )
    .unwrap();
    (analyze(&data, Align::Home).unwrap().rows, d)
}
