//! A multilayer perceptron: `(batch, sizes[0]) -> (batch, sizes[last])`, one activation per
//! layer (the last is usually [`Activation::Identity`]).

use super::{Init, Linear, NnError};
use crate::autodiff::{Real, Tape, Unary, Var};
use faer::{Mat, MatRef};
use rand_core::Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Entries per parallel chunk of a Polyak update.
const POLYAK_CHUNK: usize = 16 * 1024;

/// The activation after a layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Activation {
    Identity,
    Relu,
    Tanh,
    /// ELU with `α = 1`.
    Elu,
    Silu,
    Softplus,
}

impl Activation {
    pub(crate) fn unary(self) -> Option<Unary> {
        match self {
            Activation::Identity => None,
            Activation::Relu => Some(Unary::Relu),
            Activation::Tanh => Some(Unary::Tanh),
            Activation::Elu => Some(Unary::Elu),
            Activation::Silu => Some(Unary::Silu),
            Activation::Softplus => Some(Unary::Softplus),
        }
    }
}

/// An MLP: `Linear → act → … → Linear → act_last`.
///
/// Parameters are, in order, `layer0.weight, layer0.bias, layer1.weight, …`
/// ([`params`](Self::params), [`param_names`](Self::param_names)); every gradient and
/// optimiser state list follows this order.
///
/// ```
/// use oac2::nn::{Activation, Init, Mlp};
/// let mut rng = oac2::rng::stream(0, oac2::rng::Purpose::NetworkInit, 0);
/// let q = Mlp::<f32>::new(&[23, 256, 256, 1], Activation::Relu, Activation::Identity,
///                         Init::TorchDefault, &mut rng).unwrap();
/// let x = faer::Mat::<f32>::zeros(5, 23); // (batch 5, in 23)
/// assert_eq!(q.forward(x.as_ref()).shape(), (5, 1));
/// assert_eq!(q.param_names("critic1")[0], "critic1.layer0.weight");
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(bound = "T: Real", try_from = "MlpData<T>")]
pub struct Mlp<T> {
    layers: Vec<Linear<T>>,
    activations: Vec<Activation>,
}

/// The serialised form of an [`Mlp`], validated by [`Mlp::from_layers`] on load.
#[derive(Deserialize)]
#[serde(bound = "T: Real")]
struct MlpData<T> {
    layers: Vec<Linear<T>>,
    activations: Vec<Activation>,
}

impl<T: Real> TryFrom<MlpData<T>> for Mlp<T> {
    type Error = NnError;
    fn try_from(d: MlpData<T>) -> Result<Self, NnError> {
        Mlp::from_layers(d.layers, d.activations)
    }
}

/// The nodes of an MLP recorded on a tape.
#[derive(Clone, Debug)]
pub struct MlpVars {
    /// The output (`batch × out_dim`).
    pub out: Var,
    /// The parameter leaves in [`Mlp::params`] order.
    pub params: Vec<Var>,
}

impl<T: Real> Mlp<T> {
    /// `sizes = [in, hidden…, out]`, `hidden` after every hidden layer and `output` after the
    /// last, parameters drawn with `init` from `rng` layer by layer.
    pub fn new(
        sizes: &[usize],
        hidden: Activation,
        output: Activation,
        init: Init,
        rng: &mut impl Rng,
    ) -> Result<Self, NnError> {
        let n = sizes.len().saturating_sub(1);
        let mut acts = vec![hidden; n];
        if let Some(l) = acts.last_mut() {
            *l = output;
        }
        Self::with_activations(sizes, &acts, init, rng)
    }

    /// One activation per layer (`activations.len() == sizes.len() − 1`).
    pub fn with_activations(
        sizes: &[usize],
        activations: &[Activation],
        init: Init,
        rng: &mut impl Rng,
    ) -> Result<Self, NnError> {
        check_sizes(sizes, activations.len())?;
        let layers = sizes
            .windows(2)
            .map(|w| Linear::init(w[0], w[1], init, rng))
            .collect();
        Ok(Mlp {
            layers,
            activations: activations.to_vec(),
        })
    }

    /// An MLP from given layers (consecutive widths must agree).
    pub fn from_layers(
        layers: Vec<Linear<T>>,
        activations: Vec<Activation>,
    ) -> Result<Self, NnError> {
        let mut sizes: Vec<usize> = layers.iter().map(|l| l.in_dim()).collect();
        if let Some(l) = layers.last() {
            sizes.push(l.out_dim());
        }
        check_sizes(&sizes, activations.len())?;
        for (i, w) in layers.windows(2).enumerate() {
            if w[0].out_dim() != w[1].in_dim() {
                return Err(NnError::Shape {
                    what: if i == 0 {
                        "layer 1 in_dim"
                    } else {
                        "layer in_dim (previous out_dim)"
                    },
                    expected: w[0].out_dim(),
                    got: w[1].in_dim(),
                });
            }
        }
        Ok(Mlp {
            layers,
            activations,
        })
    }

    pub fn in_dim(&self) -> usize {
        self.layers[0].in_dim()
    }
    pub fn out_dim(&self) -> usize {
        self.layers[self.layers.len() - 1].out_dim()
    }
    pub fn layers(&self) -> &[Linear<T>] {
        &self.layers
    }
    pub fn activations(&self) -> &[Activation] {
        &self.activations
    }

    /// Parameter slices in order (`layer0.weight, layer0.bias, …`).
    pub fn params(&self) -> Vec<&[T]> {
        self.layers
            .iter()
            .flat_map(|l| [l.weight(), l.bias()])
            .collect()
    }

    /// Mutable parameter slices in [`params`](Self::params) order.
    pub fn params_mut(&mut self) -> Vec<&mut [T]> {
        let mut out = Vec::with_capacity(2 * self.layers.len());
        for l in &mut self.layers {
            let (w, b) = l.params_mut();
            out.push(w);
            out.push(b);
        }
        out
    }

    /// Lengths of the parameters in order.
    pub fn param_lens(&self) -> Vec<usize> {
        self.params().iter().map(|p| p.len()).collect()
    }

    /// Total number of scalars.
    pub fn num_params(&self) -> usize {
        self.param_lens().iter().sum()
    }

    /// Hierarchical names: `{prefix}.layer{i}.weight` / `.bias` (no leading dot if `prefix` is
    /// empty).
    pub fn param_names(&self, prefix: &str) -> Vec<String> {
        let p = if prefix.is_empty() {
            String::new()
        } else {
            format!("{prefix}.")
        };
        (0..self.layers.len())
            .flat_map(|i| [format!("{p}layer{i}.weight"), format!("{p}layer{i}.bias")])
            .collect()
    }

    /// `(name, shape, data)` per parameter; shapes are PyTorch's (`[out, in]`, `[out]`).
    pub fn named_params(&self, prefix: &str) -> Vec<(String, Vec<usize>, &[T])> {
        let names = self.param_names(prefix);
        let mut out = Vec::with_capacity(names.len());
        for (i, l) in self.layers.iter().enumerate() {
            out.push((
                names[2 * i].clone(),
                vec![l.out_dim(), l.in_dim()],
                l.weight(),
            ));
            out.push((names[2 * i + 1].clone(), vec![l.out_dim()], l.bias()));
        }
        out
    }

    /// Records the network on a tape. With `grad`, parameters are differentiated leaves
    /// (training); without, constants borrowed with no copy (targets, exploration).
    pub fn on_tape<'p>(&'p self, tape: &mut Tape<'p, T>, x: Var, grad: bool) -> MlpVars {
        let mut h = x;
        let mut params = Vec::with_capacity(2 * self.layers.len());
        for (l, a) in self.layers.iter().zip(&self.activations) {
            let (z, p) = l.on_tape(tape, h, grad);
            params.extend(p);
            h = match a.unary() {
                Some(u) => tape.unary(z, u),
                None => z,
            };
        }
        MlpVars { out: h, params }
    }

    /// Plain evaluation (values only, sequential; runs the same kernels as the tape). `x` may
    /// be f32 or f64 (converted to `T`).
    ///
    /// # Panics
    /// If `x` does not have `in_dim` columns.
    pub fn forward<U: Real>(&self, x: MatRef<'_, U>) -> Mat<T> {
        assert_eq!(x.ncols(), self.in_dim(), "Mlp::forward input width");
        let mut tape = Tape::new();
        let xv = tape.input(x, false);
        let out = self.on_tape(&mut tape, xv, false).out;
        let v = tape.value_mat(out);
        Mat::from_fn(v.nrows(), v.ncols(), |i, j| *v.get(i, j))
    }

    /// Polyak averaging `θ ← (1 − τ)·θ + τ·θ_src` (target networks).
    ///
    /// # Panics
    /// If the two networks' shapes differ.
    pub fn soft_update_from(&mut self, src: &Mlp<T>, tau: f64) {
        let t = T::from_f64(tau);
        let one_t = T::from_f64(1.0 - tau);
        let srcp = src.params();
        assert_eq!(
            srcp.len(),
            2 * self.layers.len(),
            "soft update between different MLPs"
        );
        for (d, s) in self.params_mut().into_iter().zip(srcp) {
            assert_eq!(d.len(), s.len(), "soft update between different MLPs");
            let blend = |(d, s): (&mut [T], &[T])| {
                super::wide(
                    #[inline(always)]
                    || {
                        for (d, &s) in d.iter_mut().zip(s) {
                            *d = one_t * *d + t * s;
                        }
                    },
                )
            };
            if d.len() <= POLYAK_CHUNK {
                blend((d, s));
            } else {
                // Entrywise and independent: any split gives the same bits.
                d.par_chunks_mut(POLYAK_CHUNK)
                    .zip(s.par_chunks(POLYAK_CHUNK))
                    .for_each(blend);
            }
        }
    }
}

fn check_sizes(sizes: &[usize], activations: usize) -> Result<(), NnError> {
    if sizes.len() < 2 {
        return Err(NnError::TooFewSizes { got: sizes.len() });
    }
    if let Some(index) = sizes.iter().position(|&s| s == 0) {
        return Err(NnError::ZeroWidth { index });
    }
    if activations != sizes.len() - 1 {
        return Err(NnError::ActivationCount {
            layers: sizes.len() - 1,
            activations,
        });
    }
    Ok(())
}
