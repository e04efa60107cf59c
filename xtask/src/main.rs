//! The project's two entry points, doing all set-up first:
//!
//! - `cargo xtask run -- <oac2 arguments>`: builds and runs the `oac2` tool (release).
//! - `cargo xtask test`: runs the whole test suite (release build: the tests are numerically heavy).

use std::process::{Command, ExitCode};

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (task, rest) = match args.split_first() {
        Some((t, r)) => (t.as_str(), r),
        None => ("help", &[][..]),
    };
    let rest: Vec<&str> = rest
        .iter()
        .map(String::as_str)
        .skip_while(|a| *a == "--")
        .collect();
    let result = match task {
        "run" => cargo(&["run", "--release", "--bin", "oac2", "--"], &rest),
        "test" => cargo(&["test", "--release", "--workspace"], &rest),
        _ => {
            eprintln!(
                "usage: cargo xtask run -- <oac2 arguments>   build and run the oac2 tool\n       cargo xtask test [cargo test arguments]   run the test suite"
            );
            return if task == "help" {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(2)
            };
        }
    };
    match result {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::FAILURE,
        Err(e) => {
            eprintln!("xtask: {e}");
            ExitCode::FAILURE
        }
    }
}

/// Runs `cargo <fixed> <extra>` in the workspace root; `Ok(success)`.
fn cargo(fixed: &[&str], extra: &[&str]) -> Result<bool, String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let root = workspace_root();
    let status = Command::new(&cargo)
        .args(fixed)
        .args(extra)
        .current_dir(&root)
        .status()
        .map_err(|e| format!("could not start `{cargo}`: {e}"))?;
    Ok(status.success())
}

/// The workspace root: the parent of this crate's manifest directory.
fn workspace_root() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("xtask lives one level below the workspace root")
        .to_path_buf()
}
