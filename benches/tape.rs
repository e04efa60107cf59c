//! Tape benchmarks (issue 3): `h` and `h + H` of the critics' upper bound for 1 and 256 states
//! at HalfCheetah (obs 17, act 6) and Ant (obs 105, act 8) dims with [256, 256] ReLU critics,
//! and one SAC update's worth of forward + backward + Adam at batch 256 (HalfCheetah dims); and
//! the vectorised `tanh` of one batch's actions against the C library's.
//!
//! Each is also printed as a ratio to the bare faer matmuls of the same shapes, run the same way
//! (f32, `Par::Seq` kernels, the same fixed 64-row blocks in parallel on the rayon pool),
//! measured in the same run: the ratio is the tape's overhead.
//!
//! At `B = 1` the evaluator takes its lean row path (matrix–vector kernels); it is also printed
//! as a ratio to the tape's blocked path (`QubEvaluator::tape_only`), to one read of both
//! critics' weights (the memory floor), to itself on one thread and to a bare round trip to the
//! partner thread (a task it must run: what the second core costs by itself), measured in the
//! same run.
//!
//! The first layer's two `B = 1` kernels are also printed on their own against their portable
//! build (`RATIO matvec/…`), in the same run.
//!
//! Run: `cargo bench --bench tape -- --warm-up-time 1 --measurement-time 3`
//! (`OAC2_TAPE_BENCH=b1` runs only the `B = 1` cases, `OAC2_TAPE_BENCH=b256` only the `B = 256`
//! `h` / `h + H` cases.)

use criterion::{Criterion, criterion_group, criterion_main};
use faer::{Accum, Mat, MatMut, MatRef, Par};
use oac2::nn::matvec;
use oac2::nn::sac_loss::{self, SacLosses};
use oac2::nn::tanh::tanh_in_place;
use oac2::nn::{Activation, Adam, AdamConfig, Init, Mlp, QubEvaluator, QubOutput};
use oac2::rng::{self, Purpose};
use rayon::prelude::*;
use std::hint::black_box;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

const HIDDEN: usize = 256;
const BLOCK: usize = 64;

fn net(sizes: &[usize], index: u64) -> Mlp<f32> {
    let mut g = rng::stream(7, Purpose::NetworkInit, index);
    Mlp::new(
        sizes,
        Activation::Relu,
        Activation::Identity,
        Init::TorchDefault,
        &mut g,
    )
    .unwrap()
}

fn mat_f32(r: usize, c: usize, seed: u64) -> Mat<f32> {
    let mut g = rng::stream(seed, Purpose::Testing, 0);
    Mat::from_fn(r, c, |_, _| rng::uniform(&mut g, -1.0, 1.0) as f32)
}

fn mat_f64(r: usize, c: usize, seed: u64) -> Mat<f64> {
    let mut g = rng::stream(seed, Purpose::Testing, 1);
    Mat::from_fn(r, c, |_, _| rng::uniform(&mut g, -1.0, 1.0))
}

/// One matmul of a plan: `(m × k)·(k × n)`, with the operands stored transposed or not.
#[derive(Clone, Copy)]
enum Mm {
    /// `x·W`.
    Nn(usize, usize, usize),
    /// `ȳ·Wᵀ`.
    Nt(usize, usize, usize),
    /// `xᵀ·ȳ`.
    Tn(usize, usize, usize),
}

/// Buffers for a plan (per job): column-major `Vec`s viewed like the tape's buffers.
struct Plan {
    mms: Vec<Mm>,
    bufs: Vec<(Vec<f32>, Vec<f32>, Vec<f32>)>,
}

fn buf(n: usize, seed: u64) -> Vec<f32> {
    let mut g = rng::stream(seed, Purpose::Testing, 2);
    (0..n)
        .map(|_| rng::uniform(&mut g, -1.0, 1.0) as f32)
        .collect()
}

impl Plan {
    fn new(mms: Vec<Mm>) -> Self {
        let bufs = mms
            .iter()
            .map(|&m| match m {
                Mm::Nn(a, k, b) | Mm::Nt(a, k, b) | Mm::Tn(a, k, b) => {
                    (buf(a * k, 1), buf(k * b, 2), vec![0.0; a * b])
                }
            })
            .collect();
        Plan { mms, bufs }
    }

    fn run(&mut self) {
        for (m, (a, b, c)) in self.mms.iter().zip(&mut self.bufs) {
            let (a, b, r, n): (MatRef<'_, f32>, MatRef<'_, f32>, usize, usize) = match *m {
                Mm::Nn(r, k, n) => (
                    MatRef::from_column_major_slice(a, r, k),
                    MatRef::from_column_major_slice(b, k, n),
                    r,
                    n,
                ),
                Mm::Nt(r, k, n) => (
                    MatRef::from_column_major_slice(a, r, k),
                    MatRef::from_column_major_slice(b, n, k).transpose(),
                    r,
                    n,
                ),
                Mm::Tn(r, k, n) => (
                    MatRef::from_column_major_slice(a, k, r).transpose(),
                    MatRef::from_column_major_slice(b, k, n),
                    r,
                    n,
                ),
            };
            let c = MatMut::from_column_major_slice_mut(c, r, n);
            faer::linalg::matmul::matmul(c, Accum::Replace, a, b, 1.0, Par::Seq);
        }
    }
}

/// Plans per block, run in parallel like the tape.
fn run_blocks(plans: &mut [Plan]) {
    if plans.len() == 1 {
        plans[0].run();
    } else {
        plans.par_iter_mut().for_each(|p| p.run());
    }
}

/// Forward of an MLP on `rows`: `x·W` per layer.
fn mlp_fwd(rows: usize, sizes: &[usize]) -> Vec<Mm> {
    sizes.windows(2).map(|w| Mm::Nn(rows, w[0], w[1])).collect()
}

/// Backward of an MLP: `Wᵀ` products for the input adjoints (layers ≥ `first_dx`) and, with
/// `dw`, `xᵀ·ȳ` weight gradients.
fn mlp_bwd(rows: usize, sizes: &[usize], dw: bool, input_grad: bool) -> Vec<Mm> {
    let mut out = Vec::new();
    for (i, w) in sizes.windows(2).enumerate().rev() {
        if dw {
            out.push(Mm::Tn(w[0], rows, w[1]));
        }
        if i > 0 || input_grad {
            out.push(Mm::Nt(rows, w[1], w[0]));
        }
    }
    out
}

fn blocks_of(b: usize, f: impl Fn(usize) -> Vec<Mm>) -> Vec<Plan> {
    (0..b.div_ceil(BLOCK))
        .map(|i| Plan::new(f(BLOCK.min(b - i * BLOCK))))
        .collect()
}

/// `(min, median)` of `n` timings of `f`, in seconds. The minimum is the least disturbed by
/// other processes on a shared machine.
fn times(n: usize, mut f: impl FnMut()) -> (f64, f64) {
    let mut ts: Vec<f64> = (0..n)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .collect();
    ts.sort_by(|a, b| a.partial_cmp(b).unwrap());
    (ts[0], ts[n / 2])
}

/// [`compare_on`] on the global pool (2 cores here) and on a 1-thread pool: on a shared
/// machine the single-thread ratio is the steadier measure of the tape's overhead.
fn compare(name: &str, n: usize, tape: impl FnMut() + Send, bare: impl FnMut() + Send) -> f64 {
    compare_as(name, ("tape", "bare faer matmuls"), n, tape, bare)
}

/// [`compare`] with other names for the two sides.
fn compare_as(
    name: &str,
    labels: (&str, &str),
    n: usize,
    mut tape: impl FnMut() + Send,
    mut bare: impl FnMut() + Send,
) -> f64 {
    let [t, _] = compare_on(name, labels, n, &mut tape, &mut bare);
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    one.install(|| {
        compare_on(
            &format!("{name} [1 thread]"),
            labels,
            n,
            &mut tape,
            &mut bare,
        )
    });
    t.0
}

/// One hand-off the partner thread must take: its half sets `flag`, which the caller's half
/// waits for, so the call lasts from the posting until the caller sees the partner's `DONE`
/// (an empty `join` mostly timed the caller taking its own posting back before the partner
/// saw it). The wait is bounded: a parked partner leaves both halves to the caller, its own
/// first, which then gives up after 100 µs instead of waiting for ever.
fn partner_round_trip(flag: &AtomicBool) {
    flag.store(false, Ordering::Relaxed);
    oac2::nn::partner::join(
        || flag.store(true, Ordering::Release),
        || {
            let t = Instant::now();
            let mut spins = 0u32;
            while !flag.load(Ordering::Acquire) {
                std::hint::spin_loop();
                spins += 1;
                if spins.is_multiple_of(64) && t.elapsed() > std::time::Duration::from_micros(100) {
                    break;
                }
            }
        },
    );
}

/// Interleaves tape and bare runs (so both see the same machine load), prints the ratio and
/// returns `(minimum, median)` in seconds of each side.
fn compare_on(
    name: &str,
    labels: (&str, &str),
    n: usize,
    mut tape: impl FnMut(),
    mut bare: impl FnMut(),
) -> [(f64, f64); 2] {
    let (mut t, mut b) = ((f64::INFINITY, 0.0), (f64::INFINITY, 0.0));
    let mut tm = Vec::new();
    let mut bm = Vec::new();
    for _ in 0..4 {
        let x = times(n / 4, &mut tape);
        let y = times(n / 4, &mut bare);
        t.0 = f64::min(t.0, x.0);
        b.0 = f64::min(b.0, y.0);
        tm.push(x.1);
        bm.push(y.1);
    }
    tm.sort_by(|a, b| a.partial_cmp(b).unwrap());
    bm.sort_by(|a, b| a.partial_cmp(b).unwrap());
    (t.1, b.1) = (tm[2], bm[2]);
    println!(
        "RATIO {name}: {} min {:.1} µs (median {:.1}), {} min {:.1} µs (median {:.1}), \
         ratio of minima {:.3} (overhead {:+.1} %)",
        labels.0,
        t.0 * 1e6,
        t.1 * 1e6,
        labels.1,
        b.0 * 1e6,
        b.1 * 1e6,
        t.0 / b.0,
        (t.0 / b.0 - 1.0) * 100.0
    );
    [t, b]
}

/// Reads every parameter once (the row path's floor if it were bound by moving the weights
/// into the core): a sum with 64 independent f32 lanes, AVX-512 where the CPU has it.
fn read_weights(params: &[&[f32]]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx512f")]
        fn wide(params: &[&[f32]]) -> f32 {
            sum64(params)
        }
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F.
            return unsafe { wide(params) };
        }
    }
    sum64(params)
}

/// Sums `p` with 16 independent AVX-512 accumulators (256 lanes; 12 AVX2 ones where the CPU has
/// no AVX-512), so neither an add chain nor the loop limits it: the rate the cache hierarchy
/// delivers a buffer to one core.
fn read_l2(p: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx512f")]
        fn wide(p: &[f32]) -> f32 {
            use std::arch::x86_64::*;
            const K: usize = 16;
            let mut a = [_mm512_setzero_ps(); K];
            let mut it = p.chunks_exact(16 * K);
            for c in &mut it {
                for (k, acc) in a.iter_mut().enumerate() {
                    // SAFETY: `c` holds 16·K entries, so 16 at `16·k` are in bounds.
                    let v = unsafe { _mm512_loadu_ps(c.as_ptr().add(16 * k)) };
                    *acc = _mm512_add_ps(*acc, v);
                }
            }
            let mut s = a
                .iter()
                .fold(_mm512_setzero_ps(), |s, &v| _mm512_add_ps(s, v));
            for &v in it.remainder() {
                s = _mm512_add_ps(s, _mm512_set1_ps(v));
            }
            _mm512_reduce_add_ps(s)
        }
        #[target_feature(enable = "avx2,avx")]
        fn avx2(p: &[f32]) -> f32 {
            use std::arch::x86_64::*;
            const K: usize = 12;
            let mut a = [_mm256_setzero_ps(); K];
            let mut it = p.chunks_exact(8 * K);
            for c in &mut it {
                for (k, acc) in a.iter_mut().enumerate() {
                    // SAFETY: `c` holds 8·K entries, so 8 at `8·k` are in bounds.
                    let v = unsafe { _mm256_loadu_ps(c.as_ptr().add(8 * k)) };
                    *acc = _mm256_add_ps(*acc, v);
                }
            }
            let s = a
                .iter()
                .fold(_mm256_setzero_ps(), |s, &v| _mm256_add_ps(s, v));
            let mut lanes = [0.0f32; 8];
            // SAFETY: `lanes` holds 8 entries.
            unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), s) };
            lanes.iter().sum::<f32>() + it.remainder().iter().sum::<f32>()
        }
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F.
            return unsafe { wide(p) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2.
            return unsafe { avx2(p) };
        }
    }
    sum64(&[p])
}

#[inline(always)]
fn sum64(params: &[&[f32]]) -> f32 {
    let mut acc = [0.0f32; 64];
    for p in params {
        let mut it = p.chunks_exact(64);
        for c in &mut it {
            for (a, &v) in acc.iter_mut().zip(c) {
                *a += v;
            }
        }
        for (a, &v) in acc.iter_mut().zip(it.remainder()) {
            *a += v;
        }
    }
    acc.iter().sum()
}

/// Which cases `OAC2_TAPE_BENCH` selects: unset runs all, `b1` only the one-state cases, `b256`
/// only the 256-state `qub` cases (the criterion filter alone does not skip the `RATIO` runs).
#[derive(Clone, Copy, PartialEq)]
enum Cases {
    All,
    B1,
    B256,
}

fn cases() -> Cases {
    match std::env::var("OAC2_TAPE_BENCH").as_deref() {
        Err(_) | Ok("") => Cases::All,
        Ok("b1") => Cases::B1,
        Ok("b256") => Cases::B256,
        Ok(v) => {
            eprintln!("OAC2_TAPE_BENCH is {v:?}; expected b1, b256 or unset");
            std::process::exit(2)
        }
    }
}

fn qub_benches(c: &mut Criterion) {
    for (env, obs_dim, d) in [("halfcheetah", 17, 6), ("ant", 105, 8)] {
        let sizes = [obs_dim + d, HIDDEN, HIDDEN, 1];
        let q1 = net(&sizes, 1);
        let q2 = net(&sizes, 2);
        for b in [1usize, 256] {
            if (b == 1 && cases() == Cases::B256) || (b != 1 && cases() == Cases::B1) {
                continue;
            }
            let obs = mat_f32(b, obs_dim, 3);
            let u = mat_f64(b, d, 4);
            let mut ev = QubEvaluator::new();
            let mut out = QubOutput::default();
            for hessian in [false, true] {
                let what = if hessian { "h_and_H" } else { "h" };
                let id = format!("qub/{what}/{env}/B{b}");
                // One `h` (and `H`) evaluation of this case with a given evaluator.
                let eval = |ev: &mut QubEvaluator<f32>, out: &mut QubOutput| {
                    ev.evaluate(&q1, &q2, obs.as_ref(), u.as_ref(), 4.66, hessian, out)
                        .unwrap();
                    black_box(&*out);
                };
                let mut call = || eval(&mut ev, &mut out);
                c.bench_function(&id, |bch| bch.iter(&mut call));
                // Bare matmuls of a gradient through both critics (ReLU: the Hessian adds no
                // matmul).
                // One task per (block, critic), as the evaluator runs them.
                let mut plans: Vec<Plan> = blocks_of(b, |rows| {
                    let mut v = mlp_fwd(rows, &sizes);
                    v.extend(mlp_bwd(rows, &sizes, false, true));
                    v
                })
                .into_iter()
                .flat_map(|p| [Plan::new(p.mms.clone()), p])
                .collect();
                c.bench_function(&format!("{id}/bare_matmuls"), |bch| {
                    bch.iter(|| run_blocks(&mut plans))
                });
                let n = if b == 1 { 20_000 } else { 400 };
                compare(&id, n, &mut call, || run_blocks(&mut plans));
                if QubEvaluator::uses_row_path(&q1, &q2, b) {
                    // Baseline in the same run: the row path with both critics on the caller.
                    let mut ev_one = QubEvaluator::one_thread();
                    let mut out_one = QubOutput::default();
                    let mut call_one = || eval(&mut ev_one, &mut out_one);
                    c.bench_function(&format!("{id}/one_thread"), |bch| bch.iter(&mut call_one));
                    let [(_, two), (_, one)] = compare_on(
                        &format!("{id} row path: two cores vs one thread"),
                        ("two cores", "one thread"),
                        n,
                        &mut call,
                        &mut call_one,
                    );
                    // What the second core costs by itself: a task the partner thread must
                    // run, handed over and back (`partner_round_trip`), beside the call in the
                    // same minutes. A two-core call takes at least half the one-thread time
                    // plus this.
                    let flag = AtomicBool::new(false);
                    let [_, (_, handoff)] = compare_on(
                        &format!("{id} row path vs a bare round trip to the partner thread"),
                        ("row path", "partner round trip"),
                        n,
                        &mut call,
                        || partner_round_trip(&flag),
                    );
                    println!("bench-record {id}/two_cores_us {}", two * 1e6);
                    println!("bench-record {id}/one_thread_us {}", one * 1e6);
                    println!("bench-record {id}/partner_handoff_us {}", handoff * 1e6);
                    // Baseline in the same run: the tape's blocked path for the same rows.
                    let mut ev_tape = QubEvaluator::tape_only();
                    let mut out_tape = QubOutput::default();
                    let mut call_tape = || eval(&mut ev_tape, &mut out_tape);
                    c.bench_function(&format!("{id}/tape_path"), |bch| bch.iter(&mut call_tape));
                    compare_as(
                        &format!("{id} row path vs tape path"),
                        ("row path", "tape path"),
                        n,
                        &mut call,
                        &mut call_tape,
                    );
                    // Bandwidth floor in the same run: reading both critics' weights once.
                    let params: Vec<&[f32]> = q1.params().into_iter().chain(q2.params()).collect();
                    let kb = params.iter().map(|p| p.len()).sum::<usize>() * 4 / 1024;
                    compare_as(
                        &format!("{id} row path vs reading the {kb} KB of weights"),
                        ("row path", "weight read"),
                        n,
                        &mut call,
                        || {
                            black_box(read_weights(black_box(&params)));
                        },
                    );
                    // The L2 ceiling: the same bytes as one contiguous buffer, summed with 16
                    // independent 16-lane accumulators (no add chain limits it), for both
                    // critics and for one.
                    let flat: Vec<f32> = params.iter().flat_map(|p| p.iter().copied()).collect();
                    let one: Vec<f32> = q1.params().into_iter().flatten().copied().collect();
                    for (what, buf) in [("both critics", &flat), ("one critic", &one)] {
                        let [_, (_, read)] = compare_on(
                            &format!(
                                "{id} row path vs L2 read ceiling ({what}, {} KB)",
                                buf.len() * 4 / 1024
                            ),
                            ("row path", "L2 read"),
                            n,
                            &mut call,
                            || {
                                black_box(read_l2(black_box(buf)));
                            },
                        );
                        if what == "one critic" {
                            // The row path's floor on two cores (each reads one critic's
                            // weights), for bench-peers' ceiling column.
                            println!("bench-record {id}/l2_read_one_critic_us {}", read * 1e6);
                        }
                    }
                }
            }
        }
    }
}

/// Everything one SAC update of issue 4 computes, HalfCheetah dims, batch 256.
struct Update {
    policy: Mlp<f32>,
    q1: Mlp<f32>,
    q2: Mlp<f32>,
    q1_targ: Mlp<f32>,
    q2_targ: Mlp<f32>,
    opt_pi: Adam<f32>,
    opt_q1: Adam<f32>,
    opt_q2: Adam<f32>,
    opt_alpha: Adam<f32>,
    log_alpha: [f32; 1],
    losses: SacLosses<f32>,
    obs: Mat<f32>,
    act: Mat<f32>,
    next_obs: Mat<f32>,
    noise: Mat<f32>,
    next_noise: Mat<f32>,
    reward: Vec<f32>,
    terminated: Vec<bool>,
}

impl Update {
    fn new(obs_dim: usize, d: usize, b: usize) -> Self {
        let qs = [obs_dim + d, HIDDEN, HIDDEN, 1];
        let ps = [obs_dim, HIDDEN, HIDDEN, 2 * d];
        let q1 = net(&qs, 1);
        let q2 = net(&qs, 2);
        let policy = net(&ps, 3);
        let cfg = AdamConfig::default();
        Update {
            opt_pi: Adam::new(cfg, &policy.param_lens()),
            opt_q1: Adam::new(cfg, &q1.param_lens()),
            opt_q2: Adam::new(cfg, &q2.param_lens()),
            opt_alpha: Adam::new(cfg, &[1]),
            log_alpha: [0.0],
            q1_targ: q1.clone(),
            q2_targ: q2.clone(),
            q1,
            q2,
            policy,
            losses: SacLosses::new(),
            obs: mat_f32(b, obs_dim, 10),
            act: mat_f32(b, d, 11),
            next_obs: mat_f32(b, obs_dim, 12),
            noise: mat_f32(b, d, 13),
            next_noise: mat_f32(b, d, 14),
            reward: (0..b).map(|i| (i as f32 * 0.1).sin()).collect(),
            terminated: (0..b).map(|i| i % 50 == 0).collect(),
        }
    }

    fn step(&mut self) {
        let alpha = (self.log_alpha[0] as f64).exp();
        let y = self
            .losses
            .soft_q_target(
                &self.policy,
                &self.q1_targ,
                &self.q2_targ,
                self.next_obs.as_ref(),
                self.next_noise.as_ref(),
                &self.reward,
                &self.terminated,
                0.99,
                alpha,
            )
            .unwrap();
        let cg = self
            .losses
            .critic(&self.q1, &self.q2, self.obs.as_ref(), self.act.as_ref(), &y)
            .unwrap();
        self.opt_q1.step(&mut self.q1.params_mut(), cg.q1).unwrap();
        self.opt_q2.step(&mut self.q2.params_mut(), cg.q2).unwrap();
        let ag = self
            .losses
            .actor(
                &self.policy,
                &self.q1,
                &self.q2,
                self.obs.as_ref(),
                self.noise.as_ref(),
                alpha,
                -1.0,
            )
            .unwrap();
        self.opt_pi
            .step(&mut self.policy.params_mut(), ag.policy)
            .unwrap();
        let target_entropy = -(self.act.ncols() as f64);
        let (_, g) =
            sac_loss::alpha_loss_and_grad(self.log_alpha[0], ag.log_prob, target_entropy).unwrap();
        self.opt_alpha
            .step(&mut [&mut self.log_alpha[..]], &[&[g][..]])
            .unwrap();
        self.q1_targ.soft_update_from(&self.q1, 0.005);
        self.q2_targ.soft_update_from(&self.q2, 0.005);
    }
}

fn sac_bench(c: &mut Criterion) {
    if cases() != Cases::All {
        return;
    }
    let (obs_dim, d, b) = (17, 6, 256);
    let mut up = Update::new(obs_dim, d, b);
    c.bench_function("sac_update/halfcheetah/B256", |bch| bch.iter(|| up.step()));
    let qs = [obs_dim + d, HIDDEN, HIDDEN, 1];
    let ps = [obs_dim, HIDDEN, HIDDEN, 2 * d];
    // The update's matmuls: target (policy + 2 target critics forward), critic loss (2 critics
    // forward + weight-gradient backward), actor loss (policy forward, 2 critics forward +
    // input-gradient backward, policy weight-gradient backward).
    let mut plans = blocks_of(b, |rows| {
        let mut v = mlp_fwd(rows, &ps);
        for _ in 0..2 {
            v.extend(mlp_fwd(rows, &qs));
        }
        for _ in 0..2 {
            v.extend(mlp_fwd(rows, &qs));
            v.extend(mlp_bwd(rows, &qs, true, false));
        }
        v.extend(mlp_fwd(rows, &ps));
        for _ in 0..2 {
            v.extend(mlp_fwd(rows, &qs));
            v.extend(mlp_bwd(rows, &qs, false, true));
        }
        v.extend(mlp_bwd(rows, &ps, true, false));
        v
    });
    c.bench_function("sac_update/halfcheetah/B256/bare_matmuls", |bch| {
        bch.iter(|| run_blocks(&mut plans))
    });
    let tape = compare(
        "sac_update/halfcheetah/B256",
        200,
        || up.step(),
        || run_blocks(&mut plans),
    );
    println!(
        "RATE sac_update/halfcheetah/B256: {:.0} updates/s (from the minimum)",
        1.0 / tape
    );
}

/// The first layer's two kernels of the `B = 1` row path — the forward's dot products (whose
/// last chunk of inputs is partial: 23 = 16 + 7, 113 = 7·16 + 1) and the backward's scaled sums
/// on the action rows (6 or 8 rows, half the units off as after a ReLU) — on the detected
/// instruction set against the portable build of the same sums, in the same run.
fn first_layer_kernel_bench(_c: &mut Criterion) {
    let isa = matvec::detect();
    if cases() == Cases::B256 || isa == matvec::Isa::Baseline {
        return;
    }
    let label = format!("{isa:?}");
    for (env, obs_dim, d) in [("halfcheetah", 17, 6), ("ant", 105, 8)] {
        let n = obs_dim + d;
        let (w, x, b) = (buf(n * HIDDEN, 11), buf(n, 12), buf(HIDDEN, 13));
        let mut ybar = buf(HIDDEN, 14);
        for v in ybar.iter_mut().step_by(2) {
            *v = 0.0;
        }
        let [mut y1, mut y2] = [vec![0.0f32; HIDDEN], vec![0.0f32; HIDDEN]];
        compare_on(
            &format!("matvec/{env}/first_layer forward ({n} × {HIDDEN})"),
            (&label, "portable"),
            20_000,
            || matvec::dot_cols(isa, black_box(&w), &x, &b, &mut y1),
            || matvec::dot_cols(matvec::Isa::Baseline, black_box(&w), &x, &b, &mut y2),
        );
        let [mut a1, mut a2] = [vec![0.0f32; d], vec![0.0f32; d]];
        let [mut s1, mut s2] = [Vec::new(), Vec::new()];
        compare_on(
            &format!("matvec/{env}/first_layer backward ({d} action rows × {HIDDEN})"),
            (&label, "portable"),
            20_000,
            || matvec::axpy_cols(isa, black_box(&w), &ybar, obs_dim, &mut a1, &mut s1),
            || {
                let base = matvec::Isa::Baseline;
                matvec::axpy_cols(base, black_box(&w), &ybar, obs_dim, &mut a2, &mut s2)
            },
        );
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(
            bits(&y1),
            bits(&y2),
            "{env}: forward bits differ from the portable build"
        );
        assert_eq!(
            bits(&a1),
            bits(&a2),
            "{env}: backward bits differ from the portable build"
        );
    }
}

/// The squashing of one HalfCheetah batch (256 × 6 actions): `nn::tanh` against the C
/// library's `tanh`, in the same run.
fn tanh_bench(c: &mut Criterion) {
    if cases() != Cases::All {
        return;
    }
    let u = mat_f64(256, 6, 5);
    let xs: Vec<f64> = (0..256 * 6).map(|k| 1.5 * u[(k / 6, k % 6)]).collect();
    let mut ours = xs.clone();
    let mut lib = xs.clone();
    let mut run_ours = || {
        ours.copy_from_slice(&xs);
        tanh_in_place(&mut ours);
        black_box(&ours);
    };
    let mut run_lib = || {
        for (o, &x) in lib.iter_mut().zip(&xs) {
            *o = x.tanh();
        }
        black_box(&lib);
    };
    c.bench_function("tanh/1536", |b| b.iter(&mut run_ours));
    c.bench_function("tanh/1536/c_library", |b| b.iter(&mut run_lib));
    compare_on(
        "tanh/1536",
        ("nn::tanh", "C library tanh"),
        20_000,
        &mut run_ours,
        &mut run_lib,
    );
}

criterion_group!(
    benches,
    qub_benches,
    first_layer_kernel_bench,
    sac_bench,
    tanh_bench
);
criterion_main!(benches);
