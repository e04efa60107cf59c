//! Batched solves over many states (rows of matrices), parallel with rayon.
//!
//! Each state is solved independently from its own inputs, so results are bit-identical for
//! any number of threads.
//!
//! Layout: `N` states of dimension `d`, row-major: means, stds and grads are `N×d`, Hessians
//! `N×d×d` (state `k`'s Hessian is `hess[k·d·d..(k+1)·d·d]`, itself row-major). The answer holds
//! `N×d` means, `N×d×d` factors (`Σ_k = L_k L_kᵀ`) and `N` [`Stats`].

use super::{ExploreError, Field, Method, Problem, Stats, Workspace, solve_into, solve_pair_into};
use rayon::prelude::*;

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
/// already has the right size, apart from two [`Workspace`]s per rayon task). On error — the
/// failing state with the lowest index, whatever the thread count — `out` is unspecified.
///
/// States are taken two at a time, so that their eigendecompositions can overlap in the core
/// (each answer is bit-identical to [`solve_into`]'s on that state alone).
pub fn solve_batch_into(
    batch: &Batch<'_>,
    method: Method,
    out: &mut BatchSolution,
) -> Result<(), ExploreError> {
    solve_batch_impl(batch, method, out, true)
}

/// [`solve_batch_into`] one state at a time (the path before pairing; for benchmarks and the
/// bit-identity test).
#[doc(hidden)]
pub fn solve_batch_into_one_by_one(
    batch: &Batch<'_>,
    method: Method,
    out: &mut BatchSolution,
) -> Result<(), ExploreError> {
    solve_batch_impl(batch, method, out, false)
}

fn solve_batch_impl(
    batch: &Batch<'_>,
    method: Method,
    out: &mut BatchSolution,
    paired: bool,
) -> Result<(), ExploreError> {
    let n = batch.check()?;
    let d = batch.dim;
    out.dim = d;
    out.mean.resize(n * d, 0.0);
    // The factors can be far larger than the inputs (`n·d·d` against `n·d` without a
    // Hessian): a failed allocation is an error, not an abort.
    super::resize_blocks(&mut out.factor, n, d)?;
    out.stats.resize(n, placeholder());
    let run = if paired {
        out.mean
            .par_chunks_mut(2 * d)
            .zip(out.factor.par_chunks_mut(2 * d * d))
            .zip(out.stats.par_chunks_mut(2))
            .enumerate()
            .try_for_each_init(
                || (Workspace::new(d), Workspace::new(d)),
                |(ws0, ws1), (k, ((mean, factor), stats))| {
                    if let ([s0, s1], true) = (&mut *stats, mean.len() == 2 * d) {
                        let (m0, m1) = mean.split_at_mut(d);
                        let (f0, f1) = factor.split_at_mut(d * d);
                        let [r0, r1] = solve_pair_into(
                            [&batch.state(2 * k), &batch.state(2 * k + 1)],
                            method,
                            [ws0, ws1],
                            [m0, m1],
                            [f0, f1],
                        );
                        *s0 = r0?;
                        *s1 = r1?;
                    } else {
                        stats[0] = solve_into(&batch.state(2 * k), method, ws0, mean, factor)?;
                    }
                    Ok::<(), ExploreError>(())
                },
            )
    } else {
        out.mean
            .par_chunks_mut(d)
            .zip(out.factor.par_chunks_mut(d * d))
            .zip(out.stats.par_iter_mut())
            .enumerate()
            .try_for_each_init(
                || Workspace::new(d),
                |ws, (k, ((mean, factor), stats))| {
                    *stats = solve_into(&batch.state(k), method, ws, mean, factor)?;
                    Ok::<(), ExploreError>(())
                },
            )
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
