//! A small autodiff tape of matrix-level nodes over faer matrices.
//!
//! - [`Tape`] records ops eagerly (values are computed as nodes are added). Leaves either borrow
//!   their data (network weights: no copy) or copy it into a reused buffer (batch inputs).
//! - [`Tape::backward`] is reverse mode: the gradient of the sum of an output's entries with
//!   respect to every leaf made with [`Tape::param`].
//! - [`Tape::backward_hvp`] is forward-over-reverse: with `k` stacked tangent directions of one
//!   chosen leaf it gives, in one tangent sweep and one reverse sweep, the gradient and `k`
//!   Hessian-vector products per row (with `k = n` and [`Seed::Basis`], the full Hessian of every
//!   row of a batch). Structurally zero tangents are tracked and skipped, so a ReLU network
//!   costs about one gradient (DESIGN.md, "Exact Hessians: the tape").
//!
//! Storage: every node is a column-major `rows × cols` buffer. Tangents and adjoint tangents of
//! a `rows × cols` node are stored as one column-major `(k·rows) × cols` matrix: direction `j`
//! is the row block `j·rows .. (j+1)·rows`. A batch is always the rows of a matrix.
//!
//! All matmuls run with `faer::Par::Seq`: the results do not depend on the thread pool; callers
//! parallelise over independent row blocks with a fixed split (see [`crate::nn::qub`]).

mod hessian;
pub(crate) mod ops;
mod tape;

pub use ops::Unary;
pub(crate) use tape::sum_fixed;
pub use tape::{Seed, Tape, TapeError, Var, Workspace};

use serde::Serialize;
use serde::de::DeserializeOwned;
use std::fmt::Debug;
use std::ops::Neg;

/// The scalar types of the tape: `f32` (training, speed) and `f64` (tests, exploration maths).
pub trait Real:
    faer::traits::RealField
    + Copy
    + Send
    + Sync
    + Debug
    + Default
    + Neg<Output = Self>
    + Serialize
    + DeserializeOwned
    + 'static
{
    const ZERO: Self;
    const ONE: Self;
    fn from_f64(x: f64) -> Self;
    fn to_f64(self) -> f64;
    fn exp(self) -> Self;
    fn exp_m1(self) -> Self;
    fn ln(self) -> Self;
    fn ln_1p(self) -> Self;
    fn tanh(self) -> Self;
    fn sqrt(self) -> Self;
    fn abs(self) -> Self;
    fn is_finite(self) -> bool;
    /// `s` as `f32`s if `Self` is `f32` (lets kernels take an f32-only SIMD path).
    fn as_f32s(s: &[Self]) -> Option<&[f32]>;
    /// [`Real::as_f32s`] for a mutable slice.
    fn as_f32s_mut(s: &mut [Self]) -> Option<&mut [f32]>;
}

macro_rules! impl_real {
    ($t:ty, $s:ident => $as_f32s:expr, $m:ident => $as_f32s_mut:expr) => {
        impl Real for $t {
            #[inline(always)]
            fn as_f32s($s: &[Self]) -> Option<&[f32]> {
                $as_f32s
            }
            #[inline(always)]
            fn as_f32s_mut($m: &mut [Self]) -> Option<&mut [f32]> {
                $as_f32s_mut
            }
            const ZERO: Self = 0.0;
            const ONE: Self = 1.0;
            #[inline(always)]
            fn from_f64(x: f64) -> Self {
                x as $t
            }
            #[inline(always)]
            fn to_f64(self) -> f64 {
                self as f64
            }
            #[inline(always)]
            fn exp(self) -> Self {
                <$t>::exp(self)
            }
            #[inline(always)]
            fn exp_m1(self) -> Self {
                <$t>::exp_m1(self)
            }
            #[inline(always)]
            fn ln(self) -> Self {
                <$t>::ln(self)
            }
            #[inline(always)]
            fn ln_1p(self) -> Self {
                <$t>::ln_1p(self)
            }
            #[inline(always)]
            fn tanh(self) -> Self {
                <$t>::tanh(self)
            }
            #[inline(always)]
            fn sqrt(self) -> Self {
                <$t>::sqrt(self)
            }
            #[inline(always)]
            fn abs(self) -> Self {
                <$t>::abs(self)
            }
            #[inline(always)]
            fn is_finite(self) -> bool {
                <$t>::is_finite(self)
            }
        }
    };
}
impl_real!(f32, s => Some(s), m => Some(m));
impl_real!(f64, s => {
    let _ = s;
    None
}, m => {
    let _ = m;
    None
});

/// Runs `f` compiled for AVX-512 when the CPU has it, else as is: for element-wise loops the
/// compiler vectorises. Same bits either way (IEEE `+ − × ÷ √` and selects are exact per lane,
/// and Rust never fuses a multiply and an add by itself).
#[inline(always)]
pub(crate) fn wide<R>(f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx512f,avx512vl,avx2")]
        fn avx512<R>(f: impl FnOnce() -> R) -> R {
            f()
        }
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512vl")
        {
            // SAFETY: the CPU has the features `avx512` is compiled for (checked just above).
            return unsafe { avx512(f) };
        }
    }
    f()
}
