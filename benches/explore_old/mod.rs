//! A frozen copy of `src/explore` as of commit 11cdadb (before the session-3 speed-ups), kept
//! only as the in-run baseline of `benches/explore.rs` (`*_old` rows). Not used by the library.

// Index loops read like the matrix formulas they implement.
#![allow(clippy::needless_range_loop)]

pub mod batch;
pub mod error;
pub mod gaussian;
pub mod jacobi;

pub mod oac;
pub mod oac2;
pub mod symeig;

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
    /// OAC2, eq. 14, in the given mode.
    Oac2(Oac2Mode),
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
    /// Whether `H` was negative definite (`false` without a Hessian).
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

    /// `Σ_E = L Lᵀ`, row-major `d×d`.
    pub fn cov(&self) -> Vec<f64> {
        let d = self.dim();
        let l = &self.factor;
        let mut cov = vec![0.0; d * d];
        for i in 0..d {
            for j in 0..d {
                cov[i * d + j] = (0..d).map(|k| l[i * d + k] * l[j * d + k]).sum();
            }
        }
        cov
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
        ws.ensure(dim);
        ws
    }

    /// Chooses the eigensolver (default [`EigenSolver::Auto`]).
    #[doc(hidden)]
    pub fn set_eigensolver(&mut self, eigensolver: EigenSolver) {
        self.eigensolver = eigensolver;
    }

    pub(crate) fn ensure(&mut self, d: usize) {
        if self.dim == d {
            return;
        }
        self.dim = d;
        self.hh = vec![0.0; d];
        self.hmat = vec![0.0; d * d];
        self.evecs = Mat::zeros(d, d);
        self.evals = Col::zeros(d);
        self.eta = vec![0.0; d];
        self.v = vec![0.0; d * d];
        self.jac = vec![0.0; d * d];
        self.c = vec![0.0; d];
        self.g = vec![0.0; d];
        self.nu = vec![0.0; d];
        self.nu_eig = vec![0.0; d];
        self.s = vec![0.0; d];
        self.lhat = vec![0.0; d * d];
        self.mem = MemBuffer::new(oac2::evd_scratch(d));
    }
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

/// Checks a problem; returns `d`.
fn validate(p: &Problem<'_>, method: Method) -> Result<usize, ExploreError> {
    let d = p.mean.len();
    if d == 0 {
        return Err(ExploreError::ZeroDimension);
    }
    check_len(Field::Std, p.std.len(), d)?;
    check_len(Field::Grad, p.grad.len(), d)?;
    if let Some(h) = p.hess {
        check_len(Field::Hess, h.len(), d * d)?;
    }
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
    if matches!(method, Method::Oac2(_)) {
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
pub fn solve(problem: &Problem<'_>, method: Method) -> Result<Solution, ExploreError> {
    let d = problem.mean.len();
    let mut ws = Workspace::new(d);
    let mut mean = vec![0.0; d];
    let mut factor = vec![0.0; d * d];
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
    let d = validate(problem, method)?;
    check_len(Field::MeanOut, mean_out.len(), d)?;
    check_len(Field::FactorOut, factor_out.len(), d * d)?;
    ws.ensure(d);
    let std = problem.std;

    // Whiten (DESIGN step 1): ĥ = S h, Ĥ = S H S; then scale both by a power of two `2^−k`
    // (exact) so max |entry| ∈ [1, 2) (the maximiser is invariant to a positive scale of q̄;
    // λ, ω, objective scale back).
    let mut sc_h = 0.0f64;
    for i in 0..d {
        let v = std[i] * problem.grad[i];
        ws.hh[i] = v;
        sc_h = sc_h.max(v.abs());
    }
    if !sc_h.is_finite() {
        return Err(ExploreError::Overflow {
            quantity: "std·grad",
        });
    }
    let mut sc_m = 0.0f64;
    let mut off_diag = 0.0f64;
    match problem.hess {
        Some(h) => {
            for i in 0..d {
                for j in i..d {
                    let sym = 0.5 * h[i * d + j] + 0.5 * h[j * d + i];
                    let v = std[i] * sym * std[j];
                    ws.hmat[i * d + j] = v;
                    ws.hmat[j * d + i] = v;
                    sc_m = sc_m.max(v.abs());
                    if j != i {
                        off_diag = off_diag.max(v.abs());
                    }
                }
            }
            if !sc_m.is_finite() {
                return Err(ExploreError::Overflow {
                    quantity: "std·hess·std",
                });
            }
        }
        None => ws.hmat[..d * d].fill(0.0),
    }
    let diagonal = off_diag == 0.0;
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

    let w = match method {
        Method::Oac => {
            let concave = problem.hess.is_some() && oac::negative_definite(ws, d);
            oac::closed_form(ws, d, problem.delta, concave)
        }
        Method::Oac2(mode) => oac2::solve_whitened(
            ws,
            d,
            diagonal,
            problem.delta,
            problem.min_entropy,
            target_entropy,
            mode,
        )?,
    };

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
}
