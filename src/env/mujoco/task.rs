//! The five Gymnasium v5 tasks: options (with v5 defaults), observation layout, reward terms,
//! health checks and reset noise. Names follow Gymnasium's keyword arguments and `info` keys.

use super::numpy::{ctrl_cost, np_sum};
use crate::env::EnvError;
use crate::rng::{standard_normal, uniform};
use mujoco_rs::prelude::*;
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

/// One instance's simulation state, sharing the batch's model.
pub(crate) type Data = MjData<Arc<MjModel>>;

/// The tasks this module knows, by Gymnasium id.
pub const TASK_IDS: [&str; 5] = [
    "Hopper-v5",
    "HalfCheetah-v5",
    "Ant-v5",
    "Walker2d-v5",
    "InvertedPendulum-v5",
];

/// An inclusive-or-exclusive `(low, high)` range as Gymnasium's options give it.
pub type Range = (f64, f64);

/// Hopper-v5 options (Gymnasium defaults).
#[derive(Clone, Debug, PartialEq)]
pub struct HopperConfig {
    /// Weight of `x_velocity` in the reward.
    pub forward_reward_weight: f64,
    /// Weight of `sum(action²)` (the unclipped action).
    pub ctrl_cost_weight: f64,
    /// Reward per step while healthy (v5: zero when unhealthy).
    pub healthy_reward: f64,
    /// End the episode when unhealthy.
    pub terminate_when_unhealthy: bool,
    /// Every entry of `(qpos, qvel)[2:]` must lie strictly inside.
    pub healthy_state_range: Range,
    /// `qpos[1]` (height) must lie strictly inside.
    pub healthy_z_range: Range,
    /// `qpos[2]` (torso angle) must lie strictly inside.
    pub healthy_angle_range: Range,
    /// Half-width of the uniform reset noise on qpos and qvel.
    pub reset_noise_scale: f64,
    /// Leave `qpos[0]` (x) out of the observation.
    pub exclude_current_positions_from_observation: bool,
}

impl Default for HopperConfig {
    fn default() -> Self {
        HopperConfig {
            forward_reward_weight: 1.0,
            ctrl_cost_weight: 1e-3,
            healthy_reward: 1.0,
            terminate_when_unhealthy: true,
            healthy_state_range: (-100.0, 100.0),
            healthy_z_range: (0.7, f64::INFINITY),
            healthy_angle_range: (-0.2, 0.2),
            reset_noise_scale: 5e-3,
            exclude_current_positions_from_observation: true,
        }
    }
}

/// Walker2d-v5 options (Gymnasium defaults).
#[derive(Clone, Debug, PartialEq)]
pub struct Walker2dConfig {
    /// Weight of `x_velocity` in the reward.
    pub forward_reward_weight: f64,
    /// Weight of `sum(action²)` (the unclipped action).
    pub ctrl_cost_weight: f64,
    /// Reward per step while healthy (v5: zero when unhealthy).
    pub healthy_reward: f64,
    /// End the episode when unhealthy.
    pub terminate_when_unhealthy: bool,
    /// `qpos[1]` (height) must lie strictly inside.
    pub healthy_z_range: Range,
    /// `qpos[2]` (torso angle) must lie strictly inside.
    pub healthy_angle_range: Range,
    /// Half-width of the uniform reset noise on qpos and qvel.
    pub reset_noise_scale: f64,
    /// Leave `qpos[0]` (x) out of the observation.
    pub exclude_current_positions_from_observation: bool,
}

impl Default for Walker2dConfig {
    fn default() -> Self {
        Walker2dConfig {
            forward_reward_weight: 1.0,
            ctrl_cost_weight: 1e-3,
            healthy_reward: 1.0,
            terminate_when_unhealthy: true,
            healthy_z_range: (0.8, 2.0),
            healthy_angle_range: (-1.0, 1.0),
            reset_noise_scale: 5e-3,
            exclude_current_positions_from_observation: true,
        }
    }
}

/// HalfCheetah-v5 options (Gymnasium defaults).
#[derive(Clone, Debug, PartialEq)]
pub struct HalfCheetahConfig {
    /// Weight of `x_velocity` in the reward.
    pub forward_reward_weight: f64,
    /// Weight of `sum(action²)` (the unclipped action).
    pub ctrl_cost_weight: f64,
    /// Half-width of the uniform qpos noise and std of the normal qvel noise at reset.
    pub reset_noise_scale: f64,
    /// Leave `qpos[0]` (x) out of the observation.
    pub exclude_current_positions_from_observation: bool,
}

impl Default for HalfCheetahConfig {
    fn default() -> Self {
        HalfCheetahConfig {
            forward_reward_weight: 1.0,
            ctrl_cost_weight: 0.1,
            reset_noise_scale: 0.1,
            exclude_current_positions_from_observation: true,
        }
    }
}

/// The body whose `xpos` gives Ant's velocity: an id or a name.
#[derive(Clone, Debug, PartialEq)]
pub enum MainBody {
    /// The body's id in the compiled model.
    Id(usize),
    /// The body's name in the model file (looked up when the model is loaded).
    Name(String),
}

/// Ant-v5 options (Gymnasium defaults).
#[derive(Clone, Debug, PartialEq)]
pub struct AntConfig {
    /// Weight of `x_velocity` in the reward.
    pub forward_reward_weight: f64,
    /// Weight of `sum(action²)` (the unclipped action).
    pub ctrl_cost_weight: f64,
    /// Weight of `sum(clip(cfrc_ext)²)`.
    pub contact_cost_weight: f64,
    /// Reward per step while healthy (v5: zero when unhealthy).
    pub healthy_reward: f64,
    /// Body whose `xpos` before and after the step gives the velocity (1 = torso).
    pub main_body: MainBody,
    /// End the episode when unhealthy.
    pub terminate_when_unhealthy: bool,
    /// `qpos[2]` (torso height) must lie inside, bounds included; the state must be finite.
    pub healthy_z_range: Range,
    /// `cfrc_ext` is clipped to this range for the observation and the contact cost.
    pub contact_force_range: Range,
    /// Half-width of the uniform qpos noise and std of the normal qvel noise at reset.
    pub reset_noise_scale: f64,
    /// Leave `qpos[0..2]` (x, y) out of the observation.
    pub exclude_current_positions_from_observation: bool,
    /// Append the clipped `cfrc_ext` of bodies `1..nbody` to the observation.
    pub include_cfrc_ext_in_observation: bool,
}

impl Default for AntConfig {
    fn default() -> Self {
        AntConfig {
            forward_reward_weight: 1.0,
            ctrl_cost_weight: 0.5,
            contact_cost_weight: 5e-4,
            healthy_reward: 1.0,
            main_body: MainBody::Id(1),
            terminate_when_unhealthy: true,
            healthy_z_range: (0.2, 1.0),
            contact_force_range: (-1.0, 1.0),
            reset_noise_scale: 0.1,
            exclude_current_positions_from_observation: true,
            include_cfrc_ext_in_observation: true,
        }
    }
}

/// InvertedPendulum-v5 options (Gymnasium defaults).
#[derive(Clone, Debug, PartialEq)]
pub struct InvertedPendulumConfig {
    /// Half-width of the uniform reset noise on qpos and qvel.
    pub reset_noise_scale: f64,
}

impl Default for InvertedPendulumConfig {
    fn default() -> Self {
        InvertedPendulumConfig {
            reset_noise_scale: 0.01,
        }
    }
}

/// Which task, with its options.
#[derive(Clone, Debug, PartialEq)]
pub enum TaskConfig {
    /// Hopper-v5.
    Hopper(HopperConfig),
    /// HalfCheetah-v5.
    HalfCheetah(HalfCheetahConfig),
    /// Ant-v5.
    Ant(AntConfig),
    /// Walker2d-v5.
    Walker2d(Walker2dConfig),
    /// InvertedPendulum-v5.
    InvertedPendulum(InvertedPendulumConfig),
}

impl TaskConfig {
    /// The v5 defaults of task `id` (e.g. `"Hopper-v5"`).
    pub fn from_id(id: &str) -> Result<Self, EnvError> {
        Ok(match id {
            "Hopper-v5" => TaskConfig::Hopper(HopperConfig::default()),
            "HalfCheetah-v5" => TaskConfig::HalfCheetah(HalfCheetahConfig::default()),
            "Ant-v5" => TaskConfig::Ant(AntConfig::default()),
            "Walker2d-v5" => TaskConfig::Walker2d(Walker2dConfig::default()),
            "InvertedPendulum-v5" => {
                TaskConfig::InvertedPendulum(InvertedPendulumConfig::default())
            }
            _ => {
                return Err(EnvError::UnknownEnv {
                    name: id.to_string(),
                    known: TASK_IDS.join(", "),
                });
            }
        })
    }

    /// The Gymnasium id.
    pub fn id(&self) -> &'static str {
        match self {
            TaskConfig::Hopper(_) => "Hopper-v5",
            TaskConfig::HalfCheetah(_) => "HalfCheetah-v5",
            TaskConfig::Ant(_) => "Ant-v5",
            TaskConfig::Walker2d(_) => "Walker2d-v5",
            TaskConfig::InvertedPendulum(_) => "InvertedPendulum-v5",
        }
    }

    /// Gymnasium's default `frame_skip` for the task.
    pub fn default_frame_skip(&self) -> usize {
        match self {
            TaskConfig::Hopper(_) | TaskConfig::Walker2d(_) => 4,
            TaskConfig::HalfCheetah(_) | TaskConfig::Ant(_) => 5,
            TaskConfig::InvertedPendulum(_) => 2,
        }
    }

    /// The embedded model file of the task, authored from `shared/models/<id>.facts.json`.
    pub fn embedded_model(&self) -> &'static str {
        match self {
            TaskConfig::Hopper(_) => include_str!("../../../models/Hopper-v5.xml"),
            TaskConfig::HalfCheetah(_) => include_str!("../../../models/HalfCheetah-v5.xml"),
            TaskConfig::Ant(_) => include_str!("../../../models/Ant-v5.xml"),
            TaskConfig::Walker2d(_) => include_str!("../../../models/Walker2d-v5.xml"),
            TaskConfig::InvertedPendulum(_) => {
                include_str!("../../../models/InvertedPendulum-v5.xml")
            }
        }
    }

    /// Sets one option by its Gymnasium keyword name. Values: numbers (`inf`, `-inf` allowed),
    /// `true`/`false`, ranges as `low,high` (brackets optional); Ant's `main_body` takes a body
    /// id or name.
    pub fn set(&mut self, key: &str, value: &str) -> Result<(), EnvError> {
        let env = self.id();
        let mut options = self.options();
        match options.iter().position(|(name, _)| *name == key) {
            Some(at) => {
                let (name, slot) = options.swap_remove(at);
                slot.set(name, value)
            }
            None => Err(EnvError::UnknownOption {
                env: env.to_string(),
                option: key.to_string(),
                known: options
                    .iter()
                    .map(|(name, _)| *name)
                    .collect::<Vec<_>>()
                    .join(", "),
            }),
        }
    }

    /// The task's option names (Gymnasium's keyword arguments), in the order of its docs.
    pub fn option_names(&self) -> Vec<&'static str> {
        let mut copy = self.clone();
        copy.options().into_iter().map(|(name, _)| name).collect()
    }

    /// Every option of the task by name, with the field its value goes to: the one place a
    /// name is written, so [`TaskConfig::set`] and its list of known names cannot disagree.
    fn options(&mut self) -> Vec<(&'static str, Slot<'_>)> {
        use Slot::{Body, Flag, Num, Span};
        match self {
            TaskConfig::Hopper(c) => vec![
                ("forward_reward_weight", Num(&mut c.forward_reward_weight)),
                ("ctrl_cost_weight", Num(&mut c.ctrl_cost_weight)),
                ("healthy_reward", Num(&mut c.healthy_reward)),
                (
                    "terminate_when_unhealthy",
                    Flag(&mut c.terminate_when_unhealthy),
                ),
                ("healthy_state_range", Span(&mut c.healthy_state_range)),
                ("healthy_z_range", Span(&mut c.healthy_z_range)),
                ("healthy_angle_range", Span(&mut c.healthy_angle_range)),
                ("reset_noise_scale", Num(&mut c.reset_noise_scale)),
                (
                    "exclude_current_positions_from_observation",
                    Flag(&mut c.exclude_current_positions_from_observation),
                ),
            ],
            TaskConfig::Walker2d(c) => vec![
                ("forward_reward_weight", Num(&mut c.forward_reward_weight)),
                ("ctrl_cost_weight", Num(&mut c.ctrl_cost_weight)),
                ("healthy_reward", Num(&mut c.healthy_reward)),
                (
                    "terminate_when_unhealthy",
                    Flag(&mut c.terminate_when_unhealthy),
                ),
                ("healthy_z_range", Span(&mut c.healthy_z_range)),
                ("healthy_angle_range", Span(&mut c.healthy_angle_range)),
                ("reset_noise_scale", Num(&mut c.reset_noise_scale)),
                (
                    "exclude_current_positions_from_observation",
                    Flag(&mut c.exclude_current_positions_from_observation),
                ),
            ],
            TaskConfig::HalfCheetah(c) => vec![
                ("forward_reward_weight", Num(&mut c.forward_reward_weight)),
                ("ctrl_cost_weight", Num(&mut c.ctrl_cost_weight)),
                ("reset_noise_scale", Num(&mut c.reset_noise_scale)),
                (
                    "exclude_current_positions_from_observation",
                    Flag(&mut c.exclude_current_positions_from_observation),
                ),
            ],
            TaskConfig::Ant(c) => vec![
                ("forward_reward_weight", Num(&mut c.forward_reward_weight)),
                ("ctrl_cost_weight", Num(&mut c.ctrl_cost_weight)),
                ("contact_cost_weight", Num(&mut c.contact_cost_weight)),
                ("healthy_reward", Num(&mut c.healthy_reward)),
                ("main_body", Body(&mut c.main_body)),
                (
                    "terminate_when_unhealthy",
                    Flag(&mut c.terminate_when_unhealthy),
                ),
                ("healthy_z_range", Span(&mut c.healthy_z_range)),
                ("contact_force_range", Span(&mut c.contact_force_range)),
                ("reset_noise_scale", Num(&mut c.reset_noise_scale)),
                (
                    "exclude_current_positions_from_observation",
                    Flag(&mut c.exclude_current_positions_from_observation),
                ),
                (
                    "include_cfrc_ext_in_observation",
                    Flag(&mut c.include_cfrc_ext_in_observation),
                ),
            ],
            TaskConfig::InvertedPendulum(c) => {
                vec![("reset_noise_scale", Num(&mut c.reset_noise_scale))]
            }
        }
    }

    /// Names of the reward terms (Gymnasium's `info` keys), in [`crate::env::StepOut::terms`] order.
    pub fn term_names(&self) -> &'static [&'static str] {
        match self {
            TaskConfig::Hopper(_) | TaskConfig::Walker2d(_) => &[
                "x_position",
                "z_distance_from_origin",
                "x_velocity",
                "reward_forward",
                "reward_ctrl",
                "reward_survive",
            ],
            TaskConfig::HalfCheetah(_) => {
                &["x_position", "x_velocity", "reward_forward", "reward_ctrl"]
            }
            TaskConfig::Ant(_) => &[
                "x_position",
                "y_position",
                "distance_from_origin",
                "x_velocity",
                "y_velocity",
                "reward_forward",
                "reward_ctrl",
                "reward_contact",
                "reward_survive",
            ],
            TaskConfig::InvertedPendulum(_) => &["reward_survive"],
        }
    }
}

/// Where one task option's value goes, by the kind of value it takes.
enum Slot<'a> {
    /// A finite number.
    Num(&'a mut f64),
    /// `true` / `false` (also `True`, `False`, `1`, `0`).
    Flag(&'a mut bool),
    /// A range `low,high` with `low <= high`.
    Span(&'a mut Range),
    /// A body id or name.
    Body(&'a mut MainBody),
}

impl Slot<'_> {
    /// Parses `value` for option `key` into its field; on bad input the field keeps its value.
    fn set(self, key: &'static str, value: &str) -> Result<(), EnvError> {
        match self {
            Slot::Num(field) => *field = num(key, value)?,
            Slot::Flag(field) => *field = flag(key, value)?,
            Slot::Span(field) => *field = range(key, value)?,
            Slot::Body(field) => *field = body(key, value)?,
        }
        Ok(())
    }
}

fn invalid(field: &'static str, value: &str, expected: &'static str) -> EnvError {
    EnvError::InvalidOption {
        field,
        value: value.to_string(),
        expected,
    }
}

fn parse_f64(s: &str) -> Option<f64> {
    match s.trim().trim_matches(|c| c == '"' || c == '\'') {
        "inf" | "+inf" | "Infinity" => Some(f64::INFINITY),
        "-inf" | "-Infinity" => Some(f64::NEG_INFINITY),
        t => t.parse::<f64>().ok().filter(|v| !v.is_nan()),
    }
}

/// A weight, reward or scale: finite (an infinite one passes Gymnasium but gives no usable
/// reward, e.g. `ctrl_cost_weight = inf` makes every reward `-inf` or NaN).
fn num(key: &'static str, value: &str) -> Result<f64, EnvError> {
    parse_f64(value)
        .filter(|v| v.is_finite())
        .ok_or_else(|| invalid(key, value, "a finite number"))
}

fn flag(key: &'static str, value: &str) -> Result<bool, EnvError> {
    match value.trim() {
        "true" | "True" | "1" => Ok(true),
        "false" | "False" | "0" => Ok(false),
        _ => Err(invalid(key, value, "true or false")),
    }
}

fn range(key: &'static str, value: &str) -> Result<Range, EnvError> {
    let inner = value
        .trim()
        .trim_start_matches(['[', '('])
        .trim_end_matches([']', ')']);
    let mut parts = inner.split(',').map(parse_f64);
    match (parts.next(), parts.next(), parts.next()) {
        (Some(Some(lo)), Some(Some(hi)), None) if lo <= hi => Ok((lo, hi)),
        _ => Err(invalid(key, value, "a range `low,high` with low <= high")),
    }
}

fn body(key: &'static str, value: &str) -> Result<MainBody, EnvError> {
    match value.trim() {
        "" => Err(invalid(key, value, "a body id or name")),
        v => Ok(match v.parse::<usize>() {
            Ok(id) => MainBody::Id(id),
            Err(_) => MainBody::Name(v.to_string()),
        }),
    }
}

/// A task resolved against its compiled model: everything the per-step code needs.
#[derive(Clone, Debug)]
pub(crate) struct Spec {
    pub config: TaskConfig,
    pub frame_skip: usize,
    pub max_episode_steps: u32,
    /// `model.opt.timestep * frame_skip` (Gymnasium's `dt`).
    pub dt: f64,
    pub nq: usize,
    pub nv: usize,
    pub nu: usize,
    pub nbody: usize,
    pub obs_dim: usize,
    /// Ant's main body id (0 otherwise).
    pub main_body: usize,
    /// `qpos0` of the model: Gymnasium's `init_qpos`.
    pub init_qpos: Vec<f64>,
    /// Zeros: Gymnasium's `init_qvel`.
    pub init_qvel: Vec<f64>,
    /// Whether the task reads `cfrc_ext`, so `mj_rnePostConstraint` must run after the step.
    pub needs_rne_post: bool,
}

impl Spec {
    pub fn new(
        config: TaskConfig,
        model: &MjModel,
        frame_skip: usize,
        max_episode_steps: u32,
    ) -> Result<Self, EnvError> {
        let m = model.ffi();
        let (nq, nv, nu, nbody) = (
            m.nq as usize,
            m.nv as usize,
            m.nu as usize,
            m.nbody as usize,
        );
        if !(1..=super::MAX_FRAME_SKIP).contains(&frame_skip) {
            return Err(EnvError::InvalidOption {
                field: "frame_skip",
                value: frame_skip.to_string(),
                expected: super::FRAME_SKIP_RANGE,
            });
        }
        if max_episode_steps == 0 {
            return Err(EnvError::InvalidOption {
                field: "max_episode_steps",
                value: "0".into(),
                expected: "at least 1",
            });
        }
        if nu == 0 {
            return Err(EnvError::Backend("the model has no actuators".into()));
        }
        // Each task reads fixed qpos entries: check the model has them.
        let (min_nq, exclude) = match &config {
            TaskConfig::Hopper(c) => (3, usize::from(c.exclude_current_positions_from_observation)),
            TaskConfig::Walker2d(c) => {
                (3, usize::from(c.exclude_current_positions_from_observation))
            }
            TaskConfig::HalfCheetah(c) => {
                (1, usize::from(c.exclude_current_positions_from_observation))
            }
            TaskConfig::Ant(c) => (
                3,
                2 * usize::from(c.exclude_current_positions_from_observation),
            ),
            TaskConfig::InvertedPendulum(_) => (2, 0),
        };
        if nq < min_nq {
            return Err(EnvError::Backend(format!(
                "{} reads qpos[0..{min_nq}], but the model has nq = {nq}",
                config.id()
            )));
        }
        let mut main_body = 0;
        let mut needs_rne_post = false;
        let mut obs_dim = nq - exclude + nv;
        if let TaskConfig::Ant(c) = &config {
            main_body =
                match &c.main_body {
                    MainBody::Id(id) => *id,
                    MainBody::Name(name) => model
                        .name_to_id(MjtObjBase::mjOBJ_BODY, name)
                        .ok_or_else(|| EnvError::InvalidOption {
                            field: "main_body",
                            value: name.clone(),
                            expected: "a body name of the model",
                        })?,
                };
            if main_body >= nbody {
                return Err(EnvError::InvalidOption {
                    field: "main_body",
                    value: main_body.to_string(),
                    expected: "a body id of the model",
                });
            }
            if c.include_cfrc_ext_in_observation {
                obs_dim += (nbody - 1) * 6;
            }
            needs_rne_post = c.include_cfrc_ext_in_observation || c.contact_cost_weight != 0.0;
        }
        let spec = Spec {
            frame_skip,
            max_episode_steps,
            dt: model.opt().timestep * frame_skip as f64,
            nq,
            nv,
            nu,
            nbody,
            obs_dim,
            main_body,
            init_qpos: model.qpos0().to_vec(),
            init_qvel: vec![0.0; nv],
            needs_rne_post,
            config,
        };
        // An infinite scale would start every episode from a non-finite state (Gymnasium
        // draws `U(-s, s)` for any `s`, so a negative one is the same distribution and kept).
        let scale = spec.noise().0;
        if !scale.is_finite() {
            return Err(EnvError::InvalidOption {
                field: "reset_noise_scale",
                value: scale.to_string(),
                expected: "a finite number",
            });
        }
        Ok(spec)
    }

    pub fn n_terms(&self) -> usize {
        self.config.term_names().len()
    }

    fn noise(&self) -> (f64, bool) {
        match &self.config {
            TaskConfig::Hopper(c) => (c.reset_noise_scale, false),
            TaskConfig::Walker2d(c) => (c.reset_noise_scale, false),
            TaskConfig::InvertedPendulum(c) => (c.reset_noise_scale, false),
            TaskConfig::HalfCheetah(c) => (c.reset_noise_scale, true),
            TaskConfig::Ant(c) => (c.reset_noise_scale, true),
        }
    }

    /// Reset noise on positions (Gymnasium's `reset_model`): `qpos = init_qpos + U(-s, s)`
    /// for all `nq` entries, drawn first.
    pub fn noise_qpos(&self, rng: &mut ChaCha8Rng, qpos: &mut [f64]) {
        let s = self.noise().0;
        for (q, q0) in qpos.iter_mut().zip(&self.init_qpos) {
            *q = q0 + uniform(rng, -s, s);
        }
    }

    /// Reset noise on velocities, drawn after the positions': `qvel = init_qvel + U(-s, s)`
    /// (Hopper, Walker2d, InvertedPendulum) or `init_qvel + s·N(0, 1)` (HalfCheetah, Ant).
    pub fn noise_qvel(&self, rng: &mut ChaCha8Rng, qvel: &mut [f64]) {
        let (s, normal) = self.noise();
        for (v, v0) in qvel.iter_mut().zip(&self.init_qvel) {
            *v = if normal {
                v0 + s * standard_normal(rng)
            } else {
                v0 + uniform(rng, -s, s)
            };
        }
    }

    /// The position the step's velocity is measured from: `qpos[0]` (x) or, for Ant, the main
    /// body's `xpos[0..2]` (which after `mj_step` lags qpos by one substep, as in Gymnasium).
    pub fn position(&self, d: &Data) -> [f64; 2] {
        match self.config {
            TaskConfig::Ant(_) => {
                let p = d.xpos()[self.main_body];
                [p[0], p[1]]
            }
            _ => [d.qpos()[0], 0.0],
        }
    }

    /// Writes the observation (Gymnasium's `_get_obs`) into `obs` (`obs_dim` long).
    pub fn observe(&self, d: &Data, obs: &mut [f64]) {
        let (qpos, qvel) = (d.qpos(), d.qvel());
        match &self.config {
            TaskConfig::Hopper(HopperConfig {
                exclude_current_positions_from_observation: ex,
                ..
            })
            | TaskConfig::Walker2d(Walker2dConfig {
                exclude_current_positions_from_observation: ex,
                ..
            }) => {
                let p = &qpos[usize::from(*ex)..];
                obs[..p.len()].copy_from_slice(p);
                // v5 clips the observed velocities (not the state) to ±10.
                for (o, v) in obs[p.len()..].iter_mut().zip(qvel) {
                    *o = v.clamp(-10.0, 10.0);
                }
            }
            TaskConfig::HalfCheetah(c) => {
                let p = &qpos[usize::from(c.exclude_current_positions_from_observation)..];
                obs[..p.len()].copy_from_slice(p);
                obs[p.len()..p.len() + qvel.len()].copy_from_slice(qvel);
            }
            TaskConfig::Ant(c) => {
                let p = &qpos[2 * usize::from(c.exclude_current_positions_from_observation)..];
                obs[..p.len()].copy_from_slice(p);
                let k = p.len() + qvel.len();
                obs[p.len()..k].copy_from_slice(qvel);
                if c.include_cfrc_ext_in_observation {
                    let (lo, hi) = c.contact_force_range;
                    let forces = d.cfrc_ext()[1..].iter().flatten();
                    for (o, f) in obs[k..].iter_mut().zip(forces) {
                        *o = clip(*f, lo, hi);
                    }
                }
            }
            TaskConfig::InvertedPendulum(_) => {
                obs[..qpos.len()].copy_from_slice(qpos);
                obs[qpos.len()..qpos.len() + qvel.len()].copy_from_slice(qvel);
            }
        }
    }

    /// Gymnasium's `_get_reset_info`: the position terms of the `info` that `reset` returns
    /// (none for InvertedPendulum), from the positions `q` (qpos).
    pub fn reset_info(&self, q: &[f64]) -> Vec<(&'static str, f64)> {
        match &self.config {
            TaskConfig::Hopper(_) | TaskConfig::Walker2d(_) => vec![
                ("x_position", q[0]),
                ("z_distance_from_origin", q[1] - self.init_qpos[1]),
            ],
            TaskConfig::HalfCheetah(_) => vec![("x_position", q[0])],
            TaskConfig::Ant(_) => vec![
                ("x_position", q[0]),
                ("y_position", q[1]),
                ("distance_from_origin", self.distance_from_origin(q)),
            ],
            TaskConfig::InvertedPendulum(_) => vec![],
        }
    }

    /// Ant's `np.linalg.norm(qpos[0:2] - init_qpos[0:2])`: BLAS `ddot`, which fuses the
    /// second product.
    fn distance_from_origin(&self, q: &[f64]) -> f64 {
        let dx = q[0] - self.init_qpos[0];
        let dy = q[1] - self.init_qpos[1];
        dy.mul_add(dy, dx * dx).sqrt()
    }

    /// Reward, terms and termination of a finished step (Gymnasium's `step` after
    /// `do_simulation`). `before` is [`Spec::position`] before the step, `obs` the observation
    /// already written. Returns `(reward, terminated)`.
    pub fn reward(
        &self,
        d: &Data,
        before: [f64; 2],
        action: &[f64],
        f32_actions: bool,
        obs: &[f64],
        terms: &mut [f64],
    ) -> (f64, bool) {
        let qpos = d.qpos();
        let dt = self.dt;
        match &self.config {
            TaskConfig::Hopper(c) => {
                let x_velocity = (qpos[0] - before[0]) / dt;
                let (zlo, zhi) = c.healthy_z_range;
                let (alo, ahi) = c.healthy_angle_range;
                let (slo, shi) = c.healthy_state_range;
                let (z, angle) = (qpos[1], qpos[2]);
                let state_ok = qpos[2..]
                    .iter()
                    .chain(d.qvel())
                    .all(|&s| slo < s && s < shi);
                let healthy = state_ok && zlo < z && z < zhi && alo < angle && angle < ahi;
                self.walker_reward(
                    terms,
                    qpos,
                    x_velocity,
                    (action, f32_actions),
                    healthy,
                    (
                        c.forward_reward_weight,
                        c.ctrl_cost_weight,
                        c.healthy_reward,
                    ),
                    c.terminate_when_unhealthy,
                )
            }
            TaskConfig::Walker2d(c) => {
                let x_velocity = (qpos[0] - before[0]) / dt;
                let (zlo, zhi) = c.healthy_z_range;
                let (alo, ahi) = c.healthy_angle_range;
                let (z, angle) = (qpos[1], qpos[2]);
                let healthy = zlo < z && z < zhi && alo < angle && angle < ahi;
                self.walker_reward(
                    terms,
                    qpos,
                    x_velocity,
                    (action, f32_actions),
                    healthy,
                    (
                        c.forward_reward_weight,
                        c.ctrl_cost_weight,
                        c.healthy_reward,
                    ),
                    c.terminate_when_unhealthy,
                )
            }
            TaskConfig::HalfCheetah(c) => {
                let x_velocity = (qpos[0] - before[0]) / dt;
                let forward = c.forward_reward_weight * x_velocity;
                let ctrl_cost = ctrl_cost(c.ctrl_cost_weight, action, f32_actions);
                terms.copy_from_slice(&[qpos[0], x_velocity, forward, -ctrl_cost]);
                (forward - ctrl_cost, false)
            }
            TaskConfig::Ant(c) => {
                let after = self.position(d);
                let x_velocity = (after[0] - before[0]) / dt;
                let y_velocity = (after[1] - before[1]) / dt;
                let (zlo, zhi) = c.healthy_z_range;
                let finite = qpos.iter().chain(d.qvel()).all(|v| v.is_finite());
                let healthy = finite && zlo <= qpos[2] && qpos[2] <= zhi;
                let forward = x_velocity * c.forward_reward_weight;
                let survive = if healthy { c.healthy_reward } else { 0.0 };
                let ctrl_cost = ctrl_cost(c.ctrl_cost_weight, action, f32_actions);
                let contact_cost = if self.needs_rne_post {
                    let (lo, hi) = c.contact_force_range;
                    let f = d.cfrc_ext();
                    c.contact_cost_weight
                        * np_sum(self.nbody * 6, &|i| {
                            let v = clip(f[i / 6][i % 6], lo, hi);
                            v * v
                        })
                } else {
                    0.0
                };
                terms.copy_from_slice(&[
                    qpos[0],
                    qpos[1],
                    self.distance_from_origin(qpos),
                    x_velocity,
                    y_velocity,
                    forward,
                    -ctrl_cost,
                    -contact_cost,
                    survive,
                ]);
                let reward = (forward + survive) - (ctrl_cost + contact_cost);
                (reward, !healthy && c.terminate_when_unhealthy)
            }
            TaskConfig::InvertedPendulum(_) => {
                let terminated = !obs.iter().all(|v| v.is_finite()) || obs[1].abs() > 0.2;
                let reward = if terminated { 0.0 } else { 1.0 };
                terms[0] = reward;
                (reward, terminated)
            }
        }
    }

    /// Hopper and Walker2d: `reward = (forward + survive) - ctrl_cost`.
    #[allow(clippy::too_many_arguments)]
    fn walker_reward(
        &self,
        terms: &mut [f64],
        qpos: &[f64],
        x_velocity: f64,
        (action, f32_actions): (&[f64], bool),
        healthy: bool,
        (forward_w, ctrl_w, healthy_reward): (f64, f64, f64),
        terminate_when_unhealthy: bool,
    ) -> (f64, bool) {
        let forward = forward_w * x_velocity;
        let survive = if healthy { healthy_reward } else { 0.0 };
        let ctrl_cost = ctrl_cost(ctrl_w, action, f32_actions);
        terms.copy_from_slice(&[
            qpos[0],
            qpos[1] - self.init_qpos[1],
            x_velocity,
            forward,
            -ctrl_cost,
            survive,
        ]);
        (
            (forward + survive) - ctrl_cost,
            !healthy && terminate_when_unhealthy,
        )
    }
}

/// `np.clip`: NaN stays NaN.
fn clip(v: f64, lo: f64, hi: f64) -> f64 {
    if v < lo {
        lo
    } else if v > hi {
        hi
    } else {
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A value of the option's kind that differs from its default, and one it must refuse.
    fn values(slot: &Slot<'_>) -> (&'static str, &'static str) {
        match slot {
            Slot::Num(_) => ("0.123", "fast"),
            Slot::Flag(now) => (if **now { "false" } else { "true" }, "maybe"),
            Slot::Span(_) => ("[-0.5, 0.25]", "2,1"),
            Slot::Body(_) => ("7", " "),
        }
    }

    #[test]
    fn every_listed_option_sets_its_own_field_and_only_it() {
        for id in TASK_IDS {
            let default = TaskConfig::from_id(id).unwrap();
            let names = default.option_names();
            let mut seen = std::collections::BTreeSet::new();
            assert!(names.iter().all(|n| seen.insert(*n)), "{id}: a name twice");
            let mut one_change_each = Vec::new();
            for name in &names {
                let (good, bad) = {
                    let mut copy = default.clone();
                    let options = copy.options();
                    let (_, slot) = options.iter().find(|(n, _)| n == name).unwrap();
                    values(slot)
                };
                let mut probe = default.clone();
                match probe.set(name, bad) {
                    Err(EnvError::InvalidOption { field, .. }) => assert_eq!(field, *name),
                    other => panic!("{id}.{name} = {bad:?}: expected InvalidOption, got {other:?}"),
                }
                assert_eq!(
                    probe, default,
                    "{id}.{name}: a refused value changed the config"
                );
                probe.set(name, good).unwrap();
                assert_ne!(probe, default, "{id}.{name} = {good}: nothing changed");
                one_change_each.push(probe);
            }
            // Distinct options land in distinct fields: no two one-option changes are equal.
            for (i, a) in one_change_each.iter().enumerate() {
                for b in &one_change_each[i + 1..] {
                    assert_ne!(a, b, "{id}: two options wrote the same field");
                }
            }
            match default.clone().set("no_such_option", "1") {
                Err(EnvError::UnknownOption { env, known, .. }) => {
                    assert_eq!(env, id);
                    assert_eq!(known, names.join(", "));
                }
                other => panic!("{id}: expected UnknownOption, got {other:?}"),
            }
        }
    }
}
