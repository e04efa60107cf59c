//! Sweeps: many training runs (cells) from one spec, run on this machine ([`local`]) or as a
//! Slurm job array ([`slurm`]), each cell in its own run folder so it resumes exactly.
//!
//! # The spec (TOML)
//!
//! ```toml
//! envs = ["Hopper-v5", "HalfCheetah-v5"]
//! algos = ["sac", "oac2"]
//! seeds = [0, 1, 2]          # or a count: seeds = 25 means 0..=24
//! total_steps = 1000000
//!
//! [base]                     # any TrainConfig key, as `oac2 train --print-config` shows it
//! warmup = 10000
//! [base.sac]
//! batch_size = 256
//!
//! [grid]                     # optional: one cell per combination of values
//! "sac.beta_lb" = [-1, -2, -3]
//!
//! [slurm]                    # optional: for --backend slurm
//! partition = "cpu"
//! cpus_per_task = 1
//! time = "48:00:00"
//! mem = "8G"
//! account = "my-lab"
//! grace = 120                # seconds between SIGTERM and the kill (checkpoint time)
//! extra = ["--qos=normal"]
//! ```
//!
//! Cells are the product envs × algos × grid × seeds, in that order (seeds innermost, so the
//! seeds of a configuration are neighbours). Cell `i`'s run folder is `DIR/{env}_{algo}_s{seed}`
//! with `_{key}={value}` appended per grid key; it also holds a `run.json` labelling the run for
//! `oac2 plot` (the grid values join the algorithm's label, so each grid point is its own curve).
//! Every cell's configuration is built and validated before anything is created; a spec of more
//! than [`MAX_CELLS`] cells, or listing an env, algorithm or grid value twice, is refused, and
//! so is a `[slurm]` string that could add a line to the batch script.

pub mod local;
pub mod slurm;
pub mod status;

use crate::train::TrainConfig;
use std::fmt;
use std::path::{Path, PathBuf};

/// Errors of the sweep room; each names the key, value, file or cell concerned.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SweepError {
    #[error("{}: {message}", path.display())]
    Spec { path: PathBuf, message: String },
    #[error("{}: cell {name}: {source}", path.display())]
    Cell {
        path: PathBuf,
        name: String,
        #[source]
        source: Box<crate::train::TrainError>,
    },
    #[error(
        "{} holds a different sweep (its sweep.toml differs from {}); use another folder, or \
         --force to replace the spec (run folders are kept)",
        dir.display(), spec.display()
    )]
    DifferentSweep { dir: PathBuf, spec: PathBuf },
    #[error("{}: not a sweep folder (no sweep.toml); create it with `oac2 sweep run SPEC --out DIR`", dir.display())]
    NotASweep { dir: PathBuf },
    #[error(
        "{} holds a training run (its config.toml or metrics.csv), not a sweep; use another \
         folder, or --force to start a sweep beside it",
        dir.display()
    )]
    RunFolder { dir: PathBuf },
    #[error("cell index {index} is out of range: the sweep has {cells} cells (0..={})", cells.saturating_sub(1))]
    NoSuchCell { index: usize, cells: usize },
    #[error("{}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("`{program}` could not be run ({message}); is Slurm's client installed and on PATH?")]
    SlurmMissing { program: String, message: String },
    #[error("`{command}` failed: {message}")]
    Slurm { command: String, message: String },
}

pub(crate) fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> SweepError + '_ {
    move |source| SweepError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Slurm settings of a spec (`[slurm]`).
#[derive(Clone, Debug, Default, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct SlurmSpec {
    /// `--partition`.
    pub partition: Option<String>,
    /// `--cpus-per-task`, also each task's rayon threads (default 1).
    pub cpus_per_task: Option<u32>,
    /// `--time`, e.g. `48:00:00`.
    pub time: Option<String>,
    /// `--mem`, e.g. `8G`.
    pub mem: Option<String>,
    /// `--account`.
    pub account: Option<String>,
    /// Seconds before the kill at which Slurm sends SIGTERM (`--signal=B:TERM@grace`; default 120).
    pub grace: Option<u32>,
    /// Further sbatch flags, one per entry, e.g. `"--qos=normal"`.
    #[serde(default)]
    pub extra: Vec<String>,
}

/// A parsed, validated sweep spec.
#[derive(Clone, Debug, PartialEq)]
pub struct Spec {
    pub envs: Vec<String>,
    pub algos: Vec<String>,
    pub seeds: Vec<u64>,
    pub total_steps: u64,
    /// `[base]`: TrainConfig keys shared by every cell.
    pub base: toml::Table,
    /// `[grid]`: dotted TrainConfig keys and their values, in the spec's order.
    pub grid: Vec<(String, Vec<toml::Value>)>,
    pub slurm: SlurmSpec,
}

/// One run of a sweep.
#[derive(Clone, Debug, PartialEq)]
pub struct Cell {
    pub index: usize,
    pub env: String,
    pub algo: String,
    pub seed: u64,
    /// The grid point: `(dotted key, value)` per grid key.
    pub grid: Vec<(String, toml::Value)>,
    pub config: TrainConfig,
}

impl Cell {
    /// The run folder's name: `{env}_{algo}_s{seed}` and `_{key}={value}` per grid key.
    pub fn name(&self) -> String {
        let mut n = format!("{}_{}_s{}", self.env, self.algo, self.seed);
        for (k, v) in &self.grid {
            n.push_str(&format!("_{k}={}", path_safe(&value_text(v))));
        }
        n
    }

    /// The label `oac2 plot` groups by: the algorithm, with the grid point when there is one.
    pub fn label(&self) -> String {
        let mut l = self.algo.clone();
        for (k, v) in &self.grid {
            l.push_str(&format!(" {k}={}", value_text(v)));
        }
        l
    }

    /// The `run.json` text that labels the run folder for `oac2 plot`.
    pub fn run_json(&self) -> String {
        serde_json::json!({"env": self.env, "algo": self.label(), "seed": self.seed}).to_string()
            + "\n"
    }
}

/// `s` with what a folder name cannot hold percent-encoded (`/` as `%2F`, `%` as `%25`,
/// control characters), so a grid value (an `xml_file` path, say) never names a folder outside
/// the sweep's, and distinct values keep distinct folders.
fn path_safe(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        if c == '/' || c == '\\' || c == '%' || c.is_control() {
            let mut buf = [0u8; 4];
            for b in c.encode_utf8(&mut buf).bytes() {
                out.push_str(&format!("%{b:02X}"));
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// A TOML value as it appears in a folder name (strings without quotes).
fn value_text(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

impl fmt::Display for Cell {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {}", self.index, self.name())
    }
}

/// The most cells one spec may have (envs × algos × grid points × seeds); a spec beyond it is
/// refused before anything is allocated.
pub const MAX_CELLS: usize = 100_000;

/// The configuration keys each cell gets from the sweep itself, refused in `[base]` and `[grid]`.
const SWEEP_KEYS: [&str; 4] = ["env", "algo", "seed", "total_steps"];

/// The spec key that sets sweep key `k` (`env` → `envs`, `total_steps` → itself).
fn spec_key_for(k: &str) -> String {
    if k == "total_steps" {
        k.to_string()
    } else {
        format!("{k}s")
    }
}

/// The first entry of `list` sharing a key with an earlier one, as the pair `(earlier, it)`;
/// one pass, so long lists cost no more than their length.
fn first_duplicate<T, K: std::hash::Hash + Eq>(
    list: &[T],
    keys: impl Fn(&T) -> Vec<K>,
) -> Option<(&T, &T)> {
    let mut seen = std::collections::HashMap::new();
    for b in list {
        for k in keys(b) {
            if let Some(a) = seen.insert(k, b) {
                return Some((a, b));
            }
        }
    }
    None
}

/// What makes two grid values one cell: the number (`1` and `1.0`, `0.0` and `-0.0` alike;
/// integral floats as integers) and the text in the folder name (`"1"` and `1` alike).
fn grid_value_keys(v: &toml::Value) -> Vec<(bool, String)> {
    let number = match v {
        toml::Value::Integer(i) => Some(i.to_string()),
        toml::Value::Float(f) if *f as i64 as f64 == *f && f.abs() < i64::MAX as f64 => {
            Some((*f as i64).to_string())
        }
        toml::Value::Float(f) => Some(format!("{:x}", f.to_bits())),
        _ => None,
    };
    let mut keys = vec![(false, value_text(v))];
    keys.extend(number.map(|n| (true, n)));
    keys
}

const TOP_KEYS: &[&str] = &[
    "envs",
    "algos",
    "seeds",
    "total_steps",
    "base",
    "grid",
    "slurm",
];

impl Spec {
    /// Parses and validates a spec; `origin` names it in errors. Every cell's configuration is
    /// built and checked here (unknown keys, bad values), but not the tasks (see
    /// [`Spec::check_envs`]).
    pub fn parse(text: &str, origin: &Path) -> Result<Spec, SweepError> {
        let err = |message: String| SweepError::Spec {
            path: origin.to_path_buf(),
            message,
        };
        let table: toml::Table = text
            .parse()
            .map_err(|e| err(format!("invalid TOML: {e}")))?;
        if let Some(k) = table.keys().find(|k| !TOP_KEYS.contains(&k.as_str())) {
            return Err(err(format!(
                "unknown key `{k}`; expected one of {}",
                TOP_KEYS.join(", ")
            )));
        }
        let strings = |key: &str| -> Result<Vec<String>, SweepError> {
            let v = table
                .get(key)
                .ok_or_else(|| err(format!("missing `{key}` (a list of names)")))?;
            let list = v
                .as_array()
                .filter(|a| !a.is_empty())
                .ok_or_else(|| err(format!("`{key}` = {v}: expected a non-empty list of names")))?;
            list.iter()
                .map(|x| {
                    x.as_str()
                        .map(str::to_string)
                        .ok_or_else(|| err(format!("`{key}`: {x} is not a name (a string)")))
                })
                .collect()
        };
        let envs = strings("envs")?;
        let algos = strings("algos")?;
        for (key, list) in [("envs", &envs), ("algos", &algos)] {
            if let Some((_, d)) = first_duplicate(list, |x| vec![x.clone()]) {
                return Err(err(format!(
                    "`{key}` lists `{d}` twice; expected each once (a cell per entry)"
                )));
            }
        }
        for a in &algos {
            if crate::agent::explore::Algo::from_name(a).is_none() {
                return Err(err(format!(
                    "`algos`: unknown algorithm `{a}`; expected one of sac, oac, oac2, oac2-trust-region"
                )));
            }
        }
        let seeds = match table.get("seeds") {
            Some(toml::Value::Integer(n)) if *n > MAX_CELLS as i64 => {
                return Err(err(format!(
                    "`seeds` = {n}: expected at most {MAX_CELLS} seeds (a sweep has at most \
                     {MAX_CELLS} cells)"
                )));
            }
            Some(toml::Value::Integer(n)) if *n > 0 => (0..*n as u64).collect(),
            Some(toml::Value::Array(a)) if !a.is_empty() => a
                .iter()
                .map(|x| {
                    x.as_integer()
                        .and_then(|i| u64::try_from(i).ok())
                        .ok_or_else(|| err(format!("`seeds`: {x} is not a non-negative integer")))
                })
                .collect::<Result<Vec<_>, _>>()?,
            Some(v) => {
                return Err(err(format!(
                    "`seeds` = {v}: expected a count (e.g. 25) or a non-empty list of seeds"
                )));
            }
            None => return Err(err("missing `seeds` (a count or a list)".into())),
        };
        let mut sorted = seeds.clone();
        sorted.sort_unstable();
        sorted.dedup();
        if sorted.len() != seeds.len() {
            return Err(err(format!("`seeds` = {seeds:?} lists a seed twice")));
        }
        let total_steps = match table.get("total_steps") {
            Some(toml::Value::Integer(n)) if *n > 0 => *n as u64,
            Some(v) => {
                return Err(err(format!(
                    "`total_steps` = {v}: expected a positive integer"
                )));
            }
            None => return Err(err("missing `total_steps`".into())),
        };
        let base = match table.get("base") {
            None => toml::Table::new(),
            Some(toml::Value::Table(t)) => t.clone(),
            Some(v) => return Err(err(format!("`base` = {v}: expected a table"))),
        };
        for k in SWEEP_KEYS {
            if base.contains_key(k) {
                return Err(err(format!(
                    "`base.{k}` is set by the sweep itself (use the top-level `{}`)",
                    spec_key_for(k)
                )));
            }
        }
        let grid = match table.get("grid") {
            None => Vec::new(),
            Some(toml::Value::Table(t)) => t
                .iter()
                .map(|(k, v)| match v.as_array() {
                    Some(a) if !a.is_empty() => Ok((k.clone(), a.clone())),
                    _ => Err(err(format!(
                        "`grid.\"{k}\"` = {v}: expected a non-empty list of values"
                    ))),
                })
                .collect::<Result<Vec<_>, _>>()?,
            Some(v) => return Err(err(format!("`grid` = {v}: expected a table"))),
        };
        for (k, values) in &grid {
            if SWEEP_KEYS.contains(&k.as_str()) {
                return Err(err(format!(
                    "`grid.\"{k}\"` is set by the sweep itself (use the top-level `{}`)",
                    spec_key_for(k)
                )));
            }
            if let Some((a, b)) = first_duplicate(values, grid_value_keys) {
                let what = if a.to_string() == b.to_string() {
                    format!("{a} twice")
                } else {
                    format!("{a} and {b}, the same value twice")
                };
                return Err(err(format!(
                    "`grid.\"{k}\"` lists {what}; expected each value once (a cell per value)"
                )));
            }
        }
        let points = grid
            .iter()
            .try_fold(1usize, |n, (_, v)| n.checked_mul(v.len()));
        let cells = [envs.len(), algos.len(), seeds.len()]
            .into_iter()
            .try_fold(points.unwrap_or(usize::MAX), |n, k| n.checked_mul(k));
        if cells.is_none_or(|n| n > MAX_CELLS) {
            let points = points.map_or("too many".to_string(), |p| p.to_string());
            return Err(err(format!(
                "{} envs × {} algos × {points} grid points × {} seeds: expected at most \
                 {MAX_CELLS} cells",
                envs.len(),
                algos.len(),
                seeds.len(),
            )));
        }
        let slurm = match table.get("slurm") {
            None => SlurmSpec::default(),
            Some(v) => v
                .clone()
                .try_into()
                .map_err(|e| err(format!("`slurm`: {e}")))?,
        };
        if slurm.cpus_per_task == Some(0) {
            return Err(err("`slurm.cpus_per_task` = 0: expected at least 1".into()));
        }
        slurm::check(&slurm).map_err(err)?;
        let spec = Spec {
            envs,
            algos,
            seeds,
            total_steps,
            base,
            grid,
            slurm,
        };
        spec.cells(origin)?;
        Ok(spec)
    }

    /// Reads and parses the spec file at `path`.
    pub fn load(path: &Path) -> Result<Spec, SweepError> {
        let text = crate::files::read_text(path).map_err(io_err(path))?;
        Spec::parse(&text, path)
    }

    /// Every cell with its validated configuration, in order.
    pub fn cells(&self, origin: &Path) -> Result<Vec<Cell>, SweepError> {
        let mut points: Vec<Vec<(String, toml::Value)>> = vec![Vec::new()];
        for (key, values) in &self.grid {
            points = points
                .into_iter()
                .flat_map(|p| {
                    values.iter().map(move |v| {
                        let mut q = p.clone();
                        q.push((key.clone(), v.clone()));
                        q
                    })
                })
                .collect();
        }
        let mut cells = Vec::new();
        for env in &self.envs {
            for algo in &self.algos {
                for point in &points {
                    for &seed in &self.seeds {
                        let mut cell = Cell {
                            index: cells.len(),
                            env: env.clone(),
                            algo: algo.clone(),
                            seed,
                            grid: point.clone(),
                            config: TrainConfig::default(),
                        };
                        cell.config = self.cell_config(&cell, origin)?;
                        cells.push(cell);
                    }
                }
            }
        }
        Ok(cells)
    }

    /// `[base]` with the cell's env, algo, seed, total steps and grid values, as a TrainConfig.
    fn cell_config(&self, cell: &Cell, origin: &Path) -> Result<TrainConfig, SweepError> {
        let spec_err = |message: String| SweepError::Spec {
            path: origin.to_path_buf(),
            message,
        };
        let mut t = self.base.clone();
        t.insert("env".into(), cell.env.clone().into());
        t.insert("algo".into(), cell.algo.clone().into());
        t.insert("seed".into(), toml::Value::Integer(cell.seed as i64));
        t.insert(
            "total_steps".into(),
            toml::Value::Integer(self.total_steps as i64),
        );
        for (key, value) in &cell.grid {
            let parts: Vec<&str> = key.split('.').collect();
            let mut at = &mut t;
            for p in &parts[..parts.len() - 1] {
                let entry = at
                    .entry(p.to_string())
                    .or_insert_with(|| toml::Value::Table(toml::Table::new()));
                at = entry.as_table_mut().ok_or_else(|| {
                    spec_err(format!(
                        "`grid.\"{key}\"`: `{p}` is not a table of the configuration"
                    ))
                })?;
            }
            at.insert(parts[parts.len() - 1].to_string(), value.clone());
        }
        let text = toml::to_string(&t).map_err(|e| spec_err(e.to_string()))?;
        TrainConfig::from_toml(&text, origin).map_err(|source| SweepError::Cell {
            path: origin.to_path_buf(),
            name: cell.name(),
            source: Box::new(source),
        })
    }

    /// Builds one instance of every task the spec names (unknown tasks or options are errors).
    pub fn check_envs(&self, cells: &[Cell], origin: &Path) -> Result<(), SweepError> {
        let mut seen = std::collections::BTreeSet::new();
        for c in cells {
            let key = (c.config.env.clone(), c.config.env_options.clone());
            if seen.insert(key) {
                c.config.check_env().map_err(|source| SweepError::Cell {
                    path: origin.to_path_buf(),
                    name: c.name(),
                    source: Box::new(source),
                })?;
            }
        }
        Ok(())
    }
}

/// The sweep folder's spec file.
pub const SPEC_FILE: &str = "sweep.toml";

/// `paths` with every sweep folder (one holding `sweep.toml`) replaced by its run folders (its
/// subfolders with a `metrics.csv`, by name), so `oac2 plot DIR` plots a whole sweep.
pub fn expand_sweep_dirs(paths: &[PathBuf]) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for p in paths {
        if !p.join(SPEC_FILE).is_file() {
            out.push(p.clone());
            continue;
        }
        let mut runs: Vec<PathBuf> = std::fs::read_dir(p)
            .map(|d| {
                d.filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|r| r.join("metrics.csv").is_file())
                    .collect()
            })
            .unwrap_or_default();
        runs.sort();
        out.extend(runs);
    }
    out
}

/// Reads `DIR/sweep.toml` and its cells.
pub fn open(dir: &Path) -> Result<(Spec, Vec<Cell>), SweepError> {
    let path = dir.join(SPEC_FILE);
    if !path.is_file() {
        return Err(SweepError::NotASweep {
            dir: dir.to_path_buf(),
        });
    }
    let spec = Spec::load(&path)?;
    let cells = spec.cells(&path)?;
    Ok((spec, cells))
}

/// Whether `dir` holds the files of a plain training run.
fn holds_a_run(dir: &Path) -> bool {
    ["config.toml", "metrics.csv"]
        .iter()
        .any(|f| dir.join(f).exists())
}

/// Creates `dir` (if needed) holding `spec_text` as `sweep.toml`: refused when `dir` already
/// holds a different spec or a plain run, unless `force`.
pub fn create(
    dir: &Path,
    spec_path: &Path,
    spec_text: &str,
    force: bool,
) -> Result<(), SweepError> {
    let path = dir.join(SPEC_FILE);
    match std::fs::read_to_string(&path) {
        Ok(old) if old == spec_text => return Ok(()),
        Ok(_) if !force => {
            return Err(SweepError::DifferentSweep {
                dir: dir.to_path_buf(),
                spec: spec_path.to_path_buf(),
            });
        }
        Ok(_) => {}
        // A plain run's folder (`oac2 train --out DIR`) is not a sweep's to take: its files
        // would mix with the cells' folders and `oac2 plot DIR` would draw both.
        Err(e) if e.kind() == std::io::ErrorKind::NotFound && !force && holds_a_run(dir) => {
            return Err(SweepError::RunFolder {
                dir: dir.to_path_buf(),
            });
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(io_err(&path)(e)),
    }
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let tmp = dir.join(".sweep.toml.tmp");
    std::fs::write(&tmp, spec_text).map_err(io_err(&tmp))?;
    std::fs::rename(&tmp, &path).map_err(io_err(&path))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Spec, SweepError> {
        Spec::parse(text, Path::new("spec.toml"))
    }

    #[test]
    fn cells_are_the_product_with_seeds_innermost() {
        let spec = parse(
            r#"
            envs = ["Pendulum-v1", "Hopper-v5"]
            algos = ["sac", "oac"]
            seeds = 2
            total_steps = 5000
            [base]
            warmup = 500
            [base.sac]
            batch_size = 64
            [grid]
            "sac.beta_lb" = [-1.0, -2.5]
            "#,
        )
        .unwrap();
        let cells = spec.cells(Path::new("spec.toml")).unwrap();
        assert_eq!(cells.len(), 2 * 2 * 2 * 2);
        let names: Vec<String> = cells.iter().take(5).map(Cell::name).collect();
        assert_eq!(
            names,
            [
                "Pendulum-v1_sac_s0_sac.beta_lb=-1.0",
                "Pendulum-v1_sac_s1_sac.beta_lb=-1.0",
                "Pendulum-v1_sac_s0_sac.beta_lb=-2.5",
                "Pendulum-v1_sac_s1_sac.beta_lb=-2.5",
                "Pendulum-v1_oac_s0_sac.beta_lb=-1.0",
            ]
        );
        let c = &cells[3];
        assert_eq!((c.index, c.seed, c.config.seed), (3, 1, 1));
        assert_eq!(c.config.sac.beta_lb, -2.5);
        assert_eq!(c.config.sac.batch_size, 64);
        assert_eq!((c.config.warmup, c.config.total_steps), (500, 5000));
        assert_eq!(c.label(), "sac sac.beta_lb=-2.5");
        assert!(c.run_json().contains(r#""algo":"sac sac.beta_lb=-2.5""#));
        assert_eq!(cells[8].env, "Hopper-v5");
    }

    #[test]
    fn grid_strings_never_name_a_folder_outside_the_sweep() {
        let spec = parse(
            "envs = [\"Hopper-v5\"]\nalgos = [\"sac\"]\nseeds = 1\ntotal_steps = 20000\n\
             [grid]\n\"env_options.xml_file\" = [\"../../etc/x.xml\", \"a/b.xml\", \"a%2Fb.xml\"]\n",
        )
        .unwrap();
        let names: Vec<String> = spec
            .cells(Path::new("s"))
            .unwrap()
            .iter()
            .map(Cell::name)
            .collect();
        assert_eq!(
            names,
            [
                "Hopper-v5_sac_s0_env_options.xml_file=..%2F..%2Fetc%2Fx.xml",
                "Hopper-v5_sac_s0_env_options.xml_file=a%2Fb.xml",
                "Hopper-v5_sac_s0_env_options.xml_file=a%252Fb.xml",
            ]
        );
        for n in &names {
            assert_eq!(Path::new(n).components().count(), 1, "{n}");
        }
    }

    #[test]
    fn a_sweep_without_grid_names_cells_like_plain_runs() {
        let spec = parse(
            "envs = [\"Pendulum-v1\"]\nalgos = [\"oac2\"]\nseeds = [3, 7]\ntotal_steps = 20000\n",
        )
        .unwrap();
        let cells = spec.cells(Path::new("s")).unwrap();
        let names: Vec<String> = cells.iter().map(Cell::name).collect();
        assert_eq!(names, ["Pendulum-v1_oac2_s3", "Pendulum-v1_oac2_s7"]);
        assert_eq!(cells[1].label(), "oac2");
    }

    #[test]
    fn spec_errors_name_the_key_and_value() {
        let ok = "envs = [\"Pendulum-v1\"]\nalgos = [\"sac\"]\nseeds = 1\ntotal_steps = 20000\n";
        let cases: &[(&str, &str)] = &[
            ("typo = 1\n", "unknown key `typo`"),
            ("[base]\nwarmpu = 5\n", "warmpu"),
            ("[base.sac]\nbatch_size = 0\n", "batch_size"),
            ("[grid]\n\"sac.nope\" = [1]\n", "nope"),
            ("[grid]\n\"sac.beta_lb\" = []\n", "non-empty list"),
            ("[grid]\n\"seed.x\" = [1]\n", "`seed` is not a table"),
            ("[slurm]\npartiton = \"x\"\n", "partiton"),
            ("[base]\nseed = 4\n", "`base.seed` is set by the sweep"),
        ];
        for (extra, want) in cases {
            let e = parse(&format!("{ok}{extra}")).unwrap_err().to_string();
            assert!(e.contains(want), "{extra:?}: {e}");
        }
        let algo =
            parse("envs = [\"Pendulum-v1\"]\nalgos = [\"ppo\"]\nseeds = 1\ntotal_steps = 20000\n");
        assert!(
            algo.unwrap_err()
                .to_string()
                .contains("unknown algorithm `ppo`")
        );
        let seeds = parse(
            "envs = [\"Pendulum-v1\"]\nalgos = [\"sac\"]\nseeds = [1, 1]\ntotal_steps = 20000\n",
        );
        assert!(seeds.unwrap_err().to_string().contains("twice"));
        let missing = parse("envs = [\"Pendulum-v1\"]\nalgos = [\"sac\"]\nseeds = 1\n");
        assert!(
            missing
                .unwrap_err()
                .to_string()
                .contains("missing `total_steps`")
        );
    }

    #[test]
    fn a_plain_run_folder_takes_a_sweep_only_when_forced() {
        let d = std::env::temp_dir().join(format!("oac2-sweep-run-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("metrics.csv"), "x\n").unwrap();
        let e = create(&d, Path::new("s.toml"), "A", false).unwrap_err();
        assert!(matches!(e, SweepError::RunFolder { .. }), "{e}");
        assert!(!d.join(SPEC_FILE).exists());
        create(&d, Path::new("s.toml"), "A", true).unwrap();
        assert_eq!(std::fs::read_to_string(d.join(SPEC_FILE)).unwrap(), "A");
        assert_eq!(
            std::fs::read_to_string(d.join("metrics.csv")).unwrap(),
            "x\n"
        );
        // Once it holds the sweep's spec, running it again needs no force.
        create(&d, Path::new("s.toml"), "A", false).unwrap();
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn create_refuses_a_different_spec_unless_forced() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().join("sw");
        create(&d, Path::new("a.toml"), "A", false).unwrap();
        create(&d, Path::new("a.toml"), "A", false).unwrap();
        let e = create(&d, Path::new("b.toml"), "B", false).unwrap_err();
        assert!(matches!(e, SweepError::DifferentSweep { .. }), "{e}");
        create(&d, Path::new("b.toml"), "B", true).unwrap();
        assert_eq!(std::fs::read_to_string(d.join(SPEC_FILE)).unwrap(), "B");
    }
}
