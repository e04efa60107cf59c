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
//! computed exactly by forward-over-reverse on the tape (d tangent directions: one tangent sweep
//! and one reverse sweep per row block). For ReLU critics only the `tanh` contributes a second
//! derivative and `H_b = diag(g_b ⊙ tanh''(u_b))` with `g_b` the gradient w.r.t. the squashed
//! action; smooth critics (tanh, ELU, SiLU, softplus) give full Hessians. At a kink of `|Q1−Q2|`
//! (`Q1 = Q2`) the derivative of `|·|` is taken as 0.
//!
//! Rows are processed in fixed blocks of [`QUB_BLOCK_ROWS`] in parallel (rayon); each block is
//! independent, so results are bit-identical for any thread count.

use super::{Mlp, NnError, check_finite, mat_entries};
use crate::autodiff::{Real, Seed, Tape, Workspace};
use faer::MatRef;
use rayon::prelude::*;

/// Rows per parallel block (fixed: the split never depends on the pool size).
pub const QUB_BLOCK_ROWS: usize = 64;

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

/// Evaluates `Q_UB`, `h`, `H` for batches, reusing its buffers across calls (keep one per
/// caller; nothing is allocated once warmed up for a given batch size).
#[derive(Default)]
pub struct QubEvaluator<T: Real> {
    workspaces: Vec<Workspace<T>>,
}

impl<T: Real> QubEvaluator<T> {
    pub fn new() -> Self {
        QubEvaluator {
            workspaces: Vec::new(),
        }
    }

    /// Fills `out` with `Q_UB`, `h` and (if `hessian`) `H` for every row.
    ///
    /// - `q1`, `q2`: critics with input width `obs_dim + d` (observation first) and one output.
    /// - `obs`: `B × obs_dim`, any layout; `u`: `B × d` pre-tanh actions (f64, converted to `T`).
    /// - `beta_ub`: the optimism `β_UB` (paper: 4.66).
    ///
    /// Errors: shape mismatches, non-finite inputs or a non-finite result.
    #[allow(clippy::too_many_arguments)]
    pub fn evaluate(
        &mut self,
        q1: &Mlp<T>,
        q2: &Mlp<T>,
        obs: MatRef<'_, T>,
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
        check_finite("obs", mat_entries(obs))?;
        check_finite("u", mat_entries(u))?;

        out.batch = b;
        out.act_dim = d;
        out.value.resize(b, 0.0);
        out.grad.resize(b * d, 0.0);
        out.hessian.resize(if hessian { b * d * d } else { 0 }, 0.0);
        let blocks = b.div_ceil(QUB_BLOCK_ROWS);
        if self.workspaces.len() < blocks {
            self.workspaces.resize_with(blocks, Workspace::new);
        }
        let hd = if hessian { d * d } else { 0 };
        let run = |(bi, ((ws, val), (grad, hess))): BlockJob<'_, T>| {
            let start = bi * QUB_BLOCK_ROWS;
            let rows = val.len();
            qub_block(
                q1,
                q2,
                obs.subrows(start, rows),
                u.subrows(start, rows),
                beta_ub,
                hessian,
                ws,
                val,
                grad,
                hess,
            );
        };
        let step = QUB_BLOCK_ROWS.max(1);
        if blocks <= 1 {
            if b > 0 {
                run((
                    0,
                    (
                        (&mut self.workspaces[0], &mut out.value[..]),
                        (&mut out.grad[..], &mut out.hessian[..]),
                    ),
                ));
            }
        } else {
            let hchunks: Vec<&mut [f64]> = if hessian {
                out.hessian.chunks_mut(step * hd).collect()
            } else {
                (0..blocks).map(|_| &mut [][..]).collect()
            };
            self.workspaces[..blocks]
                .par_iter_mut()
                .zip(out.value.par_chunks_mut(step))
                .zip(
                    out.grad
                        .par_chunks_mut(step * d)
                        .zip(hchunks.into_par_iter()),
                )
                .enumerate()
                .for_each(run);
        }
        check_finite("Q_UB", out.value.iter().copied())?;
        check_finite("h", out.grad.iter().copied())?;
        check_finite("H", out.hessian.iter().copied())?;
        Ok(())
    }
}

/// `(block index, ((workspace, values), (gradients, Hessians)))` of one parallel block.
type BlockJob<'a, T> = (
    usize,
    (
        (&'a mut Workspace<T>, &'a mut [f64]),
        (&'a mut [f64], &'a mut [f64]),
    ),
);

/// One block of rows on one tape.
#[allow(clippy::too_many_arguments)]
fn qub_block<T: Real>(
    q1: &Mlp<T>,
    q2: &Mlp<T>,
    obs: MatRef<'_, T>,
    u: MatRef<'_, f64>,
    beta_ub: f64,
    hessian: bool,
    ws: &mut Workspace<T>,
    val: &mut [f64],
    grad: &mut [f64],
    hess: &mut [f64],
) {
    let rows = obs.nrows();
    let d = u.ncols();
    let mut tape = Tape::with_workspace(std::mem::take(ws));
    let s = tape.input(obs, false);
    let uv = tape.input(u, false);
    let a = tape.tanh(uv);
    let x = tape.concat_cols(s, a);
    let o1 = q1.on_tape(&mut tape, x, false).out;
    let o2 = q2.on_tape(&mut tape, x, false).out;
    let sum = tape.add(o1, o2);
    let mean = tape.scale(sum, 0.5);
    let diff = tape.sub(o1, o2);
    let spread = tape.abs(diff);
    let bonus = tape.scale(spread, 0.5 * beta_ub);
    let qub = tape.add(mean, bonus);
    let res = if hessian {
        tape.backward_hvp(qub, uv, Seed::Basis)
    } else {
        tape.backward_hvp(qub, uv, Seed::Dirs { k: 0, data: &[] })
    };
    res.expect("the Q_UB graph is well formed");
    for (o, &q) in val.iter_mut().zip(tape.value(qub)) {
        *o = q.to_f64();
    }
    let empty: &[T] = &[];
    let g = tape.grad(uv).unwrap_or(empty);
    for r in 0..rows {
        for i in 0..d {
            grad[r * d + i] = g.get(i * rows + r).map_or(0.0, |v| v.to_f64());
        }
    }
    if hessian {
        // Adjoint tangent of u: column i, block j, row r = H_r[i][j].
        let ht = tape.grad_tangent(uv);
        for r in 0..rows {
            for i in 0..d {
                for j in 0..d {
                    hess[r * d * d + i * d + j] =
                        ht.map_or(0.0, |h| h[(i * d + j) * rows + r].to_f64());
                }
            }
        }
    }
    *ws = tape.into_workspace();
}
