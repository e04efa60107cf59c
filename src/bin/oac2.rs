//! The `oac2` command-line tool: parses arguments, calls the library, prints.
//!
//! Exit codes: 0 success, 1 a failed run or check, 2 bad usage (clap).

use clap::{Parser, Subcommand};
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
    match cli.command {
        Command::Explore => {
            let stdin = std::io::stdin().lock();
            let stdout = std::io::BufWriter::new(std::io::stdout().lock());
            match oac2::explore::jsonl::run(stdin, stdout) {
                Ok(_) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("oac2 explore: {e}");
                    ExitCode::FAILURE
                }
            }
        }
        #[cfg(feature = "mujoco")]
        Command::VerifyGolden { files, tol } => verify_golden(&files, tol),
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
