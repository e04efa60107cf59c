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
}

fn main() -> ExitCode {
    let cli = Cli::parse();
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
    }
}
