//! The real run checkpoint ([`oac2::train::checkpoint`]) of an Ant run with a full replay
//! buffer: 1e6 transitions (obs 105, act 8, f32 ≈ 0.88 GB), the [256, 256] SAC agent with its
//! targets and Adam moments, every stream, the training env (1 Ant instance) and the 10 eval
//! envs — exactly what `oac2 train` writes after the millionth step.
//!
//! Measured: `checkpoint::write` (encode + hash + temp file + fsync + rename + directory fsync)
//! and `checkpoint::read` followed by the restore of the replay ring and the agent
//! (`Replay::from_parts`, `Sac::from_state`). Baselines in the same run on the same number of
//! bytes: a plain `write + fsync` (what the disk costs) and a plain `fs::read` of the file.
//! Printed at the end: file size, times, MB/s and the ratios.
//!
//! `OAC2_BENCH_TRANSITIONS=100000 cargo bench --bench checkpoint` for a smaller buffer.

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::Write;
use std::path::Path;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use criterion::{Criterion, SamplingMode, criterion_group, criterion_main};
use oac2::agent::replay::Replay;
use oac2::agent::sac::{Sac, SacConfig};
use oac2::env::{self, EnvOptions, VecEnv};
use oac2::rng::{Purpose, StreamState, stream, uniform};
use oac2::train::TrainConfig;
use oac2::train::checkpoint::{
    self, EpochAccum, Position, ReplaySave, RolloutState, RunCheckpoint, Streams,
};

/// Ant-v5 where MuJoCo is built in; Pendulum-v1 (same sizes of replay and agent) otherwise.
fn envs() -> (Box<dyn VecEnv>, Box<dyn VecEnv>) {
    let make = |n, purpose| {
        let opts = EnvOptions {
            purpose,
            overrides: Vec::new(),
        };
        env::make("Ant-v5", n, &opts)
            .or_else(|_| env::make("Pendulum-v1", n, &opts))
            .unwrap()
    };
    (make(1, Purpose::EnvReset), make(10, Purpose::EvalEnvReset))
}

const OBS_DIM: usize = 105;
const ACT_DIM: usize = 8;

fn filled_replay(n: usize) -> Replay {
    let mut rng = stream(1, Purpose::Testing, 0);
    let mut r = Replay::new(OBS_DIM, ACT_DIM, 1_000_000.max(n)).unwrap();
    let mut obs = vec![0.0; OBS_DIM];
    let mut next = vec![0.0; OBS_DIM];
    let mut act = vec![0.0; ACT_DIM];
    for i in 0..n {
        for x in obs.iter_mut().chain(next.iter_mut()).chain(act.iter_mut()) {
            *x = uniform(&mut rng, -1.0, 1.0);
        }
        r.push(
            &obs,
            &act,
            uniform(&mut rng, -1.0, 1.0),
            &next,
            i % 1000 == 999,
        )
        .unwrap();
    }
    r
}

/// Per-iteration times of each benchmark, for the ratios printed at the end.
static TIMES: Mutex<BTreeMap<&'static str, Vec<f64>>> = Mutex::new(BTreeMap::new());

fn timed(name: &'static str, iters: u64, mut f: impl FnMut()) -> Duration {
    let mut total = Duration::ZERO;
    for _ in 0..iters {
        let t = Instant::now();
        f();
        let dt = t.elapsed();
        total += dt;
        TIMES
            .lock()
            .unwrap()
            .entry(name)
            .or_default()
            .push(dt.as_secs_f64());
    }
    total
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn raw_write(path: &Path, bytes: &[u8]) {
    let mut f = File::create(path).unwrap();
    f.write_all(bytes).unwrap();
    f.sync_all().unwrap();
}

fn bench(c: &mut Criterion) {
    let n: usize = std::env::var("OAC2_BENCH_TRANSITIONS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1_000_000);
    let (train_env, eval_env) = envs();
    let o = train_env.obs_dim();
    let replay = filled_replay(n);
    let sac = Sac::new(OBS_DIM, ACT_DIM, SacConfig::default(), 0).unwrap();
    let config = TrainConfig {
        env: "Ant-v5".into(),
        ..TrainConfig::default()
    };
    let s = |p, i| StreamState::capture(&stream(0, p, i));
    let payload = RunCheckpoint {
        config_toml: config.to_toml(),
        position: Position {
            epochs_done: 990,
            epoch_step: 0,
            updates: 990_000,
        },
        accum: EpochAccum::default(),
        evals: vec![0.0; 990],
        metrics_bytes: 0,
        timing_bytes: 0,
        streams: Streams {
            warmup: vec![s(Purpose::WarmupAction, 0)],
            explore: vec![s(Purpose::Exploration, 0)],
            replay: s(Purpose::ReplaySample, 0),
            noise: s(Purpose::UpdateNoise, 0),
        },
        rollout: RolloutState {
            obs: vec![0.0; o],
            ep_return: vec![0.0; 1],
            env_steps: n as u64,
            episode_returns: Vec::new(),
        },
        train_env: train_env.save_state().unwrap(),
        eval_env: eval_env.save_state().unwrap(),
        sac: sac.state(),
        replay: ReplaySave::from(replay.parts()),
        v3: checkpoint::V3::default(),
    };
    let dir = tempfile::tempdir_in(env!("CARGO_TARGET_TMPDIR")).unwrap();
    let run = dir.path();
    let raw = run.join("raw.bin");
    let first = checkpoint::write(run, n as u64, &payload, false).unwrap();
    let raw_bytes = vec![0x5au8; first.bytes as usize];

    let mut g = c.benchmark_group(format!("run_checkpoint_ant_{n}_transitions"));
    g.sample_size(10)
        .sampling_mode(SamplingMode::Flat)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(if n >= 500_000 { 20 } else { 3 }));
    g.bench_function("write", |b| {
        b.iter_custom(|iters| {
            timed("write", iters, || {
                checkpoint::write(run, n as u64, &payload, false).unwrap();
            })
        })
    });
    g.bench_function("baseline_raw_write_fsync", |b| {
        b.iter_custom(|iters| timed("raw_write", iters, || raw_write(&raw, &raw_bytes)))
    });
    g.bench_function("read_and_restore", |b| {
        b.iter_custom(|iters| {
            timed("read", iters, || {
                let ck = checkpoint::read(&first.path).unwrap();
                let r = Replay::from_parts(ck.replay.into_parts().unwrap()).unwrap();
                let a = Sac::from_state(ck.sac).unwrap();
                assert_eq!((r.len(), a.obs_dim()), (n, OBS_DIM));
            })
        })
    });
    g.bench_function("baseline_raw_read", |b| {
        b.iter_custom(|iters| {
            timed("raw_read", iters, || {
                let bytes = fs::read(&first.path).unwrap();
                assert_eq!(bytes.len() as u64, first.bytes);
            })
        })
    });
    g.finish();

    let t = TIMES.lock().unwrap();
    let (w, rw) = (median(&t["write"]), median(&t["raw_write"]));
    let (r, rr) = (median(&t["read"]), median(&t["raw_read"]));
    let mb = first.bytes as f64 / 1e6;
    let replay_mb = (n * Replay::bytes_per_transition(OBS_DIM, ACT_DIM)) as f64 / 1e6;
    println!(
        "run checkpoint, {} with {n} transitions: file {mb:.1} MB (replay arrays {replay_mb:.1} MB, agent + rest {:.1} MB)",
        config.env,
        mb - replay_mb
    );
    println!(
        "write {w:.3} s ({:.0} MB/s) = {:.2}× raw write+fsync of the same size ({rw:.3} s)",
        mb / w,
        w / rw
    );
    println!(
        "read+verify+decode+restore {r:.3} s ({:.0} MB/s) = {:.2}× raw fs::read of the file ({rr:.3} s)",
        mb / r,
        r / rr
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
