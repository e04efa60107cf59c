//! Exporting a trained policy for use outside oac2: the actor network as a
//! [safetensors](https://huggingface.co/docs/safetensors) file that Python's `safetensors`
//! loads into NumPy arrays or a PyTorch `nn.Sequential` of the same shape.
//!
//! The file holds one f32 tensor per parameter of the actor, named as in
//! [`Sac::named_params`]: `policy.layer{i}.weight` with shape `[out, in]` (PyTorch's
//! `nn.Linear` convention, row-major) and `policy.layer{i}.bias` with shape `[out]`. The
//! network maps an observation to `[μ_T ‖ log σ]` (`2·act_dim` outputs, ReLU between layers,
//! none after the last); the deterministic (evaluation) action is
//! `a = low + (tanh(μ_T) + 1)·(high − low)/2`, i.e. `tanh(μ_T)` scaled to the action bounds
//! (`tanh(μ_T)` itself when the bounds are not known).
//!
//! The string metadata has one key, [`METADATA_KEY`] (`"oac2"`), whose value is a JSON object
//! with fixed key order (one key, so the file's bytes are a function of the policy alone):
//!
//! ```text
//! {"format_version":1,"obs_dim":3,"act_dim":1,"sizes":[3,256,256,2],
//!  "activations":["relu","relu","identity"],"output":"mean_then_log_std",
//!  "log_std_min":-20,"log_std_max":2,"deterministic_action":"tanh(mean), scaled to bounds",
//!  "action_low":[-2],"action_high":[2],"env":"Pendulum-v1","algo":"oac2","seed":0,
//!  "params_sha256":"…"}
//! ```
//!
//! `action_low`/`action_high`, `env`, `algo` and `seed` are `null` when unknown;
//! `params_sha256` is [`Sac::params_sha256`] of the whole agent (the run's `summary.json`
//! records the same hash at the end of training).
//!
//! [`export_policy`] writes atomically (a temporary file next to the target, fsync, then a
//! link or rename, then an fsync of the folder) and never replaces an existing file unless
//! asked to.

use crate::agent::sac::Sac;
use crate::env::{self, EnvError, EnvOptions};
use crate::nn::Activation;
use crate::nn::sac_loss::{LOG_STD_MAX, LOG_STD_MIN};
use crate::rng::Purpose;
use crate::train::TrainConfig;
use safetensors::tensor::{Dtype, SafeTensorError, TensorView};
use std::collections::HashMap;
use std::fmt::Write as _;
use std::fs::{self, File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// The default export file name inside a run folder.
pub const DEFAULT_FILE_NAME: &str = "policy.safetensors";
/// The metadata key holding the JSON description.
pub const METADATA_KEY: &str = "oac2";
/// Version of the metadata layout (bumped when a key changes meaning).
pub const FORMAT_VERSION: u32 = 1;

/// What is known about a policy beyond its weights (recorded in the metadata).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PolicyMeta {
    /// Task name, e.g. `Hopper-v5`.
    pub env: Option<String>,
    /// Algorithm name, e.g. `oac2`.
    pub algo: Option<String>,
    /// The run's seed.
    pub seed: Option<u64>,
    /// The environment's action bounds `(low, high)`, `act_dim` entries each.
    pub action_bounds: Option<(Vec<f64>, Vec<f64>)>,
}

/// What [`export_policy`] wrote.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ExportInfo {
    /// Number of tensors (weights and biases).
    pub tensors: usize,
    /// Number of scalar parameters.
    pub parameters: usize,
    /// File size in bytes.
    pub bytes: usize,
}

/// Errors of exporting; each names the file or the offending field.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum ExportError {
    #[error("{} already exists; pass --force to replace it", path.display())]
    Exists { path: PathBuf },
    #[error("run folder {} does not exist (or is not a folder)", path.display())]
    RunNotFound { path: PathBuf },
    #[error("{}: output path has no file name", path.display())]
    NoFileName { path: PathBuf },
    #[error("{} exists and is not a regular file (a folder, device, link or pipe); refusing to replace it", path.display())]
    NotAFile { path: PathBuf },
    #[error("cannot {op} {}", path.display())]
    Io {
        path: PathBuf,
        op: &'static str,
        #[source]
        source: io::Error,
    },
    #[error("action bound `{field}` has {got} entries, the policy has act_dim {expected}")]
    BoundsShape {
        field: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("action bounds at index {index}: need finite low < high, got [{low}, {high}]")]
    BadBounds { index: usize, low: f64, high: f64 },
    #[error("safetensors encoding failed")]
    Encode(#[source] SafeTensorError),
    #[error(transparent)]
    Env(#[from] EnvError),
    /// Reading the run's saved configuration or policy failed.
    #[error(transparent)]
    Train(#[from] crate::train::TrainError),
}

/// Exports the policy of run folder `run` to `out` (see the module docs); refuses to replace
/// an existing `out` unless `force`.
pub fn export_run(run: &Path, out: &Path, force: bool) -> Result<ExportInfo, ExportError> {
    let (sac, meta) = load_for_export(run)?;
    export_policy(&sac, &meta, out, force)
}

/// The trained agent of run folder `run` (its newest checkpoint, read with
/// [`crate::train::load_policy`]) labelled with [`meta_from_config`].
fn load_for_export(run: &Path) -> Result<(Sac, PolicyMeta), ExportError> {
    if !run.is_dir() {
        return Err(ExportError::RunNotFound {
            path: run.to_path_buf(),
        });
    }
    let (config, sac) = crate::train::load_policy(run)?;
    Ok((sac, meta_from_config(&config)?))
}

/// The metadata of a run with configuration `config`: env, algo, seed, and the action bounds
/// of the environment (built once, one instance, to read them).
pub fn meta_from_config(config: &TrainConfig) -> Result<PolicyMeta, ExportError> {
    let options = EnvOptions {
        purpose: Purpose::EvalEnvReset,
        overrides: config.env_options.clone(),
    };
    let env = env::make(&config.env, 1, &options)?;
    let (low, high) = env.action_bounds();
    Ok(PolicyMeta {
        env: Some(config.env.clone()),
        algo: Some(config.algo.name().to_string()),
        seed: Some(config.seed),
        action_bounds: Some((low.to_vec(), high.to_vec())),
    })
}

fn activation_name(a: Activation) -> &'static str {
    match a {
        Activation::Identity => "identity",
        Activation::Relu => "relu",
        Activation::Tanh => "tanh",
        Activation::Elu => "elu",
        Activation::Silu => "silu",
        Activation::Softplus => "softplus",
    }
}

/// JSON string literal of `s`.
fn json_str(s: &str) -> String {
    serde_json::Value::String(s.to_string()).to_string()
}

/// JSON array of numbers; Rust's shortest round-trip formatting (bounds are checked finite).
fn json_nums(xs: &[f64]) -> String {
    let items: Vec<String> = xs.iter().map(|x| format!("{x:?}")).collect();
    format!("[{}]", items.join(","))
}

/// The metadata JSON (see the module docs), keys in a fixed order.
pub fn metadata_json(sac: &Sac, meta: &PolicyMeta) -> Result<String, ExportError> {
    let d = sac.act_dim();
    if let Some((low, high)) = &meta.action_bounds {
        for (field, v) in [("low", low), ("high", high)] {
            if v.len() != d {
                return Err(ExportError::BoundsShape {
                    field,
                    expected: d,
                    got: v.len(),
                });
            }
        }
        for (index, (&l, &h)) in low.iter().zip(high).enumerate() {
            if !(l.is_finite() && h.is_finite() && l < h) {
                return Err(ExportError::BadBounds {
                    index,
                    low: l,
                    high: h,
                });
            }
        }
    }
    let policy = &sac.policy;
    let mut sizes = vec![policy.in_dim()];
    sizes.extend(policy.layers().iter().map(|l| l.out_dim()));
    let sizes: Vec<String> = sizes.iter().map(usize::to_string).collect();
    let acts: Vec<String> = policy
        .activations()
        .iter()
        .map(|&a| json_str(activation_name(a)))
        .collect();
    let opt = |s: &Option<String>| s.as_deref().map_or("null".to_string(), json_str);
    let (low, high) = match &meta.action_bounds {
        Some((l, h)) => (json_nums(l), json_nums(h)),
        None => ("null".into(), "null".into()),
    };
    let mut j = String::new();
    let _ = write!(
        j,
        "{{\"format_version\":{FORMAT_VERSION},\"obs_dim\":{},\"act_dim\":{d},\
         \"sizes\":[{}],\"activations\":[{}],\"output\":\"mean_then_log_std\",\
         \"log_std_min\":{LOG_STD_MIN:?},\"log_std_max\":{LOG_STD_MAX:?},\
         \"deterministic_action\":\"tanh(mean), scaled to bounds\",\
         \"action_low\":{low},\"action_high\":{high},\"env\":{},\"algo\":{},\"seed\":{},\
         \"params_sha256\":{}}}",
        sac.obs_dim(),
        sizes.join(","),
        acts.join(","),
        opt(&meta.env),
        opt(&meta.algo),
        meta.seed.map_or("null".to_string(), |s| s.to_string()),
        json_str(&sac.params_sha256()),
    );
    Ok(j)
}

/// The safetensors bytes of `sac`'s policy with `meta` (see the module docs).
pub fn encode_policy(sac: &Sac, meta: &PolicyMeta) -> Result<(Vec<u8>, ExportInfo), ExportError> {
    let json = metadata_json(sac, meta)?;
    let params: Vec<(String, Vec<usize>, Vec<u8>)> = sac
        .named_params()
        .into_iter()
        .filter(|(name, _, _)| name.starts_with("policy."))
        .map(|(name, shape, data)| {
            let bytes = data.iter().flat_map(|x| x.to_le_bytes()).collect();
            (name, shape, bytes)
        })
        .collect();
    let parameters = params.iter().map(|(_, _, b)| b.len() / 4).sum();
    let views = params
        .iter()
        .map(|(name, shape, bytes)| {
            TensorView::new(Dtype::F32, shape.clone(), bytes).map(|v| (name.as_str(), v))
        })
        .collect::<Result<Vec<_>, _>>()
        .map_err(ExportError::Encode)?;
    let metadata = HashMap::from([(METADATA_KEY.to_string(), json)]);
    let bytes = safetensors::serialize(views, Some(metadata)).map_err(ExportError::Encode)?;
    let info = ExportInfo {
        tensors: params.len(),
        parameters,
        bytes: bytes.len(),
    };
    Ok((bytes, info))
}

/// Writes `sac`'s policy with `meta` to `path` as safetensors. Refuses with
/// [`ExportError::Exists`] if `path` exists, unless `force`; on any error `path` is unchanged.
pub fn export_policy(
    sac: &Sac,
    meta: &PolicyMeta,
    path: &Path,
    force: bool,
) -> Result<ExportInfo, ExportError> {
    if let Ok(m) = fs::symlink_metadata(path) {
        // `force` replaces an earlier export, never a folder, a device (`/dev/null`) or what
        // a link points at.
        if !m.file_type().is_file() {
            return Err(ExportError::NotAFile {
                path: path.to_path_buf(),
            });
        }
        if !force {
            return Err(ExportError::Exists {
                path: path.to_path_buf(),
            });
        }
    }
    let (bytes, info) = encode_policy(sac, meta)?;
    write_atomic(path, &bytes, force)?;
    Ok(info)
}

/// Writes `bytes` to a temporary file beside `path`, fsyncs it, then moves it into place:
/// with `force` by rename (atomic replace), without by a hard link, which fails if `path`
/// appeared meanwhile (so an existing file is never replaced); then fsyncs the folder.
fn write_atomic(path: &Path, bytes: &[u8], force: bool) -> Result<(), ExportError> {
    let name =
        path.file_name()
            .and_then(|n| n.to_str())
            .ok_or_else(|| ExportError::NoFileName {
                path: path.to_path_buf(),
            })?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let tmp = dir.join(format!(".{name}.tmp.{}", std::process::id()));
    let io_err = |op, p: &Path| {
        let p = p.to_path_buf();
        move |source| ExportError::Io {
            path: p,
            op,
            source,
        }
    };
    let result = (|| {
        let mut file = OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .open(&tmp)
            .map_err(io_err("create the temporary file", &tmp))?;
        file.write_all(bytes)
            .map_err(io_err("write the temporary file", &tmp))?;
        file.sync_all()
            .map_err(io_err("fsync the temporary file", &tmp))?;
        drop(file);
        if force {
            fs::rename(&tmp, path).map_err(io_err("rename the temporary file to", path))?;
        } else {
            match fs::hard_link(&tmp, path) {
                Ok(()) => {}
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {
                    return Err(ExportError::Exists {
                        path: path.to_path_buf(),
                    });
                }
                Err(e) => return Err(io_err("link the temporary file to", path)(e)),
            }
            fs::remove_file(&tmp).map_err(io_err("remove the temporary file", &tmp))?;
        }
        sync_dir(&dir).map_err(io_err("fsync the folder", &dir))
    })();
    if result.is_err() {
        // Best effort: the target is untouched; leave no debris.
        let _ = fs::remove_file(&tmp);
    }
    result
}

#[cfg(unix)]
fn sync_dir(dir: &Path) -> io::Result<()> {
    File::open(dir)?.sync_all()
}

#[cfg(not(unix))]
fn sync_dir(_dir: &Path) -> io::Result<()> {
    // Folders cannot be opened for syncing here; the rename or link is still atomic.
    Ok(())
}
