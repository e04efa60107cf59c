//! A steady loop of `QubEvaluator::evaluate` for profilers (`perf record`), at HalfCheetah dims
//! with [256, 256] ReLU critics: `cargo run --profile bench --example qub_profile -- [h|H]
//! [calls] [batch]` (defaults `h`, 3000, 256). Prints a hash of the last output's bits (for
//! checking a change keeps them) and the per-call minimum and mean. The benchmarks with
//! baselines are `benches/tape.rs`.

use faer::Mat;
use oac2::nn::{Activation, Init, Mlp, QubEvaluator, QubOutput};
use oac2::rng::{self, Purpose};
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let hessian = args.get(1).is_some_and(|a| a == "H");
    let iters: usize = args.get(2).map_or(3000, |a| a.parse().unwrap());
    let b: usize = args.get(3).map_or(256, |a| a.parse().unwrap());
    let (obs_dim, d) = (17, 6);
    let sizes = [obs_dim + d, 256, 256, 1];
    let net = |i| {
        let mut g = rng::stream(7, Purpose::NetworkInit, i);
        Mlp::<f32>::new(
            &sizes,
            Activation::Relu,
            Activation::Identity,
            Init::TorchDefault,
            &mut g,
        )
        .unwrap()
    };
    let (q1, q2) = (net(1), net(2));
    let mut g = rng::stream(3, Purpose::Testing, 0);
    let obs = Mat::from_fn(b, obs_dim, |_, _| rng::uniform(&mut g, -1.0, 1.0) as f32);
    let u = Mat::from_fn(b, d, |_, _| rng::uniform(&mut g, -1.0, 1.0));
    let mut ev = QubEvaluator::new();
    let mut out = QubOutput::default();
    let mut best = f64::INFINITY;
    let mut total = 0.0;
    for _ in 0..iters {
        let t = std::time::Instant::now();
        ev.evaluate(&q1, &q2, obs.as_ref(), u.as_ref(), 4.66, hessian, &mut out)
            .unwrap();
        let e = t.elapsed().as_secs_f64();
        best = best.min(e);
        total += e;
    }
    let mut hash = 0xcbf29ce484222325u64;
    for v in out.value.iter().chain(&out.grad).chain(&out.hessian) {
        hash = (hash ^ v.to_bits()).wrapping_mul(0x100000001b3);
    }
    println!("bits {hash:016x}");
    println!(
        "min {:.1} us, mean {:.1} us",
        best * 1e6,
        total * 1e6 / iters as f64
    );
}
