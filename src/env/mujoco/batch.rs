//! [`BatchEnv`]: one model, `N` instances, stepped in parallel with rayon.
//!
//! Memory layout: an instance is held compactly — its `mjSTATE_INTEGRATION` state (a few
//! hundred numbers), the one derived value a step reads before it runs (the main body's
//! `xpos`), its last observation and its reset stream — and it is stepped inside one of a few
//! working `MjData`s, one per pool thread: loaded (`mj_setState`), stepped, stored back
//! (`mj_getState`). A working `MjData` is touched on every step, so it stays in the core's
//! cache; `N` full `MjData`s (one each, as before) did not fit and their resets' memsets went
//! to memory. This is how `mujoco.rollout` steps many states with one `MjData` per thread.
//!
//! Determinism: every instance is stepped by the same sequential code from its own state and
//! its own reset stream `(seed, purpose, i)`; the parallel loop only maps independent blocks of
//! instances, whose size depends on `N` alone (never on the thread count), and the only
//! reduction (the count of unstable resets) runs serially in instance order. Which working
//! `MjData` steps an instance depends on the thread, but no number does: `mj_step` reads
//! nothing of an `MjData` but its integration state (MuJoCo's definition of
//! `mjSTATE_INTEGRATION`), which loading sets whole, and a reset starts with `mj_resetData`.
//! The one other value read, `xpos` of the main body, is set with the state. So every thread
//! count and every blocking gives the same bits (tested, and the golden replays pass).

use super::MujocoConfig;
use super::task::Spec;
use crate::env::{EnvError, StepOut, VecEnv, check_actions};
use crate::rng::{Purpose, StreamState, stream};
use mujoco_rs::prelude::*;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::{Arc, Mutex, PoisonError};

/// Blocks of instances per parallel step (a function of nothing but this constant and `N`).
const BLOCKS: usize = 64;

/// When an instance whose episode ended is reset: Gymnasium 1.x's `AutoresetMode`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum AutoReset {
    /// In the step that ends the episode: [`StepOut::obs`] is already the next episode's first
    /// observation and [`StepOut::final_obs`] the last one of the ended episode (the training
    /// loop's mode, and the default).
    #[default]
    SameStep,
    /// Gymnasium's default: the step that ends the episode reports its last observation in
    /// [`StepOut::obs`] (and `final_obs`); the *next* step ignores that instance's action and
    /// reports the first observation of the new episode with reward 0, neither terminated nor
    /// truncated, and all reward terms 0 ([`BatchEnv::reset_step`] is then `true`). The reset
    /// itself (its noise draw) happens at the end of the ending step, so [`BatchEnv::set_state`]
    /// in between replaces the new episode's first state, and the next step reports that one.
    NextStep,
    /// Never: the caller resets instances with [`BatchEnv::reset_some`]. An instance that
    /// MuJoCo flags unstable is still reset at once (as in `SameStep`).
    Disabled,
}

/// One simulated instance, held compactly (see the module docs).
struct Instance {
    /// `mj_getState(mjSTATE_INTEGRATION)`: time, qpos, qvel, act, warm start, controls, ….
    state: Box<[f64]>,
    /// `xpos` of the body the task measures its velocity from: after `mj_step` it lags qpos
    /// by one substep, so it cannot be recomputed from the state, and a step reads it first.
    xpos_main: [f64; 3],
    /// The observation of the current state, as the last step, reset or `set_state` made it.
    obs: Box<[f64]>,
    rng: ChaCha8Rng,
    elapsed: u32,
    /// [`AutoReset::NextStep`]: the episode ended in the last step and the instance has been
    /// reset; the next step reports its state instead of stepping it.
    pending: bool,
    /// The last step of this instance was such a reset step.
    reset_step: bool,
}

/// The working `MjData`s: one per pool thread (see the module docs).
struct Workers {
    datas: Vec<Mutex<MjData<Arc<MjModel>>>>,
}

impl Workers {
    fn new(model: &Arc<MjModel>, count: usize) -> Result<Self, EnvError> {
        let datas = (0..count.max(1))
            .map(|_| {
                MjData::try_new(model.clone())
                    .map(Mutex::new)
                    .map_err(|e| EnvError::Backend(format!("cannot allocate MjData: {e}")))
            })
            .collect::<Result<_, _>>()?;
        Ok(Workers { datas })
    }

    /// Runs `f` on the calling thread's working `MjData`. A pool thread never waits here: its
    /// index is its own, and `f` starts no parallel work. A caller outside the pool (or in a
    /// larger pool than the one the batch was made in) shares one by index and may wait; the
    /// bits are the same either way.
    fn with<R>(&self, f: impl FnOnce(&mut MjData<Arc<MjModel>>) -> R) -> R {
        let k = rayon::current_thread_index().unwrap_or(0) % self.datas.len();
        // A panic inside `f` leaves nothing to distrust: every use sets the state it reads.
        let mut data = self.datas[k].lock().unwrap_or_else(PoisonError::into_inner);
        f(&mut data)
    }
}

/// `N` instances of one MuJoCo task (see the module docs of [`crate::env::mujoco`]).
pub struct BatchEnv {
    spec: Spec,
    model: Arc<MjModel>,
    instances: Vec<Instance>,
    workers: Workers,
    purpose: Purpose,
    low: Vec<f64>,
    high: Vec<f64>,
    /// Instances per parallel block.
    block: usize,
    auto_reset: AutoReset,
    /// Control costs in NumPy's float32 arithmetic (see [`BatchEnv::set_f32_actions`]).
    f32_actions: bool,
    unstable_resets: u64,
}

impl BatchEnv {
    /// Builds `num_envs` instances (1 to [`MAX_INSTANCES`](crate::env::MAX_INSTANCES)); each
    /// starts reset from stream `(0, EnvReset, i)` — call [`VecEnv::reset`] with the run's seed
    /// before use.
    pub fn new(config: MujocoConfig, num_envs: usize) -> Result<Self, EnvError> {
        if num_envs == 0 || num_envs > crate::env::MAX_INSTANCES {
            return Err(EnvError::InvalidOption {
                field: "num_envs",
                value: num_envs.to_string(),
                expected: crate::env::MAX_INSTANCES_TEXT,
            });
        }
        let model = Arc::new(config.load_model()?);
        let spec = Spec::new(
            config.task,
            &model,
            config.frame_skip,
            config.max_episode_steps,
        )?;
        let limited = model.actuator_ctrllimited();
        let range = model.actuator_ctrlrange();
        let (low, high) = (0..spec.nu)
            .map(|a| {
                if limited[a] {
                    (range[a][0], range[a][1])
                } else {
                    (f64::NEG_INFINITY, f64::INFINITY)
                }
            })
            .unzip();
        let state_size = model.state_size(STATE_SPEC);
        let instances = (0..num_envs)
            .map(|i| Instance {
                state: vec![0.0; state_size].into_boxed_slice(),
                xpos_main: [0.0; 3],
                obs: vec![0.0; spec.obs_dim].into_boxed_slice(),
                rng: stream(0, Purpose::EnvReset, i as u64),
                elapsed: 0,
                pending: false,
                reset_step: false,
            })
            .collect();
        let workers = Workers::new(&model, rayon::current_num_threads().min(num_envs))?;
        let mut env = BatchEnv {
            block: num_envs.div_ceil(BLOCKS),
            spec,
            model,
            instances,
            workers,
            purpose: Purpose::EnvReset,
            low,
            high,
            auto_reset: AutoReset::SameStep,
            f32_actions: false,
            unstable_resets: 0,
        };
        let mut obs = vec![0.0; num_envs * env.spec.obs_dim];
        env.reset(0, &mut obs)?;
        Ok(env)
    }

    /// Draws reset noise from streams of `purpose` (e.g. [`Purpose::EvalEnvReset`]).
    pub fn with_purpose(mut self, purpose: Purpose) -> Self {
        self.purpose = purpose;
        self
    }

    /// The Gymnasium id of the task.
    pub fn env_id(&self) -> &'static str {
        self.spec.config.id()
    }

    /// Physics steps (`mj_step` calls) per environment step.
    pub fn frame_skip(&self) -> usize {
        self.spec.frame_skip
    }

    /// The shared compiled model.
    pub fn model(&self) -> &MjModel {
        &self.model
    }

    /// Instances reset because MuJoCo flagged them unstable, since construction.
    pub fn unstable_resets(&self) -> u64 {
        self.unstable_resets
    }

    /// Switches auto-reset off (for replaying recorded episodes past their end).
    pub(crate) fn set_auto_reset(&mut self, on: bool) {
        self.set_autoreset_mode(if on {
            AutoReset::SameStep
        } else {
            AutoReset::Disabled
        });
    }

    /// Chooses when finished episodes are reset (see [`AutoReset`]); clears any reset an
    /// instance was waiting for under [`AutoReset::NextStep`] (it has already been reset).
    pub fn set_autoreset_mode(&mut self, mode: AutoReset) {
        self.auto_reset = mode;
        for inst in &mut self.instances {
            inst.pending = false;
        }
    }

    /// Whether the actions of the following steps are float32 values (widened to f64):
    /// Gymnasium's action spaces are float32, and with a float32 action NumPy computes the
    /// control cost `weight * np.sum(np.square(action))` in float32, so this makes the
    /// reward and its `reward_ctrl` term the same bits as Gymnasium's (the Python bindings
    /// set it from the dtype of each step's actions). Off by default: f64 throughout.
    pub fn set_f32_actions(&mut self, on: bool) {
        self.f32_actions = on;
    }

    /// The current [`AutoReset`] mode.
    pub fn autoreset_mode(&self) -> AutoReset {
        self.auto_reset
    }

    /// Whether instance `i`'s last step was an [`AutoReset::NextStep`] reset step (its action
    /// ignored, reward 0, the new episode's first observation reported).
    pub fn reset_step(&self, i: usize) -> bool {
        self.instances[i].reset_step
    }

    /// Resets the instances selected by `mask` (all when `None`), each from its own stream:
    /// re-seeded to `(seed, purpose, i)` first when `seed` is given, continued otherwise, and
    /// writes their observations into their rows of `obs` (`N × obs_dim`; other rows are left
    /// as they are). [`VecEnv::reset`] is `reset_some(Some(seed), None, obs)`.
    pub fn reset_some(
        &mut self,
        seed: Option<u64>,
        mask: Option<&[bool]>,
        obs: &mut [f64],
    ) -> Result<(), EnvError> {
        let od = self.spec.obs_dim;
        let n = self.instances.len();
        if obs.len() != n * od {
            return Err(EnvError::InvalidOption {
                field: "obs",
                value: format!("buffer of length {}", obs.len()),
                expected: "num_envs × obs_dim",
            });
        }
        if let Some(m) = mask
            && m.len() != n
        {
            return Err(EnvError::InvalidOption {
                field: "reset_mask",
                value: format!("{} entries", m.len()),
                expected: "one entry per instance (num_envs)",
            });
        }
        let (spec, purpose, block, workers) = (&self.spec, self.purpose, self.block, &self.workers);
        self.instances
            .par_chunks_mut(block)
            .zip(obs.par_chunks_mut(block * od))
            .enumerate()
            .for_each(|(b, (insts, obs))| {
                workers.with(|d| {
                    for (k, (inst, o)) in insts.iter_mut().zip(obs.chunks_mut(od)).enumerate() {
                        let i = b * block + k;
                        if mask.is_some_and(|m| !m[i]) {
                            continue;
                        }
                        if let Some(seed) = seed {
                            inst.rng = stream(seed, purpose, i as u64);
                        }
                        reset_instance(spec, d, inst);
                        inst.pending = false;
                        inst.reset_step = false;
                        o.copy_from_slice(&inst.obs);
                    }
                })
            });
        Ok(())
    }

    /// `qpos` of instance `i`.
    pub fn qpos(&self, i: usize) -> &[f64] {
        &self.instances[i].state[QPOS_AT..QPOS_AT + self.spec.nq]
    }

    /// `qvel` of instance `i`.
    pub fn qvel(&self, i: usize) -> &[f64] {
        let at = QPOS_AT + self.spec.nq;
        &self.instances[i].state[at..at + self.spec.nv]
    }

    /// Puts instance `i` in state `(qpos, qvel)` the way Gymnasium's reset does
    /// (`mj_resetData`, set, `mj_forward`) and restarts its episode clock.
    pub fn set_state(&mut self, i: usize, qpos: &[f64], qvel: &[f64]) -> Result<(), EnvError> {
        let (nq, nv) = (self.spec.nq, self.spec.nv);
        if i >= self.instances.len() {
            return Err(EnvError::InvalidOption {
                field: "instance",
                value: i.to_string(),
                expected: "an index below num_envs",
            });
        }
        for (field, v, n) in [("qpos", qpos, nq), ("qvel", qvel, nv)] {
            if v.len() != n {
                return Err(EnvError::InvalidOption {
                    field,
                    value: format!("{} values", v.len()),
                    expected: "one value per model coordinate (nq for qpos, nv for qvel)",
                });
            }
            if let Some(k) = v.iter().position(|x| !x.is_finite()) {
                return Err(EnvError::InvalidOption {
                    field,
                    value: format!("[{k}] = {}", v[k]),
                    expected: "finite numbers",
                });
            }
        }
        let (spec, inst) = (&self.spec, &mut self.instances[i]);
        self.workers.with(|d| {
            d.reset();
            d.qpos_mut().copy_from_slice(qpos);
            d.qvel_mut().copy_from_slice(qvel);
            d.forward();
            store(spec, d, inst);
        });
        inst.elapsed = 0;
        Ok(())
    }

    /// Gymnasium's reset `info` of instance `i` (`x_position`, …; empty for
    /// InvertedPendulum), computed from its current state: what `reset` reports when called
    /// right after one.
    pub fn reset_info(&self, i: usize) -> Vec<(&'static str, f64)> {
        self.spec.reset_info(self.qpos(i))
    }

    /// Writes the current observation of instance `i` into `obs` (`obs_dim` long).
    pub fn observe(&self, i: usize, obs: &mut [f64]) {
        obs.copy_from_slice(&self.instances[i].obs);
    }
}

/// Everything needed to continue a [`BatchEnv`] bit for bit (for checkpoints).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnvSnapshot {
    /// The task id, e.g. `Hopper-v5` (a restore into another task is refused).
    pub env_id: String,
    /// One entry per instance, in instance order.
    pub instances: Vec<InstanceSnapshot>,
    /// Instances reset after instability so far ([`BatchEnv::unstable_resets`]).
    pub unstable_resets: u64,
}

/// One instance of an [`EnvSnapshot`] (the same fields as an instance holds).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InstanceSnapshot {
    /// `mj_getState(mjSTATE_INTEGRATION)`: time, qpos, qvel, act, warm start, controls, ….
    pub state: Vec<f64>,
    /// `xpos` of the body the task measures its velocity from: after `mj_step` it lags qpos
    /// by one substep, so it cannot be recomputed from the state.
    pub xpos_main: [f64; 3],
    /// The reset-noise stream.
    pub rng: StreamState,
    /// Steps in the current episode.
    pub elapsed: u32,
}

const STATE_SPEC: u32 = MjtState::mjSTATE_INTEGRATION as u32;
/// Where qpos starts in an `mjSTATE_INTEGRATION` state: after `time` (MuJoCo orders the
/// components by their bit, and `mjSTATE_TIME` is the lowest).
const QPOS_AT: usize = 1;

impl BatchEnv {
    /// Captures every instance (see [`EnvSnapshot`]).
    pub fn snapshot(&self) -> EnvSnapshot {
        EnvSnapshot {
            env_id: self.env_id().to_string(),
            instances: self
                .instances
                .iter()
                .map(|inst| InstanceSnapshot {
                    state: inst.state.to_vec(),
                    xpos_main: inst.xpos_main,
                    rng: StreamState::capture(&inst.rng),
                    elapsed: inst.elapsed,
                })
                .collect(),
            unstable_resets: self.unstable_resets,
        }
    }

    /// Continues from `snap`, taken from a `BatchEnv` of the same task and size.
    pub fn restore(&mut self, snap: &EnvSnapshot) -> Result<(), EnvError> {
        if snap.env_id != self.env_id() || snap.instances.len() != self.instances.len() {
            return Err(EnvError::InvalidOption {
                field: "snapshot",
                value: format!("{} × {}", snap.instances.len(), snap.env_id),
                expected: "a snapshot of the same task and number of instances",
            });
        }
        let size = self.model.state_size(STATE_SPEC);
        if let Some(k) = snap.instances.iter().position(|s| s.state.len() != size) {
            return Err(EnvError::InvalidOption {
                field: "snapshot",
                value: format!(
                    "instance {k}: {} state values",
                    snap.instances[k].state.len()
                ),
                expected: "mj_stateSize(mjSTATE_INTEGRATION) values per instance",
            });
        }
        // Every state is tried before any instance changes: a refused snapshot leaves the batch
        // as it was.
        let spec = &self.spec;
        let restored = self.workers.with(|d| {
            snap.instances
                .iter()
                .enumerate()
                .map(|(k, s)| {
                    // As a fresh MjData given this state: its other fields zero (reset), so
                    // the observation is what it was when the snapshot was taken from one.
                    d.reset();
                    d.set_state(&s.state, STATE_SPEC).map_err(|e| {
                        EnvError::Backend(format!("cannot restore instance {k}'s state: {e}"))
                    })?;
                    d.xpos_mut()[spec.main_body] = s.xpos_main;
                    let mut obs = vec![0.0; spec.obs_dim].into_boxed_slice();
                    spec.observe(d, &mut obs);
                    Ok(obs)
                })
                .collect::<Result<Vec<_>, EnvError>>()
        })?;
        for ((inst, s), obs) in self.instances.iter_mut().zip(&snap.instances).zip(restored) {
            inst.state.copy_from_slice(&s.state);
            inst.xpos_main = s.xpos_main;
            inst.obs = obs;
            inst.rng = s.rng.restore();
            inst.elapsed = s.elapsed;
        }
        self.unstable_resets = snap.unstable_resets;
        Ok(())
    }
}

/// Gymnasium's reset of one instance, in the working `d`: `mj_resetData`, noise from the
/// instance's stream, `mj_forward`; stored back with its observation.
fn reset_instance(spec: &Spec, d: &mut MjData<Arc<MjModel>>, inst: &mut Instance) {
    d.reset();
    spec.noise_qpos(&mut inst.rng, d.qpos_mut());
    spec.noise_qvel(&mut inst.rng, d.qvel_mut());
    d.forward();
    store(spec, d, inst);
    inst.elapsed = 0;
}

/// Puts `inst` into the working `d` for a step: its integration state, the main body's
/// `xpos`, and no warnings (a live instance has none: any warning resets it).
fn load(spec: &Spec, d: &mut MjData<Arc<MjModel>>, inst: &Instance) {
    // Every stored state was read by mj_getState of this model, or checked by `restore`.
    d.set_state(&inst.state, STATE_SPEC)
        .expect("a state read by mj_getState sets back");
    d.xpos_mut()[spec.main_body] = inst.xpos_main;
    for w in d.warning_mut().iter_mut() {
        w.number = 0;
        w.lastinfo = 0;
    }
}

/// Takes `d`'s state, main-body `xpos` and observation back into `inst`.
fn store(spec: &Spec, d: &MjData<Arc<MjModel>>, inst: &mut Instance) {
    d.read_state_into(STATE_SPEC, &mut inst.state);
    inst.xpos_main = d.xpos()[spec.main_body];
    spec.observe(d, &mut inst.obs);
}

/// Flags of one instance's step.
#[derive(Clone, Copy, Default)]
struct Flags {
    terminated: bool,
    truncated: bool,
    unstable: bool,
}

/// What the step of every instance shares: the task and the batch's modes.
#[derive(Clone, Copy)]
struct Rules<'a> {
    spec: &'a Spec,
    auto_reset: AutoReset,
    f32_actions: bool,
}

/// One environment step of one instance, in the working `d`; writes `obs`, `final_obs`, `terms`.
fn step_instance(
    rules: Rules<'_>,
    d: &mut MjData<Arc<MjModel>>,
    inst: &mut Instance,
    action: &[f64],
    obs: &mut [f64],
    final_obs: &mut [f64],
    terms: &mut [f64],
) -> (f64, Flags) {
    let Rules {
        spec,
        auto_reset,
        f32_actions,
    } = rules;
    inst.reset_step = inst.pending;
    if inst.pending {
        // NextStep: the episode ended last step and the instance was reset then; report the
        // new episode's first observation (of whatever state set_state may have put since).
        inst.pending = false;
        obs.copy_from_slice(&inst.obs);
        final_obs.copy_from_slice(obs);
        terms.fill(0.0);
        return (0.0, Flags::default());
    }
    load(spec, d, inst);
    let before = spec.position(d);
    // Out-of-range values go to MuJoCo as they are; it clamps them to ctrlrange.
    d.ctrl_mut().copy_from_slice(action);
    for _ in 0..spec.frame_skip {
        d.step();
    }
    if spec.needs_rne_post {
        d.rne_post_constraint();
    }
    spec.observe(d, obs);
    d.read_state_into(STATE_SPEC, &mut inst.state);
    inst.xpos_main = d.xpos()[spec.main_body];
    inst.obs.copy_from_slice(obs);
    let (mut reward, mut terminated) = spec.reward(d, before, action, f32_actions, obs, terms);
    inst.elapsed += 1;
    let mut truncated = inst.elapsed >= spec.max_episode_steps;
    let finite = reward.is_finite()
        && obs.iter().all(|v| v.is_finite())
        && terms.iter().all(|v| v.is_finite());
    let unstable = !finite || d.warning().iter().any(|w| w.number > 0);
    if unstable {
        // Never continued, never a NaN handed out: the episode is cut (bootstrap-able) and
        // the instance reset below.
        terminated = false;
        truncated = true;
        if !reward.is_finite() {
            reward = 0.0;
        }
        for t in terms.iter_mut().filter(|t| !t.is_finite()) {
            *t = 0.0;
        }
    }
    final_obs.copy_from_slice(obs);
    if (terminated || truncated || unstable) && (auto_reset != AutoReset::Disabled || unstable) {
        reset_instance(spec, d, inst);
        let finite_final = final_obs.iter().all(|v| v.is_finite());
        if auto_reset == AutoReset::NextStep {
            // `obs` keeps the episode's last observation; the next step reports the reset.
            inst.pending = true;
        }
        if auto_reset != AutoReset::NextStep || !finite_final {
            obs.copy_from_slice(&inst.obs);
        }
        if !finite_final {
            final_obs.copy_from_slice(obs);
        }
    }
    (
        reward,
        Flags {
            terminated,
            truncated,
            unstable,
        },
    )
}

impl VecEnv for BatchEnv {
    /// An instance's state and observation, plus its share of the working `MjData`s (their
    /// arenas and an allowance for their arrays; one per pool thread).
    fn instance_bytes(&self) -> usize {
        let m = self.model.ffi();
        let data = m.narena as usize + 64 * (m.nq + m.nv + m.nu + m.nbody) as usize * 8;
        let own = 8 * (self.model.state_size(STATE_SPEC) + self.spec.obs_dim) + 128;
        own + (data * self.workers.datas.len()).div_ceil(self.instances.len())
    }

    fn save_state(&self) -> Option<crate::env::EnvState> {
        Some(crate::env::EnvState::Mujoco(self.snapshot()))
    }

    fn load_state(&mut self, state: &crate::env::EnvState) -> Result<(), EnvError> {
        match state {
            crate::env::EnvState::Mujoco(s) => self.restore(s),
            _ => Err(EnvError::InvalidOption {
                field: "snapshot",
                value: "the state of another environment".into(),
                expected: "a MuJoCo snapshot",
            }),
        }
    }

    fn num_envs(&self) -> usize {
        self.instances.len()
    }

    fn obs_dim(&self) -> usize {
        self.spec.obs_dim
    }

    fn act_dim(&self) -> usize {
        self.spec.nu
    }

    fn action_bounds(&self) -> (&[f64], &[f64]) {
        (&self.low, &self.high)
    }

    fn term_names(&self) -> &[&'static str] {
        self.spec.config.term_names()
    }

    fn reset(&mut self, seed: u64, obs: &mut [f64]) -> Result<(), EnvError> {
        self.reset_some(Some(seed), None, obs)
    }

    fn step(&mut self, actions: &[f64], out: &mut StepOut) -> Result<(), EnvError> {
        let (n, od, ad, nt) = (
            self.instances.len(),
            self.spec.obs_dim,
            self.spec.nu,
            self.spec.n_terms(),
        );
        check_actions(actions, n, ad)?;
        if out.obs.len() != n * od
            || out.final_obs.len() != n * od
            || out.reward.len() != n
            || out.terminated.len() != n
            || out.truncated.len() != n
            || out.unstable.len() != n
            || out.terms.len() != n * nt
        {
            *out = StepOut::new(n, od, nt);
        }
        let (block, workers) = (self.block, &self.workers);
        let rules = Rules {
            spec: &self.spec,
            auto_reset: self.auto_reset,
            f32_actions: self.f32_actions,
        };
        if n == 1 {
            // One instance: nothing to share out, and handing it to a pool thread and back
            // would cost two thread wake-ups per step (same code, same bits).
            let inst = &mut self.instances[0];
            let (reward, f) = workers.with(|d| {
                step_instance(
                    rules,
                    d,
                    inst,
                    actions,
                    &mut out.obs,
                    &mut out.final_obs,
                    &mut out.terms,
                )
            });
            out.reward[0] = reward;
            out.terminated[0] = f.terminated;
            out.truncated[0] = f.truncated;
            out.unstable[0] = f.unstable;
            self.unstable_resets += u64::from(f.unstable);
            return Ok(());
        }
        (
            self.instances.par_chunks_mut(block),
            actions.par_chunks(block * ad),
            out.obs.par_chunks_mut(block * od),
            out.final_obs.par_chunks_mut(block * od),
            out.terms.par_chunks_mut(block * nt),
            out.reward.par_chunks_mut(block),
            out.terminated.par_chunks_mut(block),
            out.truncated.par_chunks_mut(block),
            out.unstable.par_chunks_mut(block),
        )
            .into_par_iter()
            .for_each(|(insts, a, o, fo, t, r, te, tr, un)| {
                workers.with(|d| {
                    for (k, inst) in insts.iter_mut().enumerate() {
                        let (reward, f) = step_instance(
                            rules,
                            d,
                            inst,
                            &a[k * ad..(k + 1) * ad],
                            &mut o[k * od..(k + 1) * od],
                            &mut fo[k * od..(k + 1) * od],
                            &mut t[k * nt..(k + 1) * nt],
                        );
                        r[k] = reward;
                        te[k] = f.terminated;
                        tr[k] = f.truncated;
                        un[k] = f.unstable;
                    }
                })
            });
        self.unstable_resets += out.unstable.iter().filter(|&&u| u).count() as u64;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `MjData<Arc<MjModel>>` must be `Send` for the rayon loop, and `BatchEnv` for `VecEnv`.
    #[test]
    fn instances_and_the_batch_are_send() {
        fn assert_send<T: Send>() {}
        assert_send::<MjData<Arc<MjModel>>>();
        assert_send::<MjData<&MjModel>>();
        assert_send::<BatchEnv>();
    }
}
