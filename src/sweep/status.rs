//! Where each cell of a sweep stands, read from its run folder and the sweep's `.status/` folder.

use super::{Cell, SweepError, io_err};
use crate::train::checkpoint::list_checkpoints;
use std::path::{Path, PathBuf};

/// The folder of failure markers: `DIR/.status/{cell name}.failed` holds the error a cell's last
/// attempt ended with.
pub const STATUS_DIR: &str = ".status";

/// A cell's state.
#[derive(Clone, Debug, PartialEq)]
pub enum CellState {
    /// Nothing run yet.
    Pending,
    /// A process is training it now (its run folder is locked).
    Running,
    /// Stopped with a checkpoint (SIGINT, preemption, a lost machine): the next attempt resumes.
    Stopped,
    /// Finished (`summary.json` written).
    Done,
    /// The last attempt failed with this error (retried by `sweep run --retry-failed`).
    Failed(String),
}

impl CellState {
    /// A short word for tables.
    pub fn word(&self) -> &'static str {
        match self {
            CellState::Pending => "pending",
            CellState::Running => "running",
            CellState::Stopped => "stopped",
            CellState::Done => "done",
            CellState::Failed(_) => "failed",
        }
    }
}

/// A cell's state and progress.
#[derive(Clone, Debug, PartialEq)]
pub struct CellStatus {
    pub index: usize,
    pub name: String,
    pub state: CellState,
    /// Environment steps of the last `metrics.csv` row.
    pub env_steps: Option<u64>,
    pub total_steps: u64,
    /// The last evaluation return.
    pub last_eval: Option<f64>,
}

/// Whether a process holds run folder `run`'s writer lock (probed with a shared lock, released
/// at once; a folder without a lock file is not in use).
pub fn run_in_use(run: &Path) -> bool {
    let Ok(file) = std::fs::File::open(run.join(crate::train::lock::LOCK_FILE)) else {
        return false;
    };
    matches!(
        file.try_lock_shared(),
        Err(std::fs::TryLockError::WouldBlock)
    )
}

/// The run folder of `cell` in sweep folder `dir`.
pub fn run_dir(dir: &Path, cell: &Cell) -> PathBuf {
    dir.join(cell.name())
}

fn failed_marker(dir: &Path, cell: &Cell) -> PathBuf {
    dir.join(STATUS_DIR).join(format!("{}.failed", cell.name()))
}

/// Records that `cell`'s attempt failed with `message`.
pub fn mark_failed(dir: &Path, cell: &Cell, message: &str) -> Result<(), SweepError> {
    let folder = dir.join(STATUS_DIR);
    std::fs::create_dir_all(&folder).map_err(io_err(&folder))?;
    let path = failed_marker(dir, cell);
    std::fs::write(&path, message).map_err(io_err(&path))
}

/// Clears `cell`'s failure marker (a new attempt starts).
pub fn clear_failed(dir: &Path, cell: &Cell) -> Result<(), SweepError> {
    let path = failed_marker(dir, cell);
    match std::fs::remove_file(&path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(io_err(&path)(e)),
        _ => Ok(()),
    }
}

/// The last row's `env_steps` and `eval_return_mean` of `run/metrics.csv`.
fn last_row(run: &Path) -> (Option<u64>, Option<f64>) {
    let Ok(text) = std::fs::read_to_string(run.join("metrics.csv")) else {
        return (None, None);
    };
    let mut lines = text.lines();
    let Some(header) = lines.next() else {
        return (None, None);
    };
    let col = |name| header.split(',').position(|h| h == name);
    let Some(last) = lines.rfind(|l| !l.trim().is_empty()) else {
        return (None, None);
    };
    let fields: Vec<&str> = last.split(',').collect();
    let get = |i: Option<usize>| {
        i.and_then(|i| fields.get(i))
            .and_then(|f| f.parse::<f64>().ok())
    };
    (
        get(col("env_steps")).map(|s| s as u64),
        get(col("eval_return_mean")),
    )
}

/// The state of every cell. `running(run_dir)` says whether a process holds a run folder.
pub fn statuses(dir: &Path, cells: &[Cell], running: &dyn Fn(&Path) -> bool) -> Vec<CellStatus> {
    cells
        .iter()
        .map(|c| {
            let run = run_dir(dir, c);
            let (env_steps, last_eval) = last_row(&run);
            let state = if run.join("summary.json").is_file() {
                CellState::Done
            } else if running(&run) {
                CellState::Running
            } else if let Ok(msg) = std::fs::read_to_string(failed_marker(dir, c)) {
                CellState::Failed(msg.trim().to_string())
            } else if list_checkpoints(&run).is_ok_and(|l| !l.is_empty()) {
                CellState::Stopped
            } else {
                CellState::Pending
            };
            CellStatus {
                index: c.index,
                name: c.name(),
                state,
                env_steps,
                total_steps: c.config.run_steps(),
                last_eval,
            }
        })
        .collect()
}

/// The status table as aligned text (one line per cell, then the counts).
pub fn format_table(rows: &[CellStatus]) -> String {
    let w = rows.iter().map(|r| r.name.len()).max().unwrap_or(4).max(4);
    let mut s = format!(
        "{:>5}  {:<w$}  {:<8}  {:>17}  {:>10}\n",
        "index", "cell", "state", "env steps", "last eval"
    );
    for r in rows {
        let steps = format!(
            "{}/{}",
            r.env_steps.map_or("0".into(), |x| x.to_string()),
            r.total_steps
        );
        let eval = r.last_eval.map_or("—".into(), |x| format!("{x:.1}"));
        s.push_str(&format!(
            "{:>5}  {:<w$}  {:<8}  {:>17}  {:>10}\n",
            r.index,
            r.name,
            r.state.word(),
            steps,
            eval
        ));
        if let CellState::Failed(msg) = &r.state {
            s.push_str(&format!("{:>5}  {:<w$}  error: {msg}\n", "", ""));
        }
    }
    let count = |word| rows.iter().filter(|r| r.state.word() == word).count();
    s.push_str(&format!(
        "{} cells: {} done, {} running, {} stopped, {} failed, {} pending\n",
        rows.len(),
        count("done"),
        count("running"),
        count("stopped"),
        count("failed"),
        count("pending")
    ));
    s
}
