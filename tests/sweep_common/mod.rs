//! Helpers shared by the sweep tests (local and Slurm backends).
#![allow(dead_code)]

use std::path::Path;
use std::process::{Command, Output};

/// The `oac2` binary under test.
pub fn oac2() -> Command {
    Command::new(env!("CARGO_BIN_EXE_oac2"))
}

/// A command's stdout and stderr, for assertion messages and searches.
pub fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// A file's text (panics naming the file).
pub fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// Whether run folder `run` holds a checkpoint.
pub fn has_checkpoint(run: &Path) -> bool {
    std::fs::read_dir(run.join("checkpoint")).is_ok_and(|mut d| d.next().is_some())
}

/// The cells of the 4-cell Pendulum sweeps (`algos = ["sac", "oac2"]`, `seeds = 2`), in order.
pub const CELLS: [&str; 4] = [
    "Pendulum-v1_sac_s0",
    "Pendulum-v1_sac_s1",
    "Pendulum-v1_oac2_s0",
    "Pendulum-v1_oac2_s1",
];
