//! `import cannula`: the analysis, the model and (later) calibration of the
//! Rust crates as a Python module, returning polars frames and numpy arrays.
//! Nothing here re-implements what the crates do: each function parses its
//! arguments as the CLI's flags are parsed, calls the library, and converts
//! the result. Errors are Python exceptions carrying the library's message;
//! logs read with losses warn (`UserWarning`) where the CLI exits 3. The GIL
//! is released while logs are read and poses computed.

use std::collections::{BTreeMap, BTreeSet};
use std::ffi::CString;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use cannula_analyzer::calibrate::CalibrateOptions;
use cannula_analyzer::session::{LoadedCalibration, read_notes, rows_of};
use cannula_analyzer::{
    Align, ErrorRow, JointSource, LogAnalysis, LogData, ReadOptions, analyze, collect_logs, read_log, table,
};
use cannula_model::calibration::{BeforeAfter, Calibration, Group, HysteresisModel, ParameterValue, TipRmse};
use cannula_model::ik::{IkOptions, IkSolver};
use cannula_model::{JointKind, Robot};
use cannula_recorder::{RecordOptions, TwinConfig};
use nalgebra::Vector3;
use numpy::ndarray::Array3;
use numpy::{IntoPyArray, PyArray3, PyReadonlyArray2};
use polars::prelude::{Column, DataFrame};
use pyo3::exceptions::{PyFileNotFoundError, PyUserWarning, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use pyo3_polars::PyDataFrame;
use rayon::prelude::*;

/// The Python exception for an error: `FileNotFoundError` when a file is
/// missing anywhere in its causes, else `ValueError`; the message is the
/// error's own, with its causes.
fn py_err(e: &(dyn std::error::Error + 'static)) -> PyErr {
    let mut message = e.to_string();
    let mut missing = false;
    let mut cause: Option<&(dyn std::error::Error + 'static)> = Some(e);
    while let Some(c) = cause {
        if let Some(io) = c.downcast_ref::<std::io::Error>() {
            missing |= io.kind() == std::io::ErrorKind::NotFound;
        }
        if !std::ptr::eq(c, e) {
            let text = c.to_string();
            if !message.contains(&text) {
                message = format!("{message}: {text}");
            }
        }
        cause = c.source();
    }
    if missing {
        PyFileNotFoundError::new_err(message)
    } else {
        PyValueError::new_err(message)
    }
}

/// `FileNotFoundError` when `e` is a missing file, else `ValueError`, with
/// `message` (which says what was being done, and `e`).
fn io_py_err(e: &std::io::Error, message: String) -> PyErr {
    if e.kind() == std::io::ErrorKind::NotFound {
        PyFileNotFoundError::new_err(message)
    } else {
        PyValueError::new_err(message)
    }
}

/// `FileNotFoundError` unless `path` exists.
fn must_exist(path: &std::path::Path) -> PyResult<()> {
    if path.exists() {
        Ok(())
    } else {
        Err(PyFileNotFoundError::new_err(format!(
            "{}: no such file or directory",
            path.display()
        )))
    }
}

/// One `UserWarning` per message.
fn warn_each(py: Python<'_>, messages: &[String]) -> PyResult<()> {
    let category = py.get_type::<PyUserWarning>();
    for m in messages {
        let text = CString::new(m.replace('\0', " ")).unwrap_or_default();
        PyErr::warn(py, category.as_any(), &text, 1)?;
    }
    Ok(())
}

/// `paths`: one path (str or os.PathLike) or a sequence of them.
fn paths_of(paths: &Bound<'_, PyAny>) -> PyResult<Vec<PathBuf>> {
    if let Ok(one) = paths.extract::<PathBuf>() {
        return Ok(vec![one]);
    }
    paths
        .extract::<Vec<PathBuf>>()
        .map_err(|_| PyValueError::new_err("paths: a path or a list of paths"))
}

fn align_of(align: &str) -> PyResult<Align> {
    Ok(match align {
        "home" => Align::Home,
        "rigid" => Align::Rigid,
        "tf" => Align::Tf,
        "none" => Align::None,
        other => {
            return Err(PyValueError::new_err(format!(
                "align: `{other}` is none of home, rigid, tf, none"
            )));
        }
    })
}

fn joints_of(joints: &str) -> PyResult<JointSource> {
    Ok(match joints {
        "commanded" => JointSource::Commanded,
        "measured" => JointSource::Measured,
        "desired" => JointSource::Desired,
        other => {
            return Err(PyValueError::new_err(format!(
                "joints: `{other}` is none of commanded, measured, desired"
            )));
        }
    })
}

/// The read options of the keyword arguments `errors`, `read` and
/// `calibrate` share (the CLI's `--joints`, `--arm`, `--joints-topic`,
/// `--tip-topic`, `--joint-name`).
fn read_options(
    joints: &str,
    arm: Option<usize>,
    joints_topic: Option<String>,
    tip_topic: Option<String>,
    joint_names: Option<BTreeMap<String, String>>,
) -> PyResult<ReadOptions> {
    Ok(ReadOptions {
        joints: joints_of(joints)?,
        joints_topic,
        tip_topic,
        arm,
        joint_names: joint_names.unwrap_or_default(),
        robot: None,
        keep_all_arms: false,
    })
}

/// Every `.mcap` under `inputs` (files as given, directories searched).
fn logs_under(inputs: &[PathBuf]) -> PyResult<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in inputs {
        must_exist(p)?;
        let found = collect_logs(p).map_err(|e| io_py_err(&e, format!("listing {}: {e}", p.display())))?;
        if found.is_empty() {
            return Err(PyValueError::new_err(format!("{} holds no .mcap logs", p.display())));
        }
        out.extend(found);
    }
    Ok(out)
}

/// Error tables of one log or many (a path, a list of paths, or directories:
/// every `.mcap` under them), as a `polars.DataFrame` with the columns of
/// `cannula errors --format parquet`: log, protocol, segment, arm, joints,
/// align, kind, axis, unit, rmse, mae, max, samples. Tip errors are in mm,
/// joint errors in mm (insertion) or deg, as in the CLI's tables.
///
/// - `by`: "segment" (a row set per protocol segment and `all`) or "log".
/// - `align`: "home", "rigid", "tf" or "none".
/// - `joints`: "commanded", "measured" or "desired".
/// - `calibration`: a calibration file (`cannula calibrate --out`): the rows
///   are the calibrated model's.
/// - `arm`, `joints_topic`, `tip_topic`, `joint_names` (a dict of joint to
///   name in the log): as the CLI's flags, for logs written by other tools.
///
/// A log that cannot be read is skipped with a `UserWarning` saying why (the
/// CLI's exit code 3); a log read with losses warns what was lost. Raises
/// `ValueError` when no log could be analyzed, `FileNotFoundError` when a
/// path does not exist.
#[pyfunction]
#[pyo3(signature = (paths, *, by="segment", align="home", joints="commanded", calibration=None, arm=None, joints_topic=None, tip_topic=None, joint_names=None))]
#[allow(clippy::too_many_arguments)]
fn errors(
    py: Python<'_>,
    paths: &Bound<'_, PyAny>,
    by: &str,
    align: &str,
    joints: &str,
    calibration: Option<PathBuf>,
    arm: Option<usize>,
    joints_topic: Option<String>,
    tip_topic: Option<String>,
    joint_names: Option<BTreeMap<String, String>>,
) -> PyResult<PyDataFrame> {
    let whole_logs = match by {
        "segment" => false,
        "log" => true,
        other => return Err(PyValueError::new_err(format!("by: `{other}` is none of segment, log"))),
    };
    let align = align_of(align)?;
    let options = read_options(joints, arm, joints_topic, tip_topic, joint_names)?;
    let inputs = paths_of(paths)?;
    let (rows, problems, tried) = py.detach(|| -> PyResult<(Vec<ErrorRow>, Vec<String>, usize)> {
        let logs = logs_under(&inputs)?;
        let calibration = LoadedCalibration::load_if(calibration.as_deref()).map_err(|e| py_err(&e))?;
        let one = |path: &PathBuf| match rows_of(path, &options, align, calibration.as_ref()) {
            Ok((data, rows)) => (rows, read_notes(path, &data)),
            Err(e) => (Vec::new(), vec![e.to_string()]),
        };
        let results: Vec<(Vec<ErrorRow>, Vec<String>)> = if logs.len() == 1 {
            logs.iter().map(one).collect()
        } else {
            logs.par_iter().map(one).collect()
        };
        let (mut rows, mut problems) = (Vec::new(), Vec::new());
        for (r, p) in results {
            rows.extend(r);
            problems.extend(p);
        }
        if whole_logs {
            rows.retain(|r| r.segment == "all");
        }
        Ok((rows, problems, logs.len()))
    })?;
    if rows.is_empty() {
        let why = problems.first().map(|p| format!(": {p}")).unwrap_or_default();
        return Err(PyValueError::new_err(format!(
            "no log could be analyzed ({tried} tried){why}"
        )));
    }
    warn_each(py, &problems)?;
    let frame = table::to_dataframe(&rows).map_err(|e| py_err(&e))?;
    Ok(PyDataFrame(frame))
}

/// A frame of `f64` columns (the first named `t_s`), built in Rust.
fn frame(columns: Vec<(String, Vec<f64>)>) -> PyResult<PyDataFrame> {
    let height = columns.first().map_or(0, |(_, v)| v.len());
    let columns: Vec<Column> = columns.into_iter().map(|(n, v)| Column::new(n.into(), v)).collect();
    DataFrame::new(height, columns)
        .map(PyDataFrame)
        .map_err(|e| PyValueError::new_err(e.to_string()))
}

/// The unit suffix of a joint's SI column.
fn si_suffix(kind: JointKind) -> &'static str {
    match kind {
        JointKind::Insertion => "m",
        JointKind::Rotation | JointKind::Bend => "rad",
    }
}

/// One log's samples as polars frames, SI, time `t_s` from the log's start:
/// a dict with
/// - `commanded`, `measured`, `desired` (where the log has them): the arm's
///   joints, one column per joint named with its unit (`insertion_m`,
///   `rotation_rad`, ...);
/// - `tip`: the tracked tip relative to the reference sensor (`x_m`, `y_m`,
///   `z_m`, and the orientation `qx`, `qy`, `qz`, `qw`);
/// - `model`: each tracked sample associated with the model (the `joints`
///   stream interpolated at its stamp) after registration (`align`), in the
///   base frame: `tracked_{x,y,z}_m`, `model_{x,y,z}_m`, `error_{x,y,z}_m`.
///
/// The keyword arguments are those of `errors`.
#[pyfunction]
#[pyo3(signature = (path, *, align="home", joints="commanded", arm=None, joints_topic=None, tip_topic=None, joint_names=None))]
#[allow(clippy::too_many_arguments)]
fn read<'py>(
    py: Python<'py>,
    path: PathBuf,
    align: &str,
    joints: &str,
    arm: Option<usize>,
    joints_topic: Option<String>,
    tip_topic: Option<String>,
    joint_names: Option<BTreeMap<String, String>>,
) -> PyResult<Bound<'py, PyDict>> {
    must_exist(&path)?;
    let align = align_of(align)?;
    let options = read_options(joints, arm, joints_topic, tip_topic, joint_names)?;
    type Read = (LogData, LogAnalysis, Vec<(&'static str, LogData)>);
    let (data, analysis, streams) = py
        .detach(|| -> Result<Read, String> {
            let data = read_log(&path, &options).map_err(|e| e.to_string())?;
            let analysis = analyze(&data, align).map_err(|e| e.to_string())?;
            let mut streams = Vec::new();
            // A log of another writer has one joint stream, the one `joints_topic` names.
            let sources = if options.joints_topic.is_some() { 0 } else { 3 };
            for (name, source) in [
                ("commanded", JointSource::Commanded),
                ("measured", JointSource::Measured),
                ("desired", JointSource::Desired),
            ]
            .into_iter()
            .take(sources)
            {
                // The stream the analysis read is not read again.
                if source == options.joints {
                    streams.push((name, data.clone()));
                    continue;
                }
                let o = ReadOptions {
                    joints: source,
                    ..options.clone()
                };
                // A stream the log does not have is left out.
                if let Ok(d) = read_log(&path, &o)
                    && !d.joint_q.is_empty()
                {
                    streams.push((name, d));
                }
            }
            if sources == 0 {
                streams.push((options.joints.as_str(), data.clone()));
            }
            Ok((data, analysis, streams))
        })
        .map_err(PyValueError::new_err)?;
    warn_each(py, &read_notes(&path, &data))?;
    let t_s = |t: &[i64]| {
        t.iter()
            .map(|&t| (t - data.start_ns) as f64 * 1e-9)
            .collect::<Vec<f64>>()
    };
    let out = PyDict::new(py);
    let arm = &data.robot.arms[data.arm - 1];
    for (name, d) in &streams {
        let mut columns = vec![("t_s".to_owned(), t_s(&d.joint_t_ns))];
        for (j, joint) in arm.joints.iter().enumerate() {
            let values = (0..d.joint_q.len()).map(|k| d.joint_q.row(k)[j]).collect();
            columns.push((format!("{}_{}", joint.name, si_suffix(joint.kind)), values));
        }
        out.set_item(*name, frame(columns)?)?;
    }
    let poses = &data.reference_from_tip;
    let mut tip = vec![("t_s".to_owned(), t_s(&data.tip_t_ns))];
    for (i, axis) in ["x_m", "y_m", "z_m"].into_iter().enumerate() {
        tip.push((axis.to_owned(), poses.iter().map(|p| p.translation.vector[i]).collect()));
    }
    for (i, axis) in ["qx", "qy", "qz", "qw"].into_iter().enumerate() {
        tip.push((axis.to_owned(), poses.iter().map(|p| p.rotation.coords[i]).collect()));
    }
    out.set_item("tip", frame(tip)?)?;
    let a = &analysis;
    let mut model = vec![("t_s".to_owned(), t_s(&a.association.t_ns))];
    for (i, axis) in ["x", "y", "z"].into_iter().enumerate() {
        model.push((
            format!("tracked_{axis}_m"),
            a.base_from_tip_tracked
                .iter()
                .map(|p| p.translation.vector[i])
                .collect(),
        ));
    }
    for (i, axis) in ["x", "y", "z"].into_iter().enumerate() {
        model.push((
            format!("model_{axis}_m"),
            a.association
                .base_from_tip_model
                .iter()
                .map(|p| p.translation.vector[i])
                .collect(),
        ));
    }
    for (i, axis) in ["x", "y", "z"].into_iter().enumerate() {
        model.push((format!("error_{axis}_m"), a.tip_error_m.iter().map(|e| e[i]).collect()));
    }
    out.set_item("model", frame(model)?)?;
    Ok(out)
}

/// A calibration (`cannula calibrate --out`): fitted by [`calibrate`] or
/// loaded from its file.
#[pyclass(name = "Calibration", frozen, module = "cannula")]
struct PyCalibration {
    calibration: Calibration,
    /// Why it must not replace the nominal model, when it must not.
    worse: Option<String>,
}

fn before_after_frame(set: &str, b: &BeforeAfter) -> PyResult<PyDataFrame> {
    let rows = [("before", &b.before), ("after", &b.after)];
    let col = |f: &dyn Fn(&TipRmse) -> f64| rows.iter().map(|(_, r)| f(r)).collect::<Vec<f64>>();
    DataFrame::new(
        2,
        vec![
            Column::new("logs".into(), vec![set; 2]),
            Column::new("model".into(), rows.iter().map(|(w, _)| *w).collect::<Vec<&str>>()),
            Column::new("x_mm".into(), col(&|r| r.x_mm)),
            Column::new("y_mm".into(), col(&|r| r.y_mm)),
            Column::new("z_mm".into(), col(&|r| r.z_mm)),
            Column::new("norm_mm".into(), col(&|r| r.norm_mm)),
            Column::new(
                "samples".into(),
                rows.iter().map(|(_, r)| r.samples).collect::<Vec<u64>>(),
            ),
        ],
    )
    .map(PyDataFrame)
    .map_err(|e| PyValueError::new_err(e.to_string()))
}

#[pymethods]
impl PyCalibration {
    /// Reads a calibration file (`cannula calibrate --out`).
    #[staticmethod]
    fn load(path: PathBuf) -> PyResult<PyCalibration> {
        let text = std::fs::read_to_string(&path)
            .map_err(|e| io_py_err(&e, format!("reading calibration {}: {e}", path.display())))?;
        let calibration = Calibration::from_toml_str(&text, &path.display().to_string()).map_err(|e| py_err(&e))?;
        Ok(PyCalibration {
            calibration,
            worse: None,
        })
    }

    /// Every parameter: name, unit, group, nominal, value, std (None where
    /// the logs do not fix it) and status, SI.
    #[getter]
    fn parameters(&self) -> PyResult<PyDataFrame> {
        let p = &self.calibration.parameters;
        let strings = |f: &dyn Fn(&ParameterValue) -> String| p.iter().map(f).collect::<Vec<String>>();
        let numbers = |f: &dyn Fn(&ParameterValue) -> f64| p.iter().map(f).collect::<Vec<f64>>();
        DataFrame::new(
            p.len(),
            vec![
                Column::new("name".into(), strings(&|v| v.name.clone())),
                Column::new("unit".into(), strings(&|v| v.unit.clone())),
                Column::new("group".into(), strings(&|v| v.group.as_str().to_owned())),
                Column::new("nominal".into(), numbers(&|v| v.nominal)),
                Column::new("value".into(), numbers(&|v| v.value)),
                Column::new("std".into(), p.iter().map(|v| v.std).collect::<Vec<Option<f64>>>()),
                Column::new("status".into(), strings(&|v| v.status.clone())),
            ],
        )
        .map(PyDataFrame)
        .map_err(|e| PyValueError::new_err(e.to_string()))
    }

    /// The training logs' tip RMSE (mm), nominal model (`before`) and
    /// calibrated (`after`).
    #[getter]
    fn train(&self) -> PyResult<PyDataFrame> {
        before_after_frame("train", &self.calibration.errors.train)
    }

    /// The held-out logs' tip RMSE (mm) before and after, or None.
    #[getter]
    fn validate(&self) -> PyResult<Option<PyDataFrame>> {
        self.calibration
            .errors
            .validate
            .as_ref()
            .map(|v| before_after_frame("validate", v))
            .transpose()
    }

    /// Why this calibration is worse than the nominal model (on its training
    /// logs or the held-out ones), or None.
    #[getter]
    fn worse_than_nominal(&self) -> Option<String> {
        self.worse.clone()
    }

    /// The fitted delay, s.
    #[getter]
    fn lag_s(&self) -> f64 {
        self.calibration.lag_s
    }

    /// Writes the calibration file. A calibration worse than the nominal
    /// model is refused (`ValueError`, saying why) unless `force=True`, as
    /// the CLI refuses it without `--force`.
    #[pyo3(signature = (path, *, force=false))]
    fn save(&self, path: PathBuf, force: bool) -> PyResult<()> {
        if let (Some(why), false) = (&self.worse, force) {
            return Err(PyValueError::new_err(format!(
                "{why}; wrote no calibration (give force=True to write it anyway)"
            )));
        }
        let text = self.calibration.to_toml().map_err(|e| py_err(&e))?;
        std::fs::write(&path, text).map_err(|e| PyValueError::new_err(format!("writing {}: {e}", path.display())))
    }

    fn __repr__(&self) -> String {
        let t = &self.calibration.errors.train;
        format!(
            "Calibration({} arm {}, train norm {:.3} -> {:.3} mm{})",
            self.calibration.robot,
            self.calibration.arm,
            t.before.norm_mm,
            t.after.norm_mm,
            if self.worse.is_some() {
                ", WORSE than nominal"
            } else {
                ""
            }
        )
    }
}

/// Fits a calibration to `train` logs (a path, paths or directories), as
/// `cannula calibrate` does, and checks it on the held-out `validate` logs.
///
/// - `fit`: the parameter groups (some of lag, static, hysteresis, coupling,
///   geometry, registration); default: all but the registration, which only
///   `align="tf"` or `"none"` adds.
/// - `hysteresis`: "auto" (play or Prandtl-Ishlinskii, by BIC), "play", "pi".
/// - `positions_only`: fit tracked positions only.
/// - the read options are those of `errors`.
///
/// A calibration worse than the nominal model warns (`UserWarning`, with
/// the numbers), and `save` refuses it without `force=True`. The GIL is
/// released during the fit.
#[pyfunction]
#[pyo3(signature = (train, validate=None, *, fit=None, hysteresis="auto", align="home", joints="commanded", positions_only=false, arm=None, joints_topic=None, tip_topic=None, joint_names=None))]
#[allow(clippy::too_many_arguments)]
fn calibrate(
    py: Python<'_>,
    train: &Bound<'_, PyAny>,
    validate: Option<&Bound<'_, PyAny>>,
    fit: Option<Vec<String>>,
    hysteresis: &str,
    align: &str,
    joints: &str,
    positions_only: bool,
    arm: Option<usize>,
    joints_topic: Option<String>,
    tip_topic: Option<String>,
    joint_names: Option<BTreeMap<String, String>>,
) -> PyResult<PyCalibration> {
    let align = align_of(align)?;
    let groups: BTreeSet<Group> = match fit {
        None => CalibrateOptions::default_groups(align),
        Some(names) => names
            .iter()
            .map(|g| {
                Group::parse(g.trim()).ok_or_else(|| {
                    PyValueError::new_err(format!(
                        "fit: `{g}`: expected some of {}",
                        Group::ALL.map(Group::as_str).join(", ")
                    ))
                })
            })
            .collect::<PyResult<_>>()?,
    };
    let hysteresis = match hysteresis {
        "auto" => None,
        "play" => Some(HysteresisModel::Play),
        "pi" => Some(HysteresisModel::Pi),
        other => {
            return Err(PyValueError::new_err(format!(
                "hysteresis: `{other}` is none of auto, play, pi"
            )));
        }
    };
    let options = read_options(joints, arm, joints_topic, tip_topic, joint_names)?;
    let train = paths_of(train)?;
    let validate = validate.map(paths_of).transpose()?.unwrap_or_default();
    let (result, notes) = py.detach(|| -> PyResult<_> {
        let read = |inputs: &[PathBuf]| -> PyResult<Vec<(PathBuf, LogData)>> {
            logs_under(inputs)?
                .into_iter()
                .map(|p| read_log(&p, &options).map(|d| (p, d)).map_err(|e| py_err(&e)))
                .collect()
        };
        let (train, validate) = (
            read(&train)?,
            if validate.is_empty() {
                Vec::new()
            } else {
                read(&validate)?
            },
        );
        let notes: Vec<String> = train
            .iter()
            .chain(&validate)
            .flat_map(|(p, d)| read_notes(p, d))
            .collect();
        let train: Vec<LogData> = train.into_iter().map(|(_, d)| d).collect();
        let validate: Vec<LogData> = validate.into_iter().map(|(_, d)| d).collect();
        let options = CalibrateOptions {
            groups,
            align,
            hysteresis,
            orientation: !positions_only,
        };
        let result =
            cannula_analyzer::calibrate::calibrate(&train, &validate, &options, &|_| {}).map_err(|e| py_err(&e))?;
        Ok((result, notes))
    })?;
    warn_each(py, &notes)?;
    let worse = result.worse_than_nominal();
    if let Some(why) = &worse {
        warn_each(py, &[format!("{why}: save() refuses it without force=True")])?;
    }
    Ok(PyCalibration {
        calibration: result.calibration,
        worse,
    })
}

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
fn record_twin<'py>(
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

/// A robot description: the built-in three-arm tool, or a robot file.
#[pyclass(name = "Robot", frozen, module = "cannula")]
struct PyRobot {
    robot: Robot,
}

impl PyRobot {
    fn arm(&self, arm: usize) -> PyResult<&cannula_model::Arm> {
        self.robot.arm(arm).map_err(|e| py_err(&e))
    }
}

#[pymethods]
impl PyRobot {
    /// The robot of the robot file at `path`, or the built-in three-arm tool
    /// of the paper when `path` is None.
    #[staticmethod]
    #[pyo3(signature = (path=None))]
    fn load(path: Option<PathBuf>) -> PyResult<PyRobot> {
        let robot = match path {
            Some(p) => Robot::from_file(&p).map_err(|e| {
                let err = py_err(&e);
                if p.exists() {
                    PyValueError::new_err(format!("loading robot file {}: {e}", p.display()))
                } else {
                    err
                }
            })?,
            None => Robot::three_arm_tool(),
        };
        Ok(PyRobot { robot })
    }

    /// The robot's name.
    #[getter]
    fn name(&self) -> String {
        self.robot.name.clone()
    }

    /// How many arms the robot has (numbered from 1).
    #[getter]
    fn arm_count(&self) -> usize {
        self.robot.arms.len()
    }

    /// The joint names of arm `arm` (1-based), in the order `fk` takes them.
    fn joint_names(&self, arm: usize) -> PyResult<Vec<String>> {
        Ok(self.arm(arm)?.joints.iter().map(|j| j.name.clone()).collect())
    }

    /// The joint limits of arm `arm` as (min, max) pairs, SI (m, rad).
    fn joint_limits(&self, arm: usize) -> PyResult<Vec<(f64, f64)>> {
        Ok(self.arm(arm)?.joints.iter().map(|j| (j.min, j.max)).collect())
    }

    /// Forward kinematics of arm `arm` (1-based): `q` has shape (N, joints),
    /// SI (m for insertion, rad otherwise, in `joint_names` order); returns
    /// the tip poses base_from_tip, shape (N, 4, 4), m. A row outside the
    /// joint limits raises `ValueError` naming the row and the joint.
    fn fk<'py>(
        &self,
        py: Python<'py>,
        arm: usize,
        q: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray3<f64>>> {
        let arm = self.arm(arm)?;
        let q = q.as_array();
        let n = arm.joints.len();
        if q.ncols() != n {
            return Err(PyValueError::new_err(format!(
                "q has {} columns; arm {} has {n} joints ({})",
                q.ncols(),
                arm.index,
                arm.joints
                    .iter()
                    .map(|j| j.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        }
        let q = q.as_standard_layout();
        let flat: &[f64] = q.as_slice().unwrap_or_default();
        let count = q.nrows();
        let poses = py.detach(|| -> Result<Vec<f64>, String> {
            // The limits first, in order, so that the first bad row is named.
            for (i, row) in flat.chunks_exact(n.max(1)).enumerate() {
                arm.check_limits(row).map_err(|e| format!("q[{i}]: {e}"))?;
            }
            let kin = arm.kinematics();
            let mut out = vec![0.0; count * 16];
            const ROWS: usize = 4096;
            out.par_chunks_mut(16 * ROWS)
                .zip(flat.par_chunks(n.max(1) * ROWS))
                .for_each(|(poses, rows)| {
                    for (pose, row) in poses.chunks_exact_mut(16).zip(rows.chunks_exact(n.max(1))) {
                        let m = kin.tip_pose(row).to_homogeneous();
                        for r in 0..4 {
                            for c in 0..4 {
                                pose[r * 4 + c] = m[(r, c)];
                            }
                        }
                    }
                });
            Ok(out)
        });
        let poses = poses.map_err(PyValueError::new_err)?;
        let array = Array3::from_shape_vec((count, 4, 4), poses).map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(array.into_pyarray(py))
    }

    /// Inverse kinematics of arm `arm`: joints within the limits that put the
    /// tip at `xyz_m` (base frame, m), nearest `from_q` (default: home).
    /// Returns a dict: `q` (SI, `joint_names` order), `position_m`,
    /// `residual_m` and `reached` (the residual is within the tolerance).
    #[pyo3(signature = (arm, xyz_m, from_q=None))]
    fn ik<'py>(
        &self,
        py: Python<'py>,
        arm: usize,
        xyz_m: [f64; 3],
        from_q: Option<Vec<f64>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let arm = self.arm(arm)?;
        let solution = py.detach(|| -> Result<_, String> {
            let solver = IkSolver::new(arm, IkOptions::default()).map_err(|e| e.to_string())?;
            solver
                .solve(Vector3::from(xyz_m), from_q.as_deref())
                .map_err(|e| e.to_string())
        });
        let s = solution.map_err(PyValueError::new_err)?;
        let out = PyDict::new(py);
        out.set_item("q", s.q)?;
        out.set_item("position_m", [s.position_m.x, s.position_m.y, s.position_m.z])?;
        out.set_item("residual_m", s.residual_m)?;
        out.set_item("reached", s.reached)?;
        Ok(out)
    }

    fn __repr__(&self) -> String {
        format!("Robot({:?}, {} arms)", self.robot.name, self.robot.arms.len())
    }
}

/// The module: `cannula.errors`, `cannula.read`, `cannula.calibrate`,
/// `cannula.Calibration`, `cannula.record_twin`, `cannula.Robot`.
#[pymodule]
fn cannula(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(errors, m)?)?;
    m.add_function(wrap_pyfunction!(read, m)?)?;
    m.add_function(wrap_pyfunction!(calibrate, m)?)?;
    m.add_function(wrap_pyfunction!(record_twin, m)?)?;
    m.add_class::<PyCalibration>()?;
    m.add_class::<PyRobot>()?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
