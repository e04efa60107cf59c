//! Replaying a recorded run: does this machine and this build compute the numbers a run folder
//! holds?
//!
//! A run's `metrics.csv` holds only seed-determined numbers, printed shortest-round-trip (equal
//! values, equal bytes), and a seed gives the same bits on any thread count and after any
//! resume. So the first `N` epochs of a run, trained again from its `config.toml` into a
//! scratch folder, must give the same `metrics.csv` rows byte for byte — on another machine
//! too, since every kernel's instruction-set builds compute the same sums in the same order.
//! [`verify_run`] does that and lists every value that differs; when all the recorded epochs
//! of a finished run are replayed it also compares the parameters' SHA-256 with
//! `summary.json`'s. The recorded run folder is only read.

use super::{Hooks, Outcome, Progress, RunOptions, TrainConfig, TrainError};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicUsize;
use thiserror::Error;

/// How many epochs to replay.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Epochs {
    /// The first `n` epochs (`n ≥ 1`).
    First(u64),
    /// Every epoch `metrics.csv` records.
    All,
}

/// One value that differs between the recorded and the recomputed `metrics.csv`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Mismatch {
    /// The epoch (from 1).
    pub epoch: u64,
    /// The column, e.g. `critic_loss`.
    pub column: String,
    /// The recorded text of the value (its middle left out past 200 characters).
    pub recorded: String,
    /// The text this build computed.
    pub computed: String,
}

/// What a replay found.
#[derive(Clone, Debug, PartialEq)]
pub struct Verification {
    /// Epochs replayed and compared.
    pub epochs: u64,
    /// Epochs the run folder records.
    pub recorded_epochs: u64,
    /// Values compared (epochs × columns).
    pub values: usize,
    /// Every value that differs, in row and column order.
    pub mismatches: Vec<Mismatch>,
    /// `(recorded, computed)` parameter SHA-256, when every epoch of a finished run was
    /// replayed (`summary.json` holds the recorded one).
    pub params_sha256: Option<(String, String)>,
}

impl Verification {
    /// Every compared value equal, and the parameters' hash too when it was compared.
    pub fn passed(&self) -> bool {
        self.mismatches.is_empty() && self.params_sha256.as_ref().is_none_or(|(r, c)| r == c)
    }
}

/// Why a replay could not be made (a mismatch is not an error: see [`Verification`]).
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum VerifyError {
    /// Training the replay failed, or the run's `config.toml` does not load.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// The path is not a folder.
    #[error("{} is not a folder (a run folder written by `oac2 train` was expected)", path.display())]
    NotAFolder {
        /// The path given.
        path: PathBuf,
    },
    /// The folder has no `config.toml`.
    #[error(
        "{} has no config.toml: not a run folder written by oac2 (a peer's run, like SB3's \
         with its run.json, cannot be replayed)",
        path.display()
    )]
    NotARun {
        /// The folder given.
        path: PathBuf,
    },
    /// `metrics.csv` has no header or a row of the wrong form.
    #[error("{} line {line}: {detail}", path.display())]
    BadMetrics {
        /// The file.
        path: PathBuf,
        /// The line, from 1.
        line: usize,
        /// What is wrong with it.
        detail: String,
    },
    /// `metrics.csv` records no finished epoch.
    #[error("{} records no epoch yet: nothing to compare with", path.display())]
    NoEpochs {
        /// The file.
        path: PathBuf,
    },
    /// More epochs asked for than the run records, or zero.
    #[error("--epochs {asked}: expected 1 to {recorded} (the epochs {} records) or `all`", path.display())]
    EpochsOutOfRange {
        /// The number asked for.
        asked: u64,
        /// The epochs recorded.
        recorded: u64,
        /// The run's `metrics.csv`.
        path: PathBuf,
    },
    /// The columns of the recorded `metrics.csv` are not the ones this build writes (a run
    /// of another version).
    #[error(
        "{} has the columns [{recorded}], this build writes [{computed}]: a run of another \
         version of oac2",
        path.display()
    )]
    Columns {
        /// The file.
        path: PathBuf,
        /// The recorded header.
        recorded: String,
        /// This build's header.
        computed: String,
    },
    /// The scratch folder for the replay could not be made.
    #[error("cannot make a scratch folder for the replay in {}: {source}", dir.display())]
    Scratch {
        /// Where it was to be made.
        dir: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The stop flag was raised during the replay; nothing was compared.
    #[error(
        "stopped (signal {reason}) after {env_steps} env steps of the replay; nothing compared"
    )]
    Stopped {
        /// The stop flag's value.
        reason: usize,
        /// Environment steps replayed.
        env_steps: u64,
    },
}

/// How much of a quoted header or value an error or a [`Mismatch`] keeps.
const QUOTE_CHARS: usize = 200;

fn quote(text: &str) -> String {
    crate::files::clipped(text, QUOTE_CHARS)
}

/// The recorded `metrics.csv`: its header fields and its complete rows (a last line without
/// its newline, from a run stopped mid-write, is not a row).
struct Recorded {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

fn read_metrics(path: &Path) -> Result<Recorded, VerifyError> {
    let text = crate::files::read_text(path).map_err(|source| TrainError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let bad = |line: usize, detail: String| VerifyError::BadMetrics {
        path: path.to_path_buf(),
        line,
        detail,
    };
    let (lines, _) = crate::files::whole_lines(&text);
    let mut lines = lines.into_iter();
    let header: Vec<String> = match lines.next() {
        Some((_, h)) => h.split(',').map(str::to_string).collect(),
        None => return Err(bad(1, "no header line".into())),
    };
    if header.first().map(String::as_str) != Some("epoch") {
        return Err(bad(
            1,
            format!(
                "expected a header starting with `epoch`, got `{}`",
                quote(&header.join(","))
            ),
        ));
    }
    let mut rows = Vec::new();
    for (line, l) in lines {
        let fields: Vec<String> = l.split(',').map(str::to_string).collect();
        if fields.len() != header.len() {
            return Err(bad(
                line,
                format!("{} fields, the header has {}", fields.len(), header.len()),
            ));
        }
        let expected = (rows.len() + 1).to_string();
        if fields[0] != expected {
            return Err(bad(
                line,
                format!("epoch `{}`, expected {expected}", quote(&fields[0])),
            ));
        }
        rows.push(fields);
    }
    Ok(Recorded { header, rows })
}

/// The recorded `params_sha256` of a finished run (`summary.json`), if there is one.
fn recorded_params(run: &Path) -> Result<Option<(u64, String)>, VerifyError> {
    let path = run.join("summary.json");
    if !path.exists() {
        return Ok(None);
    }
    let text = crate::files::read_text(&path).map_err(|source| TrainError::Read {
        path: path.clone(),
        source,
    })?;
    let bad = |detail: String| VerifyError::BadMetrics {
        path: path.clone(),
        line: 1,
        detail,
    };
    let v: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| bad(format!("not JSON: {e}")))?;
    let epochs = v["epochs"].as_u64();
    let sha = v["params_sha256"].as_str();
    match (epochs, sha) {
        (Some(e), Some(s)) => Ok(Some((e, s.to_string()))),
        _ => Err(bad(
            "expected `epochs` (a count) and `params_sha256` (text)".into(),
        )),
    }
}

/// Trains the first epochs of the run in `run` again, from its `config.toml`, in a scratch
/// folder made in `scratch_parent` (removed afterwards), and compares the `metrics.csv` rows
/// value by value; see the module doc. `progress` sees the replay's steps (out of the replay's
/// own total and `n` epochs); a raised `stop`
/// ends it with [`VerifyError::Stopped`].
pub fn verify_run(
    run: &Path,
    epochs: Epochs,
    scratch_parent: &Path,
    progress: &mut dyn FnMut(&Progress),
    stop: Option<&AtomicUsize>,
) -> Result<Verification, VerifyError> {
    if !run.is_dir() {
        return Err(VerifyError::NotAFolder {
            path: run.to_path_buf(),
        });
    }
    let config_path = run.join("config.toml");
    if !config_path.exists() {
        return Err(VerifyError::NotARun {
            path: run.to_path_buf(),
        });
    }
    let mut config = TrainConfig::load(&config_path)?;
    // Checkpoints never change a number (a resumed run is the same bits), so the replay writes
    // only the one at its end: a long run's checkpoints hold its whole replay buffer.
    config.checkpoint_every = config.epochs().max(1);
    let metrics_path = run.join("metrics.csv");
    let recorded = read_metrics(&metrics_path)?;
    let computed_header = super::metrics::METRICS_COLUMNS.join(",");
    if recorded.header.join(",") != computed_header {
        return Err(VerifyError::Columns {
            path: metrics_path,
            recorded: quote(&recorded.header.join(",")),
            computed: computed_header,
        });
    }
    let recorded_epochs = recorded.rows.len() as u64;
    if recorded_epochs == 0 {
        return Err(VerifyError::NoEpochs { path: metrics_path });
    }
    let n = match epochs {
        Epochs::All => recorded_epochs,
        Epochs::First(n) if (1..=recorded_epochs).contains(&n) => n,
        Epochs::First(asked) => {
            return Err(VerifyError::EpochsOutOfRange {
                asked,
                recorded: recorded_epochs,
                path: metrics_path,
            });
        }
    };
    let summary = recorded_params(run)?;

    let scratch = tempfile::Builder::new()
        .prefix("oac2-verify-")
        .tempdir_in(scratch_parent)
        .map_err(|source| VerifyError::Scratch {
            dir: scratch_parent.to_path_buf(),
            source,
        })?;
    let out = scratch.path().join("run");
    // What `progress` sees is the replay's own length (its ETA, its "epoch k of n").
    let replay_steps = config
        .warmup_steps()
        .saturating_add(n.saturating_mul(config.epoch_steps));
    let mut on_progress = |p: &Progress| {
        progress(&Progress {
            total_steps: replay_steps.min(p.total_steps),
            epochs: n,
            ..*p
        });
        if p.eval_return_mean.is_some() && p.epoch >= n {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    };
    let hooks = Hooks {
        progress: &mut on_progress,
        stop,
    };
    let outcome = super::train(&config, &out, RunOptions::default(), hooks)?;
    let computed_sha = match outcome {
        Outcome::Finished(s) => s.params_sha256,
        Outcome::Stopped {
            reason, env_steps, ..
        } => return Err(VerifyError::Stopped { reason, env_steps }),
    };
    let computed = read_metrics(&out.join("metrics.csv"))?;

    let mut mismatches = Vec::new();
    for (e, rec) in recorded.rows.iter().take(n as usize).enumerate() {
        let epoch = e as u64 + 1;
        let empty = Vec::new();
        let got = computed.rows.get(e).unwrap_or(&empty);
        for (c, column) in recorded.header.iter().enumerate() {
            let computed = got
                .get(c)
                .cloned()
                .unwrap_or_else(|| "(not computed)".into());
            if rec[c] != computed {
                mismatches.push(Mismatch {
                    epoch,
                    column: column.clone(),
                    recorded: quote(&rec[c]),
                    computed,
                });
            }
        }
    }
    let params_sha256 = summary
        .filter(|(epochs, _)| *epochs == n)
        .map(|(_, recorded)| (recorded, computed_sha));
    Ok(Verification {
        epochs: n,
        recorded_epochs,
        values: n as usize * recorded.header.len(),
        mismatches,
        params_sha256,
    })
}
