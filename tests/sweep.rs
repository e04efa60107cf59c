//! `oac2 sweep` end to end with the local backend (Pendulum, tiny budgets): every cell finishes,
//! a second call does no work, each cell's metrics.csv equals a plain `oac2 train` of the same
//! cell byte for byte, SIGINT then a second `sweep run` gives the same bytes, and bad input is
//! refused with errors naming it.

mod sweep_common;

use std::path::{Path, PathBuf};
use std::process::{Output, Stdio};
use std::time::{Duration, Instant};
use sweep_common::{CELLS, has_checkpoint, oac2, read, text};

fn spec_text(total_steps: u64) -> String {
    format!(
        "envs = [\"Pendulum-v1\"]\nalgos = [\"sac\", \"oac2\"]\nseeds = 2\ntotal_steps = {total_steps}\n\
         [base]\nwarmup = 300\nepoch_steps = 200\neval_episodes = 2\ncheckpoint_every = 1\n\
         [base.sac]\nhidden = [32, 32]\n"
    )
}

fn write_spec(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn sweep_run(spec: &Path, out: &Path, extra: &[&str]) -> Output {
    oac2()
        .args(["sweep", "run"])
        .arg(spec)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn local_sweep_finishes_every_cell_once_and_matches_plain_train() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = write_spec(tmp.path(), "spec.toml", &spec_text(700));
    let out = tmp.path().join("sweep");
    let first = sweep_run(&spec, &out, &["--jobs", "2"]);
    assert!(first.status.success(), "{}", text(&first));
    for c in CELLS {
        assert!(
            out.join(c).join("summary.json").is_file(),
            "{c}: {}",
            text(&first)
        );
        assert!(read(&out.join(c).join("run.json")).contains("\"env\":\"Pendulum-v1\""));
    }
    assert_eq!(read(&out.join("sweep.toml")), read(&spec));
    let before: Vec<String> = CELLS
        .iter()
        .map(|c| read(&out.join(c).join("metrics.csv")))
        .collect();
    let mtime = |c: &str| {
        std::fs::metadata(out.join(c).join("summary.json"))
            .unwrap()
            .modified()
            .unwrap()
    };
    let stamps: Vec<_> = CELLS.iter().map(|c| mtime(c)).collect();
    // A second call does no work.
    let second = sweep_run(&spec, &out, &["--jobs", "2"]);
    assert!(second.status.success(), "{}", text(&second));
    assert!(text(&second).contains("0 to run"), "{}", text(&second));
    assert_eq!(stamps, CELLS.iter().map(|c| mtime(c)).collect::<Vec<_>>());
    // Each cell equals a plain `oac2 train` of its configuration, byte for byte.
    for (c, metrics) in CELLS.iter().zip(&before) {
        let plain = tmp.path().join(format!("plain-{c}"));
        let o = oac2()
            .arg("train")
            .arg("--config")
            .arg(out.join(c).join("config.toml"))
            .arg("--out")
            .arg(&plain)
            .env("RAYON_NUM_THREADS", "2")
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", text(&o));
        assert_eq!(&read(&plain.join("metrics.csv")), metrics, "{c}");
        assert_eq!(
            read(&plain.join("summary.json")),
            read(&out.join(c).join("summary.json"))
        );
    }
    // The status table shows every cell done.
    let st = oac2().args(["sweep", "status"]).arg(&out).output().unwrap();
    assert!(st.status.success());
    assert!(
        text(&st).contains("4 cells: 4 done, 0 running"),
        "{}",
        text(&st)
    );

    // SIGINT during a sweep of the same cells with a longer budget, then the same command again:
    // every cell ends with the bytes of an uninterrupted sweep.
    let long = write_spec(tmp.path(), "long.toml", &spec_text(1900));
    let whole = tmp.path().join("whole");
    let o = sweep_run(&long, &whole, &["--jobs", "2"]);
    assert!(o.status.success(), "{}", text(&o));
    let cut = tmp.path().join("cut");
    let child = oac2()
        .args(["sweep", "run"])
        .arg(&long)
        .arg("--out")
        .arg(&cut)
        .args(["--jobs", "2"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until some cell has a checkpoint, then interrupt the sweep (not its children).
    let t0 = Instant::now();
    while !CELLS.iter().any(|c| has_checkpoint(&cut.join(c))) {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no checkpoint appeared"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let pid = rustix::process::Pid::from_raw(child.id() as i32).unwrap();
    rustix::process::kill_process(pid, rustix::process::Signal::INT).unwrap();
    let stopped = child.wait_with_output().unwrap();
    let stopped_text = text(&stopped);
    let unfinished = CELLS
        .iter()
        .filter(|c| !cut.join(c).join("summary.json").is_file())
        .count();
    if unfinished > 0 {
        assert_eq!(stopped.status.code(), Some(130), "{stopped_text}");
        assert!(
            stopped_text.contains("stopping: signal 2"),
            "{stopped_text}"
        );
    }
    let again = sweep_run(&long, &cut, &["--jobs", "2"]);
    assert!(again.status.success(), "{}", text(&again));
    for c in CELLS {
        assert_eq!(
            read(&cut.join(c).join("metrics.csv")),
            read(&whole.join(c).join("metrics.csv")),
            "{c} after SIGINT + resume ({stopped_text})"
        );
        assert_eq!(
            read(&cut.join(c).join("summary.json")),
            read(&whole.join(c).join("summary.json"))
        );
    }
}

#[test]
fn bad_specs_and_folders_are_refused_naming_what_is_wrong() {
    let tmp = tempfile::tempdir().unwrap();
    let cases = [
        (
            spec_text(700).replace("Pendulum-v1", "Pendulum-v9"),
            "Pendulum-v9",
        ),
        (spec_text(700).replace("\"oac2\"", "\"ppo\""), "ppo"),
        (spec_text(700) + "[grid]\n\"sac.nope\" = [1]\n", "nope"),
        (
            spec_text(700).replace("seeds = 2", "seeds = \"two\""),
            "seeds",
        ),
    ];
    for (i, (s, want)) in cases.iter().enumerate() {
        let p = write_spec(tmp.path(), &format!("bad{i}.toml"), s);
        let out = tmp.path().join(format!("bad{i}"));
        let o = sweep_run(&p, &out, &[]);
        assert_eq!(o.status.code(), Some(1), "{}", text(&o));
        assert!(text(&o).contains(want), "{want}: {}", text(&o));
        assert!(!out.exists(), "a bad spec created {}", out.display());
    }
    // A folder holding a different sweep is refused unless --force.
    let a = write_spec(tmp.path(), "a.toml", &spec_text(500));
    let b = write_spec(tmp.path(), "b.toml", &spec_text(700));
    let out = tmp.path().join("sw");
    assert!(sweep_run(&a, &out, &[]).status.success());
    let o = sweep_run(&b, &out, &[]);
    assert_eq!(o.status.code(), Some(1));
    assert!(text(&o).contains("holds a different sweep"), "{}", text(&o));
    assert_eq!(read(&out.join("sweep.toml")), read(&a));
    // sbatch missing: a clear error naming it.
    let o = oac2()
        .args(["sweep", "run"])
        .arg(&a)
        .arg("--out")
        .arg(tmp.path().join("slurm-sweep"))
        .args(["--backend", "slurm"])
        .env("PATH", "/nonexistent")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(
        text(&o).contains("`sbatch` could not be run"),
        "{}",
        text(&o)
    );
    // `sweep status` of a folder that is not a sweep.
    let o = oac2()
        .args(["sweep", "status"])
        .arg(tmp.path())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(text(&o).contains("not a sweep folder"), "{}", text(&o));
}

#[test]
fn a_failed_cell_is_shown_and_retried_only_when_asked() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = write_spec(tmp.path(), "spec.toml", &spec_text(700));
    let out = tmp.path().join("sw");
    // Cell 1 has a corrupt checkpoint: resuming it fails.
    let bad = out.join(CELLS[1]).join("checkpoint");
    std::fs::create_dir_all(&bad).unwrap();
    std::fs::write(bad.join("step-000000000500.ckpt"), b"not a checkpoint").unwrap();
    let o = sweep_run(&spec, &out, &["--jobs", "2"]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(
        text(&o).contains(&format!("failed {}", CELLS[1])),
        "{}",
        text(&o)
    );
    let st = oac2().args(["sweep", "status"]).arg(&out).output().unwrap();
    let st = text(&st);
    assert!(st.contains("3 done") && st.contains("1 failed"), "{st}");
    assert!(st.contains("error:") && st.contains(CELLS[1]), "{st}");
    // Without --retry-failed it is left alone; with it (the bad file removed) it finishes.
    let o = sweep_run(&spec, &out, &[]);
    assert!(
        text(&o).contains("not retried without --retry-failed"),
        "{}",
        text(&o)
    );
    assert_eq!(o.status.code(), Some(1));
    std::fs::remove_dir_all(&bad).unwrap();
    let o = sweep_run(&spec, &out, &["--retry-failed"]);
    assert!(o.status.success(), "{}", text(&o));
    let st = oac2().args(["sweep", "status"]).arg(&out).output().unwrap();
    assert!(text(&st).contains("4 done"), "{}", text(&st));
}

/// `oac2 sweep run SPEC --backend slurm --dry-run` on `text`: prints the script, submits nothing.
fn dry_run(dir: &Path, name: &str, text: &str) -> Output {
    let spec = write_spec(dir, &format!("{name}.toml"), text);
    sweep_run(&spec, &dir.join(name), &["--backend", "slurm", "--dry-run"])
}

/// Asserts that `text` is refused (exit 1, no panic or abort) with an error containing `want`,
/// and that nothing was created.
fn assert_refused(dir: &Path, name: &str, text: &str, want: &str) {
    let o = dry_run(dir, name, text);
    let t = self::text(&o);
    assert_eq!(o.status.code(), Some(1), "{name}: {text}\n{t}");
    assert!(t.contains(want), "{name}: want {want:?} in\n{t}");
    assert!(o.stdout.is_empty(), "{name}: printed a script\n{t}");
    assert!(!dir.join(name).exists(), "{name}: created its folder");
}

#[test]
fn slurm_strings_cannot_add_lines_to_the_batch_script() {
    let tmp = tempfile::tempdir().unwrap();
    let with = |slurm: &str| format!("{}[slurm]\n{slurm}\n", spec_text(700));
    let cases = [
        (r#"partition = "x\n#SBATCH --wrap=id""#, "`slurm.partition`"),
        (r#"partition = "cpu\r""#, "`slurm.partition`"),
        (r#"partition = """#, "`slurm.partition` = \"\""),
        (r#"partition = "cpu --wrap=id""#, "`slurm.partition`"),
        (r#"account = "lab a""#, "`slurm.account`"),
        (r#"account = "lab\u0000""#, "`slurm.account`"),
        (r#"time = "01:00:00\nid""#, "`slurm.time`"),
        (r#"mem = "8G\n""#, "`slurm.mem`"),
        (r#"extra = ["--qos=a\nrm -rf /tmp/x"]"#, "`slurm.extra[0]`"),
        (r#"extra = ["--qos=a", "--x\u001b"]"#, "`slurm.extra[1]`"),
        (r#"extra = ["qos=a"]"#, "starting with `--`"),
        (r#"mem = "0""#, "`slurm.mem` = \"0\""),
        (r#"mem = "8GB""#, "K, M, G or T"),
        (r#"mem = "-8G""#, "`slurm.mem`"),
        (r#"time = "1:2:3:4""#, "time formats"),
        (r#"time = "2-""#, "time formats"),
        (r#"time = "1h""#, "time formats"),
        (r#"time = "-10""#, "time formats"),
        (r#"time = """#, "time formats"),
    ];
    for (i, (slurm, want)) in cases.iter().enumerate() {
        assert_refused(tmp.path(), &format!("bad{i}"), &with(slurm), want);
    }
    // Each of Slurm's --time formats, sizes with and without a unit, and flags pass through.
    for (i, slurm) in [
        "time = \"90\"",
        "time = \"90:30\"",
        "time = \"48:00:00\"",
        "time = \"2-12\"",
        "time = \"2-12:30\"",
        "time = \"2-00:00:00\"",
        "mem = \"8G\"",
        "mem = \"4096\"",
        "extra = [\"--qos=normal\"]",
    ]
    .iter()
    .enumerate()
    {
        let o = dry_run(tmp.path(), &format!("ok{i}"), &with(slurm));
        assert!(o.status.success(), "{slurm}: {}", text(&o));
        let value = slurm.split('"').nth(1).unwrap();
        assert!(
            text(&o).contains(&format!("{value}\n")),
            "{slurm}: {}",
            text(&o)
        );
    }
}

#[test]
fn a_sweep_beyond_the_cell_limit_is_refused_before_allocating() {
    let tmp = tempfile::tempdir().unwrap();
    let seeds = |s: &str| spec_text(700).replace("seeds = 2", s);
    // Was an aborted allocation (exit 134).
    assert_refused(
        tmp.path(),
        "huge",
        &seeds("seeds = 1000000000000000"),
        "`seeds` = 1000000000000000: expected at most 100000 seeds",
    );
    assert_refused(
        tmp.path(),
        "over",
        &seeds("seeds = 100001"),
        "at most 100000 seeds",
    );
    // 2 algos × 1000 × 1000 grid points × 2 seeds (the keys are unknown, but the count comes
    // first: no cell is built).
    let values = format!(
        "[{}]",
        (0..1000)
            .map(|v| v.to_string())
            .collect::<Vec<_>>()
            .join(", ")
    );
    let grid = format!(
        "{}[grid]\n\"sac.nope\" = {values}\n\"sac.nope2\" = {values}\n",
        spec_text(700)
    );
    assert_refused(
        tmp.path(),
        "grid",
        &grid,
        "1 envs × 2 algos × 1000000 grid points × 2 seeds: expected at most 100000 cells",
    );
}

#[test]
fn grid_keys_the_sweep_sets_itself_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    for (key, values, top) in [
        ("env", "[\"Hopper-v5\"]", "`envs`"),
        ("algo", "[\"oac\"]", "`algos`"),
        ("seed", "[5]", "`seeds`"),
        ("total_steps", "[900]", "`total_steps`"),
    ] {
        let text = format!("{}[grid]\n\"{key}\" = {values}\n", spec_text(700));
        let want = format!("`grid.\"{key}\"` is set by the sweep itself (use the top-level {top})");
        assert_refused(tmp.path(), key, &text, &want);
    }
}

#[test]
fn duplicate_cells_are_refused_naming_the_duplicate() {
    let tmp = tempfile::tempdir().unwrap();
    let grid = |g: &str| format!("{}[grid]\n{g}\n", spec_text(700));
    let cases = [
        (
            spec_text(700).replace("[\"Pendulum-v1\"]", "[\"Pendulum-v1\", \"Pendulum-v1\"]"),
            "`envs` lists `Pendulum-v1` twice",
        ),
        (
            spec_text(700).replace("[\"sac\", \"oac2\"]", "[\"sac\", \"oac2\", \"sac\"]"),
            "`algos` lists `sac` twice",
        ),
        (
            grid("\"sac.gamma\" = [0.5, 0.9, 0.5]"),
            "`grid.\"sac.gamma\"` lists 0.5 twice",
        ),
        (
            grid("\"sac.beta_lb\" = [1, 1.0]"),
            "`grid.\"sac.beta_lb\"` lists 1 and 1.0, the same value twice",
        ),
        (
            grid("\"sac.beta_lb\" = [0.0, -0.0]"),
            "lists 0.0 and -0.0, the same value twice",
        ),
        (
            grid("\"sac.beta_lb\" = [\"1\", 1]"),
            "lists \"1\" and 1, the same value twice",
        ),
        (
            grid("\"explore.delta\" = [10.0, 1e1]"),
            "`grid.\"explore.delta\"` lists 10.0 twice",
        ),
    ];
    for (i, (text, want)) in cases.iter().enumerate() {
        assert_refused(tmp.path(), &format!("dup{i}"), text, want);
    }
    // Different values are still one cell each.
    let o = dry_run(
        tmp.path(),
        "distinct",
        &grid("\"sac.beta_lb\" = [1, 1.5, -1]"),
    );
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("--array=0-11\n"), "{}", text(&o));
}

#[test]
fn a_plain_run_folder_is_not_taken_for_a_sweep() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    std::fs::create_dir_all(&run).unwrap();
    std::fs::write(run.join("config.toml"), "seed = 0\n").unwrap();
    let spec = write_spec(tmp.path(), "spec.toml", &spec_text(700));
    let o = sweep_run(&spec, &run, &[]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("holds a training run"), "{}", text(&o));
    let names: Vec<_> = std::fs::read_dir(&run)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, ["config.toml"]);
}
