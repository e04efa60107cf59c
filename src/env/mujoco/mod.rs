//! Batched MuJoCo tasks with Gymnasium v5 semantics (feature `mujoco`).
//!
//! [`BatchEnv`] holds one `MjModel` and `N` `MjData` and steps them with rayon. Each step does
//! what Gymnasium v5's `MujocoEnv` does: `ctrl = action` once, `mj_step` `frame_skip` times,
//! then `mj_rnePostConstraint` (only where the task reads `cfrc_ext`, i.e. Ant: nothing else
//! reads what it computes); reset is `mj_resetData`, `qpos/qvel = init + noise`, `mj_forward`.
//!
//! Actions outside the actuators' `ctrlrange` are passed on unchanged, as Gymnasium does:
//! MuJoCo clamps them to `ctrlrange` inside the step, while the control cost uses the
//! unclipped action. Non-finite actions are rejected with [`EnvError::NonFiniteAction`].
//!
//! Models: the five tasks' model files (`models/<id>.xml`, authored from the compiled-model
//! facts) are embedded; `xml_file` loads any MJCF file instead, with the chosen task's
//! semantics.

mod batch;
pub mod golden;
mod numpy;
mod task;

pub use batch::{AutoReset, BatchEnv, EnvSnapshot, InstanceSnapshot};
pub use task::{
    AntConfig, HalfCheetahConfig, HopperConfig, InvertedPendulumConfig, MainBody, Range, TASK_IDS,
    TaskConfig, Walker2dConfig,
};

use crate::env::EnvError;
use mujoco_rs::prelude::MjModel;
use std::path::PathBuf;

/// The MuJoCo release these tasks (and their golden recordings) are for.
pub const MUJOCO_VERSION: &str = "3.17.0";

/// Gymnasium's `TimeLimit` for the v5 tasks.
pub const MAX_EPISODE_STEPS: u32 = 1000;

/// A task, its options and its model.
#[derive(Clone, Debug, PartialEq)]
pub struct MujocoConfig {
    /// Which task, with its Gymnasium options.
    pub task: TaskConfig,
    /// A user MJCF file to load instead of the embedded model (Gymnasium's `xml_file`).
    pub xml_file: Option<PathBuf>,
    /// Physics steps (`mj_step`) per environment step.
    pub frame_skip: usize,
    /// Episodes are truncated after this many environment steps.
    pub max_episode_steps: u32,
}

/// The options [`MujocoConfig::set`] takes besides the task's own (Gymnasium's `make` and
/// `MujocoEnv` arguments).
pub const BATCH_OPTIONS: [&str; 3] = ["frame_skip", "max_episode_steps", "xml_file"];

/// The largest `frame_skip`: physics steps per environment step (Gymnasium's v5 tasks use 4
/// and 5). One step of 10¹² would never return.
pub const MAX_FRAME_SKIP: usize = 1000;

/// What `frame_skip` must be, for errors.
pub(crate) const FRAME_SKIP_RANGE: &str = "an integer from 1 to 1000";

impl MujocoConfig {
    /// Task `id` with Gymnasium v5 defaults and the embedded model.
    pub fn new(id: &str) -> Result<Self, EnvError> {
        let task = TaskConfig::from_id(id)?;
        Ok(MujocoConfig {
            frame_skip: task.default_frame_skip(),
            task,
            xml_file: None,
            max_episode_steps: MAX_EPISODE_STEPS,
        })
    }

    /// Task `id` with options applied in order (see [`MujocoConfig::set`]).
    pub fn from_options(id: &str, overrides: &[(String, String)]) -> Result<Self, EnvError> {
        let mut c = MujocoConfig::new(id)?;
        for (k, v) in overrides {
            c.set(k, v)?;
        }
        Ok(c)
    }

    /// Sets one option: one of [`BATCH_OPTIONS`], or a task option by its Gymnasium name
    /// ([`TaskConfig::set`]).
    pub fn set(&mut self, key: &str, value: &str) -> Result<(), EnvError> {
        match key {
            "frame_skip" => {
                self.frame_skip = value
                    .trim()
                    .parse::<usize>()
                    .ok()
                    .filter(|v| (1..=MAX_FRAME_SKIP).contains(v))
                    .ok_or_else(|| EnvError::InvalidOption {
                        field: "frame_skip",
                        value: value.to_string(),
                        expected: FRAME_SKIP_RANGE,
                    })?;
            }
            "max_episode_steps" => {
                self.max_episode_steps = value
                    .trim()
                    .parse::<u32>()
                    .ok()
                    .filter(|&v| v >= 1)
                    .ok_or_else(|| EnvError::InvalidOption {
                        field: "max_episode_steps",
                        value: value.to_string(),
                        expected: "an integer >= 1",
                    })?;
            }
            "xml_file" => self.xml_file = Some(PathBuf::from(value.trim())),
            _ => self.task.set(key, value).map_err(|e| match e {
                EnvError::UnknownOption { env, option, known } => EnvError::UnknownOption {
                    env,
                    option,
                    known: format!("{known}, {}", BATCH_OPTIONS.join(", ")),
                },
                other => other,
            })?,
        }
        Ok(())
    }

    /// Compiles the model: the user file if given, else the embedded one.
    pub fn load_model(&self) -> Result<MjModel, EnvError> {
        match &self.xml_file {
            Some(path) => MjModel::from_xml(path).map_err(|e| {
                EnvError::Backend(format!("cannot load MJCF file {}: {e}", path.display()))
            }),
            None => MjModel::from_xml_string(self.task.embedded_model()).map_err(|e| {
                EnvError::Backend(format!(
                    "embedded model of {} does not compile: {e}",
                    self.task.id()
                ))
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A one-hinge pendulum written here, only to prove the library links and steps.
    const PENDULUM: &str = r#"<mujoco><worldbody><body><joint name="h" type="hinge" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0 0 -1" size="0.05"/></body></worldbody></mujoco>"#;

    #[test]
    fn library_links_and_a_released_pendulum_falls() {
        let model = MjModel::from_xml_string(PENDULUM).expect("model compiles");
        let mut data = model.make_data();
        data.qpos_mut()[0] = 0.5;
        for _ in 0..10 {
            data.step();
        }
        // Gravity pulls the tilted pendulum back towards the bottom: the angle shrinks.
        assert!(data.qpos()[0] < 0.5 && data.qvel()[0] < 0.0);
    }

    #[test]
    fn options_parse_by_gymnasium_name() {
        let c = MujocoConfig::from_options(
            "Hopper-v5",
            &[
                ("terminate_when_unhealthy".into(), "False".into()),
                ("healthy_z_range".into(), "[0.5, inf]".into()),
                ("frame_skip".into(), "2".into()),
            ],
        )
        .unwrap();
        let TaskConfig::Hopper(h) = &c.task else {
            panic!("not Hopper")
        };
        assert!(!h.terminate_when_unhealthy);
        assert_eq!(h.healthy_z_range, (0.5, f64::INFINITY));
        assert_eq!(c.frame_skip, 2);
        match MujocoConfig::from_options("Hopper-v5", &[("contact_cost_weight".into(), "1".into())])
        {
            Err(EnvError::UnknownOption { option, known, .. }) => {
                assert_eq!(option, "contact_cost_weight");
                // The list names every option `set` takes, the batch's own ones included.
                let names: Vec<&str> = known.split(", ").collect();
                for name in TaskConfig::from_id("Hopper-v5").unwrap().option_names() {
                    assert!(names.contains(&name), "{name} missing from {known}");
                }
                for name in BATCH_OPTIONS {
                    assert!(names.contains(&name), "{name} missing from {known}");
                    // Every name the list gives is one `set` takes.
                    let value = if name == "xml_file" { "user.xml" } else { "3" };
                    MujocoConfig::new("Hopper-v5")
                        .unwrap()
                        .set(name, value)
                        .unwrap();
                }
                assert!(!names.contains(&"contact_cost_weight"));
            }
            other => panic!("expected UnknownOption, got {other:?}"),
        }
        assert!(matches!(
            MujocoConfig::from_options("Ant-v5", &[("healthy_z_range".into(), "1,0".into())]),
            Err(EnvError::InvalidOption {
                field: "healthy_z_range",
                ..
            })
        ));
        assert!(matches!(
            MujocoConfig::new("Humanoid-v5"),
            Err(EnvError::UnknownEnv { .. })
        ));
    }

    #[test]
    fn a_missing_user_model_file_is_a_backend_error() {
        let mut c = MujocoConfig::new("Hopper-v5").unwrap();
        c.set("xml_file", "/nonexistent/model.xml").unwrap();
        assert!(matches!(c.load_model(), Err(EnvError::Backend(_))));
    }
}
