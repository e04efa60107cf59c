//! Seeded parameter initialisers. Numbers come from the caller's `oac2::rng` stream (use
//! `rng::stream(seed, Purpose::NetworkInit, network_index)`); weights are drawn first, in
//! storage order (PyTorch's `out × in` row-major), then biases.

use crate::autodiff::Real;
use crate::rng;
use rand_core::Rng;
use serde::{Deserialize, Serialize};

/// How a [`Linear`](super::Linear) layer's parameters are drawn.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
#[non_exhaustive]
pub enum Init {
    /// PyTorch's default `nn.Linear` init (the default here): weight and bias both
    /// `U(−1/√fan_in, 1/√fan_in)` (`kaiming_uniform_(a = √5)` reduces to this bound).
    #[default]
    TorchDefault,
    /// Weight `U(−bound, bound)`, bias zero.
    Uniform { bound: f64 },
    /// Glorot/Xavier uniform weight `U(±√(6/(fan_in+fan_out)))`, bias zero.
    XavierUniform,
}

impl Init {
    /// Draws `(weight, bias)` for a `fan_in → fan_out` layer.
    pub fn draw<T: Real>(
        self,
        fan_in: usize,
        fan_out: usize,
        rng: &mut impl Rng,
    ) -> (Vec<T>, Vec<T>) {
        let n = fan_in * fan_out;
        let (wb, bb) = match self {
            Init::TorchDefault => {
                let b = 1.0 / (fan_in.max(1) as f64).sqrt();
                (b, Some(b))
            }
            Init::Uniform { bound } => (bound, None),
            Init::XavierUniform => ((6.0 / (fan_in + fan_out).max(1) as f64).sqrt(), None),
        };
        let weight = (0..n)
            .map(|_| T::from_f64(rng::uniform(rng, -wb, wb)))
            .collect();
        let bias = match bb {
            Some(b) => (0..fan_out)
                .map(|_| T::from_f64(rng::uniform(rng, -b, b)))
                .collect(),
            None => vec![T::ZERO; fan_out],
        };
        (weight, bias)
    }
}
