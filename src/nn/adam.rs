//! Adam (Kingma & Ba 2015, Algorithm 1) with PyTorch's exact update (`torch.optim.Adam`,
//! default options: no weight decay, no amsgrad):
//!
//! ```text
//! t ← t + 1
//! m ← m + (1 − β₁)(g − m)            (PyTorch's lerp form of β₁m + (1 − β₁)g)
//! v ← β₂v + (1 − β₂)g²
//! θ ← θ − (lr / (1 − β₁ᵗ)) · m / (√v / √(1 − β₂ᵗ) + ε)     (ε outside the square root)
//! ```

use super::NnError;
use crate::autodiff::Real;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// `((param, grad), (m, v))` slices of one chunk.
type AdamChunk<'a, T> = ((&'a mut [T], &'a [T]), (&'a mut [T], &'a mut [T]));

/// Entries per parallel chunk of an Adam step.
const ADAM_CHUNK: usize = 16 * 1024;

/// Adam's hyperparameters; the default is PyTorch's with the paper's learning rate 3e-4.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay β₁.
    pub beta1: f64,
    /// Second-moment decay β₂.
    pub beta2: f64,
    /// Added to the bias-corrected √v (outside the square root).
    pub eps: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        AdamConfig {
            lr: 3e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// Adam state for a list of parameter tensors (e.g. [`Mlp::params`](super::Mlp::params) order).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(bound = "T: Real", try_from = "AdamData<T>")]
pub struct Adam<T> {
    pub config: AdamConfig,
    step: u64,
    m: Vec<Vec<T>>,
    v: Vec<Vec<T>>,
}

/// The serialised form of [`Adam`]; on load the moment lists must match and be finite.
#[derive(Deserialize)]
#[serde(bound = "T: Real")]
struct AdamData<T> {
    config: AdamConfig,
    step: u64,
    m: Vec<Vec<T>>,
    v: Vec<Vec<T>>,
}

impl<T: Real> TryFrom<AdamData<T>> for Adam<T> {
    type Error = NnError;
    fn try_from(d: AdamData<T>) -> Result<Self, NnError> {
        if d.m.len() != d.v.len() {
            return Err(NnError::Shape {
                what: "Adam: number of second-moment tensors",
                expected: d.m.len(),
                got: d.v.len(),
            });
        }
        for (m, v) in d.m.iter().zip(&d.v) {
            if m.len() != v.len() {
                return Err(NnError::Shape {
                    what: "Adam: second-moment tensor length",
                    expected: m.len(),
                    got: v.len(),
                });
            }
            super::check_finite("Adam first moment", m.iter().copied())?;
            super::check_finite("Adam second moment", v.iter().copied())?;
        }
        Ok(Adam {
            config: d.config,
            step: d.step,
            m: d.m,
            v: d.v,
        })
    }
}

impl<T: Real> Adam<T> {
    /// Zero moments for tensors of the given lengths.
    pub fn new(config: AdamConfig, lens: &[usize]) -> Self {
        Adam {
            config,
            step: 0,
            m: lens.iter().map(|&n| vec![T::ZERO; n]).collect(),
            v: lens.iter().map(|&n| vec![T::ZERO; n]).collect(),
        }
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// One Adam step: `params[i] -= …` from `grads[i]`. Fails (changing nothing) on a count or
    /// length mismatch or a non-finite gradient.
    pub fn step<P: AsMut<[T]>, G: AsRef<[T]>>(
        &mut self,
        params: &mut [P],
        grads: &[G],
    ) -> Result<(), NnError> {
        if params.len() != self.m.len() || grads.len() != self.m.len() {
            return Err(NnError::Shape {
                what: "number of parameter tensors",
                expected: self.m.len(),
                got: if params.len() != self.m.len() {
                    params.len()
                } else {
                    grads.len()
                },
            });
        }
        for (i, (p, g)) in params.iter_mut().zip(grads).enumerate() {
            let (p, g) = (p.as_mut(), g.as_ref());
            if p.len() != self.m[i].len() || g.len() != self.m[i].len() {
                return Err(NnError::Shape {
                    what: "parameter tensor length",
                    expected: self.m[i].len(),
                    got: if p.len() != self.m[i].len() {
                        p.len()
                    } else {
                        g.len()
                    },
                });
            }
            super::check_finite_slice("gradient", g)?;
        }
        self.step += 1;
        let c = self.config;
        let t = self.step as i32;
        let bias1 = 1.0 - c.beta1.powi(t);
        let bias2 = 1.0 - c.beta2.powi(t);
        let step_size = T::from_f64(c.lr / bias1);
        let bias2_sqrt = T::from_f64(bias2.sqrt());
        let (b1c, b2, b2c, eps) = (
            T::from_f64(1.0 - c.beta1),
            T::from_f64(c.beta2),
            T::from_f64(1.0 - c.beta2),
            T::from_f64(c.eps),
        );
        for (i, (p, g)) in params.iter_mut().zip(grads).enumerate() {
            let (p, g) = (p.as_mut(), g.as_ref());
            let (m, v) = (&mut self.m[i], &mut self.v[i]);
            let update = |((p, g), (m, v)): AdamChunk<'_, T>| {
                super::wide(
                    #[inline(always)]
                    || {
                        for (((p, &g), m), v) in
                            p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut())
                        {
                            let mm = *m + b1c * (g - *m);
                            let vv = b2 * *v + b2c * g * g;
                            *m = mm;
                            *v = vv;
                            let denom = vv.sqrt() / bias2_sqrt + eps;
                            *p -= step_size * (mm / denom);
                        }
                    },
                )
            };
            if p.len() <= ADAM_CHUNK {
                update(((p, g), (m, v)));
            } else {
                // Entrywise and independent: any split gives the same bits.
                p.par_chunks_mut(ADAM_CHUNK)
                    .zip(g.par_chunks(ADAM_CHUNK))
                    .zip(
                        m.par_chunks_mut(ADAM_CHUNK)
                            .zip(v.par_chunks_mut(ADAM_CHUNK)),
                    )
                    .for_each(update);
            }
        }
        Ok(())
    }
}
