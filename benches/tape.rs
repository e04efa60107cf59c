//! Tape benchmarks (issue 3): `h` and `h + H` of the critics' upper bound for 1 and 256 states
//! at HalfCheetah (obs 17, act 6) and Ant (obs 105, act 8) dims with [256, 256] ReLU critics,
//! and one SAC update's worth of forward + backward + Adam at batch 256 (HalfCheetah dims).
//!
//! Each is also printed as a ratio to the bare faer matmuls of the same shapes, run the same way
//! (f32, `Par::Seq` kernels, the same fixed 64-row blocks in parallel on the rayon pool),
//! measured in the same run: the ratio is the tape's overhead.
//!
//! Run: `cargo bench --bench tape -- --warm-up-time 1 --measurement-time 3`

use criterion::{Criterion, criterion_group, criterion_main};
use faer::{Accum, Mat, MatMut, MatRef, Par};
use oac2::nn::sac_loss::{self, SacLosses};
use oac2::nn::{Activation, Adam, AdamConfig, Init, Mlp, QubEvaluator, QubOutput};
use oac2::rng::{self, Purpose};
use rayon::prelude::*;
use std::hint::black_box;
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

/// Buffers for a plan (per block).
struct Plan {
    mms: Vec<Mm>,
    bufs: Vec<(Mat<f32>, Mat<f32>, Mat<f32>)>,
}

impl Plan {
    fn new(mms: Vec<Mm>) -> Self {
        let bufs = mms
            .iter()
            .map(|&m| match m {
                Mm::Nn(a, k, b) => (mat_f32(a, k, 1), mat_f32(k, b, 2), Mat::zeros(a, b)),
                Mm::Nt(a, k, b) => (mat_f32(a, k, 1), mat_f32(b, k, 2), Mat::zeros(a, b)),
                Mm::Tn(a, k, b) => (mat_f32(k, a, 1), mat_f32(k, b, 2), Mat::zeros(a, b)),
            })
            .collect();
        Plan { mms, bufs }
    }

    fn run(&mut self) {
        for (m, (a, b, c)) in self.mms.iter().zip(&mut self.bufs) {
            let (a, b): (MatRef<'_, f32>, MatRef<'_, f32>) = match m {
                Mm::Nn(..) => (a.as_ref(), b.as_ref()),
                Mm::Nt(..) => (a.as_ref(), b.as_ref().transpose()),
                Mm::Tn(..) => (a.as_ref().transpose(), b.as_ref()),
            };
            let c: MatMut<'_, f32> = c.as_mut();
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

/// Median of `n` timings of `f`, in seconds.
fn median_time(n: usize, mut f: impl FnMut()) -> f64 {
    let mut ts: Vec<f64> = (0..n)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .collect();
    ts.sort_by(|a, b| a.partial_cmp(b).unwrap());
    ts[n / 2]
}

fn report(name: &str, tape: f64, bare: f64) {
    println!(
        "RATIO {name}: tape {:.1} µs, bare faer matmuls {:.1} µs, ratio {:.3} (overhead {:+.1} %)",
        tape * 1e6,
        bare * 1e6,
        tape / bare,
        (tape / bare - 1.0) * 100.0
    );
}

fn qub_benches(c: &mut Criterion) {
    for (env, obs_dim, d) in [("halfcheetah", 17, 6), ("ant", 105, 8)] {
        let sizes = [obs_dim + d, HIDDEN, HIDDEN, 1];
        let q1 = net(&sizes, 1);
        let q2 = net(&sizes, 2);
        for b in [1usize, 256] {
            let obs = mat_f32(b, obs_dim, 3);
            let u = mat_f64(b, d, 4);
            let mut ev = QubEvaluator::new();
            let mut out = QubOutput::default();
            for hessian in [false, true] {
                let what = if hessian { "h_and_H" } else { "h" };
                let id = format!("qub/{what}/{env}/B{b}");
                let mut call = || {
                    ev.evaluate(&q1, &q2, obs.as_ref(), u.as_ref(), 4.66, hessian, &mut out)
                        .unwrap();
                    black_box(&out);
                };
                c.bench_function(&id, |bch| bch.iter(&mut call));
                // Bare matmuls of a gradient through both critics (ReLU: the Hessian adds no
                // matmul).
                let mut plans = blocks_of(b, |rows| {
                    let mut v = Vec::new();
                    for _ in 0..2 {
                        v.extend(mlp_fwd(rows, &sizes));
                        v.extend(mlp_bwd(rows, &sizes, false, true));
                    }
                    v
                });
                c.bench_function(&format!("{id}/bare_matmuls"), |bch| {
                    bch.iter(|| run_blocks(&mut plans))
                });
                let n = if b == 1 { 20_000 } else { 400 };
                let bare = median_time(n, || run_blocks(&mut plans));
                let tape = median_time(n, &mut call);
                report(&id, tape, bare);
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
    let bare = median_time(200, || run_blocks(&mut plans));
    let tape = median_time(200, || up.step());
    report("sac_update/halfcheetah/B256", tape, bare);
    println!(
        "RATE sac_update/halfcheetah/B256: {:.0} updates/s",
        1.0 / tape
    );
}

criterion_group!(benches, qub_benches, sac_bench);
criterion_main!(benches);
