//! The `oac2` command-line tool: parses arguments, calls the library, prints.
//!
//! Exit codes: 0 success, 1 a failed run or check, 2 bad usage (clap).

use clap::{Parser, Subcommand};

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
enum Command {}

fn main() {
    let cli = Cli::parse();
    match cli.command {}
}
