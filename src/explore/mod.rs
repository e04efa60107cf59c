//! Exploration maths (f64): Gaussian helpers, OAC (eq. 10) and OAC2 (eq. 14, Prop. 2).
//!
//! Everything here is pure, allocation-free on the hot path, and deterministic: a state's
//! answer depends only on its inputs, so the batched solver gives the same bits on any number
//! of threads.
//!
//! # The problem (one state)
//!
//! The target policy is `π_T = N(μ_T, Σ_T)`, `Σ_T = diag(σ²)`. The critics' upper bound is
//! modelled around `μ_T` by `q̄(u) = q0 + hᵀ(u − μ_T) [+ ½ (u − μ_T)ᵀ H (u − μ_T)]`.
//!
//! - **OAC** (eq. 10): `μ_E = μ_T + sqrt(2δ) Σ_T h / ‖h‖_Σ`, `Σ_E = Σ_T` (`μ_E = μ_T` if `h = 0`).
//! - **OAC2** (eq. 14): maximise `E_{N(μ,Σ)}[q̄]` subject to `KL(N(μ,Σ) ‖ π_T) ≤ δ` and
//!   `entropy(N(μ,Σ)) ≥ ε`, solved exactly through the dual of Prop. 2 (see [`oac2`]).
//!   [`Oac2Mode::Paper`] is the paper's Algorithm 1 (second order when `H ≺ 0`, else exactly
//!   the OAC answer, whose entropy is then `entropy(π_T)` whatever `ε` is);
//!   [`Oac2Mode::TrustRegion`] solves every state with the second-order model (`λ > max η`).
//!
//! # API
//!
//! ```
//! use oac2::explore::{solve, Method, Oac2Mode, MethodUsed, Problem};
//! let p = Problem {
//!     mean: &[0.1, -0.2],
//!     std: &[0.5, 0.3],
//!     grad: &[1.0, 2.0],
//!     hess: Some(&[-1.0, 0.2, 0.2, -0.5]), // row-major d×d; None = linear model
//!     delta: 23.53,
//!     min_entropy: -6.0,
//! };
//! let sol = solve(&p, Method::Oac2(Oac2Mode::Paper))?;
//! assert_eq!(sol.stats.method_used, MethodUsed::Oac2);
//! assert!(sol.stats.kl <= 23.53 * (1.0 + 1e-9));
//! // Sample u = sol.mean + L z with L = sol.factor (row-major d×d, Σ = L Lᵀ), z ~ N(0, I).
//! # Ok::<(), oac2::explore::ExploreError>(())
//! ```
//!
//! Hot path without allocation: keep a [`Workspace`] per thread and call [`solve_into`] with
//! output slices; for many states use [`solve_batch`] / [`solve_batch_into`] (rayon over states,
//! row-major `N×d` means/stds/grads and `N×d×d` Hessians).

#![warn(missing_docs)]
// Index loops read like the matrix formulas they implement.
#![allow(clippy::needless_range_loop)]

pub mod batch;
pub mod error;
pub mod gaussian;
pub mod jacobi;
#[cfg(feature = "cli")]
pub mod jsonl;
pub mod oac;
pub mod oac2;
pub mod symeig;

#[doc(hidden)]
pub use batch::solve_batch_into_one_by_one;
pub use batch::{Batch, BatchSolution, solve_batch, solve_batch_into};
pub use error::{ASYMMETRY_TOL, ExploreError, Field};
pub use oac2::Oac2Mode;

use faer::dyn_stack::MemBuffer;
use faer::{Col, Mat};
use gaussian::HALF_LN_2PI_E;

/// One state's exploration problem. All slices are borrowed; `d = mean.len()`.
#[derive(Clone, Copy, Debug)]
pub struct Problem<'a> {
    /// `μ_T` (length `d`).
    pub mean: &'a [f64],
    /// `σ`, `Σ_T = diag(σ²)` (length `d`, all `> 0`).
    pub std: &'a [f64],
    /// `h = ∇_u Q_UB` at `μ_T` (length `d`).
    pub grad: &'a [f64],
    /// `H = ∇²_u Q_UB` at `μ_T`, row-major `d×d`, symmetric within [`ASYMMETRY_TOL`]
    /// (the symmetric part is used). `None`: the linear model (`H = 0`).
    pub hess: Option<&'a [f64]>,
    /// `δ > 0`, the KL budget (paper: 23.53).
    pub delta: f64,
    /// `ε`, the minimum entropy of the exploration policy (paper: −6). Used by OAC2 only.
    pub min_entropy: f64,
}

/// Which exploration rule to apply.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Method {
    /// OAC, eq. 10.
    Oac,
    /// OAC2, eq. 14, in the given mode. A state whose second-order problem has no feasible
    /// point (no Gaussian within KL `δ` of `π_T` has entropy `≥ ε`) gets eq. 10's answer
    /// (`Σ_E = Σ_T`), flagged [`Fallback::EntropyInfeasible`] in its [`Stats`]: an unlucky
    /// state is never an error. This is what training uses.
    Oac2(Oac2Mode),
    /// OAC2 as [`Method::Oac2`], but such a state is [`ExploreError::InfeasibleEntropyBound`]
    /// (for callers who want to know rather than be given eq. 10).
    Oac2Strict(Oac2Mode),
}

impl Method {
    /// `(mode, strict)` for the OAC2 methods, `None` for OAC.
    pub fn oac2(self) -> Option<(Oac2Mode, bool)> {
        match self {
            Method::Oac => None,
            Method::Oac2(mode) => Some((mode, false)),
            Method::Oac2Strict(mode) => Some((mode, true)),
        }
    }
}

/// Why a state's answer is not the one its method asked for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Fallback {
    /// OAC2's second-order problem had no feasible point (the least KL at entropy `≥ ε` exceeds
    /// `δ`, DESIGN step 6), so the answer is eq. 10's with `Σ_E = Σ_T`.
    EntropyInfeasible,
}

impl Fallback {
    /// The name used in JSON answers and logs (`"entropy-infeasible"`).
    pub fn name(self) -> &'static str {
        match self {
            Fallback::EntropyInfeasible => "entropy-infeasible",
        }
    }
}

/// Which formula produced the answer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MethodUsed {
    /// The OAC closed form (eq. 10): `Σ_E = Σ_T`.
    Oac,
    /// The second-order solution of eq. 14 (Prop. 2).
    Oac2,
}

/// Everything about an answer except the mean and factor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stats {
    /// Which formula produced the answer.
    pub method_used: MethodUsed,
    /// Whether `H` was negative definite (`false` without a Hessian). [`Method::Oac`] does not
    /// test it (eq. 10 does not depend on it) and always reports `false`.
    pub concave: bool,
    /// KL multiplier `λ ≥ 0` (for OAC: `‖h‖_Σ / sqrt(2δ)`, the multiplier with `Σ` fixed).
    pub lambda: f64,
    /// Entropy multiplier `ω ≥ 0` (0 for OAC).
    pub omega: f64,
    /// Achieved `KL(π_E ‖ π_T)`.
    pub kl: f64,
    /// Achieved `entropy(π_E)`.
    pub entropy: f64,
    /// `E_{π_E}[q̄] − q0`: the expected gain over `μ_T` under the quadratic model when a Hessian
    /// is given, under the linear model otherwise.
    pub objective: f64,
    /// `Some` when the answer is a fallback (see [`Method::Oac2`]); then `method_used` is
    /// [`MethodUsed::Oac`].
    pub fallback: Option<Fallback>,
}

/// The exploration policy `π_E = N(mean, L Lᵀ)` of one state.
#[derive(Clone, Debug, PartialEq)]
pub struct Solution {
    /// `μ_E` (length `d`).
    pub mean: Vec<f64>,
    /// `L`, row-major `d×d`, with `Σ_E = L Lᵀ` (not triangular in general).
    pub factor: Vec<f64>,
    /// Multipliers, achieved KL/entropy, objective, method used.
    pub stats: Stats,
}

impl Solution {
    /// The action dimension `d`.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// `Σ_E = L Lᵀ`, row-major `d×d`: O(d²) when `L` is diagonal (OAC's answer, ReLU critics),
    /// O(d³) otherwise. Entries may overflow to infinity for huge `σ` (see [`Solution::try_cov`]).
    pub fn cov(&self) -> Vec<f64> {
        let d = self.dim();
        let mut cov = vec![0.0; d * d];
        cov_from_factor(d, &self.factor, &mut cov);
        cov
    }

    /// [`Solution::cov`], or [`ExploreError::Overflow`] if an entry is not finite (`L` is
    /// finite, but `L Lᵀ` may not be, e.g. for `σ = 1e200`).
    pub fn try_cov(&self) -> Result<Vec<f64>, ExploreError> {
        let d = self.dim();
        let mut cov = vec![0.0; d * d];
        try_cov_from_factor(d, &self.factor, &mut cov)?;
        Ok(cov)
    }
}

/// [`cov_from_factor`], or [`ExploreError::Overflow`] if an entry of `L Lᵀ` is not finite.
pub fn try_cov_from_factor(d: usize, factor: &[f64], cov: &mut [f64]) -> Result<(), ExploreError> {
    cov_from_factor(d, factor, cov);
    if all_finite(cov) {
        Ok(())
    } else {
        Err(ExploreError::Overflow {
            quantity: "the exploration covariance L·Lᵀ",
        })
    }
}

/// `Σ = L Lᵀ` of a row-major `d×d` factor into `cov` (row-major `d×d`): the sums run over `k`
/// in order, so every caller (`oac2 explore`, the Python bindings) gets the same bits.
///
/// # Panics
/// If `factor` or `cov` is not `d·d` long.
pub fn cov_from_factor(d: usize, factor: &[f64], cov: &mut [f64]) {
    assert!(factor.len() == d * d && cov.len() == d * d);
    let l = factor;
    // The same bits as the sums below: their other terms are all +0 (positive diagonal times +0).
    let diagonal = (0..d * d).all(|k| k % (d + 1) == 0 || l[k].to_bits() == 0);
    if diagonal {
        cov.fill(0.0);
        for i in 0..d {
            cov[i * d + i] = l[i * d + i] * l[i * d + i];
        }
        return;
    }
    for i in 0..d {
        for j in 0..d {
            cov[i * d + j] = (0..d).map(|k| l[i * d + k] * l[j * d + k]).sum();
        }
    }
}

/// Scratch space for [`solve_into`]: sized for one dimension, resized (allocating) only when
/// the dimension changes. Its contents never influence a result.
pub struct Workspace {
    dim: usize,
    /// `ĥ = S h` (scaled).
    pub(crate) hh: Vec<f64>,
    /// `Ĥ = S H S` (scaled), row-major.
    pub(crate) hmat: Vec<f64>,
    /// faer's eigenvector and eigenvalue outputs (large `d`).
    pub(crate) evecs: Mat<f64>,
    pub(crate) evals: Col<f64>,
    /// Eigenvalues `η` and eigenvectors `V` (row-major, columns are eigenvectors).
    pub(crate) eta: Vec<f64>,
    pub(crate) v: Vec<f64>,
    /// Jacobi's working copy of `Ĥ` (row-major).
    pub(crate) jac: Vec<f64>,
    /// `c = Vᵀ ĥ`, `g = λ_min − η`, whitened mean `ν`, eigen-coordinates mean, variances `s`.
    pub(crate) c: Vec<f64>,
    pub(crate) g: Vec<f64>,
    pub(crate) nu: Vec<f64>,
    pub(crate) nu_eig: Vec<f64>,
    pub(crate) s: Vec<f64>,
    /// Whitened factor `V diag(sqrt s)`, row-major.
    pub(crate) lhat: Vec<f64>,
    pub(crate) mem: MemBuffer,
    pub(crate) eigensolver: EigenSolver,
}

/// Which symmetric eigensolver OAC2 uses (for benchmarks and cross-checks; the answers agree to
/// rounding). Set with [`Workspace::set_eigensolver`].
#[doc(hidden)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum EigenSolver {
    /// [`symeig`] (tridiagonal QL on stack arrays) for `d ≤ 8`, faer above: the default.
    #[default]
    Auto,
    /// The cyclic Jacobi of [`jacobi`] for `d ≤ 6` (the solver before), faer above.
    Jacobi,
    /// faer's `self_adjoint_evd` for every `d`.
    Faer,
}

impl std::fmt::Debug for Workspace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Workspace").field("dim", &self.dim).finish()
    }
}

impl Default for Workspace {
    fn default() -> Self {
        Workspace::new(0)
    }
}

impl Workspace {
    /// A workspace for dimension `dim` (any other dimension works too, after a resize).
    pub fn new(dim: usize) -> Self {
        let mut ws = Workspace {
            dim: usize::MAX,
            hh: Vec::new(),
            hmat: Vec::new(),
            evecs: Mat::zeros(0, 0),
            evals: Col::zeros(0),
            eta: Vec::new(),
            v: Vec::new(),
            jac: Vec::new(),
            c: Vec::new(),
            g: Vec::new(),
            nu: Vec::new(),
            nu_eig: Vec::new(),
            s: Vec::new(),
            lhat: Vec::new(),
            mem: MemBuffer::new(faer::dyn_stack::StackReq::EMPTY),
            eigensolver: EigenSolver::Auto,
        };
        // Dimension 0 needs no allocation, so `Default` cannot fail; other sizes are allocated
        // here when they fit, else by the first solve (which then reports the failure).
        let _ = ws.ensure(dim);
        ws
    }

    /// Chooses the eigensolver (default [`EigenSolver::Auto`]).
    #[doc(hidden)]
    pub fn set_eigensolver(&mut self, eigensolver: EigenSolver) {
        self.eigensolver = eigensolver;
    }

    /// Sizes the buffers every method needs for dimension `d` (a no-op if they have it); the
    /// eigendecomposition's buffers follow on first use ([`Workspace::ensure_eigen`]), so OAC
    /// never allocates them. A failed allocation is [`ExploreError::OutOfMemory`], not an abort.
    pub(crate) fn ensure(&mut self, d: usize) -> Result<(), ExploreError> {
        if self.dim == d {
            return Ok(());
        }
        let d2 = d
            .checked_mul(d)
            .ok_or(ExploreError::OutOfMemory { bytes: usize::MAX })?;
        // Marked unsized until every buffer has its new size.
        self.dim = usize::MAX;
        for v in [
            &mut self.hh,
            &mut self.eta,
            &mut self.c,
            &mut self.g,
            &mut self.nu,
            &mut self.nu_eig,
            &mut self.s,
        ] {
            zeros(v, d)?;
        }
        zeros(&mut self.hmat, d2)?;
        zeros(&mut self.lhat, d2)?;
        for v in [&mut self.v, &mut self.jac] {
            *v = Vec::new();
        }
        self.evecs = Mat::zeros(0, 0);
        self.evals = Col::zeros(0);
        self.mem = MemBuffer::new(faer::dyn_stack::StackReq::EMPTY);
        self.dim = d;
        Ok(())
    }

    /// Sizes the eigendecomposition's buffers (`V`; Jacobi's and faer's as `self.eigensolver`
    /// and `d` need them) for the current dimension.
    pub(crate) fn ensure_eigen(&mut self) -> Result<(), ExploreError> {
        let d = self.dim;
        let d2 = d * d;
        if self.v.len() != d2 {
            zeros(&mut self.v, d2)?;
        }
        if self.eigensolver == EigenSolver::Jacobi && self.jac.len() != d2 {
            zeros(&mut self.jac, d2)?;
        }
        let faer_needed = d > symeig::SMALL_MAX_DIM || self.eigensolver == EigenSolver::Faer;
        if faer_needed && self.evals.nrows() != d {
            let oom = ExploreError::OutOfMemory {
                bytes: d2.saturating_mul(8),
            };
            let mut evecs = Mat::new();
            evecs.try_reserve(d, d).map_err(|_| oom.clone())?;
            evecs.resize_with(d, d, |_, _| 0.0);
            self.mem = MemBuffer::try_new(oac2::evd_scratch(d)).map_err(|_| oom)?;
            self.evecs = evecs;
            self.evals = Col::zeros(d);
        }
        Ok(())
    }
}

/// Resizes `v` to `n·d·d` entries (`n` blocks of `d × d`; new entries zero), reporting a
/// failed allocation — or a length that does not even fit `usize` — instead of aborting.
pub(crate) fn resize_blocks(v: &mut Vec<f64>, n: usize, d: usize) -> Result<(), ExploreError> {
    let len = n
        .checked_mul(d)
        .and_then(|nd| nd.checked_mul(d))
        .ok_or(ExploreError::OutOfMemory { bytes: usize::MAX })?;
    if len > v.len() {
        v.try_reserve_exact(len - v.len())
            .map_err(|_| ExploreError::OutOfMemory {
                bytes: len.saturating_mul(8),
            })?;
    }
    v.resize(len, 0.0);
    Ok(())
}

/// Resizes `v` to `n` zeros, reporting a failed allocation instead of aborting.
fn zeros(v: &mut Vec<f64>, n: usize) -> Result<(), ExploreError> {
    v.clear();
    v.try_reserve_exact(n)
        .map_err(|_| ExploreError::OutOfMemory {
            bytes: n.saturating_mul(8),
        })?;
    v.resize(n, 0.0);
    Ok(())
}

/// No infinity or NaN in `xs` (an integer reduction over the exponent bits, which the compiler
/// vectorises, unlike a short-circuiting test).
#[inline]
fn all_finite(xs: &[f64]) -> bool {
    const EXP: u64 = 0x7ff0_0000_0000_0000;
    xs.iter()
        .fold(0u64, |bad, x| bad | u64::from(x.to_bits() & EXP == EXP))
        == 0
}

/// The bits of `|x|`: for non-NaN `x` their order as integers is the order of `|x|`.
#[inline]
fn abs_bits(x: f64) -> u64 {
    x.to_bits() & !(1u64 << 63)
}

/// For `x ≥ 0`: `(2^k, f1, f2)` with `x · f1 · f2 ∈ [1, 2)` and `f1 f2 = 2^−k` (two exact
/// factors, since `2^−k` alone may not be a normal number); `(1, 1, 1)` for `x = 0`.
fn pow2_normaliser(x: f64) -> (f64, f64, f64) {
    if x == 0.0 || !x.is_finite() {
        return (1.0, 1.0, 1.0);
    }
    let pre = if x < f64::MIN_POSITIVE { 600 } else { 0 };
    let y = x * symeig::pow2(pre);
    let k = symeig::exponent(y) - pre;
    // 2^k for k ∈ [−1074, 1023]: normal from its bits, or a subnormal power of two.
    let unscale = if k >= -1022 {
        symeig::pow2(k)
    } else {
        f64::from_bits(1u64 << (k + 1074))
    };
    // 2^−k = f1 · f2, each a normal power of two.
    let (f1, f2) = if -k > 1023 {
        (symeig::pow2(600), symeig::pow2(-k - 600))
    } else if -k < -1022 {
        (0.5, symeig::pow2(-k + 1))
    } else {
        (1.0, symeig::pow2(-k))
    };
    (unscale, f1, f2)
}

/// `Σ ln x_i` for positive `x` with one logarithm per ~1e150 of dynamic range (the product is
/// renormalised before it can overflow or underflow).
fn sum_ln(xs: &[f64]) -> f64 {
    let mut sum = 0.0;
    let mut prod = 1.0f64;
    for &x in xs {
        let next = prod * x;
        if (1e-150..=1e150).contains(&next) {
            prod = next;
        } else {
            sum += prod.ln() + x.ln();
            prod = 1.0;
        }
    }
    sum + prod.ln()
}

fn check_len(field: Field, got: usize, expected: usize) -> Result<(), ExploreError> {
    if got == expected {
        Ok(())
    } else {
        Err(ExploreError::WrongLength {
            field,
            expected,
            got,
        })
    }
}

fn check_finite(field: Field, xs: &[f64]) -> Result<(), ExploreError> {
    match xs.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(ExploreError::NonFinite {
            field,
            index,
            value: xs[index],
        }),
        None => Ok(()),
    }
}

/// Whether `validate` would accept the problem apart from the Hessian's symmetry (which the
/// whitening pass checks): branch-free reductions over the inputs, so the common valid case
/// costs no per-element branches. Lengths must already match.
#[inline]
fn valid_fast(p: &Problem<'_>, method: Method) -> bool {
    // σ finite and ≥ the smallest normal (so neither non-positive nor subnormal nor NaN).
    let std_ok = p.std.iter().fold(true, |ok, &s| {
        ok & (f64::MIN_POSITIVE..=f64::MAX).contains(&s)
    });
    std_ok
        && all_finite(p.mean)
        && all_finite(p.grad)
        && p.delta.is_finite()
        && p.delta > 0.0
        && (p.min_entropy.is_finite() || method.oac2().is_none())
        && p.hess.is_none_or(all_finite)
}

/// Checks a problem's lengths (nothing is sized from `d` before this); returns `d`.
fn check_shapes(p: &Problem<'_>) -> Result<usize, ExploreError> {
    let d = p.mean.len();
    if d == 0 {
        return Err(ExploreError::ZeroDimension);
    }
    check_len(Field::Std, p.std.len(), d)?;
    check_len(Field::Grad, p.grad.len(), d)?;
    if let Some(h) = p.hess {
        // `d·d` overflows only for lengths no slice can have, so `h.len()` cannot match then.
        check_len(Field::Hess, h.len(), d.saturating_mul(d))?;
    }
    Ok(d)
}

/// Checks a problem; returns `d`.
fn validate(p: &Problem<'_>, method: Method) -> Result<usize, ExploreError> {
    let d = check_shapes(p)?;
    check_finite(Field::Mean, p.mean)?;
    check_finite(Field::Std, p.std)?;
    if let Some(index) = p.std.iter().position(|&s| s <= 0.0) {
        return Err(ExploreError::NonPositiveStd {
            index,
            value: p.std[index],
        });
    }
    if let Some(index) = p.std.iter().position(|&s| s < f64::MIN_POSITIVE) {
        return Err(ExploreError::SubnormalStd {
            index,
            value: p.std[index],
        });
    }
    check_finite(Field::Grad, p.grad)?;
    check_finite(Field::Delta, &[p.delta])?;
    if p.delta <= 0.0 {
        return Err(ExploreError::NonPositiveDelta { value: p.delta });
    }
    if method.oac2().is_some() {
        check_finite(Field::MinEntropy, &[p.min_entropy])?;
    }
    if let Some(h) = p.hess {
        check_finite(Field::Hess, h)?;
        let max_abs = h.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let tolerance = ASYMMETRY_TOL * max_abs;
        for i in 0..d {
            for j in i + 1..d {
                let (upper, lower) = (h[i * d + j], h[j * d + i]);
                if (upper - lower).abs() > tolerance {
                    return Err(ExploreError::AsymmetricHessian {
                        row: i,
                        col: j,
                        upper,
                        lower,
                        tolerance,
                    });
                }
            }
        }
    }
    Ok(d)
}

/// Solves one state (allocating the answer). See [`solve_into`] for the allocation-free form.
/// Shapes are checked before anything is sized from them, and a failed allocation is
/// [`ExploreError::OutOfMemory`].
pub fn solve(problem: &Problem<'_>, method: Method) -> Result<Solution, ExploreError> {
    let d = check_shapes(problem)?;
    let mut ws = Workspace::default();
    let mut mean = Vec::new();
    let mut factor = Vec::new();
    zeros(&mut mean, d)?;
    zeros(&mut factor, d * d)?;
    let stats = solve_into(problem, method, &mut ws, &mut mean, &mut factor)?;
    Ok(Solution {
        mean,
        factor,
        stats,
    })
}

/// Relative slack allowed on the KL and entropy bounds of a returned answer (rounding).
pub const FEASIBILITY_TOL: f64 = 1e-9;

/// Solves one state into `mean_out` (length `d`) and `factor_out` (row-major `d×d`,
/// `Σ_E = L Lᵀ`), using `ws` as scratch: no allocation once `ws` has seen dimension `d`.
/// On error the outputs are unspecified.
pub fn solve_into(
    problem: &Problem<'_>,
    method: Method,
    ws: &mut Workspace,
    mean_out: &mut [f64],
    factor_out: &mut [f64],
) -> Result<Stats, ExploreError> {
    let prep = prepare(problem, method, ws, mean_out, factor_out)?;
    let w = match method.oac2() {
        None => oac_whitened(problem, ws, prep.d),
        Some((mode, strict)) => oac2::solve_whitened(ws, &prep.oac2(problem, mode, strict))?,
    };
    conclude(problem, &prep, &w, ws, mean_out, factor_out)
}

/// What [`prepare`] learnt about a state, for the steps after it.
#[derive(Clone, Copy)]
struct Prep {
    d: usize,
    /// `Ĥ` has no off-diagonal entry.
    diagonal: bool,
    /// `2^k`, the scale of `ĥ, Ĥ` to undo.
    unscale: f64,
    /// `entropy(π_T)`.
    target_entropy: f64,
}

impl Prep {
    /// The whitened OAC2 problem of `problem` after this preparation.
    #[inline]
    fn oac2(&self, problem: &Problem<'_>, mode: Oac2Mode, strict: bool) -> oac2::Oac2Setup {
        oac2::Oac2Setup::new(
            self.d,
            self.diagonal,
            problem.delta,
            problem.min_entropy,
            self.target_entropy,
            mode,
            strict,
        )
    }
}

#[inline]
fn oac_whitened(problem: &Problem<'_>, ws: &mut Workspace, d: usize) -> Whitened {
    // Eq. 10 needs no concavity test, and OAC does not make one: its cost stays O(d²) with a
    // Hessian (the whitening and the objective), where a Cholesky would be O(d³).
    oac::closed_form(ws, d, problem.delta, false)
}

/// Validation and whitening: `ĥ` and `Ĥ` (scaled) into `ws`.
#[inline(always)]
fn prepare(
    problem: &Problem<'_>,
    method: Method,
    ws: &mut Workspace,
    mean_out: &[f64],
    factor_out: &[f64],
) -> Result<Prep, ExploreError> {
    let d = problem.mean.len();
    let lengths_ok = d > 0
        && problem.std.len() == d
        && problem.grad.len() == d
        && problem.hess.is_none_or(|h| h.len() == d * d);
    if !(lengths_ok && valid_fast(problem, method)) {
        // The slow path names the first bad field (it returns `Ok` only if the fast one would).
        validate(problem, method)?;
    }
    check_len(Field::MeanOut, mean_out.len(), d)?;
    check_len(Field::FactorOut, factor_out.len(), d * d)?;
    ws.ensure(d)?;
    let std = problem.std;

    // Whiten (DESIGN step 1): ĥ = S h, Ĥ = S H S; then scale both by a power of two `2^−k`
    // (exact) so max |entry| ∈ [1, 2) (the maximiser is invariant to a positive scale of q̄;
    // λ, ω, objective scale back).
    // Maxima of absolute values as integer maxima of their bits (monotone for |x|, and one
    // cycle per step instead of f64::max's NaN-aware sequence; nothing here is NaN).
    let mut sc_h = 0u64;
    for i in 0..d {
        let v = std[i] * problem.grad[i];
        ws.hh[i] = v;
        sc_h = sc_h.max(abs_bits(v));
    }
    let mut sc_m = 0u64;
    let mut off_diag = 0u64;
    match problem.hess {
        Some(h) => {
            // One pass: the symmetric part, whitened, plus max |H_ij − H_ji| and max |H| for
            // the symmetry check of `validate`.
            let (mut asym, mut max_abs) = (0u64, 0u64);
            let hmat = &mut ws.hmat[..d * d];
            let h = &h[..d * d];
            for i in 0..d {
                let si = std[i];
                let hii = h[i * d + i];
                max_abs = max_abs.max(abs_bits(hii));
                let v = si * (0.5 * hii + 0.5 * hii) * si;
                hmat[i * d + i] = v;
                sc_m = sc_m.max(abs_bits(v));
                for j in i + 1..d {
                    let (upper, lower) = (h[i * d + j], h[j * d + i]);
                    asym = asym.max(abs_bits(upper - lower));
                    max_abs = max_abs.max(abs_bits(upper)).max(abs_bits(lower));
                    let v = si * (0.5 * upper + 0.5 * lower) * std[j];
                    hmat[i * d + j] = v;
                    hmat[j * d + i] = v;
                    off_diag = off_diag.max(abs_bits(v));
                }
            }
            sc_m = sc_m.max(off_diag);
            if f64::from_bits(asym) > ASYMMETRY_TOL * f64::from_bits(max_abs) {
                // Names the first asymmetric pair.
                validate(problem, method)?;
            }
        }
        None => ws.hmat[..d * d].fill(0.0),
    }
    let (sc_h, sc_m) = (f64::from_bits(sc_h), f64::from_bits(sc_m));
    if !sc_h.is_finite() {
        return Err(ExploreError::Overflow {
            quantity: "std·grad",
        });
    }
    // Without a Hessian sc_m = 0.
    if !sc_m.is_finite() {
        return Err(ExploreError::Overflow {
            quantity: "std·hess·std",
        });
    }
    let diagonal = off_diag == 0;
    let sc = sc_h.max(sc_m);
    let (unscale, f1, f2) = pow2_normaliser(sc);
    if sc > 0.0 {
        for v in ws.hh.iter_mut() {
            *v = *v * f1 * f2;
        }
        for v in ws.hmat.iter_mut() {
            *v = *v * f1 * f2;
        }
    }
    let target_entropy = d as f64 * HALF_LN_2PI_E + sum_ln(std);

    Ok(Prep {
        d,
        diagonal,
        unscale,
        target_entropy,
    })
}

/// `K` states at once on one thread (for [`batch`]): each result is bit-identical to
/// [`solve_into`]'s, but the states that need a Cholesky, an eigendecomposition ([`symeig`]) or a
/// root search at the same dimension run it in lockstep, one step of each in turn, so that
/// their dependency chains overlap in the core.
#[doc(hidden)]
pub fn solve_group_into<const K: usize>(
    problems: [&Problem<'_>; K],
    method: Method,
    mut ws: [&mut Workspace; K],
    mut means: [&mut [f64]; K],
    mut factors: [&mut [f64]; K],
) -> [Result<Stats, ExploreError>; K] {
    let Some((mode, strict)) = method.oac2() else {
        return core::array::from_fn(|k| {
            solve_into(problems[k], method, ws[k], means[k], factors[k])
        });
    };
    // Each state's progress lives in place, lane by lane (moving whole per-state results from
    // step to step cost a tenth of the batch's time). A state leaves the steps at its error or
    // at its answer in whitened coordinates.
    let mut error: [Option<ExploreError>; K] = [const { None }; K];
    let mut prep: [Option<(Prep, oac2::Oac2Setup)>; K] = [None; K];
    for k in 0..K {
        match prepare(problems[k], method, ws[k], means[k], factors[k]) {
            Ok(p) => prep[k] = Some((p, p.oac2(problems[k], mode, strict))),
            Err(e) => error[k] = Some(e),
        }
    }
    // Paper mode tests concavity by a Cholesky of −Ĥ.
    let cholesky = prep.map(|lane| match lane {
        Some((p, _)) if mode == Oac2Mode::Paper && !p.diagonal => Some(p.d),
        _ => None,
    });
    let nd = match same_dim(cholesky) {
        Some((d, take)) => oac::negative_definite_group(&mut ws, take, d),
        None => [None; K],
    };
    let mut whitened: [Option<Whitened>; K] = [None; K];
    let mut needs_eigen = [false; K];
    for k in 0..K {
        if let Some((_, setup)) = &prep[k] {
            match oac2::begin(ws[k], setup, nd[k]) {
                Ok(Some(w)) => whitened[k] = Some(w),
                Ok(None) => needs_eigen[k] = true,
                Err(e) => error[k] = Some(e),
            }
        }
    }
    let symeig_dims: [Option<usize>; K] = core::array::from_fn(|k| match prep[k] {
        Some((p, _)) if needs_eigen[k] && oac2::uses_symeig(ws[k], p.d, p.diagonal) => Some(p.d),
        _ => None,
    });
    let mut small = [None; K];
    if let Some((d, take)) = same_dim(symeig_dims) {
        let mut jobs = [const { None }; K];
        for ((w, job), take) in ws.iter_mut().zip(&mut jobs).zip(take) {
            if take && w.ensure_eigen().is_ok() {
                *job = Some(symeig::EigenJob {
                    a: &w.hmat,
                    eta: &mut w.eta,
                    v: &mut w.v,
                });
            }
        }
        small = symeig::sym_eigen_group_unsorted(d, jobs);
    }
    let mut plans: [Option<oac2::RootPlan>; K] = [None; K];
    for k in 0..K {
        let Some((p, setup)) = &prep[k] else { continue };
        if !needs_eigen[k] {
            continue;
        }
        if let Err(e) = oac2::eigen(ws[k], p.d, p.diagonal, small[k]) {
            error[k] = Some(e);
            continue;
        }
        match oac2::before_root(ws[k], setup) {
            Ok(plan) => plans[k] = Some(plan),
            Err(w) => whitened[k] = Some(w),
        }
    }
    let found = oac2::find_tau_group::<K>(core::array::from_fn(|k| match (&plans[k], &prep[k]) {
        (Some(plan), Some((p, _))) if plan.needs_search() => {
            Some((&*ws[k], plan, p.d, problems[k].delta))
        }
        _ => None,
    }));
    for k in 0..K {
        if let (Some(plan), Some((p, setup))) = (&plans[k], &prep[k]) {
            let root = found[k].unwrap_or_else(|| oac2::root(ws[k], plan, p.d, problems[k].delta));
            match oac2::at_root(ws[k], setup, plan, root) {
                Ok(w) => whitened[k] = Some(w),
                Err(e) => error[k] = Some(e),
            }
        }
    }
    core::array::from_fn(|k| match (error[k].take(), &prep[k], &whitened[k]) {
        (Some(e), _, _) => Err(e),
        (None, Some((p, _)), Some(w)) => conclude(problems[k], p, w, ws[k], means[k], factors[k]),
        // Every step above leaves a state with its error or its whitened answer.
        (None, _, _) => unreachable!("state {k} of a group left without an answer"),
    })
}

/// The dimension of the first lane that has one, and which lanes share it.
fn same_dim<const K: usize>(dims: [Option<usize>; K]) -> Option<(usize, [bool; K])> {
    let d = dims.iter().flatten().next().copied()?;
    Some((d, dims.map(|x| x == Some(d))))
}

/// Back from whitened coordinates, and the last checks on the answer.
#[inline(always)]
fn conclude(
    problem: &Problem<'_>,
    prep: &Prep,
    w: &Whitened,
    ws: &Workspace,
    mean_out: &mut [f64],
    factor_out: &mut [f64],
) -> Result<Stats, ExploreError> {
    let (d, unscale, target_entropy) = (prep.d, prep.unscale, prep.target_entropy);
    let std = problem.std;
    // Back to the original coordinates: μ = μ_T + S ν, L = S L̂.
    for i in 0..d {
        mean_out[i] = problem.mean[i] + std[i] * ws.nu[i];
        for j in 0..d {
            factor_out[i * d + j] = std[i] * ws.lhat[i * d + j];
        }
    }
    let scale = unscale;
    let stats = Stats {
        method_used: w.method_used,
        concave: w.concave,
        lambda: w.lambda * scale,
        omega: w.omega * scale,
        kl: w.kl,
        entropy: target_entropy + w.half_ln_det,
        objective: w.objective * scale,
        fallback: w.fallback,
    };
    let finite = all_finite(mean_out)
        && all_finite(factor_out)
        && all_finite(&[
            stats.lambda,
            stats.omega,
            stats.kl,
            stats.entropy,
            stats.objective,
        ]);
    if !finite {
        return Err(ExploreError::Overflow {
            quantity: "the exploration policy",
        });
    }
    // Last guard (found by fuzzing): at extreme scales rounding can push the answer past a
    // bound; an `Ok` is always feasible.
    let kl_bound = problem.delta * (1.0 + FEASIBILITY_TOL);
    if stats.kl > kl_bound {
        return Err(ExploreError::OutOfPrecision {
            quantity: "KL",
            value: stats.kl,
            bound: problem.delta,
        });
    }
    if stats.method_used == MethodUsed::Oac2 {
        let slack = FEASIBILITY_TOL * (1.0 + problem.min_entropy.abs() + target_entropy.abs());
        if stats.entropy < problem.min_entropy - slack {
            return Err(ExploreError::OutOfPrecision {
                quantity: "entropy",
                value: stats.entropy,
                bound: problem.min_entropy,
            });
        }
    }
    Ok(stats)
}

/// A solution in whitened, scaled coordinates (`ν` and `L̂` are in the workspace).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Whitened {
    pub method_used: MethodUsed,
    pub concave: bool,
    pub lambda: f64,
    pub omega: f64,
    pub kl: f64,
    /// `½ ln det Σ̂`.
    pub half_ln_det: f64,
    pub objective: f64,
    pub fallback: Option<Fallback>,
}
