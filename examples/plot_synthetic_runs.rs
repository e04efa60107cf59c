//! Writes synthetic run folders (three seeds each of SAC, OAC and OAC2 on two environments,
//! noisy saturating learning curves, a `concave_fraction` column for OAC2) and plots them.
//!
//! `cargo run --release --example plot_synthetic_runs -- OUT_DIR [curves.png|curves.svg]`

use std::fs;
use std::path::{Path, PathBuf};

use oac2::rng::{Purpose, standard_normal, stream};
use oac2::train::plot::{PlotOptions, plot_runs};

fn write_run(
    root: &Path,
    env: &str,
    algo: &str,
    seed: u64,
    scale: f64,
    concave: Option<f64>,
) -> PathBuf {
    let dir = root.join(format!("{env}_{algo}_s{seed}"));
    fs::create_dir_all(&dir).expect("create run folder");
    let mut rng = stream(seed, Purpose::Testing, scale as u64);
    let mut csv = String::from("epoch,env_steps,eval_return_mean,eval_return_std");
    if concave.is_some() {
        csv.push_str(",concave_fraction");
    }
    csv.push('\n');
    for epoch in 1..=60u64 {
        let steps = 5000.0 * epoch as f64;
        let ret =
            scale * (1.0 - (-steps / 90_000.0).exp()) + 0.04 * scale * standard_normal(&mut rng);
        csv.push_str(&format!("{epoch},{steps},{ret:.3},{:.3}", 0.02 * scale));
        if let Some(c) = concave {
            csv.push_str(&format!(",{:.4}", c + 0.01 * standard_normal(&mut rng)));
        }
        csv.push('\n');
    }
    fs::write(dir.join("metrics.csv"), csv).expect("write metrics.csv");
    fs::write(
        dir.join("run.json"),
        format!(r#"{{"env": "{env}", "algo": "{algo}", "seed": {seed}}}"#),
    )
    .expect("write run.json");
    dir
}

fn main() {
    let mut args = std::env::args().skip(1);
    let root = PathBuf::from(args.next().unwrap_or_else(|| "synthetic_runs".into()));
    let out = root.join(args.next().unwrap_or_else(|| "curves.png".into()));
    let mut runs = Vec::new();
    for (env, base, concave) in [
        ("Hopper-v5", 3000.0, 0.15),
        ("HalfCheetah-v5", 9000.0, 0.06),
    ] {
        for (algo, gain) in [("sac", 0.8), ("oac", 0.9), ("oac2", 1.0)] {
            for seed in 0..3 {
                let c = (algo == "oac2").then_some(concave);
                runs.push(write_run(&root, env, algo, seed, base * gain, c));
            }
        }
    }
    let opts = PlotOptions {
        title: Some("Synthetic runs (not real results)".into()),
        ..PlotOptions::default()
    };
    match plot_runs(&runs, &out, &opts) {
        Ok(report) => {
            println!("wrote {}", report.out.display());
            print!("{}", report.concave_table);
        }
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
