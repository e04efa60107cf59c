//! OAC and OAC2 per state at d ∈ {3, 6, 8, 17}, single state and a batch of 256 on one
//! thread, with ratios against baselines measured in the same run: one faer symmetric
//! eigendecomposition of the same size, and the previous OAC2 path (cyclic Jacobi
//! eigendecomposition, d ≤ 6). Goal: OAC2 ≤ 2 µs per state at d = 6 on one core.
//!
//! (Session 3 compared the solver with a frozen copy of its previous version, `_old` rows; the
//! copy is in git history at commit 991321c, `benches/explore_old/`.)
//! Each batch also runs one state at a time (`…/batch256_1thread_one_by_one`, the path before
//! states were grouped), for a grouped/one-by-one ratio.
//!
//! `cargo bench --bench explore -- --warm-up-time 1 --measurement-time 3`
//! (`OAC2_EXPLORE_TABLE=0`: criterion only)

use criterion::{BenchmarkId, Criterion, Throughput};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::evd::{ComputeEigenvectors, self_adjoint_evd, self_adjoint_evd_scratch};
use faer::{Col, Mat, Par};
use oac2::explore::jacobi::{JACOBI_MAX_DIM, jacobi_eigen};
use oac2::explore::symeig::{SMALL_MAX_DIM, sym_eigen};
use oac2::explore::{
    Batch, BatchSolution, EigenSolver, Method, Oac2Mode, Problem, Workspace, solve_batch_into,
    solve_batch_into_one_by_one, solve_into,
};
use oac2::rng::{self, Purpose};
use std::hint::black_box;
use std::time::Instant;

const DIMS: [usize; 4] = [3, 6, 8, 17];
const BATCH: usize = 256;

/// `n` states of dimension `d`: SAC-like stds, full Hessians, concave ones for Paper mode
/// (so the second-order solve runs) and indefinite ones for TrustRegion.
struct Inputs {
    d: usize,
    mean: Vec<f64>,
    std: Vec<f64>,
    grad: Vec<f64>,
    concave: Vec<f64>,
    indefinite: Vec<f64>,
}

fn inputs(d: usize, n: usize) -> Inputs {
    let mut r = rng::stream(7, Purpose::Testing, d as u64);
    let mut v = |lo: f64, hi: f64| rng::uniform(&mut r, lo, hi);
    let mean = (0..n * d).map(|_| v(-1.0, 1.0)).collect();
    let std = (0..n * d).map(|_| v(0.05, 1.0)).collect();
    let grad = (0..n * d).map(|_| v(-2.0, 2.0)).collect();
    let mut concave = vec![0.0; n * d * d];
    let mut indefinite = vec![0.0; n * d * d];
    for k in 0..n {
        // H = −(B Bᵀ + 0.1 I) and H = B + Bᵀ for a random B.
        let b: Vec<f64> = (0..d * d).map(|_| v(-1.0, 1.0)).collect();
        for i in 0..d {
            for j in 0..d {
                let bbt: f64 = (0..d).map(|l| b[i * d + l] * b[j * d + l]).sum();
                concave[k * d * d + i * d + j] = -bbt - if i == j { 0.1 } else { 0.0 };
                indefinite[k * d * d + i * d + j] = b[i * d + j] + b[j * d + i];
            }
        }
    }
    Inputs {
        d,
        mean,
        std,
        grad,
        concave,
        indefinite,
    }
}

fn cases(inp: &Inputs) -> [(&'static str, Method, &[f64]); 4] {
    [
        ("oac", Method::Oac, &inp.indefinite),
        ("oac2_paper", Method::Oac2(Oac2Mode::Paper), &inp.concave),
        (
            "oac2_paper_nonconcave",
            Method::Oac2(Oac2Mode::Paper),
            &inp.indefinite,
        ),
        (
            "oac2_trust_region",
            Method::Oac2(Oac2Mode::TrustRegion),
            &inp.indefinite,
        ),
    ]
}

fn problem<'a>(inp: &'a Inputs, hess: &'a [f64], k: usize) -> Problem<'a> {
    let d = inp.d;
    Problem {
        mean: &inp.mean[k * d..(k + 1) * d],
        std: &inp.std[k * d..(k + 1) * d],
        grad: &inp.grad[k * d..(k + 1) * d],
        hess: Some(&hess[k * d * d..(k + 1) * d * d]),
        delta: 23.53,
        min_entropy: -6.0,
    }
}

/// The baseline: one faer symmetric eigendecomposition (values and vectors) of a `d×d` matrix.
struct Evd {
    a: Mat<f64>,
    u: Mat<f64>,
    s: Col<f64>,
    mem: MemBuffer,
}

impl Evd {
    fn new(inp: &Inputs) -> Evd {
        let d = inp.d;
        Evd {
            a: Mat::from_fn(d, d, |i, j| inp.indefinite[i * d + j]),
            u: Mat::zeros(d, d),
            s: Col::zeros(d),
            mem: MemBuffer::new(self_adjoint_evd_scratch::<f64>(
                d,
                ComputeEigenvectors::Yes,
                Par::Seq,
                Default::default(),
            )),
        }
    }

    fn run(&mut self) {
        self_adjoint_evd(
            black_box(self.a.as_ref()),
            self.s.as_diagonal_mut(),
            Some(self.u.as_mut()),
            Par::Seq,
            MemStack::new(&mut self.mem),
            Default::default(),
        )
        .unwrap();
    }
}

/// CPU time of this thread in ns (Linux `schedstat`: time actually on a CPU, so other jobs on
/// a shared machine do not inflate it); wall time where unavailable.
fn cpu_ns() -> f64 {
    static START: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
    match std::fs::read_to_string("/proc/thread-self/schedstat") {
        Ok(s) => s
            .split_whitespace()
            .next()
            .and_then(|x| x.parse::<f64>().ok())
            .unwrap_or(0.0),
        Err(_) => START.get_or_init(Instant::now).elapsed().as_nanos() as f64,
    }
}

/// Median over 9 runs of the CPU time per call, in ns.
fn ns_per_call(mut f: impl FnMut()) -> f64 {
    let mut reps = 1usize;
    loop {
        let t = cpu_ns();
        for _ in 0..reps {
            f();
        }
        if cpu_ns() - t > 2e7 {
            break;
        }
        reps *= 2;
    }
    let mut runs: Vec<f64> = (0..9)
        .map(|_| {
            let t = cpu_ns();
            for _ in 0..reps {
                f();
            }
            (cpu_ns() - t) / reps as f64
        })
        .collect();
    runs.sort_by(f64::total_cmp);
    runs[4]
}

/// Quick timings printed as ratios to the eigendecomposition baseline of the same size.
fn ratios() {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    println!(
        "explore: CPU ns per state (single / batch of {BATCH} on a 1-thread pool), ratio to one faer EVD"
    );
    let mut goal = Vec::new();
    for d in DIMS {
        let inp = inputs(d, BATCH);
        let mut evd = Evd::new(&inp);
        let base = ns_per_call(|| evd.run());
        let (mut ja, mut jv) = (vec![0.0; d * d], vec![0.0; d * d]);
        let jac = ns_per_call(|| {
            ja.copy_from_slice(&inp.indefinite[..d * d]);
            black_box(jacobi_eigen(d, black_box(&mut ja), &mut jv));
        });
        let mut eta = vec![0.0; d];
        let small = (d <= SMALL_MAX_DIM).then(|| {
            ns_per_call(|| {
                black_box(sym_eigen(
                    d,
                    black_box(&inp.indefinite[..d * d]),
                    &mut eta,
                    &mut jv,
                ));
            })
        });
        print!(
            "  d = {d:2}: faer self_adjoint_evd {base:6.0} ns, cyclic Jacobi {jac:6.0} ns ({:4.2}× EVD)",
            jac / base
        );
        match small {
            Some(t) => println!(
                ", symeig (tridiagonal QL) {t:6.0} ns ({:4.2}× EVD)",
                t / base
            ),
            None => println!(),
        }
        let mut ws = Workspace::new(d);
        let mut ws_old = Workspace::new(d);
        ws_old.set_eigensolver(EigenSolver::Jacobi);
        let (mut m, mut f) = (vec![0.0; d], vec![0.0; d * d]);
        for (name, method, hess) in cases(&inp) {
            let mut k = 0;
            let single = ns_per_call(|| {
                k = (k + 1) % BATCH;
                black_box(
                    solve_into(&problem(&inp, hess, k), method, &mut ws, &mut m, &mut f).unwrap(),
                );
            });
            let batch = Batch {
                dim: d,
                mean: &inp.mean,
                std: &inp.std,
                grad: &inp.grad,
                hess: Some(hess),
                delta: 23.53,
                min_entropy: -6.0,
            };
            let mut out = BatchSolution::default();
            let per_state = pool
                .install(|| ns_per_call(|| solve_batch_into(&batch, method, &mut out).unwrap()))
                / BATCH as f64;
            print!(
                "    {name:22} {single:6.0} ns ({:5.2}× EVD)   batch {per_state:6.0} ns/state ({:5.2}× EVD)",
                single / base,
                per_state / base
            );
            if matches!(method, Method::Oac2(_)) && d <= JACOBI_MAX_DIM {
                let mut k = 0;
                let old = ns_per_call(|| {
                    k = (k + 1) % BATCH;
                    black_box(
                        solve_into(&problem(&inp, hess, k), method, &mut ws_old, &mut m, &mut f)
                            .unwrap(),
                    );
                });
                println!("   Jacobi path {old:6.0} ns (new/old {:4.2})", single / old);
                if d == 6 && name != "oac2_paper_nonconcave" {
                    goal.push((name, single, old));
                }
            } else {
                println!();
            }
        }
    }
    for (name, new, old) in goal {
        println!(
            "explore goal: d = 6 {name} {new:.0} ns per state (goal ≤ 2000 ns: {}), {:.2}× the Jacobi path measured in this run ({old:.0} ns)",
            if new <= 2000.0 { "met" } else { "not met" },
            new / old
        );
    }
}

fn benches(c: &mut Criterion) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    // Two threads, as `oac2.explore.solve` runs on a 2-core machine: the 1-thread line over
    // this one is the batch's scaling (the Python call is held against it, issue 15).
    let pool2 = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    for d in DIMS {
        let inp = inputs(d, BATCH);
        let mut g = c.benchmark_group(format!("explore_d{d}"));
        let mut evd = Evd::new(&inp);
        g.bench_function("faer_evd_baseline", |b| b.iter(|| evd.run()));
        let (mut ja, mut jv) = (vec![0.0; d * d], vec![0.0; d * d]);
        g.bench_function("jacobi_eigen", |b| {
            b.iter(|| {
                ja.copy_from_slice(&inp.indefinite[..d * d]);
                jacobi_eigen(d, black_box(&mut ja), &mut jv)
            })
        });
        if d <= SMALL_MAX_DIM {
            let mut eta = vec![0.0; d];
            g.bench_function("symeig", |b| {
                b.iter(|| sym_eigen(d, black_box(&inp.indefinite[..d * d]), &mut eta, &mut jv))
            });
        }
        let mut ws = Workspace::new(d);
        let (mut m, mut f) = (vec![0.0; d], vec![0.0; d * d]);
        for (name, method, hess) in cases(&inp) {
            g.throughput(Throughput::Elements(1));
            g.bench_function(BenchmarkId::new(name, "single"), |b| {
                let mut k = 0;
                b.iter(|| {
                    k = (k + 1) % BATCH;
                    solve_into(&problem(&inp, hess, k), method, &mut ws, &mut m, &mut f).unwrap()
                })
            });
            let batch = Batch {
                dim: d,
                mean: &inp.mean,
                std: &inp.std,
                grad: &inp.grad,
                hess: Some(hess),
                delta: 23.53,
                min_entropy: -6.0,
            };
            let mut out = BatchSolution::default();
            g.throughput(Throughput::Elements(BATCH as u64));
            g.bench_function(BenchmarkId::new(name, "batch256_1thread"), |b| {
                pool.install(|| b.iter(|| solve_batch_into(&batch, method, &mut out).unwrap()))
            });
            g.bench_function(BenchmarkId::new(name, "batch256_2threads"), |b| {
                pool2.install(|| b.iter(|| solve_batch_into(&batch, method, &mut out).unwrap()))
            });
            // The same batch one state at a time (no grouping), for a grouped/one-by-one ratio.
            g.bench_function(BenchmarkId::new(name, "batch256_1thread_one_by_one"), |b| {
                pool.install(|| {
                    b.iter(|| solve_batch_into_one_by_one(&batch, method, &mut out).unwrap())
                })
            });
        }
        g.finish();
    }
}

fn main() {
    // OAC2_EXPLORE_TABLE=0 skips the quick table (criterion only).
    if !std::env::var("OAC2_EXPLORE_TABLE").is_ok_and(|v| v == "0") {
        ratios();
    }
    let mut c = Criterion::default().configure_from_args();
    benches(&mut c);
    c.final_summary();
}
