//! Symmetric eigendecomposition for small fixed sizes (`d ≤ 8`): Householder
//! tridiagonalisation followed by implicit-shift QL, on stack arrays sized at compile time.
//!
//! 1. **Tridiagonalise.** For `k = 0 … d−3` the reflector `P_k = I − 2uuᵀ` (`‖u‖ = 1`) maps
//!    `x = A[k+1.., k]` to `∓‖x‖ e₁` (sign opposite to `x₀`, so `u ∝ x + sgn(x₀)‖x‖e₁` has no
//!    cancellation). With `p = A₂₂u`, `w = p − (uᵀp)u` the trailing block becomes
//!    `P A₂₂ P = A₂₂ − 2(uwᵀ + wuᵀ)`. Accumulating `Q = P₀P₁⋯` gives `A = Q T Qᵀ`.
//! 2. **QL.** On `T` (diagonal `d`, off-diagonal `e`), each sweep over the unreduced block
//!    `l … m` is a chain of Givens rotations from the bottom, started from the shift of the top
//!    2×2 block nearest `d_l` (Wilkinson's choice); it deflates when `|e_m| ≤ ε (|d_m| + |d_{m+1}|)`.
//!    The rotations are applied to the columns of `Q`, which become the eigenvectors.
//! 3. **Sort** ascending (as faer does), moving the eigenvectors along.
//!
//! The matrix is first multiplied by a power of two so its largest entry lies in `[1, 4)`
//! (exact, so nothing can overflow or underflow on the way); the eigenvalues are scaled back.
//! Accuracy is the usual backward-stable one: `‖AV − VΛ‖ ≈ ε‖A‖`, `‖VᵀV − I‖ ≈ ε`
//! (checked by `tests/explore_symeig.rs`).

/// Largest dimension solved here; above it the solver uses faer's eigendecomposition.
pub const SMALL_MAX_DIM: usize = 8;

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

fn fixed<const N: usize, const SORT: bool>(
    a_flat: &[f64],
    eta: &mut [f64],
    v_flat: &mut [f64],
) -> bool {
    // Lower triangle into a full symmetric array.
    let mut a = [[0.0f64; N]; N];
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
        return false;
    }
    // `q[j]` is column j of Q (then of V), stored as a row for contiguous updates.
    let mut q = [[0.0f64; N]; N];
    for (j, row) in q.iter_mut().enumerate() {
        row[j] = 1.0;
    }
    if max == 0.0 {
        eta[..N].fill(0.0);
        write_vectors(&q, v_flat);
        return true;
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

    let mut d = [0.0f64; N];
    let mut e = [0.0f64; N];
    tridiagonalise(&mut a, &mut q, &mut d, &mut e);
    if !ql(&mut d, &mut e, &mut q) {
        return false;
    }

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
    write_vectors(&q, v_flat);
    true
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
        let x0 = a[k + 1][k];
        let mut tail = 0.0;
        for i in k + 2..N {
            tail += a[i][k] * a[i][k];
        }
        if x0 * x0 + tail < 1e-200 {
            // Already reduced in this column, up to entries below 1e-100 (≪ ε max |A|, since
            // max |A| ≥ 1 here): dropping them is a backward error far below rounding, whereas
            // a reflector built from subnormal squares would not be orthogonal.
            d[k] = a[k][k];
            e[k] = x0;
            continue;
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
    if N >= 2 {
        d[N - 2] = a[N - 2][N - 2];
        e[N - 2] = a[N - 1][N - 2];
    }
    d[N - 1] = a[N - 1][N - 1];
    e[N - 1] = 0.0;
}

/// Step 2: implicit-shift QL on the tridiagonal `(d, e)`, rotating the eigenvector rows of `q`.
#[inline]
fn ql<const N: usize>(d: &mut [f64; N], e: &mut [f64; N], q: &mut [[f64; N]; N]) -> bool {
    for l in 0..N {
        let mut iter = 0;
        loop {
            // The first negligible off-diagonal at or below l.
            let mut m = l;
            while m + 1 < N {
                let dd = d[m].abs() + d[m + 1].abs();
                if e[m].abs() <= f64::EPSILON * dd || e[m].abs() < f64::MIN_POSITIVE {
                    break;
                }
                m += 1;
            }
            if m == l {
                break;
            }
            if m == l + 1 {
                // A 2×2 block: diagonalise it directly with one Jacobi rotation,
                // t = tan φ = sgn θ / (|θ| + sqrt(θ² + 1)), θ = (d_{l+1} − d_l) / (2 e_l).
                let theta = (d[l + 1] - d[l]) / (2.0 * e[l]);
                let t = if theta.abs() > 1e150 {
                    0.5 / theta
                } else {
                    let t = 1.0 / (theta.abs() + (theta * theta + 1.0).sqrt());
                    if theta < 0.0 { -t } else { t }
                };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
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
                break;
            }
            iter += 1;
            if iter > MAX_ITER_PER_EIGENVALUE {
                return false;
            }
            // Shift: the eigenvalue of the top 2×2 block nearest d_l, d_l − e_l²/(δ + sgn δ · q),
            // δ = ½(d_{l+1} − d_l), q = sqrt(δ² + e_l²) (one division on the chain); written as
            // g = d_m − shift. Where the squares would underflow, the same with θ = δ/e_l:
            // e_l / (θ + sgn θ · sqrt(θ² + 1)).
            let half_gap = 0.5 * (d[l + 1] - d[l]);
            let q2 = half_gap * half_gap + e[l] * e[l];
            let mut g = if q2 >= 1e-200 {
                d[m] - d[l] + e[l] * e[l] / (half_gap + q2.sqrt().copysign(half_gap))
            } else {
                let theta = (d[l + 1] - d[l]) / (2.0 * e[l]);
                let r = if theta.abs() > 1e150 {
                    theta.abs()
                } else {
                    (theta * theta + 1.0).sqrt()
                };
                d[m] - d[l] + e[l] / (theta + r.copysign(theta))
            };
            let (mut s, mut c, mut p) = (1.0f64, 1.0f64, 0.0f64);
            let mut early = false;
            let mut i = m;
            while i > l {
                i -= 1;
                let f = s * e[i];
                let b = c * e[i];
                let r = hypot_scaled(f, g);
                e[i + 1] = r;
                if r == 0.0 {
                    // The chain decoupled: deflate and start again.
                    d[i + 1] -= p;
                    e[m] = 0.0;
                    early = true;
                    break;
                }
                // Two independent divisions: shorter dependency chain than 1/r then two products.
                s = f / r;
                c = g / r;
                let gg = d[i + 1] - p;
                let rr = (d[i] - gg) * s + 2.0 * c * b;
                p = s * rr;
                d[i + 1] = gg + p;
                g = c * rr - b;
                let (lo, hi) = q.split_at_mut(i + 1);
                let (qi, qi1) = (&mut lo[i], &mut hi[0]);
                for k in 0..N {
                    let (x, y) = (qi[k], qi1[k]);
                    qi1[k] = s * x + c * y;
                    qi[k] = c * x - s * y;
                }
            }
            if early {
                continue;
            }
            d[l] -= p;
            e[l] = g;
            e[m] = 0.0;
        }
    }
    d.iter().all(|x| x.is_finite())
}
