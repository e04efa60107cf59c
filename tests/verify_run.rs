//! `train::verify` and `oac2 verify-run`: a run folder's recorded epochs are what this build
//! computes from its `config.toml`. The committed reproduction runs (docs/reproduction, trained
//! over sessions 6–9 with the code of that time) replay bit for bit; a changed digit, a changed parameter
//! hash and bad folders are reported by name; the recorded folder is only read.

use oac2::agent::explore::Algo;
use oac2::agent::sac::SacConfig;
use oac2::train::verify::{Epochs, Mismatch, VerifyError, verify_run};
use oac2::train::{self, Progress, RunOptions, TrainConfig};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

fn reproduction(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("docs/reproduction")
        .join(name)
}

fn quiet(_: &Progress) {}

/// A fresh folder under the temporary directory.
fn scratch() -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix("oac2-verify-test-")
        .tempdir()
        .unwrap()
}

/// Every file of `dir` (not recursing) and its bytes.
fn snapshot(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .map(|p| {
            let bytes = std::fs::read(&p).unwrap();
            (p, bytes)
        })
        .collect();
    files.sort();
    files
}

/// The first epoch of each committed seed-0 run of `env` (SAC, OAC, OAC2) replays to the
/// same 17 values, and the folder is left as it was.
fn committed_runs_replay(env: &str) {
    for algo in ["sac", "oac", "oac2"] {
        let run = reproduction(&format!("{env}_{algo}_s0"));
        let before = snapshot(&run);
        let tmp = scratch();
        let v = verify_run(&run, Epochs::First(1), tmp.path(), &mut quiet, None).unwrap();
        assert_eq!(v.mismatches, Vec::<Mismatch>::new(), "{}", run.display());
        assert_eq!((v.epochs, v.values), (1, 17));
        assert_eq!(v.recorded_epochs, 90);
        assert!(
            v.params_sha256.is_none(),
            "one epoch of 90: no hash to compare"
        );
        assert!(v.passed());
        assert_eq!(snapshot(&run), before, "{} was changed", run.display());
        // The scratch run was removed.
        assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0);
    }
}

#[test]
fn committed_hopper_runs_replay_bit_for_bit() {
    committed_runs_replay("Hopper-v5");
}

#[test]
fn committed_halfcheetah_runs_replay_bit_for_bit() {
    committed_runs_replay("HalfCheetah-v5");
}

#[test]
fn committed_ant_runs_replay_bit_for_bit() {
    committed_runs_replay("Ant-v5");
}

/// A finished three-epoch Pendulum run in `dir`.
fn pendulum_run(dir: &Path) {
    let config = TrainConfig {
        env: "Pendulum-v1".into(),
        algo: Algo::Oac2,
        seed: 7,
        total_steps: 200 + 3 * 100,
        warmup: 200,
        epoch_steps: 100,
        eval_episodes: 2,
        checkpoint_every: 2,
        sac: SacConfig {
            hidden: vec![32, 32],
            ..SacConfig::default()
        },
        ..TrainConfig::default()
    };
    train::run(&config, dir, RunOptions::default(), &mut |_| {
        ControlFlow::Continue(())
    })
    .unwrap();
}

/// Replaces the `column` value of `epoch` in `run`'s metrics.csv by `value`; the old text.
fn edit_metric(run: &Path, epoch: usize, column: &str, value: &str) -> String {
    let path = run.join("metrics.csv");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let c = lines[0].split(',').position(|h| h == column).unwrap();
    let mut fields: Vec<String> = lines[epoch].split(',').map(str::to_string).collect();
    let old = std::mem::replace(&mut fields[c], value.to_string());
    lines[epoch] = fields.join(",");
    std::fs::write(&path, lines.join("\n") + "\n").unwrap();
    old
}

#[test]
fn every_epoch_and_the_parameter_hash_of_a_finished_run_replay() {
    let tmp = scratch();
    let run = tmp.path().join("run");
    pendulum_run(&run);
    let v = verify_run(&run, Epochs::All, tmp.path(), &mut quiet, None).unwrap();
    assert!(v.passed(), "{v:?}");
    assert_eq!((v.epochs, v.recorded_epochs, v.values), (3, 3, 51));
    let (recorded, computed) = v.params_sha256.clone().expect("all epochs: hash compared");
    assert_eq!(recorded, computed);
    assert_eq!(recorded.len(), 64);
    // Fewer epochs than the run has: the hash after them is not recorded anywhere.
    let mut seen = Vec::new();
    let mut watch = |p: &Progress| seen.push(*p);
    let two = verify_run(&run, Epochs::First(2), tmp.path(), &mut watch, None).unwrap();
    assert!(two.passed() && two.params_sha256.is_none() && two.epochs == 2);
    // The progress is the replay's: 200 warm-up steps and 2 epochs of 100, out of 400.
    let ends: Vec<_> = seen
        .iter()
        .filter(|p| p.eval_return_mean.is_some())
        .collect();
    assert_eq!(ends.len(), 2);
    assert!(
        seen.iter().all(|p| p.total_steps == 400 && p.epochs == 2),
        "{seen:?}"
    );
    assert_eq!(seen.last().map(|p| (p.env_steps, p.epoch)), Some((400, 2)));
}

#[test]
fn a_changed_value_is_named_with_its_epoch_column_and_both_texts() {
    let tmp = scratch();
    let run = tmp.path().join("run");
    pendulum_run(&run);
    let old = edit_metric(&run, 2, "critic_loss", "0.125");
    let v = verify_run(&run, Epochs::All, tmp.path(), &mut quiet, None).unwrap();
    assert!(!v.passed());
    assert_eq!(
        v.mismatches,
        vec![Mismatch {
            epoch: 2,
            column: "critic_loss".into(),
            recorded: "0.125".into(),
            computed: old.clone(),
        }]
    );
    // Only epoch 1 replayed: the edit in epoch 2 is not looked at.
    assert!(
        verify_run(&run, Epochs::First(1), tmp.path(), &mut quiet, None)
            .unwrap()
            .passed()
    );

    // The last bit of a value: `f64` text that parses to the neighbouring double.
    edit_metric(&run, 2, "critic_loss", &old);
    let x: f64 = old.parse().unwrap();
    let next = f64::from_bits(x.to_bits() + 1).to_string();
    edit_metric(&run, 3, "alpha", &next);
    let v = verify_run(&run, Epochs::All, tmp.path(), &mut quiet, None).unwrap();
    assert_eq!(v.mismatches.len(), 1, "{v:?}");
    assert_eq!(
        (v.mismatches[0].epoch, v.mismatches[0].column.as_str()),
        (3, "alpha")
    );

    // A value of a megabyte is quoted clipped, both ends kept.
    edit_metric(&run, 3, "alpha", &format!("1{}9", "0".repeat(1 << 20)));
    let v = verify_run(&run, Epochs::All, tmp.path(), &mut quiet, None).unwrap();
    let quoted = &v.mismatches[0].recorded;
    assert!(quoted.chars().count() < 300, "{} characters", quoted.len());
    assert!(
        quoted.starts_with("100") && quoted.ends_with("009") && quoted.contains(" characters) ")
    );
}

#[test]
fn a_changed_parameter_hash_fails_the_replay_of_every_epoch() {
    let tmp = scratch();
    let run = tmp.path().join("run");
    pendulum_run(&run);
    let path = run.join("summary.json");
    let text = std::fs::read_to_string(&path).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let sha = v["params_sha256"].as_str().unwrap();
    let flipped = if sha.starts_with('0') { "1" } else { "0" };
    std::fs::write(&path, text.replace(sha, &format!("{flipped}{}", &sha[1..]))).unwrap();
    let v = verify_run(&run, Epochs::All, tmp.path(), &mut quiet, None).unwrap();
    assert!(v.mismatches.is_empty());
    assert!(!v.passed(), "{v:?}");
    let (recorded, computed) = v.params_sha256.unwrap();
    assert_ne!(recorded, computed);
    assert_eq!(&recorded[1..], &computed[1..]);
}

#[test]
fn folders_that_cannot_be_replayed_are_errors_naming_what_is_wrong() {
    let tmp = scratch();
    let err = |run: &Path, epochs| {
        verify_run(run, epochs, tmp.path(), &mut quiet, None)
            .unwrap_err()
            .to_string()
    };
    // A peer's run folder (SB3's: run.json and metrics.csv).
    let sb3 = reproduction("Hopper-v5_sb3-sac_s0");
    let e = err(&sb3, Epochs::First(1));
    assert!(
        e.contains("no config.toml") && e.contains("Hopper-v5_sb3-sac_s0"),
        "{e}"
    );

    let run = tmp.path().join("run");
    let e = err(&run, Epochs::First(1));
    assert!(e.contains("is not a folder") && e.contains("run"), "{e}");
    pendulum_run(&run);
    let e = err(&run.join("metrics.csv"), Epochs::First(1));
    assert!(e.contains("metrics.csv is not a folder"), "{e}");
    for asked in [0, 4] {
        let e = err(&run, Epochs::First(asked));
        assert!(
            e.contains(&format!("--epochs {asked}")) && e.contains("1 to 3"),
            "{e}"
        );
    }
    let metrics = run.join("metrics.csv");
    let good = std::fs::read_to_string(&metrics).unwrap();

    // A last line cut mid-write is not an epoch.
    std::fs::write(&metrics, format!("{good}4,1")).unwrap();
    let v = verify_run(&run, Epochs::All, tmp.path(), &mut quiet, None).unwrap();
    assert!(v.passed() && v.recorded_epochs == 3, "{v:?}");

    let header = good.lines().next().unwrap();
    let cases = [
        (String::new(), "line 1: no header line"),
        (format!("{header}\n"), "records no epoch"),
        ("step,x\n1,2\n".to_string(), "header starting with `epoch`"),
        (
            format!("{header}\n1,2,3\n"),
            "line 2: 3 fields, the header has 17",
        ),
        (
            good.replacen("\n2,", "\n5,", 1),
            "line 3: epoch `5`, expected 2",
        ),
        (
            good.replacen(",unsolved_fraction\n", ",unsolved\n", 1),
            "a run of another version",
        ),
        (
            format!("{}\n1\n", "x".repeat(1 << 20)),
            "expected a header starting with `epoch`, got `xxx",
        ),
    ];
    for (text, expected) in cases {
        std::fs::write(&metrics, &text).unwrap();
        let e = err(&run, Epochs::All);
        assert!(
            e.contains(expected) && e.contains("metrics.csv"),
            "{expected}: {e}"
        );
        assert!(e.len() < 1000, "{expected}: an error of {} bytes", e.len());
    }
    std::fs::write(&metrics, &good).unwrap();

    // The scratch parent must be a folder that can be written.
    let missing = tmp.path().join("no-such-folder");
    let e = verify_run(&run, Epochs::First(1), &missing, &mut quiet, None).unwrap_err();
    assert!(matches!(e, VerifyError::Scratch { .. }), "{e}");
    assert!(e.to_string().contains("no-such-folder"), "{e}");
}

#[test]
fn a_raised_stop_flag_ends_the_replay_without_a_verdict() {
    let tmp = scratch();
    let run = tmp.path().join("run");
    pendulum_run(&run);
    let flag = std::sync::atomic::AtomicUsize::new(15);
    let e = verify_run(&run, Epochs::All, tmp.path(), &mut quiet, Some(&flag)).unwrap_err();
    assert!(matches!(e, VerifyError::Stopped { reason: 15, .. }), "{e}");
    // Only the recorded run is left in the parent: the replay's scratch folder was removed.
    assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 1);
}

#[test]
fn cli_verify_run_prints_pass_or_each_differing_value_and_sets_the_exit_code() {
    let tmp = scratch();
    let run = tmp.path().join("run");
    pendulum_run(&run);
    let cli = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_oac2"))
            .arg("verify-run")
            .args(args)
            .arg("--scratch")
            .arg(tmp.path())
            .arg(&run)
            .output()
            .unwrap()
    };
    let ok = cli(&["--epochs", "all"]);
    let out = String::from_utf8_lossy(&ok.stdout);
    assert!(ok.status.success(), "{ok:?}");
    assert!(
        out.starts_with("PASS ")
            && out.contains(
                "epochs 1–3 of 3 recorded, 51 values, bit-identical; params sha256 equal"
            ),
        "{out}"
    );

    edit_metric(&run, 1, "eval_return_mean", "-1");
    let bad = cli(&[]);
    let out = String::from_utf8_lossy(&bad.stdout);
    assert_eq!(bad.status.code(), Some(1), "{bad:?}");
    assert!(
        out.starts_with("FAIL ") && out.contains("1 differ"),
        "{out}"
    );
    assert!(
        out.contains("    epoch 1 eval_return_mean: recorded -1, computed "),
        "{out}"
    );

    for bad_epochs in ["0", "-2", "some"] {
        let o = cli(&["--epochs", bad_epochs]);
        assert_eq!(o.status.code(), Some(2), "{bad_epochs}: {o:?}");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains("not a whole number >= 1 or `all`"), "{e}");
    }
}
