//! SAC update throughput (batch 256, [256, 256]) at Hopper (11/3), HalfCheetah (17/6) and Ant
//! (105/8) dimensions, and the per-step cost of exploration (SAC, OAC, OAC2) for N = 1 and
//! N = 64 states as a fraction of one update.
//!
//! Baselines measured in the same run: one update (for exploration); the same update with
//! the losses on the tape (`Sac::update_tape`, the reference path: the speed-up of the
//! hand-written passes); and a dense f32 GEMM of 256×256×256 on one core (for the update: its
//! time in GEMM-equivalents, and the "GEMM ceiling", the time the update's FLOPs would take
//! at that GEMM speed on both cores). The goals: ≥ 450 updates/s at HalfCheetah dims,
//! ≥ 350 at Ant dims.
//!
//! `cargo bench --bench sac -- --warm-up-time 1 --measurement-time 3`; set
//! `OAC2_BENCH_DIMS=ant` (comma-separated names) to measure only some of the shapes.

use criterion::{Criterion, criterion_group, criterion_main};
use oac2::agent::explore::{Algo, ExploreConfig, ExploreTotals, Explorer};
use oac2::agent::replay::{Batch, Replay};
use oac2::agent::sac::{Sac, SacConfig};
use oac2::rng::{self, Purpose};
use std::hint::black_box;
use std::time::Instant;

const DIMS: [(&str, usize, usize, f64); 3] = [
    ("hopper", 11, 3, 0.0),
    ("halfcheetah", 17, 6, 450.0),
    ("ant", 105, 8, 350.0),
];

fn setup(o: usize, d: usize) -> (Sac, Batch) {
    let sac = Sac::new(o, d, SacConfig::default(), 0).expect("agent");
    let mut replay = Replay::new(o, d, 10_000).expect("replay");
    let mut r = rng::stream(0, Purpose::Testing, 0);
    let mut v =
        |k: usize| -> Vec<f64> { (0..k).map(|_| rng::uniform(&mut r, -1.0, 1.0)).collect() };
    for _ in 0..5000 {
        let (s, a, s2) = (v(o), v(d), v(o));
        replay.push(&s, &a, s[0], &s2, false).expect("push");
    }
    let mut batch = Batch::default();
    replay
        .sample_into(
            256,
            &mut rng::stream(0, Purpose::ReplaySample, 0),
            &mut batch,
        )
        .expect("sample");
    (sac, batch)
}

/// Median seconds of `reps` calls of `f` (after 3 warm-up calls).
fn median_secs(reps: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..3 {
        f();
    }
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[reps / 2]
}

/// CPU seconds used by the calling thread so far.
fn thread_cpu_secs() -> f64 {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `t` is a valid timespec to write into.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
    assert_eq!(rc, 0, "clock_gettime");
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

/// Median CPU seconds per call of `f` on a one-thread pool (all the work on one thread, so
/// other processes sharing the cores do not count): the work of one call.
fn work_secs(reps: usize, f: &mut (dyn FnMut() + Send)) -> f64 {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("pool");
    pool.install(|| {
        for _ in 0..2 {
            f();
        }
        let mut t: Vec<f64> = (0..reps)
            .map(|_| {
                let s = thread_cpu_secs();
                f();
                thread_cpu_secs() - s
            })
            .collect();
        t.sort_by(f64::total_cmp);
        t[reps / 2]
    })
}

/// faer's sequential f32 GEMM at the shapes of an update (CPU time, one thread): layouts
/// (`Aᵀ` for weight gradients, `Bᵀ` for input gradients), row splits, small inner and outer
/// widths.
fn gemm_shapes() {
    let mat = |r: usize, c: usize| {
        faer::Mat::<f32>::from_fn(r, c, |i, j| ((i * 7 + j * 3) % 13) as f32 * 0.01 - 0.05)
    };
    // (label, m, k, n, transpose A, transpose B)
    let shapes = [
        ("C = A·B 256×256×256", 256, 256, 256, false, false),
        ("C = Aᵀ·B (weight grad)", 256, 256, 256, true, false),
        ("C = A·Bᵀ (input grad)", 256, 256, 256, false, true),
        ("rows 128 (×2 = 256)", 128, 256, 256, false, false),
        ("rows 64 (×4 = 256)", 64, 256, 256, false, false),
        ("k = 6 (a·W₁[act])", 256, 6, 256, false, false),
        ("k = 17 (s·W₁[obs])", 256, 17, 256, false, false),
        ("n = 1 (critic output)", 256, 256, 1, false, false),
        ("k = 1 (critic output adjoint)", 256, 1, 256, false, true),
    ];
    for (label, m, k, n, ta, tb) in shapes {
        let a = if ta { mat(k, m) } else { mat(m, k) };
        let b = if tb { mat(n, k) } else { mat(k, n) };
        let mut c = faer::Mat::<f32>::zeros(m, n);
        let t = work_secs(40, &mut || {
            let av = if ta {
                a.as_ref().transpose()
            } else {
                a.as_ref()
            };
            let bv = if tb {
                b.as_ref().transpose()
            } else {
                b.as_ref()
            };
            faer::linalg::matmul::matmul(
                c.as_mut(),
                faer::Accum::Replace,
                av,
                bv,
                1.0f32,
                faer::Par::Seq,
            );
            black_box(&c);
        });
        println!(
            "gemm_shape/{label}: {:.1} µs = {:.1} GFLOP/s",
            t * 1e6,
            2.0 * (m * k * n) as f64 / t / 1e9
        );
    }
}

fn gemm_secs() -> f64 {
    let a = faer::Mat::<f32>::from_fn(256, 256, |i, j| ((i * 7 + j) % 13) as f32 * 0.01);
    let b = a.clone();
    let mut c = faer::Mat::<f32>::zeros(256, 256);
    median_secs(50, || {
        faer::linalg::matmul::matmul(
            c.as_mut(),
            faer::Accum::Replace,
            a.as_ref(),
            b.as_ref(),
            1.0f32,
            faer::Par::Seq,
        );
        black_box(&c);
    })
}

/// FLOPs (multiply-adds × 2) of the GEMMs of one update as `Sac::update` runs them (batch
/// `b`, hidden width `h`, two hidden layers, β_LB = −1 so each row of the actor's pass goes
/// back through one critic); element-wise work is not counted.
fn update_flops(o: usize, d: usize, h: usize, b: usize) -> f64 {
    let mm = |k: usize, n: usize| 2.0 * (b * k * n) as f64;
    let policy_fwd = mm(o, h) + mm(h, h) + mm(h, 2 * d);
    let critic_fwd = mm(o + d, h) + mm(h, h) + mm(h, 1);
    // Critic forward from the shared observation part b₁ + s·W₁[obs].
    let critic_fwd_shared = mm(d, h) + mm(h, h) + mm(h, 1);
    let target = policy_fwd + 2.0 * critic_fwd;
    let critic =
        2.0 * mm(o, h) + 2.0 * critic_fwd_shared + 2.0 * (critic_fwd + mm(h, h) + mm(1, h));
    let actor = policy_fwd
        + 2.0 * critic_fwd_shared
        + (mm(1, h) + mm(h, h) + mm(h, d))
        + (policy_fwd + mm(2 * d, h) + mm(h, h));
    target + critic + actor
}

fn bench(c: &mut Criterion) {
    let gemm = gemm_secs();
    let gemm_work = {
        let a = faer::Mat::<f32>::from_fn(256, 256, |i, j| ((i * 7 + j) % 13) as f32 * 0.01);
        let b = a.clone();
        let mut c = faer::Mat::<f32>::zeros(256, 256);
        work_secs(50, &mut || {
            faer::linalg::matmul::matmul(
                c.as_mut(),
                faer::Accum::Replace,
                a.as_ref(),
                b.as_ref(),
                1.0f32,
                faer::Par::Seq,
            );
            black_box(&c);
        })
    };
    println!(
        "baseline: 256×256×256 f32 GEMM CPU time (one thread) {:.1} µs = {:.1} GFLOP/s",
        gemm_work * 1e6,
        2.0 * 256f64.powi(3) / gemm_work / 1e9
    );
    println!(
        "bench-record gemm_gflops_one_thread {}",
        2.0 * 256f64.powi(3) / gemm_work / 1e9
    );
    gemm_shapes();
    println!(
        "baseline: 256×256×256 f32 GEMM (Par::Seq) {:.1} µs = {:.1} GFLOP/s",
        gemm * 1e6,
        2.0 * 256f64.powi(3) / gemm / 1e9
    );
    let peak = fma_peak_gflops();
    if let Some((g, isa)) = peak {
        // Machine-readable for `cargo xtask bench-peers` (`bench-record <key> <value>`).
        println!("bench-record fma_peak_gflops_one_core {g}");
        println!(
            "baseline: f32 FMA peak of one core ({isa}, independent chains in registers) {g:.1} GFLOP/s; \
             faer's GEMM runs at {:.2} of it",
            2.0 * 256f64.powi(3) / gemm / 1e9 / g
        );
    }
    let only = std::env::var("OAC2_BENCH_DIMS").ok();
    for (name, o, d, goal) in DIMS {
        if let Some(only) = &only
            && !only.split(',').any(|n| n.trim() == name)
        {
            continue;
        }
        let (mut sac, batch) = setup(o, d);
        let mut noise = rng::stream(0, Purpose::UpdateNoise, 0);
        c.bench_function(&format!("sac_update/{name}_{o}_{d}"), |b| {
            b.iter(|| black_box(sac.update(&batch, &mut noise).expect("update")))
        });
        let upd = median_secs(30, || {
            black_box(sac.update(&batch, &mut noise).expect("update"));
        });
        let tape = median_secs(10, || {
            black_box(sac.update_tape(&batch, &mut noise).expect("update"));
        });
        let upd_work = work_secs(20, &mut || {
            black_box(sac.update(&batch, &mut noise).expect("update"));
        });
        let tape_work = work_secs(6, &mut || {
            black_box(sac.update_tape(&batch, &mut noise).expect("update"));
        });
        let flops_w = update_flops(o, d, 256, 256);
        println!("bench-record sac_update_flops/{name} {flops_w}");
        println!("bench-record sac_update_one_thread_secs/{name} {upd_work}");
        println!(
            "sac_update_work/{name}: CPU time on one thread {:.2} ms (tape {:.2} ms: {:.2}×) = {:.1} GFLOP/s = {:.2} of the one-thread GEMM rate; two cores at this efficiency: {:.0} updates/s",
            upd_work * 1e3,
            tape_work * 1e3,
            tape_work / upd_work,
            flops_w / upd_work / 1e9,
            flops_w / upd_work / (2.0 * 256f64.powi(3) / gemm_work),
            2.0 / upd_work
        );
        let goal_txt = if goal > 0.0 {
            format!(", goal {goal:.0} → {:.2}× goal", 1.0 / upd / goal)
        } else {
            String::new()
        };
        let flops = update_flops(o, d, 256, 256);
        let gflops_per_core = 2.0 * 256f64.powi(3) / gemm;
        let ceiling = flops / (2.0 * gflops_per_core);
        println!(
            "sac_update/{name} ({o}/{d}): {:.2} ms = {:.0} updates/s = {:.1} GEMM-256 equivalents{goal_txt}",
            upd * 1e3,
            1.0 / upd,
            upd / gemm
        );
        println!(
            "sac_update/{name}: {:.3} GFLOP/update = {:.1} GFLOP/s; GEMM ceiling on 2 cores {:.2} ms = {:.0} updates/s → at {:.2} of the ceiling",
            flops / 1e9,
            flops / upd / 1e9,
            ceiling * 1e3,
            1.0 / ceiling,
            ceiling / upd
        );
        if let Some((g, _)) = peak {
            println!(
                "sac_update/{name}: at the FMA peak on both cores ({:.0} GFLOP/s) these FLOPs \
                 allow at most {:.0} updates/s",
                2.0 * g,
                2.0 * g * 1e9 / flops
            );
        }
        println!(
            "sac_update_tape/{name}: {:.2} ms = {:.0} updates/s → hand-written passes {:.2}× faster",
            tape * 1e3,
            1.0 / tape,
            tape / upd
        );
        if name == "hopper" {
            continue;
        }
        for n in [1usize, 64] {
            let obs: Vec<f64> = {
                let mut r = rng::stream(1, Purpose::Testing, 0);
                (0..n * o)
                    .map(|_| rng::uniform(&mut r, -1.0, 1.0))
                    .collect()
            };
            for algo in [Algo::Sac, Algo::Oac, Algo::Oac2, Algo::Oac2TrustRegion] {
                let mut ex = Explorer::new(algo, ExploreConfig::default());
                let mut rngs: Vec<_> = (0..n as u64)
                    .map(|i| rng::stream(0, Purpose::Exploration, i))
                    .collect();
                let mut actions = vec![0.0; n * d];
                let mut totals = ExploreTotals::default();
                let id = format!("explore/{name}/{}/n{n}", algo.name());
                c.bench_function(&id, |b| {
                    b.iter(|| {
                        ex.act(&sac, &obs, &mut rngs, &mut actions, &mut totals)
                            .expect("explore");
                        black_box(&actions);
                    })
                });
                let t = median_secs(30, || {
                    ex.act(&sac, &obs, &mut rngs, &mut actions, &mut totals)
                        .expect("explore");
                });
                println!(
                    "{id}: {:.1} µs per step of {n} states = {:.3} of one update",
                    t * 1e6,
                    t / upd
                );
            }
        }
    }
}

/// The f32 multiply-add peak of one core: independent FMA chains, as many as hide the FMA
/// latency on the widest cores (latency ≤ 5 cycles × 2 FMA ports needs ≥ 10) while every chain
/// stays in a register: 16 chains of 16 lanes on AVX-512 (32 zmm registers), 12 of 8 lanes on
/// AVX2 (16 ymm registers hold 12 chains and the two constants; 16 chains forced a spill, so a
/// store-forwarding round trip sat in one chain). The best of [`PROBE_RUNS`] timed runs of a
/// few ms: preemption and the host only ever slow a run, and a single run read 87.3 GFLOP/s on
/// a Zen 3 where faer's GEMM ran at 92.9 (earlier sessions' single readings there: 78–103).
/// `None` without FMA.
fn fma_peak_gflops() -> Option<(f64, &'static str)> {
    #[cfg(target_arch = "x86_64")]
    {
        const ITERS: usize = 1_000_000;
        let run = |f: &dyn Fn() -> f32, lanes: usize| {
            let _ = black_box(f());
            let fastest = (0..PROBE_RUNS)
                .map(|_| {
                    let t = Instant::now();
                    black_box(f());
                    t.elapsed().as_secs_f64()
                })
                .fold(f64::INFINITY, f64::min);
            (2 * lanes * ITERS) as f64 / fastest / 1e9
        };
        if is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F (checked just above).
            let g = run(&|| unsafe { fma_chains_avx512(ITERS) }, 16 * AVX512_CHAINS);
            return Some((g, "AVX-512"));
        }
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has AVX2 and FMA (checked just above).
            let g = run(&|| unsafe { fma_chains_avx2(ITERS) }, 8 * AVX2_CHAINS);
            return Some((g, "AVX2"));
        }
    }
    None
}

/// Timed runs of the FMA probe; its reading is the fastest (see [`fma_peak_gflops`]).
const PROBE_RUNS: usize = 40;

/// Independent FMA chains of the probe (see [`fma_peak_gflops`]).
const AVX512_CHAINS: usize = 16;
const AVX2_CHAINS: usize = 12;

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn fma_chains_avx512(iters: usize) -> f32 {
    use std::arch::x86_64::*;
    let a = _mm512_set1_ps(black_box(0.999_999));
    let b = _mm512_set1_ps(black_box(1e-7));
    let mut acc = [_mm512_set1_ps(1.0); AVX512_CHAINS];
    for _ in 0..black_box(iters) {
        for x in acc.iter_mut() {
            *x = _mm512_fmadd_ps(*x, a, b);
        }
    }
    let mut s = _mm512_setzero_ps();
    for x in acc {
        s = _mm512_add_ps(s, x);
    }
    _mm512_reduce_add_ps(s)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn fma_chains_avx2(iters: usize) -> f32 {
    use std::arch::x86_64::*;
    let a = _mm256_set1_ps(black_box(0.999_999));
    let b = _mm256_set1_ps(black_box(1e-7));
    let mut acc = [_mm256_set1_ps(1.0); AVX2_CHAINS];
    for _ in 0..black_box(iters) {
        for x in acc.iter_mut() {
            *x = _mm256_fmadd_ps(*x, a, b);
        }
    }
    let mut s = _mm256_setzero_ps();
    for x in acc {
        s = _mm256_add_ps(s, x);
    }
    let mut out = [0.0f32; 8];
    // SAFETY: `out` holds exactly the 8 floats written.
    unsafe { _mm256_storeu_ps(out.as_mut_ptr(), s) };
    out.iter().sum()
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = bench
}
criterion_main!(benches);
