//! A steady loop of `Sac::update` (batch 256, [256, 256]) for profilers (`perf record`) and
//! instruction counters (`valgrind --tool=callgrind`): `cargo run --profile bench --example
//! sac_profile -- [hopper|halfcheetah|ant] [updates]` (defaults `hopper`, 300). Prints the
//! SHA-256 of the final parameters (for checking a change keeps them) and the per-update
//! minimum, median, p90 and mean.
//! The benchmark with baselines is `benches/sac.rs`; run it with `RAYON_NUM_THREADS=1` for a
//! one-core profile.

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
    let mut times = Vec::with_capacity(updates);
    for _ in 0..updates {
        replay
            .sample_into(256, &mut sample_rng, &mut batch)
            .expect("sample");
        let t = std::time::Instant::now();
        sac.update(&batch, &mut noise).expect("update");
        times.push(t.elapsed().as_secs_f64());
    }
    let total: f64 = times.iter().sum();
    times.sort_by(f64::total_cmp);
    let best = times.first().copied().unwrap_or(f64::NAN);
    let at = |q: f64| {
        times
            .get((q * (times.len().max(1) - 1) as f64) as usize)
            .copied()
            .unwrap_or(f64::NAN)
            * 1e3
    };
    println!(
        "{task}: {updates} updates, min {:.3} ms, median {:.3} ms, p90 {:.3} ms, mean {:.3} ms, parameters sha256 {}",
        best * 1e3,
        at(0.5),
        at(0.9),
        total / updates as f64 * 1e3,
        sac.params_sha256()
    );
}
