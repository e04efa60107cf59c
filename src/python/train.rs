//! `oac2._oac2.train_run`, `resume_run`, `verify_run` and `Policy`: [`crate::train`] from Python.
//!
//! Training runs on the calling thread with the GIL released. Every 100 ms (wall clock, which
//! only decides when to look, never a number of the run) it takes the GIL back for an instant to
//! let Python handle pending signals: a Ctrl-C sets the loop's stop flag, the loop writes a
//! checkpoint at its next safe point, and the `KeyboardInterrupt` is raised after it —
//! `resume_run` continues the run exactly. The progress callback is called after every epoch; an
//! exception it raises stops the run the same way and is raised after the checkpoint.

use super::{TrainError as PyTrainError, f64_input, with_attrs};
use crate::agent::explore::Explorer;
use crate::agent::policy::scale_action;
use crate::agent::sac::Sac;
use crate::export::{self, ExportError};
use crate::train::verify::{self, Epochs, VerifyError};
use crate::train::{self, Hooks, Outcome, Progress, RunOptions, TrainConfig, TrainError};
use numpy::{PyArray2, PyArrayMethods};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// How often a running loop lets Python look at its signals.
const SIGNAL_CHECK: Duration = Duration::from_millis(100);

/// The stop flag's value for a stop asked by Python (SIGINT's number, as the CLI records it).
const STOP_FROM_PYTHON: usize = 2;

/// The Python exception for `e`: message = Rust's `Display`, attributes `field` (the
/// configuration key, where one is at fault), `path` and `kind`.
fn to_py(py: Python<'_>, e: &TrainError) -> PyErr {
    use TrainError as E;
    let (field, path, kind): (Option<String>, Option<&Path>, &str) = match e {
        E::Env(_) => (Some("env".into()), None, "env"),
        E::Agent(_) => (None, None, "agent"),
        E::Replay(_) => (None, None, "replay"),
        E::Checkpoint(_) => (None, None, "checkpoint"),
        E::NonFinite { .. } => (None, None, "non_finite"),
        E::RunFolderExists { path } => (None, Some(path), "run_folder_exists"),
        E::RunFolderInUse { path, .. } => (None, Some(path), "run_folder_in_use"),
        E::Io { path, .. } => (None, Some(path), "io"),
        E::Read { path, .. } => (None, Some(path), "read"),
        E::InvalidConfig { field, .. } => (Some((*field).into()), None, "invalid_config"),
        E::TooMuchMemory { .. } => (None, None, "too_much_memory"),
        E::ConfigFile { path, .. } => (None, Some(path), "config"),
        E::NoCheckpoint { path } => (None, Some(path), "no_checkpoint"),
        E::RunMismatch { path, .. } => (None, Some(path), "run_mismatch"),
        E::AlreadyFinished { path } => (None, Some(path), "already_finished"),
    };
    train_error(py, e.to_string(), field.as_deref(), path, kind)
}

/// A `TrainError` with its attributes `field`, `path` and `kind` set.
fn train_error(
    py: Python<'_>,
    message: String,
    field: Option<&str>,
    path: Option<&Path>,
    kind: &str,
) -> PyErr {
    let err = with_attrs(py, PyTrainError::new_err(message), &[], field, kind);
    let _ = err
        .value(py)
        .setattr("path", path.map(|p| p.display().to_string()));
    err
}

fn export_to_py(py: Python<'_>, e: &ExportError) -> PyErr {
    train_error(py, e.to_string(), None, None, "export")
}

/// A Python value as a TOML value; `key` (dotted) names it in errors.
fn toml_value(v: &Bound<'_, PyAny>, key: &str) -> PyResult<toml::Value> {
    // `bool` before `int`: Python's bools are ints.
    if let Ok(b) = v.cast::<PyBool>() {
        return Ok(toml::Value::Boolean(b.is_true()));
    }
    if v.is_instance_of::<PyInt>() {
        let i: i64 = v.extract().map_err(|_| {
            PyTypeError::new_err(format!("config `{key}`: {v} does not fit a 64-bit integer"))
        })?;
        return Ok(toml::Value::Integer(i));
    }
    if v.is_instance_of::<PyFloat>() {
        return Ok(toml::Value::Float(v.extract()?));
    }
    if let Ok(s) = v.cast::<PyString>() {
        return Ok(toml::Value::String(s.to_str()?.to_owned()));
    }
    if let Ok(d) = v.cast::<PyDict>() {
        return Ok(toml::Value::Table(toml_table(d, key)?));
    }
    if v.is_instance_of::<PyList>() || v.is_instance_of::<PyTuple>() {
        let mut items = Vec::new();
        for (i, item) in v.try_iter()?.enumerate() {
            items.push(toml_value(&item?, &format!("{key}[{i}]"))?);
        }
        return Ok(toml::Value::Array(items));
    }
    Err(PyTypeError::new_err(format!(
        "config `{key}`: expected a bool, int, float, str, list or dict, got {}",
        v.get_type().name()?
    )))
}

fn toml_table(d: &Bound<'_, PyDict>, prefix: &str) -> PyResult<toml::Table> {
    let mut t = toml::Table::new();
    for (k, v) in d.iter() {
        let k: String = k
            .extract()
            .map_err(|_| PyTypeError::new_err(format!("config `{prefix}`: keys must be str")))?;
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        t.insert(k, toml_value(&v, &key)?);
    }
    Ok(t)
}

/// `over` merged into `base`: tables key by key, anything else replaced.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// The run's configuration: the defaults, then `base_toml` (a file's text, from `origin`),
/// then `overrides`; checked as `oac2 train` checks it.
fn resolve_config(
    py: Python<'_>,
    base_toml: Option<&str>,
    origin: &Path,
    overrides: &Bound<'_, PyDict>,
) -> PyResult<TrainConfig> {
    let base = match base_toml {
        Some(text) => TrainConfig::from_toml(text, origin).map_err(|e| to_py(py, &e))?,
        None => TrainConfig::default(),
    };
    let mut table: toml::Table = toml::from_str(&base.to_toml())
        .map_err(|e| PyTypeError::new_err(format!("internal: default configuration: {e}")))?;
    merge(&mut table, toml_table(overrides, "")?);
    let text = toml::to_string(&table)
        .map_err(|e| PyTypeError::new_err(format!("config: cannot be written as TOML: {e}")))?;
    let config = TrainConfig::from_toml(&text, origin).map_err(|e| to_py(py, &e))?;
    config
        .validate()
        .and_then(|()| config.check_env())
        .map_err(|e| to_py(py, &e))?;
    Ok(config)
}

/// The configuration `oac2.train` would run, as TOML text (for checking before a long run).
#[pyfunction]
#[pyo3(signature = (base_toml, origin, overrides))]
pub(super) fn resolve_config_toml(
    py: Python<'_>,
    base_toml: Option<&str>,
    origin: PathBuf,
    overrides: &Bound<'_, PyDict>,
) -> PyResult<String> {
    Ok(resolve_config(py, base_toml, &origin, overrides)?.to_toml())
}

/// What a progress callback sees: a dict of [`Progress`].
fn progress_dict<'py>(py: Python<'py>, p: &Progress) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("env_steps", p.env_steps)?;
    d.set_item("total_steps", p.total_steps)?;
    d.set_item("epoch", p.epoch)?;
    d.set_item("epochs", p.epochs)?;
    d.set_item("eval_return_mean", p.eval_return_mean)?;
    Ok(d)
}

/// Runs `work` with the GIL released, handing it a progress callback that lets Python handle
/// its signals every [`SIGNAL_CHECK`] and calls `progress` after every epoch, and the stop flag
/// that a signal or an exception of `progress` raises; returns `work`'s result and that
/// exception.
fn detached_with_signals<R: Send>(
    py: Python<'_>,
    progress: Option<Py<PyAny>>,
    work: impl FnOnce(&mut (dyn FnMut(&Progress) -> ControlFlow<()> + Send), &AtomicUsize) -> R + Send,
) -> (R, Option<PyErr>) {
    let stop = AtomicUsize::new(0);
    let mut raised: Option<PyErr> = None;
    let result = py.detach(|| {
        let mut last_check = Instant::now();
        let mut on_progress = |p: &Progress| {
            if stop.load(Ordering::Relaxed) != 0 {
                return ControlFlow::Continue(());
            }
            let epoch_end = p.eval_return_mean.is_some();
            if !epoch_end && last_check.elapsed() < SIGNAL_CHECK {
                return ControlFlow::Continue(());
            }
            last_check = Instant::now();
            Python::attach(|py| {
                let mut outcome = py.check_signals();
                if let (Ok(()), true, Some(cb)) = (&outcome, epoch_end, &progress) {
                    outcome = progress_dict(py, p).and_then(|d| cb.call1(py, (d,)).map(|_| ()));
                }
                if let Err(e) = outcome {
                    raised = Some(e);
                    stop.store(STOP_FROM_PYTHON, Ordering::Relaxed);
                }
            });
            ControlFlow::Continue(())
        };
        work(&mut on_progress, &stop)
    });
    (result, raised)
}

/// Runs `work` (a training loop) with [`detached_with_signals`]; returns the summary JSON of a
/// finished run, or raises what stopped it.
fn drive(
    py: Python<'_>,
    progress: Option<Py<PyAny>>,
    work: impl FnOnce(Hooks<'_>) -> Result<Outcome, TrainError> + Send,
) -> PyResult<String> {
    let (result, raised) = detached_with_signals(py, progress, |on_progress, stop| {
        work(Hooks {
            progress: on_progress,
            stop: Some(stop),
        })
    });
    match (result, raised) {
        (Ok(Outcome::Finished(summary)), None) => Ok(summary.to_json()),
        // The run finished before the stop took effect: the exception still goes up.
        (Ok(_), Some(e)) => Err(e),
        (Ok(Outcome::Stopped { .. }), None) => Err(PyTrainError::new_err(
            "internal: the run stopped without a request",
        )),
        (Err(e), _) => Err(to_py(py, &e)),
    }
}

/// The Python exception for a replay that could not be made: a `TrainError` whose `kind`
/// names the reason (`not_a_folder`, `not_a_run`, `bad_metrics`, `no_epochs`,
/// `epochs_out_of_range`, `columns`, `scratch`), or the training error's own.
fn verify_to_py(py: Python<'_>, e: &VerifyError) -> PyErr {
    use VerifyError as V;
    let (path, kind, field): (Option<&Path>, &str, Option<&str>) = match e {
        V::Train(t) => return to_py(py, t),
        V::NotAFolder { path } => (Some(path), "not_a_folder", None),
        V::NotARun { path } => (Some(path), "not_a_run", None),
        V::BadMetrics { path, .. } => (Some(path), "bad_metrics", None),
        V::NoEpochs { path } => (Some(path), "no_epochs", None),
        V::EpochsOutOfRange { path, .. } => (Some(path), "epochs_out_of_range", Some("epochs")),
        V::Columns { path, .. } => (Some(path), "columns", None),
        V::Scratch { dir, .. } => (Some(dir), "scratch", None),
        V::Stopped { .. } => (None, "stopped", None),
    };
    train_error(py, e.to_string(), field, path, kind)
}

/// Replays the first `epochs` epochs (`None`: all) of the run in `run_dir` with
/// [`verify::verify_run`], the scratch folder in `scratch` (`None`: the temporary directory);
/// returns the verification as JSON text.
#[pyfunction]
#[pyo3(signature = (run_dir, epochs, scratch, progress))]
pub(super) fn verify_run(
    py: Python<'_>,
    run_dir: PathBuf,
    epochs: Option<u64>,
    scratch: Option<PathBuf>,
    progress: Option<Py<PyAny>>,
) -> PyResult<String> {
    let epochs = epochs.map_or(Epochs::All, Epochs::First);
    let scratch = scratch.unwrap_or_else(std::env::temp_dir);
    let (result, raised) = detached_with_signals(py, progress, |on_progress, stop| {
        verify::verify_run(
            &run_dir,
            epochs,
            &scratch,
            &mut |p| {
                let _ = on_progress(p);
            },
            Some(stop),
        )
    });
    if let Some(e) = raised {
        return Err(e);
    }
    let v = result.map_err(|e| verify_to_py(py, &e))?;
    let mismatches: Vec<_> = v
        .mismatches
        .iter()
        .map(|m| {
            serde_json::json!({"epoch": m.epoch, "column": m.column,
                               "recorded": m.recorded, "computed": m.computed})
        })
        .collect();
    let params = v
        .params_sha256
        .as_ref()
        .map(|(r, c)| serde_json::json!({"recorded": r, "computed": c}));
    Ok(serde_json::json!({
        "passed": v.passed(),
        "epochs": v.epochs,
        "recorded_epochs": v.recorded_epochs,
        "values": v.values,
        "mismatches": mismatches,
        "params_sha256": params,
    })
    .to_string())
}

/// Trains `config` (from [`resolve_config_toml`]) into `run_dir`; returns `summary.json`'s
/// text.
#[pyfunction]
#[pyo3(signature = (config_toml, run_dir, force, progress))]
pub(super) fn train_run(
    py: Python<'_>,
    config_toml: &str,
    run_dir: PathBuf,
    force: bool,
    progress: Option<Py<PyAny>>,
) -> PyResult<String> {
    let config = TrainConfig::from_toml(config_toml, Path::new("<oac2.train config>"))
        .map_err(|e| to_py(py, &e))?;
    drive(py, progress, |hooks| {
        train::train(&config, &run_dir, RunOptions { force }, hooks)
    })
}

/// Continues the run in `run_dir` from its newest checkpoint; returns `summary.json`'s text.
#[pyfunction]
#[pyo3(signature = (run_dir, progress))]
pub(super) fn resume_run(
    py: Python<'_>,
    run_dir: PathBuf,
    progress: Option<Py<PyAny>>,
) -> PyResult<String> {
    drive(py, progress, |hooks| train::resume(&run_dir, None, hooks))
}

/// The policy of a run folder's newest checkpoint (the engine behind `oac2.load_policy`).
#[pyclass(module = "oac2._oac2", name = "Policy")]
pub(super) struct PyPolicy {
    config: TrainConfig,
    sac: Sac,
    explorer: std::sync::Mutex<Explorer>,
    meta: export::PolicyMeta,
    low: Vec<f64>,
    high: Vec<f64>,
}

#[pymethods]
impl PyPolicy {
    /// Reads the newest checkpoint of `run_dir` (reads only).
    #[new]
    fn new(py: Python<'_>, run_dir: PathBuf) -> PyResult<Self> {
        let (config, sac) = py
            .detach(|| train::load_policy(&run_dir))
            .map_err(|e| to_py(py, &e))?;
        // The export metadata carries the task's action bounds (one instance built to read
        // them); `act` scales with them and `export` writes them.
        let meta = py
            .detach(|| export::meta_from_config(&config))
            .map_err(|e| export_to_py(py, &e))?;
        let (low, high) = meta.action_bounds.clone().unwrap_or_default();
        let explorer = Explorer::new(config.algo, config.explore);
        Ok(PyPolicy {
            config,
            sac,
            explorer: std::sync::Mutex::new(explorer),
            meta,
            low,
            high,
        })
    }

    #[getter]
    fn obs_dim(&self) -> usize {
        self.sac.obs_dim()
    }
    #[getter]
    fn act_dim(&self) -> usize {
        self.sac.act_dim()
    }
    #[getter]
    fn env(&self) -> &str {
        &self.config.env
    }
    #[getter]
    fn algo(&self) -> &'static str {
        self.config.algo.name()
    }
    #[getter]
    fn seed(&self) -> u64 {
        self.config.seed
    }
    #[getter]
    fn config_toml(&self) -> String {
        self.config.to_toml()
    }
    #[getter]
    fn params_sha256(&self) -> String {
        self.sac.params_sha256()
    }
    #[getter]
    fn action_low(&self) -> Vec<f64> {
        self.low.clone()
    }
    #[getter]
    fn action_high(&self) -> Vec<f64> {
        self.high.clone()
    }

    /// The deterministic actions `tanh μ_T` of the `(N, obs_dim)` observations, scaled to the
    /// task's action bounds when `scaled` (what `env.step` takes): `(N, act_dim)` float64.
    fn act<'py>(
        &self,
        py: Python<'py>,
        obs: &Bound<'py, PyAny>,
        rows: usize,
        scaled: bool,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let obs = f64_input(obs, "obs")?;
        let d = self.sac.act_dim();
        let mut actions = vec![0.0; rows * d];
        let mut explorer = self.explorer.lock().unwrap_or_else(|p| p.into_inner());
        explorer
            .act_deterministic(&self.sac, obs.slice(), &mut actions)
            .map_err(|e| to_py(py, &TrainError::from(e)))?;
        if scaled {
            for (k, a) in actions.iter_mut().enumerate() {
                *a = scale_action(*a, self.low[k % d], self.high[k % d]);
            }
        }
        let out = numpy::PyArray1::from_vec(py, actions);
        out.reshape([rows, d])
    }

    /// Evaluates the deterministic policy for `episodes` episodes (one instance each, the
    /// evaluation reset streams of `seed`): `(mean, std, returns)`, as `oac2 eval` prints.
    fn evaluate(
        &self,
        py: Python<'_>,
        episodes: usize,
        seed: u64,
    ) -> PyResult<(f64, f64, Vec<f64>)> {
        py.detach(|| train::evaluate_policy(&self.config, &self.sac, episodes, seed))
            .map_err(|e| to_py(py, &e))
    }

    /// Writes the actor as safetensors (as `oac2 export`); returns `(tensors, parameters,
    /// bytes)`.
    fn export(
        &self,
        py: Python<'_>,
        path: PathBuf,
        force: bool,
    ) -> PyResult<(usize, usize, usize)> {
        let info = export::export_policy(&self.sac, &self.meta, &path, force)
            .map_err(|e| export_to_py(py, &e))?;
        Ok((info.tensors, info.parameters, info.bytes))
    }
}
