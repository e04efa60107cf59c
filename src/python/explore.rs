//! `oac2._oac2.explore_solve`: [`crate::explore::solve_batch_into`] on NumPy arrays.

use super::{ExploreError as PyExploreError, f64_input, with_attrs};
use crate::explore::{
    Batch, BatchSolution, ExploreError, Fallback, Method, MethodUsed, Oac2Mode, solve_batch_into,
    try_cov_from_factor,
};
use numpy::{PyArray1, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;

/// `(field, index, kind)` of an error of one state.
fn describe(e: &ExploreError) -> (Option<String>, Option<usize>, &'static str) {
    use ExploreError as E;
    match e {
        E::NonFinite { field, index, .. } => (Some(field.to_string()), Some(*index), "non_finite"),
        E::NonPositiveStd { index, .. } => (Some("std".into()), Some(*index), "non_positive_std"),
        E::SubnormalStd { index, .. } => (Some("std".into()), Some(*index), "subnormal_std"),
        E::WrongLength { field, .. } => (Some(field.to_string()), None, "wrong_length"),
        E::ZeroDimension => (Some("mean".into()), None, "zero_dimension"),
        E::AsymmetricHessian { .. } => (Some("hess".into()), None, "asymmetric_hessian"),
        E::NonPositiveDelta { .. } => (Some("delta".into()), None, "non_positive_delta"),
        E::InfeasibleEntropyBound { .. } => {
            (Some("min_entropy".into()), None, "infeasible_entropy_bound")
        }
        E::Overflow { .. } => (None, None, "overflow"),
        E::OutOfPrecision { .. } => (None, None, "out_of_precision"),
        E::EigenNoConvergence => (Some("hess".into()), None, "eigen_no_convergence"),
        E::NotPositiveDefinite { field, index } => (
            Some(field.to_string()),
            Some(*index),
            "not_positive_definite",
        ),
        E::OutOfMemory { .. } => (None, None, "out_of_memory"),
        E::InState { source, .. } => describe(source),
    }
}

/// The Python exception for `e`: message = Rust's `Display`, attributes `state`, `field`,
/// `index`, `kind`.
fn to_py(py: Python<'_>, e: &ExploreError) -> PyErr {
    let state = match e {
        ExploreError::InState { state, .. } => Some(*state),
        _ => None,
    };
    let (field, index, kind) = describe(e);
    with_attrs(
        py,
        PyExploreError::new_err(e.to_string()),
        &[("state", state), ("index", index)],
        field.as_deref(),
        kind,
    )
}

/// Solves `N` states (`mean`, `std`, `grad`: `(N, d)`; `hess`: `(N, d, d)` or `None`;
/// float32 or float64, any memory order) and returns a dict of NumPy arrays: `mean (N, d)`,
/// `factor (N, d, d)`, `cov (N, d, d)`, and per state `method_used` (1 = oac2, 0 = oac,
/// uint8), `concave`, `fallback` (bool), `lambda`, `omega`, `kl`, `entropy`, `objective`.
/// Shapes are checked by the Python wrapper `oac2.explore.solve`.
#[pyfunction]
#[pyo3(signature = (mean, std, grad, hess, delta, min_entropy, method, strict))]
#[allow(clippy::too_many_arguments)]
pub(super) fn explore_solve<'py>(
    py: Python<'py>,
    mean: &Bound<'py, PyAny>,
    std: &Bound<'py, PyAny>,
    grad: &Bound<'py, PyAny>,
    hess: Option<&Bound<'py, PyAny>>,
    delta: f64,
    min_entropy: f64,
    method: &str,
    strict: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let mode = match method {
        "oac" => None,
        "oac2" => Some(Oac2Mode::Paper),
        "oac2-trust-region" => Some(Oac2Mode::TrustRegion),
        other => {
            return Err(PyValueError::new_err(format!(
                "unknown method {other:?}; expected \"oac\", \"oac2\" or \"oac2-trust-region\""
            )));
        }
    };
    let method = match mode {
        None => Method::Oac,
        Some(m) if strict => Method::Oac2Strict(m),
        Some(m) => Method::Oac2(m),
    };
    let shape = mean.cast::<PyUntypedArray>()?.shape().to_vec();
    let (n, d) = match shape[..] {
        [n, d] => (n, d),
        _ => return Err(PyValueError::new_err("mean must have shape (N, d)")),
    };
    let (m, s, g) = (
        f64_input(mean, "mean")?,
        f64_input(std, "std")?,
        f64_input(grad, "grad")?,
    );
    let h = hess.map(|h| f64_input(h, "hess")).transpose()?;
    let batch = Batch {
        dim: d,
        mean: m.slice(),
        std: s.slice(),
        grad: g.slice(),
        hess: h.as_ref().map(|h| h.slice()),
        delta,
        min_entropy,
    };
    let mut sol = BatchSolution::default();
    let mut cov = Vec::new();
    py.detach(|| {
        crate::explore::resize_blocks(&mut cov, n, d)?;
        solve_batch_into(&batch, method, &mut sol)?;
        // As `oac2 explore` (`Solution::try_cov`): a finite factor whose `L Lᵀ` overflows
        // (σ = 1e200) is an error for its state, not an infinite covariance. On the pool, like
        // the solve: each state's `L Lᵀ` is its own, and the error named is the lowest state's.
        let failed = cov
            .par_chunks_mut(d * d)
            .enumerate()
            .filter_map(|(k, c)| {
                try_cov_from_factor(d, sol.factor_of(k), c)
                    .err()
                    .map(|e| (k, e))
            })
            .min_by_key(|(k, _)| *k);
        match failed {
            Some((state, e)) => Err(ExploreError::InState {
                state,
                source: Box::new(e),
            }),
            None => Ok(()),
        }
    })
    .map_err(|e| to_py(py, &e))?;
    let st = &sol.stats;
    let out = PyDict::new(py);
    let f64s =
        |f: fn(&crate::explore::Stats) -> f64| PyArray1::from_vec(py, st.iter().map(f).collect());
    out.set_item("lambda", f64s(|s| s.lambda))?;
    out.set_item("omega", f64s(|s| s.omega))?;
    out.set_item("kl", f64s(|s| s.kl))?;
    out.set_item("entropy", f64s(|s| s.entropy))?;
    out.set_item("objective", f64s(|s| s.objective))?;
    out.set_item(
        "method_used",
        PyArray1::from_vec(
            py,
            st.iter()
                .map(|s| u8::from(s.method_used == MethodUsed::Oac2))
                .collect(),
        ),
    )?;
    out.set_item(
        "concave",
        PyArray1::from_vec(py, st.iter().map(|s| s.concave).collect()),
    )?;
    out.set_item(
        "fallback",
        PyArray1::from_vec(
            py,
            st.iter()
                .map(|s| s.fallback == Some(Fallback::EntropyInfeasible))
                .collect(),
        ),
    )?;
    out.set_item("mean", PyArray1::from_vec(py, sol.mean).reshape([n, d])?)?;
    out.set_item(
        "factor",
        PyArray1::from_vec(py, sol.factor).reshape([n, d, d])?,
    )?;
    out.set_item("cov", PyArray1::from_vec(py, cov).reshape([n, d, d])?)?;
    Ok(out)
}
