//! A fully connected layer `y = x·W + b`: `(batch, in) -> (batch, out)`.

use super::{Init, NnError};
use crate::autodiff::{Real, Tape, Var};
use faer::{Mat, MatRef};
use rand_core::Rng;
use serde::{Deserialize, Serialize};

/// `y = x·W + b` for a batch of rows `x` (`batch × in_dim`).
///
/// `weight` is PyTorch's `out_dim × in_dim` row-major matrix, i.e. the column-major
/// `in_dim × out_dim` matrix `W` of the formula; `bias` has `out_dim` entries.
///
/// ```
/// use oac2::nn::Linear;
/// // 2 inputs, 1 output: y = 3 x0 − x1 + 0.5
/// let l = Linear::<f64>::from_weights(2, 1, vec![3.0, -1.0], vec![0.5]).unwrap();
/// let x = faer::mat![[1.0, 2.0], [0.0, 1.0]]; // batch of 2 rows
/// let y = l.forward(x.as_ref());
/// assert_eq!((y.nrows(), y.ncols()), (2, 1));
/// assert_eq!(y[(0, 0)], 1.5);
/// assert_eq!(y[(1, 0)], -0.5);
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(bound = "T: Real", try_from = "LinearData<T>")]
pub struct Linear<T> {
    in_dim: usize,
    out_dim: usize,
    weight: Vec<T>,
    bias: Vec<T>,
}

/// The serialised form of a [`Linear`], validated by [`Linear::from_weights`] on load.
#[derive(Deserialize)]
#[serde(bound = "T: Real")]
struct LinearData<T> {
    in_dim: usize,
    out_dim: usize,
    weight: Vec<T>,
    bias: Vec<T>,
}

impl<T: Real> TryFrom<LinearData<T>> for Linear<T> {
    type Error = NnError;
    fn try_from(d: LinearData<T>) -> Result<Self, NnError> {
        Linear::from_weights(d.in_dim, d.out_dim, d.weight, d.bias)
    }
}

impl<T: Real> Linear<T> {
    /// A layer from given weights (`out_dim × in_dim` row-major) and biases.
    pub fn from_weights(
        in_dim: usize,
        out_dim: usize,
        weight: Vec<T>,
        bias: Vec<T>,
    ) -> Result<Self, NnError> {
        // Checked: dimensions may come from a decoded file (an overflow is a mismatch).
        let expected = in_dim.saturating_mul(out_dim);
        if weight.len() != expected {
            return Err(NnError::Shape {
                what: "weight length (out_dim × in_dim)",
                expected,
                got: weight.len(),
            });
        }
        if bias.len() != out_dim {
            return Err(NnError::Shape {
                what: "bias length (out_dim)",
                expected: out_dim,
                got: bias.len(),
            });
        }
        super::check_finite("weight", weight.iter().copied())?;
        super::check_finite("bias", bias.iter().copied())?;
        Ok(Linear {
            in_dim,
            out_dim,
            weight,
            bias,
        })
    }

    /// A layer drawn with `init` from `rng` (weights first, then biases).
    pub fn init(in_dim: usize, out_dim: usize, init: Init, rng: &mut impl Rng) -> Self {
        let (weight, bias) = init.draw(in_dim, out_dim, rng);
        Linear {
            in_dim,
            out_dim,
            weight,
            bias,
        }
    }

    pub fn in_dim(&self) -> usize {
        self.in_dim
    }
    pub fn out_dim(&self) -> usize {
        self.out_dim
    }
    /// `out_dim × in_dim` row-major (= column-major `in_dim × out_dim`).
    pub fn weight(&self) -> &[T] {
        &self.weight
    }
    pub fn bias(&self) -> &[T] {
        &self.bias
    }
    pub fn weight_mut(&mut self) -> &mut [T] {
        &mut self.weight
    }
    pub fn bias_mut(&mut self) -> &mut [T] {
        &mut self.bias
    }
    /// `(weight, bias)`, mutable.
    pub fn params_mut(&mut self) -> (&mut [T], &mut [T]) {
        (&mut self.weight, &mut self.bias)
    }
    /// `W` as a faer `in_dim × out_dim` view.
    pub fn weight_mat(&self) -> MatRef<'_, T> {
        MatRef::from_column_major_slice(&self.weight, self.in_dim, self.out_dim)
    }

    /// Records the layer on a tape; `grad` makes the weight and bias differentiated leaves.
    /// Returns `(y, [weight, bias])`.
    pub fn on_tape<'p>(&'p self, tape: &mut Tape<'p, T>, x: Var, grad: bool) -> (Var, [Var; 2]) {
        let (w, b) = if grad {
            (
                tape.param(self.in_dim, self.out_dim, &self.weight),
                tape.param(1, self.out_dim, &self.bias),
            )
        } else {
            (
                tape.constant(self.in_dim, self.out_dim, &self.weight),
                tape.constant(1, self.out_dim, &self.bias),
            )
        };
        (tape.linear(x, w, b), [w, b])
    }

    /// Plain evaluation (no tape): `x·W + b`.
    ///
    /// # Panics
    /// If `x` does not have `in_dim` columns.
    pub fn forward(&self, x: MatRef<'_, T>) -> Mat<T> {
        assert_eq!(x.ncols(), self.in_dim, "Linear::forward input width");
        let mut y = Mat::<T>::zeros(x.nrows(), self.out_dim);
        if x.nrows() > 0 && self.in_dim > 0 {
            faer::linalg::matmul::matmul(
                y.as_mut(),
                faer::Accum::Replace,
                x,
                self.weight_mat(),
                T::ONE,
                faer::Par::Seq,
            );
        }
        for j in 0..self.out_dim {
            for i in 0..x.nrows() {
                y[(i, j)] += self.bias[j];
            }
        }
        y
    }
}
