//! OAC2, eq. 14, solved exactly through the dual of Prop. 2.
//!
//! Maximise `E_{N(μ,Σ)}[q̄]`, `q̄(u) = q0 + hᵀ(u − μ_T) + ½ (u − μ_T)ᵀ H (u − μ_T)`, subject to
//! `KL(N(μ,Σ) ‖ π_T) ≤ δ` and `entropy(N(μ,Σ)) ≥ ε`.
//!
//! # Derivation (checked by the zero-duality-gap property test)
//!
//! 1. Whiten with `S = diag(σ)`: `μ = μ_T + S ν`, `Σ = S Σ̂ S`, `ĥ = S h`, `Ĥ = S H S`. Then
//!    `E[q̄] − q0 = ĥᵀν + ½ νᵀĤν + ½ tr(Σ̂ Ĥ)`, `KL = ½ (tr Σ̂ + νᵀν − d − ln det Σ̂)` and
//!    `entropy = entropy(π_T) + ½ ln det Σ̂`; write `ε̂ = ε − entropy(π_T)`.
//! 2. `Ĥ = V diag(η) Vᵀ` (symmetric; [`super::symeig`] for `d ≤ 8`, faer above), `c = Vᵀ ĥ`;
//!    concave ⇔ `max η < 0`.
//! 3. Lagrangian `L = E[q̄] − λ (KL − δ) + ω (½ ln det Σ̂ − ε̂)`, `λ, ω ≥ 0`. Stationarity:
//!    `ĥ + Ĥν − λν = 0` and `½Ĥ − ½λ (I − Σ̂⁻¹) + ½ω Σ̂⁻¹ = 0`, so with `a_i = λ − η_i > 0`:
//!    `ν = V diag(1/a) c`, `Σ̂ = (λ + ω) (λI − Ĥ)⁻¹ = V diag(s) Vᵀ`, `s_i = (λ + ω)/a_i`;
//!    i.e. `μ = μ_T + (λ Σ_T⁻¹ − H)⁻¹ h`, `Σ = (λ + ω)(λ Σ_T⁻¹ − H)⁻¹` (Prop. 2). At `λ = 0`
//!    (concave, KL inactive) this is the entropy-constrained Newton step `Σ = ω (−H)⁻¹`.
//! 4. The dual function is
//!    `g(λ, ω) = ½ Σ c_i²/a_i + ½ (λ + ω) (d ln(λ + ω) − d − Σ ln a_i) + λ (δ + d/2) − ω ε̂`,
//!    with `∂g/∂ω = ½ ln det Σ̂ − ε̂` and `∂g/∂λ = δ − KL`. Minimising over `ω ≥ 0` in closed
//!    form: `ω(λ) = max(0, exp(2ε̂/d + mean_i ln a_i) − λ)`.
//! 5. `G(λ) = g(λ, ω(λ))` is convex with `G'(λ) = δ − KL(λ)`, so `KL(λ)` is non-increasing and
//!    the KL multiplier is the root of `KL(λ) = δ` on `λ > max(η_max, 0)` (or `λ = 0` when
//!    concave and `KL(0) ≤ δ`). We solve it by safeguarded Newton on `ln KL` against `ln τ`,
//!    `τ = λ − max(η_max, 0)` (nearly linear at both ends: `KL ~ τ⁻²`), inside a bracket.
//! 6. As `λ → ∞`, `ν → 0` and `Σ̂ → t I`, `t = max(1, e^{2ε̂/d})`: the least KL compatible with
//!    the entropy bound is `½ d (t − 1 − ln t)`. If it exceeds `δ`, the problem is infeasible
//!    ([`ExploreError::InfeasibleEntropyBound`]).
//! 7. Sampling needs no Cholesky: `L = S V diag(√s)` gives `Σ = L Lᵀ`.
//!
//! Typos in the paper's printed equations that this derivation corrects: eq. 12 has the wrong
//! sign on the `μ_Tᵀh` term, and the dual eq. 15 writes `β` where the entropy bound `ε` is
//! meant.
//!
//! Near the pole `λ → η_max` the covariance `s_i` blows up as well as the mean, so `KL → ∞` even
//! when `c` has no component along the top eigenvector: there is no "hard case" as in classic
//! trust-region subproblems.

use super::gaussian::x_minus_ln_1p;
use super::jacobi::{JACOBI_MAX_DIM, jacobi_eigen};
use super::symeig::{SMALL_MAX_DIM, sym_eigen};
use super::{EigenSolver, ExploreError, MethodUsed, Whitened, Workspace, oac};
use faer::Par;
use faer::dyn_stack::{MemStack, StackReq};
use faer::linalg::evd::{ComputeEigenvectors, self_adjoint_evd, self_adjoint_evd_scratch};

/// How OAC2 treats states whose model is not concave.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Oac2Mode {
    /// The paper's Algorithm 1: the second-order solution when the whitened Hessian is
    /// negative definite, else exactly the OAC answer (eq. 10; entropy bound not enforced).
    Paper,
    /// Beyond the paper: the second-order solution in every state, with `λ > max η` for
    /// indefinite Hessians (a trust-region step). With `H = 0` and `ε ≤ entropy(π_T)` it is OAC.
    TrustRegion,
}

/// Scratch needed by faer's symmetric eigendecomposition of a `d×d` matrix.
pub(crate) fn evd_scratch(d: usize) -> StackReq {
    self_adjoint_evd_scratch::<f64>(d, ComputeEigenvectors::Yes, Par::Seq, Default::default())
}

/// Relative accuracy of the KL root: `|ln KL − ln δ| ≤ LN_KL_TOL`.
const LN_KL_TOL: f64 = 1e-11;
/// Range of `ln τ` searched.
const Y_MIN: f64 = -700.0;
const Y_MAX: f64 = 700.0;
const MAX_ITER: usize = 300;

/// KL and its `τ`-derivative at `λ = λ_min + τ`, with `ω = ω(λ)`.
#[derive(Clone, Copy, Debug)]
struct Eval {
    kl: f64,
    dkl: f64,
    omega: f64,
    /// `λ + ω`.
    m: f64,
}

/// `s − 1 − ln s` from `s` and `s − 1` (whichever is accurate).
#[inline]
fn var_term(s: f64, sm1: f64) -> f64 {
    if sm1.abs() < 0.5 {
        x_minus_ln_1p(sm1)
    } else {
        s - 1.0 - s.ln()
    }
}

#[inline]
fn ln_s(s: f64, sm1: f64) -> f64 {
    if sm1.abs() < 0.5 { sm1.ln_1p() } else { s.ln() }
}

struct Dual<'a> {
    c: &'a [f64],
    eta: &'a [f64],
    /// `g_i = λ_min − η_i ≥ 0`, so `a_i = τ + g_i` exactly.
    g: &'a [f64],
    lam_min: f64,
    /// `2ε̂/d` and its exponential.
    x: f64,
    ex: f64,
    mean_g: f64,
}

impl Dual<'_> {
    /// `ω(λ)` (step 4) and `λ + ω`, with `m'/m`.
    #[inline]
    fn omega(&self, tau: f64) -> (f64, f64, f64) {
        let lam = self.lam_min + tau;
        let d = self.g.len() as f64;
        // AM–GM: exp(x + mean ln a) ≤ e^x · mean a, so the bound is inactive without any log.
        if self.ex * (tau + self.mean_g) <= lam {
            return (0.0, lam, 1.0 / lam);
        }
        let mut sum_ln = 0.0;
        let mut sum_inv = 0.0;
        for &g in self.g {
            let a = tau + g;
            sum_ln += a.ln();
            sum_inv += 1.0 / a;
        }
        let m_ent = (self.x + sum_ln / d).exp();
        if m_ent > lam {
            (m_ent - lam, m_ent, sum_inv / d)
        } else {
            (0.0, lam, 1.0 / lam)
        }
    }

    #[inline]
    fn eval(&self, tau: f64) -> Eval {
        let (omega, m, dm_over_m) = self.omega(tau);
        let mut kl = 0.0;
        let mut dkl = 0.0;
        // Σ (s − 1 − ln s): near 1 term by term (accurately); far from 1 as Σ(s − 1) − ln Π s,
        // one logarithm for all (the product renormalised before it can overflow).
        let mut far_sum = 0.0;
        let mut prod = 1.0;
        for i in 0..self.g.len() {
            let a = tau + self.g[i];
            let inv_a = 1.0 / a;
            let nu = self.c[i] * inv_a;
            let s = m * inv_a;
            let sm1 = (self.eta[i] + omega) * inv_a;
            kl += nu * nu;
            if sm1.abs() < 0.5 {
                kl += x_minus_ln_1p(sm1);
            } else {
                far_sum += s - 1.0;
                prod *= s;
                if !(1e-150..=1e150).contains(&prod) {
                    far_sum -= prod.ln();
                    prod = 1.0;
                }
            }
            dkl += -2.0 * nu * nu * inv_a + sm1 * (dm_over_m - inv_a);
        }
        kl += far_sum - prod.ln();
        Eval {
            kl: 0.5 * kl,
            dkl: 0.5 * dkl,
            omega,
            m,
        }
    }
}

/// Solves the whitened, scaled OAC2 problem held in `ws` (`ĥ` in `ws.hh`, `Ĥ` in `ws.hmat`):
/// writes `ν` and `L̂` into the workspace.
pub(crate) fn solve_whitened(
    ws: &mut Workspace,
    d: usize,
    diagonal: bool,
    delta: f64,
    min_entropy: f64,
    target_entropy: f64,
    mode: Oac2Mode,
) -> Result<Whitened, ExploreError> {
    let eps_hat = min_entropy - target_entropy;
    let x = 2.0 * eps_hat / d as f64;
    // Step 6: the least KL at entropy ≥ ε.
    let min_kl = if x > 0.0 {
        0.5 * d as f64 * (x.exp_m1() - x)
    } else {
        0.0
    };
    let infeasible = || ExploreError::InfeasibleEntropyBound {
        min_entropy,
        target_entropy,
        min_kl,
        delta,
    };
    if min_kl.is_nan() || min_kl > delta {
        return Err(infeasible());
    }

    // Paper mode needs the eigendecomposition only for concave models: a Cholesky of −Ĥ decides.
    if mode == Oac2Mode::Paper && !diagonal && !oac::negative_definite(ws, d) {
        return Ok(oac::closed_form(ws, d, delta, false));
    }

    // Step 2: eigen-decomposition (trivial when Ĥ is diagonal, e.g. ReLU critics; fixed-size
    // tridiagonal QL for d ≤ 8; faer above, or if QL does not converge).
    if diagonal {
        for i in 0..d {
            ws.eta[i] = ws.hmat[i * d + i];
            ws.c[i] = ws.hh[i];
        }
    } else {
        let done = match ws.eigensolver {
            EigenSolver::Auto if d <= SMALL_MAX_DIM => {
                sym_eigen(d, &ws.hmat, &mut ws.eta, &mut ws.v)
            }
            EigenSolver::Jacobi if d <= JACOBI_MAX_DIM => {
                ws.jac.copy_from_slice(&ws.hmat);
                let ok = jacobi_eigen(d, &mut ws.jac, &mut ws.v);
                for i in 0..d {
                    ws.eta[i] = ws.jac[i * d + i];
                }
                ok
            }
            _ => false,
        };
        if !done {
            let stack = MemStack::new(&mut ws.mem);
            self_adjoint_evd(
                faer::MatRef::from_row_major_slice(&ws.hmat, d, d),
                ws.evals.as_diagonal_mut(),
                Some(ws.evecs.as_mut()),
                Par::Seq,
                stack,
                Default::default(),
            )
            .map_err(|_| ExploreError::EigenNoConvergence)?;
            for i in 0..d {
                ws.eta[i] = ws.evals[i];
                for j in 0..d {
                    ws.v[i * d + j] = ws.evecs[(i, j)];
                }
            }
        }
        for j in 0..d {
            let mut cj = 0.0;
            for i in 0..d {
                cj += ws.v[i * d + j] * ws.hh[i];
            }
            ws.c[j] = cj;
        }
    }
    let eta_max = ws.eta.iter().fold(f64::NEG_INFINITY, |m, &e| m.max(e));
    let eta_abs_max = ws.eta.iter().fold(0.0f64, |m, &e| m.max(e.abs()));
    let concave = eta_max < 0.0;
    if mode == Oac2Mode::Paper && !concave {
        return Ok(oac::closed_form(ws, d, delta, false));
    }

    let eta = &ws.eta[..];
    let t_min = if x > 0.0 { x.exp() } else { 1.0 };
    let (tau, lam_min, omega, m) = if eta_abs_max == 0.0 && ws.c.iter().all(|&c| c == 0.0) {
        // h = 0 and H = 0: the objective is constant; return the least-KL point ν = 0,
        // Σ̂ = t I with λ = ω = 0 (a KKT point: every term of the stationarity conditions is 0).
        ws.g.fill(0.0);
        (f64::NAN, 0.0, 0.0, f64::NAN)
    } else {
        let lam_min = if concave { 0.0 } else { eta_max };
        for i in 0..d {
            ws.g[i] = lam_min - eta[i];
        }
        let mean_g = ws.g.iter().sum::<f64>() / d as f64;
        let dual = Dual {
            c: &ws.c,
            eta,
            g: &ws.g,
            lam_min,
            x,
            ex: x.exp(),
            mean_g,
        };
        let tau = if concave && dual.eval(0.0).kl <= delta {
            0.0
        } else {
            find_tau(&dual, d, delta).ok_or_else(infeasible)?
        };
        let e = dual.eval(tau);
        (tau, lam_min, e.omega, e.m)
    };

    // Step 3 at the root: ν = c/a, s = (λ + ω)/a, in eigen coordinates.
    let mut kl = 0.0;
    let mut sum_ln_s = 0.0;
    let mut objective = 0.0;
    for i in 0..d {
        let (nu, s, sm1) = if tau.is_nan() {
            (0.0, t_min, x.max(0.0).exp_m1())
        } else {
            let a = tau + ws.g[i];
            (ws.c[i] / a, m / a, (eta[i] + omega) / a)
        };
        ws.nu_eig[i] = nu;
        ws.s[i] = s;
        kl += nu * nu + var_term(s, sm1);
        sum_ln_s += ln_s(s, sm1);
        objective += ws.c[i] * nu + 0.5 * eta[i] * (nu * nu + s);
    }
    // Back to whitened coordinates: ν = V ν_eig, L̂ = V diag(√s).
    if diagonal {
        for i in 0..d {
            ws.nu[i] = ws.nu_eig[i];
            for j in 0..d {
                ws.lhat[i * d + j] = if i == j { ws.s[i].sqrt() } else { 0.0 };
            }
        }
    } else {
        for i in 0..d {
            let mut v = 0.0;
            for j in 0..d {
                v += ws.v[i * d + j] * ws.nu_eig[j];
                ws.lhat[i * d + j] = ws.v[i * d + j] * ws.s[j].sqrt();
            }
            ws.nu[i] = v;
        }
    }
    let lambda = if tau.is_nan() { 0.0 } else { lam_min + tau };
    Ok(Whitened {
        method_used: MethodUsed::Oac2,
        concave,
        lambda,
        omega,
        kl: 0.5 * kl,
        half_ln_det: 0.5 * sum_ln_s,
        objective,
    })
}

/// Step 5: the `τ > 0` with `KL(λ_min + τ) = δ`, by safeguarded Newton on `ln KL` against
/// `ln τ` inside a bracket. `None` if even `τ → ∞` leaves `KL > δ(1 + 1e-9)`.
fn find_tau(dual: &Dual<'_>, d: usize, delta: f64) -> Option<f64> {
    let ln_delta = delta.ln();
    // Initial guess from the large-λ expansion KL ≈ (½‖c‖² + ¼‖η‖²)/τ².
    let mut num = 0.0;
    for i in 0..d {
        num += 0.5 * dual.c[i] * dual.c[i] + 0.25 * dual.eta[i] * dual.eta[i];
    }
    let guess = (num / delta).sqrt();
    let mut y = if guess > 0.0 && guess.is_finite() {
        guess.ln().clamp(Y_MIN, Y_MAX)
    } else {
        0.0
    };
    // lo: F > 0 (KL too large, τ too small); hi: F ≤ 0.
    let mut lo = f64::NEG_INFINITY;
    let mut hi = f64::INFINITY;
    let mut f_prev = f64::INFINITY;
    for _ in 0..MAX_ITER {
        let tau = y.exp();
        let e = dual.eval(tau);
        let f = e.kl.ln() - ln_delta;
        if f.abs() <= LN_KL_TOL {
            return Some(tau);
        }
        if f > 0.0 || f.is_nan() {
            lo = y;
        } else {
            hi = y;
        }
        if hi - lo <= 4.0 * f64::EPSILON * (1.0 + y.abs()) {
            return Some(hi.exp());
        }
        let slope = tau * e.dkl / e.kl;
        let newton = y - f / slope;
        let stalled = f.abs() > 0.5 * f_prev;
        f_prev = f.abs();
        let mut y_new = if f.is_finite() && slope < 0.0 && slope.is_finite() {
            newton
        } else {
            f64::NAN
        };
        let bracketed = lo.is_finite() && hi.is_finite();
        if !(y_new > lo && y_new < hi) || (stalled && bracketed) {
            y_new = if bracketed {
                0.5 * (lo + hi)
            } else if lo.is_finite() {
                lo + 8.0
            } else {
                hi - 8.0
            };
        }
        let y_new = y_new.clamp(Y_MIN, Y_MAX);
        if y_new == y {
            // Pinned at the end of the range.
            return if y >= Y_MAX {
                (e.kl <= delta * (1.0 + 1e-9)).then_some(tau)
            } else {
                Some(tau)
            };
        }
        y = y_new;
    }
    if hi.is_finite() {
        Some(hi.exp())
    } else {
        let tau = lo.exp();
        (dual.eval(tau).kl <= delta * (1.0 + 1e-9)).then_some(tau)
    }
}
