//! Arbitrary bytes → one exploration problem. Invariants: no panic; every `Ok` is finite,
//! has `λ, ω ≥ 0`, and is feasible (`KL ≤ δ(1 + tol)`, recomputed from the returned mean and
//! factor, and `entropy ≥ ε − tol` for second-order answers); solved in a group of four beside
//! a second problem (the batch's lockstep path), each answer or error has the bits of the
//! problem solved alone.
#![no_main]

use libfuzzer_sys::fuzz_target;
use oac2::explore::{
    ExploreError, Method, MethodUsed, Oac2Mode, Problem, Stats, Workspace, solve, solve_group_into,
    solve_into,
};

struct Bytes<'a>(&'a [u8]);

impl Bytes<'_> {
    fn u8(&mut self) -> u8 {
        match self.0.split_first() {
            Some((&b, rest)) => {
                self.0 = rest;
                b
            }
            None => 0,
        }
    }

    /// Raw IEEE bits (NaN, infinities, subnormals, huge values all reachable).
    fn raw(&mut self) -> f64 {
        let mut b = [0u8; 8];
        for x in &mut b {
            *x = self.u8();
        }
        f64::from_le_bytes(b)
    }

    /// A "reasonable" number: mantissa in [−1, 1), decimal exponent in [−8, 8).
    fn nice(&mut self) -> f64 {
        let m = i16::from_le_bytes([self.u8(), self.u8()]) as f64 / 32768.0;
        let e = (self.u8() % 16) as i32 - 8;
        m * 10f64.powi(e)
    }
}

fuzz_target!(|data: &[u8]| {
    let mut b = Bytes(data);
    let d = 1 + (b.u8() % 17) as usize;
    let flags = b.u8();
    let raw = flags & 1 == 1;
    let num = |b: &mut Bytes| if raw { b.raw() } else { b.nice() };
    let method = match flags >> 1 & 3 {
        0 => Method::Oac,
        1 => Method::Oac2(Oac2Mode::Paper),
        _ => Method::Oac2(Oac2Mode::TrustRegion),
    };
    let mean: Vec<f64> = (0..d).map(|_| num(&mut b)).collect();
    let std: Vec<f64> = (0..d).map(|_| num(&mut b).abs()).collect();
    let grad: Vec<f64> = (0..d).map(|_| num(&mut b)).collect();
    let hess = if flags & 8 == 0 {
        None
    } else {
        let mut h = vec![0.0; d * d];
        for i in 0..d {
            for j in i..d {
                let v = if flags & 16 == 0 && i != j {
                    0.0
                } else {
                    num(&mut b)
                };
                h[i * d + j] = v;
                h[j * d + i] = v;
            }
        }
        Some(h)
    };
    let delta = num(&mut b).abs();
    let min_entropy = num(&mut b) * 10.0;
    let p = Problem {
        mean: &mean,
        std: &std,
        grad: &grad,
        hess: hess.as_deref(),
        delta,
        min_entropy,
    };
    grouped_equals_alone(&p, method);
    let Ok(sol) = solve(&p, method) else { return };
    let st = sol.stats;
    assert!(sol.mean.iter().chain(&sol.factor).all(|x| x.is_finite()));
    for x in [st.lambda, st.omega, st.kl, st.entropy, st.objective] {
        assert!(x.is_finite());
    }
    assert!(st.lambda >= 0.0 && st.omega >= 0.0);
    assert!(
        st.kl <= delta * (1.0 + 1e-9),
        "reported KL {} > δ {delta}",
        st.kl
    );
    // A fallback (the entropy bound infeasible) is eq. 10's answer: OAC's formula, ω = 0.
    if st.fallback.is_some() {
        assert_eq!(st.method_used, MethodUsed::Oac);
        assert_eq!(st.omega, 0.0);
    }
    if st.method_used == MethodUsed::Oac2 {
        // entropy = entropy(π_T) + ½ ln det Σ̂: rounding is relative to the larger of the two.
        let target = oac2::explore::gaussian::entropy_diag(&std).unwrap();
        assert!(
            st.entropy >= min_entropy - 1e-9 * (1.0 + min_entropy.abs() + target.abs()),
            "entropy {} < ε {min_entropy}",
            st.entropy
        );
    }
    // Recompute KL from the answer in whitened coordinates: ν = S⁻¹(μ − μ_T), L̂ = S⁻¹ L.
    let nu: Vec<f64> = (0..d).map(|i| (sol.mean[i] - mean[i]) / std[i]).collect();
    let lh: Vec<f64> = (0..d * d).map(|k| sol.factor[k] / std[k / d]).collect();
    // tr Σ̂ = ‖L̂‖_F², ln det Σ̂ = 2 ln |det L̂| (LU of L̂ itself: its condition number is the
    // square root of Σ̂'s).
    let tr: f64 = lh.iter().map(|x| x * x).sum();
    let nn: f64 = nu.iter().map(|x| x * x).sum();
    if let Some(ln_det) = ln_abs_det(d, &lh).map(|x| 2.0 * x) {
        let kl = 0.5 * (tr + nn - d as f64 - ln_det);
        // Rounding μ_E to f64 moves ν_i by up to r_i = ulp-level(|μ_E| + |μ_T|)/σ_i, which is
        // large when σ_i is below the resolution of μ_T: allow the KL change that causes.
        let rounding: f64 = (0..d)
            .map(|i| {
                let r = 2.0 * f64::EPSILON * (sol.mean[i].abs() + mean[i].abs()) / std[i];
                nu[i].abs() * r + r * r
            })
            .sum();
        let slack = 1e-9 * (tr + nn + d as f64 + ln_det.abs()) + rounding;
        if !slack.is_finite() {
            return; // σ so small (subnormal) that the f64 answer cannot express ν
        }
        assert!(
            kl <= delta * (1.0 + 1e-6) + slack,
            "recomputed KL {kl} > δ {delta}"
        );
    }
});

/// Everything an answer holds, as bits, or the error as text (it may carry a NaN).
fn bits(r: &Result<Stats, ExploreError>, mean: &[f64], factor: &[f64]) -> Result<Vec<u64>, String> {
    match r {
        Ok(st) => {
            let mut v: Vec<u64> = mean.iter().chain(factor).map(|x| x.to_bits()).collect();
            v.extend([st.lambda, st.omega, st.kl, st.entropy, st.objective].map(f64::to_bits));
            v.extend([st.concave as u64, st.method_used as u64]);
            v.push(st.fallback.is_some() as u64);
            Ok(v)
        }
        Err(e) => Err(format!("{e:?}")),
    }
}

/// `p` and a second problem (the gradient negated: another path through the solver) in the
/// lanes of a group of four, against each solved alone.
fn grouped_equals_alone(p: &Problem<'_>, method: Method) {
    let d = p.mean.len();
    let neg: Vec<f64> = p.grad.iter().map(|g| -g).collect();
    let q = Problem { grad: &neg, ..*p };
    let alone = |x: &Problem<'_>| {
        let (mut m, mut f) = (vec![0.0; d], vec![0.0; d * d]);
        let r = solve_into(x, method, &mut Workspace::new(d), &mut m, &mut f);
        bits(&r, &m, &f)
    };
    let lanes = [p, &q, p, &q];
    let mut ws: [Workspace; 4] = std::array::from_fn(|_| Workspace::new(d));
    let mut means: [Vec<f64>; 4] = std::array::from_fn(|_| vec![0.0; d]);
    let mut factors: [Vec<f64>; 4] = std::array::from_fn(|_| vec![0.0; d * d]);
    let results = solve_group_into(
        lanes,
        method,
        ws.each_mut(),
        means.each_mut().map(Vec::as_mut_slice),
        factors.each_mut().map(Vec::as_mut_slice),
    );
    let (want_p, want_q) = (alone(p), alone(&q));
    for k in 0..4 {
        let want = if k % 2 == 0 { &want_p } else { &want_q };
        assert_eq!(
            &bits(&results[k], &means[k], &factors[k]),
            want,
            "lane {k} of the group"
        );
    }
}

/// `ln |det A|` by LU with partial pivoting; `None` if singular.
fn ln_abs_det(d: usize, a: &[f64]) -> Option<f64> {
    let mut m = a.to_vec();
    let mut ln_det = 0.0;
    for j in 0..d {
        let p = (j..d).max_by(|&x, &y| m[x * d + j].abs().total_cmp(&m[y * d + j].abs()))?;
        if m[p * d + j] == 0.0 || !m[p * d + j].is_finite() {
            return None;
        }
        if p != j {
            for k in 0..d {
                m.swap(p * d + k, j * d + k);
            }
        }
        let piv = m[j * d + j];
        ln_det += piv.abs().ln();
        for i in j + 1..d {
            let f = m[i * d + j] / piv;
            for k in j..d {
                m[i * d + k] -= f * m[j * d + k];
            }
        }
    }
    Some(ln_det)
}
