//! Reverse mode and forward-over-reverse on the [`Tape`].
//!
//! For an op `y = f(x₁, x₂)` with adjoint `ȳ`, forward tangents `ẋ` and adjoint tangents `ȳ'`
//! (the directional derivatives of the adjoints), the reverse sweep applies
//! `x̄ += J_fᵀ ȳ` and its directional derivative `x̄' += J_fᵀ ȳ' + (∂J_fᵀ[ẋ]) ȳ`.
//! The second term is the only place forward tangents are read, and it vanishes for linear ops
//! (matmul by a constant, bias add, add, sum, concat) and for piecewise-linear ones (relu, abs,
//! clamp, min). Before sweeping, a structural pass marks which adjoint tangents can be non-zero
//! and which forward tangents are actually read; everything else is skipped.

// The kernels index several stacked buffers with the same offsets.
#![allow(clippy::needless_range_loop)]

use super::Real;
use super::ops::{self, Unary};
use super::tape::{Flags, Op, Seed, Tape, TapeError, Var, ensure_len, gemm, sum_fixed};
use faer::{MatMut, MatRef};

#[inline(always)]
fn acc<T: Real>(d: &mut T, replace: bool, v: T) {
    if replace {
        *d = v;
    } else {
        *d += v;
    }
}

/// The write target of an accumulation: the buffer (right length) and whether this is the first
/// write (replace instead of add; saves zero-filling).
#[inline]
fn target<'a, T: Real>(buf: &'a mut Vec<T>, ready: &mut bool, len: usize) -> (&'a mut [T], bool) {
    let replace = !*ready;
    if replace {
        ensure_len(buf, len);
        *ready = true;
    }
    (&mut buf[..len], replace)
}

/// `dst (+)= s · src`.
#[inline]
fn axpy<T: Real>(dst: &mut [T], replace: bool, s: T, src: &[T]) {
    if replace {
        for (d, &v) in dst.iter_mut().zip(src) {
            *d = s * v;
        }
    } else {
        for (d, &v) in dst.iter_mut().zip(src) {
            *d += s * v;
        }
    }
}

/// Strided view of direction block `j` of a stacked `(k·r) × c` tangent.
#[inline]
fn block<T: Real>(s: &[T], k: usize, j: usize, r: usize, c: usize) -> MatRef<'_, T> {
    if r == 0 || c == 0 {
        return MatRef::from_column_major_slice(&s[..0], r, c);
    }
    MatRef::from_column_major_slice_with_stride(&s[j * r..], r, c, k * r)
}

#[inline]
fn block_mut<T: Real>(s: &mut [T], k: usize, j: usize, r: usize, c: usize) -> MatMut<'_, T> {
    if r == 0 || c == 0 {
        return MatMut::from_column_major_slice_mut(&mut s[..0], r, c);
    }
    MatMut::from_column_major_slice_with_stride_mut(&mut s[j * r..], r, c, k * r)
}

#[inline]
fn v<T: Real>(s: &[T], r: usize, c: usize) -> MatRef<'_, T> {
    MatRef::from_column_major_slice(&s[..r * c], r, c)
}

#[inline]
fn vm<T: Real>(s: &mut [T], r: usize, c: usize) -> MatMut<'_, T> {
    MatMut::from_column_major_slice_mut(&mut s[..r * c], r, c)
}

impl<T: Real> Tape<'_, T> {
    fn check(&self, v: Var) -> Result<(), TapeError> {
        if v.0 >= self.nodes.len() {
            return Err(TapeError::UnknownNode {
                node: v.0,
                len: self.nodes.len(),
            });
        }
        Ok(())
    }

    /// Marks `adj` (needs an adjoint) from `dep` (stored in `tan_nz`) and reachability of `y`.
    fn mark_adjoints(&mut self, y: usize, dep: impl Fn(usize, &Op, &[Flags]) -> bool) {
        let n = self.nodes.len();
        self.flags.clear();
        self.flags.resize(n, Flags::default());
        for i in 0..=y {
            let d = dep(i, &self.nodes[i].op, &self.flags);
            self.flags[i].tan_nz = d;
        }
        let mut reach = std::mem::take(&mut self.ws.reach);
        reach.clear();
        reach.resize(y + 1, false);
        reach[y] = true;
        for i in (0..=y).rev() {
            if !reach[i] {
                continue;
            }
            self.flags[i].adj = self.flags[i].tan_nz;
            for p in self.nodes[i].op.inputs().into_iter().flatten() {
                reach[p] = true;
            }
        }
        self.ws.reach = reach;
        let ws = &mut self.ws;
        for b in [&mut ws.adjs, &mut ws.tans, &mut ws.atans] {
            if b.len() < n {
                b.resize_with(n, Vec::new);
            }
        }
    }

    /// Reverse mode: the gradient of `sum(y)` (all entries of `y`) with respect to every node
    /// that depends on a [`param`](Tape::param) (or `input(.., grad = true)`) leaf. Read it with
    /// [`grad`](Tape::grad). For a `1 × 1` loss this is the ordinary gradient; for a batch of
    /// independent rows it is every row's gradient at once.
    pub fn backward(&mut self, y: Var) -> Result<(), TapeError> {
        self.check(y)?;
        self.k = 0;
        self.mark_adjoints(y.0, |_, op, f| match op {
            Op::Leaf { grad } => *grad,
            op => op.inputs().into_iter().flatten().any(|p| f[p].tan_nz),
        });
        // In plain reverse mode `tan_nz` only served as "depends on a parameter".
        for f in &mut self.flags {
            f.tan_nz = false;
        }
        self.reverse(y.0);
        Ok(())
    }

    /// Forward-over-reverse: the gradient of `sum(y)` with respect to the leaf `x` and its
    /// derivatives in `k` tangent directions of `x` (Hessian-vector products), in one tangent
    /// sweep and one reverse sweep. Only nodes depending on `x` are differentiated (parameters
    /// get no gradients in this mode).
    ///
    /// After the call, [`grad(x)`](Tape::grad) is `∂ sum(y)/∂x` (`rows × cols`, for a batch of
    /// independent rows: each row's gradient) and [`grad_tangent(x)`](Tape::grad_tangent) is the
    /// `(k·rows) × cols` stack of `H_row · dir_j(row)`; with [`Seed::Basis`], entry
    /// `(j·rows + b, i)` is `∂² y_b / ∂x_{b,i} ∂x_{b,j}` when row `b` of `y` depends only on row
    /// `b` of `x`.
    pub fn backward_hvp(&mut self, y: Var, x: Var, seed: Seed<'_, T>) -> Result<(), TapeError> {
        self.check(y)?;
        self.check(x)?;
        if !matches!(self.nodes[x.0].op, Op::Leaf { .. }) {
            return Err(TapeError::NotALeaf { node: x.0 });
        }
        if x.0 > y.0 {
            return Err(TapeError::OutputBeforeLeaf {
                output: y.0,
                leaf: x.0,
            });
        }
        let (xr, xc) = self.shape(x);
        let k = match seed {
            Seed::Basis => xc,
            Seed::Dirs { k, data } => {
                if data.len() != k * xr * xc {
                    return Err(TapeError::SeedLength {
                        got: data.len(),
                        expected: k * xr * xc,
                    });
                }
                k
            }
        };
        self.k = k;
        let xi = x.0;
        self.mark_adjoints(y.0, |i, op, f| {
            i == xi || op.inputs().into_iter().flatten().any(|p| f[p].tan_nz)
        });
        self.analyse_tangents(y.0);
        // Seed the leaf's tangent.
        {
            let buf = &mut self.ws.tans[xi];
            ensure_len(buf, k * xr * xc);
            match seed {
                Seed::Basis => {
                    buf.fill(T::ZERO);
                    for j in 0..k {
                        // Column j, block j: ones.
                        buf[(j * k + j) * xr..(j * k + j + 1) * xr].fill(T::ONE);
                    }
                }
                Seed::Dirs { data, .. } => buf.copy_from_slice(data),
            }
        }
        self.tangent_sweep(y.0, xi);
        self.reverse(y.0);
        Ok(())
    }

    /// Structural pass (reverse order): which adjoint tangents can be non-zero and which forward
    /// tangents the reverse sweep reads.
    fn analyse_tangents(&mut self, y: usize) {
        let f = &mut self.flags;
        for i in (0..=y).rev() {
            let fi = f[i];
            if fi.adj {
                match self.nodes[i].op {
                    Op::Leaf { .. } => {}
                    Op::Unary(a, u) => {
                        if f[a].adj {
                            if fi.atan_nz {
                                f[a].atan_nz = true;
                            }
                            if !u.is_piecewise_linear() && f[a].tan_nz {
                                f[a].atan_nz = true;
                                f[a].tan_live = true;
                            }
                        }
                    }
                    Op::Mul(a, b) | Op::MatMul(a, b) | Op::Linear(a, b, _) => {
                        if let Op::Linear(_, _, bias) = self.nodes[i].op
                            && f[bias].adj
                            && fi.atan_nz
                        {
                            f[bias].atan_nz = true;
                        }
                        for (p, q) in [(a, b), (b, a)] {
                            if f[p].adj {
                                if fi.atan_nz {
                                    f[p].atan_nz = true;
                                }
                                if f[q].tan_nz {
                                    f[p].atan_nz = true;
                                    f[q].tan_live = true;
                                }
                            }
                        }
                    }
                    op => {
                        for p in op.inputs().into_iter().flatten() {
                            if f[p].adj && fi.atan_nz {
                                f[p].atan_nz = true;
                            }
                        }
                    }
                }
            }
            if f[i].tan_live {
                for p in self.nodes[i].op.inputs().into_iter().flatten() {
                    if f[p].tan_nz {
                        f[p].tan_live = true;
                    }
                }
            }
        }
    }

    /// Forward tangents of the live nodes (the seeded leaf's is already set).
    fn tangent_sweep(&mut self, y: usize, x: usize) {
        let k = self.k;
        let Tape {
            nodes, ws, flags, ..
        } = self;
        let vals = &ws.vals;
        let val = |i: usize| -> &[T] {
            match nodes[i].borrowed {
                Some(s) => s,
                None => &vals[i][..nodes[i].len()],
            }
        };
        for i in 0..=y {
            if !flags[i].tan_live || i == x {
                continue;
            }
            let (r, c) = (nodes[i].rows, nodes[i].cols);
            let mut out = std::mem::take(&mut ws.tans[i]);
            ensure_len(&mut out, k * r * c);
            let tans = &ws.tans;
            let nz = |p: usize| flags[p].tan_nz;
            match nodes[i].op {
                Op::Leaf { .. } => out.fill(T::ZERO),
                Op::Unary(a, u) => {
                    let (xv, yv, ta) = (val(a), val(i), &tans[a]);
                    for col in 0..c {
                        let xs = &xv[col * r..(col + 1) * r];
                        let ys = &yv[col * r..(col + 1) * r];
                        for j in 0..k {
                            let o = (col * k + j) * r;
                            for b in 0..r {
                                out[o + b] = ops::d1(u, xs[b], ys[b]) * ta[o + b];
                            }
                        }
                    }
                }
                Op::Add(a, b) | Op::Sub(a, b) => {
                    let sb = if matches!(nodes[i].op, Op::Sub(..)) {
                        -T::ONE
                    } else {
                        T::ONE
                    };
                    let mut first = true;
                    if nz(a) {
                        out.copy_from_slice(&tans[a][..k * r * c]);
                        first = false;
                    }
                    if nz(b) {
                        axpy(&mut out, first, sb, &tans[b]);
                        first = false;
                    }
                    if first {
                        out.fill(T::ZERO);
                    }
                }
                Op::Mul(a, b) => {
                    out.fill(T::ZERO);
                    for (p, q) in [(a, b), (b, a)] {
                        if nz(p) {
                            let (qv, tp) = (val(q), &tans[p]);
                            for col in 0..c {
                                let qs = &qv[col * r..(col + 1) * r];
                                for j in 0..k {
                                    let o = (col * k + j) * r;
                                    for e in 0..r {
                                        out[o + e] += tp[o + e] * qs[e];
                                    }
                                }
                            }
                        }
                    }
                }
                Op::Min(a, b) => {
                    let (av, bv) = (val(a), val(b));
                    let zero = T::ZERO;
                    for col in 0..c {
                        for j in 0..k {
                            let o = (col * k + j) * r;
                            for e in 0..r {
                                let p = col * r + e;
                                let src = if av[p] <= bv[p] { a } else { b };
                                out[o + e] = if nz(src) { tans[src][o + e] } else { zero };
                            }
                        }
                    }
                }
                Op::Scale(a, s) => {
                    let s = T::from_f64(s);
                    axpy(&mut out, true, s, &tans[a]);
                }
                Op::AddScalar(a, _) => out.copy_from_slice(&tans[a][..k * r * c]),
                Op::AddBias(xa, bias) => {
                    if nz(xa) {
                        out.copy_from_slice(&tans[xa][..k * r * c]);
                    } else {
                        out.fill(T::ZERO);
                    }
                    if nz(bias) {
                        let tb = &tans[bias];
                        for col in 0..c {
                            for j in 0..k {
                                let bj = tb[col * k + j];
                                let o = (col * k + j) * r;
                                out[o..o + r].iter_mut().for_each(|v| *v += bj);
                            }
                        }
                    }
                }
                Op::MatMul(a, b) | Op::Linear(a, b, _) => {
                    let n = nodes[a].cols;
                    let mut first = true;
                    if nz(a) {
                        gemm(
                            vm(&mut out, k * r, c),
                            true,
                            v(&tans[a], k * r, n),
                            v(val(b), n, c),
                        );
                        first = false;
                    }
                    if nz(b) {
                        for j in 0..k {
                            gemm(
                                block_mut(&mut out, k, j, r, c),
                                first,
                                v(val(a), r, n),
                                block(&tans[b], k, j, n, c),
                            );
                        }
                        first = false;
                    }
                    if first {
                        out.fill(T::ZERO);
                    }
                    if let Op::Linear(_, _, bias) = nodes[i].op
                        && nz(bias)
                    {
                        let tb = &tans[bias];
                        for col in 0..c {
                            for j in 0..k {
                                let bj = tb[col * k + j];
                                let o = (col * k + j) * r;
                                out[o..o + r].iter_mut().for_each(|v| *v += bj);
                            }
                        }
                    }
                }
                Op::Concat(a, b) => {
                    let p = nodes[a].cols;
                    let (lo, hi) = out.split_at_mut(k * r * p);
                    if nz(a) {
                        lo.copy_from_slice(&tans[a][..k * r * p]);
                    } else {
                        lo.fill(T::ZERO);
                    }
                    if nz(b) {
                        hi.copy_from_slice(&tans[b][..hi.len()]);
                    } else {
                        hi.fill(T::ZERO);
                    }
                }
                Op::SliceCols(a, start) => {
                    out.copy_from_slice(&tans[a][start * k * r..(start + c) * k * r]);
                }
                Op::Sum(a) | Op::Mean(a) => {
                    let (ar, ac) = (nodes[a].rows, nodes[a].cols);
                    let s = if matches!(nodes[i].op, Op::Mean(_)) {
                        T::from_f64(1.0 / (ar * ac).max(1) as f64)
                    } else {
                        T::ONE
                    };
                    let ta = &tans[a];
                    for (j, o) in out.iter_mut().enumerate() {
                        let mut acc = T::ZERO;
                        for col in 0..ac {
                            let st = (col * k + j) * ar;
                            acc += sum_fixed(&ta[st..st + ar]);
                        }
                        *o = acc * s;
                    }
                }
                Op::SumCols(a) => {
                    let ac = nodes[a].cols;
                    let ta = &tans[a];
                    out.fill(T::ZERO);
                    for col in 0..ac {
                        for j in 0..k {
                            let st = (col * k + j) * r;
                            for e in 0..r {
                                out[j * r + e] += ta[st + e];
                            }
                        }
                    }
                }
            }
            ws.tans[i] = out;
        }
    }

    /// The reverse sweep (adjoints, and adjoint tangents where marked).
    fn reverse(&mut self, y: usize) {
        let k = self.k;
        let Tape {
            nodes, ws, flags, ..
        } = self;
        let vals = &ws.vals;
        let tans = &ws.tans;
        let adjs = &mut ws.adjs;
        let atans = &mut ws.atans;
        let val = |i: usize| -> &[T] {
            match nodes[i].borrowed {
                Some(s) => s,
                None => &vals[i][..nodes[i].len()],
            }
        };
        // Seed: ȳ = 1, ȳ' = 0.
        {
            let len = nodes[y].len();
            ensure_len(&mut adjs[y], len);
            adjs[y].fill(T::ONE);
            flags[y].adj_ready = true;
            flags[y].atan_nz = false;
        }
        for i in (0..=y).rev() {
            let fi = flags[i];
            if !fi.adj || !fi.adj_ready {
                continue;
            }
            let (r, c) = (nodes[i].rows, nodes[i].cols);
            let n = r * c;
            let kn = k * n;
            let ybar_buf = std::mem::take(&mut adjs[i]);
            let ybar = &ybar_buf[..n];
            let has_yt = fi.atan_nz && fi.atan_ready;
            let ybar_t_buf = if has_yt {
                std::mem::take(&mut atans[i])
            } else {
                Vec::new()
            };
            let yt: &[T] = if has_yt { &ybar_t_buf[..kn] } else { &[] };
            macro_rules! tnz {
                ($p:expr) => {
                    flags[$p].tan_nz
                };
            }
            // A write target for an input's adjoint / adjoint tangent.
            macro_rules! adj_of {
                ($p:expr, $len:expr) => {{
                    let p = $p;
                    target(&mut adjs[p], &mut flags[p].adj_ready, $len)
                }};
            }
            macro_rules! atan_of {
                ($p:expr, $len:expr) => {{
                    let p = $p;
                    target(&mut atans[p], &mut flags[p].atan_ready, $len)
                }};
            }
            match nodes[i].op {
                Op::Leaf { .. } => {}
                Op::Unary(a, u) => {
                    if flags[a].adj {
                        let (xv, yv) = (val(a), val(i));
                        let (dst, rep) = adj_of!(a, n);
                        let it = dst.iter_mut().zip(&xv[..n]).zip(&yv[..n]).zip(ybar);
                        match (u, rep) {
                            (Unary::Relu, true) => super::wide(
                                #[inline(always)]
                                || {
                                    for (((d, &x), _), &g) in it {
                                        *d = if x > T::ZERO { g } else { T::ZERO };
                                    }
                                },
                            ),
                            (Unary::Relu, false) => super::wide(
                                #[inline(always)]
                                || {
                                    for (((d, &x), _), &g) in it {
                                        *d += if x > T::ZERO { g } else { T::ZERO };
                                    }
                                },
                            ),
                            (_, true) => {
                                for (((d, &x), &y), &g) in it {
                                    *d = ops::d1(u, x, y) * g;
                                }
                            }
                            (_, false) => {
                                for (((d, &x), &y), &g) in it {
                                    *d += ops::d1(u, x, y) * g;
                                }
                            }
                        }
                        let second = !u.is_piecewise_linear() && tnz!(a);
                        if flags[a].atan_nz && (has_yt || second) {
                            let ta: &[T] = if second { &tans[a] } else { &[] };
                            let (dst, rep) = atan_of!(a, kn);
                            for col in 0..c {
                                for j in 0..k {
                                    let o = (col * k + j) * r;
                                    for e in 0..r {
                                        let p = col * r + e;
                                        let mut s = T::ZERO;
                                        if has_yt {
                                            s += ops::d1(u, xv[p], yv[p]) * yt[o + e];
                                        }
                                        if second {
                                            s += ops::d2(u, xv[p], yv[p]) * ta[o + e] * ybar[p];
                                        }
                                        acc(&mut dst[o + e], rep, s);
                                    }
                                }
                            }
                        }
                    }
                }
                Op::Add(a, b) | Op::Sub(a, b) => {
                    let sb = if matches!(nodes[i].op, Op::Sub(..)) {
                        -T::ONE
                    } else {
                        T::ONE
                    };
                    for (p, s) in [(a, T::ONE), (b, sb)] {
                        if flags[p].adj {
                            let (dst, rep) = adj_of!(p, n);
                            axpy(dst, rep, s, ybar);
                            if has_yt && flags[p].atan_nz {
                                let (dst, rep) = atan_of!(p, kn);
                                axpy(dst, rep, s, yt);
                            }
                        }
                    }
                }
                Op::Mul(a, b) => {
                    for (p, q) in [(a, b), (b, a)] {
                        if !flags[p].adj {
                            continue;
                        }
                        let qv = val(q);
                        let (dst, rep) = adj_of!(p, n);
                        for e in 0..n {
                            acc(&mut dst[e], rep, ybar[e] * qv[e]);
                        }
                        let second = tnz!(q);
                        if flags[p].atan_nz && (has_yt || second) {
                            let tq: &[T] = if second { &tans[q] } else { &[] };
                            let (dst, rep) = atan_of!(p, kn);
                            for col in 0..c {
                                for j in 0..k {
                                    let o = (col * k + j) * r;
                                    for e in 0..r {
                                        let pp = col * r + e;
                                        let mut s = T::ZERO;
                                        if has_yt {
                                            s += yt[o + e] * qv[pp];
                                        }
                                        if second {
                                            s += ybar[pp] * tq[o + e];
                                        }
                                        acc(&mut dst[o + e], rep, s);
                                    }
                                }
                            }
                        }
                    }
                }
                Op::Min(a, b) => {
                    let (av, bv) = (val(a), val(b));
                    for (p, take_a) in [(a, true), (b, false)] {
                        if !flags[p].adj {
                            continue;
                        }
                        let (dst, rep) = adj_of!(p, n);
                        for e in 0..n {
                            let on = (av[e] <= bv[e]) == take_a;
                            acc(&mut dst[e], rep, if on { ybar[e] } else { T::ZERO });
                        }
                        if has_yt && flags[p].atan_nz {
                            let (dst, rep) = atan_of!(p, kn);
                            for col in 0..c {
                                for j in 0..k {
                                    let o = (col * k + j) * r;
                                    for e in 0..r {
                                        let pp = col * r + e;
                                        let on = (av[pp] <= bv[pp]) == take_a;
                                        acc(
                                            &mut dst[o + e],
                                            rep,
                                            if on { yt[o + e] } else { T::ZERO },
                                        );
                                    }
                                }
                            }
                        }
                    }
                }
                Op::Scale(a, s) | Op::AddScalar(a, s) => {
                    let s = if matches!(nodes[i].op, Op::Scale(..)) {
                        T::from_f64(s)
                    } else {
                        T::ONE
                    };
                    if flags[a].adj {
                        let (dst, rep) = adj_of!(a, n);
                        axpy(dst, rep, s, ybar);
                        if has_yt && flags[a].atan_nz {
                            let (dst, rep) = atan_of!(a, kn);
                            axpy(dst, rep, s, yt);
                        }
                    }
                }
                Op::AddBias(xa, _) => {
                    if flags[xa].adj {
                        let (dst, rep) = adj_of!(xa, n);
                        axpy(dst, rep, T::ONE, ybar);
                        if has_yt && flags[xa].atan_nz {
                            let (dst, rep) = atan_of!(xa, kn);
                            axpy(dst, rep, T::ONE, yt);
                        }
                    }
                }
                Op::MatMul(a, b) | Op::Linear(a, b, _) => {
                    // y (r×c) = a (r×m) · b (m×c).
                    let m = nodes[a].cols;
                    let (av, bv) = (val(a), val(b));
                    if flags[a].adj {
                        // If `a` is a concat with one undifferentiated part (observation ‖
                        // action), only the other part's columns of ā are computed; the rest
                        // of the buffer is never read.
                        let (lo, hi) = match nodes[a].op {
                            Op::Concat(p1, _) if !flags[p1].adj => (nodes[p1].cols, m),
                            Op::Concat(p1, p2) if !flags[p2].adj => (0, nodes[p1].cols),
                            _ => (0, m),
                        };
                        let bsub = v(bv, m, c).subrows(lo, hi - lo).transpose();
                        let (dst, rep) = adj_of!(a, r * m);
                        gemm(
                            vm(&mut dst[r * lo..r * hi], r, hi - lo),
                            rep,
                            v(ybar, r, c),
                            bsub,
                        );
                        let second = tnz!(b);
                        if flags[a].atan_nz && (has_yt || second) {
                            let (dst, mut rep) = atan_of!(a, k * r * m);
                            if has_yt {
                                gemm(
                                    vm(&mut dst[k * r * lo..k * r * hi], k * r, hi - lo),
                                    rep,
                                    v(yt, k * r, c),
                                    bsub,
                                );
                                rep = false;
                            }
                            if second {
                                for j in 0..k {
                                    gemm(
                                        block_mut(dst, k, j, r, m),
                                        rep,
                                        v(ybar, r, c),
                                        block(&tans[b], k, j, m, c).transpose(),
                                    );
                                }
                            }
                        }
                    }
                    if flags[b].adj {
                        let (dst, rep) = adj_of!(b, m * c);
                        gemm(vm(dst, m, c), rep, v(av, r, m).transpose(), v(ybar, r, c));
                        let second = tnz!(a);
                        if flags[b].atan_nz && (has_yt || second) {
                            let (dst, rep) = atan_of!(b, k * m * c);
                            for j in 0..k {
                                let mut rep = rep;
                                if second {
                                    gemm(
                                        block_mut(dst, k, j, m, c),
                                        rep,
                                        block(&tans[a], k, j, r, m).transpose(),
                                        v(ybar, r, c),
                                    );
                                    rep = false;
                                }
                                if has_yt {
                                    gemm(
                                        block_mut(dst, k, j, m, c),
                                        rep,
                                        v(av, r, m).transpose(),
                                        block(yt, k, j, r, c),
                                    );
                                }
                            }
                        }
                    }
                }
                Op::Concat(a, b) => {
                    let p = nodes[a].cols;
                    for (src, lo, hi, tlo, thi) in
                        [(a, 0, r * p, 0, k * r * p), (b, r * p, n, k * r * p, kn)]
                    {
                        if flags[src].adj {
                            let (dst, rep) = adj_of!(src, hi - lo);
                            axpy(dst, rep, T::ONE, &ybar[lo..hi]);
                            if has_yt && flags[src].atan_nz {
                                let (dst, rep) = atan_of!(src, thi - tlo);
                                axpy(dst, rep, T::ONE, &yt[tlo..thi]);
                            }
                        }
                    }
                }
                Op::SliceCols(a, start) => {
                    if flags[a].adj {
                        let an = nodes[a].len();
                        let (dst, rep) = adj_of!(a, an);
                        if rep {
                            dst.fill(T::ZERO);
                        }
                        axpy(&mut dst[start * r..start * r + n], false, T::ONE, ybar);
                        if has_yt && flags[a].atan_nz {
                            let (dst, rep) = atan_of!(a, k * an);
                            if rep {
                                dst.fill(T::ZERO);
                            }
                            axpy(
                                &mut dst[start * k * r..start * k * r + kn],
                                false,
                                T::ONE,
                                yt,
                            );
                        }
                    }
                }
                Op::Sum(a) | Op::Mean(a) => {
                    if flags[a].adj {
                        let (ar, ac) = (nodes[a].rows, nodes[a].cols);
                        let an = ar * ac;
                        let s = if matches!(nodes[i].op, Op::Mean(_)) {
                            T::from_f64(1.0 / an.max(1) as f64)
                        } else {
                            T::ONE
                        };
                        let g = ybar[0] * s;
                        let (dst, rep) = adj_of!(a, an);
                        for d in dst.iter_mut() {
                            acc(d, rep, g);
                        }
                        if has_yt && flags[a].atan_nz {
                            let (dst, rep) = atan_of!(a, k * an);
                            for col in 0..ac {
                                for j in 0..k {
                                    let g = yt[j] * s;
                                    let o = (col * k + j) * ar;
                                    for d in &mut dst[o..o + ar] {
                                        acc(d, rep, g);
                                    }
                                }
                            }
                        }
                    }
                }
                Op::SumCols(a) => {
                    if flags[a].adj {
                        let ac = nodes[a].cols;
                        let (dst, rep) = adj_of!(a, r * ac);
                        for col in 0..ac {
                            let d = &mut dst[col * r..(col + 1) * r];
                            axpy(d, rep, T::ONE, ybar);
                        }
                        if has_yt && flags[a].atan_nz {
                            let (dst, rep) = atan_of!(a, k * r * ac);
                            for col in 0..ac {
                                for j in 0..k {
                                    let o = (col * k + j) * r;
                                    axpy(&mut dst[o..o + r], rep, T::ONE, &yt[j * r..(j + 1) * r]);
                                }
                            }
                        }
                    }
                }
            }
            // Bias rule of AddBias / Linear: b̄ += colsum(ȳ), b̄'_j += colsum(ȳ'_j).
            if let Op::AddBias(_, bias) | Op::Linear(_, _, bias) = nodes[i].op
                && flags[bias].adj
            {
                let (dst, rep) = adj_of!(bias, c);
                for col in 0..c {
                    acc(&mut dst[col], rep, sum_fixed(&ybar[col * r..(col + 1) * r]));
                }
                if has_yt && flags[bias].atan_nz {
                    let (dst, rep) = atan_of!(bias, k * c);
                    for col in 0..c {
                        for j in 0..k {
                            let o = (col * k + j) * r;
                            acc(&mut dst[col * k + j], rep, sum_fixed(&yt[o..o + r]));
                        }
                    }
                }
            }
            adjs[i] = ybar_buf;
            if has_yt {
                atans[i] = ybar_t_buf;
            }
        }
    }
}
