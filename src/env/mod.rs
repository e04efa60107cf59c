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

pub mod pendulum;

use crate::rng::Purpose;
use thiserror::Error;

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
    #[error("action buffer has length {got}, expected {expected} (num_envs × act_dim)")]
    ActionLength { got: usize, expected: usize },
    #[error(
        "action for instance {instance}, component {component} is {value}; expected a finite number"
    )]
    NonFiniteAction {
        instance: usize,
        component: usize,
        value: f64,
    },
    #[error("unknown environment `{name}`; expected one of: {known}")]
    UnknownEnv { name: String, known: String },
    #[error("invalid environment option `{field}` = {value}: {expected}")]
    InvalidOption {
        field: &'static str,
        value: String,
        expected: &'static str,
    },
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
}

/// Environment names [`make`] knows.
pub const KNOWN_ENVS: &[&str] = &["Pendulum-v1"];

/// `num_envs` instances of the task `name`, drawing resets from `purpose` streams
/// ([`Purpose::EnvReset`] for training, [`Purpose::EvalEnvReset`] for evaluation).
pub fn make(name: &str, num_envs: usize, purpose: Purpose) -> Result<Box<dyn VecEnv>, EnvError> {
    match name {
        "Pendulum-v1" => Ok(Box::new(pendulum::Pendulum::new(num_envs, purpose)?)),
        _ => Err(EnvError::UnknownEnv {
            name: name.to_string(),
            known: KNOWN_ENVS.join(", "),
        }),
    }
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
