//! `import cannula`: the analysis, the model and calibration of the Rust
//! crates as a Python module, returning polars frames and numpy arrays.
//! Nothing here re-implements what the crates do: each function parses its
//! arguments as the CLI's flags are parsed, calls the library, and converts
//! the result. Errors are Python exceptions carrying the library's message;
//! logs read with losses warn (`UserWarning`) where the CLI exits 3. The GIL
//! is released while logs are read and poses computed.
//!
//! Here: the errors and the arguments every function shares. The functions:
//! `analysis.rs` (`errors`, `read`), `calibration.rs` (`calibrate`,
//! `Calibration`), `twin.rs` (`record_twin`), `robot.rs` (`Robot`).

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
use numpy::{IntoPyArray, PyArray2, PyArray3, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::exceptions::{PyFileNotFoundError, PyUserWarning, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;

use frame::Frame;

/// The Python exception for an error: `FileNotFoundError` when a file is
/// missing anywhere in its causes, else `ValueError`; the message is the
/// error's own, with its causes.
pub(crate) fn py_err(e: &(dyn std::error::Error + 'static)) -> PyErr {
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
pub(crate) fn io_py_err(e: &std::io::Error, message: String) -> PyErr {
    if e.kind() == std::io::ErrorKind::NotFound {
        PyFileNotFoundError::new_err(message)
    } else {
        PyValueError::new_err(message)
    }
}

/// `FileNotFoundError` unless `path` exists.
pub(crate) fn must_exist(path: &std::path::Path) -> PyResult<()> {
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
pub(crate) fn warn_each(py: Python<'_>, messages: &[String]) -> PyResult<()> {
    let category = py.get_type::<PyUserWarning>();
    for m in messages {
        let text = CString::new(m.replace('\0', " ")).unwrap_or_default();
        PyErr::warn(py, category.as_any(), &text, 1)?;
    }
    Ok(())
}

/// `paths`: one path (str or os.PathLike) or a sequence of them.
pub(crate) fn paths_of(paths: &Bound<'_, PyAny>) -> PyResult<Vec<PathBuf>> {
    if let Ok(one) = paths.extract::<PathBuf>() {
        return Ok(vec![one]);
    }
    paths
        .extract::<Vec<PathBuf>>()
        .map_err(|_| PyValueError::new_err("paths: a path or a list of paths"))
}

pub(crate) fn align_of(align: &str) -> PyResult<Align> {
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

pub(crate) fn joints_of(joints: &str) -> PyResult<JointSource> {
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
pub(crate) fn read_options(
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
        skip_log_times: false,
    })
}

/// Every `.mcap` under `inputs` (files as given, directories searched).
pub(crate) fn logs_under(inputs: &[PathBuf]) -> PyResult<Vec<PathBuf>> {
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

/// What a long call's work tells the caller's thread while it runs: how
/// much is done, what it is doing; and what the caller tells it: to stop.
#[derive(Default)]
pub(crate) struct Progress {
    pub(crate) done: std::sync::atomic::AtomicUsize,
    pub(crate) message: std::sync::Mutex<String>,
    pub(crate) stop: std::sync::Arc<AtomicBool>,
}

impl Progress {
    pub(crate) fn stopped(&self) -> bool {
        self.stop.load(std::sync::atomic::Ordering::Relaxed)
    }
    pub(crate) fn step(&self) {
        self.done.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    }
    pub(crate) fn say(&self, what: &str) {
        if let Ok(mut m) = self.message.lock() {
            what.clone_into(&mut m);
        }
    }
}

/// A progress bar from tqdm (`tqdm.auto`, a widget in Jupyter), when
/// tqdm is installed; `total` None counts nothing and shows the messages.
fn progress_bar<'py>(py: Python<'py>, total: Option<usize>, desc: &str) -> Option<Bound<'py, PyAny>> {
    let tqdm = py.import("tqdm.auto").ok()?;
    let kwargs = PyDict::new(py);
    kwargs.set_item("total", total).ok()?;
    kwargs.set_item("desc", desc).ok()?;
    kwargs
        .set_item("unit", if total.is_some() { "log" } else { "step" })
        .ok()?;
    tqdm.getattr("tqdm").ok()?.call((), Some(&kwargs)).ok()
}

/// Runs `work` on a thread of its own, the GIL released, while the caller's
/// thread wakes every 100 ms to take the GIL: to check for Ctrl-C (or a
/// Jupyter kernel's interrupt), which sets [`Progress::stop`] for `work`
/// and raises `KeyboardInterrupt` once it has stopped; and, with `bar`, to
/// move a tqdm progress bar to `total` or show what `work` says.
pub(crate) fn interruptible<T: Send>(
    py: Python<'_>,
    bar: Option<(Option<usize>, &str)>,
    work: impl FnOnce(&Progress) -> PyResult<T> + Send,
) -> PyResult<T> {
    let progress = Progress::default();
    let bar = bar.and_then(|(total, desc)| progress_bar(py, total, desc));
    let (mut shown, mut said, mut interrupted) = (0, String::new(), None);
    let value = std::thread::scope(|s| -> PyResult<T> {
        let (tx, rx) = std::sync::mpsc::channel::<()>();
        let rx = std::sync::Mutex::new(rx);
        let progress = &progress;
        let handle = s.spawn(move || {
            let value = work(progress);
            let _ = tx.send(());
            value
        });
        loop {
            // Done, or the work thread gone (a panic, which `join` reports).
            let finished = py.detach(|| {
                rx.lock().map_or(true, |rx| {
                    !matches!(
                        rx.recv_timeout(std::time::Duration::from_millis(100)),
                        Err(std::sync::mpsc::RecvTimeoutError::Timeout)
                    )
                })
            });
            if let Some(bar) = &bar {
                let done = progress.done.load(std::sync::atomic::Ordering::Relaxed);
                if done > shown {
                    let _ = bar.call_method1("update", (done - shown,));
                    shown = done;
                }
                let message = progress.message.lock().map(|m| m.clone()).unwrap_or_default();
                if message != said {
                    let _ = bar.call_method1("set_postfix_str", (message.as_str(),));
                    said = message;
                }
            }
            if interrupted.is_none()
                && let Err(e) = py.check_signals()
            {
                progress.stop.store(true, std::sync::atomic::Ordering::Relaxed);
                interrupted = Some(e);
            }
            if finished {
                break;
            }
        }
        handle
            .join()
            .map_err(|_| pyo3::exceptions::PyRuntimeError::new_err("cannula: the work thread panicked"))?
    });
    if let Some(bar) = &bar {
        let _ = bar.call_method0("close");
    }
    match interrupted {
        Some(e) => Err(e),
        None => value,
    }
}

mod analysis;
mod calibration;
mod frame;
mod robot;
mod twin;

/// The module: `cannula.errors`, `cannula.read`, `cannula.calibrate`,
/// `cannula.Calibration`, `cannula.record_twin`, `cannula.Robot`.
#[pymodule]
fn cannula(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(analysis::errors, m)?)?;
    m.add_function(wrap_pyfunction!(analysis::read, m)?)?;
    m.add_function(wrap_pyfunction!(calibration::calibrate, m)?)?;
    m.add_function(wrap_pyfunction!(twin::record_twin, m)?)?;
    m.add_class::<calibration::PyCalibration>()?;
    m.add_class::<robot::PyRobot>()?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
