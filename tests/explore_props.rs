//! Property tests of the exploration maths: one mathematical fact per property, 1000 cases
//! each, dimensions 1–17, `cond Σ_T` and `cond H` up to 1e6 (see `explore_common::gen_case`).
#![allow(clippy::needless_range_loop)]

mod explore_common;

use explore_common::*;
use oac2::explore::gaussian::{entropy_diag, entropy_full, kl_diag, kl_full};
use oac2::explore::{
    ExploreError, Fallback, Method, MethodUsed, Oac2Mode, Problem, Solution, solve,
};
use oac2::rng::{self, Purpose};
use proptest::prelude::*;

fn config() -> ProptestConfig {
    ProptestConfig::with_cases(1000)
}

fn mode_of(trust: bool) -> Oac2Mode {
    if trust {
        Oac2Mode::TrustRegion
    } else {
        Oac2Mode::Paper
    }
}

fn diag_cov(std: &[f64]) -> Vec<f64> {
    let d = std.len();
    let mut c = vec![0.0; d * d];
    for i in 0..d {
        c[i * d + i] = std[i] * std[i];
    }
    c
}

fn oac2_case(d: usize, seed: u64, k: usize, trust: bool) -> (Case, Solution) {
    let case = gen_case(d, seed, KINDS[k]);
    let sol =
        solve(&case.problem(), Method::Oac2(mode_of(trust))).expect("generated cases are feasible");
    (case, sol)
}

fn rel_close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn kl_diag_equals_kl_full_on_diagonal_covariances(d in 1usize..=17, seed in any::<u64>()) {
        let mut r = rng::stream(seed, Purpose::Testing, 1000 + d as u64);
        let s = |r: &mut _| 10f64.powf(uniform(r, -1.5, 1.5));
        let sp: Vec<f64> = (0..d).map(|_| s(&mut r)).collect();
        let sq: Vec<f64> = (0..d).map(|_| s(&mut r)).collect();
        let mp: Vec<f64> = (0..d).map(|_| normal(&mut r)).collect();
        let mq: Vec<f64> = (0..d).map(|_| normal(&mut r)).collect();
        let a = kl_diag(&mp, &sp, &mq, &sq).unwrap();
        let b = kl_full(&mp, &diag_cov(&sp), &mq, &diag_cov(&sq)).unwrap();
        prop_assert!(rel_close(a, b, 1e-10), "{a} vs {b}");
        prop_assert!(a >= 0.0);
    }

    #[test]
    fn entropy_diag_equals_entropy_full_of_rotated_covariance(d in 1usize..=17, seed in any::<u64>()) {
        // Rotating a diagonal covariance keeps its determinant, hence its entropy.
        let mut r = rng::stream(seed, Purpose::Testing, 2000 + d as u64);
        let sd: Vec<f64> = (0..d).map(|_| 10f64.powf(uniform(&mut r, -1.5, 1.5))).collect();
        let q = random_orthogonal(&mut r, d);
        let mut cov = vec![0.0; d * d];
        for i in 0..d {
            for j in 0..d {
                cov[i * d + j] = (0..d).map(|k| q[i * d + k] * sd[k] * sd[k] * q[j * d + k]).sum();
            }
        }
        let a = entropy_diag(&sd).unwrap();
        let b = entropy_full(d, &cov).unwrap();
        prop_assert!(rel_close(a, b, 1e-9), "{a} vs {b}");
    }

    #[test]
    fn oac_step_attains_kl_bound(d in 1usize..=17, seed in any::<u64>(), k in 0usize..5) {
        let case = gen_case(d, seed, KINDS[k]);
        let sol = solve(&case.problem(), Method::Oac).unwrap();
        let kl = kl_diag(&sol.mean, &case.std, &case.mean, &case.std).unwrap();
        prop_assert!(rel_close(kl, case.delta, 1e-9), "KL {kl} vs δ {}", case.delta);
        prop_assert_eq!(sol.cov().len(), d * d);
        for i in 0..d {
            for j in 0..d {
                let want = if i == j { case.std[i] } else { 0.0 };
                prop_assert_eq!(sol.factor[i * d + j], want);
            }
        }
    }

    #[test]
    fn oac_zero_gradient_keeps_target_mean(d in 1usize..=17, seed in any::<u64>()) {
        let mut case = gen_case(d, seed, HessKind::None);
        case.grad.iter_mut().for_each(|g| *g = 0.0);
        let sol = solve(&case.problem(), Method::Oac).unwrap();
        prop_assert_eq!(&sol.mean, &case.mean);
        prop_assert_eq!(sol.stats.kl, 0.0);
    }

    #[test]
    fn oac_beats_sampled_feasible_means_on_linear_objective(d in 1usize..=17, seed in any::<u64>()) {
        let case = gen_case(d, seed, HessKind::None);
        let sol = solve(&case.problem(), Method::Oac).unwrap();
        let gain = |m: &[f64]| (0..d).map(|i| case.grad[i] * (m[i] - case.mean[i])).sum::<f64>();
        let best = gain(&sol.mean);
        let mut r = rng::stream(seed, Purpose::Testing, 3000 + d as u64);
        for _ in 0..100 {
            // A feasible mean: a random whitened direction of radius ≤ sqrt(2δ).
            let z: Vec<f64> = (0..d).map(|_| normal(&mut r)).collect();
            let n = z.iter().map(|x| x * x).sum::<f64>().sqrt();
            let rad = (2.0 * case.delta).sqrt() * uniform(&mut r, 0.0, 1.0).powf(1.0 / d as f64);
            let m: Vec<f64> = (0..d).map(|i| case.mean[i] + case.std[i] * z[i] * rad / n).collect();
            prop_assert!(gain(&m) <= best + 1e-9 * (1.0 + best.abs()));
        }
    }

    #[test]
    fn oac2_solution_is_feasible(d in 1usize..=17, seed in any::<u64>(), k in 0usize..5, trust in any::<bool>()) {
        let (case, sol) = oac2_case(d, seed, k, trust);
        let kl = kl_full(&sol.mean, &sol.cov(), &case.mean, &diag_cov(&case.std)).unwrap();
        prop_assert!(kl <= case.delta * (1.0 + 1e-7), "KL {kl} > δ {}", case.delta);
        if sol.stats.method_used == MethodUsed::Oac2 {
            let (nu, sh) = whiten_solution(&case, &sol);
            let (_, half_ln_det) = kl_and_half_ln_det(d, &nu, &sh).unwrap();
            let entropy = case.target_entropy() + half_ln_det;
            prop_assert!(entropy >= case.min_entropy - 1e-7 * (1.0 + case.min_entropy.abs()),
                "entropy {entropy} < ε {}", case.min_entropy);
        }
    }

    #[test]
    fn oac2_reported_kl_and_entropy_are_achieved(d in 1usize..=17, seed in any::<u64>(), k in 0usize..5, trust in any::<bool>()) {
        let (case, sol) = oac2_case(d, seed, k, trust);
        let (nu, sh) = whiten_solution(&case, &sol);
        let (kl, half_ln_det) = kl_and_half_ln_det(d, &nu, &sh).unwrap();
        prop_assert!(rel_close(kl, sol.stats.kl, 1e-7), "{kl} vs {}", sol.stats.kl);
        prop_assert!(rel_close(case.target_entropy() + half_ln_det, sol.stats.entropy, 1e-7));
        let f = objective_whitened(&case, &nu, &sh);
        prop_assert!((f - sol.stats.objective).abs() <= 1e-7 * (f.abs() + case.scale() * (1.0 + case.delta)));
    }

    #[test]
    fn oac2_complementary_slackness(d in 1usize..=17, seed in any::<u64>(), k in 0usize..5, trust in any::<bool>()) {
        let (case, sol) = oac2_case(d, seed, k, trust);
        prop_assume!(sol.stats.method_used == MethodUsed::Oac2);
        let st = sol.stats;
        prop_assert!(st.lambda >= 0.0 && st.omega >= 0.0);
        let sc = case.scale();
        // λ (δ − KL) = 0 and ω (entropy − ε) = 0, relative to the scale of the multipliers.
        prop_assert!(st.lambda / sc * (case.delta - st.kl).abs() <= 1e-8 * (1.0 + case.delta),
            "λ = {}, KL − δ = {}", st.lambda, st.kl - case.delta);
        prop_assert!(st.omega / sc * (st.entropy - case.min_entropy).abs() <= 1e-8 * (1.0 + case.min_entropy.abs()),
            "ω = {}, H − ε = {}", st.omega, st.entropy - case.min_entropy);
    }

    #[test]
    fn oac2_lagrangian_is_stationary(d in 1usize..=17, seed in any::<u64>(), k in 0usize..5, trust in any::<bool>()) {
        let (case, sol) = oac2_case(d, seed, k, trust);
        prop_assume!(sol.stats.method_used == MethodUsed::Oac2);
        let (nu, sh) = whiten_solution(&case, &sol);
        let (hh, hm) = case.whitened_model();
        let (lam, om) = (sol.stats.lambda, sol.stats.omega);
        // ∇_ν: ĥ + Ĥν − λν = 0.
        let nn = nu.iter().map(|x| x.abs()).fold(0.0, f64::max);
        for i in 0..d {
            let r: f64 = hh[i] + (0..d).map(|j| hm[i * d + j] * nu[j]).sum::<f64>() - lam * nu[i];
            let size = hh[i].abs() + (0..d).map(|j| (hm[i * d + j] * nu[j]).abs()).sum::<f64>() + lam * nu[i].abs();
            prop_assert!(r.abs() <= 1e-7 * (size + case.scale() * (1.0 + nn)), "∇ν[{i}] = {r}");
        }
        // ∇_Σ̂ (times Σ̂): (λ + ω) I − (λI − Ĥ) Σ̂ = 0.
        let smax = (0..d).map(|i| sh[i * d + i]).fold(0.0, f64::max);
        let hmax = hm.iter().map(|x| x.abs()).fold(0.0, f64::max);
        for i in 0..d {
            for j in 0..d {
                let prod: f64 = (0..d).map(|k| hm[i * d + k] * sh[k * d + j]).sum();
                let r = if i == j { lam + om } else { 0.0 } - lam * sh[i * d + j] + prod;
                let size = lam + om + (lam + d as f64 * hmax) * smax;
                prop_assert!(r.abs() <= 1e-8 * size, "∇Σ[{i}][{j}] = {r} (size {size})");
            }
        }
    }

    #[test]
    fn oac2_dual_gradient_vanishes_at_interior_multipliers(d in 1usize..=17, seed in any::<u64>(), k in 0usize..5, trust in any::<bool>()) {
        let (case, sol) = oac2_case(d, seed, k, trust);
        prop_assume!(sol.stats.method_used == MethodUsed::Oac2);
        let (lam, om) = (sol.stats.lambda, sol.stats.omega);
        let sc = case.scale();
        let g = |l: f64, o: f64| dual_value(&case, l, o);
        let (_, hm) = case.whitened_model();
        let _ = hm;
        // Central differences of the independently evaluated dual g(λ, ω).
        if lam > 1e-6 * sc {
            let h = 1e-5 * lam;
            if let (Some(gp), Some(gm)) = (g(lam + h, om), g(lam - h, om)) {
                let dg = (gp - gm) / (2.0 * h);
                prop_assert!(dg.abs() <= 1e-4 * (1.0 + case.delta), "∂g/∂λ = {dg}");
            }
        }
        if om > 1e-6 * sc {
            let h = 1e-5 * om;
            if let (Some(gp), Some(gm)) = (g(lam, om + h), g(lam, om - h)) {
                let dg = (gp - gm) / (2.0 * h);
                prop_assert!(dg.abs() <= 1e-4 * (1.0 + case.eps_hat().abs()), "∂g/∂ω = {dg}");
            }
        }
    }

    #[test]
    fn oac2_zero_duality_gap(d in 1usize..=17, seed in any::<u64>(), k in 0usize..5, trust in any::<bool>()) {
        let (case, sol) = oac2_case(d, seed, k, trust);
        prop_assume!(sol.stats.method_used == MethodUsed::Oac2);
        prop_assume!(sol.stats.lambda + sol.stats.omega > 0.0);
        let (nu, sh) = whiten_solution(&case, &sol);
        let primal = objective_whitened(&case, &nu, &sh);
        let dual = dual_value(&case, sol.stats.lambda, sol.stats.omega).expect("λI − Ĥ ≻ 0 at the solution");
        let size = primal.abs() + case.scale() * (1.0 + case.delta + case.eps_hat().abs());
        prop_assert!(dual >= primal - 1e-8 * size, "weak duality: dual {dual} < primal {primal}");
        prop_assert!(dual - primal <= 1e-7 * size, "gap {} (primal {primal}, dual {dual})", dual - primal);
    }

    #[test]
    fn oac2_unbeaten_by_sampled_feasible_policies(d in 1usize..=17, seed in any::<u64>(), k in 0usize..5, trust in any::<bool>()) {
        let (case, sol) = oac2_case(d, seed, k, trust);
        prop_assume!(sol.stats.method_used == MethodUsed::Oac2);
        let (nu0, sh0) = whiten_solution(&case, &sol);
        let best = objective_whitened(&case, &nu0, &sh0);
        let t = (2.0 * case.eps_hat() / d as f64).max(0.0).exp();
        let feasible = |nu: &[f64], sh: &[f64]| match kl_and_half_ln_det(d, nu, sh) {
            Some((kl, hl)) => kl <= case.delta && hl >= case.eps_hat(),
            None => false,
        };
        let mut r = rng::stream(seed, Purpose::Testing, 4000 + d as u64);
        for n in 0..40 {
            // Perturb the solution (or draw afresh), then pull it towards the feasible centre
            // (ν = 0, Σ̂ = t I) until it is feasible: the feasible set is convex.
            let rho = 10f64.powf(uniform(&mut r, -4.0, 0.0));
            let (nu, sh) = if n % 4 == 3 {
                let nu: Vec<f64> = (0..d).map(|_| normal(&mut r) * (2.0 * case.delta / d as f64).sqrt()).collect();
                let b: Vec<f64> = (0..d * d).map(|_| normal(&mut r) / (d as f64).sqrt()).collect();
                let mut sh = vec![0.0; d * d];
                for i in 0..d { for j in 0..d {
                    sh[i * d + j] = (0..d).map(|k| b[i * d + k] * b[j * d + k]).sum::<f64>() + if i == j { 0.1 } else { 0.0 };
                }}
                (nu, sh)
            } else {
                let nu: Vec<f64> = (0..d).map(|i| nu0[i] + rho * normal(&mut r) * (1.0 + nu0[i].abs())).collect();
                let mut b: Vec<f64> = (0..d * d).map(|_| rho * normal(&mut r) / (d as f64).sqrt()).collect();
                for i in 0..d { b[i * d + i] += 1.0; }
                let mut bs = vec![0.0; d * d];
                for i in 0..d { for j in 0..d { bs[i * d + j] = (0..d).map(|k| b[i * d + k] * sh0[k * d + j]).sum(); } }
                let mut sh = vec![0.0; d * d];
                for i in 0..d { for j in 0..d { sh[i * d + j] = (0..d).map(|k| bs[i * d + k] * b[j * d + k]).sum(); } }
                (nu, sh)
            };
            let at = |th: f64| {
                let nu: Vec<f64> = nu.iter().map(|x| th * x).collect();
                let mut s: Vec<f64> = sh.iter().map(|x| th * x).collect();
                for i in 0..d { s[i * d + i] += (1.0 - th) * t; }
                (nu, s)
            };
            let (mut lo, mut hi) = (0.0, 1.0);
            let (a, b) = at(1.0);
            if !feasible(&a, &b) {
                for _ in 0..50 {
                    let mid = 0.5 * (lo + hi);
                    let (a, b) = at(mid);
                    if feasible(&a, &b) { lo = mid } else { hi = mid }
                }
            } else {
                lo = 1.0;
            }
            let (a, b) = at(lo);
            if !feasible(&a, &b) { continue; }
            let f = objective_whitened(&case, &a, &b);
            let size = best.abs() + case.scale() * (1.0 + case.delta);
            prop_assert!(f <= best + 1e-8 * size, "sample {n} beats the solver: {f} > {best}");
        }
    }

    #[test]
    fn oac2_paper_nonconcave_returns_exactly_oac(d in 1usize..=17, seed in any::<u64>(), diag in any::<bool>()) {
        let kind = if diag { HessKind::Diagonal } else { HessKind::Indefinite };
        let case = gen_case(d, seed, kind);
        let paper = solve(&case.problem(), Method::Oac2(Oac2Mode::Paper)).unwrap();
        prop_assume!(!paper.stats.concave);
        let oac = solve(&case.problem(), Method::Oac).unwrap();
        prop_assert_eq!(paper.stats.method_used, MethodUsed::Oac);
        prop_assert_eq!(&paper.mean, &oac.mean);
        prop_assert_eq!(&paper.factor, &oac.factor);
    }

    #[test]
    fn oac2_trust_region_zero_hessian_equals_oac(d in 1usize..=17, seed in any::<u64>()) {
        let mut case = gen_case(d, seed, HessKind::Zero);
        case.min_entropy = case.min_entropy.min(case.target_entropy());
        let tr = solve(&case.problem(), Method::Oac2(Oac2Mode::TrustRegion)).unwrap();
        let oac = solve(&case.problem(), Method::Oac).unwrap();
        prop_assert_eq!(tr.stats.method_used, MethodUsed::Oac2);
        for i in 0..d {
            prop_assert!((tr.mean[i] - oac.mean[i]).abs() <= 1e-9 * case.std[i] * (1.0 + case.delta.sqrt()));
        }
        let (ct, co) = (tr.cov(), oac.cov());
        for i in 0..d * d {
            prop_assert!((ct[i] - co[i]).abs() <= 1e-12 * co[(i / d) * d + i / d]);
        }
        prop_assert!(rel_close(tr.stats.lambda, oac.stats.lambda, 1e-9));
    }

    #[test]
    fn oac2_permuting_coordinates_permutes_answer(d in 1usize..=17, seed in any::<u64>(), k in 0usize..5, trust in any::<bool>()) {
        let (case, sol) = oac2_case(d, seed, k, trust);
        let mut r = rng::stream(seed, Purpose::Testing, 5000 + d as u64);
        let mut perm: Vec<usize> = (0..d).collect();
        for i in (1..d).rev() {
            let j = (uniform(&mut r, 0.0, (i + 1) as f64) as usize).min(i);
            perm.swap(i, j);
        }
        let p = |v: &[f64]| perm.iter().map(|&i| v[i]).collect::<Vec<f64>>();
        let pm = |m: &[f64]| {
            let mut out = vec![0.0; d * d];
            for a in 0..d { for b in 0..d { out[a * d + b] = m[perm[a] * d + perm[b]]; } }
            out
        };
        let pc = Case {
            d,
            mean: p(&case.mean),
            std: p(&case.std),
            grad: p(&case.grad),
            hess: case.hess.as_ref().map(|h| pm(h)),
            delta: case.delta,
            min_entropy: case.min_entropy,
        };
        let ps = solve(&pc.problem(), Method::Oac2(mode_of(trust))).unwrap();
        prop_assert_eq!(ps.stats.method_used, sol.stats.method_used);
        prop_assert_eq!(ps.stats.concave, sol.stats.concave);
        let (nu, sh) = whiten_solution(&case, &sol);
        let (pnu, psh) = whiten_solution(&pc, &ps);
        let nmax = nu.iter().map(|x| x.abs()).fold(1.0, f64::max);
        let smax = sh.iter().map(|x| x.abs()).fold(1.0, f64::max);
        let (nu_p, sh_p) = (p(&nu), pm(&sh));
        for i in 0..d {
            prop_assert!((pnu[i] - nu_p[i]).abs() <= 1e-7 * nmax, "ν[{i}]: {} vs {}", pnu[i], nu_p[i]);
        }
        for i in 0..d * d {
            prop_assert!((psh[i] - sh_p[i]).abs() <= 1e-7 * smax, "Σ̂[{i}]: {} vs {}", psh[i], sh_p[i]);
        }
        prop_assert!(rel_close(ps.stats.objective, sol.stats.objective, 1e-7));
    }

    #[test]
    fn oac2_concave_newton_step_when_kl_inactive(d in 1usize..=17, seed in any::<u64>(), trust in any::<bool>()) {
        // λ = 0 (Prop. 2 at λ = 0): ν = (−Ĥ)⁻¹ĥ, Σ̂ = ω (−Ĥ)⁻¹ with ω fixed by the active entropy
        // bound, ω = e^{2ε̂/d} det(−Ĥ)^{1/d}. Give δ twice the KL of that point.
        let mut case = gen_case(d, seed, HessKind::Concave);
        let (hh, hm) = case.whitened_model();
        let neg: Vec<f64> = hm.iter().map(|x| -x).collect();
        let l = cholesky(d, &neg).unwrap();
        let nu_star = chol_solve(d, &l, &hh);
        let om = (2.0 * case.eps_hat() / d as f64 + ln_det_chol(d, &l) / d as f64).exp();
        let mut sh_star = vec![0.0; d * d];
        for j in 0..d {
            let mut e = vec![0.0; d];
            e[j] = om;
            let col = chol_solve(d, &l, &e);
            for i in 0..d { sh_star[i * d + j] = col[i]; }
        }
        let (kl_star, _) = kl_and_half_ln_det(d, &nu_star, &sh_star).unwrap();
        prop_assume!(kl_star.is_finite() && kl_star < 1e12);
        case.delta = 2.0 * kl_star.max(1e-3);
        let sol = solve(&case.problem(), Method::Oac2(mode_of(trust))).unwrap();
        prop_assert!(sol.stats.concave);
        prop_assert_eq!(sol.stats.lambda, 0.0);
        prop_assert!(rel_close(sol.stats.omega, om, 1e-8));
        let (nu, sh) = whiten_solution(&case, &sol);
        let nmax = nu_star.iter().map(|x| x.abs()).fold(1e-300, f64::max);
        for i in 0..d {
            prop_assert!((nu[i] - nu_star[i]).abs() <= 1e-7 * nmax, "ν[{i}] {} vs {}", nu[i], nu_star[i]);
        }
        let smax = sh_star.iter().map(|x| x.abs()).fold(1e-300, f64::max);
        for i in 0..d * d {
            prop_assert!((sh[i] - sh_star[i]).abs() <= 1e-7 * smax, "Σ̂[{i}] {} vs {}", sh[i], sh_star[i]);
        }
    }

    /// Strict OAC2 reports an infeasible entropy bound as an error, wherever the second-order
    /// problem is posed: every trust-region state and every concave paper-mode state. A
    /// non-concave paper-mode state is OAC's (Algorithm 1) and never looks at ε.
    #[test]
    fn strict_oac2_infeasible_entropy_bound_is_an_error(d in 1usize..=17, seed in any::<u64>(), trust in any::<bool>(), k in 0usize..5) {
        let mut case = gen_case(d, seed, KINDS[k]);
        case.min_entropy = case.target_entropy() + eps_hat_max(d, case.delta) * 1.01 + 1e-9;
        let mode = mode_of(trust);
        match solve(&case.problem(), Method::Oac2Strict(mode)) {
            Err(err) => {
                let is_infeasible = matches!(err, ExploreError::InfeasibleEntropyBound { .. });
                prop_assert!(is_infeasible, "{err}");
            }
            Ok(sol) => {
                prop_assert!(mode == Oac2Mode::Paper && !sol.stats.concave, "{:?}", sol.stats);
                prop_assert_eq!(sol, solve(&case.problem(), Method::Oac).unwrap());
            }
        }
    }

    /// Across the feasibility boundary of the entropy bound (ε̂ from well inside to far beyond
    /// the largest feasible one), OAC2 always answers: finite, within KL δ, and, exactly where it
    /// says it fell back, bit for bit eq. 10's answer (`Σ_E = Σ_T`); where it did not, the answer
    /// is the strict solver's.
    #[test]
    fn oac2_answers_every_state_and_falls_back_to_eq_10_exactly_where_flagged(
        d in 1usize..=17, seed in any::<u64>(), trust in any::<bool>(), k in 0usize..5, t in -0.5f64..3.0,
    ) {
        let mut case = gen_case(d, seed, KINDS[k]);
        case.min_entropy = case.target_entropy() + eps_hat_max(d, case.delta) * t;
        let mode = mode_of(trust);
        let sol = solve(&case.problem(), Method::Oac2(mode)).unwrap();
        let st = sol.stats;
        prop_assert!(sol.mean.iter().chain(&sol.factor).all(|x| x.is_finite()));
        prop_assert!([st.lambda, st.omega, st.kl, st.entropy, st.objective].iter().all(|x| x.is_finite()));
        prop_assert!(st.kl <= case.delta * (1.0 + 1e-9), "kl {} > delta {}", st.kl, case.delta);
        let strict = solve(&case.problem(), Method::Oac2Strict(mode));
        match st.fallback {
            Some(Fallback::EntropyInfeasible) => {
                let oac = solve(&case.problem(), Method::Oac).unwrap();
                prop_assert_eq!(&sol.mean, &oac.mean);
                prop_assert_eq!(&sol.factor, &oac.factor);
                prop_assert_eq!(st.method_used, MethodUsed::Oac);
                prop_assert_eq!((st.kl, st.lambda, st.omega), (oac.stats.kl, oac.stats.lambda, 0.0));
                let strict_failed = matches!(strict, Err(ExploreError::InfeasibleEntropyBound { .. }));
                prop_assert!(strict_failed, "{:?}", strict);
                // Only beyond the boundary: below it the problem is feasible.
                prop_assert!(t > 0.99, "fell back at t = {t}");
            }
            None => {
                prop_assert_eq!(strict.unwrap(), sol);
                if t > 1.01 && (trust || st.concave) {
                    prop_assert!(false, "no fallback beyond the boundary (t = {t}): {st:?}");
                }
            }
        }
    }

    #[test]
    fn solutions_are_finite(d in 1usize..=17, seed in any::<u64>(), k in 0usize..5, m in 0usize..3) {
        let case = gen_case(d, seed, KINDS[k]);
        let method = [Method::Oac, Method::Oac2(Oac2Mode::Paper), Method::Oac2(Oac2Mode::TrustRegion)][m];
        let sol = solve(&case.problem(), method).unwrap();
        let st = sol.stats;
        prop_assert!(sol.mean.iter().chain(&sol.factor).all(|x| x.is_finite()));
        prop_assert!([st.lambda, st.omega, st.kl, st.entropy, st.objective].iter().all(|x| x.is_finite()));
    }
}

fn base() -> (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) {
    (
        vec![0.1, -0.2],
        vec![0.5, 0.3],
        vec![1.0, 2.0],
        vec![-1.0, 0.2, 0.2, -0.5],
    )
}

fn run(p: &Problem<'_>) -> ExploreError {
    solve(p, Method::Oac2(Oac2Mode::TrustRegion)).unwrap_err()
}

#[test]
fn non_finite_input_names_field_index_and_value() {
    let (m, s, g, h) = base();
    let mut g2 = g.clone();
    g2[1] = f64::NAN;
    let p = Problem {
        mean: &m,
        std: &s,
        grad: &g2,
        hess: Some(&h),
        delta: 1.0,
        min_entropy: -6.0,
    };
    match run(&p) {
        ExploreError::NonFinite {
            field,
            index,
            value,
        } => {
            assert_eq!((field, index), (oac2::explore::Field::Grad, 1));
            assert!(value.is_nan());
        }
        e => panic!("{e}"),
    }
    let mut h2 = h.clone();
    h2[3] = f64::INFINITY;
    let p = Problem {
        mean: &m,
        std: &s,
        grad: &g,
        hess: Some(&h2),
        delta: 1.0,
        min_entropy: -6.0,
    };
    assert_eq!(
        run(&p),
        ExploreError::NonFinite {
            field: oac2::explore::Field::Hess,
            index: 3,
            value: f64::INFINITY
        }
    );
    let p = Problem {
        mean: &m,
        std: &s,
        grad: &g,
        hess: Some(&h),
        delta: 1.0,
        min_entropy: f64::NEG_INFINITY,
    };
    assert!(matches!(
        run(&p),
        ExploreError::NonFinite {
            field: oac2::explore::Field::MinEntropy,
            ..
        }
    ));
}

#[test]
fn non_positive_std_is_an_error() {
    let (m, _, g, h) = base();
    let s = vec![0.5, 0.0];
    let p = Problem {
        mean: &m,
        std: &s,
        grad: &g,
        hess: Some(&h),
        delta: 1.0,
        min_entropy: -6.0,
    };
    assert_eq!(
        run(&p),
        ExploreError::NonPositiveStd {
            index: 1,
            value: 0.0
        }
    );
}

#[test]
fn wrong_lengths_are_errors() {
    let (m, s, g, h) = base();
    let p = Problem {
        mean: &m,
        std: &s,
        grad: &g[..1],
        hess: Some(&h),
        delta: 1.0,
        min_entropy: -6.0,
    };
    assert_eq!(
        run(&p),
        ExploreError::WrongLength {
            field: oac2::explore::Field::Grad,
            expected: 2,
            got: 1
        }
    );
    let p = Problem {
        mean: &m,
        std: &s,
        grad: &g,
        hess: Some(&h[..3]),
        delta: 1.0,
        min_entropy: -6.0,
    };
    assert_eq!(
        run(&p),
        ExploreError::WrongLength {
            field: oac2::explore::Field::Hess,
            expected: 4,
            got: 3
        }
    );
    let p = Problem {
        mean: &[],
        std: &[],
        grad: &[],
        hess: None,
        delta: 1.0,
        min_entropy: -6.0,
    };
    assert_eq!(run(&p), ExploreError::ZeroDimension);
}

#[test]
fn asymmetric_hessian_is_an_error_with_tolerance() {
    let (m, s, g, _) = base();
    let h = vec![-1.0, 0.2, 0.3, -0.5];
    let p = Problem {
        mean: &m,
        std: &s,
        grad: &g,
        hess: Some(&h),
        delta: 1.0,
        min_entropy: -6.0,
    };
    match run(&p) {
        ExploreError::AsymmetricHessian {
            row: 0,
            col: 1,
            upper,
            lower,
            tolerance,
        } => {
            assert_eq!((upper, lower), (0.2, 0.3));
            assert_eq!(tolerance, oac2::explore::ASYMMETRY_TOL * 1.0);
        }
        e => panic!("{e}"),
    }
    // Rounding-level asymmetry is accepted.
    let h = vec![-1.0, 0.2, 0.2 * (1.0 + 1e-14), -0.5];
    let p = Problem {
        mean: &m,
        std: &s,
        grad: &g,
        hess: Some(&h),
        delta: 1.0,
        min_entropy: -6.0,
    };
    assert!(solve(&p, Method::Oac2(Oac2Mode::TrustRegion)).is_ok());
}

#[test]
fn non_positive_delta_is_an_error() {
    let (m, s, g, h) = base();
    for delta in [0.0, -1.0] {
        let p = Problem {
            mean: &m,
            std: &s,
            grad: &g,
            hess: Some(&h),
            delta,
            min_entropy: -6.0,
        };
        assert_eq!(run(&p), ExploreError::NonPositiveDelta { value: delta });
        assert_eq!(
            solve(&p, Method::Oac).unwrap_err(),
            ExploreError::NonPositiveDelta { value: delta }
        );
    }
}

#[test]
fn zero_gradient_and_hessian_gives_least_kl_policy() {
    // h = 0, H = 0: every policy has objective 0; the answer is ν = 0, Σ̂ = t I.
    let (m, s, _, _) = base();
    let g = vec![0.0, 0.0];
    let target = entropy_diag(&s).unwrap();
    for (eps_hat, t) in [(-1.0, 1.0), (0.5, (2.0f64 * 0.5 / 2.0).exp())] {
        let p = Problem {
            mean: &m,
            std: &s,
            grad: &g,
            hess: None,
            delta: 5.0,
            min_entropy: target + eps_hat,
        };
        let sol = solve(&p, Method::Oac2(Oac2Mode::TrustRegion)).unwrap();
        assert_eq!(sol.mean, m);
        let cov = sol.cov();
        assert!(
            (cov[0] - t * 0.25).abs() < 1e-14 && (cov[3] - t * 0.09).abs() < 1e-14,
            "{cov:?}"
        );
        assert_eq!(sol.stats.objective, 0.0);
    }
}

/// Regression (CI fuzz run, 2026-12-12): a whitened Hessian in the subnormal range beside a
/// huge δ made the λ = 0 branch return an answer whose KL was 5.7× δ. An `Ok` must be feasible;
/// at such scales an `OutOfPrecision` error is the honest answer.
#[test]
fn issue_2_extreme_scales_never_return_an_infeasible_ok() {
    let hess = [
        -1.9572592303436222e185,
        4.6569831781352157e-299,
        -3.3927437133449625e-106,
        4.6569831781352157e-299,
        -3.720660692170244e-103,
        -3.7206620809969885e-103,
        -3.3927437133449625e-106,
        -3.7206620809969885e-103,
        -3.720662081126931e-103,
    ];
    let p = Problem {
        mean: &[
            8.72907859661559e107,
            6.188449109033685e-214,
            -3.627645528972064e-103,
        ],
        std: &[
            3.7206620809969885e-103,
            3.6470845349616477e-103,
            3.7206620809969885e-103,
        ],
        grad: &[
            -3.7206705969166686e-103,
            4.998377729639804e-58,
            3.68779549389238e-270,
        ],
        hess: Some(&hess),
        delta: 6.140343010441917e289,
        min_entropy: 4.9979747254803055e-57,
    };
    match solve(&p, Method::Oac2(Oac2Mode::TrustRegion)) {
        Ok(sol) => assert!(
            sol.stats.kl <= p.delta * (1.0 + 1e-9),
            "KL {} > δ {}",
            sol.stats.kl,
            p.delta
        ),
        Err(e) => assert!(
            matches!(e, ExploreError::OutOfPrecision { .. }),
            "unexpected error {e}"
        ),
    }
}

/// Regression (fuzzing, 2026-12-12): with σ = 5e-324 the factor `L = S L̂` rounds to another
/// covariance (recomputed KL 0.15 against δ = 3e-74). Subnormal σ is refused by name.
#[test]
fn issue_2_subnormal_std_is_refused() {
    let p = Problem {
        mean: &[0.0, 0.0],
        std: &[5e-324, 1.0],
        grad: &[1.0, 1.0],
        hess: None,
        delta: 0.1,
        min_entropy: -6.0,
    };
    for method in [Method::Oac, Method::Oac2(Oac2Mode::TrustRegion)] {
        match solve(&p, method) {
            Err(ExploreError::SubnormalStd { index, value }) => {
                assert_eq!(index, 0);
                assert_eq!(value, 5e-324);
            }
            other => panic!("{method:?}: expected SubnormalStd, got {other:?}"),
        }
    }
}
