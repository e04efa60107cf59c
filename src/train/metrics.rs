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
use std::fs::{self, File};
use std::io::Write;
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

/// The files a run writes (and `--force` replaces, with the `checkpoint/` folder).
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
    pub epoch: u64,
    /// Environment steps so far (warm-up included).
    pub env_steps: u64,
    pub eval_return_mean: f64,
    pub eval_return_std: f64,
    /// Returns of the training episodes that finished during the epoch.
    pub train_returns: Vec<f64>,
    /// Updates so far.
    pub updates: u64,
    /// Means over the epoch's updates.
    pub critic_loss: f64,
    pub actor_loss: f64,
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
    pub concave_fraction: Option<f64>,
    pub lambda: f64,
    pub omega: Option<f64>,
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
    pub epoch: u64,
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
    pub env: String,
    pub algo: String,
    pub seed: u64,
    pub num_envs: usize,
    pub epochs: u64,
    pub env_steps: u64,
    pub updates: u64,
    pub final_eval_return_mean: f64,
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
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> TrainError + '_ {
    move |source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    }
}

impl MetricsWriter {
    /// Creates (or, with `force`, takes over) the run folder `dir` and writes the CSV headers.
    /// A folder that already holds any file is refused without `force`; with `force` only
    /// the [`RUN_FILES`] are replaced.
    pub fn create(dir: &Path, force: bool) -> Result<Self, TrainError> {
        if dir.exists() {
            let mut entries = fs::read_dir(dir).map_err(io(dir))?;
            if entries.next().is_some() && !force {
                return Err(TrainError::RunFolderExists {
                    path: dir.to_path_buf(),
                });
            }
            for f in RUN_FILES {
                let p = dir.join(f);
                if p.exists() {
                    fs::remove_file(&p).map_err(io(&p))?;
                }
            }
            let ck = dir.join("checkpoint");
            if ck.exists() {
                fs::remove_dir_all(&ck).map_err(io(&ck))?;
            }
        } else {
            fs::create_dir_all(dir).map_err(io(dir))?;
        }
        let open = |name: &str, header: &[&str]| -> Result<File, TrainError> {
            let p = dir.join(name);
            let mut f = File::create(&p).map_err(io(&p))?;
            f.write_all(format!("{}\n", header.join(",")).as_bytes())
                .map_err(io(&p))?;
            Ok(f)
        };
        Ok(MetricsWriter {
            dir: dir.to_path_buf(),
            metrics: open("metrics.csv", METRICS_COLUMNS)?,
            timing: open("timing.csv", TIMING_COLUMNS)?,
            metrics_bytes: METRICS_COLUMNS.join(",").len() as u64 + 1,
            timing_bytes: TIMING_COLUMNS.join(",").len() as u64 + 1,
        })
    }

    /// Reopens the CSV files of run folder `dir` to continue after a checkpoint that saw
    /// them `metrics_bytes` and `timing_bytes` long: rows written after it are cut off.
    /// Checks both files (present, long enough, `metrics.csv` starting with the header)
    /// before changing either.
    pub fn resume(dir: &Path, metrics_bytes: u64, timing_bytes: u64) -> Result<Self, TrainError> {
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
            let starts_ok = {
                use std::io::Read;
                (&f).read_exact(&mut head).is_ok() && head == header.join(",").as_bytes()
            };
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
        })
    }

    /// Bytes written so far to `metrics.csv` and `timing.csv`.
    pub fn bytes(&self) -> (u64, u64) {
        (self.metrics_bytes, self.timing_bytes)
    }

    /// The run folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn write_epoch(&mut self, row: &EpochRow) -> Result<(), TrainError> {
        let p = self.dir.join("metrics.csv");
        let line = row.to_csv();
        self.metrics
            .write_all(line.as_bytes())
            .and_then(|_| self.metrics.flush())
            .map_err(io(&p))?;
        self.metrics_bytes += line.len() as u64;
        Ok(())
    }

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
    /// Opens (creating or appending to) `dir/events.jsonl`.
    pub fn open(dir: &Path) -> Result<Self, TrainError> {
        let path = dir.join("events.jsonl");
        let file = fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(io(&path))?;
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
