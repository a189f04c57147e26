//! `cannula.calibrate` and `cannula.Calibration`: the fit, its parameters
//! and before-and-after tables, and its file.

use super::*;

/// A calibration (`cannula calibrate --out`): fitted by [`calibrate`] or
/// loaded from its file.
#[pyclass(name = "Calibration", frozen, module = "cannula")]
pub(crate) struct PyCalibration {
    calibration: Calibration,
    /// Why it must not replace the nominal model, when it must not.
    worse: Option<String>,
}

fn before_after_frame<'py>(py: Python<'py>, set: &str, b: &BeforeAfter) -> PyResult<Bound<'py, PyAny>> {
    let rows = [("before", &b.before), ("after", &b.after)];
    let col = |f: &dyn Fn(&TipRmse) -> f64| rows.iter().map(|(_, r)| f(r)).collect::<Vec<f64>>();
    Frame::new(py)?
        .strings("logs", [set; 2])?
        .strings("model", rows.iter().map(|(w, _)| *w))?
        .f64("x_mm", col(&|r| r.x_mm))?
        .f64("y_mm", col(&|r| r.y_mm))?
        .f64("z_mm", col(&|r| r.z_mm))?
        .f64("norm_mm", col(&|r| r.norm_mm))?
        .u64("samples", rows.iter().map(|(_, r)| r.samples).collect())?
        .build()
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

    /// The commands `cannula record --calibration` sends for a desired
    /// joint stream of this calibration's arm: `t_s` (N,) strictly rising,
    /// `q` (N, joints) in the robot file's joint order, SI (as
    /// `Robot.joint_names`). At each sample the desired joints a delay
    /// ahead are pre-compensated for the calibrated model, then pass the
    /// robot file's speed and position limits; the arm starts at rest at
    /// home. Returns the commands, (N, joints), SI. A command the speed
    /// limit slewed, or one clamped to a limit, is reported as a
    /// `UserWarning`. `robot`: the `Robot` the calibration was made for
    /// (default the built-in three-arm tool); another raises `ValueError`.
    #[pyo3(signature = (t_s, q, robot=None))]
    fn command_for<'py>(
        &self,
        py: Python<'py>,
        t_s: PyReadonlyArray1<'py, f64>,
        q: PyReadonlyArray2<'py, f64>,
        robot: Option<PyRef<'py, crate::robot::PyRobot>>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let robot = match &robot {
            Some(r) => r.robot.clone(),
            None => Robot::three_arm_tool(),
        };
        let arm = self.calibration.arm;
        let model = self
            .calibration
            .model_for(&robot, arm, "the calibration")
            .map_err(|e| py_err(&e))?;
        let t: Vec<f64> = t_s.as_array().iter().copied().collect();
        let q = q.as_array();
        if q.nrows() != t.len() {
            return Err(PyValueError::new_err(format!(
                "t_s has {} samples and q {} rows",
                t.len(),
                q.nrows()
            )));
        }
        let desired: Vec<Vec<f64>> = q.rows().into_iter().map(|r| r.to_vec()).collect();
        let out = py
            .detach(|| cannula_recorder::compensate_stream(&robot, arm, &model, &t, &desired))
            .map_err(|e| py_err(&e))?;
        let mut notes = Vec::new();
        if let Some((i, first)) = out.slews.first() {
            notes.push(format!(
                "{} command(s) slewed to the robot file's speed limits; the first at sample {i}: {first}",
                out.slews.len()
            ));
        }
        if out.clamped > 0 {
            notes.push(format!("{} command(s) clamped to the joint limits", out.clamped));
        }
        warn_each(py, &notes)?;
        let joints = robot.arm(arm).map_or(0, |a| a.joints.len());
        let flat: Vec<f64> = out.commands.into_iter().flatten().collect();
        numpy::ndarray::Array2::from_shape_vec((t.len(), joints), flat)
            .map(|a| a.into_pyarray(py))
            .map_err(|e| PyValueError::new_err(e.to_string()))
    }

    /// Every parameter: name, unit, group, nominal, value, std (None where
    /// the logs do not fix it) and status, SI.
    #[getter]
    fn parameters<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let p = &self.calibration.parameters;
        let numbers = |f: &dyn Fn(&ParameterValue) -> f64| p.iter().map(f).collect::<Vec<f64>>();
        Frame::new(py)?
            .strings("name", p.iter().map(|v| &v.name))?
            .strings("unit", p.iter().map(|v| &v.unit))?
            .strings("group", p.iter().map(|v| v.group.as_str()))?
            .f64("nominal", numbers(&|v| v.nominal))?
            .f64("value", numbers(&|v| v.value))?
            .optional_f64("std", p.iter().map(|v| v.std).collect())?
            .strings("status", p.iter().map(|v| &v.status))?
            .build()
    }

    /// The training logs' tip RMSE (mm), nominal model (`before`) and
    /// calibrated (`after`).
    #[getter]
    fn train<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        before_after_frame(py, "train", &self.calibration.errors.train)
    }

    /// The held-out logs' tip RMSE (mm) before and after, or None.
    #[getter]
    fn validate<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        self.calibration
            .errors
            .validate
            .as_ref()
            .map(|v| before_after_frame(py, "validate", v))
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
/// released during the fit; `progress` shows what it is doing (a tqdm bar,
/// when tqdm is installed), and Ctrl-C (a Jupyter kernel's interrupt) stops
/// it at its next evaluation and raises `KeyboardInterrupt`.
#[pyfunction]
#[pyo3(signature = (train, validate=None, *, fit=None, hysteresis="auto", align="home", joints="commanded", positions_only=false, arm=None, joints_topic=None, tip_topic=None, joint_names=None, progress=true))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn calibrate(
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
    progress: bool,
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
    let bar = progress.then_some((None, "calibrate"));
    let (result, notes) = interruptible(py, bar, |p| -> PyResult<_> {
        p.say("reading the logs");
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
            cancel: Some(p.stop.clone()),
        };
        let result = cannula_analyzer::calibrate::calibrate(&train, &validate, &options, &|what| {
            p.say(what);
            p.step();
        })
        .map_err(|e| py_err(&e))?;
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
