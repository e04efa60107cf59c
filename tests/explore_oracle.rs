//! An independent oracle for d = 1 and 2, and the batch's thread-count determinism.
//!
//! The oracle never calls the solver's maths. In whitened coordinates (ν, Σ̂) it uses two facts:
//! both constraints depend on Σ̂ only through its eigenvalues, and for fixed eigenvalues
//! `tr(Σ̂Ĥ)` is largest when Σ̂ shares Ĥ's eigenvectors (von Neumann's trace inequality). So
//! it searches the variances `s` along Ĥ's eigenvectors (2×2 closed form) by grid + pattern
//! search, and for each `s` maximises the mean part over the ball `‖ν‖² ≤ 2δ − Σ(s_i − 1 − ln s_i)`
//! by brute force over directions.
#![allow(clippy::needless_range_loop)]

mod explore_common;

use explore_common::*;
use oac2::explore::{Batch, ExploreError, Method, Oac2Mode, Problem, solve, solve_batch};
use oac2::rng::{self, Purpose};
use proptest::prelude::*;

/// `max_r∈[0,R] r a + ½ r² b`.
fn ray_best(a: f64, b: f64, r_max: f64) -> f64 {
    let end = a * r_max + 0.5 * b * r_max * r_max;
    let mut best = end.max(0.0);
    if b < 0.0 {
        let r = -a / b;
        if r > 0.0 && r < r_max {
            best = best.max(-a * a / (2.0 * b));
        }
    }
    best
}

/// `max_{‖ν‖ ≤ R} cᵀν + ½ Σ η_i ν_i²` by brute force (eigen coordinates).
fn mean_part(c: &[f64], eta: &[f64], r_max: f64) -> f64 {
    if c.len() == 1 {
        return ray_best(c[0], eta[0], r_max).max(ray_best(-c[0], eta[0], r_max));
    }
    let f = |th: f64| {
        let (s, co) = th.sin_cos();
        ray_best(
            c[0] * co + c[1] * s,
            eta[0] * co * co + eta[1] * s * s,
            r_max,
        )
    };
    let n = 180;
    let step = std::f64::consts::TAU / n as f64;
    let vals: Vec<f64> = (0..n).map(|k| f(k as f64 * step)).collect();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| vals[b].total_cmp(&vals[a]));
    let mut best = vals[order[0]];
    for &k in order.iter().take(2) {
        let (mut lo, mut hi) = ((k as f64 - 1.0) * step, (k as f64 + 1.0) * step);
        for _ in 0..45 {
            let m1 = lo + (hi - lo) * 0.381_966_011_250_105;
            let m2 = hi - (hi - lo) * 0.381_966_011_250_105;
            if f(m1) < f(m2) { lo = m1 } else { hi = m2 }
        }
        best = best.max(f(0.5 * (lo + hi)));
    }
    best
}

struct Oracle {
    c: Vec<f64>,
    eta: Vec<f64>,
    delta: f64,
    eps_hat: f64,
}

impl Oracle {
    fn new(case: &Case) -> Oracle {
        let (hh, hm) = case.whitened_model();
        let (c, eta) = if case.d == 1 {
            (vec![hh[0]], vec![hm[0]])
        } else {
            // Eigenvectors of [[a, b], [b, e]]: rotation by φ = ½ atan2(2b, a − e).
            let (a, b, e) = (hm[0], 0.5 * (hm[1] + hm[2]), hm[3]);
            let phi = 0.5 * (2.0 * b).atan2(a - e);
            let (s, co) = phi.sin_cos();
            let eta1 = a * co * co + 2.0 * b * s * co + e * s * s;
            let eta2 = a * s * s - 2.0 * b * s * co + e * co * co;
            (
                vec![co * hh[0] + s * hh[1], -s * hh[0] + co * hh[1]],
                vec![eta1, eta2],
            )
        };
        Oracle {
            c,
            eta,
            delta: case.delta,
            eps_hat: case.eps_hat(),
        }
    }

    /// The best objective with log-variances `p` (−∞ if infeasible).
    fn value(&self, p: &[f64]) -> f64 {
        let budget: f64 = p.iter().map(|&q| q.exp() - 1.0 - q).sum();
        let r2 = 2.0 * self.delta - budget;
        if r2 < 0.0 || p.iter().sum::<f64>() < 2.0 * self.eps_hat {
            return f64::NEG_INFINITY;
        }
        let cov: f64 = p
            .iter()
            .zip(&self.eta)
            .map(|(&q, &e)| 0.5 * e * q.exp())
            .sum();
        mean_part(&self.c, &self.eta, r2.sqrt()) + cov
    }

    /// Range of one log-variance with `s − 1 − ln s ≤ 2δ`.
    fn p_range(&self) -> (f64, f64) {
        let g = |q: f64| q.exp() - 1.0 - q - 2.0 * self.delta;
        let root = |mut inside: f64, mut outside: f64| {
            for _ in 0..200 {
                let m = 0.5 * (inside + outside);
                if g(m) <= 0.0 { inside = m } else { outside = m }
            }
            inside
        };
        let mut lo = -1.0;
        while g(lo) <= 0.0 {
            lo *= 2.0;
        }
        let mut hi = 1.0;
        while g(hi) <= 0.0 {
            hi *= 2.0;
        }
        (root(0.0, lo), root(0.0, hi))
    }

    fn maximise(&self) -> f64 {
        let d = self.c.len();
        let (lo, hi) = self.p_range();
        let mut best = f64::NEG_INFINITY;
        // Compass search from the best grid points.
        let n = if d == 1 { 400 } else { 24 };
        let mut starts: Vec<(f64, Vec<f64>)> = Vec::new();
        let at = |k: usize| lo + (hi - lo) * (k as f64 + 0.5) / n as f64;
        if d == 1 {
            for k in 0..n {
                let p = vec![at(k)];
                starts.push((self.value(&p), p));
            }
        } else {
            for k in 0..n {
                for l in 0..n {
                    let p = vec![at(k), at(l)];
                    starts.push((self.value(&p), p));
                }
            }
        }
        // The entropy boundary Σ p = 2ε̂, searched on its own (1-D in p_1).
        let boundary = |p1: f64| {
            if d == 1 {
                vec![2.0 * self.eps_hat]
            } else {
                vec![p1, 2.0 * self.eps_hat - p1]
            }
        };
        let mut bstarts: Vec<(f64, f64)> = (0..200)
            .map(|k| {
                let q = lo + (hi - lo) * k as f64 / 199.0;
                (self.value(&boundary(q)), q)
            })
            .collect();
        bstarts.sort_by(|a, b| b.0.total_cmp(&a.0));
        let bstep = (hi - lo) / 199.0;
        for &(v, q) in bstarts.iter().take(3) {
            best = best.max(v);
            if d == 1 || !v.is_finite() {
                continue;
            }
            let (mut a, mut b) = (q - bstep, q + bstep);
            for _ in 0..60 {
                let m1 = a + (b - a) * 0.381_966_011_250_105;
                let m2 = b - (b - a) * 0.381_966_011_250_105;
                if self.value(&boundary(m1)) < self.value(&boundary(m2)) {
                    a = m1
                } else {
                    b = m2
                }
            }
            best = best.max(self.value(&boundary(0.5 * (a + b))));
        }
        starts.sort_by(|a, b| b.0.total_cmp(&a.0));
        for (v0, p0) in starts.into_iter().take(4) {
            if !v0.is_finite() {
                continue;
            }
            let (mut p, mut v) = (p0, v0);
            let mut step = (hi - lo) / n as f64;
            while step > 1e-9 {
                let mut moved = false;
                // Axis and diagonal directions (the objective has ridges where two mean
                // directions tie).
                let dirs: &[[f64; 2]] = if d == 1 {
                    &[[1.0, 0.0], [-1.0, 0.0]]
                } else {
                    &[
                        [1.0, 0.0],
                        [-1.0, 0.0],
                        [0.0, 1.0],
                        [0.0, -1.0],
                        [1.0, 1.0],
                        [-1.0, -1.0],
                        [1.0, -1.0],
                        [-1.0, 1.0],
                    ]
                };
                for dir in dirs {
                    let q: Vec<f64> = (0..d).map(|i| p[i] + dir[i] * step).collect();
                    let w = self.value(&q);
                    if w > v {
                        v = w;
                        p = q;
                        moved = true;
                    }
                }
                if !moved {
                    step *= 0.5;
                }
            }
            best = best.max(v);
        }
        best
    }
}

/// Moderate cases for the oracle: `σ ∈ [0.3, 3]`, `H` eigenvalues in `±[0.01, 10]`.
fn oracle_case(d: usize, seed: u64, kind: usize) -> Case {
    let mut r = rng::stream(seed, Purpose::Testing, 7000 + d as u64);
    let std: Vec<f64> = (0..d)
        .map(|_| 10f64.powf(uniform(&mut r, -0.5, 0.5)))
        .collect();
    let mean: Vec<f64> = (0..d).map(|_| uniform(&mut r, -1.0, 1.0)).collect();
    let grad: Vec<f64> = (0..d).map(|_| normal(&mut r) + 0.1).collect();
    let eta: Vec<f64> = (0..d)
        .map(|i| {
            let m = 10f64.powf(uniform(&mut r, -2.0, 1.0));
            let neg = match kind {
                0 => true,
                1 => i == 0,
                _ => uniform(&mut r, 0.0, 1.0) < 0.5,
            };
            if neg { -m } else { m }
        })
        .collect();
    let q = random_orthogonal(&mut r, d);
    let mut hess = vec![0.0; d * d];
    for i in 0..d {
        for j in i..d {
            let v: f64 = (0..d)
                .map(|k| q[i * d + k] * eta[k] * q[j * d + k])
                .sum::<f64>()
                / (std[i] * std[j]);
            hess[i * d + j] = v;
            hess[j * d + i] = v;
        }
    }
    let delta = 10f64.powf(uniform(&mut r, -1.0, 1.0));
    let target = oac2::explore::gaussian::entropy_diag(&std).unwrap();
    let eps_hat = if uniform(&mut r, 0.0, 1.0) < 0.3 {
        -5.0
    } else {
        eps_hat_max(d, delta) * uniform(&mut r, -1.0, 0.95)
    };
    Case {
        d,
        mean,
        std,
        grad,
        hess: Some(hess),
        delta,
        min_entropy: target + eps_hat,
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1000))]

    #[test]
    fn oac2_objective_matches_brute_force_oracle_in_d1_and_d2(d in 1usize..=2, seed in any::<u64>(), kind in 0usize..3) {
        let case = oracle_case(d, seed, kind);
        let sol = solve(&case.problem(), Method::Oac2(Oac2Mode::TrustRegion)).unwrap();
        let oracle = Oracle::new(&case).maximise();
        if std::env::var("ORACLE_DEBUG").is_ok() {
            let (nu, sh) = whiten_solution(&case, &sol);
            eprintln!("{case:?}\n{:?}\nnu {nu:?} sh {sh:?}", sol.stats);
        }
        prop_assert!((sol.stats.objective - oracle).abs() <= 1e-6 * (1.0 + oracle.abs()),
            "solver {} vs oracle {oracle}", sol.stats.objective);
    }
}

fn batch_inputs(n: usize, d: usize) -> (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) {
    let (mut m, mut s, mut g, mut h) = (vec![], vec![], vec![], vec![]);
    for k in 0..n {
        let kind = [
            HessKind::Concave,
            HessKind::Indefinite,
            HessKind::Diagonal,
            HessKind::Zero,
        ][k % 4];
        let c = gen_case(d, 1234 + k as u64, kind);
        m.extend(&c.mean);
        s.extend(&c.std);
        g.extend(&c.grad);
        h.extend(c.hess.unwrap());
    }
    (m, s, g, h)
}

#[test]
fn batch_is_bit_identical_for_1_2_and_8_threads() {
    // d = 6 takes the Jacobi path, d = 9 faer's eigensolver.
    for d in [6, 9] {
        batch_bits_agree(301, d);
    }
}

fn batch_bits_agree(n: usize, d: usize) {
    let (m, s, g, h) = batch_inputs(n, d);
    for method in [
        Method::Oac,
        Method::Oac2(Oac2Mode::Paper),
        Method::Oac2(Oac2Mode::TrustRegion),
    ] {
        let batch = Batch {
            dim: d,
            mean: &m,
            std: &s,
            grad: &g,
            hess: Some(&h),
            delta: 2.0,
            min_entropy: -6.0,
        };
        let bits = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let out = pool.install(|| solve_batch(&batch, method)).unwrap();
            let mut v: Vec<u64> = out
                .mean
                .iter()
                .chain(&out.factor)
                .map(|x| x.to_bits())
                .collect();
            for st in &out.stats {
                v.extend([st.lambda, st.omega, st.kl, st.entropy, st.objective].map(f64::to_bits));
                v.push(st.concave as u64);
            }
            v
        };
        let one = bits(1);
        assert_eq!(one, bits(2), "{method:?}: 1 vs 2 threads");
        assert_eq!(one, bits(8), "{method:?}: 1 vs 8 threads");
        // And the batch equals the single-state solves.
        let out = solve_batch(&batch, method).unwrap();
        for k in [0, 1, 2, 3, 150, 300] {
            let single = solve(&batch.state(k), method).unwrap();
            assert_eq!(out.mean_of(k), &single.mean[..]);
            assert_eq!(out.factor_of(k), &single.factor[..]);
            assert_eq!(out.stats[k], single.stats);
        }
    }
}

#[test]
fn batch_reports_the_first_failing_state() {
    let (n, d) = (64, 3);
    let (m, mut s, g, h) = batch_inputs(n, d);
    s[40 * d + 1] = -1.0;
    s[10 * d + 2] = 0.0;
    let batch = Batch {
        dim: d,
        mean: &m,
        std: &s,
        grad: &g,
        hess: Some(&h),
        delta: 2.0,
        min_entropy: -6.0,
    };
    for threads in [1, 2, 8] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let err = pool
            .install(|| solve_batch(&batch, Method::Oac2(Oac2Mode::TrustRegion)))
            .unwrap_err();
        assert_eq!(
            err,
            ExploreError::InState {
                state: 10,
                source: Box::new(ExploreError::NonPositiveStd {
                    index: 2,
                    value: 0.0
                })
            }
        );
    }
    let short = Batch {
        grad: &g[..g.len() - 1],
        ..batch
    };
    assert!(matches!(
        solve_batch(&short, Method::Oac),
        Err(ExploreError::WrongLength { .. })
    ));
    let _ = Problem { ..batch.state(0) };
}
