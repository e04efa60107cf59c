//! The `oac2` command-line tool: parses arguments, calls the library, prints.
//!
//! Exit codes: 0 success, 1 a failed run or check, 2 bad usage (clap).

use clap::{Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use oac2::agent::explore::Algo;
use oac2::train::{self, Progress, RunOptions, TrainConfig};
use std::ops::ControlFlow;
use std::path::PathBuf;
use std::process::ExitCode;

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
    /// Train SAC, OAC or OAC2 (Algorithm 1) and write a run folder.
    Train(TrainArgs),
    /// Learning curves (evaluation return vs environment steps) of run folders, mean ± std
    /// across seeds per algorithm (like the paper's Figure 5); prints the concave-fraction
    /// table (like its Table 1).
    Plot(PlotArgs),
    /// Export a run's policy network (hierarchical names, PyTorch shapes, metadata).
    Export(ExportArgs),
    /// Replay golden trajectories (Gymnasium v5 recordings) and report the worst deviation.
    #[cfg(feature = "mujoco")]
    VerifyGolden {
        /// Golden-format JSON files (e.g. shared/golden/*.json).
        #[arg(required = true)]
        files: Vec<std::path::PathBuf>,
        /// A value passes when |ours − recorded| ≤ tol · max(1, |recorded|).
        #[arg(long, default_value_t = oac2::env::mujoco::golden::DEFAULT_TOL)]
        tol: f64,
    },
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
    /// Environment (e.g. Pendulum-v1, Hopper-v5).
    #[arg(long)]
    env: String,
    /// Task option `name=value` (repeatable), e.g. `ctrl_cost_weight=0.1`.
    #[arg(long = "env-opt", value_name = "NAME=VALUE")]
    env_opt: Vec<String>,
    /// Exploration rule.
    #[arg(long, value_enum)]
    algo: AlgoArg,
    /// Seed of every random stream.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Environment steps in total, warm-up included.
    #[arg(long)]
    total_steps: u64,
    /// Run folder (metrics.csv, timing.csv, summary.json).
    #[arg(long)]
    out: PathBuf,
    /// Environment instances stepped together.
    #[arg(long, default_value_t = 1)]
    num_envs: usize,
    /// Warm-up steps with uniform random actions (paper: 10000).
    #[arg(long, default_value_t = 10_000)]
    warmup: u64,
    /// Environment steps (and updates) per epoch.
    #[arg(long, default_value_t = 1000)]
    epoch_steps: u64,
    /// Evaluation episodes per epoch.
    #[arg(long, default_value_t = 10)]
    eval_episodes: usize,
    /// Replace the run files if the folder already holds files.
    #[arg(long)]
    force: bool,
}

#[derive(clap::Args)]
struct PlotArgs {
    /// Run folders (`oac2 train --out`); runs of one env and algorithm are seeds of a curve.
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
}

fn plot(args: PlotArgs) -> Result<(), oac2::train::plot::PlotError> {
    use oac2::train::plot::{PlotOptions, plot_runs};
    let opts = PlotOptions {
        width: args.width,
        height: args.height,
        title: args.title,
        ..PlotOptions::default()
    };
    let report = plot_runs(&args.runs, &args.out, &opts)?;
    for c in &report.curves {
        let last = c.mean.len() - 1;
        println!(
            "{} {}: {} seed{}, env steps {:.0}–{:.0}, final eval return {:.1} ± {:.1}",
            c.env,
            c.algo,
            c.seeds,
            if c.seeds == 1 { "" } else { "s" },
            c.steps[0],
            c.steps[last],
            c.mean[last],
            c.std[last]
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

fn train(args: TrainArgs) -> Result<(), train::TrainError> {
    let options = oac2::env::EnvOptions::parse(&args.env_opt)?;
    let config = TrainConfig {
        env: args.env,
        env_options: options.overrides,
        algo: args.algo.into(),
        seed: args.seed,
        total_steps: args.total_steps,
        num_envs: args.num_envs,
        warmup: args.warmup,
        epoch_steps: args.epoch_steps,
        eval_episodes: args.eval_episodes,
        ..TrainConfig::default()
    };
    let bar = ProgressBar::new(config.total_steps);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} steps ({per_sec}, eta {eta}) {msg}",
        )
        .expect("valid progress template")
        .progress_chars("=> "),
    );
    let mut on_progress = |p: &Progress| {
        bar.set_position(p.env_steps);
        if let Some(r) = p.eval_return_mean {
            bar.set_message(format!(
                "epoch {}/{}: eval return {r:.1}",
                p.epoch, p.epochs
            ));
        }
        ControlFlow::Continue(())
    };
    let summary = train::run(
        &config,
        &args.out,
        RunOptions { force: args.force },
        &mut on_progress,
    );
    bar.finish();
    let summary = summary?;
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
        args.out.display()
    );
    Ok(())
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
        Command::Plot(args) => return report_error(plot(args)),
        Command::Export(args) => return report_error(export(args)),
        #[cfg(feature = "mujoco")]
        Command::VerifyGolden { files, tol } => return verify_golden(&files, tol),
    };
    report_error(result)
}

/// Prints an error with its cause chain; the exit code.
fn report_error<E: std::error::Error>(result: Result<(), E>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            let mut source = e.source();
            while let Some(s) = source {
                eprintln!("  caused by: {s}");
                source = s.source();
            }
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
