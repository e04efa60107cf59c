//! `scripts/reproduce.sh`'s bookkeeping, without training anything: which cells a budget and
//! `CELLS` select, where a budget's runs live, what `status` says of them, what `collect` copies
//! (finished runs, or with `PARTIAL=1` unfinished ones too), and a bad `STEPS` or `NICE` refused.

use std::path::Path;
use std::process::{Command, Output};

fn script(runs: &Path, cmd: &str, env: &[(&str, &str)]) -> Output {
    let mut c = Command::new("bash");
    c.arg(concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/reproduce.sh"))
        .arg(cmd)
        .arg(runs);
    for var in ["STEPS", "CELLS", "PARTIAL", "DOCS", "SEEDS", "NICE"] {
        c.env_remove(var);
    }
    c.envs(env.iter().copied()).output().unwrap()
}

fn stdout(o: &Output) -> String {
    assert!(o.status.success(), "{o:?}");
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// A run folder of ours that reached `steps` (finished: with a summary.json).
fn fake_run(runs: &Path, name: &str, steps: u64, finished: bool) {
    let dir = runs.join(name);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("metrics.csv"),
        format!("epoch,env_steps,eval_return_mean\n1,11000,5\n2,{steps},7\n"),
    )
    .unwrap();
    std::fs::write(dir.join("config.toml"), "env = \"Hopper-v5\"\n").unwrap();
    if finished {
        std::fs::write(dir.join("summary.json"), "{}").unwrap();
    }
}

#[test]
fn a_budget_and_cells_select_the_runs_and_status_says_where_they_are() {
    let tmp = tempfile::tempdir().unwrap();
    let runs = tmp.path().join("runs");
    let docs = tmp.path().join("docs");
    fake_run(&runs, "Hopper-v5_oac2_s0", 250_000, false);
    fake_run(&runs, "Hopper-v5_sac_s0", 1_000_000, true);
    let env = [
        ("STEPS", "1000000"),
        ("CELLS", "^Hopper-v5_(sac|oac2)_"),
        ("DOCS", docs.to_str().unwrap()),
    ];
    let status = stdout(&script(&runs, "status", &env));
    let lines: Vec<&str> = status.lines().collect();
    // Seed by seed, SAC then OAC2; no SB3, no OAC, no other task.
    let names: Vec<&str> = lines
        .iter()
        .map(|l| l.split_whitespace().next().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "Hopper-v5_sac_s0",
            "Hopper-v5_oac2_s0",
            "Hopper-v5_sac_s1",
            "Hopper-v5_oac2_s1",
            "Hopper-v5_sac_s2",
            "Hopper-v5_oac2_s2"
        ],
        "{status}"
    );
    assert!(lines[0].ends_with(" done"), "{status}");
    assert!(lines[1].ends_with(" partial (250000 steps)"), "{status}");
    assert!(lines[2].ends_with(" not started"), "{status}");

    // Only the finished run is collected, with its small files...
    stdout(&script(&runs, "collect", &env));
    assert!(docs.join("Hopper-v5_sac_s0/metrics.csv").is_file());
    assert!(docs.join("Hopper-v5_sac_s0/summary.json").is_file());
    assert!(!docs.join("Hopper-v5_oac2_s0").exists());
    // ...and with PARTIAL=1 the unfinished one too, so far as it has got: its whole lines (a
    // run still going may be caught mid-line).
    let live = runs.join("Hopper-v5_oac2_s0/metrics.csv");
    let mut text = std::fs::read_to_string(&live).unwrap();
    text.push_str("3,251000,8.");
    std::fs::write(&live, text).unwrap();
    let partial = [env[0], env[1], env[2], ("PARTIAL", "1")];
    stdout(&script(&runs, "collect", &partial));
    let got = std::fs::read_to_string(docs.join("Hopper-v5_oac2_s0/metrics.csv")).unwrap();
    assert!(got.ends_with("\n2,250000,7\n"), "{got}");
    assert!(std::fs::read_to_string(&live).unwrap().ends_with("8."));
    assert!(!docs.join("Hopper-v5_oac2_s0/summary.json").exists());
    // A run collected whole counts as done wherever its run folder is.
    std::fs::remove_dir_all(runs.join("Hopper-v5_sac_s0")).unwrap();
    let status = stdout(&script(&runs, "status", &env));
    assert!(
        status
            .lines()
            .next()
            .unwrap()
            .contains("done (collected in"),
        "{status}"
    );
}

#[test]
fn the_first_budget_keeps_its_cells_and_folders() {
    let tmp = tempfile::tempdir().unwrap();
    let status = stdout(&script(tmp.path(), "status", &[]));
    // All 30 cells: SB3 and our three algorithms, three tasks, three seeds; the committed
    // 100k runs count as done.
    assert_eq!(status.lines().count(), 30, "{status}");
    assert!(
        status
            .lines()
            .all(|l| l.contains("done (collected in docs/reproduction/")),
        "{status}"
    );
}

#[test]
fn a_bad_budget_is_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    for bad in ["abc", "0", "-5", "1e6"] {
        let out = script(tmp.path(), "status", &[("STEPS", bad)]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{bad}: {stderr}");
        assert!(
            stderr.contains(&format!(
                "STEPS={bad}: expected a positive whole number of environment steps"
            )),
            "{stderr}"
        );
    }
}

#[test]
fn a_bad_niceness_is_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    for bad in ["x", "20", "-21", "1.5", "08", ""] {
        let out = script(tmp.path(), "status", &[("NICE", bad)]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        if bad.is_empty() {
            // Empty is unset: the default.
            assert!(out.status.success(), "{stderr}");
            continue;
        }
        assert_eq!(out.status.code(), Some(2), "{bad}: {stderr}");
        assert!(
            stderr.contains(&format!("NICE={bad}: expected a niceness from -20 to 19")),
            "{stderr}"
        );
    }
    for good in ["0", "19", "-20", "10"] {
        let out = script(tmp.path(), "status", &[("NICE", good)]);
        assert!(out.status.success(), "{good}: {out:?}");
    }
}

#[test]
fn status_gives_a_partial_run_its_pace_over_its_last_epochs() {
    let tmp = tempfile::tempdir().unwrap();
    let runs = tmp.path().join("runs");
    fake_run(&runs, "Hopper-v5_oac2_s0", 36_000, false);
    fake_run(&runs, "Hopper-v5_sac_s0", 12_000, false);
    // The warm-up epoch (1 s), five slow epochs (100 s each), then twenty at 5 s: the last
    // twenty are 20 000 steps in 100 s, 200 steps/s; 964 000 left, 4820 s.
    let mut timing = String::from("epoch,env_steps,wall_s,env_steps_per_s,updates_per_s\n");
    timing.push_str("1,11000,1.0,11000,1000\n");
    for e in 2..=26u64 {
        let wall = if e <= 6 { 100.0 } else { 5.0 };
        timing.push_str(&format!("{e},{},{wall},0,0\n", 10_000 + 1000 * e));
    }
    std::fs::write(runs.join("Hopper-v5_oac2_s0/timing.csv"), timing).unwrap();
    // Only the warm-up epoch so far: no pace to give.
    std::fs::write(
        runs.join("Hopper-v5_sac_s0/timing.csv"),
        "epoch,env_steps,wall_s,env_steps_per_s,updates_per_s\n1,11000,1.0,11000,1000\n",
    )
    .unwrap();
    let docs = tmp.path().join("docs");
    let env = [
        ("STEPS", "1000000"),
        ("CELLS", "^Hopper-v5_(sac|oac2)_s0$"),
        ("DOCS", docs.to_str().unwrap()),
    ];
    let status = stdout(&script(&runs, "status", &env));
    let line = |name: &str| {
        status
            .lines()
            .find(|l| l.starts_with(name))
            .unwrap_or_else(|| panic!("{name} not in {status}"))
            .to_string()
    };
    assert!(
        line("Hopper-v5_oac2_s0").ends_with(
            " partial (36000 steps; 200 steps/s over its last 20 epochs, about 80 min left)"
        ),
        "{status}"
    );
    assert!(
        line("Hopper-v5_sac_s0").ends_with(" partial (12000 steps)"),
        "{status}"
    );
}
