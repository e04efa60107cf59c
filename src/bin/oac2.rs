//! The `oac2` command-line tool: parses arguments, calls the library, prints.
//!
//! Exit codes: 0 success, 1 a failed run or check, 2 bad usage (clap), 128 + signal number
//! when a run was stopped by SIGINT (130), SIGTERM (143) or SIGHUP (129) after writing its
//! checkpoint.

#[path = "oac2_cli/sweep.rs"]
mod sweep_cmd;

use clap::{Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use oac2::agent::explore::Algo;
use oac2::train::{self, Outcome, Progress, RunOptions, TrainConfig};
use std::ops::ControlFlow;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize};

#[derive(Parser)]
#[command(
    name = "oac2",
    version,
    about = "Verified optimistic exploration in deep RL"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Solve exploration problems: JSON lines on stdin, one answer line each on stdout
    /// (`{"error":...}` for a bad line). Format: see `oac2::explore::jsonl`.
    Explore,
    /// Train SAC, OAC or OAC2 (Algorithm 1) and write a run folder. SIGINT/SIGTERM/SIGHUP write a
    /// checkpoint and stop (exit code 128 + signal); continue with `oac2 resume`.
    Train(TrainArgs),
    /// Learning curves (evaluation return vs environment steps) of run folders, mean ± std
    /// across seeds per algorithm (like the paper's Figure 5); prints the concave-fraction
    /// table (like its Table 1).
    Plot(PlotArgs),
    /// The reproduction report's tables from run folders' CSVs: evaluation return at given
    /// steps, Welch's t-tests between algorithms, OAC2's concave / entropy-infeasible fractions
    /// beside the paper's Table 1, and steps per second (Markdown).
    Report(ReportArgs),
    /// Many runs from one spec (envs × algos × seeds × grid), here or on a Slurm cluster;
    /// preemption-safe (every cell resumes exactly).
    #[command(subcommand)]
    Sweep(sweep_cmd::SweepCommand),
    /// Export a run's policy network (hierarchical names, PyTorch shapes, metadata).
    Export(ExportArgs),
    /// Continue an interrupted run exactly where its newest checkpoint left it.
    Resume(ResumeArgs),
    /// Evaluate the deterministic policy of a run's newest checkpoint.
    Eval(EvalArgs),
    /// Train the first epochs of recorded runs again from their config.toml (in a scratch
    /// folder) and check that this machine computes their metrics.csv rows bit for bit (and,
    /// for every epoch of a finished run, its params sha256). The run folders are only read.
    VerifyRun(VerifyRunArgs),
    /// Replay golden trajectories (Gymnasium v5 recordings) and report the worst deviation.
    #[cfg(feature = "mujoco")]
    VerifyGolden {
        /// Golden-format JSON files (e.g. shared/golden/*.json).
        #[arg(required = true)]
        files: Vec<std::path::PathBuf>,
        /// A value passes when |ours − recorded| ≤ tol · max(1, |recorded|) (a finite tol ≥ 0).
        #[arg(long, default_value_t = oac2::env::mujoco::golden::DEFAULT_TOL, value_parser = tolerance, allow_hyphen_values = true)]
        tol: f64,
    },
}

/// A `--tol`: a finite number ≥ 0 (NaN would fail every value while printing "bit-exact").
#[cfg(feature = "mujoco")]
fn tolerance(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(t) if t.is_finite() && t >= 0.0 => Ok(t),
        _ => Err(format!("`{s}` is not a finite number >= 0")),
    }
}

/// The exploration rule.
#[derive(Clone, Copy, ValueEnum)]
enum AlgoArg {
    /// Sample the target policy.
    Sac,
    /// OAC (eq. 10).
    Oac,
    /// OAC2 (eq. 14), paper mode: second order where the model is concave.
    Oac2,
    /// OAC2 with the trust-region solve in every state.
    Oac2TrustRegion,
}

impl From<AlgoArg> for Algo {
    fn from(a: AlgoArg) -> Algo {
        match a {
            AlgoArg::Sac => Algo::Sac,
            AlgoArg::Oac => Algo::Oac,
            AlgoArg::Oac2 => Algo::Oac2,
            AlgoArg::Oac2TrustRegion => Algo::Oac2TrustRegion,
        }
    }
}

#[derive(clap::Args)]
struct TrainArgs {
    /// TOML file with the run configuration (every hyperparameter; keys not given keep the
    /// paper's defaults). The flags below override it.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Print the resolved configuration (file + flags + defaults) as TOML and exit.
    #[arg(long)]
    print_config: bool,
    /// Environment (e.g. Pendulum-v1, Hopper-v5).
    #[arg(long)]
    env: Option<String>,
    /// Task option `name=value` (repeatable), e.g. `ctrl_cost_weight=0.1`; replaces the
    /// same option of the file.
    #[arg(long = "env-opt", value_name = "NAME=VALUE")]
    env_opt: Vec<String>,
    /// Exploration rule.
    #[arg(long, value_enum)]
    algo: Option<AlgoArg>,
    /// Seed of every random stream.
    #[arg(long)]
    seed: Option<u64>,
    /// Environment steps in total, warm-up included (paper: 1000000).
    #[arg(long)]
    total_steps: Option<u64>,
    /// Run folder (config.toml, metrics.csv, timing.csv, events.jsonl, checkpoint/,
    /// summary.json).
    #[arg(long, required_unless_present = "print_config")]
    out: Option<PathBuf>,
    /// Environment instances stepped together.
    #[arg(long)]
    num_envs: Option<usize>,
    /// Warm-up steps with uniform random actions (paper: 10000).
    #[arg(long)]
    warmup: Option<u64>,
    /// Environment steps (and updates) per epoch (paper: 1000).
    #[arg(long)]
    epoch_steps: Option<u64>,
    /// Evaluation episodes per epoch (paper: 10).
    #[arg(long)]
    eval_episodes: Option<usize>,
    /// Write a checkpoint every this many epochs.
    #[arg(long)]
    checkpoint_every: Option<u64>,
    /// Replace the run files if the folder already holds files.
    #[arg(long)]
    force: bool,
}

#[derive(clap::Args)]
struct PlotArgs {
    /// Run folders (`oac2 train --out`), or sweep folders (all their runs); runs of one env and
    /// algorithm are seeds of a curve.
    #[arg(required = true, value_name = "RUN")]
    runs: Vec<PathBuf>,
    /// Output image: `.png` or `.svg`.
    #[arg(short, long, value_name = "FILE")]
    out: PathBuf,
    /// Image width (pixels for PNG).
    #[arg(long, default_value_t = oac2::train::plot::PlotOptions::default().width)]
    width: u32,
    /// Image height (pixels for PNG).
    #[arg(long, default_value_t = oac2::train::plot::PlotOptions::default().height)]
    height: u32,
    /// Title above the panels.
    #[arg(long)]
    title: Option<String>,
    /// Line and band per algorithm: mean ± std over seeds, or the interquartile mean with a
    /// stratified-bootstrap confidence interval (Agarwal et al. 2021).
    #[arg(long, value_enum, default_value = "mean-std")]
    aggregate: AggregateArg,
    /// Confidence level of the IQM interval.
    #[arg(long, default_value_t = 0.95)]
    confidence: f64,
    /// Bootstrap resamples of the IQM interval (100 to 1 000 000).
    #[arg(long, default_value_t = 2000)]
    resamples: usize,
    /// Draw each run's trailing mean over this many evaluations (1: as recorded), before the
    /// seeds are aggregated; the legend says so.
    #[arg(long, value_name = "EVALUATIONS", default_value_t = 1)]
    smooth: usize,
}

#[derive(clap::Args)]
struct ReportArgs {
    /// Run folders (ours, or a peer's with `run.json` and a metrics.csv with `env_steps`,
    /// `eval_return_mean` and a cumulative `wall_s`).
    #[arg(required = true, value_name = "RUN")]
    runs: Vec<PathBuf>,
    /// Write the tables into FILE between its `<!-- report:begin … -->` and
    /// `<!-- report:end -->` lines instead of printing them.
    #[arg(long, value_name = "FILE")]
    update: Option<PathBuf>,
    /// The budget every run should reach.
    #[arg(long, default_value_t = 100_000, value_parser = steps_arg, allow_hyphen_values = true)]
    total_steps: u64,
    /// Environment steps at which returns are tabulated and compared, comma-separated
    /// (each an evaluation row's `env_steps`) [default: a quarter, half and all of
    /// --total-steps].
    #[arg(long, value_name = "STEPS", value_delimiter = ',', value_parser = steps_arg,
          allow_hyphen_values = true)]
    at: Vec<u64>,
}

/// Says on stderr that a `metrics.csv`'s last line had no newline and was left out.
fn unfinished_line_note(path: &std::path::Path) {
    eprintln!(
        "note: {}: its last line has no newline (a run still writing it, or stopped mid-write); \
         left out",
        path.display()
    );
}

/// `, each run smoothed over its last 10 evaluations` (nothing for 1).
fn smoothing_note(n: usize) -> String {
    if n > 1 {
        format!(", each run smoothed over its last {n} evaluations")
    } else {
        String::new()
    }
}

/// A count of environment steps from 1.
fn steps_arg(s: &str) -> Result<u64, String> {
    match s.trim().parse::<u64>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!(
            "`{s}` is not a whole number of environment steps >= 1"
        )),
    }
}

fn report(args: ReportArgs) -> Result<(), oac2::train::plot::PlotError> {
    use oac2::train::plot::PlotError;
    use oac2::train::report::{self, ReportOptions};
    // Each folder once, as `oac2 plot` counts them: a run given twice is one seed.
    let runs = oac2::train::plot::distinct(&oac2::sweep::expand_sweep_dirs(&args.runs))
        .iter()
        .map(|r| report::load(r))
        .collect::<Result<Vec<_>, _>>()?;
    for r in runs.iter().filter(|r| r.unfinished_line) {
        unfinished_line_note(&r.dir.join("metrics.csv"));
    }
    let mut opts = ReportOptions::for_budget(args.total_steps);
    if !args.at.is_empty() {
        opts.at_steps = args.at;
    }
    let tables = report::tables(&runs, &opts);
    let Some(path) = args.update else {
        print!("{tables}");
        return Ok(());
    };
    let io = |source| PlotError::Io {
        path: path.clone(),
        source,
    };
    let text = std::fs::read_to_string(&path).map_err(io)?;
    let Some(new) = report::splice(&text, &tables) else {
        return Err(PlotError::Io {
            path: path.clone(),
            source: std::io::Error::other(format!(
                "no `{}` … `{}` lines to write between",
                report::BEGIN_MARKER,
                report::END_MARKER
            )),
        });
    };
    // Beside it, then renamed over it: a failed write (a full disk) leaves the file as it was.
    let write = |source| PlotError::Write {
        path: path.clone(),
        source,
    };
    let name = path.file_name().unwrap_or_default().to_string_lossy();
    let tmp = path.with_file_name(format!(".{name}.oac2-tmp"));
    std::fs::write(&tmp, new)
        .and_then(|()| std::fs::rename(&tmp, &path))
        .map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            write(e)
        })?;
    eprintln!("updated {} ({} runs)", path.display(), runs.len());
    Ok(())
}

/// What `oac2 plot` draws per algorithm.
#[derive(Clone, Copy, ValueEnum)]
enum AggregateArg {
    /// Mean ± one standard deviation over seeds (the paper's Figure 5).
    MeanStd,
    /// Interquartile mean over seeds with a stratified-bootstrap confidence interval.
    Iqm,
}

fn plot(args: PlotArgs) -> Result<(), oac2::train::plot::PlotError> {
    use oac2::train::plot::{Aggregate, PlotError, PlotOptions, plot_runs};
    // Checked whatever the aggregate: `--confidence 1.5` with mean ± std was accepted and
    // ignored without a word.
    if !(args.confidence > 0.0
        && args.confidence < 1.0
        && (100..=1_000_000).contains(&args.resamples))
    {
        return Err(PlotError::BadInterval {
            confidence: args.confidence,
            resamples: args.resamples,
        });
    }
    let aggregate = match args.aggregate {
        AggregateArg::MeanStd => Aggregate::MeanStd,
        AggregateArg::Iqm => Aggregate::Iqm {
            confidence: args.confidence,
            resamples: args.resamples,
            seed: 0,
        },
    };
    let opts = PlotOptions {
        width: args.width,
        height: args.height,
        title: args.title,
        aggregate,
        smooth: args.smooth,
        ..PlotOptions::default()
    };
    let runs = oac2::sweep::expand_sweep_dirs(&args.runs);
    let report = plot_runs(&runs, &args.out, &opts)?;
    for path in &report.unfinished {
        unfinished_line_note(path);
    }
    println!("{}{}", aggregate.describe(), smoothing_note(args.smooth));
    for c in &report.curves {
        let last = c.mean.len() - 1;
        let fin = match aggregate {
            Aggregate::MeanStd => format!("{:.1} ± {:.1}", c.mean[last], c.std[last]),
            Aggregate::Iqm { .. } => format!(
                "IQM {:.1} [{:.1}, {:.1}]",
                c.center[last], c.lower[last], c.upper[last]
            ),
        };
        println!(
            "{} {}: {} seed{}, env steps {:.0}–{:.0}, final eval return {fin}",
            c.env,
            c.algo,
            c.seeds,
            if c.seeds == 1 { "" } else { "s" },
            c.steps[0],
            c.steps[last],
        );
    }
    if report.concave_table.is_empty() {
        println!("concave fraction: no run has a `concave_fraction` column with values");
    } else {
        print!("\n{}", report.concave_table);
    }
    println!("wrote {}", report.out.display());
    Ok(())
}

/// The export file formats.
#[derive(Clone, Copy, ValueEnum)]
enum ExportFormat {
    /// Hugging Face safetensors (f32 tensors + string metadata).
    Safetensors,
}

#[derive(clap::Args)]
struct ExportArgs {
    /// The run folder.
    #[arg(value_name = "RUN")]
    run: PathBuf,
    /// File format.
    #[arg(long, value_enum, default_value = "safetensors")]
    format: ExportFormat,
    /// Output file (default: RUN/policy.safetensors).
    #[arg(short, long, value_name = "FILE")]
    out: Option<PathBuf>,
    /// Replace the output file if it exists.
    #[arg(long)]
    force: bool,
}

fn export(args: ExportArgs) -> Result<(), oac2::export::ExportError> {
    let ExportFormat::Safetensors = args.format;
    let out = args
        .out
        .unwrap_or_else(|| args.run.join(oac2::export::DEFAULT_FILE_NAME));
    let info = oac2::export::export_run(&args.run, &out, args.force)?;
    println!(
        "wrote {} ({} tensors, {} parameters, {} bytes)",
        out.display(),
        info.tensors,
        info.parameters,
        info.bytes
    );
    Ok(())
}

#[derive(clap::Args)]
struct ResumeArgs {
    /// Run folder of an interrupted run.
    run: PathBuf,
    /// Resume from this checkpoint file instead of the newest in RUN/checkpoint/.
    #[arg(long, value_name = "FILE")]
    checkpoint: Option<PathBuf>,
}

#[derive(clap::Args)]
struct EvalArgs {
    /// Run folder (its newest checkpoint's policy is evaluated).
    run: PathBuf,
    /// Episodes (one evaluation instance each).
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// Seed of the evaluation resets (default: the run's seed).
    #[arg(long)]
    seed: Option<u64>,
}

#[derive(clap::Args)]
struct VerifyRunArgs {
    /// Run folders written by `oac2 train` (e.g. docs/reproduction/Hopper-v5_sac_s0).
    #[arg(required = true, value_name = "RUN")]
    runs: Vec<PathBuf>,
    /// Epochs to replay from the start: a number from 1, or `all` (every recorded epoch; for a
    /// finished run the parameters' hash is compared too).
    #[arg(long, default_value = "1", value_parser = epochs_arg, allow_hyphen_values = true)]
    epochs: oac2::train::verify::Epochs,
    /// Where the scratch folder of each replay is made (removed afterwards).
    #[arg(long, value_name = "DIR", default_value_os_t = std::env::temp_dir())]
    scratch: PathBuf,
}

/// An `--epochs`: a whole number ≥ 1 or `all`.
fn epochs_arg(s: &str) -> Result<oac2::train::verify::Epochs, String> {
    use oac2::train::verify::Epochs;
    if s == "all" {
        return Ok(Epochs::All);
    }
    match s.parse::<u64>() {
        Ok(n) if n >= 1 => Ok(Epochs::First(n)),
        _ => Err(format!("`{s}` is not a whole number >= 1 or `all`")),
    }
}

/// Replays each run; one PASS / FAIL line per run, each differing value below its run's line.
/// Exit 1 when any run differs or cannot be replayed, 128 + signal when stopped.
fn verify_run(args: VerifyRunArgs) -> ExitCode {
    use oac2::train::verify::{self, VerifyError};
    let flag = stop_flag();
    let mut ok = true;
    for run in &args.runs {
        let bar = progress_bar(0, 0);
        let log = EpochLog::new();
        let mut on_progress = |p: &Progress| {
            bar.set_length(p.total_steps);
            bar.set_position(p.env_steps);
            if p.eval_return_mean.is_some() {
                bar.set_message(format!("replayed epoch {}", p.epoch));
            }
            log.epoch(p);
        };
        let result = verify::verify_run(
            run,
            args.epochs,
            &args.scratch,
            &mut on_progress,
            Some(&flag),
        );
        bar.finish_and_clear();
        match result {
            Ok(v) => {
                let pass = v.passed();
                ok &= pass;
                let params = match &v.params_sha256 {
                    Some((r, c)) if r == c => "; params sha256 equal".to_string(),
                    Some((r, c)) => format!("; params sha256 recorded {r}, computed {c}"),
                    None => String::new(),
                };
                println!(
                    "{} {}: epochs 1–{} of {} recorded, {} values, {}{params}",
                    if pass { "PASS" } else { "FAIL" },
                    run.display(),
                    v.epochs,
                    v.recorded_epochs,
                    v.values,
                    if v.mismatches.is_empty() {
                        "bit-identical".to_string()
                    } else {
                        format!("{} differ", v.mismatches.len())
                    },
                );
                for m in &v.mismatches {
                    println!(
                        "    epoch {} {}: recorded {}, computed {}",
                        m.epoch, m.column, m.recorded, m.computed
                    );
                }
            }
            Err(VerifyError::Stopped { reason, env_steps }) => {
                eprintln!(
                    "stopped by {} after {env_steps} env steps of replaying {}; nothing compared",
                    signal_name(reason),
                    run.display()
                );
                return ExitCode::from((128 + reason).min(255) as u8);
            }
            Err(e) => {
                ok = false;
                println!("FAIL {}: {}", run.display(), error_chain(&e));
            }
        }
    }
    if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}

/// Defaults < `--config` file < flags.
fn resolve_config(args: &TrainArgs) -> Result<TrainConfig, train::TrainError> {
    let mut c = match &args.config {
        Some(p) => TrainConfig::load(p)?,
        None => TrainConfig::default(),
    };
    if let Some(v) = &args.env {
        c.env = v.clone();
    }
    for (k, v) in oac2::env::EnvOptions::parse(&args.env_opt)?.overrides {
        c.env_options.retain(|(name, _)| *name != k);
        c.env_options.push((k, v));
    }
    if let Some(a) = args.algo {
        c.algo = a.into();
    }
    macro_rules! set {
        ($($f:ident),*) => { $( if let Some(v) = args.$f { c.$f = v; } )* };
    }
    set!(
        seed,
        total_steps,
        num_envs,
        warmup,
        epoch_steps,
        eval_episodes,
        checkpoint_every
    );
    c.validate()?;
    c.check_env()?;
    Ok(c)
}

fn progress_bar(total: u64, start: u64) -> ProgressBar {
    let bar = ProgressBar::new(total).with_position(start);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} steps ({rate}, eta {eta}) {msg}",
        )
        .expect("valid progress template")
        .with_key(
            "rate",
            |state: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
                let _ = write!(w, "{}", rate(state.per_sec()));
            },
        )
        .progress_chars("=> "),
    );
    bar.reset_eta();
    bar
}

/// Where stderr is not a terminal (a Slurm log, a sweep cell's log, `2> file`), the progress
/// bar draws nothing; there a run prints one plain line per epoch instead, so a log shows how
/// far a run of hours has got. Its rate and ETA are those of the last [`RATE_EPOCHS`] epochs it
/// printed (as `oac2.train(progress=True)` does): a fresh run's first epoch holds the warm-up's
/// random steps, which run about ten times faster than training steps, so a rate from the start
/// promised a 1M-step run in 15 minutes that took hours; and a rate over the whole log kept a
/// run's slow or stopped hours (a paused run, a machine shared for a while) in its ETA long
/// after they ended (a 1M run said "84/s, eta 3 hours" while it ran 225/s, one hour left).
struct EpochLog {
    /// `false` when stderr is a terminal (the bar shows the same).
    plain: bool,
    /// When the last epoch lines were printed, and the steps done then (oldest first; at most
    /// `RATE_EPOCHS`, so a line's rate spans the `RATE_EPOCHS` epochs before it).
    recent: std::cell::RefCell<std::collections::VecDeque<(std::time::Instant, u64)>>,
}

/// How many of the latest epochs an [`EpochLog`] line's rate and ETA are measured over.
const RATE_EPOCHS: usize = 20;

impl EpochLog {
    fn new() -> Self {
        use std::io::IsTerminal;
        EpochLog {
            plain: !std::io::stderr().is_terminal(),
            recent: Default::default(),
        }
    }

    /// After an epoch: `epoch 12/90: 22000/100000 steps, eval return 345.2, 118/s, eta 11m`.
    fn epoch(&self, p: &Progress) {
        if let Some(line) = self.line(p, std::time::Instant::now()) {
            eprintln!("{line}");
        }
    }

    /// The line [`EpochLog::epoch`] prints at `now`, if any (only at an epoch's end, only
    /// when plain).
    fn line(&self, p: &Progress, now: std::time::Instant) -> Option<String> {
        if !self.plain || p.eval_return_mean.is_none() {
            return None;
        }
        let mut recent = self.recent.borrow_mut();
        let (t0, s0) = recent.front().copied().unwrap_or((now, p.env_steps));
        recent.push_back((now, p.env_steps));
        if recent.len() > RATE_EPOCHS {
            recent.pop_front();
        }
        Some(epoch_line(p, now.duration_since(t0).as_secs_f64(), s0))
    }
}

/// The text of an [`EpochLog`] line after an epoch (`p.eval_return_mean` set): the rate is
/// that of the `secs` seconds since an earlier line, written at `start_steps` (no rate on the
/// log's first line itself).
fn epoch_line(p: &Progress, secs: f64, start_steps: u64) -> String {
    let mut line = format!(
        "epoch {}/{}: {}/{} steps, eval return {:.1}",
        p.epoch,
        p.epochs,
        p.env_steps,
        p.total_steps,
        p.eval_return_mean.unwrap_or(f64::NAN)
    );
    let done = p.env_steps.saturating_sub(start_steps);
    if secs > 0.0 && done > 0 {
        let per_sec = done as f64 / secs;
        let left = p.total_steps.saturating_sub(p.env_steps) as f64 / per_sec;
        let eta = indicatif::HumanDuration(std::time::Duration::from_secs_f64(left));
        line.push_str(&format!(", {}, eta {eta}", rate(per_sec)));
    }
    line
}

/// Steps per second as a person reads it: `73/s`, `4.5/s`, `12300/s`.
fn rate(per_sec: f64) -> String {
    if per_sec >= 10.0 {
        format!("{per_sec:.0}/s")
    } else {
        format!("{per_sec:.1}/s")
    }
}

/// Leaves the bar at the end of a finished run; anywhere else (a stop, an error) where the run
/// got to (`finish` would jump to the end and show "eta 0s").
fn end_bar(bar: &ProgressBar, finished: bool) {
    if finished {
        bar.finish();
    } else {
        bar.abandon();
    }
}

/// SIGINT, SIGTERM and SIGHUP (a closed terminal or ssh connection) store their number in the
/// returned flag; the run checkpoints at its next safe point and stops. A second one of them
/// exits at once (no checkpoint).
fn stop_flag() -> Arc<AtomicUsize> {
    use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
    let flag = Arc::new(AtomicUsize::new(0));
    let again = Arc::new(AtomicBool::new(false));
    for sig in [SIGINT, SIGTERM, SIGHUP] {
        // Registration fails only for forbidden signals; these three are allowed.
        let _ = signal_hook::flag::register_conditional_shutdown(sig, 128 + sig, again.clone());
        let _ = signal_hook::flag::register(sig, again.clone());
        let _ = signal_hook::flag::register_usize(sig, flag.clone(), sig as usize);
    }
    flag
}

fn signal_name(sig: usize) -> String {
    match sig as i32 {
        signal_hook::consts::SIGINT => "SIGINT".into(),
        signal_hook::consts::SIGTERM => "SIGTERM".into(),
        signal_hook::consts::SIGHUP => "SIGHUP".into(),
        s => format!("signal {s}"),
    }
}

/// Drives a run with the progress bar and the stop flag; prints how it ended.
fn drive(
    run_dir: &std::path::Path,
    total: u64,
    start: u64,
    go: impl FnOnce(train::Hooks<'_>) -> Result<Outcome, train::TrainError>,
) -> Result<ExitCode, train::TrainError> {
    let flag = stop_flag();
    let bar = progress_bar(total, start);
    let log = EpochLog::new();
    let mut on_progress = |p: &Progress| {
        bar.set_position(p.env_steps);
        if let Some(r) = p.eval_return_mean {
            bar.set_message(format!(
                "epoch {}/{}: eval return {r:.1}",
                p.epoch, p.epochs
            ));
        }
        log.epoch(p);
        ControlFlow::Continue(())
    };
    let outcome = go(train::Hooks {
        progress: &mut on_progress,
        stop: Some(&flag),
    });
    end_bar(&bar, matches!(outcome, Ok(Outcome::Finished(_))));
    match outcome? {
        Outcome::Finished(summary) => {
            println!(
                "{} {} seed {}: {} epochs, {} env steps, final eval return {:.1} (best {:.1}); params sha256 {}; run folder {}",
                summary.env,
                summary.algo,
                summary.seed,
                summary.epochs,
                summary.env_steps,
                summary.final_eval_return_mean,
                summary.best_eval_return_mean,
                summary.params_sha256,
                run_dir.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Outcome::Stopped {
            reason,
            env_steps,
            checkpoint,
        } => {
            eprintln!(
                "stopped by {} after {env_steps} env steps; checkpoint {}\n\
                 resume with: oac2 resume {}",
                signal_name(reason),
                checkpoint.display(),
                run_dir.display()
            );
            Ok(ExitCode::from((128 + reason).min(255) as u8))
        }
    }
}

fn train(args: TrainArgs) -> Result<ExitCode, train::TrainError> {
    let config = resolve_config(&args)?;
    if args.print_config {
        print!("{}", config.to_toml());
        return Ok(ExitCode::SUCCESS);
    }
    let out = args.out.clone().expect("clap requires --out");
    let options = RunOptions { force: args.force };
    drive(&out, config.run_steps(), 0, |hooks| {
        train::train(&config, &out, options, hooks)
    })
}

/// Where a resumed run starts, for its progress display: the warm-up and the epochs its
/// `metrics.csv` records (read bounded, like every file a user names).
fn resume_start(run: &std::path::Path, config: &TrainConfig) -> u64 {
    let done = oac2::files::read_text(&run.join("metrics.csv"))
        .map(|m| m.lines().count().saturating_sub(1) as u64)
        .unwrap_or(0);
    config
        .warmup_steps()
        .saturating_add(done.saturating_mul(config.epoch_steps))
        .min(config.run_steps())
}

fn resume(args: ResumeArgs) -> Result<ExitCode, train::TrainError> {
    let config = TrainConfig::load(&args.run.join("config.toml"))?;
    let start = resume_start(&args.run, &config);
    drive(&args.run, config.run_steps(), start, |hooks| {
        train::resume(&args.run, args.checkpoint.as_deref(), hooks)
    })
}

fn eval(args: EvalArgs) -> Result<ExitCode, train::TrainError> {
    let (config, sac) = train::load_policy(&args.run)?;
    let seed = args.seed.unwrap_or(config.seed);
    let (mean, std, _) = train::evaluate_policy(&config, &sac, args.episodes, seed)?;
    println!(
        "{} {} seed {}: deterministic policy, {} episodes (eval seed {seed}): return {mean:.2} ± {std:.2}",
        config.env,
        config.algo.name(),
        config.seed,
        args.episodes
    );
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    #[cfg(feature = "mujoco")]
    {
        use mujoco_rs::prelude::{log_config, set_log_config};
        // MuJoCo's warnings (e.g. an unstable instance, which the env reports and resets) go to
        // the console only, not to a MUJOCO_LOG.TXT in the working directory.
        // SAFETY: set before any thread exists or any model is loaded.
        unsafe { set_log_config(log_config().with_logto_file(false)) };
    }
    let result = match cli.command {
        Command::Explore => {
            if stdout_was_closed() {
                eprintln!(
                    "oac2 explore: stdout is closed; the answers would be lost (give it a file or a pipe)"
                );
                return ExitCode::FAILURE;
            }
            let stdin = std::io::stdin().lock();
            let stdout = std::io::BufWriter::new(std::io::stdout().lock());
            return match oac2::explore::jsonl::run(stdin, stdout) {
                Ok(_) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("oac2 explore: {e}");
                    ExitCode::FAILURE
                }
            };
        }
        Command::Train(args) => train(args),
        Command::Resume(args) => resume(args),
        Command::Eval(args) => eval(args),
        Command::Plot(args) => return report_error(plot(args).map(|()| ExitCode::SUCCESS)),
        Command::Report(args) => return report_error(report(args).map(|()| ExitCode::SUCCESS)),
        Command::Sweep(cmd) => return sweep_cmd::main(cmd),
        Command::Export(args) => return report_error(export(args).map(|()| ExitCode::SUCCESS)),
        Command::VerifyRun(args) => return verify_run(args),
        #[cfg(feature = "mujoco")]
        Command::VerifyGolden { files, tol } => return verify_golden(&files, tol),
    };
    report_error(result)
}

/// An error and its causes, one per line (a cause whose message the text already holds, as
/// many errors end with their cause's message, is printed once).
fn error_chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut source = e.source();
    while let Some(c) = source {
        let text = c.to_string();
        if !s.contains(&text) {
            s.push_str(&format!("\n  caused by: {text}"));
        }
        source = c.source();
    }
    s
}

/// Whether stdout was closed when the process started (`>&-`): Rust's runtime then puts
/// `/dev/null`, opened read-write, in its place, where every answer would vanish (a shell's
/// `>/dev/null` opens it write-only). Linux only (`/proc/self`); elsewhere `false`.
fn stdout_was_closed() -> bool {
    let target = std::fs::read_link("/proc/self/fd/1");
    let info = std::fs::read_to_string("/proc/self/fdinfo/1");
    match (target, info) {
        (Ok(t), Ok(info)) if t == std::path::Path::new("/dev/null") => info
            .lines()
            .find_map(|l| l.strip_prefix("flags:"))
            .and_then(|f| u32::from_str_radix(f.trim(), 8).ok())
            .is_some_and(|flags| flags & 0o3 == 0o2),
        _ => false,
    }
}

/// Prints an error with its cause chain; the exit code.
fn report_error<E: std::error::Error>(result: Result<ExitCode, E>) -> ExitCode {
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {}", error_chain(&e));
            ExitCode::FAILURE
        }
    }
}

#[cfg(feature = "mujoco")]
fn verify_golden(files: &[std::path::PathBuf], tol: f64) -> ExitCode {
    use oac2::env::mujoco::golden;
    let mut ok = true;
    for f in files {
        match golden::verify_file(f) {
            Ok(r) => {
                let pass = r.passed(tol);
                ok &= pass;
                let worst = if r.worst_abs == 0.0 {
                    "bit-exact".to_string()
                } else {
                    format!(
                        "worst abs {:.3e} at {}; worst rel {:.3e} at {}",
                        r.worst_abs, r.worst_abs_at, r.worst_rel, r.worst_rel_at
                    )
                };
                println!(
                    "{} {}: {} ({} episodes, {} steps, {} values) {worst}; flags {}",
                    if pass { "PASS" } else { "FAIL" },
                    f.display(),
                    r.env_id,
                    r.episodes,
                    r.steps,
                    r.values,
                    if r.mismatches.is_empty() {
                        "all match"
                    } else {
                        "MISMATCH"
                    },
                );
                for m in &r.mismatches {
                    println!("    {m}");
                }
            }
            Err(e) => {
                ok = false;
                println!("FAIL {}: {e}", f.display());
            }
        }
    }
    if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn issue_12_the_rate_is_printed_without_four_decimals() {
        assert_eq!(rate(73.3126), "73/s");
        assert_eq!(rate(4.5123), "4.5/s");
        assert_eq!(rate(12345.6), "12346/s");
    }

    #[test]
    fn an_epoch_line_says_where_the_run_is_its_rate_and_the_time_left() {
        let p = Progress {
            env_steps: 22_000,
            total_steps: 100_000,
            epoch: 12,
            epochs: 90,
            eval_return_mean: Some(345.25),
        };
        // 12 000 steps since the first line (at 10 000) in 100 s: 120/s, 78 000 left = 650 s
        // (about 11 minutes).
        assert_eq!(
            epoch_line(&p, 100.0, 10_000),
            "epoch 12/90: 22000/100000 steps, eval return 345.2, 120/s, eta 11 minutes"
        );
        // The first line itself (nothing done since it): no rate.
        let first = Progress {
            eval_return_mean: Some(-1.0),
            ..p
        };
        assert_eq!(
            epoch_line(&first, 5.0, 22_000),
            "epoch 12/90: 22000/100000 steps, eval return -1.0"
        );
    }

    #[test]
    fn the_log_counts_its_rate_from_its_first_line_not_through_the_warm_up() {
        let log = EpochLog {
            plain: true,
            recent: Default::default(),
        };
        let at = |env_steps, epoch| Progress {
            env_steps,
            total_steps: 1_000_000,
            epoch,
            epochs: 990,
            eval_return_mean: Some(10.0),
        };
        let t0 = std::time::Instant::now();
        let secs = |s: f64| t0 + std::time::Duration::from_secs_f64(s);
        // The first epoch (10 000 warm-up steps and 1000 of training): no rate to give yet.
        let first = log.line(&at(11_000, 1), t0).unwrap();
        assert_eq!(first, "epoch 1/990: 11000/1000000 steps, eval return 10.0");
        // Mid-epoch progress prints nothing.
        let mid = Progress {
            eval_return_mean: None,
            ..at(11_500, 2)
        };
        assert_eq!(log.line(&mid, secs(1.0)), None);
        // The next, 2 s later: 1000 steps since the first line, 500/s — a rate from the start
        // (11 000 steps in the same time) would be 5500/s; 988 000 left, 1976 s.
        assert_eq!(
            log.line(&at(12_000, 2), secs(2.0)).unwrap(),
            "epoch 2/990: 12000/1000000 steps, eval return 10.0, 500/s, eta 33 minutes"
        );
        // A terminal draws the bar instead: no lines.
        let terminal = EpochLog {
            plain: false,
            recent: Default::default(),
        };
        assert_eq!(terminal.line(&at(11_000, 1), t0), None);
    }

    #[test]
    fn the_log_rate_is_that_of_the_latest_epochs_not_of_a_stop_long_ago() {
        let log = EpochLog {
            plain: true,
            recent: Default::default(),
        };
        let t0 = std::time::Instant::now();
        let line = |epoch: u64, t: f64| {
            let p = Progress {
                env_steps: 10_000 + 1000 * epoch,
                total_steps: 1_000_000,
                epoch,
                epochs: 990,
                eval_return_mean: Some(0.0),
            };
            let at = t0 + std::time::Duration::from_secs_f64(t);
            log.line(&p, at).unwrap()
        };
        let rate = |l: &str| -> f64 {
            l.split(", ")
                .find_map(|part| part.strip_suffix("/s"))
                .and_then(|r| r.parse().ok())
                .unwrap_or_else(|| panic!("no rate in {l:?}"))
        };
        // Epochs 1–5 at 4 s each (250/s), then a stop of an hour, then 10 s each (100/s).
        let mut t = 0.0;
        for e in 1..=5 {
            line(e, t);
            t += 4.0;
        }
        t += 3600.0;
        let mut last = String::new();
        for e in 6..=40 {
            last = line(e, t);
            if e == 7 {
                // The stop is still in the window: 6000 steps in 3630 s.
                assert!(rate(&last) < 2.0, "{last}");
            }
            if e == 25 {
                // Twenty epochs back is epoch 5, before the stop: still slow.
                assert!(rate(&last) < 50.0, "{last}");
            }
            if e == 26 {
                // Twenty epochs back is epoch 6, the first after the stop: exactly 100/s.
                assert_eq!(rate(&last), 100.0, "{last}");
            }
            t += 10.0;
        }
        // Epochs 20–40 are the window: exactly 100/s, 950 000 steps (9500 s) left.
        assert_eq!(rate(&last), 100.0, "{last}");
        assert!(last.contains("100/s, eta "), "{last}");
    }

    #[test]
    fn issue_12_a_stopped_run_leaves_the_bar_where_it_stopped() {
        let stopped = ProgressBar::hidden();
        stopped.set_length(1_000_000);
        stopped.set_position(4_242);
        end_bar(&stopped, false);
        assert_eq!(stopped.position(), 4_242);
        let finished = ProgressBar::hidden();
        finished.set_length(10);
        end_bar(&finished, true);
        assert_eq!(finished.position(), 10);
    }
}
