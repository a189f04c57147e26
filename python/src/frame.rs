//! Frames for Python, made by Python's own polars: each column is handed
//! over as a numpy array (numbers) or a list (strings, numbers with None),
//! and `polars.Series` / `polars.DataFrame` build the frame. The module thus
//! carries no polars of its own in Rust, which had been most of its build
//! (BENCHMARKS.md, "The Python module without Rust's polars").

use numpy::IntoPyArray;
use pyo3::prelude::*;
use pyo3::types::PyList;

/// A frame's columns in order, each a `polars.Series` already.
pub(crate) struct Frame<'py> {
    py: Python<'py>,
    polars: Bound<'py, PyModule>,
    columns: Vec<Bound<'py, PyAny>>,
}

impl<'py> Frame<'py> {
    pub(crate) fn new(py: Python<'py>) -> PyResult<Self> {
        Ok(Self {
            py,
            polars: py.import("polars")?,
            columns: Vec::new(),
        })
    }

    /// A column of the values as they are, with the dtype polars gives the
    /// numpy array (`Float64`, `UInt32`, `UInt64`, …).
    fn numbers<T: numpy::Element>(mut self, name: &str, values: Vec<T>) -> PyResult<Self> {
        let array = values.into_pyarray(self.py);
        let series = self.polars.getattr("Series")?.call1((name, array))?;
        self.columns.push(series);
        Ok(self)
    }

    /// A column of `Float64`.
    pub(crate) fn f64(self, name: &str, values: Vec<f64>) -> PyResult<Self> {
        self.numbers(name, values)
    }

    /// A column of `UInt32`.
    pub(crate) fn u32(self, name: &str, values: Vec<u32>) -> PyResult<Self> {
        self.numbers(name, values)
    }

    /// A column of `UInt64`.
    pub(crate) fn u64(self, name: &str, values: Vec<u64>) -> PyResult<Self> {
        self.numbers(name, values)
    }

    /// A column of `Float64` with nulls where a value is `None`.
    pub(crate) fn optional_f64(self, name: &str, values: Vec<Option<f64>>) -> PyResult<Self> {
        let list = PyList::new(self.py, values)?.into_any();
        let dtype = self.polars.getattr("Float64")?;
        self.typed(name, list, dtype)
    }

    /// A column of `String`.
    pub(crate) fn strings<S: AsRef<str>>(self, name: &str, values: impl IntoIterator<Item = S>) -> PyResult<Self> {
        let list = PyList::new(self.py, values.into_iter().map(|s| s.as_ref().to_owned()))?.into_any();
        let dtype = self.polars.getattr("String")?;
        self.typed(name, list, dtype)
    }

    /// A column of `dtype` from a list (so that an empty one keeps its type).
    fn typed(mut self, name: &str, list: Bound<'py, PyAny>, dtype: Bound<'py, PyAny>) -> PyResult<Self> {
        let kwargs = pyo3::types::PyDict::new(self.py);
        kwargs.set_item("dtype", dtype)?;
        let series = self.polars.getattr("Series")?.call((name, list), Some(&kwargs))?;
        self.columns.push(series);
        Ok(self)
    }

    /// The `polars.DataFrame` of the columns, in the order they were given.
    pub(crate) fn build(self) -> PyResult<Bound<'py, PyAny>> {
        self.polars.getattr("DataFrame")?.call1((self.columns,))
    }
}
