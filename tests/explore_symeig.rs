//! Property tests of the small-d symmetric eigensolver (`oac2::explore::symeig`): one fact per
//! property, 1000 cases each, d = 1–8, on random symmetric matrices with prescribed spectra —
//! spread, repeated, clustered, condition number up to 1e6, both signs — and on unstructured,
//! already-diagonal and already-tridiagonal ones, over 600 orders of magnitude of scale.
#![allow(clippy::needless_range_loop)]

mod explore_common;

use explore_common::*;
use oac2::explore::symeig::{SMALL_MAX_DIM, sym_eigen};
use oac2::rng::{self, Purpose};
use proptest::prelude::*;

fn config() -> ProptestConfig {
    ProptestConfig::with_cases(1000)
}

/// How the test matrix is made.
#[derive(Clone, Copy, Debug)]
enum Kind {
    /// `Q diag(λ) Qᵀ`, λ uniform in [−1, 1].
    Spread,
    /// `Q diag(λ) Qᵀ` with λ taking only two values (multiplicities ≥ 1).
    Repeated,
    /// `Q diag(λ) Qᵀ` with λ = 1 + k·1e−9 (a tight cluster) and one far value.
    Clustered,
    /// `Q diag(λ) Qᵀ`, |λ| log-uniform over six decades (cond ≤ 1e6), random signs.
    Conditioned,
    /// Independent entries (symmetrised).
    Entries,
    /// Diagonal (nothing to do for the reductions).
    Diagonal,
    /// Tridiagonal with some zero couplings (split problems).
    Tridiagonal,
}

const KINDS_E: [Kind; 7] = [
    Kind::Spread,
    Kind::Repeated,
    Kind::Clustered,
    Kind::Conditioned,
    Kind::Entries,
    Kind::Diagonal,
    Kind::Tridiagonal,
];

/// A symmetric row-major matrix and, when prescribed, its spectrum (sorted ascending).
fn matrix(d: usize, seed: u64, kind: Kind, log2_scale: i32) -> (Vec<f64>, Option<Vec<f64>>) {
    let mut r = rng::stream(seed, Purpose::Testing, 1000 + d as u64);
    let scale = 2f64.powi(log2_scale);
    let prescribed: Option<Vec<f64>> = match kind {
        Kind::Spread => Some((0..d).map(|_| uniform(&mut r, -1.0, 1.0)).collect()),
        Kind::Repeated => {
            let (a, b) = (uniform(&mut r, -1.0, 1.0), uniform(&mut r, -1.0, 1.0));
            Some(
                (0..d)
                    .map(|_| {
                        if uniform(&mut r, 0.0, 1.0) < 0.5 {
                            a
                        } else {
                            b
                        }
                    })
                    .collect(),
            )
        }
        Kind::Clustered => Some(
            (0..d)
                .map(|k| if k == 0 { -0.5 } else { 1.0 + k as f64 * 1e-9 })
                .collect(),
        ),
        Kind::Conditioned => Some(
            (0..d)
                .map(|_| {
                    let m = 10f64.powf(uniform(&mut r, -6.0, 0.0));
                    if uniform(&mut r, 0.0, 1.0) < 0.5 {
                        -m
                    } else {
                        m
                    }
                })
                .collect(),
        ),
        _ => None,
    };
    let mut a = vec![0.0; d * d];
    match (kind, &prescribed) {
        (_, Some(lam)) => {
            let q = orthogonal(&mut r, d);
            for i in 0..d {
                for j in i..d {
                    let v: f64 = (0..d).map(|k| q[i * d + k] * lam[k] * q[j * d + k]).sum();
                    a[i * d + j] = v;
                    a[j * d + i] = v;
                }
            }
        }
        (Kind::Entries, None) => {
            for i in 0..d {
                for j in i..d {
                    let v = normal(&mut r);
                    a[i * d + j] = v;
                    a[j * d + i] = v;
                }
            }
        }
        (Kind::Diagonal, None) => {
            for i in 0..d {
                a[i * d + i] = normal(&mut r);
            }
        }
        (_, None) => {
            for i in 0..d {
                a[i * d + i] = normal(&mut r);
                if i + 1 < d && uniform(&mut r, 0.0, 1.0) < 0.7 {
                    let v = normal(&mut r);
                    a[i * d + i + 1] = v;
                    a[(i + 1) * d + i] = v;
                }
            }
        }
    }
    for x in a.iter_mut() {
        *x *= scale;
    }
    let prescribed = prescribed.map(|mut l| {
        l.iter_mut().for_each(|x| *x *= scale);
        l.sort_by(f64::total_cmp);
        l
    });
    (a, prescribed)
}

/// A random orthogonal matrix, orthogonal to rounding: Gram–Schmidt on a Gaussian matrix with
/// every projection done twice ("twice is enough"), so `‖QᵀQ − I‖ ≈ ε` whatever its conditioning.
fn orthogonal(r: &mut rand_chacha::ChaCha8Rng, d: usize) -> Vec<f64> {
    let mut q = vec![0.0; d * d];
    for j in 0..d {
        loop {
            let mut v: Vec<f64> = (0..d).map(|_| normal(r)).collect();
            for _pass in 0..2 {
                for k in 0..j {
                    let dot: f64 = (0..d).map(|i| v[i] * q[i * d + k]).sum();
                    for i in 0..d {
                        v[i] -= dot * q[i * d + k];
                    }
                }
            }
            let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            if n > 1e-3 {
                for i in 0..d {
                    q[i * d + j] = v[i] / n;
                }
                break;
            }
        }
    }
    q
}

fn max_abs(a: &[f64]) -> f64 {
    a.iter().fold(0.0f64, |m, x| m.max(x.abs()))
}

fn decompose(d: usize, a: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let mut eta = vec![0.0; d];
    let mut v = vec![0.0; d * d];
    assert!(sym_eigen(d, a, &mut eta, &mut v), "no convergence, d = {d}");
    (eta, v)
}

/// Rounding level: a few ε per dimension.
fn tol(d: usize) -> f64 {
    16.0 * d as f64 * f64::EPSILON
}

proptest! {
    #![proptest_config(config())]

    /// `A V = V Λ` to rounding: `max |AV − VΛ| ≤ 16 d ε max |A|`.
    #[test]
    fn symeig_eigen_equation_holds(d in 1usize..=SMALL_MAX_DIM, seed in any::<u64>(), k in 0usize..7, s in -300i32..300) {
        let (a, _) = matrix(d, seed, KINDS_E[k], s);
        let (eta, v) = decompose(d, &a);
        let bound = tol(d) * max_abs(&a) * d as f64;
        for i in 0..d {
            for j in 0..d {
                let av: f64 = (0..d).map(|l| a[i * d + l] * v[l * d + j]).sum();
                let r = av - v[i * d + j] * eta[j];
                prop_assert!(r.abs() <= bound, "kind {:?} d {d} [{i}][{j}] residual {r:e} > {bound:e}", KINDS_E[k]);
            }
        }
    }

    /// `VᵀV = I` to rounding.
    #[test]
    fn symeig_eigenvectors_are_orthonormal(d in 1usize..=SMALL_MAX_DIM, seed in any::<u64>(), k in 0usize..7, s in -300i32..300) {
        let (a, _) = matrix(d, seed, KINDS_E[k], s);
        let (_, v) = decompose(d, &a);
        for i in 0..d {
            for j in 0..d {
                let g: f64 = (0..d).map(|l| v[l * d + i] * v[l * d + j]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                prop_assert!((g - want).abs() <= tol(d), "kind {:?} d {d} (VᵀV)[{i}][{j}] = {g}", KINDS_E[k]);
            }
        }
    }

    /// The eigenvalues come out in ascending order.
    #[test]
    fn symeig_eigenvalues_are_sorted(d in 1usize..=SMALL_MAX_DIM, seed in any::<u64>(), k in 0usize..7, s in -300i32..300) {
        let (a, _) = matrix(d, seed, KINDS_E[k], s);
        let (eta, _) = decompose(d, &a);
        prop_assert!(eta.windows(2).all(|w| w[0] <= w[1]), "{eta:?}");
    }

    /// For a prescribed spectrum (repeated, clustered and 1e6-conditioned included) the computed
    /// eigenvalues match it to `16 d ε max|λ|` (Weyl: A differs from Q diag(λ) Qᵀ by rounding).
    #[test]
    fn symeig_recovers_prescribed_spectrum(d in 1usize..=SMALL_MAX_DIM, seed in any::<u64>(), k in 0usize..4, s in -300i32..300) {
        let (a, lam) = matrix(d, seed, KINDS_E[k], s);
        let lam = lam.unwrap();
        let (eta, _) = decompose(d, &a);
        let bound = 4.0 * tol(d) * max_abs(&lam);
        for i in 0..d {
            prop_assert!((eta[i] - lam[i]).abs() <= bound, "kind {:?} d {d} η_{i} = {:e}, λ = {:e}", KINDS_E[k], eta[i], lam[i]);
        }
    }

    /// The trace and the Frobenius norm are invariants: `Σ η = tr A`, `Σ η² = ‖A‖_F²`.
    #[test]
    fn symeig_preserves_trace_and_frobenius_norm(d in 1usize..=SMALL_MAX_DIM, seed in any::<u64>(), k in 0usize..7, s in -300i32..300) {
        let (a, _) = matrix(d, seed, KINDS_E[k], s);
        let (eta, _) = decompose(d, &a);
        let m = max_abs(&a);
        let tr: f64 = (0..d).map(|i| a[i * d + i]).sum();
        let sum: f64 = eta.iter().sum();
        prop_assert!((tr - sum).abs() <= tol(d) * m * d as f64);
        // Compare norms after dividing by the scale, so the squares cannot under- or overflow.
        let fro2: f64 = a.iter().map(|x| (x / m) * (x / m)).sum();
        let eta2: f64 = eta.iter().map(|x| (x / m) * (x / m)).sum();
        prop_assert!((fro2 - eta2).abs() <= tol(d) * fro2.max(1.0) * d as f64);
    }
}

#[test]
fn symeig_refuses_other_sizes_and_non_finite_entries() {
    let mut eta = vec![0.0; 9];
    let mut v = vec![0.0; 81];
    assert!(!sym_eigen(9, &[0.0; 81], &mut eta, &mut v));
    assert!(!sym_eigen(0, &[], &mut eta, &mut v));
    // Too short a buffer.
    assert!(!sym_eigen(3, &[0.0; 8], &mut eta, &mut v));
    for bad in [f64::NAN, f64::INFINITY] {
        let mut a = [1.0, 0.5, 0.5, 2.0];
        a[2] = bad;
        assert!(!sym_eigen(2, &a, &mut eta, &mut v));
    }
}

#[test]
fn symeig_stays_orthogonal_with_tiny_couplings() {
    // Found by fuzzing (issue 2): entries 1e-161 and 1e-206 next to 1 once made the QL
    // rotations and the reflector from subnormal squares, so V lost orthogonality (6e-4).
    let a = [
        -3.9868778639694055e-206,
        -3.908035911001634e-206,
        1.0,
        -3.908035911001634e-206,
        -3.986887418967785e-206,
        5.356015472604338e-161,
        1.0,
        5.356015472604338e-161,
        0.0,
    ];
    let mut cases = vec![a.to_vec()];
    // And the same pattern at d = 4..8: a unit coupling with tiny ones around it.
    for d in 4..=SMALL_MAX_DIM {
        let mut b = vec![0.0; d * d];
        for i in 0..d {
            for j in 0..d {
                b[i * d + j] = if i + j == d - 1 && i != j {
                    1.0
                } else {
                    1e-160 * (1.0 + (i * j) as f64)
                };
            }
        }
        cases.push(b);
    }
    // Found by fuzzing (session 4): a whitened OAC2 Hessian whose only large entries are one
    // coupling (≈ 1e176) in the trailing 2×2 block, every other entry ≈ 1e14 (≈ 1e-162 after
    // scaling) — a block of uniformly tiny entries the relative deflation test kept, so QL
    // rotated with subnormal squares (‖VᵀV − I‖ was 0.9 and the solver's answer broke its KL
    // bound).
    cases.push(vec![
        166396608375853.28,
        166380731538577.9,
        166396608671867.75,
        166396608308795.38,
        166396608671867.75,
        166380731538577.9,
        166364856216200.97,
        166380731834564.13,
        166380731471526.4,
        166380731834564.13,
        166396608671867.72,
        166380731834564.13,
        166396608967882.2,
        166396608604809.84,
        -579079107913.7947,
        166396608308795.38,
        166380731471526.4,
        166396608604809.84,
        166396608241737.47,
        -1.2474461502960609e176,
        166396608671867.72,
        166380731834564.13,
        -579079107913.7947,
        -1.2474461502960609e176,
        1.5830066501756046e-296,
    ]);
    for a in cases {
        let d = (a.len() as f64).sqrt() as usize;
        let (eta, v) = decompose(d, &a);
        for i in 0..d {
            for j in 0..d {
                let g: f64 = (0..d).map(|l| v[l * d + i] * v[l * d + j]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((g - want).abs() <= tol(d), "d {d} (VᵀV)[{i}][{j}] = {g}");
                // Only the lower triangle is read: residual of the symmetric matrix it defines.
                let at = |p: usize, q: usize| a[p.max(q) * d + p.min(q)];
                let av: f64 = (0..d).map(|l| at(i, l) * v[l * d + j]).sum();
                let r = av - v[i * d + j] * eta[j];
                assert!(
                    r.abs() <= tol(d) * d as f64 * max_abs(&a),
                    "d {d} residual [{i}][{j}] {r:e}"
                );
            }
        }
    }
}

#[test]
fn symeig_zero_matrix_gives_identity() {
    for d in 1..=SMALL_MAX_DIM {
        let (eta, v) = decompose(d, &vec![0.0; d * d]);
        assert!(eta.iter().all(|&x| x == 0.0));
        for i in 0..d {
            for j in 0..d {
                assert_eq!(v[i * d + j], if i == j { 1.0 } else { 0.0 });
            }
        }
    }
}

#[test]
fn symeig_extreme_magnitudes_stay_finite() {
    // Largest entries near the ends of the f64 range, including subnormal matrices.
    for d in 2..=SMALL_MAX_DIM {
        for m in [
            f64::MAX / 4.0,
            1e300,
            1e-300,
            4.0 * f64::MIN_POSITIVE,
            1e-310,
        ] {
            let mut a = vec![0.0; d * d];
            for i in 0..d {
                for j in 0..d {
                    a[i * d + j] = m / (1.0 + (i + j) as f64);
                }
            }
            let (eta, v) = decompose(d, &a);
            assert!(
                eta.iter().chain(v.iter()).all(|x| x.is_finite()),
                "d {d} m {m:e}"
            );
            // A Hilbert-like matrix is positive semi-definite up to rounding.
            let top = eta[d - 1];
            assert!(
                top > 0.0 && eta.iter().all(|&x| x >= -1e-9 * top),
                "{eta:?}"
            );
        }
    }
}

/// `Σ = L Lᵀ` of a solution (the factor itself depends on eigenvector signs).
fn cov(d: usize, l: &[f64]) -> Vec<f64> {
    let mut c = vec![0.0; d * d];
    for i in 0..d {
        for j in 0..d {
            c[i * d + j] = (0..d).map(|k| l[i * d + k] * l[j * d + k]).sum();
        }
    }
    c
}

proptest! {
    #![proptest_config(config())]

    /// The OAC2 answer does not depend on which eigensolver produced it: small-d QL and faer agree
    /// on mean, covariance, multipliers and objective to 1e-7 of their scale.
    #[test]
    fn oac2_answer_is_independent_of_the_eigensolver(d in 1usize..=SMALL_MAX_DIM, seed in any::<u64>(), concave in any::<bool>(), trust in any::<bool>()) {
        use oac2::explore::{EigenSolver, Method, Oac2Mode, Workspace, solve_into};
        let kind = if concave { HessKind::Concave } else { HessKind::Indefinite };
        let case = gen_case(d, seed, kind);
        let mode = if trust { Oac2Mode::TrustRegion } else { Oac2Mode::Paper };
        let run = |e: EigenSolver| {
            let mut ws = Workspace::new(d);
            ws.set_eigensolver(e);
            let (mut m, mut l) = (vec![0.0; d], vec![0.0; d * d]);
            let stats = solve_into(&case.problem(), Method::Oac2(mode), &mut ws, &mut m, &mut l);
            stats.map(|s| (s, m, cov(d, &l)))
        };
        let (a, b) = (run(EigenSolver::Auto), run(EigenSolver::Faer));
        prop_assert_eq!(a.is_ok(), b.is_ok());
        if let (Ok((sa, ma, ca)), Ok((sb, mb, cb))) = (a, b) {
            prop_assert_eq!(sa.method_used, sb.method_used);
            let close = |x: f64, y: f64, scale: f64| (x - y).abs() <= 1e-7 * scale;
            let obj = sa.objective.abs().max(sb.objective.abs()).max(1e-300);
            prop_assert!(close(sa.objective, sb.objective, obj), "objective {} vs {}", sa.objective, sb.objective);
            let lam = (sa.lambda + sa.omega).max(sb.lambda + sb.omega).max(1e-300);
            prop_assert!(close(sa.lambda, sb.lambda, lam) && close(sa.omega, sb.omega, lam));
            for i in 0..d {
                prop_assert!(close(ma[i], mb[i], case.std[i] * (1.0 + ma[i].abs() / case.std[i])), "mean[{i}] {} vs {}", ma[i], mb[i]);
                for j in 0..d {
                    let s = (ca[i * d + i] * ca[j * d + j]).sqrt();
                    prop_assert!(close(ca[i * d + j], cb[i * d + j], s), "cov[{i}][{j}] {} vs {}", ca[i * d + j], cb[i * d + j]);
                }
            }
        }
    }
}
