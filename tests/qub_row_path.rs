//! The lean `B = 1` path of `QubEvaluator` (matrix–vector kernels, no tape) against the tape's
//! blocked path, finite differences and the ReLU closed form; its kernels against a plain
//! reference and across instruction sets. Tolerances are stated next to each check.
#![allow(clippy::needless_range_loop)]

mod common;
use common::*;
use faer::{Mat, MatRef};
use oac2::autodiff::Real;
use oac2::nn::matvec::{self, Isa};
use oac2::nn::{Activation, Init, Mlp, QubEvaluator, QubOutput};

fn mlp<T: Real>(sizes: &[usize], acts: &[Activation], seed: u64) -> Mlp<T> {
    let mut g = rng(seed);
    Mlp::with_activations(sizes, acts, Init::TorchDefault, &mut g).unwrap()
}

fn relu_acts(layers: usize) -> Vec<Activation> {
    let mut a = vec![Activation::Relu; layers];
    a[layers - 1] = Activation::Identity;
    a
}

fn random_mat(seed: u64, r: usize, c: usize, lo: f64, hi: f64) -> Mat<f64> {
    let v = uniform_vec(&mut rng(seed), r * c, lo, hi);
    Mat::from_fn(r, c, |i, j| v[j * r + i])
}

fn eval<T: Real>(
    ev: &mut QubEvaluator<T>,
    q1: &Mlp<T>,
    q2: &Mlp<T>,
    obs: MatRef<'_, f64>,
    u: MatRef<'_, f64>,
    beta: f64,
) -> QubOutput {
    let mut out = QubOutput::default();
    ev.evaluate(q1, q2, obs, u, beta, true, &mut out).unwrap();
    out
}

/// `|x − y| ≤ rtol · scale` entrywise, with `scale` the largest magnitude of the reference.
fn assert_near(what: &str, got: &[f64], want: &[f64], rtol: f64) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-300);
    for (e, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= rtol * scale,
            "{what}: entry {e}: {g} vs {w} (scale {scale})"
        );
    }
}

/// Shapes covering: HalfCheetah / Ant widths, inputs that are and are not multiples of 16,
/// one hidden layer (no fused last layer), three hidden layers, an identity hidden layer.
fn cases() -> Vec<(usize, usize, Vec<usize>, Vec<Activation>)> {
    use Activation::{Identity as I, Relu as R};
    vec![
        (17, 6, vec![23, 256, 256, 1], relu_acts(3)),
        (105, 8, vec![113, 256, 256, 1], relu_acts(3)),
        (10, 6, vec![16, 32, 1], relu_acts(2)),
        (3, 2, vec![5, 7, 9, 33, 1], relu_acts(4)),
        (4, 3, vec![7, 20, 17, 1], vec![R, I, I]),
        (1, 1, vec![2, 1, 1], vec![R, I]),
    ]
}

#[test]
fn row_path_matches_the_tape_path_in_f64() {
    // Same derivatives, different summation order: agreement to 1e-12 of the largest entry.
    for (ci, (obs_dim, d, sizes, acts)) in cases().into_iter().enumerate() {
        let q1: Mlp<f64> = mlp(&sizes, &acts, 100 + ci as u64);
        let q2: Mlp<f64> = mlp(&sizes, &acts, 200 + ci as u64);
        assert!(QubEvaluator::uses_row_path(&q1, &q2, 1));
        for trial in 0..4u64 {
            let s = 1000 * ci as u64 + trial;
            let obs = random_mat(s, 1, obs_dim, -2.0, 2.0);
            let u = random_mat(s + 500, 1, d, -2.0, 2.0);
            let row = eval(
                &mut QubEvaluator::new(),
                &q1,
                &q2,
                obs.as_ref(),
                u.as_ref(),
                4.66,
            );
            let tape = eval(
                &mut QubEvaluator::tape_only(),
                &q1,
                &q2,
                obs.as_ref(),
                u.as_ref(),
                4.66,
            );
            let what = format!("case {ci} trial {trial}");
            assert_near(&format!("{what}: Q_UB"), &row.value, &tape.value, 1e-12);
            assert_near(&format!("{what}: h"), &row.grad, &tape.grad, 1e-12);
            assert_near(&format!("{what}: H"), &row.hessian, &tape.hessian, 1e-12);
        }
    }
}

#[test]
fn row_path_matches_the_tape_path_in_f32() {
    // f32 sums in another order: agreement to 1e-5 of the largest entry (f32 ε ≈ 1.2e-7,
    // sums of ≤ 256 terms per layer, three layers).
    for (ci, (obs_dim, d, sizes, acts)) in cases().into_iter().enumerate() {
        let q1: Mlp<f32> = mlp(&sizes, &acts, 300 + ci as u64);
        let q2: Mlp<f32> = mlp(&sizes, &acts, 400 + ci as u64);
        for trial in 0..8u64 {
            let s = 2000 * ci as u64 + trial;
            let obs = random_mat(s, 1, obs_dim, -2.0, 2.0);
            let u = random_mat(s + 700, 1, d, -2.0, 2.0);
            let row = eval(
                &mut QubEvaluator::new(),
                &q1,
                &q2,
                obs.as_ref(),
                u.as_ref(),
                4.66,
            );
            let tape = eval(
                &mut QubEvaluator::tape_only(),
                &q1,
                &q2,
                obs.as_ref(),
                u.as_ref(),
                4.66,
            );
            let what = format!("case {ci} trial {trial}");
            assert_near(&format!("{what}: Q_UB"), &row.value, &tape.value, 1e-5);
            assert_near(&format!("{what}: h"), &row.grad, &tape.grad, 1e-5);
            assert_near(&format!("{what}: H"), &row.hessian, &tape.hessian, 1e-5);
        }
    }
}

#[test]
fn row_path_gradient_matches_finite_differences_and_hessian_is_diag_g_tanh2() {
    // h against central differences of Q_UB (step 1e-6, |·| ≤ 1e-7 + 1e-6·|fd|, away from
    // ReLU kinks with probability ~1). H: off-diagonals exactly 0, H_ii = h_i·t''_i/t'_i with
    // t' = 1 − tanh²u, t'' = −2 tanh u (1 − tanh²u), i.e. H_ii = −2 tanh(u_i)·h_i (DESIGN.md:
    // H = diag(g ⊙ tanh''(u)) with g = h/t'), to 1e-12 relative.
    let step = 1e-6;
    for (ci, (obs_dim, d, sizes, acts)) in cases().into_iter().enumerate() {
        let q1: Mlp<f64> = mlp(&sizes, &acts, 500 + ci as u64);
        let q2: Mlp<f64> = mlp(&sizes, &acts, 600 + ci as u64);
        let obs = random_mat(700 + ci as u64, 1, obs_dim, -1.0, 1.0);
        let u = random_mat(800 + ci as u64, 1, d, -1.5, 1.5);
        let mut ev = QubEvaluator::new();
        let out = eval(&mut ev, &q1, &q2, obs.as_ref(), u.as_ref(), 0.8);
        let fd: Vec<f64> = (0..d)
            .map(|i| {
                let (mut up, mut um) = (u.clone(), u.clone());
                up[(0, i)] += step;
                um[(0, i)] -= step;
                let a = eval(&mut ev, &q1, &q2, obs.as_ref(), up.as_ref(), 0.8).value[0];
                let b = eval(&mut ev, &q1, &q2, obs.as_ref(), um.as_ref(), 0.8).value[0];
                (a - b) / (2.0 * step)
            })
            .collect();
        assert_close(&format!("case {ci}: h vs FD"), &out.grad, &fd, 1e-7, 1e-6);
        let hm = out.hessian_of(0);
        for i in 0..d {
            for j in 0..d {
                if i == j {
                    let want = -2.0 * u[(0, i)].tanh() * out.grad[i];
                    let got = hm[(i, i)];
                    assert!(
                        (got - want).abs() <= 1e-12 * want.abs() + 1e-300,
                        "case {ci}: H[{i}][{i}] = {got} vs {want}"
                    );
                } else {
                    assert_eq!(hm[(i, j)], 0.0, "case {ci}: H[{i}][{j}]");
                }
            }
        }
    }
}

#[test]
fn only_single_rows_of_piecewise_linear_critics_take_the_row_path() {
    let relu: Mlp<f64> = mlp(&[5, 8, 1], &relu_acts(2), 1);
    let tanh: Mlp<f64> = mlp(&[5, 8, 1], &[Activation::Tanh, Activation::Identity], 2);
    assert!(QubEvaluator::uses_row_path(&relu, &relu, 1));
    assert!(!QubEvaluator::uses_row_path(&relu, &relu, 0));
    assert!(!QubEvaluator::uses_row_path(&relu, &relu, 2));
    assert!(!QubEvaluator::uses_row_path(&relu, &tanh, 1));
}

/// Plain reference: `y_j = b_j + Σ_i W[i,j] x_i` in f64.
fn dot_ref(w: &[f32], x: &[f32], b: &[f32]) -> Vec<f64> {
    let n = x.len();
    (0..b.len())
        .map(|j| {
            b[j] as f64
                + (0..n)
                    .map(|i| w[j * n + i] as f64 * x[i] as f64)
                    .sum::<f64>()
        })
        .collect()
}

fn f32_vec(seed: u64, n: usize) -> Vec<f32> {
    uniform_vec(&mut rng(seed), n, -1.0, 1.0)
        .into_iter()
        .map(|v| v as f32)
        .collect()
}

#[test]
fn matvec_kernels_give_the_same_bits_on_every_instruction_set_and_match_f64() {
    // The AVX-512 / AVX2 / baseline builds of each kernel must agree bit for bit (fixed lane
    // structure, no fused multiply–add); against an f64 reference to 1e-5 of Σ|terms|. Widths
    // 64, 128, 256 take the register-resident fused kernel on AVX-512.
    let isa = matvec::detect();
    for (k, &(n, out)) in [
        (1, 1),
        (7, 3),
        (16, 16),
        (23, 256),
        (113, 9),
        (256, 256),
        (33, 12),
        (128, 20),
        (64, 9),
        (29, 7),
    ]
    .iter()
    .enumerate()
    {
        let s = 50 * k as u64;
        let (w, x, b) = (f32_vec(s, n * out), f32_vec(s + 1, n), f32_vec(s + 2, out));
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let mut y_fast = vec![0.0f32; out];
        let mut y_base = vec![0.0f32; out];
        matvec::dot_cols(isa, &w, &x, &b, &mut y_fast);
        matvec::dot_cols(Isa::Baseline, &w, &x, &b, &mut y_base);
        assert_eq!(
            bits(&y_fast),
            bits(&y_base),
            "dot_cols {n}×{out}: {isa:?} vs baseline"
        );
        // Signed zeros: x = ±0 and a bias of −0 give sums of zeros whose signs must agree too.
        let xz: Vec<f32> = (0..n)
            .map(|i| if i % 2 == 0 { -0.0 } else { 0.0 })
            .collect();
        let bz = vec![-0.0f32; out];
        let (mut zf, mut zb) = (vec![1.0f32; out], vec![1.0f32; out]);
        matvec::dot_cols(isa, &w, &xz, &bz, &mut zf);
        matvec::dot_cols(Isa::Baseline, &w, &xz, &bz, &mut zb);
        assert_eq!(
            bits(&zf),
            bits(&zb),
            "dot_cols {n}×{out} at ±0: {isa:?} vs baseline"
        );
        let want = dot_ref(&w, &x, &b);
        for j in 0..out {
            let scale: f64 = (0..n)
                .map(|i| (w[j * n + i] * x[i]).abs() as f64)
                .sum::<f64>()
                + b[j].abs() as f64;
            assert!(
                (y_fast[j] as f64 - want[j]).abs() <= 1e-5 * scale,
                "dot_cols {n}×{out} [{j}]"
            );
        }
        // Scaled column sums with some zero coefficients (skipped), all rows and a row range.
        let mut ybar = f32_vec(s + 3, out);
        for j in (0..out).step_by(3) {
            ybar[j] = 0.0;
        }
        let mut active = Vec::new();
        let mut xb = vec![0.0f32; n];
        matvec::axpy_cols(Isa::Baseline, &w, &ybar, 0, &mut xb, &mut active);
        for i in 0..n {
            let want: f64 = (0..out).map(|j| w[j * n + i] as f64 * ybar[j] as f64).sum();
            let scale: f64 = (0..out)
                .map(|j| (w[j * n + i] * ybar[j]).abs() as f64)
                .sum();
            assert!(
                (xb[i] as f64 - want).abs() <= 1e-5 * scale + 1e-30,
                "axpy_cols [{i}]"
            );
        }
        let lo = n / 2;
        let mut part = vec![0.0f32; n - lo];
        matvec::axpy_cols(Isa::Baseline, &w, &ybar, lo, &mut part, &mut active);
        assert_eq!(&part[..], &xb[lo..], "axpy_cols row range");
        // The detected instruction set gives the same bits, for all rows and for short row
        // ranges (≤ 16 rows: the action rows of a first layer).
        let mut fast = vec![0.0f32; n];
        matvec::axpy_cols(isa, &w, &ybar, 0, &mut fast, &mut active);
        assert_eq!(
            bits(&fast),
            bits(&xb),
            "axpy_cols {n}×{out}: {isa:?} vs baseline"
        );
        for (lo, len) in [(0, n.min(16)), (n / 3, (n - n / 3).min(7)), (n - 1, 1)] {
            let mut fast = vec![0.0f32; len];
            matvec::axpy_cols(isa, &w, &ybar, lo, &mut fast, &mut active);
            assert_eq!(
                bits(&fast),
                bits(&xb[lo..lo + len]),
                "axpy_cols rows {lo}..{}: {isa:?}",
                lo + len
            );
        }
        // The fused forward + reverse is the same bits as the two kernels separately.
        for relu in [false, true] {
            let mut z = vec![0.0f32; out];
            let mut xbar = vec![1.0f32; n];
            for (path, isa) in [("detected", isa), ("baseline", Isa::Baseline)] {
                matvec::dot_axpy_cols(isa, &w, &x, &b, relu, &ybar, &mut z, &mut xbar);
                assert_eq!(z, y_base, "dot_axpy_cols ({path}) values");
                let zb: Vec<f32> = (0..out)
                    .map(|j| if relu && z[j] <= 0.0 { 0.0 } else { ybar[j] })
                    .collect();
                let mut want = vec![0.0f32; n];
                matvec::axpy_cols(Isa::Baseline, &w, &zb, 0, &mut want, &mut active);
                assert_eq!(xbar, want, "dot_axpy_cols ({path}) adjoint, relu {relu}");
            }
        }
    }
}

/// The bits of every output of a B = 1 evaluation (f32 critics).
fn out_bits(o: &QubOutput) -> Vec<u64> {
    o.value
        .iter()
        .chain(&o.grad)
        .chain(&o.hessian)
        .map(|v| v.to_bits())
        .collect()
}

#[test]
fn partner_thread_gives_the_bits_of_the_one_thread_row_path() {
    // Critic 2 on the partner thread (from outside the pool), from four threads at once
    // (only one holds the partner, the others run both critics inline), from inside 1-, 2-
    // and 8-thread rayon pools, and with one evaluator reused: every output identical to the
    // bit to the one-thread path's.
    let cases = cases();
    let mut probs = Vec::new();
    for (ci, (obs_dim, d, sizes, acts)) in cases.iter().enumerate() {
        let q1: Mlp<f32> = mlp(sizes, acts, 500 + ci as u64);
        let q2: Mlp<f32> = mlp(sizes, acts, 600 + ci as u64);
        for trial in 0..3u64 {
            let s = 3000 * ci as u64 + trial;
            let obs = random_mat(s, 1, *obs_dim, -2.0, 2.0);
            let u = random_mat(s + 900, 1, *d, -2.0, 2.0);
            let want = out_bits(&eval(
                &mut QubEvaluator::one_thread(),
                &q1,
                &q2,
                obs.as_ref(),
                u.as_ref(),
                4.66,
            ));
            probs.push((q1.clone(), q2.clone(), obs, u, want));
        }
    }
    let check_all = |ev: &mut QubEvaluator<f32>, who: &str| {
        for (k, (q1, q2, obs, u, want)) in probs.iter().enumerate() {
            let got = out_bits(&eval(ev, q1, q2, obs.as_ref(), u.as_ref(), 4.66));
            assert_eq!(&got, want, "{who}: problem {k}");
        }
    };
    let mut ev = QubEvaluator::new();
    let before = oac2::nn::partner::partner_runs();
    // Until the partner has taken some critics (on a loaded machine the caller may reclaim
    // them all for a while), at least 20 rounds.
    for round in 0.. {
        check_all(&mut ev, "caller + partner");
        if round >= 20 && oac2::nn::partner::partner_runs() > before {
            break;
        }
        assert!(round < 100_000, "the partner thread never took a critic");
    }
    std::thread::scope(|s| {
        for t in 0..4 {
            let check_all = &check_all;
            s.spawn(move || {
                let mut ev = QubEvaluator::new();
                for _ in 0..20 {
                    check_all(&mut ev, &format!("thread {t} of 4"));
                }
            });
        }
    });
    for n in [1, 2, 8] {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap()
            .install(|| check_all(&mut QubEvaluator::new(), &format!("{n}-thread pool")));
    }
}
