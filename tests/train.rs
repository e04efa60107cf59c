//! End-to-end tests of the training loop on Pendulum-v1: learning, bit-reproducibility
//! (repeat, thread counts, number of envs, seeds), bad environment output, the run folder.
//!
//! The learning tests for seeds 1 and 2 are `#[ignore]`d (expensive); run them with
//! `cargo test --release --test train -- --ignored`.

use oac2::agent::explore::Algo;
use oac2::agent::sac::SacConfig;
use oac2::env::pendulum::Pendulum;
use oac2::env::{EnvError, StepOut, VecEnv};
use oac2::rng::Purpose;
use oac2::train::{self, RunOptions, TrainConfig, TrainError};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

fn tmp(name: &str) -> PathBuf {
    let p = std::env::temp_dir().join(format!("oac2-train-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&p);
    p
}

fn keep_going(_: &train::Progress) -> ControlFlow<()> {
    ControlFlow::Continue(())
}

/// A short run for the reproducibility tests: warm-up 200, then 2 epochs of 100 steps.
fn short(algo: Algo, seed: u64, num_envs: usize) -> TrainConfig {
    TrainConfig {
        env: "Pendulum-v1".into(),
        algo,
        seed,
        total_steps: 200 + 2 * 100 * num_envs as u64,
        num_envs,
        warmup: 200,
        epoch_steps: 100 * num_envs as u64,
        eval_episodes: 2,
        sac: SacConfig {
            hidden: vec![64, 64],
            ..SacConfig::default()
        },
        ..TrainConfig::default()
    }
}

/// `(metrics.csv, summary.json)` of a run of `config` on a pool of `threads` threads.
fn run_files(config: &TrainConfig, threads: usize, name: &str) -> (String, String) {
    let dir = tmp(name);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| train::run(config, &dir, RunOptions::default(), &mut keep_going))
        .unwrap();
    let read = |f: &str| std::fs::read_to_string(dir.join(f)).unwrap();
    let out = (read("metrics.csv"), read("summary.json"));
    assert!(dir.join("timing.csv").exists());
    std::fs::remove_dir_all(&dir).unwrap();
    out
}

#[test]
fn same_seed_gives_identical_bits_on_1_2_and_8_threads() {
    for (algo, n) in [(Algo::Oac2, 1), (Algo::Oac2TrustRegion, 80)] {
        let config = TrainConfig {
            // 80 envs put the Q_UB evaluation and the exploration solver on several rayon
            // blocks; the batch of 256 spreads the losses over 4 blocks.
            total_steps: if n == 80 { 160 + 160 } else { 400 },
            warmup: if n == 80 { 160 } else { 200 },
            epoch_steps: if n == 80 { 160 } else { 100 },
            ..short(algo, 3, n)
        };
        let base = run_files(&config, 1, &format!("threads1-{n}"));
        assert_eq!(
            base.0.lines().count(),
            1 + config.epochs() as usize,
            "{}",
            base.0
        );
        for threads in [2, 8] {
            let other = run_files(&config, threads, &format!("threads{threads}-{n}"));
            assert_eq!(
                base.0, other.0,
                "{algo:?} N={n}: metrics differ on {threads} threads"
            );
            assert_eq!(
                base.1, other.1,
                "{algo:?} N={n}: summary differs on {threads} threads"
            );
        }
    }
}

#[test]
fn each_number_of_envs_is_reproducible_and_they_differ() {
    let one = run_files(&short(Algo::Oac, 5, 1), 2, "n1");
    let four_a = run_files(&short(Algo::Oac, 5, 4), 2, "n4a");
    let four_b = run_files(&short(Algo::Oac, 5, 4), 1, "n4b");
    assert_eq!(four_a, four_b);
    assert_ne!(one.0, four_a.0);
    assert_ne!(one.1, four_a.1);
    let again = run_files(&short(Algo::Oac, 5, 1), 2, "n1-again");
    assert_eq!(one, again);
}

#[test]
fn different_seeds_give_different_runs() {
    let a = run_files(&short(Algo::Sac, 0, 1), 2, "seed0");
    let b = run_files(&short(Algo::Sac, 1, 1), 2, "seed1");
    assert_ne!(a.0, b.0);
    assert_ne!(a.1, b.1);
    let hash = |s: &str| {
        let v: serde_json::Value = serde_json::from_str(s).unwrap();
        v["params_sha256"].as_str().unwrap().to_string()
    };
    assert_ne!(hash(&a.1), hash(&b.1));
    assert_eq!(hash(&a.1).len(), 64);
}

/// Pendulum whose `at`-th step returns a NaN reward (or, with `obs`, an infinite observation
/// component 2) for instance `instance`.
struct Poisoned {
    inner: Pendulum,
    steps: u64,
    at: u64,
    instance: usize,
    obs: bool,
}

impl VecEnv for Poisoned {
    fn num_envs(&self) -> usize {
        self.inner.num_envs()
    }
    fn obs_dim(&self) -> usize {
        self.inner.obs_dim()
    }
    fn act_dim(&self) -> usize {
        self.inner.act_dim()
    }
    fn action_bounds(&self) -> (&[f64], &[f64]) {
        self.inner.action_bounds()
    }
    fn term_names(&self) -> &[&'static str] {
        self.inner.term_names()
    }
    fn reset(&mut self, seed: u64, obs: &mut [f64]) -> Result<(), EnvError> {
        self.inner.reset(seed, obs)
    }
    fn step(&mut self, actions: &[f64], out: &mut StepOut) -> Result<(), EnvError> {
        self.inner.step(actions, out)?;
        self.steps += 1;
        if self.steps == self.at {
            if self.obs {
                let o = self.inner.obs_dim();
                out.obs[self.instance * o + 2] = f64::INFINITY;
            } else {
                out.reward[self.instance] = f64::NAN;
            }
        }
        Ok(())
    }
}

#[test]
fn non_finite_reward_or_observation_stops_the_run_naming_env_step_and_field() {
    let config = TrainConfig {
        total_steps: 200 + 4 * 100,
        warmup: 100,
        epoch_steps: 100,
        num_envs: 2,
        ..short(Algo::Sac, 0, 2)
    };
    let train_env = Box::new(Poisoned {
        inner: Pendulum::new(2, Purpose::EnvReset).unwrap(),
        steps: 0,
        at: 130,
        instance: 1,
        obs: false,
    });
    let eval_env = Box::new(Pendulum::new(2, Purpose::EvalEnvReset).unwrap());
    let dir = tmp("poisoned");
    let err = train::run_with_envs(
        &config,
        train_env,
        eval_env,
        &dir,
        RunOptions::default(),
        &mut keep_going,
    )
    .unwrap_err();
    match &err {
        TrainError::NonFinite {
            env_index,
            step,
            field,
            ..
        } => assert_eq!((*env_index, *step, *field), (1, 130, "reward")),
        other => panic!("unexpected error {other:?}"),
    }
    let msg = err.to_string();
    assert!(msg.contains("instance 1") && msg.contains("step 130") && msg.contains("reward"));
    // Warm-up = 50 steps of 2 envs, epoch 1 = steps 51..100, epoch 2 fails at step 130:
    // the header and epoch 1's row are on disk.
    let metrics = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    let lines: Vec<&str> = metrics.lines().collect();
    assert_eq!(lines.len(), 2, "{metrics}");
    assert!(lines[1].starts_with("1,200,"));
    assert!(!dir.join("summary.json").exists());
    std::fs::remove_dir_all(&dir).unwrap();

    // The same for an observation, during the warm-up (nothing but the headers written).
    let train_env = Box::new(Poisoned {
        inner: Pendulum::new(2, Purpose::EnvReset).unwrap(),
        steps: 0,
        at: 7,
        instance: 0,
        obs: true,
    });
    let eval_env = Box::new(Pendulum::new(2, Purpose::EvalEnvReset).unwrap());
    let err = train::run_with_envs(
        &config,
        train_env,
        eval_env,
        &dir,
        RunOptions::default(),
        &mut keep_going,
    )
    .unwrap_err();
    match &err {
        TrainError::NonFinite {
            env_index,
            step,
            field,
            component,
            value,
        } => {
            assert_eq!(
                (*env_index, *step, *field, *component),
                (0, 7, "observation", 2)
            );
            assert_eq!(*value, f64::INFINITY);
        }
        other => panic!("unexpected error {other:?}"),
    }
    let metrics = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    assert_eq!(metrics.lines().count(), 1, "{metrics}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn refuses_an_existing_run_folder_unless_forced() {
    let dir = tmp("existing");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("notes.txt"), "keep me").unwrap();
    let config = short(Algo::Sac, 0, 1);
    let err = train::run(&config, &dir, RunOptions::default(), &mut keep_going).unwrap_err();
    assert!(matches!(err, TrainError::RunFolderExists { .. }), "{err:?}");
    assert!(!dir.join("metrics.csv").exists());
    train::run(&config, &dir, RunOptions { force: true }, &mut keep_going).unwrap();
    assert!(dir.join("summary.json").exists());
    assert_eq!(
        std::fs::read_to_string(dir.join("notes.txt")).unwrap(),
        "keep me"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn an_empty_run_folder_path_is_refused_even_with_force() {
    // `""` would put every run file in the working directory (here the package root, which
    // holds no run): refused before anything is created, `force` or not.
    let config = short(Algo::Sac, 0, 1);
    for force in [false, true] {
        match train::run(
            &config,
            Path::new(""),
            RunOptions { force },
            &mut keep_going,
        ) {
            Err(TrainError::InvalidConfig { field, .. }) => assert_eq!(field, "run folder"),
            other => panic!("force = {force}: {other:?}"),
        }
    }
    for name in ["metrics.csv", "config.toml", "oac2.lock", "summary.json"] {
        assert!(!Path::new(name).exists(), "{name} was written");
    }
}

#[test]
fn invalid_configuration_is_an_error_naming_the_field() {
    let dir = tmp("invalid");
    let bad = TrainConfig {
        epoch_steps: 150,
        ..short(Algo::Sac, 0, 4)
    };
    match train::run(&bad, &dir, RunOptions::default(), &mut keep_going) {
        Err(TrainError::InvalidConfig { field, .. }) => assert_eq!(field, "epoch_steps"),
        other => panic!("unexpected {other:?}"),
    }
    let unknown = TrainConfig {
        env: "Nope-v0".into(),
        ..short(Algo::Sac, 0, 1)
    };
    assert!(matches!(
        train::run(&unknown, &dir, RunOptions::default(), &mut keep_going),
        Err(TrainError::Env(EnvError::UnknownEnv { .. }))
    ));
    assert!(!Path::new(&dir).exists());
}

/// Pendulum-v1 with warm-up 1000 and the paper's other settings: the best mean evaluation
/// return reaches −250 within 15 000 environment steps (the run stops once it does).
fn learns_pendulum(algo: Algo, seed: u64) {
    let config = TrainConfig {
        env: "Pendulum-v1".into(),
        algo,
        seed,
        total_steps: 15_000,
        warmup: 1000,
        ..TrainConfig::default()
    };
    let dir = tmp(&format!("learn-{}-{seed}", algo.name()));
    let mut stop = |p: &train::Progress| match p.eval_return_mean {
        Some(r) if r >= -250.0 => ControlFlow::Break(()),
        _ => ControlFlow::Continue(()),
    };
    let summary = train::run(&config, &dir, RunOptions::default(), &mut stop).unwrap();
    let metrics = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    eprintln!("{} seed {seed}:\n{metrics}", algo.name());
    assert!(
        summary.best_eval_return_mean >= -250.0 && summary.env_steps <= 15_000,
        "{} seed {seed}: best eval return {} after {} steps",
        algo.name(),
        summary.best_eval_return_mean,
        summary.env_steps
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn sac_learns_pendulum_seed_0() {
    learns_pendulum(Algo::Sac, 0);
}

#[test]
fn oac_learns_pendulum_seed_0() {
    learns_pendulum(Algo::Oac, 0);
}

#[test]
fn oac2_learns_pendulum_seed_0() {
    learns_pendulum(Algo::Oac2, 0);
}

#[test]
#[ignore = "expensive: cargo test --release --test train -- --ignored"]
fn sac_learns_pendulum_seeds_1_and_2() {
    learns_pendulum(Algo::Sac, 1);
    learns_pendulum(Algo::Sac, 2);
}

#[test]
#[ignore = "expensive: cargo test --release --test train -- --ignored"]
fn oac_learns_pendulum_seeds_1_and_2() {
    learns_pendulum(Algo::Oac, 1);
    learns_pendulum(Algo::Oac, 2);
}

#[test]
#[ignore = "expensive: cargo test --release --test train -- --ignored"]
fn oac2_learns_pendulum_seeds_1_and_2() {
    learns_pendulum(Algo::Oac2, 1);
    learns_pendulum(Algo::Oac2, 2);
}

#[test]
fn cli_train_writes_the_run_folder_and_refuses_to_overwrite_it() {
    let dir = tmp("cli");
    let args = [
        "train",
        "--env",
        "Pendulum-v1",
        "--algo",
        "oac2-trust-region",
        "--seed",
        "4",
        "--total-steps",
        "300",
        "--warmup",
        "200",
        "--epoch-steps",
        "100",
        "--eval-episodes",
        "1",
        "--out",
    ];
    let run = || {
        std::process::Command::new(env!("CARGO_BIN_EXE_oac2"))
            .args(args)
            .arg(&dir)
            .output()
            .unwrap()
    };
    let first = run();
    assert!(first.status.success(), "{first:?}");
    // stderr is a pipe here, as in a Slurm or sweep log: one plain line per epoch, no bar.
    let log = String::from_utf8_lossy(&first.stderr);
    assert!(
        log.lines()
            .any(|l| l.starts_with("epoch 1/1: 300/300 steps, eval return ")),
        "{log}"
    );
    let metrics = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    assert!(metrics.starts_with("epoch,env_steps,eval_return_mean,eval_return_std,"));
    assert_eq!(metrics.lines().count(), 2);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["algo"], "oac2-trust-region");
    assert_eq!(summary["env_steps"], 300);
    let second = run();
    assert_eq!(second.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert!(stderr.contains("--force"), "{stderr}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// States whose entropy bound is infeasible never end an OAC2 run: with ε = 3 on Pendulum
/// (d = 1; infeasible once σ < e^{-0.88} ≈ 0.41, and σ shrinks as the policy learns), both modes
/// run to the end, count the states that acted with eq. 10 in `entropy_infeasible_fraction`
/// (some epoch > 0), and the column is empty for SAC and OAC.
#[test]
fn oac2_runs_to_the_end_through_infeasible_entropy_bounds() {
    for algo in [Algo::Oac2, Algo::Oac2TrustRegion, Algo::Oac, Algo::Sac] {
        let mut config = TrainConfig {
            total_steps: 500 + 3 * 300,
            warmup: 500,
            epoch_steps: 300,
            ..short(algo, 0, 1)
        };
        config.explore.min_entropy = 3.0;
        let dir = tmp(&format!("infeasible-{}", algo.name()));
        let summary = train::run(&config, &dir, RunOptions::default(), &mut keep_going).unwrap();
        assert_eq!(summary.env_steps, config.total_steps, "{}", algo.name());
        let metrics = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
        let header: Vec<&str> = metrics.lines().next().unwrap().split(',').collect();
        let col = header
            .iter()
            .position(|h| *h == "entropy_infeasible_fraction")
            .unwrap();
        let cells: Vec<&str> = metrics
            .lines()
            .skip(1)
            .map(|l| l.split(',').nth(col).unwrap())
            .collect();
        assert_eq!(cells.len(), 3, "{metrics}");
        match algo {
            Algo::Sac | Algo::Oac => assert!(cells.iter().all(|c| c.is_empty()), "{metrics}"),
            _ => {
                let fractions: Vec<f64> = cells.iter().map(|c| c.parse().unwrap()).collect();
                assert!(
                    fractions.iter().all(|f| (0.0..=1.0).contains(f)),
                    "{metrics}"
                );
                assert!(fractions.iter().any(|&f| f > 0.0), "{metrics}");
            }
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

/// Option errors name the option; an I/O error prints its cause once.
#[test]
fn issue_12_cli_errors_name_the_option_and_print_each_cause_once() {
    let dir = tmp("cli-errors");
    std::fs::create_dir_all(&dir).unwrap();
    let oac2 = |args: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_oac2"))
            .args(args)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(1), "{args:?}: {out:?}");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let run = dir.join("r");
    let stderr = oac2(&[
        "train",
        "--env",
        "Pendulum-v1",
        "--env-opt",
        "g=9.81",
        "--out",
        run.to_str().unwrap(),
    ]);
    assert!(
        stderr.contains("`Pendulum-v1` has no option `g`") && !stderr.contains("env option"),
        "{stderr}"
    );
    // A run folder below a file cannot be created.
    let file = dir.join("a-file");
    std::fs::write(&file, "").unwrap();
    let stderr = oac2(&[
        "train",
        "--env",
        "Pendulum-v1",
        "--total-steps",
        "300",
        "--warmup",
        "200",
        "--epoch-steps",
        "100",
        "--out",
        file.join("run").to_str().unwrap(),
    ]);
    assert_eq!(stderr.matches("Not a directory").count(), 1, "{stderr}");
    std::fs::remove_dir_all(&dir).unwrap();
}
