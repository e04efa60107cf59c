//! The hand-written SAC passes (`nn::sac_kernel`, used by `Sac::update`) compute the same
//! losses and gradients as the tape's `nn::sac_loss` (itself checked against finite
//! differences in `tests/nn_derivatives.rs`), and give the same bits on any thread count.
#![allow(clippy::needless_range_loop)]

use faer::Mat;
use oac2::autodiff::Real;
use oac2::nn::sac_kernel::{KernelBatch, KernelNets, KernelParams, SacKernel};
use oac2::nn::sac_loss::SacLosses;
use oac2::nn::{Activation, Init, Mlp};
use oac2::rng::{self, Purpose};

struct Case<T> {
    policy: Mlp<T>,
    q: [Mlp<T>; 4],
    obs: Mat<T>,
    action: Mat<T>,
    next_obs: Mat<T>,
    noise: Mat<T>,
    next_noise: Mat<T>,
    reward: Vec<T>,
    terminated: Vec<bool>,
}

fn case<T: Real>(o: usize, d: usize, b: usize, hidden: usize, seed: u64) -> Case<T> {
    case_with(o, d, b, hidden, seed, Activation::Relu)
}

fn case_with<T: Real>(
    o: usize,
    d: usize,
    b: usize,
    hidden: usize,
    seed: u64,
    act: Activation,
) -> Case<T> {
    let mut g = rng::stream(seed, Purpose::Testing, 0);
    let mut net = |sizes: &[usize]| {
        Mlp::<T>::new(sizes, act, Activation::Identity, Init::TorchDefault, &mut g).unwrap()
    };
    let mut policy = net(&[o, hidden, hidden, 2 * d]);
    // Push two log σ outputs outside [−20, 2] so the clamp's zero gradient is exercised.
    {
        let mut p = policy.params_mut();
        let bias = p.last_mut().unwrap();
        bias[d] = T::from_f64(3.0);
        if d > 1 {
            bias[d + 1] = T::from_f64(-25.0);
        }
    }
    let q = [
        net(&[o + d, hidden, hidden, 1]),
        net(&[o + d, hidden, hidden, 1]),
        net(&[o + d, hidden, hidden, 1]),
        net(&[o + d, hidden, hidden, 1]),
    ];
    let mut g = rng::stream(seed, Purpose::Testing, 1);
    let mut mat = |r: usize, c: usize, normal: bool| {
        Mat::<T>::from_fn(r, c, |_, _| {
            T::from_f64(if normal {
                rng::standard_normal(&mut g)
            } else {
                rng::uniform(&mut g, -1.0, 1.0)
            })
        })
    };
    let (obs, action, next_obs) = (mat(b, o, false), mat(b, d, false), mat(b, o, false));
    let (noise, next_noise) = (mat(b, d, true), mat(b, d, true));
    let reward = (0..b)
        .map(|i| T::from_f64((i as f64 * 0.7).sin()))
        .collect();
    let terminated = (0..b).map(|i| i % 5 == 3).collect();
    Case {
        policy,
        q,
        obs,
        action,
        next_obs,
        noise,
        next_noise,
        reward,
        terminated,
    }
}

fn run<T: Real>(
    c: &Case<T>,
    k: &mut SacKernel<T>,
    terminated: &[bool],
    alpha: f64,
    beta: f64,
) -> Result<oac2::nn::sac_kernel::KernelLosses, oac2::nn::NnError> {
    k.compute(
        KernelNets {
            policy: &c.policy,
            q1: &c.q[0],
            q2: &c.q[1],
            q1_target: &c.q[2],
            q2_target: &c.q[3],
        },
        KernelBatch {
            obs: c.obs.as_ref(),
            action: c.action.as_ref(),
            reward: &c.reward,
            next_obs: c.next_obs.as_ref(),
            terminated,
            noise: c.noise.as_ref(),
            next_noise: c.next_noise.as_ref(),
        },
        KernelParams {
            gamma: 0.99,
            alpha,
            beta_lb: beta,
        },
    )
}

/// Everything the kernel computes, as f64: `[y, critic loss, critic grads, actor loss,
/// policy grads, log π]`.
fn kernel_out<T: Real>(c: &Case<T>, k: &mut SacKernel<T>, alpha: f64, beta: f64) -> Vec<Vec<f64>> {
    let l = run(c, k, &c.terminated, alpha, beta).unwrap();
    let f = |v: &[T]| v.iter().map(|x| x.to_f64()).collect::<Vec<_>>();
    let mut out = vec![f(k.target()), vec![l.critic]];
    out.extend(
        k.critic_grads(0)
            .iter()
            .chain(k.critic_grads(1))
            .map(|g| f(g)),
    );
    out.push(vec![l.actor]);
    out.extend(k.policy_grads().iter().map(|g| f(g)));
    out.push(f(k.log_prob()));
    out
}

/// The same quantities from the tape.
fn tape_out<T: Real>(c: &Case<T>, alpha: f64, beta: f64) -> Vec<Vec<f64>> {
    let f = |v: &[T]| v.iter().map(|x| x.to_f64()).collect::<Vec<_>>();
    let mut l = SacLosses::new();
    let y = l
        .soft_q_target(
            &c.policy,
            &c.q[2],
            &c.q[3],
            c.next_obs.as_ref(),
            c.next_noise.as_ref(),
            &c.reward,
            &c.terminated,
            0.99,
            alpha,
        )
        .unwrap();
    let mut out = vec![f(&y)];
    let cg = l
        .critic(&c.q[0], &c.q[1], c.obs.as_ref(), c.action.as_ref(), &y)
        .unwrap();
    out.push(vec![cg.loss]);
    out.extend(cg.q1.iter().chain(cg.q2).map(|g| f(g)));
    let ag = l
        .actor(
            &c.policy,
            &c.q[0],
            &c.q[1],
            c.obs.as_ref(),
            c.noise.as_ref(),
            alpha,
            beta,
        )
        .unwrap();
    out.push(vec![ag.loss]);
    out.extend(ag.policy.iter().map(|g| f(g)));
    out.push(f(ag.log_prob));
    out
}

/// Every entry agrees within `tol` relative to the largest magnitude of its tensor.
fn assert_close(a: &[Vec<f64>], b: &[Vec<f64>], tol: f64, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: tensor count");
    for (t, (x, y)) in a.iter().zip(b).enumerate() {
        assert_eq!(x.len(), y.len(), "{what}: tensor {t} length");
        let scale = y.iter().fold(1e-3f64, |m, v| m.max(v.abs()));
        for i in 0..x.len() {
            assert!(
                (x[i] - y[i]).abs() <= tol * scale,
                "{what}: tensor {t} entry {i}: kernel {} vs tape {} (scale {scale})",
                x[i],
                y[i]
            );
        }
    }
}

#[test]
fn kernel_matches_the_tape_losses_and_gradients_in_f64() {
    // Odd batch sizes (not a multiple of the tape's 64-row blocks nor of 8), both halves of
    // the actor pass, β_LB = −1 (min-double-Q: one critic per row), 0 and 0.7 (both critics).
    for (b, beta) in [(37, -1.0), (150, -1.0), (150, 0.0), (70, 0.7), (1, -1.0)] {
        let c = case::<f64>(5, 3, b, 16, b as u64);
        let mut k = SacKernel::new();
        let got = kernel_out(&c, &mut k, 0.3, beta);
        let want = tape_out(&c, 0.3, beta);
        assert_close(&got, &want, 1e-11, &format!("B={b} β={beta}"));
        // Buffers are reused: a second call gives the same values.
        assert_eq!(kernel_out(&c, &mut k, 0.3, beta), got);
    }
}

#[test]
fn kernel_matches_the_tape_with_other_hidden_activations() {
    // ReLU layers are activated in place; the others keep z for their derivative, and the
    // identity adds the bias in place: each path against the tape.
    for act in [
        Activation::Tanh,
        Activation::Elu,
        Activation::Silu,
        Activation::Identity,
    ] {
        let c = case_with::<f64>(5, 3, 70, 16, 3, act);
        let got = kernel_out(&c, &mut SacKernel::new(), 0.3, 0.7);
        let want = tape_out(&c, 0.3, 0.7);
        assert_close(&got, &want, 1e-11, &format!("{act:?}"));
    }
}

#[test]
fn kernel_matches_the_tape_at_halfcheetah_size_in_f32() {
    let c = case::<f32>(17, 6, 256, 256, 9);
    let got = kernel_out(&c, &mut SacKernel::new(), 0.2, -1.0);
    let want = tape_out(&c, 0.2, -1.0);
    // f32 sums over 256 rows and 256 hidden units in different orders.
    assert_close(&got, &want, 2e-4, "HalfCheetah f32");
}

#[test]
fn kernel_is_bit_identical_on_1_2_and_8_threads() {
    let c = case::<f32>(11, 3, 256, 64, 4);
    let runs: Vec<Vec<Vec<u64>>> = [1, 2, 8]
        .iter()
        .map(|&n| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .unwrap()
                .install(|| {
                    kernel_out(&c, &mut SacKernel::new(), 0.2, -1.0)
                        .iter()
                        .map(|t| t.iter().map(|v| v.to_bits()).collect())
                        .collect()
                })
        })
        .collect();
    assert_eq!(runs[0], runs[1], "1 vs 2 threads");
    assert_eq!(runs[0], runs[2], "1 vs 8 threads");
}

#[test]
fn kernel_rejects_bad_shapes_and_non_finite_input() {
    let mut c = case::<f64>(4, 2, 8, 8, 1);
    let mut k = SacKernel::new();
    let r = run(&c, &mut k, &[false; 7], 0.2, -1.0);
    assert!(
        matches!(
            r,
            Err(oac2::nn::NnError::Shape {
                what: "length of terminated",
                expected: 8,
                got: 7
            })
        ),
        "{r:?}"
    );
    c.reward[3] = f64::NAN;
    let r = run(&c, &mut k, &c.terminated, 0.2, -1.0);
    assert!(
        matches!(
            r,
            Err(oac2::nn::NnError::NonFinite {
                what: "reward",
                index: 3,
                ..
            })
        ),
        "{r:?}"
    );
}

#[test]
fn sac_update_agrees_with_the_tape_update() {
    use oac2::agent::replay::Batch;
    use oac2::agent::sac::{Sac, SacConfig};
    let (o, d, b) = (7, 3, 96);
    let config = SacConfig {
        batch_size: b,
        hidden: vec![32, 32],
        ..SacConfig::default()
    };
    let lr = config.lr;
    let mut fast = Sac::new(o, d, config, 3).unwrap();
    let mut tape = fast.clone();
    let mut g = rng::stream(5, Purpose::Testing, 0);
    let mut v = |n: usize| -> Vec<f32> {
        (0..n)
            .map(|_| rng::uniform(&mut g, -1.0, 1.0) as f32)
            .collect()
    };
    let batch = Batch {
        obs: v(b * o),
        action: v(b * d),
        reward: v(b),
        next_obs: v(b * o),
        terminated: (0..b).map(|i| if i % 7 == 0 { 1.0 } else { 0.0 }).collect(),
    };
    let s1 = fast
        .update(&batch, &mut rng::stream(1, Purpose::UpdateNoise, 0))
        .unwrap();
    let s2 = tape
        .update_tape(&batch, &mut rng::stream(1, Purpose::UpdateNoise, 0))
        .unwrap();
    for (what, x, y) in [
        ("critic loss", s1.critic_loss, s2.critic_loss),
        ("actor loss", s1.actor_loss, s2.actor_loss),
        ("alpha loss", s1.alpha_loss, s2.alpha_loss),
        ("alpha", s1.alpha, s2.alpha),
    ] {
        assert!(
            (x - y).abs() <= 1e-5 * y.abs().max(1.0),
            "{what}: {x} vs {y}"
        );
    }
    // Adam's first step moves every parameter by about ±lr: the two paths' parameters differ
    // by less than 2·lr (a sign flip of a gradient that is zero up to rounding) and mostly by
    // rounding only.
    let (mut worst, mut n_far, mut n) = (0.0f64, 0usize, 0usize);
    for ((name, _, x), (_, _, y)) in fast.named_params().iter().zip(tape.named_params()) {
        for (&x, &y) in x.iter().zip(y) {
            let e = (x as f64 - y as f64).abs();
            assert!(e <= 2.0 * lr + 1e-6, "{name}: {x} vs {y}");
            worst = worst.max(e);
            n_far += usize::from(e > 1e-3 * lr + 1e-6);
            n += 1;
        }
    }
    assert!(
        n_far * 100 <= n,
        "{n_far} of {n} parameters differ beyond rounding (worst {worst})"
    );
}
