//! `cannula.errors` (the error tables of logs and archives) and `cannula.read`
//! (one log's joint streams and tips as frames).

use super::*;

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
/// - `progress`: a progress bar over many logs (tqdm's, when installed).
///
/// Ctrl-C (a Jupyter kernel's interrupt) stops an archive's analysis within
/// a log or so and raises `KeyboardInterrupt`.
///
/// A log that cannot be read is skipped with a `UserWarning` saying why (the
/// CLI's exit code 3); a log read with losses warns what was lost. Raises
/// `ValueError` when no log could be analyzed, `FileNotFoundError` when a
/// path does not exist.
#[pyfunction]
#[pyo3(signature = (paths, *, by="segment", align="home", joints="commanded", calibration=None, arm=None, joints_topic=None, tip_topic=None, joint_names=None, progress=true))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn errors<'py>(
    py: Python<'py>,
    paths: &Bound<'_, PyAny>,
    by: &str,
    align: &str,
    joints: &str,
    calibration: Option<PathBuf>,
    arm: Option<usize>,
    joints_topic: Option<String>,
    tip_topic: Option<String>,
    joint_names: Option<BTreeMap<String, String>>,
    progress: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let whole_logs = match by {
        "segment" => false,
        "log" => true,
        other => return Err(PyValueError::new_err(format!("by: `{other}` is none of segment, log"))),
    };
    let align = align_of(align)?;
    let options = read_options(joints, arm, joints_topic, tip_topic, joint_names)?;
    let inputs = paths_of(paths)?;
    let logs = py.detach(|| logs_under(&inputs))?;
    let bar = (progress && logs.len() > 1).then_some((Some(logs.len()), "errors"));
    let (rows, problems, tried) = interruptible(py, bar, |p| -> PyResult<(Vec<ErrorRow>, Vec<String>, usize)> {
        let calibration = LoadedCalibration::load_if(calibration.as_deref()).map_err(|e| py_err(&e))?;
        let one = |path: &PathBuf| {
            if p.stopped() {
                return (Vec::new(), Vec::new());
            }
            let out = match rows_of(path, &options, align, calibration.as_ref()) {
                Ok((data, rows)) => (rows, read_notes(path, &data)),
                Err(e) => (Vec::new(), vec![e.to_string()]),
            };
            p.step();
            out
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
    rows_frame(py, &rows)
}

/// The rows as a frame with the columns of `cannula errors --format
/// parquet` ([`table::COLUMNS`]): strings, `arm` u32, the errors f64 and
/// `samples` u64.
fn rows_frame<'py>(py: Python<'py>, rows: &[ErrorRow]) -> PyResult<Bound<'py, PyAny>> {
    let n = |f: &dyn Fn(&ErrorRow) -> f64| rows.iter().map(f).collect::<Vec<f64>>();
    let [
        log,
        protocol,
        segment,
        arm,
        joints,
        align,
        kind,
        axis,
        unit,
        rmse,
        mae,
        max,
        samples,
    ] = table::COLUMNS;
    Frame::new(py)?
        .strings(log, rows.iter().map(|r| &r.log))?
        .strings(protocol, rows.iter().map(|r| &r.protocol))?
        .strings(segment, rows.iter().map(|r| &r.segment))?
        .u32(arm, rows.iter().map(|r| r.arm as u32).collect())?
        .strings(joints, rows.iter().map(|r| &r.joints))?
        .strings(align, rows.iter().map(|r| &r.align))?
        .strings(kind, rows.iter().map(|r| &r.kind))?
        .strings(axis, rows.iter().map(|r| &r.axis))?
        .strings(unit, rows.iter().map(|r| &r.unit))?
        .f64(rmse, n(&|r| r.rmse))?
        .f64(mae, n(&|r| r.mae))?
        .f64(max, n(&|r| r.max))?
        .u64(samples, rows.iter().map(|r| r.samples).collect())?
        .build()
}

/// A frame of `f64` columns (the first named `t_s`).
fn frame<'py>(py: Python<'py>, columns: Vec<(String, Vec<f64>)>) -> PyResult<Bound<'py, PyAny>> {
    columns
        .into_iter()
        .try_fold(Frame::new(py)?, |f, (name, values)| f.f64(&name, values))?
        .build()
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
pub(crate) fn read<'py>(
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
        out.set_item(*name, frame(py, columns)?)?;
    }
    let poses = &data.reference_from_tip;
    let mut tip = vec![("t_s".to_owned(), t_s(&data.tip_t_ns))];
    for (i, axis) in ["x_m", "y_m", "z_m"].into_iter().enumerate() {
        tip.push((axis.to_owned(), poses.iter().map(|p| p.translation.vector[i]).collect()));
    }
    for (i, axis) in ["qx", "qy", "qz", "qw"].into_iter().enumerate() {
        tip.push((axis.to_owned(), poses.iter().map(|p| p.rotation.coords[i]).collect()));
    }
    out.set_item("tip", frame(py, tip)?)?;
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
    out.set_item("model", frame(py, model)?)?;
    Ok(out)
}
