//! Lean matrix–vector kernels for one row through a dense layer (the `B = 1` exploration path
//! of [`super::qub`]), over the layer's own weight memory (no copies, no tape).
//!
//! A layer stores `W` column-major `in × out` (PyTorch's `out × in` row-major), so
//!
//! - the forward `y = xᵀW + b` is one dot product per output over a contiguous column
//!   ([`dot_cols`]), and
//! - the input adjoint `x̄ = W ȳ` is a sum of columns scaled by `ȳ_j` ([`axpy_cols`]), where
//!   columns with `ȳ_j = 0` (units a ReLU switched off) are skipped: they add nothing.
//!
//! Every result has a fixed summation order written out explicitly (16 interleaved lanes
//! combined by a fixed tree for dot products, column order for the scaled sums), with separate
//! multiplies and adds (no fused multiply–add), so the bits are the same for every instruction
//! set: the code is compiled three times — AVX-512, AVX2 and the baseline — and the widest one
//! the CPU has is chosen at run time; LLVM vectorises the fixed lane structure but may not
//! reorder it. For f32 the AVX-512 and AVX2 builds of the hot kernels are written with
//! intrinsics (the portable 16-lane value spills its accumulators to the stack when compiled
//! for AVX2's 16 registers of 8 lanes; the intrinsics keep them in registers: one `h + H` row,
//! HalfCheetah dims, 16.2 → 11.4 µs on Zen 3). The order differs from faer's matmuls, so
//! results agree with the tape's to rounding, not to the bit.

// The kernels index several buffers with the same offsets.
#![allow(clippy::needless_range_loop)]

use crate::autodiff::Real;

/// Lanes of a dot product (one AVX-512 register of f32).
pub const LANES: usize = 16;

/// Sixteen lanes held as one value (so LLVM keeps it in registers and vectorises its ops).
#[derive(Clone, Copy)]
struct V<T>([T; LANES]);

impl<T: Real> V<T> {
    #[inline(always)]
    fn zero() -> Self {
        V([T::ZERO; LANES])
    }
    #[inline(always)]
    fn load(s: &[T]) -> Self {
        let a: &[T; LANES] = s[..LANES].try_into().expect("16 entries");
        V(*a)
    }
    #[inline(always)]
    fn splat(v: T) -> Self {
        V([v; LANES])
    }
    /// `self + w ⊙ x` (a multiply, then an add: no fusion).
    #[inline(always)]
    fn add_mul(self, w: Self, x: Self) -> Self {
        let mut r = self.0;
        for l in 0..LANES {
            r[l] += w.0[l] * x.0[l];
        }
        V(r)
    }
    /// The fixed halving tree: `(l, l+8)`, then `(l, l+4)`, `(l, l+2)`, `(0, 1)`.
    #[inline(always)]
    fn reduce(self) -> T {
        let a = self.0;
        let mut b = [T::ZERO; 8];
        for l in 0..8 {
            b[l] = a[l] + a[l + 8];
        }
        let mut c = [T::ZERO; 4];
        for l in 0..4 {
            c[l] = b[l] + b[l + 4];
        }
        let e = [c[0] + c[2], c[1] + c[3]];
        e[0] + e[1]
    }
}

/// `y_j = b_j + Σ_i W[i, j] x_i` for `j < out` (`W` column-major `in × out`, `x.len() == in`).
///
/// Order: lane `l` sums `W[i, j] x_i` for `i ≡ l (mod 16)` in increasing `i` (the last chunk of
/// 16 may be partial: its missing lanes are left as they are), the lanes are combined by a
/// fixed halving tree ([`V::reduce`]), then the bias is added.
///
/// `isa` must come from [`detect`]; f32 on AVX-512 runs [`dot_cols_f32_avx512`], the same sums.
#[inline(always)]
pub fn dot_cols<T: Real>(isa: Isa, w: &[T], x: &[T], bias: &[T], y: &mut [T]) {
    let n = x.len();
    let out = y.len();
    assert_eq!(w.len(), n * out, "dot_cols: weight length");
    assert_eq!(bias.len(), out, "dot_cols: bias length");
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx512
        && let (Some(w), Some(x), Some(b)) = (T::as_f32s(w), T::as_f32s(x), T::as_f32s(bias))
    {
        // SAFETY: `detect` found AVX-512F on this CPU.
        unsafe { dot_cols_f32_avx512(w, x, b, |j, v| y[j] = T::from_f64(v as f64)) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx2
        && let (Some(w), Some(x), Some(b)) = (T::as_f32s(w), T::as_f32s(x), T::as_f32s(bias))
    {
        // SAFETY: `detect` found AVX2 on this CPU.
        unsafe { dot_cols_f32_avx2(w, x, b, |j, v| y[j] = T::from_f64(v as f64)) };
        return;
    }
    let _ = isa;
    let full = n / LANES * LANES;
    let rem = n - full;
    for j in 0..out {
        let c = &w[j * n..(j + 1) * n];
        let mut a = V::zero();
        for (xc, wc) in x[..full]
            .chunks_exact(LANES)
            .zip(c[..full].chunks_exact(LANES))
        {
            a = a.add_mul(V::load(wc), V::load(xc));
        }
        for l in 0..rem {
            a.0[l] += c[full + l] * x[full + l];
        }
        y[j] = a.reduce() + bias[j];
    }
}

/// [`dot_cols`] for f32 with AVX-512 intrinsics: the same lane structure (lane `l` = entries
/// `i ≡ l mod 16`, multiply then add, the partial chunk by masked lanes), the same reduction
/// tree, eight columns at a time. Writes through `put(j, y_j)`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn dot_cols_f32_avx512(w: &[f32], x: &[f32], bias: &[f32], mut put: impl FnMut(usize, f32)) {
    use std::arch::x86_64::*;
    let n = x.len();
    let out = bias.len();
    assert_eq!(w.len(), n * out, "dot_cols: weight length");
    let full = n / LANES * LANES;
    let rem = n - full;
    let mask: __mmask16 = ((1u32 << rem) - 1) as __mmask16;
    let (wp, xp) = (w.as_ptr(), x.as_ptr());
    // Loads at entry offset `o` of `w` (or `x`): full chunks need `o + 16 ≤` the length, the
    // partial chunk reads only the `rem` lanes of `mask` (masked-off lanes are not accessed).
    // Every offset below is `c·n + o` with `c < out` and `o + 16 ≤ full ≤ n` (full chunks) or
    // `o = full` (partial chunk, `full + rem = n`), inside the `n·out` entries of `w`.
    // SAFETY (for the `unsafe` blocks below): the offsets are in bounds as just argued.
    let ld_w = |o: usize| unsafe { _mm512_loadu_ps(wp.add(o)) };
    let ld_w_rem = |o: usize| unsafe { _mm512_maskz_loadu_ps(mask, wp.add(o)) };
    const G: usize = 8;
    let mut j = 0;
    while j + G <= out {
        let base = j * n;
        let mut acc = [_mm512_setzero_ps(); G];
        let mut o = 0;
        while o < full {
            // SAFETY: `o + 16 ≤ full ≤ n = x.len()`.
            let xv = unsafe { _mm512_loadu_ps(xp.add(o)) };
            for (k, a) in acc.iter_mut().enumerate() {
                *a = _mm512_add_ps(*a, _mm512_mul_ps(ld_w(base + k * n + o), xv));
            }
            o += LANES;
        }
        if rem > 0 {
            // SAFETY: the `rem` masked lanes at `full` are the last entries of `x`.
            let xv = unsafe { _mm512_maskz_loadu_ps(mask, xp.add(full)) };
            for (k, a) in acc.iter_mut().enumerate() {
                let p = _mm512_mul_ps(ld_w_rem(base + k * n + full), xv);
                *a = _mm512_mask_add_ps(*a, mask, *a, p);
            }
        }
        for (k, &a) in acc.iter().enumerate() {
            put(j + k, reduce_avx512(a) + bias[j + k]);
        }
        j += G;
    }
    while j < out {
        let base = j * n;
        let mut a = _mm512_setzero_ps();
        let mut o = 0;
        while o < full {
            // SAFETY: `o + 16 ≤ full ≤ n = x.len()`.
            let xv = unsafe { _mm512_loadu_ps(xp.add(o)) };
            a = _mm512_add_ps(a, _mm512_mul_ps(ld_w(base + o), xv));
            o += LANES;
        }
        if rem > 0 {
            // SAFETY: as above.
            let xv = unsafe { _mm512_maskz_loadu_ps(mask, xp.add(full)) };
            let p = _mm512_mul_ps(ld_w_rem(base + full), xv);
            a = _mm512_mask_add_ps(a, mask, a, p);
        }
        put(j, reduce_avx512(a) + bias[j]);
        j += 1;
    }
}

/// Forward and reverse of a layer in one pass over `W` (the last hidden layer of a
/// one-output network, whose output adjoint `v_j` per unit is known before the forward):
/// `z_j = b_j + Σ_i W[i, j] x_i` as in [`dot_cols`]; `z̄_j = v_j` if `!relu` or `z_j > 0`,
/// else `0`; `x̄ = W z̄` as in [`axpy_cols`] (`lo = 0`, all rows). Same bits as the two
/// separately; column `j`'s scaled add follows its dot product while it is still in L1.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub fn dot_axpy_cols<T: Real>(
    isa: Isa,
    w: &[T],
    x: &[T],
    bias: &[T],
    relu: bool,
    v: &[T],
    z: &mut [T],
    xbar: &mut [T],
) {
    let n = x.len();
    let out = z.len();
    assert_eq!(w.len(), n * out, "dot_axpy_cols: weight length");
    assert_eq!(bias.len(), out, "dot_axpy_cols: bias length");
    assert_eq!(v.len(), out, "dot_axpy_cols: adjoint length");
    assert_eq!(xbar.len(), n, "dot_axpy_cols: input adjoint length");
    xbar.fill(T::ZERO);
    let zbar = |zj: T, vj: T| if relu && zj <= T::ZERO { T::ZERO } else { vj };
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx512
        && let (Some(wf), Some(xf), Some(bf), Some(vf)) = (
            T::as_f32s(w),
            T::as_f32s(x),
            T::as_f32s(bias),
            T::as_f32s(v),
        )
    {
        let mut put = |j: usize, val: f32| z[j] = T::from_f64(val as f64);
        // SAFETY (each arm): `detect` found AVX-512F on this CPU.
        fn copy<T: Real, const NC: usize>(acc: [[f32; LANES]; NC], xbar: &mut [T]) {
            for (xb, a) in xbar.chunks_exact_mut(LANES).zip(&acc) {
                for (o, &val) in xb.iter_mut().zip(a) {
                    *o = T::from_f64(val as f64);
                }
            }
        }
        let done = match n {
            256 => unsafe { dot_axpy_regs_f32_avx512::<16>(wf, xf, bf, relu, vf, &mut put) }
                .map(|a| copy(a, xbar)),
            128 => unsafe { dot_axpy_regs_f32_avx512::<8>(wf, xf, bf, relu, vf, &mut put) }
                .map(|a| copy(a, xbar)),
            64 => unsafe { dot_axpy_regs_f32_avx512::<4>(wf, xf, bf, relu, vf, &mut put) }
                .map(|a| copy(a, xbar)),
            _ => None,
        };
        if done.is_some() {
            return;
        }
        // Blocks of 8 columns: their dot products, then their scaled adds (columns in L1).
        let mut j = 0;
        while j < out {
            let g = (out - j).min(8);
            let cols = &wf[j * n..(j + g) * n];
            // SAFETY: `detect` found AVX-512F on this CPU.
            unsafe {
                dot_cols_f32_avx512(cols, xf, &bf[j..j + g], |k, val| {
                    z[j + k] = T::from_f64(val as f64)
                })
            };
            for k in 0..g {
                let zb = zbar(z[j + k], v[j + k]);
                if zb != T::ZERO {
                    let c = &w[(j + k) * n..(j + k + 1) * n];
                    for (xb, &wi) in xbar.iter_mut().zip(c) {
                        *xb += wi * zb;
                    }
                }
            }
            j += g;
        }
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx2
        && x.len().is_multiple_of(AVX2_AXPY_ROWS)
        && let (Some(wf), Some(xf), Some(bf), Some(vf), Some(xbf)) = (
            T::as_f32s(w),
            T::as_f32s(x),
            T::as_f32s(bias),
            T::as_f32s(v),
            T::as_f32s_mut(xbar),
        )
    {
        let mut put = |j: usize, val: f32| z[j] = T::from_f64(val as f64);
        // SAFETY: `detect` found AVX2 on this CPU.
        unsafe { dot_axpy_f32_avx2(wf, xf, bf, relu, vf, &mut put, xbf) };
        return;
    }
    let _ = isa;
    dot_cols(Isa::Baseline, w, x, bias, z);
    for j in 0..out {
        let zb = zbar(z[j], v[j]);
        if zb != T::ZERO {
            let c = &w[j * n..(j + 1) * n];
            for (xb, &wi) in xbar.iter_mut().zip(c) {
                *xb += wi * zb;
            }
        }
    }
}

/// [`dot_axpy_cols`] for f32 with AVX-512 when `n = 16·NC` (`NC ≤ 16`): the input `x` and the
/// whole input adjoint `x̄` (NC registers each) stay in registers while the columns stream
/// past once, in blocks of 16: their dot products one column after another
/// ([`dot_cols_f32_avx512`]'s lane structure and reduction tree; the out-of-order core overlaps
/// the columns' add chains, so interleaving them gains nothing — measured), then the scaled
/// adds of the block's columns with `z̄_j ≠ 0`, in increasing `j`, each a multiply then an add
/// (the order of [`axpy_cols`]), while the block's 16 KB are still in L1. The active columns
/// of a block are listed without branching on their values. Writes `z_j` through `put` and
/// returns `x̄` as NC chunks of 16 (always `Some`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn dot_axpy_regs_f32_avx512<const NC: usize>(
    w: &[f32],
    x: &[f32],
    bias: &[f32],
    relu: bool,
    v: &[f32],
    mut put: impl FnMut(usize, f32),
) -> Option<[[f32; LANES]; NC]> {
    use std::arch::x86_64::*;
    let n = NC * LANES;
    let out = bias.len();
    assert_eq!(x.len(), n, "dot_axpy_cols: input length");
    assert_eq!(w.len(), n * out, "dot_axpy_cols: weight length");
    assert_eq!(v.len(), out, "dot_axpy_cols: adjoint length");
    let (wp, xp) = (w.as_ptr(), x.as_ptr());
    // Every load below is at entry `c·n + 16·q` of `w` with `c < out`, `q < NC` (16 entries,
    // inside the `n·out` entries of `w`), or at `16·q` of `x` (inside its `n` entries).
    // SAFETY (for the `unsafe` blocks below): the offsets are in bounds as just argued.
    let ld_w = |o: usize| unsafe { _mm512_loadu_ps(wp.add(o)) };
    let ld_x = |q: usize| unsafe { _mm512_loadu_ps(xp.add(q * LANES)) };
    let mut xs = [_mm512_setzero_ps(); NC];
    for (q, r) in xs.iter_mut().enumerate() {
        *r = ld_x(q);
    }
    let dot1 = |c: usize| -> f32 {
        let mut a = _mm512_setzero_ps();
        for (q, &xv) in xs.iter().enumerate() {
            a = _mm512_add_ps(a, _mm512_mul_ps(ld_w(c * n + q * LANES), xv));
        }
        reduce_avx512(a) + bias[c]
    };
    let mut xb = [_mm512_setzero_ps(); NC];
    const BLK: usize = 16;
    let mut zs = [0.0f32; BLK];
    let mut act = [(0usize, 0.0f32); BLK];
    let mut j = 0;
    while j < out {
        let g = (out - j).min(BLK);
        for k in 0..g {
            zs[k] = dot1(j + k);
        }
        let mut na = 0;
        for k in 0..g {
            let zj = zs[k];
            put(j + k, zj);
            let zb = if relu && zj <= 0.0 { 0.0 } else { v[j + k] };
            act[na] = (j + k, zb);
            na += usize::from(zb != 0.0);
        }
        for &(c, zb) in &act[..na] {
            let s = _mm512_set1_ps(zb);
            for (q, a) in xb.iter_mut().enumerate() {
                *a = _mm512_add_ps(*a, _mm512_mul_ps(ld_w(c * n + q * LANES), s));
            }
        }
        j += g;
    }
    let mut res = [[0.0f32; LANES]; NC];
    for (r, a) in res.iter_mut().zip(&xb) {
        // SAFETY: `r` holds 16 f32.
        unsafe { _mm512_storeu_ps(r.as_mut_ptr(), *a) };
    }
    Some(res)
}

/// [`V::reduce`]'s halving tree on lanes 0–7 (`a0`) and 8–15 (`a1`) of a dot product:
/// `(l, l+8)`, `(l, l+4)`, `(l, l+2)`, `(0, 1)`, in registers.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,avx")]
#[inline]
fn reduce_avx2(a0: std::arch::x86_64::__m256, a1: std::arch::x86_64::__m256) -> f32 {
    use std::arch::x86_64::*;
    let b = _mm256_add_ps(a0, a1);
    let c = _mm_add_ps(_mm256_castps256_ps128(b), _mm256_extractf128_ps::<1>(b));
    let e = _mm_add_ps(c, _mm_movehl_ps(c, c));
    _mm_cvtss_f32(_mm_add_ss(e, _mm_shuffle_ps::<1>(e, e)))
}

/// [`reduce_avx2`] on the two 8-lane halves of one AVX-512 register (the same tree).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn reduce_avx512(a: std::arch::x86_64::__m512) -> f32 {
    use std::arch::x86_64::*;
    let hi = _mm512_shuffle_f32x4::<0b11_10_11_10>(a, a);
    reduce_avx2(_mm512_castps512_ps256(a), _mm512_castps512_ps256(hi))
}

/// [`dot_cols`] for f32 with AVX2 intrinsics: the same sums — lane `l` of the 16 (two
/// registers of 8) takes `W[i, j] x_i` for `i ≡ l mod 16`, a multiply then an add, the
/// partial chunk only in its `rem` lanes (`+0` added to the others), then [`reduce_avx2`]
/// and the bias — four columns at a time (eight accumulators and the two registers of `x`, so
/// nothing spills, which the portable path compiled for AVX2 does). Writes through `put`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,avx")]
#[inline]
fn dot_cols_f32_avx2(w: &[f32], x: &[f32], bias: &[f32], mut put: impl FnMut(usize, f32)) {
    use std::arch::x86_64::*;
    let n = x.len();
    let out = bias.len();
    assert_eq!(w.len(), n * out, "dot_cols: weight length");
    let full = n / LANES * LANES;
    let rem = n - full;
    let (wp, xp) = (w.as_ptr(), x.as_ptr());
    // Every full-chunk load is at `c·n + o` of `w` (`c < out`) or `o` of `x`, with
    // `o + 16 ≤ full ≤ n`: 8 entries at `o` and 8 at `o + 8`, inside both slices; a partial
    // chunk's load of `w` at `o` only where `o + 16 ≤ w.len()`.
    // SAFETY (for the `unsafe` blocks below): the offsets are in bounds as just argued.
    let ld_w = |o: usize| unsafe { _mm256_loadu_ps(wp.add(o)) };
    let ld_x = |o: usize| unsafe { _mm256_loadu_ps(xp.add(o)) };
    // The partial chunk: lane `l < rem` gets `W[full + l, c] · x[full + l]` added (a multiply,
    // then an add, as the portable path); every other lane gets `+0` added, which leaves it as
    // it is: a lane starts at `+0` and only ever has products added, so it is never `−0`, and
    // `a + (+0) = a` for every other `a` (NaN included). `x`'s chunk is copied once into 16
    // zero-padded lanes; a column's chunk is loaded in place while its 16 entries lie inside
    // `w` (the lanes past `rem` belong to the next column and are masked to `+0` before the
    // multiply, so whatever they hold the product there is `+0 · +0`), else copied padded.
    let mut pad = [0.0f32; LANES];
    pad[..rem].copy_from_slice(&x[full..]);
    let mut keep = [0u32; LANES];
    keep[..rem].fill(u32::MAX);
    // SAFETY: `pad` and `keep` hold 16 entries of 4 bytes, 8 at offset 0 and 8 at offset 8.
    let (xt0, xt1, m0, m1) = unsafe {
        let kp = keep.as_ptr().cast::<f32>();
        (
            _mm256_loadu_ps(pad.as_ptr()),
            _mm256_loadu_ps(pad.as_ptr().add(8)),
            _mm256_loadu_ps(kp),
            _mm256_loadu_ps(kp.add(8)),
        )
    };
    let add_masked = |a: __m256, w: __m256, xt: __m256, m: __m256| {
        _mm256_add_ps(a, _mm256_mul_ps(_mm256_and_ps(w, m), xt))
    };
    let tail = |a0: &mut __m256, a1: &mut __m256, c: usize| {
        let o = c * n + full;
        let (w0, w1) = if o + LANES <= w.len() {
            (ld_w(o), ld_w(o + 8))
        } else {
            let mut wt = [0.0f32; LANES];
            wt[..rem].copy_from_slice(&w[o..o + rem]);
            // SAFETY: `wt` holds 16 f32, 8 at offset 0 and 8 at offset 8.
            unsafe {
                (
                    _mm256_loadu_ps(wt.as_ptr()),
                    _mm256_loadu_ps(wt.as_ptr().add(8)),
                )
            }
        };
        *a0 = add_masked(*a0, w0, xt0, m0);
        if rem > 8 {
            // Else all of lanes 8–15 would get `+0`.
            *a1 = add_masked(*a1, w1, xt1, m1);
        }
    };
    const G: usize = 4;
    let mut j = 0;
    while j < out {
        let g = (out - j).min(G);
        let mut a0 = [_mm256_setzero_ps(); G];
        let mut a1 = [_mm256_setzero_ps(); G];
        let mut o = 0;
        while o < full {
            let (x0, x1) = (ld_x(o), ld_x(o + 8));
            for k in 0..g {
                let b = (j + k) * n + o;
                a0[k] = _mm256_add_ps(a0[k], _mm256_mul_ps(ld_w(b), x0));
                a1[k] = _mm256_add_ps(a1[k], _mm256_mul_ps(ld_w(b + 8), x1));
            }
            o += LANES;
        }
        for k in 0..g {
            if rem > 0 {
                tail(&mut a0[k], &mut a1[k], j + k);
            }
            put(j + k, reduce_avx2(a0[k], a1[k]) + bias[j + k]);
        }
        j += g;
    }
}

/// Rows of `x̄` that [`dot_axpy_f32_avx2`] holds in registers at a time (eight of 8 lanes).
#[cfg(target_arch = "x86_64")]
const AVX2_AXPY_ROWS: usize = 64;

/// [`dot_axpy_cols`] for f32 with AVX2 when `n` is a multiple of 64: in blocks of 16 columns,
/// their dot products ([`dot_cols_f32_avx2`]), then the scaled adds of the block's columns
/// with `z̄_j ≠ 0`, in increasing `j`, each a multiply then an add (the order of
/// [`axpy_cols`]), while the block's 16 KB are still in L1 — 64 rows of `x̄` at a time held in
/// eight registers, so `x̄` is read and written once per block, not once per column.
/// `xbar` must hold `n` zeros on entry.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,avx")]
#[allow(clippy::too_many_arguments)]
fn dot_axpy_f32_avx2(
    w: &[f32],
    x: &[f32],
    bias: &[f32],
    relu: bool,
    v: &[f32],
    mut put: impl FnMut(usize, f32),
    xbar: &mut [f32],
) {
    use std::arch::x86_64::*;
    const ROWS: usize = AVX2_AXPY_ROWS;
    let n = x.len();
    let out = bias.len();
    assert!(
        n.is_multiple_of(ROWS),
        "dot_axpy_cols: input length {n} not a multiple of {ROWS}"
    );
    assert_eq!(w.len(), n * out, "dot_axpy_cols: weight length");
    assert_eq!(v.len(), out, "dot_axpy_cols: adjoint length");
    assert_eq!(xbar.len(), n, "dot_axpy_cols: input adjoint length");
    let wp = w.as_ptr();
    let xbp = xbar.as_mut_ptr();
    // Loads of `w` at `c·n + r + 8q` (`c < out`, `r + 64 ≤ n`, `q < 8`) and loads and stores
    // of `x̄` at `r + 8q`: 8 entries each, inside `w` (`n·out` entries) and `x̄` (`n`).
    // SAFETY (for the `unsafe` blocks below): the offsets are in bounds as just argued, and
    // `x̄` is not otherwise borrowed while `xbp` is used.
    let ld_w = |o: usize| unsafe { _mm256_loadu_ps(wp.add(o)) };
    const BLK: usize = 16;
    let mut zs = [0.0f32; BLK];
    let mut act = [(0usize, 0.0f32); BLK];
    let mut j = 0;
    while j < out {
        let g = (out - j).min(BLK);
        dot_cols_f32_avx2(&w[j * n..(j + g) * n], x, &bias[j..j + g], |k, val| {
            zs[k] = val
        });
        let mut na = 0;
        for k in 0..g {
            let zj = zs[k];
            put(j + k, zj);
            let zb = if relu && zj <= 0.0 { 0.0 } else { v[j + k] };
            act[na] = (j + k, zb);
            na += usize::from(zb != 0.0);
        }
        if na > 0 {
            let mut r = 0;
            while r < n {
                let mut acc = [_mm256_setzero_ps(); ROWS / 8];
                for (q, a) in acc.iter_mut().enumerate() {
                    // SAFETY: as argued above.
                    *a = unsafe { _mm256_loadu_ps(xbp.add(r + 8 * q)) };
                }
                for &(c, zb) in &act[..na] {
                    let s = _mm256_set1_ps(zb);
                    for (q, a) in acc.iter_mut().enumerate() {
                        *a = _mm256_add_ps(*a, _mm256_mul_ps(ld_w(c * n + r + 8 * q), s));
                    }
                }
                for (q, a) in acc.iter().enumerate() {
                    // SAFETY: as argued above.
                    unsafe { _mm256_storeu_ps(xbp.add(r + 8 * q), *a) };
                }
                r += ROWS;
            }
        }
        j += g;
    }
}

/// `x̄_i = Σ_j W[lo + i, j] ȳ_j` for `i < x̄.len()` (`W` column-major `in × out` with
/// `in = w.len() / ȳ.len()`), summed over `j` in increasing order starting from `+0`, skipping
/// every `j` with `ȳ_j = 0`.
///
/// `active` is scratch for the indices of the non-zero `ȳ_j` (listed without branching on
/// the values: about half the units of a ReLU layer are off, in no predictable pattern).
/// `isa` must come from [`detect`]; f32 on AVX-512 with at most 16 rows (the action rows of
/// the first layer) runs [`axpy_cols_short_f32_avx512`], on AVX2
/// [`axpy_cols_short_f32_avx2`], the same sums.
#[inline(always)]
pub fn axpy_cols<T: Real>(
    isa: Isa,
    w: &[T],
    ybar: &[T],
    lo: usize,
    xbar: &mut [T],
    active: &mut Vec<usize>,
) {
    let out = ybar.len();
    let n = w.len().checked_div(out).unwrap_or(0);
    assert_eq!(w.len(), n * out, "axpy_cols: weight length");
    assert!(lo + xbar.len() <= n, "axpy_cols: rows out of range");
    active.clear();
    active.resize(out, 0);
    let mut na = 0;
    for (j, &y) in ybar.iter().enumerate() {
        active[na] = j;
        na += usize::from(y != T::ZERO);
    }
    active.truncate(na);
    let m = xbar.len();
    #[cfg(target_arch = "x86_64")]
    if m <= LANES
        && let (Some(wf), Some(yf)) = (T::as_f32s(w), T::as_f32s(ybar))
        && let Some(acc) = match isa {
            // SAFETY: `detect` found AVX-512F on this CPU.
            Isa::Avx512 => Some(unsafe { axpy_cols_short_f32_avx512(wf, yf, n, lo, m, active) }),
            // SAFETY: `detect` found AVX2 on this CPU.
            Isa::Avx2 => Some(unsafe { axpy_cols_short_f32_avx2(wf, yf, n, lo, m, active) }),
            Isa::Baseline => None,
        }
    {
        for (o, &a) in xbar.iter_mut().zip(&acc) {
            *o = T::from_f64(a as f64);
        }
        return;
    }
    let _ = isa;
    let mut i0 = 0;
    // Blocks of 8 × 16 rows held in registers while the active columns stream past.
    while i0 + 8 * LANES <= m {
        let mut a = [V::zero(); 8];
        for &j in active.iter() {
            let yj = V::splat(ybar[j]);
            let c = &w[j * n + lo + i0..j * n + lo + i0 + 8 * LANES];
            a[0] = a[0].add_mul(V::load(&c[0..]), yj);
            a[1] = a[1].add_mul(V::load(&c[LANES..]), yj);
            a[2] = a[2].add_mul(V::load(&c[2 * LANES..]), yj);
            a[3] = a[3].add_mul(V::load(&c[3 * LANES..]), yj);
            a[4] = a[4].add_mul(V::load(&c[4 * LANES..]), yj);
            a[5] = a[5].add_mul(V::load(&c[5 * LANES..]), yj);
            a[6] = a[6].add_mul(V::load(&c[6 * LANES..]), yj);
            a[7] = a[7].add_mul(V::load(&c[7 * LANES..]), yj);
        }
        for (q, v) in a.iter().enumerate() {
            xbar[i0 + q * LANES..i0 + (q + 1) * LANES].copy_from_slice(&v.0);
        }
        i0 += 8 * LANES;
    }
    while i0 + LANES <= m {
        let mut a = V::zero();
        for &j in active.iter() {
            a = a.add_mul(V::load(&w[j * n + lo + i0..]), V::splat(ybar[j]));
        }
        xbar[i0..i0 + LANES].copy_from_slice(&a.0);
        i0 += LANES;
    }
    if i0 < m {
        let rest = &mut xbar[i0..];
        rest.fill(T::ZERO);
        for &j in active.iter() {
            let yj = ybar[j];
            let c = &w[j * n + lo + i0..j * n + lo + m];
            for (x, &wv) in rest.iter_mut().zip(c) {
                *x += wv * yj;
            }
        }
    }
}

/// [`axpy_cols`] for f32 with AVX-512 and `m ≤ 16` rows: one masked register of `m` lanes,
/// the active columns added in increasing `j`, each a multiply then an add, from `+0`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn axpy_cols_short_f32_avx512(
    w: &[f32],
    ybar: &[f32],
    n: usize,
    lo: usize,
    m: usize,
    active: &[usize],
) -> [f32; LANES] {
    use std::arch::x86_64::*;
    assert!(m <= LANES && lo + m <= n && w.len() == n * ybar.len());
    let mask: __mmask16 = ((1u32 << m) - 1) as __mmask16;
    let wp = w.as_ptr();
    let mut a = _mm512_setzero_ps();
    for &j in active {
        // SAFETY: the `m` masked lanes at `j·n + lo` are rows `lo..lo + m ≤ n` of column
        // `j < ybar.len()`, inside `w` (masked-off lanes are not accessed).
        let c = unsafe { _mm512_maskz_loadu_ps(mask, wp.add(j * n + lo)) };
        a = _mm512_add_ps(a, _mm512_mul_ps(c, _mm512_set1_ps(ybar[j])));
    }
    let mut r = [0.0f32; LANES];
    // SAFETY: `r` holds 16 f32.
    unsafe { _mm512_storeu_ps(r.as_mut_ptr(), a) };
    r
}

/// [`axpy_cols`] for f32 with AVX2 and `m ≤ 16` rows: lanes 0–7 and 8–15 of two registers
/// (the second only if `m > 8`), the active columns added in increasing `j`, each a multiply
/// then an add, from `+0`; the lanes past `m` are masked to `+0` before the multiply (they hold
/// the next column's entries, or a padded copy's zeros at the end of `w`) and not returned.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,avx")]
fn axpy_cols_short_f32_avx2(
    w: &[f32],
    ybar: &[f32],
    n: usize,
    lo: usize,
    m: usize,
    active: &[usize],
) -> [f32; LANES] {
    use std::arch::x86_64::*;
    assert!(m <= LANES && lo + m <= n && w.len() == n * ybar.len());
    let mut keep = [0u32; LANES];
    keep[..m].fill(u32::MAX);
    // SAFETY: `keep` holds 16 entries of 4 bytes, 8 at offset 0 and 8 at offset 8.
    let (m0, m1) = unsafe {
        let kp = keep.as_ptr().cast::<f32>();
        (_mm256_loadu_ps(kp), _mm256_loadu_ps(kp.add(8)))
    };
    let wp = w.as_ptr();
    let (mut a0, mut a1) = (_mm256_setzero_ps(), _mm256_setzero_ps());
    for &j in active {
        let o = j * n + lo;
        let (c0, c1) = if o + LANES <= w.len() {
            // SAFETY: 16 entries at `o`, inside `w` as just checked.
            unsafe { (_mm256_loadu_ps(wp.add(o)), _mm256_loadu_ps(wp.add(o + 8))) }
        } else {
            let mut pad = [0.0f32; LANES];
            pad[..m].copy_from_slice(&w[o..o + m]);
            // SAFETY: `pad` holds 16 f32, 8 at offset 0 and 8 at offset 8.
            unsafe {
                (
                    _mm256_loadu_ps(pad.as_ptr()),
                    _mm256_loadu_ps(pad.as_ptr().add(8)),
                )
            }
        };
        let s = _mm256_set1_ps(ybar[j]);
        a0 = _mm256_add_ps(a0, _mm256_mul_ps(_mm256_and_ps(c0, m0), s));
        if m > 8 {
            a1 = _mm256_add_ps(a1, _mm256_mul_ps(_mm256_and_ps(c1, m1), s));
        }
    }
    let mut r = [0.0f32; LANES];
    // SAFETY: `r` holds 16 f32, 8 at offset 0 and 8 at offset 8.
    unsafe {
        _mm256_storeu_ps(r.as_mut_ptr(), a0);
        _mm256_storeu_ps(r.as_mut_ptr().add(8), a1);
    }
    r
}

/// The instruction sets the kernels are compiled for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Isa {
    Avx512,
    Avx2,
    Baseline,
}

/// The widest instruction set this CPU supports (the choice changes speed, never bits). Under
/// Miri, the features the build enables (`RUSTFLAGS=-Ctarget-feature=+avx512f,+avx512vl`, as in
/// `.ci/run`): Miri executes these intrinsics and checks every pointer offset of the kernels,
/// masked lanes included; without such flags the portable path.
pub fn detect() -> Isa {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return Isa::Avx512;
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            return Isa::Avx2;
        }
    }
    Isa::Baseline
}

#[cfg(test)]
pub(crate) mod tests {
    //! Every instruction set this build can run against the portable path, bit for bit, on
    //! shapes that reach every branch of the kernels (full and partial chunks of 16, column
    //! groups of 8 and their rest, the register-resident widths 64 / 128 / 256, blocks of 16
    //! columns and their rest, masked row ranges of ≤ 16 rows with an offset, the 8 × 16-row
    //! blocks). Small enough for Miri, which runs the AVX-512 intrinsics when `.ci/run` enables
    //! them and so checks their pointer offsets (`tests/qub_row_path.rs` checks the values
    //! against an f64 reference at the networks' sizes).
    use super::*;

    /// The instruction sets this build can run, widest first.
    pub(crate) fn runnable() -> Vec<Isa> {
        let all = [Isa::Avx512, Isa::Avx2, Isa::Baseline];
        let widest = all.iter().position(|&i| i == detect()).unwrap();
        all[widest..].to_vec()
    }

    /// Reproducible values in [-1, 1) with some exact zeros.
    fn values(seed: u64, n: usize) -> Vec<f32> {
        let mut g = crate::rng::stream(seed, crate::rng::Purpose::Testing, n as u64);
        (0..n)
            .map(|k| {
                let v = crate::rng::uniform(&mut g, -1.0, 1.0) as f32;
                if k % 5 == 2 { 0.0 } else { v }
            })
            .collect()
    }

    #[test]
    fn detect_finds_the_instruction_sets_the_build_enables() {
        if cfg!(all(target_arch = "x86_64", target_feature = "avx512f")) {
            assert_eq!(detect(), Isa::Avx512);
        } else if cfg!(all(target_arch = "x86_64", target_feature = "avx2")) {
            assert_ne!(detect(), Isa::Baseline);
        }
    }

    #[test]
    fn every_instruction_set_gives_the_bits_of_the_portable_kernels() {
        let shapes = [
            (5, 3),
            (16, 8),
            (37, 11),
            (64, 17),
            (128, 3),
            (256, 2),
            (150, 2),
            (192, 21),
        ];
        let mut active = Vec::new();
        for (k, &(n, out)) in shapes.iter().enumerate() {
            let s = 10 * k as u64;
            let (w, x, b, v) = (
                values(s, n * out),
                values(s + 1, n),
                values(s + 2, out),
                values(s + 3, out),
            );
            let mut y0 = vec![0.0f32; out];
            dot_cols(Isa::Baseline, &w, &x, &b, &mut y0);
            let ranges = [
                (0, n),
                (0, n.min(16)),
                (n / 3, (n - n / 3).min(7)),
                (n - 1, 1),
            ];
            let axpy = |isa, lo: usize, m: usize, active: &mut Vec<usize>| {
                let mut r = vec![f32::NAN; m];
                axpy_cols(isa, &w, &v, lo, &mut r, active);
                r
            };
            let want_axpy: Vec<_> = ranges
                .iter()
                .map(|&(lo, m)| axpy(Isa::Baseline, lo, m, &mut active))
                .collect();
            let fused = |isa, relu| {
                let (mut z, mut xbar) = (vec![f32::NAN; out], vec![f32::NAN; n]);
                dot_axpy_cols(isa, &w, &x, &b, relu, &v, &mut z, &mut xbar);
                (z, xbar)
            };
            let want_fused = [fused(Isa::Baseline, false), fused(Isa::Baseline, true)];
            // Bits, not values: a `-0` for a `+0` would be a different result.
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            for isa in runnable() {
                let mut y = vec![f32::NAN; out];
                dot_cols(isa, &w, &x, &b, &mut y);
                assert_eq!(bits(&y), bits(&y0), "dot_cols {n}×{out} {isa:?}");
                for (&(lo, m), want) in ranges.iter().zip(&want_axpy) {
                    let got = axpy(isa, lo, m, &mut active);
                    assert_eq!(
                        bits(&got),
                        bits(want),
                        "axpy_cols {n}×{out} rows {lo}+{m} {isa:?}"
                    );
                }
                for (relu, want) in [false, true].into_iter().zip(&want_fused) {
                    let got = fused(isa, relu);
                    assert_eq!(
                        (bits(&got.0), bits(&got.1)),
                        (bits(&want.0), bits(&want.1)),
                        "dot_axpy_cols {n}×{out} relu {relu} {isa:?}"
                    );
                }
            }
            // The fused kernel is the two separate ones (a check the comparison above relies
            // on: a wrong portable path would otherwise be compared with itself).
            assert_eq!(want_fused[0].0, y0, "dot_axpy_cols {n}×{out} values");
            assert_eq!(
                want_fused[0].1, want_axpy[0],
                "dot_axpy_cols {n}×{out} adjoint"
            );
        }
    }
}
