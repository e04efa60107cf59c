//! The local backend: `K` cells at a time on this machine, each a child process
//! `oac2 sweep task DIR --index i` with `cores / K` rayon threads, its output in
//! `DIR/logs/{cell}.log`.
//!
//! Children run in their own process group, so a Ctrl-C at the terminal reaches only this
//! process, which forwards it once to every running child (each checkpoints and exits 130) and
//! starts no new cell. Running the sweep again resumes the stopped cells exactly.

use super::status::{CellState, statuses};
use super::{Cell, SweepError, io_err};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// How the local backend runs a sweep.
#[derive(Clone, Debug)]
pub struct LocalOptions {
    /// The `oac2` executable the children run.
    pub exe: PathBuf,
    /// Cells at a time.
    pub jobs: usize,
    /// Rayon threads per cell.
    pub threads: usize,
    /// Also run cells whose last attempt failed.
    pub retry_failed: bool,
    /// Seconds between progress lines while cells run.
    pub report_every: Duration,
}

/// How a local sweep ended.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LocalOutcome {
    /// Cells finished by this call.
    pub finished: Vec<String>,
    /// Cells whose attempt failed (with the child's exit status).
    pub failed: Vec<(String, String)>,
    /// Cells stopped by the forwarded signal (they resume next time).
    pub stopped: Vec<String>,
    /// Cells skipped: already done, running elsewhere, or failed before and not retried.
    pub skipped: usize,
    /// Of those, the cells that failed before and were not retried.
    pub failed_before: Vec<String>,
    /// The signal that stopped the sweep, if any.
    pub signal: Option<usize>,
}

struct Running {
    cell: Cell,
    child: Child,
}

/// Runs every unfinished cell of the sweep in `dir`. `stop` is set (to a signal number) to
/// stop: running cells are sent that signal and waited for. `say` receives progress lines.
pub fn run(
    dir: &Path,
    cells: &[Cell],
    opts: &LocalOptions,
    stop: &AtomicUsize,
    running_check: &dyn Fn(&Path) -> bool,
    say: &mut dyn FnMut(&str),
) -> Result<LocalOutcome, SweepError> {
    let logs = dir.join("logs");
    std::fs::create_dir_all(&logs).map_err(io_err(&logs))?;
    let mut out = LocalOutcome::default();
    let mut queue: Vec<Cell> = Vec::new();
    for (cell, st) in cells.iter().zip(statuses(dir, cells, running_check)) {
        match st.state {
            CellState::Done => out.skipped += 1,
            CellState::Failed(ref e) if !opts.retry_failed => {
                say(&format!(
                    "cell {} failed before ({e}); not retried without --retry-failed",
                    cell.name()
                ));
                out.skipped += 1;
                out.failed_before.push(cell.name());
            }
            CellState::Running => {
                say(&format!(
                    "cell {} is running in another process; skipped",
                    cell.name()
                ));
                out.skipped += 1;
            }
            _ => queue.push(cell.clone()),
        }
    }
    queue.reverse(); // pop() takes them in order
    let total = queue.len();
    say(&format!(
        "{} cells: {} to run, {} at a time with {} thread{} each; {} skipped (done, failed or running)",
        cells.len(),
        total,
        opts.jobs,
        opts.threads,
        if opts.threads == 1 { "" } else { "s" },
        out.skipped
    ));
    let mut running: Vec<Running> = Vec::new();
    let mut forwarded = false;
    let mut last_report = Instant::now();
    loop {
        let sig = stop.load(Ordering::SeqCst);
        if sig != 0 && !forwarded {
            forwarded = true;
            out.signal = Some(sig);
            say(&format!(
                "stopping: signal {sig} forwarded to {} running cell{}; they checkpoint and stop",
                running.len(),
                if running.len() == 1 { "" } else { "s" }
            ));
            for r in &running {
                send_signal(&r.child, sig);
            }
        }
        while sig == 0 && running.len() < opts.jobs {
            let Some(cell) = queue.pop() else { break };
            let child = spawn(dir, &cell, opts)?;
            say(&format!("start  {}", cell.name()));
            running.push(Running { cell, child });
        }
        if running.is_empty() {
            break;
        }
        let mut i = 0;
        while i < running.len() {
            let status = running[i].child.try_wait().map_err(io_err(&opts.exe))?;
            let Some(status) = status else {
                i += 1;
                continue;
            };
            let r = running.swap_remove(i);
            let name = r.cell.name();
            match status.code() {
                Some(0) => {
                    say(&format!("done   {name}"));
                    out.finished.push(name);
                }
                Some(c) if c > 128 && forwarded => {
                    say(&format!("stopped {name} (resumes next time)"));
                    out.stopped.push(name);
                }
                _ => {
                    let how = status.to_string();
                    say(&format!(
                        "failed {name} ({how}); see {}",
                        dir.join("logs").join(format!("{name}.log")).display()
                    ));
                    out.failed.push((name, how));
                }
            }
        }
        if last_report.elapsed() >= opts.report_every && !running.is_empty() {
            last_report = Instant::now();
            let now = statuses(
                dir,
                &running.iter().map(|r| r.cell.clone()).collect::<Vec<_>>(),
                &|_| true,
            );
            let parts: Vec<String> = now
                .iter()
                .map(|s| format!("{} {}/{}", s.name, s.env_steps.unwrap_or(0), s.total_steps))
                .collect();
            say(&format!(
                "[{}/{} finished] running: {}",
                out.finished.len(),
                total,
                parts.join(", ")
            ));
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    Ok(out)
}

fn spawn(dir: &Path, cell: &Cell, opts: &LocalOptions) -> Result<Child, SweepError> {
    let log_path = dir.join("logs").join(format!("{}.log", cell.name()));
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .map_err(io_err(&log_path))?;
    let err = log.try_clone().map_err(io_err(&log_path))?;
    let mut cmd = Command::new(&opts.exe);
    cmd.args(["sweep", "task"])
        .arg(dir)
        .args(["--index", &cell.index.to_string()])
        .env("RAYON_NUM_THREADS", opts.threads.to_string())
        .stdin(Stdio::null())
        .stdout(log)
        .stderr(err);
    #[cfg(unix)]
    {
        use std::os::unix::process::CommandExt;
        // Its own process group: a terminal's Ctrl-C reaches only the sweep, which forwards it
        // once (a second SIGINT would make the child exit without a checkpoint).
        cmd.process_group(0);
    }
    cmd.spawn().map_err(io_err(&opts.exe))
}

#[cfg(unix)]
fn send_signal(child: &Child, sig: usize) {
    use rustix::process::{Pid, Signal, kill_process};
    let pid = Pid::from_raw(child.id() as i32);
    let signal = Signal::from_named_raw(sig as i32);
    if let (Some(pid), Some(signal)) = (pid, signal) {
        // The child may have exited meanwhile (it is reaped only by try_wait): nothing to do.
        let _ = kill_process(pid, signal);
    }
}

#[cfg(not(unix))]
fn send_signal(child: &Child, _sig: usize) {
    let _ = child;
}
