//! The twin and the analyzer agree when the twin has nothing to hide: with
//! every deviation and all tracker noise off, the tracked tip is the model's
//! (up to controller lag and encoder quantization), so the errors vanish; with
//! the defaults they are of the paper's order.

use std::sync::atomic::AtomicBool;

use cannula_analyzer::{Align, JointSource, ReadOptions, analyze, read_log};
use cannula_model::Robot;
use cannula_recorder::{RecordOptions, TwinConfig, protocol};
use nalgebra::Vector3;

use crate::util::tempdir;

fn ideal() -> TwinConfig {
    TwinConfig {
        insertion_gain_error: 0.0,
        insertion_backlash_m: 0.0,
        bend_backlash_m: 0.0,
        bend_lever_error: 0.0,
        bend_compliance: 0.0,
        rotation_slack_m: 0.9e-3, // what the nominal model says
        rotation_windup_m_per_rad: 0.0,
        bend_coupling: 0.0,
        sleeve_radius_error: 0.0,
        l_s_offset_m: 0.0,
        w0_offset_m: 0.0,
        phi0_offset_rad: 0.0,
        bend_length_scale: 1.0,
        tip_length_offset_m: 0.0,
        tip_sensor_offset_m: Vector3::zeros(),
        jitter_m: 0.0,
        orientation_jitter_rad: 0.0,
        distortion_m: 0.0,
        orientation_distortion_rad: 0.0,
        ..TwinConfig::default()
    }
}

fn norm_rmse_mm(twin: TwinConfig, joints: JointSource) -> f64 {
    let d = tempdir();
    let out = d.path().join("t.mcap");
    let options = RecordOptions {
        protocol: protocol::resolve("combined").unwrap(),
        arm: None,
        seed: 1,
        start_time_ns: 0,
        realtime: false,
        out: out.clone(),
        overwrite: false,
        tap: None,
        twin,
    };
    cannula_recorder::record(&Robot::three_arm_tool(), &options, &AtomicBool::new(false), |_, _| {}).unwrap();
    let data = read_log(
        &out,
        &ReadOptions {
            joints,
            ..Default::default()
        },
    )
    .unwrap();
    let a = analyze(&data, Align::Home).unwrap();
    a.rows
        .iter()
        .find(|r| r.segment == "all" && r.axis == "norm")
        .unwrap()
        .rmse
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
