//! Physics throughput of `BatchEnv` against raw MuJoCo.
//!
//! Baseline (measured in the same run): a single-thread loop of raw `mj_step` on one instance
//! of the same model. Measured: `BatchEnv::step` on N ∈ {1, 16, 64, 256} instances with uniform
//! random actions (episodes end and auto-reset as in training), on rayon's global pool.
//! Both are counted in physics steps (`mj_step` calls = env steps × frame_skip) per second; the
//! table at the end prints the ratio. Goal on 2 cores: ≥ 1.9× at N ≥ 64. The last column,
//! physics steps per CPU-second of the process relative to the raw loop's, is the parallel
//! efficiency (1.0 = no overhead); unlike the wall-clock ratio, it stays meaningful when other
//! processes compete for the cores.
//!
//! `cargo bench --bench physics` (defaults: 1 s warm-up, 3 s measurement per case; criterion's
//! `--warm-up-time` / `--measurement-time` override them).

use criterion::{BenchmarkId, Criterion, Throughput};
use oac2::env::mujoco::{BatchEnv, MujocoConfig};
use oac2::env::{StepOut, VecEnv};
use oac2::rng::{Purpose, stream, uniform};
use std::hint::black_box;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Every timed call: (task, case, physics steps, elapsed, CPU ticks of the process).
type Record = (String, String, u64, Duration, u64);
static RECORDS: Mutex<Vec<Record>> = Mutex::new(Vec::new());

fn record(task: &str, case: &str, steps: u64, t: Duration, cpu: u64) {
    RECORDS
        .lock()
        .unwrap()
        .push((task.into(), case.into(), steps, t, cpu));
}

/// User + system CPU time of the whole process (all threads), in clock ticks, from
/// `/proc/self/stat`; 0 where that is unavailable. Lets the table show the work per CPU
/// second, which other processes on a shared machine do not distort.
fn cpu_ticks() -> u64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return 0;
    };
    let after = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<u64> = after
        .split_whitespace()
        .skip(11)
        .take(2)
        .filter_map(|x| x.parse().ok())
        .collect();
    f.iter().sum()
}

const SIZES: [usize; 4] = [1, 16, 64, 256];

fn bench_task(c: &mut Criterion, id: &str) {
    let config = MujocoConfig::new(id).unwrap();
    let mut group = c.benchmark_group(format!("physics/{id}"));

    // Baseline: raw mj_step, one thread, one instance, driven by the same kind of random
    // control (a new draw every frame_skip steps) and put back to its initial state every
    // 1000 control steps, so the mix of contact states is like the batch's.
    let model = config.load_model().unwrap();
    let mut data = model.make_data();
    let fs = config.frame_skip;
    let nu = model.ffi().nu as usize;
    let mut rng = stream(1, Purpose::Testing, 0);
    let controls: Vec<f64> = (0..16 * nu).map(|_| uniform(&mut rng, -1.0, 1.0)).collect();
    let mut t_raw = 0usize;
    group.throughput(Throughput::Elements(1));
    group.bench_function("raw_mj_step", |b| {
        b.iter_custom(|iters| {
            let (t, c0) = (Instant::now(), cpu_ticks());
            for _ in 0..iters {
                if t_raw.is_multiple_of(fs) {
                    let k = (t_raw / fs) % 16;
                    data.ctrl_mut()
                        .copy_from_slice(&controls[k * nu..(k + 1) * nu]);
                }
                if t_raw.is_multiple_of(1000 * fs) {
                    data.reset();
                    data.forward();
                }
                data.step();
                t_raw += 1;
            }
            black_box(data.qpos()[0]);
            let e = t.elapsed();
            record(id, "raw", iters, e, cpu_ticks() - c0);
            e
        })
    });

    for n in SIZES {
        let mut env = BatchEnv::new(config.clone(), n).unwrap();
        let (od, ad, fs) = (env.obs_dim(), env.act_dim(), env.frame_skip() as u64);
        assert_eq!(fs as usize, config.frame_skip);
        let mut obs = vec![0.0; n * od];
        env.reset(0, &mut obs).unwrap();
        let mut out = StepOut::new(n, od, env.term_names().len());
        // 16 pre-drawn action batches, cycled: the agent's work is not timed.
        let mut rng = stream(0, Purpose::Testing, n as u64);
        let actions: Vec<Vec<f64>> = (0..16)
            .map(|_| (0..n * ad).map(|_| uniform(&mut rng, -1.0, 1.0)).collect())
            .collect();
        let mut k = 0;
        group.throughput(Throughput::Elements(n as u64 * fs));
        group.bench_function(BenchmarkId::new("batch_env", n), |b| {
            b.iter_custom(|iters| {
                let (t, c0) = (Instant::now(), cpu_ticks());
                for _ in 0..iters {
                    env.step(&actions[k % 16], &mut out).unwrap();
                    k += 1;
                }
                black_box(&out.obs);
                let e = t.elapsed();
                record(
                    id,
                    &format!("N={n}"),
                    iters * n as u64 * fs,
                    e,
                    cpu_ticks() - c0,
                );
                e
            })
        });
    }
    group.finish();
}

/// Median of per-call rates (physics steps per wall-clock second) of one case.
fn median_rate(records: &[Record], task: &str, case: &str) -> f64 {
    let mut rates: Vec<f64> = records
        .iter()
        .filter(|r| r.0 == task && r.1 == case && r.3 > Duration::ZERO)
        .map(|r| r.2 as f64 / r.3.as_secs_f64())
        .collect();
    rates.sort_by(f64::total_cmp);
    rates.get(rates.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Physics steps per CPU tick over all calls of one case.
fn per_cpu(records: &[Record], task: &str, case: &str) -> f64 {
    let (steps, ticks) = records
        .iter()
        .filter(|r| r.0 == task && r.1 == case)
        .fold((0u64, 0u64), |(s, t), r| (s + r.2, t + r.4));
    steps as f64 / ticks as f64
}

fn main() {
    let mut c = Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
        .configure_from_args();
    for id in ["Hopper-v5", "Ant-v5"] {
        bench_task(&mut c, id);
    }
    c.final_summary();

    let records = RECORDS.lock().unwrap();
    println!(
        "\nphysics steps/s (median over criterion's samples), rayon threads = {}",
        rayon::current_num_threads()
    );
    println!(
        "| task | raw mj_step (1 thread) | N | BatchEnv | ratio | work per CPU-second vs raw |"
    );
    println!("|---|---|---|---|---|---|");
    for id in ["Hopper-v5", "Ant-v5"] {
        let raw = median_rate(&records, id, "raw");
        let raw_cpu = per_cpu(&records, id, "raw");
        for n in SIZES {
            let case = format!("N={n}");
            let r = median_rate(&records, id, &case);
            if r.is_finite() {
                let eff = per_cpu(&records, id, &case) / raw_cpu;
                println!(
                    "| {id} | {raw:.0} | {n} | {r:.0} | {:.2}× | {eff:.2} |",
                    r / raw
                );
            }
        }
    }
}
