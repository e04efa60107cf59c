//! `tanh` for slices of f64, written so the compiler vectorises it (no branches, no calls):
//! the squashing `a = tanh u` of every action the critics' derivatives are taken at
//! ([`super::qub`]). Over 1 536 entries (one HalfCheetah batch of 256) the C library's scalar
//! `tanh` takes ≈ 9.8 ns per entry here and this ≈ 1.5 ns under [`super::wide`] (`tanh/1536`
//! in `benches/tape.rs`), within 6 ulp of it (tested against it in `tests/nn_tanh.rs`).
//!
//! For `x ≥ 0` (odd symmetry gives the rest):
//!
//! ```text
//! tanh x = e / (e + 2),   e = expm1(2x)                                   (T1)
//! expm1 y = s·p + (s − 1),   y = k·ln 2 + r,  |r| ≤ ½ ln 2,  s = 2^k,  p = expm1 r   (T2)
//! p = r + r²·(1/2! + r·(1/3! + … + r·1/13!))                              (T3)
//! ```
//!
//! (T1) has no cancellation (`e` and `x` have the same sign); (T2) is exact at `k = 0`, where
//! `p` is the whole answer; (T3) truncates the Taylor series after `r¹³/13!`, a relative error
//! below `0.35¹³/14! ≈ 1.2·10⁻¹⁷`. `x` is clamped to 20 first: `tanh 20 = 1 − 8.5·10⁻¹⁸`
//! rounds to 1, and `e` stays finite. `r = (y − k·ln2_hi) − k·ln2_lo` (Cody and Waite's
//! two-part `ln 2`, exact products for `k ≤ 58`).

/// `1.5·2⁵²`: adding it to `|v| < 2⁵¹` rounds `v` to an integer held in the low mantissa bits.
const ROUND: f64 = 6_755_399_441_055_744.0;
/// `ln 2` rounded to 32 significant bits, so `k·LN2_HI` is exact for small integers `k`.
const LN2_HI: f64 = f64::from_bits(0x3FE6_2E42_FEE0_0000);
/// `ln 2 − LN2_HI`.
const LN2_LO: f64 = f64::from_bits(0x3DEA_39EF_3579_3C76);
/// Taylor coefficients `1/n!` of `expm1`, `n = 2 ..= 13`.
const INV_FACT: [f64; 12] = [
    1.0 / 2.0,
    1.0 / 6.0,
    1.0 / 24.0,
    1.0 / 120.0,
    1.0 / 720.0,
    1.0 / 5_040.0,
    1.0 / 40_320.0,
    1.0 / 362_880.0,
    1.0 / 3_628_800.0,
    1.0 / 39_916_800.0,
    1.0 / 479_001_600.0,
    1.0 / 6_227_020_800.0,
];

/// `tanh x` (T1–T3); NaN for NaN, `±1` for `±∞`, `−0` for `−0`.
#[inline(always)]
pub fn tanh(x: f64) -> f64 {
    let y = 2.0 * x.abs().min(20.0);
    let kr = y * std::f64::consts::LOG2_E + ROUND;
    let k = kr - ROUND;
    let r = (y - k * LN2_HI) - k * LN2_LO;
    let mut q = INV_FACT[11];
    for &c in INV_FACT[..11].iter().rev() {
        q = c + r * q;
    }
    let p = r + r * r * q;
    // s = 2^k from k's integer bits (0 ≤ k ≤ 58).
    let s = f64::from_bits((kr.to_bits().wrapping_sub(ROUND.to_bits()) + 1023) << 52);
    let e = s * p + (s - 1.0);
    let t = (e / (e + 2.0)).copysign(x);
    if x.is_nan() { x } else { t }
}

/// `x ← tanh x` entrywise (vectorised where the CPU has AVX-512; same bits either way).
pub fn tanh_in_place(x: &mut [f64]) {
    super::wide(
        #[inline(always)]
        || {
            for v in x.iter_mut() {
                *v = tanh(*v);
            }
        },
    )
}
