//! The reproduction report's tables (docs/reproduction.md), computed from run folders' CSVs
//! alone so the report regenerates from what is committed.
//!
//! From each run folder: its identity (as [`super::plot`] reads it), `metrics.csv` (any columns;
//! an empty cell is "does not apply"), and its wall clock — `timing.csv` (ours, seconds per
//! epoch) or a cumulative `wall_s` column in `metrics.csv` (the SB3 peer script's), less the
//! pauses listed in `pauses.csv` (see [`PAUSES_FILE`]). Tables:
//! evaluation return at given steps and over the budget's last tenth (mean ± std over seeds),
//! Welch's t-test between pairs of algorithms, OAC2's concave and entropy-infeasible fractions
//! beside the paper's Table 1, and environment steps per second after the warm-up.

use super::plot::{PlotError, RunMeta, run_meta};
use super::stats::welch_t_test;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};

/// The paper's Table 1: OAC2's concave fraction (%), mean ± std, per task (v2 tasks, 1M steps).
pub const PAPER_CONCAVE_PERCENT: &[(&str, f64, f64)] = &[
    ("HalfCheetah", 5.95, 0.49),
    ("Hopper", 15.11, 0.33),
    ("Ant", 0.21, 0.20),
];

/// What the tables show.
#[derive(Clone, Debug)]
pub struct ReportOptions {
    /// Environment steps at which evaluation returns are tabulated.
    pub at_steps: Vec<u64>,
    /// Pairs `(a, b)` of algorithms compared per env by Welch's t-test at each of `at_steps`
    /// and over the last tenth of `total_steps`.
    pub compare: Vec<(String, String)>,
    /// Steps per second are measured from the evaluation row at this step to the last.
    pub speed_from: u64,
    /// The budget every run should reach (a run that stops short is flagged).
    pub total_steps: u64,
}

impl ReportOptions {
    /// The defaults for runs of `total_steps`: returns tabulated at a quarter, half and all of it
    /// (25k / 50k / 100k for the first reproduction, 250k / 500k / 1M at the paper's budget).
    pub fn for_budget(total_steps: u64) -> Self {
        ReportOptions {
            at_steps: quarter_half_whole(total_steps),
            total_steps,
            ..ReportOptions::default()
        }
    }
}

/// `[t/4, t/2, t]`, without repeats (a budget below 4 steps has fewer distinct ones).
pub fn quarter_half_whole(total_steps: u64) -> Vec<u64> {
    let mut at = vec![total_steps / 4, total_steps / 2, total_steps];
    at.retain(|s| *s > 0);
    at.dedup();
    at
}

impl Default for ReportOptions {
    fn default() -> Self {
        ReportOptions {
            at_steps: vec![25_000, 50_000, 100_000],
            compare: vec![
                ("sac".into(), "sb3-sac".into()),
                ("oac2".into(), "sac".into()),
                ("oac".into(), "sac".into()),
            ],
            speed_from: 11_000,
            total_steps: 100_000,
        }
    }
}

/// One run folder's numbers.
#[derive(Clone, Debug)]
pub struct RunCsv {
    /// The run folder.
    pub dir: PathBuf,
    /// Its environment, algorithm and seed.
    pub meta: RunMeta,
    /// `metrics.csv` by column; `None` for an empty cell.
    pub columns: BTreeMap<String, Vec<Option<f64>>>,
    /// Cumulative wall-clock seconds at each metrics row, when known.
    pub wall: Option<Vec<f64>>,
    /// Whether the run wrote `summary.json` (it finished).
    pub finished: bool,
    /// Whether `metrics.csv` ended in a line without its newline, which was left out (a run
    /// still writing it: `files::whole_lines`).
    pub unfinished_line: bool,
}

impl RunCsv {
    fn steps(&self) -> &[Option<f64>] {
        self.columns.get("env_steps").map_or(&[], Vec::as_slice)
    }

    /// The value of `column` in the row at `step`, if the run has that row and cell.
    pub fn at(&self, column: &str, step: u64) -> Option<f64> {
        let row = self.steps().iter().position(|s| *s == Some(step as f64))?;
        self.columns.get(column)?.get(row).copied().flatten()
    }

    /// The mean of `column` over the rows after `total_steps · 9/10` up to `total_steps`, if the
    /// run has reached `total_steps` (a row there) and every one of those rows has the cell —
    /// a run's final performance over its last evaluations rather than at one, which swings.
    pub fn last_tenth_mean(&self, column: &str, total_steps: u64) -> Option<f64> {
        let total = total_steps as f64;
        let from = total - total / 10.0;
        let steps = self.steps();
        if !steps.contains(&Some(total)) {
            return None;
        }
        let cells = self.columns.get(column)?;
        let vals: Vec<f64> = steps
            .iter()
            .zip(cells)
            .filter(|(st, _)| st.is_some_and(|st| st > from && st <= total))
            .map(|(_, v)| *v)
            .collect::<Option<_>>()?;
        Some(vals.iter().sum::<f64>() / vals.len() as f64)
    }

    /// The mean over rows of `column`'s non-empty cells.
    pub fn column_mean(&self, column: &str) -> Option<f64> {
        let vals: Vec<f64> = self
            .columns
            .get(column)?
            .iter()
            .flatten()
            .copied()
            .collect();
        (!vals.is_empty()).then(|| vals.iter().sum::<f64>() / vals.len() as f64)
    }

    /// The last row's environment steps.
    pub fn last_step(&self) -> Option<f64> {
        self.steps().last().copied().flatten()
    }

    /// Environment steps per second from the row at `from` to the last row (wall clock,
    /// evaluation included); `None` without timing or such a row.
    pub fn steps_per_s(&self, from: u64) -> Option<f64> {
        let wall = self.wall.as_ref()?;
        let steps = self.steps();
        let i = steps.iter().position(|s| *s == Some(from as f64))?;
        let j = steps.len() - 1;
        let (s0, s1) = (steps[i]?, steps[j]?);
        let dt = wall[j] - wall[i];
        (j > i && dt > 0.0).then(|| (s1 - s0) / dt)
    }
}

/// A CSV by column, and whether its unfinished last line was left out.
type Columns = (BTreeMap<String, Vec<Option<f64>>>, bool);

/// Reads a CSV file into columns (cells that are empty become `None`), leaving out a last line
/// without its newline.
fn read_columns(path: &Path) -> Result<Columns, PlotError> {
    let text = fs::read_to_string(path).map_err(|source| match source.kind() {
        std::io::ErrorKind::NotFound => PlotError::NoMetrics {
            path: path.parent().unwrap_or(path).to_path_buf(),
        },
        _ => PlotError::Io {
            path: path.to_path_buf(),
            source,
        },
    })?;
    let (lines, cut) = crate::files::whole_lines(&text);
    let mut lines = lines.into_iter().filter(|(_, l)| !l.trim().is_empty());
    let header: Vec<String> = match lines.next() {
        Some((_, h)) => h.split(',').map(|s| s.trim().to_string()).collect(),
        None => {
            return Err(PlotError::NoRows {
                path: path.to_path_buf(),
            });
        }
    };
    let mut cols: Vec<Vec<Option<f64>>> = vec![Vec::new(); header.len()];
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
        for (k, f) in fields.iter().enumerate() {
            let v = if f.is_empty() {
                None
            } else {
                Some(
                    f.parse::<f64>()
                        .ok()
                        .filter(|v| v.is_finite())
                        .ok_or_else(|| PlotError::BadNumber {
                            path: path.to_path_buf(),
                            line: line_no,
                            column: header[k].clone(),
                            value: f.to_string(),
                        })?,
                )
            };
            cols[k].push(v);
        }
    }
    Ok((header.into_iter().zip(cols).collect(), cut))
}

/// Loads one run folder.
pub fn load(dir: &Path) -> Result<RunCsv, PlotError> {
    if !dir.is_dir() {
        return Err(PlotError::RunNotFound {
            path: dir.to_path_buf(),
        });
    }
    let meta = run_meta(dir)?;
    let (columns, unfinished_line) = read_columns(&dir.join("metrics.csv"))?;
    if !columns.contains_key("env_steps") {
        return Err(PlotError::MissingColumn {
            path: dir.join("metrics.csv"),
            column: "env_steps",
        });
    }
    let rows = columns["env_steps"].len();
    let timing_path = dir.join("timing.csv");
    let wall: Option<Vec<f64>> = if timing_path.is_file() {
        // Ours: seconds per epoch, one row per metrics row.
        let (t, _) = read_columns(&timing_path)?;
        t.get("wall_s").filter(|w| w.len() == rows).map(|w| {
            w.iter()
                .scan(0.0, |acc, x| {
                    *acc += x.unwrap_or(0.0);
                    Some(*acc)
                })
                .collect()
        })
    } else {
        columns
            .get("wall_s")
            .map(|w| w.iter().map(|x| x.unwrap_or(f64::NAN)).collect())
    };
    let wall = match wall {
        Some(mut w) if dir.join(PAUSES_FILE).is_file() => {
            let (pauses, _) = read_columns(&dir.join(PAUSES_FILE))?;
            let column = |column: &'static str| {
                pauses.get(column).ok_or_else(|| PlotError::MissingColumn {
                    path: dir.join(PAUSES_FILE),
                    column,
                })
            };
            let (after, secs) = (column("after_env_steps")?, column("seconds")?);
            let steps: Vec<f64> = columns["env_steps"]
                .iter()
                .map(|s| s.unwrap_or(f64::NAN))
                .collect();
            for (a, s) in after.iter().zip(secs) {
                if let (Some(a), Some(s)) = (a, s) {
                    remove_pause(&mut w, &steps, *a, *s);
                }
            }
            Some(w)
        }
        w => w,
    };
    Ok(RunCsv {
        dir: dir.to_path_buf(),
        meta,
        columns,
        wall,
        finished: dir.join("summary.json").is_file(),
        unfinished_line,
    })
}

/// A run folder's record of the times its process was stopped (SIGSTOP, `scripts/reproduce.sh
/// pause`) for a quiet benchmark window: rows `after_env_steps,seconds`, a pause of `seconds`
/// that began after the metrics row at `after_env_steps` (0: before the first row).
pub const PAUSES_FILE: &str = "pauses.csv";

/// Takes a pause of `seconds` out of the cumulative wall clock `wall`: the pause lies in the
/// interval that ends at the first row past `after` steps, and every later row moves back by it.
/// An interval shorter than the pause cannot hold it — that epoch was redone after a resume,
/// without the pause — and is left as it is.
fn remove_pause(wall: &mut [f64], steps: &[f64], after: f64, seconds: f64) {
    let Some(k) = steps.iter().position(|s| *s > after) else {
        return;
    };
    let interval = wall[k] - if k == 0 { 0.0 } else { wall[k - 1] };
    if interval > seconds {
        for w in &mut wall[k..] {
            *w -= seconds;
        }
    }
}

/// Mean and sample standard deviation (`ddof = 1`, as the t-test uses; 0 for one value).
fn mean_sd(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let m = xs.iter().sum::<f64>() / n;
    let v = if xs.len() > 1 {
        xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (m, v.sqrt())
}

fn fmt_mean_sd(xs: &[f64], digits: usize) -> String {
    if xs.is_empty() {
        return "—".into();
    }
    let (m, s) = mean_sd(xs);
    format!("{m:.digits$} ± {s:.digits$} ({})", xs.len())
}

fn steps_label(s: u64) -> String {
    if s >= 1_000_000 && s.is_multiple_of(1_000_000) {
        format!("{}M", s / 1_000_000)
    } else if s.is_multiple_of(1000) {
        format!("{}k", s / 1000)
    } else {
        s.to_string()
    }
}

/// Where a table reads a run's evaluation return.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Point {
    /// The evaluation at this many environment steps.
    At(u64),
    /// The mean of the evaluations over the budget's last tenth
    /// ([`RunCsv::last_tenth_mean`]).
    LastTenth,
}

impl Point {
    fn label(self) -> String {
        match self {
            Point::At(st) => steps_label(st),
            Point::LastTenth => "last 10 %".into(),
        }
    }
}

/// The paper's order: SAC, OAC, OAC2, then others by name.
fn algo_key(algo: &str) -> (usize, String) {
    let rank = ["sac", "oac", "oac2"]
        .iter()
        .position(|a| *a == algo)
        .unwrap_or(3);
    (rank, algo.to_string())
}

/// The report's tables as Markdown.
pub fn tables(runs: &[RunCsv], opts: &ReportOptions) -> String {
    let mut groups: BTreeMap<(String, (usize, String)), Vec<&RunCsv>> = BTreeMap::new();
    for r in runs {
        groups
            .entry((r.meta.env.clone(), algo_key(&r.meta.algo)))
            .or_default()
            .push(r);
    }
    let column = "eval_return_mean";
    let values = |env: &str, algo: &str, point: Point| -> Vec<f64> {
        groups
            .get(&(env.to_string(), algo_key(algo)))
            .map(|g| {
                g.iter()
                    .filter_map(|r| match point {
                        Point::At(step) => r.at(column, step),
                        Point::LastTenth => r.last_tenth_mean(column, opts.total_steps),
                    })
                    .collect()
            })
            .unwrap_or_default()
    };
    let points: Vec<Point> = opts
        .at_steps
        .iter()
        .map(|&st| Point::At(st))
        .chain([Point::LastTenth])
        .collect();
    let mut s = String::new();

    let _ = writeln!(
        s,
        "### Evaluation return\n\nMean ± sample std over seeds (number of seeds), 10 deterministic \
         episodes per evaluation. `last 10 %`: each run's mean over its evaluations after {} \
         steps up to {} (a run's final performance, steadier than one evaluation), then over \
         seeds; only runs that reached {} count.\n",
        steps_label(opts.total_steps - opts.total_steps / 10),
        steps_label(opts.total_steps),
        steps_label(opts.total_steps),
    );
    let _ = write!(s, "| env | algo |");
    for p in &points {
        let _ = write!(s, " {} |", p.label());
    }
    let _ = writeln!(s, "\n|---|---|{}", "---:|".repeat(points.len()));
    for (env, (_, algo)) in groups.keys() {
        let _ = write!(s, "| {env} | {algo} |");
        for &p in &points {
            let _ = write!(s, " {} |", fmt_mean_sd(&values(env, algo, p), 0));
        }
        let _ = writeln!(s);
    }

    let _ = writeln!(
        s,
        "\n### Comparisons\n\nWelch's two-sample t-test (unequal variances, two-sided) of the \
         evaluation return over seeds; a p-value above 0.05 means the two are statistically \
         indistinguishable at that sample size.\n\n\
         | env | step | a | mean ± std | b | mean ± std | t | df | p |\n\
         |---|---:|---|---:|---|---:|---:|---:|---:|"
    );
    let envs: Vec<&String> = {
        let mut e: Vec<&String> = groups.keys().map(|(e, _)| e).collect();
        e.dedup();
        e
    };
    for env in &envs {
        for (a, b) in &opts.compare {
            for &p in &points {
                let (va, vb) = (values(env, a, p), values(env, b, p));
                if va.is_empty() || vb.is_empty() {
                    continue;
                }
                let test = welch_t_test(&va, &vb);
                let cell = |f: &dyn Fn(&super::stats::WelchTest) -> String| {
                    test.as_ref().map_or("—".to_string(), f)
                };
                let _ = writeln!(
                    s,
                    "| {env} | {} | {a} | {} | {b} | {} | {} | {} | {} |",
                    p.label(),
                    fmt_mean_sd(&va, 0),
                    fmt_mean_sd(&vb, 0),
                    cell(&|w| format!("{:.2}", w.t)),
                    cell(&|w| format!("{:.1}", w.df)),
                    cell(&|w| format!("{:.3}", w.p_two_sided)),
                );
            }
        }
    }

    let _ = writeln!(
        s,
        "\n### OAC2's states\n\nPer run, the mean over epochs of the fraction of explored states \
         whose model was concave (`concave_fraction`), whose entropy bound was infeasible \
         (`entropy_infeasible_fraction`: they acted with eq. 10) and that the solver could not \
         answer (`unsolved_fraction`: they acted with π_T); then mean ± std over seeds, in %. \
         The paper's Table 1 is for its v2 tasks at 1M steps.\n\n\
         | env | algo | concave | paper (Table 1) | entropy-infeasible | unsolved |\n\
         |---|---|---:|---:|---:|---:|"
    );
    for ((env, (_, algo)), g) in &groups {
        let frac = |col: &str| -> Vec<f64> {
            g.iter()
                .filter_map(|r| r.column_mean(col))
                .map(|x| 100.0 * x)
                .collect()
        };
        let concave = frac("concave_fraction");
        if concave.is_empty() {
            continue;
        }
        let paper = PAPER_CONCAVE_PERCENT
            .iter()
            .find(|(task, _, _)| env.starts_with(task))
            .filter(|_| algo == "oac2")
            .map_or("—".to_string(), |(_, m, sd)| format!("{m:.2} ± {sd:.2}"));
        let _ = writeln!(
            s,
            "| {env} | {algo} | {} | {paper} | {} | {} |",
            fmt_mean_sd(&concave, 2),
            fmt_mean_sd(&frac("entropy_infeasible_fraction"), 3),
            fmt_mean_sd(&frac("unsolved_fraction"), 3),
        );
    }

    let _ = writeln!(
        s,
        "\n### Runs and speed\n\nEnvironment steps per second from the evaluation at {} steps to \
         the last row (acting, physics, updates and evaluation), one thread per run.\n\n\
         | run | last step | finished | steps/s |\n|---|---:|---|---:|",
        opts.speed_from
    );
    for ((_, _), g) in &groups {
        for r in g {
            let name = r.dir.file_name().map_or_else(
                || r.dir.display().to_string(),
                |n| n.to_string_lossy().into(),
            );
            let last = r.last_step().unwrap_or(0.0);
            // A peer's run has no summary.json: it finished when it reached the budget.
            let finished = if r.finished || last >= opts.total_steps as f64 {
                "yes".to_string()
            } else {
                format!("no ({:.0} %)", 100.0 * last / opts.total_steps as f64)
            };
            let speed = r
                .steps_per_s(opts.speed_from)
                .map_or("—".to_string(), |v| format!("{v:.1}"));
            let _ = writeln!(s, "| {name} | {last:.0} | {finished} | {speed} |");
        }
    }
    s
}

/// The marker before the tables that [`splice`] replaces (`oac2 report --update FILE`).
pub const BEGIN_MARKER: &str =
    "<!-- report:begin (generated by `oac2 report`; edits here are lost) -->";
/// The marker after the generated tables.
pub const END_MARKER: &str = "<!-- report:end -->";

/// Replaces the text between [`BEGIN_MARKER`] and [`END_MARKER`] in `text` by `tables`; `None`
/// if the markers are missing or out of order.
pub fn splice(text: &str, tables: &str) -> Option<String> {
    let b = text.find(BEGIN_MARKER)? + BEGIN_MARKER.len();
    let e = b + text[b..].find(END_MARKER)?;
    Some(format!(
        "{}\n\n{}\n{}",
        &text[..b],
        tables.trim_end(),
        &text[e..]
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splice_replaces_only_between_the_markers() {
        let doc = format!("intro\n{BEGIN_MARKER}\nold\n{END_MARKER}\noutro\n");
        let out = splice(&doc, "new table\n").unwrap();
        assert_eq!(
            out,
            format!("intro\n{BEGIN_MARKER}\n\nnew table\n{END_MARKER}\noutro\n")
        );
        assert_eq!(splice(&out, "new table\n").unwrap(), out);
        assert_eq!(splice("no markers", "x"), None);
    }

    #[test]
    fn a_pause_is_taken_out_of_the_interval_that_holds_it_and_every_later_row() {
        let steps = [1000.0, 2000.0, 3000.0, 4000.0];
        let mut wall = vec![10.0, 20.0, 130.0, 140.0];
        // Paused for 100 s after the row at 2000 steps: the third interval (110 s) holds it.
        remove_pause(&mut wall, &steps, 2000.0, 100.0);
        assert_eq!(wall, vec![10.0, 20.0, 30.0, 40.0]);
        // A pause longer than its interval (the epoch was redone without it) changes nothing.
        remove_pause(&mut wall, &steps, 0.0, 50.0);
        assert_eq!(wall, vec![10.0, 20.0, 30.0, 40.0]);
        // After the last row: nothing to move.
        remove_pause(&mut wall, &steps, 4000.0, 5.0);
        assert_eq!(wall, vec![10.0, 20.0, 30.0, 40.0]);
    }

    #[test]
    fn sample_std_and_labels() {
        let (m, s) = mean_sd(&[1.0, 2.0, 3.0]);
        assert_eq!((m, s), (2.0, 1.0));
        assert_eq!(fmt_mean_sd(&[], 0), "—");
        assert_eq!(fmt_mean_sd(&[10.0, 20.0], 1), "15.0 ± 7.1 (2)");
        assert_eq!(steps_label(25_000), "25k");
        assert_eq!(steps_label(1_000_000), "1M");
        assert_eq!(steps_label(1_500_000), "1500k");
        assert_eq!(steps_label(1_234), "1234");
    }

    #[test]
    fn a_budget_is_tabulated_at_its_quarter_half_and_end() {
        assert_eq!(
            ReportOptions::for_budget(100_000).at_steps,
            ReportOptions::default().at_steps
        );
        let m = ReportOptions::for_budget(1_000_000);
        assert_eq!(m.at_steps, [250_000, 500_000, 1_000_000]);
        assert_eq!(m.total_steps, 1_000_000);
        assert_eq!(quarter_half_whole(2), [1, 2]);
        assert_eq!(quarter_half_whole(1), [1]);
    }
}
