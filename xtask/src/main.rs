//! The project's two entry points, doing all set-up first:
//!
//! - `cargo xtask run -- <oac2 arguments>`: builds and runs the `oac2` tool (release).
//! - `cargo xtask test`: runs the whole test suite (release build: the tests are numerically heavy):
//!   the Rust tests, then the Python package's (`cargo xtask test-python`). With arguments,
//!   only `cargo test --release --workspace <arguments>`. With `CI=true` (or `OAC2_SLURM=1`) it
//!   first starts a single-node Slurm cluster for the sweep test (`scripts/slurm-single-node.sh`).
//! - `cargo xtask test-python`: `pip install .` into a fresh venv (`target/python-venv`), the
//!   stubs checked by `mypy --strict`, and the pytest suite in `python/tests` (run from another
//!   directory, against the installed package and the `oac2` binary).
//! - `cargo xtask provision`: only the set-up (MuJoCo 3.17.0 into `<workspace>/.mujoco/`).
//! - `cargo xtask check-docs [--no-build] [FILE.md…]`: checks every command shown in
//!   `README.md` and `docs/*.md` (see `check_docs.rs` for how blocks are marked).
//! - `cargo xtask bench-peers [--rows 1,3] [--quick] [--out FILE] [--repeat N]`: ours against the peers
//!   (`../shared/peers`), back to back, into `docs/benchmarks.md` (see [`bench_peers`]);
//!   `--windows A.md B.md …` summarises several such runs instead (see [`bench_windows`]).
//!
//! Set-up: MuJoCo 3.17.0 comes from the official `mujoco==3.17.0` wheel on PyPI, fetched with
//! `python3 -m pip download` and unpacked (a wheel is a zip) into
//! `<workspace>/.mujoco/mujoco-3.17.0/{lib,include}` with the `libmujoco.so` link the linker
//! needs. `.cargo/config.toml` points `MUJOCO_DYNAMIC_LINK_DIR` (read by mujoco-rs' build
//! script) at that `lib/`, and our `build.rs` puts it into the binaries' rpath.

mod bench_peers;
mod bench_windows;
mod check_docs;

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

/// The MuJoCo release mujoco-rs 7 binds.
const MUJOCO_VERSION: &str = "3.17.0";
/// Environment variable mujoco-rs' build script reads: absolute path of the folder holding
/// `libmujoco.so`.
const LINK_DIR_VAR: &str = "MUJOCO_DYNAMIC_LINK_DIR";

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
        "run" => provision().and_then(|lib| run_oac2(&rest, &lib)),
        "test" => provision().and_then(|lib| {
            start_slurm_for_tests()?;
            let ok = cargo(&["test", "--release", "--workspace"], &rest, &lib)?;
            if ok && rest.is_empty() {
                python_tests(&lib)
            } else {
                Ok(ok)
            }
        }),
        "test-python" => provision().and_then(|lib| python_tests(&lib)),
        "check-docs" => provision().and_then(|lib| {
            let paths = check_docs::Paths {
                root: workspace_root(),
                target: target_dir(),
            };
            let build = || {
                cargo(
                    &["build", "--release", "--bin", "oac2", "--examples"],
                    &[],
                    &lib,
                )
            };
            check_docs::check_docs(&rest, &paths, build)
        }),
        "docs-shim" => return check_docs::shim(&args[1..]),
        "bench-peers" => {
            provision().and_then(|lib| bench_peers::run(&rest, &lib, &workspace_root()))
        }
        "provision" => provision().map(|lib| {
            println!("MuJoCo {MUJOCO_VERSION} is ready in {}", lib.display());
            true
        }),
        _ => {
            eprintln!(
                "usage: cargo xtask run -- <oac2 arguments>   build and run the oac2 tool\n       \
                 cargo xtask test [cargo test arguments]   run the test suite (Rust, then Python)\n       \
                 cargo xtask test-python                   only the Python package's tests\n       \
                 cargo xtask provision                     only fetch MuJoCo {MUJOCO_VERSION} into .mujoco/\n       \
                 cargo xtask check-docs [FILE.md...]       check the commands shown in README.md and docs/\n       \
                 cargo xtask bench-peers [--rows 1,3] [--quick] [--out FILE]   ours vs the peers\n       \
                 cargo xtask bench-peers --repeat N [--windows EARLIER.md …]   N whole runs and the table across them\n       \
                 cargo xtask bench-peers --windows A.md[:ROWS] B.md …   every line across several runs"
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

/// Runs `cargo <fixed> <extra>` in the workspace root with the MuJoCo link dir set; `Ok(success)`.
fn cargo(fixed: &[&str], extra: &[&str], mujoco_lib: &Path) -> Result<bool, String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let root = workspace_root();
    let status = Command::new(&cargo)
        .args(fixed)
        .args(extra)
        .current_dir(&root)
        .env(LINK_DIR_VAR, mujoco_lib)
        .status()
        .map_err(|e| format!("could not start `{cargo}`: {e}"))?;
    Ok(status.success())
}

/// Builds and runs `oac2` with `cargo run --release`. On Unix this process becomes that cargo
/// (`exec`), and cargo in turn becomes `oac2`: the shell then waits on `oac2` itself, so
/// Ctrl-C and SIGTERM reach only it (it checkpoints and exits 130/143, and the prompt returns
/// after its last message) and its exit code is the command's.
fn run_oac2(extra: &[&str], mujoco_lib: &Path) -> Result<bool, String> {
    #[cfg(unix)]
    {
        use std::os::unix::process::CommandExt;
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let err = Command::new(&cargo)
            .args(["run", "--release", "--bin", "oac2", "--"])
            .args(extra)
            .current_dir(workspace_root())
            .env(LINK_DIR_VAR, mujoco_lib)
            .exec();
        Err(format!("could not start `{cargo}`: {err}"))
    }
    #[cfg(not(unix))]
    {
        cargo(
            &["run", "--release", "--bin", "oac2", "--"],
            extra,
            mujoco_lib,
        )
    }
}

/// The single-node Slurm cluster `tests/sweep_slurm.rs` needs: started by
/// `scripts/slurm-single-node.sh start` (root; installs Debian's packages once) when `CI=true`
/// or `OAC2_SLURM=1`. Elsewhere the test skips itself with a message, so a developer's machine
/// gets no daemons it did not ask for.
fn start_slurm_for_tests() -> Result<(), String> {
    let wanted = |var: &str, val: &str| std::env::var(var).is_ok_and(|v| v == val);
    if !(wanted("CI", "true") || wanted("OAC2_SLURM", "1")) {
        return Ok(());
    }
    let script = workspace_root()
        .join("scripts")
        .join("slurm-single-node.sh");
    let status = Command::new("bash")
        .arg(&script)
        .arg("start")
        .status()
        .map_err(|e| format!("could not run {}: {e}", script.display()))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!(
            "{} start failed ({status}): the Slurm sweep test needs a single-node cluster",
            script.display()
        ))
    }
}

/// The Python package's tests: a fresh venv, `pip install .[test]` (maturin builds the
/// extension against the `mujoco` wheel), `mypy --strict`, then pytest from another directory
/// with `OAC2_BIN` pointing at the release `oac2` tool. `Ok(success)`.
fn python_tests(mujoco_lib: &Path) -> Result<bool, String> {
    let root = workspace_root();
    if !cargo(&["build", "--release", "--bin", "oac2"], &[], mujoco_lib)? {
        return Ok(false);
    }
    let python = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
    let target = target_dir();
    let venv = target.join("python-venv");
    let _ = std::fs::remove_dir_all(&venv);
    eprintln!("xtask: fresh venv {}", venv.display());
    if !run_shown(Command::new(&python).args(["-m", "venv"]).arg(&venv))? {
        return Err(format!(
            "`{python} -m venv` failed; the Python tests need Python >= 3.10 with venv and pip"
        ));
    }
    let py = venv.join("bin/python");
    let quiet_pip = |args: &[&str]| {
        run_shown(
            Command::new(&py)
                .args(["-m", "pip", "--disable-pip-version-check", "-q"])
                .args(args)
                .current_dir(&root),
        )
    };
    eprintln!("xtask: pip install .[test] (builds the extension; the README's install command)");
    if !quiet_pip(&["install", ".[test]"])? {
        return Ok(false);
    }
    eprintln!("xtask: mypy --strict python/oac2 python/tests python/bench");
    let mypy_ok = run_shown(
        Command::new(&py)
            .args(["-m", "mypy", "--strict", "--no-incremental"])
            .args(["python/oac2", "python/tests", "python/bench"])
            .current_dir(&root),
    )?;
    eprintln!("xtask: pytest python/tests (from {})", venv.display());
    let pytest_ok = run_shown(
        Command::new(&py)
            .args(["-m", "pytest", "-q", "-p", "no:cacheprovider"])
            .arg(root.join("python/tests"))
            .current_dir(&venv)
            .env("OAC2_BIN", target.join("release/oac2")),
    )?;
    Ok(mypy_ok && pytest_ok)
}

/// Cargo's target folder (`CARGO_TARGET_DIR`, else `<workspace>/target`).
fn target_dir() -> PathBuf {
    std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace_root().join("target"))
}

/// The workspace root: the parent of this crate's manifest directory.
fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("xtask lives one level below the workspace root")
        .to_path_buf()
}

/// Makes sure `<workspace>/.mujoco/mujoco-3.17.0/lib/libmujoco.so` (a link to the versioned
/// library) and the headers exist, fetching the wheel when they do not. Returns the `lib/` dir.
fn provision() -> Result<PathBuf, String> {
    let base = workspace_root().join(".mujoco");
    let home = base.join(format!("mujoco-{MUJOCO_VERSION}"));
    let lib = home.join("lib");
    let versioned = format!("libmujoco.so.{MUJOCO_VERSION}");
    let ready = lib.join(&versioned).is_file()
        && lib.join("libmujoco.so").is_file()
        && home.join("include/mujoco/mujoco.h").is_file();
    if ready {
        return Ok(lib);
    }
    if !(cfg!(target_os = "linux") && cfg!(target_arch = "x86_64")) {
        return Err(format!(
            "automatic MuJoCo set-up supports Linux x86_64 only; install MuJoCo {MUJOCO_VERSION} \
             yourself and set {LINK_DIR_VAR} to the absolute path of the folder holding libmujoco.so"
        ));
    }
    let python = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
    let pip_ok = Command::new(&python)
        .args(["-m", "pip", "--version"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !pip_ok {
        return Err(format!(
            "MuJoCo {MUJOCO_VERSION} is not set up yet, and fetching it needs Python 3 with pip \
             (`{python} -m pip` did not run). Install them (e.g. `apt-get install python3 \
             python3-pip`, or set PYTHON=/path/to/python3 for one that has pip) and run the \
             command again."
        ));
    }

    eprintln!(
        "xtask: fetching MuJoCo {MUJOCO_VERSION} (the PyPI wheel) into {}",
        base.display()
    );
    let wheel_dir = base.join("wheel");
    let _ = std::fs::remove_dir_all(&wheel_dir);
    std::fs::create_dir_all(&wheel_dir)
        .map_err(|e| format!("cannot create {}: {e}", wheel_dir.display()))?;
    let spec = format!("mujoco=={MUJOCO_VERSION}");
    let fixed = [
        "-m",
        "pip",
        "download",
        &spec,
        "--no-deps",
        "--only-binary=:all:",
        "-d",
    ];
    // First a wheel for this Python; if there is none (a Python newer than the release), any
    // CPython 3.12 manylinux wheel: the C library inside is the same in all of them.
    let mut ok = run_shown(Command::new(&python).args(fixed).arg(&wheel_dir))?;
    if !ok {
        ok = run_shown(
            Command::new(&python)
                .args(fixed)
                .arg(&wheel_dir)
                .args(["--python-version", "3.12", "--implementation", "cp"])
                .args(["--abi", "cp312", "--platform", "manylinux_2_28_x86_64"]),
        )?;
    }
    if !ok {
        return Err(format!(
            "`{python} -m pip download {spec}` failed (see its output above); PyPI must be reachable"
        ));
    }
    let wheel = std::fs::read_dir(&wheel_dir)
        .map_err(|e| format!("cannot read {}: {e}", wheel_dir.display()))?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "whl"))
        .ok_or_else(|| format!("pip left no .whl file in {}", wheel_dir.display()))?;

    // Unpack into a staging folder, then move it into place, so a cut-off run leaves no
    // half-made folder that looks ready.
    let staging = base.join(format!("staging-{MUJOCO_VERSION}"));
    let _ = std::fs::remove_dir_all(&staging);
    let script = format!(
        r#"
import os, sys, zipfile
wheel, out = sys.argv[1], sys.argv[2]
lib = os.path.join(out, "lib")
os.makedirs(lib)
found = False
with zipfile.ZipFile(wheel) as z:
    for name in z.namelist():
        if name == "mujoco/{versioned}":
            with open(os.path.join(lib, "{versioned}"), "wb") as f:
                f.write(z.read(name))
            os.chmod(os.path.join(lib, "{versioned}"), 0o755)
            found = True
        elif name.startswith("mujoco/include/") and not name.endswith("/"):
            dest = os.path.join(out, name[len("mujoco/"):])
            os.makedirs(os.path.dirname(dest), exist_ok=True)
            with open(dest, "wb") as f:
                f.write(z.read(name))
sys.exit(0 if found else 3)
"#
    );
    let ok = Command::new(&python)
        .args(["-c", &script])
        .arg(&wheel)
        .arg(&staging)
        .status()
        .map_err(|e| format!("could not start `{python}`: {e}"))?
        .success();
    if !ok {
        return Err(format!(
            "could not unpack {versioned} and the headers from {}",
            wheel.display()
        ));
    }
    symlink(&versioned, &staging.join("lib/libmujoco.so"))?;
    let _ = std::fs::remove_dir_all(&home);
    std::fs::rename(&staging, &home)
        .map_err(|e| format!("cannot move {} into place: {e}", staging.display()))?;
    let _ = std::fs::remove_dir_all(&wheel_dir);
    eprintln!("xtask: MuJoCo {MUJOCO_VERSION} ready in {}", lib.display());
    Ok(lib)
}

/// Runs a command with its output shown; `Ok(success)`.
fn run_shown(cmd: &mut Command) -> Result<bool, String> {
    cmd.status()
        .map(|s| s.success())
        .map_err(|e| format!("could not start {cmd:?}: {e}"))
}

#[cfg(unix)]
fn symlink(target: &str, link: &Path) -> Result<(), String> {
    std::os::unix::fs::symlink(target, link)
        .map_err(|e| format!("cannot create the link {}: {e}", link.display()))
}

#[cfg(not(unix))]
fn symlink(_target: &str, link: &Path) -> Result<(), String> {
    Err(format!(
        "cannot create {}: unsupported platform",
        link.display()
    ))
}
