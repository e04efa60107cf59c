//! Checkpoint write/read time and file size for a full Ant-sized replay buffer
//! (1e6 transitions; obs 105, act 8, f32: obs, next_obs, action, reward, terminated ≈ 0.88 GB).
//!
//! Baselines measured in the same run on the same bytes: a plain `write + fsync` of a buffer
//! of the checkpoint's size (what the disk costs) and a plain `fs::read` of the checkpoint
//! file (what reading costs without checking or decoding). Printed at the end as ratios.
//!
//! `OAC2_BENCH_TRANSITIONS=100000 cargo bench --bench checkpoint` for a smaller buffer.

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::Write;
use std::path::Path;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use criterion::{Criterion, SamplingMode, criterion_group, criterion_main};
use oac2::rng::{Purpose, stream, uniform};
use oac2::train::checkpoint_file::{f32_vec, read, write_atomic};
use serde::{Deserialize, Serialize};

const OBS_DIM: usize = 105;
const ACT_DIM: usize = 8;
const SCHEMA: u32 = 1;

/// The replay buffer's arrays, laid out as a replay buffer would hold them.
#[derive(Serialize, Deserialize)]
struct Replay {
    obs_dim: u32,
    act_dim: u32,
    len: u64,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    terminated: Vec<bool>,
}

impl Replay {
    fn filled(n: usize) -> Replay {
        let mut rng = stream(1, Purpose::Testing, 0);
        let mut draw = |len: usize| -> Vec<f32> {
            (0..len)
                .map(|_| uniform(&mut rng, -1.0, 1.0) as f32)
                .collect()
        };
        Replay {
            obs_dim: OBS_DIM as u32,
            act_dim: ACT_DIM as u32,
            len: n as u64,
            obs: draw(n * OBS_DIM),
            next_obs: draw(n * OBS_DIM),
            action: draw(n * ACT_DIM),
            reward: draw(n),
            terminated: (0..n).map(|i| i % 1000 == 999).collect(),
        }
    }

    fn into_bulk(self) -> ReplayBulk {
        ReplayBulk {
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            len: self.len,
            obs: self.obs,
            next_obs: self.next_obs,
            action: self.action,
            reward: self.reward,
            terminated: self.terminated,
        }
    }

    fn raw_bytes(&self) -> usize {
        4 * (self.obs.len() + self.next_obs.len() + self.action.len() + self.reward.len())
            + self.terminated.len()
    }
}

/// The same arrays with the bulk `f32_vec` adapter on every float vector.
#[derive(Serialize, Deserialize)]
struct ReplayBulk {
    obs_dim: u32,
    act_dim: u32,
    len: u64,
    #[serde(with = "f32_vec")]
    obs: Vec<f32>,
    #[serde(with = "f32_vec")]
    next_obs: Vec<f32>,
    #[serde(with = "f32_vec")]
    action: Vec<f32>,
    #[serde(with = "f32_vec")]
    reward: Vec<f32>,
    terminated: Vec<bool>,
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
    let replay = Replay::filled(n);
    let dir = tempfile::tempdir_in(env!("CARGO_TARGET_TMPDIR")).unwrap();
    let ckpt = dir.path().join("replay.ckpt");
    let raw = dir.path().join("raw.bin");
    let info = write_atomic(&ckpt, SCHEMA, &replay).unwrap();
    let raw_bytes = vec![0x5au8; info.file_len as usize];

    let mut g = c.benchmark_group(format!("checkpoint_{n}_transitions"));
    g.sample_size(10)
        .sampling_mode(SamplingMode::Flat)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(if n >= 500_000 { 20 } else { 3 }));
    g.bench_function("write_atomic", |b| {
        b.iter_custom(|iters| {
            timed("write_atomic", iters, || {
                write_atomic(&ckpt, SCHEMA, &replay).unwrap();
            })
        })
    });
    g.bench_function("baseline_raw_write_fsync", |b| {
        b.iter_custom(|iters| timed("raw_write", iters, || raw_write(&raw, &raw_bytes)))
    });
    g.bench_function("read", |b| {
        b.iter_custom(|iters| {
            timed("read", iters, || {
                let r: Replay = read(&ckpt, SCHEMA).unwrap();
                assert_eq!(r.len as usize, n);
            })
        })
    });
    g.bench_function("baseline_raw_read", |b| {
        b.iter_custom(|iters| {
            timed("raw_read", iters, || {
                let bytes = fs::read(&ckpt).unwrap();
                assert_eq!(bytes.len() as u64, info.file_len);
            })
        })
    });
    g.finish();

    let raw_len = replay.raw_bytes();
    let bulk = replay.into_bulk();
    let bulk_ckpt = dir.path().join("replay_bulk.ckpt");
    let bulk_info = write_atomic(&bulk_ckpt, SCHEMA, &bulk).unwrap();
    let mut g = c.benchmark_group(format!("checkpoint_{n}_transitions_f32_vec"));
    g.sample_size(10)
        .sampling_mode(SamplingMode::Flat)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(if n >= 500_000 { 20 } else { 3 }));
    g.bench_function("write_atomic", |b| {
        b.iter_custom(|iters| {
            timed("bulk_write_atomic", iters, || {
                write_atomic(&bulk_ckpt, SCHEMA, &bulk).unwrap();
            })
        })
    });
    g.bench_function("read", |b| {
        b.iter_custom(|iters| {
            timed("bulk_read", iters, || {
                let r: ReplayBulk = read(&bulk_ckpt, SCHEMA).unwrap();
                assert_eq!(r.len as usize, n);
            })
        })
    });
    g.finish();

    let t = TIMES.lock().unwrap();
    let (w, rw) = (median(&t["write_atomic"]), median(&t["raw_write"]));
    let (r, rr) = (median(&t["read"]), median(&t["raw_read"]));
    let mb = info.file_len as f64 / 1e6;
    println!(
        "checkpoint of {n} Ant transitions: file {mb:.1} MB (raw arrays {:.1} MB, overhead {:.4} %)",
        raw_len as f64 / 1e6,
        100.0 * (info.file_len as f64 / raw_len as f64 - 1.0)
    );
    println!(
        "write_atomic {w:.3} s ({:.0} MB/s) = {:.2}× raw write+fsync of the same size ({rw:.3} s)",
        mb / w,
        w / rw
    );
    println!(
        "read+verify+decode {r:.3} s ({:.0} MB/s) = {:.2}× raw fs::read of the file ({rr:.3} s)",
        mb / r,
        r / rr
    );
    let (bw, br) = (median(&t["bulk_write_atomic"]), median(&t["bulk_read"]));
    let bmb = bulk_info.file_len as f64 / 1e6;
    println!(
        "with f32_vec fields: file {bmb:.1} MB; write_atomic {bw:.3} s = {:.2}× raw write+fsync; read {br:.3} s = {:.2}× raw read; speed-up over element-wise: write {:.2}×, read {:.2}×",
        bw / rw,
        br / rr,
        w / bw,
        r / br
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
