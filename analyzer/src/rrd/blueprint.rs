//! The replay's blueprint: what the viewer opens on.

use std::path::Path;

use cannula_model::Robot;
use rerun::RecordingStream;

use super::{RrdError, err};

/// The replay's layout: the 3D view beside the plots; the tip in one plot per
/// axis (tracked, model and, with a calibration, calibrated), the errors, and
/// each arm's joints in two plots (mm and degrees), one tab per arm.
pub(super) fn blueprint(robot: &Robot) -> rerun::blueprint::Blueprint {
    use rerun::blueprint::{
        Blueprint, ContainerLike, Horizontal, Spatial3DView, Tabs, TextDocumentView, TimeSeriesView, Vertical,
    };
    let tip: Vec<ContainerLike> = ["x", "y", "z"]
        .into_iter()
        .map(|axis| {
            TimeSeriesView::new(format!("tip {axis} (mm)"))
                .with_origin(format!("plots/tip/{axis}"))
                .into()
        })
        .collect();
    let arms: Vec<ContainerLike> = robot
        .arms
        .iter()
        .map(|arm| {
            let entities = |mm: bool| -> Vec<String> {
                arm.joints
                    .iter()
                    .filter(|j| (j.kind.display_unit() == "mm") == mm)
                    .map(|j| format!("+ /plots/joints/arm{}/{}_{}", arm.index, j.name, j.kind.display_unit()))
                    .collect()
            };
            let mut plots: Vec<ContainerLike> = Vec::new();
            for (mm, unit) in [(true, "mm"), (false, "deg")] {
                let contents = entities(mm);
                if !contents.is_empty() {
                    plots.push(
                        TimeSeriesView::new(format!("arm {} joints ({unit})", arm.index))
                            .with_origin("/")
                            .with_contents(contents)
                            .into(),
                    );
                }
            }
            Horizontal::new(plots).with_name(format!("arm {}", arm.index)).into()
        })
        .collect();
    let plots: Vec<ContainerLike> = vec![
        Horizontal::new(tip).into(),
        TimeSeriesView::new("error (mm)").with_origin("plots/error").into(),
        Tabs::new(arms).into(),
        TextDocumentView::new("error table").with_origin("errors/table").into(),
    ];
    Blueprint::new(Horizontal::new([
        Spatial3DView::new("robot (mm)").with_origin("world").into(),
        Vertical::new(plots).into(),
    ]))
    .with_auto_views(false)
}

pub(super) fn send_blueprint(rec: &RecordingStream, robot: &Robot, path: &Path) -> Result<(), RrdError> {
    blueprint(robot)
        .send(
            rec,
            rerun::blueprint::BlueprintActivation {
                make_active: true,
                make_default: true,
            },
        )
        .map_err(|e| err(path)(e.to_string()))
}
