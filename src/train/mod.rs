//! The training loop (the paper's Algorithm 1), evaluation, checkpoints and the run folder.
//!
//! ```text
//! warm-up:  W env steps with uniform random actions in the action bounds
//! epoch k:  E env steps; after each step of the N envs, N SAC updates (one per env step)
//!           then 10 episodes of the deterministic policy tanh(μ_T) on separate eval envs
//!           and one row of metrics
//! ```
//!
//! The run folder holds `config.toml` (the resolved [`TrainConfig`]), `metrics.csv` (one row
//! per epoch, only seed-determined numbers, each row flushed as it is written),
//! `timing.csv` (wall-clock figures, same rows), `events.jsonl` (start, checkpoints with
//! size and write time, signals, resumes, the end or an error), `checkpoint/` (see
//! [`checkpoint`]) and, at the end, `summary.json` (with `params_sha256`). A run never
//! overwrites a folder that already holds files unless asked to ([`RunOptions::force`]).
//!
//! Checkpoints are written every `checkpoint_every` epochs, after the last epoch, and when
//! the stop flag is raised (SIGINT/SIGTERM in the CLI) at the next safe point (after a step
//! of the `N` envs and its updates). [`resume`] continues a run exactly: at the end its
//! `metrics.csv` and `params_sha256` are byte-identical to an uninterrupted run's.
//!
//! Randomness, all from `rng::stream(seed, purpose, index)`: training env resets
//! (`EnvReset`, index = instance), evaluation env resets (`EvalEnvReset`, reset with
//! `seed + epoch·2³²` so each epoch sees fresh start states), warm-up actions (`WarmupAction`,
//! instance), exploration noise (`Exploration`, instance), minibatch indices
//! (`ReplaySample`, 0), reparameterisation noise (`UpdateNoise`, 0) and network
//! initialisation (`NetworkInit`, 0–2).

#![warn(missing_docs)]

pub mod checkpoint;
pub mod checkpoint_file;
pub mod config;
pub mod lock;
pub mod metrics;
pub mod plot;
pub mod report;
pub mod stats;
pub mod verify;

pub use config::TrainConfig;

use crate::agent::explore::{ExploreTotals, Explorer};
use crate::agent::policy::scale_action;
use crate::agent::replay::{Batch, Replay, ReplayError};
use crate::agent::sac::{AgentError, Sac};
use crate::env::{self, EnvError, EnvOptions, StepOut, VecEnv};
use crate::rng::{self, Purpose, StreamState};
use checkpoint::{EpochAccum, Position, ReplaySave, RolloutState, RunCheckpoint, Streams};
use checkpoint_file::CheckpointError;
use lock::RunLock;
use metrics::{EpochRow, EventLog, ExploreRow, MetricsWriter, Summary, TimingRow};
use rand_chacha::ChaCha8Rng;
use serde_json::json;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;
use thiserror::Error;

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
    /// Environment steps the run will take in total.
    pub total_steps: u64,
    /// Epochs finished.
    pub epoch: u64,
    /// Epochs the run will take in total.
    pub epochs: u64,
    /// Mean evaluation return of the epoch just finished (`None` between epochs).
    pub eval_return_mean: Option<f64>,
}

/// What the caller can do to a running loop.
pub struct Hooks<'a> {
    /// Called after every step of the `N` envs and after every epoch; returning
    /// `ControlFlow::Break` after an epoch ends the run there (checkpoint and summary written).
    pub progress: &'a mut dyn FnMut(&Progress) -> ControlFlow<()>,
    /// A non-zero value (e.g. the signal number) asks the loop to stop: it writes a
    /// checkpoint at its next safe point and returns [`Outcome::Stopped`].
    pub stop: Option<&'a AtomicUsize>,
}

/// How a run ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    /// All epochs done (or ended by the progress callback); `summary.json` written.
    Finished(Summary),
    /// Stopped on request after writing `checkpoint`; continue with [`resume`].
    Stopped {
        /// The stop flag's value (the signal number in the CLI).
        reason: usize,
        /// Environment steps taken when it stopped.
        env_steps: u64,
        /// The checkpoint written.
        checkpoint: PathBuf,
    },
}

/// Errors of a training run.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum TrainError {
    /// Building, resetting or stepping an environment failed (e.g. an unknown task option).
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The agent could not be built or updated (e.g. shapes that do not fit).
    #[error(transparent)]
    Agent(#[from] AgentError),
    /// The replay buffer could not be built or restored.
    #[error(transparent)]
    Replay(#[from] ReplayError),
    /// A checkpoint file could not be written or read.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// An environment returned NaN or infinity; the run stops (the rows written so far stay).
    #[error(
        "environment instance {env_index} returned a non-finite {field} at step {step} \
         (component {component}: {value})"
    )]
    NonFinite {
        /// The instance, `0..N`.
        env_index: usize,
        /// Environment steps taken by this instance when the value appeared (0 = reset).
        step: u64,
        /// `observation`, `final observation` or `reward`.
        field: &'static str,
        /// The component within the observation (0 for the reward).
        component: usize,
        /// The value found.
        value: f64,
    },
    /// The run folder already holds files and `force` was not given.
    #[error(
        "run folder {} already holds files; pass --force to replace the run files",
        path.display()
    )]
    RunFolderExists {
        /// The folder.
        path: PathBuf,
    },
    /// Another process holds the run folder's writer lock (`oac2.lock`).
    #[error(
        "run folder {} is in use by {}; wait for it to end or stop it first",
        path.display(),
        pid.map_or_else(|| "another process".to_string(), |p| format!("process {p}"))
    )]
    RunFolderInUse {
        /// The folder.
        path: PathBuf,
        /// The holder's process id, as it wrote it into the lock file.
        pid: Option<u32>,
    },
    /// A file of the run folder could not be written.
    #[error("cannot write {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// A file of the run folder could not be read.
    #[error("cannot read {}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// A configuration value is out of range ([`TrainConfig::validate`]).
    #[error("invalid training option `{field}` = {value}: expected {expected}")]
    InvalidConfig {
        /// The TOML key, e.g. `sac.gamma`.
        field: &'static str,
        /// The value given, as text.
        value: String,
        /// The range or form expected.
        expected: &'static str,
    },
    /// The memory the configuration implies ([`TrainConfig::memory`]) exceeds the machine's
    /// physical memory.
    #[error("the configuration needs about {need} of memory, more than this machine's {have}")]
    TooMuchMemory {
        /// The estimate, by part.
        need: String,
        /// The machine's physical memory.
        have: String,
    },
    /// A configuration file does not parse (an unknown key, a wrong type); the message names
    /// the key with its line.
    #[error("configuration {}: {message}", path.display())]
    ConfigFile {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// The run folder holds no checkpoint.
    #[error("no checkpoint in {} (nothing to resume or evaluate)", path.display())]
    NoCheckpoint {
        /// The run folder.
        path: PathBuf,
    },
    /// A file of the run folder disagrees with the checkpoint (an edited `config.toml`, a
    /// shortened or changed `metrics.csv`); nothing on disk was changed.
    #[error("{} does not match the checkpoint: {detail}", path.display())]
    RunMismatch {
        /// The file.
        path: PathBuf,
        /// What disagrees.
        detail: String,
    },
    /// The run has finished, so there is nothing to resume.
    #[error("run {} is already finished (summary.json written)", path.display())]
    AlreadyFinished {
        /// The run folder.
        path: PathBuf,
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
    let hooks = Hooks {
        progress,
        stop: None,
    };
    match train(config, out, options, hooks)? {
        Outcome::Finished(s) => Ok(s),
        Outcome::Stopped { .. } => unreachable!("no stop flag was given"),
    }
}

/// Training and evaluation environments.
type EnvPair = (Box<dyn VecEnv>, Box<dyn VecEnv>);

/// The training and evaluation environments of `config`.
fn make_envs(config: &TrainConfig) -> Result<EnvPair, TrainError> {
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
    Ok((train_env, eval_env))
}

/// [`run`] with a stop flag: trains `config` into `out`.
pub fn train(
    config: &TrainConfig,
    out: &Path,
    options: RunOptions,
    hooks: Hooks<'_>,
) -> Result<Outcome, TrainError> {
    config.validate()?;
    config.check_env()?;
    let (train_env, eval_env) = make_envs(config)?;
    train_with_envs(config, train_env, eval_env, out, options, hooks)
}

/// [`run`] with given environments (`num_envs` and `eval_episodes` instances).
pub fn run_with_envs(
    config: &TrainConfig,
    train_env: Box<dyn VecEnv>,
    eval_env: Box<dyn VecEnv>,
    out: &Path,
    options: RunOptions,
    progress: &mut dyn FnMut(&Progress) -> ControlFlow<()>,
) -> Result<Summary, TrainError> {
    let hooks = Hooks {
        progress,
        stop: None,
    };
    match train_with_envs(config, train_env, eval_env, out, options, hooks)? {
        Outcome::Finished(s) => Ok(s),
        Outcome::Stopped { .. } => unreachable!("no stop flag was given"),
    }
}

/// [`train`] with given environments. Checkpoints need environments that can save their
/// state ([`VecEnv::save_state`]); with others the run goes on without checkpoints.
pub fn train_with_envs(
    config: &TrainConfig,
    train_env: Box<dyn VecEnv>,
    eval_env: Box<dyn VecEnv>,
    out: &Path,
    options: RunOptions,
    hooks: Hooks<'_>,
) -> Result<Outcome, TrainError> {
    config.validate()?;
    for (field, got, want) in [
        ("num_envs", train_env.num_envs(), config.num_envs),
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
    let mut trainer = Trainer::new(config.clone(), train_env, eval_env)?;
    let (lock, writer) = start_run_folder(out, options.force)?;
    let config_path = out.join("config.toml");
    std::fs::write(&config_path, config.to_toml()).map_err(|source| TrainError::Io {
        path: config_path,
        source,
    })?;
    let mut folder = RunFolder::new(out, writer, lock)?;
    folder.events.log(
        "start",
        json!({"env": config.env, "algo": config.algo.name(), "seed": config.seed,
               "total_steps": config.run_steps(), "pid": std::process::id()}),
    )?;
    trainer.rollout.reset(&mut *trainer.train_env)?;
    trainer.drive(&mut folder, hooks)
}

/// Takes folder `out` for a new run: a folder that holds files is refused without `force`
/// before anything is created; then the folder is created and locked ([`lock`]), and only
/// under the lock are files removed (`force`) or written.
fn start_run_folder(out: &Path, force: bool) -> Result<(RunLock, MetricsWriter), TrainError> {
    // An empty path reads as a folder that does not exist yet, but every file joined onto it
    // lands in the working directory: a run there would replace another run's files unasked.
    if out.as_os_str().is_empty() {
        return Err(TrainError::InvalidConfig {
            field: "run folder",
            value: "\"\" (empty)".into(),
            expected: "a folder path (\".\" for the working directory)",
        });
    }
    if !force && metrics::holds_files(out)? {
        return Err(TrainError::RunFolderExists {
            path: out.to_path_buf(),
        });
    }
    std::fs::create_dir_all(out).map_err(|source| TrainError::Io {
        path: out.to_path_buf(),
        source,
    })?;
    let lock = RunLock::acquire(out)?;
    // Checked again under the lock: another writer may have started in between.
    let writer = MetricsWriter::create(out, force)?;
    Ok((lock, writer))
}

/// Continues the run in folder `run` from its newest checkpoint (or from `checkpoint`), exactly
/// where it stopped: `metrics.csv` and `timing.csv` are cut back to what the checkpoint saw and
/// appended to. The folder's lock ([`lock`]) is taken first; then everything is read and
/// checked before anything on disk changes.
pub fn resume(
    run: &Path,
    checkpoint: Option<&Path>,
    hooks: Hooks<'_>,
) -> Result<Outcome, TrainError> {
    if !run.is_dir() {
        return Err(TrainError::NoCheckpoint {
            path: checkpoint::checkpoint_dir(run),
        });
    }
    let lock = RunLock::acquire(run)?;
    let path = match checkpoint {
        Some(p) => p.to_path_buf(),
        None => checkpoint::latest_checkpoint(run)?,
    };
    let ckpt = checkpoint::read(&path)?;
    let config = TrainConfig::from_toml(&ckpt.config_toml, &path)?;
    let folder_config = TrainConfig::load(&run.join("config.toml"))?;
    if folder_config != config {
        return Err(TrainError::RunMismatch {
            path: run.join("config.toml"),
            detail: "its configuration differs from the one the checkpoint was taken with".into(),
        });
    }
    if run.join("summary.json").exists() && ckpt.position.epochs_done >= config.epochs() {
        return Err(TrainError::AlreadyFinished {
            path: run.to_path_buf(),
        });
    }
    let (train_env, eval_env) = make_envs(&config)?;
    let mut trainer = Trainer::new(config, train_env, eval_env)?;
    let (metrics_bytes, timing_bytes) = (ckpt.metrics_bytes, ckpt.timing_bytes);
    let metrics_sha256 = ckpt.v3.metrics_sha256;
    let env_steps = ckpt.rollout.env_steps;
    trainer.restore(ckpt, &path)?;
    // Everything checked: from here on the run folder changes.
    let writer = MetricsWriter::resume(run, metrics_bytes, timing_bytes, metrics_sha256)?;
    let mut folder = RunFolder::new(run, writer, lock)?;
    let _ = std::fs::remove_file(run.join("summary.json"));
    folder.events.log(
        "resumed",
        json!({"checkpoint": path.display().to_string(), "env_steps": env_steps,
               "pid": std::process::id()}),
    )?;
    trainer.drive(&mut folder, hooks)
}

/// The latest checkpoint's configuration and agent (policy, critics, α) of run folder `run`,
/// e.g. to evaluate or export the policy. Reads only.
pub fn load_policy(run: &Path) -> Result<(TrainConfig, Sac), TrainError> {
    let (path, ckpt) = checkpoint::read_latest(run)?;
    let config = TrainConfig::from_toml(&ckpt.config_toml, &path)?;
    let sac = Sac::from_state(ckpt.sac)?;
    Ok((config, sac))
}

/// Evaluates `sac`'s deterministic policy `tanh(μ_T)` for `episodes` episodes of `config`'s
/// task (evaluation env streams of `seed`, one instance per episode): `(mean, std, returns)`.
pub fn evaluate_policy(
    config: &TrainConfig,
    sac: &Sac,
    episodes: usize,
    seed: u64,
) -> Result<(f64, f64, Vec<f64>), TrainError> {
    if episodes == 0 {
        return Err(TrainError::InvalidConfig {
            field: "episodes",
            value: "0".into(),
            expected: "at least 1",
        });
    }
    let mut env = env::make(
        &config.env,
        episodes,
        &EnvOptions {
            purpose: Purpose::EvalEnvReset,
            overrides: config.env_options.clone(),
        },
    )?;
    let mut explorer = Explorer::new(config.algo, config.explore);
    let (mean, std, returns) = evaluate(sac, &mut explorer, &mut *env, seed, 0)?;
    Ok((mean, std, returns))
}

/// The open run folder: CSV writers, events log, checkpoint count.
struct RunFolder {
    dir: PathBuf,
    writer: MetricsWriter,
    events: EventLog,
    /// Held until the run returns: no other process writes the folder meanwhile.
    _lock: RunLock,
    /// Checkpoints written by this process (for the test hook).
    written: u64,
    pause_at: Option<u64>,
}

impl RunFolder {
    fn new(dir: &Path, writer: MetricsWriter, lock: RunLock) -> Result<Self, TrainError> {
        Ok(RunFolder {
            dir: dir.to_path_buf(),
            writer,
            events: EventLog::open(dir)?,
            _lock: lock,
            written: 0,
            pause_at: std::env::var(checkpoint::PAUSE_ENV)
                .ok()
                .and_then(|v| v.parse().ok()),
        })
    }
}

/// The whole state of a run in memory.
struct Trainer {
    config: TrainConfig,
    config_toml: String,
    train_env: Box<dyn VecEnv>,
    eval_env: Box<dyn VecEnv>,
    sac: Sac,
    explorer: Explorer,
    replay: Replay,
    warmup_rngs: Vec<ChaCha8Rng>,
    explore_rngs: Vec<ChaCha8Rng>,
    replay_rng: ChaCha8Rng,
    noise_rng: ChaCha8Rng,
    rollout: Rollout,
    pos: Position,
    /// Updates still owed to the last step of the `N` envs (non-zero only after a stop
    /// between them: see [`Trainer::epoch_step`]).
    updates_left: u64,
    acc: EpochAccum,
    evals: Vec<f64>,
    low: Vec<f64>,
    high: Vec<f64>,
    actions: Vec<f64>,
    batch: Batch,
}

impl Trainer {
    /// A fresh run (the environments still need their reset).
    fn new(
        config: TrainConfig,
        train_env: Box<dyn VecEnv>,
        eval_env: Box<dyn VecEnv>,
    ) -> Result<Self, TrainError> {
        let n = train_env.num_envs();
        let (o, d) = (train_env.obs_dim(), train_env.act_dim());
        let (low, high) = {
            let (l, h) = train_env.action_bounds();
            (l.to_vec(), h.to_vec())
        };
        let seed = config.seed;
        let streams =
            |p| -> Vec<ChaCha8Rng> { (0..n as u64).map(|i| rng::stream(seed, p, i)).collect() };
        Ok(Trainer {
            sac: Sac::new(o, d, config.sac.clone(), seed)?,
            explorer: Explorer::new(config.algo, config.explore),
            replay: Replay::new(o, d, config.replay_capacity)?,
            warmup_rngs: streams(Purpose::WarmupAction),
            explore_rngs: streams(Purpose::Exploration),
            replay_rng: rng::stream(seed, Purpose::ReplaySample, 0),
            noise_rng: rng::stream(seed, Purpose::UpdateNoise, 0),
            rollout: Rollout::new(&*train_env, seed)?,
            pos: Position::default(),
            updates_left: 0,
            acc: EpochAccum::default(),
            evals: Vec::new(),
            low,
            high,
            actions: vec![0.0; n * d],
            batch: Batch::default(),
            config_toml: config.to_toml(),
            config,
            train_env,
            eval_env,
        })
    }

    /// Takes over the state saved in `ckpt` (read from `path`), checking every size.
    fn restore(
        &mut self,
        ckpt: RunCheckpoint<checkpoint::ReplayLoad>,
        path: &Path,
    ) -> Result<(), TrainError> {
        let mismatch = |detail: String| TrainError::RunMismatch {
            path: path.to_path_buf(),
            detail,
        };
        let n = self.config.num_envs;
        let (o, d) = (self.train_env.obs_dim(), self.train_env.act_dim());
        let sac = Sac::from_state(ckpt.sac)?;
        if (sac.obs_dim(), sac.act_dim()) != (o, d) || sac.config != self.config.sac {
            return Err(mismatch(format!(
                "its agent is {}→{}, the environment {o}→{d}, or its [sac] differs",
                sac.obs_dim(),
                sac.act_dim()
            )));
        }
        let parts = ckpt
            .replay
            .into_parts()
            .ok_or_else(|| mismatch("replay sizes beyond this machine's usize".into()))?;
        let replay = Replay::from_parts(parts)?;
        if (replay.obs_dim(), replay.act_dim(), replay.capacity())
            != (o, d, self.config.replay_capacity)
        {
            return Err(mismatch("replay dimensions differ from the run's".into()));
        }
        let s = &ckpt.streams;
        if s.warmup.len() != n || s.explore.len() != n {
            return Err(mismatch(format!(
                "{} warm-up and {} exploration streams for {n} envs",
                s.warmup.len(),
                s.explore.len()
            )));
        }
        let r = &ckpt.rollout;
        if r.obs.len() != n * o || r.ep_return.len() != n {
            return Err(mismatch("rollout buffers of the wrong size".into()));
        }
        let per_epoch = self.config.epoch_steps / n as u64;
        let p = ckpt.position;
        let expected_steps = self.config.warmup_steps().min(r.env_steps)
            + (p.epochs_done * per_epoch + p.epoch_step) * n as u64;
        let left = ckpt.v3.updates_left;
        if p.epochs_done > self.config.epochs()
            || p.epoch_step > per_epoch
            || left > n as u64
            || (left > 0 && p.epoch_step == 0)
            || (p.epochs_done + p.epoch_step > 0 && expected_steps != r.env_steps)
            || ckpt.evals.len() as u64 != p.epochs_done
        {
            return Err(mismatch(format!(
                "inconsistent position (epoch {}, step {}, {} env steps)",
                p.epochs_done, p.epoch_step, r.env_steps
            )));
        }
        self.train_env.load_state(&ckpt.train_env)?;
        self.eval_env.load_state(&ckpt.eval_env)?;
        self.sac = sac;
        self.replay = replay;
        self.warmup_rngs = s.warmup.iter().map(StreamState::restore).collect();
        self.explore_rngs = s.explore.iter().map(StreamState::restore).collect();
        self.replay_rng = s.replay.restore();
        self.noise_rng = s.noise.restore();
        self.rollout.restore(&ckpt.rollout);
        self.pos = p;
        self.updates_left = left;
        self.acc = ckpt.accum;
        self.evals = ckpt.evals;
        Ok(())
    }

    fn progress(&self, hooks: &mut Hooks<'_>, eval: Option<f64>) -> ControlFlow<()> {
        (hooks.progress)(&Progress {
            env_steps: self.rollout.env_steps,
            total_steps: self.config.run_steps(),
            epoch: self.pos.epochs_done,
            epochs: self.config.epochs(),
            eval_return_mean: eval,
        })
    }

    /// Runs from the current position to the end (or to a stop request).
    fn drive(&mut self, folder: &mut RunFolder, hooks: Hooks<'_>) -> Result<Outcome, TrainError> {
        let result = self.drive_inner(folder, hooks);
        if let Err(e) = &result {
            let _ = folder.events.log(
                "error",
                json!({"env_steps": self.rollout.env_steps, "message": e.to_string()}),
            );
        }
        result
    }

    fn drive_inner(
        &mut self,
        folder: &mut RunFolder,
        mut hooks: Hooks<'_>,
    ) -> Result<Outcome, TrainError> {
        let stop = |h: &Hooks<'_>| h.stop.map(|s| s.load(Ordering::SeqCst)).filter(|&v| v != 0);
        let n = self.config.num_envs;
        let d = self.train_env.act_dim();
        let warmup = self.config.warmup_steps();

        // ---- Warm-up: uniform random actions. ----
        while self.rollout.env_steps < warmup {
            for (i, r) in self.warmup_rngs.iter_mut().enumerate() {
                for j in 0..d {
                    self.actions[i * d + j] = rng::uniform(r, -1.0, 1.0);
                }
            }
            self.rollout.step(
                &mut *self.train_env,
                &self.actions,
                &self.low,
                &self.high,
                &mut self.replay,
            )?;
            if self.rollout.env_steps >= warmup {
                self.rollout.episode_returns.clear();
            }
            let _ = self.progress(&mut hooks, None);
            if let Some(reason) = stop(&hooks) {
                return self.stopped(folder, reason);
            }
        }

        // ---- Epochs: explore, step, update once per env step. ----
        let per_epoch = self.config.epoch_steps / n as u64;
        let epochs = self.config.epochs();
        while self.pos.epochs_done < epochs {
            while self.pos.epoch_step < per_epoch || self.updates_left > 0 {
                if let Some(reason) = self.epoch_step(&hooks)? {
                    return self.stopped(folder, reason);
                }
                let _ = self.progress(&mut hooks, None);
                if let Some(reason) = stop(&hooks) {
                    return self.stopped(folder, reason);
                }
            }
            let eval_mean = self.finish_epoch(folder)?;
            let done = self.pos.epochs_done;
            let brk = self.progress(&mut hooks, Some(eval_mean)).is_break();
            let reason = stop(&hooks);
            if reason.is_none()
                && (done.is_multiple_of(self.config.checkpoint_every) || done == epochs || brk)
            {
                self.checkpoint(folder)?;
            }
            if let Some(reason) = reason {
                return self.stopped(folder, reason);
            }
            if brk {
                break;
            }
        }

        let summary = Summary {
            env: self.config.env.clone(),
            algo: self.config.algo.name().to_string(),
            seed: self.config.seed,
            num_envs: n,
            epochs: self.pos.epochs_done,
            env_steps: self.rollout.env_steps,
            updates: self.pos.updates,
            final_eval_return_mean: self.evals.last().copied().unwrap_or(f64::NAN),
            best_eval_return_mean: self.evals.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            params_sha256: self.sac.params_sha256(),
        };
        folder.writer.write_summary(&summary)?;
        folder.events.log(
            "finished",
            json!({"env_steps": summary.env_steps, "epochs": summary.epochs,
                   "params_sha256": summary.params_sha256}),
        )?;
        Ok(Outcome::Finished(summary))
    }

    /// One step of the `N` envs with exploration, then its `N` updates. A stop request is
    /// looked at between the updates too (with many envs they take long: a scheduler's grace
    /// period is short): then `Some(reason)`, with the updates still owed in
    /// `self.updates_left`, which the next call (after a checkpoint and resume) does first.
    fn epoch_step(&mut self, hooks: &Hooks<'_>) -> Result<Option<usize>, TrainError> {
        if self.updates_left == 0 {
            self.act_and_step()?;
        }
        let tu = Instant::now();
        let mut stop = None;
        while self.updates_left > 0 {
            self.replay.sample_into(
                self.config.sac.batch_size,
                &mut self.replay_rng,
                &mut self.batch,
            )?;
            let s = self.sac.update(&self.batch, &mut self.noise_rng)?;
            for (acc, v) in
                self.acc
                    .loss_sums
                    .iter_mut()
                    .zip([s.critic_loss, s.actor_loss, s.alpha_loss])
            {
                *acc += v;
            }
            self.acc.epoch_updates += 1;
            self.updates_left -= 1;
            stop = hooks
                .stop
                .map(|s| s.load(Ordering::SeqCst))
                .filter(|&v| v != 0);
            if stop.is_some() && self.updates_left > 0 {
                break;
            }
        }
        let t_update = tu.elapsed().as_secs_f64();
        self.acc.t_update += t_update;
        self.acc.wall += t_update;
        Ok(stop.filter(|_| self.updates_left > 0))
    }

    /// Exploration and one step of the `N` envs; `N` updates become owed.
    fn act_and_step(&mut self) -> Result<(), TrainError> {
        let n = self.config.num_envs;
        let ta = Instant::now();
        let mut totals: ExploreTotals = self.acc.totals();
        self.explorer.act(
            &self.sac,
            &self.rollout.obs,
            &mut self.explore_rngs,
            &mut self.actions,
            &mut totals,
        )?;
        self.acc.set_totals(&totals);
        self.rollout.step(
            &mut *self.train_env,
            &self.actions,
            &self.low,
            &self.high,
            &mut self.replay,
        )?;
        let t_act = ta.elapsed().as_secs_f64();
        self.acc.t_act += t_act;
        self.acc.wall += t_act;
        self.pos.epoch_step += 1;
        self.updates_left = n as u64;
        Ok(())
    }

    /// Evaluation and the epoch's rows; resets the accumulators. Returns the eval mean.
    fn finish_epoch(&mut self, folder: &mut RunFolder) -> Result<f64, TrainError> {
        let te = Instant::now();
        let epoch = self.pos.epochs_done + 1;
        let (eval_mean, eval_std, _) = evaluate(
            &self.sac,
            &mut self.explorer,
            &mut *self.eval_env,
            self.config.seed,
            epoch,
        )?;
        self.evals.push(eval_mean);
        self.pos.updates += self.acc.epoch_updates;
        let k = self.acc.epoch_updates.max(1) as f64;
        let row = EpochRow {
            epoch,
            env_steps: self.rollout.env_steps,
            eval_return_mean: eval_mean,
            eval_return_std: eval_std,
            train_returns: std::mem::take(&mut self.rollout.episode_returns),
            updates: self.pos.updates,
            critic_loss: self.acc.loss_sums[0] / k,
            actor_loss: self.acc.loss_sums[1] / k,
            alpha_loss: self.acc.loss_sums[2] / k,
            alpha: self.sac.alpha(),
            explore: ExploreRow::from_totals(&self.acc.totals(), self.config.algo),
        };
        folder.writer.write_epoch(&row)?;
        let wall = self.acc.wall + te.elapsed().as_secs_f64();
        folder.writer.write_timing(&TimingRow {
            epoch,
            env_steps: self.rollout.env_steps,
            wall_s: wall,
            env_steps_per_s: self.config.epoch_steps as f64 / self.acc.t_act.max(1e-12),
            updates_per_s: self.acc.epoch_updates as f64 / self.acc.t_update.max(1e-12),
        })?;
        self.pos.epochs_done = epoch;
        self.pos.epoch_step = 0;
        self.acc = EpochAccum::default();
        Ok(eval_mean)
    }

    /// Writes a checkpoint of the current state (if the environments can be saved).
    fn checkpoint(&mut self, folder: &mut RunFolder) -> Result<Option<PathBuf>, TrainError> {
        let (Some(train_env), Some(eval_env)) =
            (self.train_env.save_state(), self.eval_env.save_state())
        else {
            folder.events.log(
                "checkpoint_skipped",
                json!({"env_steps": self.rollout.env_steps,
                       "reason": "the environment cannot save its state"}),
            )?;
            return Ok(None);
        };
        let (metrics_bytes, timing_bytes) = folder.writer.bytes();
        let ckpt = RunCheckpoint {
            config_toml: self.config_toml.clone(),
            position: self.pos,
            accum: self.acc,
            evals: self.evals.clone(),
            metrics_bytes,
            timing_bytes,
            streams: Streams {
                warmup: self.warmup_rngs.iter().map(StreamState::capture).collect(),
                explore: self.explore_rngs.iter().map(StreamState::capture).collect(),
                replay: StreamState::capture(&self.replay_rng),
                noise: StreamState::capture(&self.noise_rng),
            },
            rollout: self.rollout.state(),
            train_env,
            eval_env,
            sac: self.sac.state(),
            replay: ReplaySave::from(self.replay.parts()),
            v3: checkpoint::V3 {
                metrics_sha256: Some(folder.writer.metrics_sha256()),
                updates_left: self.updates_left,
            },
        };
        folder.written += 1;
        let pause = folder.pause_at == Some(folder.written);
        let w = checkpoint::write(&folder.dir, self.rollout.env_steps, &ckpt, pause)?;
        folder.events.log(
            "checkpoint",
            json!({"env_steps": self.rollout.env_steps, "epoch": self.pos.epochs_done,
                   "path": w.path.display().to_string(), "bytes": w.bytes,
                   "write_s": w.seconds,
                   "removed": w.removed.iter().map(|p| p.display().to_string()).collect::<Vec<_>>()}),
        )?;
        Ok(Some(w.path))
    }

    /// Checkpoint on a stop request, then [`Outcome::Stopped`].
    fn stopped(&mut self, folder: &mut RunFolder, reason: usize) -> Result<Outcome, TrainError> {
        folder.events.log(
            "stop_requested",
            json!({"signal": reason, "env_steps": self.rollout.env_steps}),
        )?;
        let path = match self.checkpoint(folder)? {
            Some(p) => p,
            None => checkpoint::latest_checkpoint(&folder.dir)?,
        };
        folder.events.log(
            "stopped",
            json!({"signal": reason, "env_steps": self.rollout.env_steps,
                   "checkpoint": path.display().to_string()}),
        )?;
        Ok(Outcome::Stopped {
            reason,
            env_steps: self.rollout.env_steps,
            checkpoint: path,
        })
    }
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

    fn state(&self) -> RolloutState {
        RolloutState {
            obs: self.obs.clone(),
            ep_return: self.ep_return.clone(),
            env_steps: self.env_steps,
            episode_returns: self.episode_returns.clone(),
        }
    }

    /// Takes over `s` (sizes checked by the caller).
    fn restore(&mut self, s: &RolloutState) {
        self.obs.copy_from_slice(&s.obs);
        self.ep_return.copy_from_slice(&s.ep_return);
        self.env_steps = s.env_steps;
        self.episode_returns = s.episode_returns.clone();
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
/// mean and (population) standard deviation of the returns, and the returns.
fn evaluate(
    sac: &Sac,
    explorer: &mut Explorer,
    env: &mut dyn VecEnv,
    seed: u64,
    epoch: u64,
) -> Result<(f64, f64, Vec<f64>), TrainError> {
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
    Ok((mean, var.sqrt(), returns))
}
