//! Environments: the [`VecEnv`] contract that the training loop drives.
//!
//! A `VecEnv` holds `N` instances of one task and steps them together. Buffers are contiguous
//! row-major `N × dim` slices of `f64` (observations keep MuJoCo's precision; the agent casts to
//! f32 when it stores transitions).
//!
//! Auto-reset: when an instance terminates or is truncated, `step` writes the observation that
//! ended the episode into [`StepOut::final_obs`] and resets the instance, so [`StepOut::obs`] is
//! already the first observation of the next episode. Bootstrap through truncation, never
//! through termination.

#![warn(missing_docs)]

pub mod pendulum;

use crate::rng::Purpose;
use thiserror::Error;

#[cfg(feature = "mujoco")]
pub mod mujoco;

/// What one call of [`VecEnv::step`] reports, one entry (or row) per instance.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepOut {
    /// `N × obs_dim`: observation after the step (after auto-reset where an episode ended).
    pub obs: Vec<f64>,
    /// `N × obs_dim`: observation at the end of the step, before any auto-reset. Equal to the
    /// row of `obs` for instances that did not reset.
    pub final_obs: Vec<f64>,
    /// Reward of the step.
    pub reward: Vec<f64>,
    /// The episode ended in a terminal state (no bootstrapping).
    pub terminated: Vec<bool>,
    /// The episode was cut by the time limit (or by a reset after instability): bootstrap.
    pub truncated: Vec<bool>,
    /// The simulator flagged this instance as unstable during the step; it was reset.
    pub unstable: Vec<bool>,
    /// `N × term_names().len()`: the reward terms of the step (Gymnasium's `info`).
    pub terms: Vec<f64>,
}

impl StepOut {
    /// Buffers sized for `n` instances.
    pub fn new(n: usize, obs_dim: usize, n_terms: usize) -> Self {
        StepOut {
            obs: vec![0.0; n * obs_dim],
            final_obs: vec![0.0; n * obs_dim],
            reward: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            unstable: vec![false; n],
            terms: vec![0.0; n * n_terms],
        }
    }
}

/// Errors from environments.
#[derive(Debug, Error, PartialEq)]
#[non_exhaustive]
pub enum EnvError {
    /// The action buffer's length is not `num_envs × act_dim`.
    #[error("action buffer has length {got}, expected {expected} (num_envs × act_dim)")]
    ActionLength {
        /// Length of the buffer given.
        got: usize,
        /// `num_envs × act_dim`.
        expected: usize,
    },
    /// An action component is NaN or infinite (actions are otherwise passed on unclipped).
    #[error(
        "action for instance {instance}, component {component} is {value}; expected a finite number"
    )]
    NonFiniteAction {
        /// Index of the instance, `0..N`.
        instance: usize,
        /// Index of the component, `0..act_dim`.
        component: usize,
        /// The value found.
        value: f64,
    },
    /// No environment of that name ([`known_envs`] lists them).
    #[error("unknown environment `{name}`; expected one of: {known}")]
    UnknownEnv {
        /// The name asked for.
        name: String,
        /// The known names, comma-separated.
        known: String,
    },
    /// A task option's value is out of range or cannot be parsed.
    #[error("invalid environment option `{field}` = {value}: {expected}")]
    InvalidOption {
        /// The option's name.
        field: &'static str,
        /// The value given, as text.
        value: String,
        /// What the option accepts.
        expected: &'static str,
    },
    /// The task has no option of that name.
    #[error("environment `{env}` has no option `{option}`; its options: {known}")]
    UnknownOption {
        /// The task.
        env: String,
        /// The option asked for.
        option: String,
        /// The task's options, comma-separated.
        known: String,
    },
    /// The simulator failed (e.g. MuJoCo could not compile a model file); the message says why.
    #[error("environment backend failed: {0}")]
    Backend(String),
}

/// `N` instances of one task stepped together.
pub trait VecEnv: Send {
    /// Number of instances `N`.
    fn num_envs(&self) -> usize;
    /// Length of one observation.
    fn obs_dim(&self) -> usize;
    /// Length of one action.
    fn act_dim(&self) -> usize;
    /// Per-component action bounds `(low, high)`, each of length `act_dim`.
    fn action_bounds(&self) -> (&[f64], &[f64]);
    /// Names of the reward terms reported in [`StepOut::terms`].
    fn term_names(&self) -> &[&'static str];
    /// Resets every instance; instance `i` draws its reset noise from its own stream keyed by
    /// `(seed, purpose, i)`. Writes `N × obs_dim` observations into `obs`.
    fn reset(&mut self, seed: u64, obs: &mut [f64]) -> Result<(), EnvError>;
    /// Steps every instance with `actions` (`N × act_dim`), auto-resetting finished episodes.
    fn step(&mut self, actions: &[f64], out: &mut StepOut) -> Result<(), EnvError>;
    /// About how many bytes one instance holds (its simulation state and buffers): what a
    /// configuration's memory estimate counts per instance. The default is a small allowance.
    fn instance_bytes(&self) -> usize {
        1024
    }
    /// Everything needed to continue every instance bit for bit (for checkpoints); `None`
    /// for an environment that cannot be saved.
    fn save_state(&self) -> Option<EnvState> {
        None
    }
    /// Continues from `state`, saved by an environment of the same task and size.
    fn load_state(&mut self, state: &EnvState) -> Result<(), EnvError> {
        let _ = state;
        Err(EnvError::InvalidOption {
            field: "snapshot",
            value: "a saved state".into(),
            expected: "an environment that can restore its state",
        })
    }
}

/// The saved state of a [`VecEnv`] (see [`VecEnv::save_state`]).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[non_exhaustive]
pub enum EnvState {
    /// The pure-Rust Pendulum-v1.
    Pendulum(pendulum::PendulumSnapshot),
    #[cfg(feature = "mujoco")]
    /// A MuJoCo batch ([`mujoco::BatchEnv`]).
    Mujoco(mujoco::EnvSnapshot),
}

/// How [`make`] builds an environment: the reset-noise stream purpose and task options by
/// name (Gymnasium keyword arguments such as `ctrl_cost_weight`, plus `frame_skip`,
/// `max_episode_steps` and `xml_file` for a user MJCF model).
#[derive(Clone, Debug, PartialEq)]
pub struct EnvOptions {
    /// Purpose of the per-instance reset streams: [`Purpose::EnvReset`] for training,
    /// [`Purpose::EvalEnvReset`] for evaluation.
    pub purpose: Purpose,
    /// `(name, value)` pairs applied in order.
    pub overrides: Vec<(String, String)>,
}

impl Default for EnvOptions {
    fn default() -> Self {
        EnvOptions {
            purpose: Purpose::EnvReset,
            overrides: Vec::new(),
        }
    }
}

impl EnvOptions {
    /// Parses `name=value` strings (e.g. from `--env-opt`).
    pub fn parse(pairs: &[String]) -> Result<Self, EnvError> {
        let mut o = EnvOptions::default();
        for p in pairs {
            let (k, v) = p.split_once('=').ok_or_else(|| EnvError::InvalidOption {
                field: "env option",
                value: p.clone(),
                expected: "name=value",
            })?;
            o.overrides
                .push((k.trim().to_string(), v.trim().to_string()));
        }
        Ok(o)
    }
}

/// Environment ids [`make`] knows.
pub fn known_envs() -> Vec<&'static str> {
    #[allow(unused_mut)]
    let mut ids = vec!["Pendulum-v1"];
    #[cfg(feature = "mujoco")]
    ids.extend(mujoco::TASK_IDS);
    ids
}

/// The most instances [`make`] (and `BatchEnv::new`) builds at once: far above what any
/// machine steps usefully, far below what would fail to allocate.
pub const MAX_INSTANCES: usize = 1 << 20;

/// What a count of instances must be, for errors.
pub const MAX_INSTANCES_TEXT: &str = "between 1 and 1048576 (2^20)";

/// Builds `num_envs` instances (at most [`MAX_INSTANCES`]) of environment `name` (e.g.
/// `"Hopper-v5"`, `"Pendulum-v1"`).
pub fn make(
    name: &str,
    num_envs: usize,
    options: &EnvOptions,
) -> Result<Box<dyn VecEnv>, EnvError> {
    if num_envs > MAX_INSTANCES {
        return Err(EnvError::InvalidOption {
            field: "number of instances",
            value: num_envs.to_string(),
            expected: MAX_INSTANCES_TEXT,
        });
    }
    #[cfg(feature = "mujoco")]
    if mujoco::TASK_IDS.contains(&name) {
        let config = mujoco::MujocoConfig::from_options(name, &options.overrides)?;
        let env = mujoco::BatchEnv::new(config, num_envs)?.with_purpose(options.purpose);
        return Ok(Box::new(env));
    }
    if name == "Pendulum-v1" {
        if let Some((option, _)) = options.overrides.first() {
            return Err(EnvError::UnknownOption {
                env: name.to_string(),
                option: option.clone(),
                known: "none (gravity, mass and length are Gymnasium's defaults)".into(),
            });
        }
        return Ok(Box::new(pendulum::Pendulum::new(
            num_envs,
            options.purpose,
        )?));
    }
    Err(EnvError::UnknownEnv {
        name: name.to_string(),
        known: known_envs().join(", "),
    })
}

/// Checks an action buffer: right length, every entry finite.
pub fn check_actions(actions: &[f64], num_envs: usize, act_dim: usize) -> Result<(), EnvError> {
    let expected = num_envs * act_dim;
    if actions.len() != expected {
        return Err(EnvError::ActionLength {
            got: actions.len(),
            expected,
        });
    }
    if let Some(k) = actions.iter().position(|a| !a.is_finite()) {
        return Err(EnvError::NonFiniteAction {
            instance: k / act_dim.max(1),
            component: k % act_dim.max(1),
            value: actions[k],
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_finite_action_names_instance_and_component() {
        let mut a = vec![0.0; 2 * 3];
        a[4] = f64::NAN;
        match check_actions(&a, 2, 3) {
            Err(EnvError::NonFiniteAction {
                instance,
                component,
                ..
            }) => assert_eq!((instance, component), (1, 1)),
            other => panic!("unexpected {other:?}"),
        }
        assert_eq!(
            check_actions(&a[..5], 2, 3),
            Err(EnvError::ActionLength {
                got: 5,
                expected: 6
            })
        );
    }
}
