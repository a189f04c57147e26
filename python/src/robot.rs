//! `cannula.Robot`: a robot file's arms, FK over numpy arrays (the GIL
//! released, the poses spread over threads) and position IK.

use super::*;

/// A robot description: the built-in three-arm tool, or a robot file.
#[pyclass(name = "Robot", frozen, module = "cannula")]
pub(crate) struct PyRobot {
    pub(crate) robot: Robot,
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
    pub(crate) fn load(path: Option<PathBuf>) -> PyResult<PyRobot> {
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
            let kin = arm.kinematics();
            let mut out = vec![0.0; count * 16];
            const ROWS: usize = 4096;
            // Each row's limits are checked as its pose is computed, in one
            // pass over the rows on every thread; the first bad row of all is
            // the one named.
            let first_bad = out
                .par_chunks_mut(16 * ROWS)
                .zip(flat.par_chunks(n.max(1) * ROWS))
                .enumerate()
                .filter_map(|(chunk, (poses, rows))| {
                    for (k, (pose, row)) in poses.chunks_exact_mut(16).zip(rows.chunks_exact(n.max(1))).enumerate() {
                        if let Err(e) = arm.check_limits(row) {
                            let i = chunk * ROWS + k;
                            return Some((i, format!("q[{i}]: {e}")));
                        }
                        let m = kin.tip_pose(row).to_homogeneous();
                        for r in 0..4 {
                            for c in 0..4 {
                                pose[r * 4 + c] = m[(r, c)];
                            }
                        }
                    }
                    None
                })
                .min_by_key(|(i, _)| *i);
            match first_bad {
                Some((_, e)) => Err(e),
                None => Ok(out),
            }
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
