//! Batched solves over many states (rows of matrices), parallel with rayon.
//!
//! Each state is solved independently from its own inputs, so results are bit-identical for
//! any number of threads.
//!
//! Layout: `N` states of dimension `d`, row-major: means, stds and grads are `N×d`, Hessians
//! `N×d×d` (state `k`'s Hessian is `hess[k·d·d..(k+1)·d·d]`, itself row-major). The answer holds
//! `N×d` means, `N×d×d` factors (`Σ_k = L_k L_kᵀ`) and `N` [`Stats`].

use super::{ExploreError, Field, Method, Problem, Stats, Workspace, solve_group_into, solve_into};
use rayon::prelude::*;
use std::cell::RefCell;

/// Many states sharing `δ` and `ε`.
#[derive(Clone, Copy, Debug)]
pub struct Batch<'a> {
    /// `d`, the action dimension.
    pub dim: usize,
    /// `μ_T`, `N×d`.
    pub mean: &'a [f64],
    /// `σ`, `N×d`.
    pub std: &'a [f64],
    /// `h`, `N×d`.
    pub grad: &'a [f64],
    /// `H`, `N×d×d`, or `None` for the linear model.
    pub hess: Option<&'a [f64]>,
    /// `δ > 0`.
    pub delta: f64,
    /// `ε` (OAC2 only).
    pub min_entropy: f64,
}

impl<'a> Batch<'a> {
    /// `N`, the number of states (`mean.len() / dim`).
    pub fn len(&self) -> usize {
        self.mean.len().checked_div(self.dim).unwrap_or(0)
    }

    /// Whether there are no states.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// State `k` as a single problem (panics if `k ≥ len()` or the lengths are inconsistent;
    /// [`solve_batch`] checks them first).
    pub fn state(&self, k: usize) -> Problem<'a> {
        let d = self.dim;
        Problem {
            mean: &self.mean[k * d..(k + 1) * d],
            std: &self.std[k * d..(k + 1) * d],
            grad: &self.grad[k * d..(k + 1) * d],
            hess: self.hess.map(|h| &h[k * d * d..(k + 1) * d * d]),
            delta: self.delta,
            min_entropy: self.min_entropy,
        }
    }

    fn check(&self) -> Result<usize, ExploreError> {
        let d = self.dim;
        if d == 0 {
            return Err(ExploreError::ZeroDimension);
        }
        let n = self.mean.len() / d;
        let want = |field, got: usize, expected: usize| {
            if got == expected {
                Ok(())
            } else {
                Err(ExploreError::WrongLength {
                    field,
                    expected,
                    got,
                })
            }
        };
        want(Field::Mean, self.mean.len(), n * d)?;
        want(Field::Std, self.std.len(), n * d)?;
        want(Field::Grad, self.grad.len(), n * d)?;
        if let Some(h) = self.hess {
            want(Field::Hess, h.len(), n * d * d)?;
        }
        Ok(n)
    }
}

/// The answers for a batch; reuse one across calls to [`solve_batch_into`] to avoid allocation.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BatchSolution {
    /// `d`.
    pub dim: usize,
    /// `μ_E`, `N×d`.
    pub mean: Vec<f64>,
    /// `L`, `N×d×d` (each row-major, `Σ = L Lᵀ`).
    pub factor: Vec<f64>,
    /// Per-state multipliers, KL, entropy, objective, method used.
    pub stats: Vec<Stats>,
}

impl BatchSolution {
    /// `N`.
    pub fn len(&self) -> usize {
        self.stats.len()
    }

    /// Whether there are no states.
    pub fn is_empty(&self) -> bool {
        self.stats.is_empty()
    }

    /// State `k`'s mean `μ_E` (length `d`).
    pub fn mean_of(&self, k: usize) -> &[f64] {
        &self.mean[k * self.dim..(k + 1) * self.dim]
    }

    /// State `k`'s factor `L` (row-major `d×d`).
    pub fn factor_of(&self, k: usize) -> &[f64] {
        let dd = self.dim * self.dim;
        &self.factor[k * dd..(k + 1) * dd]
    }
}

/// Solves every state of `batch` in parallel (allocating the answer).
pub fn solve_batch(batch: &Batch<'_>, method: Method) -> Result<BatchSolution, ExploreError> {
    let mut out = BatchSolution::default();
    solve_batch_into(batch, method, &mut out)?;
    Ok(out)
}

/// Solves every state of `batch` in parallel into `out` (resized; no allocation when `out`
/// already has the right size, apart from [`GROUP`] [`Workspace`]s per rayon task). On error —
/// the failing state with the lowest index, whatever the thread count — `out` is unspecified.
///
/// Each worker takes states in groups of up to [`GROUP`], so that their Cholesky factorisations,
/// eigendecompositions and root searches overlap in the core (each answer is bit-identical to
/// [`solve_into`]'s on that state alone; a group is smaller when the batch is too small to give
/// every thread its groups).
pub fn solve_batch_into(
    batch: &Batch<'_>,
    method: Method,
    out: &mut BatchSolution,
) -> Result<(), ExploreError> {
    solve_batch_impl(batch, method, out, GROUP)
}

/// [`solve_batch_into`] one state at a time (the path before grouping; for benchmarks and the
/// bit-identity test).
#[doc(hidden)]
pub fn solve_batch_into_one_by_one(
    batch: &Batch<'_>,
    method: Method,
    out: &mut BatchSolution,
) -> Result<(), ExploreError> {
    solve_batch_impl(batch, method, out, 1)
}

/// The largest group [`solve_batch_into`] gives a worker. Eight rotation chains in flight keep
/// a core's floating-point units busier than four or two: a batch of 256 OAC2 states at d = 6
/// took 274 / 291 / 332 µs on one Zen 5 thread in groups of 8 / 4 / 2 (sixteen: 282), against
/// 401 one by one (docs/performance-history.md).
pub const GROUP: usize = 8;

fn solve_batch_impl(
    batch: &Batch<'_>,
    method: Method,
    out: &mut BatchSolution,
    largest_group: usize,
) -> Result<(), ExploreError> {
    let n = batch.check()?;
    let d = batch.dim;
    out.dim = d;
    out.mean.resize(n * d, 0.0);
    // The factors can be far larger than the inputs (`n·d·d` against `n·d` without a
    // Hessian): a failed allocation is an error, not an abort.
    super::resize_blocks(&mut out.factor, n, d)?;
    out.stats.resize(n, placeholder());
    // Groups only as large as leave every thread a group (which group a state falls in changes
    // no bit of its answer).
    let threads = rayon::current_num_threads();
    let group = [GROUP, 4, 2]
        .into_iter()
        .find(|&k| k <= largest_group && n >= k * threads)
        .unwrap_or(1);
    let run = match group {
        GROUP => solve_in_groups::<GROUP>(batch, method, out),
        4 => solve_in_groups::<4>(batch, method, out),
        2 => solve_in_groups::<2>(batch, method, out),
        _ => solve_in_groups::<1>(batch, method, out),
    };
    if run.is_ok() {
        return Ok(());
    }
    // Which state failed first is decided sequentially, so the error is deterministic.
    let mut ws = Workspace::new(d);
    let mut mean = vec![0.0; d];
    let mut factor = vec![0.0; d * d];
    for k in 0..n {
        if let Err(e) = solve_into(&batch.state(k), method, &mut ws, &mut mean, &mut factor) {
            return Err(ExploreError::InState {
                state: k,
                source: Box::new(e),
            });
        }
    }
    // Not reached: a state's answer depends only on its inputs.
    run
}

/// Every state of `batch` into `out` (sized already), `K` states to a rayon task: a whole group
/// through [`solve_group_into`] (`K > 1`), the rest one by one. The first error met, if any.
fn solve_in_groups<const K: usize>(
    batch: &Batch<'_>,
    method: Method,
    out: &mut BatchSolution,
) -> Result<(), ExploreError> {
    let d = batch.dim;
    out.mean
        .par_chunks_mut(K * d)
        .zip(out.factor.par_chunks_mut(K * d * d))
        .zip(out.stats.par_chunks_mut(K))
        .enumerate()
        .try_for_each_init(
            || Lent::<K>::new(d),
            |lent, (t, ((mean, factor), stats))| {
                let ws = &mut lent.0;
                let first = t * K;
                if K > 1 && stats.len() == K {
                    let mut means = mean.chunks_exact_mut(d);
                    let mut factors = factor.chunks_exact_mut(d * d);
                    let results = solve_group_into(
                        core::array::from_fn(|k| batch.state(first + k)).each_ref(),
                        method,
                        ws.each_mut(),
                        core::array::from_fn(|_| means.next().unwrap_or_default()),
                        core::array::from_fn(|_| factors.next().unwrap_or_default()),
                    );
                    for (s, r) in stats.iter_mut().zip(results) {
                        *s = r?;
                    }
                } else {
                    let blocks = mean.chunks_mut(d).zip(factor.chunks_mut(d * d));
                    for (k, (s, (m, f))) in stats.iter_mut().zip(blocks).enumerate() {
                        *s = solve_into(&batch.state(first + k), method, &mut ws[0], m, f)?;
                    }
                }
                Ok::<(), ExploreError>(())
            },
        )
}

thread_local! {
    /// The workspaces a thread's finished batch tasks gave back, for its next task.
    static SPARE: RefCell<Vec<Workspace>> = const { RefCell::new(Vec::new()) };
}

/// Workspaces kept for later tasks only up to this dimension (≈ 30 KB each at 32), so that a
/// thread holds at most [`GROUP`] small ones and never the memory of a large batch.
const KEEP_MAX_DIM: usize = 32;

/// `K` workspaces lent to one rayon task (a piece of a batch) by its thread and given back
/// when the task ends: rayon cuts a batch into several tasks per thread, and building eight
/// workspaces took 2.7 µs on a Zen 3 (fourteen allocations each) against 1.2 µs per state
/// solved on two threads, so a batch of 256 spent ≈ 7 % of its time allocating. A workspace's
/// contents never reach an answer ([`Workspace`]), and a solve resizes one of another
/// dimension first, so which workspace a task gets changes no bit.
struct Lent<const K: usize>([Workspace; K]);

impl<const K: usize> Lent<K> {
    fn new(d: usize) -> Self {
        let spare = |s: &mut Vec<Workspace>| s.pop().unwrap_or_else(|| Workspace::new(d));
        // `try_with` fails only while the thread is being torn down: then allocate.
        let lent = SPARE
            .try_with(|s| core::array::from_fn(|_| spare(&mut s.borrow_mut())))
            .unwrap_or_else(|_| core::array::from_fn(|_| Workspace::new(d)));
        Lent(lent)
    }
}

impl<const K: usize> Drop for Lent<K> {
    fn drop(&mut self) {
        let _ = SPARE.try_with(|s| {
            let mut s = s.borrow_mut();
            for ws in &mut self.0 {
                if ws.dim <= KEEP_MAX_DIM && s.len() < GROUP {
                    s.push(std::mem::take(ws));
                }
            }
        });
    }
}

fn placeholder() -> Stats {
    Stats {
        method_used: super::MethodUsed::Oac,
        concave: false,
        lambda: 0.0,
        omega: 0.0,
        kl: 0.0,
        entropy: 0.0,
        objective: 0.0,
        fallback: None,
    }
}
