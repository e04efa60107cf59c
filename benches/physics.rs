//! Physics throughput of `BatchEnv` against raw MuJoCo.
//!
//! Unit: one physics step = one `mj_step` call (an env step is `frame_skip` of them), as in
//! the peer table. Measured: `BatchEnv::step` on N ∈ {1, 16, 64, 256} instances with
//! fresh uniform random actions every env step (episodes end and auto-reset as in training's
//! warm-up phase), on rayon's global pool.
//!
//! Two baselines, both a single-thread loop of raw `mj_step` on one instance of the same
//! model, measured in the same run:
//! - `raw_episodes` (the unit of the ratio): fresh uniform random controls every `frame_skip`
//!   steps, and whenever Gymnasium's health check would end the episode (or at 1000 control
//!   steps) `mj_resetData` + the v5 reset noise + `mj_forward`, so the mix of free flight,
//!   contacts and resets is the one `BatchEnv` sees (the table shows both mean episode
//!   lengths). The cost of an `mj_step` depends on that mix (contacts), so this is the fair
//!   unit.
//! - `raw_continuous`: one instance never terminated (put back to `qpos0` every 1000 control
//!   steps, 16 cycled controls): it spends most steps fallen and in contact, so its steps are
//!   dearer; kept for comparison with earlier figures.
//!
//! - `raw_episodes_2_threads`: two threads each running the `raw_episodes` loop on its own
//!   instance, nothing shared: what the two cores give without any synchronisation, i.e. the
//!   ceiling of the ratio on this machine (the issue calls it 2.0×). The table's "of ceiling"
//!   column is `BatchEnv` over it.
//!
//! The last column, physics steps per CPU-second of the process relative to `raw_episodes`'s,
//! is the parallel efficiency (1.0 = no overhead); unlike the wall-clock ratio, it stays
//! meaningful when other processes compete for the cores.
//!
//! `cargo bench --bench physics` (defaults: 1 s warm-up, 3 s measurement per case; criterion's
//! `--warm-up-time` / `--measurement-time` override them).

use criterion::{BenchmarkId, Criterion, Throughput};
use mujoco_rs::prelude::{MjData, MjModel};
use oac2::env::mujoco::{BatchEnv, MujocoConfig, TaskConfig};
use oac2::env::{StepOut, VecEnv};
use oac2::rng::{Purpose, standard_normal, stream, uniform};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Every timed call: (task, case, physics steps, elapsed, CPU ticks of the process, env
/// steps, episode ends).
type Record = (String, String, u64, Duration, u64, u64, u64);
static RECORDS: Mutex<Vec<Record>> = Mutex::new(Vec::new());

fn record(task: &str, case: &str, steps: u64, t: Duration, cpu: u64, env_steps: u64, ends: u64) {
    RECORDS
        .lock()
        .unwrap()
        .push((task.into(), case.into(), steps, t, cpu, env_steps, ends));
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

/// A health check on `(qpos, qvel)`.
type Healthy = Box<dyn Fn(&[f64], &[f64]) -> bool + Send + Sync>;

/// Gymnasium v5's health check of the task (the part that ends episodes under random
/// actions) and its reset noise `(scale, normal qvel)`, read from the task's options.
struct Episodes {
    healthy: Healthy,
    noise: (f64, bool),
}

fn episodes(task: &TaskConfig) -> Episodes {
    match task.clone() {
        TaskConfig::Hopper(c) => Episodes {
            healthy: Box::new(move |q, v| {
                let (s, z, a) = (
                    c.healthy_state_range,
                    c.healthy_z_range,
                    c.healthy_angle_range,
                );
                q[2..].iter().chain(v).all(|&x| s.0 < x && x < s.1)
                    && z.0 < q[1]
                    && q[1] < z.1
                    && a.0 < q[2]
                    && q[2] < a.1
            }),
            noise: (c.reset_noise_scale, false),
        },
        TaskConfig::Ant(c) => Episodes {
            healthy: Box::new(move |q, v| {
                let z = c.healthy_z_range;
                q.iter().chain(v).all(|x| x.is_finite()) && z.0 <= q[2] && q[2] <= z.1
            }),
            noise: (c.reset_noise_scale, true),
        },
        _ => unimplemented!("the physics benchmark covers Hopper-v5 and Ant-v5"),
    }
}

/// Gymnasium's reset: `mj_resetData`, `qpos0 + U(-s, s)`, `qvel = U(-s, s)` or `s·N(0, 1)`,
/// `mj_forward`.
fn raw_reset(
    d: &mut MjData<&MjModel>,
    qpos0: &[f64],
    (s, normal): (f64, bool),
    rng: &mut ChaCha8Rng,
) {
    d.reset();
    for (q, q0) in d.qpos_mut().iter_mut().zip(qpos0) {
        *q = q0 + uniform(rng, -s, s);
    }
    for v in d.qvel_mut() {
        *v = if normal {
            s * standard_normal(rng)
        } else {
            uniform(rng, -s, s)
        };
    }
    d.forward();
}

/// The `raw_episodes` loop on one instance: raw `mj_step` with fresh uniform controls every
/// `frame_skip` steps, and Gymnasium's reset whenever its health check (or the time limit)
/// ends the episode.
struct RawEpisodes<'m> {
    data: MjData<&'m MjModel>,
    rng: ChaCha8Rng,
    t: usize,
    elapsed: u32,
}

/// What [`RawEpisodes`] needs from the task.
struct RawTask<'a> {
    ep: &'a Episodes,
    qpos0: &'a [f64],
    fs: usize,
    max_steps: u32,
}

impl<'m> RawEpisodes<'m> {
    fn new(model: &'m MjModel, task: &RawTask, stream_index: u64) -> Self {
        let mut data = model.make_data();
        let mut rng = stream(2, Purpose::Testing, stream_index);
        raw_reset(&mut data, task.qpos0, task.ep.noise, &mut rng);
        RawEpisodes {
            data,
            rng,
            t: 0,
            elapsed: 0,
        }
    }

    /// `steps` physics steps; returns (env steps completed, episode ends).
    fn run(&mut self, steps: u64, task: &RawTask) -> (u64, u64) {
        let (t0, mut ends) = (self.t, 0);
        let d = &mut self.data;
        for _ in 0..steps {
            if self.t.is_multiple_of(task.fs) {
                if self.t > 0 {
                    self.elapsed += 1;
                    if self.elapsed >= task.max_steps || !(task.ep.healthy)(d.qpos(), d.qvel()) {
                        raw_reset(d, task.qpos0, task.ep.noise, &mut self.rng);
                        self.elapsed = 0;
                        ends += 1;
                    }
                }
                for u in d.ctrl_mut() {
                    *u = uniform(&mut self.rng, -1.0, 1.0);
                }
            }
            d.step();
            self.t += 1;
        }
        black_box(d.qpos()[0]);
        ((self.t / task.fs - t0 / task.fs) as u64, ends)
    }
}

fn bench_task(c: &mut Criterion, id: &str) {
    let config = MujocoConfig::new(id).unwrap();
    let mut group = c.benchmark_group(format!("physics/{id}"));
    let model = config.load_model().unwrap();
    let fs = config.frame_skip;
    let nu = model.ffi().nu as usize;
    let max_steps = config.max_episode_steps;
    group.throughput(Throughput::Elements(1));

    // Baseline (the unit): raw mj_step on one instance, fresh random controls every
    // frame_skip steps, episodes ended and reset as Gymnasium's health check would.
    let ep = episodes(&config.task);
    let qpos0 = model.qpos0().to_vec();
    let task = RawTask {
        ep: &ep,
        qpos0: &qpos0,
        fs,
        max_steps,
    };
    let mut raw = RawEpisodes::new(&model, &task, 0);
    group.bench_function("raw_episodes", |b| {
        b.iter_custom(|iters| {
            let (t, c0) = (Instant::now(), cpu_ticks());
            let (env_steps, ends) = raw.run(iters, &task);
            let e = t.elapsed();
            record(id, "raw", iters, e, cpu_ticks() - c0, env_steps, ends);
            e
        })
    });

    // The machine's two-core ceiling: two threads each running the raw_episodes loop on its
    // own instance, with nothing shared and no synchronisation (one thread per core).
    let mut pair = [
        RawEpisodes::new(&model, &task, 1),
        RawEpisodes::new(&model, &task, 2),
    ];
    group.throughput(Throughput::Elements(2));
    group.bench_function("raw_episodes_2_threads", |b| {
        b.iter_custom(|iters| {
            let (t, c0) = (Instant::now(), cpu_ticks());
            let counts: Vec<(u64, u64)> = std::thread::scope(|s| {
                let task = &task;
                let handles: Vec<_> = pair
                    .iter_mut()
                    .map(|r| s.spawn(move || r.run(iters, task)))
                    .collect();
                handles.into_iter().map(|h| h.join().unwrap()).collect()
            });
            let e = t.elapsed();
            let (env_steps, ends) = counts.iter().fold((0, 0), |(a, b), &(s, n)| (a + s, b + n));
            record(id, "raw_2", 2 * iters, e, cpu_ticks() - c0, env_steps, ends);
            e
        })
    });
    group.throughput(Throughput::Elements(1));

    // The earlier baseline: one instance never terminated, back to qpos0 every 1000 control
    // steps, 16 cycled controls.
    let mut data = model.make_data();
    let mut rng = stream(1, Purpose::Testing, 0);
    let controls: Vec<f64> = (0..16 * nu).map(|_| uniform(&mut rng, -1.0, 1.0)).collect();
    let mut t_raw = 0usize;
    group.bench_function("raw_continuous", |b| {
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
            record(id, "raw_continuous", iters, e, cpu_ticks() - c0, 0, 0);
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
        // Fresh uniform actions every step, drawn outside the timed calls (the agent's work
        // is not timed).
        let mut rng = stream(0, Purpose::Testing, n as u64);
        let mut actions = vec![0.0; n * ad];
        group.throughput(Throughput::Elements(n as u64 * fs));
        group.bench_function(BenchmarkId::new("batch_env", n), |b| {
            b.iter_custom(|iters| {
                let c0 = cpu_ticks();
                let mut e = Duration::ZERO;
                let mut ends = 0;
                for _ in 0..iters {
                    for a in actions.iter_mut() {
                        *a = uniform(&mut rng, -1.0, 1.0);
                    }
                    let t = Instant::now();
                    env.step(&actions, &mut out).unwrap();
                    e += t.elapsed();
                    ends += out
                        .terminated
                        .iter()
                        .zip(&out.truncated)
                        .filter(|&(&a, &b)| a || b)
                        .count() as u64;
                }
                black_box(&out.obs);
                record(
                    id,
                    &format!("N={n}"),
                    iters * n as u64 * fs,
                    e,
                    cpu_ticks() - c0,
                    iters * n as u64,
                    ends,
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

/// Env steps per episode end over all calls of one case.
fn mean_episode(records: &[Record], task: &str, case: &str) -> f64 {
    let (steps, ends) = records
        .iter()
        .filter(|r| r.0 == task && r.1 == case)
        .fold((0u64, 0u64), |(s, e), r| (s + r.5, e + r.6));
    steps as f64 / ends as f64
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
        "\nphysics steps/s (mj_step calls; median over criterion's samples), rayon threads = {}",
        rayon::current_num_threads()
    );
    println!(
        "unit: raw_episodes = raw mj_step, 1 thread, 1 instance, random controls, Gymnasium's \
         terminations and resets; raw_continuous = one instance never terminated"
    );
    for id in ["Hopper-v5", "Ant-v5"] {
        let (raw, cont, two) = (
            median_rate(&records, id, "raw"),
            median_rate(&records, id, "raw_continuous"),
            median_rate(&records, id, "raw_2"),
        );
        if raw.is_finite() {
            println!(
                "{id}: raw_episodes {raw:.0} steps/s (mean episode {:.0} env steps), \
                 raw_continuous {cont:.0} steps/s, raw_episodes on 2 independent threads \
                 {two:.0} steps/s = {:.2}× (the ceiling of the ratio on this machine)",
                mean_episode(&records, id, "raw"),
                two / raw
            );
        }
    }
    println!(
        "| task | N | BatchEnv | ratio vs raw_episodes | ratio vs raw_continuous | \
         of ceiling | mean episode | work per CPU-second vs raw_episodes |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for id in ["Hopper-v5", "Ant-v5"] {
        let raw = median_rate(&records, id, "raw");
        let cont = median_rate(&records, id, "raw_continuous");
        let two = median_rate(&records, id, "raw_2");
        let raw_cpu = per_cpu(&records, id, "raw");
        for n in SIZES {
            let case = format!("N={n}");
            let r = median_rate(&records, id, &case);
            if r.is_finite() {
                let eff = per_cpu(&records, id, &case) / raw_cpu;
                println!(
                    "| {id} | {n} | {r:.0} | {:.2}× | {:.2}× | {:.2} | {:.0} | {eff:.2} |",
                    r / raw,
                    r / cont,
                    r / two,
                    mean_episode(&records, id, &case)
                );
            }
        }
    }
}
