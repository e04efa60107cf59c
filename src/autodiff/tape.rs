//! The tape: nodes, leaves and the eager forward computation of every op.

use super::Real;
use super::ops::{self, Unary};
use faer::{Accum, MatMut, MatRef, Par};
use thiserror::Error;

/// A node of a [`Tape`] (an index; only meaningful on the tape that made it).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Var(pub(crate) usize);

/// Errors of the derivative sweeps (misuse that depends on runtime values, not on op shapes).
#[derive(Debug, Error, PartialEq)]
#[non_exhaustive]
pub enum TapeError {
    #[error("node {node} is not on this tape ({len} nodes)")]
    UnknownNode { node: usize, len: usize },
    #[error("node {node} is not a leaf; tangent directions can only seed a leaf")]
    NotALeaf { node: usize },
    #[error("tangent seed has length {got}, expected {expected} (k·rows·cols)")]
    SeedLength { got: usize, expected: usize },
    #[error("output node {output} comes before the seeded leaf {leaf}")]
    OutputBeforeLeaf { output: usize, leaf: usize },
}

/// Tangent directions for [`Tape::backward_hvp`].
#[derive(Clone, Copy, Debug)]
pub enum Seed<'a, T> {
    /// `k = cols` directions; direction `j` is the unit vector `e_j` in every row. Gives the full
    /// Hessian of every row.
    Basis,
    /// `k` arbitrary directions, a column-major `(k·rows) × cols` matrix (block `j` = rows
    /// `j·rows .. (j+1)·rows` is direction `j`).
    Dirs { k: usize, data: &'a [T] },
}

#[derive(Clone, Copy, Debug)]
pub(crate) enum Op {
    Leaf {
        grad: bool,
    },
    MatMul(usize, usize),
    /// `x·W + 1·bᵀ` (fused matmul and bias add).
    Linear(usize, usize, usize),
    AddBias(usize, usize),
    Add(usize, usize),
    Sub(usize, usize),
    Mul(usize, usize),
    Min(usize, usize),
    Scale(usize, f64),
    AddScalar(usize, f64),
    Unary(usize, Unary),
    Concat(usize, usize),
    SliceCols(usize, usize),
    Sum(usize),
    Mean(usize),
    SumCols(usize),
}

impl Op {
    /// The op's inputs (at most three).
    pub(crate) fn inputs(&self) -> [Option<usize>; 3] {
        use Op::*;
        match *self {
            Leaf { .. } => [None, None, None],
            Linear(a, b, c) => [Some(a), Some(b), Some(c)],
            MatMul(a, b)
            | AddBias(a, b)
            | Add(a, b)
            | Sub(a, b)
            | Mul(a, b)
            | Min(a, b)
            | Concat(a, b) => [Some(a), Some(b), None],
            Scale(a, _)
            | AddScalar(a, _)
            | Unary(a, _)
            | SliceCols(a, _)
            | Sum(a)
            | Mean(a)
            | SumCols(a) => [Some(a), None, None],
        }
    }
}

pub(crate) struct Node<'p, T> {
    pub(crate) op: Op,
    pub(crate) rows: usize,
    pub(crate) cols: usize,
    /// Borrowed leaf data (weights); `None` means the value lives in the workspace slot.
    pub(crate) borrowed: Option<&'p [T]>,
}

impl<T> Node<'_, T> {
    pub(crate) fn len(&self) -> usize {
        self.rows * self.cols
    }
}

/// Buffers reused across tapes: slot `i` holds node `i`'s value, adjoint, tangent and adjoint
/// tangent. Rebuilding a graph of the same structure on a tape made
/// [`with_workspace`](Tape::with_workspace) allocates nothing.
#[derive(Default)]
pub struct Workspace<T> {
    pub(crate) vals: Vec<Vec<T>>,
    pub(crate) adjs: Vec<Vec<T>>,
    pub(crate) tans: Vec<Vec<T>>,
    pub(crate) atans: Vec<Vec<T>>,
    /// Per-node flags of the last sweep (kept to avoid reallocating).
    pub(crate) flags: Vec<Flags>,
    /// Scratch: which nodes the output depends on.
    pub(crate) reach: Vec<bool>,
}

impl<T> Workspace<T> {
    pub fn new() -> Self {
        Workspace {
            vals: Vec::new(),
            adjs: Vec::new(),
            tans: Vec::new(),
            atans: Vec::new(),
            flags: Vec::new(),
            reach: Vec::new(),
        }
    }
}

/// Per-node flags of the last sweep.
#[derive(Clone, Copy, Default, Debug)]
pub(crate) struct Flags {
    /// The adjoint is needed (node depends on a differentiated leaf and the output on it).
    pub(crate) adj: bool,
    /// The adjoint buffer has been written in this sweep.
    pub(crate) adj_ready: bool,
    /// The forward tangent is structurally non-zero.
    pub(crate) tan_nz: bool,
    /// The forward tangent is needed by the reverse sweep (computed in the tangent sweep).
    pub(crate) tan_live: bool,
    /// The adjoint tangent is structurally non-zero.
    pub(crate) atan_nz: bool,
    /// The adjoint tangent buffer has been written in this sweep.
    pub(crate) atan_ready: bool,
}

/// A tape of matrix ops. `'p` is the lifetime of borrowed leaf data (network parameters).
///
/// Shapes are checked when an op is added; a mismatch is a programming error and panics with
/// the two shapes (like faer's own assertions). Derivative sweeps return [`TapeError`].
pub struct Tape<'p, T: Real> {
    pub(crate) nodes: Vec<Node<'p, T>>,
    pub(crate) ws: Workspace<T>,
    pub(crate) flags: Vec<Flags>,
    /// Number of tangent directions of the last [`backward_hvp`](Tape::backward_hvp), 0 after
    /// [`backward`](Tape::backward).
    pub(crate) k: usize,
}

#[inline]
pub(crate) fn ensure_len<T: Real>(buf: &mut Vec<T>, n: usize) {
    // Callers overwrite every entry: keep stale content, zero only growth.
    if buf.len() > n {
        buf.truncate(n);
    } else if buf.len() < n {
        buf.resize(n, T::ZERO);
    }
}

/// A column-major view.
#[inline]
pub(crate) fn view<T: Real>(s: &[T], r: usize, c: usize) -> MatRef<'_, T> {
    MatRef::from_column_major_slice(&s[..r * c], r, c)
}

#[inline]
pub(crate) fn view_mut<T: Real>(s: &mut [T], r: usize, c: usize) -> MatMut<'_, T> {
    MatMut::from_column_major_slice_mut(&mut s[..r * c], r, c)
}

/// `dst (+)= a · b` with faer, sequential.
#[inline]
pub(crate) fn gemm<T: Real>(dst: MatMut<'_, T>, replace: bool, a: MatRef<'_, T>, b: MatRef<'_, T>) {
    let acc = if replace { Accum::Replace } else { Accum::Add };
    if dst.nrows() == 0 || dst.ncols() == 0 {
        return;
    }
    if a.ncols() == 0 {
        if replace {
            let mut dst = dst;
            dst.fill(T::ZERO);
        }
        return;
    }
    faer::linalg::matmul::matmul(dst, acc, a, b, T::ONE, Par::Seq);
}

impl<T: Real> Default for Tape<'_, T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<'p, T: Real> Tape<'p, T> {
    /// An empty tape with fresh buffers.
    pub fn new() -> Self {
        Self::with_workspace(Workspace::new())
    }

    /// An empty tape reusing `ws`'s buffers.
    pub fn with_workspace(mut ws: Workspace<T>) -> Self {
        let flags = std::mem::take(&mut ws.flags);
        Tape {
            nodes: Vec::with_capacity(ws.vals.len().max(16)),
            ws,
            flags,
            k: 0,
        }
    }

    /// Gives the buffers back for the next tape.
    pub fn into_workspace(self) -> Workspace<T> {
        let mut ws = self.ws;
        ws.flags = self.flags;
        ws
    }

    /// Number of nodes.
    pub fn len(&self) -> usize {
        self.nodes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    /// `(rows, cols)` of a node.
    pub fn shape(&self, v: Var) -> (usize, usize) {
        let n = &self.nodes[v.0];
        (n.rows, n.cols)
    }

    /// The value of a node, column-major.
    pub fn value(&self, v: Var) -> &[T] {
        let n = &self.nodes[v.0];
        match n.borrowed {
            Some(s) => s,
            None => &self.ws.vals[v.0][..n.len()],
        }
    }

    /// The value as a faer view.
    pub fn value_mat(&self, v: Var) -> MatRef<'_, T> {
        let (r, c) = self.shape(v);
        view(self.value(v), r, c)
    }

    /// The single entry of a `1 × 1` node.
    ///
    /// # Panics
    /// If the node is not `1 × 1`.
    pub fn scalar(&self, v: Var) -> T {
        assert_eq!(self.shape(v), (1, 1), "scalar() of a non-1×1 node");
        self.value(v)[0]
    }

    pub(crate) fn val(&self, i: usize) -> &[T] {
        self.value(Var(i))
    }

    fn slot(&mut self) -> Vec<T> {
        let i = self.nodes.len();
        if self.ws.vals.len() <= i {
            self.ws.vals.resize_with(i + 1, Vec::new);
        }
        std::mem::take(&mut self.ws.vals[i])
    }

    fn push(&mut self, op: Op, rows: usize, cols: usize, buf: Vec<T>) -> Var {
        let i = self.nodes.len();
        self.ws.vals[i] = buf;
        self.nodes.push(Node {
            op,
            rows,
            cols,
            borrowed: None,
        });
        Var(i)
    }

    /// Adds a node whose value `fill` writes (the buffer has the right length, stale content).
    fn compute(
        &mut self,
        op: Op,
        rows: usize,
        cols: usize,
        fill: impl FnOnce(&Self, &mut [T]),
    ) -> Var {
        let mut buf = self.slot();
        ensure_len(&mut buf, rows * cols);
        fill(self, &mut buf);
        self.push(op, rows, cols, buf)
    }

    // ---------------------------------------------------------------- leaves

    fn leaf_borrowed(&mut self, rows: usize, cols: usize, data: &'p [T], grad: bool) -> Var {
        assert_eq!(
            data.len(),
            rows * cols,
            "leaf data has length {}, expected {rows}×{cols}",
            data.len()
        );
        let i = self.nodes.len();
        if self.ws.vals.len() <= i {
            self.ws.vals.resize_with(i + 1, Vec::new);
        }
        self.nodes.push(Node {
            op: Op::Leaf { grad },
            rows,
            cols,
            borrowed: Some(data),
        });
        Var(i)
    }

    /// A differentiated leaf borrowing column-major `rows × cols` data (a parameter):
    /// [`backward`](Self::backward) computes its gradient.
    pub fn param(&mut self, rows: usize, cols: usize, data: &'p [T]) -> Var {
        self.leaf_borrowed(rows, cols, data, true)
    }

    /// A constant leaf borrowing column-major `rows × cols` data (no gradient).
    pub fn constant(&mut self, rows: usize, cols: usize, data: &'p [T]) -> Var {
        self.leaf_borrowed(rows, cols, data, false)
    }

    /// A leaf holding a copy of `m` (any layout); `grad` makes it differentiated like
    /// [`param`](Self::param).
    pub fn input<U: Real>(&mut self, m: MatRef<'_, U>, grad: bool) -> Var {
        let (r, c) = (m.nrows(), m.ncols());
        self.compute(Op::Leaf { grad }, r, c, |_, out| {
            for j in 0..c {
                for i in 0..r {
                    out[j * r + i] = T::from_f64(m.get(i, j).to_f64());
                }
            }
        })
    }

    /// A leaf holding a copy of column-major `rows × cols` data.
    pub fn input_slice(&mut self, rows: usize, cols: usize, data: &[T], grad: bool) -> Var {
        assert_eq!(
            data.len(),
            rows * cols,
            "input data has length {}, expected {rows}×{cols}",
            data.len()
        );
        self.compute(Op::Leaf { grad }, rows, cols, |_, out| {
            out.copy_from_slice(data)
        })
    }

    /// A constant `rows × cols` leaf filled with `value`.
    pub fn full(&mut self, rows: usize, cols: usize, value: T) -> Var {
        self.compute(Op::Leaf { grad: false }, rows, cols, |_, out| {
            out.fill(value)
        })
    }

    // ---------------------------------------------------------------- ops

    /// `a · b`: `(r × n) · (n × m) → r × m`.
    pub fn matmul(&mut self, a: Var, b: Var) -> Var {
        let (r, n) = self.shape(a);
        let (n2, m) = self.shape(b);
        assert_eq!(n, n2, "matmul of {r}×{n} by {n2}×{m}");
        self.compute(Op::MatMul(a.0, b.0), r, m, |t, out| {
            gemm(
                view_mut(out, r, m),
                true,
                view(t.val(a.0), r, n),
                view(t.val(b.0), n, m),
            )
        })
    }

    /// `x·W + 1·bᵀ` (a dense layer, fused): `(r × n)·(n × m)` plus the `1 × m` row `b` on
    /// every row. Same derivatives as `add_bias(matmul(x, w), b)`, one node and no copies.
    pub fn linear(&mut self, x: Var, w: Var, b: Var) -> Var {
        let (r, n) = self.shape(x);
        let (n2, m) = self.shape(w);
        assert_eq!(n, n2, "linear of {r}×{n} by {n2}×{m}");
        assert_eq!(
            self.shape(b),
            (1, m),
            "bias {:?} for a {r}×{m} output",
            self.shape(b)
        );
        self.compute(Op::Linear(x.0, w.0, b.0), r, m, |t, out| {
            let bv = t.val(b.0);
            for c in 0..m {
                out[c * r..(c + 1) * r].fill(bv[c]);
            }
            gemm(
                view_mut(out, r, m),
                false,
                view(t.val(x.0), r, n),
                view(t.val(w.0), n, m),
            )
        })
    }

    /// `x + 1·bᵀ`: adds the `1 × m` row `b` to every row of the `r × m` matrix `x`.
    pub fn add_bias(&mut self, x: Var, b: Var) -> Var {
        let (r, m) = self.shape(x);
        assert_eq!(
            self.shape(b),
            (1, m),
            "bias {:?} for a {r}×{m} matrix",
            self.shape(b)
        );
        self.compute(Op::AddBias(x.0, b.0), r, m, |t, out| {
            let (xv, bv) = (t.val(x.0), t.val(b.0));
            for c in 0..m {
                let bc = bv[c];
                for (o, &xi) in out[c * r..(c + 1) * r]
                    .iter_mut()
                    .zip(&xv[c * r..(c + 1) * r])
                {
                    *o = xi + bc;
                }
            }
        })
    }

    fn binary(&mut self, a: Var, b: Var, op: Op, name: &str, f: impl Fn(T, T) -> T) -> Var {
        let (r, c) = self.shape(a);
        assert_eq!(
            (r, c),
            self.shape(b),
            "{name} of {r}×{c} and {:?}",
            self.shape(b)
        );
        self.compute(op, r, c, |t, out| {
            for ((o, &x), &y) in out.iter_mut().zip(t.val(a.0)).zip(t.val(b.0)) {
                *o = f(x, y);
            }
        })
    }

    /// `a + b` (same shapes).
    pub fn add(&mut self, a: Var, b: Var) -> Var {
        self.binary(a, b, Op::Add(a.0, b.0), "add", |x, y| x + y)
    }

    /// `a − b` (same shapes).
    pub fn sub(&mut self, a: Var, b: Var) -> Var {
        self.binary(a, b, Op::Sub(a.0, b.0), "sub", |x, y| x - y)
    }

    /// `a ⊙ b` (same shapes).
    pub fn mul(&mut self, a: Var, b: Var) -> Var {
        self.binary(a, b, Op::Mul(a.0, b.0), "mul", |x, y| x * y)
    }

    /// Entrywise `min(a, b)`; on ties the gradient goes to `a`.
    pub fn min(&mut self, a: Var, b: Var) -> Var {
        self.binary(
            a,
            b,
            Op::Min(a.0, b.0),
            "min",
            |x, y| if x <= y { x } else { y },
        )
    }

    /// `c · x` for a constant `c`.
    pub fn scale(&mut self, x: Var, c: f64) -> Var {
        let (r, m) = self.shape(x);
        let cc = T::from_f64(c);
        self.compute(Op::Scale(x.0, c), r, m, |t, out| {
            for (o, &xi) in out.iter_mut().zip(t.val(x.0)) {
                *o = cc * xi;
            }
        })
    }

    /// `x + c` for a constant `c`.
    pub fn add_scalar(&mut self, x: Var, c: f64) -> Var {
        let (r, m) = self.shape(x);
        let cc = T::from_f64(c);
        self.compute(Op::AddScalar(x.0, c), r, m, |t, out| {
            for (o, &xi) in out.iter_mut().zip(t.val(x.0)) {
                *o = xi + cc;
            }
        })
    }

    /// `f(x)` entrywise.
    pub fn unary(&mut self, x: Var, f: Unary) -> Var {
        let (r, m) = self.shape(x);
        self.compute(Op::Unary(x.0, f), r, m, |t, out| {
            ops::forward(f, t.val(x.0), out)
        })
    }

    pub fn relu(&mut self, x: Var) -> Var {
        self.unary(x, Unary::Relu)
    }
    pub fn tanh(&mut self, x: Var) -> Var {
        self.unary(x, Unary::Tanh)
    }
    pub fn elu(&mut self, x: Var) -> Var {
        self.unary(x, Unary::Elu)
    }
    pub fn silu(&mut self, x: Var) -> Var {
        self.unary(x, Unary::Silu)
    }
    pub fn softplus(&mut self, x: Var) -> Var {
        self.unary(x, Unary::Softplus)
    }
    pub fn sigmoid(&mut self, x: Var) -> Var {
        self.unary(x, Unary::Sigmoid)
    }
    pub fn abs(&mut self, x: Var) -> Var {
        self.unary(x, Unary::Abs)
    }
    pub fn exp(&mut self, x: Var) -> Var {
        self.unary(x, Unary::Exp)
    }
    pub fn log(&mut self, x: Var) -> Var {
        self.unary(x, Unary::Log)
    }
    pub fn square(&mut self, x: Var) -> Var {
        self.unary(x, Unary::Square)
    }
    pub fn clamp(&mut self, x: Var, lo: f64, hi: f64) -> Var {
        self.unary(x, Unary::Clamp { lo, hi })
    }

    /// `[a b]`: `(r × p), (r × q) → r × (p+q)` (e.g. observation ‖ action).
    pub fn concat_cols(&mut self, a: Var, b: Var) -> Var {
        let (r, p) = self.shape(a);
        let (r2, q) = self.shape(b);
        assert_eq!(r, r2, "concat of {r}×{p} and {r2}×{q}");
        self.compute(Op::Concat(a.0, b.0), r, p + q, |t, out| {
            out[..r * p].copy_from_slice(t.val(a.0));
            out[r * p..].copy_from_slice(t.val(b.0));
        })
    }

    /// Columns `start .. start+len` of `x`.
    pub fn slice_cols(&mut self, x: Var, start: usize, len: usize) -> Var {
        let (r, c) = self.shape(x);
        assert!(
            start + len <= c,
            "columns {start}..{} of a {r}×{c} matrix",
            start + len
        );
        self.compute(Op::SliceCols(x.0, start), r, len, |t, out| {
            out.copy_from_slice(&t.val(x.0)[start * r..(start + len) * r])
        })
    }

    /// The sum of all entries (`1 × 1`).
    pub fn sum(&mut self, x: Var) -> Var {
        self.compute(Op::Sum(x.0), 1, 1, |t, out| {
            out[0] = sum_fixed(t.val(x.0));
        })
    }

    /// The mean of all entries (`1 × 1`); the mean of an empty matrix is 0.
    pub fn mean(&mut self, x: Var) -> Var {
        let n = self.nodes[x.0].len();
        let inv = T::from_f64(1.0 / n.max(1) as f64);
        self.compute(Op::Mean(x.0), 1, 1, |t, out| {
            out[0] = sum_fixed(t.val(x.0)) * inv;
        })
    }

    /// Row sums: `r × c → r × 1`.
    pub fn sum_cols(&mut self, x: Var) -> Var {
        let (r, c) = self.shape(x);
        self.compute(Op::SumCols(x.0), r, 1, |t, out| {
            let xv = t.val(x.0);
            out.fill(T::ZERO);
            for col in 0..c {
                for (o, &v) in out.iter_mut().zip(&xv[col * r..(col + 1) * r]) {
                    *o += v;
                }
            }
        })
    }

    // ---------------------------------------------------------------- results

    /// The gradient (adjoint) of `v` from the last sweep, column-major with `v`'s shape, or
    /// `None` if the sweep did not reach `v`. (For a concat node one of whose parts is not
    /// differentiated, that part's columns are unspecified: they are skipped.)
    pub fn grad(&self, v: Var) -> Option<&[T]> {
        let f = self.flags.get(v.0)?;
        if f.adj && f.adj_ready {
            Some(&self.ws.adjs[v.0][..self.nodes[v.0].len()])
        } else {
            None
        }
    }

    /// The adjoint tangents of `v` from the last [`backward_hvp`](Self::backward_hvp):
    /// column-major `(k·rows) × cols`, block `j` being the derivative of `grad(v)` in direction
    /// `j` (for the seeded leaf: `k` Hessian-vector products per row). `None` if structurally
    /// zero or not computed.
    pub fn grad_tangent(&self, v: Var) -> Option<&[T]> {
        let f = self.flags.get(v.0)?;
        if f.atan_nz && f.atan_ready {
            Some(&self.ws.atans[v.0][..self.k * self.nodes[v.0].len()])
        } else {
            None
        }
    }

    /// Number of tangent directions of the last sweep.
    pub fn num_directions(&self) -> usize {
        self.k
    }

    /// Whether the last [`backward_hvp`](Self::backward_hvp) computed `v`'s forward tangent
    /// (structurally non-zero *and* needed by the reverse sweep).
    pub fn tangent_computed(&self, v: Var) -> bool {
        self.flags.get(v.0).is_some_and(|f| f.tan_live)
    }
}

/// Sum in a fixed order that does not depend on threads: eight interleaved partial sums
/// (lane `i` takes entries `i, i+8, …`), combined pairwise, then the tail in index order.
#[inline]
pub(crate) fn sum_fixed<T: Real>(x: &[T]) -> T {
    let mut acc = [T::ZERO; 8];
    let chunks = x.chunks_exact(8);
    let tail = chunks.remainder();
    for c in chunks {
        for i in 0..8 {
            acc[i] += c[i];
        }
    }
    let mut s = ((acc[0] + acc[4]) + (acc[2] + acc[6])) + ((acc[1] + acc[5]) + (acc[3] + acc[7]));
    for &v in tail {
        s += v;
    }
    s
}
