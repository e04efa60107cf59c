//! The Python extension module `oac2._oac2` (feature `python`): the PyO3 layer only.
//!
//! Types in, types out: NumPy arrays become slices (borrowed when they are C-contiguous
//! float64, converted otherwise), the work runs with the GIL released, and each Rust error enum
//! becomes one `ValueError` subclass (`ExploreError`, `EnvError`) whose attributes name the
//! state or instance index and the field. The Python package `python/oac2/` wraps this module
//! in the public API (`oac2.explore.solve`, `oac2.envs.make_vec`, `oac2.train`,
//! `oac2.load_policy`) and checks shapes there.

mod envs;
mod explore;
mod train;

use numpy::{PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;

pyo3::create_exception!(
    _oac2,
    ExploreError,
    PyValueError,
    "An exploration problem that cannot be solved; `state`, `field`, `index` and `kind` say \
     where and why."
);
pyo3::create_exception!(
    _oac2,
    TrainError,
    PyValueError,
    "A training run that cannot start or go on: a bad configuration, a run folder that exists \
     or is in use, a missing checkpoint; `field`, `path` and `kind` say where and why."
);
pyo3::create_exception!(
    _oac2,
    EnvError,
    PyValueError,
    "A bad environment input or option; `index` (the instance), `field` and `kind` say where \
     and why."
);

/// A float64 view of a float32 or float64 NumPy array in row-major order: borrowed when the
/// array is C-contiguous float64, converted (one copy) otherwise.
enum F64Input<'py> {
    Borrowed(PyReadonlyArrayDyn<'py, f64>),
    Owned(Vec<f64>),
}

impl F64Input<'_> {
    fn slice(&self) -> &[f64] {
        match self {
            F64Input::Borrowed(a) => a.as_slice().expect("checked C-contiguous"),
            F64Input::Owned(v) => v,
        }
    }
}

fn f64_input<'py>(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<F64Input<'py>> {
    if let Ok(a) = obj.cast::<PyArrayDyn<f64>>() {
        let r = a.readonly();
        if r.is_c_contiguous() {
            return Ok(F64Input::Borrowed(r));
        }
        // ndarray iterates in logical (row-major) order whatever the memory layout.
        return Ok(F64Input::Owned(r.as_array().iter().copied().collect()));
    }
    if let Ok(a) = obj.cast::<PyArrayDyn<f32>>() {
        let r = a.readonly();
        return Ok(F64Input::Owned(
            r.as_array().iter().map(|&x| f64::from(x)).collect(),
        ));
    }
    Err(PyTypeError::new_err(format!(
        "{name} must be a float32 or float64 NumPy array"
    )))
}

/// Sets the structured attributes of an exception instance.
fn with_attrs(
    py: Python<'_>,
    err: PyErr,
    attrs: &[(&str, Option<usize>)],
    field: Option<&str>,
    kind: &str,
) -> PyErr {
    let v = err.value(py);
    for (name, value) in attrs {
        // Setting an attribute on a fresh exception instance cannot fail.
        let _ = v.setattr(*name, *value);
    }
    let _ = v.setattr("field", field);
    let _ = v.setattr("kind", kind);
    err
}

#[pymodule]
fn _oac2(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("ExploreError", py.get_type::<ExploreError>())?;
    m.add("EnvError", py.get_type::<EnvError>())?;
    m.add("TrainError", py.get_type::<TrainError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(explore::explore_solve, m)?)?;
    m.add_class::<envs::PyBatchEnv>()?;
    m.add_function(wrap_pyfunction!(train::resolve_config_toml, m)?)?;
    m.add_function(wrap_pyfunction!(train::train_run, m)?)?;
    m.add_function(wrap_pyfunction!(train::resume_run, m)?)?;
    m.add_function(wrap_pyfunction!(train::verify_run, m)?)?;
    m.add_class::<train::PyPolicy>()?;
    m.add("TASK_IDS", crate::env::mujoco::TASK_IDS.to_vec())?;
    m.add("MAX_INSTANCES", crate::env::MAX_INSTANCES)?;
    Ok(())
}
