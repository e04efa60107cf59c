//! The training loop (the paper's Algorithm 1), evaluation and the run folder.
//!
//! ```text
//! warm-up:  W env steps with uniform random actions in the action bounds
//! epoch k:  E env steps; after each step of the N envs, N SAC updates (one per env step)
//!           then 10 episodes of the deterministic policy tanh(μ_T) on separate eval envs
//!           and one row of metrics
//! ```
//!
//! The run folder holds `metrics.csv` (one row per epoch, only seed-determined numbers, each
//! row flushed as it is written), `timing.csv` (wall-clock figures, same rows) and, at the
//! end, `summary.json` (with `params_sha256`). A run never overwrites a folder that already
//! holds files unless asked to ([`RunOptions::force`]).
//!
//! Randomness, all from `rng::stream(seed, purpose, index)`: training env resets
//! (`EnvReset`, index = instance), evaluation env resets (`EvalEnvReset`, reset with
//! `seed + epoch·2³²` so each epoch sees fresh start states), warm-up actions (`WarmupAction`,
//! instance), exploration noise (`Exploration`, instance), minibatch indices
//! (`ReplaySample`, 0), reparameterisation noise (`UpdateNoise`, 0) and network
//! initialisation (`NetworkInit`, 0–2).

pub mod checkpoint_file;
pub mod metrics;
pub mod plot;

use crate::agent::explore::{Algo, ExploreConfig, ExploreTotals, Explorer};
use crate::agent::policy::scale_action;
use crate::agent::replay::{Batch, DEFAULT_CAPACITY, Replay, ReplayError};
use crate::agent::sac::{AgentError, Sac, SacConfig};
use crate::env::{self, EnvError, EnvOptions, StepOut, VecEnv};
use crate::rng::{self, Purpose};
use metrics::{EpochRow, MetricsWriter, Summary, TimingRow};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Instant;
use thiserror::Error;

/// Everything that determines a run. Defaults are the paper's (Appendix B), except the
/// environment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Task name, e.g. `Pendulum-v1`, `Hopper-v5`.
    pub env: String,
    /// Task options `(name, value)` passed to [`env::make`] (e.g. `ctrl_cost_weight`).
    pub env_options: Vec<(String, String)>,
    /// Exploration rule.
    pub algo: Algo,
    /// The run's seed (keys every random stream).
    pub seed: u64,
    /// Environment steps in total, warm-up included.
    pub total_steps: u64,
    /// Training environment instances `N`, stepped together.
    pub num_envs: usize,
    /// Warm-up steps with uniform random actions (rounded up to a multiple of `N`).
    pub warmup: u64,
    /// Environment steps per epoch (a multiple of `N`); also the updates per epoch.
    pub epoch_steps: u64,
    /// Evaluation episodes per epoch (run as that many eval instances).
    pub eval_episodes: usize,
    /// Replay capacity.
    pub replay_capacity: usize,
    /// The SAC update.
    pub sac: SacConfig,
    /// OAC/OAC2 exploration.
    pub explore: ExploreConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            env: "Pendulum-v1".into(),
            env_options: Vec::new(),
            algo: Algo::Sac,
            seed: 0,
            total_steps: 1_000_000,
            num_envs: 1,
            warmup: 10_000,
            epoch_steps: 1000,
            eval_episodes: 10,
            replay_capacity: DEFAULT_CAPACITY,
            sac: SacConfig::default(),
            explore: ExploreConfig::default(),
        }
    }
}

impl TrainConfig {
    /// Warm-up steps actually taken (a multiple of `N`).
    pub fn warmup_steps(&self) -> u64 {
        self.warmup.div_ceil(self.num_envs.max(1) as u64) * self.num_envs.max(1) as u64
    }

    /// Number of epochs after the warm-up that fit in `total_steps`.
    pub fn epochs(&self) -> u64 {
        self.total_steps.saturating_sub(self.warmup_steps()) / self.epoch_steps.max(1)
    }

    fn validate(&self) -> Result<(), TrainError> {
        let bad = |field, value: String, expected| {
            Err(TrainError::InvalidConfig {
                field,
                value,
                expected,
            })
        };
        if self.num_envs == 0 {
            return bad("num_envs", "0".into(), "at least 1");
        }
        if self.epoch_steps == 0 || !self.epoch_steps.is_multiple_of(self.num_envs as u64) {
            return bad(
                "epoch_steps",
                self.epoch_steps.to_string(),
                "a positive multiple of num_envs",
            );
        }
        if self.warmup_steps() == 0 {
            return bad(
                "warmup",
                "0".into(),
                "at least 1 (the replay must hold a transition before the first update)",
            );
        }
        if self.epochs() == 0 {
            return bad(
                "total_steps",
                self.total_steps.to_string(),
                "at least warmup + epoch_steps",
            );
        }
        if self.eval_episodes == 0 {
            return bad("eval_episodes", "0".into(), "at least 1");
        }
        Ok(())
    }
}

/// How to treat the run folder.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RunOptions {
    /// Replace the run files in a folder that already holds files.
    pub force: bool,
}

/// Where the run is, for a progress display.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Progress {
    /// Environment steps so far (warm-up included).
    pub env_steps: u64,
    pub total_steps: u64,
    /// Epochs finished.
    pub epoch: u64,
    pub epochs: u64,
    /// Mean evaluation return of the epoch just finished (`None` between epochs).
    pub eval_return_mean: Option<f64>,
}

/// Errors of a training run.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum TrainError {
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Agent(#[from] AgentError),
    #[error(transparent)]
    Replay(#[from] ReplayError),
    #[error(
        "environment instance {env_index} returned a non-finite {field} at step {step} \
         (component {component}: {value})"
    )]
    NonFinite {
        env_index: usize,
        /// Environment steps taken by this instance when the value appeared (0 = reset).
        step: u64,
        field: &'static str,
        component: usize,
        value: f64,
    },
    #[error(
        "run folder {} already holds files; pass --force to replace the run files",
        path.display()
    )]
    RunFolderExists { path: PathBuf },
    #[error("cannot write {}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("invalid training option `{field}` = {value}: expected {expected}")]
    InvalidConfig {
        field: &'static str,
        value: String,
        expected: &'static str,
    },
}

/// Trains `config` into the run folder `out`, building the environments with [`env::make`].
/// `progress` is called after every step of the `N` envs and after every epoch; returning
/// `ControlFlow::Break` after an epoch ends the run there (summary written).
pub fn run(
    config: &TrainConfig,
    out: &Path,
    options: RunOptions,
    progress: &mut dyn FnMut(&Progress) -> ControlFlow<()>,
) -> Result<Summary, TrainError> {
    config.validate()?;
    let env_options = |purpose| EnvOptions {
        purpose,
        overrides: config.env_options.clone(),
    };
    let train_env = env::make(
        &config.env,
        config.num_envs,
        &env_options(Purpose::EnvReset),
    )?;
    let eval_env = env::make(
        &config.env,
        config.eval_episodes,
        &env_options(Purpose::EvalEnvReset),
    )?;
    run_with_envs(config, train_env, eval_env, out, options, progress)
}

/// [`run`] with given environments (`num_envs` and `eval_episodes` instances).
pub fn run_with_envs(
    config: &TrainConfig,
    mut train_env: Box<dyn VecEnv>,
    mut eval_env: Box<dyn VecEnv>,
    out: &Path,
    options: RunOptions,
    progress: &mut dyn FnMut(&Progress) -> ControlFlow<()>,
) -> Result<Summary, TrainError> {
    config.validate()?;
    let n = train_env.num_envs();
    for (field, got, want) in [
        ("num_envs", n, config.num_envs),
        ("eval_episodes", eval_env.num_envs(), config.eval_episodes),
    ] {
        if got != want {
            return Err(TrainError::InvalidConfig {
                field,
                value: got.to_string(),
                expected: "the environment's number of instances",
            });
        }
    }
    let mut writer = MetricsWriter::create(out, options.force)?;
    let (o, d) = (train_env.obs_dim(), train_env.act_dim());
    let (low, high) = {
        let (l, h) = train_env.action_bounds();
        (l.to_vec(), h.to_vec())
    };
    let mut sac = Sac::new(o, d, config.sac.clone(), config.seed)?;
    let mut explorer = Explorer::new(config.algo, config.explore);
    let mut replay = Replay::new(o, d, config.replay_capacity)?;
    let seed = config.seed;
    let streams =
        |p| -> Vec<ChaCha8Rng> { (0..n as u64).map(|i| rng::stream(seed, p, i)).collect() };
    let mut warmup_rngs = streams(Purpose::WarmupAction);
    let mut explore_rngs = streams(Purpose::Exploration);
    let mut replay_rng = rng::stream(seed, Purpose::ReplaySample, 0);
    let mut noise_rng = rng::stream(seed, Purpose::UpdateNoise, 0);

    let mut rollout = Rollout::new(&*train_env, seed)?;
    rollout.reset(&mut *train_env)?;
    let mut actions = vec![0.0; n * d];
    let mut batch = Batch::default();
    let total = config.warmup_steps() + config.epochs() * config.epoch_steps;
    let epochs = config.epochs();
    let mut report = |env_steps, epoch, eval| {
        progress(&Progress {
            env_steps,
            total_steps: total,
            epoch,
            epochs,
            eval_return_mean: eval,
        })
    };

    // ---- Warm-up: uniform random actions. ----
    while rollout.env_steps < config.warmup_steps() {
        for (i, r) in warmup_rngs.iter_mut().enumerate() {
            for j in 0..d {
                actions[i * d + j] = rng::uniform(r, -1.0, 1.0);
            }
        }
        rollout.step(&mut *train_env, &actions, &low, &high, &mut replay)?;
        let _ = report(rollout.env_steps, 0, None);
    }
    rollout.episode_returns.clear();

    // ---- Epochs: explore, step, update once per env step. ----
    let mut summary_evals = Vec::new();
    let mut updates = 0u64;
    let mut epoch = 0;
    while epoch < epochs {
        epoch += 1;
        let t0 = Instant::now();
        let (mut t_act, mut t_update) = (0.0f64, 0.0f64);
        let mut totals = ExploreTotals::default();
        let mut loss_sums = [0.0f64; 3];
        let mut epoch_updates = 0u64;
        for _ in 0..config.epoch_steps / n as u64 {
            let ta = Instant::now();
            explorer.act(
                &sac,
                &rollout.obs,
                &mut explore_rngs,
                &mut actions,
                &mut totals,
            )?;
            rollout.step(&mut *train_env, &actions, &low, &high, &mut replay)?;
            t_act += ta.elapsed().as_secs_f64();
            let tu = Instant::now();
            for _ in 0..n {
                replay.sample_into(config.sac.batch_size, &mut replay_rng, &mut batch)?;
                let s = sac.update(&batch, &mut noise_rng)?;
                for (acc, v) in
                    loss_sums
                        .iter_mut()
                        .zip([s.critic_loss, s.actor_loss, s.alpha_loss])
                {
                    *acc += v;
                }
                epoch_updates += 1;
            }
            t_update += tu.elapsed().as_secs_f64();
            let _ = report(rollout.env_steps, epoch - 1, None);
        }
        updates += epoch_updates;
        let (eval_mean, eval_std) = evaluate(&sac, &mut explorer, &mut *eval_env, seed, epoch)?;
        summary_evals.push(eval_mean);
        let k = epoch_updates.max(1) as f64;
        let train = std::mem::take(&mut rollout.episode_returns);
        let row = EpochRow {
            epoch,
            env_steps: rollout.env_steps,
            eval_return_mean: eval_mean,
            eval_return_std: eval_std,
            train_returns: train,
            updates,
            critic_loss: loss_sums[0] / k,
            actor_loss: loss_sums[1] / k,
            alpha_loss: loss_sums[2] / k,
            alpha: sac.alpha(),
            explore: totals.means(),
        };
        writer.write_epoch(&row)?;
        let wall = t0.elapsed().as_secs_f64();
        writer.write_timing(&TimingRow {
            epoch,
            env_steps: rollout.env_steps,
            wall_s: wall,
            env_steps_per_s: config.epoch_steps as f64 / t_act.max(1e-12),
            updates_per_s: epoch_updates as f64 / t_update.max(1e-12),
        })?;
        if report(rollout.env_steps, epoch, Some(eval_mean)).is_break() {
            break;
        }
    }

    let summary = Summary {
        env: config.env.clone(),
        algo: config.algo.name().to_string(),
        seed,
        num_envs: n,
        epochs: epoch,
        env_steps: rollout.env_steps,
        updates,
        final_eval_return_mean: summary_evals.last().copied().unwrap_or(f64::NAN),
        best_eval_return_mean: summary_evals
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max),
        params_sha256: sac.params_sha256(),
    };
    writer.write_summary(&summary)?;
    Ok(summary)
}

/// The training environments' current observations, episode bookkeeping and the step that
/// checks the environment's output and stores transitions.
struct Rollout {
    n: usize,
    obs_dim: usize,
    act_dim: usize,
    seed: u64,
    obs: Vec<f64>,
    out: StepOut,
    scaled: Vec<f64>,
    ep_return: Vec<f64>,
    /// Steps taken by each instance (for error messages).
    env_steps: u64,
    episode_returns: Vec<f64>,
}

impl Rollout {
    fn new(env: &dyn VecEnv, seed: u64) -> Result<Self, TrainError> {
        let (n, o, d) = (env.num_envs(), env.obs_dim(), env.act_dim());
        Ok(Rollout {
            n,
            obs_dim: o,
            act_dim: d,
            seed,
            obs: vec![0.0; n * o],
            out: StepOut::new(n, o, env.term_names().len()),
            scaled: vec![0.0; n * d],
            ep_return: vec![0.0; n],
            env_steps: 0,
            episode_returns: Vec::new(),
        })
    }

    fn reset(&mut self, env: &mut dyn VecEnv) -> Result<(), TrainError> {
        env.reset(self.seed, &mut self.obs)?;
        check_finite(&self.obs, self.obs_dim, 0, "observation")
    }

    /// Steps the `N` envs with normalised `actions` (`[−1, 1]`, scaled to the bounds here),
    /// checks the output and stores `N` transitions `(s, a, r, s_final, terminated)`.
    fn step(
        &mut self,
        env: &mut dyn VecEnv,
        actions: &[f64],
        low: &[f64],
        high: &[f64],
        replay: &mut Replay,
    ) -> Result<(), TrainError> {
        let (n, o, d) = (self.n, self.obs_dim, self.act_dim);
        for k in 0..n * d {
            self.scaled[k] = scale_action(actions[k], low[k % d], high[k % d]);
        }
        env.step(&self.scaled, &mut self.out)?;
        let step = self.env_steps / n as u64 + 1;
        check_finite(&self.out.reward, 1, step, "reward")?;
        check_finite(&self.out.final_obs, o, step, "final observation")?;
        check_finite(&self.out.obs, o, step, "observation")?;
        for i in 0..n {
            let row = i * o..(i + 1) * o;
            replay.push(
                &self.obs[row.clone()],
                &actions[i * d..(i + 1) * d],
                self.out.reward[i],
                &self.out.final_obs[row],
                self.out.terminated[i],
            )?;
            self.ep_return[i] += self.out.reward[i];
            if self.out.terminated[i] || self.out.truncated[i] {
                self.episode_returns.push(self.ep_return[i]);
                self.ep_return[i] = 0.0;
            }
        }
        self.obs.copy_from_slice(&self.out.obs);
        self.env_steps += n as u64;
        Ok(())
    }
}

/// The first non-finite entry of an `N × width` buffer, as an error naming the instance.
fn check_finite(
    values: &[f64],
    width: usize,
    step: u64,
    field: &'static str,
) -> Result<(), TrainError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(k) => Err(TrainError::NonFinite {
            env_index: k / width,
            step,
            field,
            component: k % width,
            value: values[k],
        }),
    }
}

/// One episode per eval instance with the deterministic policy `tanh(μ_T)`: returns the
/// mean and (population) standard deviation of the returns.
fn evaluate(
    sac: &Sac,
    explorer: &mut Explorer,
    env: &mut dyn VecEnv,
    seed: u64,
    epoch: u64,
) -> Result<(f64, f64), TrainError> {
    let (m, o, d) = (env.num_envs(), env.obs_dim(), env.act_dim());
    let (low, high) = {
        let (l, h) = env.action_bounds();
        (l.to_vec(), h.to_vec())
    };
    let mut obs = vec![0.0; m * o];
    env.reset(seed.wrapping_add(epoch << 32), &mut obs)?;
    check_finite(&obs, o, 0, "evaluation observation")?;
    let mut out = StepOut::new(m, o, env.term_names().len());
    let mut actions = vec![0.0; m * d];
    let mut returns = vec![0.0; m];
    let mut done = vec![false; m];
    let mut step = 0;
    while done.iter().any(|x| !x) {
        explorer.act_deterministic(sac, &obs, &mut actions)?;
        for k in 0..m * d {
            actions[k] = scale_action(actions[k], low[k % d], high[k % d]);
        }
        env.step(&actions, &mut out)?;
        step += 1;
        check_finite(&out.reward, 1, step, "evaluation reward")?;
        check_finite(&out.obs, o, step, "evaluation observation")?;
        for i in 0..m {
            if !done[i] {
                returns[i] += out.reward[i];
                done[i] = out.terminated[i] || out.truncated[i];
            }
        }
        obs.copy_from_slice(&out.obs);
    }
    let mean = returns.iter().sum::<f64>() / m as f64;
    let var = returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / m as f64;
    Ok((mean, var.sqrt()))
}
