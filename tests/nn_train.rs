//! Adam against hand-written formulas, thread-count determinism, serde, init and input errors.
#![allow(clippy::needless_range_loop)]

mod common;
use common::*;
use faer::Mat;
use oac2::nn::sac_loss::SacLosses;
use oac2::nn::{Activation, Adam, AdamConfig, Init, Mlp, NnError, QubEvaluator, QubOutput};

#[test]
fn adam_three_steps_match_the_hand_computed_sequence() {
    // Reference: Kingma & Ba, Algorithm 1, written out with PyTorch's defaults
    // (β₁ = 0.9, β₂ = 0.999, ε = 1e-8 added to √v̂), lr = 0.01, two parameters.
    let cfg = AdamConfig {
        lr: 0.01,
        beta1: 0.9,
        beta2: 0.999,
        eps: 1e-8,
    };
    let grads = [[0.5, -2.0], [0.1, 1.0], [-0.3, 0.25]];
    let mut theta = [1.0f64, -0.5];
    // By hand, step by step.
    let mut m = [0.0f64; 2];
    let mut v = [0.0f64; 2];
    let mut expected = Vec::new();
    let mut p = theta;
    for (t, g) in grads.iter().enumerate() {
        let t = (t + 1) as i32;
        for i in 0..2 {
            m[i] = 0.9 * m[i] + 0.1 * g[i];
            v[i] = 0.999 * v[i] + 0.001 * g[i] * g[i];
            let m_hat = m[i] / (1.0 - 0.9f64.powi(t));
            let v_hat = v[i] / (1.0 - 0.999f64.powi(t));
            p[i] -= 0.01 * m_hat / (v_hat.sqrt() + 1e-8);
        }
        expected.push(p);
    }
    // Step 1 is lr·sign(g) up to ε: θ = (1 − 0.01, −0.5 + 0.01).
    assert!((expected[0][0] - 0.99).abs() < 1e-9 && (expected[0][1] + 0.49).abs() < 1e-9);
    let mut adam = Adam::<f64>::new(cfg, &[2]);
    for (t, g) in grads.iter().enumerate() {
        adam.step(&mut [&mut theta[..]], &[&g[..]]).unwrap();
        for i in 0..2 {
            assert!(
                (theta[i] - expected[t][i]).abs() < 1e-7,
                "step {}, θ[{i}] = {} vs {}",
                t + 1,
                theta[i],
                expected[t][i]
            );
        }
    }
    assert_eq!(adam.steps(), 3);
}

#[test]
fn adam_rejects_mismatched_or_non_finite_gradients() {
    let mut adam = Adam::<f32>::new(AdamConfig::default(), &[3]);
    let mut p = [0.0f32; 3];
    assert!(matches!(
        adam.step(&mut [&mut p[..]], &[&[1.0f32, 2.0][..]]),
        Err(NnError::Shape { .. })
    ));
    assert!(matches!(
        adam.step(&mut [&mut p[..]], &[&[1.0f32, f32::NAN, 0.0][..]]),
        Err(NnError::NonFinite { index: 1, .. })
    ));
    assert_eq!(adam.steps(), 0);
    assert_eq!(p, [0.0; 3]);
    // A long gradient (vectorised check) with an infinity inside a full chunk.
    let mut long = Adam::<f32>::new(AdamConfig::default(), &[20]);
    let mut q = [0.0f32; 20];
    let mut g = [0.5f32; 20];
    g[13] = f32::INFINITY;
    assert!(matches!(
        long.step(&mut [&mut q[..]], &[&g[..]]),
        Err(NnError::NonFinite { index: 13, .. })
    ));
}

fn f32_mlp(sizes: &[usize], seed: u64) -> Mlp<f32> {
    let mut g = oac2::rng::stream(seed, oac2::rng::Purpose::NetworkInit, 0);
    Mlp::new(
        sizes,
        Activation::Relu,
        Activation::Identity,
        Init::TorchDefault,
        &mut g,
    )
    .unwrap()
}

fn f32_mat(seed: u64, r: usize, c: usize) -> Mat<f32> {
    let v = uniform_vec(&mut rng(seed), r * c, -1.0, 1.0);
    Mat::from_fn(r, c, |i, j| v[j * r + i] as f32)
}

/// Everything a training step and an exploration step compute, as bits.
fn run_all() -> Vec<u64> {
    let (obs_dim, d, b) = (17, 6, 256);
    let q1 = f32_mlp(&[obs_dim + d, 64, 64, 1], 1);
    let q2 = f32_mlp(&[obs_dim + d, 64, 64, 1], 2);
    let pol = f32_mlp(&[obs_dim, 64, 64, 2 * d], 3);
    let obs = f32_mat(4, b, obs_dim);
    let act = f32_mat(5, b, d);
    let noise = f32_mat(6, b, d);
    let target: Vec<f32> = (0..b).map(|i| (i as f32 * 0.37).sin()).collect();
    let u = Mat::from_fn(b, d, |i, j| ((i * d + j) as f64 * 0.11).cos());
    let mut bits = Vec::new();
    let mut ev = QubEvaluator::new();
    let mut out = QubOutput::default();
    ev.evaluate(&q1, &q2, obs.as_ref(), u.as_ref(), 4.66, true, &mut out)
        .unwrap();
    bits.extend(
        out.value
            .iter()
            .chain(&out.grad)
            .chain(&out.hessian)
            .map(|v| v.to_bits()),
    );
    // One state: the lean row path (both critics on the calling thread outside the pool).
    assert!(QubEvaluator::uses_row_path(&q1, &q2, 1));
    let mut one = QubOutput::default();
    ev.evaluate(
        &q1,
        &q2,
        obs.as_ref().subrows(3, 1),
        u.as_ref().subrows(3, 1),
        4.66,
        true,
        &mut one,
    )
    .unwrap();
    bits.extend(
        one.value
            .iter()
            .chain(&one.grad)
            .chain(&one.hessian)
            .map(|v| v.to_bits()),
    );
    let mut l = SacLosses::new();
    let c = l
        .critic(&q1, &q2, obs.as_ref(), act.as_ref(), &target)
        .unwrap();
    bits.push(c.loss.to_bits());
    bits.extend(
        c.q1.iter()
            .chain(c.q2)
            .flatten()
            .map(|v| v.to_bits() as u64),
    );
    let a = l
        .actor(&pol, &q1, &q2, obs.as_ref(), noise.as_ref(), 0.2, -1.0)
        .unwrap();
    bits.push(a.loss.to_bits());
    bits.extend(a.policy.iter().flatten().map(|v| v.to_bits() as u64));
    bits
}

#[test]
fn results_are_bit_identical_with_1_2_and_8_threads() {
    let runs: Vec<Vec<u64>> = [1, 2, 8]
        .iter()
        .map(|&n| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .unwrap()
                .install(run_all)
        })
        .collect();
    assert!(runs[0].len() > 1000);
    assert_eq!(runs[0], runs[1], "1 vs 2 threads");
    assert_eq!(runs[0], runs[2], "1 vs 8 threads");
}

#[test]
fn f64_observations_give_the_same_results_as_their_f32_cast() {
    // The env hands out f64 observations; the networks are f32.
    let q = f32_mlp(&[5, 8, 1], 3);
    let obs64 = Mat::from_fn(4, 3, |i, j| ((i * 3 + j) as f64 * 0.7).sin());
    let obs32 = Mat::from_fn(4, 3, |i, j| obs64[(i, j)] as f32);
    let u = Mat::from_fn(4, 2, |i, j| (i as f64 - j as f64) * 0.3);
    let mut ev = QubEvaluator::new();
    let (mut a, mut b) = (QubOutput::default(), QubOutput::default());
    ev.evaluate(&q, &q, obs64.as_ref(), u.as_ref(), 1.0, true, &mut a)
        .unwrap();
    ev.evaluate(&q, &q, obs32.as_ref(), u.as_ref(), 1.0, true, &mut b)
        .unwrap();
    assert_eq!(a, b);
    let pol = f32_mlp(&[3, 8, 4], 4);
    assert_eq!(pol.forward(obs64.as_ref()), pol.forward(obs32.as_ref()));
}

#[test]
fn mlp_and_adam_round_trip_through_serde() {
    let net = f32_mlp(&[3, 4, 2], 9);
    let json = serde_json::to_string(&net).unwrap();
    let back: Mlp<f32> = serde_json::from_str(&json).unwrap();
    assert_eq!(net, back);
    let mut adam = Adam::<f32>::new(AdamConfig::default(), &net.param_lens());
    let mut p = net.clone();
    let grads: Vec<Vec<f32>> = net.param_lens().iter().map(|&n| vec![0.5; n]).collect();
    adam.step(&mut p.params_mut(), &grads).unwrap();
    let back: Adam<f32> = serde_json::from_str(&serde_json::to_string(&adam).unwrap()).unwrap();
    assert_eq!(adam, back);
    assert_eq!(
        net.param_names("critic1"),
        [
            "critic1.layer0.weight",
            "critic1.layer0.bias",
            "critic1.layer1.weight",
            "critic1.layer1.bias"
        ]
    );
    // A corrupt checkpoint (bias of the wrong length) is an error, not a broken network.
    let bad = json.replacen("\"bias\":[", "\"bias\":[0.5,", 1);
    assert_ne!(bad, json);
    assert!(serde_json::from_str::<Mlp<f32>>(&bad).is_err());
    let named = net.named_params("critic1");
    assert_eq!(named[0].1, vec![4, 3]);
    assert_eq!(named[3].1, vec![2]);
}

#[test]
fn torch_default_init_is_uniform_within_one_over_sqrt_fan_in() {
    let fan_in = 100;
    let net = f32_mlp(&[fan_in, 400], 11);
    let bound = 1.0 / (fan_in as f64).sqrt();
    let w = net.params()[0];
    let b = net.params()[1];
    assert!(w.iter().chain(b).all(|&x| (x as f64).abs() <= bound));
    // U(−c, c) has variance c²/3; 40 000 draws: relative s.e. ≈ 0.6 %.
    let var = w.iter().map(|&x| (x as f64).powi(2)).sum::<f64>() / w.len() as f64;
    assert!(
        (var / (bound * bound / 3.0) - 1.0).abs() < 0.03,
        "variance {var}"
    );
    // Same seed, same numbers; another network index, different numbers.
    assert_eq!(net, f32_mlp(&[fan_in, 400], 11));
    assert_ne!(net, f32_mlp(&[fan_in, 400], 12));
}

#[test]
fn a_non_finite_entry_in_any_row_block_is_named_by_its_first_index() {
    // The evaluator checks each 64-row block in parallel, then names the first offending entry
    // of the whole input (row-major) or output; 150 rows = three blocks, and B = 1 (row path).
    let (obs_dim, d) = (3, 2);
    let q = f32_mlp(&[obs_dim + d, 8, 1], 1);
    let mut ev = QubEvaluator::new();
    let mut out = QubOutput::default();
    for b in [1usize, 150] {
        let last = b - 1;
        let mut obs = f32_mat(2, b, obs_dim);
        obs[(last, 1)] = f32::NAN;
        if b > 1 {
            obs[(last - 1, 2)] = f32::INFINITY; // earlier in row-major order: reported
        }
        let u = Mat::<f64>::zeros(b, d);
        let want = if b > 1 { (last - 1) * obs_dim + 2 } else { 1 };
        match ev.evaluate(&q, &q, obs.as_ref(), u.as_ref(), 1.0, true, &mut out) {
            Err(NnError::NonFinite {
                what: "obs", index, ..
            }) => assert_eq!(index, want, "B = {b}"),
            other => panic!("B = {b}: {other:?}"),
        }
        let obs = f32_mat(2, b, obs_dim);
        let mut u = Mat::<f64>::zeros(b, d);
        u[(last, 0)] = f64::NEG_INFINITY;
        match ev.evaluate(&q, &q, obs.as_ref(), u.as_ref(), 1.0, true, &mut out) {
            Err(NnError::NonFinite {
                what: "u", index, ..
            }) => assert_eq!(index, last * d, "B = {b}"),
            other => panic!("B = {b}: {other:?}"),
        }
        // Finite inputs, an overflowing critic: the result is reported, not returned.
        let mut huge = q.clone();
        for p in huge.params_mut() {
            p.fill(1e30);
        }
        let big = Mat::<f32>::from_fn(b, obs_dim, |_, _| 1e30);
        let zeros = Mat::<f64>::zeros(b, d);
        match ev.evaluate(&huge, &q, big.as_ref(), zeros.as_ref(), 1.0, true, &mut out) {
            Err(NnError::NonFinite {
                what: "Q_UB",
                index: 0,
                ..
            }) => {}
            other => panic!("B = {b}: {other:?}"),
        }
        // And the evaluator still works afterwards.
        let obs = f32_mat(2, b, obs_dim);
        ev.evaluate(&q, &q, obs.as_ref(), zeros.as_ref(), 1.0, true, &mut out)
            .unwrap();
        assert!(out.value.iter().all(|v| v.is_finite()));
    }
}

#[test]
fn bad_inputs_are_typed_errors() {
    let q = f32_mlp(&[5, 4, 1], 1);
    let mut ev = QubEvaluator::new();
    let mut out = QubOutput::default();
    let obs = f32_mat(1, 3, 3);
    let u = Mat::<f64>::zeros(3, 3);
    assert!(matches!(
        ev.evaluate(&q, &q, obs.as_ref(), u.as_ref(), 1.0, true, &mut out),
        Err(NnError::Shape { .. })
    ));
    let mut u = Mat::<f64>::zeros(3, 2);
    u[(1, 1)] = f64::NAN;
    assert!(matches!(
        ev.evaluate(&q, &q, obs.as_ref(), u.as_ref(), 1.0, true, &mut out),
        Err(NnError::NonFinite {
            what: "u",
            index: 3,
            ..
        })
    ));
    let wide = f32_mlp(&[5, 4, 2], 1);
    assert!(matches!(
        ev.evaluate(
            &wide,
            &q,
            obs.as_ref(),
            Mat::<f64>::zeros(3, 2).as_ref(),
            1.0,
            true,
            &mut out
        ),
        Err(NnError::CriticOutput {
            index: 1,
            out_dim: 2
        })
    ));
    assert!(matches!(
        Mlp::<f32>::new(
            &[3, 0, 1],
            Activation::Relu,
            Activation::Identity,
            Init::TorchDefault,
            &mut rng(0)
        ),
        Err(NnError::ZeroWidth { index: 1 })
    ));
    assert!(matches!(
        oac2::nn::Linear::<f32>::from_weights(2, 2, vec![0.0; 3], vec![0.0; 2]),
        Err(NnError::Shape { .. })
    ));
    let mut l = SacLosses::<f32>::new();
    // An empty batch is not an error: zero loss, zero gradients.
    let empty = l
        .critic(
            &q,
            &q,
            Mat::<f32>::zeros(0, 3).as_ref(),
            Mat::<f32>::zeros(0, 2).as_ref(),
            &[],
        )
        .unwrap();
    assert_eq!(empty.loss, 0.0);
    assert!(empty.q1.iter().flatten().all(|&g| g == 0.0));
    assert!(matches!(
        l.critic(&q, &q, obs.as_ref(), f32_mat(2, 3, 2).as_ref(), &[0.0; 2]),
        Err(NnError::Shape { .. })
    ));
}
