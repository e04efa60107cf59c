//! Symmetric eigendecomposition for small fixed sizes (`d ≤ 8`): Householder
//! tridiagonalisation followed by implicit-shift QL, on stack arrays sized at compile time.
//!
//! 1. **Tridiagonalise.** For `k = 0 … d−3` the reflector `P_k = I − 2uuᵀ` (`‖u‖ = 1`) maps
//!    `x = A[k+1.., k]` to `∓‖x‖ e₁` (sign opposite to `x₀`, so `u ∝ x + sgn(x₀)‖x‖e₁` has no
//!    cancellation). With `p = A₂₂u`, `w = p − (uᵀp)u` the trailing block becomes
//!    `P A₂₂ P = A₂₂ − 2(uwᵀ + wuᵀ)`. Accumulating `Q = P₀P₁⋯` gives `A = Q T Qᵀ`.
//! 2. **QL.** On `T` (diagonal `d`, off-diagonal `e`), each sweep over the unreduced block
//!    `l … m` is a chain of Givens rotations from the bottom, started from the shift of the top
//!    2×2 block nearest `d_l` (Wilkinson's choice); it deflates when `|e_m| ≤ ε (|d_m| + |d_{m+1}|)`
//!    or `|e_m|` is below `NEGLIGIBLE` (of the scaled matrix).
//!    The rotations are applied to the columns of `Q`, which become the eigenvectors.
//! 3. **Sort** ascending (as faer does), moving the eigenvectors along.
//!
//! The matrix is first multiplied by a power of two so its largest entry lies in `[1, 4)`
//! (exact, so nothing can overflow or underflow on the way); the eigenvalues are scaled back.
//! Accuracy is the usual backward-stable one: `‖AV − VΛ‖ ≈ ε‖A‖`, `‖VᵀV − I‖ ≈ ε`
//! (checked by `tests/explore_symeig.rs`).

/// Largest dimension solved here; above it the solver uses faer's eigendecomposition.
pub const SMALL_MAX_DIM: usize = 8;

/// Entries of the scaled matrix (largest entry in `[1, 4)`) below this are dropped, both in
/// the tridiagonalisation and as off-diagonals in QL: a backward error ≪ ε‖A‖, whereas
/// reflectors and rotations built from numbers whose squares are subnormal lose orthogonality
/// (a block of entries ≈ 10⁻¹⁶² next to entries ≈ 1 gave ‖VᵀV − I‖ = 0.9 before QL deflated
/// such off-diagonals; the relative test `|e_m| ≤ ε(|d_m| + |d_{m+1}|)` alone keeps a block of
/// uniformly tiny entries).
const NEGLIGIBLE: f64 = 1e-100;

/// Sweeps allowed per eigenvalue before giving up (QL usually needs 1–3).
const MAX_ITER_PER_EIGENVALUE: usize = 30;

/// Eigendecomposition of the symmetric row-major `d×d` matrix `a` (only its lower triangle is
/// read) for `1 ≤ d ≤ SMALL_MAX_DIM`: `eta` gets the eigenvalues in ascending order and `v`
/// (row-major) the orthonormal eigenvectors as its columns, `A = V diag(η) Vᵀ`. Returns `false`
/// (outputs unspecified) for another `d`, a non-finite entry, or if QL did not converge.
pub fn sym_eigen(d: usize, a: &[f64], eta: &mut [f64], v: &mut [f64]) -> bool {
    sym_eigen_in::<true>(d, a, eta, v)
}

/// [`sym_eigen`] with the eigenpairs in the order QL delivers them (the solver needs no order;
/// sorting costs ~2 % of an OAC2 solve at d = 6).
pub(crate) fn sym_eigen_unsorted(d: usize, a: &[f64], eta: &mut [f64], v: &mut [f64]) -> bool {
    sym_eigen_in::<false>(d, a, eta, v)
}

/// [`sym_eigen`] on `K` matrices of the same dimension `d` at once (results bit-identical to
/// `K` calls of [`sym_eigen`]; faster, as the solves' dependency chains overlap in the core).
pub fn sym_eigen_group<const K: usize>(
    d: usize,
    a: [&[f64]; K],
    eta: [&mut [f64]; K],
    v: [&mut [f64]; K],
) -> [bool; K] {
    let mut jobs = a.into_iter().zip(eta).zip(v);
    let jobs = core::array::from_fn(|_| jobs.next().map(|((a, eta), v)| EigenJob { a, eta, v }));
    sym_eigen_group_in::<K, true>(d, jobs).map(|ok| ok == Some(true))
}

/// One matrix of a group: its input and its outputs, as [`sym_eigen`] takes them.
pub(crate) struct EigenJob<'a> {
    pub a: &'a [f64],
    pub eta: &'a mut [f64],
    pub v: &'a mut [f64],
}

/// [`sym_eigen_group`] unsorted (as [`sym_eigen_unsorted`]) on the jobs present: `Some(ok)`
/// for each `Some` job, `None` for the others.
pub(crate) fn sym_eigen_group_unsorted<const K: usize>(
    d: usize,
    jobs: [Option<EigenJob<'_>>; K],
) -> [Option<bool>; K] {
    sym_eigen_group_in::<K, false>(d, jobs)
}

fn sym_eigen_group_in<const K: usize, const SORT: bool>(
    d: usize,
    jobs: [Option<EigenJob<'_>>; K],
) -> [Option<bool>; K] {
    let sizes_ok = jobs
        .iter()
        .flatten()
        .all(|j| j.a.len() >= d * d && j.eta.len() >= d && j.v.len() >= d * d);
    if !sizes_ok || !(2..=SMALL_MAX_DIM).contains(&d) {
        return jobs.map(|j| j.map(|j| sym_eigen_in::<SORT>(d, j.a, j.eta, j.v)));
    }
    match d {
        2 => fixed_group::<2, K, SORT>(jobs),
        3 => fixed_group::<3, K, SORT>(jobs),
        4 => fixed_group::<4, K, SORT>(jobs),
        5 => fixed_group::<5, K, SORT>(jobs),
        6 => fixed_group::<6, K, SORT>(jobs),
        7 => fixed_group::<7, K, SORT>(jobs),
        _ => fixed_group::<8, K, SORT>(jobs),
    }
}

fn sym_eigen_in<const SORT: bool>(d: usize, a: &[f64], eta: &mut [f64], v: &mut [f64]) -> bool {
    if a.len() < d * d || eta.len() < d || v.len() < d * d {
        return false;
    }
    match d {
        1 => {
            eta[0] = a[0];
            v[0] = 1.0;
            a[0].is_finite()
        }
        2 => fixed::<2, SORT>(a, eta, v),
        3 => fixed::<3, SORT>(a, eta, v),
        4 => fixed::<4, SORT>(a, eta, v),
        5 => fixed::<5, SORT>(a, eta, v),
        6 => fixed::<6, SORT>(a, eta, v),
        7 => fixed::<7, SORT>(a, eta, v),
        8 => fixed::<8, SORT>(a, eta, v),
        _ => false,
    }
}

/// `2^k` for `−1022 ≤ k ≤ 1023` (a normal number, built from its bits).
#[inline]
pub(crate) fn pow2(k: i32) -> f64 {
    f64::from_bits(((k + 1023) as u64) << 52)
}

/// Binary exponent of a positive normal `x` (`x ∈ [2^e, 2^{e+1})`).
#[inline]
pub(crate) fn exponent(x: f64) -> i32 {
    ((x.to_bits() >> 52) & 0x7ff) as i32 - 1023
}

/// `sqrt(x² + y²)` for `|x|, |y|` far from overflow (true here after the power-of-two scaling);
/// where the squares would lose precision as subnormals, the careful (slower) `hypot`.
#[inline]
fn hypot_scaled(x: f64, y: f64) -> f64 {
    let s = x * x + y * y;
    if s >= 1e-200 { s.sqrt() } else { x.hypot(y) }
}

/// The first part of [`fixed`]: the power-of-two shift of the scaled full matrix (written to
/// `a`), or the answer already (a non-finite entry, or the zero matrix).
enum Start {
    Done(bool),
    Run { shift: i32 },
}

#[inline(always)]
fn identity<const N: usize>() -> [[f64; N]; N] {
    let mut q = [[0.0f64; N]; N];
    for (j, row) in q.iter_mut().enumerate() {
        row[j] = 1.0;
    }
    q
}

#[inline(always)]
fn start<const N: usize>(
    a_flat: &[f64],
    eta: &mut [f64],
    v_flat: &mut [f64],
    a: &mut [[f64; N]; N],
) -> Start {
    // Lower triangle into a full symmetric array.
    // max |a_ij| as the integer maximum of the bits of |a_ij| (monotone; a NaN's bits exceed
    // infinity's, so a NaN anywhere makes `max` non-finite too).
    let mut max_bits = 0u64;
    for i in 0..N {
        for j in 0..=i {
            let x = a_flat[i * N + j];
            a[i][j] = x;
            a[j][i] = x;
            max_bits = max_bits.max(x.to_bits() & !(1u64 << 63));
        }
    }
    let mut max = f64::from_bits(max_bits);
    if !max.is_finite() {
        return Start::Done(false);
    }
    if max == 0.0 {
        eta[..N].fill(0.0);
        write_vectors(&identity::<N>(), v_flat);
        return Start::Done(true);
    }

    // Exact scaling by 2^shift (at most two power-of-two factors) so that max ∈ [1, 4).
    let mut shift = 0i32;
    if max < f64::MIN_POSITIVE {
        shift = 600;
        max *= pow2(600);
    }
    let k = (-exponent(max)).max(-1022);
    shift += k;
    let (f1, f2) = (pow2(shift - k), pow2(k));
    for row in a.iter_mut() {
        for x in row.iter_mut() {
            *x = *x * f1 * f2;
        }
    }
    Start::Run { shift }
}

/// The last part of [`fixed`]: sort (if `SORT`), undo the scaling, write the outputs.
#[inline(always)]
fn finish<const N: usize, const SORT: bool>(
    d: &mut [f64; N],
    q: &mut [[f64; N]; N],
    shift: i32,
    eta: &mut [f64],
    v_flat: &mut [f64],
) -> bool {
    // Sort ascending (selection sort moving whole eigenvectors).
    for i in 0..if SORT { N } else { 0 } {
        let mut k = i;
        for j in i + 1..N {
            if d[j] < d[k] {
                k = j;
            }
        }
        if k != i {
            d.swap(i, k);
            q.swap(i, k);
        }
    }
    // Undo the scaling: η = 2^−shift d (in at most two exact steps).
    for i in 0..N {
        let mut x = d[i];
        let mut s = -shift;
        while s != 0 {
            let step = s.clamp(-1022, 1023);
            x *= pow2(step);
            s -= step;
        }
        if !x.is_finite() {
            return false;
        }
        eta[i] = x;
    }
    write_vectors(q, v_flat);
    true
}

fn fixed<const N: usize, const SORT: bool>(
    a_flat: &[f64],
    eta: &mut [f64],
    v_flat: &mut [f64],
) -> bool {
    let mut a = [[0.0f64; N]; N];
    let shift = match start::<N>(a_flat, eta, v_flat, &mut a) {
        Start::Done(ok) => return ok,
        Start::Run { shift } => shift,
    };
    // `q[j]` is column j of Q (then of V), stored as a row for contiguous updates.
    let mut q = identity::<N>();
    let mut d = [0.0f64; N];
    let mut e = [0.0f64; N];
    tridiagonalise(&mut a, &mut q, &mut d, &mut e);
    if !ql(&mut d, &mut e, &mut q) {
        return false;
    }
    finish::<N, SORT>(&mut d, &mut q, shift, eta, v_flat)
}

/// One problem of [`fixed_group`] between [`start`] and [`finish`].
struct Lane<const N: usize> {
    a: [[f64; N]; N],
    q: [[f64; N]; N],
    d: [f64; N],
    e: [f64; N],
    /// `Some(shift)` while the problem needs QL.
    shift: Option<i32>,
}

/// Up to `K` problems of the same size at once: each gets exactly the arithmetic of [`fixed`],
/// but one reflector of each in turn and their QL rotation chains in lockstep, so the
/// dependency chains overlap in the core.
fn fixed_group<const N: usize, const K: usize, const SORT: bool>(
    mut jobs: [Option<EigenJob<'_>>; K],
) -> [Option<bool>; K] {
    let mut out = [None; K];
    // Built in place (moving a lane would copy its arrays).
    let mut lanes: [Lane<N>; K] = core::array::from_fn(|_| Lane {
        a: [[0.0; N]; N],
        q: identity::<N>(),
        d: [0.0; N],
        e: [0.0; N],
        shift: None,
    });
    for ((job, l), out) in jobs.iter_mut().zip(&mut lanes).zip(&mut out) {
        let Some(job) = job else { continue };
        match start::<N>(job.a, job.eta, job.v, &mut l.a) {
            Start::Done(ok) => *out = Some(ok),
            Start::Run { shift } => l.shift = Some(shift),
        }
    }
    // Step 1 (`tridiagonalise`), one reflector of each problem in turn.
    for k in 0..N.saturating_sub(2) {
        for l in lanes.iter_mut().filter(|l| l.shift.is_some()) {
            reflect(&mut l.a, &mut l.q, &mut l.d, &mut l.e, k);
        }
    }
    for l in lanes.iter_mut().filter(|l| l.shift.is_some()) {
        tridiagonal_tail(&l.a, &mut l.d, &mut l.e);
    }
    // Step 2 (`ql`), one rotation of each problem in turn (one that has finished, or waits,
    // idles).
    let mut runs = lanes.each_mut().map(|l| {
        l.shift
            .is_some()
            .then(|| QlRun::new(&mut l.d, &mut l.e, &mut l.q))
    });
    loop {
        let mut any = false;
        for run in runs.iter_mut().flatten() {
            if run.ready() {
                run.step();
                any = true;
            }
        }
        if !any {
            break;
        }
    }
    let converged = runs.map(|r| r.is_some_and(|r| r.done == Some(true)));
    for (((job, l), ok), out) in jobs.iter_mut().zip(&mut lanes).zip(converged).zip(&mut out) {
        if let (Some(job), Some(shift)) = (job, l.shift) {
            *out = Some(ok && finish::<N, SORT>(&mut l.d, &mut l.q, shift, job.eta, job.v));
        }
    }
    out
}

/// `v[i][j] = q[j][i]`: eigenvectors as the columns of the row-major output.
#[inline]
fn write_vectors<const N: usize>(q: &[[f64; N]; N], v_flat: &mut [f64]) {
    for i in 0..N {
        for j in 0..N {
            v_flat[i * N + j] = q[j][i];
        }
    }
}

/// Step 1: `A = Q T Qᵀ`; writes `T`'s diagonal into `d`, its off-diagonal (`e_i` couples `i` and
/// `i+1`) into `e` (`e_{N−1} = 0`) and `Q`'s columns into the rows of `q` (which start as `I`).
#[inline]
fn tridiagonalise<const N: usize>(
    a: &mut [[f64; N]; N],
    q: &mut [[f64; N]; N],
    d: &mut [f64; N],
    e: &mut [f64; N],
) {
    for k in 0..N.saturating_sub(2) {
        reflect(a, q, d, e, k);
    }
    tridiagonal_tail(a, d, e);
}

/// Column `k` of [`tridiagonalise`]: the reflector `P_k` applied to `A` and accumulated in `Q`.
#[inline(always)]
fn reflect<const N: usize>(
    a: &mut [[f64; N]; N],
    q: &mut [[f64; N]; N],
    d: &mut [f64; N],
    e: &mut [f64; N],
    k: usize,
) {
    let x0 = a[k + 1][k];
    let mut tail = 0.0;
    for i in k + 2..N {
        tail += a[i][k] * a[i][k];
    }
    if x0 * x0 + tail < NEGLIGIBLE * NEGLIGIBLE {
        // Already reduced in this column, up to entries below NEGLIGIBLE (≪ ε max |A|, since
        // max |A| ≥ 1 here): dropping them is a backward error far below rounding, whereas
        // a reflector built from subnormal squares would not be orthogonal.
        d[k] = a[k][k];
        e[k] = x0;
        return;
    }
    let norm = (x0 * x0 + tail).sqrt();
    let alpha = if x0 >= 0.0 { -norm } else { norm };
    // u = (x − α e₁) / ‖x − α e₁‖, ‖x − α e₁‖² = (x₀ − α)² + tail.
    let mut u = [0.0f64; N];
    let u0 = x0 - alpha;
    let inv = 1.0 / (u0 * u0 + tail).sqrt();
    u[k + 1] = u0 * inv;
    for i in k + 2..N {
        u[i] = a[i][k] * inv;
    }
    // p = A₂₂ u, γ = uᵀp, w = p − γ u.
    let mut p = [0.0f64; N];
    let mut gamma = 0.0;
    for i in k + 1..N {
        let mut s = 0.0;
        for j in k + 1..N {
            s += a[i][j] * u[j];
        }
        p[i] = s;
        gamma += u[i] * s;
    }
    for i in k + 1..N {
        p[i] -= gamma * u[i];
    }
    for i in k + 1..N {
        for j in k + 1..N {
            a[i][j] -= 2.0 * (u[i] * p[j] + p[i] * u[j]);
        }
    }
    d[k] = a[k][k];
    e[k] = alpha;
    // Q ← Q P: column j of Q loses 2 u_j (Q u).
    let mut qu = [0.0f64; N];
    for j in k + 1..N {
        for r in 0..N {
            qu[r] += u[j] * q[j][r];
        }
    }
    for j in k + 1..N {
        let f = 2.0 * u[j];
        for r in 0..N {
            q[j][r] -= f * qu[r];
        }
    }
}

/// The last two diagonal entries and the last off-diagonal of [`tridiagonalise`].
#[inline(always)]
fn tridiagonal_tail<const N: usize>(a: &[[f64; N]; N], d: &mut [f64; N], e: &mut [f64; N]) {
    if N >= 2 {
        d[N - 2] = a[N - 2][N - 2];
        e[N - 2] = a[N - 1][N - 2];
    }
    d[N - 1] = a[N - 1][N - 1];
    e[N - 1] = 0.0;
}

/// The first negligible off-diagonal at or below `l` (`N − 1` if none).
#[inline(always)]
fn first_negligible<const N: usize>(d: &[f64; N], e: &[f64; N], l: usize) -> usize {
    let mut m = l;
    while m + 1 < N {
        let dd = d[m].abs() + d[m + 1].abs();
        if e[m].abs() <= f64::EPSILON * dd || e[m].abs() < NEGLIGIBLE {
            break;
        }
        m += 1;
    }
    m
}

/// A 2×2 block `l, l+1`: diagonalise it directly with one Jacobi rotation,
/// `t = tan φ = sgn θ / (|θ| + sqrt(θ² + 1))`, `θ = (d_{l+1} − d_l) / (2 e_l)`.
#[inline(always)]
fn jacobi_2x2<const N: usize>(d: &mut [f64; N], e: &mut [f64; N], q: &mut [[f64; N]; N], l: usize) {
    let (c, s, t) = super::jacobi::rotation(e[l], d[l], d[l + 1]);
    d[l] -= t * e[l];
    d[l + 1] += t * e[l];
    e[l] = 0.0;
    let (lo, hi) = q.split_at_mut(l + 1);
    let (ql, ql1) = (&mut lo[l], &mut hi[0]);
    for k in 0..N {
        let (x, y) = (ql[k], ql1[k]);
        ql[k] = c * x - s * y;
        ql1[k] = s * x + c * y;
    }
}

/// Shift: the eigenvalue of the top 2×2 block nearest d_l, d_l − e_l²/(δ + sgn δ · q),
/// δ = ½(d_{l+1} − d_l), q = sqrt(δ² + e_l²) (one division on the chain); returned as
/// g = d_m − shift. Where the squares would underflow, the same with θ = δ/e_l:
/// e_l / (θ + sgn θ · sqrt(θ² + 1)).
#[inline(always)]
fn shifted_start<const N: usize>(d: &[f64; N], e: &[f64; N], l: usize, m: usize) -> f64 {
    let half_gap = 0.5 * (d[l + 1] - d[l]);
    let q2 = half_gap * half_gap + e[l] * e[l];
    if q2 >= 1e-200 {
        d[m] - d[l] + e[l] * e[l] / (half_gap + q2.sqrt().copysign(half_gap))
    } else {
        let theta = (d[l + 1] - d[l]) / (2.0 * e[l]);
        let r = if theta.abs() > 1e150 {
            theta.abs()
        } else {
            (theta * theta + 1.0).sqrt()
        };
        d[m] - d[l] + e[l] / (theta + r.copysign(theta))
    }
}

/// The state of one QL sweep's rotation chain (`s, c, p, g` as in the loop of [`ql`]).
#[derive(Clone, Copy)]
struct Chain {
    s: f64,
    c: f64,
    p: f64,
    g: f64,
}

/// One rotation of a sweep's chain, at rows `i, i+1` of the block ending at `m`. Returns
/// `false` if the chain decoupled (`r = 0`), after deflating.
#[inline(always)]
fn rotate<const N: usize>(
    d: &mut [f64; N],
    e: &mut [f64; N],
    q: &mut [[f64; N]; N],
    i: usize,
    m: usize,
    ch: &mut Chain,
) -> bool {
    let f = ch.s * e[i];
    let b = ch.c * e[i];
    let r = hypot_scaled(f, ch.g);
    e[i + 1] = r;
    if r == 0.0 {
        // The chain decoupled: deflate and start again.
        d[i + 1] -= ch.p;
        e[m] = 0.0;
        return false;
    }
    // Two independent divisions: shorter dependency chain than 1/r then two products.
    ch.s = f / r;
    ch.c = ch.g / r;
    let (s, c) = (ch.s, ch.c);
    let gg = d[i + 1] - ch.p;
    let rr = (d[i] - gg) * s + 2.0 * c * b;
    ch.p = s * rr;
    d[i + 1] = gg + ch.p;
    ch.g = c * rr - b;
    let (lo, hi) = q.split_at_mut(i + 1);
    let (qi, qi1) = (&mut lo[i], &mut hi[0]);
    for k in 0..N {
        let (x, y) = (qi[k], qi1[k]);
        qi1[k] = s * x + c * y;
        qi[k] = c * x - s * y;
    }
    true
}

/// Step 2: implicit-shift QL on the tridiagonal `(d, e)`, rotating the eigenvector rows of `q`.
#[inline]
fn ql<const N: usize>(d: &mut [f64; N], e: &mut [f64; N], q: &mut [[f64; N]; N]) -> bool {
    for l in 0..N {
        let mut iter = 0;
        loop {
            let m = first_negligible(d, e, l);
            if m == l {
                break;
            }
            if m == l + 1 {
                jacobi_2x2(d, e, q, l);
                break;
            }
            iter += 1;
            if iter > MAX_ITER_PER_EIGENVALUE {
                return false;
            }
            let mut ch = Chain {
                s: 1.0,
                c: 1.0,
                p: 0.0,
                g: shifted_start(d, e, l, m),
            };
            let mut early = false;
            let mut i = m;
            while i > l {
                i -= 1;
                if !rotate(d, e, q, i, m, &mut ch) {
                    early = true;
                    break;
                }
            }
            if early {
                continue;
            }
            d[l] -= ch.p;
            e[l] = ch.g;
            e[m] = 0.0;
        }
    }
    d.iter().all(|x| x.is_finite())
}

/// One problem's progress through [`ql`], resumable one rotation at a time.
struct QlRun<'a, const N: usize> {
    d: &'a mut [f64; N],
    e: &'a mut [f64; N],
    q: &'a mut [[f64; N]; N],
    l: usize,
    iter: usize,
    /// The sweep in progress: block `l … m`, next rotation at `i − 1`.
    m: usize,
    i: usize,
    ch: Chain,
    in_chain: bool,
    /// `Some(converged)` once finished.
    done: Option<bool>,
}

impl<'a, const N: usize> QlRun<'a, N> {
    fn new(d: &'a mut [f64; N], e: &'a mut [f64; N], q: &'a mut [[f64; N]; N]) -> Self {
        QlRun {
            d,
            e,
            q,
            l: 0,
            iter: 0,
            m: 0,
            i: 0,
            ch: Chain {
                s: 1.0,
                c: 1.0,
                p: 0.0,
                g: 0.0,
            },
            in_chain: false,
            done: None,
        }
    }

    /// [`ql`]'s outer loops up to the start of the next rotation chain, or to the end.
    #[inline(always)]
    fn advance(&mut self) {
        loop {
            let l = self.l;
            if l >= N {
                self.done = Some(self.d.iter().all(|x| x.is_finite()));
                return;
            }
            let m = first_negligible(self.d, self.e, l);
            if m == l {
                self.l += 1;
                self.iter = 0;
                continue;
            }
            if m == l + 1 {
                jacobi_2x2(self.d, self.e, self.q, l);
                self.l += 1;
                self.iter = 0;
                continue;
            }
            self.iter += 1;
            if self.iter > MAX_ITER_PER_EIGENVALUE {
                self.done = Some(false);
                return;
            }
            self.ch = Chain {
                s: 1.0,
                c: 1.0,
                p: 0.0,
                g: shifted_start(self.d, self.e, l, m),
            };
            self.m = m;
            self.i = m;
            self.in_chain = true;
            return;
        }
    }

    /// The next rotation of the chain in progress (and the sweep's end after the last).
    #[inline(always)]
    fn step(&mut self) {
        self.i -= 1;
        let (i, m, l) = (self.i, self.m, self.l);
        if !rotate(self.d, self.e, self.q, i, m, &mut self.ch) {
            self.in_chain = false;
            return;
        }
        if i == l {
            self.d[l] -= self.ch.p;
            self.e[l] = self.ch.g;
            self.e[m] = 0.0;
            self.in_chain = false;
        }
    }

    /// Starts the next chain if none is running; whether one is.
    #[inline(always)]
    fn ready(&mut self) -> bool {
        if !self.in_chain && self.done.is_none() {
            self.advance();
        }
        self.in_chain
    }
}
