//! The run folder's files: `metrics.csv` (seed-determined, one row per epoch), `timing.csv`
//! (wall clock), `events.jsonl` (what happened when: one JSON object per line) and
//! `summary.json`.
//!
//! Every row is written with one `write_all` on an unbuffered file, so whatever has been
//! written survives an error (or a crash) later in the run. Numbers are printed with Rust's
//! shortest round-trip formatting, so equal values give equal bytes; a quantity that does not
//! apply (no finished training episode, exploration statistics of SAC) is an empty field.

use super::TrainError;
use crate::agent::explore::{Algo, ExploreTotals};
use sha2::{Digest, Sha256};
use std::fs::{self, File};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

/// The columns of `metrics.csv`, in order.
pub const METRICS_COLUMNS: &[&str] = &[
    "epoch",
    "env_steps",
    "eval_return_mean",
    "eval_return_std",
    "train_episodes",
    "train_return_mean",
    "updates",
    "critic_loss",
    "actor_loss",
    "alpha_loss",
    "alpha",
    "concave_fraction",
    "lambda_mean",
    "omega_mean",
    "kl_mean",
    "entropy_infeasible_fraction",
    "unsolved_fraction",
];

/// The columns of `timing.csv`, in order.
pub const TIMING_COLUMNS: &[&str] = &[
    "epoch",
    "env_steps",
    "wall_s",
    "env_steps_per_s",
    "updates_per_s",
];

/// The files a run writes at the top of its folder (`--force` removes these and the
/// checkpoints, see [`remove_run_files`]).
pub const RUN_FILES: &[&str] = &[
    "config.toml",
    "metrics.csv",
    "timing.csv",
    "events.jsonl",
    "summary.json",
];

/// One epoch's seed-determined metrics.
#[derive(Clone, Debug, PartialEq)]
pub struct EpochRow {
    /// Epoch number, from 1.
    pub epoch: u64,
    /// Environment steps so far (warm-up included).
    pub env_steps: u64,
    /// Mean return of the epoch's evaluation episodes (deterministic policy `tanh(μ_T)`).
    pub eval_return_mean: f64,
    /// Standard deviation of those returns.
    pub eval_return_std: f64,
    /// Returns of the training episodes that finished during the epoch.
    pub train_returns: Vec<f64>,
    /// Updates so far.
    pub updates: u64,
    /// Mean critic loss over the epoch's updates (the two losses below are means too).
    pub critic_loss: f64,
    /// Mean actor loss.
    pub actor_loss: f64,
    /// Mean α (temperature) loss.
    pub alpha_loss: f64,
    /// α at the end of the epoch.
    pub alpha: f64,
    /// Means over the epoch's explored states; `None` for SAC.
    pub explore: Option<ExploreRow>,
}

/// The exploration columns of one epoch. OAC models the critic linearly, so it has neither a
/// concavity verdict, nor an entropy multiplier, nor an entropy bound: those cells stay empty
/// for it (not 0).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExploreRow {
    /// Fraction of explored states whose `H` was negative definite; `None` for OAC.
    pub concave_fraction: Option<f64>,
    /// Mean KL multiplier `λ`.
    pub lambda: f64,
    /// Mean entropy multiplier `ω`; `None` for OAC.
    pub omega: Option<f64>,
    /// Mean `KL(π_E ‖ π_T)`.
    pub kl: f64,
    /// States whose OAC2 problem was infeasible and acted with eq. 10.
    pub entropy_infeasible_fraction: Option<f64>,
    /// States the solver could not answer, which acted with `π_T`.
    pub unsolved_fraction: f64,
}

impl ExploreRow {
    /// The row for `algo` from the epoch's sums; `None` without solved states (SAC).
    pub fn from_totals(totals: &ExploreTotals, algo: Algo) -> Option<ExploreRow> {
        let m = totals.means()?;
        let second_order = !matches!(algo, Algo::Oac);
        Some(ExploreRow {
            concave_fraction: second_order.then_some(m.concave_fraction),
            lambda: m.lambda,
            omega: second_order.then_some(m.omega),
            kl: m.kl,
            entropy_infeasible_fraction: second_order.then_some(m.entropy_infeasible_fraction),
            unsolved_fraction: m.unsolved_fraction,
        })
    }
}

/// One epoch's wall-clock figures.
#[derive(Clone, Debug, PartialEq)]
pub struct TimingRow {
    /// Epoch number, from 1.
    pub epoch: u64,
    /// Environment steps so far (warm-up included).
    pub env_steps: u64,
    /// Seconds for the epoch (acting, stepping, updates, evaluation).
    pub wall_s: f64,
    /// Environment steps per second of acting + stepping.
    pub env_steps_per_s: f64,
    /// Updates per second of updating.
    pub updates_per_s: f64,
}

/// What `summary.json` holds (all seed-determined).
#[derive(Clone, Debug, PartialEq)]
pub struct Summary {
    /// The environment id.
    pub env: String,
    /// The algorithm's name.
    pub algo: String,
    /// The run's seed.
    pub seed: u64,
    /// Training environment instances `N`.
    pub num_envs: usize,
    /// Epochs run.
    pub epochs: u64,
    /// Environment steps taken, warm-up included.
    pub env_steps: u64,
    /// SAC updates made.
    pub updates: u64,
    /// Mean evaluation return of the last epoch.
    pub final_eval_return_mean: f64,
    /// Best mean evaluation return over the epochs.
    pub best_eval_return_mean: f64,
    /// SHA-256 of every network parameter ([`crate::agent::sac::Sac::params_sha256`]).
    pub params_sha256: String,
}

impl Summary {
    /// The JSON text of `summary.json` (keys in a fixed order).
    pub fn to_json(&self) -> String {
        let num = |x: f64| {
            if x.is_finite() {
                format!("{x}")
            } else {
                "null".into()
            }
        };
        format!(
            "{{\n  \"env\": {},\n  \"algo\": {},\n  \"seed\": {},\n  \"num_envs\": {},\n  \
             \"epochs\": {},\n  \"env_steps\": {},\n  \"updates\": {},\n  \
             \"final_eval_return_mean\": {},\n  \"best_eval_return_mean\": {},\n  \
             \"params_sha256\": {}\n}}\n",
            json_string(&self.env),
            json_string(&self.algo),
            self.seed,
            self.num_envs,
            self.epochs,
            self.env_steps,
            self.updates,
            num(self.final_eval_return_mean),
            num(self.best_eval_return_mean),
            json_string(&self.params_sha256),
        )
    }
}

fn json_string(s: &str) -> String {
    let mut out = String::from("\"");
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if (c as u32) < 0x20 => out.push_str(&format!("\\u{:04x}", c as u32)),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

fn opt(x: Option<f64>) -> String {
    x.map(|v| format!("{v}")).unwrap_or_default()
}

impl EpochRow {
    /// The CSV line (with newline).
    pub fn to_csv(&self) -> String {
        let n = self.train_returns.len();
        let train_mean = (n > 0).then(|| self.train_returns.iter().sum::<f64>() / n as f64);
        let e = self.explore;
        format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            self.epoch,
            self.env_steps,
            self.eval_return_mean,
            self.eval_return_std,
            n,
            opt(train_mean),
            self.updates,
            self.critic_loss,
            self.actor_loss,
            self.alpha_loss,
            self.alpha,
            opt(e.and_then(|e| e.concave_fraction)),
            opt(e.map(|e| e.lambda)),
            opt(e.and_then(|e| e.omega)),
            opt(e.map(|e| e.kl)),
            opt(e.and_then(|e| e.entropy_infeasible_fraction)),
            opt(e.map(|e| e.unsolved_fraction)),
        )
    }
}

/// Writes the run folder's files.
#[derive(Debug)]
pub struct MetricsWriter {
    dir: PathBuf,
    metrics: File,
    timing: File,
    metrics_bytes: u64,
    timing_bytes: u64,
    /// SHA-256 of everything in `metrics.csv` so far (checkpoints keep it: resume checks it).
    metrics_hash: Sha256,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> TrainError + '_ {
    move |source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Whether folder `dir` holds anything but the lock file (`false` if it does not exist).
pub fn holds_files(dir: &Path) -> Result<bool, TrainError> {
    let entries = match fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(false),
        Err(source) => {
            return Err(TrainError::Read {
                path: dir.to_path_buf(),
                source,
            });
        }
    };
    for entry in entries {
        let entry = entry.map_err(|source| TrainError::Read {
            path: dir.to_path_buf(),
            source,
        })?;
        if entry.file_name() != super::lock::LOCK_FILE {
            return Ok(true);
        }
    }
    Ok(false)
}

/// Removes the files a run writes from folder `dir`: the [`RUN_FILES`], and in `checkpoint/`
/// the checkpoints and the temporaries of interrupted checkpoint writes
/// ([`checkpoint::is_own_file`]); `checkpoint/` itself only if that leaves it empty.
/// Nothing else is touched (the lock file, files of the user's).
///
/// [`checkpoint::is_own_file`]: super::checkpoint::is_own_file
pub fn remove_run_files(dir: &Path) -> Result<(), TrainError> {
    let remove = |p: &Path| match fs::remove_file(p) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(io(p)(e)),
        _ => Ok(()),
    };
    for f in RUN_FILES {
        remove(&dir.join(f))?;
    }
    let ck = super::checkpoint::checkpoint_dir(dir);
    let entries = match fs::read_dir(&ck) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(source) => return Err(TrainError::Read { path: ck, source }),
    };
    for entry in entries {
        let entry = entry.map_err(|source| TrainError::Read {
            path: ck.clone(),
            source,
        })?;
        if entry
            .file_name()
            .to_str()
            .is_some_and(super::checkpoint::is_own_file)
        {
            remove(&entry.path())?;
        }
    }
    match fs::remove_dir(&ck) {
        // Not empty: the user's files stay, and so does the folder.
        Err(e)
            if e.kind() != std::io::ErrorKind::NotFound
                && e.kind() != std::io::ErrorKind::DirectoryNotEmpty =>
        {
            Err(io(&ck)(e))
        }
        _ => Ok(()),
    }
}

/// The SHA-256 state after the first `len` bytes of `dir/metrics.csv`, checked against
/// `expected` (when given): an edited row is [`TrainError::RunMismatch`]. A file shorter than
/// `len` is left for the length check of [`MetricsWriter::resume`].
fn check_metrics_prefix(
    dir: &Path,
    len: u64,
    expected: Option<[u8; 32]>,
) -> Result<Sha256, TrainError> {
    let p = dir.join("metrics.csv");
    let mut prefix = Vec::new();
    File::open(&p)
        .and_then(|f| f.take(len).read_to_end(&mut prefix))
        .map_err(|source| TrainError::Read {
            path: p.clone(),
            source,
        })?;
    let hash = Sha256::new_with_prefix(&prefix);
    let found: [u8; 32] = hash.clone().finalize().into();
    match expected {
        Some(want) if prefix.len() as u64 == len && found != want => Err(TrainError::RunMismatch {
            path: p,
            detail: format!(
                "its first {len} bytes (the rows the checkpoint saw) were changed: SHA-256 \
                     {}, the checkpoint recorded {}",
                hex(&found),
                hex(&want)
            ),
        }),
        _ => Ok(hash),
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

impl MetricsWriter {
    /// Creates the CSV files of run folder `dir` (which exists, and whose lock the caller
    /// holds: see [`super::lock`]) and writes their headers. A folder that holds anything but
    /// the lock file is refused without `force`; with `force` only the run's own files are
    /// removed first ([`remove_run_files`]): anything else in the folder is kept.
    pub fn create(dir: &Path, force: bool) -> Result<Self, TrainError> {
        if holds_files(dir)? {
            if !force {
                return Err(TrainError::RunFolderExists {
                    path: dir.to_path_buf(),
                });
            }
            remove_run_files(dir)?;
        }
        let open = |name: &str, header: &[&str]| -> Result<File, TrainError> {
            let p = dir.join(name);
            let mut f = File::create(&p).map_err(io(&p))?;
            f.write_all(format!("{}\n", header.join(",")).as_bytes())
                .map_err(io(&p))?;
            Ok(f)
        };
        let header = format!("{}\n", METRICS_COLUMNS.join(","));
        Ok(MetricsWriter {
            dir: dir.to_path_buf(),
            metrics: open("metrics.csv", METRICS_COLUMNS)?,
            timing: open("timing.csv", TIMING_COLUMNS)?,
            metrics_bytes: header.len() as u64,
            timing_bytes: TIMING_COLUMNS.join(",").len() as u64 + 1,
            metrics_hash: Sha256::new_with_prefix(header.as_bytes()),
        })
    }

    /// Reopens the CSV files of run folder `dir` to continue after a checkpoint that saw
    /// them `metrics_bytes` and `timing_bytes` long: rows written after it are cut off.
    /// Checks both files (present, long enough, starting with the header, and the first
    /// `metrics_bytes` of `metrics.csv` hashing to `metrics_sha256` when the checkpoint has it)
    /// before changing either. `timing.csv` holds wall-clock figures only, so it has no hash.
    pub fn resume(
        dir: &Path,
        metrics_bytes: u64,
        timing_bytes: u64,
        metrics_sha256: Option<[u8; 32]>,
    ) -> Result<Self, TrainError> {
        let metrics_hash = check_metrics_prefix(dir, metrics_bytes, metrics_sha256)?;
        let mut files = Vec::new();
        for (name, keep, header) in [
            ("metrics.csv", metrics_bytes, METRICS_COLUMNS),
            ("timing.csv", timing_bytes, TIMING_COLUMNS),
        ] {
            let p = dir.join(name);
            let f = fs::OpenOptions::new()
                .read(true)
                .write(true)
                .open(&p)
                .map_err(io(&p))?;
            let len = f.metadata().map_err(io(&p))?.len();
            let mut head = vec![0u8; header.join(",").len()];
            let starts_ok =
                (&f).read_exact(&mut head).is_ok() && head == header.join(",").as_bytes();
            if len < keep || !starts_ok {
                return Err(TrainError::RunMismatch {
                    path: p,
                    detail: format!(
                        "{len} bytes{}; the checkpoint saw {keep} bytes",
                        if starts_ok {
                            ""
                        } else {
                            " without the expected header"
                        }
                    ),
                });
            }
            files.push((p, f, keep));
        }
        let mut opened = Vec::new();
        for (p, mut f, keep) in files {
            use std::io::{Seek, SeekFrom};
            f.set_len(keep)
                .and_then(|_| f.seek(SeekFrom::Start(keep)).map(|_| ()))
                .map_err(io(&p))?;
            opened.push(f);
        }
        let timing = opened.pop().expect("two files");
        let metrics = opened.pop().expect("two files");
        Ok(MetricsWriter {
            dir: dir.to_path_buf(),
            metrics,
            timing,
            metrics_bytes,
            timing_bytes,
            metrics_hash,
        })
    }

    /// Bytes written so far to `metrics.csv` and `timing.csv`.
    pub fn bytes(&self) -> (u64, u64) {
        (self.metrics_bytes, self.timing_bytes)
    }

    /// SHA-256 of `metrics.csv` as written so far.
    pub fn metrics_sha256(&self) -> [u8; 32] {
        self.metrics_hash.clone().finalize().into()
    }

    /// The run folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Appends one row to `metrics.csv` and flushes it (the row is on disk when this returns).
    pub fn write_epoch(&mut self, row: &EpochRow) -> Result<(), TrainError> {
        let p = self.dir.join("metrics.csv");
        let line = row.to_csv();
        self.metrics
            .write_all(line.as_bytes())
            .and_then(|_| self.metrics.flush())
            .map_err(io(&p))?;
        self.metrics_bytes += line.len() as u64;
        self.metrics_hash.update(line.as_bytes());
        Ok(())
    }

    /// Appends one row to `timing.csv` and flushes it.
    pub fn write_timing(&mut self, row: &TimingRow) -> Result<(), TrainError> {
        let p = self.dir.join("timing.csv");
        let line = format!(
            "{},{},{:.3},{:.1},{:.1}\n",
            row.epoch, row.env_steps, row.wall_s, row.env_steps_per_s, row.updates_per_s
        );
        self.timing
            .write_all(line.as_bytes())
            .and_then(|_| self.timing.flush())
            .map_err(io(&p))?;
        self.timing_bytes += line.len() as u64;
        Ok(())
    }

    /// Writes `summary.json`.
    pub fn write_summary(&mut self, summary: &Summary) -> Result<(), TrainError> {
        let p = self.dir.join("summary.json");
        fs::write(&p, summary.to_json()).map_err(io(&p))
    }
}

/// `events.jsonl`: one JSON object per line, `{"time": unix seconds, "event": name, ...}`,
/// appended and flushed line by line. Wall-clock only: nothing in it is seed-determined.
#[derive(Debug)]
pub struct EventLog {
    path: PathBuf,
    file: File,
}

impl EventLog {
    /// Opens (creating or appending to) `dir/events.jsonl`. A log that a kill cut mid-line
    /// gets that line ended first, so the next event starts a line of its own (the cut line
    /// stays as it was: the one line a reader must skip).
    pub fn open(dir: &Path) -> Result<Self, TrainError> {
        use std::io::{Seek, SeekFrom};
        let path = dir.join("events.jsonl");
        let mut file = fs::OpenOptions::new()
            .create(true)
            .append(true)
            .read(true)
            .open(&path)
            .map_err(io(&path))?;
        let len = file.metadata().map_err(io(&path))?.len();
        if len > 0 {
            let mut last = [0u8; 1];
            file.seek(SeekFrom::Start(len - 1))
                .and_then(|_| file.read_exact(&mut last))
                .map_err(io(&path))?;
            if last[0] != b'\n' {
                file.write_all(b"\n").map_err(io(&path))?;
            }
        }
        Ok(EventLog { path, file })
    }

    /// Appends event `name` with the fields of the JSON object `fields`.
    pub fn log(&mut self, name: &str, fields: serde_json::Value) -> Result<(), TrainError> {
        let time = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs_f64())
            .unwrap_or(0.0);
        let mut obj = serde_json::Map::new();
        obj.insert("time".into(), serde_json::json!(time));
        obj.insert("event".into(), serde_json::json!(name));
        if let serde_json::Value::Object(m) = fields {
            obj.extend(m);
        }
        let mut line = serde_json::Value::Object(obj).to_string();
        line.push('\n');
        self.file
            .write_all(line.as_bytes())
            .and_then(|_| self.file.flush())
            .map_err(io(&self.path))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_event_after_a_line_cut_by_a_kill_starts_a_line_of_its_own() {
        let dir = std::env::temp_dir().join(format!("oac2-events-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        let path = dir.join("events.jsonl");
        for before in [
            "{\"event\":\"start\"}\n{\"event\":\"ep",
            "{\"event\":\"start\"}\n",
            "",
        ] {
            fs::write(&path, before).unwrap();
            EventLog::open(&dir)
                .unwrap()
                .log("resumed", serde_json::json!({}))
                .unwrap();
            let text = fs::read_to_string(&path).unwrap();
            // What was there, its last line ended, then the new event on a line of its own.
            let mut kept = before.to_string();
            if !kept.is_empty() && !kept.ends_with('\n') {
                kept.push('\n');
            }
            let rest = text.strip_prefix(kept.as_str()).expect(&text);
            assert_eq!(rest.matches('\n').count(), 1, "{text:?}");
            let last: serde_json::Value = serde_json::from_str(rest.trim_end()).unwrap();
            assert_eq!(last["event"], "resumed", "{text:?}");
        }
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn oac_rows_leave_concavity_and_omega_empty_while_oac2_rows_fill_them() {
        let totals = ExploreTotals {
            states: 4,
            concave: 1,
            lambda_sum: 2.0,
            omega_sum: 6.0,
            kl_sum: 8.0,
            entropy_infeasible: 2,
            unsolved: 0,
        };
        let oac = ExploreRow::from_totals(&totals, Algo::Oac).unwrap();
        assert_eq!((oac.concave_fraction, oac.omega), (None, None));
        assert_eq!(oac.entropy_infeasible_fraction, None);
        assert_eq!((oac.lambda, oac.kl), (0.5, 2.0));
        for algo in [Algo::Oac2, Algo::Oac2TrustRegion] {
            let r = ExploreRow::from_totals(&totals, algo).unwrap();
            assert_eq!((r.concave_fraction, r.omega), (Some(0.25), Some(1.5)));
            assert_eq!(r.entropy_infeasible_fraction, Some(0.5));
        }
        assert_eq!(
            ExploreRow::from_totals(&ExploreTotals::default(), Algo::Sac),
            None
        );
        let mut row = EpochRow {
            epoch: 1,
            env_steps: 10,
            eval_return_mean: 0.0,
            eval_return_std: 0.0,
            train_returns: vec![],
            updates: 0,
            critic_loss: 0.0,
            actor_loss: 0.0,
            alpha_loss: 0.0,
            alpha: 1.0,
            explore: Some(oac),
        };
        assert!(row.to_csv().ends_with(",,0.5,,2,,0\n"), "{}", row.to_csv());
        row.explore = ExploreRow::from_totals(&totals, Algo::Oac2);
        assert!(
            row.to_csv().ends_with(",0.25,0.5,1.5,2,0.5,0\n"),
            "{}",
            row.to_csv()
        );
    }

    #[test]
    fn csv_row_has_one_field_per_column_and_empty_fields_for_missing_values() {
        let row = EpochRow {
            epoch: 3,
            env_steps: 4000,
            eval_return_mean: -150.5,
            eval_return_std: 20.25,
            train_returns: vec![],
            updates: 3000,
            critic_loss: 1.0,
            actor_loss: -2.0,
            alpha_loss: 0.5,
            alpha: 0.1,
            explore: None,
        };
        let line = row.to_csv();
        assert_eq!(line.trim_end().split(',').count(), METRICS_COLUMNS.len());
        assert!(line.starts_with("3,4000,-150.5,20.25,0,,3000,"));
        assert!(line.ends_with(",,,,\n"));
        assert_eq!(
            &METRICS_COLUMNS[..4],
            &["epoch", "env_steps", "eval_return_mean", "eval_return_std"]
        );
    }

    #[test]
    fn summary_json_escapes_strings_and_writes_null_for_non_finite() {
        let s = Summary {
            env: "a\"b".into(),
            algo: "oac2".into(),
            seed: 1,
            num_envs: 4,
            epochs: 2,
            env_steps: 3000,
            updates: 2000,
            final_eval_return_mean: f64::NAN,
            best_eval_return_mean: -200.0,
            params_sha256: "ab".into(),
        };
        let j = s.to_json();
        assert!(j.contains("\"env\": \"a\\\"b\""));
        assert!(j.contains("\"final_eval_return_mean\": null"));
        assert!(j.contains("\"best_eval_return_mean\": -200,"));
    }
}
