//! Physics throughput of `BatchEnv` against raw MuJoCo.
//!
//! Unit: one physics step = one `mj_step` call (an env step is `frame_skip` of them), as in
//! the issue's peer table. Measured: `BatchEnv::step` with fresh uniform random actions every
//! env step (drawn outside the timed calls; episodes end and auto-reset as in training's
//! warm-up phase), on rayon's global pool.
//!
//! Baselines, each a loop of raw `mj_step` on one instance of the same model per thread:
//! - `raw_episodes` (the unit of the ratio, one thread): fresh uniform random controls every
//!   `frame_skip` steps, and whenever Gymnasium's health check would end the episode (or at
//!   1000 control steps) `mj_resetData` + the v5 reset noise + `mj_forward`, so the mix of
//!   free flight, contacts and resets is the one `BatchEnv` sees (the table shows both mean
//!   episode lengths). The cost of an `mj_step` depends on that mix (contacts), so this is the
//!   fair unit.
//! - `raw_episodes_2_threads`: two threads each running the `raw_episodes` loop on its own
//!   instance, nothing shared: what the two cores give without any synchronisation, i.e. the
//!   ceiling of the ratio on this machine (the issue calls it 2.0×). "Of ceiling" is
//!   `BatchEnv` over it.
//! - `raw_continuous` (criterion table only): one instance never terminated (put back to
//!   `qpos0` every 1000 control steps, 16 cycled controls): it spends most steps fallen and in
//!   contact, so its steps are dearer; kept for comparison with earlier figures.
//!
//! **The verdict (interleaved rounds).** The goal lines (`physics goal: …`) come from rounds
//! in which the baselines and `BatchEnv` alternate, so a burst of load from other processes
//! hits both sides of a ratio. Per task: every case (`raw_episodes`, `raw_episodes_2_threads`,
//! `BatchEnv` at N = 64 and N = 256) is first warmed up for the same time (0.5 s), which also
//! sizes its measurements to about 0.3 s each, and `BatchEnv` at least until every instance
//! has run 400 env steps (its instances start their first episodes together; the mix of
//! episode ages, and so of contact states, settles after a few episode lengths, which the
//! one-instance loops reach within their 0.5 s); then `R` rounds (default 7) each run
//!
//! ```text
//! base, BatchEnv N=64, base, BatchEnv N=256, base, BatchEnv N=64 rollout's workload,
//! [base, the same without contact forces (Ant)]    (base = raw_episodes, then raw_2_threads)
//! ```
//!
//! and one closing `base`, so every `BatchEnv` measurement sits between two baseline
//! measurements. A round's ratio is that `BatchEnv` rate over the mean of the two
//! `raw_episodes` rates on either side ("of ceiling": over the two `raw_2_threads` rates).
//! Printed: the median over the rounds and the min–max of every rate and ratio, the mean
//! episode lengths, the parallel efficiency (physics steps per CPU-second of the process over
//! `raw_episodes`'s, summed over the rounds; 1.0 = no overhead, meaningful even when other
//! processes compete for the cores) and the load average before and after.
//! `OAC2_PHYSICS_ROUNDS` (≥ 1) and `OAC2_PHYSICS_ROUND_MS` change `R` and the measurement
//! length. The third `BatchEnv` case runs the workload of the peer's `mujoco.rollout` figure
//! (nothing terminates, episodes of 1000 physics steps from reset states), so that
//! `cargo xtask bench-peers` can compare the same physics with it; for Ant a fourth drops the
//! contact forces rollout does not compute (`mj_rnePostConstraint`); their ratios to the raw
//! loops (a different workload) are printed but are no goal.
//!
//! **The per-N table (criterion).** Every case, N ∈ {1, 16, 64, 256} and `raw_continuous`,
//! one after another, criterion's samples (defaults: 1 s warm-up, 2 s measurement per case;
//! `--warm-up-time` / `--measurement-time` override them), ratios of medians. Informative on a
//! quiet machine; the rounds above decide the goals.
//!
//! `cargo bench --bench physics` runs both (≈ 2 minutes on the 2-core machine);
//! `OAC2_PHYSICS_BENCH=rounds` only the rounds, `OAC2_PHYSICS_BENCH=table` only the table.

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

/// CPU time of the whole process (all threads), in seconds.
fn process_cpu() -> f64 {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `t` is a valid, writable timespec for the duration of the call.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut t) };
    if rc != 0 {
        return f64::NAN;
    }
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

/// The 1, 5 and 15 minute load averages (`/proc/loadavg`), as printed by `uptime`.
fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unavailable".into())
}

/// One timed measurement of a case.
#[derive(Clone, Copy, Default)]
struct Sample {
    /// Physics steps (`mj_step` calls, all instances and threads).
    steps: u64,
    /// Wall-clock seconds of the timed calls.
    wall: f64,
    /// CPU seconds of the process over the timed calls.
    cpu: f64,
    env_steps: u64,
    ends: u64,
}

impl Sample {
    fn rate(&self) -> f64 {
        self.steps as f64 / self.wall
    }
}

/// `BatchEnv` with its buffers and the action stream feeding it.
struct BatchCase {
    env: BatchEnv,
    out: StepOut,
    actions: Vec<f64>,
    rng: ChaCha8Rng,
    n: usize,
    fs: u64,
}

/// One case of the interleaved rounds, with its state carried from one measurement to the
/// next (episodes continue).
enum Case<'m> {
    Raw(Box<RawEpisodes<'m>>),
    Raw2(Box<[RawEpisodes<'m>; 2]>),
    Batch(Box<BatchCase>),
}

impl Case<'_> {
    /// Runs about `steps` physics steps (per thread for `Raw2`; whole env steps for
    /// `BatchEnv`) and times them.
    fn measure(&mut self, steps: u64, task: &RawTask) -> Sample {
        match self {
            Case::Raw(r) => {
                let (c0, t) = (process_cpu(), Instant::now());
                let (env_steps, ends) = r.run(steps, task);
                let wall = t.elapsed().as_secs_f64();
                Sample {
                    steps,
                    wall,
                    cpu: process_cpu() - c0,
                    env_steps,
                    ends,
                }
            }
            Case::Raw2(pair) => {
                let (c0, t) = (process_cpu(), Instant::now());
                let counts: Vec<(u64, u64)> = std::thread::scope(|s| {
                    let handles: Vec<_> = pair
                        .iter_mut()
                        .map(|r| s.spawn(move || r.run(steps, task)))
                        .collect();
                    handles.into_iter().map(|h| h.join().unwrap()).collect()
                });
                let wall = t.elapsed().as_secs_f64();
                let (env_steps, ends) =
                    counts.iter().fold((0, 0), |(a, b), &(s, n)| (a + s, b + n));
                Sample {
                    steps: 2 * steps,
                    wall,
                    cpu: process_cpu() - c0,
                    env_steps,
                    ends,
                }
            }
            Case::Batch(b) => {
                let per_step = b.n as u64 * b.fs;
                let iters = steps.div_ceil(per_step).max(1);
                let mut s = Sample {
                    steps: iters * per_step,
                    env_steps: iters * b.n as u64,
                    ..Sample::default()
                };
                for _ in 0..iters {
                    for a in b.actions.iter_mut() {
                        *a = uniform(&mut b.rng, -1.0, 1.0);
                    }
                    let (c0, t) = (process_cpu(), Instant::now());
                    b.env.step(&b.actions, &mut b.out).unwrap();
                    s.wall += t.elapsed().as_secs_f64();
                    s.cpu += process_cpu() - c0;
                    s.ends += b
                        .out
                        .terminated
                        .iter()
                        .zip(&b.out.truncated)
                        .filter(|&(&a, &b)| a || b)
                        .count() as u64;
                }
                black_box(&b.out.obs);
                s
            }
        }
    }

    /// Runs the case for at least `secs` and returns the physics steps per measurement that
    /// last about `round` seconds at the rate it reached.
    fn warm_up(&mut self, secs: f64, round: f64, task: &RawTask) -> u64 {
        // BatchEnv's instances start their first episodes together; the mix of episode ages
        // (and so of contact states) settles only after a few episode lengths.
        let min_env_steps = match self {
            Case::Batch(b) => WARM_ENV_STEPS * b.n as u64,
            _ => 0,
        };
        let (mut steps, mut total, mut rate, mut env_steps) = (1000u64, 0.0, 0.0, 0);
        while total < secs || env_steps < min_env_steps {
            let s = self.measure(steps, task);
            total += s.wall;
            env_steps += s.env_steps;
            rate = s.rate()
                / if matches!(self, Case::Raw2(_)) {
                    2.0
                } else {
                    1.0
                };
            steps *= 2;
        }
        ((rate * round) as u64).max(1)
    }
}

/// `BatchEnv` of `n` instances, reset with seed 1, as a case of the rounds.
fn batch_case(config: &MujocoConfig, n: usize) -> Case<'static> {
    let mut env = BatchEnv::new(config.clone(), n).unwrap();
    let (od, ad, fs) = (env.obs_dim(), env.act_dim(), env.frame_skip() as u64);
    let mut obs = vec![0.0; n * od];
    env.reset(1, &mut obs).unwrap();
    let out = StepOut::new(n, od, env.term_names().len());
    Case::Batch(Box::new(BatchCase {
        env,
        out,
        actions: vec![0.0; n * ad],
        rng: stream(1, Purpose::Testing, n as u64),
        n,
        fs,
    }))
}

/// Minor page faults of the process so far (`getrusage`).
fn minor_faults() -> i64 {
    // SAFETY: `getrusage` writes into the zeroed struct it is given.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: `u` is a valid `rusage` to write into.
    let rc = unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    if rc == 0 { u.ru_minflt } else { -1 }
}

/// `OAC2_PHYSICS_BENCH=count`: a fixed amount of work of one case, then one line of counts,
/// for counters that do not depend on the load (`valgrind --tool=cachegrind`, `perf stat -e
/// page-faults`; run twice with different `OAC2_PHYSICS_STEPS` and take the difference to
/// drop the set-up). `OAC2_PHYSICS_TASK` (Hopper-v5 or Ant-v5), `OAC2_PHYSICS_CASE` (`raw`:
/// one instance on this thread; `raw2`: two threads with one each; `batch`: `BatchEnv` of
/// `OAC2_PHYSICS_N` instances on rayon's pool), `OAC2_PHYSICS_STEPS` physics steps (per
/// thread for `raw2`), after a warm-up of `OAC2_PHYSICS_WARM` env steps per instance (400).
fn counts() {
    let id = std::env::var("OAC2_PHYSICS_TASK").unwrap_or_else(|_| "Hopper-v5".into());
    let case = std::env::var("OAC2_PHYSICS_CASE").unwrap_or_else(|_| "batch".into());
    let n = env_number("OAC2_PHYSICS_N", 64) as usize;
    let steps = env_number("OAC2_PHYSICS_STEPS", 100_000);
    let warm_env_steps = env_number("OAC2_PHYSICS_WARM", WARM_ENV_STEPS);
    let config = MujocoConfig::new(&id).unwrap_or_else(|e| {
        eprintln!("physics bench: OAC2_PHYSICS_TASK={id:?}: {e}");
        std::process::exit(2)
    });
    let model = config.load_model().unwrap();
    let ep = episodes(&config.task);
    let qpos0 = model.qpos0().to_vec();
    let task = RawTask {
        ep: &ep,
        qpos0: &qpos0,
        fs: config.frame_skip,
        max_steps: config.max_episode_steps,
    };
    let (mut c, warm) = match case.as_str() {
        "raw" => (
            Case::Raw(Box::new(RawEpisodes::new(&model, &task, 10))),
            warm_env_steps * config.frame_skip as u64,
        ),
        "raw2" => (
            Case::Raw2(Box::new([
                RawEpisodes::new(&model, &task, 11),
                RawEpisodes::new(&model, &task, 12),
            ])),
            warm_env_steps * config.frame_skip as u64,
        ),
        "batch" => (
            batch_case(&config, n),
            warm_env_steps * (n * config.frame_skip) as u64,
        ),
        other => {
            eprintln!("physics bench: OAC2_PHYSICS_CASE={other:?}: expected raw, raw2 or batch");
            std::process::exit(2)
        }
    };
    c.measure(warm, &task);
    let f0 = minor_faults();
    let s = c.measure(steps, &task);
    let faults = minor_faults() - f0;
    let m = model.ffi();
    println!(
        "count {id} {case} n={n}: {} physics steps, {} env steps, {} episode ends, {faults} minor \
         page faults, {:.3} s wall, {:.3} s CPU; MjData arena {} KB + buffer {} KB per instance",
        s.steps,
        s.env_steps,
        s.ends,
        s.wall,
        s.cpu,
        m.narena / 1024,
        m.nbuffer / 1024
    );
}

/// Env steps per instance `BatchEnv` runs before the rounds, at least (Ant's mean episode
/// under random actions is ≈ 165 env steps, Hopper's ≈ 22).
const WARM_ENV_STEPS: u64 = 400;

/// Median and min–max of a list.
fn summary(xs: &[f64]) -> (f64, f64, f64) {
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let m = v.len();
    let median = if m % 2 == 1 {
        v[m / 2]
    } else {
        0.5 * (v[m / 2 - 1] + v[m / 2])
    };
    (median, v[0], v[m - 1])
}

/// A positive whole number from the environment, `default` when unset; any other value stops
/// the bench with a message naming it.
fn env_number(name: &str, default: u64) -> u64 {
    match std::env::var(name) {
        Err(_) => default,
        Ok(v) => match v.parse::<u64>() {
            Ok(n) if n > 0 => n,
            _ => {
                eprintln!("physics bench: {name}={v:?} is not a whole number ≥ 1");
                std::process::exit(2);
            }
        },
    }
}

/// The `BatchEnv` cases of the rounds: (what the table calls it, its `bench-record` key,
/// configuration, N). The goals are stated for N ≥ 64 of the task's own configuration; the
/// third case runs `mujoco.rollout`'s workload (see [`rollout_workload`]), and for a task that
/// reads contact forces (Ant) a fourth runs it without them: rollout computes no
/// `mj_rnePostConstraint`, which Ant-v5's observation and contact cost need after every step.
fn round_cases(config: &MujocoConfig) -> Vec<(&'static str, &'static str, MujocoConfig, usize)> {
    let rollout = rollout_workload(config);
    let mut cases = vec![
        ("BatchEnv N=64", "batch_env_n64", config.clone(), 64),
        ("BatchEnv N=256", "batch_env_n256", config.clone(), 256),
        (
            "BatchEnv N=64, rollout's workload",
            "batch_env_n64_rollout_workload",
            rollout.clone(),
            64,
        ),
    ];
    let mut bare = rollout;
    if let TaskConfig::Ant(b) = &mut bare.task {
        b.include_cfrc_ext_in_observation = false;
        b.contact_cost_weight = 0.0;
        cases.push((
            "BatchEnv N=64, rollout's workload, no contact forces",
            "batch_env_n64_rollout_workload_no_cfrc",
            bare,
            64,
        ));
    }
    cases
}

/// `config` with nothing ending an episode but a limit of 1000 physics steps: what the
/// peer's `mujoco.rollout` figure runs (64 reset states × 1000 physics steps, random controls
/// held for `frame_skip` steps, no termination), so its ratio compares the same physics.
fn rollout_workload(config: &MujocoConfig) -> MujocoConfig {
    let mut c = config.clone();
    match &mut c.task {
        TaskConfig::Hopper(t) => t.terminate_when_unhealthy = false,
        TaskConfig::Ant(t) => t.terminate_when_unhealthy = false,
        _ => {}
    }
    c.max_episode_steps = (1000 / c.frame_skip) as u32;
    c
}

/// Goals of issue #5 at N = 64 on the two cores: physics steps/s.
fn rate_goal(id: &str) -> f64 {
    match id {
        "Hopper-v5" => 122_000.0,
        _ => 56_000.0,
    }
}

/// Goal of issue #5: `BatchEnv` over `raw_episodes` at N ≥ 64.
const RATIO_GOAL: f64 = 1.9;

/// The interleaved rounds of one task (see the module docs); returns the lines to print.
fn rounds(id: &str) -> Vec<String> {
    let (r_count, round) = (
        env_number("OAC2_PHYSICS_ROUNDS", 7) as usize,
        env_number("OAC2_PHYSICS_ROUND_MS", 300) as f64 * 1e-3,
    );
    let warm = 0.5;
    let load_before = load_average();
    let config = MujocoConfig::new(id).unwrap();
    let model = config.load_model().unwrap();
    let ep = episodes(&config.task);
    let qpos0 = model.qpos0().to_vec();
    let task = RawTask {
        ep: &ep,
        qpos0: &qpos0,
        fs: config.frame_skip,
        max_steps: config.max_episode_steps,
    };
    // Stream indices 10.. keep these instances apart from the criterion cases'.
    let mut raw = Case::Raw(Box::new(RawEpisodes::new(&model, &task, 10)));
    let mut raw2 = Case::Raw2(Box::new([
        RawEpisodes::new(&model, &task, 11),
        RawEpisodes::new(&model, &task, 12),
    ]));
    let specs = round_cases(&config);
    let mut batches: Vec<Case> = specs.iter().map(|(_, _, c, n)| batch_case(c, *n)).collect();
    let raw_steps = raw.warm_up(warm, round, &task);
    let raw2_steps = raw2.warm_up(warm, round, &task);
    let batch_steps: Vec<u64> = batches
        .iter_mut()
        .map(|b| b.warm_up(warm, round, &task))
        .collect();

    // base, B(64), base, B(256), base, B(64, rollout's workload), [base, B(64, rollout's
    // workload, no contact forces),] base, B(64), …, base.
    let mut base: Vec<(Sample, Sample)> = Vec::new();
    let mut measure_base = |base: &mut Vec<(Sample, Sample)>| {
        let a = raw.measure(raw_steps, &task);
        let b = raw2.measure(raw2_steps, &task);
        base.push((a, b));
    };
    // Per batch size: (sample, index of the base measurement before it).
    let mut batch: Vec<Vec<(Sample, usize)>> = vec![Vec::new(); specs.len()];
    for _ in 0..r_count {
        for (k, b) in batches.iter_mut().enumerate() {
            measure_base(&mut base);
            let s = b.measure(batch_steps[k], &task);
            batch[k].push((s, base.len() - 1));
        }
    }
    measure_base(&mut base);
    let load_after = load_average();

    let total = |xs: &mut dyn Iterator<Item = Sample>| {
        xs.fold(Sample::default(), |a, s| Sample {
            steps: a.steps + s.steps,
            wall: a.wall + s.wall,
            cpu: a.cpu + s.cpu,
            env_steps: a.env_steps + s.env_steps,
            ends: a.ends + s.ends,
        })
    };
    let raw_total = total(&mut base.iter().map(|b| b.0));
    let raw2_total = total(&mut base.iter().map(|b| b.1));
    let work = |s: &Sample| (s.steps as f64 / s.cpu) / (raw_total.steps as f64 / raw_total.cpu);
    let episode = |s: &Sample| s.env_steps as f64 / s.ends as f64;
    let fmt =
        |(m, lo, hi): (f64, f64, f64), p: usize| format!("{m:.p$} | {lo:.p$}–{hi:.p$}", p = p);

    let mut lines = vec![
        format!(
            "\n{id}: {r_count} interleaved rounds, ~{round:.2} s per measurement, rayon threads \
             = {}, load average {load_before} before, {load_after} after",
            rayon::current_num_threads()
        ),
        "| case | physics steps/s (median) | min–max | ratio vs raw_episodes (median) | \
         min–max | of ceiling (median) | min–max | mean episode | work per CPU-second vs \
         raw_episodes |"
            .into(),
        "|---|---|---|---|---|---|---|---|---|".into(),
    ];
    let raw_rates: Vec<f64> = base.iter().map(|b| b.0.rate()).collect();
    let raw2_rates: Vec<f64> = base.iter().map(|b| b.1.rate()).collect();
    let ceiling: Vec<f64> = base.iter().map(|b| b.1.rate() / b.0.rate()).collect();
    lines.push(format!(
        "| raw_episodes | {} | 1 | | | | {:.0} | 1.00 |",
        fmt(summary(&raw_rates), 0),
        episode(&raw_total)
    ));
    lines.push(format!(
        "| raw_episodes_2_threads | {} | {} | 1 | | {:.0} | {:.2} |",
        fmt(summary(&raw2_rates), 0),
        fmt(summary(&ceiling), 2),
        episode(&raw2_total),
        work(&raw2_total)
    ));
    let mut goals = Vec::new();
    let mut records = vec![format!(
        "bench-record physics/{id}/raw_episodes_2_threads {}",
        summary(&raw2_rates).0
    )];
    for (k, (label, key, case_config, n)) in specs.iter().enumerate() {
        let n = *n;
        let rates: Vec<f64> = batch[k].iter().map(|(s, _)| s.rate()).collect();
        // Against the mean of the baseline measurements on either side.
        let ratio: Vec<f64> = batch[k]
            .iter()
            .map(|&(s, j)| 2.0 * s.rate() / (base[j].0.rate() + base[j + 1].0.rate()))
            .collect();
        let of_ceiling: Vec<f64> = batch[k]
            .iter()
            .map(|&(s, j)| 2.0 * s.rate() / (base[j].1.rate() + base[j + 1].1.rate()))
            .collect();
        let t = total(&mut batch[k].iter().map(|(s, _)| *s));
        lines.push(format!(
            "| {label} | {} | {} | {} | {:.0} | {:.2} |",
            fmt(summary(&rates), 0),
            fmt(summary(&ratio), 2),
            fmt(summary(&of_ceiling), 2),
            episode(&t),
            work(&t)
        ));
        let verdict = |ok: bool| if ok { "met" } else { "not met" };
        let (rm, rlo, rhi) = summary(&ratio);
        // Machine-readable for `cargo xtask bench-peers` (`bench-record <key> <value>`).
        records.push(format!(
            "bench-record physics/{id}/{key} {}",
            summary(&rates).0
        ));
        records.push(format!(
            "bench-record physics/{id}/{key}_of_raw_2_threads {}",
            summary(&of_ceiling).0
        ));
        if *case_config != config {
            // Another workload than the raw loops': its ratios to them are not goals.
            continue;
        }
        if n == 64 {
            let (m, lo, hi) = summary(&rates);
            let g = rate_goal(id);
            goals.push(format!(
                "physics goal: {id} BatchEnv N={n}: {m:.0} physics steps/s (median of \
                 {r_count} rounds, min–max {lo:.0}–{hi:.0}), goal ≥ {g:.0}: {}",
                verdict(m >= g)
            ));
        }
        goals.push(format!(
            "physics goal: {id} BatchEnv N={n} / raw_episodes: {rm:.2}× (median of {r_count} \
             rounds, min–max {rlo:.2}–{rhi:.2}; ceiling raw_episodes_2_threads / raw_episodes \
             {:.2}×), goal ≥ {RATIO_GOAL}×: {}",
            summary(&ceiling).0,
            verdict(rm >= RATIO_GOAL)
        ));
    }
    lines.extend(goals);
    lines.extend(records);
    lines
}

fn main() {
    let which = std::env::var("OAC2_PHYSICS_BENCH").unwrap_or_default();
    let (do_rounds, do_table) = match which.as_str() {
        "rounds" => (true, false),
        "table" => (false, true),
        "count" => {
            counts();
            return;
        }
        "" => (true, true),
        other => {
            eprintln!(
                "physics bench: OAC2_PHYSICS_BENCH={other:?}: expected `rounds`, `table` or `count`"
            );
            std::process::exit(2);
        }
    };
    // The rounds first (the verdict), printed last so it ends the output.
    let verdict: Vec<String> = if do_rounds {
        ["Hopper-v5", "Ant-v5"]
            .iter()
            .flat_map(|id| rounds(id))
            .collect()
    } else {
        Vec::new()
    };
    if do_table {
        table();
    }
    if do_rounds {
        println!("\nthe verdict: interleaved rounds (see the header of benches/physics.rs)");
        for line in verdict {
            println!("{line}");
        }
    }
}

/// The per-N table from criterion's samples.
fn table() {
    let mut c = Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(2))
        .configure_from_args();
    for id in ["Hopper-v5", "Ant-v5"] {
        bench_task(&mut c, id);
    }
    c.final_summary();

    let records = RECORDS.lock().unwrap();
    println!(
        "\nper-N table: physics steps/s (mj_step calls; median over criterion's samples, cases \
         one after another), rayon threads = {}",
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
