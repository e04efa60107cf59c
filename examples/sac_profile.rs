//! A steady loop of `Sac::update` (batch 256, [256, 256]) for profilers (`perf record`) and
//! instruction counters (`valgrind --tool=callgrind`): `cargo run --profile bench --example
//! sac_profile -- [hopper|halfcheetah|ant] [updates]` (defaults `hopper`, 300). Prints the SHA-256 of
//! the final parameters (for checking a change keeps them) and the per-update minimum and
//! mean. The benchmark with baselines is `benches/sac.rs`; run it with `RAYON_NUM_THREADS=1`
//! for a one-core profile.

use oac2::agent::replay::{Batch, Replay};
use oac2::agent::sac::{Sac, SacConfig};
use oac2::rng::{self, Purpose};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let task = args.get(1).map_or("hopper", String::as_str);
    let updates: usize = args
        .get(2)
        .map_or(300, |a| a.parse().expect("updates: an integer"));
    let (o, d) = match task {
        "hopper" => (11, 3),
        "halfcheetah" => (17, 6),
        "ant" => (105, 8),
        other => panic!("task {other:?}: expected hopper, halfcheetah or ant"),
    };
    let mut sac = Sac::new(o, d, SacConfig::default(), 0).expect("agent");
    let mut replay = Replay::new(o, d, 10_000).expect("replay");
    let mut g = rng::stream(0, Purpose::Testing, 0);
    let mut v =
        |k: usize| -> Vec<f64> { (0..k).map(|_| rng::uniform(&mut g, -1.0, 1.0)).collect() };
    for _ in 0..5000 {
        let (s, a, s2) = (v(o), v(d), v(o));
        replay.push(&s, &a, s[0], &s2, false).expect("push");
    }
    let mut batch = Batch::default();
    let mut sample_rng = rng::stream(0, Purpose::ReplaySample, 0);
    let mut noise = rng::stream(0, Purpose::UpdateNoise, 0);
    let (mut best, mut total) = (f64::INFINITY, 0.0);
    for _ in 0..updates {
        replay
            .sample_into(256, &mut sample_rng, &mut batch)
            .expect("sample");
        let t = std::time::Instant::now();
        sac.update(&batch, &mut noise).expect("update");
        let e = t.elapsed().as_secs_f64();
        best = best.min(e);
        total += e;
    }
    println!(
        "{task}: {updates} updates, min {:.3} ms, mean {:.3} ms, parameters sha256 {}",
        best * 1e3,
        total / updates as f64 * 1e3,
        sac.params_sha256()
    );
}
