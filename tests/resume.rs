//! Crash-safe checkpoints and exact resume, end to end through the real `oac2` binary.
//!
//! A run killed with SIGKILL at a random point after its first checkpoint (the point drawn
//! from the `Testing` stream: after a random number of finished epochs plus a random delay),
//! or stopped by SIGINT/SIGTERM, or killed while a checkpoint is being written, and then
//! resumed, ends with `metrics.csv` and `params_sha256` byte-identical to an uninterrupted run
//! of the same configuration. Broken checkpoints and bad configurations are clear errors that
//! change nothing on disk.

use oac2::rng::{self, Purpose};
use oac2::train::checkpoint::{self, PAUSE_ENV};
use oac2::train::checkpoint_file;
use oac2::train::{self, TrainConfig};
use rand_core::Rng;
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_oac2");

fn tmp(name: &str) -> PathBuf {
    let p = std::env::temp_dir().join(format!("oac2-resume-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&p);
    std::fs::create_dir_all(&p).unwrap();
    p
}

/// Pendulum-v1: warm-up 200, 14 epochs of 100 steps, checkpoints every 2 epochs.
const PENDULUM: &str = r#"
env = "Pendulum-v1"
algo = "oac2"
seed = 11
total_steps = 1600
warmup = 200
epoch_steps = 100
eval_episodes = 2
checkpoint_every = 2
[sac]
hidden = [32, 32]
batch_size = 64
"#;

/// Hopper-v5, 2 envs: warm-up 400, 10 epochs of 200 steps, checkpoints every epoch.
const HOPPER: &str = r#"
env = "Hopper-v5"
algo = "oac2"
seed = 3
num_envs = 2
total_steps = 2400
warmup = 400
epoch_steps = 200
eval_episodes = 2
checkpoint_every = 1
[env_options]
max_episode_steps = 200
[sac]
hidden = [32, 32]
batch_size = 64
"#;

fn write_config(dir: &Path, text: &str) -> PathBuf {
    let p = dir.join("run.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn spawn_train(config: &Path, out: &Path, envs: &[(&str, &str)]) -> Child {
    let mut c = Command::new(BIN);
    c.args(["train", "--config"])
        .arg(config)
        .arg("--out")
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    for (k, v) in envs {
        c.env(k, v);
    }
    c.spawn().unwrap()
}

fn oac2(args: &[&str], paths: &[&Path]) -> std::process::Output {
    Command::new(BIN).args(args).args(paths).output().unwrap()
}

/// `(metrics.csv, params_sha256)` of a finished run folder.
fn result(dir: &Path) -> (String, String) {
    let metrics = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    (
        metrics,
        summary["params_sha256"].as_str().unwrap().to_string(),
    )
}

fn reference(dir: &Path, config: &Path) -> (String, String) {
    let out = dir.join("reference");
    let o = oac2(&["train", "--config"], &[config, Path::new("--out"), &out]);
    assert!(o.status.success(), "{o:?}");
    result(&out)
}

fn rows(dir: &Path) -> usize {
    std::fs::read_to_string(dir.join("metrics.csv"))
        .map(|m| m.lines().count().saturating_sub(1))
        .unwrap_or(0)
}

/// Waits until the run has a checkpoint and at least `min_rows` metrics rows, then `extra`
/// more; panics if the child ends first.
fn wait_for(child: &mut Child, dir: &Path, min_rows: usize, extra: Duration) {
    let t0 = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the run ended ({status}) before the chosen kill point ({min_rows} rows)");
        }
        let has_ckpt = !checkpoint::list_checkpoints(dir).unwrap().is_empty();
        if has_ckpt && rows(dir) >= min_rows {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(120), "run too slow");
        std::thread::sleep(Duration::from_millis(1));
    }
    std::thread::sleep(extra);
}

/// A random kill point after the first checkpoint: `(rows to wait for, extra delay)`, drawn
/// from the `Testing` stream `index`.
fn kill_point(index: u64, first_ckpt_rows: usize, last_rows: usize) -> (usize, Duration) {
    let mut r = rng::stream(2026, Purpose::Testing, index);
    let lo = first_ckpt_rows.min(last_rows - 1);
    let rows = lo + (r.next_u64() % (last_rows - lo) as u64) as usize;
    let ms = r.next_u64() % 40;
    (rows, Duration::from_millis(ms))
}

fn sigkill_and_resume(config_text: &str, name: &str, first_ckpt_rows: usize, epochs: usize) {
    let dir = tmp(name);
    let config = write_config(&dir, config_text);
    let want = reference(&dir, &config);
    let run = dir.join("killed");
    let mut child = spawn_train(&config, &run, &[]);
    for (k, index) in [(0, 2 * epochs as u64), (1, 2 * epochs as u64 + 1)] {
        let (min_rows, extra) = kill_point(index, first_ckpt_rows.max(rows(&run)), epochs - 2);
        wait_for(&mut child, &run, min_rows, extra);
        child.kill().unwrap();
        let status = child.wait().unwrap();
        assert_eq!(status.signal(), Some(9), "kill {k}: {status}");
        // Resume in the background (on one thread: the bits do not depend on the thread
        // count) and kill it again once (the second round), then finish.
        child = Command::new(BIN)
            .arg("resume")
            .arg(&run)
            .env("RAYON_NUM_THREADS", "1")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
    }
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{out:?}");
    assert_eq!(result(&run), want);
    let events = std::fs::read_to_string(run.join("events.jsonl")).unwrap();
    assert_eq!(events.matches("\"resumed\"").count(), 2, "{events}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn pendulum_sigkill_at_random_points_then_resume_is_byte_identical() {
    sigkill_and_resume(PENDULUM, "pendulum-kill", 2, 14);
}

#[cfg(feature = "mujoco")]
#[test]
fn hopper_sigkill_at_random_points_then_resume_is_byte_identical() {
    sigkill_and_resume(HOPPER, "hopper-kill", 1, 10);
}

#[test]
fn sigkill_during_a_checkpoint_write_keeps_the_previous_one_and_resume_is_exact() {
    let dir = tmp("kill-in-write");
    let config = write_config(&dir, PENDULUM);
    let want = reference(&dir, &config);
    let run = dir.join("killed");
    // Pause in the second checkpoint write (after epoch 4), between temp file and rename.
    let mut child = spawn_train(&config, &run, &[(PAUSE_ENV, "2")]);
    let stderr = child.stderr.take().unwrap();
    let mut paused = false;
    for line in BufReader::new(stderr).lines() {
        if line.unwrap().contains("oac2-test: paused before rename") {
            paused = true;
            break;
        }
    }
    assert!(paused, "the writer never paused");
    child.kill().unwrap();
    assert_eq!(child.wait().unwrap().signal(), Some(9));
    let ckpts = checkpoint::list_checkpoints(&run).unwrap();
    assert_eq!(ckpts.len(), 1, "{ckpts:?}");
    assert_eq!(
        ckpts[0].0,
        200 + 2 * 100,
        "the first checkpoint (epoch 2) is the newest"
    );
    checkpoint::read(&ckpts[0].1).expect("the previous checkpoint is intact");
    let stale =
        checkpoint_file::stale_temp_files(&run.join("checkpoint/step-000000000600.ckpt")).unwrap();
    assert_eq!(
        stale.len(),
        1,
        "the interrupted write left its temporary file"
    );
    let out = oac2(&["resume"], &[&run]);
    assert!(out.status.success(), "{out:?}");
    assert_eq!(result(&run), want);
    assert!(
        checkpoint_file::stale_temp_files(&run.join("checkpoint/step-000000000600.ckpt"))
            .unwrap()
            .is_empty(),
        "the next write removed the stale temporary file"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

fn signal_then_resume(config_text: &str, name: &str, sig: &str, code: i32, index: u64) {
    let dir = tmp(name);
    let config = write_config(&dir, config_text);
    let want = reference(&dir, &config);
    let run = dir.join("signalled");
    let mut child = spawn_train(&config, &run, &[]);
    let (min_rows, extra) = kill_point(index, 2, 8);
    wait_for(&mut child, &run, min_rows, extra);
    let k = Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .unwrap();
    assert!(k.success());
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(code), "{out:?}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("resume with: oac2 resume"),
        "the message says how to resume: {stderr}"
    );
    let events = std::fs::read_to_string(run.join("events.jsonl")).unwrap();
    assert!(events.contains("\"stop_requested\"") && events.contains("\"stopped\""));
    assert!(!run.join("summary.json").exists());
    let out = oac2(&["resume"], &[&run]);
    assert!(out.status.success(), "{out:?}");
    assert_eq!(result(&run), want);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn sigint_writes_a_checkpoint_and_exits_then_resume_is_exact() {
    signal_then_resume(PENDULUM, "sigint", "-INT", 130, 100);
}

#[cfg(feature = "mujoco")]
#[test]
fn sigterm_on_hopper_writes_a_checkpoint_and_exits_then_resume_is_exact() {
    signal_then_resume(HOPPER, "sigterm", "-TERM", 143, 101);
}

/// Every file under `dir` with its bytes, except the lock file (each writer that takes the lock
/// writes its pid there: that is the lock's business, not the run's).
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if p.file_name().is_some_and(|n| n != train::lock::LOCK_FILE) {
                out.insert(p.clone(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

/// A run stopped (by the stop flag, as a signal would) after 3 epochs.
fn stopped_run(dir: &Path) -> PathBuf {
    let run = dir.join("run");
    let config = TrainConfig::from_toml(PENDULUM, Path::new("PENDULUM")).unwrap();
    let flag = std::sync::atomic::AtomicUsize::new(0);
    let mut progress = |p: &train::Progress| {
        if p.epoch == 3 {
            flag.store(2, std::sync::atomic::Ordering::SeqCst);
        }
        std::ops::ControlFlow::Continue(())
    };
    let outcome = train::train(
        &config,
        &run,
        train::RunOptions::default(),
        train::Hooks {
            progress: &mut progress,
            stop: Some(&flag),
        },
    )
    .unwrap();
    assert!(
        matches!(outcome, train::Outcome::Stopped { .. }),
        "{outcome:?}"
    );
    run
}

#[test]
fn broken_checkpoints_are_clear_errors_and_change_nothing_on_disk() {
    let dir = tmp("broken");
    let run = stopped_run(&dir);
    let (_, path) = checkpoint::list_checkpoints(&run).unwrap().pop().unwrap();
    let good = std::fs::read(&path).unwrap();
    let n = good.len();
    let mut flipped = good.clone();
    flipped[n / 2] ^= 0x40;
    let mut version = good.clone();
    version[8..12].copy_from_slice(&2u32.to_le_bytes());
    // Valid files (checksums right) of a future payload version and of the right schema
    // holding something else.
    let schema = checkpoint_file::encode(checkpoint::RUN_SCHEMA + 1, "a future payload").unwrap();
    let garbage = checkpoint_file::encode(checkpoint::RUN_SCHEMA, &(7u8, 1.5f32)).unwrap();
    for (what, bytes, expected) in [
        ("truncated", good[..n - 100].to_vec(), "truncated payload"),
        ("corrupted", flipped, "checksum mismatch"),
        ("wrong version", version, "unsupported format version 2"),
        ("wrong schema", schema, "payload schema is"),
        ("wrong payload", garbage, "does not decode"),
        ("empty", Vec::new(), "truncated header"),
    ] {
        std::fs::write(&path, &bytes).unwrap();
        let before = snapshot(&run);
        let out = oac2(&["resume"], &[&run]);
        assert_eq!(out.status.code(), Some(1), "{what}: {out:?}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            stderr.contains(expected) && stderr.contains(&path.display().to_string()),
            "{what}: {stderr}"
        );
        assert_eq!(snapshot(&run), before, "{what}: nothing on disk changed");
        let out = oac2(&["eval"], &[&run]);
        assert_eq!(out.status.code(), Some(1), "eval of {what}: {out:?}");
        assert_eq!(snapshot(&run), before, "eval of {what}: nothing changed");
    }
    // The intact file resumes.
    std::fs::write(&path, &good).unwrap();
    let out = oac2(&["resume"], &[&run]);
    assert!(out.status.success(), "{out:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn an_edited_config_or_shortened_metrics_is_refused_before_anything_changes() {
    let dir = tmp("mismatch");
    let run = stopped_run(&dir);
    let config_path = run.join("config.toml");
    let original = std::fs::read_to_string(&config_path).unwrap();
    std::fs::write(&config_path, original.replace("seed = 11", "seed = 12")).unwrap();
    let before = snapshot(&run);
    let out = oac2(&["resume"], &[&run]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("config.toml") && stderr.contains("differs"),
        "{stderr}"
    );
    assert_eq!(snapshot(&run), before);
    std::fs::write(&config_path, &original).unwrap();
    std::fs::write(run.join("metrics.csv"), "epoch\n").unwrap();
    let before = snapshot(&run);
    let out = oac2(&["resume"], &[&run]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("metrics.csv"), "{stderr}");
    assert_eq!(snapshot(&run), before);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_configs_are_errors_naming_the_key_and_create_no_run_folder() {
    let dir = tmp("bad-config");
    for (text, needles) in [
        (
            "env = \"Pendulum-v1\"\nbogus_key = 3\n",
            vec!["bogus_key", "unknown field"],
        ),
        ("[sac]\nlearning_rate = 0.1\n", vec!["learning_rate"]),
        ("[sac]\ngamma = 2.5\n", vec!["sac.gamma", "2.5"]),
        ("[explore]\ndelta = 0.0\n", vec!["explore.delta", "0"]),
        ("seed = \"zero\"\n", vec!["seed"]),
        (
            "env = \"Hopper-v5\"\n[env_options]\nctrl_cost = 1\n",
            vec!["ctrl_cost"],
        ),
        ("env = \"Walker-v0\"\n", vec!["Walker-v0"]),
        // Issue 12: sizes beyond their bounds, or beyond the machine's memory, aborted.
        (
            "[sac]\nbatch_size = 1000000000000\n",
            vec!["sac.batch_size", "1000000000000"],
        ),
        (
            "[sac]\nhidden = [1000000000]\n",
            vec!["sac.hidden", "1000000000"],
        ),
        (
            "eval_episodes = 1000000000000\n",
            vec!["eval_episodes", "1000000000000"],
        ),
        (
            "num_envs = 1000000000000\n",
            vec!["num_envs", "1000000000000"],
        ),
        // Within every bound, but 33 TB of replay: more than any machine running the tests.
        (
            "replay_capacity = 1000000000000\n",
            vec!["needs about 33.0 TB", "replay_capacity = 1000000000000"],
        ),
        (
            "[sac]\nhidden = [65536, 65536, 65536]\n",
            vec!["needs about", "sac.hidden = [65536, 65536, 65536]"],
        ),
    ] {
        let config = write_config(&dir, text);
        let out_dir = dir.join("run");
        let out = oac2(
            &["train", "--config"],
            &[&config, Path::new("--out"), &out_dir],
        );
        assert_eq!(out.status.code(), Some(1), "{text}: {out:?}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        for n in needles {
            assert!(stderr.contains(n), "{text}: `{n}` missing from {stderr}");
        }
        assert!(!out_dir.exists(), "{text}: a run folder was created");
        let out = oac2(&["train", "--print-config", "--config"], &[&config]);
        assert_eq!(out.status.code(), Some(1), "--print-config of {text}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn print_config_shows_file_values_overridden_by_flags_and_reads_back() {
    let dir = tmp("print-config");
    let config = write_config(&dir, PENDULUM);
    let out = oac2(
        &[
            "train",
            "--print-config",
            "--seed",
            "5",
            "--algo",
            "sac",
            "--config",
        ],
        &[&config],
    );
    assert!(out.status.success(), "{out:?}");
    let text = String::from_utf8(out.stdout).unwrap();
    let got = TrainConfig::from_toml(&text, Path::new("stdout")).unwrap();
    let mut want = TrainConfig::from_toml(PENDULUM, Path::new("PENDULUM")).unwrap();
    want.seed = 5;
    want.algo = oac2::agent::explore::Algo::Sac;
    assert_eq!(got, want);
    // Keys the file leaves out keep the paper's defaults, and the printout names them all.
    assert_eq!(got.sac.lr, 3e-4);
    for key in [
        "replay_capacity",
        "[sac]",
        "gamma",
        "[explore]",
        "min_entropy",
    ] {
        assert!(text.contains(key), "{key} missing from {text}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn eval_loads_the_final_policy_and_prints_mean_and_std() {
    let dir = tmp("eval");
    let config = write_config(&dir, PENDULUM);
    let run = dir.join("run");
    let o = oac2(&["train", "--config"], &[&config, Path::new("--out"), &run]);
    assert!(o.status.success(), "{o:?}");
    let (_, sha) = result(&run);
    let (loaded, sac) = train::load_policy(&run).unwrap();
    assert_eq!(
        sac.params_sha256(),
        sha,
        "the newest checkpoint holds the final agent"
    );
    assert_eq!(loaded, TrainConfig::load(&run.join("config.toml")).unwrap());
    let out = oac2(&["eval", "--episodes", "3", "--seed", "7"], &[&run]);
    assert!(out.status.success(), "{out:?}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let (mean, std, returns) = train::evaluate_policy(&loaded, &sac, 3, 7).unwrap();
    assert_eq!(returns.len(), 3);
    assert!(
        stdout.contains(&format!("{mean:.2} ± {std:.2}")),
        "{stdout} vs {mean} ± {std}"
    );
    // A finished run does not resume.
    let out = oac2(&["resume"], &[&run]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("already finished"));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Spawns a Pendulum run that pauses in its first checkpoint write (so it holds its folder for
/// as long as the test needs) and returns once it has paused.
fn paused_writer(config: &Path, run: &Path) -> Child {
    let mut child = spawn_train(config, run, &[(PAUSE_ENV, "1")]);
    let stderr = child.stderr.take().unwrap();
    let paused = BufReader::new(stderr)
        .lines()
        .any(|l| l.unwrap().contains("oac2-test: paused before rename"));
    assert!(paused, "the writer never paused");
    child
}

#[test]
fn issue_12_a_second_writer_is_refused_at_once_naming_the_first_and_changes_nothing() {
    let dir = tmp("two-writers");
    let config = write_config(&dir, PENDULUM);
    let run = dir.join("run");
    let mut first = paused_writer(&config, &run);
    let holder = format!("is in use by process {}", first.id());
    let before = snapshot(&run);
    let (c, r) = (config.to_str().unwrap(), run.to_str().unwrap());
    for (what, args, refusal) in [
        (
            "train --force",
            vec!["train", "--config", c, "--seed", "8", "--force", "--out", r],
            holder.as_str(),
        ),
        (
            "train",
            vec!["train", "--config", c, "--out", r],
            "already holds files",
        ),
        ("resume", vec!["resume", r], holder.as_str()),
    ] {
        let t0 = Instant::now();
        let out = oac2(&args, &[]);
        assert_eq!(out.status.code(), Some(1), "{what}: {out:?}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(refusal), "{what}: {stderr}");
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "{what} did not fail at once"
        );
        assert_eq!(snapshot(&run), before, "{what} changed the run folder");
    }
    // The lock dies with its holder, however it ends: a SIGKILLed run leaves none behind.
    first.kill().unwrap();
    first.wait().unwrap();
    let out = oac2(&["train", "--config", c, "--force", "--out", r], &[]);
    assert!(out.status.success(), "after the first writer died: {out:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn issue_12_force_removes_only_the_files_the_run_wrote() {
    let dir = tmp("force-keeps");
    let run = stopped_run(&dir);
    let ck = run.join("checkpoint");
    let own_temp = ck.join(".step-000000000500.ckpt.tmp.4242");
    std::fs::write(&own_temp, b"an interrupted write").unwrap();
    let user_files = [
        run.join("notes.txt"),
        ck.join("keep.txt"),
        ck.join("step-1.ckpt.bak"),
    ];
    for f in &user_files {
        std::fs::write(f, b"the user's").unwrap();
    }
    assert!(!checkpoint::list_checkpoints(&run).unwrap().is_empty());
    let mut config = TrainConfig::from_toml(PENDULUM, Path::new("PENDULUM")).unwrap();
    config.total_steps = 300;
    config.checkpoint_every = 100;
    train::run(
        &config,
        &run,
        train::RunOptions { force: true },
        &mut |_| std::ops::ControlFlow::Continue(()),
    )
    .unwrap();
    for f in &user_files {
        assert_eq!(std::fs::read(f).unwrap(), b"the user's", "{}", f.display());
    }
    assert!(
        !own_temp.exists(),
        "the run's own temporary file is removed"
    );
    let now = checkpoint::list_checkpoints(&run).unwrap();
    assert_eq!(now.iter().map(|c| c.0).collect::<Vec<_>>(), vec![300]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn issue_12_eval_of_more_episodes_than_instances_allowed_is_an_error() {
    let dir = tmp("eval-bounds");
    let run = stopped_run(&dir);
    let out = oac2(&["eval", "--episodes", "1000000000000"], &[&run]);
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("1000000000000") && stderr.contains("between 1 and 1048576"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn issue_12_sighup_writes_a_checkpoint_and_exits_then_resume_is_exact() {
    signal_then_resume(PENDULUM, "sighup", "-HUP", 129, 102);
}

/// With many envs one step's updates take long: a stop between them checkpoints there (the
/// updates still owed are in the checkpoint), and the resumed run is the same bits.
#[test]
fn issue_12_a_stop_between_the_updates_of_one_env_step_resumes_exactly() {
    let text = r#"
env = "Pendulum-v1"
algo = "oac2"
seed = 5
num_envs = 512
total_steps = 2560
warmup = 512
epoch_steps = 1024
eval_episodes = 2
checkpoint_every = 1
[sac]
hidden = [64, 64]
batch_size = 64
"#;
    let config = TrainConfig::from_toml(text, Path::new("config")).unwrap();
    let dir = tmp("mid-update-stop");
    let keep = |_: &train::Progress| std::ops::ControlFlow::Continue(());
    let want = train::run(&config, &dir.join("reference"), Default::default(), &mut {
        keep
    })
    .unwrap();
    let mut stopped_mid_step = 0;
    for (k, delay_ms) in [5u64, 20, 60].into_iter().enumerate() {
        let run = dir.join(format!("stopped{k}"));
        let flag = std::sync::atomic::AtomicUsize::new(0);
        let (tx, rx) = std::sync::mpsc::channel::<()>();
        let mut progress = move |p: &train::Progress| {
            if p.env_steps > 512 {
                let _ = tx.send(());
            }
            std::ops::ControlFlow::Continue(())
        };
        let outcome = std::thread::scope(|s| {
            let flag = &flag;
            s.spawn(move || {
                if rx.recv().is_ok() {
                    std::thread::sleep(Duration::from_millis(delay_ms));
                    flag.store(15, std::sync::atomic::Ordering::SeqCst);
                }
            });
            let hooks = train::Hooks {
                progress: &mut progress,
                stop: Some(flag),
            };
            let outcome = train::train(&config, &run, Default::default(), hooks).unwrap();
            // Ends the signalling thread if it is still waiting.
            drop(progress);
            outcome
        });
        let train::Outcome::Stopped { checkpoint: c, .. } = outcome else {
            panic!("stop {k} came too late: {outcome:?}");
        };
        let left = checkpoint::read(&c).unwrap().v3.updates_left;
        assert!(left < 512, "{left}");
        stopped_mid_step += usize::from(left > 0);
        let resumed = train::resume(
            &run,
            None,
            train::Hooks {
                progress: &mut { keep },
                stop: None,
            },
        )
        .unwrap();
        let train::Outcome::Finished(got) = resumed else {
            panic!("{resumed:?}")
        };
        assert_eq!(
            got.params_sha256, want.params_sha256,
            "stop {k} ({left} owed)"
        );
        assert_eq!(
            std::fs::read_to_string(run.join("metrics.csv")).unwrap(),
            std::fs::read_to_string(dir.join("reference/metrics.csv")).unwrap()
        );
    }
    assert!(
        stopped_mid_step > 0,
        "no stop landed between the updates of a step"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// An edited value in metrics.csv (same length, header intact) is refused: the checkpoint
/// keeps the SHA-256 of the rows it saw.
#[test]
fn issue_12_an_edited_metrics_value_is_refused_before_anything_changes() {
    let dir = tmp("edited-metrics");
    let run = stopped_run(&dir);
    let path = run.join("metrics.csv");
    let text = std::fs::read_to_string(&path).unwrap();
    let row = text.lines().nth(1).unwrap();
    // Same length: change one digit of the eval return of epoch 1.
    let field = row.split(',').nth(2).unwrap();
    let digit = field.rfind(|c: char| c.is_ascii_digit()).unwrap();
    let mut edited_field = field.to_string();
    let d = edited_field.as_bytes()[digit];
    edited_field.replace_range(digit..=digit, if d == b'1' { "2" } else { "1" });
    let edited = text.replacen(field, &edited_field, 1);
    assert_eq!(edited.len(), text.len());
    std::fs::write(&path, &edited).unwrap();
    let before = snapshot(&run);
    let out = oac2(&["resume"], &[&run]);
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("metrics.csv") && stderr.contains("were changed"),
        "{stderr}"
    );
    assert_eq!(snapshot(&run), before);
    std::fs::write(&path, &text).unwrap();
    assert!(oac2(&["resume"], &[&run]).status.success());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A version 2 checkpoint (before the metrics hash) still resumes, exactly.
#[test]
fn issue_12_a_version_2_checkpoint_still_resumes() {
    let dir = tmp("v2");
    let config = write_config(&dir, PENDULUM);
    let want = reference(&dir, &config);
    let run = stopped_run(&dir);
    let (_, path) = checkpoint::list_checkpoints(&run).unwrap().pop().unwrap();
    let ckpt = checkpoint::read(&path).unwrap();
    assert_eq!(ckpt.v3.updates_left, 0);
    // Re-encode the same state without the version 3 fields, as version 2 wrote it.
    let bytes = std::fs::read(&path).unwrap();
    let payload = &bytes[checkpoint_file::HEADER_LEN..];
    let v3_len = postcard::to_allocvec(&ckpt.v3).unwrap().len();
    let v2 = checkpoint_file::encode_encoded(
        checkpoint::RUN_SCHEMA_V2,
        &payload[..payload.len() - v3_len],
    );
    std::fs::write(&path, v2).unwrap();
    assert_eq!(
        checkpoint::read(&path).unwrap().v3,
        checkpoint::V3::default()
    );
    let out = oac2(&["resume"], &[&run]);
    assert!(out.status.success(), "{out:?}");
    assert_eq!(result(&run), want);
    std::fs::remove_dir_all(&dir).unwrap();
}
