//! `cannula.record_twin`: a protocol recorded on the digital twin.

use super::*;
use crate::robot::PyRobot;

/// Records `protocol` (a built-in name, see `cannula protocols`, or a
/// protocol .toml file) on the digital twin into the MCAP log `out`, as
/// `cannula record --protocol` does, on the twin's virtual clock; returns
/// the messages written per topic. `seed` draws the twin's noise and
/// deviations; `twin_config` is a TOML file of twin parameters
/// (docs/twin.md); `calibration` pre-compensates the commands for it (the
/// protocol's joints become the desired ones); `start_time` is Unix
/// seconds (default 2026-01-01). An existing `out` is refused unless
/// `overwrite=True`. The GIL is released while it records.
#[pyfunction]
#[pyo3(signature = (protocol, out, *, seed=1, arm=None, robot=None, twin_config=None, calibration=None, start_time=1_767_225_600.0, overwrite=false))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn record_twin<'py>(
    py: Python<'py>,
    protocol: &str,
    out: PathBuf,
    seed: u64,
    arm: Option<usize>,
    robot: Option<PathBuf>,
    twin_config: Option<PathBuf>,
    calibration: Option<PathBuf>,
    start_time: f64,
    overwrite: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let robot = PyRobot::load(robot)?.robot;
    let twin = match twin_config {
        Some(p) => TwinConfig::from_file(&p).map_err(|e| py_err(&e))?,
        None => TwinConfig::default(),
    };
    let protocol = cannula_recorder::protocol::resolve(protocol, &robot, arm).map_err(|e| py_err(&e))?;
    let compensation = match calibration {
        Some(p) => {
            let cal = LoadedCalibration::load(&p).map_err(|e| py_err(&e))?;
            Some(
                cal.for_arm(&robot, arm.unwrap_or(protocol.arm))
                    .map_err(|e| py_err(&e))?,
            )
        }
        None => None,
    };
    if !start_time.is_finite() {
        return Err(PyValueError::new_err(format!("start_time: {start_time} is not a time")));
    }
    let options = RecordOptions {
        protocol,
        arm,
        seed,
        start_time_ns: (start_time * 1e9).round() as i64,
        realtime: false,
        out,
        overwrite,
        twin,
        tap: None,
        compensation,
        allow_slew: false,
    };
    let summary = py
        .detach(|| cannula_recorder::record(&robot, &options, &AtomicBool::new(false), |_, _| {}))
        .map_err(|e| py_err(&e))?;
    let out = PyDict::new(py);
    for (topic, n) in &summary.messages {
        out.set_item(topic, n)?;
    }
    Ok(out)
}
