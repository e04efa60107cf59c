//! `oac2 sweep run|task|status`: the command-line side of [`oac2::sweep`].

use super::{drive, stop_flag};
use oac2::sweep::status::{self, CellState};
use oac2::sweep::{self, Cell, Spec, SweepError, local, slurm};
use oac2::train::{self, RunOptions, TrainConfig};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

#[derive(clap::Subcommand)]
pub enum SweepCommand {
    /// Run every unfinished cell of SPEC (finished cells are skipped, interrupted ones resume
    /// exactly): here (`local`, K at a time) or as one Slurm job array (`slurm`).
    Run(RunArgs),
    /// Train or resume one cell (what each local child and each Slurm array task runs).
    Task {
        /// The sweep folder.
        #[arg(value_name = "DIR")]
        dir: PathBuf,
        /// The cell's index (`$SLURM_ARRAY_TASK_ID`).
        #[arg(long)]
        index: usize,
    },
    /// A table of the cells: pending / running / stopped / done / failed (with its error),
    /// steps done and the last evaluation return, plus Slurm's view where available.
    Status {
        /// The sweep folder.
        #[arg(value_name = "DIR")]
        dir: PathBuf,
    },
}

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum Backend {
    /// This machine, K cells at a time (nothing to install).
    Local,
    /// A Slurm job array submitted with `sbatch`.
    Slurm,
}

#[derive(clap::Args)]
pub struct RunArgs {
    /// The sweep spec (TOML; see `oac2::sweep` or the README's Sweeps section).
    #[arg(value_name = "SPEC")]
    spec: PathBuf,
    /// The sweep folder: one run folder per cell, and DIR/sweep.toml (the spec as run).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    #[arg(long, value_enum, default_value = "local")]
    backend: Backend,
    /// Cells at a time (local backend); each gets cores / K rayon threads.
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// Also run cells whose last attempt failed.
    #[arg(long)]
    retry_failed: bool,
    /// Replace DIR's sweep.toml when it holds a different spec (run folders are kept).
    #[arg(long)]
    force: bool,
    /// Slurm: print the batch script instead of submitting it.
    #[arg(long)]
    dry_run: bool,
}

pub fn main(cmd: SweepCommand) -> ExitCode {
    let result = match cmd {
        SweepCommand::Run(args) => run(args),
        SweepCommand::Task { dir, index } => return task(&dir, index),
        SweepCommand::Status { dir } => status_cmd(&dir),
    };
    super::report_error(result)
}

/// Whether a process holds run folder `run` (its writer lock).
fn in_use(run: &Path) -> bool {
    status::run_in_use(run)
}

fn run(args: RunArgs) -> Result<ExitCode, SweepError> {
    let text = oac2::files::read_text(&args.spec).map_err(|source| SweepError::Io {
        path: args.spec.clone(),
        source,
    })?;
    let spec = Spec::parse(&text, &args.spec)?;
    let cells = spec.cells(&args.spec)?;
    spec.check_envs(&cells, &args.spec)?;
    if args.jobs == 0 {
        return Err(SweepError::Spec {
            path: args.spec.clone(),
            message: "--jobs 0: expected at least 1 cell at a time".into(),
        });
    }
    let exe = std::env::current_exe().map_err(|source| SweepError::Io {
        path: PathBuf::from("oac2"),
        source,
    })?;
    if args.dry_run {
        let dir = slurm::absolute(&args.out)?;
        print!(
            "{}",
            slurm::script(&dir, &exe, &unfinished(&dir, &cells), &spec.slurm)
        );
        return Ok(ExitCode::SUCCESS);
    }
    sweep::create(&args.out, &args.spec, &text, args.force)?;
    match args.backend {
        Backend::Local => {
            let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
            let opts = local::LocalOptions {
                exe,
                jobs: args.jobs,
                threads: (cores / args.jobs).max(1),
                retry_failed: args.retry_failed,
                report_every: Duration::from_secs(60),
            };
            let stop = stop_flag();
            let out = local::run(&args.out, &cells, &opts, &stop, &in_use, &mut |line| {
                eprintln!("{line}")
            })?;
            eprintln!(
                "sweep {}: {} finished now, {} stopped, {} failed, {} skipped",
                args.out.display(),
                out.finished.len(),
                out.stopped.len(),
                out.failed.len(),
                out.skipped
            );
            Ok(match out.signal {
                Some(sig) => {
                    eprintln!("continue with the same `oac2 sweep run` command");
                    ExitCode::from((128 + sig).min(255) as u8)
                }
                None if out.failed.is_empty() && out.failed_before.is_empty() => ExitCode::SUCCESS,
                None => ExitCode::FAILURE,
            })
        }
        Backend::Slurm => {
            let dir = slurm::absolute(&args.out)?;
            let mut todo = unfinished(&dir, &cells);
            if !args.retry_failed {
                let states = status::statuses(&dir, &todo, &in_use);
                todo = todo
                    .into_iter()
                    .zip(states)
                    .filter(|(_, st)| !matches!(st.state, CellState::Failed(_)))
                    .map(|(c, _)| c)
                    .collect();
            }
            if todo.is_empty() {
                eprintln!("every cell is done (or failed: --retry-failed); nothing to submit");
                return Ok(ExitCode::SUCCESS);
            }
            let id = slurm::submit(&dir, &slurm::script(&dir, &exe, &todo, &spec.slurm))?;
            println!("{id}");
            eprintln!(
                "submitted job {id}: {} array task{}; watch with `oac2 sweep status {}`",
                todo.len(),
                if todo.len() == 1 { "" } else { "s" },
                args.out.display()
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// The cells without `summary.json`.
fn unfinished(dir: &Path, cells: &[Cell]) -> Vec<Cell> {
    cells
        .iter()
        .filter(|c| !status::run_dir(dir, c).join("summary.json").is_file())
        .cloned()
        .collect()
}

/// Trains or resumes cell `index`; a failure is recorded for `sweep status`.
fn task(dir: &Path, index: usize) -> ExitCode {
    let cell = match sweep::open(dir).and_then(|(_, cells)| {
        let n = cells.len();
        cells
            .get(index)
            .cloned()
            .ok_or(SweepError::NoSuchCell { index, cells: n })
    }) {
        Ok(cell) => cell,
        Err(e) => return super::report_error::<SweepError>(Err(e)),
    };
    let run = status::run_dir(dir, &cell);
    if run.join("summary.json").is_file() {
        eprintln!("cell {index} {} is already finished", cell.name());
        return ExitCode::SUCCESS;
    }
    if status::run_in_use(&run) {
        // E.g. a requeued Slurm task whose old copy still runs: that copy owns the cell.
        eprintln!(
            "cell {index} {} is being trained by another process; nothing to do",
            cell.name()
        );
        return ExitCode::FAILURE;
    }
    let _ = status::clear_failed(dir, &cell);
    let result = train_or_resume(&cell, &run);
    match &result {
        Err(e) => {
            let _ = status::mark_failed(dir, &cell, &super::error_chain(e));
        }
        Ok(code) if *code == ExitCode::FAILURE => {
            let _ = status::mark_failed(dir, &cell, "the run failed (see its log)");
        }
        Ok(_) => {}
    }
    super::report_error(result)
}

fn train_or_resume(cell: &Cell, run: &Path) -> Result<ExitCode, train::TrainError> {
    let has_checkpoint = train::checkpoint::list_checkpoints(run).is_ok_and(|l| !l.is_empty());
    let config: &TrainConfig = &cell.config;
    if has_checkpoint {
        eprintln!("cell {} {}: resuming", cell.index, cell.name());
        let resumed = TrainConfig::load(&run.join("config.toml"))?;
        let start = super::resume_start(run, &resumed);
        return drive(run, resumed.run_steps(), start, |hooks| {
            train::resume(run, None, hooks)
        });
    }
    eprintln!("cell {} {}: training", cell.index, cell.name());
    std::fs::create_dir_all(run).map_err(|source| train::TrainError::Io {
        path: run.to_path_buf(),
        source,
    })?;
    // Label the run for `oac2 plot` (grid values join the algorithm's name) from the start.
    let label = run.join("run.json");
    std::fs::write(&label, cell.run_json()).map_err(|source| train::TrainError::Io {
        path: label.clone(),
        source,
    })?;
    // `force`: a folder without a checkpoint holds at most the start of an attempt that died
    // before its first checkpoint (and run.json); it cannot be resumed, so it starts over.
    let options = RunOptions { force: true };
    drive(run, config.run_steps(), 0, |hooks| {
        train::train(config, run, options, hooks)
    })
}

fn status_cmd(dir: &Path) -> Result<ExitCode, SweepError> {
    let (_, cells) = sweep::open(dir)?;
    let rows = status::statuses(dir, &cells, &in_use);
    print!("{}", status::format_table(&rows));
    if let Some(view) = slurm::queue_view(dir) {
        println!("\nSlurm (jobs {}):", slurm::job_ids(dir).join(", "));
        if view.is_empty() {
            println!("  no task in the queue or in accounting");
        }
        for t in view {
            let name = cells.get(t.index).map_or("?".into(), Cell::name);
            println!("  {}_{}  {:<12} {name}", t.job, t.index, t.state);
        }
    }
    Ok(ExitCode::SUCCESS)
}
