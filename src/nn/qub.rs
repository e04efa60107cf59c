//! The critics' upper bound and its exact derivatives for exploration (DESIGN.md, "The
//! exploration maths"; OAC eq. 10 needs `h`, OAC2 eq. 14 needs `h` and `H`).
//!
//! For twin critics `Q1, Q2` (MLPs over `concat(obs, tanh(u))`, one output each), a batch of
//! observations `s_b` and pre-tanh actions `u_b`:
//!
//! ```text
//! Q_UB(s, u) = ½(Q1 + Q2) + β_UB · ½|Q1 − Q2|,   Q_i = Q_i(s, tanh u)
//! h_b = ∂Q_UB(s_b, u_b)/∂u_b           (d)
//! H_b = ∂²Q_UB(s_b, u_b)/∂u_b²         (d × d, symmetric)
//! ```
//!
//! computed exactly: forward-over-reverse on the tape gives each critic's gradient and Hessian
//! w.r.t. the squashed action `a = tanh u` (d tangent directions, one tangent sweep and one
//! reverse sweep per row block), and the chain rule through `tanh` is applied in f64.
//! For ReLU critics only the `tanh` contributes a second derivative and
//! `H_b = diag(g_b ⊙ tanh''(u_b))` with `g_b` the gradient w.r.t. the squashed action; smooth
//! critics (tanh, ELU, SiLU, softplus) give full Hessians. At a kink of `|Q1−Q2|` (`Q1 = Q2`)
//! the derivative of `|·|` is taken as 0.
//!
//! Work is split into fixed blocks of [`QUB_BLOCK_ROWS`] rows, run in parallel (rayon, by
//! halving the list of blocks). A block squashes its actions once ([`super::tanh`]), runs the
//! two critics as two rayon tasks (each gives one critic's value, gradient and Hessian w.r.t.
//! `u`), combines them in f64 into its own rows of the output by
//! `h = ½(g₁+g₂) + β_UB·½·sign(Q1−Q2)(g₁−g₂)` and likewise for `H` (`|·|''` is zero), and
//! checks its inputs and outputs are finite; so nothing but the final verdict runs on one
//! thread. Blocks and critics are independent, so results are bit-identical for any thread
//! count.
//!
//! Small batches (`B ≤` [`QUB_ROW_PATH_MAX_ROWS`]) of critics whose activations are all ReLU or
//! identity take a lean path instead: one job per (row, critic) runs the layers as
//! matrix–vector products straight over the weights ([`super::matvec`]; no tape, no
//! allocation once warmed up), skipping the columns of units a ReLU switched off in the
//! backward products. Called from outside the rayon pool it runs the first critic on the
//! calling thread and the second on a persistent partner thread ([`super::partner`]: a spin
//! hand-off of well under a microsecond, where a hand-off to the pool costs tens), or both
//! on the caller if the partner is taken; inside the pool its two critics go to rayon. Where a
//! critic runs changes no bits. It computes the same
//! derivatives (ReLU critics: `H_a = 0`, so `H = diag(g ⊙ tanh''(u))`), but its f32 sums run
//! in a different order than faer's matmuls: the two paths agree to rounding, not to the bit
//! (tested against each other). Each path on its own is bit-identical for any thread count.

use super::matvec::{self, Isa};
use super::partner;
use super::tanh::tanh_in_place;
use super::{Activation, Mlp, NnError, check_finite, check_finite_slice, mat_entries};
use crate::autodiff::{Real, Seed, Tape, Workspace};
use faer::MatRef;

/// Rows per parallel block (fixed: the split never depends on the pool size).
pub const QUB_BLOCK_ROWS: usize = 64;

/// Largest batch evaluated row by row by the lean matrix–vector path (critics with ReLU or
/// identity activations only); larger batches use the tape's matmuls, which reuse each weight
/// across rows.
pub const QUB_ROW_PATH_MAX_ROWS: usize = 1;

/// `Q_UB`, `h` and optionally `H` for a batch, all f64, row-major.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct QubOutput {
    /// Number of rows (states) `B`.
    pub batch: usize,
    /// Action dimension `d`.
    pub act_dim: usize,
    /// `Q_UB(s_b, u_b)`, `B` entries.
    pub value: Vec<f64>,
    /// `h`, `B × d` row-major.
    pub grad: Vec<f64>,
    /// `H`, `B` consecutive row-major `d × d` matrices; empty if not requested.
    pub hessian: Vec<f64>,
}

impl QubOutput {
    /// `h_b` (d entries).
    pub fn grad_row(&self, b: usize) -> &[f64] {
        &self.grad[b * self.act_dim..(b + 1) * self.act_dim]
    }

    /// `H_b` as a `d × d` view.
    ///
    /// # Panics
    /// If Hessians were not requested or `b ≥ batch`.
    pub fn hessian_of(&self, b: usize) -> MatRef<'_, f64> {
        let d = self.act_dim;
        MatRef::from_row_major_slice(&self.hessian[b * d * d..(b + 1) * d * d], d, d)
    }
}

/// One job's buffers: a workspace and one critic's results for one block of rows (f64).
#[derive(Default)]
struct Job<T: Real> {
    ws: Workspace<T>,
    q: Vec<f64>,
    g: Vec<f64>,
    /// Hessians w.r.t. `u`: `rows` row-major `d × d` matrices, or only their diagonals
    /// (`rows × d`) if `h_diagonal`.
    h: Vec<f64>,
    /// Whether every `H` is diagonal (the critic's `H_a` is structurally zero, as for ReLU
    /// critics): `h` then stores the diagonals only and the combine touches only those.
    h_diagonal: bool,
    /// Row path: per-layer pre-activations, the input row and two adjoint buffers.
    row: RowScratch<T>,
}

impl<T: Real> Job<T> {
    /// Entry `(i, j)` of row `r`'s Hessian (`d × d`).
    #[inline(always)]
    fn h_at(&self, r: usize, i: usize, j: usize, d: usize) -> f64 {
        if !self.h_diagonal {
            self.h[(r * d + i) * d + j]
        } else if i == j {
            self.h[r * d + i]
        } else {
            0.0
        }
    }
}

/// One block of rows: `tanh u` (shared by both critics), each critic's job, and whether the
/// block's inputs and combined outputs were all finite.
#[derive(Default)]
struct Block<T: Real> {
    /// `tanh u` of the block, row-major `rows × d`.
    a: Vec<f64>,
    jobs: [Job<T>; 2],
    inputs_finite: bool,
    outputs_finite: bool,
}

/// What every block of one [`QubEvaluator::evaluate`] call shares.
struct Call<'c, T: Real, U: Real> {
    critics: [&'c Mlp<T>; 2],
    obs: MatRef<'c, U>,
    u: MatRef<'c, f64>,
    half_beta: f64,
    hessian: bool,
    row_path: bool,
    block_rows: usize,
    isa: Isa,
}

#[derive(Default)]
struct RowScratch<T> {
    x: Vec<T>,
    z: Vec<Vec<T>>,
    bar: [Vec<T>; 2],
    active: Vec<usize>,
}

/// Evaluates `Q_UB`, `h`, `H` for batches, reusing its buffers across calls (keep one per
/// caller; nothing is allocated once warmed up for a given batch size).
#[derive(Default)]
pub struct QubEvaluator<T: Real> {
    blocks: Vec<Block<T>>,
    isa: Option<Isa>,
    tape_only: bool,
    one_thread: bool,
}

impl<T: Real> QubEvaluator<T> {
    pub fn new() -> Self {
        QubEvaluator {
            blocks: Vec::new(),
            isa: None,
            tape_only: false,
            one_thread: false,
        }
    }

    /// An evaluator whose row path, called from outside the rayon pool, runs both critics on
    /// the calling thread (the reference the two-core hand-off is tested and benchmarked
    /// against; same bits).
    pub fn one_thread() -> Self {
        QubEvaluator {
            one_thread: true,
            ..Self::new()
        }
    }

    /// An evaluator that always takes the tape's blocked path (the reference the row path is
    /// tested and benchmarked against).
    pub fn tape_only() -> Self {
        QubEvaluator {
            tape_only: true,
            ..Self::new()
        }
    }

    /// Whether a batch of `batch` rows for these critics takes the lean row path (see the
    /// module docs); otherwise the tape's blocked path.
    pub fn uses_row_path(q1: &Mlp<T>, q2: &Mlp<T>, batch: usize) -> bool {
        let pl = |q: &Mlp<T>| {
            q.activations()
                .iter()
                .all(|a| matches!(a, Activation::Relu | Activation::Identity))
        };
        (1..=QUB_ROW_PATH_MAX_ROWS).contains(&batch) && pl(q1) && pl(q2)
    }

    /// Fills `out` with `Q_UB`, `h` and (if `hessian`) `H` for every row.
    ///
    /// - `q1`, `q2`: critics with input width `obs_dim + d` (observation first) and one output.
    /// - `obs`: `B × obs_dim`, any layout, f32 or f64 (converted to `T`); `u`: `B × d` pre-tanh
    ///   actions (f64).
    /// - `beta_ub`: the optimism `β_UB` (paper: 4.66).
    ///
    /// Errors: shape mismatches, non-finite inputs or a non-finite result (naming the first
    /// offending entry). After an error the contents of `out` are unspecified.
    #[allow(clippy::too_many_arguments)]
    pub fn evaluate<U: Real>(
        &mut self,
        q1: &Mlp<T>,
        q2: &Mlp<T>,
        obs: MatRef<'_, U>,
        u: MatRef<'_, f64>,
        beta_ub: f64,
        hessian: bool,
        out: &mut QubOutput,
    ) -> Result<(), NnError> {
        let (b, obs_dim) = obs.shape();
        let d = u.ncols();
        for (i, q) in [q1, q2].into_iter().enumerate() {
            if q.out_dim() != 1 {
                return Err(NnError::CriticOutput {
                    index: i + 1,
                    out_dim: q.out_dim(),
                });
            }
            if q.in_dim() != obs_dim + d {
                return Err(NnError::Shape {
                    what: "critic input width (obs_dim + act_dim)",
                    expected: q.in_dim(),
                    got: obs_dim + d,
                });
            }
        }
        if u.nrows() != b {
            return Err(NnError::Shape {
                what: "rows of u (batch of obs)",
                expected: b,
                got: u.nrows(),
            });
        }
        if !beta_ub.is_finite() {
            return Err(NnError::NonFinite {
                what: "beta_ub",
                index: 0,
                value: beta_ub,
            });
        }
        out.batch = b;
        out.act_dim = d;
        out.value.resize(b, 0.0);
        out.grad.resize(b * d, 0.0);
        out.hessian.resize(if hessian { b * d * d } else { 0 }, 0.0);
        let row_path = !self.tape_only && Self::uses_row_path(q1, q2, b);
        let block_rows = if row_path { 1 } else { QUB_BLOCK_ROWS };
        let call = Call {
            critics: [q1, q2],
            obs,
            u,
            half_beta: 0.5 * beta_ub,
            hessian,
            row_path,
            block_rows,
            isa: *self.isa.get_or_insert_with(matvec::detect),
        };
        let nblocks = b.div_ceil(block_rows);
        if self.blocks.len() < nblocks {
            self.blocks.resize_with(nblocks, Block::default);
        }
        let blocks = &mut self.blocks[..nblocks];
        if row_path && rayon::current_thread_index().is_none() {
            // A few microseconds of work, called from outside the pool (the training loop):
            // handing a critic to a pool thread costs a wake-up and a wait on a latch, more
            // than the critic itself, so critic 2 goes to the partner thread (a spin
            // hand-off) while critic 1 runs here, each on its own core and L2.
            let one_thread = self.one_thread;
            blocks[0].run(
                &call,
                0,
                &mut out.value,
                &mut out.grad,
                &mut out.hessian,
                |c1, c2| {
                    if one_thread {
                        c1();
                        c2();
                    } else {
                        partner::join(c2, c1);
                    }
                },
            );
        } else {
            run_blocks(
                &call,
                blocks,
                0,
                &mut out.value,
                &mut out.grad,
                &mut out.hessian,
            );
        }
        // The fast per-block checks only say whether something is not finite; the full
        // checks name the first offending entry.
        if !blocks.iter().all(|bl| bl.inputs_finite) {
            check_finite("obs", mat_entries(obs))?;
            check_finite("u", mat_entries(u))?;
        }
        if !blocks.iter().all(|bl| bl.outputs_finite) {
            check_finite("Q_UB", out.value.iter().copied())?;
            check_finite("h", out.grad.iter().copied())?;
            check_finite("H", out.hessian.iter().copied())?;
        }
        Ok(())
    }
}

/// Runs `blocks` (consecutive, from row `first_row`) on the rayon pool by halving, each half's
/// outputs a disjoint part of `value`, `grad`, `hessian`. The split depends only on the number
/// of blocks, and every block computes the same bits wherever it runs.
fn run_blocks<T: Real, U: Real>(
    call: &Call<'_, T, U>,
    blocks: &mut [Block<T>],
    first_row: usize,
    value: &mut [f64],
    grad: &mut [f64],
    hessian: &mut [f64],
) {
    if let [block] = blocks {
        block.run(call, first_row, value, grad, hessian, |c1, c2| {
            rayon::join(c1, c2);
        });
        return;
    }
    if blocks.is_empty() {
        return;
    }
    let d = call.u.ncols();
    let half = blocks.len() / 2;
    let rows = half * call.block_rows;
    let (b1, b2) = blocks.split_at_mut(half);
    let (v1, v2) = value.split_at_mut(rows);
    let (g1, g2) = grad.split_at_mut(rows * d);
    let (h1, h2) = hessian.split_at_mut(if call.hessian { rows * d * d } else { 0 });
    rayon::join(
        || run_blocks(call, b1, first_row, v1, g1, h1),
        || run_blocks(call, b2, first_row + rows, v2, g2, h2),
    );
}

impl<T: Real> Block<T> {
    /// Both critics on this block's rows (`first_row ..`, as many as `value` has), run by
    /// `both(critic 1, critic 2)`, then combined into the block's part of the outputs.
    fn run<U: Real>(
        &mut self,
        call: &Call<'_, T, U>,
        first_row: usize,
        value: &mut [f64],
        grad: &mut [f64],
        hessian: &mut [f64],
        both: impl FnOnce(&mut (dyn FnMut() + Send), &mut (dyn FnMut() + Send)),
    ) {
        let rows = value.len();
        let d = call.u.ncols();
        let (obs, u) = (
            call.obs.subrows(first_row, rows),
            call.u.subrows(first_row, rows),
        );
        self.inputs_finite = all_finite(obs) && all_finite(u);
        self.outputs_finite = true;
        if !self.inputs_finite {
            return;
        }
        self.a.clear();
        self.a
            .extend((0..rows).flat_map(|r| (0..d).map(move |i| *u.get(r, i))));
        tanh_in_place(&mut self.a);
        let a = &self.a[..];
        let [j1, j2] = &mut self.jobs;
        // Each half's closure holds copies of everything it reads (no reference to `call`):
        // the partner thread then fetches them from the caller's stack in one hop instead of
        // following a chain of references, each a cache miss from the other core.
        let (row_path, isa, hessian_wanted) = (call.row_path, call.isa, call.hessian);
        let one = move |q: &Mlp<T>, job: &mut Job<T>| {
            if row_path {
                critic_row_dispatch(isa, q, obs, a, hessian_wanted, job);
            } else {
                critic_block(q, obs, a, hessian_wanted, job);
            }
        };
        let [q1, q2] = call.critics;
        let (jr1, jr2) = (&mut *j1, &mut *j2);
        both(&mut move || one(q1, jr1), &mut move || one(q2, jr2));
        combine(j1, j2, call.half_beta, d, value, grad, hessian);
        self.outputs_finite = check_finite_slice("Q_UB", value).is_ok()
            && check_finite_slice("h", grad).is_ok()
            && check_finite_slice("H", hessian).is_ok();
    }
}

/// Whether every entry of `m` is finite (no early exit: `0·v` is ±0 for finite `v`, NaN
/// otherwise).
fn all_finite<U: Real>(m: MatRef<'_, U>) -> bool {
    let mut acc = U::ZERO;
    for j in 0..m.ncols() {
        for i in 0..m.nrows() {
            acc += *m.get(i, j) * U::ZERO;
        }
    }
    acc.is_finite()
}

/// The critics' results combined per row (f64): `Q_UB = ½(Q₁+Q₂) + β_UB·½|Q₁−Q₂|`,
/// `h = w₁g₁ + w₂g₂` and `H = w₁H₁ + w₂H₂` with `w₁,₂ = ½ ± β_UB·½·sign(Q₁−Q₂)` (`|·|''` is
/// zero; `sign(0) = 0`).
fn combine<T: Real>(
    j1: &Job<T>,
    j2: &Job<T>,
    half_beta: f64,
    d: usize,
    value: &mut [f64],
    grad: &mut [f64],
    hessian: &mut [f64],
) {
    let dd = d * d;
    for (r, v) in value.iter_mut().enumerate() {
        let (a, c) = (j1.q[r], j2.q[r]);
        let diff = a - c;
        let s = if diff > 0.0 {
            1.0
        } else if diff < 0.0 {
            -1.0
        } else {
            0.0
        };
        *v = 0.5 * (a + c) + half_beta * diff.abs();
        let (w1, w2) = (0.5 + half_beta * s, 0.5 - half_beta * s);
        for i in 0..d {
            grad[r * d + i] = w1 * j1.g[r * d + i] + w2 * j2.g[r * d + i];
        }
        if hessian.is_empty() {
            continue;
        }
        let hr = &mut hessian[r * dd..(r + 1) * dd];
        if j1.h_diagonal && j2.h_diagonal {
            // Off the diagonal both terms are ±0 and one weight is positive (w1 + w2 = 1),
            // so the full sum would give +0 there too.
            hr.fill(0.0);
            for i in 0..d {
                hr[i * d + i] = w1 * j1.h[r * d + i] + w2 * j2.h[r * d + i];
            }
        } else {
            for i in 0..d {
                for j in 0..d {
                    hr[i * d + j] = w1 * j1.h_at(r, i, j, d) + w2 * j2.h_at(r, i, j, d);
                }
            }
        }
    }
}

/// One critic on one block of rows: `Q(s, tanh u)`, its gradient and (optionally) Hessian
/// w.r.t. `u`, into the job's f64 buffers (row-major).
///
/// The squashing is applied outside the tape, in f64, by the chain rule: with `a = tanh u`,
/// `∂Q/∂u_i = g_i t'_i` and `∂²Q/∂u_i∂u_j = t'_i (H_a)_{ij} t'_j + δ_ij g_i t''_i`, where
/// `g`, `H_a` are the tape's gradient and Hessian w.r.t. `a`, `t' = 1 − a²`,
/// `t'' = −2a(1 − a²)`. For ReLU critics `H_a` is structurally zero and never computed.
fn critic_block<T: Real, U: Real>(
    q: &Mlp<T>,
    obs: MatRef<'_, U>,
    a: &[f64],
    hessian: bool,
    job: &mut Job<T>,
) {
    let rows = obs.nrows();
    let d = a.len() / rows.max(1);
    let mut tape = Tape::with_workspace(std::mem::take(&mut job.ws));
    let s = tape.input(obs, false);
    let av = tape.input(MatRef::from_row_major_slice(a, rows, d), false);
    let x = tape.concat_cols(s, av);
    let out = q.on_tape(&mut tape, x, false).out;
    let res = if hessian {
        tape.backward_hvp(out, av, Seed::Basis)
    } else {
        tape.backward_hvp(out, av, Seed::Dirs { k: 0, data: &[] })
    };
    res.expect("the critic graph is well formed");
    job.q.clear();
    job.q.extend(tape.value(out).iter().map(|v| v.to_f64()));
    job.g.resize(rows * d, 0.0);
    let ga = tape.grad(av);
    let ga_at = |r: usize, i: usize| ga.map_or(0.0, |g| g[i * rows + r].to_f64());
    for r in 0..rows {
        for i in 0..d {
            let t = a[r * d + i];
            job.g[r * d + i] = ga_at(r, i) * (1.0 - t * t);
        }
    }
    if hessian {
        // Adjoint tangent of a: column i, block j, row r = (H_a)_r[i][j].
        let ha = tape.grad_tangent(av);
        job.h_diagonal = ha.is_none();
        job.h.clear();
        match ha {
            // `H_a` structurally zero: only the diagonals `g_i t''_i` (as `0 + g_i t''_i`,
            // the bits of the full formula below).
            None => job.h.extend((0..rows).flat_map(|r| {
                (0..d).map(move |i| {
                    let t = a[r * d + i];
                    0.0 + ga_at(r, i) * (-2.0 * t * (1.0 - t * t))
                })
            })),
            Some(ha) => {
                job.h.resize(rows * d * d, 0.0);
                for r in 0..rows {
                    let ar = &a[r * d..(r + 1) * d];
                    for i in 0..d {
                        let tpi = 1.0 - ar[i] * ar[i];
                        for j in 0..d {
                            let tpj = 1.0 - ar[j] * ar[j];
                            let mut h = tpi * ha[(i * d + j) * rows + r].to_f64() * tpj;
                            if i == j {
                                h += ga_at(r, i) * (-2.0 * ar[i] * tpi);
                            }
                            job.h[r * d * d + i * d + j] = h;
                        }
                    }
                }
            }
        }
    }
    job.ws = tape.into_workspace();
}

/// [`critic_row`] compiled for the widest instruction set the CPU has (same bits for all).
fn critic_row_dispatch<T: Real, U: Real>(
    isa: Isa,
    q: &Mlp<T>,
    obs: MatRef<'_, U>,
    a: &[f64],
    hessian: bool,
    job: &mut Job<T>,
) {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx512f,avx512vl,avx2,avx")]
        fn avx512<T: Real, U: Real>(
            isa: Isa,
            q: &Mlp<T>,
            obs: MatRef<'_, U>,
            a: &[f64],
            hessian: bool,
            job: &mut Job<T>,
        ) {
            critic_row(isa, q, obs, a, hessian, job)
        }
        #[target_feature(enable = "avx2,avx")]
        fn avx2<T: Real, U: Real>(
            isa: Isa,
            q: &Mlp<T>,
            obs: MatRef<'_, U>,
            a: &[f64],
            hessian: bool,
            job: &mut Job<T>,
        ) {
            critic_row(isa, q, obs, a, hessian, job)
        }
        match isa {
            // SAFETY: `matvec::detect` found AVX-512F on this CPU (the other features it
            // enables are implied by it).
            Isa::Avx512 => return unsafe { avx512(isa, q, obs, a, hessian, job) },
            // SAFETY: `matvec::detect` found AVX2 on this CPU.
            Isa::Avx2 => return unsafe { avx2(isa, q, obs, a, hessian, job) },
            Isa::Baseline => {}
        }
    }
    critic_row(isa, q, obs, a, hessian, job)
}

/// One critic on one row (ReLU / identity activations), by matrix–vector products: the same
/// results as [`critic_block`] up to the order of the f32 sums.
///
/// Forward `z_l = W_lᵀ h_{l−1} + b_l`, `h_l = act(z_l)`; reverse from `q̄ = 1`:
/// `z̄_l = h̄_l ⊙ act'(z_l)` (`relu'(0) = 0`, as on the tape), `h̄_{l−1} = W_l z̄_l`, and for the
/// first layer only the action rows, `ā = W_0[obs_dim.., :] z̄_0`. Piecewise-linear layers
/// have `H_a = 0`, so `∂²Q/∂u_i∂u_j = δ_ij g_i t''_i` (see [`critic_block`] for the chain rule).
#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn critic_row<T: Real, U: Real>(
    isa: Isa,
    q: &Mlp<T>,
    obs: MatRef<'_, U>,
    a: &[f64],
    hessian: bool,
    job: &mut Job<T>,
) {
    let (obs_dim, d) = (obs.ncols(), a.len());
    let sc = &mut job.row;
    sc.x.clear();
    sc.x.extend((0..obs_dim).map(|i| T::from_f64(obs.get(0, i).to_f64())));
    sc.x.extend(a.iter().map(|&a| T::from_f64(a)));
    let layers = q.layers();
    let acts = q.activations();
    if sc.z.len() < layers.len() {
        sc.z.resize_with(layers.len(), Vec::new);
    }
    let nl = layers.len();
    // With ≥ 2 hidden layers and one linear output, the last hidden layer's forward and
    // reverse share one pass over its weights (its output adjoint is the output weights).
    let fused = nl >= 3 && layers[nl - 1].out_dim() == 1 && acts[nl - 1] == Activation::Identity;
    let fwd_end = if fused { nl - 2 } else { nl };
    // Forward, keeping the pre-activations; `cur` holds the running activation.
    let [cur, next] = &mut sc.bar;
    cur.clear();
    cur.extend_from_slice(&sc.x);
    let act_into = |z: &[T], act: Activation, out: &mut Vec<T>| {
        out.clear();
        out.extend(z.iter().map(|&v| match act {
            Activation::Relu if v > T::ZERO => v,
            Activation::Relu => T::ZERO,
            _ => v,
        }));
    };
    for l in 0..fwd_end {
        let layer = &layers[l];
        let z = &mut sc.z[l];
        z.resize(layer.out_dim(), T::ZERO);
        matvec::dot_cols(isa, layer.weight(), cur, layer.bias(), z);
        act_into(z, acts[l], next);
        std::mem::swap(cur, next);
    }
    // Reverse: `cur` holds h̄_l, then z̄_l in place; `next` receives h̄_{l−1}.
    let rev_start = if fused {
        let (l, out_l) = (nl - 2, &layers[nl - 1]);
        let layer = &layers[l];
        let z = &mut sc.z[l];
        z.resize(layer.out_dim(), T::ZERO);
        next.resize(layer.in_dim(), T::ZERO);
        let relu = acts[l] == Activation::Relu;
        let (w, b) = (layer.weight(), layer.bias());
        matvec::dot_axpy_cols(isa, w, cur, b, relu, out_l.weight(), z, next);
        // `next` = h̄_{l−1}; the output from h_l.
        act_into(z, acts[l], cur);
        let mut qv = [T::ZERO];
        matvec::dot_cols(isa, out_l.weight(), cur, out_l.bias(), &mut qv);
        job.q.clear();
        job.q.push(qv[0].to_f64());
        std::mem::swap(cur, next);
        l
    } else {
        job.q.clear();
        job.q.push(cur[0].to_f64());
        cur.clear();
        cur.push(T::ONE);
        nl
    };
    for l in (0..rev_start).rev() {
        if acts[l] == Activation::Relu {
            // A select, not a branch (the pattern of switched-off units is unpredictable).
            for (g, &z) in cur.iter_mut().zip(&sc.z[l]) {
                *g = if z <= T::ZERO { T::ZERO } else { *g };
            }
        }
        let layer = &layers[l];
        let (lo, len) = if l == 0 {
            (obs_dim, d)
        } else {
            (0, layer.in_dim())
        };
        next.resize(len, T::ZERO);
        matvec::axpy_cols(isa, layer.weight(), cur, lo, next, &mut sc.active);
        std::mem::swap(cur, next);
    }
    // `cur` = ā = ∂Q/∂a; chain rule through tanh in f64.
    job.g.clear();
    job.g.extend(
        a.iter()
            .zip(cur.iter())
            .map(|(&t, &ga)| ga.to_f64() * (1.0 - t * t)),
    );
    if hessian {
        job.h_diagonal = true;
        job.h.clear();
        job.h.extend(
            a.iter()
                .zip(cur.iter())
                .map(|(&t, &ga)| ga.to_f64() * (-2.0 * t * (1.0 - t * t))),
        );
    }
}

#[cfg(test)]
mod tests {
    //! The row path on every instruction set the build can run, with critic 2 on the caller or
    //! on the partner thread, against the portable one-thread path, bit for bit. Small critics,
    //! so Miri runs it too (with the AVX-512 kernels, see `matvec`'s tests); the values are
    //! checked against the tape and finite differences in `tests/qub_row_path.rs`.
    use super::*;
    use crate::nn::Init;
    use crate::nn::matvec::tests::runnable;
    use crate::rng::{Purpose, stream, uniform};
    use faer::Mat;

    fn bits(o: &QubOutput) -> Vec<u64> {
        let all = o.value.iter().chain(&o.grad).chain(&o.hessian);
        all.map(|v| v.to_bits()).collect()
    }

    #[test]
    fn the_row_path_gives_the_same_bits_on_every_instruction_set_and_thread() {
        use Activation::{Identity as I, Relu as R};
        // A fused last hidden layer at the register-resident width 64 and 3 action rows after 5
        // observation rows; one hidden layer (nothing fused); a fused layer of width 37.
        let cases = [
            (5, 3, vec![8, 64, 4, 1], vec![R, R, I]),
            (2, 2, vec![4, 20, 1], vec![R, I]),
            (3, 4, vec![7, 37, 5, 1], vec![R, R, I]),
        ];
        for (k, (obs_dim, d, sizes, acts)) in cases.iter().enumerate() {
            let mut g = stream(k as u64, Purpose::Testing, 0);
            let mut critic =
                || Mlp::<f32>::with_activations(sizes, acts, Init::TorchDefault, &mut g);
            let (q1, q2) = (critic().unwrap(), critic().unwrap());
            let mut g = stream(k as u64, Purpose::Testing, 1);
            let obs = Mat::from_fn(1, *obs_dim, |_, _| uniform(&mut g, -2.0, 2.0));
            let u = Mat::from_fn(1, *d, |_, _| uniform(&mut g, -2.0, 2.0));
            assert!(QubEvaluator::uses_row_path(&q1, &q2, 1));
            let eval = |ev: &mut QubEvaluator<f32>| {
                let mut out = QubOutput::default();
                let (o, u) = (obs.as_ref(), u.as_ref());
                ev.evaluate(&q1, &q2, o, u, 4.66, true, &mut out).unwrap();
                out
            };
            let mut reference = QubEvaluator::one_thread();
            reference.isa = Some(Isa::Baseline);
            let want = eval(&mut reference);
            assert!(
                want.grad.iter().any(|&v| v != 0.0),
                "case {k}: a zero gradient"
            );
            for isa in runnable() {
                for one_thread in [true, false] {
                    let mut ev = QubEvaluator {
                        isa: Some(isa),
                        one_thread,
                        ..QubEvaluator::new()
                    };
                    let got = eval(&mut ev);
                    assert_eq!(
                        bits(&got),
                        bits(&want),
                        "case {k}, {isa:?}, one thread {one_thread}"
                    );
                }
            }
        }
    }
}
