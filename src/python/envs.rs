//! `oac2._oac2.BatchEnv`: [`crate::env::mujoco::BatchEnv`] writing into NumPy buffers.

use super::{EnvError as PyEnvError, f64_input, with_attrs};
use crate::env::mujoco::{AutoReset, BatchEnv, MujocoConfig};
use crate::env::{EnvError, StepOut, VecEnv};
use numpy::{PyArray1, PyArrayDyn, PyReadonlyArray1, PyReadwriteArray1, PyReadwriteArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use std::sync::{Mutex, MutexGuard};

/// The Python exception for `e`: message = Rust's `Display`, attributes `index` (the
/// instance), `field`, `kind`.
fn to_py(py: Python<'_>, e: &EnvError) -> PyErr {
    let (index, field, kind): (Option<usize>, Option<String>, &str) = match e {
        EnvError::ActionLength { .. } => (None, Some("actions".into()), "action_length"),
        EnvError::NonFiniteAction { instance, .. } => {
            (Some(*instance), Some("actions".into()), "non_finite_action")
        }
        EnvError::UnknownEnv { .. } => (None, Some("env_id".into()), "unknown_env"),
        EnvError::InvalidOption { field, .. } => (None, Some((*field).into()), "invalid_option"),
        EnvError::UnknownOption { option, .. } => (None, Some(option.clone()), "unknown_option"),
        EnvError::Backend(_) => (None, None, "backend"),
    };
    with_attrs(
        py,
        PyEnvError::new_err(e.to_string()),
        &[("index", index)],
        field.as_deref(),
        kind,
    )
}

/// `(qpos, qvel)` as NumPy arrays.
type QposQvel<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<f64>>);

struct Inner {
    env: BatchEnv,
    out: StepOut,
}

/// `num_envs` instances of one MuJoCo v5 task (the engine behind `oac2.envs.make_vec`).
#[pyclass(module = "oac2._oac2", name = "BatchEnv")]
pub(super) struct PyBatchEnv {
    inner: Mutex<Inner>,
    obs_dim: usize,
    act_dim: usize,
    nq: usize,
    nv: usize,
    term_names: Vec<&'static str>,
    low: Vec<f64>,
    high: Vec<f64>,
}

impl PyBatchEnv {
    fn lock(&self) -> MutexGuard<'_, Inner> {
        // A panic inside a step cannot leave the environment half-updated in a way that
        // matters more than the panic itself; keep going with the data.
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn index(&self, py: Python<'_>, i: usize) -> PyResult<()> {
        let n = self.lock().env.num_envs();
        if i >= n {
            return Err(to_py(
                py,
                &EnvError::InvalidOption {
                    field: "index",
                    value: i.to_string(),
                    expected: "an instance index below num_envs",
                },
            ));
        }
        Ok(())
    }
}

#[pymethods]
impl PyBatchEnv {
    /// Builds `num_envs` instances of `env_id` with `(name, value)` task options applied in
    /// order (Gymnasium keyword names, plus `frame_skip`, `max_episode_steps`, `xml_file`).
    #[new]
    fn new(
        py: Python<'_>,
        env_id: &str,
        num_envs: usize,
        options: Vec<(String, String)>,
    ) -> PyResult<Self> {
        let env = py
            .detach(|| {
                let config = MujocoConfig::from_options(env_id, &options)?;
                BatchEnv::new(config, num_envs)
            })
            .map_err(|e| to_py(py, &e))?;
        let (low, high) = env.action_bounds();
        let (low, high) = (low.to_vec(), high.to_vec());
        let out = StepOut::new(num_envs, env.obs_dim(), env.term_names().len());
        Ok(PyBatchEnv {
            obs_dim: env.obs_dim(),
            act_dim: env.act_dim(),
            nq: env.qpos(0).len(),
            nv: env.qvel(0).len(),
            term_names: env.term_names().to_vec(),
            low,
            high,
            inner: Mutex::new(Inner { env, out }),
        })
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.lock().env.num_envs()
    }
    #[getter]
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    #[getter]
    fn act_dim(&self) -> usize {
        self.act_dim
    }
    #[getter]
    fn nq(&self) -> usize {
        self.nq
    }
    #[getter]
    fn nv(&self) -> usize {
        self.nv
    }
    #[getter]
    fn term_names(&self) -> Vec<&'static str> {
        self.term_names.clone()
    }
    #[getter]
    fn action_low(&self) -> Vec<f64> {
        self.low.clone()
    }
    #[getter]
    fn action_high(&self) -> Vec<f64> {
        self.high.clone()
    }
    #[getter]
    fn frame_skip(&self) -> usize {
        self.lock().env.frame_skip()
    }
    #[getter]
    fn timestep(&self) -> f64 {
        self.lock().env.model().opt().timestep
    }
    #[getter]
    fn unstable_resets(&self) -> u64 {
        self.lock().env.unstable_resets()
    }

    /// `"NextStep"`, `"SameStep"` or `"Disabled"` (Gymnasium's `AutoresetMode` values).
    fn set_autoreset_mode(&self, mode: &str) -> PyResult<()> {
        let mode = match mode {
            "NextStep" => AutoReset::NextStep,
            "SameStep" => AutoReset::SameStep,
            "Disabled" => AutoReset::Disabled,
            other => {
                return Err(PyValueError::new_err(format!(
                    "unknown autoreset mode {other:?}; expected NextStep, SameStep or Disabled"
                )));
            }
        };
        self.lock().env.set_autoreset_mode(mode);
        Ok(())
    }

    /// Resets the instances in `mask` (all if `None`), re-seeding their streams from `seed`
    /// when given; writes their rows of `obs` (`(N, obs_dim)` float64).
    #[pyo3(signature = (seed, mask, obs))]
    fn reset(
        &self,
        py: Python<'_>,
        seed: Option<u64>,
        mask: Option<PyReadonlyArray1<'_, bool>>,
        mut obs: PyReadwriteArray2<'_, f64>,
    ) -> PyResult<()> {
        let mask = mask.as_ref().map(|m| m.as_slice()).transpose()?;
        let obs = obs.as_slice_mut()?;
        py.detach(|| self.lock().env.reset_some(seed, mask, obs))
            .map_err(|e| to_py(py, &e))
    }

    /// Steps every instance with `actions` (`(N, act_dim)`, float32 or float64) and writes the
    /// results into the given buffers (float64 `obs`, `final_obs` `(N, obs_dim)`, `reward`
    /// `(N,)`, `terms` `(N, n_terms)`; bool `terminated`, `truncated`, `reset_step` `(N,)`).
    #[allow(clippy::too_many_arguments)]
    fn step(
        &self,
        py: Python<'_>,
        actions: &Bound<'_, PyAny>,
        mut obs: PyReadwriteArray2<'_, f64>,
        mut final_obs: PyReadwriteArray2<'_, f64>,
        mut reward: PyReadwriteArray1<'_, f64>,
        mut terminated: PyReadwriteArray1<'_, bool>,
        mut truncated: PyReadwriteArray1<'_, bool>,
        mut terms: PyReadwriteArray2<'_, f64>,
        mut reset_step: PyReadwriteArray1<'_, bool>,
    ) -> PyResult<()> {
        // Gymnasium computes control costs in float32 for float32 actions: so do we.
        let f32_actions = actions.cast::<PyArrayDyn<f32>>().is_ok();
        let actions = f64_input(actions, "actions")?;
        let actions = actions.slice();
        let (obs, final_obs, reward) = (
            obs.as_slice_mut()?,
            final_obs.as_slice_mut()?,
            reward.as_slice_mut()?,
        );
        let (terminated, truncated, terms, reset_step) = (
            terminated.as_slice_mut()?,
            truncated.as_slice_mut()?,
            terms.as_slice_mut()?,
            reset_step.as_slice_mut()?,
        );
        py.detach(|| {
            let mut g = self.lock();
            let Inner { env, out } = &mut *g;
            env.set_f32_actions(f32_actions);
            env.step(actions, out)?;
            let sizes_ok = obs.len() == out.obs.len()
                && final_obs.len() == out.final_obs.len()
                && reward.len() == out.reward.len()
                && terminated.len() == out.terminated.len()
                && truncated.len() == out.truncated.len()
                && terms.len() == out.terms.len()
                && reset_step.len() == out.reward.len();
            if !sizes_ok {
                return Err(EnvError::InvalidOption {
                    field: "buffers",
                    value: "arrays of other shapes".into(),
                    expected: "buffers shaped for num_envs, obs_dim and the reward terms",
                });
            }
            obs.copy_from_slice(&out.obs);
            final_obs.copy_from_slice(&out.final_obs);
            reward.copy_from_slice(&out.reward);
            terminated.copy_from_slice(&out.terminated);
            truncated.copy_from_slice(&out.truncated);
            terms.copy_from_slice(&out.terms);
            for (i, r) in reset_step.iter_mut().enumerate() {
                *r = env.reset_step(i);
            }
            Ok(())
        })
        .map_err(|e| to_py(py, &e))
    }

    /// Gymnasium's reset `info` of instance `index` from its current state.
    fn reset_info(&self, py: Python<'_>, index: usize) -> PyResult<Vec<(&'static str, f64)>> {
        self.index(py, index)?;
        Ok(self.lock().env.reset_info(index))
    }

    /// Writes instance `index`'s current observation into `obs` (`(obs_dim,)` float64).
    fn observe(
        &self,
        py: Python<'_>,
        index: usize,
        mut obs: PyReadwriteArray1<'_, f64>,
    ) -> PyResult<()> {
        self.index(py, index)?;
        let obs = obs.as_slice_mut()?;
        if obs.len() != self.obs_dim {
            return Err(PyValueError::new_err("obs must have shape (obs_dim,)"));
        }
        self.lock().env.observe(index, obs);
        Ok(())
    }

    /// Puts instance `index` in state `(qpos, qvel)` like Gymnasium's `MujocoEnv.set_state`
    /// (`mj_resetData`, set, `mj_forward`) and restarts its episode clock.
    fn set_state(
        &self,
        py: Python<'_>,
        index: usize,
        qpos: &Bound<'_, PyAny>,
        qvel: &Bound<'_, PyAny>,
    ) -> PyResult<()> {
        self.index(py, index)?;
        let (qpos, qvel) = (f64_input(qpos, "qpos")?, f64_input(qvel, "qvel")?);
        self.lock()
            .env
            .set_state(index, qpos.slice(), qvel.slice())
            .map_err(|e| to_py(py, &e))
    }

    /// Copies of instance `index`'s `(qpos, qvel)`.
    fn get_state<'py>(&self, py: Python<'py>, index: usize) -> PyResult<QposQvel<'py>> {
        self.index(py, index)?;
        let g = self.lock();
        Ok((
            PyArray1::from_slice(py, g.env.qpos(index)),
            PyArray1::from_slice(py, g.env.qvel(index)),
        ))
    }
}
