//! Whole networks: MLP gradients per activation, critic Hessians (closed form for ReLU, finite
//! differences for smooth critics), and the SAC losses' gradients, all in f64 against central
//! finite differences. Tolerances are stated next to each check.
#![allow(clippy::needless_range_loop)]

mod common;
use common::*;
use faer::{Mat, MatRef};
use oac2::autodiff::Tape;
use oac2::nn::sac_loss::{self, SacLosses};
use oac2::nn::{Activation, Init, Mlp, QubEvaluator, QubOutput};

const H: f64 = 1e-5;

fn mlp(sizes: &[usize], act: Activation, seed: u64) -> Mlp<f64> {
    let mut g = rng(seed);
    Mlp::new(sizes, act, Activation::Identity, Init::TorchDefault, &mut g).unwrap()
}

fn random_mat(seed: u64, r: usize, c: usize, lo: f64, hi: f64) -> Mat<f64> {
    let mut g = rng(seed);
    let v = uniform_vec(&mut g, r * c, lo, hi);
    Mat::from_fn(r, c, |i, j| v[j * r + i])
}

/// `sum(w ⊙ mlp(x))` for a fixed weighting `w`.
fn weighted_output(net: &Mlp<f64>, x: MatRef<'_, f64>, w: &[f64]) -> f64 {
    let y = net.forward(x);
    let mut s = 0.0;
    for j in 0..y.ncols() {
        for i in 0..y.nrows() {
            s += w[j * y.nrows() + i] * y[(i, j)];
        }
    }
    s
}

const ACTS: [Activation; 5] = [
    Activation::Relu,
    Activation::Tanh,
    Activation::Elu,
    Activation::Silu,
    Activation::Softplus,
];

#[test]
fn mlp_gradients_match_finite_differences_for_every_activation() {
    // Tolerance: |g − fd| ≤ 1e-7 + 1e-6·|fd| (step 1e-5).
    for (ai, &act) in ACTS.iter().enumerate() {
        let net = mlp(&[4, 7, 5, 2], act, 10 + ai as u64);
        let x = random_mat(20 + ai as u64, 6, 4, -1.5, 1.5);
        let w = uniform_vec(&mut rng(30 + ai as u64), 6 * 2, -1.0, 1.0);
        let mut tape = Tape::new();
        let xv = tape.input(x.as_ref(), true);
        let vars = net.on_tape(&mut tape, xv, true);
        let wv = tape.input_slice(6, 2, &w, false);
        let p = tape.mul(vars.out, wv);
        let y = tape.sum(p);
        tape.backward(y).unwrap();
        // Parameters.
        for (pi, pv) in vars.params.iter().enumerate() {
            let got = tape.grad(*pv).unwrap().to_vec();
            let want: Vec<f64> = (0..got.len())
                .map(|e| {
                    let mut a = net.clone();
                    a.params_mut()[pi][e] += H;
                    let mut b = net.clone();
                    b.params_mut()[pi][e] -= H;
                    (weighted_output(&a, x.as_ref(), &w) - weighted_output(&b, x.as_ref(), &w))
                        / (2.0 * H)
                })
                .collect();
            assert_close(&format!("{act:?}: param {pi}"), &got, &want, 1e-7, 1e-6);
        }
        // Input.
        let got = tape.grad(xv).unwrap().to_vec();
        let want: Vec<f64> = (0..24)
            .map(|e| {
                let (i, j) = (e % 6, e / 6);
                let mut a = x.clone();
                a[(i, j)] += H;
                let mut b = x.clone();
                b[(i, j)] -= H;
                (weighted_output(&net, a.as_ref(), &w) - weighted_output(&net, b.as_ref(), &w))
                    / (2.0 * H)
            })
            .collect();
        assert_close(&format!("{act:?}: input"), &got, &want, 1e-7, 1e-6);
    }
}

fn qub(
    q1: &Mlp<f64>,
    q2: &Mlp<f64>,
    obs: MatRef<'_, f64>,
    u: MatRef<'_, f64>,
    beta: f64,
) -> QubOutput {
    let mut ev = QubEvaluator::new();
    let mut out = QubOutput::default();
    ev.evaluate(q1, q2, obs, u, beta, true, &mut out).unwrap();
    out
}

/// Checks `h` against central differences of `Q_UB` and `H` against central differences of
/// `h` (|·| ≤ 1e-6 + 1e-5·|fd| for H: second differences of a gradient through two networks;
/// step `H`), and `H` symmetric (|H_ij − H_ji| ≤ 1e-12·(1 + |H_ij|)). Returns the largest
/// off-diagonal |H_ij|.
fn assert_qub_matches_fd(
    label: &str,
    q1: &Mlp<f64>,
    q2: &Mlp<f64>,
    obs: MatRef<'_, f64>,
    u: &Mat<f64>,
    beta: f64,
) -> f64 {
    let (b, d) = (u.nrows(), u.ncols());
    let out = qub(q1, q2, obs, u.as_ref(), beta);
    let mut max_off: f64 = 0.0;
    for j in 0..d {
        let mut up = u.clone();
        let mut um = u.clone();
        for r in 0..b {
            up[(r, j)] += H;
            um[(r, j)] -= H;
        }
        let op = qub(q1, q2, obs, up.as_ref(), beta);
        let om = qub(q1, q2, obs, um.as_ref(), beta);
        for r in 0..b {
            let fd_h = (op.value[r] - om.value[r]) / (2.0 * H);
            assert_close(
                &format!("{label}: h[{r}][{j}]"),
                &[out.grad_row(r)[j]],
                &[fd_h],
                1e-7,
                1e-6,
            );
            for i in 0..d {
                let fd = (op.grad_row(r)[i] - om.grad_row(r)[i]) / (2.0 * H);
                let got = out.hessian_of(r)[(i, j)];
                assert_close(
                    &format!("{label}: H[{r}][{i}][{j}]"),
                    &[got],
                    &[fd],
                    1e-6,
                    1e-5,
                );
                let sym = out.hessian_of(r)[(j, i)];
                assert!(
                    (got - sym).abs() <= 1e-12 * (1.0 + got.abs()),
                    "{label}: symmetry"
                );
                if i != j {
                    max_off = max_off.max(got.abs());
                }
            }
        }
    }
    max_off
}

#[test]
fn critic_hessians_match_finite_differences_and_are_symmetric() {
    let (obs_dim, d, b) = (3, 3, 5);
    for (ai, &act) in ACTS.iter().enumerate() {
        let q1 = mlp(&[obs_dim + d, 8, 6, 1], act, 40 + ai as u64);
        let q2 = mlp(&[obs_dim + d, 8, 6, 1], act, 50 + ai as u64);
        let obs = random_mat(60 + ai as u64, b, obs_dim, -1.0, 1.0);
        let u = random_mat(70 + ai as u64, b, d, -1.5, 1.5);
        let max_off = assert_qub_matches_fd(&format!("{act:?}"), &q1, &q2, obs.as_ref(), &u, 0.7);
        if act == Activation::Relu {
            assert_eq!(max_off, 0.0, "ReLU critics: H is diagonal");
        } else {
            assert!(
                max_off > 1e-4,
                "{act:?}: smooth critics have off-diagonal curvature ({max_off})"
            );
        }
    }
}

#[test]
fn a_relu_critic_paired_with_a_smooth_one_matches_finite_differences() {
    // One critic's Hessians are stored as diagonals, the other's in full: the combine reads
    // both layouts. Either order, and a batch of more than one row block.
    let (obs_dim, d, b) = (3, 3, 70);
    let relu = mlp(&[obs_dim + d, 8, 6, 1], Activation::Relu, 110);
    let smooth = mlp(&[obs_dim + d, 8, 6, 1], Activation::Tanh, 111);
    let obs = random_mat(112, b, obs_dim, -1.0, 1.0);
    let u = random_mat(113, b, d, -1.5, 1.5);
    for (label, q1, q2) in [
        ("relu, tanh", &relu, &smooth),
        ("tanh, relu", &smooth, &relu),
    ] {
        let max_off = assert_qub_matches_fd(label, q1, q2, obs.as_ref(), &u, 0.7);
        assert!(
            max_off > 1e-4,
            "{label}: off-diagonal curvature ({max_off})"
        );
    }
}

#[test]
fn relu_critic_hessian_is_exactly_diag_of_g_times_tanh_second_derivative() {
    // DESIGN.md: for ReLU critics H = diag(g ⊙ tanh''(u)), g = ∂Q_UB/∂a at a = tanh u,
    // tanh''(x) = −2 tanh x (1 − tanh² x), g computed on a separate tape.
    let (obs_dim, d, b) = (4, 3, 70);
    let q1 = mlp(&[obs_dim + d, 16, 16, 1], Activation::Relu, 80);
    let q2 = mlp(&[obs_dim + d, 16, 16, 1], Activation::Relu, 81);
    let obs = random_mat(82, b, obs_dim, -1.0, 1.0);
    let u = random_mat(83, b, d, -2.0, 2.0);
    let beta = 4.66;
    let out = qub(&q1, &q2, obs.as_ref(), u.as_ref(), beta);
    // g: gradient w.r.t. the squashed action, on a separate tape, rows in blocks of 64 as the
    // evaluator does.
    for start in (0..b).step_by(64) {
        let rows = 64.min(b - start);
        let a = Mat::from_fn(rows, d, |i, j| u[(start + i, j)].tanh());
        let mut t = Tape::new();
        let s = t.input(obs.as_ref().subrows(start, rows), false);
        let av = t.input(a.as_ref(), true);
        let x = t.concat_cols(s, av);
        let o1 = q1.on_tape(&mut t, x, false).out;
        let o2 = q2.on_tape(&mut t, x, false).out;
        let y = sac_loss::q_bound(&mut t, o1, o2, beta);
        t.backward(y).unwrap();
        let g = t.grad(av).unwrap();
        for r in 0..rows {
            let hm = out.hessian_of(start + r);
            for i in 0..d {
                for j in 0..d {
                    let want = if i == j {
                        let th = u[(start + r, i)].tanh();
                        let tpp = -2.0 * th * (1.0 - th * th);
                        tpp * 1.0 * g[i * rows + r]
                    } else {
                        0.0
                    };
                    // Off-diagonals exactly zero; diagonal equal up to the rounding of
                    // combining the two critics in f64, ½(1 ± β)-weighted (β = 4.66 amplifies
                    // cancellation): ≤ 1e-12 relative.
                    if i == j {
                        let err = (hm[(i, j)] - want).abs();
                        assert!(
                            err <= 1e-12 * want.abs() + 1e-300,
                            "row {}, H[{i}][{i}]: {} vs {want}",
                            start + r,
                            hm[(i, j)]
                        );
                    } else {
                        assert_eq!(hm[(i, j)], 0.0, "row {}, H[{i}][{j}]", start + r);
                    }
                }
            }
        }
    }
}

#[test]
fn qub_on_empty_and_single_batches() {
    let q1 = mlp(&[5, 4, 1], Activation::Tanh, 90);
    let q2 = mlp(&[5, 4, 1], Activation::Tanh, 91);
    let out = qub(
        &q1,
        &q2,
        Mat::<f64>::zeros(0, 3).as_ref(),
        Mat::<f64>::zeros(0, 2).as_ref(),
        1.0,
    );
    assert_eq!(
        (out.value.len(), out.grad.len(), out.hessian.len()),
        (0, 0, 0)
    );
    let obs = random_mat(92, 1, 3, -1.0, 1.0);
    let u = random_mat(93, 1, 2, -1.0, 1.0);
    let one = qub(&q1, &q2, obs.as_ref(), u.as_ref(), 1.0);
    // Q_UB value against the networks' plain forward.
    let x = Mat::from_fn(1, 5, |_, j| {
        if j < 3 {
            obs[(0, j)]
        } else {
            u[(0, j - 3)].tanh()
        }
    });
    let (a, b) = (
        q1.forward(x.as_ref())[(0, 0)],
        q2.forward(x.as_ref())[(0, 0)],
    );
    let want = 0.5 * (a + b) + 0.5 * (a - b).abs();
    assert!(
        (one.value[0] - want).abs() < 1e-14,
        "{} vs {want}",
        one.value[0]
    );
}

// ------------------------------------------------------------------ SAC losses

struct Setup {
    policy: Mlp<f64>,
    q1: Mlp<f64>,
    q2: Mlp<f64>,
    obs: Mat<f64>,
    act: Mat<f64>,
    noise: Mat<f64>,
    target: Vec<f64>,
}

fn setup(b: usize) -> Setup {
    let (obs_dim, d) = (3, 2);
    let mut g = rng(100);
    let noise = normal_vec(&mut g, b * d);
    Setup {
        policy: mlp(&[obs_dim, 6, 2 * d], Activation::Relu, 101),
        q1: mlp(&[obs_dim + d, 6, 5, 1], Activation::Relu, 102),
        q2: mlp(&[obs_dim + d, 6, 5, 1], Activation::Relu, 103),
        obs: random_mat(104, b, obs_dim, -1.0, 1.0),
        act: random_mat(105, b, d, -0.9, 0.9),
        noise: Mat::from_fn(b, d, |i, j| noise[j * b + i]),
        target: uniform_vec(&mut g, b, -2.0, 2.0),
    }
}

/// FD of `loss(net)` with respect to every parameter of the network `which` selects.
fn fd_params(
    base: &Setup,
    which: fn(&mut Setup) -> &mut Mlp<f64>,
    loss: &dyn Fn(&Setup) -> f64,
) -> Vec<Vec<f64>> {
    let mut probe = Setup {
        policy: base.policy.clone(),
        q1: base.q1.clone(),
        q2: base.q2.clone(),
        obs: base.obs.clone(),
        act: base.act.clone(),
        noise: base.noise.clone(),
        target: base.target.clone(),
    };
    let lens = which(&mut probe).param_lens();
    lens.iter()
        .enumerate()
        .map(|(pi, &n)| {
            (0..n)
                .map(|e| {
                    let orig = which(&mut probe).params()[pi][e];
                    which(&mut probe).params_mut()[pi][e] = orig + H;
                    let lp = loss(&probe);
                    which(&mut probe).params_mut()[pi][e] = orig - H;
                    let lm = loss(&probe);
                    which(&mut probe).params_mut()[pi][e] = orig;
                    (lp - lm) / (2.0 * H)
                })
                .collect()
        })
        .collect()
}

#[test]
fn critic_loss_gradients_match_finite_differences() {
    // 70 rows = two blocks of the parallel driver. |g − fd| ≤ 1e-7 + 1e-6·|fd|.
    let s = setup(70);
    let loss = |s: &Setup| {
        SacLosses::new()
            .critic(&s.q1, &s.q2, s.obs.as_ref(), s.act.as_ref(), &s.target)
            .unwrap()
            .loss
    };
    let mut l = SacLosses::new();
    let got = l
        .critic(&s.q1, &s.q2, s.obs.as_ref(), s.act.as_ref(), &s.target)
        .unwrap();
    // The loss value itself, from the plain forward.
    let x = Mat::from_fn(70, 5, |i, j| {
        if j < 3 {
            s.obs[(i, j)]
        } else {
            s.act[(i, j - 3)]
        }
    });
    let (y1, y2) = (s.q1.forward(x.as_ref()), s.q2.forward(x.as_ref()));
    let want: f64 = (0..70)
        .map(|i| (y1[(i, 0)] - s.target[i]).powi(2) + (y2[(i, 0)] - s.target[i]).powi(2))
        .sum::<f64>()
        / 70.0;
    assert!(
        (got.loss - want).abs() < 1e-12 * (1.0 + want),
        "J_Q {} vs {want}",
        got.loss
    );
    let fd1 = fd_params(&s, |s| &mut s.q1, &loss);
    let fd2 = fd_params(&s, |s| &mut s.q2, &loss);
    for (pi, (g, f)) in got.q1.iter().zip(&fd1).enumerate() {
        assert_close(&format!("critic 1 param {pi}"), g, f, 1e-7, 1e-6);
    }
    for (pi, (g, f)) in got.q2.iter().zip(&fd2).enumerate() {
        assert_close(&format!("critic 2 param {pi}"), g, f, 1e-7, 1e-6);
    }
}

/// `log π(a|s)` written out directly: Gaussian density of `u` minus `log(1 − tanh² u)`.
fn naive_log_prob(mean: f64, log_std: f64, eps: f64) -> (f64, f64) {
    let ls = log_std.clamp(-20.0, 2.0);
    let u = mean + ls.exp() * eps;
    let z = (u - mean) / ls.exp();
    let gauss = -0.5 * z * z - ls - 0.5 * (2.0 * std::f64::consts::PI).ln();
    (gauss - (1.0 - u.tanh().powi(2)).ln(), u)
}

#[test]
fn actor_loss_gradients_match_finite_differences() {
    let s = setup(70);
    let (alpha, beta_lb) = (0.2, -1.0);
    let loss = |s: &Setup| {
        SacLosses::new()
            .actor(
                &s.policy,
                &s.q1,
                &s.q2,
                s.obs.as_ref(),
                s.noise.as_ref(),
                alpha,
                beta_lb,
            )
            .unwrap()
            .loss
    };
    let mut l = SacLosses::new();
    let got = l
        .actor(
            &s.policy,
            &s.q1,
            &s.q2,
            s.obs.as_ref(),
            s.noise.as_ref(),
            alpha,
            beta_lb,
        )
        .unwrap();
    // log π and the loss against the naive formulas (β_LB = −1: min double Q).
    let out = s.policy.forward(s.obs.as_ref());
    let mut want_loss = 0.0;
    for i in 0..70 {
        let mut lp = 0.0;
        let mut a = [0.0; 2];
        for j in 0..2 {
            let (l, u) = naive_log_prob(out[(i, j)], out[(i, 2 + j)], s.noise[(i, j)]);
            lp += l;
            a[j] = u.tanh();
        }
        assert!(
            (got.log_prob[i] - lp).abs() < 1e-9 * (1.0 + lp.abs()),
            "log π row {i}"
        );
        let x = Mat::from_fn(1, 5, |_, j| if j < 3 { s.obs[(i, j)] } else { a[j - 3] });
        let qmin = s.q1.forward(x.as_ref())[(0, 0)].min(s.q2.forward(x.as_ref())[(0, 0)]);
        want_loss += (alpha * lp - qmin) / 70.0;
    }
    assert!(
        (got.loss - want_loss).abs() < 1e-9,
        "J_π {} vs {want_loss}",
        got.loss
    );
    let fd = fd_params(&s, |s| &mut s.policy, &loss);
    for (pi, (g, f)) in got.policy.iter().zip(&fd).enumerate() {
        assert_close(&format!("policy param {pi}"), g, f, 1e-7, 1e-6);
    }
}

#[test]
fn log_prob_is_stable_for_saturated_actions() {
    // u = ±30: 1 − tanh² u underflows in f64, the stable form stays finite and equals
    // 2(log 2 − |u| − log1p(e^{−2|u|})).
    let policy = Mlp::from_layers(
        vec![
            oac2::nn::Linear::<f64>::from_weights(1, 2, vec![0.0, 0.0], vec![30.0, -20.0]).unwrap(),
        ],
        vec![Activation::Identity],
    )
    .unwrap();
    let mut t = Tape::new();
    let s = t.input_slice(1, 1, &[0.5], false);
    let e = t.input_slice(1, 1, &[0.0], false);
    let ps = sac_loss::policy_sample(&mut t, &policy, s, e, false);
    let lp: f64 = t.value(ps.log_prob)[0];
    let want = 20.0
        - 0.5 * (2.0 * std::f64::consts::PI).ln()
        - 2.0 * (std::f64::consts::LN_2 - 30.0 - (-60.0f64).exp().ln_1p());
    assert!(lp.is_finite() && (lp - want).abs() < 1e-9, "{lp} vs {want}");
}

#[test]
fn alpha_loss_gradient_matches_finite_differences() {
    let lp = uniform_vec(&mut rng(110), 37, -5.0, 3.0);
    let te = -6.0;
    let la = 0.3;
    let (loss, g) = sac_loss::alpha_loss_and_grad(la, &lp, te).unwrap();
    let mean: f64 = lp.iter().sum::<f64>() / 37.0;
    assert!((loss + la * (mean + te)).abs() < 1e-12);
    let f = |x: f64| sac_loss::alpha_loss_and_grad(x, &lp, te).unwrap().0;
    let fd = (f(la + H) - f(la - H)) / (2.0 * H);
    assert_close("d J / d log α", &[g], &[fd], 1e-9, 1e-7);
}

#[test]
fn soft_target_matches_eq_3() {
    let s = setup(9);
    let (gamma, alpha) = (0.99, 0.3);
    let terminated: Vec<bool> = (0..9).map(|i| i % 3 == 0).collect();
    let reward = uniform_vec(&mut rng(120), 9, -1.0, 1.0);
    let y = SacLosses::new()
        .soft_q_target(
            &s.policy,
            &s.q1,
            &s.q2,
            s.obs.as_ref(),
            s.noise.as_ref(),
            &reward,
            &terminated,
            gamma,
            alpha,
        )
        .unwrap();
    let out = s.policy.forward(s.obs.as_ref());
    for i in 0..9 {
        let mut lp = 0.0;
        let mut a = [0.0; 2];
        for j in 0..2 {
            let (l, u) = naive_log_prob(out[(i, j)], out[(i, 2 + j)], s.noise[(i, j)]);
            lp += l;
            a[j] = u.tanh();
        }
        let x = Mat::from_fn(1, 5, |_, j| if j < 3 { s.obs[(i, j)] } else { a[j - 3] });
        let qmin = s.q1.forward(x.as_ref())[(0, 0)].min(s.q2.forward(x.as_ref())[(0, 0)]);
        let cont = if terminated[i] { 0.0 } else { 1.0 };
        let want = reward[i] + gamma * cont * (qmin - alpha * lp);
        assert!(
            (y[i] - want).abs() < 1e-9 * (1.0 + want.abs()),
            "y[{i}] {} vs {want}",
            y[i]
        );
    }
}

#[test]
fn policy_mean_std_splits_and_clamps_the_output() {
    // Output [mean ‖ log σ] = [0.3, −25, 5·x]: log σ clamps to −20 and to 2.
    let policy = Mlp::from_layers(
        vec![
            oac2::nn::Linear::<f64>::from_weights(
                1,
                4,
                vec![0.0, 0.0, 0.0, 5.0],
                vec![0.3, -0.1, -25.0, 0.0],
            )
            .unwrap(),
        ],
        vec![Activation::Identity],
    )
    .unwrap();
    let obs = Mat::from_fn(2, 1, |i, _| [0.1, 1.0][i]);
    let (mean, std) = sac_loss::policy_mean_std(&policy, obs.as_ref()).unwrap();
    assert_eq!(mean.shape(), (2, 2));
    assert_eq!(mean[(1, 0)], 0.3);
    assert_eq!(std[(0, 0)], (-20.0f64).exp());
    assert!((std[(0, 1)] - 0.5f64.exp()).abs() < 1e-15);
    assert_eq!(std[(1, 1)], 2.0f64.exp());
}
