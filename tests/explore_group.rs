//! States solved together (the batch's groups of `GROUP`, and groups of two) give exactly the
//! bits of solving each alone: answers, and errors state by state.
#![allow(clippy::needless_range_loop)]

mod explore_common;

use explore_common::*;
use oac2::explore::symeig::{sym_eigen, sym_eigen_group};
use oac2::explore::{
    Batch, BatchSolution, ExploreError, Method, Oac2Mode, Problem, Stats, Workspace,
    solve_batch_into, solve_batch_into_one_by_one, solve_group_into, solve_into,
};
use oac2::rng::{self, Purpose};
use rand_chacha::ChaCha8Rng;

/// Uniform in `lo..hi`.
fn pick(r: &mut ChaCha8Rng, lo: usize, hi: usize) -> usize {
    (lo + (rng::uniform01(r) * (hi - lo) as f64) as usize).min(hi - 1)
}

const METHODS: [Method; 3] = [
    Method::Oac,
    Method::Oac2(Oac2Mode::Paper),
    Method::Oac2(Oac2Mode::TrustRegion),
];

/// A random case, sometimes made invalid or infeasible in one of several ways.
fn random_case(d: usize, seed: u64) -> Case {
    let mut r = rng::stream(seed, Purpose::Testing, 0);
    let kind = KINDS[pick(&mut r, 0, KINDS.len())];
    let mut c = gen_case(d, seed, kind);
    match pick(&mut r, 0, 12) {
        0 => c.std[pick(&mut r, 0, d)] = -0.5,
        1 => c.grad[pick(&mut r, 0, d)] = f64::NAN,
        2 if d >= 2 => {
            let mut h = c.hess_dense();
            h[1] += 1.0 + h[1].abs();
            c.hess = Some(h);
        }
        3 => c.min_entropy = 1e3,
        4 => c.delta = 0.0,
        _ => {}
    }
    c
}

/// Everything an answer holds, as bits (or the error).
fn bits(r: &Result<Stats, ExploreError>, mean: &[f64], factor: &[f64]) -> Result<Vec<u64>, String> {
    match r {
        Ok(st) => {
            let mut v: Vec<u64> = mean.iter().chain(factor).map(|x| x.to_bits()).collect();
            v.extend([st.lambda, st.omega, st.kl, st.entropy, st.objective].map(f64::to_bits));
            v.push(st.concave as u64);
            v.push(st.method_used as u64);
            Ok(v)
        }
        Err(e) => Err(format!("{e:?}")),
    }
}

fn alone(c: &Case, method: Method) -> Result<Vec<u64>, String> {
    alone_problem(&c.problem(), method)
}

/// `p` solved by itself with a fresh workspace, as bits.
fn alone_problem(p: &Problem<'_>, method: Method) -> Result<Vec<u64>, String> {
    let d = p.mean.len();
    let mut ws = Workspace::new(d);
    let (mut m, mut f) = (vec![0.0; d], vec![0.0; d * d]);
    let r = solve_into(p, method, &mut ws, &mut m, &mut f);
    bits(&r, &m, &f)
}

/// `K` random cases solved together equal each solved alone, for every method; `cases` groups
/// of mostly equal dimensions (the batch's case), sometimes mixed, some lanes invalid.
fn check_group<const K: usize>(seed: u64, cases: u64) {
    let mut r = rng::stream(seed, Purpose::Testing, 1);
    // Reused workspaces (of whatever dimension came before), as in the batch.
    let mut ws: [Workspace; K] = std::array::from_fn(|_| Workspace::new(3));
    for t in 0..cases {
        let d0 = pick(&mut r, 1, 17usize + 1);
        let group: [Case; K] = std::array::from_fn(|k| {
            let d = if pick(&mut r, 0, 4) == 0 {
                pick(&mut r, 1, 17usize + 1)
            } else {
                d0
            };
            random_case(d, K as u64 * t + k as u64)
        });
        let problems = group.each_ref().map(Case::problem);
        for method in METHODS {
            let mut means = group.each_ref().map(|c| vec![0.0; c.d]);
            let mut factors = group.each_ref().map(|c| vec![0.0; c.d * c.d]);
            let results = solve_group_into(
                problems.each_ref(),
                method,
                ws.each_mut(),
                means.each_mut().map(Vec::as_mut_slice),
                factors.each_mut().map(Vec::as_mut_slice),
            );
            for k in 0..K {
                assert_eq!(
                    bits(&results[k], &means[k], &factors[k]),
                    alone(&group[k], method),
                    "group of {K} number {t}, lane {k} (d = {}), {method:?}",
                    group[k].d
                );
            }
        }
    }
}

#[test]
fn a_pair_solves_bit_identically_to_two_single_solves() {
    check_group::<2>(7, 3000);
}

#[test]
fn a_group_of_four_solves_bit_identically_to_four_single_solves() {
    check_group::<4>(17, 1500);
}

#[test]
fn a_group_of_eight_solves_bit_identically_to_eight_single_solves() {
    check_group::<8>(27, 800);
}

/// `K` random symmetric matrices (sometimes with exact zeros, scaled far, or a NaN) decomposed
/// together equal each decomposed alone.
fn check_eigen_group<const K: usize>(seed: u64, cases: usize) {
    let mut r = rng::stream(seed, Purpose::Testing, 0);
    for t in 0..cases {
        let d = pick(&mut r, 1, 8usize + 1);
        let mut mats: [Vec<f64>; K] = std::array::from_fn(|_| vec![0.0; d * d]);
        for a in &mut mats {
            let scale = [1.0, 1e-150, 1e150, 1e-310][pick(&mut r, 0, 4)];
            for i in 0..d {
                for j in 0..=i {
                    let x = if pick(&mut r, 0, 4) == 0 {
                        0.0
                    } else {
                        normal(&mut r) * scale
                    };
                    a[i * d + j] = x;
                    a[j * d + i] = x;
                }
            }
        }
        if t % 50 == 0 {
            mats[K - 1][0] = f64::NAN;
        }
        let mut etas: [Vec<f64>; K] = std::array::from_fn(|_| vec![0.0; d]);
        let mut vecs: [Vec<f64>; K] = std::array::from_fn(|_| vec![0.0; d * d]);
        let ok = sym_eigen_group(
            d,
            mats.each_ref().map(Vec::as_slice),
            etas.each_mut().map(Vec::as_mut_slice),
            vecs.each_mut().map(Vec::as_mut_slice),
        );
        for j in 0..K {
            let (mut es, mut vs) = (vec![0.0; d], vec![0.0; d * d]);
            let ok_single = sym_eigen(d, &mats[j], &mut es, &mut vs);
            assert_eq!(ok[j], ok_single, "group of {K}, case {t}, matrix {j}");
            if ok_single {
                let b = |x: &[f64]| x.iter().map(|y| y.to_bits()).collect::<Vec<_>>();
                assert_eq!(
                    b(&etas[j]),
                    b(&es),
                    "group of {K}, case {t}, matrix {j}: eigenvalues"
                );
                assert_eq!(
                    b(&vecs[j]),
                    b(&vs),
                    "group of {K}, case {t}, matrix {j}: eigenvectors"
                );
            }
        }
    }
}

#[test]
fn sym_eigen_of_a_pair_is_bit_identical_to_two_single_calls() {
    check_eigen_group::<2>(8, 4000);
}

#[test]
fn sym_eigen_of_a_group_of_four_is_bit_identical_to_four_single_calls() {
    check_eigen_group::<4>(18, 2000);
}

#[test]
fn sym_eigen_of_a_group_of_eight_is_bit_identical_to_eight_single_calls() {
    check_eigen_group::<8>(28, 1000);
}

/// Cases laid out as a batch's rows: means, stds, gradients and dense Hessians.
#[derive(Default)]
struct Rows {
    mean: Vec<f64>,
    std: Vec<f64>,
    grad: Vec<f64>,
    hess: Vec<f64>,
}

impl Rows {
    fn push(&mut self, c: &Case) {
        self.mean.extend(&c.mean);
        self.std.extend(&c.std);
        self.grad.extend(&c.grad);
        self.hess.extend(c.hess_dense());
    }

    fn batch(&self, d: usize) -> Batch<'_> {
        Batch {
            dim: d,
            mean: &self.mean,
            std: &self.std,
            grad: &self.grad,
            hess: Some(&self.hess),
            delta: 2.0,
            min_entropy: -6.0,
        }
    }
}

#[test]
fn grouped_batch_is_bit_identical_to_one_by_one_batch() {
    let mut r = rng::stream(9, Purpose::Testing, 0);
    for t in 0..60u64 {
        let d = pick(&mut r, 1, 17usize + 1);
        let n = [1, 2, 3, 4, 5, 7, 64, 66][t as usize % 8];
        // Invalid states only in some batches, so most batches compare full answers.
        let with_errors = t % 3 == 0;
        let mut rows = Rows::default();
        for k in 0..n as u64 {
            let seed = 1000 * t + k;
            let c = if with_errors {
                random_case(d, seed)
            } else {
                let kind = [
                    HessKind::Concave,
                    HessKind::Indefinite,
                    HessKind::Diagonal,
                    HessKind::Zero,
                ][k as usize % 4];
                gen_case(d, seed, kind)
            };
            rows.push(&c);
        }
        let batch = rows.batch(d);
        for method in METHODS {
            let (mut a, mut b) = (BatchSolution::default(), BatchSolution::default());
            let ra = solve_batch_into(&batch, method, &mut a);
            let rb = solve_batch_into_one_by_one(&batch, method, &mut b);
            // Compared as text: an error may carry a NaN.
            assert_eq!(
                format!("{ra:?}"),
                format!("{rb:?}"),
                "batch {t} (d = {d}, n = {n}), {method:?}"
            );
            if ra.is_ok() {
                let bits = |x: &BatchSolution| {
                    x.mean
                        .iter()
                        .chain(&x.factor)
                        .map(|y| y.to_bits())
                        .collect::<Vec<_>>()
                };
                assert_eq!(bits(&a), bits(&b), "batch {t}, {method:?}");
                assert_eq!(a.stats, b.stats, "batch {t}, {method:?}");
            }
        }
    }
}

/// A batch's workspaces go back to their thread when its tasks end and serve the next batch,
/// of any dimension, also after a state that failed halfway: every answer (or the error, and
/// the state it names) still equals solving that state alone with a fresh workspace.
#[test]
fn workspaces_kept_between_batches_change_no_answer() {
    let pools = [1, 2].map(|t| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(t)
            .build()
            .unwrap()
    });
    let mut r = rng::stream(11, Purpose::Testing, 0);
    for t in 0..48u64 {
        // Dimensions change from batch to batch (33 is above the size kept), n up to 40.
        let d = [6, 17, 1, 6, 3, 33, 6, 2][t as usize % 8];
        let n = pick(&mut r, 1, 41);
        let mut rows = Rows::default();
        for k in 0..n as u64 {
            let seed = 5000 * t + k;
            // One state in about twelve is made invalid or infeasible.
            let c = if pick(&mut r, 0, 12) == 0 {
                random_case(d, seed)
            } else {
                gen_case(d, seed, KINDS[k as usize % KINDS.len()])
            };
            rows.push(&c);
        }
        let batch = rows.batch(d);
        for method in METHODS {
            let want: Vec<_> = (0..n)
                .map(|k| alone_problem(&batch.state(k), method))
                .collect();
            let mut out = BatchSolution::default();
            let got = pools[t as usize % 2].install(|| solve_batch_into(&batch, method, &mut out));
            match (got, want.iter().position(|w| w.is_err())) {
                (Ok(()), None) => {
                    for k in 0..n {
                        let b = bits(&Ok(out.stats[k]), out.mean_of(k), out.factor_of(k));
                        assert_eq!(b, want[k], "batch {t} (d = {d}), state {k}, {method:?}");
                    }
                }
                (Err(ExploreError::InState { state, source }), Some(first)) => {
                    assert_eq!(state, first, "batch {t}, {method:?}");
                    assert_eq!(Err(format!("{:?}", *source)), want[first], "batch {t}");
                }
                (got, first) => panic!("batch {t}, {method:?}: {got:?}, first failing {first:?}"),
            }
        }
    }
}

/// Whether this kernel refuses an allocation larger than its memory (Linux's default
/// heuristic overcommit, or strict accounting); with `vm.overcommit_memory = 1` it would grant
/// the address space and the zero fill would meet the OOM killer instead.
fn refuses_huge_allocations() -> bool {
    std::fs::read_to_string("/proc/sys/vm/overcommit_memory").is_ok_and(|m| m.trim() != "1")
}

#[test]
fn a_batch_whose_factors_cannot_be_allocated_is_an_error_not_an_abort() {
    if !refuses_huge_allocations() {
        eprintln!("skipped: this kernel grants any allocation (vm.overcommit_memory = 1)");
        return;
    }
    // One state of d = 400 000: 3.2 MB of input, a 1.28 TB factor.
    let d = 400_000;
    let (m, s, g) = (vec![0.0; d], vec![1.0; d], vec![1.0; d]);
    let batch = Batch {
        dim: d,
        mean: &m,
        std: &s,
        grad: &g,
        hess: None,
        delta: 2.0,
        min_entropy: -6.0,
    };
    let mut out = BatchSolution::default();
    match solve_batch_into(&batch, Method::Oac, &mut out) {
        Err(ExploreError::OutOfMemory { bytes }) => assert_eq!(bytes, d * d * 8),
        other => panic!("{:?}", other.map(|_| "solved")),
    }
}
