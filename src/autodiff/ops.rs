//! Elementwise functions of the tape with their first and second derivatives.
//!
//! Each unary op is `y = f(x)` applied entrywise; the reverse rules need `f'` and
//! forward-over-reverse needs `f''` (`x̄' = f'(x)·ȳ' + f''(x)·ẋ·ȳ`). Derivatives are written in
//! terms of `x` and the already computed `y` where that is cheaper.

use super::Real;

/// An entrywise function `y = f(x)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Unary {
    /// `max(x, 0)`; `f'(0) = 0` (PyTorch's convention).
    Relu,
    /// `tanh x`.
    Tanh,
    /// ELU with `α = 1`: `x` for `x > 0`, else `eˣ − 1`.
    Elu,
    /// SiLU (swish): `x·σ(x)`.
    Silu,
    /// `log(1 + eˣ)`, evaluated as `max(x, 0) + log1p(e^{−|x|})`.
    Softplus,
    /// The logistic `σ(x) = 1 / (1 + e^{−x})`.
    Sigmoid,
    /// `|x|`; `f'(0) = 0`.
    Abs,
    /// `eˣ`.
    Exp,
    /// `log x`.
    Log,
    /// `x²`.
    Square,
    /// `min(max(x, lo), hi)`; gradient 1 on the closed interval `[lo, hi]` (PyTorch's
    /// convention), 0 outside.
    Clamp { lo: f64, hi: f64 },
}

impl Unary {
    /// `f''` is identically zero (piecewise-linear ops): forward tangents reaching this op
    /// produce no second-order term, and zero adjoint tangents stay zero.
    pub fn is_piecewise_linear(self) -> bool {
        matches!(self, Unary::Relu | Unary::Abs | Unary::Clamp { .. })
    }
}

#[inline(always)]
pub(crate) fn sigmoid<T: Real>(x: T) -> T {
    if x >= T::ZERO {
        T::ONE / (T::ONE + (-x).exp())
    } else {
        let e = x.exp();
        e / (T::ONE + e)
    }
}

/// Stable softplus `log(1 + eˣ)`.
#[inline(always)]
pub(crate) fn softplus<T: Real>(x: T) -> T {
    let m = if x > T::ZERO { x } else { T::ZERO };
    m + (-x.abs()).exp().ln_1p()
}

/// `y = f(x)` for all entries.
pub(crate) fn forward<T: Real>(f: Unary, x: &[T], y: &mut [T]) {
    debug_assert_eq!(x.len(), y.len());
    match f {
        Unary::Relu => super::wide(
            #[inline(always)]
            || {
                for (y, &x) in y.iter_mut().zip(x) {
                    *y = if x > T::ZERO { x } else { T::ZERO };
                }
            },
        ),
        Unary::Tanh => y.iter_mut().zip(x).for_each(|(y, &x)| *y = x.tanh()),
        Unary::Elu => y
            .iter_mut()
            .zip(x)
            .for_each(|(y, &x)| *y = if x > T::ZERO { x } else { x.exp_m1() }),
        Unary::Silu => y.iter_mut().zip(x).for_each(|(y, &x)| *y = x * sigmoid(x)),
        Unary::Softplus => y.iter_mut().zip(x).for_each(|(y, &x)| *y = softplus(x)),
        Unary::Sigmoid => y.iter_mut().zip(x).for_each(|(y, &x)| *y = sigmoid(x)),
        Unary::Abs => y.iter_mut().zip(x).for_each(|(y, &x)| *y = x.abs()),
        Unary::Exp => y.iter_mut().zip(x).for_each(|(y, &x)| *y = x.exp()),
        Unary::Log => y.iter_mut().zip(x).for_each(|(y, &x)| *y = x.ln()),
        Unary::Square => y.iter_mut().zip(x).for_each(|(y, &x)| *y = x * x),
        Unary::Clamp { lo, hi } => {
            let (lo, hi) = (T::from_f64(lo), T::from_f64(hi));
            for (y, &x) in y.iter_mut().zip(x) {
                *y = if x < lo {
                    lo
                } else if x > hi {
                    hi
                } else {
                    x
                };
            }
        }
    }
}

/// `f'(x)` given `x` and `y = f(x)`.
#[inline(always)]
pub(crate) fn d1<T: Real>(f: Unary, x: T, y: T) -> T {
    match f {
        Unary::Relu => {
            if x > T::ZERO {
                T::ONE
            } else {
                T::ZERO
            }
        }
        Unary::Tanh => T::ONE - y * y,
        Unary::Elu => {
            if x > T::ZERO {
                T::ONE
            } else {
                y + T::ONE
            }
        }
        Unary::Silu => {
            let s = sigmoid(x);
            s * (T::ONE + x * (T::ONE - s))
        }
        Unary::Softplus => sigmoid(x),
        Unary::Sigmoid => y * (T::ONE - y),
        Unary::Abs => {
            if x > T::ZERO {
                T::ONE
            } else if x < T::ZERO {
                -T::ONE
            } else {
                T::ZERO
            }
        }
        Unary::Exp => y,
        Unary::Log => T::ONE / x,
        Unary::Square => x + x,
        Unary::Clamp { lo, hi } => {
            if x >= T::from_f64(lo) && x <= T::from_f64(hi) {
                T::ONE
            } else {
                T::ZERO
            }
        }
    }
}

/// `f''(x)` given `x` and `y = f(x)`.
#[inline(always)]
pub(crate) fn d2<T: Real>(f: Unary, x: T, y: T) -> T {
    let two = T::ONE + T::ONE;
    match f {
        Unary::Relu | Unary::Abs | Unary::Clamp { .. } => T::ZERO,
        Unary::Tanh => -two * y * (T::ONE - y * y),
        Unary::Elu => {
            if x > T::ZERO {
                T::ZERO
            } else {
                y + T::ONE
            }
        }
        Unary::Silu => {
            let s = sigmoid(x);
            s * (T::ONE - s) * (two + x * (T::ONE - two * s))
        }
        Unary::Softplus => {
            let s = sigmoid(x);
            s * (T::ONE - s)
        }
        Unary::Sigmoid => y * (T::ONE - y) * (T::ONE - two * y),
        Unary::Exp => y,
        Unary::Log => -T::ONE / (x * x),
        Unary::Square => two,
    }
}
