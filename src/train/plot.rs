//! Learning curves from run folders, like the OAC paper's Figure 5, and the concave-fraction
//! table, like its Table 1.
//!
//! Each run folder holds `metrics.csv` (one row per epoch; the columns used are `env_steps`,
//! `eval_return_mean` and, when present, `concave_fraction`; others are ignored). Which
//! environment, algorithm and seed a run belongs to is read from the first of these that the
//! folder has:
//! 1. `run.json`, `{"env": "Hopper-v5", "algo": "oac2", "seed": 0}` (`seed` optional): a label
//!    written by hand, which overrides what the run recorded;
//! 2. `summary.json`, written by `oac2 train` at the end of a run (keys `env`, `algo`, `seed`);
//! 3. `config.toml`, the run's resolved configuration (top-level keys `env`, `algo`, `seed`),
//!    there from the start, so a run still in progress is labelled too;
//! 4. the folder name, `ENV_ALGO_sSEED` or `ENV_ALGO` (split at the last one or two
//!    underscores: `Hopper-v5_oac2_s3` → env `Hopper-v5`, algo `oac2`, seed 3).
//!
//! Runs are grouped by (env, algo). Each seed's curve is linearly interpolated onto a common
//! grid of environment steps spanning the range all seeds of the group cover (no
//! extrapolation: a group is cut to its shortest run), and the band is the mean ± one standard
//! deviation across seeds at each grid point (population std, `ddof = 0`, as `numpy.std`).
//! One panel per environment; the output format follows the extension (`.png` or `.svg`).
//! Text uses an embedded DejaVu Sans font, so no system fonts are needed.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;
use serde::Deserialize;
use thiserror::Error;

/// The largest image width and height (a 10000×10000 PNG is 300 MB of pixels while drawn).
pub const MAX_IMAGE_SIDE: u32 = 10_000;

/// How to draw the curves.
#[derive(Clone, Debug)]
pub struct PlotOptions {
    /// Image width in pixels (PNG) or user units (SVG).
    pub width: u32,
    /// Image height in pixels (PNG) or user units (SVG).
    pub height: u32,
    /// Number of points of the common environment-step grid per (env, algo) group.
    pub grid_points: usize,
    /// Optional overall title above the panels.
    pub title: Option<String>,
    /// What the line and the band of each (env, algo) group show.
    pub aggregate: Aggregate,
    /// Each run's evaluation returns are replaced by their trailing mean over this many
    /// evaluations ([`trailing_mean`]) before the seeds are aggregated; 1 draws them as they
    /// are. A 1M-step run has 990 evaluations that swing by thousands between neighbours.
    pub smooth: usize,
}

/// The widest smoothing window [`PlotOptions::smooth`] takes.
pub const MAX_SMOOTH: usize = 10_000;

impl Default for PlotOptions {
    fn default() -> Self {
        PlotOptions {
            width: 1200,
            height: 800,
            grid_points: 200,
            title: None,
            aggregate: Aggregate::MeanStd,
            smooth: 1,
        }
    }
}

/// How the seeds of a group are summarised at each point of its step grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Aggregate {
    /// Mean ± one population standard deviation (the paper's Figure 5).
    MeanStd,
    /// The interquartile mean over seeds with a percentile confidence interval from a
    /// stratified bootstrap over seeds (Agarwal et al. 2021; [`super::stats`]); the draws are
    /// the same at every grid point and come from the stream of `seed`.
    Iqm {
        /// Confidence level of the interval, in (0, 1) (e.g. 0.95).
        confidence: f64,
        /// Bootstrap resamples (100 to 1 000 000).
        resamples: usize,
        /// Seed of the resampling stream.
        seed: u64,
    },
}

impl Aggregate {
    /// IQM with a 95 % interval from 2 000 resamples (seed 0).
    pub const IQM_95: Aggregate = Aggregate::Iqm {
        confidence: 0.95,
        resamples: 2000,
        seed: 0,
    };

    /// A short description for legends and reports.
    pub fn describe(&self) -> String {
        match self {
            Aggregate::MeanStd => "mean ± std over seeds".into(),
            Aggregate::Iqm {
                confidence,
                resamples,
                ..
            } => format!(
                "IQM over seeds, {:.0} % stratified-bootstrap CI ({resamples} resamples)",
                100.0 * confidence
            ),
        }
    }
}

/// Errors from loading runs and plotting; every variant names the file or group concerned.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum PlotError {
    /// No run folder was given.
    #[error("no runs given to plot")]
    NoRuns,
    /// A run path does not exist or is not a folder.
    #[error("run folder {} does not exist (or is not a folder)", path.display())]
    RunNotFound {
        /// The path given.
        path: PathBuf,
    },
    /// The folder has no `metrics.csv`.
    #[error(
        "{}: no metrics.csv here; is it a run folder? (`oac2 train` writes it after the first epoch)",
        path.display()
    )]
    NoMetrics {
        /// The folder.
        path: PathBuf,
    },
    /// A file of the run cannot be read.
    #[error("could not read {}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// `metrics.csv` lacks a column the plot needs.
    #[error("{}: missing column `{column}` in the header line", path.display())]
    MissingColumn {
        /// The CSV file.
        path: PathBuf,
        /// The column it lacks.
        column: &'static str,
    },
    /// A row has another number of fields than the header.
    #[error("{}: line {line} has {found} fields, the header has {expected}", path.display())]
    RowLength {
        /// The CSV file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// Fields in the header.
        expected: usize,
        /// Fields in the row.
        found: usize,
    },
    /// A cell that must hold a number does not.
    #[error("{}: line {line}, column `{column}`: `{value}` is not a finite number", path.display())]
    BadNumber {
        /// The CSV file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// The column's name.
        column: String,
        /// The cell's text.
        value: String,
    },
    /// `metrics.csv` has a header but no rows yet.
    #[error("{}: no data rows yet (the run has not finished an epoch)", path.display())]
    NoRows {
        /// The CSV file.
        path: PathBuf,
    },
    /// `env_steps` does not increase from one row to the next.
    #[error(
        "{}: line {line}: env_steps {value} does not increase (previous {previous})",
        path.display()
    )]
    StepsNotIncreasing {
        /// The CSV file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// `env_steps` of the row before.
        previous: f64,
        /// `env_steps` of this row.
        value: f64,
    },
    /// The run's `run.json` is not valid JSON of the expected shape.
    #[error("{}: invalid run.json", path.display())]
    RunJson {
        /// The file.
        path: PathBuf,
        /// The parser's error.
        #[source]
        source: serde_json::Error,
    },
    /// The run's `summary.json` is not valid JSON of the expected shape.
    #[error("{}: invalid summary.json", path.display())]
    SummaryJson {
        /// The file.
        path: PathBuf,
        /// The parser's error.
        #[source]
        source: serde_json::Error,
    },
    /// The run's `config.toml` is not valid TOML.
    #[error("{}: invalid TOML", path.display())]
    ConfigToml {
        /// The file.
        path: PathBuf,
        /// The parser's error.
        #[source]
        source: toml::de::Error,
    },
    /// Neither `run.json`, `summary.json`, `config.toml` nor the folder name names the run's environment and algorithm.
    #[error(
        "{}: no run.json, summary.json or config.toml naming env and algo, and the folder name \
         is not `ENV_ALGO` or `ENV_ALGO_sSEED`",
        path.display()
    )]
    UnknownRunName {
        /// The run folder.
        path: PathBuf,
    },
    /// The seeds of a group cover no common range of environment steps, so no curve exists.
    #[error("runs of {env} / {algo} share no range of environment steps ({lo} > {hi})")]
    NoCommonSteps {
        /// The group's environment.
        env: String,
        /// The group's algorithm.
        algo: String,
        /// Largest first step over the seeds.
        lo: f64,
        /// Smallest last step over the seeds.
        hi: f64,
    },
    /// Fewer than two points were asked for on the step grid.
    #[error("grid_points is {value}, need at least 2")]
    GridTooSmall {
        /// The number given.
        value: usize,
    },
    /// The IQM interval's confidence or resample count is out of range.
    #[error(
        "confidence level {confidence} must lie strictly between 0 and 1, and resamples \
         {resamples} between 100 and 1000000"
    )]
    BadInterval {
        /// The confidence level given.
        confidence: f64,
        /// The number of resamples given.
        resamples: usize,
    },
    /// A smoothing window of 0 or above [`MAX_SMOOTH`] evaluations.
    #[error("smoothing over {value} evaluations: expected 1 (no smoothing) to {MAX_SMOOTH}")]
    BadSmooth {
        /// The window given.
        value: usize,
    },
    /// The image is smaller than 200×150.
    #[error("image size {width}×{height} is too small (need at least 200×150)")]
    ImageTooSmall {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
    /// The image is larger than [`MAX_IMAGE_SIDE`] on a side.
    #[error(
        "image size {width}×{height} is too large (at most {max}×{max})",
        max = MAX_IMAGE_SIDE
    )]
    ImageTooLarge {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
    /// The output file's extension is neither `.png` nor `.svg`.
    #[error("{}: unsupported output format `{extension}` (use .png or .svg)", path.display())]
    UnsupportedFormat {
        /// The output path.
        path: PathBuf,
        /// Its extension.
        extension: String,
    },
    /// The output file's folder does not exist.
    #[error("{}: the output folder does not exist", path.display())]
    NoOutputFolder {
        /// The output path.
        path: PathBuf,
    },
    /// A file cannot be written (`oac2 report --update`).
    #[error("could not write {}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// The drawing backend failed.
    #[error("{}: drawing failed: {message}", path.display())]
    Draw {
        /// The output path.
        path: PathBuf,
        /// The drawing backend's message.
        message: String,
    },
}

/// Where a run's env/algo/seed came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MetaSource {
    /// A hand-written `run.json` (`{"env": …, "algo": …, "seed": …}`).
    RunJson,
    /// The run's `summary.json`.
    SummaryJson,
    /// The run's `config.toml`.
    ConfigToml,
    /// The folder name, `ENV_ALGO` or `ENV_ALGO_sSEED`.
    FolderName,
}

/// Which experiment a run belongs to.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunMeta {
    /// The environment id, e.g. `Hopper-v5`.
    pub env: String,
    /// The algorithm's name, e.g. `oac2`.
    pub algo: String,
    /// The seed, when the source names one.
    pub seed: Option<u64>,
    /// Where these came from.
    pub source: MetaSource,
}

/// One run's metrics, as read from its folder.
#[derive(Clone, Debug)]
pub struct RunData {
    /// The run folder.
    pub dir: PathBuf,
    /// Its environment, algorithm and seed.
    pub meta: RunMeta,
    /// Strictly increasing.
    pub env_steps: Vec<f64>,
    /// Mean evaluation return at each row, same length as `env_steps`.
    pub eval_return_mean: Vec<f64>,
    /// Per-row concave fraction, when the column exists (empty cells skipped).
    pub concave_fraction: Option<Vec<f64>>,
    /// Whether `metrics.csv` ended in a line without its newline, which was left out (a run
    /// still writing it, or one killed mid-write: `files::whole_lines`).
    pub unfinished_line: bool,
}

/// The summary of one (env, algo) group on its common step grid.
#[derive(Clone, Debug)]
pub struct Curve {
    /// The group's environment.
    pub env: String,
    /// The group's algorithm.
    pub algo: String,
    /// Number of seeds (runs) in the group.
    pub seeds: usize,
    /// The common step grid (the range every seed covers).
    pub steps: Vec<f64>,
    /// Mean and population std over seeds (whatever the aggregate drawn).
    pub mean: Vec<f64>,
    /// Population std over seeds at each grid point.
    pub std: Vec<f64>,
    /// The drawn line and band: mean and mean ± std, or IQM and its confidence interval.
    pub center: Vec<f64>,
    /// Lower edge of the band.
    pub lower: Vec<f64>,
    /// Upper edge of the band.
    pub upper: Vec<f64>,
}

/// One line of the concave-fraction table.
#[derive(Clone, Debug)]
pub struct ConcaveRow {
    /// The group's environment.
    pub env: String,
    /// The group's algorithm.
    pub algo: String,
    /// Runs that have the column.
    pub runs: usize,
    /// Mean over runs of each run's mean concave fraction.
    pub mean: f64,
    /// Population std over runs of the per-run means.
    pub std: f64,
}

/// What [`plot_runs`] drew.
#[derive(Clone, Debug)]
pub struct PlotReport {
    /// The image written.
    pub out: PathBuf,
    /// By environment, then SAC, OAC, OAC2, then other algorithms by name.
    pub curves: Vec<Curve>,
    /// In the order of `curves`.
    pub concave: Vec<ConcaveRow>,
    /// The concave table as aligned text (empty when no run has the column).
    pub concave_table: String,
    /// The `metrics.csv` files whose unfinished last line was left out.
    pub unfinished: Vec<PathBuf>,
}

/// The keys read from `run.json` and `summary.json` (others are ignored).
#[derive(Deserialize)]
struct RunJson {
    env: String,
    algo: String,
    #[serde(default)]
    seed: Option<u64>,
}

/// Loads every run, groups them, draws the curves to `out` (`.png` or `.svg`), and computes
/// the concave-fraction table.
pub fn plot_runs(
    runs: &[PathBuf],
    out: &Path,
    opts: &PlotOptions,
) -> Result<PlotReport, PlotError> {
    if runs.is_empty() {
        return Err(PlotError::NoRuns);
    }
    if opts.width < 200 || opts.height < 150 {
        return Err(PlotError::ImageTooSmall {
            width: opts.width,
            height: opts.height,
        });
    }
    if opts.width > MAX_IMAGE_SIDE || opts.height > MAX_IMAGE_SIDE {
        return Err(PlotError::ImageTooLarge {
            width: opts.width,
            height: opts.height,
        });
    }
    if !(1..=MAX_SMOOTH).contains(&opts.smooth) {
        return Err(PlotError::BadSmooth { value: opts.smooth });
    }
    let format = OutputFormat::of(out)?;
    if let Some(parent) = out.parent()
        && !parent.as_os_str().is_empty()
        && !parent.is_dir()
    {
        return Err(PlotError::NoOutputFolder {
            path: out.to_path_buf(),
        });
    }
    let data = distinct(runs)
        .iter()
        .map(|r| load_run(r))
        .collect::<Result<Vec<_>, _>>()?;
    let smoothed: Vec<RunData> = data
        .iter()
        .map(|r| RunData {
            eval_return_mean: trailing_mean(&r.eval_return_mean, opts.smooth),
            ..r.clone()
        })
        .collect();
    let mut curves = aggregate_with(&smoothed, opts.grid_points, opts.aggregate)?;
    let mut concave = concave_table(&data);
    // Report in the paper's order per environment: SAC, OAC, OAC2, then others by name.
    curves.sort_by(|a, b| {
        (&a.env, algo_rank(&a.algo), &a.algo).cmp(&(&b.env, algo_rank(&b.algo), &b.algo))
    });
    concave.sort_by(|a, b| {
        (&a.env, algo_rank(&a.algo), &a.algo).cmp(&(&b.env, algo_rank(&b.algo), &b.algo))
    });
    draw(&curves, out, format, opts)?;
    Ok(PlotReport {
        out: out.to_path_buf(),
        curves,
        concave_table: format_concave_table(&concave),
        concave,
        unfinished: data
            .iter()
            .filter(|r| r.unfinished_line)
            .map(|r| r.dir.join("metrics.csv"))
            .collect(),
    })
}

/// `runs` with each folder once (a folder given twice, under any spelling of its path, is one
/// seed, not two); folders that cannot be resolved are kept for [`load_run`] to report.
/// `oac2 plot` and `oac2 report` both count runs through it.
pub fn distinct(runs: &[PathBuf]) -> Vec<PathBuf> {
    let mut seen = std::collections::HashSet::new();
    runs.iter()
        .filter(|r| seen.insert(fs::canonicalize(r).unwrap_or_else(|_| r.to_path_buf())))
        .cloned()
        .collect()
}

/// Reads `dir/metrics.csv` and the run's identity (see the module docs).
pub fn load_run(dir: &Path) -> Result<RunData, PlotError> {
    if !dir.is_dir() {
        return Err(PlotError::RunNotFound {
            path: dir.to_path_buf(),
        });
    }
    let meta = run_meta(dir)?;
    let path = dir.join("metrics.csv");
    let text = match fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(PlotError::NoMetrics {
                path: dir.to_path_buf(),
            });
        }
        Err(source) => return Err(PlotError::Io { path, source }),
    };
    let (env_steps, eval_return_mean, concave_fraction, unfinished_line) =
        parse_metrics(&text, &path)?;
    Ok(RunData {
        dir: dir.to_path_buf(),
        meta,
        env_steps,
        eval_return_mean,
        concave_fraction,
        unfinished_line,
    })
}

/// `Some(text)` of `dir/name`, `None` if the file does not exist.
fn read_optional(dir: &Path, name: &str) -> Result<Option<(PathBuf, String)>, PlotError> {
    let path = dir.join(name);
    match fs::read_to_string(&path) {
        Ok(text) => Ok(Some((path, text))),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(source) => Err(PlotError::Io { path, source }),
    }
}

/// Which env, algorithm and seed the run folder `dir` belongs to (see the module docs).
pub fn run_meta(dir: &Path) -> Result<RunMeta, PlotError> {
    let from_json = |j: RunJson, source| RunMeta {
        env: j.env,
        algo: j.algo,
        seed: j.seed,
        source,
    };
    if let Some((path, text)) = read_optional(dir, "run.json")? {
        let j =
            serde_json::from_str(&text).map_err(|source| PlotError::RunJson { path, source })?;
        return Ok(from_json(j, MetaSource::RunJson));
    }
    if let Some((path, text)) = read_optional(dir, "summary.json")? {
        let j = serde_json::from_str(&text)
            .map_err(|source| PlotError::SummaryJson { path, source })?;
        return Ok(from_json(j, MetaSource::SummaryJson));
    }
    if let Some((path, text)) = read_optional(dir, "config.toml")? {
        let table: toml::Table = text
            .parse()
            .map_err(|source| PlotError::ConfigToml { path, source })?;
        let string = |key| table.get(key).and_then(|v| v.as_str()).map(str::to_string);
        if let (Some(env), Some(algo)) = (string("env"), string("algo")) {
            let seed = table
                .get("seed")
                .and_then(|v| v.as_integer())
                .and_then(|s| u64::try_from(s).ok());
            return Ok(RunMeta {
                env,
                algo,
                seed,
                source: MetaSource::ConfigToml,
            });
        }
    }
    let unknown = || PlotError::UnknownRunName {
        path: dir.to_path_buf(),
    };
    // `canonicalize` would resolve `.`; use the last normal component as given.
    let name = dir
        .components()
        .filter_map(|c| match c {
            std::path::Component::Normal(s) => s.to_str(),
            _ => None,
        })
        .next_back()
        .ok_or_else(unknown)?;
    parse_run_name(name).ok_or_else(unknown)
}

/// `ENV_ALGO_sSEED` or `ENV_ALGO` → meta; `None` if the name has neither shape.
pub fn parse_run_name(name: &str) -> Option<RunMeta> {
    let (rest, last) = name.rsplit_once('_')?;
    let seed = last
        .strip_prefix('s')
        .filter(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()))
        .and_then(|d| d.parse::<u64>().ok());
    let (env, algo) = match seed {
        Some(_) => rest.rsplit_once('_')?,
        None => (rest, last),
    };
    if env.is_empty() || algo.is_empty() {
        return None;
    }
    Some(RunMeta {
        env: env.to_string(),
        algo: algo.to_string(),
        seed,
        source: MetaSource::FolderName,
    })
}

/// Steps, returns, concave fractions, and whether an unfinished last line was left out.
type Parsed = (Vec<f64>, Vec<f64>, Option<Vec<f64>>, bool);

fn parse_metrics(text: &str, path: &Path) -> Result<Parsed, PlotError> {
    let (lines, cut) = crate::files::whole_lines(text);
    let mut lines = lines.into_iter().filter(|(_, l)| !l.trim().is_empty());
    let header: Vec<&str> = match lines.next() {
        Some((_, h)) => h.split(',').map(str::trim).collect(),
        // An empty file: a run that was started and stopped before its first epoch.
        None => {
            return Err(PlotError::NoRows {
                path: path.to_path_buf(),
            });
        }
    };
    let col = |name: &'static str| header.iter().position(|h| *h == name);
    let missing = |column| PlotError::MissingColumn {
        path: path.to_path_buf(),
        column,
    };
    let i_steps = col("env_steps").ok_or_else(|| missing("env_steps"))?;
    let i_ret = col("eval_return_mean").ok_or_else(|| missing("eval_return_mean"))?;
    let i_concave = col("concave_fraction");
    let mut steps = Vec::new();
    let mut ret = Vec::new();
    let mut concave = i_concave.map(|_| Vec::new());
    for (line_no, line) in lines {
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() != header.len() {
            return Err(PlotError::RowLength {
                path: path.to_path_buf(),
                line: line_no,
                expected: header.len(),
                found: fields.len(),
            });
        }
        let number = |idx: usize| -> Result<f64, PlotError> {
            fields[idx]
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| PlotError::BadNumber {
                    path: path.to_path_buf(),
                    line: line_no,
                    column: header[idx].to_string(),
                    value: fields[idx].to_string(),
                })
        };
        let s = number(i_steps)?;
        if let Some(&previous) = steps.last()
            && s <= previous
        {
            return Err(PlotError::StepsNotIncreasing {
                path: path.to_path_buf(),
                line: line_no,
                previous,
                value: s,
            });
        }
        steps.push(s);
        ret.push(number(i_ret)?);
        if let (Some(ic), Some(c)) = (i_concave, concave.as_mut())
            && !fields[ic].is_empty()
        {
            c.push(number(ic)?);
        }
    }
    if steps.is_empty() {
        return Err(PlotError::NoRows {
            path: path.to_path_buf(),
        });
    }
    Ok((steps, ret, concave, cut))
}

/// Linear interpolation of the piecewise-linear curve through `(xs, ys)` (`xs` strictly
/// increasing) at each of `grid`, which must lie within `[xs[0], xs[last]]`; values outside
/// are clamped to the end values.
pub fn interpolate(xs: &[f64], ys: &[f64], grid: &[f64]) -> Vec<f64> {
    let mut out = Vec::with_capacity(grid.len());
    let mut j = 0;
    for &x in grid {
        if x <= xs[0] {
            out.push(ys[0]);
            continue;
        }
        while j + 1 < xs.len() && xs[j + 1] < x {
            j += 1;
        }
        if j + 1 >= xs.len() {
            out.push(ys[xs.len() - 1]);
            continue;
        }
        let t = (x - xs[j]) / (xs[j + 1] - xs[j]);
        out.push(ys[j] + t * (ys[j + 1] - ys[j]));
    }
    out
}

/// Mean and population standard deviation across rows (`series[k][i]`: seed `k`, point `i`),
/// summed in seed order.
pub fn mean_std(series: &[Vec<f64>]) -> (Vec<f64>, Vec<f64>) {
    let n = series.len() as f64;
    let len = series.first().map_or(0, Vec::len);
    let mut mean = vec![0.0; len];
    let mut std = vec![0.0; len];
    for i in 0..len {
        let m = series.iter().map(|s| s[i]).sum::<f64>() / n;
        let var = series.iter().map(|s| (s[i] - m).powi(2)).sum::<f64>() / n;
        mean[i] = m;
        std[i] = var.sqrt();
    }
    (mean, std)
}

/// Point `i` becomes the mean of `ys[i + 1 - n ..= i]` (fewer at the start, where the run has
/// fewer evaluations behind it): a trailing window, so a point never uses later evaluations.
/// Summed in index order; `n = 1` returns `ys`.
pub fn trailing_mean(ys: &[f64], n: usize) -> Vec<f64> {
    let n = n.max(1);
    (0..ys.len())
        .map(|i| {
            let window = &ys[(i + 1).saturating_sub(n)..=i];
            window.iter().sum::<f64>() / window.len() as f64
        })
        .collect()
}

/// Groups runs by (env, algo) (sorted by name) and computes each group's mean ± std band on a
/// grid of `grid_points` evenly spaced steps over the range every run of the group covers.
pub fn aggregate(runs: &[RunData], grid_points: usize) -> Result<Vec<Curve>, PlotError> {
    aggregate_with(runs, grid_points, Aggregate::MeanStd)
}

/// [`aggregate`] with the line and band of `how`.
pub fn aggregate_with(
    runs: &[RunData],
    grid_points: usize,
    how: Aggregate,
) -> Result<Vec<Curve>, PlotError> {
    if grid_points < 2 {
        return Err(PlotError::GridTooSmall { value: grid_points });
    }
    if let Aggregate::Iqm {
        confidence,
        resamples,
        ..
    } = how
        && !(confidence > 0.0 && confidence < 1.0 && (100..=1_000_000).contains(&resamples))
    {
        return Err(PlotError::BadInterval {
            confidence,
            resamples,
        });
    }
    let mut groups: BTreeMap<(String, String), Vec<&RunData>> = BTreeMap::new();
    for r in runs {
        groups
            .entry((r.meta.env.clone(), r.meta.algo.clone()))
            .or_default()
            .push(r);
    }
    let mut curves = Vec::new();
    for ((env, algo), members) in groups {
        let lo = members
            .iter()
            .map(|r| r.env_steps[0])
            .fold(f64::NEG_INFINITY, f64::max);
        let hi = members
            .iter()
            .map(|r| r.env_steps[r.env_steps.len() - 1])
            .fold(f64::INFINITY, f64::min);
        if lo > hi {
            return Err(PlotError::NoCommonSteps { env, algo, lo, hi });
        }
        let grid: Vec<f64> = if lo == hi {
            vec![lo]
        } else {
            (0..grid_points)
                .map(|i| lo + (hi - lo) * i as f64 / (grid_points - 1) as f64)
                .collect()
        };
        let series: Vec<Vec<f64>> = members
            .iter()
            .map(|r| interpolate(&r.env_steps, &r.eval_return_mean, &grid))
            .collect();
        let (mean, std) = mean_std(&series);
        let (center, lower, upper) = match how {
            Aggregate::MeanStd => (
                mean.clone(),
                mean.iter().zip(&std).map(|(m, s)| m - s).collect(),
                mean.iter().zip(&std).map(|(m, s)| m + s).collect(),
            ),
            Aggregate::Iqm {
                confidence,
                resamples,
                seed,
            } => iqm_band(&series, confidence, resamples, seed),
        };
        curves.push(Curve {
            env,
            algo,
            seeds: members.len(),
            steps: grid,
            mean,
            std,
            center,
            lower,
            upper,
        });
    }
    Ok(curves)
}

/// The IQM over seeds (`series[k][i]`: seed `k`, point `i`) at each point, and its bootstrap
/// interval: one stratum (this task's seeds), the same resamples at every point.
fn iqm_band(
    series: &[Vec<f64>],
    confidence: f64,
    resamples: usize,
    seed: u64,
) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let boot = super::stats::StratifiedBootstrap::new(&[series.len()], resamples, seed);
    let len = series.first().map_or(0, Vec::len);
    let (mut center, mut lower, mut upper) = (vec![0.0; len], vec![0.0; len], vec![0.0; len]);
    let mut column = vec![0.0; series.len()];
    for i in 0..len {
        for (c, s) in column.iter_mut().zip(series) {
            *c = s[i];
        }
        center[i] = super::stats::iqm(&column);
        let (lo, hi) = boot
            .interval(&[&column], super::stats::iqm, confidence)
            .expect("one stratum of the series' size");
        lower[i] = lo;
        upper[i] = hi;
    }
    (center, lower, upper)
}

/// Per (env, algo): the mean over runs of each run's mean `concave_fraction` (runs without
/// the column, or with no values in it, are left out).
pub fn concave_table(runs: &[RunData]) -> Vec<ConcaveRow> {
    let mut groups: BTreeMap<(String, String), Vec<f64>> = BTreeMap::new();
    for r in runs {
        if let Some(c) = &r.concave_fraction
            && !c.is_empty()
        {
            let run_mean = c.iter().sum::<f64>() / c.len() as f64;
            groups
                .entry((r.meta.env.clone(), r.meta.algo.clone()))
                .or_default()
                .push(run_mean);
        }
    }
    groups
        .into_iter()
        .map(|((env, algo), means)| {
            let (m, s) = mean_std(&means.iter().map(|&v| vec![v]).collect::<Vec<_>>());
            ConcaveRow {
                env,
                algo,
                runs: means.len(),
                mean: m[0],
                std: s[0],
            }
        })
        .collect()
}

/// The table as aligned text, fractions in percent.
pub fn format_concave_table(rows: &[ConcaveRow]) -> String {
    if rows.is_empty() {
        return String::new();
    }
    let env_w = rows.iter().map(|r| r.env.len()).max().unwrap_or(0).max(3);
    let algo_w = rows.iter().map(|r| r.algo.len()).max().unwrap_or(0).max(4);
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<env_w$}  {:<algo_w$}  {:>4}  concave fraction (mean ± std over runs)",
        "env", "algo", "runs"
    );
    for r in rows {
        let _ = writeln!(
            s,
            "{:<env_w$}  {:<algo_w$}  {:>4}  {:.2} % ± {:.2} %",
            r.env,
            r.algo,
            r.runs,
            100.0 * r.mean,
            100.0 * r.std
        );
    }
    s
}

#[derive(Clone, Copy)]
enum OutputFormat {
    Png,
    Svg,
}

impl OutputFormat {
    fn of(out: &Path) -> Result<Self, PlotError> {
        let ext = out
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("")
            .to_ascii_lowercase();
        match ext.as_str() {
            "png" => Ok(OutputFormat::Png),
            "svg" => Ok(OutputFormat::Svg),
            _ => Err(PlotError::UnsupportedFormat {
                path: out.to_path_buf(),
                extension: ext,
            }),
        }
    }
}

const FONT: &str = "sans-serif";

fn register_fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The embedded fonts are valid TrueType files; a failure would only mean no text.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
        let _ = plotters::style::register_font(FONT, FontStyle::Bold, dejavu::sans::bold());
    });
}

/// Drawing and legend order: the paper's SAC, OAC, OAC2 first, then others by name.
fn algo_rank(algo: &str) -> usize {
    match algo.to_ascii_lowercase().as_str() {
        "sac" => 0,
        "oac" => 1,
        "oac2" => 2,
        _ => 3,
    }
}

/// Colours for algorithms: the paper's three first, then a fixed palette.
fn algo_color(algo: &str, index: usize) -> RGBColor {
    const PALETTE: [RGBColor; 6] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
    ];
    match algo.to_ascii_lowercase().as_str() {
        "sac" => PALETTE[0],
        "oac" => PALETTE[1],
        "oac2" => PALETTE[2],
        _ => PALETTE[3 + index % 3],
    }
}

fn draw(
    curves: &[Curve],
    out: &Path,
    format: OutputFormat,
    opts: &PlotOptions,
) -> Result<(), PlotError> {
    register_fonts();
    let size = (opts.width, opts.height);
    let err = |e: String| PlotError::Draw {
        path: out.to_path_buf(),
        message: e,
    };
    match format {
        OutputFormat::Png => {
            let root = BitMapBackend::new(out, size).into_drawing_area();
            draw_on(root, curves, opts).map_err(err)
        }
        OutputFormat::Svg => {
            let root = SVGBackend::new(out, size).into_drawing_area();
            draw_on(root, curves, opts).map_err(err)
        }
    }
}

/// `1500000` → `1.5M`, `250000` → `250k`.
fn format_steps(x: f64) -> String {
    let a = x.abs();
    let (v, suffix) = if a >= 1e6 {
        (x / 1e6, "M")
    } else if a >= 1e3 {
        (x / 1e3, "k")
    } else {
        (x, "")
    };
    let s = format!("{v:.2}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    format!("{s}{suffix}")
}

/// The points of the polyline `(xs, ys)` where it bends (and both ends): between two
/// samples the interpolated mean is a straight line, and a thick line drawn through many
/// collinear points rasterises with visible kinks. `dx`, `dy` are the axis spans (slopes are
/// compared in axis-relative units).
fn corners(xs: &[f64], ys: &[f64], dx: f64, dy: f64) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = Vec::with_capacity(xs.len());
    for i in 0..xs.len() {
        if i > 0 && i + 1 < xs.len() {
            let (px, py) = out[out.len() - 1];
            let (ax, ay) = ((xs[i] - px) / dx, (ys[i] - py) / dy);
            let (bx, by) = ((xs[i + 1] - xs[i]) / dx, (ys[i + 1] - ys[i]) / dy);
            let cross = ax * by - ay * bx;
            if cross.abs() <= 1e-9 * (ax.hypot(ay) * bx.hypot(by)).max(f64::MIN_POSITIVE) {
                continue;
            }
        }
        out.push((xs[i], ys[i]));
    }
    out
}

/// A panel's caption: its task, and the smoothing when there is one.
fn caption(env: &str, smooth: usize) -> String {
    if smooth > 1 {
        format!("{env} (each run: mean of its last {smooth} evaluations)")
    } else {
        env.to_string()
    }
}

fn draw_on<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    curves: &[Curve],
    opts: &PlotOptions,
) -> Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let root = match &opts.title {
        Some(t) => root.titled(t, (FONT, 28).into_font()).map_err(e)?,
        None => root,
    };
    let mut envs: Vec<&str> = curves.iter().map(|c| c.env.as_str()).collect();
    envs.dedup(); // curves are sorted by env
    let n = envs.len().max(1);
    let cols = (n as f64).sqrt().ceil() as usize;
    let rows = n.div_ceil(cols);
    let panels = root.split_evenly((rows, cols));
    let mut algos: Vec<&str> = curves.iter().map(|c| c.algo.as_str()).collect();
    algos.sort();
    algos.dedup();
    for (area, env) in panels.iter().zip(&envs) {
        let mut group: Vec<&Curve> = curves.iter().filter(|c| c.env == *env).collect();
        group.sort_by_key(|c| (algo_rank(&c.algo), c.algo.clone()));
        let (mut x0, mut x1) = (f64::INFINITY, f64::NEG_INFINITY);
        let (mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY);
        for c in &group {
            x0 = x0.min(c.steps[0]);
            x1 = x1.max(c.steps[c.steps.len() - 1]);
            for (lo, hi) in c.lower.iter().zip(&c.upper) {
                y0 = y0.min(*lo);
                y1 = y1.max(*hi);
            }
        }
        // Start the axis at 0 (as the paper's figures) unless the first evaluation comes late
        // in the run (short runs, long warm-up), which would leave much of the panel empty.
        if x0 <= 0.2 * x1 {
            x0 = x0.min(0.0);
        }
        if x1 <= x0 {
            x1 = x0 + 1.0;
        }
        let pad = if y1 > y0 { 0.05 * (y1 - y0) } else { 1.0 };
        let (y0, y1) = (y0 - pad, y1 + pad);
        let mut chart = ChartBuilder::on(area)
            .caption(caption(env, opts.smooth), (FONT, 24).into_font())
            .margin(12)
            .margin_right(30)
            .x_label_area_size(50)
            .y_label_area_size(75)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc("environment steps")
            .y_desc("evaluation return")
            .x_label_formatter(&|x| format_steps(*x))
            .y_label_formatter(&|y| format!("{y:.0}"))
            .label_style((FONT, 16))
            .axis_desc_style((FONT, 18))
            .light_line_style(RGBColor(243, 243, 243))
            .bold_line_style(RGBColor(210, 210, 210))
            .draw()
            .map_err(e)?;
        // Bands first, then lines, so no band veils another algorithm's line.
        let styled: Vec<(&Curve, RGBColor)> = group
            .iter()
            .map(|c| {
                let index = algos.iter().position(|a| *a == c.algo).unwrap_or(0);
                (*c, algo_color(&c.algo, index))
            })
            .collect();
        for &(c, color) in &styled {
            let mut band: Vec<(f64, f64)> = c
                .steps
                .iter()
                .zip(&c.upper)
                .map(|(&x, &y)| (x, y))
                .collect();
            band.extend(c.steps.iter().zip(&c.lower).rev().map(|(&x, &y)| (x, y)));
            chart
                .draw_series(std::iter::once(Polygon::new(band, color.mix(0.2).filled())))
                .map_err(e)?;
        }
        for &(c, color) in &styled {
            let label = format!(
                "{} ({} seed{})",
                c.algo,
                c.seeds,
                if c.seeds == 1 { "" } else { "s" }
            );
            chart
                .draw_series(LineSeries::new(
                    corners(&c.steps, &c.center, x1 - x0, y1 - y0),
                    color.stroke_width(3),
                ))
                .map_err(e)?
                .label(label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(3))
                });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .label_font((FONT, 16))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(120, 120, 120))
            .draw()
            .map_err(e)?;
    }
    root.present().map_err(e)?;
    Ok(())
}
