//! Run checkpoints: what a checkpoint holds and where it lives in the run folder.
//!
//! `RUN/checkpoint/step-<env steps, 12 digits>.ckpt`, written with
//! [`checkpoint_file::write_atomic`] (temp file, fsync, rename, fsync of the directory), payload
//! schema [`RUN_SCHEMA`]. After a new checkpoint is safely renamed into place, all but it and
//! the one before it are removed, so a crash at any moment leaves at least one complete
//! checkpoint; resuming takes the newest (the highest step number).
//!
//! The payload ([`RunCheckpoint`]) is everything the loop reads: the configuration (its TOML
//! text), the loop position and the partial-epoch accumulators, the SAC state (networks,
//! targets, Adam moments and steps, log α), the whole replay ring (f32 arrays in bulk),
//! every random stream, the training and evaluation environments' states, the rollout's
//! bookkeeping, the evaluation means so far (for the summary) and the byte lengths of
//! `metrics.csv` and `timing.csv` at that moment (resume truncates them there).
//!
//! Test hook: with `OAC2_TEST_PAUSE_BEFORE_RENAME=k` in the environment, the `k`-th
//! checkpoint written by the process (1-based) stops after its temporary file is complete and
//! fsynced and before the rename: it prints `oac2-test: paused before rename` to stderr and
//! sleeps for ten minutes, so a test can SIGKILL it there.

use super::TrainError;
use super::checkpoint_file::{self, CheckpointError, f32_vec};
use crate::agent::explore::ExploreTotals;
use crate::agent::replay::ReplayParts;
use crate::agent::sac::SacState;
use crate::env::EnvState;
use crate::rng::StreamState;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Payload schema of run checkpoints: `"RC"` and the payload version (3: [`V3`]'s fields —
/// the SHA-256 of `metrics.csv` and the updates left of the last env step; 2: the epoch's
/// entropy-infeasible and unsolved state counts).
pub const RUN_SCHEMA: u32 = 0x5243_0003;

/// The previous payload schema, still read ([`decode`] and [`read`] upgrade it; resuming from
/// it checks `metrics.csv` by length and header only, as version 2 did).
pub const RUN_SCHEMA_V2: u32 = 0x5243_0002;

/// The environment variable of the test hook (see the module docs).
pub const PAUSE_ENV: &str = "OAC2_TEST_PAUSE_BEFORE_RENAME";

/// The checkpoint folder of run folder `run`.
pub fn checkpoint_dir(run: &Path) -> PathBuf {
    run.join("checkpoint")
}

/// The file name of the checkpoint taken after `env_steps` environment steps.
pub fn checkpoint_name(env_steps: u64) -> String {
    format!("step-{env_steps:012}.ckpt")
}

/// The env steps of a checkpoint file named `name` ([`checkpoint_name`]), `None` for any
/// other name.
pub fn checkpoint_steps(name: &str) -> Option<u64> {
    name.strip_prefix("step-")
        .and_then(|s| s.strip_suffix(".ckpt"))
        .filter(|s| s.len() == 12 && s.bytes().all(|b| b.is_ascii_digit()))
        .and_then(|s| s.parse::<u64>().ok())
}

/// Whether `name` in the checkpoint folder is a file oac2 writes there: a checkpoint, or the
/// temporary of an interrupted checkpoint write (`.step-….ckpt.tmp.PID`).
pub fn is_own_file(name: &str) -> bool {
    let temp = name.strip_prefix('.').and_then(|n| {
        let (ckpt, pid) = n.split_once(".tmp.")?;
        (!pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit())).then_some(ckpt)
    });
    checkpoint_steps(temp.unwrap_or(name)).is_some()
}

/// The checkpoints in `run`'s checkpoint folder, oldest first, as `(env steps, path)`.
pub fn list_checkpoints(run: &Path) -> Result<Vec<(u64, PathBuf)>, TrainError> {
    let dir = checkpoint_dir(run);
    let entries = match std::fs::read_dir(&dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(source) => return Err(TrainError::Read { path: dir, source }),
    };
    let mut found = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|source| TrainError::Read {
            path: dir.clone(),
            source,
        })?;
        let name = entry.file_name();
        if let Some(steps) = name.to_str().and_then(checkpoint_steps) {
            found.push((steps, entry.path()));
        }
    }
    found.sort();
    Ok(found)
}

/// The newest checkpoint of run folder `run`.
pub fn latest_checkpoint(run: &Path) -> Result<PathBuf, TrainError> {
    list_checkpoints(run)?
        .pop()
        .map(|(_, p)| p)
        .ok_or_else(|| TrainError::NoCheckpoint {
            path: checkpoint_dir(run),
        })
}

/// Reads the newest checkpoint of `run`, for readers (`eval`, `export`), which take no lock. A
/// checkpoint is renamed into place whole, so the file read is always one consistent
/// checkpoint; should a running writer remove it between the listing and the open (it keeps
/// the newest two, so only after writing two more), the listing is taken again.
pub fn read_latest(run: &Path) -> Result<(PathBuf, RunCheckpoint<ReplayLoad>), TrainError> {
    let mut retries = 3;
    loop {
        let path = latest_checkpoint(run)?;
        match read(&path) {
            Err(CheckpointError::Io { source, .. })
                if source.kind() == std::io::ErrorKind::NotFound && retries > 0 =>
            {
                retries -= 1;
            }
            result => return Ok((path, result?)),
        }
    }
}

/// Where the loop is. `epoch_step` counts steps of the `N` envs inside the epoch after
/// `epochs_done` finished epochs (0 at an epoch boundary; during the warm-up both are 0).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Position {
    /// Epochs finished.
    pub epochs_done: u64,
    /// Steps of the `N` envs taken in the unfinished epoch.
    pub epoch_step: u64,
    /// SAC updates so far.
    pub updates: u64,
}

/// Sums over the unfinished epoch's steps and updates.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EpochAccum {
    /// Critic, actor and α losses summed over the epoch's updates.
    pub loss_sums: [f64; 3],
    /// SAC updates in the unfinished epoch.
    pub epoch_updates: u64,
    /// [`ExploreTotals`] fields: states, concave, λ sum, ω sum, KL sum, entropy-infeasible,
    /// unsolved.
    pub explore: (u64, u64, f64, f64, f64, u64, u64),
    /// Wall-clock seconds spent acting + stepping, updating, and in total (timing.csv only).
    pub t_act: f64,
    /// Seconds spent in SAC updates.
    pub t_update: f64,
    /// Seconds in total.
    pub wall: f64,
}

impl EpochAccum {
    /// The exploration sums as [`ExploreTotals`].
    pub fn totals(&self) -> ExploreTotals {
        let (states, concave, lambda_sum, omega_sum, kl_sum, entropy_infeasible, unsolved) =
            self.explore;
        ExploreTotals {
            states,
            concave,
            lambda_sum,
            omega_sum,
            kl_sum,
            entropy_infeasible,
            unsolved,
        }
    }

    /// Stores `t` into [`EpochAccum::explore`].
    pub fn set_totals(&mut self, t: &ExploreTotals) {
        self.explore = (
            t.states,
            t.concave,
            t.lambda_sum,
            t.omega_sum,
            t.kl_sum,
            t.entropy_infeasible,
            t.unsolved,
        );
    }
}

/// The training envs' current observations and episode bookkeeping.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RolloutState {
    /// `N × obs_dim`, the observations the next action is chosen from.
    pub obs: Vec<f64>,
    /// Return of each instance's episode so far.
    pub ep_return: Vec<f64>,
    /// Environment steps so far (all instances).
    pub env_steps: u64,
    /// Returns of the training episodes finished in the unfinished epoch.
    pub episode_returns: Vec<f64>,
}

/// Every random stream of the loop.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Streams {
    /// Warm-up action streams, one per training instance (`WarmupAction`, index = instance).
    pub warmup: Vec<StreamState>,
    /// Exploration noise streams, one per training instance (`Exploration`, index = instance).
    pub explore: Vec<StreamState>,
    /// The minibatch sampler (`ReplaySample`, 0).
    pub replay: StreamState,
    /// The reparameterisation noise of the updates (`UpdateNoise`, 0).
    pub noise: StreamState,
}

/// The replay ring as saved: dimensions and positions, then the arrays as byte strings
/// (f32 little-endian, booleans as 0/1 bytes), borrowed from the buffer.
#[derive(Serialize)]
pub struct ReplaySave<'a> {
    /// Observation length.
    pub obs_dim: u64,
    /// Action length.
    pub act_dim: u64,
    /// Capacity in transitions.
    pub capacity: u64,
    /// Index the next transition is written to.
    pub head: u64,
    /// Transitions held (`≤ capacity`).
    pub len: u64,
    /// Observations, `capacity × obs_dim`.
    #[serde(serialize_with = "f32_vec::serialize")]
    pub obs: &'a [f32],
    /// Actions, `capacity × act_dim`.
    #[serde(serialize_with = "f32_vec::serialize")]
    pub action: &'a [f32],
    /// Rewards, `capacity`.
    #[serde(serialize_with = "f32_vec::serialize")]
    pub reward: &'a [f32],
    /// Next observations, `capacity × obs_dim`.
    #[serde(serialize_with = "f32_vec::serialize")]
    pub next_obs: &'a [f32],
    /// Terminated flags, `capacity`.
    #[serde(serialize_with = "bool_wire::serialize")]
    pub terminated: &'a [bool],
}

/// The replay ring as loaded: the fields of [`ReplaySave`], in the same order, owned.
#[derive(Deserialize)]
pub struct ReplayLoad {
    /// Observation length.
    pub obs_dim: u64,
    /// Action length.
    pub act_dim: u64,
    /// Capacity in transitions.
    pub capacity: u64,
    /// Index the next transition is written to.
    pub head: u64,
    /// Transitions held (`≤ capacity`).
    pub len: u64,
    /// Observations, `capacity × obs_dim`.
    #[serde(deserialize_with = "f32_vec::deserialize")]
    pub obs: Vec<f32>,
    /// Actions, `capacity × act_dim`.
    #[serde(deserialize_with = "f32_vec::deserialize")]
    pub action: Vec<f32>,
    /// Rewards, `capacity`.
    #[serde(deserialize_with = "f32_vec::deserialize")]
    pub reward: Vec<f32>,
    /// Next observations, `capacity × obs_dim`.
    #[serde(deserialize_with = "f32_vec::deserialize")]
    pub next_obs: Vec<f32>,
    /// Terminated flags, `capacity`.
    #[serde(deserialize_with = "bool_wire::deserialize")]
    pub terminated: Vec<bool>,
}

impl<'a> From<ReplayParts<&'a [f32], &'a [bool]>> for ReplaySave<'a> {
    fn from(p: ReplayParts<&'a [f32], &'a [bool]>) -> Self {
        ReplaySave {
            obs_dim: p.obs_dim as u64,
            act_dim: p.act_dim as u64,
            capacity: p.capacity as u64,
            head: p.head as u64,
            len: p.len as u64,
            obs: p.obs,
            action: p.action,
            reward: p.reward,
            next_obs: p.next_obs,
            terminated: p.terminated,
        }
    }
}

impl ReplayLoad {
    /// The replay parts, or `None` if a size does not fit this machine's `usize`.
    pub fn into_parts(self) -> Option<ReplayParts<Vec<f32>, Vec<bool>>> {
        let u = |x: u64| usize::try_from(x).ok();
        Some(ReplayParts {
            obs_dim: u(self.obs_dim)?,
            act_dim: u(self.act_dim)?,
            capacity: u(self.capacity)?,
            head: u(self.head)?,
            len: u(self.len)?,
            obs: self.obs,
            action: self.action,
            reward: self.reward,
            next_obs: self.next_obs,
            terminated: self.terminated,
        })
    }
}

/// A run checkpoint (see the module docs); `R` is [`ReplaySave`] or [`ReplayLoad`].
pub type RunCheckpoint<R> = Payload<R, V3>;

/// What payload version 3 added, at the end of the payload (so that [`Payload`] with `X = ()`,
/// which postcard encodes as nothing, reads version 2).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct V3 {
    /// SHA-256 of the first `metrics_bytes` of `metrics.csv` (`None` from a version 2
    /// checkpoint): resume refuses a file whose rows were edited.
    pub metrics_sha256: Option<[u8; 32]>,
    /// Updates still owed to the last step of the `N` envs (a stop between them; 0 at every
    /// other checkpoint).
    pub updates_left: u64,
}

/// The fields of every payload version; `X` is what a version added at the end.
#[derive(Serialize, Deserialize)]
pub struct Payload<R, X> {
    /// The resolved configuration, as `config.toml` holds it.
    pub config_toml: String,
    /// Where the loop is.
    pub position: Position,
    /// Sums over the unfinished epoch.
    pub accum: EpochAccum,
    /// Mean evaluation return of every finished epoch.
    pub evals: Vec<f64>,
    /// Bytes of `metrics.csv` (header and `epochs_done` rows).
    pub metrics_bytes: u64,
    /// Bytes of `timing.csv` (header and `epochs_done` rows).
    pub timing_bytes: u64,
    /// Every random stream of the loop.
    pub streams: Streams,
    /// The training envs' observations and episode bookkeeping.
    pub rollout: RolloutState,
    /// The training environments' state ([`crate::env::VecEnv::save_state`]).
    pub train_env: EnvState,
    /// The evaluation environments' state.
    pub eval_env: EnvState,
    /// The agent: networks, targets, `log α`, the Adam moments and step counts.
    pub sac: SacState,
    /// The replay ring ([`ReplaySave`] when writing, [`ReplayLoad`] when reading).
    pub replay: R,
    /// What version 3 added ([`V3`]: the `metrics.csv` hash and the updates still owed).
    pub v3: X,
}

impl<R> Payload<R, ()> {
    /// A version 2 payload as version 3 (no metrics hash, no updates owed).
    fn upgrade(self) -> RunCheckpoint<R> {
        let Payload {
            config_toml,
            position,
            accum,
            evals,
            metrics_bytes,
            timing_bytes,
            streams,
            rollout,
            train_env,
            eval_env,
            sac,
            replay,
            v3: (),
        } = self;
        Payload {
            config_toml,
            position,
            accum,
            evals,
            metrics_bytes,
            timing_bytes,
            streams,
            rollout,
            train_env,
            eval_env,
            sac,
            replay,
            v3: V3::default(),
        }
    }
}

/// What [`write()`] did.
#[derive(Clone, Debug, PartialEq)]
pub struct Written {
    /// The checkpoint file.
    pub path: PathBuf,
    /// Its size in bytes.
    pub bytes: u64,
    /// Seconds the write took (encode, hash, write, fsync, rename).
    pub seconds: f64,
    /// Older checkpoints removed after the rename.
    pub removed: Vec<PathBuf>,
}

/// Writes `ckpt` as the checkpoint of `env_steps` into `run`'s checkpoint folder, then removes
/// all but it and the one before it. `pause` is the test hook (see the module docs).
pub fn write(
    run: &Path,
    env_steps: u64,
    ckpt: &RunCheckpoint<ReplaySave<'_>>,
    pause: bool,
) -> Result<Written, TrainError> {
    let dir = checkpoint_dir(run);
    std::fs::create_dir_all(&dir).map_err(|source| TrainError::Io {
        path: dir.clone(),
        source,
    })?;
    let path = dir.join(checkpoint_name(env_steps));
    let t0 = std::time::Instant::now();
    let info = checkpoint_file::write_atomic_with(&path, RUN_SCHEMA, ckpt, &mut || {
        if pause {
            eprintln!("oac2-test: paused before rename");
            std::thread::sleep(std::time::Duration::from_secs(600));
        }
    })?;
    let seconds = t0.elapsed().as_secs_f64();
    let mut removed = Vec::new();
    let all = list_checkpoints(run)?;
    let keep_from = all.len().saturating_sub(2);
    for (steps, p) in &all[..keep_from] {
        if *steps < env_steps {
            std::fs::remove_file(p).map_err(|source| TrainError::Io {
                path: p.clone(),
                source,
            })?;
            removed.push(p.clone());
        }
    }
    Ok(Written {
        path,
        bytes: info.file_len,
        seconds,
        removed,
    })
}

/// Decodes a run checkpoint held in `bytes` (the whole file), of schema [`RUN_SCHEMA`] or
/// [`RUN_SCHEMA_V2`].
pub fn decode(bytes: &[u8]) -> Result<RunCheckpoint<ReplayLoad>, checkpoint_file::FormatError> {
    match checkpoint_file::decode(bytes, RUN_SCHEMA) {
        Err(checkpoint_file::FormatError::SchemaMismatch {
            found: RUN_SCHEMA_V2,
            ..
        }) => checkpoint_file::decode::<Payload<ReplayLoad, ()>>(bytes, RUN_SCHEMA_V2)
            .map(Payload::upgrade),
        other => other,
    }
}

/// Reads and decodes the checkpoint at `path` (changes nothing on disk), as [`decode`].
pub fn read(path: &Path) -> Result<RunCheckpoint<ReplayLoad>, CheckpointError> {
    let bytes = checkpoint_file::read_bytes(path)?;
    decode(&bytes).map_err(|reason| CheckpointError::Invalid {
        path: path.to_path_buf(),
        reason,
    })
}

/// Booleans as one byte string of 0/1 bytes; any other byte is an error.
mod bool_wire {
    use serde::de::{self, Visitor};
    use serde::{Deserializer, Serializer};
    use std::fmt;

    pub fn serialize<S: Serializer>(v: &[bool], s: S) -> Result<S::Ok, S::Error> {
        let bytes: Vec<u8> = v.iter().map(|&b| b as u8).collect();
        s.serialize_bytes(&bytes)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<bool>, D::Error> {
        d.deserialize_bytes(Bools)
    }

    struct Bools;

    impl<'de> Visitor<'de> for Bools {
        type Value = Vec<bool>;

        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            f.write_str("a byte string of 0/1 bytes")
        }

        fn visit_bytes<E: de::Error>(self, b: &[u8]) -> Result<Vec<bool>, E> {
            b.iter()
                .map(|&x| match x {
                    0 => Ok(false),
                    1 => Ok(true),
                    other => Err(E::invalid_value(
                        de::Unexpected::Unsigned(other as u64),
                        &self,
                    )),
                })
                .collect()
        }
    }
}
